"""Step-response and effort metrics, accumulated online inside the closed loop.

Each :class:`Metric` carries accumulators in the loop state (per axis for per-axis metrics), so a
sweep never keeps trajectories: :meth:`Metric.update` is its step, :meth:`Metric.finalize` turns
the final accumulators into numbers. A run's metrics are one flat record whose keys are those of
the sweep columns: ``pitch_settling_time``, ``yaw_overshoot``, ..., ``diverged``,
``t_diverged`` (units :func:`metric_units`; SI, angles in radians). Definitions, for a step of the
reference from y0 to r at t = 0, step size S = r - y0 and error e = r - y:

- **settling time** (s): the first sample time after which |e| stays within ``sim.settle_band``
  |S| (2 % by default) to the end; ``settled`` is False if the last sample is outside the band;
- **overshoot** (%): 100 max(0, max_t sign(S) (y - y0) - |S|) / |S|; **peak time** (s): the first
  time of that maximum;
- **steady-state error** (rad): |e| at the final sample, or its mean over the final
  ``sim.sse_window`` seconds; **settle_rms** (-): the RMS of e over that final stretch in units
  of the settling band ``sim.settle_band`` |S| (1 at the band's edge): how far the run is from
  settled, graded (a tuning's constraint, :mod:`twinrotor.tune`);
- **body jerk** (eq. 12), the rate of change of the angular acceleration alpha_k of the plant at
  sample k (the model's right-hand side with the voltages and disturbance held over the sample),
  i.e. of the sum of torques over the inertia. With ``metrics.jerk_bandwidth`` = 0 it is the
  per-sample difference (alpha_k - alpha_{k-1}) / dt, which has no limit as dt -> 0 when the
  torques step (it grows like dt^-1/2 for a step disturbance); with a bandwidth f_c > 0 (Hz) it is
  the derivative of alpha low-passed by a 2nd-order Butterworth filter of cut-off f_c (the filter
  in state-space form, discretised exactly for alpha held over each sample, starting at rest at
  alpha_0), which converges as dt -> 0. ``jerk_rms`` (rad/s^3) is its root mean square (eq. 29)
  over the samples k >= 1 with t >= ``metrics.jerk_t0``;
- **IAE, ISE, ITAE**: sums of |e| dt, e^2 dt, t |e| dt (rad s, rad^2 s, rad s^2); **error RMS**
  (rad): the RMS of e over t >= ``metrics.error_t0`` (the disturbance-rejection error once the
  step response is over, when that is set);
- **control energy** (V^2 s): sum of u^2 dt; **saturation fraction**: share of samples where the
  command exceeded the voltage limit; **voltage chatter** (V): RMS of the sample-to-sample change
  u_k - u_{k-1} over samples 1..N-1;
- **largest |angle|** (rad): max |y| over the run (the pitch range is +/-40.5 deg).

Tracking metrics, for a reference r(t) that moves (``ref.kind_*``), over the window of samples
with t in [``metrics.track_t0``, ``metrics.track_t1``] (s, to half a sample; ``track_t1`` = 0: to
the end of the run):

- **tracking error** (rad): ``track_rms`` and ``track_max``, the RMS and the largest |r - y|
  over the window;
- **delay and amplitude ratio** of a periodic reference (a generator that declares
  ``ref.period_*``: ``square``, ``sine``), by the first harmonic at w = 2 pi / period: over the
  largest whole number M >= 1 of periods from ``track_t0`` inside the window, R1 = sum r e^{-i w t}
  and Y1 = sum y e^{-i w t}; ``track_amplitude_ratio`` (-) = |Y1| / |R1| and ``track_delay`` (s)
  = (arg R1 - arg Y1) / w wrapped into [0, period). If y(t) = a r(t - d) the two are a and d. The
  sums run over whole periods, so the offset and the other harmonics of r cancel, exactly when the
  period is a multiple of ``sim.dt``; otherwise a leakage of relative order dt / (M period)
  remains. They are NaN (not applicable) for other generators or a window shorter than a period;
- **transitions** of steps, schedules and square waves: a transition starts at each sample k
  where the reference jumps, |r_k - r_{k-1}| > ``metrics.jump_threshold`` (rad; r_{-1} is the
  start angle, so a step at t = 0 is the first transition), and ends where the next starts or at
  the end of the run. Of each, from the reference before the jump r_a to after it, size
  S = r_k - r_a and progress sign(S) (y - r_a): the **rise time** (s), from the first sample where
  the progress reaches 10 % of |S| to the first where it reaches 90 % (a transition that never
  reaches 90 % counts the time from its 10 % sample, or its start, to its end: a lower bound);
  the **overshoot** (%), 100 max(0, max progress - |S|) / |S|; the **settling time** (s), from
  its start to the sample after the last one with |r - y| > ``sim.settle_band`` |S| (its
  length if it ends outside the band, and then it is not counted in ``transitions_settled``).
  ``transitions`` counts them; ``*_median`` is the median over the first
  :data:`MAX_TRANSITIONS` (the slots the loop state holds), ``*_worst`` the largest over all.
  For the step reference the one transition is the step: its overshoot and settling time are
  ``overshoot`` and ``settling_time``. The threshold separates jumps from the motion of a
  continuous reference only while that moves less than it per sample (a sine of amplitude A and
  period T does when 2 pi A dt / T < ``metrics.jump_threshold``).

Outputs marked ``optional`` (:class:`MetricOutput`) are NaN where they do not apply (no periodic
reference, no transition); such a NaN does not mark the run diverged.

The loop state holds these accumulators in every loop and every SIMD lane, so they are written
for the lanes' vectoriser: cos(w t) and sin(w t) come from a phasor rotated by cos(w dt),
sin(w dt) each sample (no sin or cos in the step; rounding drifts its modulus by about 1e-16 a
sample), maxima are selects rather than nested ``fmax``, and the transitions keep
:data:`MAX_TRANSITIONS` slots per axis (each slot of three values costs about 1 ns per
scenario-step in the lanes).

A run diverges when a state becomes non-finite or exceeds 1e6 in magnitude (or a command is
non-finite); ``t_diverged`` is the time at which that was first seen (NaN if never), and the
per-axis metrics of a diverged run are NaN (``settled`` False). A run whose states stayed finite
but one of whose built-in metrics is not (an integral that overflowed) is diverged too, with
``t_diverged`` the end of the run: a record never holds a non-finite built-in metric without the
flag (a user's metric may report inf for "never"); a NaN of an ``optional`` output means "not
applicable" and is left alone.

In the JSON of ``simulate --json`` a NaN is written as ``null``: a null metric is not applicable to the run (an ``optional`` output without its
reference, ``t_diverged`` of a run that did not diverge, ``solver_unconverged_fraction`` of a
scheme without a solver) or undefined because the run diverged (``diverged`` is then true). The
Parquet and CSV tables of a sweep keep NaN.

A new metric is a subclass of :class:`Metric` registered with
:func:`twinrotor.components.register`; it appears in every run's record and every sweep's columns.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping

import casadi as ca
import numpy as np

from twinrotor.components import (
    METRICS, REFERENCES, Component, Derived, Output, Param, Signal, State, describe, register,
)
from twinrotor.errors import TwinrotorInputError
from twinrotor.layout import AXIS_SUFFIXES, Layout

__all__ = ["Metric", "MetricSignals", "MetricOutput", "RunInfo", "METRICS", "AXES",
           "optional_columns", "reference_of_outputs",
           "MAX_TRANSITIONS", "metric_columns",
           "metric_units", "metric_state_names", "metric_log_names", "metric_function",
           "finalize", "finalize_many", "record_of", "by_axis", "step_response_metrics"]

#: Axis labels of per-axis metric keys.
AXES = ("pitch", "yaw")
#: Transitions per axis whose rise time, overshoot and settling time the loop state holds (for
#: their medians; the worst and the count run over all transitions).
MAX_TRANSITIONS = 8


@dataclasses.dataclass(frozen=True)
class MetricOutput(Output):
    """An :class:`~twinrotor.components.Output` that may be NaN: ``optional`` = True means NaN
    is "not applicable" (e.g. a delay without a periodic reference), not an overflow."""

    optional: bool = False


class MetricSignals:
    """What a metric reads at sample k (symbolic); per axis for per-axis metrics.

    Attributes
    ----------
    axis : str
        ``"pitch"`` or ``"yaw"`` (per-axis metrics).
    k, t, dt : SX
    y, r, y0, e, S : SX
        Angle, reference, initial angle, error r - y and step r - y0 of the axis (rad).
    u : SX
        Voltage applied to the plant (V).
    sat : SX
        1 where the command exceeded the voltage limit, else 0.
    alpha : SX
        Angular acceleration of the axis at the start of the sample (rad/s^2).
    x_next : SX (4)
        The plant state after the sample (non-finite where a command was non-finite).
    """

    def __init__(self, metric, **kw):
        self._metric = metric
        self._P, self._L = kw.pop("P"), kw.pop("layout")
        self.__dict__.update(kw)
        self.logs = {}

    def param(self, key):
        """The parameter ``key`` (SX)."""
        if key not in self._L:
            raise TwinrotorInputError(f"metric {self._metric!r} reads {key!r}, which is not a parameter")
        return self._L.get(self._P, key)

    def log(self, name, value):
        """Log a per-sample value (declared in ``logs``)."""
        self.logs[name] = value


class RunInfo:
    """What :meth:`Metric.finalize` knows of the run: ``dt``, ``n_steps``, the absolute step
    ``S`` of the axis (rad), the ``axis`` (``"pitch"``, ``"yaw"``; None for a global metric) and
    ``p(key)`` (numeric parameters)."""

    def __init__(self, dt, n_steps, S, values, axis=None):
        self.dt, self.n_steps, self.S, self.axis = dt, n_steps, S, axis
        self._values = values

    def p(self, key):
        return self._values[key]


class Metric(Component):
    """A metric: accumulators updated each sample and the numbers they give per run (the module
    docstring is the contract).

    Set ``name``, ``outputs`` (:class:`~twinrotor.components.Output`), ``state`` (accumulators,
    per axis when ``per_axis``), optionally ``logs`` (:class:`~twinrotor.components.Signal`,
    per-sample values to log, per axis); write :meth:`update` and :meth:`finalize`.

    Examples
    --------
    The largest absolute rate of each axis:

    >>> import casadi as ca
    >>> import twinrotor as tr
    >>> class PeakRate(tr.Metric):
    ...     name = "peak_rate"
    ...     outputs = (tr.Output("peak_rate", "rad/s", "largest absolute rate"),)
    ...     state = (tr.State("peak", "rad/s", "largest absolute rate so far"),)
    ...     def update(self, acc, s):
    ...         return {"peak": ca.fmax(acc["peak"], ca.fabs(s.rate))}
    ...     def finalize(self, acc, run):
    ...         return {"peak_rate": acc["peak"]}
    """

    kind = "metric"
    per_axis = True
    outputs: tuple = ()
    logs: tuple = ()
    #: The reference its outputs describe: ``"step"`` (the single step of ``sim.ref_*`` at
    #: t = 0: settling time, overshoot, ...), ``"moving"`` (a reference that moves: the tracking
    #: metrics) or ``"any"``. ``simulate`` prints a metric only for its kind of reference
    #: (``--all-metrics``: every one); the record holds every metric whatever the reference.
    reference = "any"
    #: True: :meth:`finalize` takes the accumulators of many runs at once (each a numpy array,
    #: one entry per run; ``run.dt``, ``run.n_steps``, ``run.S`` and ``run.p(key)`` arrays too)
    #: and returns an array per output, computed element by element (the built-in metrics, so
    #: that a sweep finalises a chunk in a few array operations); False (the default): it is
    #: called once per run with floats.
    batched = False

    def active(self, build: dict) -> bool:
        """Whether the metric is in a loop with these build options (default: always). An
        inactive metric carries no state; its outputs are NaN in the record ("not applicable":
        they must be optional)."""
        return True

    def update(self, acc: dict, s: MetricSignals) -> dict:
        """The next accumulators ``{state name: SX}`` from ``acc`` and the sample's signals."""
        raise NotImplementedError

    def finalize(self, acc: dict, run: RunInfo) -> dict:
        """``{output name: value}`` from the final accumulators (floats; arrays of runs when
        :attr:`batched`)."""
        raise NotImplementedError


def _where(cond, a, b) -> np.ndarray:
    """``a`` where ``cond``, else ``b``, element by element, as float (both sides computed)."""
    return np.where(cond, a, b).astype(float)


def _num(x) -> np.ndarray:
    """``x`` as a float array (a batched metric's output)."""
    return np.asarray(x, dtype=float)


def _complex(re, im_neg) -> np.ndarray:
    """``re - i im_neg`` with exactly these parts (``complex(re, -im_neg)`` of each run)."""
    out = np.empty(np.shape(re), dtype=complex)
    out.real, out.imag = re, -np.asarray(im_neg, dtype=float)
    return out


def _ratio(num, den):
    """``num / den`` where ``den > 0``, else NaN (a batched metric's mean over a window)."""
    with np.errstate(all="ignore"):
        return _where(den > 0, num / den, math.nan)


def _rms(ss, n):
    """``sqrt(ss / n)`` where ``n > 0``, else NaN."""
    with np.errstate(all="ignore"):
        return _where(n > 0, np.sqrt(ss / n), math.nan)


class Settling(Metric):
    name = "settling"
    reference = "step"
    description = "settling time into the band sim.settle_band of the step"
    outputs = (Output("settling_time", "s", "time after which |e| stays within the band"),
               Output("settled", "-", "inside the band at the end of the run", boolean=True))
    state = (State("t_out", "s", "last time outside the band", init=-1.0),)

    def update(self, a, s):
        band = s.param("sim.settle_band")
        return {"t_out": ca.if_else(ca.fabs(s.e) > band * ca.fabs(s.S), s.t, a["t_out"])}

    batched = True

    def finalize(self, a, run):
        t_end = (run.n_steps - 1) * run.dt
        return {"settling_time": _where(a["t_out"] >= 0, a["t_out"] + run.dt, 0.0),
                "settled": np.asarray(a["t_out"] < t_end - 0.5 * run.dt, dtype=bool)}


class Peak(Metric):
    name = "peak"
    reference = "step"
    description = "overshoot and peak time of the step"
    outputs = (MetricOutput("overshoot", "%", "largest excursion beyond the step, percent of the "
                            "step (NaN: no step, sim.ref_* = the start angle)", optional=True),
               Output("peak_time", "s", "first time of the largest excursion"))
    state = (State("peak", "rad", "largest progress sign(S) (y - y0)", init=-math.inf),
             State("t_peak", "s", "its time"))

    def update(self, a, s):
        prog = ca.sign(s.S) * (s.y - s.y0)
        better = prog > a["peak"]
        return {"peak": ca.if_else(better, prog, a["peak"]), "t_peak": ca.if_else(better, s.t, a["t_peak"])}

    batched = True

    def finalize(self, a, run):
        with np.errstate(all="ignore"):
            excess = (a["peak"] - run.S) / run.S * 100.0
        # a reference other than a step may start where sim.ref_* lies (S = 0): NaN
        return {"overshoot": _where(run.S == 0, math.nan, _where(excess > 0.0, excess, 0.0)),
                "peak_time": _num(a["t_peak"])}


class SteadyStateError(Metric):
    name = "steady_state_error"
    reference = "step"
    description = "|e| at the end of the run (or its mean over sim.sse_window), and its RMS in band widths"
    outputs = (Output("steady_state_error", "rad", "|e| at the final sample, or its mean over "
                      "the final sim.sse_window seconds"),
               MetricOutput("settle_rms", "-", "RMS of e over the final sim.sse_window seconds "
                            "(|e| at the final sample when 0) over the settling band "
                            "sim.settle_band |S|: 1 at the band's edge (NaN: no step)",
                            optional=True))
    state = (State("sse_sum", "rad", "sum of |e| in the final window"),
             State("sse_sq", "rad^2", "sum of e^2 in the final window"),
             State("sse_n", "-", "samples in the final window"))

    def update(self, a, s):
        T, win = s.param("sim.duration"), s.param("sim.sse_window")
        last = s.t >= T - ca.fmax(win, s.dt) - 0.5 * s.dt
        return {"sse_sum": a["sse_sum"] + ca.if_else(last, ca.fabs(s.e), 0),
                "sse_sq": a["sse_sq"] + ca.if_else(last, s.e * s.e, 0),
                "sse_n": a["sse_n"] + ca.if_else(last, 1, 0)}

    batched = True

    def finalize(self, a, run):
        try:
            band = np.abs(_num(run.p("sim.settle_band")) * _num(run.S))
        except KeyError:  # records of arrays that name no band
            band = _num(0.0)
        return {"steady_state_error": _ratio(a["sse_sum"], a["sse_n"]),
                "settle_rms": _ratio(_rms(a["sse_sq"], a["sse_n"]), band)}


def _jerk_filter(config) -> tuple:
    """Exact zero-order-hold discretisation at ``sim.dt`` of the 2nd-order Butterworth low-pass
    of ``metrics.jerk_bandwidth`` (Hz) in state-space form q = [a_f, j_f], j_f = d a_f / dt:
    ``(phi11, phi12, phi21, phi22, gamma1, gamma2)`` (zeros when the bandwidth is 0)."""
    return _jerk_coefficients(float(config.value("metrics.jerk_bandwidth")),
                              float(config.value("sim.dt")))


@functools.lru_cache(maxsize=256)
def _jerk_coefficients(bw, dt):
    """:func:`_jerk_filter` of a bandwidth and a period (one matrix exponential per pair)."""
    if not bw > 0:
        return (0.0,) * 6
    from scipy.linalg import expm

    w = 2 * math.pi * bw
    A = np.array([[0.0, 1.0], [-w * w, -math.sqrt(2.0) * w]])
    B = np.array([0.0, w * w])
    E = expm(np.block([[A, B[:, None]], [np.zeros((1, 3))]]) * dt)  # [[Phi, Gamma], [0, 1]]
    return (E[0, 0], E[0, 1], E[1, 0], E[1, 1], E[0, 2], E[1, 2])


_JERK_FILTER_KEYS = ("phi11", "phi12", "phi21", "phi22", "gamma1", "gamma2")


def _check_jerk(v):
    bw, dt = v["metrics.jerk_bandwidth"], v["sim.dt"]
    if bw > 0.25 / dt:
        raise TwinrotorInputError(f"metrics.jerk_bandwidth = {bw:g} Hz: at most 0.25 / sim.dt = "
                                  f"{0.25 / dt:g} Hz (the filter must be slow beside the sampling)")
    if v["metrics.jerk_t0"] >= v["sim.duration"]:
        raise TwinrotorInputError(f"metrics.jerk_t0 = {v['metrics.jerk_t0']:g} s: must be before "
                                  f"the end of the run (sim.duration = {v['sim.duration']:g} s)")


class Jerk(Metric):
    """Body jerk (eq. 12), per sample or band-limited (module docstring)."""

    name = "jerk"
    description = "RMS body jerk (eqs 12, 29), per sample or band-limited"
    params = (Param("metrics.jerk_bandwidth", 0.0, "Hz", "jerk: 2nd-order Butterworth low-pass of "
                    "the acceleration before differencing (0 = the per-sample difference)", lo=0.0,
                    hi=1e4),
              Param("metrics.jerk_t0", 0.0, "s", "jerk RMS over t >= this", lo=0.0, hi=1e6))
    derived = tuple(Derived(f"metrics.jerk_{k}", "-", "jerk filter coefficient",
                            functools.partial(lambda i, c: _jerk_filter(c)[i], i))
                    for i, k in enumerate(_JERK_FILTER_KEYS))
    outputs = (Output("jerk_rms", "rad/s^3", "RMS of the jerk over t >= metrics.jerk_t0 (eq. 29)"),)
    state = (State("jerk_ss", "rad^2/s^6", "sum of squared jerk in the window"),
             State("jerk_n", "-", "samples in the window"),
             State("alpha_prev", "rad/s^2", "acceleration of the previous sample"),
             State("a_f", "rad/s^2", "low-passed acceleration"),
             State("j_f", "rad/s^3", "its derivative, the band-limited jerk"))
    logs = (Signal("jerk", "rad/s^3", "body jerk (eq. 12), band-limited when "
                   "metrics.jerk_bandwidth > 0"),)

    def check(self, v):
        _check_jerk(v)

    def update(self, a, s):
        first = s.k < 0.5
        f = [s.param(f"metrics.jerk_{k}") for k in _JERK_FILTER_KEYS]
        # the filter starts at rest at the first acceleration (as if it had lasted before t = 0)
        af = ca.if_else(first, s.alpha, a["a_f"])
        jf = ca.if_else(first, 0, a["j_f"])
        # eq. (12): rate of change of the acceleration; undefined at the first sample, logged as 0
        per_sample = ca.if_else(first, 0, (s.alpha - a["alpha_prev"]) / s.dt)
        jerk = ca.if_else(s.param("metrics.jerk_bandwidth") > 0, jf, per_sample)
        s.log("jerk", jerk)
        inside = ca.logic_and(s.k > 0.5, s.t >= s.param("metrics.jerk_t0"))
        return {"jerk_ss": a["jerk_ss"] + ca.if_else(inside, jerk * jerk, 0),
                "jerk_n": a["jerk_n"] + ca.if_else(inside, 1, 0),
                "alpha_prev": s.alpha,
                "a_f": f[0] * af + f[1] * jf + f[4] * s.alpha,
                "j_f": f[2] * af + f[3] * jf + f[5] * s.alpha}

    batched = True

    def finalize(self, a, run):
        return {"jerk_rms": _rms(a["jerk_ss"], a["jerk_n"])}


class ErrorIntegrals(Metric):
    name = "error_integrals"
    description = "IAE, ISE, ITAE"
    outputs = (Output("iae", "rad s", "sum of |e| dt"), Output("ise", "rad^2 s", "sum of e^2 dt"),
               Output("itae", "rad s^2", "sum of t |e| dt"))
    state = (State("iae", "rad s", "IAE so far"), State("ise", "rad^2 s", "ISE so far"),
             State("itae", "rad s^2", "ITAE so far"))

    def update(self, a, s):
        ae = ca.fabs(s.e)
        return {"iae": a["iae"] + ae * s.dt, "ise": a["ise"] + s.e * s.e * s.dt,
                "itae": a["itae"] + s.t * ae * s.dt}

    batched = True

    def finalize(self, a, run):
        return {k: _num(a[k]) for k in ("iae", "ise", "itae")}


class ErrorRMS(Metric):
    name = "error_rms"
    description = "RMS of the tracking error over a window"
    params = (Param("metrics.error_t0", 0.0, "s", "error RMS over t >= this", lo=0.0,
                    hi=1e6),)
    outputs = (Output("error_rms", "rad", "RMS of e over t >= metrics.error_t0"),)
    state = (State("e_ss", "rad^2", "sum of e^2 in the window"),
             State("e_n", "-", "samples in the window"))

    def check(self, v):
        if v["metrics.error_t0"] >= v["sim.duration"]:
            raise TwinrotorInputError(f"metrics.error_t0 = {v['metrics.error_t0']:g} s: must be "
                                      f"before the end of the run (sim.duration = "
                                      f"{v['sim.duration']:g} s)")

    def update(self, a, s):
        inside = s.t >= s.param("metrics.error_t0")
        return {"e_ss": a["e_ss"] + ca.if_else(inside, s.e * s.e, 0),
                "e_n": a["e_n"] + ca.if_else(inside, 1, 0)}

    batched = True

    def finalize(self, a, run):
        return {"error_rms": _rms(a["e_ss"], a["e_n"])}


class ControlEnergy(Metric):
    name = "control_energy"
    description = "sum of u^2 dt"
    outputs = (Output("control_energy", "V^2 s", "sum of u^2 dt"),)
    state = (State("energy", "V^2 s", "energy so far"),)

    def update(self, a, s):
        return {"energy": a["energy"] + s.u * s.u * s.dt}

    batched = True

    def finalize(self, a, run):
        return {"control_energy": _num(a["energy"])}


class SaturationFraction(Metric):
    name = "saturation_fraction"
    description = "share of samples with a saturated command"
    outputs = (Output("saturation_fraction", "-", "share of samples where the command exceeded "
                      "the voltage limit"),)
    state = (State("sat_n", "-", "saturated samples so far"),)

    def update(self, a, s):
        return {"sat_n": a["sat_n"] + s.sat}

    batched = True

    def finalize(self, a, run):
        return {"saturation_fraction": _num(a["sat_n"] / run.n_steps)}


class VoltageChatter(Metric):
    name = "voltage_chatter"
    description = "RMS of the sample-to-sample change of the applied voltage"
    outputs = (Output("voltage_chatter_rms", "V", "RMS of u_k - u_{k-1} over samples 1..N-1"),)
    state = (State("du_ss", "V^2", "sum of squared voltage changes"),
             State("u_last", "V", "voltage of the previous sample"))

    def update(self, a, s):
        du = ca.if_else(s.k > 0.5, s.u - a["u_last"], 0)
        return {"du_ss": a["du_ss"] + du * du, "u_last": s.u}

    batched = True

    def finalize(self, a, run):
        return {"voltage_chatter_rms": np.sqrt(a["du_ss"] / np.maximum(run.n_steps - 1, 1))}


class Excursion(Metric):
    name = "excursion"
    description = "largest |angle| over the run"
    outputs = (Output("max_abs_angle", "rad", "largest |angle| over the run"),)
    state = (State("y_abs_max", "rad", "largest |angle| so far"),)

    def update(self, a, s):
        return {"y_abs_max": ca.fmax(a["y_abs_max"], ca.fabs(s.y))}

    batched = True

    def finalize(self, a, run):
        return {"max_abs_angle": _num(a["y_abs_max"])}


class Divergence(Metric):
    name = "divergence"
    description = "whether and when the run diverged"
    per_axis = False
    outputs = (Output("diverged", "-", "a state became non-finite or exceeded 1e6", boolean=True),
               Output("t_diverged", "s", "when it was first seen (NaN if never)"))
    state = (State("t_div", "s", "time of divergence, -1 if none", init=-1.0),)

    def update(self, a, s):
        ok = ca.fabs(s.x_next[0]) < 1e6  # false for NaN, too
        for i in range(1, s.x_next.numel()):
            ok = ca.logic_and(ok, ca.fabs(s.x_next[i]) < 1e6)
        bad = ca.logic_not(ok)
        return {"t_div": ca.if_else(ca.logic_and(bad, a["t_div"] < 0), s.t + s.dt, a["t_div"])}

    batched = True

    def finalize(self, a, run):
        t = a["t_div"]
        return {"diverged": np.asarray(t >= 0, dtype=bool),
                "t_diverged": _where(t >= 0, t, math.nan)}


def _raise_to(m, x, where=1):
    """max(m, x) where ``where`` holds, else m, as a select on x > m: GCC cannot vectorise the
    lanes' loop around some fmax (its NaN test becomes a selected boolean); a NaN x keeps m."""
    return ca.if_else(ca.logic_and(where, x > m), x, m)


def _check_window(v):
    t0, t1, T = v["metrics.track_t0"], v["metrics.track_t1"], v["sim.duration"]
    if t0 >= T:
        raise TwinrotorInputError(f"metrics.track_t0 = {t0:g} s: must be before the end of the run "
                                  f"(sim.duration = {T:g} s)")
    if t1 != 0 and t1 <= t0:
        raise TwinrotorInputError(f"metrics.track_t1 = {t1:g} s: must be after metrics.track_t0 = "
                                  f"{t0:g} s (or 0: the end of the run)")


def _in_window(s):
    """1 inside the tracking window [metrics.track_t0, metrics.track_t1] (to half a sample)."""
    t0, t1 = s.param("metrics.track_t0"), s.param("metrics.track_t1")
    half = 0.5 * s.dt
    return ca.logic_and(s.t >= t0 - half, ca.logic_or(t1 <= 0, s.t <= t1 + half))


class Tracking(Metric):
    name = "tracking"
    reference = "moving"
    description = "RMS and largest |r - y| over the tracking window"
    params = (Param("metrics.track_t0", 0.0, "s", "tracking metrics over t >= this", lo=0.0,
                    hi=1e6),
              Param("metrics.track_t1", 0.0, "s", "tracking metrics over t <= this (0: to the "
                    "end of the run)", lo=0.0, hi=1e6),
              Param("metrics.tracking", "basic", "-", "tracking metrics in the loop: basic (RMS "
                    "and largest error) or full (also the delay and amplitude ratio of periodic "
                    "references and the step metrics of each jump; they cost steps/s)",
                    choices=("basic", "full"), build=True))
    outputs = (Output("track_rms", "rad", "RMS of r - y over the tracking window"),
               Output("track_max", "rad", "largest |r - y| over the tracking window"))
    state = (State("tr_ss", "rad^2", "sum of e^2 in the window"),
             State("tr_n", "-", "samples in the window"),
             State("tr_max", "rad", "largest |e| in the window"))

    def check(self, v):
        _check_window(v)

    def update(self, a, s):
        inside = _in_window(s)
        return {"tr_ss": a["tr_ss"] + ca.if_else(inside, s.e * s.e, 0),
                "tr_n": a["tr_n"] + ca.if_else(inside, 1, 0),
                "tr_max": _raise_to(a["tr_max"], ca.fabs(s.e), inside)}

    batched = True

    def finalize(self, a, run):
        return {"track_rms": _rms(a["tr_ss"], a["tr_n"]),
                "track_max": _where(a["tr_n"] > 0, a["tr_max"], math.nan)}


def _harmonic(config, axis) -> tuple[float, float]:
    """``(w, t_end)`` of the first-harmonic sums of ``axis``: w = 2 pi / ``ref.period_<axis>``
    (rad/s) when the axis's generator declares that period, and the end (s, exclusive) of the
    largest whole number of periods from ``metrics.track_t0`` inside the window; (0, 0) when the
    reference is not periodic or the window is shorter than a period."""
    key = f"ref.period_{axis}"
    gen = REFERENCES[config.value(f"ref.kind_{axis}")]
    if key not in {p.key for p in gen.params}:
        return 0.0, 0.0
    period, dt = config.value(key), config.value("sim.dt")
    t0, t1 = config.value("metrics.track_t0"), config.value("metrics.track_t1")
    t_last = config.value("sim.duration") - dt  # the last sample
    if t1 > 0:
        t_last = min(t_last, t1)
    n = math.floor((t_last - t0 + dt) / period + 1e-9)
    if n < 1:
        return 0.0, 0.0
    return 2 * math.pi / period, t0 + n * period


def _harmonic_derived(config, axis, what) -> float:
    w, t1 = _harmonic(config, axis)
    dt = config.value("sim.dt")
    return {"w": w, "t1": t1, "cos": math.cos(w * dt), "sin": math.sin(w * dt)}[what]


class Harmonic(Metric):
    """Delay and amplitude ratio at the reference's fundamental (module docstring)."""

    name = "harmonic"
    reference = "moving"
    description = "delay and amplitude ratio of y to a periodic reference (first harmonic)"
    derived = tuple(Derived(f"metrics.harmonic_{what}_{ax}", unit, doc,
                            functools.partial(_harmonic_derived, axis=ax, what=what))
                    for ax in AXES
                    for what, unit, doc in (
                        ("w", "rad/s", "fundamental of the periodic reference (0: none)"),
                        ("t1", "s", "end of the whole periods of the harmonic sums"),
                        ("cos", "-", "cos(w sim.dt), the phasor's rotation per sample"),
                        ("sin", "-", "sin(w sim.dt)")))
    outputs = (MetricOutput("track_delay", "s", "delay of y behind a periodic r at its "
                            "fundamental, in [0, period) (NaN: not periodic)", optional=True),
               MetricOutput("track_amplitude_ratio", "-", "|Y1| / |R1| at the fundamental (NaN: "
                            "not periodic)", optional=True))
    state = (State("rc", "rad", "sum of r cos(w t)"), State("rs", "rad", "sum of r sin(w t)"),
             State("yc", "rad", "sum of y cos(w t)"), State("ys", "rad", "sum of y sin(w t)"),
             State("cos", "-", "cos(w t) of this sample", init=1.0),
             State("sin", "-", "sin(w t) of this sample"))

    def active(self, build):
        """With ``metrics.tracking = full``, in loops where an axis's reference declares a
        period (square, sine)."""
        return build.get("metrics.tracking", "basic") == "full" and any(f"ref.period_{ax}" in {p.key for p in REFERENCES[build.get(f"ref.kind_{ax}",
                                                                             "step")].params}
                   for ax in AXES)

    def update(self, a, s):
        ax = s.axis
        t1, cr, sr = (s.param(f"metrics.harmonic_{k}_{ax}") for k in ("t1", "cos", "sin"))
        half = 0.5 * s.dt
        on = ca.logic_and(s.t >= s.param("metrics.track_t0") - half, s.t < t1 - half)
        # cos(w t), sin(w t) by rotating a phasor (no sin or cos in the loop, which would split
        # the lanes' vectorised loops; rounding drifts its modulus by ~1e-16 a sample)
        c, sn = a["cos"], a["sin"]
        cw, sw = ca.if_else(on, c, 0), ca.if_else(on, sn, 0)
        return {"rc": a["rc"] + s.r * cw, "rs": a["rs"] + s.r * sw,
                "yc": a["yc"] + s.y * cw, "ys": a["ys"] + s.y * sw,
                "cos": c * cr - sn * sr, "sin": sn * cr + c * sr}

    batched = True

    def finalize(self, a, run):
        w = run.p(f"metrics.harmonic_w_{run.axis}")
        R1, Y1 = _complex(a["rc"], a["rs"]), _complex(a["yc"], a["ys"])
        ok = (w > 0) & (np.abs(R1) > 0)
        with np.errstate(all="ignore"):
            period = 2 * math.pi / w
            d = np.remainder((np.angle(R1) - np.angle(Y1)) / w, period)
            ratio = np.abs(Y1) / np.abs(R1)
        return {"track_delay": _where(ok, _where(d < period, d, 0.0), math.nan),
                "track_amplitude_ratio": _where(ok, ratio, math.nan)}


_TRANSITION_VALUES = ("rise", "overshoot", "settling")


def _transition(a, t_end, dt):
    """``(rise time, excess, settling time, settled)`` of the transition whose accumulators are
    ``a``, ended at ``t_end`` (the next jump's time or the end of the run); SX or floats. The
    excess 100 (max progress - |S|) / |S| (%) is the overshoot before its clamp at 0, which
    :meth:`Transitions.finalize` applies (an fmax of an fmax stops GCC vectorising the lanes)."""
    size = ca.fabs(a["size"])
    t10 = ca.if_else(a["t10"] >= 0, a["t10"], a["t_start"])
    rise = ca.if_else(a["t90"] >= 0, a["t90"] - t10, t_end - t10)
    over = (a["peak"] - size) / size * 100.0
    settling = ca.if_else(a["t_out"] >= 0, a["t_out"] + dt - a["t_start"], 0)
    settled = a["t_out"] < t_end - 1.5 * dt
    return rise, over, settling, settled


class Transitions(Metric):
    """Step metrics of each jump of the reference, their median and worst (module docstring)."""

    name = "transitions"
    reference = "moving"
    description = "rise time, overshoot and settling time of each jump of the reference"
    params = (Param("metrics.jump_threshold", math.radians(0.5), "rad", "a transition starts "
                    "where the reference changes by more than this in one sample", lo=0.0,
                    lo_open=True, hi=100.0),)
    outputs = ((MetricOutput("transitions", "-", "jumps of the reference (the step at t = 0 "
                             "included; NaN: a reference without jumps)", optional=True),
                MetricOutput("transitions_settled", "-", "transitions inside the band at their "
                             "end", optional=True))
               + tuple(MetricOutput(f"{stem}_{agg}", unit, f"{doc}, {how} over the transitions",
                                    optional=True)
                       for stem, unit, doc in (("rise_time", "s", "10-90 % rise time"),
                                               ("overshoot", "%", "overshoot"),
                                               ("settling", "s", "settling time"))
                       for agg, how in (("median", f"median over the first {MAX_TRANSITIONS}"),
                                        ("worst", "largest"))))
    state = ((State("r_prev", "rad", "reference of the previous sample"),
              State("n", "-", "transitions so far"),
              State("n_settled", "-", "finished transitions inside the band at their end"),
              State("t_start", "s", "start of the current transition"),
              State("base", "rad", "reference before its jump"),
              State("size", "rad", "its jump"),
              State("peak", "rad", "its largest progress", init=-math.inf),
              State("t10", "s", "its first sample at 10 % progress", init=-1.0),
              State("t90", "s", "its first sample at 90 % progress", init=-1.0),
              State("t_out", "s", "its last sample outside the band", init=-1.0))
             + tuple(State(f"worst_{v}", "-", f"largest {v} of the finished transitions",
                           init=-math.inf) for v in _TRANSITION_VALUES)
             + tuple(State(f"{v}{j}", "-", f"{v} of transition {j}")
                     for j in range(MAX_TRANSITIONS) for v in _TRANSITION_VALUES))

    def active(self, build):
        """In loops where an axis's reference jumps (``Reference.jumps``: steps, square, file);
        a single step's metrics are the step metrics themselves. With ``metrics.tracking =
        full`` only."""
        return build.get("metrics.tracking", "basic") == "full" and any(getattr(REFERENCES[build.get(f"ref.kind_{ax}", "step")], "jumps", False)
                   for ax in AXES)

    def update(self, a, s):
        r_prev = ca.if_else(s.k < 0.5, s.y0, a["r_prev"])
        jump = ca.fabs(s.r - r_prev) > s.param("metrics.jump_threshold")
        # the transition in progress ends here: its values into its slot and the worst
        done = ca.logic_and(jump, a["n"] > 0.5)
        rise, over, settling, settled = _transition(a, s.t, s.dt)
        vals = dict(zip(_TRANSITION_VALUES, (rise, over, settling)))
        out = {"r_prev": s.r, "n": a["n"] + ca.if_else(jump, 1, 0),
               "n_settled": a["n_settled"] + ca.if_else(ca.logic_and(done, settled), 1, 0)}
        for v in _TRANSITION_VALUES:
            out[f"worst_{v}"] = _raise_to(a[f"worst_{v}"], vals[v], done)
        for j in range(MAX_TRANSITIONS):  # each slot is written once, from 0: an addition
            here = ca.logic_and(done, a["n"] == j + 1)
            for v in _TRANSITION_VALUES:
                out[f"{v}{j}"] = a[f"{v}{j}"] + ca.if_else(here, vals[v], 0)
        # a new one starts at this sample
        base = ca.if_else(jump, r_prev, a["base"])
        size = ca.if_else(jump, s.r - r_prev, a["size"])
        prog, reach = ca.sign(size) * (s.y - base), ca.fabs(size)
        t10 = ca.if_else(jump, -1, a["t10"])
        t90 = ca.if_else(jump, -1, a["t90"])
        out |= {"t_start": ca.if_else(jump, s.t, a["t_start"]), "base": base, "size": size,
                "peak": ca.if_else(jump, prog, _raise_to(a["peak"], prog)),
                "t10": ca.if_else(ca.logic_and(t10 < 0, prog >= 0.1 * reach), s.t, t10),
                "t90": ca.if_else(ca.logic_and(t90 < 0, prog >= 0.9 * reach), s.t, t90),
                "t_out": ca.if_else(ca.fabs(s.e) > s.param("sim.settle_band") * reach, s.t,
                                    ca.if_else(jump, -1, a["t_out"]))}
        return out

    def finalize(self, a, run):
        n = int(round(a["n"]))
        res = {"transitions": float(n), "transitions_settled": float(a["n_settled"])}
        if n == 0:
            return res | {o.name: math.nan for o in self.outputs[2:]}
        last = [float(x) for x in _transition(a, run.n_steps * run.dt, run.dt)]
        res["transitions_settled"] += float(last[3])
        for i, v in enumerate(_TRANSITION_VALUES):
            kept = [a[f"{v}{j}"] for j in range(min(n - 1, MAX_TRANSITIONS))]
            if n <= MAX_TRANSITIONS:
                kept.append(last[i])
            worst = max(a[f"worst_{v}"], last[i])
            if v == "overshoot":  # the excess, clamped (see _transition)
                kept, worst = [max(0.0, x) for x in kept], max(0.0, worst)
            stem = {"rise": "rise_time"}.get(v, v)
            res[f"{stem}_median"] = float(np.median(kept))
            res[f"{stem}_worst"] = float(worst)
        return res


class SchemeEstimates(Metric):
    """What a scheme estimates, at the end of the run: the effective inertia of an estimator that
    identifies it (``pid-afc-rls``); NaN for schemes without one. The values come from the
    scheme's final state (:meth:`twinrotor.controllers.base.Scheme.final_metrics`), not from
    accumulators."""

    name = "scheme_estimates"
    description = "final estimates of the scheme (the inertia of pid-afc-rls)"
    outputs = (MetricOutput("inertia_estimate", "kg m^2", "the scheme's estimate of the effective "
                            "inertia at the end of the run (NaN: the scheme estimates none)",
                            optional=True),
               MetricOutput("inertia_estimate_std", "kg m^2", "the standard deviation of that "
                            "estimate (NaN: the scheme estimates none)", optional=True),
               MetricOutput("inertia_estimate_residual", "-", "the variance of the estimator's "
                            "residual over the variance it assumes (above 1: something it does "
                            "not model moves the axis; NaN: the scheme estimates none)",
                            optional=True))

    def update(self, a, s):
        return {}

    batched = True

    def finalize(self, a, run):
        nan = np.full(np.shape(run.dt), math.nan)
        return {"inertia_estimate": nan, "inertia_estimate_std": nan,
                "inertia_estimate_residual": nan}


class SolverConvergence(Metric):
    """How often the scheme's optimiser ended unconverged (``mpc``: solves whose residual stayed
    above ``mpc.tol``, where the last iterate is used); NaN for schemes without one. From the
    scheme's final state (:meth:`twinrotor.controllers.base.Scheme.final_metrics`)."""

    name = "solver_convergence"
    description = "fraction of the scheme's solves that ended above its tolerance"
    per_axis = False
    outputs = (MetricOutput("solver_unconverged_fraction", "-", "fraction of the scheme's solves "
                            "that ended above its tolerance (NaN: the scheme solves nothing)",
                            optional=True),)

    def update(self, a, s):
        return {}

    batched = True

    def finalize(self, a, run):
        return {"solver_unconverged_fraction": np.full(np.shape(run.dt), math.nan)}


for _m in (Settling(), Peak(), SteadyStateError(), Jerk(), ErrorIntegrals(), ErrorRMS(), ControlEnergy(),
           SaturationFraction(), VoltageChatter(), Excursion(), Tracking(), Harmonic(), Transitions(),
           SchemeEstimates(), Divergence(), SolverConvergence()):
    register(_m)


# ------------------------------------------------------------------------------------------------
def metric_columns(metrics=None) -> tuple[str, ...]:
    """The keys of a run's metrics record (sweep columns), in order: per-axis first, then global."""
    metrics = tuple(METRICS) if metrics is None else metrics
    cols = [f"{ax}_{o.name}" for ax in AXES for m in metrics if m.per_axis for o in m.outputs]
    cols += [o.name for m in metrics if not m.per_axis for o in m.outputs]
    return tuple(cols)


def optional_columns(metrics=None) -> frozenset:
    """The columns of :func:`metric_columns` that may be NaN: "not applicable"
    (:class:`MetricOutput` with ``optional``)."""
    metrics = tuple(METRICS) if metrics is None else metrics
    out = set()
    for m in metrics:
        for o in m.outputs:
            if getattr(o, "optional", False):
                out |= {f"{ax}_{o.name}" for ax in AXES} if m.per_axis else {o.name}
    return frozenset(out)


def reference_of_outputs(metrics=None) -> dict:
    """``{output name: "step" | "moving" | "any"}``: the reference each metric output describes
    (:attr:`Metric.reference`)."""
    metrics = tuple(METRICS) if metrics is None else metrics
    return {o.name: m.reference for m in metrics for o in m.outputs}


def metric_units(metrics=None) -> dict:
    """``{output name: unit}`` of every metric output (the same for both axes)."""
    metrics = tuple(METRICS) if metrics is None else metrics
    return {o.name: o.unit for m in metrics for o in m.outputs}


def column_units(metrics=None) -> dict:
    """``{column: unit}`` for :func:`metric_columns`."""
    units = metric_units(metrics)
    return {c: units[c.split("_", 1)[1] if c.split("_", 1)[0] in AXES else c]
            for c in metric_columns(metrics)}


def metric_state_names(metrics) -> tuple[str, ...]:
    """Accumulator names of ``metrics`` (``name.state_theta``, ..., ``name.state``)."""
    out = []
    for m in metrics:
        for s in m.state:
            if m.per_axis:
                out += [f"{m.name}.{s.name}{sfx}" for sfx in AXIS_SUFFIXES]
            else:
                out.append(f"{m.name}.{s.name}")
    return tuple(out)


def metric_log_names(metrics) -> tuple[tuple[str, str], ...]:
    """``(name, unit)`` of the per-sample values that ``metrics`` log (``jerk_theta``, ...)."""
    return tuple((sig.name + sfx, sig.unit) for m in metrics if m.per_axis for sig in m.logs
                 for sfx in AXIS_SUFFIXES)


def metric_function(metrics, P_layout: Layout) -> tuple[ca.Function, ca.Function]:
    """``(acc_init() -> acc0, met(acc, k, y, r, y0, u, sat, alpha, x_next, P) -> (acc_next, logs))``.

    ``acc`` laid out as :func:`metric_state_names`; ``y, r, y0, u, sat, alpha`` per axis (2);
    ``logs`` as :func:`metric_log_names`.
    """
    names = metric_state_names(metrics)
    L = Layout(names)
    acc = ca.SX.sym("acc", len(names))
    k = ca.SX.sym("k")
    y, r, y0, u, sat, alpha = (ca.SX.sym(n, 2) for n in ("y", "r", "y0", "u", "sat", "alpha"))
    x_next = ca.SX.sym("x_next", 4)
    P = ca.SX.sym("P", len(P_layout))
    dt = P_layout.get(P, "sim.dt")
    t = k * dt
    nxt, logs = {}, {}
    for m in metrics:
        if m.per_axis:
            for i, sfx in enumerate(AXIS_SUFFIXES):
                a = {s.name: L.get(acc, f"{m.name}.{s.name}{sfx}") for s in m.state}
                s = MetricSignals(m.name, P=P, layout=P_layout, axis=AXES[i], k=k, t=t, dt=dt,
                                  y=y[i], r=r[i],
                                  y0=y0[i], e=r[i] - y[i], S=r[i] - y0[i], u=u[i], sat=sat[i],
                                  alpha=alpha[i], x_next=x_next)
                out = _checked(m, m.update(a, s), s)
                for st in m.state:
                    nxt[f"{m.name}.{st.name}{sfx}"] = out[st.name]
                for sig in m.logs:
                    logs[sig.name + sfx] = s.logs[sig.name]
        else:
            a = {s.name: L.get(acc, f"{m.name}.{s.name}") for s in m.state}
            s = MetricSignals(m.name, P=P, layout=P_layout, k=k, t=t, dt=dt, x_next=x_next)
            out = _checked(m, m.update(a, s), s)
            for st in m.state:
                nxt[f"{m.name}.{st.name}"] = out[st.name]
    init = []
    for m in metrics:
        init += [s.init for s in m.state for _ in (AXIS_SUFFIXES if m.per_axis else ("",))]
    log_names = [n for n, _ in metric_log_names(metrics)]
    f_init = ca.Function("acc_init", [], [ca.DM(init)], [], ["acc0"])
    f = ca.Function("metrics", [acc, k, y, r, y0, u, sat, alpha, x_next, P],
                    [ca.vertcat(*[nxt[n] for n in names]), ca.vertcat(*[logs[n] for n in log_names])],
                    ["acc", "k", "y", "r", "y0", "u", "sat", "alpha", "x_next", "P"],
                    ["acc_next", "logs"])
    return f_init, f


def _checked(m, out, s):
    """The accumulators ``update`` returned, checked against the metric's declarations."""
    if not isinstance(out, dict) or set(out) != {st.name for st in m.state}:
        got = sorted(out) if isinstance(out, dict) else type(out).__name__
        raise TwinrotorInputError(f"{describe(m)}: update must return {{state: value}} for exactly "
                                  f"its states {[st.name for st in m.state]}, got {got}")
    missing = [sig.name for sig in m.logs if sig.name not in s.logs]
    if missing:
        raise TwinrotorInputError(f"{describe(m)}: update does not log {', '.join(missing)}")
    return out


def _finalized(m, acc, run):
    res = m.finalize(acc, run)
    if not isinstance(res, dict) or set(res) != {o.name for o in m.outputs}:
        got = sorted(res) if isinstance(res, dict) else type(res).__name__
        raise TwinrotorInputError(f"{describe(m)}: finalize must return {{output: value}} for "
                                  f"exactly its outputs {[o.name for o in m.outputs]}, got {got}")
    return res


def finalize(metrics, acc, ref, y0, dt: float, n_steps: int, values=None) -> dict:
    """The flat metrics record of a final accumulator vector (module docstring).

    ``ref``, ``y0``: references and initial angles (rad); ``values``: parameter values by key
    (for metrics whose finalisation reads parameters). One run of :func:`finalize_many`, its
    values as Python scalars.
    """
    cols = finalize_many(metrics, np.asarray(acc, dtype=float).reshape(1, -1), [ref], [y0], dt,
                         n_steps, _OneRun(values or {}))
    return record_of(cols, 0)


def record_of(columns: dict, j: int) -> dict:
    """Row ``j`` of :func:`finalize_many`'s columns as a record of Python scalars (a NaN as
    ``math.nan`` itself, so that records of equal runs compare equal)."""
    out = {}
    for k, v in columns.items():
        x = v[j].item() if isinstance(v, np.ndarray) else v[j]
        out[k] = math.nan if isinstance(x, float) and x != x else x
    return out


def finalize_many(metrics, acc, ref, y0, dt, n_steps, values=None) -> dict:
    """The metrics records of many runs at once, as columns (a sweep's chunk).

    ``acc`` (n, accumulators): each run's final accumulators (:func:`metric_state_names`);
    ``ref``, ``y0`` (n, 2): references and initial angles (rad); ``dt``, ``n_steps``: scalars
    or (n,); ``values``: ``{key: (n,) array}`` of parameter values. Returns ``{key: column}``
    in the order of a record (:func:`finalize`): a float or bool array for a metric that is
    :attr:`Metric.batched` (one call for every run), a list for one that is not (a call per
    run). Row j is the record :func:`finalize` gives for run j, value for value.
    """
    names = metric_state_names(metrics)
    ref = np.asarray(ref, dtype=float).reshape(-1, 2)
    y0 = np.asarray(y0, dtype=float).reshape(-1, 2)
    n = len(ref)
    acc = np.asarray(acc, dtype=float).reshape(n, len(names))
    col = {nm: acc[:, i] for i, nm in enumerate(names)}
    dt = np.broadcast_to(np.asarray(dt, dtype=float), (n,))
    steps = np.broadcast_to(np.asarray(n_steps, dtype=float), (n,))
    values = values if values is not None else {}
    none = np.zeros(n, dtype=bool)

    def outputs(m, sfx, S, ax, skip):
        a = {s.name: col[f"{m.name}.{s.name}{sfx}"] for s in m.state}
        if m.batched:
            res = _finalized(m, a, RunInfo(dt, steps, S, values, ax))
            out = {}
            for o in m.outputs:
                v = np.broadcast_to(np.asarray(res[o.name], dtype=bool if o.boolean else float),
                                    (n,))
                out[o.name] = np.where(skip, False if o.boolean else math.nan, v)
            return out
        out = {o.name: [] for o in m.outputs}
        for j in range(n):
            if skip[j]:
                res = {o.name: (False if o.boolean else math.nan) for o in m.outputs}
            else:
                res = _finalized(m, {k: float(v[j]) for k, v in a.items()},
                                 RunInfo(float(dt[j]), int(steps[j]),
                                         None if S is None else float(S[j]), _Row(values, j), ax))
            for o in m.outputs:
                out[o.name].append(res[o.name])
        return out

    glob = {}
    for m in metrics:
        if not m.per_axis:
            glob.update(outputs(m, "", None, None, none))
    # the divergence metric decides (module docstring)
    diverged = (np.array([bool(v) for v in glob["diverged"]], dtype=bool) if "diverged" in glob
                else none)
    out = {}
    for i, (ax, sfx) in enumerate(zip(AXES, AXIS_SUFFIXES)):
        S = np.abs(ref[:, i] - y0[:, i])
        for m in metrics:
            if m.per_axis:
                for k, v in outputs(m, sfx, S, ax, diverged).items():
                    out[f"{ax}_{k}"] = v
    out.update(glob)
    if "diverged" in out:
        # the states stayed finite, but a metric overflowed (e.g. e^2 of a huge step): diverged
        bad = ~diverged & ~_finite_runs(metrics, out, n)
        if bad.any():
            for k, v in out.items():
                if isinstance(v, np.ndarray):
                    out[k] = np.where(bad, False if v.dtype == bool else math.nan, v)
                else:
                    out[k] = [(False if isinstance(x, (bool, np.bool_)) else math.nan) if b else x
                              for x, b in zip(v, bad)]
            out["diverged"] = _set_where(out["diverged"], bad, True)
            out["t_diverged"] = _set_where(out["t_diverged"], bad, steps * dt)
    return out


def _set_where(column, where, value):
    """``column`` (an array or a list) with ``value`` (a scalar or an array) where ``where``."""
    value = np.broadcast_to(value, where.shape)
    if isinstance(column, np.ndarray):
        return np.where(where, value, column).astype(column.dtype)
    return [value[j].item() if w else x for j, (x, w) in enumerate(zip(column, where))]


def _finite_runs(metrics, record, n) -> np.ndarray:
    """Per run, whether every number that a built-in metric put in ``record`` is finite
    (booleans and ``t_diverged`` aside; an optional output may be NaN). The built-in metrics
    are finite by definition, so a non-finite one is an overflow; a user's metric may mean
    something by inf ("never") and is left alone."""
    ok = np.ones(n, dtype=bool)
    for m in metrics:
        if not type(m).__module__.startswith("twinrotor.") or m.name == "divergence":
            continue
        for o in m.outputs:
            if o.boolean:
                continue
            optional = getattr(o, "optional", False)
            for k in ([f"{ax}_{o.name}" for ax in AXES] if m.per_axis else [o.name]):
                v = record.get(k)
                if v is None:
                    continue
                if isinstance(v, np.ndarray):
                    fin = np.isfinite(v)
                    ok &= fin | (np.isnan(v) if optional else False)
                else:
                    ok &= np.array([_finite(x, optional) for x in v], dtype=bool)
    return ok


def _finite(v, optional) -> bool:
    try:
        return math.isfinite(float(v)) or (optional and math.isnan(float(v)))
    except (TypeError, ValueError, OverflowError):
        return False


class _Row(Mapping):
    """Run ``j`` of ``{key: (n,) array}``, its values as floats (a metric that is not batched)."""

    def __init__(self, columns, j):
        self._c, self._j = columns, j

    def __getitem__(self, key):
        return float(self._c[key][self._j])

    def __iter__(self):
        return iter(self._c)

    def __len__(self):
        return len(self._c)


class _OneRun(Mapping):
    """``{key: value}`` of one run read as ``{key: (1,) array}`` (:func:`finalize`)."""

    def __init__(self, values):
        self._v = values

    def __getitem__(self, key):
        return np.asarray([self._v[key]], dtype=float)

    def __iter__(self):
        return iter(self._v)

    def __len__(self):
        return len(self._v)


def by_axis(record: dict) -> dict:
    """``{"pitch": {metric: value}, "yaw": {...}, **global}`` from a flat record."""
    out = {ax: {} for ax in AXES}
    for k, v in record.items():
        head, _, rest = k.partition("_")
        if head in AXES:
            out[head][rest] = v
        else:
            out[k] = v
    return out


_STEP_LAYOUT = Layout(["sim.dt", "sim.duration", "sim.settle_band", "sim.sse_window"])


def step_response_metrics(t, y, r, y0=(0.0, 0.0), settle_band: float = 0.02,
                          sse_window: float = 0.0) -> dict:
    """The step metrics of sampled responses given as arrays (e.g. of a linear model).

    ``t`` (N,) uniformly spaced from 0 (s); ``y`` (2, N) pitch and yaw (rad); ``r``, ``y0``
    references and initial angles (rad). Runs the registered per-axis step metrics
    (settling, peak, steady-state error, error integrals) over the samples; returns the flat
    record of those (``pitch_settling_time``, ...).
    """
    t = np.asarray(t, dtype=float)
    y = np.atleast_2d(np.asarray(y, dtype=float))
    if y.shape[0] != 2 or y.shape[1] != t.size or t.size < 3:
        raise ValueError(f"y must have shape (2, {t.size}), got {y.shape}")
    dt = float(t[1] - t[0])
    n = t.size
    ms = tuple(METRICS[nm] for nm in ("settling", "peak", "steady_state_error", "error_integrals"))
    f_init, f = metric_function(ms, _STEP_LAYOUT)
    F = f.mapaccum(n)
    zeros = np.zeros((2, n))
    P = [dt, n * dt, settle_band, sse_window]
    acc = np.array(F(f_init()["acc0"], np.arange(n), y, np.asarray(r, float), np.asarray(y0, float),
                     zeros, zeros, zeros, np.zeros((4, n)), P)[0])[:, -1]
    return finalize(ms, acc, r, y0, dt, n)
