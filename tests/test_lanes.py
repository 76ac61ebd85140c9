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
from twinrotor.codegen.lanes import VECTOR_TRIG, isa_flags, lane_step_source, vector_trig_available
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
