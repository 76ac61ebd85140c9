"""Rate and acceleration estimation from the measured angles: what every scheme's step reads.

The controller receives the measured state y = [theta, psi, theta_dot, psi_dot] (the angles from
the sensors, :mod:`twinrotor.model.hardware`; the rates exact). Before the scheme's step, the
loop's estimator (``est.kind``, a build option) turns it into the estimated rates, which replace
y's rate entries, and the estimated angular accelerations ``ctx.alpha`` (rad/s^2). The AFC's
alpha', the PID's derivative with ``pid.derivative = estimate`` and the self-tuner's de/dt then
use them, never the true state. All run at the controller's (sub)sample h (``ctx.dt_fast``).

``exact`` (default, the paper's idealisation)
    The rates are the true ones; alpha_k = (w_k - w_{k-1}) / h, the backward difference of the
    rates over the previous sample.
``difference``
    w_k = (theta_k - theta_{k-1}) / h and alpha_k = (w_k - w_{k-1}) / h: backward differences of
    the measured angle. With an encoder the rate's quantum is q / h (1.5 rad/s for 4096 counts at
    1 ms) and the acceleration's q / h^2.
``quanser``
    The differentiating filter of Quanser's HELI2D lab files: the derivative through a
    second-order low-pass, W(s) = wc^2 s / (s^2 + 2 zeta wc s + wc^2) theta(s), wc = 2 pi
    ``est.bandwidth`` (default 20 Hz), zeta = ``est.zeta`` (0.85); its state x = [filtered angle,
    filtered rate] gives the rate x2 and the acceleration x2' = wc^2 (theta - x1) - 2 zeta wc x2.
    Discretised by the trapezoidal rule (Tustin) on the measured angle: x_k solves
    x_k = x_{k-1} + h/2 (f(x_{k-1}, theta_{k-1}) + f(x_k, theta_k)), closed form; its frequency
    response is c2d(W, h, "tustin")'s.
``observer``
    A third-order (alpha-beta-gamma) observer of angle, rate and acceleration, the Kalman
    filter's steady-state structure for a constant-acceleration model: predict x^- = F x_{k-1}
    (F the exact discretisation of a triple integrator), correct x_k = x^- + L (theta_k - x^-_1).
    L = [1 - p^3, 3 (1 - p)^2 (1 + p) / (2 h), (1 - p)^3 / h^2] places the three poles of the
    estimation error at p = exp(-2 pi ``est.bandwidth`` h), so the bandwidth is the one knob, as
    for the filter; it tracks a constant acceleration without steady-state error.

Each starts at rest at the initial measured angle.
"""

from __future__ import annotations

import math

import casadi as ca

from twinrotor.components import Param, State, axis_signals

__all__ = ["EST_PARAMS", "ESTIMATORS", "Estimator", "estimator"]

EST_PARAMS = (
    Param("est.kind", "exact", "-", "rate and acceleration estimator: exact (the true rates), "
          "difference (backward differences of the measured angle), quanser (Quanser's "
          "second-order differentiating filter), observer (alpha-beta-gamma)",
          choices=("exact", "difference", "quanser", "observer"), build=True),
    Param("est.bandwidth", 20.0, "Hz", "cut-off of the quanser filter; pole frequency of the "
          "observer's estimation error", lo=1e-3, hi=1e4),
    Param("est.zeta", 0.85, "-", "damping ratio of the quanser filter", lo=1e-3, hi=10.0),
)

_AX = ("_theta", "_psi")


def _states(*stems):
    return tuple(State(f"est_{s}{a}", unit, f"estimator: {doc}, {ax}")
                 for s, unit, doc in stems for a, ax in zip(_AX, ("pitch", "yaw")))


class Estimator:
    """One estimator kind: its state (names ``est_*``), logged signals and step."""

    internals = (*axis_signals("rate_est", "rad/s", "estimated angular rate"),
                 *axis_signals("alpha_est", "rad/s^2", "estimated angular acceleration"))

    def __init__(self, kind: str):
        self.kind = kind
        self.state = {
            "exact": _states(("w_prev", "rad/s", "rate of the previous sample")),
            "difference": _states(("th_prev", "rad", "measured angle of the previous sample"),
                                  ("w_prev", "rad/s", "estimated rate of the previous sample")),
            "quanser": _states(("x1", "rad", "filtered angle"), ("x2", "rad/s", "filtered rate"),
                               ("th_prev", "rad", "measured angle of the previous sample")),
            "observer": _states(("x1", "rad", "estimated angle"), ("x2", "rad/s", "estimated rate"),
                                ("x3", "rad/s^2", "estimated acceleration")),
        }[kind]

    def init(self, ctx):
        th0, w0 = ctx.y0[0:2], ctx.y0[2:4]
        zero = ca.DM.zeros(2)
        values = {
            "exact": {"w_prev": w0},
            "difference": {"th_prev": th0, "w_prev": zero},
            "quanser": {"x1": th0, "x2": zero, "th_prev": th0},
            "observer": {"x1": th0, "x2": zero, "x3": zero},
        }[self.kind]
        for stem, v in values.items():
            ctx.set(f"est_{stem}", v)

    def step(self, ctx):
        """``(rates, alpha)`` (2-vectors) from ``ctx.y``; updates the estimator's state."""
        th, h = ctx.y[0:2], ctx.dt_fast
        st = lambda n: ctx.state(f"est_{n}")  # noqa: E731
        up = lambda n, v: ctx.update(f"est_{n}", v)  # noqa: E731
        if self.kind == "exact":
            w = ctx.y[2:4]
            alpha = (w - st("w_prev")) / h
            up("w_prev", w)
        elif self.kind == "difference":
            w = (th - st("th_prev")) / h
            alpha = (w - st("w_prev")) / h
            up("th_prev", th)
            up("w_prev", w)
        elif self.kind == "quanser":
            wc = 2 * math.pi * ctx.param("est.bandwidth")
            zeta = ctx.param("est.zeta")
            x1, x2, thp = st("x1"), st("x2"), st("th_prev")
            # trapezoidal rule: (I - hA/2) x_k = (I + hA/2) x_{k-1} + (h/2) B (th_{k-1} + th_k)
            a21, a22, b2 = -wc**2, -2 * zeta * wc, wc**2
            r1 = x1 + 0.5 * h * x2
            r2 = x2 + 0.5 * h * (a21 * x1 + a22 * x2) + 0.5 * h * b2 * (thp + th)
            m11, m12, m21, m22 = 1.0, -0.5 * h, -0.5 * h * a21, 1 - 0.5 * h * a22
            det = m11 * m22 - m12 * m21
            x1n = (m22 * r1 - m12 * r2) / det
            x2n = (m11 * r2 - m21 * r1) / det
            w = x2n
            alpha = a21 * x1n + a22 * x2n + b2 * th
            up("x1", x1n)
            up("x2", x2n)
            up("th_prev", th)
        else:  # observer
            p = ca.exp(-2 * math.pi * ctx.param("est.bandwidth") * h)
            l1, l2, l3 = 1 - p**3, 3 * (1 - p) ** 2 * (1 + p) / (2 * h), (1 - p) ** 3 / h**2
            x1, x2, x3 = st("x1"), st("x2"), st("x3")
            p1 = x1 + h * x2 + 0.5 * h**2 * x3
            p2 = x2 + h * x3
            res = th - p1
            x1n, x2n, x3n = p1 + l1 * res, p2 + l2 * res, x3 + l3 * res
            w, alpha = x2n, x3n
            up("x1", x1n)
            up("x2", x2n)
            up("x3", x3n)
        ctx.log("rate_est", w)
        ctx.log("alpha_est", alpha)
        return w, alpha


#: The estimator kinds (``est.kind``).
ESTIMATORS = ("exact", "difference", "quanser", "observer")


def estimator(kind: str) -> Estimator:
    """The :class:`Estimator` of ``kind``."""
    return Estimator(kind)
