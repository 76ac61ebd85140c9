"""The PID's gain schedule over the pitch (pid.schedule = pitch): its design against the roots of
the characteristic polynomial typed here from eqs 7-8 linearised by hand, its interpolation
against numpy's, and the margins at every trim of its grid against the typed poles."""

import math

import numpy as np
import pytest

from twinrotor.analysis import loop_model
from twinrotor.analysis.report import margins_report
from twinrotor.closed_loop import simulate
from twinrotor.controllers.pid import schedule_table
from twinrotor.model.plant import Plant
from twinrotor.params import Config


def _typed_poles(p, theta, axis, kp, ki, kd, k_ff):
    """Roots of J s^3 + (D + K Kd) s^2 + (k + K Kp) s + K Ki for one axis of eqs 7-8 linearised
    at rest at ``theta``: J_p + m l^2 and d/dtheta of the gravity torque m g l cos(theta) less
    the feed-forward k_ff m g l cos(theta) (pitch); J_y + m l^2 cos^2(theta) (yaw)."""
    ml2, mgl = p.m_h * p.l_cm**2, p.m_h * p.g * p.l_cm
    if axis == 0:
        J, D, K, k = p.J_p + ml2, p.D_p, p.K_pp, -(1 - k_ff) * mgl * math.sin(theta)
    else:
        J, D, K, k = p.J_y + ml2 * math.cos(theta) ** 2, p.D_y, p.K_yy, 0.0
    return np.sort_complex(np.roots([J, D + K * kd, k + K * kp, K * ki]))


@pytest.mark.parametrize("k_ff,ref", [(0.0, 0.0), (1.0, 0.0), (0.0, math.radians(20.0))])
def test_schedule_keeps_the_reference_poles_at_every_trim(k_ff, ref):
    """At each of the 9 trims the scheduled gains put the typed closed-loop roots where Table
    4's gains put them at the reference trim (1e-9 relative); Table 4's gains themselves, at
    the same trims, move them (the yaw's inertia by cos^2, without the feed-forward gravity)."""
    cfg = Config().with_overrides({"pid.schedule": "pitch", "pid.k_ff": k_ff,
                                   "pid.schedule_ref": ref})
    t = schedule_table(cfg)
    p = Plant()
    assert len(t["trims_rad"]) == 9 and t["trims_rad"][0] == -p.theta_max
    table4 = ((55.0, 30.0, 15.0), (65.0, 35.0, 25.0))
    moved = 0.0
    for i, th in enumerate(t["trims_rad"]):
        for ax in (0, 1):
            want = _typed_poles(p, ref, ax, *table4[ax], k_ff)
            got = _typed_poles(p, th, ax, t["kp"][ax][i], t["ki"][ax][i], t["kd"][ax][i], k_ff)
            np.testing.assert_allclose(got, want, rtol=1e-9)
            fixed = _typed_poles(p, th, ax, *table4[ax], k_ff)
            moved = max(moved, float(np.max(np.abs(fixed - want) / np.abs(want))))
    assert moved > 0.05


def test_scheduled_gains_are_linear_in_the_measured_pitch():
    """On the rig the pitch rises from the stop at -40.5 deg to 20 deg: the logged gains equal
    numpy's linear interpolation of the schedule's table on the measured pitch (1e-12
    relative), held at the grid's ends; with the schedule off they are Table 4's, exactly."""
    cfg = Config.rig("quanser").with_overrides({"pid.schedule": "pitch", "sim.duration": 3.0,
                                                "pid.schedule_points": 5})
    r = simulate("pid", cfg)
    t = schedule_table(cfg)
    th = r["theta_meas"]
    assert th.min() < t["trims_rad"][0] + 1e-3 and th.max() > math.radians(15)
    for g in ("kp", "ki", "kd"):
        for i, sig in enumerate(("theta", "psi")):
            want = np.interp(th, t["trims_rad"], t[g][i])
            np.testing.assert_allclose(r[f"{g}_{sig}"], want, rtol=1e-12, atol=0)
    off = simulate("pid", cfg.with_overrides({"pid.schedule": "off"}))
    assert np.all(off["kd_psi"] == 25.0) and np.all(off["kp_theta"] == 55.0)


def test_margins_at_every_trim_and_its_poles():
    """margins reports the loop at each trim of the grid (the two ends here, k_ff = 0), the
    entry at -40.5 deg the report's own at theta0 = -40.5 deg; at each trim the discrete closed
    loop has poles at exp(s dt) of the typed reference roots s (each within 6 % of its distance
    from z = 1: sampling and the cross couplings the design leaves out), while Table 4's fixed
    gains move some by more than 20 %."""
    cfg = Config().with_overrides({"pid.schedule": "pitch", "pid.schedule_points": 2,
                                   "pid.k_ff": 0.0})
    p, dt = Plant(), cfg.value("sim.dt")
    rep, _ = margins_report("pid", cfg, theta0=-p.theta_max, quick=True)
    rows = rep["schedule"]
    assert [round(r["theta0_deg"], 6) for r in rows] == [-40.5, 40.5]
    assert all(r["stable"] for r in rows)
    for ax in ("pitch", "yaw"):
        for k in ("phase_margin_deg", "gain_margin_db", "gain_crossover_rad_s"):
            assert rows[0][ax][k] == pytest.approx(rep[ax][k], rel=1e-9)
    want = np.concatenate([_typed_poles(p, 0.0, ax, *g, 0.0)
                           for ax, g in ((0, (55.0, 30.0, 15.0)), (1, (65.0, 35.0, 25.0)))])
    zwant = np.exp(want * dt)
    fixed = cfg.with_overrides({"pid.schedule": "off"})
    for th in (-p.theta_max, p.theta_max):
        poles = loop_model(cfg, "pid", th).poles()
        err = [np.min(np.abs(poles - z)) / abs(1 - z) for z in zwant]
        assert max(err) < 0.06, (th, err)
        poles = loop_model(fixed, "pid", th).poles()
        assert max(np.min(np.abs(poles - z)) / abs(1 - z) for z in zwant) > 0.2
