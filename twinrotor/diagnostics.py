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
  what ``twinrotor margins`` reports; the spectral radius of the loop's sample map at the IN in
  use decides first, without python-control).

The public ``twinrotor.simulate`` (:func:`twinrotor.engines.run.simulate`) attaches them to
every run (``result.warnings``).
"""

from __future__ import annotations

import collections
import functools
import math
import threading

import numpy as np

from twinrotor.controllers.user import resolve_scheme
from twinrotor.errors import TwinrotorInputError
from twinrotor.model.plant import hover_voltages
from twinrotor.params import Config
from twinrotor.result import CHATTER_V, SATURATION_FRACTION, metric_findings  # noqa: F401  (here too)

__all__ = ["CHATTER_V", "SATURATION_FRACTION", "run_warnings", "inertia_warnings",
           "metric_warnings", "metric_findings"]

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
    process does not linearise the loop again. The check itself linearises the loop's own sample
    map (CasADi); only a loop that is not clearly stable there (spectral radius at least
    :data:`STABLE_RADIUS`) is analysed with python-control, for the stable range the warning
    names."""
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


#: Below this spectral radius of the loop's sample map (:func:`_inertia_warnings`) the loop is
#: stable without a second look: the python-control loop model agrees with it to about 1e-14.
STABLE_RADIUS = 1.0 - 1e-9


def _inertia_warnings(scheme, config) -> tuple:
    from twinrotor.analysis.afc_stability import has_afc, sample_inertia_model

    theta0 = config.value("sim.theta0")
    try:
        if not has_afc(scheme, config):
            return ()
        # the closed loop's own sample map linearised at the configured IN (CasADi, no
        # python-control): a loop clearly stable there needs nothing more
        sm = sample_inertia_model(config, theta0, scheme)
        A = sm.matrix(sm.IN_config)
        if np.all(np.isfinite(A)) and np.max(np.abs(np.linalg.eigvals(A))) < STABLE_RADIUS:
            return ()
        from twinrotor.analysis.afc_stability import inertia_model, inertia_ratio_range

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
