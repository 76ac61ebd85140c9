#!/usr/bin/env python3
"""The timing study (twinrotor.studies.timing): every scheme's disturbance-induced error and
stability against the I/O delay (0-5 samples) and the sampling jitter (0-30 % of dt) on
--rig quanser under the pulse disturbance; writes reports/timing/report.md, timing.csv and the
figures (or --out DIR). --quick: one scheme, two delays, two jitters, one seed, 12 s runs."""

import argparse
import sys
from pathlib import Path

from twinrotor.errors import TwinrotorInputError
from twinrotor.studies.timing import timing_study, write_report


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent.parent / "reports"
                                          / "timing"))
    ap.add_argument("--quick", action="store_true", help="the quick study (a test runs it)")
    ap.add_argument("--workers", type=int, default=None, help="threads (default: the cores)")
    a = ap.parse_args(argv)
    try:
        study = timing_study(quick=a.quick, workers=a.workers,
                             progress=lambda line: print(line, file=sys.stderr, flush=True))
        paths = write_report(study, a.out)
    except TwinrotorInputError as exc:
        print(f"timing_study: {exc}", file=sys.stderr)
        return 2
    print(f"{len(study.table)} cells in {study.seconds:.0f} s; written: "
          + ", ".join(str(p) for p in paths))
    return 0


if __name__ == "__main__":
    sys.exit(main())
