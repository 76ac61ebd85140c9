"""Active force control (Hewit and Burdess 1981; eqs 17-21) and the iterative learning of its
estimated inertia (PD-type, eqs 22-24).

Pure steps written with CasADi SX operations. Parameters are documented in
:class:`twinrotor.params.AFCParams` and :class:`twinrotor.params.ILParams`.
"""

from __future__ import annotations

import functools

import casadi as ca

__all__ = ["afc_estimate", "il_update"]


@functools.lru_cache(maxsize=None)
def afc_estimate() -> ca.Function:
    """``afc_estimate(tau_meas, alpha_meas, IN, WF) -> (q_star, d_est)``, elementwise per axis.

    eq. (20)-(21): D' = T' - IN alpha'; eq. (19): Q* = WF D' (N m). T' is the measured actuator
    torque (N m), alpha' the measured angular acceleration (rad/s^2), IN (kg m^2), WF (-).
    """
    tau, alpha = ca.SX.sym("tau_meas", 2), ca.SX.sym("alpha_meas", 2)
    IN, WF = ca.SX.sym("IN", 2), ca.SX.sym("WF", 2)
    d_est = tau - IN * alpha  # eq. (20)
    return ca.Function("afc_estimate", [tau, alpha, IN, WF], [WF * d_est, d_est],
                       ["tau_meas", "alpha_meas", "IN", "WF"], ["q_star", "d_est"])


@functools.lru_cache(maxsize=None)
def il_update() -> ca.Function:
    """``il_update(IN, active, e, e_prev, t, gains, limits, dt) -> (IN_next, active_next)``, one axis.

    eq. (24) with the PD-type learning operator K = phi + psi d/dt, one iteration per sample:
    IN_{k+1} = IN_k + phi e_k + psi (e_k - e_{k-1}) / dt, clamped to limits = [IN_lo, IN_hi].
    gains = [phi, psi, stop_error, stop_time]: learning stops for good (``active`` drops to 0)
    once |e| < stop_error or t >= stop_time.
    """
    IN, active, e, e_prev, t, dt = (ca.SX.sym(n) for n in ("IN", "active", "e", "e_prev", "t", "dt"))
    gains, limits = ca.SX.sym("gains", 4), ca.SX.sym("limits", 2)
    phi, psi, stop_e, stop_t = gains[0], gains[1], gains[2], gains[3]
    still = ca.logic_and(active > 0.5, ca.logic_and(ca.fabs(e) >= stop_e, t < stop_t))
    step = phi * e + psi * (e - e_prev) / dt  # eq. (24), PD-type K
    IN_next = ca.fmin(ca.fmax(IN + ca.if_else(still, step, 0), limits[0]), limits[1])
    return ca.Function("il_update", [IN, active, e, e_prev, t, gains, limits, dt],
                       [IN_next, ca.if_else(still, 1, 0)],
                       ["IN", "active", "e", "e_prev", "t", "gains", "limits", "dt"],
                       ["IN_next", "active_next"])
