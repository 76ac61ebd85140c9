"""The ``twinrotor export-controller`` command: its arguments (:func:`add_parser`) and its run (:func:`run`)."""

from __future__ import annotations

import json

from twinrotor.cli.common import (
    CONTROLLER_HELP, base_config, config_arg, force_arg, input_paths, out_dir, out_file, plugin_arg,
)
from twinrotor.errors import TwinrotorInputError

__all__ = ["add_parser", "run"]


def add_parser(sub):
    """Add the ``export-controller`` command to the subparsers ``sub``."""
    p = sub.add_parser("export-controller", help="write the controller alone as C99 (source, "
                       "header, README) for a real-time loop on the rig; its runner, an FMU",
                       description="The loop's estimator and the scheme's step, every parameter "
                                   "baked in, a fixed-size state struct, no allocation: "
                                   "twinrotor_ctrl_init(s, r0, y0) and twinrotor_ctrl_step(s, r, y, u). "
                                   "--runner adds the C99 + POSIX real-time runner (UDP and serial "
                                   "I/O, timing log, watchdog, safety limits); --fmu writes an "
                                   "FMI 2.0 co-simulation FMU; --precision single makes it float32 "
                                   "and prints its difference to double precision over a run.")
    p.add_argument("--controller", required=True, metavar="NAME|FILE.py", help=CONTROLLER_HELP)
    p.add_argument("--out", metavar="DIR", help="directory for the C files (needed unless --fmu "
                   "is all you want)")
    p.add_argument("--runner", action="store_true", help="write the real-time runner beside the "
                   "controller (twinrotor_runner.c, I/O back-ends, Makefile)")
    p.add_argument("--fmu", metavar="FILE.fmu", help="write the controller as an FMI 2.0 "
                   "co-simulation FMU (needs FMPy: pip install 'twinrotor[fmi]')")
    p.add_argument("--precision", choices=("double", "single"), default="double",
                   help="C double (default) or float32 throughout (a microcontroller without a "
                        "double FPU); single prints its difference to double over a run")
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
    for a real-time loop on the rig, its runner and its FMU; returns the exit status."""
    from twinrotor.codegen.controller import EXPORT_FILES, controller_functions, export_controller
    from twinrotor.controllers.user import resolve_scheme
    from twinrotor.params import parse_assignments

    if not args.out and not args.fmu:
        raise TwinrotorInputError("give --out DIR (the C files) or --fmu FILE.fmu, or both")
    if args.runner and not args.out:
        raise TwinrotorInputError("--runner writes beside the controller: give --out DIR")
    if args.fmu and args.precision == "single":
        raise TwinrotorInputError("--fmu is a double-precision FMU (FMI's Real); export "
                                  "--precision single with --out alone")
    scheme = resolve_scheme(args.controller)
    config = base_config(args).with_overrides(parse_assignments(args.set))
    fmu = out_file(args.fmu, "--fmu", args.force, (".fmu",), args) if args.fmu else None
    if fmu:
        from twinrotor.rt.fmu import fmi_headers

        fmi_headers()  # refused in one line without FMPy, before any work
    owner = None
    if args.out:
        from twinrotor.rt.runner import RUNNER_FILES

        owner = out_dir(args.out, "export-controller",
                        EXPORT_FILES + (RUNNER_FILES if args.runner else ()), args.force)
    ex = controller_functions(scheme, config)  # refused configurations stop here
    paths = []
    if owner is not None:
        if args.runner:
            from twinrotor.rt.runner import write_runner

            paths += write_runner(scheme, config, owner.create(), args.precision)
        else:
            paths += export_controller(scheme, config, out=owner.create(), precision=args.precision)
    if fmu:
        from twinrotor.rt.fmu import export_controller_fmu

        from twinrotor.outdir import write_file

        paths.append(write_file(fmu, lambda tmp: export_controller_fmu(scheme, config, tmp),
                                "--fmu", args.force, inputs=input_paths(args)))
    diff = None
    if args.precision == "single":
        from twinrotor.rt.precision import precision_difference

        diff = precision_difference(scheme, config)
    if args.json:
        out = {"controller": ex.scheme, "files": [str(p) for p in paths], "dt_s": ex.dt,
               "reads_rates": ex.reads_rates, "state_size": len(ex.names),
               "state": list(ex.names), "precision": args.precision}
        if diff is not None:
            out["single_minus_double"] = {"samples": diff.samples, "du_max_V": list(diff.du_max),
                                          "du_rms_V": list(diff.du_rms),
                                          "dangle_max_rad": list(diff.dangle_max),
                                          "dangle_rms_rad": list(diff.dangle_rms)}
        print(json.dumps(out, indent=2))
    else:
        for p in paths:
            print(p)
        print(f"{ex.scheme}: call twinrotor_ctrl_step every {ex.dt:g} s; "
              + ("it reads the measured rates y[2], y[3]" if ex.reads_rates
                 else "it estimates the rates itself (y[2], y[3] ignored)"))
        if args.runner:
            print(f"the runner: make -C {args.out}, then ./twinrotor_runner --help "
                  "(twinrotor plant-server answers it)")
        if diff is not None:
            print(diff.text())
    return 0
