"""Output directories (issue 18, section 2): no command overwrites a user's files or follows a
symbolic link; sweeps check before they create anything; a full disk or an unusable chunks/ is
one line.

Property checked throughout: a refused run exits 2 with one line on standard error and leaves the
directory exactly as it was (every entry, its kind, bytes and link target compared before and
after, so byte for byte); ``--force`` writes what a run into a new directory writes.
"""

import json
import os
import resource
import subprocess
import sys
import types

import numpy as np
import pandas as pd
import pytest

from twinrotor.cache import sha256_file
from twinrotor.cli import main
from twinrotor.outdir import MARKER, OutputDir
from twinrotor.engines.sweep import Sweep, run_sweep


def _tree(root):
    """Every entry below ``root`` (links not followed): relative path -> bytes, ("link", target)
    or "dir"."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = os.path.join(dirpath, name)
            rel = os.path.relpath(p, root)
            if os.path.islink(p):
                out[rel] = ("link", os.readlink(p))
            elif os.path.isdir(p):
                out[rel] = "dir"
            else:
                with open(p, "rb") as fh:
                    out[rel] = fh.read()
    return out


def _refused(capsys, argv, *needles):
    """Run ``twinrotor argv`` in this process: exit 2, exactly one line on stderr holding every
    needle, no traceback; returns the line."""
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("twinrotor: error: "), err
    for n in needles:
        assert n in lines[0], err
    return lines[0]


_SWEEP = ["sweep", "--controller", "pid", "--duration", "0.5", "--no-progress"]
# each command that writes a directory, its quickest arguments, and a file of the user's there
COMMANDS = {
    "export-controller": (["export-controller", "--controller", "pid"], ("README.md", "twinrotor_ctrl.c")),
    "tune": (["tune", "--controller", "pid", "--budget", "1", "--disturbance", "pulse"], ("tune.json",)),
    "compare": (["compare", "--controller", "pid,pid-afc", "--draws", "0", "--no-dob-study"], ("compare.md",)),
    "reproduce": (["reproduce", "--quick"], ("report.md",)),
    "rig-study": (["rig-study", "--quick"], ("report.md",)),
    "sweep": (_SWEEP, ("results.parquet",)),
}


@pytest.mark.parametrize("command", list(COMMANDS))
def test_foreign_files_are_refused_and_kept(command, tmp_path, capsys):
    """A directory holding the user's files (the ones the issue saw replaced): exit 2, one line
    naming the directory and a foreign file; the files byte for byte unchanged, nothing added
    (no marker, no .lock)."""
    argv, names = COMMANDS[command]
    d = tmp_path / "mine"
    d.mkdir()
    for n in names:
        (d / n).write_bytes(b"the user's own " + n.encode() + b"\n")
    before = _tree(d)
    line = _refused(capsys, [*argv, "--out", str(d)], str(d), "wrote")
    assert any(n in line for n in names), line
    assert _tree(d) == before


@pytest.mark.parametrize("command", list(COMMANDS))
def test_symlinked_out_is_refused(command, tmp_path, capsys):
    """--out a symbolic link to a directory (a stand-in for a system directory): refused, with
    --force too; the directory it points to unchanged."""
    argv, _ = COMMANDS[command]
    target = tmp_path / "system"
    target.mkdir()
    (target / "passwd").write_text("root:x:0:0\n")
    link = tmp_path / "out"
    link.symlink_to(target, target_is_directory=True)
    before = _tree(target)
    for extra in ([], ["--force"]):
        _refused(capsys, [*argv, "--out", str(link), *extra], str(link), "symbolic link")
    assert _tree(target) == before and os.path.islink(link)


def test_export_force_writes_and_reruns_are_its_own(tmp_path, capsys):
    """export-controller into the user's directory with --force writes the same three files as
    into a new directory (byte for byte) and leaves other user files alone; a rerun without
    --force is accepted (the directory is now marked), and another command is refused there."""
    argv = COMMANDS["export-controller"][0]
    ref = tmp_path / "ref"
    assert main([*argv, "--out", str(ref)]) == 0
    d = tmp_path / "mine"
    d.mkdir()
    (d / "README.md").write_text("mine\n")
    (d / "notes.txt").write_text("also mine\n")
    assert main([*argv, "--out", str(d), "--force"]) == 0
    for n in ("twinrotor_ctrl.c", "twinrotor_ctrl.h", "README.md"):
        assert (d / n).read_bytes() == (ref / n).read_bytes(), n
    assert (d / "notes.txt").read_text() == "also mine\n"
    assert json.loads((d / MARKER).read_text()) == {"twinrotor_output": 1, "command": "export-controller"}
    before = _tree(ref)
    assert main([*argv, "--out", str(ref)]) == 0  # a rerun into its own directory
    assert _tree(ref) == before  # the same bytes (the marker included)
    _refused(capsys, [*COMMANDS["tune"][0], "--out", str(ref)], str(ref), "twinrotor export-controller")
    assert _tree(ref) == before
    # notes.txt is still the user's: without --force the directory is refused
    _refused(capsys, [*argv, "--out", str(d)], "notes.txt")


def test_tune_force_writes(tmp_path, capsys, monkeypatch):
    """tune --force into a directory holding the user's tune.json replaces it with the tuning's
    own (its controller named), marks the directory, and a rerun without --force resumes there.
    (The before/after figure, six 10 s runs, is replaced by an empty one: not what is checked.)"""
    import twinrotor.engines.tune as tune_mod
    from twinrotor.viz.plots import plt, save_figure

    monkeypatch.setattr(tune_mod, "_figure", lambda res, base, path: save_figure(plt.figure(), path))
    d = tmp_path / "t"
    d.mkdir()
    (d / "tune.json").write_text('{"mine": true}')
    # 1 s runs: a wide band and saturation bound, so that the search has feasible points
    argv = [*COMMANDS["tune"][0], "--set", "sim.duration=1", "--set", "sim.settle_band=0.9",
            "--max-saturation", "0.5", "--out", str(d)]
    assert main([*argv, "--force"]) == 0
    got = json.loads((d / "tune.json").read_text())
    assert got["controller"] == "pid" and "mine" not in got
    assert sorted(p.name for p in d.iterdir()) == sorted(
        [MARKER, "before_after.png", "state.json", "tune.json", "tuned.toml"])
    assert main(argv) == 0  # its own directory: the rerun is accepted


def _fake_report(name):
    def write(res, out):
        (out / "figures").mkdir(exist_ok=True)
        (out / "figures" / "x.png").write_bytes(b"\x89PNG")
        (out / name).write_text("report\n")
        return out / name
    return write


@pytest.mark.parametrize("command", ["compare", "reproduce", "rig-study"])
def test_report_commands_force_writes(command, tmp_path, capsys, monkeypatch):
    """compare, reproduce and rig-study with --force write into a directory holding the user's
    report (the minutes of computing replaced by a stub that writes the command's names; the
    real runs are tests/test_compare.py, test_reproduce.py, test_rig.py); the directory is then
    the command's own: a rerun without --force is accepted."""
    import twinrotor.studies.compare as cmp
    import twinrotor.studies.reproduce as rep
    import twinrotor.studies.rig_report as rr
    import twinrotor.studies.rig_study as rs

    name = "compare.md" if command == "compare" else "report.md"
    if command == "compare":
        monkeypatch.setattr(cmp, "compare_schemes", lambda *a, **k: types.SimpleNamespace(seconds=0.0))
        monkeypatch.setattr(cmp, "write_report", _fake_report(name))
        monkeypatch.setattr(cmp, "headline", lambda res: "headline")
        monkeypatch.setattr(cmp, "protocol_warning", lambda res: "")
    elif command == "rig-study":
        monkeypatch.setattr(rs, "feasibility_map", lambda *a, **k: types.SimpleNamespace(
            seconds=0.0, recommended={"est.kind": "x", "est.bandwidth": 1.0,
                                      "afc.inertia_scale": 1.0, "beats_pid": True}))
        monkeypatch.setattr(rr, "write_report", _fake_report(name))
    else:
        def fake(out, **k):
            _fake_report(name)(None, out)
            cal = types.SimpleNamespace(gain_pitch=1.0, gain_yaw=1.0, k_ff=0.0, inertia_scale=1.0)
            table = pd.DataFrame({"scheme": ["pid-afc"], "metric": ["x"], "rel_diff": [0.0]})
            return types.SimpleNamespace(calibration=cal, table=table, headline=pd.DataFrame(),
                                         report=out / name, seconds=0.0)
        monkeypatch.setattr(rep, "reproduce", fake)
    d = tmp_path / "r"
    d.mkdir()
    (d / name).write_text("mine\n")
    argv = [*COMMANDS[command][0], "--out", str(d)]
    _refused(capsys, argv, name)
    assert (d / name).read_text() == "mine\n"
    assert main([*argv, "--force"]) == 0
    assert (d / name).read_text() == "report\n"
    assert json.loads((d / MARKER).read_text())["command"] == command
    assert main(argv) == 0


def test_committed_reports_are_their_commands_own():
    """reports/paper, reports/rig, reports/compare(-rig) and reports/tune/pid-afc, the default
    outputs, are accepted as their command's own directories (a marker, no foreign file)."""
    from twinrotor.studies.compare import OUTPUT_FILES as C
    from twinrotor.studies.reproduce import OUTPUT_FILES as R
    from twinrotor.studies.rig_report import OUTPUT_FILES as G
    from twinrotor.engines.tune import OUTPUT_FILES as T

    root = os.path.join(os.path.dirname(__file__), "..", "reports")
    for d, cmd, files in (("paper", "reproduce", R), ("rig", "rig-study", G), ("compare", "compare", C),
                          ("compare-rig", "compare", C), ("tune/pid-afc", "tune", T)):
        OutputDir(os.path.join(root, d), cmd, files).check()  # raises if refused
        with pytest.raises(Exception, match="is the output of"):
            OutputDir(os.path.join(root, d), "sweep", ("*",)).check()


def test_links_inside_are_refused(tmp_path, capsys):
    """A link inside the directory (a file of the command's own name pointing elsewhere, a
    figures/ linked to another directory): refused, --force too; the link targets unchanged."""
    argv = COMMANDS["export-controller"][0]
    d = tmp_path / "e"
    assert main([*argv, "--out", str(d)]) == 0
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me\n")
    (d / "README.md").unlink()
    (d / "README.md").symlink_to(victim)
    before = _tree(d)
    for extra in ([], ["--force"]):
        _refused(capsys, [*argv, "--out", str(d), *extra], "README.md", "symbolic link")
    assert victim.read_text() == "keep me\n" and _tree(d) == before
    c = tmp_path / "c"
    c.mkdir()
    (c / "figures").symlink_to(tmp_path, target_is_directory=True)
    _refused(capsys, [*COMMANDS["compare"][0], "--out", str(c), "--force"], "figures", "symbolic link")


@pytest.mark.parametrize("dangling", [True, False])
def test_lock_link_is_refused_and_creates_nothing(dangling, tmp_path, capsys):
    """A sweep directory whose .lock is a link (dangling, or to a file elsewhere): refused with
    one line, --force too; the dangling link's target is not created, the other file unchanged,
    the directory as it was."""
    d = tmp_path / "sw"
    d.mkdir()
    target = tmp_path / "elsewhere"
    if not dangling:
        target.write_text("keep me\n")
    (d / ".lock").symlink_to(target)
    before = _tree(d)
    for extra in ([], ["--force"]):
        _refused(capsys, [*_SWEEP, "--out", str(d), *extra], ".lock", "symbolic link")
    assert _tree(d) == before
    if dangling:
        assert not os.path.lexists(target)
    else:
        assert target.read_text() == "keep me\n"


def test_sweep_refusal_leaves_no_lock(tmp_path, capsys):
    """Foreign files are checked before .lock is created: the refused directory holds exactly
    the user's file; with --force the sweep runs and the user's file is kept."""
    d = tmp_path / "sw"
    d.mkdir()
    (d / "notes.txt").write_text("mine\n")
    _refused(capsys, [*_SWEEP, "--out", str(d)], "notes.txt")
    assert sorted(os.listdir(d)) == ["notes.txt"]
    assert main([*_SWEEP, "--out", str(d), "--force"]) == 0
    assert (d / "notes.txt").read_text() == "mine\n" and (d / "results.parquet").is_file()


_BROKEN = """import twinrotor as tr

class Mine(tr.Scheme):
    name = "mine-p"
    description = "a user's P controller"
    def step(self, ctx):
        return {gain} * ctx.e

SCHEME = Mine()
"""


def test_broken_controller_does_not_claim_out(tmp_path):
    """A sweep refused for a broken controller file creates no --out; once the file is fixed the
    rerun runs (it is not refused as "a different sweep")."""
    ctrl = tmp_path / "mine.py"
    ctrl.write_text(_BROKEN.format(gain='ctx.param("mine.undeclared")'))
    out = tmp_path / "sw"
    args = [sys.executable, "-m", "twinrotor", "sweep", "--controller", str(ctrl), "--duration", "0.5",
            "--no-progress", "--out", str(out)]
    proc = subprocess.run(args, capture_output=True, text=True)
    assert proc.returncode == 2 and "mine.undeclared" in proc.stderr and "Traceback" not in proc.stderr
    assert not os.path.lexists(out)
    ctrl.write_text(_BROKEN.format(gain="10.0"))
    proc = subprocess.run(args, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert len(pd.read_parquet(out / "results.parquet")) == 1


def test_chunks_as_a_file_is_one_line(tmp_path, capsys):
    """A regular file named chunks in --out: exit 2, one line, with --force too (where it names
    chunks as not a directory); the file unchanged."""
    d = tmp_path / "sw"
    d.mkdir()
    (d / "chunks").write_text("mine\n")
    _refused(capsys, [*_SWEEP, "--out", str(d)], "chunks")
    _refused(capsys, [*_SWEEP, "--out", str(d), "--force"], "chunks", "not a directory")
    assert _tree(d) == {"chunks": b"mine\n"}


def _sweep_dir_without_chunks(tmp_path):
    d = tmp_path / "sw"
    assert main([*_SWEEP, "--out", str(d)]) == 0
    ref = pd.read_parquet(d / "results.parquet")
    for p in (d / "chunks").iterdir():
        p.unlink()
    return d, ref


def test_read_only_chunks(tmp_path, capsys):
    """A read-only chunks/ (mode 0555). Not root: exit 2, one line naming chunks/ and the
    permission. Root writes there anyway (the mode does not bind root): then the run exits 0 and
    its results equal the first run's. Either way no traceback."""
    d, ref = _sweep_dir_without_chunks(tmp_path)
    os.chmod(d / "chunks", 0o555)
    try:
        capsys.readouterr()
        rc = main([*_SWEEP, "--out", str(d)])
        err = capsys.readouterr().err
        if os.geteuid() == 0:
            assert rc == 0, err
            pd.testing.assert_frame_equal(pd.read_parquet(d / "results.parquet"), ref)
        else:
            lines = [ln for ln in err.splitlines() if ln.startswith("twinrotor: error")]
            assert rc == 2 and len(lines) == 1 and "chunks" in lines[0], err
            assert "ermission denied" in lines[0]
        assert "Traceback" not in err
    finally:
        os.chmod(d / "chunks", 0o755)


def test_unwritable_chunks_as_root_too(tmp_path, capsys, monkeypatch):
    """The refusal a read-only chunks/ gives a user, forced for root too: writing a chunk fails
    with PermissionError (injected where the chunk is written) -> exit 2, one line naming the
    chunk directory; no chunk file is kept; the next run resumes and equals the first run."""
    import twinrotor.engines.sweep as sweep_mod

    d, ref = _sweep_dir_without_chunks(tmp_path)
    real = sweep_mod._write_table

    def refuse(df, target, fmt, *provenance):
        if target.parent.name == "chunks":
            raise PermissionError(13, "Permission denied", str(target))
        return real(df, target, fmt, *provenance)

    monkeypatch.setattr(sweep_mod, "_write_table", refuse)
    capsys.readouterr()
    assert main([*_SWEEP, "--out", str(d)]) == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("twinrotor: error")]
    assert len(lines) == 1 and str(d / "chunks") in lines[0] and "Permission denied" in lines[0]
    assert os.listdir(d / "chunks") == []
    monkeypatch.setattr(sweep_mod, "_write_table", real)
    assert main([*_SWEEP, "--out", str(d)]) == 0
    pd.testing.assert_frame_equal(pd.read_parquet(d / "results.parquet"), ref)


def test_full_disk_is_one_line_and_resumes(tmp_path):
    """A file size limit stands in for a full disk. ``ulimit -f 20`` (20 KiB; every chunk file is
    larger, the declaration smaller): exit 2, one error line saying "File too large", no
    traceback, no chunk and no temporary file kept. Then a limit between the largest chunk file
    and the results file: every chunk is written and matches its manifest's SHA-256, writing the
    results fails with one line. The rerun without a limit reuses those chunks (not rewritten),
    exits 0, and its table equals an in-memory run of the same sweep exactly (the same compiled
    loop)."""
    import twinrotor.engines.sweep as sweep_mod

    sw = Sweep(axes=(("controller", ("pid",)), ("disturbance.kind", ("random",)),
                     ("disturbance.seed", range(8))), base=(("sim.duration", 0.5),), chunk_size=2)
    ref = run_sweep(sw, progress=False)  # also builds the compiled loop: the limited runs only load it
    m = tmp_path / "measure"
    m.mkdir()
    prov = sw.base_config().provenance()  # in the metadata of every file, as the CLI's sweep writes
    for i in range(4):  # the sizes of the files the sweep will write
        sweep_mod._write_table(ref.iloc[2 * i:2 * i + 2].reset_index(drop=True), m / f"{i}.parquet",
                               "parquet", prov)
    sweep_mod._write_table(ref, m / "results.parquet", "parquet", prov)
    chunk_sizes = [(m / f"{i}.parquet").stat().st_size for i in range(4)]
    results_size = (m / "results.parquet").stat().st_size
    between = max(chunk_sizes) + 256
    assert min(chunk_sizes) > 20 * 1024 and between < results_size  # the premises of the two limits
    out = tmp_path / "sw"
    args = [sys.executable, "-m", "twinrotor", "sweep", "--controller", "pid", "--disturbance",
            "random", "--seeds", "8", "--chunk-size", "2", "--duration", "0.5", "--no-progress",
            "--out", str(out)]
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")

    def limited(limit):
        proc = subprocess.run(args, capture_output=True, text=True, env=env, preexec_fn=lambda:
                              resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit)))
        errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("twinrotor: error")]
        assert proc.returncode == 2 and len(errors) == 1 and "File too large" in errors[0], proc.stderr
        assert "Traceback" not in proc.stderr
        assert not list(out.rglob(".tmp-*"))
        return errors[0]

    assert "chunk 0" in limited(20 * 1024)
    assert not list((out / "chunks").glob("chunk-*"))
    assert "results.parquet" in limited(between)
    kept = sorted((out / "chunks").glob("chunk-*.parquet"))
    assert len(kept) == 4
    for p in kept:
        assert json.loads(p.with_name(p.name + ".json").read_text())["sha256"] == sha256_file(p)
    mtimes = {p: p.stat().st_mtime_ns for p in kept}
    proc = subprocess.run(args, capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stderr
    assert {p: p.stat().st_mtime_ns for p in kept} == mtimes
    got = pd.read_parquet(out / "results.parquet")
    cols = [c for c in ref.columns if c != "disturbance.seed"]
    pd.testing.assert_frame_equal(got[cols], ref[cols])
    assert np.array_equal(got["disturbance.seed"].to_numpy(), np.arange(8))


def test_patterns_stay_within_a_directory(tmp_path):
    """``figures/*.png`` owns figures/a.png, not figures/sub/a.png nor a.png; temporary
    ``.tmp-*`` files beside an owned name are owned; a directory is owned when it holds owned
    names."""
    od = OutputDir(tmp_path, "compare", ("compare.md", "figures/*.png"))
    assert od.owns("figures/a.png") and od.owns("figures/.tmp-x.png") and od.owns("figures", True)
    assert not od.owns("figures/sub/a.png") and not od.owns("a.png") and not od.owns("figures")
    assert not od.owns("compare.md", True) and od.owns(".tmp-abc") and not od.owns("sub", True)


def test_out_that_others_could_redirect_is_refused(tmp_path, capsys):
    """The race the checks alone cannot stop (another user swapping a link into --out mid-run) is
    closed by ownership: an --out owned by another user, an --out writable by others, and an --out
    below a parent writable by others without the sticky bit are each refused in one line before
    anything is written; under a sticky parent (as /tmp) it is accepted and created 0755."""
    if os.geteuid() == 0:  # only root can give a directory to another user
        theirs = tmp_path / "theirs"
        theirs.mkdir()
        os.chown(theirs, 65534, 65534)
        _refused(capsys, [*_SWEEP, "--out", str(theirs)], "owned by another user")
    open_dir = tmp_path / "open"
    open_dir.mkdir()
    open_dir.chmod(0o777)
    _refused(capsys, [*_SWEEP, "--out", str(open_dir)], "writable by others")
    _refused(capsys, ["export-controller", "--controller", "pid", "--out", str(open_dir / "x")],
             "ancestor", "not sticky")
    assert _tree(open_dir) == {}
    sticky = tmp_path / "sticky"
    sticky.mkdir()
    sticky.chmod(0o1777)
    capsys.readouterr()
    assert main(["export-controller", "--controller", "pid", "--out", str(sticky / "a" / "b")]) == 0
    assert oct((sticky / "a").stat().st_mode & 0o777) == "0o755"
    assert (sticky / "a" / "b" / "twinrotor_ctrl.c").exists()
