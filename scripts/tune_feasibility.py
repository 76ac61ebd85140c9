"""The full-budget evidence that the default protocol admits the built-in schemes: ``twinrotor
tune --controller C`` with its defaults (the measurement chain, the robustness bounds, the graded
constraints, the disturbance-induced error as the objective, a 120 s budget) for each scheme, as
a user runs it, with the exit status, the wall time, the generations it fitted, the objective
before and after (deg) and the robustness of the result.

    python scripts/tune_feasibility.py                     # pid, lqr-i, mpc (about 6 min)
    python scripts/tune_feasibility.py --all               # every built-in scheme
    python scripts/tune_feasibility.py --controller smc --budget 60

The machine, its load and the version are printed first: a timing means nothing without them.
The slow test ``test_every_built_in_scheme_has_a_feasible_tuning`` checks the same property with
a small budget.
"""

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

#: The schemes the task names: PID, Quanser's LQR+I and the MPC.
DEFAULT = ("pid", "lqr-i", "mpc")


def machine() -> str:
    """One line: the CPU, its cores and the load."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = os.getloadavg() if hasattr(os, "getloadavg") else (math.nan,) * 3
    return (f"{cpu}, {len(os.sched_getaffinity(0))} cores; load "
            + ", ".join(f"{v:.2f}" for v in load))


def run_one(controller, budget, out):
    """``(exit status, seconds, tune.json)`` of ``twinrotor tune --controller C``."""
    t0 = time.time()
    proc = subprocess.run([sys.executable, "-m", "twinrotor", "tune", "--controller", controller,
                           "--budget", f"{budget:g}", "--out", str(out)], capture_output=True,
                          text=True)
    seconds = time.time() - t0
    info = json.loads((out / "tune.json").read_text()) if (out / "tune.json").exists() else {}
    if proc.returncode not in (0, 1):
        print(proc.stderr[-2000:], file=sys.stderr)
    return proc.returncode, seconds, info


def main():
    import twinrotor

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", action="append", default=None, help="scheme (repeatable)")
    ap.add_argument("--all", action="store_true", help="every built-in scheme")
    ap.add_argument("--budget", type=float, default=120.0, help="seconds of search (default 120)")
    a = ap.parse_args()
    if a.all:
        import twinrotor.params  # noqa: F401  (the built-in schemes registered)
        from twinrotor.components import SCHEMES

        names = [s.name for s in SCHEMES if type(s).__module__.startswith("twinrotor.")]
    else:
        names = a.controller or list(DEFAULT)
    print(f"twinrotor {twinrotor.__version__}; {machine()}")
    print(f"{'scheme':12s} {'exit':>4s} {'tuned.toml':>10s} {'wall s':>7s} {'gens':>5s} "
          f"{'points':>6s} {'start deg':>10s} {'tuned deg':>10s} {'Ms':>11s} {'disk m.':>11s} "
          f"{'KS V/rad':>9s}")
    worst = 0
    with tempfile.TemporaryDirectory() as tmp:
        for c in names:
            out = Path(tmp) / c
            rc, sec, info = run_one(c, a.budget, out)
            worst = max(worst, rc)
            rob = (info.get("robustness") or {}).get("tuned") or {}
            fmt = lambda v: (f"{math.degrees(v):.4g}" if v < 1e6 else "infeasible")  # noqa: E731
            ms = rob.get("peak_sensitivity") or [math.nan] * 2
            dm = rob.get("disk_margin") or [math.nan] * 2
            print(f"{c:12s} {rc:>4d} {'yes' if (out / 'tuned.toml').exists() else 'no':>10s} "
                  f"{sec:>7.1f} {info.get('generations', 0):>5d} {info.get('evaluations', 0):>6d} "
                  f"{fmt(info.get('objective_start', math.nan)):>10s} "
                  f"{fmt(info.get('objective_tuned', math.nan)):>10s} "
                  f"{ms[0]:>5.3g}/{ms[1]:<5.3g} {dm[0]:>5.3g}/{dm[1]:<5.3g} "
                  f"{rob.get('noise_gain') or math.nan:>9.4g}", flush=True)
    print(f"load after: {', '.join(f'{v:.2f}' for v in os.getloadavg())}")
    return worst


if __name__ == "__main__":
    sys.exit(main())
