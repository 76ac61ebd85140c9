"""`twinrotor compare`: the report, its figures and rows that equal what the printed commands
give (simulate, a second implementation of the runs), and refused input."""

import json
import math
import subprocess
import sys

import numpy as np

from twinrotor.compare import compare


def run(*args):
    return subprocess.run([sys.executable, "-m", "twinrotor", *args], capture_output=True,
                          text=True)


def test_compare_report_and_rows(tmp_path):
    """`compare --draws 2 --controller pid,pid-afc,pid-dob --no-dob-study` writes compare.md with
    the ranking, the Pareto and step figures; a nominal row's error RMS and settling time equal
    `simulate` with the printed settings (1e-12 relative); the Monte-Carlo rows count their runs
    (2 draws; random: 2 x 5 seeds)."""
    out = tmp_path / "c"
    proc = run("compare", "--draws", "2", "--controller", "pid,pid-afc,pid-dob",
               "--no-dob-study", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    text = (out / "compare.md").read_text()
    for part in ("## Ranking (nominal plant)", "## Headline", "figures/pareto.png",
                 "figures/steps.png", "## Per disturbance, monte-carlo plant"):
        assert part in text, part
    for fig in ("pareto", "steps"):
        assert (out / "figures" / f"{fig}.png").read_bytes()[:4] == b"\x89PNG"
    res = compare(draws=2, schemes=("pid", "pid-afc"), dob=False)
    row = res.table[(res.table["controller"] == "pid-afc") & (res.table["disturbance"] == "sine")
                    & (res.table["plant"] == "nominal")].iloc[0]
    sim = json.loads(run("simulate", "--controller", "pid-afc", "--disturbance", "sine", "--set",
                         "metrics.jerk_bandwidth=20", "--set", "metrics.error_t0=5",
                         "--json").stdout)["metrics"]
    for key in ("pitch_error_rms", "yaw_settling_time", "yaw_jerk_rms"):
        assert math.isclose(row[key], sim[key], rel_tol=1e-12), key
    mc = res.table[res.table["plant"] == "monte-carlo"].set_index(["controller", "disturbance"])
    assert mc.loc[("pid", "random"), "runs"] == 10 and mc.loc[("pid", "sine"), "runs"] == 2
    assert np.all((res.table["stable_settled"] >= 0) & (res.table["stable_settled"] <= 1))


def test_compare_refuses_bad_input(tmp_path):
    """A bad scheme, spread or draw count exits 2 naming it, before any run."""
    for args, words in ((("--controller", "pid,nope"), "nope"),
                        (("--spread", "m_h"), "FIELD=FRACTION"),
                        (("--draws", "-1"), "--draws")):
        proc = run("compare", *args, "--out", str(tmp_path / "x"))
        assert proc.returncode == 2 and words in proc.stderr and "Traceback" not in proc.stderr
