"""Reference trajectories r(t) of the two axes, generated inside the symbolic loop.

A :class:`Reference` is a registered component (kind ``"reference"``) that gives, at sample k
(t = k dt), one axis's reference r (rad) and, where it can, its rate r_dot (rad/s) and
acceleration r_ddot (rad/s^2); the schemes read them as ``ctx.r``, ``ctx.r_dot``, ``ctx.r_ddot``
and the metrics as ``s.r``. A generator that gives r alone has rates 0. Each axis chooses its own
generator (``ref.kind_pitch``, ``ref.kind_yaw``); the choice is a build option of the loop, so a
loop contains only the generators it runs (a step loop is today's loop, operation for operation).

Parameters are per axis (``ref.amplitude_pitch``, ``ref.amplitude_yaw``), shared by the kinds
that use them. Built-in kinds:

- ``step`` (default): r = ``sim.ref_pitch`` / ``sim.ref_yaw`` from t = 0 (the start angle
  before it: the step of every earlier result, unchanged);
- ``steps``: the schedule ``ref.schedule_*`` of (time s, value rad) pairs: r is the start angle
  until the first time, then each value from its time on;
- ``square``: r = offset + A for the first half of each period, offset - A for the second,
  shifted by the phase (rad of the period): ``ref.amplitude_*``, ``ref.period_*``,
  ``ref.offset_*``, ``ref.phase_*``;
- ``sine``: r = offset + A sin(2 pi t / period + phase), with its rate and acceleration;
- ``chirp``: r = offset + A sin(phi(t)), instantaneous frequency from ``ref.f0_*`` to
  ``ref.f1_*`` (Hz) over ``ref.chirp_duration_*`` (s), linear or exponential in time
  (``ref.chirp_mode``); after that duration it goes on at f1;
- ``trapezoid``: the schedule's transitions (from the start angle to the first value at its
  time, then between values) as time-optimal profiles of rate at most ``ref.rate_max_*`` and
  acceleration at most ``ref.accel_max_*`` (trapezoidal rate, or triangular for short moves);
- ``min-jerk``: the schedule's transitions as minimum-jerk polynomials 10 s^3 - 15 s^4 + 6 s^5
  over ``ref.transition_time_*`` (s); both give r_dot and r_ddot;
- ``file``: a CSV ``t,r_theta,r_psi`` (s, rad; ``--reference-file``), linearly interpolated at
  the samples, rates by central differences of the interpolated samples (it runs in
  ``simulate``; a sweep needs a generator).

An empty schedule (the default) is one transition to ``sim.ref_*`` at t = 0, so ``trapezoid`` and
``min-jerk`` alone are a smoothed step. Schedules hold at most :data:`MAX_BREAKPOINTS` pairs.

A pitch reference outside +/- ``plant.theta_max`` is refused before the run, with the time at
which it leaves the range (:func:`check_reference`). A new kind is a subclass of
:class:`Reference` with its parameters and :meth:`Reference.value`, registered with
:func:`twinrotor.components.register` (or listed in ``COMPONENTS`` of a user's file); it reads
its own parameters and ``sim.*`` only.
"""

from __future__ import annotations

import functools
import math

import casadi as ca
import numpy as np

from twinrotor.components import (
    PARAMS, REFERENCES, Component, Param, axis_params, describe, generation, register,
    parse_quantity, register_params,
)
from twinrotor.errors import TwinrotorInputError
from twinrotor.layout import PARAM_SUFFIXES, Layout
from twinrotor.model.hardware import start_angle

__all__ = ["Reference", "ReferenceContext", "REFERENCES", "REF_BUILD", "MAX_BREAKPOINTS",
           "ScheduleParam", "reference_function", "reference_layout", "reference_vector",
           "reference_kinds", "check_reference", "reference_signal", "file_samples",
           "read_reference_file", "N_EXT_REF"]

#: The most (time, value) pairs a schedule holds (its slots are entries of ``P``).
MAX_BREAKPOINTS = 16
#: Rows the ``file`` kind adds to the loop's external input: r, r_dot, r_ddot of both axes.
N_EXT_REF = 6
_AXES = ("pitch", "yaw")
_PAD_T = 1e9  # the time of an unused schedule slot: after any run (sim.duration <= 1e6 s)


class Reference(Component):
    """A reference generator (see the module docstring).

    Set ``name``, ``description``, ``params`` (keys ``ref.*``; per-axis ones through
    :func:`~twinrotor.components.axis_params`), optionally ``state``; write :meth:`value`.
    ``external = True`` for a kind that reads the user's samples.
    """

    kind = "reference"
    external = False
    #: whether r jumps (a schedule of steps, a square wave): the loop then measures each
    #: transition (:class:`twinrotor.metrics.Transitions`)
    jumps = False

    def init(self, ctx: "ReferenceContext") -> None:
        """Set initial state values (``ctx.set``); default: the declared ``init``."""

    def value(self, ctx: "ReferenceContext"):
        """r (rad), or ``(r, r_dot, r_ddot)`` (rad, rad/s, rad/s^2), of ``ctx.axis`` at sample k;
        update the state (``ctx.update``)."""
        raise NotImplementedError


class ReferenceContext:
    """What a generator reads at sample k for one axis (symbolic).

    Attributes
    ----------
    axis : str
        ``"pitch"`` or ``"yaw"``.
    k, t, dt : SX
        Sample index, time k dt (s), sampling period (s).
    y0 : SX
        The axis's start angle (rad).
    ext : SX (3)
        The user's samples r, r_dot, r_ddot of this axis (kind ``file``).
    """

    def __init__(self, name, axis, k, dt, y0, ext, state, P, layout):
        self._name, self.axis, self.k, self.dt, self.y0, self.ext = name, axis, k, dt, y0, ext
        self.t = k * dt
        self._state, self._P, self._L = state, P, layout
        self.next, self.values = {}, {}

    def param(self, key):
        """The parameter ``key``; a per-axis stem (``ref.amplitude``) gives this axis's entry."""
        for k in (key + "_" + self.axis, key):
            if k in self._L:
                return self._L.get(self._P, k)
        raise TwinrotorInputError(f"reference {self._name!r} reads {key!r}, which it does not "
                                  "declare (a generator reads its own parameters and sim.*)")

    def state(self, name):
        """The current value of the generator's state ``name`` (this axis)."""
        return self._state[name]

    def update(self, name, value):
        """Set the next value of state ``name``."""
        if name not in self._state:
            raise TwinrotorInputError(f"reference {self._name!r} updates state {name!r}, which it "
                                      f"does not declare (declared: {', '.join(self._state) or 'none'})")
        self.next[name] = value

    def set(self, name, value):
        """Set the initial value of state ``name`` (in :meth:`Reference.init`)."""
        self.values[name] = value


# ------------------------------------------------------------------------------------------------
# the schedule: a parameter whose value is a list of (time, value) pairs
class ScheduleParam(Param):
    """A schedule of (time s, value rad) pairs: ``"0:0.1,5:0.3"`` (or ``"0:5deg,5:20deg"``) on the
    command line, an array
    of pairs in TOML; times strictly increasing from 0, values finite; at most
    :data:`MAX_BREAKPOINTS` pairs. Read by the loop through its slots (``ref.sched_t<i>_*``,
    ``ref.sched_v<i>_*``)."""

    def convert(self, raw):
        if isinstance(raw, str):
            text = raw.strip()
            if not text:
                return ()
            pairs = []
            for item in text.split(","):
                t, sep, v = item.partition(":")
                if not sep:
                    raise TwinrotorInputError(f"{self.key} = {raw!r}: write time:value pairs "
                                              "separated by commas (s:rad), e.g. 0:0.1,5:0.3")
                try:  # the value may carry a unit, 5:20deg (parse_quantity)
                    pairs.append((float(t), parse_quantity(self.key, v.strip(), "rad")))
                except ValueError as exc:
                    why = f" ({exc})" if isinstance(exc, TwinrotorInputError) else ""
                    raise TwinrotorInputError(f"{self.key}: {item.strip()!r} is not a time:value "
                                              f"pair of numbers (s:rad; the value may end in deg "
                                              f"or rad){why}") from None
            return tuple(pairs)
        try:
            pairs = tuple((float(t), float(v)) for t, v in raw)
        except (TypeError, ValueError):
            raise TwinrotorInputError(f"{self.key} = {str(raw)[:40]}: expected (time, value) "
                                      "pairs (s, rad)") from None
        return pairs

    def validate(self, value) -> None:
        if not isinstance(value, tuple):
            raise TwinrotorInputError(f"{self.key}: expected a schedule of (time, value) pairs")
        if len(value) > MAX_BREAKPOINTS:
            raise TwinrotorInputError(f"{self.key}: {len(value)} pairs; at most {MAX_BREAKPOINTS}")
        prev = -math.inf
        for i, (t, v) in enumerate(value):
            if not (math.isfinite(t) and math.isfinite(v)):
                raise TwinrotorInputError(f"{self.key}: pair {i + 1} ({t:g}, {v:g}) is not finite")
            if t < 0 or t > 1e6:
                raise TwinrotorInputError(f"{self.key}: pair {i + 1} has time {t:g} s; times lie "
                                          "in [0, 1e6] s")
            if abs(v) > 100.0:
                raise TwinrotorInputError(f"{self.key}: pair {i + 1} has value {v:g} rad; values "
                                          "lie in [-100, 100] rad")
            if not t > prev:
                raise TwinrotorInputError(f"{self.key}: times must increase strictly (pair "
                                          f"{i + 1} at {t:g} s follows {prev:g} s)")
            prev = t

    def range_text(self):
        return f"up to {MAX_BREAKPOINTS} time:value pairs (s:rad)"

    def _range_text(self):
        return ""

    def valid_choices(self):
        return None


def _schedule(config, axis):
    """``(times, increments, values)`` of the schedule of ``axis``, padded to
    :data:`MAX_BREAKPOINTS`: the increments from the start angle, the values (padding: the last
    value; the empty schedule: the step to ``sim.ref_*`` at 0)."""
    pairs = config.value(f"ref.schedule_{axis}") or ((0.0, config.value(f"sim.ref_{axis}")),)
    y0 = start_angle(config) if axis == "pitch" else config.value("sim.psi0")
    pad = MAX_BREAKPOINTS - len(pairs)
    t = [p[0] for p in pairs] + [_PAD_T] * pad
    vals = [y0] + [p[1] for p in pairs]
    inc = [b - a for a, b in zip(vals, vals[1:])] + [0.0] * pad
    return t, inc, vals[1:] + [vals[-1]] * pad


def _slot(i, axis, what):
    return f"ref.sched_{what}{i}_{axis}"


def _schedule_derived(what):
    """The schedule's slots: times and increments (``what`` = "d") or values ("v")."""
    from twinrotor.components import Derived

    j = {"t": 0, "d": 1, "v": 2}
    doc = {"t": ("s", "time"), "d": ("rad", "increment"), "v": ("rad", "value")}
    out = []
    for axis in _AXES:
        for i in range(MAX_BREAKPOINTS):
            for w in ("t", what):
                out.append(Derived(_slot(i, axis, w), doc[w][0], f"schedule {doc[w][1]} {i}, {axis}",
                                   _SLOT_FNS.setdefault((w, i, axis), functools.partial(
                                       lambda k, i, a, c: _schedule(c, a)[k][i], j[w], i, axis))))
    return tuple(out)


_SLOT_FNS: dict = {}  # one function per slot: derived entries declared twice must be the same


_SCHEDULE_PARAMS = tuple(
    ScheduleParam(f"ref.schedule{s}", (), "s:rad", f"setpoint schedule, {a}: (time, value) pairs "
                  "(empty: sim.ref_* at t = 0)", vector=False)
    for s, a in zip(PARAM_SUFFIXES, _AXES))
_SCHEDULE_DERIVED = _schedule_derived("d")


def _transitions(ctx):
    """``[(t_i, increment_i)]`` of the axis's schedule slots (SX)."""
    return [(ctx.param(f"ref.sched_t{i}"), ctx.param(f"ref.sched_d{i}"))
            for i in range(MAX_BREAKPOINTS)]


# ------------------------------------------------------------------------------------------------
# the built-in kinds
_AMP = axis_params("ref.amplitude", math.radians(10.0), "rad", "reference amplitude", lo=0.0,
                   hi=100.0)
_OFFSET = axis_params("ref.offset", 0.0, "rad", "reference offset (mean value)", lo=-100.0,
                      hi=100.0)
_PERIOD = axis_params("ref.period", 20.0, "s", "reference period", lo=1e-3, hi=1e6)
_PHASE = axis_params("ref.phase", 0.0, "rad", "reference phase (of the period's 2 pi)",
                     lo=-100.0, hi=100.0)


class Step(Reference):
    """r = sim.ref_* from t = 0."""

    name, description = "step", "a step to sim.ref_* at t = 0 (the paper's reference)"

    def value(self, ctx):
        return ctx.param(f"sim.ref_{ctx.axis}")


class Steps(Reference):
    """A schedule of setpoints."""

    name, description = "steps", "setpoints ref.schedule_*: (time, value) pairs"
    jumps = True
    params = _SCHEDULE_PARAMS
    derived = _schedule_derived("v")

    def value(self, ctx):
        r = ctx.y0  # each value exactly (a select, not a sum of increments)
        for i in range(MAX_BREAKPOINTS):
            r = ca.if_else(ctx.t >= ctx.param(f"ref.sched_t{i}"), ctx.param(f"ref.sched_v{i}"), r)
        return r


class Square(Reference):
    """A square wave."""

    name, description = "square", "offset +/- amplitude, each for half a period"
    jumps = True
    params = _AMP + _PERIOD + _OFFSET + _PHASE

    def value(self, ctx):
        x = ctx.t / ctx.param("ref.period") + ctx.param("ref.phase") / (2 * ca.pi)
        frac = x - ca.floor(x)
        a = ctx.param("ref.amplitude")
        return ctx.param("ref.offset") + ca.if_else(frac < 0.5, a, -a)


class Sine(Reference):
    """A sinusoid."""

    name, description = "sine", "offset + amplitude sin(2 pi t / period + phase)"
    params = _AMP + _PERIOD + _OFFSET + _PHASE

    def value(self, ctx):
        w = 2 * ca.pi / ctx.param("ref.period")
        ph = w * ctx.t + ctx.param("ref.phase")
        a = ctx.param("ref.amplitude")
        return (ctx.param("ref.offset") + a * ca.sin(ph), a * w * ca.cos(ph),
                -a * w * w * ca.sin(ph))


class Chirp(Reference):
    """A swept sine."""

    name, description = "chirp", "swept sine from ref.f0_* to ref.f1_* over ref.chirp_duration_*"
    params = (_AMP + _OFFSET
              + axis_params("ref.f0", 0.05, "Hz", "chirp start frequency", lo=1e-4, hi=500.0)
              + axis_params("ref.f1", 1.0, "Hz", "chirp end frequency", lo=1e-4, hi=500.0)
              + axis_params("ref.chirp_duration", 30.0, "s", "chirp sweep duration", lo=1e-3,
                            hi=1e6)
              + (Param("ref.chirp_mode", "linear", "-", "chirp frequency linear or exponential "
                       "(log) in time", choices=("linear", "log")),))

    def check(self, v):
        for a in _AXES:
            if v["ref.chirp_mode"] == "log" and v[f"ref.kind_{a}"] == "chirp" \
                    and v[f"ref.f0_{a}"] == v[f"ref.f1_{a}"]:
                raise TwinrotorInputError(f"ref.f0_{a} = ref.f1_{a}: a log chirp needs two "
                                          "frequencies (or use sine)")

    def value(self, ctx):
        f0, f1, T = ctx.param("ref.f0"), ctx.param("ref.f1"), ctx.param("ref.chirp_duration")
        t = ctx.t
        tc = ca.fmin(t, T)
        log = ctx.param("ref.chirp_mode") > 0.5
        # linear: f = f0 + (f1 - f0) t / T; log: f = f0 q^(t / T), q = f1 / f0
        lq = ca.log(f1 / f0)
        lq_safe = ca.if_else(ca.fabs(lq) > 1e-12, lq, 1.0)
        g = ca.exp(lq * tc / T)
        phi_lin = 2 * ca.pi * (f0 * tc + (f1 - f0) * tc * tc / (2 * T))
        phi_log = 2 * ca.pi * f0 * T * (g - 1) / lq_safe
        f_lin = f0 + (f1 - f0) * tc / T
        f_log = f0 * g
        df_lin, df_log = (f1 - f0) / T, f0 * g * lq / T
        during = t <= T
        phi_c = ca.if_else(log, phi_log, phi_lin)
        f = ca.if_else(log, f_log, f_lin)
        df = ca.if_else(during, ca.if_else(log, df_log, df_lin), 0)
        phi = phi_c + 2 * ca.pi * f * (t - tc)  # after T: on at f1 (f = f1 there)
        a = ctx.param("ref.amplitude")
        w, dw = 2 * ca.pi * f, 2 * ca.pi * df
        return (ctx.param("ref.offset") + a * ca.sin(phi), a * w * ca.cos(phi),
                -a * w * w * ca.sin(phi) + a * dw * ca.cos(phi))


class Trapezoid(Reference):
    """Rate- and acceleration-limited transitions between the schedule's setpoints."""

    name, description = "trapezoid", "schedule transitions limited in rate and acceleration"
    params = (_SCHEDULE_PARAMS
              + axis_params("ref.rate_max", math.radians(20.0), "rad/s", "largest reference rate",
                            lo=1e-6, hi=1e3)
              + axis_params("ref.accel_max", math.radians(40.0), "rad/s^2",
                            "largest reference acceleration", lo=1e-6, hi=1e5))
    derived = _SCHEDULE_DERIVED

    def check(self, v):
        for a in _AXES:
            if v[f"ref.kind_{a}"] != "trapezoid":
                continue
            vm, am = v[f"ref.rate_max_{a}"], v[f"ref.accel_max_{a}"]
            pairs = v[f"ref.schedule_{a}"] or ((0.0, v[f"sim.ref_{a}"]),)
            vals = [v["sim.theta0"] if a == "pitch" else v["sim.psi0"]] + [p[1] for p in pairs]
            for i in range(len(pairs) - 1):
                T = _trapezoid_duration(abs(vals[i + 1] - vals[i]), vm, am)
                if pairs[i][0] + T > pairs[i + 1][0] + 1e-12:
                    raise TwinrotorInputError(
                        f"ref.schedule_{a}: the move at {pairs[i][0]:g} s takes {T:.4g} s at "
                        f"ref.rate_max_{a} and ref.accel_max_{a}, past the next setpoint at "
                        f"{pairs[i + 1][0]:g} s; space the setpoints or raise the limits")

    def value(self, ctx):
        vm, am = ctx.param("ref.rate_max"), ctx.param("ref.accel_max")
        r, rd, rdd = ctx.y0, ca.SX(0), ca.SX(0)
        for ti, di in _transitions(ctx):
            D = ca.fabs(di)
            full = D >= vm * vm / am
            ta = ca.if_else(full, vm / am, ca.sqrt(D / am))
            vp = am * ta
            tc = ca.if_else(full, D / vm - vm / am, 0)
            T = 2 * ta + tc
            tau = ctx.t - ti
            pos = ca.if_else(tau <= 0, 0, ca.if_else(
                tau < ta, 0.5 * am * tau * tau, ca.if_else(
                    tau < ta + tc, 0.5 * am * ta * ta + vp * (tau - ta), ca.if_else(
                        tau < T, D - 0.5 * am * (T - tau) * (T - tau), D))))
            vel = ca.if_else(tau <= 0, 0, ca.if_else(
                tau < ta, am * tau, ca.if_else(tau < ta + tc, vp, ca.if_else(
                    tau < T, am * (T - tau), 0))))
            acc = ca.if_else(tau <= 0, 0, ca.if_else(
                tau < ta, am, ca.if_else(tau < ta + tc, 0, ca.if_else(tau < T, -am, 0))))
            sgn = ca.sign(di)
            r, rd, rdd = r + sgn * pos, rd + sgn * vel, rdd + sgn * acc
        return r, rd, rdd


def _trapezoid_duration(D, vm, am):
    """The duration (s) of a trapezoid move of distance D (rad)."""
    if D >= vm * vm / am:
        return D / vm + vm / am
    return 2 * math.sqrt(D / am)


class MinJerk(Reference):
    """Minimum-jerk transitions between the schedule's setpoints."""

    name, description = "min-jerk", "schedule transitions as minimum-jerk polynomials"
    params = (_SCHEDULE_PARAMS
              + axis_params("ref.transition_time", 2.0, "s", "duration of a min-jerk transition",
                            lo=1e-3, hi=1e6))
    derived = _SCHEDULE_DERIVED

    def check(self, v):
        for a in _AXES:
            if v[f"ref.kind_{a}"] != "min-jerk":
                continue
            T = v[f"ref.transition_time_{a}"]
            times = [p[0] for p in v[f"ref.schedule_{a}"]]
            for t0, t1 in zip(times, times[1:]):
                if t1 - t0 < T:
                    raise TwinrotorInputError(
                        f"ref.schedule_{a}: setpoints at {t0:g} s and {t1:g} s are closer than "
                        f"ref.transition_time_{a} = {T:g} s")

    def value(self, ctx):
        T = ctx.param("ref.transition_time")
        r, rd, rdd = ctx.y0, ca.SX(0), ca.SX(0)
        for ti, di in _transitions(ctx):
            s = ca.fmin(ca.fmax((ctx.t - ti) / T, 0), 1)
            inside = ca.logic_and(ctx.t > ti, ctx.t < ti + T)
            s2 = s * s
            r = r + di * s2 * s * (10 - 15 * s + 6 * s2)
            rd = rd + ca.if_else(inside, di * 30 * s2 * (1 - 2 * s + s2) / T, 0)
            rdd = rdd + ca.if_else(inside, di * 60 * s * (1 - 3 * s + 2 * s2) / (T * T), 0)
        return r, rd, rdd


class FileReference(Reference):
    """The user's samples."""

    name, description = "file", "a CSV t,r_theta,r_psi (--reference-file), interpolated"
    external = True
    jumps = True

    def value(self, ctx):
        return ctx.ext[0], ctx.ext[1], ctx.ext[2]


#: The build options of the reference: the generator of each axis.
REF_BUILD = ("ref.kind_pitch", "ref.kind_yaw")
_KIND_PARAMS = tuple(
    Param(f"ref.kind{s}", "step", "-", f"reference generator, {a}", choices=REFERENCES.names,
          build=True)
    for s, a in zip(PARAM_SUFFIXES, _AXES))
register_params(_KIND_PARAMS)
for _r in (Step(), Steps(), Square(), Sine(), Chirp(), Trapezoid(), MinJerk(), FileReference()):
    register(_r)


# ------------------------------------------------------------------------------------------------
def reference_kinds(build) -> tuple:
    """The generators ``(pitch, yaw)`` of a build (a mapping with ``ref.kind_*``)."""
    return tuple(REFERENCES[dict(build).get(k, "step")] for k in REF_BUILD)


def _layout_keys(kinds):
    keys = ["sim.dt", "sim.ref_pitch", "sim.ref_yaw", "sim.theta0", "sim.psi0", "sim.duration"]
    for g in kinds:
        for p in tuple(g.params) + tuple(g.derived):
            if getattr(p, "vector", True) and not getattr(p, "build", False) and p.key not in keys:
                keys.append(p.key)
    return keys


def reference_layout(kinds) -> Layout:
    """The entries of ``P`` the generators ``kinds`` read (a sub-layout of the loop's ``P``)."""
    return Layout(_layout_keys(kinds))


def reference_state_names(kinds) -> tuple:
    """The reference block's state: ``<kind>.<state>_<axis>`` for each axis's generator."""
    return tuple(f"{g.name}.{s.name}_{a}" for g, a in zip(kinds, _AXES) for s in g.state)


def reference_function(kinds) -> tuple[ca.Function, ca.Function]:
    """``(ref_init(Pr) -> rs0, ref(k, rs, ext, Pr) -> (r, r_rate, rs_next))`` for the
    generators ``kinds`` = (pitch, yaw).

    ``Pr`` is laid out as :func:`reference_layout`; ``ext`` the user's samples (r, r_dot, r_ddot
    of pitch, then yaw: :data:`N_EXT_REF`); ``r`` (2, rad), ``r_rate`` = [r_dot (2, rad/s),
    r_ddot (2, rad/s^2)].
    """
    L = reference_layout(kinds)
    names = reference_state_names(kinds)
    S = Layout(names)
    k, rs = ca.SX.sym("k"), ca.SX.sym("rs", len(names))
    ext, Pr = ca.SX.sym("ext", N_EXT_REF), ca.SX.sym("P", len(L))
    dt = L.get(Pr, "sim.dt")
    r, rd, rdd, nxt, init = [], [], [], {}, {}
    for i, (g, axis) in enumerate(zip(kinds, _AXES)):
        own = {s.name: S.get(rs, f"{g.name}.{s.name}_{axis}") for s in g.state}
        y0 = L.get(Pr, "sim.theta0" if axis == "pitch" else "sim.psi0")
        e = ca.vertcat(ext[i], ext[2 + i], ext[4 + i])
        ctx = ReferenceContext(g.name, axis, k, dt, y0, e, own, Pr, L)
        out = _call(g, lambda: g.value(ctx))
        if not isinstance(out, (tuple, list)):
            out = (out, 0, 0)
        if len(out) != 3 or any(ca.SX(o).numel() != 1 for o in out):
            raise TwinrotorInputError(f"{describe(g)}: value must return r or (r, r_dot, r_ddot), "
                                      "one value each")
        r.append(ca.SX(out[0]))
        rd.append(ca.SX(out[1]))
        rdd.append(ca.SX(out[2]))
        for s in g.state:
            nxt[f"{g.name}.{s.name}_{axis}"] = ctx.next.get(s.name, own[s.name])
        ictx = ReferenceContext(g.name, axis, ca.SX(0), dt, y0, ca.SX.zeros(3), dict(own), Pr, L)
        _call(g, lambda: g.init(ictx))
        for s in g.state:
            init[f"{g.name}.{s.name}_{axis}"] = ictx.values.get(s.name, s.init)
    rs_next = ca.vertcat(*[nxt[n] for n in names]) if names else ca.SX(0, 1)
    rs0 = ca.vertcat(*[ca.SX(init[n]) for n in names]) if names else ca.SX(0, 1)
    f_init = ca.Function("ref_init", [Pr], [rs0], ["P"], ["rs0"])
    f = ca.Function("ref", [k, rs, ext, Pr], [ca.vertcat(*r), ca.vertcat(*rd, *rdd), rs_next],
                    ["k", "rs", "ext", "P"], ["r", "r_rate", "rs_next"])
    return f_init, f


def _call(g, fn):
    try:
        return fn()
    except TwinrotorInputError as exc:
        raise TwinrotorInputError(f"{describe(g)}: {exc}" if getattr(g, "source", None)
                                  else str(exc)) from None
    except Exception as exc:
        src = getattr(g, "source", None)
        if src is None:
            raise
        import traceback

        hit = [f for f in traceback.extract_tb(exc.__traceback__) if f.filename == src]
        where = f", line {hit[-1].lineno}" if hit else ""
        raise TwinrotorInputError(f"{src}{where}: {type(exc).__name__}: {exc}") from None


def reference_vector(config, kinds) -> np.ndarray:
    """``Pr`` of ``config`` (layout :func:`reference_layout`), as the loop's ``P`` holds it."""
    out = []
    for key in reference_layout(kinds).names:
        if key == "sim.theta0":
            out.append(start_angle(config))
        elif key in PARAMS.derived:
            out.append(PARAMS.derived[key].fn(config))
        else:
            out.append(PARAMS[key].as_vector_value(config.value(key)))
    return np.array(out, dtype=float)


@functools.lru_cache(maxsize=16)
def _evaluator(kind_names, gen, n):
    kinds = tuple(REFERENCES[k] for k in kind_names)
    f_init, f = reference_function(kinds)
    rs, k = ca.SX.sym("rs", f.sparsity_in(1)), ca.SX.sym("k")
    ext, Pr = ca.SX.sym("ext", N_EXT_REF), ca.SX.sym("P", f.sparsity_in(3))
    r, rr, rs_next = f(k, rs, ext, Pr)
    g = ca.Function("ref_acc", [rs, k, ext, Pr], [rs_next, ca.vertcat(r, rr)])
    return f_init, g.mapaccum("ref_block", n, [0], [0])


def reference_signal(config, ext=None) -> np.ndarray:
    """The references of ``config`` at every sample: array (6, N) of r (2), r_dot (2), r_ddot (2)
    (rad, rad/s, rad/s^2). ``ext``: the ``file`` kind's samples (6, N)."""
    kinds = reference_kinds({k: config.value(k) for k in REF_BUILD})
    names = tuple(g.name for g in kinds)
    n = config.n_steps
    block = 1000
    Pr = reference_vector(config, kinds)
    f_init, F = _evaluator(names, generation(), block)
    rs = np.array(f_init(Pr)).ravel()
    out = np.empty((6, n))
    done = 0
    while done < n:
        b = min(block, n - done)
        ks = np.arange(done, done + block, dtype=float)
        e = np.zeros((N_EXT_REF, block))
        if ext is not None:
            e[:, :b] = ext[:, done:done + b]
        rs_all, vals = F(rs, ks[None, :], e, Pr)
        vals = np.asarray(vals)
        out[:, done:done + b] = vals[:, :b]
        rs = np.asarray(rs_all)[:, b - 1] if rs.size else rs
        done += b
    return out


def file_samples(t, values, n: int, dt: float, where: str = "reference") -> np.ndarray:
    """The ``file`` kind's input (:data:`N_EXT_REF` x n): ``values`` (m x 2: pitch, yaw, rad)
    given at times ``t`` (m, s) interpolated linearly at the samples k dt, k < n, and their rates
    and accelerations by central differences (one-sided at the ends, ``numpy.gradient``).
    ``t`` must increase strictly, all finite, and cover [0, (n - 1) dt]."""
    t = np.asarray(t, dtype=float).ravel()
    v = np.asarray(values, dtype=float)
    if v.ndim != 2 or v.shape[1] != 2 or v.shape[0] != t.size:
        raise TwinrotorInputError(f"{where}: expected columns t, r_theta, r_psi (s, rad), got "
                                  f"{t.size} times and values of shape {v.shape}")
    if t.size < 2:
        raise TwinrotorInputError(f"{where}: needs at least 2 rows, has {t.size}")
    finite = np.isfinite(t) & np.all(np.isfinite(v), axis=1)
    if not finite.all():
        raise TwinrotorInputError(f"{where}: row {int(np.argmin(finite)) + 1} is not finite")
    back = np.diff(t) <= 0
    if back.any():
        i = int(np.argmax(back))
        raise TwinrotorInputError(f"{where}: time must increase strictly (row {i + 2}, t = "
                                  f"{t[i + 1]:g} s, follows t = {t[i]:g} s)")
    t_end = (n - 1) * dt
    if t[0] > 1e-12 or t[-1] < t_end - 1e-9:
        raise TwinrotorInputError(f"{where}: covers {t[0]:g} to {t[-1]:g} s; the run needs 0 to "
                                  f"{t_end:g} s (sim.duration - sim.dt)")
    ts = np.arange(n) * dt
    r = np.vstack([np.interp(ts, t, v[:, 0]), np.interp(ts, t, v[:, 1])])
    rd = np.gradient(r, dt, axis=1) if n > 1 else np.zeros_like(r)
    rdd = np.gradient(rd, dt, axis=1) if n > 1 else np.zeros_like(r)
    return np.ascontiguousarray(np.vstack([r, rd, rdd]))


def read_reference_file(path, n: int, dt: float, columns=None, rows=None) -> np.ndarray:
    """The ``file`` kind's input (:func:`file_samples`) of a file ``t, r_theta, r_psi`` (s, rad;
    ``ref_theta``, ``ref_psi`` as ``simulate --out`` writes them; other columns ignored), read by
    the one log reader :func:`twinrotor.logfile.read_signals` (CSV, Parquet, .mat; ``columns``
    and ``rows`` as ``--columns``, ``--rows``; units honoured: ``r_theta [deg]`` is converted to
    rad), then interpolated at the run's n samples of dt."""
    from twinrotor.logfile import parse_columns, read_signals

    need = ("t", "r_theta", "r_psi")
    if isinstance(columns, str):
        columns = parse_columns(columns, need)
    if isinstance(rows, str):
        rows = [r.strip() for r in rows.split(",") if r.strip()]
    sig = read_signals(path, columns, rows, need=need, default_rows=need,
                       aliases={"r_theta": ("r_theta", "ref_theta"), "r_psi": ("r_psi", "ref_psi")},
                       kinds={"t": "time", "r_theta": "angle", "r_psi": "angle"},
                       what="reference file")
    values = np.column_stack([sig["r_theta"], sig["r_psi"]])
    return file_samples(sig["t"], values, n, dt, where=f"reference file {path}")


def check_reference(config, ext=None) -> None:
    """Refuse a pitch reference that leaves +/- ``plant.theta_max``, naming the time at which it
    first does (and a reference that is not finite)."""
    names = tuple(config.value(k) for k in REF_BUILD)
    if all(k == "step" for k in names):
        return  # sim.ref_pitch is checked with the other settings
    if ext is None and any(REFERENCES[k].external for k in names):
        return  # the user's samples are checked where they are given (simulate)
    key = None
    if ext is None:
        key = (names, generation(), reference_vector(config, reference_kinds(
            dict(zip(REF_BUILD, names)))).tobytes(), config.n_steps, config.true_plant().theta_max)
        if key in _CHECKED:
            return
    _check_signal(config, reference_signal(config, ext))
    if key is not None:
        if len(_CHECKED) > 4096:
            _CHECKED.clear()
        _CHECKED.add(key)


_CHECKED: set = set()


def _check_signal(config, sig):
    dt = config.value("sim.dt")
    bad = ~np.all(np.isfinite(sig), axis=0)
    if bad.any():
        i = int(np.argmax(bad))
        raise TwinrotorInputError(f"the reference is not finite at t = {i * dt:.6g} s")
    lim = config.true_plant().theta_max
    out = np.abs(sig[0]) > lim * (1 + 1e-12)
    if out.any():
        i = int(np.argmax(out))
        raise TwinrotorInputError(
            f"the pitch reference ({config.value('ref.kind_pitch')}) leaves the pitch range "
            f"+/-{math.degrees(lim):.4g} deg (plant.theta_max) at t = {i * dt:.6g} s, where it is "
            f"{math.degrees(sig[0, i]):.4g} deg; change ref.amplitude_pitch, ref.offset_pitch or "
            "ref.schedule_pitch")
