"""Trigonometric simplification of derived SX Functions through SymPy, cached on disk.

:func:`simplified` takes an SX Function, converts each output entry to SymPy
(:func:`twinrotor.model.equations.sx_to_sympy`), applies ``trigsimp`` and converts it back to SX
with ``sympy.lambdify`` onto CasADi's operations. The result is stored (CasADi serialisation) in
the build cache under a hash of the input expressions and the CasADi and SymPy versions, so
SymPy runs once per machine and version, not at every start.
"""

from __future__ import annotations

import functools
import hashlib
import os
import tempfile

import casadi as ca

__all__ = ["simplified", "sx_to_sympy"]

#: Bumped whenever the simplification recipe changes (part of the cache key).
_RECIPE = 2


def simplified(f: ca.Function) -> ca.Function:
    """The Function ``f`` (SX, dense outputs) with every output entry simplified; same signature."""
    import sympy  # noqa: F401  (version in the key)

    from twinrotor.cache import cache_dir

    ins = [f.sx_in(i) for i in range(f.n_in())]
    outs = f.call(ins)
    text = "|".join(str(o) for o in outs)
    key = hashlib.sha256(f"{text}|{ca.__version__}|{_sympy_version()}|{_RECIPE}".encode()).hexdigest()[:20]
    path = cache_dir() / f"simplified-{f.name()}-{key}.casadi"
    if path.exists():
        try:
            return ca.Function.load(str(path))
        except RuntimeError:
            pass  # a damaged cache entry: rebuild it
    g = _simplify(f, ins, outs)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".casadi", dir=path.parent)
    os.close(fd)
    try:
        g.save(tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return g


def _sympy_version():
    import sympy

    return sympy.__version__


def _simplify(f, ins, outs):
    import sympy as sp

    scalars = [ins[i][j] for i in range(len(ins)) for j in range(ins[i].numel())]
    names = {s.name(): sp.Symbol(s.name(), real=True) for s in scalars}
    order = [names[s.name()] for s in scalars]
    mapping = [{"sin": ca.sin, "cos": ca.cos, "tan": ca.tan, "sqrt": ca.sqrt, "exp": ca.exp,
                "log": ca.log, "Abs": ca.fabs}, "math"]
    new_outs = []
    for o in outs:
        m = ca.SX(o.shape[0], o.shape[1])
        for i in range(o.shape[0]):
            for j in range(o.shape[1]):
                e = sp.trigsimp(sp.expand(sp.trigsimp(sx_to_sympy(o[i, j], names))))
                # sin(2a) -> 2 sin(a) cos(a): the compiler then shares one sincos call
                e = sp.expand_trig(e)
                fn = sp.lambdify(order, e, modules=mapping)
                m[i, j] = fn(*scalars)
        new_outs.append(m)
    return ca.Function(f.name(), ins, new_outs, f.name_in(), f.name_out())


@functools.lru_cache(maxsize=None)
def _sympy_ops():
    import sympy as sp

    unary = {
        ca.OP_SIN: sp.sin, ca.OP_COS: sp.cos, ca.OP_TAN: sp.tan, ca.OP_SQRT: sp.sqrt,
        ca.OP_EXP: sp.exp, ca.OP_LOG: sp.log, ca.OP_NEG: lambda a: -a, ca.OP_SQ: lambda a: a**2,
        ca.OP_TWICE: lambda a: 2 * a, ca.OP_INV: lambda a: 1 / a, ca.OP_FABS: sp.Abs,
        ca.OP_ASSIGN: lambda a: a,
    }
    binary = {
        ca.OP_ADD: lambda a, b: a + b, ca.OP_SUB: lambda a, b: a - b,
        ca.OP_MUL: lambda a, b: a * b, ca.OP_DIV: lambda a, b: a / b,
        ca.OP_POW: lambda a, b: a**b, ca.OP_CONSTPOW: lambda a, b: a**b,
    }
    return unary, binary


def sx_to_sympy(expr: ca.SX, names: dict):
    """Convert a scalar SX expression to SymPy; ``names`` maps SX symbol names to SymPy symbols."""
    import sympy as sp

    _UNARY, _BINARY = _sympy_ops()
    memo = {}

    def walk(e):
        key = e.__hash__()
        if key in memo:
            return memo[key]
        if e.is_symbolic():
            out = names[e.name()]
        elif e.is_constant():
            v = float(e)
            out = sp.Integer(int(v)) if v.is_integer() else sp.nsimplify(v, rational=True)
        else:
            op = e.op()
            if op in _UNARY:
                out = _UNARY[op](walk(e.dep(0)))
            elif op in _BINARY:
                out = _BINARY[op](walk(e.dep(0)), walk(e.dep(1)))
            else:
                raise NotImplementedError(f"SX operation {op} has no SymPy rendering")
        memo[key] = out
        return out

    return walk(expr)
