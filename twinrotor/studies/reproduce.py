"""``twinrotor reproduce``: the paper's Tables 5-8 and Figures 10-15 beside the published numbers.

:func:`reproduce` runs, with the compiled closed loop of :mod:`twinrotor.engines.sweep`:

1. the **calibration** of what the paper leaves open, each a least-squares fit of its published
   rows (settling time, overshoot, peak time; squared relative residuals; the random rows use
   the mean over 10 seeds): the disturbance injection gains (PID rows; the paper's amplitudes
   carry no torque unit), with and without the eq. (16) feed-forward; the AFC's estimated
   inertia (PID-AFC rows); the learning law's phi and psi per axis (PID-AFC-IL rows); the
   self-tuner's upper Kp and Kd levels per axis (ST-PID-AFC rows);
2. all five schemes under the three disturbances with :meth:`Config.paper` (Tables 5 and 6),
   which holds those fitted values (the report says where a fit moved from them);
3. the body-jerk RMS of PID without disturbance, PID and PID-AFC-IL under the pulse and the
   random disturbance (Tables 7 and 8), per sample and band-limited;
4. the jerk claim examined: the jerk's convergence as dt -> 0, and the improvement of PID-AFC-IL
   over PID across the AFC's timing, the jerk's bandwidth, disturbance smoothing and the RMS
   window, with the settings under which each published number is reproduced;
5. variant runs that explain the cells that differ from the paper by more than 15 %;

and writes ``report.md`` and PNG figures into the output directory. The report holds no timing
or other run-dependent text: rerunning on an unchanged tree rewrites the same files.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import numpy as np
import pandas as pd

from twinrotor import paper
from twinrotor.closed_loop import simulate
from twinrotor.outdir import write_text
from twinrotor.params import Config
from twinrotor.result import provenance_text
from twinrotor.engines.sweep import Sweep, run_sweep

__all__ = ["Calibration", "calibrate", "calibrate_inertia", "calibrate_axes", "reproduce",
           "ReproduceResult", "TOLERANCE", "JERK_BANDWIDTH", "OUTPUT_FILES"]

#: The names the report writes in its directory (:class:`twinrotor.outdir.OutputDir`).
OUTPUT_FILES = ("report.md", "figures/*.png")

#: Relative difference above which a cell is explained in the report.
TOLERANCE = 0.15
#: The jerk bandwidth of the report's jerk (Hz; :data:`twinrotor.paper.PAPER_CONFIG`).
JERK_BANDWIDTH = paper.PAPER_CONFIG["metrics.jerk_bandwidth"]
_FIT_METRICS = ("settling_time", "overshoot", "peak_time")
_AXES = ("pitch", "yaw")


@dataclasses.dataclass
class Calibration:
    """Result of :func:`calibrate`."""

    gain_pitch: float  # N m per unit of the paper's signal
    gain_yaw: float
    k_ff: float  # feed-forward setting of the PID that fits the published PID rows best
    cost: dict  # {(k_ff, axis): cost at that axis's best gain}
    residuals: dict  # {axis: {(kind, metric): relative residual}} at the fitted gains
    curves: pd.DataFrame  # cost per axis against gain, for each k_ff
    single_gain: float  # best common gain for both axes
    single_cost: float
    seeds: int
    inertia_scale: float = math.nan  # fitted IN / effective inertia (PID-AFC rows)
    inertia_cost: float = math.nan
    inertia_curve: dict = dataclasses.field(default_factory=dict)


def calibrate(quick: bool = False, workers=None, target=None) -> Calibration:
    """Fit the disturbance injection gains to the published PID rows (see the module docstring).

    ``target``: the table to fit, shaped like :data:`twinrotor.paper.TABLE_5_6` (default: the
    paper's).
    """
    target = target or paper.TABLE_5_6
    n_grid, seeds = (10, 2) if quick else (36, 10)
    gains = tuple(float(g) for g in np.round(np.geomspace(0.01, 0.3, n_grid), 6))
    df = _pid_grid(gains, (0.0, 1.0), seeds, workers)
    _cost_t = lambda grp, axis: _cost(grp, axis, "pid", target)
    rows = []
    for (k_ff, g), grp in df.groupby(["pid.k_ff", "disturbance.gain"]):
        for axis in _AXES:
            rows.append({"k_ff": k_ff, "gain": g, "axis": axis, "cost": _cost_t(grp, axis)[0]})
    curves = pd.DataFrame(rows)
    best = {}
    for (k_ff, axis), grp in curves.groupby(["k_ff", "axis"]):
        i = grp["cost"].idxmin()
        best[(k_ff, axis)] = (grp.loc[i, "gain"], grp.loc[i, "cost"])
    k_ff = min((0.0, 1.0), key=lambda k: best[(k, "pitch")][1] + best[(k, "yaw")][1])
    # refine each axis around its best grid point
    fitted = {}
    for axis in _AXES:
        g0 = best[(k_ff, axis)][0]
        i = gains.index(g0)
        lo, hi = gains[max(i - 1, 0)], gains[min(i + 1, len(gains) - 1)]
        fine = tuple(float(g) for g in np.round(np.linspace(lo, hi, 5 if quick else 13), 6))
        dff = _pid_grid(fine, (k_ff,), seeds, workers)
        costs = {g: _cost_t(grp, axis)[0] for g, grp in dff.groupby("disturbance.gain")}
        g_best = min(costs, key=costs.get)
        fitted[axis] = g_best
        curves = pd.concat([curves, pd.DataFrame(
            [{"k_ff": k_ff, "gain": g, "axis": axis, "cost": c} for g, c in costs.items()])],
            ignore_index=True)
    # single common gain, for comparison
    both = curves[curves["k_ff"] == k_ff].groupby("gain")["cost"].sum()
    both = both[both.index.isin(gains)]
    single = float(both.idxmin())
    # final residuals with the two gains together (the axes are weakly coupled)
    final = _pid_runs([(fitted["pitch"], fitted["yaw"])], k_ff, seeds, workers)
    residuals = {axis: _cost_t(final, axis)[1] for axis in _AXES}
    cost = {(k, a): float(best[(k, a)][1]) for (k, a) in best}
    cost[(k_ff, "pitch")] = float(_cost_t(final, "pitch")[0])
    cost[(k_ff, "yaw")] = float(_cost_t(final, "yaw")[0])
    return Calibration(fitted["pitch"], fitted["yaw"], k_ff, cost, residuals, curves, single,
                       float(both.min()), seeds)


def calibrate_inertia(base, quick: bool = False, workers=None, seeds: int = 10):
    """Fit the AFC's estimated inertia (``afc.inertia_scale``, a fraction of the effective
    inertia) to the published PID-AFC rows; returns (scale, cost, curve {scale: cost})."""
    grid = tuple(float(x) for x in np.round(np.arange(0.3, 1.91, 0.2 if quick else 0.1), 3))
    curve = _inertia_costs(base, grid, seeds, workers)
    best = min(curve, key=curve.get)
    fine = tuple(float(x) for x in np.round(np.linspace(max(best - 0.1, 0.05), best + 0.1,
                                                        3 if quick else 9), 4))
    curve.update(_inertia_costs(base, fine, seeds, workers))
    best = min(curve, key=curve.get)
    return best, curve[best], dict(sorted(curve.items()))


#: Grids of the learning law's fit (per-sample phi, psi; kg m^2/rad, kg m^2 s/rad).
IL_PHI_GRID = (-1.6e-3, -8e-4, -4e-4, -2e-4, -1e-4, -5e-5, -2e-5, 2e-5, 5e-5, 1e-4, 2e-4)
IL_PSI_GRID = (0.0, 3e-5, 1e-4, 2e-4, 4e-4)
#: Grids of the self-tuner's fit (upper levels of Kp and Kd, times Table 4's).
ST_KP_GRID = (0.8, 0.9, 1.0, 1.1, 1.2, 1.4, 1.6, 1.8, 2.0, 2.2, 2.4, 2.6, 2.8, 3.0, 3.4, 3.8)
ST_KD_GRID = (0.6, 0.8, 1.0, 1.2, 1.4, 1.6, 1.8, 2.0)


def calibrate_axes(base, scheme, keys, grids, seeds: int = 10, workers=None, quick=False):
    """Fit two parameters per axis of ``scheme`` to its published rows, axis by axis.

    ``keys``: ``(stem1, stem2)`` (e.g. ``("il.phi", "il.psi")``: the fitted keys are
    ``stem_pitch``/``stem_yaw``); ``grids``: their values. The cost is the sum of squared
    relative residuals of settling time, overshoot and peak time of that axis's row under the
    three disturbances (random: the mean over ``seeds`` seeds), as for the gains. Returns
    ``{axis: (v1, v2, cost, {(v1, v2): cost})}``.
    """
    if quick:
        grids = tuple(g[::3] if len(g) > 3 else g for g in grids)
    out = {}
    for axis, sfx in zip(_AXES, ("_pitch", "_yaw")):
        k1, k2 = keys[0] + sfx, keys[1] + sfx
        sweep = Sweep(axes=(("controller", (scheme,)), (k1, grids[0]), (k2, grids[1]),
                            ("disturbance.kind", paper.DISTURBANCES),
                            ("disturbance.seed", tuple(range(seeds)))), base=base, chunk_size=2000)
        df = run_sweep(sweep, workers=workers, progress=False)
        df = df[(df["disturbance.kind"] == "random") | (df["disturbance.seed"] == 0)]
        curve = {(float(a), float(b)): _cost(g, axis, scheme)[0]
                 for (a, b), g in df.groupby([k1, k2])}
        (a, b) = min(curve, key=curve.get)
        out[axis] = (a, b, curve[(a, b)], curve)
    return out


def _inertia_costs(base, scales, seeds, workers):
    sweep = Sweep(axes=(("controller", ("pid-afc",)), ("afc.inertia_scale", scales),
                        ("disturbance.kind", paper.DISTURBANCES),
                        ("disturbance.seed", tuple(range(seeds)))), base=base,
                  chunk_size=1000)
    df = run_sweep(sweep, workers=workers, progress=False)
    df = df[(df["disturbance.kind"] == "random") | (df["disturbance.seed"] == 0)]
    out = {}
    for sc, grp in df.groupby("afc.inertia_scale"):
        out[float(sc)] = sum(_cost(grp, axis, "pid-afc")[0] for axis in _AXES)
    return out


def _pid_grid(gains, k_ffs, seeds, workers):
    sweep = Sweep(axes=(("controller", ("pid",)), ("pid.k_ff", k_ffs),
                        ("disturbance.kind", paper.DISTURBANCES), ("disturbance.gain", gains),
                        ("disturbance.seed", tuple(range(seeds)))), chunk_size=1000)
    df = run_sweep(sweep, workers=workers, progress=False)
    # the sine and the pulse do not depend on the seed: keep seed 0 of those
    return df[(df["disturbance.kind"] == "random") | (df["disturbance.seed"] == 0)]


def _pid_runs(gain_pairs, k_ff, seeds, workers):
    rows = []
    for gp, gy in gain_pairs:
        sweep = Sweep(axes=(("controller", ("pid",)), ("disturbance.kind", paper.DISTURBANCES),
                            ("disturbance.seed", tuple(range(seeds)))),
                      base={"pid.k_ff": k_ff, "disturbance.gain_pitch": gp,
                            "disturbance.gain_yaw": gy}, chunk_size=1000)
        df = run_sweep(sweep, workers=workers, progress=False)
        rows.append(df[(df["disturbance.kind"] == "random") | (df["disturbance.seed"] == 0)])
    return pd.concat(rows, ignore_index=True)


def _cost(df, axis, scheme="pid", target=None):
    """Sum of squared relative residuals of one axis's row of ``scheme`` (mean over the seeds)."""
    target = target or paper.TABLE_5_6
    res = {}
    for kind in paper.DISTURBANCES:
        sub = df[df["disturbance.kind"] == kind]
        pub = target[axis][kind][scheme]
        for j, m in enumerate(_FIT_METRICS):
            res[(kind, m)] = (float(sub[f"{axis}_{m}"].mean()) - pub[j]) / pub[j]
    return float(sum(r * r for r in res.values())), res


# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass
class ReproduceResult:
    """What :func:`reproduce` measured (also written into the report)."""

    calibration: Calibration
    fits: dict  # {"il": calibrate_axes(...), "st": ...}
    fitted: dict  # {key: fitted value} of every fitted parameter
    config: Config  # Config.paper(): what the tables use
    table: pd.DataFrame  # one row per (axis, disturbance, scheme, metric): paper, ours, rel_diff
    jerk: pd.DataFrame  # Tables 7 and 8 with ours
    headline: pd.DataFrame  # improvements of PID-AFC-IL over PID
    study: dict  # the jerk study: convergence, ranges, map
    report: Path
    figures: list
    seconds: float


_STAGES = ("calibrating the disturbance gains on the PID rows",
           "fitting the AFC's estimated inertia on the PID-AFC rows",
           "fitting the learning law (PID-AFC-IL rows) and the self-tuner (ST-PID-AFC rows)",
           "Tables 5 and 6: five schemes under three disturbances",
           "Tables 7 and 8: body jerk", "the jerk claim: convergence, timing, the map",
           "evidence for the cells that differ", "figures and report")


def reproduce(out="reports/paper", quick: bool = False, workers=None, progress=None) -> ReproduceResult:
    """Run the reproduction and write ``report.md`` and the figures into ``out``.

    ``progress``: called with one line of text at the start of each stage (e.g. ``print``).
    """
    t0 = time.perf_counter()
    say = progress or (lambda msg: None)
    stages = iter(enumerate(_STAGES, 1))

    def stage():
        i, what = next(stages)
        say(f"reproduce [{i}/{len(_STAGES)}]: {what} ({time.perf_counter() - t0:.0f} s)")

    out = Path(out)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    stage()
    cal = calibrate(quick=quick, workers=workers)
    base0 = {"disturbance.gain_pitch": cal.gain_pitch, "disturbance.gain_yaw": cal.gain_yaw,
             "pid.k_ff": cal.k_ff}
    stage()
    scale, cost, curve = calibrate_inertia(base0, quick=quick, workers=workers, seeds=cal.seeds)
    cal.inertia_scale, cal.inertia_cost, cal.inertia_curve = scale, cost, curve
    stage()
    b_afc = {**base0, "afc.inertia_scale": scale, "il.in_max": paper.PAPER_CONFIG["il.in_max"]}
    fits = {"il": calibrate_axes(b_afc, "pid-afc-il", ("il.phi", "il.psi"), (IL_PHI_GRID, IL_PSI_GRID),
                                 cal.seeds, workers, quick),
            "st": calibrate_axes(b_afc, "st-pid-afc", ("st.kp_max", "st.kd_max"),
                                 (ST_KP_GRID, ST_KD_GRID), cal.seeds, workers, quick)}
    fitted = {**base0, "afc.inertia_scale": scale}
    for name, stems in (("il", ("il.phi", "il.psi")), ("st", ("st.kp_max", "st.kd_max"))):
        for axis in _AXES:
            fitted[f"{stems[0]}_{axis}"], fitted[f"{stems[1]}_{axis}"] = fits[name][axis][:2]
    config = Config.paper()
    base = config.overrides()
    stage()
    table = _tables_5_6(base, workers, cal.seeds)
    stage()
    jerk, headline = _tables_7_8(config, workers, cal.seeds)
    stage()
    study = _jerk_study(config, quick, workers, cal.seeds)
    stage()
    evidence = _evidence(base, (config.value("disturbance.gain_pitch"),
                                config.value("disturbance.gain_yaw")), quick, workers, cal.seeds)
    stage()
    figures = _figures(out / "figures", config, cal, evidence, jerk, study)
    report = out / "report.md"
    res = ReproduceResult(cal, fits, fitted, config, table, jerk, headline, study, report, figures,
                          time.perf_counter() - t0)
    write_text(report, _markdown(res, evidence, quick))
    res.seconds = time.perf_counter() - t0
    return res


def _random_mean(df, keys):
    """Rows of the sine and pulse (seed 0) and of the random disturbance averaged over its seeds."""
    df = df[(df["disturbance.kind"] == "random") | (df["disturbance.seed"] == 0)]
    return df.groupby(keys, sort=False).mean(numeric_only=True)


def _tables_5_6(base, workers, seeds):
    sweep = Sweep(axes=(("controller", paper.SCHEMES), ("disturbance.kind", paper.DISTURBANCES),
                        ("disturbance.seed", tuple(range(seeds)))), base=base, chunk_size=200)
    mean = _random_mean(run_sweep(sweep, workers=workers, progress=False),
                        ["controller", "disturbance.kind"])
    rows = []
    for (c, kind), r in mean.iterrows():
        for axis in _AXES:
            pub = paper.TABLE_5_6[axis][kind][c]
            for j, m in enumerate(paper.METRICS):
                ours = float(r[f"{axis}_{m}"])
                rows.append({"axis": axis, "disturbance": kind, "scheme": c, "metric": m,
                             "paper": pub[j], "ours": ours, "rel_diff": (ours - pub[j]) / pub[j]})
    return pd.DataFrame(rows)


def _tables_7_8(config, workers, seeds):
    """The jerk RMS of PID without disturbance, PID and PID-AFC-IL under the pulse and the random
    disturbance (mean and sd over the seeds), per sample and band-limited."""
    base = config.overrides()
    sweep = Sweep(axes=(("controller", ("pid", "pid-afc-il")),
                        ("disturbance.kind", ("none", "pulse", "random")),
                        ("metrics.jerk_bandwidth", (0.0, JERK_BANDWIDTH)),
                        ("disturbance.seed", tuple(range(seeds)))), base=base, chunk_size=400)
    df = run_sweep(sweep, workers=workers, progress=False)
    df = df[(df["disturbance.kind"] == "random") | (df["disturbance.seed"] == 0)]
    rows, heads = [], []
    for bw in (0.0, JERK_BANDWIDTH):
        d = df[df["metrics.jerk_bandwidth"] == bw]
        none = d[(d["controller"] == "pid") & (d["disturbance.kind"] == "none")]
        for kind in ("pulse", "random"):
            cases = {"pid-none": none,
                     "pid": d[(d["controller"] == "pid") & (d["disturbance.kind"] == kind)],
                     "pid-afc-il": d[(d["controller"] == "pid-afc-il") & (d["disturbance.kind"] == kind)]}
            for case, g in cases.items():
                for i, axis in enumerate(_AXES):
                    v = g[f"{axis}_jerk_rms"]
                    rows.append({"bandwidth": bw, "disturbance": kind, "case": case, "axis": axis,
                                 "paper": paper.TABLE_7_8[kind][case][i], "ours": float(v.mean()),
                                 "sd": float(v.std(ddof=1)) if len(v) > 1 else 0.0})
            p = cases["pid"].sort_values("disturbance.seed")
            il = cases["pid-afc-il"].sort_values("disturbance.seed")
            for i, axis in enumerate(_AXES):
                imp = 100 * (p[f"{axis}_jerk_rms"].values - il[f"{axis}_jerk_rms"].values) \
                    / p[f"{axis}_jerk_rms"].values
                heads.append({"bandwidth": bw, "disturbance": kind, "axis": axis,
                              "paper": paper.HEADLINE[kind][i], "ours": float(imp.mean()),
                              "sd": float(imp.std(ddof=1)) if len(imp) > 1 else 0.0,
                              "paper_tables": 100 * (paper.TABLE_7_8[kind]["pid"][i]
                                                     - paper.TABLE_7_8[kind]["pid-afc-il"][i])
                              / paper.TABLE_7_8[kind]["pid"][i]})
    return pd.DataFrame(rows), pd.DataFrame(heads)


# ------------------------------------------------------------------------------------------------
#: The AFC timings of the jerk study: (label, overrides).
TIMINGS = (("delay 1 (one sample old)", {"afc.delay": 1, "afc.substeps": 1}),
           ("delay 1, 10x faster (10 substeps)", {"afc.delay": 1, "afc.substeps": 10}),
           ("delay 0 (non-causal bound)", {"afc.delay": 0, "afc.substeps": 1}))
#: The timing that is not a controller: ``afc.delay = 0`` solves the algebraic loop through the
#: plant exactly, so alpha = T_pid / IN and the disturbance vanishes whatever IN is; a bound,
#: left out of every count and verdict.
NON_CAUSAL = TIMINGS[2][0]
#: Within this many percentage points a published improvement counts as reproduced.
JERK_MATCH_PP = 10.0


def _jerk_study(config, quick, workers, seeds):
    """The jerk claim examined (module docstring, item 4)."""
    from twinrotor.analysis import inertia_model, inertia_ratio_range

    base = config.overrides()
    study = {}
    # (1) convergence as dt -> 0, the learning law's per-sample gains scaled with dt
    dts = (1e-3, 5e-4, 2.5e-4) if quick else (1e-3, 5e-4, 2.5e-4, 1e-4, 5e-5)
    rows = []
    for dt in dts:
        scaled = {k: config.value(k) * dt / 1e-3 for k in
                  ("il.phi_pitch", "il.psi_pitch", "il.phi_yaw", "il.psi_yaw")}
        for label, ctrl, extra in (("PID", "pid", {}), ("PID-AFC-IL, delay 1", "pid-afc-il", {}),
                                   ("PID-AFC-IL, delay 0 (non-causal bound)", "pid-afc-il", {"afc.delay": 0})):
            sweep = Sweep(axes=(("controller", (ctrl,)),
                                ("metrics.jerk_bandwidth", (0.0, JERK_BANDWIDTH))),
                          base={**base, **scaled, **extra, "sim.dt": dt, "disturbance.kind": "pulse"})
            for _, r in run_sweep(sweep, workers=workers, progress=False).iterrows():
                rows.append({"case": label, "dt": dt, "bandwidth": r["metrics.jerk_bandwidth"],
                             "pitch": r["pitch_jerk_rms"], "yaw": r["yaw_jerk_rms"]})
    study["convergence"] = pd.DataFrame(rows)
    # (2) the stable range of IN/J for each timing (the linearised loop, both axes alike)
    rng = []
    for label, t in TIMINGS:
        cfg = config.with_overrides(t)
        rr = inertia_ratio_range(model=inertia_model(cfg, 0.0, "pid-afc"), axis="both")
        rng.append({"timing": label, "low": rr.low, "high": rr.high})
    study["ranges"] = pd.DataFrame(rng)
    # (3) the map: timing x bandwidth x smoothing x window, pulse and random (mean, sd over seeds)
    bws = (0.0, 20.0) if quick else (0.0, 5.0, 10.0, 20.0, 50.0)
    taus = (0.0, 0.02) if quick else (0.0, 0.005, 0.01, 0.02)
    t0s = (0.0, 1.0)
    timings = TIMINGS[::2] if quick else TIMINGS
    n_seeds = 2 if quick else seeds
    parts = []
    for label, t in timings:
        sweep = Sweep(axes=(("controller", ("pid", "pid-afc-il")), ("disturbance.kind", ("pulse", "random")),
                            ("metrics.jerk_bandwidth", bws), ("disturbance.smoothing", taus),
                            ("metrics.jerk_t0", t0s), ("disturbance.seed", tuple(range(n_seeds)))),
                      base={**base, **t}, chunk_size=2000)
        df = run_sweep(sweep, workers=workers, progress=False)
        df = df[(df["disturbance.kind"] == "random") | (df["disturbance.seed"] == 0)]
        df["timing"] = label
        parts.append(df)
    df = pd.concat(parts, ignore_index=True)
    keys = ["timing", "disturbance.kind", "metrics.jerk_bandwidth", "disturbance.smoothing",
            "metrics.jerk_t0"]
    out = []
    for k, g in df.groupby(keys, sort=False):
        p = g[g["controller"] == "pid"].sort_values("disturbance.seed")
        il = g[g["controller"] == "pid-afc-il"].sort_values("disturbance.seed")
        r = dict(zip(keys, k))
        pub = paper.HEADLINE[r["disturbance.kind"]]
        for i, axis in enumerate(_AXES):
            imp = 100 * (p[f"{axis}_jerk_rms"].values - il[f"{axis}_jerk_rms"].values) \
                / p[f"{axis}_jerk_rms"].values
            r[axis] = float(imp.mean())
            r[f"{axis}_sd"] = float(imp.std(ddof=1)) if len(imp) > 1 else 0.0
            r[f"{axis}_ok"] = abs(r[axis] - pub[i]) <= JERK_MATCH_PP
        r["both_ok"] = r["pitch_ok"] and r["yaw_ok"]
        r["deviation"] = max(abs(r["pitch"] - pub[0]), abs(r["yaw"] - pub[1]))
        out.append(r)
    study["map"] = pd.DataFrame(out)
    return study


# ------------------------------------------------------------------------------------------------
def _evidence(base, gains, quick, workers, seeds):
    ev = {}
    # (a) steady-state error is the error at one instant: how much it moves with the end time
    ends = (29.0, 29.5, 30.0) if quick else (28.0, 28.5, 29.0, 29.5, 30.0)
    sweep = Sweep(axes=(("controller", paper.SCHEMES), ("disturbance.kind", paper.DISTURBANCES),
                        ("sim.duration", ends)), base=base, chunk_size=200)
    df = run_sweep(sweep, workers=workers, progress=False)
    rows = []
    for (c, k), g in df.groupby(["controller", "disturbance.kind"], sort=False):
        for axis in _AXES:
            v = g[f"{axis}_steady_state_error"]
            rows.append({"scheme": c, "disturbance": k, "axis": axis, "min": v.min(),
                         "max": v.max(), "paper": paper.TABLE_5_6[axis][k][c][3]})
    ev["sse"] = pd.DataFrame(rows)
    # (b) the AFC's estimated inertia (crude by default) against the AFC rows
    scales = (0.44, 0.7, 1.0, 1.5) if quick else (0.3, 0.44, 0.6, 0.8, 1.0, 1.2, 1.5, 1.8)
    sweep = Sweep(axes=(("controller", ("pid-afc",)), ("afc.inertia_scale", scales),
                        ("disturbance.kind", ("sine",))), base=base, chunk_size=200)
    ev["inertia"] = run_sweep(sweep, workers=workers, progress=False)
    # (c) the fuzzy IN range of PID-AFC-FL
    lo = (0.4, 1.0) if quick else (0.4, 0.7, 1.0, 1.3)
    hi = (1.0, 1.7) if quick else (1.0, 1.3, 1.5, 1.7)
    parts = []
    for a, b in [(a, b) for a in lo for b in hi if a <= b]:
        sw = Sweep(axes=(("controller", ("pid-afc-fl",)), ("disturbance.kind", ("sine",))),
                   base={**base, "fl.in_min": a, "fl.in_max": b}, chunk_size=200)
        d = run_sweep(sw, workers=workers, progress=False)
        d["fl.in_min"], d["fl.in_max"] = a, b
        parts.append(d)
    ev["fl"] = pd.concat(parts, ignore_index=True)
    # (d) the learning law with phi = 0 (the named variant paper-il-phi0) beside the fitted one
    variant = Config.named("paper-il-phi0").overrides()
    sweep = Sweep(axes=(("controller", ("pid-afc-il",)), ("disturbance.kind", paper.DISTURBANCES),
                        ("disturbance.seed", tuple(range(seeds)))), base=variant, chunk_size=200)
    ev["il_phi0"] = _random_mean(run_sweep(sweep, workers=workers, progress=False),
                                 ["disturbance.kind"])
    # (e) sensitivity of every row to the fitted gain
    ev["sensitivity"] = _gain_sensitivity(base, gains, workers)
    return ev


def _gain_sensitivity(base, gains, workers):
    """Every scheme at 0.5, 1 and 2 times the fitted gains (the gains given last win)."""
    gp, gy = gains
    rows = []
    for scale in (0.5, 1.0, 2.0):
        sweep = Sweep(axes=(("controller", paper.SCHEMES), ("disturbance.kind", paper.DISTURBANCES)),
                      base={**base, "disturbance.gain_pitch": gp * scale,
                            "disturbance.gain_yaw": gy * scale}, chunk_size=200)
        df = run_sweep(sweep, workers=workers, progress=False)
        df["gain_scale"] = scale
        rows.append(df)
    return pd.concat(rows, ignore_index=True)


# ------------------------------------------------------------------------------------------------
_STYLE = {"pid": ("k", "-", None), "pid-afc": ("C0", "-", None), "pid-afc-il": ("C1", "--", "o"),
          "pid-afc-fl": ("C2", ":", "s"), "st-pid-afc": ("C3", "-.", "^")}


def _figures(folder, config, cal, ev, jerk, study):
    from twinrotor.viz.plots import plot_signals, plt, save_figure

    def cfg(**kw):
        return config.with_overrides(kw)

    figs = []
    trajs = {kind: [simulate(c, cfg(**{"disturbance.kind": kind})) for c in paper.SCHEMES]
             for kind in paper.DISTURBANCES}
    t = trajs["sine"][0].t
    rows = [(trajs[k][0]["d_theta"], f"{k}: pitch torque (N m)", f"{k}, gain {cal.gain_pitch:.4g} N m")
            for k in paper.DISTURBANCES]
    figs.append(plot_signals(t, rows, folder / "fig10_disturbances.png",
                             title="Figure 10: the disturbances as injected on pitch"))
    for num, kind in zip((11, 12, 13), paper.DISTURBANCES):
        figs.append(_response_figure(trajs[kind], folder / f"fig{num}_{kind}.png",
                                     f"Figure {num}: all schemes under the {kind} disturbance"))
    none = simulate("pid", cfg())
    for num, kind in zip((14, 15), ("pulse", "random")):
        runs = [none, trajs[kind][0], trajs[kind][2]]
        figs.append(_jerk_figure(runs, jerk[jerk["disturbance"] == kind],
                                 folder / f"fig{num}_jerk_{kind}.png",
                                 f"Figure {num}: body jerk under the {kind} disturbance",
                                 _JERK_WINDOW[kind]))
    # calibration of the gain
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, axis in zip(axes, _AXES):
        for k_ff, style in ((0.0, "-o"), (1.0, "--s")):
            c = cal.curves[(cal.curves["axis"] == axis) & (cal.curves["k_ff"] == k_ff)]
            c = c.sort_values("gain")
            ax.plot(c["gain"], c["cost"], style, ms=3, label=f"PID with k_ff = {k_ff:g}")
        g = cal.gain_pitch if axis == "pitch" else cal.gain_yaw
        ax.axvline(g, color="k", lw=0.8, ls=":")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(f"disturbance gain on {axis} (N m per unit)")
        ax.set_ylabel("sum of squared relative residuals (-)")
        ax.set_title(f"{axis}: fit to the published PID row")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    figs.append(save_figure(fig, folder / "calibration.png"))
    figs.append(_learning_figure(config, folder / "learning.png"))
    figs.append(_map_figure(study["map"], folder / "jerk_map.png"))
    return figs


def _response_figure(trajs, path, title):
    """Pitch and yaw (deg) of every scheme: the whole run and a 0-6 s zoom where the AFC variants
    can be told apart (line styles and markers)."""
    from twinrotor.viz.plots import plt, save_figure

    fig, axes = plt.subplots(2, 2, figsize=(12, 7), gridspec_kw={"width_ratios": [1.4, 1]})
    for row, (sig, label, ref) in enumerate((("theta", "Pitch", "ref_theta"), ("psi", "Yaw", "ref_psi"))):
        for col, (lo, hi) in enumerate(((0.0, None), (0.0, 6.0))):
            ax = axes[row, col]
            t = trajs[0].t
            sel = slice(None) if hi is None else (t <= hi)
            ax.plot(t[sel], np.degrees(trajs[0][ref][sel]), color="0.5", lw=1, ls=(0, (2, 2)),
                    label="reference")
            for tr in trajs:
                color, ls, marker = _STYLE[tr.controller]
                ax.plot(t[sel], np.degrees(tr[sig][sel]), color=color, ls=ls, lw=1.3,
                        marker=marker, markevery=(0.05 + 0.03 * list(_STYLE).index(tr.controller), 0.25),
                        ms=4, label=tr.controller.upper())
            ax.set_ylabel(f"{label} angle (deg)")
            ax.grid(alpha=0.3)
            if hi is not None:
                ax.set_xlim(lo, hi)
                ax.set_title("zoom on 0-6 s" if row == 0 else "")
        axes[row, 0].set_xlabel("Time (s)")
        axes[row, 1].set_xlabel("Time (s)")
    axes[0, 1].legend(fontsize=8, loc="lower right")
    fig.suptitle(title)
    return save_figure(fig, path)


#: The time window (s) of the jerk traces of Figures 14-15: one pulse; ten random steps.
_JERK_WINDOW = {"pulse": (4.8, 6.0), "random": (10.0, 11.0)}


def _jerk_figure(runs, table, path, title, window):
    """Jerk RMS as bars (per sample and band-limited) and the band-limited traces in ``window``
    (s), where the shape of each response to the disturbance's edges can be seen."""
    from twinrotor.viz.plots import plt, save_figure

    labels = {"pid-none": "PID, no disturbance", "pid": "PID", "pid-afc-il": "PID-AFC-IL"}
    fig, axes = plt.subplots(2, 2, figsize=(12, 7), gridspec_kw={"width_ratios": [1, 1.6]})
    for row, axis in enumerate(_AXES):
        ax = axes[row, 0]
        x = np.arange(3)
        for j, (bw, name) in enumerate(((0.0, "per sample"), (JERK_BANDWIDTH, f"{JERK_BANDWIDTH:g} Hz"))):
            g = table[(table["bandwidth"] == bw) & (table["axis"] == axis)].set_index("case")
            vals = [g.loc[c, "ours"] for c in labels]
            sds = [g.loc[c, "sd"] for c in labels]
            ax.bar(x + (j - 0.5) * 0.38, vals, 0.38, yerr=sds, capsize=3, label=f"ours, {name}")
        pub = table[(table["bandwidth"] == 0.0) & (table["axis"] == axis)].set_index("case")
        ax.plot(x, [pub.loc[c, "paper"] for c in labels], "kD", ms=6, label="paper")
        ax.set_xticks(x, list(labels.values()), fontsize=8)
        ax.set_yscale("log")
        ax.set_ylabel(f"{axis} jerk RMS (rad/s$^3$, log)")
        ax.grid(alpha=0.3, axis="y", which="both")
        ax.legend(fontsize=7)
        ax = axes[row, 1]
        sig = "theta" if axis == "pitch" else "psi"
        for tr, (case, name) in zip(runs, labels.items()):
            color, ls, _ = _STYLE.get(case, ("0.6", "-", None)) if case != "pid-none" else ("0.6", "-", None)
            sel = (tr.t >= window[0]) & (tr.t <= window[1])
            ax.plot(tr.t[sel], tr[f"jerk_{sig}"][sel], color=color, ls=ls, lw=1.2, label=name)
        ax.set_xlim(*window)
        ax.set_ylabel(f"{axis} jerk, {JERK_BANDWIDTH:g} Hz (rad/s$^3$)")
        if row == 0:
            ax.set_title(f"band-limited traces, zoom on {window[0]:g}-{window[1]:g} s", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    axes[1, 1].set_xlabel("Time (s)")
    fig.suptitle(title + " (bars: RMS over the run; random: mean and sd over the seeds)")
    return save_figure(fig, path)


def _learning_freeze(config):
    """When the learning law (as published: it stops for good once |e| < il.stop_error) freezes
    each axis under the pulse, and its final IN against the true effective inertia, for true
    J_p, J_y scaled by 0.7, 1 and 1.5: ``[(scale, t_freeze (2), IN_final (2), J_true (2))]``."""
    from twinrotor.closed_loop import simulate

    rows = []
    for f in (-0.3, 0.0, 0.5):
        cfg = config.with_overrides({"disturbance.kind": "pulse", "perturb.J_p": f,
                                     "perturb.J_y": f})
        tr = simulate("pid-afc-il", cfg)
        t_fr, IN = [], []
        for sig in ("IN_theta", "IN_psi"):
            x = tr[sig]
            moved = np.nonzero(np.diff(x) != 0)[0]
            t_fr.append(float(tr.t[moved[-1] + 1]) if moved.size else 0.0)
            IN.append(float(x[-1]))
        rows.append((1 + f, t_fr, IN, [float(v) for v in cfg.true_plant().inertia(
            float(tr["theta"][-1]))]))
    return rows


def _learning_freeze_text(config) -> str:
    rows = _learning_freeze(config)
    spread = max(100 * (max(r[2][a] for r in rows) - min(r[2][a] for r in rows))
                 / min(r[2][a] for r in rows) for a in (0, 1))
    cells = "; ".join(f"true J x {s:g}: frozen at {t[0]:.2f} / {t[1]:.2f} s, IN = {i[0]:.4f} / "
                      f"{i[1]:.4f} kg m^2 against {j[0]:.4f} / {j[1]:.4f}" for s, t, i, j in rows)
    return ("**The learning law as published does not identify the inertia.** It stops for good "
            "the first time |e| < `il.stop_error` (0.4 deg), which the step reaches within the "
            "first second, before the first pulse: under the pulse (pitch / yaw) " + cells + ". "
            f"While the true inertia spans a factor {rows[-1][0] / rows[0][0]:.2g}, the final IN "
            f"varies by {spread:.2g} % at most. It stays as published here; "
            "`pid-afc-rls` (README) estimates the inertia from the measured torque and "
            "acceleration and converges to it.")


def _learning_figure(config, path):
    """IN over time in PID-AFC-IL, the fitted law and its phi = 0 variant."""
    from twinrotor.viz.plots import plt, save_figure

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharex=True)
    J = config.plant.inertia(0.0)
    for name, c in (("fitted phi, psi (--config paper)", config),
                    ("phi = 0, psi = 1e-4 (--config paper-il-phi0)", Config.named("paper-il-phi0"))):
        tr = simulate("pid-afc-il", c.with_overrides({"disturbance.kind": "pulse", "sim.duration": 8.0}))
        for ax, sig, j in zip(axes, ("IN_theta", "IN_psi"), J):
            ax.plot(tr.t, tr[sig] / j, lw=1.2, label=name)
    for ax, axis in zip(axes, _AXES):
        ax.set_xlabel("Time (s)")
        ax.set_ylabel(f"IN / J, {axis} (-)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("PID-AFC-IL under the pulse disturbance: the learnt inertia (learning stops for "
                 "good once |e| < 0.4 deg)")
    return save_figure(fig, path)


def _map_figure(m, path):
    """The jerk improvement of PID-AFC-IL over PID over the map: each cell coloured by the mean
    of its pitch and yaw improvements (%) on a diverging scale centred at zero (blue: less jerk
    than PID, red: more), annotated pitch/yaw, bold where both are within 10 pp of the paper's."""
    from matplotlib.colors import TwoSlopeNorm

    from twinrotor.viz.plots import plt, save_figure

    timings = list(dict.fromkeys(m["timing"]))
    kinds = ("pulse", "random")
    top = max(1.0, float(np.nanmax(np.abs(0.5 * (m["pitch"] + m["yaw"])))))
    norm = TwoSlopeNorm(vmin=-top, vcenter=0.0, vmax=top)
    fig, axes = plt.subplots(len(kinds), len(timings), figsize=(4.6 * len(timings), 7.2),
                             squeeze=False, layout="constrained")
    for i, kind in enumerate(kinds):
        for j, timing in enumerate(timings):
            g = m[(m["disturbance.kind"] == kind) & (m["timing"] == timing)]
            bws = sorted(g["metrics.jerk_bandwidth"].unique())
            ys = sorted({(s, w) for s, w in zip(g["disturbance.smoothing"], g["metrics.jerk_t0"])})
            Z = np.full((len(ys), len(bws)), np.nan)
            ax = axes[i, j]
            for _, r in g.iterrows():
                yi = ys.index((r["disturbance.smoothing"], r["metrics.jerk_t0"]))
                xi = bws.index(r["metrics.jerk_bandwidth"])
                Z[yi, xi] = 0.5 * (r["pitch"] + r["yaw"])
                ax.text(xi, yi, f"{r['pitch']:.0f}/{r['yaw']:.0f}", ha="center", va="center",
                        fontsize=6.5, color="w" if abs(Z[yi, xi]) > 0.6 * top else "k",
                        fontweight="bold" if r["both_ok"] else "normal")
            im = ax.imshow(Z, cmap="RdBu", norm=norm, aspect="auto", origin="lower")
            ax.set_xticks(range(len(bws)), ["per sample" if b == 0 else f"{b:g} Hz" for b in bws],
                          fontsize=7)
            ax.set_yticks(range(len(ys)), [f"{1e3 * s:g} ms, t>={w:g} s" for s, w in ys], fontsize=7)
            ax.set_title(f"{kind}: {timing}", fontsize=8)
            if j == 0:
                ax.set_ylabel("disturbance smoothing, RMS window")
            if i == len(kinds) - 1:
                ax.set_xlabel("jerk bandwidth")
    fig.colorbar(im, ax=axes, shrink=0.6,
                 label="jerk improvement over PID, mean of pitch and yaw (%): blue less jerk, "
                       "red more, 0 white")
    fig.suptitle("Jerk improvement of PID-AFC-IL over PID, pitch/yaw (%), against the paper's "
                 "54/19 (pulse) and 60/54 (random)\nbold: both within 10 pp", fontsize=10)
    return save_figure(fig, path)


def _variant_table(df, keys, labels, axes=_AXES):
    """Markdown rows: the swept values and the step metrics of each variant."""
    cols = [f"{a}_{m}" for a in axes for m in _FIT_METRICS]
    names = {"settling_time": "t_s", "overshoot": "overshoot", "peak_time": "t_p"}
    head = list(labels) + [f"{a} {names[m]}" for a in axes for m in _FIT_METRICS]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for _, r in df.iterrows():
        out.append("| " + " | ".join([f"{r[k]:g}" for k in keys] + [_fmt(r[c]) for c in cols]) + " |")
    out.append("")
    return out


def _fmt(v):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    a = abs(v)
    if a == 0:
        return "0"
    if a < 0.01 or a >= 1e4:
        return f"{v:.2e}"
    return f"{v:.3g}" if a < 100 else f"{v:.1f}"


_CATEGORY = {
    "sse": "A", "pid": "B", "st-pid-afc": "C", "pid-afc": "D", "pid-afc-il": "D", "pid-afc-fl": "D",
}


def _category(row):
    if row["metric"] == "steady_state_error":
        return "A"
    return _CATEGORY.get(row["scheme"], "D")


def _command(controller, kind, config="paper", extra=""):
    seeds = " --seeds 10" if kind == "random" else ""
    return (f"`twinrotor simulate --config {config} --controller {controller} --disturbance {kind}"
            f"{seeds}{extra} --json`")


def _markdown(res, ev, quick):
    cal, table = res.calibration, res.table
    P = paper.PAPER_CONFIG
    L = []
    L.append("# Reproduction of Abdelmaksoud, Mailah and Abdallah (2021), Tables 5-8 and Figures 10-15")
    L.append("")
    L.append(f"Provenance: {provenance_text(res.config)}.")
    L.append("")
    L.append(f"Written by `twinrotor reproduce{' --quick' if quick else ''}`. Every number below is "
             "recomputed by that command with the configuration `Config.paper()` (`--config paper`, "
             "the values in `twinrotor/paper.py`); the published numbers are in the same file. "
             "Angles: the paper's 20 deg steps; errors in rad; jerk in rad/s^3. Under each table is "
             "the command that gives its cells.")
    L.append("")
    L.append("## The configuration, and how each choice was made")
    L.append("")
    L.append("The paper leaves these open. Each is a parameter; `--config paper` holds the values "
             "below (the library's own defaults are the physically plain choices: the feed-forward "
             "on, the crude IN = J_p, J_y of Table 3, a per-sample learning law without a fitted "
             "rate, the per-sample jerk).")
    L.append("")
    L.append("| key | `--config paper` | fitted here | how |")
    L.append("|---|---|---|---|")
    how = {"disturbance.gain_pitch": "least squares on the PID rows (N m per unit of the paper's signal)",
           "disturbance.gain_yaw": "least squares on the PID rows (N m per unit)",
           "pid.k_ff": "the PID rows fit a PID without the eq. (16) feed-forward",
           "afc.inertia_scale": "least squares on the PID-AFC rows (IN / effective inertia)",
           "il.phi_pitch": "least squares on the PID-AFC-IL pitch row (per-sample P gain, kg m^2/rad)",
           "il.psi_pitch": "with phi (per-sample D gain, kg m^2 s/rad)",
           "il.phi_yaw": "least squares on the PID-AFC-IL yaw row",
           "il.psi_yaw": "with phi",
           "st.kp_max_pitch": "least squares on the ST-PID-AFC pitch row (upper Kp level x Table 4)",
           "st.kd_max_pitch": "with kp_max (upper Kd level x Table 4)",
           "st.kp_max_yaw": "least squares on the ST-PID-AFC yaw row",
           "st.kd_max_yaw": "with kp_max"}
    moved = []
    for k, v in P.items():
        f = res.fitted.get(k)
        fs = "-" if f is None else f"{f:.6g}"
        if f is not None and not math.isclose(f, v, rel_tol=1e-3, abs_tol=1e-12):
            moved.append(k)
            fs += " (differs)"
        L.append(f"| `{k}` | {v:g} | {fs} | {how.get(k, _NOTES.get(k, ''))} |")
    L.append("")
    if moved:
        L.append(f"**Note:** the fits of this run differ from `--config paper` for {', '.join(moved)}"
                 + (" (the quick run's grids are coarse)." if quick else "; update "
                    "`twinrotor/paper.py` or explain."))
        L.append("")
    L += [
        "Further choices, each a parameter with this value in every configuration:",
        "",
        "- **Disturbance units and injection.** The paper gives the amplitudes in \"rad\" "
        "(sine 5, pulse 10, random +/-10), which cannot be a torque; they are injected as torques "
        "d = gain x signal on each axis, the same signal on both. The random signal is uniform on "
        "[-10, 10], a new value every 0.1 s (MINSTD generator); the random rows of every table are "
        f"means over seeds 0-{cal.seeds - 1} (the figures show seed 0).",
        "- **Timing.** The controllers run at 1 ms; the plant is integrated by RK4 at the same step "
        "with the voltages and disturbances held over the sample. Before t = 0 the helicopter is "
        "held at rest at 0 deg by the trim voltages. The AFC's measurements are one sample old "
        "(`afc.delay = 1`: the torque of the previous sample, the backward difference of the "
        "rates); the jerk study below varies this.",
        "- **Derivative.** Backward difference of the error at 1 ms, no filter, starting from the "
        "initial error (no kick from the step at t = 0); no anti-windup.",
        "- **Learning (PID-AFC-IL).** One iteration per sample (eq. 24), PD-type, from the fitted "
        "IN, IN kept within 0.2-1.9 times the effective inertia; learning stops once |e| < 0.4 deg. "
        "The fitted phi is negative on both axes: IN falls while the error is positive, and the "
        "law accumulates (the figure `learning.png` shows IN_k). With phi = 0 (`--config "
        "paper-il-phi0`, the earlier setting) the per-sample D term telescopes, IN_k = IN_0 + "
        "(psi / dt)(e_k - e_0), a map from the error to IN; both rows are in explanation D.",
        "- **Fuzzy universes (PID-AFC-FL).** |e| and |y| normalised by 20 deg; IN between 0.4 and "
        "1.0 times the effective inertia.",
        "- **Self-tuning (ST-PID-AFC).** e normalised by 20 deg, de/dt by 1 rad/s; lower levels "
        "Kp 0.8 and Kd 0.6 times Table 4's, upper levels fitted per axis; rules: Table 2 for Kd, "
        "Zhao et al.'s Kp and alpha tables reduced to five levels.",
        "- **Steady-state error.** |r - y| at the last sample (t = 30 s), in rad.",
        f"- **Body jerk.** The rate of change of the angular acceleration (eq. 12), RMS over the run "
        f"(eq. 29). As a per-sample difference it has no limit as dt -> 0 (see the jerk section); "
        f"the report's jerk is band-limited at {JERK_BANDWIDTH:g} Hz (`metrics.jerk_bandwidth`, the "
        "derivative of the acceleration low-passed by a 2nd-order Butterworth filter), and Tables "
        "7 and 8 show the per-sample value too (`--config paper-per-sample-jerk`).",
    ]
    L.append("")
    L.append("## Calibration of the disturbance gain")
    L.append("")
    L.append("Least squares on the squared relative residuals of the settling time, overshoot and "
             "peak time of the published PID rows (three disturbances), one gain per axis, "
             "compiled sweeps over a log grid and a refinement around the best point "
             "(![calibration](figures/calibration.png)).")
    L.append("")
    L.append("| | pitch | yaw |")
    L.append("|---|---|---|")
    L.append(f"| fitted gain (N m per unit) | {cal.gain_pitch:.4g} | {cal.gain_yaw:.4g} |")
    L.append(f"| residual cost, PID k_ff = {cal.k_ff:g} | {cal.cost[(cal.k_ff, 'pitch')]:.3g} | "
             f"{cal.cost[(cal.k_ff, 'yaw')]:.3g} |")
    other = 1.0 - cal.k_ff
    L.append(f"| best cost with k_ff = {other:g} | {cal.cost[(other, 'pitch')]:.3g} | "
             f"{cal.cost[(other, 'yaw')]:.3g} |")
    L.append("")
    L.append(f"One common gain for both axes would be {cal.single_gain:.4g} N m with a total cost of "
             f"{cal.single_cost:.3g}, against "
             f"{cal.cost[(cal.k_ff, 'pitch')] + cal.cost[(cal.k_ff, 'yaw')]:.3g} for the two gains.")
    L.append("")
    L.append("Residuals of the fitted PID rows (ours - paper) / paper:")
    L.append("")
    L.append("| axis | " + " | ".join(f"{k} {m}" for k in paper.DISTURBANCES for m in _FIT_METRICS) + " |")
    L.append("|---|" + "---|" * 9)
    for axis in _AXES:
        r = cal.residuals[axis]
        L.append(f"| {axis} | " + " | ".join(f"{100 * r[(k, m)]:+.0f} %" for k in paper.DISTURBANCES
                                           for m in _FIT_METRICS) + " |")
    L.append("")
    L.append("Sensitivity of the other rows to the gain (settling time, s, and overshoot, %, at "
             "0.5x, 1x and 2x the fitted gains):")
    L.append("")
    sens = ev["sensitivity"]
    L.append("| scheme | disturbance | pitch t_s | pitch overshoot | yaw t_s | yaw overshoot |")
    L.append("|---|---|---|---|---|---|")
    for c in paper.SCHEMES:
        for k in paper.DISTURBANCES:
            g = sens[(sens["controller"] == c) & (sens["disturbance.kind"] == k)].sort_values("gain_scale")
            cells = [" / ".join(_fmt(v) for v in g[col]) for col in
                     ("pitch_settling_time", "pitch_overshoot", "yaw_settling_time", "yaw_overshoot")]
            L.append(f"| {c} | {k} | " + " | ".join(cells) + " |")
    L.append("")
    L.append("## Fits of the AFC's inertia, the learning law and the self-tuner")
    L.append("")
    L.append(f"**IN (PID-AFC rows, both axes):** IN = {cal.inertia_scale:.4g} times the effective "
             f"inertia (cost {cal.inertia_cost:.3g}; cost by IN / J: "
             + ", ".join(f"{k:g}: {v:.3g}" for k, v in cal.inertia_curve.items()
                         if abs(k * 10 - round(k * 10)) < 1e-9) + ").")
    L.append("")
    L.append("**Learning law and self-tuner, per axis** (grids: phi in "
             + ", ".join(f"{v:g}" for v in IL_PHI_GRID) + "; psi in "
             + ", ".join(f"{v:g}" for v in IL_PSI_GRID) + "; kp_max in "
             + ", ".join(f"{v:g}" for v in ST_KP_GRID) + "; kd_max in "
             + ", ".join(f"{v:g}" for v in ST_KD_GRID) + "), residuals (ours - paper) / paper of the "
             "fitted rows:")
    L.append("")
    L.append("| scheme | axis | fitted | cost | " + " | ".join(f"{k} {m}" for k in paper.DISTURBANCES
                                                          for m in _FIT_METRICS) + " |")
    L.append("|---|---|---|---|" + "---|" * 9)
    for name, scheme, labels in (("il", "pid-afc-il", ("phi", "psi")), ("st", "st-pid-afc", ("kp_max", "kd_max"))):
        for axis in _AXES:
            a, b, cost, _ = res.fits[name][axis]
            rows = table[(table["scheme"] == scheme) & (table["axis"] == axis)]
            cells = []
            for k in paper.DISTURBANCES:
                for m in _FIT_METRICS:
                    r = rows[(rows["disturbance"] == k) & (rows["metric"] == m)].iloc[0]
                    cells.append(f"{100 * r['rel_diff']:+.0f} %")
            L.append(f"| {scheme} | {axis} | {labels[0]} {a:g}, {labels[1]} {b:g} | {cost:.3g} | "
                     + " | ".join(cells) + " |")
    L.append("")
    phi0 = ev["il_phi0"]
    L.append("PID-AFC-IL with phi = 0 (`--config paper-il-phi0`) beside the fitted law (settling "
             "time / overshoot / peak time; paper, fitted, phi = 0):")
    L.append("")
    L.append("| disturbance | axis | paper | fitted law | phi = 0 |")
    L.append("|---|---|---|---|---|")
    for k in paper.DISTURBANCES:
        for axis in _AXES:
            pub = paper.TABLE_5_6[axis][k]["pid-afc-il"]
            rows = table[(table["scheme"] == "pid-afc-il") & (table["axis"] == axis) & (table["disturbance"] == k)]
            ours = [rows[rows["metric"] == m]["ours"].iloc[0] for m in _FIT_METRICS]
            var = [phi0.loc[k, f"{axis}_{m}"] for m in _FIT_METRICS]
            L.append(f"| {k} | {axis} | {' / '.join(_fmt(v) for v in pub[:3])} | "
                     f"{' / '.join(_fmt(v) for v in ours)} | {' / '.join(_fmt(v) for v in var)} |")
    L.append("")
    L.append("![learning](figures/learning.png)")
    L.append("")
    L.append(_learning_freeze_text(res.config))
    L.append("")
    for num, axis in ((5, "pitch"), (6, "yaw")):
        L.append(f"## Table {num}: {axis}")
        L.append("")
        L.append("Each cell: paper / ours (relative difference); a letter marks a difference above "
                 f"{TOLERANCE:.0%} and points to its explanation below.")
        L.append("")
        for kind in paper.DISTURBANCES:
            L.append(f"**{kind} disturbance**")
            L.append("")
            L.append("| scheme | settling time (s) | overshoot (%) | peak time (s) | steady-state error (rad) |")
            L.append("|---|---|---|---|---|")
            for c in paper.SCHEMES:
                cells = []
                for m in paper.METRICS:
                    r = table[(table["axis"] == axis) & (table["disturbance"] == kind)
                              & (table["scheme"] == c) & (table["metric"] == m)].iloc[0]
                    mark = f" **{_category(r)}**" if abs(r["rel_diff"]) > TOLERANCE else ""
                    cells.append(f"{_fmt(r['paper'])} / {_fmt(r['ours'])} ({100 * r['rel_diff']:+.0f} %){mark}")
                L.append(f"| {c.upper()} | " + " | ".join(cells) + " |")
            L.append("")
            L.append(f"Each row: {_command('C', kind)} with C the scheme"
                     + (" (means over seeds 0-9; the sd is in `metrics_sd`)." if kind == "random" else "."))
            L.append("")
    afc = table[(table["scheme"] == "pid-afc") & (table["metric"].isin(_FIT_METRICS))]
    worst = afc.loc[afc["rel_diff"].abs().idxmax()]
    L.append(f"**PID-AFC rows:** settling time, overshoot and peak time within "
             f"{100 * afc['rel_diff'].abs().max():.1f} % of the paper on both axes under every "
             f"disturbance (largest: {worst['axis']} {worst['metric']} under the "
             f"{worst['disturbance']} disturbance).")
    L.append("")
    L += _jerk_tables(res)
    L += _jerk_section(res)
    L.append("## Figures")
    L.append("")
    for f in res.figures:
        L.append(f"![{f.stem}](figures/{f.name})")
        L.append("")
    L += _explanations(res, ev)
    return "\n".join(L)


_NOTES = {"il.in_max": "IN kept below 1.9 times the effective inertia, inside the AFC's stable range",
          "metrics.jerk_bandwidth": "the report's jerk, band-limited (the jerk section)"}


def _jerk_tables(res):
    jt, hd = res.jerk, res.headline
    L = ["## Tables 7 and 8: body jerk", "",
         f"Jerk RMS (rad/s^3), paper / ours per sample / ours band-limited at {JERK_BANDWIDTH:g} Hz "
         "(random: mean +/- sd over seeds 0-9):", "",
         "| disturbance | case | pitch | yaw |", "|---|---|---|---|"]
    label = {"pid-none": "PID without disturbance", "pid": "PID with disturbance",
             "pid-afc-il": "PID-AFC-IL with disturbance"}
    for kind in ("pulse", "random"):
        for case in ("pid-none", "pid", "pid-afc-il"):
            cells = []
            for axis in _AXES:
                g = jt[(jt["disturbance"] == kind) & (jt["case"] == case) & (jt["axis"] == axis)]
                ps = g[g["bandwidth"] == 0.0].iloc[0]
                bl = g[g["bandwidth"] == JERK_BANDWIDTH].iloc[0]
                sd = lambda r: f" +/- {_fmt(r['sd'])}" if kind == "random" and case != "pid-none" else ""  # noqa: E731
                cells.append(f"{_fmt(ps['paper'])} / {_fmt(ps['ours'])}{sd(ps)} / {_fmt(bl['ours'])}{sd(bl)}")
            L.append(f"| {kind} | {label[case]} | " + " | ".join(cells) + " |")
    L.append("")
    L.append("Improvement of PID-AFC-IL over PID, (PID - IL) / PID of the jerk RMS (random: mean "
             "+/- sd of the per-seed improvement):")
    L.append("")
    L.append("| disturbance | axis | paper (text) | paper (from its tables) | ours, per sample | "
             f"ours, {JERK_BANDWIDTH:g} Hz |")
    L.append("|---|---|---|---|---|---|")
    for kind in ("pulse", "random"):
        for axis in _AXES:
            g = hd[(hd["disturbance"] == kind) & (hd["axis"] == axis)]
            ps, bl = g[g["bandwidth"] == 0.0].iloc[0], g[g["bandwidth"] == JERK_BANDWIDTH].iloc[0]
            sd = lambda r: f" +/- {r['sd']:.0f}" if kind == "random" else ""  # noqa: E731
            L.append(f"| {kind} | {axis} | {ps['paper']:.0f} % | {ps['paper_tables']:.0f} % | "
                     f"{ps['ours']:.0f}{sd(ps)} % | {bl['ours']:.0f}{sd(bl)} % |")
    L.append("")
    L.append("The cells: " + _command("pid", "pulse") + ", " + _command("pid-afc-il", "pulse")
             + ", the same with `--disturbance random --seeds 10` and with `--disturbance none`; "
             "per sample: `--config paper-per-sample-jerk`.")
    L.append("")
    return L


def _jerk_section(res):
    st = res.study
    L = ["## The jerk claim examined", ""]
    conv = st["convergence"]
    L.append("**1. The per-sample jerk has no limit; the band-limited one converges.** The pulse "
             "edges and the random jumps are torque steps within one sample: each is a jerk spike "
             "of gain x step / (J dt), so the per-sample jerk RMS of a step disturbance grows like "
             f"dt^-1/2. Band-limited at {JERK_BANDWIDTH:g} Hz it converges as dt -> 0 (pulse "
             "disturbance; the learning law's per-sample gains scaled with dt so that the law is "
             "the same in time; jerk RMS pitch / yaw, rad/s^3):")
    L.append("")
    dts = sorted(conv["dt"].unique(), reverse=True)
    pairs = [(a, b) for a, b in ((2.5e-4, 1e-4), (1e-4, 5e-5)) if a in dts and b in dts] \
        or [(dts[-2], dts[-1])]
    L.append("| case | jerk | " + " | ".join(f"dt = {1e3 * d:g} ms" for d in dts) + " | "
             + " | ".join(f"change {1e3 * a:g} -> {1e3 * b:g} ms" for a, b in pairs) + " |")
    L.append("|---|---|" + "---|" * (len(dts) + len(pairs)))
    for case in dict.fromkeys(conv["case"]):
        for bw in (0.0, JERK_BANDWIDTH):
            g = conv[(conv["case"] == case) & (conv["bandwidth"] == bw)].set_index("dt")
            vals = [f"{_fmt(g.loc[d, 'pitch'])} / {_fmt(g.loc[d, 'yaw'])}" for d in dts]
            chs = []
            for da, db in pairs:
                a, b = g.loc[da], g.loc[db]
                chs.append(" / ".join(f"{100 * (b[ax] - a[ax]) / a[ax]:+.1f} %" for ax in _AXES))
            L.append(f"| {case} | {'per sample' if bw == 0 else f'{bw:g} Hz'} | "
                     + " | ".join(vals + chs) + " |")
    L.append("")
    L.append("With the one-sample-old AFC the loop itself changes with dt (its delay is one sample), "
             "which is why PID-AFC-IL with delay 1 converges more slowly than PID; with delay 0 (the "
             "non-causal bound: the algebraic loop solved through the plant) even the per-sample "
             "jerk converges, because that oracle cancels the torque steps in the sample they "
             "occur.")
    L.append("")
    rg = st["ranges"]
    L.append("**2. The AFC's timing.** With a one-sample-old estimate the AFC loop has a pole at "
             "z = 1 - IN/J per sample: for a step disturbance it cancels the step one sample late "
             "and adds a second spike of the opposite sign, so with the per-sample jerk PID-AFC-IL "
             "is above PID whatever IN. Stable ranges of IN/J of the linearised PID-AFC loop "
             "(`twinrotor margins --controller pid-afc --set afc.delay=... --set afc.substeps=...`; "
             f"the fitted IN/J is {res.calibration.inertia_scale:.3g}):")
    L.append("")
    L.append("| AFC timing | stable for IN/J in |")
    L.append("|---|---|")
    for _, r in rg.iterrows():
        hi = "inf (to the end of the scan, 5)" if r["high"] is None or not np.isfinite(r["high"]) else f"{r['high']:.4g}"
        L.append(f"| {r['timing']} | [{r['low']:.4g}, {hi}] |")
    L.append("")
    m = st["map"]
    L.append("**3. The map.** The improvement of PID-AFC-IL over PID (pitch / yaw, %) for every "
             "combination of the AFC's timing, the jerk's bandwidth, the disturbance's smoothing "
             "(a first-order lag, `disturbance.smoothing`) and the start of the RMS window "
             "(`metrics.jerk_t0`; t >= 1 s leaves out the start of the step response, before the "
             "first pulse; later starts change the numbers by less than 1 pp); random: mean over "
             "the seeds. "
             f"**Bold**: both within {JERK_MATCH_PP:g} percentage points of the paper's.")
    L.append("")
    L.append("![jerk map](figures/jerk_map.png)")
    L.append("")
    for kind in ("pulse", "random"):
        pub = paper.HEADLINE[kind]
        g = m[m["disturbance.kind"] == kind]
        bws = sorted(g["metrics.jerk_bandwidth"].unique())
        L.append(f"*{kind} (paper {pub[0]:.0f} / {pub[1]:.0f} %)*")
        L.append("")
        L.append("| AFC timing | smoothing | RMS from | " + " | ".join(
            "per sample" if b == 0 else f"{b:g} Hz" for b in bws) + " |")
        L.append("|---|---|---|" + "---|" * len(bws))
        for (timing, tau, t0), h in g.groupby(["timing", "disturbance.smoothing", "metrics.jerk_t0"], sort=False):
            cells = []
            for b in bws:
                r = h[h["metrics.jerk_bandwidth"] == b].iloc[0]
                txt = f"{r['pitch']:.0f} / {r['yaw']:.0f}"
                if kind == "random":
                    txt += f" (+/- {r['pitch_sd']:.0f} / {r['yaw_sd']:.0f})"
                cells.append(f"**{txt}**" if r["both_ok"] else txt)
            L.append(f"| {timing} | {1e3 * tau:g} ms | t >= {t0:g} s | " + " | ".join(cells) + " |")
        L.append("")
    L.append("**4. Conclusion.** " + jerk_conclusion(m))
    L.append("")
    return L


def _setting(r) -> str:
    """One point of the jerk map in words."""
    jerk = ("per-sample jerk" if r["metrics.jerk_bandwidth"] == 0
            else f"jerk band-limited at {r['metrics.jerk_bandwidth']:g} Hz")
    smooth = (f"disturbance smoothed over {1e3 * r['disturbance.smoothing']:g} ms"
              if r["disturbance.smoothing"] > 0 else "disturbance as given")
    return (f"AFC {r['timing']}, {jerk}, {smooth}, RMS from t >= {r['metrics.jerk_t0']:g} s")


def jerk_conclusion(m) -> str:
    """The jerk study's conclusion in plain words, from its map; the non-causal timing
    (:data:`NON_CAUSAL`) is left out of the counts and shown as a bound."""
    bound = m[m["timing"] == NON_CAUSAL]
    m = m[m["timing"] != NON_CAUSAL]
    parts = []
    for kind in ("pulse", "random"):
        pub = paper.HEADLINE[kind]
        g = m[m["disturbance.kind"] == kind]
        ok = g[g["both_ok"]]
        per = g[(g["metrics.jerk_bandwidth"] == 0) & (g["disturbance.smoothing"] == 0)
                & (g["metrics.jerk_t0"] == 0) & (g["timing"] == TIMINGS[0][0])]
        head = (f"*{kind.capitalize()}.* The paper reports {pub[0]:.0f} / {pub[1]:.0f} % "
                "(pitch / yaw).")
        if len(per):
            lit = per.iloc[0]
            head += (f" As literally defined ({_setting(lit)}) we get {lit['pitch']:.0f} / "
                     f"{lit['yaw']:.0f} %.")
        if len(ok):
            best = ok.sort_values("deviation").iloc[0]
            head += (f" Both numbers are reproduced within {JERK_MATCH_PP:g} pp in {len(ok)} of "
                     f"{len(g)} settings, all with the per-sample jerk "
                     if (ok["metrics.jerk_bandwidth"] == 0).all() else
                     f" Both numbers are reproduced within {JERK_MATCH_PP:g} pp in {len(ok)} of "
                     f"{len(g)} settings ")
            head += (f"(closest: {best['pitch']:.0f} / {best['yaw']:.0f} % with {_setting(best)}).")
        else:
            best = g.sort_values("deviation").iloc[0]
            head += (f" No setting of the map reproduces both within {JERK_MATCH_PP:g} pp; the "
                     f"closest is {best['pitch']:.0f} / {best['yaw']:.0f} % ({_setting(best)}), "
                     f"off by {best['deviation']:.0f} pp.")
        for i, axis in enumerate(_AXES):
            one = g[g[f"{axis}_ok"]]
            if len(one):
                b1 = one.iloc[(one[axis] - pub[i]).abs().argsort().iloc[0]]
                head += (f" The {axis} number alone: in {len(one)} setting{'s' * (len(one) > 1)} (closest "
                         f"{b1[axis]:.0f} %, {_setting(b1)}).")
            else:
                head += f" The {axis} number alone: in no setting."
        parts.append(head)
    bl = m[(m["metrics.jerk_bandwidth"] > 0)]
    share = float((bl["pitch"] > 0).mean() * 100), float((bl["yaw"] > 0).mean() * 100)
    lo = bl[bl["metrics.jerk_t0"] > 0]
    parts.append(f"*In general.* Once the jerk is well posed (band-limited), PID-AFC-IL lowers it in "
                 f"{share[0]:.0f} % (pitch) and {share[1]:.0f} % (yaw) of the settings, by "
                 f"{lo[['pitch', 'yaw']].min().min():.0f}-{lo[['pitch', 'yaw']].max().max():.0f} % "
                 "once the start of the step response is left out; the size of the improvement "
                 "depends on the bandwidth, the window and the disturbance's edges as much as on "
                 "the controller, so a single percentage, as the paper gives, describes the "
                 "metric's definition more than the AFC.")
    raw = m[(m["metrics.jerk_bandwidth"] == 0) & (m["disturbance.smoothing"] == 0)]
    for timing, h in raw.groupby("timing", sort=False):
        worse = bool(((h["pitch"] < 0) & (h["yaw"] < 0)).all())
        better = bool(((h["pitch"] > 0) & (h["yaw"] > 0)).all())
        if worse or better:
            parts[-1] += (f" With the per-sample jerk of the disturbance as given and the AFC "
                          f"{timing}, PID-AFC-IL's jerk is {'higher' if worse else 'lower'} than "
                          f"PID's on both axes in every window (improvement "
                          f"{h[['pitch', 'yaw']].min().min():.0f} to "
                          f"{h[['pitch', 'yaw']].max().max():.0f} %).")
    if len(bound):
        parts.append(f"*The non-causal bound.* With `afc.delay = 0` the loop solves its algebraic "
                     "equation through the plant model exactly, so alpha = T_pid / IN and the "
                     "disturbance vanishes whatever IN is: an oracle, not a controller a rig can "
                     "run. Its settings are left out of every count above; there PID-AFC-IL "
                     f"lowers the jerk by {bound[['pitch', 'yaw']].min().min():.0f} to "
                     f"{bound[['pitch', 'yaw']].max().max():.0f} %, an upper bound of what any "
                     "AFC timing can give.")
    return "\n\n".join(parts)


def _explanations(res, ev):
    table = res.table
    L = ["## Explanations of the cells that differ by more than 15 %", ""]
    flagged = table[table["rel_diff"].abs() > TOLERANCE]
    counts = flagged.apply(_category, axis=1).value_counts().to_dict() if len(flagged) else {}
    L.append(f"{len(flagged)} of {len(table)} cells differ by more than {TOLERANCE:.0%}: "
             + ", ".join(f"{k}: {v}" for k, v in sorted(counts.items())) + ".")
    L.append("")
    sse = ev["sse"]
    inside = ((sse["paper"] >= sse["min"]) & (sse["paper"] <= sse["max"]))
    near = ((sse["paper"] >= sse["min"] / 3) & (sse["paper"] <= sse["max"] * 3))
    L.append("**A. Steady-state error.** It is the error at one instant, the last sample, while the "
             "disturbance is still acting, so it moves with the end time of the run, by up to two "
             "orders of magnitude. Evidence: the same runs ended at 28-30 s (min - max of the "
             "final error, rad). The paper's value lies inside that range in "
             f"{int(inside.sum())} of {len(sse)} cases and within a factor of 3 of it in "
             f"{int(near.sum())}; the others are differences of the residual itself, which this "
             "reproduction leaves unexplained beyond their order of magnitude:")
    L.append("")
    L.append("| scheme | disturbance | axis | paper | ours, min - max over end times | paper inside |")
    L.append("|---|---|---|---|---|---|")
    for (_, r), ok in zip(sse.iterrows(), inside):
        L.append(f"| {r['scheme']} | {r['disturbance']} | {r['axis']} | {_fmt(r['paper'])} | "
                 f"{_fmt(r['min'])} - {_fmt(r['max'])} | {'yes' if ok else 'no'} |")
    L.append("")
    L.append("**B. PID rows.** The gain is fitted to these rows, but no single gain per axis "
             "reproduces every cell: the residuals of the calibration table above are what is left. "
             "The settling times (no settling within 30 s) and peak times are reproduced; the "
             "overshoots under the three disturbances pull the gain in different directions "
             "(calibration figure).")
    L.append("")
    st = res.fits["st"]
    L.append("**C. ST-PID-AFC.** The paper gives neither the gain ranges nor the Kp and rho rules "
             "of its self-tuning PID. The upper Kp and Kd levels are fitted per axis (pitch "
             f"kp_max {st['pitch'][0]:g}, kd_max {st['pitch'][1]:g}, cost {st['pitch'][2]:.3g}; yaw "
             f"kp_max {st['yaw'][0]:g}, kd_max {st['yaw'][1]:g}, cost {st['yaw'][2]:.3g}); the "
             "residuals are in the fit table above. What is left is the shape of the response the "
             "unknown rules give: no pair of levels reaches the paper's short settling and peak "
             "times together with its overshoot on pitch.")
    L.append("")
    L.append("**D. AFC rows.** The AFC's estimated inertia (and, for IL and FL, the learning "
             "parameters and fuzzy universes) are not given; IN and the learning law are fitted "
             "(tables above). Evidence: PID-AFC under the sine disturbance against IN / J (Table "
             "3's crude J_p, J_y are 0.44 / 0.47):")
    L.append("")
    L += _variant_table(ev["inertia"], ("afc.inertia_scale",), ("IN / J",))
    L.append("PID-AFC-FL under the sine disturbance against the range of its fuzzy IN (fractions "
             "of J; paper pitch 3.8 s / 9.1 % / 1.2 s, yaw 4.5 s / 11.6 % / 1.6 s):")
    L.append("")
    L += _variant_table(ev["fl"], ("fl.in_min", "fl.in_max"), ("in_min", "in_max"))
    return L
