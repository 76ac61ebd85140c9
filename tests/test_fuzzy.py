"""Tests of twinrotor.controllers.fuzzy: the skfuzzy definitions and their CasADi lookup tables."""

import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest

from twinrotor.controllers import fuzzy as fz
from twinrotor.errors import TwinrotorInputError

N_RANDOM = 400


def _cut_triangle_centroid(a, b, c, lo, hi):
    """Centroid of the triangle trimf [a, b, c] restricted to [lo, hi], from its geometry.

    Integrates the rising line (x - a) / (b - a) over [max(a, lo), b] and the falling line
    (c - x) / (c - b) over [b, min(c, hi)] in closed form; independent of skfuzzy and of the module.
    """
    area = moment = 0.0
    if b > a:
        x0 = max(a, lo)
        area += ((b - a) ** 2 - (x0 - a) ** 2) / (2 * (b - a))
        moment += ((b ** 3 - x0 ** 3) / 3 - a * (b ** 2 - x0 ** 2) / 2) / (b - a)
    if c > b:
        x1 = min(c, hi)
        area += ((c - b) ** 2 - (c - x1) ** 2) / (2 * (c - b))
        moment += (c * (x1 ** 2 - b ** 2) / 2 - (x1 ** 3 - b ** 3) / 3) / (c - b)
    return moment / area


def _level_centroids(spec):
    return {lv: _cut_triangle_centroid(*tri, spec.lo, spec.hi)
            for lv, tri in zip(spec.levels, spec.triangles)}


def _call(f, *args):
    """Evaluate a CasADi Function column-wise at numpy points; returns (n_out, n_points)."""
    n = np.broadcast(*args).size
    cols = [np.broadcast_to(np.asarray(a, float), (n,)).reshape(1, n) for a in args]
    res = f.map(n)(*cols)
    res = res if isinstance(res, (list, tuple)) else [res]
    return np.vstack([np.asarray(r).reshape(1, n) for r in res])


def test_centroid_references():
    """The geometric centroids used below are the textbook values, exactly (to 1e-15)."""
    fl = _level_centroids(fz.FL_VARIABLES[2])
    assert fl == pytest.approx({"S": 1 / 6, "M": 1 / 2, "L": 5 / 6}, abs=1e-15)
    sb = _level_centroids(fz.ST_VARIABLES[2])
    assert sb == pytest.approx({"S": 1 / 3, "B": 2 / 3}, abs=1e-15)
    rho = _level_centroids(fz.ST_VARIABLES[4])
    # VS = [1, 2, 3] cut at 1.5: area 3/8 + 1/2 = 7/8, moment 2/3 + 7/6 = 11/6 -> 44/21;
    # VL = [5, 6, 7] cut at 6.5 is its mirror image about 4.
    assert rho == pytest.approx({"VS": 44 / 21, "S": 3.0, "M": 4.0, "L": 5.0, "VL": 8 - 44 / 21},
                                abs=1e-14)


def test_fl_table_vs_direct_inference_off_grid():
    """FL table vs direct skfuzzy inference at 400 seeded random points of [0, 1]^2.

    Property: bilinear interpolation on the 41 x 41 grid stays close to the fuzzy system.
    Measured max |error|: 0.0038 on this sample, 0.0122 over 40000 points; tolerance 0.025.
    """
    rng = np.random.default_rng(1)
    e, y = rng.uniform(0.0, 1.0, (2, N_RANDOM))
    err = np.abs(_call(fz.fl_in_table(), e, y)[0] - fz.fl_in_infer(e, y))
    assert err.max() < 0.025


@pytest.mark.parametrize("kd_rules", ["paper", "zhao"])
def test_st_table_vs_direct_inference_off_grid(kd_rules):
    """ST table vs direct skfuzzy inference at 400 seeded random points of [-1, 1]^2.

    Property: bilinear interpolation on the 41 x 41 grid stays close to the fuzzy system.
    Measured max |error| on this sample: 0.0082 for kp_n and kd_n, 0.026 for rho; over 20000
    points: 0.0122 for kp_n and kd_n, 0.062 for rho (range [2.095, 5]). Tolerances 0.025 for
    kp_n, kd_n and 0.125 for rho.
    """
    rng = np.random.default_rng(2)
    e, de = rng.uniform(-1.0, 1.0, (2, N_RANDOM))
    err = np.abs(_call(fz.st_gain_table(kd_rules=kd_rules), e, de)
                 - fz.st_gain_infer(e, de, kd_rules)).max(axis=1)
    assert err[0] < 0.025 and err[1] < 0.025
    assert err[2] < 0.125


@pytest.mark.parametrize("system", [fz.INEstimatorFuzzy(), fz.GainScheduleFuzzy("paper"),
                                    fz.GainScheduleFuzzy("zhao")],
                         ids=["fl", "st-paper", "st-zhao"])
def test_grid_nodes_equal_direct_inference(system):
    """Table values at the nodes of a 9 x 9 grid equal direct skfuzzy inference to 1e-12.

    Property: the vectorised table builder reproduces skfuzzy's ControlSystemSimulation (measured
    agreement ~1e-15 for n, kp_n, kd_n and ~3e-14 for rho on the 41 x 41 grid), and the CasADi
    table returns the node values.
    """
    (g0, g1), values = system.grid_values(9)
    a, b = np.meshgrid(g0, g1, indexing="ij")
    direct = system.infer(a, b).reshape(values.shape)
    np.testing.assert_allclose(values, direct, rtol=0, atol=1e-12)
    table = _call(system.table(9), a.ravel(), b.ravel()).reshape(values.shape)
    np.testing.assert_allclose(table, values, rtol=0, atol=1e-12)


def test_fl_rules_at_level_peaks():
    """FL at the 9 peak combinations gives the centroid of the Table 1 level, to 1e-12.

    At a peak pair exactly one rule fires (strength 1), so n is the centroid of that level's
    triangle: e.g. (0, 0) -> L = 5/6, (1, 1) -> S = 1/6, (0, 1) -> M = 1/2. Checked for the table
    and for direct inference; the reference centroids come from the triangle geometry.
    """
    cen = _level_centroids(fz.FL_VARIABLES[2])
    peaks = fz.FL_VARIABLES[0].peaks
    e = np.array([peaks[a] for a in fz.LEVELS_3 for _ in fz.LEVELS_3])
    y = np.array([peaks[b] for _ in fz.LEVELS_3 for b in fz.LEVELS_3])
    expect = np.array([cen[fz.FL_RULES[i][j]] for i in range(3) for j in range(3)])
    np.testing.assert_allclose(_call(fz.fl_in_table(), e, y)[0], expect, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fz.fl_in_infer(e, y), expect, rtol=0, atol=1e-12)
    f = fz.fl_in_table()
    assert float(f(0, 0)) == pytest.approx(5 / 6, abs=1e-12)
    assert float(f(1, 1)) == pytest.approx(1 / 6, abs=1e-12)


@pytest.mark.parametrize("kd_rules", ["paper", "zhao"])
def test_st_rules_at_level_peaks(kd_rules):
    """ST at the 25 peak combinations gives the centroids of the rule-table levels, to 1e-12.

    kp_n and kd_n: S -> 1/3, B -> 2/3; rho: VS -> 44/21 (VS cut at 1.5), S -> 3, M -> 4, L -> 5.
    E.g. the centre (0, 0) is row M, column M: kp_n = kd_n = 2/3 (B) and rho = 3 (alpha 3 -> S).
    Checked for the table and for direct inference; references from the triangle geometry.
    """
    sb = _level_centroids(fz.ST_VARIABLES[2])
    rho = _level_centroids(fz.ST_VARIABLES[4])
    kd_table = fz.KD_RULE_SETS[kd_rules]
    peaks = fz.ST_VARIABLES[0].peaks
    idx = [(i, j) for i in range(5) for j in range(5)]
    e = np.array([peaks[fz.LEVELS_5[i]] for i, _ in idx])
    de = np.array([peaks[fz.LEVELS_5[j]] for _, j in idx])
    expect = np.array([[sb[fz.ST_KP_RULES[i][j]] for i, j in idx],
                       [sb[kd_table[i][j]] for i, j in idx],
                       [rho[fz.ST_RHO_RULES[i][j]] for i, j in idx]])
    f = fz.st_gain_table(kd_rules=kd_rules)
    np.testing.assert_allclose(_call(f, e, de), expect, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fz.st_gain_infer(e, de, kd_rules), expect, rtol=0, atol=1e-12)
    centre = [float(v) for v in f(0, 0)]
    assert centre == pytest.approx([2 / 3, 2 / 3, 3.0], abs=1e-12)


# Zhao, Tomizuka and Isaka (1993), Table I, K'_p (rows e, columns de/dt: NB NM NS ZO PS PM PB)
_ZHAO_KP_7 = ("B B B B B B B", "S B B B B B S", "S S B B B S S", "S S S B S S S",
              "S S B B B S S", "S B B B B B S", "B B B B B B B")
# the paper's Table 2 (Kd), rows e VS..VL, columns de/dt VS..VL, as printed
_PAPER_TABLE_2 = ("B B B B B", "S B B B S", "S S B S S", "S B B B S", "B B B B B")


def test_rule_tables_as_documented():
    """The rule constants equal the tables typed from their sources: the paper's Table 2 (Kd),
    Zhao's 7-level K'_p reduced to NB, NM, ZO, PM, PB (exact); and Table 2 has the cells of
    Zhao's K'_p, not of his K'_d."""
    rows = lambda t: [" ".join(r) for r in t]  # noqa: E731
    keep = (0, 1, 3, 5, 6)
    zhao_kp = [" ".join(_ZHAO_KP_7[i].split()[j] for j in keep) for i in keep]
    assert rows(fz.ST_KP_RULES) == zhao_kp
    assert rows(fz.ST_KD_RULES_PAPER) == list(_PAPER_TABLE_2)
    assert list(_PAPER_TABLE_2) == zhao_kp
    assert rows(fz.ST_KD_RULES_PAPER) != rows(fz.ST_KD_RULES_ZHAO)
    assert rows(fz.FL_RULES) == ["L L M", "L M M", "M M S"]
    assert rows(fz.ST_KP_RULES) == ["B B B B B", "S B B B S", "S S B S S", "S B B B S",
                                    "B B B B B"]
    assert rows(fz.ST_KD_RULES_ZHAO) == ["S S S S S", "B B S B B", "B B B B B", "B B S B B",
                                         "S S S S S"]
    assert rows(fz.ST_RHO_RULES) == ["VS VS VS VS VS", "S S VS S S", "L M S M L", "S S VS S S",
                                     "VS VS VS VS VS"]
    both_b = [(i, j) for i in range(5) for j in range(5)
              if fz.ST_KP_RULES[i][j] == fz.ST_KD_RULES_ZHAO[i][j]]
    assert both_b == [(1, 1), (1, 3), (2, 2), (3, 1), (3, 3)]


def test_inputs_outside_universe_are_clamped():
    """Inputs beyond the universe give exactly (==) the value at the universe bound.

    FL: e_n = 5 equals e_n = 1 and y_n = -3 equals y_n = 0; ST: e_n = 5 equals 1 and de_n = -7
    equals -1; for the tables and for direct inference.
    """
    y = np.linspace(0.0, 1.0, 13)
    fl = fz.fl_in_table()
    assert np.array_equal(_call(fl, 5.0, y), _call(fl, 1.0, y))
    assert np.array_equal(_call(fl, y, -3.0), _call(fl, y, 0.0))
    assert np.array_equal(fz.fl_in_infer(5.0, y), fz.fl_in_infer(1.0, y))
    d = np.linspace(-1.0, 1.0, 13)
    st = fz.st_gain_table()
    assert np.array_equal(_call(st, 5.0, d), _call(st, 1.0, d))
    assert np.array_equal(_call(st, d, -7.0), _call(st, d, -1.0))
    assert np.array_equal(fz.st_gain_infer(5.0, d), fz.st_gain_infer(1.0, d))


@pytest.mark.filterwarnings("ignore:Passing more than 2 positional arguments:DeprecationWarning")
def test_placeholder_rule_changes_nothing():
    """The weight-0 rule e_n M -> rho VL leaves every output unchanged (to 1e-12).

    Compared with skfuzzy's scalar path on the ST system without the placeholder, at 6 seeded
    random points, both kd_rules.
    """
    from skfuzzy.control import ControlSystemSimulation

    rng = np.random.default_rng(3)
    pts = rng.uniform(-1.0, 1.0, (6, 2))
    for kd_rules in ("paper", "zhao"):
        bare = fz.GainScheduleFuzzy(kd_rules).control_system(placeholder=False)
        direct = fz.st_gain_infer(pts[:, 0], pts[:, 1], kd_rules)
        for k, (e, de) in enumerate(pts):
            sim = ControlSystemSimulation(bare)
            sim.input["e_n"] = float(e)
            sim.input["de_n"] = float(de)
            sim.compute()
            got = [sim.output[name] for name in ("kp_n", "kd_n", "rho")]
            np.testing.assert_allclose(got, direct[:, k], rtol=0, atol=1e-12)


def test_functions_signature_and_cache():
    """Names, input/output order and lru_cache identity of the table Functions (exact)."""
    fl, st = fz.fl_in_table(), fz.st_gain_table()
    assert (fl.name(), fl.name_in(), fl.name_out()) == ("fl_in_table", ["e_n", "y_n"], ["n"])
    assert (st.name(), st.name_in(), st.name_out()) == ("st_gain_table", ["e_n", "de_n"],
                                                        ["kp_n", "kd_n", "rho"])
    assert fl.is_a("SXFunction") and st.is_a("SXFunction")
    assert fz.fl_in_table(41) is fl and fz.st_gain_table(41, "paper") is st
    assert fz.st_gain_table(41, "zhao") is not st
    assert fz.fl_in_infer(0.3, 0.4).shape == ()
    assert fz.st_gain_infer(np.zeros((2, 3)), 0.1).shape == (3, 2, 3)


def test_invalid_options_refused():
    """Bad kd_rules, grid size or non-finite inference input raise TwinrotorInputError."""
    with pytest.raises(TwinrotorInputError, match="kd_rules"):
        fz.st_gain_table(kd_rules="tuned")
    with pytest.raises(TwinrotorInputError, match="kd_rules"):
        fz.GainScheduleFuzzy("Paper")
    with pytest.raises(TwinrotorInputError, match="n_grid"):
        fz.fl_in_table(1)
    with pytest.raises(TwinrotorInputError, match="n_grid"):
        fz.st_gain_table(40.0)
    with pytest.raises(TwinrotorInputError, match="finite"):
        fz.fl_in_infer(np.nan, 0.2)


def test_sx_call_and_generated_c(tmp_path):
    """Tables called with SX symbols, code-generated, compiled and loaded match to 1e-14.

    Embeds both tables in one SX Function (as the closed loop does), generates C with
    ca.CodeGenerator into tmp_path and, when a C compiler exists, compiles it and compares
    ca.external against the in-memory Functions at 200 seeded points, half outside the universes.
    """
    fl, st = fz.fl_in_table(), fz.st_gain_table()
    x = ca.SX.sym("x", 2)
    kp, kd, rho = st(x[0], x[1])
    n = fl(ca.fabs(x[0]), ca.fabs(x[1]))
    embed = ca.Function("fuzzy_embed", [x], [ca.vertcat(n, kp, kd, rho, kp ** 2 / (rho * kd))])
    assert embed.is_a("SXFunction")
    jac = ca.Function("fuzzy_embed_jac", [x], [ca.jacobian(embed(x), x)])

    cg = ca.CodeGenerator("fuzzy_tables.c", {"with_header": True})
    for f in (fl, st, embed, jac):
        cg.add(f)
    cg.generate(str(tmp_path) + "/")
    src = tmp_path / "fuzzy_tables.c"
    assert src.exists() and "casadi_interpn" in src.read_text()

    cc = shutil.which("cc")
    if cc is None:
        pytest.skip("no C compiler: C generated, not compiled")
    lib = tmp_path / "fuzzy_tables.so"
    subprocess.run([cc, "-O2", "-shared", "-fPIC", "-o", str(lib), str(src), "-lm"], check=True,
                   capture_output=True)
    rng = np.random.default_rng(4)
    pts = rng.uniform(-2.0, 2.0, (2, 200))
    for f in (fl, st, embed, jac):
        ext = ca.external(f.name(), str(lib))
        for k in range(pts.shape[1]):
            args = (pts[:, k],) if f in (embed, jac) else tuple(pts[:, k])
            want, got = f(*args), ext(*args)
            want = want if isinstance(want, (list, tuple)) else [want]
            got = got if isinstance(got, (list, tuple)) else [got]
            for w, g in zip(want, got):
                np.testing.assert_allclose(np.asarray(g), np.asarray(w), rtol=0, atol=1e-14)
