"""Hostile numbers at every input: each is refused in one line with exit 2, or runs to finite
metrics, or is reported as diverged; never a traceback, never a null metric without the flag.

The fuzz runs every ``--set`` key of ``simulate --list-params`` with each of eight values (NaN,
+-inf, +-1e300, 0, -1, 1e-300) through the command line's boundary (the parser, ``_run``) in this
process, so that one build of each loop serves every case; the runs are 50 ms long. References:
the exit status, the lines on standard error, the JSON the command prints, and, for each
refusal, that the message names the key (so the validator refused it, not a numerical failure
further down). The other cases of issue 18, section 4 follow, one test each, and last the log
formats: mutated .mat, Parquet and CSV files through ``replay``.
"""

import collections
import contextlib
import io
import json
import math
import os
import re
import resource
import subprocess
import sys
import time

import numpy as np
import pytest

import logmutants

from twinrotor import cli
from twinrotor.cli import common as cli_common
from twinrotor.components import DISTURBANCES, PARAMS, SCHEMES, unregister
from twinrotor.controllers.estimators import EST_PARAMS
from twinrotor.errors import TwinrotorInputError
from twinrotor.model.hardware import HARDWARE_PARAMS
from twinrotor.params import param_table

VALUES = ("nan", "inf", "-inf", "1e300", "-1e300", "0", "-1", "1e-300")
_HARDWARE = {p.key for p in HARDWARE_PARAMS + EST_PARAMS}
_PARSER = cli._parser()
# the built-in keys and schemes, fixed at collection (user files loaded by other tests aside)
_KEYS = tuple(row[0] for row in param_table())
_SCHEMES = tuple(SCHEMES)
_PARAMS = tuple(PARAMS.params.values())


def _argv(key, value):
    """``simulate`` of the scheme (and disturbance, and rig) that reads ``key``, 50 ms long: the
    scheme's own keys under it; the plant's and the rig's under pid-afc (the AFC's stability
    check linearises the loop for the plant at hand); the simulation's, the metrics' and the
    disturbances' under pid (the cheapest run)."""
    cheap = key.split(".")[0] in ("sim", "metrics", "disturbance")
    scheme = next((s.name for s in _SCHEMES if key in {p.key for p in s.params}),
                  "pid" if cheap else "pid-afc")
    argv = ["simulate", "--json", "--controller", scheme]
    if key != "sim.duration":
        argv += ["--set", "sim.duration=0.05"]
    if key.startswith("disturbance."):
        argv += ["--disturbance", next((d.name for d in DISTURBANCES
                                        if key in {p.key for p in d.params}), "sine")]
    if key in _HARDWARE:
        argv += ["--rig", "quanser"]  # encoders, rotor lag, stops, an estimator: all read
    return argv + ["--set", f"{key}={value}"]


def _call(argv):
    """``(exit status, stdout, stderr lines other than warnings)`` of the CLI boundary."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            args = _PARSER.parse_args(argv)
            args.debug = False
            rc = cli_common.run_command(args.func, args)
        except SystemExit as exc:  # argparse
            rc = exc.code
    lines = [ln for ln in err.getvalue().splitlines() if not ln.startswith("twinrotor: warning:")]
    return rc, out.getvalue(), lines


def _verdict(key, value):
    """``("refused" | "ran" | "diverged", None)`` if the case behaves (module docstring), else
    ``(kind, what went wrong)``."""
    try:
        rc, out, err = _call(_argv(key, value))
    except Exception as exc:  # noqa: BLE001  (an exception past the boundary is the failure)
        return "raised", f"{type(exc).__name__}: {exc}"
    if rc == 2:
        if len(err) != 1 or not err[0].startswith("twinrotor: error: "):
            return "refused", f"in {len(err)} lines: {err}"
        if key not in err[0] and key.split(".", 1)[1] not in err[0]:
            return "refused", f"without naming the key: {err[0]}"
        return "refused", None
    if rc not in (0, 1) or err:
        return "failed", f"exit {rc}: {err}"
    res = json.loads(out)
    if res["run"]["diverged"]:
        return "diverged", None if rc == 1 else f"exit {rc}"
    from twinrotor.metrics import optional_columns

    na = optional_columns()  # NaN (null) there is "not applicable"
    bad = [k for k, v in res["metrics"].items() if k != "t_diverged" and k not in na
           and (v is None or (isinstance(v, float) and not math.isfinite(v)))]
    if bad:
        return "ran", f"non-finite metrics without the diverged flag: {bad}"
    return "ran", None if rc == 0 else f"exit {rc} for a run that did not diverge"


def test_fuzz_every_key_with_eight_hostile_values():
    """Every key of --list-params x the eight values: refused with exit 2 in one line naming the
    key, or finite metrics with exit 0, or diverged with exit 1."""
    keys = _KEYS
    assert len(keys) > 130 and {k.split(".")[0] for k in keys} >= {
        "plant", "perturb", "sim", "pid", "afc", "il", "fl", "st", "dob", "lqr", "adrc",
        "disturbance", "metrics", "sensor", "actuator", "stops", "est"}
    t0 = time.perf_counter()
    verdicts = {f"{k}={v}": _verdict(k, v) for k in keys for v in VALUES}
    elapsed = time.perf_counter() - t0
    failures = {case: v for case, v in verdicts.items() if v[1] is not None}
    assert not failures, failures
    kinds = collections.Counter(kind for kind, _ in verdicts.values())
    assert kinds["refused"] and kinds["ran"], kinds  # both branches of the property were taken
    print(f"{len(verdicts)} cases in {elapsed:.1f} s: {dict(kinds)}")


@pytest.mark.parametrize("argv, key", [
    (["--set", "plant.l_cm=1e160"], "plant.l_cm"),
    (["--set", "plant.D_p=1e100"], "plant.D_p"),
    (["--controller", "lqr-i", "--set", "lqr.r_pitch=1e300"], "lqr.r_pitch"),
    (["--controller", "lqr-i", "--set", "lqr.r_pitch=1e-300"], "lqr.r_pitch"),
    (["--controller", "st-pid-afc", "--set", "st.kp_max_pitch=1e300"], "st.kp_max_pitch"),
    (["--rig", "quanser", "--set", "actuator.tau_pitch=1e-300"], "actuator.tau_pitch"),
    (["--set", "sim.ref_yaw=1e300"], "sim.ref_yaw"),
])
def test_the_issues_examples_are_refused_naming_the_key(argv, key):
    """The tracebacks and the null metrics the issue quotes: each refused by the validator, one
    line naming the key and its valid range, exit 2."""
    rc, out, err = _call(["simulate", "--json", "--set", "sim.duration=0.05", *argv])
    assert rc == 2 and len(err) == 1 and err[0].startswith(f"twinrotor: error: {key} = "), err
    assert re.search(r"must be (finite and )?in [\[(]", err[0]) and out == "", err


def test_every_builtin_parameter_declares_both_bounds():
    """The validator's ranges are declared, not defaulted: every numeric built-in parameter has
    a finite lower and upper bound, and the default lies inside them."""
    for p in _PARAMS:
        if p.valid_choices() is not None or isinstance(p.default, tuple):  # text, a schedule
            continue
        assert p.lo is not None and p.hi is not None, p.key
        assert math.isfinite(p.lo) and math.isfinite(p.hi) and p.lo <= p.default <= p.hi, p.key


def test_list_params_shows_the_range_the_validator_applies():
    """Each numeric row of --list-params ends with 'valid [lo, hi]' (or open brackets), and the
    validator accepts the closed ends and refuses a value beyond either end (by 1e-6 of it)."""
    rows = {r[0]: r[3] for r in param_table()}
    for p in _PARAMS:
        if p.valid_choices() is not None or isinstance(p.default, tuple):  # text, a schedule
            continue
        assert rows[p.key].endswith(f"; valid {p.range_text()}"), (p.key, rows[p.key])
        for end, is_open, sign in ((p.lo, p.lo_open, -1), (p.hi, p.hi_open, 1)):
            if not is_open:
                p.validate(p.convert(end))
            beyond = end + sign * max(abs(end) * 1e-6, 1e-12)
            beyond = (math.floor(beyond) if sign < 0 else math.ceil(beyond)) if p.integer else beyond
            if p.integer and beyond == end:
                beyond += sign
            with pytest.raises(TwinrotorInputError, match=p.key):
                p.validate(p.convert(beyond))


def test_undeclared_bound_is_capped():
    """A user's parameter without bounds is still limited (1e12 in magnitude; 2^53 for an
    integer): 1e300 is refused naming the key, 1e11 is accepted."""
    from twinrotor.components import Param

    p = Param("mine.k", 1.0, "-", "a user's gain")
    p.validate(1e11)
    with pytest.raises(TwinrotorInputError, match=r"mine\.k = 1e\+300"):
        p.validate(1e300)
    q = Param("mine.n", 1, "-", "a user's count", integer=True)
    with pytest.raises(TwinrotorInputError, match="mine.n"):
        q.validate(10 ** 400)


def test_non_finite_metric_is_diverged():
    """A record whose states stayed finite but whose yaw ISE overflowed to inf (what
    sim.ref_yaw = 1e300 did) is reported as diverged at the end of the run, with no metric left
    as a number that JSON would print as null without the flag."""
    import numpy as np

    from twinrotor.closed_loop import closed_loop
    from twinrotor.metrics import finalize, metric_state_names
    from twinrotor.params import Config

    config = Config().with_overrides({"sim.duration": 0.05})
    loop = closed_loop("pid", config)
    P = loop.vector(config)
    z, _ = loop.run(P)
    ms, names = loop.metrics, metric_state_names(loop.metrics)
    acc = np.array(loop.z.part(np.asarray(z), "m."), dtype=float).ravel()
    args = ((0.349, 0.349), (0.0, 0.0), 1e-3, 50)
    ref = finalize(ms, acc, *args)
    from twinrotor.metrics import optional_columns

    assert ref["diverged"] is False and all(math.isfinite(v) for k, v in ref.items()
                                            if not isinstance(v, bool) and k != "t_diverged"
                                            and k not in optional_columns())
    acc[names.index("error_integrals.ise_psi")] = math.inf
    rec = finalize(ms, acc, *args)
    assert rec["diverged"] is True and rec["t_diverged"] == pytest.approx(0.05, abs=1e-15)
    assert all(v is False or (isinstance(v, float) and math.isnan(v))
               for k, v in rec.items() if k not in ("diverged", "t_diverged"))


# ------------------------------------------------------------------------------------------------
# the other cases of the issue, outside --set
def _cli(*args, cwd=None, limit_file=None):
    """The installed command in a fresh process (what a user runs)."""
    pre = None
    if limit_file is not None:
        pre = lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (limit_file, limit_file))  # noqa: E731
    return subprocess.run([sys.executable, "-m", "twinrotor", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, timeout=300, preexec_fn=pre, env=dict(os.environ))


def _one_line_refusal(rc, lines, needle):
    assert rc == 2, (rc, lines)
    err = [ln for ln in lines if ln.startswith("twinrotor: error:")]
    assert len(err) == 1 and needle in err[0], lines
    assert not any("Traceback" in ln for ln in lines), lines


_BIG = "1" * 400


@pytest.mark.parametrize("name, text, argv, needle", [
    ("TOML seed of 400 digits", f'[config]\n"disturbance.seed" = {_BIG}\n',
     ["simulate", "--config", "{f}"], "disturbance.seed"),
    ("duration of 400 digits", f'[config]\n"sim.duration" = {_BIG}\n',
     ["simulate", "--config", "{f}"], "sim.duration"),
    ("perturbation of 400 digits", f'[config]\n"perturb.m_h" = {_BIG}\n',
     ["simulate", "--config", "{f}"], "perturb.m_h"),
    ("seed axis of 400 digits", f'[axes]\ncontroller = ["pid"]\n"disturbance.seed" = [{_BIG}]\n',
     ["sweep", "{f}", "--out", "{d}/o"], "disturbance.seed"),
    ("sensor seed axis of 400 digits", f'[axes]\ncontroller = ["pid"]\n"sensor.seed" = [{_BIG}]\n',
     ["sweep", "{f}", "--out", "{d}/o"], "sensor.seed"),
    ("controller = [{a=1}]", '[axes]\ncontroller = [{a=1}]\n',
     ["sweep", "{f}", "--out", "{d}/o"], "expected a scheme's name"),
])
def test_toml_inputs_are_refused_in_one_line(tmp_path, name, text, argv, needle):
    """Oversized integers and a table where a controller's name belongs: exit 2, one line naming
    the key, no sweep directory claimed."""
    f = tmp_path / ("config.toml" if argv[0] == "simulate" else "sweep.toml")
    f.write_text(text)
    rc, _, lines = _call([a.format(f=f, d=tmp_path) for a in argv])
    _one_line_refusal(rc, lines, needle)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("argv, needle", [
    (["tune", "--controller", "pid", "--seed", "-1"], "--seed -1"),
    (["tune", "--controller", "pid", "--disturbance", ",,"], "no disturbance"),
    (["tune", "--controller", "pid", "--disturbance", "array"], "array"),
    (["tune", "--controller", "pid", "--objective", "nan*itae"], "finite"),
    # the objective passes (it is checked first): the refusal is the budget's
    (["tune", "--controller", "pid", "--objective", "1e-3*itae", "--budget", "0"], "--budget 0"),
    (["tune", "--controller", "pid", "--max-saturation", "nan"], "--max-saturation nan"),
    (["tune", "--controller", "pid", "--max-saturation", "-1"], "--max-saturation -1"),
    (["tune", "--controller", "pid", "--spread", "m_h=0.1", "--draws", "0"], "needs --draws"),
    (["compare", "--spread", "m_h=0.1", "--draws", "0"], "needs --draws"),
    (["sweep", "--controller", "pid", "--spread", "m_h=0.1"], "needs --draws"),
    (["tune", "--controller", "pid", "--objective=-1*itae"], "positive weight"),
    (["tune", "--controller", "pid", "--objective="], "--objective: empty"),
    (["tune", "--controller", "pid", "--disturbance", "sine,"], "an empty name"),
    (["tune", "--controller", "pid", "--disturbance", "sine,sine"], "more than once"),
    (["tune", "--controller", "pid", "--min-disk-margin", "5"], "in (0, 2)"),
    (["compare", "--min-disk-margin", "2"], "in (0, 2)"),
    (["compare", "--max-ms", "abc"], "(inf: no bound)"),
    (["compare", "--max-noise-gain", "0"], "above 0"),
])
def test_tune_compare_sweep_flags_are_refused_before_any_run(tmp_path, argv, needle):
    """Each refused before anything runs or is written (the output directory is not created)."""
    rc, _, lines = _call(argv + ["--out", str(tmp_path / "o")])
    _one_line_refusal(rc, lines, needle)
    assert not (tmp_path / "o").exists()


def test_objective_in_scientific_notation_is_accepted():
    """'1e-3*itae' is the weight 0.001 of itae (the reference: the float of the text), and the
    other spellings of a weighted sum parse to the same terms."""
    from twinrotor.engines.tune import parse_objective

    assert parse_objective("1e-3*itae") == [(1e-3, "itae")]
    assert parse_objective("itae + 2.5E+2 * jerk_rms - effort_rms") == [
        (1.0, "itae"), (250.0, "jerk_rms"), (-1.0, "effort_rms")]
    for bad in ("itae iae", "inf*itae", "itae +", "x*itae"):
        with pytest.raises(TwinrotorInputError, match="--objective"):
            parse_objective(bad)


@pytest.mark.parametrize("body, needle", [
    ("return 'hello'", "returned 'hello'"),
    ("if ctx.e[0] > 0:\n            return ca.vertcat(1, 0)\n        return ca.vertcat(0, 0)",
     "branches on a symbolic value"),
])
def test_user_step_mistakes_name_file_line_and_if_else(tmp_path, body, needle):
    """A step that returns text, or branches with `if` on a symbolic value: one line with the
    file, the line of the mistake, and the advice to use ca.if_else."""
    f = tmp_path / "mine.py"
    f.write_text("import casadi as ca\nimport twinrotor as tr\n\n\nclass Mine(tr.Scheme):\n"
                 f"    name = 'mine-{len(body)}'\n    description = 'a mistake'\n\n"
                 f"    def step(self, ctx):\n        {body}\n\n\nSCHEME = Mine()\n")
    try:
        rc, _, lines = _call(["simulate", "--controller", str(f), "--set", "sim.duration=0.05"])
    finally:  # the broken scheme leaves the registry (later tests iterate over it)
        for sc in [sc for sc in SCHEMES if getattr(sc, "source", None) == str(f.resolve())]:
            unregister(sc)
    _one_line_refusal(rc, lines, needle)
    assert f"{f}, line 10:" in lines[0] and "ca.if_else" in lines[0]


def test_usage_error_is_two_lines():
    """An argparse error: exit 2, the usage in one line, the error in one line."""
    for argv in (["simulate", "--bogus"], ["tune"], ["simulate", "--dt", "abc"], ["frob"]):
        proc = _cli(*argv)
        lines = proc.stderr.splitlines()
        assert proc.returncode == 2 and len(lines) == 2, proc.stderr
        assert lines[0].startswith("usage: twinrotor") and lines[1].startswith("twinrotor: error:")


def test_boundary_errors_one_line_and_debug_traceback(monkeypatch):
    """OverflowError, LinAlgError, ValueError, OSError and MemoryError raised under a command
    are one line and exit 2; another exception is one line and exit 3 (a bug); --debug adds
    the traceback."""
    import argparse

    import numpy as np

    for exc, status in ((OverflowError("x"), 2), (np.linalg.LinAlgError("singular"), 2),
                        (ValueError("v\nw"), 2), (OSError(27, "File too large"), 2),
                        (MemoryError(), 2), (KeyError("k"), 3)):
        def boom(args, exc=exc):
            raise exc

        for debug in (False, True):
            err = io.StringIO()
            with contextlib.redirect_stderr(err):
                rc = cli_common.run_command(boom, argparse.Namespace(debug=debug))
            lines = err.getvalue().splitlines()
            assert rc == status, (exc, rc)
            assert lines[-1].startswith("twinrotor: ") and "Traceback" not in lines[-1]
            assert (len(lines) == 1) is (not debug), (exc, debug, lines)
            assert ("Traceback (most recent call last)" in err.getvalue()) is debug


def test_sweep_directory_problems_are_one_line(tmp_path):
    """A regular file named chunks in --out, and a disk that takes no more (a 4 kB file size
    limit, as ulimit -f): exit 2, one error line, no traceback (the VM: no compiler writes)."""
    out = tmp_path / "o"
    out.mkdir()
    (out / "chunks").write_text("mine")
    base = ("sweep", "--controller", "pid", "--duration", "0.05", "--backend", "vm",
            "--no-progress", "--out")
    proc = _cli(*base, out)
    _one_line_refusal(proc.returncode, proc.stderr.splitlines(), "chunks")
    assert (out / "chunks").read_text() == "mine"
    proc = _cli(*base, tmp_path / "full", limit_file=4096)
    _one_line_refusal(proc.returncode, proc.stderr.splitlines(), "File too large")


def test_afc_analysis_failure_is_a_warning_not_a_crash(monkeypatch):
    """The LinAlgError of issue 18 (plant.D_p = 1e100) came from the AFC's stability check, not
    from the run: should the linear analysis fail on a plant in range, the run still reports its
    metrics and says in a warning that the check was not made."""
    import numpy as np

    import twinrotor.analysis.afc_stability as afc_stability
    from twinrotor.engines.run import simulate

    def fail(*args, **kw):
        raise np.linalg.LinAlgError("Array must not contain infs or NaNs")

    import collections

    from twinrotor import diagnostics

    # both linearisations of the check: the sample map's and the loop model's; and no result
    # of an earlier check (in this process or the cache's record) stands in for it
    monkeypatch.setattr(afc_stability, "sample_inertia_model", fail)
    monkeypatch.setattr(afc_stability, "inertia_model", fail)
    monkeypatch.setattr(diagnostics, "_INERTIA", collections.OrderedDict())
    monkeypatch.setattr(diagnostics, "_record_key", lambda *a: None)
    r = simulate("pid-afc", {"sim.duration": 0.05, "plant.D_p": 0.81}, log=False)
    assert not r.diverged and math.isfinite(r.metrics["pitch_iae"])
    assert any("could not be analysed" in w and "LinAlgError" in w for w in r.warnings), r.warnings


def test_compare_one_scheme_without_draws_end_to_end(tmp_path):
    """The issue's command itself, shortened (6 s runs, no DOB study; about 10 s): compare
    --controller pid --draws 0 ranked one scheme and then failed on the missing pid-afc
    (KeyError after all the runs); now it exits 0 with its headline naming pid, its criterion,
    and no PID-AFC."""
    proc = _cli("compare", "--controller", "pid", "--draws", "0", "--no-dob-study", "--set",
                "sim.duration=6", "--out", tmp_path / "c")
    assert proc.returncode == 0, proc.stderr[-2000:]
    head = [ln for ln in proc.stdout.splitlines() if ln.startswith("Ranked:")][0]
    assert "Lowest disturbance-induced error" in head and ": pid (" in head
    assert "pid-afc" not in head.lower()


def test_printed_bounds_are_accepted():
    """Every bound that --list-params prints for a plant field, copied as printed, passes the
    field's range check (bounds are rounded toward the inside: pi/2 prints as 1.57079, not
    1.5708); a joint rule of several fields (the thrust-gain determinant) may still refuse it,
    naming that rule, not the field's range."""
    import re

    from twinrotor.model.plant import RANGES, Plant
    from twinrotor.params import param_table

    rows = {r[0]: r for r in param_table()}
    for name in RANGES:
        text = rows[f"plant.{name}"][-1]
        lo, hi = re.search(r"valid \[([^,]+), ([^\]]+)\]", text).groups()
        for v in (float(lo), float(hi)):
            try:
                Plant().replace(**{name: v})
            except TwinrotorInputError as exc:
                assert not str(exc).startswith(f"plant.{name} ="), exc


# ------------------------------------------------------------------------------------------------
# the log formats: mutated .mat, Parquet and CSV files through replay
def test_fuzz_mutated_logs_never_exit_3(tmp_path):
    """378 mutated logs (54 of each: .mat v4, v5, compressed v5 and v7.3, Parquet, a tool-written
    CSV and a foreign one) through replay: each exits 0, 1 or 2, with one error line when 2, and
    nothing escapes the command's boundary. Both outcomes occur (refused and replayed); the long
    fuzz is ``python scripts/fuzz_logs.py`` (3,500 mutants)."""
    rng = np.random.default_rng(34)
    outcomes = {}
    for name, base in logmutants.bases(tmp_path).items():
        for i, data in enumerate(logmutants.mutants(base.read_bytes(), rng, 54)):
            f = tmp_path / f"{i:03d}-{name}"
            f.write_bytes(data)
            rc, out, lines = _call(["replay", str(f)])
            assert rc in (0, 1, 2), (f.name, rc, lines)
            assert rc != 2 or (len(lines) == 1 and lines[0].startswith("twinrotor: error:")), \
                (f.name, lines)
            assert not any("Traceback" in ln or "internal error" in ln for ln in lines), lines
            outcomes[rc] = outcomes.get(rc, 0) + 1
            f.unlink()
    assert sum(outcomes.values()) == 378 and outcomes.get(2) and outcomes.get(0), outcomes
    print(f"378 mutated logs: exit status counts {dict(sorted(outcomes.items()))}")
