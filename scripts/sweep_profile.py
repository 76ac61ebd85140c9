#!/usr/bin/env python3
"""Where a sweep's time goes, beside the compiled loop it runs (a benchmark, not a test).

The bench's scenarios by default (``twinrotor bench``: PID-AFC under the random disturbance,
1,000 seeds of 30 s at 1 ms): the compiled loop on all cores (``c-all``, the parameter rows
ready) and ``run_sweep`` of the same scenarios (chunks of the sweep's default size, 400), alternated ``--repeat`` times,
the fastest of each and their ratio; then one sweep taken apart, its phases timed one after
another (no overlap): the scenarios' configurations and parameter rows, the compiled loop, the
metrics and the table, writing each chunk as Parquet; and the largest Python costs of the
first and last phases under cProfile. A shared machine: the load average is printed beside the
figures, and only ratios measured in one run mean anything.

    python scripts/sweep_profile.py [--controller C] [--scenarios N] [--duration S] [--repeat R]
"""

import argparse
import cProfile
import dataclasses
import io
import json
import os
import pstats
import sys
import tempfile
import time
from pathlib import Path

from twinrotor.cli.common import run_script, seconds, whole
from twinrotor.limits import DEFAULT_CHUNK_SIZE


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", default="pid-afc")
    ap.add_argument("--scenarios", type=whole(1), default=1000)
    ap.add_argument("--duration", type=seconds, default=30.0)
    ap.add_argument("--chunk-size", type=whole(1), default=DEFAULT_CHUNK_SIZE)
    ap.add_argument("--repeat", type=whole(1, 1000), default=5)
    args = ap.parse_args(argv)
    return run_script("sweep_profile", _main, args)


def _main(args):
    import numpy as np

    import twinrotor as tr
    from twinrotor.closed_loop import closed_loop
    from twinrotor.codegen.loop import compiled_loop, default_threads
    from twinrotor.engines import sweep as sw
    from twinrotor.engines.bench import machine
    from twinrotor.limits import check_work

    m = machine()
    print(f"machine: {m['cpu']}, {m['cores']} cores, ISA {m['isa']} ({m['lanes']} lanes); "
          f"twinrotor {tr.__version__}; load average {os.getloadavg()[0]:.2f} at the start")
    over = {"disturbance.kind": "random", "sim.duration": args.duration}
    sweep = sw.Sweep(axes=(("controller", (args.controller,)),
                           ("disturbance.seed", range(args.scenarios))),
                     base=tuple(over.items()), chunk_size=args.chunk_size)
    base = sweep.base_config()
    loop = closed_loop(args.controller, base)
    # the table of every scenario (the sweep's) and their parameter rows, before they are made
    check_work(dataclasses.replace(sweep.work(held=args.scenarios),
                                   values=args.scenarios * len(loop.P)),
               hint="fewer --scenarios or a shorter --duration")
    P = np.array([loop.vector(base.with_overrides({"disturbance.seed": s}))
                  for s in range(args.scenarios)])
    runner = compiled_loop(loop)
    steps = args.scenarios * base.n_steps
    sw.run_sweep(sweep, progress=False)  # built, loaded and warm

    best = {"c-all": float("inf"), "sweep": float("inf")}
    pairs = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        runner.run(P)
        a = time.perf_counter() - t0
        t0 = time.perf_counter()
        sw.run_sweep(sweep, progress=False)
        b = time.perf_counter() - t0
        best["c-all"], best["sweep"] = min(best["c-all"], a), min(best["sweep"], b)
        pairs.append(a / b)
    print(f"\n{args.scenarios} x {args.duration:g} s of {args.controller} (random seeds), "
          f"{default_threads()} threads, chunks of {args.chunk_size}; fastest of {args.repeat}, "
          "alternated:")
    for k, v in best.items():
        print(f"  {k:8s} {v:8.3f} s  {steps / v / 1e6:8.1f} M steps/s")
    pairs.sort()
    print(f"  sweep / c-all: {best['c-all'] / best['sweep']:.3f} (fastest of each); "
          f"{pairs[len(pairs) // 2]:.3f} (median of the {len(pairs)} pairs)")

    # one sweep taken apart: each phase of each chunk, one after another
    spec = sweep.to_dict()
    phases = {"configurations and parameter rows": 0.0, "compiled loop": 0.0,
              "metrics and table": 0.0, "Parquet chunk written": 0.0}
    prof = cProfile.Profile()
    with tempfile.TemporaryDirectory() as tmp:
        for c in range(sweep.n_chunks):
            t0 = time.perf_counter()
            prof.enable()
            job = sw._prepare_chunk(spec, c, "c")
            prof.disable()
            t1 = time.perf_counter()
            Z = sw._compute_chunk(job, None)
            t2 = time.perf_counter()
            prof.enable()
            df = sw._finish_chunk(job, Z)
            prof.disable()
            t3 = time.perf_counter()
            sw._write_table(df, Path(tmp) / f"chunk-{c}.parquet", "parquet",
                            base.provenance())
            t4 = time.perf_counter()
            for k, v in zip(phases, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
                phases[k] += v
    total = sum(phases.values())
    print(f"\none sweep, its phases one after another ({sweep.n_chunks} chunks; a sweep "
          "without --out writes no Parquet, and runs the compiled loop of a chunk beside the "
          "Python of the next and the last):")
    for k, v in phases.items():
        print(f"  {k:36s} {v * 1e3:9.1f} ms  {100 * v / total:5.1f} %  "
              f"{v / args.scenarios * 1e6:7.1f} us a scenario")
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(12)
    print("\nthe Python phases under cProfile (largest own time first):")
    print("\n".join(ln for ln in out.getvalue().splitlines()[6:] if ln.strip()))
    print(f"\nload average {os.getloadavg()[0]:.2f} at the end")
    print(json.dumps({"sweep_vs_c_all": best["c-all"] / best["sweep"],
                      "phases_ms": {k: v * 1e3 for k, v in phases.items()}}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
