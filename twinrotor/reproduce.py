"""``twinrotor reproduce``: the paper's Tables 5-8 and Figures 10-15 beside the published numbers.

:func:`reproduce` runs, with the compiled closed loop of :mod:`twinrotor.sweep`:

1. the **calibration** of the disturbance injection (the paper's amplitudes carry no torque
   unit): a least-squares fit of ``disturbance.gain_pitch`` and ``disturbance.gain_yaw`` against
   the published PID rows of Tables 5 and 6 (settling time, overshoot, peak time; squared relative
   residuals; the random rows use the mean over several seeds), for the PID with and without the
   gravity feed-forward of eq. (16);
2. all five schemes under the three disturbances at the fitted gains (Tables 5 and 6);
3. the body-jerk RMS of PID without disturbance, PID and PID-AFC-IL with the pulse and the random
   disturbance (Tables 7 and 8) and the headline improvements;
4. variant runs that explain the cells that differ from the paper by more than 15 %;

and writes ``report.md`` and PNG figures into the output directory.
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
from twinrotor.params import Config
from twinrotor.sweep import Sweep, run_sweep

__all__ = ["Calibration", "calibrate", "reproduce", "ReproduceResult", "TOLERANCE"]

#: Relative difference above which a cell is explained in the report.
TOLERANCE = 0.15
#: Learning settings of the reproduction's PID-AFC-IL, which starts from the fitted
#: over-estimate of IN: the D term (psi) lowers IN while the error falls; IN is kept below
#: 1.9 times the effective inertia, inside the AFC loop's stability range.
IL_SETTINGS = {"il.phi_pitch": 0.0, "il.phi_yaw": 0.0, "il.psi_pitch": 1e-4, "il.psi_yaw": 1e-4,
               "il.in_max": 1.9}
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
    table: pd.DataFrame  # one row per (axis, disturbance, scheme, metric): paper, ours, rel_diff
    jerk: pd.DataFrame  # Tables 7 and 8 with ours
    headline: pd.DataFrame  # improvements of PID-AFC-IL over PID
    report: Path
    figures: list
    seconds: float


def reproduce(out="reports/paper", quick: bool = False, workers=None, progress=None) -> ReproduceResult:
    """Run the reproduction and write ``report.md`` and the figures into ``out``.

    ``progress``: called with one line of text at the start of each stage (e.g. ``print``).
    """
    t0 = time.perf_counter()
    say = progress or (lambda msg: None)
    stages = iter(["calibrating the disturbance gains on the PID rows",
                   "fitting the AFC's estimated inertia on the PID-AFC rows",
                   "Tables 5 and 6: five schemes under three disturbances",
                   "Tables 7 and 8: body jerk", "evidence for the cells that differ",
                   "figures and report"])

    def stage():
        say(f"reproduce: {next(stages)} ({time.perf_counter() - t0:.0f} s)")

    out = Path(out)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    stage()
    cal = calibrate(quick=quick, workers=workers)
    base = {"disturbance.gain_pitch": cal.gain_pitch, "disturbance.gain_yaw": cal.gain_yaw,
            "pid.k_ff": cal.k_ff}
    stage()
    scale, cost, curve = calibrate_inertia(base, quick=quick, workers=workers, seeds=cal.seeds)
    cal.inertia_scale, cal.inertia_cost, cal.inertia_curve = scale, cost, curve
    base = {**base, "afc.inertia_scale": scale, **IL_SETTINGS}
    stage()
    table = _tables_5_6(base, workers, cal.seeds)
    stage()
    jerk, headline = _tables_7_8(base, workers)
    stage()
    evidence = _evidence(base, (cal.gain_pitch, cal.gain_yaw), quick, workers)
    stage()
    figures = _figures(out / "figures", base, cal, evidence)
    report = out / "report.md"
    seconds = time.perf_counter() - t0
    res = ReproduceResult(cal, table, jerk, headline, report, figures, seconds)
    report.write_text(_markdown(res, evidence, base, quick))
    return res


def _config(base, **extra):
    return Config().with_overrides({**base, **extra})


def _tables_5_6(base, workers, seeds):
    sweep = Sweep(axes=(("controller", paper.SCHEMES), ("disturbance.kind", paper.DISTURBANCES),
                        ("disturbance.seed", tuple(range(seeds)))),
                  base=base, chunk_size=200)
    df = run_sweep(sweep, workers=workers, progress=False)
    df = df[(df["disturbance.kind"] == "random") | (df["disturbance.seed"] == 0)]
    mean = df.groupby(["controller", "disturbance.kind"]).mean(numeric_only=True)
    rows = []
    for (c, kind), r in mean.iterrows():
        for axis in _AXES:
            pub = paper.TABLE_5_6[axis][kind][c]
            for j, m in enumerate(paper.METRICS):
                ours = float(r[f"{axis}_{m}"])
                rows.append({"axis": axis, "disturbance": kind, "scheme": c, "metric": m,
                             "paper": pub[j], "ours": ours, "rel_diff": (ours - pub[j]) / pub[j]})
    return pd.DataFrame(rows)


def _tables_7_8(base, workers):
    rows, heads = [], []
    m_none = simulate("pid", _config(base), log=False).metrics
    for kind in ("pulse", "random"):
        ms = {"pid-none": m_none}
        for case in ("pid", "pid-afc-il"):
            ms[case] = simulate(case, _config(base, **{"disturbance.kind": kind}), log=False).metrics
        for case, m in ms.items():
            for i, axis in enumerate(_AXES):
                pub = paper.TABLE_7_8[kind][case][i]
                rows.append({"disturbance": kind, "case": case, "axis": axis, "paper": pub,
                             "ours": m[f"{axis}_jerk_rms"]})
        for i, axis in enumerate(_AXES):
            p_pid, p_il = ms["pid"][f"{axis}_jerk_rms"], ms["pid-afc-il"][f"{axis}_jerk_rms"]
            heads.append({"disturbance": kind, "axis": axis, "paper": paper.HEADLINE[kind][i],
                          "ours": 100 * (p_pid - p_il) / p_pid,
                          "paper_tables": 100 * (paper.TABLE_7_8[kind]["pid"][i]
                                                 - paper.TABLE_7_8[kind]["pid-afc-il"][i])
                          / paper.TABLE_7_8[kind]["pid"][i]})
    return pd.DataFrame(rows), pd.DataFrame(heads)


# ------------------------------------------------------------------------------------------------
def _evidence(base, gains, quick, workers):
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
    # (b) jerk: how the disturbance's discontinuities dominate it (first-order smoothing)
    taus = (0.0, 0.005, 0.01, 0.02) if quick else (0.0, 0.002, 0.005, 0.01, 0.02, 0.05)
    sweep = Sweep(axes=(("controller", ("pid", "pid-afc-il")), ("disturbance.kind", ("pulse", "random")),
                        ("disturbance.smoothing", taus)), base=base, chunk_size=200)
    df = run_sweep(sweep, workers=workers, progress=False)
    rows = []
    for (k, tau), g in df.groupby(["disturbance.kind", "disturbance.smoothing"]):
        r = {"disturbance": k, "smoothing_s": tau}
        for axis in _AXES:
            pid = float(g[g["controller"] == "pid"][f"{axis}_jerk_rms"].iloc[0])
            il = float(g[g["controller"] == "pid-afc-il"][f"{axis}_jerk_rms"].iloc[0])
            r[f"{axis}_pid"], r[f"{axis}_il"] = pid, il
            r[f"{axis}_improvement"] = 100 * (pid - il) / pid
        rows.append(r)
    ev["jerk"] = pd.DataFrame(rows)
    # (c) the ST-PID-AFC gain ranges (not given in the paper)
    kp = (1.2, 1.6, 2.0) if quick else (1.2, 1.4, 1.6, 1.8, 2.0)
    kd = (0.9, 1.2) if quick else (0.9, 1.2, 1.5)
    sweep = Sweep(axes=(("controller", ("st-pid-afc",)), ("st.kp_max", kp), ("st.kd_max", kd),
                        ("disturbance.kind", ("sine",))), base=base, chunk_size=200)
    ev["st"] = run_sweep(sweep, workers=workers, progress=False)
    # (d) the AFC's estimated inertia (crude by default) against the AFC rows
    scales = (0.44, 0.7, 1.0, 1.5) if quick else (0.3, 0.44, 0.6, 0.8, 1.0, 1.2, 1.5, 1.8)
    sweep = Sweep(axes=(("controller", ("pid-afc",)), ("afc.inertia_scale", scales),
                        ("disturbance.kind", ("sine",))), base=base, chunk_size=200)
    ev["inertia"] = run_sweep(sweep, workers=workers, progress=False)
    # (f) the learning parameters of PID-AFC-IL and (g) the fuzzy IN range of PID-AFC-FL
    sweep = Sweep(axes=(("controller", ("pid-afc-il",)), ("il.phi_pitch", (-2e-4, 0.0, 2e-4)),
                        ("il.psi_pitch", (0.0, 1e-4, 3e-4)), ("disturbance.kind", ("sine",))),
                  base=base, chunk_size=200)
    df = run_sweep(sweep, workers=workers, progress=False)
    ev["il"] = df
    lo = (0.4, 1.0) if quick else (0.4, 0.7, 1.0, 1.3)
    hi = (1.0, 1.7) if quick else (1.0, 1.3, 1.5, 1.7)
    rows = [(a, b) for a in lo for b in hi if a <= b]
    parts = []
    for a, b in rows:
        sw = Sweep(axes=(("controller", ("pid-afc-fl",)), ("disturbance.kind", ("sine",))),
                   base={**base, "fl.in_min": a, "fl.in_max": b}, chunk_size=200)
        d = run_sweep(sw, workers=workers, progress=False)
        d["fl.in_min"], d["fl.in_max"] = a, b
        parts.append(d)
    ev["fl"] = pd.concat(parts, ignore_index=True)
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
def _figures(folder, base, cal, ev):
    from twinrotor.plots import plot_jerk, plot_responses, plot_signals, plt, save_figure

    figs = []
    trajs = {}
    for kind in paper.DISTURBANCES:
        trajs[kind] = [simulate(c, _config(base, **{"disturbance.kind": kind})) for c in paper.SCHEMES]
    t = trajs["sine"][0].t
    rows = [(trajs[k][0]["d_theta"], f"{k}: pitch torque (N m)", f"{k}, gain {cal.gain_pitch:.4g} N m")
            for k in paper.DISTURBANCES]
    figs.append(plot_signals(t, rows, folder / "fig10_disturbances.png",
                             title="Figure 10: the disturbances as injected on pitch"))
    for num, kind in zip((11, 12, 13), paper.DISTURBANCES):
        figs.append(plot_responses(trajs[kind], folder / f"fig{num}_{kind}.png",
                                   title=f"Figure {num}: all schemes under the {kind} disturbance"))
    none = simulate("pid", _config(base))
    for num, kind in zip((14, 15), ("pulse", "random")):
        runs = [none, trajs[kind][0], trajs[kind][2]]
        figs.append(plot_jerk(runs, ["PID, no disturbance", "PID", "PID-AFC-IL"],
                              folder / f"fig{num}_jerk_{kind}.png",
                              title=f"Figure {num}: body jerk under the {kind} disturbance"))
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
    j = ev["jerk"]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, axis in zip(axes, _AXES):
        for kind in ("pulse", "random"):
            g = j[j["disturbance"] == kind]
            ax.plot(g["smoothing_s"] * 1e3, g[f"{axis}_improvement"], "-o", label=f"{kind} (ours)")
            ax.axhline(paper.HEADLINE[kind][_AXES.index(axis)], ls="--", lw=0.8,
                       color="C0" if kind == "pulse" else "C1", label=f"{kind} (paper)")
        ax.set_xlabel("disturbance smoothing time constant (ms)")
        ax.set_ylabel("jerk RMS improvement of PID-AFC-IL over PID (%)")
        ax.set_title(axis)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    figs.append(save_figure(fig, folder / "evidence_jerk_smoothing.png"))
    return figs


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
    return _CATEGORY[row["scheme"]]


def _markdown(res, ev, base, quick):
    cal, table = res.calibration, res.table
    L = []
    L.append("# Reproduction of Abdelmaksoud, Mailah and Abdallah (2021), Tables 5-8 and Figures 10-15")
    L.append("")
    L.append(f"Written by `twinrotor reproduce{' --quick' if quick else ''}` in "
             f"{res.seconds:.0f} s. Every number below is recomputed by that command; the published "
             "ones are in `twinrotor/paper.py`. Angles: the paper's 20 deg steps; errors in rad; "
             "jerk in rad/s^3.")
    L.append("")
    L.append("## Choices this reproduction makes where the paper is silent")
    L.append("")
    L += [
        "- **Disturbance units and injection.** The paper gives the amplitudes in \"rad\" "
        "(sine 5, pulse 10, random +/-10), which cannot be a torque. They are injected as torques "
        "d = gain x signal on each axis, with one gain per axis fitted below "
        f"(pitch {cal.gain_pitch:.4g} N m, yaw {cal.gain_yaw:.4g} N m per unit); the same signal "
        "drives both axes. The random signal is uniform on [-10, 10], a new value every 0.1 s "
        "(MINSTD generator); the random rows of every table are means over seeds 0-"
        f"{cal.seeds - 1} (the figures show seed 0).",
        "- **Timing.** The controllers run at 1 ms; the plant is integrated by RK4 at the same step "
        "with the voltages and disturbances held over the sample. Before t = 0 the helicopter is "
        "held at rest at 0 deg by the trim voltages.",
        "- **Derivative.** Backward difference of the error at 1 ms, no filter, starting from the "
        "initial error (no kick from the step at t = 0); no anti-windup.",
        f"- **Feed-forward.** The published PID rows are reproduced by a PID "
        f"{'without' if cal.k_ff == 0 else 'with'} the gravity feed-forward of eq. (16) "
        f"(fit cost {cal.cost[(0.0, 'pitch')] + cal.cost[(0.0, 'yaw')]:.3g} without, "
        f"{cal.cost[(1.0, 'pitch')] + cal.cost[(1.0, 'yaw')]:.3g} with; see the calibration), so "
        f"k_ff = {cal.k_ff:g} is used for every scheme. In the AFC schemes it makes no difference: "
        "the AFC loop estimates the gravity torque and the feed-forward's own torque is taken out "
        "of the AFC's measured torque (`afc.ff_in_estimate = 0`).",
        f"- **Estimated inertia IN (PID-AFC, and the start of PID-AFC-IL).** The paper calls it "
        f"a crude approximation and gives no value. Fitted like the gain, to the PID-AFC rows "
        f"(least squares on settling time, overshoot and peak time, both axes): IN = "
        f"{cal.inertia_scale:.3g} times the effective inertia (J + m_h l_cm^2; cost "
        f"{cal.inertia_cost:.3g}), an over-estimate. The library's default stays the crude "
        f"estimate J_p, J_y of Table 3 (0.44 and 0.47 times); see explanation D.",
        "- **Learning (PID-AFC-IL).** One iteration per sample (eq. 24), PD-type, starting from "
        "the fitted IN, with phi = 0 and psi = 1e-4 kg m^2 s/rad: the D term lowers IN while the "
        "error falls, which is what makes the paper's IL rows slower than its PID-AFC rows; "
        "learning stops once |e| < 0.4 deg; IN kept within 0.2-1.9 times the effective inertia. "
        "With phi = 0 the per-sample D term telescopes, IN_k = IN_0 + (psi / dt)(e_k - e_0) until "
        "learning stops, so this setting is a map from the error to IN rather than an "
        "accumulation; like every per-sample gain it scales with 1/dt.",
        "- **Fuzzy universes (PID-AFC-FL).** |e| and |y| normalised by 20 deg; IN between 0.4 and "
        "1.0 times the effective inertia.",
        "- **Self-tuning (ST-PID-AFC).** e normalised by 20 deg, de/dt by 1 rad/s; Kp in "
        "[0.8, 1.6] and Kd in [0.6, 1.2] times Table 4's; rules: Table 2 for Kd, Zhao et al.'s "
        "Kp and alpha tables reduced to five levels.",
        "- **Steady-state error.** |r - y| at the last sample (t = 30 s), in rad.",
        "- **Body jerk.** (alpha_k - alpha_{k-1}) / dt with alpha the plant's angular acceleration "
        "at each sample, i.e. the rate of change of the sum of torques over the inertia (eq. 12); "
        "RMS over the run (eq. 29).",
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
             f"{cal.cost[(cal.k_ff, 'pitch')] + cal.cost[(cal.k_ff, 'yaw')]:.3g} for the two gains: "
             "the per-axis gains are the documented defaults (`disturbance.gain_pitch`, "
             "`disturbance.gain_yaw`).")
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
            cells = []
            for col in ("pitch_settling_time", "pitch_overshoot", "yaw_settling_time", "yaw_overshoot"):
                cells.append(" / ".join(_fmt(v) for v in g[col]))
            L.append(f"| {c} | {k} | " + " | ".join(cells) + " |")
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
    afc = table[(table["scheme"] == "pid-afc") & (table["metric"].isin(_FIT_METRICS))]
    worst = afc.loc[afc["rel_diff"].abs().idxmax()]
    L.append(f"**PID-AFC rows:** settling time, overshoot and peak time within "
             f"{100 * afc['rel_diff'].abs().max():.1f} % of the paper on both axes under every "
             f"disturbance (largest: {worst['axis']} {worst['metric']} under the "
             f"{worst['disturbance']} disturbance).")
    L.append("")
    L.append("## Tables 7 and 8: body jerk")
    L.append("")
    L.append("| disturbance | case | pitch: paper / ours (rad/s^3) | yaw: paper / ours (rad/s^3) |")
    L.append("|---|---|---|---|")
    jt = res.jerk
    for kind in ("pulse", "random"):
        for case in ("pid-none", "pid", "pid-afc-il"):
            g = jt[(jt["disturbance"] == kind) & (jt["case"] == case)]
            cells = [f"{_fmt(g[g['axis'] == a]['paper'].iloc[0])} / {_fmt(g[g['axis'] == a]['ours'].iloc[0])}"
                     for a in _AXES]
            label = {"pid-none": "PID without disturbance", "pid": "PID with disturbance",
                     "pid-afc-il": "PID-AFC-IL with disturbance"}[case]
            L.append(f"| {kind} | {label} | " + " | ".join(cells) + " |")
    L.append("")
    L.append("Improvement of PID-AFC-IL over PID, (PID - IL) / PID of the jerk RMS:")
    L.append("")
    L.append("| disturbance | axis | paper (text) | paper (from its tables) | ours |")
    L.append("|---|---|---|---|---|")
    for _, r in res.headline.iterrows():
        L.append(f"| {r['disturbance']} | {r['axis']} | {r['paper']:.0f} % | {r['paper_tables']:.0f} % | {r['ours']:.0f} % |")
    L.append("")
    L.append("See explanation E: with the paper's discontinuous pulse and random signals the "
             "jerk is dominated by the torque steps of the disturbance itself.")
    L.append("")
    L.append("## Figures")
    L.append("")
    for f in res.figures:
        L.append(f"![{f.stem}](figures/{f.name})")
        L.append("")
    L.append("## Explanations of the cells that differ by more than 15 %")
    L.append("")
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
             f"{int(near.sum())}; the others are differences of the residual itself (its "
             "size depends on details the paper does not give, e.g. when the run ends relative "
             "to the disturbance and how the AFC's measurements are timed), which this "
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
    L.append("**C. ST-PID-AFC.** The paper gives neither the gain ranges nor the Kp and rho "
             "rules of its self-tuning PID. Evidence: the sine-disturbance metrics over a range of "
             "upper bounds of Kp and Kd (times Table 4's gains; paper: pitch 2.8 s / 17.8 % / "
             "1.02 s, yaw 2.1 s / 21.2 % / 0.9 s):")
    L.append("")
    L += _variant_table(ev["st"], ("st.kp_max", "st.kd_max"), ("kp_max", "kd_max"))
    L.append("**D. AFC rows.** The AFC's estimated inertia (and, for IL and FL, the learning "
             "parameters and fuzzy universes) are not given. The reproduction fits IN to the "
             f"PID-AFC rows (IN = {cal.inertia_scale:.3g} J; cost by IN / J: "
             + ", ".join(f"{k:g}: {v:.3g}" for k, v in cal.inertia_curve.items()
                         if abs(k * 10 - round(k * 10)) < 1e-9)
             + "). Evidence: PID-AFC under the sine disturbance against IN / J (Table 3's crude "
             "J_p, J_y are 0.44 / 0.47):")
    L.append("")
    L += _variant_table(ev["inertia"], ("afc.inertia_scale",), ("IN / J",))
    L.append("PID-AFC-IL under the sine disturbance against the pitch learning parameters "
             "(paper pitch 3.9 s / 9.7 % / 1.2 s):")
    L.append("")
    L += _variant_table(ev["il"], ("il.phi_pitch", "il.psi_pitch"), ("phi", "psi"), axes=("pitch",))
    L.append("PID-AFC-FL under the sine disturbance against the range of its fuzzy IN (fractions "
             "of J; paper pitch 3.8 s / 9.1 % / 1.2 s, yaw 4.5 s / 11.6 % / 1.6 s):")
    L.append("")
    L += _variant_table(ev["fl"], ("fl.in_min", "fl.in_max"), ("in_min", "in_max"))
    L.append("**E. Body jerk.** The pulse edges and the random jumps are torque steps within one "
             "sample: each is a jerk spike of gain x step / (J dt), which the AFC, correcting one "
             "sample later, doubles (a second spike of the opposite sign). With these signals the "
             "RMS jerk of PID-AFC-IL is above that of PID. Smoothed by a first-order lag (the "
             "`disturbance.smoothing` option), the spikes give way to the response and the sign "
             "turns for pitch under both disturbances and for yaw under the random one (though "
             "below the paper's figures), but not for yaw under the pulse: the paper's jerk "
             "improvements are reproduced only in part, and only for smoothed disturbances "
             "(![jerk](figures/evidence_jerk_smoothing.png)):")
    L.append("")
    L.append("| disturbance | smoothing (s) | pitch PID | pitch IL | pitch improvement | yaw PID | yaw IL | yaw improvement |")
    L.append("|---|---|---|---|---|---|---|---|")
    for _, r in ev["jerk"].iterrows():
        L.append(f"| {r['disturbance']} | {r['smoothing_s']:g} | {_fmt(r['pitch_pid'])} | "
                 f"{_fmt(r['pitch_il'])} | {r['pitch_improvement']:.0f} % | {_fmt(r['yaw_pid'])} | "
                 f"{_fmt(r['yaw_il'])} | {r['yaw_improvement']:.0f} % |")
    L.append("")
    return "\n".join(L)
