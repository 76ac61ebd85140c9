"""``twinrotor rig-study``: is AFC worth anything on the real rig? The feasibility map.

On the rig (``--rig quanser``: encoders, rotor lag, stops, a start on the lower stop, T' from
the controller's thrust model) the AFC's acceleration comes from an estimator whose bandwidth
trades the encoders' quantisation noise (a rate quantum of q / dt, an acceleration quantum of
q / dt^2) against the delay that destabilises the AFC loop. :func:`feasibility_map` sweeps, with the
compiled loop:

- the estimator (``est.kind``: ``quanser``, Quanser's differentiating filter, and ``observer``,
  the alpha-beta-gamma observer, each over ``est.bandwidth``; ``difference``, the plain
  backward differences) and the AFC's estimated inertia IN / J (``afc.inertia_scale``);
- PID-AFC over both, PID-AFC-IL and ST-PID-AFC likewise (IN / J their initial and fixed IN),
  PID-AFC-FL over the estimator (its IN is fuzzy), and PID with the same estimator (its
  derivative uses the estimated rate: the baseline is the PID a user would run on the rig);
- the three disturbances of the paper (random: the mean over seeds);

and reports (:mod:`twinrotor.studies.rig_report`) per run the error RMS after the rise from the stop (``metrics.error_t0`` =
:data:`ERROR_T0`), the settling time, the voltage chatter (RMS of the sample-to-sample voltage
change), the saturation fraction and divergence, and the linear stability range of IN / J of
PID-AFC for each estimator setting (:func:`twinrotor.analysis.inertia_ratio_range`: the
linearised loop includes the estimator and the rotor lag).

**AFC beats PID** at a setting when, under every disturbance and on both axes, its error RMS is
below PID's (with the same estimator) and its voltage chatter is at most :data:`CHATTER_FACTOR`
times PID's, without divergence. It **qualifies** when it also saturates in at most
:data:`SATURATION_CAP` of the samples on either axis under every disturbance (the threshold of
the saturation warning, :data:`twinrotor.result.SATURATION_FRACTION`). The **recommended**
estimator setting is the one with the most qualifying IN / J values for PID-AFC (ties: the lower
mean error ratio), with the best IN / J there; if none qualifies there is no recommendation and
the closest setting is named as such.

The study also gives (all with ``afc.delay = 1``; ``afc.delay = 0`` is a non-causal bound, not
run):

- the verdict over the true rotor lag (:data:`LAGS`, ``actuator.tau_*``, the controller's model
  ``afc.lag_model_*`` held) and the chatter threshold (:data:`CHATTER_FACTORS`):
  :func:`verdict_table`, PID and PID-AFC over the same grid at each lag;
- the PID-AFC cells outside their linear stability range, run again with the log under the sine
  disturbance: their limit cycles' amplitude and frequency (:func:`limit_cycle`);
- PID-AFC-RLS at the configuration's setting, with its final inertia estimates.
"""

from __future__ import annotations

import dataclasses
import math
import time
import numpy as np
import pandas as pd

from twinrotor.controllers.afc import lag_model_tau
from twinrotor.limits import Work, check_work
from twinrotor.params import Config
from twinrotor.result import SATURATION_FRACTION
from twinrotor.engines.sweep import Sweep, run_sweep

__all__ = ["feasibility_map", "rig_study_work", "RigStudy", "CHATTER_FACTOR", "CHATTER_FACTORS", "LAGS",
           "ERROR_T0", "SATURATION_CAP", "LC_WINDOW", "recommendation", "limit_cycle",
           "verdict_table"]

#: AFC may chatter at most this many times as much as PID (RMS of the voltage change).
CHATTER_FACTOR = 2.0
#: The chatter thresholds the verdict is also given for (the verdict hangs on the threshold).
CHATTER_FACTORS = (1.5, 2.0, 3.0)
#: The true rotor lags (s, ``actuator.tau_pitch`` = ``actuator.tau_yaw``) the verdict is given
#: for; the controller's model of the lag (``afc.lag_model_*``) is held at the configuration's
#: (which by default follows ``actuator.tau_*``: here it does not, the true lag being unknown).
LAGS = (0.02, 0.05, 0.1)
#: A recommended setting saturates at most this share of the samples, on either axis and under
#: every disturbance (the threshold of the saturation warning).
SATURATION_CAP = SATURATION_FRACTION
#: A limit cycle's amplitude and frequency are measured over the last this many seconds (s).
LC_WINDOW = 5.0
#: The error RMS is taken from this time on (s): after the rise from the lower stop.
ERROR_T0 = 5.0
_AXES = ("pitch", "yaw")
_KINDS = ("quanser", "observer")
_AFC = ("pid-afc", "pid-afc-il", "st-pid-afc")


@dataclasses.dataclass
class RigStudy:
    """Result of :func:`feasibility_map`."""

    runs: pd.DataFrame  # one row per scenario (means over the random seeds)
    verdict: pd.DataFrame  # per scheme, estimator setting and IN/J: beats PID, ratios
    ranges: pd.DataFrame  # linear IN/J range of PID-AFC per estimator setting
    recommended: dict  # {"est.kind", "est.bandwidth", "afc.inertia_scale", "qualifies", ...}
    summary: dict  # the configuration's own setting (--rig quanser's) beside PID
    quick: bool
    seconds: float
    config: Config | None = None  # the configuration of the study (its provenance heads the report)
    lags: pd.DataFrame | None = None  # verdict_table: per true rotor lag and chatter threshold
    lag_runs: pd.DataFrame | None = None  # PID and PID-AFC runs per lag (column "lag")
    limit_cycles: pd.DataFrame | None = None  # the linearly unstable PID-AFC cells, measured
    rls: dict | None = None  # pid-afc-rls on the rig, per disturbance
    setting: dict | None = None  # the configuration's own estimator and IN/J


def _grids(quick):
    if quick:
        return (5.0, 20.0), (0.5, 1.0), (0,)
    return (2.0, 5.0, 10.0, 20.0, 40.0, 80.0), (0.25, 0.5, 0.75, 1.0, 1.25, 1.5), tuple(range(5))


def _est_axes(bws):
    axes = [(("est.kind", (kind,)), ("est.bandwidth", bws)) for kind in _KINDS]
    axes.append((("est.kind", ("difference",)), ("est.bandwidth", (bws[0],))))
    return axes


def _run_map(base, bws, ratios, seeds, controllers, workers, say, t0, what=""):
    """Every controller of ``controllers`` over the estimator settings and the disturbances
    (AFC schemes also over IN/J); means over the random seeds."""
    dist = (("disturbance.kind", ("sine", "pulse", "random")), ("disturbance.seed", seeds))
    parts = []
    est_axes = _est_axes(bws)
    for i, est in enumerate(est_axes):
        say(f"rig-study{what}: estimator {est[0][1][0]} ({time.time() - t0:.0f} s)")
        for ctrl, with_in in controllers:
            axes = (("controller", (ctrl,)), *est, *dist)
            if with_in:
                axes = axes + (("afc.inertia_scale", ratios),)
            df = run_sweep(Sweep(axes=axes, base=base, chunk_size=4000), workers=workers,
                           progress=False)
            df = df[(df["disturbance.kind"] == "random") | (df["disturbance.seed"] == seeds[0])]
            if not with_in:
                df = df.assign(**{"afc.inertia_scale": math.nan})
            parts.append(df)
    return _mean_over_seeds(pd.concat(parts, ignore_index=True))


def feasibility_map(config: Config | None = None, *, quick: bool = False, workers=None,
                    progress=None) -> RigStudy:
    """Map the AFC's feasibility on the rig: estimator and bandwidth x IN/J, every AFC scheme
    against PID.

    The study of ``twinrotor rig-study``, described in :mod:`twinrotor.studies.rig_study`;
    :func:`twinrotor.studies.rig_report.write_report` writes its report.

    Parameters
    ----------
    config : Config or mapping, optional
        The configuration of the study (default: ``Config.rig("quanser")``).
    quick : bool, default False
        A coarse grid and fewer seeds (about 50 s instead of 7 min on 2 cores).
    workers : int, optional
        Threads of the compiled loop (default: all cores).
    progress : callable, optional
        Called with a line of text as each stage finishes.

    Returns
    -------
    RigStudy
        The runs, the verdict per scheme, estimator setting and IN/J, the linear IN/J ranges, the
        recommended setting (``recommended``) and the verdict over the true rotor lag (``lags``).

    Raises
    ------
    TwinrotorInputError
        A configuration that is refused, or work over the limit of :mod:`twinrotor.limits`.

    Examples
    --------
    >>> import twinrotor as tr
    >>> study = tr.feasibility_map(quick=True)   # doctest: +SKIP
    >>> study.recommended["qualifies"]            # doctest: +SKIP
    False
    """
    t0 = time.time()
    say = progress or (lambda msg: None)
    # afc.delay = 0 (this sample's acceleration) is a non-causal bound: the study runs 1 only
    config = (Config.rig() if config is None else Config.of(config)).with_overrides({"metrics.error_t0": ERROR_T0,
                                                      "afc.delay": 1})
    bws, ratios, seeds = _grids(quick)
    rig_study_work(quick, config)  # the whole map, before any run
    base = config.overrides()
    ctrls = (("pid", False), ("pid-afc-fl", False), *((c, True) for c in _AFC))
    runs = _run_map(base, bws, ratios, seeds, ctrls, workers, say, t0)
    say(f"rig-study: linear stability ranges ({time.time() - t0:.0f} s)")
    ranges = _ranges(config, bws)
    verdict = _verdict(runs)
    rec = recommendation(verdict)
    setting = {"est.kind": config.value("est.kind"),
               "est.bandwidth": float(config.value("est.bandwidth")),
               "afc.inertia_scale": float(config.value("afc.inertia_scale"))}
    summary = _summary(runs, setting if _on_grid(runs, setting) else rec)
    if not _on_grid(runs, setting):
        setting = {k: rec[k] for k in ("est.kind", "est.bandwidth", "afc.inertia_scale")}
    # the verdict over the true rotor lag (the controller's model of it held) and the threshold
    tau0 = (config.value("actuator.tau_pitch"), config.value("actuator.tau_yaw"))
    held = dict(zip(("afc.lag_model_pitch", "afc.lag_model_yaw"), lag_model_tau(config)))
    lag_parts, lc_parts, range_parts = [], [], []
    for lag in LAGS:
        if tau0 == (lag, lag):
            lr, rg = runs[runs["controller"].isin(("pid", "pid-afc"))], ranges
        else:
            cfg = config.with_overrides({"actuator.tau_pitch": lag, "actuator.tau_yaw": lag,
                                         **held})
            lr = _run_map(cfg.overrides(), bws, ratios, seeds, (("pid", False), ("pid-afc", True)),
                          workers, say, t0, f" (true rotor lag {1e3 * lag:g} ms)")
            rg = _ranges(cfg, bws)
        lag_parts.append(lr.assign(lag=lag))
        range_parts.append(rg.assign(lag=lag))
        cfg = config.with_overrides({"actuator.tau_pitch": lag, "actuator.tau_yaw": lag, **held})
        say(f"rig-study: limit cycles at {1e3 * lag:g} ms ({time.time() - t0:.0f} s)")
        lc_parts.append(_limit_cycles(cfg, rg, ratios).assign(lag=lag))
    lag_runs = pd.concat(lag_parts, ignore_index=True)
    lag_ranges = pd.concat(range_parts, ignore_index=True)
    limit_cycles = pd.concat(lc_parts, ignore_index=True)
    lags = verdict_table(lag_runs, lag_ranges)
    say(f"rig-study: pid-afc-rls ({time.time() - t0:.0f} s)")
    rls = _rls(config, setting, runs)
    return RigStudy(runs, verdict, ranges, rec, summary, quick, time.time() - t0, config,
                    lags, lag_runs, limit_cycles, rls, setting)


def rig_study_work(quick: bool, config: Config) -> Work:
    """The work of :func:`feasibility_map` (:mod:`twinrotor.limits`), refused over the limit: per
    estimator setting, PID and PID-AFC-FL under the three disturbances (random over the seeds)
    and each AFC scheme also over IN/J, every run's row held; then PID and PID-AFC at the
    other rotor lags."""
    bws, ratios, seeds = _grids(quick)
    settings = len(_KINDS) * len(bws) + 1  # + the plain differences
    n = settings * 3 * len(seeds) * (2 + len(_AFC) * len(ratios))
    n += (len(LAGS) - 1) * settings * 3 * len(seeds) * (1 + len(ratios))
    return check_work(Work(f"rig-study{' --quick' if quick else ''}", n, config.n_steps, held=n),
                      hint="--quick, or a shorter sim.duration")


def verdict_table(lag_runs, lag_ranges=None, factors=CHATTER_FACTORS) -> pd.DataFrame:
    """One row per true rotor lag and chatter threshold: how many PID-AFC settings beat PID,
    how many of those stay within :data:`SATURATION_CAP`, and the recommended setting
    (:func:`recommendation`; ``qualifies`` False: none does, the closest is named)."""
    rows = []
    for lag, g in lag_runs.groupby("lag", sort=True):
        for f in factors:
            v = _verdict(g, f)
            v = v[v["controller"] == "pid-afc"]
            rec = recommendation(v)
            row = {"lag": float(lag), "chatter_factor": float(f), "n": len(v),
                   "n_beats": int(v["beats_pid"].sum()), "n_qualify": int(v["qualifies"].sum())}
            row |= {f"rec_{k}": rec[k] for k in rec}
            if lag_ranges is not None:
                row["n_unstable"] = int(sum(_unstable(lag_ranges[lag_ranges["lag"] == lag],
                                                      r["est.kind"], r["est.bandwidth"],
                                                      r["afc.inertia_scale"])
                                            for _, r in v.iterrows()))
            sel = ((g["controller"].isin(("pid", "pid-afc"))) & (g["est.kind"] == rec["est.kind"])
                   & (g["est.bandwidth"] == rec["est.bandwidth"]))
            for d, h in g[sel].groupby("disturbance.kind", sort=False):
                p = h[h["controller"] == "pid"].iloc[0]
                a = h[(h["controller"] == "pid-afc")
                      & (h["afc.inertia_scale"] == rec["afc.inertia_scale"])].iloc[0]
                for ax in _AXES:
                    row[f"{d}_pid_error_rms_{ax}"] = float(p[f"{ax}_error_rms"])
                    row[f"{d}_afc_error_rms_{ax}"] = float(a[f"{ax}_error_rms"])
                    row[f"{d}_afc_saturation_fraction_{ax}"] = float(a[f"{ax}_saturation_fraction"])
            rows.append(row)
    return pd.DataFrame(rows)


def limit_cycle(t, u, window: float = LC_WINDOW) -> dict:
    """Amplitude (V peak to peak) and frequency (Hz, the dominant peak of the FFT of the voltage
    less its mean, DC excluded) of each axis' voltage ``u`` (2, N) over the last ``window``
    seconds of the sample times ``t``, and the share of those samples at the voltage's extremes."""
    t, u = np.asarray(t), np.asarray(u)
    w = t >= t[-1] - window + 0.5 * (t[1] - t[0])
    dt = float(t[1] - t[0])
    out = {}
    for i, ax in enumerate(_AXES):
        x = u[i][w]
        X = np.abs(np.fft.rfft(x - x.mean()))
        f = np.fft.rfftfreq(len(x), dt)
        out[f"{ax}_amplitude"] = float(np.ptp(x))
        out[f"{ax}_frequency"] = float(f[1 + int(np.argmax(X[1:]))])
    return out


def _unstable(ranges, kind, bw, rho):
    rg = ranges[(ranges["est.kind"] == kind) & (ranges["est.bandwidth"] == bw)]
    if not len(rg):
        return False
    lo, hi = rg.iloc[0]["low"], rg.iloc[0]["high"]
    if lo is None or (isinstance(lo, float) and math.isnan(lo)):
        return True
    hi = math.inf if hi is None or not np.isfinite(hi) else hi
    return not (lo < rho < hi)


def _limit_cycles(config, ranges, ratios, disturbance="sine"):
    """The PID-AFC cells outside the linear stability range, run again with the log under the
    sine disturbance: :func:`limit_cycle` of their voltages and their saturation over the run."""
    from twinrotor.closed_loop import simulate

    rows = []
    for _, rg in ranges.iterrows():
        for rho in ratios:
            if not _unstable(ranges, rg["est.kind"], rg["est.bandwidth"], rho):
                continue
            cfg = config.with_overrides({"est.kind": rg["est.kind"],
                                         "est.bandwidth": rg["est.bandwidth"],
                                         "afc.inertia_scale": rho,
                                         "disturbance.kind": disturbance})
            res = simulate("pid-afc", cfg, log=True)
            lc = limit_cycle(res.t, np.vstack([res["u_theta"], res["u_psi"]]))
            row = {"est.kind": rg["est.kind"], "est.bandwidth": float(rg["est.bandwidth"]),
                   "afc.inertia_scale": float(rho), "disturbance.kind": disturbance, **lc}
            for ax in _AXES:
                row[f"{ax}_saturation_fraction"] = float(res.metrics[f"{ax}_saturation_fraction"])
            row["diverged"] = bool(res.metrics["diverged"])
            rows.append(row)
    cols = ["est.kind", "est.bandwidth", "afc.inertia_scale", "disturbance.kind"]
    return pd.DataFrame(rows, columns=cols + [f"{a}_{m}" for a in _AXES for m in
                                              ("amplitude", "frequency", "saturation_fraction")]
                        + ["diverged"])


def _rls(config, setting, runs):
    """pid-afc-rls at the configuration's estimator (IN starting at its IN/J) under each
    disturbance (random: the first seed), logged: error RMS, chatter, saturation and the final
    inertia estimates (J_est_* at the last sample, their standard deviations J_std_*) against
    the true effective inertia."""
    from twinrotor.closed_loop import simulate

    out = {}
    for d in ("sine", "pulse", "random"):
        cfg = config.with_overrides({**setting, "disturbance.kind": d,
                                     "disturbance.seed": _grids(True)[2][0]})
        res = simulate("pid-afc-rls", cfg, log=True)
        r = {"diverged": bool(res.metrics["diverged"])}
        # the yaw estimate is carried to the final pitch (rls module): compare it there
        J = np.asarray(config.true_plant().inertia(float(res["theta"][-1])), dtype=float).ravel()
        for i, (ax, sig) in enumerate(zip(_AXES, ("theta", "psi"))):
            for m in ("error_rms", "voltage_chatter_rms", "saturation_fraction"):
                r[f"{ax}_{m}"] = float(res.metrics[f"{ax}_{m}"])
            r[f"{ax}_J_est"] = float(res[f"J_est_{sig}"][-1])
            r[f"{ax}_J_std"] = float(res[f"J_std_{sig}"][-1])
            r[f"{ax}_J_true"] = float(J[i])
        out[d] = r
    return out


def _on_grid(runs, s):
    sel = ((runs["controller"] == "pid-afc") & (runs["est.kind"] == s["est.kind"])
           & (runs["est.bandwidth"] == s["est.bandwidth"])
           & (runs["afc.inertia_scale"] == s["afc.inertia_scale"]))
    return bool(sel.any())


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


def _verdict(runs, chatter_factor=CHATTER_FACTOR):
    """Per AFC scheme, estimator setting and IN/J: error and chatter ratios to PID, the verdict
    (``beats_pid``: error below PID's, chatter at most ``chatter_factor`` x PID's, no divergence)
    and ``qualifies``: it beats PID and saturates at most :data:`SATURATION_CAP` of the time."""
    pid = runs[runs["controller"] == "pid"].set_index(["est.kind", "est.bandwidth",
                                                       "disturbance.kind"])
    rows = []
    afc = runs[runs["controller"] != "pid"]
    for key, g in afc.groupby(["controller", "est.kind", "est.bandwidth", "afc.inertia_scale"],
                              sort=False, dropna=False):
        ctrl, kind, bw, rho = key
        r = {"controller": ctrl, "est.kind": kind, "est.bandwidth": bw, "afc.inertia_scale": rho}
        ok, err, chat, sat = True, [], [], []
        for _, row in g.iterrows():
            p = pid.loc[(kind, bw, row["disturbance.kind"])]
            for a in _AXES:
                e = row[f"{a}_error_rms"] / p[f"{a}_error_rms"]
                c = row[f"{a}_voltage_chatter_rms"] / p[f"{a}_voltage_chatter_rms"]
                err.append(e)
                chat.append(c)
                sat.append(row[f"{a}_saturation_fraction"])
                ok &= bool(np.isfinite(e) and e < 1.0 and c <= chatter_factor)
            ok &= row["diverged"] == 0
        r["error_ratio"] = float(np.exp(np.mean(np.log(np.clip(err, 1e-12, np.inf))))) \
            if np.all(np.isfinite(err)) else math.inf
        r["error_ratio_max"] = float(np.max(err)) if np.all(np.isfinite(err)) else math.inf
        r["chatter_ratio_max"] = float(np.max(chat)) if np.all(np.isfinite(chat)) else math.inf
        r["saturation_max"] = float(np.max(sat)) if np.all(np.isfinite(sat)) else math.inf
        r["beats_pid"] = bool(ok)
        r["qualifies"] = bool(ok and r["saturation_max"] <= SATURATION_CAP)
        rows.append(r)
    return pd.DataFrame(rows)


def recommendation(verdict) -> dict:
    """The estimator setting with the most IN/J values where PID-AFC qualifies (beats PID and
    saturates at most :data:`SATURATION_CAP` of the time on either axis; ties: the lower mean
    error ratio), and the best IN/J there. If none qualifies: ``qualifies`` False and the
    closest setting (the lowest error ratio among those that beat PID, else among all)."""
    v = verdict[verdict["controller"] == "pid-afc"]
    good = v[v["qualifies"]]
    if not len(good):
        pool = v[v["beats_pid"]] if v["beats_pid"].any() else v
        best = pool.sort_values("error_ratio").iloc[0]
        return {"est.kind": best["est.kind"], "est.bandwidth": float(best["est.bandwidth"]),
                "afc.inertia_scale": float(best["afc.inertia_scale"]),
                "beats_pid": bool(best["beats_pid"]), "qualifies": False,
                "saturation_max": float(best["saturation_max"]),
                "error_ratio": float(best["error_ratio"])}
    score = good.groupby(["est.kind", "est.bandwidth"]).agg(
        n=("qualifies", "size"), mean=("error_ratio", "mean")).reset_index()
    score = score.sort_values(["n", "mean"], ascending=[False, True])
    kind, bw = score.iloc[0]["est.kind"], float(score.iloc[0]["est.bandwidth"])
    at = good[(good["est.kind"] == kind) & (good["est.bandwidth"] == bw)]
    best = at.sort_values("error_ratio").iloc[0]
    return {"est.kind": kind, "est.bandwidth": bw,
            "afc.inertia_scale": float(best["afc.inertia_scale"]),
            "beats_pid": True, "qualifies": True, "saturation_max": float(best["saturation_max"]),
            "error_ratio": float(best["error_ratio"])}


def _summary(runs, rec):
    """PID-AFC at the setting ``rec`` beside PID with the same estimator, per disturbance."""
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
