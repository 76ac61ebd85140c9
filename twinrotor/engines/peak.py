"""How far the compiled loop is from what this machine can do: the loop's operations per step,
counted from the code it runs, and the machine's peak for the instruction set the lanes use.

:func:`operation_counts` counts the operations of a closed loop's step as the lanes write it
(:func:`twinrotor.codegen.lanes.operation_counts`: every arithmetic, comparison and select of the
SX instruction list one operation, sin and cos one each, a table lookup the operations its cell,
weights and sums are written with; moves, inputs and constants none), for a multirate scheme
averaged over its samples and the holds between them.

:func:`machine_peak` measures, in a short C program built with the lanes' flags, the peak of one
core: the **clock** from a chain of dependent integer additions (one cycle each), the **FP pipes**
from independent chains of vector additions, multiplications and both mixed (vector instructions
per cycle, the best of the three: the loop's code has no fused multiply-add, ``-ffp-contract=off``)
and, for the vendor's figure, of fused multiply-adds (two operations each). Each kernel runs for a
few milliseconds many times and the fastest run counts (other work only ever slows one down).
The peak is then cores x lanes x FP pipes x clock operations per second, each factor stated:
the cores available to this process, the lanes of the instruction set, the measured pipes and
clock. Achieved operations per second are operations per step times steps per second, so that
``achieved / peak`` says how much of the machine the loop uses.
"""

from __future__ import annotations

import ctypes
import functools
import time

import numpy as np

__all__ = ["operation_counts", "machine_peak", "PEAK_C"]

#: The kernels of :func:`machine_peak`: ``tr_peak(kind, n)`` runs kernel ``kind`` n times (0:
#: 50 dependent integer additions; 1, 2, 3: ``tr_peak_chains()`` independent vector additions,
#: multiplications, half of each; 4: as many fused multiply-adds) and returns a value that
#: depends on every result. The chains are 16 with AVX-512's 32 vector registers and 12 with the
#: 16 of AVX2 and SSE2 (16 chains and their two operands would not fit: the spills measured a
#: third of the pipes), each enough to cover a pipe's latency on every pipe.
PEAK_C = r"""
#include <stddef.h>
#ifndef TR_L
#define TR_L 1
#endif
#if TR_L == 1  /* a plain double: GCC keeps a vector of one double in memory */
typedef double v_t;
#define EL(v, l) (v)
#else
typedef double v_t __attribute__((vector_size(8 * TR_L)));
#define EL(v, l) (v)[l]
#endif

#if defined(__AVX512F__)
#define TR_CHAINS 16
#define R16(X) X(0) X(1) X(2) X(3) X(4) X(5) X(6) X(7) X(8) X(9) X(10) X(11) X(12) X(13) X(14) X(15)
#else
#define TR_CHAINS 12
#define R16(X) X(0) X(1) X(2) X(3) X(4) X(5) X(6) X(7) X(8) X(9) X(10) X(11)
#endif
#define DECL(i) v_t a##i = b * (1.0 + 1e-3 * i);
#define ADD(i) a##i = a##i + c;
#define MUL(i) a##i = a##i * b;
#define MIX(i) a##i = (i & 1) ? a##i * b : a##i + c;
#define FMA(i) a##i = a##i * b + c;  /* contracted: -ffp-contract=fast, -mfma */
#define SUM(i) s += a##i;

double tr_peak(int kind, long n) {
  v_t b, c, s;
  for (int l = 0; l < TR_L; ++l) { EL(b, l) = 1.0 + 1e-12 * (l + 1); EL(c, l) = 1e-12; EL(s, l) = 0.0; }
  if (kind == 0) {
    long x = 0;
    for (long i = 0; i < n; ++i) {
#if defined(__x86_64__)
      __asm__ volatile(
        "add $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\t"
        "add $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\t"
        "add $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\t"
        "add $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\t"
        "add $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\t"
        "add $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\t"
        "add $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\t"
        "add $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\t"
        "add $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\t"
        "add $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\tadd $1, %0\n\t"
        : "+r"(x));
#else
      x = -1;
#endif
    }
    return (double) x;
  }
  R16(DECL)
  /* one loop per kernel: a test of kind inside the loop costs instructions beside the chains */
#define LOOP(OP) for (long i = 0; i < n; ++i) { R16(OP) __asm__ volatile("" : : : "memory"); }
  if (kind == 1) { LOOP(ADD) }
  else if (kind == 2) { LOOP(MUL) }
  else if (kind == 3) { LOOP(MIX) }
  else { LOOP(FMA) }
  R16(SUM)
  double t = 0.0;
  for (int l = 0; l < TR_L; ++l) t += EL(s, l);
  return t;
}

int tr_peak_chains(void) { return TR_CHAINS; }

int tr_peak_fma(void) {
#if defined(__FMA__)
  return 1;
#else
  return 0;
#endif
}
"""


def operation_counts(loop, config=None, runs=None) -> dict:
    """The operations of one step of ``loop`` (a :class:`~twinrotor.closed_loop.ClosedLoop`) as
    the lanes run it (module docstring): ``arithmetic``, ``compare_select``, ``trig`` (sin and
    cos calls), ``table`` (the lookups' operations), ``lookups`` and ``total``; for a multirate
    scheme also ``step`` and ``hold`` (each such a dict) and ``sample_fraction`` (the share of
    samples that run the step, under ``config``'s parameters), the totals their average (the
    sample flag's operations, at every sample, included). With a shortcut build
    (:meth:`~twinrotor.closed_loop.ClosedLoop.shortcut_path`) every sample of the scheme's runs
    it, and the whole step follows where its condition fails: ``runs`` (the compiled loop's
    :meth:`~twinrotor.codegen.loop.CompiledLoop.step_counts`) gives the share of those,
    ``shortcut_fraction``; without it every sample counts as one that needs the whole step."""
    from twinrotor.codegen.lanes import operation_counts as count

    step = count(loop.step_without_log)
    hold = loop.multirate(log=False)
    if hold is None:
        return step
    hold_counts, flag = count(hold[0]), count(hold[1])
    frac = _sample_fraction(loop, hold[1], config)
    out = {"step": step, "hold": hold_counts, "flag": flag, "sample_fraction": frac}
    short = loop.shortcut_path(log=False)
    # at a sample: the shortcut build (none without one), then the whole step where it failed
    ok, short_counts = 0.0, dict.fromkeys(step, 0)
    if short is not None:
        short_counts = count(short)
        n_s, n_w = (runs or {}).get("shortcut", 0), (runs or {}).get("whole", 0)
        ok = n_s / (n_s + n_w) if n_s + n_w else 0.0
        out |= {"shortcut": short_counts, "shortcut_fraction": ok}
    mean = {k: (short_counts[k] + (1.0 - ok) * step[k]) * frac + hold_counts[k] * (1.0 - frac)
            + flag[k] for k in step}
    return {**mean, **out}


def _sample_fraction(loop, flag, config):
    """The share of a run's samples (up to 10,000) at which ``flag`` (``cl_flag``) is 1."""
    from twinrotor.params import Config

    cfg = config or Config()
    P = loop.vector(cfg)
    n = min(cfg.n_steps, 10_000)
    z = np.zeros((len(loop.z), n))
    z[loop.z.index("loop.k")] = np.arange(n)
    flags = np.asarray(flag.map(n)(z, np.tile(P[:, None], (1, n))))
    return float(np.mean(flags != 0))


@functools.cache
def _library():
    from twinrotor.codegen.build import build_shared
    from twinrotor.codegen.lanes import isa_flags
    from twinrotor.codegen.loop import LANE_FLAGS

    flags, lanes = isa_flags()
    fma = ("-mfma",) if "-mavx2" in flags and _has_fma() else ()
    # -ffp-contract=fast after the pinned -ffp-contract=off: only the FMA kernel has a*b+c
    lib = build_shared(f"#define TR_L {lanes}\n" + PEAK_C, "twinrotor_peak",
                       extra_flags=LANE_FLAGS + flags + fma + ("-ffp-contract=fast",))
    if lib is None:
        return None
    dll = ctypes.CDLL(str(lib))
    dll.tr_peak.restype = ctypes.c_double
    dll.tr_peak.argtypes = [ctypes.c_int, ctypes.c_long]
    return dll


def _has_fma() -> bool:
    try:
        with open("/proc/cpuinfo") as fh:
            return any(ln.startswith("flags") and " fma " in ln + " " for ln in fh)
    except OSError:
        return False


def _fastest(dll, kind, n, repeat):
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        dll.tr_peak(kind, n)
        best = min(best, time.perf_counter() - t0)
    return best


@functools.cache
def machine_peak(repeat: int = 40) -> dict | None:
    """The measured peak of this machine for the lanes' instruction set (module docstring):
    ``cores``, ``lanes``, ``isa``, ``clock_hz`` (measured), ``fp_pipes`` (vector instructions per
    cycle, measured: the best of ``add``, ``mul`` and ``add+mul``, each given in
    ``pipes_by_kind``), ``fma_pipes`` (fused multiply-adds per cycle, or None without FMA),
    ``peak_ops`` = cores x lanes x fp_pipes x clock (operations per second, no FMA, as the loop
    runs) and ``peak_flops_fma`` = cores x lanes x fma_pipes x 2 x clock (the vendor's figure).
    None without a C compiler or off x86-64 (the clock's kernel is x86 assembly)."""
    import platform

    from twinrotor.codegen.lanes import isa_flags, isa_name
    from twinrotor.codegen.loop import default_threads

    if platform.machine() not in ("x86_64", "AMD64"):
        return None
    dll = _library()
    if dll is None:
        return None
    lanes = isa_flags()[1]
    # about 2 ms a run: short enough to run between the scheduler's other work
    n_clock, n_vec = 100_000, 50_000
    t_clock = _fastest(dll, 0, n_clock, repeat)
    clock = 50 * n_clock / t_clock
    chains = dll.tr_peak_chains()
    per_cycle = {}
    for kind, name in ((1, "add"), (2, "mul"), (3, "add+mul")):
        t = _fastest(dll, kind, n_vec, repeat)
        per_cycle[name] = chains * n_vec / t / clock
    pipes = max(per_cycle.values())
    fma = None
    if dll.tr_peak_fma():
        fma = chains * n_vec / _fastest(dll, 4, n_vec, repeat) / clock
    cores = default_threads()
    return {"cores": cores, "lanes": lanes, "isa": isa_name(), "clock_hz": clock,
            "fp_pipes": pipes, "pipes_by_kind": per_cycle, "fma_pipes": fma,
            "peak_ops": cores * lanes * pipes * clock,
            "peak_flops_fma": None if fma is None else cores * lanes * fma * 2 * clock}
