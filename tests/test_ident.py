"""Identification (twinrotor.ident.estimate, `twinrotor identify`): recovery of a perturbed plant
from a simulated rig log, the refusal of parameters the logs cannot tell apart, the outputs.

The reference values are the true plant of the simulation (the nominal one times 1 + perturb),
not the estimator's own numbers. The coverage of the standard errors over noise seeds and the
time of a 60 s log are measured by scripts/ident_recovery.py (too long for a test).
"""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

import twinrotor as tr
from twinrotor.errors import TwinrotorInputError
from twinrotor.ident import estimate as est_mod
from twinrotor.ident.logs import Log
from twinrotor.ident.replay import replay

PERTURB = {"J_p": 0.15, "J_y": -0.10, "K_pp": 0.08, "K_yy": -0.07, "D_p": -0.2, "D_y": 0.2}
TAU = 0.03


def _config(duration, seed=0, noise=1e-3):
    over = {f"perturb.{k}": v for k, v in PERTURB.items()}
    over.update({"ref.kind_pitch": "square", "ref.kind_yaw": "square",
                 "ref.amplitude_pitch": math.radians(10.0), "ref.amplitude_yaw": math.radians(20.0),
                 "ref.period_pitch": 4.0, "ref.period_yaw": 6.0, "sim.duration": duration,
                 "sim.start": "trimmed", "actuator.tau_pitch": TAU, "actuator.tau_yaw": TAU,
                 "sensor.noise_pitch": noise, "sensor.noise_yaw": noise, "sensor.seed": seed,
                 # logs without the rig's I/O delay: the model identified here has none
                 "sim.io_delay": 0})
    return tr.Config.rig("quanser").with_overrides(over)


def _truth(config):
    true = config.true_plant()
    out = {n: getattr(true, n) for n in PERTURB}
    out.update(tau_pitch=TAU, tau_yaw=TAU)
    return out


@pytest.fixture(scope="module")
def recovered():
    cfg = _config(10.0, seed=3)
    log = Log.from_result(tr.simulate("pid", cfg, check=False), name="square-10s")
    return cfg, log, est_mod.identify([log], rotor_lag=True)


def test_recovery_within_3_percent_and_3_se(recovered):
    """Each free parameter within 3 % of the truth (the rotor lag within 15 %), the truth within
    3 standard errors; a 10 s log of the rig (encoders with 1 mrad white noise, 30 ms lag)."""
    cfg, log, est = recovered
    assert est.converged
    truth = _truth(cfg)
    for name, start, value, se, _ in est.table():
        rel = abs(value / truth[name] - 1.0)
        assert rel < (0.15 if name.startswith("tau") else 0.03), (name, value, truth[name])
        assert abs(value - truth[name]) < 3.0 * se, (name, value, truth[name], se)
    assert np.allclose(np.diag(est.corr), 1.0)
    assert est.fits[0].fit[0] > 90.0 and est.fits[0].fit[1] > 90.0


def test_identified_plant_and_lag_in_configuration(recovered, tmp_path):
    """identified.toml is a configuration --config reads: the plant fields and actuator.tau_*."""
    from twinrotor.ident.report import write_outputs

    cfg, log, est = recovered
    paths = write_outputs(est, tmp_path)
    back = tr.Config.load(paths["config"])
    for name, _, value, _, _ in est.table():
        got = back.value(f"actuator.{name}") if name.startswith("tau") else getattr(back.plant, name)
        assert got == pytest.approx(value, rel=1e-12)
    assert back.value("actuator.model") == "lag"
    text = paths["config"].read_text()
    assert log.digest in text and tr.__version__ in text
    assert (tmp_path / "figures" / "fit_1.png").stat().st_size > 1000
    assert "| J_p |" in paths["report"].read_text()


def test_validation_log_fit(recovered):
    """A held-out log (another seed and references) simulated open loop: fit above 80 %."""
    cfg, log, est = recovered
    other = _config(6.0, seed=11).with_overrides({"ref.period_pitch": 3.0, "ref.period_yaw": 5.0})
    val = Log.from_result(tr.simulate("pid", other, check=False), name="held-out")
    rp = replay(val, config=est.config().with_overrides({"stops.model": "on"}))
    assert min(rp.fit.values()) > 80.0, rp.fit


def test_start_on_the_stop():
    """A log that starts resting on the lower pitch stop (the rig's start): the intervals at the
    stop are left out, the parameters still within 3 % (the lag within 15 %)."""
    cfg = _config(5.0, seed=2).with_overrides({"sim.start": "on-stop"})
    log = Log.from_result(tr.simulate("pid", cfg, check=False))
    assert log.y[0, 0] < -math.radians(40.0)
    est = est_mod.identify([log], rotor_lag=True)
    assert est.converged and est.n_left_out >= 1
    truth = _truth(cfg)
    for name, _, value, _, _ in est.table():
        assert abs(value / truth[name] - 1.0) < (0.15 if name.startswith("tau") else 0.03), name


def test_refuses_scale_of_inertias_gains_and_mass():
    """Inertias, gains, damping and mass scaled together leave the motion unchanged: freeing
    m_h with every gain is refused before optimising, the combination named."""
    log = Log.from_result(tr.simulate("pid", _config(2.0, noise=0.0), check=False))
    names = est_mod.free_names(free=("m_h", "K_py", "K_yp"))
    with pytest.raises(TwinrotorInputError, match="scale together") as info:
        est_mod.identify([log], free=names)
    msg = str(info.value)
    for n in ("J_p", "J_y", "K_pp", "K_yy", "K_py", "K_yp", "D_p", "D_y", "m_h"):
        assert n in msg
    assert "\n" not in msg


def test_free_and_fix_names():
    """Defaults, --free adds, --fix removes; unknown or non-dynamic names refused with the list."""
    assert est_mod.free_names() == ("K_pp", "K_yy", "D_p", "D_y", "J_p", "J_y")
    assert est_mod.free_names(free=("m_h",), fix=("D_y",), rotor_lag=True)[-3:] == \
        ("J_y", "tau_pitch", "tau_yaw")
    with pytest.raises(TwinrotorInputError, match="valid: g, K_pp"):
        est_mod.free_names(free=("J_x",))
    with pytest.raises(TwinrotorInputError, match="do not enter the dynamics"):
        est_mod.free_names(free=("u_p_max",))
    with pytest.raises(TwinrotorInputError, match="--rotor-lag"):
        est_mod.free_names(fix=("tau_yaw",))


def test_fit_percent():
    """MATLAB's compare: an exact model 100 %, the mean of the data 0 %, per column."""
    y = np.column_stack([np.sin(np.linspace(0, 6, 200)), np.linspace(-1, 1, 200)])
    assert est_mod.fit_percent(y, y) == pytest.approx((100.0, 100.0))
    assert est_mod.fit_percent(y, np.tile(y.mean(0), (200, 1))) == pytest.approx((0.0, 0.0))
    half = y.mean(0) + 0.5 * (y - y.mean(0))
    assert est_mod.fit_percent(y, half) == pytest.approx((50.0, 50.0))


def test_cli_identify(tmp_path, capsys):
    """`twinrotor identify LOG --out DIR` writes the three outputs; logs with other column
    names and units (time in ms, angles in deg) read through --columns; --json has the
    estimates, both standard errors, the residual tests and the unit note; an unknown --free
    name and a bad log header are one line, exit 2."""
    from twinrotor.cli import main

    csvs = []
    for seed in (1, 2):  # two logs, one shared parameter vector
        log = Log.from_result(tr.simulate("pid", _config(2.5, seed=seed), check=False))
        csv = tmp_path / f"run{seed}.csv"
        data = np.column_stack([log.t * 1e3, log.u, np.degrees(log.y)])
        csv.write_text("time [ms],v1,v2,pitch [deg],yaw [deg]\n" + "\n".join(
            ",".join(repr(float(v)) for v in row) for row in data) + "\n")
        csvs.append(str(csv))
    cols = ["--columns", "t=time,u_theta=v1,u_psi=v2,theta=pitch,psi=yaw"]
    out = tmp_path / "ident"
    capsys.readouterr()
    assert main(["identify", *csvs, *cols, "--rotor-lag", "--holdout", "0", "--json", "--out",
                 str(out)]) == 0
    rec = json.loads(capsys.readouterr().out)
    assert {p.name for p in out.iterdir()} >= {"identified.toml", "report.md", "figures"}
    assert len(list((out / "figures").glob("fit_*.png"))) == 2
    assert (out / "figures" / "residuals.png").stat().st_size > 1000
    cfg = tr.Config.resolve(str(out / "identified.toml"))
    assert abs(cfg.plant.J_p / _config(2.5).true_plant().J_p - 1) < 0.03
    assert rec["parameters"]["J_p"]["value"] == pytest.approx(cfg.plant.J_p, rel=1e-12)
    assert {"se", "se_gn"} <= set(rec["parameters"]["J_p"]) and len(rec["residual_tests"]) == 6
    assert any("t [ms] -> s" in n or "t ms -> s" in n for n in rec["notes"]), rec["notes"]
    assert all("theta, psi deg -> rad" in n for n in rec["notes"]), rec["notes"]
    assert main(["identify", csvs[0], *cols, "--rotor-lag", "--holdout", "0", "--out",
                 str(out)]) == 0  # its own: rewritten
    assert main(["identify", csvs[0], "--out", str(tmp_path / "w")]) == 2  # no --columns
    assert "no column t" in capsys.readouterr().err
    assert main(["identify", str(csv), "--free", "J_q", "--out", str(tmp_path / "x")]) == 2
    assert main(["identify", str(csv), *cols, "--free", "m_h,K_py,K_yp", "--out",
                 str(tmp_path / "z")]) == 2
    assert not (tmp_path / "z" / "identified.toml").exists()
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("x")
    assert main(["identify", csvs[0], *cols, "--out", str(foreign)]) == 2  # the output rule
    assert not (foreign / "identified.toml").exists()
    bad = tmp_path / "bad.csv"
    bad.write_text("time,a,b\n1,2,3\n")
    assert main(["identify", str(bad), "--out", str(tmp_path / "y")]) == 2


HW_TRUTH = {"deadzone_pitch": 0.3, "deadzone_yaw": 0.3, "coulomb_pitch": 0.02, "coulomb_yaw": 0.02}


def _hw_config(duration, seed=0):
    """The rig of _config with a 0.3 V dead zone and 0.02 N m of Coulomb friction per axis."""
    return _config(duration, seed).with_overrides({
        "actuator.deadzone_pitch": HW_TRUTH["deadzone_pitch"],
        "actuator.deadzone_yaw": HW_TRUTH["deadzone_yaw"], "friction.model": "coulomb",
        "friction.coulomb_pitch": HW_TRUTH["coulomb_pitch"],
        "friction.coulomb_yaw": HW_TRUTH["coulomb_yaw"]})


def test_recovery_of_deadzone_and_coulomb_friction():
    """A 10 s rig log with a 0.3 V dead zone and 0.02 N m Coulomb friction (-F_c tanh(w / 0.01
    rad/s)) on both axes, all started at 0: the dead zones and Coulomb torques within 3 % of the
    truth and 3 standard errors, the other parameters as without them (3 %, the lag 15 %);
    identified.toml's hardware keys are the estimates."""
    cfg = _hw_config(10.0, seed=3)
    log = Log.from_result(tr.simulate("pid", cfg, check=False), name="hw-10s")
    est = est_mod.identify([log], rotor_lag=True, deadzone=True, coulomb=True)
    assert est.converged
    truth = dict(_truth(cfg), **HW_TRUTH)
    for name, start, value, se, _ in est.table():
        rel = abs(value / truth[name] - 1.0)
        assert rel < (0.15 if name.startswith("tau") else 0.03), (name, value, truth[name])
        if name in HW_TRUTH:
            assert start == 0.0 and abs(value - truth[name]) < 3.0 * se, (name, value, se)
    assert min(est.fits[0].fit) > 95.0, est.fits[0].fit
    back = est.config()
    assert back.value("friction.model") == "coulomb" and back.value("actuator.model") == "lag"
    for name, value in zip(est.names, est.value):
        if name in HW_TRUTH:
            key = est_mod.HW_KEY[name]
            assert back.value(key) == value, key


def test_deadzone_needs_the_lag_and_the_refusal_still_holds():
    """--deadzone without --rotor-lag is refused (the simulation's dead zone acts on the lag's
    voltage); with the dead zones and Coulomb torques free, m_h with every gain is still refused
    as one scale, before optimising."""
    with pytest.raises(TwinrotorInputError, match="--rotor-lag"):
        est_mod.free_names(deadzone=True)
    with pytest.raises(TwinrotorInputError, match="--coulomb"):
        est_mod.free_names(free=("coulomb_yaw",))
    names = est_mod.free_names(free=("m_h", "K_py", "K_yp"), rotor_lag=True, deadzone=True,
                               coulomb=True)
    assert names[-4:] == est_mod.DEADZONE_NAMES + est_mod.COULOMB_NAMES
    log = Log.from_result(tr.simulate("pid", _hw_config(2.0), check=False))
    with pytest.raises(TwinrotorInputError, match="scale together"):
        est_mod.identify([log], free=names, rotor_lag=True, coulomb=True)


def test_excite_identify_replay_compare_loop(tmp_path, capsys):
    """The README's loop: excite on a rig with a dead zone and Coulomb friction, identify with
    --rig (the rig's one sample of I/O delay known to the model), then identified.toml alone:
    replay fits > 99 % on both axes, compare runs (exit 0)."""
    from twinrotor.cli import main

    log, ident, cmp = tmp_path / "log.csv", tmp_path / "ident", tmp_path / "cmp"
    hw = [f"--set={k}={v}" for k, v in (("actuator.deadzone_pitch", 0.3),
                                        ("actuator.deadzone_yaw", 0.3),
                                        ("friction.model", "coulomb"),
                                        ("friction.coulomb_pitch", 0.02),
                                        ("friction.coulomb_yaw", 0.02), ("perturb.J_p", 0.1))]
    assert main(["excite", "--rig", "quanser", "--duration", "8", "--out", str(log), *hw]) == 0
    assert main(["identify", str(log), "--rig", "quanser", "--rotor-lag", "--deadzone",
                 "--coulomb", "--out", str(ident)]) == 0
    capsys.readouterr()
    cfg = tr.Config.resolve(str(ident / "identified.toml"))
    assert cfg.value("friction.coulomb_pitch") == pytest.approx(0.02, rel=0.03)
    assert cfg.value("actuator.deadzone_yaw") == pytest.approx(0.3, rel=0.03)
    assert cfg.value("stops.model") == "on" and cfg.value("sensor.model") == "encoder"
    assert cfg.value("sim.io_delay") == 1
    assert main(["replay", str(log), "--config", str(ident / "identified.toml"), "--json"]) == 0
    fit = json.loads(capsys.readouterr().out)["replays"][0]["fit_percent"]
    assert fit["theta"] > 99.0 and fit["psi"] > 99.0, fit
    assert main(["compare", "--config", str(ident / "identified.toml"), "--draws", "0",
                 "--controller", "pid,pid-afc", "--no-dob-study", "--out", str(cmp)]) == 0
    assert (cmp / "compare.md").exists()


def test_ipopt_prints_nothing_with_the_identification_options():
    """The first IPOPT solve of a process prints its banner ("This program contains Ipopt")
    unless told not to: with ``IPOPT_QUIET``, what identify passes, a fresh process solving a
    small NLP writes nothing to stdout or stderr (and the same NLP without the options does,
    so the check can fail)."""
    code = ("import casadi as ca, json, sys\n"
            "from twinrotor.ident.estimate import IPOPT_QUIET\n"
            "x = ca.SX.sym('x', 2)\n"
            "opts = IPOPT_QUIET if sys.argv[1] == 'quiet' else {}\n"
            "S = ca.nlpsol('S', 'ipopt', {'x': x, 'f': ca.sumsqr(x - 1)}, opts)\n"
            "assert abs(float(S(x0=[0, 0])['x'][0]) - 1) < 1e-8\n")
    quiet = subprocess.run([sys.executable, "-c", code, "quiet"], capture_output=True, text=True,
                           check=True)
    loud = subprocess.run([sys.executable, "-c", code, "loud"], capture_output=True, text=True,
                          check=True)
    assert "Ipopt" in loud.stdout + loud.stderr
    assert quiet.stdout + quiet.stderr == ""
