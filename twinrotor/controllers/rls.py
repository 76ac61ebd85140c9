"""An inertia estimator that converges: the AFC's IN from a Kalman (recursive least-squares)
regression of the measured torque on the measured acceleration.

The AFC measures, for the interval [t_{k-1}, t_k], the actuator torque T' (less the feed-forward
torque, as eq. 20 uses it) and the acceleration alpha' = (w_k - w_{k-1}) / h. Per axis the rigid
body gives (eqs 7-8)

    T'_k = J alpha'_k + D w_bar_k + c_k,     w_bar_k = (w_k + w_{k-1}) / 2,

with J the effective inertia, D the viscous damping and c_k everything else: the gravity torque
the feed-forward does not cancel, the disturbance, the cross-coupling and gyroscopic terms. The
yaw's inertia varies with the pitch (eq. 8: J_y + m_h l_cm^2 cos^2 theta): its regressor is
alpha' j(theta), j the controller's model's ratio of the yaw inertia at the measured pitch to
that at ``sim.theta0``, so the estimate is the inertia at the initial pitch, carried to the
pitch of the moment by the model's shape (the reported estimate is at the final pitch). The
estimator treats theta = [J, D, c] as the state of a Kalman filter: J and D constant, c a random
walk of ``rls.drift`` N m per square-root second (the disturbance as a jointly estimated, slowly
varying term), the residual a white noise of ``rls.noise`` N m. An innovation beyond ``rls.gate`` standard
deviations is a jump of c (a pulse's edge, which no regression on alpha' explains): it moves c
alone, else such jumps drag J towards the correlation of alpha' with the disturbance. With ``rls.forgetting`` < 1 the
covariance is also inflated by 1 / lambda each sample (exponential forgetting). This is the
recursive least-squares estimate of [J, D] with a drifting offset.

The AFC then uses IN = ``rls.scale`` x J_hat, clamped to [``rls.in_min``, ``rls.in_max``] times
the controller's model of the effective inertia (the AFC's stable range with one sample of
delay is 0 < IN / J < 2). The estimate starts at the configured IN (:func:`~twinrotor.controllers.
afc.inertia_estimates`) with a standard deviation of ``rls.p0`` times it.

Assumptions: the regression is exact for the rigid body when the sensors are exact (``est.kind =
exact``) and the torque is measured (``afc.torque``); J is identifiable only while the motion
excites it (persistent excitation: the step, a square-wave reference, pulses), and c absorbs the
rest only if it varies slowly beside the excitation. Without excitation the estimate stays where
it is (the covariance of J does not grow: no forgetting by default). The final estimate of each
axis is a metric of every run of a scheme with this estimator (``pitch_inertia_estimate``,
``yaw_inertia_estimate``, kg m^2; not applicable, NaN, for other schemes).
"""

from __future__ import annotations

import math

import casadi as ca

from twinrotor.components import Param, Size, State, axis_params, axis_signals
from twinrotor.controllers.afc import AFC_DERIVED
from twinrotor.controllers.base import Part
from twinrotor.errors import TwinrotorInputError

__all__ = ["RLS_PARAMS", "RLSInertia", "rls_update"]

RLS_PARAMS = (
    Param("rls.scale", 1.0, "-", "IN = scale x the estimated inertia", lo=0.0, hi=10.0,
          tunable=True),
    Param("rls.noise", 0.02, "N m", "standard deviation of the torque regression's residual",
          lo=1e-9, hi=1e3),
    Param("rls.drift", 0.5, "N m/s^0.5", "random-walk rate of the offset c (the disturbance "
          "and the torques the regression does not model)", lo=0.0, hi=1e3),
    Param("rls.gate", 3.0, "-", "an innovation beyond this many standard deviations moves the "
          "offset c alone (a jump of the disturbance)", lo=0.5, hi=1e6),
    Param("rls.forgetting", 1.0, "-", "forgetting factor per sample (1 = none)", lo=0.9,
          hi=1.0),
    Param("rls.p0", 1.0, "-", "initial standard deviation of the inertia, a fraction of the "
          "configured IN", lo=1e-6, hi=100.0),
    Param("rls.in_min", 0.2, "-", "least IN, a fraction of the model's effective inertia",
          lo=0.0, hi=100.0),
    Param("rls.in_max", 1.8, "-", "largest IN, a fraction of the model's effective inertia",
          lo=1e-3, hi=100.0),
)

#: Per axis: the estimate [J, D, c] and the upper triangle of its covariance.
_P_NAMES = ("p_jj", "p_jd", "p_jc", "p_dd", "p_dc", "p_cc")


def rls_update(theta, P, phi, y, noise_var, q_c, lam, gate):
    """One Kalman step of the regression y = phi' theta + v (module docstring): returns the
    next (theta, P); P a symmetric 3 x 3 (SX). An innovation beyond ``gate`` standard
    deviations (a jump of the unmodelled torque: a pulse's edge) moves the offset c alone."""
    Pp = P / lam
    Pp[2, 2] = Pp[2, 2] + q_c
    Pphi = ca.mtimes(Pp, phi)
    s = ca.mtimes(phi.T, Pphi) + noise_var
    g = Pphi / s
    innov = y - ca.mtimes(phi.T, theta)
    jump = innov * innov > gate * gate * s
    theta_next = ca.if_else(jump, theta + ca.vertcat(0, 0, innov), theta + g * innov)
    P_next = ca.if_else(jump, Pp, Pp - ca.mtimes(g, Pphi.T))
    return theta_next, 0.5 * (P_next + P_next.T)


def _yaw_shape(ctx):
    """j(theta) = J_yaw(theta) / J_yaw(theta0) of the controller's model (eq. 8: J_y + m_h l_cm^2
    cos^2 theta) at the measured pitch: the yaw inertia is estimated at the initial pitch and
    carried to the pitch of the moment by the model's shape."""
    ml2 = ctx.nom.field("m_h") * ctx.nom.field("l_cm") ** 2
    Jy = ctx.nom.field("J_y")
    c, c0 = ca.cos(ctx.y[0]), ca.cos(ctx.param("sim.theta0"))
    return (Jy + ml2 * c * c) / (Jy + ml2 * c0 * c0)


class RLSInertia(Part):
    """IN from the regression of T' on alpha' (module docstring). Its states are frozen for the
    linear analysis (held at the configured IN)."""

    params = RLS_PARAMS
    derived = AFC_DERIVED
    state = tuple(State(f"rls_{n}_{a}", u, f"{d}, {ax}", frozen=True)
                  for a, ax in (("theta", "pitch"), ("psi", "yaw"))
                  for n, u, d in (("J", "kg m^2", "estimated effective inertia"),
                                  ("D", "N m s/rad", "estimated damping"),
                                  ("c", "N m", "estimated offset torque"),
                                  *((p, "-", "covariance entry " + p) for p in _P_NAMES),
                                  ("w_prev", "rad/s", "rate of the previous sample")))
    internals = (*axis_signals("J_est", "kg m^2", "estimated effective inertia"),)

    def generated_size(self, build):
        """The two regressions' updates (about 260 operations a substep)."""
        return (Size(300),)

    def init(self, ctx):
        IN0 = ctx.param("afc.in")
        p0 = ctx.param("rls.p0")
        for i, a in enumerate(("theta", "psi")):
            ctx.set(f"rls_J_{a}", IN0[i])
            ctx.set(f"rls_p_jj_{a}", (p0 * IN0[i]) ** 2)
            ctx.set(f"rls_p_dd_{a}", 1.0)  # (N m s/rad)^2: the damping is of order 1
            ctx.set(f"rls_p_cc_{a}", 1.0)  # (N m)^2
            ctx.set(f"rls_w_prev_{a}", ctx.y0[2 + i])

    def value(self, ctx):
        J = ca.vertcat(ctx.state("rls_J_theta"), ctx.state("rls_J_psi") * _yaw_shape(ctx))
        lo, hi = ctx.param("rls.in_min") * ctx.nom.J, ctx.param("rls.in_max") * ctx.nom.J
        return ca.fmin(ca.fmax(ctx.param("rls.scale") * J, lo), hi)

    def update(self, ctx, tau=None, alpha=None):
        """The next estimate from the torque ``tau`` and acceleration ``alpha`` the AFC used."""
        if tau is None:
            raise TwinrotorInputError("RLSInertia.update needs the AFC's torque and acceleration")
        nv = ctx.param("rls.noise") ** 2
        q_c = ctx.param("rls.drift") ** 2 * ctx.dt_fast
        lam = ctx.param("rls.forgetting")
        J_est = []
        for i, a in enumerate(("theta", "psi")):
            s = lambda n: ctx.state(f"rls_{n}_{a}")  # noqa: E731
            th = ca.vertcat(s("J"), s("D"), s("c"))
            P = ca.SX(3, 3)
            for (r, c), n in zip(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)), _P_NAMES):
                P[r, c] = P[c, r] = s(n)
            w = ctx.y[2 + i]
            shape = 1 if i == 0 else _yaw_shape(ctx)
            phi = ca.vertcat(alpha[i] * shape, 0.5 * (w + s("w_prev")), 1)
            th_n, P_n = rls_update(th, P, phi, tau[i], nv, q_c, lam, ctx.param("rls.gate"))
            for k, n in enumerate(("J", "D", "c")):
                ctx.update(f"rls_{n}_{a}", th_n[k])
            for (r, c), n in zip(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)), _P_NAMES):
                ctx.update(f"rls_{n}_{a}", P_n[r, c])
            ctx.update(f"rls_w_prev_{a}", w)
            J_est.append(th_n[0] * shape)
        ctx.log("J_est", ca.vertcat(*J_est))

    def final_metrics(self, z, P):
        """``pitch_inertia_estimate``, ``yaw_inertia_estimate`` (kg m^2): the estimates at the
        end of the run, the yaw's carried to the final pitch by the model's shape."""
        ml2 = P["nom.m_h"] * P["nom.l_cm"] ** 2
        c, c0 = math.cos(z["x.theta"]), math.cos(P["sim.theta0"])
        shape = (P["nom.J_y"] + ml2 * c * c) / (P["nom.J_y"] + ml2 * c0 * c0)
        return {"pitch_inertia_estimate": z["c.rls_J_theta"],
                "yaw_inertia_estimate": z["c.rls_J_psi"] * shape}

    def check(self, v):
        if not v["rls.in_min"] <= v["rls.in_max"]:
            raise TwinrotorInputError("rls.in_min must not exceed rls.in_max")
