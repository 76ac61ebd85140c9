"""Anti-windup of the PID and the AFC in a saturating scenario: back-calculation against a
closed loop typed here in numpy (eqs 7-8, RK4, the PID of eqs 13-16 with Astrom and Hagglund's
back-calculation), the windup it removes, the AFC's T' from the saturated and lagged command
against a recursion over the applied voltages, and the learning law held while saturated."""

import math

import numpy as np
import pytest

from twinrotor.closed_loop import simulate
from twinrotor.controllers.pid import back_calculation
from twinrotor.model.plant import Plant
from twinrotor.params import Config


def _typed_pid_loop(plant, cfg, n, aw):
    """The pid scheme on the ideal plant, typed: eqs (7)-(8) by RK4 at dt with u held, the PID
    of eq. (14) on the error (integral a forward sum including this sample, derivative the
    backward difference with its memory at the initial error), the feed-forward of eq. (16),
    u = sat(v), and with ``aw`` back-calculation I_{k+1} = I_k + dt (e_k + (u_k - v_k) / (Ki
    T_t)), T_t = sqrt(Kd / Ki). Returns the angles (n, 2) and the applied voltages (n, 2)."""
    p = plant
    ml2, mgl = p.m_h * p.l_cm**2, p.m_h * p.g * p.l_cm
    dt = cfg.value("sim.dt")
    kp = np.array([cfg.value("pid.kp_pitch"), cfg.value("pid.kp_yaw")])
    ki = np.array([cfg.value("pid.ki_pitch"), cfg.value("pid.ki_yaw")])
    kd = np.array([cfg.value("pid.kd_pitch"), cfg.value("pid.kd_yaw")])
    tt = np.sqrt(kd / ki)
    umax = np.array([p.u_p_max, p.u_y_max])
    r = np.array([cfg.value("sim.ref_pitch"), cfg.value("sim.ref_yaw")])

    def f(x, u):
        th, _, w1, w2 = x
        s, c = math.sin(th), math.cos(th)
        a1 = (p.K_pp * u[0] + p.K_py * u[1] - p.D_p * w1 - ml2 * w2 * w2 * s * c - mgl * c) / (
            p.J_p + ml2)
        a2 = (p.K_yp * u[0] + p.K_yy * u[1] - p.D_y * w2 + 2 * ml2 * s * c * w1 * w2) / (
            p.J_y + ml2 * c * c)
        return np.array([w1, w2, a1, a2])

    x = np.zeros(4)
    e_prev = r - x[:2]
    I = np.zeros(2)
    ang, us = np.empty((n, 2)), np.empty((n, 2))
    for k in range(n):
        e = r - x[:2]
        integral = I + e * dt
        v = kp * e + ki * integral + kd * (e - e_prev) / dt
        v[0] += mgl / p.K_pp * math.cos(x[0])
        u = np.clip(v, -umax, umax)
        I = integral + (dt * (u - v) / (ki * tt) if aw else 0.0)
        e_prev = e
        ang[k], us[k] = x[:2], u
        k1 = f(x, u)
        k2 = f(x + 0.5 * dt * k1, u)
        k3 = f(x + 0.5 * dt * k2, u)
        k4 = f(x + dt * k3, u)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ang, us


@pytest.mark.parametrize("aw", ["off", "back-calculation"])
def test_back_calculation_loop_equals_a_typed_loop(aw):
    """pid on the ideal plant with voltage limits of 14 V (pitch; the hover needs 12.4 V) and
    5 V (yaw), both saturating for about a second after the step: the angles and the applied
    voltages equal the typed loop's sample for sample (1e-9 rad, 1e-7 V) over 4 s."""
    plant = Plant().replace(u_p_max=14.0, u_y_max=5.0)
    cfg = Config(plant=plant).with_overrides({"sim.duration": 4.0, "pid.anti_windup": aw})
    run = simulate("pid", cfg)
    ang, us = _typed_pid_loop(plant, cfg, cfg.n_steps, aw != "off")
    assert np.mean(np.abs(us) >= [[14.0, 5.0]]) > 0.05  # it does saturate
    np.testing.assert_allclose(np.vstack([run["theta"], run["psi"]]).T, ang, atol=1e-9, rtol=0)
    np.testing.assert_allclose(np.vstack([run["u_theta"], run["u_psi"]]).T, us, atol=1e-7,
                               rtol=0)


def test_back_calculation_is_the_typed_update():
    """back_calculation equals ie + dt (e + (sat(v) - v) / (Ki T_t)) with T_t given, the rule
    sqrt(Kd / Ki) (Kp / Ki without a derivative), at least dt; no correction without Ki."""
    f = back_calculation()
    dt = 1e-3
    assert float(f(0.1, 0.2, 30.0, 24.0, [55, 30, 15], 0.5, dt)) == pytest.approx(
        0.1 + dt * (0.2 + (24 - 30) / (30 * 0.5)), rel=1e-15)
    assert float(f(0.1, 0.2, -30.0, 24.0, [55, 30, 15], 0.0, dt)) == pytest.approx(
        0.1 + dt * (0.2 + 6 / (30 * math.sqrt(15 / 30))), rel=1e-15)
    assert float(f(0.1, 0.2, 30.0, 24.0, [55, 30, 0], 0.0, dt)) == pytest.approx(
        0.1 + dt * (0.2 - 6 / (30 * 55 / 30)), rel=1e-15)
    assert float(f(0.1, 0.2, 30.0, 24.0, [55, 30, 15], 1e-9, dt)) == pytest.approx(
        0.1 + dt * (0.2 - 6 / (30 * dt)), rel=1e-15)
    assert float(f(0.1, 0.2, 30.0, 24.0, [55, 0, 15], 0.5, dt)) == pytest.approx(0.1 + dt * 0.2)
    assert float(f(0.1, 0.2, 10.0, 24.0, [55, 30, 15], 0.5, dt)) == pytest.approx(0.1 + dt * 0.2)


def _windup_config(aw):
    """--rig quanser with a 14 V pitch amplifier: the rise from the stop saturates for 0.4 s."""
    return Config.rig("quanser").with_overrides({"plant.u_p_max": 14.0, "pid.anti_windup": aw,
                                                 "sim.duration": 12.0})


def test_anti_windup_removes_the_overshoot_of_windup():
    """On the rig with a 14 V pitch amplifier, the integral winding up during the rise from the
    stop overshoots the 20 deg step by about a third without anti-windup; conditional
    integration and back-calculation each leave less than a tenth of that."""
    over = {aw: simulate("pid", _windup_config(aw), log=False).metrics["pitch_overshoot"]
            for aw in ("off", "on", "back-calculation")}
    assert over["off"] > 20
    assert over["on"] < 0.1 * over["off"] and over["back-calculation"] < 0.1 * over["off"]


def _afc_torque(r, K):
    """The AFC's T' from the log: D' + IN alpha' + the feed-forward torque it subtracted."""
    return np.vstack([r["dest_theta"] + r["IN_theta"] * r["alpha_est_theta"],
                      r["dest_psi"] + r["IN_psi"] * r["alpha_est_psi"]])


def _lag(x, a, K, delay=0):
    """K_nom times v_k = a v_{k-1} + (1 - a) x_{k-1-delay} (x before t = 0: 0)."""
    x = np.hstack([np.zeros((2, delay)), x])[:, :x.shape[1]]
    out, v = np.empty_like(x), np.zeros(2)
    for k in range(x.shape[1]):
        out[:, k] = v
        v = a * v + (1 - a) * x[:, k]
    return K @ out


def test_afc_torque_under_io_delay_is_that_of_the_voltage_the_plant_holds():
    """With sim.io_delay = 2 (the plant holds the command of two samples ago) the AFC's T' on
    the rig is K_nom times its lag model over the commands delayed by 2 samples (1e-9 relative),
    the feed-forward it subtracts delayed alike; over the undelayed commands it would differ."""
    cfg = _windup_config("on").with_overrides({"sim.duration": 2.0, "sim.io_delay": 2})
    r = simulate("pid-afc", cfg)
    K = cfg.plant.K
    a = math.exp(-cfg.value("sim.dt") / cfg.value("actuator.tau_pitch"))
    u = np.vstack([r["u_theta"], r["u_psi"]])
    ff = np.r_[0.0, 0.0, 0.0, r["u_ff"][:-3]]  # before t = 0 unpowered
    T = _afc_torque(r, K) + np.outer(K[:, 0], ff)
    scale = np.max(np.abs(T))
    assert np.max(np.abs(T - _lag(u, a, K, delay=2))) < 1e-9 * scale
    assert np.max(np.abs(T - _lag(u, a, K))) > 1e-2 * scale


@pytest.mark.parametrize("delay", [0, 1])
def test_afc_estimate_reads_the_saturated_lagged_command_and_learning_holds(delay):
    """pid-afc-il on the rig, saturating, with 0 and 1 sample of I/O delay: the AFC's T' (D' + IN
    alpha' + the feed-forward torque it subtracted, from the log) equals K_nom times the lag
    model run here over the *applied* voltages held by the plant (1e-9 relative), not over the
    unsaturated command; with anti-windup on the learnt IN does not move at the samples after
    one whose held command saturated, and without it, it does."""
    cfg = _windup_config("on").with_overrides({"sim.duration": 3.0, "sim.io_delay": delay})
    r = simulate("pid-afc-il", cfg)
    K = cfg.plant.K
    a = math.exp(-cfg.value("sim.dt") / cfg.value("actuator.tau_pitch"))
    u = np.vstack([r["u_theta"], r["u_psi"]])
    v_cmd = np.vstack([r["u_pid_theta"] + r["u_ff"], r["u_pid_psi"]]) + np.vstack(
        [r["u_afc_theta"], r["u_afc_psi"]])
    ff_held = np.r_[np.zeros(1 + delay), r["u_ff"][:-1 - delay]]  # unpowered before t = 0
    T = _afc_torque(r, K) + np.outer(K[:, 0], ff_held)
    sat = np.abs(u[0]) >= 14.0 - 1e-12
    assert sat.mean() > 0.05
    scale = np.max(np.abs(T))
    assert np.max(np.abs(T - _lag(u, a, K, delay))) < 1e-9 * scale
    assert np.max(np.abs(T - _lag(v_cmd, a, K, delay))) > 1e-2 * scale
    # the step at sample k (IN[k] -> IN[k + 1]) reads whether the command the plant held over
    # the previous sample, k - 1 - delay, saturated
    n = 2 + delay
    step = np.diff(r["IN_theta"])[n - 1:]
    assert np.all(step[sat[:-n]] == 0.0) and np.any(step[~sat[:-n]] != 0.0)
    off = simulate("pid-afc-il", cfg.with_overrides({"pid.anti_windup": "off"}))
    sat_off = np.abs(off["u_theta"]) >= 14.0 - 1e-12
    assert np.any(np.diff(off["IN_theta"])[n - 1:][sat_off[:-n]] != 0.0)
