"""`twinrotor compare`: the report, its figures and rows that equal what the printed commands
give (simulate, a second implementation of the runs), the equal-effort tuning on a training set
with the evaluation on a held-out set, the disturbance-induced error against two independent
runs, and refused input."""

import json
import math
import subprocess
import sys

import numpy as np

from twinrotor.closed_loop import simulate
from twinrotor.studies.compare import (HELD_OUT, HELD_OUT_SEEDS, TRAINING_SEEDS, compare_schemes,
                                      tune_population, write_report)
from twinrotor.params import Config

SHORT = {"sim.duration": 12.0}


def run(*args):
    return subprocess.run([sys.executable, "-m", "twinrotor", *args], capture_output=True,
                          text=True)


def test_compare_report_and_rows(tmp_path):
    """`compare --draws 2 --controller pid,pid-afc,pid-dob --no-dob-study` writes compare.md with
    the rankings, the Pareto and step figures; a nominal row's error RMS and settling time equal
    `simulate` with the printed (held-out) settings (1e-12 relative); the Monte-Carlo rows count
    their runs (2 draws; random: 2 x 5 seeds)."""
    out = tmp_path / "c"
    proc = run("compare", "--draws", "2", "--controller", "pid,pid-afc,pid-dob",
               "--no-dob-study", "--set", "sim.duration=12", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    text = (out / "compare.md").read_text()
    for part in ("## Ranking: disturbance rejection (nominal plant)", "## Headline",
                 "## Ranking: step response and effort", "figures/pareto.png",
                 "figures/steps.png", "## Per disturbance, monte-carlo plant",
                 "Ranked: the **default parameters** results"):
        assert part in text, part
    for fig in ("pareto", "steps"):
        assert (out / "figures" / f"{fig}.png").read_bytes()[:4] == b"\x89PNG"
    res = compare_schemes(("pid", "pid-afc"), Config().with_overrides(SHORT), draws=2, dob=False)
    row = res.table[(res.table["controller"] == "pid-afc") & (res.table["disturbance"] == "sine")
                    & (res.table["plant"] == "nominal")].iloc[0]
    sets = [a for k, v in HELD_OUT.items() for a in ("--set", f"{k}={v:g}")]
    sim = json.loads(run("simulate", "--controller", "pid-afc", "--disturbance", "sine", "--set",
                         "metrics.jerk_bandwidth=20", "--set", f"metrics.error_t0={res.error_t0:g}",
                         "--set", "sim.duration=12", *sets, "--json").stdout)["metrics"]
    for key in ("pitch_error_rms", "yaw_settling_time", "yaw_jerk_rms"):
        assert math.isclose(row[key], sim[key], rel_tol=1e-12), key
    mc = res.table[res.table["plant"] == "monte-carlo"].set_index(["controller", "disturbance"])
    assert mc.loc[("pid", "random"), "runs"] == 10 and mc.loc[("pid", "sine"), "runs"] == 2
    for col in ("stable", "settled"):
        assert np.all((res.table[col] >= 0) & (res.table[col] <= 1))


def test_equal_effort_tuning_held_out_set_and_disturbance_error(tmp_path):
    """`compare_schemes(tune=40)` with pid and pid-afc, 12 s runs, 1 draw: every scheme is tuned with the
    same 40-evaluation budget and spends the same evaluations (the start and 5 generations of
    tune_population(40) = 7 points: 36, recorded in the report); the training and held-out
    seeds and signals are disjoint and both listed; the tables have the disturbance-induced
    error and separate stable/settled columns; a scheme without a feasible tuning has no tuned
    rows and the report names why. The disturbance-induced error of the tuned pid-afc's held-out
    sine cell equals two independent simulate runs (disturbed and undisturbed), numpy RMS of
    the difference of theta and psi, to 1e-9."""
    res = compare_schemes(("pid", "pid-afc"), Config().with_overrides(SHORT), draws=1, dob=False,
                          tune=40)
    path = write_report(res, tmp_path / "c")
    text = path.read_text()
    pop = tune_population(40)
    used = 1 + pop * ((40 - 1) // pop)
    assert res.budget == 40 and res.ranked == "tuned"
    for c in ("pid", "pid-afc"):
        assert res.tuning[c]["evaluations"] == used <= 40, c
        assert f"| {c} | " in text and f"| {used} |" in text
    assert "the same budget of 40 evaluations" in text and "## Equal-effort tuning" in text
    assert "Ranked: the **equal-effort tuned (40 evaluations each)** results" in text
    # disjoint sets, both listed
    assert not set(TRAINING_SEEDS) & set(HELD_OUT_SEEDS)
    for k in HELD_OUT:
        assert res.training[k] != res.config.value(k), k
    assert "## Training and held-out sets" in text
    assert "seeds 0, 1, 2" in text and "seeds 100, 101, 102, 103, 104" in text
    assert f"{res.training['disturbance.sine_frequency']:g} Hz | 0.13 Hz" in text
    seeds = set(res.runs.loc[res.runs["disturbance.kind"] == "random", "disturbance.seed"])
    assert seeds == set(HELD_OUT_SEEDS)
    # the columns
    for head in ("disturbance error (deg)", "| stable (%) | settled (%) |",
                 "stable, nominal (%) | settled, nominal (%)", "## Stable and settled"):
        assert head in text, head
    # infeasible tunings: no tuned rows, the reason named
    for c, t in res.tuning.items():
        tuned = res.table[(res.table["variant"] == "tuned") & (res.table["controller"] == c)]
        if t["feasible"]:
            assert len(tuned)
        else:
            assert not len(tuned) and "no feasible point" in text and t["reason"] in text
    assert res.tuning["pid-afc"]["feasible"]
    # the disturbance-induced error against an independent computation
    cfg = res.config.with_overrides(res.tuning["pid-afc"]["best"])
    d = simulate("pid-afc", cfg.with_overrides({"disturbance.kind": "sine"}))
    u = simulate("pid-afc", cfg.with_overrides({"disturbance.kind": "none"}))
    row = res.table[(res.table["variant"] == "tuned") & (res.table["controller"] == "pid-afc")
                    & (res.table["disturbance"] == "sine") & (res.table["plant"] == "nominal")]
    for a, sig in (("pitch", "theta"), ("yaw", "psi")):
        y_d, y_u = (r.signals[list(r.names).index(sig)] for r in (d, u))
        ref = np.sqrt(np.mean((y_d - y_u) ** 2))
        assert ref > 0
        assert math.isclose(row[f"{a}_dist_error"].iloc[0], ref, rel_tol=1e-9, abs_tol=0), a


def test_compare_refuses_bad_input(tmp_path):
    """A bad scheme, spread, draw count or tuning budget exits 2 naming it, before any run."""
    for args, words in ((("--controller", "pid,nope"), "nope"),
                        (("--spread", "m_h"), "FIELD=FRACTION"),
                        (("--draws", "-1"), "--draws"),
                        (("--tune", "3"), "--tune")):
        proc = run("compare", *args, "--out", str(tmp_path / "x"))
        assert proc.returncode == 2 and words in proc.stderr and "Traceback" not in proc.stderr


def test_tune_budget_in_evaluations_and_refused_points():
    """`tune_gains(max_evaluations=11)` evaluates exactly 11 points (the start and two generations of
    5) for the self-tuner, whose search box holds points it refuses as a configuration
    (st.kp_min above st.kp_max): those score as invalid (2e6) instead of ending the search."""
    from twinrotor.engines.tune import INVALID, tune_gains

    res = tune_gains("st-pid-afc", Config().with_overrides({"sim.duration": 4.0}),
                     disturbances=("sine",), budget=600.0, max_evaluations=11)
    assert res.evaluations == 11
    assert res.objective_best <= res.objective_start < INVALID


def test_report_tables_use_one_angle_unit(tmp_path):
    """A quick compare (pid-afc, 6 s, no Monte-Carlo plants): every column head of every table
    of compare.md that names an angle-based unit names it in degrees (deg, deg s, deg s^2,
    deg/s^3), none in rad; a cell is the table's SI value converted (IAE: degrees(rad s) to the
    3 printed digits)."""
    import re

    from twinrotor.studies.compare import _markdown

    res = compare_schemes(("pid-afc",), Config().with_overrides({"sim.duration": 6.0}), draws=0,
                          dob=False)
    lines = _markdown(res)
    heads = [l for l, nxt in zip(lines, lines[1:]) if l.startswith("|") and nxt.startswith("|---")]
    units = {u for h in heads for u in re.findall(r"\(([^()]*)\)", h)}
    assert heads and not any("rad" in u for u in units), units
    assert {"deg", "deg s", "deg s^2", "deg/s^3"} <= units, units
    head = next(h for h in heads if "ITAE" in h).strip("|").split("|")
    row = next(l for l in lines if l.startswith("| pid-afc | default | sine |")).strip("|").split("|")
    cell = row[[c.strip() for c in head].index("IAE (deg s)")]
    want = res.table[(res.table["disturbance"] == "sine") & (res.table["plant"] == "nominal")]
    pitch = float(cell.split("/")[0].split("+/-")[0])
    assert pitch == float(f"{math.degrees(want['pitch_iae'].iloc[0]):.3g}")
