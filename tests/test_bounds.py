"""Inputs read within bounds, builds bounded before they start, and no exit 3 on any input.

Properties and their references:

- the bounded MATLAB reader gives what scipy.io (v4, v5, v5 compressed) and h5py (v7.3) read,
  exactly; what a header claims beyond the file or the work limit is refused before anything is
  allocated or inflated (numpy's allocation and zlib's inflation replaced by functions that
  fail the test); complex data is refused, not dropped;
- a Parquet log's unused column is never read (the columns pyarrow is asked for recorded);
- a log of fewer than 100 samples, or at a period outside sim.dt's range, is refused;
- every registered scheme's estimated size is at least the exact count of its built step (and
  not wildly above it), so the estimate is a bound; mpc.iterations at its maximum is refused
  before any C is generated, naming the parameter and the largest value that fits, which the
  exact count confirms;
- TOML and JSON nested beyond the limit exit 2 in one line, never 3 (the fuzz of mutated log
  files is in tests/test_fuzz.py).
"""

import contextlib
import io
import struct
import zlib

import numpy as np
import pandas as pd
import pytest
import scipy.io

from twinrotor import cli
from twinrotor.cli import common as cli_common
from twinrotor.errors import TwinrotorInputError
from twinrotor.bounded import read_mat, read_parquet
from twinrotor.ident.bounded import MIN_SAMPLES

_PARSER = cli._parser()


def _call(argv):
    """``(exit status, error lines)`` of the command line's boundary in this process."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            args = _PARSER.parse_args([str(a) for a in argv])
            args.debug = False
            rc = cli_common.run_command(args.func, args)
        except SystemExit as exc:
            rc = exc.code
    lines = [ln for ln in err.getvalue().splitlines() if not ln.startswith("twinrotor: warning:")]
    return rc, lines


def _matrix(n=300, dt=1e-3):
    t = np.arange(n) * dt
    return np.vstack([t, np.sin(5 * t), np.cos(3 * t), 0.05 * np.sin(2 * t), 0.05 * np.cos(t)])


def _v73(path, m):
    import h5py

    with h5py.File(path, "w", userblock_size=512) as f:
        ds = f.create_dataset("data", data=m.T, chunks=True, compression="gzip")
        ds.attrs["MATLAB_class"] = np.bytes_("double")
    with open(path, "r+b") as fh:  # MATLAB's text header in the user block
        fh.write(b"MATLAB 7.3 MAT-file".ljust(116, b" ") + b"\0" * 8 + b"\x00\x02IM")
    return path


def test_mat_reader_equals_scipy_and_h5py(tmp_path):
    """v4, v5 and compressed v5 (with a text and a cell variable skipped), an int16 matrix, and
    v7.3: the matrices scipy.io.loadmat (h5py for v7.3) reads, bit for bit, as float64."""
    m = _matrix()
    for fmt, comp in (("4", False), ("5", False), ("5", True)):
        p = tmp_path / f"m{fmt}{comp}.mat"
        extra = {"note": "text", "cells": np.array([1, "a"], dtype=object)} if fmt == "5" else {}
        scipy.io.savemat(p, {"data": m, "ints": (m * 100).astype(np.int16), **extra}, format=fmt,
                         do_compression=comp)
        ref = scipy.io.loadmat(p)
        got = read_mat(p, "x")
        assert sorted(got) == ["data", "ints"], (fmt, comp, sorted(got))
        for k in got:
            assert got[k].dtype == np.float64 and np.array_equal(got[k], ref[k].astype(float))
    import h5py

    p = _v73(tmp_path / "m73.mat", m)
    with h5py.File(p) as f:
        ref = f["data"][()].T
    assert np.array_equal(read_mat(p, "x")["data"], ref) and np.array_equal(ref, m)


def _v5_compressed_header(path, dims):
    """A v5 file of one compressed matrix whose header claims ``dims`` doubles and which holds
    only a few kB of zeros after it."""
    def el(t, d):
        return struct.pack("<II", t, len(d)) + d + b"\0" * (-len(d) % 8)

    body = el(6, struct.pack("<II", 6, 0)) + el(5, struct.pack("<2i", *dims)) + el(1, b"data")
    nbytes = dims[0] * dims[1] * 8
    inner = struct.pack("<II", 14, len(body) + 8 + nbytes) + body + struct.pack("<II", 9, nbytes)
    z = zlib.compress(inner + bytes(4096))
    head = b"MATLAB 5.0 MAT-file".ljust(116, b" ") + b"\0" * 8 + b"\x00\x01IM"
    path.write_bytes(head + struct.pack("<II", 15, len(z)) + z)
    return path


def test_claims_beyond_the_file_or_the_limit_are_refused_before_allocating(tmp_path, monkeypatch):
    """A 105-byte v4 header claiming 5 x 2e9 doubles, a compressed v5 matrix claiming 5 x 5e7
    (2 GB inflated): each one line naming the matrix, with numpy's reading and zlib's inflating
    of data made to fail the test; a compressed matrix claiming more than its stream holds is
    refused as truncated."""
    p4 = tmp_path / "v4.mat"
    head = struct.pack("<5i", 0, 5, 2_000_000_000, 0, 5) + b"data\0"
    p4.write_bytes(head + bytes(105 - len(head)))
    p5 = _v5_compressed_header(tmp_path / "bomb.mat", (5, 50_000_000))
    import twinrotor.bounded as bounded

    def never(*a, **k):
        raise AssertionError("data read or inflated")

    monkeypatch.setattr(bounded.np, "fromfile", never)
    real_inflate = bounded._inflate
    monkeypatch.setattr(bounded, "_inflate", lambda fh, start, nbytes, want, *a: never()
                        if want > 1 << 17 else real_inflate(fh, start, nbytes, want, *a))
    with pytest.raises(TwinrotorInputError, match=r"'data'.*claims 5 x 2,000,000,000 values"):
        read_mat(p4, "log v4.mat")
    with pytest.raises(TwinrotorInputError, match=r"'data' \(5 x 50,000,000 double, from its "
                                                  r"header\): a log of 50,000,000 samples"):
        read_mat(p5, "log bomb.mat")
    monkeypatch.undo()
    short = _v5_compressed_header(tmp_path / "short.mat", (5, 100_000))
    with pytest.raises(TwinrotorInputError, match="ends after 4,0.. of its 4,000,000 bytes"):
        read_mat(short, "log short.mat")


def test_complex_short_and_mis_sampled_logs_are_refused(tmp_path):
    """Complex data (v5 and v4) is refused, not its real part kept; a log of 99 samples and one
    sampled at 1e-300 s (which sim.dt refuses) or 0.1 s are refused naming the count or period."""
    from twinrotor.ident.logs import read_logs
    from twinrotor.params import Config

    m = _matrix()
    for fmt in ("4", "5"):
        scipy.io.savemat(tmp_path / f"c{fmt}.mat", {"data": m + 1e-3j}, format=fmt)
        with pytest.raises(TwinrotorInputError, match="'data' is complex; valid: real numbers"):
            read_logs(tmp_path / f"c{fmt}.mat")
    scipy.io.savemat(tmp_path / "short.mat", {"data": _matrix(MIN_SAMPLES - 1)})
    with pytest.raises(TwinrotorInputError, match="99 samples; a log needs at least 100"):
        read_logs(tmp_path / "short.mat")
    with pytest.raises(TwinrotorInputError):
        Config().with_overrides({"sim.dt": 1e-300})  # the range the log's period is held to
    for dt in (1e-300, 0.1):  # 0.1 declared in s: undeclared, steps of 0.1 are read as ms
        scipy.io.savemat(tmp_path / "dt.mat", {"data": _matrix(300, dt)})
        with pytest.raises(TwinrotorInputError, match=r"a sample period of .* s; valid: 1e-06 to "
                                                      r"0.05 s \(the range of sim.dt"):
            read_logs(tmp_path / "dt.mat", rows=["t [s]", "u_theta", "u_psi", "theta", "psi"])


def test_parquet_reads_only_the_needed_columns(tmp_path, monkeypatch):
    """A Parquet log with an unused column of one 1 MB string (1 GB if read): the replay's reader
    asks pyarrow for the log's columns only and gives the same log as without the column."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from twinrotor.ident.logs import read_logs

    m = _matrix()
    cols = {k: m[i] for i, k in enumerate(("t", "u_theta", "u_psi", "theta", "psi"))}
    pq.write_table(pa.table(cols), tmp_path / "plain.parquet")
    notes = pa.DictionaryArray.from_arrays(pa.array(np.zeros(m.shape[1], np.int32)),
                                           pa.array(["x" * (1 << 20)]))
    pq.write_table(pa.table({**cols, "notes": notes}), tmp_path / "notes.parquet")
    asked = []
    real = pq.ParquetFile.read

    def spy(self, columns=None, **k):
        asked.append(columns)
        return real(self, columns=columns, **k)

    monkeypatch.setattr(pq.ParquetFile, "read", spy)
    (a,), (b,) = read_logs(tmp_path / "plain.parquet"), read_logs(tmp_path / "notes.parquet")
    assert asked[-1] == ["t", "u_theta", "u_psi", "theta", "psi"]
    assert np.array_equal(a.u, b.u) and np.array_equal(a.y, b.y)
    df = read_parquet(tmp_path / "notes.parquet", "x", ["t"])
    assert list(df.columns) == ["t"]


def test_size_estimate_bounds_every_schemes_built_step():
    """For every registered scheme at its defaults on the rig (its largest loop: encoders, rotor
    lag, stops, an estimator), and at the extremes that drive its size (mpc's moves and
    iterations, the AFC's substeps, the loop's I/O delay and jitter): the estimate is at least
    the built step's exact operation
    count (CasADi's n_instructions) and at most 2.5 times it plus 1,000."""
    from twinrotor.closed_loop import closed_loop
    from twinrotor.codegen.size import estimate
    from twinrotor.components import SCHEMES
    from twinrotor.params import Config

    cases = [(s, {}, rig) for s in ("pid", "pid-afc", "pid-afc-il", "pid-afc-fl", "st-pid-afc",
                                    "pid-afc-rls", "pid-dob", "lqr-i", "mpc", "smc", "adrc")
             for rig in (True,)]
    # the built-in schemes (a user's, registered by another test in this process, left out)
    assert {c[0] for c in cases} == {n for n in SCHEMES.names()
                                     if SCHEMES[n].__module__.startswith("twinrotor.")}
    cases += [("mpc", {"mpc.moves": 1, "mpc.iterations": 40}, True),
              ("mpc", {"mpc.moves": 6, "mpc.iterations": 25}, True),
              ("pid-afc-rls", {"afc.substeps": 20, "sim.io_delay": 0}, True),  # ideal timing only
              ("pid-afc-rls", {"sim.io_delay": 50, "sim.jitter_model": "uniform"}, True)]
    for name, over, rig in cases:
        cfg = (Config.rig("quanser") if rig else Config()).with_overrides(over)
        loop = closed_loop(name, cfg)
        comps = (*loop.disturbances, *loop.metrics, *dict.fromkeys(loop.references))
        est = sum(p.operations for p in estimate(loop.scheme, dict(loop.build), comps))
        exact = loop.step.n_instructions()
        assert exact <= est <= 2.5 * exact + 1000, (name, over, rig, est, exact)


def test_mpc_iterations_at_its_maximum_is_refused_before_building(monkeypatch):
    """mpc.iterations = 500 (its declared maximum) through the compiled run: one line naming
    mpc.iterations and the largest value that fits, with the C generation and the compiler made
    to fail the test; the exact count at that value is within the limit, one above it not by
    much (the estimate is not far from what would be built)."""
    import twinrotor.codegen.run as run_mod
    from twinrotor.closed_loop import closed_loop
    from twinrotor.limits import MAX_OPERATIONS
    from twinrotor.params import Config

    def never(*a, **k):
        raise AssertionError("C generated or compiled")

    monkeypatch.setattr(run_mod, "run_sources", never)
    monkeypatch.setattr(run_mod, "build_shared", never)
    rc, lines = _call(["simulate", "--controller", "mpc", "--set", "mpc.iterations=500",
                       "--duration", "0.1"])
    assert rc == 2 and len(lines) == 1, lines
    import re

    m = re.search(r"mpc.iterations = 500: .* over the limit of 40,000 .* valid: mpc.iterations "
                  r"<= (\d+) for a compiled run", lines[0])
    assert m, lines[0]
    fits = int(m.group(1))
    exact = closed_loop("mpc", Config().with_overrides({"mpc.iterations": fits})).step
    assert exact.n_instructions() <= MAX_OPERATIONS
    over = closed_loop("mpc", Config().with_overrides({"mpc.iterations": fits + 3})).step
    assert over.n_instructions() > 0.9 * MAX_OPERATIONS


@pytest.mark.parametrize("text", [
    '[config]\n"sim.duration" = ' + "[" * 3000 + "]" * 3000 + "\n",
    "x = " + "{a=" * 3000 + "1" + "}" * 3000 + "\n",
    '[config]\n"sim.duration" = ' + "[" * 40 + "1" + "]" * 40 + "\n",
])
def test_deeply_nested_toml_is_one_line(tmp_path, text):
    """TOML nested 3,000 deep (which the parser cannot take) or 40 deep (past the limit of 32):
    simulate --config, --plant and sweep FILE exit 2 in one line saying so."""
    f = tmp_path / "deep.toml"
    f.write_text(text)
    for argv in (["simulate", "--config", f], ["simulate", "--plant", f],
                 ["sweep", f, "--out", tmp_path / "o"]):
        rc, lines = _call(argv)
        assert rc == 2 and len(lines) == 1 and "nested more than 32 levels" in lines[0], lines


def test_deeply_nested_changed_line_is_ignored_by_animate(tmp_path):
    """A run's CSV whose `# changed:` JSON nests 100,000 deep (not readable, as if absent): the
    animation is written (exit 0) with the view scaled to the log."""
    from twinrotor.result import write_csv

    t = np.arange(200) * 1e-3
    z = np.zeros_like(t)
    p = tmp_path / "run.csv"
    write_csv(p, "# twinrotor 0; config default; digest 0; controller pid\n# changed: "
              + "[" * 100_000 + "]" * 100_000
              + "\nt [s],theta [rad],psi [rad],u_theta [V],u_psi [V]", [t, z, z, z + 1, z + 1])
    rc, lines = _call(["animate", p, "--out", tmp_path / "a.gif", "--fps", "5"])
    assert rc == 0 and not lines, lines
