"""Bounded work: one limit (scenarios x samples, and the memory it implies) refuses every command
over it before anything runs, a lying .npy header is refused before anything is allocated, and
``simulate --seeds`` runs chunk by chunk with the statistics of each seed run alone.

References: the arithmetic of the message recomputed here from the command's own numbers
(scenarios, samples = duration / dt), the files on disk before and after, functions that fail the
test if they are called (the run or the allocation that must not happen), and seeds simulated one
at a time by the CasADi VM (``twinrotor.closed_loop.simulate``, not the compiled sweep) averaged
with Python's ``statistics``.
"""

import math
import os
import statistics
import subprocess
import sys

import numpy as np
import pytest

from twinrotor.errors import TwinrotorInputError
from twinrotor.limits import MAX_MEMORY, MAX_SAMPLES, SCENARIO_BYTES


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "twinrotor", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd, timeout=300)


def _refused_in_one_line(proc):
    """Exit 2 and exactly one line on standard error: the limit's message, no traceback."""
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert "exceeds the" in lines[0] and "valid: at most" in lines[0], lines[0]
    return lines[0]


def test_tune_a_billion_draws_refused_before_any_run(tmp_path, monkeypatch):
    """``tune --draws 1000000000``: exit 2, one line giving 36 points (6 x PID's 6 gains) x
    6 x (1 + 1e9) scenarios (5 disturbed runs and the undisturbed one) x 30,000 samples; nothing
    written. In the library the scenarios are never built and the loop never runs (both replaced
    by functions that fail)."""
    out = tmp_path / "t"
    proc = _cli("tune", "--controller", "pid", "--budget", "1", "--draws", "1000000000",
                "--out", out, cwd=tmp_path)
    line = _refused_in_one_line(proc)
    scenarios = 6 * 6 * 6 * (1 + 10 ** 9)  # none, sine, pulse, 3 random seeds; nominal + draws
    assert f"{scenarios:.3g} scenarios x 30,000 samples = {scenarios * 30000:.3g}" in line, line
    assert not out.exists() and not (tmp_path / "tune").exists()

    import twinrotor.engines.tune as tune_mod

    def never(*a, **k):
        raise AssertionError("ran although the work is over the limit")

    monkeypatch.setattr(tune_mod, "scenarios", never)
    monkeypatch.setattr(tune_mod, "_Evaluator", never)
    with pytest.raises(TwinrotorInputError, match="exceeds the limit"):
        tune_mod.tune_gains("pid", draws=10 ** 9, spread=(("m_h", 0.1),), budget=1.0)


def test_sweep_over_the_sample_limit_refused(tmp_path):
    """2e7 seeds of 30 s at 1 ms = 6e11 samples > 3e11: exit 2, one line, no --out."""
    out = tmp_path / "o"
    line = _refused_in_one_line(_cli("sweep", "--controller", "pid", "--disturbance", "random",
                                     "--seeds", "20000000", "--out", out, cwd=tmp_path))
    assert f"20,000,000 scenarios x 30,000 samples = {2e7 * 3e4:.3g} samples" in line
    assert 2e7 * 3e4 > MAX_SAMPLES and not out.exists()


def test_sweep_over_the_memory_limit_refused(tmp_path):
    """3e6 seeds of 1 s are within the sample limit (3e9) but their table is not: 3e6 x 2 kB =
    6 GB > 4 GB. Refused before the sweep claims a directory."""
    n = 3_000_000
    assert n * 1000 <= MAX_SAMPLES and n * SCENARIO_BYTES > MAX_MEMORY
    line = _refused_in_one_line(_cli("sweep", "--controller", "pid", "--disturbance", "random",
                                     "--seeds", n, "--set", "sim.duration=1", cwd=tmp_path))
    assert f"{n:,} scenarios held x 2 kB = {n * SCENARIO_BYTES / 1e9:.3g} GB" in line, line
    assert list(tmp_path.iterdir()) == []  # no sweeps/<digest> either


def test_compare_over_the_limit_refused(tmp_path):
    """``compare --draws 1000000000``: refused in one line before any run, from its count of
    every registered scheme x 8 disturbance runs x (1 + 1e9) plants."""
    from twinrotor.components import SCHEMES

    builtin = [s for s in SCHEMES if type(s).__module__.startswith("twinrotor.")]  # not tests
    line = _refused_in_one_line(_cli("compare", "--draws", "1000000000", "--out", tmp_path / "c",
                                     cwd=tmp_path))
    assert f"{len(builtin)} schemes x 8 disturbance runs x 1,000,000,001 plants" in line, line
    assert not list((tmp_path / "c").glob("*"))


def test_compare_work_counts_the_runs_it_makes():
    """compare_work's scenario count equals the rows of what compare then runs (one scheme,
    one draw, no DOB study, 1 s): 8 disturbance runs x 2 plants."""
    from twinrotor.studies.compare import compare_schemes, compare_work
    from twinrotor.params import Config

    cfg = Config().with_overrides({"sim.duration": 6.0})
    work = compare_work(("pid",), 1, cfg, dob=False)
    res = compare_schemes(("pid",), cfg, draws=1, dob=False)
    assert work.scenarios == len(res.runs) == 16 and work.samples == 6000


def test_simulate_seeds_over_the_limit_refused(tmp_path):
    """``simulate --seeds 20000000``: 6e11 samples, refused in one line (run chunk by chunk, its
    memory is no longer the obstacle; its work is)."""
    line = _refused_in_one_line(_cli("simulate", "--disturbance", "random", "--seeds", "20000000",
                                     cwd=tmp_path))
    assert line.startswith("twinrotor: error: simulate --seeds 20000000: 20,000,000 scenarios")


def _lying_npy(path, shape, data=b"\0" * 72):
    from numpy.lib import format as npf

    with open(path, "wb") as fh:
        npf.write_array_header_1_0(fh, {"descr": "<f8", "fortran_order": False, "shape": shape})
        fh.write(data)
    return path


def test_npy_whose_header_lies_refused_without_allocating(tmp_path, monkeypatch):
    """A 200-byte .npy claiming shape (1e11,) (800 GB): refused from its header, numpy.load never
    called (it would try to allocate); on the command line exit 2 in one line naming the shape.
    A complete .npy still loads, value for value."""
    from twinrotor.cli import simulate as cli_simulate

    bad = _lying_npy(tmp_path / "huge.npy", (10 ** 11,))
    assert os.path.getsize(bad) == 200
    good = tmp_path / "ok.npy"
    w = np.sin(np.arange(30000) * 1e-3)
    np.save(good, w)
    real_load = np.load

    def load(*a, **k):
        if str(a[0]) == str(bad):
            raise AssertionError("numpy.load called on the lying file")
        return real_load(*a, **k)

    monkeypatch.setattr(np, "load", load)
    with pytest.raises(TwinrotorInputError, match=r"claims shape \(100000000000,\)"):
        cli_simulate._load_disturbance_file(str(bad))
    assert np.array_equal(cli_simulate._load_disturbance_file(str(good)), w)
    proc = _cli("simulate", "--disturbance-file", bad, cwd=tmp_path)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "(800 GB) but the file holds 72 B" in proc.stderr, proc.stderr


def test_npy_too_large_for_memory_and_huge_csv_refused_before_reading(tmp_path, monkeypatch):
    """A complete header of 6e8 values (4.8 GB > 4 GB) is refused by the memory limit before it
    is read (a sparse file of that size); a sparse 5 GB CSV (up to 2.5e9 values) likewise,
    numpy.loadtxt and pandas.read_csv never called."""
    import pandas as pd

    from twinrotor.cli import simulate as cli_simulate

    n = 600_000_000
    assert 8 * n > MAX_MEMORY
    big = _lying_npy(tmp_path / "big.npy", (n,), data=b"")
    header = os.path.getsize(big)
    with open(big, "r+b") as fh:
        fh.truncate(header + 8 * n)  # sparse: the data is "there", nothing is written
    csv = tmp_path / "big.csv"
    with open(csv, "wb") as fh:
        fh.truncate(5 * 10 ** 9)

    def never(*a, **k):
        raise AssertionError("read although over the limit")

    for mod, name in ((np, "load"), (np, "loadtxt"), (pd, "read_csv")):
        monkeypatch.setattr(mod, name, never)
    with pytest.raises(TwinrotorInputError, match="4.8 GB of memory exceeds the limit of 4 GB"):
        cli_simulate._load_disturbance_file(str(big))
    with pytest.raises(TwinrotorInputError, match=r"2\.5e\+09 array values x 8 B = 20 GB"):
        cli_simulate._load_disturbance_file(str(csv))


def test_disturbance_file_of_the_wrong_length_refused_before_reading(tmp_path, monkeypatch):
    """With the run's duration / dt = 1000 samples known: a complete sparse .npy of 1e8 values
    (inside the memory limit) and a 41 MB CSV (more than 1000 rows of two 40-character cells can
    fill) are refused before numpy or pandas reads them, naming the expected length; a 1000-row
    CSV still loads."""
    import pandas as pd

    from twinrotor.cli import simulate as cli_simulate

    n = 10 ** 8
    big = _lying_npy(tmp_path / "long.npy", (n,), data=b"")
    with open(big, "r+b") as fh:
        fh.truncate(os.path.getsize(big) + 8 * n)
    csv = tmp_path / "long.csv"
    csv.write_bytes(b"0\n" * 20_500_000)
    ok = tmp_path / "ok.csv"
    ok.write_text("\n".join(f"{0.001 * i!r},{-0.002 * i!r}" for i in range(1000)) + "\n")
    real = np.loadtxt

    def never(*a, **k):
        raise AssertionError("read although of the wrong length")

    for mod, name in ((np, "load"), (pd, "read_csv")):
        monkeypatch.setattr(mod, name, never)
    monkeypatch.setattr(np, "loadtxt", lambda p, *a, **k: never() if str(p) == str(csv) else real(p, *a, **k))
    with pytest.raises(TwinrotorInputError, match=r"claims shape \(100000000,\); expected \(1000,\)"):
        cli_simulate._load_disturbance_file(str(big), 1000)
    with pytest.raises(TwinrotorInputError, match="expected duration / dt = 1000 rows"):
        cli_simulate._load_disturbance_file(str(csv), 1000)
    assert cli_simulate._load_disturbance_file(str(ok), 1000).shape == (1000, 2)


def test_simulate_seeds_in_chunks_matches_each_seed_run_alone():
    """Mean and sd (ddof 1) of every metric over 10 seeds, run in chunks of 3 (3+3+3+1) through
    the compiled loop, against each seed simulated alone by the CasADi VM and averaged by
    ``statistics`` (NaN left out, booleans as 0/1): agreement to 1e-9 relative (the compiled
    loop's trigonometry differs from the VM's by about 1e-13). One chunk of 10 gives the same
    numbers to 1e-12."""
    from twinrotor.closed_loop import simulate
    from twinrotor.engines.run import simulate_seeds
    from twinrotor.metrics import metric_columns
    from twinrotor.params import Config

    cfg = Config().with_overrides({"disturbance.kind": "random", "sim.duration": 3.0})
    n = 10
    st = simulate_seeds("pid-afc", cfg, n, chunk_size=3)
    one = simulate_seeds("pid-afc", cfg, n, chunk_size=1000)
    runs = [simulate("pid-afc", cfg.with_overrides({"disturbance.seed": s}), log=False).metrics
            for s in range(n)]
    checked = 0
    for c in metric_columns():
        vals = [float(r[c]) for r in runs if r[c] is not None and not math.isnan(float(r[c]))]
        if len(vals) < 2:
            continue
        ref_mean, ref_sd = statistics.fmean(vals), statistics.stdev(vals)
        assert st.mean[c] == pytest.approx(ref_mean, rel=1e-9, abs=1e-12), c
        assert st.sd[c] == pytest.approx(ref_sd, rel=1e-9, abs=1e-12), c
        assert st.mean[c] == pytest.approx(one.mean[c], rel=1e-12, abs=1e-15), c
        assert st.sd[c] == pytest.approx(one.sd[c], rel=1e-12, abs=1e-15), c
        checked += 1
    assert checked >= 20 and st.seeds == n and not st.diverged
    assert len({r["pitch_iae"] for r in runs}) == n  # the seeds do differ: the sd is not trivial
