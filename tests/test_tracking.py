"""Tracking metrics of a moving reference: error RMS and maximum over a window, delay and
amplitude ratio of a periodic reference, the step metrics of each transition.

References: numpy computations from the logged signals of the same run (``ref_theta``, ``theta``,
``t``): the window's error, a least-squares fit of y = a r(t - d) + c over a grid of delays, each
transition's rise time, overshoot and settling time found by scanning its samples; and the
single-step metrics of the step reference, which a transition at t = 0 must reproduce.
"""

import math

import numpy as np
import pytest

from twinrotor.closed_loop import closed_loop, simulate
from twinrotor.errors import TwinrotorInputError
from twinrotor.metrics import MAX_TRANSITIONS, METRICS
from twinrotor.params import Config

AXES = (("pitch", "theta"), ("yaw", "psi"))


def _window(t, dt, t0, t1):
    inside = t >= t0 - 0.5 * dt
    if t1 > 0:
        inside &= t <= t1 + 0.5 * dt
    return inside


def _transitions(t, y, r, y0, dt, band, threshold):
    """Each transition's (rise time, overshoot %, settling time, settled) from the samples."""
    prev = np.concatenate(([y0], r[:-1]))
    starts = np.flatnonzero(np.abs(r - prev) > threshold)
    out = []
    for n, k in enumerate(starts):
        end = starts[n + 1] if n + 1 < len(starts) else len(t)
        size = r[k] - prev[k]
        prog = np.sign(size) * (y[k:end] - prev[k])
        tt = t[k:end]
        i10 = np.flatnonzero(prog >= 0.1 * abs(size))
        i90 = np.flatnonzero(prog >= 0.9 * abs(size))
        t_end = end * dt
        t10 = tt[i10[0]] if i10.size else t[k]
        rise = tt[i90[0]] - t10 if i90.size else t_end - t10
        over = max(0.0, (prog.max() - abs(size)) / abs(size) * 100.0)
        outside = np.flatnonzero(np.abs(r[k:end] - y[k:end]) > band * abs(size))
        settling = tt[outside[-1]] + dt - t[k] if outside.size else 0.0
        settled = not (outside.size and outside[-1] == end - k - 1)
        out.append((rise, over, settling, settled))
    return out


def _check_transitions(res, threshold=math.radians(0.5)):
    """Every transition metric of both axes against :func:`_transitions`; returns the counts."""
    cfg = res.config
    dt, band = cfg.value("sim.dt"), cfg.value("sim.settle_band")
    counts = []
    for ax, sig in AXES:
        y0 = res[sig][0]  # the run starts at rest at the start angle
        tr = _transitions(res.t, res[sig], res[f"ref_{sig}"], y0, dt, band, threshold)
        m = {k[len(ax) + 1:]: v for k, v in res.metrics.items() if k.startswith(ax + "_")}
        assert m["transitions"] == len(tr)
        assert m["transitions_settled"] == sum(s for *_, s in tr)
        counts.append(len(tr))
        for i, name in enumerate(("rise_time", "overshoot", "settling")):
            vals = [x[i] for x in tr]
            tol = 1e-9 if name == "overshoot" else dt + 1e-9  # % exactly; times to a sample
            assert m[f"{name}_median"] == pytest.approx(np.median(vals[:MAX_TRANSITIONS]),
                                                        abs=tol), (ax, name)
            assert m[f"{name}_worst"] == pytest.approx(max(vals), abs=tol), (ax, name)
    return counts


def test_tracking_error_over_the_window_against_numpy():
    """track_rms and track_max of both axes equal the RMS and the largest |ref - angle| of the
    logged samples in [metrics.track_t0, metrics.track_t1], to 1e-12 rad; with track_t1 = 0 the
    window runs to the end of the run."""
    base = {"sim.duration": 12.0, "ref.kind_pitch": "square", "ref.period_pitch": 6.0,
            "ref.kind_yaw": "sine", "ref.period_yaw": 5.0}
    for t0, t1 in ((2.5, 9.0), (4.0, 0.0)):
        res = simulate("pid", base | {"metrics.track_t0": t0, "metrics.track_t1": t1})
        dt = res.config.value("sim.dt")
        inside = _window(res.t, dt, t0, t1)
        assert inside.sum() == round(((t1 or 12.0 - dt) - t0) / dt) + 1
        for ax, sig in AXES:
            e = (res[f"ref_{sig}"] - res[sig])[inside]
            assert res.metrics[f"{ax}_track_rms"] == pytest.approx(np.sqrt(np.mean(e * e)),
                                                                   rel=1e-12, abs=1e-15)
            assert res.metrics[f"{ax}_track_max"] == pytest.approx(np.abs(e).max(),
                                                                   rel=1e-12, abs=1e-15)


def test_sine_delay_and_amplitude_ratio_against_a_least_squares_fit():
    """On a sine reference the first-harmonic delay and amplitude ratio equal the delay d and gain
    a > 0 of the least-squares fit y = a r(t - d) + c over the same whole periods (the reference's own
    formula shifted; d on a grid of one sample): d to 2 samples, a to 1e-3 relative. The fit is
    not trivial: the delay is more than 10 samples."""
    period, amp = 4.0, math.radians(8.0)
    res = simulate("pid", {"sim.duration": 18.0, "ref.kind_pitch": "sine", "metrics.tracking": "full",
                           "ref.period_pitch": period, "ref.amplitude_pitch": amp,
                           "ref.phase_pitch": 0.3, "metrics.track_t0": 6.0})
    dt = res.config.value("sim.dt")
    w = 2 * math.pi / period
    t = res.t
    sel = (t >= 6.0 - 0.5 * dt) & (t < 6.0 + 3 * period - 0.5 * dt)  # 3 whole periods
    y, ts = res["theta"][sel], t[sel]
    best = None
    for d in np.arange(0.0, period, dt):
        rd = amp * np.sin(w * (ts - d) + 0.3)
        A = np.column_stack((rd, np.ones_like(rd)))
        coef, rss, *_ = np.linalg.lstsq(A, y, rcond=None)
        if coef[0] > 0 and (best is None or rss[0] < best[0]):  # a < 0 is d + period / 2
            best = (rss[0], d, coef[0])
    _, d_fit, a_fit = best
    delay, ratio = res.metrics["pitch_track_delay"], res.metrics["pitch_track_amplitude_ratio"]
    assert d_fit > 10 * dt
    assert abs(delay - d_fit) <= 2 * dt + 1e-12
    assert ratio == pytest.approx(a_fit, rel=1e-3)
    # the yaw reference is a step: not periodic, so NaN, and the run is not diverged
    assert math.isnan(res.metrics["yaw_track_delay"])
    assert math.isnan(res.metrics["yaw_track_amplitude_ratio"])
    assert not res.metrics["diverged"]


def test_square_wave_transitions_against_numpy():
    """A square wave of period 8 s over 20 s jumps at 0, 4, 8, 12 and 16 s: the count is the number
    of jumps in the logged reference (5), and each transition's rise time, overshoot and settling
    time, their medians and worst, match the scan of the logged samples (one sample for times,
    1e-9 for the overshoot in %). The yaw axis (a schedule of unequal steps) likewise."""
    res = simulate("pid", {"sim.duration": 20.0, "ref.kind_pitch": "square", "metrics.tracking": "full",
                           "ref.period_pitch": 8.0, "ref.kind_yaw": "steps",
                           "ref.schedule_yaw": "0:0.2,6:0.5,13:0.1"})
    jumps = np.abs(np.diff(np.concatenate(([res["theta"][0]], res["ref_theta"])))) > 1e-6
    assert jumps.sum() == 5
    assert _check_transitions(res) == [5, 3]
    assert res.metrics["pitch_overshoot_worst"] > 1.0  # the overshoots are not trivially 0


def test_more_transitions_than_slots():
    """With more transitions than the MAX_TRANSITIONS slots (a 1 s square wave over 10 s: 20),
    the count and the worst run over all of them and the median over the first MAX_TRANSITIONS
    (numpy from the logged samples, tolerances as above)."""
    res = simulate("pid", {"sim.duration": 10.0, "ref.kind_pitch": "square", "metrics.tracking": "full",
                           "ref.period_pitch": 1.0, "ref.amplitude_pitch": math.radians(3.0)})
    counts = _check_transitions(res)
    assert counts[0] == 20 > MAX_TRANSITIONS


def test_step_reference_one_transition_the_step_metrics_and_no_delay():
    """A schedule of one step (the default ``steps`` schedule, the step at t = 0) has one
    transition, the step: its overshoot and settling time equal ``overshoot`` and
    ``settling_time`` (to 1e-12), its rise time matches numpy; the delay and amplitude ratio are
    NaN (not applicable) and the run is not diverged. With the ``step`` kind itself (or
    ``metrics.tracking = basic``) the per-transition outputs are NaN too: not in that loop."""
    res = simulate("pid-afc", {"sim.duration": 10.0, "ref.kind_pitch": "steps",
                               "ref.kind_yaw": "steps", "metrics.tracking": "full"})
    plain = simulate("pid-afc", {"sim.duration": 10.0}).metrics
    assert not plain["diverged"] and math.isnan(plain["pitch_transitions"])
    assert plain["pitch_overshoot"] == res.metrics["pitch_overshoot"]
    m = res.metrics
    assert not m["diverged"]
    for ax, _ in AXES:
        assert m[f"{ax}_transitions"] == 1
        assert m[f"{ax}_overshoot_median"] == pytest.approx(m[f"{ax}_overshoot"], abs=1e-12)
        assert m[f"{ax}_settling_median"] == pytest.approx(m[f"{ax}_settling_time"], abs=1e-12)
        assert m[f"{ax}_transitions_settled"] == float(m[f"{ax}_settled"])
        assert math.isnan(m[f"{ax}_track_delay"]) and math.isnan(m[f"{ax}_track_amplitude_ratio"])
    _check_transitions(res)


def test_compiled_loop_agrees_with_the_vm_on_the_tracking_metrics():
    """The compiled loop (SIMD lanes) gives the VM's tracking metrics to 1e-9 relative on a square
    and a sine reference (the lanes' trigonometry differs from the VM's by ~1e-13)."""
    from twinrotor.codegen.loop import compiled_loop

    cfg = Config().with_overrides({"sim.duration": 10.0, "ref.kind_pitch": "square",
                                   "metrics.tracking": "full", "ref.period_pitch": 3.0, "ref.kind_yaw": "sine",
                                   "ref.period_yaw": 2.5, "metrics.track_t0": 1.0})
    vm = simulate("pid", cfg, log=False).metrics
    loop = closed_loop("pid", cfg)
    P = loop.vector(cfg)
    z = compiled_loop(loop).run(P[None, :])[0]
    c = loop.metrics_of(z, P)
    outs = [o.name for nm in ("tracking", "harmonic", "transitions") for o in METRICS[nm].outputs]
    keys = [f"{ax}_{o}" for ax, _ in AXES for o in outs]
    assert len(keys) == 2 * 12
    for k in keys:
        assert c[k] == pytest.approx(vm[k], rel=1e-9, abs=1e-12, nan_ok=True), k


def test_window_validation_names_the_key():
    """A tracking window that ends before it starts, or starts after the run, is refused with the
    key in the message."""
    with pytest.raises(TwinrotorInputError, match="metrics.track_t1"):
        simulate("pid", {"sim.duration": 5.0, "metrics.track_t0": 3.0, "metrics.track_t1": 2.0})
    with pytest.raises(TwinrotorInputError, match="metrics.track_t0"):
        simulate("pid", {"sim.duration": 5.0, "metrics.track_t0": 6.0})
