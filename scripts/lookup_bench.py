#!/usr/bin/env python3
"""A fuzzy scheme's compiled step with its table lookups' copies and its divisions written other
ways, checked equal and timed side by side (a benchmark, not a test).

The scheme's compiled loop (the default backend, this machine's lanes) is built as it is and in
variants of its generated C that compute the same values; each variant's final states are
checked equal, bit for bit, to the built loop's, and each is timed against the reference scheme's
loop in paired rounds (the reference, then every variant; one thread by default, so that the
other core's load does not enter a pair). The variants are built in a temporary cache, removed at
the end, never in the user's.

- ``built``: the loop as ``twinrotor bench`` runs it (with 8 lanes, each lookup's cells loaded
  whole and transposed in registers: 8 x 8);
- ``copy-8x4`` (8 lanes): the same copies as two 8 x 4 transposes, half rows inserted from memory;
- ``copy-gather`` (8 lanes): each of a cell's values gathered across the lanes
  (``_mm512_i64gather_pd``) instead;
- ``divisions-twice``: every division ``a/b`` written ``(a/b)*(b/b)`` (the same value wherever
  ``b`` is finite and not zero; the compiler computes ``b/b`` once for each distinct divisor,
  and the script prints how many there are): what the divider adds.

Each line gives the median over the rounds of reference time / variant time, and its quartiles.
A variant whose C is the built loop's, or that could not be compiled, is reported and not timed.

    python scripts/lookup_bench.py [--scheme st-pid-afc] [--reference pid-afc] [--rounds 9]
                                   [--scenarios 800] [--duration 30] [--threads 1]
"""

import argparse
import os
import re
import shutil
import signal
import sys
import tempfile
import time

#: A lookup's copy block with 8 lanes, as twinrotor.codegen.lanes._transpose_block writes it.
_COPY8 = re.compile(r"\n  \{\n    const double\* c_\[8\];.*?\n#endif\n  \}", re.S)


def _gather(text):
    def one(m):
        blk = m.group(0)
        table, row = re.search(r"c_\[l\] = &(\w+)\[\(long\)ti\[(\d+)\]\[l\]\]", blk).groups()
        buf = re.search(r"_mm512_store_pd\((tc\d+)\[", blk).group(1)
        ks = sorted({int(k) for k in re.findall(re.escape(buf) + r"\[(\d+)\]", blk)})
        lines = ["\n  {", f"    __m512i ix_ = _mm512_cvttpd_epi64(_mm512_load_pd(ti[{row}]));"]
        lines += [f"    _mm512_store_pd({buf}[{k}], _mm512_i64gather_pd(ix_, {table} + {k}, 8));"
                  for k in ks]
        return "\n".join(lines) + "\n  }"

    return _COPY8.subn(one, text)


_DIVISION = re.compile(r"^(\s+w\d+_\d+=)\((w\d+_\d+)/(w\d+_\d+)\);$", re.M)
_CELL_DIVISION = re.compile(r"\)/\((hi_\d-lo_\d)\)")


def _divisions_twice(text):
    out, n = _DIVISION.subn(r"\1((\2/\3)*(\3/\3));", text)
    out, k = _CELL_DIVISION.subn(r")/(\1)*((\1)/(\1))", out)
    return out, n + k


def _divisions(text) -> tuple[int, int]:
    """The divisions :func:`_divisions_twice` rewrites in ``text`` and their distinct divisors
    (a cell's ``hi - lo`` counted once per lookup)."""
    values = [m.group(3) for m in _DIVISION.finditer(text)]
    cells = len(_CELL_DIVISION.findall(text))
    return len(values) + cells, len(set(values)) + cells


def _transpose8_by4(lanes_mod):
    """lanes._transpose8 writing every 4 values with its 8 x 4 path."""
    t8 = lanes_mod._transpose8

    def by4(buf, width):
        out = []
        for k in range(0, width, 4):
            for ln in t8(buf, 4):
                ln = ln.replace("+ 0)", f"+ {k})")
                out.append(re.sub(re.escape(buf) + r"\[(\d)\]",
                                  lambda m: f"{buf}[{int(m.group(1)) + k}]", ln))
        return out

    return by4


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scheme", default="st-pid-afc")
    ap.add_argument("--reference", default="pid-afc")
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--scenarios", type=int, default=800)
    ap.add_argument("--duration", type=float, default=30.0, help="seconds of each scenario")
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args(argv)
    for name in ("rounds", "scenarios", "threads"):
        if getattr(a, name) < 1:
            print(f"lookup_bench: --{name} must be at least 1, got {getattr(a, name)}",
                  file=sys.stderr)
            return 2
    if not a.duration > 0:
        print(f"lookup_bench: --duration must be positive seconds, got {a.duration}",
              file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # the temporary cache removed
    tmp = tempfile.mkdtemp(prefix="twinrotor-lookup-bench-")
    before = os.environ.get("TWINROTOR_CACHE")
    os.environ["TWINROTOR_CACHE"] = tmp
    try:
        return _in_cache(a, tmp)
    finally:
        if before is None:
            os.environ.pop("TWINROTOR_CACHE", None)
        else:
            os.environ["TWINROTOR_CACHE"] = before
        shutil.rmtree(tmp, ignore_errors=True)


def _in_cache(a, tmp) -> int:
    """:func:`_run` with the builds in the temporary cache ``tmp`` (refused if the cache checks
    would put them anywhere else), the cache forgotten afterwards."""
    import warnings
    from pathlib import Path

    from twinrotor import cache as cache_mod

    with warnings.catch_warnings():
        warnings.simplefilter("error", cache_mod.CacheWarning)
        try:
            c = cache_mod.cache()
        except cache_mod.CacheWarning as exc:
            print(f"lookup_bench: the temporary cache {tmp} is not usable ({exc}); nothing was "
                  "built", file=sys.stderr)
            return 2
    if Path(c.path) != Path(tmp):
        print(f"lookup_bench: the builds would go to {c.path}, not the temporary {tmp}; "
              "nothing was built", file=sys.stderr)
        return 2
    try:
        return _run(a)
    finally:
        import twinrotor.codegen.loop as loop_mod

        loop_mod._cached.cache_clear()
        cache_mod._resolve.cache_clear()
        os.close(c.fd)


def _run(a) -> int:
    import numpy as np

    import twinrotor.codegen.lanes as lanes_mod
    import twinrotor.codegen.loop as loop_mod
    from twinrotor.closed_loop import closed_loop
    from twinrotor.errors import TwinrotorInputError
    from twinrotor.limits import Work, check_work
    from twinrotor.params import Config

    try:
        base = Config().with_overrides({"disturbance.kind": "random",
                                        "sim.duration": a.duration})
        ref_loop, loop = closed_loop(a.reference, base), closed_loop(a.scheme, base)
        # five loops timed each round, four runs more for the equality check
        check_work(Work(f"lookup_bench --scenarios {a.scenarios} --rounds {a.rounds}",
                        a.scenarios * (5 * a.rounds + 4), base.n_steps, held=2 * a.scenarios,
                        values=a.scenarios * (len(loop.P) + len(ref_loop.P))),
                   hint="fewer --scenarios or --rounds, or a shorter --duration")
        runners = {"reference": loop_mod.compiled_loop(ref_loop),
                   "built": loop_mod.compiled_loop(loop)}
    except (TwinrotorInputError, KeyError, ValueError) as exc:
        print(f"lookup_bench: {exc}", file=sys.stderr)
        return 2
    for name, r in runners.items():
        if not isinstance(r, loop_mod.CompiledLoop):
            print(f"lookup_bench: the {name} loop was not compiled (no C compiler, or its build "
                  "failed): nothing to time", file=sys.stderr)
            return 1

    def rows(cl):
        return np.array([cl.vector(base.with_overrides({"disturbance.seed": i}))
                         for i in range(a.scenarios)])

    P_ref, P = rows(ref_loop), rows(loop)
    lanes = runners["built"].lanes
    sources, transpose8 = loop_mod.loop_sources, lanes_mod._transpose8

    built_c = []

    def variant(name, transform=None, t8=None):
        changed = []

        def edited(*args, **kw):
            lanes_mod._transpose8 = transpose8
            text = sources(*args, **kw)["tr_driver.c"]
            built_c.append(text)
            lanes_mod._transpose8 = t8 or transpose8
            files = sources(*args, **kw)
            if transform is not None:
                files["tr_driver.c"], _ = transform(files["tr_driver.c"])
            changed.append(files["tr_driver.c"] != text)
            return files

        loop_mod.loop_sources = edited
        loop_mod._cached.cache_clear()
        try:
            runner = loop_mod.compiled_loop(loop)
        finally:
            loop_mod.loop_sources, lanes_mod._transpose8 = sources, transpose8
            loop_mod._cached.cache_clear()
        if not any(changed):
            print(f"{name}: not built (the generated C has nothing it rewrites)")
        elif not isinstance(runner, loop_mod.CompiledLoop):
            print(f"{name}: not timed (its C did not compile)")
        else:
            runners[name] = runner

    if lanes == 8:
        variant("copy-8x4", t8=_transpose8_by4(lanes_mod))
        variant("copy-gather", _gather)
    else:
        print(f"copy-8x4, copy-gather: not built (they need 8 lanes, AVX-512; this build has "
              f"{lanes})")
    variant("divisions-twice", _divisions_twice)
    if "divisions-twice" in runners and built_c:
        n, distinct = _divisions(built_c[-1])
        print(f"divisions-twice: {n} divisions rewritten, {distinct} distinct divisors")
    Z = runners["built"].run(P, a.threads).view(np.uint64)
    runners["reference"].run(P_ref[:8], a.threads)  # its first call, untimed
    for name, r in runners.items():
        if name not in ("reference", "built"):
            same = np.array_equal(r.run(P, a.threads).view(np.uint64), Z)
            if not same:
                print(f"lookup_bench: {name} computes other values than the built loop; its "
                      "timing would compare other work", file=sys.stderr)
                return 1
    took = {k: [] for k in runners}
    for _ in range(a.rounds):
        for k, r in runners.items():
            t0 = time.perf_counter()
            r.run(P_ref if k == "reference" else P, a.threads)
            took[k].append(time.perf_counter() - t0)
    ref = np.array(took["reference"])
    print(f"{a.scheme} against {a.reference}: {a.scenarios} scenarios x {a.duration:g} s, "
          f"{a.threads} thread(s), {a.rounds} paired rounds, {lanes} lanes; every variant's "
          "final states equal the built loop's, bit for bit")
    print(f"{'variant':<16} {'reference / variant':>20}  {'quartiles':>13}  {'fastest run':>11}")
    for k in runners:
        r = ref / np.array(took[k])
        q1, q3 = np.percentile(r, [25, 75])
        print(f"{k:<16} {np.median(r):>20.3f}  {q1:>6.3f}-{q3:.3f}  {min(took[k]):>9.3f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
