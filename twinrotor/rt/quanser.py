"""The runner's back-end for Quanser's HIL SDK (``quanser.hardware``), where it is installed.

A rig owner with Quanser hardware (a Q8-USB, a Q2-USB, ...) runs the exported controller in the
generated runner's own loop (:func:`twinrotor.rt.runner.runner_library`: ``twinrotor_run``, with its
timing log, watchdog and safety limits) over :class:`QuanserIO`, a ``twinrotor_io``
(``twinrotor_io.h``) written in Python on Quanser's Python HIL API:

- ``HIL(board, identifier)`` opens the card; the encoders are zeroed at the start
  (``set_encoder_counts``), where the rig rests at the configuration's start angle (on the lower
  stop with ``sim.start = on-stop``);
- a reading is ``read_encoder(channels, 2, counts)`` (immediate I/O, the runner's clock paces the
  loop) or, with ``task=True``, ``task_read_encoder`` of an encoder-reader task started at 1 /
  ``sim.dt`` on the card's clock (``task_create_encoder_reader``, ``task_start``: the card paces
  the loop, the runner runs lock-step); counts become rad as angle = start + sign 2 pi counts /
  ``sensor.counts_*`` (4096 and 8192 counts/rev on the Quanser 2-DOF helicopter, user manual
  2.1.4), the rates the backward difference (read only by the ``exact`` estimator);
- a command is ``write_analog(channels, 2, volts / gain)``: the controller's volts at the motor
  through the amplifier's gain (``amplifier_gain``, V/V: set it to your amplifier's), limited to
  the card's +/- ``daq_limit`` V and to the plant's +/- ``u_*_max``; the runner's safety limit and
  watchdog zero it, and the card is left at 0 V and closed at the end (``close``).

The SDK is Quanser's and is imported only when :class:`QuanserIO` is opened; without it the
back-end says so in one line. Everything else (the loop, the limits, the log) is the same C as
over UDP or a serial line.
"""

from __future__ import annotations

import ctypes
import importlib
import math
from pathlib import Path

import numpy as np

from twinrotor.errors import TwinrotorInputError
from twinrotor.rt.runner_c import LOG_COLUMNS

__all__ = ["QuanserIO", "run_quanser", "RunOptions", "RunSummary", "Message", "IO"]


class Message(ctypes.Structure):
    """``twinrotor_msg`` (twinrotor_proto.h)."""

    _fields_ = [("kind", ctypes.c_uint), ("n", ctypes.c_uint), ("seq", ctypes.c_uint64),
                ("ack", ctypes.c_uint64), ("t", ctypes.c_double), ("v", ctypes.c_double * 8)]


_START = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.POINTER(Message), ctypes.c_double)
_READ = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_uint64, ctypes.POINTER(Message),
                         ctypes.c_double)
_WRITE = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_uint64, ctypes.c_uint64,
                          ctypes.c_double, ctypes.POINTER(ctypes.c_double))
_CLOSE = ctypes.CFUNCTYPE(None, ctypes.c_void_p)


class IO(ctypes.Structure):
    """``twinrotor_io`` (twinrotor_io.h)."""

    _fields_ = [("ctx", ctypes.c_void_p), ("start", _START), ("read", _READ), ("write", _WRITE),
                ("close", _CLOSE), ("refused", ctypes.c_long)]


class RunOptions(ctypes.Structure):
    """``twinrotor_run_opts`` (twinrotor_runner.h)."""

    _fields_ = [("n", ctypes.c_long), ("period", ctypes.c_double), ("lockstep", ctypes.c_int),
                ("timeout", ctypes.c_double), ("budget", ctypes.c_double),
                ("watchdog", ctypes.c_double), ("theta_limit", ctypes.c_double),
                ("rt", ctypes.c_int), ("priority", ctypes.c_int), ("start_timeout", ctypes.c_double)]


class RunSummary(ctypes.Structure):
    """``twinrotor_run_summary`` (twinrotor_runner.h)."""

    _fields_ = [("samples", ctypes.c_long), ("misses", ctypes.c_long), ("stale", ctypes.c_long),
                ("holds", ctypes.c_long), ("watchdog_at", ctypes.c_long),
                ("safety_at", ctypes.c_long), ("sched_fifo", ctypes.c_int),
                ("mlocked", ctypes.c_int), ("status", ctypes.c_int), ("refused", ctypes.c_long),
                ("z_final", ctypes.c_double * 256)]


class QuanserIO:
    """A ``twinrotor_io`` on Quanser's HIL SDK (module docstring).

    Parameters
    ----------
    config : Config
        The rig's configuration: ``sim.dt``, the start angle, ``sensor.counts_*``, the voltage
        limits.
    board, identifier : str
        The card, as ``HIL(board, identifier)`` opens it (``"q8_usb"``, ``"0"``).
    encoder_channels, analog_channels : (int, int)
        The pitch and yaw channels.
    amplifier_gain : float or (float, float)
        The amplifier's gain (V at the motor per V at the card).
    signs : (int, int)
        +1 or -1: the encoder's and the amplifier's direction against the model's signs.
    daq_limit : float
        The card's analog output range (V).
    task : bool
        Read through an encoder-reader task on the card's clock (the card paces the loop).
    """

    def __init__(self, config, board="q8_usb", identifier="0", encoder_channels=(0, 1),
                 analog_channels=(0, 1), amplifier_gain=3.0, signs=(1, 1), daq_limit=10.0,
                 task=False):
        from twinrotor.params import start_angle

        try:
            hw = importlib.import_module("quanser.hardware")
        except ImportError:
            raise TwinrotorInputError("the Quanser back-end needs Quanser's HIL SDK for Python "
                                      "(quanser.hardware), which is not installed; install it "
                                      "from Quanser's SDK, or use --udp / --serial") from None
        self.hw = hw
        self.dt = float(config.value("sim.dt"))
        self.counts = np.array([config.value("sensor.counts_pitch"),
                                config.value("sensor.counts_yaw")], dtype=float)
        self.start = np.array([start_angle(config), config.value("sim.psi0")], dtype=float)
        plant = config.true_plant()
        self.u_max = np.array([plant.u_p_max, plant.u_y_max])
        g = np.broadcast_to(np.asarray(amplifier_gain, dtype=float), (2,))
        if np.any(g <= 0) or not np.all(np.isfinite(g)):
            raise TwinrotorInputError(f"amplifier_gain {amplifier_gain!r}: must be positive")
        self.gain, self.signs = g.copy(), np.array(signs, dtype=float)
        self.daq_limit = float(daq_limit)
        self.enc = np.array(encoder_channels, dtype=np.uint32)
        self.ana = np.array(analog_channels, dtype=np.uint32)
        self.buf = np.zeros(2, dtype=np.int32)
        self.out = np.zeros(2, dtype=np.float64)
        self.task_mode, self.task = bool(task), None
        self.card = hw.HIL(board, identifier)
        self.seq, self.prev = 0, None
        self.written = []  # the card's outputs (V), for the log of what was sent
        self._io = IO(None, _START(self._start), _READ(self._read), _WRITE(self._write),
                      _CLOSE(self._close), 0)

    @property
    def io(self) -> IO:
        """The ``twinrotor_io`` struct to hand to ``twinrotor_run``."""
        return self._io

    def _reading(self, m):
        ang = self.start + self.signs * 2 * math.pi * self.buf.astype(float) / self.counts
        rate = np.zeros(2) if self.prev is None else (ang - self.prev) / self.dt
        self.prev = ang
        m.kind, m.n, m.seq, m.ack, m.t = 2, 4, self.seq, 2 ** 64 - 1, self.seq * self.dt
        for i, v in enumerate((*ang, *rate)):
            m.v[i] = v

    def _start(self, ctx, m, timeout):
        try:
            self.card.set_encoder_counts(self.enc, 2, np.zeros(2, dtype=np.int32))
            self.card.write_analog(self.ana, 2, np.zeros(2))
            if self.task_mode:
                self.task = self.card.task_create_encoder_reader(1000, self.enc, 2)
                self.card.task_start(self.task, self.hw.Clock.HARDWARE_CLOCK_0, 1.0 / self.dt,
                                     2 ** 31 - 1)
                self.card.task_read_encoder(self.task, 1, self.buf)
            else:
                self.card.read_encoder(self.enc, 2, self.buf)
        except self.hw.HILError:
            return -1
        self.seq = 0
        self._reading(m.contents)
        return 0

    def _read(self, ctx, after, m, timeout):
        try:
            if self.task is not None:
                self.card.task_read_encoder(self.task, 1, self.buf)  # blocks to the card's tick
            else:
                self.card.read_encoder(self.enc, 2, self.buf)
        except self.hw.HILError:
            return -1
        self.seq += 1
        self._reading(m.contents)
        return 1

    def _write(self, ctx, seq, ack, t, u):
        volts = np.clip(np.array([u[0], u[1]]), -self.u_max, self.u_max)
        self.out[:] = np.clip(self.signs * volts / self.gain, -self.daq_limit, self.daq_limit)
        try:
            self.card.write_analog(self.ana, 2, self.out)
        except self.hw.HILError:
            return -1
        self.written.append(self.out.copy())
        return 0

    def _close(self, ctx):
        try:
            self.out[:] = 0.0
            self.card.write_analog(self.ana, 2, self.out)
            if self.task is not None:
                self.card.task_stop(self.task)
                self.card.task_delete(self.task)
        finally:
            self.card.close()


def run_quanser(directory, config, n=None, io=None, watchdog=0.05, theta_limit=None,
                rt=True, **io_options):
    """Run the runner of ``directory`` (written by :func:`twinrotor.rt.runner.write_runner`) on
    a Quanser card through :class:`QuanserIO` for ``n`` samples (default the configuration's).

    Returns ``(log, summary, io)``: the runner's log (samples x
    :data:`~twinrotor.rt.runner_c.LOG_COLUMNS`), its :class:`RunSummary` and the back-end.
    """
    from twinrotor.rt.runner import SAFETY_MARGIN, runner_library

    io = io or QuanserIO(config, **io_options)
    lib = ctypes.CDLL(str(runner_library(Path(directory))))
    lib.twinrotor_run.argtypes = [ctypes.POINTER(IO), ctypes.POINTER(RunOptions),
                                  ctypes.c_void_p, ctypes.POINTER(RunSummary)]
    lib.twinrotor_run.restype = ctypes.c_int
    if lib.twinrotor_run_ncol() != len(LOG_COLUMNS):
        raise RuntimeError(f"{directory}: the runner library's log has another layout")
    n = int(config.n_steps if n is None else n)
    limit = config.true_plant().theta_max + SAFETY_MARGIN if theta_limit is None else theta_limit
    dt = float(config.value("sim.dt"))
    opts = RunOptions(n, dt, 1 if io.task_mode else 0, 1.0, 0.5 * dt, watchdog, limit,
                      1 if rt else 0, 80, 5.0)
    log = np.empty((n, len(LOG_COLUMNS)))
    summary = RunSummary()
    lib.twinrotor_run(ctypes.byref(io.io), ctypes.byref(opts), log.ctypes.data,
                      ctypes.byref(summary))
    io.io.close(None)
    return log[:summary.samples], summary, io
