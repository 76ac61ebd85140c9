"""``pid-dob``: the PID of Table 4 with a disturbance observer (DOB).

A DOB (Ohnishi; Umeno and Hori 1991) estimates the disturbance torque from the inverse of a
nominal model, d^ = Q(z) [T' - J_n alpha'] (with this loop's signs: the estimate the controller
adds to its torque demand, as the AFC's D'), and cancels it through the controller's model of the
thrust gains, u_dob = K_nom^-1 d^. Q is a low-pass filter with unit DC gain; here first order,
Q(s) = 1 / (tau s + 1), discretised exactly for its input held over a sample:
d^_k = a d^_{k-1} + (1 - a) D'_k, a = exp(-dt / tau) (``dob.tau``; 0: no filter).

The inverse model is the AFC's (:class:`twinrotor.controllers.afc.AFCPart`: the same T' and
alpha', the same timing, ``afc.torque``, ``afc.delay``, the same estimator), with the nominal
inertia J_n = ``dob.inertia_scale`` times the model's effective inertia (1 by default: a DOB's
nominal model). Hence the AFC is this DOB with no filter: with ``dob.tau = 0`` and J_n the AFC's
IN, PID-DOB is PID-AFC sample for sample. The AFC's raw estimate is one sample old (its Q is z^-1
in the DOB's language); ``dob.tau`` adds the low-pass that a DOB uses to trade noise and model
error against rejection bandwidth, 1 / (2 pi tau) Hz.
"""

from __future__ import annotations

import math

from twinrotor.components import Derived, Param, axis_signals, axis_states, register
from twinrotor.controllers.afc import AFCPart
from twinrotor.controllers.base import Part
from twinrotor.controllers.schemes import PaperScheme

__all__ = ["DOB_PARAMS", "NominalInertia", "DOBPart", "DOB_SCHEME"]

DOB_PARAMS = (
    Param("dob.tau", 0.01, "s", "time constant of the Q-filter (0 = none: the AFC)", lo=0.0,
          hi=10.0, tunable=True),
    Param("dob.inertia_scale", 1.0, "-", "nominal inertia J_n as a fraction of the model's "
          "effective inertia", lo=1e-3, hi=100.0, tunable=True),
)


def _q_coefficient(config):
    """a = exp(-h / dob.tau) (0 without a filter), h the AFC's (sub)sample."""
    tau = config.value("dob.tau")
    h = config.value("sim.dt") / config.value("afc.substeps")
    return math.exp(-h / tau) if tau > 0 else 0.0


def _nominal_inertia(axis, config):
    J = config.plant.inertia(config.value("sim.theta0"))
    return float(config.value("dob.inertia_scale") * J[axis])


class NominalInertia(Part):
    """J_n = ``dob.inertia_scale`` times the model's effective inertia (kg m^2)."""

    params = DOB_PARAMS
    derived = (Derived("dob.in_pitch", "kg m^2", "nominal inertia, pitch",
                       lambda c: _nominal_inertia(0, c)),
               Derived("dob.in_yaw", "kg m^2", "nominal inertia, yaw",
                       lambda c: _nominal_inertia(1, c)),
               Derived("dob.q_a", "-", "Q-filter coefficient exp(-dt / dob.tau)", _q_coefficient))

    def value(self, ctx):
        return ctx.param("dob.in")

    def update(self, ctx, tau=None, alpha=None, torque=None, saturated=None):
        """A fixed nominal model."""


class DOBPart(AFCPart):
    """The AFC's inverse model followed by the Q-filter (module docstring)."""

    def __init__(self):
        super().__init__(NominalInertia())
        self.state = self.state + axis_states("dhat", "N m", "Q-filtered disturbance estimate")
        self.internals = self.internals + axis_signals("dhat", "N m", "Q-filtered estimate d^")

    def shape(self, ctx, d_est):
        a = ctx.param("dob.q_a")
        dhat = a * ctx.state("dhat") + (1 - a) * d_est
        ctx.update("dhat", dhat)
        ctx.log("dhat", dhat)
        return dhat


DOB_SCHEME = register(PaperScheme("pid-dob", "PID (Table 4) with a disturbance observer: the "
                                  "AFC's inverse model through a first-order Q-filter",
                                  afc=DOBPart()))
