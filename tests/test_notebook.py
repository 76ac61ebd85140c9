"""The notebook tour ``examples/tour.ipynb``: committed without outputs, and it runs.

The notebook is executed with nbclient in ``examples/`` (as Jupyter runs it), every cell within
a timeout; the numbers it prints are then checked against the same calls made here directly.
"""

import math
import re
from pathlib import Path

import pytest

import twinrotor as tr

NOTEBOOK = Path(__file__).resolve().parents[1] / "examples" / "tour.ipynb"
CELL_TIMEOUT = 180  # s per cell: the first run of a loop on an empty cache compiles it


def test_notebook_is_committed_without_outputs():
    """Every code cell of the committed file has no outputs and no execution count."""
    nbformat = pytest.importorskip("nbformat")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert len(code) >= 8
    dirty = [i for i, c in enumerate(code) if c.outputs or c.execution_count is not None]
    assert not dirty, f"code cells {dirty} hold outputs: strip them before committing"


def test_notebook_runs_and_prints_what_direct_calls_give():
    """The notebook runs (one execution, one test: pytest-xdist would run it once per worker for
    tests that share a fixture), then each output is checked by the functions below."""
    executed = _execute()
    _runs_without_errors(executed)
    _simulate_matches_a_direct_run(executed)
    _margins_match_the_analysis(executed)
    _tables_and_export(executed)


def _execute():
    """The notebook executed in ``examples/``, with its text outputs per code cell."""
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbclient.NotebookClient(nb, timeout=CELL_TIMEOUT, kernel_name="python3",
                            resources={"metadata": {"path": str(NOTEBOOK.parent)}}).execute()
    return [_text(c) for c in nb.cells if c.cell_type == "code"], nb


def _text(cell):
    out = []
    for o in cell.outputs:
        if o.output_type == "stream":
            out.append(o.text)
        elif o.output_type in ("execute_result", "display_data"):
            out.append(o.data.get("text/plain", ""))
    return "".join(out)


def _number(texts, pattern):
    for text in texts:
        m = re.search(pattern, text)
        if m:
            return float(m.group(1))
    raise AssertionError(f"no output matches {pattern!r}")


def _runs_without_errors(executed):
    """Every cell ran (nbclient raises on an error) and the plot cell drew a figure."""
    texts, nb = executed
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(c.execution_count is not None for c in code)
    kinds = {o.output_type for c in code for o in c.outputs}
    assert "error" not in kinds
    assert any("image/png" in o.get("data", {}) for c in code for o in c.outputs)


def _simulate_matches_a_direct_run(executed):
    """The metrics the notebook prints (with repr) equal those of the same tr.simulate call made
    here, to a relative 1e-9: the same loop, though this process may hold further registered
    components (other tests' plug-ins) that the kernel's loop lacks."""
    texts, _ = executed
    r = tr.simulate("pid-afc", {"disturbance.kind": "sine", "sim.duration": 10.0})
    for key in ("pitch_settling_time", "yaw_itae"):
        shown = _number(texts, rf"{key} = ([-+0-9.eE]+)")
        assert math.isclose(shown, r.metrics[key], rel_tol=1e-9), (key, shown, r.metrics[key])


def _margins_match_the_analysis(executed):
    """The pitch phase margin the notebook prints is margins_report's, to its 0.1 deg."""
    texts, _ = executed
    report, _ = tr.margins_report("pid-afc", quick=True)
    shown = _number(texts, r"pitch: gain margin [-0-9.]+ dB, phase margin ([-0-9.]+) deg")
    assert abs(shown - report["pitch"]["phase_margin_deg"]) <= 0.05 + 1e-9


def _tables_and_export(executed):
    """The sweep has its 2 x 2 rows, the comparison both schemes, the export its three files."""
    texts, _ = executed
    joined = "\n".join(texts)
    sweep_out = next(t for t in texts if "disturbance.kind" in t and "pitch_itae" in t)
    assert len([ln for ln in sweep_out.splitlines() if re.match(r"^\d+\s", ln)]) == 4
    cmp_out = next(t for t in texts if "dist_error" in t)
    assert "pid-afc" in cmp_out and re.search(r"\bpid\b", cmp_out)
    assert "['README.md', 'twinrotor_ctrl.c', 'twinrotor_ctrl.h']" in joined
    assert "twinrotor_ctrl_step" in joined and "pd-ff-i: pitch_settling_time" in joined
