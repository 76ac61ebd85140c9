"""One logged run of the closed loop as compiled C: what :func:`twinrotor.simulate` runs.

For one closed loop (:class:`twinrotor.closed_loop.ClosedLoop`), CasADi generates C for
``cl_init`` and the logged step ``cl_step_<scheme>(z, w_ext, P) -> (z_next, log)``, the very Functions
that :meth:`~twinrotor.closed_loop.ClosedLoop.run` evaluates in the CasADi virtual machine. A
small driver written here loops the step over the samples with the state in place, reads each
sample's external input from a column of ``W`` and writes each sample's log into a column of a
numpy array, so a run makes a few ctypes calls (one per block of
:data:`~twinrotor.closed_loop.BLOCK` samples, for the progress bar) and converts nothing.

The library is built and cached like the sweeps' loops (:func:`twinrotor.codegen.build.build_shared`:
content hash of the C text, compiler, flags and versions; loaded only from a verified entry). So
that a new process need not build the symbolic loop only to hash its C, a record of the cache
(:func:`twinrotor.cache.read_record`) names the build of the loop's description (the package's
source, the components' code, the build options, CasADi, the compiler and the flags); the entry
it names is verified like any reused build before it is loaded. The library is compiled with the
pinned flags alone (no vector instruction set, no vector math library), so it
computes the virtual machine's bits: :meth:`CompiledRun.run` returns what ``ClosedLoop.run``
returns (a test compares them, 1e-12). It is optimised at ``-O1`` (:data:`RUN_FLAGS`), which
changes no value (no contraction, no fast math at any level) and halves the compiler's time on a
first run, for a logged run of about the same speed (the sweeps' loops keep ``-O3``). Without a
C compiler, or if the build fails, :func:`compiled_run` warns once and returns None: the caller
then runs the virtual machine.
"""

from __future__ import annotations

import ctypes
import functools
import re
import threading
import warnings

import numpy as np

from twinrotor.cache import library_origin, read_record, write_record
from twinrotor.closed_loop import BLOCK, ClosedLoop
from twinrotor.codegen.build import (
    CFLAGS, BuildFailedWarning, build_key, build_shared, compiler, load_shared,
)
from twinrotor.codegen.size import check_function, check_loop
from twinrotor.codegen.sources import generate_c
from twinrotor.components import c_identifier
from twinrotor.errors import TwinrotorInputError

__all__ = ["CompiledRun", "compiled_run", "run_sources", "RUN_FLAGS"]

#: Added to the pinned flags for the logged run's library (module docstring).
RUN_FLAGS = ("-O1",)

_DRIVER = r"""
/* twinrotor single-run driver: cl_init, then {step} over the samples, the log written in place. */
#include <stdlib.h>
#include <string.h>
#include "twinrotor_run.h"

#define TR_NZ {nz}
#define TR_NP {np_}
#define TR_NEXT {n_ext}
#define TR_NLOG {n_log}
#define TR_HOLD {hold}  /* 1: {step}_hold at the samples where cl_flag is 0 (a multirate scheme) */
#define TR_SHORTCUT {shortcut}  /* 1: {step}_shortcut first at the samples, {step} where its log's row
                             TR_SHORTCUT_I (its shortcut() condition) is 0 */
#define TR_SHORTCUT_I {shortcut_i}

static casadi_int tr_max(casadi_int a, casadi_int b) {{ return a > b ? a : b; }}

typedef struct {{ const double** arg; double** res; casadi_int* iw; double* w; }} tr_work;

static int tr_alloc(tr_work* m) {{
  casadi_int na, nr, ni, nw, na2, nr2, ni2, nw2;
  {step}_work(&na, &nr, &ni, &nw);
  cl_init_work(&na2, &nr2, &ni2, &nw2);
  na = tr_max(tr_max(na, na2), 3); nr = tr_max(tr_max(nr, nr2), 2);
  ni = tr_max(ni, ni2); nw = tr_max(nw, nw2);
#if TR_HOLD
  {step}_hold_work(&na2, &nr2, &ni2, &nw2);
  na = tr_max(na, na2); nr = tr_max(nr, nr2); ni = tr_max(ni, ni2); nw = tr_max(nw, nw2);
  cl_flag_work(&na2, &nr2, &ni2, &nw2);
  na = tr_max(na, na2); nr = tr_max(nr, nr2); ni = tr_max(ni, ni2); nw = tr_max(nw, nw2);
#endif
#if TR_SHORTCUT
  {step}_shortcut_work(&na2, &nr2, &ni2, &nw2);
  na = tr_max(na, na2); nr = tr_max(nr, nr2); ni = tr_max(ni, ni2); nw = tr_max(nw, nw2);
#endif
  m->arg = malloc(sizeof(double*) * na);
  m->res = malloc(sizeof(double*) * nr);
  m->iw = malloc(sizeof(casadi_int) * (ni + 1));
  m->w = malloc(sizeof(double) * (nw + 1));
  return !(m->arg && m->res && m->iw && m->w);
}}

static void tr_free(tr_work* m) {{ free(m->arg); free(m->res); free(m->iw); free(m->w); }}

/* The initial state z (TR_NZ) of parameters P; ext0: the file reference's first samples (read
   only when cl_init takes them). Returns 0 on success. */
int tr_init(const double* P, const double* ext0, double* z) {{
  tr_work m;
  int status = tr_alloc(&m) ? 1 : 0;
  if (!status) {{
    int mem = cl_init_checkout();
    m.arg[0] = P; m.arg[1] = ext0; m.res[0] = z;
    if (cl_init(m.arg, m.res, m.iw, m.w, mem)) status = 2;
    cl_init_release(mem);
  }}
  tr_free(&m);
  return status;
}}

/* n samples from the state z (updated in place). W: TR_NEXT rows of leading dimension ldw, column
   k the external input of sample k (NULL: zeros); L: TR_NLOG rows of leading dimension ldl, column
   k the log of sample k (NULL: no log). Returns 0 on success. */
int tr_run(const double* P, double* z, long n, const double* W, long ldw, double* L, long ldl) {{
  tr_work m;
  double zb[TR_NZ], wk[TR_NEXT], lk[TR_NLOG + 1];
  double *cur = z, *nxt = zb, *tmp;
  int status = tr_alloc(&m) ? 1 : 0;
  if (!status) {{
    int mem = {step}_checkout();
#if TR_HOLD
    int mem_h = {step}_hold_checkout(), mem_f = cl_flag_checkout();
    double flag;
#endif
#if TR_SHORTCUT
    int mem_x = {step}_shortcut_checkout();
#endif
    memset(wk, 0, sizeof(wk));
    for (long k = 0; k < n; ++k) {{
      if (W) for (int j = 0; j < TR_NEXT; ++j) wk[j] = W[j * ldw + k];
#if TR_HOLD
      m.arg[0] = cur; m.arg[1] = P; m.res[0] = &flag;
      if (cl_flag(m.arg, m.res, m.iw, m.w, mem_f)) {{ status = 3; break; }}
#endif
      m.arg[0] = cur; m.arg[1] = wk; m.arg[2] = P; m.res[0] = nxt; m.res[1] = lk;
#if TR_SHORTCUT
      if (flag == 0.) {{
        if ({step}_hold(m.arg, m.res, m.iw, m.w, mem_h)) {{ status = 3; break; }}
      }} else {{
        if ({step}_shortcut(m.arg, m.res, m.iw, m.w, mem_x)) {{ status = 3; break; }}
        if (lk[TR_SHORTCUT_I] == 0. && {step}(m.arg, m.res, m.iw, m.w, mem)) {{ status = 3; break; }}
      }}
#elif TR_HOLD
      if ((flag != 0. ? {step}(m.arg, m.res, m.iw, m.w, mem)
                      : {step}_hold(m.arg, m.res, m.iw, m.w, mem_h))) {{ status = 3; break; }}
#else
      if ({step}(m.arg, m.res, m.iw, m.w, mem)) {{ status = 3; break; }}
#endif
      if (L) for (int i = 0; i < TR_NLOG; ++i) L[i * ldl + k] = lk[i];
      tmp = cur; cur = nxt; nxt = tmp;
    }}
    {step}_release(mem);
#if TR_HOLD
    {step}_hold_release(mem_h); cl_flag_release(mem_f);
#endif
#if TR_SHORTCUT
    {step}_shortcut_release(mem_x);
#endif
    if (cur != z) memcpy(z, cur, sizeof(double) * TR_NZ);
  }}
  tr_free(&m);
  return status;
}}

int tr_nz(void) {{ return TR_NZ; }}
int tr_np(void) {{ return TR_NP; }}
int tr_next(void) {{ return TR_NEXT; }}
int tr_nlog(void) {{ return TR_NLOG; }}
"""


def run_sources(loop: ClosedLoop) -> dict[str, str]:
    """``{filename: text}`` of the generated C of ``cl_init`` and the logged step, its header and
    the driver (:data:`_DRIVER`), for one closed loop."""
    hold = loop.multirate(log=True) or ()
    exact = loop.shortcut_path(log=True) if hold else None
    files = generate_c([loop.init, loop.step, *hold, *([exact] if exact else [])], "twinrotor_run")
    files["tr_run_driver.c"] = _DRIVER.format(
        step=loop.step.name(), nz=len(loop.z), np_=len(loop.P), n_ext=loop.n_ext,
        n_log=len(loop.log_names), hold=int(bool(hold)), shortcut=int(exact is not None),
        shortcut_i=loop.shortcut_index if exact is not None else -1)
    return files


class CompiledRun:
    """The compiled logged run of one closed loop: :meth:`run` has the signature and the results
    of :meth:`twinrotor.closed_loop.ClosedLoop.run`."""

    backend = "c"

    def __init__(self, loop: ClosedLoop, lib_path):
        self.loop, self.path = loop, lib_path
        self._lib = ctypes.CDLL(str(lib_path))
        self._init, self._run = self._lib.tr_init, self._lib.tr_run
        for f in (self._init, self._run):
            f.restype = ctypes.c_int
        self._init.argtypes = [ctypes.c_void_p] * 3
        self._run.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_long, ctypes.c_void_p,
                              ctypes.c_long, ctypes.c_void_p, ctypes.c_long]
        sizes = (self._lib.tr_nz(), self._lib.tr_np(), self._lib.tr_next(), self._lib.tr_nlog())
        if sizes != (len(loop.z), len(loop.P), loop.n_ext, len(loop.log_names)):
            raise RuntimeError(f"{library_origin(lib_path)} was built for another loop layout")

    def run(self, P, W=None, log: bool = False, progress=None):
        """The final loop state and the log (signals x samples; empty without ``log``), as
        :meth:`twinrotor.closed_loop.ClosedLoop.run` computes them."""
        loop = self.loop
        P = np.ascontiguousarray(P, dtype=np.float64)
        if P.shape != (len(loop.P),):
            raise ValueError(f"P must have {len(loop.P)} entries, got shape {P.shape}")
        n = int(loop.P.get(P, "sim.n_steps"))
        if W is not None:
            W = np.ascontiguousarray(W, dtype=np.float64)
        if loop.n_ext > 2 and (W is None or W.shape[0] != loop.n_ext):
            raise TwinrotorInputError("ref.kind = file needs the reference's samples "
                                      "(--reference-file, or simulate(reference=...))")
        if W is not None and W.shape != (loop.n_ext, n):
            raise ValueError(f"W must have shape ({loop.n_ext}, {n}), got {W.shape}")
        z = np.empty(len(loop.z))
        ext0 = (np.ascontiguousarray(W[2:, 0]) if loop.n_ext > 2 and n
                else np.zeros(max(loop.n_ext - 2, 1)))
        self._check(self._init(P.ctypes.data, ext0.ctypes.data, z.ctypes.data))
        logs = np.empty((len(loop.log_names), n if log else 0))
        done = 0
        while done < n:
            b = min(BLOCK, n - done)
            w_ptr = None if W is None else W.ctypes.data + 8 * done
            l_ptr = logs.ctypes.data + 8 * done if log else None
            self._check(self._run(P.ctypes.data, z.ctypes.data, b, w_ptr, n, l_ptr, n))
            done += b
            if progress is not None:
                progress(b)
        return z, logs

    def _check(self, status):
        if status:
            raise RuntimeError(f"the compiled run {library_origin(self.path)} failed (status "
                               f"{status})")


_lock = threading.Lock()


@functools.lru_cache(maxsize=64)
def _cached(loop):
    check_loop(loop)  # from the build options, before anything is built
    name = "twinrotor_run_" + c_identifier(loop.scheme.name)
    desc = _description(loop)
    rec = read_record("run-library", desc) if desc is not None else None
    lib = None
    if (isinstance(rec, dict) and rec.get("name") == name and isinstance(rec.get("key"), str)
            and re.fullmatch(r"[0-9a-f]{24}", rec["key"])):
        lib = load_shared(name, rec["key"])  # verified as any reused build
    if lib is None:
        check_function(loop.step, f"the generated run of {loop.scheme.name}", loop.scheme,
                       dict(loop.build))
        try:
            files = run_sources(loop)
        except (RuntimeError, NotImplementedError) as exc:  # a Function CasADi cannot write as C
            warnings.warn(f"the loop of {loop.scheme.name} cannot be generated as C "
                          f"({' '.join(str(exc).split())[:200]}): falling back to the CasADi "
                          "virtual machine (same results, slower)", BuildFailedWarning,
                          stacklevel=3)
            return None
        main = files.pop("twinrotor_run.c")
        lib = build_shared(main, name, extra_sources=files, extra_flags=RUN_FLAGS)
        if lib is None:
            return None
        if desc is not None:
            write_record("run-library", desc, {"name": name,
                                               "key": build_key(main, name, files,
                                                                RUN_FLAGS)[0]})
    try:
        return CompiledRun(loop, lib)
    except (OSError, RuntimeError, AttributeError) as exc:
        warnings.warn(f"the compiled run {library_origin(lib)} cannot be loaded ({exc}): falling "
                      "back to the CasADi virtual machine (same results, slower)",
                      BuildFailedWarning, stacklevel=3)
        return None


def _description(loop):
    """Everything the generated C of ``loop`` depends on, without generating it: the package's
    source, the code of the components, the build options, CasADi, the compiler and the flags;
    None when a component's code cannot be named (then the C is generated to find its build)."""
    import casadi as ca

    from twinrotor.components import code_identities, code_identity

    parts = code_identities([loop.scheme, *loop.disturbances, *loop.metrics,
                             *dict.fromkeys(loop.references)])
    cc = compiler()
    if parts is None or cc is None:
        return None
    return {"code": code_identity(), "scheme": loop.scheme.name, "components": parts,
            "build": [[repr(k), repr(v)] for k, v in loop.build], "casadi": ca.__version__,
            "compiler": list(cc), "flags": list(CFLAGS + RUN_FLAGS)}


def compiled_run(loop: ClosedLoop) -> CompiledRun | None:
    """The compiled logged run of ``loop`` (built, or loaded from the verified cache, once per
    loop and process); None when it cannot be built (no compiler, a failed build: one warning),
    and the caller runs :meth:`~twinrotor.closed_loop.ClosedLoop.run` instead."""
    if not isinstance(loop, ClosedLoop):
        raise TypeError(f"compiled_run takes a ClosedLoop (twinrotor.closed_loop.closed_loop), "
                        f"got {type(loop).__name__}")
    with _lock:
        return _cached(loop)
