"""The ``twinrotor sweep`` command: its arguments (:func:`add_parser`) and its run (:func:`run`)."""

from __future__ import annotations

import sys
from pathlib import Path

from twinrotor.cli.common import (
    choice, config_arg, force_arg, input_paths, out_file, plugin_arg, split, spread_needs_draws,
)
from twinrotor.errors import TwinrotorInputError
from twinrotor.limits import DEFAULT_CHUNK_SIZE

__all__ = ["add_parser", "run"]


def add_parser(sub):
    """Add the ``sweep`` command to the subparsers ``sub``."""
    p = sub.add_parser("sweep", help="run many scenarios through the compiled loop",
                       description="Run a sweep over controllers, disturbances and parameters "
                                   "(declared in TOML or on the command line) with the compiled "
                                   "closed loop; results go to DIR, chunk by chunk, and a rerun "
                                   "resumes.")
    p.add_argument("file", nargs="?", metavar="SWEEP.toml", help="sweep declaration (TOML)")
    p.add_argument("--controller", metavar="LIST",
                   help="controller axis, comma-separated (names or Python files)")
    p.add_argument("--disturbance", metavar="LIST", help="disturbance.kind axis, comma-separated")
    p.add_argument("--axis", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="another axis (repeatable); any key of simulate --list-params")
    p.add_argument("--seeds", metavar="N|A-B", help="disturbance.seed axis: 0..N-1 or A..B")
    p.add_argument("--draws", type=int, default=None, help="Monte-Carlo draws per combination")
    p.add_argument("--spread", action="append", default=[], metavar="FIELD=FRACTION",
                   help="Monte-Carlo spread of a plant field (uniform +/- fraction; repeatable)")
    p.add_argument("--mc-seed", type=int, default=None, help="seed of the Monte-Carlo draws")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter in every scenario (repeatable)")
    p.add_argument("--duration", type=float, metavar="S", help="simulated time per scenario (s)")
    p.add_argument("--dt", type=float, metavar="S", help="sampling period (s)")
    p.add_argument("--chunk-size", type=int, default=None,
                   help=f"scenarios per chunk (default {DEFAULT_CHUNK_SIZE}; a multiple of 8 keeps "
                        "every SIMD lane busy)")
    p.add_argument("--out", metavar="DIR", help="result directory (default sweeps/<digest>)")
    force_arg(p)
    p.add_argument("--format", default="parquet", type=choice(("parquet", "csv"), "format"),
                   help="table format on disk: parquet (default) or csv")
    p.add_argument("--workers", type=int, default=None, help="threads (default: all cores)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on this Dask scheduler (needs the cluster extra: pip install "
                        "'twinrotor[cluster]')")
    p.add_argument("--scheduler-timeout", type=float, default=60.0, metavar="S",
                   help="give up when the Dask cluster has had no worker for this long (s, default 60)")
    p.add_argument("--backend", default="c", type=choice(("c", "vm"), "backend"),
                   help="compiled C (default) or the CasADi VM")
    p.add_argument("--plot", metavar="FILE.png", help="draw a metric against an axis per controller")
    p.add_argument("--plot-metric", default="pitch_settling_time", help="result column to plot")
    p.add_argument("--plot-axis", default=None, help="axis for the plot's x (default: the last numeric axis)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    config_arg(p)
    plugin_arg(p)
    p.set_defaults(func=run)


def run(args) -> int:
    """``twinrotor sweep``: run many scenarios through the compiled loop; returns the exit
    status."""
    import time

    from twinrotor.model import PARAM_NAMES
    from twinrotor.params import parse_assignments
    from twinrotor.engines.sweep import Sweep, check_output, load_sweep_toml, plot_sweep, run_sweep

    sw = load_sweep_toml(args.file) if args.file else None
    axes = dict(sw.axes) if sw else {}
    from twinrotor.params import Config

    cfg = Config.resolve(args.config) if args.config else Config()
    if args.rig:
        cfg = cfg.with_rig(args.rig)
    base = cfg.overrides()
    base.update(dict(sw.base) if sw else {})
    draws, spread, mc_seed = ((sw.draws, dict(sw.spread), sw.mc_seed) if sw else (0, {}, 0))
    chunk = sw.chunk_size if sw else DEFAULT_CHUNK_SIZE
    if args.controller:
        axes["controller"] = tuple(split(args.controller))
    if args.disturbance:
        axes["disturbance.kind"] = tuple(split(args.disturbance))
    if args.seeds:
        axes["disturbance.seed"] = _seed_range(args.seeds)  # a range: cheap however long
    given = set()
    for item in args.axis:
        key, sep, vals = item.partition("=")
        if not sep or not vals:
            raise TwinrotorInputError(f"--axis {item!r}: expected KEY=V1,V2,...")
        key = key.strip()
        if key in given or key in ("controller", "disturbance.kind", "disturbance.seed") and (
                {"controller": args.controller, "disturbance.kind": args.disturbance,
                 "disturbance.seed": args.seeds}[key]):
            raise TwinrotorInputError(f"--axis {key} is given twice; give each axis once")
        given.add(key)
        axes[key] = tuple(parse_assignments([f"{key}={v}"])[key] for v in split(vals))
    if "controller" not in axes:
        axes = {"controller": ("pid-afc",), **axes}
    else:
        axes = {"controller": axes.pop("controller"), **axes}
    if args.duration is not None:
        base["sim.duration"] = args.duration
    if args.dt is not None:
        base["sim.dt"] = args.dt
    base.update(parse_assignments(args.set))
    if args.draws is not None:
        draws = args.draws
    spread_needs_draws(args.spread, draws)
    for item in args.spread:
        f, sep, v = item.partition("=")
        if not sep:
            raise TwinrotorInputError(f"--spread {item!r}: expected FIELD=FRACTION "
                                      f"(fields: {', '.join(PARAM_NAMES)})")
        try:
            spread[f.strip()] = float(v)
        except ValueError:
            raise TwinrotorInputError(f"--spread {item!r}: {v!r} is not a number") from None
    if args.mc_seed is not None:
        mc_seed = args.mc_seed
    if args.chunk_size is not None:
        chunk = args.chunk_size
    sweep = Sweep(axes=tuple(axes.items()), base=tuple(base.items()), draws=draws,
                  spread=tuple(spread.items()), mc_seed=mc_seed, chunk_size=chunk,
                  plugins=tuple(args.plugin) + (sw.plugins if sw else ()), config=cfg.name)
    sweep.check_table()  # the work limit, before anything is printed or claimed
    out = Path(args.out) if args.out else Path("sweeps") / f"sweep-{sweep.digest()}"
    plot_axis = None
    if args.plot:
        from twinrotor.metrics import metric_columns

        out_file(args.plot, "--plot", args.force, (".png",), args)
        if args.plot_metric not in metric_columns():
            raise TwinrotorInputError(f"--plot-metric {args.plot_metric!r}: valid: "
                                      + ", ".join(metric_columns()))
        plot_axis = args.plot_axis or next(
            (k for k, v in reversed(sweep.axes) if k != "controller"
             and all(isinstance(x, (int, float)) for x in v)), None)
        if plot_axis is None:
            raise TwinrotorInputError("--plot needs a numeric axis (--plot-axis KEY)")
        if plot_axis not in dict(sweep.axes) and plot_axis != "draw":
            raise TwinrotorInputError(f"--plot-axis {plot_axis!r} is not an axis of this sweep; "
                                      f"axes: {', '.join(k for k, _ in sweep.axes)}")
    from twinrotor.components import DISTURBANCES

    kinds = dict(sweep.axes).get("disturbance.kind", (sweep.base_config().value("disturbance.kind"),))
    seeded = [k for k in kinds if any(p.key == "disturbance.seed" for p in DISTURBANCES[k].params)]
    if "disturbance.seed" in dict(sweep.axes) and not seeded:
        print("twinrotor: warning: the seed axis changes no disturbance of this sweep ("
              f"{', '.join(kinds)}): its scenarios repeat", file=sys.stderr)
    check_output(sweep, out, args.format, args.force, args.backend)  # before any line
    print(f"sweep {sweep.digest()}: {sweep.n_scenarios} scenarios in {sweep.n_chunks} chunks "
          f"-> {out}", file=sys.stderr)
    t0 = time.perf_counter()
    df = run_sweep(sweep, out=out, workers=args.workers, scheduler=args.scheduler,
                   backend=args.backend, fmt=args.format,
                   progress=None if not args.no_progress else False,
                   scheduler_timeout=args.scheduler_timeout, force=args.force)
    elapsed = time.perf_counter() - t0
    print(f"{len(df)} scenarios, {elapsed:.2f} s; results in {out / ('results.' + args.format)}")
    summary_keys = [k for k, _ in sweep.axes if k in ("controller", "disturbance.kind")]
    cols = ["pitch_settling_time", "yaw_settling_time", "pitch_overshoot", "yaw_overshoot"]
    print(df.groupby(summary_keys)[cols + ["diverged"]].mean().to_string(float_format="%.3f"))
    _sweep_warnings(df, sweep)
    if args.plot:
        from twinrotor.viz.plots import config_label

        from twinrotor.outdir import write_file

        write_file(args.plot, lambda tmp: plot_sweep(df, args.plot_metric, plot_axis, tmp,
                                                     title=config_label(sweep.base_config())),
                   "--plot", args.force, inputs=input_paths(args))
        print(f"wrote {args.plot}")
    return 0


def _sweep_warnings(df, sweep):
    """One line per kind of warning in the table's ``warnings`` column: how many scenarios show
    it, and the first of them named by their axis values (an axis that did not settle is a
    note, as in simulate: a short run need not settle)."""
    keys = [k for k, _ in sweep.axes] + (["draw"] if sweep.draws else [])
    counts, named = {}, {}
    for lo in range(0, len(df), 10_000):  # a slice of records at a time: bounded memory
        for rec in df.iloc[lo:lo + 10_000][keys + ["warnings"]].to_dict("records"):
            text = rec["warnings"] if isinstance(rec["warnings"], str) else ""  # CSV: NaN if none
            for kind in filter(None, text.split("; ")):
                counts[kind] = counts.get(kind, 0) + 1
                if len(named.setdefault(kind, [])) < 3:
                    named[kind].append(", ".join(f"{k}={rec[k]}" for k in keys
                                                 if not (isinstance(rec[k], float) and rec[k] != rec[k])))
    for kind, n in counts.items():
        more = f" and {n - len(named[kind])} more" if n > len(named[kind]) else ""
        level = "note" if kind.endswith(" did not settle") else "warning"
        print(f"twinrotor: {level}: {n} of {len(df)} scenarios show {kind}: "
              + "; ".join(f"({s})" for s in named[kind]) + more
              + " (simulate one of them for the details)", file=sys.stderr)


def _seed_range(text):
    try:
        if "-" in text:
            a, b = text.split("-", 1)
            a, b = int(a), int(b)
            if b < a or a < 0:
                raise ValueError
            return range(a, b + 1)
        n = int(text)
        if n < 1:
            raise ValueError
        return range(n)
    except ValueError:
        raise TwinrotorInputError(f"--seeds {text!r}: expected N (seeds 0..N-1) or A-B "
                                  "(whole numbers, A <= B)") from None
