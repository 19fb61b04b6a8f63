"""The `wsn-ugv` command line.

Subcommands: simulate, table1, design, config (virtual time); summarize, the wall-clock
processes and the demo come from their own modules (:data:`MOUNTS`), each imported only
when its command is used, so that ``wsn-ugv --help`` loads neither NumPy nor python-control.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from wsn_io.args import add_config_argument

TYPE_CHECKING = False  # typing itself costs start-up time (see the module docstring)
if TYPE_CHECKING:
    from collections.abc import Sequence
    from typing import Any



# -- simulate -----------------------------------------------------------------------
def cmd_simulate(args: argparse.Namespace) -> int:
    """``wsn-ugv simulate``: one seeded run in virtual time; prints J1-J4 (section 4)."""
    from common.config import load_config, resolve_scenario
    from common.stats import clean
    from wsn_io.files import write_json_atomic
    from wsn_ugv.app.sim import simulate
    from wsn_ugv.app.summary import printed_line

    cfg = load_config(args.config)
    seed = cfg["run"]["seed"] if args.seed is None else args.seed
    sc = resolve_scenario(cfg, args.scenario)
    faults = []
    if args.fault is not None:
        from wsn_ugv.app.faults import FaultSpecError, parse_faults

        try:
            faults = parse_faults(args.fault)
        except FaultSpecError as e:
            print(f"wsn-ugv simulate: error: --fault: {e}", file=sys.stderr)
            return 2
    # A trace needs every record; a run of many laps otherwise keeps only rings.
    res = simulate(sc, seed, faults, keep_records=True if args.trace else None)
    s = clean(res.summary())
    if args.trace:
        from wsn_ugv.app.traces import write_run_traces

        write_run_traces(res, args.trace)
    print(f"scenario {sc.name}: {sc.description}")
    print(
        f"seed {seed}   completed: {'yes' if s['completed'] else 'NO'}"
        f"   (path end reached at t = {s['t_done']} s)"
        if s["t_done"] is not None
        else f"seed {seed}   completed: NO (path end not reached within run.t_max)"
    )
    print(f"  J1 = {_fmt(s['J1'])} mm   J2 = {_fmt(s['J2'])} mm   (odometry pose, as the paper)")
    print(f"  J1_true = {_fmt(s['J1_true'])} mm   J2_true = {_fmt(s['J2_true'])} mm   (true pose)")
    print(f"  J3 = {_fmt(s['J3'])} s   J4 = {_fmt(s['J4'])} %   (NoT {s['NoT']} of {s['NoT_TTC']})")
    print("  " + printed_line(s))
    for d, name in (("sc", "sensor->controller"), ("ca", "controller->actuator")):
        p = s["packets"][d]
        dup = f"  duplicated {p['duplicated']}" if p.get("duplicated") else ""
        print(
            f"  {name:21s} sent {p['sent']:4d}  dropped {p['dropped']:4d}  "
            f"delivered {p['delivered']:4d}  reordered {p['reordered']}{dup}"
        )
    r = s["disturbance_rms_error_ratio"]
    if r is not None:
        print(f"  disturbance estimate: RMS(d_hat - d)/RMS(d) = {r:.3f} (after 2 s)")
    if s["safe_stops"]:
        print(f"  safety watchdog: {s['safe_stops']} stop(s), {s['safe_stop_s']:.1f} s stopped")
    for f in s.get("faults", []):
        rest = {k: v for k, v in f.items() if k not in ("what", "proc", "at") and v is not None}
        print(f"  fault {f['what']}:{f['proc']}@{f['at']:g}: {rest}")
    e = s.get("energy")
    if e:
        from common.energy import energy_brief

        print("  " + energy_brief(e))
    if args.json:
        from wsn_ugv.app.provenance import provenance

        write_json_atomic(args.json, {**s, "provenance": provenance({sc.name: sc.cfg})})
    return 0


def _fmt(v: float | None, nd: int = 2) -> str:
    return "n/a" if v is None else f"{v:.{nd}f}"


# -- table1 --------------------------------------------------------------------------
def cmd_table1(args: argparse.Namespace) -> int:
    """``wsn-ugv table1``: Table 1 over R seeds per scenario, printed and optionally saved."""
    from tqdm import tqdm

    from wsn_io.files import write_json_atomic
    from wsn_ugv.app.table1 import SCENARIOS, render_table, table1

    scen = tuple(args.scenarios.split(",")) if args.scenarios else SCENARIOS
    bar = tqdm(
        total=args.runs * len(scen), desc="table1", unit="run", file=sys.stderr, disable=args.quiet
    )

    def progress(done: int, total: int) -> None:
        bar.update(done - bar.n)

    try:
        t = table1(args.config, args.runs, scen, args.seed, args.jobs, progress, args.scheduler)
    finally:
        bar.close()  # an error's message then starts a line of its own
    from common.config import load_config, resolve_scenario
    from wsn_ugv.app.environment import environment
    from wsn_ugv.app.provenance import provenance

    t["environment"] = environment()
    cfg = load_config(args.config)
    t["provenance"] = provenance({s: resolve_scenario(cfg, s).cfg for s in scen})
    print(render_table(t))
    if args.json:
        write_json_atomic(args.json, t)
    if args.markdown:
        from pathlib import Path

        Path(args.markdown).write_text(render_table(t, markdown=True) + "\n")
    return 0


# -- design --------------------------------------------------------------------------
def design_report(config: str | None, scenario: str = "e") -> dict[str, Any]:
    """The dual-rate design (36)-(39), (46)-(49) and the TVDRKF gains K(N-bar) (18)-(19)."""
    from base_station.dual_rate import system_design, tf_coeffs
    from base_station.tvdrkf import system_filter
    from common import paper
    from common.config import load_config, resolve_scenario
    from common.system import build_system

    cfg = load_config(config)
    system = build_system(resolve_scenario(cfg, scenario))
    d = system_design(system)
    kf = system_filter(system)
    h = system.cfg["packet"]["h"]
    gains = {str(m * system.N): kf.gain(m * system.N).tolist() for m in range(1, h + 1)}
    return {
        "Gr_NT": tf_coeffs(d.Gr_NT),
        "Gr_T": tf_coeffs(d.Gr_T),
        "G1": tf_coeffs(d.G1),
        "G2": tf_coeffs(d.G2),
        "G2_eq38": tf_coeffs(d.G2_eq38),
        "G2_eq39": tf_coeffs(d.G2_eq39),
        "g2_design": d.g2_design,
        "M_s": tf_coeffs(d.M_s),
        "gains": gains,
        "gain_state": ["x_p,r (rad/s)", "x_p,l (rad/s)", "x_d1 (V, scaled)", "x_d2 = d (V)"],
        "Nbar_max": h * system.N,
        "paper": paper.COEFFS,
        "disturbance": {"W": system.model.W, "rms_V": system.disturbance.stationary_rms()},
    }


def _poly(c: list[float], var: str = "z") -> str:
    n = len(c) - 1
    terms = []
    for i, a in enumerate(c):
        p = n - i
        mono = "" if p == 0 else (var if p == 1 else f"{var}^{p}")
        terms.append(f"{a:+.4g}{(' ' + mono) if mono else ''}")
    return " ".join(terms)


def cmd_design(args: argparse.Namespace) -> int:
    """``wsn-ugv design``: the controllers (46)-(49) and the TVDRKF gains (18), printed."""
    r = design_report(args.config)
    if args.json:
        import json

        print(json.dumps(r, indent=2))
        return 0
    print("Controllers derived with python-control (descending powers of z, monic den):")
    names = [
        ("Gr_NT", "(46) single rate at NT"),
        ("Gr_T", "(47) single rate at T"),
        ("G1", "(48) slow subcontroller"),
        ("G2", f"(49) fast subcontroller, {r['g2_design']}"),
        ("G2_eq38", "    G2 by (38), model matching"),
        ("G2_eq39", "    G2 by (39), ripple-free"),
    ]
    for key, label in names:
        c = r[key]
        print(f"  {key:8s} {label}")
        print(f"           ours : ({_poly(c['num'])}) / ({_poly(c['den'])})")
        pk = key if key in r["paper"] else None
        if pk:
            p = r["paper"][pk]
            print(f"           paper: ({_poly(p['num'])}) / ({_poly(p['den'])})")
    print("\nTVDRKF gains K(N-bar), (18), states", ", ".join(r["gain_state"]))
    for nb, K in r["gains"].items():
        rows = "; ".join("[" + ", ".join(f"{v:8.4f}" for v in row) + "]" for row in K)
        print(f"  N-bar = {nb:>3s}: {rows}")
    return 0


def cmd_keygen(args: argparse.Namespace) -> int:
    """`wsn-ugv keygen FILE...`: a fresh 32-byte secret per file, as hex, mode 0600."""
    from wsn_io.keyfiles import write_secret

    for f in args.files:
        try:
            made = write_secret(f, overwrite=args.force)
        except OSError as e:
            print(f"keygen: error: {f}: {e.strerror or e}", file=sys.stderr)
            return 1
        if made:
            print(f"keygen: wrote {f} (32 random bytes, hex, mode 0600)", file=sys.stderr)
        elif args.if_missing:
            print(f"keygen: kept {f} (it exists)", file=sys.stderr)
        else:
            print(
                f"keygen: error: {f} exists; --force replaces it, --if-missing keeps it",
                file=sys.stderr,
            )
            return 1
    return 0


def cmd_config(args: argparse.Namespace) -> int:
    """``wsn-ugv config``: print the merged configuration as TOML."""
    from common.config import dump_toml, load_config

    cfg = load_config(args.config)
    print(dump_toml(cfg))
    return 0


def cmd_plugins(args: argparse.Namespace) -> int:
    """``wsn-ugv plugins``: every installed plug-in (docs/plugins.md), and whether it loads.

    With ``--json`` a list of objects with ``section``, ``group``, ``name``, ``object``
    (``module:object``), ``distribution``, ``version``, ``ok`` and ``error`` (null when it
    loads and has its schema). Exit 1 when one of them does not load.
    """
    import json

    from common.plugins import PluginError, installed, load

    rows = installed()
    for r in rows:
        try:
            cls = load(r["section"], r["name"])
            r["ok"], r["error"] = True, None
            r["params"] = sorted(cls.PARAMS)
        except PluginError as e:
            r["ok"], r["error"], r["params"] = False, str(e), []
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        for group in dict.fromkeys(r["group"] for r in rows):
            print(group)
            for r in (r for r in rows if r["group"] == group):
                state = "" if r["ok"] else f"  BROKEN: {r['error']}"
                print(f"  {r['name']:<22} {r['object']:<54} "
                      f"{r['distribution']} {r['version']}{state}")
    return 0 if all(r["ok"] for r in rows) else 1


# -- main -------------------------------------------------------------------------------
# The commands whose code lives in other modules: name -> (module, the function that adds
# the command's flags, the function that runs it, the one-line help). The module is
# imported only when its command is used (its flags, its --help or its run), so that the
# other commands start without NumPy, SciPy or python-control. A module that fails to
# import is an error of its command, with the traceback; never a missing command.
MOUNTS: dict[str, tuple[str, str, str, str]] = {
    "summarize": (
        "wsn_ugv.app.demo",
        "add_summarize_arguments",
        "run_summarize",
        "summary.json of a run folder made by the processes",
    ),
    "netem": (
        "netem.shell.cli",
        "add_arguments",
        "run",
        "the netem-style UDP proxy (delay and loss per direction)",
    ),
    "netem-ctl": ("netem.shell.ctl", "add_arguments", "run", "reconfigure a running netem proxy"),
    "sensor": ("sensor_node.shell", "add_arguments", "run", "the sensor node (wall clock)"),
    "base": ("base_station.shell", "add_arguments", "run", "the base station (wall clock)"),
    "demo": (
        "wsn_ugv.app.demo",
        "add_arguments",
        "run",
        "run the three processes on loopback and the path once",
    ),
    "soak": (
        "wsn_ugv.app.soak",
        "add_arguments",
        "run",
        "packet-disorder limits: a grid of delays/losses/any key, seeds in virtual time",
    ),
    "tune": (
        "wsn_ugv.app.tune",
        "add_arguments",
        "run",
        "the energy-accuracy front: a multi-objective search over config keys (optuna)",
    ),
    "selftest": (
        "wsn_ugv.app.selftest",
        "add_arguments",
        "run",
        "how well this host emulates the delays and keeps the deadlines (one table, < 1 min)",
    ),
    "report": (
        "wsn_ugv.app.report",
        "add_arguments",
        "run",
        "Table 1, the paper's figures and the energy, as Markdown and HTML",
    ),
}


class CommandParser(argparse.ArgumentParser):
    """A subcommand's parser; a mounted one adds its module's flags on first use."""

    def __init__(self, *args: Any, mount: tuple[str, str, str] | None = None, **kw: Any) -> None:
        super().__init__(*args, **kw)
        self._mount = mount

    def parse_known_args(
        self, args: Sequence[str] | None = None, namespace: argparse.Namespace | None = None
    ) -> tuple[argparse.Namespace, list[str]]:
        """Load the command's module (see :meth:`load`), then parse as argparse does."""
        self.load()
        return super().parse_known_args(args, namespace)

    def load(self) -> None:
        """Import the mounted module and add its flags; exit 1 with the traceback if it fails."""
        if self._mount is None:
            return
        module, add, run = self._mount
        self._mount = None
        try:
            m = importlib.import_module(module)
            add_arguments, fn = getattr(m, add), getattr(m, run)
            add_arguments(self)
        except Exception:
            import traceback

            traceback.print_exc()
            self.exit(
                1,
                f"{self.prog}: error: this command cannot load: {module} failed "
                "(traceback above)\n",
            )
        self.set_defaults(fn=fn)


def build_parser() -> argparse.ArgumentParser:
    """The ``wsn-ugv`` parser; the mounted commands' flags are added when they are parsed."""
    from wsn_ugv.app.execution import add_scheduler_argument

    p = argparse.ArgumentParser(
        prog="wsn-ugv",
        description="Energy-efficient UGV control over a WSN: virtual-time simulation and "
        "real-time emulation (PETC, TVDRKF, dual-rate and packet-based control).",
        epilog="`wsn-ugv COMMAND --help` lists the flags of a command (or, for a command "
        "that cannot load, says why, with the traceback).",
    )
    sub = p.add_subparsers(dest="cmd", required=True, parser_class=CommandParser)
    s = sub.add_parser("simulate", help="one run of a scenario in virtual time; prints J1-J4")
    s.add_argument("--scenario", required=True, help="a, b, c, c_net, d, e (or one of your config)")
    s.add_argument("--seed", type=int, default=None, help="random seed (default: run.seed)")
    add_config_argument(s)
    s.add_argument("--json", default=None, metavar="OUT", help="write the summary as JSON")
    s.add_argument(
        "--trace",
        default=None,
        metavar="DIR",
        help="write per-step and per-packet traces (CSV) into DIR",
    )
    s.add_argument(
        "--fault",
        default=None,
        metavar="SPEC",
        help="faults in virtual time, as demo --fault: kill:PROC@T,restart:PROC@T "
        "(PROC sensor, base or netem); their effects go into the JSON under faults",
    )
    s.set_defaults(fn=cmd_simulate)

    t = sub.add_parser("table1", help="Table 1: R seeds per scenario, means and 95%% intervals")
    t.add_argument("--runs", type=int, default=20, help="seeds per scenario (default 20)")
    t.add_argument("--seed", type=int, default=1, help="first seed (default 1)")
    add_config_argument(t)
    t.add_argument("--scenarios", default=None, help="comma-separated subset (default all)")
    t.add_argument("--jobs", type=int, default=None, help="worker processes (default: cores)")
    t.add_argument("--json", default=None, metavar="OUT")
    t.add_argument("--markdown", default=None, metavar="OUT")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    add_scheduler_argument(t)
    t.set_defaults(fn=cmd_table1)

    d = sub.add_parser("design", help="controller and filter design beside (46)-(49)")
    add_config_argument(d)
    d.add_argument("--json", action="store_true", help="print the design as JSON")
    d.set_defaults(fn=cmd_design)

    c = sub.add_parser("config", help="print the merged configuration (defaults + --config)")
    add_config_argument(c)
    c.set_defaults(fn=cmd_config)

    k = sub.add_parser(
        "keygen",
        help="make a pre-shared key (--key-file) or a netem control token (--token-file)",
    )
    k.add_argument("files", nargs="+", metavar="FILE", help="file(s) to create, mode 0600")
    g = k.add_mutually_exclusive_group()
    g.add_argument("--force", action="store_true", help="replace existing files")
    g.add_argument("--if-missing", action="store_true", help="keep existing files (exit 0)")
    k.set_defaults(fn=cmd_keygen)

    pl = sub.add_parser("plugins", help="list the installed plug-ins (triggers, estimators)")
    pl.add_argument("--json", action="store_true", help="print them as JSON")
    pl.set_defaults(fn=cmd_plugins)

    for name, (module, add, run, help_) in MOUNTS.items():
        sub.add_parser(name, help=help_, mount=(module, add, run))
    return p


def main(argv: list[str] | None = None) -> int:
    """The ``wsn-ugv`` entry point: parse, run the command, report an operator's error.

    Parameters
    ----------
    argv : list of str, optional
        The arguments after the program name (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        The exit status: the command's; 2 for any :class:`common.errors.WsnUgvError` (a
        configuration, plug-in, key file, usage or checkpoint error, one line on stderr),
        1 for an :class:`common.errors.ExecutionError` (a batch that could not run where it
        was sent), 130 for Ctrl-C.
    """
    from common.blas import one_blas_thread

    one_blas_thread()  # before a command's module imports NumPy; its processes inherit it
    parser = build_parser()
    args = parser.parse_args(argv)
    from common.errors import ConfigError, ExecutionError, PluginError, WsnUgvError

    try:
        rc = args.fn(args)
    except (ConfigError, PluginError) as e:
        print(f"wsn-ugv: configuration error: {e}", file=sys.stderr)
        return 2
    except ExecutionError as e:
        print(f"wsn-ugv {args.cmd}: error: {e}", file=sys.stderr)
        return 1
    except WsnUgvError as e:
        print(f"wsn-ugv {args.cmd}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    return int(rc or 0)


def _stdout_closed() -> bool:
    """Whether the reader of this process's standard output has gone (a pipe whose read end
    is closed polls as an error on its write end)."""
    import select

    try:
        poller = select.poll()
        poller.register(sys.stdout.fileno(), select.POLLOUT)
        return any(ev & select.POLLERR for _, ev in poller.poll(0))
    except (OSError, ValueError):
        return False


def entry() -> None:
    """The ``wsn-ugv`` program: :func:`main`, and a reader that stops reading (``wsn-ugv
    simulate ... | head -5``) ends it quietly with the status of a process killed by SIGPIPE,
    as the Unix tools end, instead of a traceback. SIGPIPE itself stays ignored (as Python
    has it): a broken socket is an error to report, not a reason to die silently."""
    import os

    try:
        rc = main()
        sys.stdout.flush()
    except BrokenPipeError:
        if not _stdout_closed():
            raise
        # The interpreter flushes stdout once more at exit: point it at /dev/null first.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        rc = 128 + 13  # SIGPIPE's number, as a shell reports `yes | head`
    sys.exit(rc)


if __name__ == "__main__":
    entry()
