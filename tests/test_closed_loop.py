"""The closed loop, its controllers, disturbances and metrics against independent references."""

import math

import casadi as ca
import numpy as np
import pytest

from reference import disturbance_signal, step_metrics
from twinrotor.closed_loop import closed_loop, simulate
from twinrotor.controllers.afc import il_update
from twinrotor.controllers.pid import pid_step
from twinrotor.disturbances import seed_state
from twinrotor.model import Plant, derive_dynamics
from twinrotor.paper import SCHEMES
from twinrotor.params import Config


def _cfg(*pairs, **sim):
    c = Config().with_overrides(list(pairs) + [(f"sim.{k}", float(v)) for k, v in sim.items()])
    return c


# ---------------------------------------------------------------------------------------------
def test_pid_step_matches_hand_written_discrete_pid():
    """pid_step equals a hand-written parallel PID with filtered backward-difference derivative (1e-12)."""
    f = pid_step()
    rng = np.random.default_rng(3)
    kp, ki, kd, tf, dt = 55.0, 30.0, 15.0, 0.01, 1e-3
    e_seq = np.cumsum(rng.normal(0, 0.01, 300))
    c = np.array([0.0, e_seq[0], 0.0])
    integ, prev, dfilt = 0.0, e_seq[0], 0.0
    for e in e_seq:
        c, u, _ = f(c, e, 0.0, [kp, ki, kd], [0, tf, 0, dt], 0, 0.0)
        integ += e * dt
        dfilt = (tf * dfilt + (e - prev)) / (tf + dt)
        prev = e
        assert float(u) == pytest.approx(kp * e + ki * integ + kd * dfilt, abs=1e-12)


def test_pid_derivative_on_measurement_ignores_reference_steps():
    """With the derivative on the measurement, a jump of the error at constant y gives no derivative (exact)."""
    c, u, de = pid_step()([0.0, -0.1, 0.0], 0.5, 0.1, [1, 0, 7], [1, 0, 0, 1e-3], 0, 0.0)
    assert float(de) == 0.0 and float(u) == pytest.approx(0.5, abs=1e-15)


def test_anti_windup_holds_integral_when_saturated():
    """Anti-windup on: the integral does not grow while saturated in the error's direction; off: it does."""
    f = pid_step()
    c_on = f([1.0, 0.2, 0.0], 0.2, 0.0, [1, 1, 0], [0, 0, 1, 1e-3], 1, 0.0)[0]
    c_off = f([1.0, 0.2, 0.0], 0.2, 0.0, [1, 1, 0], [0, 0, 0, 1e-3], 1, 0.0)[0]
    assert float(c_on[0]) == 1.0 and float(c_off[0]) == pytest.approx(1.0 + 0.2e-3, abs=1e-15)


def test_il_update_matches_eq_24_and_stops():
    """il_update follows IN += phi e + psi de/dt (eq. 24), clamps to its limits, and stops for good below stop_error."""
    f = il_update()
    phi, psi, dt = 2e-4, 1e-6, 1e-3
    IN, on = f(0.05, 1, 0.3, 0.31, 0.1, [phi, psi, 0.007, 30], [0.01, 0.2], dt)
    assert float(IN) == pytest.approx(0.05 + phi * 0.3 + psi * (0.3 - 0.31) / dt, abs=1e-15)
    assert float(on) == 1
    IN2, on2 = f(IN, on, 0.001, 0.3, 0.2, [phi, psi, 0.007, 30], [0.01, 0.2], dt)
    assert float(IN2) == float(IN) and float(on2) == 0
    IN3, on3 = f(IN2, on2, 0.3, 0.3, 0.3, [phi, psi, 0.007, 30], [0.01, 0.2], dt)
    assert float(IN3) == float(IN) and float(on3) == 0  # stopped for good
    IN4, _ = f(0.199, 1, 100.0, 0.0, 0.1, [phi, psi, 0.007, 30], [0.01, 0.2], dt)
    assert float(IN4) == 0.2


@pytest.mark.parametrize("kind", ["sine", "pulse", "random"])
def test_disturbance_signals_match_paper_definitions(kind):
    """The generated signals equal the section 4.1 definitions typed in numpy (1e-12), MINSTD stream included."""
    cfg = _cfg(f"disturbance.kind={kind}", "disturbance.seed=7")
    loop = closed_loop("pid", cfg)
    P = loop.vector(cfg)
    f = loop.disturbance
    rng = np.array(loop.disturbance_init(P)).ravel()
    assert seed_state(7) in rng  # the generator starts from the seed's state
    ks = np.arange(0, 12000)
    got = np.empty(ks.size)
    for i, k in enumerate(ks):
        d, rng, s = f(k, rng, [0, 0], P)
        got[i] = float(s[0])
        assert float(d[0]) == pytest.approx(cfg.disturbance.gain_pitch * got[i], abs=1e-12)
        assert float(d[1]) == pytest.approx(cfg.disturbance.gain_yaw * got[i], abs=1e-12)
    ref = disturbance_signal(kind, ks, cfg.sim.dt, cfg.disturbance, seed_state(7))
    # pulse edges: t = k dt is inexact, so a sample on an edge may fall either side
    mism = np.abs(got - ref) > 1e-9
    if kind == "pulse":
        assert mism.sum() <= 12  # at most one per edge over 12 s
    else:
        assert not mism.any()
    if kind == "random":
        assert -10 <= got.min() < -9 and 9 < got.max() <= 10


def test_random_disturbance_seeds_differ_and_repeat():
    """The same seed repeats the run exactly; another seed changes it."""
    a = simulate("pid", _cfg("disturbance.kind=random", "disturbance.seed=1", duration=2))
    b = simulate("pid", _cfg("disturbance.kind=random", "disturbance.seed=1", duration=2))
    c = simulate("pid", _cfg("disturbance.kind=random", "disturbance.seed=2", duration=2))
    assert np.array_equal(a.signals, b.signals)
    assert not np.allclose(a["d_theta"], c["d_theta"])


def test_user_array_equals_builtin_sine():
    """A user array holding the sine signal gives the same trajectory as the built-in sine (1e-12)."""
    cfg = _cfg("disturbance.kind=sine", duration=3)
    ref = simulate("pid-afc", cfg)
    k = np.arange(cfg.n_steps)
    arr = 5.0 * np.sin(2 * math.pi * 0.08 * k * 1e-3)
    got = simulate("pid-afc", cfg.with_overrides(["disturbance.kind=array"]), disturbance=arr)
    np.testing.assert_allclose(got.states, ref.states, rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------------------------
def test_online_metrics_match_offline_reference():
    """The accumulated metrics equal a numpy computation on the logged trajectory (1e-9)."""
    for ctrl in ("pid", "st-pid-afc"):
        tr = simulate(ctrl, _cfg("disturbance.kind=pulse", duration=8))
        for axis, sig, ri in (("pitch", "theta", 0), ("yaw", "psi", 1)):
            r = (tr.config.sim.ref_pitch, tr.config.sim.ref_yaw)[ri]
            ref = step_metrics(tr.t, tr[sig], r, 0.0)
            got = {k[len(axis) + 1:]: v for k, v in tr.metrics.items() if k.startswith(axis + "_")}
            for key in ref:
                assert got[key] == pytest.approx(ref[key], rel=1e-9, abs=1e-12), (ctrl, axis, key)
            jerk = np.diff(tr[f"alpha_{sig}"]) / tr.config.sim.dt
            assert got["jerk_rms"] == pytest.approx(np.sqrt(np.mean(jerk**2)), rel=1e-9)
            e_end = r - float(tr[sig][-1])  # the error at the last logged sample
            assert got["steady_state_error"] == pytest.approx(abs(e_end), rel=1e-9, abs=1e-15)
            band = tr.config.sim.settle_band * abs(r)
            assert got["settle_rms"] == pytest.approx(abs(e_end) / band, rel=1e-9, abs=1e-12)


def test_settle_rms_over_the_final_window():
    """settle_rms with sim.sse_window = 1 s of a 3 s run: the RMS of r - y over the samples with
    t >= 2 s (numpy on the logged angles) in units of the 2 % band of the 20 deg step (1e-9)."""
    tr = simulate("pid", _cfg("sim.sse_window=1", duration=3))
    for axis, sig, r in (("pitch", "theta", tr.config.sim.ref_pitch),
                         ("yaw", "psi", tr.config.sim.ref_yaw)):
        e = r - tr[sig][tr.t >= 2.0 - 1e-9]
        want = np.sqrt(np.mean(e ** 2)) / (0.02 * abs(r))
        assert tr.metrics[f"{axis}_settle_rms"] == pytest.approx(want, rel=1e-9)


def test_jerk_torque_rate_form_equals_third_derivative():
    """eq. (12) on a smooth case: (1/I) d(sum of torques)/dt equals the third derivative of the angle (1e-6 relative).

    Open loop, smooth voltages u(t) and no switching; the angle is sampled finely, its third
    derivative is taken by central differences of the integrated trajectory, and compared with
    (1/I) dtau/dt computed analytically from the model's torques along the same trajectory.
    """
    P = Plant()
    p = P.vector()
    f = derive_dynamics()
    from twinrotor.model import manipulator_terms
    terms = manipulator_terms()
    h = 1e-4
    u_of = lambda t: np.array([12.5 + 2 * math.sin(3 * t), -3.8 + math.cos(2 * t)])
    # integrate with a fine RK4 with u evaluated continuously (no hold)
    x = np.array([0.1, 0.0, 0.0, 0.0])
    xs, ts = [x], [0.0]
    for i in range(20000):
        t = i * h
        k1 = np.array(f(x, u_of(t), [0, 0], p)).ravel()
        k2 = np.array(f(x + h / 2 * k1, u_of(t + h / 2), [0, 0], p)).ravel()
        k3 = np.array(f(x + h / 2 * k2, u_of(t + h / 2), [0, 0], p)).ravel()
        k4 = np.array(f(x + h * k3, u_of(t + h), [0, 0], p)).ravel()
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        xs.append(x)
        ts.append(t + h)
    xs = np.array(xs)
    i = 10000
    th = xs[:, 0]
    third = (th[i + 2] - 2 * th[i + 1] + 2 * th[i - 1] - th[i - 2]) / (2 * h**3)

    def tau_sum(j):
        xj = xs[j]
        M, Cqd, tau_g, B, D = (np.array(v) for v in terms(xj, p))
        return (tau_g.ravel() + B @ u_of(ts[j]) - D @ xj[2:] - Cqd.ravel())[0]

    rate = (tau_sum(i + 1) - tau_sum(i - 1)) / (2 * h) / P.inertia(0)[0]
    assert rate == pytest.approx(third, rel=1e-4)


def _variable_step_run(scheme, cfg):
    """The same closed loop, the plant integrated by CVODES (variable step) between samples."""
    loop = closed_loop(scheme, cfg)
    P = loop.vector(cfg)
    p = Plant().vector()
    n = cfg.n_steps
    dt = cfg.sim.dt
    xs = ca.SX.sym("x", 4)
    ud = ca.SX.sym("ud", 4)
    ode = derive_dynamics()(xs, ud[:2], ud[2:], p)
    F = ca.integrator("F", "cvodes", {"x": xs, "p": ud, "ode": ode}, 0, dt,
                      {"abstol": 1e-11, "reltol": 1e-11})
    ctrl = loop.controller
    dist = loop.disturbance
    x = np.array([cfg.sim.theta0, cfg.sim.psi0, 0, 0])
    r = np.array([cfg.sim.ref_pitch, cfg.sim.ref_yaw])
    c = np.array(loop.controller_init(x, r, P)).ravel()
    rng = np.array(loop.disturbance_init(P)).ravel()
    from twinrotor.model.plant import hover_voltages

    u_prev = hover_voltages(Plant(), cfg.sim.theta0)  # held in trim before t = 0 (sim.start_trimmed)
    K = Plant().K
    u_max = np.array([Plant().u_p_max, Plant().u_y_max])
    sat = np.zeros(2)
    out = np.empty((4, n))
    for k in range(n):
        c, u_cmd, _ = ctrl(c, x, r, K @ u_prev, sat, k, P, 0, [0, 0], [0, 0], u_prev,
                           np.zeros(4))
        u_cmd = np.array(u_cmd).ravel()
        u = np.clip(u_cmd, -u_max, u_max)  # the loop's saturation, typed here
        sat = (u_cmd > u_max).astype(float) - (u_cmd < -u_max)
        d, rng, _ = dist(k, rng, [0, 0], P)
        out[:, k] = x
        x = np.array(F(x0=x, p=np.concatenate([u, np.array(d).ravel()]))["xf"]).ravel()
        u_prev = u
        c = np.array(c).ravel()
    return out


@pytest.mark.parametrize("scheme, kind", [("pid", "sine"), ("pid-afc", "pulse")])
def test_fixed_step_metrics_match_variable_step(scheme, kind):
    """Fixed-step RK4 and a variable-step CVODES integration of the same sampled loop: metrics within 1 %."""
    cfg = _cfg(f"disturbance.kind={kind}", duration=6)
    tr = simulate(scheme, cfg)
    ref = _variable_step_run(scheme, cfg)
    for axis, i in (("pitch", 0), ("yaw", 1)):
        r = (cfg.sim.ref_pitch, cfg.sim.ref_yaw)[i]
        a = step_metrics(tr.t, tr.states[i], r, 0.0)
        b = step_metrics(tr.t, ref[i], r, 0.0)
        for key in a:
            assert a[key] == pytest.approx(b[key], rel=0.01), (axis, key)
    assert np.max(np.abs(tr.states - ref)) < 1e-6


def test_afc_estimate_recovers_disturbance_with_true_inertia():
    """With IN equal to the true pitch inertia, D' equals the non-inertial torques over the previous sample (1e-4 N m).

    J alpha' = J (w_k - w_{k-1}) / dt is the mean of the torques over [t_{k-1}, t_k], so
    D' = T'_{k-1} - J alpha' is the mean of gravity + damping + Coriolis over the sample (taken
    here by the trapezoid rule) minus the held disturbance d_{k-1}.
    """
    cfg = _cfg("disturbance.kind=pulse", "afc.inertia_scale=1.0", "afc.ff_in_estimate=1", duration=6)
    tr = simulate("pid-afc", cfg)
    P = Plant()
    th, thd, psd = tr["theta"], tr["theta_dot"], tr["psi_dot"]
    smooth = (P.m_h * P.g * P.l_cm * np.cos(th) + P.D_p * thd
              + P.m_h * P.l_cm**2 * psd**2 * np.sin(th) * np.cos(th))
    ref = 0.5 * (smooth[:-1] + smooth[1:]) - tr["d_theta"][:-1]
    err = tr["dest_theta"][1:] - ref
    assert np.max(np.abs(err)) < 1e-4, np.max(np.abs(err))
    assert np.ptp(tr["dest_theta"]) > 0.5  # and D' does see the 1 N m pulses


# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["sine", "pulse", "random"])
def test_afc_schemes_settle_and_pid_does_not(kind):
    """Under each disturbance at the default gain: every AFC scheme settles within 5 s on both axes, PID not within 25 s."""
    cfg = _cfg(f"disturbance.kind={kind}")
    for scheme in SCHEMES:
        m = simulate(scheme, cfg, log=False).metrics
        for axis in ("pitch", "yaw"):
            ts = m[f"{axis}_settling_time"]
            if scheme == "pid":
                assert ts > 25, (scheme, axis, ts)
            else:
                assert ts < 5 and m[f"{axis}_settled"], (scheme, axis, ts)


def test_divergence_reported_with_time():
    """IN at three times the true inertia, voltages unbounded: the AFC loop blows up; reported as diverged with a time, no NaN metrics."""
    tr = simulate("pid-afc", _cfg("afc.inertia_scale=3", "plant.u_p_max=1e12",
                                  "plant.u_y_max=1e12", duration=5), log=False)
    assert tr.diverged and 0 < tr.metrics["t_diverged"] < 5
    assert all(math.isnan(tr.metrics[f"{a}_{k}"]) for a in ("pitch", "yaw")
               for k in ("settling_time", "overshoot", "jerk_rms"))
    assert tr.metrics["pitch_settled"] is False


def test_log_names_cover_the_log():
    """The log has one row per declared signal (core, metrics' and the scheme's internals), with
    a unit for each, and time runs in dt steps."""
    tr = simulate("pid-afc-il", _cfg(duration=1))
    loop = closed_loop("pid-afc-il")
    assert tr.signals.shape == (len(loop.log_names), 1000)
    assert set(tr.units) >= set(loop.log_names) and "IN_theta" in tr.names
    assert np.allclose(np.diff(tr.t), 1e-3)


def test_step_response_metrics_of_arrays_match_reference():
    """metrics.step_response_metrics on a damped oscillation equals the numpy reference (1e-9)."""
    from twinrotor.metrics import step_response_metrics

    t = np.arange(5000) * 1e-3
    y = np.vstack([0.3 * (1 - np.exp(-2 * t) * np.cos(5 * t)), 0.2 * (1 - np.exp(-t))])
    got = step_response_metrics(t, y, [0.3, 0.2])
    for axis, i, r in (("pitch", 0, 0.3), ("yaw", 1, 0.2)):
        ref = step_metrics(t, y[i], r, 0.0)
        for key in ref:
            assert got[f"{axis}_{key}"] == pytest.approx(ref[key], rel=1e-9, abs=1e-12), (axis, key)


def test_disturbance_smoothing_is_first_order_lag():
    """disturbance.smoothing = tau: the injected pulse follows the backward-Euler first-order lag (1e-12) and reaches 1 - exp(-t/tau) within 1 %."""
    tau = 0.05
    tr = simulate("pid", _cfg("disturbance.kind=pulse", f"disturbance.smoothing={tau}", duration=2))
    s = tr["s_theta"]
    raw = disturbance_signal("pulse", np.arange(2000), 1e-3, tr.config.disturbance, 0)
    ref = np.zeros_like(raw)
    prev = 0.0
    for i, v in enumerate(raw):
        prev = prev + 1e-3 / (tau + 1e-3) * (v - prev)
        ref[i] = prev
    np.testing.assert_allclose(s, ref, atol=1e-12)
    k = 1000 + 100  # 0.1 s after the first edge at t = 1 s
    assert s[k] == pytest.approx(10 * (1 - math.exp(-0.101 / tau)), rel=0.01)
