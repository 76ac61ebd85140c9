"""The ``twinrotor-bench`` directive: the benchmarks page's tables, drawn from the records of
``twinrotor bench --json`` under ``docs/benchmarks/`` (``scripts/bench_record.py`` writes them).

One table per machine and date (a record's machine: CPU, cores, instruction set and lanes), the
newest first, headed by the machine, the date, the load average and the command; one row per
scheme. The figures are the records' own, so the page cannot drift from what was measured.
"""

import json
from pathlib import Path

from docutils import nodes
from docutils.statemachine import StringList
from sphinx.util.docutils import SphinxDirective

__all__ = ["RECORDS", "load_records", "bench_rst", "setup"]

#: Where the records are kept.
RECORDS = Path(__file__).resolve().parents[1] / "benchmarks"

#: The columns of a table: (head, function of one scheme's result).
_COLUMNS = (
    ("scheme", lambda r: f"``{r['controller']}``"),
    ("c-all (steps/s)", lambda r: _m(r["steps_per_second"].get("c-all"))),
    ("c-1 (steps/s, one core)", lambda r: _m(r["steps_per_second"].get("c-1"))),
    ("c-exact-1", lambda r: _m(r["steps_per_second"].get("c-exact-1"))),
    ("vm", lambda r: _m(r["steps_per_second"].get("vm"), 3)),
    ("ratio to the reference's c-all", lambda r: f"{r['vs_reference']['ratio']:.3f}"
     if r.get("vs_reference") else "-"),
    ("sweep / its c-all", lambda r: f"{r['sweep_vs_c_all']:.3f}" if "sweep_vs_c_all" in r
     else "-"),
    ("operations a step", lambda r: f"{r['operations_per_step']['total']:,.0f}"
     if r.get("operations_per_step") else "-"),
    ("share of the peak", lambda r: f"{100 * r['fraction_of_peak']:.1f} %"
     if r.get("fraction_of_peak") is not None else "-"),
    ("step in C (us, median / p99)", lambda r: f"{r['step_time']['median_ns'] / 1e3:.2f} / "
     f"{r['step_time']['p99_ns'] / 1e3:.2f}" if r.get("step_time") else "-"),
)


def _m(v, digits=4):
    """Steps per second in millions (M) or thousands (k)."""
    if v is None:
        return "-"
    return f"{v / 1e6:.{digits}g} M" if v >= 1e6 else f"{v / 1e3:.{digits}g} k"


def load_records(folder=RECORDS) -> list[dict]:
    """Every record of ``folder``, the newest first (by date, then file name)."""
    recs = []
    for path in sorted(Path(folder).glob("*.json")):
        rec = json.loads(path.read_text(encoding="utf-8"))
        rec["_file"] = path.name
        recs.append(rec)
    return sorted(recs, key=lambda r: (r["date"], r["_file"]), reverse=True)


def bench_rst(records) -> list[str]:
    """The reStructuredText lines of one table per record."""
    if not records:
        return ["No record yet: ``python scripts/bench_record.py`` writes one.", ""]
    out = []
    for rec in records:
        m, load = rec["machine"], rec["load_average"]
        res = rec["results"]
        first = res[0]
        title = f"{m['cpu']}, {m['cores']} cores, {m['isa']} ({m['lanes']} lanes): {rec['date']}"
        out += [f".. rubric:: {title}", "",
                f"``{rec['command']}``: {first['scenarios']} scenarios of {first['duration_s']:g} s "
                f"at {first['dt_s'] * 1e3:g} ms under the {first['disturbance']} disturbance, "
                f"{first['threads']} threads, backend ``{first['backend']}``; load average "
                f"(1 min) {load['before'][0]:g} before and {load['after'][0]:g} after."
                + (f" {rec['note']}." if rec.get("note") else "")
                + f" Record: ``docs/benchmarks/{rec['_file']}``.", "",
                ".. list-table::", "   :header-rows: 1", ""]
        out += ["   * - " + "\n     - ".join(h for h, _ in _COLUMNS)]
        for r in res:
            out += ["   * - " + "\n     - ".join(f(r) for _, f in _COLUMNS)]
        out += [""]
        peak = next((r["peak"] for r in res if r.get("peak")), None)
        if peak:
            out += [_peak_text(peak), ""]
        out += [line for r in res if r.get("peers") for line in _peers_rst(r)]
    return out


def _peak_text(pk) -> str:
    """The machine's peak and its factors (``twinrotor.engines.peak.machine_peak``)."""
    kinds = ", ".join(f"{k} {v:.2f}" for k, v in pk["pipes_by_kind"].items())
    fma = ("" if pk.get("fma_pipes") is None else
           f"; with FMA, {pk['fma_pipes']:.2f} a cycle counted twice: "
           f"{pk['peak_flops_fma'] / 1e9:,.0f} G flops/s")
    return (f"The machine's peak: {pk['peak_ops'] / 1e9:,.0f} G operations/s = {pk['cores']} "
            f"cores x {pk['lanes']} lanes ({pk['isa']}) x {pk['fp_pipes']:.2f} FP pipes "
            f"(measured, vector instructions a cycle: {kinds}) x {pk['clock_hz'] / 1e9:.2f} GHz "
            f"(measured by dependent integer additions){fma}. The share of it is a scheme's "
            "operations a step (counted from the code the lanes run: an arithmetic operation, a "
            "comparison, a select, a sin or a cos one each, a table lookup the operations it is "
            "written with; a multirate scheme's step and hold weighted by how often each runs) "
            "times its c-all steps per second.")


def _peers_rst(r) -> list[str]:
    """The loop beside its peers (``twinrotor bench --peers``) as a table."""
    pe, sp = r["peers"], r["steps_per_second"]
    c_all = pe["steps_per_second"]["c-all"]
    # (the way, its steps/s, the c-all measured beside it)
    rows = [("the generated loop, SIMD lanes, all cores (``c-all``)", c_all, c_all),
            ("numba ``prange``, all cores", pe["steps_per_second"]["numba"], c_all),
            ("JAX ``vmap`` + ``lax.scan``", pe["steps_per_second"]["jax"], c_all),
            ("the sweep engine, all cores*", sp.get("sweep"), sp["c-all"]),
            ("the generated loop, one core (``c-1``)*", sp.get("c-1"), sp["c-all"]),
            ("hand-written C, one core*", sp.get("hand-c-1"), sp["c-all"]),
            ("pure Python, one core*", sp.get("python"), sp["c-all"])]
    diff = ", ".join(f"{k} {v:.1e}" for k, v in pe["max_difference"].items())
    out = [f".. rubric:: ``{r['controller']}`` beside its peers", "",
           f"The same closed loop ({r['scenarios']} x {r['duration_s']:g} s, RK4 plant, "
           f"{r['disturbance']} disturbance) in numba and JAX, each alternated with ``c-all`` "
           "(the rows marked * measured earlier in the same run, against the ``c-all`` of "
           f"then); their final states against the compiled loop's: largest difference {diff} "
           f"({'equal' if pe['equal'] else 'not equal'} to {pe['tolerance']:g}).", "",
           ".. list-table::", "   :header-rows: 1", "",
           "   * - way\n     - steps/s\n     - c-all / it"]
    out += [f"   * - {what}\n     - {_m(v)}\n     - {ref / v:.1f}" for what, v, ref in rows if v]
    return out + [""]


class BenchDirective(SphinxDirective):
    """``.. twinrotor-bench::``: the tables of every benchmark record."""

    has_content = False

    def run(self):
        for path in RECORDS.glob("*.json"):
            self.env.note_dependency(str(path))
        node = nodes.section()
        node.document = self.state.document
        self.state.nested_parse(StringList(bench_rst(load_records()), "<twinrotor-bench>"),
                                self.content_offset, node)
        return node.children


def setup(app):
    """Register the directive."""
    app.add_directive("twinrotor-bench", BenchDirective)
    return {"version": "1", "parallel_read_safe": True}
