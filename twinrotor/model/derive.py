"""Euler-Lagrange derivation of the twin-rotor dynamics with CasADi.

Nothing here types equations (7)-(8) of the paper: the centre-of-mass position (eq. 1) is written
from the pitch and yaw rotations, the kinetic energy (eq. 3) and the potential energy (eq. 2) are
formed from it, and the mass matrix, the Coriolis/centrifugal vector and the gravity vector come
from CasADi's automatic differentiation of the Lagrangian L = KE - PE (eq. 6)::

    M(q) qdd + C(q, qd) qd = tau_g(q) + B u - D qd + d          (manipulator form)

with q = [theta, psi], B the thrust-gain matrix of eq. (4), D = diag(D_p, D_y) the viscous
damping and d the disturbance torques on the two axes (N m), which enter the generalised forces
of eq. (5) additively.

Every result is a named :class:`casadi.Function` of SX graphs (so it generates C and inlines into
larger loops); the parameter vector ``p`` is an input in the order of
:data:`twinrotor.model.plant.PARAM_NAMES`.

Signal names and order (used for CasADi names, python-control labels, CSV headers and plots):
:data:`STATE_NAMES`, :data:`INPUT_NAMES`, :data:`DISTURBANCE_NAMES`.
"""

from __future__ import annotations

import functools

import casadi as ca

from twinrotor.model.plant import PARAM_NAMES

__all__ = [
    "STATE_NAMES", "INPUT_NAMES", "DISTURBANCE_NAMES", "NX", "NU", "ND", "NP",
    "symbols", "energy", "manipulator_terms", "derive_dynamics", "rk4_step", "rk4_with_rate",
]

STATE_NAMES = ("theta", "psi", "theta_dot", "psi_dot")  # rad, rad, rad/s, rad/s
INPUT_NAMES = ("u_theta", "u_psi")  # V
DISTURBANCE_NAMES = ("d_theta", "d_psi")  # N m
NX, NU, ND, NP = len(STATE_NAMES), len(INPUT_NAMES), len(DISTURBANCE_NAMES), len(PARAM_NAMES)


def symbols():
    """Fresh SX symbols ``(x, u, d, p)`` and a dict of the parameter entries by name."""
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    d = ca.SX.sym("d", ND)
    p = ca.SX.sym("p", NP)
    return x, u, d, p, {n: p[i] for i, n in enumerate(PARAM_NAMES)}


def unpack_params(p):
    """The entries of a parameter vector (SX/MX) by name."""
    return {n: p[i] for i, n in enumerate(PARAM_NAMES)}


@functools.lru_cache(maxsize=None)
def _lagrangian():
    x, u, d, p, P = symbols()
    q, qd = x[:2], x[2:]
    theta, psi = q[0], q[1]
    # eq. (1): centre of mass after the pitch and yaw rotations
    r_cm = P["l_cm"] * ca.vertcat(ca.cos(psi) * ca.cos(theta),
                                  ca.sin(psi) * ca.cos(theta),
                                  ca.sin(theta))
    v_cm = ca.jtimes(r_cm, q, qd)  # translational velocity of the centre of mass
    # eq. (3): rotational terms plus the translational kinetic energy of the centre of mass
    ke = (0.5 * P["J_p"] * qd[0] ** 2 + 0.5 * P["J_y"] * qd[1] ** 2
          + 0.5 * P["m_h"] * ca.dot(v_cm, v_cm))
    pe = P["m_h"] * P["g"] * r_cm[2]  # eq. (2)
    return x, u, d, p, P, q, qd, ke, pe


@functools.lru_cache(maxsize=None)
def energy() -> ca.Function:
    """``heli_energy(x, p) -> (ke, pe, e)``: kinetic, potential and total energy (J)."""
    x, u, d, p, P, q, qd, ke, pe = _lagrangian()
    return ca.Function("heli_energy", [x, p], [ke, pe, ke + pe],
                       ["x", "p"], ["ke", "pe", "e"])


@functools.lru_cache(maxsize=None)
def manipulator_terms(simplify: bool = True) -> ca.Function:
    """``heli_terms(x, p) -> (M, Cqd, tau_g, B, D)`` of M qdd + C qd = tau_g + B u - D qd + d.

    M (2x2, kg m^2) is the Hessian of L in the rates; ``Cqd`` (N m) is the Coriolis/centrifugal
    vector d/dt(dL/dqd) - M qdd - dKE/dq = (d/dq dL/dqd) qd - dKE/dq; ``tau_g`` = -dPE/dq (N m);
    B (N m/V) the thrust-gain matrix; D (N m s/rad) the damping matrix.

    AD leaves the terms unsimplified (sin^2 + cos^2 and products that cancel). With
    ``simplify`` (default) each entry goes once through SymPy's trigonometric simplification and
    back into SX (:mod:`twinrotor.model.simplify`; cached on disk), which makes the dynamics about
    three times cheaper to evaluate; a test checks both forms agree to 1e-13.
    """
    if simplify:
        from twinrotor.model.simplify import simplified

        return simplified(manipulator_terms(False))
    x, u, d, p, P, q, qd, ke, pe = _lagrangian()
    lag = ke - pe
    dl_dqd = ca.gradient(lag, qd)
    M = ca.jacobian(dl_dqd, qd)
    Cqd = ca.mtimes(ca.jacobian(dl_dqd, q), qd) - ca.gradient(ke, q)
    tau_g = -ca.gradient(pe, q)
    B = ca.vertcat(ca.horzcat(P["K_pp"], P["K_py"]), ca.horzcat(P["K_yp"], P["K_yy"]))
    D = ca.diag(ca.vertcat(P["D_p"], P["D_y"]))
    # psi is cyclic (the Lagrangian does not depend on it; a test checks dL/dpsi = 0), so the
    # derived terms are exactly those at psi = 0: substituting it removes sin(psi), cos(psi)
    # that AD leaves in products that cancel, and keeps the generated code short.
    M, Cqd, tau_g = ca.substitute([M, Cqd, tau_g], [q[1]], [ca.SX(0)])
    return ca.Function("heli_terms", [x, p], [M, Cqd, tau_g, B, D],
                       ["x", "p"], ["M", "Cqd", "tau_g", "B", "D"])


@functools.lru_cache(maxsize=None)
def derive_dynamics(simplify: bool = True) -> ca.Function:
    """``heli_ode(x, u, d, p) -> xdot``: the state-space form (eq. 11) of the derived dynamics.

    x = [theta, psi, theta_dot, psi_dot] (rad, rad/s), u = [u_theta, u_psi] (V),
    d = [d_theta, d_psi] disturbance torques (N m), p = :meth:`Plant.vector`. ``simplify``: see
    :func:`manipulator_terms`.
    """
    x, u, d, p, P = symbols()
    M, Cqd, tau_g, B, D = manipulator_terms(simplify)(x, p)
    qd = x[2:]
    rhs = tau_g + ca.mtimes(B, u) - ca.mtimes(D, qd) + d - Cqd
    if M[0, 1].is_zero() and M[1, 0].is_zero():  # diagonal (the simplified form)
        qdd = rhs / ca.diag(M)
    else:  # 2x2 solve written out (Cramer) so that the graph stays scalar
        det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
        qdd = ca.vertcat(M[1, 1] * rhs[0] - M[0, 1] * rhs[1],
                         M[0, 0] * rhs[1] - M[1, 0] * rhs[0]) / det
    xdot = ca.cse(ca.vertcat(qd, qdd))
    return ca.Function("heli_ode", [x, u, d, p], [xdot], ["x", "u", "d", "p"], ["xdot"])


@functools.lru_cache(maxsize=None)
def rk4_step() -> ca.Function:
    """``heli_step(x, u, d, p, h) -> x_next``: one classical RK4 step of length h (s).

    u and d are held constant over the step (zero-order hold).
    """
    x, u, d, p, P = symbols()
    h = ca.SX.sym("h")
    x_next, _ = rk4_with_rate()(x, u, d, p, h)
    return ca.Function("heli_step", [x, u, d, p, h], [x_next],
                       ["x", "u", "d", "p", "h"], ["x_next"])


@functools.lru_cache(maxsize=None)
def rk4_with_rate() -> ca.Function:
    """``heli_step_rate(x, u, d, p, h) -> (x_next, xdot)``: an RK4 step and the rate at its start.

    ``xdot`` = heli_ode(x, u, d, p) is RK4's first stage, returned so that the closed loop gets
    the angular accelerations (for AFC and jerk) without another evaluation.
    """
    x, u, d, p, P = symbols()
    h = ca.SX.sym("h")
    f = derive_dynamics()
    k1 = f(x, u, d, p)
    k2 = f(x + 0.5 * h * k1, u, d, p)
    k3 = f(x + 0.5 * h * k2, u, d, p)
    k4 = f(x + h * k3, u, d, p)
    x_next = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return ca.Function("heli_step_rate", [x, u, d, p, h], [x_next, k1],
                       ["x", "u", "d", "p", "h"], ["x_next", "xdot"])
