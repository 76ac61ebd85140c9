"""`twinrotor animate` and `simulate --animate`: the GIF's frame count, size and content against
the run it shows, and refused input (exit 2, one line, before any work)."""

import math

import numpy as np
import pytest
from PIL import Image, ImageSequence

from twinrotor.cli import main


def _cli(capsys, *argv):
    rc = main([str(a) for a in argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def _frames(path):
    im = Image.open(path)
    return [np.asarray(f.convert("RGB"), float) for f in ImageSequence.Iterator(im)], im


@pytest.fixture(scope="module")
def pitch_step(tmp_path_factory):
    """A 2 s PID run of the 20 deg steps, logged (--out) and animated (--animate) in one run."""
    d = tmp_path_factory.mktemp("anim")
    rc = main(["simulate", "--controller", "pid", "--duration", "2", "--out", str(d / "run.csv"),
               "--animate", str(d / "sim.gif")])
    assert rc == 0
    return d


def test_animate_gif_frames_size_and_motion(pitch_step, capsys):
    """`animate RUN.csv --fps 10 --speed S`: floor(T fps / S) + 1 frames for the 1.999 s log (20 at
    speed 1, 10 at speed 2), each 1000/fps ms, of FIGSIZE x DPI = 768 x 384 pixels, none blank
    (pixel sd > 20 of 255). In the 3-D view (the left 40 % of the frame) consecutive frames
    differ where the helicopter moves: the pair with the least motion of the log (|d theta| +
    |d psi| between the frames' samples) differs at most 0.2 times as much as the pair with the
    most. `simulate --animate` (20 fps) equals `animate` of its CSV at 20 fps frame by frame
    (mean |difference| < 1 of 255: the CSV's 10 digits)."""
    import pandas as pd

    csv = pitch_step / "run.csv"
    log = pd.read_csv(csv, comment="#")
    t = log["t [s]"].to_numpy()
    T = t[-1] - t[0]
    for fps, speed in ((10, 1.0), (10, 2.0)):
        gif = pitch_step / f"a_{speed:g}.gif"
        rc, out, err = _cli(capsys, "animate", csv, "--out", gif, "--fps", fps, "--speed", speed)
        assert rc == 0, err
        frames, im = _frames(gif)
        assert len(frames) == math.floor(T * fps / speed + 1e-9) + 1 == (20 if speed == 1 else 10)
        assert im.size == (768, 384) and im.info["duration"] == 1000 / fps
        assert min(f.std() for f in frames) > 20
    frames, _ = _frames(pitch_step / "a_1.gif")
    left = int(0.4 * frames[0].shape[1])
    view = np.array([np.abs(b[:, :left] - a[:, :left]).mean() for a, b in zip(frames, frames[1:])])
    k = np.searchsorted(t, np.arange(len(frames)) * 0.1 - 1e-9)
    th, ps = log["theta [rad]"].to_numpy()[k], log["psi [rad]"].to_numpy()[k]
    motion = np.abs(np.diff(th)) + np.abs(np.diff(ps))
    assert motion.max() > 20 * motion.min()  # the log holds a fast and a still stretch
    assert view[np.argmin(motion)] < 0.2 * view[np.argmax(motion)]
    assert view[np.argmax(motion)] > 1.0
    rc, _, err = _cli(capsys, "animate", csv, "--out", pitch_step / "a20.gif")
    assert rc == 0, err
    a, _ = _frames(pitch_step / "a20.gif")
    s, _ = _frames(pitch_step / "sim.gif")
    assert len(a) == len(s) == math.floor(T * 20 + 1e-9) + 1 == 40
    assert max(np.abs(x - y).mean() for x, y in zip(a, s)) < 1.0


@pytest.mark.parametrize("what, argv, needle", [
    ("bad suffix", lambda d: ["animate", d / "run.csv", "--out", d / "x.avi"], "valid: .gif, .mp4"),
    ("no suffix", lambda d: ["animate", d / "run.csv", "--out", d / "x"], "valid: .gif, .mp4"),
    ("missing file", lambda d: ["animate", d / "nope.csv", "--out", d / "x.gif"], "no such file"),
    ("not a run log", lambda d: ["animate", d / "bad.csv", "--out", d / "x.gif"], "theta [rad]"),
    ("fps", lambda d: ["animate", d / "run.csv", "--out", d / "x.gif", "--fps", "0"], "--fps"),
    ("speed", lambda d: ["animate", d / "run.csv", "--out", d / "x.gif", "--speed", "-1"],
     "--speed"),
    ("window", lambda d: ["animate", d / "run.csv", "--out", d / "x.gif", "--start", "5"],
     "--start"),
    ("frames", lambda d: ["animate", d / "run.csv", "--out", d / "x.gif", "--speed", "1e-4"],
     "at most 2,400"),
    ("simulate", lambda d: ["simulate", "--animate", d / "x.png"], "--animate"),
])
def test_animate_refuses_bad_input(pitch_step, capsys, what, argv, needle):
    """Each refused input: exit 2, one line naming it and what is valid, no traceback, no file."""
    (pitch_step / "bad.csv").write_text("t [s],x [m]\n0,1\n0.001,2\n")
    rc, out, err = _cli(capsys, *argv(pitch_step))
    assert rc == 2, what
    lines = err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in err, (what, err)
    assert not (pitch_step / "x.gif").exists()


def test_mp4_without_ffmpeg_is_refused(pitch_step, capsys, monkeypatch):
    """`--out run.mp4` where ffmpeg is not installed: exit 2, one line naming ffmpeg, before
    the log is read (a missing log is not what the line says)."""
    import matplotlib

    monkeypatch.setitem(matplotlib.rcParams, "animation.ffmpeg_path", "/nonexistent/ffmpeg")
    rc, _, err = _cli(capsys, "animate", pitch_step / "nope.csv", "--out", pitch_step / "x.mp4")
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "ffmpeg" in err
    assert not (pitch_step / "x.mp4").exists()


def test_margins_bode_phase_about_its_reference_and_crossovers_marked():
    """The margins Bode plot of PID-AFC (whose unwrapped phase starts near 0 and would be drawn
    about +180 deg): every phase curve lies in [-360, 0] deg, the band about the -180 deg line;
    at the gain crossover it equals -180 + the reported phase margin (0.5 deg); the phase plot
    marks the gain crossover there and the phase crossover on -180 deg (to 1e-9)."""
    from twinrotor.analysis.report import bode_figure, margins_report
    from twinrotor.params import Config
    from twinrotor.viz.plots import plt

    rep, ex = margins_report("pid-afc", Config(), quick=True)
    fig = bode_figure(rep, ex)
    a2 = fig.axes[1]
    assert any(abs(y + 180) < 1e-9 for ln in a2.get_lines() for y in np.atleast_1d(ln.get_ydata())
               if ln.get_linestyle() == "--")  # the reference line
    curves = {ln.get_label(): ln for ln in a2.get_lines() if ln.get_label() in ("pitch", "yaw")}
    assert set(curves) == {"pitch", "yaw"}
    for ax, ln in curves.items():
        w, ph = np.asarray(ln.get_xdata()), np.asarray(ln.get_ydata())
        assert ph.min() >= -360 - 1e-6 and ph.max() <= 1e-6, (ax, ph.min(), ph.max())
        m = rep[ax]
        at = np.interp(np.log(m["gain_crossover_rad_s"]), np.log(w), ph)
        assert abs(at - (-180 + m["phase_margin_deg"])) < 0.5, ax
        marks = [(float(np.atleast_1d(l.get_xdata())[0]), float(np.atleast_1d(l.get_ydata())[0]))
                 for l in a2.get_lines() if l.get_marker() in ("o", "s")
                 and l.get_color() == ln.get_color()]
        assert (m["gain_crossover_rad_s"], -180 + m["phase_margin_deg"]) in marks
        assert any(abs(x - m["phase_crossover_rad_s"]) < 1e-9 and abs(y + 180) < 1e-9
                   for x, y in marks), ax
    _no_power_ticks(fig)
    plt.close(fig)


def _no_power_ticks(fig):
    """Every tick label of every axis is a plain number: no 'x10', '\\times' or '^'."""
    fig.canvas.draw()
    for a in fig.axes:
        for minor in (False, True):
            for lab in a.get_xticklabels(minor=minor) + a.get_yticklabels(minor=minor):
                text = lab.get_text()
                assert not any(s in text for s in ("times", "x10", "^", "$")), text


def test_log_ticks_plain_on_narrow_and_wide_spans():
    """A log axis over less than one decade (2-9: matplotlib labels its minor ticks 2x10^0 ...)
    and a symlog axis over -1000..1000, after :func:`plain_log_ticks`: the labels read as the
    tick values themselves (float(label) equals the tick to 1e-12 relative)."""
    from twinrotor.viz.plots import plain_log_ticks, plt

    fig, (a, b) = plt.subplots(1, 2)
    a.semilogx([2, 9], [0, 1])
    b.plot([-1000, 1000], [0, 1])
    b.set_xscale("symlog", linthresh=1)
    plain_log_ticks(fig)
    _no_power_ticks(fig)
    for ax in (a, b):
        shown = 0
        for lab in ax.get_xticklabels() + ax.get_xticklabels(minor=True):
            text = lab.get_text().replace("\N{MINUS SIGN}", "-")
            if text:
                shown += 1
                x = lab.get_position()[0]
                assert float(text) == pytest.approx(x, rel=1e-12, abs=1e-300), text
        assert shown >= 3
    plt.close(fig)


def test_simulate_figure_panels_and_disturbance_traces():
    """simulate's figure: a fixed-IN run (PID-AFC, IN constant) has 8 panels and none for IN; a
    learning one (PID-AFC-IL) has 10 with IN; in the disturbance panels the true torque and the
    AFC's estimate differ in colour, width and line style (the estimate dashed, thinner)."""
    import twinrotor as tr
    from twinrotor.viz.plots import plt

    cfg = {"disturbance.kind": "pulse", "sim.duration": 1.5}
    fixed = tr.simulate("pid-afc", cfg)
    assert np.ptp(fixed["IN_theta"]) == 0 and np.ptp(fixed["IN_psi"]) == 0
    fig = fixed.plot()
    assert len(fig.axes) == 8 and not any("IN" in a.get_ylabel() for a in fig.axes)
    for a in fig.axes:
        if a.get_ylabel().startswith("torque"):
            true, est = a.get_lines()[:2]
            assert true.get_label() == "true disturbance" and "estimate" in est.get_label()
            assert true.get_color() != est.get_color()
            assert est.get_linewidth() < true.get_linewidth()
            assert true.get_linestyle() == "-" and est.get_linestyle() != "-"
    plt.close(fig)
    learning = tr.simulate("pid-afc-il", cfg)
    assert np.ptp(learning["IN_theta"]) > 0
    fig = learning.plot()
    assert len(fig.axes) == 10 and sum("IN" in a.get_ylabel() for a in fig.axes) == 2
    plt.close(fig)


def test_animate_mp4_where_ffmpeg_is_installed(pitch_step, capsys, monkeypatch):
    """With ffmpeg (the system's, else the binary of the test extra's imageio-ffmpeg):
    `--out run.mp4 --fps 10` writes an H.264 video of the same 20 frames of 768 x 384 pixels
    (ffmpeg's own count when it decodes the file)."""
    import re
    import shutil
    import subprocess

    import imageio_ffmpeg
    import matplotlib

    if shutil.which(matplotlib.rcParams["animation.ffmpeg_path"]) is None:
        monkeypatch.setitem(matplotlib.rcParams, "animation.ffmpeg_path",
                            imageio_ffmpeg.get_ffmpeg_exe())

    mp4 = pitch_step / "a.mp4"
    rc, _, err = _cli(capsys, "animate", pitch_step / "run.csv", "--out", mp4, "--fps", 10)
    assert rc == 0, err
    proc = subprocess.run([matplotlib.rcParams["animation.ffmpeg_path"], "-i", str(mp4), "-f",
                           "null", "-"], capture_output=True, text=True)
    assert "768x384" in proc.stderr
    assert int(re.findall(r"frame=\s*(\d+)", proc.stderr)[-1]) == 20
