"""The command line: outputs, and refused input (exit 2, the bad value named, no traceback)."""

import json
import math
import os
import subprocess
import sys

import pytest

from twinrotor.closed_loop import simulate


def run(*args):
    return subprocess.run([sys.executable, "-m", "twinrotor", *args], capture_output=True,
                          text=True)


def test_simulate_json_matches_api():
    """--json prints {metrics, units, run, warnings}: the metrics are the API's flat record, the
    same keys and units as the sweep columns (1e-12), the steady-state error in rad in both."""
    proc = run("simulate", "--controller", "pid-afc-il", "--disturbance", "pulse",
               "--duration", "6", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    api = simulate("pid-afc-il", {"disturbance.kind": "pulse", "sim.duration": 6.0},
                   log=False).metrics
    from twinrotor.metrics import column_units, metric_columns

    assert list(out["metrics"]) == list(metric_columns()) == list(api)
    for key, v in api.items():
        if isinstance(v, float) and math.isnan(v):
            assert out["metrics"][key] is None
        else:
            assert out["metrics"][key] == pytest.approx(v, rel=1e-12)
    assert out["units"] == column_units() and out["units"]["pitch_steady_state_error"] == "rad"
    assert out["run"]["diverged"] is False


def test_simulate_plot_and_csv(tmp_path):
    """--plot writes a PNG and --out a CSV whose header names signals with units and whose rows are the samples."""
    png, csv = tmp_path / "fig.png", tmp_path / "run.csv"
    proc = run("simulate", "--controller", "st-pid-afc", "--disturbance", "sine", "--duration", "2",
               "--plot", str(png), "--out", str(csv))
    assert proc.returncode == 0, proc.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    lines = [l for l in csv.read_text().splitlines() if not l.startswith("# ")]  # provenance
    assert lines[0].startswith("t [s],theta [rad],psi [rad]")
    assert len(lines) == 1 + 2000


def test_csv_rows_are_numpys_savetxt_bytes(tmp_path):
    """The CSV writer's rows equal np.savetxt(fmt="%.10g") byte for byte on values that exercise
    every branch: magnitudes 1e-15 .. 1e15, integers, short decimals, rounding ties and carries at
    ten digits (9.9999999995, 1234567890.5), powers of ten across the exponent range, subnormals,
    +-0, nan and +-inf."""
    import io

    import numpy as np

    from twinrotor.result import csv_rows

    rng = np.random.default_rng(7)
    n = 40_000
    special = [0.0, -0.0, np.nan, -np.nan, np.inf, -np.inf, 5e-324, 1e-320, 1e300, -1e305,
               1.7976931348623157e308, 9.9999999995, 9.99999999949, 0.00099999999995, 1e-4,
               9.9999999999e-5, 1e-5, 1234567890.5, 1234567891.5, 9999999999.5, 1e9, 1e10,
               123456789012.0, 0.5, 2.5e-5, -1e100, 1e-100]
    values = np.concatenate([rng.standard_normal(n) * 10.0 ** rng.integers(-15, 16, n),
                             np.round(rng.standard_normal(n) * 1000, 3),
                             rng.integers(-10**11, 10**11, n).astype(float),
                             10.0 ** np.arange(-310, 308, 0.37), special])
    X = values[: values.size // 7 * 7].reshape(-1, 7)
    ref = io.BytesIO()
    np.savetxt(ref, X, fmt="%.10g", delimiter=",")
    assert csv_rows(X) == ref.getvalue()
    assert csv_rows(np.array(special).reshape(-1, 1)) == "".join(
        "%.10g\n" % x for x in special).encode()
    assert csv_rows(np.zeros((3, 0))) == b"\n\n\n"
    for bad in (np.array([[1 + 2j]]), np.array([["1.5"]]), np.array([[None]])):
        with pytest.raises(TypeError, match="real numbers"):
            csv_rows(bad)
    # write_csv: a block of rows at a time, to a path, a .gz path or an open text file, then
    # the trailer: the rows and the SHA-256 (hashlib's of the text above it)
    import gzip
    import hashlib

    from twinrotor.result import write_csv

    cols = list(X[:5000].T)
    text = "# head\na,b,c,d,e,f,g\n" + ref.getvalue().decode()[:len(csv_rows(X[:5000]))]
    text += f"# end of twinrotor log: 5000 rows, sha256 {hashlib.sha256(text.encode()).hexdigest()}\n"
    plain, packed, buf = tmp_path / "a.csv", tmp_path / "a.csv.gz", io.StringIO()
    for target in (plain, packed, buf):
        write_csv(target, "# head\na,b,c,d,e,f,g", cols)
    assert plain.read_text() == gzip.decompress(packed.read_bytes()).decode() == buf.getvalue() \
        == text


def test_list_params_shows_keys_with_units():
    """--list-params lists at least afc.inertia_scale, disturbance.gain and plant fields, with units."""
    proc = run("simulate", "--list-params")
    assert proc.returncode == 0
    text = proc.stdout
    for key, unit in (("afc.inertia_scale", "[-]"), ("disturbance.gain", "[N m]"),
                      ("plant.m_h", "[kg]"), ("pid.kp_pitch", "[V/rad]")):
        line = next(l for l in text.splitlines() if l.startswith(key + " "))
        assert unit in line


@pytest.mark.parametrize("args, needle", [
    (["--controller", "lqr"], "pid-afc-il"),
    (["--disturbance", "gust"], "random"),
    (["--set", "afc.nope=1"], "afc.inertia_scale"),
    (["--set", "nope.x=1"], "disturbance"),
    (["--set", "plant.mass=1"], "plant.m_h"),
    (["--set", "pid.kp_pitch=abc"], "pid.kp_pitch"),
    (["--set", "pid.derivative=both"], "measurement"),
    (["--dt", "0"], "sim.dt"),
    (["--dt", "-0.001"], "sim.dt"),
    (["--duration", "-3"], "sim.duration"),
    (["--duration", "1.0005"], "whole number"),
    (["--set", "plant.m_h=-2"], "plant.m_h"),
    (["--disturbance", "array"], "array"),
])
def test_bad_input_exits_2(args, needle):
    """Each refused input exits 2 with a message naming the value and the valid ones, no traceback."""
    proc = run("simulate", *args)
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert needle in proc.stderr
    assert "Traceback" not in proc.stderr


def test_unwritable_output_exits_2(tmp_path):
    """An output path in a read-only directory is refused with exit 2."""
    if os.geteuid() == 0:
        target = "/proc/forbidden/run.csv"
    else:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        target = str(ro / "run.csv")
    proc = run("simulate", "--duration", "1", "--out", target)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr


def test_diverged_run_reported_with_time():
    """A blown-up run prints DIVERGED with its time and exits 1; --json has null metrics, no NaN."""
    args = ["simulate", "--duration", "2", "--set", "afc.inertia_scale=3", "--set",
            "plant.u_p_max=1e12", "--set", "plant.u_y_max=1e12"]
    proc = run(*args)
    assert proc.returncode == 1 and "DIVERGED at t =" in proc.stdout
    proc = run(*args, "--json")
    out = json.loads(proc.stdout)
    assert out["metrics"]["pitch_settling_time"] is None and out["run"]["diverged"] is True
    assert 0 < out["run"]["t_diverged_s"] < 2
    assert "NaN" not in proc.stdout


def test_disturbance_file(tmp_path):
    """--disturbance-file feeds a user signal (CSV, one value per sample) as kind array."""
    path = tmp_path / "w.csv"
    path.write_text("\n".join("5.0" if k > 500 else "0.0" for k in range(1000)))
    proc = run("simulate", "--controller", "pid", "--duration", "1", "--disturbance-file",
               str(path), "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["run"]["disturbance"] == "array"
    bad = tmp_path / "short.csv"
    bad.write_text("1.0\n2.0\n")
    proc = run("simulate", "--duration", "1", "--disturbance-file", str(bad))
    assert proc.returncode == 2 and "samples" in proc.stderr


def _main(capsys, *argv):
    from twinrotor.cli import main

    rc = main([str(a) for a in argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_angle_values_take_deg_and_rad_suffixes(capsys):
    """`--set sim.ref_pitch=20deg` runs the run of `0.3490658503988659` (the reference and the
    digest equal, 1e-15; radians(20) by the math library), `0.35rad` is 0.35; a rate takes
    deg/s, a schedule's values deg; --theta0 reads a bare number as degrees and 20deg, 0.35rad in
    their units (1e-15)."""
    from twinrotor.cli.margins import _theta0_arg
    from twinrotor.params import Config, parse_assignments

    runs = {}
    for text in ("20deg", "0.3490658503988659", "20 deg"):
        rc, out, err = _main(capsys, "simulate", "--controller", "pid", "--duration", "0.5",
                             "--set", f"sim.ref_pitch={text}", "--json")
        assert rc == 0, err
        runs[text] = json.loads(out)
    refs = [r["run"]["reference_rad"][0] for r in runs.values()]
    assert all(abs(r - math.radians(20)) <= 1e-15 for r in refs)
    assert len({r["provenance"]["digest"] for r in runs.values()}) == 1
    assert parse_assignments(["sim.ref_pitch=0.35rad"])["sim.ref_pitch"] == 0.35
    got = parse_assignments(["ref.rate_max_pitch=30deg/s", "ref.schedule_pitch=0:5deg,5:0.3",
                             "plant.theta_max=40deg"])
    assert abs(got["ref.rate_max_pitch"] - math.radians(30)) <= 1e-15
    assert got["ref.schedule_pitch"] == ((0.0, math.radians(5)), (5.0, 0.3))
    assert abs(got["plant.theta_max"] - math.radians(40)) <= 1e-15
    cfg = Config()
    for text, want in (("20", math.radians(20)), ("20deg", math.radians(20)), ("0.35rad", 0.35),
                       ("-5 deg", math.radians(-5))):
        assert abs(_theta0_arg(text, cfg) - want) <= 1e-15, text


@pytest.mark.parametrize("argv, needles", [
    (["simulate", "--set", "sim.dt=1deg"], ("sim.dt", "in s", "valid")),
    (["simulate", "--set", "pid.kp_pitch=5deg"], ("pid.kp_pitch", "V/rad", "valid")),
    (["simulate", "--set", "perturb.J_p=0.1deg"], ("perturb.J_p", "no unit suffix")),
    (["simulate", "--set", "sim.ref_pitch=20degs"], ("sim.ref_pitch", "in rad", "rad, deg")),
    (["simulate", "--set", "ref.rate_max_pitch=30deg"], ("ref.rate_max_pitch", "rad/s",
                                                          "rad/s, deg/s")),
    (["sweep", "--axis", "sim.ref_pitch=10deg,5volt", "--out", "/nonexistent/x"],
     ("sim.ref_pitch", "'volt'", "deg")),
    (["margins", "--theta0", "20degs"], ("--theta0", "deg or rad", "ref-mean")),
    (["margins", "--step", "1volt"], ("--step", "deg or rad")),
])
def test_unit_suffix_refused_in_one_line(capsys, argv, needles):
    """A unit that does not fit the parameter: exit 2, one line naming the key, its unit and the
    valid suffixes, no traceback."""
    rc, out, err = _main(capsys, *argv)
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert all(n in lines[0] for n in needles), (needles, lines[0])


def test_seeds_text_prints_mean_and_sd(capsys):
    """`simulate --seeds 3` in text prints each metric's sd over the seeds beside its mean: the
    numbers of --json's metrics and metrics_sd (to the printed 5 and 3 digits)."""
    base = ["simulate", "--controller", "pid", "--disturbance", "random", "--seeds", "3",
            "--duration", "1"]
    rc, text, err = _main(capsys, *base)
    assert rc == 0, err
    rc, out, err = _main(capsys, *base, "--json")
    data = json.loads(out)
    assert "mean and sd over seeds 0-2" in text
    line = next(l for l in text.splitlines() if l.startswith("overshoot [%]")).split()
    mp, sp, my, sy = (float(x) for x in line[2:6])
    m, sd = data["metrics"], data["metrics_sd"]
    assert sd["pitch_overshoot"] > 0 and sd["yaw_overshoot"] > 0
    assert (mp, my) == (float(f"{m['pitch_overshoot']:.5g}"), float(f"{m['yaw_overshoot']:.5g}"))
    assert (sp, sy) == (float(f"{sd['pitch_overshoot']:.3g}"), float(f"{sd['yaw_overshoot']:.3g}"))


def _table(text):
    """The lines of the metrics table of ``simulate``'s text: from the header to the last row."""
    lines = text.splitlines()
    i = next(k for k, l in enumerate(lines) if l.startswith("metric "))
    j = next((k for k in range(i, len(lines))
              if lines[k].startswith(("(", "jerk_rms:", "note:", "warning:"))), len(lines))
    return lines[i:j]


def test_simulate_prints_the_metrics_of_its_reference(capsys):
    """A step run prints the single-step metrics and no tracking metric; a sine reference the
    tracking metrics and no single-step one; ``--all-metrics`` every per-axis output of the
    metric registry. The title says "no disturbance" (not "none disturbance"), and every row of
    the table ends at the same column (right-aligned numbers)."""
    from twinrotor.metrics import metric_units

    rc, step, err = _main(capsys, "simulate", "--controller", "pid", "--duration", "1")
    assert rc == 0, err
    assert step.splitlines()[0] == "pid, no disturbance, step reference, 1 s at dt = 0.001 s"
    rows = _table(step)
    names = {l.split(" [")[0] for l in rows[1:]}
    assert {"settling_time", "overshoot", "iae"} <= names and not names & {"track_rms",
                                                                           "track_max"}
    assert len({len(l) for l in rows}) == 1, rows
    rc, sine, err = _main(capsys, "simulate", "--controller", "pid", "--duration", "1",
                          "--reference", "sine", "--disturbance", "pulse")
    assert rc == 0, err
    assert sine.splitlines()[0].startswith("pid, pulse disturbance, sine reference")
    names = {l.split(" [")[0] for l in _table(sine)[1:]}
    assert "track_rms" in names and not names & {"settling_time", "overshoot", "peak_time"}
    assert "--all-metrics adds the single-step metrics" in sine
    rc, every, err = _main(capsys, "simulate", "--controller", "pid", "--duration", "1",
                           "--reference", "sine", "--all-metrics")
    rows = _table(every)
    names = {l.split(" [")[0] for l in rows[1:]}
    assert set(metric_units()) - {"settled", "diverged", "t_diverged",
                                  "solver_unconverged_fraction"} <= names
    assert len({len(l) for l in rows}) == 1


def test_text_table_aligns_any_name_length():
    """text_table: every column as wide as its widest cell (a 40-character name included),
    numbers right-aligned to one column end, names left-aligned from the margin."""
    from twinrotor.text import text_table

    long = "x" * 40
    out = text_table([("a", "1.5"), (long, "-12.25")], header=("name", "value")).splitlines()
    assert out == ["name" + " " * 36 + "   value", "a" + " " * 39 + "     1.5",
                   long + "  -12.25"]
