"""Hostile log files against ``twinrotor replay``: each refused in one line, within 500 MB.

Builds the hostile ``.mat`` (v4, v5 compressed, v7.3) and Parquet cases in a temporary
directory (each small on disk, each claiming or inflating to much more), runs ``twinrotor replay``
on each in a fresh process and prints its exit status, its peak resident memory (``wait4``'s
``ru_maxrss``) and its one line of standard error. Exit 1 if any case is not refused with
exit 2 in one line, or peaks above the limit.

    python scripts/log_memory.py            # every case
    python scripts/log_memory.py --keep DIR # keep the files in DIR
"""

from __future__ import annotations

import argparse
import os
import struct
import subprocess
import sys
import tempfile
import time
import zlib
from pathlib import Path

import numpy as np

LIMIT_MB = 500


def _v5_header():
    text = b"MATLAB 5.0 MAT-file, written by a hostile test".ljust(116, b" ")
    return text + b"\0" * 8 + struct.pack("<H", 0x0100) + b"IM"


def _pad(b):
    return b + b"\0" * (-len(b) % 8)


def _element(mtype, data):
    return struct.pack("<II", mtype, len(data)) + _pad(data)


def _matrix_head(name, dims, data_bytes, cls=6, complex_=False):
    """A miMATRIX element's tag and header (flags, dims, name) and its real part's tag, for a
    real part of ``data_bytes`` bytes of miDOUBLE that follow."""
    flags = _element(6, struct.pack("<II", cls | (0x0800 if complex_ else 0), 0))
    dimse = _element(5, struct.pack(f"<{len(dims)}i", *dims))
    namee = _element(1, name.encode())
    real_tag = struct.pack("<II", 9, data_bytes)
    inner = len(flags) + len(dimse) + len(namee) + 8 + data_bytes + (-data_bytes % 8)
    return struct.pack("<II", 14, inner) + flags + dimse + namee + real_tag


def _compressed_zeros(path, name, dims, inflate_bytes):
    """A v5 file of one compressed variable: the header of ``dims`` doubles, then
    ``inflate_bytes`` zero bytes, compressed as a stream (never held whole)."""
    c = zlib.compressobj(9)
    data_bytes = int(np.prod(dims)) * 8
    parts = [c.compress(_matrix_head(name, dims, data_bytes))]
    zero = bytes(1 << 24)
    left = inflate_bytes
    while left > 0:
        parts.append(c.compress(zero[:min(left, len(zero))]))
        left -= len(zero)
    parts.append(c.flush())
    body = b"".join(parts)
    path.write_bytes(_v5_header() + struct.pack("<II", 15, len(body)) + body)
    return path


def cases(d: Path):
    """``[(name, path, what it does)]`` of the hostile files, built in ``d``."""
    import h5py
    import pyarrow as pa
    import pyarrow.parquet as pq

    out = []
    n = 56_000_000  # 5 x 56e6 doubles: 2.24 GB inflated (the 2.3 MB file)
    out.append(("v5 zlib bomb, 2.24 GB", _compressed_zeros(d / "bomb_big.mat", "data", (5, n),
                                                          5 * n * 8),
                "a compressed matrix of 5 x 56e6 zeros (2.24 GB inflated)"))
    n = 9_500_000
    out.append(("v5 zlib bomb, 380 MB", _compressed_zeros(d / "bomb_small.mat", "data", (5, n),
                                                         5 * n * 8),
                "5 x 9.5e6 zeros (380 MB inflated)"))
    out.append(("v5 claims more than it holds",
                _compressed_zeros(d / "short.mat", "data", (5, 1_500_000), 4096),
                "a header of 5 x 1.5e6 doubles (within the limit), 4 kB of data"))
    out.append(("v5 small matrix, bomb after it",
                _compressed_zeros(d / "tail_bomb.mat", "data", (5, 1000), 2_000_000_000),
                "5 x 1000 zeros declared, 2 GB of zeros in the stream after them"))
    noise = np.random.default_rng(0).standard_normal(5000).tobytes()
    good = zlib.compress(_matrix_head("data", (5, 1000), 40_000) + noise)
    bad = good[:200] + bytes(b ^ 0x5A for b in good[200:])
    p = d / "corrupt.mat"
    p.write_bytes(_v5_header() + struct.pack("<II", 15, len(bad)) + bad)
    out.append(("v5 corrupt zlib data", p, "a valid header, then flipped bytes"))
    p = d / "v4_header.mat"
    head = struct.pack("<5i", 0, 5, 2_000_000_000, 0, 5) + b"data\0"
    p.write_bytes(head + bytes(105 - len(head)))
    out.append(("v4 header, 5 x 2e9", p, "105 bytes claiming a 5 x 2e9 double matrix"))
    p = d / "complex.mat"
    body = _matrix_head("data", (5, 200), 8000, complex_=True)
    p.write_bytes(_v5_header() + body + bytes(8000) + struct.pack("<II", 9, 8000) + bytes(8000))
    out.append(("v5 complex matrix", p, "a complex 5 x 200 matrix"))
    p = d / "v73_huge.mat"
    with h5py.File(p, "w", userblock_size=512) as f:
        ds = f.create_dataset("data", shape=(2_000_000_000, 5), dtype="f8", chunks=(65536, 5),
                              compression="gzip")
        ds.attrs["MATLAB_class"] = np.bytes_("double")
    out.append(("v7.3 dataset of 2e9 x 5", p, "an HDF5 dataset of 80 GB, unwritten (fill value)"))
    p = d / "v73_chunk.mat"
    with h5py.File(p, "w", userblock_size=512) as f:
        ds = f.create_dataset("data", shape=(1000, 5), maxshape=(None, 5), dtype="f8",
                              chunks=(20_000_000, 5), compression="gzip")
        ds.attrs["MATLAB_class"] = np.bytes_("double")
    out.append(("v7.3 chunk of 800 MB", p, "a 1000 x 5 dataset stored in 800 MB chunks"))
    big = "x" * (1 << 20)
    rows = 1000
    table = pa.table({"t": np.zeros(rows), "u_theta": np.zeros(rows), "u_psi": np.zeros(rows),
                      "theta": np.zeros(rows), "psi": np.zeros(rows),
                      "notes": pa.array([big] * rows).dictionary_encode()})
    p = d / "unused_column.parquet"
    pq.write_table(table, p, compression="zstd")
    out.append(("Parquet, unused 1 MB string column", p,
                "1000 rows, a dictionary column of one 1 MB string (1 GB if read)"))
    chunk = pa.table({c: pa.array(np.zeros(1 << 22)) for c in ("t", "u_theta", "u_psi", "theta",
                                                              "psi")})
    p = d / "many_rows.parquet"
    with pq.ParquetWriter(p, chunk.schema, compression="zstd") as w:
        for _ in range(47):
            w.write_table(chunk)
    out.append(("Parquet, 1.97e8 rows of zeros", p,
                "47 x 2^22 rows (7.9 GB of doubles) in a small file"))
    p = d / "wide_strings.parquet"
    pq.write_table(pa.table({"t": pa.array([big] * 300).dictionary_encode(),
                             "u_theta": np.zeros(300), "u_psi": np.zeros(300),
                             "theta": np.zeros(300), "psi": np.zeros(300)}), p,
                   compression="zstd", use_dictionary=False)
    out.append(("Parquet, t as 1 MB strings", p, "a needed column of 300 strings of 1 MB"))
    p = d / "cut.parquet"
    whole = (d / "unused_column.parquet").read_bytes()
    p.write_bytes(whole[: len(whole) // 2])
    out.append(("Parquet cut in half", p, "the first half of a file"))
    return out


def run(path):
    """``(exit status, peak RSS MB, stderr lines, seconds)`` of ``twinrotor replay path``."""
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "twinrotor", "replay", str(path)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    err = proc.stderr.read().decode(errors="replace")
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    return proc.returncode, usage.ru_maxrss / 1024, err.strip().splitlines(), \
        time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keep", metavar="DIR", help="build the files in DIR and keep them")
    ap.add_argument("--build", metavar="DIR", help=argparse.SUPPRESS)  # the building process
    args = ap.parse_args(argv)
    if args.build:
        for name, path, what in cases(Path(args.build)):
            print(f"{name}\t{path}\t{what}")
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(args.keep or tmp)
        d.mkdir(parents=True, exist_ok=True)
        # built in a process of their own: this one stays small, so that the children's peak
        # (counted from their fork) is theirs alone
        listing = subprocess.run([sys.executable, __file__, "--build", str(d)], check=True,
                                 capture_output=True, text=True).stdout
        built = [(n, Path(p), w) for n, p, w in (ln.split("\t") for ln in listing.splitlines())]
        bad = 0
        print(f"{'case':38s} {'file':>10s} {'exit':>4s} {'peak RSS':>9s} {'time':>6s}  message")
        for name, path, what in built:
            rc, mb, lines, secs = run(path)
            ok = rc == 2 and len(lines) == 1 and lines[0].startswith("twinrotor: error: ") \
                and mb < LIMIT_MB
            bad += not ok
            size = path.stat().st_size
            print(f"{name:38s} {size / 1e3:8.0f}kB {rc:4d} {mb:7.0f}MB {secs:5.1f}s  "
                  f"{'' if ok else 'FAIL '}{(lines or [''])[0][:150]}")
        print(f"{len(built) - bad} of {len(built)} refused in one line within {LIMIT_MB} MB")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
