"""Discrete parallel PID of one axis (eqs 13-15) and the pitch gravity feed-forward (eq. 16).

Pure steps written with CasADi SX operations: the same Function serves numeric calls,
composition into the closed loop (called with SX arguments it inlines) and code generation.

:class:`PIDPart` is the PID of both axes with the feed-forward as a part of a scheme
(:mod:`twinrotor.controllers.base`), with its parameters (group ``pid``, :data:`PID_PARAMS`);
:class:`TableGains` supplies it with the fixed gains of Table 4.

The derivative is a backward difference at the sampling period, filtered by a first-order lag of
time constant ``pid.d_filter`` (0 = no filter); it acts on the error (default, as eq. 14) or on
the measurement, or (``pid.derivative = estimate``) is minus the loop estimator's rate
(:mod:`twinrotor.controllers.estimators`; the references are steps, so de/dt = -dy/dt after
t = 0), through the same filter. The derivative memory starts from the initial error, so a step applied at t = 0
gives no derivative kick, like Simulink's Derivative block, whose first output is 0. The integral
is a forward sum of e dt. Anti-windup (``pid.anti_windup``) is off by default, as in the paper;
``on`` is conditional integration (the integral holds while the previous command saturated in
the direction of the error); ``back-calculation`` feeds the difference between the saturated and
the unsaturated command of this sample back into the integral with the tracking time constant
``pid.aw_tracking_*`` (:func:`back_calculation`: the whole command, feed-forward and AFC
included, saturated at the controller's model of the voltage limits). Either also holds the AFC's
inertia learning while its axis saturates (:mod:`twinrotor.controllers.afc`). With an I/O delay
(``sim.io_delay``) the command saturates as it reaches the plant, as it would have when computed
(the saturation has no memory): both act on the controller's own command, when it is computed.

``pid.r_ff`` > 0 adds a feed-forward of the reference's motion (:mod:`twinrotor.references`
gives r_dot and r_ddot): the voltages K^-1 (J r_ddot) that the controller's model needs for the
reference's acceleration, and Kd r_dot where the derivative acts on the measurement or the
estimate. Off (0) by default, which keeps every earlier result.
"""

from __future__ import annotations

import functools
import math

import casadi as ca

from twinrotor.components import Param, Signal, Size, axis_params, axis_signals, axis_states
from twinrotor.controllers.base import Part
from twinrotor.layout import AXIS_SUFFIXES

__all__ = ["NC_PID", "pid_step", "back_calculation", "feedforward", "PID_PARAMS",
           "SCHEDULE_PARAMS", "trim_model", "scheduled_gains", "schedule_grid", "schedule_table",
           "PIDPart", "TableGains"]

#: PID state per axis: [integral of e (rad s), previous derivative input (rad), filtered derivative (rad/s)]
NC_PID = 3


@functools.lru_cache(maxsize=None)
def pid_step() -> ca.Function:
    """``pid_step(c, e, y, gains, opts, sat, rate) -> (c_next, u, de)`` for one axis.

    c = [integral, previous derivative input, filtered derivative]; e = r - y (rad); y the
    measured angle (rad); gains = [Kp, Ki, Kd] (V/rad, V/(rad s), V s/rad); opts =
    [derivative mode (0 error, 1 measurement, 2 estimate), filter time constant (s),
    anti-windup (0 off, 1 conditional integration, 2 back-calculation: the integral here is the
    plain forward sum, :func:`back_calculation` corrects it), dt (s)]; sat = the sign (+1, -1) of
    the previous command if it saturated, else 0; rate the estimated rate of y (rad/s, read in
    mode 2).
    Returns the next state, the voltage u = Kp e + Ki int(e) + Kd de (V, eq. 14) and de (rad/s).
    """
    c = ca.SX.sym("c", NC_PID)
    e, y, rate = ca.SX.sym("e"), ca.SX.sym("y"), ca.SX.sym("rate")
    gains = ca.SX.sym("gains", 3)
    opts = ca.SX.sym("opts", 4)
    sat = ca.SX.sym("sat")
    kp, ki, kd = gains[0], gains[1], gains[2]
    mode, tf, aw, dt = opts[0], opts[1], opts[2], opts[3]
    # derivative input: the error, or minus the measurement (no kick on reference steps)
    s = ca.if_else(mode > 0.5, -y, e)
    # backward difference through a first-order lag tf: tf de' + de = ds/dt (backward Euler);
    # mode 2: the increment is -rate dt (the estimated rate)
    incr = ca.if_else(mode > 1.5, -rate * dt, s - c[1])
    de = (tf * c[2] + incr) / (tf + dt)
    # conditional integration (aw = 1): hold the integral while saturated in the direction of e
    hold = ca.logic_and(ca.logic_and(aw > 0.5, aw < 1.5), sat * e > 0)
    integral = c[0] + ca.if_else(hold, 0, e * dt)
    u = kp * e + ki * integral + kd * de
    return ca.Function("pid_step", [c, e, y, gains, opts, sat, rate],
                       [ca.vertcat(integral, s, de), u, de],
                       ["c", "e", "y", "gains", "opts", "sat", "rate"], ["c_next", "u", "de"])


@functools.lru_cache(maxsize=None)
def back_calculation() -> ca.Function:
    """``back_calculation(ie, e, v, u_max, gains, tt, dt) -> ie_next`` for one axis: the integral's
    next value under back-calculation anti-windup (Astrom and Hagglund, *Advanced PID Control*,
    2006, sec. 3.5): the integral term I = Ki int(e) obeys I' = Ki e + (u - v) / T_t, v the whole
    command (V) of this sample, u = v saturated at +/- ``u_max`` (the controller's model of the
    voltage limit, V), so

        ie_next = ie + dt (e + (u - v) / (Ki T_t))   (forward Euler, as the plain integral).

    gains = [Kp, Ki, Kd]; the tracking time constant T_t = ``tt`` (s) where > 0, else the rule
    T_t = sqrt(T_i T_d) = sqrt(Kd / Ki) (T_i = Kp / Ki where Kd = 0), at least dt. Without an
    integral (Ki <= 0) the correction is 0.
    """
    ie, e, v, u_max, tt, dt = (ca.SX.sym(n) for n in ("ie", "e", "v", "u_max", "tt", "dt"))
    gains = ca.SX.sym("gains", 3)
    kp, ki, kd = gains[0], gains[1], gains[2]
    ki_pos = ca.fmax(ki, 1e-300)
    rule = ca.if_else(kd > 0, ca.sqrt(ca.fmax(kd, 0) / ki_pos), kp / ki_pos)
    t_t = ca.fmax(ca.if_else(tt > 0, tt, rule), dt)
    u = ca.fmin(ca.fmax(v, -u_max), u_max)
    corr = ca.if_else(ki > 0, (u - v) / (ki_pos * t_t), 0)
    return ca.Function("back_calculation", [ie, e, v, u_max, gains, tt, dt],
                       [ie + dt * (e + corr)],
                       ["ie", "e", "v", "u_max", "gains", "tt", "dt"], ["ie_next"])


@functools.lru_cache(maxsize=None)
def feedforward() -> ca.Function:
    """``feedforward(theta, k_ff, ff_gain) -> u_ff``: eq. (16), u_ff = k_ff m g l_cm cos(theta) / K_pp.

    ``ff_gain`` = m g l_cm / K_pp (V) of the controller's model of the plant.
    """
    theta, k_ff, ff_gain = ca.SX.sym("theta"), ca.SX.sym("k_ff"), ca.SX.sym("ff_gain")
    return ca.Function("feedforward", [theta, k_ff, ff_gain], [k_ff * ff_gain * ca.cos(theta)],
                       ["theta", "k_ff", "ff_gain"], ["u_ff"])


#: The PID's parameters (group ``pid``): Table 4's gains in volts per radian of error.
PID_PARAMS = (
    *axis_params("pid.kp", (55.0, 65.0), "V/rad", "proportional gain (Table 4)", lo=0.0, hi=1e5,
                 tunable=True),
    *axis_params("pid.ki", (30.0, 35.0), "V/(rad s)", "integral gain (Table 4)", lo=0.0, hi=1e5,
                 tunable=True),
    *axis_params("pid.kd", (15.0, 25.0), "V s/rad", "derivative gain (Table 4)", lo=0.0, hi=1e5,
                 tunable=True),
    Param("pid.k_ff", 1.0, "-", "gravity feed-forward gain of eq. (16): 1 on, 0 off", lo=0.0,
          hi=10.0),
    Param("pid.derivative", "error", "-", "derivative: backward difference of the error or of "
          "the measurement, or the estimator's rate (estimate)",
          choices=("error", "measurement", "estimate")),
    Param("pid.d_filter", 0.0, "s", "time constant of the derivative's low-pass filter (0 = none)",
          lo=0.0, hi=100.0),
    Param("pid.anti_windup", "off", "-", "anti-windup of the integrators: off, on (conditional "
          "integration: the integral holds while the command saturates in the error's "
          "direction), back-calculation (the integral tracks the saturated command with time "
          "constant pid.aw_tracking_*); on and back-calculation also hold the AFC's inertia "
          "learning while saturated", choices=("off", "on", "back-calculation")),
    *axis_params("pid.aw_tracking", 0.0, "s", "tracking time constant of back-calculation "
                 "(0 = sqrt(Ti Td) = sqrt(Kd / Ki) of the gains in use)", lo=0.0, hi=1e3),
    Param("pid.r_ff", 0.0, "-", "gain of the feed-forward of the reference's motion, K^-1 "
          "(J r_ddot) + Kd r_dot where the derivative does not see r (0 = off)", lo=0.0, hi=10.0),
)


#: The gain schedule's parameters (group ``pid``; read by :class:`TableGains`).
SCHEDULE_PARAMS = (
    Param("pid.schedule", "off", "-", "gain scheduling over the pitch: off (Table 4's gains), "
          "pitch (the gains designed at a grid of pitch trims, interpolated on the measured "
          "pitch)", choices=("off", "pitch"), build=True),
    Param("pid.schedule_points", 9, "-", "trims of the schedule's grid, evenly over +/- "
          "plant.theta_max", integer=True, lo=2, hi=41, build=True,
          why="each point is one more design in the generated step"),
    Param("pid.schedule_ref", 0.0, "rad", "the pitch trim at which Table 4's gains are the "
          "design; the schedule keeps their closed-loop poles at every trim",
          lo=-math.pi / 2, hi=math.pi / 2),
)


def trim_model(theta, nom, k_ff):
    """The controller's model of each axis linearised at rest at pitch ``theta`` (eqs 7-8, the
    other axis at rest, the cross gains left out: the PID is decentralised): ``(J, D, K, k)``
    per axis (pitch, yaw), J delta'' + D delta' + k delta = K delta u, with the stiffness k of
    gravity less the feed-forward's share (eq. 16 with gain ``k_ff`` cancels it), k_pitch =
    (k_ff - 1) m_h g l_cm sin(theta), k_yaw = 0. ``nom(name)`` reads a field of the model;
    numbers or SX alike."""
    ml2 = nom("m_h") * nom("l_cm") ** 2
    mgl = nom("m_h") * nom("g") * nom("l_cm")
    c = ca.cos(theta)
    J = (nom("J_p") + ml2, nom("J_y") + ml2 * c * c)
    k = ((k_ff - 1) * mgl * ca.sin(theta), 0)
    return J, (nom("D_p"), nom("D_y")), (nom("K_pp"), nom("K_yy")), k


def scheduled_gains(model, model_ref, gains_ref):
    """The PID gains ``(kp, ki, kd)`` of one axis at a trim whose linearised model is ``model`` =
    (J, D, K, k) that give the closed-loop characteristic polynomial J s^3 + (D + K Kd) s^2 +
    (k + K Kp) s + K Ki the roots that ``gains_ref`` = (Kp0, Ki0, Kd0) give at the reference
    trim's model ``model_ref``: the polynomial there times J / J_ref, so

        K Kd = r (D + K Kd0) - D,   K Kp = r (k_ref + K Kp0) - k,   Ki = r Ki0,   r = J / J_ref,

    (the same damping model at both trims), Kp and Kd at least 0. Numbers or SX alike."""
    J, D, K, k = model
    J0, D0, K0, k0 = model_ref
    kp0, ki0, kd0 = gains_ref
    r = J / J0
    kd = ca.fmax((r * (D0 + K0 * kd0) - D) / K, 0)
    kp = ca.fmax((r * (k0 + K0 * kp0) - k) / K, 0)
    return kp, r * K0 * ki0 / K, kd


def schedule_grid(theta_max, n: int):
    """The schedule's trims: ``n`` pitch angles evenly over [-theta_max, theta_max]."""
    return [-theta_max + 2 * theta_max * i / (n - 1) for i in range(n)]


def schedule_table(config):
    """The schedule of ``config`` as numbers: ``{"trims_rad": [...], "kp": [[pitch...],
    [yaw...]], "ki": ..., "kd": ...}`` (the designs :class:`TableGains` interpolates)."""
    nom = lambda n: getattr(config.plant, n)  # noqa: E731
    k_ff = config.value("pid.k_ff")
    ref = trim_model(config.value("pid.schedule_ref"), nom, k_ff)
    g0 = [[config.value(f"pid.{g}_{ax}") for g in ("kp", "ki", "kd")] for ax in ("pitch", "yaw")]
    trims = schedule_grid(config.plant.theta_max, config.value("pid.schedule_points"))
    out = {"trims_rad": trims, "kp": [[], []], "ki": [[], []], "kd": [[], []]}
    for th in trims:
        m = trim_model(th, nom, k_ff)
        for i in range(2):
            g = scheduled_gains(tuple(x[i] for x in m), tuple(x[i] for x in ref), g0[i])
            for name, v in zip(("kp", "ki", "kd"), g):
                out[name][i].append(float(v))
    return out


class TableGains(Part):
    """The fixed gains ``pid.kp_*``, ``pid.ki_*``, ``pid.kd_*`` (Table 4), or (``pid.schedule =
    pitch``) the gains designed at a grid of pitch trims and interpolated on the measured pitch.

    The schedule's design at each trim (:func:`scheduled_gains`) places the closed-loop poles of
    the controller's model linearised there (:func:`trim_model`) where Table 4's gains place
    them at ``pid.schedule_ref``: the yaw's inertia changes with cos^2 of the pitch (by 22 % over
    the range) and, without the feed-forward, gravity's stiffness with its sine. The grid has
    ``pid.schedule_points`` trims over +/- ``plant.theta_max``; between them the gains are
    interpolated linearly in the measured pitch (held at the ends). The linear analysis holds
    the scheduled gains at their operating values (``pid.schedule.kp``, ...), and ``twinrotor
    margins`` reports the margins at every trim of the grid.
    """

    params = SCHEDULE_PARAMS

    def gains(self, ctx):
        """``(kp, ki, kd)``, each a 2-vector (pitch, yaw)."""
        kp0, ki0, kd0 = ctx.param("pid.kp"), ctx.param("pid.ki"), ctx.param("pid.kd")
        if ctx.build("pid.schedule") == "off":
            return kp0, ki0, kd0
        nom, k_ff = ctx.nom.field, ctx.param("pid.k_ff")
        ref = trim_model(ctx.param("pid.schedule_ref"), nom, k_ff)
        tmax = nom("theta_max")
        n = int(ctx.build("pid.schedule_points"))
        th = ca.fmin(ca.fmax(ctx.y[0], -tmax), tmax)
        step = 2 * tmax / (n - 1)
        out = [[ca.SX(0), ca.SX(0)] for _ in range(3)]
        for th_i in schedule_grid(tmax, n):
            w = ca.fmax(1 - ca.fabs(th - th_i) / step, 0)  # the linear interpolation's hat
            m = trim_model(th_i, nom, k_ff)
            for i in range(2):
                g = scheduled_gains(tuple(x[i] for x in m), tuple(x[i] for x in ref),
                                    (kp0[i], ki0[i], kd0[i]))
                for j in range(3):
                    out[j][i] = out[j][i] + w * g[j]
        return tuple(ctx.hold(ca.vertcat(*out[j]), f"pid.schedule.{name}")
                     for j, name in enumerate(("kp", "ki", "kd")))

    def generated_size(self, build):
        """The schedule's designs and interpolation: about 65 operations per trim of its grid
        (driver ``pid.schedule_points``); nothing with the schedule off."""
        if dict(build).get("pid.schedule", "off") == "off":
            return ()
        return (Size(65 * int(dict(build).get("pid.schedule_points", 9)) + 20,
                     driver="pid.schedule_points"),)

    def schedule_trims(self, config):
        """The trims of the schedule's grid (rad); none without a schedule."""
        if config.value("pid.schedule") == "off":
            return ()
        return tuple(schedule_grid(config.plant.theta_max, config.value("pid.schedule_points")))

    def design(self, config):
        """The schedule's designs (:func:`schedule_table`, the trims in degrees) where on."""
        if config.value("pid.schedule") == "off":
            return {}
        t = schedule_table(config)
        return {"gain_schedule": {"trims_deg": [math.degrees(x) for x in t.pop("trims_rad")],
                                  "reference_trim_deg": math.degrees(
                                      config.value("pid.schedule_ref")),
                                  "method": "PID gains placing the closed-loop poles of the "
                                            "model linearised at each trim where Table 4's "
                                            "place them at the reference trim; linear in the "
                                            "measured pitch between trims",
                                  **{k: v for k, v in t.items()}}}


class PIDPart(Part):
    """Parallel PID per axis (eq. 13) with the pitch gravity feed-forward (eq. 16).

    State per axis: the integral of e (``ie``), the previous derivative input (``ds``), the
    filtered derivative (``df``) and the previous error (``e_prev``, also read by the learning law
    and the self-tuner).
    """

    params = PID_PARAMS
    state = (*axis_states("ie", "rad s", "integral of the error"),
             *axis_states("ds", "rad", "previous derivative input (error, or minus the angle)"),
             *axis_states("df", "rad/s", "filtered derivative"),
             *axis_states("e_prev", "rad", "previous error"),
             *axis_states("u_pid_hold", "V", "PID voltage held over the substeps of a sample"))
    internals = (*axis_signals("u_pid", "V", "PID voltage"),
                 Signal("u_ff", "V", "gravity feed-forward voltage (eq. 16)"))

    def init(self, ctx):
        mode = ctx.param("pid.derivative")
        ctx.set("ds", ca.if_else(mode > 0.5, -ctx.y0[:2], ctx.e0))
        ctx.set("e_prev", ctx.e0)

    def step(self, ctx, kp, ki, kd):
        """The PID voltages (2-vector, V) for gains ``kp, ki, kd`` (2-vectors). The scheme then
        calls :meth:`anti_windup` with its whole command."""
        opts = ca.vertcat(ctx.param("pid.derivative"), ctx.param("pid.d_filter"),
                          ctx.param("pid.anti_windup"), ctx.dt)
        pid = pid_step()
        ie, ds, df = ctx.state("ie"), ctx.state("ds"), ctx.state("df")
        nxt, u = [], []
        for i in range(2):
            cn, ui, _ = pid(ca.vertcat(ie[i], ds[i], df[i]), ctx.e[i], ctx.y[i],
                            ca.vertcat(kp[i], ki[i], kd[i]), opts, ctx.sat[i], ctx.y[2 + i])
            nxt.append(cn)
            u.append(ui)
        # the PID runs at the sampling period: with substeps its state and voltage are held
        ctx.update_slow("ie", ca.vertcat(nxt[0][0], nxt[1][0]))
        ctx.update_slow("ds", ca.vertcat(nxt[0][1], nxt[1][1]))
        ctx.update_slow("df", ca.vertcat(nxt[0][2], nxt[1][2]))
        ctx.update_slow("e_prev", ctx.e)
        u_pid = ctx.held("u_pid_hold", ca.vertcat(*u) + self.reference_feedforward(ctx, kd))
        ctx.log("u_pid", u_pid)
        return u_pid

    def anti_windup(self, ctx, kp, ki, kd, u_cmd):
        """With ``pid.anti_windup = back-calculation``, the integral's next value from the whole
        command ``u_cmd`` of this sample (2-vector, V; the PID's, the feed-forward's and the
        AFC's) saturated at the controller's model of the voltage limits
        (:func:`back_calculation`); the other modes keep :meth:`step`'s."""
        aw, bc = ctx.param("pid.anti_windup"), back_calculation()
        u_max = ca.vertcat(ctx.nom.field("u_p_max"), ctx.nom.field("u_y_max"))
        tt = ctx.param("pid.aw_tracking")
        ie = ctx.state("ie")
        nxt = [bc(ie[i], ctx.e[i], u_cmd[i], u_max[i], ca.vertcat(kp[i], ki[i], kd[i]), tt[i],
                  ctx.dt) for i in range(2)]
        planned = ca.vertcat(*[ctx.next["ie" + a] for a in AXIS_SUFFIXES])  # step's
        ctx.update_slow("ie", ca.if_else(aw > 1.5, ca.vertcat(*nxt), planned))

    @staticmethod
    def reference_feedforward(ctx, kd):
        """``pid.r_ff`` times the voltages that the reference's motion needs (V, 2-vector): the
        controller's model's torque K^-1 (J r_ddot), and Kd r_dot where the derivative acts on the
        measurement or the estimate (on the error, its difference already holds r's change)."""
        mode = ctx.param("pid.derivative")
        vel = ca.if_else(mode > 0.5, kd * ctx.r_dot, ca.DM.zeros(2))
        acc = ca.mtimes(ctx.nom.Kinv, ctx.nom.J * ctx.r_ddot)
        return ctx.param("pid.r_ff") * (vel + acc)

    def feedforward(self, ctx):
        """u_ff (V) of eq. (16) at the measured pitch."""
        u_ff = feedforward()(ctx.y[0], ctx.param("pid.k_ff"), ctx.nom.ff_gain)
        ctx.log("u_ff", u_ff)
        return u_ff
