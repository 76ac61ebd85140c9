"""``adrc``: linear active disturbance rejection control (Gao 2003, "Scaling and bandwidth-
parameterization based controller tuning"), one loop per axis, decoupled through the model.

Per axis the angle obeys y'' = a_known + f, with a_known = J^-1 (K_nom u - k_ff [m g l_cm cos
theta, 0]) the acceleration the nominal model explains (the thrust of the voltages applied and,
with ``adrc.k_ff`` = 1, gravity) and f the "total disturbance" (everything else: the external
torque, damping, coupling, model error). An extended state observer (ESO) estimates
z = [y, y', f] from the measured angle; the control law is

    a_d = w_c^2 (r - z1) - 2 w_c z2 - z3,     u = K_nom^-1 (J a_d + k_ff [m g l_cm cos(theta), 0])

(a critically damped pair at the controller bandwidth w_c, ``adrc.wc_*``), J the model's
effective inertias.

The ESO is the discrete current estimator of Miklosovic, Radke and Gao (2006): predict
z^- = Phi z_{k-1} + Gamma a_known(u_{k-1}) with Phi the exact discretisation of the triple
integrator and Gamma = [h^2/2, h, 0], correct z_k = z^- + L (y_k - z^-_1) with
L = [1 - b^3, 3 (1 - b)^2 (1 + b) / (2 h), (1 - b)^3 / h^2], which puts the three poles of the
estimation error at b = exp(-w_o h) (``adrc.wo_*``, the observer bandwidth; Gao's rule of thumb
w_o = 3-10 w_c). The defaults w_c = 8 rad/s and w_o = 80 rad/s: the 20 deg step touches the yaw
voltage limit in 0.1 % of its samples, and the observer is fast enough to hold the error under
the paper's sine disturbance inside the 2 % band (w_o = 30 rad/s is not). ADRC reads the angles
only (its ESO is its estimator of the rates).
"""

from __future__ import annotations

import functools
import math

import casadi as ca

from twinrotor.components import (
    Derived, Param, Signal, axis_params, axis_signals, axis_states, register,
)
from twinrotor.controllers.base import Scheme

__all__ = ["ADRC", "ADRC_PARAMS", "eso_gains"]

ADRC_PARAMS = (
    *axis_params("adrc.wc", 8.0, "rad/s", "controller bandwidth w_c", lo=1e-3, hi=1e4,
                 tunable=True),
    *axis_params("adrc.wo", 80.0, "rad/s", "observer (ESO) bandwidth w_o", lo=1e-3, hi=1e5,
                 tunable=True),
    Param("adrc.k_ff", 1.0, "-", "gravity in the known model (1) or left to the ESO (0)", lo=0.0,
          hi=10.0),
)


def _eso_pole(axis, config):
    """b = exp(-w_o dt): computed once, not in every step."""
    return math.exp(-config.value(f"adrc.wo_{axis}") * config.value("sim.dt"))


def eso_gains(b, h):
    """The current-estimator gains that put the ESO's error poles at ``b`` (triple), step ``h``."""
    return 1 - b**3, 3 * (1 - b) ** 2 * (1 + b) / (2 * h), (1 - b) ** 3 / h**2


class ADRC(Scheme):
    """Linear ADRC with a discrete ESO per axis (module docstring)."""

    name = "adrc"
    description = "linear ADRC (Gao 2003): extended state observer + PD at the controller bandwidth"
    own_estimator = "its extended state observer (adrc.wo_*) on the measured angles"
    params = ADRC_PARAMS
    derived = tuple(Derived(f"adrc.b_{ax}", "-", f"ESO pole exp(-adrc.wo_{ax} dt)",
                            functools.partial(_eso_pole, ax)) for ax in ("pitch", "yaw"))
    state = (*axis_states("z1", "rad", "ESO: angle"), *axis_states("z2", "rad/s", "ESO: rate"),
             *axis_states("z3", "rad/s^2", "ESO: total disturbance f"))
    internals = (*axis_signals("f_hat", "rad/s^2", "ESO's total disturbance z3"),
                 Signal("u_grav", "V", "gravity term of the known model"))

    def init(self, ctx):
        ctx.set("z1", ctx.y0[0:2])

    def _known(self, ctx, u, theta):
        grav = ctx.param("adrc.k_ff") * ctx.nom.mgl * ca.cos(theta)
        return (ca.mtimes(ctx.nom.K, u) - ca.vertcat(grav, 0)) / ctx.nom.J, grav

    def step(self, ctx):
        h, y = ctx.dt, ctx.y[0:2]
        a_prev, _ = self._known(ctx, ctx.u_prev, y[0])
        z1, z2, z3 = ctx.state("z1"), ctx.state("z2"), ctx.state("z3")
        p1 = z1 + h * z2 + 0.5 * h**2 * z3 + 0.5 * h**2 * a_prev
        p2 = z2 + h * z3 + h * a_prev
        p3 = z3
        b = ctx.param("adrc.b")
        l1, l2, l3 = eso_gains(b, h)
        res = y - p1
        z1, z2, z3 = p1 + l1 * res, p2 + l2 * res, p3 + l3 * res
        ctx.update("z1", z1)
        ctx.update("z2", z2)
        ctx.update("z3", z3)
        wc = ctx.param("adrc.wc")
        a_d = wc**2 * (ctx.r - z1) - 2 * wc * z2 - z3
        grav = ctx.param("adrc.k_ff") * ctx.nom.mgl * ca.cos(y[0])
        ctx.log("f_hat", z3)
        ctx.log("u_grav", ca.mtimes(ctx.nom.Kinv, ca.vertcat(grav, 0))[0])
        return ca.mtimes(ctx.nom.Kinv, ctx.nom.J * a_d + ca.vertcat(grav, 0))


ADRC_SCHEME = register(ADRC())
