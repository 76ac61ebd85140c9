"""Reference generators (twinrotor.references): each kind against its definition typed
independently in numpy, the loop's backends against each other for every kind, the step kept
bit for bit, the pitch range refused before the run, the file kind and a user's generator."""

import math
import subprocess
import sys

import numpy as np
import pytest

import twinrotor as tr
from twinrotor.closed_loop import closed_loop
from twinrotor.codegen.loop import compiled_loop
from twinrotor.errors import TwinrotorInputError
from twinrotor.params import Config
from twinrotor.references import MAX_BREAKPOINTS, reference_signal

DT = 1e-3


def _sig(over, duration=10.0):
    cfg = Config().with_overrides({"sim.duration": duration, **over})
    return cfg, reference_signal(cfg)


def _fd(x, dt=DT):
    return np.gradient(x, dt)


def test_square_and_sine_equal_their_definitions():
    """square: offset + A for the first half of each (phase-shifted) period, offset - A for the
    second; sine: offset + A sin(2 pi t / T + phase) with its analytic derivatives (1e-12);
    the rates agree with central differences of r to O(dt^2) (1e-4 relative)."""
    A, T, off, ph = 0.2, 3.0, 0.05, 1.0
    over = {"ref.amplitude_pitch": A, "ref.period_pitch": T, "ref.offset_pitch": off,
            "ref.phase_pitch": ph}
    _, s = _sig({"ref.kind_pitch": "square", **over})
    t = np.arange(s.shape[1]) * DT
    frac = np.mod(t / T + ph / (2 * math.pi), 1.0)
    np.testing.assert_array_equal(s[0], np.where(frac < 0.5, off + A, off - A))
    assert np.all(s[[2, 4]] == 0)
    _, s = _sig({"ref.kind_pitch": "sine", **over})
    w = 2 * math.pi / T
    np.testing.assert_allclose(s[0], off + A * np.sin(w * t + ph), rtol=0, atol=1e-12)
    np.testing.assert_allclose(s[2], A * w * np.cos(w * t + ph), rtol=0, atol=1e-12)
    np.testing.assert_allclose(s[4], -A * w * w * np.sin(w * t + ph), rtol=0, atol=1e-12)
    np.testing.assert_allclose(s[2][1:-1], _fd(s[0])[1:-1], rtol=0, atol=1e-4 * A * w)


@pytest.mark.parametrize("mode", ["linear", "log"])
def test_chirp_phase_is_the_integral_of_its_frequency(mode):
    """The chirp's phase equals 2 pi times the integral of its instantaneous frequency (scipy's
    cumulative trapezoid on a grid 10x finer, 1e-6 rad), and its rate agrees with differences of r."""
    from scipy.integrate import cumulative_trapezoid

    f0, f1, T, A = 0.1, 2.0, 6.0, 0.1
    _, s = _sig({"ref.kind_yaw": "chirp", "ref.f0_yaw": f0, "ref.f1_yaw": f1,
                 "ref.chirp_duration_yaw": T, "ref.amplitude_yaw": A, "ref.chirp_mode": mode})
    tf = np.linspace(0, 10.0, 100_001)
    tc = np.minimum(tf, T)
    f = f0 + (f1 - f0) * tc / T if mode == "linear" else f0 * (f1 / f0) ** (tc / T)
    phi = 2 * math.pi * cumulative_trapezoid(f, tf, initial=0.0)
    t = np.arange(s.shape[1]) * DT
    np.testing.assert_allclose(s[1], A * np.sin(np.interp(t, tf, phi)), rtol=0, atol=1e-6)
    w_max = 2 * math.pi * f1
    np.testing.assert_allclose(s[3][1:-1], _fd(s[1])[1:-1], rtol=0, atol=1e-3 * A * w_max)


def test_steps_schedule_and_its_default():
    """steps: the start angle before the first time, then each value from its time on; the empty
    schedule is the step to sim.ref_* at t = 0 (the same bits as the step kind in a whole run)."""
    sched = ((1.0, 0.1), (2.5, -0.2), (7.0, 0.3))
    _, s = _sig({"ref.kind_pitch": "steps", "ref.schedule_pitch": sched, "sim.theta0": -0.1})
    t = np.arange(s.shape[1]) * DT
    want = np.full_like(t, -0.1)
    for ti, v in sched:
        want[t >= ti - 1e-12] = v
    np.testing.assert_array_equal(s[0], want)
    a = tr.simulate("pid-afc", {"sim.duration": 3.0, "disturbance.kind": "sine"})
    b = tr.simulate("pid-afc", {"sim.duration": 3.0, "disturbance.kind": "sine",
                                "ref.kind_pitch": "steps", "ref.kind_yaw": "steps"})
    np.testing.assert_array_equal(a.signals, b.signals)


def test_trapezoid_respects_its_limits_and_arrives_on_time():
    """Each move is time-optimal under the limits: |r_dot| <= rate_max, |r_ddot| <= accel_max, the
    move lasts D / v + v / a (or 2 sqrt(D / a) for a short one) and ends on the setpoint; the
    rates are the differences of r (to O(dt))."""
    vm, am = 0.3, 0.6
    sched = ((0.0, 0.4), (5.0, 0.38))  # a long move (trapezoid) and a short one (triangle)
    _, s = _sig({"ref.kind_pitch": "trapezoid", "ref.schedule_pitch": sched,
                 "ref.rate_max_pitch": vm, "ref.accel_max_pitch": am})
    t = np.arange(s.shape[1]) * DT
    assert np.max(np.abs(s[2])) <= vm * (1 + 1e-12) and np.max(np.abs(s[4])) <= am * (1 + 1e-12)
    T1 = 0.4 / vm + vm / am
    T2 = 2 * math.sqrt(0.02 / am)
    for t0, T, target in ((0.0, T1, 0.4), (5.0, T2, 0.38)):
        done = (t >= t0 + T + 2 * DT) & (t < t0 + T + 0.5)
        np.testing.assert_allclose(s[0][done], target, rtol=0, atol=1e-12)
        moving = (t > t0 + 2 * DT) & (t < t0 + T - 2 * DT)
        assert np.all(np.abs(s[0][moving] - target) > 0)
    np.testing.assert_allclose(s[2][1:-1], _fd(s[0])[1:-1], rtol=0, atol=am * DT)
    with pytest.raises(TwinrotorInputError, match="past the next setpoint"):
        Config().with_overrides({"ref.kind_pitch": "trapezoid",
                                 "ref.schedule_pitch": ((0.0, 0.4), (0.5, 0.0))})


def test_min_jerk_is_the_quintic_with_its_derivatives():
    """min-jerk: r = y0 + D (10 s^3 - 15 s^4 + 6 s^5), s = (t - t0) / T, typed from its
    definition (1e-12); r_dot and r_ddot agree with differences of r and r_dot (O(dt^2))."""
    T, y0, v = 2.0, 0.0, 0.3
    _, s = _sig({"ref.kind_yaw": "min-jerk", "ref.transition_time_yaw": T,
                 "ref.schedule_yaw": ((1.0, v),), "sim.psi0": y0})
    t = np.arange(s.shape[1]) * DT
    x = np.clip((t - 1.0) / T, 0, 1)
    np.testing.assert_allclose(s[1], y0 + v * (10 * x**3 - 15 * x**4 + 6 * x**5), rtol=0, atol=1e-12)
    np.testing.assert_allclose(s[3][1:-1], _fd(s[1])[1:-1], rtol=0, atol=1e-5)
    np.testing.assert_allclose(s[5][2:-2], _fd(s[3])[2:-2], rtol=0, atol=1e-3)


@pytest.mark.parametrize("kinds,over", [
    (("steps", "square"), {"ref.schedule_pitch": ((0.05, 0.1), (0.2, -0.1)),
                           "ref.period_yaw": 0.2, "ref.offset_yaw": 0.1}),
    (("chirp", "sine"), {"ref.f0_pitch": 1.0, "ref.f1_pitch": 8.0, "ref.chirp_duration_pitch": 0.2,
                         "ref.chirp_mode": "log", "ref.period_yaw": 0.15}),
    (("trapezoid", "min-jerk"), {"ref.schedule_pitch": ((0.0, 0.1), (0.25, -0.05)),
                                 "ref.rate_max_pitch": 2.0, "ref.accel_max_pitch": 40.0,
                                 "ref.schedule_yaw": ((0.0, 0.1), (0.2, 0.0)),
                                 "ref.transition_time_yaw": 0.1}),
])
def test_every_kind_equal_in_the_vm_the_generated_c_and_the_lanes(kinds, over):
    """Every generator (two per loop: one on each axis) in the loop of pid-afc (which reads r
    through its PID and the learning law), 5 scenarios of 0.4 s: CasADi's C (one scenario per
    call) equals the exact lanes bit for bit, and the default lanes equal the CasADi VM to
    1e-12; the logged pitch and yaw references are the generators' own signals."""
    base = Config().with_overrides({"ref.kind_pitch": kinds[0], "ref.kind_yaw": kinds[1],
                                    "sim.duration": 0.4, **over})
    cl = closed_loop("pid-afc", base)
    cfgs = [base.with_overrides({"disturbance.kind": ("sine", "random", "pulse")[i % 3],
                                 "disturbance.seed": i}) for i in range(5)]
    P = np.array([cl.vector(c) for c in cfgs])
    exact = compiled_loop(cl, "c-exact").run(P, 1)
    np.testing.assert_array_equal(exact, compiled_loop(cl, "c-scalar").run(P, 1))
    Z = compiled_loop(cl).run(P, 2)
    for j in range(len(P)):
        np.testing.assert_allclose(Z[j], cl.run(P[j])[0].ravel(), rtol=1e-12, atol=1e-12)
    r = cl.run(P[0], log=True)[1]
    sig = reference_signal(cfgs[0])
    np.testing.assert_array_equal(r[cl.log_names.index("ref_theta")], sig[0])
    np.testing.assert_array_equal(r[cl.log_names.index("ref_psi")], sig[1])


def test_a_pitch_reference_outside_the_range_is_refused_with_its_time():
    """The time at which the reference first leaves +/- plant.theta_max is named, before the run,
    in simulate, sweep and wherever a loop's parameters are made."""
    with pytest.raises(TwinrotorInputError, match=r"leaves the pitch range .* at t = 5 s"):
        tr.simulate("pid", {"ref.kind_pitch": "steps", "ref.schedule_pitch": "0:0.2,5:0.8"})
    cfg = Config().with_overrides({"ref.kind_pitch": "sine", "ref.amplitude_pitch": 0.9,
                                   "ref.period_pitch": 8.0})
    t_out = math.asin(Config().plant.theta_max / 0.9) / (2 * math.pi / 8.0)
    with pytest.raises(TwinrotorInputError, match=f"at t = {math.ceil(t_out / DT) * DT:.6g} s"):
        closed_loop("pid", cfg).vector(cfg)
    from twinrotor.engines.sweep import Sweep

    with pytest.raises(TwinrotorInputError, match="leaves the pitch range"):
        Sweep(axes=(("controller", ("pid",)), ("ref.amplitude_pitch", (0.1, 0.9))),
              base=(("ref.kind_pitch", "square"),))
    with pytest.raises(TwinrotorInputError, match="ref.schedule_pitch"):
        Config().with_overrides({"ref.schedule_pitch": ((0.0, 0.1),) * 2})
    with pytest.raises(TwinrotorInputError, match=f"at most {MAX_BREAKPOINTS}"):
        Config().with_overrides({"ref.schedule_pitch": tuple((float(i), 0.1) for i in range(17))})


def test_the_file_reference_is_interpolated_and_checked(tmp_path):
    """A CSV t,r_theta,r_psi at 10 ms is interpolated at the 1 ms samples (numpy.interp, exact);
    bad files give one line and exit 2."""
    t = np.arange(0, 2.0001, 0.01)
    v = np.c_[0.2 * np.sin(2 * math.pi * t), 0.1 * t]
    f = tmp_path / "ref.csv"
    np.savetxt(f, np.c_[t, v], delimiter=",", header="t,r_theta,r_psi", comments="")
    res = tr.simulate("pid", {"sim.duration": 2.0, "ref.kind_pitch": "file", "ref.kind_yaw": "file"},
                      reference=np.c_[np.interp(np.arange(2000) * DT, t, v[:, 0]),
                                      np.interp(np.arange(2000) * DT, t, v[:, 1])])
    np.testing.assert_array_equal(res["ref_theta"], np.interp(np.arange(2000) * DT, t, v[:, 0]))
    np.testing.assert_array_equal(res["ref_psi"], np.interp(np.arange(2000) * DT, t, v[:, 1]))
    run = lambda *a: subprocess.run([sys.executable, "-m", "twinrotor", "simulate", "--controller",
                                     "pid", *a], capture_output=True, text=True)
    ok = run("--reference-file", str(f), "--duration", "2", "--json")
    assert ok.returncode == 0, ok.stderr
    short = run("--reference-file", str(f), "--duration", "3")
    assert short.returncode == 2 and "covers 0 to 2 s" in short.stderr and "Traceback" not in short.stderr
    bad = tmp_path / "bad.csv"
    bad.write_text("time,a,b\n0,0,0\n1,0,0\n")
    out = run("--reference-file", str(bad), "--duration", "1")
    assert out.returncode == 2 and "t, r_theta, r_psi" in out.stderr


def test_a_users_generator_in_one_file(tmp_path):
    """A generator registered from a user's file runs in the loop: r = 0.1 + 0.05 t (logged, 1e-15)."""
    f = tmp_path / "ramp.py"
    f.write_text(
        "from twinrotor.references import Reference\n"
        "from twinrotor.components import axis_params\n"
        "class Ramp(Reference):\n"
        "    name, description = 'ramp', 'a ramp'\n"
        "    params = axis_params('ref.slope', 0.05, 'rad/s', 'ramp slope', lo=-1, hi=1)\n"
        "    def value(self, ctx):\n"
        "        return 0.1 + ctx.param('ref.slope') * ctx.t, ctx.param('ref.slope'), 0\n"
        "COMPONENTS = [Ramp()]\n")
    from twinrotor.components import REFERENCES, load_plugin, unregister

    ns = load_plugin(f)
    try:
        res = tr.simulate("pid", {"sim.duration": 2.0, "ref.kind_pitch": "ramp"})
        t = np.arange(2000) * DT
        np.testing.assert_allclose(res["ref_theta"], 0.1 + 0.05 * t, rtol=0, atol=1e-15)
    finally:
        unregister(REFERENCES["ramp"])
        del ns


def test_reference_rate_feed_forward_reduces_the_tracking_error():
    """pid.r_ff = 1 on a sine with the derivative on the measurement: the RMS tracking error
    after the first 5 s falls at least 3-fold on both axes (the model's feed-forward of r_dot and
    r_ddot); pid.r_ff = 0 gives the same bits as not setting it."""
    base = {"sim.duration": 15.0, "ref.kind_pitch": "sine", "ref.kind_yaw": "sine",
            "ref.period_pitch": 5.0, "ref.period_yaw": 6.0, "pid.derivative": "measurement"}
    rms = {}
    for ff in (0.0, 1.0):
        r = tr.simulate("pid", dict(base, **{"pid.r_ff": ff}))
        rms[ff] = [np.sqrt(np.mean((r[f"ref_{a}"] - r[a])[5000:] ** 2)) for a in ("theta", "psi")]
    assert rms[1.0][0] < rms[0.0][0] / 3 and rms[1.0][1] < rms[0.0][1] / 3
    np.testing.assert_array_equal(tr.simulate("pid", base).signals,
                                  tr.simulate("pid", dict(base, **{"pid.r_ff": 0.0})).signals)


def test_a_schedule_survives_the_configuration_file(tmp_path):
    """A schedule written by Config.save reads back equal (TOML arrays of pairs), and the run of
    the file is the run of the configuration, bit for bit."""
    c = Config().with_overrides({"ref.kind_pitch": "min-jerk", "sim.duration": 4.0,
                                 "ref.schedule_pitch": "0:0.1,2:0.3",
                                 "ref.transition_time_pitch": 1.0})
    c.save(tmp_path / "c.toml")
    d = Config.load(tmp_path / "c.toml")
    assert d.value("ref.schedule_pitch") == ((0.0, 0.1), (2.0, 0.3))
    np.testing.assert_array_equal(tr.simulate("pid", c).signals, tr.simulate("pid", d).signals)


def test_a_sweep_over_reference_parameters_equals_single_runs():
    """A sweep with a reference axis and Monte-Carlo plants (compiled lanes) gives, row by row,
    the metrics of the same scenario simulated alone in the CasADi VM (1e-9 relative)."""
    from twinrotor.engines.sweep import Sweep, run_sweep

    sw = Sweep(axes=(("controller", ("pid", "pid-afc")), ("ref.amplitude_pitch", (0.05, 0.15))),
               base=(("ref.kind_pitch", "square"), ("ref.period_pitch", 1.0),
                     ("sim.duration", 2.0)), draws=2, spread=(("m_h", 0.1),), mc_seed=1)
    df = run_sweep(sw, progress=False)
    assert len(df) == 8
    for _, row in df.iterrows():
        cfg = Config().with_overrides({"ref.kind_pitch": "square", "ref.period_pitch": 1.0,
                                       "sim.duration": 2.0,
                                       "ref.amplitude_pitch": row["ref.amplitude_pitch"],
                                       "perturb.m_h": row["perturb.m_h"]})
        m = tr.simulate(row["controller"], cfg, log=False).metrics
        for k in ("pitch_iae", "pitch_error_rms", "yaw_iae", "pitch_max_abs_angle"):
            assert row[k] == pytest.approx(m[k], rel=1e-9)


def test_the_recorded_configuration_replays_the_run_bit_for_bit(tmp_path):
    """simulate --rig quanser --config square-lab --record R.toml, then simulate --config R.toml:
    the same digest, and every metric (tracking metrics included) the same bits."""
    import json

    rec = tmp_path / "run.toml"
    run = lambda *a: subprocess.run([sys.executable, "-m", "twinrotor", "simulate", "--controller",
                                     "pid-afc", "--json", *a], capture_output=True, text=True)
    a = run("--rig", "quanser", "--config", "square-lab", "--duration", "6", "--record", str(rec))
    assert a.returncode == 0, a.stderr
    b = run("--config", str(rec))
    assert b.returncode == 0, b.stderr
    ja, jb = json.loads(a.stdout), json.loads(b.stdout)
    assert ja["provenance"]["digest"] == jb["provenance"]["digest"]
    assert ja["metrics"] == jb["metrics"]
    assert ja["metrics"]["pitch_transitions"] == 1 and ja["metrics"]["pitch_track_rms"] > 0
