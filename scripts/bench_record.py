#!/usr/bin/env python3
"""Run ``twinrotor bench --json`` and keep its figures as a record of the benchmarks page.

    python scripts/bench_record.py --scenarios 400 --duration 10      # every scheme
    python scripts/bench_record.py --controller pid-afc --controller mpc

The record (``docs/benchmarks/<date>-<cpu>.json``) holds what ``bench --json`` printed, the
machine it ran on (CPU model, cores, instruction set), the date, the load average before and
after, and the command; ``docs/benchmarks.md`` draws one table per machine from every record
(the ``twinrotor-bench`` directive, ``docs/_ext/benchref.py``). Timings depend on the load of
the machine: the record says what it was, nothing is tuned against it.
"""

import argparse
import datetime
import json
import os
import platform
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, help="record file (default docs/benchmarks/DATE-CPU.json)")
    ap.add_argument("--note", default="", help="a line about the conditions of the run")
    args, bench_args = ap.parse_known_args(argv)
    cmd = ["twinrotor", "bench", "--json", *bench_args]
    load0 = os.getloadavg()
    start = datetime.datetime.now(datetime.timezone.utc)
    proc = subprocess.run(cmd, capture_output=True, text=True, check=True)
    load1 = os.getloadavg()
    results = json.loads(proc.stdout)
    cpu = results[0]["cpu"] if results else platform.processor()
    record = {
        "date": start.strftime("%Y-%m-%d"),
        "machine": {"cpu": cpu, "cores": os.cpu_count(), "isa": results[0].get("isa"),
                    "lanes": results[0].get("lanes"), "python": platform.python_version(),
                    "system": platform.system()},
        "load_average": {"before": [round(v, 2) for v in load0],
                         "after": [round(v, 2) for v in load1]},
        "command": " ".join(cmd),
        "note": args.note,
        "results": results,
    }
    slug = re.sub(r"[^a-z0-9]+", "-", cpu.lower()).strip("-")[:40]
    out = args.out or ROOT / "docs" / "benchmarks" / f"{record['date']}-{slug}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(json.dumps(record, indent=1) + "\n")
    tmp.replace(out)  # whole or absent
    print(f"wrote {out} ({len(results)} schemes, load {load0[0]:.1f} -> {load1[0]:.1f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
