"""The robustness measures that tune and compare hold every scheme to, against an independent
construction of the loop: the plant's equations (7)-(8) typed by hand and stepped by RK4, the
PID and the AFC typed from their equations (13)-(21) with the common measurement chain (Quanser's
differentiating filter by the trapezoidal rule, the PID's derivative from its rate, T' from the
controller's own previous command), the one-sample map linearised by central differences and its
frequency response solved densely at each frequency; and the margins over a plant spread, whose
nominal draw is `margins` itself and whose draws equal the same hand-built loop of each
perturbed plant."""

import math

import numpy as np
import pytest
from scipy.optimize import brentq, minimize_scalar

from reference import rk4, typed_eqs_7_8
from twinrotor.analysis.report import margins_report
from twinrotor.analysis.robustness import margin_spread, robustness, spread_draws
from twinrotor.engines.tune import Protocol
from twinrotor.model import Plant
from twinrotor.params import Config

THETA0 = math.radians(20.0)


def _hand_loop(nominal, true, gains, dt=1e-3, bw=20.0, zeta=0.85, afc=None, theta0=THETA0):
    """(A, B, C, D) of the hand-typed loop: state [x (4), filter x1 (2), x2 (2), previous
    measured angle (2), PID integral (2), previous command (2), previous feed-forward (1)],
    inputs [du (2, V at the plant), n (2, rad on the measured angles)], outputs the command u."""
    kp, ki, kd = (np.asarray(g, float) for g in gains)
    K = np.array([[nominal.K_pp, nominal.K_py], [nominal.K_yp, nominal.K_yy]])
    Kt = np.array([[true.K_pp, true.K_py], [true.K_yp, true.K_yy]])
    ff_gain = nominal.m_h * nominal.g * nominal.l_cm / nominal.K_pp
    wc = 2 * math.pi * bw
    a21, a22, b2 = -wc**2, -2 * zeta * wc, wc**2
    M = np.array([[1.0, -0.5 * dt], [-0.5 * dt * a21, 1 - 0.5 * dt * a22]])
    r = np.array([theta0, 0.0])

    def step(z, w):
        x, f1, f2, thp, ie, up, uffp = z[0:4], z[4:6], z[6:8], z[8:10], z[10:12], z[12:14], z[14]
        thm = x[0:2] + w[2:4]
        x1n, x2n = np.empty(2), np.empty(2)
        for i in range(2):  # Tustin of W(s) = wc^2 s / (s^2 + 2 zeta wc s + wc^2)
            rhs = np.array([f1[i] + 0.5 * dt * f2[i],
                            f2[i] + 0.5 * dt * (a21 * f1[i] + a22 * f2[i])
                            + 0.5 * dt * b2 * (thp[i] + thm[i])])
            x1n[i], x2n[i] = np.linalg.solve(M, rhs)
        rate, alpha = x2n, a21 * x1n + a22 * x2n + b2 * thm
        e = r - thm
        ie_n = ie + e * dt  # eq. (14), the forward sum
        u_ff = ff_gain * math.cos(thm[0])  # eq. (16)
        u = kp * e + ki * ie_n - kd * rate + np.array([u_ff, 0.0])
        if afc is not None:  # eqs (19)-(21) with T' = K_nom u_prev, the feed-forward taken out
            IN, WF = afc
            d_est = K @ up - K @ np.array([uffp, 0.0]) - IN * alpha
            u = u + np.linalg.solve(K, WF * d_est)
        v = u + w[0:2]
        xn = rk4(lambda s: typed_eqs_7_8(s, v, (0.0, 0.0), true), x, dt)
        return np.concatenate([xn, x1n, x2n, thm, ie_n, u, [u_ff]]), u

    # the equilibrium: at rest at theta0, the true plant's trim (affine terms do not matter)
    u0 = np.linalg.solve(Kt, [true.m_h * true.g * true.l_cm * math.cos(theta0), 0.0])
    z0 = np.concatenate([[theta0, 0, 0, 0], r, [0, 0], r, [0, 0], u0, [ff_gain * math.cos(theta0)]])
    ie0 = (u0 - np.array([z0[-1], 0.0])) / ki
    if afc is not None:
        ie0 = ie0 * (1 - np.asarray(afc[1], float))
    z0[10:12] = ie0
    n, m, h = z0.size, 4, 1e-4  # central differences: the step nonlinear only through sin, cos
    J = np.zeros((n + 2, n + m))
    for j in range(n + m):
        dz, dw = np.zeros(n), np.zeros(m)
        (dz if j < n else dw)[j if j < n else j - n] = h
        zp, up = step(z0 + dz, dw)
        zm, um = step(z0 - dz, -dw)
        J[:, j] = np.concatenate([zp - zm, up - um]) / (2 * h)
    return J[:n, :n], J[:n, n:], J[n:, :n], J[n:, n:]


def _response(sys, w, dt=1e-3):
    A, B, C, D = sys
    z = np.exp(1j * w * dt)
    return C @ np.linalg.solve(z * np.eye(A.shape[0]) - A, B) + D


def _peak(f, dt=1e-3):
    """max over 0 < w <= pi/dt of f(w), on 3000 log points refined by a bounded search."""
    w = np.logspace(-2, math.log10(math.pi / dt), 3000)
    v = np.array([f(x) for x in w])
    i = int(np.argmax(v))
    a, b = math.log(w[max(i - 1, 0)]), math.log(w[min(i + 1, w.size - 1)])
    res = minimize_scalar(lambda x: -f(math.exp(x)), bounds=(a, b), method="bounded",
                          options={"xatol": 1e-12})
    return max(v[i], -res.fun)


def _measures(sys):
    """Ms and disk margin per axis and ||K S||inf of the hand-built loop."""
    S = lambda w, i: 1.0 + _response(sys, w)[i, i]  # noqa: E731  the input sensitivity's diagonal
    ms = [_peak(lambda w, i=i: abs(S(w, i))) for i in range(2)]
    dm = [1.0 / _peak(lambda w, i=i: abs(S(w, i) - 0.5)) for i in range(2)]
    ks = _peak(lambda w: np.linalg.svd(_response(sys, w)[:, 2:4], compute_uv=False)[0])
    return ms, dm, ks


@pytest.mark.parametrize("scheme", ["pid", "pid-afc"])
def test_ms_and_noise_gain_match_a_hand_built_loop(scheme):
    """Ms of both axes and the noise-to-control gain that the tuner computes
    (twinrotor.analysis.robustness.robustness, at the 20 deg pitch reference, under the default
    protocol; PID-AFC with WF = 0.1, stable with the 20 Hz filter) equal those of the hand-built
    loop to 1e-6 relative, and so do the disk margins."""
    over = {"afc.weight_pitch": 0.1, "afc.weight_yaw": 0.1} if scheme == "pid-afc" else {}
    cfg = Protocol().apply(Config().with_overrides(over))
    rob = robustness(cfg, scheme)
    assert rob.stable
    P = Plant()
    gains = [[cfg.value(f"pid.{g}_{a}") for a in ("pitch", "yaw")] for g in ("kp", "ki", "kd")]
    afc = (np.array([P.J_p, P.J_y]), 0.1) if scheme == "pid-afc" else None
    ms, dm, ks = _measures(_hand_loop(P, P, gains, afc=afc))
    assert rob.peak_sensitivity == pytest.approx(ms, rel=1e-6)
    assert rob.disk_margin == pytest.approx(dm, rel=1e-6)
    assert rob.noise_gain == pytest.approx(ks, rel=1e-6)


def _classical(L, dt=1e-3):
    """(upper gain margin dB, phase margin deg) of the SISO response L(w): every crossing on a
    1500-point grid located by brentq; the phase margin of the crossover closest to instability,
    the gain margin the smallest gain above 1 at a -180 deg crossing."""
    w = np.logspace(-3, math.log10(math.pi / dt), 1500)
    H = np.array([L(x) for x in w])
    wc = [brentq(lambda x: abs(L(x)) - 1, w[i], w[i + 1], xtol=1e-14)
          for i in np.nonzero(np.diff(np.sign(np.abs(H) - 1)))[0]]
    pms = [np.remainder(math.degrees(np.angle(L(x))), 360.0) - 180.0 for x in wc]
    idx = [i for i in np.nonzero(np.diff(np.sign(H.imag)))[0] if H[i].real < 0]
    gs = [1 / abs(L(brentq(lambda x: L(x).imag, w[i], w[i + 1], xtol=1e-14))) for i in idx]
    return 20 * math.log10(min(g for g in gs if g > 1)), min(pms, key=abs)


def test_margin_spread_nominal_and_three_draws_by_independent_computation():
    """`margins --draws 3 --spread ...` (margin_spread, PID under the default protocol at the
    20 deg pitch): the nominal record equals `margins` (margins_report) to 1e-9; each of the three
    draws' disk margin, Ms, gain margin and phase margin per axis equals the hand-built loop of
    its perturbed true plant (the controller keeping the nominal model; L = 1/S - 1, its
    crossings by brentq) to 1e-6; the summary's worst is the smallest margin."""
    cfg = Protocol().apply(Config())
    spread = (("J_p", 0.2), ("m_h", 0.2), ("K_pp", 0.2), ("D_p", 0.2))
    sp = margin_spread(cfg, "pid", 3, spread, THETA0)
    report, _ = margins_report("pid", cfg, theta0=THETA0, quick=True)
    for ax in ("pitch", "yaw"):
        for key in ("disk_margin", "gain_margin_db", "phase_margin_deg", "peak_sensitivity"):
            assert sp.nominal[ax][key] == pytest.approx(report[ax][key], rel=1e-9, abs=1e-12)
    P = Plant()
    gains = [[cfg.value(f"pid.{g}_{a}") for a in ("pitch", "yaw")] for g in ("kp", "ki", "kd")]
    for rec, over in zip(sp.draws, spread_draws(spread, 3)):
        true = P.replace(**{k[len("perturb."):]: getattr(P, k[len("perturb."):]) * (1 + v)
                            for k, v in over.items()})
        sys = _hand_loop(P, true, gains)
        for i, ax in enumerate(("pitch", "yaw")):
            S = lambda w, i=i: 1.0 + _response(sys, w)[i, i]  # noqa: E731
            m = rec[ax]
            assert m["peak_sensitivity"] == pytest.approx(_peak(lambda w: abs(S(w))), rel=1e-6)
            assert m["disk_margin"] == pytest.approx(1 / _peak(lambda w: abs(S(w) - 0.5)),
                                                     rel=1e-6)
            gm, pm = _classical(lambda w: 1.0 / S(w) - 1.0)
            assert m["gain_margin_db"] == pytest.approx(gm, abs=1e-6)
            assert m["phase_margin_deg"] == pytest.approx(pm, abs=1e-6)
    for ax in ("pitch", "yaw"):
        assert sp.summary[ax]["disk_margin"]["worst"] == min(d[ax]["disk_margin"]
                                                             for d in sp.draws)
    assert sp.summary["unstable_fraction"] == 0.0


@pytest.mark.parametrize("argv, needle", [
    (["--draws", "1000000000", "--spread", "J_p=0.2"], "[1, 20,000]"),
    (["--draws", "2", "--mc-seed", "-1", "--spread", "J_p=0.2"], "--mc-seed -1"),
    (["--draws", "2", "--spread", "J_p=0.2", "--spread", "J_p=0.3"], "--spread J_p: given more"),
    (["--draws", "2", "--spread", "J_p=0.2", "--plot", "{file}"], "--plot "),
    (["--step", "-100"], "--step -100 deg"),
])
def test_margins_spread_refusals_are_one_line_before_any_analysis(tmp_path, capsys, argv, needle):
    """margins refuses a draw count beyond its bound, a negative seed, a field spread twice, a
    --plot that is a file and a step that leaves the pitch range either way: exit 2, one line naming the option, nothing analysed (no stdout)."""
    from twinrotor.cli import main

    f = tmp_path / "a_file"
    f.write_text("x")
    rc = main(["margins", "--controller", "pid", "--quick"]
              + [a.replace("{file}", str(f)) for a in argv])
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and needle in lines[0] and not out.strip(), (rc, err)
