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
1.5 times (at full switching the yaw asks K^-1 J k = 17 V, beyond its 15 V, only in the
reaching phase of the step). The PID of Table 4 has its pitch (yaw) loop crossover at 34 (20)
rad/s and closed-loop bandwidth 28 (19) rad/s, with slow dominant poles from its integral
(-2.4 and -0.7 rad/s pitch). Inside the layer the SMC's loop crosses over near lambda + k/phi
and its slow pole is -lambda. lambda = 5 1/s gives the step on the surface a time constant of
0.2 s (the 2 % band 0.8 s after reaching it; measured settling 0.85 / 0.75 s against the PID's
4.4 / 5.3 s); phi = 0.1 rad/s puts the layer's pole at k/phi = 150 rad/s: crossover 146 rad/s
(``margins``), four to eight times the PID's, inside the discrete limit k/phi < 2/dt = 2000
rad/s, with the pulse's error phi f/(J k lambda) = 0.67 deg on pitch. Without an integral, a
model error is a steady error too: on the +/-20 % Monte-Carlo plants of ``compare`` the
gravity mismatch leaves the error outside the 2 % band (no plant settles).

Chattering: the layer trades chatter for tracking. ``scripts/smc_chatter.py`` runs the paper's
pulse (30 s, the defaults otherwise, ideal sensors) for six widths on both axes; measured on a
2-core AMD EPYC (AVX2):

=========  =================  ===============  ===================  =================
phi rad/s  chatter pitch (V)  chatter yaw (V)  error RMS pitch deg  error RMS yaw deg
=========  =================  ===============  ===================  =================
1          0.0083             0.0270           3.034                4.111
0.3        0.0171             0.0470           0.926                1.248
0.1        0.0318             0.0820           0.308                0.416
0.03       0.0658             0.1642           0.092                0.125
0.01       0.1894             0.4718           0.032                0.042
0.003      11.06              19.93            0.052                0.040
=========  =================  ===============  ===================  =================

(``voltage_chatter_rms``: RMS of u_k - u_{k-1}; ``error_rms`` over t >= 1 s, after the step.)
Down to phi = 0.01 the error falls in proportion to phi and the chatter grows; below
phi = k dt / 2 = 0.0075 rad/s the layer's pole k/phi passes the discrete limit 2/dt, the
voltage switches between the limits of sat every sample (the chattering of an ideal sliding
mode) and the error no longer improves. For comparison the PID of Table 4 under the same pulse
chatters 0.016 / 0.028 V. On ``--rig quanser`` (50 ms rotor lag, encoders, the observer) the
default layer's pole, 150 rad/s, is beyond the lag: the linearised loop is unstable (largest
pole |z| = 1.0022) and the yaw chatters (1.4 V RMS, saturated 47 % of a 30 s pulse run); with
phi = 0.5 rad/s it is stable (pitch 15.5 dB / 55 deg) at 0.17 / 0.30 V chatter and 1.6 / 2.1
deg error RMS after t = 5 s (PID there: 0.23 / 0.24 V, 1.2 / 1.9 deg).

The super-twisting gains are not marked tunable: with the default ``boundary`` they have no
effect, and ``tune`` and ``compare --tune`` would spend evaluations on them. Its sign(sigma)
switches at sigma ~ 0 every few samples, so round-off decides the switching: the exact lanes
of the compiled loop reproduce the CasADi VM bit for bit, the default lanes (libmvec's sin and
cos) within 2e-7 (measured over 0.3 s) rather than 1e-12.

Linear analysis (``twinrotor margins --controller smc``): the operating point is at rest on the
reference, sigma = 0, inside the boundary layer, where sat(sigma/phi) = sigma/phi is linear;
the margins are those of the loop linearised within the layer, i.e. of the linear law above
(valid while |sigma| < phi). With the defaults the pitch loop has a phase margin of 87.5 deg at
146 rad/s; with the exact rates the law is a static feedback of the state, whose loop reaches
-180 deg only at the Nyquist frequency (L(-1) = -0.073): a gain margin of 22.8 dB there, which
``margins`` reports as infinite (it finds phase crossovers between grid points; a known
failure in ``tests/test_smc.py``). The super-twisting term |sigma|^(1/2) has no derivative at sigma =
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
                 "sign(sigma)", lo=0.0, hi=1e5),
    *axis_params("smc.k2", 110.0, "rad/s^3", "super-twisting gain of the integral of "
                 "sign(sigma)", lo=0.0, hi=1e6),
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
