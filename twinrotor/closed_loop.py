"""The closed loop of plant, controller, disturbance and metrics, one sample at a time.

:func:`closed_loop_step` composes, for one control scheme, the controller step
(:mod:`twinrotor.controllers.schemes`), the disturbance generator
(:mod:`twinrotor.disturbances`), one RK4 step of the derived plant (:mod:`twinrotor.model`) with
the voltages and disturbances held over the sample, and the metric accumulators
(:mod:`twinrotor.metrics`) into one SX Function

    ``cl_<scheme>(z, w_ext, P) -> (z_next, log)``

with ``z`` the whole loop state (layout :data:`Z_LAYOUT`), ``w_ext`` a user disturbance sample
(used by the ``array`` kind), ``P`` the parameter vector (:data:`twinrotor.params.LAYOUT`) and
``log`` the signals of :data:`LOG_NAMES` at this sample. The same Function is mapped over time
with ``mapaccum`` in blocks for :func:`simulate`, and exported to C for sweeps
(:mod:`twinrotor.codegen`).

Timing within a sample k (t = k dt): the controller reads the state x_k (the rates' backward
difference gives the acceleration measured over the previous sample) and the actuator torque of
the previous sample, and sets u_k; u_k and d_k are held while RK4 integrates to x_{k+1}.
"""

from __future__ import annotations

import dataclasses
import functools

import casadi as ca
import numpy as np

from twinrotor.controllers.schemes import CTRL_STATE, INTERNALS, controller_init, controller_step, param
from twinrotor.disturbances import DIST_PARAMS, disturbance_step
from twinrotor.errors import TwinrotorInputError
from twinrotor.metrics import NACC, finalize, metric_init, metric_step
from twinrotor.model.derive import NX, rk4_with_rate
from twinrotor.model.plant import PARAM_NAMES
from twinrotor.params import CONTROLLERS, LAYOUT, ST_POSITIVE, Config

__all__ = ["Z_LAYOUT", "LOG_NAMES", "LOG_UNITS", "NZ", "ACC_SLICE", "closed_loop_step",
           "closed_loop_init", "step_without_log", "Trajectory", "simulate", "run_vector",
           "metrics_of_state", "BLOCK"]

#: The closed-loop state z.
Z_LAYOUT = (("theta", "psi", "theta_dot", "psi_dot") + CTRL_STATE
            + ("u_prev_theta", "u_prev_psi", "rng_state", "rng_value", "s_theta", "s_psi", "k",
               "alpha_prev_theta", "alpha_prev_psi")
            + tuple(f"acc_{i}" for i in range(NACC)))
NZ = len(Z_LAYOUT)
_NC = len(CTRL_STATE)
_I_U = NX + _NC
_I_RNG = _I_U + 2
_I_K = _I_RNG + 4
_I_A = _I_K + 1
_I_ACC = _I_A + 2
#: Where the metric accumulators sit in z.
ACC_SLICE = slice(_I_ACC, NZ)

#: Signals logged at every sample (rows of :attr:`Trajectory.signals`).
LOG_NAMES = (("theta", "psi", "theta_dot", "psi_dot", "u_theta", "u_psi", "d_theta", "d_psi",
              "tau_theta", "tau_psi", "alpha_theta", "alpha_psi", "jerk_theta", "jerk_psi",
              "s_theta", "s_psi", "ref_theta", "ref_psi") + INTERNALS)
#: Units of the logged signals.
LOG_UNITS = dict(theta="rad", psi="rad", theta_dot="rad/s", psi_dot="rad/s", u_theta="V",
                 u_psi="V", d_theta="N m", d_psi="N m", tau_theta="N m", tau_psi="N m",
                 alpha_theta="rad/s^2", alpha_psi="rad/s^2", jerk_theta="rad/s^3",
                 jerk_psi="rad/s^3", s_theta="-", s_psi="-", ref_theta="rad", ref_psi="rad",
                 IN_theta="kg m^2", IN_psi="kg m^2", kp_theta="V/rad", kp_psi="V/rad",
                 ki_theta="V/(rad s)", ki_psi="V/(rad s)", kd_theta="V s/rad",
                 kd_psi="V s/rad", dest_theta="N m", dest_psi="N m", u_pid_theta="V",
                 u_pid_psi="V", u_ff="V", u_afc_theta="V", u_afc_psi="V")

#: Samples per mapaccum block in :func:`simulate`.
BLOCK = 1000
_MAX_LOG_BYTES = 4e9


def _sub(P, names):
    return ca.vertcat(*[param(P, n) for n in names])


@functools.lru_cache(maxsize=None)
def closed_loop_init() -> ca.Function:
    """``cl_init(P) -> z0``: the loop at rest at the initial angles, accumulators empty.

    With ``sim.start_trimmed`` = 1 (default) the previous voltages are the trim voltages, as if
    the helicopter had been held at rest there before the step; with 0 they are zero.
    """
    P = ca.SX.sym("P", len(LAYOUT))
    x0 = ca.vertcat(param(P, "sim.theta0"), param(P, "sim.psi0"), 0, 0)
    c0 = controller_init()(x0, P)
    # before t = 0 the helicopter is held at rest by the trim voltages of the controller's model
    # (sim.start_trimmed = 1), so the AFC's first measured torque balances gravity
    Kinv = ca.reshape(_sub(P, ["nom.Kinv_00", "nom.Kinv_10", "nom.Kinv_01", "nom.Kinv_11"]), 2, 2)
    mgl = param(P, "nom.ff_gain") * param(P, "nom.K_00")
    u_trim = param(P, "sim.start_trimmed") * ca.mtimes(Kinv, ca.vertcat(mgl * ca.cos(x0[0]), 0))
    z0 = ca.vertcat(x0, c0, u_trim, param(P, "disturbance.seed_state"), 0, 0, 0, 0, 0, 0,
                    metric_init().call([])[0])
    return ca.Function("cl_init", [P], [z0], ["P"], ["z0"])


@functools.lru_cache(maxsize=None)
def closed_loop_step(scheme: str, build_key: tuple = (41, "paper", 41)) -> ca.Function:
    """``cl_<scheme>(z, w_ext, P) -> (z_next, log)``: one sample of the closed loop."""
    if scheme not in CONTROLLERS:
        raise TwinrotorInputError(f"unknown controller {scheme!r}; valid: {', '.join(CONTROLLERS)}")
    z = ca.SX.sym("z", NZ)
    w_ext = ca.SX.sym("w_ext", 2)
    P = ca.SX.sym("P", len(LAYOUT))
    x = z[:NX]
    c = z[NX:_I_U]
    u_prev = z[_I_U:_I_RNG]
    rng = z[_I_RNG:_I_K]
    k = z[_I_K]
    alpha_prev = z[_I_A:_I_ACC]
    acc = z[_I_ACC:]
    p = _sub(P, [f"plant.{n}" for n in PARAM_NAMES])
    dt = param(P, "sim.dt")
    # the measured torque of the previous sample: the true plant's thrust gains (eq. 21, I_t K_t)
    K = ca.reshape(_sub(P, ["plant.K_pp", "plant.K_yp", "plant.K_py", "plant.K_yy"]), 2, 2)
    tau_meas = ca.mtimes(K, u_prev)
    c_next, u, w = controller_step(scheme, build_key)(c, x, tau_meas, k, P)
    d, rng_next, s = disturbance_step()(k, rng, w_ext, _sub(P, DIST_PARAMS))
    x_next, xdot = rk4_with_rate()(x, u, d, p, dt)
    alpha = xdot[2:4]
    # eq. (12): rate of change of the acceleration; undefined at the first sample, logged as 0
    jerk = ca.if_else(k > 0.5, (alpha - alpha_prev) / dt, ca.DM.zeros(2))
    r = _sub(P, ["sim.ref_pitch", "sim.ref_yaw"])
    y0 = _sub(P, ["sim.theta0", "sim.psi0"])
    sat = ca.fabs(c_next[_NC - 2:_NC])  # the controller flags saturated commands
    q = _sub(P, ["sim.dt", "sim.duration", "sim.settle_band", "sim.sse_window"])
    # a non-finite command (hidden by the saturation's fmin/fmax) counts as divergence too
    finite = ca.sum1(ca.fabs(w)) < ca.inf
    x_check = ca.if_else(finite, x_next, ca.DM.nan(NX))
    acc_next = metric_step()(acc, k, x[:2], r, y0, u, sat, jerk, x_check, q)
    z_next = ca.vertcat(x_next, c_next, u, rng_next, k + 1, alpha, acc_next)
    log = ca.vertcat(x, u, d, ca.mtimes(K, u), alpha, jerk, s, r, w)
    name = "cl_" + scheme.replace("-", "_")
    return ca.Function(name, [z, w_ext, P], [z_next, log], ["z", "w_ext", "P"], ["z_next", "log"])


@dataclasses.dataclass
class Trajectory:
    """One simulated run: signals indexed (signal, time), with the run's metrics.

    ``signals[i]`` is the signal ``names[i]`` (units :data:`LOG_UNITS`) at times ``t`` (s).
    ``metrics`` is :func:`twinrotor.metrics.finalize`'s dict; when ``diverged`` is True the
    per-axis metrics are None and ``t_diverged`` gives the time.
    """

    controller: str
    config: Config
    t: np.ndarray
    signals: np.ndarray
    names: tuple
    metrics: dict

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.signals[self.names.index(name)]
        except ValueError:
            raise KeyError(f"no signal {name!r}; signals: {', '.join(self.names)}") from None

    @property
    def states(self) -> np.ndarray:
        return self.signals[:4]

    @property
    def inputs(self) -> np.ndarray:
        return self.signals[4:6]

    @property
    def diverged(self) -> bool:
        return bool(self.metrics["diverged"])

    def to_csv(self, path) -> None:
        """Write time and every signal as CSV with a header of names and units."""
        header = ",".join(["t [s]"] + [f"{n} [{LOG_UNITS[n]}]" for n in self.names])
        np.savetxt(path, np.vstack([self.t, self.signals]).T, delimiter=",", header=header,
                   comments="", fmt="%.10g")


@functools.lru_cache(maxsize=None)
def _block_function(scheme, build_key, n, with_log):
    step = closed_loop_step(scheme, build_key) if with_log else _nolog(scheme, build_key)
    return step.mapaccum(f"cl_block_{n}", n)


def simulate(controller: str, config: Config | None = None, disturbance=None,
             log: bool = True) -> Trajectory:
    """Simulate one closed-loop run of ``controller`` (a :data:`~twinrotor.params.CONTROLLERS` name).

    ``disturbance``: for ``config.disturbance.kind == "array"``, the user's signal, shape (N,)
    (both axes) or (N, 2), N = duration / dt samples; it is scaled by the injection gains.
    ``log=False`` keeps only the metrics (no signals).
    """
    config = config or Config()
    if controller not in CONTROLLERS:
        raise TwinrotorInputError(f"unknown controller {controller!r}; valid: {', '.join(CONTROLLERS)}")
    if controller == "st-pid-afc":
        for key in ST_POSITIVE:
            group, name = key.split(".")
            if not getattr(getattr(config, group), name) > 0:
                raise TwinrotorInputError(f"{key} must be positive for st-pid-afc "
                                          "(Ki = Kp^2 / (rho Kd), eq. 27)")
    n = config.n_steps
    if log and n * (len(LOG_NAMES) + 1) * 8 > _MAX_LOG_BYTES:
        raise TwinrotorInputError(
            f"{n} samples with every signal logged need {n * (len(LOG_NAMES) + 1) * 8 / 1e9:.1f} GB; "
            f"at most {_MAX_LOG_BYTES / 1e9:.0f} GB: shorten sim.duration, or run without a log "
            "(metrics only: simulate without --plot/--out, or a sweep)")
    W = _external(config, disturbance, n)
    P = config.vector()
    z, sig = run_vector(controller, P, config.build_key(), W, log)
    metrics = metrics_of_state(z, P)
    t = np.arange(n) * config.sim.dt
    return Trajectory(controller, config, t if log else t[:0], sig, LOG_NAMES, metrics)


def run_vector(controller: str, P: np.ndarray, build_key: tuple, W: np.ndarray | None = None,
               log: bool = False):
    """Run the loop for one parameter vector P in the CasADi VM, in blocks of :data:`BLOCK`.

    Returns the final loop state z (:data:`Z_LAYOUT`) and the log (signals x samples; empty
    when ``log`` is False). ``W``: the user disturbance (2 x N), zeros if None.
    """
    n = int(P[LAYOUT.index("sim.n_steps")])
    zeros = np.zeros((2, BLOCK))
    z = np.array(closed_loop_init()(P)).ravel()
    logs = []
    done = 0
    while done < n:
        b = min(BLOCK, n - done)
        w = zeros[:, :b] if W is None else W[:, done:done + b]
        out = _block_function(controller, build_key, b, log)(z, w, P)
        if log:
            zs, lg = out
            logs.append(np.array(lg))
        else:
            zs = out
        z = np.array(zs)[:, -1]
        done += b
    return z, (np.hstack(logs) if log else np.empty((len(LOG_NAMES), 0)))


def step_without_log(scheme: str, build_key: tuple = (41, "paper", 41)) -> ca.Function:
    """``cl_step(z, w_ext, P) -> z_next``: :func:`closed_loop_step` without its log output."""
    return _nolog(scheme, build_key)


@functools.lru_cache(maxsize=None)
def _nolog(scheme, build_key):
    step = closed_loop_step(scheme, build_key)
    z, w, P = ca.SX.sym("z", NZ), ca.SX.sym("w_ext", 2), ca.SX.sym("P", len(LAYOUT))
    z_next = ca.cse(step(z, w, P)[0])  # common subexpressions of the composed graph, once
    return ca.Function("cl_step", [z, w, P], [z_next], ["z", "w_ext", "P"], ["z_next"])


def metrics_of_state(z, P) -> dict:
    """The metrics (:func:`twinrotor.metrics.finalize`) of a final loop state z for parameters P.

    Per-axis metrics are None when the run diverged.
    """
    P = np.asarray(P, dtype=float)
    g = lambda n: float(P[LAYOUT.index(n)])
    m = finalize(np.asarray(z)[ACC_SLICE], (g("sim.ref_pitch"), g("sim.ref_yaw")),
                 (g("sim.theta0"), g("sim.psi0")), g("sim.dt"), int(g("sim.n_steps")))
    if m["diverged"]:
        m["pitch"] = m["yaw"] = None
    return m


def _external(config, disturbance, n):
    if config.disturbance.kind != "array":
        if disturbance is not None:
            raise TwinrotorInputError("a disturbance array was given but disturbance.kind is "
                                      f"{config.disturbance.kind!r}; set disturbance.kind=array")
        return None
    if disturbance is None:
        raise TwinrotorInputError("disturbance.kind=array needs a disturbance array")
    a = np.asarray(disturbance, dtype=float)
    if a.ndim == 1:
        a = np.vstack([a, a])
    elif a.ndim == 2 and a.shape[1] == 2:
        a = a.T
    else:
        raise TwinrotorInputError(f"disturbance array has shape {a.shape}: expected (N,) or (N, 2)")
    if a.shape[1] != n:
        raise TwinrotorInputError(f"disturbance array has {a.shape[1]} samples: expected "
                                  f"duration / dt = {n}")
    if not np.all(np.isfinite(a)):
        raise TwinrotorInputError("disturbance array contains non-finite values")
    return a
