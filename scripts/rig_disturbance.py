#!/usr/bin/env python3
"""Disturbance rejection on the rig (twinrotor.studies.disturbance): each scheme on --rig quanser
under the pulse disturbance, the disturbance-induced error (RMS over t >= 10 s of the disturbed
minus the undisturbed run's angles, deg) and the disturbed run's saturation; checks that lqr-i
and mpc stay within 0.7 deg on each axis with at most 5 % of the samples saturated (the loop's
saturation metric: commands beyond the limits), exit 1 if not, and prints beside it the share
of samples whose voltage sits at a limit (an MPC plans within the limits, so its commands never
exceed them but may sit on them). `python scripts/rig_disturbance.py [--controller NAME ...]
[--set KEY=VALUE ...]`."""

import argparse
import math
import sys

from twinrotor.params import Config
from twinrotor.studies.disturbance import disturbance_rejection, rejection_table

#: The schemes checked, and the bounds: 0.7 deg on each axis, 5 % saturated (issue 31).
CHECKED = ("lqr-i", "mpc")
BOUND_DEG, BOUND_SAT = 0.7, 0.05


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--controller", action="append", help="scheme (repeatable; default "
                    "lqr-i, mpc, pid-afc, pid)")
    ap.add_argument("--disturbance", default="pulse")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    a = ap.parse_args()
    config = Config.rig("quanser").with_overrides(a.set)
    rows = {c: disturbance_rejection(c, config, a.disturbance)
            for c in (a.controller or ["lqr-i", "mpc", "pid-afc", "pid"])}
    print(f"--rig quanser, {a.disturbance} disturbance"
          + (f", {' '.join(a.set)}" if a.set else "") + ":\n")
    print(rejection_table(rows))
    failed = []
    for name in CHECKED:
        r = rows.get(name)
        if r is None:
            continue
        worst = max(math.degrees(r[f"{x}_dist_error"]) for x in ("pitch", "yaw"))
        sat = max(r[f"{x}_saturation_fraction"] for x in ("pitch", "yaw"))
        at = max(r[f"{x}_at_limit_fraction"] for x in ("pitch", "yaw"))
        ok = r["diverged"] is False and worst <= BOUND_DEG and sat <= BOUND_SAT
        print(f"{name}: largest error {worst:.3f} deg (bound {BOUND_DEG:g}), largest saturated "
              f"share {100 * sat:.2f} % (bound {100 * BOUND_SAT:g} %; at a limit "
              f"{100 * at:.2f} %): {'ok' if ok else 'NOT MET'}")
        if not ok:
            failed.append(name)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
