"""The lanes' instruction set: ``TWINROTOR_ISA`` forces it, a set the CPU lacks is refused in one
line, and a cache shared between settings (or machines) never hands one setting another's build.

References: the CPU's own feature flags (``/proc/cpuinfo``), the CasADi virtual machine's bits
(the exact lanes compute them on every instruction set), the exit status and standard error.
"""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from twinrotor.codegen import lanes

HAVE_CC = any(os.access(os.path.join(d, "cc"), os.X_OK) for d in os.environ.get("PATH", "").split(":"))


def _cli(*args, env=None):
    e = dict(os.environ, **(env or {}))
    return subprocess.run([sys.executable, "-m", "twinrotor", *map(str, args)],
                          capture_output=True, text=True, env=e, timeout=300)


def test_isa_names_and_refusals(monkeypatch):
    """Each forced set gives its lane width (scalar 1, sse2 2, avx2 4, avx512 8); on a CPU whose
    flags lack AVX2 (the flags replaced), avx2 and avx512 are refused naming the missing features
    and what is valid, and native falls back to sse2."""
    if lanes.platform.machine() not in ("x86_64", "AMD64"):
        pytest.fail("the instruction sets are x86-64's; this test is written for x86-64 machines")
    full = frozenset({"avx", "avx2", "avx512f", "avx512dq", "avx512vl", "avx512bw"})
    monkeypatch.setattr(lanes, "_cpu_flags", lambda: full)
    lanes._isa_for.cache_clear()
    for name, width in (("scalar", 1), ("sse2", 2), ("avx2", 4), ("avx512", 8), ("native", 8)):
        monkeypatch.setenv("TWINROTOR_ISA", name)
        assert lanes.isa_flags()[1] == width, name
    monkeypatch.setattr(lanes, "_cpu_flags", lambda: frozenset({"sse2"}))
    lanes._isa_for.cache_clear()
    from twinrotor.errors import TwinrotorInputError

    for name in ("avx2", "avx512"):
        monkeypatch.setenv("TWINROTOR_ISA", name)
        with pytest.raises(TwinrotorInputError, match=r"lacks \(.*avx2.*\); valid here: scalar, sse2, native"):
            lanes.isa_flags()
    monkeypatch.setenv("TWINROTOR_ISA", "native")
    assert lanes.isa_name() == "sse2" and lanes.isa_flags() == ((), 2)
    lanes._isa_for.cache_clear()


def test_native_is_the_widest_set_of_this_cpu():
    """Unset (native): AVX-512 if /proc/cpuinfo lists avx512f/dq/vl/bw, else AVX2 if avx2, else
    SSE2, read here independently of the module."""
    flags = set()
    with open("/proc/cpuinfo") as fh:
        for line in fh:
            if line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
                break
    want = ("avx512" if {"avx512f", "avx512dq", "avx512vl", "avx512bw"} <= flags
            else "avx2" if "avx2" in flags else "sse2")
    assert lanes._isa_for("native", ValueError)[0] == want


def test_bad_isa_on_the_command_line_is_one_line_exit_2():
    """An unknown TWINROTOR_ISA, and (where this CPU lacks AVX-512) avx512: exit 2, one line on
    standard error naming the value and the valid ones, before any run."""
    cases = ["avx1024"] + (["avx512"] if lanes._isa_for("native", ValueError)[0] != "avx512" else [])
    for value in cases:
        proc = _cli("simulate", "--duration", "0.1", env={"TWINROTOR_ISA": value})
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and f"TWINROTOR_ISA={value}" in lines[0].replace("'", "")
        assert "valid" in lines[0] and proc.stdout == ""


@pytest.mark.skipif(not HAVE_CC, reason="needs a C compiler")
def test_one_cache_serves_every_isa_setting(tmp_path):
    """One cache, built under TWINROTOR_ISA=scalar and then used under sse2 and native: each
    setting builds its own entry (the flags are in the key), reports its own lane width, and every
    one computes the VM's bits with the exact lanes."""
    code = ("import os, sys, numpy as np; from twinrotor.codegen.loop import compiled_loop; "
            "from twinrotor.closed_loop import closed_loop; from twinrotor.params import Config; "
            "c = Config().with_overrides({'disturbance.kind': 'random', 'sim.duration': 0.3}); "
            "L = closed_loop('pid-afc-fl', c); r = compiled_loop(L, 'c-exact'); "
            "P = np.array([L.vector(c.with_overrides({'disturbance.seed': s})) for s in range(5)]); "
            "Z = r.run(P, 1); V = np.array([L.run(p)[0].ravel() for p in P]); "
            "assert r.backend == 'c-exact', r.backend; "
            "print(r.lanes, int(np.array_equal(Z, V)))")
    cache = tmp_path / "cache"
    seen = {}
    for isa in ("scalar", "sse2", "native"):
        env = dict(os.environ, TWINROTOR_CACHE=str(cache), TWINROTOR_ISA=isa)
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                              env=env, timeout=600)
        assert proc.returncode == 0, proc.stderr[-2000:]
        width, same = proc.stdout.split()
        seen[isa] = int(width)
        assert same == "1", isa
    assert seen["scalar"] == 1 and seen["sse2"] == 2
    assert seen["native"] == lanes._isa_for("native", ValueError)[2]
    entries = [p for p in cache.iterdir() if p.name.startswith("twinrotor_loop_pid_afc_fl_exact-")]
    assert len(entries) == len(set(seen.values()))
