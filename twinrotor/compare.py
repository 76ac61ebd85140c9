"""``twinrotor compare``: every registered scheme under the same tests, ranked.

:func:`compare` runs, with the compiled sweep, every registered scheme (the paper's five, the
baselines ``lqr-i``, ``pid-dob``, ``adrc``, and any loaded plugin's) under no disturbance and the
paper's sine, pulse and random disturbances (random: :data:`SEEDS` seeds), on the nominal plant
and on ``draws`` Monte-Carlo plants (each of :data:`SPREAD`'s fields uniform within +/- its
fraction; the controllers keep the nominal model; common random numbers across schemes). It
reports per scheme and disturbance, as mean +/- sd over the runs:

- settling time (s), overshoot (%), IAE (rad s), ITAE (rad s^2): the 20 deg step;
- error RMS over t >= :data:`ERROR_T0` s (the disturbance rejection once the step is over, rad);
- effort, the RMS voltage (V), and the voltage chatter (V);
- the body jerk RMS as the paper report defines it (band-limited at 20 Hz, rad/s^3);
- the saturation fraction and the share of runs that stay stable and settle;

a ranking table, a Pareto figure (error RMS against effort) and step-response figures (a panel
per disturbance with a 0-6 s zoom), and the matched-bandwidth study of the AFC against a
disturbance observer (:func:`dob_study`). :func:`write_report` writes ``compare.md``.

The configuration is the library's defaults (or ``config``; ``--rig quanser`` for the rig) with
the report's jerk bandwidth. Pitch and yaw metrics are averaged where a single number ranks.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import numpy as np
import pandas as pd

from twinrotor.components import SCHEMES
from twinrotor.limits import Work, check_work
from twinrotor.outdir import write_text
from twinrotor.params import Config
from twinrotor.result import provenance_text
from twinrotor.sweep import Sweep, run_sweep

__all__ = ["compare", "compare_work", "Comparison", "write_report", "dob_study", "SPREAD", "SEEDS", "ERROR_T0",
           "DISTURBANCES", "OUTPUT_FILES"]

#: The names the report writes in its directory (:class:`twinrotor.outdir.OutputDir`).
OUTPUT_FILES = ("compare.md", "figures/*.png")

#: Monte-Carlo spread of the true plant (fractions): the controllers keep the nominal model.
SPREAD = (("J_p", 0.2), ("J_y", 0.2), ("m_h", 0.2), ("l_cm", 0.2), ("K_pp", 0.2), ("K_yy", 0.2),
          ("D_p", 0.2), ("D_y", 0.2))
SEEDS = 5
ERROR_T0 = 5.0
DISTURBANCES = ("none", "sine", "pulse", "random")
_AX = ("pitch", "yaw")
# the DOB study's grid: Q-filter time constants (s), nominal inertias (x J), sampling periods (s)
_DOB_TAUS = (0.0, 0.002, 0.005, 0.01, 0.02, 0.05)
_DOB_SCALES = (0.25, 0.5, 1.0, 1.5)
_DOB_DTS = (5e-4, 1e-3, 2e-3)
_METRICS = (("settling_time", "s", "settling time"), ("overshoot", "%", "overshoot"),
            ("iae", "rad s", "IAE"), ("itae", "rad s^2", "ITAE"),
            ("error_rms", "rad", f"error RMS (t >= {ERROR_T0:g} s)"),
            ("effort_rms", "V", "RMS voltage"), ("voltage_chatter_rms", "V", "voltage chatter"),
            ("jerk_rms", "rad/s^3", "jerk RMS (20 Hz)"),
            ("saturation_fraction", "-", "saturation fraction"))


@dataclasses.dataclass
class Comparison:
    """Result of :func:`compare`."""

    runs: pd.DataFrame  # one row per run (scheme, disturbance, seed, draw)
    table: pd.DataFrame  # per scheme, disturbance and plant set: mean and sd of each metric
    dob: pd.DataFrame  # the matched-bandwidth study
    config: Config
    draws: int
    rig: str | None
    seconds: float


def compare(config: Config | None = None, draws: int = 20, spread=SPREAD, workers=None,
            schemes=None, rig: str | None = None, progress=None, dob: bool = True) -> Comparison:
    """Run the comparison (module docstring)."""
    t0 = time.time()
    say = progress or (lambda msg: None)
    config = (config or Config()).with_overrides({"metrics.jerk_bandwidth": 20.0,
                                                  "metrics.error_t0": ERROR_T0})
    plain = config
    if rig:
        config = config.with_rig(rig)
    schemes = tuple(schemes or SCHEMES.names())
    compare_work(schemes, draws, config, dob)  # the whole comparison, before any run
    sets = ((("controller", schemes), ("disturbance.kind", DISTURBANCES[:-1])),
            (("controller", schemes), ("disturbance.kind", ("random",)),
             ("disturbance.seed", tuple(range(SEEDS)))))
    base = config.overrides()
    say(f"compare [1/3]: {len(schemes)} schemes on the nominal plant")
    parts = [run_sweep(Sweep(axes=axes, base=base, chunk_size=500), workers=workers,
                       progress=False).assign(plant="nominal", draw=-1) for axes in sets]
    if draws:
        say(f"compare [2/3]: {draws} Monte-Carlo plants (+/-{100 * max(v for _, v in spread):g} %) "
            f"({time.time() - t0:.0f} s)")
        parts += [run_sweep(Sweep(axes=axes, base=base, draws=draws, spread=tuple(spread),
                                  chunk_size=2000), workers=workers, progress=False)
                  .assign(plant="monte-carlo") for axes in sets]
    runs = pd.concat(parts, ignore_index=True)
    runs = _derive(runs, config.value("sim.duration"))
    table = _table(runs)
    study = pd.DataFrame()
    if dob:
        say(f"compare [3/3]: the AFC against a disturbance observer ({time.time() - t0:.0f} s)")
        study = pd.concat([dob_study(plain, workers=workers).assign(setting="ideal sensors"),
                           dob_study(plain.with_rig("quanser"), workers=workers)
                           .assign(setting="--rig quanser")], ignore_index=True)
    return Comparison(runs.reset_index(drop=True), table, study, config, draws, rig,
                      time.time() - t0)


def compare_work(schemes, draws: int, config: Config, dob: bool = True) -> Work:
    """The work of :func:`compare` (:mod:`twinrotor.limits`), refused over the limit: each scheme
    under :data:`DISTURBANCES` (random over :data:`SEEDS` seeds) on the nominal and ``draws``
    Monte-Carlo plants, every run's row held, and the fixed DOB study (:func:`dob_study`, twice:
    ideal sensors and the rig; its shortest period is 0.5 ms)."""
    runs = len(schemes) * (len(DISTURBANCES) - 1 + SEEDS) * (1 + int(draws))
    study = 2 * len(_DOB_DTS) * 9 * (len(_DOB_TAUS) * len(_DOB_SCALES) + len(_DOB_SCALES) + 1)
    samples = round(config.value("sim.duration") / min(_DOB_DTS)) if dob else config.n_steps
    return check_work(Work(f"compare --draws {draws}: {len(schemes)} schemes x "
                           f"{len(DISTURBANCES) - 1 + SEEDS} disturbance runs x {1 + int(draws):,} "
                           "plants" + (" + the DOB study" if dob else ""),
                           runs + (study if dob else 0), samples, held=runs),
                      hint="fewer --draws or --controller, or a shorter sim.duration")


def _derive(runs, duration):
    runs = runs.copy()
    for a in _AX:
        runs[f"{a}_effort_rms"] = np.sqrt(runs[f"{a}_control_energy"].astype(float) / duration)
    ok = ~runs["diverged"].astype(bool)
    for a in _AX:
        ok &= runs[f"{a}_settled"].astype(bool)
    runs["stable_settled"] = ok.astype(float)
    return runs


def _table(runs):
    rows = []
    for (ctrl, kind, plant), g in runs.groupby(["controller", "disturbance.kind", "plant"],
                                              sort=False):
        r = {"controller": ctrl, "disturbance": kind, "plant": plant, "runs": len(g),
             "stable_settled": float(g["stable_settled"].mean()),
             "diverged": float(g["diverged"].astype(float).mean())}
        fine = g[~g["diverged"].astype(bool)]
        for m, _, _ in _METRICS:
            for a in _AX:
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
_STYLE = {"pid": ("k", "-"), "pid-afc": ("C0", "-"), "pid-afc-il": ("C1", "--"),
          "pid-afc-fl": ("C2", ":"), "st-pid-afc": ("C3", "-."), "lqr-i": ("C4", "-"),
          "pid-dob": ("C5", "--"), "adrc": ("C6", "-")}


def _score(table, plant):
    """Per scheme: the mean over disturbances and axes of the error RMS and the effort."""
    t = table[table["plant"] == plant]
    out = {}
    for ctrl, g in t.groupby("controller", sort=False):
        out[ctrl] = {m: float(np.mean([g[f"{a}_{m}"].mean() for a in _AX]))
                     for m, _, _ in _METRICS}
        out[ctrl]["stable_settled"] = float(g["stable_settled"].mean())
    return out


def headline(res) -> str:
    """Which scheme wins what, in one paragraph with numbers."""
    s = _score(res.table, "nominal")
    best = lambda m: min(s, key=lambda c: s[c][m])  # noqa: E731
    e, ts, ef, ch = best("error_rms"), best("settling_time"), best("effort_rms"), best(
        "voltage_chatter_rms")
    refs = "".join(f"; {label} {math.degrees(s[c]['error_rms']):.3g}"  # the baselines compared
                   for c, label in (("pid", "PID"), ("pid-afc", "PID-AFC")) if c in s and c != e)
    txt = (f"Lowest error RMS after the step (mean over the disturbances and axes): {e} "
           f"({math.degrees(s[e]['error_rms']):.3g} deg{refs}). Fastest settling: {ts} "
           f"({s[ts]['settling_time']:.2f} s mean). Least effort: {ef} "
           f"({s[ef]['effort_rms']:.3g} V RMS). Least chatter: {ch}.")
    if res.draws:
        m = _score(res.table, "monte-carlo")
        rob = sorted(m, key=lambda c: -m[c]["stable_settled"])
        txt += (f" Over {res.draws} plants within +/-20 %: "
                + ", ".join(f"{c} stays stable and settles in {100 * m[c]['stable_settled']:.0f} %"
                            for c in rob) + " of the runs.")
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
            "PID-AFC over IN/J, at three sampling periods; error RMS from t = 5 s, mean over the "
            "axes and the sine, pulse and random disturbances; chatter the largest): "
            + " ".join(parts))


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


def _cmd(res, ctrl, kind):
    rig = f" --rig {res.rig}" if res.rig else ""
    seeds = f" --seeds {SEEDS}" if kind == "random" else ""
    return (f"`twinrotor simulate{rig} --controller {ctrl} --disturbance {kind}{seeds} --set "
            f"metrics.jerk_bandwidth=20 --set metrics.error_t0={ERROR_T0:g} --json`")


def _markdown(res):
    t = res.table
    L = [f"# Every scheme under the same tests{' on the rig (--rig ' + res.rig + ')' if res.rig else ''}",
         "", f"Provenance: {provenance_text(res.config)}.", ""]
    L.append(f"Written by `twinrotor compare{' --rig ' + res.rig if res.rig else ''} --draws "
             f"{res.draws}`: {t['controller'].nunique()} schemes, the disturbances "
             f"{', '.join(DISTURBANCES)} (random: mean over seeds 0-{SEEDS - 1}), the nominal plant "
             f"and {res.draws} Monte-Carlo plants with " + ", ".join(f"{f} +/-{100 * v:g} %"
                                                                     for f, v in SPREAD)
             + " (the controllers keep the nominal model). Each scheme with its default "
             "parameters. Angles in degrees at this edge.")
    L.append("")
    L.append("## Headline")
    L.append("")
    L.append(headline(res))
    L.append("")
    L.append("## Ranking (nominal plant)")
    L.append("")
    L.append("Mean over the four disturbances and both axes; rank 1 is best in each column.")
    L.append("")
    s = _score(t, "nominal")
    cols = [("error_rms", "error RMS (deg)", True), ("settling_time", "settling (s)", False),
            ("overshoot", "overshoot (%)", False), ("iae", "IAE (rad s)", False),
            ("effort_rms", "RMS voltage (V)", False), ("voltage_chatter_rms", "chatter (V)", False),
            ("jerk_rms", "jerk 20 Hz (rad/s^3)", False),
            ("saturation_fraction", "saturated (%)", False)]
    order = sorted(s, key=lambda c: s[c]["error_rms"])
    ranks = {m: {c: i + 1 for i, c in enumerate(sorted(s, key=lambda c: s[c][m]))} for m, _, _ in cols}
    L.append("| scheme | " + " | ".join(h for _, h, _ in cols) + " |")
    L.append("|---|" + "---|" * len(cols))
    for c in order:
        cells = []
        for m, _, deg in cols:
            v = s[c][m]
            v = math.degrees(v) if deg else (100 * v if m == "saturation_fraction" else v)
            cells.append(f"{v:.3g} ({ranks[m][c]})")
        L.append(f"| {c} | " + " | ".join(cells) + " |")
    L.append("")
    L.append("![pareto](figures/pareto.png)")
    L.append("")
    L.append("![steps](figures/steps.png)")
    L.append("")
    for plant in ("nominal", "monte-carlo"):
        tp = t[t["plant"] == plant]
        if not len(tp):
            continue
        L.append(f"## Per disturbance, {plant} plant" + (f" ({res.draws} draws)" if plant != "nominal" else ""))
        L.append("")
        L.append("Each cell: pitch / yaw, mean +/- sd over the runs (random seeds"
                 + (", plant draws" if plant != "nominal" else "") + "); diverged runs excluded "
                 "from the means and counted in the last column.")
        L.append("")
        head = ["scheme", "disturbance", "settling (s)", "overshoot (%)", "IAE (rad s)",
                "ITAE (rad s^2)", "error RMS (deg)", "RMS voltage (V)", "chatter (V)",
                "jerk (rad/s^3)", "saturated (%)", "stable and settled (%)"]
        L.append("| " + " | ".join(head) + " |")
        L.append("|" + "---|" * len(head))
        for _, r in tp.iterrows():
            cells = []
            for m, _, _ in _METRICS:
                f = (math.degrees if m == "error_rms" else
                     (lambda x: 100 * x) if m == "saturation_fraction" else (lambda x: x))
                cells.append(" / ".join(f"{f(r[f'{a}_{m}']):.3g} +/- {f(r[f'{a}_{m}_sd']):.2g}"
                                        if r[f'{a}_{m}_sd'] > 0 else f"{f(r[f'{a}_{m}']):.3g}"
                                        for a in _AX))
            L.append(f"| {r['controller']} | {r['disturbance']} | " + " | ".join(cells)
                     + f" | {100 * r['stable_settled']:.0f} |")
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
    L.append("Nominal rows: " + _cmd(res, "C", "D") + " with C the scheme and D the disturbance "
             "(`--seeds 5` for random). Monte-Carlo rows: `twinrotor sweep --controller C "
             "--disturbance D --draws N --spread J_p=0.2 --spread J_y=0.2 --spread m_h=0.2 "
             "--spread l_cm=0.2 --spread K_pp=0.2 --spread K_yy=0.2 --spread D_p=0.2 --spread "
             "D_y=0.2 --set metrics.jerk_bandwidth=20 --set metrics.error_t0=5`"
             + (f" `--rig {res.rig}`" if res.rig else "") + ". The whole report: `twinrotor "
             f"compare{' --rig ' + res.rig if res.rig else ''}`.")
    return L


def _pareto(res, path):
    from twinrotor.plots import config_label, plt, save_figure

    t = res.table[res.table["plant"] == "nominal"]
    kinds = [k for k in DISTURBANCES if k in set(t["disturbance"]) and k != "none"]
    fig, axes = plt.subplots(1, len(kinds), figsize=(4.2 * len(kinds), 4.2), squeeze=False)
    for ax, kind in zip(axes[0], kinds):
        g = t[t["disturbance"] == kind]
        pts = []
        for _, r in g.iterrows():
            e = math.degrees(np.mean([r[f"{a}_error_rms"] for a in _AX]))
            u = np.mean([r[f"{a}_effort_rms"] for a in _AX])
            color, _ = _STYLE.get(r["controller"], ("0.5", "-"))
            ax.plot(u, e, "o", color=color, ms=7)
            ax.annotate(r["controller"], (u, e), fontsize=7, xytext=(3, 3),
                        textcoords="offset points")
            pts.append((u, e))
        front = sorted(p for p in pts if not any(q[0] <= p[0] and q[1] <= p[1] and q != p
                                                 for q in pts))
        if front:
            ax.plot(*zip(*front), "k--", lw=0.8, label="Pareto front")
            ax.legend(fontsize=7)
        ax.set_yscale("log")
        ax.set_xlabel("effort: RMS voltage (V, mean of the axes)")
        ax.set_ylabel(f"error RMS, t >= {ERROR_T0:g} s (deg, mean of the axes, log)")
        ax.set_title(f"{kind} disturbance", fontsize=9)
        ax.grid(alpha=0.3, which="both")
    fig.suptitle("Error against effort under each disturbance, nominal plant (lower left is "
                 "better; the RMS voltage includes the trim that holds the pitch)\n"
                 f"{config_label(res.config)}; random: mean over seeds 0-{SEEDS - 1}", fontsize=10)
    return save_figure(fig, path)


def _steps(res, path):
    from twinrotor.closed_loop import simulate
    from twinrotor.plots import config_label, plt, save_figure

    schemes = list(dict.fromkeys(res.table["controller"]))
    fig, axes = plt.subplots(2, len(DISTURBANCES), figsize=(4.0 * len(DISTURBANCES), 6.4),
                             squeeze=False, sharex=True)
    for j, kind in enumerate(DISTURBANCES):
        for c in schemes:
            tr = simulate(c, res.config.with_overrides({"disturbance.kind": kind,
                                                        "sim.duration": 6.0}))
            color, ls = _STYLE.get(c, ("0.5", "-"))
            for i, (sig, ref) in enumerate((("theta", "ref_theta"), ("psi", "ref_psi"))):
                axes[i, j].plot(tr.t, np.degrees(tr[sig]), color=color, ls=ls, lw=1.1, label=c)
        for i, (ref, name) in enumerate((("ref_theta", "pitch"), ("ref_psi", "yaw"))):
            ax = axes[i, j]
            ax.plot(tr.t, np.degrees(tr[ref]), color="0.5", lw=0.8, ls=(0, (2, 2)))
            ax.set_ylabel(f"{name} angle (deg)")
            ax.grid(alpha=0.3)
            if i == 0:
                ax.set_title(f"{kind} disturbance, 0-6 s", fontsize=9)
        axes[1, j].set_xlabel("Time (s)")
    axes[0, -1].legend(fontsize=7, loc="lower right", ncol=2)
    kinds = {res.config.value("ref.kind_pitch"), res.config.value("ref.kind_yaw")}
    what = (f"The {math.degrees(res.config.value('sim.ref_pitch') - res.config.value('sim.theta0')):.3g}"
            " deg step" if kinds == {"step"} else "The " + "/".join(sorted(kinds)) + " reference")
    fig.suptitle(f"{what} of every scheme (dashed grey: the reference)\n"
                 + config_label(res.config), fontsize=10)
    return save_figure(fig, path)


def _dob_figure(res, path):
    from twinrotor.plots import plt, save_figure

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
