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
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _refuse(msg: str) -> int:
    print(f"bench_record: {msg}", file=sys.stderr)
    return 2


def _check_out(out: Path, force: bool) -> str | None:
    """Why the record cannot be written to ``out`` (None if it can), checked before the bench
    runs."""
    if out.is_dir():
        return f"--out {out} is a directory; give the record's file name"
    if out.exists() and not out.is_file():
        return f"--out {out} exists and is not a regular file; give a record file's name"
    if out.exists() and not force:
        return f"--out {out} exists; --force replaces it"
    for parent in out.parents:  # the first that exists must be a folder
        if parent.exists():
            if not parent.is_dir():
                return f"--out {out}: {parent} is not a directory"
            break
    try:  # its folder made, and a file written there and removed: as the record will be
        out.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out.parent, prefix=".bench-record-"):
            pass
    except OSError as exc:
        return f"--out {out}: cannot write there ({exc.strerror or exc})"
    return None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, help="record file (default docs/benchmarks/DATE-CPU.json)")
    ap.add_argument("--force", action="store_true", help="replace an existing record file")
    ap.add_argument("--note", default="", help="a line about the conditions of the run")
    args, bench_args = ap.parse_known_args(argv)
    from twinrotor.engines.bench import cpu_model

    cpu = cpu_model() or platform.processor() or "unknown-cpu"
    start = datetime.datetime.now(datetime.timezone.utc)
    slug = re.sub(r"[^a-z0-9]+", "-", cpu.lower()).strip("-")[:40]
    out = args.out or ROOT / "docs" / "benchmarks" / f"{start.strftime('%Y-%m-%d')}-{slug}.json"
    why = _check_out(out, args.force)
    if why:
        return _refuse(why)
    cmd = [sys.executable, "-m", "twinrotor", "bench", "--json", *bench_args]
    load0 = os.getloadavg()
    # the bench's messages (its warnings, a refusal) go to this terminal; its figures to the record
    try:
        proc = subprocess.run(cmd, stdout=subprocess.PIPE, text=True)
    except KeyboardInterrupt:  # the bench, in this terminal's group, was interrupted too
        print("bench_record: interrupted; no record written", file=sys.stderr)
        return 130
    load1 = os.getloadavg()
    if proc.returncode != 0:
        status = proc.returncode if proc.returncode > 0 else 128 - proc.returncode
        print("bench_record: twinrotor bench "
              + (f"exited {proc.returncode}" if proc.returncode > 0
                 else f"was ended by signal {-proc.returncode}") + "; no record written",
              file=sys.stderr)
        return status
    results = json.loads(proc.stdout)
    record = {
        "date": start.strftime("%Y-%m-%d"),
        "machine": {"cpu": results[0]["cpu"] if results else cpu, "cores": os.cpu_count(),
                    "isa": results[0].get("isa") if results else None,
                    "lanes": results[0].get("lanes") if results else None,
                    "python": platform.python_version(), "system": platform.system()},
        "load_average": {"before": [round(v, 2) for v in load0],
                         "after": [round(v, 2) for v in load1]},
        "command": " ".join(["twinrotor", "bench", "--json", *bench_args]),
        "note": args.note,
        "results": results,
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile("w", dir=out.parent, prefix=f".{out.name}.",
                                     delete=False) as fh:
        fh.write(json.dumps(record, indent=1) + "\n")
    os.replace(fh.name, out)  # whole or absent
    print(f"wrote {out} ({len(results)} schemes, load {load0[0]:.1f} -> {load1[0]:.1f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
