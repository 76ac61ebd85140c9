"""`twinrotor export-controller`: the controller alone as C99, compiled warning-free, without
allocation, and driven in a C closed loop with an independent plant (eqs 7-8 typed in C, RK4,
the rotor lag, the encoders, the pitch stops): its voltages equal those of `simulate` (1e-12 V)."""

import json
import math
import shutil
import subprocess
import sys

import numpy as np
import pytest

from twinrotor.closed_loop import simulate
from twinrotor.codegen.controller import export_controller
from twinrotor.errors import TwinrotorInputError
from twinrotor.params import Config

pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")

_CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-O2"]

# The plant, typed from the paper's equations (7)-(8) with d added to the generalised forces; the
# rotor lag v' = (u - v) / tau; RK4 on [x, v] with u held; the stops' impact law; the encoders.
_DRIVER = r"""
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include "twinrotor_ctrl.h"

static const double G = %(g)r, KPP = %(K_pp)r, KPY = %(K_py)r, KYP = %(K_yp)r, KYY = %(K_yy)r;
static const double DP = %(D_p)r, DY = %(D_y)r, M = %(m_h)r, L = %(l_cm)r, JP = %(J_p)r;
static const double JY = %(J_y)r, UPMAX = %(u_p_max)r, UYMAX = %(u_y_max)r, TMAX = %(theta_max)r;
static const double DT = %(dt)r, TAU0 = %(tau0)r, TAU1 = %(tau1)r, REST = %(rest)r;
static const double COUNTS0 = %(counts0)r, COUNTS1 = %(counts1)r;
static const int LAG = %(lag)d, STOPS = %(stops)d, ENCODER = %(encoder)d;
/* the reference of each axis: offset +/- amplitude, each for half a period, the period shifted by
 * the phase (rad of the period); a step to OFF is amplitude 0 */
static const double RA[2] = {%(ra0)r, %(ra1)r}, RT[2] = {%(rt0)r, %(rt1)r};
static const double RO[2] = {%(ro0)r, %(ro1)r}, RP[2] = {%(rp0)r, %(rp1)r};

static void reference(long k, double *r) {
  int i;
  for (i = 0; i < 2; ++i) {
    double m = fmod(k * DT + RP[i] / 6.283185307179586 * RT[i], RT[i]); /* time in the period */
    if (m < 0) m += RT[i];
    r[i] = m < 0.5 * RT[i] ? RO[i] + RA[i] : RO[i] - RA[i];
  }
}

static void f(const double *s, const double *u, const double *d, double *ds) {
  double th = s[0], thd = s[2], psd = s[3];
  const double *v = LAG ? s + 4 : u;
  double delta = M * L * L * psd * psd * sin(th) * cos(th);
  double beta = M * G * L * cos(th);
  double gamma = 2 * M * L * L * sin(th) * cos(th) * thd * psd;
  ds[0] = thd;
  ds[1] = psd;
  ds[2] = (KPP * v[0] + KPY * v[1] + d[0] - DP * thd - delta - beta) / (JP + M * L * L);
  ds[3] = (KYP * v[0] + KYY * v[1] + d[1] - DY * psd + gamma) / (JY + M * L * L * cos(th) * cos(th));
  ds[4] = (u[0] - s[4]) / TAU0;
  ds[5] = (u[1] - s[5]) / TAU1;
}

static void measure(const double *s, double *y) {
  double q0 = 6.283185307179586 / COUNTS0, q1 = 6.283185307179586 / COUNTS1; /* 2 pi */
  y[0] = ENCODER ? q0 * floor(s[0] / q0 + 0.5) : s[0];
  y[1] = ENCODER ? q1 * floor(s[1] / q1 + 0.5) : s[1];
  y[2] = s[2];
  y[3] = s[3];
}

int main(int argc, char **argv) {
  long n = atol(argv[1]), k;
  int i, j;
  double s[6] = {%(x0)r, %(x1)r, 0.0, 0.0, %(v0)r, %(v1)r};
  double y[4], u[2], k1[6], k2[6], k3[6], k4[6], t[6], d[2], r[2], lg[4];
  double q[2 * %(delay)d + 2], ua[2]; /* sim.io_delay: the commands on their way to the plant */
  for (i = 0; i < %(delay)d; ++i) { q[2 * i] = %(v0)r; q[2 * i + 1] = %(v1)r; }
  FILE *fd = fopen(argv[2], "rb"), *fu = fopen(argv[3], "wb"), *fl = fopen(argv[4], "wb");
  FILE *fy = argc > 5 ? fopen(argv[5], "rb") : NULL; /* replay: the measurements from a file */
  twinrotor_ctrl_state ctrl;
  measure(s, y);
  reference(0, r);
  twinrotor_ctrl_init(&ctrl, r, y);
  for (k = 0; k < n; ++k) {
    if (fread(d, sizeof(double), 2, fd) != 2) return 1;
    measure(s, y);
    if (fy && fread(y, sizeof(double), 4, fy) != 4) return 1;
    reference(k, r);
    twinrotor_ctrl_step(&ctrl, r, y, u);
    fwrite(u, sizeof(double), 2, fu);
    lg[0] = s[0]; lg[1] = s[1]; lg[2] = r[0]; lg[3] = r[1]; /* the angles at t = k dt, r */
    fwrite(lg, sizeof(double), 4, fl);
    ua[0] = u[0]; ua[1] = u[1];
    if (%(delay)d > 0) { /* the plant holds the command of %(delay)d samples before */
      ua[0] = q[0]; ua[1] = q[1];
      for (i = 0; i + 2 < 2 * %(delay)d; ++i) q[i] = q[i + 2];
      q[2 * %(delay)d - 2] = u[0]; q[2 * %(delay)d - 1] = u[1];
    }
    f(s, ua, d, k1);
    for (i = 0; i < 6; ++i) t[i] = s[i] + 0.5 * DT * k1[i];
    f(t, ua, d, k2);
    for (i = 0; i < 6; ++i) t[i] = s[i] + 0.5 * DT * k2[i];
    f(t, ua, d, k3);
    for (i = 0; i < 6; ++i) t[i] = s[i] + DT * k3[i];
    f(t, ua, d, k4);
    for (j = 0; j < 6; ++j) s[j] = s[j] + (DT / 6.0) * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]);
    if (STOPS && fabs(s[0]) > TMAX) {
      int up = s[0] > 0;
      s[0] = up ? TMAX : -TMAX;
      if ((up && s[2] > 0) || (!up && s[2] < 0)) s[2] = -REST * s[2];
    }
  }
  fclose(fd);
  fclose(fu);
  fclose(fl);
  if (fy) fclose(fy);
  (void) UPMAX; (void) UYMAX;
  return 0;
}
"""


def _reference_fields(c):
    """The driver's square waves for the configured references (``step``: amplitude 0)."""
    out = {}
    for i, axis in enumerate(("pitch", "yaw")):
        kind = c.value(f"ref.kind_{axis}")
        if kind == "step":
            vals = (0.0, 1.0, c.value(f"sim.ref_{axis}"), 0.0)
        elif kind == "square":
            vals = tuple(c.value(f"ref.{n}_{axis}") for n in ("amplitude", "period", "offset",
                                                               "phase"))
        else:
            raise ValueError(f"the driver generates step and square references, not {kind}")
        out.update({f"{n}{i}": float(v) for n, v in zip(("ra", "rt", "ro", "rp"), vals)})
    return out


def _run_c(tmp_path, name, config, res, replay=False, log=False):
    """Export, compile with the driver, run over the disturbance of ``res``; the C voltages
    (and with ``log`` the array (N, 4) of theta, psi at each sample and the references).
    ``replay``: the controller reads simulate's measurements instead of the C plant's."""
    d = tmp_path / name
    export_controller(name, config, out=d)
    c = config
    lag = c.value("actuator.model") == "lag"
    x0 = (-c.plant.theta_max if c.value("sim.start") == "on-stop" else c.value("sim.theta0"),
          c.value("sim.psi0"))
    v0 = (res["v_theta"][0], res["v_psi"][0])
    fields = {n: float(getattr(c.plant, n)) for n in ("g", "K_pp", "K_py", "K_yp", "K_yy", "D_p",
                                                      "D_y", "m_h", "l_cm", "J_p", "J_y",
                                                      "u_p_max", "u_y_max", "theta_max")}
    src = _DRIVER % dict(fields, dt=c.value("sim.dt"), tau0=c.value("actuator.tau_pitch"),
                         tau1=c.value("actuator.tau_yaw"), rest=c.value("stops.restitution"),
                         counts0=float(c.value("sensor.counts_pitch")),
                         counts1=float(c.value("sensor.counts_yaw")), lag=int(lag),
                         stops=int(c.value("stops.model") == "on"),
                         encoder=int(c.value("sensor.model") == "encoder"),
                         x0=float(x0[0]), x1=float(x0[1]), v0=float(v0[0]), v1=float(v0[1]),
                         delay=int(c.value("sim.io_delay")),
                         **_reference_fields(c))
    (d / "drive.c").write_text(src)
    exe = d / "drive"
    proc = subprocess.run(["cc", *_CFLAGS, "-I", str(d), str(d / "drive.c"),
                           str(d / "twinrotor_ctrl.c"), "-o", str(exe), "-lm"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    n = len(res.t)
    np.ascontiguousarray(np.column_stack([res["d_theta"], res["d_psi"]])).tofile(d / "d.bin")
    extra = []
    if replay:
        y = np.column_stack([res["theta_meas"], res["psi_meas"], res["theta_dot"], res["psi_dot"]])
        np.ascontiguousarray(y).tofile(d / "y.bin")
        extra = [str(d / "y.bin")]
    subprocess.run([str(exe), str(n), str(d / "d.bin"), str(d / "u.bin"), str(d / "log.bin"),
                    *extra], check=True)
    u = np.fromfile(d / "u.bin").reshape(n, 2)
    if log:
        return u, np.fromfile(d / "log.bin").reshape(n, 4), d
    return u, d


_RIG = Config.rig().with_overrides({"disturbance.kind": "random", "sim.duration": 8.0})


@pytest.mark.parametrize("name", ["pid", "pid-afc", "pid-afc-il", "pid-afc-fl", "st-pid-afc",
                                  "lqr-i", "pid-dob", "adrc", "mpc", "smc"])
def test_exported_controller_matches_simulate_on_the_rig(tmp_path, name):
    """--rig quanser, random disturbance, 8 s: the exported controller in a C closed loop with the
    independent plant (holding each command over the sample sim.io_delay later, the rig's one)
    gives simulate's voltages to 1e-12 V at every sample; the object compiles
    under -std=c99 -Wall -Wextra -Werror and `nm` lists no malloc, calloc, realloc or free and no
    writable global data."""
    res = simulate(name, _RIG)
    u_c, d = _run_c(tmp_path, name, _RIG, res)
    u_py = np.column_stack([res["u_theta"], res["u_psi"]])
    assert np.max(np.abs(u_c - u_py)) <= 1e-12, np.max(np.abs(u_c - u_py))
    assert np.ptp(u_py[:, 0]) > 1.0  # the controller did work: the comparison is not vacuous
    obj = d / "ctrl.o"
    subprocess.run(["cc", *_CFLAGS, "-c", str(d / "twinrotor_ctrl.c"), "-o", str(obj)], check=True)
    syms = subprocess.run(["nm", str(obj)], capture_output=True, text=True, check=True).stdout
    undefined = {line.split()[-1] for line in syms.splitlines() if " U " in line}
    assert not undefined & {"malloc", "calloc", "realloc", "free"}, undefined
    writable = [line for line in syms.splitlines() if line.split()[-2] in ("B", "b", "D", "d", "C")]
    assert writable == [], writable


@pytest.mark.parametrize("name", ["lqr-i", "mpc"])
def test_exported_model_based_controllers_with_their_filters_and_the_io_delay(tmp_path, name):
    """lqr-i and mpc with their Kalman filters, --rig quanser, the pulse disturbance and
    sim.io_delay = 2 (the C plant loop delays its commands by two samples too), 6 s: the
    exported controller's voltages equal simulate's to 1e-9 V and the RMS tracking error of
    each axis over the run agrees within 1 % relative (the disturbance acts: the filter's
    estimate of the pitch torque, logged, rises above 0.5 N m)."""
    cfg = Config.rig().with_overrides({"disturbance.kind": "pulse", "sim.duration": 6.0,
                                       "sim.io_delay": 2})
    res = simulate(name, cfg)
    u_c, lg, _ = _run_c(tmp_path, name, cfg, res, log=True)
    u_py = np.column_stack([res["u_theta"], res["u_psi"]])
    assert np.max(np.abs(u_c - u_py)) <= 1e-9, np.max(np.abs(u_c - u_py))
    for i, (ang, ref) in enumerate((("theta", "ref_theta"), ("psi", "ref_psi"))):
        rms_c, rms_py = _rms(lg[:, 2 + i] - lg[:, i]), _rms(res[ref] - res[ang])
        assert abs(rms_c - rms_py) <= 0.01 * rms_py, (ang, rms_c, rms_py)
    assert np.max(res["d_hat_theta"]) > 0.5


def test_exported_controller_without_rig_and_command_torque(tmp_path):
    """Ideal sensors, afc.torque = command, pulse disturbance, PID-AFC-IL (it reads the exact
    rates: the exact estimator). Fed simulate's measurements, the C controller gives simulate's
    voltages to 1e-12 V; in the C closed loop to 5e-12 V (measured 1.4e-12: the estimator
    differentiates the rates of two independent RK4 plants, whose rounding differs at 1e-16
    relative, and divides by dt; with the encoders of the rig test that rounding is quantised
    away)."""
    cfg = Config().with_overrides({"afc.torque": "command", "disturbance.kind": "pulse",
                                   "sim.duration": 6.0})
    res = simulate("pid-afc-il", cfg)
    u_py = np.column_stack([res["u_theta"], res["u_psi"]])
    u_rep, d = _run_c(tmp_path, "pid-afc-il", cfg, res, replay=True)
    assert np.max(np.abs(u_rep - u_py)) <= 1e-12, np.max(np.abs(u_rep - u_py))
    u_c, _ = _run_c(tmp_path / "loop", "pid-afc-il", cfg, res)
    assert np.max(np.abs(u_c - u_py)) <= 5e-12, np.max(np.abs(u_c - u_py))
    assert "The rates are read." in (d / "README.md").read_text()


@pytest.mark.parametrize("sets, words", [
    ({}, "afc.torque = true"),
    ({"afc.torque": "command", "afc.delay": 0}, "afc.torque must be true"),
    ({"afc.substeps": 4, "afc.torque": "command"}, "afc.substeps = 4"),
])
def test_export_refuses_what_a_rig_cannot_run(tmp_path, sets, words):
    """A true-torque AFC, a zero-delay AFC and AFC substeps are refused, the reason named, before
    anything is written."""
    with pytest.raises(TwinrotorInputError, match=words.replace(".", r"\.")):
        export_controller("pid-afc", Config().with_overrides(sets), out=tmp_path / "x")
    assert not (tmp_path / "x").exists()


def test_export_cli(tmp_path):
    """`twinrotor export-controller --controller pid-afc --rig quanser --out DIR` writes the three
    files and prints their paths; a refused configuration exits 2 without a traceback."""
    out = tmp_path / "ctrl"
    proc = subprocess.run([sys.executable, "-m", "twinrotor", "export-controller", "--controller",
                           "pid-afc", "--rig", "quanser", "--out", str(out), "--json"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout)
    assert sorted(p.rsplit("/", 1)[-1] for p in info["files"]) == sorted(
        ["README.md", "twinrotor_ctrl.c", "twinrotor_ctrl.h"])
    assert info["reads_rates"] is False and info["dt_s"] == 0.001
    assert math.isclose(info["state_size"], len(info["state"]))
    proc = subprocess.run([sys.executable, "-m", "twinrotor", "export-controller", "--controller",
                           "pid-afc", "--out", str(tmp_path / "y")], capture_output=True, text=True)
    assert proc.returncode == 2 and "afc.torque" in proc.stderr and "Traceback" not in proc.stderr


def _rms(e):
    return float(np.sqrt(np.mean(np.square(e))))


_SQUARE = Config().with_overrides({
    "afc.torque": "command", "sim.duration": 20.0,
    "ref.kind_pitch": "square", "ref.kind_yaw": "square",
    "ref.amplitude_pitch": math.radians(10.0), "ref.amplitude_yaw": math.radians(10.0),
    "ref.period_pitch": 8.0, "ref.period_yaw": 8.0})


def test_exported_controller_tracks_a_square_wave_given_by_the_caller(tmp_path):
    """PID-AFC (afc.torque = command, exact sensors: the defaults), square references of 10 deg
    and 8 s on both axes for 20 s. The C program generates the square wave itself and passes it
    to twinrotor_ctrl_step(s, r, y, u) at every sample, the independent C plant closing the loop;
    the RMS tracking error |r - y| of each axis over the run agrees with the one of simulate's
    logged signals (theta, ref_theta; psi, ref_psi) within 1 % relative (measured: equal in
    every digit, 3.619 and 4.429 deg). r0 = r(0) = +10 deg differs from sim.ref_* (20 deg), so
    the match also shows that init takes its reference from r0, not from the configuration."""
    res = simulate("pid-afc", _SQUARE)
    u_c, lg, d = _run_c(tmp_path, "pid-afc", _SQUARE, res, log=True)
    header = (d / "twinrotor_ctrl.h").read_text()
    assert ("void twinrotor_ctrl_step(twinrotor_ctrl_state *s, const double r[2], "
            "const double y[4],") in header
    assert "TWINROTOR_CTRL_R" not in header
    # the same experiment: the C square wave is simulate's reference at every sample
    assert np.array_equal(lg[:, 2], res["ref_theta"]) and np.array_equal(lg[:, 3], res["ref_psi"])
    assert np.ptp(res["ref_theta"]) == pytest.approx(math.radians(20.0), rel=1e-12)
    for i, (ang, ref) in enumerate((("theta", "ref_theta"), ("psi", "ref_psi"))):
        rms_c = _rms(lg[:, 2 + i] - lg[:, i])
        rms_py = _rms(res[ref] - res[ang])
        assert abs(rms_c - rms_py) <= 0.01 * rms_py, (ang, rms_c, rms_py)
        # not vacuous: the reference moved, the helicopter followed it
        assert 0.005 < rms_py < math.radians(10.0), (ang, rms_py)
    print("rms C", _rms(lg[:, 2] - lg[:, 0]), _rms(lg[:, 3] - lg[:, 1]),
          "rms simulate", _rms(res["ref_theta"] - res["theta"]), _rms(res["ref_psi"] - res["psi"]),
          "max |du| V", np.max(np.abs(u_c - np.column_stack([res["u_theta"], res["u_psi"]]))))


_RFF_SCHEME = '''
import twinrotor as tr


class ReferenceFeedForward(tr.Scheme):
    name = "pd-rff"
    description = "PD with feed-forward of the reference's rate and acceleration"
    params = (*tr.axis_params("rff.kp", 40.0, "V/rad", "proportional gain", lo=0.0),
              *tr.axis_params("rff.kd", 12.0, "V s/rad", "rate gain", lo=0.0),
              *tr.axis_params("rff.kv", 0.0, "V s/rad", "reference-rate gain", lo=0.0),
              *tr.axis_params("rff.ka", 0.0, "V s^2/rad", "reference-acceleration gain", lo=0.0))

    def step(self, ctx):
        return (ctx.param("rff.kp") * ctx.e - ctx.param("rff.kd") * ctx.y[2:4]
                + ctx.param("rff.kv") * ctx.r_dot + ctx.param("rff.ka") * ctx.r_ddot)


SCHEME = ReferenceFeedForward()
'''


@pytest.fixture(scope="module")
def rff_scheme(tmp_path_factory):
    from twinrotor.controllers.user import resolve_scheme

    src = tmp_path_factory.mktemp("rff") / "rff.py"
    src.write_text(_RFF_SCHEME)
    return resolve_scheme(str(src))  # registers its parameters


@pytest.mark.parametrize("sets", [{"rff.kv_pitch": 1.0}, {"rff.ka_yaw": 0.1}])
def test_export_refuses_a_step_that_reads_the_reference_rate(tmp_path, rff_scheme, sets):
    """A step whose voltages depend on ctx.r_dot or ctx.r_ddot (CasADi sparsity, the
    configuration's gains folded in) is refused in one line naming the reference's rate, before
    anything is written; with those gains 0 the same scheme exports."""
    with pytest.raises(TwinrotorInputError, match=r"reads the reference's rate or acceleration") \
            as err:
        export_controller(rff_scheme, Config().with_overrides(sets), out=tmp_path / "x")
    assert "\n" not in str(err.value) and "pid.r_ff" in str(err.value)
    assert not (tmp_path / "x").exists()
    paths = export_controller(rff_scheme, Config(), out=tmp_path / "ok")
    assert len(paths) == 3


def test_export_refuses_the_pid_reference_feed_forward(tmp_path):
    """PID-AFC with its reference feed-forward on (pid.r_ff, where the tree has it: a non-default
    choice, or a gain of 1) reads the reference's rate, which the exported step does not have:
    refused in one line, nothing written."""
    from twinrotor.components import PARAMS

    if "pid.r_ff" not in PARAMS:
        pytest.skip("pid.r_ff is not registered in this tree")
    p = PARAMS["pid.r_ff"]
    choices = p.valid_choices()
    on = next(c for c in choices if c != p.default) if choices else 1.0
    cfg = Config().with_overrides({"afc.torque": "command", "pid.r_ff": on})
    with pytest.raises(TwinrotorInputError, match=r"reads the reference's rate or acceleration"):
        export_controller("pid-afc", cfg, out=tmp_path / "x")
    assert not (tmp_path / "x").exists()
