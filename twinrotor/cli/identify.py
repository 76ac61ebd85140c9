"""The ``twinrotor identify`` command: its arguments (:func:`add_parser`) and its run (:func:`run`)."""

from __future__ import annotations

import json
import math
import sys

from twinrotor.cli.common import (
    base_config, config_arg, force_arg, log_args, log_notes, out_dir, split,
)
from twinrotor.errors import TwinrotorInputError

__all__ = ["add_parser", "run"]


def add_parser(sub):
    """Add the ``identify`` command to the subparsers ``sub``."""
    p = sub.add_parser("identify", help="estimate the model's parameters from rig logs "
                       "(grey-box output error, multiple shooting, IPOPT) and check them",
                       description="Fit the free parameters of the derived model to logged "
                                   "voltages and angles; refuse free parameters the logs cannot "
                                   "tell apart; hold the last 30 % of each log out for "
                                   "validation (the headline fit); test the residuals; write "
                                   "DIR/identified.toml (a --config file), DIR/report.md "
                                   "(estimates +/- robust and Gauss-Newton s.e., residual tests, "
                                   "correlation, fit %) and figures. Exit 1 if the fit did not "
                                   "converge or an estimate sits at a bound of its range (then "
                                   "no identified.toml, unless --allow-bound).")
    p.add_argument("logs", nargs="+", metavar="LOG", help="log file(s): CSV or Parquet "
                   "t,u_theta,u_psi,theta,psi (s, V, V, rad, rad; units in the header honoured), "
                   "or a .mat (--rows)")
    log_args(p)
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
    p.add_argument("--delay", action="store_true", help="estimate a transport delay per input, "
                   "delay_pitch, delay_yaw (s, sub-sample; identified.toml gets what the loop "
                   "simulates, sim.io_delay)")
    p.add_argument("--delay-max", type=float, default=0.02, metavar="S",
                   help="the largest delay searched (s, default 0.02)")
    p.add_argument("--validate", metavar="LOG", help="a log of its own for validation: its fit "
                   "with the identified model, simulated open loop (then nothing is held out of "
                   "the estimation logs)")
    p.add_argument("--holdout", type=float, default=None, metavar="F",
                   help="fraction of each log held out for validation (default 0.3, or 0 with "
                        "--validate; 0: none, the headline fit is then the estimation data's)")
    p.add_argument("--lags", type=int, default=None, metavar="M",
                   help="lags of the residual tests (samples; default 0.1 s of samples, at "
                        "least 25)")
    p.add_argument("--allow-bound", action="store_true",
                   help="write identified.toml even when an estimate sits at a bound (marked on "
                        "its first line)")
    p.add_argument("--frf", action="store_true",
                   help="estimate the frequency response per axis (Welch H1 with coherence; "
                        "with references, from them), overlay the model's, and the rotor lag and "
                        "delay from its phase")
    p.add_argument("--plant", metavar="FILE", help="starting plant TOML file (default: Table 3 preset)")
    p.add_argument("--interval", type=float, default=0.05, metavar="S",
                   help="shooting interval (s, default 0.05)")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter of the rig the logs came from (repeatable)")
    p.add_argument("--json", action="store_true",
                   help="print the estimates, both s.e., the residual tests and the checks as "
                        "one JSON object")
    force_arg(p)
    config_arg(p)  # the rig the logs came from: hardware start values, base of identified.toml
    p.set_defaults(func=run)


def run(args) -> int:
    """``twinrotor identify``: estimate the model's parameters from rig logs (grey-box output
    error, multiple shooting, IPOPT) and check them; returns the exit status."""
    from twinrotor.ident.estimate import free_names, identify
    from twinrotor.ident.logs import parse_columns, read_log, read_logs
    from twinrotor.ident.report import OUTPUT_FILES, write_outputs
    from twinrotor.params import parse_assignments

    owner = out_dir(args.out, "identify", OUTPUT_FILES, args.force)
    if not 0 < args.interval <= 10:
        raise TwinrotorInputError(f"--interval {args.interval}: must be in (0, 10] s")
    if args.holdout is not None and not 0 <= args.holdout < 0.9:
        raise TwinrotorInputError(f"--holdout {args.holdout}: must be a fraction in [0, 0.9)")
    if not (math.isfinite(args.delay_max) and 0 < args.delay_max <= 1):
        raise TwinrotorInputError(f"--delay-max {args.delay_max}: must be in (0, 1] s")
    if args.lags is not None and args.lags < 1:
        raise TwinrotorInputError(f"--lags {args.lags}: must be a whole number >= 1")
    names = free_names(split(args.free), split(args.fix), args.rotor_lag, args.deadzone,
                       args.coulomb, args.delay)
    base = base_config(args).with_overrides(parse_assignments(args.set))
    plant = base.plant
    columns = parse_columns(args.columns) if args.columns else None
    rows = split(args.rows) if args.rows else None
    logs = read_logs(args.logs, columns=columns, rows=rows, plant=plant)
    validate = read_log(args.validate, columns=columns, rows=rows,
                                                         plant=plant) if args.validate else None
    log_notes(logs + ([validate] if validate is not None else []))
    out = owner.create()  # claimed (and locked) for the fit: a second identify is refused now
    try:
        est = identify(logs, plant=plant, free=names, rotor_lag=args.rotor_lag,
                       validate=validate, interval=args.interval, deadzone=args.deadzone,
                       coulomb=args.coulomb, base=base, delay=args.delay,
                       delay_max=args.delay_max, holdout=args.holdout, lags=args.lags)
        frf = ()
        if args.frf and est.converged:
            from twinrotor.ident.frf import frequency_response

            frf = tuple(frequency_response(log, est) for log in logs)
    except BaseException:
        owner.discard()
        raise
    if not est.converged:
        owner.discard()
        print(f"twinrotor: identify did not converge ({est.status} after {est.iterations} "
              "iterations); nothing written", file=sys.stderr)
        return 1
    paths = write_outputs(est, out, args.allow_bound, logs, frf)
    failed = list(est.failed)
    if args.json:
        rec = est.to_dict()
        rec["written"] = {"config": None if paths["config"] is None else str(paths["config"]),
                          "report": str(paths["report"])}
        rec["notes"] = [n for log in logs for n in log.notes]
        rec["frf"] = [fr.to_dict() for fr in frf]
        print(json.dumps(rec, indent=2, allow_nan=False))
    else:
        print(f"{est.headline_kind} fit: pitch {est.headline[0]:.2f} %, yaw "
              f"{est.headline[1]:.2f} %" + (" (the last "
                                            f"{100 * _holdout(args):.0f} % of each log, not fitted)"
                                            if est.headline_kind == "held-out" and
                                            validate is None else ""))
        from twinrotor.text import text_table

        bound = {b.name for b in est.at_bound}
        print(text_table([(n, f"{v:.6g}", f"+/- {e:.3g}", f"({ep:.2g} %)", f"{g:.3g}",
                           "AT A BOUND" if n in bound else "")
                          for (n, s, v, e, ep), g in zip(est.table(), est.se_gn)],
                         header=("parameter", "estimate", "robust s.e.", "rel. s.e.",
                                 "Gauss-Newton s.e.", "")))
        for f in est.fits:
            print(f"fit {f.name}{' (held out)' if f.held_out else ''}: pitch {f.fit[0]:.2f} %, "
                  f"yaw {f.fit[1]:.2f} %")
        if est.feedback is not None:
            print(f"note: {est.feedback.text()}")
        for fr in frf:
            for line in fr.summary_lines():
                print(line)
        if paths["config"] is not None:
            print(f"written: {paths['config']}, {paths['report']} ({est.seconds:.1f} s)")
        else:
            print(f"written: {paths['report']} (no identified.toml: not a result)")
    if failed:  # an estimate at a bound (a fit that did not converge returned above)
        for line in failed:
            print(f"twinrotor: identify: {line}", file=sys.stderr)
        if not args.allow_bound:
            print("twinrotor: identify: no identified.toml written (--allow-bound writes it, "
                  "marked)", file=sys.stderr)
            return 1
    return 0


def _holdout(args):
    from twinrotor.ident.estimate import HOLDOUT

    return HOLDOUT if args.holdout is None else args.holdout
