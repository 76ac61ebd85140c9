"""The plant server: the compiled plant (:mod:`twinrotor.rt.plant`) answering a runner.

:class:`PlantServer` serves one experiment at a time over a :class:`UdpTransport` (loopback by
default) or a :class:`SerialTransport` (a serial line or a pty), in one of two modes:

``lockstep``
    each command is answered before the next sample: START (re)starts the plant at rest and is
    answered with the measurement of sample 0 (and the reading at rest); CMD k, which must be the
    next sample's, advances the plant one sample and is answered with MEAS k + 1. The run is
    deterministic: it is :func:`twinrotor.simulate`'s run (:mod:`twinrotor.rt.sil` checks it).
``realtime``
    after START the plant runs on its own clock (absolute times on the monotonic clock, every
    ``sim.dt``), applies the newest command it has received (the trim voltages before the first,
    as the loop holds the rig before t = 0), and sends a MEAS each sample acknowledging the
    command it applied; a late tick is caught up (counted in ``overruns``), as a real rig does
    not wait.

A message that is not valid (:func:`twinrotor.rt.protocol.unpack`: size, magic, kind, value
count, a NaN or infinite value), out of sequence (a CMD other than the next sample's in
lock-step, or not newer than the last applied in real time; any CMD before START), from an
address other than the runner's, or a frame whose CRC is wrong, is counted in
:attr:`PlantServer.counters` under its reason and refused: it changes nothing and is not
answered. The server stops after ``n`` samples (``sim.duration / sim.dt``), on STOP from its
runner, or when :meth:`PlantServer.stop` is called (the command line calls it on SIGINT and
SIGTERM).

The command of the loop's ``sim.io_delay`` d (when the configuration has one) reaches the plant d
samples after it was computed: in lock-step the server keeps the queue of the last d commands,
the trim voltages before the first (the loop's model of the rig's I/O latency); in real time the
latency is the transport's own.
"""

from __future__ import annotations

import collections
import os
import select
import socket
import threading
import time

import numpy as np

from twinrotor.errors import TwinrotorInputError
from twinrotor.rt import protocol as proto
from twinrotor.rt.plant import ROW, PlantSide

__all__ = ["PlantServer", "UdpTransport", "SerialTransport", "ServerRun", "serve", "MODES", "REASONS",
           "parse_address", "io_delay"]

MODES = ("lockstep", "realtime")
#: The columns of a plant row that hold the controller's command.
_U = [ROW.index("u_theta"), ROW.index("u_psi")]
#: The reasons a message is refused (the counters ``refused_<reason>``).
REASONS = ("size", "magic", "kind", "count", "value", "sequence", "peer", "crc")


def parse_address(text: str, flag: str = "--udp") -> tuple[str, int]:
    """``(host, port)`` of ``HOST:PORT``; refused in one line otherwise."""
    host, sep, port = str(text).rpartition(":")
    try:
        p = int(port)
    except ValueError:
        p = -1
    if not sep or not host or not 0 <= p <= 65535:
        raise TwinrotorInputError(f"{flag} {text!r}: expected HOST:PORT (e.g. 127.0.0.1:47800)")
    return host, p


def io_delay(config) -> int:
    """The configuration's ``sim.io_delay`` (samples; 0 where the loop has no such parameter)."""
    try:
        return int(config.value("sim.io_delay"))
    except (KeyError, TwinrotorInputError):
        return 0


class UdpTransport:
    """A UDP socket bound to ``host:port`` (port 0: any free port, :attr:`address` says which)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, port))
        except OSError as exc:
            self.sock.close()
            raise TwinrotorInputError(f"--udp {host}:{port}: cannot bind ({exc.strerror})") from None
        self.sock.setblocking(False)
        self.address = self.sock.getsockname()

    def fileno(self):
        return self.sock.fileno()

    def receive(self):
        """``[(message bytes, peer), ...]`` of what is waiting, and the CRC failures (0)."""
        out = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return out, 0
            except ConnectionRefusedError:  # an ICMP error of an earlier send
                continue
            out.append((data, addr))

    def send(self, data: bytes, peer) -> None:
        try:
            self.sock.sendto(data, peer)
        except (BlockingIOError, ConnectionRefusedError, InterruptedError):
            pass  # a datagram lost, as the network may lose one

    def close(self):
        self.sock.close()


class SerialTransport:
    """A serial line (or the master side of a pty, ``os.openpty()``) open as ``fd``, framed as
    :func:`twinrotor.rt.protocol.frame` says."""

    def __init__(self, fd: int):
        self.fd = fd
        os.set_blocking(fd, False)
        self.reader = proto.FrameReader()
        self.address = "serial"

    def fileno(self):
        return self.fd

    def receive(self):
        before = self.reader.refused
        out = []
        while True:
            try:
                data = os.read(self.fd, 4096)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # the other side closed (EIO on a pty)
                break
            if not data:
                break
            out += [(m, "serial") for m in self.reader.feed(data)]
        return out, self.reader.refused - before

    def send(self, data: bytes, peer) -> None:
        buf = proto.frame(data)
        while buf:
            try:
                n = os.write(self.fd, buf)
            except (BlockingIOError, InterruptedError):
                select.select([], [self.fd], [], 0.01)
                continue
            except OSError:
                return
            buf = buf[n:]

    def close(self):
        pass  # the caller owns the descriptor


class ServerRun:
    """What a served experiment recorded: ``rows`` (n x :data:`~twinrotor.rt.plant.ROW`), the
    measurements sent ``y`` (n + 1 x 4, row k the reading of sample k), ``applied_seq`` (the
    command applied in each sample, -1: the trim voltages), the ``counters``, ``samples`` served,
    and ``ticks`` (real time: each tick's wall time after START, s)."""

    def __init__(self, n, counters):
        self.rows = np.full((n, len(ROW)), np.nan)
        self.y = np.full((n + 1, 4), np.nan)
        self.applied_seq = np.full(n, -1, dtype=np.int64)
        self.ticks = np.full(n, np.nan)
        self.samples = 0
        self.counters = counters
        self.y_rest = np.full(4, np.nan)


class PlantServer:
    """The plant of ``plant`` (a :class:`~twinrotor.rt.plant.PlantSide`) served over
    ``transport`` (module docstring).

    Parameters
    ----------
    plant : PlantSide
    transport : UdpTransport or SerialTransport
    mode : {"lockstep", "realtime"}
    n : int, optional
        Samples to serve (default the configuration's ``sim.duration / sim.dt``).
    """

    def __init__(self, plant: PlantSide, transport, mode: str = "lockstep", n: int | None = None):
        if mode not in MODES:
            raise TwinrotorInputError(f"mode {mode!r}: valid: {', '.join(MODES)}")
        self.plant, self.transport, self.mode = plant, transport, mode
        self.n = int(plant.n if n is None else n)
        if self.n < 1:
            raise TwinrotorInputError(f"the plant server needs at least one sample, got {self.n}")
        self.delay = io_delay(plant.config) if mode == "lockstep" else 0
        self.lib = plant.compiled()
        self.counters = {"received": 0, "accepted": 0, "replies": 0, "starts": 0, "overruns": 0,
                         **{f"refused_{r}": 0 for r in REASONS}}
        self._stop = threading.Event()
        self.run = None

    @property
    def address(self):
        return self.transport.address

    def stop(self) -> None:
        """End :meth:`serve` (from a signal handler or another thread)."""
        self._stop.set()

    # ----------------------------------------------------------------------------------------
    def serve(self, idle_timeout: float | None = None) -> ServerRun:
        """Serve until the experiment's end, STOP, :meth:`stop`, or ``idle_timeout`` seconds
        without a valid message; returns the :class:`ServerRun` (also :attr:`run`)."""
        P = np.ascontiguousarray(self.plant.P, dtype=np.float64)
        nz = len(self.plant.zp)
        self._P, self._zp = P, np.zeros(nz)
        self._y, self._y_rest, self._u_trim = np.zeros(4), np.zeros(4), np.zeros(2)
        self._u, self._w, self._row = np.zeros(2), np.zeros(2), np.zeros(len(ROW))
        self.run = ServerRun(self.n, self.counters)
        self._peer = None
        self._k = -1  # -1: no experiment yet
        self._done = False
        self._last_valid = time.monotonic()
        if self.mode == "lockstep":
            self._serve_lockstep(idle_timeout)
        else:
            self._serve_realtime(idle_timeout)
        return self.run

    def _restart(self, peer):
        self.counters["starts"] += 1
        self._peer = peer
        self.lib.start(self._P, self._zp, self._y, self._y_rest, self._u_trim)
        self.run.y[0] = self._y
        self.run.y_rest[:] = self._y_rest
        self._queue = collections.deque([self._u_trim.copy() for _ in range(self.delay)])
        self._latest = self._u_trim.copy()
        self._latest_seq = -1
        self._k = 0
        self._t_start = time.monotonic()
        self._next_tick = self._t_start + self.plant.dt
        self.transport.send(proto.pack(proto.MEAS, 0, proto.NONE, 0.0,
                                       (*self._y, *self._y_rest)), peer)
        self.counters["replies"] += 1

    def _advance(self, u, seq):
        """One plant sample k with the voltages u (applied through the delay queue)."""
        k = self._k
        command = np.array(u, dtype=float)
        if self.delay:
            self._queue.append(command)
            u = self._queue.popleft()
        self._u[:] = u
        self.lib.cmd(self._P, self._zp, self._u, self._w, self._y, self._row)
        self.run.rows[k] = self._row
        # the log's and the metrics' voltages are the controller's command of this sample, as in
        # the loop; the plant held the command of d samples ago (v_* with a rotor lag)
        self.run.rows[k, _U] = command
        self.run.y[k + 1] = self._y
        self.run.applied_seq[k] = seq
        self._k = k + 1
        self.run.samples = self._k
        self.transport.send(proto.pack(proto.MEAS, k + 1, proto.NONE if seq < 0 else seq,
                                       (k + 1) * self.plant.dt, self._y), self._peer)
        self.counters["replies"] += 1
        if self._k >= self.n:
            self._done = True

    def _refuse(self, reason):
        self.counters[f"refused_{reason}"] += 1

    def _handle(self, data, peer):
        """One received message; returns it when it is a valid CMD for this experiment."""
        c = self.counters
        c["received"] += 1
        msg, why = proto.unpack(data)
        if msg is None:
            self._refuse(why)
            return None
        if msg.kind == proto.MEAS:
            self._refuse("kind")  # the plant is sent no measurements
            return None
        if msg.kind == proto.START:
            if self._peer is not None and peer != self._peer and self._k >= 0:
                self._refuse("peer")
                return None
            c["accepted"] += 1
            self._last_valid = time.monotonic()
            self._restart(peer)
            return None
        if self._peer is None or peer != self._peer:
            self._refuse("peer" if self._peer is not None else "sequence")
            return None
        if msg.kind == proto.STOP:
            c["accepted"] += 1
            self._done = True
            return None
        return msg  # a CMD: its sequence is the mode's to judge

    def _wait(self, timeout):
        try:
            r, _, _ = select.select([self.transport], [], [], max(timeout, 0.0))
        except InterruptedError:
            return False
        return bool(r)

    def _receive(self):
        msgs, bad_crc = self.transport.receive()
        if bad_crc:
            self.counters["received"] += bad_crc
            self.counters["refused_crc"] += bad_crc
        return msgs

    def _serve_lockstep(self, idle_timeout):
        while not self._done and not self._stop.is_set():
            if idle_timeout is not None and time.monotonic() - self._last_valid > idle_timeout:
                break
            if not self._wait(0.1):
                continue
            for data, peer in self._receive():
                if self._done:
                    break
                msg = self._handle(data, peer)
                if msg is None:
                    continue
                if msg.seq != self._k:
                    self._refuse("sequence")
                    continue
                self.counters["accepted"] += 1
                self._last_valid = time.monotonic()
                self._advance(msg.values, msg.seq)

    def _serve_realtime(self, idle_timeout):
        dt = self.plant.dt
        self._next_tick = None
        while not self._done and not self._stop.is_set():
            now = time.monotonic()
            if idle_timeout is not None and now - self._last_valid > idle_timeout:
                break
            if self._next_tick is not None and now >= self._next_tick:
                late = int((now - self._next_tick) // dt)
                for _ in range(late + 1):  # a late tick is caught up: a rig does not wait
                    self.run.ticks[self._k] = time.monotonic() - self._t_start
                    self._advance(self._latest, self._latest_seq)
                    self._next_tick += dt
                    if self._done:
                        break
                self.counters["overruns"] += late
                continue
            timeout = 0.1 if self._next_tick is None else self._next_tick - now
            if not self._wait(min(timeout, 0.1)):
                continue
            for data, peer in self._receive():
                msg = self._handle(data, peer)
                if msg is None:
                    continue
                if msg.seq <= self._latest_seq:
                    self._refuse("sequence")
                    continue
                self.counters["accepted"] += 1
                self._last_valid = time.monotonic()
                self._latest = np.array(msg.values, dtype=float)
                self._latest_seq = msg.seq


def serve(plant: PlantSide, transport, mode="lockstep", n=None, idle_timeout=None) -> ServerRun:
    """:class:`PlantServer` ``(plant, transport, mode, n).serve(idle_timeout)``."""
    return PlantServer(plant, transport, mode, n).serve(idle_timeout)

