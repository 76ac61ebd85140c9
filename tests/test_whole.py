"""Outputs whole or absent and never over a user's file; logs that prove they are whole; one
writer per output directory.

Properties and their references:

- a full disk (a file size limit, as ``ulimit -f``) during ``simulate --out`` onto an existing
  file leaves that file byte for byte as it was (its bytes compared), exit 2, one line;
- a tool-written CSV cut at a row boundary is refused by every reader of CSV (replay and
  identify's log reader, animate, ``--disturbance-file``, ``--reference-file``), and so is one
  whose rows were edited; the trailer's count and SHA-256 are those that ``hashlib`` and a line
  count give for the bytes above it;
- a single output file that the tool did not write is refused without ``--force`` (its bytes
  unchanged), replaced with it, a link and an input always refused; the signature of each
  format is read back by an independent reader (Pillow for PNG and GIF, tomllib for TOML, the
  MP4 box structure walked by hand);
- a second command into a directory whose lock another process holds is refused in one line
  naming that process's pid (``tune`` run twice at once, and every directory command against a
  holder).
"""

import contextlib
import hashlib
import io
import os
import resource
import subprocess
import sys
import time

import numpy as np
import pytest

from twinrotor.cli import main
from twinrotor.outdir import LOCK, SIGNATURE, OutputDir, check_file, is_signed, write_file
from twinrotor.trailer import TRAILER_PREFIX, check_csv


def _cli(*args, limit_file=None, cwd=None):
    pre = None
    if limit_file is not None:
        pre = lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (limit_file, limit_file))  # noqa: E731
    return subprocess.run([sys.executable, "-m", "twinrotor", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, timeout=300, preexec_fn=pre)


def _one_line(proc_or_err, *needles):
    err = proc_or_err if isinstance(proc_or_err, str) else proc_or_err.stderr
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("twinrotor: warning:")]
    assert len(lines) == 1 and lines[0].startswith("twinrotor: error: "), err
    assert "Traceback" not in err
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


def _main(capsys, argv):
    capsys.readouterr()
    rc = main([str(a) for a in argv])
    return rc, capsys.readouterr().err


@pytest.fixture(scope="module")
def run_csv(tmp_path_factory):
    """A CSV of `simulate --out` (0.3 s of PID with references: every reader's columns)."""
    d = tmp_path_factory.mktemp("run")
    out = d / "run.csv"
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["simulate", "--controller", "pid", "--duration", "0.3", "--set",
                     "sim.ref_pitch=0.05", "--set", "sim.ref_yaw=0.05", "--out", str(out)]) == 0
    return out


def test_full_disk_during_simulate_out_keeps_the_earlier_file(tmp_path):
    """`simulate --out prev.csv` under a file size limit of 300 kB (the issue's ``ulimit -f``)
    onto an earlier, larger prev.csv: exit 2, one line saying the earlier file is kept, prev.csv
    byte for byte as it was, no temporary file left."""
    prev = tmp_path / "prev.csv"
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["simulate", "--controller", "pid", "--duration", "2", "--out", str(prev)]) == 0
    before = prev.read_bytes()
    assert len(before) > 300_000
    proc = _cli("simulate", "--controller", "pid", "--duration", "2", "--set",
                "sim.ref_pitch=0.1", "--out", prev, limit_file=300_000)
    assert proc.returncode == 2
    _one_line(proc, "prev.csv", "File too large", "the earlier file is kept")
    assert prev.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["prev.csv"]


def test_trailer_counts_rows_and_hashes_the_bytes_above(run_csv):
    """The last line of a tool-written CSV: its rows are the lines that are not comments less
    the header, its SHA-256 that of every byte before it (hashlib's)."""
    data = run_csv.read_bytes()
    head, _, last = data.rstrip(b"\n").rpartition(b"\n")
    head += b"\n"
    lines = head.decode().splitlines()
    rows = sum(1 for ln in lines if not ln.startswith("#")) - 1
    assert last.decode() == f"{TRAILER_PREFIX}{rows} rows, sha256 {hashlib.sha256(head).hexdigest()}"
    assert rows == 300 and check_csv(run_csv, "x").rows == rows


def _readers(path, tmp_path):
    """Every command that reads a CSV, on ``path``."""
    return [["replay", path], ["identify", path, "--out", tmp_path / "ident"],
            ["animate", path, "--out", tmp_path / "a.gif"],
            ["simulate", "--disturbance-file", path, "--duration", "0.3"],
            ["simulate", "--reference-file", path, "--duration", "0.3"]]


@pytest.mark.parametrize("damage", ["cut at a row boundary", "a row edited"])
def test_every_reader_refuses_a_damaged_tool_written_csv(damage, run_csv, tmp_path, capsys):
    """A CSV of simulate --out cut after a whole row (as a full disk cuts it), or with one digit
    of a row changed: every reader exits 2 with one line naming the file and why; nothing is
    written."""
    data = run_csv.read_bytes()
    bad = tmp_path / "bad.csv"
    if damage == "cut at a row boundary":
        bad.write_bytes(data[:data.rindex(b"\n", 0, len(data) // 2) + 1])
        needle = "cut short"
    else:
        i = data.rindex(b"\n", 0, len(data) // 2) + 1
        bad.write_bytes(data[:i] + (b"1" if data[i:i + 1] != b"1" else b"2") + data[i + 1:])
        needle = "damaged or edited"
    for argv in _readers(bad, tmp_path):
        rc, err = _main(capsys, argv)
        assert rc == 2, (argv, err)
        _one_line(err, "bad.csv", needle)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.csv"]


def test_foreign_csv_last_row_checked(tmp_path, capsys, run_csv):
    """A CSV the tool did not write (no provenance, no trailer): a complete last row is read (the
    replay runs), a last row with fewer cells than the header is refused as cut short."""
    lines = [ln for ln in run_csv.read_text().splitlines() if not ln.startswith("#")]
    foreign = tmp_path / "rig.csv"
    foreign.write_text("\n".join(lines) + "\n")
    rc, err = _main(capsys, ["replay", foreign])
    assert rc == 0, err
    foreign.write_text("\n".join(lines[:-1] + [lines[-1][:len(lines[-1]) // 3]]) + "\n")
    rc, err = _main(capsys, ["replay", foreign])
    assert rc == 2
    _one_line(err, "rig.csv", "looks cut short")


_OUTPUTS = [
    ("simulate --out", ["simulate", "--controller", "pid", "--duration", "0.2", "--out"], ".csv"),
    ("simulate --plot", ["simulate", "--controller", "pid", "--duration", "0.2", "--plot"], ".png"),
    ("simulate --record", ["simulate", "--controller", "pid", "--duration", "0.2", "--record"],
     ".toml"),
]


@pytest.mark.parametrize("name, argv, suffix", _OUTPUTS, ids=[o[0] for o in _OUTPUTS])
def test_single_file_follows_the_directory_rule(name, argv, suffix, tmp_path, capsys):
    """A file of the user's at the output's name: refused without --force (unchanged), replaced
    with --force by a file the tool then recognises as its own (so a rerun may replace it); a
    link there is refused, --force or not, its target unchanged."""
    f = tmp_path / f"mine{suffix}"
    f.write_bytes(b"the user's own\n")
    rc, err = _main(capsys, [*argv, f])
    assert rc == 2 and f.read_bytes() == b"the user's own\n"
    _one_line(err, str(f), "twinrotor did not write it", "--force")
    assert main([*argv, f, "--force"]) == 0 and is_signed(f)  # the tool's own: a rerun may replace it
    target = tmp_path / "target.txt"
    target.write_text("keep me\n")
    link = tmp_path / f"link{suffix}"
    link.symlink_to(target)
    for extra in ([], ["--force"]):
        rc, err = _main(capsys, [*argv, link, *extra])
        assert rc == 2
        _one_line(err, "symbolic link")
    assert target.read_text() == "keep me\n" and link.is_symlink()


def test_excite_and_animate_outputs_follow_the_rule(tmp_path, capsys, run_csv):
    """excite --out and animate --out onto a user's file: refused without --force; animate
    --out with --force writes a GIF the tool recognises."""
    mine = tmp_path / "log.csv"
    mine.write_text("t,x\n0,1\n")
    rc, err = _main(capsys, ["excite", "--duration", "2", "--out", mine])
    assert rc == 2 and mine.read_text() == "t,x\n0,1\n"
    _one_line(err, "twinrotor did not write it")
    gif = tmp_path / "a.gif"
    gif.write_bytes(b"GIF89a mine")
    rc, err = _main(capsys, ["animate", run_csv, "--out", gif, "--fps", "5"])
    assert rc == 2 and gif.read_bytes() == b"GIF89a mine"
    assert main(["animate", str(run_csv), "--out", str(gif), "--fps", "5", "--force"]) == 0
    from PIL import Image

    with Image.open(gif) as im:
        assert im.info.get("comment") == SIGNATURE.encode()


def test_an_output_never_replaces_an_input(tmp_path, capsys, run_csv):
    """simulate --out onto its own --reference-file (or --disturbance-file): refused, --force
    too; the input unchanged."""
    ref = tmp_path / "ref.csv"
    ref.write_bytes(run_csv.read_bytes())
    for flag in ("--reference-file", "--disturbance-file"):
        rc, err = _main(capsys, ["simulate", "--duration", "0.3", flag, ref, "--out", ref,
                                 "--force"])
        assert rc == 2 and ref.read_bytes() == run_csv.read_bytes()
        _one_line(err, "is also an input")


def test_replay_plot_directory_is_owned(tmp_path, capsys, run_csv):
    """replay --plot DIR: a symbolic link to a directory is refused (--force too), a directory of
    the user's files refused without --force; a new directory gets the figure and the marker."""
    real = tmp_path / "real"
    real.mkdir()
    (tmp_path / "link").symlink_to(real, target_is_directory=True)
    for extra in ([], ["--force"]):
        rc, err = _main(capsys, ["replay", run_csv, "--plot", tmp_path / "link", *extra])
        assert rc == 2
        _one_line(err, "symbolic link")
    (real / "notes.txt").write_text("mine")
    rc, err = _main(capsys, ["replay", run_csv, "--plot", real])
    assert rc == 2 and os.listdir(real) == ["notes.txt"]
    assert main(["replay", str(run_csv), "--plot", str(tmp_path / "figs")]) == 0
    assert sorted(os.listdir(tmp_path / "figs")) == [".twinrotor.json", "run_replay.png"]


def test_signatures_read_back_by_independent_readers(tmp_path):
    """write_file signs each format; Pillow reads the PNG's and the GIF's comment (so their
    chunk and extension are well formed, the PNG's CRC included), tomllib reads the TOML as it
    was, the MP4's boxes still tile the file, zipfile reads an FMU's comment and tests its
    members; a file without the signature is not the tool's."""
    import tomllib

    import matplotlib.pyplot as plt
    from PIL import Image

    fig = plt.figure(figsize=(1, 1))
    png = write_file(tmp_path / "a.png", lambda tmp: fig.savefig(tmp), "--plot")
    plt.close(fig)
    with Image.open(png) as im:
        im.load()
        assert im.text.get("Comment") == SIGNATURE
    gif = write_file(tmp_path / "a.gif",
                     lambda tmp: Image.new("RGB", (4, 4)).save(tmp, format="GIF"), "--out")
    with Image.open(gif) as im:
        assert im.info["comment"] == SIGNATURE.encode()
    toml = write_file(tmp_path / "a.toml", '[config]\n"sim.dt" = 0.001\n', "--record")
    assert tomllib.loads(toml.read_text()) == {"config": {"sim.dt": 0.001}}
    boxes = (16).to_bytes(4, "big") + b"ftypisom" + b"\0" * 4 + (12).to_bytes(4, "big") + b"mdat1234"
    mp4 = write_file(tmp_path / "a.mp4", boxes, "--animate")
    data, pos, kinds = mp4.read_bytes(), 0, []
    while pos < len(data):
        n = int.from_bytes(data[pos:pos + 4], "big")
        kinds.append(data[pos + 4:pos + 8])
        pos += n
    assert pos == len(data) and kinds == [b"ftyp", b"mdat", b"free"]
    import zipfile

    def zipped(tmp):
        with zipfile.ZipFile(tmp, "w") as zf:
            zf.writestr("modelDescription.xml", "<fmiModelDescription/>")

    fmu = write_file(tmp_path / "a.fmu", zipped, "--fmu")
    with zipfile.ZipFile(fmu) as zf:
        assert zf.comment == SIGNATURE.encode() and zf.testzip() is None
        assert zf.read("modelDescription.xml") == b"<fmiModelDescription/>"
    for p in (png, gif, toml, mp4, fmu):
        assert is_signed(p)
        plain = tmp_path / ("plain" + p.suffix)
        plain.write_bytes(b"x" * 64)
        assert not is_signed(plain)
        with pytest.raises(Exception, match="twinrotor did not write it"):
            check_file(plain, "--out")


def _hold_lock(d, command, files):
    """A process that takes the lock of ``d`` for ``command`` and waits; returns it once the lock
    is held."""
    code = ("import sys, time; from twinrotor.outdir import OutputDir; "
            f"o = OutputDir({str(d)!r}, {command!r}, {tuple(files)!r}); o.create(); "
            "print('held', flush=True); time.sleep(60)")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


def test_two_tunes_at_once_into_one_out(tmp_path, capsys):
    """A tune running into DIR (its lock held) and a second tune into DIR (another objective):
    the second exits 2 in one line naming the first's pid, before any run; the first runs on."""
    out = tmp_path / "t"
    first = subprocess.Popen([sys.executable, "-m", "twinrotor", "tune", "--controller", "pid",
                              "--disturbance", "pulse", "--draws", "0", "--budget", "120",
                              "--objective", "itae", "--out", str(out)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 120
        while not (out / ".twinrotor.json").exists() and time.time() < deadline \
                and first.poll() is None:  # the marker is written under the lock
            time.sleep(0.05)
        assert (out / LOCK).exists(), first.stderr.read() if first.poll() is not None else "no lock"
        rc, err = _main(capsys, ["tune", "--controller", "pid", "--disturbance", "pulse",
                                 "--draws", "0", "--objective", "iae", "--out", out])
        assert rc == 2
        _one_line(err, "another twinrotor tune is running", f"pid {first.pid}")
        assert first.poll() is None  # the first runs on
    finally:
        first.terminate()
        first.wait(timeout=60)


_DIRS = {
    "compare": (["compare", "--controller", "pid", "--draws", "0", "--no-dob-study"], ("compare.md",)),
    "reproduce": (["reproduce", "--quick"], ("report.md",)),
    "rig-study": (["rig-study", "--quick"], ("report.md",)),
    "export-controller": (["export-controller", "--controller", "pid"], ("README.md",)),
    "sweep": (["sweep", "--controller", "pid", "--duration", "0.5", "--no-progress"],
              ("results.parquet",)),
}


@pytest.mark.parametrize("command", list(_DIRS))
def test_a_locked_directory_is_refused_naming_the_holder(command, tmp_path, capsys):
    """Every directory command into a directory whose lock another process holds: exit 2, one
    line naming that pid, before any work; the directory unchanged."""
    argv, files = _DIRS[command]
    d = tmp_path / "d"
    holder = _hold_lock(d, command, files)
    try:
        before = sorted(os.listdir(d))
        rc, err = _main(capsys, [*argv, "--out", d])
        assert rc == 2
        _one_line(err, f"another twinrotor {command} is running", f"pid {holder.pid}")
        assert sorted(os.listdir(d)) == before
    finally:
        holder.terminate()
        holder.wait(timeout=30)
    assert not OutputDir(d, command, files).check()  # free again once the holder is gone


def test_identify_holds_its_lock_and_checks_the_parent_before_the_fit(tmp_path, capsys,
                                                                     monkeypatch, run_csv):
    """identify into a directory another process holds: refused naming its pid, before the fit;
    identify --out under a parent it cannot write: refused before the fit (the fit replaced by a
    function that fails the test); a fit that does not converge leaves no directory behind."""
    import twinrotor.ident.estimate as est_mod

    def no_fit(*a, **k):
        raise AssertionError("the fit ran")

    monkeypatch.setattr(est_mod, "identify", no_fit)
    d = tmp_path / "i"
    holder = _hold_lock(d, "identify", ("identified.toml",))
    try:
        rc, err = _main(capsys, ["identify", run_csv, "--out", d])
        assert rc == 2
        _one_line(err, f"pid {holder.pid}")
    finally:
        holder.terminate()
        holder.wait(timeout=30)
    ro = tmp_path / "ro"
    ro.mkdir()
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda p, m, **k: False if str(p) == str(ro)
                        else real_access(p, m, **k))  # root writes anywhere: the user's view
    rc, err = _main(capsys, ["identify", run_csv, "--out", ro / "out"])
    assert rc == 2
    _one_line(err, str(ro), "not a writable directory")
    monkeypatch.setattr(os, "access", real_access)
    import types

    monkeypatch.setattr(est_mod, "identify", lambda *a, **k: types.SimpleNamespace(
        converged=False, status="Maximum_Iterations_Exceeded", iterations=3))
    assert main(["identify", str(run_csv), "--out", str(tmp_path / "new" / "x")]) == 1
    assert not (tmp_path / "new").exists()
