"""The ``mpc`` scheme against independent references: its unconstrained gain and margins against
an MPC typed here (the sparse KKT system of the same QP, python-control's margins on a plant
discretised by scipy; with ``mpc.observer = loop``, the exact state the typed MPC feeds back),
its constrained solution against CasADi's qrqp, the pitch's soft rows at every sample of the
horizon, its hold between samples, and its limits in the closed loop."""

import math

import casadi as ca
import control as ct
import numpy as np
import pytest
import scipy.linalg as sla

from twinrotor.analysis import loop_model, loop_transfer, margins
from twinrotor.closed_loop import closed_loop, simulate
from twinrotor.controllers.mpc import N_RATE_POINTS, block_lengths, mpc_design
from twinrotor.errors import TwinrotorInputError
from twinrotor.params import Config

from test_baselines import _typed_linearisation

#: The MPC on the exact state (the loop's estimator, no disturbance estimate) with weighted
#: integral states: the MPC typed here.
_LOOP = {"mpc.observer": "loop", "mpc.q_int_theta": 400.0, "mpc.q_int_psi": 400.0}


def _typed_mpc(cfg):
    """The unconstrained MPC typed here: plant (eqs 7-8 linearised by hand at theta = 0), zero-
    order hold by scipy, error integrals, the terminal weight by scipy's DARE, and the first move
    of the minimiser found from the sparse KKT system (states and moves both unknowns)."""
    v = cfg.value
    Ts, N, moves = v("mpc.period"), int(v("mpc.horizon")), int(v("mpc.moves"))
    A6, B6 = _typed_linearisation(cfg.plant)
    A, B = A6[:4, :4], B6[:4]
    M = sla.expm(np.block([[A, B], [np.zeros((2, 6))]]) * Ts)
    Ad = np.block([[M[:4, :4], np.zeros((4, 2))], [Ts * np.eye(2), np.zeros((2, 2)), np.eye(2)]])
    Bd = np.vstack([M[:4, 4:], np.zeros((2, 2))])
    Q = np.diag([v(f"mpc.q_{n}") for n in ("theta", "psi", "theta_dot", "psi_dot", "int_theta",
                                           "int_psi")])
    R = np.diag([v("mpc.r_pitch"), v("mpc.r_yaw")])
    P = sla.solve_discrete_are(Ad, Bd, Q, R)
    blocks = block_lengths(N, moves)
    owner = np.repeat(np.arange(moves), blocks)  # the move block of each sample
    nx, nv = 6 * (N + 1), 2 * moves
    # unknowns w = [x_0..x_N, v]; equalities x_0 = x0, x_{k+1} = Ad x_k + Bd v_{owner(k)}
    Hq = np.zeros((nx + nv, nx + nv))
    for k in range(1, N + 1):
        Hq[6 * k:6 * k + 6, 6 * k:6 * k + 6] = 2 * (P if k == N else Q)
    for k in range(N):
        j = nx + 2 * owner[k]
        Hq[j:j + 2, j:j + 2] += 2 * R
    E = np.zeros((nx, nx + nv))
    E[:6, :6] = np.eye(6)
    for k in range(N):
        E[6 * (k + 1):6 * (k + 2), 6 * (k + 1):6 * (k + 2)] = np.eye(6)
        E[6 * (k + 1):6 * (k + 2), 6 * k:6 * k + 6] = -Ad
        E[6 * (k + 1):6 * (k + 2), nx + 2 * owner[k]:nx + 2 * owner[k] + 2] = -Bd
    KKT = np.block([[Hq, E.T], [E, np.zeros((nx, nx))]])
    K = np.zeros((2, 6))
    for i in range(6):
        rhs = np.zeros(2 * nx + nv)
        rhs[nx + nv + i] = 1.0  # x_0 = e_i
        K[:, i] = np.linalg.solve(KKT, rhs)[nx:nx + 2]
    return Ad, Bd, K


def test_unconstrained_mpc_equals_the_typed_mpc_and_its_margins_python_controls():
    """Without an active constraint the MPC is the linear controller du = K x_aug: its gain equals
    the typed MPC's to 1e-6 relative, and `margins` (which linearises the running step sampled
    at mpc.period) gives python-control's margins of the typed MPC's loop (pitch broken, yaw
    closed) to 0.5 %: gain margin, phase margin and both crossovers (the MPC on the exact state
    with integral states, :data:`_LOOP`)."""
    cfg = Config().with_overrides(_LOOP)
    Ad, Bd, K = _typed_mpc(cfg)
    np.testing.assert_allclose(mpc_design(cfg).K_mpc, K, rtol=1e-6, atol=1e-6 * np.abs(K).max())
    # the typed loop, broken at the pitch voltage: x+ = Ad x + Bd [w; K_yaw x], return -K_pitch x
    Acl = Ad + np.outer(Bd[:, 1], K[1])
    L = ct.ss(Acl, Bd[:, :1], -K[:1], 0, cfg.value("mpc.period"))
    # python-control's margins of its own frequency response of L (on the state space: the
    # transfer-function form that ct.margin(L) builds loses the digits of the poles near z = 1
    # and reports crossings that |L| evaluated directly does not have)
    w = np.logspace(-3, math.log10(math.pi / cfg.value("mpc.period")), 20000)
    H = ct.frequency_response(L, w).complex.ravel()
    gm, pm, _, wcg, wcp, _ = ct.stability_margins((np.abs(H), np.degrees(np.unwrap(np.angle(H))),
                                                   w))
    # the upper gain margin: the edge of the stable gains above 1, bisected on the typed closed
    # loop's poles (the crossing is at the Nyquist frequency, where the sampled grid ends)
    radius = lambda g: np.max(np.abs(np.linalg.eigvals(Acl + g * np.outer(Bd[:, 0], K[0]))))
    lo, hi = 1.0, 100.0
    assert radius(lo) < 1 < radius(hi)
    for _ in range(60):
        lo, hi = (lo, (lo + hi) / 2) if radius((lo + hi) / 2) > 1 else ((lo + hi) / 2, hi)
    m = margins(loop_transfer(loop_model(cfg, "mpc", 0.0), "pitch"), "pitch")
    assert m.gain_margin_db == pytest.approx(20 * math.log10(lo), rel=5e-3)
    assert m.phase_margin_deg == pytest.approx(float(np.min(pm)), rel=5e-3)
    assert m.gain_crossover_rad_s == pytest.approx(float(np.atleast_1d(wcp)[np.argmin(pm)]),
                                                   rel=5e-3)
    assert m.phase_crossover_rad_s == pytest.approx(math.pi / cfg.value("mpc.period"), rel=5e-3)


def _step_solution(cfg, y, r):
    """The moves the MPC's step chooses at sample 0 from rest state c0 (its loop's controller)."""
    loop = closed_loop("mpc", cfg)
    P = loop.vector(cfg)
    c0 = np.array(loop.controller_init(y, r, P)).ravel()
    c_next, u, w = loop.controller(c0, y, r, np.zeros(2), np.zeros(2), 0.0, P, 0.0, np.zeros(2),
                                   np.zeros(2), np.zeros(2), np.zeros(4))
    names = loop.c.names
    moves = int(cfg.value("mpc.moves"))
    v = np.array([float(c_next[names.index(f"v{j}_{ax}")]) for j in range(moves)
                  for ax in ("theta", "psi")])
    return v, np.array(u).ravel(), dict(zip(loop.internal_names, np.array(w).ravel()))


def test_constrained_solution_equals_qrqp():
    """A 0.5 rad pitch error with the soft pitch limit at 10 deg: the voltage limits and the soft
    rows are active. The step's moves (mpc.iterations = 300) equal CasADi's qrqp on the same QP
    written with slack variables (s >= 0, z - z_max <= s, penalty rho s^2) to 1e-4 V, and the
    command stays within the voltage limits (the exact state, :data:`_LOOP`; a softer
    penalty than the default, mpc.rho = 1000, so that 300 iterations reach 1e-4 V)."""
    cfg = Config().with_overrides({"mpc.iterations": 300, "mpc.theta_limit": math.radians(10),
                                   "mpc.rho": 1e3, **_LOOP})
    d = mpc_design(cfg)
    y, r = np.array([-0.3, 0.1, 0.0, 0.0]), np.array([0.2, 0.0])
    v_step, u, w = _step_solution(cfg, y, r)
    assert w["mpc_converged"] == 1.0
    # the QP in (v, s_hi, s_lo), from the design's matrices, about the steady state that holds r
    P = cfg.plant
    assert d.names == ("theta", "psi", "theta_dot", "psi_dot", "q_theta", "q_psi")
    xa = np.array([y[0] - r[0], y[1] - r[1], y[2], y[3], 0.0, 0.0])
    ff = P.m_h * P.g * P.l_cm / P.K_pp
    u_s = np.linalg.solve(P.K, [P.m_h * P.g * P.l_cm * math.cos(r[0]), 0.0])
    base = np.array([ff * (math.cos(y[0]) - math.cos(r[0])), 0.0]) + u_s
    n = d.H.shape[0]
    N = int(cfg.value("mpc.horizon"))
    nz = N + 2 * N_RATE_POINTS
    assert d.Sx.shape[0] == nz and d.points == list(range(1, N + 1))
    umax = np.array([P.u_p_max, P.u_y_max])
    lim, rates = cfg.value("mpc.theta_limit"), [cfg.value("mpc.rate_max_pitch"),
                                                cfg.value("mpc.rate_max_yaw")]
    z_hi = np.concatenate([np.full(N, lim - r[0]), np.full(N_RATE_POINTS, rates[0]),
                           np.full(N_RATE_POINTS, rates[1])])
    z_lo = np.concatenate([np.full(N, -lim - r[0]), np.full(N_RATE_POINTS, -rates[0]),
                           np.full(N_RATE_POINTS, -rates[1])])
    z0 = d.Sx @ xa
    rho = cfg.value("mpc.rho")
    Hq = sla.block_diag(d.H, 2 * rho * np.eye(2 * nz))
    gq = np.concatenate([d.F @ xa, np.zeros(2 * nz)])
    I = np.eye(nz)
    A = np.block([[d.Sv, -I, np.zeros((nz, nz))], [-d.Sv, np.zeros((nz, nz)), -I]])
    ub_a = np.concatenate([z_hi - z0, z0 - z_lo])  # z <= z_hi + s_hi, z >= z_lo - s_lo
    lbx = np.concatenate([np.tile(-umax - base, n // 2), np.zeros(2 * nz)])
    ubx = np.concatenate([np.tile(umax - base, n // 2), np.full(2 * nz, np.inf)])
    solver = ca.conic("qp", "qrqp", {"h": ca.DM(Hq).sparsity(), "a": ca.DM(A).sparsity()},
                      {"print_iter": False, "print_header": False, "print_info": False})
    sol = solver(h=Hq, g=gq, a=A, lba=-np.inf, uba=ub_a, lbx=lbx, ubx=ubx)
    v_ref = np.array(sol["x"]).ravel()[:n]
    assert np.any(np.isclose(v_ref, np.tile(umax - base, n // 2), atol=1e-6)) or \
        np.any(np.isclose(v_ref, np.tile(-umax - base, n // 2), atol=1e-6))  # a limit is active
    np.testing.assert_allclose(v_step, v_ref, atol=1e-4)
    assert np.all(np.abs(u) <= umax)


def test_pitch_soft_rows_at_every_sample_of_the_horizon():
    """The soft pitch rows are the predicted pitch at every sample k = 1..N of the horizon: row
    k of (Sx, Sv) is the pitch of the augmented model propagated k samples with the blocked
    moves (numpy: A^k and the sum of A^(k-1-j) B over the moves' samples, 1e-12 relative), for
    the rotor-lag model and a horizon of 25."""
    cfg = Config().with_overrides({"actuator.model": "lag", "mpc.horizon": 25})
    d = mpc_design(cfg)
    N = 25
    assert d.points == list(range(1, N + 1)) and len(d.rate_points) == N_RATE_POINTS
    owner = np.repeat(np.arange(len(d.blocks)), d.blocks)
    i = d.names.index("theta")
    for k in range(1, N + 1):
        ref_x = np.linalg.matrix_power(d.Ad, k)[i]
        ref_v = np.zeros(2 * len(d.blocks))
        for j in range(k):
            g = (np.linalg.matrix_power(d.Ad, k - 1 - j) @ d.Bd)[i]
            ref_v[2 * owner[j]:2 * owner[j] + 2] += g
        np.testing.assert_allclose(d.Sx[k - 1], ref_x, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(d.Sv[k - 1], ref_v, rtol=1e-12, atol=1e-14)


def test_command_held_between_the_mpc_samples_and_period_checked():
    """mpc.period = 20 ms at sim.dt = 1 ms: the command changes only at samples 0, 20, 40, ...
    (mpc_sample = 1 there), and a period that is no multiple of sim.dt is refused naming both."""
    r = simulate("mpc", {"sim.duration": 0.5, "disturbance.kind": "sine", "mpc.period": 0.02})
    k = np.arange(len(r.t))
    np.testing.assert_array_equal(r["mpc_sample"], (k % 20 == 0).astype(float))
    du = np.abs(np.diff(r["u_theta"])) + np.abs(np.diff(r["u_psi"]))
    changed = k[1:][du > 0]
    assert len(changed) > 5 and np.all(changed % 20 == 0)
    with pytest.raises(TwinrotorInputError, match=r"mpc.period = 0.0215 s .* sim.dt = 0.001 s"):
        simulate("mpc", {"mpc.period": 0.0215, "sim.duration": 0.1})
    # the analysis samples the loop at mpc.period whatever the metrics' settings (compare's
    # 20 Hz jerk filter is faster than 0.25 / 20 ms); its closed-loop poles equal the typed MPC's
    cfg = Config().with_overrides({**_LOOP, "mpc.period": 0.02})
    lm = loop_model(cfg.with_overrides({"metrics.jerk_bandwidth": 20.0}), "mpc", 0.0)
    Ad, Bd, K = _typed_mpc(cfg)
    rho_typed = np.max(np.abs(np.linalg.eigvals(Ad + Bd @ K)))
    assert lm.dt == 0.02 and np.max(np.abs(lm.poles())) == pytest.approx(rho_typed, rel=1e-4)


def test_square_with_pulses_within_voltage_limits_and_offset_free():
    """A 15 deg pitch square (period 20 s) under a constant pitch disturbance torque (the pulse
    kind with its pulse held from 1 s to the end) and pulses on yaw: the command never exceeds
    the voltage limits (before the loop's saturation), and the steady-state error at the end of
    each constant stretch is below 0.05 deg on both axes, i.e. zero up to the settling band of
    the integral states (numpy on the logged signals)."""
    cfg = {"ref.kind_pitch": "square", "ref.amplitude_pitch": math.radians(15),
           "ref.period_pitch": 20.0, "sim.duration": 20.0, "disturbance.kind": "pulse",
           "disturbance.pulse_period": 100.0, "disturbance.pulse_width": 0.99}
    r = simulate("mpc", cfg)
    umax = np.array([Config().plant.u_p_max, Config().plant.u_y_max])
    u = np.column_stack([r["u_theta"], r["u_psi"]])
    assert np.all(np.abs(u) <= umax)
    assert np.max(np.abs(u[:, 0])) > 0.9 * umax[0]  # the command came near the limit
    assert np.max(np.abs(r["d_theta"])) > 0.5  # the disturbance torque is on (N m)
    for t_end in (9.999, 19.999):
        i = int(np.searchsorted(r.t, t_end))
        for ax, ref in (("theta", "ref_theta"), ("psi", "ref_psi")):
            assert abs(math.degrees(r[ax][i] - r[ref][i])) < 0.05, (ax, t_end)


def test_constraint_study_mpc_keeps_the_range_a_same_bandwidth_pid_leaves():
    """The study (15 deg square, the paper's pulses, 40 s, range +/-20 deg): the PID scaled to
    the MPC's pitch bandwidth matches it within 2 % (-3 dB of the linear loops, recomputed
    here from python-control's frequency response); the MPC's pitch stays within its soft limit
    (17 deg) plus 0.5 deg and the PID's leaves the range (numpy on the logged pitch); the MPC
    never commands beyond 24 V; with the pulse held on (a constant torque) its error at the
    stretches' ends is below 0.01 deg."""
    from twinrotor.studies.constraints import constraint_study

    s = constraint_study(bisections=9)
    assert s.bandwidth_rad_s["pid"] == pytest.approx(s.bandwidth_rad_s["mpc"], rel=0.02)
    th_mpc, th_pid = (np.abs(np.asarray(s.runs[n]["theta"])) for n in ("mpc", "pid"))
    assert th_mpc.max() <= s.range_rad - s.margin_rad + math.radians(0.5)
    assert th_pid.max() > s.range_rad
    assert np.max(np.abs(s.runs["mpc"]["u_theta"])) <= 24.0
    assert s.rows["mpc"]["held_steady_error_rad"] < math.radians(0.01)


def test_generated_c_vm_and_exported_controller_agree_on_a_5_s_run(tmp_path):
    """5 s under the pulse disturbance: the compiled loop (`tr.simulate`, CasADi's C) and the
    CasADi VM (`closed_loop.simulate`) log the same voltages and angles to 1e-9, and the exported
    controller, driven by the independent C plant of tests/test_export.py, gives the same
    voltages to 1e-9 V."""
    import twinrotor as tr
    from test_export import _run_c

    cfg = Config().with_overrides({"disturbance.kind": "pulse", "sim.duration": 5.0})
    c_run, vm_run = tr.simulate("mpc", cfg), simulate("mpc", cfg)
    for name in ("u_theta", "u_psi", "theta", "psi"):
        np.testing.assert_allclose(c_run[name], vm_run[name], rtol=0, atol=1e-9)
    u_c, _ = _run_c(tmp_path, "mpc", cfg, vm_run)[:2]
    u_vm = np.column_stack([vm_run["u_theta"], vm_run["u_psi"]])
    assert np.max(np.abs(u_c - u_vm)) <= 1e-9
    assert np.ptp(u_vm[:, 0]) > 1.0  # the comparison is not vacuous


def test_unconverged_solves_counted_and_warned():
    """mpc.tol = 1e-6 V, 2 iterations and the soft pitch limit at 0.2 rad on a 15 deg square (the
    limit always active): the metric
    solver_unconverged_fraction equals the share of MPC samples whose logged mpc_converged is 0
    (numpy, 1e-12) and, above 5 %, the run warns naming mpc.iterations; the defaults on the same
    run stay below 5 % and do not warn; a scheme without a solver reports NaN."""
    import twinrotor as tr

    cfg = {"ref.kind_pitch": "square", "ref.amplitude_pitch": math.radians(15),
           "ref.period_pitch": 4.0, "sim.duration": 4.0, "disturbance.kind": "pulse"}
    for over, warned in (({"mpc.tol": 1e-6, "mpc.iterations": 2, "mpc.theta_limit": 0.2}, True),
                         ({}, False)):
        r = tr.simulate("mpc", {**cfg, **over})
        at = np.asarray(r["mpc_sample"]) > 0
        share = float(np.mean(1 - np.asarray(r["mpc_converged"])[at]))
        assert r.metrics["solver_unconverged_fraction"] == pytest.approx(share, abs=1e-12)
        assert (share > 0.05) is warned
        assert any("mpc.iterations" in w for w in r.warnings) is warned
    assert math.isnan(tr.simulate("pid", {"sim.duration": 0.5}).metrics[
        "solver_unconverged_fraction"])


def test_hold_step_equals_the_whole_step_between_the_samples():
    """The compiled loops run a multirate scheme's step in two builds (StepContext.every): along
    0.25 s of a pulse run in the CasADi VM, the flag cl_flag is 1 exactly at k % 20 == 0 (numpy,
    mpc.period / sim.dt = 20) and, wherever it is 0, the hold step's next state and log equal
    the whole step's bit for bit; the hold computes no solve (under a tenth of the whole step's
    operations, logged or not), and a scheme without `every` has no hold."""
    cfg = Config().with_overrides({"disturbance.kind": "pulse", "sim.duration": 0.25,
                                   "mpc.period": 0.02})
    cl = closed_loop("mpc", cfg)
    P = cl.vector(cfg)
    z = np.array(cl.init(P)).ravel()
    w = np.zeros(cl.n_ext)
    flags, compared = [], 0
    for k in range(cfg.n_steps):
        flag = float(cl.sample_flag(z, P))
        flags.append(flag)
        z_next, log = (np.array(v).ravel() for v in cl.step(z, w, P))
        if flag == 0.0:
            z_h, log_h = (np.array(v).ravel() for v in cl.step_hold(z, w, P))
            np.testing.assert_array_equal(z_h.view(np.uint64), z_next.view(np.uint64))
            np.testing.assert_array_equal(log_h.view(np.uint64), log.view(np.uint64))
            compared += 1
        z = z_next
    k = np.arange(cfg.n_steps)
    np.testing.assert_array_equal(flags, (k % 20 == 0).astype(float))
    assert compared == cfg.n_steps - 13
    for log in (False, True):
        hold, _ = cl.multirate(log)
        full = cl.step if log else cl.step_without_log
        assert 10 * hold.n_instructions() < full.n_instructions()
    pid = closed_loop("pid-afc", cfg)
    assert pid.sample_flag is None and pid.step_hold is None and pid.multirate() is None


def test_shortcut_step_equals_the_whole_step_where_no_limit_is_active():
    """Where the unconstrained solution is within the voltage limits with every soft row in its
    range it is the QP's minimiser, and the step built with that condition the constant 1
    (StepContext.shortcut) computes no iteration: along 1 s of a 15 deg pitch step under the
    pulse disturbance in the CasADi VM, at every MPC sample where the whole step logs
    mpc_unconstrained = 1 the shortcut step's next state and log equal the whole step's bit for
    bit and its second output (mpc_shortcut) says 1, where it logs 0 the shortcut's says 0 (both
    occur: the pitch's soft limit at 17 deg is active on the way up); between the samples
    mpc_shortcut is 1 (no solve is used there) and the shortcut step equals the whole step too.
    The solution it takes is the minimiser: at a small error the command equals the typed MPC's
    unconstrained first move (its KKT system, 1e-9 V). The compiled loop (lanes) runs the
    shortcut build where every lane's condition is 1 and the whole step elsewhere, counted per
    group, with the same final states as the VM, also for lanes of different mpc.period in one
    group (their samples fall apart: mostly the shortcut build still)."""
    cfg = Config().with_overrides({"disturbance.kind": "pulse", "sim.duration": 1.0,
                                   "sim.ref_pitch": math.radians(15.0),
                                   "mpc.theta_limit": math.radians(17.0)})
    cl = closed_loop("mpc", cfg)
    P = cl.vector(cfg)
    z = np.array(cl.init(P)).ravel()
    w = np.zeros(cl.n_ext)
    i, u = cl.shortcut_index, cl.log_names.index("mpc_unconstrained")
    seen = {0.0: 0, 1.0: 0}
    for k in range(cfg.n_steps):
        z_next, log = (np.array(v).ravel() for v in cl.step(z, w, P))
        if float(cl.sample_flag(z, P)):
            z_s, log_s = (np.array(v).ravel() for v in cl.step_shortcut(z, w, P))
            _, flag = (np.array(v).ravel() for v in cl.step_shortcut_without_log(z, w, P))
            assert flag[0] == log[i] == log_s[i] == log[u]
            seen[float(log[i])] += 1
        else:  # between the samples the shortcut holds (no solve is used there)
            z_s, log_s = (np.array(v).ravel() for v in cl.step_shortcut(z, w, P))
            assert log[i] == 1.0 and log[u] == 0.0
        if log[i] == 1.0:
            z_2, flag = (np.array(v).ravel() for v in cl.step_shortcut_without_log(z, w, P))
            np.testing.assert_array_equal(z_s.view(np.uint64), z_next.view(np.uint64))
            np.testing.assert_array_equal(log_s.view(np.uint64), log.view(np.uint64))
            np.testing.assert_array_equal(z_2.view(np.uint64), z_next.view(np.uint64))
        z = z_next
    assert seen[0.0] >= 1 and seen[1.0] >= 20, seen
    assert 10 * cl.step_shortcut_without_log.n_instructions() < cl.step_without_log.n_instructions()
    # the minimiser: the typed MPC's first move on the exact state at a small error
    lcfg = Config().with_overrides(_LOOP)
    _, _, K = _typed_mpc(lcfg)
    y, r = np.array([0.01, -0.02, 0.003, 0.0]), np.zeros(2)
    v_step, _, wint = _step_solution(lcfg, y, r)
    assert wint["mpc_unconstrained"] == 1.0 and wint["mpc_residual"] == 0.0
    xa = np.array([y[0], y[1], y[2], y[3], 0.0, 0.0])
    np.testing.assert_allclose(v_step[:2], K @ xa, rtol=0, atol=1e-9)
    # the compiled loop's choice per group of lanes
    from twinrotor.codegen.loop import compiled_loop

    loop = compiled_loop(cl)
    rows = np.array([cl.vector(cfg.with_overrides({"disturbance.seed": s})) for s in range(3)])
    loop.step_counts()
    Z = loop.run(rows, 1)
    counts = loop.step_counts()
    samples = cfg.n_steps // 20
    assert counts["shortcut"] >= 1 and counts["whole"] >= 1
    assert counts["shortcut"] + counts["whole"] == samples * -(-len(rows) // getattr(loop, "lanes", 1))
    for j in range(len(rows)):
        np.testing.assert_allclose(Z[j], cl.run(rows[j])[0].ravel(), rtol=1e-12, atol=1e-12)
    mixed = np.array([cl.vector(cfg.with_overrides({"mpc.period": T, "disturbance.seed": 1}))
                      for T in (0.02, 0.01, 0.005)])
    loop.step_counts()
    Z = loop.run(mixed, 1)
    counts = loop.step_counts()
    assert counts["whole"] < counts["shortcut"], counts
    for j in range(len(mixed)):
        np.testing.assert_allclose(Z[j], cl.run(mixed[j])[0].ravel(), rtol=1e-12, atol=1e-12)
