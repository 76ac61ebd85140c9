"""Replay of logs against the model (open and closed loop, the fit), and the excitation
experiment with its predicted standard errors."""

import json
import math

import numpy as np
import pytest

from twinrotor.cli import main
from twinrotor.closed_loop import simulate
from twinrotor.errors import TwinrotorInputError
from twinrotor.ident.excite import experiment_config, predicted_errors
from twinrotor.ident.logs import Log, read_logs
from twinrotor.ident.replay import fit_percent, initial_state, open_loop_angles, replay
from twinrotor.params import Config
from twinrotor.result import provenance_lines

SHORT = {"sim.duration": 3.0}


@pytest.fixture(scope="module")
def ideal():
    """A 3 s PID step (ideal sensors), its configuration and log."""
    cfg = Config().with_overrides(SHORT)
    return cfg, Log.from_result(simulate("pid", cfg))


@pytest.fixture(scope="module")
def rig():
    """A 5 s PID run on the rig (encoders, rotor lag, stops, start on the stop), square waves."""
    cfg = Config.rig("quanser").with_overrides({"sim.duration": 5.0, "ref.kind_pitch": "square",
                                                "ref.kind_yaw": "square"})
    return cfg, Log.from_result(simulate("pid", cfg))


def test_fit_is_matlab_compare_nrmse():
    """fit = 100 (1 - ||y - y_hat|| / ||y - mean y||), checked on a sine with a constant offset
    (the norms by hand: ||e|| = |c| sqrt(N), ||y - mean|| = sqrt(N / 2) for whole periods)."""
    n = 1000
    y = np.sin(2 * np.pi * np.arange(n) / 100)
    assert fit_percent(y, y + 0.1) == pytest.approx(100 * (1 - 0.1 / math.sqrt(0.5)), rel=1e-12)
    assert fit_percent(y, y) == 100.0 and fit_percent(y, np.zeros(n)) == pytest.approx(0.0, abs=1e-12)
    assert math.isnan(fit_percent(y, np.full(n, np.nan)))


def test_open_loop_replay_of_the_true_plant_fits(ideal):
    """Ideal sensors, the true plant: the replay (initial rates estimated from the log) equals
    the simulated angles to 1e-9 rad and fits > 99 % (it is 100 % to rounding)."""
    cfg, log = ideal
    rp = replay(log, config=cfg)
    assert rp.fit["theta"] > 99 and rp.fit["psi"] > 99, rp.fit
    assert np.max(np.abs(rp.y_hat - log.y)) < 1e-9
    assert rp.notes == [] and rp.mode == "open-loop"


def test_open_loop_replay_with_a_wrong_plant_fits_worse_and_says_so(capsys, tmp_path):
    """The truth has J_p 30 % larger (perturb.J_p = 0.3); the nominal model replays it with a
    lower pitch fit, reported by the CLI; the true model still fits > 99 %."""
    truth = Config().with_overrides({**SHORT, "perturb.J_p": 0.3})
    log = Log.from_result(simulate("pid", truth))
    nominal = replay(log, config=Config().with_overrides(SHORT))
    exact = replay(log, config=truth)
    assert exact.fit["theta"] > 99 and exact.fit["psi"] > 99
    assert nominal.fit["theta"] < 98, nominal.fit
    assert nominal.fit["theta"] < exact.fit["theta"] - 1
    path = tmp_path / "truth.csv"
    from twinrotor.ident.excite import write_log

    write_log(log, path)
    assert main(["replay", str(path), "--json"]) == 0
    rec = json.loads(capsys.readouterr().out)["replays"][0]
    assert rec["fit_percent"]["theta"] == pytest.approx(nominal.fit["theta"], abs=0.05)


def test_rig_log_replays_with_rotor_lag_and_stops(rig):
    """On the rig's log (quantised angles, rotor lag, start on the stop) the open-loop replay with
    the rig's configuration fits > 99 % on both axes; the model's error is of the order of the
    encoder resolution (2 pi / 4096 rad pitch, 2 pi / 8192 yaw) times a few."""
    cfg, log = rig
    rp = replay(log, config=cfg)
    assert rp.fit["theta"] > 99 and rp.fit["psi"] > 99, rp.fit
    e = np.max(np.abs(rp.y_hat - log.y), axis=0)
    assert e[0] < 4 * 2 * np.pi / 4096 and e[1] < 4 * 2 * np.pi / 8192, e


def test_initial_rates_from_the_first_samples(ideal):
    """The initial state: the first sample's angles; the rates of a log that starts at rest at a
    voltage limit are ~0 with the model taken out (a plain line through the first samples sees
    half the mean rate of the accelerating start, > 0.1 rad/s here)."""
    cfg, log = ideal
    x0 = initial_state(log, cfg)
    assert np.array_equal(x0[:2], log.y[0]) and np.max(np.abs(x0[2:])) < 1e-9
    assert initial_state(log)[2] > 0.1


def test_closed_loop_replay_of_the_references(rig, capsys, tmp_path):
    """--closed-loop runs the log's references (file kind) through the controller: the same
    controller and rig reproduce the log (fit > 99.9 %); a log without references is refused."""
    cfg, log = rig
    rp = replay(log, "pid", cfg, closed_loop=True)
    assert rp.fit["theta"] > 99.9 and rp.fit["psi"] > 99.9, rp.fit
    import dataclasses

    with pytest.raises(TwinrotorInputError, match="needs the references: columns r_theta, r_psi"):
        replay(dataclasses.replace(log, r=None), config=cfg, closed_loop=True)
    assert main(["replay", str(tmp_path / "x.csv"), "--controller", "pid"]) == 2
    assert "--controller is for a closed-loop replay" in capsys.readouterr().err


def test_replay_cli_plot_and_text(rig, tmp_path, capsys):
    """replay --plot DIR writes one labelled PNG per log; the text names the fit per axis."""
    cfg, log = rig
    from twinrotor.ident.excite import write_log

    write_log(log, tmp_path / "rig.csv")
    status = main(["replay", str(tmp_path / "rig.csv"), "--rig", "quanser",
                   "--plot", str(tmp_path / "figs")])
    out = capsys.readouterr().out
    assert status == 0
    assert "rig.csv: open-loop replay, 5000 samples at 0.001 s: fit pitch 99." in out
    png = tmp_path / "figs" / "rig_replay.png"
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"


def test_fisher_information_equals_finite_differences(rig):
    """predicted_errors' J^T W J for two parameters equals the one built from central finite
    differences of the replayed angles (relative step 1e-6) to 1e-4."""
    cfg, log = rig
    log = Log(log.t[:1500], log.u[:1500], log.y[:1500], "head")
    free = ("J_p", "K_yy")
    pred = predicted_errors(log, cfg, free)
    from twinrotor.model.plant import PARAM_NAMES

    p = cfg.true_plant().vector()
    x0 = initial_state(log, cfg)
    cols = []
    for name in free:
        i = PARAM_NAMES.index(name)
        h = 1e-6 * p[i]
        hi, lo = p.copy(), p.copy()
        hi[i] += h
        lo[i] -= h
        d = (open_loop_angles(log, cfg, x0, hi) - open_loop_angles(log, cfg, x0, lo)) / (2 * h)
        cols.append(d * p[i] / pred.sigma)  # d y / d ln p, weighted
    J = np.stack([c.ravel() for c in cols], axis=1)
    assert pred.fisher == pytest.approx(J.T @ J, rel=1e-4)


def test_excite_writes_a_log_and_says_what_it_pins_down(tmp_path, capsys):
    """excite --rig quanser --duration 4: a log within the pitch range that read_logs reads
    (t, u, the encoders' angles, r), and per parameter the predicted rel. s.e.; with m_h free
    every parameter is unidentifiable (one scale of all torques), so 'not pinned down'."""
    out = tmp_path / "ex.csv"
    status = main(["excite", "--rig", "quanser", "--out", str(out), "--duration", "4",
                   "--json"])
    rec = json.loads(capsys.readouterr().out)
    assert status == 0 and out.read_text().startswith("# twinrotor ")
    cfg = Config.rig("quanser")
    # the provenance lines of simulate --out: version, configuration, digest, changed, seeds
    head = out.read_text().splitlines()[:3]
    assert head == provenance_lines("pid", experiment_config(cfg, 4.0, 0)), head
    (log,) = read_logs(out, plant=cfg.true_plant())
    assert log.n == 4000 and log.r is not None
    assert np.max(np.abs(log.y[:, 0])) <= cfg.true_plant().theta_max + 2e-3
    assert set(rec["parameters"]) == {"K_pp", "K_py", "K_yp", "K_yy", "D_p", "D_y", "l_cm",
                                      "J_p", "J_y"}
    for v in rec["parameters"].values():
        assert (v["rel_se"] is not None and v["rel_se"] <= 0.01) == v["pinned"]
    pred = predicted_errors(log, cfg.with_overrides({"sim.duration": 4.0}),
                            tuple(rec["parameters"]) + ("m_h",))
    assert not any(pred.pinned().values())
    assert "not pinned down" in pred.table()


def test_excite_refuses_bad_input_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "ex.csv"
    assert main(["excite", "--rig", "quanser", "--out", str(out), "--duration", "-1"]) == 2
    assert "--duration -1" in capsys.readouterr().err and not out.exists()
    assert main(["excite", "--out", str(tmp_path / "ex.txt")]) == 2
    assert "must end in .csv" in capsys.readouterr().err
