"""The closed-loop step as C over a batch of scenarios in SIMD lanes.

CasADi's generated C computes one scenario per call, so its ~600 scalar operations per step run
one at a time. :func:`lane_step_source` writes the same operations, read from the SX Function's
instruction list (``instruction_id``/``_input``/``_output``/``_constant``), as the body of a loop
over ``lanes`` scenarios held side by side (state and parameters as ``[entry][lane]`` arrays),
which the compiler vectorises: each operation then acts on 2, 4 or 8 scenarios at once (SSE2, AVX2
or AVX-512, chosen from the CPU this process runs on, or forced by ``TWINROTOR_ISA``:
:func:`isa_flags`).

Each operation is written as CasADi's virtual machine computes it (``fmin``/``fmax`` with their
NaN rules, ``sign``, ``if_else_zero``, the logic operators on 0/1 doubles) and the flags keep IEEE
arithmetic (``-ffp-contract=off``, no fast-math; ``-fno-trapping-math`` and ``-fno-math-errno``
only let the compiler evaluate both sides of a select and inline ``sqrt``, which changes no
value). The table lookups (a call of a linear ``interpolant`` on a uniform grid, the fuzzy tables)
are written with the operations of CasADi's ``casadi_interpn`` in its order: the cell (clamped in
double, its nodes computed as ``g0 + i * step``, which the writer checks are the grid's exact
values) and the corner weights in the vectorised loop; in a short scalar loop after it, the
copy of the cell's values, which a cell-major copy of the table keeps contiguous (the four
corners of each distinct output: one or two cache lines a lane, copied as a block into a
lane-major buffer; with 8 lanes and AVX-512 loaded whole and transposed in registers into a
value-major one); the weighted sums, in casadi_interpn's order, in the next vectorised loop. A
load at a computed index in a vectorised loop needs a gather, which GCC refuses under some CPUs'
tuning (``-mtune=znver3``: AMD Zen 3), and then leaves the whole loop scalar (and where it is
allowed, on AMD Zen 5, it was slower than the copy); written this way every loop vectorises on
every CPU. Two ways to evaluate sin and cos (and exp and log, which the rig's loops call):

- ``vector_trig=True``: glibc's vector math library (libmvec, declared by :data:`VECTOR_TRIG`,
  at most 4 ulp from the scalar functions), in the vectorised loops; the loop then agrees with
  the virtual machine to about 1e-13 over a 30 s run (not bit for bit) and is the same bits from
  run to run on one machine;
- ``vector_trig=False``: the C library's scalar functions, called lane by lane between
  vectorised loops (the sin and cos of one argument side by side, which the compiler makes one
  ``sincos``); every result is then the same bits as the virtual machine's, at about half the
  speed.

The instructions are scheduled first (``schedule``, the default): the lookups and their operands
as early as their inputs allow, outputs written where their values are computed, operations moved
towards the loops that read them, inputs and constants read again rather than carried between
loops; only the order changes, never an operation, so the results are the same bits.

An operation this writer does not know makes :func:`lane_step_source` return None: the caller
then uses CasADi's own C (one scenario per call), which computes the same.
"""

from __future__ import annotations

import functools
import math
import platform

import casadi as ca
import numpy as np

from twinrotor.components import TABLES

__all__ = ["ISAS", "VECTOR_TRIG", "isa_flags", "isa_name", "lane_step_source", "operation_counts",
           "table_definitions", "vector_trig_available"]

#: Declarations that let GCC call libmvec's vector sin and cos from a vectorised loop (with
#: ``-fno-builtin-sin -fno-builtin-cos``, so that it does not merge them into a scalar sincos).
VECTOR_TRIG = """__attribute__((simd("notinbranch"), const, nothrow)) double sin(double);
__attribute__((simd("notinbranch"), const, nothrow)) double cos(double);
__attribute__((simd("notinbranch"), const, nothrow)) double exp(double);
__attribute__((simd("notinbranch"), const, nothrow)) double log(double);
"""


# every comparison and logic operator as a select between doubles (no integer intermediate, so
# that the vectoriser keeps one vector width)
_BIN = {ca.OP_ADD: "({0}+{1})", ca.OP_SUB: "({0}-{1})", ca.OP_MUL: "({0}*{1})",
        ca.OP_DIV: "({0}/{1})",
        ca.OP_LT: "(({0}<{1})?1.:0.)", ca.OP_LE: "(({0}<={1})?1.:0.)",
        ca.OP_EQ: "(({0}=={1})?1.:0.)", ca.OP_NE: "(({0}!={1})?1.:0.)",
        # AND and OR as products of 0/1 doubles (exact): nested selects let the compiler fold them
        # into boolean selects that it then cannot vectorise
        ca.OP_AND: "((({0}!=0.)?1.:0.)*(({1}!=0.)?1.:0.))",
        ca.OP_OR: "(1.-(({0}!=0.)?0.:1.)*(({1}!=0.)?0.:1.))",
        ca.OP_IF_ELSE_ZERO: "(({0}!=0.)?{1}:0.)",
        # fmax/fmin as C99 defines them (and the VM computes them): a NaN operand gives the other
        ca.OP_FMAX: "((({0}>{1})|({1}!={1}))?{0}:{1})",
        ca.OP_FMIN: "((({0}<{1})|({1}!={1}))?{0}:{1})",
        ca.OP_COPYSIGN: "copysign({0},{1})"}
_UN = {ca.OP_ASSIGN: "{0}", ca.OP_NEG: "(-{0})", ca.OP_SQ: "({0}*{0})", ca.OP_TWICE: "(2.*{0})",
       ca.OP_FABS: "fabs({0})", ca.OP_FLOOR: "floor({0})", ca.OP_CEIL: "ceil({0})",
       ca.OP_SQRT: "sqrt({0})", ca.OP_INV: "(1./{0})",
       ca.OP_NOT: "(({0}==0.)?1.:0.)",
       ca.OP_SIGN: "(({0}<0.)?-1.:(({0}>0.)?1.:{0}))"}
#: The C library's functions the step calls (written as sin and cos are: a loop ends at each; on
#: the rig, the exp of a filter's coefficient and the log of the sensor noise's random numbers)
_TRIG = {ca.OP_SIN: "sin", ca.OP_COS: "cos", ca.OP_EXP: "exp", ca.OP_LOG: "log"}


def _const(v: float) -> str:
    if math.isnan(v):
        return "NAN"
    if math.isinf(v):
        return "INFINITY" if v > 0 else "(-INFINITY)"
    return repr(float(v))  # shortest round-trip text, always with "." or "e"


@functools.cache
def vector_trig_available() -> bool:
    """Whether glibc's vector math library (libmvec) is there for :data:`VECTOR_TRIG` (x86-64)."""
    import ctypes.util

    return platform.machine() in ("x86_64", "AMD64") and ctypes.util.find_library("mvec") is not None


#: The instruction sets ``TWINROTOR_ISA`` can force: name -> (CPU flags it needs, compiler flags,
#: lanes). ``scalar`` is one lane with the vectoriser off; ``sse2`` the x86-64 baseline.
ISAS = {
    "scalar": ((), ("-fno-tree-vectorize",), 1),
    "sse2": ((), (), 2),
    "avx2": (("avx", "avx2"), ("-mavx2",), 4),
    "avx512": (("avx2", "avx512f", "avx512dq", "avx512vl", "avx512bw"),
               ("-mavx2", "-mavx512f", "-mavx512dq", "-mavx512vl", "-mavx512bw",
                "-mprefer-vector-width=512"), 8),
}


def isa_name() -> str:
    """The instruction set the lanes use: ``TWINROTOR_ISA`` (one of :data:`ISAS`; ``native`` or
    unset: the widest this CPU has). A set wider than the CPU supports, or an unknown name, raises
    :class:`~twinrotor.errors.TwinrotorInputError`."""
    return _isa()[0]


def isa_flags() -> tuple[tuple[str, ...], int]:
    """``(flags, lanes)`` for :func:`isa_name`: AVX-512 (8 lanes), AVX2 (4), the x86-64 baseline
    SSE2 (2) or one scalar lane; 4 lanes, no flag, off x86-64. The flags are part of the build
    key, so a cache shared between machines (or ISA settings) never hands one the other's build."""
    return _isa()[1:]


@functools.cache
def _cpu_flags() -> frozenset:
    try:
        with open("/proc/cpuinfo") as fh:
            return frozenset(next((ln.split(":", 1)[1].split() for ln in fh
                                   if ln.startswith("flags")), []))
    except OSError:
        return frozenset()


def _isa():
    import os

    from twinrotor.errors import TwinrotorInputError

    want = os.environ.get("TWINROTOR_ISA", "").strip().lower() or "native"
    return _isa_for(want, TwinrotorInputError)


@functools.cache
def _isa_for(want, error):
    x86 = platform.machine() in ("x86_64", "AMD64")
    valid = ", ".join([*ISAS, "native"])
    if want not in (*ISAS, "native"):
        raise error(f"TWINROTOR_ISA={want!r} is not an instruction set; valid: {valid}")
    if not x86:
        if want in ("native", "scalar"):
            return ("native", (), 4) if want == "native" else ("scalar", *ISAS["scalar"][1:])
        raise error(f"TWINROTOR_ISA={want} needs an x86-64 CPU (this is {platform.machine()}); "
                    "valid here: scalar, native")
    # -mtune=native only schedules instructions (it changes no result, so it needs no place in the
    # cache key); for generic tuning GCC refuses the gathers of the table lookups
    have = _cpu_flags()
    if want == "native":
        want = next(n for n in ("avx512", "avx2", "sse2") if set(ISAS[n][0]) <= have)
    need, flags, lanes = ISAS[want]
    missing = sorted(set(need) - have)
    if missing:
        ok = [n for n, v in ISAS.items() if set(v[0]) <= have]
        raise error(f"TWINROTOR_ISA={want} needs CPU features this machine lacks "
                    f"({', '.join(missing)}); valid here: {', '.join(ok + ['native'])}")
    tune = ("-mtune=native",) if want in ("avx2", "avx512") else ()
    return (want, flags + tune, lanes)


def passthrough_rows(f: ca.Function) -> tuple[int, ...]:
    """The rows of ``f``'s first output that are the same row of its first input, unchanged (a
    state a step holds)."""
    ins = [ca.SX.sym(f"i{j}", f.sparsity_in(j)) for j in range(f.n_in())]
    out = f(*ins)
    out = out[0] if isinstance(out, (list, tuple)) else out
    n = min(out.numel(), ins[0].numel())
    return tuple(i for i in range(n) if ca.is_equal(out[i], ins[0][i]))


def lane_step_source(f: ca.Function, name: str, lanes: int,
                     vector_trig: bool = False, skip_rows=(), schedule: bool = True) -> str | None:
    """C text of ``static void name(const double* in0, ..., double* out0, ...)`` computing ``f``
    (an SX Function, dense inputs and outputs) for ``lanes`` scenarios: every input and output is
    an ``[nonzero][lane]`` array. None if ``f`` holds an operation this writer does not know.
    ``skip_rows``: rows of the first output left unwritten (:func:`passthrough_rows`: the caller
    keeps them). ``schedule``: values carried between the vectorised loops made fewer
    (:func:`_schedule`; the same operations on the same values, so the same results)."""
    if not f.is_a("SXFunction"):
        return None
    skip_rows = frozenset(skip_rows)
    n = f.n_instructions()
    ops = [f.instruction_id(k) for k in range(n)]
    # every value written gets its own name (work slot and how many times it was written before),
    # so that an operation can move past others without reading a value written after it
    version, rd, wt = {}, [], []
    for k in range(n):
        op, o, i = ops[k], f.instruction_output(k), f.instruction_input(k)
        ins = () if op in (ca.OP_INPUT, ca.OP_CONST) else tuple(i)
        rd.append(tuple(f"w{a}_{version.get(a, 0)}" for a in ins))
        outs = () if op == ca.OP_OUTPUT else tuple(o)
        for a in outs:
            if a >= 0:
                version[a] = version.get(a, 0) + 1
        wt.append(tuple(f"w{a}_{version[a]}" if a >= 0 else None for a in outs))
    # the functions (sin, cos) taken of each value
    trig_ops = {}
    for k in range(n):
        if ops[k] in _TRIG:
            trig_ops.setdefault(rd[k][0], set()).add(ops[k])
    exprs = None
    # segments of vectorised code, split at the sin/cos and at the table loads: each segment is
    # (records, the scalar lines after it: sin/cos calls, table loads); a record is (code, names
    # read, names written, kind: "in", "out", "const", "op" (an arithmetic or select operation,
    # which _schedule may move) or "" (sin, cos and the tables' parts, which stay)). A table's results arrive only after the scalar loop of the segment
    # that finds its cell: what depends on them waits in `deferred` for the next segment, and
    # the rest goes on in this one up to its next split (so that the loads share it)
    segs: list[tuple[list, list]] = [([], [])]
    deferred, pending = [], set()

    def split():
        segs.append((deferred[:], []))
        deferred.clear()
        pending.clear()

    def put(rec):
        if pending.intersection(rec[1]):
            deferred.append(rec)
            pending.update(rec[2])
        else:
            segs[-1][0].append(rec)

    res_of, res_seg, n_arg, n_res, n_tab, n_tq = {}, {}, 0, 0, 0, 0
    widths = []
    seq = _lookups_first(ops, rd, wt) if schedule else list(range(n))
    for pos, k in enumerate(seq):
        op, o, i = ops[k], f.instruction_output(k), f.instruction_input(k)
        r, w = rd[k], wt[k]
        if op == ca.OP_INPUT:
            put((f"{w[0]}=in{i[0]}[{i[1]}*L+l];", (), w, "in"))
        elif op == ca.OP_OUTPUT:
            if not (o[0] == 0 and o[1] in skip_rows):
                put((f"out{o[0]}[{o[1]}*L+l]={r[0]};", r, (), "out"))
        elif op == ca.OP_CONST:
            put((f"{w[0]}={_const(f.instruction_constant(k))};", (), w, "const"))
        elif op in _BIN:
            put((f"{w[0]}=" + _BIN[op].format(r[0], r[1]) + ";", r, w, "op"))
        elif op in _UN:
            put((f"{w[0]}=" + _UN[op].format(r[0]) + ";", r, w, "op"))
        elif op in _TRIG and vector_trig:
            # a loop ends at each call: GCC 12 if-converts (and so vectorises) no loop with several
            if pending.intersection(r):
                split()
            segs[-1][0].append((f"{w[0]}={_TRIG[op]}({r[0]});", r, w, ""))
            split()
        elif op in _TRIG:
            if (r[0], op) in res_of:  # computed with its partner in a scalar loop
                rec = (f"{w[0]}=tr[{res_of[r[0], op]}][l];", (), w, "")
                if res_seg[res_of[r[0], op]] == len(segs) - 1:  # that loop has not run yet
                    deferred.append(rec)
                    pending.update(w)
                else:
                    put(rec)
                continue
            # argument out to an array; the scalar calls run after this segment, sin and cos of
            # one argument side by side (the compiler makes them one sincos), and their results
            # are read in the next segment
            if pending.intersection(r):
                split()
            ja = n_arg
            n_arg += 1
            segs[-1][0].append((f"ta[{ja}][l]={r[0]};", r, (), ""))
            for fop in sorted(trig_ops[r[0]]):
                res_of[r[0], fop], res_seg[n_res] = n_res, len(segs) - 1
                segs[-1][1].append(f"tr[{n_res}][l]={_TRIG[fop]}(ta[{ja}][l]);")
                n_res += 1
            deferred.append((f"{w[0]}=tr[{res_of[r[0], op]}][l];", (), w, ""))
            pending.update(w)
            if schedule or pos + 1 < n and ops[seq[pos + 1]] in _TRIG:
                # scheduled, the loop goes on (what reads the results waits in `deferred`), so
                # that the sin and cos of one level share its scalar loop
                continue
            split()
        elif op == ca.OP_CALL:
            if exprs is None:
                exprs = f.instructions_sx()
            parts = _table_code(exprs[k].which_function().name(), list(r), list(w), 6 * n_tab,
                                n_tq, lanes)
            if parts is None:
                return None
            # the cell and its weights in this loop, the loads from the table and their sums in
            # the scalar loop after it (a gather in a vectorised loop is refused for some CPUs'
            # tuning, which then leaves the whole loop scalar), the results in the next loop
            if pending.intersection(r):
                split()
            cell, loads, result, width = parts
            segs[-1][0].append((cell, r, (), ""))
            segs[-1][1].append(loads)
            outs = tuple(v for v in w if v is not None)  # None: an output nothing reads
            deferred.append((result, (), outs, ""))
            pending.update(outs)
            n_tab, n_tq = n_tab + 1, n_tq + width
            widths.append(width)
        else:
            return None
    if deferred:
        split()
    if schedule:
        segs = _schedule(segs)
    return _assemble(name, f, segs, lanes, (n_arg, n_res, n_tab, widths))


#: The operations :func:`operation_counts` counts as comparisons and selects (the rest of
#: :data:`_BIN` and :data:`_UN` is arithmetic).
_SELECTS = {ca.OP_LT, ca.OP_LE, ca.OP_EQ, ca.OP_NE, ca.OP_AND, ca.OP_OR, ca.OP_IF_ELSE_ZERO,
            ca.OP_FMAX, ca.OP_FMIN, ca.OP_NOT, ca.OP_SIGN}


def operation_counts(f: ca.Function) -> dict:
    """The operations of one evaluation of ``f`` (an SX Function) as :func:`lane_step_source`
    writes them: ``arithmetic`` (+ - * / sqrt fabs floor ...), ``compare_select``
    (comparisons, logic, selects, fmin/fmax, sign), ``trig`` (sin, cos, exp and log calls),
    ``table``
    (the operations of the ``lookups`` table lookups) and ``total`` (their sum, each sin or cos
    one); inputs, outputs, constants and copies are not operations."""
    counts = {"arithmetic": 0, "compare_select": 0, "trig": 0, "table": 0, "lookups": 0}
    exprs = None
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        if op in (ca.OP_INPUT, ca.OP_OUTPUT, ca.OP_CONST, ca.OP_ASSIGN):
            continue
        if op in _TRIG:
            counts["trig"] += 1
        elif op == ca.OP_CALL:
            exprs = f.instructions_sx() if exprs is None else exprs
            fname = exprs[k].which_function().name()
            counts["lookups"] += 1
            counts["table"] += _lookup_ops(fname) if fname in TABLES else 0
        elif op in _SELECTS:
            counts["compare_select"] += 1
        else:
            counts["arithmetic"] += 1
    counts["total"] = (counts["arithmetic"] + counts["compare_select"] + counts["trig"]
                       + counts["table"])
    return counts


def _lookups_first(ops, rd, wt) -> list[int]:
    """The instructions in an order that computes each table lookup, and its operands, as early
    as their inputs allow: by level (the sin, cos and lookups a value waits for, one after
    another), and in each level the lookups and their operands first, then the rest, each
    group in the original order (a topological order: a value's level is at least its
    operands')."""
    n = len(ops)
    prod = {v: k for k in range(n) for v in wt[k] if v is not None}
    level = [0] * n
    for k in range(n):
        for v in rd[k]:
            p = prod[v]
            level[k] = max(level[k], level[p] + (ops[p] in _TRIG or ops[p] == ca.OP_CALL))
    cone = [False] * n
    for k in range(n - 1, -1, -1):
        if ops[k] == ca.OP_CALL:
            cone[k] = True
        if cone[k]:
            for v in rd[k]:
                p = prod[v]
                if level[p] == level[k]:
                    cone[p] = True
    return sorted(range(n), key=lambda k: (level[k], not cone[k], k))


#: The relative costs of a value carried between two loops (:func:`_schedule`): its store to
#: ``cw`` in the loop that computes it, its load in each later loop that reads it.
_STORE, _LOAD = 2, 1


def _schedule(segs):
    """The segments with fewer values carried between them: the same records, some moved.

    Every value has one name and one record writing it (until the copies below), so a record can
    move to a later segment as long as it stays before the records reading it. Three moves:

    - an output is written in the segment that computes its value (not carried to the last);
    - an operation whose value is read only in later segments moves (in reverse order, its
      readers placed first) to the first of them, when that saves at least what it costs
      (its value's store and load against its operands' new stores and loads, :data:`_STORE`,
      :data:`_LOAD`);
    - an input or a constant read in a segment that does not compute it is read (or written)
      again there instead of being carried.

    Nothing is computed differently: the results are the same bits.
    """
    recs = [rec for rs, _ in segs for rec in rs]
    seg, start = [], []
    for s, (rs, _) in enumerate(segs):
        start.append(len(seg))
        seg.extend([s] * len(rs))
    prod, readers = {}, {}
    for j, (_, rd, wt, _) in enumerate(recs):
        for v in rd:
            readers.setdefault(v, []).append(j)
        for v in wt:
            prod[v] = j
    # outputs right after the record computing their value
    after = {}
    for j, (_, rd, _, kind) in enumerate(recs):
        if kind == "out" and rd[0] in prod:
            p = prod[rd[0]]
            after.setdefault(p, []).append(j)
            seg[j] = seg[p]
    # operations sunk towards their readers, the last first
    front = [[] for _ in segs]
    for j in range(len(recs) - 1, -1, -1):
        _, rd, wt, kind = recs[j]
        if kind != "op":
            continue
        uses = {seg[r] for v in wt for r in readers.get(v, ())}
        if not uses or seg[j] in uses:
            continue
        t = min(uses)
        gain = _LOAD + (_STORE if max(uses) == t else 0)
        for v in set(rd):
            p = prod[v]
            there = {seg[r] for r in readers[v] if r != j} | {seg[p]}
            if t in there or recs[p][3] == "const":
                continue
            gain -= _LOAD + (0 if recs[p][3] == "in" or max(there) > seg[p] else _STORE)
        if gain >= 0:
            seg[j] = t
            front[t].append(j)
    placed = {j for fr in front for j in fr} | {j for js in after.values() for j in js}
    order = [[] for _ in segs]
    for s in range(len(segs)):
        order[s].extend(reversed(front[s]))
    for j in range(len(recs)):
        if j not in placed:
            order[seg[j]].append(j)
    order = [[i for j in ids for i in (j, *after.get(j, ()))] for ids in order]
    # inputs and constants read again where they are read
    out = []
    for s, ids in enumerate(order):
        have = {v for j in ids for v in recs[j][2]}
        copies = []
        for j in ids:
            for v in recs[j][1]:
                if v not in have and recs[prod[v]][3] in ("in", "const"):
                    have.add(v)
                    copies.append(recs[prod[v]])
        out.append(copies + [recs[j] for j in ids])
    # an input or a constant no segment reads where it was first written: dropped there
    for s, rs in enumerate(out):
        read = {v for rec in rs for v in rec[1]}
        out[s] = [rec for rec in rs if rec[3] not in ("in", "const") or read.intersection(rec[2])]
    return [(rs, calls) for rs, (_, calls) in zip(out, segs)]


#: The alignment of the arrays of rows the vectorised loops read and write: one 64-byte line a
#: row of 8 lanes (a row across two lines costs both).
_ALIGN = " __attribute__((aligned(64)))"


def _assemble(name, f, segs, lanes, sizes):
    args = ", ".join([f"const double* restrict in{j}" for j in range(f.n_in())]
                     + [f"double* restrict out{j}" for j in range(f.n_out())])
    # per segment: values read before being written there (live in from an earlier segment)
    # and values written; a live-in of a later segment is carried in the array cw
    live_in, written = [], []
    for recs, _ in segs:
        li, wr = set(), set()
        for _, rd, wt, _ in recs:
            li |= set(rd) - wr
            wr |= set(wt)
        live_in.append(li)
        written.append(wr)
    n_ta, n_tr, n_tab, widths = sizes
    out = [f"__attribute__((noinline)) static void {name}({args}) {{", f"  enum {{ L = {lanes} }};"]
    if n_ta:
        out.append(f"  double ta[{n_ta}][L]{_ALIGN}, tr[{n_tr}][L]{_ALIGN};")
    if n_tab:
        # per table call: its cell and corner weights, and its outputs
        out.append(f"  double ti[{6 * n_tab}][L]{_ALIGN};")
        shape = "[{w}][L]" if lanes in _TRANSPOSED else "[L][{w}]"  # value-major: transposed
        out.extend(f"  double tc{i}{shape.format(w=w)} __attribute__((aligned(64)));"
                   for i, w in enumerate(widths))
    carried = sorted(set().union(*live_in[1:]) if len(segs) > 1 else set(), key=_order)
    slot = {v: j for j, v in enumerate(carried)}
    if carried:
        out.append(f"  double cw[{len(carried)}][L]{_ALIGN};")
    for s, (recs, calls) in enumerate(segs):
        later = set().union(*live_in[s + 1:]) if s + 1 < len(segs) else set()
        if recs:
            out.append('  _Pragma("omp simd")')
            out.append("  for (int l = 0; l < L; ++l) {")
            names = sorted(live_in[s] | written[s], key=_order)
            if names:
                out.append("    double " + ", ".join(names) + ";")
            out.extend(f"    {v}=cw[{slot[v]}][l];" for v in sorted(live_in[s], key=_order))
            out.extend("    " + rec[0] for rec in recs)
            out.extend(f"    cw[{slot[v]}][l]={v};"
                       for v in sorted(written[s] & later, key=_order))
            out.append("  }")
        # the scalar lines after it, lane by lane (consecutive ones in one loop), and blocks
        run = []
        for item in [*calls, None]:
            if isinstance(item, list):
                run.extend(item)
            elif isinstance(item, str) and not isinstance(item, _Block):
                run.append(item)
            else:
                if run:
                    out.append("  for (int l = 0; l < L; ++l) {")
                    out.extend("    " + code for code in run)
                    out.append("  }")
                    run = []
                if item is not None:
                    out.append(item)
    out.append("}")
    head = _TRANSPOSE_HEAD if n_tab and lanes in _TRANSPOSED else ""
    return head + "\n".join(out) + "\n"


def _order(v):
    """Sort key of a value name ``w<slot>_<version>``."""
    a, b = v[1:].split("_")
    return int(a), int(b)


def _table_code(fname: str, ins: list[str], outs: list, rows: int, base: int, lanes: int = 0):
    """A call of a linear interpolant on a uniform 2-D grid as ``(cell, loads, result, rows)``,
    the operations of casadi_interpn in its order.

    ``cell`` (vectorised) finds the cell, the index of its first value in the cell-major table
    (:func:`_cell_major`; a whole number, exact in double) and the weights of its four corners
    and writes them to ``ti`` from row ``rows`` on (6 rows); ``loads`` (scalar lines, one lane
    each) copy the cell's values, four corners per distinct output (an output equal to an
    earlier one at every node shares them), into the lane-major buffer ``tc<rows / 6>[l][..]``;
    ``result`` (vectorised) takes the weighted sums into the outputs; the last item is the
    buffer's width. None if the call is not such a table, or if a grid node is not exactly
    ``g0 + i * step`` in double (the cell's nodes are computed, not loaded).
    """
    if fname not in TABLES:
        return None
    grids, values, m = TABLES[fname]
    if len(grids) != 2 or len(ins) != 2 or len(outs) != m:
        return None
    first, uniq = _distinct(values, m)
    steps = []
    for g in grids:
        if len(g) < 2:
            return None
        step = (g[-1] - g[0]) / (len(g) - 1)
        if not np.array_equal(np.arange(len(g), dtype=float) * step + g[0], g):
            return None
        steps.append(step)
    tag = f"tb_{fname}"
    ng0 = len(grids[0])
    cell = []
    for d, (g, step) in enumerate(zip(grids, steps)):
        ng, x, t, f = len(g), ins[d], f"t_{d}", f"f_{d}"
        # casadi_low: (casadi_int) ((x-g0)*(ng-1)/dg), then clamped to [0, ng-2]; clamped in
        # double first, it is the same cell (a NaN, or a value the 64-bit conversion cannot hold,
        # converts to the most negative integer on x86-64, clamped to 0), and the loop stays in
        # doubles; then the weight (x-g[j])/(g[j+1]-g[j]) with the nodes g0 + j * step
        span = g[-1] - g[0]
        # dividing by a power of two is multiplying by its inverse, exactly
        scale = (f"*{_const(1.0 / span)}" if span > 0 and math.frexp(span)[0] == 0.5
                 else f"/({_const(span)})")
        # the nodes f step + g0: with g0 = 0 the addition changes nothing (f step >= +0), and
        # is left out
        origin = "" if g[0] == 0.0 else f"+({_const(g[0])})"
        # the three clamps (t >= 0, else 0; t < 2^63, else 0; t <= ng - 2, else ng - 2) in
        # the reverse order, each testing t itself (so that the tests run side by side): the
        # same value for every t (NaN, +-0 and +-inf included)
        cell.append(f"double {t}=(({x}-({_const(g[0])}))*{ng - 1}.){scale}; "
                    f"double m_{d}=({t}<={ng - 2}.)?{t}:{ng - 2}.; "
                    f"m_{d}=({t}<9223372036854775808.)?m_{d}:0.; {t}=({t}>=0.)?m_{d}:0.; "
                    f"double {f}=floor({t}); "
                    f"double lo_{d}=({f}*{_const(step)}){origin}, "
                    f"hi_{d}=(({f}+1.)*{_const(step)}){origin}; "
                    f"double a_{d}=({x}-lo_{d})/(hi_{d}-lo_{d});")
    # the cell's first value in the cell-major table (exact: whole numbers far below 2^53); the
    # corner weights in casadi_interpn's order (the first dimension flips first)
    width = 4 * len(uniq)
    cell.append(f"ti[{rows}][l]=(f_0+f_1*{ng0 - 1}.)*{width}.; "
                f"ti[{rows + 2}][l]=(1.*(1.-a_0))*(1.-a_1); ti[{rows + 3}][l]=(1.*a_0)*(1.-a_1); "
                f"ti[{rows + 4}][l]=(1.*(1.-a_0))*a_1; ti[{rows + 5}][l]=(1.*a_0)*a_1;")
    cell = "{ " + " ".join(cell) + " }"
    # the cell's values are contiguous (table_definitions): one copy of `width` doubles a lane;
    # with 8 or 4 lanes transposed in registers into the value-major buffer (_transpose_block)
    buf = f"tc{rows // 6}"
    if lanes in _TRANSPOSED:
        loads = _Block(_transpose_block(f"{tag}_c", f"ti[{rows}]", buf, width, lanes))
        at = "{0}[{1}][l]"
    else:
        loads = [f"{{ const double* c=&{tag}_c[(long)ti[{rows}][l]];"]
        loads += [f"  {buf}[l][{k}]=c[{k}];" for k in range(width)]
        loads[-1] += " }"
        at = "{0}[l][{1}]"
    sums = []
    for r in range(len(uniq)):
        terms = "0."
        for c in range(4):
            terms = f"({terms}+ti[{rows + 2 + c}][l]*{at.format(buf, 4 * r + c)})"
        sums.append(f"double s_{r}={terms};")
    result = "{ " + " ".join(sums + [f"{o}=s_{uniq.index(first[j])};" for j, o in enumerate(outs)
                                    if o is not None]) + " }"
    return cell, loads, result, width


class _Block(str):
    """C text a segment runs after its vectorised loop as it is (not inside a loop over the
    lanes)."""


#: With AVX-512 (8 lanes) or AVX (4): the lanes' rows of a table lookup (each ``width``
#: contiguous doubles, a multiple of 4) loaded whole and transposed in registers into the
#: value-major buffer (value, then lane), which the next vectorised loop reads contiguously;
#: copies only, so every value is the same bits. Without those instructions: the same copy,
#: value by value.
_TRANSPOSE_HEAD = """#if defined(__AVX512F__) || defined(__AVX__)
#include <immintrin.h>
#endif
"""
#: The lane counts whose table lookups are transposed so (:func:`_transpose_block`).
_TRANSPOSED = (4, 8)


def _transpose_block(table: str, index: str, buf: str, width: int, lanes: int = 8) -> str:
    """C block copying ``table[(long) index[l] + k]`` to ``buf[k][l]`` for ``lanes`` (8 or 4)
    lanes ``l`` and ``k < width`` (a multiple of 4). With 8 lanes and AVX-512: an 8 x 8
    transpose (24 shuffles) per 8 values and an 8 x 4 one (4 unpacks, 4 two-source permutes)
    for a last 4; with 4 lanes and AVX: a 4 x 4 transpose (4 unpacks, 4 lane permutes) per 4
    values; else lane by lane."""
    guard = "__AVX__" if lanes == 4 else "__AVX512F__"
    body = _transpose4(buf, width) if lanes == 4 else _transpose8(buf, width)
    return "\n".join(["  {", f"    const double* c_[{lanes}];",
                      f"    for (int l = 0; l < {lanes}; ++l) c_[l] = &{table}[(long){index}[l]];",
                      f"#if defined({guard})", *body, "#else",
                      f"    for (int l = 0; l < {lanes}; ++l) for (int k = 0; k < {width}; ++k) "
                      f"{buf}[k][l] = c_[l][k];", "#endif", "  }"])


def _transpose4(buf: str, width: int) -> list[str]:
    """The AVX lines of :func:`_transpose_block` for 4 lanes."""
    out = []
    for k in range(0, width, 4):
        out.append("    {")
        out += [f"      __m256d r{i} = _mm256_loadu_pd(c_[{i}] + {k});" for i in range(4)]
        # t0: values 0/2 of lanes 0-1, t1: 1/3 of lanes 0-1; t2, t3 the same of lanes 2-3
        out.append("      __m256d t0 = _mm256_unpacklo_pd(r0, r1), t1 = _mm256_unpackhi_pd(r0, r1), "
                   "t2 = _mm256_unpacklo_pd(r2, r3), t3 = _mm256_unpackhi_pd(r2, r3);")
        out.append(f"      _mm256_store_pd({buf}[{k}], _mm256_permute2f128_pd(t0, t2, 0x20)); "
                   f"_mm256_store_pd({buf}[{k + 1}], _mm256_permute2f128_pd(t1, t3, 0x20)); "
                   f"_mm256_store_pd({buf}[{k + 2}], _mm256_permute2f128_pd(t0, t2, 0x31)); "
                   f"_mm256_store_pd({buf}[{k + 3}], _mm256_permute2f128_pd(t1, t3, 0x31));")
        out.append("    }")
    return out


def _transpose8(buf: str, width: int) -> list[str]:
    """The AVX-512 lines of :func:`_transpose_block` for 8 lanes."""
    out = []
    k = 0
    while k < width:
        if width - k >= 8:
            out.append("    {")
            out += [f"      __m512d r{i} = _mm512_loadu_pd(c_[{i}] + {k});" for i in range(8)]
            out += [f"      __m512d t{2 * i} = _mm512_unpacklo_pd(r{2 * i}, r{2 * i + 1}), "
                    f"t{2 * i + 1} = _mm512_unpackhi_pd(r{2 * i}, r{2 * i + 1});"
                    for i in range(4)]
            # u0: values 0/4 of lanes 0-3, u1: 2/6, u2: 1/5, u3: 3/7; u4-u7 the same of lanes 4-7
            for h in (0, 4):
                out.append(
                    f"      __m512d u{h} = _mm512_shuffle_f64x2(t{h}, t{h + 2}, 0x88), "
                    f"u{h + 1} = _mm512_shuffle_f64x2(t{h}, t{h + 2}, 0xdd), "
                    f"u{h + 2} = _mm512_shuffle_f64x2(t{h + 1}, t{h + 3}, 0x88), "
                    f"u{h + 3} = _mm512_shuffle_f64x2(t{h + 1}, t{h + 3}, 0xdd);")
            for u, (lo, hi) in enumerate(((0, 4), (2, 6), (1, 5), (3, 7))):
                out.append(f"      _mm512_store_pd({buf}[{k + lo}], "
                           f"_mm512_shuffle_f64x2(u{u}, u{u + 4}, 0x88)); "
                           f"_mm512_store_pd({buf}[{k + hi}], "
                           f"_mm512_shuffle_f64x2(u{u}, u{u + 4}, 0xdd));")
            out.append("    }")
            k += 8
        else:
            out.append("    {")
            # z_i: the 4 values of lane i, then of lane i + 4
            out += [f"      __m512d z{i} = _mm512_insertf64x4(_mm512_castpd256_pd512("
                    f"_mm256_loadu_pd(c_[{i}] + {k})), _mm256_loadu_pd(c_[{i + 4}] + {k}), 1);"
                    for i in range(4)]
            out.append("      __m512d t0 = _mm512_unpacklo_pd(z0, z1), t1 = _mm512_unpackhi_pd(z0, z1), "
                       "t2 = _mm512_unpacklo_pd(z2, z3), t3 = _mm512_unpackhi_pd(z2, z3);")
            out.append("      const __m512i p0 = _mm512_set_epi64(13, 12, 5, 4, 9, 8, 1, 0), "
                       "p1 = _mm512_set_epi64(15, 14, 7, 6, 11, 10, 3, 2);")
            out.append(f"      _mm512_store_pd({buf}[{k}], _mm512_permutex2var_pd(t0, p0, t2)); "
                       f"_mm512_store_pd({buf}[{k + 2}], _mm512_permutex2var_pd(t0, p1, t2)); "
                       f"_mm512_store_pd({buf}[{k + 1}], _mm512_permutex2var_pd(t1, p0, t3)); "
                       f"_mm512_store_pd({buf}[{k + 3}], _mm512_permutex2var_pd(t1, p1, t3));")
            out.append("    }")
            k += 4
    return out


def _distinct(values, m):
    """``(first, uniq)`` of a table's ``m`` interleaved outputs: the first output equal to each
    at every node, and those that are distinct (ST's kp_n and kd_n are equal under the paper's
    rules: the same sum of the same products, computed once)."""
    first = [next(i for i in range(j + 1) if np.array_equal(values[i::m], values[j::m]))
             for j in range(m)]
    return first, sorted(set(first))


def _cell_major(grids, values, m) -> np.ndarray:
    """The table's values by cell (the first dimension fastest), each cell's four corners of
    each distinct output contiguous (output, then corner in casadi_interpn's order): what one
    lookup reads, in one or two cache lines."""
    values = np.asarray(values, dtype=float)
    n0, n1 = len(grids[0]), len(grids[1])
    _, uniq = _distinct(values, m)
    out = []
    for f1 in range(n1 - 1):
        for f0 in range(n0 - 1):
            for j in uniq:
                for dx, dy in ((0, 0), (1, 0), (0, 1), (1, 1)):
                    out.append(values[((f0 + dx) + (f1 + dy) * n0) * m + j])
    return np.array(out)


def _lookup_ops(fname: str) -> int:
    """The operations :func:`_table_code` writes for one lookup of the table ``fname``: per
    dimension 18 (the scaled position, its 3 clamps, floor, the 2 nodes with the grid's origin,
    the weight; 16 for an origin at 0), 3 for the first corner's index, 12 for the corner
    weights and 8 (4 products, 4 sums) per distinct output."""
    grids, values, m = TABLES[fname]
    return sum(16 if g[0] == 0.0 else 18 for g in grids) + 3 + 12 + 8 * len(_distinct(values, m)[1])


def table_definitions(f: ca.Function) -> str:
    """``static const double`` arrays of the tables ``f`` calls (for :func:`lane_step_source`)."""
    names = set()
    if f.is_a("SXFunction"):
        exprs = None
        for k in range(f.n_instructions()):
            if f.instruction_id(k) == ca.OP_CALL:
                exprs = f.instructions_sx() if exprs is None else exprs
                names.add(exprs[k].which_function().name())
    out = []
    for nm in sorted(names & set(TABLES)):
        grids, values, m = TABLES[nm]
        if len(grids) != 2:
            continue
        cells = _cell_major(grids, values, m)
        out.append(f"static const double tb_{nm}_c[{len(cells)}] __attribute__((aligned(64))) = {{"
                   + ",".join(_const(v) for v in cells) + "};")
    return "\n".join(out) + ("\n" if out else "")
