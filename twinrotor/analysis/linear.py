"""Trim, linearisation and the discrete PID loops of the twin-rotor helicopter.

Operating point
    Pitch ``theta0`` with |theta0| <= ``plant.theta_max``, any yaw (the dynamics do not depend on
    psi; psi0 = 0 is used), both rates zero. :func:`trim` gives the voltages that hold it.

Linearisation
    :func:`jacobians` differentiates ``heli_ode`` (:func:`twinrotor.model.derive_dynamics`) with
    CasADi's automatic differentiation (``ca.jacobian``); :func:`linearize` wraps A, B and the
    disturbance matrix in a python-control :class:`~control.StateSpace` with labelled signals.

The discrete loop: what :func:`twinrotor.closed_loop.simulate` does, linearised
    This module does *not* approximate the discrete PID by its continuous counterpart. At the
    sampling period dt (``sim.dt``):

    - **plant**: the linearisation of the *true* plant (``config.true_plant()``) about the trim,
      discretised by zero-order hold (``ct.c2d(..., 'zoh')``): simulate holds u and d over each
      sample and integrates with RK4 at step dt, which reproduces the ZOH flow to O(dt^5) per step;
    - **PID** (:class:`twinrotor.params.PIDParams`), per axis, exactly the recursion of
      :func:`twinrotor.controllers.pid.pid_step`: integral_k = integral_{k-1} + e_k dt used in the
      same sample, derivative (s_k - s_{k-1}) / dt through the lag d_filter = tf (backward Euler),
      i.e. ``C(z) = Kp + Ki dt z/(z - 1) + Kd (z - 1)/((tf + dt) z - tf)`` from e to u;
    - **gravity feed-forward** (eq. 16), u_ff = k_ff m g l cos(theta) / K_pp of the controller's
      (nominal) model, linearised about theta0: u_ff ~ u_ff(theta0) - k_ff (m g l / K_pp)
      sin(theta0) (theta - theta0). It belongs to the controller (it acts on the measured
      pitch), so the loop's plant keeps its gravity stiffness m g l sin(theta0) (open-loop
      unstable for theta0 > 0) and the feed-forward's linearisation cancels it in the closed
      loop, as the nonlinear feed-forward cancels gravity in simulate. At theta0 = 0 both vanish
      and the pitch plant is a damped double integrator.

    Every block works in absolute signals (angles in rad, voltages in V); the affine terms of the
    linearisation (the trim, the feed-forward's constant) enter through a constant input ``one``
    (= 1), so a linear step response starts from exactly the state simulate starts from
    (:meth:`LoopModel.initial_state`: at rest at theta0, integrals zero, derivative memories at the
    initial error, previous rates zero, previous voltages and feed-forward at the trim times
    ``sim.start_trimmed``). Starting from rest with the derivative memory at the initial error,
    the derivative on the error and on minus the measurement give the same response to a
    reference step (no kick); both are modelled as configured.

    The feed-forward supplies the pitch gravity torque through u_theta only, so it also puts the
    cross torque K_yp u_ff on yaw. The yaw PID's integral must cancel it (with PID the step
    responses contain this yaw disturbance); the AFC measures it in T' and cancels it from the
    first sample. The linear loops contain it too, through ``one``: they are linearised about the
    trim, not about the feed-forward's voltages.

Loops and margins (:func:`loop_model`, :func:`margins`, :func:`analyze_loops`)
    The loop is broken at the plant input (the actuator voltage) of one axis; the loop transfer
    function L(z) is minus the transfer from a voltage injected there to the controller's output
    on that axis, with the other axis' loop closed (default: loop-at-a-time margins of the running
    two-axis system) or open. For PID-AFC the torque sensor (T' = K u of the previous sample)
    belongs to the plant side of the break: it measures the voltage the plant receives. For a
    discrete loop the frequency is omega in (0, pi/dt] rad/s and L is evaluated at
    z = exp(j omega dt); gain and phase margins are those of the Nyquist plot of L(exp(j omega dt))
    against -1 (:func:`control.stability_margins`), with the Nyquist criterion counting open-loop
    poles outside the unit circle; closed-loop stability means every pole strictly inside it.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import warnings

import casadi as ca
import control as ct
import numpy as np

from twinrotor.errors import TwinrotorInputError
from twinrotor.metrics import step_response_metrics
from twinrotor.model.derive import DISTURBANCE_NAMES, INPUT_NAMES, NX, STATE_NAMES, derive_dynamics, symbols
from twinrotor.model.plant import Plant, hover_voltages
from twinrotor.params import Config

__all__ = [
    "AXES", "CONTROLLER_INPUTS", "CONTROLLER_OUTPUTS", "jacobians", "trim", "linearize",
    "at_operating_point", "discrete_plant", "torque_sensor", "pid_controller", "LoopModel",
    "loop_model", "loop_transfer", "Margins", "margins", "disk_margin_mimo", "LoopAnalysis",
    "analyze_loops", "StepComparison", "step_comparison", "frequency_grid",
]

#: The two loops, in the order of the signals.
AXES = ("pitch", "yaw")
#: Inputs of every discrete controller model: references, measured state, measured torques of the
#: previous sample (used by AFC only), and the constant 1 that carries the affine terms.
CONTROLLER_INPUTS = ("r_theta", "r_psi") + STATE_NAMES + ("tau_theta", "tau_psi", "one")
#: Outputs of every discrete controller model: the voltages (V) and the pitch feed-forward (V).
CONTROLLER_OUTPUTS = INPUT_NAMES + ("u_ff",)
_TORQUES = ("tau_theta", "tau_psi")
_REFS = ("r_theta", "r_psi")


# ------------------------------------------------------------------------------------------------
# trim and linearisation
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
    A, B, Bd = _jac_at(plant, theta0, u0)
    outputs = STATE_NAMES if all_states else STATE_NAMES[:2]
    C = np.eye(NX)[: len(outputs)]
    return ct.ss(A, np.hstack([B, Bd]), C, np.zeros((len(outputs), 4)),
                 states=list(STATE_NAMES), inputs=list(INPUT_NAMES + DISTURBANCE_NAMES),
                 outputs=list(outputs), name=f"heli_lin_{_deg_label(theta0)}")


def at_operating_point(config: Config, theta0: float = 0.0, step=None) -> Config:
    """``config`` with the simulation started at rest at pitch ``theta0`` and stepped by ``step``.

    ``step`` = (pitch, yaw) step of the references (rad); default the config's own steps
    (``sim.ref_* - sim.theta0/psi0``, 20 deg each by default). The AFC's IN is then evaluated at
    theta0 (:meth:`Config.inertia_estimates` uses ``sim.theta0``), as the analysis assumes.
    """
    s = config.sim
    if step is None:
        step = (s.ref_pitch - s.theta0, s.ref_yaw - s.psi0)
    theta0 = _check_theta0(config.plant, theta0)
    return config.with_overrides([("sim.theta0", float(theta0)), ("sim.psi0", 0.0),
                                  ("sim.ref_pitch", float(theta0 + step[0])),
                                  ("sim.ref_yaw", float(step[1]))])


# ------------------------------------------------------------------------------------------------
# the discrete blocks
def discrete_plant(plant: Plant, theta0: float, dt: float) -> ct.StateSpace:
    """The linearised plant discretised by zero-order hold at ``dt`` (s), in absolute signals.

    x_{k+1} = Ad x_k + Bd [u_k; d_k; 1]: states :data:`STATE_NAMES` (absolute rad, rad/s), inputs
    ``u_theta, u_psi, d_theta, d_psi, one``, outputs every state. The input ``one`` (= 1) carries
    the affine term -A x0 - B u0 of the linearisation about x0 = [theta0, 0, 0, 0], u0 = trim.
    """
    u0 = trim(plant, theta0)
    A, B, Bd = _jac_at(plant, theta0, u0)
    x0 = np.array([theta0, 0.0, 0.0, 0.0])
    c = -(A @ x0 + B @ u0)
    sysc = ct.ss(A, np.column_stack([B, Bd, c]), np.eye(NX), np.zeros((NX, 5)),
                 states=list(STATE_NAMES), inputs=list(INPUT_NAMES + DISTURBANCE_NAMES) + ["one"],
                 outputs=list(STATE_NAMES), name="plant")
    return ct.c2d(sysc, dt, "zoh", name="plant")


def torque_sensor(plant: Plant, dt: float, inputs=INPUT_NAMES) -> ct.StateSpace:
    """The AFC's torque measurement T'_k = K u_{k-1} (N m): the true thrust gains, one sample old."""
    K = plant.K
    return ct.ss(np.zeros((2, 2)), np.eye(2), K, np.zeros((2, 2)), dt,
                 states=["u_prev_theta", "u_prev_psi"], inputs=list(inputs),
                 outputs=list(_TORQUES), name="sensor")


def pid_controller(config: Config, theta0: float = 0.0) -> ct.StateSpace:
    """The discrete PID of both axes with the pitch feed-forward, linearised about ``theta0``.

    Per axis, with e = r - y and s = e (``pid.derivative = error``) or -y (``measurement``),
    tf = ``pid.d_filter`` and dt = ``sim.dt``::

        integral_k = integral_{k-1} + e_k dt
        de_k       = (tf de_{k-1} + s_k - s_{k-1}) / (tf + dt)
        u_k        = Kp e_k + Ki integral_k + Kd de_k            (+ u_ff on pitch)

    States ``ie_*`` (integral), ``ds_*`` (s of the previous sample) and, if tf > 0, ``df_*``
    (previous filtered derivative). Inputs :data:`CONTROLLER_INPUTS`, outputs
    :data:`CONTROLLER_OUTPUTS` (``u_ff`` is the feed-forward alone, used by the AFC model).
    Anti-windup is not modelled (the linear analysis ignores saturation).
    """
    return _controller_from_equations(config, theta0, afc=None)


# ------------------------------------------------------------------------------------------------
# the loop
@dataclasses.dataclass
class LoopModel:
    """The linear discrete two-axis loop of one controller at one operating point.

    Attributes
    ----------
    controller : str
        ``"pid"`` or ``"pid-afc"``.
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
        The AFC's IN (kg m^2) per axis, None for PID.
    inertia_true : ndarray
        The true plant's effective inertias at theta0 (kg m^2).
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

    @property
    def ratio(self) -> np.ndarray | None:
        """rho = IN / J_true per axis (None for PID)."""
        return None if self.inertia is None else self.inertia / self.inertia_true

    def poles(self) -> np.ndarray:
        """Closed-loop poles (z-plane), sorted by decreasing magnitude."""
        p = np.linalg.eigvals(self.closed.A)
        return p[np.argsort(-np.abs(p), kind="stable")]

    def is_stable(self) -> bool:
        """Whether every closed-loop pole is strictly inside the unit circle."""
        return bool(np.max(np.abs(self.poles())) < 1.0)

    def initial_state(self) -> np.ndarray:
        """The closed-loop state simulate starts from.

        At rest at theta0; integrals zero; derivative memories at the initial error (or minus the
        initial angle); previous rates zero; and, as :func:`twinrotor.closed_loop.closed_loop_init`
        does, the previous voltages and feed-forward those of the trim of the controller's model
        times ``sim.start_trimmed`` (the helicopter held at rest before t = 0).
        """
        s = self.config.sim
        nom, pid = self.config.plant, self.config.pid
        e0 = {"theta": s.ref_pitch - s.theta0, "psi": s.ref_yaw - s.psi0}
        meas = pid.derivative == "measurement"
        mgl = nom.m_h * nom.g * nom.l_cm * math.cos(s.theta0)
        u_trim = s.start_trimmed * np.linalg.solve(nom.K, [mgl, 0.0])
        u_ff0 = s.start_trimmed * pid.k_ff * mgl / nom.K_pp
        x0 = np.zeros(self.closed.nstates)
        for i, name in enumerate(self.closed.state_labels):
            if name == "plant_theta":
                x0[i] = s.theta0
            elif name == "plant_psi":
                x0[i] = s.psi0
            elif name.startswith("ctrl_ds_"):
                ax = name[len("ctrl_ds_"):]
                x0[i] = -(s.theta0 if ax == "theta" else s.psi0) if meas else e0[ax]
            elif name == "ctrl_u_ff_prev":
                x0[i] = u_ff0
            elif name in ("sensor_u_prev_theta", "sensor_u_prev_psi"):
                x0[i] = u_trim[0 if name.endswith("theta") else 1]
        return x0


def loop_model(config: Config | None = None, controller: str = "pid", theta0: float = 0.0,
               step=None, inertia=None) -> LoopModel:
    """The linear discrete loop of ``controller`` at pitch ``theta0`` (module docstring).

    Parameters
    ----------
    config : Config, optional
        Plant, perturbation of the true plant, gains, AFC settings, ``sim.dt``; adapted by
        :func:`at_operating_point`.
    controller : {"pid", "pid-afc"}
    theta0 : float
        Operating pitch (rad); refused (:class:`TwinrotorInputError`) outside the pitch range or
        if the true or the nominal plant cannot hold it within the voltage limits.
    step : (float, float), optional
        Reference steps (rad) for :meth:`LoopModel.initial_state` and :func:`step_comparison`.
    inertia : (float, float), optional
        For ``"pid-afc"``: IN (kg m^2) overriding the configured estimate.

    Returns
    -------
    LoopModel
    """
    config = at_operating_point(config or Config(), theta0, step)
    true = config.true_plant()
    dt = config.sim.dt
    u0 = trim(true, theta0)
    trim(config.plant, theta0)  # the controller's model must be able to hold it too
    plant_d = discrete_plant(true, theta0, dt)
    if controller == "pid":
        ctrl, IN = pid_controller(config, theta0), None
        blocks = [plant_d]
    elif controller == "pid-afc":
        from twinrotor.analysis.afc_stability import afc_controller

        IN = config.inertia_estimates() if inertia is None else np.asarray(inertia, float)
        ctrl = afc_controller(config, theta0, IN)
        blocks = [plant_d, torque_sensor(true, dt)]
    else:
        raise TwinrotorInputError(f"controller = {controller!r}: the linear analysis covers "
                                  "pid and pid-afc")
    closed = ct.interconnect(
        [*blocks, ctrl], inplist=list(_REFS + DISTURBANCE_NAMES) + ["one"],
        inputs=list(_REFS + DISTURBANCE_NAMES) + ["one"],
        outlist=["theta", "psi", "ctrl.u_theta", "ctrl.u_psi"],
        outputs=["theta", "psi", "u_theta", "u_psi"], name=f"closed_{controller}",
        check_unused=False)
    # broken at the plant inputs: the plant (and the torque sensor) see v, the controller makes u
    plant_v = _renamed_inputs(plant_d, {"u_theta": "v_theta", "u_psi": "v_psi"})
    blocks_v = [plant_v] + ([torque_sensor(true, dt, ("v_theta", "v_psi"))]
                            if controller == "pid-afc" else [])
    go = ct.interconnect([*blocks_v, ctrl], inplist=["v_theta", "v_psi"],
                         inputs=["u_theta", "u_psi"],
                         outlist=["ctrl.u_theta", "ctrl.u_psi"], outputs=["ret_theta", "ret_psi"],
                         check_unused=False)
    broken = ct.ss(go.A, go.B, -go.C, -go.D, dt, inputs=["u_theta", "u_psi"],
                   outputs=["ret_theta", "ret_psi"], states=list(go.state_labels), name="L")
    J_true = true.inertia(theta0)
    return LoopModel(controller, config, float(theta0), dt, u0,
                     linearize(true, theta0), closed, broken, IN, J_true)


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
    L = model.broken
    if other == "closed":
        j = 1 - i
        E = np.zeros((2, 2))
        E[j, j] = 1.0
        # the return ratio is -u_c, so closing channel j is u_j = -ret_j: negative feedback
        L = ct.feedback(L, ct.ss([], [], [], E, model.dt), sign=-1)
    Li = ct.ss(L.A, L.B[:, [i]], L.C[[i], :], L.D[[i]][:, [i]], model.dt)
    Li = _minreal(Li)
    return ct.ss(Li.A, Li.B, Li.C, Li.D, model.dt, inputs=[INPUT_NAMES[i]],
                 outputs=[f"ret_{STATE_NAMES[i]}"], name=f"L_{axis}")


# ------------------------------------------------------------------------------------------------
# margins
@dataclasses.dataclass(frozen=True)
class Margins:
    """Stability margins of one SISO loop L (discrete or continuous).

    A field is None when the margin is infinite or undefined; ``reasons[field]`` then says why.

    Attributes
    ----------
    gain_margin_db : float or None
        Upper gain margin (dB): the smallest loop-gain increase that makes the closed loop unstable.
    gain_margin_lower_db : float or None
        Lower gain margin (dB, negative): the gain *reduction* that destabilises; only for loops
        that are open-loop unstable (conditionally stable).
    phase_margin_deg : float or None
        Phase margin (deg) at the gain crossover closest to instability.
    gain_crossover_rad_s, phase_crossover_rad_s : float or None
        Frequencies (rad/s) where |L| = 1 and where arg L = -180 deg (of the upper gain margin).
    disk_margin : float or None
        Balanced disk margin alpha (skew 0, :func:`control.disk_margins`): the closed loop stays
        stable when L is multiplied by any f = (1 + delta/2) / (1 - delta/2) with complex
        |delta| < alpha (simultaneous gain and phase changes; Blight, Dailey, Gangsaas 1994).
    disk_gain_margin_db, disk_phase_margin_deg : float or None
        The gain (dB) and phase (deg) margins guaranteed by that disk.
    peak_sensitivity : float or None
        Ms = max |1 / (1 + L)| over the frequency grid.
    peak_sensitivity_rad_s : float or None
        Its frequency (rad/s).
    open_loop_unstable : int
        Open-loop poles outside the unit circle (right half-plane for continuous L).
    closed_loop_stable : bool
        Whether 1 / (1 + L) is stable; if not, no margin is defined.
    reasons : dict
        Why a field is None.
    """

    axis: str
    gain_margin_db: float | None
    gain_margin_lower_db: float | None
    phase_margin_deg: float | None
    gain_crossover_rad_s: float | None
    phase_crossover_rad_s: float | None
    disk_margin: float | None
    disk_gain_margin_db: float | None
    disk_phase_margin_deg: float | None
    peak_sensitivity: float | None
    peak_sensitivity_rad_s: float | None
    open_loop_unstable: int
    closed_loop_stable: bool
    reasons: dict

    def as_dict(self) -> dict:
        """The fields as a JSON-safe dict (None for infinite or undefined, never NaN)."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out["reasons"] = dict(self.reasons)
        return out


def frequency_grid(dt: float | None, n: int = 4000, w_min: float = 1e-3) -> np.ndarray:
    """Log-spaced frequencies (rad/s) from ``w_min`` to the Nyquist frequency pi/dt (or 1e4 rad/s)."""
    w_max = math.pi / dt if dt else 1e4
    return np.logspace(math.log10(w_min), math.log10(w_max), n)


def margins(L, axis: str = "", omega=None) -> Margins:
    """Gain, phase and disk margins, crossovers and peak sensitivity of the SISO loop ``L``.

    Parameters
    ----------
    L : control.StateSpace
        SISO loop transfer function, discrete (margins on 0 < omega <= pi/dt) or continuous.
    axis : str
        Label stored in the result.
    omega : array_like, optional
        Frequency grid (rad/s).

    Returns
    -------
    Margins

    Classical margins come from :func:`control.stability_margins` (all crossings, ``returnall``)
    applied to the frequency response of ``L`` on ``omega`` (default :func:`frequency_grid`, 4000
    log-spaced points up to the Nyquist frequency), computed from the state space;
    each gain-margin candidate 1/|L| at a phase crossover is confirmed as a stability boundary by
    the closed-loop poles of k L just below and above it, so the reported upper (and, for an
    open-loop unstable L, lower) gain margin is the edge of the interval of stable gains that
    contains k = 1. Disk margins come from :func:`control.disk_margins` and the peak sensitivity
    max |1/(1 + L)| from the same grid. If the nominal closed loop is
    unstable, every margin is None with the reason.
    """
    dt = L.dt if L.isdtime() else None
    omega = frequency_grid(dt) if omega is None else np.asarray(omega, float)
    n_unst = int(np.sum(_unstable(L.poles(), dt)))
    reasons = {}
    stable = _closed_stable(L, 1.0)
    keys = ("gain_margin_db", "gain_margin_lower_db", "phase_margin_deg", "gain_crossover_rad_s",
            "phase_crossover_rad_s", "disk_margin", "disk_gain_margin_db",
            "disk_phase_margin_deg", "peak_sensitivity", "peak_sensitivity_rad_s")
    if not stable:
        r = float(np.max(np.abs(ct.feedback(L, 1).poles())))
        why = (f"undefined: the closed loop is unstable (largest closed-loop pole |z| = {r:.6g}"
               if dt else f"undefined: the closed loop is unstable (largest pole real part {r:.6g}")
        why += (f", {n_unst} open-loop pole(s) outside the {'unit circle' if dt else 'left half-plane'}"
                "); a margin measures the distance to instability of a stable loop")
        return Margins(axis, *([None] * len(keys)), n_unst, False, {k: why for k in keys})
    # The margins are found on the frequency response evaluated from the state space (solves at
    # z = exp(j w dt)): converting a discrete loop with poles clustered near z = 1 to a transfer
    # function, as stability_margins does for an LTI argument, loses every digit at dt = 1 ms.
    H = ct.frequency_response(L, omega).complex.ravel()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gm, pm, sm, wpc, wgc, wms = ct.stability_margins(
            (np.abs(H), np.degrees(np.unwrap(np.angle(H))), omega), returnall=True)
    gm, pm, wpc, wgc = (np.atleast_1d(np.asarray(a, float)) for a in (gm, pm, wpc, wgc))
    # upper and lower gain margins: edges of the interval of stable gains around k = 1
    up, lo = [], []
    for g, w in zip(gm, wpc):
        if not (np.isfinite(g) and g > 0) or abs(g - 1.0) < 1e-9:
            continue
        below, above = _closed_stable(L, g * (1 - 1e-6)), _closed_stable(L, g * (1 + 1e-6))
        if g > 1 and below and not above:
            up.append((g, w))
        elif g < 1 and above and not below:
            lo.append((g, w))
    if up:
        g, w = min(up)
        gm_db, w_pc = 20 * math.log10(g), float(w)
    else:
        gm_db = w_pc = None
        reasons["gain_margin_db"] = reasons["phase_crossover_rad_s"] = (
            "infinite: no phase crossover (arg L = -180 deg) where a gain increase destabilises; "
            "the closed loop stays stable for every larger loop gain")
    if lo:
        g, _ = max(lo)
        gm_lo_db = 20 * math.log10(g)
    else:
        gm_lo_db = None
        reasons["gain_margin_lower_db"] = (
            "not applicable: the open loop is stable, reducing the gain never destabilises"
            if n_unst == 0 else "none found: no phase crossover where a gain reduction destabilises")
    ok = np.isfinite(pm) & np.isfinite(wgc)
    if np.any(ok):
        k = int(np.argmin(np.abs(pm[ok])))
        pm_deg, w_gc = float(pm[ok][k]), float(wgc[ok][k])
    else:
        pm_deg = w_gc = None
        reasons["phase_margin_deg"] = reasons["gain_crossover_rad_s"] = (
            "infinite: |L| never crosses 1 on the frequency axis")
    dm, dgm, dpm = ct.disk_margins(L, omega, skew=0.0)
    dm, dgm, dpm = (_finite_or_none(v) for v in (dm, dgm, dpm))
    for key, v in (("disk_gain_margin_db", dgm), ("disk_phase_margin_deg", dpm)):
        if v is None:
            reasons[key] = "infinite: the disk contains every gain (phase) change"
    S = 1.0 / (1.0 + H)
    iS = int(np.argmax(np.abs(S)))
    return Margins(axis, gm_db, gm_lo_db, pm_deg, w_gc, w_pc, dm, dgm, dpm,
                   float(abs(S[iS])), float(omega[iS]), n_unst, True, reasons)


def disk_margin_mimo(L, omega=None, skew: float = 0.0) -> dict:
    """The two-axis (multi-loop) disk margin of the 2x2 loop ``L``: simultaneous, independent disk
    perturbations of both plant inputs.

    alpha = 1 / max_omega mu(S + (skew - 1)/2 I) with S = (I + L)^-1 and mu the structured
    singular value for two complex scalar blocks. :func:`control.disk_margins` needs slycot's
    ``ab13md`` for MIMO loops; it is used when available. Otherwise mu is computed here as the
    D-scaled upper bound min_d sigma_max(D M D^-1), D = diag(d, 1), which for two complex scalar
    blocks equals mu (Doyle 1982); the returned ``mu_lower`` at the worst frequency, the maximum
    over phi of the spectral radius of diag(1, exp(j phi)) M, is a lower bound that confirms it.

    Returns
    -------
    dict
        ``disk_margin``, ``disk_gain_margin_db``, ``disk_phase_margin_deg``, ``frequency_rad_s``
        (worst frequency), ``method``, ``mu_upper``, ``mu_lower``.
    """
    dt = L.dt if L.isdtime() else None
    omega = frequency_grid(dt) if omega is None else np.asarray(omega, float)
    H = np.moveaxis(ct.frequency_response(L, omega).complex, -1, 0)  # (N, 2, 2)
    M = np.linalg.inv(np.eye(2) + H) + 0.5 * (skew - 1.0) * np.eye(2)
    try:
        from slycot import ab13md  # noqa: F401
        dm, dgm, dpm = ct.disk_margins(L, omega, skew=skew)
        method = "control.disk_margins (slycot ab13md)"
        dm_all = ct.disk_margins(L, omega, skew=skew, returnall=True)[0]
        iw = int(np.argmin(dm_all))
        mu_up = 1.0 / float(dm)
    except ImportError:
        mu_all = _mu_upper_grid(M)
        iw = int(np.argmax(mu_all))
        mu_up = _mu_upper(M[iw])
        dm = 1.0 / mu_up
        dgm, dpm = _disk_gain_phase(dm, skew)
        method = "D-scaled upper bound of mu (exact for two complex scalar blocks)"
    return {"disk_margin": float(dm), "disk_gain_margin_db": _finite_or_none(dgm),
            "disk_phase_margin_deg": _finite_or_none(dpm), "frequency_rad_s": float(omega[iw]),
            "method": method, "mu_upper": float(mu_up), "mu_lower": _mu_lower(M[iw])}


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

    model: LoopModel
    other: str
    axes: dict
    two_axis: dict
    poles: np.ndarray
    wn: np.ndarray
    zeta: np.ndarray

    @property
    def stable(self) -> bool:
        return bool(np.max(np.abs(self.poles)) < 1.0)


def analyze_loops(model: LoopModel, other: str = "closed", omega=None) -> LoopAnalysis:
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

    cfg = model.config.with_overrides([("disturbance.kind", "none")])
    if duration is not None:
        cfg = cfg.with_overrides([("sim.duration", float(duration))])
    n = cfg.n_steps
    s = cfg.sim
    U = np.zeros((5, n))
    U[0], U[1], U[4] = s.ref_pitch, s.ref_yaw, 1.0
    Y = _dsim(model.closed, model.initial_state(), U)
    t = np.arange(n) * s.dt
    ref, y0 = (s.ref_pitch, s.ref_yaw), (s.theta0, s.psi0)
    m_lin = step_response_metrics(t, Y[:2], ref, y0, s.settle_band, s.sse_window)
    tr = simulate(model.controller, cfg)
    nl = tr.states[:2]
    sat = tuple(tr.metrics[a]["saturation_fraction"] if tr.metrics[a] else None for a in AXES)
    m_nl = {"pitch": tr.metrics["pitch"], "yaw": tr.metrics["yaw"], "diverged": tr.diverged}
    return StepComparison(t, Y[:2], nl, Y[2:4], m_lin, m_nl, sat)


# ------------------------------------------------------------------------------------------------
# helpers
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


def _jac_at(plant, theta0, u0):
    x0 = [theta0, 0.0, 0.0, 0.0]
    A, B, Bd = jacobians()(x0, u0, [0.0, 0.0], plant.vector())
    return np.array(A), np.array(B), np.array(Bd)


def _deg_label(theta0):
    return f"{math.degrees(theta0):+.3g}deg".replace("+", "p").replace("-", "m").replace(".", "_")


def _renamed_inputs(sys, mapping):
    return ct.ss(sys.A, sys.B, sys.C, sys.D, sys.dt, states=list(sys.state_labels),
                 inputs=[mapping.get(n, n) for n in sys.input_labels],
                 outputs=list(sys.output_labels), name=sys.name)


def _axis_index(axis):
    if axis not in AXES:
        raise TwinrotorInputError(f"axis = {axis!r}: valid values are {', '.join(AXES)}")
    return AXES.index(axis)


def _controller_from_equations(config, theta0, afc):
    """The linear discrete controller typed as equations in SX; matrices by ca.jacobian (exact,
    the equations being linear). ``afc`` None (PID) or a dict of the AFC's numbers."""
    pid, dt = config.pid, config.sim.dt
    nom = config.plant
    tf = pid.d_filter
    sig = {n: ca.SX.sym(n) for n in CONTROLLER_INPUTS}
    states, nxt = [], []
    u = []
    for ax, name in (("pitch", "theta"), ("yaw", "psi")):
        kp, ki, kd = (getattr(pid, f"{g}_{ax}") for g in ("kp", "ki", "kd"))
        e = sig[f"r_{name}"] - sig[name]
        s = -sig[name] if pid.derivative == "measurement" else e
        ie, ds = ca.SX.sym(f"ie_{name}"), ca.SX.sym(f"ds_{name}")
        integral = ie + e * dt
        if tf > 0:
            df = ca.SX.sym(f"df_{name}")
            de = (tf * df + (s - ds)) / (tf + dt)
            states += [ie, ds, df]
            nxt += [integral, s, de]
        else:
            de = (s - ds) / dt
            states += [ie, ds]
            nxt += [integral, s]
        u.append(kp * e + ki * integral + kd * de)
    # eq. (16) linearised about theta0, the controller's (nominal) model
    ff_gain = pid.k_ff * nom.m_h * nom.g * nom.l_cm / nom.K_pp
    u_ff = ff_gain * ((math.cos(theta0) + math.sin(theta0) * theta0) * sig["one"]
                      - math.sin(theta0) * sig["theta"])
    u[0] = u[0] + u_ff
    if afc is not None:
        # eqs (19)-(21) with schemes.py's timing: alpha'_k = (w_k - w_{k-1})/dt, T' = K u_{k-1}
        w = [sig["theta_dot"], sig["psi_dot"]]
        w_prev = [ca.SX.sym("w_prev_theta"), ca.SX.sym("w_prev_psi")]
        ff_prev = ca.SX.sym("u_ff_prev")
        K_nom = nom.K
        tau_ff = [K_nom[0, 0] * ff_prev, K_nom[1, 0] * ff_prev]
        q = []
        for i, name in enumerate(("theta", "psi")):
            alpha = (w[i] - w_prev[i]) / dt
            tau = sig[f"tau_{name}"] - (1.0 - afc["ff_in_estimate"]) * tau_ff[i]
            q.append(afc["WF"][i] * (tau - afc["IN"][i] * alpha))  # eqs (19)-(20)
        Kinv = np.linalg.inv(K_nom)
        for i in range(2):
            u[i] = u[i] + Kinv[i, 0] * q[0] + Kinv[i, 1] * q[1]
        states += [*w_prev, ff_prev]
        nxt += [*w, u_ff]
    c = ca.vertcat(*states)
    inp = ca.vertcat(*[sig[n] for n in CONTROLLER_INPUTS])
    f_next, f_out = ca.vertcat(*nxt), ca.vertcat(u[0], u[1], u_ff)
    F = ca.Function("lin_ctrl", [c, inp], [ca.jacobian(f_next, c), ca.jacobian(f_next, inp),
                                           ca.jacobian(f_out, c), ca.jacobian(f_out, inp)])
    A, B, C, D = (np.array(m) for m in F(np.zeros(c.numel()), np.zeros(inp.numel())))
    return ct.ss(A, B, C, D, dt, states=[str(x) for x in states], inputs=list(CONTROLLER_INPUTS),
                 outputs=list(CONTROLLER_OUTPUTS), name="ctrl")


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


def _unstable(poles, dt):
    poles = np.asarray(poles)
    return np.abs(poles) > 1.0 + 1e-6 if dt else poles.real > 1e-6


def _closed_stable(L, k):
    p = ct.feedback(k * L, 1).poles()
    dt = L.dt if L.isdtime() else None
    return bool(np.all(np.abs(p) < 1.0)) if dt else bool(np.all(p.real < 0.0))


def _mu_upper_grid(M):
    """D-scaled bound sigma_max(D M D^-1) minimised over a grid of d, for every frequency."""
    d = np.logspace(-6, 6, 241)
    a, b, c, e = M[:, 0, 0], M[:, 0, 1], M[:, 1, 0], M[:, 1, 1]
    Ms = np.empty((M.shape[0], d.size, 2, 2), complex)
    Ms[..., 0, 0] = a[:, None]
    Ms[..., 0, 1] = b[:, None] * d[None, :]
    Ms[..., 1, 0] = c[:, None] / d[None, :]
    Ms[..., 1, 1] = e[:, None]
    return np.linalg.svd(Ms, compute_uv=False)[..., 0].min(axis=1)


def _mu_upper(M):
    from scipy.optimize import minimize_scalar

    def f(logd):
        D = np.diag([math.exp(logd), 1.0])
        return np.linalg.svd(D @ M @ np.linalg.inv(D), compute_uv=False)[0]

    grid = np.linspace(-14, 14, 281)
    vals = [f(g) for g in grid]
    g0 = grid[int(np.argmin(vals))]
    res = minimize_scalar(f, bounds=(g0 - 0.2, g0 + 0.2), method="bounded",
                          options={"xatol": 1e-10})
    return float(min(res.fun, min(vals)))


def _mu_lower(M):
    from scipy.optimize import minimize_scalar

    def neg(phi):
        U = np.diag([1.0, np.exp(1j * phi)])
        return -np.max(np.abs(np.linalg.eigvals(U @ M)))

    grid = np.linspace(-math.pi, math.pi, 721)
    vals = [neg(g) for g in grid]
    g0 = grid[int(np.argmin(vals))]
    res = minimize_scalar(neg, bounds=(g0 - 0.01, g0 + 0.01), method="bounded",
                          options={"xatol": 1e-12})
    return float(-min(res.fun, min(vals)))


def _disk_gain_phase(dm, skew):
    # as control.disk_margins: the real-axis intercepts of the disk
    g_min = (1 - 0.5 * dm * (1 - skew)) / (1 + 0.5 * dm * (1 + skew))
    den = 1 - 0.5 * dm * (1 + skew)
    if den <= 0:
        return math.inf, 90.0
    g_max = (1 + 0.5 * dm * (1 - skew)) / den
    dgm = 20 * math.log10(min(1 / g_min, g_max)) if g_min > 0 else math.inf
    c = (1 + g_min * g_max) / (g_min + g_max)
    dpm = math.degrees(math.acos(c)) if abs(c) < 1 else math.inf
    return dgm, dpm


def _finite_or_none(v):
    v = float(np.asarray(v).ravel()[0]) if np.ndim(v) else float(v)
    return v if math.isfinite(v) else None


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
