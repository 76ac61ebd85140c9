"""The rig: encoders, estimators, rotor lag, stops, the start on the stop, the AFC's T' source,
`--rig quanser`, the analysis of what runs on it, and `rig-study`. Each against an independent
reference: python-control's c2d, closed forms, the exact lag response, typed impact laws."""

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import casadi as ca
import control as ct
import numpy as np
import pytest

from twinrotor.closed_loop import simulate
from twinrotor.controllers.estimators import Estimator
from twinrotor.errors import TwinrotorInputError
from twinrotor.model.hardware import COULOMB_RATE, deadzone, plant_step
from twinrotor.model.plant import Plant
from twinrotor.params import Config
from twinrotor.rig import RIGS

ROOT = Path(__file__).resolve().parents[1]


def run(*args):
    return subprocess.run([sys.executable, "-m", "twinrotor", *args], capture_output=True,
                          text=True)


# ------------------------------------------------------------------------------------------------
# estimators, as functions of one axis' measured angle
class _Ctx:
    """The part of StepContext an estimator reads, for one axis (symbolic)."""

    def __init__(self, kind, h, bw=20.0, zeta=0.85):
        self.est = Estimator(kind)
        self.names = [s.name for s in self.est.state if s.name.endswith("_theta")]
        self.s = ca.SX.sym("s", len(self.names))
        self.th = ca.SX.sym("th")
        self.y = ca.vertcat(self.th, self.th, 0, 0)
        self.dt_fast, self.h = h, h
        self._p = {"est.bandwidth": bw, "est.zeta": zeta}
        self.next, self.logged = {}, {}

    def param(self, k):
        return self._p[k]

    def state(self, stem):
        v = self.s[self.names.index(stem + "_theta")]
        return ca.vertcat(v, v)

    def update(self, stem, v):
        self.next[stem] = v[0]

    def log(self, name, v):
        self.logged[name] = v[0]

    def function(self):
        w, a = self.est.step(self)
        nxt = ca.vertcat(*[self.next[n[:-len("_theta")]] for n in self.names])
        return ca.Function("est", [self.s, self.th], [nxt, w[0], a[0]])


def _linear(f, n):
    s, th = ca.SX.sym("s", n), ca.SX.sym("th")
    nxt, w, a = f(s, th)
    J = ca.Function("J", [s, th], [ca.jacobian(nxt, s), ca.jacobian(nxt, th),
                                   ca.jacobian(ca.vertcat(w, a), s), ca.jacobian(ca.vertcat(w, a), th)])
    return [np.array(m) for m in J(np.zeros(n), 0.0)]


def test_quanser_filter_is_tustin_of_the_continuous_filter():
    """The quanser estimator's rate and acceleration, as discrete systems from the angle, equal
    python-control's c2d(W, h, 'tustin') of W(s) = wc^2 s / (s^2 + 2 zeta wc s + wc^2) and of
    s W(s), at 30 frequencies up to Nyquist, to 1e-9 relative (20 Hz, zeta 0.85, h = 1 ms)."""
    h, bw, zeta = 1e-3, 20.0, 0.85
    ctx = _Ctx("quanser", h, bw, zeta)
    A, B, C, D = _linear(ctx.function(), len(ctx.names))
    wc = 2 * math.pi * bw
    refs = [ct.c2d(ct.ss(ct.tf([wc**2, 0], [1, 2 * zeta * wc, wc**2])), h, "tustin"),
            ct.c2d(ct.ss(ct.tf([wc**2, 0, 0], [1, 2 * zeta * wc, wc**2])), h, "tustin")]
    for om in np.linspace(0.5, math.pi / h * 0.99, 30):
        z = np.exp(1j * om * h)
        H = C @ np.linalg.solve(z * np.eye(len(A)) - A, B) + D
        for i, ref in enumerate(refs):
            r = complex(ref(z))
            assert abs(H[i, 0] - r) <= 1e-9 * abs(r), (om, i, H[i, 0], r)


def test_observer_poles_and_exact_tracking_of_constant_acceleration():
    """The observer's estimation error has the characteristic polynomial (z - p)^3 with
    p = exp(-2 pi f h) (coefficients to 1e-12), and it tracks theta = a t^2 / 2 exactly once its
    transient has died (rate to 1e-8 rad/s, acceleration to 1e-6 rad/s^2 after 2 s at 20 Hz)."""
    h, bw = 1e-3, 20.0
    ctx = _Ctx("observer", h, bw)
    f = ctx.function()
    A = _linear(f, 3)[0]
    p = math.exp(-2 * math.pi * bw * h)
    assert np.allclose(np.poly(A), np.poly([p, p, p]), rtol=0, atol=1e-12)
    a = 0.7
    s = np.zeros(3)
    for k in range(2001):
        t = k * h
        s, w, al = f(s, 0.5 * a * t * t)
        s = np.array(s).ravel()
    assert float(w) == pytest.approx(a * 2.0, abs=1e-8)
    assert float(al) == pytest.approx(a, abs=1e-6)


def test_difference_estimator_on_a_parabola():
    """Backward differences of theta = a t^2 / 2: rate a (t - h/2), acceleration a (1e-9)."""
    h, a = 1e-3, 0.7
    f = _Ctx("difference", h).function()
    s = np.array([0.0, 0.0])
    for k in range(1, 50):
        s, w, al = f(s, 0.5 * a * (k * h) ** 2)
        s = np.array(s).ravel()
    assert float(w) == pytest.approx(a * (49 * h - h / 2), abs=1e-9)
    assert float(al) == pytest.approx(a, abs=1e-9)


# ------------------------------------------------------------------------------------------------
# hardware
def test_encoder_quantises_and_noise_has_its_statistics():
    """With encoders the controller's angles are multiples of q = 2 pi / counts within q/2 of the
    true ones (exact); with fine counts (1e9) and noise 1e-3 rad plus bias 2e-3 rad the reading
    minus the truth has mean 2e-3 and standard deviation 1e-3 within 3 % over 20,000 samples."""
    cfg = Config.rig().with_overrides({"disturbance.kind": "random", "sim.duration": 10.0})
    tr = simulate("pid", cfg)
    for sig, counts in (("theta", 4096), ("psi", 8192)):
        q = 2 * math.pi / counts
        m = tr[f"{sig}_meas"]
        assert np.max(np.abs(m / q - np.round(m / q))) < 1e-6
        assert np.max(np.abs(m - tr[sig])) <= q / 2 * (1 + 1e-9)
    noisy = cfg.with_overrides({"sensor.counts_pitch": 1e9, "sensor.counts_yaw": 1e9,
                                "sensor.noise_pitch": 1e-3, "sensor.bias_pitch": 2e-3,
                                "sim.duration": 20.0})
    tr = simulate("pid", noisy)
    err = tr["theta_meas"] - tr["theta"]
    assert err.mean() == pytest.approx(2e-3, rel=0.03)
    assert err.std() == pytest.approx(1e-3, rel=0.03)


def test_rotor_lag_follows_the_exact_first_order_response():
    """The thrust voltage of a held step u after n = 200 RK4 steps (tau = 0.05 s, h = 1 ms) is
    u (1 - R(-h/tau)^n), R the RK4 stability polynomial (1e-12 relative), and the exact
    u (1 - exp(-t / tau)) to RK4's error (2e-10); the dead zone: sign(u) max(|u| - dz, 0)."""
    f = plant_step(True, False)
    x, v = np.array([0.0, 0.0, 0.0, 0.0]), np.zeros(2)
    u = np.array([10.0, -4.0])
    p = Plant().vector()
    for _ in range(200):
        x, v, _ = f(x, v, u, [0, 0], p, [0.05, 0.05, 0.0, 0.0, 0.0, 0.0, 0.0], 1e-3)
        v = np.array(v).ravel()
    z = -1e-3 / 0.05
    R = 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24
    assert np.allclose(v, u * (1 - R**200), rtol=1e-12, atol=0)
    assert np.allclose(v, u * (1 - math.exp(-0.2 / 0.05)), rtol=2e-10, atol=0)
    dz = np.array(deadzone(ca.DM([3.0, -0.5, -2.0]), 1.0)).ravel()
    assert dz.tolist() == [2.0, 0.0, -1.0]


def test_coulomb_friction_is_a_generalised_force_and_zero_changes_nothing():
    """friction.model = coulomb: the accelerations differ from the viscous model's by
    M(q)^-1 (-F_c tanh(w / 0.01 rad/s)), M the derived mass matrix (1e-12); with F_c = 0 a rig
    run is the viscous one bit for bit (signals and metrics); F_c without the model is refused."""
    from twinrotor.model.derive import manipulator_terms

    p = Plant().vector()
    x = np.array([0.3, -0.2, 0.004, -0.7])
    u, v, fc = np.array([6.0, -3.0]), np.array([5.0, -2.0]), np.array([0.02, 0.03])
    hw = [0.05, 0.05, 0.0, 0.0, 0.0, *fc]
    for lag in (False, True):
        a_c = np.array(plant_step(lag, False, True)(x, v, u, [0, 0], p, hw, 1e-3)[2]).ravel()
        a_v = np.array(plant_step(lag, False)(x, v, u, [0, 0], p, hw, 1e-3)[2]).ravel()
        M = np.array(manipulator_terms()(x, p)[0])
        tau = -fc * np.tanh(x[2:] / COULOMB_RATE)
        assert np.allclose(a_c[2:] - a_v[2:], np.linalg.solve(M, tau), rtol=1e-12, atol=1e-13)
    base = Config.rig().with_overrides({"sim.duration": 2.0, "actuator.deadzone_pitch": 0.2})
    viscous = simulate("pid-afc", base)
    zero = simulate("pid-afc", base.with_overrides({"friction.model": "coulomb"}))
    assert np.array_equal(viscous.signals, zero.signals)
    assert viscous.metrics.keys() == zero.metrics.keys()
    for k, m in viscous.metrics.items():
        assert m == zero.metrics[k] or (np.isnan(m) and np.isnan(zero.metrics[k])), k
    with pytest.raises(TwinrotorInputError, match="friction.model = coulomb"):
        Config().with_overrides({"friction.coulomb_yaw": 0.01})


def test_stops_impact_law_and_rest_on_the_stop():
    """A step that carries pitch past the upper stop ends on it with the rate reversed and scaled
    by the restitution (typed law); unpowered (zero gains, no feed-forward) from the lower stop
    the helicopter stays there exactly; a rig run never leaves +/-40.5 deg."""
    f = plant_step(False, True)
    tmax = Plant().theta_max
    p = Plant().vector()
    x0 = np.array([tmax - 1e-4, 0.0, 2.0, 0.0])
    u = np.array([24.0, 0.0])
    xn, _, _ = f(x0, u, u, [0, 0], p, [0.05, 0.05, 0, 0, 0.5, 0, 0], 1e-3)
    free = plant_step(False, False)(x0, u, u, [0, 0], p, [0.05, 0.05, 0, 0, 0.5, 0, 0], 1e-3)[0]
    xn, free = np.array(xn).ravel(), np.array(free).ravel()
    assert free[0] > tmax and xn[0] == tmax and xn[2] == pytest.approx(-0.5 * free[2], abs=1e-15)
    assert xn[1] == free[1] and xn[3] == free[3]
    off = Config.rig().with_overrides({"pid.kp_pitch": 0, "pid.ki_pitch": 0, "pid.kd_pitch": 0,
                                       "pid.k_ff": 0, "sim.duration": 3.0})
    tr = simulate("pid", off)
    assert np.all(tr["theta"] == -tmax) and np.all(tr["theta_dot"] == 0.0)
    tr = simulate("pid-afc", Config.rig().with_overrides({"disturbance.kind": "pulse",
                                                          "disturbance.gain": 0.3}))
    assert np.max(np.abs(tr["theta"])) <= tmax


def test_start_on_the_stop_needs_the_stops():
    """sim.start = on-stop starts at -theta_max, unpowered; without stops it is refused."""
    tr = simulate("pid", Config.rig().with_overrides({"sim.duration": 1.0}))
    assert tr["theta"][0] == -Plant().theta_max and tr["u_theta"][0] > 0
    assert tr["v_theta"][0] == 0.0  # no voltage before t = 0: the thrust starts from 0
    with pytest.raises(TwinrotorInputError, match="needs stops.model = on"):
        Config().with_overrides({"sim.start": "on-stop"}).validate()


def test_torque_sources_agree_where_they_must():
    """Ideal actuator and nominal = true plant: T' = K_nom u_prev (command) is the true torque,
    so the run equals afc.torque = true bit for bit. With the rotor lag and the controller's lag
    model equal to the plant's, T' from the model and from a torque sensor on the lagging rotors
    agree to RK4's accuracy: the runs' error RMS within 1e-6 relative."""
    base = Config().with_overrides({"disturbance.kind": "pulse", "sim.duration": 6.0})
    a = simulate("pid-afc", base)
    b = simulate("pid-afc", base.with_overrides({"afc.torque": "command"}))
    assert np.array_equal(a["u_theta"], b["u_theta"]) and np.array_equal(a["u_psi"], b["u_psi"])
    lag = base.with_overrides({"actuator.model": "lag"})
    t = simulate("pid-afc", lag)
    m = simulate("pid-afc", lag.with_overrides({"afc.torque": "model"}))
    for ax in ("pitch", "yaw"):
        assert m.metrics[f"{ax}_error_rms"] == pytest.approx(t.metrics[f"{ax}_error_rms"], rel=1e-6)
    c = simulate("pid-afc", lag.with_overrides({"afc.torque": "command"}))  # ignores the lag
    assert abs(c.metrics["yaw_error_rms"] / t.metrics["yaw_error_rms"] - 1) > 1e-3


def test_the_lag_model_follows_the_plant_unless_set():
    """afc.lag_model_* = 0 (default) takes actuator.tau_*: on a plant whose rotors lag by 20 ms
    (not the 50 ms default) T' from the controller's model equals a torque sensor on the lagging
    rotors to RK4's accuracy (error RMS within 1e-6 relative), and its coefficient is
    exp(-dt / 0.02); set explicitly to 50 ms the model is wrong and the run differs."""
    from twinrotor.closed_loop import closed_loop
    from twinrotor.controllers.afc import lag_model_tau

    lag = Config().with_overrides({"disturbance.kind": "pulse", "sim.duration": 6.0,
                                   "actuator.model": "lag", "actuator.tau_pitch": 0.02,
                                   "actuator.tau_yaw": 0.03})
    assert lag_model_tau(lag) == (0.02, 0.03)
    cfg = lag.with_overrides({"afc.torque": "model"})
    P = closed_loop("pid-afc", cfg).vector(cfg)
    L = closed_loop("pid-afc", cfg).P
    assert L.get(P, "afc.lag_a_pitch") == pytest.approx(math.exp(-1e-3 / 0.02), rel=1e-15)
    assert L.get(P, "afc.lag_a_yaw") == pytest.approx(math.exp(-1e-3 / 0.03), rel=1e-15)
    t = simulate("pid-afc", lag)
    m = simulate("pid-afc", cfg)
    w = simulate("pid-afc", cfg.with_overrides({"afc.lag_model_pitch": 0.05,
                                                "afc.lag_model_yaw": 0.05}))
    for ax in ("pitch", "yaw"):
        assert m.metrics[f"{ax}_error_rms"] == pytest.approx(t.metrics[f"{ax}_error_rms"], rel=1e-6)
        assert abs(w.metrics[f"{ax}_error_rms"] / t.metrics[f"{ax}_error_rms"] - 1) > 1e-3


def test_rig_off_is_the_paper_loop():
    """Without --rig the hardware is off: the measured angles and thrust voltages logged are the
    true angles and the applied voltages, bit for bit."""
    tr = simulate("pid-afc-il", Config().with_overrides({"sim.duration": 3.0,
                                                         "disturbance.kind": "random"}))
    assert np.array_equal(tr["theta_meas"], tr["theta"]) and np.array_equal(tr["psi_meas"], tr["psi"])
    assert np.array_equal(tr["v_theta"], tr["u_theta"])
    assert np.array_equal(tr["rate_est_theta"], tr["theta_dot"])


# ------------------------------------------------------------------------------------------------
# the analysis of what runs on the rig
def test_linear_rig_loop_matches_the_nonlinear_step():
    """The linearised loop with the observer and the rotor lag (encoders read as their exact
    angles; no stop reached): its step response of 2 deg from trim matches the nonlinear run with
    encoders of 1e9 counts within 2 % of the step on both axes."""
    from twinrotor.analysis import loop_model, step_comparison

    cfg = Config.rig().with_overrides({"sensor.counts_pitch": 1e9, "sensor.counts_yaw": 1e9,
                                       "sim.start": "trimmed", "sim.duration": 6.0,
                                       "pid.anti_windup": "off"})
    step = (math.radians(2.0), math.radians(2.0))
    model = loop_model(cfg, "pid-afc", 0.0, step=step)
    assert {"plant_thrust_theta", "ctrl_est_x1_theta"} <= set(model.closed.state_labels)
    cmp = step_comparison(model)
    for i, ax in enumerate(("pitch", "yaw")):
        dev = np.max(np.abs(cmp.linear[i] - cmp.nonlinear[i]))
        assert dev <= 0.02 * step[i], (ax, dev)


# ------------------------------------------------------------------------------------------------
# the rig configuration and the CLI
def test_rig_cli_reports_chatter_saturation_and_warns_without_a_filter():
    """`simulate --rig quanser --controller pid-afc --disturbance random --json` reports
    voltage_chatter_rms and saturation_fraction per axis and no chattering warning with the rig's
    estimator; with the plain backward differences (est.kind = difference) it warns of
    chattering."""
    proc = run("simulate", "--rig", "quanser", "--controller", "pid-afc", "--disturbance",
               "random", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    for ax in ("pitch", "yaw"):
        assert out["metrics"][f"{ax}_voltage_chatter_rms"] < 1.0
        assert 0.0 <= out["metrics"][f"{ax}_saturation_fraction"] <= 1.0
        assert out["units"][f"{ax}_voltage_chatter_rms"] == "V"
    assert not any("chatters" in w for w in out["warnings"])
    proc = run("simulate", "--rig", "quanser", "--controller", "pid-afc", "--disturbance",
               "random", "--set", "est.kind=difference", "--json")
    out = json.loads(proc.stdout)
    assert any("chatters" in w for w in out["warnings"]), out["warnings"]
    proc = run("simulate", "--rig", "quansr", "--duration", "1")
    assert proc.returncode == 2 and "quanser" in proc.stderr


def test_rig_study_quick_and_the_committed_recommendation(tmp_path):
    """`rig-study --quick` writes its report and figures; the committed full report names the
    setting --rig quanser uses (estimator, bandwidth, IN/J), as its recommendation when one
    qualifies, else as the setting it does not recommend."""
    proc = run("rig-study", "--quick", "--out", str(tmp_path / "r"))
    assert proc.returncode == 0, proc.stderr
    text = (tmp_path / "r" / "report.md").read_text()
    for fig in ("feasibility", "schemes"):
        assert (tmp_path / "r" / "figures" / f"{fig}.png").read_bytes()[:4] == b"\x89PNG"
        assert f"figures/{fig}.png" in text
    committed = (ROOT / "reports" / "rig" / "report.md").read_text()
    rig = RIGS["quanser"]
    m = re.search(r"The setting `--rig quanser` uses, the (\w+) estimator at ([0-9.]+) Hz with "
                  r"IN/J = ([0-9.]+), (qualifies|does not qualify)", committed)
    assert m, "reports/rig/report.md does not name the --rig quanser setting"
    assert (m.group(1), float(m.group(2)), float(m.group(3))) == (
        rig["est.kind"], rig["est.bandwidth"], rig["afc.inertia_scale"])
    r = re.search(r"The recommended setting, the (\w+) estimator at ([0-9.]+) Hz with IN/J = "
                  r"([0-9.]+)", committed)
    if m.group(4) == "qualifies":
        assert r and (r.group(1), float(r.group(2)), float(r.group(3))) == (
            rig["est.kind"], rig["est.bandwidth"], rig["afc.inertia_scale"])


@pytest.mark.parametrize("kind", ["sine", "random"])
def test_rig_report_cells_are_what_simulate_gives(kind):
    """The committed rig report's PID / PID-AFC cells of the recommended setting are what the
    command it prints gives (`simulate --rig quanser ... --set metrics.error_t0=5`, random with
    `--seeds 5`), to the printed precision."""
    from twinrotor.studies.rig_report import _deg

    committed = (ROOT / "reports" / "rig" / "report.md").read_text()
    rows = {(c[1].strip(), c[2].strip()): c for c in
            (line.split("|") for line in committed.splitlines() if line.startswith(f"| {kind} |"))}
    seeds = ("--seeds", "5") if kind == "random" else ()
    for i, ctrl in enumerate(("pid", "pid-afc")):
        out = json.loads(run("simulate", "--rig", "quanser", "--controller", ctrl, "--disturbance",
                             kind, "--set", "metrics.error_t0=5", *seeds, "--json").stdout)
        m = out["metrics"]
        for ax in ("pitch", "yaw"):
            cells = rows[(kind, ax)]
            assert cells[3].split(" / ")[i].strip() == _deg(m[f"{ax}_error_rms"]), (ctrl, ax)
            assert cells[5].split(" / ")[i].strip() == f"{m[f'{ax}_voltage_chatter_rms']:.3g}"


# ------------------------------------------------------------------------------------------------
# rig-study: the verdict over the rotor lag and the chatter threshold, limit cycles, the
# saturation cap, the schemes figure against its table
@pytest.fixture(scope="module")
def quick_study():
    """The --quick study on 12 s runs (the error from t = 5 s)."""
    from twinrotor.studies.rig_study import feasibility_map

    return feasibility_map(Config.rig().with_overrides({"sim.duration": 12.0}), quick=True)


def test_verdict_table_covers_every_lag_and_threshold(quick_study, tmp_path):
    """The verdict table has the 3 x 3 entries (true rotor lag 20, 50, 100 ms x chatter 1.5, 2,
    3 x PID's), counts that nest (qualify <= beat PID <= all) and a count of settings that beat
    PID that does not fall as the threshold loosens; the report prints one row per lag."""
    from twinrotor.studies import rig_study as rs
    from twinrotor.studies.rig_report import write_report

    t = quick_study.lags
    assert sorted(zip(t["lag"], t["chatter_factor"])) == sorted(
        (lag, f) for lag in rs.LAGS for f in rs.CHATTER_FACTORS)
    assert len(t) == 9
    assert (t["n_qualify"] <= t["n_beats"]).all() and (t["n_beats"] <= t["n"]).all()
    for _, g in t.groupby("lag"):
        assert np.all(np.diff(g.sort_values("chatter_factor")["n_beats"].to_numpy()) >= 0)
    text = write_report(quick_study, tmp_path / "r").read_text()
    sec = text.split("## The verdict over the true rotor lag")[1].split("\n\n")[2]
    assert [line.split("|")[1].strip() for line in sec.splitlines()[2:]] == ["20", "50", "100"]


def _crossing_frequency(x, dt):
    """Frequency (Hz) from the crossings of the mean with a hysteresis of a quarter of the
    peak-to-peak (a Schmitt trigger: ripple near the mean counts once): crossings / (2 T)."""
    x = x - x.mean()
    h = 0.25 * np.ptp(x)
    state, times = 0, []
    for k, v in enumerate(x):
        s = 1 if v > h else (-1 if v < -h else state)
        if state and s != state:
            times.append(k * dt)
        state = s
    return (len(times) - 1) / (2.0 * (times[-1] - times[0]))


def test_limit_cycle_cells_match_an_independent_measurement(quick_study):
    """Each axis of a limit-cycle cell (outside the linear stability range) of the study: its
    amplitude is the peak-to-peak voltage over the last LC_WINDOW s of an independent logged run
    (to 1e-9 V), its frequency the crossing frequency of that voltage (hysteresis of a quarter of
    the peak-to-peak) within 0.25 Hz (the FFT's resolution over 5 s is 0.2 Hz); and
    limit_cycle() of a pure 3.7 Hz sine gives 2 x its amplitude and 3.7 Hz within 0.2 Hz."""
    from twinrotor.studies import rig_study as rs

    lc = quick_study.limit_cycles
    assert len(lc), "the quick grid has no linearly unstable cell"
    row = lc[lc["lag"] == 0.05].iloc[0]
    cfg = quick_study.config.with_overrides({
        "est.kind": row["est.kind"], "est.bandwidth": row["est.bandwidth"],
        "afc.inertia_scale": row["afc.inertia_scale"], "disturbance.kind": "sine"})
    res = simulate("pid-afc", cfg, log=True)
    dt = cfg.value("sim.dt")
    w = res.t > res.t[-1] - rs.LC_WINDOW + dt / 2
    for ax, sig in (("pitch", "u_theta"), ("yaw", "u_psi")):
        u = res[sig][w]
        assert row[f"{ax}_amplitude"] == pytest.approx(u.max() - u.min(), abs=1e-9)
        assert abs(row[f"{ax}_frequency"] - _crossing_frequency(u, dt)) <= 0.25, ax
    assert row["pitch_amplitude"] > 10.0  # a limit cycle, not a ripple
    t = np.arange(0, 10, 1e-3)
    m = rs.limit_cycle(t, np.vstack([3.0 * np.sin(2 * np.pi * 3.7 * t), np.sin(2 * np.pi * 1.1 * t)]))
    assert m["pitch_amplitude"] == pytest.approx(6.0, rel=1e-4)
    assert abs(m["pitch_frequency"] - 3.7) <= 0.2 and abs(m["yaw_frequency"] - 1.1) <= 0.2


def test_recommended_setting_respects_the_saturation_cap(quick_study):
    """Every recommended setting of the study (per lag and threshold) saturates at most
    SATURATION_CAP (= the warning's SATURATION_FRACTION) on both axes under every disturbance,
    read from the raw runs; and on a planted verdict the lower-error setting that saturates 10 %
    loses the recommendation to one that saturates 1 %."""
    import pandas as pd

    from twinrotor.studies import rig_study as rs
    from twinrotor.result import SATURATION_FRACTION

    assert rs.SATURATION_CAP == SATURATION_FRACTION
    runs = quick_study.lag_runs
    n_rec = 0
    for _, r in quick_study.lags.iterrows():
        if not r["rec_qualifies"]:
            continue
        n_rec += 1
        g = runs[(runs["lag"] == r["lag"]) & (runs["controller"] == "pid-afc")
                 & (runs["est.kind"] == r["rec_est.kind"])
                 & (runs["est.bandwidth"] == r["rec_est.bandwidth"])
                 & (runs["afc.inertia_scale"] == r["rec_afc.inertia_scale"])]
        assert len(g) == 3
        assert g[["pitch_saturation_fraction", "yaw_saturation_fraction"]].to_numpy().max() \
            <= SATURATION_FRACTION
    rec = quick_study.recommended
    assert not rec["qualifies"] or rec["saturation_max"] <= SATURATION_FRACTION
    v = pd.DataFrame([
        {"controller": "pid-afc", "est.kind": "observer", "est.bandwidth": 20.0,
         "afc.inertia_scale": 0.5, "error_ratio": 0.2, "beats_pid": True, "saturation_max": 0.10,
         "qualifies": False},
        {"controller": "pid-afc", "est.kind": "observer", "est.bandwidth": 40.0,
         "afc.inertia_scale": 0.5, "error_ratio": 0.6, "beats_pid": True, "saturation_max": 0.01,
         "qualifies": True}])
    got = rs.recommendation(v)
    assert (got["est.bandwidth"], got["qualifies"]) == (40.0, True)
    got = rs.recommendation(v.assign(qualifies=False))
    assert got["qualifies"] is False and got["est.bandwidth"] == 20.0


def test_schemes_figure_plots_the_table(quick_study, tmp_path):
    """The numbers the schemes figure draws (read back from its lines) are the report's "other
    AFC schemes" table: the same bandwidths, error ratios (to the printed 2 decimals) and chatter
    ratios (2 significant digits), scheme by scheme; and exactly schemes_data()."""
    from twinrotor.studies.rig_report import _schemes_figure, schemes_data, write_report

    text = write_report(quick_study, tmp_path / "r").read_text()
    drawn = _schemes_figure(quick_study, tmp_path / "s.png")
    sec = text.split("## The other AFC schemes")[1].split("![schemes]")[0]
    lines = [ln for ln in sec.splitlines() if ln.startswith("| ")]
    bws = [float(c.strip().split()[0]) for c in lines[0].split("|")[2:-1]]
    data = schemes_data(quick_study)
    assert set(drawn) == {ln.split("|")[1].strip() for ln in lines[1:]} == set(data)
    for ln in lines[1:]:
        cells = [c.strip().strip("*") for c in ln.split("|")[1:-1]]
        ctrl, cells = cells[0], cells[1:]
        x, err, chat = drawn[ctrl]
        assert list(x) == [b for b, c in zip(bws, cells) if c != "-"]
        for i, c in enumerate(c for c in cells if c != "-"):
            e_txt, rest = c.split(" / ")
            ch_txt = rest.split(" at ")[0]
            assert f"{err[i]:.2f}" == e_txt and f"{chat[i]:.2g}" == ch_txt, (ctrl, c)
        assert np.array_equal(err, data[ctrl]["error_ratio"])
        assert np.array_equal(chat, data[ctrl]["chatter_ratio_max"])
