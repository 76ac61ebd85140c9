"""Active force control (Hewit and Burdess 1981; eqs 17-21) and the iterative learning of its
estimated inertia (PD-type, eqs 22-24).

Pure steps written with CasADi SX operations (:func:`afc_estimate`, :func:`il_update`), and the
parts that schemes are composed from (:mod:`twinrotor.controllers.base`):

- :class:`AFCPart`: the estimated disturbance D' = T' - IN alpha' (eq. 20) formed from the
  measured actuator torque T' and the measured angular acceleration alpha'. Their timing is
  ``afc.delay``: 1 (default) takes T' of the previous sample and alpha' as the backward
  difference of the measured rates over the previous sample (both one sample old, what a
  sampled controller can measure); 0 takes this sample's torque and acceleration, those the
  command itself causes, as a continuous-time block diagram with an algebraic loop computes
  them (Simulink's algebraic-loop solver; the acceleration taken at the integrator's input): the
  closed loop solves that algebraic equation exactly in every step
  (:mod:`twinrotor.closed_loop`). That is a non-causal reference, not a controller: solved,
  alpha = T_pid / IN exactly, so the disturbance vanishes whatever IN is; the reports show it
  as a bound and leave it out of every count and verdict. ``afc.substeps`` = N runs the AFC N times per sample of the
  PID, with the plant integrated at dt / N (the PID and the learning law keep their sample). Q* = WF D' is added to the PID's torque demand and mapped to
  voltages through the inverse of the controller's thrust-gain matrix. The estimate contains the
  gravity torque m g l cos(theta), which the pitch feed-forward also supplies: with
  ``afc.ff_in_estimate`` = 0 (default) the feed-forward torque of the previous sample is
  subtracted from T', so gravity is compensated once; with 1, T' is the whole measured torque
  and the PID's integral absorbs the excess. Parameters: group ``afc`` (:data:`AFC_PARAMS`).
- the inertia estimators IN: :class:`FixedInertia` (the configured estimate) and
  :class:`LearntInertia` (eq. 24, group ``il``); the fuzzy one is
  :class:`twinrotor.controllers.fuzzy.FuzzyInertia`.

The measured torque T' (``afc.torque``, for ``afc.delay = 1``): ``true`` (default) is what a
torque sensor on the real rotors would read, the true thrust gains times the thrust of the
previous sample (an idealisation: the rig has no torque sensor); ``command`` is the controller's
model of it, K_nom times the voltages applied in the previous sample; ``model`` passes those
voltages through the controller's model of the rotor lag, a first-order lag of time constant
tau discretised exactly (v_k = a v_{k-1} + (1 - a) u_{k-1}, a = exp(-h / tau)), then K_nom. The
time constant follows the plant in use: ``afc.lag_model_*`` = 0 (default) takes the
configuration's ``actuator.tau_*`` (the rotor lag the simulation integrates, or the identified
one of ``--config DIR/identified.toml``); a value > 0 sets the model's own, e.g. to study a
wrong model (:func:`lag_model_tau`). The voltages are those applied, after the saturation: in
saturation T' is the torque the rotors give, not the one the controller asked for, and the
AFC's estimate does not wind up. With an I/O delay of d samples (``sim.io_delay``) the voltage the
plant held over the previous sample is the controller's own command of d samples before the
previous one: the AFC keeps its last d commands and feed-forward voltages
(:meth:`AFCPart.loop_state`), and T' (``command``, ``model``) and the feed-forward torque it
subtracts are those of the held command, which the measured acceleration answers. The
acceleration alpha' is the loop estimator's (:mod:`twinrotor.controllers.
estimators`; by default the backward difference of the exact rates).

The configured estimate (:func:`inertia_estimates`) defaults to the crude J_p, J_y of Table 3
(the rotational inertias alone, without the m_h l_cm^2 term of the centre of mass): 0.0384 and
0.0432 kg m^2, about 44 % and 47 % of the model's effective inertias at theta = 0.
``afc.inertia_scale`` > 0 replaces it by that fraction of the model's effective inertias (eqs
7-8 at the initial pitch ``sim.theta0``); ``afc.inertia_pitch``/``afc.inertia_yaw`` > 0 set IN in
kg m^2 directly (they win over both).

The learning law runs one iteration per sample: IN_{k+1} = IN_k + phi e_k + psi (e_k - e_{k-1})
/ dt per axis, e the tracking error in radians, IN clamped to [in_min, in_max] times the model's
effective inertia; learning on an axis stops for good once |e| < ``il.stop_error`` (or after
``il.stop_time``), and it pauses while the axis's previous command saturated when anti-windup is
on (``pid.anti_windup`` on or back-calculation). phi and psi are per-sample gains: the learning
rate per second is phi / dt.
With phi = 0 the D term telescopes to IN_k = IN_0 + (psi / dt)(e_k - e_0) while learning is on.
The paper leaves open whether an "iteration" is a sample or a repeated trial; it is a sample
here (the learning acts within the one 30 s run the paper reports). The trial reading amounts to
searching a constant IN over runs, which ``twinrotor sweep --axis afc.inertia_scale=...`` does.
"""

from __future__ import annotations

import functools

import math

import casadi as ca
import numpy as np

from twinrotor.components import Derived, Param, Size, State, axis_params, axis_signals, axis_states
from twinrotor.controllers.base import Part
from twinrotor.controllers.pid import feedforward
from twinrotor.errors import TwinrotorInputError

__all__ = ["afc_estimate", "il_update", "inertia_estimates", "lag_model_tau", "AFC_PARAMS",
           "IL_PARAMS", "AFCPart", "FixedInertia", "LearntInertia"]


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


def inertia_estimates(config) -> np.ndarray:
    """The AFC's configured IN (kg m^2) for pitch and yaw (module docstring)."""
    J = config.plant.inertia(config.value("sim.theta0"))
    est = np.array([config.plant.J_p, config.plant.J_y])
    scale = config.value("afc.inertia_scale")
    if scale > 0:
        est = scale * J
    if config.value("afc.inertia_pitch") > 0:
        est[0] = config.value("afc.inertia_pitch")
    if config.value("afc.inertia_yaw") > 0:
        est[1] = config.value("afc.inertia_yaw")
    return est


#: The AFC's parameters (group ``afc``).
AFC_PARAMS = (
    *axis_params("afc.weight", 1.0, "-", "weighting function WF (eq. 19)", lo=-100.0,
                 hi=100.0, tunable=True, tune_range=(0.02, 1.0)),
    Param("afc.inertia_scale", 0.0, "-", "IN as a fraction of the model's effective inertia "
          "(0 = use the crude estimate J_p, J_y)", lo=0.0, hi=100.0, tunable=True),
    Param("afc.inertia_pitch", 0.0, "kg m^2", "IN for pitch, explicit (0 = from inertia_scale or crude)",
          lo=0.0, hi=1e3),
    Param("afc.inertia_yaw", 0.0, "kg m^2", "IN for yaw, explicit (0 = from inertia_scale or crude)",
          lo=0.0, hi=1e3),
    Param("afc.ff_in_estimate", 0.0, "-", "1: the feed-forward torque stays in T' (gravity "
          "compensated twice); 0: subtracted from T'", lo=0.0, hi=1.0),
    Param("afc.delay", 1, "samples", "age of the AFC's measurements: 1 = the previous sample's "
          "torque and rate difference; 0 = this sample's, a NON-CAUSAL bound (the algebraic loop "
          "solved through the plant model: the disturbance vanishes whatever IN; not a "
          "controller a rig can run)",
          integer=True, lo=0, hi=1, build=True),
    Param("afc.substeps", 1, "-", "the AFC runs this many times per sample of the PID (the plant "
          "integrated at dt / substeps)", integer=True, lo=1, hi=50, build=True,
          why="each substep is one more RK4 step in the generated loop"),
    Param("afc.torque", "true", "-", "the AFC's T': true (a torque sensor on the rotors, an "
          "idealisation), command (K_nom times the applied voltages), model (through the "
          "controller's model of the rotor lag)", choices=("true", "command", "model")),
    *axis_params("afc.lag_model", 0.0, "s", "time constant of the controller's model of the "
                 "rotor lag (afc.torque = model); 0 = the configuration's actuator.tau_*",
                 lo=0.0, hi=10.0),
)


def lag_model_tau(config) -> tuple[float, float]:
    """The time constants (s, pitch and yaw) of the controller's model of the rotor lag:
    ``afc.lag_model_*`` where set (> 0), else the configuration's ``actuator.tau_*`` (module
    docstring)."""
    out = []
    for ax in ("pitch", "yaw"):
        tau = config.value(f"afc.lag_model_{ax}")
        out.append(float(tau) if tau > 0 else float(config.value(f"actuator.tau_{ax}")))
    return out[0], out[1]


def _lag_coefficient(axis, config):
    """exp(-h / tau), tau of :func:`lag_model_tau`, h the AFC's (sub)sample: computed once, not
    in every step."""
    h = config.value("sim.dt") / config.value("afc.substeps")
    return math.exp(-h / lag_model_tau(config)[("pitch", "yaw").index(axis)])


#: The coefficient of the controller's model of the rotor lag, per axis.
AFC_LAG_DERIVED = tuple(Derived(f"afc.lag_a_{ax}", "-", "exp(-h / tau), tau the model's rotor "
                                f"lag, {ax}", functools.partial(_lag_coefficient, ax))
                        for ax in ("pitch", "yaw"))

#: The configured IN as entries of P (kg m^2).
AFC_DERIVED = (
    Derived("afc.in_pitch", "kg m^2", "configured IN, pitch", lambda c: inertia_estimates(c)[0]),
    Derived("afc.in_yaw", "kg m^2", "configured IN, yaw", lambda c: inertia_estimates(c)[1]),
)

#: The learning law's parameters (group ``il``).
IL_PARAMS = (
    Param("il.phi_pitch", 2e-4, "kg m^2/rad", "P learning parameter, pitch (per sample)",
          lo=-1.0, hi=1.0),
    Param("il.psi_pitch", 1e-6, "kg m^2 s/rad", "D learning parameter, pitch (per sample)",
          lo=-1.0, hi=1.0),
    Param("il.phi_yaw", 2e-4, "kg m^2/rad", "P learning parameter, yaw (per sample)",
          lo=-1.0, hi=1.0),
    Param("il.psi_yaw", 1e-6, "kg m^2 s/rad", "D learning parameter, yaw (per sample)",
          lo=-1.0, hi=1.0),
    Param("il.stop_error", math.radians(0.4), "rad", "learning stops once |e| is below this",
          lo=0.0, lo_open=True, hi=10.0),
    Param("il.stop_time", 30.0, "s", "learning stops at this time at the latest", lo=0.0,
          hi=1e6),
    Param("il.in_min", 0.2, "-", "lower bound of IN as a fraction of the model's effective inertia",
          lo=0.0, hi=100.0),
    Param("il.in_max", 1.5, "-", "upper bound of IN as a fraction of the model's effective inertia",
          lo=1e-3, hi=100.0),
)


class FixedInertia(Part):
    """IN = the configured estimate (:func:`inertia_estimates`)."""

    derived = AFC_DERIVED

    def value(self, ctx):
        """IN (2-vector, kg m^2)."""
        return ctx.param("afc.in")

    def update(self, ctx, tau=None, alpha=None, torque=None, saturated=None):
        """No learning."""


class LearntInertia(Part):
    """IN learnt per sample by the PD-type law of eq. (24), from the configured estimate.

    The learnt IN and the learning flags are frozen states: the linear analysis holds them at
    their initial values (learning stopped). With anti-windup (``pid.anti_windup`` not off) the
    learning pauses on an axis while its previous command saturated.
    """

    params = IL_PARAMS
    derived = AFC_DERIVED
    state = (*axis_states("IN", "kg m^2", "learnt inertia", frozen=True),
             *axis_states("il_on", "-", "learning still on (1) or stopped for good (0)", init=1.0,
                          frozen=True))

    def init(self, ctx):
        ctx.set("IN", ctx.param("afc.in"))

    def value(self, ctx):
        return ctx.state("IN")

    def update(self, ctx, tau=None, alpha=None, torque=None, saturated=None):
        """Next IN and learning flags (eq. 24); ``saturated`` (2 flags) whether the command the
        plant held over the previous sample saturated (default ``ctx.sat``)."""
        ilf = il_update()
        IN, on, e, e_prev = ctx.state("IN"), ctx.state("il_on"), ctx.e, ctx.state("e_prev")
        lims = ca.vertcat(ctx.param("il.in_min"), ctx.param("il.in_max"))
        # anti-windup (pid.anti_windup on or back-calculation): no learning while the axis's
        # previous command saturated (its error is then the saturation's, not the inertia's)
        sat = ctx.sat if saturated is None else saturated
        paused = ca.logic_and(ctx.param("pid.anti_windup") > 0.5, sat != 0)
        nxt = []
        for i, ax in enumerate(("pitch", "yaw")):
            g = ca.vertcat(ctx.param(f"il.phi_{ax}"), ctx.param(f"il.psi_{ax}"),
                           ctx.param("il.stop_error"), ctx.param("il.stop_time"))
            n_IN, n_on = ilf(IN[i], on[i], e[i], e_prev[i], ctx.t, g, ctx.nom.J[i] * lims, ctx.dt)
            nxt.append((ca.if_else(paused[i], IN[i], n_IN), ca.if_else(paused[i], on[i], n_on)))
        ctx.update_slow("IN", ca.vertcat(nxt[0][0], nxt[1][0]))  # one iteration per PID sample
        ctx.update_slow("il_on", ca.vertcat(nxt[0][1], nxt[1][1]))

    def check(self, v):
        if not v["il.in_min"] <= v["il.in_max"]:
            raise TwinrotorInputError("il.in_min must not exceed il.in_max")


class AFCPart(Part):
    """Active force control with an inertia estimator (module docstring).

    State: the rates of the previous sample (``w_prev``) and the feed-forward voltage of the
    previous sample (``u_ff_prev``). The IN it uses is held by the linear analysis under the name
    ``afc.IN`` (the stability range in IN/J varies it).
    """

    def __init__(self, inertia=None):
        self.inertia = inertia or FixedInertia()
        self.params = AFC_PARAMS + tuple(self.inertia.params)
        self.derived = AFC_LAG_DERIVED + tuple(self.inertia.derived)
        self.state = (State("u_ff_prev", "V", "feed-forward voltage of the previous sample"),
                      *axis_states("v_model", "V", "the controller's model of the thrust voltage "
                                   "(afc.torque = model)"),
                      *self.inertia.state)
        self.internals = (*axis_signals("IN", "kg m^2", "estimated inertia used by the AFC"),
                          *axis_signals("dest", "N m", "estimated disturbance D' (eq. 20)"),
                          *axis_signals("u_afc", "V", "AFC voltage K^-1 Q*"),
                          *self.inertia.internals)

    def generated_size(self, build):
        """The AFC's estimate and update (about 100 operations), and its inertia estimator's."""
        return (Size(200),) + tuple(self.inertia.generated_size(build) if self.inertia else ())

    def loop_state(self, build) -> tuple:
        """The states of a loop with I/O delay d = ``sim.io_delay`` > 0: the commands and
        feed-forward voltages of the last d samples on their way to the plant (the controller's
        own copy of them: its T' is the torque of the voltage the plant holds)."""
        d = int(dict(build).get("sim.io_delay", 0))
        return tuple(x for i in range(1, d + 1) for x in (
            *axis_states(f"u_sent{i}", "V", f"the command of {i} samples before the previous one"),
            State(f"u_ff_sent{i}", "V", f"the feed-forward of {i} samples before the previous one")))

    def init(self, ctx, u_ff0):
        ctx.set("u_ff_prev", u_ff0)
        ctx.set("v_model", initial_voltages(ctx))
        for i in range(1, _io_delay(ctx) + 1):  # before t = 0 the trim's, as the loop's chain
            ctx.set(f"u_sent{i}", initial_voltages(ctx))
            ctx.set(f"u_ff_sent{i}", u_ff0)
        self.inertia.init(ctx)

    def step(self, ctx, u_ff):
        """The AFC voltages (2-vector, V); ``u_ff`` the feed-forward of this sample (V)."""
        IN = ctx.hold(self.inertia.value(ctx), "afc.IN")
        # the command the plant held over the previous sample and its feed-forward: with an I/O
        # delay of d samples the controller's own of d samples before the previous one
        d = _io_delay(ctx)
        u_held, ff_held = ctx.u_prev, ctx.state("u_ff_prev")
        if d:
            u_held, ff_held = ctx.state(f"u_sent{d}"), ctx.state(f"u_ff_sent{d}")
            for i in range(d, 1, -1):
                ctx.update(f"u_sent{i}", ctx.state(f"u_sent{i - 1}"))
                ctx.update(f"u_ff_sent{i}", ctx.state(f"u_ff_sent{i - 1}"))
            ctx.update("u_sent1", ctx.u_prev)
            ctx.update("u_ff_sent1", ctx.state("u_ff_prev"))
        # the controller's model of the thrust voltages (afc.torque = model)
        a = ctx.param("afc.lag_a")
        v_model = a * ctx.state("v_model") + (1 - a) * u_held
        ctx.update("v_model", v_model)
        if ctx.build("afc.delay") == 0:  # this sample's torque and acceleration (algebraic loop)
            alpha_meas, tau, u_ff_used = ctx.alpha_now, ctx.tau_now, u_ff
        else:  # one (sub)sample old
            alpha_meas = ctx.alpha
            src = ctx.param("afc.torque")
            tau = ca.if_else(src > 1.5, ca.mtimes(ctx.nom.K, v_model),
                             ca.if_else(src > 0.5, ca.mtimes(ctx.nom.K, u_held), ctx.tau_meas))
            u_ff_used = ff_held
        ff_torque = ca.mtimes(ctx.nom.K, ca.vertcat(u_ff_used, 0))
        tau_afc = tau - (1 - ctx.param("afc.ff_in_estimate")) * ff_torque
        _, d_est = afc_estimate()(tau_afc, alpha_meas, IN, ctx.param("afc.weight"))
        d_used = self.shape(ctx, d_est)
        q_star = ctx.param("afc.weight") * d_used  # eq. (19)
        # what the AFC measured, for estimators: T' less the feed-forward, alpha', the whole T',
        # and whether the command the plant held saturated (the controller's model of the limits)
        u_max = ca.vertcat(ctx.nom.field("u_p_max"), ctx.nom.field("u_y_max"))
        held_sat = ctx.sat if not d else ca.fabs(u_held) >= u_max
        self.inertia.update(ctx, tau_afc, alpha_meas, tau, saturated=held_sat)
        ctx.update("u_ff_prev", u_ff)
        u_afc = ca.mtimes(ctx.nom.Kinv, q_star)
        ctx.log("IN", IN)
        ctx.log("dest", d_est)
        ctx.log("u_afc", u_afc)
        return u_afc

    def shape(self, ctx, d_est):
        """The estimate the AFC feeds back (eq. 19 uses D' itself; a disturbance observer
        filters it, :mod:`twinrotor.controllers.dob`)."""
        return d_est

    def check(self, v):
        self.inertia.check(v)
        if v["afc.delay"] == 0 and v["afc.torque"] != "true":
            raise TwinrotorInputError("afc.delay = 0 (this sample's torque, an algebraic loop) "
                                      "reads the true torque: afc.torque must be true")
        if v["afc.delay"] == 0 and v["actuator.model"] != "ideal":
            raise TwinrotorInputError("afc.delay = 0 is the algebraic loop of a block diagram "
                                      "without rotor dynamics: it needs actuator.model = ideal")

    def validate(self, config):
        if self.inertia is not None:
            self.inertia.validate(config)


def _io_delay(ctx) -> int:
    """The loop's I/O delay in samples (``sim.io_delay``, a build option; 0 without one)."""
    try:
        return int(ctx.build("sim.io_delay"))
    except TwinrotorInputError:
        return 0


def initial_voltages(ctx):
    """The voltages held before t = 0: the nominal trim at y0 times ``sim.start_trimmed``."""
    mgl = ctx.nom.ff_gain * ctx.nom.K[0, 0]
    return ctx.param("sim.start_trimmed") * ca.mtimes(ctx.nom.Kinv,
                                                      ca.vertcat(mgl * ca.cos(ctx.y0[0]), 0))


def initial_feedforward(ctx):
    """The feed-forward voltage held before t = 0 (``sim.start_trimmed`` times eq. 16 at y0)."""
    return ctx.param("sim.start_trimmed") * feedforward()(ctx.y0[0], ctx.param("pid.k_ff"),
                                                        ctx.nom.ff_gain)
