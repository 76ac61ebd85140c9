"""The ``twinrotor animate`` command: its arguments (:func:`add_parser`) and its run (:func:`run`)."""

from __future__ import annotations

from twinrotor.cli.common import force_arg, input_paths, log_args, log_notes, out_file
from twinrotor.errors import TwinrotorInputError

__all__ = ["add_parser", "run"]


def add_parser(sub):
    """Add the ``animate`` command to the subparsers ``sub``."""
    p = sub.add_parser("animate", help="animate a run: the helicopter in 3-D beside its angle "
                       "and voltage traces (GIF, or MP4 with ffmpeg)",
                       description="Read the CSV of twinrotor simulate --out and write an "
                                   "animation: the base, the beam pitching and yawing, the two "
                                   "rotors with thrust arrows scaled by their voltage, beside the "
                                   "pitch, yaw (deg) and voltage traces with a moving time cursor. "
                                   "One frame every SPEED/FPS seconds of the run.")
    p.add_argument("run", metavar="RUN.csv", help="a run's log, as twinrotor simulate --out writes "
                   "it (or any log with t, theta, psi, u_theta, u_psi: CSV, Parquet, .mat)")
    log_args(p)
    p.add_argument("--out", required=True, metavar="FILE.gif|FILE.mp4",
                   help="the animation: .gif (Pillow) or .mp4 (needs ffmpeg)")
    force_arg(p)
    p.add_argument("--fps", type=float, default=20.0, help="frames per second (default 20)")
    p.add_argument("--speed", type=float, default=1.0,
                   help="run seconds per second of playback (default 1: real time)")
    p.add_argument("--start", type=float, default=None, metavar="S",
                   help="first time shown (s, default the log's start)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="length of the window shown (s, default to the log's end)")
    p.set_defaults(func=run)


def run(args) -> int:
    """``twinrotor animate``: animate a run: the helicopter in 3-D beside its angle and voltage
    traces (GIF, or MP4 with ffmpeg); returns the exit status."""
    from twinrotor.viz.animate import animate_run, check_output, frame_times, read_run

    from twinrotor.outdir import write_file

    out = out_file(check_output(args.out), "--out", args.force, None, args)
    log = read_run(args.run, args.columns, args.rows)
    log_notes([log])
    frames = frame_times(log.t, args.fps, args.speed, args.start, args.duration)
    u_max, title = _recorded_run(log)
    write_file(out, lambda tmp: animate_run(log, tmp, args.fps, args.speed, args.start,
                                            args.duration, u_max=u_max, title=title),
               "--out", args.force, inputs=input_paths(args))
    print(f"wrote {out}: {len(frames)} frames at {args.fps:g} frames/s, run time "
          f"{frames[0]:g}-{frames[-1]:g} s at speed {args.speed:g}")
    return 0


def _recorded_run(log):
    """The voltage limits and the figure title of a logged run, from the configuration its
    header records (``# changed:``); ``(None, None)`` where that does not rebuild (a key of a
    plug-in not loaded): the view then scales to the log."""
    import dataclasses

    from twinrotor.params import Config
    from twinrotor.viz.plots import run_title

    prov = log.provenance()
    try:
        config = Config().with_overrides(prov["changed"])
    except (TwinrotorInputError, TypeError, ValueError):
        return None, None
    config = dataclasses.replace(config, name=prov.get("config", config.name))
    plant = config.true_plant()
    return (plant.u_p_max, plant.u_y_max), run_title(prov.get("controller", log.name), config)
