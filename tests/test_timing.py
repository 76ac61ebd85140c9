"""The loop's timing (twinrotor.model.timing): the I/O delay as a z^-d chain of commands, the
sampling jitter and missed deadlines, against independent references: a loop typed by hand
(scipy's zero-order hold of the pitch axis, the PID's transfer function, z^-d), a variable-step
integration of the paper's typed equations between the jittered instants with the generator's
draws computed in integers, the ideal loop itself, and the simple AFC recursion."""

import math

import control as ct
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq
from scipy.signal import cont2discrete

import twinrotor as tr
from reference import minstd
from test_model import typed_eqs_7_8
from twinrotor.analysis import (
    analyze_loops, inertia_model, inertia_ratio_range, loop_model, loop_transfer, margins,
    step_comparison,
)
from twinrotor.analysis.report import margins_report
from twinrotor.closed_loop import closed_loop, simulate
from twinrotor.codegen.controller import export_controller
from twinrotor.codegen.loop import compiled_loop
from twinrotor.disturbances import seed_state
from twinrotor.errors import TwinrotorInputError
from twinrotor.model.timing import JITTER_SEED_OFFSET
from twinrotor.params import Config

DEG = math.pi / 180
_M = 2147483647


def _typed_pitch_loop(cfg, d, w):
    """L(e^{j w dt}) of the pitch loop typed by hand: z^-d times the PID's Kp + Ki dt z/(z-1) +
    Kd (z-1)/((tf+dt) z - tf) times the zero-order hold (scipy) of J theta'' = -D_p theta' +
    K_pp u at theta0 = 0 (the gravity torque's slope m g l sin(theta) is 0 there; the yaw states
    do not reach pitch), J = J_p + m_h l_cm^2 (eq. 7)."""
    P, dt, p = cfg.plant, cfg.value("sim.dt"), cfg.pid
    J = P.J_p + P.m_h * P.l_cm ** 2
    Ad, Bd, Cd, Dd, _ = cont2discrete((np.array([[0.0, 1.0], [0.0, -P.D_p / J]]),
                                       np.array([[0.0], [P.K_pp / J]]), np.array([[1.0, 0.0]]),
                                       np.zeros((1, 1))), dt, method="zoh")
    z = np.exp(1j * np.asarray(w) * dt)
    G = np.array([(Cd @ np.linalg.solve(zi * np.eye(2) - Ad, Bd))[0, 0] for zi in z])
    tf = p.d_filter
    C = p.kp_pitch + p.ki_pitch * dt * z / (z - 1) + p.kd_pitch * (z - 1) / ((tf + dt) * z - tf)
    return z ** (-d) * C * G


def test_delayed_pid_loop_equals_the_typed_loop_and_loses_omega_c_dt_of_phase():
    """Property: with sim.io_delay = d the pitch loop that margins builds (other axis open) is
    z^-d times the undelayed one; reference: the loop typed by hand (_typed_pitch_loop), its
    frequency response to 1e-7 relative at 40 frequencies from 0.1 to 1000 rad/s for d = 1, 3
    (near pi/dt, where |L| is 1e-4, RK4 and the zero-order hold part by 1e-6), and its
    phase margin from a brentq crossover search to 1e-5 deg. Then the report of `margins
    --controller pid --set sim.io_delay=1` (the other axis closed, as the command runs): its
    phase margin is lower by omega_c dt (deg, omega_c the undelayed gain crossover) to within
    5 % of that drop on both axes, and it states the delay in its JSON."""
    w = np.logspace(-1, 3, 40)
    for d in (1, 3):
        cfg = Config().with_overrides({"sim.io_delay": d})
        L = loop_transfer(loop_model(cfg, "pid", 0.0), "pitch", "open")
        got = ct.frequency_response(L, w).complex.ravel()
        ref = _typed_pitch_loop(cfg, d, w)
        assert np.max(np.abs(got - ref) / np.abs(ref)) < 1e-7, d
        wc = brentq(lambda x: abs(_typed_pitch_loop(cfg, d, [x])[0]) - 1, 1.0, 300.0, xtol=1e-12)
        pm = 180.0 + math.degrees(np.angle(_typed_pitch_loop(cfg, d, [wc])[0]))
        assert margins(L, "pitch").phase_margin_deg == pytest.approx(pm, abs=1e-5)
    r0, _ = margins_report("pid", Config(), quick=True)
    r1, _ = margins_report("pid", Config().with_overrides({"sim.io_delay": 1}), quick=True)
    assert r1["run"]["timing"]["io_delay_samples"] == 1 and "z^-1" in r1["run"]["model"]
    for ax in ("pitch", "yaw"):
        drop = r0[ax]["phase_margin_deg"] - r1[ax]["phase_margin_deg"]
        want = math.degrees(r0[ax]["gain_crossover_rad_s"] * 1e-3)
        assert drop == pytest.approx(want, rel=0.05), ax


@pytest.mark.parametrize("controller", ["pid", "pid-afc"])
def test_delayed_linear_loop_step_matches_simulate(controller):
    """Property: the linear loop with the z^-3 chain starts where simulate starts and follows it;
    reference: simulate's nonlinear run with sim.io_delay = 3, a 1 deg step of both references
    for 3 s without saturation, to 1e-3 of the step at every sample (the residual is the PID's
    ~3 deg yaw excursion, as without the delay)."""
    m = loop_model(Config().with_overrides({"sim.duration": 3.0, "sim.io_delay": 3}), controller,
                   0.0, step=(DEG, DEG))
    c = step_comparison(m)
    assert c.saturation_fraction == (0.0, 0.0)
    assert np.max(np.abs(c.linear - c.nonlinear)) < 1e-3 * DEG


def test_the_plant_holds_the_command_of_d_samples_before():
    """Property: the plant holds u_{k-d} over sample k, the trim voltages before the first
    command arrives, and its torque is that of the voltage it holds; reference: the command log
    shifted by d samples (exact; the trim of K u = [m g l_cm, 0] to 1e-13), for d = 2, and the
    run with d = 0 equals the ideal loop's
    (the same log, bit for bit)."""
    cfg = Config().with_overrides({"sim.duration": 0.5, "disturbance.kind": "pulse",
                                   "disturbance.pulse_delay": 0.1})
    plain = simulate("pid-afc", cfg)
    assert np.array_equal(simulate("pid-afc", cfg.with_overrides({"sim.io_delay": 0})).signals,
                          plain.signals)
    r = simulate("pid-afc", cfg.with_overrides({"sim.io_delay": 2}))
    g = dict(zip(r.names, r.signals))
    u, v = np.vstack([g["u_theta"], g["u_psi"]]), np.vstack([g["v_theta"], g["v_psi"]])
    trim = tr.analysis.trim(cfg.plant, 0.0)
    assert np.array_equal(v[:, 2:], u[:, :-2])
    np.testing.assert_allclose(v[:, :2], np.column_stack([trim, trim]), rtol=1e-13)
    tau = cfg.plant.K @ v
    np.testing.assert_allclose(np.vstack([g["tau_theta"], g["tau_psi"]]), tau, rtol=1e-15,
                               atol=1e-15)
    assert not np.array_equal(r.signals, plain.signals)


def _draws(seed, n, jitter, miss, dt):
    """The wake-up latencies and deadline misses of n samples, from MINSTD in integers."""
    s = minstd(seed_state(seed + JITTER_SEED_OFFSET), 2 * n)
    s1, s2 = np.array(s[0::2], float), np.array(s[1::2], float)
    return jitter * dt * ((s1 - 1) / (_M - 2)), s2 / _M < miss


def test_jittered_samples_and_missed_deadlines_match_a_typed_reference():
    """Property: sample k is taken e_k after t_k (e_k uniform on [0, sim.jitter dt]) and misses
    its deadline with probability sim.jitter_miss, the plant holding its previous voltage until
    t_k + e_k and then the new command (or, after a miss, keeping it); reference: the draws of
    the MINSTD generator computed in Python integers, and the paper's equations (7)-(8) typed by
    hand integrated by scipy (DOP853, rtol 1e-12) from each logged state x_k over [t_k, t_k +
    e_k] with the held voltage and on to t_{k+1} with the next: the measured angles (the exact
    sensor) equal the state at t_k + e_k and x_{k+1} the state at t_{k+1}, to 1e-11 (RK4's
    error on steps of at most 1 ms), the applied voltages the command of d = 1 samples before
    or the held one, exactly. 300 samples, jitter 0.8 dt, misses 20 %."""
    dt, n, jit, miss = 1e-3, 300, 0.8, 0.2
    cfg = Config().with_overrides({"sim.duration": n * dt, "sim.io_delay": 1,
                                   "sim.jitter_model": "uniform", "sim.jitter": jit,
                                   "sim.jitter_miss": miss, "sim.jitter_seed": 7})
    r = simulate("pid", cfg)
    g = dict(zip(r.names, r.signals))
    lat, missed = _draws(7, n, jit, miss, dt)
    assert 0.15 < missed.mean() < 0.25 and lat.max() > 0.7 * dt
    u = np.vstack([g["u_theta"], g["u_psi"]])
    v = np.vstack([g["v_theta"], g["v_psi"]])
    x = np.vstack([g[k] for k in ("theta", "psi", "theta_dot", "psi_dot")])
    # sample 0: the trim of before t = 0 (held after a miss, or u_{-1}); K u = [m g l_cm, 0]
    np.testing.assert_allclose(v[:, 0], tr.analysis.trim(cfg.plant, 0.0), rtol=1e-13)
    held = v[:, 0]
    for k in range(1, n):
        want = held if missed[k] else u[:, k - 1]
        assert np.array_equal(v[:, k], want), k
        held = v[:, k]
    P = cfg.plant
    worst = 0.0
    for k in range(n - 1):
        v_before = v[:, k - 1] if k else v[:, 0]  # before t = 0 and at sample 0: the trim
        sol = solve_ivp(lambda t, s: typed_eqs_7_8(s, v_before, (0.0, 0.0), P), (0.0, lat[k]),
                        x[:, k], method="DOP853", rtol=1e-12, atol=1e-14)
        x_e = sol.y[:, -1]
        worst = max(worst, abs(x_e[0] - g["theta_meas"][k]), abs(x_e[1] - g["psi_meas"][k]))
        sol = solve_ivp(lambda t, s: typed_eqs_7_8(s, v[:, k], (0.0, 0.0), P), (lat[k], dt), x_e,
                        method="DOP853", rtol=1e-12, atol=1e-14)
        worst = max(worst, float(np.max(np.abs(sol.y[:, -1] - x[:, k + 1]))))
    assert worst < 1e-11, worst


def test_zero_jitter_and_no_misses_equal_the_ideal_loop_exactly():
    """Property: the jittered loop with sim.jitter = 0 and sim.jitter_miss = 0 is the ideal loop;
    reference: the ideal loop's log and final state (every entry they share), bit for bit, on
    the Quanser rig (encoders, rotor lag, stops) with a random disturbance, PID-AFC with an I/O
    delay of 1 and LQR+I without one."""
    base = tr.Config.rig("quanser").with_overrides({"sim.duration": 0.6, "disturbance.kind": "random"})
    for name, d in (("pid-afc", 1), ("lqr-i", 0)):
        ideal = base.with_overrides({"sim.io_delay": d})
        jit = ideal.with_overrides({"sim.jitter_model": "uniform"})
        a, b = simulate(name, ideal), simulate(name, jit)
        assert np.array_equal(a.signals, b.signals), name
        la, lb = closed_loop(name, ideal), closed_loop(name, jit)
        za, zb = la.run(la.vector(ideal))[0].ravel(), lb.run(lb.vector(jit))[0].ravel()
        zb = dict(zip(lb.z.names, zb))
        assert np.array_equal(za, [zb[n] for n in la.z.names]), name
        assert len(lb.z) == len(la.z) + (1 if d else 3)  # jit_rng (and u_plant_* without a delay)


def test_generated_c_lanes_and_vm_agree_with_delay_and_jitter():
    """Property: the loop with an I/O delay of 2, jitter 0.3 dt and 5 % misses runs the same in
    every engine; reference: CasADi's C one scenario per call (the exact lanes equal it bit for
    bit), the CasADi VM (the default lanes to 1e-12, the exact ones bit for bit), and the
    compiled logged run (tr.simulate) the VM's log; PID-AFC on the Quanser rig, 7 scenarios of
    two lengths, random disturbance and jitter seeds."""
    base = tr.Config.rig("quanser").with_overrides({
        "sim.io_delay": 2, "sim.jitter_model": "uniform", "sim.jitter": 0.3,
        "sim.jitter_miss": 0.05, "disturbance.kind": "random"})
    cl = closed_loop("pid-afc", base)
    cfgs = [base.with_overrides({"disturbance.seed": i, "sim.jitter_seed": i,
                                 "sim.duration": 0.35 if i % 2 else 0.2}) for i in range(7)]
    P = np.array([cl.vector(c) for c in cfgs])
    exact = compiled_loop(cl, "c-exact").run(P, 2)
    np.testing.assert_array_equal(exact, compiled_loop(cl, "c-scalar").run(P, 1))
    vm = np.array([cl.run(p)[0].ravel() for p in P])
    np.testing.assert_array_equal(exact, vm)
    np.testing.assert_allclose(compiled_loop(cl).run(P, 2), vm, rtol=1e-12, atol=1e-12)
    got, want = tr.simulate("pid-afc", cfgs[1], check=False), simulate("pid-afc", cfgs[1])
    np.testing.assert_allclose(got.signals, want.signals, rtol=1e-12, atol=1e-12)


def test_afc_stable_range_shrinks_with_the_delay_and_margins_says_so():
    """Property: the stable IN/J range narrows with each sample of I/O delay (the ranges of
    d = 0..3 nested, each narrower). The AFC's T' is the torque of the command the plant holds
    (with afc.torque = command its own command of d samples before the previous one, as a torque
    sensor, afc.torque = true, reads it), so its recursion without damping and PID is tau_k = WF
    (1 - rho) tau_{k-1-d}, stable for 0 < rho < 2 at WF = 1 whatever d: the upper edge stays at
    2 (1 %) and the PID moves the lower one; both sources give the same ranges (1e-9). The
    margins report states the range without the delay beside it."""
    base = Config().with_overrides({"afc.torque": "command"})
    ranges = [inertia_ratio_range(model=inertia_model(base.with_overrides({"sim.io_delay": d}),
                                                      0.0, "pid-afc"), axis="both")
              for d in range(4)]
    for a, b in zip(ranges, ranges[1:]):
        assert a.low < b.low and b.high < a.high
    assert ranges[3].high == pytest.approx(2.0, rel=0.01)
    sensor = inertia_ratio_range(model=inertia_model(Config().with_overrides({"sim.io_delay": 3}),
                                                     0.0, "pid-afc"), axis="both")
    assert sensor.high == pytest.approx(2.0, rel=0.01)
    np.testing.assert_allclose(sensor.as_list(), ranges[3].as_list(), rtol=1e-9)
    r, _ = margins_report("pid-afc", base.with_overrides({"sim.io_delay": 2}), quick=True)
    assert r["afc"]["inertia_ratio_stable_both_without_delay"] == pytest.approx(
        ranges[0].as_list())
    assert "narrower than" in r["afc"]["io_delay_effect"]


def test_timing_refused_where_it_cannot_run_and_export_states_the_delay(tmp_path):
    """Bad timing input names the key and what is valid; the exported controller's README states
    the I/O delay it was simulated with and how a plant server reproduces it."""
    for sets, needle in (({"sim.jitter": 0.1}, "sim.jitter = 0.1 needs sim.jitter_model = uniform"),
                         ({"sim.jitter_miss": 0.1}, "sim.jitter_miss"),
                         ({"sim.io_delay": 1, "afc.substeps": 2}, "afc.substeps = 2"),
                         ({"sim.jitter_model": "uniform", "afc.delay": 0}, "afc.delay = 0"),
                         ({"sim.io_delay": -1}, "sim.io_delay"),
                         ({"sim.jitter_model": "uniform", "sim.jitter": 1.0}, "sim.jitter")):
        with pytest.raises(TwinrotorInputError) as exc:
            Config().with_overrides(sets)
        assert needle in str(exc.value)
    assert Config().with_overrides({"sim.io_delay": 0}).digest() == Config().digest()
    assert Config().with_overrides({"sim.io_delay": 1}).digest() != Config().digest()
    export_controller("pid", Config().with_overrides({"sim.io_delay": 2}), out=tmp_path)
    text = " ".join((tmp_path / "README.md").read_text().split())
    assert "`sim.io_delay = 2`" in text and "applies the command of step k over step k + 2" in text


def test_timing_study_quick_writes_its_report_and_each_cell_is_two_runs():
    """`scripts/timing_study.py --quick` writes its report, table and figures (PNG, linked from
    the report); a jittered cell of its table (PID-AFC, d = 2, 30 % of dt, seed 0) is the RMS
    over t >= 10 s of the angles' difference of the two runs it names; reference: the two runs
    in the CasADi VM (closed_loop.simulate) and the RMS in numpy, 1e-9 relative; the error
    without delay and jitter is the issue's 0.28 / 0.57 deg to the printed digits."""
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    import pandas as pd

    root = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as tmp:
        proc = subprocess.run([sys.executable, str(root / "scripts" / "timing_study.py"),
                               "--quick", "--out", tmp], capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
        out = Path(tmp)
        text = (out / "report.md").read_text()
        for fig in ("heatmap_pitch", "heatmap_yaw", "delay"):
            assert (out / "figures" / f"{fig}.png").read_bytes()[:4] == b"\x89PNG"
            assert f"figures/{fig}.png" in text
        table = pd.read_csv(out / "timing.csv")
    assert "Monte-Carlo" in text and len(table) == 4 and table["stable"].all()
    cfg = tr.Config.rig("quanser").with_overrides({
        "disturbance.kind": "pulse", "sim.duration": 12.0, "sim.io_delay": 2,
        "sim.jitter_model": "uniform", "sim.jitter": 0.3, "sim.jitter_seed": 0})
    hit = simulate("pid-afc", cfg)
    calm = simulate("pid-afc", cfg.with_overrides({"disturbance.kind": "none"}))
    late = hit.t >= 10.0 - 1e-9
    row = table[(table["io_delay"] == 2) & np.isclose(table["jitter"], 0.3)].iloc[0]
    for ax, sig in (("pitch", "theta"), ("yaw", "psi")):
        ref = math.degrees(math.sqrt(np.mean((hit[sig] - calm[sig])[late] ** 2)))
        assert row[f"{ax}_dist_error_deg"] == pytest.approx(ref, rel=1e-9)
    row = table[(table["io_delay"] == 0) & (table["jitter"] == 0.0)].iloc[0]
    assert (round(row["pitch_dist_error_deg"], 2), round(row["yaw_dist_error_deg"], 2)) == (0.28, 0.57)


def test_sweep_axes_of_the_delay_and_the_jitter_equal_simulate():
    """Property: sim.io_delay (a build option: one library per value) and sim.jitter with its
    seed (run-time) are sweep axes; reference: each row's metrics equal closed_loop.simulate's of
    the same scenario (the VM), 1e-9 relative; the rows of different delays or seeds differ.
    PID-AFC on the rig, 0.4 s (the delay-2 library is the one of the engines' test above)."""
    from twinrotor.engines.sweep import Sweep, run_sweep

    base = {**tr.Config.rig("quanser").overrides(), "sim.duration": 0.4,
            "sim.jitter_model": "uniform", "disturbance.kind": "pulse",
            "disturbance.pulse_delay": 0.1}
    sw = Sweep(axes=(("controller", ("pid-afc",)), ("sim.io_delay", (0, 2)),
                     ("sim.jitter", (0.0, 0.5)), ("sim.jitter_seed", (0, 1))),
               base=tuple(base.items()))
    df = run_sweep(sw, workers=2)
    assert len(df) == 8 and df["pitch_iae"].nunique() >= 6
    for _, row in df.iterrows():
        cfg = Config().with_overrides({**base, "sim.io_delay": int(row["sim.io_delay"]),
                                       "sim.jitter": float(row["sim.jitter"]),
                                       "sim.jitter_seed": int(row["sim.jitter_seed"])})
        m = simulate("pid-afc", cfg, log=False).metrics
        for k in ("pitch_iae", "yaw_iae", "pitch_overshoot", "yaw_control_energy"):
            assert row[k] == pytest.approx(m[k], rel=1e-9), k
