"""The two fuzzy systems of the paper, defined once with scikit-fuzzy, run as CasADi lookup tables.

Abdelmaksoud, Mailah and Abdallah (2021) use fuzzy logic twice. Each system is defined here once,
with ``skfuzzy.control`` (:class:`~skfuzzy.control.Antecedent`,
:class:`~skfuzzy.control.Consequent`, triangles from :func:`skfuzzy.trimf`,
:class:`~skfuzzy.control.Rule`, :class:`~skfuzzy.control.ControlSystem`), and compiled into a
table on a uniform grid that the symbolic closed loop calls as a CasADi ``interpolant(...,
'linear', ...)``. Everything is in normalised units, so this module knows nothing of the plant or
the gains: callers scale the inputs, clamp or not (the tables clamp anyway), and map the outputs.

Systems
-------
:class:`INEstimatorFuzzy` (the paper's PID-AFC-FL, Table 1)
    Inputs ``e_n = |error| / e_scale`` and ``y_n = |response| / y_scale`` on ``[0, 1]``, output
    ``n`` on ``[0, 1]``, each with levels S, M, L (triangles ``[0, 0, .5]``, ``[0, .5, 1]``,
    ``[.5, 1, 1]``). The caller maps the estimated inertia ``IN = IN_min + n (IN_max - IN_min)``.
    Rules :data:`FL_RULES` (rows ``e_n``, columns ``y_n``)::

              y S  y M  y L
        e S    L    L    M
        e M    L    M    M
        e L    M    M    S

:class:`GainScheduleFuzzy` (the paper's ST-PID-AFC, after Zhao, Tomizuka and Isaka 1993)
    After "Fuzzy gain scheduling of PID controllers", IEEE Trans. SMC 23(5), 1392-1398.
    Inputs ``e_n = error / e_scale`` and ``de_n = (d error / dt) / de_scale`` on ``[-1, 1]`` with
    levels VS, S, M, L, VL (triangles peaking at -1, -0.5, 0, 0.5, 1, half-width 0.5, shoulders at
    the ends). Outputs, in this order: ``kp_n`` and ``kd_n`` on ``[0, 1]`` with levels S
    (``[0, 0, 1]``) and B (``[0, 1, 1]``), and ``rho`` on ``[1.5, 6.5]`` with levels VS..VL
    (triangles ``[p - 1, p, p + 1]`` for p = 2..6, cut by the universe). Zhao's scheduling then
    reads ``Kp = Kp_min + kp_n (Kp_max - Kp_min)``, the same for Kd, and ``Ki = Kp**2 / (rho Kd)``.

    Zhao et al. use seven levels (NB, NM, NS, ZO, PS, PM, PB); the paper uses five, and the tables
    here are Zhao's reduced to five by keeping NB, NM, ZO, PM, PB as VS, S, M, L, VL.

    * ``kp_n``: Zhao's K'_p table reduced (:data:`ST_KP_RULES`).
    * ``kd_n``: the paper's Table 2, which the paper gives for Kd (:data:`ST_KD_RULES_PAPER`,
      ``kd_rules="paper"``, the default). **It is identical to Zhao's K'_p table**, not to
      Zhao's K'_d table. Zhao's own K'_d table reduced the same way (:data:`ST_KD_RULES_ZHAO`,
      ``kd_rules="zhao"``) is the complement of it (B and S swapped) in 20 of the 25 cells: the
      outer rows (e VS and VL) are all B in Table 2 and all S in Zhao's K'_d, while the five cells
      (S, S), (S, L), (M, M), (L, S), (L, L) are B in both. Hence the ``kd_rules`` option.
    * ``rho``: Zhao's alpha table (values 2..5) reduced (:data:`ST_RHO_RULES`), with
      2 -> VS, 3 -> S, 4 -> M, 5 -> L. The level VL (peak 6) is defined, to keep the five-level
      layout of the paper, but **no rule concludes it**. Because VS is cut at 1.5, a fully fired VS
      alone defuzzifies to 44/21 = 2.095 (not 2), so ``rho`` ranges over ``[2.095, 5]``.

      scikit-fuzzy 0.5.0's array path (``ControlSystemSimulation`` with numpy inputs) fails with
      ``TypeError: 'NoneType' object is not subscriptable`` on a consequent level that no rule
      reaches, so the ST system carries one placeholder rule ``e_n M -> rho VL`` of weight 0. It
      contributes nothing: its activation is ``firing * 0 = 0`` and ``min(0, mf) = 0`` adds nothing
      to the max aggregate (the test suite checks this against the scalar path without it).

Inference
---------
Mamdani, the skfuzzy defaults made explicit: ``fmin`` for AND, min (clipping) implication,
``fmax`` aggregation, centroid defuzzification. Each universe is sampled every 0.01 (see
:class:`VariableSpec`); skfuzzy adds each level's cut points to the output universe and takes the
exact centroid of the resulting polyline.

:meth:`INEstimatorFuzzy.infer` and :meth:`GainScheduleFuzzy.infer` (and :func:`fl_in_infer`,
:func:`st_gain_infer`) run ``skfuzzy.control.ControlSystemSimulation`` on numpy arrays: this is
the reference. skfuzzy vectorises fuzzification and rule firing but defuzzifies one point at a
time in Python (``np.nditer`` with a Python loop over the universe): about 1.5 s for the two
41 x 41 grids. The tables are therefore built by :func:`_mamdani`, a vectorised evaluation of
the same skfuzzy objects (universes, membership arrays, rules, weights, ``and_func``/``or_func``,
``accumulation_method``) that repeats skfuzzy's defuzzification step for step; on the grid
nodes it agrees with the reference to rounding (about 1e-15; 3e-14 for ``rho``), which the tests
check. Building both tables takes about 0.3 s, plus about 0.7 s for the first import of
``skfuzzy.control`` (networkx), done lazily on first use.

Parts
-----
:class:`FuzzyInertia` (the IN estimator of PID-AFC-FL, group ``fl``) and :class:`FuzzyGains` (the
gain scheduler of ST-PID-AFC, group ``st``) use the tables inside a scheme
(:mod:`twinrotor.controllers.base`). FL: |e| and |y| are normalised by ``fl.e_scale`` and
``fl.y_scale`` and clamped to [0, 1]; the output n maps to IN = J (in_min + n (in_max - in_min)),
J the model's effective inertia. ST: e and de/dt are normalised by ``st.e_scale`` and
``st.de_scale`` and clamped to [-1, 1]; kp_n, kd_n map to Kp = Kp4 (kp_min + kp_n (kp_max -
kp_min)), Kd likewise, with Kp4, Kd4 the Table 4 gains and the ranges per axis
(``st.kp_max_pitch``, ...); Ki = Kp^2 / (rho Kd) (eq. 27). The grids
and the Kd rule set are build options (they shape the generated code).

Tables
------
:func:`fl_in_table` returns the CasADi Function ``fl_in_table(e_n, y_n) -> n`` and
:func:`st_gain_table` returns ``st_gain_table(e_n, de_n) -> (kp_n, kd_n, rho)``. Each is an
``SXFunction``: its inputs are clamped to the grid with ``ca.fmin``/``ca.fmax`` (a CasADi linear
interpolant extrapolates outside its grid) and fed to one ``interpolant('...', 'linear', grid,
values)`` (for ST one interpolant with three stacked outputs, so one cell search serves all
three; ``lookup_mode`` ``'exact'``, the O(1) lookup for a uniform grid). In CasADi 3.8 a plain
linear interpolant can be called with SX: it becomes one SX call node, which ``generate()`` emits
as one ``casadi_interpn`` call and through which CasADi differentiates (a piecewise-linear
Jacobian). The ``{'inline': True}`` interpolant cannot be called with SX (``'eval_sx' not defined
for class Low``). Clamping maps NaN to the lower grid bound (``fmax(nan, lo) = lo``), so a NaN
input gives a finite output. Tables are cached by ``(n_grid, kd_rules)``.
"""

from __future__ import annotations

import dataclasses
import functools
import warnings
from typing import ClassVar

import casadi as ca
import numpy as np

from twinrotor.components import Param, Size, axis_params, register_table
from twinrotor.controllers.base import Part
from twinrotor.errors import TwinrotorInputError

__all__ = [
    "VariableSpec",
    "INEstimatorFuzzy",
    "GainScheduleFuzzy",
    "fl_in_infer",
    "fl_in_table",
    "st_gain_infer",
    "st_gain_table",
    "LEVELS_3",
    "LEVELS_5",
    "LEVELS_SB",
    "FL_VARIABLES",
    "ST_VARIABLES",
    "FL_RULES",
    "ST_KP_RULES",
    "ST_KD_RULES_PAPER",
    "ST_KD_RULES_ZHAO",
    "ST_ALPHA",
    "ST_RHO_RULES",
    "KD_RULE_SETS",
    "DEFAULT_GRID_POINTS",
    "FL_PARAMS",
    "ST_PARAMS",
    "FuzzyInertia",
    "FuzzyGains",
]


@dataclasses.dataclass(frozen=True)
class VariableSpec:
    """One fuzzy variable: its universe and its triangular levels.

    Parameters
    ----------
    name : str
        Label of the skfuzzy variable (``"e_n"``, ``"kp_n"``, ...).
    lo, hi : float
        Universe bounds.
    n_points : int
        Samples of the skfuzzy universe ``np.linspace(lo, hi, n_points)`` (step 0.01 here; every
        triangle vertex inside the universe is a sample, so the sampled memberships are exact).
    levels : tuple of str
        Level names, in increasing order.
    triangles : tuple of (float, float, float)
        ``skfuzzy.trimf`` parameters ``[a, b, c]`` of each level; a foot may lie outside the
        universe, which then cuts the triangle.
    """

    name: str
    lo: float
    hi: float
    n_points: int
    levels: tuple[str, ...]
    triangles: tuple[tuple[float, float, float], ...]

    @property
    def universe(self) -> np.ndarray:
        """The sampled universe, ``np.linspace(lo, hi, n_points)``."""
        return np.linspace(self.lo, self.hi, self.n_points)

    @property
    def peaks(self) -> dict[str, float]:
        """Peak (membership 1) of each level, by name."""
        return {lv: tri[1] for lv, tri in zip(self.levels, self.triangles)}


LEVELS_3 = ("S", "M", "L")
"""Levels of the FL inputs and output: small, medium, large."""
LEVELS_5 = ("VS", "S", "M", "L", "VL")
"""Levels of the ST inputs and of ``rho``: very small .. very large (Zhao's NB, NM, ZO, PM, PB)."""
LEVELS_SB = ("S", "B")
"""Levels of ``kp_n`` and ``kd_n``: small, big."""

FL_VARIABLES = tuple(
    VariableSpec(name, 0.0, 1.0, 101, LEVELS_3, ((0.0, 0.0, 0.5), (0.0, 0.5, 1.0), (0.5, 1.0, 1.0)))
    for name in ("e_n", "y_n", "n"))
"""FL variables: inputs ``e_n``, ``y_n``, then output ``n``."""

ST_VARIABLES = tuple(
    VariableSpec(name, -1.0, 1.0, 201, LEVELS_5,
                 tuple((max(p - 0.5, -1.0), p, min(p + 0.5, 1.0))
                       for p in (-1.0, -0.5, 0.0, 0.5, 1.0)))
    for name in ("e_n", "de_n")) + tuple(
    VariableSpec(name, 0.0, 1.0, 101, LEVELS_SB, ((0.0, 0.0, 1.0), (0.0, 1.0, 1.0)))
    for name in ("kp_n", "kd_n")) + (
    VariableSpec("rho", 1.5, 6.5, 501, LEVELS_5,
                 tuple((p - 1.0, p, p + 1.0) for p in (2.0, 3.0, 4.0, 5.0, 6.0))),)
"""ST variables: inputs ``e_n``, ``de_n``, then outputs ``kp_n``, ``kd_n``, ``rho``."""

FL_RULES = (("L", "L", "M"),
            ("L", "M", "M"),
            ("M", "M", "S"))
"""Paper's Table 1: ``FL_RULES[i][j]`` is the ``n`` level for ``e_n`` level i, ``y_n`` level j."""

ST_KP_RULES = (("B", "B", "B", "B", "B"),
               ("S", "B", "B", "B", "S"),
               ("S", "S", "B", "S", "S"),
               ("S", "B", "B", "B", "S"),
               ("B", "B", "B", "B", "B"))
"""Zhao's K'_p table reduced to five levels: ``[i][j]`` for ``e_n`` level i, ``de_n`` level j."""

ST_KD_RULES_PAPER = (("B", "B", "B", "B", "B"),
                     ("S", "B", "B", "B", "S"),
                     ("S", "S", "B", "S", "S"),
                     ("S", "B", "B", "B", "S"),
                     ("B", "B", "B", "B", "B"))
"""The paper's Table 2 (given for Kd), rows e VS..VL, columns de/dt VS..VL; the same cells as
:data:`ST_KP_RULES` (the test suite checks both against their sources)."""

ST_KD_RULES_ZHAO = (("S", "S", "S", "S", "S"),
                    ("B", "B", "S", "B", "B"),
                    ("B", "B", "B", "B", "B"),
                    ("B", "B", "S", "B", "B"),
                    ("S", "S", "S", "S", "S"))
"""Zhao's K'_d table reduced to five levels (``kd_rules="zhao"``)."""

ST_ALPHA = ((2, 2, 2, 2, 2),
            (3, 3, 2, 3, 3),
            (5, 4, 3, 4, 5),
            (3, 3, 2, 3, 3),
            (2, 2, 2, 2, 2))
"""Zhao's alpha table reduced to five levels (values 2..5)."""

ST_RHO_RULES = tuple(tuple({2: "VS", 3: "S", 4: "M", 5: "L"}[a] for a in row) for row in ST_ALPHA)
"""``rho`` levels of :data:`ST_ALPHA` (2 -> VS, 3 -> S, 4 -> M, 5 -> L; no rule gives VL)."""

KD_RULE_SETS = {"paper": ST_KD_RULES_PAPER, "zhao": ST_KD_RULES_ZHAO}
"""The ``kd_rules`` options."""

DEFAULT_GRID_POINTS = 41
"""Default table grid: 41 x 41 nodes over the input universe."""


class INEstimatorFuzzy:
    """The paper's PID-AFC-FL inertia estimator (Table 1), in normalised units.

    ``n = f(e_n, y_n)`` with ``e_n, y_n, n`` in ``[0, 1]``; see the module docstring.
    """

    inputs: ClassVar[tuple[VariableSpec, ...]] = FL_VARIABLES[:2]
    outputs: ClassVar[tuple[VariableSpec, ...]] = FL_VARIABLES[2:]
    table_name: ClassVar[str] = "fl_in_table"

    def control_system(self):
        """Build the skfuzzy definition.

        Returns
        -------
        skfuzzy.control.ControlSystem
            Nine rules ``e_n[a] & y_n[b] -> n[FL_RULES[a][b]]``.
        """
        ctrl = _skfuzzy_control()
        e, y, n = (_make_variable(ctrl, spec, i >= 2) for i, spec in enumerate(FL_VARIABLES))
        rules = [ctrl.Rule(e[a] & y[b], n[FL_RULES[i][j]], and_func=np.fmin, or_func=np.fmax)
                 for i, a in enumerate(LEVELS_3) for j, b in enumerate(LEVELS_3)]
        return ctrl.ControlSystem(rules)

    def infer(self, e_n, y_n) -> np.ndarray:
        """Direct skfuzzy inference (the reference).

        Parameters
        ----------
        e_n, y_n : array_like
            Normalised inputs, broadcast together; values outside ``[0, 1]`` are clamped.

        Returns
        -------
        numpy.ndarray
            ``n``, of the broadcast shape.
        """
        return _simulate(_cached_system("fl", None), self.inputs, self.outputs, (e_n, y_n))

    def grid_values(self, n_grid: int = DEFAULT_GRID_POINTS):
        """Table nodes and values.

        Parameters
        ----------
        n_grid : int
            Nodes per input over its universe.

        Returns
        -------
        grids : tuple of numpy.ndarray
            The ``e_n`` and ``y_n`` nodes, ``np.linspace(0, 1, n_grid)`` each.
        values : numpy.ndarray
            Shape ``(1, n_grid, n_grid)``: ``values[0, i, j] = n(grids[0][i], grids[1][j])``
            (read-only, cached).
        """
        return _cached_grid("fl", _check_grid(n_grid), None)

    def table(self, n_grid: int = DEFAULT_GRID_POINTS) -> ca.Function:
        """The lookup table ``fl_in_table(e_n, y_n) -> n`` (cached); see :func:`fl_in_table`."""
        return _cached_table("fl", _check_grid(n_grid), None)


@dataclasses.dataclass(frozen=True)
class GainScheduleFuzzy:
    """The paper's ST-PID-AFC gain scheduler (after Zhao, Tomizuka and Isaka 1993).

    ``(kp_n, kd_n, rho) = f(e_n, de_n)`` with ``e_n, de_n`` in ``[-1, 1]``, ``kp_n, kd_n`` in
    ``[0, 1]`` and ``rho`` in ``[1.5, 6.5]``; see the module docstring.

    Parameters
    ----------
    kd_rules : {"paper", "zhao"}
        Rule table of ``kd_n``: the paper's Table 2 (default) or Zhao's K'_d table.
    """

    kd_rules: str = "paper"

    inputs: ClassVar[tuple[VariableSpec, ...]] = ST_VARIABLES[:2]
    outputs: ClassVar[tuple[VariableSpec, ...]] = ST_VARIABLES[2:]
    table_name: ClassVar[str] = "st_gain_table"

    def __post_init__(self):
        _check_kd_rules(self.kd_rules)

    def control_system(self, placeholder: bool = True):
        """Build the skfuzzy definition.

        Parameters
        ----------
        placeholder : bool
            Add the weight-0 rule ``e_n[M] -> rho[VL]`` (default). Without it the outputs are the
            same, but skfuzzy 0.5.0 can then evaluate the system only one point at a time (its
            array path fails on the unreached level VL; see the module docstring).

        Returns
        -------
        skfuzzy.control.ControlSystem
            25 rules ``e_n[a] & de_n[b] -> (kp_n[..], kd_n[..], rho[..])``, plus the placeholder.
        """
        ctrl = _skfuzzy_control()
        e, de, kp, kd, rho = (_make_variable(ctrl, spec, i >= 2)
                              for i, spec in enumerate(ST_VARIABLES))
        kd_table = KD_RULE_SETS[self.kd_rules]
        rules = [ctrl.Rule(e[a] & de[b],
                           (kp[ST_KP_RULES[i][j]], kd[kd_table[i][j]], rho[ST_RHO_RULES[i][j]]),
                           and_func=np.fmin, or_func=np.fmax)
                 for i, a in enumerate(LEVELS_5) for j, b in enumerate(LEVELS_5)]
        if placeholder:
            rules.append(ctrl.Rule(e["M"], rho["VL"] % 0.0))
        return ctrl.ControlSystem(rules)

    def infer(self, e_n, de_n) -> np.ndarray:
        """Direct skfuzzy inference (the reference).

        Parameters
        ----------
        e_n, de_n : array_like
            Normalised inputs, broadcast together; values outside ``[-1, 1]`` are clamped.

        Returns
        -------
        numpy.ndarray
            Shape ``(3,) + broadcast shape``: ``kp_n``, ``kd_n``, ``rho``.
        """
        return _simulate(_cached_system("st", self.kd_rules), self.inputs, self.outputs,
                         (e_n, de_n))

    def grid_values(self, n_grid: int = DEFAULT_GRID_POINTS):
        """Table nodes and values.

        Parameters
        ----------
        n_grid : int
            Nodes per input over its universe.

        Returns
        -------
        grids : tuple of numpy.ndarray
            The ``e_n`` and ``de_n`` nodes, ``np.linspace(-1, 1, n_grid)`` each.
        values : numpy.ndarray
            Shape ``(3, n_grid, n_grid)``: ``values[k, i, j]`` is output k (``kp_n``, ``kd_n``,
            ``rho``) at ``(grids[0][i], grids[1][j])`` (read-only, cached).
        """
        return _cached_grid("st", _check_grid(n_grid), self.kd_rules)

    def table(self, n_grid: int = DEFAULT_GRID_POINTS) -> ca.Function:
        """The lookup table ``st_gain_table(e_n, de_n) -> (kp_n, kd_n, rho)`` (cached)."""
        return _cached_table("st", _check_grid(n_grid), self.kd_rules)


def fl_in_infer(e_n, y_n) -> np.ndarray:
    """Direct skfuzzy inference of the FL inertia estimator.

    Parameters
    ----------
    e_n, y_n : array_like
        ``|error| / e_scale`` and ``|response| / y_scale``; clamped to ``[0, 1]``.

    Returns
    -------
    numpy.ndarray
        ``n`` in ``[0, 1]``, of the broadcast shape of the inputs.
    """
    return INEstimatorFuzzy().infer(e_n, y_n)


def fl_in_table(n_grid: int = DEFAULT_GRID_POINTS) -> ca.Function:
    """The FL inertia estimator as a CasADi lookup table.

    Parameters
    ----------
    n_grid : int
        Grid nodes per input over ``[0, 1]`` (default 41).

    Returns
    -------
    casadi.Function
        ``fl_in_table(e_n, y_n) -> n``, an SXFunction: inputs clamped to ``[0, 1]``, then a
        bilinear interpolant of the skfuzzy system. Callable with floats, DM, SX and MX, and
        code-generatable. Cached by ``n_grid``.
    """
    return INEstimatorFuzzy().table(n_grid)


def st_gain_infer(e_n, de_n, kd_rules: str = "paper") -> np.ndarray:
    """Direct skfuzzy inference of the ST gain scheduler.

    Parameters
    ----------
    e_n, de_n : array_like
        ``error / e_scale`` and ``(d error / dt) / de_scale``; clamped to ``[-1, 1]``.
    kd_rules : {"paper", "zhao"}
        Rule table of ``kd_n``.

    Returns
    -------
    numpy.ndarray
        Shape ``(3,) + broadcast shape``: ``kp_n``, ``kd_n`` (in ``[0, 1]``) and ``rho``.
    """
    return GainScheduleFuzzy(kd_rules).infer(e_n, de_n)


def st_gain_table(n_grid: int = DEFAULT_GRID_POINTS, kd_rules: str = "paper") -> ca.Function:
    """The ST gain scheduler as a CasADi lookup table.

    Parameters
    ----------
    n_grid : int
        Grid nodes per input over ``[-1, 1]`` (default 41).
    kd_rules : {"paper", "zhao"}
        Rule table of ``kd_n``.

    Returns
    -------
    casadi.Function
        ``st_gain_table(e_n, de_n) -> (kp_n, kd_n, rho)``, an SXFunction: inputs clamped to
        ``[-1, 1]``, then one bilinear interpolant with the three outputs stacked. Callable with
        floats, DM, SX and MX, and code-generatable. Cached by ``(n_grid, kd_rules)``.
    """
    return GainScheduleFuzzy(_check_kd_rules(kd_rules)).table(n_grid)


# ---------------------------------------------------------------------------------------------
# private helpers


def _skfuzzy_control():
    """Import ``skfuzzy.control`` (lazily: it pulls in networkx, slow to import)."""
    try:
        import skfuzzy.control as ctrl
    except ModuleNotFoundError as exc:  # scikit-fuzzy 0.5.0 does not declare networkx
        raise ModuleNotFoundError(
            f"skfuzzy.control cannot be imported ({exc}); scikit-fuzzy needs networkx, which"
            " it does not declare: pip install networkx") from exc
    return ctrl


def _make_variable(ctrl, spec: VariableSpec, consequent: bool):
    """A skfuzzy Antecedent or Consequent with the triangles of ``spec``."""
    import skfuzzy

    if consequent:
        var = ctrl.Consequent(spec.universe, spec.name, defuzzify_method="centroid")
        var.accumulation_method = np.fmax
    else:
        var = ctrl.Antecedent(spec.universe, spec.name)
    for level, tri in zip(spec.levels, spec.triangles):
        var[level] = skfuzzy.trimf(var.universe, list(tri))
    return var


def _check_grid(n_grid) -> int:
    if isinstance(n_grid, bool) or not isinstance(n_grid, (int, np.integer)) or n_grid < 2:
        raise TwinrotorInputError(f"n_grid = {n_grid!r}: must be an integer >= 2")
    return int(n_grid)


def _check_kd_rules(kd_rules) -> str:
    if kd_rules not in KD_RULE_SETS:
        raise TwinrotorInputError(
            f"kd_rules = {kd_rules!r}: must be one of {', '.join(map(repr, KD_RULE_SETS))}")
    return kd_rules


def _system(kind: str, kd_rules):
    return INEstimatorFuzzy() if kind == "fl" else GainScheduleFuzzy(kd_rules)


def _as_inputs(values, specs):
    """Broadcast, validate and clamp crisp inputs to their universes (float arrays)."""
    try:
        arrays = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in values))
    except (TypeError, ValueError) as exc:
        raise TwinrotorInputError(
            f"fuzzy inputs {', '.join(s.name for s in specs)}: {exc}") from exc
    out = []
    for a, spec in zip(arrays, specs):
        if not np.all(np.isfinite(a)):
            raise TwinrotorInputError(f"fuzzy input {spec.name}: must be finite")
        out.append(np.clip(a, spec.lo, spec.hi))
    return out


def _simulate(system, in_specs, out_specs, values) -> np.ndarray:
    """Run ``ControlSystemSimulation`` on arrays: ``(n_out,) + shape``, or ``shape`` for one."""
    ctrl = _skfuzzy_control()
    arrays = _as_inputs(values, in_specs)
    shape = arrays[0].shape
    sim = ctrl.ControlSystemSimulation(system, clip_to_bounds=True)
    for a, spec in zip(arrays, in_specs):
        sim.input[spec.name] = np.ascontiguousarray(a.reshape(-1))
    with warnings.catch_warnings():
        # skfuzzy 0.5.0 calls np.maximum(a, b, out) positionally, once per point (numpy >= 2.4
        # deprecates it); silenced here only, so the reference does not flood test output.
        warnings.filterwarnings("ignore", category=DeprecationWarning,
                                message="Passing more than 2 positional arguments")
        sim.compute()
    res = np.stack([np.asarray(sim.output[s.name], dtype=float).reshape(shape) for s in out_specs])
    return res[0] if len(out_specs) == 1 else res


@functools.lru_cache(maxsize=8)
def _cached_system(kind: str, kd_rules):
    """One shared ControlSystem per system (skfuzzy keeps run state per simulation object)."""
    return _system(kind, kd_rules).control_system()


@functools.lru_cache(maxsize=16)
def _cached_grid(kind: str, n_grid: int, kd_rules):
    system = _system(kind, kd_rules)
    grids = tuple(np.linspace(s.lo, s.hi, n_grid) for s in system.inputs)
    mesh = np.meshgrid(*grids, indexing="ij")
    inputs = {s.name: m.ravel() for s, m in zip(system.inputs, mesh)}
    out = _mamdani(_cached_system(kind, kd_rules), inputs)
    values = np.stack([out[s.name].reshape(n_grid, n_grid) for s in system.outputs])
    for a in (*grids, values):
        a.flags.writeable = False
    return grids, values


@functools.lru_cache(maxsize=16)
def _cached_table(kind: str, n_grid: int, kd_rules) -> ca.Function:
    system = _system(kind, kd_rules)
    grids, values = _cached_grid(kind, n_grid, kd_rules)
    # CasADi's value layout: output index fastest, then the first grid dimension (Fortran order).
    # named by its data, so that the lane writer (twinrotor.codegen.lanes) finds this table's own
    flat = np.asarray(values).ravel(order="F")
    iname = f"{system.table_name}_interp_{n_grid}_{kd_rules or 'paper'}"
    interp = ca.interpolant(iname, "linear", [list(g) for g in grids], flat.tolist(),
                            {"lookup_mode": ["exact"] * len(grids)})
    register_table(iname, grids, flat, len(system.outputs))
    names_in = [s.name for s in system.inputs]
    names_out = [s.name for s in system.outputs]
    syms = [ca.SX.sym(n) for n in names_in]
    clamped = [ca.fmin(ca.fmax(x, float(g[0])), float(g[-1])) for x, g in zip(syms, grids)]
    out = interp(ca.vertcat(*clamped))
    return ca.Function(system.table_name, syms, [out[k] for k in range(len(names_out))],
                       names_in, names_out)


def _mamdani(system, inputs: dict) -> dict:
    """Vectorised Mamdani inference of a skfuzzy ControlSystem, step for step as skfuzzy.

    Parameters
    ----------
    system : skfuzzy.control.ControlSystem
        Read only: universes, membership arrays, rules (``and_func``, ``or_func``, consequent
        weights) and each consequent's ``accumulation_method`` and ``defuzzify_method``.
    inputs : dict of str to 1-D numpy.ndarray
        Crisp inputs by antecedent label, all of one length P.

    Returns
    -------
    dict of str to numpy.ndarray
        Crisp outputs (length P) by consequent label.
    """
    import skfuzzy

    membership = {}  # id(term) -> membership (P,)
    for ant in system.antecedents:
        x = np.clip(np.asarray(inputs[ant.label], dtype=float), ant.universe.min(),
                    ant.universe.max())
        for term in ant.terms.values():
            membership[id(term)] = skfuzzy.interp_membership(ant.universe, term.mf, x)
    cuts = {}  # id(consequent term) -> accumulated activation (P,)
    for rule in system.rules:
        firing = _firing(rule.antecedent, membership, rule)
        for wterm in rule.consequent:
            act = firing * wterm.weight
            key = id(wterm.term)
            cuts[key] = act if key not in cuts else \
                wterm.term.parent.accumulation_method(act, cuts[key])
    out = {}
    for cons in system.consequents:
        if cons.defuzzify_method != "centroid":
            raise NotImplementedError(f"defuzzify_method {cons.defuzzify_method!r}")
        reached = [(t.mf, cuts[id(t)]) for t in cons.terms.values() if id(t) in cuts]
        out[cons.label] = _clipped_max_centroid(cons.universe, reached)
    return out


def _firing(node, membership, rule):
    """Firing strength of a rule antecedent (a Term or a TermAggregate tree)."""
    kind = getattr(node, "kind", None)
    if kind is None:
        return membership[id(node)]
    if kind == "not":
        return 1.0 - _firing(node.term1, membership, rule)
    a = _firing(node.term1, membership, rule)
    b = _firing(node.term2, membership, rule)
    return rule.and_func(a, b) if kind == "and" else rule.or_func(a, b)


def _level_crossings(x, xmf, cut):
    """Where a sampled unimodal membership crosses its cut, as skfuzzy's ``_interp_universe_fast``.

    Returns ``(P, 2)`` points (first and last crossing); a row without a crossing repeats
    ``x[0]``, which is a universe point anyway and so changes nothing.
    """
    above = np.where(cut[:, None] == 0.0, xmf[None, :] > 0.0, xmf[None, :] >= cut[:, None])
    toggle = above[:, 1:] != above[:, :-1]
    if toggle.sum(axis=1).max(initial=0) > 2:
        raise NotImplementedError("membership function with more than two level crossings")
    first = np.argmax(toggle, axis=1)
    last = toggle.shape[1] - 1 - np.argmax(toggle[:, ::-1], axis=1)
    found = toggle.any(axis=1)
    pts = []
    for k in (first, last):
        xx = x[k] + (cut - xmf[k]) * (x[k + 1] - x[k]) / (xmf[k + 1] - xmf[k])
        pts.append(np.where(found, xx, x[0]))
    return np.stack(pts, axis=1)


def _clipped_max_centroid(x, reached):
    """Centroid of ``max_t min(cut_t, mf_t)`` on the universe upsampled with the cut points.

    This is skfuzzy's ``find_memberships`` (or ``find_memberships_nd``) followed by
    ``defuzz(..., 'centroid')``, i.e. the exact centroid of the polyline through the upsampled
    points, for P points at once.
    """
    n_pts = len(reached[0][1])
    with np.errstate(divide="ignore", invalid="ignore"):
        extra = [_level_crossings(x, mf, cut) for mf, cut in reached]
    xs = np.sort(np.concatenate([np.broadcast_to(x, (n_pts, len(x)))] + extra, axis=1), axis=1)
    ys = np.zeros_like(xs)
    for mf, cut in reached:
        clipped = np.minimum(cut[:, None], np.interp(xs, x, mf, left=0.0, right=0.0))
        np.maximum(ys, clipped, out=ys)
    x1, x2, y1, y2 = xs[:, :-1], xs[:, 1:], ys[:, :-1], ys[:, 1:]
    dx = x2 - x1
    area = (0.5 * dx * (y1 + y2)).sum(axis=1)
    moment = (dx / 6.0 * (x1 * (2.0 * y1 + y2) + x2 * (y1 + 2.0 * y2))).sum(axis=1)
    return moment / np.fmax(area, np.finfo(float).eps)


#: The fuzzy inertia estimator's parameters (group ``fl``).
FL_PARAMS = (
    Param("fl.e_scale", np.radians(20.0).item(), "rad", "|e| that counts as Large", lo=1e-6,
          hi=10.0),
    Param("fl.y_scale", np.radians(20.0).item(), "rad", "|y| that counts as Large", lo=1e-6,
          hi=10.0),
    Param("fl.in_min", 0.4, "-", "IN for the S level, as a fraction of the model's effective inertia",
          lo=0.0, hi=100.0),
    Param("fl.in_max", 1.0, "-", "IN for the L level, as a fraction of the model's effective inertia",
          lo=1e-3, hi=100.0),
    Param("fl.grid", DEFAULT_GRID_POINTS, "-", "points per axis of the lookup table (memory grows "
          "with its square)", integer=True, lo=5, hi=401, build=True,
          why="the table's memory and build time grow with the square of the grid; 41 points "
              "are within 0.012 of the fuzzy system"),
)

#: The fuzzy self-tuner's parameters (group ``st``).
ST_PARAMS = (
    Param("st.e_scale", np.radians(20.0).item(), "rad", "error that counts as VL", lo=1e-6,
          hi=10.0),
    Param("st.de_scale", 1.0, "rad/s", "error rate that counts as VL", lo=1e-6,
          hi=1e3),
    *axis_params("st.kp_min", 0.8, "-", "Kp at level S, times Table 4's Kp", lo=0.0, hi=100.0,
                 tunable=True),
    *axis_params("st.kp_max", 1.6, "-", "Kp at level B, times Table 4's Kp", lo=0.0, lo_open=True,
                 hi=100.0,
                 tunable=True),
    *axis_params("st.kd_min", 0.6, "-", "Kd at level S, times Table 4's Kd", lo=0.0, hi=100.0,
                 tunable=True),
    *axis_params("st.kd_max", 1.2, "-", "Kd at level B, times Table 4's Kd", lo=0.0, lo_open=True,
                 hi=100.0,
                 tunable=True),
    Param("st.kd_rules", "paper", "-", "Kd rule table: the paper's Table 2 or Zhao et al.'s",
          choices=tuple(KD_RULE_SETS), build=True),
    Param("st.grid", DEFAULT_GRID_POINTS, "-", "points per axis of the lookup table (memory grows "
          "with its square)", integer=True, lo=5, hi=401, build=True,
          why="the table's memory and build time grow with the square of the grid; 41 points "
              "are within 0.012 of the fuzzy system"),
)


class FuzzyInertia(Part):
    """IN from the Mamdani system of Table 1 (:class:`INEstimatorFuzzy`), per axis."""

    params = FL_PARAMS

    def generated_size(self, build):
        """The table of n(|e|, |y|): ``fl.grid`` squared values."""
        return (Size(100, int(build.get("fl.grid", DEFAULT_GRID_POINTS)) ** 2, "fl.grid"),)

    def value(self, ctx):
        """IN (2-vector, kg m^2) = J (in_min + n(|e|, |y|) (in_max - in_min))."""
        table = fl_in_table(ctx.build("fl.grid"))
        lo, hi = ctx.param("fl.in_min"), ctx.param("fl.in_max")
        ns = [table(ca.fabs(ctx.e[i]) / ctx.param("fl.e_scale"),
                    ca.fabs(ctx.y[i]) / ctx.param("fl.y_scale")) for i in range(2)]
        return ctx.nom.J * (lo + ca.vertcat(*ns) * (hi - lo))

    def update(self, ctx, tau=None, alpha=None, torque=None, saturated=None):
        """No state."""

    def check(self, v):
        if not v["fl.in_min"] <= v["fl.in_max"]:
            raise TwinrotorInputError("fl.in_min must not exceed fl.in_max")


class FuzzyGains(Part):
    """Kp, Kd, rho scheduled from e and de/dt (Zhao, Tomizuka and Isaka 1993; Table 2), eq. (27).

    The scheduled gains are held by the linear analysis at their values at the operating point
    (``st.kp``, ``st.ki``, ``st.kd``).
    """

    params = ST_PARAMS

    def generated_size(self, build):
        """The table of (kp_n, kd_n, rho): three times ``st.grid`` squared values."""
        return (Size(150, 3 * int(build.get("st.grid", DEFAULT_GRID_POINTS)) ** 2, "st.grid"),)

    def gains(self, ctx):
        """``(kp, ki, kd)``, each a 2-vector, scheduled from Table 4's gains."""
        table = st_gain_table(ctx.build("st.grid"), ctx.build("st.kd_rules"))
        kp4, kd4 = ctx.param("pid.kp"), ctx.param("pid.kd")
        e, e_prev = ctx.e, ctx.state("e_prev")
        e_n = e / ctx.param("st.e_scale")
        # de/dt: the backward difference of e, or (pid.derivative = estimate) minus the
        # estimator's rate
        de = ca.if_else(ctx.param("pid.derivative") > 1.5, -ctx.y[2:4], (e - e_prev) / ctx.dt)
        de_n = de / ctx.param("st.de_scale")
        kp_min, kp_max = ctx.param("st.kp_min"), ctx.param("st.kp_max")  # per axis (2-vectors)
        kd_min, kd_max = ctx.param("st.kd_min"), ctx.param("st.kd_max")
        kps, kds, kis = [], [], []
        for i in range(2):
            out = table(e_n[i], de_n[i])
            kp_n, kd_n, rho = out[0], out[1], out[2]
            kp_i = kp4[i] * (kp_min[i] + kp_n * (kp_max[i] - kp_min[i]))
            kd_i = kd4[i] * (kd_min[i] + kd_n * (kd_max[i] - kd_min[i]))
            kps.append(kp_i)
            kds.append(kd_i)
            kis.append(kp_i**2 / (rho * kd_i))  # eq. (27)
        kp = ctx.hold(ca.vertcat(*kps), "st.kp")
        kd = ctx.hold(ca.vertcat(*kds), "st.kd")
        ki = ctx.hold(ca.vertcat(*kis), "st.ki")
        return kp, ki, kd

    def check(self, v):
        for ax in ("pitch", "yaw"):
            for lo, hi in ((f"st.kp_min_{ax}", f"st.kp_max_{ax}"), (f"st.kd_min_{ax}", f"st.kd_max_{ax}")):
                if not v[lo] <= v[hi]:
                    raise TwinrotorInputError(f"{lo} must not exceed {hi}")

    def validate(self, config):
        """Ki = Kp^2 / (rho Kd) divides by Kd: Kd and its lower level must be positive."""
        for key in ("pid.kd_pitch", "pid.kd_yaw", "st.kd_min_pitch", "st.kd_min_yaw"):
            if not config.value(key) > 0:
                raise TwinrotorInputError(f"{key} must be positive for the fuzzy self-tuner "
                                          "(Ki = Kp^2 / (rho Kd), eq. 27)")
