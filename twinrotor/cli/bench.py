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
    p.add_argument("--scenarios", type=int, default=1000, help="scenarios for the all-core runs")
    p.add_argument("--duration", type=float, default=30.0, help="simulated seconds per scenario")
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
    status."""
    from twinrotor.engines.bench import format_table, run_benchmark
    from twinrotor.controllers.user import resolve_scheme

    from twinrotor.closed_loop import scheme_names

    controllers = [resolve_scheme(c) for c in (args.controller or scheme_names())]
    n, dur = (20, 1.0) if args.quick else (args.scenarios, args.duration)
    if n < 1 or not dur > 0:
        raise TwinrotorInputError("--scenarios must be >= 1 and --duration > 0")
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
    results = [run_benchmark(c, scenarios=n, duration=dur, workers=args.workers,
                             python_steps=500 if args.quick else 3000, peers=args.peers)
               for c in controllers]
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        print(format_table(results))
    return 0
