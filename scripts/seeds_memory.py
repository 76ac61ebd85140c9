#!/usr/bin/env python3
"""Run ``twinrotor simulate --seeds N`` (default 100,000 seeds of PID-AFC, 1 s, random
disturbance) and print its time and the peak resident memory of the process (it runs the seeds
chunk by chunk, so the peak is of the order of one chunk whatever N; the target is < 400 MB).

    python scripts/seeds_memory.py [--seeds N] [--duration S] [--controller C]
"""

import argparse
import contextlib
import io
import resource
import sys
import time

from twinrotor.cli import main as twinrotor


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=100_000)
    ap.add_argument("--duration", type=float, default=1.0)
    ap.add_argument("--controller", default="pid-afc")
    args = ap.parse_args(argv)
    cmd = ["simulate", "--controller", args.controller, "--disturbance", "random",
           "--seeds", str(args.seeds), "--set", f"sim.duration={args.duration:g}", "--json"]
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):  # the metrics: not what is measured
        status = twinrotor(cmd)
    elapsed = time.perf_counter() - t0
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    steps = args.seeds * round(args.duration / 1e-3)
    print(f"twinrotor {' '.join(cmd)}: exit {status}, {elapsed:.1f} s "
          f"({steps / elapsed / 1e6:.1f} M steps/s); peak resident memory {peak_mb:.0f} MB")
    return status


if __name__ == "__main__":
    sys.exit(main())
