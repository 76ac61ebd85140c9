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
     "at most 10,000"),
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
