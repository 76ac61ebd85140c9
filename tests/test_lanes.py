"""The step written over scenarios in SIMD lanes (twinrotor.codegen.lanes) against the CasADi VM
and CasADi's own C, and the hand-written C reference loop of the benchmark."""

import ctypes
import re

import casadi as ca
import numpy as np
import pytest

from twinrotor.engines.bench import handwritten_loop, numpy_loop, python_loop
from twinrotor.closed_loop import closed_loop, scheme_names
from twinrotor.codegen.build import build_shared
from twinrotor.codegen.lanes import (
    VECTOR_TRIG, isa_flags, lane_step_source, table_definitions, vector_trig_available,
)
from twinrotor.codegen.loop import LANE_FLAGS, VECTOR_TRIG_FLAGS, VECTOR_TRIG_LIBS, compiled_loop
from twinrotor.params import Config


#: Smaller builds of the schemes whose step is long (the same operations, fewer of them): the MPC
#: with 3 solver iterations on 2 moves per axis (its default build, 15 iterations on 4 moves, is
#: checked against simulate through export-controller in tests/test_export.py).
_SMALL = {"mpc": {"mpc.iterations": 3, "mpc.moves": 2}}


def _rows(cl, n=11, base=None):
    """n scenarios (not a whole number of lane batches), three disturbances, two lengths."""
    kinds = ("random", "sine", "pulse")
    cfgs = [(base or Config()).with_overrides({"disturbance.kind": kinds[i % 3], "disturbance.seed": i,
                                     "sim.duration": 0.35 if i % 2 else 0.2})
            for i in range(n)]
    return np.array([cl.vector(c) for c in cfgs])


@pytest.mark.parametrize("name", scheme_names())
def test_lane_loops_against_casadi_c_and_vm(name):
    """Every scheme, 11 scenarios of two lengths (a short last batch, per-lane ends): the exact
    lanes equal CasADi's C bit for bit; the default lanes (libmvec's sin and cos) equal the CasADi
    VM to 1e-12 and are the same bits on 1 and 2 threads and from run to run."""
    base = Config().with_overrides(_SMALL.get(name, {}))
    cl = closed_loop(name, base)
    exact, fast = compiled_loop(cl, "c-exact"), compiled_loop(cl)
    assert exact.backend == "c-exact" and exact.lanes == isa_flags()[1] >= 1
    assert fast.backend == ("c" if vector_trig_available() else "c-exact")
    P = _rows(cl, base=base)
    np.testing.assert_array_equal(exact.run(P, 2), compiled_loop(cl, "c-scalar").run(P, 1))
    Z = fast.run(P, 2)
    np.testing.assert_array_equal(Z, fast.run(P, 1))
    np.testing.assert_array_equal(Z, fast.run(P, 2))
    for j in range(len(P)):
        np.testing.assert_allclose(Z[j], cl.run(P[j])[0].ravel(), rtol=1e-12, atol=1e-12)


def _lane_eval(f, X, lanes, vector_trig):
    """Evaluate the lane C of ``f`` (inputs x, y) at the columns of X (2, lanes)."""
    src = lane_step_source(f, "fl", lanes, vector_trig)
    assert src is not None
    driver = ("#include <math.h>\n" + (VECTOR_TRIG if vector_trig else "") + src
              + "void run(const double* a, const double* b, double* o) { fl(a, b, o); }\n")
    flags = LANE_FLAGS + isa_flags()[0] + (VECTOR_TRIG_FLAGS if vector_trig else ())
    lib = build_shared(driver, f"test_lane_ops_{f.name()}", extra_flags=flags,
                       libs=VECTOR_TRIG_LIBS if vector_trig else ())
    dll = ctypes.CDLL(str(lib))
    x = np.ascontiguousarray(X[0])
    y = np.ascontiguousarray(X[1])
    out = np.empty((f.nnz_out(0), lanes))
    dll.run(ctypes.c_void_p(x.ctypes.data), ctypes.c_void_p(y.ctypes.data),
            ctypes.c_void_p(out.ctypes.data))
    return out


@pytest.mark.parametrize("vector_trig", [False, True])
def test_lane_operations_equal_the_vm_on_special_values(vector_trig):
    """Each operation the writer knows, at NaN, +-inf, +-0 and ordinary values, gives what the
    CasADi VM gives: the same value (NaN where the VM has NaN); with libmvec's sin, cos, exp and
    log those within 4 ulp (the same infinities and NaNs: exp(-inf) = 0, log(0) = -inf, log of
    a negative value NaN)."""
    if vector_trig and not vector_trig_available():
        pytest.skip("no libmvec on this machine: the loop uses the exact lanes")
    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    ops = [x + y, x - y, x * y, x / y, -x, x * x, 2 * x, ca.fabs(x), ca.floor(x), ca.ceil(x),
           ca.sqrt(x), 1 / x, x < y, x <= y, x == y, x != y, ca.logic_not(x),
           ca.logic_and(x, y), ca.logic_or(x, y), ca.if_else(x, y, 0), ca.fmax(x, y),
           ca.fmin(x, y), ca.sign(x), ca.sin(x), ca.cos(x), ca.if_else(x > y, ca.sin(y), x),
           ca.exp(x), ca.log(x)]
    trig = [23, 24, 25, 26, 27]
    other = [k for k in range(len(ops)) if k not in trig]
    f = ca.Function("ops_v" if vector_trig else "ops", [x, y], [ca.vertcat(*ops)])
    lanes = isa_flags()[1]
    vals = [np.nan, np.inf, -np.inf, 0.0, -0.0, 1.5, -2.25, 3.0]
    pairs = [(a, b) for a in vals for b in vals]
    for start in range(0, len(pairs), lanes):
        chunk = pairs[start:start + lanes]
        chunk += [chunk[-1]] * (lanes - len(chunk))
        got = _lane_eval(f, np.array(chunk).T, lanes, vector_trig)
        for j, (a, b) in enumerate(chunk):
            want = np.asarray(f(a, b)).ravel()
            msg = f"x={a}, y={b}"
            if vector_trig:
                np.testing.assert_array_equal(got[other, j], want[other], err_msg=msg)
                np.testing.assert_allclose(got[trig, j], want[trig], rtol=4 * 2.0**-52,
                                           atol=0, err_msg=msg)
            else:
                np.testing.assert_array_equal(got[:, j], want, err_msg=msg)


def _lanes_of(f, inputs, lanes, vector_trig=False, schedule=True, tag="fl"):
    """Evaluate the lane C of ``f`` (its tables included) on ``inputs``, one ``(nnz, lanes)``
    array per input; its outputs as such arrays."""
    src = lane_step_source(f, "fl", lanes, vector_trig, schedule=schedule)
    assert src is not None
    args = ", ".join([f"in[{j}]" for j in range(f.n_in())] + [f"out[{j}]" for j in range(f.n_out())])
    driver = ("#include <math.h>\n" + (VECTOR_TRIG if vector_trig else "") + table_definitions(f)
              + src + f"void run(const double** in, double** out) {{ fl({args}); }}\n")
    flags = LANE_FLAGS + isa_flags()[0] + (VECTOR_TRIG_FLAGS if vector_trig else ())
    lib = build_shared(driver, f"test_lanes_{tag}", extra_flags=flags,
                       libs=VECTOR_TRIG_LIBS if vector_trig else ())
    ins = [np.ascontiguousarray(a, dtype=float) for a in inputs]
    outs = [np.empty((f.nnz_out(j), lanes)) for j in range(f.n_out())]
    pin = (ctypes.c_void_p * len(ins))(*[a.ctypes.data for a in ins])
    pout = (ctypes.c_void_p * len(outs))(*[a.ctypes.data for a in outs])
    ctypes.CDLL(str(lib)).run(pin, pout)
    return outs


def _same_bits(got, want, msg=""):
    """Equal values, NaN where NaN, and the same sign of every zero."""
    np.testing.assert_array_equal(got, want, err_msg=msg)
    ok = ~np.isnan(want)
    np.testing.assert_array_equal(np.signbit(got[ok]), np.signbit(want[ok]), err_msg=msg)


@pytest.mark.parametrize("lanes", sorted({isa_flags()[1], 2, 4}))
@pytest.mark.parametrize("schedule", [True, False])
def test_table_lookups_equal_the_vm_at_special_values(lanes, schedule):
    """A lookup in two uniform 2-D tables (an origin at -1 with a span of 2, a power of two,
    and one at 0 with a span of 3; three outputs, distinct in the first (12 values a cell) and
    all equal in the second (4 values a cell)) written over lanes (with 8 lanes its cells
    transposed in registers, 8 and 4 values at a time, with 4 lanes 4 at a time) gives the CasADi VM's bits at NaN,
    +-inf, +-0, the grids' ends and nodes, just outside them, and values far out (beyond 2^63
    once scaled to the grid): the cell clamps, the weights and the sums in casadi_interpn's
    order."""
    from twinrotor.components import register_table

    rng = np.random.default_rng(3)
    ga, gb = np.arange(41) * 0.05 - 1.0, np.arange(7) * 0.5
    gc = np.arange(5) * 0.25
    calls, x, y = [], ca.SX.sym("x"), ca.SX.sym("y")
    for name, grids in (("test_lanes_tab_a", (ga, gb)), ("test_lanes_tab_b", (gb, gc))):
        v = rng.normal(size=(3, len(grids[0]), len(grids[1])))
        if name.endswith("b"):
            v[1:] = v[0]
        flat = v.ravel(order="F")  # output fastest, then the first dimension
        interp = ca.interpolant(name, "linear", [list(g) for g in grids], flat.tolist(),
                                {"lookup_mode": ["exact"] * 2})
        register_table(name, grids, flat, 3)
        calls.append(interp(ca.vertcat(x, y)))
    f = ca.Function("tabs", [x, y], [ca.vertcat(*calls)])
    vals = [np.nan, np.inf, -np.inf, 0.0, -0.0, -1.0, 1.0, 3.0, 0.05, 0.7, -1.0000001, 1.0000001,
            3.0000001, 2.4999999, 4.6e17, 1e19, -1e19, 1e300, -1e300]
    pairs = [(a, b) for a in vals for b in vals]
    for start in range(0, len(pairs), lanes):
        chunk = pairs[start:start + lanes]
        chunk += [chunk[-1]] * (lanes - len(chunk))
        X = np.array(chunk).T
        got = _lanes_of(f, [X[:1], X[1:]], lanes, schedule=schedule, tag=f"tabs_{lanes}")[0]
        want = np.column_stack([np.asarray(f(a, b)).ravel() for a, b in chunk])
        _same_bits(got, want, f"pairs {chunk}")


def _segments(src):
    return src.count('_Pragma("omp simd")'), int((re.search(r"double cw\[(\d+)\]", src)
                                                     or [0, 0])[1])


def test_scheduled_lanes_carry_fewer_values_and_compute_the_same():
    """The scheduled step (lookups and their operands first, outputs where computed, operations
    sunk towards their readers, inputs read again) of a fuzzy scheme has fewer loops in the exact
    lanes (st-pid-afc: 6 -> 3) and carries fewer values between them in both (with libmvec:
    147 -> 87), and one step of 8 scenarios (states spread over the gain tables' cells) gives
    the CasADi VM's bits, scheduled and not (every scheme's whole runs:
    test_lane_loops_against_casadi_c_and_vm)."""
    name = "st-pid-afc"
    cl = closed_loop(name)
    f = cl.step_without_log
    for vt in (False, True):
        new = _segments(lane_step_source(f, "s", 8, vt))
        old = _segments(lane_step_source(f, "s", 8, vt, schedule=False))
        assert new[1] < old[1], (vt, new, old)
        assert new[0] <= old[0] and (vt or new[0] < old[0]), (vt, new, old)
    lanes = isa_flags()[1]
    rng = np.random.default_rng(1)
    P = np.column_stack([cl.vector(Config().with_overrides({"disturbance.seed": s}))
                         for s in range(lanes)])
    Z = np.column_stack([np.asarray(cl.init(P[:, j])).ravel() for j in range(lanes)])
    Z[:4] += rng.uniform(-0.6, 0.6, size=(4, lanes))  # angles and rates: errors over the tables
    W = rng.normal(scale=0.01, size=(2, lanes))
    want = np.column_stack([np.asarray(f(Z[:, j], W[:, j], P[:, j])).ravel()
                            for j in range(lanes)])
    for schedule in (True, False):
        got = _lanes_of(f, [Z, W, P], lanes, schedule=schedule, tag=f"sched_{name}")[0]
        _same_bits(got, want, f"schedule={schedule}")


def test_scheduling_flags_for_small_steps_only(monkeypatch):
    """GCC's scheduling before register allocation (no value changes: every scheme's loop built
    with it is checked against the VM above) is asked for a step of at most
    SCHED_MAX_INSTRUCTIONS instructions and not for a larger one (the MPC's solve, whose build
    it would triple); clang, or no compiler, gets neither GCC flag."""
    from twinrotor.codegen import loop as loop_mod

    small, large = closed_loop("pid-afc"), closed_loop("mpc")
    assert (small.step_without_log.n_instructions() <= loop_mod.SCHED_MAX_INSTRUCTIONS
            < large.step_without_log.n_instructions())
    gcc = ("/usr/bin/gcc", "gcc (Debian 12.2.0-14) 12.2.0")
    monkeypatch.setattr(loop_mod, "compiler", lambda: gcc)
    assert set(loop_mod.GCC_SCHED_FLAGS) <= set(loop_mod._lane_flags(small))
    assert not set(loop_mod.GCC_SCHED_FLAGS) & set(loop_mod._lane_flags(large))
    assert set(loop_mod.GCC_LANE_FLAGS) <= set(loop_mod._lane_flags(large))
    for cc in (("/usr/bin/clang", "Debian clang version 17.0.6"), None):
        monkeypatch.setattr(loop_mod, "compiler", lambda cc=cc: cc)
        assert loop_mod._lane_flags(small) == loop_mod.LANE_FLAGS


def test_lane_writer_declines_an_operation_it_does_not_know():
    """An operation outside its table (atan2) makes the writer return None, and a loop holding
    one runs in CasADi's C instead."""
    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    assert lane_step_source(ca.Function("f", [x, y], [ca.atan2(x, y)]), "f", 4) is None


@pytest.mark.parametrize("name,learn", [("pid-afc", False), ("pid-afc-il", True)])
def test_handwritten_c_and_python_loops_equal_the_symbolic_loop(name, learn):
    """The benchmark's hand-written C loop and its Python loops, written from the equations, agree
    with the symbolic loop to 1e-10 over 3 s of random disturbance, for three seeds."""
    cfg = Config().with_overrides({"disturbance.kind": "random", "sim.duration": 3.0})
    cl = closed_loop(name, cfg)
    seeds = (0, 5, 9)
    X = handwritten_loop(cfg, seeds=seeds, learn=learn)
    for s, x in zip(seeds, X, strict=True):
        c = cfg.with_overrides({"disturbance.seed": s})
        z = compiled_loop(cl).run(cl.vector(c)[None, :], 1)[0][:4]
        np.testing.assert_allclose(x, z, rtol=0, atol=1e-10)
        if s == 0:
            np.testing.assert_allclose(python_loop(c, learn=learn), z, rtol=0, atol=1e-10)
            np.testing.assert_allclose(numpy_loop(c, learn=learn), z, rtol=0, atol=1e-10)


def test_passthrough_rows_are_the_rows_a_function_copies():
    """`passthrough_rows` names the rows of the first output that are the same row of the first
    input unchanged (typed here: rows 0 and 2 copied, row 1 changed, row 3 the input's row 2,
    not its own), and the lanes' hold of the MPC (its held moves and filter) leaves exactly
    those rows of its step unwritten: its C text writes every other row of out0 and none of
    them."""
    from twinrotor.codegen.lanes import passthrough_rows

    z, p = ca.SX.sym("z", 4), ca.SX.sym("p")
    f = ca.Function("f", [z, p], [ca.vertcat(z[0], z[1] + p, z[2], z[2])])
    assert passthrough_rows(f) == (0, 2)
    cl = closed_loop("mpc", Config().with_overrides(_SMALL["mpc"]))
    hold = cl.multirate()[0]
    rows = passthrough_rows(hold)
    names = [cl.z.names[i] for i in rows]
    assert "c.v0_theta" in names and "x.theta" not in names
    src = lane_step_source(hold, "h", 8, False, rows)
    written = {int(m) for m in re.findall(r"out0\[(\d+)\*L\+l\]=", src)}
    assert written == set(range(len(cl.z))) - set(rows)


def test_lookup_bench_variants_compute_the_built_loops_values():
    """`scripts/lookup_bench.py` (ST-PID-AFC's lookups' copies and divisions written other ways)
    on a small run: every variant it times is C that differs from the built loop's (with 8
    lanes the two other copies and the doubled divisions, otherwise the doubled divisions; a
    rewrite that no longer changes the C prints "not built"), the doubled divisions are as many
    as the step's operation list has (its divisions and each lookup's two weights), and every
    variant computes the built loop's final states bit for bit (its check, exit 0), so that its
    ratios compare the same work written differently."""
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "scripts" / "lookup_bench.py"
    proc = subprocess.run([sys.executable, str(script), "--reference", "st-pid-afc",
                           "--scenarios", "9", "--duration", "0.2", "--rounds", "1"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-1000:] + proc.stderr[-1000:]
    assert "not built (the generated C" not in proc.stdout and "not timed" not in proc.stdout
    # the doubled divisions: every division of the step (its operation list) rewritten
    from twinrotor.codegen.lanes import operation_counts

    cfg = Config().with_overrides({"disturbance.kind": "random", "sim.duration": 0.2})
    f = closed_loop("st-pid-afc", cfg).step_without_log
    n_div = sum(f.instruction_id(k) == ca.OP_DIV for k in range(f.n_instructions()))
    n_div += 2 * operation_counts(f)["lookups"]  # each lookup's two weights
    m = re.search(r"divisions-twice: (\d+) divisions rewritten, (\d+) distinct divisors",
                  proc.stdout)
    assert m and int(m.group(1)) == n_div and 0 < int(m.group(2)) <= n_div, proc.stdout
    lines = proc.stdout.splitlines()
    head = next(i for i, ln in enumerate(lines) if ln.startswith("variant "))
    timed = {ln.split()[0] for ln in lines[head + 1:]}
    eight = isa_flags()[1] == 8
    assert timed == {"reference", "built", "divisions-twice",
                     *(("copy-8x4", "copy-gather") if eight else ())}
