"""The whole closed loop as generated C, compiled, and run over many scenarios from Python.

For one closed loop (:class:`twinrotor.closed_loop.ClosedLoop`: a scheme and its build options),
CasADi generates C for ``cl_init(P) -> z0`` and ``cl_step(z, w_ext, P) -> z_next`` (plant,
controller with its fuzzy lookup tables, disturbance generator with its random number generator,
metric accumulators). The step that runs is that same step written over a batch of scenarios
side by side in SIMD lanes (:mod:`twinrotor.codegen.lanes`; :data:`BACKENDS` for how exact;
CasADi's ``cl_step`` one scenario per call with backend ``c-scalar``). A small C driver written here loops the step over
the samples of each batch with the state in place, batches split across POSIX threads, and
returns only each scenario's final state (the metrics live in it), so nothing of a trajectory is
copied out. The library is compiled with pinned flags and cached by content hash
(:mod:`twinrotor.codegen.build`); Python calls the driver through ctypes, which releases the GIL.

Without a C compiler :func:`compiled_loop` warns once and returns a runner that computes the
same results in the CasADi virtual machine (:meth:`twinrotor.closed_loop.ClosedLoop.run`).
"""

from __future__ import annotations

import ctypes
import functools
import os
import threading
import warnings

import casadi as ca
import numpy as np

from twinrotor.closed_loop import ClosedLoop
from twinrotor.components import c_identifier
from twinrotor.cache import library_origin
from twinrotor.codegen.build import BuildFailedWarning, build_shared, compiler
from twinrotor.codegen.lanes import (
    VECTOR_TRIG, isa_flags, lane_step_source, passthrough_rows, table_definitions,
    vector_trig_available,
)
from twinrotor.codegen.size import check_function, check_loop
from twinrotor.codegen.sources import generate_c

__all__ = ["CompiledLoop", "VMLoop", "compiled_loop", "loop_sources", "default_threads", "BACKENDS"]

#: The threads' work sharing, the same in both drivers (inserted as ``{take}``).
_TAKE = r"""/* a thread's share: the batches of TR_G scenarios it takes from the shared counter *next
   (dynamic, so a thread slowed by other work takes fewer), each [lo, hi) of n */
typedef struct { const double* P; double* Z; long lo, hi, n; long* next; int status; } tr_job;

static int tr_take(tr_job* job) {
  long b = __atomic_fetch_add(job->next, 1, __ATOMIC_RELAXED);
  job->lo = b * TR_G;
  if (job->lo >= job->n) return 0;
  job->hi = job->lo + TR_G < job->n ? job->lo + TR_G : job->n;
  return 1;
}
"""

#: The steps each build ran, summed over the threads (inserted as ``{counts}``): 0 the hold, 1
#: the shortcut() build, 2 the whole step; per call of cl_step in the scalar driver, per group of
#: lanes in the lanes' (:attr:`CompiledLoop.step_counts` reads and resets them).
_COUNTS = r"""static long tr_counts[3];

static void tr_count_add(const long* c) {
  for (int i = 0; i < 3; ++i) __atomic_fetch_add(&tr_counts[i], c[i], __ATOMIC_RELAXED);
}

void tr_step_counts(long* out) {
  for (int i = 0; i < 3; ++i) out[i] = __atomic_exchange_n(&tr_counts[i], 0, __ATOMIC_RELAXED);
}
"""

_DRIVER = r"""
/* twinrotor batch driver: runs cl_step over the samples of each scenario. */
#include <pthread.h>
#include <stdlib.h>
#include <string.h>
#include "twinrotor_loop.h"

#define TR_NZ {nz}
#define TR_NP {np_}
#define TR_I_NSTEPS {i_nsteps}
#define TR_G 1
#define TR_HOLD {hold}  /* 1: cl_hold between the samples where cl_flag is 1 (a multirate scheme) */
#define TR_SHORTCUT {shortcut}  /* 1: cl_shortcut_step first at the samples, cl_step where its shortcut is 0 */

{take}
{counts}
static casadi_int tr_max(casadi_int a, casadi_int b) {{ return a > b ? a : b; }}

static void* tr_worker(void* vjob) {{
  tr_job* job = (tr_job*) vjob;
  casadi_int na, nr, ni, nw, na2, nr2, ni2, nw2;
  cl_step_work(&na, &nr, &ni, &nw);
  cl_init_work(&na2, &nr2, &ni2, &nw2);
  na = tr_max(tr_max(na, na2), 3); nr = tr_max(tr_max(nr, nr2), 1);
  ni = tr_max(ni, ni2); nw = tr_max(nw, nw2);
#if TR_HOLD
  cl_hold_work(&na2, &nr2, &ni2, &nw2);
  na = tr_max(na, na2); nr = tr_max(nr, nr2); ni = tr_max(ni, ni2); nw = tr_max(nw, nw2);
  cl_flag_work(&na2, &nr2, &ni2, &nw2);
  na = tr_max(na, na2); nr = tr_max(nr, nr2); ni = tr_max(ni, ni2); nw = tr_max(nw, nw2);
  double flag;
#endif
#if TR_SHORTCUT
  cl_shortcut_step_work(&na2, &nr2, &ni2, &nw2);
  na = tr_max(na, na2); nr = tr_max(nr, nr2); ni = tr_max(ni, ni2); nw = tr_max(nw, nw2);
  double exact;
#endif
  long cnt[3] = {{0, 0, 0}};
  const double** arg = malloc(sizeof(double*) * na);
  double** res = malloc(sizeof(double*) * nr);
  casadi_int* iw = malloc(sizeof(casadi_int) * (ni + 1));
  double* w = malloc(sizeof(double) * (nw + 1));
  double za[TR_NZ], zb[TR_NZ];
  const double wext[2] = {{0.0, 0.0}};
  if (!arg || !res || !iw || !w) {{ job->status = 1; goto done; }}
  int mem_i = cl_init_checkout(), mem_s = cl_step_checkout();
#if TR_HOLD
  int mem_h = cl_hold_checkout(), mem_f = cl_flag_checkout();
#endif
#if TR_SHORTCUT
  int mem_x = cl_shortcut_step_checkout();
#endif
  while (tr_take(job)) {{
    long s = job->lo;
    const double* P = job->P + s * TR_NP;
    double *cur = za, *nxt = zb, *tmp;
    arg[0] = P; res[0] = cur;
    if (cl_init(arg, res, iw, w, mem_i)) {{ job->status = 2; break; }}
    long n = (long) P[TR_I_NSTEPS];
    arg[1] = wext; arg[2] = P;
    for (long k = 0; k < n; ++k) {{
#if TR_HOLD
      arg[0] = cur; arg[1] = P; res[0] = &flag;
      if (cl_flag(arg, res, iw, w, mem_f)) {{ job->status = 3; break; }}
      arg[1] = wext; arg[2] = P; res[0] = nxt;
#if TR_SHORTCUT
      int v = 0;
      if (flag == 0.) {{
        if (cl_hold(arg, res, iw, w, mem_h)) {{ job->status = 3; break; }}
      }} else {{
        res[1] = &exact;
        if (cl_shortcut_step(arg, res, iw, w, mem_x)) {{ job->status = 3; break; }}
        v = exact != 0. ? 1 : 2;
        if (v == 2 && cl_step(arg, res, iw, w, mem_s)) {{ job->status = 3; break; }}
      }}
      ++cnt[v];
#else
      if ((flag != 0. ? cl_step(arg, res, iw, w, mem_s) : cl_hold(arg, res, iw, w, mem_h))) {{
        job->status = 3; break; }}
      ++cnt[flag != 0. ? 2 : 0];
#endif
#else
      arg[0] = cur; res[0] = nxt;
      if (cl_step(arg, res, iw, w, mem_s)) {{ job->status = 3; break; }}
      ++cnt[2];
#endif
      tmp = cur; cur = nxt; nxt = tmp;
    }}
    memcpy(job->Z + s * TR_NZ, cur, sizeof(double) * TR_NZ);
    if (job->status) break;
  }}
  cl_init_release(mem_i); cl_step_release(mem_s);
#if TR_HOLD
  cl_hold_release(mem_h); cl_flag_release(mem_f);
#endif
#if TR_SHORTCUT
  cl_shortcut_step_release(mem_x);
#endif
  tr_count_add(cnt);
done:
  free(arg); free(res); free(iw); free(w);
  return NULL;
}}

"""

_RUN = r"""
/* Run n_scen scenarios (rows of P, n_scen x TR_NP, C order) on n_threads threads; final states
   into Z (n_scen x TR_NZ). Returns 0 on success. */
int tr_run(const double* P, long n_scen, double* Z, int n_threads) {{
  long nb = (n_scen + TR_G - 1) / TR_G;  /* scenarios go to threads in whole batches of TR_G */
  long next = 0;
  if (n_threads < 1) n_threads = 1;
  if (n_threads > nb) n_threads = (int) (nb > 0 ? nb : 1);
  tr_job* jobs = calloc(n_threads, sizeof(tr_job));
  pthread_t* th = calloc(n_threads, sizeof(pthread_t));
  if (!jobs || !th) {{ free(jobs); free(th); return 1; }}
  for (int i = 0; i < n_threads; ++i) {{
    jobs[i].P = P; jobs[i].Z = Z; jobs[i].n = n_scen; jobs[i].next = &next; jobs[i].status = 0;
  }}
  int* started = calloc(n_threads, sizeof(int));
  if (!started) {{ free(jobs); free(th); return 1; }}
  for (int i = 1; i < n_threads; ++i)
    started[i] = pthread_create(&th[i], NULL, tr_worker, &jobs[i]) == 0;
  tr_worker(&jobs[0]);
  for (int i = 1; i < n_threads; ++i) if (!started[i]) tr_worker(&jobs[i]);  /* no thread: inline */
  int status = jobs[0].status;
  for (int i = 1; i < n_threads; ++i) {{
    if (started[i]) pthread_join(th[i], NULL);
    status |= jobs[i].status;
  }}
  free(started);
  free(jobs); free(th);
  return status;
}}

int tr_nz(void) {{ return TR_NZ; }}
int tr_np(void) {{ return TR_NP; }}
"""


_LANE_DRIVER = r"""
/* twinrotor batch driver, lanes: TR_L scenarios side by side through tr_step_lanes. */
#define _POSIX_C_SOURCE 200112L  /* posix_memalign */
#include <pthread.h>
#include <stdlib.h>
#include <string.h>
#include <math.h>
#include "twinrotor_loop.h"

#define TR_NZ {nz}
#define TR_NP {np_}
#define TR_I_NSTEPS {i_nsteps}
#define TR_L {lanes}
#define TR_G TR_L
#define TR_HOLD {hold}  /* 1: tr_hold_lanes at the samples where the flag is 0 in every lane (each
                         step writes the next sample's flags; tr_flag_lanes those of the first) */
#define TR_SHORTCUT {shortcut}  /* 1: tr_shortcut_step_lanes first at the samples, tr_step_lanes where its
                             shortcut is 0 in any lane */
/* the states tr_hold_lanes holds (and does not write): after any other step they are copied to
   the buffer the next step writes, so that both buffers hold them */
#define TR_NPASS {n_pass}
static const int tr_pass[TR_NPASS + 1] = {{{passthrough}}};

{tables}
{step}
{take}
{counts}
static casadi_int tr_max(casadi_int a, casadi_int b) {{ return a > b ? a : b; }}

static void* tr_worker(void* vjob) {{
  tr_job* job = (tr_job*) vjob;
  casadi_int na, nr, ni, nw;
  cl_init_work(&na, &nr, &ni, &nw);
  na = tr_max(na, 1); nr = tr_max(nr, 1);
  const double** arg = malloc(sizeof(double*) * na);
  double** res = malloc(sizeof(double*) * nr);
  casadi_int* iw = malloc(sizeof(casadi_int) * (ni + 1));
  double* w = malloc(sizeof(double) * (nw + 1));
  /* every [entry][lane] row on its own 64-byte line (malloc aligns to 16: a row of 8 doubles then
     straddles two lines, and how often depended on where the heap put the buffer) */
  double* buf = NULL;
  if (posix_memalign((void**) &buf, 64,
                     sizeof(double) * (TR_NP * TR_L + 3 * TR_NZ * TR_L + 2 * TR_L + TR_NZ)))
    buf = NULL;
  if (!arg || !res || !iw || !w || !buf) {{ job->status = 1; goto done; }}
  double *Pl = buf, *za = Pl + TR_NP * TR_L, *zb = za + TR_NZ * TR_L, *wx = zb + TR_NZ * TR_L;
  double *z0 = wx + 2 * TR_L;
  memset(wx, 0, sizeof(double) * 2 * TR_L);
  long cnt[3] = {{0, 0, 0}};
  int mem_i = cl_init_checkout();
  while (tr_take(job)) {{
    long s0 = job->lo, n_l[TR_L], nmax = 0;
    for (int l = 0; l < TR_L; ++l) {{
      long s = s0 + l < job->hi ? s0 + l : job->hi - 1;  /* a short batch repeats its last row */
      const double* P = job->P + s * TR_NP;
      for (int i = 0; i < TR_NP; ++i) Pl[i * TR_L + l] = P[i];
      arg[0] = P; res[0] = z0;
      if (cl_init(arg, res, iw, w, mem_i)) {{ job->status = 2; goto release; }}
      for (int i = 0; i < TR_NZ; ++i) za[i * TR_L + l] = z0[i];
      n_l[l] = (long) P[TR_I_NSTEPS];
      if (n_l[l] > nmax) nmax = n_l[l];
      if (n_l[l] <= 0 && s0 + l < job->hi)
        memcpy(job->Z + (s0 + l) * TR_NZ, z0, sizeof(double) * TR_NZ);
    }}
    double *cur = za, *nxt = zb, *tmp;
    memcpy(zb, za, sizeof(double) * TR_NZ * TR_L);
#if TR_HOLD
    /* the flags of the first sample; each step then writes those of the next */
    double fl[TR_L] __attribute__((aligned(64))), sc[TR_L] __attribute__((aligned(64)));
    tr_flag_lanes(cur, Pl, fl);
#endif
    for (long k = 0; k < nmax; ++k) {{
#if TR_HOLD
      double any = 0.;
      int v = 2;
      for (int l = 0; l < TR_L; ++l) any += fl[l] != 0.;
      if (any == 0.) v = 0;
#if TR_SHORTCUT
      else {{
        double all = 0.;
        tr_shortcut_step_lanes(cur, wx, Pl, nxt, sc, fl);
        for (int l = 0; l < TR_L; ++l) all += sc[l] != 0.;
        if (all == TR_L) v = 1;
      }}
#endif
      if (v == 0) tr_hold_lanes(cur, wx, Pl, nxt, fl);
      else {{
        if (v == 2) tr_step_lanes(cur, wx, Pl, nxt, fl);
        for (int j = 0; j < TR_NPASS; ++j)
          memcpy(cur + tr_pass[j] * TR_L, nxt + tr_pass[j] * TR_L, sizeof(double) * TR_L);
      }}
      ++cnt[v];
#else
      tr_step_lanes(cur, wx, Pl, nxt);
      ++cnt[2];
#endif
      tmp = cur; cur = nxt; nxt = tmp;
      for (int l = 0; l < TR_L; ++l)  /* a lane whose run ends here: its final state out */
        if (n_l[l] == k + 1 && s0 + l < job->hi)
          for (int i = 0; i < TR_NZ; ++i) job->Z[(s0 + l) * TR_NZ + i] = cur[i * TR_L + l];
    }}
  }}
release:
  cl_init_release(mem_i);
  tr_count_add(cnt);
done:
  free(arg); free(res); free(iw); free(w); free(buf);
  return NULL;
}}
"""

def default_threads() -> int:
    """All cores available to this process."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def loop_sources(loop: ClosedLoop, lanes: int | None = None,
                 vector_trig: bool = False) -> dict[str, str]:
    """``{filename: text}`` of the generated C, its header and the driver, for one closed loop.

    ``lanes``: the step written for that many scenarios side by side (:mod:`twinrotor.codegen.lanes`,
    with libmvec's sin and cos if ``vector_trig``); None, or a step the lane writer cannot write:
    CasADi's C, one scenario per call. The driver file says which (``TR_L`` is defined for lanes).
    """
    fmt = {"nz": len(loop.z), "np_": len(loop.P), "i_nsteps": loop.P.index("sim.n_steps"),
           "take": _TAKE, "counts": _COUNTS}
    # a multirate scheme: the step of its own samples, and the hold between them; and the step
    # of the samples where the scheme's shortcut() conditions hold
    hold = loop.multirate(log=False)
    exact = loop.shortcut_path(log=False) if hold else None
    step = (lane_step_source(loop.step_without_log, "tr_step_lanes", lanes, vector_trig)
            if lanes else None)
    if step is None:
        files = generate_c([loop.init, loop.step_without_log, *(hold or ()),
                            *([exact] if exact else [])], "twinrotor_loop")
        files["tr_driver.c"] = (_DRIVER + _RUN).format(**fmt, hold=int(hold is not None),
                                                       shortcut=int(exact is not None))
        return files
    passing = ()
    if hold is not None:
        # every step of a multirate scheme's lanes also writes the flags of the next sample
        # (computed among its operations, not alone after it)
        passing = passthrough_rows(hold[0])
        flag = hold[1]
        parts = (lane_step_source(_with_next_flag(hold[0], flag), "tr_hold_lanes", lanes,
                                  vector_trig, passing),
                 lane_step_source(flag, "tr_flag_lanes", lanes, vector_trig),
                 lane_step_source(_with_next_flag(loop.step_without_log, flag), "tr_step_lanes",
                                  lanes, vector_trig))
        hold = None if None in parts else parts[:2]
        if hold is not None:
            step = parts[2]
        passing = passing if hold is not None else ()
        if exact is not None:
            exact = None if hold is None else lane_step_source(
                _with_next_flag(exact, flag), "tr_shortcut_step_lanes", lanes, vector_trig)
    files = generate_c([loop.init], "twinrotor_loop")
    files["tr_driver.c"] = (_LANE_DRIVER + _RUN).format(
        **fmt, lanes=lanes, step=step + "".join(hold or ()) + (exact or ""),
        hold=int(hold is not None), shortcut=int(exact is not None), n_pass=len(passing),
        passthrough=", ".join(map(str, passing)) or "0",
        tables=(VECTOR_TRIG if vector_trig else "") + table_definitions(loop.step_without_log))
    return files


def _with_next_flag(f: ca.Function, flag: ca.Function) -> ca.Function:
    """``f(z, w_ext, P) -> (z_next, ...)`` with one more output: ``flag(z_next, P)``, the flag of
    the next sample."""
    ins = [ca.SX.sym(f.name_in(j), f.sparsity_in(j)) for j in range(f.n_in())]
    outs = f(*ins)
    outs = list(outs) if isinstance(outs, (list, tuple)) else [outs]
    return ca.Function(f.name(), ins, outs + [flag(outs[0], ins[2])])


class CompiledLoop:
    """The compiled closed loop of one scheme: :meth:`run` maps parameter rows to final states."""

    backend = "c"

    def __init__(self, loop: ClosedLoop, lib_path):
        self.loop, self.path = loop, lib_path
        self._lib = ctypes.CDLL(str(lib_path))
        fn = self._lib.tr_run
        fn.restype = ctypes.c_int
        fn.argtypes = [ctypes.c_void_p, ctypes.c_long, ctypes.c_void_p, ctypes.c_int]
        if self._lib.tr_nz() != len(loop.z) or self._lib.tr_np() != len(loop.P):
            raise RuntimeError(f"{library_origin(lib_path)} was built for another loop layout")

    def run(self, P: np.ndarray, n_threads: int | None = None) -> np.ndarray:
        """Final loop states (n, len(z)) for parameter rows P (n, len(P)); all cores by default."""
        P = np.ascontiguousarray(np.atleast_2d(P), dtype=np.float64)
        if P.shape[1] != len(self.loop.P):
            raise ValueError(f"P must have {len(self.loop.P)} columns, got {P.shape[1]}")
        Z = np.empty((P.shape[0], len(self.loop.z)))
        if P.shape[0]:
            status = self._lib.tr_run(P.ctypes.data, P.shape[0], Z.ctypes.data,
                                      int(n_threads or default_threads()))
            if status:
                raise RuntimeError(f"the compiled loop failed (status {status})")
        return Z

    def step_counts(self) -> dict:
        """The steps each build ran since the last call (and resets them): ``hold`` (between a
        multirate scheme's samples), ``shortcut`` (the build of its
        :meth:`~twinrotor.controllers.base.StepContext.shortcut` conditions) and ``whole``; counted
        per group of lanes (one scenario each in the scalar driver)."""
        out = (ctypes.c_long * 3)()
        self._lib.tr_step_counts(out)
        return dict(zip(("hold", "shortcut", "whole"), (int(v) for v in out)))


class VMLoop:
    """The same interface as :class:`CompiledLoop`, computed in the CasADi virtual machine."""

    backend = "vm"

    def __init__(self, loop: ClosedLoop):
        self.loop = loop

    def run(self, P: np.ndarray, n_threads: int | None = None) -> np.ndarray:
        """Final loop states (n, len(z)) for parameter rows P."""
        P = np.atleast_2d(np.asarray(P, dtype=np.float64))
        return np.array([self.loop.run(row)[0] for row in P]).reshape(-1, len(self.loop.z))


_lock = threading.Lock()


#: The backends: ``c`` the step over scenarios in SIMD lanes (:mod:`twinrotor.codegen.lanes`)
#: with libmvec's vector sin and cos (to about 1e-13 of the VM over a 30 s run; ``c-exact`` where
#: there is no libmvec, and for a loop that reads quantised encoders, ``sensor.model = encoder``,
#: which amplifies those last bits into its figures); ``c-exact`` the same lanes with the C
#: library's scalar sin and cos (the
#: VM's bits, about half the speed); ``c-scalar`` CasADi's C, one scenario per call (the VM's
#: bits); ``vm`` the CasADi virtual machine.
BACKENDS = ("c", "c-exact", "c-scalar", "vm")
#: Flags added for the lane step (see :mod:`twinrotor.codegen.lanes`): no value changes.
LANE_FLAGS = ("-fno-trapping-math", "-fno-math-errno", "-fopenmp-simd")
#: Flags and library for libmvec's sin, cos, exp and log (:data:`twinrotor.codegen.lanes.VECTOR_TRIG`).
VECTOR_TRIG_FLAGS = ("-fno-builtin-sin", "-fno-builtin-cos", "-fno-builtin-exp", "-fno-builtin-log")
VECTOR_TRIG_LIBS = ("-lmvec",)
#: GCC's flag for the lane step of a large scheme (an MPC's solve): GCC leaves a loop with more
#: than 1000 memory references (its ``loop-max-datarefs-for-datadeps``) scalar; no value changes.
GCC_LANE_FLAGS = ("--param=loop-max-datarefs-for-datadeps=4000",)
#: GCC's instruction scheduling before register allocation, with the registers' pressure in view
#: (``-fschedule-insns``, off by default on x86-64, and ``-fsched-pressure``) for a lane step of
#: at most :data:`SCHED_MAX_INSTRUCTIONS` instructions: the same operations in another order, so
#: no value changes. On the 2-core AVX-512 EPYC (benchmarks page) it ran ADRC's and PID+DOB's
#: loops about 7 % faster, ST-PID-AFC's 3 %, PID-AFC's within 2 % either way; on an MPC's step
#: (its solve, about 25,000 instructions) it tripled the build (16 s to 50 s), which a larger
#: step is spared.
GCC_SCHED_FLAGS = ("-fschedule-insns", "-fsched-pressure")
SCHED_MAX_INSTRUCTIONS = 10_000


def _lane_flags(loop: ClosedLoop) -> tuple:
    """:data:`LANE_FLAGS`, and unless the compiler is clang :data:`GCC_LANE_FLAGS` and, if
    ``loop``'s step is small enough, :data:`GCC_SCHED_FLAGS`."""
    cc = compiler()
    if cc is None or "clang" in cc[1].lower():
        return LANE_FLAGS
    small = loop.step_without_log.n_instructions() <= SCHED_MAX_INSTRUCTIONS
    return LANE_FLAGS + GCC_LANE_FLAGS + (GCC_SCHED_FLAGS if small else ())


@functools.lru_cache(maxsize=None)
def _cached(loop, backend):
    if backend == "vm":
        return VMLoop(loop)
    isa, lanes = isa_flags()
    # a loop that reads quantised encoders turns the vector functions' last bits into visible
    # figures (a count one way or the other): its sweeps compute the VM's bits, so that every
    # cell of a rig study is what simulate gives
    if backend == "c" and (not vector_trig_available() or loop.encoder):
        backend = "c-exact"
    vector = backend == "c"
    check_loop(loop)  # from the build options, before anything is built
    check_function(loop.step_without_log, f"the generated loop of {loop.scheme.name}",
                   loop.scheme, dict(loop.build))
    files = loop_sources(loop, None if backend == "c-scalar" else lanes, vector)
    main = files.pop("twinrotor_loop.c")
    laned = "#define TR_L " in files["tr_driver.c"]
    backend = backend if laned else "c-scalar"
    flags = (_lane_flags(loop) + isa + (VECTOR_TRIG_FLAGS if vector else ())) if laned else ()
    tag = {"c": "", "c-exact": "_exact", "c-scalar": "_scalar"}[backend]
    lib = build_shared(main, "twinrotor_loop_" + c_identifier(loop.scheme.name) + tag,
                       extra_sources=files, extra_flags=flags,
                       libs=VECTOR_TRIG_LIBS if vector and laned else ())
    if lib is None:
        return VMLoop(loop)
    try:
        runner = CompiledLoop(loop, lib)
    except (OSError, RuntimeError, AttributeError) as exc:
        warnings.warn(f"the compiled loop {library_origin(lib)} cannot be loaded ({exc}): falling back to the "
                      "CasADi virtual machine (same results, slower)", BuildFailedWarning,
                      stacklevel=3)
        return VMLoop(loop)
    runner.backend = backend
    runner.lanes = lanes if laned else 1
    return runner


def compiled_loop(loop: ClosedLoop, backend: str = "c"):
    """The runner of a closed loop (:func:`twinrotor.closed_loop.closed_loop`): compiled C
    (built or loaded from the cache), or the CasADi VM for ``backend="vm"`` or when no C compiler
    exists (with a warning)."""
    if not isinstance(loop, ClosedLoop):
        raise TypeError(f"compiled_loop takes a ClosedLoop (twinrotor.closed_loop.closed_loop), "
                        f"got {type(loop).__name__}")
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; valid: {', '.join(BACKENDS)}")
    if loop.n_ext > 2:
        from twinrotor.errors import TwinrotorInputError

        raise TwinrotorInputError("ref.kind = file (the user's samples) runs in twinrotor "
                                  "simulate; a sweep, compare, tune or rig study needs a "
                                  "generator (steps, square, sine, chirp, trapezoid, min-jerk)")
    with _lock:
        return _cached(loop, backend)
