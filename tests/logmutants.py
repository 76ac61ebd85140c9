"""Valid logs of every format the readers take, and byte-level mutations of them: the inputs of
the log fuzz (tests/test_fuzz.py and scripts/fuzz_logs.py, which imports it as
scripts/ident_recovery.py imports rigsim)."""

import struct

import numpy as np


def log_matrix(n=300, dt=1e-3):
    t = np.arange(n) * dt
    return np.vstack([t, np.sin(5 * t), np.cos(3 * t), 0.05 * np.sin(2 * t), 0.05 * np.cos(t)])


def bases(d):
    """One valid log of each format (300 samples)."""
    import h5py
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq
    import scipy.io

    from twinrotor.result import write_csv

    m = log_matrix()
    names = ("t", "u_theta", "u_psi", "theta", "psi")
    out = {}
    for fmt, comp in (("4", False), ("5", False), ("5", True)):
        out[f"v{fmt}{'z' if comp else ''}.mat"] = d / f"v{fmt}{'z' if comp else ''}.mat"
        scipy.io.savemat(out[f"v{fmt}{'z' if comp else ''}.mat"], {"data": m}, format=fmt,
                         do_compression=comp)
    out["v73.mat"] = d / "v73.mat"
    with h5py.File(out["v73.mat"], "w", userblock_size=512) as f:
        ds = f.create_dataset("data", data=m.T, chunks=True, compression="gzip")
        ds.attrs["MATLAB_class"] = np.bytes_("double")
    with open(out["v73.mat"], "r+b") as fh:  # MATLAB's text header in the user block
        fh.write(b"MATLAB 7.3 MAT-file".ljust(116, b" ") + b"\0" * 8 + b"\x00\x02IM")
    out["log.parquet"] = d / "log.parquet"
    pq.write_table(pa.table({k: m[i] for i, k in enumerate(names)}), out["log.parquet"])
    out["tool.csv"] = d / "tool.csv"
    write_csv(out["tool.csv"], "# twinrotor 0; config default\n" + ",".join(f"{k} [x]" for k in names),
              list(m))
    out["rig.csv"] = d / "rig.csv"
    pd.DataFrame(m.T, columns=names).to_csv(out["rig.csv"], index=False)
    return out


def mutants(data: bytes, rng, n):
    """``n`` mutations of ``data``: bytes flipped, the file cut, a block repeated or removed,
    32-bit fields overwritten with extreme integers."""
    out = []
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
        out.append(bytes(b))
    return out
