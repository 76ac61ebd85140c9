"""smc, the sliding-mode baseline: its steady state against the law's own algebra, the chattering
trade-off of the boundary layer (the toolkit's chatter metric against numpy on the logged
voltages), its margins against a python-control model of the law typed here, the C export's step
metrics against simulate's, and the refusals."""

import functools
import json
import math
import shutil
import subprocess

import control as ct
import numpy as np
import pytest

from twinrotor.analysis import controller_model
from twinrotor.analysis.report import margins_report
from twinrotor.closed_loop import simulate
from twinrotor.errors import TwinrotorInputError
from twinrotor.params import Config

#: A constant disturbance torque from t = 1 s (a pulse longer than the run): 0.76 / 0.63 N m.
_CONSTANT = {"disturbance.kind": "pulse", "disturbance.pulse_period": 1e6,
             "disturbance.pulse_width": 0.5, "sim.duration": 8.0}


def test_boundary_layer_steady_error_is_phi_f_over_j_k_lambda():
    """Constant torques d (0.76, 0.63 N m) on the nominal plant: inside the layer the law holds
    k sigma / phi = -f / J, so e = -phi f / (J k lambda), f = d on pitch (the feed-forward cancels
    gravity exactly) and f = d + K_yp u_ff on yaw (the pitch feed-forward's cross torque), typed
    here from the plant's fields; the final error equals it to 1e-4 relative, for two widths.
    Super-twisting's integral removes the error (|e| < 1e-5 rad)."""
    p = Config().plant
    J = p.inertia(0.0)
    for phi in (0.1, 0.03):
        cfg = Config().with_overrides(_CONSTANT | {"smc.phi_pitch": phi, "smc.phi_yaw": phi})
        r = simulate("smc", cfg)
        v = cfg.value
        theta = float(r["theta"][-1])
        u_ff = p.m_h * p.g * p.l_cm * math.cos(theta) / p.K_pp
        f = np.array([10 * v("disturbance.gain_pitch"),
                      10 * v("disturbance.gain_yaw") + p.K_yp * u_ff])
        e_ref = -phi * f / (J * v("smc.k_pitch") * v("smc.lambda_pitch"))
        e = np.array([r["ref_theta"][-1] - theta, r["ref_psi"][-1] - r["psi"][-1]])
        np.testing.assert_allclose(e, e_ref, rtol=1e-4)
        assert abs(r["u_ff"][-1] - u_ff) < 1e-12
    st = simulate("smc", Config().with_overrides(_CONSTANT | {"smc.kind": "super-twisting"}))
    assert abs(st["ref_theta"][-1] - st["theta"][-1]) < 1e-5
    assert abs(st["ref_psi"][-1] - st["psi"][-1]) < 1e-5


def test_chatter_grows_and_error_shrinks_as_the_layer_narrows():
    """The paper's pulse, 4 s (two pulses), phi = 1, 0.1, 0.01, 0.003 rad/s: the toolkit's
    voltage_chatter_rms (both axes) grows strictly as phi shrinks, and equals sqrt(mean(diff(u)^2))
    of the logged voltages (numpy) to 1e-9 V; the error RMS over t >= 1 s shrinks strictly down
    to phi = 0.01, while above the discrete limit k/phi < 2/dt; at phi = 0.003 < k dt / 2 the
    voltage switches between its limits (chatter above 1 V)."""
    base = Config().with_overrides({"disturbance.kind": "pulse", "sim.duration": 4.0,
                                    "metrics.error_t0": 1.0})
    rows = []
    for phi in (1.0, 0.1, 0.01, 0.003):
        r = simulate("smc", base.with_overrides({"smc.phi_pitch": phi, "smc.phi_yaw": phi}))
        row = {}
        for ax, u in (("pitch", "u_theta"), ("yaw", "u_psi")):
            ref = float(np.sqrt(np.mean(np.square(np.diff(r[u])))))
            assert abs(r.metrics[f"{ax}_voltage_chatter_rms"] - ref) <= 1e-9, (phi, ax)
            row[ax] = (ref, r.metrics[f"{ax}_error_rms"])
        rows.append(row)
    for ax in ("pitch", "yaw"):
        chatter = [row[ax][0] for row in rows]
        error = [row[ax][1] for row in rows]
        assert all(a < b for a, b in zip(chatter, chatter[1:])), (ax, chatter)
        assert all(a > b for a, b in zip(error[:3], error[1:3])), (ax, error)
        assert chatter[-1] > 1.0 > chatter[-2], (ax, chatter)


def _typed_loop(cfg):
    """The pitch loop of smc inside its boundary layer, typed from the law (module docstring of
    twinrotor.controllers.smc) and eqs (7)-(8) linearised at the hover trim at theta = 0.

    Torque T = J_n a_d + D_n y' with a_d = -(lambda + k/phi) y' + (k lambda/phi) (r - y), so
    u = -G x (x = [theta, psi, theta', psi']) with G = K_n^-1 M; the gravity feed-forward has no
    slope at theta = 0. The true plant's continuous (A, B) discretised by the zero-order hold; the
    loop broken at the pitch voltage with the yaw loop closed: L = G_0 (zI - A_d + B_1 G_1)^-1 B_0.
    """
    P, N, v, dt = cfg.true_plant(), cfg.plant, cfg.value, cfg.value("sim.dt")
    Jp, Jy = P.J_p + P.m_h * P.l_cm ** 2, P.J_y + P.m_h * P.l_cm ** 2
    A = np.zeros((4, 4))
    A[0, 2] = A[1, 3] = 1.0
    A[2, 2], A[3, 3] = -P.D_p / Jp, -P.D_y / Jy
    B = np.array([[0, 0], [0, 0], [P.K_pp / Jp, P.K_py / Jp], [P.K_yp / Jy, P.K_yy / Jy]])
    Jn = (N.J_p + N.m_h * N.l_cm ** 2, N.J_y + N.m_h * N.l_cm ** 2)
    M = np.zeros((2, 4))
    for i, (ax, D) in enumerate((("pitch", N.D_p), ("yaw", N.D_y))):
        lam, k, phi = v(f"smc.lambda_{ax}"), v(f"smc.k_{ax}"), v(f"smc.phi_{ax}")
        M[i, i] = Jn[i] * k * lam / phi
        M[i, 2 + i] = Jn[i] * (lam + k / phi) - D
    G = np.linalg.solve(np.array([[N.K_pp, N.K_py], [N.K_yp, N.K_yy]]), M)
    d = ct.c2d(ct.ss(A, B, np.eye(4), np.zeros((4, 2))), dt, "zoh")
    return G, ct.ss(d.A - d.B[:, [1]] @ G[[1]], d.B[:, [0]], G[[0]], 0, dt)


@functools.lru_cache(maxsize=None)
def _report(items):
    return margins_report("smc", Config().with_overrides(dict(items)), quick=True)[0]


@pytest.mark.parametrize("sets", [{}, {"perturb.J_p": 0.3, "perturb.K_pp": -0.2,
                                       "smc.phi_pitch": 0.02}])
def test_margins_are_those_of_the_law_inside_the_layer(sets):
    """The controller model (ca.jacobian of the step) is -G of the typed law (1e-9 V per state
    unit); the pitch phase margin and gain crossover of `margins` equal control.margin's on the
    frequency response of the typed loop (4001 log-spaced points to pi/dt) within 1e-3 deg and
    1e-4 relative (measured 1e-11), on the nominal plant and on one with J_p +30 %, K_pp -20 %.
    The typed loop's phase is -180 deg only at the Nyquist frequency, where L(-1) < 0: there its
    gain margin is 1/|L(-1)|, which the closed-loop poles confirm (stable at 0.99 times that
    gain, unstable at 1.01 times), and `margins` reports it (1e-6 relative; 22.75 dB nominal)."""
    cfg = Config().with_overrides(sets)
    G, L = _typed_loop(cfg)
    ss = controller_model("smc", cfg, 0.0).ss
    cols = [list(ss.input_labels).index(n) for n in ("theta", "psi", "theta_dot", "psi_dot")]
    np.testing.assert_allclose(ss.D[:, cols], -G, rtol=0, atol=1e-9)
    rep = _report(tuple(sorted(sets.items())))
    w = np.geomspace(1e-2, math.pi / cfg.value("sim.dt"), 4001)
    fr = L.frequency_response(w)
    _, pm, _, wgc = ct.margin((fr.magnitude.ravel(), np.degrees(np.unwrap(fr.phase.ravel())), w))
    assert abs(rep["pitch"]["phase_margin_deg"] - pm) <= 1e-3, (rep["pitch"], pm)
    assert abs(rep["pitch"]["gain_crossover_rad_s"] - wgc) <= 1e-4 * wgc
    assert rep["pitch"]["closed_loop_stable"] is True and rep["closed_loop"]["stable"] is True
    L_nyq = complex(L(-1.0))
    assert abs(L_nyq.imag) < 1e-12 and L_nyq.real < 0
    g = 1.0 / abs(L_nyq)
    rho = [np.max(np.abs(np.linalg.eigvals(L.A - s * g * L.B @ L.C))) for s in (0.99, 1.01)]
    assert rho[0] < 1.0 < rho[1], rho
    assert rep["pitch"]["gain_margin_db"] == pytest.approx(20 * math.log10(g), rel=1e-6)
    print("pitch PM", rep["pitch"]["phase_margin_deg"], pm, "w_gc", wgc,
          "GM at Nyquist dB", 20 * math.log10(g), "margins:", rep["pitch"]["gain_margin_db"])


def test_margins_reports_the_gain_margin_at_the_nyquist_frequency():
    """smc's pitch loop has its phase crossover at pi/dt, where L(-1) is real and negative: its
    gain margin is 1/|L(-1)| (python-control's frequency response at z = -1), 1e-6 relative."""
    from twinrotor.analysis import loop_model, loop_transfer

    L = loop_transfer(loop_model(Config(), "smc", 0.0), "pitch")
    g = 1.0 / abs(complex(np.asarray(L(-1.0)).ravel()[0]))
    assert _report(())["pitch"]["gain_margin_db"] == pytest.approx(20 * math.log10(g), rel=1e-6)


def test_super_twisting_margins_refused_in_one_line(capsys):
    """`margins --controller smc --set smc.kind=super-twisting` exits 2 with one line naming
    smc.kind and why (no derivative of |sigma|^(1/2) at sigma = 0), no traceback; bad values of
    smc's parameters are refused naming the key and the valid range."""
    from twinrotor.cli import main

    assert main(["margins", "--controller", "smc", "--quick", "--set",
                 "smc.kind=super-twisting"]) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "smc.kind = super-twisting" in lines[0], err
    assert "no derivative" in lines[0] and "Traceback" not in err
    with pytest.raises(TwinrotorInputError, match=r"smc.phi_pitch = 0.0: must be in \(0, 10000\] \(rad/s\)"):
        Config().with_overrides({"smc.phi_pitch": 0.0})
    with pytest.raises(TwinrotorInputError, match="smc.kind = 'twisting': valid values are "
                                                  "boundary, super-twisting"):
        Config().with_overrides({"smc.kind": "twisting"})


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
@pytest.mark.parametrize("kind", ["boundary", "super-twisting"])
def test_exported_smc_reproduces_the_step_metrics(tmp_path, kind):
    """The exported smc (both switching terms) compiles under -std=c99 -pedantic -Wall -Wextra
    -Werror and refers to no allocator; driven by the independent C plant of test_export
    (20 deg steps, pulse disturbance, 6 s) its step metrics, computed here from the C loop's
    angles (tests/reference.py), equal simulate's within 1 % (settling time, IAE; overshoot
    within 0.01 percentage points)."""
    from reference import step_metrics
    from test_export import _run_c

    cfg = Config().with_overrides({"smc.kind": kind, "disturbance.kind": "pulse",
                                   "sim.duration": 6.0, "disturbance.pulse_delay": 3.0})
    res = simulate("smc", cfg)
    _, lg, d = _run_c(tmp_path, "smc", cfg, res, log=True)
    src = d / "twinrotor_ctrl.c"
    subprocess.run(["cc", "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-c", str(src),
                    "-o", str(d / "ctrl.o")], check=True)
    text = src.read_text()
    assert not any(f"{name}(" in text for name in ("malloc", "calloc", "realloc", "free"))
    t = res.t
    for i, ax in enumerate(("pitch", "yaw")):
        m = step_metrics(t, lg[:, i], lg[0, 2 + i], 0.0)
        ts, ov, iae = (res.metrics[f"{ax}_{k}"] for k in ("settling_time", "overshoot", "iae"))
        assert abs(m["settling_time"] - ts) <= 0.01 * ts, (ax, m, ts)
        assert abs(m["iae"] - iae) <= 0.01 * iae, (ax, m, iae)
        assert abs(m["overshoot"] - ov) <= 0.01, (ax, m, ov)
        print(kind, ax, "C", m["settling_time"], m["overshoot"], m["iae"], "simulate", ts, ov, iae)


def test_smc_in_the_cli_choices_and_params(capsys):
    """smc is a --controller choice (simulate --json runs it) and --list-params lists its
    parameters."""
    from twinrotor.cli import main

    assert main(["simulate", "--list-params"]) == 0
    listed = capsys.readouterr().out
    for key in ("smc.kind", "smc.lambda_pitch", "smc.k_yaw", "smc.phi_pitch", "smc.k1_pitch",
                "smc.k2_yaw"):
        assert key in listed, key
    assert main(["simulate", "--controller", "smc", "--set", "sim.duration=2", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["run"]["diverged"] is False

def test_super_twisting_lanes_against_the_vm():
    """smc.kind = super-twisting (sign, sqrt and fabs in the step), three disturbances, 0.3 s:
    the exact lanes equal the CasADi VM bit for bit; the default lanes (libmvec's sin and cos)
    within 1e-6, not 1e-12: sign(sigma) switches at sigma ~ 0, where the last bits of the vector
    trigonometry decide the switching (measured 1.8e-7)."""
    from twinrotor.closed_loop import closed_loop
    from twinrotor.codegen.loop import compiled_loop

    cfgs = [Config().with_overrides({"smc.kind": "super-twisting", "disturbance.kind": k,
                                     "sim.duration": 0.3}) for k in ("pulse", "random", "sine")]
    cl = closed_loop("smc", cfgs[0])
    P = np.array([cl.vector(c) for c in cfgs])
    vm = [np.asarray(cl.run(p)[0]).ravel() for p in P]
    exact, fast = compiled_loop(cl, "c-exact").run(P, 2), compiled_loop(cl).run(P, 2)
    for j in range(len(P)):
        np.testing.assert_array_equal(exact[j], vm[j])
        np.testing.assert_allclose(fast[j], vm[j], rtol=0, atol=1e-6)
