"""pid-afc-rls's inertia estimate (twinrotor.controllers.rls): its filter against scipy's
discretisation of the typed F(s), its regression against the true effective inertias on the rig
(J_p + m_h l_cm^2, J_y + m_h l_cm^2 cos^2 theta: the plant's own eqs 7-8, Plant.inertia), its
independence from the loop estimator's bandwidth, and its reported standard deviation."""

import math

import casadi as ca
import numpy as np
import pytest
import scipy.signal as sig

from twinrotor.closed_loop import closed_loop, simulate
from twinrotor.controllers.rls import ZETA, stencils, svf_step, variance_factor
from twinrotor.params import Config


def test_regression_filter_is_the_discretised_filter():
    """svf_step's outputs [F x, s F x, s^2 F x] equal scipy's discretisation of the typed
    F(s) = (s / (s + w_h))^2 w_f^2 / (s^2 + 2 zeta w_f s + w_f^2) (the high-passes by backward
    differences, the low-pass and its derivatives by the bilinear transform) on a random input,
    to 1e-9 relative to the signal; the filter starts at rest at the first input."""
    h, fh, ff = 1e-3, 0.5, 2.0
    wh, wf = 2 * math.pi * fh, 2 * math.pi * ff
    rng = np.random.default_rng(3)
    x = np.cumsum(rng.normal(size=4000)) * 0.01 + 0.3
    f = svf_step()
    s, out = np.zeros(5), []
    for k, xk in enumerate(x):
        s, y = f(s, xk, 1.0 if k == 0 else 0.0, 1 / (1 + wh * h), wf, ZETA, h)
        s = np.array(s).ravel()
        out.append(np.array(y).ravel())
    out = np.array(out)
    bh, ah, _ = sig.cont2discrete(([1.0, 0.0], [1.0, wh]), h, method="backward_diff")
    den = [1.0, 2 * ZETA * wf, wf * wf]
    xd = x - x[0]  # at rest at x[0] before the first sample
    for i, num in enumerate(([wf * wf], [wf * wf, 0.0], [wf * wf, 0.0, 0.0])):
        bw, aw, _ = sig.cont2discrete((num, den), h, method="bilinear")
        ref = sig.lfilter(np.ravel(bw), aw, sig.lfilter(np.ravel(bh), ah,
                                                         sig.lfilter(np.ravel(bh), ah, xd)))
        scale = np.max(np.abs(ref))
        assert np.max(np.abs(out[:, i] - ref)) < 1e-9 * scale, i


def test_variance_factor_is_the_ar1_effective_sample_factor():
    """For an AR(1) sequence of lag-one correlation 0.9 and unit innovation variance the factor is
    var(nu) (1 + rho) / (1 - rho) = (1 / (1 - 0.81)) x 19 within 3 %; 1 before any update."""
    rng = np.random.default_rng(0)
    nu = sig.lfilter([1.0], [1.0, -0.9], rng.normal(size=400_000))
    f = float(variance_factor(float(np.sum(nu**2)), float(np.sum(nu[1:] * nu[:-1])), nu.size))
    assert f == pytest.approx(1 / (1 - 0.81) * 19, rel=0.03)
    assert float(variance_factor(0.0, 0.0, 0)) == 1.0
    # numbers take plain floats, the SX the CasADi operations: the same values (NaN included)
    x = [ca.SX.sym(n) for n in ("nis", "lag1", "n")]
    f_sx = ca.Function("vf", x, [variance_factor(*x)])
    for args in ((3.0, 2.5, 4.0), (0.0, 0.0, 0.0), (1e-320, 1.0, 1.0), (5.0, -2.0, 7.0),
                 (2.0, 10.0, 3.0), (math.nan, 1.0, 2.0), (1.0, math.nan, 2.0), (1.0, 1.0, math.nan)):
        want = float(f_sx(*args))
        got = variance_factor(*args)
        assert (got == want) or (math.isnan(got) and math.isnan(want)), (args, got, want)


def _rig_estimates(dist, jp, jy, **extra):
    c = Config.rig("quanser").with_overrides({"disturbance.kind": dist, "perturb.J_p": jp,
                                              "perturb.J_y": jy, **extra})
    r = simulate("pid-afc-rls", c)
    true = c.true_plant().inertia(float(r["theta"][-1]))
    m = r.metrics
    est = np.array([m["pitch_inertia_estimate"], m["yaw_inertia_estimate"]])
    std = np.array([m["pitch_inertia_estimate_std"], m["yaw_inertia_estimate_std"]])
    return est, true, std, r


def test_rls_estimate_on_the_rig_pulse_and_its_covariance():
    """On --rig quanser under the pulse, nominal plant: the final estimates are within 10 % of the
    true effective inertias; the reported standard deviations are positive, finite, the logged
    J_std of the last sample, and the errors lie within 4 of them; changing only the observer's
    bandwidth (10 and 40 Hz against 20) moves the estimate by less than 3 %, an I/O delay of two
    samples (T' then of the voltage the plant holds) by less than 0.5 % (0.35 % measured at the
    regression's 20 ms: the delayed loop's motion, and so the excitation, differs)."""
    est, true, std, r = _rig_estimates("pulse", 0.0, 0.0)
    np.testing.assert_allclose(est, true, rtol=0.10)
    assert np.all(np.isfinite(std)) and np.all(std > 0)
    np.testing.assert_allclose(std, [r["J_std_theta"][-1], r["J_std_psi"][-1]], rtol=1e-6)
    assert np.all(np.abs(est - true) < 4 * std)
    for bw in (10.0, 40.0):
        other = _rig_estimates("pulse", 0.0, 0.0, **{"est.bandwidth": bw})[0]
        np.testing.assert_allclose(other, est, rtol=0.03)
    # with an I/O delay T' is the torque of the command the plant holds: the same estimate
    delayed = _rig_estimates("pulse", 0.0, 0.0, **{"sim.io_delay": 2})[0]
    np.testing.assert_allclose(delayed, est, rtol=0.005)


@pytest.mark.parametrize("dist", ["sine", "pulse"])
def test_rls_estimate_on_the_rig_for_every_inertia(dist):
    """On --rig quanser (encoders, rotor lag in the plant and in T', stops, the start on the
    stop, one sample of I/O delay, the observer in the loop) under the sine and the pulse, the
    true J_p and J_y each at -30 %, 0 and +50 % (together, and crossed at the extremes;
    scripts/rls_inertia.py runs all nine pairs): the final estimates are within 10 % of the true
    effective inertias at the final pitch (Plant.inertia of the true plant)."""
    for jp, jy in ((-0.3, -0.3), (0.0, 0.0), (0.5, 0.5), (-0.3, 0.5), (0.5, -0.3)):
        est, true, _, _ = _rig_estimates(dist, jp, jy)
        np.testing.assert_allclose(est, true, rtol=0.10, err_msg=f"{dist} J_p {jp} J_y {jy}")


def test_stencils_are_the_derivatives_of_a_sinusoid():
    """The five-point central differences of samples of sin(w t), h apart, equal its first and
    second derivatives at the centre within their truncation errors (w h)^4 / 30 and
    (w h)^4 / 90 relative (typed Taylor bounds, with 10 % margin), for w h from 0.01 to 0.3."""
    for wh in (0.01, 0.05, 0.1, 0.3):
        h, w, t0 = 0.02, wh / 0.02, 0.37
        g = [math.sin(w * (t0 - j * h)) for j in range(5)]  # g_k, ..., g_(k-4)
        acc, rate = (float(v) for v in stencils(g, h))
        tc = t0 - 2 * h
        assert abs(rate - w * math.cos(w * tc)) <= 1.1 * wh ** 4 / 30 * w + 1e-12 * w
        assert abs(acc + w * w * math.sin(w * tc)) <= 1.1 * wh ** 4 / 90 * w * w + 1e-9 * w * w


def test_decimated_regression_is_consistent():
    """On the ideal plant (no sensor noise, no delay, no lag) without disturbance, where only the
    model's own mismatch biases the estimate, the regression at 20 ms and 5 ms (means of the
    samples, the filter at the regression's period, five-point differences) gives the estimate
    of the regression at every sample within 0.3 % (0.1 % measured; the known terms from the
    window's means); and on the rig under the pulse both stay within 3 % of the true effective
    inertias."""
    c = Config().with_overrides({"disturbance.kind": "none"})
    est = {}
    for H in (0.001, 0.005, 0.02):
        r = simulate("pid-afc-rls", c.with_overrides({"rls.period": H}))
        est[H] = np.array([r.metrics["pitch_inertia_estimate"], r.metrics["yaw_inertia_estimate"]])
    for H in (0.005, 0.02):
        np.testing.assert_allclose(est[H], est[0.001], rtol=3e-3, err_msg=f"rls.period {H}")
    for H in (0.001, 0.02):
        e, true, _, _ = _rig_estimates("pulse", 0.0, 0.0, **{"rls.period": H})
        np.testing.assert_allclose(e, true, rtol=0.03, err_msg=f"rls.period {H}")


def test_sample_build_equals_the_whole_step_and_runs_in_the_lanes():
    """pid-afc-rls runs its regression every rls.period: between its samples the loop's hold
    build (only the means' sums) and at them the build with every flag 1 (the selects between
    the two drop out) compute bit for bit what the whole step computes, over 0.2 s on the rig;
    the compiled lanes (ideal sensors) run only those two builds for aligned lanes (counted),
    with the VM's final states (1e-12), and for lanes of different rls.period in one group the
    whole step where their samples fall apart."""
    cfg = Config.rig("quanser").with_overrides({"disturbance.kind": "pulse", "sim.duration": 0.2})
    cl = closed_loop("pid-afc-rls", cfg)
    P = cl.vector(cfg)
    z = np.array(cl.init(P)).ravel()
    w = np.zeros(cl.n_ext)
    assert cl.shortcut_index is None and cl.shortcut_path(log=True) is None
    flags = []
    for _ in range(cfg.n_steps):
        z_next, log = (np.array(v).ravel() for v in cl.step(z, w, P))
        flag = float(cl.sample_flag(z, P))
        flags.append(flag)
        other = cl.step_shortcut if flag else cl.step_hold
        z_o, log_o = (np.array(v).ravel() for v in other(z, w, P))
        np.testing.assert_array_equal(z_o.view(np.uint64), z_next.view(np.uint64))
        np.testing.assert_array_equal(log_o.view(np.uint64), log.view(np.uint64))
        if flag:
            _, cond = (np.array(v).ravel() for v in cl.step_shortcut_without_log(z, w, P))
            assert cond[0] == 1.0
        z = z_next
    np.testing.assert_array_equal(flags, (np.arange(cfg.n_steps) % 20 == 0).astype(float))
    from twinrotor.codegen.loop import compiled_loop

    cfg = Config().with_overrides({"disturbance.kind": "pulse", "sim.duration": 0.2})
    cl = closed_loop("pid-afc-rls", cfg)
    loop = compiled_loop(cl)
    assert getattr(loop, "lanes", 1) > 1
    rows = np.array([cl.vector(cfg.with_overrides({"disturbance.seed": s})) for s in range(3)])
    loop.step_counts()
    Z = loop.run(rows, 1)
    counts = loop.step_counts()
    groups = 1
    assert counts == {"hold": 190 * groups, "shortcut": 10 * groups, "whole": 0}, counts
    for j in range(len(rows)):
        np.testing.assert_allclose(Z[j], cl.run(rows[j])[0].ravel(), rtol=1e-12, atol=1e-12)
    mixed = np.array([cl.vector(cfg.with_overrides({"rls.period": T, "disturbance.seed": 1}))
                      for T in (0.02, 0.01, 0.005)])
    loop.step_counts()
    Z = loop.run(mixed, 1)
    assert loop.step_counts()["whole"] > 0
    for j in range(len(mixed)):
        np.testing.assert_allclose(Z[j], cl.run(mixed[j])[0].ravel(), rtol=1e-12, atol=1e-12)


def test_regression_period_must_be_a_whole_multiple_of_the_sample():
    """rls.period not a whole multiple of sim.dt (1.5 ms, 0.4 ms) is refused, naming the key and a
    valid value, by the API and by the command line (exit 2, one line, no traceback)."""
    import subprocess
    import sys

    from twinrotor.errors import TwinrotorInputError

    for T in (0.0015, 0.0004):
        with pytest.raises(TwinrotorInputError, match=r"rls.period = .* whole multiple of sim.dt"):
            simulate("pid-afc-rls", {"rls.period": T, "sim.duration": 0.1})
    proc = subprocess.run([sys.executable, "-m", "twinrotor", "simulate", "--controller",
                           "pid-afc-rls", "--set", "rls.period=0.0015"],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "rls.period" in proc.stderr
    assert "Traceback" not in proc.stderr


_TWO_RATES = '''
import casadi as ca
import twinrotor as tr

N = 200


class TwoRates(tr.Scheme):
    name = "two-rates-test"
    description = "a PD command every 5 ms, a bank of averages every 20 ms"
    state = (*tr.axis_states("a", "V", "held PD command"),
             *(tr.State(f"f{i}", "rad", f"average {i}") for i in range(N)),
             *(tr.State(f"g{i}", "rad", f"fast average {i}") for i in range(N)))

    def step(self, ctx):
        fast, slow = ctx.every(0.005), ctx.every(0.02)
        e, acc = ctx.e, 0
        for i in range(N):
            f, g = ctx.state(f"f{i}"), ctx.state(f"g{i}")
            ctx.update_at(slow, f"f{i}", 0.9 * f + 0.1 * e[0] * (1 + 0.001 * i))
            ctx.update_at(fast, f"g{i}", 0.9 * g + 0.1 * e[1] * (1 + 0.001 * i))
            acc = acc + f * (1.0 / N)
        a = ca.vertcat(40, 50) * e - ca.vertcat(12, 20) * ctx.y[2:4]
        ctx.update_at(fast, "a", a)
        return (ca.if_else(fast, a, ctx.state("a")) + ca.vertcat(20 * acc, 0)
                + ca.vertcat(ctx.nom.ff_gain * ca.cos(ctx.y[0]), 0))


SCHEME = TwoRates()
'''


def test_samples_build_of_a_scheme_of_two_periods_runs_only_where_both_sample(tmp_path):
    """A scheme of two periods (5 and 20 ms) without shortcut() conditions: the build with
    every flag 1 equals the whole step where both flags are 1, and its condition is 0 where only
    the faster one is (there it would also run the slower part); the compiled exact lanes then
    run it at every fourth sample of the fast period and the whole step at the others, with the
    VM's final states bit for bit."""
    import twinrotor as tr
    from twinrotor.codegen.loop import compiled_loop

    path = tmp_path / "two_rates.py"
    path.write_text(_TWO_RATES)
    scheme = tr.load_scheme(str(path))
    cfg = Config().with_overrides({"disturbance.kind": "pulse", "sim.duration": 0.3})
    cl = closed_loop(scheme, cfg)
    assert cl.shortcut_path() is not None and cl.shortcut_index is None
    P = cl.vector(cfg)
    z = np.array(cl.init(P)).ravel()
    w = np.zeros(cl.n_ext)
    for k in range(45):
        z_next = np.array(cl.step(z, w, P)[0]).ravel()
        z_s, cond = (np.array(v).ravel() for v in cl.step_shortcut_without_log(z, w, P))
        assert cond[0] == (1.0 if k % 20 == 0 else 0.0), k
        if cond[0]:
            np.testing.assert_array_equal(z_s.view(np.uint64), z_next.view(np.uint64))
        z = z_next
    loop = compiled_loop(cl, "c-exact")
    rows = np.array([cl.vector(cfg.with_overrides({"disturbance.seed": s})) for s in range(8)])
    loop.step_counts()
    Z = loop.run(rows, 1)
    n = cfg.n_steps
    assert loop.step_counts() == {"hold": n - n // 5, "shortcut": n // 20,
                                  "whole": n // 5 - n // 20}
    for j in range(len(rows)):
        np.testing.assert_array_equal(Z[j].view(np.uint64),
                                      cl.run(rows[j])[0].ravel().view(np.uint64))
