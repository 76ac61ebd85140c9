"""Readable form of the derived equations: CasADi SX graphs rendered as LaTeX through SymPy.

The derivation stays in CasADi (:mod:`twinrotor.model.derive`); this module only walks the SX
graphs node by node into SymPy, lets SymPy's trigonometric simplification tidy them, and writes
Markdown. It is what ``twinrotor derive-model`` writes to ``generated/equations.md``.
"""

from __future__ import annotations

import casadi as ca
import sympy as sp

from twinrotor.model import derive
from twinrotor.model.plant import PARAM_NAMES
from twinrotor.model.simplify import sx_to_sympy

__all__ = ["equations_markdown"]

_LATEX_NAMES = {
    "theta": r"\theta", "psi": r"\psi", "theta_dot": r"\dot\theta", "psi_dot": r"\dot\psi",
    "u_theta": r"u_\theta", "u_psi": r"u_\psi", "d_theta": r"d_\theta", "d_psi": r"d_\psi",
    "g": "g", "K_pp": r"K_{\theta\theta}", "K_py": r"K_{\theta\psi}", "K_yp": r"K_{\psi\theta}",
    "K_yy": r"K_{\psi\psi}", "D_p": r"D_\theta", "D_y": r"D_\psi", "m_h": r"m_h",
    "l_cm": r"l_{cm}", "J_p": r"J_\theta", "J_y": r"J_\psi",
}

def _scalar_symbols():
    """SX scalar symbols with readable names and the matching SymPy symbols."""
    sx = {}
    for n in derive.STATE_NAMES + derive.INPUT_NAMES + derive.DISTURBANCE_NAMES + PARAM_NAMES:
        sx[n] = ca.SX.sym(n)
    syms = {n: sp.Symbol(_LATEX_NAMES.get(n, n), real=True) for n in sx}
    return sx, syms


def _simplify(e):
    return sp.factor_terms(sp.trigsimp(sp.expand(sp.trigsimp(e))))


def equations_markdown() -> str:
    """The derived model as Markdown with LaTeX math (M, Coriolis, gravity, eq. 11)."""
    sx, syms = _scalar_symbols()
    x = ca.vertcat(*[sx[n] for n in derive.STATE_NAMES])
    u = ca.vertcat(*[sx[n] for n in derive.INPUT_NAMES])
    d = ca.vertcat(*[sx[n] for n in derive.DISTURBANCE_NAMES])
    p = ca.vertcat(*[sx[n] for n in PARAM_NAMES])
    M, Cqd, tau_g, B, D = derive.manipulator_terms()(x, p)
    xdot = derive.derive_dynamics()(x, u, d, p)
    ke, pe, _ = derive.energy()(x, p)

    def conv(m):
        m = ca.SX(m)
        return sp.Matrix(m.size1(), m.size2(),
                         lambda i, j: _simplify(sx_to_sympy(m[int(i), int(j)], syms)))

    def tex(m):
        return sp.latex(m, mat_delim="[", mat_str="matrix")

    Ms, Cs, Gs, Bs, Ds = conv(M), conv(Cqd), conv(tau_g), conv(B), conv(D)
    # eq. (11): each acceleration over the common denominator, as the paper writes it
    fs = conv(xdot)
    sections = [
        "# Derived equations of the 2-DOF twin-rotor helicopter",
        "",
        "Written by `twinrotor derive-model` from the CasADi derivation in"
        " `twinrotor/model/derive.py` (do not edit by hand; `derive-model --check` compares).",
        "State $x = [\\theta, \\psi, \\dot\\theta, \\dot\\psi]$ (rad, rad/s), input"
        " $u = [u_\\theta, u_\\psi]$ (V), disturbance torques $d = [d_\\theta, d_\\psi]$ (N m).",
        "",
        "## Energies (eqs 2-3)",
        "",
        f"$$KE = {sp.latex(_simplify(sx_to_sympy(ke, syms)))}$$",
        "",
        f"$$PE = {sp.latex(_simplify(sx_to_sympy(pe, syms)))}$$",
        "",
        "## Manipulator form",
        "",
        "$$M(q)\\,\\ddot q + C(q,\\dot q)\\,\\dot q = \\tau_g(q) + B\\,u - D\\,\\dot q + d$$",
        "",
        f"$$M(q) = {tex(Ms)}$$",
        "",
        f"$$C(q,\\dot q)\\,\\dot q = {tex(Cs)}$$",
        "",
        f"$$\\tau_g(q) = {tex(Gs)}$$",
        "",
        f"$$B = {tex(Bs)}, \\qquad D = {tex(Ds)}$$",
        "",
        "## State-space form (eq. 11)",
        "",
        f"$$\\dot x = {tex(fs)}$$",
        "",
    ]
    return "\n".join(sections)
