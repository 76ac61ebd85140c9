"""The ``twinrotor compare`` command: its arguments (:func:`add_parser`) and its run (:func:`run`)."""

from __future__ import annotations

import sys

from twinrotor.cli.common import (
    config_arg, force_arg, out_dir, plugin_arg, protocol_args, protocol_of, split_pair,
    spread_needs_draws,
)
from twinrotor.errors import TwinrotorInputError

__all__ = ["add_parser", "run"]


def add_parser(sub):
    """Add the ``compare`` command to the subparsers ``sub``."""
    p = sub.add_parser("compare", help="every registered scheme under the same tests, nominal "
                       "and Monte-Carlo plants, ranked; the AFC against a disturbance observer",
                       description="Every scheme through the rig's encoders and one rate filter "
                                   "(--ideal-sensors: the exact state), held to the same "
                                   "robustness bounds; optionally tuned first with the same "
                                   "effort per parameter on the score it is ranked by (the "
                                   "disturbance-induced error). Score, margins over the plants, "
                                   "settling, overshoot, IAE/ITAE, effort, chatter, jerk, "
                                   "saturation and the share of stable, settled runs, mean +/- "
                                   "sd; writes DIR/compare.md and its figures.")
    p.add_argument("--out", default="reports/compare", metavar="DIR",
                   help="report directory (default reports/compare)")
    force_arg(p)
    p.add_argument("--draws", type=int, default=20, help="Monte-Carlo plants (default 20; 0: none)")
    p.add_argument("--spread", action="append", default=None, metavar="FIELD=FRAC",
                   help="plant field and fraction of the Monte-Carlo spread (repeatable; default "
                        "+/-0.2 on J_p, J_y, m_h, l_cm, K_pp, K_yy, D_p, D_y)")
    p.add_argument("--controller", default=None, metavar="LIST",
                   help="comma-separated schemes (default: every registered one)")
    p.add_argument("--workers", type=int, default=None, help="threads (default: all cores)")
    p.add_argument("--no-dob-study", action="store_true", help="skip the AFC/DOB study")
    p.add_argument("--tune", type=int, default=None, nargs="?", const=150, metavar="N",
                   help="tune every scheme first with the same optimiser, N evaluations per "
                        "tuned parameter (N / 6 generations of 6 points per parameter; --tune "
                        "alone: 150, 25 generations), the training set and the protocol, and rank "
                        "the tuned results on the held-out set")
    protocol_args(p)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter (repeatable)")
    config_arg(p)
    plugin_arg(p)
    p.set_defaults(func=run)


def run(args) -> int:
    """``twinrotor compare``: every registered scheme under the same tests, nominal and
    Monte-Carlo plants, ranked; the AFC against a disturbance observer; returns the exit
    status."""
    from twinrotor.studies.compare import OUTPUT_FILES, SPREAD, compare_schemes, write_report
    from twinrotor.controllers.user import resolve_scheme
    from twinrotor.params import Config, parse_assignments

    spread_needs_draws(args.spread, args.draws)
    owner = out_dir(args.out, "compare", OUTPUT_FILES, args.force)
    if args.draws < 0:
        raise TwinrotorInputError(f"--draws {args.draws}: must be >= 0")
    if args.workers is not None and args.workers < 1:
        raise TwinrotorInputError(f"--workers {args.workers}: must be at least 1")
    spread = SPREAD
    if args.spread:
        spread = tuple((k, float(v)) for k, v in (split_pair(s, "--spread") for s in args.spread))
    from twinrotor.engines.sweep import Sweep

    Sweep(axes=(("controller", ("pid",)),), draws=1, spread=tuple(spread))  # checked before the runs
    schemes = None
    if args.controller is not None:
        if not args.controller.strip():
            raise TwinrotorInputError("--controller '': empty; a comma-separated list of schemes "
                                      "(leave it out for every registered one)")
        schemes = tuple(resolve_scheme(c.strip()).name for c in args.controller.split(","))
    config = (Config.resolve(args.config) if args.config else Config())
    config = config.with_overrides(parse_assignments(args.set))
    if args.rig:
        config.with_rig(args.rig).validate()
    config.validate()
    from twinrotor.studies.compare import compare_work
    from twinrotor.components import SCHEMES

    protocol = protocol_of(args)
    compare_work(schemes or SCHEMES.names(), args.draws, config, not args.no_dob_study,
                 args.tune)  # before --out
    out = owner.create()
    res = compare_schemes(schemes, config, draws=args.draws, spread=spread, workers=args.workers,
                          rig=args.rig, dob=not args.no_dob_study, tune=args.tune,
                          protocol=protocol,
                          progress=lambda msg: print(msg, file=sys.stderr, flush=True))
    res.options = _options(args, schemes)  # the report's rerun commands
    path = write_report(res, out)
    from twinrotor.studies.compare import headline, protocol_warning

    print(headline(res))
    if protocol_warning(res):
        print(f"twinrotor: warning: {protocol_warning(res)}", file=sys.stderr)
    print(f"report written to {path} ({res.seconds:.0f} s)")
    return 0


def _options(args, schemes) -> tuple:
    """The options of this command line that shape the comparison, as words (the report's rerun
    commands): those beyond --rig, --ideal-sensors, --draws and --tune, which it writes itself."""
    out = []
    if args.config:
        out += ["--config", args.config]
    if schemes:
        out += ["--controller", ",".join(schemes)]
    for s in args.spread or ():
        out += ["--spread", s]
    for flag, v in (("--max-ms", args.max_ms), ("--min-disk-margin", args.min_disk_margin),
                    ("--max-noise-gain", args.max_noise_gain)):
        if v is not None:
            out += [flag, str(v)]
    if args.no_dob_study:
        out.append("--no-dob-study")
    for s in args.set or ():
        out += ["--set", s]
    for f in getattr(args, "plugin", None) or ():
        out += ["--plugin", str(f)]
    return tuple(out)
