"""`--config paper` and the named configurations: the committed report's cells recomputed by
`twinrotor simulate --config paper`, configuration files, `--seeds` against separate runs, the
self-tuner's per-axis ranges, and the zero-delay AFC's jerk below PID's."""

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from twinrotor import paper
from twinrotor.closed_loop import simulate
from twinrotor.errors import TwinrotorInputError
from twinrotor.params import NAMED_CONFIGS, Config
from twinrotor.studies.reproduce import _fmt

REPORT = Path(__file__).resolve().parents[1] / "reports" / "paper" / "report.md"
_TABLE_METRICS = ("settling_time", "overshoot", "peak_time", "steady_state_error")


def run(*args):
    return subprocess.run([sys.executable, "-m", "twinrotor", *args], capture_output=True,
                          text=True)


def _simulate_json(*args):
    proc = run("simulate", *args, "--json")
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def _report_cells(axis, kind, scheme):
    """The 'ours' values of one row of Table 5 (pitch) or 6 (yaw) of the committed report."""
    heading = "## Table 5: pitch" if axis == "pitch" else "## Table 6: yaw"
    section = REPORT.read_text().split(heading)[1].split("\n## ")[0]
    block = section.split(f"**{kind} disturbance**")[1].split("\n**")[0]
    for line in block.splitlines():
        if line.startswith(f"| {scheme} |"):
            return [c.split(" / ")[1].split(" (")[0].strip() for c in line.split("|")[2:6]]
    raise AssertionError(f"no row {scheme} under {kind} in {heading}")


@pytest.mark.parametrize("controller,kind,label", [("pid-afc", "sine", "PID-AFC"),
                                                    ("st-pid-afc", "pulse", "ST-PID-AFC")])
def test_config_paper_reproduces_the_report_cells(controller, kind, label):
    """`simulate --config paper --controller C --disturbance D --json` equals the committed
    report's cells of C under D on both axes, to the printed precision (the report is written by
    the compiled sweep, simulate runs one closed loop)."""
    out = _simulate_json("--config", "paper", "--controller", controller, "--disturbance", kind)
    for axis in ("pitch", "yaw"):
        ours = [_fmt(out["metrics"][f"{axis}_{m}"]) for m in _TABLE_METRICS]
        assert ours == _report_cells(axis, kind, label), axis


def test_config_paper_seeds_reproduce_the_random_cells_and_the_jerk_table():
    """`--seeds 10` under the random disturbance equals the report's random PID-AFC-IL cells (the
    mean over seeds 0-9), and its band-limited jerk the Table 7/8 cell 'mean +/- sd'."""
    out = _simulate_json("--config", "paper", "--controller", "pid-afc-il", "--disturbance",
                         "random", "--seeds", "10")
    m, sd = out["metrics"], out["metrics_sd"]
    for axis in ("pitch", "yaw"):
        ours = [_fmt(m[f"{axis}_{k}"]) for k in _TABLE_METRICS]
        assert ours == _report_cells(axis, "random", "PID-AFC-IL"), axis
    text = REPORT.read_text()
    row = next(line for line in text.splitlines()
               if line.startswith("| random | PID-AFC-IL with disturbance |"))
    cells = row.split("|")[3:5]
    for axis, cell in zip(("pitch", "yaw"), cells):
        band = cell.split(" / ")[2].strip()
        assert band == f"{_fmt(m[f'{axis}_jerk_rms'])} +/- {_fmt(sd[f'{axis}_jerk_rms'])}", axis


def test_seeds_mean_equals_separate_runs():
    """`simulate --seeds 3` (compiled sweep) gives the mean and sd of three separate runs of the
    CasADi loop with seeds 0, 1, 2 (1e-9 relative)."""
    out = _simulate_json("--controller", "pid-afc", "--disturbance", "random", "--seeds", "3",
                         "--duration", "5")
    runs = [simulate("pid-afc", {"disturbance.kind": "random", "disturbance.seed": s,
                                 "sim.duration": 5.0}, log=False).metrics for s in range(3)]
    for key in ("pitch_overshoot", "yaw_settling_time", "pitch_jerk_rms", "yaw_iae"):
        vals = np.array([r[key] for r in runs], dtype=float)
        assert out["metrics"][key] == pytest.approx(vals.mean(), rel=1e-9), key
        assert out["metrics_sd"][key] == pytest.approx(vals.std(ddof=1), rel=1e-9, abs=1e-12), key
    assert out["run"]["seeds"] == 3


def test_seeds_refused_where_meaningless():
    """--seeds with a seed-free disturbance or below 1: exit 2, the reason named, no traceback."""
    for args, words in ((("--disturbance", "sine", "--seeds", "3"), "does not depend on the seed"),
                        (("--disturbance", "random", "--seeds", "0"), "at least 1")):
        proc = run("simulate", "--controller", "pid", *args)
        assert proc.returncode == 2 and words in proc.stderr, proc.stderr
        assert "Traceback" not in proc.stderr


def test_named_configurations():
    """Config.paper() holds every value of twinrotor.paper.PAPER_CONFIG and nothing else; the
    variants differ from it only in their named keys; the default configuration is the library's
    defaults; an unknown name is refused with the valid names."""
    cfg = Config.paper()
    assert cfg.overrides() == pytest.approx(paper.PAPER_CONFIG)
    assert Config.named("default").overrides() == {}
    for name, values in paper.PAPER_VARIANTS.items():
        diff = {k: v for k, v in Config.named(name).overrides().items()
                if cfg.overrides().get(k) != v}
        assert set(diff) <= set(values) and diff, name
    with pytest.raises(TwinrotorInputError, match="unknown configuration 'papr'.*paper"):
        Config.named("papr")
    assert set(NAMED_CONFIGS) >= {"default", "paper"}


def test_config_file_round_trip_and_base(tmp_path):
    """Config.save then Config.load gives the same configuration (every override, the plant, the
    perturbation), and its closed loop the same parameter vector; a file with `base = "paper"`
    applies the paper's configuration first; bad keys are named (CLI: exit 2)."""
    from twinrotor.closed_loop import closed_loop

    cfg = Config.paper().with_overrides({"disturbance.kind": "pulse", "plant.K_pp": 0.2,
                                         "perturb.J_p": 1.1, "sim.duration": 4.0})
    path = tmp_path / "mine.toml"
    cfg.save(path)
    back = Config.load(path)
    assert back.overrides() == cfg.overrides()
    a, b = closed_loop("pid-afc-il", cfg), closed_loop("pid-afc-il", back)
    assert np.array_equal(a.vector(cfg), b.vector(back))
    (tmp_path / "based.toml").write_text('[config]\nbase = "paper"\n"pid.k_ff" = 1.0\n')
    assert Config.load(tmp_path / "based.toml").overrides() == \
        Config.paper().with_overrides({"pid.k_ff": 1.0}).overrides()
    (tmp_path / "bad.toml").write_text('[config]\n"pid.kp_pich" = 1.0\n')
    with pytest.raises(TwinrotorInputError, match="pid.kp_pich"):
        Config.load(tmp_path / "bad.toml")
    proc = run("simulate", "--config", str(tmp_path / "bad.toml"), "--duration", "1")
    assert proc.returncode == 2 and "pid.kp_pich" in proc.stderr and "Traceback" not in proc.stderr
    proc = run("simulate", "--config", "nonsense", "--duration", "1")
    assert proc.returncode == 2 and "paper" in proc.stderr


def test_self_tuner_ranges_are_per_axis():
    """With equal lower and upper levels on yaw (1.3 x Table 4's Kp, 0.9 x its Kd) the logged yaw
    gains are exactly those (1e-12) whatever the fuzzy table says, while pitch keeps scheduling
    (its Kp moves by more than 10 % over the run)."""
    cfg = Config().with_overrides({"st.kp_min_yaw": 1.3, "st.kp_max_yaw": 1.3,
                                   "st.kd_min_yaw": 0.9, "st.kd_max_yaw": 0.9,
                                   "sim.duration": 3.0, "disturbance.kind": "pulse"})
    tr = simulate("st-pid-afc", cfg)
    kp4, kd4 = cfg.value("pid.kp_yaw"), cfg.value("pid.kd_yaw")
    assert np.max(np.abs(tr["kp_psi"] - 1.3 * kp4)) <= 1e-12 * kp4
    assert np.max(np.abs(tr["kd_psi"] - 0.9 * kd4)) <= 1e-12 * kd4
    kp = tr["kp_theta"]
    assert (kp.max() - kp.min()) > 0.1 * cfg.value("pid.kp_pitch")
    with pytest.raises(TwinrotorInputError, match="st.kp_min_pitch must not exceed st.kp_max_pitch"):
        simulate("st-pid-afc", {"st.kp_min_pitch": 2.0, "st.kp_max_pitch": 1.0})


def test_zero_delay_afc_jerk_below_pid_at_50_hz():
    """`simulate --controller pid-afc-il --disturbance pulse --set afc.delay=0 --set
    metrics.jerk_bandwidth=50` gives a jerk RMS below PID's under the same settings, on both axes
    (measured: about a fifth of PID's)."""
    sets = ("--disturbance", "pulse", "--set", "afc.delay=0", "--set", "metrics.jerk_bandwidth=50")
    il = _simulate_json("--controller", "pid-afc-il", *sets)["metrics"]
    pid = _simulate_json("--controller", "pid", *sets)["metrics"]
    for axis in ("pitch", "yaw"):
        assert math.isfinite(il[f"{axis}_jerk_rms"])
        assert il[f"{axis}_jerk_rms"] < pid[f"{axis}_jerk_rms"], axis


def test_report_states_its_jerk_bandwidth_and_conclusion():
    """The committed report names the jerk bandwidth of every jerk table, shows the convergence
    table at 1, 0.5, 0.25 and 0.1 ms (and 0.05) with the band-limited change below 5 % from 0.25 to
    0.1 ms and the per-sample one above 20 %, and carries the conclusion; it holds no timing line."""
    text = REPORT.read_text()
    conv = text.split("**1. The per-sample jerk has no limit")[1].split("**2.")[0]
    rows = [line.split("|")[1:-1] for line in conv.splitlines() if line.startswith("| ")]
    head = [c.strip() for c in rows[0]]
    assert "dt = 0.1 ms" in head
    col = head.index("change 0.25 -> 0.1 ms")
    checked = 0
    for cells in rows[1:]:
        case, jerk = cells[0].strip(), cells[1].strip()
        changes = [abs(float(x)) for x in re.findall(r"([+-][0-9.]+) %", cells[col])]
        assert len(changes) == 2, cells
        if jerk.endswith("Hz"):
            assert max(changes) < 5.05, cells  # printed to 0.1 %
            checked += 1
        elif "delay 0" not in case:  # a one-sample-late AFC or none: no limit
            assert min(changes) > 20.0, cells
            checked += 1
    assert checked >= 5
    assert f"band-limited at {paper.PAPER_CONFIG['metrics.jerk_bandwidth']:g} Hz" in text
    assert "**4. Conclusion.**" in text
    assert not re.search(r"\b\d+ s\)\s*$", text, re.M)  # no "(87 s)" run time
