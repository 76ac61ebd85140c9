"""`twinrotor reproduce`: the report in --quick form, and the calibration against a known gain."""

import copy
import re
import subprocess
import sys

import pytest

from twinrotor import paper
from twinrotor.studies.reproduce import calibrate
from twinrotor.engines.sweep import Sweep, run_sweep


def test_reproduce_quick_writes_report(tmp_path):
    """`reproduce --quick` writes report.md with Tables 5-8, the jerk study and every figure; the
    PID-AFC rows are within 15 % of the paper; a second run into the same directory rewrites
    every file byte for byte (nothing run-dependent in the report or the figures)."""
    out = tmp_path / "rep"
    proc = subprocess.run([sys.executable, "-m", "twinrotor", "reproduce", "--quick", "--out",
                           str(out)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert f"report written to {out / 'report.md'}" in proc.stdout
    text = (out / "report.md").read_text()
    for heading in ("## Table 5: pitch", "## Table 6: yaw", "## Tables 7 and 8: body jerk",
                    "## Calibration of the disturbance gain", "## Explanations",
                    "## The jerk claim examined", "## Fits of the AFC's inertia"):
        assert heading in text
    for name in ("fig10_disturbances", "fig11_sine", "fig12_pulse", "fig13_random",
                 "fig14_jerk_pulse", "fig15_jerk_random", "calibration", "learning", "jerk_map"):
        png = out / "figures" / f"{name}.png"
        assert png.read_bytes()[:4] == b"\x89PNG", name
        assert f"figures/{name}.png" in text
    worst = float(re.search(r"PID-AFC rows: largest difference ([0-9.]+) %", proc.stdout).group(1))
    assert worst <= 15.0
    # every PID-AFC cell of the metrics that the criterion names carries no explanation letter
    for line in text.splitlines():
        if line.startswith("| PID-AFC |"):
            cells = line.split("|")[2:5]
            assert not any("**" in c for c in cells), line
    first = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    proc = subprocess.run([sys.executable, "-m", "twinrotor", "reproduce", "--quick", "--out",
                           str(out)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    second = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert second.keys() == first.keys()
    assert [p.name for p in first if first[p] != second[p]] == []


def test_calibration_recovers_a_known_gain():
    """Fitting a target made by the simulator itself at known gains (0.05, 0.12 N m, k_ff = 0) recovers them within 15 %."""
    truth = {"pitch": 0.05, "yaw": 0.12}
    sw = Sweep(axes=(("controller", ("pid",)), ("disturbance.kind", paper.DISTURBANCES),
                     ("disturbance.seed", tuple(range(10)))),
               base=("pid.k_ff=0", f"disturbance.gain_pitch={truth['pitch']}",
                     f"disturbance.gain_yaw={truth['yaw']}"))
    df = run_sweep(sw, progress=False)
    df = df[(df["disturbance.kind"] == "random") | (df["disturbance.seed"] == 0)]
    target = copy.deepcopy(paper.TABLE_5_6)
    for axis in ("pitch", "yaw"):
        for kind in paper.DISTURBANCES:
            g = df[df["disturbance.kind"] == kind]
            target[axis][kind]["pid"] = tuple(float(g[f"{axis}_{m}"].mean())
                                              for m in paper.METRICS)
    cal = calibrate(quick=False, target=target)
    assert cal.k_ff == 0.0
    assert cal.gain_pitch == pytest.approx(truth["pitch"], rel=0.15)
    assert cal.gain_yaw == pytest.approx(truth["yaw"], rel=0.15)
