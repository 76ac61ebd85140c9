"""Identification you can trust when the model is not exactly right: residual tests, the input
delay, estimates at bounds, robust error bars, held-out validation, frequency response, the
designed experiment.

The logs of the mismatch tests come from an independent simulator (tests/rigsim.py: the paper's
equations typed again, its own RK4, PID, delay, Coulomb friction and encoders), never from the
package's loop. The references of the unit tests are numpy's direct formulas (correlations,
shifts), closed-form long-run variances and the simulator's known truth. The full 60 s cases
are measured by scripts/ident_recovery.py.
"""

import math
import warnings

import numpy as np
import pytest

import rigsim
import twinrotor as tr
from twinrotor.errors import TwinrotorInputError
from twinrotor.ident import estimate as est_mod
from twinrotor.ident import resid
from twinrotor.ident.logs import check_log
from twinrotor.ident.replay import delayed_inputs, open_loop_angles

DT = 1e-3


def _log(duration, seed=0, **kw):
    L = rigsim.rig_log(duration, seed=seed, **kw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a few samples at a voltage limit
        return check_log(L["t"], L["u"], L["y"], f"rigsim{seed}", r=L["r"])


def _identify(log, **kw):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        est = est_mod.identify([log], **kw)
    return est, [str(w.message) for w in caught]


# ---- the delay ---------------------------------------------------------------------------------
def test_delayed_inputs_shift_whole_samples_and_interpolate_between():
    """A whole number of samples is the shift u[k - d] (the loop's sim.io_delay), the first
    voltage before the log; between whole samples the held samples are interpolated (a
    quadratic is reproduced exactly away from the ends: the Catmull-Rom kernel's order)."""
    rng = np.random.default_rng(1)
    u = rng.standard_normal((50, 2))
    d = delayed_inputs(u, [3 * DT, 0.0], DT)
    assert np.array_equal(d[3:, 0], u[:-3, 0]) and np.all(d[:3, 0] == u[0, 0])
    assert np.array_equal(d[:, 1], u[:, 1])
    ramp = np.column_stack([np.arange(50.0), np.arange(50.0) ** 2])
    h = delayed_inputs(ramp, [2.5 * DT, 2.25 * DT], DT)
    assert h[10:, 0] == pytest.approx(np.arange(10, 50) - 2.5, abs=1e-12)
    assert h[10:, 1] == pytest.approx((np.arange(10, 50) - 2.25) ** 2, rel=1e-12)


def test_replay_with_the_logs_delay_fits_the_independent_simulator():
    """From the simulator's true state at sample 100 (the voltages before it, in the log, feed
    the delay), the model with its delay replays the simulator's true angles to 1e-6 rad RMS
    over 2 s with a whole-sample delay (3 ms: the same RK4 on the same shifted inputs) and to
    within 2 % of the error without the delay at 3.5 ms (the sub-sample interpolation)."""
    cfg = tr.Config().with_overrides({"actuator.model": "lag", "actuator.tau_pitch": 0.04,
                                      "actuator.tau_yaw": 0.04})
    for d, tol in ((0.003, None), (0.0035, 0.02)):
        L = rigsim.rig_log(2.0, seed=1, delay=d, tau=(0.04, 0.04))
        log = check_log(L["t"], L["u"], L["y"], "rigsim", r=L["r"])
        x0, truth = L["x"][100], L["x"][100:, :2]  # angles, rates, thrust voltages
        e = {dd: np.sqrt(np.mean((truth - open_loop_angles(log, cfg, x0, delay=dd, start=100))
                                 ** 2, axis=0)) for dd in (d, 0.0)}
        assert np.all(e[d] < (1e-6 if tol is None else tol * e[0.0])), (d, e)


@pytest.mark.parametrize("start", ["on-stop", "trimmed"])
def test_replay_of_a_log_of_the_delayed_loop_is_the_loop(start):
    """A log of the package's own loop with sim.io_delay = 4 (the plant holds the command of 4
    samples before; before the log, the loop's commands on their way: zero on the stop, the trim
    when trimmed), replayed from the loop's true state with that configuration: the true angles
    exactly (the same RK4 on the same held voltages); without the delay, not."""
    from twinrotor.closed_loop import simulate
    from twinrotor.ident.logs import Log

    cfg = tr.Config.rig("quanser").with_overrides({
        "sim.io_delay": 4, "sim.duration": 2.0, "sim.start": start, "ref.kind_pitch": "sine",
        "ref.kind_yaw": "sine"})
    res = simulate("pid", cfg)
    log = Log.from_result(res)
    x0 = np.array([res[n][0] for n in ("theta", "psi", "theta_dot", "psi_dot", "v_theta",
                                       "v_psi")])
    truth = np.column_stack([res["theta"], res["psi"]])
    assert np.max(np.abs(open_loop_angles(log, cfg, x0) - truth)) < 1e-12
    assert np.max(np.abs(open_loop_angles(log, cfg, x0, delay=0.0) - truth)) > 1e-4


def test_a_known_delay_is_in_the_model_without_estimating_it():
    """The rig's delay given in the configuration identify starts from (sim.io_delay = 4) and
    not freed: the model holds the voltages 4 samples late, J_p and J_y come out within 0.5 %
    and no cross-correlation test fails; identified.toml keeps sim.io_delay = 4."""
    from twinrotor.closed_loop import simulate
    from twinrotor.ident.logs import Log

    rig = tr.Config.rig("quanser").with_overrides({"sim.io_delay": 4, "perturb.J_p": 0.1,
                                                   "sensor.noise_pitch": 1e-3,
                                                   "sensor.noise_yaw": 1e-3})
    exp = tr.excite("pid", rig, duration=5.0, signal="multisine")
    base = tr.Config.rig("quanser").with_overrides({"sim.io_delay": 4})
    est, _ = _identify(exp.log, rotor_lag=True, base=base)
    assert est.delay is None and est.to_config().value("sim.io_delay") == 4
    truth = rig.true_plant()
    for n in ("J_p", "J_y"):
        assert abs(est.value[est.names.index(n)] / getattr(truth, n) - 1) < 0.005, n
    assert all(t.passed for t in est.residual_tests if t.input is not None)


@pytest.fixture(scope="module")
def delayed():
    """8 s of the independent simulator: 40 ms rotor lags, a 4 ms delay, 1 mrad noise."""
    return _log(8.0, seed=4, delay=0.004, tau=(0.04, 0.04), noise=(1e-3, 1e-3))


def test_delay_recovered_jointly_and_the_residuals_then_pass(delayed):
    """identify --rotor-lag --delay on the delayed log: each delay within 1 ms of 4 ms, J_p and
    J_y within 1 %, the lags within 10 %, the truth within 3 robust s.e.; every
    cross-correlation test passes, no estimate at a bound; identified.toml's delay is what the
    loop simulates, sim.io_delay = 4 samples."""
    est, caught = _identify(delayed, rotor_lag=True, delay=True)
    truth = dict(rigsim.TABLE3, tau_pitch=0.04, tau_yaw=0.04, delay_pitch=0.004, delay_yaw=0.004)
    assert est.converged and not est.at_bound and not est.failed
    for n, _, v, e, _ in est.table():
        tol = {"delay_pitch": 1e-3 / 4e-3, "delay_yaw": 0.25, "tau_pitch": 0.1,
               "tau_yaw": 0.1}.get(n, 0.01)
        assert abs(v / truth[n] - 1) < tol, (n, v)
        assert abs(v - truth[n]) < 3 * e, (n, v, e)
    assert all(t.passed for t in est.residual_tests if t.test == "cross-correlation"), \
        [t.line() for t in est.residual_tests if not t.passed]
    assert est.delay_overrides()[0] == {"sim.io_delay": 4}
    assert est.to_config().value("sim.io_delay") == 4
    assert est.feedback.closed_loop and "closed-loop data" in est.feedback.text()


def test_without_the_delay_the_residual_test_warns(delayed):
    """The same log without --delay: a cross-correlation test fails, and its warning names the
    test, the output, the input and the lags."""
    est, caught = _identify(delayed, rotor_lag=True)
    failed = [t for t in est.residual_tests if not t.passed and t.test == "cross-correlation"]
    assert failed
    line = failed[0].line()
    assert line in est.warnings and any(line == c for c in caught)
    assert "residual test" in line and f"residuals depend on the past of {failed[0].input}" \
        in line and "at lags" in line and failed[0].output in line


def test_unmodelled_coulomb_friction_warns_and_no_bound_passes_silently():
    """0.02 N m of yaw Coulomb friction the model lacks (40 ms lags, 0.5 mrad noise): a
    residual test fails, and no estimate sits at a bound with the result counted a success."""
    log = _log(8.0, seed=5, tau=(0.04, 0.04), coulomb=(0.0, 0.02), noise=(5e-4, 5e-4))
    est, caught = _identify(log, rotor_lag=True)
    assert not est.residuals_white and any("residual test" in c for c in caught)
    assert not est.at_bound or est.failed
    assert est.to_dict()["failed"] == list(est.failed)


# ---- bounds, correlations, outputs --------------------------------------------------------------
@pytest.fixture(scope="module")
def no_deadzone():
    """A 3 s log of the independent simulator, which has no dead zone: --deadzone drives the
    estimates to their lower bound 0."""
    return _log(3.0, seed=6, tau=(0.05, 0.05), noise=(1e-3, 1e-3))


def test_an_estimate_at_its_bound_is_a_failure_and_writes_no_configuration(no_deadzone, tmp_path,
                                                                          capsys):
    """identify --deadzone on a rig without one: a dead zone within 1 % of its bound 0 (of its
    unit, 0.1 V) is named, identify exits 1 and writes no identified.toml; --allow-bound writes
    it, its first line saying so (exit 0; with --frf the frequency responses in the report, the
    figure and the JSON)."""
    from twinrotor.cli import main
    from twinrotor.ident.excite import write_log

    path = tmp_path / "log.csv"
    write_log(no_deadzone, path)
    out = tmp_path / "id"
    rc = main(["identify", str(path), "--rotor-lag", "--deadzone", "--holdout", "0", "--out",
               str(out)])
    err = capsys.readouterr().err
    assert rc == 1 and "sits at its lower bound 0" in err and "deadzone_" in err
    assert not (out / "identified.toml").exists() and (out / "report.md").exists()
    assert "Not a result" in (out / "report.md").read_text()
    rc = main(["identify", str(path), "--rotor-lag", "--deadzone", "--holdout", "0", "--out",
               str(out), "--allow-bound", "--json", "--frf"])
    assert rc == 0
    rec = __import__("json").loads(capsys.readouterr().out)
    assert rec["at_bound"] and rec["written"]["config"] and len(rec["frf"][0]["axes"]) == 2
    first = (out / "identified.toml").read_text().splitlines()[0]
    assert first.startswith("# AT A BOUND") and "deadzone_" in first
    tr.Config.load(out / "identified.toml")  # still a configuration
    assert (out / "figures" / "frf_1.png").stat().st_size > 1000
    assert "## Frequency response" in (out / "report.md").read_text()


def test_bound_rule_against_the_search_range():
    """The rule by hand: within 1 % of a nonzero bound's value, of the unit where it is 0."""
    B = est_mod.Bound
    assert B("J_p", 0.000768, 0.000768, "lower").line().startswith("J_p = 0.000768 kg m^2 sits")
    assert "--delay-max" in B("delay_yaw", 0.02, 0.02, "upper").line()
    assert "fix it at 0" in B("coulomb_yaw", 0.0, 0.0, "lower").line()


def test_correlated_pairs_are_named():
    """The README's 12 free parameters (dead zones with the gains): K_pp and deadzone_pitch
    correlated beyond 0.99 is a warning naming both (est_mod._warnings on a made-up estimate)."""
    names = ("K_pp", "deadzone_pitch", "J_p")
    corr = np.array([[1.0, 0.9995, 0.1], [0.9995, 1.0, 0.2], [0.1, 0.2, 1.0]])
    est = est_mod.Estimate(names, np.ones(3), np.ones(3), np.ones(3), corr, tr.Plant(), None,
                           np.ones(2), (), 1.0, True, "ok", 1, 0.0, 0.05, 1, 0,
                           se_gn=np.ones(3), corr_gn=corr)
    lines = est_mod._warnings(est)
    assert len(lines) == 1 and "K_pp and deadzone_pitch are correlated +0.9995" in lines[0]


# ---- residual tests and robust covariance against direct formulas --------------------------------
def test_residual_correlations_are_numpys_and_white_noise_passes():
    """Pooled over two segments, the autocorrelation at lag 3 and the cross-correlation at lag 5
    equal numpy's sums over the pairs inside each segment; white residuals independent of the
    input pass every test; the bands are 2.576 / sqrt(N)."""
    rng = np.random.default_rng(2)
    e = [rng.standard_normal((3000, 2)), rng.standard_normal((2000, 2))]
    x = [rng.standard_normal((3000, 2)), rng.standard_normal((2000, 2))]
    tests = resid.residual_tests(e, x, ("a", "b"), DT, lags=10)
    N = 5000
    em = np.concatenate(e).mean(0)
    xm = np.concatenate(x).mean(0)
    c3 = sum(np.sum((s[3:, 0] - em[0]) * (s[:-3, 0] - em[0])) for s in e) / N
    c0 = sum(np.sum((s[:, 0] - em[0]) ** 2) for s in e) / N
    assert tests[0].values[3] == pytest.approx(c3 / c0, rel=1e-9)
    cx = sum(np.sum((s[5:, 1] - em[1]) * (z[:-5, 0] - xm[0])) for s, z in zip(e, x)) / N
    vx = sum(np.sum((z[:, 0] - xm[0]) ** 2) for z in x) / N
    v1 = sum(np.sum((s[:, 1] - em[1]) ** 2) for s in e) / N
    cross = next(t for t in tests if t.output == "psi" and t.input == "a")
    assert cross.values[5] == pytest.approx(cx / math.sqrt(vx * v1), rel=1e-9)
    assert all(t.passed for t in tests)
    assert tests[0].band[1] == pytest.approx(2.5758 / math.sqrt(N), rel=1e-4)


def test_correlated_residuals_and_a_missed_input_fail_their_tests():
    """AR(1) residuals fail the autocorrelation test; a residual that is the input 7 samples
    earlier plus noise fails the cross-correlation test at lag 7 (and only lags near it)."""
    rng = np.random.default_rng(3)
    n = 4000
    w = rng.standard_normal(n)
    ar = np.zeros(n)
    for k in range(1, n):
        ar[k] = 0.6 * ar[k - 1] + w[k]
    x = rng.standard_normal((n, 1))
    e = np.column_stack([ar, np.r_[np.zeros(7), 0.3 * x[:-7, 0]] + rng.standard_normal(n)])
    tests = resid.residual_tests([e], [x], ("u",), DT, lags=20)
    auto_theta, auto_psi, cross_theta, cross_psi = tests
    assert not auto_theta.passed and auto_psi.passed
    assert cross_theta.passed or 1 in cross_theta.outside  # AR residuals: wider band
    assert not cross_psi.passed and list(cross_psi.outside) == [7]
    assert "lags 7 of 0-20" in cross_psi.line()


def test_long_run_covariance_of_an_ar1_series():
    """The long-run variance of the sum of an AR(1) series is sigma^2 / (1 - rho)^2 per term:
    the Bartlett estimate is within 15 % of it over 200,000 terms (rho = 0.9), where the white
    variance is 19 times smaller."""
    rng = np.random.default_rng(4)
    n, rho = 200_000, 0.9
    w = rng.standard_normal(n)
    x = np.zeros(n)
    for k in range(1, n):
        x[k] = rho * x[k - 1] + w[k]
    cov, b, capped = resid.long_run_covariance([x[:, None]])
    assert cov[0, 0] / n == pytest.approx(1 / (1 - rho) ** 2, rel=0.15)
    assert not capped and b > 10


def test_feedback_detected_in_closed_loop_and_not_in_open_loop():
    """A voltage computed from the angle it reads is feedback (F huge); voltages set in advance
    (a multisine and white noise) are not."""
    rng = np.random.default_rng(5)
    n = 5000
    y = np.cumsum(rng.standard_normal((n, 2)), axis=0) * 1e-3
    u_fb = -50 * y + 0.1 * rng.standard_normal((n, 2))
    assert resid.feedback_test(u_fb, y).detected
    t = np.arange(n) * DT
    u_ol = np.column_stack([np.sin(2 * np.pi * 0.7 * t), rng.standard_normal(n)])
    y_ol = np.vstack([np.zeros((1, 2)), np.cumsum(u_ol[:-1], axis=0)]) * 1e-3  # held: u_{k-1}
    y_ol += 1e-4 * rng.standard_normal((n, 2))
    fb = resid.feedback_test(u_ol, y_ol)
    assert not fb.detected and not fb.closed_loop and "open-loop data" in fb.text()


# ---- the designed experiment --------------------------------------------------------------------
def test_default_experiment_saturates_at_most_1_percent():
    """excite's default (chirps) on the rig for 20 s: each voltage at its limit in at most 1 % of
    the samples (the lift-off from the stop included)."""
    exp = tr.excite("pid", tr.Config.rig("quanser"), duration=20.0)
    assert exp.within_limits and max(exp.saturated) <= 0.01, exp.summary()
    u = exp.log.u
    assert np.mean(np.abs(u[:, 1]) >= 15.0 * (1 - 1e-9)) == pytest.approx(exp.saturated[1])


def test_multisine_is_zippered_and_the_design_shrinks_what_saturates():
    """The multisine: over one period, pitch's power only at odd harmonics, yaw's only at even
    ones (numpy's FFT); with yaw gains that saturate u_psi the design scales the
    yaw amplitude down until it does not (a run of 12 s)."""
    from twinrotor.ident.excite import SATURATION, multisine_reference

    n = 12000
    r = multisine_reference(n, DT)
    period = 2000  # duration / 6 = 2 s
    one = r[-period:]
    P = np.abs(np.fft.rfft(one, axis=0)) ** 2
    k = np.arange(P.shape[0])
    strong = P > 1e-6 * P.max(axis=0)
    assert np.all(k[strong[:, 0]] % 2 == 1) and np.all(k[strong[:, 1]] % 2 == 0)
    assert k[strong[:, 0]].max() == 9 and k[strong[:, 1]].max() == 10  # 5 Hz at 0.5 Hz steps
    cfg = tr.Config.rig("quanser").with_overrides({"pid.kp_yaw": 200.0, "pid.kd_yaw": 60.0})
    exp = tr.excite("pid", cfg, duration=12.0, signal="multisine")
    assert exp.scale[1] < 1.0 and exp.runs > 1 and exp.saturated_after_settle[1] <= SATURATION


# ---- frequency response -------------------------------------------------------------------------
def test_frequency_response_matches_the_model_and_reads_the_lag():
    """A 24 s log of the independent simulator (40 ms lags, a 4 ms delay) under zippered
    multisines to 6.5 Hz: at the coherent, excited frequencies the estimate's magnitude is the
    model's (with the lag and delay) within 1 dB in the median and 3.5 dB at worst, and the
    phase gives lag + delay (the slope well determined) within 20 % of 44 ms."""
    from twinrotor.ident.frf import frequency_response

    t = np.arange(24000) * DT
    ref = np.column_stack([
        rigsim.multisine(t, (0.25, 0.75, 1.25, 1.75, 2.5, 3.5, 4.5, 5.5, 6.5), math.radians(8), 1),
        rigsim.multisine(t, (0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0), math.radians(10), 2)])
    log = _log(24.0, seed=7, tau=(0.04, 0.04), delay=0.004, reference=ref)
    cfg = tr.Config().with_overrides({"actuator.model": "lag", "actuator.tau_pitch": 0.04,
                                      "actuator.tau_yaw": 0.04})
    fr = frequency_response(log, cfg)
    assert fr.method.startswith("references")
    for a in fr.axes:
        assert a.used.sum() >= 8, a.axis
        model = a.H_model[a.used] * np.exp(-2j * np.pi * a.f[a.used] * 0.004)
        err = np.abs(20 * np.log10(np.abs(a.H[a.used] / model)))
        assert np.median(err) < 1.0 and err.max() < 3.5, (a.axis, err)
        assert abs(a.tau + a.delay - 0.044) < 0.2 * 0.044, (a.axis, a.tau, a.delay)
        assert np.isfinite(a.tau_se) and np.isfinite(a.corr)
