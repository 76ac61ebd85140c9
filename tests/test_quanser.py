"""The runner's Quanser back-end (twinrotor.rt.quanser) against a STAND-IN for Quanser's HIL SDK.

Quanser's SDK (``quanser.hardware``) is not installable here. The stand-in below is written for
this test: a module ``quanser.hardware`` with the SDK's names and call signatures (``HIL(board,
identifier)``, ``read_encoder(channels, num_channels, buffer)``, ``write_analog(channels,
num_channels, buffer)``, ``set_encoder_counts``, ``task_create_encoder_reader``, ``task_start``,
``task_read_encoder``, ``task_stop``, ``task_delete``, ``close``, ``HILError``, ``Clock``) whose
"card" is the compiled plant: its encoders count the plant's angles from where the rig rests
(4096 and 8192 counts/rev), its analog outputs times the amplifier's gain drive the plant. It
checks what the back-end does with the SDK, not the SDK."""

import math
import shutil
import sys
import types

import numpy as np
import pytest

from twinrotor.errors import TwinrotorInputError
from twinrotor.params import Config
from twinrotor.rt.plant import ROW, PlantSide
from twinrotor.rt.runner import write_runner
from twinrotor.rt.runner_c import LOG_COLUMNS

pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")

COL = {n: i for i, (n, _) in enumerate(LOG_COLUMNS)}
CFG = Config.rig("quanser").with_overrides({"sim.duration": 2.0})
GAIN = 3.0


class _StandInCard:
    """The card of the stand-in SDK: the compiled plant behind the SDK's calls."""

    def __init__(self, board, identifier, jump_at=None):
        self.plant = PlantSide(CFG, "pid-afc")
        self.lib, self.P = self.plant.compiled(), self.plant.P
        self.zp, self.y = np.zeros(len(self.plant.zp)), np.zeros(4)
        yr, ut = np.zeros(4), np.zeros(2)
        self.lib.start(self.P, self.zp, self.y, yr, ut)
        self.x = self.zp[:2].copy()
        self.origin = self.x.copy()
        self.u, self.row = np.zeros(2), np.zeros(len(ROW))
        self.reads, self.outputs, self.closed, self.jump_at = 0, [], False, jump_at
        self.counts = np.array([4096.0, 8192.0])
        self.board = (board, identifier)

    def set_encoder_counts(self, channels, num_channels, buffer):
        self.origin = self.zp[:2].copy() - np.asarray(buffer) * 2 * math.pi / self.counts

    def _read(self, buffer):
        if self.reads > 0:  # the plant moved over the sample under the last output
            self.lib.cmd(self.P, self.zp, self.u, np.zeros(2), self.y, self.row)
        self.reads += 1
        ang = self.zp[:2].copy()
        if self.jump_at is not None and self.reads > self.jump_at:
            ang[0] = 1.2  # the encoder reads 69 deg: beyond the stops
        buffer[:] = np.floor((ang - self.origin) * self.counts / (2 * math.pi) + 0.5)

    def read_encoder(self, channels, num_channels, buffer):
        assert list(channels) == [0, 1] and num_channels == 2 and buffer.dtype == np.int32
        self._read(buffer)

    def write_analog(self, channels, num_channels, buffer):
        assert num_channels == 2 and np.all(np.abs(buffer) <= 10.0)
        self.outputs.append(np.array(buffer, dtype=float))
        self.u = GAIN * np.array(buffer, dtype=float)

    def task_create_encoder_reader(self, samples_in_buffer, channels, num_channels):
        return ("encoder task", tuple(channels))

    def task_start(self, task, clock, frequency, num_samples):
        assert frequency == pytest.approx(1000.0) and clock == "HARDWARE_CLOCK_0"
        self.started = True

    def task_read_encoder(self, task, num_samples, buffer):
        assert self.started and num_samples == 1
        self._read(buffer)
        return 1

    def task_stop(self, task):
        self.started = False

    def task_delete(self, task):
        pass

    def close(self):
        self.closed = True


@pytest.fixture
def stand_in(monkeypatch):
    """Install the stand-in SDK as ``quanser.hardware`` (removed after the test)."""
    cards = []
    hw = types.ModuleType("quanser.hardware")

    class HILError(Exception):
        pass

    def HIL(board, identifier):
        card = _StandInCard(board, identifier, getattr(hw, "jump_at", None))
        cards.append(card)
        return card

    hw.HIL, hw.HILError = HIL, HILError
    hw.Clock = types.SimpleNamespace(HARDWARE_CLOCK_0="HARDWARE_CLOCK_0")
    pkg = types.ModuleType("quanser")
    pkg.hardware = hw
    monkeypatch.setitem(sys.modules, "quanser", pkg)
    monkeypatch.setitem(sys.modules, "quanser.hardware", hw)
    return hw, cards


@pytest.fixture(scope="module")
def runner_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("quanser")
    write_runner("pid-afc", CFG, d)
    return d


def test_without_the_sdk_the_backend_says_so(monkeypatch):
    """No ``quanser.hardware``: opening the back-end is refused in one line naming the SDK."""
    from twinrotor.rt.quanser import QuanserIO

    monkeypatch.setitem(sys.modules, "quanser.hardware", None)
    with pytest.raises(TwinrotorInputError, match="HIL SDK"):
        QuanserIO(CFG)


def test_task_io_drives_the_stand_in_rig(stand_in, runner_dir):
    """The card's clock paces the runner (an encoder-reader task at 1 kHz): counts become the
    angles the controller reads (start angle + 2 pi counts / counts per rev, within one count
    of the plant's), the controller's volts reach the card divided by the amplifier's gain, the
    pitch rises off the stop toward the reference, and the card is left at 0 V and closed."""
    from twinrotor.rt.quanser import run_quanser

    hw, cards = stand_in
    log, s, io = run_quanser(runner_dir, CFG, rt=False, task=True, amplifier_gain=GAIN)
    card = cards[0]
    assert s.samples == 2000 and s.status == 0 and s.safety_at == -1 and card.closed
    written = np.array(card.outputs)
    assert np.allclose(written[1:2001], log[:, [COL["u_theta"], COL["u_psi"]]] / GAIN, atol=1e-12)
    assert np.all(written[-1] == 0)
    q = 2 * math.pi / np.array([4096, 8192])
    y = log[:, [COL["theta_meas"], COL["psi_meas"]]]
    assert y[0, 0] == pytest.approx(-CFG.true_plant().theta_max)
    # the plant's angles at the end, against the last reading, within one count
    assert np.all(np.abs(card.zp[:2] - y[-1]) <= q + 0.05)
    assert y[-1, 0] > -0.3  # off the stop (-0.71 rad), toward the 0.35 rad reference


def test_safety_limit_zeroes_the_card(stand_in, runner_dir):
    """An encoder reading beyond the stops (from the 101st reading on) zeroes the card's outputs
    at once and for the rest of the run (latched); immediate I/O, the runner's own clock."""
    from twinrotor.rt.quanser import run_quanser

    hw, cards = stand_in
    hw.jump_at = 100
    log, s, io = run_quanser(runner_dir, CFG, n=300, rt=False, amplifier_gain=GAIN)
    # reading 101 is sample 100 (the first is sample 0's, at the start)
    assert s.safety_at == 100 and np.all(log[100:, COL["state"]] == 3)
    written = np.array(cards[0].outputs)  # written[0]: the start's 0 V; written[k + 1]: sample k
    assert np.any(written[1:101] != 0) and np.all(written[101:] == 0) and cards[0].closed
