"""The netem proxy's section: at which rates can this host emulate eq. (2), to within what?

The real proxy (``python -m netem``, as a user runs it: its default policy, timer, learnt
advance and release spin) on free loopback ports, driven by the loopback probe
(:func:`netem.shell.probe.run_probe`) at each of :data:`RATES` through the paper's link
(section 2.1: eta = 20 ms, phi = 10 ms of eq. (2), p = 0.1 of eqs. (3)-(4)). Per rate:

- ``added_error``: actual send - scheduled release (the proxy's ``added_error_us``), beside
  the host timer's lateness that the proxy's own probe measured in the same run;
- ``applied_minus_sampled``: the one-way delay the probe measured less the delay the proxy
  drew for the datagram: what an application sees beyond the model;
- ``one_way_delay``: the applied delays against eq. (2), their Kolmogorov-Smirnov statistic
  beside that of the sampled (seeded) delays;
- ``read_lag``: kernel receive stamp to the proxy's read;
- ``loss``: the share that never came back against p, with refusals and kernel drops.

Nothing here is a pass/fail (docs/testing.md); tests/netem/test_proxy.py asserts the counts.
"""

from __future__ import annotations

import csv
import json
import math
import select
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from wsn_ugv.app.selftest import Context
from wsn_ugv.app.selftest.report import Figure, Section, host_figures

__all__ = ["RATES", "SECONDS", "measure", "start_netem", "stop_netem", "read_trace"]

TITLE = "The netem proxy: added error and delay fidelity per rate"
#: Datagrams per second: a control loop's rate, a busy sensor field's, a flood's.
RATES = (200, 2000, 10000)
#: Nominal seconds of probing per rate (times ``ctx.scale``).
SECONDS = 2.5
#: The link of section 2.1 of the paper (the tests' and the benchmark's).
ETA_S, PHI_S, LOSS, SEED = 0.02, 0.01, 0.1, 1
# After the last send the probe waits this long for stragglers: eq. (2) gives a delay over
# 0.3 s a probability of e^-28, so a datagram missing then is lost, refused or dropped.
LINGER_S = 0.3


def start_netem(module: str, args: list[str], timeout: float = 60.0
                ) -> tuple[subprocess.Popen[str], dict[str, Any]]:
    """Start ``python -m <module> <args>``; return it and its ``netem: ready`` object."""
    p = subprocess.Popen([sys.executable, "-m", module, *args], stderr=subprocess.PIPE,
                         stdout=subprocess.DEVNULL, text=True)
    assert p.stderr is not None
    head: list[str] = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if select.select([p.stderr], [], [], 0.5)[0]:
            line = p.stderr.readline()
            if line.startswith("netem: ready "):
                return p, json.loads(line[len("netem: ready "):])
            if line:
                head.append(line.rstrip())
                continue
        if p.poll() is not None:
            break
    p.kill()
    p.communicate()
    raise RuntimeError(f"{module} did not start: {' / '.join(head[-5:])}")


def stop_netem(p: subprocess.Popen[str], timeout: float = 30.0) -> str:
    """SIGTERM, wait for the statistics to be written; the stderr tail (kill on timeout)."""
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
    try:
        _, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        p.communicate()
        raise RuntimeError("netem did not exit within 30 s of SIGTERM") from None
    if p.returncode != 0:
        raise RuntimeError(f"netem exited {p.returncode}: {err.strip()[-300:]}")
    return err


def read_trace(path: Path) -> list[dict[str, str]]:
    """The rows of a netem trace CSV."""
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def model_quantiles() -> tuple[float, float]:
    """Eq. (2)'s median and p99 in ms: eta + phi ln 2, eta + phi ln 100."""
    return (ETA_S + PHI_S * math.log(2)) * 1e3, (ETA_S + PHI_S * math.log(100)) * 1e3


def ks(values_s: np.ndarray) -> tuple[float, float]:
    """Kolmogorov-Smirnov D and p of delays (s) against eq. (2)'s CDF."""
    import scipy.stats

    if values_s.size == 0:
        return float("nan"), float("nan")
    r = scipy.stats.kstest(values_s, scipy.stats.expon(loc=ETA_S, scale=PHI_S).cdf)
    return float(r.statistic), float(r.pvalue)


def _one_rate(rate: int, seconds: float, workdir: Path) -> dict[str, Any]:
    from netem.shell.probe import open_probe_socket, run_probe
    from netem.shell.proxy import _kernel_drops

    sock = open_probe_socket()
    trace, stats = workdir / f"trace{rate}.csv", workdir / f"stats{rate}.json"
    dest = "{}:{}".format(*sock.getsockname())
    try:
        p, ready = start_netem("netem", [
            "--listen", "127.0.0.1:0", "--forward", dest, "--eta", str(ETA_S),
            "--phi", str(PHI_S), "--loss", str(LOSS), "--seed", str(SEED),
            "--trace", str(trace), "--stats", str(stats), "--quiet"])
        try:
            host, port = ready["links"]["sc"]["in"].rsplit(":", 1)
            n = int(rate * seconds)
            res = run_probe(sock, (host, int(port)), n=n, rate_hz=rate, linger_s=LINGER_S)
            # What the probe's own socket dropped: the measuring side's limit, not the proxy's.
            probe_drops = sum((_kernel_drops([sock]) or {}).values())
        finally:
            stop_netem(p)
    finally:
        sock.close()
    return {"rate": rate, "n": n, "res": res, "st": json.loads(stats.read_text()),
            "rows": read_trace(trace), "ready": ready, "probe_drops": probe_drops}


def _figures(run: dict[str, Any]) -> tuple[list[Figure], dict[str, Any]]:
    rate, n, res, st, rows = run["rate"], run["n"], run["res"], run["st"], run["rows"]
    host = st.get("host") or {}
    hp50, hp99 = host_figures(host)
    on_host = {"baseline": "host timer wake-up", "base_p50": hp50, "base_p99": hp99}
    refused = sum((st.get("refused") or {}).values())
    kdrops = sum((st.get("kernel_rx_drops") or {}).values())
    cond = {"rate_per_s": rate}
    figs = []
    e = st["added_error_us"]
    figs.append(Figure("added_error", "us", e["n"], e["p50"], e["p99"], e["max"],
                       context=dict(cond), **on_host,
                       note="the proxy's own error: actual send - scheduled release (t_in + "
                            "the sampled delay), every datagram it relayed; baseline: the "
                            "host's timer wake-up lateness measured beside the proxy (same "
                            "CPUs and policy, same run). Negative: sent early by the learnt "
                            "timer advance"))
    sampled = np.full(n, -1, dtype=np.int64)
    for r in rows:
        if r["dropped"] == "0" and r["duplicate"] == "0" and r["delay_ns"]:
            sampled[int(r["seq"])] = int(r["delay_ns"])
    # The link numbers what it accepted: the probe's seq only if nothing was refused or
    # dropped by the kernel before the proxy read it.
    joinable = refused == 0 and kdrops == 0
    ok = res.received & (sampled >= 0) if joinable else np.zeros(n, dtype=bool)
    extra_us = ((res.recv_ns[ok] - res.send_ns[ok]) - sampled[ok]) / 1e3
    figs.append(Figure.of("applied_minus_sampled", "us", extra_us, context=dict(cond),
                          **on_host,
                          note="per datagram, the delay the probe measured (its kernel "
                               "receive stamp - its send) less the delay the proxy drew for "
                               "it: the added error plus two loopback hops and the proxy's "
                               "read, what an application sees beyond the model"
                               + ("" if joinable else "; not measured at this rate: refused "
                                  "or kernel-dropped datagrams break the seq join")))
    applied = res.delays_s
    d_app, p_app = ks(applied)
    sampled_s = np.array([int(r["delay_ns"]) for r in rows
                          if r["dropped"] == "0" and r["duplicate"] == "0" and r["delay_ns"]],
                         dtype=float) / 1e9
    d_smp, p_smp = ks(sampled_s)
    m50, m99 = model_quantiles()
    figs.append(Figure.of("one_way_delay", "ms", applied * 1e3, baseline="eq. (2) model",
                          base_p50=m50, base_p99=m99,
                          context={**cond, "ks_D": round(d_app, 4), "ks_p": _sig(p_app),
                                   "ks_D_sampled": round(d_smp, 4)},
                          note="the one-way delays the probe measured against eq. (2) "
                               f"(eta {ETA_S * 1e3:g} ms, phi {PHI_S * 1e3:g} ms): ks_D and "
                               "ks_p are the Kolmogorov-Smirnov statistic and p-value of "
                               "these applied delays against the model's CDF, ks_D_sampled "
                               "that of the delays the proxy drew (seeded, the same on every "
                               "host): D beyond ks_D_sampled is the host's and the proxy's"))
    lag = st.get("read_lag_us") or {}
    figs.append(Figure("read_lag", "us", int(lag.get("n") or 0), lag.get("p50"),
                       lag.get("p99"), lag.get("max"), context=dict(cond), **on_host,
                       note="from the kernel's receive stamp to the proxy's read; the delay "
                            "runs from the stamp, so a late read shows here, and in the "
                            "added error only once it passes the release"))
    lost = res.lost
    model_drops = sum(r["dropped"] == "1" for r in rows)
    model_share = model_drops / len(rows) if rows else None
    missing = lost - model_drops - refused - kdrops - run["probe_drops"]
    figs.append(Figure("loss", "share", n, lost / n if n else None, None, None,
                       baseline="configured p", base_p50=LOSS,
                       context={**cond, "model_drops": _sig(model_share), "refused": refused,
                                "kernel_drops": kdrops, "probe_drops": run["probe_drops"],
                                "missing": missing},
                       note="the share of the probe's datagrams that never came back (p50 "
                            "column) against the configured p of eqs. (3)-(4); it adds up "
                            "the model's drops (model_drops: their share of what the proxy "
                            "accepted, seeded), what the proxy refused as beyond the rate it "
                            "can hold, its socket's kernel drops (kernel_drops), the probe's "
                            "(probe_drops) and what was still missing "
                            f"{LINGER_S:g} s after the last send (missing)"))
    facts = {"host p99.9 us": (host.get("timer_wake_us") or {}).get("p99_9"),
             "refused": refused, "kernel drops": kdrops,
             "read lag p50 us": lag.get("p50"), "spun": st.get("spun"),
             "sends in host stalls": st.get("sends_in_host_stalls")}
    return figs, facts


def _sig(v: float | None) -> float | None:
    if v is None or not math.isfinite(v):
        return None
    return float(f"{v:.3g}")


def measure(ctx: Context) -> Section:
    """The proxy at each of :data:`RATES` for ``SECONDS * ctx.scale`` s, one process each."""
    seconds = SECONDS * ctx.scale
    figures: list[Figure] = []
    host: dict[str, Any] | None = None
    facts: dict[str, Any] = {
        "model": f"eta {ETA_S * 1e3:g} ms, phi {PHI_S * 1e3:g} ms (eq. (2)), loss p {LOSS:g} "
                 f"(eqs. (3)-(4)), seed {SEED}; {seconds:g} s per rate"}
    held = []
    for rate in RATES:
        run = _one_rate(rate, seconds, ctx.workdir)
        figs, per = _figures(run)
        figures += figs
        if host is None:
            host = run["st"].get("host")
            rt = run["ready"].get("rt_priority")
            facts["proxy policy"] = (f"SCHED_FIFO {rt}" if rt else
                                     "normal (SCHED_FIFO not permitted here)")
            facts["timer"] = run["ready"].get("timer")
        facts[f"at {rate}/s"] = ", ".join(f"{k} {v}" for k, v in per.items())
        if not per["refused"] and not per["kernel drops"] and (per["read lag p50 us"] or 0) < 1e3:
            held.append(rate)
    facts["rates held"] = (", ".join(f"{r}/s" for r in held) or "none") + (
        " (nothing refused or dropped by the kernel, read lag p50 under 1 ms)")
    return Section("proxy", TITLE, figures, host=host, facts=facts)
