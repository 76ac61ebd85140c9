"""Compiled closed loop, sweeps, resumption, Dask and the benchmark's Python loop."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

from twinrotor.engines.bench import numpy_loop, python_loop
from twinrotor.closed_loop import closed_loop, simulate
from twinrotor.codegen import build
from twinrotor.codegen.loop import VMLoop, compiled_loop
from twinrotor.errors import TwinrotorInputError
from twinrotor.paper import SCHEMES
from twinrotor.params import Config
from twinrotor.engines.sweep import Sweep, run_sweep

HAVE_CC = build.compiler() is not None


def _P(scheme, kind, seeds, duration=3.0):
    base = Config().with_overrides({"disturbance.kind": kind, "sim.duration": duration})
    loop = closed_loop(scheme, base)
    return loop, np.array([loop.vector(base.with_overrides({"disturbance.seed": s})) for s in seeds])


@pytest.mark.skipif(not HAVE_CC, reason="no C compiler")
@pytest.mark.parametrize("scheme", SCHEMES)
def test_compiled_equals_vm(scheme):
    """The compiled loop (2 threads) and the CasADi VM give the same final states to 1e-12, for every controller and disturbance."""
    for kind in ("sine", "pulse", "random"):
        loop, P = _P(scheme, kind, range(3))
        Z = compiled_loop(loop).run(P, 2)
        for row, z in zip(P, Z):
            ref, _ = loop.run(row)
            np.testing.assert_allclose(z, ref, rtol=1e-12, atol=1e-12)


def test_no_compiler_falls_back_to_vm(monkeypatch):
    """Without a C compiler: a clear warning, and the VM gives the results."""
    monkeypatch.setattr(build, "compiler", lambda: None)
    with pytest.warns(build.NoCompilerWarning, match="no C compiler"):
        assert build.build_shared("int x;", "nothing") is None
    loop, P = _P("pid", "pulse", [0], duration=1.0)
    Z = VMLoop(loop).run(P)
    assert np.allclose(Z[0], loop.run(P[0])[0])


def test_python_loop_equals_compiled_loop():
    """The benchmark's plain-Python and numpy PID-AFC-IL loops agree with the symbolic loop (1e-10)."""
    cfg = Config().with_overrides({"disturbance.kind": "random", "sim.duration": 2.0,
                                   "disturbance.seed": 4})
    loop = closed_loop("pid-afc-il", cfg)
    z, _ = loop.run(loop.vector(cfg))
    np.testing.assert_allclose(python_loop(cfg), z[:4], rtol=0, atol=1e-10)
    np.testing.assert_allclose(numpy_loop(cfg), z[:4], rtol=0, atol=1e-10)


def _small_sweep(**kw):
    return Sweep(axes=(("controller", ("pid", "pid-afc-il", "st-pid-afc")),
                       ("disturbance.kind", ("sine", "random")),
                       ("disturbance.gain", (0.05, 0.2))),
                 base=("sim.duration=2",), draws=2, spread=(("m_h", 0.1),), chunk_size=5, **kw)


def test_sweep_rows_equal_simulate():
    """Every row of a sweep equals `simulate` of that scenario (VM path, independent of the compiled batch) to 1e-9."""
    sw = _small_sweep()
    df = run_sweep(sw, progress=False)
    assert len(df) == sw.n_scenarios == 24
    for i in (0, 7, 13, 23):
        controller, overrides, row = sw.scenario(i)
        m = simulate(controller, sw.base_config().with_overrides(overrides), log=False).metrics
        r = df.iloc[i]
        assert r["controller"] == controller and r["scenario"] == i
        for axis in ("pitch", "yaw"):
            for key in ("settling_time", "overshoot", "peak_time", "jerk_rms", "iae"):
                assert r[f"{axis}_{key}"] == pytest.approx(m[f"{axis}_{key}"], rel=1e-9, abs=1e-12)


def test_sweep_writes_resumes_and_refuses_another(tmp_path):
    """Chunks are written atomically; a rerun reuses them (files untouched); another sweep in the same directory is refused and the files kept."""
    sw = _small_sweep()
    out = tmp_path / "sw"
    df1 = run_sweep(sw, out=out, progress=False)
    chunks = sorted((out / "chunks").glob("chunk-*.parquet"))
    assert len(chunks) == sw.n_chunks and not list((out / "chunks").glob(".tmp*"))
    assert len(list((out / "chunks").glob("chunk-*.parquet.json"))) == sw.n_chunks
    mtimes = {p: p.stat().st_mtime_ns for p in chunks}
    victim = chunks[2]
    victim.unlink()
    df2 = run_sweep(sw, out=out, progress=False)
    for p in chunks:
        if p != victim:
            assert p.stat().st_mtime_ns == mtimes[p]
    pd.testing.assert_frame_equal(df1, df2)
    assert pd.read_parquet(out / "results.parquet").equals(df2)
    other = Sweep(axes=(("controller", ("pid",)),), base=("sim.duration=2",))
    with pytest.raises(TwinrotorInputError, match="different sweep"):
        run_sweep(other, out=out, progress=False)
    assert all(p.exists() for p in chunks)


@pytest.mark.skipif(not HAVE_CC, reason="no C compiler")
def test_killed_sweep_resumes(tmp_path):
    """A sweep killed mid-run keeps its finished chunks; the rerun computes only the rest and equals an uninterrupted run.

    The killed run uses the VM backend (slower chunks, so the kill lands mid-sweep); the
    uninterrupted reference uses the compiled loop (equal to 1e-12, see test_compiled_equals_vm).
    """
    out = tmp_path / "killed"
    args = [sys.executable, "-m", "twinrotor", "sweep", "--controller", "pid-afc-il",
            "--seeds", "40", "--disturbance", "random", "--chunk-size", "2", "--duration", "30",
            "--workers", "1", "--backend", "vm", "--out", str(out), "--no-progress"]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while time.time() < deadline:
        done = list((out / "chunks").glob("chunk-*.parquet.json")) if (out / "chunks").exists() else []
        if len(done) >= 3:
            break
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    before = {p.name: p.stat().st_mtime_ns for p in (out / "chunks").glob("chunk-*.parquet")
              if p.with_name(p.name + ".json").exists()}  # finished: the manifest vouches
    assert 3 <= len(before) < 20
    rerun = subprocess.run(args, capture_output=True, text=True)
    assert rerun.returncode == 0, rerun.stderr
    after = {p.name: p.stat().st_mtime_ns for p in (out / "chunks").glob("chunk-*.parquet")}
    assert len(after) == 20 and all(after[n] == t for n, t in before.items())
    resumed = pd.read_parquet(out / "results.parquet")
    sw = Sweep(axes=(("controller", ("pid-afc-il",)), ("disturbance.kind", ("random",)),
                     ("disturbance.seed", tuple(range(40)))), base=("sim.duration=30.0",),
                     chunk_size=2)
    fresh = run_sweep(sw, progress=False)
    cols = [c for c in fresh.columns if c != "disturbance.seed"]
    pd.testing.assert_frame_equal(resumed[cols], fresh[cols])


def test_dask_cluster_equals_local(tmp_path):
    """The same sweep on a local Dask cluster of two worker processes gives the same table as the local run."""
    from dask.distributed import LocalCluster

    sw = _small_sweep()
    local = run_sweep(sw, progress=False)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None, host="127.0.0.1") as cluster:
        remote = run_sweep(sw, out=tmp_path / "dask", scheduler=cluster.scheduler_address,
                           progress=False)
    pd.testing.assert_frame_equal(local, remote)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "twinrotor", *args], capture_output=True, text=True)


@pytest.mark.parametrize("args, needle", [
    (["--controller", "pid,lqr"], "lqr"),
    (["--axis", "afc.bogus=1,2"], "afc.bogus"),
    (["--axis", "disturbance.gain="], "expected KEY=V1"),
    (["--axis", "disturbance.kind=sine,gust"], "gust"),
    (["--seeds", "x"], "--seeds"),
    (["--draws", "3"], "spread"),
    (["--spread", "mass=0.1", "--draws", "2"], "mass"),
    (["--out", "/proc/no/such/dir"], "cannot create"),
    (["--format", "xlsx"], "format"),
    (["--disturbance", "array"], "cannot be swept"),
])
def test_sweep_bad_input_exits_2(args, needle, tmp_path):
    """Refused sweep input: exit 2, the bad value named, no traceback."""
    if "--out" not in args:
        args = [*args, "--out", str(tmp_path / "o")]
    proc = _cli("sweep", "--duration", "1", *args)
    assert proc.returncode == 2, proc.stderr
    assert needle in proc.stderr and "Traceback" not in proc.stderr


def test_sweep_mismatch_exits_2_and_keeps_results(tmp_path):
    """A different sweep into an existing result directory: exit 2, the earlier results intact."""
    out = str(tmp_path / "o")
    assert _cli("sweep", "--duration", "1", "--seeds", "2", "--out", out).returncode == 0
    before = sorted(os.listdir(tmp_path / "o" / "chunks"))
    proc = _cli("sweep", "--duration", "1", "--seeds", "3", "--out", out)
    assert proc.returncode == 2 and "different sweep" in proc.stderr
    assert sorted(os.listdir(tmp_path / "o" / "chunks")) == before


def test_sweep_toml_and_plot(tmp_path):
    """A TOML-declared sweep runs from the CLI and --plot draws a PNG."""
    decl = tmp_path / "s.toml"
    decl.write_text('[axes]\ncontroller = ["pid", "pid-afc"]\n"disturbance.kind" = ["pulse"]\n'
                    '"disturbance.gain" = [0.05, 0.1]\n[base]\n"sim.duration" = 2.0\n'
                    '[sweep]\nchunk_size = 2\n')
    png = tmp_path / "p.png"
    proc = _cli("sweep", str(decl), "--out", str(tmp_path / "o"), "--plot", str(png),
                "--format", "csv")
    assert proc.returncode == 0, proc.stderr
    assert png.read_bytes()[:4] == b"\x89PNG"
    df = pd.read_csv(tmp_path / "o" / "results.csv", comment="#")
    assert len(df) == 4 and set(df["controller"]) == {"pid", "pid-afc"}


@pytest.mark.parametrize("args, needle", [
    (["--scenarios", "0"], "--scenarios = 0"),
    (["--scenarios", "16", "--duration", "nan"], "--duration = nan"),
    (["--workers", "0", "--scenarios", "16", "--duration", "0.5"], "--workers = 0"),
    (["--quick", "--scenarios", "5"], "--quick sets its own size"),
    (["--controller", "pid", "--controller", "pid"], "--controller pid is given twice"),
    (["--controller", "pid", "--controller", "BAD", "--scenarios", "16", "--duration", "0.5"],
     "branches on a symbolic value"),
])
def test_bench_refuses_before_measuring(tmp_path, args, needle):
    """`bench` checks every scheme (its step traced) and every size before it measures the
    first: a bad value, or a scheme file whose step branches on a symbol given after a good
    scheme, exits 2 naming it, with nothing measured (no figure printed)."""
    bad = tmp_path / "bad.py"
    bad.write_text("import twinrotor as tr\n\n"
                   "class Bad(tr.Scheme):\n"
                   "    name = 'bad-step'\n"
                   "    description = 'its step branches on a symbol'\n\n"
                   "    def step(self, ctx):\n"
                   "        if ctx.e[0] > 0:\n"
                   "            return ctx.e\n"
                   "        return -ctx.e\n\n"
                   "SCHEME = Bad()\n")
    proc = _cli("bench", *[str(bad) if a == "BAD" else a for a in args])
    assert proc.returncode == 2 and needle in proc.stderr, proc.stderr
    assert proc.stdout == "" and "Traceback" not in proc.stderr


def test_bench_refuses_without_a_c_compiler(tmp_path):
    """With no C compiler on PATH (and no $CC), `bench` exits 2 saying so before it measures
    anything (it would time the CasADi VM under the compiled loop's names)."""
    env = {k: v for k, v in os.environ.items() if k != "CC"}
    env["PATH"] = str(tmp_path)  # nothing there
    proc = subprocess.run([sys.executable, "-m", "twinrotor", "bench", "--controller", "pid",
                           "--scenarios", "16", "--duration", "0.5"], capture_output=True,
                          text=True, env=env, timeout=120)
    assert proc.returncode == 2 and "no C compiler was found" in proc.stderr, proc.stderr
    assert proc.stdout == ""


def test_bench_refuses_when_the_loop_does_not_compile(tmp_path):
    """A C compiler that answers --version but compiles nothing: `bench` exits 2 before it
    measures anything, naming the scheme whose loop did not build, instead of timing the VM's
    fallback under the compiled loop's names (an empty build cache of its own)."""
    cc = tmp_path / "bin" / "cc"
    cc.parent.mkdir()
    cc.write_text('#!/bin/sh\nif [ "$1" = "--version" ]; then echo "fakecc 1.0"; exit 0; fi\n'
                  "exit 1\n")
    cc.chmod(0o755)
    env = {k: v for k, v in os.environ.items() if k != "CC"}
    env.update(PATH=str(cc.parent), TWINROTOR_CACHE=str(tmp_path / "cache"))
    proc = subprocess.run([sys.executable, "-m", "twinrotor", "bench", "--controller", "pid",
                           "--scenarios", "16", "--duration", "0.5"], capture_output=True,
                          text=True, env=env, timeout=300)
    assert proc.returncode == 2 and "the C of pid's loop did not build" in proc.stderr, \
        proc.stderr
    assert proc.stdout == ""


def test_bench_keeps_what_it_measured_when_a_later_scheme_fails(monkeypatch, capsys):
    """A scheme that fails during its measurement (here: the second, by a stand-in
    run_benchmark) leaves the first scheme's figures printed, and says how far the run got;
    the error still ends the command."""
    import argparse

    from twinrotor.cli import bench as cli_bench
    from twinrotor.engines import bench as eng

    calls = []

    def fake(c, **kw):
        calls.append(c.name)
        if len(calls) == 2:
            raise RuntimeError("boom")
        return {"controller": c.name, "figure": 1.5}

    monkeypatch.setattr(eng, "run_benchmark", fake)
    args = argparse.Namespace(controller=["pid", "pid-afc"], scenarios=16, duration=0.5,
                              workers=None, quick=False, json=True, peers=False)
    with pytest.raises(RuntimeError, match="boom"):
        cli_bench.run(args)
    out, err = capsys.readouterr()
    assert json.loads(out) == [{"controller": "pid", "figure": 1.5}]
    assert "stopped after 1 of 2 schemes (pid measured)" in err


def test_bench_warns_where_the_timed_runs_misbehave():
    """`format_table` prints the warning line exactly when the timed scenarios diverged or
    show a finding other than an axis that did not settle (`scenario_findings`)."""
    from twinrotor.engines.bench import format_table

    base = {"controller": "x", "duration_s": 1.0, "dt_s": 1e-3, "scenarios": 16, "threads": 2,
            "backend": "c", "isa": "avx512", "lanes": 8, "cpu": "cpu", "ratio_to": "vm",
            "steps_per_second": {"vm": 1.0}, "ratios": {"vm": 1.0}, "c_all_seconds": 0.1,
            "sweep_seconds": 0.11, "sweep_vs_c_all": 0.9, "sweep_equals_c_all": True,
            "operations_per_step": {"total": 1, "arithmetic": 1, "compare_select": 0,
                                    "trig": 0, "table": 0, "lookups": 0},
            "ops_per_second": 1.0}
    quiet = format_table([{**base, "scenario_findings": {"diverged": 0, "with_warnings": 0,
                                                         "kinds": []}}])
    loud = format_table([{**base, "scenario_findings": {"diverged": 2, "with_warnings": 3,
                                                        "kinds": ["saturation"]}}])
    assert "warning:" not in quiet
    assert "of the 16 scenarios timed, 2 diverged and 3 show saturation" in loud


def test_bench_record_checks_its_output_before_the_bench(tmp_path):
    """`scripts/bench_record.py` refuses an --out that is a directory, an existing file
    (unless --force) or under a file, with exit 2 and before the bench runs (no record, no
    bench output); a refusal of the bench itself comes back with its own message and status."""
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "scripts" / "bench_record.py"
    (tmp_path / "afile").write_text("kept")
    for out, needle in ((tmp_path, "is a directory"), (tmp_path / "afile", "--force"),
                        (tmp_path / "afile" / "x.json", "is not a directory")):
        proc = subprocess.run([sys.executable, str(script), "--out", str(out)],
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2 and needle in proc.stderr, proc.stderr
        assert proc.stdout == ""
    assert (tmp_path / "afile").read_text() == "kept"
    proc = subprocess.run([sys.executable, str(script), "--out", str(tmp_path / "r.json"),
                           "--scenarios", "0"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "--scenarios = 0" in proc.stderr
    assert "no record written" in proc.stderr and not (tmp_path / "r.json").exists()


def test_bench_quick_json():
    """`bench --quick --json --peers` prints steps per second and ratios for every variant, the
    all-core ratio to PID-AFC (measured in the same run), and the same loop in numba and JAX
    (typed from the equations), whose final states equal the compiled loop's (generated from the
    symbolic loop) to 1e-9."""
    proc = _cli("bench", "--quick", "--json", "--peers", "--controller", "pid-afc-il")
    assert proc.returncode == 0, proc.stderr
    res = json.loads(proc.stdout)[0]
    assert set(res["steps_per_second"]) == {"python", "numpy", "vm", "c-scalar-1", "c-exact-1",
                                            "c-1", "hand-c-1", "c-all", "c-all-square",
                                            "c-all-square-full", "sweep"}
    assert all(v > 0 for v in res["steps_per_second"].values())
    assert res["per_core_vs_hand_c"] == pytest.approx(
        res["steps_per_second"]["c-1"] / res["steps_per_second"]["hand-c-1"], rel=1e-12)
    assert res["ratio_to"] in res["steps_per_second"]
    assert set(res["ratios"]) == set(res["steps_per_second"])
    # each ratio: the median over the rounds of two neighbouring runs' ratio
    from twinrotor.engines.bench import ROUNDS

    assert len(res["sweep_vs_c_all_rounds"]) == ROUNDS
    assert res["sweep_vs_c_all"] == pytest.approx(np.median(res["sweep_vs_c_all_rounds"]))
    assert res["sweep_equals_c_all"] is True  # the sweep's table: the compiled loop's bits
    pe = res["peers"]
    assert set(pe["steps_per_second"]) == {"c-all", "numba", "jax"} and pe["equal"] is True
    assert all(d <= 1e-9 for d in pe["max_difference"].values())
    assert pe["c_all_over"]["jax"] == pytest.approx(
        pe["steps_per_second"]["c-all"] / pe["steps_per_second"]["jax"], rel=1e-12)
    ops, pk = res["operations_per_step"], res["peak"]
    assert ops["total"] == ops["arithmetic"] + ops["compare_select"] + ops["trig"] + ops["table"]
    assert res["ops_per_second"] == pytest.approx(ops["total"] * res["steps_per_second"]["c-all"])
    assert pk["peak_ops"] == pytest.approx(pk["cores"] * pk["lanes"] * pk["fp_pipes"]
                                           * pk["clock_hz"], rel=1e-12)
    assert res["fraction_of_peak"] == pytest.approx(res["ops_per_second"] / pk["peak_ops"])
    vs = res["vs_reference"]  # PID-AFC's all-core loop, measured alongside
    assert vs["reference"] == "pid-afc" and vs["c_all"] > 0
    assert len(vs["rounds"]) == ROUNDS and vs["ratio"] == pytest.approx(np.median(vs["rounds"]))
    from twinrotor.codegen.lanes import isa_flags, isa_name

    assert res["isa"] == isa_name() and res["lanes"] == isa_flags()[1] and res["cpu"]


@pytest.mark.skipif(not HAVE_CC, reason="no C compiler")
def test_concurrent_builds_share_one_cache(tmp_path):
    """Three processes building the same loop into an empty cache at once all load a complete library (no half builds) and agree exactly."""
    code = ("import numpy as np, sys; from twinrotor.codegen.loop import compiled_loop; "
            "from twinrotor.closed_loop import closed_loop; from twinrotor.params import Config; "
            "c = Config().with_overrides({'disturbance.kind': 'pulse', 'sim.duration': 1.0}); "
            "L = closed_loop('pid-afc', c); z = compiled_loop(L).run(L.vector(c)[None, :], 1); "
            "assert compiled_loop(L).backend == 'c'; print(repr(float(z[0, 0])))")
    env = dict(os.environ, TWINROTOR_CACHE=str(tmp_path / "cache"))
    procs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env=env) for _ in range(3)]
    outs = [p.communicate(timeout=120) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1][-500:] for o in outs]
    assert len({o[0] for o in outs}) == 1
    builds = [p for p in (tmp_path / "cache").iterdir() if p.name.startswith("twinrotor_loop_pid_afc-")]
    assert len(builds) == 1 and (builds[0] / "libtwinrotor_loop_pid_afc.so").exists()
    assert not [p for p in (tmp_path / "cache").iterdir() if p.name.startswith(".build-")]


def test_monte_carlo_draws():
    """Draws are uniform within +/- spread (range and mean within 4 sigma), the draw index is innermost, and every axis combination sees the same draws."""
    sw = Sweep(axes=(("controller", ("pid", "pid-afc")), ("disturbance.gain", (0.05, 0.1))),
               draws=400, spread=(("m_h", 0.1), ("J_p", 0.3)), mc_seed=7)
    rows = [sw.scenario(i)[2] for i in range(sw.n_scenarios)]
    for f, spread in (("m_h", 0.1), ("J_p", 0.3)):
        v = np.array([r[f"perturb.{f}"] for r in rows[:400]])
        assert v.min() >= -spread and v.max() <= spread
        assert abs(v.mean()) < 4 * spread / np.sqrt(3 * 400)  # uniform: sd = spread / sqrt(3)
        assert v.min() < -0.9 * spread and v.max() > 0.9 * spread
        for j in range(1, 4):  # same draws for every combination (common random numbers)
            w = np.array([r[f"perturb.{f}"] for r in rows[400 * j:400 * (j + 1)]])
            np.testing.assert_array_equal(v, w)
    assert [r["draw"] for r in rows[:3]] == [0, 1, 2]
    assert rows[399]["disturbance.gain"] == rows[0]["disturbance.gain"] != rows[400]["disturbance.gain"]
    other = Sweep(axes=sw.axes, draws=400, spread=sw.spread, mc_seed=8)
    assert other.scenario(0)[2]["perturb.m_h"] != rows[0]["perturb.m_h"]


@pytest.mark.parametrize("kw, needle", [
    (dict(axes=(("controller", ("pid",)), ("sim.duration", (0.3, 1.0)), ("sim.dt", (0.001, 0.003)))),
     "whole number"),
    (dict(axes=(("controller", ("pid",)), ("disturbance.kind", ("none", "random")),
                ("disturbance.random_hold", (0.0005, 0.1)))), "random_hold"),
    (dict(axes=(("controller", ("pid",)),), draws=2, spread=(("m_h", 0.1),), mc_seed=-1), "mc_seed"),
    (dict(axes=(("controller", ("pid",)),), draws=2.7, spread=(("m_h", 0.1),)), "draws"),
    (dict(axes=(("controller", ("pid",)),), draws=2, spread=(("m_h", "a"),)), "spread"),
    (dict(axes=(("controller", ("st-pid-afc",)), ("pid.kd_yaw", (0.0, 10.0)))), "pid.kd_yaw"),
])
def test_sweep_refuses_bad_combinations_before_running(kw, needle):
    """Combinations of axis values are validated up front: a bad one is refused before any chunk runs."""
    with pytest.raises(TwinrotorInputError, match=needle):
        Sweep(**kw)


@pytest.mark.parametrize("text, needle", [
    ('[axes]\ncontroller = ["pid"]\n[monte_carlo]\ndraws = "x"\n', "draws"),
    ('[axes]\ncontroller = ["pid"]\n[monte_carlo]\ndraws = 2\nspread = 3\n', "spread"),
    ('axes = 3\n', "axes"),
    ('[axes]\ncontroller = ["pid"]\n[monte_carlo]\ndraws = 2\nspread = { m_h = "a" }\n', "spread"),
    ('[axes]\ncontroller = ["pid"]\n[monte_carlo]\ndraws = 2\nseed = -1\nspread = { m_h = 0.1 }\n', "mc_seed"),
    ('[axes]\ncontroller = ["pid"]\n[sweep]\nchunk_size = "a"\n', "chunk_size"),
])
def test_sweep_toml_type_errors_exit_2(tmp_path, text, needle):
    """Ill-typed sweep declarations: exit 2 with the field named, no traceback."""
    decl = tmp_path / "bad.toml"
    decl.write_text(text)
    proc = _cli("sweep", str(decl), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2, proc.stderr
    assert needle in proc.stderr and "Traceback" not in proc.stderr


# ------------------------------------------------------------------------------------------------
# a sweep at the loop's speed: configurations, parameter rows and metrics of many scenarios at once
_VARIANTS = [{}, {"disturbance.seed": 7}, {"disturbance.seed": 3, "perturb.m_h": 0.08},
             {"plant.J_y": 0.033, "disturbance.kind": "sine"}, {"sim.dt": 0.002},
             {"pid.kp_pitch": 55.0, "afc.inertia_scale": 1.3}, {"sim.ref_pitch": 0.1},
             {"ref.kind_pitch": "square", "metrics.tracking": "full"},
             {"disturbance.gain": 0.2, "perturb.J_p": -0.1, "disturbance.seed": 1}]


@pytest.mark.parametrize("scheme", ["pid-afc", "mpc", "lqr-i", "pid-afc-rls"])
def test_variant_rows_equal_full_vectors(scheme):
    """`Variants.config` is `with_overrides` (equal configurations) and `ClosedLoop.vectors`
    gives every entry of `vector` bit for bit, over seeds, perturbations, nominal-plant fields,
    the step, the scheme's gains and build options (the independent reference: each scenario's
    configuration and vector computed whole)."""
    from twinrotor.params import Variants

    base = Config().with_overrides({"disturbance.kind": "random", "sim.duration": 2.0})
    v = Variants(base)
    for over in _VARIANTS:
        over = {k: x for k, x in over.items() if not k.startswith(("pid.", "afc."))
                or k in {p.key for p in closed_loop(scheme).scheme.params}}
        full = base.with_overrides(over)
        cfg = v.config(over)
        assert cfg == full
        loop = closed_loop(scheme, full)
        row = loop.vectors(v, [(cfg, v.changed(over))])[0]
        np.testing.assert_array_equal(row.view(np.int64), loop.vector(full).view(np.int64))


@pytest.mark.parametrize("scheme", ["mpc", "lqr-i", "pid-afc"])
def test_entries_reads_with_a_shared_design_equal_each_on_its_own(scheme):
    """The keys each parameter entry reads (`ClosedLoop.vectors`' template: the entries share
    the design `per_config` remembers for the base, its reads counted again for each entry)
    equal the keys found evaluating each entry on a copy of the base of its own (an equal but
    distinct configuration, so that no memo is shared)."""
    import dataclasses

    from twinrotor.closed_loop import _nominal
    from twinrotor.params import Variants

    base = Config().with_overrides({"disturbance.kind": "random", "sim.duration": 2.0})
    v = Variants(base)
    loop = closed_loop(scheme, base)
    _, deps, _, _, _, nom_reads = loop._vector_template(v)
    true, nom = base.true_plant(), _nominal(base)
    derived = 0
    for i, (key, get) in enumerate(loop._P_sources):
        if key in loop._P_own:
            assert deps[i] == {key}
            continue
        own = Variants(dataclasses.replace(base))
        assert own.base == base and own.base is not base
        alone = nom_reads | own.evaluate(lambda c, get=get: get(c, true, nom))[1]
        assert deps[i] == alone, key
        derived += 1
    assert derived > (100 if scheme == "mpc" else 5)


@pytest.mark.parametrize("over, needle", [
    ({"sim.dt": 0.0007}, "whole number"), ({"perturb.m_h": -1.5}, "perturb.m_h"),
    ({"pid.kd_yaw": -1.0}, "pid.kd_yaw"), ({"plant.theta_max": 0.1}, "pitch range"),
    ({"disturbance.random_hold": 0.0001}, "random_hold")])
def test_variant_refuses_what_with_overrides_refuses(over, needle):
    """An invalid scenario is refused by `Variants.config` with the message that
    `with_overrides` gives (with a second bad value beside it too: the same one named)."""
    from twinrotor.params import Variants

    base = Config().with_overrides({"disturbance.kind": "random", "sim.duration": 3.0})
    for extra in ({}, {"plant.m_h": -1.0}, {"disturbance.gain": -1.0}):
        both = {**over, **extra}
        with pytest.raises(TwinrotorInputError) as full:
            base.with_overrides(both)
        with pytest.raises(TwinrotorInputError) as inc:
            Variants(base).config(both)
        assert str(inc.value) == str(full.value)
        if not extra:
            assert needle in str(full.value)


def test_metrics_many_equal_metrics_of_each_run():
    """The metrics of a batch of runs (`metrics_many`, the batched finalisation) equal
    `metrics_of` run by run, value for value and type for type, a diverged run and one whose
    integral overflowed (diverged at the end) among them; and `metrics_of` equals the scalar
    arithmetic of the definitions (settling time, peak time, RMS of a window) on its own
    accumulators."""
    import math

    base = Config().with_overrides({"disturbance.kind": "random", "sim.duration": 1.0})
    loop = closed_loop("pid-afc", base)
    P = np.array([loop.vector(base.with_overrides({"disturbance.seed": s})) for s in range(4)])
    Z = compiled_loop(loop).run(P, 2)
    Z[1, loop.z.index("m.divergence.t_div")] = 0.5      # diverged at 0.5 s
    Z[2, loop.z.index("m.error_integrals.ise_psi")] = math.inf   # an overflow
    cols = loop.metrics_many(Z, P)
    for j in range(len(Z)):
        rec = loop.metrics_of(Z[j], P[j])
        assert list(rec) == list(cols)
        for k, v in rec.items():
            w = cols[k][j]
            assert type(v) in (bool, float) and (v == w or (math.isnan(v) and math.isnan(w))), k
    assert cols["diverged"].tolist() == [False, True, True, False]
    assert cols["t_diverged"][2] == pytest.approx(1.0, abs=1e-15)
    rec = loop.metrics_of(Z[0], P[0])
    acc = lambda n: float(Z[0, loop.z.index(f"m.{n}")])
    assert rec["pitch_settling_time"] == (acc("settling.t_out_theta") + 1e-3
                                          if acc("settling.t_out_theta") >= 0 else 0.0)
    assert rec["yaw_jerk_rms"] == math.sqrt(acc("jerk.jerk_ss_psi") / acc("jerk.jerk_n_psi"))
    assert rec["pitch_peak_time"] == acc("peak.t_peak_theta")


def test_sweep_equals_the_compiled_loop_bit_for_bit():
    """A sweep's table (its chunks overlapped with the compiled loop) holds, bit for bit, the
    metrics of the compiled loop run on the scenarios' full vectors, for several schemes and
    axes (controllers, seeds, a plant field, Monte-Carlo draws)."""
    sw = Sweep(axes=(("controller", ("pid-afc", "mpc")), ("disturbance.seed", (0, 1, 2)),
                     ("plant.J_y", (0.032, 0.034))),
               base=("sim.duration=1", "disturbance.kind=random"), draws=2,
               spread=(("m_h", 0.1),), chunk_size=5)
    df = run_sweep(sw, progress=False)
    for i in range(sw.n_scenarios):
        controller, overrides, _ = sw.scenario(i)
        cfg = sw.base_config().with_overrides(overrides)
        loop = closed_loop(controller, cfg)
        P = loop.vector(cfg)
        m = loop.metrics_of(compiled_loop(loop).run(P[None, :], 1)[0], P)
        for k, v in m.items():
            assert df[k].iloc[i] == v or (np.isnan(v) and np.isnan(df[k].iloc[i])), (i, k)


def test_operation_counts_of_a_known_function():
    """The lanes' operation count of an SX Function whose operations are known by hand: x * y +
    sin(x) - fmax(x, y) / 2 has 4 arithmetic operations (a product, a sum, a difference and the
    halving), one select (fmax) and one sin; inputs, outputs, constants and copies count nothing;
    a closed loop's count is its step's."""
    import casadi as ca

    from twinrotor.codegen.lanes import operation_counts

    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    f = ca.Function("f", [x, y], [x * y + ca.sin(x) - ca.fmax(x, y) / 2, x])
    c = operation_counts(f)
    assert (c["arithmetic"], c["compare_select"], c["trig"], c["table"]) == (4, 1, 1, 0)
    assert c["total"] == 6
    from twinrotor.engines.peak import operation_counts as loop_counts

    loop = closed_loop("pid-afc")
    assert loop_counts(loop) == operation_counts(loop.step_without_log)
    # a multirate scheme with a shortcut build: the mean over the samples, typed here from the
    # builds' own counts (the flag at every sample; at the MPC's samples the shortcut build, and
    # the whole step after it where the shortcut's condition failed)
    mpc = closed_loop("mpc")
    runs = {"hold": 950, "shortcut": 40, "whole": 10}
    c = loop_counts(mpc, runs=runs)
    frac, ok = c["sample_fraction"], 40 / 50
    hold, flag = mpc.multirate()
    expected = (operation_counts(hold)["total"] * (1 - frac) + operation_counts(flag)["total"]
                + frac * (operation_counts(mpc.shortcut_path())["total"]
                          + (1 - ok) * operation_counts(mpc.step_without_log)["total"]))
    assert frac == pytest.approx(0.05, abs=1e-12) and c["shortcut_fraction"] == ok
    assert c["total"] == pytest.approx(expected, rel=1e-12)


@pytest.mark.skipif(not HAVE_CC, reason="no C compiler")
def test_peak_kernels_compute_what_they_count():
    """The peak's kernels do the work they are counted for: the clock's chain adds 50 a pass
    (its count of cycles), the vector additions' chains (16 with AVX-512's 32 registers, 12
    with 16 registers) each add c n times (the sum equal to numpy's, summed in the kernel's
    order)."""
    import platform

    from twinrotor.engines.peak import _library

    if platform.machine() != "x86_64":
        pytest.skip("the clock kernel is x86-64 assembly")
    dll = _library()
    assert dll.tr_peak(0, 1234) == 50 * 1234
    from twinrotor.codegen.lanes import isa_flags

    L, n = isa_flags()[1], 1000
    assert dll.tr_peak_chains() == (16 if L == 8 else 12)
    b = 1.0 + 1e-12 * np.arange(1, L + 1)
    s = np.zeros(L)
    for i in range(dll.tr_peak_chains()):
        a = b * (1.0 + 1e-3 * i)
        for _ in range(n):
            a = a + 1e-12
        s = s + a
    t = 0.0
    for v in s:
        t += v
    assert dll.tr_peak(1, n) == t



def test_cluster_bench_script_finds_the_tables_equal():
    """`scripts/cluster_bench.py` (the cluster benchmark) on a small sweep: the same sweep on
    local threads and on a Dask LocalCluster of two worker processes gives the same table, value
    for value (its check, exit 0), and it reports both times and their ratio."""
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "scripts" / "cluster_bench.py"
    proc = subprocess.run([sys.executable, str(script), "--scenarios", "12", "--duration", "0.5",
                           "--chunk-size", "3", "--workers", "2"], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stdout[-1000:] + proc.stderr[-1000:]
    assert "tables equal, value for value: True" in proc.stdout
    assert "cluster / local time:" in proc.stdout


@pytest.mark.parametrize("script, args, needle", [
    ("cluster_bench.py", ["--chunk-size", "0"], "--chunk-size"),
    ("cluster_bench.py", ["--workers", "0"], "--workers"),
    ("cluster_bench.py", ["--duration", "nan"], "--duration"),
    ("cluster_bench.py", ["--controller", "nosuch"], "unknown controller 'nosuch'"),
    ("sweep_profile.py", ["--repeat", "0"], "--repeat"),
    ("sweep_profile.py", ["--scenarios", "50000000", "--repeat", "1"], "exceeds the limit"),
    ("latency.py", ["--repeat", "0"], "--repeat"),
    ("latency.py", ["--controller", "nosuch", "--no-cold"], "unknown controller 'nosuch'"),
    ("lookup_bench.py", ["--scenarios", "100000000"], "exceeds the limit"),
    ("sweep_profile.py", ["--scenarios", "100000000", "--duration", "0.5"], "of memory exceeds"),
    ("cluster_bench.py", ["--scenarios", "100000000", "--duration", "0.5"], "of memory exceeds"),
])
def test_benchmark_scripts_refuse_bad_arguments_with_exit_2(script, args, needle):
    """The benchmark scripts refuse a bad size, a scheme that does not exist and work over the
    limits with exit 2 and one message naming it (no traceback), before anything runs."""
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / script
    proc = subprocess.run([sys.executable, str(path), *args], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2 and needle in proc.stderr, proc.stderr[-800:]
    assert "Traceback" not in proc.stderr


def test_scenarios_enumerate_the_axes_and_draws_in_order():
    """`Sweep.scenarios(lo, hi)` and `scenario(i)` against a table built here by
    itertools.product: per controller, its axes in order (one NaN where a scheme does not
    declare the key, its value not overridden), the draws innermost, each draw's perturbations
    uniform from the generator seeded [mc_seed, draw] in the order of `spread`."""
    import itertools
    import math

    sw = Sweep(axes=(("controller", ("pid", "pid-afc")), ("afc.inertia_scale", (0.5, 1.5)),
                     ("disturbance.gain", (0.05, 0.1, 0.2))),
               draws=3, spread=(("m_h", 0.1), ("J_p", 0.2)), mc_seed=11)
    ref = []
    for c in ("pid", "pid-afc"):
        scales = (0.5, 1.5) if c == "pid-afc" else (math.nan,)
        for s, g, d in itertools.product(scales, (0.05, 0.1, 0.2), range(3)):
            rng = np.random.default_rng([11, d])
            dm, dj = float(rng.uniform(-0.1, 0.1)), float(rng.uniform(-0.2, 0.2))
            over = {"disturbance.gain": g, "perturb.m_h": dm, "perturb.J_p": dj}
            if not math.isnan(s):
                over["afc.inertia_scale"] = s
            ref.append((c, over, {"scenario": len(ref), "controller": c, "afc.inertia_scale": s,
                                  "disturbance.gain": g, "draw": d, "perturb.m_h": dm,
                                  "perturb.J_p": dj}))
    assert sw.n_scenarios == len(ref) == 27
    for lo, hi in ((0, 27), (0, 1), (8, 10), (9, 14), (26, 40), (-3, 2)):
        got = list(sw.scenarios(lo, hi))
        want = ref[max(lo, 0):min(hi, 27)]
        assert len(got) == len(want)
        for (c, o, r), (c2, o2, r2) in zip(got, want):
            assert c == c2 and o == o2 and r.keys() == r2.keys()
            assert all(r[k] == r2[k] or (r[k] != r[k] and r2[k] != r2[k]) for k in r)
    assert sw.scenario(13)[1] == ref[13][1]
    with pytest.raises(IndexError):
        sw.scenario(27)


def test_warnings_on_whole_columns_equal_the_rules_row_by_row():
    """`metric_findings_many` (dense and sparse), `metric_findings` and the sweep's warnings
    column against the rules written out here for one record: chatter RMS > 1 V, saturation >
    5 %, an estimate's residual > 1, unconverged solves > 5 %, pitch beyond theta_max (1 + 1e-9),
    nothing for a diverged run, then each axis that did not settle; on 600 random rows with
    values on both sides of every threshold, NaN, and tables that lack a column."""
    import math

    from twinrotor.engines.sweep import scenario_warnings, warnings_column
    from twinrotor.result import metric_findings, metric_findings_many

    rng = np.random.default_rng(5)
    n = 600
    plant = Config().true_plant()

    def pick(values):
        v = np.array(values, dtype=float)[rng.integers(0, len(values), n)]
        return np.where(rng.random(n) < 0.05, np.nan, v)

    cols = {"diverged": rng.random(n) < 0.1,
            "solver_unconverged_fraction": pick([0.0, 0.05, 0.0500001, 0.3]),
            "pitch_max_abs_angle": pick([0.1, plant.theta_max, plant.theta_max * (1 + 5e-10),
                                         plant.theta_max * (1 + 2e-9), 2.0])}
    for ax in ("pitch", "yaw"):
        cols[f"{ax}_voltage_chatter_rms"] = pick([0.2, 1.0, 1.0000001, 3.0])
        cols[f"{ax}_saturation_fraction"] = pick([0.0, 0.05, 0.06, 0.9])
        cols[f"{ax}_inertia_estimate_residual"] = pick([0.5, 1.0, 1.01, 7.0])
        cols[f"{ax}_settled"] = rng.random(n) < 0.7

    def rules(rec):
        if rec.get("diverged"):
            return [], []
        kinds = []
        for ax in ("pitch", "yaw"):
            if rec.get(f"{ax}_voltage_chatter_rms", 0.0) > 1.0:
                kinds.append("chatter")
            if rec.get(f"{ax}_saturation_fraction", 0.0) > 0.05:
                kinds.append("saturation")
        for ax in ("pitch", "yaw"):
            if rec.get(f"{ax}_inertia_estimate_residual", math.nan) > 1:
                kinds.append("estimate")
        if rec.get("solver_unconverged_fraction", math.nan) > 0.05:
            kinds.append("solver")
        if rec.get("pitch_max_abs_angle", 0.0) > plant.theta_max * (1 + 1e-9):
            kinds.append("pitch range")
        unsettled = [f"{ax} did not settle" for ax in ("pitch", "yaw")
                     if not rec.get(f"{ax}_settled", True)]
        return kinds, list(dict.fromkeys(kinds)) + unsettled

    for drop in ((), ("solver_unconverged_fraction", "yaw_settled", "pitch_inertia_estimate_residual")):
        table = {k: v for k, v in cols.items() if k not in drop}
        records = [{k: v[j].item() for k, v in table.items()} for j in range(n)]
        dense = metric_findings_many(table, [plant.theta_max] * n)
        sparse = metric_findings_many(table, [plant.theta_max] * n, sparse=True)
        column = warnings_column(table, [plant] * n)
        seen = set()
        for j, rec in enumerate(records):
            kinds, warns = rules(rec)
            assert [k for k, _ in dense[j]] == kinds, (j, rec)
            assert sparse.get(j, []) == dense[j]
            assert metric_findings(rec, plant) == dense[j]
            assert scenario_warnings(rec, plant) == warns
            assert column[j] == "; ".join(warns)
            seen.update(kinds)
        assert seen == {"chatter", "saturation", "estimate", "solver", "pitch range"} - (
            {"solver"} if drop else set())
    # None reads as NaN (no finding), text is refused naming the metric, a diverged record
    # has no finding whatever else it holds
    assert metric_findings({"pitch_saturation_fraction": None}, plant) == []
    assert metric_findings_many({"pitch_saturation_fraction": [None, 0.5]}, [1.0, 1.0]) == [
        [], [("saturation", "pitch voltage saturated in 50 % of the samples (above 5 %)")]]
    with pytest.raises(TypeError, match="solver_unconverged_fraction"):
        metric_findings({"solver_unconverged_fraction": "0.3"}, plant)
    with pytest.raises(TypeError, match="yaw_saturation_fraction"):
        metric_findings_many({"yaw_saturation_fraction": [0.1, "x"]}, [1.0, 1.0])
    assert metric_findings({"diverged": True, "pitch_saturation_fraction": "x"}, plant) == []
    # the messages carry the row's value
    j = next(j for j in range(n) if [k for k, _ in dense[j]][:1] == ["chatter"])
    ax = "pitch" if cols["pitch_voltage_chatter_rms"][j] > 1 else "yaw"
    assert f"RMS {cols[f'{ax}_voltage_chatter_rms'][j]:.3g} V" in dense[j][0][1]


def test_seed_statistics_count_each_finding_once_a_seed():
    """`simulate_seeds`' findings of a saturating PID (kp 400) under the random disturbance:
    the number of seeds whose table row has a saturation fraction above 5 % on either axis (the
    rule applied here to the sweep of the same seeds), each seed counted once however many axes
    saturate."""
    from twinrotor.engines.run import simulate_seeds

    cfg = Config().with_overrides({"disturbance.kind": "random", "sim.duration": 1.0,
                                   "pid.kp_pitch": 400.0, "pid.kp_yaw": 300.0})
    stats = simulate_seeds("pid", cfg, 12, chunk_size=5)
    df = run_sweep(Sweep(axes=(("controller", ("pid",)), ("disturbance.seed", range(12))),
                         base=tuple(cfg.overrides().items())), progress=False)
    sat = (df[["pitch_saturation_fraction", "yaw_saturation_fraction"]] > 0.05).any(axis=1)
    both = (df[["pitch_saturation_fraction", "yaw_saturation_fraction"]] > 0.05).all(axis=1)
    assert sat.sum() > 0 and both.sum() > 0
    assert stats.findings.get("saturation", 0) == int(sat.sum())


_MEMO_SCHEME = '''
import weakref

import casadi as ca
import twinrotor as tr

_memo = {}


def design(config):  # remembered per configuration object, as a user might
    hit = _memo.get(id(config))
    if hit is not None and hit[0]() is config:
        return hit[1]
    out = (2.0 * config.value("memo.kp"), 3.0 * config.value("memo.kp"))
    _memo[id(config)] = (weakref.ref(config), out)
    return out


class MemoPD(tr.Scheme):
    name = "memo-pd"
    description = "PD whose gains come from a remembered design"
    params = (tr.Param("memo.kp", 10.0, "V/rad", "design gain", lo=0.0),)
    derived = (tr.Derived("memo.g1", "V/rad", "gain 1", lambda c: design(c)[0]),
               tr.Derived("memo.g2", "V/rad", "gain 2", lambda c: design(c)[1]))

    def step(self, ctx):
        return ca.vertcat(ctx.param("memo.g1") * ctx.e[0] - 5 * ctx.y[2] + 4.0,
                          ctx.param("memo.g2") * ctx.e[1] - 5 * ctx.y[3])


SCHEME = MemoPD()
'''


def test_a_users_memo_per_configuration_keeps_every_entry_of_a_sweep(tmp_path):
    """A user's scheme whose two derived gains (2 kp, 3 kp) share a design remembered per
    configuration object: a sweep's parameter rows (`vectors`, each entry's reads found on the
    base) equal `vector` of each scenario's whole configuration (40 and 60 at kp = 20; the
    second entry must not take the base's 30)."""
    from twinrotor.params import Variants

    path = tmp_path / "memo_scheme.py"
    path.write_text(_MEMO_SCHEME)
    base = Config().with_overrides({"sim.duration": 1.0})
    loop = closed_loop(str(path), base)
    v = Variants(base)
    over = {"memo.kp": 20.0}
    row = loop.vectors(v, [(v.config(over), v.changed(over))])[0]
    want = loop.vector(base.with_overrides(over))
    i1, i2 = loop.P.index("memo.g1"), loop.P.index("memo.g2")
    assert (row[i1], row[i2]) == (want[i1], want[i2]) == (40.0, 60.0)


def test_a_sweep_is_checked_again_when_its_file_changed_before_it_runs(tmp_path):
    """A scheme file edited between making a Sweep and running it (its validate now refusing
    a value on the axis): run_sweep refuses the sweep with the file's message, as a Sweep made
    anew refuses it, and writes nothing."""
    src = '''import casadi as ca, twinrotor as tr
class S(tr.Scheme):
    name = "edit-pd"
    description = "PD"
    params = (tr.Param("ed.kp", 10.0, "V/rad", "gain", lo=0.0),)
    def validate(self, config):
        if config.value("ed.kp") > LIMIT:
            raise tr.TwinrotorInputError(f"ed.kp = {config.value('ed.kp')}: at most {LIMIT}")
    def step(self, ctx):
        return ca.vertcat(ctx.param("ed.kp") * ctx.e[0] - 5 * ctx.y[2] + 4.0,
                          10 * ctx.e[1] - 5 * ctx.y[3])
SCHEME = S()
'''
    path = tmp_path / "edit_scheme.py"
    path.write_text("LIMIT = 100\n" + src)
    sw = Sweep(axes=(("controller", (str(path),)), ("ed.kp", (10.0, 20.0))),
               base=(("sim.duration", 1.0),))
    path.write_text("LIMIT = 15\n" + src)
    with pytest.raises(TwinrotorInputError, match="ed.kp = 20.0: at most 15"):
        run_sweep(sw, out=tmp_path / "o", progress=False)
    assert not (tmp_path / "o").exists()
    with pytest.raises(TwinrotorInputError, match="ed.kp = 20.0: at most 15"):
        Sweep(axes=sw.axes, base=sw.base)
