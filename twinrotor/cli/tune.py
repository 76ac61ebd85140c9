"""The ``twinrotor tune`` command: its arguments (:func:`add_parser`) and its run (:func:`run`)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

from twinrotor.cli.common import (
    CONTROLLER_HELP, base_config, config_arg, force_arg, out_dir, plugin_arg, protocol_args,
    protocol_of, split_pair, spread_needs_draws,
)
from twinrotor.errors import TwinrotorInputError

__all__ = ["add_parser", "run"]


def add_parser(sub):
    """Add the ``tune`` command to the subparsers ``sub``."""
    p = sub.add_parser("tune", help="optimise a scheme's tunable gains through the compiled loop",
                       description="Differential evolution (SciPy) over the parameters the scheme "
                                   "marks tunable, every scheme through the rig's encoders and one "
                                   "rate filter (--ideal-sensors: the exact state); objective the "
                                   "disturbance-induced error (or a weighted sum of metrics) over "
                                   "the disturbances and Monte-Carlo plants; constraints, each "
                                   "graded: robustness of the linearised loop (Ms, disk margin, "
                                   "noise-to-control gain), the step settled and within the "
                                   "overshoot bound, no divergence, saturation and chatter below "
                                   "bounds. Resumable; writes DIR/tuned.toml (simulate --config "
                                   "DIR/tuned.toml), tune.json and before_after.png. Exit "
                                   "status 0: a feasible point found; 1: none met the "
                                   "constraints (no tuned.toml unless --allow-infeasible); 2: "
                                   "refused input.")
    p.add_argument("--controller", required=True, metavar="NAME|FILE.py", help=CONTROLLER_HELP)
    p.add_argument("--objective", default=None, metavar="EXPR",
                   help="weighted sum of metric names, e.g. 'itae + 0.001*jerk_rms', each summed "
                        "over the axes, or dist_error (the default: the disturbance-induced "
                        "error, the mean of the axes, the score compare ranks)")
    p.add_argument("--disturbance", default="sine,pulse,random", metavar="LIST",
                   help="comma-separated disturbances (default sine,pulse,random)")
    p.add_argument("--draws", type=int, default=0,
                   help="Monte-Carlo plants per disturbance, besides the nominal (default 0: the "
                        "robustness constraints stand for the plant's spread; with N > 0 the "
                        "objective is their mean, or with --worst-case their worst)")
    p.add_argument("--worst-case", action="store_true",
                   help="each term of the objective at its worst scenario, not the mean")
    p.add_argument("--max-overshoot", type=float, default=None, metavar="PERCENT",
                   help="largest overshoot allowed in any run (%%, default 25; 'inf': none)")
    p.add_argument("--max-chatter", type=float, default=None, metavar="V",
                   help="largest RMS voltage chatter allowed in any run (V, default the "
                        "warnings' threshold, 1 V)")
    p.add_argument("--spread", action="append", default=None, metavar="FIELD=FRAC",
                   help="Monte-Carlo spread (repeatable; default +/-0.2 on the compare fields)")
    p.add_argument("--budget", type=float, default=120.0, metavar="S",
                   help="seconds of search (default 120)")
    p.add_argument("--max-evaluations", type=int, default=None, metavar="N",
                   help="stop after N candidate points (the start included), or at --budget "
                        "seconds, whichever comes first; a small N also shrinks the population "
                        "(6 points per parameter down to N / 25, at least 5) so that about 25 "
                        "generations fit")
    p.add_argument("--max-saturation", type=float, default=0.05,
                   help="largest saturation fraction allowed in any run (default 0.05)")
    protocol_args(p)
    p.add_argument("--out", default=None, metavar="DIR", help="result directory (default "
                                                              "tune/<controller>)")
    force_arg(p)
    p.add_argument("--workers", type=int, default=None, help="threads (default: all cores)")
    p.add_argument("--seed", type=int, default=0, help="seed of the search")
    p.add_argument("--allow-infeasible", action="store_true",
                   help="write tuned.toml even when no candidate meets the constraints (marked)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter of the starting configuration (repeatable)")
    config_arg(p)
    plugin_arg(p)
    p.set_defaults(func=run)


def run(args) -> int:
    """``twinrotor tune``: optimise a scheme's tunable gains through the compiled loop; returns
    the exit status."""
    from twinrotor.studies.compare import SPREAD
    from twinrotor.components import DISTURBANCES
    from twinrotor.controllers.user import resolve_scheme
    from twinrotor.params import parse_assignments
    from twinrotor.result import CHATTER_V
    from twinrotor.engines.tune import (DEFAULT_OBJECTIVE, MAX_OVERSHOOT, OUTPUT_FILES,
                                        check_search, held_out_text, objective_text,
                                        parse_objective, tune_gains, tune_work)

    scheme = resolve_scheme(args.controller)
    objective = DEFAULT_OBJECTIVE if args.objective is None else args.objective
    parse_objective(objective)  # an empty one refused
    words = [k.strip() for k in args.disturbance.split(",")]
    kinds = tuple(k for k in words if k)
    if kinds and len(kinds) < len(words):
        raise TwinrotorInputError(f"--disturbance {args.disturbance!r}: an empty name in the "
                                  "list; e.g. --disturbance sine,pulse")
    for k in kinds:
        DISTURBANCES[k]  # unknown names are refused here
        if kinds.count(k) > 1:
            raise TwinrotorInputError(f"--disturbance {args.disturbance!r}: {k} given more than "
                                      "once (it would count twice in the objective)")
    check_search(kinds, args.max_saturation, args.seed)
    if args.draws < 0:
        raise TwinrotorInputError(f"--draws {args.draws}: must be >= 0")
    spread_needs_draws(args.spread, args.draws)
    if not (args.budget > 0):
        raise TwinrotorInputError(f"--budget {args.budget}: must be a positive number of seconds")
    if args.workers is not None and args.workers < 1:
        raise TwinrotorInputError(f"--workers {args.workers}: must be at least 1")
    protocol = protocol_of(args)
    tune_work(kinds, args.draws, sum(p.tunable for p in scheme.params),  # the work limit, first
              base_config(args).with_overrides(parse_assignments(args.set)))
    spread = SPREAD if args.spread is None else tuple(split_pair(s, "--spread") for s in args.spread)
    from twinrotor.engines.sweep import Sweep

    Sweep(axes=(("controller", ("pid",)),), draws=1, spread=tuple(spread))  # checked before the runs
    config = base_config(args).with_overrides(parse_assignments(args.set))
    from twinrotor.codegen.size import check_config

    check_config(scheme, config)  # the generated loop within the size limit, before any run
    out = out_dir(Path(args.out) if args.out else Path("tune") / scheme.name, "tune",
                   OUTPUT_FILES, args.force).create()
    res = tune_gains(args.controller, config, objective=objective, disturbances=kinds,
                     draws=args.draws, spread=spread if args.draws else (), budget=args.budget,
                     out=out, max_saturation=args.max_saturation, workers=args.workers,
                     seed=args.seed, progress=lambda msg: print(msg, file=sys.stderr, flush=True),
                     allow_infeasible=args.allow_infeasible,
                     max_overshoot=_limit_arg(args.max_overshoot, "--max-overshoot",
                                              MAX_OVERSHOOT),
                     max_chatter=_limit_arg(args.max_chatter, "--max-chatter", CHATTER_V),
                     aggregate="worst" if args.worst_case else "mean",
                     max_evaluations=args.max_evaluations, protocol=protocol)
    from twinrotor.text import text_table

    print(text_table([(k, f"{res.start[k]:.6g}", "->", f"{res.best[k]:.6g}") for k in res.keys],
                     header=("parameter", "start", "", "tuned")))
    print(f"objective ({objective}): {objective_text(res.objective_start)} -> "
          f"{objective_text(res.objective_best)} ({res.evaluations} points, "
          f"{res.generations} generations of {res.population}, {res.seconds:.0f} s)")
    if res.at_bound:
        print(f"tune: {res.bound_text()}", file=sys.stderr)
    if res.held_out:
        h = res.held_out
        print(f"held-out set ({h['scenarios']} runs: {held_out_text(h['set'])}): "
              f"{objective_text(h['start'])} at the start, {objective_text(h['tuned'])} tuned"
              + ("" if h["tuned"] <= h["start"] or not h["feasible"] else
                 " (worse than the start: the search fitted its training set)"))
        if not h["feasible"]:
            print("twinrotor: warning: the tuned point breaks the constraints on the held-out "
                  "set: " + "; ".join(f"{k} {v:.4g}" for k, v in h["violation"].items()),
                  file=sys.stderr)
    if not res.feasible:
        print(res.failure(), file=sys.stderr)
        if args.allow_infeasible:
            print(f"written anyway (--allow-infeasible), marked infeasible: {out / 'tuned.toml'}")
        else:
            print(f"tune: no tuned.toml written (--allow-infeasible writes it, marked); the "
                  f"search is in {out / 'tune.json'}", file=sys.stderr)
        return 1
    print(f"use: twinrotor simulate --config {out / 'tuned.toml'} --controller {res.spec}")
    return 0


def _limit_arg(value, flag, default):
    """A constraint's limit from the command line: ``default`` when not given, None (no limit)
    for inf; a negative or NaN value is refused."""
    if value is None:
        return default
    if not value >= 0:
        raise TwinrotorInputError(f"{flag} {value!r}: must be >= 0 (inf: no limit)")
    return None if math.isinf(value) else float(value)
