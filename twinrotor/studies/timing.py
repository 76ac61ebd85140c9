"""The timing study: every scheme's disturbance rejection and stability against the loop's I/O
delay and sampling jitter, on the rig under the pulse disturbance.

For each built-in scheme, each I/O delay d in :data:`DELAYS` (``sim.io_delay``, samples) and each
jitter J in :data:`JITTERS` (``sim.jitter_model = uniform``, ``sim.jitter`` = J: a wake-up
latency uniform on [0, J dt]; :mod:`twinrotor.model.timing`), on ``--rig quanser`` under the pulse
disturbance (30 s):

- the disturbance-induced error (rad; deg in the report): the RMS over t >= :data:`ERROR_AFTER`
  of the disturbed minus the undisturbed angles, pitch and yaw
  (:func:`twinrotor.result.disturbance_error`, as ``twinrotor compare`` computes it), both runs
  with the same timing draws (the same ``sim.jitter_seed``), so that the difference is the
  disturbance's alone. With jitter it is a Monte-Carlo estimate: the mean and sd over
  :data:`SEEDS` seeds of the timing generator; without, one (deterministic) run;
- stability: the linearised loop with the z^-d chain (:func:`twinrotor.analysis.loop.loop_model`
  at the reference's pitch, nominal timing: spectral radius below 1), and the share of the
  Monte-Carlo runs in which neither run diverged and the undisturbed one ended settled (both
  axes in their band); a cell is stable when both hold;
- the saturation fraction of the disturbed runs (the larger axis).

The runs are the compiled loop's logged runs (:mod:`twinrotor.codegen.run`; the error needs the
two runs' signals), one library per scheme and delay (the jitter and its seed are run-time
parameters), the runs of a library on all cores. :func:`write_report` writes ``report.md``, the
table as ``timing.csv`` and the figures (heat maps of the error over delay and jitter per
scheme, and the error against the delay without jitter), all from the same table.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import math
import os
import time
from pathlib import Path

import numpy as np
import pandas as pd

from twinrotor.closed_loop import closed_loop, scheme_names, simulate
from twinrotor.errors import TwinrotorInputError
from twinrotor.limits import Work, check_work
from twinrotor.outdir import write_text
from twinrotor.params import Config
from twinrotor.result import disturbance_error, provenance_text

__all__ = ["DELAYS", "JITTERS", "SEEDS", "ERROR_AFTER", "QUICK", "OUTPUT_FILES", "TimingStudy",
           "timing_study", "write_report"]

#: The I/O delays of the study (samples of dt).
DELAYS = (0, 1, 2, 3, 4, 5)
#: The jitters of the study: the largest wake-up latency as a fraction of dt.
JITTERS = (0.0, 0.1, 0.2, 0.3)
#: Seeds of the timing generator per jittered cell (the Monte-Carlo runs).
SEEDS = 3
#: The disturbance-induced error is the RMS over t >= this (s): after the step has settled.
ERROR_AFTER = 10.0
#: The quick study (a test runs it in seconds): one scheme, two delays, two jitters, one seed,
#: 12 s runs (the error over their last 2 s).
QUICK = {"schemes": ("pid-afc",), "delays": (0, 2), "jitters": (0.0, 0.3), "seeds": 1,
         "duration": 12.0}
#: The files :func:`write_report` writes in its directory.
OUTPUT_FILES = ("report.md", "timing.csv", "figures/*.png")
_AX = ("pitch", "yaw")


@dataclasses.dataclass
class TimingStudy:
    """The result of :func:`timing_study`.

    Attributes
    ----------
    table : pandas.DataFrame
        One row per scheme, delay and jitter: ``controller``, ``io_delay`` (samples),
        ``jitter`` (fraction of dt), ``runs``, ``{pitch,yaw}_dist_error`` and
        ``{pitch,yaw}_dist_error_sd`` (rad; sd NaN for one run), ``radius`` (the linearised
        loop's spectral radius; NaN where the analysis does not apply), ``runs_stable`` (the
        share of the runs), ``stable`` (bool), ``saturation_fraction`` (the disturbed runs'
        mean, larger axis).
    config : Config
        The base configuration (the rig, the pulse disturbance).
    delays, jitters, seeds, error_after, quick, seconds
        The grid, the Monte-Carlo seeds per jittered cell, the error's start (s), whether it
        is the quick study, and the wall time (s).
    """

    table: pd.DataFrame
    config: Config
    delays: tuple
    jitters: tuple
    seeds: int
    error_after: float
    quick: bool
    seconds: float

    @property
    def schemes(self) -> tuple:
        return tuple(dict.fromkeys(self.table["controller"]))

    def cell(self, controller, delay, jitter) -> dict:
        """The row of one cell as a dict."""
        t = self.table
        row = t[(t["controller"] == controller) & (t["io_delay"] == delay)
                & np.isclose(t["jitter"], jitter)]
        if len(row) != 1:
            raise KeyError((controller, delay, jitter))
        return row.iloc[0].to_dict()


def timing_study(config: Config | None = None, schemes=None, delays=DELAYS, jitters=JITTERS,
                 seeds: int = SEEDS, error_after: float = ERROR_AFTER, quick: bool = False,
                 workers: int | None = None, progress=None) -> TimingStudy:
    """Run the timing study (module docstring).

    Parameters
    ----------
    config : Config, optional
        The base configuration; default ``Config.rig("quanser")``. The pulse disturbance is set
        on it; ``sim.io_delay``, ``sim.jitter_model``, ``sim.jitter`` and ``sim.jitter_seed`` are
        the study's.
    schemes : sequence of str, optional
        Default every registered scheme.
    delays, jitters : sequence
        I/O delays (samples) and jitters (fractions of dt, each in [0, 1)).
    seeds : int
        Monte-Carlo runs per jittered cell.
    error_after : float
        The error's RMS starts here (s); the runs must be longer.
    quick : bool
        The quick study (:data:`QUICK`): its schemes, grid, seeds and run length replace the
        arguments.
    workers : int, optional
        Threads running the compiled runs (default: the cores).
    progress : callable, optional
        Called with a line of text after each scheme and delay.

    Returns
    -------
    TimingStudy

    Raises
    ------
    TwinrotorInputError
        An unknown scheme, a delay or jitter out of range, too few seeds, runs not longer
        than ``error_after``, or work over the limit of :mod:`twinrotor.limits`.
    """
    t_start = time.time()
    base = (config or Config.rig("quanser")).with_overrides({"disturbance.kind": "pulse"})
    if quick:
        schemes, delays, jitters = QUICK["schemes"], QUICK["delays"], QUICK["jitters"]
        seeds = QUICK["seeds"]
        base = base.with_overrides({"sim.duration": QUICK["duration"]})
    schemes = tuple(schemes or scheme_names())
    delays, jitters = tuple(int(d) for d in delays), tuple(float(j) for j in jitters)
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise TwinrotorInputError(f"seeds = {seeds!r}: a whole number of at least 1")
    if not base.value("sim.duration") > error_after:
        raise TwinrotorInputError(f"sim.duration = {base.value('sim.duration'):g} s: the runs must "
                                  f"be longer than the error's start, {error_after:g} s")
    def draws(j):  # the timing generator's seeds of a cell: one run without jitter
        return (0,) if j == 0 else tuple(range(seeds))

    for s in schemes:  # every value validated, every scheme resolved, before anything runs
        for d in delays:
            for j in jitters:
                closed_loop(s, _cell_config(base, d, j, 0))
    pairs = len(schemes) * len(delays) * sum(len(draws(j)) for j in jitters)
    check_work(Work(f"timing study: {len(schemes)} schemes x {len(delays)} delays x "
                    f"{len(jitters)} jitters", 2 * pairs, base.n_steps,
                    values=2 * base.n_steps * len(closed_loop(schemes[0], base).log_names)),
               hint="fewer schemes, delays, jitters or seeds")
    rows = []
    workers = max(1, int(workers or os.cpu_count() or 1))
    with concurrent.futures.ThreadPoolExecutor(workers) as pool:
        for s in schemes:
            for d in delays:
                futures = {j: [pool.submit(_pair, s, _cell_config(base, d, j, seed), error_after)
                               for seed in draws(j)] for j in jitters}
                radius = _radius(s, _cell_config(base, d, 0.0, 0))
                for j in jitters:
                    rows.append(_row(s, d, j, [f.result() for f in futures[j]], radius))
                if progress is not None:
                    progress(f"timing study: {s}, io_delay = {d}: "
                             f"{sum(len(f) for f in futures.values())} pairs of runs "
                             f"({time.time() - t_start:.0f} s)")
    table = pd.DataFrame(rows)
    return TimingStudy(table, base, delays, jitters, int(seeds), float(error_after), bool(quick),
                       time.time() - t_start)


def write_report(study: TimingStudy, out) -> list[Path]:
    """Write ``out/report.md``, ``out/timing.csv`` and the figures of ``study``; returns the
    paths written (every file atomically)."""
    out = Path(out)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    paths = [_heatmaps(study, ax, out / "figures" / f"heatmap_{ax}.png") for ax in _AX]
    paths.append(_delay_figure(study, out / "figures" / "delay.png"))
    t = study.table.copy()
    for c in [c for c in t.columns if c.endswith(("dist_error", "dist_error_sd"))]:
        t[c.replace("dist_error", "dist_error_deg")] = np.degrees(t.pop(c))
    paths.append(write_text(out / "timing.csv", t.to_csv(index=False, float_format="%.10g")))
    paths.append(write_text(out / "report.md", "\n".join(_markdown(study)) + "\n"))
    return paths


# ------------------------------------------------------------------------------------------------
def _cell_config(base, delay, jitter, seed):
    return base.with_overrides({"sim.io_delay": int(delay), "sim.jitter_model": "uniform",
                                "sim.jitter": float(jitter), "sim.jitter_seed": int(seed)})


def _runner(loop):
    from twinrotor.codegen.run import compiled_run

    r = compiled_run(loop)
    return None if r is None else r.run


def _pair(scheme, cfg, error_after):
    """The undisturbed and the disturbed run of one cell and seed: the error and the flags."""
    calm = simulate(scheme, cfg.with_overrides({"disturbance.kind": "none"}), runner=_runner)
    hit = simulate(scheme, cfg, runner=_runner)
    err = disturbance_error(hit, calm, error_after)
    ok = (not calm.diverged and not hit.diverged
          and all(bool(calm.metrics[f"{a}_settled"]) for a in _AX))
    sat = math.nan if hit.diverged else max(float(hit.metrics[f"{a}_saturation_fraction"])
                                            for a in _AX)
    return err, ok, sat


def _radius(scheme, cfg):
    """The spectral radius of the linearised loop (the z^-d chain in it) at the reference's
    pitch, nominal timing; NaN where the analysis does not apply."""
    from twinrotor.analysis.loop import loop_model

    try:
        m = loop_model(cfg.with_overrides({"sim.jitter_model": "ideal", "sim.jitter": 0.0}),
                       scheme, theta0=cfg.value("sim.ref_pitch"))
        return float(np.max(np.abs(m.poles())))
    except Exception:  # noqa: BLE001 - a scheme the linear analysis cannot take
        return math.nan


def _row(scheme, delay, jitter, got, radius):
    row = {"controller": scheme, "io_delay": delay, "jitter": jitter, "runs": len(got)}
    for a in _AX:
        v = np.array([e[f"{a}_dist_error"] for e, _, _ in got], float)
        row[f"{a}_dist_error"] = float(np.mean(v))
        row[f"{a}_dist_error_sd"] = float(np.std(v, ddof=1)) if len(v) > 1 else math.nan
    share = float(np.mean([ok for _, ok, _ in got]))
    row |= {"radius": radius, "runs_stable": share,
            "stable": bool(share == 1.0 and not radius >= 1.0),
            "saturation_fraction": float(np.nanmean([s for _, _, s in got]))
            if any(not math.isnan(s) for _, _, s in got) else math.nan}
    return row


def _cell_text(r):
    """A table cell: the error (deg) pitch / yaw (± its sd over the seeds), and where the cell
    is not stable, why: the linearised loop, the share of runs not stable, a diverged run."""
    parts = []
    for a in _AX:
        m, sd = math.degrees(r[f"{a}_dist_error"]), math.degrees(r[f"{a}_dist_error_sd"])
        parts.append("diverged" if math.isnan(m) else
                     f"{m:.3g}" + ("" if math.isnan(sd) else f" ± {sd:.2g}"))
    text = " / ".join(parts) if parts[0] != "diverged" else "diverged"
    return text if r["stable"] else f"{text} (**not stable**: {_why(r)})"


def _why(r) -> str:
    """Why a cell is not stable, in words."""
    why = []
    if r["radius"] >= 1.0:
        why.append("linear loop unstable")
    if r["runs_stable"] < 1.0:
        n = int(r["runs"])
        why.append(f"{round(n * (1 - r['runs_stable']))} of {n} run{'s' if n > 1 else ''} "
                   "unsettled or diverged")
    return ", ".join(why)


def _markdown(study):
    t, cfg = study.table, study.config
    dt = cfg.value("sim.dt")
    L = ["# Timing study: the I/O delay and the sampling jitter on the rig", "",
         f"Provenance: {provenance_text(cfg)}.", ""]
    rig_delay = int(Config.rig("quanser").value("sim.io_delay"))
    L += [f"Written by `python scripts/timing_study.py{' --quick' if study.quick else ''}` "
          f"({study.seconds:.0f} s). Every scheme on `--rig quanser` under the pulse disturbance "
          f"({cfg.value('sim.duration'):g} s runs), with an I/O delay of "
          f"{', '.join(str(d) for d in study.delays)} samples of dt = {dt * 1e3:g} ms "
          f"(`sim.io_delay`; `--rig quanser` assumes {rig_delay}) and a sampling jitter of "
          f"{', '.join(f'{100 * j:g}' for j in study.jitters)} % of dt (`sim.jitter_model = "
          "uniform`, `sim.jitter`: each sample taken a wake-up latency uniform on [0, "
          "`sim.jitter` dt] after its instant; no missed deadlines).", "",
          f"**Disturbance-induced error** (deg, pitch / yaw): the RMS over t >= "
          f"{study.error_after:g} s of the disturbed minus the undisturbed angles, both runs with "
          "the same timing draws. With jitter it is **Monte-Carlo**: "
          + (f"the mean ± sd over {study.seeds} seeds of the timing generator "
             f"(`sim.jitter_seed` 0-{study.seeds - 1})" if study.seeds > 1 else
             "one seed of the timing generator (`sim.jitter_seed` 0)")
          + "; without jitter one run (the timing is then deterministic).", "",
          "**Stable**: the linearised loop with the delay's z^-d states (`twinrotor margins`' "
          "loop at the reference's pitch, nominal timing) has its spectral radius below 1, and "
          "in every run neither run diverged and the undisturbed one ended settled (the "
          "criterion of `twinrotor compare`); a cell that is not says which part fails. A "
          "multirate scheme (mpc recomputes every `mpc.period`) is linearised as if it "
          "recomputed at every sample, so its linear verdict can differ from its runs'.", ""]
    L += _summary(study)
    L += ["", "## Without jitter: the error against the delay", "",
          "| scheme | " + " | ".join(f"d = {d}" for d in study.delays) + " |",
          "|---|" + "---|" * len(study.delays)]
    for s in study.schemes:
        L.append(f"| {s} | " + " | ".join(_cell_text(study.cell(s, d, 0.0)) for d in study.delays)
                 + " |")
    L += ["", "![error against the delay](figures/delay.png)", "",
          "## Every cell", "",
          "Rows: scheme and I/O delay d (samples); columns: the jitter (% of dt). Each cell: the "
          "error pitch / yaw (deg), ± its sd over the seeds where jittered; the linearised loop's "
          "spectral radius in the last column; the disturbed runs' saturation fraction (larger "
          "axis) in the one before.", "",
          "| scheme | d | " + " | ".join(f"jitter {100 * j:g} %" for j in study.jitters)
          + " | saturated (%) | spectral radius |",
          "|---|---|" + "---|" * (len(study.jitters) + 2)]
    for s in study.schemes:
        for d in study.delays:
            rs = [study.cell(s, d, j) for j in study.jitters]
            sat = np.nanmax([r["saturation_fraction"] for r in rs]) \
                if any(not math.isnan(r["saturation_fraction"]) for r in rs) else math.nan
            rad = rs[0]["radius"]
            L.append(f"| {s} | {d} | " + " | ".join(_cell_text(r) for r in rs)
                     + f" | {'-' if math.isnan(sat) else f'{100 * sat:.2g}'} | "
                     + ("n/a" if math.isnan(rad) else f"{rad:.6f}") + " |")
    L += ["", "![pitch](figures/heatmap_pitch.png)", "", "![yaw](figures/heatmap_yaw.png)", "",
          "The table is `timing.csv` (the errors in deg, as their column names say; the jitter "
          "as a fraction of dt). "
          "Reproduce one cell: `twinrotor simulate --rig quanser --controller C --disturbance "
          "pulse --set sim.io_delay=D --set sim.jitter_model=uniform --set sim.jitter=J --set "
          "sim.jitter_seed=S --out hit.csv`, the same with `--disturbance none --out calm.csv`, "
          f"and the RMS of the angles' difference over t >= {study.error_after:g} s."]
    return L


def _summary(study):
    """The findings, computed from the table."""
    t = study.table
    out = ["## Findings", ""]
    rig = int(Config.rig("quanser").value("sim.io_delay"))
    j0 = t[np.isclose(t["jitter"], 0.0)]
    for d in dict.fromkeys((0, rig, max(study.delays))):
        if d not in study.delays:
            continue
        rows = j0[j0["io_delay"] == d]
        stable = rows[rows["stable"]]
        if stable.empty:
            out.append(f"- d = {d}: no scheme stable.")
            continue
        score = np.degrees(np.maximum(stable["pitch_dist_error"], stable["yaw_dist_error"]))
        best = stable.iloc[int(np.argmin(score.to_numpy()))]
        bad = [f"{r['controller']} ({_why(r)})" for _, r in rows.iterrows() if not r["stable"]]
        out.append(f"- d = {d} sample{'s' if d != 1 else ''}, no jitter: {len(stable)} of "
                   f"{len(rows)} schemes stable; the lowest error (the larger axis) is "
                   f"{best['controller']}'s, {_cell_text(best)} deg"
                   + (f"; not stable: {'; '.join(bad)}" if bad else "") + ".")
    d0, d1 = min(study.delays), max(study.delays)
    if d1 > d0 and 0.0 in study.jitters:
        a = j0[j0["io_delay"] == d0].set_index("controller")
        b = j0[j0["io_delay"] == d1].set_index("controller")
        both = [s for s in a.index if a.loc[s, "stable"] and b.loc[s, "stable"]]
        if both:
            ch = {s: 100 * (max(b.loc[s, f"{x}_dist_error"] / a.loc[s, f"{x}_dist_error"]
                                for x in _AX) - 1) for s in both}
            lo, hi = min(ch, key=ch.get), max(ch, key=ch.get)
            out.append(f"- from d = {d0} to d = {d1} samples (no jitter), among the schemes stable "
                       f"at both, the error (the larger change of the two axes) changes by "
                       f"{ch[lo]:+.1f} % ({lo}) to {ch[hi]:+.1f} % ({hi}).")
    jmax = max(study.jitters)
    if jmax > 0:
        for d in dict.fromkeys((0, rig)):
            if d not in study.delays:
                continue
            a = j0[j0["io_delay"] == d].set_index("controller")
            b = t[(t["io_delay"] == d) & np.isclose(t["jitter"], jmax)].set_index("controller")
            both = [s for s in a.index if a.loc[s, "stable"] and b.loc[s, "stable"]]
            if not both:
                continue
            ch = [100 * (max(b.loc[s, f"{x}_dist_error"] / a.loc[s, f"{x}_dist_error"]
                             for x in _AX) - 1) for s in both]
            lost = [s for s in a.index if a.loc[s, "stable"] and not b.loc[s, "stable"]]
            out.append(f"- jitter {100 * jmax:g} % of dt at d = {d} (Monte-Carlo): the error of "
                       f"the stable schemes changes by {min(ch):+.1f} to {max(ch):+.1f} % (the "
                       "larger change of the two axes)"
                       + (f"; not stable with it: {', '.join(lost)}" if lost else "") + ".")
    return out


def _grid(study, s, key, stable_only=True):
    """(jitters x delays) array of ``key`` (deg) for scheme ``s``, NaN where the cell is not
    stable (with ``stable_only``) or a run diverged."""
    Z = np.full((len(study.jitters), len(study.delays)), np.nan)
    for i, j in enumerate(study.jitters):
        for k, d in enumerate(study.delays):
            r = study.cell(s, d, j)
            if r["stable"] or not stable_only:
                Z[i, k] = math.degrees(r[key])
    return Z


def _heatmaps(study, ax_name, path):
    from matplotlib.colors import LogNorm

    from twinrotor.viz.plots import plt, save_figure

    schemes = study.schemes
    n = len(schemes)
    cols = min(4, n)
    rows = math.ceil(n / cols)
    grids = {s: _grid(study, s, f"{ax_name}_dist_error") for s in schemes}
    vals = np.concatenate([g[np.isfinite(g)] for g in grids.values()] + [np.array([])])
    vals = vals[vals > 0]
    lo, hi = (float(vals.min()), float(vals.max())) if vals.size else (1e-3, 1.0)
    if hi <= lo:
        hi = lo * 1.01
    norm = LogNorm(vmin=lo, vmax=hi)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols + 1.2, 2.6 * rows + 0.9),
                             squeeze=False, constrained_layout=True)
    im = None
    for i, s in enumerate(schemes):
        a = axes[i // cols, i % cols]
        Z, raw = grids[s], _grid(study, s, f"{ax_name}_dist_error", stable_only=False)
        a.set_facecolor("0.55")  # cells that are not stable: grey
        im = a.imshow(np.where(np.isfinite(Z), Z, np.nan), origin="lower", aspect="auto",
                      cmap="viridis", norm=norm)
        for r in range(Z.shape[0]):
            for c in range(Z.shape[1]):
                txt = (f"{Z[r, c]:.3g}" if np.isfinite(Z[r, c]) else
                       f"{raw[r, c]:.3g}\nnot st." if np.isfinite(raw[r, c]) else "diverged")
                a.text(c, r, txt, ha="center", va="center", fontsize=7,
                       color="w" if not np.isfinite(Z[r, c]) or Z[r, c] < math.sqrt(lo * hi)
                       else "k")
        a.set_xticks(range(len(study.delays)), [str(d) for d in study.delays])
        a.set_yticks(range(len(study.jitters)), [f"{100 * j:g}" for j in study.jitters])
        a.set_title(s, fontsize=10)
        a.set_xlabel("I/O delay (samples)", fontsize=8)
        a.set_ylabel("jitter (% of dt)", fontsize=8)
    for i in range(n, rows * cols):
        axes[i // cols, i % cols].axis("off")
    if im is not None:
        fig.colorbar(im, ax=axes, shrink=0.8, label=f"{ax_name} error (deg)")
    fig.suptitle(f"{ax_name.capitalize()} disturbance-induced error (deg, RMS over t >= "
                 f"{study.error_after:g} s), --rig quanser, pulse\ngrey: not stable (its error "
                 "written in it); jittered "
                 f"cells: Monte-Carlo mean of {study.seeds} seed{'s' if study.seeds > 1 else ''}",
                 fontsize=10)
    return save_figure(fig, path)


def _delay_figure(study, path):
    from twinrotor.viz.plots import plt, save_figure

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.8), sharey=True)
    d = np.array(study.delays)
    colors = plt.cm.tab20(np.linspace(0, 1, 20))[::2].tolist() + [(0.0, 0.0, 0.0, 1.0)]
    if 0.0 not in study.jitters:
        raise TwinrotorInputError("the figure of the error against the delay needs jitter 0")
    row = list(study.jitters).index(0.0)
    for a, ax_name in zip(axes, _AX):
        for i, s in enumerate(study.schemes):
            y = _grid(study, s, f"{ax_name}_dist_error")[row]
            raw = _grid(study, s, f"{ax_name}_dist_error", stable_only=False)[row]
            c = colors[i % len(colors)]
            a.semilogy(d, y, "o-", ms=3.5, lw=1.3, color=c, label=s)
            bad = ~np.isfinite(y) & np.isfinite(raw)
            a.semilogy(d[bad], raw[bad], "x", color=c, ms=7, mew=1.5)
        a.set_xticks(d)
        a.set_xlabel("I/O delay (samples of dt)")
        a.set_title(ax_name)
        a.grid(alpha=0.3, which="both")
    axes[0].set_ylabel(f"disturbance-induced error (deg, RMS t >= {study.error_after:g} s)")
    axes[1].legend(fontsize=7, ncol=2, loc="best")
    fig.suptitle("Error against the I/O delay without jitter, --rig quanser, pulse (x: the cell "
                 "is not stable)")
    return save_figure(fig, path)
