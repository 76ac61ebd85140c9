#!/usr/bin/env python3
"""The constraint study (twinrotor.studies.constraints): mpc against a PID of the same pitch
bandwidth on a 15 deg square under the pulse disturbance; writes reports/mpc/report.md and
reports/mpc/constraints.png (or --out DIR)."""

import argparse
import json
import math
from pathlib import Path

from twinrotor.outdir import write_text
from twinrotor.studies.constraints import UNLIMITED, constraint_study, study_figure


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent.parent / "reports" / "mpc"))
    ap.add_argument("--range", type=float, default=20.0, help="pitch range to keep, +/- deg")
    ap.add_argument("--margin", type=float, default=3.0, help="the MPC's margin inside it, deg")
    a = ap.parse_args()
    s = constraint_study(range_deg=a.range, margin_deg=a.margin)
    peak = math.degrees(s.rows["mpc"]["pitch_peak_rad"])
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    study_figure(s, out / "constraints.png")
    text = ("# Constraint study: mpc and a PID of the same pitch bandwidth\n\n"
            "15 deg pitch square (period 20 s) under the paper's pulse disturbance, 40 s; the "
            f"pitch to be kept within +/-{a.range:g} deg, the MPC's soft limit "
            f"{a.range - a.margin:g} deg; the PID is Table 4's scaled by lambda = "
            f"{s.pid_scale:.4g} (k_d lambda, k_p lambda^2, k_i lambda^3). Produced by "
            "`python scripts/constraint_study.py`.\n\n" + s.table() +
            f"\nThe MPC's peak {peak:.2f} deg against its soft limit {a.range - a.margin:g} deg "
            f"plus 0.5 deg: {'within' if peak <= a.range - a.margin + 0.5 else 'BEYOND'} (without "
            f"the limit {math.degrees(s.rows[UNLIMITED]['pitch_peak_rad']):.2f} deg). "
            "MPC solves that ended above mpc.tol: "
            f"{100 * s.rows['mpc']['unconverged_fraction']:.2f} %.\n\n"
            "![the runs](constraints.png)\n")
    write_text(out / "report.md", text)
    write_text(out / "study.json", json.dumps({"bandwidth_rad_s": s.bandwidth_rad_s,
                                               "pid_scale": s.pid_scale, "rows": s.rows},
                                              indent=1))
    print(text)


if __name__ == "__main__":
    main()
