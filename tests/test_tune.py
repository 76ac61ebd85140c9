"""`twinrotor tune`: the optimiser on a known optimum, a tuning of PID-AFC whose objective,
recomputed one run at a time by simulate (the CasADi VM), is what it reports and below Table 4's,
the result usable as a configuration, resume and refusal."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from twinrotor.errors import TwinrotorInputError
from twinrotor.params import Config
from twinrotor.engines.tune import evaluate, optimise, parse_objective, tune_gains


def test_optimiser_finds_a_known_optimum():
    """Differential evolution, vectorised as tune runs it, finds the minimum of a shifted
    quadratic bowl with a cross term in 4 dimensions at (0.3, -1.2, 2.0, 0.7) to 1e-3."""
    target = np.array([0.3, -1.2, 2.0, 0.7])
    M = np.array([[2, 0.5, 0, 0], [0.5, 1, 0, 0], [0, 0, 3, 0.2], [0, 0, 0.2, 1.0]])

    def f(X):
        D = X - target
        return np.einsum("ij,jk,ik->i", D, M, D)

    x, fx, _ = optimise(f, [-3] * 4, [3] * 4, budget=30.0, seed=1)
    assert np.allclose(x, target, atol=1e-3) and fx < 1e-5


def test_tune_pid_afc_lowers_the_objective_and_simulate_agrees(tmp_path):
    """20 s of tuning PID-AFC (sine and pulse): the tuned objective is below the start (Table 4's
    gains, the crude IN); recomputed by simulate, one run at a time in the VM, both equal what tune
    reports (1e-9 relative); tuned.toml runs as --config; the run ends within its budget (+2 s)."""
    out = tmp_path / "t"
    res = tune_gains("pid-afc", Config(), disturbances=("sine", "pulse"), budget=20.0, out=out)
    assert res.seconds <= 22.0
    assert res.objective_best < res.objective_start
    tuned = Config.load(out / "tuned.toml")
    for key, v in res.best.items():
        assert tuned.value(key) == pytest.approx(v, rel=1e-12)
    start = Config().with_overrides({"metrics.jerk_bandwidth": 20.0})
    assert res.start["afc.inertia_scale"] == 0.0  # the crude IN
    assert evaluate("pid-afc", start, disturbances=("sine", "pulse")) == pytest.approx(
        res.objective_start, rel=1e-9)
    assert evaluate("pid-afc", tuned, disturbances=("sine", "pulse")) == pytest.approx(
        res.objective_best, rel=1e-9)
    info = json.loads((out / "tune.json").read_text())
    assert info["objective_tuned"] == res.objective_best and len(info["history"]) >= 1
    assert (out / "before_after.png").read_bytes()[:4] == b"\x89PNG"
    # the same settings resume from the saved generation; other settings are refused
    again = tune_gains("pid-afc", Config(), disturbances=("sine", "pulse"), budget=12.0, out=out)
    assert len(again.history) > len(res.history) and again.objective_best <= res.objective_best
    with pytest.raises(TwinrotorInputError, match="other settings"):
        tune_gains("pid-afc", Config(), disturbances=("sine",), budget=5.0, out=out)


def test_objective_and_cli_refusals(tmp_path):
    """Objective expressions parse into weighted metric names; bad ones, an unknown disturbance
    or a zero budget exit 2 naming them."""
    assert parse_objective("itae + 0.001*jerk_rms - 2*pitch_iae") == [
        (1.0, "itae"), (0.001, "jerk_rms"), (-2.0, "pitch_iae")]
    with pytest.raises(TwinrotorInputError, match="unknown metric 'speed'"):
        parse_objective("itae + speed")
    for args, words in ((("--objective", "2*nope"), "nope"), (("--disturbance", "sin"), "sin"),
                        (("--budget", "0"), "--budget")):
        proc = subprocess.run([sys.executable, "-m", "twinrotor", "tune", "--controller",
                               "pid-afc", *args, "--out", str(tmp_path / "x")],
                              capture_output=True, text=True)
        assert proc.returncode == 2 and words in proc.stderr and "Traceback" not in proc.stderr


def test_a_search_that_meets_no_constraint_fails_and_writes_no_result(tmp_path):
    """A settling band no gain reaches (0.01 % of the step in 3 s): tune exits 1 naming the
    settling constraint and its best violation, writes no tuned.toml (tune.json says
    infeasible); --allow-infeasible writes it, marked on its first line. The violation equals
    that of the best point recomputed in the VM (tune.evaluate: 1e6 + violation)."""
    args = [sys.executable, "-m", "twinrotor", "tune", "--controller", "pid", "--budget", "8",
            "--disturbance", "sine", "--draws", "0", "--set", "sim.settle_band=0.0001",
            "--set", "sim.duration=3"]
    out = tmp_path / "t"
    r = subprocess.run(args + ["--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 1, r.stderr
    assert "no candidate of" in r.stderr and "both axes settled in the band" in r.stderr
    assert not (out / "tuned.toml").exists()
    rec = json.loads((out / "tune.json").read_text())
    assert rec["feasible"] is False and rec["violation"]["settled"] >= 1
    best = Config().with_overrides({"sim.settle_band": 0.0001, "sim.duration": 3.0,
                                    "metrics.jerk_bandwidth": 20.0, **rec["tuned"]})
    assert evaluate("pid", best, disturbances=("sine",)) == pytest.approx(
        1e6 + sum(rec["violation"].values()), rel=1e-12)
    out2 = tmp_path / "t2"
    r = subprocess.run(args + ["--out", str(out2), "--allow-infeasible"], capture_output=True,
                       text=True)
    assert r.returncode == 1
    assert (out2 / "tuned.toml").read_text().startswith("# INFEASIBLE: tune: no candidate")


def test_default_constraints_and_the_held_out_check():
    """The overshoot and chatter limits are constraints by default (a record 10 % over the
    overshoot limit or 0.5 V over the chatter threshold is infeasible by that amount), the
    worst-case aggregate takes the largest scenario, and tune reports the start and the result on
    the held-out set, whose objective equals tune.evaluate's recomputation in the VM with the
    held-out signals and seeds (1e-9)."""
    from twinrotor.result import CHATTER_V
    from twinrotor.engines.tune import HELD_OUT, HELD_OUT_SEEDS, MAX_OVERSHOOT, score, violations

    ok = {"diverged": False, "t_diverged": math.nan}
    for a in ("pitch", "yaw"):
        ok |= {f"{a}_settled": True, f"{a}_saturation_fraction": 0.0, f"{a}_overshoot": 5.0,
               f"{a}_voltage_chatter_rms": 0.1, f"{a}_itae": 1.0}
    assert violations([ok], 0.05) == {}
    over = dict(ok, pitch_overshoot=MAX_OVERSHOOT + 10.0, yaw_voltage_chatter_rms=CHATTER_V + 0.5)
    assert violations([over], 0.05) == pytest.approx({"overshoot": 0.1, "chatter": 0.5})
    # the two axes summed per scenario (2 and 4), then their mean or their worst
    assert score([ok, dict(ok, pitch_itae=3.0)], [(1.0, "itae")], 0.05, 1.0) == 3.0
    assert score([ok, dict(ok, pitch_itae=3.0)], [(1.0, "itae")], 0.05, 1.0,
                 aggregate="worst") == 4.0
    cfg = Config().with_overrides({"sim.duration": 2.0, "sim.settle_band": 0.5})
    res = tune_gains("pid", cfg, disturbances=("random",), budget=5, max_overshoot=None,
                     max_saturation=0.5, max_evaluations=11, population=5)
    h = res.held_out
    assert h["scenarios"] == len(HELD_OUT_SEEDS)
    start = cfg.with_overrides({"metrics.jerk_bandwidth": 20.0, **HELD_OUT})
    from twinrotor.engines.tune import _scenarios, parse_objective, DEFAULT_OBJECTIVE
    from twinrotor.closed_loop import simulate

    recs = [simulate("pid", c, log=False).metrics
            for c in _scenarios(start, ("random",), 0, (), seeds=HELD_OUT_SEEDS)]
    want = score(recs, parse_objective(DEFAULT_OBJECTIVE), 0.5, 2.0,
                 {"overshoot": None, "chatter": CHATTER_V})
    assert h["start"] == pytest.approx(want, rel=1e-9)
