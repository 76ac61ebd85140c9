"""The ``twinrotor margins`` command: stability margins of the discrete PID / PID-AFC loops.

``register(subparsers)`` adds the command to the ``twinrotor`` parser; the command parses, calls
:mod:`twinrotor.analysis` and prints a table (or one JSON object) and, with ``--plot DIR``, writes
PNG figures. Exit status: 0 when the nominal closed loop is stable, 1 when it is not (the
margins are then reported as undefined, with the reason), 2 for refused input (an operating point
outside the pitch range, a trim beyond the voltage limits, a bad parameter), without a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from twinrotor.cli import _choice
from twinrotor.errors import TwinrotorInputError

__all__ = ["register", "margins_report", "run_margins", "HELP", "DESCRIPTION"]

HELP = "stability margins of the discrete PID / PID-AFC loops at an operating point"
DESCRIPTION = (
    "Linearise the helicopter about the trim at pitch THETA0, build the discrete loop of the "
    "controller exactly as `twinrotor simulate` runs it (ZOH plant, discrete PID at the sampling "
    "period, AFC with one-sample-old measurements), and report per axis the gain and phase margins "
    "with their crossover frequencies, the disk margin and the peak sensitivity (loop broken at "
    "the plant input, the other axis closed unless --other open), the two-axis disk margin, the "
    "closed-loop poles with damping ratios, the linear reference step beside the nonlinear one and, "
    "for pid-afc, the interval of stable estimated-to-true inertia ratios IN/J and its dependence "
    "on the sampling period. Exit 0: stable; 1: the nominal closed loop is unstable; 2: refused "
    "input.")

_LOOP_CONTROLLERS = ("pid", "pid-afc")
_DT_TABLE = (2.5e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2, 2e-2)
_STEP_KEYS = ("settling_time", "settled", "overshoot", "peak_time", "iae")


def register(subparsers) -> argparse.ArgumentParser:
    """Add the ``margins`` command to an argparse ``subparsers`` object; returns its parser."""
    p = subparsers.add_parser("margins", help=HELP, description=DESCRIPTION)
    p.add_argument("--controller", default="pid", type=_choice(_LOOP_CONTROLLERS, "controller"),
                   help="control scheme: pid or pid-afc (default pid)")
    p.add_argument("--theta0", type=float, default=0.0, metavar="DEG",
                   help="operating pitch angle (deg, default 0; within +/- plant.theta_max)")
    p.add_argument("--dt", type=float, metavar="S", help="sampling period (s, default 0.001)")
    p.add_argument("--plant", metavar="FILE", help="plant TOML file (default: Table 3 preset)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter (repeatable); see `twinrotor simulate --list-params`")
    p.add_argument("--other", default="closed", type=_choice(("closed", "open"), "other"),
                   help="the other axis' loop while one axis is broken: closed (default) or open")
    p.add_argument("--step", type=float, metavar="DEG",
                   help="reference step of both axes for the linear/nonlinear comparison "
                        "(deg, default the config's 20 deg)")
    p.add_argument("--duration", type=float, metavar="S",
                   help="duration of the step comparison (s, default sim.duration)")
    p.add_argument("--quick", action="store_true",
                   help="skip the nonlinear step and the sampling-period table")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", metavar="DIR",
                   help="write Bode, Nyquist, step and (pid-afc) stability-region PNGs into DIR")
    p.set_defaults(func=run_margins)
    return p


def run_margins(args) -> int:
    """The command: parse ``args`` (the namespace of :func:`register`'s parser), print, plot."""
    from twinrotor.model import load_plant
    from twinrotor.params import Config

    config = Config(plant=load_plant(args.plant)) if args.plant else Config()
    pairs = []
    if args.dt is not None:
        if not (math.isfinite(args.dt) and args.dt > 0):
            raise TwinrotorInputError(f"--dt {args.dt!r}: must be a positive number of seconds")
        pairs.append(("sim.dt", str(args.dt)))
        if args.duration is None:  # keep the default duration a whole number of samples
            pairs.append(("sim.duration", str(max(round(config.sim.duration / args.dt), 10) * args.dt)))
    if args.duration is not None:
        pairs.append(("sim.duration", str(args.duration)))
    config = config.with_overrides(pairs + list(args.set))
    if not math.isfinite(args.theta0):
        raise TwinrotorInputError(f"--theta0 {args.theta0!r}: must be a finite angle (deg)")
    step = None
    if args.step is not None:
        if not (math.isfinite(args.step) and args.step != 0):
            raise TwinrotorInputError(f"--step {args.step!r}: must be a nonzero angle (deg)")
        step = (math.radians(args.step), math.radians(args.step))
    plot_dir = _writable_dir(args.plot) if args.plot else None
    report, extras = margins_report(config, args.controller, math.radians(args.theta0),
                                    other=args.other, step=step, quick=args.quick)
    if plot_dir is not None:
        report["run"]["figures"] = [str(p) for p in _plots(report, extras, plot_dir)]
    if args.json:
        print(json.dumps(_json_safe(report), indent=2, allow_nan=False))
    else:
        _print_report(report)
    return 0 if report["closed_loop"]["stable"] else 1


def margins_report(config, controller: str = "pid", theta0: float = 0.0, other: str = "closed",
                   step=None, quick: bool = False):
    """The analysis behind the command as a JSON-ready dict, plus the objects the plots need.

    Keys: ``"pitch"``, ``"yaw"`` (each: :class:`~twinrotor.analysis.linear.Margins` fields,
    ``step`` metrics linear/nonlinear, and for pid-afc ``inertia_ratio_stable`` = [low, high]
    and ``inertia_ratio_config``), ``"two_axis"`` (disk margin), ``"closed_loop"`` (poles),
    ``"afc"`` (pid-afc: common-ratio range and the sampling-period table) and ``"run"``.
    Infinite or undefined values are None with a reason under ``reasons``.
    """
    from twinrotor.analysis import afc_stability as afc
    from twinrotor.analysis import linear as lin

    model = lin.loop_model(config, controller, theta0, step)
    ana = lin.analyze_loops(model, other)
    report = {}
    for ax in lin.AXES:
        report[ax] = ana.axes[ax].as_dict()
        del report[ax]["axis"]
    report["two_axis"] = dict(ana.two_axis)
    poles = []
    for z, wn, zeta in zip(ana.poles, ana.wn, ana.zeta):
        if z.imag < -1e-12:
            continue  # conjugate pairs once
        poles.append({"re": float(z.real), "im": float(z.imag), "abs": float(abs(z)),
                      "wn_rad_s": float(wn) if abs(z) > 1e-12 else None,
                      "zeta": float(zeta) if abs(z) > 1e-12 else None})
    report["closed_loop"] = {"stable": ana.stable, "spectral_radius": float(np.max(np.abs(ana.poles))),
                             "poles": poles}
    extras = {"model": model, "analysis": ana}
    cfg = model.config
    if not quick:
        cmp_ = lin.step_comparison(model)
        extras["step"] = cmp_
        for ax in lin.AXES:
            report[ax]["step"] = {"linear": _step_subset(cmp_.metrics_linear[ax]),
                                  "nonlinear": _step_subset(cmp_.metrics_nonlinear[ax])}
        report["step"] = {"nonlinear_diverged": cmp_.metrics_nonlinear["diverged"],
                          "saturation_fraction": list(cmp_.saturation_fraction)}
    if controller == "pid-afc":
        im = afc.inertia_model(cfg, theta0)
        ranges = {a: afc.inertia_ratio_range(cfg, theta0, a, model=im) for a in afc.RATIO_AXES}
        extras["ranges"] = ranges
        extras["inertia_model"] = im
        for ax in lin.AXES:
            report[ax]["inertia_ratio_stable"] = ranges[ax].as_list()
            report[ax]["inertia_ratio_config"] = float(im.ratio_config[lin.AXES.index(ax)])
            for k, v in ranges[ax].reasons.items():
                report[ax]["reasons"][f"inertia_ratio_stable_{k}"] = v
        report["afc"] = {"inertia_ratio_stable_both": ranges["both"].as_list(),
                         "inertia": [float(v) for v in model.inertia],
                         "inertia_true": [float(v) for v in model.inertia_true],
                         "reasons": {f"both_{k}": v for k, v in ranges["both"].reasons.items()}}
        if not quick:
            rows = afc.ratio_range_vs_dt(cfg, theta0, "both", dts=_DT_TABLE)
            extras["vs_dt"] = rows
            report["afc"]["vs_dt"] = [{"dt_s": r.dt, "inertia_ratio_stable_both": r.as_list()}
                                      for r in rows]
    s = cfg.sim
    report["run"] = {
        "controller": controller, "theta0_deg": math.degrees(theta0), "dt_s": s.dt,
        "other_axis": other, "trim_voltages_v": [float(v) for v in model.u0],
        "step_deg": [math.degrees(s.ref_pitch - s.theta0), math.degrees(s.ref_yaw - s.psi0)],
        "model": ("discrete loop at dt: ZOH of the linearised true plant, discrete PID "
                  "(Ki dt z/(z-1), Kd (z-1)/((tf+dt) z - tf)), linearised feed-forward"
                  + (", AFC with one-sample-old torque and acceleration" if controller == "pid-afc"
                     else "") + "; loop broken at the plant input"),
        "units": {"gain_margin_db": "dB", "phase_margin_deg": "deg", "gain_crossover_rad_s": "rad/s",
                  "phase_crossover_rad_s": "rad/s", "disk_margin": "-", "peak_sensitivity": "-",
                  "settling_time": "s", "overshoot": "%", "peak_time": "s", "iae": "rad s",
                  "inertia_ratio_stable": "IN / J_true"},
    }
    return report, extras


# ------------------------------------------------------------------------------------------------
def _step_subset(m):
    if m is None:
        return None
    return {k: m[k] for k in _STEP_KEYS}


def _print_report(r):
    run = r["run"]
    print(f"{run['controller']} at theta0 = {run['theta0_deg']:g} deg, dt = {run['dt_s']:g} s; "
          f"trim u_theta = {run['trim_voltages_v'][0]:.4g} V, u_psi = {run['trim_voltages_v'][1]:.4g} V")
    print(f"loop broken at the plant input of each axis, the other axis {run['other_axis']}; "
          "discrete margins on 0 < omega <= pi/dt")
    rows = [("gain margin [dB]", "gain_margin_db"),
            ("  at phase crossover [rad/s]", "phase_crossover_rad_s"),
            ("lower gain margin [dB]", "gain_margin_lower_db"),
            ("phase margin [deg]", "phase_margin_deg"),
            ("  at gain crossover [rad/s]", "gain_crossover_rad_s"),
            ("disk margin alpha [-]", "disk_margin"),
            ("  disk gain margin [dB]", "disk_gain_margin_db"),
            ("  disk phase margin [deg]", "disk_phase_margin_deg"),
            ("peak sensitivity Ms [-]", "peak_sensitivity"),
            ("  at [rad/s]", "peak_sensitivity_rad_s"),
            ("open-loop poles outside |z|=1", "open_loop_unstable")]
    if "inertia_ratio_config" in r["pitch"]:
        rows.append(("AFC ratio IN/J_true, configured", "inertia_ratio_config"))
    print(f"{'':34s} {'pitch':>12s} {'yaw':>12s}")
    for label, key in rows:
        print(f"{label:34s} {_fmt(r['pitch'].get(key)):>12s} {_fmt(r['yaw'].get(key)):>12s}")
    if "inertia_ratio_stable" in r["pitch"]:
        lo = [_fmt_range(r[a]["inertia_ratio_stable"]) for a in ("pitch", "yaw")]
        print(f"{'AFC stable ratio range':34s} {lo[0]:>12s} {lo[1]:>12s}")
    t = r["two_axis"]
    if t.get("disk_margin") is not None:
        print(f"two-axis disk margin alpha = {t['disk_margin']:.4g} "
              f"(gain {_fmt(t['disk_gain_margin_db'])} dB, "
              f"phase {_fmt(t['disk_phase_margin_deg'])} deg) at {t['frequency_rad_s']:.4g} rad/s; "
              f"{t['method']}")
    else:
        print(f"two-axis disk margin: {t.get('reason')}")
    cl = r["closed_loop"]
    print(f"closed loop {'stable' if cl['stable'] else 'UNSTABLE'}: spectral radius "
          f"{cl['spectral_radius']:.6f}; poles (z, |z|, wn [rad/s], zeta), slowest first:")
    zeros = sum(1 for p in cl["poles"] if p["abs"] <= 1e-12)
    shown = [p for p in cl["poles"] if p["abs"] > 1e-12]
    for p in shown[:12]:
        z = f"{p['re']:.6f}" + (f" +/- {abs(p['im']):.6f}j" if abs(p["im"]) > 1e-12 else "")
        print(f"  {z:32s} {p['abs']:10.6f} {p['wn_rad_s']:12.5g} {p['zeta']:9.4f}")
    if len(shown) > 12:
        print(f"  ... {len(shown) - 12} faster pole(s) (see --json)")
    if zeros:
        print(f"  and {zeros} pole(s) at z = 0 (one-sample memories)")
    if "step" in r["pitch"]:
        print(f"reference step of {r['run']['step_deg'][0]:g} deg (pitch), {r['run']['step_deg'][1]:g} "
              "deg (yaw) from rest: linear loop (no saturation) vs nonlinear simulation")
        print(f"{'':24s} {'pitch lin':>11s} {'pitch nonlin':>13s} {'yaw lin':>11s} {'yaw nonlin':>11s}")
        for k, unit in (("settling_time", "s"), ("overshoot", "%"), ("peak_time", "s"),
                        ("iae", "rad s")):
            vals = []
            for ax in ("pitch", "yaw"):
                for kind in ("linear", "nonlinear"):
                    m = r[ax]["step"][kind]
                    vals.append(_fmt(None if m is None else m[k]))
            print(f"{k + ' [' + unit + ']':24s} {vals[0]:>11s} {vals[1]:>13s} {vals[2]:>11s} {vals[3]:>11s}")
        sat = r["step"]["saturation_fraction"]
        if r["step"]["nonlinear_diverged"]:
            print("note: the nonlinear run diverged")
        elif any(s and s > 0 for s in sat):
            print(f"note: the nonlinear run saturates the voltages in {100 * sat[0]:.2g} % (pitch), "
                  f"{100 * sat[1]:.2g} % (yaw) of the samples; the linear loop does not saturate")
    if "afc" in r:
        a = r["afc"]
        print(f"AFC: both axes at the same ratio, stable for IN/J_true in "
              f"{_fmt_range(a['inertia_ratio_stable_both'])}; configured IN = "
              f"{a['inertia'][0]:.4g}, {a['inertia'][1]:.4g} kg m^2 (J_true {a['inertia_true'][0]:.4g}, "
              f"{a['inertia_true'][1]:.4g} kg m^2)")
        if "vs_dt" in a:
            print(f"  {'dt [s]':>10s}  stable IN/J_true (both axes)")
            for row in a["vs_dt"]:
                print(f"  {row['dt_s']:10.4g}  {_fmt_range(row['inertia_ratio_stable_both'])}")
    notes = {}
    for ax in ("pitch", "yaw"):
        for k, v in r[ax]["reasons"].items():
            if not v.startswith("not applicable"):
                notes.setdefault(v, []).append(f"{ax} {k}")
    for v, where in notes.items():
        print(f"note ({', '.join(where)}): {v}")


def _fmt(v):
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    return f"{v:.4g}"


def _fmt_range(lh):
    lo, hi = lh
    if lo is None:
        return "none"
    return f"[{lo:.6g}, {f'{hi:.6g}' if hi is not None else 'inf'}]"


def _json_safe(obj):
    """Replace non-finite floats by None (their reasons are in the report) and numpy scalars by Python."""
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    return obj




def _writable_dir(path):
    import os

    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise TwinrotorInputError(f"--plot {path}: cannot create the directory: {exc.strerror}") from None
    if not os.access(p, os.W_OK):
        raise TwinrotorInputError(f"--plot {path}: directory is not writable")
    return p


# ------------------------------------------------------------------------------------------------
# figures (angles in degrees at this edge only)
def _plots(report, extras, outdir):
    import twinrotor.plots  # noqa: F401  (selects the non-interactive Agg backend)
    import matplotlib.pyplot as plt
    import control as ct

    from twinrotor.analysis import linear as lin

    model, ana = extras["model"], extras["analysis"]
    ctrl = model.controller
    deg = f"{report['run']['theta0_deg']:g}".replace("-", "m").replace(".", "p")
    tag = f"{ctrl}_theta0_{deg}deg"
    w = lin.frequency_grid(model.dt, 3000)
    paths = []
    Ls = {ax: lin.loop_transfer(model, ax, ana.other) for ax in lin.AXES}
    H = {ax: ct.frequency_response(L, w).complex.ravel() for ax, L in Ls.items()}

    # Bode
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    for ax, h in H.items():
        line, = a1.semilogx(w, 20 * np.log10(np.abs(h)), lw=1.2, label=f"{ax}")
        a2.semilogx(w, np.degrees(np.unwrap(np.angle(h))), lw=1.2, color=line.get_color())
        m = report[ax]
        if m["gain_crossover_rad_s"]:
            a1.plot(m["gain_crossover_rad_s"], 0.0, "o", color=line.get_color(), ms=4)
        if m["phase_crossover_rad_s"]:
            a1.plot(m["phase_crossover_rad_s"], -m["gain_margin_db"], "s", color=line.get_color(), ms=4)
    a1.axhline(0, color="k", lw=0.6)
    a2.axhline(-180, color="k", lw=0.6, ls="--")
    for a in (a1, a2):
        a.axvline(math.pi / model.dt, color="0.5", lw=0.8, ls=":")
        a.grid(alpha=0.3, which="both")
    a1.set_ylabel("|L| (dB)")
    a2.set_ylabel("arg L (deg)")
    a2.set_xlabel("Frequency (rad/s); dotted: Nyquist frequency pi/dt")
    a1.legend(fontsize=8)
    fig.suptitle(f"Loop transfer functions, {ctrl.upper()}, theta0 = {report['run']['theta0_deg']:g} deg, "
                 f"other axis {ana.other}")
    paths.append(_save(fig, outdir / f"{tag}_bode.png"))

    # Nyquist (zoomed on the critical point)
    fig, a = plt.subplots(figsize=(6.5, 6))
    for ax, h in H.items():
        line, = a.plot(h.real, h.imag, lw=1.2, label=ax)
        a.plot(h.real, -h.imag, lw=0.8, ls="--", color=line.get_color())
    th = np.linspace(0, 2 * math.pi, 400)
    a.plot(np.cos(th), np.sin(th), color="0.6", lw=0.6)
    a.plot(-1, 0, "r+", ms=12, mew=2)
    a.set_xlim(-3, 2)
    a.set_ylim(-2.5, 2.5)
    a.set_aspect("equal")
    a.grid(alpha=0.3)
    a.set_xlabel("Re L(exp(j omega dt)) (-)")
    a.set_ylabel("Im L(exp(j omega dt)) (-)")
    a.legend(fontsize=8)
    a.set_title(f"Nyquist, {ctrl.upper()} (dashed: negative frequencies); + at -1")
    paths.append(_save(fig, outdir / f"{tag}_nyquist.png"))

    if "step" in extras:
        c = extras["step"]
        fig, axes = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
        s = model.config.sim
        for i, (a, name, ref) in enumerate(zip(axes, ("Pitch", "Yaw"), (s.ref_pitch, s.ref_yaw))):
            a.plot(c.t, np.degrees(np.full_like(c.t, ref)), "k--", lw=1, label="reference")
            a.plot(c.t, np.degrees(c.nonlinear[i]), lw=1.2, label="nonlinear (simulate)")
            a.plot(c.t, np.degrees(c.linear[i]), lw=1.0, ls="-.", label="linear discrete loop")
            a.set_ylabel(f"{name} angle (deg)")
            a.grid(alpha=0.3)
        axes[0].legend(fontsize=8)
        axes[-1].set_xlabel("Time (s)")
        fig.suptitle(f"Reference step, {ctrl.upper()}: linear loop vs nonlinear simulation")
        paths.append(_save(fig, outdir / f"{tag}_step.png"))

    if "ranges" in extras:
        im = extras["inertia_model"]
        two = "vs_dt" in extras
        fig, axes = plt.subplots(2 if two else 1, 1, figsize=(8, 7.5 if two else 4), squeeze=False)
        a = axes[0, 0]
        rho = np.logspace(-3, math.log10(5.0), 600)
        for key, rr in extras["ranges"].items():
            # slowest decay rate -ln(max|z|)/dt (1/s): > 0 stable, < 0 unstable
            sig = np.array([-math.log(im.radius(r, key)) / im.dt for r in rho])
            line, = a.semilogx(rho, sig, lw=1.2, label=f"{key} ratio varied")
            for edge in (rr.low, rr.high):
                if edge:
                    a.axvline(edge, color=line.get_color(), lw=0.6, ls="--")
        a.axhline(0.0, color="k", lw=0.8)
        for key in ("pitch", "yaw"):
            a.axvline(extras["ranges"][key].ratio_config, color="0.4", lw=0.8, ls=":")
        a.set_yscale("symlog", linthresh=0.1)
        a.set_xlabel("Inertia ratio IN / J_true (-); dotted: configured, dashed: stability edges")
        a.set_ylabel("Slowest decay rate -ln max|z| / dt (1/s)")
        a.set_title("PID-AFC closed loop: stable where the decay rate is positive")
        a.grid(alpha=0.3, which="both")
        a.legend(fontsize=8)
        if two:
            b = axes[1, 0]
            rows = extras["vs_dt"]
            dts = np.array([r.dt for r in rows])
            lo = np.array([np.nan if r.low is None else r.low for r in rows])
            hi = np.array([np.nan if r.high is None else r.high for r in rows])
            b.fill_between(dts, lo, hi, alpha=0.3, label="stable")
            b.loglog(dts, lo, "o-", label="lower edge")
            b.loglog(dts, hi, "s-", label="upper edge")
            b.set_xlabel("Sampling period dt (s)")
            b.set_ylabel("Inertia ratio IN / J_true (-)")
            b.set_title("Stable ratios (both axes) against the sampling period, gains fixed")
            b.grid(alpha=0.3, which="both")
            b.legend(fontsize=8)
        paths.append(_save(fig, outdir / f"{tag}_afc_ratio.png"))
    return paths


def _save(fig, path):
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
