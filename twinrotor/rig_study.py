"""``twinrotor rig-study``: is AFC worth anything on the real rig? The feasibility map.

On the rig (``--rig quanser``: encoders, rotor lag, stops, a start on the lower stop, T' from
the controller's thrust model) the AFC's acceleration comes from an estimator whose bandwidth
trades the encoders' quantisation noise (a rate quantum of q / dt, an acceleration quantum of
q / dt^2) against the delay that destabilises the AFC loop. :func:`rig_study` sweeps, with the
compiled loop:

- the estimator (``est.kind``: ``quanser``, Quanser's differentiating filter, and ``observer``,
  the alpha-beta-gamma observer, each over ``est.bandwidth``; ``difference``, the plain
  backward differences) and the AFC's estimated inertia IN / J (``afc.inertia_scale``);
- PID-AFC over both, PID-AFC-IL and ST-PID-AFC likewise (IN / J their initial and fixed IN),
  PID-AFC-FL over the estimator (its IN is fuzzy), and PID with the same estimator (its
  derivative uses the estimated rate: the baseline is the PID a user would run on the rig);
- the three disturbances of the paper (random: the mean over seeds);

and reports (:mod:`twinrotor.rig_report`) per run the error RMS after the rise from the stop (``metrics.error_t0`` =
:data:`ERROR_T0`), the settling time, the voltage chatter (RMS of the sample-to-sample voltage
change), the saturation fraction and divergence, and the linear stability range of IN / J of
PID-AFC for each estimator setting (:func:`twinrotor.analysis.inertia_ratio_range`: the
linearised loop includes the estimator and the rotor lag).

**AFC beats PID** at a setting when, under every disturbance and on both axes, its error RMS is
below PID's (with the same estimator) and its voltage chatter is at most :data:`CHATTER_FACTOR`
times PID's, without divergence. The **recommended** estimator setting is the one with the most
such IN / J values for PID-AFC (ties: the larger mean error reduction); ``--rig quanser`` uses it
(:mod:`twinrotor.rig`), with the best IN / J there.
"""

from __future__ import annotations

import dataclasses
import math
import time
import numpy as np
import pandas as pd

from twinrotor.limits import Work, check_work
from twinrotor.params import Config
from twinrotor.sweep import Sweep, run_sweep

__all__ = ["rig_study", "rig_study_work", "RigStudy", "CHATTER_FACTOR", "ERROR_T0", "recommendation"]

#: AFC may chatter at most this many times as much as PID (RMS of the voltage change).
CHATTER_FACTOR = 2.0
#: The error RMS is taken from this time on (s): after the rise from the lower stop.
ERROR_T0 = 5.0
_AXES = ("pitch", "yaw")
_KINDS = ("quanser", "observer")
_AFC = ("pid-afc", "pid-afc-il", "st-pid-afc")


@dataclasses.dataclass
class RigStudy:
    """Result of :func:`rig_study`."""

    runs: pd.DataFrame  # one row per scenario (means over the random seeds)
    verdict: pd.DataFrame  # per scheme, estimator setting and IN/J: beats PID, ratios
    ranges: pd.DataFrame  # linear IN/J range of PID-AFC per estimator setting
    recommended: dict  # {"est.kind", "est.bandwidth", "afc.inertia_scale"}
    summary: dict  # the recommended setting's numbers beside PID's
    quick: bool
    seconds: float
    config: Config | None = None  # the configuration of the study (its provenance heads the report)


def _grids(quick):
    if quick:
        return (5.0, 20.0), (0.5, 1.0), (0,)
    return (2.0, 5.0, 10.0, 20.0, 40.0, 80.0), (0.25, 0.5, 0.75, 1.0, 1.25, 1.5), tuple(range(5))


def rig_study(quick: bool = False, workers=None, config: Config | None = None,
              progress=None) -> RigStudy:
    """Run the study (module docstring); :func:`twinrotor.rig_report.write_report` writes its
    report."""
    t0 = time.time()
    say = progress or (lambda msg: None)
    config = (config or Config.rig()).with_overrides({"metrics.error_t0": ERROR_T0})
    bws, ratios, seeds = _grids(quick)
    rig_study_work(quick, config)  # the whole map, before any run
    base = config.overrides()
    est_axes = []
    for kind in _KINDS:
        est_axes.append(((("est.kind", (kind,)), ("est.bandwidth", bws))))
    est_axes.append(((("est.kind", ("difference",)), ("est.bandwidth", (bws[0],)))))
    dist = (("disturbance.kind", ("sine", "pulse", "random")), ("disturbance.seed", seeds))
    parts = []
    n_done = 0
    for i, est in enumerate(est_axes):
        say(f"rig-study [{i + 1}/{len(est_axes) + 1}]: estimator {est[0][1][0]} "
            f"({time.time() - t0:.0f} s)")
        for ctrl, with_in in (("pid", False), ("pid-afc-fl", False), *((c, True) for c in _AFC)):
            axes = (("controller", (ctrl,)), *est, *dist)
            if with_in:
                axes = axes + (("afc.inertia_scale", ratios),)
            df = run_sweep(Sweep(axes=axes, base=base, chunk_size=4000), workers=workers,
                           progress=False)
            df = df[(df["disturbance.kind"] == "random") | (df["disturbance.seed"] == seeds[0])]
            if not with_in:
                df = df.assign(**{"afc.inertia_scale": math.nan})
            parts.append(df)
            n_done += len(df)
    runs = _mean_over_seeds(pd.concat(parts, ignore_index=True))
    say(f"rig-study [{len(est_axes) + 1}/{len(est_axes) + 1}]: linear stability ranges "
        f"({time.time() - t0:.0f} s)")
    ranges = _ranges(config, bws)
    verdict = _verdict(runs)
    rec = recommendation(verdict)
    summary = _summary(runs, rec)
    return RigStudy(runs, verdict, ranges, rec, summary, quick, time.time() - t0, config)


def rig_study_work(quick: bool, config: Config) -> Work:
    """The work of :func:`rig_study` (:mod:`twinrotor.limits`), refused over the limit: per
    estimator setting, PID and PID-AFC-FL under the three disturbances (random over the seeds)
    and each AFC scheme also over IN/J, every run's row held."""
    bws, ratios, seeds = _grids(quick)
    settings = len(_KINDS) * len(bws) + 1  # + the plain differences
    n = settings * 3 * len(seeds) * (2 + len(_AFC) * len(ratios))
    return check_work(Work(f"rig-study{' --quick' if quick else ''}", n, config.n_steps, held=n),
                      hint="--quick, or a shorter sim.duration")


_KEYS = ["controller", "est.kind", "est.bandwidth", "afc.inertia_scale", "disturbance.kind"]


def _metric_cols():
    cols = []
    for a in _AXES:
        cols += [f"{a}_error_rms", f"{a}_settling_time", f"{a}_voltage_chatter_rms",
                 f"{a}_saturation_fraction", f"{a}_max_abs_angle"]
    return cols


def _mean_over_seeds(df):
    cols = _metric_cols()
    df = df.copy()
    df["diverged"] = df["diverged"].astype(float)
    for c in cols:
        df[c] = df[c].astype(float)
    df["afc.inertia_scale"] = df["afc.inertia_scale"].fillna(-1.0)  # groupby keeps the NaN rows
    g = df.groupby(_KEYS, sort=False)[cols + ["diverged"]].mean().reset_index()
    g["afc.inertia_scale"] = g["afc.inertia_scale"].replace(-1.0, math.nan)
    return g


def _verdict(runs):
    """Per AFC scheme, estimator setting and IN/J: error and chatter ratios to PID, the verdict."""
    pid = runs[runs["controller"] == "pid"].set_index(["est.kind", "est.bandwidth",
                                                       "disturbance.kind"])
    rows = []
    afc = runs[runs["controller"] != "pid"]
    for key, g in afc.groupby(["controller", "est.kind", "est.bandwidth", "afc.inertia_scale"],
                              sort=False, dropna=False):
        ctrl, kind, bw, rho = key
        r = {"controller": ctrl, "est.kind": kind, "est.bandwidth": bw, "afc.inertia_scale": rho}
        ok, err, chat = True, [], []
        for _, row in g.iterrows():
            p = pid.loc[(kind, bw, row["disturbance.kind"])]
            for a in _AXES:
                e = row[f"{a}_error_rms"] / p[f"{a}_error_rms"]
                c = row[f"{a}_voltage_chatter_rms"] / p[f"{a}_voltage_chatter_rms"]
                err.append(e)
                chat.append(c)
                ok &= bool(np.isfinite(e) and e < 1.0 and c <= CHATTER_FACTOR)
            ok &= row["diverged"] == 0
        r["error_ratio"] = float(np.exp(np.mean(np.log(np.clip(err, 1e-12, np.inf))))) \
            if np.all(np.isfinite(err)) else math.inf
        r["error_ratio_max"] = float(np.max(err)) if np.all(np.isfinite(err)) else math.inf
        r["chatter_ratio_max"] = float(np.max(chat)) if np.all(np.isfinite(chat)) else math.inf
        r["beats_pid"] = bool(ok)
        rows.append(r)
    return pd.DataFrame(rows)


def recommendation(verdict) -> dict:
    """The estimator setting with the most IN/J values where PID-AFC beats PID (ties: the lower
    mean error ratio), and the best IN/J there; None entries if it never does."""
    v = verdict[verdict["controller"] == "pid-afc"]
    good = v[v["beats_pid"]]
    if not len(good):
        best = v.sort_values("error_ratio").iloc[0]
        return {"est.kind": best["est.kind"], "est.bandwidth": float(best["est.bandwidth"]),
                "afc.inertia_scale": float(best["afc.inertia_scale"]), "beats_pid": False}
    score = good.groupby(["est.kind", "est.bandwidth"]).agg(
        n=("beats_pid", "size"), mean=("error_ratio", "mean")).reset_index()
    score = score.sort_values(["n", "mean"], ascending=[False, True])
    kind, bw = score.iloc[0]["est.kind"], float(score.iloc[0]["est.bandwidth"])
    at = good[(good["est.kind"] == kind) & (good["est.bandwidth"] == bw)]
    rho = float(at.sort_values("error_ratio").iloc[0]["afc.inertia_scale"])
    return {"est.kind": kind, "est.bandwidth": bw, "afc.inertia_scale": rho, "beats_pid": True}


def _summary(runs, rec):
    """PID-AFC at the recommended setting beside PID with the same estimator, per disturbance."""
    out = {}
    sel = (runs["est.kind"] == rec["est.kind"]) & (runs["est.bandwidth"] == rec["est.bandwidth"])
    for kind, g in runs[sel].groupby("disturbance.kind", sort=False):
        p = g[g["controller"] == "pid"].iloc[0]
        a = g[(g["controller"] == "pid-afc")
              & (g["afc.inertia_scale"] == rec["afc.inertia_scale"])].iloc[0]
        out[kind] = {f"{who}_{m}_{ax}": float(r[f"{ax}_{m}"])
                     for who, r in (("pid", p), ("afc", a)) for ax in _AXES
                     for m in ("error_rms", "settling_time", "voltage_chatter_rms",
                               "saturation_fraction")}
    return out


def _ranges(config, bws):
    """The linear IN/J range of PID-AFC (both axes alike) for each estimator setting."""
    from twinrotor.analysis import inertia_model, inertia_ratio_range

    rows = []
    settings = [(k, b) for k in _KINDS for b in bws] + [("difference", bws[0])]
    for kind, bw in settings:
        cfg = config.with_overrides({"est.kind": kind, "est.bandwidth": bw})
        rr = inertia_ratio_range(model=inertia_model(cfg, 0.0, "pid-afc"), axis="both")
        rows.append({"est.kind": kind, "est.bandwidth": bw, "low": rr.low, "high": rr.high})
    return pd.DataFrame(rows)
