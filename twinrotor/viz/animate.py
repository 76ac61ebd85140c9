"""An animated view of one run: the helicopter in 3-D beside its angle and voltage traces.

The left panel draws the rig: the base and its post, the beam pitching about the pivot and
yawing about the post, the pitch rotor at the front and the yaw rotor at the back, each with an
arrow along its thrust axis whose length is the rotor's voltage over its limit. The right
panels draw pitch and yaw (deg) against their references and the two voltages (V) with their
limits, over the whole window, with a cursor at the frame's time.

Frames are taken from the 1 kHz log at one frame every ``speed / fps`` seconds of the run, from
the window's start to its end inclusive: ``floor(T fps / speed) + 1`` frames for a window of
``T`` seconds (:func:`frame_times`), played at ``fps`` frames per second. A GIF is written with
Pillow; an MP4 with ffmpeg, where it is installed (:func:`check_output`). Only the moving
artists are drawn again at each frame (blitting over a saved background).

Angles are in rad inside (the log's units); degrees appear only on the labelled axes.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
from matplotlib import animation
from PIL import Image

from twinrotor.errors import TwinrotorInputError
from twinrotor.limits import loads_json
from twinrotor.outdir import SIGNATURE
from twinrotor.viz.plots import plt

__all__ = ["RunLog", "read_run", "log_of_result", "check_output", "frame_times", "animate_run",
           "SUFFIXES", "FIGSIZE", "DPI", "MAX_FRAMES"]

#: The animation formats by file suffix.
SUFFIXES = (".gif", ".mp4")
#: Figure size (inches) and resolution (dots per inch): frames of 768 x 384 pixels.
FIGSIZE = (9.6, 4.8)
DPI = 80
#: At most this many frames in one animation (2 minutes at 20 frames per second): a GIF's
#: frames are held until it is written, 295 kB each at 768 x 384 (700 MB at the limit).
MAX_FRAMES = 2_400

#: The signals the view needs (name, unit in the log).
_NEEDED = (("theta", "rad"), ("psi", "rad"), ("u_theta", "V"), ("u_psi", "V"))
#: The references, drawn where the log has them.
_OPTIONAL = ("ref_theta", "ref_psi")
_KIND = {"rad": "angle", "V": "voltage"}
# the rig drawn to scale of its own (m): pivot height, beam ends, rotor radius, arrow length
_PIVOT_Z = 0.45
_FRONT, _BACK = 0.42, 0.42
_ROTOR_R = 0.09
_ARROW = 0.3


@dataclasses.dataclass
class RunLog:
    """The signals of one run as the view reads them.

    Attributes
    ----------
    t : ndarray (N,)
        Sample times (s).
    signals : dict
        ``{name: ndarray (N,)}`` in the log's units (rad, rad/s, V, ...).
    units : dict
        ``{name: unit}``.
    header : list of str
        The log's comment lines (without their leading ``#``): its provenance.
    name : str
        Where it came from (a file name), for messages.
    notes : tuple of str
        What the reader converted (units), one line each.
    """

    t: np.ndarray
    signals: dict
    units: dict
    header: list = dataclasses.field(default_factory=list)
    name: str = "run"
    notes: tuple = ()

    def provenance(self) -> dict:
        """What the header says: ``controller``, ``config``, ``digest`` (text, where given) and
        ``changed`` (the JSON of ``# changed:``; empty when absent or unreadable)."""
        out = {"changed": {}}
        for line in self.header:
            if line.startswith("changed:"):
                try:
                    changed = loads_json(line[len("changed:"):], "changed")
                except ValueError:  # not JSON, or nested too deeply: as if absent
                    changed = {}
                out["changed"] = changed if isinstance(changed, dict) else {}
            elif line.startswith("twinrotor "):
                for part in line.split(";"):
                    key, _, value = part.strip().partition(" ")
                    if key in ("config", "digest", "controller") and value:
                        out[key] = value.strip()
        return out


def read_run(path, columns=None, rows=None) -> RunLog:
    """A run's log, as ``twinrotor simulate --out`` writes it (``# `` provenance lines, then a
    header of ``name [unit]`` columns, one row per sample), or any log the one reader reads
    (:func:`twinrotor.logfile.read_signals`: CSV, Parquet, .mat with ``rows``; ``columns`` maps
    names; units honoured, converted to SI). Refused in one line
    (:class:`~twinrotor.errors.TwinrotorInputError`): a missing or unreadable file, a missing
    column of the view (t in s; theta, psi in rad; u_theta, u_psi in V), non-numeric or
    non-finite values, fewer than two rows, time that does not increase."""
    from twinrotor.logfile import parse_columns, read_signals

    need = ("t",) + tuple(n for n, _ in _NEEDED)
    if isinstance(columns, str):
        columns = parse_columns(columns, need + _OPTIONAL)
    if isinstance(rows, str):
        rows = [r.strip() for r in rows.split(",") if r.strip()]
    sig = read_signals(path, columns, rows, need=need, optional=_OPTIONAL,
                       aliases={"ref_theta": ("ref_theta", "r_theta"),
                                "ref_psi": ("ref_psi", "r_psi")},
                       kinds={"t": "time", "ref_theta": "angle", "ref_psi": "angle",
                              **{n: _KIND[u] for n, u in _NEEDED}},
                       detect_ms=True, what="run log")
    signals = {n: np.asarray(v, float) for n, v in sig.data.items() if n != "t"}
    t = np.asarray(sig.data["t"], float)
    if t.size < 2:
        raise TwinrotorInputError(f"{path}: {t.size} row(s); expected at least two samples")
    log = RunLog(t, signals, {n: u for n, u in sig.units.items() if n != "t"},
                 list(sig.header), sig.name, tuple(sig.notes))
    _check_log(log)
    return log


def log_of_result(result, header=()) -> RunLog:
    """The :class:`RunLog` of a :class:`~twinrotor.result.SimulationResult` (its logged
    signals, as :func:`read_run` reads them from its CSV; ``header``: its provenance lines)."""
    log = RunLog(np.asarray(result.t, float), {n: np.asarray(result[n], float)
                                               for n in result.names},
                 dict(result.units), list(header), str(result.controller))
    _check_log(log)
    return log


def check_output(path, flag: str = "--out") -> Path:
    """``path`` as the animation's file: its suffix one of :data:`SUFFIXES` (``.mp4`` only
    where ffmpeg is installed), not a directory, its directory writable. Refused in one line,
    before any work."""
    import os

    p = Path(path)
    suffix = p.suffix.lower()
    if p.is_dir():
        raise TwinrotorInputError(f"{flag} {p} is a directory: give a file name ending in "
                                  + " or ".join(SUFFIXES))
    if suffix not in SUFFIXES:
        raise TwinrotorInputError(f"{flag} {p}: unknown animation format {suffix or '(none)'!r}; "
                                  f"valid: {', '.join(SUFFIXES)}")
    if suffix == ".mp4" and not animation.writers.is_available("ffmpeg"):
        raise TwinrotorInputError(f"{flag} {p}: an MP4 needs ffmpeg, which is not installed (not on "
                                  "PATH); install it, or write a .gif (Pillow)")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise TwinrotorInputError(f"{flag} {p}: the directory {parent} does not exist")
    if not os.access(parent, os.W_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise TwinrotorInputError(f"{flag} {p}: cannot write there (permission denied)")
    return p


def frame_times(t, fps: float = 20.0, speed: float = 1.0, start=None, duration=None) -> np.ndarray:
    """The run times (s) of the frames: one every ``speed / fps`` s of the run from ``start``
    (default the log's first sample) to ``start + duration`` (default its last), both inclusive:
    ``floor(T fps / speed) + 1`` frames for a window of T s. Refused in one line: fps or speed
    not positive and finite, a window outside the log, more than :data:`MAX_FRAMES` frames."""
    t = np.asarray(t, float)
    for flag, v in (("--fps", fps), ("--speed", speed)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise TwinrotorInputError(f"{flag} {v!r}: must be a positive number")
    if fps > 100:
        raise TwinrotorInputError(f"--fps {fps:g}: at most 100 frames per second")
    if fps < 0.01:
        raise TwinrotorInputError(f"--fps {fps:g}: at least 0.01 frames per second (a GIF "
                                  "shows a frame for at most 655 s)")
    t0 = float(t[0]) if start is None else float(start)
    if not (math.isfinite(t0) and t[0] - 1e-9 <= t0 < t[-1]):
        raise TwinrotorInputError(f"--start {t0:g} s: must lie within the log, [{t[0]:g}, "
                                  f"{t[-1]:g}) s")
    if duration is not None and not (math.isfinite(float(duration)) and duration > 0):
        raise TwinrotorInputError(f"--duration {duration!r}: must be a positive number of seconds")
    t1 = float(t[-1]) if duration is None else min(t0 + float(duration), float(t[-1]))
    with np.errstate(over="ignore"):
        count = float(np.floor((t1 - t0) * np.float64(fps / speed) + 1e-9)) + 1.0
    if not count <= MAX_FRAMES:  # in floating point: a tiny --speed gives inf, not an integer
        many = f"{count:,.0f}" if count < 1e9 else f"{count:.3g}" if math.isfinite(count) \
            else "more than 1e308"
        raise TwinrotorInputError(
            f"{many} frames ({t1 - t0:g} s at --fps {fps:g}, --speed {speed:g}): at most "
            f"{MAX_FRAMES:,}; raise --speed, lower --fps or shorten --duration")
    return t0 + np.arange(int(count)) * (speed / fps)


def animate_run(log: RunLog, path, fps: float = 20.0, speed: float = 1.0, start=None,
                duration=None, u_max=None, title=None, progress=None) -> Path:
    """Write the animation of ``log`` to ``path`` (``.gif`` or ``.mp4``, :func:`check_output`).

    Parameters
    ----------
    log : RunLog
    path : str or Path
    fps : float
        Frames per second of the animation (default 20).
    speed : float
        Run seconds per second of playback (default 1: real time; 2: twice as fast).
    start, duration : float, optional
        The window of the run shown (s; default the whole log).
    u_max : (float, float), optional
        The voltage limits of the pitch and yaw rotors (V): the thrust arrows' full length and
        the dotted lines of the voltage panel; default the largest |voltage| of the log.
    title : str, optional
        The figure's title (default the log's controller and configuration).
    progress : callable, optional
        Called with the number of frames written so far.

    Returns
    -------
    Path
        ``path``.
    """
    from twinrotor.outdir import atomic_path

    path = check_output(path)
    times = frame_times(log.t, fps, speed, start, duration)
    t, s = log.t, log.signals
    idx = np.clip(np.searchsorted(t, times - 1e-9), 0, len(t) - 1)
    # the thrust follows the rotor's voltage (the lag's output where the log has one)
    vt = s.get("v_theta", s["u_theta"])
    vp = s.get("v_psi", s["u_psi"])
    if u_max is None:
        u_max = (max(float(np.max(np.abs(s["u_theta"]))), 1e-9),
                 max(float(np.max(np.abs(s["u_psi"]))), 1e-9))
    view = _View(log, times, u_max, title or _title(log))
    writer = (_GifWriter(fps=fps) if path.suffix.lower() == ".gif"
              else _Mp4Writer(fps=fps, codec="libx264", extra_args=["-pix_fmt", "yuv420p"]))
    with atomic_path(path) as tmp:
        with writer.saving(view.fig, str(tmp), dpi=DPI):
            for k, (i, tk) in enumerate(zip(idx, times)):
                view.update(tk, s["theta"][i], s["psi"][i], vt[i], vp[i])
                writer.grab_frame()
                if progress:
                    progress(k + 1)
    plt.close(view.fig)
    return path


# ------------------------------------------------------------------------------------------------
class _GifWriter(animation.PillowWriter):
    """Pillow's GIF writer reading the blitted canvas (no second draw of the figure), every
    frame mapped to the first frame's palette (one adaptive quantisation, not one per frame)."""

    def setup(self, fig, outfile, dpi=None):
        super().setup(fig, outfile, dpi=dpi)
        self._palette = None

    def grab_frame(self, **savefig_kwargs):
        canvas = self.fig.canvas
        im = Image.frombuffer("RGBA", canvas.get_width_height(), canvas.buffer_rgba(), "raw",
                              "RGBA", 0, 1).convert("RGB")
        if self._palette is None:
            self._palette = im.quantize(255, method=Image.Quantize.FASTOCTREE)
        self._frames.append(im.quantize(palette=self._palette, dither=Image.Dither.NONE))

    def finish(self):
        self._frames[0].save(self.outfile, format="GIF", save_all=True,
                             append_images=self._frames[1:],
                             duration=int(round(1000 / self.fps)), loop=0,
                             comment=SIGNATURE)  # the tool's own (twinrotor.outdir)


class _Mp4Writer(animation.FFMpegWriter):
    """matplotlib's ffmpeg pipe fed with the blitted canvas (raw RGBA frames)."""

    def grab_frame(self, **savefig_kwargs):
        self._proc.stdin.write(bytes(self.fig.canvas.buffer_rgba()))


def _check_log(log):
    t = log.t
    bad = [n for n in ("t", "theta", "psi", "u_theta", "u_psi")
           if not np.all(np.isfinite(t if n == "t" else log.signals[n]))]
    if bad:
        raise TwinrotorInputError(f"{log.name}: non-finite values in {', '.join(bad)} (a diverged "
                                  "run cannot be animated)")
    if len(t) < 2 or not np.all(np.diff(t) > 0):
        raise TwinrotorInputError(f"{log.name}: the time column must increase from sample to "
                                  "sample (at least two samples)")


def _title(log):
    p = log.provenance()
    parts = [str(p.get("controller", log.name))]
    if "config" in p:
        parts.append(f"config {p['config']}")
    if "digest" in p:
        parts.append(f"digest {p['digest'][:12]}")
    return ", ".join(parts)


def _rot(theta, psi):
    """Body to world: yaw psi about the vertical, then pitch theta nose up about the pivot."""
    ct, st, cp, sp = math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
    Rz = np.array([[cp, -sp, 0.0], [sp, cp, 0.0], [0.0, 0.0, 1.0]])
    Ry = np.array([[ct, 0.0, -st], [0.0, 1.0, 0.0], [st, 0.0, ct]])  # x towards +z: nose up
    return Rz @ Ry


_RING = np.linspace(0.0, 2 * math.pi, 25)


class _View:
    """The figure and its moving artists; :meth:`update` moves them to one sample."""

    def __init__(self, log, times, u_max, title):
        t, s = log.t, log.signals
        sel = (t >= times[0] - 1e-9) & (t <= times[-1] + 1e-9)
        step = max(1, int(np.count_nonzero(sel) // 1500))  # traces at most ~1500 points
        tt = t[sel][::step]
        self.u_max = (float(u_max[0]), float(u_max[1]))
        fig = plt.figure(figsize=FIGSIZE, dpi=DPI)
        gs = fig.add_gridspec(3, 2, width_ratios=(1.0, 1.25), left=0.02, right=0.98, top=0.9,
                              bottom=0.1, hspace=0.35, wspace=0.18)
        ax3 = fig.add_subplot(gs[:, 0], projection="3d")
        ax3.set_axis_off()
        ax3.set_xlim(-0.5, 0.5)
        ax3.set_ylim(-0.5, 0.5)
        ax3.set_zlim(0.0, 0.9)
        ax3.set_box_aspect((1.0, 1.0, 0.9), zoom=1.45)
        ax3.view_init(elev=22, azim=-60)
        # the floor, the base and the post, and yaw zero (dashed) on the floor
        sq = np.array([[-0.45, -0.45], [0.45, -0.45], [0.45, 0.45], [-0.45, 0.45], [-0.45, -0.45]])
        ax3.plot(sq[:, 0], sq[:, 1], 0.0, color="0.8", lw=0.8)
        ax3.plot(0.12 * np.cos(_RING), 0.12 * np.sin(_RING), 0.0, color="0.3", lw=1.5)
        ax3.plot([0, 0], [0, 0], [0, _PIVOT_Z], color="0.3", lw=3)
        ax3.plot([0, 0.45], [0, 0], [0, 0], color="0.6", lw=0.8, ls="--")
        self.beam, = ax3.plot([], [], [], color="k", lw=3)
        self.rotor_p, = ax3.plot([], [], [], color="C0", lw=1.5)
        self.rotor_y, = ax3.plot([], [], [], color="C1", lw=1.5)
        self.arrow_p, = ax3.plot([], [], [], color="C0", lw=2)
        self.arrow_y, = ax3.plot([], [], [], color="C1", lw=2)
        ax3.text2D(0.02, 0.02, "arrows: thrust, voltage / limit\nfront: pitch rotor (C0), "
                   "back: yaw rotor (C1)", transform=ax3.transAxes, fontsize=7, color="0.3")
        self.ax3 = ax3
        axes = [fig.add_subplot(gs[i, 1]) for i in range(3)]
        for a, (sig, ref, label) in zip(axes, (("theta", "ref_theta", "pitch (deg)"),
                                               ("psi", "ref_psi", "yaw (deg)"))):
            if ref in s:
                a.plot(tt, np.degrees(s[ref][sel][::step]), "k--", lw=0.8, label="reference")
            a.plot(tt, np.degrees(s[sig][sel][::step]), lw=1.1, color="C0" if sig == "theta"
                   else "C1", label=sig)
            a.set_ylabel(label, fontsize=8)
            a.legend(fontsize=7, loc="lower right")
        a = axes[2]
        a.plot(tt, s["u_theta"][sel][::step], lw=0.9, color="C0", label="u_theta")
        a.plot(tt, s["u_psi"][sel][::step], lw=0.9, color="C1", label="u_psi")
        for lim, c in zip(self.u_max, ("C0", "C1")):
            for sign in (-1, 1):
                a.axhline(sign * lim, color=c, lw=0.6, ls=":")
        a.set_ylabel("voltage (V)", fontsize=8)
        a.set_xlabel("Time (s)", fontsize=8)
        a.legend(fontsize=7, loc="lower right", ncol=2)
        self.cursors = []
        for a in axes:
            a.set_xlim(times[0], max(times[-1], times[0] + 1e-3))
            a.grid(alpha=0.3)
            a.tick_params(labelsize=7)
            self.cursors.append(a.axvline(times[0], color="r", lw=1.0))
        self.clock = axes[0].set_title("", fontsize=9, loc="right")
        fig.suptitle(title, fontsize=9)
        self.fig = fig
        self.moving = [self.beam, self.rotor_p, self.rotor_y, self.arrow_p, self.arrow_y,
                       *self.cursors, self.clock]
        for a in self.moving:
            a.set_animated(True)
        fig.canvas.draw()
        self.background = fig.canvas.copy_from_bbox(fig.bbox)

    def update(self, t, theta, psi, v_theta, v_psi):
        R = _rot(float(theta), float(psi))
        pivot = np.array([0.0, 0.0, _PIVOT_Z])
        ex, ey, ez = R[:, 0], R[:, 1], R[:, 2]
        front, back = pivot + _FRONT * ex, pivot - _BACK * ex
        self.beam.set_data_3d(*np.column_stack([back, front]))
        ring = np.cos(_RING)[:, None], np.sin(_RING)[:, None]
        # the pitch rotor's disc lies in the body x-y plane (thrust along body z), the yaw
        # rotor's in the x-z plane (thrust along -body y: positive voltage, positive yaw)
        disc_p = front + _ROTOR_R * (ring[0] * ex + ring[1] * ey)
        disc_y = back + _ROTOR_R * (ring[0] * ex + ring[1] * ez)
        self.rotor_p.set_data_3d(*disc_p.T)
        self.rotor_y.set_data_3d(*disc_y.T)
        self.arrow_p.set_data_3d(*_arrow(front, ez * _ARROW * v_theta / self.u_max[0], ex).T)
        self.arrow_y.set_data_3d(*_arrow(back, -ey * _ARROW * v_psi / self.u_max[1], ex).T)
        for c in self.cursors:
            c.set_xdata([t, t])
        self.clock.set_text(f"t = {t:.2f} s")
        canvas = self.fig.canvas
        canvas.restore_region(self.background)
        for a in self.moving:
            (a.axes or self.fig).draw_artist(a)
        canvas.blit(self.fig.bbox)


def _arrow(base, vec, side):
    """A polyline base -> tip with a head of two strokes (in the plane of ``vec`` and ``side``)."""
    tip = base + vec
    n = float(np.linalg.norm(vec))
    if n < 1e-9:
        return np.vstack([base, base])
    d = vec / n
    h = min(0.05, 0.4 * n)
    return np.vstack([base, tip, tip - h * d + 0.5 * h * side, tip, tip - h * d - 0.5 * h * side])
