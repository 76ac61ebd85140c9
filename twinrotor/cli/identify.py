"""The ``twinrotor identify`` command: its arguments (:func:`add_parser`) and its run (:func:`run`)."""

from __future__ import annotations

import sys

from twinrotor.cli.common import base_config, config_arg, force_arg, out_dir, split
from twinrotor.errors import TwinrotorInputError

__all__ = ["add_parser", "run"]


def add_parser(sub):
    """Add the ``identify`` command to the subparsers ``sub``."""
    p = sub.add_parser("identify", help="estimate the model's parameters from rig logs "
                       "(grey-box output error, multiple shooting, IPOPT)",
                       description="Fit the free parameters of the derived model to logged "
                                   "voltages and angles; refuse free parameters the logs cannot "
                                   "tell apart; write DIR/identified.toml (a --config file), "
                                   "DIR/report.md (estimates +/- s.e., correlation, fit %) and "
                                   "figures. Exit 1 if the fit did not converge.")
    p.add_argument("logs", nargs="+", metavar="LOG", help="log file(s): CSV or Parquet "
                   "t,u_theta,u_psi,theta,psi (s, V, V, rad, rad), or a .mat (see replay)")
    p.add_argument("--free", default="", metavar="KEYS", help="plant fields to free besides the "
                   "default J_p,J_y,K_pp,K_yy,D_p,D_y (comma list)")
    p.add_argument("--fix", default="", metavar="KEYS", help="fields to hold at the starting plant "
                   "(comma list; m_h and l_cm are fixed unless --free names them)")
    p.add_argument("--rotor-lag", action="store_true", help="model a first-order thrust lag per "
                   "rotor and estimate tau_pitch, tau_yaw (s)")
    p.add_argument("--deadzone", action="store_true", help="estimate the voltage dead zone of "
                   "each rotor, deadzone_pitch, deadzone_yaw (V; with --rotor-lag, on whose "
                   "voltage it acts)")
    p.add_argument("--coulomb", action="store_true", help="model Coulomb friction -F_c tanh(w / "
                   "0.01 rad/s) per axis and estimate coulomb_pitch, coulomb_yaw (N m)")
    p.add_argument("--validate", metavar="LOG", help="a held-out log: its fit with the identified "
                   "model, simulated open loop")
    p.add_argument("--plant", metavar="FILE", help="starting plant TOML file (default: Table 3 preset)")
    p.add_argument("--interval", type=float, default=0.05, metavar="S",
                   help="shooting interval (s, default 0.05)")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter of the rig the logs came from (repeatable)")
    force_arg(p)
    config_arg(p)  # the rig the logs came from: hardware start values, base of identified.toml
    p.set_defaults(func=run)


def run(args) -> int:
    """``twinrotor identify``: estimate the model's parameters from rig logs (grey-box output
    error, multiple shooting, IPOPT); returns the exit status."""
    from twinrotor.ident.estimate import free_names, identify
    from twinrotor.ident.logs import read_log, read_logs
    from twinrotor.ident.report import OUTPUT_FILES, write_outputs
    from twinrotor.params import parse_assignments

    owner = out_dir(args.out, "identify", OUTPUT_FILES, args.force)
    if not 0 < args.interval <= 10:
        raise TwinrotorInputError(f"--interval {args.interval}: must be in (0, 10] s")
    names = free_names(split(args.free), split(args.fix), args.rotor_lag, args.deadzone,
                       args.coulomb)
    base = base_config(args).with_overrides(parse_assignments(args.set))
    plant = base.plant
    logs = read_logs(args.logs, plant=plant)
    validate = read_log(args.validate, plant=plant) if args.validate else None
    out = owner.create()  # claimed (and locked) for the fit: a second identify is refused now
    try:
        est = identify(logs, plant=plant, free=names, rotor_lag=args.rotor_lag,
                       validate=validate, interval=args.interval, deadzone=args.deadzone,
                       coulomb=args.coulomb, base=base)
    except BaseException:
        owner.discard()
        raise
    if not est.converged:
        owner.discard()
        print(f"twinrotor: identify did not converge ({est.status} after {est.iterations} "
              "iterations); nothing written", file=sys.stderr)
        return 1
    paths = write_outputs(est, out)
    from twinrotor.text import text_table

    print(text_table([(n, f"{v:.6g}", f"+/- {e:.3g}", f"({ep:.2g} %)")
                      for n, s, v, e, ep in est.table()],
                     header=("parameter", "estimate", "s.e.", "rel. s.e.")))
    for f in est.fits:
        print(f"fit {f.name}{' (held out)' if f.held_out else ''}: pitch {f.fit[0]:.2f} %, "
              f"yaw {f.fit[1]:.2f} %")
    print(f"written: {paths['config']}, {paths['report']} ({est.seconds:.1f} s)")
    return 0
