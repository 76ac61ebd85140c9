"""`twinrotor compare`: the report, its figures and rows that equal what the printed commands
give (simulate, a second implementation of the runs), the equal-effort tuning on a training set
with the evaluation on a held-out set, the ranked score against an independent recomputation
of the tuning objective, figures that tell any number of schemes apart, unsettled runs never
counted as a time, and refused input."""

import json
import math
import subprocess
import sys

import numpy as np
import pandas as pd

from twinrotor.closed_loop import simulate
from twinrotor.engines.tune import POPSIZE, Protocol
from twinrotor.params import Config
from twinrotor.studies.compare import (
    BASELINE, HELD_OUT, HELD_OUT_SEEDS, TRAINING_SEEDS, Comparison, compare_schemes, tuning_budget,
    write_report,
)

SHORT = {"sim.duration": 12.0}


def run(*args):
    return subprocess.run([sys.executable, "-m", "twinrotor", *args], capture_output=True,
                          text=True)


def test_compare_report_and_rows(tmp_path):
    """`compare --draws 2 --controller pid-afc,pid-dob --no-dob-study` writes compare.md with
    the protocol, the rankings, the Pareto and step figures, and PID although not asked for; a
    nominal row's error RMS, settling time and jerk equal `simulate` with the printed (held-out,
    measurement-chain) settings (1e-12 relative); the Monte-Carlo rows count their runs (2
    draws; random: 2 x 5 seeds)."""
    out = tmp_path / "c"
    proc = run("compare", "--draws", "2", "--controller", "pid-afc,pid-dob",
               "--no-dob-study", "--set", "sim.duration=12", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    text = (out / "compare.md").read_text()
    for part in ("## Protocol", "## Ranking: disturbance rejection (nominal plant)",
                 "## Headline", "## Ranking: step response and effort", "figures/pareto.png",
                 "figures/steps.png", "## Per disturbance, monte-carlo plant",
                 "Ranked: the **default parameters** results", "| pid | ",
                 "quantum 0.08789 / 0.04395 deg", "Quanser's differentiating filter at 20 Hz",
                 "Ms <= 2", "disk margin >= 0.5", "<= 15,000 V/rad"):
        assert part in text, part
    for fig in ("pareto", "steps"):
        assert (out / "figures" / f"{fig}.png").read_bytes()[:4] == b"\x89PNG"
    res = compare_schemes(("pid-afc",), Config().with_overrides(SHORT), draws=2, dob=False)
    row = res.table[(res.table["controller"] == "pid-afc") & (res.table["disturbance"] == "sine")
                    & (res.table["plant"] == "nominal")].iloc[0]
    from twinrotor.studies.compare import _held_sets

    sets = _held_sets(res).split()
    sim = json.loads(run("simulate", "--controller", "pid-afc", "--disturbance", "sine", *sets,
                         "--set", "sim.duration=12", "--json").stdout)["metrics"]
    for key in ("pitch_error_rms", "yaw_jerk_rms", "pitch_iae"):
        assert math.isclose(row[key], sim[key], rel_tol=1e-12), key
    mc = res.table[res.table["plant"] == "monte-carlo"].set_index(["controller", "disturbance"])
    assert mc.loc[(BASELINE, "random"), "runs"] == 10 and mc.loc[(BASELINE, "sine"), "runs"] == 2
    for col in ("stable", "settled"):
        assert np.all((res.table[col] >= 0) & (res.table[col] <= 1))


def test_equal_effort_tuning_held_out_set_and_the_score(tmp_path):
    """`compare_schemes(tune=12)` with pid and pid-afc, 12 s runs, 1 draw: every scheme is tuned with the
    same effort per parameter (1 + 12 x its parameters evaluations: the first population and one
    generation, of 6 points per parameter, recorded in the report); the training and
    held-out seeds and signals are disjoint and both listed; a scheme without a feasible tuning has no tuned rows and the
    report names why. The ranked score of the tuned pid is the tuning objective (the
    disturbance-induced error) recomputed independently on the held-out nominal runs: simulate
    (the VM) one run at a time, numpy RMS of the disturbed minus the undisturbed theta and psi,
    mean over the axes, over the random seeds and over sine, pulse and random (1e-9)."""
    res = compare_schemes(("pid-afc",), Config().with_overrides(SHORT), draws=1, dob=False,
                          tune=12)
    path = write_report(res, tmp_path / "c")
    text = path.read_text()
    assert res.budget == 12 and res.ranked == "tuned"
    for c in (BASELINE, "pid-afc"):
        n, total = tuning_budget(c, 12)
        t = res.tuning[c]
        assert t["evaluations"] == total and t["population"] == POPSIZE * n, c
        assert t["generations"] == 2
        assert f"| {c} | " in text and f"| {total} | 2 x {POPSIZE * n} |" in text, c
    assert "## Equal-effort tuning" in text and "12 evaluations per tuned parameter" in text
    assert "Ranked: the **equal-effort tuned (12 evaluations per parameter)** results" in text
    # disjoint sets, both listed
    assert not set(TRAINING_SEEDS) & set(HELD_OUT_SEEDS)
    for k in HELD_OUT:
        assert res.training[k] != res.config.value(k), k
    assert "seeds 0, 1, 2" in text and "seeds 100, 101, 102, 103, 104" in text
    assert f"{res.training['disturbance.sine_frequency']:g} Hz | 0.13 Hz" in text
    seeds = set(res.runs.loc[res.runs["disturbance.kind"] == "random", "disturbance.seed"])
    assert seeds == set(HELD_OUT_SEEDS)
    for head in ("disturbance error (deg)", "| stable (%) | settled (%) |",
                 "stable, nominal (%) | settled, nominal (%)", "worst disk margin",
                 "5th percentile", "noise gain (V/rad)"):
        assert head in text, head
    for c, t in res.tuning.items():
        tuned = res.table[(res.table["variant"] == "tuned") & (res.table["controller"] == c)]
        if t["feasible"]:
            assert len(tuned)
        else:
            assert not len(tuned) and "no feasible point" in text and t["reason"] in text
    assert res.tuning[BASELINE]["feasible"]
    # the ranked score: the objective, recomputed independently on the held-out nominal runs
    cfg = res.config.with_overrides(res.tuning[BASELINE]["best"])
    calm = simulate(BASELINE, cfg.with_overrides({"disturbance.kind": "none"}))
    per_kind = []
    for kind in ("sine", "pulse", "random"):
        vals = []
        for seed in (HELD_OUT_SEEDS if kind == "random" else (0,)):
            d = simulate(BASELINE, cfg.with_overrides({"disturbance.kind": kind,
                                                       "disturbance.seed": seed}))
            vals.append(np.mean([np.sqrt(np.mean((d[s] - calm[s]) ** 2)) for s in ("theta", "psi")]))
        per_kind.append(np.mean(vals))
    assert math.isclose(res.scores[("tuned", BASELINE)], float(np.mean(per_kind)), rel_tol=1e-9)


def test_compare_refuses_bad_input(tmp_path):
    """A bad scheme, spread, draw count, tuning budget or bound exits 2 naming it, before any
    run."""
    for args, words in ((("--controller", "pid,nope"), "nope"),
                        (("--spread", "m_h"), "FIELD=FRACTION"),
                        (("--draws", "-1"), "--draws"),
                        (("--tune", "11"), "--tune"),
                        (("--max-ms", "0.5"), "--max-ms")):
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


def test_report_tables_use_one_angle_unit_and_unsettled_runs_are_no_time():
    """A quick compare (pid, 3 s runs: the step has not settled when they end, no Monte-Carlo
    plants): every column head of compare.md that names an angle-based unit names it in degrees
    (deg, deg s, deg s^2, deg/s^3), none in rad but the noise gain's V/rad (the unit of
    --max-noise-gain); a cell is the table's SI value converted (IAE:
    degrees(rad s) to the 3 printed digits); the unsettled step is 'not settled' in the
    step ranking and the per-disturbance table, never a settling time."""
    import re

    from twinrotor.studies.compare import _markdown

    res = compare_schemes(("pid",), Config().with_overrides({"sim.duration": 3.0}), draws=0,
                          dob=False)
    lines = _markdown(res)
    heads = [l for l, nxt in zip(lines, lines[1:]) if l.startswith("|") and nxt.startswith("|---")]
    units = {u for h in heads for u in re.findall(r"\(([^()]*)\)", h)}
    assert heads and not any("rad" in u for u in units - {"V/rad"}), units
    assert {"deg", "deg s", "deg s^2", "deg/s^3"} <= units, units
    head = next(h for h in heads if "ITAE" in h).strip("|").split("|")
    cols = [c.strip() for c in head]
    row = next(l for l in lines if l.startswith("| pid | default | none |")).strip("|").split("|")
    want = res.table[(res.table["disturbance"] == "none") & (res.table["plant"] == "nominal")]
    pitch = float(row[cols.index("IAE (deg s)")].split("/")[0].split("+/-")[0])
    assert pitch == float(f"{math.degrees(want['pitch_iae'].iloc[0]):.3g}")
    assert want["pitch_unsettled"].iloc[0] == 1 and want["yaw_unsettled"].iloc[0] == 1
    assert row[cols.index("settling (s)")].strip() == "not settled / not settled"
    step = next(l for l in lines if l.startswith("| pid | not settled"))
    assert "not settled (pitch, yaw)" in step


def _fake_comparison(names):
    """A Comparison of ``names`` with made-up numbers (no runs), for the figures."""
    rows = []
    for i, c in enumerate(names):
        for kind in ("none", "sine", "pulse", "random"):
            r = {"variant": "default", "controller": c, "disturbance": kind, "plant": "nominal",
                 "runs": 1, "stable": 1.0, "settled": 1.0, "diverged": 0.0}
            for a in ("pitch", "yaw"):
                r[f"{a}_dist_error"] = 1e-3 * (1 + i)
                r[f"{a}_effort_rms"] = 8.0 + 0.1 * i
            rows.append(r)
    cfg = Config()
    return Comparison(pd.DataFrame(rows), pd.DataFrame(rows), pd.DataFrame(), cfg, 0, None, 0.0)


def test_figures_tell_twelve_schemes_apart():
    """With 12 schemes, no two share a colour, a line style or a marker in the Pareto figure's
    points or in the steps figure's traces, and the legend stands outside the axes (a figure
    legend; no axes holds one)."""
    from twinrotor.studies.compare import _pareto_figure, _steps_figure
    from twinrotor.viz.plots import plt

    names = [f"scheme-{i}" for i in range(12)]
    res = _fake_comparison(names)
    fig = _pareto_figure(res)
    seen = {}
    for line in fig.axes[0].get_lines():
        if line.get_label() in names:
            seen[line.get_label()] = (str(line.get_color()), str(line.get_marker()))
    assert set(seen) == set(names)
    for k in range(2):
        assert len({v[k] for v in seen.values()}) == len(names)
    assert fig.legends and not any(a.get_legend() for a in fig.axes)
    plt.close(fig)

    t = np.arange(0.0, 6.0, 0.5)

    class FakeRun:  # what the figure reads of a run: t and the angles and references
        def __init__(self, c):
            self.t, self.y = t, np.full(t.size, 0.3 + 0.01 * names.index(c))

        def __getitem__(self, key):
            return 0 * self.y + 0.35 if key.startswith("ref") else self.y

    fig = _steps_figure(res, run=lambda c, cfg: FakeRun(c))
    seen = {ln.get_label(): (str(ln.get_color()), ln.get_linestyle(),
                             str(ln._unscaled_dash_pattern))
            for ln in fig.axes[0].get_lines() if ln.get_label() in names}
    assert set(seen) == set(names)
    assert len({v[0] for v in seen.values()}) == len(names)
    assert len({v[1:] for v in seen.values()}) == len(names)
    assert fig.legends and not any(a.get_legend() for a in fig.axes)
    plt.close(fig)


def test_protocol_applies_the_chain_only_where_unset():
    """The protocol's chain fills the keys a configuration does not set (a `--set` wins), its
    settled window is at most half the run, and --ideal-sensors leaves the sensors alone: the
    paper configuration is unchanged by it."""
    from twinrotor.rig import MEASUREMENT

    cfg = Protocol().apply(Config().with_overrides({"est.bandwidth": 50.0, "sim.duration": 6.0}))
    assert cfg.value("est.bandwidth") == 50.0 and cfg.value("sensor.model") == "encoder"
    assert cfg.value("sim.sse_window") == 3.0
    for k, v in MEASUREMENT.items():
        if k != "est.bandwidth":
            assert cfg.value(k) == v, k
    paper = Config.resolve("paper")
    ideal = Protocol(sensors=False).apply(paper)
    assert {k: v for k, v in ideal.overrides().items() if k != "sim.sse_window"} == paper.overrides()


def test_a_winner_that_breaks_the_protocol_is_said_so():
    """The lowest score whose loop breaks a robustness bound (or whose held-out runs break a
    constraint) gets a warning naming what it breaks and the lowest score that meets the
    protocol; a winner that meets it gets none (a hand-made set of scores)."""
    from types import SimpleNamespace

    from twinrotor.studies.compare import protocol_warning

    res = SimpleNamespace(ranked="tuned", scores={("tuned", "a"): 1e-3, ("tuned", "b"): 3e-3,
                                                  ("tuned", "c"): 2e-3, ("default", "b"): 1e-4},
                          margins={("tuned", "a"): {"robust_violation": {"ms": 0.4}}},
                          held_out_violation={("tuned", "c"): {"chatter": 0.1}})
    assert protocol_warning(res) == ("the lowest score, a's, breaks the protocol (ms); the lowest "
                                     "that meets it: b (rank 3)")
    res.margins = {}
    assert protocol_warning(res) == ""  # a meets it: c's broken chatter is not the winner's
    res.held_out_violation = {("tuned", "a"): {"settled": 1.0}, ("tuned", "b"): {"ms": 1.0},
                              ("tuned", "c"): {"chatter": 0.1}}
    assert protocol_warning(res).endswith("no scheme meets it")


def test_the_report_names_the_options_it_was_run_with(tmp_path, capsys):
    """The report's own command and its rerun commands carry the options that shaped it
    (--controller, --no-dob-study, --set), so that a row rerun is the row's run; an empty
    --controller is refused in one line."""
    from twinrotor.cli import main

    out = tmp_path / "c"
    assert main(["compare", "--draws", "0", "--controller", "pid", "--no-dob-study", "--set",
                 "sim.duration=2", "--out", str(out)]) == 0
    text = (out / "compare.md").read_text()
    mine = "--draws 0 --controller pid --no-dob-study --set sim.duration=2"
    assert f"Written by `twinrotor compare {mine}`" in text
    assert f"The whole report: `twinrotor compare {mine}`" in text
    assert "`twinrotor simulate --controller C --disturbance D --set sim.duration=2 " in text
    capsys.readouterr()
    assert main(["compare", "--controller", "", "--out", str(tmp_path / "d")]) == 2
    assert "--controller '': empty" in capsys.readouterr().err
