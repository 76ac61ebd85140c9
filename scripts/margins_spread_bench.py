"""The time of ``twinrotor margins --draws 200 --spread ... --json`` (the margins over Monte-Carlo
plants), run as a user runs it, and the check that its nominal record equals the nominal
``margins`` of the same run to 1e-9.

    python scripts/margins_spread_bench.py                  # pid and pid-afc, 200 draws
    python scripts/margins_spread_bench.py --draws 50 --controller lqr-i

The spread is compare's (+/-20 % on J_p, J_y, m_h, l_cm, K_pp, K_yy, D_p, D_y). The machine and
its load are printed first.
"""

import argparse
import json
import math
import os
import subprocess
import sys
import time

from tune_feasibility import machine

SPREAD = ("J_p", "J_y", "m_h", "l_cm", "K_pp", "K_yy", "D_p", "D_y")


def main():
    import twinrotor

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", action="append", default=None, help="scheme (repeatable)")
    ap.add_argument("--draws", type=int, default=200)
    a = ap.parse_args()
    print(f"twinrotor {twinrotor.__version__}; {machine()}")
    bad = 0
    for c in a.controller or ["pid", "pid-afc"]:
        argv = [sys.executable, "-m", "twinrotor", "margins", "--controller", c, "--quick",
                "--json", "--draws", str(a.draws)] + [x for f in SPREAD
                                                      for x in ("--spread", f"{f}=0.2")]
        t0 = time.time()
        proc = subprocess.run(argv, capture_output=True, text=True)
        sec = time.time() - t0
        if proc.returncode not in (0, 1):
            print(proc.stderr[-2000:], file=sys.stderr)
            return 2
        r = json.loads(proc.stdout)
        sp = r["spread"]
        diff = max(abs(sp["nominal"][ax][k] - r[ax][k])
                   for ax in ("pitch", "yaw")
                   for k in ("disk_margin", "gain_margin_db", "phase_margin_deg",
                             "peak_sensitivity") if r[ax][k] is not None)
        s = sp["summary"]
        bad += diff > 1e-9
        print(f"{c}: {a.draws} draws in {sec:.1f} s wall (the whole command); nominal record - "
              f"margins: {diff:.2g}; unstable {100 * s['unstable_fraction']:.3g} %; disk margin "
              f"worst / 5th pct / median: pitch {s['pitch']['disk_margin']['worst']:.3g} / "
              f"{s['pitch']['disk_margin']['p5']:.3g} / {s['pitch']['disk_margin']['median']:.3g}, "
              f"yaw {s['yaw']['disk_margin']['worst']:.3g} / {s['yaw']['disk_margin']['p5']:.3g} "
              f"/ {s['yaw']['disk_margin']['median']:.3g}", flush=True)
    print(f"load after: {', '.join(f'{v:.2f}' for v in os.getloadavg())}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
