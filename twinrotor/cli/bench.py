"""The ``twinrotor bench`` command: its arguments (:func:`add_parser`) and its run (:func:`run`)."""

from __future__ import annotations

import json

from twinrotor.cli.common import plugin_arg
from twinrotor.errors import TwinrotorInputError

__all__ = ["add_parser", "run"]


def add_parser(sub):
    """Add the ``bench`` command to the subparsers ``sub``."""
    p = sub.add_parser("bench", help="benchmark the closed loop (steps per second, ratios)",
                       description="Closed-loop steps per second of pure Python loops, the "
                                   "CasADi VM, the compiled C on one thread (CasADi's, in SIMD "
                                   "lanes, typed by hand) and on all cores, measured in one run.")
    p.add_argument("--controller", action="append", default=None, metavar="NAME|FILE.py",
                   help="scheme to measure (repeatable; default every registered scheme)")
    p.add_argument("--scenarios", type=int, default=None,
                   help="scenarios for the all-core runs (default 1000)")
    p.add_argument("--duration", type=float, default=None,
                   help="simulated seconds per scenario (default 30)")
    p.add_argument("--workers", type=int, default=None, help="threads (default: all cores)")
    p.add_argument("--quick", action="store_true", help="a few scenarios of 1 s (seconds to run)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("--peers", action="store_true",
                   help="also the same loop in numba and JAX (PID-AFC and PID-AFC-IL; the "
                        "optional extra peers: pip install 'twinrotor[peers]')")
    plugin_arg(p)
    p.set_defaults(func=run)


def run(args) -> int:
    """``twinrotor bench``: benchmark the closed loop (steps per second, ratios); returns the exit
    status. Every scheme and size is checked before the first is measured; the figures of the
    schemes already measured are printed if a later one fails or the run is interrupted."""
    import sys

    from twinrotor.closed_loop import scheme_names
    from twinrotor.engines.bench import check_benchmark, run_benchmark

    if args.quick and (args.scenarios is not None or args.duration is not None):
        raise TwinrotorInputError("--quick sets its own size (20 scenarios of 1 s): give it "
                                  "without --scenarios and --duration, or those without it")
    n = 20 if args.quick else (1000 if args.scenarios is None else args.scenarios)
    dur = 1.0 if args.quick else (30.0 if args.duration is None else args.duration)
    controllers = check_benchmark(args.controller or scheme_names(), n, dur, args.workers)
    if args.peers:
        from twinrotor.engines.bench import REFERENCE_LOOPS
        from twinrotor.engines.peers import available

        missing = [why for why in available().values() if why]
        if missing:
            raise TwinrotorInputError(f"--peers: {missing[0]}")
        if not any(c.name in REFERENCE_LOOPS and getattr(c, "source", None) is None
                   for c in controllers):
            raise TwinrotorInputError(f"--peers: the peers are written for "
                                      f"{', '.join(REFERENCE_LOOPS)}; add --controller pid-afc")
    results = []
    try:
        for c in controllers:
            results.append(run_benchmark(c, scenarios=n, duration=dur, workers=args.workers,
                                         python_steps=500 if args.quick else 3000,
                                         peers=args.peers))
    except BaseException:
        if results:  # what was measured is kept: printed before the error or the interruption
            _print(results, args.json)
            print(f"twinrotor bench: stopped after {len(results)} of {len(controllers)} "
                  f"schemes ({', '.join(r['controller'] for r in results)} measured)",
                  file=sys.stderr)
        raise
    _print(results, args.json)
    return 0


def _print(results, as_json: bool) -> None:
    from twinrotor.engines.bench import format_table

    print(json.dumps(results, indent=2) if as_json else format_table(results), flush=True)
