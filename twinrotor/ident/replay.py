"""A log replayed against a model: the model's angles beside the measured ones, and the fit.

Open loop (default), the model is driven by the log's voltages: the configuration's plant
(``config.true_plant()``: ``--plant FILE``, ``plant.*``, ``perturb.*``) through the same RK4 step
the simulation takes, :func:`twinrotor.model.hardware.plant_step` (with the rotor lag and its dead
zone when ``actuator.model = lag``, the pitch stops when ``stops.model = on``, the Coulomb friction
when ``friction.model = coulomb``), one step per sample, mapped over the log with ``mapaccum``.
:func:`open_loop_angles` is the one open-loop run of a log in twinrotor: ``identify`` fits and
validates with it too (:mod:`twinrotor.ident.estimate`). The initial state is estimated from
the log (:func:`initial_state`): the angles of the first sample; the rates and, with the rotor
lag, the thrust voltages by Gauss-Newton least squares of the first :data:`RATE_SAMPLES` samples
against the model started there, from rest at the first command; at zero thrust when the log
starts on the lower stop (the rig's unpowered start).

An open-loop model integrates its error: the yaw angle has no restoring torque, so a small
error in a gain or damping becomes a drift that grows along the log, and an unstable operating
point grows faster. A long log then fits worse than the model is; :class:`Replay` says so in
``notes`` when the error of the last quarter is much larger than that of the first.

Closed loop (``closed_loop=True``), the log's references run through the controller and the
model (:func:`twinrotor.simulate` with ``ref.kind_* = file``): the log then needs r_theta, r_psi.

The fit per output is the NRMSE fit of MATLAB's ``compare``:
``100 (1 - ||y - y_hat|| / ||y - mean(y)||)`` (%; 100 is a perfect fit, 0 no better than the
mean, negative worse).
"""

from __future__ import annotations

import dataclasses
import math

import casadi as ca
import numpy as np

from twinrotor.errors import TwinrotorInputError
from twinrotor.ident.logs import ANGLE_TOL, Log

__all__ = ["Replay", "replay", "fit_percent", "initial_state", "open_loop_angles", "sample_map",
           "initial_thrust", "hardware_vector", "step_options", "delayed_inputs", "delay_kernel",
           "delay_taps", "model_inputs", "start_and_inputs", "io_delay_seconds",
           "io_delay_overrides",
           "IO_DELAY_KEY", "RATE_SAMPLES"]

#: Samples of the least-squares line that estimates the initial rates (the model takes out the
#: acceleration, so the window can be long enough to average the encoders' quantisation).
RATE_SAMPLES = 50
_OUTPUTS = (("theta", "pitch"), ("psi", "yaw"))
#: The loop's transport delay on the command path, in whole samples of ``sim.dt`` (the plant
#: holds u_{k-d}); a configuration key of the closed loop where this version has it.
IO_DELAY_KEY = "sim.io_delay"


@dataclasses.dataclass
class Replay:
    """A log replayed against a model (module docstring).

    Attributes
    ----------
    log : Log
    y_hat : ndarray (N, 2)
        The model's angles (rad) at the log's samples.
    fit : dict
        ``{"theta": %, "psi": %}``, NaN where the model diverged.
    mode : str
        ``"open-loop"`` or ``"closed-loop"``.
    controller : str or None
    x0 : ndarray (4,) or (6,)
        The initial state (open loop: estimated from the log, with a rotor lag the thrust
        voltages appended; closed loop: the configuration's).
    notes : list of str
    """

    log: Log
    y_hat: np.ndarray
    fit: dict
    mode: str
    controller: str | None = None
    x0: np.ndarray | None = None
    notes: list = dataclasses.field(default_factory=list)

    @property
    def diverged(self) -> bool:
        return not bool(np.all(np.isfinite(self.y_hat)))

    def to_dict(self) -> dict:
        """The replay as a JSON-ready record (fit in %, angles in rad)."""
        e = self.log.y - self.y_hat
        return {"log": self.log.name, "digest": self.log.digest, "mode": self.mode,
                "controller": self.controller, "samples": self.log.n, "dt_s": self.log.dt,
                "fit_percent": {k: _num(v) for k, v in self.fit.items()},
                "error_rms_rad": {k: _num(math.sqrt(float(np.mean(e[:, j] ** 2))))
                                  for j, (k, _) in enumerate(_OUTPUTS)},
                "x0": None if self.x0 is None else [float(v) for v in self.x0],
                "diverged": self.diverged, "notes": list(self.notes),
                "log_flags": list(self.log.flags)}

    def plot(self, path):
        """Measured against simulated angles, one panel per axis (deg), with the fit; PNG at
        ``path``; returns the path."""
        from twinrotor.viz.plots import plt, save_figure

        t = self.log.t
        fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
        for j, ((k, label), ax) in enumerate(zip(_OUTPUTS, axes)):
            ax.plot(t, np.degrees(self.log.y[:, j]), lw=1.2, color="k", label="measured (log)")
            ax.plot(t, np.degrees(self.y_hat[:, j]), lw=1.0, color="C1", ls="--",
                    label=f"model, {self.mode}")
            ax.set_ylabel(f"{label} {k} (deg)")
            ax.set_title(f"{label}: fit {self.fit[k]:.2f} %", fontsize=10)
            ax.legend(fontsize=8, loc="best")
            ax.grid(alpha=0.3)
        axes[-1].set_xlabel("time (s)")
        fig.suptitle(f"replay of {self.log.name}", fontsize=11)
        return save_figure(fig, path)


def fit_percent(y, y_hat) -> float:
    """NRMSE fit (%) of ``y_hat`` to ``y`` (module docstring); NaN if y_hat is not finite,
    -inf if y is constant and y_hat differs from it."""
    y, y_hat = np.asarray(y, float), np.asarray(y_hat, float)
    if not np.all(np.isfinite(y_hat)):
        return float("nan")
    num = float(np.linalg.norm(y - y_hat))
    den = float(np.linalg.norm(y - np.mean(y)))
    if den == 0.0:
        return 100.0 if num == 0.0 else float("-inf")
    return 100.0 * (1.0 - num / den)


def initial_state(log: Log, config=None, samples: int = RATE_SAMPLES, delay=None,
                  start: int = 0) -> np.ndarray:
    """x0 = [theta, psi, theta_dot, psi_dot] of a log (rad, rad/s) and, with a rotor lag, the two
    thrust voltages (V): the first sample's angles; the rest by least squares of the first
    ``samples`` samples' angles.

    With ``config`` the model of ``config`` runs from the first sample (:func:`open_loop_angles`)
    and the rates (and, with ``actuator.model = lag``, the thrust voltages) are those that fit the
    first samples best: Gauss-Newton from rest at the thrust of :func:`initial_thrust` (the
    model's own acceleration taken out: a log that starts accelerating, at a voltage limit, gives
    its initial rate, not half the first samples' mean rate; a log that starts at hover, its trim
    thrust, not the first command). A log that starts on the lower stop of a rig with stops and
    rotor lag starts there at rest, unpowered (the rig's start): rates and thrust zero. Without
    ``config``, the rates are the slopes of least-squares lines through the first samples.

    ``start``: the state at that sample instead of the first (a held-out part of a log: the
    inputs before it feed the delay); ``delay``: the inputs' delays (s, :func:`delayed_inputs`;
    default the configuration's, :func:`io_delay_seconds`).
    """
    m = max(2, min(samples, log.n - start))
    tt = log.t[start:start + m] - log.t[start]
    ys = log.y[start:start + m]
    x_rest = np.array([ys[0, 0], ys[0, 1], 0.0, 0.0])
    if config is None:
        A = np.column_stack([np.ones(m), tt])
        coef, *_ = np.linalg.lstsq(A, ys, rcond=None)
        return np.concatenate([x_rest[:2], coef[1]])
    lag = config.value("actuator.model") == "lag"
    u = model_inputs(log, config, delay)
    xv = np.concatenate([x_rest, initial_thrust(log, config, start, u)])
    if start == 0 and _starts_unpowered(log, config):  # at rest on the stop, the rotors off
        return xv
    free = [2, 3] + ([4, 5] if lag else [])
    jac = _head_jacobian(u[start:start + m], log.dt, config, m)
    with np.errstate(all="ignore"):
        for _ in range(4):  # Gauss-Newton: the angles are nearly linear in rates and thrust
            yhat, J = jac(xv)
            res = (ys - np.asarray(yhat).T).ravel()
            if not np.all(np.isfinite(res)):
                return initial_state(log.slice(start), None, samples)
            J = np.asarray(J)[:, free]
            step, *_ = np.linalg.lstsq(J, res, rcond=1e-10)
            xv[free] += step
            if np.max(np.abs(step)) < 1e-13:
                break
    return xv if lag else xv[:4]


def open_loop_angles(log: Log, config, x0=None, p=None, delay=None, start: int = 0) -> np.ndarray:
    """The model's angles (rad) driven by the log's voltages from ``x0`` (default
    :func:`initial_state`) at sample ``start``: (N - start) x 2; ``p`` the parameter vector
    (default ``config.true_plant()``).

    ``x0`` = [theta, psi, theta_dot, psi_dot], the thrust voltages then from
    :func:`initial_thrust`, or with the two thrust voltages appended (6 values; an estimated
    state, as ``identify``'s shooting nodes). The plant holds the voltages of ``delay`` seconds
    earlier (per input, :func:`delayed_inputs`; default the configuration's
    :func:`io_delay_seconds`); before the log's start, the thrust voltages of a 6-value ``x0``
    with the lag (the loop holds the trim before a trimmed start), zero on the stop unpowered,
    else the first voltage."""
    plant = config.true_plant()
    if x0 is None:
        x0 = initial_state(log, config, delay=delay, start=start)
    x0 = np.asarray(x0, float).ravel()
    xv0, u = start_and_inputs(log, config, x0, delay, start)
    p = plant.vector() if p is None else np.asarray(p, float)
    lag, stops, coulomb = step_options(config)
    n = log.n - start
    if n < 2:
        return x0[None, :2].copy()
    F = sample_map(lag, stops, n - 1, coulomb)
    X = F(xv0, u[start:-1].T, p, hardware_vector(config), log.dt)
    X = np.asarray(X)
    ang = np.vstack([x0[:2], X[0:2].T])
    return ang


def start_and_inputs(log: Log, config, x0, delay=None, start: int = 0):
    """``(xv0, u)``: the model's state and thrust voltages at sample ``start`` (``x0``, the
    thrust voltages appended from :func:`initial_thrust` when it has 4 values) and the voltages
    its plant holds at every sample (:func:`model_inputs`; before the log, what its rotors give
    at the start with the lag -- the lag's steady state, as the loop holds the trim before a
    trimmed start)."""
    x0 = np.asarray(x0, float).ravel()
    lag = config.value("actuator.model") == "lag"
    u = model_inputs(log, config, delay, x0[4:6] if lag and x0.size == 6 and start == 0 else None)
    xv0 = x0 if x0.size == 6 else np.concatenate([x0, initial_thrust(log, config, start, u)])
    return xv0, u


def delay_kernel(x):
    """The weight of a tap ``x`` samples away in the delayed input (Keys' cubic convolution
    kernel, a = -1/2: Catmull-Rom): 1 at x = 0, 0 at the other whole samples, zero beyond 2
    samples, continuously differentiable. CasADi expressions or numbers."""
    ax = ca.fabs(x)
    return ca.if_else(ax < 1, (1.5 * ax - 2.5) * ax * ax + 1,
                      ca.if_else(ax < 2, ((-0.5 * ax + 2.5) * ax - 4) * ax + 2, 0))


def delay_taps(s_min: float, s_max: float) -> tuple:
    """``(first, last)`` tap (samples) the delayed input reads for delays of ``s_min`` to
    ``s_max`` samples."""
    return int(math.floor(s_min)) - 1, int(math.ceil(s_max)) + 1


def delayed_inputs(u, delay, dt: float, before=None) -> np.ndarray:
    """The voltages the plant holds (N x 2, V) when the log's ``u`` (N x 2) reach it ``delay``
    seconds late (per input; sub-sample by interpolation of the held samples,
    u_eff[k] = sum_j K(s - j) u[k - j], s = delay / dt, K :func:`delay_kernel`: a whole number of
    samples is an exact shift, u[k - s], as the loop's ``sim.io_delay``); before the log's start
    ``before`` (the voltages held then; default the first), after its end the last."""
    u = np.asarray(u, float)
    delay = np.broadcast_to(np.asarray(delay, float), (u.shape[1],))
    if not np.any(delay):
        return u
    n = u.shape[0]
    pad = int(math.ceil(max(np.max(delay) / dt, 0.0))) + 2
    first = u[0] if before is None else np.asarray(before, float)
    ext = np.vstack([np.tile(first, (pad, 1)), u])  # ext[k + pad] = u[k]; the held before
    out = np.empty_like(u)
    k = np.arange(n) + pad
    for i, d in enumerate(delay):
        s = d / dt
        if abs(s - round(s)) < 1e-9:  # a whole number of samples: the shift itself
            out[:, i] = ext[np.clip(k - int(round(s)), 0, n + pad - 1), i]
            continue
        lo, hi = delay_taps(s, s)
        js = np.arange(lo, hi + 1)
        w = [float(delay_kernel(ca.DM(float(s - j)))) for j in js]
        out[:, i] = sum(wj * ext[np.clip(k - j, 0, n + pad - 1), i] for wj, j in zip(w, js) if wj)
    return out


def io_delay_seconds(config) -> float:
    """The configuration's delay on the command path (s): ``sim.io_delay`` samples of
    ``sim.dt``."""
    return float(config.value(IO_DELAY_KEY)) * float(config.value("sim.dt"))


def io_delay_overrides(delay, config, se=None) -> tuple:
    """``(overrides, note)``: the configuration values that make the loop simulate the delays
    ``delay`` (s, per input) -- ``sim.io_delay``, one whole number of samples of ``sim.dt`` for
    both inputs, their mean (weighted by 1 / se^2 where the standard errors ``se`` are given)
    rounded -- and a line saying what was rounded ("" when the delays are simulated within a
    quarter sample of each estimate)."""
    delay = np.asarray(delay, float).ravel()
    dt = float(config.value("sim.dt"))
    samples = np.maximum(delay, 0.0) / dt
    w = np.ones_like(samples)
    if se is not None and np.all(np.asarray(se, float) > 0):
        w = 1.0 / np.asarray(se, float) ** 2
    whole = int(round(float(np.sum(w * samples) / np.sum(w))))
    text = ", ".join(f"{1e3 * d:.3g} ms" for d in delay)
    note = ""
    if np.any(np.abs(samples - whole) > 0.25):
        note = (f"{IO_DELAY_KEY} = {whole} samples of {dt:g} s simulates the estimated delays "
                f"({text}) rounded to one whole number of samples for both inputs")
    return {IO_DELAY_KEY: whole}, note


def initial_thrust(log: Log, config, start: int = 0, u=None) -> np.ndarray:
    """The rotors' thrust voltages (V) at sample ``start``: zero when the log starts on the lower
    stop with stops on (the rig starts there unpowered), else the command the plant holds there
    (``u``, the delayed inputs; default the log's; as if held there before the log). Without a
    rotor lag they are that command."""
    if start == 0 and _starts_unpowered(log, config):
        return np.zeros(2)
    u = log.u if u is None else u
    return np.asarray(u[start], float)


def hardware_vector(config) -> list:
    """``hw`` of :func:`~twinrotor.model.hardware.plant_step` (:data:`~twinrotor.model.hardware.
    HW_KEYS`): rotor time constants, dead zones, the stops' restitution, Coulomb friction."""
    from twinrotor.model.hardware import HW_KEYS

    return [config.value(k) for k in HW_KEYS]


def sample_map(lag: bool, stops: bool, n: int, coulomb: bool = False) -> ca.Function:
    """``replay(xv0, U, p, hw, h) -> XV``: n steps of :func:`~twinrotor.model.hardware.plant_step`
    (state and thrust voltages, 6) with the voltages ``U`` (2 x n), no disturbance."""
    from twinrotor.model.hardware import plant_step

    step = plant_step(lag, stops, coulomb)
    xv, u = ca.SX.sym("xv", 6), ca.SX.sym("u", 2)
    p, hw, h = ca.SX.sym("p", step.size1_in(4)), ca.SX.sym("hw", step.size1_in(5)), ca.SX.sym("h")
    x_next, v_next, _ = step(xv[:4], xv[4:], u, ca.DM.zeros(2), p, hw, h)
    f = ca.Function("replay_step", [xv, u, p, hw, h], [ca.vertcat(x_next, v_next)])
    return f.mapaccum("replay", n, [0], [0])


def replay(log, controller=None, config=None, *, closed_loop: bool = False, columns=None,
           rows=None) -> Replay:
    """Replay a log against the model of ``config`` (module docstring).

    Parameters
    ----------
    log : Log or path
        The log (:class:`~twinrotor.ident.logs.Log`), or a file read by
        :func:`twinrotor.ident.logs.read_logs` with ``columns`` and ``rows``.
    controller : str or Scheme, optional
        The closed loop's controller (with ``closed_loop``; default PID).
    config : Config, optional
        The model (default the defaults; ``Estimate.to_config()`` for an identified one).
    closed_loop : bool
        Run the log's references through ``controller`` and the model instead of its voltages.
    columns, rows : optional
        How to read a path (``--columns``, ``--rows``).

    Returns
    -------
    Replay
        The model's angles beside the measured ones, the fit per output, notes.

    Examples
    --------
    >>> import twinrotor as tr
    >>> cfg = tr.Config().with_overrides({"sim.duration": 1.0})
    >>> log = tr.Log.from_result(tr.simulate("pid", cfg))
    >>> rp = tr.replay(log, config=cfg)
    >>> rp.fit["theta"] > 99.0
    True
    """
    from twinrotor.params import Config

    config = config or Config()
    if not hasattr(log, "u"):
        from twinrotor.ident.logs import read_log

        log = read_log(log, columns=columns, rows=rows, plant=config.true_plant())
    plant = config.true_plant()
    notes = []
    if closed_loop:
        y_hat, x0, name = _closed_loop(log, config, controller or "pid")
    else:
        if controller is not None:
            raise TwinrotorInputError("--controller is for a closed-loop replay (--closed-loop); "
                                      "the open-loop replay runs the log's voltages")
        x0 = initial_state(log, config)
        with np.errstate(all="ignore"):
            y_hat = open_loop_angles(log, config, x0)
        name = None
        if config.value("stops.model") != "on" and np.any(np.abs(y_hat[:, 0]) > plant.theta_max + ANGLE_TOL):
            i = int(np.argmax(np.abs(y_hat[:, 0]) > plant.theta_max + ANGLE_TOL))
            notes.append(f"the model's pitch leaves +/- plant.theta_max at t = {log.t[i]:.4g} s "
                         "(stops.model = off: the model has no stops; --rig quanser has them)")
    fit = {k: fit_percent(log.y[:, j], y_hat[:, j]) for j, (k, _) in enumerate(_OUTPUTS)}
    bad = ~np.all(np.isfinite(y_hat), axis=1)
    if bad.any():
        notes.append(f"the model diverged at t = {log.t[int(np.argmax(bad))]:.6g} s: no fit")
    elif not closed_loop and log.n >= 8:
        q = log.n // 4
        for j, (k, label) in enumerate(_OUTPUTS):
            e = log.y[:, j] - y_hat[:, j]
            first, last = _rms(e[:q]), _rms(e[-q:])
            if last > 3 * first and last > 1e-3:
                notes.append(
                    f"{label}: the error grows along the log (RMS {math.degrees(first):.3g} deg in "
                    f"the first quarter, {math.degrees(last):.3g} deg in the last): an open-loop "
                    "model integrates its error (drift); a closed-loop replay (--closed-loop) or "
                    "a shorter log separates drift from misfit")
    return Replay(log, y_hat, fit, "closed-loop" if closed_loop else "open-loop", name, x0, notes)


# ------------------------------------------------------------------------------------------------
def _closed_loop(log, config, controller):
    from twinrotor.closed_loop import simulate
    from twinrotor.controllers.user import resolve_scheme

    if log.r is None:
        raise TwinrotorInputError(f"log {log.name}: a closed-loop replay needs the references: "
                                  "columns r_theta, r_psi (or ref_theta, ref_psi as simulate "
                                  "--out writes them)")
    scheme = resolve_scheme(controller)
    over = {"ref.kind_pitch": "file", "ref.kind_yaw": "file", "sim.dt": log.dt,
            "sim.duration": log.duration, "disturbance.kind": "none",
            "sim.psi0": float(log.y[0, 1])}
    if config.value("sim.start") != "on-stop":  # a few encoder counts beyond a stop: on it
        th = config.true_plant().theta_max
        over["sim.theta0"] = float(np.clip(log.y[0, 0], -th, th))
    cfg = config.with_overrides(over)
    res = simulate(scheme, cfg, reference=log.r)
    if res.t.size != log.n:  # pragma: no cover - duration = n dt by construction
        raise TwinrotorInputError(f"log {log.name}: the simulation has {res.t.size} samples, "
                                  f"the log {log.n}")
    y_hat = np.column_stack([res["theta_meas"], res["psi_meas"]])
    x0 = np.array([res["theta"][0], res["psi"][0], res["theta_dot"][0], res["psi_dot"][0]])
    return y_hat, x0, scheme.name




def step_options(config):
    """The build options of the model's step: (lag, stops, coulomb)."""
    return (config.value("actuator.model") == "lag", config.value("stops.model") == "on",
            config.value("friction.model") == "coulomb")


def _starts_unpowered(log, config):
    """The log starts on the lower stop of a rig with stops and rotor lag (thrust zero)."""
    return (config.value("actuator.model") == "lag" and config.value("stops.model") == "on"
            and log.y[0, 0] <= -config.true_plant().theta_max + ANGLE_TOL)


def _head_jacobian(u, dt, config, m):
    """``xv -> (angles (2 x m), d vec(angles^T) / d xv)``: the model from the first sample over the
    first m samples of the inputs ``u`` (rows theta, psi sample by sample)."""
    lag, stops, coulomb = step_options(config)
    F = sample_map(lag, stops, m - 1, coulomb)
    xv = ca.MX.sym("xv", 6)
    X = F(xv, u[:m - 1].T, config.true_plant().vector(), hardware_vector(config), dt)
    ang = ca.horzcat(xv[:2], X[0:2, :])
    f = ca.Function("head", [xv], [ang, ca.jacobian(ca.vec(ang), xv)])
    return lambda x: [np.asarray(a) for a in f(x)]


def model_inputs(log, config, delay=None, before=None):
    """The voltages the model's plant holds: the log's, ``delay`` seconds late (default the
    configuration's delay on the command path); before the log ``before``, else zero when it
    starts unpowered on the stop (as the loop's commands on their way start), else its first
    voltage."""
    if delay is None:
        delay = io_delay_seconds(config)
    if before is None and _starts_unpowered(log, config):
        before = np.zeros(2)
    return delayed_inputs(log.u, delay, log.dt, before)


def _rms(e):
    return math.sqrt(float(np.mean(np.square(e)))) if e.size else 0.0


def _num(v):
    v = float(v)
    return v if math.isfinite(v) else None
