"""Warnings for runs that finish but are not what they look like.

A run can end with a settling time and exit 0 although its voltages chatter between the limits
every sample, saturate for much of the run, the pitch leaves its mechanical range, the plant
cannot even hover within the voltage limits, or the AFC's estimated inertia lies outside the
range in which its loop is stable. :func:`run_warnings` names each, with the number behind it:

- **chattering**: ``*_voltage_chatter_rms`` above :data:`CHATTER_V` (1 V; the paper's schemes
  stay below 0.6 V under every disturbance at the defaults);
- **saturation**: ``*_saturation_fraction`` above :data:`SATURATION_FRACTION` (5 % of the samples);
- **solver**: ``solver_unconverged_fraction`` above :data:`~twinrotor.result.SOLVER_FRACTION`
  (5 % of a scheme's solves ending above its tolerance, ``mpc.tol``);
- **pitch range**: ``pitch_max_abs_angle`` beyond ``plant.theta_max`` (the stops are not
  modelled: the run is not physical beyond it);
- **hover**: the true plant's trim voltages at ``sim.theta0`` beyond the voltage limits;
- **AFC inertia**: for schemes with AFC, the IN in use over the true effective inertia outside
  the stable interval of the linearised loop (:func:`twinrotor.analysis.inertia_ratio_range`,
  what ``twinrotor margins`` reports).

:func:`simulate` is :func:`twinrotor.closed_loop.simulate` with these warnings attached
(``result.warnings``); it is the public ``twinrotor.simulate`` and what ``twinrotor simulate``
runs.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import math
import threading

import numpy as np

from twinrotor.closed_loop import simulate as _simulate
from twinrotor.controllers.user import resolve_scheme
from twinrotor.errors import TwinrotorInputError
from twinrotor.limits import Work, check_work
from twinrotor.metrics import AXES
from twinrotor.model.plant import hover_voltages
from twinrotor.params import Config
from twinrotor.result import CHATTER_V, SATURATION_FRACTION, metric_findings  # noqa: F401  (here too)

__all__ = ["CHATTER_V", "SATURATION_FRACTION", "SEED_CHUNK", "simulate", "simulate_seeds",
           "SeedStatistics", "run_warnings", "inertia_warnings", "metric_warnings",
           "metric_findings"]

#: Seeds per chunk of :func:`simulate_seeds` (its memory is of the order of one chunk).
SEED_CHUNK = 1000


def _compiled(loop):
    from twinrotor.codegen.run import compiled_run

    run = compiled_run(loop)
    return None if run is None else run.run


_BACKENDS = {"c": _compiled, "vm": None}


def simulate(controller, config=None, disturbance=None, log: bool = True, check: bool = True,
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
    result = _simulate(controller, config, disturbance, log, progress, reference,
                       runner=_BACKENDS[backend])
    if check:
        result.warnings = run_warnings(controller, result.config, result.metrics)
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
    from twinrotor.sweep import Sweep, run_chunk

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
        for rec in df.to_dict("records"):
            for kind in {kind for kind, _ in metric_findings(rec, plant)}:
                findings[kind] = findings.get(kind, 0) + 1
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(count > 0, K + S1 / count, np.nan)
        var = np.where(count > 1, (S2 - S1 * S1 / count) / (count - 1), np.nan)
        sd = np.sqrt(np.maximum(var, 0.0)) if seeds > 1 else np.zeros(len(cols))
    return SeedStatistics(scheme.name, seeds, {c: float(v) for c, v in zip(cols, mean)},
                          {c: float(v) for c, v in zip(cols, sd)}, findings, diverged)


def metric_warnings(metrics: dict, plant) -> list[str]:
    """The warnings that a run's metrics record shows by itself (chatter, saturation, pitch
    range); ``plant`` the true plant."""
    return [msg for _, msg in metric_findings(metrics, plant)]


def run_warnings(controller, config: Config, metrics: dict) -> list[str]:
    """Every warning of :mod:`this module <twinrotor.diagnostics>` for one run."""
    true = config.true_plant()
    out = metric_warnings(metrics, true)
    theta0 = config.value("sim.theta0")
    u = hover_voltages(true, theta0)
    over = np.abs(u) > true.u_max
    if np.any(over):
        out.append("the plant cannot hover: holding the pitch at "
                   f"{math.degrees(theta0):.4g} deg needs u = [{u[0]:.4g}, {u[1]:.4g}] V, beyond "
                   f"the limits [{true.u_p_max:g}, {true.u_y_max:g}] V")
        return out
    out += list(inertia_warnings(controller, config))
    return out


def inertia_warnings(controller, config: Config) -> tuple[str, ...]:
    """The AFC inertia warning of :func:`run_warnings` (empty for a stable loop or a scheme
    without AFC), computed once per scheme and configuration digest
    (:meth:`~twinrotor.params.Config.digest`): kept in this process, and as a record of the
    cache (:func:`twinrotor.cache.read_record`) keyed by the digest, the scheme's code, the
    package's source and the versions of the libraries the linearisation uses, so that a new
    process does not linearise the loop (and import python-control) again."""
    from twinrotor.components import generation

    scheme = resolve_scheme(controller)
    digest = config.digest()
    mem = (scheme, digest, generation())  # a newly registered component: computed again
    with _INERTIA_LOCK:
        hit = _INERTIA.get(mem)
        if hit is not None:
            _INERTIA.move_to_end(mem)
            return hit
    from twinrotor.cache import read_record, write_record

    key = _record_key(scheme, digest)
    stored = read_record("inertia-warnings", key) if key is not None else None
    if isinstance(stored, list) and all(isinstance(w, str) for w in stored):
        hit = tuple(stored)
    elif not _holds_afc_in(scheme, config):
        hit = ()  # no AFC whose IN could destabilise the loop: nothing to linearise
    else:
        hit = _inertia_warnings(scheme, config)
        if key is not None:
            write_record("inertia-warnings", key, list(hit))
    with _INERTIA_LOCK:
        _INERTIA[mem] = hit
        while len(_INERTIA) > 256:
            _INERTIA.popitem(last=False)
    return hit


_INERTIA: collections.OrderedDict = collections.OrderedDict()
_INERTIA_LOCK = threading.Lock()


def _holds_afc_in(scheme, config) -> bool:
    """Whether the scheme's step holds an AFC's IN, the value the inertia analysis varies (the
    test of :func:`twinrotor.analysis.afc_stability.has_afc`, read from the loop's own step
    without importing the analysis and python-control); True when the step cannot be built,
    so that the analysis reports it."""
    from twinrotor.closed_loop import closed_loop

    try:
        return any(n == "afc.IN" for n, _ in closed_loop(scheme, config).controller_analysis()[2])
    except TwinrotorInputError:
        return True


def _record_key(scheme, digest):
    """Everything the inertia warning depends on besides the configuration, for the cache's
    record; None when a component's code cannot be named
    (:func:`twinrotor.components.code_identities`): then it is kept in this process only."""
    from twinrotor.components import (
        DISTURBANCES, METRICS, REFERENCES, code_identities, code_identity,
    )

    parts = code_identities([scheme, *DISTURBANCES, *METRICS, *REFERENCES])
    libs = _library_versions()
    if parts is None or libs is None:
        return None
    return {"config": digest, "scheme": scheme.name, "components": parts, "code": code_identity(),
            "libraries": libs}


@functools.lru_cache(maxsize=None)
def _library_versions():
    from importlib.metadata import PackageNotFoundError, version

    try:
        return {n: version(n) for n in ("casadi", "numpy", "scipy", "control")}
    except PackageNotFoundError:
        return None


def _inertia_warnings(scheme, config) -> tuple:
    from twinrotor.analysis.afc_stability import has_afc, inertia_model, inertia_ratio_range

    theta0 = config.value("sim.theta0")
    try:
        if not has_afc(scheme, config):
            return ()
        im = inertia_model(config, theta0, scheme)
        radius = float(np.max(np.abs(np.linalg.eigvals(im.matrix(im.IN_config)))))
    except TwinrotorInputError:
        return ()
    except (ArithmeticError, ValueError) as exc:  # LinAlgError too: a plant the analysis cannot take
        return (f"AFC: the linearised loop could not be analysed for this plant "
                f"({type(exc).__name__}: {' '.join(str(exc).split())[:100]}); no stability check",)
    out = []
    if radius >= 1.0:
        rr = inertia_ratio_range(model=im, axis="both")
        span = ("for no common ratio" if rr.low is None else
                f"for IN/J in [{rr.low:.3g}, {'inf' if rr.high is None else f'{rr.high:.3g}'}] on both axes")
        r = im.ratio_config
        out.append(f"AFC: IN/J = {r[0]:.3g} (pitch), {r[1]:.3g} (yaw) makes the linearised loop "
                   f"unstable (spectral radius {radius:.4g}); it is stable {span} (twinrotor margins "
                   f"--controller {scheme.name}): expect chattering or divergence")
    return tuple(out)
