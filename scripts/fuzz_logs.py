"""The long fuzz of the log formats: mutated .mat, Parquet and CSV logs through ``replay``.

Builds one valid log of each format (MATLAB v4, v5, compressed v5, v7.3; Parquet; a CSV the tool
wrote and a foreign one), mutates each ``--per-format`` times (bytes flipped, the file cut, a
block repeated or removed, 32-bit fields set to extreme integers; seeded), and runs ``twinrotor
replay`` on every mutant through the command line's boundary in this process. Prints how many
exited 0, 1 and 2, and every mutant that exited otherwise, printed more than one error line, or
raised past the boundary (exit 1 if any). The suite runs a deterministic sample of 378
(tests/test_bounds.py).

    python scripts/fuzz_logs.py --per-format 500 --seed 1
"""

from __future__ import annotations

import argparse
import contextlib
import io
import struct
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def bases(d: Path) -> dict:
    import h5py
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq
    import scipy.io

    from twinrotor.result import write_csv

    t = np.arange(300) * 1e-3
    m = np.vstack([t, np.sin(5 * t), np.cos(3 * t), 0.05 * np.sin(2 * t), 0.05 * np.cos(t)])
    names = ("t", "u_theta", "u_psi", "theta", "psi")
    out = {}
    for fmt, comp in (("4", False), ("5", False), ("5", True)):
        p = d / f"v{fmt}{'z' if comp else ''}.mat"
        scipy.io.savemat(p, {"data": m}, format=fmt, do_compression=comp)
        out[p.name] = p
    p = d / "v73.mat"
    with h5py.File(p, "w", userblock_size=512) as f:
        ds = f.create_dataset("data", data=m.T, chunks=True, compression="gzip")
        ds.attrs["MATLAB_class"] = np.bytes_("double")
    with open(p, "r+b") as fh:
        fh.write(b"MATLAB 7.3 MAT-file".ljust(116, b" ") + b"\0" * 8 + b"\x00\x02IM")
    out[p.name] = p
    p = d / "log.parquet"
    pq.write_table(pa.table({k: m[i] for i, k in enumerate(names)}), p)
    out[p.name] = p
    p = d / "tool.csv"
    write_csv(p, "# twinrotor 0; config default\n" + ",".join(f"{k} [x]" for k in names), list(m))
    out[p.name] = p
    p = d / "rig.csv"
    pd.DataFrame(m.T, columns=names).to_csv(p, index=False)
    out[p.name] = p
    return out


def mutants(data: bytes, rng, n):
    extremes = [0, 1, 0x7FFFFFFF, 0xFFFFFFFF, 0x80000000, 2_000_000_000, 15, 14]
    for k in range(n):
        b = bytearray(data)
        kind = k % 5
        if kind == 0:
            for _ in range(int(rng.integers(1, 9))):
                b[int(rng.integers(len(b)))] ^= int(rng.integers(1, 256))
        elif kind == 1:
            b = b[:int(rng.integers(1, len(b)))]
        elif kind == 2:
            i, j = sorted(int(x) for x in rng.integers(0, len(b), 2))
            b = b[:j] + b[i:j] + b[j:] if k % 2 else b[:i] + b[j:]
        else:
            for _ in range(int(rng.integers(1, 4))):
                i = int(rng.integers(0, max(len(b) - 4, 1)))
                b[i:i + 4] = struct.pack("<I", extremes[int(rng.integers(len(extremes)))])
        yield bytes(b)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-format", type=int, default=500, help="mutants per format (default 500)")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    import warnings

    from twinrotor import cli
    from twinrotor.cli import common

    warnings.simplefilter("ignore")
    parser = cli._parser()
    rng = np.random.default_rng(args.seed)
    counts, bad, t0 = {}, [], time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        for name, base in bases(d).items():
            for i, data in enumerate(mutants(base.read_bytes(), rng, args.per_format)):
                f = d / f"m-{name}"
                f.write_bytes(data)
                out, err = io.StringIO(), io.StringIO()
                try:
                    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                        a = parser.parse_args(["replay", str(f)])
                        a.debug = False
                        rc = common.run_command(a.func, a)
                except BaseException as exc:  # noqa: BLE001  (past the boundary: the failure)
                    rc = f"raised {type(exc).__name__}: {exc}"
                lines = [ln for ln in err.getvalue().splitlines()
                         if not ln.startswith("twinrotor: warning:")]
                counts[rc if isinstance(rc, int) else "raised"] = counts.get(
                    rc if isinstance(rc, int) else "raised", 0) + 1
                if rc not in (0, 1, 2) or rc == 2 and len(lines) != 1:
                    bad.append((name, i, rc, lines[:3]))
    n = args.per_format * 7
    print(f"{n} mutated logs in {time.perf_counter() - t0:.1f} s: exit status counts "
          f"{dict(sorted(counts.items(), key=str))}")
    for b in bad:
        print("FAIL", *b)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
