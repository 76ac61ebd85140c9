#!/usr/bin/env python3
"""The same sweep on local threads and on a Dask cluster, timed and compared (a benchmark).

Starts a Dask ``LocalCluster`` on loopback (``--workers`` worker processes of one thread each,
default one per core), runs one sweep (PID-AFC under the random disturbance, ``--scenarios``
seeds of ``--duration`` s, chunks of ``--chunk-size``) first in this process on all cores and
then on the cluster (each worker builds or loads the compiled loop from the shared cache; a
small warm-up sweep on the cluster first, so that both timings are of warm loops), prints both
times, their ratio, what a task moves (the declaration sent, the chunk's table returned) and
the overhead per task, and checks that the two tables are equal, value for value (exit 1 if
not). A shared machine: the load average is printed beside the figures.

    python scripts/cluster_bench.py [--scenarios 12000] [--duration 30] [--chunk-size 500]
                                    [--workers N]
"""

import argparse
import os
import pickle
import sys
import time

from twinrotor.cli.common import run_script, seconds, whole


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", default="pid-afc")
    ap.add_argument("--scenarios", type=whole(1), default=12000)
    ap.add_argument("--duration", type=seconds, default=30.0)
    ap.add_argument("--chunk-size", type=whole(1), default=500)
    ap.add_argument("--workers", type=whole(1, 64), default=None,
                    help="Dask worker processes (one thread each), and the local run's threads "
                         "(default: all cores)")
    args = ap.parse_args(argv)
    return run_script("cluster_bench", _main, args)


def _main(args):
    import pandas as pd
    from dask.distributed import LocalCluster

    import twinrotor as tr
    from twinrotor.codegen.loop import default_threads
    from twinrotor.engines.bench import machine
    from twinrotor.engines.sweep import Sweep, run_chunk, run_sweep

    workers = args.workers or default_threads()
    m = machine()
    print(f"machine: {m['cpu']}, {m['cores']} cores, ISA {m['isa']} ({m['lanes']} lanes); "
          f"twinrotor {tr.__version__}; load average {os.getloadavg()[0]:.2f} at the start")
    base = (("disturbance.kind", "random"), ("sim.duration", args.duration))
    sweep = Sweep(axes=(("controller", (args.controller,)),
                        ("disturbance.seed", range(args.scenarios))),
                  base=base, chunk_size=args.chunk_size)  # checked here, before anything runs
    sweep.check_table()  # its whole table held at the end: within the memory limit
    warm = Sweep(axes=(("controller", (args.controller,)),
                       ("disturbance.seed", range(4 * workers))), base=base, chunk_size=4)
    n_steps = sweep.base_config().n_steps
    run_sweep(warm, progress=False)  # the loop built and loaded here
    t0 = time.perf_counter()
    local = run_sweep(sweep, workers=workers, progress=False)
    t_local = time.perf_counter() - t0
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                      dashboard_address=None, host="127.0.0.1") as cluster:
        run_sweep(warm, scheduler=cluster.scheduler_address, progress=False)
        t0 = time.perf_counter()
        remote = run_sweep(sweep, scheduler=cluster.scheduler_address, progress=False)
        t_cluster = time.perf_counter() - t0
    equal = True
    try:
        pd.testing.assert_frame_equal(local, remote, check_exact=True)
    except AssertionError as exc:
        equal = False
        print(f"the tables differ: {' '.join(str(exc).split())[:300]}")
    spec = sweep.to_dict()
    sent = len(pickle.dumps((spec, 0, "c", 1)))
    returned = len(pickle.dumps(run_chunk(spec, 0, "c", 1)))
    steps = args.scenarios * n_steps
    print(f"\n{args.scenarios} scenarios x {args.duration:g} s of {args.controller} "
          f"({steps:.3g} steps) in {sweep.n_chunks} chunks of {args.chunk_size}:")
    print(f"  local threads ({workers})           {t_local:8.2f} s  "
          f"{steps / t_local / 1e6:8.1f} M steps/s")
    print(f"  Dask LocalCluster ({workers} processes x 1 thread) {t_cluster:8.2f} s  "
          f"{steps / t_cluster / 1e6:8.1f} M steps/s")
    print(f"  cluster / local time: {t_cluster / t_local:.3f}")
    print(f"  a task moves {sent / 1e3:.1f} kB to its worker (the declaration, a chunk index) "
          f"and {returned / 1e3:.1f} kB back (the chunk's table: {returned / min(args.chunk_size, args.scenarios):.0f} "
          "bytes a scenario)")
    per_task = (t_cluster - t_local) * workers / sweep.n_chunks
    print(f"  overhead per task against the local run: {1e3 * per_task:.1f} ms "
          f"({100 * per_task / (t_local * workers / sweep.n_chunks):.1f} % of a task's work)")
    print(f"  tables equal, value for value: {equal}")
    print(f"load average {os.getloadavg()[0]:.2f} at the end")
    return 0 if equal else 1


if __name__ == "__main__":
    sys.exit(main())
