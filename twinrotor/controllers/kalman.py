"""The state estimate of the model-based schemes (``lqr-i``, ``mpc``): a steady-state Kalman filter
with input-disturbance states on the design model, and the past commands it predicts with.

:class:`ModelObserver` is a :class:`~twinrotor.controllers.base.Part`. Its state is the filter's
prediction x_k|k-1 of the plant (:data:`~twinrotor.controllers.design.FILTER_STATES`: angles,
rates, the rotors' thrust voltages and the disturbance torques d, absolute values ``kf_*``) and
the last :data:`~twinrotor.controllers.design.MAX_PAST` commands the controller applied
(``c1_*`` .. , V, after its saturation at the nominal voltage limits): the z^-D chain of the I/O
delay, in controller periods. At each of the controller's samples (``{scheme}.observer =
kalman``):

- correct with the encoders' angles y: x_k|k = x_k|k-1 + L (y_k - C x_k|k-1), L the
  steady-state gain of :func:`~twinrotor.controllers.design.kalman_gain` (DARE of the design
  model augmented with d, noise from the encoders' quantisation and ``{scheme}.kf_dist_*``,
  ``{scheme}.kf_torque_*``);
- the scheme computes its command u_k from x_k|k;
- predict: x_k+1|k = x_t + Af (x_k|k - x_t) + sum_l B_l (u_{k-l} - u_t) + G tau_c, with x_t,
  u_t the trim of the design model, the past commands from the chain, and tau_c the gravity
  torque of the derived model (tau_g of :func:`twinrotor.model.derive.manipulator_terms`) at the
  estimated pitch minus its linearisation at the trim, so that the filter's gravity is the
  model's own at every pitch and d estimates the external torque alone.

With ``{scheme}.observer = loop`` (the idealised lab design) x_k|k is the measured angles, the loop
estimator's rates, the thrust of the lag model's prediction and d = 0.

The disturbance estimate gives the schemes their steady-state target (:func:`target`): the
voltages that hold the reference against the estimated torques in the nominal plant,
u_s = -K^-1 (tau_g(r) + d), the thrust at u_s, the rates zero.
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from twinrotor.components import State
from twinrotor.controllers.base import Part
from twinrotor.controllers.design import (
    FILTER_STATES, MAX_PAST, embed, matrix_derived, observer_params, read_matrix,
)
from twinrotor.model.plant import PARAM_NAMES

__all__ = ["ModelObserver", "CHAIN", "chain_names", "observer_matrices", "target",
           "gravity_torque"]


def chain_names(n_past: int) -> tuple:
    """The chain of ``n_past`` past commands: ``c1_theta``, ``c1_psi``, ... (the command l
    periods old)."""
    return tuple(f"c{ell}_{ax}" for ell in range(1, n_past + 1) for ax in ("theta", "psi"))


#: The longest chain (:data:`~twinrotor.controllers.design.MAX_PAST` commands).
CHAIN = chain_names(MAX_PAST)
_NF = len(FILTER_STATES)


def observer_matrices(model, Kf, n_past: int = MAX_PAST) -> dict:
    """The observer's matrices in its fixed layout (:data:`FILTER_STATES`) from a design model
    and its Kalman gain: ``Af`` (8 x 8), ``Bf`` (8 x 2 (n_past + 1): [B_0 .. B_n_past]),
    ``Gf`` (8 x 2), ``Lf`` (8 x 2), ``xt`` (1 x 8), ``ut`` (1 x 2), ``dtau``, ``theta0`` and
    ``tau0`` (1 x 2: the gravity torques at the trim, so that no step computes them again)."""
    names = model.states + ("d_theta", "d_psi")
    Af, Gf, _ = model.filter_model()
    Af = embed(embed(Af, names, FILTER_STATES, 1), names, FILTER_STATES, 0)
    Gf = embed(Gf, names, FILTER_STATES, 0)
    Lf = embed(Kf, names, FILTER_STATES, 0)
    if model.n_past > n_past:
        raise ValueError(f"the design needs {model.n_past} past commands, the observer holds "
                         f"{n_past}")
    Bf = np.zeros((_NF, 2 * (n_past + 1)))
    for ell in range(model.n_past + 1):
        Bf[:, 2 * ell:2 * ell + 2] = embed(model.B[ell], model.states, FILTER_STATES, 0)
    xt = embed(np.r_[model.x_trim, 0.0, 0.0][None, :], names, FILTER_STATES, 1)
    if not model.lag:  # the inert thrust states sit at the trim voltages
        xt[0, 4:6] = model.u_trim
    return {"Af": Af, "Bf": Bf, "Gf": Gf, "Lf": Lf, "xt": xt, "ut": model.u_trim[None, :],
            "dtau": np.array([[model.dtau_g]]), "theta0": np.array([[model.theta0]]),
            "tau0": np.array([model.tau_g0])}


def _shapes(n_past):
    return {"Af": (_NF, _NF), "Bf": (_NF, 2 * (n_past + 1)), "Gf": (_NF, 2), "Lf": (_NF, 2),
            "xt": (1, _NF), "ut": (1, 2), "dtau": (1, 1), "theta0": (1, 1), "tau0": (1, 2)}


def gravity_torque(ctx, theta):
    """tau_g of the derived model (eq. 7: the gravity torques, N m) of the controller's nominal
    plant at pitch ``theta``."""
    from twinrotor.model.derive import manipulator_terms

    p = ca.vertcat(*[ctx.nom.field(n) for n in PARAM_NAMES])
    return manipulator_terms()(ca.vertcat(theta, 0, 0, 0), p)[2]


def target(ctx, r, d_hat):
    """The steady state that holds the references ``r`` against the torques ``d_hat`` in the
    nominal plant: ``(u_s, x_s)``, u_s = -K^-1 (tau_g(r) + d) (V) and x_s = [r, 0, 0, u_s] in
    the layout of :data:`~twinrotor.controllers.design.PLANT_STATES`."""
    u_s = -ca.mtimes(ctx.nom.Kinv, gravity_torque(ctx, r[0]) + d_hat)
    return u_s, ca.vertcat(r, 0, 0, u_s)


class ModelObserver(Part):
    """The Kalman filter and the chain of past commands (module docstring).

    Parameters
    ----------
    prefix : str
        The group of the owning scheme's parameters and derived matrices (``lqr``, ``mpc``).
    design : callable
        ``design(config) -> (model, Kf)``: the design model and its Kalman gain.
    dist, torque : (float, float)
        The defaults of the process noise (:func:`~twinrotor.controllers.design.observer_params`).
    """

    _FILTER = tuple(State(f"kf_{n}", unit, f"Kalman filter's prediction: {doc}")
                    for n, unit, doc in (
                        ("theta", "rad", "pitch"), ("psi", "rad", "yaw"),
                        ("theta_dot", "rad/s", "pitch rate"), ("psi_dot", "rad/s", "yaw rate"),
                        ("thrust_theta", "V", "pitch rotor's thrust voltage"),
                        ("thrust_psi", "V", "yaw rotor's thrust voltage"),
                        ("d_theta", "N m", "input disturbance torque, pitch"),
                        ("d_psi", "N m", "input disturbance torque, yaw")))

    def __init__(self, prefix: str, design, dist, torque, n_past: int = MAX_PAST):
        self.prefix = prefix
        self._design = design
        self.n_past = int(n_past)
        self.chain_names = chain_names(self.n_past)
        self.params = observer_params(prefix, dist, torque)
        self.state = self._FILTER + tuple(
            State(n, "V", f"the command {n[1:].split('_')[0]} controller period(s) ago, applied "
                  "(the I/O delay's chain)") for n in self.chain_names)
        self._shapes = _shapes(self.n_past)
        self.derived = tuple(d for name, shape in self._shapes.items()
                             for d in matrix_derived(prefix, f"kf_{name}", shape,
                                                     functools.partial(self._matrix, name),
                                                     f"observer's {name}"))

    def _matrix(self, name, config):
        return _observer_cached(self._design, config, self.n_past)[name]

    def m(self, ctx, name, rows=None, cols=None):
        """A matrix of the observer (SX; ``rows``, ``cols``: the entries read,
        :func:`~twinrotor.controllers.design.read_matrix`)."""
        return read_matrix(ctx, self.prefix, f"kf_{name}", self._shapes[name], rows, cols)

    @staticmethod
    def active(ctx):
        """The indices of :data:`FILTER_STATES` the build's model has: the thrust voltages only
        with the rotor lag (``actuator.model = lag``; without it they stay at the trim)."""
        lag = ctx.build("actuator.model") == "lag"
        return [i for i, n in enumerate(FILTER_STATES) if lag or not n.startswith("thrust")]

    def init(self, ctx):
        """At rest at the measured angles, the thrust at the loop's initial voltages (those
        that hold the start, or 0 when it starts unpowered), no disturbance; the chain at the
        same voltages."""
        u0 = ctx.param("sim.start_trimmed") * ca.mtimes(ctx.nom.Kinv, ca.vertcat(
            ctx.nom.mgl * ca.cos(ctx.y0[0]), 0))
        ctx.set("kf_theta", ctx.y0[0])
        ctx.set("kf_psi", ctx.y0[1])
        for n, v in (("kf_thrust_theta", u0[0]), ("kf_thrust_psi", u0[1])):
            ctx.set(n, v)
        for ell in range(1, self.n_past + 1):
            ctx.set(f"c{ell}", u0)

    def kalman(self, ctx) -> bool:
        """Whether the step runs the Kalman filter (``{prefix}.observer = kalman``)."""
        return ctx.build(f"{self.prefix}.observer") == "kalman"

    def prior(self, ctx):
        """x_k|k-1 (SX, 8)."""
        return ca.vertcat(*[ctx.state(f"kf_{n}") for n in FILTER_STATES])

    def chain(self, ctx):
        """The past commands [c1; c2; ...] (SX, 2 n_past)."""
        return ca.vertcat(*[ctx.state(n) for n in self.chain_names])

    def correct(self, ctx):
        """x_k|k from the measured angles (``{prefix}.observer``)."""
        prior = self.prior(ctx)
        if self.kalman(ctx):
            return prior + ca.mtimes(self.m(ctx, "Lf", rows=self.active(ctx)),
                                     ctx.y[0:2] - prior[0:2])
        return ca.vertcat(ctx.y[0:4], prior[4:6], 0, 0)

    def predict(self, ctx, post, u_app, n_used: int | None = None):
        """``(x_k+1|k, chain_next)`` after the command ``u_app`` (V, applied); ``n_used``: the
        past commands the model reads (the build's delay; default all the chain)."""
        n_used = self.n_past if n_used is None else int(n_used)
        act = self.active(ctx)
        xt = ca.vec(self.m(ctx, "xt"))
        ut = ca.vec(self.m(ctx, "ut"))
        c = self.chain(ctx)
        dv = ca.vertcat(u_app, c) - ca.repmat(ut, self.n_past + 1, 1)
        th, th0 = post[0], ctx.param(f"{self.prefix}.kf_theta0_0_0")
        tau_c = gravity_torque(ctx, th) - ca.vec(self.m(ctx, "tau0"))
        tau_c[0] -= ctx.param(f"{self.prefix}.kf_dtau_0_0") * (th - th0)
        Bf = self.m(ctx, "Bf", rows=act, cols=range(2 * (n_used + 1)))
        nxt = (xt + ca.mtimes(self.m(ctx, "Af", rows=act, cols=act), post - xt)
               + ca.mtimes(Bf, dv) + ca.mtimes(self.m(ctx, "Gf", rows=act), tau_c))
        return nxt, ca.vertcat(u_app, c[:-2])

    def update(self, ctx, nxt, chain, at=None):
        """Record the next prior and chain (at the samples ``at``, or every sample)."""
        up = ctx.update if at is None else (lambda n, v: ctx.update_at(at, n, v))
        for i, n in enumerate(FILTER_STATES):
            up(f"kf_{n}", nxt[i])
        for i, n in enumerate(self.chain_names):
            up(n, chain[i])


def _observer_cached(design, config, n_past):
    model, Kf = design(config)
    return _matrices(model, _as_key(Kf), n_past)


@functools.lru_cache(maxsize=64)
def _matrices(model, Kf_key, n_past):
    return observer_matrices(model, np.array(Kf_key), n_past)


def _as_key(M):
    return tuple(map(tuple, np.asarray(M, float)))

