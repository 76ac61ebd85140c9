"""The report of ``twinrotor rig-study`` (:mod:`twinrotor.rig_study`): Markdown and figures."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from twinrotor import rig_study as rs
from twinrotor.outdir import write_text
from twinrotor.result import provenance_text

__all__ = ["write_report", "conclusion", "OUTPUT_FILES"]

#: The names the report writes in its directory (:class:`twinrotor.outdir.OutputDir`).
OUTPUT_FILES = ("report.md", "figures/*.png")

_AX = rs._AXES
_DIST = ("sine", "pulse", "random")


def _deg(v):
    return f"{math.degrees(v):.3g}"


def conclusion(res) -> str:
    """The study's conclusion in plain words, from its numbers."""
    rec, v = res.recommended, res.verdict
    afc = v[v["controller"] == "pid-afc"]
    n_ok, n = int(afc["beats_pid"].sum()), len(afc)
    if not rec["beats_pid"]:
        best = afc.sort_values("error_ratio").iloc[0]
        return (f"On the rig, PID-AFC beats PID (lower error RMS on both axes under every "
                f"disturbance, chatter at most {rs.CHATTER_FACTOR:g} x PID's) at none of the {n} "
                f"settings; the closest is the {best['est.kind']} estimator at "
                f"{best['est.bandwidth']:g} Hz with IN/J = {best['afc.inertia_scale']:g} (error "
                f"{100 * (1 - best['error_ratio']):.0f} % below PID's on average, worst case "
                f"{100 * (best['error_ratio_max'] - 1):+.0f} %, chatter up to "
                f"{best['chatter_ratio_max']:.1f} x).")
    s = res.summary
    err = {d: np.mean([1 - s[d][f"afc_error_rms_{a}"] / s[d][f"pid_error_rms_{a}"] for a in _AX])
           for d in s}
    ch = max(s[d][f"afc_voltage_chatter_rms_{a}"] / s[d][f"pid_voltage_chatter_rms_{a}"]
             for d in s for a in _AX)
    good = afc[afc["beats_pid"]]
    kinds = sorted(set(good["est.kind"]))
    bw = good["est.bandwidth"]
    diff = v[(v["controller"] == "pid-afc") & (v["est.kind"] == "difference")]
    span = lambda a, unit="": (f"at {a.min():g}{unit}" if a.min() == a.max()  # noqa: E731
                               else f"from {a.min():g} to {a.max():g}{unit}")
    text = (f"On the rig, PID-AFC beats PID (lower error RMS from t = {rs.ERROR_T0:g} s on both "
            f"axes under every disturbance, voltage chatter at most {rs.CHATTER_FACTOR:g} x PID's) "
            f"in {n_ok} of {n} settings, all with a filtered estimator ({', '.join(kinds)}) "
            f"{span(bw, ' Hz')} and IN/J {span(good['afc.inertia_scale'])}. "
            f"The recommended setting, the {rec['est.kind']} "
            f"estimator at {rec['est.bandwidth']:g} Hz with IN/J = {rec['afc.inertia_scale']:g} "
            f"(what `--rig quanser` uses), lowers the error RMS by "
            + ", ".join(f"{100 * err[d]:.0f} % ({d})" for d in _DIST if d in err)
            + f" on average over the axes, with at most {ch:.1f} x PID's chatter.")
    if len(diff):
        text += (f" With plain backward differences of the encoder angles the AFC never qualifies "
                 f"(chatter up to {diff['chatter_ratio_max'].max():.0f} x PID's).")
    return text


def write_report(res, out) -> Path:
    """Write ``out/report.md`` and its figures for the study ``res``; returns the report's path."""
    out = Path(out)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    _map_figure(res, out / "figures" / "feasibility.png")
    _schemes_figure(res, out / "figures" / "schemes.png")
    path = out / "report.md"
    write_text(path, "\n".join(_markdown(res, res.quick)) + "\n")
    return path


def _markdown(res, quick):
    rec, v = res.recommended, res.verdict
    L = ["# The AFC on the rig: feasibility map", ""]
    if res.config is not None:
        L += [f"Provenance: {provenance_text(res.config)}.", ""]
    L.append(f"Written by `twinrotor rig-study{' --quick' if quick else ''}` with `--rig quanser` "
             "(encoders 4096 / 8192 counts/rev, rotor lag 0.05 s, pitch stops at +/-40.5 deg, a "
             "start resting on the lower stop, T' from the controller's model of the thrust, the "
             "PID's derivative from the estimated rate, anti-windup on). Errors in degrees at this "
             "edge, voltages in V.")
    L.append("")
    L.append("## Conclusion")
    L.append("")
    L.append(conclusion(res))
    L.append("")
    L.append(f"**The criterion.** AFC beats PID at a setting when, under each of the sine, pulse "
             f"and random disturbances (random: the mean over {len(_seeds(quick))} seeds) and on "
             f"both axes, its error RMS over t >= {rs.ERROR_T0:g} s is below PID's with the same "
             f"estimator, its voltage chatter (RMS of the sample-to-sample voltage change) is at "
             f"most {rs.CHATTER_FACTOR:g} x PID's, and it does not diverge.")
    L.append("")
    L.append("![feasibility](figures/feasibility.png)")
    L.append("")
    L.append("## The recommended setting beside PID")
    L.append("")
    L.append(f"Estimator `{rec['est.kind']}` at {rec['est.bandwidth']:g} Hz, PID-AFC with IN/J = "
             f"{rec['afc.inertia_scale']:g}; PID with the same estimator. `twinrotor simulate "
             f"--rig quanser --controller C --disturbance D --set metrics.error_t0={rs.ERROR_T0:g} "
             f"--json` gives these runs (random: with `--seeds {len(_seeds(quick))}`, the mean over "
             "the seeds).")
    L.append("")
    L.append("Each cell: PID / PID-AFC.")
    L.append("")
    L.append("| disturbance | axis | error RMS (deg) | settling time (s) | voltage chatter (V) | "
             "saturated (% of samples) |")
    L.append("|---|---|---|---|---|---|")
    for d, s in res.summary.items():
        for a in _AX:
            L.append(f"| {d} | {a} | {_deg(s[f'pid_error_rms_{a}'])} / "
                     f"{_deg(s[f'afc_error_rms_{a}'])} | {s[f'pid_settling_time_{a}']:.3g} / "
                     f"{s[f'afc_settling_time_{a}']:.3g} | "
                     f"{s[f'pid_voltage_chatter_rms_{a}']:.3g} / "
                     f"{s[f'afc_voltage_chatter_rms_{a}']:.3g} | "
                     f"{100 * s[f'pid_saturation_fraction_{a}']:.1f} / "
                     f"{100 * s[f'afc_saturation_fraction_{a}']:.1f} |")
    L.append("")
    L.append("Saturation is reported, not part of the criterion: where PID-AFC saturates more "
             "often than PID, its smaller error comes with voltage at the limits (a run that "
             "saturates in more than 5 % of its samples carries a warning).")
    L.append("")
    L.append("## PID-AFC: error and chatter against PID over the estimator and IN/J")
    L.append("")
    L.append("Each cell: the error RMS ratio AFC / PID (geometric mean over the axes and "
             "disturbances) / the largest chatter ratio; **bold** where AFC beats PID. The last "
             "column is the linear stability range of IN/J of the PID-AFC loop with that "
             "estimator and the rotor lag (`twinrotor margins --rig quanser --controller pid-afc "
             "--set est.kind=K --set est.bandwidth=B`).")
    L.append("")
    afc = v[v["controller"] == "pid-afc"]
    rhos = sorted(afc["afc.inertia_scale"].unique())
    L.append("| estimator | bandwidth (Hz) | " + " | ".join(f"IN/J = {r:g}" for r in rhos)
             + " | linear stable IN/J |")
    L.append("|---|---|" + "---|" * (len(rhos) + 1))
    for (kind, bw), g in afc.groupby(["est.kind", "est.bandwidth"], sort=False):
        cells = []
        for r in rhos:
            row = g[g["afc.inertia_scale"] == r].iloc[0]
            txt = f"{row['error_ratio']:.2f} / {row['chatter_ratio_max']:.2g}"
            cells.append(f"**{txt}**" if row["beats_pid"] else txt)
        rg = res.ranges[(res.ranges["est.kind"] == kind) & (res.ranges["est.bandwidth"] == bw)]
        rng = "-"
        if len(rg):
            lo, hi = rg.iloc[0]["low"], rg.iloc[0]["high"]
            rng = "none" if lo is None or (isinstance(lo, float) and math.isnan(lo)) else (
                f"[{lo:.3g}, {'5 (the scan end)' if hi is None or not np.isfinite(hi) else f'{hi:.3g}'}]")
        bw_txt = "-" if kind == "difference" else f"{bw:g}"
        L.append(f"| {kind} | {bw_txt} | " + " | ".join(cells) + f" | {rng} |")
    L.append("")
    L.append("## The other AFC schemes")
    L.append("")
    L.append(f"At the recommended estimator kind (`{rec['est.kind']}`), over its bandwidth: the "
             "best IN/J of each scheme (PID-AFC-FL: its fuzzy IN), error ratio / chatter ratio, "
             "**bold** where it beats PID.")
    L.append("")
    bws = sorted(v[v["est.kind"] == rec["est.kind"]]["est.bandwidth"].unique())
    L.append("| scheme | " + " | ".join(f"{b:g} Hz" for b in bws) + " |")
    L.append("|---|" + "---|" * len(bws))
    for ctrl in ("pid-afc", "pid-afc-il", "pid-afc-fl", "st-pid-afc"):
        cells = []
        for b in bws:
            g = v[(v["controller"] == ctrl) & (v["est.kind"] == rec["est.kind"])
                  & (v["est.bandwidth"] == b)]
            if not len(g):
                cells.append("-")
                continue
            ok = g[g["beats_pid"]]
            row = (ok if len(ok) else g).sort_values("error_ratio").iloc[0]
            rho = "" if math.isnan(row["afc.inertia_scale"]) else f" at {row['afc.inertia_scale']:g}"
            txt = f"{row['error_ratio']:.2f} / {row['chatter_ratio_max']:.2g}{rho}"
            cells.append(f"**{txt}**" if row["beats_pid"] else txt)
        L.append(f"| {ctrl} | " + " | ".join(cells) + " |")
    L.append("")
    L.append("![schemes](figures/schemes.png)")
    L.append("")
    L.append("## How to rerun")
    L.append("")
    L.append("`twinrotor rig-study` (this report; `--quick` for a coarse grid) and, for one run, "
             "`twinrotor simulate --rig quanser --controller pid-afc --disturbance random --json "
             "--set est.kind=quanser --set est.bandwidth=20 --set afc.inertia_scale=1`.")
    return L


def _seeds(quick):
    return rs._grids(quick)[2]


def _map_figure(res, path):
    from twinrotor.plots import plt, save_figure

    runs = res.runs
    kinds = [k for k in rs._KINDS if k in set(runs["est.kind"])]
    fig, axes = plt.subplots(len(kinds), len(_DIST), figsize=(4.3 * len(_DIST), 3.6 * len(kinds)),
                             squeeze=False, layout="constrained")
    pid = runs[runs["controller"] == "pid"].set_index(["est.kind", "est.bandwidth",
                                                       "disturbance.kind"])
    afc = runs[runs["controller"] == "pid-afc"]
    verdict = res.verdict[res.verdict["controller"] == "pid-afc"]
    im = None
    for i, kind in enumerate(kinds):
        for j, dist in enumerate(_DIST):
            ax = axes[i, j]
            g = afc[(afc["est.kind"] == kind) & (afc["disturbance.kind"] == dist)]
            bws = sorted(g["est.bandwidth"].unique())
            rhos = sorted(g["afc.inertia_scale"].unique())
            Z = np.full((len(rhos), len(bws)), np.nan)
            for _, r in g.iterrows():
                p = pid.loc[(kind, r["est.bandwidth"], dist)]
                e = [r[f"{a}_error_rms"] / p[f"{a}_error_rms"] for a in _AX]
                c = [r[f"{a}_voltage_chatter_rms"] / p[f"{a}_voltage_chatter_rms"] for a in _AX]
                yi, xi = rhos.index(r["afc.inertia_scale"]), bws.index(r["est.bandwidth"])
                Z[yi, xi] = np.exp(np.mean(np.log(np.clip(e, 1e-6, 1e6))))
                if r["diverged"] > 0:
                    ax.text(xi, yi, "div", ha="center", va="center", fontsize=7, color="k")
                elif max(c) > rs.CHATTER_FACTOR:
                    ax.text(xi, yi, "x", ha="center", va="center", fontsize=10, color="k")
            im = ax.imshow(np.log10(Z), cmap="RdYlGn_r", vmin=-1, vmax=1, origin="lower",
                           aspect="auto")
            ok = verdict[(verdict["est.kind"] == kind) & verdict["beats_pid"]]
            for _, r in ok.iterrows():
                if r["est.bandwidth"] in bws and r["afc.inertia_scale"] in rhos:
                    xi, yi = bws.index(r["est.bandwidth"]), rhos.index(r["afc.inertia_scale"])
                    ax.add_patch(plt.Rectangle((xi - 0.5, yi - 0.5), 1, 1, fill=False, lw=2.0,
                                               ec="k"))
            ax.set_xticks(range(len(bws)), [f"{b:g}" for b in bws])
            ax.set_yticks(range(len(rhos)), [f"{r:g}" for r in rhos])
            ax.set_xlabel(f"{kind} estimator bandwidth (Hz)")
            ax.set_ylabel("IN / J (-)")
            ax.set_title(f"{dist} disturbance", fontsize=9)
    cb = fig.colorbar(im, ax=axes, shrink=0.7)
    cb.set_label("error RMS, PID-AFC / PID (log10; < 0: AFC better)")
    fig.suptitle(f"PID-AFC against PID on the rig (error RMS over t >= {rs.ERROR_T0:g} s, both "
                 f"axes); x: chatter > {rs.CHATTER_FACTOR:g} x PID's, div: diverged; framed: AFC "
                 "beats PID under every disturbance", fontsize=9)
    return save_figure(fig, path)


def _schemes_figure(res, path):
    from twinrotor.plots import plt, save_figure

    v = res.verdict
    rec = res.recommended
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    styles = {"pid-afc": "-o", "pid-afc-il": "--s", "pid-afc-fl": ":^", "st-pid-afc": "-.D"}
    for ctrl, st in styles.items():
        g = v[(v["controller"] == ctrl) & (v["est.kind"] == rec["est.kind"])]
        best = g.groupby("est.bandwidth").apply(
            lambda h: h.sort_values("error_ratio").iloc[0], include_groups=False).reset_index()
        axes[0].plot(best["est.bandwidth"], best["error_ratio"], st, label=ctrl.upper())
        axes[1].plot(best["est.bandwidth"], best["chatter_ratio_max"], st, label=ctrl.upper())
    for ax in axes:
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(f"{rec['est.kind']} estimator bandwidth (Hz)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    axes[0].axhline(1.0, color="k", lw=0.8)
    axes[1].axhline(rs.CHATTER_FACTOR, color="k", lw=0.8, ls="--")
    axes[0].set_ylabel("error RMS, scheme / PID (-; geometric mean)")
    axes[1].set_ylabel("voltage chatter, scheme / PID (-; largest)")
    axes[0].set_title("below 1: better than PID", fontsize=9)
    axes[1].set_title(f"dashed: the {rs.CHATTER_FACTOR:g} x limit", fontsize=9)
    fig.suptitle("The AFC schemes on the rig at their best IN/J, against PID with the same "
                 "estimator")
    return save_figure(fig, path)
