"""The model-based designs (lqr-i, mpc) against independent references: the design model against
the continuous linearisation typed here (eqs 7-8 at the hover trim at theta = 0, the rotor lag
v' = (u - v) / tau) discretised by scipy's matrix exponential; the LQR gain against scipy's DARE
on that typed model augmented with the integrals (and, with a weight on the command's rate, on a
second formulation in input increments); the Kalman gain against scipy's DARE of the typed
model augmented with the disturbance torques; the gain schedule's interpolation and its margins
at the grid trims; the back-calculation in a saturating run."""

import math

import numpy as np
import pytest
import scipy.linalg as sla

from twinrotor.closed_loop import closed_loop, simulate
from twinrotor.controllers.design import config_model, measurement_noise
from twinrotor.controllers.kalman import CHAIN
from twinrotor.controllers.lqr import GAIN_STATES, SCHEDULE_DEG, lqr_design, lqr_filter
from twinrotor.params import Config

_LAG = Config().with_overrides({"actuator.model": "lag", "actuator.tau_pitch": 0.05,
                                "actuator.tau_yaw": 0.03})


def _typed(P, tau, dt):
    """The continuous model at theta = 0 typed from eqs (7)-(8) (gravity's slope m g l_cm
    sin(0) = 0 and the rate products vanish at rest; inertias J + m l_cm^2) with the thrust lag,
    discretised by the matrix exponential (zero-order hold): (Ad, Bd, Gd) on [theta, psi,
    theta_dot, psi_dot, v_theta, v_psi], inputs u (V) and d (N m)."""
    Jp, Jy = P.J_p + P.m_h * P.l_cm ** 2, P.J_y + P.m_h * P.l_cm ** 2
    A = np.zeros((6, 6))
    A[0, 2] = A[1, 3] = 1.0
    A[2, 2], A[3, 3] = -P.D_p / Jp, -P.D_y / Jy
    A[2, 4:6] = np.array([P.K_pp, P.K_py]) / Jp
    A[3, 4:6] = np.array([P.K_yp, P.K_yy]) / Jy
    A[4, 4], A[5, 5] = -1.0 / tau[0], -1.0 / tau[1]
    B = np.zeros((6, 2))
    B[4, 0], B[5, 1] = 1.0 / tau[0], 1.0 / tau[1]
    G = np.zeros((6, 2))
    G[2, 0], G[3, 1] = 1.0 / Jp, 1.0 / Jy
    M = sla.expm(np.block([[A, B, G], [np.zeros((4, 10))]]) * dt)
    return M[:6, :6], M[:6, 6:8], M[:6, 8:10]


def _weights(cfg):
    v = cfg.value
    q = [v(f"lqr.q_{n}") for n in ("theta", "psi", "theta_dot", "psi_dot")]
    return q, [v("lqr.q_int_theta"), v("lqr.q_int_psi")], [v("lqr.r_pitch"), v("lqr.r_yaw")]


def test_design_model_is_the_typed_model_sampled():
    """The design model (ca.jacobian of the simulation's RK4 plant step with the lag, composed
    over the period) equals the typed continuous model's zero-order hold: at dt = 1 ms and over
    the MPC's 20 ms period, A, B and G to 1e-7 of their largest entry (RK4's error per step,
    (dt / tau)^5 / 120, is 3e-10 at the 30 ms lag)."""
    P = _LAG.plant
    for m in (1, 20):
        model = config_model(_LAG, 0.0, Ts=m * 0.001)
        Ad, Bd, Gd = _typed(P, (0.05, 0.03), m * 0.001)
        assert model.states == ("theta", "psi", "theta_dot", "psi_dot", "thrust_theta",
                                "thrust_psi")
        for got, ref in ((model.A, Ad), (model.B[0], Bd), (model.G, Gd)):
            np.testing.assert_allclose(got, ref, rtol=0, atol=1e-7 * np.abs(ref).max())


def test_lqr_gain_with_lag_states_equals_scipy_dare_on_the_typed_model():
    """lqr-i's gain designed with the lag states equals the discrete LQR of the typed model
    augmented with the angle-error integrals z+ = z + dt [theta, psi] (scipy's
    solve_discrete_are, the weights times dt) to 1e-6 of its largest entry, for the default and
    for other weights; with a weight s on the command's rate it equals the LQR of a second
    formulation (state [x, z, u_prev], input the increment du, cost on u_prev + du and s du^2 /
    dt) to 1e-6; the gain on the unused past commands is 0."""
    dt = _LAG.value("sim.dt")
    Ad, Bd, _ = _typed(_LAG.plant, (0.05, 0.03), dt)
    A = np.block([[Ad, np.zeros((6, 2))], [dt * np.eye(6)[:2], np.eye(2)]])
    B = np.vstack([Bd, np.zeros((2, 2))])
    plant_q = [GAIN_STATES.index(n) for n in GAIN_STATES if not n.startswith("c")]
    for over in ({}, {"lqr.q_theta": 5000.0, "lqr.q_psi_dot": 30.0, "lqr.r_yaw": 0.3,
                      "lqr.q_int_psi": 900.0}):
        cfg = _LAG.with_overrides(over)
        q, qi, r = _weights(cfg)
        Q = np.diag(q + [0.0, 0.0] + qi) * dt
        R = np.diag(r) * dt
        X = sla.solve_discrete_are(A, B, Q, R)
        K_ref = np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A)
        K = lqr_design(cfg).K
        assert K.shape == (2, len(GAIN_STATES))
        np.testing.assert_allclose(K[:, plant_q], K_ref, rtol=0, atol=1e-6 * np.abs(K_ref).max())
        assert np.all(K[:, [GAIN_STATES.index(c) for c in CHAIN]] == 0.0)
    # the command's rate weighted: u = u_prev + du, state [x, z, u_prev]
    s = np.array([0.002, 0.005])
    cfg = _LAG.with_overrides({"lqr.r_rate_pitch": s[0], "lqr.r_rate_yaw": s[1]})
    q, qi, r = _weights(cfg)
    Ae = np.block([[A, B], [np.zeros((2, 8)), np.eye(2)]])
    Be = np.vstack([B, np.eye(2)])
    R = np.diag(r) * dt
    Qe = sla.block_diag(np.diag(q + [0.0, 0.0] + qi) * dt, R)
    Re = R + np.diag(s) / dt
    Ne = np.vstack([np.zeros((8, 2)), R])
    X = sla.solve_discrete_are(Ae, Be, Qe, Re, s=Ne)
    Ke = np.linalg.solve(Re + Be.T @ X @ Be, Be.T @ X @ Ae + Ne.T)
    K_ref = np.hstack([Ke[:, :8], Ke[:, 8:] - np.eye(2)])  # u = -(Ke_x x + (Ke_u - I) u_prev)
    K = lqr_design(cfg).K
    got = np.hstack([K[:, plant_q], K[:, [GAIN_STATES.index("c1_theta"),
                                          GAIN_STATES.index("c1_psi")]]])
    np.testing.assert_allclose(got, K_ref, rtol=0, atol=1e-6 * np.abs(K_ref).max())


def test_io_delay_in_the_design_models():
    """With sim.io_delay = D the design holds the last commands: lqr-i's gain (D = 2 at 1 ms)
    equals scipy's DARE on the typed model augmented with the chain c1 = u_{k-1}, c2 = u_{k-2}
    driving the plant and the integrals (1e-6 of its largest entry); the MPC's model over its
    10 ms period with D = 3 splits the input into the previous period's command over the first
    3 ms and this period's over the rest, the typed model's zero-order holds of those intervals
    (1e-7); a delay beyond what a design holds is refused naming sim.io_delay."""
    from twinrotor.errors import TwinrotorInputError

    dt = 0.001
    cfg = _LAG.with_overrides({"sim.io_delay": 2})
    Ad, Bd, _ = _typed(cfg.plant, (0.05, 0.03), dt)
    # state [x (6), c1 (2), c2 (2), z (2)]: x+ = Ad x + Bd c2, c1+ = u, c2+ = c1, z+ = z + dt Cx
    A = np.zeros((12, 12))
    A[:6, :6], A[:6, 8:10] = Ad, Bd
    A[8:10, 6:8] = np.eye(2)
    A[10:12, :2], A[10:12, 10:12] = dt * np.eye(2), np.eye(2)
    B = np.zeros((12, 2))
    B[6:8] = np.eye(2)
    q, qi, r = _weights(cfg)
    Q = np.diag(q + [0.0] * 6 + qi) * dt
    R = np.diag(r) * dt
    X = sla.solve_discrete_are(A, B, Q, R)
    K_ref = np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A)
    K = lqr_design(cfg).K
    cols = [GAIN_STATES.index(n) for n in ("theta", "psi", "theta_dot", "psi_dot",
                                           "thrust_theta", "thrust_psi", "c1_theta", "c1_psi",
                                           "c2_theta", "c2_psi", "q_theta", "q_psi")]
    np.testing.assert_allclose(K[:, cols], K_ref, rtol=0, atol=1e-6 * np.abs(K_ref).max())
    assert lqr_design(cfg).model.n_past == 2
    # the MPC: 10 samples per period, the command arrives 3 samples into it
    model = config_model(_LAG.with_overrides({"sim.io_delay": 3}), 0.0, Ts=0.01)
    assert model.n_past == 1
    P = _LAG.plant
    A_first, B_first, _ = _typed(P, (0.05, 0.03), 0.003)
    A_rest, B_rest, _ = _typed(P, (0.05, 0.03), 0.007)
    for got, ref in ((model.B[1], A_rest @ B_first), (model.B[0], B_rest),
                     (model.A, A_rest @ A_first)):
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-7 * np.abs(ref).max())
    for name, over in (("lqr-i", {"sim.io_delay": 6}), ("mpc", {"sim.io_delay": 21})):
        with pytest.raises(TwinrotorInputError, match="sim.io_delay"):
            simulate(name, _LAG.with_overrides({**over, "sim.duration": 0.1}))


def test_kalman_gain_equals_scipy_dare_on_the_typed_model():
    """The filter's steady-state gain equals the one of the typed model augmented with the
    disturbance torques as a random walk (d+ = d), measured angles, process noise
    blockdiag(G S G' / dt, diag(dist^2) dt) with S = diag(torque^2), measurement noise the
    encoders' q^2 / 12 (q = 2 pi / counts): P from scipy's DARE of the dual, K = P C' (C P C' +
    R)^-1, to 1e-6 of its largest entry; R is the quantisation's variance itself (1e-15)."""
    cfg = _LAG.with_overrides({"lqr.kf_dist_pitch": 0.7, "lqr.kf_dist_yaw": 1.3,
                               "lqr.kf_torque_pitch": 0.02, "lqr.kf_torque_yaw": 0.005,
                               "sensor.counts_yaw": 4000})
    dt = cfg.value("sim.dt")
    Ad, _, Gd = _typed(cfg.plant, (0.05, 0.03), dt)
    Af = np.block([[Ad, Gd], [np.zeros((2, 6)), np.eye(2)]])
    C = np.hstack([np.eye(2), np.zeros((2, 6))])
    S = np.diag([0.02 ** 2, 0.005 ** 2])
    Q = sla.block_diag(Gd @ S @ Gd.T / dt, np.diag([0.7 ** 2, 1.3 ** 2]) * dt)
    Rn = np.diag([(2 * math.pi / 4096) ** 2 / 12, (2 * math.pi / 4000) ** 2 / 12])
    np.testing.assert_allclose(measurement_noise(cfg), Rn, rtol=1e-15)
    X = sla.solve_discrete_are(Af.T, C.T, Q, Rn)
    K_ref = X @ C.T @ np.linalg.inv(C @ X @ C.T + Rn)
    model, Kf = lqr_filter(cfg)
    assert model.states + ("d_theta", "d_psi") == ("theta", "psi", "theta_dot", "psi_dot",
                                                   "thrust_theta", "thrust_psi", "d_theta",
                                                   "d_psi")
    np.testing.assert_allclose(Kf, K_ref, rtol=0, atol=1e-6 * np.abs(K_ref).max())


def test_gain_schedule_interpolates_the_grid_designs():
    """lqr.schedule = on: the step's gain at a measured pitch between two grid trims is their
    designs interpolated linearly, and the end designs held beyond the grid (1e-9 V s/rad: the
    gain on the yaw rate, read off the step's Jacobian in the measured yaw rate with the
    filter off, lqr.observer = loop, and exact rates); the trims' designs differ (the yaw inertia's
    cos^2 and the feed-forward's slope)."""
    import casadi as ca

    cfg = _LAG.with_overrides({"lqr.schedule": "on", "lqr.observer": "loop"})
    loop = closed_loop("lqr-i", cfg)
    P = loop.vector(cfg)
    c, y = ca.SX.sym("c", len(loop.c)), ca.SX.sym("y", 4)
    u = loop.controller(c, y, np.zeros(2), np.zeros(2), np.zeros(2), 0, P, 0, np.zeros(2),
                        np.zeros(2), np.zeros(2), np.zeros(4))[1]
    du = ca.Function("du", [c, y], [ca.jacobian(u, y)])
    grid = [math.radians(t) for t in SCHEDULE_DEG]
    Ks = [lqr_design(cfg, t).K for t in grid]
    j = GAIN_STATES.index("psi_dot")
    for theta, ref in ((grid[2], Ks[2]), (0.5 * (grid[2] + grid[3]), 0.5 * (Ks[2] + Ks[3])),
                       (grid[0] + 0.25 * (grid[1] - grid[0]), 0.75 * Ks[0] + 0.25 * Ks[1]),
                       (math.radians(45.0), Ks[-1]), (math.radians(-45.0), Ks[0])):
        c0 = np.array(loop.controller_init([theta, 0, 0, 0], [theta, 0], P)).ravel()
        J = np.array(du(c0, [theta, 0, 0, 0]))
        np.testing.assert_allclose(J[:, 3], -ref[:, j], rtol=0, atol=1e-9)
    assert abs(Ks[0][1, j] - Ks[2][1, j]) > 1e-3 * abs(Ks[2][1, j])


def test_back_calculation_keeps_a_saturating_step_from_overshooting():
    """A 150 deg yaw step with the rotor lag and the rig's LQR weights (--rig quanser's lqr.*)
    saturates the yaw voltage for about half a second (the integral-term limit lifted,
    lqr.int_limit = 1000 V, so that only the anti-windup acts): with the back-calculation
    (T_t = lqr.aw_time) the yaw overshoots the reference by under 1 deg and settles within 2 s;
    with lqr.anti_windup = off the integral winds up while saturated and the yaw overshoots by
    over 5 deg (numpy on the logged signals)."""
    from twinrotor.rig import RIGS

    weights = {k: v for k, v in RIGS["quanser"].items() if k.startswith("lqr.")}
    base = _LAG.with_overrides({**weights, "sim.ref_yaw": math.radians(150.0),
                                "sim.duration": 8.0, "lqr.int_limit": 1e3})
    runs = {aw: simulate("lqr-i", base.with_overrides({"lqr.anti_windup": aw}))
            for aw in ("back-calculation", "off")}
    over = {aw: math.degrees(np.max(r["psi"] - r["ref_psi"])) for aw, r in runs.items()}
    for r in runs.values():
        assert np.mean(np.abs(r["u_psi"]) >= base.plant.u_y_max * (1 - 1e-12)) > 0.05
    assert over["back-calculation"] < 1.0 and runs["back-calculation"].metrics[
        "yaw_settling_time"] < 2.0, over
    assert over["off"] > 5.0, over


@pytest.mark.parametrize("name", ["lqr-i", "mpc"])
def test_rig_pulse_rejection_within_the_bounds(name):
    """On --rig quanser under the pulse disturbance the disturbance-induced error (RMS over
    t >= 10 s of the disturbed minus the undisturbed run's angles; numpy on two runs of the
    compiled loop, and studies.disturbance's figure equal to it, 1e-12) is at most 0.7 deg on
    each axis with at most 5 % of the samples saturated (the loop's saturation metric; the
    MPC's command, which it keeps within the limits itself, sits on a limit in under 8 %)."""
    import twinrotor as tr
    from twinrotor.studies.disturbance import disturbance_rejection

    cfg = Config.rig("quanser")
    on = tr.simulate(name, cfg.with_overrides({"disturbance.kind": "pulse"}))
    off = tr.simulate(name, cfg.with_overrides({"disturbance.kind": "none"}))
    keep = on.t >= 10.0
    err = [math.degrees(np.sqrt(np.mean((on[s][keep] - off[s][keep]) ** 2)))
           for s in ("theta", "psi")]
    r = disturbance_rejection(name, cfg)
    np.testing.assert_allclose([math.degrees(r["pitch_dist_error"]),
                                math.degrees(r["yaw_dist_error"])], err, rtol=1e-12)
    assert max(err) <= 0.7, err
    assert max(r["pitch_saturation_fraction"], r["yaw_saturation_fraction"]) <= 0.05
    assert max(r["pitch_at_limit_fraction"], r["yaw_at_limit_fraction"]) < 0.08
    assert r["diverged"] is False


@pytest.mark.parametrize("theta0", [-0.4, 0.0, 0.3])
def test_observer_gravity_torque_at_the_trim_is_eq7s(theta0):
    """The observer's prediction subtracts the gravity torque at its trim, read from the design
    (``tau0``) instead of computed at every sample: it is eq. (7)'s typed gravity torque
    -m_h g l_cm cos(theta0) on pitch and 0 on yaw, of the controller's model, to 1e-12 N m, and
    the step that reads it reads the same value as the observer's own tau_g at that pitch."""
    from twinrotor.controllers.kalman import observer_matrices

    cfg = Config().with_overrides({"perturb.m_h": 0.05})  # the model's mass, not the plant's
    model = config_model(cfg, theta0)
    P = cfg.plant
    np.testing.assert_allclose(model.tau_g0, [-P.m_h * P.g * P.l_cm * math.cos(theta0), 0.0],
                               rtol=0, atol=1e-12)
    np.testing.assert_array_equal(observer_matrices(model, np.zeros((8, 2)))["tau0"],
                                  [model.tau_g0])
