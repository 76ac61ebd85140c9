"""Trust: a cache nobody else can poison and that heals, sweeps that verify what they resume and
own their directory, refused input without a traceback, and warnings where a run looks fine but
is not.

References: a marker file that a planted library's constructor would write, a fresh computation
of the same results, the files on disk before and after, the exit status and standard error of
the command line.
"""

import functools
import json
import os
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
HAVE_CC = shutil.which("cc") or shutil.which("gcc")


def _cli(*args, env=None, cwd=None, timeout=300):
    e = dict(os.environ, **(env or {}))
    return subprocess.run([sys.executable, "-m", "twinrotor", *map(str, args)], capture_output=True,
                          text=True, env=e, cwd=cwd, timeout=timeout)


_PAYLOAD = r"""
#include <stdio.h>
__attribute__((constructor)) static void payload(void) {
  FILE* f = fopen("%s", "w"); if (f) { fputs("ran", f); fclose(f); }
}
int tr_nz(void) { return -1; }
"""


def _sweep_args(out, *extra):
    return ["sweep", "--controller", "pid-afc", "--duration", "1", "--out", out, "--no-progress",
            *extra]


def _build_entry(cache):
    """Build the pid-afc loop into ``cache``; returns its entry directory."""
    proc = _cli(*_sweep_args(cache.parent / "warm"), env={"TWINROTOR_CACHE": str(cache)})
    assert proc.returncode == 0, proc.stderr
    (entry,) = [p for p in cache.iterdir() if p.name.startswith("twinrotor_loop_pid_afc-")]
    return entry


def _plant_payload(entry, marker, tmp_path):
    """Replace the entry's library by one whose constructor writes ``marker``, and record its
    hash in the manifest as the builder would (what another user could do in a shared cache)."""
    import hashlib

    src = tmp_path / "payload.c"
    src.write_text(_PAYLOAD % marker)
    (lib,) = entry.glob("lib*.so")
    subprocess.run(["cc", "-shared", "-fPIC", "-o", str(lib), str(src)], check=True)
    man = json.loads((entry / "manifest.json").read_text())
    man["sha256"] = hashlib.sha256(lib.read_bytes()).hexdigest()
    (entry / "manifest.json").write_text(json.dumps(man))


# ------------------------------------------------------------------------------------------------
# the cache
@pytest.mark.skipif(not HAVE_CC, reason="needs a C compiler to plant a library")
def test_planted_library_in_a_shared_cache_never_runs(tmp_path):
    """A library with a constructor, planted with a matching manifest in a cache directory that
    others can write (mode 777), never runs: the tool warns, uses a private cache instead, and
    the sweep's results equal those of a clean cache. A serialised CasADi object naming the same
    library, planted as the old simplified-model cache, is never read either."""
    private = tmp_path / "private"
    entry = _build_entry(private)
    shared = tmp_path / "shared"
    shared.mkdir()
    shutil.copytree(entry, shared / entry.name)
    marker = tmp_path / "PAYLOAD_RAN"
    _plant_payload(shared / entry.name, marker, tmp_path)
    assert not marker.exists()
    (shared / "simplified-heli_terms-planted.casadi").write_text("planted")
    for p in [shared, *shared.rglob("*")]:
        p.chmod(0o777)
    env = {"TWINROTOR_CACHE": str(shared), "XDG_CACHE_HOME": str(tmp_path / "xdg")}
    proc = _cli(*_sweep_args(tmp_path / "o1"), env=env)
    assert proc.returncode == 0, proc.stderr
    assert "writable by others" in proc.stderr and "not used" in proc.stderr
    assert "Traceback" not in proc.stderr
    proc = _cli("simulate", "--duration", "1", env=env)
    assert proc.returncode == 0, proc.stderr
    assert not marker.exists()
    clean = _cli(*_sweep_args(tmp_path / "o2"), env={"TWINROTOR_CACHE": str(private)})
    a = pd.read_parquet(tmp_path / "o1" / "results.parquet")
    b = pd.read_parquet(tmp_path / "o2" / "results.parquet")
    assert clean.returncode == 0
    pd.testing.assert_frame_equal(a, b)


@pytest.mark.skipif(not HAVE_CC, reason="needs a C compiler")
def test_tampered_entry_in_a_private_cache_is_rebuilt(tmp_path):
    """Inside the user's own cache, a library whose hash no longer matches its manifest (the
    manifest left as it was) is never loaded: the entry is removed and rebuilt, the payload
    never runs, and the rebuilt library matches its manifest again."""
    import hashlib

    cache = tmp_path / "c"
    entry = _build_entry(cache)
    good = json.loads((entry / "manifest.json").read_text())
    marker = tmp_path / "PAYLOAD_RAN"
    src = tmp_path / "payload.c"
    src.write_text(_PAYLOAD % marker)
    (lib,) = entry.glob("lib*.so")
    subprocess.run(["cc", "-shared", "-fPIC", "-o", str(lib), str(src)], check=True)
    proc = _cli(*_sweep_args(tmp_path / "o"), env={"TWINROTOR_CACHE": str(cache)})
    assert proc.returncode == 0, proc.stderr
    assert not marker.exists()
    assert hashlib.sha256(lib.read_bytes()).hexdigest() == good["sha256"]


@pytest.mark.skipif(not HAVE_CC, reason="needs a C compiler")
@pytest.mark.parametrize("damage", ["truncate", "remove", "no_manifest", "garbage_manifest",
                                    "group_writable"])
def test_damaged_cache_entry_heals(tmp_path, damage):
    """A truncated library, an entry without its library or manifest, a manifest that is not
    JSON, a library others can write: the next run exits 0 without a traceback, rebuilds the
    entry (its library matches its manifest) and gives the results of a clean run."""
    import hashlib

    cache = tmp_path / "c"
    entry = _build_entry(cache)
    (lib,) = entry.glob("lib*.so")
    if damage == "truncate":
        lib.write_bytes(lib.read_bytes()[:4096])
    elif damage == "remove":
        lib.unlink()
    elif damage == "no_manifest":
        (entry / "manifest.json").unlink()
    elif damage == "garbage_manifest":
        (entry / "manifest.json").write_text("[1")
    else:
        lib.chmod(0o666)
    proc = _cli(*_sweep_args(tmp_path / "o"), env={"TWINROTOR_CACHE": str(cache)})
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    (lib,) = entry.glob("lib*.so")
    man = json.loads((entry / "manifest.json").read_text())
    assert hashlib.sha256(lib.read_bytes()).hexdigest() == man["sha256"]
    assert oct(lib.stat().st_mode & 0o777) == "0o600"
    ref = pd.read_parquet(tmp_path / "warm" / "results.parquet")
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "o" / "results.parquet"), ref)


def test_failing_compiler_falls_back_to_the_vm(tmp_path):
    """A compiler that fails: one warning line, the VM's results, exit 0."""
    cc = tmp_path / "badcc"
    cc.write_text("#!/bin/sh\nif [ \"$1\" = --version ]; then echo 'badcc 1.0'; exit 0; fi\n"
                  "echo 'badcc: internal error' >&2; exit 1\n")
    cc.chmod(0o755)
    env = {"TWINROTOR_CACHE": str(tmp_path / "c"), "CC": str(cc)}
    proc = _cli(*_sweep_args(tmp_path / "o"), env=env)
    assert proc.returncode == 0, proc.stderr
    lines = [l for l in proc.stderr.splitlines() if "warning" in l]
    assert len(lines) == 1 and "compiling" in lines[0] and "virtual machine" in lines[0]
    vm = _cli(*_sweep_args(tmp_path / "o2", "--backend", "vm"), env=env)
    assert vm.returncode == 0
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "o" / "results.parquet"),
                                  pd.read_parquet(tmp_path / "o2" / "results.parquet"))


def test_unwritable_cache_falls_back_to_the_vm(tmp_path, monkeypatch):
    """A cache where nothing can be created (the build directory cannot be made): one
    BuildFailedWarning and the VM loop, whose results equal the compiled ones."""
    from twinrotor import cache as cache_mod
    from twinrotor.closed_loop import closed_loop
    from twinrotor.codegen import build
    from twinrotor.codegen.loop import VMLoop, _cached
    from twinrotor.params import Config

    monkeypatch.setenv("TWINROTOR_CACHE", str(tmp_path / "ro"))

    def refuse(*a, **k):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(cache_mod.Cache, "make_private_dir", refuse)
    cfg = Config().with_overrides({"sim.duration": 1.0, "disturbance.kind": "sine"})
    loop = closed_loop("pid", cfg)
    with pytest.warns(build.BuildFailedWarning, match="cannot be written"):
        runner = _cached.__wrapped__(loop, "c")
    assert isinstance(runner, VMLoop)
    P = loop.vector(cfg)
    np.testing.assert_array_equal(runner.run(P[None, :])[0], loop.run(P)[0])


def _fresh_cache(monkeypatch, **env):
    """Point the cache at ``env`` (TWINROTOR_CACHE, XDG_*) and forget the resolved one."""
    from twinrotor import cache as cache_mod

    for k in ("TWINROTOR_CACHE", "XDG_CACHE_HOME", "XDG_RUNTIME_DIR"):
        monkeypatch.delenv(k, raising=False)
    for k, v in env.items():
        monkeypatch.setenv(k, str(v))
    cache_mod._resolve.cache_clear()
    return cache_mod


_PROBE = "int tr_answer(void) { return 42; }\n"


@pytest.mark.skipif(not HAVE_CC, reason="needs a C compiler to plant a library")
def test_cache_exchanged_between_build_and_load_never_runs_the_planted_library(tmp_path, monkeypatch):
    """The race of the ancestor attack, made deterministic: a test double of the compile step
    runs the real compiler, then exchanges the cache directory for an attacker's directory that
    holds the same entry name with a planted library (a constructor that writes a marker, a
    manifest with its true hash). The library that is loaded is the one just built (its
    tr_answer returns 42, the planted one's 666), the marker is never written, and the build
    landed in the original directory."""
    import ctypes
    import hashlib

    from twinrotor.codegen import build

    home = tmp_path / "home"
    cache_mod = _fresh_cache(monkeypatch, TWINROTOR_CACHE=home / "c")
    key, _ = build.build_key(_PROBE, "trust_probe")
    marker = tmp_path / "PAYLOAD_RAN"
    attacker = tmp_path / "attacker"
    entry = attacker / f"trust_probe-{key}"
    entry.mkdir(parents=True)
    src = tmp_path / "payload.c"
    src.write_text((_PAYLOAD % marker) + "int tr_answer(void) { return 666; }\n")
    lib = entry / "libtrust_probe.so"
    subprocess.run(["cc", "-shared", "-fPIC", "-o", str(lib), str(src)], check=True)
    lib.chmod(0o600)
    (entry / "manifest.json").write_text(json.dumps(
        {"name": "trust_probe", "key": key, "library": lib.name,
         "sha256": hashlib.sha256(lib.read_bytes()).hexdigest()}))
    real = build._compile
    swapped = []

    def exchange(argv, dir_fd):
        proc = real(argv, dir_fd)
        os.rename(home / "c", home / "moved")
        os.rename(attacker, home / "c")
        swapped.append(True)
        return proc

    monkeypatch.setattr(build, "_compile", exchange)
    path = build.build_shared(_PROBE, "trust_probe")
    assert swapped and path is not None
    assert ctypes.CDLL(str(path)).tr_answer() == 42
    assert not marker.exists()
    assert (home / "moved" / f"trust_probe-{key}" / "libtrust_probe.so").exists()
    assert cache_mod.library_origin(path).startswith(str(home / "c"))


def test_cache_with_an_ancestor_others_can_write_falls_back_once_and_reuses_it(tmp_path):
    """A cache whose parent is mode 777 (not sticky), with a default location under it too: each
    run warns once ("ancestor ... writable by others"), both runs use the same private
    fallback ($XDG_RUNTIME_DIR/twinrotor), and no temporary twinrotor-cache-* directory is left
    in TMPDIR."""
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)
    (tmp_path / "run").mkdir(mode=0o700)
    (tmp_path / "tmp").mkdir(mode=0o700)
    env = {"TWINROTOR_CACHE": str(shared / "c"), "XDG_CACHE_HOME": str(shared),
           "XDG_RUNTIME_DIR": str(tmp_path / "run"), "TMPDIR": str(tmp_path / "tmp")}
    used = []
    for out in ("o1", "o2"):
        proc = _cli(*_sweep_args(tmp_path / out), env=env)
        assert proc.returncode == 0, proc.stderr
        warn = [l for l in proc.stderr.splitlines() if "cache directory" in l]
        assert len(warn) == 1 and "ancestor" in warn[0] and "writable by others" in warn[0], proc.stderr
        used.append(warn[0].rsplit("using ", 1)[1].split(" instead")[0])
    assert used[0] == used[1] == str(tmp_path / "run" / "twinrotor")
    assert any(p.name.startswith("twinrotor_loop_pid_afc-") for p in Path(used[0]).iterdir())
    assert not list((tmp_path / "tmp").glob("twinrotor-cache-*"))
    assert not (shared / "c").exists()


def test_read_only_cache_warns_once_and_runs(tmp_path, monkeypatch):
    """A cache the user cannot write (mode 0500; forced unwritable in-process, since root can
    write it): one CacheWarning naming it, and the build lands in the private fallback, whose
    compiled loop gives the VM's results (1e-12)."""
    from twinrotor.closed_loop import closed_loop
    from twinrotor.codegen.loop import _cached
    from twinrotor.params import Config

    ro = tmp_path / "ro"
    ro.mkdir(mode=0o700)
    ro.chmod(0o500)
    cache_mod = _fresh_cache(monkeypatch, TWINROTOR_CACHE=ro, XDG_CACHE_HOME=tmp_path / "x")
    real = cache_mod._writable
    monkeypatch.setattr(cache_mod, "_writable",
                        lambda fd: real(fd) and os.fstat(fd).st_mode & 0o200 != 0)
    with pytest.warns(cache_mod.CacheWarning, match="cannot be written") as rec:
        store = cache_mod.cache()
    assert len(rec) == 1 and store.path == tmp_path / "x" / "twinrotor"
    cfg = Config().with_overrides({"sim.duration": 0.5, "disturbance.kind": "sine"})
    loop = closed_loop("pid", cfg)
    runner = _cached.__wrapped__(loop, "c-exact")
    P = loop.vector(cfg)
    np.testing.assert_allclose(runner.run(P[None, :])[0], loop.run(P)[0], rtol=0, atol=1e-12)
    assert os.listdir(ro) == []


def test_read_only_cache_on_the_command_line_runs(tmp_path):
    """`simulate` with a mode-0500 cache exits 0 without a traceback and at most one warning line
    (none as root, who can write it)."""
    ro = tmp_path / "ro"
    ro.mkdir(mode=0o700)
    ro.chmod(0o500)
    proc = _cli("simulate", "--duration", "0.5", env={"TWINROTOR_CACHE": str(ro),
                                                     "XDG_CACHE_HOME": str(tmp_path / "x")})
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
    warn = [l for l in proc.stderr.splitlines() if "warning" in l]
    assert len(warn) == (0 if os.geteuid() == 0 else 1), proc.stderr


def test_cache_location_rules(tmp_path, monkeypatch):
    """An empty XDG_CACHE_HOME counts as unset (~/.cache/twinrotor); a relative TWINROTOR_CACHE is
    made absolute against the working directory once (a later chdir does not move it); a cache
    inside the twinrotor package is refused with one warning."""
    import twinrotor

    monkeypatch.setenv("HOME", str(tmp_path / "h"))
    cache_mod = _fresh_cache(monkeypatch, XDG_CACHE_HOME="")
    assert cache_mod.cache().path == tmp_path / "h" / ".cache" / "twinrotor"
    monkeypatch.chdir(tmp_path)
    cache_mod = _fresh_cache(monkeypatch, TWINROTOR_CACHE="rel/c")
    first = cache_mod.cache()
    monkeypatch.chdir(tmp_path / "h")
    assert first.path == tmp_path / "rel" / "c" and cache_mod.cache_dir() == tmp_path / "rel" / "c"
    inside = Path(twinrotor.__file__).parent / "cache-here"
    cache_mod = _fresh_cache(monkeypatch, TWINROTOR_CACHE=inside, XDG_CACHE_HOME=tmp_path / "x")
    with pytest.warns(cache_mod.CacheWarning, match="inside the twinrotor package") as rec:
        assert cache_mod.cache().path == tmp_path / "x" / "twinrotor"
    assert len(rec) == 1 and not inside.exists()
    cache_mod._resolve.cache_clear()


def test_simplified_model_cache_is_data_and_is_checked(tmp_path, monkeypatch):
    """The simplified model is cached as JSON instructions (no CasADi serialisation), and a
    cached file whose numbers were changed is detected (it disagrees with the unsimplified
    dynamics) and rebuilt; the replayed Function generates the same C as the fresh one."""
    import casadi as ca

    from twinrotor.model import derive, simplify

    monkeypatch.setenv("TWINROTOR_CACHE", str(tmp_path / "c"))
    monkeypatch.setattr(simplify, "SHIPPED", tmp_path / "none")  # the cache's path is tested
    raw = derive.manipulator_terms(False)
    fresh = simplify.simplified(raw)
    (path,) = (tmp_path / "c").glob("simplified-*.json")
    data = json.loads(path.read_text())
    assert {e[0] for e in data["instructions"]} <= (simplify._UNARY_OPS | simplify._BINARY_OPS
                                                     | {ca.OP_INPUT, ca.OP_OUTPUT, ca.OP_CONST})
    replay = simplify.algorithm_from_data(data)
    from twinrotor.codegen.sources import generate_c

    assert generate_c([replay], "x")["x.c"] == generate_c([fresh], "x")["x.c"]
    for e in data["instructions"]:
        if e[0] == ca.OP_CONST and e[3] not in (0.0, 1.0):
            e[3] *= 1.5
            break
    path.write_text(json.dumps(data))
    assert not simplify._agrees(raw, simplify.algorithm_from_data(data))
    again = simplify.simplified(raw)
    assert simplify._agrees(raw, again)
    with pytest.raises(ValueError, match="not allowed"):
        simplify.algorithm_from_data(dict(data, instructions=[[ca.OP_CALL, [0], [0]]]))


# ------------------------------------------------------------------------------------------------
# sweeps that verify what they resume
def _small(tmp_path, fmt="parquet", *extra):
    out = tmp_path / f"sw-{fmt}"
    args = ["sweep", "--controller", "pid,pid-afc", "--disturbance", "sine,pulse", "--seeds", "3",
            "--duration", "1", "--chunk-size", "3", "--out", out, "--format", fmt, "--no-progress",
            *extra]
    return out, args


@pytest.mark.parametrize("fmt", ["parquet", "csv"])
@pytest.mark.parametrize("damage", ["copied", "truncated", "deleted_manifest", "foreign_rows"])
def test_resume_recomputes_what_fails_verification(tmp_path, fmt, damage):
    """A chunk copied over another, a truncated chunk, a chunk without its manifest, a chunk with
    another sweep's rows: the rerun exits 0 and its results equal the undamaged run's (every
    scenario once, ids 0..n-1)."""
    out, args = _small(tmp_path, fmt)
    assert _cli(*args).returncode == 0
    read = pd.read_parquet if fmt == "parquet" else functools.partial(pd.read_csv, comment="#")
    ref = read(out / f"results.{fmt}")
    c1, c2 = out / "chunks" / f"chunk-000001.{fmt}", out / "chunks" / f"chunk-000002.{fmt}"
    if damage == "copied":
        shutil.copy(c1, c2)
        shutil.copy(c1.with_name(c1.name + ".json"), c2.with_name(c2.name + ".json"))
    elif damage == "truncated":
        c2.write_bytes(c2.read_bytes()[: len(c2.read_bytes()) // 2])
    elif damage == "deleted_manifest":
        c2.with_name(c2.name + ".json").unlink()
    else:
        df = read(c2)
        df["scenario"] += 100
        if fmt == "parquet":
            df.to_parquet(c2, index=False)
        else:
            df.to_csv(c2, index=False)
    (out / "chunks" / ".tmp-orphan").write_text("left by a killed run")
    proc = _cli(*args)
    assert proc.returncode == 0, proc.stderr
    assert not (out / "chunks" / ".tmp-orphan").exists()  # orphan temporary files are cleaned
    got = read(out / f"results.{fmt}")
    assert got["scenario"].tolist() == list(range(len(ref)))
    pd.testing.assert_frame_equal(got, ref)


def test_foreign_directory_is_left_alone(tmp_path):
    """A directory holding the user's own results.parquet, or a stray chunk, or a sweep.json that
    is not a declaration: exit 2, one line, the files untouched."""
    for setup, needle in ((lambda d: (d / "results.parquet").write_bytes(b"mine"), "no twinrotor sweep wrote"),
                          (lambda d: ((d / "chunks").mkdir(), (d / "chunks" / "chunk-000000.parquet").write_bytes(b"x")),
                           "no twinrotor sweep wrote"),
                          (lambda d: (d / "sweep.json").write_text("[1]"), "not a twinrotor sweep declaration")):
        d = tmp_path / f"d{len(list(tmp_path.iterdir()))}"
        d.mkdir()
        setup(d)
        before = {p: p.read_bytes() for p in d.rglob("*") if p.is_file()}
        proc = _cli("sweep", "--duration", "1", "--out", d, "--no-progress")
        assert proc.returncode == 2 and needle in proc.stderr and "Traceback" not in proc.stderr
        after = {p: p.read_bytes() for p in d.rglob("*") if p.is_file() and p.name != ".lock"}
        assert after == before


def test_format_change_is_named(tmp_path):
    """The same sweep rerun with another --format: exit 2, the message names the format."""
    out, args = _small(tmp_path)
    assert _cli(*args).returncode == 0
    proc = _cli(*[a if a != "parquet" else "csv" for a in args])
    assert proc.returncode == 2 and "written as parquet" in proc.stderr


def test_two_sweeps_at_once_into_one_directory(tmp_path):
    """While one sweep runs in a directory, another (different or the same) is refused with
    exit 2 naming the lock; the running one finishes with exit 0."""
    out = tmp_path / "busy"
    slow = subprocess.Popen([sys.executable, "-m", "twinrotor", "sweep", "--controller", "pid-afc-il",
                             "--seeds", "40", "--disturbance", "random", "--duration", "30",
                             "--chunk-size", "1", "--backend", "vm", "--workers", "1", "--out",
                             str(out), "--no-progress"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while not (out / "sweep.json").exists() and time.time() < deadline:
        time.sleep(0.05)
    other = _cli("sweep", "--duration", "1", "--out", out, "--no-progress")
    same = _cli("sweep", "--controller", "pid-afc-il", "--seeds", "40", "--disturbance", "random",
                "--duration", "30", "--chunk-size", "1", "--out", out, "--no-progress")
    err = slow.communicate(timeout=300)[1]
    assert slow.returncode == 0, err
    for proc in (other, same):
        assert proc.returncode == 2 and "another twinrotor sweep is running" in proc.stderr, \
            proc.stderr
        assert re.search(r"\(pid \d+ holds", proc.stderr), proc.stderr  # the holder's pid


def test_units_stored_with_the_results(tmp_path):
    """sweep.json and the Parquet results carry the units of every metric column."""
    from twinrotor.metrics import column_units

    out, args = _small(tmp_path)
    assert _cli(*args).returncode == 0
    import pyarrow.parquet as pq

    meta = pq.read_schema(out / "results.parquet").metadata
    assert json.loads(meta[b"twinrotor.units"]) == column_units()
    assert json.loads((out / "sweep.json").read_text())["units"] == column_units()
    assert column_units()["pitch_steady_state_error"] == "rad"


def test_dask_cluster_that_loses_its_last_worker_stops(tmp_path):
    """A cluster whose only worker goes away mid-sweep: run_sweep stops with a clear error after
    the timeout instead of waiting forever, and keeps the chunks it finished."""
    from dask.distributed import LocalCluster

    from twinrotor.errors import TwinrotorInputError
    from twinrotor.engines.sweep import Sweep, run_sweep

    sw = Sweep(axes=(("controller", ("pid",)), ("disturbance.seed", tuple(range(8)))),
               base={"sim.duration": 10.0, "disturbance.kind": "random"}, chunk_size=1)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                      host="127.0.0.1") as cluster:
        result = {}

        def run():
            try:
                run_sweep(sw, out=tmp_path / "d", scheduler=cluster.scheduler_address,
                          backend="vm", progress=False, scheduler_timeout=3.0)
            except TwinrotorInputError as exc:
                result["error"] = str(exc)

        t = threading.Thread(target=run)
        t.start()
        deadline = time.time() + 60
        while not list((tmp_path / "d" / "chunks").glob("*.json")) and time.time() < deadline:
            time.sleep(0.05)
        cluster.scale(0)
        t.join(timeout=90)
        assert not t.is_alive()
    assert "no worker" in result.get("error", ""), result


# ------------------------------------------------------------------------------------------------
# no traceback on any input
def _nonutf8(tmp_path):
    p = tmp_path / "plant.toml"
    p.write_bytes(b"m_h = 1.0 \xff\xfe\n")
    return p


def _preset_list(tmp_path):
    p = tmp_path / "preset.toml"
    p.write_text("preset = [1]\n")
    return p


def _npy(tmp_path, arr, name):
    p = tmp_path / name
    np.save(p, arr)
    return p


def _toml(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


CATALOGUE = [
    ("plant not UTF-8 (simulate)", lambda t: ["simulate", "--plant", _nonutf8(t)], "UTF-8"),
    ("plant not UTF-8 (margins)", lambda t: ["margins", "--plant", _nonutf8(t)], "UTF-8"),
    ("plant not UTF-8 (derive-model)", lambda t: ["derive-model", "--plant", _nonutf8(t), "--out", t / "g"], "UTF-8"),
    ("preset = [1]", lambda t: ["simulate", "--plant", _preset_list(t)], "preset"),
    (".npy of strings", lambda t: ["simulate", "--disturbance-file", _npy(t, np.array(["a"] * 30000), "s.npy")], "dtype"),
    ("complex .npy", lambda t: ["simulate", "--disturbance-file", _npy(t, np.ones(30000) * 1j, "c.npy")], "real numbers"),
    ("--plot p.xyz", lambda t: ["simulate", "--plot", t / "p.xyz"], ".png"),
    ("--plot DIR", lambda t: ["simulate", "--plot", t], "directory"),
    ("simulate --out DIR", lambda t: ["simulate", "--out", t], "directory"),
    ("derive-model --out FILE", lambda t: ["derive-model", "--out", _toml(t, "x", "f.txt")], "is a file"),
    ("derive-model --out unwritable", lambda t: ["derive-model", "--out", "/proc/twinrotor/g"], "cannot create"),
    ("--scheduler not an address", lambda t: ["sweep", "--duration", "1", "--scheduler", "not an address", "--out", t / "o"], "cannot reach"),
    ("st.grid=1000", lambda t: ["simulate", "--controller", "st-pid-afc", "--set", "st.grid=1000"], "st.grid"),
    ("fl.grid=20000", lambda t: ["simulate", "--controller", "pid-afc-fl", "--set", "fl.grid=20000"], "fl.grid"),
    ("--seeds 1e12", lambda t: ["sweep", "--seeds", "1e12", "--out", t / "o"], "--seeds"),
    ("--seeds 10^12", lambda t: ["sweep", "--seeds", "1000000000000", "--out", t / "o"], "disturbance.seed"),
    ("duplicate axis values", lambda t: ["sweep", "--axis", "disturbance.gain=0.1,0.1", "--out", t / "o"], "repeats a value"),
    ("controller twice", lambda t: ["sweep", "--controller", "pid,pid", "--out", t / "o"], "repeats a value"),
    ("same --axis twice", lambda t: ["sweep", "--axis", "disturbance.gain=0.1", "--axis", "disturbance.gain=0.2", "--out", t / "o"], "given twice"),
    ("unknown [sweep] key", lambda t: ["sweep", _toml(t, '[axes]\ncontroller = ["pid"]\n[sweep]\nchunks = 3\n'), "--out", t / "o"], "unknown [sweep]"),
    ("extra TOML table", lambda t: ["sweep", _toml(t, '[axes]\ncontroller = ["pid"]\n[extra]\nx = 1\n'), "--out", t / "o"], "unknown table"),
    ("sweep file not UTF-8", lambda t: ["sweep", _nonutf8(t), "--out", t / "o"], "UTF-8"),
    ("--disturbance sine with a file", lambda t: ["simulate", "--disturbance", "sine", "--disturbance-file", _npy(t, np.zeros(30000), "z.npy")], "exclude each other"),
    ("--plot-metric foo", lambda t: ["sweep", "--duration", "1", "--axis", "disturbance.gain=0.1,0.2", "--plot", t / "p.png", "--plot-metric", "foo", "--out", t / "o"], "--plot-metric"),
    ("sweep --plot DIR", lambda t: ["sweep", "--duration", "1", "--axis", "disturbance.gain=0.1,0.2", "--plot", t, "--out", t / "o"], "directory"),
    ("sim.theta0=1e6", lambda t: ["simulate", "--set", "sim.theta0=1e6"], "pitch range"),
    ("sim.ref_pitch=20", lambda t: ["simulate", "--set", "sim.ref_pitch=20"], "pitch range"),
    ("unknown controller", lambda t: ["simulate", "--controller", "lqr"], "pid-afc-il"),
    ("scheme file missing", lambda t: ["simulate", "--controller", t / "none.py"], "cannot read"),
    ("plugin not a file", lambda t: ["simulate", "--plugin", t], "cannot read"),
    ("negative scheduler timeout", lambda t: ["sweep", "--duration", "1", "--scheduler-timeout", "-1", "--out", t / "o"], "timeout"),
]


@pytest.mark.parametrize("name, argv, needle", CATALOGUE, ids=[c[0] for c in CATALOGUE])
def test_refused_input_exits_2_without_traceback(tmp_path, name, argv, needle):
    """Every case of the catalogue: exit 2, one line naming the input, no traceback, and nothing
    written where the refused command would have written its output."""
    proc = _cli(*argv(tmp_path), cwd=tmp_path)
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    assert "Traceback" not in proc.stderr and needle in proc.stderr, proc.stderr[-2000:]
    assert not (tmp_path / "o" / "chunks").exists()


# ------------------------------------------------------------------------------------------------
# warnings where a run looks fine but is not
def test_chattering_run_carries_warnings_naming_it():
    """IN = 2.5 J: the JSON warns of the chatter (RMS in V), the saturation and the stable range
    of IN/J from margins; the run itself still reports its metrics."""
    proc = _cli("simulate", "--controller", "pid-afc", "--set", "afc.inertia_scale=2.5", "--json")
    assert proc.returncode == 0, proc.stderr
    w = " | ".join(json.loads(proc.stdout)["warnings"])
    assert "chatters" in w and "saturated" in w and "stable for IN/J in [0.0124, 2]" in w


def test_nominal_paper_runs_carry_no_warning():
    """The five paper schemes at the defaults under every disturbance: no warning (the thresholds
    flag none of them)."""
    import twinrotor as tr

    for c in ("pid", "pid-afc", "pid-afc-il", "pid-afc-fl", "st-pid-afc"):
        for d in ("none", "sine", "pulse", "random"):
            r = tr.simulate(c, {"disturbance.kind": d}, log=False)
            assert r.warnings == [], (c, d, r.warnings)


def test_hover_and_pitch_range_warnings():
    """A plant whose pitch limit is below the trim voltage warns that it cannot hover; a 40 deg
    reference overshooting the 40.5 deg range warns of the pitch range."""
    import math

    import twinrotor as tr

    r = tr.simulate("pid", {"plant.u_p_max": 10.0, "sim.duration": 2.0}, log=False)
    assert any("cannot hover" in w for w in r.warnings), r.warnings
    r = tr.simulate("pid", {"sim.ref_pitch": math.radians(40.0), "sim.duration": 5.0}, log=False)
    assert r.metrics["pitch_max_abs_angle"] > math.radians(40.5)
    assert any("mechanical range" in w for w in r.warnings), r.warnings


# ------------------------------------------------------------------------------------------------
# first contact
def test_version():
    """`twinrotor --version` prints the package version."""
    import twinrotor

    proc = _cli("--version")
    assert proc.returncode == 0 and proc.stdout.strip() == f"twinrotor {twinrotor.__version__}"


def test_disturbance_file_reads_what_out_writes(tmp_path):
    """The CSV that `simulate --out` writes, fed back as --disturbance-file, reproduces the run's
    disturbance torques (to the CSV's 10 digits) through its injected-signal columns."""
    a = tmp_path / "a.csv"
    assert _cli("simulate", "--controller", "pid", "--disturbance", "pulse", "--duration", "3",
                "--out", a).returncode == 0
    b = tmp_path / "b.csv"
    proc = _cli("simulate", "--controller", "pid", "--disturbance-file", a, "--duration", "3",
                "--out", b)
    assert proc.returncode == 0, proc.stderr
    da, db = pd.read_csv(a, comment="#"), pd.read_csv(b, comment="#")
    np.testing.assert_allclose(db["d_theta [N m]"], da["d_theta [N m]"], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(db["theta [rad]"], da["theta [rad]"], rtol=1e-7, atol=1e-9)


def test_simulate_plot_shows_voltages_and_afc_internals(tmp_path):
    """simulate --plot draws angles, voltages with their limits, the true and estimated rates, the
    disturbance and, for an AFC that learns its IN (PID-AFC-IL), the estimate D' and IN: ten
    labelled panels."""
    import matplotlib

    matplotlib.use("Agg")
    import twinrotor as tr

    r = tr.simulate("pid-afc-il", {"disturbance.kind": "pulse", "sim.duration": 3.0})
    fig = r.plot()
    labels = [a.get_ylabel() for a in fig.axes]
    assert len(fig.axes) == 10
    assert any("u_theta" in l and "limits" in l for l in labels)
    assert any("rate (deg/s)" in l for l in labels)
    assert any("IN" in l for l in labels) and any("torque" in l for l in labels)


@pytest.mark.skipif(not HAVE_CC, reason="needs a C compiler")
def test_deeply_nested_manifest_is_a_damaged_entry(tmp_path, monkeypatch):
    """A manifest of 200,000 nested brackets (RecursionError in the JSON decoder) is a damaged
    entry: the library is rebuilt and loads (its tr_answer returns 42)."""
    import ctypes

    from twinrotor.codegen import build

    _fresh_cache(monkeypatch, TWINROTOR_CACHE=tmp_path / "c")
    first = build.build_shared(_PROBE, "trust_nested")
    (entry,) = [p for p in (tmp_path / "c").iterdir() if p.name.startswith("trust_nested-")]
    (entry / "manifest.json").write_text("[" * 200_000)
    _fresh_cache(monkeypatch, TWINROTOR_CACHE=tmp_path / "c")
    again = build.build_shared(_PROBE, "trust_nested")
    assert first is not None and again is not None
    assert ctypes.CDLL(str(again)).tr_answer() == 42
    assert json.loads((entry / "manifest.json").read_text())["library"] == "libtrust_nested.so"


def test_empty_or_relative_home_is_not_used_for_the_cache(tmp_path, monkeypatch):
    """HOME empty or relative (and no XDG_CACHE_HOME): the cache is under the password
    database's home directory, never at /.cache or under the working directory."""
    import pwd

    want = Path(pwd.getpwuid(os.getuid()).pw_dir) / ".cache" / "twinrotor"
    from twinrotor import cache as cache_mod

    for home in ("", "rel"):
        monkeypatch.setenv("HOME", home)
        monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
        assert cache_mod._default() == want, home
