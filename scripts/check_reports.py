#!/usr/bin/env python3
"""Regenerate committed reports into a temporary directory and compare them with reports/ byte
for byte: the proof that a change which should not move a number (a refactoring, a move of
modules) did not.

    python scripts/check_reports.py                  # paper and mpc (about 2 min on 2 cores)
    python scripts/check_reports.py paper rig compare compare-rig mpc   # every report (long)

Each report is made by the command that made the committed copy; every file of the committed
directory must be rewritten with the same bytes (a file the command no longer writes counts as
a difference). Exit 0 when every report listed is identical, 1 otherwise (the differing files
named).
"""

import argparse
import filecmp
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: report -> the command that makes it, given its output directory.
REPORTS = {
    "paper": lambda out: ["twinrotor", "reproduce", "--out", out],
    "rig": lambda out: ["twinrotor", "rig-study", "--out", out],
    "compare": lambda out: ["twinrotor", "compare", "--draws", "20", "--tune", "150", "--out", out],
    "compare-rig": lambda out: ["twinrotor", "compare", "--rig", "quanser", "--draws", "20",
                                "--out", out],
    "mpc": lambda out: [sys.executable, str(ROOT / "scripts" / "constraint_study.py"), "--out", out],
}


def differences(committed: Path, made: Path) -> list[str]:
    """The files of ``committed`` that ``made`` lacks or holds with other bytes."""
    out = []
    for f in sorted(p for p in committed.rglob("*") if p.is_file()):
        rel = f.relative_to(committed)
        g = made / rel
        if not g.is_file():
            out.append(f"{rel} (not written)")
        elif not filecmp.cmp(f, g, shallow=False):
            out.append(f"{rel} (differs)")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("reports", nargs="*", metavar="REPORT",
                    help=f"any of {', '.join(REPORTS)} (default paper mpc)")
    a = ap.parse_args(argv)
    # checked here: argparse refuses an empty list (and a list default) against choices
    a.reports = a.reports or ["paper", "mpc"]
    for name in a.reports:
        if name not in REPORTS:
            ap.error(f"unknown report {name!r}; valid: {', '.join(REPORTS)}")
    bad = 0
    with tempfile.TemporaryDirectory() as tmp:
        for name in a.reports:
            out = Path(tmp) / name
            t0 = time.perf_counter()
            proc = subprocess.run(REPORTS[name](str(out)), cwd=ROOT, capture_output=True, text=True)
            took = time.perf_counter() - t0
            if proc.returncode != 0:
                print(f"{name}: the command failed (exit {proc.returncode}): "
                      f"{(proc.stderr or proc.stdout).strip().splitlines()[-1:]}")
                bad += 1
                continue
            diff = differences(ROOT / "reports" / name, out)
            print(f"{name}: {'identical' if not diff else 'DIFFERS: ' + ', '.join(diff)} "
                  f"({took:.0f} s)")
            bad += bool(diff)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
