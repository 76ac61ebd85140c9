"""The design model of the model-based schemes (``lqr-i``, ``mpc``): the plant the configuration
runs, linearised where it runs, sampled at the controller's period, with its rotor lag and its
I/O delay; and the designs on it (the discrete LQR, the steady-state Kalman filter).

How the model is built (:func:`design_model`)
    The simulation's own plant step (:func:`twinrotor.model.hardware.plant_step`: RK4 of the
    derived dynamics at ``sim.dt``, with the rotors' first-order thrust lag, tau =
    ``actuator.tau_*``, when ``actuator.model = lag``) of the configuration's *nominal* plant
    (``config.plant``: the preset, ``--plant FILE`` or an identified ``--config
    DIR/identified.toml``; never the perturbed plant the simulation integrates) is differentiated
    by ``ca.jacobian`` at the hover trim at pitch theta0 (rates zero, the thrust at the trim
    voltages): x_{j+1} = a x_j + b u_j + g d_j per sample dt. Over the controller's period
    Ts = m dt the samples compose, the command of each sample being the one the I/O delay
    D = ``sim.io_delay`` (whole samples of dt: the command computed at sample k reaches the
    plant at sample k + D; 0 where the configuration has no such key) makes it: at sample j of
    the period, the command of l_j = ceil((D - j) / m) periods ago (0 for j >= D). So

        x_{k+1} = A x_k + sum_l B_l u_{k-l} + G d_k,     A = a^m,
        B_l = sum over j with l_j = l of a^(m-1-j) b,    G = sum_j a^(m-1-j) g,

    x the deviation from the trim: theta, psi, theta_dot, psi_dot and, with the lag, the thrust
    voltages thrust_theta, thrust_psi; u the commanded voltages, d the disturbance torques (N m)
    on the axes. The pitch stops, the dead zone (unit slope away from it) and Coulomb friction
    (``friction.model = coulomb``, whose tanh has a slope of F_c / 0.01 rad/s at rest) are left
    out: they do not act at the trim.

The schemes' command is the gravity feed-forward u_ff = k_ff m g l_cm cos(theta) / K_pp (eq. 16,
:func:`twinrotor.controllers.pid.feedforward`, of the measured pitch) plus what they decide;
:meth:`DesignModel.augmented` puts the feed-forward's Jacobian F inside the model (u = F x + du),
holds the last L = ceil(D / m) commands as states (the z^-D chain) and appends the integrals of
the angle errors, the model the LQR and the MPC design their gains on.

The Kalman filter (:func:`kalman_gain`) estimates x and an input disturbance d (a torque on each
axis, a random walk) from the encoders' angles: the steady-state gain of the model augmented
with d, from the discrete Riccati equation (scipy's ``solve_discrete_are`` of the dual problem).
The measurement noise is the encoders' quantisation, a uniform error of variance q^2 / 12 with
q = 2 pi / ``sensor.counts_*``, plus ``sensor.noise_*``^2; the process noise is stated by
``{scheme}.kf_dist_*`` (the disturbance's random walk, N m per square root of a second) and
``{scheme}.kf_torque_*`` (a white torque on the axes, N m per square root of hertz).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import warnings
import weakref

import casadi as ca
import numpy as np

from twinrotor.components import (
    PARAMS, Derived, Param, axis_params, recorded_config, remember_reads, replay_reads,
)
from twinrotor.errors import TwinrotorInputError
from twinrotor.model.plant import PARAM_NAMES, hover_voltages

__all__ = ["DesignModel", "design_model", "config_model", "io_delay", "MAX_PAST", "observer_params",
           "FILTER_STATES", "PLANT_STATES", "kalman_gain", "kalman_design", "dlqr",
           "measurement_noise", "matrix_derived", "read_matrix", "embed", "per_config"]

#: The most past commands a design holds (the z^-D chain in controller periods).
MAX_PAST = 5
#: The plant states of every design model (the thrust voltages inert without a rotor lag).
PLANT_STATES = ("theta", "psi", "theta_dot", "psi_dot", "thrust_theta", "thrust_psi")
#: The Kalman filter's states: the plant's and the input disturbance torques.
FILTER_STATES = PLANT_STATES + ("d_theta", "d_psi")

def observer_params(prefix: str, dist, torque) -> tuple:
    """The state-estimate parameters of a scheme (group ``prefix``): ``{prefix}.observer``
    (``kalman`` | ``loop``, a build option), the process noise ``{prefix}.kf_dist_*`` and
    ``{prefix}.kf_torque_*`` with the defaults ``dist`` and ``torque`` (pitch, yaw)."""
    return (
        Param(f"{prefix}.observer", "kalman", "-", "state estimate: kalman (a steady-state Kalman "
              "filter of angles, rates, thrust and input disturbance torques from the encoder "
              "angles) or loop (the loop estimator's rates, the thrust of the lag model, no "
              "disturbance estimate: the idealised lab design)", choices=("kalman", "loop"),
              build=True, digest_optional=True),
        *axis_params(f"{prefix}.kf_dist", tuple(dist), "N m/s^0.5", "Kalman filter: intensity "
                     "of the input disturbance torque's random walk (process noise)", lo=1e-9,
                     hi=1e6, digest_optional=True),
        *axis_params(f"{prefix}.kf_torque", tuple(torque), "N m s^0.5", "Kalman filter: "
                     "intensity of a white torque on the axis (process noise)", lo=0.0, hi=1e6,
                     digest_optional=True),
    )


@dataclasses.dataclass(frozen=True, eq=False)
class DesignModel:
    """The plant linearised at a trim and sampled at the controller's period (module docstring).

    Attributes
    ----------
    Ts, dt : float
        The controller's period and the simulation's sample (s), Ts = m dt.
    m, delay, n_past : int
        Samples per period, the I/O delay D (samples of dt), the past commands it needs L.
    theta0 : float
        Pitch of the trim (rad).
    lag : bool
        Whether the rotor lag's thrust states are in it.
    states : tuple of str
        The states (:data:`PLANT_STATES`, without the thrust voltages when ``lag`` is False).
    A : ndarray (n, n)
    B : ndarray (n_past + 1, n, 2)
        ``B[l]`` multiplies the command of l periods ago (V).
    G : ndarray (n, 2)
        The disturbance torques' input (per N m).
    C : ndarray (2, n)
        The angles.
    F : ndarray (2, n)
        The feed-forward's Jacobian d u_ff / dx at the trim (V per state unit).
    x_trim : ndarray (n,)
        The trim, absolute: [theta0, 0, 0, 0] and the trim voltages as thrust.
    u_trim : ndarray (2,)
        The trim voltages (V).
    dtau_g : float
        d tau_g,theta / d theta at the trim (N m/rad): the gravity torque's slope that A holds.
    tau_g0 : tuple of float
        tau_g at the trim (N m, eq. 7's gravity torques, pitch and yaw).
    """

    Ts: float
    dt: float
    m: int
    delay: int
    n_past: int
    theta0: float
    lag: bool
    states: tuple
    A: np.ndarray
    B: np.ndarray
    G: np.ndarray
    C: np.ndarray
    F: np.ndarray
    x_trim: np.ndarray
    u_trim: np.ndarray
    dtau_g: float
    tau_g0: tuple = (0.0, 0.0)

    @property
    def n(self) -> int:
        """The number of plant states."""
        return len(self.states)

    def augmented(self, integrals: bool = True, min_past: int = 0):
        """``(Aa, Ba, names)``: the model with the feed-forward inside, the past commands and
        (``integrals``) the angle errors' integrals as states, the decided voltage du as input.

        x+ = A x + B_0 (F x + du) + sum_{l >= 1} B_l c_l, c_1+ = F x + du, c_{l+1}+ = c_l,
        q+ = q + Ts C x: state [x, c_1 .. c_L, q] (names :attr:`states`, ``c{l}_theta``,
        ``c{l}_psi``, ``q_theta``, ``q_psi``), with at least ``min_past`` past commands (those
        beyond :attr:`n_past` do not act on the plant: a cost on the command's change needs c_1).
        """
        n, L = self.n, max(self.n_past, min_past)
        ni = 2 if integrals else 0
        N = n + 2 * L + ni
        Aa, Ba = np.zeros((N, N)), np.zeros((N, 2))
        Aa[:n, :n] = self.A + self.B[0] @ self.F
        Ba[:n] = self.B[0]
        for ell in range(1, self.n_past + 1):
            Aa[:n, n + 2 * (ell - 1):n + 2 * ell] = self.B[ell]
        if L:
            Aa[n:n + 2, :n] = self.F
            Ba[n:n + 2] = np.eye(2)
            for ell in range(1, L):
                Aa[n + 2 * ell:n + 2 * ell + 2, n + 2 * (ell - 1):n + 2 * ell] = np.eye(2)
        if integrals:
            Aa[N - 2:, :n] = self.Ts * self.C
            Aa[N - 2:, N - 2:] = np.eye(2)
        names = self.states + tuple(f"c{ell}_{ax}" for ell in range(1, L + 1)
                                    for ax in ("theta", "psi")) + (("q_theta", "q_psi")
                                                                   if integrals else ())
        return Aa, Ba, names

    def filter_model(self):
        """``(Af, Gf, Cf)``: the model with the disturbance torques as states (a constant over the
        period: d+ = d), the output the angles; the commands are its known inputs."""
        n = self.n
        Af = np.block([[self.A, self.G], [np.zeros((2, n)), np.eye(2)]])
        return Af, np.vstack([self.G, np.zeros((2, 2))]), np.hstack([self.C, np.zeros((2, 2))])

    def describe(self) -> dict:
        """The model's states and structure, JSON-ready (``twinrotor margins`` prints it)."""
        return {"states": list(self.states), "sample_period_s": self.Ts,
                "theta0_rad": self.theta0, "io_delay_samples": self.delay,
                "past_commands": self.n_past, "rotor_lag": self.lag,
                "built_from": "ca.jacobian of the simulation's plant step (RK4"
                              + (" with the rotor lag" if self.lag else "")
                              + ") of the nominal plant at the hover trim, composed over the "
                              f"period of {self.m} sample(s)"
                              + (f" with the I/O delay of {self.delay} sample(s)" if self.delay
                                 else "")}


def io_delay(config) -> int:
    """The configuration's I/O delay in samples of ``sim.dt`` (``sim.io_delay``; 0 where the
    configuration has no such key)."""
    return int(config.value("sim.io_delay")) if "sim.io_delay" in PARAMS else 0


def config_model(config, theta0: float, Ts: float | None = None, k_ff: float = 1.0) -> DesignModel:
    """The :class:`DesignModel` of ``config`` at the trim at ``theta0`` sampled at ``Ts``
    (default ``sim.dt``), with the feed-forward gain ``k_ff``."""
    v = config.value
    dt = float(v("sim.dt"))
    Ts = dt if Ts is None else float(Ts)
    m = int(round(Ts / dt))
    lag = v("actuator.model") == "lag"
    tau = (float(v("actuator.tau_pitch")), float(v("actuator.tau_yaw"))) if lag else None
    return design_model(config.plant, tau, float(theta0), dt, m, io_delay(config), float(k_ff))


@functools.lru_cache(maxsize=128)
def design_model(plant, tau, theta0: float, dt: float, m: int, delay: int,
                 k_ff: float = 1.0) -> DesignModel:
    """The design model (module docstring) of the nominal ``plant`` with the rotor lag ``tau``
    (per axis, s; None: no lag) at the trim at ``theta0``, per period of ``m`` samples of ``dt``,
    with the I/O delay ``delay`` (samples of dt) and the feed-forward gain ``k_ff``."""
    from twinrotor.controllers.pid import feedforward
    from twinrotor.model.hardware import HW_KEYS, plant_step

    if m < 1:
        raise TwinrotorInputError(f"the design period must be at least one sample, got m = {m}")
    lag = tau is not None
    u0 = hover_voltages(plant, theta0)
    # the dead zone's sign has no derivative at exactly 0 V: take the Jacobian off it there
    u_lin = np.where(np.abs(u0) < 1e-9, 1e-9, u0)
    x, vs, u, d = ca.SX.sym("x", 4), ca.SX.sym("v", 2), ca.SX.sym("u", 2), ca.SX.sym("d", 2)
    p, hw, h = ca.SX.sym("p", len(PARAM_NAMES)), ca.SX.sym("hw", len(HW_KEYS)), ca.SX.sym("h")
    x_next, v_next, _ = plant_step(lag, False, False)(x, vs, u, d, p, hw, h)
    xa, xa_next = (ca.vertcat(x, vs), ca.vertcat(x_next, v_next)) if lag else (x, x_next)
    jac = ca.Function("design_jacobians", [x, vs, u, d, p, hw, h],
                      [ca.jacobian(xa_next, xa), ca.jacobian(xa_next, u), ca.jacobian(xa_next, d)])
    hw0 = np.zeros(len(HW_KEYS))
    if lag:
        hw0[0:2] = tau
    x0 = np.array([theta0, 0.0, 0.0, 0.0])
    a, b, g = (np.array(M) for M in jac(x0, u_lin, u_lin, np.zeros(2), plant.vector(), hw0, dt))
    n = a.shape[0]
    L = -(-delay // m) if delay else 0  # ceil(D / m)
    A, B, G = np.eye(n), np.zeros((L + 1, n, 2)), np.zeros((n, 2))
    for j in range(m):  # sample j of the period, its command l_j periods old
        ell = max(0, -(-(delay - j) // m))
        A, B, G = a @ A, np.einsum("ij,ljk->lik", a, B), a @ G
        B[ell] += b
        G += g
    th = ca.SX.sym("th")
    u_ff = feedforward()(th, k_ff, plant.m_h * plant.g * plant.l_cm / plant.K_pp)
    dff = float(ca.Function("dff", [th], [ca.jacobian(u_ff, th)])(theta0))
    F = np.zeros((2, n))
    F[0, 0] = dff
    C = np.eye(n)[:2]
    states = PLANT_STATES if lag else PLANT_STATES[:4]
    x_trim = np.r_[x0, u0] if lag else x0
    # the gravity torque's slope at the trim (tau_g = -m g l_cm cos theta, eq. 7)
    dtau_g = plant.m_h * plant.g * plant.l_cm * math.sin(theta0)
    # tau_g at the trim by the same function the observer's prediction evaluates at the state
    from twinrotor.model.derive import manipulator_terms

    tau_g0 = tuple(float(t) for t in np.array(manipulator_terms()(
        np.array([theta0, 0.0, 0.0, 0.0]), plant.vector())[2]).ravel())
    return DesignModel(Ts=m * dt, dt=dt, m=m, delay=int(delay), n_past=L, theta0=theta0, lag=lag,
                       states=states, A=A, B=B, G=G, C=C, F=F, x_trim=x_trim, u_trim=u0,
                       dtau_g=dtau_g, tau_g0=tau_g0)


def dlqr(A, B, Q, R, N=None):
    """The discrete LQR gain K (u = -K x) of ``(A, B)`` with weights ``Q``, ``R`` and the cross
    weight ``N`` (cost x'Qx + u'Ru + 2 x'N u; default 0), and the Riccati solution: ``(K, P)``
    (scipy's ``solve_discrete_are``)."""
    import scipy.linalg as sla

    N = np.zeros(B.shape) if N is None else N
    with warnings.catch_warnings():  # a degenerate weight: the caller reports the failure
        warnings.simplefilter("ignore", RuntimeWarning)
        P = sla.solve_discrete_are(A, B, Q, R, s=N)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A + N.T)
    return K, P


def measurement_noise(config) -> np.ndarray:
    """The encoders' measurement-noise covariance (rad^2, 2 x 2): q^2 / 12 + sigma^2 per axis,
    q = 2 pi / ``sensor.counts_*``, sigma = ``sensor.noise_*`` (module docstring)."""
    v = config.value
    var = [(2 * math.pi / v(f"sensor.counts_{ax}")) ** 2 / 12.0 + v(f"sensor.noise_{ax}") ** 2
           for ax in ("pitch", "yaw")]
    return np.diag(var)


def kalman_gain(model: DesignModel, R, dist, torque):
    """The steady-state Kalman filter of ``model`` with its disturbance torques as states.

    Parameters
    ----------
    model : DesignModel
    R : array (2, 2)
        Measurement-noise covariance (rad^2).
    dist, torque : array (2,)
        Intensities of the disturbance's random walk (N m/s^0.5) and of the white torque on the
        axes (N m s^0.5).

    Returns
    -------
    (Kf, P) : the filter gain (n + 2, 2) of the correction x_k|k = x_k|k-1 + Kf (y_k - C
    x_k|k-1) and the prior covariance P (the solution of the filter's Riccati equation), with
    the process noise Q = blockdiag(G S G' / Ts, diag(dist^2) Ts), S = diag(torque^2).
    """
    Af, Gf, Cf = model.filter_model()
    Q, Rn = kalman_noise(model, dist, torque), np.asarray(R, float)
    import scipy.linalg as sla

    with warnings.catch_warnings():  # a degenerate noise: the caller reports the failure
        warnings.simplefilter("ignore", RuntimeWarning)
        P = sla.solve_discrete_are(Af.T, Cf.T, Q, Rn)
    Kf = P @ Cf.T @ np.linalg.inv(Cf @ P @ Cf.T + Rn)
    return Kf, P


def kalman_noise(model: DesignModel, dist, torque) -> np.ndarray:
    """The process-noise covariance of :func:`kalman_gain` (per period)."""
    n, Ts = model.n, model.Ts
    Q = np.zeros((n + 2, n + 2))
    Q[:n, :n] = model.G @ np.diag(np.square(torque)) @ model.G.T / Ts
    Q[n:, n:] = np.diag(np.square(dist)) * Ts
    return Q


def kalman_design(config, model: DesignModel, prefix: str):
    """:func:`kalman_gain` of ``model`` with ``config``'s noise (module docstring; the process
    noise of the scheme ``prefix``), refused with a message naming the keys when the Riccati
    equation has no solution."""
    v = config.value
    dist = (v(f"{prefix}.kf_dist_pitch"), v(f"{prefix}.kf_dist_yaw"))
    torque = (v(f"{prefix}.kf_torque_pitch"), v(f"{prefix}.kf_torque_yaw"))
    try:
        return _kalman_cached(model, tuple(map(float, np.diag(measurement_noise(config)))),
                              tuple(map(float, dist)), tuple(map(float, torque)))
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise TwinrotorInputError(f"the Kalman filter's Riccati equation has no solution for "
                                  f"{prefix}.kf_dist_* = {dist}, {prefix}.kf_torque_* = {torque} "
                                  f"({type(exc).__name__})") from None


@functools.lru_cache(maxsize=64)
def _kalman_cached(model, r, dist, torque):
    return kalman_gain(model, np.diag(r), dist, torque)


def embed(M, names_from, names_to, axis: int = 1) -> np.ndarray:
    """``M`` with its columns (``axis`` 1) or rows (0) named ``names_from`` placed at those of
    ``names_to`` (zeros elsewhere): a design of a smaller model in a fixed layout."""
    M = np.asarray(M, float)
    shape = list(M.shape)
    shape[axis] = len(names_to)
    out = np.zeros(shape)
    for i, name in enumerate(names_from):
        j = names_to.index(name)
        if axis == 1:
            out[:, j] = M[:, i]
        else:
            out[j] = M[i]
    return out


def matrix_derived(prefix: str, name: str, shape, fn, doc: str) -> tuple:
    """:class:`Derived` entries ``{prefix}.{name}_{i}_{j}`` of the matrix ``fn(config)`` of
    ``shape`` (an entry beyond the matrix's own shape is 0)."""
    def entry(i, j, config):
        M = np.atleast_2d(np.asarray(fn(config), float))
        return float(M[i, j]) if i < M.shape[0] and j < M.shape[1] else 0.0

    return tuple(Derived(f"{prefix}.{name}_{i}_{j}", "-", f"{doc} [{i}, {j}]",
                         functools.partial(entry, i, j))
                 for i in range(shape[0]) for j in range(shape[1]))


def read_matrix(ctx, prefix: str, name: str, shape, rows=None, cols=None):
    """The SX matrix of :func:`matrix_derived`'s entries in a step; with ``rows`` or ``cols``
    (indices) only those entries are read, the others structural zeros (entries the build's
    structure leaves at 0, e.g. the thrust states without a rotor lag: the step then neither
    reads nor multiplies them)."""
    rows = range(shape[0]) if rows is None else set(rows)
    cols = range(shape[1]) if cols is None else set(cols)
    return ca.vertcat(*[ca.horzcat(*[ctx.param(f"{prefix}.{name}_{i}_{j}")
                                     if i in rows and j in cols else ca.SX(1, 1)
                                     for j in range(shape[1])]) for i in range(shape[0])])


def per_config(fn):
    """``fn(config, *args)`` remembered for the configuration object itself (and ``args``): the
    derived entries of a parameter vector all read one design, which is computed once per
    configuration (a :class:`~twinrotor.params.Config` is immutable). On a configuration that
    records its reads (:meth:`twinrotor.params.Variants.evaluate`) the result remembered for the
    configuration it records is returned and the keys its computation read are counted again
    (:func:`~twinrotor.components.remember_reads`)."""
    memo = {}

    @functools.wraps(fn)
    def wrapper(config, *args):
        # a recording of a configuration (Variants.evaluate) shares the configuration's entry,
        # its reads counted again; an entry made without recording is made again with it
        of = recorded_config(config)
        recording = of is not config
        key = (id(of),) + args
        hit = memo.get(key)
        if hit is not None and hit[0]() is of and (hit[2] is not None or not recording):
            replay_reads(config, hit[2])
            return hit[1]
        out, reads = remember_reads(config, lambda: fn(config, *args))
        if len(memo) >= 256:
            memo.clear()
        memo[key] = (weakref.ref(of), out, reads)
        return out

    return wrapper
