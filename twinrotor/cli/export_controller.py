"""The ``twinrotor export-controller`` command: its arguments (:func:`add_parser`) and its run (:func:`run`)."""

from __future__ import annotations

import json
from twinrotor.cli.common import (
    CONTROLLER_HELP, base_config, config_arg, force_arg, out_dir, plugin_arg,
)

__all__ = ["add_parser", "run"]


def add_parser(sub):
    """Add the ``export-controller`` command to the subparsers ``sub``."""
    p = sub.add_parser("export-controller", help="write the controller alone as C99 (source, "
                       "header, README) for a real-time loop on the rig",
                       description="The loop's estimator and the scheme's step, every parameter "
                                   "baked in, a fixed-size state struct, no allocation: "
                                   "twinrotor_ctrl_init(s, r0, y0) and twinrotor_ctrl_step(s, r, y, u).")
    p.add_argument("--controller", required=True, metavar="NAME|FILE.py", help=CONTROLLER_HELP)
    p.add_argument("--out", required=True, metavar="DIR", help="directory for the three files")
    force_arg(p)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter (repeatable); see `twinrotor simulate --list-params`")
    p.add_argument("--plant", metavar="FILE", help="plant TOML file (default: Table 3 preset)")
    p.add_argument("--json", action="store_true", help="print what was written as JSON")
    config_arg(p)
    plugin_arg(p)
    p.set_defaults(func=run)


def run(args) -> int:
    """``twinrotor export-controller``: write the controller alone as C99 (source, header, README)
    for a real-time loop on the rig; returns the exit status."""
    from twinrotor.codegen.controller import EXPORT_FILES, controller_functions, export_controller
    from twinrotor.controllers.user import resolve_scheme
    from twinrotor.params import parse_assignments

    scheme = resolve_scheme(args.controller)
    config = base_config(args).with_overrides(parse_assignments(args.set))
    owner = out_dir(args.out, "export-controller", EXPORT_FILES, args.force)
    ex = controller_functions(scheme, config)  # refused configurations stop here
    paths = export_controller(scheme, config, owner.create())
    if args.json:
        print(json.dumps({"controller": ex.scheme, "files": [str(p) for p in paths],
                          "dt_s": ex.dt, "reads_rates": ex.reads_rates,
                          "state_size": len(ex.names), "state": list(ex.names)}, indent=2))
    else:
        for p in paths:
            print(p)
        print(f"{ex.scheme}: call twinrotor_ctrl_step every {ex.dt:g} s; "
              + ("it reads the measured rates y[2], y[3]" if ex.reads_rates
                 else "it estimates the rates itself (y[2], y[3] ignored)"))
    return 0
