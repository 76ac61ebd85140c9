"""A well-posed jerk and the AFC's timing: the band-limited jerk against the closed-form derivative
of a Butterworth step response, its convergence as dt -> 0, the zero-delay AFC's algebraic loop
solved exactly (against the logged signals and against the undisturbed run), AFC substeps, and the
stability ranges of the sample map against the blockwise loop."""

import math

import numpy as np
import pytest

import twinrotor as tr
from twinrotor.layout import Layout
from twinrotor.metrics import METRICS, metric_function


def _jerk_run(alpha, dt, bw, t0=0.0):
    """Feed the jerk metric an acceleration sequence (both axes) and return its log and RMS."""
    from twinrotor.params import Config

    cfg = Config().with_overrides({"sim.dt": dt, "metrics.jerk_bandwidth": bw, "metrics.jerk_t0": t0,
                                   "sim.duration": dt * len(alpha)})
    m = METRICS["jerk"]
    keys = ["sim.dt", "sim.duration", "metrics.jerk_bandwidth", "metrics.jerk_t0"] + [d.key for d in m.derived]
    L = Layout(keys)
    P = [cfg.value(k) if k in ("sim.dt", "sim.duration", "metrics.jerk_bandwidth", "metrics.jerk_t0")
         else next(d for d in m.derived if d.key == k).fn(cfg) for k in keys]
    f_init, f = metric_function((m,), L)
    acc = np.array(f_init()["acc0"]).ravel()
    logs = []
    for k, a in enumerate(alpha):
        acc, lg = f(acc, k, [0, 0], [1, 1], [0, 0], [0, 0], [0, 0], [a, a], [0, 0, 0, 0], P)
        acc = np.array(acc).ravel()
        logs.append(float(np.array(lg)[0, 0]))
    from twinrotor.metrics import finalize

    rec = finalize((m,), acc, (1, 1), (0, 0), dt, len(alpha))
    return np.array(logs), rec["pitch_jerk_rms"]


def test_band_limited_jerk_equals_butterworth_step_response_derivative():
    """A step of the acceleration (0 -> 1 rad/s^2 at sample 10): the logged band-limited jerk is
    the derivative of the 2nd-order Butterworth step response, (w / sqrt(1 - z^2)) e^(-z w t)
    sin(w sqrt(1 - z^2) t), z = 1/sqrt(2), at every sample (1e-9), and its RMS over the window
    t >= t0 is the RMS of those samples (1e-12)."""
    dt, bw = 1e-3, 20.0
    alpha = np.r_[np.zeros(10), np.ones(990)]
    j, rms = _jerk_run(alpha, dt, bw)
    w, z = 2 * math.pi * bw, 1 / math.sqrt(2)
    wd = w * math.sqrt(1 - z * z)
    t = np.clip((np.arange(1000) - 10) * dt, 0.0, None)  # time since the step (held from sample 10)
    ref = w / math.sqrt(1 - z * z) * np.exp(-z * w * t) * np.sin(wd * t)
    np.testing.assert_allclose(j, ref, atol=1e-9)
    assert rms == pytest.approx(np.sqrt(np.mean(j[1:] ** 2)), rel=1e-12)
    j2, rms2 = _jerk_run(alpha, dt, bw, t0=0.5)
    assert rms2 == pytest.approx(np.sqrt(np.mean(j2[500:] ** 2)), rel=1e-12)
    j0, rms0 = _jerk_run(alpha, dt, 0.0)
    assert j0[10] == pytest.approx(1 / dt) and rms0 == pytest.approx(np.sqrt(1 / dt**2 / 999), rel=1e-12)


def test_jerk_converges_when_band_limited_and_not_per_sample():
    """PID under the pulse disturbance at dt = 1, 0.5, 0.25, 0.1 ms: the 20 Hz band-limited jerk
    RMS changes by less than 2 % from 0.25 to 0.1 ms on both axes, the per-sample one by more than
    30 % (it grows like dt^-1/2)."""
    out = {}
    for bw in (0.0, 20.0):
        for dt in (2.5e-4, 1e-4):
            m = tr.simulate("pid", {"disturbance.kind": "pulse", "sim.dt": dt, "sim.duration": 10.0,
                                    "metrics.jerk_bandwidth": bw}, log=False).metrics
            out[(bw, dt)] = m
    for ax in ("pitch", "yaw"):
        a, b = out[(20.0, 2.5e-4)][f"{ax}_jerk_rms"], out[(20.0, 1e-4)][f"{ax}_jerk_rms"]
        assert abs(b - a) / a < 0.02, (ax, a, b)
        a, b = out[(0.0, 2.5e-4)][f"{ax}_jerk_rms"], out[(0.0, 1e-4)][f"{ax}_jerk_rms"]
        assert (b - a) / a > 0.30, (ax, a, b)


def _free(cfg):
    return {**cfg, "plant.u_p_max": 1e12, "plant.u_y_max": 1e12}


def test_zero_delay_afc_solves_its_algebraic_loop():
    """afc.delay = 0: the logged D' equals K u - IN alpha - K [u_ff, 0] of the *same* sample,
    from the logged voltages and the plant's acceleration at that sample (1e-9 N m): the command
    is the solution of the loop's algebraic equation, not a guess."""
    r = tr.simulate("pid-afc", _free({"disturbance.kind": "pulse", "afc.delay": 0,
                                      "sim.duration": 3.0}))
    P = tr.Config().plant
    tau = P.K @ np.vstack([r["u_theta"], r["u_psi"]])
    ff = P.K[:, [0]] * r["u_ff"][None, :]
    alpha = np.vstack([r["alpha_theta"], r["alpha_psi"]])
    IN = np.vstack([r["IN_theta"], r["IN_psi"]])
    dest = tau - ff - IN * alpha
    np.testing.assert_allclose(np.vstack([r["dest_theta"], r["dest_psi"]]), dest, atol=1e-9)


def test_zero_delay_afc_with_true_inertia_cancels_the_disturbance():
    """afc.delay = 0 with IN the true effective inertia at theta = 0 and WF = 1: the AFC cancels
    every torque but the PID's, so the run under the pulse disturbance equals the undisturbed run
    (states to 1e-9 while the pitch stays near 0; here over a 2 deg step), whatever the gains."""
    J = tr.Config().plant.inertia(0.0)
    base = _free({"afc.delay": 0, "afc.inertia_pitch": float(J[0]), "afc.inertia_yaw": float(J[1]),
                  "sim.ref_pitch": math.radians(2.0), "sim.ref_yaw": math.radians(2.0),
                  "sim.duration": 4.0})
    quiet = tr.simulate("pid-afc", {**base, "disturbance.kind": "none"})
    loud = tr.simulate("pid-afc", {**base, "disturbance.kind": "pulse", "disturbance.gain": 0.2})
    assert np.max(np.abs(loud["d_theta"])) > 1.9
    # the yaw inertia varies as cos^2(theta): at 2 deg the cancellation is exact to ~1e-3 of it
    np.testing.assert_allclose(loud.states, quiet.states, atol=2e-6)


def test_substeps_one_is_the_default_loop_and_more_stay_stable_below_two():
    """afc.substeps = 1 is bit for bit the default loop; with 4 substeps the AFC's upper stable
    IN/J stays 2 (one substep old: the pole 1 - IN/J per substep) while the lower edge moves, and a
    run inside the range settles as the linear model says."""
    from twinrotor.analysis import inertia_model, inertia_ratio_range

    a = tr.simulate("pid-afc", {"disturbance.kind": "sine", "sim.duration": 2.0}, log=False)
    b = tr.simulate("pid-afc", {"disturbance.kind": "sine", "sim.duration": 2.0, "afc.substeps": 1},
                    log=False)
    assert a.metrics == b.metrics
    cfg = tr.Config().with_overrides({"afc.substeps": 4})
    rr = inertia_ratio_range(model=inertia_model(cfg, 0.0, "pid-afc"), axis="both")
    assert rr.high == pytest.approx(2.0, rel=1e-3) and 0 < rr.low < 0.1
    m = tr.simulate("pid-afc", {"afc.substeps": 4, "afc.inertia_scale": 1.8,
                                "disturbance.kind": "pulse"}, log=False).metrics
    assert m["pitch_settled"] and m["yaw_settled"] and not m["diverged"]


def test_sample_map_range_equals_blockwise_range():
    """The IN/J range from the Jacobian of the whole sample map equals the one from the blockwise
    interconnection of plant, sensor and controller models (1e-6), for the default PID-AFC."""
    from twinrotor.analysis import inertia_model, inertia_ratio_range
    from twinrotor.analysis.afc_stability import sample_inertia_model

    a = inertia_ratio_range(model=inertia_model(tr.Config(), 0.0), axis="both")
    b = inertia_ratio_range(model=sample_inertia_model(tr.Config(), 0.0), axis="both")
    assert b.low == pytest.approx(a.low, rel=1e-6) and b.high == pytest.approx(a.high, rel=1e-6)


def test_zero_delay_afc_has_no_upper_inertia_limit():
    """afc.delay = 0: the linearised loop is stable from IN/J of about 0.018 up to the end of the
    scan (5); the nonlinear run at IN/J = 3, unstable with the one-sample delay, settles."""
    from twinrotor.analysis import inertia_model, inertia_ratio_range

    cfg = tr.Config().with_overrides({"afc.delay": 0})
    rr = inertia_ratio_range(model=inertia_model(cfg, 0.0, "pid-afc"), axis="both")
    assert rr.high is None and 0.01 < rr.low < 0.03
    m = tr.simulate("pid-afc", {"afc.delay": 0, "afc.inertia_scale": 3.0}, log=False).metrics
    assert m["pitch_settled"] and not m["diverged"]
    m1 = tr.simulate("pid-afc", _free({"afc.inertia_scale": 3.0, "sim.duration": 5.0}), log=False).metrics
    assert m1["diverged"]


@pytest.mark.parametrize("name, over", [
    ("pid-afc", {}), ("pid-afc", {"afc.inertia_scale": 2.5}), ("st-pid-afc", {}),
    ("pid-afc-fl", {"sim.io_delay": 2}), ("pid-afc-rls", {"afc.inertia_scale": 0.3})])
def test_sample_map_radius_equals_blockwise_radius(name, over):
    """A run's stability check reads the spectral radius of the loop's own sample map at the
    configured IN (diagnostics.STABLE_RADIUS): it equals the radius of the blockwise
    interconnection (python-control's loop model) to 1e-12, stable and unstable settings alike,
    on the rig's configuration (encoders, lag) and the default one."""
    from twinrotor.analysis import inertia_model
    from twinrotor.analysis.afc_stability import sample_inertia_model

    for base in (tr.Config(), tr.Config.rig("quanser")):
        cfg = base.with_overrides(over)
        theta0 = cfg.value("sim.theta0")
        im, sm = inertia_model(cfg, theta0, name), sample_inertia_model(cfg, theta0, name)
        r_block = np.max(np.abs(np.linalg.eigvals(im.matrix(im.IN_config))))
        r_sample = np.max(np.abs(np.linalg.eigvals(sm.matrix(sm.IN_config))))
        assert abs(r_sample - r_block) < 1e-12, (name, over, r_sample, r_block)

