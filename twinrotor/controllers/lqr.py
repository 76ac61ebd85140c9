"""``lqr-i``: Quanser's own lab design for the 2-DOF helicopter, gravity feed-forward + LQR + I.

From Quanser's HELI2D lab files (``d_heli_2d_lqr_i.m``, ``setup_heli_2d_configuration.m``):

- the state x = [theta, psi, theta_dot, psi_dot] and the integrals of the angle errors
  z = int (y - r) dt, the augmented model x_a' = A_a x_a + B_a u with
  A_a = [[A, 0], [C, 0]], B_a = [[B], [0]], C the angle outputs, A and B the continuous
  linearisation of the nominal plant at the hover trim at ``lqr.theta_design`` (0 rad): here the
  Jacobians of the derived dynamics (:mod:`twinrotor.model.derive`) by CasADi's automatic
  differentiation;
- the gain of the continuous LQR, ``control.lqr(A_a, B_a, Q, R)`` (python-control), with
  Q = diag(200, 200, 100, 100, 50, 50) and R = diag(1, 1) (``lqr.q_*``, ``lqr.r_*``);
- u = u_ff - K_x [theta - r_theta, psi - r_psi, theta_dot, psi_dot] - K_z z, with the gravity
  feed-forward u_ff = ``lqr.k_ff`` m g l_cm cos(theta) / K_pp on pitch (Quanser's);
- the integral terms' anti-windup limit of 5 V (``lqr.int_limit``): each component of -K_z z is
  kept within +/-5 V, the integrator state held where the limit binds (set back to the state
  that gives the limited output);
- the rates are the loop estimator's (:mod:`twinrotor.controllers.estimators`); Quanser
  differentiates the encoder angles through a 20 Hz, zeta = 0.85 second-order filter, which is
  ``est.kind = quanser`` (``--rig quanser`` uses the observer the rig study recommends).

The controller runs at the loop's sampling period with the continuous gain (as Quanser's
discrete-time implementation of its continuous design does); the forward-sum integral is
z_{k+1} = z_k + (y_k - r) dt. With Quanser's weights the design is not built to reject the
paper's disturbances (its integral weight is small): ``twinrotor compare`` reports it as it is.
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from twinrotor.components import Derived, Param, Signal, axis_signals, axis_states, register
from twinrotor.controllers.base import Scheme
from twinrotor.controllers.pid import feedforward
from twinrotor.model.derive import derive_dynamics
from twinrotor.model.plant import PARAM_NAMES, hover_voltages

__all__ = ["LQRIntegral", "LQR_PARAMS", "lqr_design", "augmented_model"]

_INTEGRAL = "the anti-windup inverts the integral gain: weight both integrals (q_int > 0)"

LQR_PARAMS = (
    Param("lqr.q_theta", 200.0, "1/rad^2", "LQR state weight, pitch angle (Quanser)", lo=0.0,
          hi=1e6, tunable=True),
    Param("lqr.q_psi", 200.0, "1/rad^2", "LQR state weight, yaw angle (Quanser)", lo=0.0,
          hi=1e6, tunable=True),
    Param("lqr.q_theta_dot", 100.0, "s^2/rad^2", "LQR state weight, pitch rate (Quanser)", lo=0.0,
          hi=1e6, tunable=True),
    Param("lqr.q_psi_dot", 100.0, "s^2/rad^2", "LQR state weight, yaw rate (Quanser)", lo=0.0,
          hi=1e6, tunable=True),
    Param("lqr.q_int_theta", 50.0, "1/(rad^2 s^2)", "LQR weight of the pitch error integral "
          "(Quanser)", lo=1e-6, hi=1e6, why=_INTEGRAL,
          tunable=True),
    Param("lqr.q_int_psi", 50.0, "1/(rad^2 s^2)", "LQR weight of the yaw error integral (Quanser)",
          lo=1e-6, hi=1e6, why=_INTEGRAL,
          tunable=True),
    Param("lqr.r_pitch", 1.0, "1/V^2", "LQR input weight, pitch voltage (Quanser)", lo=1e-6,
          hi=1e6, tunable=True),
    Param("lqr.r_yaw", 1.0, "1/V^2", "LQR input weight, yaw voltage (Quanser)", lo=1e-6, hi=1e6,
          tunable=True),
    Param("lqr.int_limit", 5.0, "V", "anti-windup limit of each integral term (Quanser)", lo=0.0,
          lo_open=True, hi=1e12),
    Param("lqr.theta_design", 0.0, "rad", "pitch of the linearisation the gain is designed at",
          lo=-1.5, hi=1.5),
    Param("lqr.k_ff", 1.0, "-", "gravity feed-forward gain (1: Quanser's feed-forward)", lo=0.0,
          hi=10.0),
)


def augmented_model(plant, theta: float):
    """``(A_a, B_a)`` of the continuous linearisation at the hover trim at pitch ``theta``,
    augmented with the integrals of the two angles (module docstring)."""
    x, u, d, p = (ca.SX.sym(n, m) for n, m in (("x", 4), ("u", 2), ("d", 2),
                                                ("p", len(PARAM_NAMES))))
    f = derive_dynamics()(x, u, d, p)
    jac = ca.Function("lqr_jacobians", [x, u, d, p], [ca.jacobian(f, x), ca.jacobian(f, u)])
    A, B = (np.array(m) for m in jac([theta, 0, 0, 0], hover_voltages(plant, theta), [0, 0],
                                     plant.vector()))
    C = np.eye(4)[:2]
    Aa = np.block([[A, np.zeros((4, 2))], [C, np.zeros((2, 2))]])
    Ba = np.vstack([B, np.zeros((2, 2))])
    return Aa, Ba


@functools.lru_cache(maxsize=64)
def _design(plant, theta, q, r):
    import control as ct  # on first design: importing python-control (and SciPy) takes seconds

    Aa, Ba = augmented_model(plant, theta)
    K, _, _ = ct.lqr(Aa, Ba, np.diag(q), np.diag(r))
    return np.asarray(K, float)


def lqr_design(config) -> np.ndarray:
    """The 2 x 6 LQR gain of ``config`` (nominal plant, weights, design pitch)."""
    v = config.value
    q = tuple(v(f"lqr.q_{n}") for n in ("theta", "psi", "theta_dot", "psi_dot", "int_theta",
                                          "int_psi"))
    r = (v("lqr.r_pitch"), v("lqr.r_yaw"))
    try:
        return _design(config.plant, float(v("lqr.theta_design")), q, r)
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:  # no stabilising solution
        weights = ", ".join(f"{k} = {x:g}" for k, x in zip(
            ("lqr.q_theta", "lqr.q_psi", "lqr.q_theta_dot", "lqr.q_psi_dot", "lqr.q_int_theta",
             "lqr.q_int_psi", "lqr.r_pitch", "lqr.r_yaw"), q + r))
        raise TwinrotorInputError(f"the LQR design fails for {weights} at lqr.theta_design = "
                                  f"{v('lqr.theta_design'):g} rad ({type(exc).__name__}: "
                                  f"{' '.join(str(exc).split())[:120]}): weight the angles and "
                                  "their integrals (q > 0)") from None


def _gain_entry(i, j, config):
    return float(lqr_design(config)[i, j])


def _kz_inverse(i, j, config):
    K = lqr_design(config)
    try:
        return float(np.linalg.inv(K[:, 4:6])[i, j])
    except np.linalg.LinAlgError:
        raise TwinrotorInputError(f"the LQR's integral gain is singular for lqr.q_int_theta = "
                                  f"{config.value('lqr.q_int_theta'):g}, lqr.q_int_psi = "
                                  f"{config.value('lqr.q_int_psi'):g}: {_INTEGRAL}") from None


_GAIN = tuple(Derived(f"lqr.k_{i}{j}", "V per state unit", f"LQR gain entry ({i}, {j})",
                      functools.partial(_gain_entry, i, j)) for i in range(2) for j in range(6))
_KZINV = tuple(Derived(f"lqr.kzinv_{i}{j}", "state units per V", "inverse of the integral gain",
                       functools.partial(_kz_inverse, i, j)) for i in range(2) for j in range(2))


class LQRIntegral(Scheme):
    """Gravity feed-forward + LQR + I (module docstring)."""

    name = "lqr-i"
    description = "Quanser's lab design: gravity feed-forward + LQR on the state + error integrals"
    params = LQR_PARAMS
    derived = _GAIN + _KZINV
    state = axis_states("z", "rad s", "integral of the angle error y - r")
    internals = (Signal("u_ff", "V", "gravity feed-forward voltage"),
                 *axis_signals("u_int", "V", "integral term (after its anti-windup limit)"))

    def step(self, ctx):
        K = ca.reshape(ca.vertcat(*[ctx.param(f"lqr.k_{i}{j}") for j in range(6) for i in range(2)]),
                       2, 6)
        Kzinv = ca.reshape(ca.vertcat(*[ctx.param(f"lqr.kzinv_{i}{j}") for j in range(2)
                                        for i in range(2)]), 2, 2)
        y, r = ctx.y, ctx.r
        z = ctx.state("z") + (y[0:2] - r) * ctx.dt
        u_int = -ca.mtimes(K[:, 4:6], z)
        lim = ctx.param("lqr.int_limit")
        u_int_c = ca.fmin(ca.fmax(u_int, -lim), lim)
        clipped = ca.logic_or(ca.fabs(u_int[0]) > lim, ca.fabs(u_int[1]) > lim)
        ctx.update("z", ca.if_else(clipped, -ca.mtimes(Kzinv, u_int_c), z))
        xt = ca.vertcat(y[0] - r[0], y[1] - r[1], y[2], y[3])
        u_ff = feedforward()(y[0], ctx.param("lqr.k_ff"), ctx.nom.ff_gain)
        ctx.log("u_ff", u_ff)
        ctx.log("u_int", u_int_c)
        return ca.vertcat(u_ff, 0) - ca.mtimes(K[:, 0:4], xt) + u_int_c

    def design(self, config) -> dict:
        """The gain and the weights it was designed with (``twinrotor margins`` reports them)."""
        v = config.value
        return {"lqr_gain": lqr_design(config).tolist(),
                "lqr_state": ["theta - r_theta", "psi - r_psi", "theta_dot", "psi_dot",
                              "int (theta - r_theta)", "int (psi - r_psi)"],
                "weights": {"Q": [v(f"lqr.q_{n}") for n in ("theta", "psi", "theta_dot",
                                                             "psi_dot", "int_theta", "int_psi")],
                            "R": [v("lqr.r_pitch"), v("lqr.r_yaw")]},
                "method": "control.lqr on the continuous linearisation at the hover trim at "
                          f"theta = {v('lqr.theta_design'):g} rad, augmented with the angle "
                          "integrals (Quanser HELI2D lab design)"}


LQR_SCHEME = register(LQRIntegral())
