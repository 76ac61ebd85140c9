"""What a log must hold for a simulation of it: enough samples at a period ``sim.dt`` can take.

:func:`check_sampling` refuses, in one line, a log of fewer than :data:`MIN_SAMPLES` samples or
with a sample period outside ``sim.dt``'s declared range (:func:`dt_range`). The files themselves
are read within bounds by :mod:`twinrotor.bounded` (through :func:`twinrotor.logfile.
read_signals`).
"""

from __future__ import annotations

from twinrotor.errors import TwinrotorInputError

__all__ = ["MIN_SAMPLES", "check_sampling", "dt_range"]

#: The fewest samples a log may have: a replay's fit of fewer says little (the model barely
#: leaves the log's first sample), and an identification needs several shooting intervals.
MIN_SAMPLES = 100


def dt_range() -> tuple:
    """``sim.dt``'s declared range ``(lo, hi)`` (s): the periods a log may have."""
    from twinrotor.params import PARAMS

    lo, hi = PARAMS["sim.dt"].bounds()
    return float(lo), float(hi)


def check_sampling(n: int, dt: float, where: str) -> None:
    """Refuse a log of ``n`` samples at the period ``dt`` (s) that a simulation cannot replay:
    fewer than :data:`MIN_SAMPLES`, or a period outside ``sim.dt``'s range."""
    if n < MIN_SAMPLES:
        raise TwinrotorInputError(
            f"{where}: {n} samples; a log needs at least {MIN_SAMPLES} (a fit of fewer says "
            "little: the model barely leaves the first sample)")
    lo, hi = dt_range()
    if not lo <= dt <= hi:
        raise TwinrotorInputError(
            f"{where}: a sample period of {dt:.6g} s; valid: {lo:g} to {hi:g} s (the range of "
            "sim.dt, at which the log is simulated)")
