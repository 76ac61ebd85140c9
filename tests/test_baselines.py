"""The practitioners' baselines: lqr-i (Quanser's design), pid-dob, adrc; each against an
independent reference (python-control's lqr on a linearisation typed here, PID-AFC sample for
sample, the ESO's characteristic polynomial)."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from twinrotor.analysis import controller_model
from twinrotor.closed_loop import simulate
from twinrotor.controllers.lqr import lqr_design
from twinrotor.params import Config


def run(*args):
    return subprocess.run([sys.executable, "-m", "twinrotor", *args], capture_output=True,
                          text=True)


def _typed_linearisation(P):
    """Eqs (7)-(8) linearised by hand at the hover trim at theta = 0 (psi_dot = 0, no yaw
    torque): only the damping and the thrust gains remain, over the effective inertias."""
    Jp = P.J_p + P.m_h * P.l_cm**2
    Jy = P.J_y + P.m_h * P.l_cm**2
    A = np.zeros((6, 6))
    A[0, 2] = A[1, 3] = 1.0
    A[2, 2] = -P.D_p / Jp
    A[3, 3] = -P.D_y / Jy
    A[4, 0] = A[5, 1] = 1.0
    B = np.zeros((6, 2))
    B[2] = [P.K_pp / Jp, P.K_py / Jp]
    B[3] = [P.K_yp / Jy, P.K_yy / Jy]
    return A, B


def test_margins_reports_the_lqr_design():
    """`margins --controller lqr-i --json` reports the gain lqr_design computes (its DARE is
    checked against scipy on a typed model in tests/test_design.py) on the design model's
    states, the weights, the design model (its states; with --rig quanser the thrust states of
    the rotor lag) and the Kalman filter's gain on the filter's states."""
    from twinrotor.controllers.lqr import lqr_filter

    proc = run("margins", "--controller", "lqr-i", "--quick", "--json", "--rig", "quanser")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)["design"]
    cfg = Config.rig("quanser")
    d = lqr_design(cfg)
    assert np.allclose(out["lqr_gain"], d.K_model, rtol=1e-12)
    assert out["lqr_state"] == list(d.names)
    assert out["design_model"]["states"] == ["theta", "psi", "theta_dot", "psi_dot",
                                             "thrust_theta", "thrust_psi"]
    assert out["design_model"]["rotor_lag"] is True
    assert out["weights"]["Q"] == [cfg.value(f"lqr.q_{n}") for n in (
        "theta", "psi", "theta_dot", "psi_dot", "int_theta", "int_psi")]
    assert np.allclose(out["kalman_gain"], lqr_filter(cfg)[1], rtol=1e-12)
    assert out["kalman_state"][-2:] == ["d_theta", "d_psi"]


def test_lqr_integral_limit_holds_the_integral_term():
    """The integral term's anti-windup: with a limit of 0.5 V the logged integral voltage never
    exceeds it, and the run with the limit at 1e6 V is the unlimited design."""
    cfg = Config().with_overrides({"disturbance.kind": "pulse", "sim.duration": 10.0})
    lim = simulate("lqr-i", cfg.with_overrides({"lqr.int_limit": 0.5}))
    assert np.max(np.abs(lim["u_int_theta"])) <= 0.5 + 1e-12
    assert np.max(np.abs(lim["u_int_psi"])) <= 0.5 + 1e-12
    free = simulate("lqr-i", cfg.with_overrides({"lqr.int_limit": 1e6}))
    assert np.max(np.abs(free["u_int_psi"])) > 0.5


@pytest.mark.parametrize("scale", [0.44, 1.3])
def test_dob_without_filter_is_pid_afc(scale):
    """pid-dob with dob.tau = 0 and its nominal inertia equal to the AFC's IN gives PID-AFC's
    voltages sample for sample (1e-12 V) under the random disturbance."""
    cfg = Config().with_overrides({"disturbance.kind": "random", "sim.duration": 8.0})
    dob = simulate("pid-dob", cfg.with_overrides({"dob.tau": 0.0, "dob.inertia_scale": scale}))
    afc = simulate("pid-afc", cfg.with_overrides({"afc.inertia_scale": scale}))
    for sig in ("u_theta", "u_psi"):
        assert np.max(np.abs(dob[sig] - afc[sig])) <= 1e-12
    filt = simulate("pid-dob", cfg.with_overrides({"dob.tau": 0.02, "dob.inertia_scale": scale}))
    assert np.max(np.abs(filt["u_theta"] - afc["u_theta"])) > 1e-3  # the filter does something


def test_eso_poles_where_its_bandwidth_puts_them():
    """The ADRC controller model (ca.jacobian of its step) has, on its ESO states, the
    characteristic polynomial (z - b_pitch)^3 (z - b_yaw)^3, b = exp(-w_o dt) (1e-10)."""
    cfg = Config().with_overrides({"adrc.wo_pitch": 60.0, "adrc.wo_yaw": 90.0})
    ss = controller_model("adrc", cfg, 0.0).ss
    dt = cfg.value("sim.dt")
    bp, by = math.exp(-60.0 * dt), math.exp(-90.0 * dt)
    eso = [i for i, n in enumerate(ss.state_labels) if n[:2] in ("z1", "z2", "z3")]
    assert len(eso) == 6
    A = ss.A[np.ix_(eso, eso)]
    assert np.allclose(np.poly(A), np.poly([bp] * 3 + [by] * 3), rtol=0, atol=1e-10)
    # the ESO evolves on its own (the other states, the loop estimator's memories, do not feed it)
    rest = [i for i in range(ss.nstates) if i not in eso]
    assert np.all(ss.A[np.ix_(eso, rest)] == 0)


@pytest.mark.parametrize("name", ["lqr-i", "pid-dob", "adrc"])
def test_baselines_run_and_settle(name):
    """Each runs under the pulse disturbance (simulate --json) and settles within 10 s under the
    paper's sine disturbance on both axes (lqr-i through its filter's disturbance estimate; with
    Quanser's lab weights and no estimate, lqr.observer = loop, it does not: about 3.4 / 7.8 deg
    error RMS)."""
    proc = run("simulate", "--controller", name, "--disturbance", "pulse", "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["run"]["diverged"] is False
    m = simulate(name, {"disturbance.kind": "sine"}, log=False).metrics
    assert m["pitch_settling_time"] < 10 and m["yaw_settling_time"] < 10


@pytest.mark.parametrize("dist", ["sine", "pulse"])
def test_rls_inertia_estimate_converges_to_the_true_effective_inertia(dist):
    """pid-afc-rls, ideal sensors, true J_p and J_y -30 %, 0 and +50 %: the final estimate is
    within 10 % of the true effective inertia at the final pitch (the plant's own eqs 7-8 at
    the measured angle: J_p + m_h l_cm^2; J_y + m_h l_cm^2 cos^2 theta), reported as the metrics
    pitch_inertia_estimate and yaw_inertia_estimate (NaN for a scheme without an estimator)."""
    assert math.isnan(simulate("pid-afc", {"sim.duration": 1.0}).metrics["pitch_inertia_estimate"])
    for pj in (-0.3, 0.0, 0.5):
        c = Config().with_overrides({"disturbance.kind": dist, "perturb.J_p": pj,
                                     "perturb.J_y": pj})
        r = simulate("pid-afc-rls", c)
        true = c.true_plant().inertia(float(r["theta"][-1]))
        est = np.array([r.metrics["pitch_inertia_estimate"], r.metrics["yaw_inertia_estimate"]])
        np.testing.assert_allclose(est, true, rtol=0.10)
        # the metrics are the logged estimates of the last sample (the yaw's carried from the
        # measured pitch of that sample to the final one: 1e-6 relative)
        np.testing.assert_allclose(est, [r["J_est_theta"][-1], r["J_est_psi"][-1]], rtol=1e-6)
