"""The ``twinrotor`` command line: parse, call the library, write files.

Refused input (a bad parameter, file or value) prints one line on standard error and exits with
status 2, without a traceback.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from twinrotor.errors import TwinrotorInputError

__all__ = ["main", "derive_model_main"]


def main(argv=None) -> int:
    """Entry point of the ``twinrotor`` command; returns the exit status."""
    parser = _parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    return _run(args.func, args)


def derive_model_main(argv=None) -> int:
    """Entry point of the ``derive-model`` console script (same as ``twinrotor derive-model``)."""
    parser = argparse.ArgumentParser(prog="derive-model", description=_DERIVE_HELP)
    _derive_args(parser)
    return _run(_cmd_derive_model, parser.parse_args(argv))


def _run(func, args) -> int:
    try:
        return int(func(args) or 0)
    except TwinrotorInputError as exc:
        print(f"twinrotor: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("twinrotor: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into a reader that stopped (e.g. head)
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


_DERIVE_HELP = ("Derive the helicopter model symbolically and write the equations (Markdown) and "
                "the generated C of heli_ode and heli_step into generated/.")


def _parser():
    parser = argparse.ArgumentParser(
        prog="twinrotor",
        description="Twin-rotor helicopter: symbolic model, PID and active force control, "
                    "generated C and fast sweeps.")
    sub = parser.add_subparsers(title="commands", metavar="COMMAND")
    p = sub.add_parser("derive-model", help="derive the model and write generated/",
                       description=_DERIVE_HELP)
    _derive_args(p)
    p.set_defaults(func=_cmd_derive_model)

    p = sub.add_parser("simulate", help="simulate one closed-loop run and print its metrics",
                       description="Simulate a 20 deg pitch and yaw step under one control scheme "
                                   "and one disturbance; print the step metrics.")
    _config_args(p)
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    p.add_argument("--plot", metavar="FILE.png", help="draw pitch and yaw against the reference")
    p.add_argument("--out", metavar="FILE.csv", help="write every logged signal as CSV")
    p.add_argument("--list-params", action="store_true",
                   help="list the keys of --set with defaults and units, and exit")
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("sweep", help="run many scenarios through the compiled loop",
                       description="Run a sweep over controllers, disturbances and parameters "
                                   "(declared in TOML or on the command line) with the compiled "
                                   "closed loop; results go to DIR, chunk by chunk, and a rerun "
                                   "resumes.")
    p.add_argument("file", nargs="?", metavar="SWEEP.toml", help="sweep declaration (TOML)")
    p.add_argument("--controller", metavar="LIST", help="controller axis, comma-separated")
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
    p.add_argument("--chunk-size", type=int, default=None, help="scenarios per chunk (default 200)")
    p.add_argument("--out", metavar="DIR", help="result directory (default sweeps/<digest>)")
    p.add_argument("--format", default="parquet", type=_choice(("parquet", "csv"), "format"),
                   help="table format on disk: parquet (default) or csv")
    p.add_argument("--workers", type=int, default=None, help="threads (default: all cores)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="run on this Dask scheduler")
    p.add_argument("--backend", default="c", type=_choice(("c", "vm"), "backend"),
                   help="compiled C (default) or the CasADi VM")
    p.add_argument("--plot", metavar="FILE.png", help="draw a metric against an axis per controller")
    p.add_argument("--plot-metric", default="pitch_settling_time", help="result column to plot")
    p.add_argument("--plot-axis", default=None, help="axis for the plot's x (default: the last numeric axis)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_sweep)

    p = sub.add_parser("reproduce", help="reproduce the paper's Tables 5-8 and Figures 10-15",
                       description="Calibrate the disturbance gain, run all five schemes under the "
                                   "three disturbances with the compiled loop, and write a "
                                   "Markdown report with figures beside the published numbers.")
    p.add_argument("--out", default="reports/paper", metavar="DIR",
                   help="report directory (default reports/paper)")
    p.add_argument("--quick", action="store_true", help="coarser grids and fewer seeds (seconds)")
    p.add_argument("--workers", type=int, default=None, help="threads (default: all cores)")
    p.set_defaults(func=_cmd_reproduce)

    p = sub.add_parser("bench", help="benchmark the closed loop (steps per second, ratios)",
                       description="Closed-loop steps per second of a pure Python loop, the "
                                   "CasADi VM, the compiled C on one thread and on all cores, "
                                   "measured in one run.")
    p.add_argument("--controller", action="append", default=None,
                   type=_choice(("pid", "pid-afc", "pid-afc-il", "pid-afc-fl", "st-pid-afc"), "controller"),
                   help="scheme to measure (repeatable; default pid-afc-il and st-pid-afc)")
    p.add_argument("--scenarios", type=int, default=1000, help="scenarios for the all-core runs")
    p.add_argument("--duration", type=float, default=30.0, help="simulated seconds per scenario")
    p.add_argument("--workers", type=int, default=None, help="threads (default: all cores)")
    p.add_argument("--quick", action="store_true", help="a few scenarios of 1 s (seconds to run)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.set_defaults(func=_cmd_bench)

    from twinrotor.analysis.command import register as register_margins

    register_margins(sub)
    return parser


def _config_args(p, controller=True):
    from twinrotor.params import CONTROLLERS, DISTURBANCE_KINDS

    if controller:
        p.add_argument("--controller", default="pid-afc", type=_choice(CONTROLLERS, "controller"),
                       help=f"control scheme: {', '.join(CONTROLLERS)} (default pid-afc)")
    p.add_argument("--disturbance", default=None,
                   type=_choice(DISTURBANCE_KINDS, "disturbance"),
                   help=f"disturbance: {', '.join(DISTURBANCE_KINDS)} (default none; array "
                        "needs --disturbance-file)")
    p.add_argument("--disturbance-file", metavar="FILE",
                   help="user disturbance signal: a .npy or .csv of N or N x 2 values, one per sample")
    p.add_argument("--seed", type=int, help="seed of the random disturbance")
    p.add_argument("--duration", type=float, metavar="S", help="simulated time (s, default 30)")
    p.add_argument("--dt", type=float, metavar="S", help="sampling period and RK4 step (s, default 0.001)")
    p.add_argument("--plant", metavar="FILE", help="plant TOML file (default: Table 3 preset)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter (repeatable); see --list-params")


def _choice(valid, what):
    def parse(text):
        if text not in valid:
            raise argparse.ArgumentTypeError(
                f"unknown {what} {text!r}; valid: {', '.join(valid)}")
        return text
    return parse


def _config_from_args(args):
    from twinrotor.model import load_plant
    from twinrotor.params import Config

    config = Config(plant=load_plant(args.plant)) if args.plant else Config()
    pairs = []
    if args.disturbance is not None:
        pairs.append(("disturbance.kind", args.disturbance))
    if args.seed is not None:
        pairs.append(("disturbance.seed", str(args.seed)))
    if args.duration is not None:
        pairs.append(("sim.duration", str(args.duration)))
    if args.dt is not None:
        pairs.append(("sim.dt", str(args.dt)))
    return config.with_overrides(pairs + list(args.set))


def _load_disturbance_file(path):
    import numpy as np

    if path is None:
        return None
    try:
        if str(path).endswith(".npy"):
            return np.load(path)
        return np.loadtxt(path, delimiter=",", ndmin=1)
    except (OSError, ValueError) as exc:
        raise TwinrotorInputError(f"cannot read disturbance file {path}: {exc}") from None


def _derive_args(p):
    p.add_argument("--out", default="generated", metavar="DIR",
                   help="directory of the generated files (default: ./generated)")
    p.add_argument("--check", action="store_true",
                   help="write nothing; exit 1 if DIR differs from what the code derives")
    p.add_argument("--plant", metavar="FILE",
                   help="plant TOML file: also print its effective inertias and hover voltages")


def _cmd_derive_model(args) -> int:
    from twinrotor.codegen.sources import check_generated, write_generated
    from twinrotor.model import Plant, hover_voltages, load_plant

    plant = load_plant(args.plant) if args.plant else Plant()
    if args.check:
        stale = check_generated(args.out)
        if stale:
            print(f"{args.out}/ is stale: {', '.join(stale)} differ from the derivation; "
                  "run `twinrotor derive-model`", file=sys.stderr)
            return 1
        print(f"{args.out}/ matches the derivation")
        return 0
    names = write_generated(args.out)
    print(f"wrote {', '.join(str(Path(args.out) / n) for n in names)}")
    if args.plant:
        J = plant.inertia(0.0)
        u = hover_voltages(plant, 0.0)
        print(f"plant {args.plant}: effective inertia at theta = 0 deg: pitch {J[0]:.6g} kg m^2, "
              f"yaw {J[1]:.6g} kg m^2; hover voltages u_theta = {u[0]:.4f} V, "
              f"u_psi = {u[1]:.4f} V")
    return 0


def _cmd_simulate(args) -> int:
    import json

    from twinrotor.params import param_table

    if args.list_params:
        for key, default, unit, doc in param_table():
            print(f"{key:32s} {default!s:>22s}  [{unit}]  {doc}")
        return 0
    config = _config_from_args(args)
    w = _load_disturbance_file(args.disturbance_file)
    if w is not None and config.disturbance.kind != "array":
        config = config.with_overrides([("disturbance.kind", "array")])
    from twinrotor.closed_loop import simulate

    tr = simulate(args.controller, config, disturbance=w, log=bool(args.plot or args.out))
    result = _metrics_for_output(tr)
    if args.out:
        tr.to_csv(_writable(args.out))
    if args.plot:
        from twinrotor.plots import plot_responses

        plot_responses([tr], _writable(args.plot),
                       title=f"{args.controller.upper()}, {config.disturbance.kind} disturbance")
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        _print_metrics(result)
    return 1 if tr.diverged else 0


def _metrics_for_output(tr):
    """The metrics with steady-state error in degrees, plus run information."""
    c = tr.config
    m = tr.metrics
    out = {}
    for axis in ("pitch", "yaw"):
        a = m[axis]
        if a is None:
            out[axis] = None
            continue
        a = dict(a)
        a["steady_state_error"] = math.degrees(a["steady_state_error"])
        out[axis] = a
    out["run"] = {
        "controller": tr.controller, "disturbance": c.disturbance.kind,
        "seed": c.disturbance.seed, "duration_s": c.sim.duration, "dt_s": c.sim.dt,
        "reference_deg": [math.degrees(c.sim.ref_pitch), math.degrees(c.sim.ref_yaw)],
        "diverged": m["diverged"], "t_diverged_s": m["t_diverged"],
        "units": {"settling_time": "s", "overshoot": "%", "peak_time": "s",
                  "steady_state_error": "deg", "jerk_rms": "rad/s^3", "iae": "rad s",
                  "ise": "rad^2 s", "itae": "rad s^2", "control_energy": "V^2 s",
                  "saturation_fraction": "-"},
    }
    return out


def _print_metrics(result):
    run = result["run"]
    print(f"{run['controller']} under {run['disturbance']} disturbance, "
          f"{run['duration_s']:g} s at dt = {run['dt_s']:g} s")
    if run["diverged"]:
        print(f"DIVERGED at t = {run['t_diverged_s']:.3f} s: no metrics")
        return
    units = run["units"]
    keys = ["settling_time", "overshoot", "peak_time", "steady_state_error", "jerk_rms", "iae",
            "ise", "itae", "control_energy", "saturation_fraction"]
    print(f"{'metric':28s} {'pitch':>12s} {'yaw':>12s}")
    for k in keys:
        label = f"{k} [{units[k]}]"
        print(f"{label:28s} {result['pitch'][k]:12.5g} {result['yaw'][k]:12.5g}")
    for axis in ("pitch", "yaw"):
        if not result[axis]["settled"]:
            print(f"note: {axis} is outside the settling band at the end of the run")


def _cmd_sweep(args) -> int:
    import time

    from twinrotor.model import PARAM_NAMES
    from twinrotor.sweep import Sweep, load_sweep_toml, plot_sweep, run_sweep

    sw = load_sweep_toml(args.file) if args.file else None
    axes = dict(sw.axes) if sw else {}
    base = list(sw.base) if sw else []
    draws, spread, mc_seed = ((sw.draws, dict(sw.spread), sw.mc_seed) if sw else (0, {}, 0))
    chunk = sw.chunk_size if sw else 200
    if args.controller:
        axes["controller"] = tuple(_split(args.controller))
    if args.disturbance:
        axes["disturbance.kind"] = tuple(_split(args.disturbance))
    if args.seeds:
        axes["disturbance.seed"] = tuple(_seed_range(args.seeds))
    for item in args.axis:
        key, sep, vals = item.partition("=")
        if not sep or not vals:
            raise TwinrotorInputError(f"--axis {item!r}: expected KEY=V1,V2,...")
        axes[key.strip()] = tuple(_number_or_text(v) for v in _split(vals))
    if "controller" not in axes:
        axes = {"controller": ("pid-afc",), **axes}
    else:
        axes = {"controller": axes.pop("controller"), **axes}
    if args.duration is not None:
        base.append(f"sim.duration={args.duration}")
    if args.dt is not None:
        base.append(f"sim.dt={args.dt}")
    base += list(args.set)
    if args.draws is not None:
        draws = args.draws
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
    sweep = Sweep(axes=tuple(axes.items()), base=tuple(base), draws=draws,
                  spread=tuple(spread.items()), mc_seed=mc_seed, chunk_size=chunk)
    out = Path(args.out) if args.out else Path("sweeps") / f"sweep-{sweep.digest()}"
    plot_axis = None
    if args.plot:
        _writable(args.plot)
        plot_axis = args.plot_axis or next(
            (k for k, v in reversed(sweep.axes) if k != "controller"
             and all(isinstance(x, (int, float)) for x in v)), None)
        if plot_axis is None:
            raise TwinrotorInputError("--plot needs a numeric axis (--plot-axis KEY)")
        if plot_axis not in dict(sweep.axes) and plot_axis != "draw":
            raise TwinrotorInputError(f"--plot-axis {plot_axis!r} is not an axis of this sweep; "
                                      f"axes: {', '.join(k for k, _ in sweep.axes)}")
    kinds = dict(sweep.axes).get("disturbance.kind", (sweep.base_config().disturbance.kind,))
    if "disturbance.seed" in dict(sweep.axes) and "random" not in kinds:
        print("twinrotor: warning: the seed axis only changes the random disturbance; with "
              f"{', '.join(kinds)} its scenarios repeat", file=sys.stderr)
    print(f"sweep {sweep.digest()}: {sweep.n_scenarios} scenarios in {sweep.n_chunks} chunks "
          f"-> {out}", file=sys.stderr)
    t0 = time.perf_counter()
    df = run_sweep(sweep, out=out, workers=args.workers, scheduler=args.scheduler,
                   backend=args.backend, fmt=args.format,
                   progress=None if not args.no_progress else False)
    elapsed = time.perf_counter() - t0
    print(f"{len(df)} scenarios, {elapsed:.2f} s; results in {out / ('results.' + args.format)}")
    summary_keys = [k for k, _ in sweep.axes if k in ("controller", "disturbance.kind")]
    cols = ["pitch_settling_time", "yaw_settling_time", "pitch_overshoot", "yaw_overshoot"]
    print(df.groupby(summary_keys)[cols + ["diverged"]].mean().to_string(float_format="%.3f"))
    if args.plot:
        plot_sweep(df, args.plot_metric, plot_axis, args.plot)
        print(f"wrote {args.plot}")
    return 0


def _cmd_reproduce(args) -> int:
    from twinrotor.reproduce import reproduce

    out = _writable(Path(args.out) / "report.md").parent
    res = reproduce(out, quick=args.quick, workers=args.workers)
    cal = res.calibration
    afc = res.table[(res.table["scheme"] == "pid-afc")
                    & (res.table["metric"] != "steady_state_error")]
    print(f"fitted disturbance gains: pitch {cal.gain_pitch:.4g} N m, yaw {cal.gain_yaw:.4g} N m; "
          f"PID feed-forward k_ff = {cal.k_ff:g}; AFC IN = {cal.inertia_scale:.3g} x J")
    print(f"PID-AFC rows: largest difference {100 * afc['rel_diff'].abs().max():.1f} % "
          f"(settling time, overshoot, peak time)")
    for _, r in res.headline.iterrows():
        print(f"jerk improvement of PID-AFC-IL over PID, {r['disturbance']} {r['axis']}: "
              f"ours {r['ours']:.0f} %, paper {r['paper']:.0f} %")
    print(f"report written to {res.report} ({res.seconds:.0f} s)")
    return 0


def _cmd_bench(args) -> int:
    import json

    from twinrotor.bench import format_table, run_benchmark

    controllers = args.controller or ["pid-afc-il", "st-pid-afc"]
    n, dur = (20, 1.0) if args.quick else (args.scenarios, args.duration)
    if n < 1 or not dur > 0:
        raise TwinrotorInputError("--scenarios must be >= 1 and --duration > 0")
    results = [run_benchmark(c, scenarios=n, duration=dur, workers=args.workers,
                             python_steps=500 if args.quick else 3000) for c in controllers]
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        print(format_table(results))
    return 0


def _split(text):
    return [t.strip() for t in text.split(",") if t.strip()]


def _number_or_text(v):
    try:
        f = float(v)
    except ValueError:
        return v
    return int(f) if f.is_integer() and "." not in v and "e" not in v.lower() else f


def _seed_range(text):
    try:
        if "-" in text:
            a, b = text.split("-", 1)
            a, b = int(a), int(b)
            if b < a:
                raise ValueError
            return range(a, b + 1)
        n = int(text)
        if n < 1:
            raise ValueError
        return range(n)
    except ValueError:
        raise TwinrotorInputError(f"--seeds {text!r}: expected N (seeds 0..N-1) or A-B") from None


def _writable(path):
    """``path`` as a Path whose directory exists and is writable, else a TwinrotorInputError."""
    import os

    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise TwinrotorInputError(f"cannot create directory {parent}: {exc.strerror}") from None
    if not os.access(parent, os.W_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise TwinrotorInputError(f"cannot write {p}: permission denied")
    return p


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
