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
    """20 s of tuning PID-AFC (sine and pulse) under the default protocol: the tuned objective is
    below the start (Table 4's gains, the crude IN, WF = 1: unstable with the chain's 20 Hz
    acceleration, a robustness violation); recomputed by simulate, one run at a time in the VM
    (and the same robustness analysis), both equal what tune reports (1e-9 relative); tuned.toml
    runs as --config (the budget's wall time is not asserted: a shared machine's load sets it)."""
    out = tmp_path / "t"
    res = tune_gains("pid-afc", Config(), disturbances=("sine", "pulse"), budget=20.0, out=out)
    assert res.objective_best < res.objective_start
    tuned = Config.load(out / "tuned.toml")
    for key, v in res.best.items():
        assert tuned.value(key) == pytest.approx(v, rel=1e-12)
    start = Config()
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
    settling constraint and its best violation (graded: far more than one band), writes no
    tuned.toml (tune.json says infeasible); --allow-infeasible writes it, marked on its first
    line. The violation equals that of the best point recomputed in the VM (tune.evaluate: 1e6 +
    violation); tune.json says the tier in words and names its units."""
    args = [sys.executable, "-m", "twinrotor", "tune", "--controller", "pid", "--budget", "8",
            "--disturbance", "sine", "--draws", "0", "--set", "sim.settle_band=0.0001",
            "--set", "sim.duration=3"]
    out = tmp_path / "t"
    r = subprocess.run(args + ["--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 1, r.stderr
    assert "no candidate of" in r.stderr and "both axes settled" in r.stderr
    assert not (out / "tuned.toml").exists()
    rec = json.loads((out / "tune.json").read_text())
    assert rec["feasible"] is False and rec["violation"]["settled"] >= 1
    best = Config().with_overrides({"sim.settle_band": 0.0001, "sim.duration": 3.0,
                                    **rec["tuned"]})
    assert evaluate("pid", best, disturbances=("sine",)) == pytest.approx(
        1e6 + sum(rec["violation"].values()), rel=1e-12)
    # the tier is said in words beside the number, and the file names its units
    assert rec["objective_tuned_text"].startswith("infeasible (violation ")
    assert rec["units"]["robustness.*.noise_gain"] == "V/rad"
    out2 = tmp_path / "t2"
    r = subprocess.run(args + ["--out", str(out2), "--allow-infeasible"], capture_output=True,
                       text=True)
    assert r.returncode == 1
    assert (out2 / "tuned.toml").read_text().startswith("# INFEASIBLE: tune: no candidate")


def test_default_constraints_and_the_held_out_check():
    """The overshoot and chatter limits are constraints by default (a record 10 % over the
    overshoot limit or 0.5 V over the chatter threshold is infeasible by that amount), the
    worst-case aggregate takes the largest scenario, and tune reports the start and the result on
    the held-out set (its disturbances and the undisturbed run), whose objective equals
    tune.evaluate's recomputation in the VM with the held-out signals and seeds (1e-9)."""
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
    assert h["scenarios"] == len(HELD_OUT_SEEDS) + 1
    assert h["set"]["disturbances"] == ["random"] and "disturbance.sine_frequency" not in h["set"]
    want = evaluate("pid", cfg.with_overrides(HELD_OUT), disturbances=("random",),
                    max_saturation=0.5, limits={"overshoot": None, "chatter": CHATTER_V},
                    seeds=HELD_OUT_SEEDS, mc_seed=1)
    assert h["start"] == pytest.approx(want, rel=1e-9)


def test_constraints_are_graded_and_tiered():
    """Every constraint grows with its violation: the settled one with the error RMS over the
    final stretch in band widths (1.5 band widths: 0.5), a divergence with how early it came
    (at a quarter of the run: 17.5); with scenarios, the step's settled and overshoot apply to
    the undisturbed run only. The robustness violations are relative: Ms 2.5 over a bound of 2 is
    0.25, a disk margin of 0.25 under 0.5 is 0.5, a noise gain twice the bound 1, an unstable
    loop 1 + 100 (radius - 1). The objective's mean is over the kinds of the mean over their
    seeds."""
    from twinrotor.analysis.robustness import Robustness
    from twinrotor.engines.tune import (Protocol, Scenario, objective_value, robust_violations,
                                        violations)

    ok = {"diverged": False, "t_diverged": math.nan}
    for a in ("pitch", "yaw"):
        ok |= {f"{a}_settled": True, f"{a}_settle_rms": 0.5, f"{a}_saturation_fraction": 0.0,
               f"{a}_overshoot": 5.0, f"{a}_voltage_chatter_rms": 0.1,
               f"{a}_dist_error": 0.01}
    late = dict(ok, pitch_settle_rms=1.5)
    assert violations([late], 0.05) == pytest.approx({"settled": 0.5})
    div = dict(ok, diverged=True, t_diverged=2.5)
    assert violations([div], 0.05, duration=10.0) == pytest.approx({"diverged": 17.5})
    cfg = Config()
    scens = [Scenario(cfg, "none", 0, 0, True), Scenario(cfg, "sine", 0, 0),
             Scenario(cfg, "random", 0, 0), Scenario(cfg, "random", 1, 0)]
    bad = dict(ok, pitch_settle_rms=3.0, pitch_overshoot=90.0)
    assert violations([ok, bad, bad, bad], 0.05, scens=scens) == {}
    assert set(violations([bad, ok, ok, ok], 0.05, scens=scens)) == {"settled", "overshoot"}
    recs = [ok, dict(ok, pitch_dist_error=0.03, yaw_dist_error=0.03),
            dict(ok, pitch_dist_error=0.0, yaw_dist_error=0.0), ok]
    # sine 0.03; random: mean of 0 and 0.01; their mean 0.0175
    assert objective_value(recs, [(1.0, "dist_error")], 30.0, "mean", scens) == pytest.approx(0.0175)
    p = Protocol()
    r = Robustness("x", 0.0, True, 0.99, (2.5, 1.0), (0.25, 1.0), 30000.0, 100.0)
    assert robust_violations(r, p) == pytest.approx({"ms": 0.25, "disk_margin": 0.5,
                                                    "noise_gain": 1.0})
    u = Robustness("x", 0.0, False, 1.02, None, None, None, None)
    assert robust_violations(u, p) == pytest.approx({"linear_unstable": 3.0})
    assert robust_violations(r, Protocol(max_ms=None, min_disk_margin=None,
                                         max_noise_gain=None)) == {}


def test_tuned_file_bound_and_hint_for_a_controller_file(tmp_path):
    """`tune --controller examples/custom_controller.py` with two generations, a pulse
    disturbance and the yaw gains started at the top of their range (one sample can only stay
    or go down): tuned.toml holds the starting configuration's values, the protocol's chain
    (listed in its header) and the tuned keys, not the jerk filter the evaluation uses; tune.json
    names the parameters at a search bound and its use line the controller by its file; the
    held-out line names the pulse only."""
    ex = str(__import__("pathlib").Path(__file__).resolve().parents[1] / "examples" /
             "custom_controller.py")
    out = tmp_path / "t"
    r = subprocess.run([sys.executable, "-m", "twinrotor", "tune", "--controller", ex,
                        "--disturbance", "pulse", "--max-evaluations", "13", "--set",
                        "sim.duration=8", "--out", str(out)], capture_output=True, text=True)
    assert r.returncode in (0, 1), r.stderr
    info = json.loads((out / "tune.json").read_text())
    assert info["use"].endswith(f"--controller {ex}")
    assert "pulses every 2.7 s" in r.stdout and "sine" not in r.stdout.split("held-out")[1]
    assert "--disturbance" not in info["held_out"]["set"] and info["held_out"]["set"][
        "disturbances"] == ["pulse"]
    if r.returncode == 0:
        text = (out / "tuned.toml").read_text()
        head = text.splitlines()[:3]
        assert head[0].startswith("# twinrotor tune --controller pd-ff-i")
        assert "sensor.model=encoder" in head[1] and "est.kind=quanser" in head[1]
        assert "metrics.jerk_bandwidth" not in text
        tuned = Config.load(out / "tuned.toml")
        assert tuned.value("sim.duration") == 8.0 and tuned.value("sensor.model") == "encoder"
        for k, v in info["tuned"].items():
            assert tuned.value(k) == pytest.approx(v, rel=1e-12)
    for b in info["at_bound"]:
        assert b["side"] in ("lower", "upper") and b["key"] in info["tuned"]


def test_every_built_in_scheme_has_a_feasible_tuning():
    """The default protocol (the rig's encoders and one 20 Hz rate filter for every scheme,
    Ms <= 2, disk margin >= 0.5, noise gain <= 15,000 V/rad, the step settled and within 25 %
    overshoot, no divergence, saturation <= 5 %, chatter <= 1 V) admits every built-in scheme: a
    small search (10 s runs, 16 points a generation, at most 12 generations, stopped at the
    first feasible point) finds a feasible tuning of each, its defaults or another. A scheme
    without one means the protocol is wrong, not the scheme (scripts/tune_feasibility.py: the
    full budget)."""
    from twinrotor.components import SCHEMES

    cfg = Config().with_overrides({"sim.duration": 10.0})
    missing = {}
    for c in SCHEMES.names():
        r = tune_gains(c, cfg, budget=1e9, max_evaluations=1 + 12 * 16, population=16,
                       held_out=False, until_feasible=True)
        if not r.feasible:
            missing[c] = r.violation
    assert not missing, missing
