"""Discrete parallel PID of one axis (eqs 13-15) and the pitch gravity feed-forward (eq. 16).

Pure steps written with CasADi SX operations: the same Function serves numeric calls,
composition into the closed loop (called with SX arguments it inlines) and code generation.
Parameters are documented in :class:`twinrotor.params.PIDParams`.
"""

from __future__ import annotations

import functools

import casadi as ca

__all__ = ["NC_PID", "pid_step", "feedforward"]

#: PID state per axis: [integral of e (rad s), previous derivative input (rad), filtered derivative (rad/s)]
NC_PID = 3


@functools.lru_cache(maxsize=None)
def pid_step() -> ca.Function:
    """``pid_step(c, e, y, gains, opts, sat) -> (c_next, u, de)`` for one axis.

    c = [integral, previous derivative input, filtered derivative]; e = r - y (rad); y the
    measured angle (rad); gains = [Kp, Ki, Kd] (V/rad, V/(rad s), V s/rad); opts =
    [derivative mode (0 error, 1 measurement), filter time constant (s), anti-windup (0/1),
    dt (s)]; sat = the sign (+1, -1) of the previous command if it saturated, else 0.
    Returns the next state, the voltage u = Kp e + Ki int(e) + Kd de (V, eq. 14) and de (rad/s).
    """
    c = ca.SX.sym("c", NC_PID)
    e, y = ca.SX.sym("e"), ca.SX.sym("y")
    gains = ca.SX.sym("gains", 3)
    opts = ca.SX.sym("opts", 4)
    sat = ca.SX.sym("sat")
    kp, ki, kd = gains[0], gains[1], gains[2]
    mode, tf, aw, dt = opts[0], opts[1], opts[2], opts[3]
    # derivative input: the error, or minus the measurement (no kick on reference steps)
    s = ca.if_else(mode > 0.5, -y, e)
    # backward difference through a first-order lag tf: tf de' + de = ds/dt (backward Euler)
    de = (tf * c[2] + (s - c[1])) / (tf + dt)
    # conditional integration: hold the integral while saturated in the direction of e
    hold = ca.logic_and(aw > 0.5, sat * e > 0)
    integral = c[0] + ca.if_else(hold, 0, e * dt)
    u = kp * e + ki * integral + kd * de
    return ca.Function("pid_step", [c, e, y, gains, opts, sat],
                       [ca.vertcat(integral, s, de), u, de],
                       ["c", "e", "y", "gains", "opts", "sat"], ["c_next", "u", "de"])


@functools.lru_cache(maxsize=None)
def feedforward() -> ca.Function:
    """``feedforward(theta, k_ff, ff_gain) -> u_ff``: eq. (16), u_ff = k_ff m g l_cm cos(theta) / K_pp.

    ``ff_gain`` = m g l_cm / K_pp (V) of the controller's model of the plant.
    """
    theta, k_ff, ff_gain = ca.SX.sym("theta"), ca.SX.sym("k_ff"), ca.SX.sym("ff_gain")
    return ca.Function("feedforward", [theta, k_ff, ff_gain], [k_ff * ff_gain * ca.cos(theta)],
                       ["theta", "k_ff", "ff_gain"], ["u_ff"])
