"""A 10 s real-time software-in-the-loop run on loopback: the runner's timing figures.

    python scripts/sil_timing.py [--controller pid-afc] [--duration 10] [--serial]

Prints the machine, its load, and the period p50 / p99 / max, the jitter, the deadline misses,
the stale samples, the round trip and the metrics' largest difference to `simulate` (what
docs/rig.md quotes). Timings depend on the machine and its load: quote them with both.
"""

import argparse
import os
import platform
import tempfile

from twinrotor.params import Config
from twinrotor.rt.sil import run_sil


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", default="pid-afc")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--serial", action="store_true")
    args = ap.parse_args()
    cfg = Config.rig("quanser").with_overrides({"sim.duration": args.duration})
    cpu = next((ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo")
                if ln.startswith("model name")), platform.processor())
    print(f"{cpu}, {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} before the run")
    with tempfile.TemporaryDirectory() as d:
        s = run_sil(args.controller, cfg, "realtime", "serial" if args.serial else "udp", workdir=d)
    t = s.timing
    us = lambda v: f"{v * 1e6:.1f}"  # noqa: E731
    print(f"{args.controller}, {args.duration:g} s real time over {s.transport}: "
          f"{t['samples']} samples; SCHED_FIFO {'on' if t['runner']['sched_fifo'] else 'off'}, "
          f"mlockall {'on' if t['runner']['mlockall'] else 'off'}")
    print(f"period p50 / p99 / max {us(t['period']['p50'])} / {us(t['period']['p99'])} / "
          f"{us(t['period']['max'])} us; jitter p99 {us(t['jitter']['p99'])} us; "
          f"{t['misses']} deadline misses; {t['stale']} stale samples; round trip p50 / p99 "
          f"{us(t['rtt']['p50'])} / {us(t['rtt']['p99'])} us; plant late ticks "
          f"{t['server']['overruns']}")
    for ax in ("pitch", "yaw"):
        k = f"{ax}_settling_time"
        print(f"{k}: sil {s.result.metrics[k]:.4g} s, simulate {s.reference.metrics[k]:.4g} s")
    print(f"load average after the run {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
