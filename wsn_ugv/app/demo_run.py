"""The demo's run: the three processes on loopback, the path once (or ``laps`` times) in
real time, supervised (:mod:`wsn_ugv.app.demo_supervisor`), and the run folder with its
``summary.json`` (:mod:`wsn_ugv.app.demo_summary`). :func:`run_demo` is what
``wsn-ugv demo`` runs and what ``wsn-ugv soak --wall`` calls for each spot check.
"""


from __future__ import annotations

import sys
import time
from pathlib import Path

from common.config import ConfigError, load_config, resolve_scenario, run_t_max, validate
from common.system import System, build_system
from wsn_io.files import write_json_atomic
from wsn_io.keyfiles import write_secret
from wsn_io.viz import (
    RerunArgError,
    new_recording_id,
)
from wsn_ugv.app.attack import Attack, CaptureError
from wsn_ugv.app.demo_options import DemoOptions
from wsn_ugv.app.demo_summary import (
    build_summary,
    demo_timeline,
    print_summary,
    safe_stop_counts,
    summary_rows,
)
from wsn_ugv.app.demo_supervisor import (
    READY_TIMEOUT_S,
    Child,
    Faults,
    Malformed,
    interrupt,
    on_sigterm,
    process_argvs,
    rerun_plan,
    summary_sink,
    transport_plan,
)
from wsn_ugv.app.faults import Fault, FaultSpecError, fault_effects, parse_faults

__all__ = ["check_plugins", "run_demo"]


def check_plugins(system: System, seed: int) -> None:
    """Build every plug-in of ``system`` here, as the processes will (the sensor node's
    trigger; the base station's controller, estimator and trigger; both links' models):
    one that cannot be built raises the :class:`common.plugins.PluginError` that
    ``simulate`` gives, in this process and before any other starts.

    Parameters
    ----------
    system : System
        The scenario's system, as the processes build it.
    seed : int
        The run's seed (the links' streams).
    """
    from base_station.station import BaseStation
    from sensor_node.node import SensorNode
    from wsn_ugv.app.sim import make_links

    SensorNode(system, seed)
    BaseStation(system)
    make_links(system, seed, keep_records=False)


def run_demo(opts: DemoOptions) -> int:
    """`wsn-ugv demo` with ``opts``: the three processes on loopback, the path once (or
    ``laps`` times), ``summary.json``; 0 when the run succeeded, 1 when not, 2 for a usage
    error."""
    try:
        cfg = load_config(opts.config)
        if opts.laps is not None:
            cfg["run"]["laps"] = opts.laps
            validate(cfg, "--laps")
        sc = resolve_scenario(cfg, opts.scenario)
    except ConfigError as e:
        print(f"demo: error: {e}", file=sys.stderr)
        return 2
    if not sc.network:
        print(f"demo: scenario {sc.name} has no network; use d or e", file=sys.stderr)
        return 2
    if not 1024 <= opts.port_base <= 65530:
        print("demo: --port-base must be in 1024..65530", file=sys.stderr)
        return 2
    system = build_system(sc)
    seed = cfg["run"]["seed"] if opts.seed is None else opts.seed
    check_plugins(system, seed)
    out = (
        Path(opts.out)
        if opts.out
        else Path("runs") / f"demo-{time.strftime('%Y%m%d-%H%M%S')}-{sc.name}"
    )
    if opts.malformed > 0 and opts.transport != "udp":
        print("demo: --malformed sends UDP datagrams; use it with --transport udp", file=sys.stderr)
        return 2
    if opts.attack > 0 and opts.transport != "udp":
        print("demo: --attack sends UDP datagrams; use it with --transport udp", file=sys.stderr)
        return 2
    faults: list[Fault] = []
    if opts.fault is not None:
        try:
            faults = parse_faults(opts.fault)
        except FaultSpecError as e:
            print(f"demo: error: --fault: {e}", file=sys.stderr)
            return 2
    out.mkdir(parents=True, exist_ok=True)
    # A fresh key and control token per run, never readable by others (mode 0600).
    key_file, token_file = out / "auth.key", out / "control.token"
    write_secret(key_file, overwrite=True)
    write_secret(token_file, overwrite=True)
    recording_id = opts.rerun_recording_id or new_recording_id()
    try:
        rr_flags, rr_host, rr_files, rr_hint, rr_own = rerun_plan(
            opts.rerun, opts.rerun_bind, out, recording_id
        )
    except (RerunArgError, OSError) as e:
        print(f"demo: error: --rerun: {e}", file=sys.stderr)
        return 2
    N = opts.port_base
    addr, flags = transport_plan(opts.transport, N)
    argvs = process_argvs(opts, cfg, system, seed, out, addr, flags, rr_flags)
    netem_argv, base_argv, sensor_argv = argvs["netem"], argvs["base"], argvs["sensor"]
    timeout = opts.timeout if opts.timeout is not None else run_t_max(sc.cfg) + 20.0
    if faults:
        timeout += faults[-1].t  # the last fault may restart the mission
    children: list[Child] = []
    fuzz: Malformed | None = None
    attack: Attack | None = None
    failures: list[str] = []
    orch: Faults | None = None
    t_wall0 = time.time()
    if opts.attack > 0:
        try:
            attack = Attack(
                {"sensor": (N, N + 1), "base": (N + 3, N + 2)},
                opts.attack,
                seed,
                out / "base_steps.csv",
                rows=system.h * system.N,
                N=system.N,
            )
        except CaptureError as e:
            print(f"demo: error: --attack: {e}", file=sys.stderr)
            return 2
    # SIGTERM (a supervisor, `timeout`, a test) interrupts like Ctrl-C, so that the clean-up
    # below stops every child, the restarted ones too.
    old_term = on_sigterm(interrupt)
    try:
        for name, argv in (("netem", netem_argv), ("base", base_argv)):
            ch = Child(name, argv, out / f"{name}.log")
            children.append(ch)
            if not ch.wait_ready(READY_TIMEOUT_S):
                raise RuntimeError(f"{name} did not start (see {ch.log_path})")
        sensor = Child("sensor", sensor_argv, out / "sensor.log")
        children.append(sensor)
        if not sensor.wait_ready(READY_TIMEOUT_S):
            raise RuntimeError(f"sensor did not start (see {sensor.log_path})")
        print(
            f"demo: scenario {sc.name}, seed {seed}, {opts.transport} on 127.0.0.1 ports "
            f"{N}..{N + (7 if opts.transport == 'zenoh' else 4)}; run folder {out}; {rr_hint}",
            file=sys.stderr,
        )
        if opts.malformed > 0:
            fuzz = Malformed([N, N + 1, N + 2, N + 3], opts.malformed, seed)
            fuzz.start()
        if attack is not None:
            attack.start()
        orch = Faults(
            faults,
            {ch.name: ch for ch in children},
            {"netem": netem_argv, "base": base_argv, "sensor": sensor_argv},
            out,
            int(sensor.info.get("start_ns") or time.monotonic_ns()),
        )
        t_end = time.monotonic() + timeout
        while not orch.finished():
            if time.monotonic() > t_end:
                failures.append(f"timeout: the base station did not finish within {timeout} s")
                break
            orch.due()
            time.sleep(0.01)
        orch.due()  # ready times of late restarts
    except RuntimeError as e:
        failures.append(str(e))
    except KeyboardInterrupt:
        failures.append("interrupted")
    finally:
        # Whatever happened, no child is left behind.
        codes = {}
        try:
            if fuzz is not None:
                fuzz.stop()
            if attack is not None:
                attack.stop()
        finally:
            # The current process of each role gives the exit code; killed ones are faults.
            current = orch.current if orch is not None else {ch.name: ch for ch in children}
            for ch in reversed(orch.all if orch is not None else children):
                code = ch.stop()
                if current.get(ch.name) is ch:
                    codes[ch.name] = code
            if rr_host is not None and sys.exc_info()[1] is not None:
                rr_host.close()  # an error on its way out: no summary will follow
            if old_term is not None:
                on_sigterm(old_term)
    for name, code in codes.items():
        if code not in (0, None):
            failures.append(f"{name} exited with {code} (see {out / (name + '.log')})")
    restarted = {r["proc"] for r in orch.done if r["what"] == "restart"} if orch else set()
    summary = build_summary(
        system, out, seed, addr, codes, failures, fuzz, t_wall0, attack, restarted
    )
    if orch is not None and orch.sensor_starts():
        t0 = orch.sensor_starts()[0]
        tl = demo_timeline(out, orch.boots["sensor"] + 1, t0, system.T)
        summary["safe_stops"], summary["safe_stop_s"] = safe_stop_counts(tl)
        if faults:
            applied = [Fault(r["what"], r["proc"], r["done_at"]) for r in orch.done]
            effects = fault_effects(applied, tl)
            summary["faults"] = [
                {**rec, **{k: v for k, v in eff.items() if k not in ("what", "proc", "at")}}
                for rec, eff in zip(orch.done, effects, strict=True)
            ]
            summary["faults"] += [
                {"what": f.what, "proc": f.proc, "at": f.t, "done_at": None,
                 "note": "not applied: the run ended first"}
                for f in orch.pending
            ]
    summary["rerun"] = {
        "recording_id": recording_id,
        "files": [str(f) for f in rr_files],
        "hint": rr_hint,
    }
    # The summary figures in the live view too, then the view closed (a hosted server
    # stays up until now so that its viewers get them).
    try:
        sink = summary_sink(rr_host, rr_own, recording_id)
        if sink is not None:
            sink.log_summary(summary_rows(summary), f"run summary: scenario {sc.name}")
            if sink is not rr_host:
                sink.close()
    except Exception as e:  # the view is never the run's failure
        summary["rerun"]["summary_error"] = f"{type(e).__name__}: {e}"
    finally:
        if rr_host is not None:
            rr_host.close()
    write_json_atomic(out / "summary.json", summary)
    if opts.json:
        write_json_atomic(opts.json, summary)
    print_summary(summary, out)
    return 0 if summary["ok"] else 1
