#!/usr/bin/env python3
"""Run a large sweep (default 100,000 scenarios of PID-AFC-IL, 30 s, random disturbance) and
print its time and the peak resident memory of the process.

    python scripts/sweep_memory.py [--scenarios N] [--duration S] [--out DIR]
"""

import argparse
import resource
import sys
import time

from twinrotor.engines.sweep import Sweep, run_sweep


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", type=int, default=100_000)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--out", default=None, help="result directory (default: in memory only)")
    args = ap.parse_args(argv)
    sweep = Sweep(axes=(("controller", ("pid-afc-il",)),
                        ("disturbance.seed", tuple(range(args.scenarios)))),
                  base={"disturbance.kind": "random", "sim.duration": args.duration},
                  chunk_size=1000)
    t0 = time.perf_counter()
    df = run_sweep(sweep, out=args.out)
    elapsed = time.perf_counter() - t0
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    steps = args.scenarios * round(args.duration / 1e-3)
    print(f"{len(df)} scenarios of {args.duration:g} s in {elapsed:.1f} s "
          f"({steps / elapsed / 1e6:.1f} M steps/s); peak resident memory {peak_mb:.0f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
