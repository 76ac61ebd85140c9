"""The linear discrete two-axis loop of a scheme at an operating point, broken at the plant inputs.

:func:`loop_model` interconnects (``control.interconnect``) the blocks of
:mod:`twinrotor.analysis.linearize`: the plant's RK4 step, the torque sensor and the scheme's own
step, each linearised at the operating point. The loop is broken at the plant input (the actuator
voltage) of one axis; the loop transfer function L(z) is minus the transfer from a voltage
injected there to the controller's output on that axis, with the other axis' loop closed
(default: loop-at-a-time margins of the running two-axis system) or open. Where the AFC's
measured torque comes from decides which side of the break it is on: the torque sensor
(``afc.torque = true``: T' = K u of the previous sample, measured) belongs to the plant side, it
measures the voltage the plant receives; the controller's own previous command (``ctx.u_prev``:
the AFC's T' with ``afc.torque = command`` or ``model``, an observer's input) belongs to the
controller's side, it is what the controller sent. The two give the same closed loop and
different loop transfer functions (``twinrotor margins`` states which one it analyses).

The feed-forward supplies the pitch gravity torque through u_theta only, so it also puts the cross
torque K_yp u_ff on yaw. The yaw PID's integral must cancel it (with PID the step responses contain
this yaw disturbance); the AFC measures it in T' and cancels it from the first sample. The linear
loops contain it too, through ``one``: they are linearised about the trim, not about the
feed-forward's voltages.
"""

from __future__ import annotations

import dataclasses
import functools

from twinrotor.analysis.lazy import ct
import numpy as np

from twinrotor.analysis.linearize import (
    at_operating_point, command_delay, command_memory, controller_model, discrete_plant,
    linearize, now_measurement, torque_sensor, trim,
)
from twinrotor.analysis.margins import disk_margin_mimo, margins
from twinrotor.closed_loop import closed_loop
from twinrotor.controllers.user import resolve_scheme
from twinrotor.errors import TwinrotorInputError
from twinrotor.metrics import by_axis, step_response_metrics
from twinrotor.model.derive import DISTURBANCE_NAMES, INPUT_NAMES, STATE_NAMES
from twinrotor.params import Config

__all__ = ["AXES", "NOISE_INPUTS", "LoopBlocks", "LoopModel", "loop_blocks", "sensitivity_system",
           "loop_model", "loop_transfer", "LoopAnalysis", "analyze_loops",
           "StepComparison", "step_comparison"]

#: The two loops, in the order of the signals.
AXES = ("pitch", "yaw")
_REFS = ("r_theta", "r_psi")
#: Inputs of :func:`sensitivity_system`: voltages added at the plant inputs (V) and noise on the
#: measured pitch and yaw (rad).
_DU = ("du_theta", "du_psi")
NOISE_INPUTS = ("n_theta", "n_psi")


@dataclasses.dataclass
class LoopModel:
    """The linear discrete two-axis loop of one controller at one operating point.

    Attributes
    ----------
    controller : str
        The scheme's name.
    config : Config
        The configuration at the operating point (:func:`at_operating_point`).
    theta0, dt : float
        Operating pitch (rad) and sampling period (s).
    u0 : ndarray
        Trim voltages (V).
    plant : control.StateSpace
        The continuous linearisation of the true plant (:func:`linearize`).
    closed : control.StateSpace
        The closed loop, inputs ``r_theta, r_psi, d_theta, d_psi, one``, outputs ``theta, psi,
        u_theta, u_psi``, absolute signals.
    broken : control.StateSpace
        The loop broken at both plant inputs: inputs ``u_theta, u_psi`` (injected at the plant),
        outputs ``ret_theta, ret_psi`` = minus the controller's voltages; this is the 2x2 loop
        transfer function L(z) (return ratio) of the two-axis loop.
    inertia : ndarray or None
        The IN (kg m^2) the AFC uses at the operating point (held), None without AFC.
    inertia_true : ndarray
        The true plant's effective inertias at theta0 (kg m^2).
    held : dict
        Every value held at its operating value (``{name: values}``), e.g. scheduled gains.
    frozen : dict
        Frozen controller states and their values.
    io_delay : int
        The I/O delay d (samples, ``sim.io_delay``): the z^-d chain of the commands is in
        ``closed`` and ``broken`` (the controller's side of the break).
    broken_u : control.StateSpace or None
        With a delay, the loop broken at both plant inputs and returned at the controller's
        output (before the chain): ``broken`` = z^-d ``broken_u``; :func:`loop_transfer` reduces
        it and puts the pure delay after the reduction.
    blocks : LoopBlocks
        The linearised blocks the loop is made of (:func:`loop_blocks`).
    """

    controller: str
    config: Config
    theta0: float
    dt: float
    u0: np.ndarray
    plant: ct.StateSpace
    closed: ct.StateSpace
    broken: ct.StateSpace
    inertia: np.ndarray | None
    inertia_true: np.ndarray
    held: dict
    frozen: dict
    io_delay: int = 0
    broken_u: ct.StateSpace | None = None
    blocks: "LoopBlocks | None" = None

    @functools.cached_property
    def sensitivity(self) -> ct.StateSpace | None:
        """:func:`sensitivity_system` of the loop's blocks (None for a zero-delay AFC)."""
        return None if self.blocks is None else sensitivity_system(self.blocks)

    @property
    def ratio(self) -> np.ndarray | None:
        """rho = IN / J_true per axis (None without AFC)."""
        return None if self.inertia is None else self.inertia / self.inertia_true

    def poles(self) -> np.ndarray:
        """Closed-loop poles (z-plane), sorted by decreasing magnitude."""
        p = np.linalg.eigvals(self.closed.A)
        return p[np.argsort(-np.abs(p), kind="stable")]

    def is_stable(self) -> bool:
        """Whether every closed-loop pole is strictly inside the unit circle."""
        return bool(np.max(np.abs(self.poles())) < 1.0)

    def initial_state(self) -> np.ndarray:
        """The closed-loop state simulate starts from (its ``cl_init``), by state label."""
        loop = closed_loop(self.controller, self.config)
        z0 = dict(zip(loop.z.names, np.array(loop.init(loop.vector(self.config))).ravel()))
        x0 = np.zeros(self.closed.nstates)
        for i, name in enumerate(self.closed.state_labels):
            block, _, rest = name.partition("_")
            if block == "plant":
                x0[i] = z0[f"act.v_{rest[len('thrust_'):]}" if rest.startswith("thrust_")
                           else f"x.{rest}"]
            elif block in ("sensor", "io"):  # the voltages of the previous samples
                x0[i] = z0[f"loop.{rest}"] if f"loop.{rest}" in z0 else z0[f"io.{rest}"]
            elif block == "memory":  # the same applied voltages, the controller's copy
                x0[i] = z0[f"loop.u_prev_{rest[len('u_cmd_prev_'):]}"]
            elif block == "ctrl":
                x0[i] = z0[f"c.{rest}"]
            else:  # pragma: no cover - the blocks are the three above
                raise KeyError(name)
        return x0


def loop_model(config: Config | None = None, controller="pid", theta0: float = 0.0,
               step=None, holds=None) -> LoopModel:
    """The linear discrete loop of ``controller`` at pitch ``theta0`` (module docstring).

    Parameters
    ----------
    config : Config, optional
        Plant, perturbation of the true plant, gains, AFC settings, ``sim.dt``; adapted by
        :func:`at_operating_point`.
    controller : str or Scheme
        Any registered scheme, a ``.py`` file defining ``SCHEME``, or a Scheme.
    theta0 : float
        Operating pitch (rad); refused (:class:`TwinrotorInputError`) outside the pitch range or
        if the true or the nominal plant cannot hold it within the voltage limits.
    step : (float, float), optional
        Reference steps (rad) for :meth:`LoopModel.initial_state` and :func:`step_comparison`.
    holds : dict, optional
        Held values to override (e.g. ``{"afc.IN": (IN_pitch, IN_yaw)}`` in kg m^2).

    Returns
    -------
    LoopModel
    """
    b = loop_blocks(config, controller, theta0, step, holds)
    scheme, config, loop, dt, true, P = b.scheme, b.config, b.loop, b.dt, b.true, b.P
    plant_d, cm = b.plant, b.ctrl
    ctrl = cm.ss
    # broken at the plant inputs: the plant (and what measures it) sees v, the controller makes u
    plant_v = _renamed_inputs(plant_d, {"u_theta": "v_theta", "u_psi": "v_psi"})
    blocks_v = [plant_v, torque_sensor(loop, P, dt, ("v_theta", "v_psi"), memory=False),
                b.memory, ctrl]
    if loop.uses_now:  # a zero-delay AFC measures this sample's acceleration and torque: feedthrough
        blocks_v.append(_renamed_inputs(now_measurement(true, theta0, dt),
                                        {"u_theta": "v_theta", "u_psi": "v_psi"}))
        w_in = list(_REFS + DISTURBANCE_NAMES) + ["one"]
        opened = ct.interconnect(blocks_v, inplist=w_in + ["v_theta", "v_psi"],
                                 inputs=w_in + ["v_theta", "v_psi"],
                                 outlist=["plant.theta", "plant.psi", "ctrl.u_theta", "ctrl.u_psi"],
                                 outputs=["theta", "psi", "u_theta", "u_psi"], check_unused=False)
        closed = _close_algebraic(opened, len(w_in), dt, f"closed_{scheme.name}")
    elif loop.io_delay:
        # the command reaches the plant through the chain z^-d; the controller's previous command
        # comes from the chain (its side of the break), the measured torque from the plant's
        io = command_delay(loop.io_delay, dt)
        blocks_v = [plant_v, torque_sensor(loop, P, dt, ("v_theta", "v_psi"), delayed=True), ctrl,
                    io]
        closed = ct.interconnect(
            [_renamed_inputs(plant_d, {"u_theta": "ud_theta", "u_psi": "ud_psi"}),
             torque_sensor(loop, P, dt, ("ud_theta", "ud_psi"), delayed=True), ctrl, io],
            inplist=list(_REFS + DISTURBANCE_NAMES) + ["one"],
            inputs=list(_REFS + DISTURBANCE_NAMES) + ["one"],
            outlist=["theta", "psi", "ctrl.u_theta", "ctrl.u_psi"],
            outputs=["theta", "psi", "u_theta", "u_psi"], name=f"closed_{scheme.name}",
            check_unused=False)
    else:
        closed = ct.interconnect(
            [plant_d, torque_sensor(loop, P, dt), ctrl],
            inplist=list(_REFS + DISTURBANCE_NAMES) + ["one"],
            inputs=list(_REFS + DISTURBANCE_NAMES) + ["one"],
            outlist=["theta", "psi", "ctrl.u_theta", "ctrl.u_psi"],
            outputs=["theta", "psi", "u_theta", "u_psi"], name=f"closed_{scheme.name}",
            check_unused=False)
    extra = ["one"] if loop.uses_now else []
    ret = ["io.ud_theta", "io.ud_psi"] if loop.io_delay else ["ctrl.u_theta", "ctrl.u_psi"]
    go = ct.interconnect(blocks_v, inplist=["v_theta", "v_psi"] + extra,
                         inputs=["u_theta", "u_psi"] + extra,
                         outlist=ret, outputs=["ret_theta", "ret_psi"],
                         check_unused=False)
    broken = ct.ss(go.A, go.B[:, :2], -go.C, -go.D[:, :2], dt, inputs=["u_theta", "u_psi"],
                   outputs=["ret_theta", "ret_psi"], states=list(go.state_labels), name="L")
    broken_u = None
    if loop.io_delay:
        gu = ct.interconnect(blocks_v, inplist=["v_theta", "v_psi"], inputs=["u_theta", "u_psi"],
                             outlist=["ctrl.u_theta", "ctrl.u_psi"],
                             outputs=["ret_theta", "ret_psi"], check_unused=False)
        broken_u = ct.ss(gu.A, gu.B, -gu.C, -gu.D, dt, inputs=["u_theta", "u_psi"],
                         outputs=["ret_theta", "ret_psi"], states=list(gu.state_labels),
                         name="L_u")
    IN = cm.held.get("afc.IN")
    return LoopModel(scheme.name, config, float(theta0), dt, b.u0, linearize(true, theta0),
                     closed, broken, None if IN is None else np.asarray(IN, float),
                     true.inertia(theta0), cm.held, cm.frozen, loop.io_delay, broken_u, b)


@dataclasses.dataclass
class LoopBlocks:
    """The linearised blocks of one scheme's loop at one operating point (:func:`loop_blocks`):
    ``plant`` (:func:`discrete_plant` of the true plant), ``sensor`` (:func:`torque_sensor`:
    the measured torques, on the plant's side of a break at the plant input), ``memory``
    (:func:`command_memory`: the controller's own previous command, on its side), ``ctrl``
    (:func:`controller_model`), with the ``scheme``, the ``config`` at the operating point, the
    ``loop``, its parameter vector ``P``, ``dt``, the ``true`` plant, the trim ``u0`` and
    ``theta0``."""

    scheme: object
    config: Config
    loop: object
    P: np.ndarray
    dt: float
    true: object
    u0: np.ndarray
    theta0: float
    plant: ct.StateSpace
    sensor: ct.StateSpace
    memory: ct.StateSpace
    ctrl: object


def loop_blocks(config: Config | None = None, controller="pid", theta0: float = 0.0,
                step=None, holds=None) -> LoopBlocks:
    """The blocks :func:`loop_model` interconnects (its parameters; the same refusals)."""
    scheme = resolve_scheme(controller)
    config = at_operating_point(scheme.analysis_config(config or Config()), theta0, step)
    scheme.validate(config)
    true = config.true_plant()
    dt = config.value("sim.dt")
    u0 = trim(true, theta0)
    trim(config.plant, theta0)  # the controller's model must be able to hold it too
    loop = closed_loop(scheme, config)
    lag = None
    if loop.lag:
        v = config.value
        lag = ((v("actuator.tau_pitch"), v("actuator.tau_yaw")),
               (v("actuator.deadzone_pitch"), v("actuator.deadzone_yaw")))
    if loop.n_substeps > 1:
        raise TwinrotorInputError(
            f"{scheme.name} with afc.substeps = {loop.n_substeps} is periodic within a sample: its "
            "margins are not those of one loop transfer function; its stability and IN/J range "
            "come from the sample map (twinrotor.analysis.afc_stability.sample_inertia_range)")
    P = loop.vector(config)
    return LoopBlocks(scheme, config, loop, P, dt, true, u0, float(theta0),
                      discrete_plant(true, theta0, dt, lag),
                      torque_sensor(loop, P, dt, memory=False), command_memory(dt),
                      controller_model(scheme, config, theta0, holds))


def sensitivity_system(blocks: LoopBlocks) -> ct.StateSpace | None:
    """The closed loop seen from the two places robustness is measured: inputs ``du_theta,
    du_psi`` (V, added to the voltages the plant and its torque sensor receive) and ``n_theta,
    n_psi`` (rad, added to the angles the controller reads, before the loop's estimator: the
    measurement noise); outputs the voltages that reach the plant from the loop, ``ud_theta,
    ud_psi`` (the commands, through the I/O delay's chain when there is one), then the
    controller's voltages ``u_theta, u_psi`` (V).

    With H its response, the input sensitivity is (I + L)^-1 = I + H[ud, du] (L the two-axis
    return ratio broken at the plant inputs; its diagonal entry i is 1 / (1 + L_i) of the loop
    of axis i broken with the other closed, :func:`loop_transfer`) and the noise-to-control
    transfer K S is H[u, n]. Its states are the closed loop's. None for a zero-delay AFC (an
    algebraic loop: a bound, not a controller)."""
    loop, dt = blocks.loop, blocks.dt
    if loop.uses_now:
        return None
    ins = list(_DU + NOISE_INPUTS)
    if loop.io_delay:
        plant = _renamed_inputs(blocks.plant, {"u_theta": "ud_theta", "u_psi": "ud_psi"})
        sensor = torque_sensor(loop, blocks.P, dt, ("ud_theta", "ud_psi"), delayed=True)
        return ct.interconnect(
            [plant, sensor, blocks.ctrl.ss, command_delay(loop.io_delay, dt)],
            inplist=[["plant.ud_theta", "sensor.ud_theta"], ["plant.ud_psi", "sensor.ud_psi"],
                     "ctrl.theta", "ctrl.psi"], inputs=ins,
            outlist=["io.ud_theta", "io.ud_psi", "ctrl.u_theta", "ctrl.u_psi"],
            outputs=["ud_theta", "ud_psi", "u_theta", "u_psi"],
            name=f"sensitivity_{blocks.scheme.name}", check_unused=False)
    sys = ct.interconnect(
        [blocks.plant, blocks.sensor, blocks.memory, blocks.ctrl.ss],
        inplist=[["plant.u_theta", "sensor.u_theta"], ["plant.u_psi", "sensor.u_psi"],
                 "ctrl.theta", "ctrl.psi"], inputs=ins,
        outlist=["ctrl.u_theta", "ctrl.u_psi"], outputs=["u_theta", "u_psi"], check_unused=False)
    return ct.ss(sys.A, sys.B, np.vstack([sys.C, sys.C]), np.vstack([sys.D, sys.D]), dt,
                 states=list(sys.state_labels), inputs=ins,
                 outputs=["ud_theta", "ud_psi", "u_theta", "u_psi"],
                 name=f"sensitivity_{blocks.scheme.name}")


def loop_transfer(model: LoopModel, axis: str, other: str = "closed") -> ct.StateSpace:
    """The SISO loop transfer function L(z) of ``axis``, broken at its plant input.

    Parameters
    ----------
    model : LoopModel
    axis : {"pitch", "yaw"}
    other : {"closed", "open"}
        ``"closed"``: the other axis' loop stays closed (loop-at-a-time margins of the running
        two-axis system); ``"open"``: it is open too (the diagonal entry of the 2x2 L).

    Returns
    -------
    control.StateSpace
        Discrete (dt), minimal: uncontrollable and unobservable modes are removed (a staircase
        reduction; ``ct.minreal`` needs slycot for state space).
    """
    i = _axis_index(axis)
    if other not in ("closed", "open"):
        raise TwinrotorInputError(f"other = {other!r}: valid values are closed, open")
    d = model.io_delay
    # with an I/O delay: the return at the controller's output, its structurally unreachable
    # and unobservable states removed exactly, reduced, then z^-d (the chain is minimal; reduced
    # as one block with the loop, the other axis' unobservable integrators behind it stayed in
    # the staircase's round-off)
    L = model.broken_u if d else model.broken
    if other == "closed":
        j = 1 - i
        E = np.zeros((2, 2))
        E[j, j] = 1.0
        # the return ratio is -u_c, so closing channel j is u_j = -ret_j: negative feedback
        # (through the chain: the plant input is the command of d samples before)
        K = ct.ss([], [], [], E, model.dt)
        if d:
            K = _delay(d, model.dt) * K
        L = ct.feedback(L, K, sign=-1)
    Li = ct.ss(L.A, L.B[:, [i]], L.C[[i], :], L.D[[i]][:, [i]], model.dt)
    # the states no path reaches or leaves (the controller's copy of its command for a scheme
    # that does not read it, the other axis' integrators) removed exactly, then the staircase
    Li = _minreal(_structural(Li))
    if d:
        Li = ct.series(Li, _delay(d, model.dt, 1))
    return ct.ss(Li.A, Li.B, Li.C, Li.D, model.dt, inputs=[INPUT_NAMES[i]],
                 outputs=[f"ret_{STATE_NAMES[i]}"], name=f"L_{axis}")


def _delay(d, dt, n=2):
    """z^-d on each of n channels as a discrete state space (a shift register)."""
    m = d * n
    A = np.zeros((m, m))
    A[n:, :-n] = np.eye(m - n)
    B = np.zeros((m, n))
    B[:n] = np.eye(n)
    C = np.zeros((n, m))
    C[:, -n:] = np.eye(n)
    return ct.ss(A, B, C, np.zeros((n, n)), dt)


@dataclasses.dataclass
class LoopAnalysis:
    """Margins of both loops, the two-axis disk margin and the closed-loop poles.

    Attributes
    ----------
    model : LoopModel
    other : str
        Whether the other axis was ``"closed"`` or ``"open"`` for the per-axis margins.
    axes : dict
        :class:`Margins` per axis (``"pitch"``, ``"yaw"``).
    two_axis : dict
        :func:`disk_margin_mimo` of the 2x2 loop.
    poles : ndarray
        Closed-loop poles (z), decreasing magnitude.
    wn, zeta : ndarray
        Their natural frequencies (rad/s) and damping ratios via s = log(z)/dt (:func:`control.damp`).
    """

    model: object
    other: str
    axes: dict
    two_axis: dict
    poles: np.ndarray
    wn: np.ndarray
    zeta: np.ndarray

    @property
    def stable(self) -> bool:
        return bool(np.max(np.abs(self.poles)) < 1.0)


def analyze_loops(model, other: str = "closed", omega=None) -> LoopAnalysis:
    """Per-axis margins, the two-axis disk margin and the closed-loop poles of ``model``.

    Parameters
    ----------
    model : LoopModel
    other : {"closed", "open"}
        The other axis while one is broken (:func:`loop_transfer`).
    omega : array_like, optional
        Frequency grid (rad/s, default :func:`frequency_grid`).

    Returns
    -------
    LoopAnalysis
    """
    axes = {ax: margins(loop_transfer(model, ax, other), ax, omega) for ax in AXES}
    if other == "open":
        for ax, m in axes.items():
            if not m.closed_loop_stable:
                ctx = (f"with the {AXES[1 - AXES.index(ax)]} loop open, closing the {ax} loop alone "
                       "leaves an unstable or marginal mode: ")
                axes[ax] = dataclasses.replace(m, reasons={k: ctx + v for k, v in m.reasons.items()})
    two = disk_margin_mimo(model.broken, omega) if model.is_stable() else {
        "disk_margin": None, "reason": "undefined: the closed loop is unstable"}
    poles = model.poles()
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.log(poles.astype(complex)) / model.dt
        wn = np.abs(s)
        zeta = np.where(wn > 0, -s.real / np.where(wn > 0, wn, 1.0), 1.0)
    return LoopAnalysis(model, other, axes, two, poles, wn, zeta)


# ------------------------------------------------------------------------------------------------
# step responses, linear beside nonlinear
@dataclasses.dataclass
class StepComparison:
    """The reference step of the linear loop beside that of :func:`twinrotor.closed_loop.simulate`.

    ``t`` (s), ``linear`` and ``nonlinear`` (2, N) pitch and yaw (rad), ``u_linear`` (2, N) (V),
    and the step metrics of each (:func:`twinrotor.metrics.step_response_metrics`, the nonlinear
    run's own metrics). The nonlinear run saturates the voltages; the linear one does not.
    """

    t: np.ndarray
    linear: np.ndarray
    nonlinear: np.ndarray
    u_linear: np.ndarray
    metrics_linear: dict
    metrics_nonlinear: dict
    saturation_fraction: tuple


def step_comparison(model: LoopModel, duration: float | None = None) -> StepComparison:
    """Simulate the reference step of ``model.config`` with the linear loop and with simulate.

    Both start from the same state (:meth:`LoopModel.initial_state`) and step the references at
    t = 0, without disturbance. The nonlinear run has the gravity feed-forward, which cancels
    gravity; the linear loop has its linearisation, which cancels the gravity stiffness of the
    linearised plant.

    Parameters
    ----------
    model : LoopModel
    duration : float, optional
        Seconds (default ``sim.duration``).

    Returns
    -------
    StepComparison
    """
    from twinrotor.closed_loop import simulate

    cfg = model.config.with_overrides({"disturbance.kind": "none"})
    if duration is not None:
        cfg = cfg.with_overrides({"sim.duration": float(duration)})
    n = cfg.n_steps
    s = cfg.sim
    m0 = dataclasses.replace(model, config=cfg)
    U = np.zeros((5, n))
    U[0], U[1], U[4] = s.ref_pitch, s.ref_yaw, 1.0
    Y = _dsim(model.closed, m0.initial_state(), U)
    t = np.arange(n) * s.dt
    ref, y0 = (s.ref_pitch, s.ref_yaw), (s.theta0, s.psi0)
    m_lin = by_axis(step_response_metrics(t, Y[:2], ref, y0, s.settle_band, s.sse_window))
    tr = simulate(model.controller, cfg)
    nl = tr.states[:2]
    m = by_axis(tr.metrics)
    sat = tuple(None if tr.diverged else m[a]["saturation_fraction"] for a in AXES)
    m_nl = {"pitch": None if tr.diverged else m["pitch"],
            "yaw": None if tr.diverged else m["yaw"], "diverged": tr.diverged}
    return StepComparison(t, Y[:2], nl, Y[2:4], m_lin, m_nl, sat)

# ------------------------------------------------------------------------------------------------
def _close_algebraic(opened, n_w, dt, name):
    """Close ``v = u`` (the last two inputs onto the last two outputs) of a system whose command
    has direct feedthrough from v: u = (I - D_uv)^-1 (C_u x + D_uw w), substituted exactly."""
    A, B, C, D = opened.A, opened.B, opened.C, opened.D
    Bw, Bv = B[:, :n_w], B[:, n_w:]
    Cu, Duw, Duv = C[2:], D[2:, :n_w], D[2:, n_w:]
    M = np.linalg.inv(np.eye(2) - Duv)
    Ku, Kw = M @ Cu, M @ Duw  # u = Ku x + Kw w
    Ac, Bc = A + Bv @ Ku, Bw + Bv @ Kw
    Cc = np.vstack([C[:2] + D[:2, n_w:] @ Ku, Ku])
    Dc = np.vstack([D[:2, :n_w] + D[:2, n_w:] @ Kw, Kw])
    return ct.ss(Ac, Bc, Cc, Dc, dt, states=list(opened.state_labels),
                 inputs=list(opened.input_labels[:n_w]), outputs=list(opened.output_labels),
                 name=name)


def _renamed_inputs(sys, mapping):
    return ct.ss(sys.A, sys.B, sys.C, sys.D, sys.dt, states=list(sys.state_labels),
                 inputs=[mapping.get(n, n) for n in sys.input_labels],
                 outputs=list(sys.output_labels), name=sys.name)


def _axis_index(axis):
    if axis not in AXES:
        raise TwinrotorInputError(f"axis = {axis!r}: valid values are {', '.join(AXES)}")
    return AXES.index(axis)


def _minreal(sys, tol=1e-9):
    """Remove the uncontrollable, then the unobservable modes (orthonormal Krylov bases).

    ``control.minreal`` needs slycot for state-space systems; this is the textbook staircase
    with a rank tolerance ``tol`` relative to the largest singular value.
    """
    A, B, C, D = sys.A, sys.B, sys.C, sys.D
    Q = _krylov_basis(A, B, tol)
    A, B, C = Q.T @ A @ Q, Q.T @ B, C @ Q
    Q = _krylov_basis(A.T, C.T, tol)
    A, B, C = Q.T @ A @ Q, Q.T @ B, C @ Q
    return ct.ss(A, B, C, D, sys.dt)


def _structural(sys):
    """``sys`` without the states that no path of nonzero entries of A leads to from the input
    (B) or from which none leads to the output (C): uncontrollable or unobservable whatever the
    values, removed exactly before the numerical staircase of :func:`_minreal`."""
    A, B, C = sys.A, sys.B, sys.C
    G = A != 0  # G[i, j]: state j drives state i

    def reach(start, graph):
        seen, todo = set(start), list(start)
        while todo:
            j = todo.pop()
            for i in np.nonzero(graph[:, j])[0]:
                if int(i) not in seen:
                    seen.add(int(i))
                    todo.append(int(i))
        return seen

    fwd = reach([int(i) for i in np.nonzero(np.any(B != 0, axis=1))[0]], G)
    back = reach([int(j) for j in np.nonzero(np.any(C != 0, axis=0))[0]], G.T)
    keep = sorted(fwd & back)
    return ct.ss(A[np.ix_(keep, keep)], B[keep], C[:, keep], sys.D, sys.dt)


def _krylov_basis(A, B, tol):
    """Orthonormal basis of the controllable subspace span[B, AB, A^2 B, ...]."""
    n = A.shape[0]
    if n == 0:
        return np.zeros((0, 0))
    scale = max(np.linalg.norm(B), 1e-300)

    def orth(M, Q):
        if Q is not None and Q.shape[1]:
            for _ in range(2):  # re-orthogonalise against the basis so far
                M = M - Q @ (Q.T @ M)
        U, sv, _ = np.linalg.svd(M, full_matrices=False)
        return U[:, sv > tol * scale]

    Q = orth(B, None)
    new = Q
    while Q.shape[1] < n and new.shape[1]:
        new = orth(A @ new, Q)
        Q = np.hstack([Q, new])
    return Q


def _dsim(sys, x0, U):
    """Outputs (ny, N) of a discrete state-space system from x0 under inputs U (nu, N)."""
    A, B, C, D = sys.A, sys.B, sys.C, sys.D
    n = U.shape[1]
    X = np.empty((A.shape[0], n))
    x = np.asarray(x0, float)
    for k in range(n):
        X[:, k] = x
        x = A @ x + B @ U[:, k]
    return C @ X + D @ U
