"""The ``twinrotor reproduce`` command: its arguments (:func:`add_parser`) and its run (:func:`run`)."""

from __future__ import annotations

import sys
from twinrotor.cli.common import force_arg, out_dir

__all__ = ["add_parser", "run"]


def add_parser(sub):
    """Add the ``reproduce`` command to the subparsers ``sub``."""
    p = sub.add_parser("reproduce", help="reproduce the paper's Tables 5-8 and Figures 10-15",
                       description="Calibrate the disturbance gain, run all five schemes under the "
                                   "three disturbances with the compiled loop, and write a "
                                   "Markdown report with figures beside the published numbers.")
    p.add_argument("--out", default="reports/paper", metavar="DIR",
                   help="report directory (default reports/paper)")
    force_arg(p)
    p.add_argument("--quick", action="store_true", help="coarser grids and fewer seeds (seconds)")
    p.add_argument("--workers", type=int, default=None, help="threads (default: all cores)")
    p.set_defaults(func=run)


def run(args) -> int:
    """``twinrotor reproduce``: reproduce the paper's Tables 5-8 and Figures 10-15; returns the
    exit status."""
    from twinrotor.studies.reproduce import OUTPUT_FILES, reproduce

    out = out_dir(args.out, "reproduce", OUTPUT_FILES, args.force).create()
    res = reproduce(out, quick=args.quick, workers=args.workers,
                    progress=lambda msg: print(msg, file=sys.stderr, flush=True))
    cal = res.calibration
    afc = res.table[(res.table["scheme"] == "pid-afc")
                    & (res.table["metric"] != "steady_state_error")]
    print(f"fitted disturbance gains: pitch {cal.gain_pitch:.4g} N m, yaw {cal.gain_yaw:.4g} N m; "
          f"PID feed-forward k_ff = {cal.k_ff:g}; AFC IN = {cal.inertia_scale:.3g} x J")
    print(f"PID-AFC rows: largest difference {100 * afc['rel_diff'].abs().max():.1f} % "
          f"(settling time, overshoot, peak time)")
    for _, r in res.headline.iterrows():
        bw = (f"jerk band-limited to {r['bandwidth']:g} Hz" if r["bandwidth"] > 0
              else "per-sample jerk")
        print(f"jerk improvement of PID-AFC-IL over PID ({bw}), {r['disturbance']} "
              f"{r['axis']}: ours {r['ours']:.0f} %, paper {r['paper']:.0f} %")
    print(f"report written to {res.report} ({res.seconds:.0f} s)")
    return 0
