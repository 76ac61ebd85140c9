"""One run, or one configuration over many seeds, through the compiled loop: the public
``twinrotor.simulate``.

:func:`simulate` runs :func:`twinrotor.closed_loop.simulate`'s loop as compiled C (or in the
virtual machine) and attaches :func:`twinrotor.diagnostics.run_warnings`; the controller is
resolved to its scheme once, here, and passed on as the scheme. :func:`simulate_seeds` gives the
mean and sd of every metric over the seeds of the random disturbance, a chunk of seeds at a time
(through :func:`twinrotor.engines.sweep.run_chunk`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from twinrotor.closed_loop import simulate as _simulate
from twinrotor.controllers.user import resolve_scheme
from twinrotor.diagnostics import run_warnings
from twinrotor.errors import TwinrotorInputError
from twinrotor.limits import Work, check_work
from twinrotor.params import Config
from twinrotor.result import metric_findings_many

__all__ = ["SEED_CHUNK", "simulate", "simulate_seeds", "SeedStatistics"]

#: Seeds per chunk of :func:`simulate_seeds` (its memory is of the order of one chunk).
SEED_CHUNK = 1000


def _compiled(loop):
    from twinrotor.codegen.run import compiled_run

    run = compiled_run(loop)
    return None if run is None else run.run


_BACKENDS = {"c": _compiled, "vm": None}


def simulate(controller, config=None, *, disturbance=None, log: bool = True, check: bool = True,
             progress=None, reference=None, backend: str = "c"):
    """Simulate one closed-loop run through the compiled loop and check it for warnings.

    The loop is :func:`twinrotor.closed_loop.simulate`'s; by default it runs as the loop's compiled
    C (:mod:`twinrotor.codegen.run`: built once, then loaded from the verified cache; the virtual
    machine's bits), and :func:`run_warnings` puts what the run suggests checking into
    ``result.warnings``.

    Parameters
    ----------
    controller : str or Scheme
        A registered scheme's name (``tr.SCHEMES``: ``"pid"``, ``"pid-afc"``, ...), the path of a
        Python file defining ``SCHEME``, or a :class:`~twinrotor.controllers.base.Scheme`.
    config : Config or mapping, optional
        The configuration, or a mapping of overrides of the defaults by dotted key
        (``{"disturbance.kind": "sine", "sim.duration": 10.0}``). Default: the defaults.
    disturbance : array_like, optional
        For ``disturbance.kind == "array"``: the signal, shape (N,) (both axes) or (N, 2) with
        N = ``sim.duration / sim.dt`` samples, in N m before the injection gains.
    log : bool, default True
        Keep every signal (False: only the metrics, faster and smaller).
    check : bool, default True
        Run :func:`run_warnings` (False: ``result.warnings`` is empty).
    progress : callable, optional
        Called with the number of samples done after each block (virtual machine only).
    reference : array_like, optional
        For ``ref.kind_* == "file"``: the references (rad) at the samples, shape (N, 2).
    backend : {"c", "vm"}, default "c"
        ``"c"``: the compiled C (the virtual machine itself where nothing can be compiled);
        ``"vm"``: the CasADi virtual machine, the reference the tests compare with.

    Returns
    -------
    SimulationResult
        Time, states, inputs, outputs and internals as labelled arrays (signal, time), the metrics
        as one flat record (``result.metrics``, SI units) and the warnings.

    Raises
    ------
    TwinrotorInputError
        An unknown scheme, key or backend, a value outside its declared range, a disturbance or
        reference array of the wrong shape, or work over the limit of :mod:`twinrotor.limits`.

    See Also
    --------
    twinrotor.closed_loop.simulate : the same run in the virtual machine, without the warnings.
    twinrotor.run_sweep : many runs, metrics only.

    Examples
    --------
    >>> import twinrotor as tr
    >>> r = tr.simulate("pid-afc", {"disturbance.kind": "sine", "sim.duration": 5.0})
    >>> r.metrics["pitch_settling_time"]  # doctest: +SKIP
    1.93...
    >>> r.outputs.shape                    # (signal, time)
    (2, 5000)
    >>> r.plot("run.png")                  # doctest: +SKIP
    """
    if backend not in _BACKENDS:
        raise TwinrotorInputError(f"backend {backend!r}; valid: {', '.join(_BACKENDS)}")
    scheme = resolve_scheme(controller)  # once: the loop and the warnings take the scheme itself
    config, compiled = Config.of(config), _BACKENDS[backend]

    def runner(loop):
        return compiled(loop) if compiled is not None else None

    result = _simulate(scheme, config, disturbance, log, progress, reference, runner=runner)
    if check:
        result.warnings = run_warnings(scheme, result.config, result.metrics)
    return result


@dataclasses.dataclass
class SeedStatistics:
    """Result of :func:`simulate_seeds`: every metric's mean and sample sd over the seeds (NaN
    values left out, as pandas does; booleans as 0/1, so their mean is the share of seeds)."""

    controller: str
    seeds: int
    mean: dict
    sd: dict  # ddof = 1; 0.0 for a single seed, NaN when fewer than two values are finite
    findings: dict  # metric_findings kind -> number of seeds that show it
    diverged: bool  # any seed diverged


def simulate_seeds(controller, config: Config, seeds: int, chunk_size: int = SEED_CHUNK,
                   workers: int | None = None, backend: str = "c") -> SeedStatistics:
    """The mean and sd of every metric over seeds ``0..seeds-1`` of ``config``'s disturbance,
    through the compiled loop, ``chunk_size`` seeds at a time: memory of the order of one chunk
    whatever ``seeds`` (the work is checked first, :mod:`twinrotor.limits`). Each chunk's
    sums are added about the first chunk's mean (shifted data), so the result does not depend
    on the chunking beyond rounding (one chunk: the bits of pandas' mean and std; a constant
    metric: its value, sd 0)."""
    from twinrotor.metrics import metric_columns
    from twinrotor.engines.sweep import Sweep, run_chunk

    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise TwinrotorInputError(f"--seeds {seeds!r}: must be a whole number >= 1")
    check_work(Work(f"simulate --seeds {seeds}", seeds, config.n_steps, held=min(chunk_size, seeds)),
               hint="fewer --seeds or a shorter sim.duration")
    scheme = resolve_scheme(controller)
    value = getattr(scheme, "source", None) or scheme.name
    sweep = Sweep(axes=(("controller", (value,)), ("disturbance.seed", range(seeds))),
                  base=tuple(config.overrides().items()), chunk_size=min(chunk_size, seeds))
    spec, plant = sweep.to_dict(), config.true_plant()
    cols = list(metric_columns())
    # shifted sums about each column's first-chunk mean K: exact for a constant column, and for
    # one chunk the very sums pandas takes (mean = sum / n, var = sum (x - mean)^2 / (n - 1))
    count, S1, S2 = (np.zeros(len(cols)) for _ in range(3))
    K = np.full(len(cols), np.nan)
    findings, diverged = {}, False
    for c in range(sweep.n_chunks):
        df = run_chunk(spec, c, backend=backend, threads=workers)
        X = np.asfortranarray(np.column_stack([df[k].astype(float).to_numpy() for k in cols]))
        ok = ~np.isnan(X)
        k = ok.sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            first = np.isnan(K) & (k > 0)
            lo, hi = np.where(ok, X, np.inf).min(axis=0), np.where(ok, X, -np.inf).max(axis=0)
            mu = np.where(lo == hi, lo, np.where(ok, X, 0.0).sum(axis=0) / k)  # constant: exact
            K = np.where(first, mu, K)
            d = np.where(ok, X - K, 0.0)
        S1 += np.where(first, 0.0, d.sum(axis=0))  # about its own mean: zero but for rounding
        S2 += (d * d).sum(axis=0)
        count += k
        diverged |= bool(df["diverged"].astype(bool).any())
        for found in metric_findings_many(df, [plant.theta_max] * len(df), sparse=True).values():
            for kind in {kind for kind, _ in found}:
                findings[kind] = findings.get(kind, 0) + 1
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(count > 0, K + S1 / count, np.nan)
        var = np.where(count > 1, (S2 - S1 * S1 / count) / (count - 1), np.nan)
        sd = np.sqrt(np.maximum(var, 0.0)) if seeds > 1 else np.zeros(len(cols))
    return SeedStatistics(scheme.name, seeds, {c: float(v) for c, v in zip(cols, mean)},
                          {c: float(v) for c, v in zip(cols, sd)}, findings, diverged)
