"""``smc``: sliding-mode control per axis with the pitch gravity feed-forward.

Per axis the controller's model of the plant (:class:`~twinrotor.controllers.base.Nominal`) is
J y'' + D y' = (K u)_axis - [m g l_cm cos theta, 0]_axis + f, with J the effective inertias, D the
model's viscous damping (``D_p``, ``D_y``), K the thrust-gain matrix and f everything the model
does not hold (the disturbance torque, the rotors' cross torques, the Coriolis terms, model
error). With e = r - y and the loop estimator's rates (``ctx.y[2:4]``,
:mod:`twinrotor.controllers.estimators`), the sliding variable is

    sigma = e' + lambda e,        e' = -y'  (the references are steps: r' = 0 after t = 0)

(logged as ``sigma_theta``, ``sigma_psi``: the loop's ``s_*`` are its saturation flags). The
desired acceleration is the equivalent control, which holds sigma' = 0 on the model, plus a
switching term, and the voltages are those the model needs for it:

    a_d = lambda e' + a_sw,      u = [u_ff, 0] + K^-1 (J a_d + D y')

with u_ff = ``smc.k_ff`` m g l_cm cos(theta) / K_pp the gravity feed-forward of eq. (16) on the
pitch voltage (the PID's and the LQR's). The switching term (``smc.kind``, a build option):

``boundary`` (default)
    a_sw = k sat(sigma / phi), the classic law with a boundary layer of width phi (``smc.k_*``
    in rad/s^2, the switching gain as an acceleration; ``smc.phi_*`` in rad/s). Outside the
    layer sigma reaches it in finite time when k exceeds the unmodelled acceleration |f| / J;
    inside, the law is linear, a_d = (lambda + k/phi) e' + (k lambda / phi) e, whose nominal
    closed loop has the poles -lambda (the surface) and -k/phi (the layer). A constant |f| / J
    < k leaves sigma = phi f / (J k) and the error e = phi f / (J k lambda): no integral action,
    so a narrower layer is a smaller error, at the price of a faster inner loop (chattering,
    below).
``super-twisting``
    a_sw = k1 |sigma|^(1/2) sign(sigma) + w, w' = k2 sign(sigma) (Levant 1993; the forward sum
    w_{k+1} = w_k + dt k2 sign(sigma_k), state ``w_st_*``): a continuous control whose
    integral w cancels a Lipschitz disturbance without a steady error. Levant's choice
    k1 = 1.5 L^(1/2), k2 = 1.1 L for |d/dt (f / J)| <= L; the defaults take L = 100 rad/s^3
    (k1 = 15 rad^(1/2) s^(-3/2), k2 = 110 rad/s^3; ``smc.k1_*``, ``smc.k2_*``).

Defaults (``boundary``). The paper's pulse is 10 x 0.076 N m on pitch and 10 x 0.063 N m on yaw:
8.8 and 6.9 rad/s^2 over the model's effective inertias, and the pitch feed-forward puts a
further 3.0 rad/s^2 cross torque on yaw; k = 15 rad/s^2 on both axes exceeds these by 1.7 and
1.5 times (at full switching the yaw asks 19 V, beyond its 15 V, only during the reaching phase
of the step). lambda = 5 1/s gives the step on the surface a time constant of 0.2 s, the 2 %
band 0.8 s after reaching it, as fast as the PID of Table 4 settles (its dominant closed-loop
poles are slower, -2.4 and -0.7 rad/s pitch, but its crossover is 34 rad/s pitch, 20 rad/s yaw).
phi = 0.1 rad/s puts the layer's pole at k/phi = 150 rad/s, four to eight times the PID's
crossover, inside the discrete limit k/phi < 2/dt = 2000 rad/s, and holds the pulse's error at
phi f/(J k lambda) = 0.7 deg pitch.

Chattering: the layer trades chatter for tracking. ``scripts/smc_chatter.py`` runs the paper's
pulse (30 s, defaults otherwise) for five widths; on a 2-core AMD EPYC (AVX2):

=========  ==================  ==================  ===============  ===============
phi rad/s  chatter pitch (V)   chatter yaw (V)     error RMS pitch  error RMS yaw
=========  ==================  ==================  ===============  ===============
TABLE
=========  ==================  ==================  ===============  ===============

(``voltage_chatter_rms``: RMS of u_k - u_{k-1}; error RMS over t >= ``metrics.error_t0``.) Below
phi = k dt / 2 the layer is narrower than one sample's switching can resolve and the voltage
switches between the limits of sat, the chattering of an ideal sliding mode.

Linear analysis (``twinrotor margins --controller smc``): the operating point is at rest on the
reference, sigma = 0, inside the boundary layer, where sat(sigma/phi) = sigma/phi is linear;
the margins are those of the loop linearised within the layer, i.e. of the linear law above
(valid while |sigma| < phi). The super-twisting term |sigma|^(1/2) has no derivative at sigma =
0 (its gain is unbounded there), so its loop has no linearisation at the operating point:
``margins`` refuses ``smc.kind = super-twisting`` in one line.
"""

from __future__ import annotations

import casadi as ca

from twinrotor.components import Param, Signal, axis_params, axis_signals, axis_states, register
from twinrotor.controllers.base import Scheme
from twinrotor.controllers.pid import feedforward
from twinrotor.errors import TwinrotorInputError

__all__ = ["SlidingMode", "SMC_PARAMS", "KINDS"]

#: The switching terms ``smc.kind`` selects.
KINDS = ("boundary", "super-twisting")

SMC_PARAMS = (
    Param("smc.kind", "boundary", "-", "switching term: boundary (k sat(sigma/phi)) or "
          "super-twisting (k1 |sigma|^(1/2) sign(sigma) + integral of k2 sign(sigma))",
          choices=KINDS, build=True),
    *axis_params("smc.lambda", 5.0, "1/s", "slope of the sliding surface sigma = e' + lambda e",
                 lo=0.0, lo_open=True, hi=1e4, tunable=True),
    *axis_params("smc.k", 15.0, "rad/s^2", "switching gain k (boundary), an acceleration: the "
                 "voltage is K^-1 J k", lo=0.0, hi=1e5, tunable=True),
    *axis_params("smc.phi", 0.1, "rad/s", "width of the boundary layer of sat(sigma/phi)",
                 lo=0.0, lo_open=True, hi=1e4, tunable=True),
    *axis_params("smc.k1", 15.0, "rad^(1/2)/s^(3/2)", "super-twisting gain of |sigma|^(1/2) "
                 "sign(sigma)", lo=0.0, hi=1e5, tunable=True),
    *axis_params("smc.k2", 110.0, "rad/s^3", "super-twisting gain of the integral of "
                 "sign(sigma)", lo=0.0, hi=1e6, tunable=True),
    Param("smc.k_ff", 1.0, "-", "gravity feed-forward gain of eq. (16): 1 on, 0 off", lo=0.0,
          hi=10.0),
)

_NO_LINEARISATION = (
    "smc.kind = super-twisting has no linearisation at the operating point (its term "
    "k1 |sigma|^(1/2) sign(sigma) has no derivative at sigma = 0): margins are defined for "
    "smc.kind = boundary, linear inside its boundary layer")


class SlidingMode(Scheme):
    """Sliding-mode control per axis with gravity feed-forward (module docstring)."""

    name = "smc"
    description = ("sliding-mode control per axis: equivalent control from the model + a "
                   "switching term (boundary layer or super-twisting), gravity feed-forward")
    params = SMC_PARAMS
    state = axis_states("w_st", "rad/s^2", "super-twisting integral term (0 with a boundary "
                        "layer)")
    internals = (*axis_signals("sigma", "rad/s", "sliding variable e' + lambda e"),
                 *axis_signals("a_sw", "rad/s^2", "switching term of the desired acceleration"),
                 Signal("u_ff", "V", "gravity feed-forward voltage (eq. 16)"))

    def step(self, ctx):
        kind = ctx.build("smc.kind")
        if ctx.analysis and kind == "super-twisting":
            raise TwinrotorInputError(_NO_LINEARISATION)
        y, rate = ctx.y[0:2], ctx.y[2:4]
        e, e_dot = ctx.e, -rate
        lam = ctx.param("smc.lambda")
        sigma = e_dot + lam * e
        if kind == "boundary":
            a_sw = ctx.param("smc.k") * ca.fmin(ca.fmax(sigma / ctx.param("smc.phi"), -1), 1)
            ctx.update("w_st", ca.DM.zeros(2))  # unused: a pole at z = 0, not a held 1
        else:
            sgn = ca.sign(sigma)
            w = ctx.state("w_st")
            a_sw = ctx.param("smc.k1") * ca.sqrt(ca.fabs(sigma)) * sgn + w
            ctx.update("w_st", w + ctx.dt * ctx.param("smc.k2") * sgn)
        a_d = lam * e_dot + a_sw
        damping = ca.vertcat(ctx.nom.field("D_p"), ctx.nom.field("D_y")) * rate
        u_ff = feedforward()(y[0], ctx.param("smc.k_ff"), ctx.nom.ff_gain)
        ctx.log("sigma", sigma)
        ctx.log("a_sw", a_sw)
        ctx.log("u_ff", u_ff)
        return ca.vertcat(u_ff, 0) + ca.mtimes(ctx.nom.Kinv, ctx.nom.J * a_d + damping)

    def design(self, config) -> dict:
        """The linear law inside the boundary layer (what ``twinrotor margins`` analyses)."""
        v = config.value
        if v("smc.kind") != "boundary":
            return {}
        out = {}
        for ax in ("pitch", "yaw"):
            lam, k, phi = v(f"smc.lambda_{ax}"), v(f"smc.k_{ax}"), v(f"smc.phi_{ax}")
            out[ax] = {"lambda_1_s": lam, "k_rad_s2": k, "phi_rad_s": phi,
                       "kp_rad_s2_per_rad": k * lam / phi, "kd_1_s": lam + k / phi,
                       "model_poles_rad_s": [-lam, -k / phi]}
        out["method"] = ("inside the boundary layer: a_d = (lambda + k/phi) e' + (k lambda/phi) e, "
                         "u = [u_ff, 0] + K^-1 (J a_d + D y')")
        return out


SMC_SCHEME = register(SlidingMode())
