"""The ``twinrotor export-plant`` command: its arguments (:func:`add_parser`) and its run (:func:`run`)."""

from __future__ import annotations

import json

from twinrotor.cli.common import base_config, config_arg, force_arg, input_paths, out_file

__all__ = ["add_parser", "run"]


def add_parser(sub):
    """Add the ``export-plant`` command to the subparsers ``sub``."""
    p = sub.add_parser("export-plant", help="write the derived plant as an FMI 2.0 "
                       "co-simulation FMU (the configured plant and rig options)",
                       description="The derived model with the configuration's plant and rig "
                                   "options (rotor lag, stops, friction, encoders), a fixed-step "
                                   "RK4 at sim.dt inside fmi2DoStep; inputs u_theta, u_psi (V), "
                                   "d_theta, d_psi (N m); outputs theta, psi, theta_dot, psi_dot, "
                                   "theta_meas, psi_meas, v_theta, v_psi; the plant's and the "
                                   "hardware's parameters tunable. Needs FMPy (the FMI headers): "
                                   "pip install 'twinrotor[fmi]'.")
    p.add_argument("--fmu", required=True, metavar="FILE.fmu", help="the FMU to write")
    force_arg(p, "--fmu")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter (repeatable); see `twinrotor simulate --list-params`")
    p.add_argument("--plant", metavar="FILE", help="plant TOML file (default: Table 3 preset)")
    p.add_argument("--json", action="store_true", help="print what was written as JSON")
    config_arg(p)
    p.set_defaults(func=run)


def run(args) -> int:
    """``twinrotor export-plant``: write the plant FMU; returns the exit status."""
    from twinrotor.params import parse_assignments
    from twinrotor.rt.fmu import export_plant_fmu, fmi_headers

    path = out_file(args.fmu, "--fmu", args.force, (".fmu",), args)
    config = base_config(args).with_overrides(parse_assignments(args.set))
    config.validate()
    fmi_headers()  # refused in one line without FMPy, before the build
    from twinrotor.outdir import write_file

    write_file(path, lambda tmp: export_plant_fmu(config, tmp), "--fmu", args.force,
               inputs=input_paths(args))
    dt = config.value("sim.dt")
    if args.json:
        print(json.dumps({"fmu": str(path), "step_s": dt, "fmi": "2.0 co-simulation"}, indent=2))
    else:
        print(f"wrote {path}: FMI 2.0 co-simulation, fixed step {dt:g} s")
    return 0
