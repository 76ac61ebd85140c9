"""Trim and linearisation of what runs: the plant's RK4 step and each scheme's own step.

Operating point
    Pitch ``theta0`` with |theta0| <= ``plant.theta_max``, any yaw (the dynamics do not depend on
    psi; psi0 = 0 is used), both rates zero. :func:`trim` gives the voltages that hold it.

Continuous plant
    :func:`jacobians` differentiates ``heli_ode`` (:func:`twinrotor.model.derive_dynamics`) with
    CasADi's automatic differentiation; :func:`linearize` wraps A, B and the disturbance matrix in
    a python-control :class:`~control.StateSpace` with labelled signals.

The discrete blocks of the loop, at the sampling period dt (``sim.dt``)
    - **plant** (:func:`discrete_plant`): the Jacobian of the RK4 step that
      :func:`twinrotor.closed_loop.simulate` integrates (voltages and disturbance held over the
      sample), of the *true* plant about the trim. It equals the zero-order-hold discretisation of
      the continuous linearisation to O(dt^5) per step (about 1e-12 here);
    - **torque sensor** (:func:`torque_sensor`): the Jacobian of the loop's torque measurement
      T'_k = K u_{k-1} (the true thrust gains, one sample old; used by AFC schemes);
    - **I/O delay** (:func:`command_delay`, with ``sim.io_delay`` = d > 0): the chain z^-d of
      the commands that the loop carries as state, exact (the plant holds u_{k-d});
    - **controller** (:func:`controller_model`): ``ca.jacobian`` of the scheme's step
      (:attr:`twinrotor.closed_loop.ClosedLoop.controller`), the very function the simulation
      and the generated C run, at the operating point: measured state x0, references at the
      operating point, measured torques K u_trim, no saturation, sample 0, the controller state
      its initial state there. Values the scheme holds (``ctx.hold``: scheduled gains, the IN the
      AFC uses) are frozen at their operating values; frozen states (a learnt IN, learning flags)
      are removed from the linear state and read as constants. Saturation is not modelled
      (the operating point is inside the voltage limits).

Every block works in absolute signals (angles in rad, voltages in V); the affine terms of the
linearisation (the trim, the feed-forward's constant) enter through a constant input ``one``
(= 1), so a linear step response starts from exactly the state simulate starts from.
"""

from __future__ import annotations

import functools
import math

import casadi as ca
from twinrotor.analysis.lazy import ct
import numpy as np

from twinrotor.closed_loop import closed_loop
from twinrotor.errors import TwinrotorInputError
from twinrotor.controllers.user import resolve_scheme
from twinrotor.layout import Layout
from twinrotor.model.derive import (
    DISTURBANCE_NAMES, INPUT_NAMES, NX, STATE_NAMES, derive_dynamics, rk4_with_rate, symbols,
)
from twinrotor.model.plant import PARAM_NAMES, Plant, hover_voltages
from twinrotor.model.timing import delay_names
from twinrotor.params import Config

__all__ = ["CONTROLLER_INPUTS", "jacobians", "trim", "linearize", "at_operating_point",
           "discrete_plant", "torque_sensor", "command_delay", "command_memory",
           "now_measurement", "OperatingPoint",
           "operating_point", "ControllerModel", "controller_model"]

#: Inputs of every discrete controller model: references, measured state, measured torques of the
#: previous sample (read by AFC schemes), this sample's accelerations and torques (read by a
#: zero-delay AFC), and the constant 1 that carries the affine terms.
CONTROLLER_INPUTS = (("r_theta", "r_psi") + STATE_NAMES + ("tau_theta", "tau_psi")
                     + ("alpha_now_theta", "alpha_now_psi", "tau_now_theta", "tau_now_psi")
                     + ("uprev_theta", "uprev_psi", "one"))
#: The time a scheme is linearised at is t = 0 (sample 0): a scheme whose step depends on t is
#: analysed as it is at the start of a run.
_TORQUES = ("tau_theta", "tau_psi")
_REFS = ("r_theta", "r_psi")
_ALPHA_NOW = ("alpha_now_theta", "alpha_now_psi")
_TAU_NOW = ("tau_now_theta", "tau_now_psi")
_UPREV = ("uprev_theta", "uprev_psi")
#: The rotors' thrust voltages as states of the plant block (``actuator.model = lag``).
THRUST_NAMES = ("thrust_theta", "thrust_psi")


@functools.lru_cache(maxsize=None)
def jacobians() -> ca.Function:
    """``heli_jacobians(x, u, d, p) -> (A, B, Bd)``: Jacobians of ``heli_ode`` by automatic differentiation.

    A = d xdot/dx (4x4), B = d xdot/du (4x2, per volt), Bd = d xdot/dd (4x2, per N m), at any
    point (not only equilibria); p = :meth:`Plant.vector`.
    """
    x, u, d, p, _ = symbols()
    xdot = derive_dynamics()(x, u, d, p)
    return ca.Function("heli_jacobians", [x, u, d, p],
                       [ca.jacobian(xdot, x), ca.jacobian(xdot, u), ca.jacobian(xdot, d)],
                       ["x", "u", "d", "p"], ["A", "B", "Bd"])


@functools.lru_cache(maxsize=None)
def _step_jacobians() -> ca.Function:
    x, u, d, p, _ = symbols()
    h = ca.SX.sym("h")
    x_next, _ = rk4_with_rate()(x, u, d, p, h)
    return ca.Function("heli_step_jacobians", [x, u, d, p, h],
                       [x_next, ca.jacobian(x_next, x), ca.jacobian(x_next, u),
                        ca.jacobian(x_next, d)], ["x", "u", "d", "p", "h"],
                       ["x_next", "A", "B", "Bd"])


def trim(plant: Plant, theta0: float = 0.0) -> np.ndarray:
    """The trim voltages (V) that hold pitch ``theta0`` (rad) at rest with zero yaw rate.

    Solves K u = [m g l_cm cos(theta0), 0] (the rotors balance gravity on pitch and cancel each
    other's cross torque on yaw).

    Parameters
    ----------
    plant : Plant
        The plant (SI units).
    theta0 : float
        Operating pitch (rad).

    Returns
    -------
    ndarray
        [u_theta, u_psi] (V).

    Raises
    ------
    TwinrotorInputError
        naming ``theta0`` if |theta0| exceeds ``plant.theta_max`` or the trim voltages exceed
        the voltage limits ``plant.u_p_max``, ``plant.u_y_max``.
    """
    theta0 = _check_theta0(plant, theta0)
    u0 = hover_voltages(plant, theta0)
    over = np.abs(u0) > plant.u_max
    if np.any(over):
        names = [f"{INPUT_NAMES[i]} = {u0[i]:.4g} V (limit {plant.u_max[i]:g} V)"
                 for i in np.nonzero(over)[0]]
        raise TwinrotorInputError(
            f"theta0 = {math.degrees(theta0):.4g} deg: the trim needs {', '.join(names)}; "
            "the plant cannot hold this operating point within its voltage limits")
    return u0


def linearize(plant: Plant, theta0: float = 0.0, all_states: bool = False) -> ct.StateSpace:
    """The continuous linearisation of the plant about the trim at pitch ``theta0``.

    Parameters
    ----------
    plant : Plant
        The plant (SI units).
    theta0 : float
        Operating pitch (rad); refused as by :func:`trim`.
    all_states : bool
        Output every state instead of the angles.

    Returns
    -------
    control.StateSpace
        Continuous, in deviations from the operating point x0 = [theta0, 0, 0, 0],
        u0 = :func:`trim`, d = 0: states :data:`~twinrotor.model.derive.STATE_NAMES`, inputs
        ``u_theta, u_psi`` (V) then ``d_theta, d_psi`` (N m), outputs ``theta, psi`` (rad) (or
        every state). A, B and the disturbance matrix are the Jacobians of :func:`jacobians`.
    """
    u0 = trim(plant, theta0)
    A, B, Bd = (np.array(m) for m in jacobians()([theta0, 0.0, 0.0, 0.0], u0, [0.0, 0.0],
                                                  plant.vector()))
    outputs = STATE_NAMES if all_states else STATE_NAMES[:2]
    C = np.eye(NX)[: len(outputs)]
    return ct.ss(A, np.hstack([B, Bd]), C, np.zeros((len(outputs), 4)),
                 states=list(STATE_NAMES), inputs=list(INPUT_NAMES + DISTURBANCE_NAMES),
                 outputs=list(outputs), name=f"heli_lin_{_deg_label(theta0)}")


def at_operating_point(config: Config, theta0: float = 0.0, step=None) -> Config:
    """``config`` with the simulation started at rest at pitch ``theta0`` and stepped by ``step``.

    ``step`` = (pitch, yaw) step of the references (rad); default the config's own steps
    (``sim.ref_* - sim.theta0/psi0``, 20 deg each by default). A pitch step that would leave the
    pitch range is taken downwards instead. The start is at rest in trim (``sim.start =
    trimmed``), not on a stop, and the references are steps (``ref.kind_* = step``): the
    operating point is the trim at the reference value theta0, whatever generator the
    configuration runs (:func:`twinrotor.analysis.report.margins_report` states it). The AFC's IN is then evaluated at
    theta0 (its configured estimate uses ``sim.theta0``), as the analysis assumes.
    """
    v = config.value
    if step is None:
        step = (v("sim.ref_pitch") - v("sim.theta0"), v("sim.ref_yaw") - v("sim.psi0"))
    theta0 = _check_theta0(config.plant, theta0)
    ref = theta0 + step[0]
    if abs(ref) > config.plant.theta_max:  # a step that would leave the pitch range goes the other way
        ref = theta0 - step[0]
    if abs(ref) > config.plant.theta_max:
        tm = math.degrees(config.plant.theta_max)
        raise TwinrotorInputError(
            f"--step {math.degrees(step[0]):g} deg: from theta0 = {math.degrees(theta0):g} deg a "
            f"pitch step of that size leaves the pitch range +/-{tm:.4g} deg both upwards and "
            f"downwards; valid: at most {tm + abs(math.degrees(theta0)):.4g} deg")
    return config.with_overrides({"sim.theta0": float(theta0), "sim.psi0": 0.0,
                                  "sim.ref_pitch": float(ref), "sim.ref_yaw": float(step[1]),
                                  "sim.start": "trimmed", "ref.kind_pitch": "step",
                                  "ref.kind_yaw": "step"})


def discrete_plant(plant: Plant, theta0: float, dt: float, lag=None) -> ct.StateSpace:
    """The RK4 step of the plant linearised about the trim at ``theta0``, in absolute signals.

    x_{k+1} = Ad x_k + Bd [u_k; d_k; 1]: states :data:`STATE_NAMES` (absolute rad, rad/s), inputs
    ``u_theta, u_psi, d_theta, d_psi, one``, outputs every state. The input ``one`` (= 1) carries
    the affine term x0 - Ad x0 - Bu u0 of the linearisation about x0 = [theta0, 0, 0, 0],
    u0 = trim.

    ``lag`` = ``(tau, deadzone)`` (per axis, s and V): the step of the rigid body with the rotors'
    thrust lag (:func:`twinrotor.model.hardware.plant_step`), states and outputs
    :data:`STATE_NAMES` + :data:`THRUST_NAMES`; linearised at the trim thrust, where the dead
    zone has unit slope (u0 = v0 + deadzone sign(v0)).
    """
    v0 = trim(plant, theta0)
    x0 = np.array([theta0, 0.0, 0.0, 0.0])
    if lag is None:
        xn, A, B, Bd = (np.array(m) for m in _step_jacobians()(x0, v0, [0.0, 0.0], plant.vector(), dt))
        c = xn.ravel() - A @ x0 - B @ v0
        names = STATE_NAMES
    else:
        tau, dz = (np.asarray(a, float) for a in lag)
        u0 = v0 + dz * np.sign(v0)
        hw = np.r_[tau, dz, 0.0, 0.0, 0.0]  # no restitution, no Coulomb friction
        xn, A, B, Bd = (np.array(m) for m in _lag_jacobians()(x0, v0, u0, [0.0, 0.0],
                                                               plant.vector(), hw, dt))
        xa0 = np.r_[x0, v0]
        c = xn.ravel() - A @ xa0 - B @ u0
        names = STATE_NAMES + THRUST_NAMES
    n = len(names)
    return ct.ss(A, np.column_stack([B, Bd, c]), np.eye(n), np.zeros((n, 5)), dt,
                 states=list(names), inputs=list(INPUT_NAMES + DISTURBANCE_NAMES) + ["one"],
                 outputs=list(names), name="plant")


@functools.lru_cache(maxsize=None)
def _lag_jacobians() -> ca.Function:
    from twinrotor.model.hardware import HW_KEYS, plant_step

    x, v, u, d = ca.SX.sym("x", 4), ca.SX.sym("v", 2), ca.SX.sym("u", 2), ca.SX.sym("d", 2)
    p, hw, h = ca.SX.sym("p", len(PARAM_NAMES)), ca.SX.sym("hw", len(HW_KEYS)), ca.SX.sym("h")
    x_next, v_next, _ = plant_step(True, False)(x, v, u, d, p, hw, h)
    xa, xa_next = ca.vertcat(x, v), ca.vertcat(x_next, v_next)
    return ca.Function("lag_step_jacobians", [x, v, u, d, p, hw, h],
                       [xa_next, ca.jacobian(xa_next, xa), ca.jacobian(xa_next, u),
                        ca.jacobian(xa_next, d)])


def torque_sensor(loop, P, dt: float, inputs=INPUT_NAMES, delayed: bool = False,
                  memory: bool = True) -> ct.StateSpace:
    """The loop's torque measurement T'_k (:meth:`ClosedLoop.torque_measurement`) and the
    voltages of the previous sample, linearised: state the voltages of the previous sample,
    inputs the plant's voltages (and, with a rotor lag, its thrust states), outputs the measured
    torques (N m) and, with ``memory``, ``uprev_*`` (V; else :func:`command_memory` supplies
    them, on the controller's side of a break at the plant input).

    ``delayed`` (a loop with an I/O delay): the state is the voltage the plant held
    (``u_plant_*``) and the second pair of outputs is ``vprev_*``: the controller's previous
    command ``uprev_*`` then comes from :func:`command_delay`, on the controller's side."""
    u, v = ca.SX.sym("u", 2), ca.SX.sym("v", 2)
    tau = loop.torque_measurement()(u, v, P)
    Cu, Cv = (np.array(ca.Function("dtau", [u, v], [ca.jacobian(tau, a)])(np.zeros(2), np.zeros(2)))
              for a in (u, v))
    ins = list(inputs) + (list(THRUST_NAMES) if loop.lag else [])
    second = (("vprev_theta", "vprev_psi") if delayed else _UPREV) if (memory or delayed) else ()
    rows = 2 + len(second)
    D = np.zeros((rows, 2))
    if loop.lag:
        D = np.hstack([D, np.vstack([Cv, np.zeros((rows - 2, 2))])])
    C = np.vstack([Cu, np.eye(2)]) if second else Cu
    states = ["u_plant_theta", "u_plant_psi"] if delayed else ["u_prev_theta", "u_prev_psi"]
    return ct.ss(np.zeros((2, 2)), np.hstack([np.eye(2), np.zeros((2, len(ins) - 2))]), C, D, dt,
                 states=states, inputs=ins, outputs=list(_TORQUES + tuple(second)), name="sensor")


def command_memory(dt: float) -> ct.StateSpace:
    """The controller's own command of the previous sample, ``uprev_*`` (V), from its outputs
    ``u_theta, u_psi``: what a scheme's step reads as ``ctx.u_prev`` (the AFC's T' with
    ``afc.torque`` = command or model, an observer's input), on the controller's side of a break
    at the plant input; the torque sensor's T' (``afc.torque`` = true) measures the plant's side.
    (With an I/O delay :func:`command_delay` supplies it.)"""
    return ct.ss(np.zeros((2, 2)), np.eye(2), np.eye(2), np.zeros((2, 2)), dt,
                 states=["u_cmd_prev_theta", "u_cmd_prev_psi"], inputs=list(INPUT_NAMES),
                 outputs=list(_UPREV), name="memory")


def command_delay(delay: int, dt: float) -> ct.StateSpace:
    """The loop's I/O delay of ``delay`` >= 1 samples (``sim.io_delay``) as a discrete block: the
    chain z^-d of the commands, states u_{k-1} (``u_prev_*``), then u_{k-i} (``u_delay<i>_*``,
    i = 2..d) per axis (V), the states the loop carries (:mod:`twinrotor.model.timing`); input
    the controller's command ``u_*``, outputs the command that reaches the plant, u_{k-d}
    (``ud_*``), and the controller's previous command u_{k-1} (``uprev_*``)."""
    n = 2 * int(delay)
    A = np.zeros((n, n))
    for i in range(1, int(delay)):
        A[2 * i:2 * i + 2, 2 * i - 2:2 * i] = np.eye(2)  # u_{k-i} -> u_{k-i-1}
    B = np.zeros((n, 2))
    B[0:2] = np.eye(2)
    C = np.zeros((4, n))
    C[0:2, n - 2:] = np.eye(2)
    C[2:4, 0:2] = np.eye(2)
    states = ["u_prev_theta", "u_prev_psi"] + list(delay_names(delay))
    return ct.ss(A, B, C, np.zeros((4, 2)), dt, states=states, inputs=list(INPUT_NAMES),
                 outputs=["ud_theta", "ud_psi"] + list(_UPREV), name="io")


def now_measurement(plant: Plant, theta0: float, dt: float) -> ct.StateSpace:
    """What a zero-delay AFC measures, linearised at the trim: this sample's accelerations
    (d/dt of the rates from ``heli_ode`` at the state and the voltages of the sample) and torques
    K u; a static block (inputs the state and the voltages, outputs ``alpha_now_*``,
    ``tau_now_*``) with direct feedthrough, closed into an algebraic loop by the controller."""
    u0 = trim(plant, theta0)
    x0 = np.array([theta0, 0.0, 0.0, 0.0])
    A, B, _ = (np.array(m) for m in jacobians()(x0, u0, [0.0, 0.0], plant.vector()))
    C = np.vstack([A[2:4], np.zeros((2, 4))])
    D = np.vstack([B[2:4], plant.K])
    d = np.concatenate([-(A[2:4] @ x0 + B[2:4] @ u0), np.zeros(2)])  # alpha = 0 at the trim
    return ct.ss(np.zeros((0, 0)), np.zeros((0, 7)), np.zeros((4, 0)), np.column_stack([C, D, d]),
                 dt, inputs=list(STATE_NAMES + INPUT_NAMES) + ["one"],
                 outputs=list(_ALPHA_NOW + _TAU_NOW), name="now")


class OperatingPoint:
    """Where a scheme is linearised (:func:`operating_point`): the loop, ``P``, the measured
    state ``y0``, references ``r0``, torques ``tau0`` (previous sample) and ``tau_now0`` (this
    sample), the controller's state ``c0``, the held values ``h`` (``offsets`` by name), the
    analysis step ``f`` and the trim ``u0``."""

    def __init__(self, **kw):
        self.__dict__.update(kw)

    def held(self, name):
        """The held value ``name`` at the operating point."""
        return self.h[self.offsets[name]].copy()


def operating_point(controller, config: Config, theta0: float = 0.0, holds=None) -> OperatingPoint:
    """The operating point of the linearisation (module docstring): at rest at ``theta0`` with
    the references there, the measured torques those of the true plant's trim, no saturation,
    sample 0, the controller's initial state; each held value evaluated there in order (each
    depends only on those before it), then ``holds`` (``{name: values}``) applied."""
    loop = closed_loop(controller, config)
    P = loop.vector(config)
    true = config.true_plant()
    u0 = trim(true, theta0)
    y0 = np.array([theta0, 0.0, 0.0, 0.0])
    r0 = np.array([theta0, 0.0])
    tau0 = np.array(loop.torque_measurement()(u0, u0, P)).ravel()
    tau_now0 = true.K @ u0  # at rest the torque of this sample is the trim's too
    c0 = np.array(loop.controller_init(y0, r0, P)).ravel()
    f, held_fn, holds_meta = loop.controller_analysis()
    offsets, pos = {}, 0
    for name, size in holds_meta:
        offsets[name] = slice(pos, pos + size)
        pos += size
    h = np.zeros(pos)
    args = [c0, y0, r0, tau0, np.zeros(2), 0.0, P, 0.0, np.zeros(2), tau_now0, u0, np.zeros(4)]
    for name, _ in holds_meta:  # each held expression depends on the ones before it only
        h[offsets[name]] = np.array(held_fn(*args, h)).ravel()[offsets[name]]
    for name, value in (holds or {}).items():
        if name not in offsets:
            raise TwinrotorInputError(f"{loop.scheme.name} holds no value {name!r}; it holds: "
                                      + (", ".join(offsets) or "none"))
        v = np.asarray(value, float).ravel()
        if v.size != offsets[name].stop - offsets[name].start or not np.all(np.isfinite(v)):
            raise TwinrotorInputError(f"{name} = {value!r}: expected "
                                      f"{offsets[name].stop - offsets[name].start} finite values")
        h[offsets[name]] = v
    return OperatingPoint(loop=loop, P=P, u0=u0, y0=y0, r0=r0, tau0=tau0, tau_now0=tau_now0, c0=c0,
                          f=f, h=h, offsets=offsets, holds_meta=holds_meta)


class ControllerModel:
    """A scheme's step linearised at an operating point (:func:`controller_model`).

    Attributes
    ----------
    ss : control.StateSpace
        Discrete (dt): states the scheme's non-frozen states, inputs :data:`CONTROLLER_INPUTS`,
        outputs ``u_theta, u_psi`` (V, before saturation).
    held : dict
        ``{name: values}`` of the held quantities at the operating point (e.g. ``afc.IN``,
        ``st.kp``), after any override.
    frozen : dict
        ``{state: value}`` of the frozen states (read as constants).
    """

    def __init__(self, ss, held, frozen):
        self.ss, self.held, self.frozen = ss, held, frozen


def controller_model(controller, config: Config, theta0: float = 0.0, holds=None) -> ControllerModel:
    """``ca.jacobian`` of ``controller``'s step at the operating point (module docstring).

    Parameters
    ----------
    controller : str or Scheme
        A registered scheme, a ``.py`` file defining ``SCHEME``, or a Scheme.
    config : Config
        Gains and settings (its ``sim.dt`` is the sampling period).
    theta0 : float
        Operating pitch (rad).
    holds : dict, optional
        ``{name: values}`` overriding held values (e.g. ``{"afc.IN": [0.08, 0.09]}``, kg m^2).

    Returns
    -------
    ControllerModel
    """
    config = resolve_scheme(controller).analysis_config(config)
    op = operating_point(controller, config, theta0, holds)
    loop, P, h, c0 = op.loop, op.P, op.h, op.c0
    y0, r0, tau0, tau_now0 = op.y0, op.r0, op.tau0, op.tau_now0
    offsets, holds_meta = op.offsets, op.holds_meta
    V = Layout(CONTROLLER_INPUTS[:-1])  # the signal inputs: r, y, tau
    J = _controller_jacobian(loop, len(h))
    v0 = V.pack(dict(zip(_REFS, r0)) | dict(zip(STATE_NAMES, y0)) | dict(zip(_TORQUES, tau0))
                | dict(zip(_ALPHA_NOW, np.zeros(2))) | dict(zip(_TAU_NOW, tau_now0))
                | dict(zip(_UPREV, op.u0)))
    cn, uo, A, B, C, D = (np.array(m) for m in J(c0, v0, P, h))
    cn, uo = cn.ravel(), uo.ravel()
    keep = [i for i, n in enumerate(loop.c.names) if n not in loop.frozen]
    b = cn - A @ c0 - B @ v0
    d = uo - C @ c0 - D @ v0
    A, B, b, C = A[np.ix_(keep, keep)], B[keep], b[keep], C[:, keep]
    ss = ct.ss(A, np.column_stack([B, b]), C, np.column_stack([D, d]), config.value("sim.dt"),
               states=[loop.c.names[i] for i in keep], inputs=list(CONTROLLER_INPUTS),
               outputs=list(INPUT_NAMES), name="ctrl")
    held = {name: h[offsets[name]].copy() for name, _ in holds_meta
            if not name.startswith("state.")}
    frozen = {n: float(c0[i]) for i, n in enumerate(loop.c.names) if n in loop.frozen}
    return ControllerModel(ss, held, frozen)


@functools.lru_cache(maxsize=64)
def _controller_jacobian(loop, n_held):
    """``ctrl_jac(c, v, P, h) -> (c_next, u, dc/dc, dc/dv, du/dc, du/dv)`` of ``loop``'s analysis
    step (signal inputs ``v`` as :data:`CONTROLLER_INPUTS` without ``one``), built once per loop:
    each operating point (a tuning's every candidate) is then one numeric call."""
    f = loop.controller_analysis()[0]
    V = Layout(CONTROLLER_INPUTS[:-1])
    c, vin = ca.SX.sym("c", len(loop.c)), ca.SX.sym("v", len(V))
    P, h = ca.SX.sym("P", len(loop.P)), ca.SX.sym("h", n_held)
    c_next, u, _ = f(c, V.sub(vin, STATE_NAMES), V.sub(vin, _REFS), V.sub(vin, _TORQUES),
                     np.zeros(2), 0.0, P, 0.0, V.sub(vin, _ALPHA_NOW), V.sub(vin, _TAU_NOW),
                     V.sub(vin, _UPREV), np.zeros(4), h)
    return ca.Function("ctrl_jac", [c, vin, P, h],
                       [c_next, u, ca.jacobian(c_next, c), ca.jacobian(c_next, vin),
                        ca.jacobian(u, c), ca.jacobian(u, vin)])


# ------------------------------------------------------------------------------------------------
def _check_theta0(plant, theta0):
    try:
        theta0 = float(theta0)
    except (TypeError, ValueError):
        raise TwinrotorInputError(f"theta0 = {theta0!r}: must be a number (rad)") from None
    if not math.isfinite(theta0) or abs(theta0) > plant.theta_max * (1 + 1e-12):
        raise TwinrotorInputError(
            f"theta0 = {math.degrees(theta0):.4g} deg is outside the pitch range "
            f"+/-{math.degrees(plant.theta_max):.4g} deg (plant.theta_max)")
    return theta0


def _deg_label(theta0):
    return f"{math.degrees(theta0):+.3g}deg".replace("+", "p").replace("-", "m").replace(".", "_")
