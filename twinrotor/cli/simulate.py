"""The ``twinrotor simulate`` command: its arguments (:func:`add_parser`) and its run (:func:`run`)."""

from __future__ import annotations

import json
import os
import sys

from twinrotor.cli.common import (
    CONTROLLER_HELP, base_config, config_arg, force_arg, input_paths, log_args, out_file,
    plugin_arg,
)
from twinrotor.errors import TwinrotorInputError

__all__ = ["add_parser", "run"]


def add_parser(sub):
    """Add the ``simulate`` command to the subparsers ``sub``."""
    p = sub.add_parser("simulate", help="simulate one closed-loop run and print its metrics",
                       description="Simulate a 20 deg pitch and yaw step under one control scheme "
                                   "and one disturbance; print the step metrics.")
    _config_args(p)
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    p.add_argument("--plot", metavar="FILE.png", help="draw angles, voltages, disturbance (and AFC internals)")
    p.add_argument("--out", metavar="FILE.csv", help="write every logged signal as CSV")
    p.add_argument("--animate", metavar="FILE.gif|FILE.mp4",
                   help="write the run as an animation (as twinrotor animate does with --out's CSV)")
    p.add_argument("--record", metavar="FILE.toml",
                   help="write the run's whole configuration (every value that differs from the "
                        "defaults, the plant's too): simulate --config FILE.toml replays the run")
    force_arg(p, "--out, --plot, --record or --animate")
    p.add_argument("--all-metrics", action="store_true",
                   help="print every metric (default: those of the run's kind of reference, the "
                        "single-step ones for a step and the tracking ones for a reference that "
                        "moves, and only where they apply; --json always holds every metric)")
    p.add_argument("--list-params", action="store_true",
                   help="list the keys of --set with defaults and units, and exit")
    p.add_argument("--list-controllers", action="store_true",
                   help="list the registered schemes, disturbances and metrics, and exit")
    p.set_defaults(func=run)


def run(args) -> int:
    """``twinrotor simulate``: simulate one closed-loop run and print its metrics; returns the
    exit status."""
    from twinrotor.params import param_table

    if args.list_params:
        config = _config_from_args(args)
        from twinrotor.text import text_table

        changed = config.changed()
        print(text_table([(key, "*" if key in changed else "", value, f"[{unit}]", doc)
                          for key, value, unit, doc in param_table(config)], align="<<><<"))
        print(f"* = changed from the defaults by the configuration {config.name} (--config, --rig, "
              f"--plant, --set): {len(changed)} value(s)")
        return 0
    if args.list_controllers:
        from twinrotor.components import DISTURBANCES, METRICS, REFERENCES, SCHEMES

        from twinrotor.text import text_table

        for title, reg in (("controllers", SCHEMES), ("disturbances", DISTURBANCES),
                           ("references", REFERENCES), ("metrics", METRICS)):
            print(f"{title}:")
            print(text_table([(c.name, c.description) for c in reg], align="<<", indent="  "))
        return 0
    from twinrotor.controllers.user import resolve_scheme
    from twinrotor.engines.run import simulate

    scheme = resolve_scheme(args.controller)
    config = _config_from_args(args)
    force = getattr(args, "force", False)
    out = out_file(args.out, "--out", force, (".csv",), args) if args.out else None
    plot = out_file(args.plot, "--plot", force, (".png",), args) if args.plot else None
    record = (out_file(args.record, "--record", force, (".toml",), args)
              if getattr(args, "record", None) else None)
    animate = None
    if getattr(args, "animate", None):
        from twinrotor.viz.animate import check_output

        animate = out_file(check_output(args.animate, "--animate"), "--animate", force, None, args)
    named = [p for p in (out, plot, record, animate) if p is not None]
    if len({os.path.abspath(p) for p in named}) < len(named):
        raise TwinrotorInputError("--out, --plot, --record and --animate name the same file; "
                                  "give each its own")
    if args.disturbance_file:
        if args.disturbance not in (None, "array"):
            raise TwinrotorInputError(f"--disturbance {args.disturbance} and --disturbance-file "
                                      "exclude each other (the file is the disturbance)")
        config = config.with_overrides({"disturbance.kind": "array"})
    w = _load_disturbance_file(args.disturbance_file, config.n_steps)
    ref = _load_reference_file(args.reference_file, config, args.columns, args.rows)
    if (args.columns or args.rows) and not args.reference_file:
        raise TwinrotorInputError("--columns and --rows describe --reference-file; "
                                  "give it")
    if args.seeds is not None:
        if plot or out or animate or w is not None or ref is not None:
            raise TwinrotorInputError("--seeds averages metrics over runs: it takes no --plot, --out, "
                                      "--animate or --disturbance-file")
        result = _seeds_json(scheme, config, args.seeds)
        if args.json:
            print(json.dumps(result, indent=2, allow_nan=False))
        else:
            _print_metrics(result, config, args.all_metrics)
        return 0
    if config.n_steps > 1_000_000:  # a progress bar for long runs only (tqdm: 0.1 s to import)
        from tqdm import tqdm

        with tqdm(total=config.n_steps, unit="sample", desc="simulate", unit_scale=True,
                  disable=None) as bar:
            tr = simulate(scheme, config, disturbance=w, log=bool(plot or out or animate),
                          progress=bar.update, reference=ref)
    else:
        tr = simulate(scheme, config, disturbance=w, log=bool(plot or out or animate),
                      reference=ref)
    result = _result_json(tr)
    from twinrotor.outdir import write_file

    inputs = input_paths(args)
    if record:
        write_file(record, tr.config.save, "--record", force, inputs=inputs)
        result["provenance"]["recorded"] = str(record)
    if out:
        write_file(out, tr.to_csv, "--out", force, inputs=inputs)
    if plot:
        write_file(plot, tr.plot, "--plot", force, inputs=inputs)
    if animate:
        if tr.diverged:
            print(f"twinrotor: warning: --animate {animate}: the run diverged; no animation "
                  "written", file=sys.stderr)
        else:
            from twinrotor.viz.plots import run_title
            from twinrotor.viz.animate import animate_run, log_of_result

            plant = tr.config.true_plant()
            log = log_of_result(tr)
            write_file(animate, lambda tmp: animate_run(
                log, tmp, u_max=(plant.u_p_max, plant.u_y_max),
                title=run_title(tr.controller, tr.config)), "--animate", force, inputs=inputs)
    if args.json:
        print(json.dumps(result, indent=2, allow_nan=False))
    else:
        _print_metrics(result, tr.config, args.all_metrics)
    return 1 if tr.diverged else 0


def _config_args(p):
    p.add_argument("--controller", default="pid-afc", metavar="NAME|FILE.py",
                   help=CONTROLLER_HELP + " (default pid-afc)")
    p.add_argument("--disturbance", default=None, metavar="KIND",
                   help="disturbance.kind: none (default), sine, pulse, random, array (needs "
                        "--disturbance-file) or a registered one")
    p.add_argument("--disturbance-file", metavar="FILE",
                   help="user disturbance signal: a .npy or .csv of N or N x 2 values, one per sample")
    p.add_argument("--reference", metavar="KIND",
                   help="reference generator of both axes (ref.kind_pitch, ref.kind_yaw): step "
                        "(default), steps, square, sine, chirp, trapezoid, min-jerk, file or a "
                        "registered one")
    p.add_argument("--reference-file", metavar="FILE.csv",
                   help="references of both axes: a log with t, r_theta, r_psi (s, rad; CSV, "
                        "Parquet or .mat; ref_theta, ref_psi as --out writes them; units in the "
                        "header honoured), interpolated at the samples (sets ref.kind_* = file)")
    log_args(p, "the reference file's")
    p.add_argument("--seed", type=int, help="seed of the random disturbance")
    p.add_argument("--duration", type=float, metavar="S", help="simulated time (s, default 30)")
    p.add_argument("--dt", type=float, metavar="S", help="sampling period and RK4 step (s, default 0.001)")
    p.add_argument("--plant", metavar="FILE", help="plant TOML file (default: Table 3 preset)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter (repeatable); see --list-params")
    p.add_argument("--seeds", type=int, metavar="N",
                   help="average the random disturbance over seeds 0..N-1 (mean and sd of every "
                        "metric; compiled loop)")
    config_arg(p)
    plugin_arg(p)


def _config_from_args(args):
    from twinrotor.params import parse_assignments

    config = base_config(args)
    over = {}
    if getattr(args, "disturbance", None) is not None:
        over["disturbance.kind"] = args.disturbance
    if getattr(args, "seed", None) is not None:
        over["disturbance.seed"] = args.seed
    if getattr(args, "reference", None) is not None:
        over["ref.kind_pitch"] = over["ref.kind_yaw"] = args.reference
    if getattr(args, "reference_file", None):
        if getattr(args, "reference", None) not in (None, "file"):
            raise TwinrotorInputError(f"--reference {args.reference} and --reference-file exclude "
                                      "each other (the file is the reference)")
        over["ref.kind_pitch"] = over["ref.kind_yaw"] = "file"
    if args.duration is not None:
        over["sim.duration"] = args.duration
    if args.dt is not None:
        over["sim.dt"] = args.dt
    over.update(parse_assignments(args.set))
    return config.with_overrides(over)


def _load_disturbance_file(path, n=None):
    """The user's signal: a .npy, or a CSV of one or two columns (pitch, yaw), with or without a
    header; a CSV written by ``simulate --out`` gives its injected signal (``s_theta``,
    ``s_psi``). With ``n`` (duration / dt), a file that cannot hold n samples is refused from its
    header or size, before it is read."""
    import numpy as np

    if path is None:
        return None
    from twinrotor.limits import check_csv_file, check_npy_file
    from twinrotor.trailer import check_csv

    try:
        if str(path).endswith(".npy"):
            shape, _ = check_npy_file(path)  # from its header: nothing allocated for a file that lies
            if n is not None and shape not in ((n,), (n, 2)):
                raise TwinrotorInputError(f"disturbance file {path}: its header claims shape "
                                          f"{tuple(shape)}; expected ({n},) or ({n}, 2) "
                                          f"(duration / dt = {n} samples)")
            return np.load(path, allow_pickle=False)
        size = check_csv_file(path)  # from its size, before it is parsed
        check_csv(path, f"disturbance file {path}")  # whole: its trailer
        with open(path, encoding="utf-8") as fh:
            head, first = 0, fh.readline(1 << 20)
            while first.startswith("#") and head < _CSV_COMMENTS:  # simulate --out's provenance
                head, first = head + len(first), fh.readline(1 << 20)
        cells = [c.strip() for c in first.split(",")]
        if n is not None and size > head + len(first) + n * max(2, len(cells)) * _CSV_CELL:
            raise TwinrotorInputError(f"disturbance file {path}: {size:,} bytes is more than "
                                      f"{n:,} rows of {max(2, len(cells))} cells hold "
                                      f"({_CSV_CELL} characters each at most); expected "
                                      f"duration / dt = {n} rows")
        from twinrotor.logfile import is_number

        if all(is_number(c) for c in cells):
            return np.loadtxt(path, delimiter=",", ndmin=1, comments="#")
        import pandas as pd

        df = pd.read_csv(path, comment="#")
        names = {c.split(" [")[0].strip(): c for c in df.columns}
        if "s_theta" in names and "s_psi" in names:
            return df[[names["s_theta"], names["s_psi"]]].to_numpy(float)
        if df.shape[1] in (1, 2):
            return df.to_numpy(float)
        raise ValueError(f"a CSV with a header needs the columns s_theta and s_psi (as "
                         f"simulate --out writes) or one or two columns; it has {df.shape[1]}")
    except TwinrotorInputError:
        raise
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        raise TwinrotorInputError(f"cannot read disturbance file {path}: {exc}") from None


def _load_reference_file(path, config, columns=None, rows=None):
    """The ``file`` reference, read by the one log reader
    (:func:`twinrotor.references.read_reference_file`), interpolated at the run's samples."""
    if path is None:
        return None
    from twinrotor.references import read_reference_file

    return read_reference_file(path, config.n_steps, config.value("sim.dt"), columns, rows)


#: Characters of one CSV cell at most (a double's repr, a sign, spaces and the separator).
_CSV_CELL = 40


#: Characters of the comment lines (``#``) at the head of a CSV at most (simulate --out's provenance).
_CSV_COMMENTS = 1 << 20


def _result_json(tr):
    """The run as a JSON-ready dict: the flat metrics (SI units, NaN as null), units and run data."""
    from twinrotor.metrics import column_units
    from twinrotor.result import json_safe

    c = tr.config
    return json_safe({
        "controller": tr.controller,
        "provenance": c.provenance(),
        "metrics": dict(tr.metrics),
        "units": column_units(),
        "warnings": list(tr.warnings),
        "run": {"controller": tr.controller, "disturbance": c.value("disturbance.kind"),
                "seed": c.value("disturbance.seed"), "duration_s": c.value("sim.duration"),
                "dt_s": c.value("sim.dt"),
                "reference_kind": [c.value("ref.kind_pitch"), c.value("ref.kind_yaw")],
                "reference_rad": [c.value("sim.ref_pitch"), c.value("sim.ref_yaw")],
                **_jerk_settings(c),
                "diverged": tr.diverged, "t_diverged_s": tr.metrics["t_diverged"]},
    })


def _jerk_settings(config):
    """How the jerk metric of a run is defined (shown with every jerk figure)."""
    return {"jerk_bandwidth_hz": config.value("metrics.jerk_bandwidth"),
            "jerk_t0_s": config.value("metrics.jerk_t0")}


def _seeds_json(scheme, config, n):
    """The mean and sd of every metric over seeds 0..n-1 of the random disturbance (compiled)."""
    from twinrotor.components import DISTURBANCES
    from twinrotor.engines.run import simulate_seeds
    from twinrotor.result import json_safe
    from twinrotor.metrics import column_units

    kind = config.value("disturbance.kind")
    if not any(p.key == "disturbance.seed" for p in DISTURBANCES[kind].params):
        raise TwinrotorInputError(f"--seeds: the disturbance {kind!r} does not depend on the seed "
                                  "(use --disturbance random)")
    if n < 1:
        raise TwinrotorInputError(f"--seeds {n}: must be at least 1")
    st = simulate_seeds(scheme, config, n)  # chunk by chunk: the memory of one chunk
    return json_safe({
        "controller": scheme.name, "provenance": config.provenance(), "metrics": st.mean,
        "metrics_sd": st.sd, "units": column_units(),
        "warnings": [f"{v} of {n} seeds show {k}" for k, v in st.findings.items()],
        "run": {"controller": scheme.name, "disturbance": kind, "seeds": n,
                "duration_s": config.value("sim.duration"), "dt_s": config.value("sim.dt"),
                "reference_rad": [config.value("sim.ref_pitch"), config.value("sim.ref_yaw")],
                **_jerk_settings(config),
                "diverged": st.diverged,
                "t_diverged_s": None, "note": "mean over the seeds (booleans: the share of seeds); "
                "metrics_sd: their standard deviation"}})


def _print_metrics(result, config, all_metrics=False):
    """The run's metrics as a table: those of its kind of reference (the single-step ones for a
    step, the tracking ones for a reference that moves) that apply to it; every metric with
    ``all_metrics`` (``--all-metrics``), "-" where one does not apply."""
    from twinrotor.metrics import AXES, reference_of_outputs
    from twinrotor.text import run_words, text_table

    run, m, units = result["run"], result["metrics"], result["units"]
    print(run_words(run["controller"], config) + f", {run['duration_s']:g} s at dt = "
          f"{run['dt_s']:g} s"
          + (f", mean and sd over seeds 0-{run['seeds'] - 1}" if "seeds" in run else ""))
    if run["diverged"]:
        t = run["t_diverged_s"]
        print("DIVERGED" + (f" at t = {t:.3f} s" if t is not None else "") + ": no metrics")
    else:
        # per axis: "step" for the step reference, "moving" for any other
        moves = ["step" if config.value(f"ref.kind_{ax}") == "step" else "moving"
                 for ax in AXES]
        of = reference_of_outputs()
        keys = [k[len("pitch_"):] for k in m if k.startswith("pitch_") and k != "pitch_settled"]
        sd = result.get("metrics_sd")  # --seeds: the sd over the seeds beside each mean
        rows, hidden = [], set()
        for k in keys:
            kind = of.get(k, "any")
            vals = [m[f"{ax}_{k}"] if all_metrics or kind in ("any", mv) else None
                    for ax, mv in zip(AXES, moves)]
            if not all_metrics and all(v is None for v in vals):
                hidden.add("single-step" if kind == "step" and "step" not in moves else
                           "tracking" if kind == "moving" and "moving" not in moves else "n/a")
                continue
            cells = [f"{k} [{units[f'pitch_{k}']}]"]
            for ax, v in zip(AXES, vals):
                cells.append("-" if v is None else f"{v:.5g}")
                if sd is not None:
                    e = sd.get(f"{ax}_{k}") if v is not None else None
                    cells.append("-" if e is None else f"{e:.3g}")
            rows.append(cells)
        head = ("metric", "pitch", "yaw") if sd is None else \
            ("metric", "pitch mean", "pitch sd", "yaw mean", "yaw sd")
        print(text_table(rows, header=head))
        if hidden:
            what = [f"the {w} metrics" for w in ("single-step", "tracking") if w in hidden]
            what += ["those that do not apply to this run"] if "n/a" in hidden else []
            print(f"(--all-metrics adds {' and '.join(what)})")
        bw = run["jerk_bandwidth_hz"]
        print("jerk_rms: " + (f"band-limited at {bw:g} Hz" if bw > 0 else "per sample")
              + f", RMS from t = {run['jerk_t0_s']:g} s (metrics.jerk_bandwidth, metrics.jerk_t0)")
        for ax, mv in zip(AXES, moves):
            if mv == "moving" and not all_metrics:
                continue  # the single-step band says nothing of a reference that moves
            if not m[f"{ax}_settled"]:
                print(f"note: {ax} is outside the settling band at the end of the run")
            elif m[f"{ax}_settled"] is not True and m[f"{ax}_settled"] < 1:
                print(f"note: {ax} settled in {100 * m[f'{ax}_settled']:.0f} % of the seeds")
    for w in result["warnings"]:
        print(f"warning: {w}")
