"""The estimator that reads silence (issue 18): ``silent_kf``, base_station/silent_kf.py.

A silent sample says ||y_j - y-bar||^2 <= delta_s (13); the filter folds that in as a
Gaussian pseudo-measurement (Sijs and Lazar 2012). On its own design model, driven by the
paper's trigger with the max-silent rule, the filter must be as sure as it is right (NEES
near the state dimension) and better than predicting through the silence; in the loop,
the base station must give it the silent-slot information only when the sequence numbers
show that nothing was lost, and fold it in late when a late measurement fills the gap.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from base_station.silent_kf import SilentSlotKF
from base_station.tvdrkf import TVDRKF
from common import plugins
from common.config import ConfigError, load_config, resolve_scenario, with_overrides
from common.system import build_system
from sensor_node.trigger import PeriodicOutputTrigger
from tests.harness import Loop

DELTA = 0.01
MAX_SILENT = 5
PERIODS = 400
SEEDS = range(1, 11)


@functools.cache
def _system(**over):
    cfg = with_overrides(load_config(), "e", {"estimator.kind": "silent_kf", **over})
    return build_system(resolve_scenario(cfg, "e"))


def _model_run(seed: int, kf: SilentSlotKF) -> dict[str, list[float]]:
    """The filter's own design model (its W, q_motor and V), sampled every N steps, sent
    by the paper's trigger (13) with max_silent, no loss: the NEES of the full state at
    every silent sample and at every measurement, and the squared wheel-speed errors at
    the silent samples, with the silence read and with prediction alone (the TVDRKF)."""
    model, N = kf.model, 2
    A, B, C, n = model.A, model.B, model.C, model.n
    Q = kf.W * (model.Bw @ model.Bw.T)
    Q[:2, :2] += kf.q_motor * np.eye(2)
    Lq = np.linalg.cholesky(Q + 1e-18 * np.eye(n))
    Lv = np.linalg.cholesky(kf.V)
    rng = np.random.default_rng(seed)
    steps = PERIODS * N
    t = np.arange(steps)
    u = np.column_stack([3 * np.sin(0.05 * t), 3 * np.cos(0.03 * t)])
    x = np.zeros(n)
    truth = [x]
    for i in range(steps):
        x = A @ x + B @ u[i] + Lq @ rng.standard_normal(n)
        truth.append(x)
    truth = np.array(truth)
    y = [C @ truth[k * N] + Lv @ rng.standard_normal(2) for k in range(PERIODS)]
    trig = PeriodicOutputTrigger(DELTA, 0.0, MAX_SILENT)
    sent = [k for k in range(PERIODS) if trig.decide(k, y[k])]
    tv = TVDRKF(model, kf.V, kf.W, kf.q_motor)
    out: dict[str, list[float]] = {"silent": [], "final": [], "err": [], "err_tv": []}
    xhat = np.zeros(n)
    xhat[:2] = y[0]
    for a, b in zip(sent, sent[1:], strict=False):
        m = b - a
        traj = kf.correct_gap(xhat, u[a * N : b * N], None, y[b], N, y[a])
        if a >= 20:  # past the start-up transient
            pred = tv.predict(xhat, u[a * N : b * N])
            _, posts = kf.pattern(N, m, DELTA)
            for j in range(1, m + 1):
                e = truth[(a + j) * N] - traj[j * N]
                (out["silent"] if j < m else out["final"]).append(
                    float(e @ np.linalg.solve(posts[j - 1], e)))
                if j < m:
                    out["err"].append(float(np.sum((C @ e) ** 2)))
                    ep = C @ (truth[(a + j) * N] - pred[j * N])
                    out["err_tv"].append(float(np.sum(ep**2)))
        xhat = traj[-1]
    return out


def _pooled(kf: SilentSlotKF) -> dict[str, np.ndarray]:
    runs = [_model_run(s, kf) for s in SEEDS]
    return {k: np.concatenate([r[k] for r in runs]) for k in runs[0]}


@functools.cache
def _shipped() -> dict[str, np.ndarray]:
    return _pooled(SilentSlotKF.from_config(_system(**{
        "trigger.delta_s": DELTA, "trigger.max_silent": MAX_SILENT}), {"set_scale": 1.0}))


def test_the_filter_is_as_sure_as_it_is_right_at_silent_samples():
    """NEES of the full state (n = 4) at the silent samples and at the measurements: near
    n. The Gaussian stand-in for the set and the stationary prior are approximations
    (docs/paper-map.md), so the band is +-25 % of n, not the chi-square interval of
    independent samples; ignoring the set's spread, or shrinking it threefold, leaves it."""
    r = _shipped()
    n = 4
    assert len(r["silent"]) >= 1000  # silence is the usual case under (13)
    for what in ("silent", "final"):
        mean = r[what].mean()
        assert 0.75 * n <= mean <= 1.25 * n, f"mean NEES at the {what} samples {mean:.2f}"


def test_reading_silence_estimates_the_wheels_better_than_predicting_through_it():
    r = _shipped()
    assert r["err"].mean() < 0.95 * r["err_tv"].mean(), (r["err"].mean(), r["err_tv"].mean())


def test_a_filter_that_trusts_the_reference_as_a_measurement_is_caught():
    """The planted mistake: the set's spread left out (y-bar taken as y_j itself)."""
    system = _system(**{"trigger.delta_s": DELTA, "trigger.max_silent": MAX_SILENT})
    r = _pooled(SilentSlotKF.from_config(system, {"set_scale": 0.01}))
    assert r["silent"].mean() > 1.25 * 4


def test_with_no_silent_samples_it_is_the_tvdrkf():
    """m = 1, or a loss (y-bar None): (20) and (17) with K(N-bar), bit for bit."""
    system = _system()
    kf = plugins.build("estimator", system)
    assert isinstance(kf, SilentSlotKF) and isinstance(kf, plugins.SilentAwareEstimator)
    tv = TVDRKF(kf.model, kf.V, kf.W, kf.q_motor)
    rng = np.random.default_rng(3)
    x0 = rng.normal(size=kf.model.n)
    y = rng.normal(size=2)
    for L, y_bar in ((2, y), (6, None)):
        u = rng.normal(size=(L, 2))
        want = tv.predict(x0, u)
        want[-1] = tv.correct(want[-1], y, L)
        assert np.array_equal(kf.correct_gap(x0, u, None, y, 2, y_bar), want)


def test_set_covariance_is_the_uniform_discs():
    kf = SilentSlotKF.from_config(_system(**{"trigger.sigma_s": 0.5}), {"set_scale": 1.0})
    y_bar = np.array([3.0, 4.0])
    r2 = kf.delta + 0.5 * 25.0
    assert np.allclose(kf.set_cov(y_bar), r2 / 4 * np.eye(2))


@pytest.mark.parametrize("over, words", [
    ({"estimator.params.set_scale": 0.0}, ["set_scale", "> 0"]),
    ({"estimator.params.set_scale": "big"}, ["set_scale", "number"]),
    ({"estimator.params.gain": 1.0}, ["gain", "silent_kf", "set_scale"]),
])
def test_bad_parameters_are_named(over, words):
    cfg = load_config()
    with pytest.raises((ConfigError, plugins.PluginError)) as e:
        c = with_overrides(cfg, "e", {"estimator.kind": "silent_kf", **over})
        plugins.build("estimator", build_system(resolve_scenario(c, "e")))
    for w in words:
        assert w in str(e.value), str(e.value)


def test_it_refuses_a_sensor_trigger_whose_silence_it_cannot_read():
    cfg = with_overrides(load_config(), "e", {"estimator.kind": "silent_kf",
                                              "sensor_trigger.kind": "send_on_delta"})
    with pytest.raises(plugins.PluginError, match="petc"):
        plugins.build("estimator", build_system(resolve_scenario(cfg, "e")))


# -- in the loop -------------------------------------------------------------------------
def _recording_loop(seed: int, over: dict | None = None, lose=None) -> tuple[Loop, list]:
    system = _system(**(over or {}))
    lp = Loop(system, seed, lose_sample=lose)
    calls = []
    kf = lp.station.kf
    real = kf.correct_gap

    def spy(x0, u, d_scale, y, N, y_bar, mask=None):
        calls.append((len(u) // N, None if y_bar is None else tuple(y_bar), tuple(y)))
        return real(x0, u, d_scale, y, N, y_bar, mask)

    kf.correct_gap = spy
    return lp, calls


def test_the_station_reads_silence_only_where_nothing_was_lost():
    """With samples lost on purpose, every interval over a lost sample gets no y-bar, and
    every interval between consecutively numbered measurements gets the previous one's y."""
    lost = {k for k in range(5, 120) if k % 7 == 0}
    lp, calls = _recording_loop(1, {"network.sc.loss": 0.0}, lambda k: k in lost)
    lp.run(20.0)
    samples = {s.k: s for s in lp.samples}
    sent = sorted(k for k, s in samples.items() if s.sent)
    assert calls
    by_y = {}
    for m, y_bar, y in calls:
        by_y.setdefault(y, []).append((m, y_bar))
    checked_silent = checked_lost = 0
    for b in sent:
        if b in lost or samples[b].y not in by_y:
            continue
        got = by_y[samples[b].y]
        # the interval from the measurement before b that reached the station
        m, y_bar = got[-1]
        prev = b - m
        skipped = [k for k in sent if prev < k < b]
        if skipped:
            assert y_bar is None, f"y-bar given over lost sample(s) {skipped}"
            checked_lost += 1
        elif m > 1:
            assert y_bar == samples[prev].y
            checked_silent += 1
    assert checked_silent >= 10 and checked_lost >= 3, (checked_silent, checked_lost)


def test_a_late_measurement_brings_the_silence_in_retroactively():
    """Past NT the measurements overtake each other: the interval over a late one first
    goes without y-bar (its number is missing), and the re-run when it arrives corrects
    the same samples again with y-bar."""
    cfg = load_config()
    from wsn_ugv.app.soak.grid import axis_overrides

    over = axis_overrides(cfg, "e", "delay_mean", 0.4)
    over["network.sc.loss"] = 0.0
    lp, calls = _recording_loop(2, over)
    lp.run(25.0)
    assert lp.station.stats.out_of_order >= 3
    by_y = {}
    for _, y_bar, y in calls:
        by_y.setdefault(y, []).append(y_bar is not None)
    # A measurement first corrected with no y-bar and again (re-run) with one.
    retro = [y for y, seq in by_y.items() if len(seq) >= 2 and not seq[0] and any(seq[1:])]
    assert len(retro) >= 3, by_y


def test_e_half_is_e_with_silent_kf_and_sends_about_half_as_much():
    """The shipped scenario: e's network, noise and disturbance, the new estimator, and on
    the same seeds about half e's traffic with all runs completed (docs/table1.json's a-e
    do not include it; the README's Table 1 has its 20-seed column)."""
    from wsn_ugv.app.batch import run_jobs

    cfg = load_config()
    e, h = resolve_scenario(cfg, "e"), resolve_scenario(cfg, "e_half")
    assert h.cfg["estimator"]["kind"] == "silent_kf" and e.cfg["estimator"]["kind"] == "tvdrkf"
    assert h.cfg["network"] == e.cfg["network"] and h.cfg["noise"] == e.cfg["noise"]
    assert h.cfg["disturbance"] == e.cfg["disturbance"]
    assert (h.event_triggered, h.filter, h.network, h.noise, h.disturbance) == (True,) * 5
    jobs = [({}, s) for s in (1, 2, 3)]
    re_, rh = run_jobs(None, "e", jobs, 1), run_jobs(None, "e_half", jobs, 1)
    assert all(r["completed"] for r in re_ + rh)
    j4e = sum(r["J4"] for r in re_) / 3
    j4h = sum(r["J4"] for r in rh) / 3
    assert j4h < 0.6 * j4e, (j4h, j4e)
