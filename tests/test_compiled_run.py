"""The public simulate's compiled run against the CasADi virtual machine, and the cached results
that let a warm run skip work: the inertia warning's record and the record naming the run's build."""

import hashlib
import json
import os
import subprocess
import sys

import numpy as np
import pytest

import twinrotor as tr
from twinrotor import diagnostics
from twinrotor.closed_loop import closed_loop
from twinrotor.closed_loop import simulate as vm_simulate
from twinrotor.codegen import run as run_module
from twinrotor.codegen.build import compiler

needs_cc = pytest.mark.skipif(compiler() is None, reason="no C compiler")


@pytest.fixture
def private_cache(tmp_path, monkeypatch):
    """A new, empty cache for the test (records and builds)."""
    monkeypatch.setenv("TWINROTOR_CACHE", str(tmp_path / "cache"))
    run_module._cached.cache_clear()
    diagnostics._INERTIA.clear()
    yield tmp_path / "cache"
    run_module._cached.cache_clear()
    diagnostics._INERTIA.clear()


def _assert_same_run(got, want):
    assert got.names == want.names
    assert got.signals.shape == want.signals.shape and got.signals.shape[1] > 0
    np.testing.assert_allclose(got.signals, want.signals, rtol=1e-12, atol=1e-12)
    assert set(got.metrics) == set(want.metrics)
    for k, v in want.metrics.items():
        if isinstance(v, float):
            np.testing.assert_allclose(got.metrics[k], v, rtol=1e-12, atol=1e-12, err_msg=k)
        else:
            assert got.metrics[k] == v, k


@needs_cc
def test_compiled_run_logs_what_the_vm_logs_on_the_rig(private_cache):
    """Property: the compiled logged run (C of cl_init and the logged step, the log written in
    place) gives the VM's log, metrics and final state; reference: the same loop evaluated by
    the CasADi virtual machine (ClosedLoop.run), 1e-12. PID-AFC-IL on the Quanser rig
    (encoders with noise, rotor lag, stops), random disturbance, 1.5 s, with its internals."""
    cfg = tr.Config.rig("quanser").with_overrides({"disturbance.kind": "random",
                                                   "disturbance.seed": 4, "sim.duration": 1.5})
    loop = closed_loop("pid-afc-il", cfg)
    runner = run_module.compiled_run(loop)
    assert runner is not None and runner.backend == "c"
    got = tr.simulate("pid-afc-il", cfg, check=False)
    want = vm_simulate("pid-afc-il", cfg)
    assert got.internal_names and set(got.internal_names) <= set(got.names)
    _assert_same_run(got, want)
    P = loop.vector(cfg)
    z_c, empty = runner.run(P)
    z_vm, _ = loop.run(P)
    assert empty.shape == (len(loop.log_names), 0)
    np.testing.assert_allclose(z_c, z_vm, rtol=1e-12, atol=1e-12)


@needs_cc
def test_compiled_run_reads_the_external_inputs(private_cache):
    """Property: a user disturbance array and a file reference (the rows of W) reach the compiled
    step as they reach the VM's; reference: the VM's run, 1e-12 (PID-AFC, 1 s)."""
    n = 1000
    t = np.arange(n) * 1e-3
    cfg = tr.Config().with_overrides({"disturbance.kind": "array", "sim.duration": 1.0,
                                      "ref.kind_pitch": "file"})
    d = np.column_stack([0.05 * np.sin(7 * t), 0.02 * np.cos(3 * t)])
    ref = np.column_stack([0.2 * (t > 0.3), np.zeros(n)])
    got = tr.simulate("pid-afc", cfg, disturbance=d, reference=ref, check=False)
    want = vm_simulate("pid-afc", cfg, disturbance=d, reference=ref)
    _assert_same_run(got, want)
    assert np.ptp(got["d_theta"]) > 0 and np.ptp(got["ref_theta"]) > 0


@needs_cc
def test_build_record_is_used_and_a_wrong_one_is_not(private_cache, monkeypatch):
    """Property: a new process finds the run's build from the record of the loop's description
    without generating its C, and a record naming a build that is not in the cache is ignored
    (the build is found from the C again); reference: the VM's run, 1e-12."""
    cfg = tr.Config().with_overrides({"sim.duration": 0.5})
    want = vm_simulate("pid", cfg)
    _assert_same_run(tr.simulate("pid", cfg, check=False), want)  # builds, writes the record
    records = list(private_cache.glob("record-run-library-*.json"))
    assert len(records) == 1

    def no_codegen(loop):
        raise AssertionError("the C was generated although the record names the build")

    run_module._cached.cache_clear()
    with monkeypatch.context() as m:
        m.setattr(run_module, "run_sources", no_codegen)
        _assert_same_run(tr.simulate("pid", cfg, check=False), want)
    rec = json.loads(records[0].read_text())
    rec["value"]["key"] = "0" * 24
    rec["sha256"] = hashlib.sha256(json.dumps(
        rec["value"], sort_keys=True, separators=(",", ":")).encode()).hexdigest()
    records[0].write_text(json.dumps(rec))
    run_module._cached.cache_clear()
    _assert_same_run(tr.simulate("pid", cfg, check=False), want)


def test_inertia_warning_is_recomputed_for_another_configuration(private_cache, monkeypatch):
    """Property: the AFC inertia warning is kept per configuration digest: a configuration
    with another digest is linearised again, the same one is not (in the process, nor through
    the cache's record in a new process), and a record whose value was altered is not
    believed. Reference: the spectral radius of the linearised loop computed here
    (inertia_model, numpy eigenvalues) decides whether there is a warning and is its number."""
    from twinrotor.analysis.afc_stability import inertia_model

    calls = []
    fresh = diagnostics._inertia_warnings

    def counted(scheme, config):
        calls.append(config.digest())
        return fresh(scheme, config)

    monkeypatch.setattr(diagnostics, "_inertia_warnings", counted)

    def radius(cfg):
        im = inertia_model(cfg, cfg.value("sim.theta0"), "pid-afc")
        return float(np.max(np.abs(np.linalg.eigvals(im.matrix(im.IN_config)))))

    unstable = tr.Config().with_overrides({"afc.inertia_scale": 3.0})
    stable = tr.Config()
    w = diagnostics.inertia_warnings("pid-afc", unstable)
    r = radius(unstable)
    assert r >= 1.0 and len(w) == 1 and f"spectral radius {r:.4g}" in w[0]
    assert diagnostics.inertia_warnings("pid-afc", stable) == ()
    assert radius(stable) < 1.0
    assert len(calls) == 2
    assert diagnostics.inertia_warnings("pid-afc", unstable) == w  # in the process
    diagnostics._INERTIA.clear()  # a new process: from the record
    assert diagnostics.inertia_warnings("pid-afc", unstable) == w
    assert len(calls) == 2
    other = unstable.with_overrides({"disturbance.gain": 0.2})  # another digest
    assert other.digest() != unstable.digest()
    assert diagnostics.inertia_warnings("pid-afc", other) == w
    assert len(calls) == 3
    for path in private_cache.glob("record-inertia-warnings-*.json"):  # altered values
        rec = json.loads(path.read_text())
        rec["value"] = ["forged"]
        path.write_text(json.dumps(rec))
    diagnostics._INERTIA.clear()
    assert diagnostics.inertia_warnings("pid-afc", unstable) == w
    assert diagnostics.inertia_warnings("pid-afc", stable) == ()
    assert len(calls) == 5


def test_import_stays_light(tmp_path):
    """Property: importing the package, its configuration, the public simulate, the compiled
    run and the command line's parser (every command's arguments) loads neither python-control, SciPy, matplotlib nor pandas (seconds of start-up), and
    neither does a run of a scheme without AFC, whose inertia warning needs no linearisation
    (an empty cache: nothing is read from a record); its warnings equal the analysis' (none)."""
    code = ("import sys, twinrotor as tr; tr.Config; import twinrotor.diagnostics, "
            "twinrotor.codegen.run, twinrotor.result; "
            "from twinrotor.cli import parser; parser(); "
            "heavy = lambda: sorted({m.split('.')[0] for m in sys.modules} & "
            "{'control', 'scipy', 'matplotlib', 'pandas'}); print(heavy()); "
            "r = tr.simulate('pid', {'sim.duration': 0.05}, backend='vm'); "
            "print(heavy(), [w for w in r.warnings if w.startswith('AFC')])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "TWINROTOR_CACHE": str(tmp_path / "cache")})
    assert out.stdout.split("\n")[:2] == ["[]", "[] []"]
    from twinrotor.analysis.afc_stability import has_afc

    assert not has_afc("pid") and has_afc("pid-afc")
    assert diagnostics._holds_afc_in(tr.SCHEMES["pid"], tr.Config()) is False
    assert diagnostics._holds_afc_in(tr.SCHEMES["pid-afc"], tr.Config()) is True


def test_only_components_of_known_code_key_a_record(tmp_path):
    """Property: a cached result is keyed by the code of the components it used: the package's
    own by name (the package's source hash covers them), a user file's by the SHA-256 of the
    file; a scheme registered in the session (a class or a construction of its own) names no
    code, so nothing computed with it is kept across processes (None)."""
    from twinrotor.components import SCHEMES, code_identities, load_plugin, register, unregister
    from twinrotor.controllers.afc import FixedInertia
    from twinrotor.controllers.schemes import PaperScheme

    assert code_identities([SCHEMES["pid-afc"]]) is not None
    session = register(PaperScheme("session-afc", "a composition of the session",
                                   inertia=FixedInertia()))
    try:
        assert code_identities([SCHEMES["pid-afc"], session]) is None
    finally:
        unregister(session)
    path = tmp_path / "mine.py"
    path.write_text("from twinrotor.controllers.schemes import PaperScheme\n"
                    "SCHEME = PaperScheme('file-pid', 'from a file')\n")
    scheme = load_plugin(path)["SCHEME"]
    try:
        (text,) = code_identities([scheme])
        assert text.endswith(hashlib.sha256(path.read_bytes()).hexdigest())
    finally:
        unregister(scheme)


def test_first_run_imports_no_sympy_and_no_python_control_for_a_stable_loop(tmp_path):
    """A first run with an empty cache (what `scripts/latency.py` times): the model comes from
    the shipped simplification (SymPy is never imported), a stable AFC loop's check runs on the
    loop's sample map (python-control is not imported, no thread started), and an unstable one's
    warning is the one the analysis gives when called directly in this process (then
    python-control is imported, for the stable range it names)."""
    code = ("import sys, threading, twinrotor as tr\n"
            "names = []\nstart = threading.Thread.start\n"
            "def spy(self): names.append(self.name); return start(self)\n"
            "threading.Thread.start = spy\n"
            "ok = tr.simulate('pid-afc', {'sim.duration': 0.5})\n"
            "print('sympy' in sys.modules, 'control' in sys.modules, names,\n"
            "      [w for w in ok.warnings if w.startswith('AFC')])\n"
            "cfg = tr.Config().with_overrides({'sim.duration': 0.5, 'afc.inertia_scale': 2.5})\n"
            "r = tr.simulate('pid-afc', cfg); p = tr.simulate('pid', cfg)\n"
            "print('sympy' in sys.modules, [w for w in r.warnings if w.startswith('AFC')])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "TWINROTOR_CACHE": str(tmp_path / "cache")})
    first, line = out.stdout.strip().splitlines()[-2:]
    assert first == "False False [] []"
    cfg = tr.Config().with_overrides({"sim.duration": 0.5, "afc.inertia_scale": 2.5})
    direct = list(diagnostics._inertia_warnings(tr.SCHEMES["pid-afc"], cfg))
    assert direct and line == f"False {direct!r}"
