"""``twinrotor tune``: a scheme's gains optimised through the compiled closed loop.

:func:`tune_gains` searches the parameters the scheme marks ``tunable`` (for PID-AFC the PID gains of
both axes and ``afc.inertia_scale``) with SciPy's differential evolution
(``scipy.optimize.differential_evolution``, ``vectorized=True``: each generation's whole
population is one batch of the compiled loop, on all cores), in the logarithm of each gain
within [``lo``, ``hi``] x its starting value (:data:`RANGE`; a parameter's own bounds win).

The objective (:func:`parse_objective`) is a weighted sum of metric names, each summed over the
two axes and averaged over the scenarios: the disturbances (default sine, pulse and random, the
random one over :data:`SEEDS` seeds) times the nominal plant and ``draws`` Monte-Carlo plants.
Default (:data:`DEFAULT_OBJECTIVE`): ITAE + 0.001 x jerk RMS (band-limited at 20 Hz) + 0.01 x RMS
voltage. Constraints, on every scenario: no divergence, both axes settled, a saturation
fraction at most ``max_saturation``; a point that breaks one scores 1e6 plus the size of the
violation, so the search is pushed back inside. When no point of the search meets them all, the
result says so (``feasible`` False, the failing constraints and the best violation):
``twinrotor tune`` then exits 1 naming them and writes no ``tuned.toml`` unless
``--allow-infeasible`` (which marks the file as infeasible in its first line).

The search stops at the time ``budget`` (s), after ``max_evaluations`` points (the start
included; a generation that would exceed it is not started) or when it converges; every generation is written to
``out/state.json`` (the population, the history, and a digest of the settings), so a run started
again with the same settings resumes from the last generation, and one with other settings
refuses the directory. Results: ``out/tuned.toml`` (``twinrotor simulate --config
out/tuned.toml``), ``out/tune.json`` (gains, objective before and after, history) and
``out/before_after.png``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
import time
from pathlib import Path

import numpy as np

from twinrotor.closed_loop import closed_loop, simulate
from twinrotor.codegen.loop import compiled_loop
from twinrotor.controllers.user import resolve_scheme
from twinrotor.errors import TwinrotorInputError
from twinrotor.limits import Work, check_work, loads_json
from twinrotor.metrics import metric_columns
from twinrotor.outdir import atomic_path, write_text
from twinrotor.params import Config
from twinrotor.result import CHATTER_V

__all__ = ["tune_gains", "TuneResult", "parse_objective", "check_search", "DEFAULT_OBJECTIVE", "evaluate",
           "optimise", "tune_work", "POPSIZE", "OUTPUT_FILES"]

#: The names tune writes in its directory (:class:`twinrotor.outdir.OutputDir`); state.json.tmp:
#: left by earlier versions.
OUTPUT_FILES = ("tuned.toml", "tune.json", "before_after.png", "state.json", "state.json.tmp")

DEFAULT_OBJECTIVE = "itae + 0.001*jerk_rms + 0.01*effort_rms"
SEEDS = 3
#: The random disturbance's seeds of the search (``SEEDS`` of them) and of the held-out check.
TRAINING_SEEDS = tuple(range(SEEDS))
HELD_OUT_SEEDS = (100, 101, 102, 103, 104)
#: The held-out signals, other than the search's (the defaults: 0.08 Hz, 2 s, 1 s).
HELD_OUT = {"disturbance.sine_frequency": 0.13, "disturbance.pulse_period": 2.7,
            "disturbance.pulse_delay": 1.6}
#: The Monte-Carlo draws of the held-out check use this seed (the search's: ``mc_seed`` 0).
HELD_OUT_MC_SEED = 1
#: Default limits of the constraints: the overshoot (%) and the voltage chatter (V, the
#: warnings' threshold :data:`twinrotor.result.CHATTER_V`).
MAX_OVERSHOOT = 25.0
#: Points per parameter in a generation of the differential evolution (SciPy's ``popsize``).
POPSIZE = 12
#: Search range of a gain: its starting value times [lo, hi] (log-uniform).
RANGE = (0.25, 4.0)
_AX = ("pitch", "yaw")


@dataclasses.dataclass
class TuneResult:
    """Result of :func:`tune_gains`."""

    controller: str
    keys: tuple
    start: dict  # the starting values (the configuration's)
    best: dict  # the tuned values
    objective_start: float
    objective_best: float
    history: list  # [(generation, seconds, best objective)]
    evaluations: int
    seconds: float
    config: Config  # the configuration with the tuned values
    out: Path | None
    #: whether the result meets every constraint; when not, ``violation`` holds the best
    #: point's failing constraints ({constraint: violation}, :func:`violations`)
    feasible: bool = True
    violation: dict = dataclasses.field(default_factory=dict)
    #: the objective of the start and of the result on the held-out set (``None``: not run)
    held_out: dict | None = None

    def failure(self) -> str:
        """One line naming the constraints no candidate met, with the best violation."""
        what = {"diverged": "no divergence", "settled": "both axes settled in the band",
                "saturation": "saturation fraction at most --max-saturation",
                "overshoot": "overshoot at most --max-overshoot",
                "chatter": "voltage chatter at most --max-chatter"}
        parts = [f"{what[k]} (best violation {v:.4g})" for k, v in self.violation.items()]
        return (f"tune: no candidate of {self.evaluations} met the constraints: "
                + "; ".join(parts) + f"; best objective {self.objective_best:.6g}")


def parse_objective(text: str):
    """``[(weight, metric), ...]`` of ``"w1*name1 + name2 - w3*name3"``; names are metric outputs
    (summed over the axes, e.g. ``itae``), full columns (``pitch_itae``) or ``effort_rms`` (the RMS
    voltage)."""
    if not isinstance(text, str) or not text.strip():
        raise TwinrotorInputError("--objective: empty; e.g. 'itae + 0.001*jerk_rms'")
    cols = set(metric_columns())
    valid = {c.split("_", 1)[1] for c in cols if c.startswith("pitch_")} | {"effort_rms"}
    terms, pos, body = [], 0, text.strip()
    while pos < len(body):
        m = _TERM.match(body, pos)
        if m is None or (terms and not m.group("sign")):
            raise TwinrotorInputError(f"--objective {text!r}: {body[pos:]!r} is not "
                                      "'+ weight*metric' (e.g. 'itae + 1e-3*jerk_rms')")
        sign, w, name = m.group("sign"), m.group("weight"), m.group("name")
        try:
            weight = float(w) if w else 1.0
        except ValueError:
            raise TwinrotorInputError(f"--objective: weight {w!r} of {name} is not a number") from None
        if not math.isfinite(weight):
            raise TwinrotorInputError(f"--objective: weight {w!r} of {name} must be a finite number")
        if name not in valid and name not in cols:
            raise TwinrotorInputError(f"--objective: unknown metric {name!r}; valid: "
                                      + ", ".join(sorted(valid)))
        terms.append((-weight if sign == "-" else weight, name))
        pos = m.end()
    if not terms:
        raise TwinrotorInputError(f"--objective {text!r}: no terms")
    return terms


def tune_work(disturbances, draws: int, n_params: int, config: Config) -> Work:
    """The work of one generation (:mod:`twinrotor.limits`), refused over the limit: its
    :data:`POPSIZE` x ``n_params`` points x the scenarios per point (the disturbances, random
    over :data:`SEEDS` seeds, x the nominal and ``draws`` Monte-Carlo plants), all held at once."""
    per_point = sum(SEEDS if k == "random" else 1 for k in disturbances) * (1 + int(draws))
    points = POPSIZE * n_params
    return check_work(
        Work(f"tune --draws {draws}: one generation of {points} points x {per_point:,} scenarios",
             points * per_point, config.n_steps, held=points * per_point),
        hint="fewer --draws or --disturbance, or a shorter sim.duration")


#: One term of an objective: an optional sign, an optional ``weight*``, a metric name.
_TERM = re.compile(r"\s*(?P<sign>[+-]?)\s*(?:(?P<weight>[0-9.]+(?:[eE][+-]?[0-9]+)?|[A-Za-z]+)"
                   r"\s*\*\s*)?(?P<name>[A-Za-z_][A-Za-z0-9_]*)\s*")


def check_search(disturbances, max_saturation, seed) -> None:
    """Refuse a search that could only fail or mean nothing: no disturbance, the user's array
    (tune runs registered signals), a saturation bound that is not a fraction, a bad seed."""
    from twinrotor.components import DISTURBANCES

    if not disturbances:
        raise TwinrotorInputError("--disturbance: no disturbance given (e.g. sine,pulse,random)")
    for k in disturbances:
        DISTURBANCES[k]  # an unknown name is refused with the valid ones
        if k == "array":
            raise TwinrotorInputError("--disturbance array (a user signal) cannot be tuned over; "
                                      "use sine, pulse, random, none or a registered disturbance")
    if isinstance(max_saturation, bool) or not (isinstance(max_saturation, (int, float))
                                                and 0.0 <= max_saturation <= 1.0):
        raise TwinrotorInputError(f"--max-saturation {max_saturation!r}: must be a fraction of the "
                                  "samples in [0, 1]")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2 ** 32:
        raise TwinrotorInputError(f"--seed {seed!r}: must be a whole number in [0, 2^32 - 1]")


def _scenarios(config, disturbances, draws, spread, mc_seed=0, seeds=TRAINING_SEEDS):
    """The configurations the objective averages over (``seeds``: the random disturbance's)."""
    out = []
    for kind in disturbances:
        seeds_k = seeds if kind == "random" else (0,)
        for s in seeds_k:
            base = config.with_overrides({"disturbance.kind": kind, "disturbance.seed": s})
            out.append(base)
            for j in range(draws):
                rng = np.random.default_rng([mc_seed, j])
                out.append(base.with_overrides({f"perturb.{f}": float(rng.uniform(-v, v))
                                                for f, v in spread}))
    return out


class _Evaluator:
    """The objective of parameter points through the compiled loop, one batch per call."""

    def __init__(self, scheme, config, keys, terms, scenarios, max_saturation, workers, backend,
                 limits=None, aggregate="mean"):
        self.loop = closed_loop(scheme, config)
        self.runner = compiled_loop(self.loop, backend)
        self.keys, self.terms, self.max_sat, self.workers = keys, terms, max_saturation, workers
        self.limits, self.aggregate = limits, aggregate
        self.P0 = np.array([self.loop.vector(c) for c in scenarios])
        self.scenarios = scenarios
        # a key enters P directly when changing it changes its own entry only; otherwise (e.g.
        # afc.inertia_scale, read through the derived IN) the rows are rebuilt from the config
        self.idx = {}
        ref = self.P0[0]
        for k in keys:
            v = float(scenarios[0].value(k))
            moved = self.loop.vector(scenarios[0].with_overrides({k: v * 1.01 + 1e-3})) != ref
            if k in self.loop.P and list(np.nonzero(moved)[0]) == [self.loop.P.index(k)]:
                self.idx[k] = self.loop.P.index(k)
        self.derived = [k for k in keys if k not in self.idx]
        self.evaluations = 0

    def rows(self, values):
        """The P rows of one point (every scenario)."""
        if self.derived:
            return np.array([self.loop.vector(c.with_overrides(dict(zip(self.keys, values))))
                             for c in self.scenarios])
        P = self.P0.copy()
        for k, v in zip(self.keys, values):
            P[:, self.idx[k]] = v
        return P

    def records(self, point: dict) -> list:
        """The metric records of one point ``{key: value}`` on every scenario."""
        P = self.rows([point[k] for k in self.keys])
        Z = self.runner.run(P, self.workers)
        return [self.loop.metrics_of(z, p) for z, p in zip(Z, P)]

    def __call__(self, points):
        """Objective of each point (rows of ``points``); a point the scheme refuses (e.g. the
        self-tuner's ``st.kp_min`` above its ``st.kp_max``) scores :data:`INVALID`."""
        points = np.atleast_2d(points)
        self.evaluations += len(points)
        out = np.full(len(points), INVALID)
        blocks, ok = [], []
        for i, p in enumerate(points):
            try:
                blocks.append(self.rows(p))
            except TwinrotorInputError:
                continue
            ok.append(i)
        if not ok:
            return out
        P = np.vstack(blocks)
        Z = self.runner.run(P, self.workers)
        n = len(self.scenarios)
        for b, i in enumerate(ok):
            recs = [self.loop.metrics_of(Z[b * n + j], P[b * n + j]) for j in range(n)]
            out[i] = score(recs, self.terms, self.max_sat, self.loop.P.get(P[0], "sim.duration"),
                           self.limits, self.aggregate)
        return out


#: An objective at least this is a point that breaks a constraint (1e6 + its violation).
INFEASIBLE = 1e6
#: The objective of a point the scheme refuses as a configuration (worse than any violation
#: of a run: the search leaves it first).
INVALID = 2e6


def violations(records, max_saturation, limits=None) -> dict:
    """``{constraint: violation}`` of metric records, the constraints that fail only: ``diverged``
    (10 per diverged scenario), ``settled`` (1 per axis outside the band at the end),
    ``saturation`` (the saturation fractions above ``max_saturation``, summed), and with
    ``limits`` = ``{"overshoot": %, "chatter": V}``: ``overshoot`` (the excess over the limit in
    units of 100 %) and ``chatter`` (the RMS voltage chatter over the limit, V)."""
    limits = {"overshoot": MAX_OVERSHOOT, "chatter": CHATTER_V} if limits is None else limits
    v = {"diverged": 0.0, "settled": 0.0, "saturation": 0.0, "overshoot": 0.0, "chatter": 0.0}
    for r in records:
        if r["diverged"]:
            v["diverged"] += 10.0
            continue
        for a in _AX:
            v["settled"] += 0.0 if r[f"{a}_settled"] else 1.0
            v["saturation"] += max(0.0, r[f"{a}_saturation_fraction"] - max_saturation)
            os_ = r[f"{a}_overshoot"]
            if limits.get("overshoot") is not None and os_ == os_:  # NaN: no step to overshoot
                v["overshoot"] += max(0.0, os_ - limits["overshoot"]) / 100.0
            if limits.get("chatter") is not None:
                v["chatter"] += max(0.0, r[f"{a}_voltage_chatter_rms"] - limits["chatter"])
    return {k: x for k, x in v.items() if x > 0}


def score(records, terms, max_saturation, duration, limits=None, aggregate="mean"):
    """The objective of metric records (module docstring); 1e6 + violation if a constraint fails.
    ``aggregate``: each term's ``mean`` over the scenarios, or its ``worst`` (largest)."""
    viol = sum(violations(records, max_saturation, limits).values())
    if viol > 0:
        return INFEASIBLE + viol
    total = 0.0
    for w, name in terms:
        vals = []
        for r in records:
            if name == "effort_rms":
                vals.append(sum(math.sqrt(r[f"{a}_control_energy"] / duration) for a in _AX))
            elif name in r:
                vals.append(float(r[name]))
            else:
                vals.append(sum(float(r[f"{a}_{name}"]) for a in _AX))
        total += w * float(np.max(vals) if aggregate == "worst" else np.mean(vals))
    return total if math.isfinite(total) else 1e6 + 1.0


def evaluate(controller, config, objective=DEFAULT_OBJECTIVE, disturbances=("sine", "pulse", "random"),
             draws=0, spread=(), max_saturation=0.05, limits=None, aggregate="mean") -> float:
    """The objective of ``config`` recomputed by :func:`twinrotor.closed_loop.simulate` (one run
    at a time, the CasADi VM): an independent check of what :func:`tune_gains` reports."""
    terms = parse_objective(objective)
    cfgs = _scenarios(config, disturbances, draws, spread)
    recs = [simulate(controller, c, log=False).metrics for c in cfgs]
    return score(recs, terms, max_saturation, config.value("sim.duration"), limits, aggregate)


def optimise(f, lo, hi, budget, popsize=POPSIZE, seed=0, init=None, callback=None, maxiter=1000,
             x0=None, max_evaluations=None, population=None):
    """Differential evolution of the batch objective ``f`` (points as rows) on the box [lo, hi]
    until ``budget`` seconds, ``max_evaluations`` points (a generation that would not fit is not
    started) or convergence, ``x0`` in the first population; returns ``(x, fx, nit)``.

    ``population`` fixes the number of points per generation (default ``popsize`` x the
    dimension): with it, problems of different dimension get the same points per generation."""
    from scipy.optimize import differential_evolution
    from scipy.stats import qmc

    t0 = time.time()
    last = [t0, 0.0]  # the end of the previous generation, the longest generation so far
    used = [0]
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    size = int(population) if population else popsize * len(lo)
    if max_evaluations is not None:
        if isinstance(max_evaluations, bool) or not isinstance(max_evaluations, (int, np.integer)) \
                or max_evaluations < max(size, 5):
            raise TwinrotorInputError(
                f"max_evaluations {max_evaluations!r}: must be a whole number of at least one "
                f"generation ({max(size, 5)} points)")
    if init is None and population:
        if size < 5:
            raise TwinrotorInputError(f"population {population!r}: at least 5 points")
        init = qmc.scale(qmc.LatinHypercube(d=len(lo), seed=seed).random(size), lo, hi)
        if x0 is not None:
            init[0] = np.clip(x0, lo, hi)
    size = len(init) if init is not None else size

    def fv(x):  # scipy passes (n_params, S)
        X = np.asarray(x).T
        used[0] += len(np.atleast_2d(X))
        return f(X)

    def stop(intermediate_result):  # scipy passes the generation's result by this name
        if callback is not None:
            callback(intermediate_result)
        now = time.time()
        last[1], last[0] = max(last[1], now - last[0]), now
        if max_evaluations is not None and used[0] + size > max_evaluations:
            return True  # the next generation would exceed the evaluations
        return now - t0 + 1.5 * last[1] > budget  # the next generation would not fit

    # with a budget of evaluations, every search spends all of it: no stop on convergence
    # (scipy stops when std <= atol + tol |mean|; a negative atol never holds)
    tol, atol = (0.0, -1.0) if max_evaluations is not None else (1e-6, 0.0)
    res = differential_evolution(fv, list(zip(lo, hi)), vectorized=True, updating="deferred",
                                 popsize=popsize, seed=seed, polish=False, tol=tol, atol=atol,
                                 maxiter=maxiter, init=init if init is not None else "latinhypercube",
                                 callback=stop, x0=x0 if init is None else None)
    return res.x, float(res.fun), int(res.nit)


def tune_gains(controller, config: Config | None = None, *, objective: str = DEFAULT_OBJECTIVE,
               disturbances=("sine", "pulse", "random"), draws: int = 0, spread=(),
               budget: float = 120.0, out=None, max_saturation: float = 0.05, workers=None,
               seed: int = 0, backend="c", progress=None, allow_infeasible: bool = False,
               max_evaluations: int | None = None, population: int | None = None,
               max_overshoot: float | None = MAX_OVERSHOOT, max_chatter: float | None = CHATTER_V,
               aggregate: str = "mean", held_out: bool = True) -> TuneResult:
    """Tune a scheme's tunable parameters through the compiled loop.

    SciPy's differential evolution searches the parameters the scheme declares ``tunable=True``, in
    log scale within 0.25-4 times their starting value and their declared range; each generation
    is one batch of the compiled loop over the disturbances and plants (the scenarios of
    :mod:`twinrotor.engines.tune`). The objective is each term's mean (or worst) over the scenarios; a
    candidate counts only if it is stable, settles both axes, saturates at most
    ``max_saturation`` of the samples, overshoots at most ``max_overshoot`` and chatters at most
    ``max_chatter``.

    Parameters
    ----------
    controller : str or Scheme
        The scheme to tune (a registered name, a user file or a Scheme).
    config : Config or mapping, optional
        The starting configuration (its values are the start of the search). Default: the
        defaults.
    objective : str, default "itae + 0.001*jerk_rms + 0.01*effort_rms"
        An expression over the per-axis metric names (summed over both axes), e.g.
        ``"itae + 0.01*overshoot"``.
    disturbances : sequence of str, default ("sine", "pulse", "random")
        The training disturbances (registered kinds).
    draws : int, default 0
        Monte-Carlo plants besides the nominal one.
    spread : sequence of (str, float), default ()
        ``(plant field, fraction)`` pairs: each draw perturbs the field uniformly within
        +/- fraction.
    budget : float, default 120.0
        Seconds of search; the search also stops after ``max_evaluations`` points.
    out : path, optional
        Directory for the resumable record and ``tuned.toml`` (for ``--config``).
    max_saturation : float, default 0.05
        The largest fraction of samples a voltage may spend at its limit.
    workers : int, optional
        Threads of the compiled loop (default: all cores).
    seed : int, default 0
        Seed of the optimiser.
    backend : {"c", "vm"}, default "c"
        The compiled loop, or the CasADi virtual machine.
    progress : callable, optional
        Called with a line of text as the search goes on (None: silent).
    allow_infeasible : bool, default False
        Write ``tuned.toml`` (marked on its first line) although no candidate met the constraints.
    max_evaluations : int, optional
        At most this many points evaluated, the start included.
    population : int, optional
        Points per generation (default :data:`POPSIZE` x the number of parameters, with
        ``max_evaluations`` at most a fifth of it), so that schemes of different dimension get the
        same search (:func:`twinrotor.studies.compare.compare_schemes` with ``tune``).
    max_overshoot : float or None, default 25.0
        Largest overshoot (%) of either axis; None drops the constraint.
    max_chatter : float or None, default 1.0
        Largest RMS voltage chatter (V; the warnings' :data:`twinrotor.result.CHATTER_V`); None
        drops the constraint.
    aggregate : {"mean", "worst"}, default "mean"
        Each objective term's mean over the scenarios (disturbances x plants), or its worst.
    held_out : bool, default True
        Score the start and the result afterwards on the held-out set (:data:`HELD_OUT`,
        :data:`HELD_OUT_SEEDS`, other Monte-Carlo plants), in ``result.held_out``.

    Returns
    -------
    TuneResult
        The start and the tuned values (``best``), their objectives, the search history, the
        tuned configuration (``config``), ``feasible`` and, when infeasible, the best point's
        ``violation``.

    Raises
    ------
    TwinrotorInputError
        A scheme without tunable parameters, an objective naming an unknown metric, a bad
        disturbance, spread or budget, work over the limit, or an ``out`` directory that is not
        the tool's.

    Examples
    --------
    >>> import twinrotor as tr
    >>> res = tr.tune_gains("pid-afc", budget=60.0)          # doctest: +SKIP
    >>> res.feasible, res.objective_start, res.objective_best  # doctest: +SKIP
    (True, 0.824..., 0.41...)
    >>> tr.simulate("pid-afc", res.config).metrics["pitch_itae"]  # doctest: +SKIP
    """
    if aggregate not in ("mean", "worst"):
        raise TwinrotorInputError(f"aggregate {aggregate!r}: mean or worst")
    limits = {"overshoot": max_overshoot, "chatter": max_chatter}
    t0 = time.time()
    say = progress or (lambda msg: None)
    scheme = resolve_scheme(controller)
    config = Config.of(config).with_overrides({"metrics.jerk_bandwidth": 20.0})
    config.validate()
    scheme.validate(config)
    terms = parse_objective(objective)
    if not (budget > 0):
        raise TwinrotorInputError(f"--budget {budget!r}: must be a positive number of seconds")
    if max_evaluations is not None and (isinstance(max_evaluations, bool) or not isinstance(
            max_evaluations, (int, np.integer)) or max_evaluations < 6):
        raise TwinrotorInputError(f"--max-evaluations {max_evaluations!r}: must be a whole number "
                                  "of at least 6 (the start and one generation of 5 points)")
    check_search(disturbances, max_saturation, seed)
    params = [p for p in scheme.params if p.tunable]
    if not params:
        raise TwinrotorInputError(f"{scheme.name} marks no parameter tunable")
    keys = tuple(p.key for p in params)
    start = {k: float(config.value(k)) for k in keys}
    center = dict(start)  # the middle of the search range
    if center.get("afc.inertia_scale") == 0:  # 0 means the crude IN: search around its ratio
        J = config.plant.inertia(config.value("sim.theta0"))
        center["afc.inertia_scale"] = float(config.plant.J_p / J[0])
    lo, hi = [], []
    for p in params:
        v = center[p.key]
        a, b = (v * RANGE[0], v * RANGE[1]) if v > 0 else (1e-3, 1.0)
        if p.lo is not None:
            a = max(a, p.lo + (1e-9 if p.lo_open else 0.0))
        if p.hi is not None:
            b = min(b, p.hi - (1e-9 if p.hi_open else 0.0))
        if p.key == "afc.inertia_scale":  # inside the AFC's stable range (twinrotor margins)
            a, b = max(a, 0.05), min(b, 1.95)
        lo.append(math.log(a))
        hi.append(math.log(b))
    if max_evaluations is not None and population is None:  # several generations within it
        population = min(POPSIZE * len(keys), max(5, (max_evaluations - 1) // 5))
    tune_work(disturbances, draws, len(keys), config)  # before any configuration is built
    scenarios = _scenarios(config, disturbances, draws, spread)
    ev = _Evaluator(scheme, config, keys, terms, scenarios, max_saturation, workers, backend,
                    limits, aggregate)
    f = lambda X: ev(np.exp(X))  # noqa: E731  (the search runs on log values)
    obj0 = float(ev(np.array([[start[k] for k in keys]]))[0])
    say(f"tune: {scheme.name}, {len(keys)} parameters, {len(scenarios)} scenarios per point; "
        f"objective at the start {obj0:.6g}")
    settings = {"controller": scheme.name, "keys": keys, "objective": objective,
                "disturbances": list(disturbances), "draws": draws, "spread": list(spread),
                "max_saturation": max_saturation, "seed": seed, "config": config.overrides(),
                "limits": limits, "aggregate": aggregate}
    digest = hashlib.sha256(json.dumps(settings, sort_keys=True, default=str).encode()).hexdigest()
    history, init = [], None
    out = Path(out) if out else None
    if out is not None:
        init, history = _resume(out, digest, len(keys))
        if init is not None:
            say(f"tune: resuming from generation {len(history)} in {out}")

    def callback(r):
        history.append((len(history) + 1, round(time.time() - t0, 3), float(r.fun)))
        say(f"tune: generation {len(history)}, best {r.fun:.6g} ({time.time() - t0:.0f} s)")
        if out is not None:
            _save_state(out, digest, settings, history, r)

    reserve = 3.0 if out is None else 8.0  # the result files and the figure
    x, fx, _ = optimise(f, lo, hi, budget - (time.time() - t0) - reserve, seed=seed, init=init,
                        callback=callback, x0=np.log([center[k] for k in keys]),
                        max_evaluations=None if max_evaluations is None else max_evaluations - 1,
                        population=population)
    best = {k: float(v) for k, v in zip(keys, np.exp(x))}
    if fx > obj0:  # never return worse than the start
        best, fx = dict(start), obj0
    tuned = config.with_overrides(best)
    feasible = fx < INFEASIBLE
    viol = {} if feasible else violations(ev.records(best), max_saturation, limits)
    check = None
    if held_out:
        hs = _scenarios(config.with_overrides(HELD_OUT), disturbances, draws, spread,
                        mc_seed=HELD_OUT_MC_SEED, seeds=HELD_OUT_SEEDS)
        hev = _Evaluator(scheme, config, keys, terms, hs, max_saturation, workers, backend,
                         limits, aggregate)
        o_start, o_best = hev(np.array([[start[k] for k in keys], [best[k] for k in keys]]))
        check = {"start": float(o_start), "tuned": float(o_best), "scenarios": len(hs),
                 "set": {**HELD_OUT, "random seeds": list(HELD_OUT_SEEDS),
                         "monte_carlo_seed": HELD_OUT_MC_SEED, "draws": draws}}
        say(f"tune: held-out set ({len(hs)} scenarios): objective {o_start:.6g} at the start, "
            f"{o_best:.6g} tuned")
    res = TuneResult(scheme.name, keys, start, best, obj0, fx, history, ev.evaluations,
                     time.time() - t0, tuned, out, feasible, viol, check)
    if out is not None:
        _write(res, out, config, allow_infeasible)
    return res


def _resume(out, digest, n):
    path = out / "state.json"
    if not path.exists():
        return None, []
    try:
        state = loads_json(path.read_text(), str(path))
        pop = np.asarray(state["population"], float)
        ok = state.get("digest") == digest and pop.ndim == 2 and pop.shape[1] == n \
            and np.all(np.isfinite(pop))
    except (OSError, ValueError, KeyError, TypeError):
        ok = False
    if not ok:
        raise TwinrotorInputError(f"{out}: holds a tuning with other settings (or a damaged "
                                  "state.json); use another --out or remove it")
    return pop, [tuple(h) for h in state["history"]]


def _save_state(out, digest, settings, history, r):
    out.mkdir(parents=True, exist_ok=True)
    pop = getattr(r, "population", None)
    if pop is None:
        return
    write_text(out / "state.json", json.dumps({"digest": digest, "settings": settings,
                                               "history": history,
                                               "population": np.asarray(pop).tolist()}, default=str))


def _write(res, out, base, allow_infeasible=False):
    out.mkdir(parents=True, exist_ok=True)
    if res.feasible or allow_infeasible:
        with atomic_path(out / "tuned.toml") as tmp:
            res.config.save(tmp)
            if not res.feasible:
                text = tmp.read_text()
                tmp.write_text("# INFEASIBLE: " + res.failure() + "\n" + text)
    write_text(out / "tune.json", json.dumps({
        "controller": res.controller, "provenance": {"start": base.provenance(),
                                                     "tuned": res.config.provenance()},
        "feasible": res.feasible, "violation": res.violation, "held_out": res.held_out,
        "start": res.start, "tuned": res.best,
        "objective_start": res.objective_start, "objective_tuned": res.objective_best,
        "evaluations": res.evaluations, "seconds": round(res.seconds, 1),
        "history": [{"generation": g, "seconds": s, "objective": o} for g, s, o in res.history],
        "use": f"twinrotor simulate --config {out / 'tuned.toml'} --controller {res.controller}"},
        indent=2))
    _figure(res, base, out / "before_after.png")


def _figure(res, base, path):
    from twinrotor.viz.plots import plt, save_figure

    kinds = ("sine", "pulse", "random")
    fig, axes = plt.subplots(2, len(kinds), figsize=(4.2 * len(kinds), 6.2), squeeze=False,
                             sharex=True)
    for j, kind in enumerate(kinds):
        for cfg, label, ls in ((base, "start", "-"), (res.config, "tuned", "--")):
            tr = simulate(res.controller, cfg.with_overrides({"disturbance.kind": kind,
                                                             "sim.duration": 10.0}))
            for i, sig in enumerate(("theta", "psi")):
                axes[i, j].plot(tr.t, np.degrees(tr[sig]), ls=ls, lw=1.2, label=label)
        for i, name in enumerate(("pitch", "yaw")):
            axes[i, j].set_ylabel(f"{name} angle (deg)")
            axes[i, j].grid(alpha=0.3)
        axes[0, j].set_title(f"{kind} disturbance, 0-10 s", fontsize=9)
        axes[1, j].set_xlabel("Time (s)")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"{res.controller}: objective {res.objective_start:.4g} at the start, "
                 f"{res.objective_best:.4g} tuned")
    return save_figure(fig, path)
