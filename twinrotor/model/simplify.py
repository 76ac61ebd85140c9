"""Trigonometric simplification of derived SX Functions through SymPy, cached on disk.

:func:`simplified` takes an SX Function, converts each output entry to SymPy
(:func:`sx_to_sympy`), applies ``trigsimp`` and converts it back to SX with ``sympy.lambdify``
onto CasADi's operations. The result is stored in the user's private cache
(:mod:`twinrotor.cache`) under a hash of the input expressions and the CasADi and SymPy versions,
so SymPy runs once per machine and version, not at every start. The package ships the
simplification of the model it derives (``twinrotor/model/simplified/``, written by
:func:`write_shipped`), keyed by the input expressions and the recipe alone: a first run with an
empty cache needs no SymPy, and every machine runs the same simplified model; a model whose
expressions differ from the shipped ones is simplified by SymPy as before.

The cached form is the Function's algorithm as plain data (JSON: each instruction's operation
code, operands and constants), never a CasADi serialisation, which could name an external
library to load. Loading replays the instructions through ``SX.unary``/``SX.binary`` and accepts
arithmetic operations only; the replayed Function is then checked against the unsimplified one at
random points (1e-9 relative), and anything that fails either check is rebuilt.
"""

from __future__ import annotations

import functools
import hashlib
import json
import warnings
from pathlib import Path

import casadi as ca
import numpy as np

__all__ = ["simplified", "sx_to_sympy", "algorithm_to_data", "algorithm_from_data",
           "write_shipped", "SHIPPED"]

#: Bumped whenever the simplification recipe or the cached form changes (part of the cache key).
_RECIPE = 4

_UNARY_OPS = {getattr(ca, n) for n in ("OP_NEG", "OP_SIN", "OP_COS", "OP_TAN", "OP_SQ", "OP_SQRT",
                                        "OP_TWICE", "OP_INV", "OP_FABS", "OP_EXP", "OP_LOG",
                                        "OP_ASSIGN", "OP_SIGN")}
_BINARY_OPS = {getattr(ca, n) for n in ("OP_ADD", "OP_SUB", "OP_MUL", "OP_DIV", "OP_POW",
                                         "OP_CONSTPOW", "OP_FMIN", "OP_FMAX")}


#: Where the package keeps the simplifications it ships (:func:`write_shipped`).
SHIPPED = Path(__file__).parent / "simplified"


def simplified(f: ca.Function) -> ca.Function:
    """The Function ``f`` (SX, dense outputs) with every output entry simplified; same signature:
    the shipped simplification of these expressions (:data:`SHIPPED`), else the cache's, else
    SymPy's (then cached); what is loaded is checked against ``f`` at random points."""
    from twinrotor.cache import CacheWarning, cache

    ins = [f.sx_in(i) for i in range(f.n_in())]
    outs = f.call(ins)
    text = "|".join(str(o) for o in outs)
    shipped = _shipped_path(f, text)
    g = _load(shipped.read_bytes() if shipped.is_file() else None, f)
    if g is not None:
        return g
    key = hashlib.sha256(f"{text}|{ca.__version__}|{_sympy_version()}|{_RECIPE}".encode()).hexdigest()[:20]
    store = cache()
    name = f"simplified-{f.name()}-{key}.json"
    g = _load(store.read(name), f)
    if g is not None:
        return g
    g = _simplify(f, ins, outs)
    try:
        store.write(name, json.dumps(algorithm_to_data(g)).encode())
    except OSError as exc:
        warnings.warn(f"the simplified model cannot be stored in {store.path} ({exc.strerror}): "
                      "it is recomputed by the next run", CacheWarning, stacklevel=2)
    return g


def write_shipped(functions) -> list:
    """Write the simplification of each Function of ``functions`` (the model's:
    ``[twinrotor.model.derive.manipulator_terms(False)]``) into :data:`SHIPPED`, where
    :func:`simplified` finds it first; returns the paths written. Run after a change of the
    model (a test says when the shipped one no longer matches)."""
    out = []
    SHIPPED.mkdir(exist_ok=True)
    for f in functions:
        ins = [f.sx_in(i) for i in range(f.n_in())]
        outs = f.call(ins)
        path = _shipped_path(f, "|".join(str(o) for o in outs))
        for old in SHIPPED.glob(f"simplified-{f.name()}-*.json"):
            old.unlink()
        path.write_text(json.dumps(algorithm_to_data(_simplify(f, ins, outs))) + "\n")
        out.append(path)
    return out


def _shipped_path(f, text) -> Path:
    key = hashlib.sha256(f"{text}|{_RECIPE}".encode()).hexdigest()[:20]
    return SHIPPED / f"simplified-{f.name()}-{key}.json"


def _load(raw, f):
    """The Function of a stored simplification if it is readable and agrees with ``f``."""
    if raw is None:
        return None
    try:
        g = algorithm_from_data(json.loads(raw))
        return g if _agrees(f, g) else None
    except (ValueError, KeyError, TypeError, IndexError, RuntimeError):
        return None  # a damaged or foreign entry: rebuilt


def algorithm_to_data(f: ca.Function) -> dict:
    """The algorithm of an SX Function (its sparsities and instructions) as JSON-able data."""
    instr = []
    for k in range(f.n_instructions()):
        op = int(f.instruction_id(k))
        entry = [op, [int(i) for i in f.instruction_input(k)], [int(i) for i in f.instruction_output(k)]]
        if op == ca.OP_CONST:
            entry.append(float(f.instruction_constant(k)))
        instr.append(entry)
    def sp(s):
        return [s.size1(), s.size2(), [int(i) for i in s.colind()], [int(i) for i in s.row()]]

    return {"name": f.name(), "name_in": list(f.name_in()), "name_out": list(f.name_out()),
            "sparsity_in": [sp(f.sparsity_in(i)) for i in range(f.n_in())],
            "sparsity_out": [sp(f.sparsity_out(i)) for i in range(f.n_out())], "instructions": instr}


def algorithm_from_data(data: dict) -> ca.Function:
    """The SX Function of :func:`algorithm_to_data`; refuses anything but arithmetic operations."""
    def sp(d):
        return ca.Sparsity(int(d[0]), int(d[1]), [int(i) for i in d[2]], [int(i) for i in d[3]])

    ins = [ca.SX.sym(n, sp(d)) for n, d in zip(data["name_in"], data["sparsity_in"])]
    outs = [ca.SX(sp(d), 0) for d in data["sparsity_out"]]
    w = {}
    for entry in data["instructions"]:
        op, a, r = int(entry[0]), entry[1], entry[2]
        if op == ca.OP_INPUT:
            w[r[0]] = ins[a[0]].nz[a[1]]
        elif op == ca.OP_OUTPUT:
            outs[r[0]].nz[r[1]] = w[a[0]]
        elif op == ca.OP_CONST:
            w[r[0]] = ca.SX(float(entry[3]))
        elif op in _UNARY_OPS:
            w[r[0]] = ca.SX.unary(op, w[a[0]])
        elif op in _BINARY_OPS:
            w[r[0]] = ca.SX.binary(op, w[a[0]], w[a[1]])
        else:
            raise ValueError(f"operation {op} is not allowed in a cached expression")
    return ca.Function(str(data["name"]), ins, outs, list(data["name_in"]), list(data["name_out"]))


def _agrees(f, g, n: int = 3) -> bool:
    """Whether ``g`` has ``f``'s signature and equals it at ``n`` random points (1e-9 relative)."""
    if (g.name_in() != f.name_in() or g.name_out() != f.name_out()
            or any(g.size_in(i) != f.size_in(i) for i in range(f.n_in()))
            or any(g.size_out(i) != f.size_out(i) for i in range(f.n_out()))):
        return False
    rng = np.random.default_rng(0)
    for _ in range(n):
        args = [rng.uniform(0.5, 1.5, f.size_in(i)) for i in range(f.n_in())]
        for a, b in zip(f.call(args), g.call(args)):
            a, b = np.array(a), np.array(b)
            if not np.all(np.abs(a - b) <= 1e-9 * (1 + np.abs(a))):
                return False
    return True


def _sympy_version():
    from importlib.metadata import version

    return version("sympy")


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
