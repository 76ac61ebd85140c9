"""``twinrotor tune``: a scheme's gains optimised through the compiled loop, under a protocol.

:func:`tune_gains` searches the parameters the scheme marks ``tunable`` (for PID-AFC the PID gains of
both axes, ``afc.inertia_scale`` and the AFC's weight) with SciPy's differential evolution
(``scipy.optimize.differential_evolution``, ``vectorized=True``: each generation's whole
population is one batch of compiled runs, on all cores), in the logarithm of each gain within
[``lo``, ``hi``] x its starting value (:data:`RANGE`, or the parameter's own ``tune_range``;
its declared bounds win). A generation has :data:`POPSIZE` points per parameter, so schemes of
any dimension get the same search.

The protocol (:class:`Protocol`) every candidate is held to:

- **the measurement chain** (default on; ``--ideal-sensors`` drops it): every scheme reads the
  rig's encoders through one rate estimator with a derivative filter
  (:data:`twinrotor.rig.MEASUREMENT`; a key the configuration sets itself keeps its value);
- **robustness** of the exact discrete loop at the pitch reference
  (:func:`twinrotor.analysis.robustness.robustness`): a stable linearised loop, peak
  sensitivity Ms <= ``max_ms`` and disk margin >= ``min_disk_margin`` on both axes, noise-to-
  control gain ||K S||inf <= ``max_noise_gain`` (V/rad);
- **the step** (each plant's undisturbed run, simulated with the others): both axes settled (the
  error RMS over the final ``sim.sse_window`` seconds, :data:`SETTLE_WINDOW` by default, within
  the settling band) and an overshoot at most ``max_overshoot``;
- **every run**: no divergence, a saturation fraction at most ``max_saturation`` and a voltage
  chatter at most ``max_chatter``.

Every constraint is graded (:func:`violations`, :func:`robust_violations`): its violation grows
with how far it is missed, so the search can climb towards feasibility. A point that breaks a
robustness constraint scores :data:`NOT_ROBUST` + its violation and is not simulated; one that
breaks a constraint of the runs scores :data:`INFEASIBLE` + its violation; a feasible point
scores its objective. The objective (:func:`parse_objective`) is a weighted sum of metric names,
each summed over the two axes, averaged over the scenarios: the disturbances (default sine,
pulse and random, the random one over :data:`SEEDS` seeds) times the nominal plant and ``draws``
Monte-Carlo plants, each plant and disturbance weighted alike (the random seeds share their
disturbance's weight). Default (:data:`DEFAULT_OBJECTIVE`): ``dist_error``, the
disturbance-induced error (mean over the axes of the RMS over time of the disturbed minus the
undisturbed angle; each plant's undisturbed run is simulated too), the score that ``twinrotor
compare`` ranks. When no point of the search meets the constraints, the result says so
(``feasible`` False, the failing constraints and the best violation): ``twinrotor tune`` then
exits 1 naming them and writes no ``tuned.toml`` unless ``--allow-infeasible`` (which marks the
file as infeasible in its first line).

The search stops at the time ``budget`` (s), after ``max_evaluations`` points (the start
included; a generation that would exceed it is not started) or when it converges; every
generation is written to ``out/state.json`` (the population, the history, and a digest of the
settings), so a run started again with the same settings resumes from the last generation, and
one with other settings refuses the directory. Results: ``out/tuned.toml`` (``twinrotor simulate
--config out/tuned.toml``: the starting configuration's own values, the protocol's measurement
chain, listed in its header, and the tuned keys), ``out/tune.json`` (gains, objective before
and after, the robustness of both, parameters at a search bound, history) and
``out/before_after.png``.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import hashlib
import json
import math
import re
import time
from pathlib import Path

import numpy as np

from twinrotor.closed_loop import closed_loop, simulate
from twinrotor.codegen.loop import compiled_loop, default_threads
from twinrotor.codegen.run import compiled_run
from twinrotor.controllers.user import is_scheme_file, resolve_scheme
from twinrotor.errors import TwinrotorInputError
from twinrotor.limits import Work, check_work, loads_json
from twinrotor.metrics import metric_columns
from twinrotor.outdir import atomic_path, write_text
from twinrotor.params import Config
from twinrotor.result import CHATTER_V
from twinrotor.rig import measurement_overrides, measurement_text

__all__ = ["tune_gains", "TuneResult", "Protocol", "parse_objective", "check_search",
           "DEFAULT_OBJECTIVE", "evaluate", "optimise", "tune_work", "score", "violations",
           "robust_violations", "POPSIZE", "OUTPUT_FILES", "INFEASIBLE", "NOT_ROBUST", "INVALID",
           "MAX_MS", "MIN_DISK_MARGIN", "MAX_NOISE_GAIN", "SETTLE_WINDOW", "MAX_OVERSHOOT",
           "HELD_OUT", "HELD_OUT_SEEDS", "TRAINING_SEEDS", "RANGE", "objective_text",
           "held_out_text", "objective_value", "scenarios", "Scenario", "dist_errors", "needs_trajectories"]

#: The names tune writes in its directory (:class:`twinrotor.outdir.OutputDir`); state.json.tmp:
#: left by earlier versions.
OUTPUT_FILES = ("tuned.toml", "tune.json", "before_after.png", "state.json", "state.json.tmp")

DEFAULT_OBJECTIVE = "dist_error"
SEEDS = 3
#: The random disturbance's seeds of the search (``SEEDS`` of them) and of the held-out check.
TRAINING_SEEDS = tuple(range(SEEDS))
HELD_OUT_SEEDS = (100, 101, 102, 103, 104)
#: The held-out signals, other than the search's (the defaults: 0.08 Hz, 2 s, 1 s).
HELD_OUT = {"disturbance.sine_frequency": 0.13, "disturbance.pulse_period": 2.7,
            "disturbance.pulse_delay": 1.6}
#: The Monte-Carlo draws of the held-out check use this seed (the search's: ``mc_seed`` 0).
HELD_OUT_MC_SEED = 1
#: Default limit of the overshoot constraint (%).
MAX_OVERSHOOT = 25.0
#: Defaults of the robustness constraints: the classical bound Ms <= 2 (a gain margin of at
#: least 6 dB and a phase margin of at least 29 deg), a balanced disk margin of at least 0.5
#: (simultaneous gain changes of -4.4 to +4.4 dB and phase changes of +/-28 deg), and a
#: noise-to-control gain of at most 15,000 V/rad: one count of the rig's pitch encoder
#: (2 pi / 4096 rad) then moves the voltage by at most 23 V at any frequency, inside the 24 V
#: amplifier (the yaw encoder's count, 2 pi / 8192, by at most 11.5 V of its 15 V). Table 4's
#: PID with the chain's derivative filter: Ms 1.42 / 1.25, disk margins 1.03 / 1.27, 2,181 V/rad.
MAX_MS = 2.0
MIN_DISK_MARGIN = 0.5
MAX_NOISE_GAIN = 15000.0
#: The settled constraint's final stretch (s): the error RMS over it within the settling band.
SETTLE_WINDOW = 5.0
#: Points per parameter in a generation of the differential evolution (SciPy's ``popsize``).
POPSIZE = 6
#: Search range of a gain: its starting value times [lo, hi] (log-uniform).
RANGE = (0.25, 4.0)
_AX = ("pitch", "yaw")
_SIG = ("theta", "psi")


@dataclasses.dataclass(frozen=True)
class Protocol:
    """The conditions :func:`tune_gains` holds every candidate to (module docstring), and
    ``twinrotor compare`` every scheme.

    Attributes
    ----------
    sensors : bool
        The common measurement chain (:data:`twinrotor.rig.MEASUREMENT`); False: the
        configuration's own sensors (the defaults' are ideal: ``--ideal-sensors``).
    max_ms, min_disk_margin, max_noise_gain : float or None
        Bounds of the robustness constraints (None: no such constraint). ``max_noise_gain`` in
        V/rad.
    settle_window : float
        The final stretch of the settled constraint (s), ``sim.sse_window`` unless the
        configuration sets it.
    """

    sensors: bool = True
    max_ms: float | None = MAX_MS
    min_disk_margin: float | None = MIN_DISK_MARGIN
    max_noise_gain: float | None = MAX_NOISE_GAIN
    settle_window: float = SETTLE_WINDOW

    def __post_init__(self):
        # a balanced disk margin alpha = 1 / max |S - 1/2| is at most 2 wherever S reaches 0 or
        # 1 (integral action at zero frequency, a loop gain that vanishes): a bound of 2 or more
        # is one no loop with an integrator meets
        for name, v, lo, hi, off in (("--max-ms", self.max_ms, 1.0, math.inf, "inf"),
                                     ("--min-disk-margin", self.min_disk_margin, 0.0, 2.0, "0"),
                                     ("--max-noise-gain", self.max_noise_gain, 0.0, math.inf,
                                      "inf")):
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))
                                  or not math.isfinite(v) or not lo < v < hi):
                within = f"above {lo:g}" if hi == math.inf else f"in ({lo:g}, {hi:g})"
                raise TwinrotorInputError(f"{name} {v!r}: must be a finite number {within} "
                                          f"({off}: no such constraint)")
        if not (isinstance(self.settle_window, (int, float)) and self.settle_window >= 0):
            raise TwinrotorInputError(f"settle_window {self.settle_window!r}: seconds >= 0")

    @property
    def robust(self) -> bool:
        """Whether any robustness constraint is on."""
        return any(v is not None for v in (self.max_ms, self.min_disk_margin,
                                           self.max_noise_gain))

    def apply(self, config: Config) -> Config:
        """``config`` under the protocol: the measurement chain (unless ``sensors`` is False)
        and the settled constraint's window, each only where ``config`` does not set the key."""
        over = measurement_overrides(config) if self.sensors else {}
        if "sim.sse_window" not in config.overrides():
            window = min(self.settle_window, 0.5 * config.value("sim.duration"))
            over["sim.sse_window"] = float(window)
        return config.with_overrides(over) if over else config

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)

    def lines(self, config: Config) -> list:
        """The protocol as Markdown bullet lines (its configuration's chain)."""
        def bound(v, fmt):
            return "none" if v is None else fmt.format(v)
        return [f"- measurement chain: {measurement_text(config)}"
                + ("" if self.sensors else " (--ideal-sensors)"),
                f"- robustness of the exact discrete loop at the pitch reference "
                f"({math.degrees(config.value('sim.ref_pitch')):g} deg): a stable linearised "
                f"loop, Ms <= {bound(self.max_ms, '{:g}')}, disk margin >= "
                f"{bound(self.min_disk_margin, '{:g}')} (both axes, each broken at its plant "
                f"input with the other closed), noise-to-control gain ||K S||inf <= "
                f"{bound(self.max_noise_gain, '{:,.0f} V/rad')}",
                f"- the step (the undisturbed run): both axes settled (error RMS over the final "
                f"{config.value('sim.sse_window'):g} s within the "
                f"{100 * config.value('sim.settle_band'):g} % band of the step), overshoot <= "
                f"{MAX_OVERSHOOT:g} %",
                f"- every run: no divergence, saturation <= 5 % of the samples, voltage chatter "
                f"<= {CHATTER_V:g} V RMS",
                "- each violation graded: the penalty grows with how far a constraint is missed "
                "(a point that breaks a robustness constraint is not simulated)"]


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
    #: the protocol, the points per generation, the robustness of the start and of the result
    #: (:meth:`twinrotor.analysis.robustness.Robustness.as_dict`, None: not analysable)
    protocol: dict = dataclasses.field(default_factory=dict)
    population: int = 0
    robustness: dict = dataclasses.field(default_factory=dict)
    #: ``[(key, "lower" | "upper", factor of the start)]``: tuned values at an edge of the search
    at_bound: list = dataclasses.field(default_factory=list)
    #: the starting configuration the result file builds on (the protocol's chain included)
    base: Config | None = None
    #: how to name the scheme to ``--controller`` (its file's path for a scheme from a file)
    spec: str = ""

    #: whether a search ran (False: the start alone was evaluated)
    searched: bool = True
    #: the training disturbances
    disturbances: tuple = ("sine", "pulse", "random")

    @property
    def generations(self) -> int:
        """Populations evaluated: the first one (a Latin hypercube holding the start) and each
        generation evolved from it (0 without a search)."""
        return len(self.history) + 1 if self.searched else 0

    def failure(self) -> str:
        """One line naming the constraints no candidate met, with the best violation."""
        parts = [f"{_WHAT.get(k, k)} (best violation {v:.4g})" for k, v in self.violation.items()]
        return (f"tune: no candidate of {self.evaluations} met the constraints: "
                + "; ".join(parts))

    def bound_text(self) -> str:
        """One line naming the parameters at a search bound ("" when none)."""
        if not self.at_bound:
            return ""
        return ("at the search bound (widen it with --set KEY=VALUE as a new start): "
                + ", ".join(f"{k} ({side}, {f:g} x its start)" for k, side, f in self.at_bound))


_WHAT = {"diverged": "no divergence",
         "settled": "both axes settled (error RMS over the final sim.sse_window within the band)",
         "saturation": "saturation fraction at most --max-saturation",
         "overshoot": "overshoot at most --max-overshoot",
         "chatter": "voltage chatter at most --max-chatter",
         "linear_unstable": "a stable linearised loop",
         "ms": "peak sensitivity at most --max-ms",
         "disk_margin": "disk margin at least --min-disk-margin",
         "noise_gain": "noise-to-control gain at most --max-noise-gain",
         "not_analysable": "a loop the linear analysis can take"}


def parse_objective(text: str):
    """``[(weight, metric), ...]`` of ``"w1*name1 + name2 - w3*name3"``; names are metric outputs
    (summed over the axes, e.g. ``itae``), full columns (``pitch_itae``), ``effort_rms`` (the RMS
    voltage) or ``dist_error`` (the disturbance-induced error, the mean over the axes)."""
    if not isinstance(text, str) or not text.strip():
        raise TwinrotorInputError("--objective: empty; e.g. 'dist_error' or 'itae + 0.001*jerk_rms'")
    cols = set(metric_columns())
    valid = {c.split("_", 1)[1] for c in cols if c.startswith("pitch_")} | {"effort_rms",
                                                                            "dist_error"}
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
    if not any(w > 0 for w, _ in terms):
        raise TwinrotorInputError(f"--objective {text!r}: no term with a positive weight, so "
                                  "the search would maximise the errors; the objective is "
                                  "minimised (e.g. 'dist_error', 'itae - 0.1*overshoot')")
    return terms


def tune_work(disturbances, draws: int, n_params: int, config: Config,
              population: int | None = None) -> Work:
    """The work of one generation (:mod:`twinrotor.limits`), refused over the limit: its
    ``population`` (default :data:`POPSIZE` x ``n_params``) points x the scenarios per point (the
    disturbances, random over :data:`SEEDS` seeds, and the undisturbed run, x the nominal and
    ``draws`` Monte-Carlo plants)."""
    per_point = (sum(SEEDS if k == "random" else 1 for k in disturbances)
                 + ("none" not in disturbances)) * (1 + int(draws))
    points = int(population or POPSIZE * n_params)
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


@dataclasses.dataclass(frozen=True)
class Scenario:
    """One run of an evaluation: its configuration, disturbance kind and seed, the plant (0:
    nominal, j: draw j) and whether it is the undisturbed run added for the disturbance-induced
    error only (``aux``: constraints apply to it, the objective's other terms do not)."""

    config: Config
    kind: str
    seed: int
    plant: int
    aux: bool = False


def scenarios(config, disturbances, draws=0, spread=(), mc_seed=0, seeds=TRAINING_SEEDS,
              calm: bool = False) -> list:
    """The :class:`Scenario` list an objective averages over: per plant (the nominal, then
    ``draws`` Monte-Carlo plants of ``numpy.random.default_rng([mc_seed, j])``, the draws of
    ``twinrotor sweep``), each disturbance (random over ``seeds``); with ``calm``, each plant's
    undisturbed run too (first; ``aux`` unless ``none`` is one of the disturbances)."""
    from twinrotor.analysis.robustness import spread_draws

    plants = [{}] + spread_draws(spread, draws, mc_seed)
    out = []
    for p, over in enumerate(plants):
        base = config.with_overrides(over) if over else config
        if calm and "none" not in disturbances:
            out.append(Scenario(base.with_overrides({"disturbance.kind": "none",
                                                     "disturbance.seed": 0}), "none", 0, p, True))
        for kind in disturbances:
            for s in (seeds if kind == "random" else (0,)):
                out.append(Scenario(base.with_overrides({"disturbance.kind": kind,
                                                         "disturbance.seed": s}), kind, s, p))
    return out


def _scenarios(config, disturbances, draws, spread, mc_seed=0, seeds=TRAINING_SEEDS):
    """The configurations of :func:`scenarios` (without the undisturbed runs)."""
    return [s.config for s in scenarios(config, disturbances, draws, spread, mc_seed, seeds)]


def needs_trajectories(terms) -> bool:
    """Whether an objective needs each run's angles (the disturbance-induced error does)."""
    return any(name == "dist_error" for _, name in terms)


def dist_errors(records, scens, angles) -> None:
    """Add ``pitch_dist_error``, ``yaw_dist_error`` (rad) to every disturbed record: the RMS over
    time of its angles minus those of its plant's undisturbed run (``angles``: per scenario the
    (2, N) logged theta, psi); NaN if either run diverged."""
    calm = {s.plant: i for i, s in enumerate(scens) if s.kind == "none"}
    for i, s in enumerate(scens):
        if s.kind == "none":
            records[i].update(pitch_dist_error=0.0, yaw_dist_error=0.0)
            continue
        c = calm[s.plant]
        bad = records[i]["diverged"] or records[c]["diverged"]
        for a, ax in enumerate(_AX):
            records[i][f"{ax}_dist_error"] = (math.nan if bad else float(
                np.sqrt(np.mean((angles[i][a] - angles[c][a]) ** 2))))


class _Evaluator:
    """The objective of parameter points: the robustness check, then one batch of compiled runs
    (logged runs when the objective needs the angles) per call."""

    def __init__(self, scheme, config, keys, terms, scens, max_saturation, workers, backend,
                 limits=None, aggregate="mean", protocol=None):
        self.scheme, self.config = scheme, config
        self.loop = closed_loop(scheme, config)
        self.traj = needs_trajectories(terms)
        self.backend = backend
        self.run1 = compiled_run(self.loop) if (self.traj and backend == "c") else None
        self.runner = None if self.traj else compiled_loop(self.loop, backend)
        self.keys, self.terms, self.max_sat = keys, terms, max_saturation
        self.workers = int(workers or default_threads())
        self.limits, self.aggregate = limits, aggregate
        self.protocol = protocol if protocol is not None else Protocol(
            sensors=False, max_ms=None, min_disk_margin=None, max_noise_gain=None)
        self.robust = self.protocol.robust
        self.scens = scens
        self.duration = config.value("sim.duration")
        self.P0 = np.array([self.loop.vector(s.config) for s in scens])
        # a key enters P directly when changing it changes its own entry only; otherwise (e.g.
        # afc.inertia_scale, read through the derived IN) the rows are rebuilt from the config
        self.idx = {}
        ref = self.P0[0]
        for k in keys:
            v = float(scens[0].config.value(k))
            moved = self.loop.vector(scens[0].config.with_overrides({k: v * 1.01 + 1e-3})) != ref
            if k in self.loop.P and list(np.nonzero(moved)[0]) == [self.loop.P.index(k)]:
                self.idx[k] = self.loop.P.index(k)
        self.derived = [k for k in keys if k not in self.idx]
        self.evaluations = 0

    def rows(self, values):
        """The P rows of one point (every scenario)."""
        if self.derived:
            over = dict(zip(self.keys, values))
            return np.array([self.loop.vector(s.config.with_overrides(over)) for s in self.scens])
        P = self.P0.copy()
        for k, v in zip(self.keys, values):
            P[:, self.idx[k]] = v
        return P

    def robustness(self, values):
        """:func:`twinrotor.analysis.robustness.robustness` of one point on the nominal plant."""
        from twinrotor.analysis.robustness import robustness  # python-control: when a run needs it

        return robustness(self.config.with_overrides(dict(zip(self.keys, values))), self.scheme)

    def robust_violation(self, values):
        """{constraint: violation} of the robustness constraints (empty: met); None when the
        point is refused as a configuration."""
        try:
            rob = self.robustness(values)
        except TwinrotorInputError:
            return None
        return robust_violations(rob, self.protocol)

    def _run(self, P):
        """(records, angles) of the rows of ``P``: the metric records and, with ``traj``, each
        run's logged theta and psi (2, N)."""
        if not self.traj:
            Z = self.runner.run(P, self.workers)
            return [self.loop.metrics_of(z, p) for z, p in zip(Z, P)], None
        names = self.loop.log_names
        rows = [names.index(s) for s in _SIG]

        def one(p):
            z, log = self.run1.run(p, log=True) if self.run1 is not None else self.loop.run(
                p, log=True)
            return self.loop.metrics_of(z, p), np.array(log[rows])

        if self.run1 is not None and self.workers > 1:
            with concurrent.futures.ThreadPoolExecutor(self.workers) as ex:
                out = list(ex.map(one, P))
        else:
            out = [one(p) for p in P]
        return [r for r, _ in out], [a for _, a in out]

    def records(self, point: dict) -> list:
        """The metric records of one point ``{key: value}`` on every scenario (with
        ``*_dist_error`` when the objective needs it)."""
        recs, angles = self._run(self.rows([point[k] for k in self.keys]))
        if angles is not None:
            dist_errors(recs, self.scens, angles)
        return recs

    def violation_of(self, point: dict) -> dict:
        """The failing constraints of one point: the robustness ones if any fails, else those of
        the runs."""
        values = [point[k] for k in self.keys]
        if self.robust:
            rv = self.robust_violation(values)
            if rv is None:
                return {"not_analysable": 1.0}
            if rv:
                return rv
        return violations(self.records(point), self.max_sat, self.limits, self.duration,
                          self.scens)

    def __call__(self, points):
        """Objective of each point (rows of ``points``); a point the scheme refuses (e.g. the
        self-tuner's ``st.kp_min`` above its ``st.kp_max``) scores :data:`INVALID`."""
        points = np.atleast_2d(points)
        self.evaluations += len(points)
        out = np.full(len(points), INVALID)
        blocks, ok = [], []
        for i, p in enumerate(points):
            try:
                rows = self.rows(p)
            except TwinrotorInputError:
                continue
            if self.robust:
                rv = self.robust_violation(p)
                if rv is None:
                    continue
                if rv:  # not simulated: the cheap constraints first
                    out[i] = NOT_ROBUST + sum(rv.values())
                    continue
            blocks.append(rows)
            ok.append(i)
        if not ok:
            return out
        recs, angles = self._run(np.vstack(blocks))
        n = len(self.scens)
        for b, i in enumerate(ok):
            rr = recs[b * n:(b + 1) * n]
            if angles is not None:
                dist_errors(rr, self.scens, angles[b * n:(b + 1) * n])
            out[i] = score(rr, self.terms, self.max_sat, self.duration, self.limits,
                           self.aggregate, self.scens)
        return out


#: An objective at least this is a point that breaks a constraint of the runs (1e6 + its
#: violation).
INFEASIBLE = 1e6
#: An objective at least this is a point that breaks a robustness constraint (not simulated).
NOT_ROBUST = 1.5e6
#: The objective of a point the scheme refuses as a configuration (worse than any violation
#: of a run: the search leaves it first).
INVALID = 2e6


def violations(records, max_saturation, limits=None, duration=None, scens=None) -> dict:
    """``{constraint: violation}`` of metric records, the constraints that fail only, each graded:

    - ``diverged``: per diverged scenario 10 + 10 (1 - t_diverged / ``duration``) (an earlier
      divergence is worse; 20 without a time);
    - ``settled``: per axis the excess of ``settle_rms`` (the error RMS over the final
      ``sim.sse_window`` in band widths) over 1 (a record without it: 1 per axis not settled);
    - ``saturation``: the saturation fractions above ``max_saturation``, summed;
    - with ``limits`` = ``{"overshoot": %, "chatter": V}``: ``overshoot`` (the excess over the
      limit in units of 100 %) and ``chatter`` (the RMS voltage chatter over the limit, V).

    With ``scens`` (:class:`Scenario`, one per record), ``settled`` and ``overshoot`` are those
    of the step: of the undisturbed runs only (a disturbance still acting at the end of a run is
    no failure to settle, and its excursions are the objective's business).
    """
    limits = {"overshoot": MAX_OVERSHOOT, "chatter": CHATTER_V} if limits is None else limits
    v = {"diverged": 0.0, "settled": 0.0, "saturation": 0.0, "overshoot": 0.0, "chatter": 0.0}
    for j, r in enumerate(records):
        step = scens is None or scens[j].kind == "none"
        if r["diverged"]:
            t = r.get("t_diverged", math.nan)
            late = min(max(t / duration, 0.0), 1.0) if duration and t == t else 0.0
            v["diverged"] += 10.0 + 10.0 * (1.0 - late)
            continue
        for a in _AX:
            sr = r.get(f"{a}_settle_rms")
            if not step:
                pass
            elif sr is None:
                v["settled"] += 0.0 if r[f"{a}_settled"] else 1.0
            elif sr == sr:  # NaN: no step to settle
                v["settled"] += max(0.0, sr - 1.0)
            v["saturation"] += max(0.0, r[f"{a}_saturation_fraction"] - max_saturation)
            os_ = r[f"{a}_overshoot"]
            if step and limits.get("overshoot") is not None and os_ == os_:  # NaN: no step
                v["overshoot"] += max(0.0, os_ - limits["overshoot"]) / 100.0
            if limits.get("chatter") is not None:
                v["chatter"] += max(0.0, r[f"{a}_voltage_chatter_rms"] - limits["chatter"])
    return {k: x for k, x in v.items() if x > 0}


def robust_violations(rob, protocol: Protocol) -> dict:
    """``{constraint: violation}`` of a :class:`~twinrotor.analysis.robustness.Robustness`
    under ``protocol``, the failing ones only, graded: ``linear_unstable`` 1 + 100 (spectral
    radius - 1); per axis ``ms`` the relative excess Ms / max_ms - 1 and ``disk_margin`` the
    relative shortfall 1 - alpha / min_disk_margin, summed; ``noise_gain`` the relative excess
    ||K S||inf / max_noise_gain - 1."""
    if not rob.stable:
        return {"linear_unstable": 1.0 + 100.0 * (rob.spectral_radius - 1.0)}
    v = {"ms": 0.0, "disk_margin": 0.0, "noise_gain": 0.0}
    if protocol.max_ms is not None:
        v["ms"] = sum(max(0.0, m / protocol.max_ms - 1.0) for m in rob.peak_sensitivity)
    if protocol.min_disk_margin is not None:
        v["disk_margin"] = sum(max(0.0, 1.0 - d / protocol.min_disk_margin)
                               for d in rob.disk_margin)
    if protocol.max_noise_gain is not None:
        v["noise_gain"] = max(0.0, rob.noise_gain / protocol.max_noise_gain - 1.0)
    return {k: x for k, x in v.items() if x > 0}


def score(records, terms, max_saturation, duration, limits=None, aggregate="mean", scens=None):
    """The objective of metric records (module docstring); :data:`INFEASIBLE` + violation if a
    constraint of the runs fails. ``aggregate``: each term's ``mean`` over the scenarios, or its
    ``worst`` (largest); with ``scens`` (:class:`Scenario`, one per record) the mean is over the
    plants of the mean over the disturbances of the mean over their seeds, ``dist_error`` skips
    the undisturbed runs and the other terms the runs added for it (``aux``)."""
    viol = sum(violations(records, max_saturation, limits, duration, scens).values())
    if viol > 0:
        return INFEASIBLE + viol
    total = objective_value(records, terms, duration, aggregate, scens)
    return total if math.isfinite(total) else INFEASIBLE + 1.0


def objective_value(records, terms, duration, aggregate="mean", scens=None) -> float:
    """The objective's weighted sum of :func:`score` without the constraints: what a feasible
    point scores, and what ``twinrotor compare`` ranks on its held-out set."""
    total = 0.0
    for w, name in terms:
        vals, groups = [], []
        for j, r in enumerate(records):
            s = scens[j] if scens is not None else None
            if name == "dist_error":
                if s is not None and s.kind == "none":
                    continue
                if "pitch_dist_error" not in r:
                    raise TwinrotorInputError("dist_error needs the undisturbed runs "
                                              "(twinrotor.engines.tune.dist_errors)")
                v = 0.5 * (r["pitch_dist_error"] + r["yaw_dist_error"])
            else:
                if s is not None and s.aux:
                    continue
                if name == "effort_rms":
                    v = sum(math.sqrt(r[f"{a}_control_energy"] / duration) for a in _AX)
                elif name in r:
                    v = float(r[name])
                else:
                    v = sum(float(r[f"{a}_{name}"]) for a in _AX)
            vals.append(v)
            groups.append((s.plant, s.kind) if s is not None else (0, j))
        if not vals:
            raise TwinrotorInputError(f"--objective term {name}: no scenario it applies to "
                                      "(dist_error needs a disturbance other than none)")
        if aggregate == "worst":
            agg = float(np.max(vals))
        elif scens is None:
            agg = float(np.mean(vals))
        else:
            agg = _nested_mean(vals, groups)
        total += w * agg
    return total


def _nested_mean(vals, groups):
    """The mean over plants of the mean over kinds of the mean over the values of each."""
    by = {}
    for v, (p, k) in zip(vals, groups):
        by.setdefault(p, {}).setdefault(k, []).append(v)
    return float(np.mean([np.mean([np.mean(x) for x in kinds.values()])
                          for kinds in by.values()]))


def _evaluation_config(config, protocol):
    """The configuration a tuning evaluates: ``config`` under ``protocol`` (:meth:`Protocol.apply`)
    with the jerk band-limited at 20 Hz (unless ``config`` sets it)."""
    cfg = protocol.apply(config)
    if "metrics.jerk_bandwidth" not in cfg.overrides():
        cfg = cfg.with_overrides({"metrics.jerk_bandwidth": 20.0})
    return cfg


def evaluate(controller, config, objective=DEFAULT_OBJECTIVE, disturbances=("sine", "pulse", "random"),
             draws=0, spread=(), max_saturation=0.05, limits=None, aggregate="mean",
             protocol: Protocol | None = None, seeds=TRAINING_SEEDS, mc_seed=0) -> float:
    """The objective of ``config`` recomputed by :func:`twinrotor.closed_loop.simulate` (one run
    at a time, the CasADi VM; the robustness constraints by the same analysis): an independent
    check of what :func:`tune_gains` reports."""
    protocol = Protocol() if protocol is None else protocol
    config = _evaluation_config(Config.of(config), protocol)
    terms = parse_objective(objective)
    if protocol.robust:
        from twinrotor.analysis.robustness import robustness

        rv = robust_violations(robustness(config, controller), protocol)
        if rv:
            return NOT_ROBUST + sum(rv.values())
    traj = needs_trajectories(terms)
    scens = scenarios(config, disturbances, draws, spread, mc_seed, seeds, calm=True)
    runs = [simulate(controller, s.config, log=traj) for s in scens]
    recs = [r.metrics for r in runs]
    if traj:
        dist_errors(recs, scens, [np.array([r[s] for s in _SIG]) for r in runs])
    return score(recs, terms, max_saturation, config.value("sim.duration"), limits, aggregate,
                 scens)


def optimise(f, lo, hi, budget, popsize=POPSIZE, seed=0, init=None, callback=None, maxiter=1000,
             x0=None, max_evaluations=None, population=None):
    """Differential evolution of the batch objective ``f`` (points as rows) on the box [lo, hi]
    until ``budget`` seconds, ``max_evaluations`` points (a generation that would not fit is not
    started), convergence or a ``callback`` (called with each generation's result) that returns
    True, ``x0`` in the first population; returns ``(x, fx, nit)``.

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
        if callback is not None and callback(intermediate_result):
            return True  # the caller has what it needs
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
               aggregate: str = "mean", held_out: bool = True, protocol: Protocol | None = None,
               until_feasible: bool = False) -> TuneResult:
    """Tune a scheme's tunable parameters through the compiled loop, under a protocol.

    SciPy's differential evolution searches the parameters the scheme declares ``tunable=True``, in
    log scale within 0.25-4 times their starting value (or their own ``tune_range``) and their
    declared range; each generation is one batch of compiled runs over the disturbances and plants
    (the scenarios of :mod:`twinrotor.engines.tune`). A candidate counts only if it meets the protocol's
    robustness constraints and, in every run, is stable, settles both axes, saturates at most
    ``max_saturation`` of the samples, overshoots at most ``max_overshoot`` and chatters at most
    ``max_chatter``; each constraint is graded (module docstring).

    Parameters
    ----------
    controller : str or Scheme
        The scheme to tune (a registered name, a user file or a Scheme).
    config : Config or mapping, optional
        The starting configuration (its values are the start of the search). Default: the
        defaults.
    objective : str, default "dist_error"
        An expression over the per-axis metric names (summed over both axes) and
        ``dist_error`` (the disturbance-induced error, mean of the axes), e.g.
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
        Threads of the compiled runs (default: all cores).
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
        Points per generation (default :data:`POPSIZE` x the number of parameters; with
        ``max_evaluations`` at most a 25th of it, at least 5).
    max_overshoot : float or None, default 25.0
        Largest overshoot (%) of either axis; None drops the constraint.
    max_chatter : float or None, default 1.0
        Largest RMS voltage chatter (V; the warnings' :data:`twinrotor.result.CHATTER_V`); None
        drops the constraint.
    aggregate : {"mean", "worst"}, default "mean"
        Each objective term's mean over the scenarios (disturbances x plants), or its worst.
    held_out : bool, default True
        Score the start and the result afterwards on the held-out set (:data:`HELD_OUT`,
        :data:`HELD_OUT_SEEDS`, other Monte-Carlo plants; the same disturbances), in
        ``result.held_out``.
    protocol : Protocol, optional
        The measurement chain and the robustness bounds (default :class:`Protocol`: the chain,
        Ms <= 2, disk margin >= 0.5, noise gain <= 15,000 V/rad).
    until_feasible : bool, default False
        Stop after the first generation (or the start) that holds a feasible point: the question
        "does the protocol admit the scheme?" answered cheaply.

    Returns
    -------
    TuneResult
        The start and the tuned values (``best``), their objectives, the search history, the
        tuned configuration (``config``), ``feasible`` and, when infeasible, the best point's
        ``violation``; the parameters at a search bound (``at_bound``); the robustness of the
        start and of the result.

    Raises
    ------
    TwinrotorInputError
        A scheme without tunable parameters, an objective naming an unknown metric, a bad
        disturbance, spread or budget, work over the limit, or an ``out`` directory that is not
        the tool's.

    Examples
    --------
    >>> import twinrotor as tr
    >>> res = tr.tune_gains("pid", budget=60.0)              # doctest: +SKIP
    >>> res.feasible, res.objective_start, res.objective_best  # doctest: +SKIP
    >>> tr.simulate("pid", res.config).metrics["pitch_settle_rms"]  # doctest: +SKIP
    """
    if aggregate not in ("mean", "worst"):
        raise TwinrotorInputError(f"aggregate {aggregate!r}: mean or worst")
    protocol = Protocol() if protocol is None else protocol
    limits = {"overshoot": max_overshoot, "chatter": max_chatter}
    t0 = time.time()
    say = progress or (lambda msg: None)
    scheme = resolve_scheme(controller)
    config = Config.of(config)
    base = protocol.apply(config)  # what tuned.toml builds on
    config = _evaluation_config(config, protocol)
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
    if needs_trajectories(terms) and all(k == "none" for k in disturbances):
        raise TwinrotorInputError("--objective dist_error needs a disturbance other than none")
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
        f_lo, f_hi = p.tune_range or RANGE
        a, b = (v * f_lo, v * f_hi) if v > 0 else (1e-3, 1.0)
        if p.lo is not None:
            a = max(a, p.lo + (1e-9 if p.lo_open else 0.0))
        if p.hi is not None:
            b = min(b, p.hi - (1e-9 if p.hi_open else 0.0))
        if p.key == "afc.inertia_scale":  # inside the AFC's stable range (twinrotor margins)
            a, b = max(a, 0.05), min(b, 1.95)
        lo.append(math.log(a))
        hi.append(math.log(b))
    if population is None:
        population = POPSIZE * len(keys)
        if max_evaluations is not None:  # at least 25 generations within it, when it allows
            population = min(population, max(5, (max_evaluations - 1) // 25))
    tune_work(disturbances, draws, len(keys), config, population)  # before any run is built
    settings = {"controller": scheme.name, "keys": keys, "objective": objective,
                "disturbances": list(disturbances), "draws": draws, "spread": list(spread),
                "max_saturation": max_saturation, "seed": seed, "config": config.overrides(),
                "limits": limits, "aggregate": aggregate, "protocol": protocol.as_dict(),
                "population": population}
    digest = hashlib.sha256(json.dumps(settings, sort_keys=True, default=str).encode()).hexdigest()
    history, init = [], None
    out = Path(out) if out else None
    if out is not None:
        init, history = _resume(out, digest, len(keys))
        # (another tuning's directory refused before the start is evaluated)
    scens = scenarios(config, disturbances, draws, spread, calm=True)
    ev = _Evaluator(scheme, config, keys, terms, scens, max_saturation, workers, backend,
                    limits, aggregate, protocol)
    note = {}
    if protocol.robust:  # a scheme the linear analysis cannot take: said, not silently dropped
        try:
            ev.robustness([start[k] for k in keys])
        except TwinrotorInputError as exc:
            if "afc.substeps" not in str(exc) and "afc.delay" not in str(exc):
                raise
            ev.robust = False
            note["robustness"] = f"not checked: {exc}"
    f = lambda X: ev(np.exp(X))  # noqa: E731  (the search runs on log values)
    obj0 = float(ev(np.array([[start[k] for k in keys]]))[0])
    if until_feasible and obj0 < INFEASIBLE:  # the start is feasible: nothing to search
        max_evaluations = 0
    say(f"tune: {scheme.name}, {len(keys)} parameters, {population} points per generation, "
        f"{len(scens)} runs per point; at the start: {objective_text(obj0)}")
    if out is not None and init is not None:
        say(f"tune: resuming from generation {len(history)} in {out}")

    def callback(r):
        history.append((len(history) + 1, round(time.time() - t0, 3), float(r.fun)))
        say(f"tune: generation {len(history)}, best {objective_text(r.fun)} "
            f"({time.time() - t0:.0f} s)")
        if out is not None:
            _save_state(out, digest, settings, history, r)
        return bool(until_feasible and r.fun < INFEASIBLE)

    reserve = 5.0 if out is None else 12.0  # the held-out check, the result files, the figure
    if max_evaluations == 0:
        x, fx = np.log([start[k] for k in keys]), obj0
    else:
        x, fx, _ = optimise(f, lo, hi, budget - (time.time() - t0) - reserve, seed=seed,
                            init=init, callback=callback, x0=np.log([center[k] for k in keys]),
                            max_evaluations=None if max_evaluations is None
                            else max_evaluations - 1, population=population)
    best = {k: float(v) for k, v in zip(keys, np.exp(x))}
    if fx > obj0:  # never return worse than the start
        best, fx = dict(start), obj0
    feasible = fx < INFEASIBLE
    viol = {} if feasible else ev.violation_of(best)
    at_bound = []  # a tuned value within 0.1 % of the search range of its edge
    for k, a, b in zip(keys, lo, hi):
        v, edge = math.log(best[k]), 1e-3 * (b - a)
        if best[k] != start[k] and (v - a <= edge or b - v <= edge):
            side = "lower" if v - a <= edge else "upper"
            at_bound.append((k, side, round(best[k] / center[k], 4) if center[k] else 0.0))
    rob = {}
    if ev.robust:
        for name, point in (("start", start), ("tuned", best)):
            try:
                rob[name] = ev.robustness([point[k] for k in keys]).as_dict()
            except TwinrotorInputError:
                rob[name] = None
    check = None
    if held_out:
        hs = scenarios(config.with_overrides(HELD_OUT), disturbances, draws, spread,
                       mc_seed=HELD_OUT_MC_SEED, seeds=HELD_OUT_SEEDS, calm=True)
        hev = _Evaluator(scheme, config, keys, terms, hs, max_saturation, workers, backend,
                         limits, aggregate, protocol)
        hev.robust = ev.robust
        o_start, o_best = hev(np.array([[start[k] for k in keys], [best[k] for k in keys]]))
        used = {k: v for k, v in HELD_OUT.items()
                if ("sine" in disturbances and "sine" in k) or ("pulse" in disturbances
                                                                 and "pulse" in k)}
        hset = {**used, "disturbances": list(disturbances), "draws": draws}
        if "random" in disturbances:
            hset["random seeds"] = list(HELD_OUT_SEEDS)
        if draws:
            hset["monte_carlo_seed"] = HELD_OUT_MC_SEED
        check = {"start": float(o_start), "tuned": float(o_best), "scenarios": len(hs),
                 "set": hset, "feasible": bool(o_best < INFEASIBLE)}
        if not check["feasible"]:
            check["violation"] = hev.violation_of(best)
        say(f"tune: held-out set ({len(hs)} runs): {objective_text(o_start)} at the start, "
            f"{objective_text(o_best)} tuned")
    proto = {**protocol.as_dict(), **note, "chain": measurement_text(config)}
    res = TuneResult(scheme.name, keys, start, best, obj0, fx, history, ev.evaluations,
                     time.time() - t0, base.with_overrides(best), out, feasible, viol, check,
                     proto, population, rob, at_bound, base,
                     str(controller) if is_scheme_file(controller) else scheme.name,
                     max_evaluations != 0, tuple(disturbances))
    if out is not None:
        _write(res, out, base, allow_infeasible)
    return res


def held_out_text(hset: dict) -> str:
    """The held-out set of :attr:`TuneResult.held_out` in words (the disturbances it holds)."""
    parts = []
    for k in hset.get("disturbances", ()):
        if k == "sine":
            parts.append(f"sine {hset['disturbance.sine_frequency']:g} Hz")
        elif k == "pulse":
            parts.append(f"pulses every {hset['disturbance.pulse_period']:g} s from "
                         f"{hset['disturbance.pulse_delay']:g} s")
        elif k == "random":
            seeds = hset["random seeds"]
            parts.append(f"random seeds {seeds[0]}-{seeds[-1]}")
        else:
            parts.append(k)
    if hset.get("draws"):
        parts.append(f"{hset['draws']} other Monte-Carlo plants")
    return ", ".join(parts) + ", each with its undisturbed run"


def objective_text(v) -> str:
    """An objective as words: its value, or which constraints' tier and the violation."""
    v = float(v)
    if v >= INVALID:
        return "refused as a configuration"
    if v >= NOT_ROBUST:
        return f"infeasible (robustness violation {v - NOT_ROBUST:.4g})"
    if v >= INFEASIBLE:
        return f"infeasible (violation {v - INFEASIBLE:.4g} in the runs)"
    return f"objective {v:.6g}"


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
            text = tmp.read_text()
            extras = {k: v for k, v in res.config.overrides().items() if k not in res.best}
            head = [f"# twinrotor tune --controller {res.controller}: the tuned keys "
                    + ", ".join(res.keys)]
            if extras:
                head.append("# also set (the starting configuration and the conditions tuned "
                            "under): " + ", ".join(f"{k}={v}" for k, v in extras.items()))
            if not res.feasible:
                head.insert(0, "# INFEASIBLE: " + res.failure())
            tmp.write_text("\n".join(head) + "\n" + text)
    spec = res.spec or res.controller
    write_text(out / "tune.json", json.dumps({
        "controller": res.controller, "provenance": {"start": base.provenance(),
                                                     "tuned": res.config.provenance()},
        "feasible": res.feasible, "violation": res.violation, "held_out": res.held_out,
        "protocol": res.protocol, "robustness": res.robustness, "population": res.population,
        "generations": res.generations,
        "at_bound": [{"key": k, "side": s, "factor_of_start": f} for k, s, f in res.at_bound],
        "start": res.start, "tuned": res.best,
        "objective_start": res.objective_start, "objective_tuned": res.objective_best,
        # in words: a value of 1e6 or more is a constraint's tier plus its violation, no score
        "objective_start_text": objective_text(res.objective_start),
        "objective_tuned_text": objective_text(res.objective_best),
        "evaluations": res.evaluations, "seconds": round(res.seconds, 1),
        "units": TUNE_JSON_UNITS,
        "history": [{"generation": g, "seconds": s, "objective": o} for g, s, o in res.history],
        "use": f"twinrotor simulate --config {out / 'tuned.toml'} --controller {spec}"},
        indent=2, default=str))
    _figure(res, base, out / "before_after.png")


#: The units of tune.json's values (SI; per-axis lists are [pitch, yaw]).
TUNE_JSON_UNITS = {
    "objective_start, objective_tuned, held_out, history.objective": (
        "the objective's own: rad for dist_error (the default), a weighted sum in its terms' "
        "units; 1e6 and above a constraint's tier plus its violation (objective_*_text)"),
    "robustness.*.theta0": "rad", "robustness.*.peak_sensitivity": "- [pitch, yaw]",
    "robustness.*.disk_margin": "- [pitch, yaw]", "robustness.*.noise_gain": "V/rad",
    "robustness.*.noise_gain_rad_s": "rad/s", "robustness.*.spectral_radius": "-",
    "protocol.max_noise_gain": "V/rad", "protocol.settle_window": "s",
    "seconds, history.seconds": "s", "start, tuned": "each key's declared unit (--list-params)",
}


def _figure(res, base, path):
    from twinrotor.viz.plots import legend_outside, plt, save_figure

    kinds = tuple(dict.fromkeys(res.disturbances))
    fig, axes = plt.subplots(2, len(kinds), figsize=(4.2 * len(kinds) + 1.6, 6.2), squeeze=False,
                             sharex=True, layout="constrained")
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
    legend_outside(fig)
    fig.suptitle(f"{res.controller}: {objective_text(res.objective_start)} at the start, "
                 f"{objective_text(res.objective_best)} tuned")
    return save_figure(fig, path)
