"""The derived helicopter model against independent references.

References: equations (7)-(8) of the paper typed by hand here, the mechanical energy, the hover
trim solved by hand, a fine-step solution for the convergence order, and a compiled copy of the
generated C.
"""

import math
import shutil
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from twinrotor.model import PARAM_NAMES, Plant, derive_dynamics, energy, manipulator_terms, rk4_step
from twinrotor.model.plant import hover_voltages

from reference import typed_eqs_7_8  # the paper's eqs (7)-(8), typed independently

ROOT = Path(__file__).resolve().parents[1]


def _random_plant(rng):
    base = Plant()
    return base.replace(**{n: getattr(base, n) * rng.uniform(0.5, 1.5)
                           for n in ("K_pp", "K_yy", "D_p", "D_y", "m_h", "l_cm", "J_p", "J_y")})


def test_ode_matches_typed_equations_random_points():
    """heli_ode == eqs (7)-(8) at 300 random states, inputs, disturbances and plants, to 1e-12 (relative to 1 + |xdot|)."""
    f = derive_dynamics()
    rng = np.random.default_rng(1)
    worst = 0.0
    for _ in range(300):
        P = _random_plant(rng)
        x = np.array([rng.uniform(-math.pi, math.pi), rng.uniform(-10, 10),
                      rng.uniform(-5, 5), rng.uniform(-5, 5)])
        u = rng.uniform(-24, 24, 2)
        d = rng.uniform(-2, 2, 2)
        got = np.array(f(x, u, d, P.vector())).ravel()
        ref = typed_eqs_7_8(x, u, d, P)
        worst = max(worst, float(np.max(np.abs(got - ref) / (1 + np.abs(ref)))))
    assert worst < 1e-12, worst


@pytest.mark.parametrize("theta", [0.0, math.pi / 2, -math.pi / 2, math.radians(40.5)])
@pytest.mark.parametrize("rates", [(0.0, 0.0), (0.7, -1.3)])
def test_ode_matches_typed_equations_special_points(theta, rates):
    """heli_ode == eqs (7)-(8) at theta = 0, +/-pi/2, the pitch limit, with and without rates, to 1e-12."""
    P = Plant()
    x = np.array([theta, 0.4, *rates])
    u, d = np.array([10.0, -3.0]), np.array([0.2, -0.1])
    got = np.array(derive_dynamics()(x, u, d, P.vector())).ravel()
    np.testing.assert_allclose(got, typed_eqs_7_8(x, u, d, P), rtol=0, atol=1e-12)


def test_mass_matrix_symmetric_positive_definite():
    """M(q) is symmetric (to 1e-15 relative) and positive definite over the pitch range."""
    P = Plant()
    terms = manipulator_terms()
    for th in np.linspace(-P.theta_max, P.theta_max, 81):
        M = np.array(terms([th, 0.3, 0.5, -0.2], P.vector())[0])
        assert abs(M[0, 1] - M[1, 0]) <= 1e-15 * np.max(np.abs(M))
        assert np.min(np.linalg.eigvalsh(0.5 * (M + M.T))) > 0
        # and M is the one the typed equations imply
        np.testing.assert_allclose(np.diag(M), P.inertia(th), rtol=1e-14)


def test_energy_conserved_without_damping():
    """With damping, inputs and disturbances zero, heli_step conserves energy: drift over 10 s at h = 1 ms < 1e-8 (relative)."""
    p = Plant().vector()
    p[PARAM_NAMES.index("D_p")] = 0.0
    p[PARAM_NAMES.index("D_y")] = 0.0
    step = rk4_step().mapaccum(10_000)
    x0 = np.array([0.3, 0.0, 1.0, 2.0])
    xs = np.array(step(x0, np.zeros(2), np.zeros(2), p, 1e-3))
    e = energy()
    e0 = float(e(x0, p)[2])
    drift = max(abs(float(e(xs[:, k], p)[2]) - e0) for k in range(0, 10_000, 97))
    drift = max(drift, abs(float(e(xs[:, -1], p)[2]) - e0))
    scale = abs(float(energy()(x0, p)[0])) + abs(e0)
    assert drift / scale < 1e-8, drift / scale
    # the motion is not trivial: pitch swings through a large angle
    assert np.ptp(xs[0]) > 0.5


def test_hover_trim():
    """At theta = 0 the hover voltages solve K u = [m g l_cm, 0] (about 12.5 V, -3.8 V) and give zero acceleration (1e-12)."""
    P = Plant()
    u = hover_voltages(P, 0.0)
    # the 2x2 system solved by hand (Cramer), independent of numpy.linalg
    det = P.K_pp * P.K_yy - P.K_py * P.K_yp
    mgl = P.m_h * P.g * P.l_cm
    ref = np.array([mgl * P.K_yy / det, -mgl * P.K_yp / det])
    np.testing.assert_allclose(u, ref, rtol=1e-14)
    assert abs(u[0] - 12.5) < 0.1 and abs(u[1] + 3.8) < 0.05
    xdot = np.array(derive_dynamics()([0, 0, 0, 0], u, [0, 0], P.vector())).ravel()
    assert np.max(np.abs(xdot)) < 1e-12


def test_rk4_convergence_order():
    """The measured convergence order of heli_step against a fine-step solution is at least 3.9."""
    P = Plant()
    step = rk4_step()
    x0 = np.array([0.2, 0.0, 0.5, 1.5])
    u, d = np.array([14.0, 2.0]), np.array([0.1, -0.05])
    T = 1.0

    def run(n):
        F = step.mapaccum(n)
        return np.array(F(x0, u, d, P.vector(), T / n))[:, -1]

    ref = run(8192)
    errs = [np.max(np.abs(run(n) - ref)) for n in (32, 64, 128)]
    orders = [math.log2(errs[i] / errs[i + 1]) for i in range(2)]
    assert min(orders) >= 3.9, orders


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
def test_generated_c_round_trip(tmp_path):
    """The committed generated C of heli_ode and heli_step, compiled here and loaded back, agrees with the CasADi Functions to 1e-14."""
    from twinrotor.codegen.build import CFLAGS

    src = ROOT / "generated" / "heli_model.c"
    lib = tmp_path / "libheli.so"
    subprocess.run(["cc", *CFLAGS, "-Werror", "-Wall", "-Wno-unused-parameter", "-o", str(lib),
                    str(src), "-lm"], check=True)
    ode_c = ca.external("heli_ode", str(lib))
    step_c = ca.external("heli_step", str(lib))
    rng = np.random.default_rng(2)
    p = Plant().vector()
    for _ in range(100):
        x = rng.uniform(-2, 2, 4)
        u, d = rng.uniform(-24, 24, 2), rng.uniform(-1, 1, 2)
        a = np.array(ode_c(x, u, d, p)).ravel()
        b = np.array(derive_dynamics()(x, u, d, p)).ravel()
        np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-14)
        a = np.array(step_c(x, u, d, p, 1e-3)).ravel()
        b = np.array(rk4_step()(x, u, d, p, 1e-3)).ravel()
        np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-14)


def test_derive_model_check_passes_on_committed_files():
    """`derive-model --check` exits 0 on the committed generated/ and 1 on a stale copy."""
    proc = subprocess.run([sys.executable, "-m", "twinrotor", "derive-model", "--check"],
                          cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


def test_derive_model_check_detects_stale(tmp_path):
    """A modified generated file makes `derive-model --check` exit 1; rewriting fixes it."""
    out = tmp_path / "gen"
    run = lambda *a: subprocess.run([sys.executable, "-m", "twinrotor", "derive-model",
                                     "--out", str(out), *a], capture_output=True, text=True)
    assert run().returncode == 0
    assert run("--check").returncode == 0
    (out / "heli_model.c").write_text((out / "heli_model.c").read_text() + "\n/* edit */\n")
    proc = run("--check")
    assert proc.returncode == 1 and "heli_model.c" in proc.stderr


def test_yaw_is_cyclic():
    """dL/dpsi = 0 at random states (1e-15 absolute): evaluating the derived terms at psi = 0 is exact."""
    from twinrotor.model.derive import symbols

    x, u, d, p, P = symbols()
    ke, pe, _ = energy()(x, p)
    dl = ca.Function("dl", [x, p], [ca.gradient(ke - pe, x[1])])
    rng = np.random.default_rng(5)
    for _ in range(100):
        xv = rng.uniform(-3, 3, 4)
        assert abs(float(dl(xv, Plant().vector()))) < 1e-15
    # and the terms do not change with psi
    t = manipulator_terms()
    a = [np.array(v) for v in t([0.3, 0.0, 0.4, -0.7], Plant().vector())]
    b = [np.array(v) for v in t([0.3, 2.1, 0.4, -0.7], Plant().vector())]
    for va, vb in zip(a, b):
        np.testing.assert_array_equal(va, vb)


def test_simplified_equals_ad_form():
    """The SymPy-simplified dynamics equal the raw AD-derived ones at 300 random points (1e-13 relative to 1 + |xdot|)."""
    fs, fr = derive_dynamics(), derive_dynamics(simplify=False)
    assert fs.n_instructions() < fr.n_instructions()
    rng = np.random.default_rng(11)
    for _ in range(300):
        P = _random_plant(rng)
        x = rng.uniform(-4, 4, 4)
        u, d = rng.uniform(-24, 24, 2), rng.uniform(-2, 2, 2)
        a = np.array(fs(x, u, d, P.vector())).ravel()
        b = np.array(fr(x, u, d, P.vector())).ravel()
        assert np.max(np.abs(a - b) / (1 + np.abs(b))) < 1e-13


def test_shipped_simplification_is_the_models():
    """The package ships the simplification of the model it derives (a first run needs no
    SymPy): the file for the current expressions exists, is what `simplified` returns, and equals
    the raw AD-derived terms at 200 random points (1e-13 relative to 1 + |value|). After a change
    of the model: `simplify.write_shipped([manipulator_terms(False)])`."""
    import numpy as np

    from twinrotor.model import simplify
    from twinrotor.model.derive import manipulator_terms

    raw = manipulator_terms(False)
    outs = raw.call([raw.sx_in(i) for i in range(raw.n_in())])
    path = simplify._shipped_path(raw, "|".join(str(o) for o in outs))
    assert path.is_file(), "stale: run simplify.write_shipped([derive.manipulator_terms(False)])"
    shipped = simplify.algorithm_from_data(__import__("json").loads(path.read_text()))
    g = simplify.simplified(raw)
    rng = np.random.default_rng(1)
    for _ in range(200):
        args = [rng.uniform(-2, 2, raw.size_in(i)) for i in range(raw.n_in())]
        for a, b, c in zip(raw.call(args), shipped.call(args), g.call(args)):
            a, b, c = (np.array(v) for v in (a, b, c))
            np.testing.assert_array_equal(b, c)
            assert np.all(np.abs(a - b) <= 1e-13 * (1 + np.abs(a)))
