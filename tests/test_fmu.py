"""FMI 2.0 co-simulation FMUs (twinrotor.rt.fmu), checked by FMPy (an independent FMI importer):
both validate without problems and run in `fmpy.simulate_fmu`; a master written here with
FMPy's FMU2 slave API connects the plant FMU and a controller FMU and reproduces `simulate`'s
run (signals to 1e-9) and its step metrics, recomputed here from their definitions, within 1 %
for pid-afc and lqr-i on the rig; bad input returns fmi2Error with a logged message naming it and
leaves the FMU usable."""

import math
import shutil

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")  # the [fmi] extra, in [test]
from fmpy import extract, read_model_description  # noqa: E402
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,  # noqa: E402
                       fmi2CallbackLoggerTYPE)
from fmpy.validation import validate_fmu  # noqa: E402

from twinrotor.params import Config  # noqa: E402
from twinrotor.rt.fmu import export_controller_fmu, export_plant_fmu  # noqa: E402

pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")

CFG = Config.rig("quanser").with_overrides({"sim.duration": 10.0})


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    d = tmp_path_factory.mktemp("fmu")
    out = {"plant": export_plant_fmu(CFG, d / "plant.fmu")}
    for name in ("pid-afc", "lqr-i"):
        out[name] = export_controller_fmu(name, CFG, d / f"{name}.fmu")
    return out


class _Slave:
    """An FMU2Slave with its value references by name and its log messages kept."""

    def __init__(self, path, tmp):
        self.md = read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.messages = []

        def log(env, name, status, category, message):
            self.messages.append((status, message.decode()))

        self._cb = fmi2CallbackFunctions()
        self._cb.logger = fmi2CallbackLoggerTYPE(log)
        self._cb.freeMemory = fmi2CallbackFreeMemoryTYPE(lambda p: None)
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=extract(str(path), str(tmp)),
                             modelIdentifier=self.md.coSimulation.modelIdentifier,
                             instanceName=self.md.modelName)
        self.fmu.instantiate(callbacks=self._cb)
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()

    def set(self, **values):
        self.fmu.setReal([self.vr[k] for k in values], list(values.values()))

    def get(self, *names):
        return self.fmu.getReal([self.vr[k] for k in names])


def test_fmus_validate_and_simulate(fmus):
    """`fmpy.validation.validate_fmu` finds no problem in either FMU, and `fmpy.simulate_fmu`
    runs each for 0.5 s at its own step (the plant under 10 V of pitch voltage rises off the
    stop; the controller under its default inputs saturates both voltages)."""
    for path in fmus.values():
        assert validate_fmu(str(path)) == []
    md = read_model_description(str(fmus["plant"]))
    assert md.coSimulation.canHandleVariableCommunicationStepSize is False
    assert float(md.defaultExperiment.stepSize) == CFG.value("sim.dt")
    units = {v.name: v.unit for v in md.modelVariables}
    assert (units["u_theta"], units["d_theta"], units["theta"], units["theta_dot"]) == (
        "V", "N.m", "rad", "rad/s")
    r = fmpy.simulate_fmu(str(fmus["plant"]), stop_time=0.5, start_values={"u_theta": 10.0})
    assert len(r) == 501 and r["theta"][-1] > r["theta"][0] + 0.01
    r = fmpy.simulate_fmu(str(fmus["pid-afc"]), stop_time=0.5)
    assert len(r) == 501 and abs(r["u_theta"][-1]) == CFG.plant.u_p_max


def _step_metrics(t, y, r, y0, band):
    """Settling time and overshoot (%) from their definitions (twinrotor.metrics docstring):
    the sample after the last one outside band |S| of r, and 100 max(0, max sign(S)(y - y0) -
    |S|) / |S|, with S = r - y0."""
    S = r - y0
    out = np.flatnonzero(np.abs(r - y) > band * abs(S))
    settling = t[out[-1]] + (t[1] - t[0]) if out.size else 0.0
    over = 100 * max(0.0, np.max(np.sign(S) * (y - y0)) - abs(S)) / abs(S)
    return settling, over


@pytest.mark.parametrize("name", ["pid-afc", "lqr-i"])
def test_fmu_master_reproduces_simulate(fmus, tmp_path, name):
    """The plant FMU and the controller FMU connected by a master written here (FMPy's FMU2
    slave API; the controller's outputs feed through from its inputs of the same sample, its
    state committed by doStep): 10 s on the rig, the pitch and yaw trajectories and voltages
    equal `simulate`'s to 1e-9, and the settling times and overshoots recomputed from the
    trajectories are within 1 % of `simulate`'s metrics."""
    from twinrotor import simulate

    plant, ctrl = _Slave(fmus["plant"], tmp_path / "p"), _Slave(fmus[name], tmp_path / "c")
    plant.fmu.exitInitializationMode()
    r = (CFG.value("sim.ref_pitch"), CFG.value("sim.ref_yaw"))
    y = plant.get("theta_meas", "psi_meas", "theta_dot", "psi_dot")
    ctrl.set(r_theta=r[0], r_psi=r[1], theta=y[0], psi=y[1], theta_dot=y[2], psi_dot=y[3])
    ctrl.fmu.exitInitializationMode()
    dt, n = CFG.value("sim.dt"), CFG.n_steps
    x, u = np.empty((n, 2)), np.empty((n, 2))
    for k in range(n):
        y = plant.get("theta_meas", "psi_meas", "theta_dot", "psi_dot", "theta", "psi")
        x[k] = y[4:6]
        ctrl.set(r_theta=r[0], r_psi=r[1], theta=y[0], psi=y[1], theta_dot=y[2], psi_dot=y[3])
        u[k] = ctrl.get("u_theta", "u_psi")
        plant.set(u_theta=u[k, 0], u_psi=u[k, 1], d_theta=0.0, d_psi=0.0)
        ctrl.fmu.doStep(k * dt, dt)
        plant.fmu.doStep(k * dt, dt)
    for s in (plant, ctrl):
        s.fmu.terminate()
        s.fmu.freeInstance()
    res = simulate(name, CFG)
    assert np.max(np.abs(x[:, 0] - res["theta"])) < 1e-9
    assert np.max(np.abs(x[:, 1] - res["psi"])) < 1e-9
    assert np.max(np.abs(u[:, 0] - res["u_theta"])) < 1e-9
    t = np.arange(n) * dt
    y0 = (-CFG.true_plant().theta_max, CFG.value("sim.psi0"))  # sim.start = on-stop
    for i, ax in enumerate(("pitch", "yaw")):
        settling, over = _step_metrics(t, x[:, i], r[i], y0[i], CFG.value("sim.settle_band"))
        assert settling == pytest.approx(res.metrics[f"{ax}_settling_time"], rel=0.01)
        assert over == pytest.approx(res.metrics[f"{ax}_overshoot"], rel=0.01, abs=1e-6)


def test_fmu_refuses_bad_input_and_stays_usable(fmus, tmp_path):
    """NaN and inf inputs, a parameter outside its range, a write to an output, a value
    reference that does not exist, a step size other than dt, a communication point other than
    the FMU's time, a call out of the state machine: each returns fmi2Error with a logged
    message naming the variable or the call, changes nothing, and the FMU steps on afterwards."""
    p = _Slave(fmus["plant"], tmp_path / "p")
    dt = CFG.value("sim.dt")

    def refused(call, *words):
        p.messages.clear()
        with pytest.raises(FMICallException) as exc:
            call()
        assert exc.value.status == 3  # fmi2Error
        text = " ".join(m for _, m in p.messages)
        assert all(w in text for w in words), (words, text)

    refused(lambda: p.fmu.doStep(0.0, dt), "fmi2DoStep", "initialization mode")
    p.fmu.exitInitializationMode()
    before = p.get("theta", "psi")
    refused(lambda: p.set(u_theta=math.nan), "u_theta", "not finite")
    refused(lambda: p.set(d_psi=math.inf), "d_psi", "not finite")
    refused(lambda: p.set(**{"plant.J_p": -1.0}), "plant.J_p", "outside")
    refused(lambda: p.set(theta=0.1), "theta", "output")
    refused(lambda: p.set(theta0=0.1), "theta0", "fixed parameter")
    refused(lambda: p.fmu.setReal([999], [0.0]), "999", "does not exist")
    refused(lambda: p.fmu.doStep(0.0, 2 * dt), "communicationStepSize", "0.002")
    refused(lambda: p.fmu.doStep(0.5, dt), "currentCommunicationPoint", "0.5")
    assert p.get("theta", "psi") == before
    p.set(u_theta=12.0, **{"plant.J_p": 0.05})  # a tunable parameter between steps
    p.fmu.doStep(0.0, dt)
    p.fmu.doStep(dt, dt)
    assert p.get("v_theta")[0] > 0.1  # the rotor's thrust voltage rises through its lag
    p.fmu.terminate()
    refused(lambda: p.fmu.doStep(2 * dt, dt), "fmi2DoStep", "terminated")
    p.fmu.freeInstance()
