"""``lqr-i``: Quanser's lab design for the 2-DOF helicopter, gravity feed-forward + LQR + I, designed
on the plant in use and fed by a Kalman filter with a disturbance estimate (LQG).

The structure is Quanser's (HELI2D lab files ``d_heli_2d_lqr_i.m``,
``setup_heli_2d_configuration.m``): the gravity feed-forward u_ff = ``lqr.k_ff`` m g l_cm
cos(theta) / K_pp on pitch, an LQR on the state and on the integrals of the angle errors
z_{k+1} = z_k + (y_k - r) dt, and a 5 V limit on each integral term (``lqr.int_limit``). What the
rig needs besides:

- **the design model** is the configuration's plant (:mod:`twinrotor.controllers.design`):
  ``ca.jacobian`` of the simulation's own plant step at ``sim.dt`` at the hover trim at
  ``lqr.theta_design``, with the rotors' thrust lag (``actuator.tau_*``, when
  ``actuator.model = lag``: ``--rig quanser``, an identified configuration) and the I/O delay
  (``sim.io_delay`` samples: the last commands as states), the feed-forward's Jacobian inside;
  the gain is the discrete LQR of that model augmented with the integrals (scipy's DARE), the
  weights times dt (the continuous design's cost sampled), no weight on the thrust and the
  past commands, and an optional weight ``lqr.r_rate_*`` on the command's rate
  (u_k - u_{k-1}) / dt;
- **the state** is the Kalman filter's (``lqr.observer = kalman``,
  :mod:`twinrotor.controllers.kalman`): the angles, rates, thrust voltages and the input
  disturbance torques d from the encoders' angles. The disturbance estimate sets the steady
  state the LQR regulates to, the voltages u_s = -K^-1 (tau_g(r) + d) that hold the reference
  against it in the nominal plant (offset-free at once, not only through the slow integrals).
  ``lqr.observer = loop`` feeds the LQR the loop estimator's rates, the thrust of the lag model
  and no disturbance estimate (the idealised lab design);
- **anti-windup by back-calculation** (``lqr.anti_windup``): where the command u exceeds the
  nominal voltage limits, the integrals are driven back by
  z_{k+1} = z_k + dt (y_k - r) - (dt / T_t) K_z^-1 (sat(u) - u), T_t = ``lqr.aw_time``, so the
  integral term follows the command the amplifier delivers; the 5 V limit of the integral term
  holds besides (the state set back to the limited term where it binds). T_t = 5 s lies between
  the rig design's T_d = K_rate / K_angle (about 0.17 s) and T_i = K_angle / K_z (6-9 s),
  toward T_i: the integrals absorb only a small share of a saturation caused by the angle and
  rate terms (Astrom and Hagglund's sqrt(T_i T_d), about 1.1 s there, left the 150 deg yaw step
  of the tests undershooting for seconds);
- **gain scheduling over pitch** (``lqr.schedule = on``): designs at the trims of
  :data:`SCHEDULE_DEG`, each gain entry interpolated linearly on the measured pitch (held at the
  grid's ends); the filter and the steady state stay those of the design pitch (the filter's
  gravity is the derived model's at every pitch, d absorbs the rest).

The law at sample k, from the filter's x_k|k = [x, d]::

    u = [u_ff(theta_meas), 0] + (u_s - [u_ff(r_theta), 0]) - K_x (x - x_s) - K_c (c - u_s) - K_z z

with x_s = [r, 0, 0, u_s] and c the past commands (:data:`~twinrotor.controllers.kalman.CHAIN`).

The weights are Quanser's by default: Q = diag(200, 200, 100, 100) on [theta, psi, theta_dot,
psi_dot], 50 on the integrals, R = I, a slow loop that rejects little of the paper's
disturbances (with ``lqr.observer = loop``: about 3.4 / 7.8 deg error RMS under the sine, never
settling; the filter's disturbance estimate makes it settle). ``--rig quanser``
(:mod:`twinrotor.rig`) sets the rig's, heavier on the angles and lighter on the voltages
(Q = diag(6500, 16000, 300, 250), 200 on the integrals, R = diag(0.75, 1.8)), with the filter's
process noise ``lqr.kf_dist_*`` = 0.3, 0.8 N m/s^0.5 and ``lqr.kf_torque_*`` = 0.004,
0.005 N m s^0.5 (the defaults): chosen under the pulse disturbance for the smallest
disturbance-induced error with at most 5 % of the samples saturated
(``python scripts/rig_disturbance.py``: the yaw's 15 V limit, of which the pulse alone needs
about 12.5 V, is what bounds it). ``twinrotor margins --controller lqr-i`` reports the gain, the
design model's states and the filter; with the schedule, the margins at each grid trim.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import casadi as ca
import numpy as np

from twinrotor.components import Param, Signal, axis_params, axis_signals, axis_states, register
from twinrotor.controllers.base import Scheme
from twinrotor.controllers.design import (
    MAX_PAST, PLANT_STATES, config_model, dlqr, embed, io_delay, kalman_design, matrix_derived,
    per_config, read_matrix,
)
from twinrotor.controllers.kalman import CHAIN, ModelObserver, target
from twinrotor.controllers.pid import feedforward
from twinrotor.errors import TwinrotorInputError

__all__ = ["LQRIntegral", "LQR_PARAMS", "lqr_design", "lqr_filter", "LQRDesign", "SCHEDULE_DEG",
           "GAIN_STATES"]

_INTEGRAL = "the anti-windup inverts the integral gain: weight both integrals (q_int > 0)"
#: The trims of the gain schedule (deg of pitch).
SCHEDULE_DEG = (-40.0, -20.0, 0.0, 20.0, 40.0)
#: The columns of the gain in its fixed layout: the plant states, the past commands, the integrals.
GAIN_STATES = PLANT_STATES + CHAIN + ("q_theta", "q_psi")
_NK = len(GAIN_STATES)
_NG = len(SCHEDULE_DEG)

LQR_PARAMS = (
    Param("lqr.q_theta", 200.0, "1/rad^2", "LQR state weight, pitch angle (Quanser)",
          lo=0.0, hi=1e6, tunable=True),
    Param("lqr.q_psi", 200.0, "1/rad^2", "LQR state weight, yaw angle (Quanser)",
          lo=0.0, hi=1e6, tunable=True),
    Param("lqr.q_theta_dot", 100.0, "s^2/rad^2", "LQR state weight, pitch rate (Quanser)",
          lo=0.0, hi=1e6, tunable=True),
    Param("lqr.q_psi_dot", 100.0, "s^2/rad^2", "LQR state weight, yaw rate (Quanser)",
          lo=0.0, hi=1e6, tunable=True),
    Param("lqr.q_int_theta", 50.0, "1/(rad^2 s^2)", "LQR weight of the pitch error integral "
          "(Quanser)", lo=1e-6, hi=1e6, why=_INTEGRAL, tunable=True),
    Param("lqr.q_int_psi", 50.0, "1/(rad^2 s^2)", "LQR weight of the yaw error integral "
          "(Quanser)", lo=1e-6, hi=1e6, why=_INTEGRAL, tunable=True),
    Param("lqr.r_pitch", 1.0, "1/V^2", "LQR input weight, pitch voltage (Quanser)",
          lo=1e-6, hi=1e6, tunable=True),
    Param("lqr.r_yaw", 1.0, "1/V^2", "LQR input weight, yaw voltage (Quanser)",
          lo=1e-6, hi=1e6, tunable=True),
    *axis_params("lqr.r_rate", 0.0, "s^2/V^2", "LQR weight of the command's rate (a roll-off "
                 "against the encoders' quantisation)", lo=0.0, hi=1e6, digest_optional=True),
    Param("lqr.int_limit", 5.0, "V", "limit of each integral term (Quanser)", lo=0.0,
          lo_open=True, hi=1e12),
    Param("lqr.anti_windup", "back-calculation", "-", "the integrals while the command "
          "saturates: back-calculation (driven back by the excess, time constant lqr.aw_time) "
          "or off (the integral-term limit alone)", choices=("back-calculation", "off"),
          digest_optional=True),
    Param("lqr.aw_time", 5.0, "s", "tracking time constant T_t of the back-calculation",
          lo=1e-6, hi=1e6, digest_optional=True),
    Param("lqr.schedule", "off", "-", "gain scheduling over the measured pitch: off (one design "
          "at lqr.theta_design) or on (designs at -40, -20, 0, 20, 40 deg, interpolated)",
          choices=("off", "on"), build=True, digest_optional=True),
    Param("lqr.theta_design", 0.0, "rad", "pitch of the trim the gain (without the schedule) "
          "and the filter are designed at", lo=-1.5, hi=1.5),
    Param("lqr.k_ff", 1.0, "-", "gravity feed-forward gain (1: Quanser's feed-forward)", lo=0.0,
          hi=10.0),
)


@dataclasses.dataclass(frozen=True, eq=False)
class LQRDesign:
    """One LQR design (:func:`lqr_design`).

    Attributes
    ----------
    K : ndarray (2, 18)
        The gain on :data:`GAIN_STATES` (V per state unit; zero on states the model lacks).
    K_model : ndarray
        The gain on the model's own augmented state ``names``.
    names : tuple of str
        The augmented model's states.
    model : DesignModel
    Q, R : ndarray
        The weights of the DARE (the configured ones times dt).
    """

    K: np.ndarray
    K_model: np.ndarray
    names: tuple
    model: object
    Q: np.ndarray
    R: np.ndarray


def _weights(config):
    v = config.value
    q = tuple(float(v(f"lqr.q_{n}")) for n in ("theta", "psi", "theta_dot", "psi_dot",
                                                 "int_theta", "int_psi"))
    return q, (float(v("lqr.r_pitch")), float(v("lqr.r_yaw")))


@per_config
def lqr_design(config, theta: float | None = None) -> LQRDesign:
    """The LQR design of ``config`` at the trim at ``theta`` (default ``lqr.theta_design``)."""
    v = config.value
    theta = float(v("lqr.theta_design")) if theta is None else float(theta)
    model = config_model(config, theta, k_ff=float(v("lqr.k_ff")))
    q, r = _weights(config)
    s = (float(v("lqr.r_rate_pitch")), float(v("lqr.r_rate_yaw")))
    try:
        return _design(model, q, r, s)
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:  # no stabilising solution
        weights = ", ".join(f"{k} = {x:g}" for k, x in zip(
            ("lqr.q_theta", "lqr.q_psi", "lqr.q_theta_dot", "lqr.q_psi_dot", "lqr.q_int_theta",
             "lqr.q_int_psi", "lqr.r_pitch", "lqr.r_yaw"), q + r))
        raise TwinrotorInputError(f"the LQR design fails for {weights} at pitch {theta:g} rad "
                                  f"({type(exc).__name__}: "
                                  f"{' '.join(str(exc).split())[:120]}): weight the angles and "
                                  "their integrals (q > 0)") from None


@functools.lru_cache(maxsize=64)
def _design(model, q, r, s):
    Aa, Ba, names = model.augmented(integrals=True, min_past=1)
    w = {"theta": q[0], "psi": q[1], "theta_dot": q[2], "psi_dot": q[3], "q_theta": q[4],
         "q_psi": q[5]}
    dt = model.Ts
    Q = np.diag([w.get(n, 0.0) for n in names]) * dt
    R = np.diag(r) * dt
    # the command's rate (u_k - u_{k-1}) / dt weighted by s: u_k - c_1 = [F, 0.., -I, 0..] x + du
    E = np.zeros((2, len(names)))
    E[:, :model.n] = model.F
    E[:, model.n:model.n + 2] = -np.eye(2)
    S = np.diag(s) / dt
    K, _ = dlqr(Aa, Ba, Q + E.T @ S @ E, R + S, E.T @ S)
    return LQRDesign(K=embed(K, names, GAIN_STATES), K_model=K, names=names, model=model, Q=Q,
                     R=R)


@per_config
def lqr_filter(config):
    """``(model, Kf)``: the design model the Kalman filter runs on and its steady-state gain
    (:func:`~twinrotor.controllers.design.kalman_design`)."""
    model = config_model(config, float(config.value("lqr.theta_design")),
                         k_ff=float(config.value("lqr.k_ff")))
    return model, kalman_design(config, model, "lqr")[0]


def _gain(config):
    return lqr_design(config).K


def _kz_inverse(config):
    K = lqr_design(config).K
    try:
        return np.linalg.inv(K[:, _NK - 2:])
    except np.linalg.LinAlgError:
        raise TwinrotorInputError(f"the LQR's integral gain is singular for lqr.q_int_theta = "
                                  f"{config.value('lqr.q_int_theta'):g}, lqr.q_int_psi = "
                                  f"{config.value('lqr.q_int_psi'):g}: {_INTEGRAL}") from None


def _grid_gain(g, config):
    return lqr_design(config, math.radians(SCHEDULE_DEG[g])).K


_OBSERVER = ModelObserver("lqr", lqr_filter, dist=(0.3, 0.8), torque=(0.004, 0.005))
_DERIVED = (matrix_derived("lqr", "K", (2, _NK), _gain, "LQR gain")
            + matrix_derived("lqr", "Kzinv", (2, 2), _kz_inverse, "inverse of the integral gain")
            + tuple(d for g in range(_NG)
                    for d in matrix_derived("lqr", f"K{g}", (2, _NK),
                                            functools.partial(_grid_gain, g),
                                            f"LQR gain at {SCHEDULE_DEG[g]:g} deg"))
            + _OBSERVER.derived)


class LQRIntegral(Scheme):
    """Gravity feed-forward + LQR + I on the Kalman filter's state (module docstring)."""

    name = "lqr-i"
    description = ("Quanser's lab design: gravity feed-forward + LQR on the state + error "
                   "integrals, on the Kalman filter's state and disturbance estimate")
    params = LQR_PARAMS + _OBSERVER.params
    derived = _DERIVED
    state = axis_states("z", "rad s", "integral of the angle error y - r") + _OBSERVER.state
    internals = (Signal("u_ff", "V", "gravity feed-forward voltage"),
                 *axis_signals("u_int", "V", "integral term (after its limit)"),
                 *axis_signals("d_hat", "N m", "Kalman filter's disturbance torque estimate"))

    def validate(self, config) -> None:
        d = io_delay(config)
        if d > MAX_PAST:
            raise TwinrotorInputError(f"sim.io_delay = {d}: lqr-i's design holds at most "
                                      f"{MAX_PAST} past commands (samples)")
        lqr_design(config)
        lqr_filter(config)

    def init(self, ctx):
        _OBSERVER.init(ctx)

    def step(self, ctx):
        y, r, dt, p = ctx.y, ctx.r, ctx.dt, ctx.param
        post = _OBSERVER.correct(ctx)
        x_hat, d_hat = post[0:6], post[6:8]
        ctx.log("d_hat", d_hat)
        u_s, x_s = target(ctx, r, d_hat)
        # the gain's columns the build's model has: the thrust voltages only with the rotor lag,
        # the past commands up to the I/O delay (c1 at least: the command-rate weight's)
        delay = int(ctx.build("sim.io_delay"))
        cols = _columns(ctx.build("actuator.model") == "lag", delay)
        if ctx.build("lqr.schedule") == "on":
            K = _scheduled(ctx, y[0], cols)
        else:
            K = read_matrix(ctx, "lqr", "K", (2, _NK), cols=cols)
        Kz = K[:, _NK - 2:]
        z = ctx.state("z")
        c = _OBSERVER.chain(ctx)
        dev = ca.vertcat(x_hat - x_s, c - ca.repmat(u_s, MAX_PAST, 1))
        u_ff = feedforward()(y[0], p("lqr.k_ff"), ctx.nom.ff_gain)
        u_ff_r = feedforward()(r[0], p("lqr.k_ff"), ctx.nom.ff_gain)
        ctx.log("u_ff", u_ff)
        lim = p("lqr.int_limit")
        u_int = ca.fmin(ca.fmax(-ca.mtimes(Kz, z), -lim), lim)
        ctx.log("u_int", u_int)
        u = (ca.vertcat(u_ff - u_ff_r, 0) + u_s - ca.mtimes(K[:, :_NK - 2], dev) + u_int)
        u_max = ca.vertcat(ctx.nom.field("u_p_max"), ctx.nom.field("u_y_max"))
        u_app = ca.fmin(ca.fmax(u, -u_max), u_max)
        # back-calculation: the integral term driven toward the command the amplifier delivers
        Kzinv = _inverse(Kz) if ctx.build("lqr.schedule") == "on" else \
            read_matrix(ctx, "lqr", "Kzinv", (2, 2))
        aw = ca.if_else(p("lqr.anti_windup") < 0.5, dt / p("lqr.aw_time"), 0.0)
        z_next = z + (y[0:2] - r) * dt - aw * ca.mtimes(Kzinv, u_app - u)
        # the integral-term limit: the state set back to the one that gives the limited term
        u_next = -ca.mtimes(Kz, z_next)
        over = ca.logic_or(ca.fabs(u_next[0]) > lim, ca.fabs(u_next[1]) > lim)
        ctx.update("z", ca.if_else(over, -ca.mtimes(Kzinv, ca.fmin(ca.fmax(u_next, -lim), lim)),
                                   z_next))
        nxt, chain = _OBSERVER.predict(ctx, post, u_app, delay)
        _OBSERVER.update(ctx, nxt, chain)
        return u

    def schedule_trims(self, config) -> tuple:
        """The trims of the gain schedule (rad) with ``lqr.schedule = on``; none without."""
        if config.value("lqr.schedule") != "on":
            return ()
        return tuple(math.radians(t) for t in SCHEDULE_DEG)

    def design(self, config) -> dict:
        """The gain, the design model's states, the filter and the weights (``twinrotor
        margins`` reports them)."""
        v = config.value
        d = lqr_design(config)
        model, Kf = lqr_filter(config)
        out = {"lqr_gain": d.K_model.tolist(), "lqr_state": list(d.names),
               "design_model": d.model.describe(),
               "weights": {"Q": [v(f"lqr.q_{n}") for n in ("theta", "psi", "theta_dot",
                                                            "psi_dot", "int_theta", "int_psi")],
                           "R": [v("lqr.r_pitch"), v("lqr.r_yaw")]},
               "method": "discrete LQR (scipy DARE, weights times dt) on the design model at "
                         f"theta = {d.model.theta0:g} rad augmented with the angle-error "
                         "integrals, the feed-forward inside"}
        if v("lqr.observer") == "kalman":
            out["kalman_gain"] = Kf.tolist()
            out["kalman_state"] = list(model.states) + ["d_theta", "d_psi"]
        if v("lqr.schedule") == "on":
            out["schedule"] = {"parameter": "lqr.schedule",
                               "trims_rad": [math.radians(t) for t in SCHEDULE_DEG],
                               "gains": [lqr_design(config, math.radians(t)).K_model.tolist()
                                         for t in SCHEDULE_DEG]}
        return out


def _columns(lag: bool, delay: int) -> list:
    """The indices of :data:`GAIN_STATES` a build's design can weight."""
    past = {f"c{ell}_{ax}" for ell in range(1, max(delay, 1) + 1) for ax in ("theta", "psi")}
    return [j for j, s in enumerate(GAIN_STATES) if (lag or not s.startswith("thrust"))
            and (not s.startswith("c") or s in past)]


def _scheduled(ctx, theta, cols):
    """The gain interpolated linearly on ``theta`` between the grid's designs (held at its ends;
    the columns ``cols`` read)."""
    grid = [math.radians(t) for t in SCHEDULE_DEG]
    th = ca.fmin(ca.fmax(theta, grid[0]), grid[-1])
    K = 0
    for g, tg in enumerate(grid):
        lo = grid[g - 1] if g > 0 else tg
        hi = grid[g + 1] if g + 1 < len(grid) else tg
        w_up = (th - lo) / (tg - lo) if g > 0 else 1.0
        w_dn = (hi - th) / (hi - tg) if g + 1 < len(grid) else 1.0
        w = ca.fmax(0, ca.if_else(th <= tg, w_up, w_dn))
        K = K + w * read_matrix(ctx, "lqr", f"K{g}", (2, _NK), cols=cols)
    return K


def _inverse(M):
    det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
    return ca.vertcat(ca.horzcat(M[1, 1], -M[0, 1]), ca.horzcat(-M[1, 0], M[0, 0])) / det


LQR_SCHEME = register(LQRIntegral())
