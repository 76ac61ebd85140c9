#!/usr/bin/env python3
"""Latency of one run, each figure printed next to its goal (a benchmark, not a test):

- ``tr.simulate`` in a warm process: PID-AFC under the sine disturbance, 30 s at 1 kHz with the
  full log (goal <= 50 ms), median of ``--repeat`` calls; the same in the CasADi VM for scale;
- ``twinrotor simulate`` from the command line, warm cache: the wall time of the whole process
  (``--json``; and writing the log as CSV), median of 3 after one warm-up (goal <= 1.0 s);
- the first run of a scheme with an empty cache (a temporary ``TWINROTOR_CACHE``): the wall time
  of a process that imports twinrotor and calls ``tr.simulate`` once (goal <= 1.5 s), with the
  CPU time it and its compiler took (less sensitive to a loaded machine: on an idle one the
  wall time is about the CPU time less what ran in parallel); then, in a second such process,
  the phases one at a time (no goal): import, the symbolic loop, the build, the run with its
  warnings.

    python scripts/latency.py [--controller C] [--repeat N] [--no-cold]
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

from twinrotor.cli.common import run_script, whole

_FIRST = r"""
import json, resource, time
t0 = time.perf_counter()
import twinrotor as tr
r = tr.simulate(CONTROLLER, {"disturbance.kind": "sine"})
t1 = time.perf_counter()
own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
print(json.dumps({"in_process": t1 - t0, "cpu": own.ru_utime + own.ru_stime,
                  "cpu_compiler": kids.ru_utime + kids.ru_stime}))
"""

_COLD = r"""
import json, time
t0 = time.perf_counter()
import twinrotor as tr
from twinrotor.closed_loop import closed_loop
from twinrotor.codegen.run import compiled_run
t1 = time.perf_counter()
cfg = tr.Config().with_overrides({"disturbance.kind": "sine"})
loop = closed_loop(CONTROLLER, cfg)
t2 = time.perf_counter()
loop.init, loop.step  # the symbolic loop (with an empty cache, the model simplified by SymPy)
t3 = time.perf_counter()
compiled_run(loop)
t4 = time.perf_counter()
tr.simulate(CONTROLLER, cfg)
t5 = time.perf_counter()
print(json.dumps({"import": t1 - t0, "symbolic": t3 - t2, "build": t4 - t3,
                  "simulate": t5 - t4, "total": t5 - t0}))
"""


def _check(controller):
    """The scheme (a file's step traced) and the instruction set, before anything is timed."""
    from twinrotor.closed_loop import closed_loop  # the built-in schemes registered
    from twinrotor.codegen.lanes import isa_name
    from twinrotor.controllers.user import resolve_scheme

    closed_loop(resolve_scheme(controller)).step_without_log
    isa_name()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", default="pid-afc")
    ap.add_argument("--repeat", type=whole(1, 1000), default=10)
    ap.add_argument("--no-cold", action="store_true", help="skip the empty-cache first run")
    args = ap.parse_args(argv)
    status = run_script("latency", _check, args.controller)
    if status:
        return status

    import twinrotor as tr
    from twinrotor.engines.bench import machine

    m = machine()
    print(f"machine: {m['cpu']}, {m['cores']} cores, ISA {m['isa']} ({m['lanes']} lanes); "
          f"python {sys.version.split()[0]}; twinrotor {tr.__version__}; load average "
          f"{os.getloadavg()[0]:.2f} at the start (a shared machine: figures scale with it)")
    over = {"disturbance.kind": "sine"}
    n = tr.Config().with_overrides(over).n_steps
    rows = []

    for backend, goal in (("c", 0.050), ("vm", None)):
        tr.simulate(args.controller, over, backend=backend)  # warm: built or loaded once
        times = []
        for _ in range(args.repeat if backend == "c" else max(1, args.repeat // 5)):
            t = time.perf_counter()
            r = tr.simulate(args.controller, over, backend=backend)
            times.append(time.perf_counter() - t)
        assert r.signals.shape[1] == n
        rows.append((f"tr.simulate({args.controller!r}, sine), backend {backend!r}, warm, "
                     f"{n} samples, full log ({r.signals.shape[0]} signals)",
                     statistics.median(times), goal))

    # Python as installed writes the bytecode of what it imports; with PYTHONDONTWRITEBYTECODE
    # set, every start compiles the modules that have none (shown apart)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    variants = [("--json", ["--json"], env, 1.0), ("--out run.csv", ["--out", "CSV"], env, 1.0)]
    if "PYTHONDONTWRITEBYTECODE" in os.environ:
        variants.append(("--json, PYTHONDONTWRITEBYTECODE set", ["--json"], dict(os.environ), 1.0))
    with tempfile.TemporaryDirectory() as tmp:
        csv = os.path.join(tmp, "run.csv")
        for what, extra, run_env, goal in variants:
            cmd = [sys.executable, "-m", "twinrotor", "simulate", "--controller", args.controller,
                   "--disturbance", "sine", *[csv if a == "CSV" else a for a in extra]]
            times = []
            for i in range(4):  # one warm-up, then three measured
                t = time.perf_counter()
                subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, env=run_env)
                if i:
                    times.append(time.perf_counter() - t)
            rows.append((f"twinrotor simulate --controller {args.controller} --disturbance sine "
                         f"{what}, warm cache, wall (median of 3)", statistics.median(times), goal))

        if not args.no_cold:
            cold = dict(os.environ, TWINROTOR_CACHE=os.path.join(tmp, "empty-first"))
            t = time.perf_counter()
            out = subprocess.run([sys.executable, "-c", _FIRST.replace(
                "CONTROLLER", repr(args.controller))], check=True, capture_output=True, text=True,
                env=cold)
            wall = time.perf_counter() - t
            first = json.loads(out.stdout.strip().splitlines()[-1])
            rows.append((f"first tr.simulate({args.controller!r}, sine) with an empty cache: the "
                         "process (start, import, build, run, warnings), wall", wall, 1.5))
            rows.append(("  its CPU time: the process (all its threads)", first["cpu"], None))
            rows.append(("  its CPU time: the C compiler", first["cpu_compiler"], None))
            cold = dict(os.environ, TWINROTOR_CACHE=os.path.join(tmp, "empty-cache"))
            t = time.perf_counter()
            out = subprocess.run([sys.executable, "-c", _COLD.replace(
                "CONTROLLER", repr(args.controller))], check=True, capture_output=True, text=True,
                env=cold)
            wall = time.perf_counter() - t
            phases = json.loads(out.stdout.strip().splitlines()[-1])
            rows.append((f"the same, phase by phase, in another process with an empty cache: "
                         "the process, wall", wall, None))
            for key, what in (("import", "importing twinrotor"),
                              ("symbolic", "building the symbolic loop (and the model's simplification)"),
                              ("build", "the compiled run's build (C generated, compiled, verified)"),
                              ("simulate", "then tr.simulate (the run, its warnings)")):
                rows.append((f"  of which {what}", phases[key], None))

    print(f"load average {os.getloadavg()[0]:.2f} at the end")
    width = max(len(r[0]) for r in rows)
    for what, seconds, goal in rows:
        verdict = ("" if goal is None else
                   f"   goal <= {goal * 1e3:.0f} ms: {'met' if seconds <= goal else 'NOT met'}")
        print(f"{what:{width}s}  {seconds * 1e3:9.1f} ms{verdict}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
