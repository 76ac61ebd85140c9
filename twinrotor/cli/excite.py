"""The ``twinrotor excite`` command: its arguments (:func:`add_parser`) and its run (:func:`run`)."""

from __future__ import annotations

import json
import math
from twinrotor.cli.common import (
    CONTROLLER_HELP, base_config, config_arg, force_arg, input_paths, out_file, plugin_arg,
)

__all__ = ["add_parser", "run"]


def add_parser(sub):
    """Add the ``excite`` command to the subparsers ``sub``."""
    p = sub.add_parser("excite", help="run an informative closed-loop experiment and write its "
                       "log; say which parameters it pins down",
                       description="Chirps (default) or periodic multisines (--signal "
                                   "multisine, for a frequency response) as references of both "
                                   "axes under a controller (PID by default) on the rig (--rig "
                                   "quanser), within the pitch range and the voltage limits (an "
                                   "axis whose voltage sits at its limit in more than 1 % of the "
                                   "samples after the lift-off is run again at 0.75 times the "
                                   "amplitude); writes the log (t, u_theta, u_psi, theta, psi as "
                                   "measured, r_theta, r_psi) and prints the relative standard "
                                   "errors the Fisher information of the log predicts per "
                                   "parameter.")
    p.add_argument("--out", required=True, metavar="LOG.csv", help="the log to write (CSV)")
    force_arg(p)
    p.add_argument("--duration", type=float, default=60.0, metavar="S",
                   help="experiment length (s, default 60)")
    p.add_argument("--controller", default="pid", metavar="NAME|FILE.py",
                   help=CONTROLLER_HELP + " (default pid)")
    p.add_argument("--signal", default="chirp", choices=("chirp", "multisine"),
                   help="the references: chirp (default) or multisine (periodic, zippered: pitch "
                        "on the odd harmonics, yaw on the even ones, up to 5 Hz)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the measurement noise and of the multisine's phases")
    p.add_argument("--plant", metavar="FILE", help="plant TOML file (default: Table 3 preset)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter (repeatable); see `twinrotor simulate --list-params`")
    p.add_argument("--json", action="store_true", help="print the prediction as JSON")
    config_arg(p)
    plugin_arg(p)
    p.set_defaults(func=run)


def run(args) -> int:
    """``twinrotor excite``: run an informative closed-loop experiment and write its log; say
    which parameters it pins down; returns the exit status."""
    import twinrotor
    from twinrotor.controllers.user import resolve_scheme
    from twinrotor.ident.excite import excite, predicted_errors, write_log
    from twinrotor.params import parse_assignments
    from twinrotor.result import provenance_lines

    scheme = resolve_scheme(args.controller)
    out = out_file(args.out, "--out", args.force, (".csv",), args)
    config = base_config(args).with_overrides(parse_assignments(args.set))
    exp = excite(scheme, config, duration=args.duration, seed=args.seed, signal=args.signal)
    log, res = exp.log, exp.result
    pred = predicted_errors(log, res.config)
    over = res.config.overrides()
    # the run's provenance as simulate --out writes it (version, config, digest, changed, seeds)
    prov = [line[2:] for line in provenance_lines(res.controller, res.config)]
    from twinrotor.outdir import write_file

    comments = prov + [
        f"twinrotor {twinrotor.__version__} excite: controller {res.controller}, rig "
        f"{args.rig or 'none'}, duration {args.duration:g} s, dt {res.config.value('sim.dt'):g} s, "
        f"seed {args.seed}, signal {args.signal}",
        f"design: {exp.summary()}",
        "columns: t [s], u_theta u_psi [V] applied, theta psi [rad] measured (encoders), "
        "r_theta r_psi [rad] references",
        "config: " + ", ".join(f"{k}={v}" for k, v in over.items()),
        f"plant: {res.config.true_plant()}"]
    write_file(out, lambda tmp: write_log(log, tmp, comments), "--out", args.force,
               inputs=input_paths(args))
    pinned = pred.pinned()
    if args.json:
        print(json.dumps({"log": str(out), "samples": log.n, "dt_s": log.dt,
                          "sigma_rad": [float(s) for s in pred.sigma],
                          "parameters": {n: {"value": float(v), "rel_se": (float(s) if
                                                                          math.isfinite(s) else None),
                                             "pinned": pinned[n]}
                                         for n, v, s in zip(pred.free, pred.values, pred.rel_se)},
                          "signal": exp.signal, "scale": list(exp.scale),
                          "amplitude_rad": list(exp.amplitude),
                          "saturated_fraction": list(exp.saturated),
                          "saturated_fraction_after_settle": list(exp.saturated_after_settle),
                          "design_runs": exp.runs, "within_limits": exp.within_limits,
                          "warnings": list(log.flags)}, indent=2, allow_nan=False))
    else:
        print(f"wrote {out}: {log.n} samples at {log.dt:g} s under {res.controller}")
        print(f"design: {exp.summary()}")
        print(f"relative standard errors predicted by the Fisher information of this log (noise: "
              f"encoder quantisation, sigma = {pred.sigma[0]:.3g} rad pitch, {pred.sigma[1]:.3g} "
              f"rad yaw; m_h, g and the limits fixed):")
        print(pred.table())
        bad = [n for n, ok in pinned.items() if not ok]
        print("not pinned down (rel. s.e. > 1 %): " + (", ".join(bad) if bad else "none"))
    return 0
