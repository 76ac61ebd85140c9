"""The size of a generated loop, bounded before anything is built.

Every build of generated C (the sweeps' lane loop, the single-run library of
:func:`twinrotor.simulate`, ``export-controller``) grows with the loop's operations, and the
compiler's time and memory grow faster than that (:data:`twinrotor.limits.MAX_OPERATIONS`). So
each build is bounded twice:

1. :func:`check_estimate`, from the build options alone (nothing built, a fraction of a
   millisecond): :func:`estimate` adds the loop's own :data:`LOOP_OPERATIONS` (the plant's RK4
   step, the sensors and actuators, the estimator, the built-in references, disturbances and
   metrics), what its timing adds (:data:`LOOP_PARTS`: the I/O delay chain, the jitter) and
   what every component in the loop declares it adds
   (:meth:`twinrotor.components.Component.generated_size`: the scheme, with its substeps and its
   tables, a plug-in's disturbance or metric). Over :data:`~twinrotor.limits.MAX_OPERATIONS`
   operations or :data:`~twinrotor.limits.MAX_TABLE_VALUES` table values, the build is refused in
   one line naming the parameter that drives the largest part and, for an integer parameter, the
   largest value that fits.
2. :func:`check_function`, once the step's CasADi Function exists and before its C is written:
   its exact count (``n_instructions``), so that a component whose estimate is low (a user's
   scheme without a :meth:`~twinrotor.components.Component.generated_size`) is refused too.

The CasADi virtual machine (``backend="vm"``) builds no C and is not bounded here.
"""

from __future__ import annotations

from twinrotor.components import PARAMS, Size
from twinrotor.errors import TwinrotorInputError
from twinrotor.limits import MAX_OPERATIONS, MAX_TABLE_VALUES

__all__ = ["LOOP_OPERATIONS", "LOOP_PARTS", "estimate", "check_estimate", "check_config", "check_loop",
           "check_function"]

#: The loop's own operations with every built-in reference, disturbance and metric, on the rig
#: (encoders, rotor lag, stops, an estimator) and logged: PID's whole loop counts 1,080 (896 off
#: the rig), of which the PID about 150.
LOOP_OPERATIONS = 1200


def _loop_parts():
    from twinrotor.model.timing import timing_size

    return (timing_size,)


#: What the loop itself adds beyond :data:`LOOP_OPERATIONS` under its build options: functions
#: ``build -> tuple of Size`` (the timing's I/O delay chain and jitter); a part of the loop that
#: grows with a build option adds its function here.
LOOP_PARTS = _loop_parts()


def estimate(scheme, build, components=()) -> tuple:
    """The parts of the loop of ``scheme`` under the build options ``build`` (``{key: value}``)
    with the other components ``components`` (disturbances, metrics, references): a tuple of
    :class:`~twinrotor.components.Size`, the loop's own first."""
    build = dict(build)
    parts = [Size(LOOP_OPERATIONS)]
    for part in LOOP_PARTS:
        parts.extend(part(build))
    for c in (scheme, *components):
        hook = getattr(c, "generated_size", None)
        if hook is not None:
            parts.extend(hook(build))
    return tuple(parts)


def check_estimate(scheme, build, components=(), what=None) -> tuple:
    """Refuse the build of ``scheme``'s loop (:func:`estimate`) over the limits, naming the
    parameter that drives its largest part; returns the parts."""
    build = dict(build)
    parts = estimate(scheme, build, components)
    ops = sum(p.operations for p in parts)
    tables = sum(p.table_values for p in parts)
    what = what or f"the generated loop of {scheme.name}"
    for total, limit, field, unit in ((ops, MAX_OPERATIONS, "operations", "operations"),
                                      (tables, MAX_TABLE_VALUES, "table_values", "table values")):
        if total <= limit:
            continue
        top = max(parts, key=lambda p: getattr(p, field))
        key = top.driver
        named = f"{key} = {build[key]}" if key in build else (key or scheme.name)
        fits = _largest_fit(scheme, build, components, key, field, limit)
        raise TwinrotorInputError(
            f"{named}: {what} would hold about {total:,} {unit}, over the limit of {limit:,} "
            f"(the C compiler's time and memory grow faster than the code: "
            f"{_cost_text()}); valid: {f'{key} <= {fits}' if fits is not None else 'a smaller build'}"
            f" for a compiled run, or {_VM}")
    return parts


def check_config(scheme, config) -> tuple:
    """:func:`check_estimate` of ``scheme``'s loop under the configuration ``config``, from its
    build options and the registered components, without building the loop (a study checks
    every scheme it will build before its first run)."""
    from twinrotor.closed_loop import loop_build_options
    from twinrotor.components import DISTURBANCES, METRICS
    from twinrotor.controllers.user import resolve_scheme
    from twinrotor.references import reference_kinds

    scheme = resolve_scheme(scheme)
    build = dict(loop_build_options(scheme, config))
    comps = (*DISTURBANCES, *(m for m in METRICS if m.active(build)),
             *dict.fromkeys(reference_kinds(build)))
    return check_estimate(scheme, build, comps)


def check_loop(loop) -> tuple:
    """:func:`check_estimate` of a :class:`twinrotor.closed_loop.ClosedLoop` (its scheme, build
    options and components)."""
    comps = (*loop.disturbances, *loop.metrics, *dict.fromkeys(loop.references))
    return check_estimate(loop.scheme, dict(loop.build), comps)


def check_function(fn, what: str, scheme=None, build=None) -> int:
    """Refuse the CasADi Function ``fn`` when its exact count of operations exceeds the limit
    (before its C is generated); returns the count. ``scheme`` and ``build`` name the parameter
    the estimate would name."""
    n = int(fn.n_instructions())
    if n > MAX_OPERATIONS:
        driver = ""
        if scheme is not None:
            parts = estimate(scheme, build or {})
            top = max(parts, key=lambda p: p.operations)
            driver = top.driver
        named = f"{driver} = {dict(build or {})[driver]}: " if driver in dict(build or {}) else ""
        raise TwinrotorInputError(
            f"{named}{what} holds {n:,} operations, over the limit of {MAX_OPERATIONS:,} "
            f"({_cost_text()}); valid: a smaller build (fewer iterations, substeps or states) for a "
            f"compiled run, or {_VM}")
    return n


_VM = ("the CasADi virtual machine, which builds no C (sweep --backend vm; "
       "twinrotor.simulate(..., backend=\"vm\"))")


def _cost_text() -> str:
    return ("36,724 operations compiled in 13.5 s with 489 MB, 70,674 in 83 s with 1.06 GB "
            "on the project's 2-core machine")


def _largest_fit(scheme, build, components, key, field, limit):
    """The largest value of the integer parameter ``key`` at which the estimate's ``field``
    stays within ``limit`` (the other options as given); None if there is none or ``key`` is
    not an integer parameter of the build."""
    if key not in build or key not in PARAMS:
        return None
    p = PARAMS[key]
    if not p.integer:
        return None
    lo, hi = p.bounds()
    lo, hi = int(lo), int(build[key])

    def fits(v):
        parts = estimate(scheme, dict(build, **{key: v}), components)
        return sum(getattr(q, field) for q in parts) <= limit

    if not fits(lo):
        return None
    while lo < hi:  # the largest v in [lo, hi] that fits
        mid = (lo + hi + 1) // 2
        lo, hi = (mid, hi) if fits(mid) else (lo, mid - 1)
    return lo
