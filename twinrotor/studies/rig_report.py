"""The report of ``twinrotor rig-study`` (:mod:`twinrotor.studies.rig_study`): Markdown and figures."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from twinrotor.studies import rig_study as rs
from twinrotor.outdir import write_text
from twinrotor.result import provenance_text

__all__ = ["write_report", "conclusion", "schemes_data", "OUTPUT_FILES"]

#: The names the report writes in its directory (:class:`twinrotor.outdir.OutputDir`).
OUTPUT_FILES = ("report.md", "figures/*.png")

_AX = rs._AXES
_DIST = ("sine", "pulse", "random")


def _deg(v):
    return f"{math.degrees(v):.3g}"


def _setting(kind, bw, rho):
    bw_txt = "" if kind == "difference" else f" at {bw:g} Hz"
    return f"the {kind} estimator{bw_txt} with IN/J = {rho:g}"


def conclusion(res) -> str:
    """The study's conclusion in plain words, from its numbers."""
    rec, v = res.recommended, res.verdict
    afc = v[v["controller"] == "pid-afc"]
    n_ok, n_beat, n = int(afc["qualifies"].sum()), int(afc["beats_pid"].sum()), len(afc)
    cap = f"{100 * rs.SATURATION_CAP:g} %"
    crit = (f"lower error RMS from t = {rs.ERROR_T0:g} s on both axes under every disturbance, "
            f"voltage chatter at most {rs.CHATTER_FACTOR:g} x PID's")
    text = (f"On the rig (true rotor lag {_lag_ms(res)} ms), PID-AFC beats PID ({crit}) in "
            f"{n_beat} of {n} settings; {n_ok} of them also keep the voltage off its limits in all "
            f"but {cap} of the samples on both axes, the cap a recommended setting must meet. ")
    if rec["qualifies"]:
        where = _setting(rec["est.kind"], rec["est.bandwidth"], rec["afc.inertia_scale"])
        text += (f"The recommended setting, {where}, "
                 f"has an error ratio to PID of {rec['error_ratio']:.2f} (geometric mean) and "
                 f"saturates at most {100 * rec['saturation_max']:.1f} % of the time.")
    else:
        text += (f"No setting is recommended: the closest, "
                 f"{_setting(rec['est.kind'], rec['est.bandwidth'], rec['afc.inertia_scale'])}, "
                 f"{'beats PID' if rec['beats_pid'] else 'does not beat PID'} with an error "
                 f"ratio of {rec['error_ratio']:.2f} but saturates "
                 f"{100 * rec['saturation_max']:.1f} % of the time.")
    st = res.setting
    if st is not None:
        row = afc[(afc["est.kind"] == st["est.kind"])
                  & (afc["est.bandwidth"] == st["est.bandwidth"])
                  & (afc["afc.inertia_scale"] == st["afc.inertia_scale"])]
        if len(row):
            row = row.iloc[0]
            text += (f" The setting `--rig quanser` uses, "
                     f"{_setting(st['est.kind'], st['est.bandwidth'], st['afc.inertia_scale'])}, "
                     f"{'qualifies' if row['qualifies'] else 'does not qualify'} (error ratio "
                     f"{row['error_ratio']:.2f}, chatter up to {row['chatter_ratio_max']:.2g} x "
                     f"PID's, saturated up to {100 * row['saturation_max']:.1f} % of the time).")
    if res.lags is not None and len(res.lags):
        t = res.lags[res.lags["chatter_factor"] == rs.CHATTER_FACTOR]
        text += (" The verdict depends on the true rotor lag and on the chatter threshold "
                 "(the table below): at the 2 x threshold "
                 + ", ".join(f"{int(r['n_qualify'])} of {int(r['n'])} settings qualify at "
                             f"{1e3 * r['lag']:g} ms" for _, r in t.iterrows()) + ".")
    diff = v[(v["controller"] == "pid-afc") & (v["est.kind"] == "difference")]
    if len(diff):
        text += (f" With plain backward differences of the encoder angles the AFC never qualifies "
                 f"(chatter up to {diff['chatter_ratio_max'].max():.0f} x PID's).")
    return text


def _lag_ms(res):
    if res.config is None:
        return "50"
    return f"{1e3 * res.config.value('actuator.tau_pitch'):g}"


def write_report(res, out) -> Path:
    """Write ``out/report.md`` and its figures for the study ``res``; returns the report's path."""
    out = Path(out)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    _map_figure(res, out / "figures" / "feasibility.png")
    _schemes_figure(res, out / "figures" / "schemes.png")
    path = out / "report.md"
    write_text(path, "\n".join(_markdown(res, res.quick)) + "\n")
    return path


def _delay_text(res):
    """The study's I/O delay (``sim.io_delay``, the rig's assumption), in words."""
    from twinrotor.params import Config

    cfg = res.config if res.config is not None else Config.rig("quanser")
    d, dt = int(cfg.value("sim.io_delay")), cfg.value("sim.dt")
    if d == 0:
        return "no I/O delay"
    return (f"an I/O delay of {d} sample{'s' if d > 1 else ''} ({d * dt * 1e3:g} ms: the command "
            f"reaches the amplifier {d} sample{'s' if d > 1 else ''} after the encoders' reading)")


def _markdown(res, quick):
    rec, v = res.recommended, res.verdict
    cap = f"{100 * rs.SATURATION_CAP:g} %"
    L = ["# The AFC on the rig: feasibility map", ""]
    if res.config is not None:
        L += [f"Provenance: {provenance_text(res.config)}.", ""]
    L.append(f"Written by `twinrotor rig-study{' --quick' if quick else ''}` with `--rig quanser` "
             f"(encoders 4096 / 8192 counts/rev, true rotor lag {_lag_ms(res)} ms and the "
             "controller's model of it `afc.lag_model_*` following it, pitch stops at "
             "+/-40.5 deg, a start resting on the lower stop, T' from the controller's model of "
             "the thrust, the PID's derivative from the estimated rate, anti-windup on, "
             f"{_delay_text(res)}). Errors in degrees at this edge, voltages in V.")
    L.append("")
    L.append("## Conclusion")
    L.append("")
    L.append(conclusion(res))
    L.append("")
    L.append(f"**The criterion.** AFC beats PID at a setting when, under each of the sine, pulse "
             f"and random disturbances (random: the mean over {len(_seeds(quick))} seeds) and on "
             f"both axes, its error RMS over t >= {rs.ERROR_T0:g} s is below PID's with the same "
             f"estimator, its voltage chatter (RMS of the sample-to-sample voltage change) is at "
             f"most {rs.CHATTER_FACTOR:g} x PID's, and it does not diverge. A setting is "
             f"**recommended** only if it also saturates (voltage at its limit) in at most {cap} "
             f"of the samples on either axis under every disturbance (the threshold of the "
             f"saturation warning, `twinrotor.result.SATURATION_FRACTION`); a smaller error "
             f"bought with bang-bang voltage is not recommended.")
    L.append("")
    L.append("**Causality.** Every AFC run here uses `afc.delay = 1`: the torque and "
             "acceleration of the previous sample, what a real controller has. `afc.delay = 0` "
             "(this sample's acceleration, an algebraic loop) is a non-causal bound and is not "
             "part of the study.")
    L.append("")
    L.append("![feasibility](figures/feasibility.png)")
    L.append("")
    L += _lag_section(res)
    st = res.setting or rec
    L.append("## The `--rig quanser` setting beside PID")
    L.append("")
    L.append(f"Estimator `{st['est.kind']}` at {st['est.bandwidth']:g} Hz, PID-AFC with IN/J = "
             f"{st['afc.inertia_scale']:g}; PID with the same estimator. `twinrotor simulate "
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
    sat = max(s[f"afc_saturation_fraction_{a}"] for s in res.summary.values() for a in _AX)
    L.append(f"PID-AFC here saturates in up to {100 * sat:.1f} % of the samples "
             + (f"(above the {cap} cap: not a recommended setting)." if sat > rs.SATURATION_CAP
                else f"(within the {cap} cap)."))
    L.append("")
    L += _map_section(res)
    L += _lc_section(res)
    L += _rls_section(res)
    L.append("## The other AFC schemes")
    L.append("")
    L.append(f"With the `{_schemes_kind(res)}` estimator, over its bandwidth: per scheme the IN/J "
             "where it beats PID with the lowest error (else the lowest error; PID-AFC-FL: its "
             "fuzzy IN), error ratio / chatter ratio at that IN/J, **bold** where it beats PID. "
             "The figure plots exactly these cells.")
    L.append("")
    data = schemes_data(res)
    bws = sorted({b for rows in data.values() for b in rows["est.bandwidth"]})
    L.append("| scheme | " + " | ".join(f"{b:g} Hz" for b in bws) + " |")
    L.append("|---|" + "---|" * len(bws))
    for ctrl, rows in data.items():
        cells = []
        for b in bws:
            if b not in rows["est.bandwidth"]:
                cells.append("-")
                continue
            i = rows["est.bandwidth"].index(b)
            rho = rows["afc.inertia_scale"][i]
            rho = "" if math.isnan(rho) else f" at {rho:g}"
            txt = f"{rows['error_ratio'][i]:.2f} / {rows['chatter_ratio_max'][i]:.2g}{rho}"
            cells.append(f"**{txt}**" if rows["beats_pid"][i] else txt)
        L.append(f"| {ctrl} | " + " | ".join(cells) + " |")
    L.append("")
    L.append("![schemes](figures/schemes.png)")
    L.append("")
    L.append("## How to rerun")
    L.append("")
    L.append("`twinrotor rig-study` (this report; `--quick` for a coarse grid) and, for one run, "
             "`twinrotor simulate --rig quanser --controller pid-afc --disturbance random --json "
             "--set est.kind=quanser --set est.bandwidth=20 --set afc.inertia_scale=1` (another "
             "true rotor lag with the controller's model of it held, as the lag table does: "
             "`--set actuator.tau_pitch=0.1 --set actuator.tau_yaw=0.1 --set "
             "afc.lag_model_pitch=0.05 --set afc.lag_model_yaw=0.05`).")
    return L


def _lag_section(res):
    t = res.lags
    if t is None or not len(t):
        return []
    cap = f"{100 * rs.SATURATION_CAP:g} %"
    L = ["## The verdict over the true rotor lag and the chatter threshold", ""]
    L.append("The true rotor lag (`actuator.tau_pitch` = `actuator.tau_yaw`) is not known on a "
             "real rig (`twinrotor.model.hardware`); the controller's model of it "
             f"(`afc.lag_model_*`) is held at the configuration's {_lag_ms(res)} ms while the true "
             "one varies. PID-AFC over "
             "the same estimator and IN/J grid. Each cell: settings that qualify (beat PID and "
             f"saturate at most {cap}) / that beat PID / all; then the recommended setting "
             "(\"none\": none qualifies; the closest is named with its worst saturation).")
    L.append("")
    fs = sorted(t["chatter_factor"].unique())
    L.append("| true rotor lag (ms) | linearly unstable cells | "
             + " | ".join(f"chatter <= {f:g} x PID's" for f in fs) + " |")
    L.append("|---|---|" + "---|" * len(fs))
    for lag, g in t.groupby("lag", sort=True):
        cells = []
        for f in fs:
            r = g[g["chatter_factor"] == f].iloc[0]
            where = _setting(r["rec_est.kind"], r["rec_est.bandwidth"], r["rec_afc.inertia_scale"])
            if r["rec_qualifies"]:
                rec = f"recommended: {where}"
            else:
                why = ("beats PID, saturated" if r["rec_beats_pid"]
                       else "does not beat PID; saturated")
                rec = f"none (closest: {where}, {why} {100 * r['rec_saturation_max']:.0f} %)"
            cells.append(f"{int(r['n_qualify'])} / {int(r['n_beats'])} / {int(r['n'])}; {rec}")
        nu = g.iloc[0].get("n_unstable", math.nan)
        nu = "-" if nu is None or (isinstance(nu, float) and math.isnan(nu)) else f"{int(nu)}"
        L.append(f"| {1e3 * lag:g} | {nu} | " + " | ".join(cells) + " |")
    L.append("")
    L.append(f"At the {rs.CHATTER_FACTOR:g} x threshold, the setting named per lag against PID "
             "with the same estimator: error RMS (deg) PID / PID-AFC, and PID-AFC's "
             "saturation (% of samples), pitch, yaw.")
    L.append("")
    L.append("| true rotor lag (ms) | setting | " + " | ".join(f"{d}" for d in _DIST) + " |")
    L.append("|---|---|" + "---|" * len(_DIST))
    for _, r in t[t["chatter_factor"] == rs.CHATTER_FACTOR].iterrows():
        cells = []
        for d in _DIST:
            x = r.get(f"{d}_pid_error_rms_pitch", math.nan)
            if x is None or (isinstance(x, float) and math.isnan(x)):
                cells.append("-")
                continue
            e = "; ".join(f"{_deg(r[f'{d}_pid_error_rms_{a}'])} / "
                          f"{_deg(r[f'{d}_afc_error_rms_{a}'])}"
                          for a in _AX)
            sat = ", ".join(f"{100 * r[f'{d}_afc_saturation_fraction_{a}']:.1f}" for a in _AX)
            cells.append(f"{e} (sat. {sat} %)")
        tag = "recommended" if r["rec_qualifies"] else "closest, not recommended"
        where = _setting(r["rec_est.kind"], r["rec_est.bandwidth"], r["rec_afc.inertia_scale"])
        L.append(f"| {1e3 * r['lag']:g} | {where} ({tag}) | " + " | ".join(cells) + " |")
    L.append("")
    return L


def _lc(res, kind, bw, rho):
    lc = res.limit_cycles
    if lc is None or not len(lc):
        return None
    lag = float(res.config.value("actuator.tau_pitch")) if res.config is not None else 0.05
    g = lc[(lc["lag"] == lag) & (lc["est.kind"] == kind) & (lc["est.bandwidth"] == bw)
           & (lc["afc.inertia_scale"] == rho)]
    return g.iloc[0] if len(g) else None


def _lc_text(row):
    a = max(_AX, key=lambda ax: row[f"{ax}_amplitude"])
    return f"LC {row[f'{a}_amplitude']:.0f} V at {row[f'{a}_frequency']:.2g} Hz ({a})"


def _map_section(res):
    v = res.verdict
    L = ["## PID-AFC: error and chatter against PID over the estimator and IN/J", ""]
    L.append("Each cell: the error RMS ratio AFC / PID (geometric mean over the axes and "
             "disturbances) / the largest chatter ratio / the largest saturation (% of samples); "
             "**bold** where AFC beats PID, (R) where it also stays within the saturation cap. "
             "LC: a cell outside the linear stability range is a limit cycle, with its voltage "
             f"amplitude (V peak to peak over the last {rs.LC_WINDOW:g} s of a logged run under "
             "the sine disturbance) and frequency (the dominant FFT peak of that voltage), the "
             "axis of the larger amplitude. The last column is the linear stability range of "
             "IN/J of the PID-AFC loop with that estimator and the rotor lag (`twinrotor margins "
             "--rig quanser --controller pid-afc --set est.kind=K --set est.bandwidth=B`).")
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
            txt = (f"{row['error_ratio']:.2f} / {row['chatter_ratio_max']:.2g} / "
                   f"{100 * row['saturation_max']:.0f} %")
            txt = f"**{txt}**" if row["beats_pid"] else txt
            if row["qualifies"]:
                txt += " (R)"
            lc = _lc(res, kind, bw, r)
            if lc is not None:
                txt += f"; {_lc_text(lc)}"
            cells.append(txt)
        rg = res.ranges[(res.ranges["est.kind"] == kind) & (res.ranges["est.bandwidth"] == bw)]
        rng = "-"
        if len(rg):
            lo, hi = rg.iloc[0]["low"], rg.iloc[0]["high"]
            rng = "none" if lo is None or (isinstance(lo, float) and math.isnan(lo)) else (
                f"[{lo:.3g}, {'5 (the scan end)' if hi is None or not np.isfinite(hi) else f'{hi:.3g}'}]")
        bw_txt = "-" if kind == "difference" else f"{bw:g}"
        L.append(f"| {kind} | {bw_txt} | " + " | ".join(cells) + f" | {rng} |")
    L.append("")
    return L


def _lc_section(res):
    lc = res.limit_cycles
    if lc is None:
        return []
    L = ["## The limit cycles", ""]
    if not len(lc):
        return L + ["No PID-AFC cell of the grid is outside its linear stability range.", ""]
    L.append(f"Every PID-AFC cell outside its linear stability range, at each true rotor lag, "
             f"run again with the log under the sine disturbance: the voltage's amplitude (V "
             f"peak to peak) and frequency (Hz, the dominant peak of its FFT) over the last "
             f"{rs.LC_WINDOW:g} s, per axis, and the share of the run's samples at the voltage "
             "limit. These cells oscillate, bounded by the amplifier's saturation; they are not "
             "a smaller or larger error, they are not a working controller. A frequency of "
             f"{2 / rs.LC_WINDOW:g} Hz or less (two periods in the window) is not resolved: "
             "a slow drift rather than a measured cycle.")
    L.append("")
    L.append("| true rotor lag (ms) | estimator | bandwidth (Hz) | IN/J | pitch: V p-p, Hz, "
             "saturated % | yaw: V p-p, Hz, saturated % |")
    L.append("|---|---|---|---|---|---|")
    order = ["lag", "est.kind", "est.bandwidth", "afc.inertia_scale"]
    for _, r in lc.sort_values(order).iterrows():
        ax = " | ".join(f"{r[f'{a}_amplitude']:.3g}, {r[f'{a}_frequency']:.3g}, "
                        f"{100 * r[f'{a}_saturation_fraction']:.0f}" for a in _AX)
        bw = "-" if r["est.kind"] == "difference" else f"{r['est.bandwidth']:g}"
        L.append(f"| {1e3 * r['lag']:g} | {r['est.kind']} | {bw} | {r['afc.inertia_scale']:g} | {ax} |")
    L.append("")
    return L


def _rls_section(res):
    if not res.rls:
        return []
    st = res.setting or res.recommended
    L = ["## PID-AFC-RLS on the rig", ""]
    L.append(f"PID-AFC-RLS (IN from a least-squares regression of the torque on the filtered "
             f"motion, `twinrotor.controllers.rls`), with "
             f"{_setting(st['est.kind'], st['est.bandwidth'], st['afc.inertia_scale'])} "
             "as its initial IN, one run per disturbance (random: seed 0): error RMS, voltage "
             "chatter, saturation, and its final inertia estimates (the logged `J_est_theta`, "
             "`J_est_psi` at the last sample, with their standard deviations `J_std_*`) against "
             "the true effective inertia at the final pitch; the IN it applies is that estimate "
             "clamped to [`rls.in_min`, `rls.in_max`] times the model's effective inertia. "
             "Reported whatever it does; not part of the verdict.")
    L.append("")
    L.append("| axis | disturbance | error RMS (deg) | voltage chatter (V) | saturated (%) | "
             "J_est (kg m^2) | std (kg m^2) | true J (kg m^2) | J_est / J |")
    L.append("|---|---|---|---|---|---|---|---|---|")
    for d, r in res.rls.items():
        for a in _AX:
            div = " (diverged)" if r["diverged"] else ""
            L.append(f"| {a} | {d}{div} | {_deg(r[f'{a}_error_rms'])} | "
                     f"{r[f'{a}_voltage_chatter_rms']:.3g} | "
                     f"{100 * r[f'{a}_saturation_fraction']:.1f} | {r[f'{a}_J_est']:.4g} | "
                     f"{r.get(f'{a}_J_std', math.nan):.2g} | {r[f'{a}_J_true']:.4g} | "
                     f"{r[f'{a}_J_est'] / r[f'{a}_J_true']:.2f} |")
    L.append("")
    return L


def _schemes_kind(res):
    return (res.setting or res.recommended)["est.kind"]


def schemes_data(res) -> dict:
    """The cells of the report's "other AFC schemes" table, which :func:`_schemes_figure` plots:
    ``{scheme: {"est.bandwidth": [...], "afc.inertia_scale": [...], "error_ratio": [...],
    "chatter_ratio_max": [...], "beats_pid": [...]}}`` for the estimator kind of the setting, per
    bandwidth the IN/J where the scheme beats PID with the lowest error ratio, else the lowest
    error ratio."""
    v = res.verdict
    kind = _schemes_kind(res)
    out = {}
    for ctrl in ("pid-afc", "pid-afc-il", "pid-afc-fl", "st-pid-afc"):
        rows = {k: [] for k in ("est.bandwidth", "afc.inertia_scale", "error_ratio",
                                "chatter_ratio_max", "beats_pid")}
        g = v[(v["controller"] == ctrl) & (v["est.kind"] == kind)]
        for b in sorted(g["est.bandwidth"].unique()):
            h = g[g["est.bandwidth"] == b]
            ok = h[h["beats_pid"]]
            row = (ok if len(ok) else h).sort_values("error_ratio").iloc[0]
            rows["est.bandwidth"].append(float(b))
            rows["afc.inertia_scale"].append(float(row["afc.inertia_scale"]))
            rows["error_ratio"].append(float(row["error_ratio"]))
            rows["chatter_ratio_max"].append(float(row["chatter_ratio_max"]))
            rows["beats_pid"].append(bool(row["beats_pid"]))
        if rows["est.bandwidth"]:
            out[ctrl] = rows
    return out


def _seeds(quick):
    return rs._grids(quick)[2]


def _map_figure(res, path):
    from twinrotor.viz.plots import plt, save_figure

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
                elif _lc(res, kind, r["est.bandwidth"], r["afc.inertia_scale"]) is not None:
                    ax.text(xi, yi, "LC", ha="center", va="center", fontsize=7, color="k")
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
                 f"axes); x: chatter > {rs.CHATTER_FACTOR:g} x PID's, LC: limit cycle, div: diverged; "
                 "framed: AFC beats PID under every disturbance", fontsize=9)
    return save_figure(fig, path)


def _schemes_figure(res, path):
    """Plot :func:`schemes_data` (the table's cells); returns ``{scheme: (bandwidths, error
    ratios, chatter ratios)}`` read back from the drawn lines."""
    from twinrotor.viz.plots import plt, save_figure

    data = schemes_data(res)
    kind = _schemes_kind(res)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    styles = {"pid-afc": "-o", "pid-afc-il": "--s", "pid-afc-fl": ":^", "st-pid-afc": "-.D"}
    drawn = {}
    for ctrl, rows in data.items():
        st = styles.get(ctrl, "-")
        le, = axes[0].plot(rows["est.bandwidth"], rows["error_ratio"], st, label=ctrl.upper())
        lc, = axes[1].plot(rows["est.bandwidth"], rows["chatter_ratio_max"], st,
                           label=ctrl.upper())
        for x, y, rho in zip(rows["est.bandwidth"], rows["chatter_ratio_max"],
                             rows["afc.inertia_scale"]):
            if not math.isnan(rho):
                axes[1].annotate(f"{rho:g}", (x, y), fontsize=6, xytext=(3, 3),
                                 textcoords="offset points")
        drawn[ctrl] = (np.asarray(le.get_xdata(), float), np.asarray(le.get_ydata(), float),
                       np.asarray(lc.get_ydata(), float))
    for ax in axes:
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(f"{kind} estimator bandwidth (Hz)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    axes[0].axhline(1.0, color="k", lw=0.8)
    axes[1].axhline(rs.CHATTER_FACTOR, color="k", lw=0.8, ls="--")
    axes[0].set_ylabel("error RMS, scheme / PID (-; geometric mean)")
    axes[1].set_ylabel("voltage chatter, scheme / PID (-; largest)")
    axes[0].set_title("below 1: better than PID", fontsize=9)
    axes[1].set_title(f"dashed: the {rs.CHATTER_FACTOR:g} x limit; labels: IN/J", fontsize=9)
    fig.suptitle("The AFC schemes on the rig at the IN/J of the report's table, against PID "
                 "with the same estimator", fontsize=10)
    save_figure(fig, path)
    return drawn
