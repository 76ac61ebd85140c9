"""The report behind ``twinrotor margins``: the analysis of one scheme at one operating point as
a JSON-ready dict, its text rendering and its figures.

:func:`margins_report` runs :mod:`twinrotor.analysis` for any registered scheme (or a user's
file): per-axis margins with crossovers, disk margins and peak sensitivity (loop broken at the
plant input), the two-axis disk margin, the closed-loop poles with damping, the linear reference
step beside the nonlinear one and, for schemes with an AFC, the interval of stable estimated-to-true
inertia ratios IN/J and its dependence on the sampling period. The values the linearisation holds
(scheduled gains, the IN in use) are reported under ``run.held``.

The loop's timing (:mod:`twinrotor.model.timing`, stated under ``run.timing``): an I/O delay
(``sim.io_delay``) is in the linear loop exactly, as the z^-d states of the commands that the
loop carries; for AFC schemes the report then sets the stable IN/J range beside the one without
the delay (and, unless quick, tabulates it against the delay). The sampling jitter and missed
deadlines are not in the linear loop: their effect is shown by Monte-Carlo runs of the nonlinear
step (``jitter_monte_carlo``, unless quick).
"""

from __future__ import annotations

import math

import numpy as np

from twinrotor.analysis import afc_stability as afc
from twinrotor.analysis import loop as lin
from twinrotor.analysis.margins import frequency_grid
from twinrotor.result import json_safe

__all__ = ["margins_report", "print_report", "report_figures", "bode_figure", "loop_phase_deg",
           "schedule_margins", "json_safe", "timing_text", "jitter_monte_carlo", "DT_TABLE",
           "DELAY_TABLE", "JITTER_RUNS", "afc_break_text", "print_spread", "spread_figure"]

#: Sampling periods (s) of the AFC stability table.
DT_TABLE = (2.5e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2, 2e-2)
_STEP_KEYS = ("settling_time", "settled", "overshoot", "peak_time", "iae")


def margins_report(controller, config=None, *, theta0: float = 0.0, other: str = "closed",
                   step=None, quick: bool = False, deg: bool = False):
    """Compute the margins of the exact discrete loop of a scheme, as ``twinrotor margins`` does.

    The RK4 plant step and the scheme's own controller step are linearised (``ca.jacobian``) about
    the trim at pitch ``theta0``, and the loop is broken at the plant input.

    Parameters
    ----------
    controller : str or Scheme
        The scheme: a registered name (``"pid"``, ``"pid-afc"``, ...), a user file or a Scheme.
    config : Config or mapping, optional
        The configuration (plant, gains, sampling period); default the defaults.
    theta0 : float, default 0.0
        Pitch of the operating point (rad; degrees with ``deg=True``).
    other : {"closed", "open"}, default "closed"
        The other axis's loop closed or open while one axis is broken.
    step : (float, float), optional
        Reference steps (rad, pitch and yaw; degrees with ``deg=True``) of the
        linear-versus-nonlinear step comparison (default: the configured references).
    quick : bool, default False
        Leave out the step comparison and the AFC's table over the sampling period.
    deg : bool, default False
        ``theta0`` and ``step`` are in degrees (as ``twinrotor margins --theta0`` takes them).

    Returns
    -------
    report : dict
        JSON-ready: ``"pitch"``, ``"yaw"`` (each the fields of
        :class:`~twinrotor.analysis.margins.Margins`, ``step`` metrics linear and nonlinear, and
        for AFC schemes ``inertia_ratio_stable`` = [low, high] and ``inertia_ratio_config``),
        ``"two_axis"`` (disk margin), ``"closed_loop"`` (poles), ``"afc"`` (the common-ratio range
        and the sampling-period table; with an I/O delay the range without it and, unless quick,
        the table over the delay), ``"jitter_monte_carlo"`` (with ``sim.jitter_model`` other than
        ideal, unless quick) and ``"run"`` (``run.timing``: the delay and the jitter, and how
        each is analysed). Infinite or undefined values are None with a reason under
        ``reasons``.
    extras : dict
        The objects the plots need (the loop models and frequency responses).

    Raises
    ------
    TwinrotorInputError
        An unknown scheme or ``other``, or a refused configuration.

    Examples
    --------
    >>> import twinrotor as tr
    >>> report, _ = tr.margins_report("pid-afc", quick=True)
    >>> report["closed_loop"]["stable"]
    True
    """
    from twinrotor.closed_loop import closed_loop
    from twinrotor.params import Config

    config = Config.of(config)
    if deg:
        theta0 = math.radians(theta0)
        step = None if step is None else tuple(math.radians(a) for a in step)

    if closed_loop(controller, config).n_substeps > 1:
        return _periodic_report(config, controller, theta0, other)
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
    if afc.has_afc(controller, cfg):
        report["run"] = {"afc_break": afc_break_text(cfg)}
        im = afc.inertia_model(cfg, theta0, controller)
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
        delay = int(cfg.value("sim.io_delay"))
        if delay:
            rr0 = afc.inertia_ratio_range(cfg.with_overrides({"sim.io_delay": 0}), theta0,
                                          "both", controller=controller)
            report["afc"]["inertia_ratio_stable_both_without_delay"] = rr0.as_list()
            report["afc"]["io_delay_effect"] = _delay_effect(delay, ranges["both"], rr0)
        if not quick:
            rows = afc.ratio_range_vs_dt(cfg, theta0, "both", dts=DT_TABLE, controller=controller)
            extras["vs_dt"] = rows
            report["afc"]["vs_dt"] = [{"dt_s": r.dt, "inertia_ratio_stable_both": r.as_list()}
                                      for r in rows]
            if delay:
                delays = sorted(set(DELAY_TABLE) | {delay})
                rows = afc.ratio_range_vs_delay(cfg, theta0, "both", delays, controller)
                report["afc"]["vs_io_delay"] = [
                    {"io_delay_samples": d, "inertia_ratio_stable_both": r.as_list()}
                    for d, r in zip(delays, rows)]
    from twinrotor.controllers.user import resolve_scheme

    scheme = resolve_scheme(controller)
    design = scheme.design(cfg)
    if design:
        report["design"] = design
    if not quick and cfg.value("sim.jitter_model") != "ideal":
        report["jitter_monte_carlo"] = jitter_monte_carlo(cfg, controller)
    trims = scheme.schedule_trims(config)
    if trims:
        report["schedule"] = schedule_margins(controller, config, trims, other)
    s = cfg.sim
    delay = int(cfg.value("sim.io_delay"))
    report["run"] = {
        **report.get("run", {}),
        "controller": model.controller, "theta0_deg": math.degrees(theta0), "dt_s": s.dt,
        "other_axis": other, "trim_voltages_v": [float(v) for v in model.u0],
        "operating_point": _operating_point_text(config, theta0),
        "step_deg": [math.degrees(s.ref_pitch - s.theta0), math.degrees(s.ref_yaw - s.psi0)],
        "model": ("discrete loop at dt: the RK4 step of the true plant and the scheme's own "
                  "controller step, each linearised (ca.jacobian) at the trim; loop broken at the "
                  "plant input: the torque sensor (one sample old) on the plant's side, the "
                  "controller's own previous command on its side"
                  + (f"; the I/O delay of {delay} sample{'s' if delay > 1 else ''} as z^-{delay} "
                     "states of the commands (exact: the plant holds u_{k-" + str(delay) + "}), on "
                     "the controller's side of the break" if delay else "")),
        "timing": timing_text(cfg),
        "held": {k: [float(x) for x in v] for k, v in model.held.items()},
        "frozen_states": dict(model.frozen),
        "units": {"gain_margin_db": "dB", "phase_margin_deg": "deg", "gain_crossover_rad_s": "rad/s",
                  "phase_crossover_rad_s": "rad/s", "disk_margin": "-", "peak_sensitivity": "-",
                  "settling_time": "s", "overshoot": "%", "peak_time": "s", "iae": "rad s",
                  "inertia_ratio_stable": "IN / J_true"},
    }
    return report, extras


#: The I/O delays (samples) of the AFC's stability table when the configuration has a delay.
DELAY_TABLE = (0, 1, 2, 3, 4, 5)
#: Monte-Carlo runs of the jittered step (:func:`jitter_monte_carlo`).
JITTER_RUNS = 20


def timing_text(config) -> dict:
    """The loop timing of ``config`` as the margins report states it (JSON-ready): the I/O delay
    (in the linear loop, exactly) and the jitter (not in it: Monte-Carlo runs)."""
    v = config.value
    d, dt = int(v("sim.io_delay")), v("sim.dt")
    out = {"io_delay_samples": d, "io_delay_s": d * dt,
           "io_delay": (f"{d} sample{'s' if d > 1 else ''} ({d * dt * 1e3:g} ms) in the linear loop "
                        f"as z^-{d} states: exact" if d else
                        "none (sim.io_delay = 0): the command acts in its own sample"),
           "jitter_model": v("sim.jitter_model")}
    if v("sim.jitter_model") == "ideal":
        out["jitter"] = "none (sim.jitter_model = ideal)"
    else:
        out |= {"jitter_fraction_of_dt": v("sim.jitter"), "jitter_miss": v("sim.jitter_miss"),
                "jitter": (f"a wake-up latency uniform on [0, {v('sim.jitter'):g} dt] and deadline "
                           f"misses with probability {v('sim.jitter_miss'):g}: not in the linear "
                           "loop (nominal timing); its effect is shown by Monte-Carlo runs of the "
                           "nonlinear step (jitter_monte_carlo)")}
    return out


def jitter_monte_carlo(config, controller, runs: int = JITTER_RUNS) -> dict:
    """The reference step of ``config`` (no disturbance) run ``runs`` times in the compiled loop,
    ``sim.jitter_seed`` = 0 .. runs - 1, beside the same step with the nominal timing
    (``sim.jitter`` = 0, ``sim.jitter_miss`` = 0): the jitter's effect, by Monte-Carlo."""
    from twinrotor.closed_loop import closed_loop
    from twinrotor.codegen.loop import compiled_loop
    from twinrotor.metrics import by_axis

    cfg = config.with_overrides({"disturbance.kind": "none"})
    cfgs = [cfg.with_overrides({"sim.jitter_seed": i}) for i in range(runs)]
    cfgs.append(cfg.with_overrides({"sim.jitter": 0.0, "sim.jitter_miss": 0.0}))
    loop = closed_loop(controller, cfg)
    P = np.array([loop.vector(c) for c in cfgs])
    recs = [loop.metrics_of(z, p) for z, p in zip(compiled_loop(loop).run(P), P)]
    out = {"what": (f"Monte-Carlo: the nonlinear reference step (no disturbance) with the "
                    f"configured jitter, {runs} runs of sim.jitter_seed 0-{runs - 1}, and once "
                    "with the nominal timing; mean and sd of the runs that did not diverge"),
           "runs": runs, "diverged": int(sum(bool(r["diverged"]) for r in recs[:-1])),
           "nominal_diverged": bool(recs[-1]["diverged"])}
    ok = [by_axis(r) for r in recs[:-1] if not r["diverged"]]
    nom = None if recs[-1]["diverged"] else by_axis(recs[-1])
    for ax in ("pitch", "yaw"):
        out[ax] = {}
        for k in ("settling_time", "overshoot", "iae"):
            vals = np.array([float(r[ax][k]) for r in ok])
            out[ax][k] = {"mean": float(vals.mean()) if vals.size else None,
                          "sd": float(vals.std(ddof=1)) if vals.size > 1 else None,
                          "nominal": None if nom is None else float(nom[ax][k])}
    return out


def _delay_effect(delay, rr, rr0) -> str:
    """Whether the AFC's stable IN/J range (both axes) with the I/O delay is narrower than
    without it, in words."""
    def width(r):
        lo, hi = r.as_list()
        return -1.0 if lo is None else (math.inf if hi is None else hi - lo)

    w, w0 = width(rr), width(rr0)
    how = ("narrower than" if w < w0 else "as wide as" if w == w0 else "wider than")
    if rr.low is None:
        how = "no stable ratio at all, against"
    return (f"with sim.io_delay = {delay} sample{'s' if delay > 1 else ''} the stable IN/J_true "
            f"(both axes) is {_fmt_range(rr.as_list())}: {how} {_fmt_range(rr0.as_list())} without "
            "the delay")


def afc_break_text(config) -> str:
    """Where the AFC's measured torque T' sits relative to a break at the plant input, for the
    configuration's ``afc.torque``."""
    src = config.value("afc.torque")
    if src == "true":
        return ("afc.torque = true: T' from a torque sensor, measured on the plant's side of the "
                "break (--afc-torque command analyses T' from the controller's own command)")
    return (f"afc.torque = {src}: T' from the controller's own previous command"
            + (" through its model of the rotor lag" if src == "model" else "")
            + ", on the controller's side of the break (--afc-torque true analyses a torque "
              "sensor's loop; the closed loops are the same, the loop transfer functions not)")


def schedule_margins(controller, config, trims, other: str = "closed") -> list:
    """The margins of a gain-scheduled scheme at each trim of its schedule
    (:meth:`~twinrotor.controllers.base.Scheme.schedule_trims`): per trim ``{"theta0_deg",
    "stable", "spectral_radius", "pitch": {...}, "yaw": {...}}``, each axis the gain and phase
    margins with their crossovers and the disk margin, the loop linearised at that trim with the
    scheduled values held there."""
    keys = ("gain_margin_db", "phase_margin_deg", "gain_crossover_rad_s",
            "phase_crossover_rad_s", "disk_margin")
    out = []
    for th in trims:
        ana = lin.analyze_loops(lin.loop_model(config, controller, th), other)
        row = {"theta0_deg": math.degrees(th), "stable": ana.stable,
               "spectral_radius": float(np.max(np.abs(ana.poles)))}
        for ax in lin.AXES:
            m = ana.axes[ax].as_dict()
            row[ax] = {k: m[k] for k in keys}
        out.append(row)
    return out


def _operating_point_text(config, theta0):
    """Where the loop is linearised, and the configured reference it stands for."""
    from twinrotor.references import reference_signal

    kinds = [config.value("ref.kind_pitch"), config.value("ref.kind_yaw")]
    out = {"reference_deg": [math.degrees(theta0), 0.0],
           "what": f"at rest in trim with the pitch reference at {math.degrees(theta0):.4g} deg "
                   "(yaw 0): a linear controller about that point, no constraint active",
           "configured_reference": kinds}
    if kinds != ["step", "step"] and "file" not in kinds:
        r = reference_signal(config)[0]
        out["configured_pitch_reference_deg"] = {"min": math.degrees(float(r.min())),
                                                 "mean": math.degrees(float(r.mean())),
                                                 "max": math.degrees(float(r.max()))}
    return out


_MARGIN_KEYS = ("gain_margin_db", "gain_margin_lower_db", "phase_margin_deg", "gain_crossover_rad_s",
                "phase_crossover_rad_s", "disk_margin", "disk_gain_margin_db",
                "disk_phase_margin_deg", "peak_sensitivity", "peak_sensitivity_rad_s")


def _periodic_report(config, controller, theta0, other):
    """The report of a loop whose AFC runs several times per sample: stability and the IN/J
    ranges from the sample map; no margins (the loop is periodic within a sample)."""
    from twinrotor.analysis.linearize import at_operating_point, trim
    from twinrotor.closed_loop import closed_loop

    cfg = at_operating_point(config, theta0)
    loop = closed_loop(controller, cfg)
    im = afc.inertia_model(cfg, theta0, controller)
    why = (f"undefined: with afc.substeps = {loop.n_substeps} the loop is periodic within a sample, "
           "so no single loop transfer function exists; stability and the IN/J range come from "
           "the sample map")
    report = {}
    ranges = {a: afc.inertia_ratio_range(cfg, theta0, a, model=im) for a in afc.RATIO_AXES}
    for i, ax in enumerate(lin.AXES):
        report[ax] = {k: None for k in _MARGIN_KEYS}
        report[ax]["open_loop_unstable"] = None
        report[ax]["closed_loop_stable"] = None
        report[ax]["reasons"] = {k: why for k in _MARGIN_KEYS}
        report[ax]["inertia_ratio_stable"] = ranges[ax].as_list()
        report[ax]["inertia_ratio_config"] = float(im.ratio_config[i])
    A = im.matrix(im.IN_config)
    poles = np.linalg.eigvals(A)
    report["two_axis"] = {"disk_margin": None, "reason": why}
    report["closed_loop"] = {"stable": bool(np.max(np.abs(poles)) < 1.0),
                             "spectral_radius": float(np.max(np.abs(poles))),
                             "poles": [{"re": float(z.real), "im": float(z.imag), "abs": float(abs(z)),
                                        "wn_rad_s": None, "zeta": None}
                                       for z in poles[np.argsort(-np.abs(poles))] if z.imag >= -1e-12]}
    report["afc"] = {"inertia_ratio_stable_both": ranges["both"].as_list(),
                     "inertia": [float(v) for v in im.IN_config],
                     "inertia_true": [float(v) for v in im.J_true],
                     "reasons": {f"both_{k}": v for k, v in ranges["both"].reasons.items()}}
    from twinrotor.controllers.user import resolve_scheme

    design = resolve_scheme(controller).design(cfg)
    if design:
        report["design"] = design
    s = cfg.sim
    report["run"] = {"controller": loop.scheme.name, "theta0_deg": math.degrees(theta0), "dt_s": s.dt,
                     "other_axis": other, "trim_voltages_v": [float(v) for v in trim(cfg.true_plant(), theta0)],
                     "step_deg": [math.degrees(s.ref_pitch - s.theta0), math.degrees(s.ref_yaw - s.psi0)],
                     "model": f"sample map (afc.substeps = {loop.n_substeps}) linearised at the trim",
                     "timing": timing_text(cfg),
                     "held": {"afc.IN": [float(v) for v in im.IN_config]}, "frozen_states": {},
                     "units": {"inertia_ratio_stable": "IN / J_true"}}
    return report, {"ranges": ranges, "inertia_model": im}


# ------------------------------------------------------------------------------------------------
def _step_subset(m):
    if m is None:
        return None
    return {k: m[k] for k in _STEP_KEYS}


def print_report(r):
    """Print a :func:`margins_report` as text tables."""
    run = r["run"]
    print(f"{run['controller']} at theta0 = {run['theta0_deg']:g} deg, dt = {run['dt_s']:g} s; "
          f"trim u_theta = {run['trim_voltages_v'][0]:.4g} V, u_psi = {run['trim_voltages_v'][1]:.4g} V")
    print(f"loop broken at the plant input of each axis, the other axis {run['other_axis']}; "
          "discrete margins on 0 < omega <= pi/dt")
    tm = run.get("timing")
    if tm:
        print(f"timing: I/O delay {tm['io_delay']}; jitter {tm['jitter']}")
    if run.get("afc_break"):
        print(f"AFC break point: {run['afc_break']}")
    op = run.get("operating_point")
    if op:
        print(f"operating point: {op['what']}")
        rng = op.get("configured_pitch_reference_deg")
        if rng:
            print(f"configured pitch reference ({op['configured_reference'][0]}) spans "
                  f"{rng['min']:.4g} to {rng['max']:.4g} deg (mean {rng['mean']:.4g}); "
                  "--theta0 ref-min|ref-mean|ref-max linearises there")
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
    if "lqr_gain" in r.get("design", {}):
        d = r["design"]
        print(f"LQR gain ({d['method']}); state {', '.join(d['lqr_state'])}:")
        for row in d["lqr_gain"]:
            print("  " + " ".join(f"{v:10.4g}" for v in row))
        print(f"  weights Q = {d['weights']['Q']}, R = {d['weights']['R']}")
    if "mpc_gain_unconstrained" in r.get("design", {}):
        d = r["design"]
        print(f"MPC: {d['method']}; the gain K_mpc on {', '.join(d['mpc_state'])}:")
        for row in d["mpc_gain_unconstrained"]:
            print("  " + " ".join(f"{v:10.4g}" for v in row))
        print(f"  weights Q = {d['weights']['Q']}, R = {d['weights']['R']}; horizon "
              f"{d['horizon']} samples in blocks {d['blocks']}")
    d = r.get("design", {})
    if "design_model" in d:
        m = d["design_model"]
        print(f"design model: {m['built_from']}; states {', '.join(m['states'])}"
              + (f", and {m['past_commands']} past command(s) (I/O delay)" if m["past_commands"]
                 else ""))
    if "kalman_state" in d:
        print(f"Kalman filter on {', '.join(d['kalman_state'])} from the measured angles; "
              "steady-state gain (rows the states, columns pitch, yaw):")
        for name, row in zip(d["kalman_state"], d["kalman_gain"]):
            print(f"  {name:14s}" + " ".join(f"{v:10.4g}" for v in row))
    if r.get("schedule"):
        print("gain schedule: the margins at each trim of its grid (the scheduled gains held there)")
        print(f"  {'trim [deg]':>10s} {'pitch PM [deg]':>15s} {'GM [dB]':>8s} {'wc [rad/s]':>11s} "
              f"{'yaw PM [deg]':>13s} {'GM [dB]':>8s} {'wc [rad/s]':>11s} {'stable':>7s}")
        for row in r["schedule"]:
            p, y = row["pitch"], row["yaw"]
            print(f"  {row['theta0_deg']:10.4g} {_fmt(p['phase_margin_deg']):>15s} "
                  f"{_fmt(p['gain_margin_db']):>8s} {_fmt(p['gain_crossover_rad_s']):>11s} "
                  f"{_fmt(y['phase_margin_deg']):>13s} {_fmt(y['gain_margin_db']):>8s} "
                  f"{_fmt(y['gain_crossover_rad_s']):>11s} {_fmt(row['stable']):>7s}")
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
        if "io_delay_effect" in a:
            print(f"  {a['io_delay_effect']}")
        if "vs_dt" in a:
            print(f"  {'dt [s]':>10s}  stable IN/J_true (both axes)")
            for row in a["vs_dt"]:
                print(f"  {row['dt_s']:10.4g}  {_fmt_range(row['inertia_ratio_stable_both'])}")
        if "vs_io_delay" in a:
            print(f"  {'I/O delay [samples]':>20s}  stable IN/J_true (both axes)")
            for row in a["vs_io_delay"]:
                print(f"  {row['io_delay_samples']:20d}  "
                      f"{_fmt_range(row['inertia_ratio_stable_both'])}")
    mc = r.get("jitter_monte_carlo")
    if mc:
        print(f"jitter, {mc['what']}: {mc['diverged']} of {mc['runs']} diverged")
        print(f"  {'':24s} {'pitch mean':>11s} {'sd':>9s} {'nominal':>9s} {'yaw mean':>11s} "
              f"{'sd':>9s} {'nominal':>9s}")
        for k, unit in (("settling_time", "s"), ("overshoot", "%"), ("iae", "rad s")):
            vals = [_fmt(mc[ax][k][q]) for ax in ("pitch", "yaw") for q in ("mean", "sd", "nominal")]
            print(f"  {k + ' [' + unit + ']':24s} {vals[0]:>11s} {vals[1]:>9s} {vals[2]:>9s} "
                  f"{vals[3]:>11s} {vals[4]:>9s} {vals[5]:>9s}")
    held = r["run"].get("held") or {}
    if held:
        print("held at their operating values by the linearisation: " + "; ".join(
            f"{k} = [{', '.join(f'{x:.4g}' for x in v)}]" for k, v in held.items()))
    notes = {}
    for ax in ("pitch", "yaw"):
        for k, v in r[ax]["reasons"].items():
            if not v.startswith(("not applicable", "none: ")):  # the usual case, not a note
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


# ------------------------------------------------------------------------------------------------
# figures (angles in degrees at this edge only)
def bode_figure(report, extras, w=None, H=None):
    """The Bode plot of both axes' loops (``report``, ``extras`` of :func:`margins_report`):
    |L| (dB) with the gain crossover (circle) and the gain margin (square), and arg L (deg)
    unwrapped and shifted by whole turns so that the phase at the gain crossover lies in
    (-360, 0] deg about the -180 deg line it is measured from (:func:`loop_phase_deg`), with the
    gain crossover at -180 + phase margin (circle) and the phase crossover at -180 (square).
    Returns the figure."""
    import control as ct

    from twinrotor.viz.plots import plain_log_ticks, plt

    model, ana = extras["model"], extras["analysis"]
    if w is None:
        w = frequency_grid(model.dt, 3000)
    if H is None:
        H = {ax: ct.frequency_response(lin.loop_transfer(model, ax, ana.other), w).complex.ravel()
             for ax in lin.AXES}
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    for ax, h in H.items():
        m = report[ax]
        line, = a1.semilogx(w, 20 * np.log10(np.abs(h)), lw=1.2, label=f"{ax}")
        c = line.get_color()
        a2.semilogx(w, loop_phase_deg(h, w, m["gain_crossover_rad_s"]), lw=1.2, color=c,
                    label=f"{ax}")
        if m["gain_crossover_rad_s"]:
            a1.plot(m["gain_crossover_rad_s"], 0.0, "o", color=c, ms=4)
            a2.plot(m["gain_crossover_rad_s"], -180.0 + m["phase_margin_deg"], "o", color=c, ms=4)
        if m["phase_crossover_rad_s"]:
            a1.plot(m["phase_crossover_rad_s"], -m["gain_margin_db"], "s", color=c, ms=4)
            a2.plot(m["phase_crossover_rad_s"], -180.0, "s", color=c, ms=4)
    a1.axhline(0, color="k", lw=0.6)
    a2.axhline(-180, color="k", lw=0.6, ls="--")
    a2.set_ylim(-360 - 15, 15)
    a2.set_yticks(np.arange(-360, 1, 45))
    for a in (a1, a2):
        a.axvline(math.pi / model.dt, color="0.5", lw=0.8, ls=":")
        a.grid(alpha=0.3, which="both")
    plain_log_ticks(fig)
    a1.set_ylabel("|L| (dB)")
    a2.set_ylabel("arg L (deg)")
    a2.set_xlabel("Frequency (rad/s); dotted: Nyquist frequency pi/dt; o: gain crossover, "
                  "square: phase crossover")
    a1.legend(fontsize=8)
    fig.suptitle(f"Loop transfer functions of {model.controller}, theta0 = "
                 f"{report['run']['theta0_deg']:g} deg, other axis {ana.other}")
    return fig


def loop_phase_deg(h, w, w_gc=None) -> np.ndarray:
    """arg L (deg) of the frequency response ``h`` on ``w``, unwrapped along the frequency and
    shifted by a whole number of turns so that it lies in (-360, 0] at the gain crossover
    ``w_gc`` (at the lowest frequency without one): the phase margin is then its distance
    above -180 deg."""
    ph = np.degrees(np.unwrap(np.angle(np.asarray(h))))
    ref = float(np.interp(math.log(w_gc), np.log(w), ph)) if w_gc else float(ph[0])
    return ph - 360.0 * math.ceil(ref / 360.0)


def report_figures(report, extras, outdir):
    """Bode, Nyquist, step and (AFC) stability-region PNGs of a report into ``outdir``."""
    import control as ct

    from twinrotor.viz.plots import plt, save_figure

    model, ana = extras["model"], extras["analysis"]
    ctrl = model.controller
    deg = f"{report['run']['theta0_deg']:g}".replace("-", "m").replace(".", "p")
    tag = f"{ctrl}_theta0_{deg}deg"
    w = frequency_grid(model.dt, 3000)
    paths = []
    Ls = {ax: lin.loop_transfer(model, ax, ana.other) for ax in lin.AXES}
    H = {ax: ct.frequency_response(L, w).complex.ravel() for ax, L in Ls.items()}

    fig = bode_figure(report, extras, w, H)
    paths.append(save_figure(fig, outdir / f"{tag}_bode.png"))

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
    a.set_title(f"Nyquist, {ctrl} (dashed: negative frequencies); + at -1")
    paths.append(save_figure(fig, outdir / f"{tag}_nyquist.png"))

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
        fig.suptitle(f"Reference step, {ctrl}: linear loop vs nonlinear simulation")
        paths.append(save_figure(fig, outdir / f"{tag}_step.png"))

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
        paths.append(save_figure(fig, outdir / f"{tag}_afc_ratio.png"))
    return paths


# ------------------------------------------------------------------------------------------------
# margins over a spread of plants (twinrotor margins --draws)
def print_spread(sp):
    """Print the summary of a :class:`~twinrotor.analysis.robustness.MarginSpread`."""
    from twinrotor.analysis.robustness import SPREAD_QUANTITIES

    st = sp["settings"]
    rng = st["pitch_range_deg"]
    print(f"over {st['draws']} Monte-Carlo plants (mc seed {st['mc_seed']}; "
          + ", ".join(f"{k} +/-{100 * v:g} %" for k, v in st["spread"].items())
          + (f"; pitch uniform in [{rng[0]:g}, {rng[1]:g}] deg" if rng else
             f"; pitch {st['theta0_deg']:g} deg") + "): "
          f"{100 * sp['summary']['unstable_fraction']:.3g} % unstable, spectral radius worst "
          f"{sp['summary']['spectral_radius']['worst']:.6f}")
    print(f"{'':28s} {'nominal':>9s} {'worst':>9s} {'5th pct':>9s} {'median':>9s}   "
          "(Ms: worst = largest, 95th pct)")
    for ax in ("pitch", "yaw"):
        for key, unit, what, worse in SPREAD_QUANTITIES:
            s = sp["summary"][ax][key]
            pct = s["p5"] if worse == "low" else s["p95"]
            print(f"{ax + ' ' + what + ' [' + unit + ']':28s} {_fmt(sp['nominal'][ax][key]):>9s} "
                  f"{_fmt(s['worst']):>9s} {_fmt(pct):>9s} {_fmt(s['median']):>9s}")


def spread_figure(sp, path):
    """Empirical CDFs of the margins over the Monte-Carlo plants (a JSON-ready
    :meth:`MarginSpread.as_dict`), per axis and quantity, the nominal loop's value dashed;
    an unstable plant at a margin of 0, an infinite margin counted in the panel's note."""
    from twinrotor.analysis.robustness import SPREAD_QUANTITIES
    from twinrotor.viz.plots import plt, save_figure

    n = len(SPREAD_QUANTITIES)
    fig, axes = plt.subplots(2, n + 1, figsize=(3.3 * (n + 1), 6.4), squeeze=False,
                             layout="constrained")
    draws = sp["draws"]
    for i, ax_name in enumerate(("pitch", "yaw")):
        for j, (key, unit, what, _) in enumerate(SPREAD_QUANTITIES):
            a = axes[i, j]
            vals = [(0.0 if key != "peak_sensitivity" else math.inf) if not d["stable"] else
                    (math.inf if d[ax_name][key] is None else d[ax_name][key]) for d in draws]
            fin = np.sort([v for v in vals if math.isfinite(v)])
            if fin.size:
                a.step(fin, np.arange(1, fin.size + 1) / len(vals), where="post", lw=1.4)
            nom = sp["nominal"][ax_name][key]
            if nom is not None:
                a.axvline(nom, color="k", ls="--", lw=0.9, label="nominal")
            inf = len(vals) - fin.size
            a.set_title(f"{ax_name}: {what}" + (f" ({inf} infinite)" if inf else ""), fontsize=9)
            a.set_xlabel(f"{what} ({unit})")
            a.set_ylabel("fraction of the plants")
            a.set_ylim(0, 1.02)
            a.grid(alpha=0.3)
        axes[i, n].axis("off")
    a = axes[0, n]
    a.axis("on")
    rho = np.sort([d["spectral_radius"] for d in draws])
    a.step(rho, np.arange(1, rho.size + 1) / rho.size, where="post", lw=1.4)
    a.axvline(sp["nominal"]["spectral_radius"], color="k", ls="--", lw=0.9)
    a.axvline(1.0, color="r", ls=":", lw=0.9)
    a.set_title("spectral radius (dotted: 1, unstable beyond)", fontsize=9)
    a.set_xlabel("largest |closed-loop pole| (-)")
    a.set_ylabel("fraction of the plants")
    a.grid(alpha=0.3)
    st = sp["settings"]
    fig.suptitle(f"Margins of {sp['controller']} over {st['draws']} Monte-Carlo plants "
                 f"(dashed: the nominal plant), loop broken at each plant input, other axis "
                 f"{st['other_axis']}", fontsize=10)
    return save_figure(fig, path)
