"""Logs in: CSV (simulate --out too), Parquet, QUARC .mat, and the refusal of bad data (one line,
exit 2, nothing written) or a warning where the run goes on."""

import subprocess
import sys
import warnings

import numpy as np
import pandas as pd
import pytest

from twinrotor.cli import main
from twinrotor.closed_loop import simulate
from twinrotor.errors import TwinrotorInputError
from twinrotor.ident.logs import Log, check_log, parse_columns, read_logs

COLS = ["t", "u_theta", "u_psi", "theta", "psi", "r_theta", "r_psi"]


@pytest.fixture(scope="module")
def table():
    """A clean 1.5 s log (ideal sensors, small steps: no voltage at its limit) as a DataFrame."""
    res = simulate("pid", {"sim.duration": 1.5, "sim.ref_pitch": 0.05, "sim.ref_yaw": 0.05})
    log = Log.from_result(res)
    assert np.max(np.abs(log.u[:, 0])) < 24 and np.max(np.abs(log.u[:, 1])) < 15
    return pd.DataFrame(np.column_stack([log.t, log.u, log.y, log.r]), columns=COLS)


def _csv(df, path, comments=()):
    text = "".join(f"# {c}\n" for c in comments) + df.to_csv(index=False, float_format="%.10g")
    path.write_text(text)
    return path


def _replay(capsys, *args):
    status = main(["replay", *map(str, args)])
    out = capsys.readouterr()
    return status, out.out, out.err


def test_simulate_out_csv_reads_as_the_run_to_the_printed_digits(tmp_path):
    """A CSV of `simulate --out` (`# ` provenance lines before its header, its trailer after
    the rows) is a log: u and the *measured* angles (theta_meas, psi_meas: encoders, which
    differ from theta, psi) are the run's values as printed (%.10g), exactly; t is k dt; r from
    ref_theta, ref_psi."""
    out = tmp_path / "run.csv"
    proc = subprocess.run([sys.executable, "-m", "twinrotor", "simulate", "--controller", "pid",
                           "--rig", "quanser", "--duration", "1", "--out", str(out)],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert out.read_text().startswith("# twinrotor ")  # its provenance lines, then the header
    res = simulate("pid", __import__("twinrotor.params", fromlist=["Config"]).Config.rig(
        "quanser").with_overrides({"sim.duration": 1.0}))
    (log,) = read_logs([out], plant=res.config.true_plant())

    def printed(a):
        return np.array([float(f"{v:.10g}") for v in a])

    for j, name in enumerate(("u_theta", "u_psi")):
        assert np.array_equal(log.u[:, j], printed(res[name]))
    for j, name in enumerate(("theta_meas", "psi_meas")):
        assert np.array_equal(log.y[:, j], printed(res[name]))
    assert not np.array_equal(log.y[:, 0], printed(res["theta"]))  # the encoders, not the truth
    assert np.array_equal(log.r[:, 0], printed(res["ref_theta"]))
    assert log.dt == 0.001 and np.allclose(log.t, np.arange(log.n) * 1e-3, rtol=0, atol=1e-12)


def test_units_in_brackets_extra_columns_comments_and_column_map(tmp_path, table):
    """'t [s]' headers, ignored extra columns, '#' comments, and --columns mapping other names
    give the same log as the plain header."""
    plain = _csv(table, tmp_path / "plain.csv")
    df = table.rename(columns={"t": "time [s]", "theta": "pitch [rad]", "u_psi": "u_psi [V]"})
    df["extra [-]"] = 1.0
    mapped = _csv(df, tmp_path / "mapped.csv", ["from the rig", "second comment"])
    (a,) = read_logs([plain])
    (b,) = read_logs([mapped], columns=parse_columns("t=time,theta=pitch"))
    assert np.array_equal(a.u, b.u) and np.array_equal(a.y, b.y) and np.array_equal(a.t, b.t)
    assert a.name == "plain.csv" and b.name == "mapped.csv" and a.digest != b.digest
    with pytest.raises(TwinrotorInputError, match="unknown name 'pitch'"):
        parse_columns("pitch=theta")


def test_parquet_and_mat_give_the_csv_log(tmp_path, table):
    """The same data as Parquet, and as a QUARC To File matrix (rows t, signals; any --rows
    order), read to the table's arrays (bit for bit: both formats store doubles)."""
    import scipy.io

    ref = Log(table["t"].to_numpy(), table[["u_theta", "u_psi"]].to_numpy(),
              table[["theta", "psi"]].to_numpy())
    table.to_parquet(tmp_path / "a.parquet")
    pq = read_logs(tmp_path / "a.parquet")[0]
    m = table[["t", "u_theta", "u_psi", "theta", "psi"]].to_numpy().T
    scipy.io.savemat(tmp_path / "a.mat", {"heli": m})
    mat = read_logs(tmp_path / "a.mat")[0]
    rows = ("t", "theta", "psi", "u_theta", "u_psi")
    scipy.io.savemat(tmp_path / "b.mat", {"heli": table[list(rows)].to_numpy().T})
    mat2 = read_logs(tmp_path / "b.mat", rows=rows)[0]
    for log in (pq, mat, mat2):
        assert np.array_equal(log.u, ref.u) and np.array_equal(log.y, ref.y)
    assert mat.r is None and pq.r is not None
    scipy.io.savemat(tmp_path / "c.mat", {"heli": m[:4]})
    with pytest.raises(TwinrotorInputError, match="has 4 rows"):
        read_logs(tmp_path / "c.mat")
    scipy.io.savemat(tmp_path / "d.mat", {"x": m, "y": m})
    with pytest.raises(TwinrotorInputError, match="expected one numeric matrix, found 2|found 2"):
        read_logs(tmp_path / "d.mat")


def _bad(table, what):
    """A copy of the table with one defect."""
    df = table.copy()
    if what == "backwards":
        df.loc[100, "t"] = df.loc[98, "t"]
    elif what == "duplicate":
        df.loc[100, "t"] = df.loc[99, "t"]
    elif what == "nan":
        df.loc[[10, 11], "u_psi"] = np.nan
        df.loc[500, "theta"] = np.inf
    elif what == "gap":
        df = df.drop(index=range(700, 705)).reset_index(drop=True)
    elif what == "jitter-large":
        df.loc[300, "t"] += 0.2e-3
    elif what == "range":
        df.loc[400:, "theta"] = 0.9
    elif what == "degrees":
        df["theta"] = np.degrees(df["theta"]) + 2.0
    elif what == "missing":
        df = df.drop(columns=["u_psi"])
    elif what == "text":
        df["psi"] = df["psi"].astype(object)
        df.loc[7, "psi"] = "oops"
    return df


@pytest.mark.parametrize("what, match", [
    ("backwards", r"time goes back at row 101 \(the first: t = 0\.098 s after t = 0\.099 s in row 100\)"),
    ("duplicate", r"time repeats at row 101 \(the first: t = 0\.099 s after t = 0\.099 s in row 100"),
    ("nan", r"NaN, infinite or non-numeric values in rows 11, 12, 501 \(columns u_psi, theta\)"),
    ("text", r"non-numeric values in row 8 \(columns psi\)"),
    ("gap", r"gap\(s\) in time, the first from t = 0\.699 s to 0\.705 s \(rows 700-701"),
    ("jitter-large", r"sample period varies by 20 % of dt = 0\.001 s \(rows 300-301"),
    ("range", r"pitch outside the rig's range \+/- 40\.5 deg \(plant.theta_max\) from row 401 "
              r"\(t = 0\.4 s"),
    ("degrees", r"pitch outside the rig's range .* it looks like degrees: convert to rad"),
    ("missing", r"no column u_psi"),
])
def test_bad_log_is_one_line_exit_2_and_nothing_written(tmp_path, capsys, table, what, match):
    """Each defect: replay exits 2 with one line naming the rows, times or column; --plot DIR
    holds no figure and nothing is printed on standard output."""
    path = _csv(_bad(table, what), tmp_path / "bad.csv")
    status, out, err = _replay(capsys, path, "--plot", tmp_path / "figs", "--json")
    assert status == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("twinrotor: error: log "), err
    assert __import__("re").search(match, lines[0]), lines[0]
    assert not (tmp_path / "figs").exists()


@pytest.mark.parametrize("body, match", [("", "empty"), ("t,u_theta,u_psi,theta,psi\n", "empty"),
                                         ("t,u_theta,u_psi,theta,psi\n0,1,1,0,0\n",
                                          "a single row")])
def test_empty_and_single_row_logs_are_refused(tmp_path, capsys, body, match):
    (tmp_path / "e.csv").write_text(body)
    status, out, err = _replay(capsys, tmp_path / "e.csv")
    assert status == 2 and out == "" and match in err and len(err.strip().splitlines()) == 1


def test_small_jitter_is_resampled_with_a_warning(tmp_path, capsys, table):
    """A jitter of 0.3 % of dt is resampled onto the uniform grid (a warning); the replay goes on
    (exit 0) and the resampled voltages are the linear interpolation at k dt."""
    df = table.copy()
    df.loc[300, "t"] += 0.003e-3
    path = _csv(df, tmp_path / "j.csv")
    with pytest.warns(UserWarning, match=r"jitters by up to 0\.3 % of dt = 0\.001 s: resampled"):
        (log,) = read_logs(path)
    assert log.t[300] == pytest.approx(0.3, abs=1e-15)
    w = 0.003 / 1.003  # t[300] moved late by 0.003 dt: the grid point sits 0.003/1.003 of the way back
    expect = df.loc[300, "u_theta"] * (1 - w) + df.loc[299, "u_theta"] * w
    assert log.u[300, 0] == pytest.approx(expect, rel=1e-9)
    status, out, err = _replay(capsys, path)
    assert status == 0 and "resampled" in err and "fit pitch" in out


def test_voltage_at_its_limit_and_yaw_in_degrees_are_warnings(table):
    """A stretch at +24 V is flagged with its time span; a yaw beyond a revolution 'looks like
    degrees'; both are kept in Log.flags and the log is returned."""
    t, u = table["t"].to_numpy(), table[["u_theta", "u_psi"]].to_numpy().copy()
    y = table[["theta", "psi"]].to_numpy().copy()
    u[200:260, 0] = 24.0
    y[:, 1] = np.degrees(y[:, 1]) * 200
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        log = check_log(t, u, y, "w")
    text = [str(c.message) for c in caught]
    assert any("u_theta sits at its limit +/- 24 V in 1 stretch(es), 60 samples" in m
               and "from t = 0.2 to 0.259 s" in m for m in text), text
    assert any("looks like degrees" in m for m in text)
    assert len(log.flags) == 2 and log.n == len(t)


def test_replay_cli_reads_a_mat_log_in_its_row_order(tmp_path, capsys, table):
    """replay LOG.mat --rows t,theta,psi,u_theta,u_psi: the QUARC matrix in that row order
    replays (exit 0, the fit printed); a --rows that misses a signal is one line, exit 2."""
    import scipy.io

    rows = ["t", "theta", "psi", "u_theta", "u_psi"]
    scipy.io.savemat(tmp_path / "q.mat", {"data": table[rows].to_numpy().T})
    status, out, err = _replay(capsys, tmp_path / "q.mat", "--rows", ",".join(rows))
    assert status == 0 and "q.mat: open-loop replay, 1500 samples at 0.001 s: fit pitch" in out
    status, out, err = _replay(capsys, tmp_path / "q.mat", "--rows", "t,theta,psi,u_theta")
    assert status == 2 and "expected each of t, u_theta, u_psi, theta, psi once" in err


def test_voltage_at_its_limit_warns_and_the_replay_goes_on(tmp_path, capsys, table):
    """Through the CLI: a stretch of u_psi at -15 V is one warning line with its time span; the
    replay runs (exit 0) and prints its fit."""
    df = table.copy()
    df.loc[500:549, "u_psi"] = -15.0
    status, out, err = _replay(capsys, _csv(df, tmp_path / "sat.csv"))
    assert status == 0 and "fit pitch" in out
    lines = [ln for ln in err.splitlines() if ln.startswith("twinrotor: warning: ")]
    assert len(lines) == 1 and "u_psi sits at its limit +/- 15 V in 1 stretch(es), 50 samples" \
        in lines[0] and "from t = 0.5 to 0.549 s" in lines[0], err


def test_unknown_format_and_missing_file(tmp_path, capsys):
    (tmp_path / "x.xlsx").write_text("")
    for p in (tmp_path / "x.xlsx", tmp_path / "none.csv"):
        status, out, err = _replay(capsys, p)
        assert status == 2 and len(err.strip().splitlines()) == 1


# ---- units, the ms time column, --columns and --rows through the one reader ------------------
def _fit(out):
    import json

    return json.loads(out)["replays"][0]["fit_percent"]


@pytest.mark.parametrize("header, scale, note", [
    ({"theta": "theta [deg]", "psi": "psi [deg]"}, {"theta": 180 / np.pi, "psi": 180 / np.pi},
     "theta, psi deg -> rad"),
    ({"t": "t [ms]"}, {"t": 1e3}, "t ms -> s"),
    ({"u_theta": "u_theta [mV]", "u_psi": "u_psi [mV]"}, {"u_theta": 1e3, "u_psi": 1e3},
     "u_theta, u_psi mV -> V"),
    ({"theta": "theta (mrad)"}, {"theta": 1e3}, "theta mrad -> rad"),
    ({"theta": "theta [degrees]", "t": "t [sec]"}, {"theta": 180 / np.pi}, "theta degrees -> rad"),
])
def test_header_units_are_honoured_and_said(tmp_path, capsys, table, header, scale, note):
    """A log whose header gives its units (deg, ms, mV, mrad, in brackets or parentheses,
    synonyms) replays through the CLI to the same fit as the log in SI units (the values
    converted back to s, V, rad), and one line says what was converted."""
    plain = _csv(table, tmp_path / "si.csv")
    status, out, _ = _replay(capsys, plain, "--json")
    assert status == 0
    ref = _fit(out)
    df = table.copy()
    for c, k in scale.items():
        df[c] = df[c] * k
    path = _csv(df.rename(columns=header), tmp_path / "units.csv")
    status, out, err = _replay(capsys, path, "--json")
    assert status == 0, err
    got = _fit(out)
    assert got["theta"] == pytest.approx(ref["theta"], abs=1e-6)
    assert got["psi"] == pytest.approx(ref["psi"], abs=1e-6)
    notes = [ln for ln in err.splitlines() if ln.startswith("twinrotor: note: ")]
    assert len(notes) == 1 and "units converted to SI" in notes[0] and note in notes[0], err


@pytest.mark.parametrize("header, match", [
    ("theta [furlong]", r"theta \[furlong\]: unknown unit for a angle; valid: rad, deg, mrad"),
    ("theta [V]", r"theta \[V\] is a voltage, not a angle; valid: rad, deg"),
    ("u_theta [deg]", r"u_theta \[deg\] is a angle, not a voltage"),
])
def test_a_unit_of_the_wrong_kind_is_refused(tmp_path, capsys, table, header, match):
    path = _csv(table.rename(columns={header.split()[0]: header}), tmp_path / "bad.csv")
    status, out, err = _replay(capsys, path)
    assert status == 2 and out == "" and len(err.strip().splitlines()) == 1
    assert __import__("re").search(match, err), err


def test_undeclared_ms_time_column_is_read_from_its_sample_period(tmp_path, capsys, table):
    """t without a unit stepping by 1 (ms at 1 kHz, or 1 Hz in s) is read as ms, said in one
    line, and replays as the log in s; steps of 0.07 are refused as ambiguous, of 100 as
    neither, each naming the fix (declare t [s] or t [ms])."""
    status, out, _ = _replay(capsys, _csv(table, tmp_path / "s.csv"), "--json")
    ref = _fit(out)
    df = table.copy()
    df["t"] = np.round(df["t"] * 1e3, 6)
    status, out, err = _replay(capsys, _csv(df, tmp_path / "ms.csv"), "--json")
    assert status == 0 and _fit(out) == pytest.approx(ref, abs=1e-6)
    assert "t has no unit and steps of 1 (a 1 Hz log in seconds): read as ms (1000 Hz)" in err
    for step, match in ((0.07, "seconds .* or milliseconds .*declare it in the header: t \\[s\\]"),
                        (100.0, "neither seconds nor milliseconds")):
        df["t"] = np.arange(len(df)) * step
        status, out, err = _replay(capsys, _csv(df, tmp_path / "x.csv"))
        assert status == 2 and __import__("re").search(match, err), err


def test_columns_and_rows_carry_units(tmp_path, capsys, table):
    """--columns NAME=COLUMN[UNIT] on a table and --rows NAME[UNIT] on a .mat matrix convert as a
    header would; the three give the log in SI units."""
    import scipy.io

    (ref,) = read_logs(_csv(table, tmp_path / "si.csv"))
    df = table.rename(columns={"t": "time", "theta": "pitch", "psi": "yaw"})
    df["time"] *= 1e3
    df["pitch"] = np.degrees(df["pitch"])
    (a,) = read_logs(_csv(df, tmp_path / "c.csv"),
                     columns=parse_columns("t=time[ms],theta=pitch [deg],psi=yaw"))
    m = np.vstack([table["t"] * 1e3, table["u_theta"], table["u_psi"],
                   np.degrees(table["theta"]), table["psi"]])
    scipy.io.savemat(tmp_path / "m.mat", {"heli": m})
    (b,) = read_logs(tmp_path / "m.mat", rows=["t[ms]", "u_theta", "u_psi", "theta[deg]", "psi"])
    for log in (a, b):  # to the 10 digits the CSV prints
        assert np.allclose(log.y, ref.y, rtol=1e-9, atol=1e-15)
        assert np.allclose(log.t, ref.t, rtol=0, atol=1e-12) and log.notes


def test_reference_file_and_animate_read_through_the_one_reader(tmp_path, table):
    """simulate --reference-file with --columns (a unit too) and animate's reader with
    --columns read what the one reader reads: the reference in deg under other names is the
    one in rad."""
    from twinrotor.references import read_reference_file
    from twinrotor.viz.animate import read_run

    df = pd.DataFrame({"time": table["t"], "pitch_ref": np.degrees(table["r_theta"]),
                       "yaw_ref": table["r_psi"]})
    path = _csv(df, tmp_path / "ref.csv")
    got = read_reference_file(path, 1000, 1e-3, "t=time,r_theta=pitch_ref[deg],r_psi=yaw_ref")
    assert np.allclose(got[0], table["r_theta"][:1000], rtol=1e-9, atol=1e-15)
    assert np.allclose(got[1], table["r_psi"][:1000], rtol=1e-9, atol=1e-15)
    run = table.rename(columns={"theta": "pitch", "u_theta": "v1"})
    log = read_run(_csv(run, tmp_path / "run.csv"), "theta=pitch,u_theta=v1")
    assert np.allclose(log.signals["theta"], table["theta"], rtol=1e-9, atol=1e-15)
    status = main(["simulate", "--controller", "pid", "--duration", "1", "--reference-file",
                   str(path), "--columns", "t=time,r_theta=pitch_ref[deg],r_psi=yaw_ref",
                   "--json"])
    assert status == 0
