"""The loop outside Python (twinrotor.rt): the wire format against its published check values, the
generated runner compiled warning-free, the lock-step software-in-the-loop run over loopback
UDP and over a pty pair equal to `simulate` (1e-9 on every metric), a short real-time run that
reports its timing, the plant server under a fuzz of malformed datagrams (counted by reason,
the plant unchanged), the runner's watchdog and safety limit against a scripted plant.

The runner is compiled once for the module (one configuration); every run is 3 s or shorter."""

import json
import math
import os
import shutil
import socket
import struct
import subprocess
import threading

import numpy as np
import pytest

from twinrotor.params import Config
from twinrotor.rt import protocol as proto
from twinrotor.rt.plant import ROW, PlantSide
from twinrotor.rt.runner_c import LOG_COLUMNS, SOURCES
from twinrotor.rt.server import PlantServer, UdpTransport
from twinrotor.rt.sil import prepare_runner, read_runner_log, run_sil

pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")

COL = {n: i for i, (n, _) in enumerate(LOG_COLUMNS)}
CFG = Config.rig("quanser").with_overrides({"sim.duration": 3.0, "disturbance.kind": "random"})


@pytest.fixture(scope="module")
def runner_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("runner")
    prepare_runner("pid-afc", CFG, d)
    return d


def test_wire_format_check_values():
    """CRC-16/CCITT-FALSE gives its published check value 0x29B1 for "123456789"; a message
    packs to 32 + 8n little-endian bytes (fields at the documented offsets) and unpacks to
    itself; a frame survives garbage around it and a corrupted copy is dropped and counted."""
    assert proto.crc16(b"123456789") == 0x29B1
    m = proto.pack(proto.CMD, 7, 6, 0.007, (1.5, -2.0))
    assert len(m) == 48 and m[:4] == b"TRT1"
    assert struct.unpack_from("<HHQQd2d", m, 4) == (proto.CMD, 2, 7, 6, 0.007, 1.5, -2.0)
    msg, why = proto.unpack(m)
    assert why is None and (msg.kind, msg.seq, msg.ack, msg.t, msg.values) == (3, 7, 6, 0.007, (1.5, -2.0))
    f = proto.frame(m)
    bad = bytearray(f)
    bad[20] ^= 0xFF
    reader = proto.FrameReader()
    got = reader.feed(b"\x00\xa5garbage" + bytes(bad) + f[:10]) + reader.feed(f[10:] + b"\xa5")
    assert got == [m] and reader.refused == 1


def test_runner_compiles_strictly(runner_dir):
    """Every file of the runner (loop, both back-ends, controller, reference) compiles as C99
    with -Wall -Wextra -Werror -pedantic."""
    proc = subprocess.run(["cc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic",
                           "-fsyntax-only", *SOURCES], cwd=runner_dir, capture_output=True,
                          text=True)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("transport", ["udp", "serial"])
def test_lockstep_sil_equals_simulate(runner_dir, transport):
    """Lock-step over loopback UDP and over a pty pair (the serial frames): the exported C in its
    runner against the compiled plant gives `simulate`'s metrics to 1e-9 and its signals to
    1e-9 (rig, random disturbance, 3 s); the log reads as a rig log (replay's reader)."""
    import warnings

    from twinrotor.ident.logs import read_logs

    s = run_sil("pid-afc", CFG, "lockstep", transport, workdir=runner_dir, runner_args=["--no-rt"])
    assert s.equal and s.max_difference <= 1e-9, s.differences
    assert s.timing["samples"] == CFG.n_steps == s.result["theta"].size
    for name in ("theta", "psi", "u_theta", "u_psi", "theta_meas", "ref_theta", "d_theta"):
        assert np.max(np.abs(s.result[name] - s.reference[name])) <= 1e-9, name
    assert s.timing["server"]["refused_size"] == 0 and s.timing["runner"]["status"] == 0
    out = runner_dir / f"out-{transport}"
    out.mkdir()
    s.write(out)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the voltages at their limits on the rise: flagged
        log = read_logs(out / "sil.csv", plant=CFG.true_plant())[0]
    assert log.n == 3000  # the CSV's %.10g digits of the voltages
    assert np.allclose(log.u[:, 0], s.result["u_theta"], rtol=1e-9, atol=1e-12)


def test_lockstep_sil_with_an_io_delay_equals_simulate(runner_dir):
    """With sim.io_delay = 2 the plant server holds each command two samples (its queue) and the
    lock-step run still gives `simulate`'s metrics and signals to 1e-9: the log's voltages are
    the controller's commands, as the loop's, and the plant's thrust voltages v_* lag them by
    the delay and the rotors' lag. A lock-step run with jitter is refused in one line (the
    plant has the nominal timing there)."""
    from twinrotor.errors import TwinrotorInputError

    cfg = CFG.with_overrides({"sim.io_delay": 2})
    s = run_sil("pid-afc", cfg, "lockstep", "udp", workdir=runner_dir, runner_args=["--no-rt"])
    assert s.equal and s.max_difference <= 1e-9, s.differences
    for name in ("theta", "psi", "u_theta", "u_psi", "v_theta", "v_psi"):
        assert np.max(np.abs(s.result[name] - s.reference[name])) <= 1e-9, name
    plain = run_sil("pid-afc", CFG, "lockstep", "udp", workdir=runner_dir, runner_args=["--no-rt"])
    assert np.max(np.abs(plain.result["theta"] - s.result["theta"])) > 1e-4  # the delay acts
    with pytest.raises(TwinrotorInputError, match="sim.jitter_model"):
        run_sil("pid-afc", cfg.with_overrides({"sim.jitter_model": "uniform", "sim.jitter": 0.1}),
                "lockstep", "udp", workdir=runner_dir)


def test_runner_log_ends_with_the_trailer(runner_dir, tmp_path):
    """The runner's own log ends with the trailer of every CSV twinrotor writes: its SHA-256
    (computed in the runner's C) equals hashlib's of the bytes above it, its row count the rows;
    a copy cut at a row boundary is refused by the log's reader in one line."""
    import hashlib

    from twinrotor.errors import TwinrotorInputError

    s = run_sil("pid", CFG.with_overrides({"sim.duration": 0.2}), "lockstep", "udp",
                workdir=tmp_path / "w", runner_args=["--no-rt"])
    path = tmp_path / "w" / "runner_log.csv"
    data = path.read_bytes()
    body, last = data[:data.rstrip(b"\n").rfind(b"\n") + 1], data.splitlines()[-1].decode()
    assert last == (f"# end of twinrotor log: {s.runner_log.shape[0]} rows, sha256 "
                    f"{hashlib.sha256(body).hexdigest()}")
    cut = tmp_path / "cut.csv"
    cut.write_bytes(b"".join(body.splitlines(keepends=True)[:-5]))
    with pytest.raises(TwinrotorInputError, match="cut short"):
        read_runner_log(cut)


def test_realtime_sil_reports_timing(runner_dir):
    """A real-time run of 1.5 s on loopback (both sides on their clocks): the runner reports the
    period's p50/p99/max, the jitter, the deadline misses and whether SCHED_FIFO and mlockall
    were granted (a warning line for each refused); the metrics come with their difference to
    `simulate` (reported, not asserted: timing makes them differ)."""
    cfg = CFG.with_overrides({"sim.duration": 1.5, "disturbance.kind": "none"})
    s = run_sil("pid-afc", cfg, "realtime", "udp", workdir=runner_dir,
                runner_args=["--watchdog", "0.5"])
    t = s.timing
    # as long as both sides ran: the runner's STOP ends a plant whose clock trails
    assert 1400 <= t["samples"] <= 1500 and t["period"]["n"] == t["samples"] - 1
    assert t["period"]["p50"] <= t["period"]["p99"] <= t["period"]["max"]
    assert math.isfinite(t["jitter"]["p99"]) and isinstance(t["misses"], int)
    assert t["runner"]["rt_requested"] == 1
    for what in ("sched_fifo", "mlockall"):
        refused = not t["runner"][what]
        assert refused == any(("SCHED_FIFO" if what == "sched_fifo" else "mlockall") in w
                              for w in t["runner"]["warnings"])
    d = s.to_dict()
    assert d["equal"] is None and set(d["difference"]) == set(d["metrics"])
    assert all(isinstance(v, (float, type(None))) for v in d["difference"].values())


def _client(addr):
    c = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    c.settimeout(2.0)
    c.connect(addr)
    return c


def test_plant_server_survives_a_fuzz(tmp_path):
    """1,200 malformed datagrams (short, wrong magic, wrong size, unknown kind, wrong value
    count, NaN and inf, a command out of sequence, one from another address, random bytes),
    interleaved with 60 valid commands: each is counted under its reason and refused, every
    valid command is answered with the next sample, and the plant's trajectory equals the same
    60 commands fed to the compiled plant directly, through the rig's I/O delay."""
    cfg = CFG.with_overrides({"sim.duration": 1.0})
    plant = PlantSide(cfg, "pid-afc")
    srv = PlantServer(plant, UdpTransport("127.0.0.1", 0), "lockstep")
    th = threading.Thread(target=srv.serve, kwargs={"idle_timeout": 20}, daemon=True)
    th.start()
    c, other = _client(srv.address), _client(srv.address)
    c.send(proto.pack(proto.START, 0, proto.NONE, 0.0))
    assert proto.unpack(c.recv(200))[0].seq == 0
    rng = np.random.default_rng(3)
    good = proto.pack(proto.CMD, 0, 0, 0.0, (1.0, 2.0))
    nan_u = struct.pack("<4sHHQQd2d", b"TRT1", 3, 2, 0, 0, 0.0, math.nan, 1.0)
    inf_t = struct.pack("<4sHHQQd2d", b"TRT1", 3, 2, 0, 0, math.inf, 1.0, 1.0)
    expect = dict.fromkeys(("size", "magic", "kind", "count", "value", "sequence", "peer"), 0)
    us, k = [], 0
    for i in range(1260):
        if i % 21 == 20:
            u = rng.uniform(-5, 5, 2)
            us.append(u)
            c.send(proto.pack(proto.CMD, k, k, k * 1e-3, u))
            reply, why = proto.unpack(c.recv(200))
            assert why is None and reply.seq == k + 1 and reply.ack == k
            k += 1
            continue
        case = i % 10
        if case == 0:
            data, reason = good[: int(rng.integers(0, 32))], "size"
        elif case == 1:
            data, reason = b"XRT1" + good[4:], "magic"
        elif case == 2:
            data, reason = good + b"\x00" * int(rng.integers(1, 9)), "size"
        elif case == 3:
            data, reason = good[:4] + struct.pack("<H", 9) + good[6:], "kind"
        elif case == 4:
            data, reason = proto.pack(proto.CMD, k, k, 0.0, (1.0, 2.0, 3.0)), "count"
        elif case == 5:
            data, reason = (nan_u if i % 20 < 10 else inf_t), "value"
        elif case == 6:
            data, reason = proto.pack(proto.CMD, k + 1 + int(rng.integers(0, 5)), k, 0.0, (0.0, 0.0)), "sequence"
        elif case == 7:
            data, reason = proto.pack(proto.MEAS, k, k, 0.0, (0.0,) * 4), "kind"
        elif case == 8:
            other.send(proto.pack(proto.CMD, k, k, 0.0, (3.0, 3.0)))
            expect["peer"] += 1
            continue
        else:
            n = int(rng.integers(0, 120))
            data = bytes(rng.integers(0, 256, n, dtype=np.uint8))
            reason = "size" if n < 32 else "magic"
        expect[reason] += 1
        c.send(data)
    c.send(proto.pack(proto.STOP, 0, proto.NONE, 0.0))
    th.join(10)
    cnt = srv.counters
    assert not th.is_alive()
    assert {r: cnt[f"refused_{r}"] for r in expect} == expect
    assert sum(expect.values()) >= 1000 and cnt["received"] == sum(expect.values()) + k + 2
    # the same commands fed to the compiled plant directly, each sim.io_delay samples later
    # (the trim voltages before), the row's u the command of its own sample
    lib, P = plant.compiled(), plant.P
    zp, y, yr, ut = np.zeros(len(plant.zp)), np.zeros(4), np.zeros(4), np.zeros(2)
    lib.start(P, zp, y, yr, ut)
    d = cfg.value("sim.io_delay")
    assert d == 1  # the rig's
    applied = [ut] * d + us
    row = np.zeros(len(ROW))
    for j, u in enumerate(us):
        lib.cmd(P, zp, np.array(applied[j]), np.zeros(2), y, row)
        row[[ROW.index("u_theta"), ROW.index("u_psi")]] = u  # within the limits: not clipped
        assert np.array_equal(row, srv.run.rows[j]) and np.array_equal(y, srv.run.y[j + 1])


class _ScriptedPlant:
    """A plant written here: answers START with a reading, then each command with a reading
    from ``reading(k)`` for ``answered`` commands, then stays silent."""

    def __init__(self, reading, answered):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.5)
        self.reading, self.answered, self.commands = reading, answered, []
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self):
        while True:
            try:
                data, peer = self.sock.recvfrom(200)
            except OSError:
                return
            msg, _ = proto.unpack(data)
            if msg.kind == proto.START:
                self.sock.sendto(proto.pack(proto.MEAS, 0, proto.NONE, 0.0, self.reading(0)), peer)
            elif msg.kind == proto.CMD:
                self.commands.append(msg.values)
                if msg.seq < self.answered:
                    self.sock.sendto(proto.pack(proto.MEAS, msg.seq + 1, msg.seq, 0.0,
                                                self.reading(msg.seq + 1)), peer)
            elif msg.kind == proto.STOP:
                return


def _run_runner(runner_dir, plant, *args):
    out = runner_dir / "scripted.csv"
    summary = runner_dir / "scripted.json"
    proc = subprocess.run([str(runner_dir / "twinrotor_runner"), "--udp",
                           f"127.0.0.1:{plant.sock.getsockname()[1]}", "--no-rt", "--log", str(out),
                           "--summary", str(summary), *args], capture_output=True, text=True,
                          timeout=30)
    plant.thread.join(5)
    return read_runner_log(out), json.loads(summary.read_text()), proc


def test_runner_watchdog_holds_then_zeroes(runner_dir):
    """A plant that stops answering after 20 commands: the runner holds the last voltages while
    the measurement is stale, then, stale for longer than --watchdog (5 samples of 1 ms), sends
    zero voltages, latched to the end (lock-step, 2 ms per wait)."""
    plant = _ScriptedPlant(lambda k: (-0.5, 0.0, 0.0, 0.0), 20)
    log, s, _ = _run_runner(runner_dir, plant, "--lockstep", "--timeout", "0.002",
                            "--watchdog", "0.005", "--samples", "40")
    state = log[:, COL["state"]]
    assert list(state[:21]) == [0] * 21
    assert list(state[21:26]) == [1] * 5 and np.all(state[26:] == 2)
    assert np.all(log[21:26, COL["u_theta"]] == log[20, COL["u_theta"]])
    assert np.all(log[26:, [COL["u_theta"], COL["u_psi"]]] == 0) and s["watchdog_at"] == 26
    assert plant.commands[-1] == (0.0, 0.0)  # the run ends with zero voltages


def test_runner_safety_limit_latches(runner_dir):
    """A pitch reading beyond the stops + 1 deg (from sample 10 on, then back in range) zeroes
    the voltages at once and keeps them zero (latched), as does a NaN-free but out-of-range
    reading; the controller runs before it."""
    limit = CFG.true_plant().theta_max + math.radians(1.0)
    reading = lambda k: ((limit + 0.01) if k == 10 else -0.6, 0.0, 0.0, 0.0)  # noqa: E731
    plant = _ScriptedPlant(reading, 30)
    log, s, _ = _run_runner(runner_dir, plant, "--lockstep", "--samples", "30")
    state = log[:, COL["state"]]
    assert np.all(state[:10] == 0) and np.all(state[10:] == 3) and s["safety_at"] == 10
    assert np.all(log[10:, [COL["u_theta"], COL["u_psi"]]] == 0)
    assert np.any(log[:10, COL["u_theta"]] != 0)


def test_single_precision_is_float32_and_its_difference_is_reported(tmp_path):
    """`precision single`: the controller compiles with -ffreestanding -Wdouble-promotion
    -Wfloat-conversion -Werror (no double operation) and needs only libm's float functions;
    closed around the compiled plant, the double-precision controller reproduces `simulate`'s
    voltages (1e-9: the harness is the loop), and the single-precision run's difference to it
    is reported, nonzero and bounded (3 s on the rig, lqr-i)."""
    from twinrotor import simulate
    from twinrotor.codegen.controller import export_controller
    from twinrotor.rt.precision import _closed_run, controller_library, precision_difference

    export_controller("lqr-i", CFG, out=tmp_path, precision="single")
    proc = subprocess.run(["cc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic",
                           "-ffreestanding", "-Wdouble-promotion", "-Wfloat-conversion", "-c",
                           "twinrotor_ctrl.c", "-o", "c.o"], cwd=tmp_path, capture_output=True,
                          text=True)
    assert proc.returncode == 0, proc.stderr
    nm = subprocess.run(["nm", "-u", "c.o"], cwd=tmp_path, capture_output=True, text=True).stdout
    assert {ln.split()[-1] for ln in nm.splitlines()} <= {"cosf", "sinf", "fabsf", "fmaxf",
                                                          "fminf", "floorf", "sqrtf"}
    cfg = CFG.with_overrides({"disturbance.kind": "none"})
    U, _ = _closed_run(controller_library("lqr-i", cfg, "double"), PlantSide(cfg, "lqr-i"))
    res = simulate("lqr-i", cfg)
    assert np.max(np.abs(U[:, 0] - res["u_theta"])) < 1e-9
    d = precision_difference("lqr-i", cfg)
    assert d.samples == 3000 and 0 < d.du_rms[0] < 1.0 and d.dangle_max[0] < math.radians(0.1)
    assert "single vs double precision" in d.text()


def test_sil_command_lockstep_10_s_equals_simulate(tmp_path, capsys):
    """`twinrotor sil --controller pid-afc --duration 10 --lockstep` (on --rig quanser, sil's
    default, with the runner's real-time settings where permitted) prints the metrics beside
    simulate's, says they are equal within 1e-9 over all 10,000 samples and exits 0; it writes
    sil.csv, sil.json (equal: true) and timing.png into --out."""
    from twinrotor.cli import main

    out = tmp_path / "sil"
    status = main(["sil", "--controller", "pid-afc", "--duration", "10", "--lockstep", "--out",
                   str(out)])
    text = capsys.readouterr().out
    assert status == 0 and "equal within 1e-9" in text and "pitch_settling_time" in text
    assert "--rig quanser (the default of sil" in text
    d = json.loads((out / "sil.json").read_text())
    assert d["equal"] is True and d["max_abs_difference"] <= 1e-9
    assert d["timing"]["samples"] == 10000
    assert (out / "timing.png").stat().st_size > 1000 and (out / "sil.csv").exists()


@pytest.mark.parametrize("argv, words", [
    (["sil", "--controller", "pid-afc", "--ideal", "--duration", "1", "--out", "{tmp}/a"],
     "afc.torque"),
    (["sil", "--controller", "pid", "--ideal", "--rig", "quanser", "--duration", "1", "--out",
      "{tmp}/a"], "--ideal excludes"),
    (["sil", "--controller", "pid", "--duration", "-1", "--out", "{tmp}/b"], "--duration"),
    (["sil", "--controller", "pid", "--duration", "1", "--out", "{tmp}/b",
      "--runner-arg=--bogus"], "not an option of the runner"),
    (["sil", "--controller", "pid", "--duration", "1", "--out", "{tmp}/b",
      "--runner-arg=--samples=5"], "sil sets --samples itself"),
    (["sil", "--controller", "pid", "--duration", "1", "--out", "{tmp}/b",
      "--runner-arg=--theta-limit"], "needs a value"),
    (["sil", "--controller", "pid", "--duration", "0.05", "--lockstep", "--out", "{tmp}/b",
      "--runner-arg=--timeout=0"], "the runner refused its options"),
    (["plant-server", "--udp", "localhost"], "HOST:PORT"),
    (["plant-server", "--set", "disturbance.kind=array"], "array"),
    (["export-controller", "--controller", "pid"], "--out DIR"),
    (["export-controller", "--controller", "pid", "--fmu", "{tmp}/c.fmu", "--precision",
      "single"], "double-precision"),
    (["export-plant", "--fmu", "{tmp}/p.zip"], ".fmu"),
])
def test_rt_commands_refuse_in_one_line(tmp_path, capsys, argv, words):
    """Refused input to the new commands: exit 2, one line naming the problem, before any
    build."""
    from twinrotor.cli import main

    status = main([a.replace("{tmp}", str(tmp_path)) for a in argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1 and words in err[0], err


def test_plant_server_command_serves_a_runner(runner_dir, tmp_path):
    """`twinrotor plant-server --udp 127.0.0.1:PORT --duration 0.5` as its own process answers the
    compiled runner for 500 lock-step samples, writes its log and reports its counters; it
    stops by itself after --duration."""
    import sys

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    log = tmp_path / "plant.csv"
    server = subprocess.Popen([sys.executable, "-m", "twinrotor", "plant-server", "--udp",
                               f"127.0.0.1:{port}", "--rig", "quanser", "--duration", "0.5",
                               "--log", str(log)], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
    try:
        runner = subprocess.run([str(runner_dir / "twinrotor_runner"), "--udp",
                                 f"127.0.0.1:{port}", "--lockstep", "--samples", "500", "--no-rt",
                                 "--start-timeout", "30"], capture_output=True, text=True,
                                timeout=60)
        out, err = server.communicate(timeout=30)
    finally:
        server.kill()
    assert runner.returncode == 0, runner.stderr
    assert server.returncode == 0 and "served 500 of 500 samples" in out and "refused: none" in out
    lines = log.read_text().splitlines()  # its provenance, the header, 500 rows, the trailer
    assert len(lines) == 503 and lines[-1].startswith("# end of twinrotor log: 500 rows")
