"""The ``twinrotor rig-study`` command: its arguments (:func:`add_parser`) and its run (:func:`run`)."""

from __future__ import annotations

import sys

from twinrotor.cli.common import force_arg, out_dir, plugin_arg
from twinrotor.errors import TwinrotorInputError

__all__ = ["add_parser", "run"]


def add_parser(sub):
    """Add the ``rig-study`` command to the subparsers ``sub``."""
    p = sub.add_parser("rig-study", help="the AFC's feasibility map on the rig (--rig quanser): "
                       "estimator bandwidth x IN/J against PID",
                       description="Sweeps the rate/acceleration estimator and the AFC's IN/J for "
                                   "the AFC schemes and PID on the rig, under each disturbance; "
                                   "writes DIR/report.md and its figures.")
    p.add_argument("--out", default="reports/rig", metavar="DIR",
                   help="report directory (default reports/rig)")
    force_arg(p)
    p.add_argument("--quick", action="store_true", help="a coarse grid (about a minute)")
    p.add_argument("--workers", type=int, default=None, help="threads (default: all cores)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter of the rig configuration (repeatable)")
    p.add_argument("--config", metavar="NAME|FILE.toml",
                   help="start from a named configuration or a TOML file (then --rig quanser)")
    plugin_arg(p)
    p.set_defaults(func=run)


def run(args) -> int:
    """``twinrotor rig-study``: the AFC's feasibility map on the rig (--rig quanser): estimator
    bandwidth x IN/J against PID; returns the exit status."""
    from twinrotor.params import Config, parse_assignments
    from twinrotor.studies.rig_report import OUTPUT_FILES, write_report
    from twinrotor.studies.rig_study import feasibility_map

    owner = out_dir(args.out, "rig-study", OUTPUT_FILES, args.force)
    if args.workers is not None and args.workers < 1:
        raise TwinrotorInputError(f"--workers {args.workers}: must be at least 1")
    config = (Config.resolve(args.config) if args.config else Config()).with_rig("quanser")
    config = config.with_overrides(parse_assignments(args.set))
    config.validate()
    out = owner.create()
    res = feasibility_map(config, quick=args.quick, workers=args.workers,
                          progress=lambda msg: print(msg, file=sys.stderr, flush=True))
    report = write_report(res, out)
    rec = res.recommended
    sat = rec.get("saturation_max")
    sat = "" if sat is None else f", saturated up to {100 * sat:.1f} % of the time"
    print(f"{'recommended' if rec.get('qualifies', rec['beats_pid']) else 'no setting qualifies; closest'}: "
          f"est.kind = {rec['est.kind']}, est.bandwidth = {rec['est.bandwidth']:g} Hz, "
          f"afc.inertia_scale = {rec['afc.inertia_scale']:g} (PID-AFC "
          f"{'beats' if rec['beats_pid'] else 'does not beat'} PID there{sat})")
    print(f"report written to {report} ({res.seconds:.0f} s)")
    return 0
