"""The ``twinrotor replay`` command: its arguments (:func:`add_parser`) and its run (:func:`run`)."""

from __future__ import annotations

import json
import math
from pathlib import Path

from twinrotor.cli.common import (
    CONTROLLER_HELP, base_config, config_arg, force_arg, log_args, log_notes, out_dir, plugin_arg,
    split,
)
from twinrotor.errors import TwinrotorInputError

__all__ = ["add_parser", "run", "PLOT_FILES"]

#: The names ``replay --plot DIR`` writes (:class:`twinrotor.outdir.OutputDir`).
PLOT_FILES = ("*_replay.png",)


def add_parser(sub):
    """Add the ``replay`` command to the subparsers ``sub``."""
    p = sub.add_parser("replay", help="run the model on a log's voltages (or references) and "
                       "report the fit per output",
                       description="Open loop (default): the model driven by the log's voltages "
                                   "from the log's initial state; --closed-loop: the log's "
                                   "references through --controller and the model. Fit per "
                                   "output: 100 (1 - ||y - y_hat|| / ||y - mean(y)||) %. Logs: "
                                   "CSV or Parquet with t,u_theta,u_psi,theta,psi (s, V, rad; "
                                   "theta_meas/psi_meas preferred when present), or a QUARC .mat "
                                   "matrix (--rows).")
    p.add_argument("logs", nargs="+", metavar="LOG", help="log files (.csv, .parquet, .mat)")
    log_args(p)
    p.add_argument("--closed-loop", action="store_true",
                   help="replay the log's references (r_theta, r_psi) in closed loop")
    p.add_argument("--controller", default=None, metavar="NAME|FILE.py",
                   help=CONTROLLER_HELP + " (with --closed-loop; default pid)")
    p.add_argument("--plant", metavar="FILE", help="plant TOML file (default: Table 3 preset)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter (repeatable); see `twinrotor simulate --list-params`")
    p.add_argument("--plot", metavar="DIR", help="write measured against simulated angles, one "
                                                 "PNG per log, into DIR")
    force_arg(p, "--plot")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    config_arg(p)
    plugin_arg(p)
    p.set_defaults(func=run)


def run(args) -> int:
    """``twinrotor replay``: run the model on a log's voltages (or references) and report the fit
    per output; returns the exit status."""
    from twinrotor.ident.logs import parse_columns, read_logs
    from twinrotor.ident.replay import replay
    from twinrotor.params import parse_assignments

    config = base_config(args).with_overrides(parse_assignments(args.set))
    if args.controller and not args.closed_loop:
        raise TwinrotorInputError("--controller is for a closed-loop replay (--closed-loop); the "
                                  "open-loop replay runs the log's voltages")
    columns = parse_columns(args.columns) if args.columns else None
    rows = split(args.rows) if args.rows else None
    owner = out_dir(args.plot, "replay", PLOT_FILES, args.force, "--plot") if args.plot else None
    if args.controller:
        from twinrotor.controllers.user import resolve_scheme

        resolve_scheme(args.controller)
    logs = read_logs(args.logs, columns=columns, rows=rows, plant=config.true_plant())
    log_notes(logs)
    reps = [replay(log, args.controller, config, closed_loop=args.closed_loop) for log in logs]
    figures = []
    if owner is not None:  # after every replay: a refused log leaves no figure, no directory
        plot_dir = owner.create()
        stems = [Path(rp.log.name).stem for rp in reps]
        for rp, stem in zip(reps, stems):
            if stems.count(stem) > 1:  # a.csv and a.mat: both figures kept
                stem = rp.log.name.replace(".", "_")
            figures.append(str(rp.plot(plot_dir / f"{stem}_replay.png")))
    if args.json:
        recs = [rp.to_dict() for rp in reps]
        for rec, f, log in zip(recs, figures or [None] * len(recs), logs):
            rec["figure"] = f
            rec["log_notes"] = list(log.notes)
        print(json.dumps({"replays": recs}, indent=2, allow_nan=False))
    else:
        for rp in reps:
            f = rp.fit
            what = rp.mode + (f" under {rp.controller}" if rp.controller else "")
            fits = ", ".join(f"{label} {'-' if not math.isfinite(f[k]) else f'{f[k]:.2f}'} %"
                             for k, label in (("theta", "pitch"), ("psi", "yaw")))
            print(f"{rp.log.name}: {what} replay, {rp.log.n} samples at {rp.log.dt:g} s: fit {fits}")
            for note in rp.notes:
                print(f"note: {note}")
        for f in figures:
            print(f"wrote {f}")
    return 1 if any(rp.diverged for rp in reps) else 0
