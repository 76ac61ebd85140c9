"""``twinrotor compare``: every registered scheme under the same tests, ranked.

:func:`compare_schemes` runs, with the compiled sweep, every registered scheme (the paper's five, the
baselines ``lqr-i``, ``pid-dob``, ``adrc``, and any loaded plugin's) on an evaluation set that is
*held out* from tuning (:data:`HELD_OUT`: the random disturbance over seeds 100-104, a sine of
0.13 Hz instead of 0.08, pulses of another period and delay, and ``draws`` Monte-Carlo plants,
each of :data:`SPREAD`'s fields uniform within +/- its fraction; the controllers keep the nominal
model; common random numbers across schemes), plus no disturbance.

With ``tune=N`` every scheme is first tuned (:func:`twinrotor.engines.tune.tune_gains`) with the same
optimiser, the same budget of N evaluations, the same points per generation and the same
training set (:data:`TRAINING`: sine at the configured frequency, pulses at the configured
timing, random with seeds 0-2, the nominal plant), and both its defaults and its tuned
parameters are evaluated on the held-out set; the ranking is then that of the tuned ("equal
effort") results. A scheme whose tuning meets no constraint has no tuned result, and the report
names why.

Per scheme, parameter set ("default" or "tuned") and disturbance, as mean +/- sd over the runs:

- the disturbance-induced error (rad): the RMS over time of the outputs (theta, psi) of the
  disturbed run minus those of the same run without the disturbance (nominal plant, from the
  logged signals of :func:`twinrotor.closed_loop.simulate`); on the Monte-Carlo plants the error
  RMS over t >= ``metrics.error_t0`` (:data:`ERROR_AFTER` s after the step, when it has settled);
- settling time (s), overshoot (%), IAE (rad s), ITAE (rad s^2): the step response;
- effort, the RMS voltage (V), and the voltage chatter (V); the jerk RMS (20 Hz, rad/s^3);
- the saturation fraction;
- "stable": the share of runs that did not diverge, and 0 when the linearised loop (nominal
  plant, :func:`twinrotor.analysis.loop.loop_model`) has a pole on or outside the unit circle;
  "settled": the share of runs whose both axes end in the settling band (a separate column).

The report: the training and held-out sets, the evaluations per scheme, the defaults and the
tuned results side by side, a ranking on the disturbance-induced error and one on the step
response, a Pareto figure (error against effort), step-response figures with the error below,
and the matched-bandwidth study of the AFC against a disturbance observer (:func:`dob_study`).
:func:`write_report` writes ``compare.md``. The units above are those of
:attr:`Comparison.table` (SI); ``compare.md`` shows every angle-based quantity in degrees (deg,
deg s, deg s^2, deg/s^3) and fractions in percent, each column head naming its unit.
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

__all__ = ["compare_schemes", "compare_work", "Comparison", "write_report", "dob_study", "SPREAD", "SEEDS",
           "ERROR_AFTER", "DISTURBANCES", "OUTPUT_FILES", "TRAINING", "HELD_OUT", "HELD_OUT_SEEDS",
           "TRAINING_SEEDS", "disturbance_error", "headline"]

#: The names the report writes in its directory (:class:`twinrotor.outdir.OutputDir`).
OUTPUT_FILES = ("compare.md", "figures/*.png")

#: Monte-Carlo spread of the true plant (fractions): the controllers keep the nominal model.
SPREAD = (("J_p", 0.2), ("J_y", 0.2), ("m_h", 0.2), ("l_cm", 0.2), ("K_pp", 0.2), ("K_yy", 0.2),
          ("D_p", 0.2), ("D_y", 0.2))
#: The random disturbance's seeds of tuning and of evaluation, and the evaluation's signals
#: (the held-out set is tune's own, :data:`twinrotor.engines.tune.HELD_OUT`).
from twinrotor.engines.tune import HELD_OUT, HELD_OUT_SEEDS, TRAINING_SEEDS  # noqa: E402

SEEDS = len(HELD_OUT_SEEDS)
#: The disturbances tuning sees: their signals at the configuration's values.
TRAINING = ("sine", "pulse", "random")
#: The Monte-Carlo error RMS starts this long after the step (s), at most half the run.
ERROR_AFTER = 10.0
DISTURBANCES = ("none", "sine", "pulse", "random")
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

    runs: pd.DataFrame  # one row per run (variant, scheme, disturbance, seed, draw)
    table: pd.DataFrame  # per variant, scheme, disturbance and plant set: mean and sd per metric
    dob: pd.DataFrame  # the matched-bandwidth study
    config: Config  # the evaluation's configuration (held-out signals)
    draws: int
    rig: str | None
    seconds: float
    #: per scheme: the tuning's record (evaluations, feasible, reason, parameters); empty
    #: without ``tune``
    tuning: dict = dataclasses.field(default_factory=dict)
    budget: int | None = None  # evaluations per scheme (``tune``), None: defaults only
    #: per (variant, scheme): the linearised loop's spectral radius (nominal plant; NaN: none)
    radius: dict = dataclasses.field(default_factory=dict)
    error_t0: float = ERROR_AFTER
    #: the training set's signal parameters (the keys of :data:`HELD_OUT`)
    training: dict = dataclasses.field(default_factory=dict)

    @property
    def ranked(self) -> str:
        """The parameter set the ranking is on: ``tuned`` with a budget, else ``default``."""
        return "tuned" if self.budget else "default"


def compare_schemes(controllers=None, config: Config | None = None, *, draws: int = 20,
                    spread=SPREAD, workers=None, rig: str | None = None, progress=None,
                    dob: bool = True, tune: int | None = None) -> Comparison:
    """Run every scheme under the same tests on the held-out set and tabulate the metrics.

    Each scheme runs under no disturbance, the held-out sine, pulses and random seeds, on the
    nominal plant and on ``draws`` Monte-Carlo plants (the sets of :mod:`twinrotor.studies.compare`).
    With ``tune``, every scheme is first tuned with the same optimiser, evaluations and
    training set (:func:`twinrotor.engines.tune.tune_gains`), and the defaults and the tuned are compared
    side by side.

    Parameters
    ----------
    controllers : str or sequence of str, optional
        The schemes compared, by registered name (default: every registered one).
    config : Config or mapping, optional
        The base configuration (default: the defaults; ``rig`` overrides it).
    draws : int, default 20
        Monte-Carlo plants besides the nominal one.
    spread : sequence of (str, float)
        ``(plant field, fraction)``: each draw perturbs the field uniformly within +/- fraction
        (default +/-20 % on 8 fields).
    workers : int, optional
        Threads of the compiled loop (default: all cores).
    rig : str, optional
        A named rig (``"quanser"``: :data:`twinrotor.rig.RIGS`) for the sensors and actuators.
    progress : callable, optional
        Called with a line of text as each stage finishes.
    dob : bool, default True
        Also run the matched-bandwidth study of the AFC against a disturbance observer.
    tune : int, optional
        Evaluations per scheme of the equal-effort tuning (None: the defaults only).

    Returns
    -------
    Comparison
        ``runs`` (one row per run), ``table`` (per variant, scheme, disturbance and plant set: mean
        and sd of each metric), ``dob``, the tuning records and the evaluation's configuration.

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
    config = Config.of(config).with_overrides({"metrics.jerk_bandwidth": 20.0})
    plain = config.with_overrides({"metrics.error_t0": _DOB_T0})  # the DOB study's
    if rig:
        config = config.with_rig(rig)
    train = config
    error_t0 = min(ERROR_AFTER, 0.5 * config.value("sim.duration"))
    config = config.with_overrides({**HELD_OUT, "metrics.error_t0": error_t0})
    check_sets(train, config)
    if isinstance(controllers, str):
        controllers = (controllers,)
    schemes = tuple(controllers or SCHEMES.names())
    compare_work(schemes, draws, config, dob, tune)  # the whole comparison, before any run
    variants = {"default": {c: {} for c in schemes}}
    tuning = {}
    if tune:
        variants["tuned"] = {}
        pop = tune_population(tune)
        for i, c in enumerate(schemes):
            say(f"compare [tune {i + 1}/{len(schemes)}]: {c}, {tune} evaluations "
                f"({time.time() - t0:.0f} s)")
            tuning[c] = _tune_one(c, train, tune, pop, workers)
            if tuning[c]["feasible"]:
                variants["tuned"][c] = tuning[c]["best"]
    parts, dist, radius = [], [], {}
    for variant, per in variants.items():
        groups = [(tuple(per), {})] if variant == "default" else [((c,), v) for c, v in per.items()]
        for names, over in groups:
            if not names:
                continue
            base = {**config.overrides(), **over}
            say(f"compare [{variant}]: {', '.join(names)} on the nominal plant"
                + (f" and {draws} Monte-Carlo plants" if draws else "")
                + f" ({time.time() - t0:.0f} s)")
            for axes in _axes(names):
                what = (f"{len(names)} scheme(s) x "
                        f"{', '.join(map(str, dict(axes)['disturbance.kind']))}")
                say(f"compare [{variant}]:   nominal plant: {what} ({time.time() - t0:.0f} s)")
                parts.append(run_sweep(Sweep(axes=axes, base=base, chunk_size=500),
                                       workers=workers, progress=False)
                             .assign(plant="nominal", draw=-1, variant=variant))
                if draws:
                    say(f"compare [{variant}]:   {draws} Monte-Carlo plants: {what} "
                        f"({time.time() - t0:.0f} s)")
                    parts.append(run_sweep(Sweep(axes=axes, base=base, draws=draws,
                                                 spread=tuple(spread), chunk_size=2000),
                                           workers=workers, progress=False)
                                 .assign(plant="monte-carlo", variant=variant))
            for c in names:
                say(f"compare [{variant}]:   {c}: disturbance-induced error and the linear "
                    f"loop's spectral radius ({time.time() - t0:.0f} s)")
                cfg = config.with_overrides(over)
                dist.append(_disturbance_errors(c, cfg).assign(variant=variant))
                radius[(variant, c)] = _radius(c, cfg)
    runs = pd.concat(parts, ignore_index=True)
    runs = _derive(runs, config.value("sim.duration"), radius)
    table = _table(runs, pd.concat(dist, ignore_index=True))
    study = pd.DataFrame()
    if dob:
        say(f"compare [dob]: the AFC against a disturbance observer ({time.time() - t0:.0f} s)")
        ideal = dob_study(plain, workers=workers).assign(setting="ideal sensors")
        say(f"compare [dob]:   --rig quanser ({time.time() - t0:.0f} s)")
        study = pd.concat([ideal, dob_study(plain.with_rig("quanser"), workers=workers)
                           .assign(setting="--rig quanser")], ignore_index=True)
    return Comparison(runs.reset_index(drop=True), table, study, config, draws, rig,
                      time.time() - t0, tuning, tune, radius, error_t0,
                      {k: float(train.value(k)) for k in HELD_OUT})


def tune_population(budget: int) -> int:
    """Points per generation of the equal-effort tuning: the same for every scheme, about a fifth
    of the budget (at least 5, at most 60), so each scheme gets several generations."""
    return int(max(5, min(60, (int(budget) - 1) // 5)))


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
    the tuning (``tune`` points per scheme, each on the training set's 5 runs) and the fixed DOB
    study (:func:`dob_study`, twice: ideal sensors and the rig; its shortest period is 0.5 ms)."""
    if tune is not None and (isinstance(tune, bool) or not isinstance(tune, (int, np.integer))
                             or tune < 6):
        raise TwinrotorInputError(f"--tune {tune!r}: evaluations per scheme, a whole number of at "
                                  "least 6 (the start and one generation of 5 points)")
    from twinrotor.codegen.size import check_config

    for scheme in schemes:  # every scheme's generated loop within the size limit, before any run
        check_config(scheme, config)
    sets = 2 if tune else 1
    runs = sets * len(schemes) * (len(DISTURBANCES) - 1 + SEEDS) * (1 + int(draws))
    tuning = len(schemes) * int(tune or 0) * (len(TRAINING) - 1 + len(TRAINING_SEEDS))
    study = 2 * len(_DOB_DTS) * 9 * (len(_DOB_TAUS) * len(_DOB_SCALES) + len(_DOB_SCALES) + 1)
    samples = round(config.value("sim.duration") / min(_DOB_DTS)) if dob else config.n_steps
    return check_work(Work(f"compare --draws {draws}{f' --tune {tune}' if tune else ''}: "
                           f"{len(schemes)} schemes x {len(DISTURBANCES) - 1 + SEEDS} disturbance "
                           f"runs x {1 + int(draws):,} plants" + (" x 2 parameter sets + the "
                                                                   "tuning" if tune else "")
                           + (" + the DOB study" if dob else ""),
                           runs + tuning + (study if dob else 0), samples, held=runs),
                      hint="fewer --draws, --tune or --controller, or a shorter sim.duration")


def _axes(names):
    return ((("controller", names), ("disturbance.kind", DISTURBANCES[:-1])),
            (("controller", names), ("disturbance.kind", ("random",)),
             ("disturbance.seed", HELD_OUT_SEEDS)))


def _tune_one(scheme, train, budget, population, workers):
    from twinrotor.engines.tune import tune_gains

    try:
        r = tune_gains(scheme, train, disturbances=TRAINING, draws=0, budget=math.inf,
                       max_evaluations=int(budget), population=population, workers=workers,
                       held_out=False)  # compare evaluates on its own held-out set
    except TwinrotorInputError as exc:  # e.g. a plugin that marks nothing tunable
        return {"feasible": False, "reason": str(exc), "evaluations": 0, "keys": (),
                "best": {}, "seconds": 0.0, "objective_start": math.nan,
                "objective_best": math.nan}
    return {"feasible": r.feasible, "reason": "" if r.feasible else r.failure(),
            "evaluations": r.evaluations, "keys": r.keys, "best": r.best, "start": r.start,
            "seconds": r.seconds, "objective_start": r.objective_start,
            "objective_best": r.objective_best}


def _disturbance_errors(scheme, config):
    """Rows of the disturbance-induced error on the nominal plant: every disturbed run of the
    evaluation set against the same run without the disturbance (the VM's logged signals)."""
    from twinrotor.closed_loop import simulate

    calm = simulate(scheme, config.with_overrides({"disturbance.kind": "none"}))
    rows = []
    for kind in DISTURBANCES[1:]:
        for seed in (HELD_OUT_SEEDS if kind == "random" else (0,)):
            tr = simulate(scheme, config.with_overrides({"disturbance.kind": kind,
                                                         "disturbance.seed": seed}))
            rows.append({"controller": scheme, "disturbance.kind": kind,
                         "disturbance.seed": seed, **disturbance_error(tr, calm)})
    return pd.DataFrame(rows)


def _radius(scheme, config):
    """The spectral radius of the linearised loop at the start's pitch, nominal plant; NaN where
    the analysis does not apply (its reason is not needed: the column then says n/a)."""
    from twinrotor.analysis.loop import loop_model

    try:
        m = loop_model(config, scheme, theta0=config.value("sim.theta0"))
        return float(np.max(np.abs(m.poles())))
    except Exception:  # noqa: BLE001 - a scheme the linear analysis cannot take
        return math.nan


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


def _table(runs, dist):
    rows = []
    for (variant, ctrl, kind, plant), g in runs.groupby(
            ["variant", "controller", "disturbance.kind", "plant"], sort=False):
        r = {"variant": variant, "controller": ctrl, "disturbance": kind, "plant": plant,
             "runs": len(g), "stable": float(g["stable"].mean()),
             "settled": float(g["settled"].mean()),
             "diverged": float(g["diverged"].astype(float).mean())}
        fine = g[~g["diverged"].astype(bool)]
        d = dist[(dist["variant"] == variant) & (dist["controller"] == ctrl)
                 & (dist["disturbance.kind"] == kind)] if plant == "nominal" else dist.iloc[:0]
        for m, _, _ in _METRICS:
            for a in _AX:
                if m == "dist_error":
                    v = (d[f"{a}_dist_error"].astype(float).dropna() if plant == "nominal"
                         else fine[f"{a}_error_rms"].astype(float))
                    if kind == "none":
                        v = v.iloc[:0] if plant == "monte-carlo" else pd.Series([0.0])
                else:
                    v = fine[f"{a}_{m}"].astype(float)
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
_COLORS = ("k", "C0", "C1", "C2", "C3", "C4", "C5", "C6", "C8", "C9")
_LINES = ("-", "--", ":", "-.", (0, (5, 1, 1, 1, 1, 1)), (0, (1, 1)), (0, (8, 2)),
          (0, (3, 1, 1, 1)), (0, (6, 2, 2, 2)), (0, (2, 3)))
_MARKERS = ("o", "s", "^", "v", "D", "P", "X", "*", "<", ">")


def _style(schemes):
    """{scheme: (colour, line style, marker)}: each scheme its own colour, line and marker."""
    return {c: (_COLORS[i % len(_COLORS)], _LINES[i % len(_LINES)], _MARKERS[i % len(_MARKERS)])
            for i, c in enumerate(schemes)}


def _score(table, plant, variant):
    """Per scheme: the mean over the disturbances (the disturbance-induced error: over sine,
    pulse and random) and the axes of each metric, and the stable and settled shares."""
    t = table[(table["plant"] == plant) & (table["variant"] == variant)]
    out = {}
    for ctrl, g in t.groupby("controller", sort=False):
        gd = g[g["disturbance"] != "none"]
        out[ctrl] = {m: float(np.mean([(gd if m in ("dist_error", "error_rms") else g)[f"{a}_{m}"]
                                       .mean() for a in _AX])) for m, _, _ in _METRICS}
        out[ctrl]["stable"] = float(g["stable"].mean())
        out[ctrl]["settled"] = float(g["settled"].mean())
    return out


def _label(res, variant=None):
    variant = variant or res.ranked
    return (f"equal-effort tuned ({res.budget} evaluations each)" if variant == "tuned"
            else "default parameters")


def headline(res) -> str:
    """Which scheme wins what, in one paragraph with numbers, each with its criterion."""
    v = res.ranked
    s = _score(res.table, "nominal", v)
    if not s:
        return "No scheme has a result to rank (every tuning was infeasible)."
    nan_last = lambda m: (lambda c: (math.isnan(s[c][m]), s[c][m]))  # noqa: E731
    best = lambda m: min(s, key=nan_last(m))  # noqa: E731
    e, ts, ef = best("dist_error"), best("settling_time"), best("effort_rms")
    txt = (f"Ranked: the {_label(res)} results on the held-out set. Lowest disturbance-induced "
           "error (RMS over time of the disturbed minus the undisturbed theta and psi, nominal "
           f"plant, mean over the sine, pulse and random disturbances and both axes): {e} "
           f"({math.degrees(s[e]['dist_error']):.3g} deg"
           + "".join(f"; {c} {math.degrees(s[c]['dist_error']):.3g}"
                     for c in ("pid", "pid-afc") if c in s and c != e)
           + f"). Fastest settling of the step (mean settling time over the disturbances and "
           f"axes): {ts} ({s[ts]['settling_time']:.2f} s). Least effort (RMS voltage): {ef} "
           f"({s[ef]['effort_rms']:.3g} V).")
    if res.draws:
        m = _score(res.table, "monte-carlo", v)
        rob = sorted(m, key=lambda c: (-m[c]["stable"], -m[c]["settled"]))
        txt += (f" Over {res.draws} plants within +/-20 % (stable = not diverged and a stable "
                "linearised nominal loop; settled = both axes in the band at the end): "
                + ", ".join(f"{c} {100 * m[c]['stable']:.0f} % stable, "
                            f"{100 * m[c]['settled']:.0f} % settled" for c in rob) + ".")
    bad = [c for c, t in res.tuning.items() if not t["feasible"]]
    if bad:
        txt += " No feasible tuning (not ranked): " + ", ".join(bad) + "."
    return txt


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


def _held_sets(res):
    return " ".join(f"--set {k}={v:g}" for k, v in HELD_OUT.items()) + \
        f" --set metrics.jerk_bandwidth=20 --set metrics.error_t0={res.error_t0:g}"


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
        "| none | - | the step alone |",
        f"| plants | the nominal plant | the nominal plant and {res.draws} Monte-Carlo plants "
        "(" + ", ".join(f"{f} +/-{100 * v:g} %" for f, v in SPREAD) + ") |"]


def _markdown(res):
    t = res.table
    rig = ' --rig ' + res.rig if res.rig else ''
    tune = f" --tune {res.budget}" if res.budget else ""
    variants = ["default"] + (["tuned"] if res.budget else [])
    L = [f"# Every scheme under the same tests{' on the rig (--rig ' + res.rig + ')' if res.rig else ''}",
         "", f"Provenance: {provenance_text(res.config)}.", ""]
    L.append(f"Written by `twinrotor compare{rig} --draws {res.draws}{tune}`: "
             f"{t['controller'].nunique()} schemes, the disturbances {', '.join(DISTURBANCES)}, "
             f"on the held-out set below. Ranked: the **{_label(res)}** results"
             + (" (the defaults are shown beside them, not ranked)." if res.budget else
                " (no tuning: `--tune N` ranks the schemes after the same tuning effort).")
             + " Angles in degrees at this edge.")
    L += ["", "## Training and held-out sets", ""]
    L.append("Tuning sees only the training set; every result of this report is on the held-out "
             "set (disjoint: other sine frequency, other pulse timing, other random seeds, other "
             "plants).")
    L += [""] + _sets(res) + [""]
    if res.budget:
        L += ["## Equal-effort tuning", ""]
        L.append(f"Every scheme: the same optimiser (differential evolution over the logarithms "
                 f"of its tunable parameters, each within [0.25, 4] x its default), the same "
                 f"budget of {res.budget} evaluations (points; {tune_population(res.budget)} per "
                 "generation), the same training set and objective "
                 "(`itae + 0.001*jerk_rms + 0.01*effort_rms`, constraints: no divergence, both "
                 "axes settled, saturation <= 5 %).")
        # no seconds: they vary from run to run, and the report stays byte-identical
        L += ["", "| scheme | tuned parameters | evaluations | training objective: "
              "default -> tuned | result |", "|---|---|---|---|---|"]
        for c, r in res.tuning.items():
            what = "feasible" if r["feasible"] else f"**no feasible point**: {r['reason']}"
            L.append(f"| {c} | {', '.join(r['keys']) or '-'} | {r['evaluations']} | "
                     f"{r['objective_start']:.4g} -> "
                     f"{r['objective_best']:.4g} | {what} |")
        L.append("")
    L += ["## Headline", "", headline(res), ""]
    L += ["## Ranking: disturbance rejection (nominal plant)", ""]
    L.append("The disturbance-induced error: the RMS over the whole run of the disturbed theta and "
             "psi minus those of the same run without the disturbance; mean over both axes and "
             "the held-out sine, pulse and random (5 seeds) disturbances. Rank among the "
             f"{_label(res)} results.")
    L.append("")
    sc = {v: _score(t, "nominal", v) for v in variants}
    rk = sc[res.ranked]
    order = sorted(sc["default"], key=lambda c: (c not in rk, rk.get(c, {}).get("dist_error",
                                                                                 math.inf)))
    ranks = {c: i + 1 for i, c in enumerate(sorted(rk, key=lambda c: rk[c]["dist_error"]))}
    heads = ["scheme"] + [f"{v} (deg)" for v in variants] + ["rank"]
    L += ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
    for c in order:
        cells = [f"{math.degrees(sc[v][c]['dist_error']):.3g}" if c in sc[v] else
                 "no feasible tuning" for v in variants]
        L.append(f"| {c} | " + " | ".join(cells) + f" | {ranks.get(c, '-')} |")
    L.append("")
    L += ["## Ranking: step response and effort (nominal plant)", ""]
    L.append("Mean over the four disturbances and both axes; each cell default" +
             (" / tuned" if res.budget else "") + f"; (rank) among the {_label(res)} results.")
    L.append("")
    cols = [("settling_time", "settling"), ("overshoot", "overshoot"), ("iae", "IAE"),
            ("effort_rms", "RMS voltage"), ("voltage_chatter_rms", "chatter"),
            ("jerk_rms", "jerk 20 Hz"), ("saturation_fraction", "saturated")]
    mr = {m: {c: i + 1 for i, c in enumerate(sorted(rk, key=lambda c: rk[c][m]))} for m, _ in cols}
    L += ["| scheme | " + " | ".join(_head(m, h) for m, h in cols) + " |",
          "|---|" + "---|" * len(cols)]
    for c in order:
        cells = []
        for m, _ in cols:
            vals = " / ".join(f"{_edge(m, sc[v][c][m]):.3g}" if c in sc[v] else "-"
                              for v in variants)
            cells.append(vals + (f" ({mr[m][c]})" if c in mr[m] else ""))
        L.append(f"| {c} | " + " | ".join(cells) + " |")
    L.append("")
    L += ["## Stable and settled", ""]
    L.append("Stable: the run did not diverge and the linearised loop of the scheme on the "
             "nominal plant (at the start's pitch) has every pole inside the unit circle "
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
            if c not in sc[v]:
                continue
            rad = res.radius.get((v, c), math.nan)
            row = [c, v, "n/a" if math.isnan(rad) else f"{rad:.6f}",
                   f"{100 * sc[v][c]['stable']:.0f}", f"{100 * sc[v][c]['settled']:.0f}"]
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
                 "from the means and counted in the stable column. "
                 + ("Disturbance error: the disturbance-induced error (disturbed minus undisturbed "
                    "outputs, RMS over time)." if plant == "nominal" else
                    f"Disturbance error: here the error RMS over t >= {res.error_t0:g} s (after "
                    "the step has settled; the undisturbed run of each plant is not simulated)."))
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
             "sweep --controller C --disturbance D --draws N "
             + " ".join(f"--spread {f}={v:g}" for f, v in SPREAD) + f" {_held_sets(res)}`"
             + (f" `--rig {res.rig}`" if res.rig else "") + ". The whole report: `twinrotor "
             f"compare{rig}{tune}`.")
    return L


def _pareto(res, path):
    from twinrotor.viz.plots import config_label, plt, save_figure

    t = res.table[(res.table["plant"] == "nominal") & (res.table["variant"] == res.ranked)]
    kinds = [k for k in DISTURBANCES if k in set(t["disturbance"]) and k != "none"]
    style = _style(list(dict.fromkeys(res.table["controller"])))
    fig, axes = plt.subplots(1, len(kinds), figsize=(4.6 * len(kinds), 4.8), squeeze=False,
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
            handles[r["controller"]], = ax.plot(u, e, marker, color=color, ms=7, ls="none",
                                                mfc="none" if marker in "os^vD<>" else color,
                                                mew=1.5, label=r["controller"])
            if np.isfinite(e):
                pts.append((u, e))
        front = sorted(p for p in pts if not any(q[0] <= p[0] and q[1] <= p[1] and q != p
                                                 for q in pts))
        if front:
            handles["Pareto front"], = ax.plot(*zip(*front), "k--", lw=0.8, label="Pareto front")
        ax.set_yscale("log")
        ax.set_xlabel("effort: RMS voltage (V, mean of the axes)")
        ax.set_ylabel("disturbance-induced error (deg, mean of the axes, log)")
        ax.set_title(f"{kind} disturbance (held out)", fontsize=9)
        ax.grid(alpha=0.3, which="both")
    fig.legend(list(handles.values()), list(handles), loc="outside right center", fontsize=8,
               frameon=False)
    fig.suptitle(f"Disturbance-induced error against effort, nominal plant, {_label(res)} "
                 "(lower left is better; the RMS voltage includes the pitch trim)\n"
                 f"{config_label(res.config)}; random: mean over seeds "
                 f"{HELD_OUT_SEEDS[0]}-{HELD_OUT_SEEDS[-1]}", fontsize=10)
    return save_figure(fig, path)


def _steps(res, path):
    from twinrotor.closed_loop import simulate
    from twinrotor.viz.plots import config_label, plt, save_figure

    schemes = list(dict.fromkeys(res.table["controller"]))
    style = _style(schemes)
    over = {c: {} for c in schemes}
    if res.budget:
        over = {c: res.tuning[c]["best"] for c in schemes if res.tuning.get(c, {}).get("feasible")}
    rows = (("theta", "ref_theta", "pitch angle (deg)", False),
            ("psi", "ref_psi", "yaw angle (deg)", False),
            ("theta", "ref_theta", "pitch error (deg)", True),
            ("psi", "ref_psi", "yaw error (deg)", True))
    fig, axes = plt.subplots(len(rows), len(DISTURBANCES),
                             figsize=(4.4 * len(DISTURBANCES), 10.6), squeeze=False, sharex=True,
                             layout="constrained")
    for j, kind in enumerate(DISTURBANCES):
        tr = None
        for c, o in over.items():
            tr = simulate(c, res.config.with_overrides({**o, "disturbance.kind": kind,
                                                        "sim.duration": 6.0,
                                                        "metrics.error_t0": 0.0}))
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
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside right center", fontsize=8, frameon=False)
    kinds = {res.config.value("ref.kind_pitch"), res.config.value("ref.kind_yaw")}
    what = (f"The {math.degrees(res.config.value('sim.ref_pitch') - res.config.value('sim.theta0')):.3g}"
            " deg step" if kinds == {"step"} else "The " + "/".join(sorted(kinds)) + " reference")
    fig.suptitle(f"{what} of every scheme, {_label(res)} (dashed grey: the reference; rows 3-4: "
                 "the error r - y within +/-3 deg)\n" + config_label(res.config), fontsize=10)
    return save_figure(fig, path)


def _dob_figure(res, path):
    from twinrotor.viz.plots import plt, save_figure

    d = res.dob
    settings = list(dict.fromkeys(d["setting"]))
    fig, axes_all = plt.subplots(len(settings), 2, figsize=(11, 3.8 * len(settings)),
                                 squeeze=False)
    for axes, setting in zip(axes_all, settings):
        _dob_panels(axes, d[d["setting"] == setting], setting)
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
        ax.legend(fontsize=7)
        ax.set_title(setting, fontsize=9)
    axes[0].set_yscale("log")
    axes[0].set_ylabel("error RMS (deg, mean of axes and disturbances)")
    axes[1].set_ylabel("voltage chatter (V, largest)")
