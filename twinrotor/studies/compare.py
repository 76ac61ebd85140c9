"""``twinrotor compare``: every registered scheme under the same tests and the same protocol,
ranked on the score its tuning minimised.

:func:`compare_schemes` runs every registered scheme (the paper's five, the baselines ``lqr-i``,
``pid-dob``, ``adrc``, ``mpc``, ``smc``, and any loaded plugin's; ``pid`` always, the baseline
every ranked table carries) on an evaluation set that is *held out* from tuning
(:data:`HELD_OUT`: the random disturbance over seeds 100-104, a sine of 0.13 Hz instead of 0.08,
pulses of another period and delay, and ``draws`` Monte-Carlo plants, each of :data:`SPREAD`'s
fields uniform within +/- its fraction; the controllers keep the nominal model; common random
numbers across schemes), plus no disturbance, under the tuning protocol
(:class:`twinrotor.engines.tune.Protocol`): every scheme reads the rig's encoders through one
rate estimator with a derivative filter (:data:`twinrotor.rig.MEASUREMENT`; ``--ideal-sensors``:
the exact state, as the paper), and is held to the robustness constraints (Ms, disk margin,
noise-to-control gain of its exact discrete loop) and the graded constraints of the runs.

With ``tune=N`` every scheme is first tuned (:func:`twinrotor.engines.tune.tune_gains`) with the same
optimiser, the same training set (:data:`TRAINING`: sine at the configured frequency, pulses at
the configured timing, random with seeds 0-2, the nominal plant), the same protocol, the same
objective, the disturbance-induced error (``dist_error``), and the same effort per parameter:
:data:`twinrotor.engines.tune.POPSIZE` points per parameter and generation, N evaluations per
parameter (N / POPSIZE generations: 25 at N = 150). Its defaults and its tuned parameters are
then evaluated on the held-out set, and the ranking is that of the tuned ("equal effort")
results on the same objective, computed by the same function on the held-out runs. A scheme
whose tuning meets no constraint has no tuned result, and the report names why.

Per scheme, parameter set ("default" or "tuned") and disturbance, as mean +/- sd over the runs
(each run a compiled logged run, :func:`twinrotor.codegen.run.compiled_run`, which computes the
bits of :func:`twinrotor.closed_loop.simulate`):

- the disturbance-induced error (rad): the RMS over time of the outputs (theta, psi) of the
  disturbed run minus those of the same run without the disturbance (the same plant, nominal or
  Monte-Carlo);
- settling time (s), overshoot (%), IAE (rad s), ITAE (rad s^2): the step response; a settling
  time counts only where the axis ended inside the band (an unsettled run is counted, never
  averaged as a time);
- effort, the RMS voltage (V), and the voltage chatter (V); the jerk RMS (20 Hz, rad/s^3);
- the saturation fraction;
- "stable": the share of runs that did not diverge, and 0 when the linearised loop (nominal
  plant, at the pitch reference) has a pole on or outside the unit circle; "settled": the share
  of runs whose both axes end in the settling band (a separate column);

and per scheme and parameter set the robustness of the exact discrete loop at the pitch
reference (:func:`twinrotor.analysis.robustness.robustness`: Ms and disk margin per axis, the
noise-to-control gain) on the nominal plant and on each Monte-Carlo plant (the worst disk margin
and its 5th percentile over the plants).

The report: the protocol (sensors, bounds, evaluations and generations per scheme), the training
and held-out sets, the defaults and the tuned results side by side, a ranking on the
disturbance-induced error (with the margins) and one on the step response, a Pareto figure
(error against effort), step-response figures with the error below, and the matched-bandwidth
study of the AFC against a disturbance observer (:func:`dob_study`). :func:`write_report` writes
``compare.md``. The units above are those of :attr:`Comparison.table` (SI); ``compare.md`` shows
every angle-based quantity in degrees (deg, deg s, deg s^2, deg/s^3) and fractions in percent,
each column head naming its unit.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import numpy as np
import pandas as pd

from twinrotor.components import SCHEMES
from twinrotor.errors import TwinrotorInputError
from twinrotor.limits import Work, check_work
from twinrotor.outdir import write_text
from twinrotor.params import Config
from twinrotor.result import disturbance_error, provenance_text
from twinrotor.engines.sweep import Sweep, run_sweep

__all__ = ["compare_schemes", "compare_work", "Comparison", "write_report", "dob_study",
           "protocol_warning", "SPREAD", "SEEDS",
           "ERROR_AFTER", "DISTURBANCES", "OUTPUT_FILES", "TRAINING", "HELD_OUT", "HELD_OUT_SEEDS",
           "TRAINING_SEEDS", "disturbance_error", "headline", "tuning_budget", "BASELINE"]

#: The names the report writes in its directory (:class:`twinrotor.outdir.OutputDir`).
OUTPUT_FILES = ("compare.md", "figures/*.png")

#: Monte-Carlo spread of the true plant (fractions): the controllers keep the nominal model.
SPREAD = (("J_p", 0.2), ("J_y", 0.2), ("m_h", 0.2), ("l_cm", 0.2), ("K_pp", 0.2), ("K_yy", 0.2),
          ("D_p", 0.2), ("D_y", 0.2))
#: The random disturbance's seeds of tuning and of evaluation, and the evaluation's signals
#: (the held-out set is tune's own, :data:`twinrotor.engines.tune.HELD_OUT`).
from twinrotor.engines.tune import (  # noqa: E402
    HELD_OUT, HELD_OUT_MC_SEED, HELD_OUT_SEEDS, POPSIZE, TRAINING_SEEDS, Protocol, _Evaluator,
    objective_text, objective_value, parse_objective, scenarios, violations,
)

SEEDS = len(HELD_OUT_SEEDS)
#: The scheme every comparison includes and every ranked table carries.
BASELINE = "pid"
#: The disturbances tuning sees: their signals at the configuration's values.
TRAINING = ("sine", "pulse", "random")
#: The error RMS (``error_rms``) starts this long after the step, at most half the run.
ERROR_AFTER = 10.0
DISTURBANCES = ("none", "sine", "pulse", "random")
#: The objective of the equal-effort tuning, and the ranked score.
OBJECTIVE = "dist_error"
_AX = ("pitch", "yaw")
# the DOB study's grid: Q-filter time constants (s), nominal inertias (x J), sampling periods (s)
_DOB_TAUS = (0.0, 0.002, 0.005, 0.01, 0.02, 0.05)
_DOB_SCALES = (0.25, 0.5, 1.0, 1.5)
_DOB_DTS = (5e-4, 1e-3, 2e-3)
_DOB_T0 = 5.0  # s: the DOB study's error RMS starts here
_METRICS = (("dist_error", "rad", "disturbance-induced error"),
            ("settling_time", "s", "settling time"), ("overshoot", "%", "overshoot"),
            ("iae", "rad s", "IAE"), ("itae", "rad s^2", "ITAE"),
            ("error_rms", "rad", "error RMS after t0"),
            ("effort_rms", "V", "RMS voltage"), ("voltage_chatter_rms", "V", "voltage chatter"),
            ("jerk_rms", "rad/s^3", "jerk RMS (20 Hz)"),
            ("saturation_fraction", "-", "saturation fraction"))


#: The report's unit of each metric and the factor from the SI value: every angle-based
#: quantity in degrees at this edge (deg, deg s, deg s^2, deg/s^3), fractions in percent.
_EDGE = {"dist_error": ("deg", math.degrees(1.0)), "iae": ("deg s", math.degrees(1.0)),
         "itae": ("deg s^2", math.degrees(1.0)), "error_rms": ("deg", math.degrees(1.0)),
         "jerk_rms": ("deg/s^3", math.degrees(1.0)), "saturation_fraction": ("%", 100.0)}


def _edge(metric, value):
    """``value`` (SI) of ``metric`` in the report's unit (:data:`_EDGE`)."""
    return value * _EDGE.get(metric, (None, 1.0))[1]


def _head(metric, label):
    """A column head: ``label`` and the report's unit of ``metric``."""
    unit = _EDGE.get(metric, (dict((m, u) for m, u, _ in _METRICS).get(metric, "-"),))[0]
    return f"{label} ({unit})"


@dataclasses.dataclass
class Comparison:
    """Result of :func:`compare_schemes`."""

    runs: pd.DataFrame  # one row per run (variant, scheme, disturbance, seed, plant, draw)
    table: pd.DataFrame  # per variant, scheme, disturbance and plant set: mean and sd per metric
    dob: pd.DataFrame  # the matched-bandwidth study
    config: Config  # the evaluation's configuration (held-out signals, the protocol's chain)
    draws: int
    rig: str | None
    seconds: float
    #: per scheme: the tuning's record (evaluations, generations, feasible, reason, parameters);
    #: empty without ``tune``
    tuning: dict = dataclasses.field(default_factory=dict)
    budget: int | None = None  # evaluations per parameter (``tune``), None: defaults only
    #: per (variant, scheme): the linearised loop's spectral radius (nominal plant; NaN: none)
    radius: dict = dataclasses.field(default_factory=dict)
    error_t0: float = ERROR_AFTER
    #: the training set's signal parameters (the keys of :data:`HELD_OUT`)
    training: dict = dataclasses.field(default_factory=dict)
    #: the protocol (:class:`twinrotor.engines.tune.Protocol`)
    protocol: Protocol = dataclasses.field(default_factory=Protocol)
    #: per (variant, scheme): the ranked score, the objective on the held-out nominal runs (rad)
    scores: dict = dataclasses.field(default_factory=dict)
    #: per (variant, scheme): the held-out nominal runs' failing constraints ({} when met)
    held_out_violation: dict = dataclasses.field(default_factory=dict)
    #: per (variant, scheme): the robustness of the loop, nominal and over the plants (:func:`_margins`)
    margins: dict = dataclasses.field(default_factory=dict)
    #: the command line's options beyond --rig, --ideal-sensors, --draws and --tune that shaped
    #: the comparison (--config, --controller, --spread, the bounds, --no-dob-study, --set,
    #: --plugin), as words, for the report's rerun commands (``twinrotor compare`` sets them)
    options: tuple = ()

    @property
    def ranked(self) -> str:
        """The parameter set the ranking is on: ``tuned`` with a budget, else ``default``."""
        return "tuned" if self.budget else "default"


def compare_schemes(controllers=None, config: Config | None = None, *, draws: int = 20,
                    spread=SPREAD, workers=None, rig: str | None = None, progress=None,
                    dob: bool = True, tune: int | None = None,
                    protocol: Protocol | None = None) -> Comparison:
    """Run every scheme under the same tests on the held-out set and tabulate the metrics.

    Each scheme runs under no disturbance, the held-out sine, pulses and random seeds, on the
    nominal plant and on ``draws`` Monte-Carlo plants (the sets of
    :mod:`twinrotor.studies.compare`), under ``protocol``. With ``tune``, every scheme is first
    tuned with the same optimiser, effort per parameter, training set, protocol and objective
    (:func:`twinrotor.engines.tune.tune_gains`), and the defaults and the tuned are compared side by
    side.

    Parameters
    ----------
    controllers : str or sequence of str, optional
        The schemes compared, by registered name (default: every registered one);
        :data:`BASELINE` is added when missing.
    config : Config or mapping, optional
        The base configuration (default: the defaults; ``rig`` overrides it).
    draws : int, default 20
        Monte-Carlo plants besides the nominal one.
    spread : sequence of (str, float)
        ``(plant field, fraction)``: each draw perturbs the field uniformly within +/- fraction
        (default +/-20 % on 8 fields).
    workers : int, optional
        Threads of the compiled runs (default: all cores).
    rig : str, optional
        A named rig (``"quanser"``: :data:`twinrotor.rig.RIGS`) for the sensors and actuators
        (its settings win over the protocol's measurement chain).
    progress : callable, optional
        Called with a line of text as each stage finishes.
    dob : bool, default True
        Also run the matched-bandwidth study of the AFC against a disturbance observer.
    tune : int, optional
        Evaluations per tuned parameter of the equal-effort tuning (None: the defaults only).
    protocol : Protocol, optional
        The measurement chain and the robustness bounds (default :class:`Protocol`).

    Returns
    -------
    Comparison
        ``runs`` (one row per run), ``table`` (per variant, scheme, disturbance and plant set: mean
        and sd of each metric), ``scores``, ``margins``, ``dob``, the tuning records and the
        evaluation's configuration.

    Raises
    ------
    TwinrotorInputError
        An unknown scheme, rig or spread field, a negative number of draws, or work over the limit.

    See Also
    --------
    twinrotor.studies.compare.write_report : the report ``twinrotor compare`` writes.

    Examples
    --------
    >>> import twinrotor as tr
    >>> cmp = tr.compare_schemes(["pid", "pid-afc"], draws=0, dob=False)  # doctest: +SKIP
    >>> cmp.table[["scheme", "disturbance"]].drop_duplicates()                    # doctest: +SKIP
    """
    t0 = time.time()
    say = progress or (lambda msg: None)
    protocol = Protocol() if protocol is None else protocol
    config = Config.of(config).with_overrides({"metrics.jerk_bandwidth": 20.0})
    plain = config  # the DOB study's (its own sensor settings)
    config = protocol.apply(config)
    if rig:
        config = config.with_rig(rig)
    train = config
    error_t0 = min(ERROR_AFTER, 0.5 * config.value("sim.duration"))
    config = config.with_overrides({**HELD_OUT, "metrics.error_t0": error_t0})
    check_sets(train, config)
    if isinstance(controllers, str):
        controllers = (controllers,)
    schemes = tuple(controllers or SCHEMES.names())
    if BASELINE not in schemes:
        schemes = (BASELINE,) + schemes
    compare_work(schemes, draws, config, dob, tune)  # the whole comparison, before any run
    variants = {"default": {c: {} for c in schemes}}
    tuning = {}
    if tune:
        variants["tuned"] = {}
        for i, c in enumerate(schemes):
            n, total = tuning_budget(c, tune)
            say(f"compare [tune {i + 1}/{len(schemes)}]: {c}, {n} parameters, {total} evaluations "
                f"({time.time() - t0:.0f} s)")
            tuning[c] = _tune_one(c, train, tune, workers, protocol)
            if tuning[c]["feasible"]:
                variants["tuned"][c] = tuning[c]["best"]
    parts, radius, scores, held, margins = [], {}, {}, {}, {}
    for variant, per in variants.items():
        for c, over in per.items():
            say(f"compare [{variant}]: {c} on the nominal plant"
                + (f" and {draws} Monte-Carlo plants" if draws else "")
                + f", and its loop's robustness ({time.time() - t0:.0f} s)")
            ev = _evaluate(c, config.with_overrides(over), draws, spread, workers, protocol)
            parts.append(ev["runs"].assign(variant=variant))
            scores[(variant, c)] = ev["score"]
            held[(variant, c)] = ev["violation"]
            margins[(variant, c)] = ev["margins"]
            radius[(variant, c)] = ev["margins"]["spectral_radius"]
    runs = pd.concat(parts, ignore_index=True)
    runs = _derive(runs, config.value("sim.duration"), radius)
    table = _table(runs)
    study = pd.DataFrame()
    if dob:
        say(f"compare [dob]: the AFC against a disturbance observer ({time.time() - t0:.0f} s)")
        plain = plain.with_overrides({"metrics.error_t0": _DOB_T0})
        ideal = dob_study(plain, workers=workers).assign(setting="ideal sensors")
        say(f"compare [dob]:   --rig quanser ({time.time() - t0:.0f} s)")
        study = pd.concat([ideal, dob_study(plain.with_rig("quanser"), workers=workers)
                           .assign(setting="--rig quanser")], ignore_index=True)
    return Comparison(runs.reset_index(drop=True), table, study, config, draws, rig,
                      time.time() - t0, tuning, tune, radius, error_t0,
                      {k: float(train.value(k)) for k in HELD_OUT}, protocol, scores, held,
                      margins)


def tuning_budget(scheme, per_param: int) -> tuple:
    """``(parameters, evaluations)`` of one scheme's equal-effort tuning: ``per_param``
    evaluations per tunable parameter, and the start."""
    from twinrotor.controllers.user import resolve_scheme

    n = sum(p.tunable for p in resolve_scheme(scheme).params)
    return n, 1 + int(per_param) * n


def check_sets(train: Config, held: Config) -> None:
    """Refuse a held-out set that is not disjoint from the training set: the same sine frequency,
    the same pulse timing or a shared random seed."""
    if train.value("disturbance.sine_frequency") == held.value("disturbance.sine_frequency"):
        raise TwinrotorInputError("disturbance.sine_frequency: the training and the held-out sine "
                                  f"are both {held.value('disturbance.sine_frequency')} Hz")
    if all(train.value(k) == held.value(k) for k in ("disturbance.pulse_period",
                                                     "disturbance.pulse_delay")):
        raise TwinrotorInputError("disturbance.pulse_period/pulse_delay: the training and the "
                                  "held-out pulses have the same timing")
    if set(TRAINING_SEEDS) & set(HELD_OUT_SEEDS):  # pragma: no cover - constants
        raise TwinrotorInputError("training and held-out random seeds overlap")


def compare_work(schemes, draws: int, config: Config, dob: bool = True,
                 tune: int | None = None) -> Work:
    """The work of :func:`compare_schemes` (:mod:`twinrotor.limits`), refused over the limit: each scheme
    under :data:`DISTURBANCES` (random over :data:`SEEDS` seeds) on the nominal and ``draws``
    Monte-Carlo plants (twice with ``tune``: the defaults and the tuned), every run's row held,
    the tuning (``tune`` evaluations per parameter of each scheme, each on the training set's 5
    runs and the undisturbed one) and the fixed DOB study (:func:`dob_study`, twice: ideal
    sensors and the rig; its shortest period is 0.5 ms)."""
    if tune is not None and (isinstance(tune, bool) or not isinstance(tune, (int, np.integer))
                             or tune < 2 * POPSIZE):
        raise TwinrotorInputError(f"--tune {tune!r}: evaluations per tuned parameter, a whole "
                                  f"number of at least {2 * POPSIZE} (the first population and "
                                  f"one generation of {POPSIZE} points per parameter)")
    from twinrotor.codegen.size import check_config

    for scheme in schemes:  # every scheme's generated loop within the size limit, before any run
        check_config(scheme, config)
    sets = 2 if tune else 1
    runs = sets * len(schemes) * (len(DISTURBANCES) - 1 + SEEDS) * (1 + int(draws))
    tuning = sum(tuning_budget(c, tune)[1] for c in schemes) * (
        len(TRAINING) + len(TRAINING_SEEDS)) if tune else 0
    study = 2 * len(_DOB_DTS) * 9 * (len(_DOB_TAUS) * len(_DOB_SCALES) + len(_DOB_SCALES) + 1)
    samples = round(config.value("sim.duration") / min(_DOB_DTS)) if dob else config.n_steps
    return check_work(Work(f"compare --draws {draws}{f' --tune {tune}' if tune else ''}: "
                           f"{len(schemes)} schemes x {len(DISTURBANCES) - 1 + SEEDS} disturbance "
                           f"runs x {1 + int(draws):,} plants" + (" x 2 parameter sets + the "
                                                                   "tuning" if tune else "")
                           + (" + the DOB study" if dob else ""),
                           runs + tuning + (study if dob else 0), samples, held=runs),
                      hint="fewer --draws, --tune or --controller, or a shorter sim.duration")


def _tune_one(scheme, train, per_param, workers, protocol):
    from twinrotor.engines.tune import tune_gains

    n, total = tuning_budget(scheme, per_param)
    try:
        r = tune_gains(scheme, train, objective=OBJECTIVE, disturbances=TRAINING, draws=0,
                     budget=math.inf, max_evaluations=total, population=max(5, POPSIZE * n),
                     workers=workers, held_out=False,  # compare evaluates on its own held-out set
                     protocol=protocol)
    except TwinrotorInputError as exc:  # e.g. a plugin that marks nothing tunable
        return {"feasible": False, "reason": str(exc), "evaluations": 0, "keys": (),
                "best": {}, "seconds": 0.0, "objective_start": math.nan,
                "objective_best": math.nan, "generations": 0, "population": 0, "at_bound": []}
    return {"feasible": r.feasible, "reason": "" if r.feasible else r.failure(),
            "evaluations": r.evaluations, "keys": r.keys, "best": r.best, "start": r.start,
            "seconds": r.seconds, "objective_start": r.objective_start,
            "objective_best": r.objective_best, "generations": r.generations,
            "population": r.population, "at_bound": r.at_bound,
            "note": r.protocol.get("robustness", "")}


def _evaluate(scheme, config, draws, spread, workers, protocol):
    """Every held-out run of one scheme and parameter set (records with the disturbance-induced
    error, through tune's evaluator), the ranked score (the tuning objective on the nominal
    runs), the nominal runs' failing constraints and the loop's robustness (:func:`_margins`)."""
    from twinrotor.controllers.user import resolve_scheme

    sch = resolve_scheme(scheme)
    terms = parse_objective(OBJECTIVE)
    scens = scenarios(config, DISTURBANCES[1:], draws, spread, mc_seed=HELD_OUT_MC_SEED,
                      seeds=HELD_OUT_SEEDS, calm=True)
    ev = _Evaluator(sch, config, (), terms, scens, 0.05, workers, "c")
    recs = ev.records({})
    duration = config.value("sim.duration")
    rows = [{"controller": sch.name, "disturbance.kind": s.kind, "disturbance.seed": s.seed,
             "plant": "nominal" if s.plant == 0 else "monte-carlo", "draw": s.plant - 1, **r}
            for s, r in zip(scens, recs)]
    nom = [i for i, s in enumerate(scens) if s.plant == 0]
    rn, sn = [recs[i] for i in nom], [scens[i] for i in nom]
    return {"runs": pd.DataFrame(rows), "score": objective_value(rn, terms, duration, "mean", sn),
            "violation": violations(rn, 0.05, None, duration, sn),
            "margins": _margins(sch, config, draws, spread, protocol)}


def _margins(scheme, config, draws, spread, protocol):
    """The robustness of the loop at the pitch reference on the nominal plant and on each of the
    held-out Monte-Carlo plants: ``nominal`` (:meth:`Robustness.as_dict`, None: not analysable,
    with ``reason``), ``disk_margins`` (the smaller of the axes per plant; 0 for an unstable
    loop), ``worst`` and ``p5`` of them, ``worst_ms``, ``unstable`` (plants), the nominal
    ``spectral_radius`` (NaN: not analysable) and the protocol's verdict ``robust_violation``."""
    from twinrotor.analysis.robustness import robustness, spread_draws
    from twinrotor.engines.tune import robust_violations

    out = {"nominal": None, "reason": "", "disk_margins": [], "worst": math.nan, "p5": math.nan,
           "worst_ms": math.nan, "unstable": 0, "spectral_radius": math.nan,
           "robust_violation": {}}
    try:
        nom = robustness(config, scheme)
    except TwinrotorInputError as exc:  # a loop the linear analysis cannot take
        out["reason"] = str(exc)
        return out
    out["nominal"] = nom.as_dict()
    out["spectral_radius"] = nom.spectral_radius
    out["robust_violation"] = robust_violations(nom, protocol) if protocol.robust else {}
    dms, mss = [], []
    for over in [{}] + spread_draws(spread, draws, HELD_OUT_MC_SEED):
        try:
            r = robustness(config.with_overrides(over), scheme) if over else nom
        except TwinrotorInputError:
            continue
        dms.append(min(r.disk_margin) if r.stable else 0.0)
        mss.append(max(r.peak_sensitivity) if r.stable else math.inf)
        out["unstable"] += not r.stable
    if dms:
        out["disk_margins"] = dms
        out["worst"] = float(np.min(dms))
        out["p5"] = float(np.percentile(dms, 5, method="lower"))
        out["worst_ms"] = float(np.max(mss))
    return out


def _derive(runs, duration, radius):
    runs = runs.copy()
    for a in _AX:
        runs[f"{a}_effort_rms"] = np.sqrt(runs[f"{a}_control_energy"].astype(float) / duration)
    rad = np.array([radius.get((v, c), math.nan) for v, c in zip(runs["variant"],
                                                                runs["controller"])])
    ok = ~runs["diverged"].astype(bool)
    runs["stable"] = (ok & ~(rad >= 1.0)).astype(float)  # NaN radius: the simulation decides
    settled = ok.copy()
    for a in _AX:
        settled &= runs[f"{a}_settled"].astype(bool)
    runs["settled"] = settled.astype(float)
    return runs


def _table(runs):
    rows = []
    for (variant, ctrl, kind, plant), g in runs.groupby(
            ["variant", "controller", "disturbance.kind", "plant"], sort=False):
        r = {"variant": variant, "controller": ctrl, "disturbance": kind, "plant": plant,
             "runs": len(g), "stable": float(g["stable"].mean()),
             "settled": float(g["settled"].mean()),
             "diverged": float(g["diverged"].astype(float).mean())}
        fine = g[~g["diverged"].astype(bool)]
        for m, _, _ in _METRICS:
            for a in _AX:
                v = fine[f"{a}_{m}"].astype(float)
                if m == "settling_time":  # a time only where the axis ended in the band
                    ok = fine[f"{a}_settled"].astype(bool)
                    r[f"{a}_unsettled"] = int((~ok).sum())
                    v = v[ok]
                r[f"{a}_{m}"] = float(v.mean()) if len(v) else math.nan
                r[f"{a}_{m}_sd"] = float(v.std(ddof=1)) if len(v) > 1 else 0.0
        rows.append(r)
    return pd.DataFrame(rows)


def dob_study(config, workers=None):
    """The AFC against a disturbance observer of matched bandwidth: PID-DOB over its Q-filter's
    time constant and nominal inertia, PID-AFC over IN/J, both at three sampling periods, under
    the sine, pulse and random disturbances; the error RMS (mean over the axes and disturbances)
    and the voltage chatter (largest), on the configuration given (nominal plant)."""
    taus, scales, dts = _DOB_TAUS, _DOB_SCALES, _DOB_DTS
    base = config.overrides()
    dist = (("disturbance.kind", ("sine", "pulse", "random")), ("disturbance.seed", (0, 1, 2)))
    rows = []
    for dt in dts:
        b = {**base, "sim.dt": dt}
        d = run_sweep(Sweep(axes=(("controller", ("pid-dob",)), ("dob.tau", taus),
                                  ("dob.inertia_scale", scales), *dist), base=b, chunk_size=4000),
                      workers=workers, progress=False)
        a = run_sweep(Sweep(axes=(("controller", ("pid-afc",)), ("afc.inertia_scale", scales),
                                  *dist), base=b, chunk_size=4000), workers=workers, progress=False)
        p = run_sweep(Sweep(axes=(("controller", ("pid",)), *dist), base=b, chunk_size=4000),
                      workers=workers, progress=False)
        for df, keys in ((d, ["dob.tau", "dob.inertia_scale"]), (a, ["afc.inertia_scale"]),
                         (p, [])):
            df = df[(df["disturbance.kind"] == "random") | (df["disturbance.seed"] == 0)]
            for k, g in (df.groupby(keys) if keys else [((), df)]):
                k = k if isinstance(k, tuple) else (k,)
                err = np.mean([g[f"{ax}_error_rms"].astype(float).mean() for ax in _AX])
                r = {"dt": dt, "controller": g["controller"].iloc[0], "error_rms": float(err),
                     "chatter": float(max(g[f"{ax}_voltage_chatter_rms"].astype(float).max()
                                          for ax in _AX)),
                     "diverged": float(g["diverged"].astype(float).mean())}
                r.update(dict(zip(keys, k)))
                rows.append(r)
    return pd.DataFrame(rows)


# ------------------------------------------------------------------------------------------------
# the report
def _score(table, plant, variant):
    """Per scheme: the mean over the disturbances (the disturbance-induced error and the error
    RMS: over sine, pulse and random; the step's settling, overshoot, IAE and ITAE: of the
    undisturbed run; the others over all four) and the axes of each metric, the stable and
    settled shares and the axes not settled in the undisturbed runs (``unsettled``)."""
    t = table[(table["plant"] == plant) & (table["variant"] == variant)]
    out = {}
    for ctrl, g in t.groupby("controller", sort=False):
        gd, gn = g[g["disturbance"] != "none"], g[g["disturbance"] == "none"]
        rows = {"dist_error": gd, "error_rms": gd, "settling_time": gn, "overshoot": gn,
                "iae": gn, "itae": gn}
        out[ctrl] = {m: float(np.nanmean([rows.get(m, g)[f"{a}_{m}"].mean() for a in _AX]))
                     if not all(np.isnan(rows.get(m, g)[f"{a}_{m}"].mean()) for a in _AX)
                     else math.nan for m, _, _ in _METRICS}
        out[ctrl]["stable"] = float(g["stable"].mean())
        out[ctrl]["settled"] = float(g["settled"].mean())
        out[ctrl]["unsettled"] = [a for a in _AX if int(gn[f"{a}_unsettled"].sum()) > 0]
    return out


def _label(res, variant=None):
    variant = variant or res.ranked
    return (f"equal-effort tuned ({res.budget} evaluations per parameter)" if variant == "tuned"
            else "default parameters")


def _ranked_scores(res, variant=None):
    """``{scheme: score}`` of a parameter set (the ranked set by default), rad."""
    variant = variant or res.ranked
    return {c: s for (v, c), s in res.scores.items() if v == variant}


def headline(res) -> str:
    """Which scheme wins what, in one paragraph with numbers, each with its criterion."""
    v = res.ranked
    sc = _ranked_scores(res)
    s = _score(res.table, "nominal", v)
    if not sc:
        return "No scheme has a result to rank (every tuning was infeasible)."
    order = sorted(sc, key=lambda c: (math.isnan(sc[c]), sc[c]))
    e = order[0]
    settled = {c: s[c]["settling_time"] for c in s if not s[c]["unsettled"]}
    ts = min(settled, key=settled.get) if settled else None
    ef = min(s, key=lambda c: (math.isnan(s[c]["effort_rms"]), s[c]["effort_rms"]))
    sensors = ("the rig encoders and one 20 Hz rate filter for every scheme"
               if res.protocol.sensors else "no common measurement chain (--ideal-sensors): "
               "each run's own sensors")
    meets = [c for c in order if not _breaks(res, v, c)]
    txt = (f"Ranked: the {_label(res)} results on the held-out set, under the protocol "
           f"({sensors}, Ms <= {_b(res.protocol.max_ms)}, disk margin >= "
           f"{_b(res.protocol.min_disk_margin)}, "
           f"noise gain <= {_b(res.protocol.max_noise_gain, ',.0f')} V/rad). Lowest "
           "disturbance-induced error (the tuning objective: RMS over time of the disturbed minus "
           "the undisturbed theta and psi, nominal plant, mean over the sine, pulse and random "
           f"disturbances and both axes): {e} ({math.degrees(sc[e]):.3g} deg"
           + (f", breaks: {_breaks(res, v, e)[len(' (breaks: '):-1]}" if e not in meets else "")
           + "".join(f"; {c} {math.degrees(sc[c]):.3g}, rank {order.index(c) + 1}"
                     for c in (BASELINE, "pid-afc") if c in sc and c != e)
           + ")."
           + ("" if e in meets else
              (f" The lowest that meets the protocol: {meets[0]} ({math.degrees(sc[meets[0]]):.3g}"
               f" deg, rank {order.index(meets[0]) + 1})." if meets else
               " No scheme meets the protocol."))
           + (f" Fastest settling of the step (the undisturbed run, mean of the axes): {ts} "
              f"({s[ts]['settling_time']:.2f} s)." if ts else "")
           + f" Least effort (RMS voltage): {ef} ({s[ef]['effort_rms']:.3g} V).")
    m = {c: res.margins.get((v, c), {}) for c in sc}
    rob = [c for c in order if math.isfinite(m[c].get("worst", math.nan))]
    if rob and res.draws:
        worst = min(rob, key=lambda c: m[c]["worst"])
        txt += (f" Smallest disk margin over the nominal and {res.draws} Monte-Carlo plants: "
                f"{worst} ({m[worst]['worst']:.3g}); largest: "
                f"{max(rob, key=lambda c: m[c]['worst'])} "
                f"({max(m[c]['worst'] for c in rob):.3g}).")
    bad = [c for c, t in res.tuning.items() if not t["feasible"]]
    if bad:
        txt += " No feasible tuning (not ranked): " + ", ".join(bad) + "."
    return txt


def protocol_warning(res) -> str:
    """One line when the lowest ranked score breaks the protocol (what it breaks, and the lowest
    that meets it), else ""."""
    sc = _ranked_scores(res)
    order = sorted(sc, key=lambda c: (math.isnan(sc[c]), sc[c]))
    if not order or not _breaks(res, res.ranked, order[0]):
        return ""
    meets = [c for c in order if not _breaks(res, res.ranked, c)]
    what = _breaks(res, res.ranked, order[0])[len(" (breaks: "):-1]
    return (f"the lowest score, {order[0]}'s, breaks the protocol ({what}); "
            + (f"the lowest that meets it: {meets[0]} (rank {order.index(meets[0]) + 1})"
               if meets else "no scheme meets it"))


def _b(v, fmt="g"):
    return "none" if v is None else format(v, fmt)


def dob_paragraph(res) -> str:
    """The matched-bandwidth study's answer, from its numbers."""
    d = res.dob
    if not len(d):
        return ""
    parts = []
    for setting, gs in d.groupby("setting", sort=False):
        sub = []
        for dt, g in gs.groupby("dt"):
            ok = g[g["diverged"] == 0]
            dob, afc = ok[ok["controller"] == "pid-dob"], ok[ok["controller"] == "pid-afc"]
            pid = g[g["controller"] == "pid"].iloc[0]
            if not len(afc) or not len(dob):
                sub.append(f"dt = {1e3 * dt:g} ms: no stable run of " +
                           ("PID-AFC" if not len(afc) else "PID-DOB"))
                continue
            ba = afc.sort_values("error_rms").iloc[0]
            filt = dob[dob["dob.tau"] > 0]
            bd = filt.sort_values("error_rms").iloc[0]
            winner = "PID-DOB" if bd["error_rms"] < ba["error_rms"] else "PID-AFC"
            sub.append(
                f"dt = {1e3 * dt:g} ms: best PID-AFC (IN/J = {ba['afc.inertia_scale']:g}) "
                f"{math.degrees(ba['error_rms']):.3g} deg and {ba['chatter']:.3g} V chatter, best "
                f"filtered PID-DOB (tau = {1e3 * bd['dob.tau']:g} ms, J_n/J = "
                f"{bd['dob.inertia_scale']:g}) {math.degrees(bd['error_rms']):.3g} deg and "
                f"{bd['chatter']:.3g} V, PID {math.degrees(pid['error_rms']):.3g} deg: {winner} "
                "has the lower error")
        parts.append(f"*{setting}*: " + "; ".join(sub) + ".")
    return ("The AFC is the disturbance observer without a Q-filter: with tau = 0 and its nominal "
            "inertia equal to the AFC's IN, PID-DOB is PID-AFC sample for sample (a test), so "
            "here the AFC is a special case of a DOB, the one whose Q-filter is the one-sample "
            "delay of its measurements. Swept against each other (PID-DOB over tau and J_n/J, "
            f"PID-AFC over IN/J, at three sampling periods; error RMS from t = {_DOB_T0:g} s, mean "
            "over the axes and the sine, pulse and random disturbances at the training signals; chatter "
            "the largest): " + " ".join(parts))


def write_report(res, out) -> Path:
    """Write ``out/compare.md`` and its figures; returns the report's path."""
    out = Path(out)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    _pareto(res, out / "figures" / "pareto.png")
    _steps(res, out / "figures" / "steps.png")
    if len(res.dob):
        _dob_figure(res, out / "figures" / "dob_vs_afc.png")
    path = out / "compare.md"
    write_text(path, "\n".join(_markdown(res)) + "\n")
    return path


def _own(res, names=("--config", "--set", "--plugin")) -> str:
    """The user's own options among ``names`` (``res.options``), as words for a rerun."""
    opts, out = list(res.options), []
    for i, w in enumerate(opts[:-1]):
        if w in names:
            out.append(f" {w} {opts[i + 1]}")
    return "".join(out)


def _held_sets(res):
    chain = {k: res.config.value(k) for k in _chain_keys(res)}
    return (_own(res).lstrip() + (" " if res.options and _own(res) else "")
            + " ".join(f"--set {k}={v:g}" for k, v in HELD_OUT.items())
            + f" --set metrics.jerk_bandwidth=20 --set metrics.error_t0={res.error_t0:g}"
            + "".join(f" --set {k}={v:g}" if isinstance(v, (int, float)) else f" --set {k}={v}"
                      for k, v in chain.items()))


def _chain_keys(res):
    """The keys of the configuration the protocol set (the chain and the settled window)."""
    from twinrotor.rig import MEASUREMENT

    keys = list(MEASUREMENT) if res.protocol.sensors else []
    keys = [k for k in keys if not res.rig or k not in _rig_keys(res.rig)]
    return keys + ["sim.sse_window"]


def _rig_keys(rig):
    from twinrotor.rig import rig_overrides

    return set(rig_overrides(rig))


def _cmd(res, ctrl, kind):
    rig = f" --rig {res.rig}" if res.rig else ""
    return (f"`twinrotor simulate{rig} --controller {ctrl} --disturbance {kind} "
            f"{_held_sets(res)} --json`")


def _sets(res):
    """The training and held-out sets as markdown lines."""
    c = res.config
    tr = res.training
    return [
        "| | training set (tuning) | held-out set (every number below) |", "|---|---|---|",
        f"| sine | {tr['disturbance.sine_frequency']:g} Hz | "
        f"{c.value('disturbance.sine_frequency'):g} Hz |",
        f"| pulse | period {tr['disturbance.pulse_period']:g} s, first at "
        f"{tr['disturbance.pulse_delay']:g} s | period {c.value('disturbance.pulse_period'):g} s, "
        f"first at {c.value('disturbance.pulse_delay'):g} s |",
        f"| random | seeds {', '.join(map(str, TRAINING_SEEDS))} | seeds "
        f"{', '.join(map(str, HELD_OUT_SEEDS))} |",
        "| none | the step alone (the undisturbed run of each plant) | the step alone |",
        f"| plants | the nominal plant | the nominal plant and {res.draws} Monte-Carlo plants "
        "(" + ", ".join(f"{f} +/-{100 * v:g} %" for f, v in SPREAD) + ") |"]


def _protocol_lines(res):
    """The protocol section: what every scheme is held to, and its effort."""
    p = res.protocol
    L = ["## Protocol", "",
         "Every scheme, its defaults and its tuning alike:", ""]
    L += p.lines(res.config)
    own = [c for c in dict.fromkeys(res.table["controller"]) if _own_estimator(c)]
    L.append("- schemes with an estimator of their own (they read the same encoders): "
             + (", ".join(f"{c} ({_own_estimator(c)})" for c in own) if own else "none"))
    L.append("- the AFC's break point: with T' from the controller's own previous command "
             "(`afc.torque = command`, no torque sensor) the T' path is on the controller's side "
             "of a break at the plant input; `twinrotor margins --afc-torque true` analyses the "
             "torque-sensor loop, whose T' measures the plant's side (the same closed loop, "
             "another loop transfer function)")
    if res.budget:
        L.append(f"- tuning: differential evolution over the logarithms of the tunable "
                 f"parameters (each within [0.25, 4] x its default, the AFC's weight within "
                 f"[0.02, 1]), {POPSIZE} points per parameter and generation, "
                 f"{res.budget} evaluations per parameter ({res.budget // POPSIZE} generations, "
                 "the first population included), "
                 f"the objective `{OBJECTIVE}` (the disturbance-induced error) on the training "
                 "set; the ranked score is the same objective, computed by the same function, on "
                 "the held-out runs")
    else:
        L.append("- no tuning: the defaults (`--tune N` tunes every scheme first with N "
                 "evaluations per parameter)")
    L.append("")
    return L


def _why_lines(res):
    """Why the protocol is what it is: what each part changes in a ranking."""
    return [
        "## Why this protocol", "",
        "An earlier version of this comparison gave every scheme the exact state (ideal angles, "
        "exact rates, an unfiltered derivative, a torque sensor for the AFC), tuned each on the "
        "step's ITAE with pass/fail constraints (a flat 1e6 penalty plus a count of failures), "
        "judged settling by one sample at the end of a run under a disturbance still acting, "
        "and ranked on the disturbance-induced error that the tuning never saw. It ranked the "
        "AFC schemes and PID-DOB first and left PID, LQR+I and MPC unranked. Each part of the "
        "protocol above answers one of its faults:", "",
        "- the same sensors: bandwidth is no longer free. With ideal sensors a derivative or an "
        "acceleration costs nothing, so the schemes with the most of it (the AFC's one-sample "
        "disturbance observer, PID-AFC's gains x J/IN) win by construction; through the rig's "
        "encoders and one 20 Hz filter it costs voltage noise, and the noise-gain bound prices "
        "it for every scheme alike. The AFC's acceleration through that filter makes its loop "
        "unstable at the paper's weight WF = 1, which the tuning may lower (`afc.weight_*`, "
        "0.02-1);",
        "- the robustness bounds (Ms, disk margin, noise gain) of the exact linearised loop: a "
        "tuning cannot buy rejection with a fragile loop; the margins over the Monte-Carlo "
        "plants (the ranking table) show what the nominal bounds leave;",
        "- graded constraints: the settled constraint is the error RMS over the undisturbed "
        "step's last stretch in band widths, overshoot and saturation their excess, a "
        "divergence how early it came; the search climbs towards feasibility instead of "
        "sampling a flat penalty, and a disturbance still acting at the end of a run is no "
        "failure to settle;",
        "- the objective is the score: each scheme is tuned on the disturbance-induced error it "
        "is ranked by (the step enters as a constraint and the second ranked table), so a "
        "tuning can no longer make a scheme's score worse;",
        "- the same effort per parameter (6 points per parameter and generation, the same "
        "number of generations), and PID always in the ranked tables: a built-in scheme without "
        "a feasible tuning is a failure of the protocol, which a test guards.", ""]


def _own_estimator(c):
    from twinrotor.controllers.user import resolve_scheme

    try:
        return resolve_scheme(c).own_estimator
    except TwinrotorInputError:  # pragma: no cover - a scheme compared is registered
        return ""


def _settling_cell(r, a):
    """A settling time of the table, or 'not settled': never a time for an unsettled run."""
    v, n, k = r[f"{a}_settling_time"], int(r["runs"]), int(r[f"{a}_unsettled"])
    if k == n or not np.isfinite(v):
        return "not settled"
    txt = f"{v:.3g}" + (f" +/- {r[f'{a}_settling_time_sd']:.2g}" if r[f"{a}_settling_time_sd"] > 0
                        else "")
    return txt + (f" ({k} of {n} not settled)" if k else "")


def _markdown(res):
    t = res.table
    rig = ' --rig ' + res.rig if res.rig else ''
    tune = f" --tune {res.budget}" if res.budget else ""
    ideal = " --ideal-sensors" if not res.protocol.sensors else ""
    variants = ["default"] + (["tuned"] if res.budget else [])
    L = [f"# Every scheme under the same tests{' on the rig (--rig ' + res.rig + ')' if res.rig else ''}",
         "", f"Provenance: {provenance_text(res.config)}.", ""]
    opts = "".join(f" {w}" for w in res.options)
    L.append(f"Written by `twinrotor compare{rig}{ideal} --draws {res.draws}{tune}{opts}`: "
             f"{t['controller'].nunique()} schemes, the disturbances {', '.join(DISTURBANCES)}, "
             f"on the held-out set below, under one protocol. Ranked: the **{_label(res)}** "
             "results" + (" (the defaults are shown beside them, not ranked)." if res.budget else
                          " (no tuning: `--tune N` ranks the schemes after the same tuning "
                          "effort).") + " Angles in degrees at this edge.")
    L += [""] + _protocol_lines(res) + _why_lines(res)
    L += ["## Training and held-out sets", ""]
    L.append("Tuning sees only the training set; every result of this report is on the held-out "
             "set (disjoint: other sine frequency, other pulse timing, other random seeds, other "
             "plants).")
    L += [""] + _sets(res) + [""]
    if res.budget:
        L += ["## Equal-effort tuning", ""]
        L.append(f"Every scheme: the same optimiser, the same protocol, the same training set and "
                 f"objective (`{OBJECTIVE}`), {res.budget} evaluations per tuned parameter and "
                 f"{POPSIZE} points per parameter in a generation (so {res.budget // POPSIZE} "
                 "generations, the first population included, whatever the dimension). "
                 "Objectives in degrees where feasible.")
        # no seconds: they vary from run to run, and the report stays byte-identical
        L += ["", "| scheme | tuned parameters | evaluations | generations x points | "
              "training objective: default -> tuned | at a search bound | result |",
              "|---|---|---|---|---|---|---|"]
        for c, r in res.tuning.items():
            what = "feasible" if r["feasible"] else f"**no feasible point**: {r['reason']}"
            if r.get("note"):
                what += f" ({r['note']})"
            bound = ", ".join(f"{k} ({s})" for k, s, _ in r.get("at_bound", ())) or "-"
            L.append(f"| {c} | {', '.join(r['keys']) or '-'} | {r['evaluations']} | "
                     f"{r.get('generations', 0)} x {r.get('population', 0)} | "
                     f"{_objective_deg(r['objective_start'])} -> "
                     f"{_objective_deg(r['objective_best'])} | {bound} | {what} |")
        L.append("")
    L += ["## Headline", "", headline(res), ""]
    L += ["## Ranking: disturbance rejection (nominal plant)", ""]
    L.append("The score: the disturbance-induced error, the RMS over the whole run of the disturbed "
             "theta and psi minus those of the same run without the disturbance; mean over both "
             "axes and the held-out sine, pulse and random (5 seeds) disturbances: the tuning "
             "objective on the held-out runs. Rank among the "
             f"{_label(res)} results. Held-out constraints: the protocol's constraints of the runs "
             "on these runs (met, or the failing ones). Margins of the exact discrete loop at the "
             "pitch reference: Ms and the disk margin the worse of the axes, nominal plant; the "
             "worst disk margin and its 5th percentile over the nominal and the "
             f"{res.draws} Monte-Carlo plants (0: an unstable loop). A score that breaks the "
             "protocol names in brackets what it breaks (robustness of the nominal loop, or the "
             "constraints of the held-out runs): the defaults are not tuned to it and may buy "
             "their score that way.")
    L.append("")
    sc = {v: _ranked_scores(res, v) for v in variants}
    rk = sc[res.ranked]
    order = sorted(sc["default"], key=lambda c: (c not in rk, rk.get(c, math.inf)))
    ranks = {c: i + 1 for i, c in enumerate(sorted(rk, key=lambda c: rk[c]))}
    heads = (["scheme"] + [f"{v} (deg)" for v in variants] + ["rank", "held-out constraints",
                                                            "Ms", "disk margin",
                                                            "worst disk margin", "5th percentile",
                                                            "noise gain (V/rad)"])
    L += ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
    for c in order:
        cells = [(f"{math.degrees(sc[v][c]):.3g}" + _breaks(res, v, c)) if c in sc[v]
                 else "no feasible tuning" for v in variants]
        v = res.ranked if c in rk else "default"
        m = res.margins.get((v, c), {})
        viol = res.held_out_violation.get((v, c), {})
        cells += [str(ranks.get(c, "-")), "met" if not viol else
                  "; ".join(f"{k} {x:.3g}" for k, x in viol.items())]
        cells += _margin_cells(m)
        L.append(f"| {c} | " + " | ".join(cells) + " |")
    L.append("")
    L += ["## Ranking: step response and effort (nominal plant)", ""]
    L.append("Settling, overshoot and IAE: the step of the undisturbed run (mean of the axes; "
             "'not settled': an axis outside the band at the end, never counted as a time); "
             "RMS voltage, chatter, jerk and saturation: mean over the four disturbances and "
             "both axes. Each cell default" + (" / tuned" if res.budget else "")
             + f"; (rank) among the {_label(res)} results.")
    L.append("")
    cols = [("settling_time", "settling"), ("overshoot", "overshoot"), ("iae", "IAE"),
            ("effort_rms", "RMS voltage"), ("voltage_chatter_rms", "chatter"),
            ("jerk_rms", "jerk 20 Hz"), ("saturation_fraction", "saturated")]
    st = {v: _score(t, "nominal", v) for v in variants}
    srk = st[res.ranked]
    mr = {}
    for m, _ in cols:
        ok = [c for c in srk if np.isfinite(srk[c][m]) and not (m == "settling_time"
                                                                and srk[c]["unsettled"])]
        mr[m] = {c: i + 1 for i, c in enumerate(sorted(ok, key=lambda c: srk[c][m]))}
    L += ["| scheme | " + " | ".join(_head(m, h) for m, h in cols) + " |",
          "|---|" + "---|" * len(cols)]
    for c in order:
        cells = []
        for m, _ in cols:
            vals = []
            for v in variants:
                if c not in st[v]:
                    vals.append("-")
                elif m == "settling_time" and st[v][c]["unsettled"]:
                    vals.append("not settled (" + ", ".join(st[v][c]["unsettled"]) + ")")
                else:
                    vals.append(f"{_edge(m, st[v][c][m]):.3g}")
            cells.append(" / ".join(vals) + (f" ({mr[m][c]})" if c in mr[m] else ""))
        L.append(f"| {c} | " + " | ".join(cells) + " |")
    L.append("")
    L += ["## Stable and settled", ""]
    L.append("Stable: the run did not diverge and the linearised loop of the scheme on the "
             "nominal plant (at the pitch reference) has every pole inside the unit circle "
             "(spectral radius < 1; n/a: the linear analysis does not take the scheme, the "
             "simulation alone decides). Settled: both axes end inside the settling band. "
             "Shares of the runs (all disturbances).")
    L.append("")
    heads = ["scheme", "set", "spectral radius", "stable, nominal (%)", "settled, nominal (%)"]
    if res.draws:
        heads += ["stable, Monte-Carlo (%)", "settled, Monte-Carlo (%)"]
    L += ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
    mc = {v: _score(t, "monte-carlo", v) for v in variants} if res.draws else {}
    for c in order:
        for v in variants:
            if c not in st[v]:
                continue
            rad = res.radius.get((v, c), math.nan)
            row = [c, v, "n/a" if math.isnan(rad) else f"{rad:.6f}",
                   f"{100 * st[v][c]['stable']:.0f}", f"{100 * st[v][c]['settled']:.0f}"]
            if res.draws:
                row += [f"{100 * mc[v][c]['stable']:.0f}", f"{100 * mc[v][c]['settled']:.0f}"]
            L.append("| " + " | ".join(row) + " |")
    L.append("")
    L += ["![pareto](figures/pareto.png)", "", "![steps](figures/steps.png)", ""]
    for plant in ("nominal", "monte-carlo"):
        tp = t[t["plant"] == plant]
        if not len(tp):
            continue
        L.append(f"## Per disturbance, {plant} plant" + (f" ({res.draws} draws)" if plant != "nominal" else ""))
        L.append("")
        L.append("Each cell: pitch / yaw, mean +/- sd over the runs (random seeds"
                 + (", plant draws" if plant != "nominal" else "") + "); diverged runs excluded "
                 "from the means and counted in the stable column; a settling time only of the "
                 "runs whose axis ended in the band (the others counted, 'not settled'). "
                 "Disturbance error: the disturbance-induced error (disturbed minus undisturbed "
                 "outputs of the same plant, RMS over time).")
        L.append("")
        labels = {"dist_error": "disturbance error", "settling_time": "settling",
                  "overshoot": "overshoot", "iae": "IAE", "itae": "ITAE",
                  "effort_rms": "RMS voltage", "voltage_chatter_rms": "chatter",
                  "jerk_rms": "jerk", "saturation_fraction": "saturated"}
        head = (["scheme", "set", "disturbance"]
                + [_head(m, labels[m]) for m, _, _ in _METRICS if m != "error_rms"]
                + ["stable (%)", "settled (%)"])
        L.append("| " + " | ".join(head) + " |")
        L.append("|" + "---|" * len(head))
        for _, r in tp.iterrows():
            cells = []
            for m, _, _ in _METRICS:
                if m == "error_rms":
                    continue
                if m == "settling_time":
                    cells.append(" / ".join(_settling_cell(r, a) for a in _AX))
                    continue
                f = lambda x, m=m: _edge(m, x)  # noqa: E731
                cells.append(" / ".join(f"{f(r[f'{a}_{m}']):.3g} +/- {f(r[f'{a}_{m}_sd']):.2g}"
                                        if r[f'{a}_{m}_sd'] > 0 else f"{f(r[f'{a}_{m}']):.3g}"
                                        for a in _AX))
            L.append(f"| {r['controller']} | {r['variant']} | {r['disturbance']} | "
                     + " | ".join(cells) + f" | {100 * r['stable']:.0f} | "
                     f"{100 * r['settled']:.0f} |")
        L.append("")
    L.append("## The AFC against a disturbance observer of matched bandwidth")
    L.append("")
    L.append(dob_paragraph(res))
    L.append("")
    if len(res.dob):
        L.append("![dob](figures/dob_vs_afc.png)")
        L.append("")
    L.append("## Rerunning a row")
    L.append("")
    L.append("Nominal rows with the defaults: " + _cmd(res, "C", "D") + " with C the scheme and D "
             "the disturbance (random: add `--set disturbance.seed=S` for S in "
             f"{', '.join(map(str, HELD_OUT_SEEDS))}); tuned rows: add the tuned values of the "
             "equal-effort table's scheme as `--set KEY=VALUE`. Monte-Carlo rows: `twinrotor "
             "sweep --controller C --disturbance D --draws N --mc-seed "
             f"{HELD_OUT_MC_SEED} " + " ".join(f"--spread {f}={v:g}" for f, v in SPREAD)
             + f" {_held_sets(res)}`" + (f" `--rig {res.rig}`" if res.rig else "")
             + ". The margins: `twinrotor margins --controller C --theta0 "
             f"{math.degrees(res.config.value('sim.ref_pitch')):g}` with the same `--set` values "
             f"(over the plants: add `--draws {res.draws} --mc-seed {HELD_OUT_MC_SEED}` and the "
             "`--spread` values). The whole report: `twinrotor "
             f"compare{rig}{ideal} --draws {res.draws}{tune}{opts}`.")
    return L


def _breaks(res, variant, c):
    """`` (breaks: ...)`` naming what a parameter set's loop or held-out runs break, or ""."""
    what = list(res.margins.get((variant, c), {}).get("robust_violation", {}))
    what += [k for k in res.held_out_violation.get((variant, c), {}) if k not in what]
    return f" (breaks: {', '.join(what)})" if what else ""


def _objective_deg(v):
    """A tuning objective for the report: degrees where feasible, else its tier in words."""
    if v != v:
        return "-"
    return f"{math.degrees(v):.4g} deg" if v < 1e6 else objective_text(v)


def _margin_cells(m):
    nom = m.get("nominal") if m else None
    if not nom:
        why = "n/a" if m else "-"
        return [why] * 5
    if not nom["stable"]:
        return ["unstable"] * 2 + [f"{m['worst']:.3g}", f"{m['p5']:.3g}", "-"]
    return [f"{max(nom['peak_sensitivity']):.3g}", f"{min(nom['disk_margin']):.3g}",
            f"{m['worst']:.3g}", f"{m['p5']:.3g}", f"{nom['noise_gain']:,.0f}"]


def _pareto(res, path):
    from twinrotor.viz.plots import save_figure

    return save_figure(_pareto_figure(res), path)


def _pareto_figure(res):
    from twinrotor.viz.plots import config_label, legend_outside, plt, scheme_styles

    t = res.table[(res.table["plant"] == "nominal") & (res.table["variant"] == res.ranked)]
    kinds = [k for k in DISTURBANCES if k in set(t["disturbance"]) and k != "none"]
    style = scheme_styles(list(dict.fromkeys(res.table["controller"])))
    fig, axes = plt.subplots(1, len(kinds), figsize=(4.6 * len(kinds) + 1.8, 4.8), squeeze=False,
                             layout="constrained")
    handles = {}
    for ax, kind in zip(axes[0], kinds):
        g = t[t["disturbance"] == kind]
        pts = []
        for _, r in g.iterrows():
            e = math.degrees(np.mean([r[f"{a}_dist_error"] for a in _AX]))
            u = np.mean([r[f"{a}_effort_rms"] for a in _AX])
            color, _, marker = style[r["controller"]]
            # a legend, not labels at the points: points of close schemes do not hide each other
            handles[r["controller"]], = ax.plot(u, e, marker=marker, color=color, ms=7, ls="none",
                                                mfc="none" if marker in "os^vD<>ph8Hd" else color,
                                                mew=1.5, label=r["controller"])
            if np.isfinite(e):
                pts.append((u, e))
        front = sorted(p for p in pts if not any(q[0] <= p[0] and q[1] <= p[1] and q != p
                                                 for q in pts))
        if front:
            handles["Pareto front"], = ax.plot(*zip(*front), color="0.5", ls=(0, (1, 2)), lw=0.8,
                                               label="Pareto front")
        ax.set_yscale("log")
        ax.set_xlabel("effort: RMS voltage (V, mean of the axes)")
        ax.set_ylabel("disturbance-induced error (deg, mean of the axes, log)")
        ax.set_title(f"{kind} disturbance (held out)", fontsize=9)
        ax.grid(alpha=0.3, which="both")
    legend_outside(fig, list(handles.values()), list(handles))
    fig.suptitle(f"Disturbance-induced error against effort, nominal plant, {_label(res)} "
                 "(lower left is better; the RMS voltage includes the pitch trim)\n"
                 f"{config_label(res.config)}; random: mean over seeds "
                 f"{HELD_OUT_SEEDS[0]}-{HELD_OUT_SEEDS[-1]}", fontsize=10)
    return fig


def _steps(res, path):
    from twinrotor.viz.plots import save_figure

    return save_figure(_steps_figure(res), path)


def _steps_figure(res, run=None):
    """The steps of every scheme under each disturbance; ``run(scheme, config)`` gives a run
    with ``t`` and the logged signals (default :func:`twinrotor.closed_loop.simulate`)."""
    from twinrotor.closed_loop import simulate
    from twinrotor.viz.plots import config_label, legend_outside, plt, scheme_styles

    run = run or simulate
    schemes = list(dict.fromkeys(res.table["controller"]))
    style = scheme_styles(schemes)
    over = {c: {} for c in schemes}
    if res.budget:
        over = {c: res.tuning[c]["best"] for c in schemes if res.tuning.get(c, {}).get("feasible")}
    rows = (("theta", "ref_theta", "pitch angle (deg)", False),
            ("psi", "ref_psi", "yaw angle (deg)", False),
            ("theta", "ref_theta", "pitch error (deg)", True),
            ("psi", "ref_psi", "yaw error (deg)", True))
    fig, axes = plt.subplots(len(rows), len(DISTURBANCES),
                             figsize=(4.4 * len(DISTURBANCES) + 1.8, 10.6), squeeze=False,
                             sharex=True, layout="constrained")
    for j, kind in enumerate(DISTURBANCES):
        tr = None
        for c, o in over.items():
            tr = run(c, res.config.with_overrides({**o, "disturbance.kind": kind,
                                                   "sim.duration": 6.0, "metrics.error_t0": 0.0,
                                                   "sim.sse_window": 0.0}))
            color, ls, _ = style[c]
            for i, (sig, ref, _, err) in enumerate(rows):
                y = np.degrees(tr[ref] - tr[sig]) if err else np.degrees(tr[sig])
                axes[i, j].plot(tr.t, y, color=color, ls=ls, lw=1.2, label=c)
        for i, (sig, ref, name, err) in enumerate(rows):
            ax = axes[i, j]
            if tr is not None and not err:
                ax.plot(tr.t, np.degrees(tr[ref]), color="0.6", lw=0.8, ls=(0, (2, 2)))
            if err:
                ax.axhline(0.0, color="0.6", lw=0.6)
                ax.set_ylim(-3.0, 3.0)  # the error's detail, where the schemes differ
            ax.set_ylabel(name)
            ax.grid(alpha=0.3)
            if i == 0:
                ax.set_title(f"{kind} disturbance (held out), 0-6 s", fontsize=9)
        axes[-1, j].set_xlabel("Time (s)")
    legend_outside(fig)
    kinds = {res.config.value("ref.kind_pitch"), res.config.value("ref.kind_yaw")}
    what = (f"The {math.degrees(res.config.value('sim.ref_pitch') - res.config.value('sim.theta0')):.3g}"
            " deg step" if kinds == {"step"} else "The " + "/".join(sorted(kinds)) + " reference")
    fig.suptitle(f"{what} of every scheme, {_label(res)} (dashed grey: the reference; rows 3-4: "
                 "the error r - y within +/-3 deg)\n" + config_label(res.config), fontsize=10)
    return fig


def _dob_figure(res, path):
    from twinrotor.viz.plots import legend_outside, plt, save_figure

    d = res.dob
    settings = list(dict.fromkeys(d["setting"]))
    fig, axes_all = plt.subplots(len(settings), 2, figsize=(13, 3.8 * len(settings)),
                                 squeeze=False, layout="constrained")
    for axes, setting in zip(axes_all, settings):
        _dob_panels(axes, d[d["setting"] == setting], setting)
    legend_outside(fig)
    fig.suptitle("PID-DOB at its best nominal inertia against tau; dotted: the best PID-AFC at "
                 "the same dt")
    return save_figure(fig, path)


def _dob_panels(axes, d, setting):
    for dt, g in d.groupby("dt"):
        dob = g[g["controller"] == "pid-dob"]
        best = dob.loc[dob.groupby("dob.tau")["error_rms"].idxmin()]
        tau_ms = np.maximum(1e3 * best["dob.tau"].to_numpy(), 0.5)
        axes[0].plot(tau_ms, np.degrees(best["error_rms"]), "-o", label=f"PID-DOB, dt = {1e3 * dt:g} ms")
        axes[1].plot(tau_ms, best["chatter"], "-o", label=f"PID-DOB, dt = {1e3 * dt:g} ms")
        afc = g[g["controller"] == "pid-afc"].sort_values("error_rms").iloc[0]
        axes[0].axhline(math.degrees(afc["error_rms"]), ls=":", lw=1,
                        color=axes[0].lines[-1].get_color())
        axes[1].axhline(afc["chatter"], ls=":", lw=1, color=axes[1].lines[-1].get_color())
    for ax in axes:
        ax.set_xscale("log")
        ax.set_xlabel("Q-filter time constant tau (ms; 0 drawn at 0.5)")
        ax.grid(alpha=0.3, which="both")
        ax.set_title(setting, fontsize=9)
    axes[0].set_yscale("log")
    axes[0].set_ylabel("error RMS (deg, mean of axes and disturbances)")
    axes[1].set_ylabel("voltage chatter (V, largest)")
