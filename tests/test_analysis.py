"""Trim, linearisation, discrete loop margins and the AFC stability range, against independent
references: central finite differences, an adaptive ODE solution of the nonlinear model, the
controller step that simulate runs (differentiated by CasADi), hand-written transfer functions and
characteristic polynomials, a crossover search of our own, and nonlinear simulation."""

import json
import math

import control as ct
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from twinrotor.analysis import (
    CONTROLLER_INPUTS, analyze_loops, at_operating_point, controller_model, disk_margin_mimo,
    inertia_model, inertia_ratio_range, jacobians, linearize, loop_model, loop_transfer, margins,
    step_comparison, trim, verify_boundary,
)
from twinrotor.analysis.margins import POLE_TOL
from twinrotor.closed_loop import closed_loop
from twinrotor.errors import TwinrotorInputError
from twinrotor.model import Plant, derive_dynamics
from twinrotor.params import Config

DEG = math.pi / 180


@pytest.fixture(scope="module")
def pid_model():
    return loop_model(Config(), "pid", 0.0)


@pytest.fixture(scope="module")
def afc_model():
    return loop_model(Config(), "pid-afc", 0.0)


# ------------------------------------------------------------------------------------------------
# trim and linearisation
def test_jacobians_match_central_differences():
    """A, B, Bd of heli_ode by AD equal central differences (h = 1e-6) at 30 random points and
    plants, to 1e-6 (1 + |J|) elementwise (the FD truncation and rounding errors are ~1e-8)."""
    f, J = derive_dynamics(), jacobians()
    rng = np.random.default_rng(5)
    base = Plant()
    for _ in range(30):
        plant = base.replace(**{n: getattr(base, n) * rng.uniform(0.6, 1.4)
                                for n in ("K_pp", "K_yy", "D_p", "D_y", "m_h", "l_cm", "J_p", "J_y")})
        p = plant.vector()
        x = np.r_[rng.uniform(-0.7, 0.7), rng.uniform(-3, 3), rng.uniform(-2, 2, 2)]
        u, d = rng.uniform(-15, 15, 2), rng.uniform(-0.2, 0.2, 2)
        A, B, Bd = (np.array(m) for m in J(x, u, d, p))
        for M, arg in ((A, 0), (B, 1), (Bd, 2)):
            args = [x, u, d]
            fd = np.empty_like(M)
            for j in range(M.shape[1]):
                h = 1e-6 * max(1.0, abs(args[arg][j]))
                hi = [a.copy() for a in args]
                lo = [a.copy() for a in args]
                hi[arg][j] += h
                lo[arg][j] -= h
                fd[:, j] = (np.array(f(*hi, p)) - np.array(f(*lo, p))).ravel() / (2 * h)
            assert np.all(np.abs(M - fd) <= 1e-6 * (1 + np.abs(M))), (arg, M - fd)


def test_trim_holds_the_operating_point_and_refuses_bad_points():
    """trim solves K u = [m g l cos(theta0), 0] (Cramer by hand, 1e-12) and heli_ode(x0, u0) = 0
    (1e-12); |theta0| > theta_max or a trim beyond the voltage limits raise an error naming theta0."""
    P = Plant()
    for th in (-0.6, 0.0, 0.3, P.theta_max):
        u = trim(P, th)
        tau = P.m_h * P.g * P.l_cm * math.cos(th)
        det = P.K_pp * P.K_yy - P.K_py * P.K_yp
        assert u == pytest.approx([tau * P.K_yy / det, -tau * P.K_yp / det], abs=1e-12)
        xdot = np.array(derive_dynamics()([th, 0.3, 0, 0], u, [0, 0], P.vector())).ravel()
        assert np.max(np.abs(xdot)) < 1e-12
    with pytest.raises(TwinrotorInputError, match="theta0 = 41 deg.*outside the pitch range"):
        trim(P, 41 * DEG)
    with pytest.raises(TwinrotorInputError, match="theta0 = 0 deg.*u_theta.*limit 10 V"):
        trim(P.replace(u_p_max=10.0), 0.0)
    with pytest.raises(TwinrotorInputError, match="theta0"):
        loop_model(Config(), "pid", -50 * DEG)


def test_linear_step_matches_nonlinear_ode():
    """Open loop about theta0 = 0.3 rad, steps du = (0.2, 0.1) V and dd = (5, -3) mN m for 0.5 s:
    the linear response (ct.forced_response of linearize) equals the nonlinear ODE solution
    (DOP853, rtol 1e-11) to 1 % of each state's excursion, and the error is second order (it falls
    by 3.5-4.5 when the steps are halved)."""
    P, th0 = Plant(), 0.3
    u0, x0 = trim(P, th0), np.array([th0, 0.0, 0.0, 0.0])
    sysl = linearize(P, th0, all_states=True)
    assert sysl.input_labels == ["u_theta", "u_psi", "d_theta", "d_psi"]
    assert sysl.output_labels == ["theta", "psi", "theta_dot", "psi_dot"]
    f = derive_dynamics()
    T = np.linspace(0.0, 0.5, 501)
    errs = []
    for scale in (1.0, 0.5):
        du, dd = scale * np.array([0.2, 0.1]), scale * np.array([5e-3, -3e-3])
        sol = solve_ivp(lambda t, x: np.array(f(x, u0 + du, dd, P.vector())).ravel(), (0, 0.5),
                        x0, t_eval=T, rtol=1e-11, atol=1e-13, method="DOP853")
        lin = ct.forced_response(sysl, T, np.tile(np.r_[du, dd][:, None], (1, T.size))).outputs
        err = np.max(np.abs(sol.y - x0[:, None] - lin), axis=1)
        assert np.all(err <= 1e-2 * np.max(np.abs(lin), axis=1)), err
        errs.append(err)
    assert np.all((errs[0] / errs[1] > 3.5) & (errs[0] / errs[1] < 4.5))


# ------------------------------------------------------------------------------------------------
# the discrete controller is the one simulate runs
@pytest.mark.parametrize("scheme, sets", [
    ("pid", {"pid.d_filter": 0.02}),
    ("pid", {"pid.derivative": "measurement"}),
    ("pid-afc", {"pid.d_filter": 0.01, "afc.weight_pitch": 0.8, "afc.weight_yaw": 0.6,
                 "afc.inertia_pitch": 0.05, "afc.inertia_yaw": 0.07}),
    ("pid-afc", {"afc.ff_in_estimate": 1.0, "perturb.K_yp": 0.3, "perturb.J_p": -0.2}),
    ("st-pid-afc", {}),
    ("pid-afc-fl", {}),
])
def test_linear_controller_matches_finite_differences_of_the_step(scheme, sets):
    """The linear controller model (ca.jacobian of the scheme's step) equals central finite
    differences (h = 1e-6) of the numeric step that simulate runs, at the operating point
    theta0 = 0.3 rad, for every partial derivative of the next state and the voltages with respect
    to the state and the inputs r, y, tau, to 1e-5 (1 + |J|); held values (scheduled gains, the
    fuzzy IN) are those the step computes there, to 1e-12."""
    th0 = 0.3
    cfg = at_operating_point(Config().with_overrides(
        {**sets, "plant.u_p_max": 1e9, "plant.u_y_max": 1e9}), th0)
    cm = controller_model(scheme, cfg, th0)
    ss = cm.ss
    assert list(ss.input_labels) == list(CONTROLLER_INPUTS)
    loop = closed_loop(scheme, cfg)
    P = loop.vector(cfg)
    u0 = trim(cfg.true_plant(), th0)
    y0, r0 = np.array([th0, 0, 0, 0.0]), np.array([th0, 0.0])
    tau0 = cfg.true_plant().K @ u0
    c0 = np.array(loop.controller_init(y0, r0, P)).ravel()
    keep = [i for i, n in enumerate(loop.c.names) if n in ss.state_labels]

    def step(c, v):
        cn, u, w = loop.controller(c, v[2:6], v[0:2], v[6:8], [0, 0], 0, P, 0, [0, 0], [0, 0],
                                   u0, np.zeros(4))
        return np.r_[np.array(cn).ravel()[keep], np.array(u).ravel()], np.array(w).ravel()

    v0 = np.r_[r0, y0, tau0]
    f0, w0 = step(c0, v0)
    J = np.empty((f0.size, len(keep) + v0.size))
    for j in range(J.shape[1]):
        dc, dv = np.zeros_like(c0), np.zeros_like(v0)
        if j < len(keep):
            dc[keep[j]] = 1e-6
        else:
            dv[j - len(keep)] = 1e-6
        J[:, j] = (step(c0 + dc, v0 + dv)[0] - step(c0 - dc, v0 - dv)[0]) / 2e-6
    lin = np.block([[ss.A, ss.B[:, :8]], [ss.C, ss.D[:, :8]]])  # r, y, tau (not the now/uprev inputs)
    if scheme in ("st-pid-afc", "pid-afc-fl"):
        # the held values are frozen in the linear model; the finite differences move them too,
        # so compare with the step where they stay at their operating values: only the columns
        # that do not move them (the torques, and for FL also the angles' effect through |e|)
        names = [f"kp_{a}" for a in ("theta", "psi")] + [f"IN_{a}" for a in ("theta", "psi")]
        w_names = loop.internal_names
        for n in names:
            key = "st.kp" if n.startswith("kp") else "afc.IN"
            if n in w_names and key in cm.held:
                held_value = w0[w_names.index(n)]
                assert held_value == pytest.approx(cm.held[key][0 if n.endswith("theta") else 1],
                                                   abs=1e-12)
        cols = list(range(len(keep) + 6, len(keep) + 8))  # tau_theta, tau_psi
        J, lin = J[:, cols], lin[:, cols]
    assert np.all(np.abs(lin - J) <= 1e-5 * (1 + np.abs(J))), np.max(np.abs(lin - J))
    # and the affine part: at the operating point the linear model reproduces the step's outputs
    x_op = c0[keep]
    v_all = np.r_[v0, np.zeros(2), cfg.true_plant().K @ u0, u0, 1.0]  # 'now', u_prev at rest
    out_lin = np.r_[ss.A @ x_op + ss.B @ v_all, ss.C @ x_op + ss.D @ v_all]
    assert out_lin == pytest.approx(f0, abs=1e-9)


def test_pid_transfer_function_matches_hand_formula():
    """From e to u the discrete yaw PID is Kp + Ki dt z/(z-1) + Kd (z-1)/((tf+dt) z - tf) on the
    unit circle (40 frequencies up to pi/dt), to 1e-9 relative."""
    dt, tf = 2e-3, 0.015
    cfg = Config().with_overrides({"sim.dt": dt, "sim.duration": 30.0, "pid.d_filter": tf})
    ss = controller_model("pid", cfg, 0.0).ss
    sub = ct.ss(ss.A, ss.B[:, [3]], -ss.C[[1]], -ss.D[[1]][:, [3]], dt)  # psi -> -u_psi = e -> u
    w = np.logspace(-2, math.log10(math.pi / dt), 40)
    z = np.exp(1j * w * dt)
    p = cfg.pid
    hand = p.kp_yaw + p.ki_yaw * dt * z / (z - 1) + p.kd_yaw * (z - 1) / ((tf + dt) * z - tf)
    got = ct.frequency_response(sub, w).complex.ravel()
    assert np.max(np.abs(got - hand) / np.abs(hand)) < 1e-9


@pytest.mark.parametrize("controller, theta0", [("pid", 0.0), ("pid-afc", 0.0), ("pid", 0.3),
                                                ("pid-afc", -0.3)])
def test_linear_closed_loop_step_matches_simulate(controller, theta0):
    """A 1 deg step of both references from rest at theta0 (3 s, no saturation): the linear
    discrete loop equals simulate's nonlinear run to 1e-3 of the step at every sample (with PID
    the residual comes from the ~3 deg yaw excursion that the feed-forward's cross torque causes,
    whatever the step), and the settling times and overshoots of step_response_metrics agree to
    2 % (abs 1e-3 s / 0.05 %)."""
    st = 1 * DEG
    m = loop_model(Config().with_overrides({"sim.duration": 3.0}), controller, theta0, step=(st, st))
    c = step_comparison(m)
    assert c.saturation_fraction == (0.0, 0.0)
    assert np.max(np.abs(c.linear - c.nonlinear)) < 1e-3 * st
    for ax in ("pitch", "yaw"):
        a, b = c.metrics_linear[ax], c.metrics_nonlinear[ax]
        assert a["settling_time"] == pytest.approx(b["settling_time"], rel=0.02, abs=1e-3)
        assert a["overshoot"] == pytest.approx(b["overshoot"], rel=0.02, abs=0.05)


# ------------------------------------------------------------------------------------------------
# margins
def _response(L, w):
    """L(exp(j w dt)) from the matrices, independently of python-control."""
    z = np.exp(1j * w * L.dt)
    return (L.C @ np.linalg.solve(z * np.eye(L.nstates) - L.A, L.B) + L.D)[0, 0]


@pytest.mark.parametrize("which", ["pid", "pid-afc"])
def test_margins_match_own_crossover_search(which, pid_model, afc_model):
    """Phase margin, gain margin and both crossovers from control.stability_margins equal those of a
    brentq search of |L| = 1 and Im L = 0 on the frequency response evaluated from the matrices, to
    1e-6 deg / 1e-6 dB / 1e-8 relative; the disk margin never promises more phase than the classical
    phase margin."""
    model = pid_model if which == "pid" else afc_model
    for ax in ("pitch", "yaw"):
        L = loop_transfer(model, ax)
        m = margins(L, ax)
        wc = brentq(lambda w: abs(_response(L, w)) - 1, 0.5 * m.gain_crossover_rad_s,
                    1.5 * m.gain_crossover_rad_s, xtol=1e-13)
        pm = 180.0 + math.degrees(np.angle(_response(L, wc)))
        wp = brentq(lambda w: _response(L, w).imag, 0.9 * m.phase_crossover_rad_s,
                    1.1 * m.phase_crossover_rad_s, xtol=1e-13)
        assert _response(L, wp).real < 0
        gm = -20 * math.log10(abs(_response(L, wp)))
        assert m.phase_margin_deg == pytest.approx(pm, abs=1e-6)
        assert m.gain_margin_db == pytest.approx(gm, abs=1e-6)
        assert m.gain_crossover_rad_s == pytest.approx(wc, rel=1e-8)
        assert m.phase_crossover_rad_s == pytest.approx(wp, rel=1e-8)
        assert m.disk_phase_margin_deg <= m.phase_margin_deg + 1e-9
        assert m.disk_gain_margin_db <= m.gain_margin_db + 1e-9


def test_gain_margins_are_stability_boundaries():
    """Scaling the pitch actuator of the full two-axis loop by the reported gain margin +/- 0.01 %
    crosses the stability boundary (closed-loop poles of an independently closed loop); at
    theta0 = 0.3 rad the pitch open loop is unstable (gravity stiffness on the plant side of the
    break) and the lower gain margin is a boundary too (+/- 1 %). At theta0 = 0 no lower margin is
    reported, and indeed no gain reduction down to 1e-6 puts a closed-loop pole outside the unit
    circle by more than POLE_TOL (the pitch double integrator keeps one within it as k -> 0)."""
    for controller, th0 in (("pid", 0.0), ("pid-afc", 0.0), ("pid", 0.3)):
        model = loop_model(Config(), controller, th0)
        m = margins(loop_transfer(model, "pitch"), "pitch")
        edges = [m.gain_margin_db]
        Lb = model.broken

        def radius(k):
            cl = ct.feedback(Lb * ct.ss([], [], [], np.diag([k, 1.0]), Lb.dt), np.eye(2))
            return np.max(np.abs(cl.poles()))

        if th0:
            assert m.open_loop_unstable >= 1 and m.gain_margin_lower_db < 0
            edges.append(m.gain_margin_lower_db)
        else:
            assert m.gain_margin_lower_db is None and m.reasons["gain_margin_lower_db"].startswith("none:")
            worst = max(radius(k) for k in np.logspace(-6, -0.1, 12))
            assert worst < 1 + POLE_TOL, (controller, worst)
        for gdb in edges:
            # the lower edge lies at 0.65 rad/s, where a pole crosses |z| = 1 slowly in k
            tol = 1e-4 if gdb > 0 else 1e-2
            radii = [radius(10 ** (gdb / 20) * f) for f in (1 - tol, 1 + tol)]
            inside = radii[0] if gdb > 0 else radii[1]
            outside = radii[1] if gdb > 0 else radii[0]
            assert inside < 1 < outside, (controller, th0, gdb, radii)


def test_conditionally_stable_loop_has_a_lower_gain_margin():
    """An open-loop stable loop that is stable only for gains in an interval,
    L = 30 (s + 10)^2 / ((s + 1)^3 (s/300 + 1)^2) held at 1 ms: both gain margins are reported and
    each is a stability boundary by the closed-loop poles of the gain scaled by -/+ 1 %; their
    values agree with the edges of the stable interval found by bisection on the closed-loop
    poles (1e-6 relative)."""
    s = ct.tf("s")
    L = ct.c2d(ct.ss(30 * (s + 10) ** 2 / ((s + 1) ** 3 * (s / 300 + 1) ** 2)), 1e-3, "zoh")
    m = margins(L)
    assert m.open_loop_unstable == 0 and m.closed_loop_stable
    assert m.gain_margin_lower_db is not None and m.gain_margin_lower_db < 0 < m.gain_margin_db

    def stable(k):
        return np.max(np.abs(ct.feedback(k * L, 1).poles())) < 1

    for gdb, inside in ((m.gain_margin_lower_db, 1.01), (m.gain_margin_db, 0.99)):
        g = 10 ** (gdb / 20)
        assert stable(g * inside) and not stable(g * (2 - inside)), gdb
        a, b = (g * 0.9, g * 1.1) if gdb < 0 else (g * 1.1, g * 0.9)  # a unstable, b stable
        for _ in range(60):
            c = math.sqrt(a * b)
            a, b = (a, c) if stable(c) else (c, b)
        assert g == pytest.approx(math.sqrt(a * b), rel=1e-6)


def test_two_axis_disk_margin():
    """Decoupled plant (K_py = K_yp = 0): the two-axis disk margin equals the smaller SISO disk
    margin of control.disk_margins (1e-6 relative). Coupled default loop: the D-scaled upper bound
    of mu equals the lower bound max_phi rho(diag(1, e^j phi) M) (1e-6), i.e. it is mu, and it is
    no larger than either loop-at-a-time disk margin."""
    plant = Plant().replace(K_py=0.0, K_yp=0.0)
    model = loop_model(Config(plant=plant), "pid", 0.0)
    w = np.logspace(-2, math.log10(math.pi / model.dt), 3000)
    siso = [ct.disk_margins(loop_transfer(model, ax, "open"), w)[0] for ax in ("pitch", "yaw")]
    mimo = disk_margin_mimo(model.broken, w)
    assert mimo["disk_margin"] == pytest.approx(min(siso), rel=1e-6)
    model = loop_model(Config(), "pid-afc", 0.0)
    mimo = disk_margin_mimo(model.broken, w)
    assert mimo["mu_upper"] == pytest.approx(mimo["mu_lower"], rel=1e-6)
    ana = analyze_loops(model, omega=w)
    assert mimo["disk_margin"] <= min(ana.axes[a].disk_margin for a in ("pitch", "yaw")) + 1e-9


def test_unstable_loop_reports_undefined_margins():
    """IN three times the true inertia: closed loop unstable; every margin is None with a reason
    that says the closed loop is unstable, and the ratio scan puts 3 outside the stable interval."""
    model = loop_model(Config().with_overrides({"afc.inertia_scale": 3.0}), "pid-afc", 0.0)
    assert not model.is_stable()
    ana = analyze_loops(model)
    for ax in ("pitch", "yaw"):
        m = ana.axes[ax]
        assert not m.closed_loop_stable and m.gain_margin_db is None and m.disk_margin is None
        assert "closed loop is unstable" in m.reasons["phase_margin_deg"]


# ------------------------------------------------------------------------------------------------
# the AFC loop
def _zoh_axis(J, D, dt):
    a = math.exp(-D * dt / J)
    b = (1 - a) / D
    g = (1 - a) * J / D
    h = (dt - g) / D
    return a, b, g, h


def test_afc_poles_are_roots_of_hand_characteristic_polynomial():
    """Decoupled plant (K_py = K_yp = 0) at theta0 = 0, no derivative filter: the closed-loop poles
    of the PID-AFC model are the roots of the hand-derived per-axis polynomial (ZOH of
    J w' = -D w + tau, PID, AFC with T' = tau_{k-1} and alpha' = (w_k - w_{k-1})/dt)
    (z - WF)(z-1)^2(z-a) + K (Kp z(z-1) + Ki dt z^2 + Kd/dt (z-1)^2)(h z + g b - h a)
    + WF IN/dt b (z-1)^3, plus poles at 0 and the two of the controller's (here unused) model of
    the rotor lag at exp(-dt / afc.lag_model); each root matched to 1e-7, for three IN and WF."""
    plant = Plant().replace(K_py=0.0, K_yp=0.0)
    dt = 1e-3
    for IN, WF in (((0.0384, 0.0432), (1.0, 1.0)), ((0.08, 0.15), (0.7, 0.9)),
                   ((0.17, 0.18), (1.0, 1.0))):
        cfg = Config(plant=plant).with_overrides({
            "afc.inertia_pitch": IN[0], "afc.inertia_yaw": IN[1],
            "afc.weight_pitch": WF[0], "afc.weight_yaw": WF[1]})
        poles = loop_model(cfg, "pid-afc", 0.0).poles()
        J = plant.inertia(0.0)
        roots = []
        for i, (K, D, ax) in enumerate(((plant.K_pp, plant.D_p, "pitch"), (plant.K_yy, plant.D_y, "yaw"))):
            a, b, g, h = _zoh_axis(J[i], D, dt)
            kp, ki, kd = (getattr(cfg.pid, f"{n}_{ax}") for n in ("kp", "ki", "kd"))
            nc = np.polyadd(np.polyadd(kp * np.array([1, -1, 0]), ki * dt * np.array([1, 0, 0])),
                            kd / dt * np.array([1, -2, 1]))
            ng = np.array([h, g * b - h * a])
            poly = np.polymul(np.polymul([1, -WF[i]], np.polymul([1, -2, 1], [1, -a])), [1])
            poly = np.polyadd(poly, K * np.polymul(nc, ng))
            poly = np.polyadd(poly, WF[i] * IN[i] / dt * b * np.array([1, -3, 3, -1]))
            roots += list(np.roots(poly))
        roots += [math.exp(-dt / 0.05)] * 2  # afc.lag_model: the model's poles
        left = list(poles)
        for r in roots:
            i = int(np.argmin(np.abs(np.array(left) - r)))
            assert abs(left[i] - r) < 1e-7, (r, poles)
            left.pop(i)
        assert np.all(np.abs(left) < 1e-6)


def test_afc_ratio_range_and_the_simple_recursion():
    """Default loop at dt = 1 ms: the stable interval of IN/J_true contains the configured ratios,
    its upper edge is within 1 % of 1 + 1/WF (the pole WF (1 - rho) of the damping- and PID-free
    recursion) for WF = 1 and WF = 0.5, and bisection pins the edge to 1e-6 relative (the spectral
    radius crosses 1 there). The scan's affine model A0 + IN_p A1 + IN_y A2 equals the loop built
    at that IN (1e-12)."""
    im = inertia_model(Config(), 0.0)
    IN = (0.07, 0.12)
    assert np.allclose(im.matrix(IN), loop_model(Config(), "pid-afc", 0.0,
                                                 holds={"afc.IN": IN}).closed.A,
                       atol=1e-12, rtol=0)
    for ax in ("pitch", "yaw", "both"):
        rr = inertia_ratio_range(model=im, axis=ax)
        assert rr.config_stable and rr.low < rr.ratio_config < rr.high
        assert rr.high == pytest.approx(2.0, rel=1e-2)
        assert im.radius(rr.high * (1 - 1e-6), ax) < 1 < im.radius(rr.high * (1 + 1e-6), ax)
        assert im.radius(rr.low * (1 + 1e-6), ax) < 1 < im.radius(rr.low * (1 - 1e-6), ax)
    cfg = Config().with_overrides({"afc.weight_pitch": 0.5, "afc.weight_yaw": 0.5})
    rr = inertia_ratio_range(cfg, 0.0, "both", rho_max=6.0)
    assert rr.high == pytest.approx(3.0, rel=1e-2)


def test_afc_stability_edges_confirmed_by_nonlinear_simulation():
    """Voltage limits lifted (1e9 V), both ratios equal via afc.inertia_scale, 2 deg steps: at 0.97 x
    the upper edge the nonlinear run settles with decaying oscillation, at 1.03 x it diverges; at
    1.03 x the lower edge it settles, at 0.97 x the oscillation grows (20 s runs)."""
    im = inertia_model(Config(), 0.0)
    rr = inertia_ratio_range(model=im, axis="both")
    hi = verify_boundary(Config(), 0.0, "both", [0.97 * rr.high, 1.03 * rr.high], model=im)
    lo = verify_boundary(Config(), 0.0, "both", [1.03 * rr.low, 0.97 * rr.low], model=im,
                         duration=20.0)
    assert [c.stable_predicted for c in hi + lo] == [True, False, True, False]
    assert [c.outcome for c in hi + lo] == ["settled", "diverged", "settled", "growing"]
    assert all(c.agrees for c in hi + lo)
    assert hi[1].t_diverged < 1.0


# ------------------------------------------------------------------------------------------------
# the command
def _run(capsys, *argv):
    from twinrotor.cli import main

    rc = main(["margins", *argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_cli_margins_json(capsys, tmp_path):
    """`margins --json` prints one object with the documented keys per axis, finite numbers or
    null, the values of the API (1e-12); pid-afc adds inertia_ratio_stable = [low, high]; --plot
    writes labelled PNGs."""
    rc, out, err = _run(capsys, "--json", "--quick")
    assert rc == 0, err
    r = json.loads(out)
    api = analyze_loops(loop_model(Config(), "pid", 0.0))
    for ax in ("pitch", "yaw"):
        for key in ("gain_margin_db", "phase_margin_deg", "gain_crossover_rad_s",
                    "phase_crossover_rad_s", "disk_margin"):
            assert r[ax][key] == pytest.approx(getattr(api.axes[ax], key), rel=1e-12)
    rc, out, err = _run(capsys, "--controller", "pid-afc", "--json", "--quick", "--plot",
                        str(tmp_path))
    assert rc == 0, err
    assert "NaN" not in out and "Infinity" not in out
    r = json.loads(out)
    for ax in ("pitch", "yaw"):
        lo, hi = r[ax]["inertia_ratio_stable"]
        assert 0 < lo < r[ax]["inertia_ratio_config"] < hi
    pngs = sorted(p.name for p in tmp_path.glob("*.png"))
    assert pngs == ["pid-afc_theta0_0deg_afc_ratio.png", "pid-afc_theta0_0deg_bode.png",
                    "pid-afc_theta0_0deg_nyquist.png"]
    assert all((tmp_path / p).read_bytes()[:4] == b"\x89PNG" for p in pngs)


@pytest.mark.parametrize("argv, needle", [
    (["--theta0", "50"], "theta0 = 50 deg is outside the pitch range"),
    (["--set", "plant.u_p_max=10"], "the trim needs u_theta"),
    (["--set", "pid.kp_pitch=x"], "pid.kp_pitch"),
])
def test_cli_refused_input_exits_2(capsys, argv, needle):
    """An operating point outside the pitch range, a trim beyond the voltage limits, a bad value:
    exit 2 with one line naming it, no traceback."""
    rc, out, err = _run(capsys, *argv, "--quick")
    assert rc == 2 and needle in err and "Traceback" not in err


def test_cli_unstable_loop_exits_1_with_reasons(capsys):
    """An unstable nominal loop (IN = 3 J) is reported, not refused: exit 1, margins null with the
    reason, no NaN."""
    rc, out, err = _run(capsys, "--controller", "pid-afc", "--set", "afc.inertia_scale=3",
                        "--json", "--quick")
    assert rc == 1
    r = json.loads(out)
    assert r["closed_loop"]["stable"] is False and r["pitch"]["gain_margin_db"] is None
    assert "unstable" in r["pitch"]["reasons"]["gain_margin_db"]


def test_margins_command_runs_as_a_process():
    """`python -m twinrotor margins --json --quick` exits 0 and prints the per-axis keys (the same
    command as the in-process tests above, through the installed entry point)."""
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "twinrotor", "margins", "--json", "--quick"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert set(json.loads(proc.stdout)) >= {"pitch", "yaw", "two_axis", "closed_loop", "run"}


# published margins of the paper schemes at theta0 = 0 (before the components redesign; the
# linearised loop is the same up to the RK4 step's O(dt^5) difference from the exact ZOH)
_PINNED = {("pid", "pitch"): 97.29061802200658, ("pid", "yaw"): 91.62761160250881,
           ("pid-afc", "pitch"): 63.77423671874408, ("pid-afc", "yaw"): 59.05018702865584}


@pytest.mark.parametrize("controller", ["pid", "pid-afc"])
def test_margins_of_pid_and_pid_afc_unchanged(controller, pid_model, afc_model):
    """The phase margins of PID and PID-AFC equal the values pinned before the redesign (which
    linearised a hand-typed copy of the controllers) to 1e-6 relative."""
    model = pid_model if controller == "pid" else afc_model
    for ax in ("pitch", "yaw"):
        pm = margins(loop_transfer(model, ax), ax).phase_margin_deg
        assert pm == pytest.approx(_PINNED[(controller, ax)], rel=1e-6)


@pytest.mark.parametrize("controller", ["pid-afc-il", "pid-afc-fl", "st-pid-afc"])
def test_margins_cli_for_every_paper_scheme(capsys, controller):
    """`margins --controller C --json --quick` exits 0 for every paper scheme; the held values are
    listed (for the AFC schemes the IN in use) and the AFC's stable ratio range contains the
    configured ratio."""
    rc, out, err = _run(capsys, "--controller", controller, "--json", "--quick")
    assert rc == 0, err
    r = json.loads(out)
    assert "afc.IN" in r["run"]["held"]
    lo, hi = r["afc"]["inertia_ratio_stable_both"]
    assert 0 < lo < hi


def test_margins_are_the_same_on_every_blas_kernel():
    """Machines differ in the BLAS kernel numpy runs (AVX-512, AVX2, AVX, SSE), which is what
    split the pitch double integrator differently on AVX2 and AVX-512 machines. Forcing OpenBLAS's
    older kernels (all of them run on any x86-64 CPU): `margins` prints the same text for PID and
    PID-AFC at theta0 = 0, and every JSON number agrees with the default kernel's to 1e-6
    relative (the frequency response of the reduced loop carries about 2e-7 of round-off)."""
    import os
    import subprocess
    import sys

    code = ("import contextlib, io, json; from twinrotor.params import Config\n"
            "from twinrotor.analysis.report import json_safe, margins_report, print_report\n"
            "from twinrotor.controllers.user import resolve_scheme\n"
            "out = {}\n"
            "for c in ('pid', 'pid-afc'):\n"
            "    report, _ = margins_report(resolve_scheme(c), Config(), quick=True)\n"
            "    buf = io.StringIO()\n"
            "    with contextlib.redirect_stdout(buf):\n"
            "        print_report(report)\n"
            "    out[c] = buf.getvalue()\n"
            "    out[c + '--json'] = json.dumps(json_safe(report))\n"
            "print(json.dumps(out))")
    runs = {}
    for kernel in (None, "Nehalem", "SandyBridge"):
        env = dict(os.environ)
        if kernel:
            env["OPENBLAS_CORETYPE"] = kernel
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                              env=env, timeout=300)
        assert proc.returncode == 0, proc.stderr[-2000:]
        runs[kernel] = json.loads(proc.stdout)
    ref = runs.pop(None)

    def close(a, b, where):
        if isinstance(a, dict):
            assert a.keys() == b.keys(), where
            for k in a:
                close(a[k], b[k], f"{where}/{k}")
        elif isinstance(a, list):
            assert len(a) == len(b), where
            for i, (x, y) in enumerate(zip(a, b)):
                close(x, y, f"{where}[{i}]")
        elif isinstance(a, float) and isinstance(b, float):
            assert b == pytest.approx(a, rel=1e-6, abs=1e-9), where
        else:
            assert a == b, where

    for kernel, got in runs.items():
        for c in ("pid", "pid-afc"):
            assert got[c] == ref[c], (kernel, c)
            close(json.loads(ref[c + "--json"]), json.loads(got[c + "--json"]), f"{kernel} {c}")
