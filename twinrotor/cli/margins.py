"""The ``twinrotor margins`` command: its arguments (:func:`add_parser`) and its run (:func:`run`)."""

from __future__ import annotations

import json
import math

from twinrotor.cli.common import (
    CONTROLLER_HELP, base_config, choice, config_arg, force_arg, out_dir, plugin_arg,
    split_pair,
)
from twinrotor.errors import TwinrotorInputError

__all__ = ["add_parser", "run", "PLOT_FILES"]

#: The names ``margins --plot DIR`` writes (:class:`twinrotor.outdir.OutputDir`).
PLOT_FILES = ("*_bode.png", "*_nyquist.png", "*_step.png", "*_afc_ratio.png", "margins_spread.png")


def add_parser(sub):
    """Add the ``margins`` command to the subparsers ``sub``."""
    p = sub.add_parser("margins", help=_MARGINS_HELP, description=_MARGINS_DESCRIPTION)
    p.add_argument("--controller", default="pid", metavar="NAME|FILE.py",
                   help=CONTROLLER_HELP + " (default pid)")
    p.add_argument("--theta0", default="0", metavar="DEG|ref-min|ref-mean|ref-max",
                   help="operating point: the trim at this pitch reference (a bare number in deg, "
                        "default 0, or with a unit: 20deg, 0.35rad; within +/- plant.theta_max), "
                        "or the least, mean or largest value of the configured pitch reference")
    p.add_argument("--dt", type=float, metavar="S", help="sampling period (s, default 0.001)")
    p.add_argument("--plant", metavar="FILE", help="plant TOML file (default: Table 3 preset)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter (repeatable); see `twinrotor simulate --list-params`")
    p.add_argument("--other", default="closed", type=choice(("closed", "open"), "other"),
                   help="the other axis' loop while one axis is broken: closed (default) or open")
    p.add_argument("--step", metavar="DEG",
                   help="reference step of both axes for the linear/nonlinear comparison "
                        "(a bare number in deg, or 20deg, 0.35rad; default the config's 20 deg)")
    p.add_argument("--duration", type=float, metavar="S",
                   help="duration of the step comparison (s, default sim.duration)")
    p.add_argument("--quick", action="store_true",
                   help="skip the nonlinear step and the sampling-period table")
    p.add_argument("--afc-torque", default=None, type=choice(("true", "command", "model"),
                                                               "afc-torque"),
                   help="where the AFC's T' comes from (sets afc.torque): true, a torque sensor "
                        "on the plant's side of the break; command or model, the controller's "
                        "own command on its side (default: the configuration's)")
    p.add_argument("--draws", type=int, default=0, metavar="N",
                   help="also the margins of N Monte-Carlo plants: worst, 5th percentile, "
                        "median, fraction unstable (with --spread)")
    p.add_argument("--spread", action="append", default=[], metavar="FIELD=FRAC",
                   help="Monte-Carlo spread of a plant field, uniform +/- FRAC (repeatable)")
    p.add_argument("--pitch-range", default=None, metavar="LO,HI",
                   help="each draw's pitch uniform in [LO, HI] deg, e.g. --pitch-range=-20,30 "
                        "(default: --theta0)")
    p.add_argument("--mc-seed", type=int, default=0,
                   help="seed of the draws (the draws of sweep --draws, default 0)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", metavar="DIR",
                   help="write Bode, Nyquist, step and (AFC) stability-region PNGs into DIR "
                        "(with --draws, the margins' CDF over the plants too)")
    force_arg(p, "--plot")
    config_arg(p)
    plugin_arg(p)
    p.set_defaults(func=run)


def run(args) -> int:
    """``twinrotor margins``: stability margins of the discrete loop of any scheme at an operating
    point; returns the exit status."""
    from twinrotor.analysis.report import json_safe, margins_report, print_report, report_figures
    from twinrotor.controllers.user import resolve_scheme
    from twinrotor.params import parse_assignments

    scheme = resolve_scheme(args.controller)
    config = base_config(args)
    over = {}
    if args.dt is not None:
        if not (math.isfinite(args.dt) and args.dt > 0):
            raise TwinrotorInputError(f"--dt {args.dt!r}: must be a positive number of seconds")
        over["sim.dt"] = args.dt
        if args.duration is None:  # keep the default duration a whole number of samples
            over["sim.duration"] = max(round(config.value("sim.duration") / args.dt), 10) * args.dt
    if args.duration is not None:
        over["sim.duration"] = args.duration
    over.update(parse_assignments(args.set))
    if args.afc_torque is not None:
        over["afc.torque"] = args.afc_torque
    config = config.with_overrides(over)
    theta0 = _theta0_arg(args.theta0, config)
    spread = _spread_args(args, config)
    step = None
    if args.step is not None:
        a = _angle_arg("--step", args.step)
        if a == 0:
            raise TwinrotorInputError(f"--step {args.step!r}: must be a nonzero angle (deg)")
        step = (a, a)
    owner = out_dir(args.plot, "margins", PLOT_FILES, args.force, "--plot") if args.plot else None
    report, extras = margins_report(scheme, config, theta0=theta0, other=args.other, step=step,
                                    quick=args.quick)
    if spread is not None:
        from twinrotor.analysis.robustness import margin_spread

        report["spread"] = json_safe(margin_spread(config, scheme, args.draws, spread[0], theta0,
                                                   spread[1], args.mc_seed, args.other).as_dict())
    if owner is not None:
        plot_dir = owner.create()
        report["run"]["figures"] = [str(p) for p in report_figures(report, extras, plot_dir)]
        if spread is not None:
            from twinrotor.analysis.report import spread_figure

            report["run"]["figures"].append(str(spread_figure(report["spread"],
                                                              plot_dir / "margins_spread.png")))
    if args.json:
        print(json.dumps(json_safe(report), indent=2, allow_nan=False))
    else:
        print_report(report)
        if spread is not None:
            from twinrotor.analysis.report import print_spread

            print_spread(report["spread"])
    return 0 if report["closed_loop"]["stable"] else 1


def _spread_args(args, config):
    """``(spread, pitch range)`` of ``--draws``, ``--spread``, ``--pitch-range``; None without
    draws (refused when a spread or a range is given without them)."""
    from twinrotor.analysis.robustness import check_spread

    if args.draws < 0:
        raise TwinrotorInputError(f"--draws {args.draws}: must be >= 0")
    if not args.draws:
        if args.spread or args.pitch_range:
            raise TwinrotorInputError("--spread and --pitch-range need --draws N > 0 (the "
                                      "Monte-Carlo plants they spread)")
        return None
    if not args.spread:
        raise TwinrotorInputError("--draws needs --spread FIELD=FRAC (e.g. --spread J_p=0.2)")
    spread = tuple(split_pair(s, "--spread") for s in args.spread)
    check_spread(args.draws, spread, args.mc_seed)  # before the long work
    from twinrotor.engines.sweep import Sweep

    Sweep(axes=(("controller", ("pid",)),), draws=1, spread=spread)  # fields and fractions checked
    rng = None
    if args.pitch_range:
        parts = [p.strip() for p in str(args.pitch_range).split(",")]
        if len(parts) != 2:
            raise TwinrotorInputError(f"--pitch-range {args.pitch_range!r}: LO,HI in degrees")
        rng = tuple(_angle_arg("--pitch-range", p) for p in parts)
    return spread, rng


_MARGINS_HELP = "stability margins of the discrete loop of any scheme at an operating point"


_MARGINS_DESCRIPTION = (
    "Linearise the helicopter about the trim at pitch THETA0 and the scheme's own controller step "
    "(ca.jacobian of what simulate runs), build the discrete loop at the sampling period, and "
    "report per axis the gain and phase margins with their crossover frequencies, the disk margin "
    "and the peak sensitivity (loop broken at the plant input, the other axis closed unless "
    "--other open), the two-axis disk margin, the closed-loop poles with damping ratios, the "
    "linear reference step beside the nonlinear one and, for schemes with AFC, the interval of "
    "stable estimated-to-true inertia ratios IN/J and its dependence on the sampling period. "
    "Scheduled gains and learnt inertias are held at their operating values (listed). Exit 0: "
    "stable; 1: the nominal closed loop is unstable; 2: refused input.")


def _theta0_arg(text, config) -> float:
    """``--theta0``: degrees, or ``ref-min``/``ref-mean``/``ref-max`` of the configured pitch
    reference (rad)."""
    text = str(text).strip()
    if text in ("ref-min", "ref-mean", "ref-max"):
        from twinrotor.references import check_reference, reference_signal

        if "file" in (config.value("ref.kind_pitch"), config.value("ref.kind_yaw")):
            raise TwinrotorInputError(f"--theta0 {text}: the file reference is read by simulate; "
                                      "give the angle in degrees")
        check_reference(config)
        r = reference_signal(config)[0]
        return float({"ref-min": r.min, "ref-mean": r.mean, "ref-max": r.max}[text]())
    return _angle_arg("--theta0", text, ", or ref-min, ref-mean, ref-max")


def _angle_arg(flag, text, more="") -> float:
    """An angle option (rad): a bare number is in degrees (``--theta0 20``), a number with the
    suffix ``deg`` or ``rad`` in that unit (``20deg``, ``0.35rad``); finite."""
    from twinrotor.components import parse_quantity

    text = str(text).strip()
    try:
        value = math.radians(float(text))
    except ValueError:
        try:
            value = parse_quantity(flag, text, "rad")
        except TwinrotorInputError:
            raise TwinrotorInputError(f"{flag} {text!r}: an angle in degrees, or a number with "
                                      f"the unit deg or rad (20deg, 0.35rad){more}") from None
    if not math.isfinite(value):
        raise TwinrotorInputError(f"{flag} {text!r}: must be a finite angle (deg)")
    return value
