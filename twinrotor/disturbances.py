"""External disturbance torques (section 4.1), generated inside the symbolic loop.

Every registered :class:`Disturbance` is a signal s(t) injected as a torque d = gain * s on each
axis (N m), with one gain per axis (``disturbance.gain_pitch``, ``disturbance.gain_yaw``;
``disturbance.gain`` > 0 sets both). The paper states the amplitudes in "rad", which cannot be a
torque, hence the explicit gains; their defaults are the least-squares fit of
``twinrotor reproduce`` to the paper's PID rows of Tables 5 and 6 (0.0761 and 0.0626 N m, rounded
to 0.076 and 0.063). ``disturbance.smoothing`` > 0 passes s(t) through a first-order lag of that
time constant (backward Euler at dt) before injection, so that pulse edges and random jumps
become finite torque rates; 0 (default) injects s(t) as it is.

Built-in kinds (``disturbance.kind``):

- ``none``;
- ``sine``: s = A sin(2 pi f t), A = 5, f = 0.08 Hz;
- ``pulse``: s = A while t >= delay and ((t - delay) mod period) < width * period, else 0;
  A = 10, period 2 s, width 30 %, delay 1 s (a Simulink Pulse Generator);
- ``random``: uniform on [low, high] = [-10, 10], a new value every ``hold`` seconds (0.1 s by
  default, a Uniform Random Number block with that sample time), the same value on both axes;
- ``array``: a user signal, one value (or one per axis) per sample.

The random values come from a MINSTD generator (s <- 16807 s mod (2^31 - 1)) written with exact
double arithmetic (floor-based modulo), so the VM, the generated C and integer arithmetic give
the same stream, with no per-scenario noise arrays.

A new kind is a subclass of :class:`Disturbance` with its parameters (keys
``disturbance.<name>``) and state, registered with :func:`twinrotor.components.register`. Every
registered kind is in every closed loop, selected at run time by the index of
``disturbance.kind`` (one compiled library serves a sweep over kinds).
"""

from __future__ import annotations

import casadi as ca

from twinrotor.components import (
    DISTURBANCES, Component, Derived, Param, State, describe, register, register_params,
)
from twinrotor.errors import TwinrotorInputError
from twinrotor.layout import Layout

__all__ = ["Disturbance", "DisturbanceContext", "INJECTION_PARAMS", "INJECTION_STATE",
           "DISTURBANCES", "disturbance_function", "disturbance_state_names", "seed_state"]

_M = 2147483647.0  # 2^31 - 1
_A = 16807.0


def seed_state(seed: int) -> int:
    """The initial state in [1, 2^31 - 2] of the MINSTD generator for a seed."""
    m = 2147483647
    return int((int(seed) * 2654435761 + 12345) % (m - 1)) + 1


class Disturbance(Component):
    """A disturbance signal: its declared parameters and state, and the torques of one sample
    (the module docstring is the contract).

    Set ``name``, ``description``, ``params`` (keys ``disturbance.*``), ``state``; write
    :meth:`signal`. ``external = True`` for a kind that reads the user's signal.

    Examples
    --------
    A constant torque on pitch, registered from a plug-in file (``COMPONENTS = [Step()]``):

    >>> import twinrotor as tr
    >>> class Step(tr.Disturbance):
    ...     name, description = "const-demo", "a constant pitch torque"
    ...     params = (tr.Param("disturbance.const", 0.05, "N m", "the torque", lo=-1, hi=1),)
    ...     def signal(self, ctx):
    ...         return ctx.param("disturbance.const"), 0 * ctx.t
    """

    kind = "disturbance"
    external = False

    def init(self, ctx: "DisturbanceContext") -> None:
        """Set initial state values (``ctx.set``); default: the declared ``init``."""

    def signal(self, ctx: "DisturbanceContext"):
        """s at sample k: one value (both axes) or two (pitch, yaw); update the state."""
        raise NotImplementedError


class DisturbanceContext:
    """What a disturbance reads at sample k (symbolic).

    Attributes
    ----------
    k, t, dt : SX
        Sample index, time (s), sampling period (s).
    w_ext : SX (2)
        The user's signal at this sample (kind ``array``).
    """

    def __init__(self, name, k, dt, w_ext, state, P, layout):
        self._name, self.k, self.dt, self.w_ext = name, k, dt, w_ext
        self.t = k * dt
        self._state, self._P, self._L = state, P, layout
        self.next = {}
        self.values = {}

    def param(self, key):
        """The parameter ``key`` (SX)."""
        if key not in self._L:
            raise TwinrotorInputError(f"disturbance {self._name!r} reads {key!r}, which it does not declare")
        return self._L.get(self._P, key)

    def state(self, name):
        """The current value of the disturbance's state ``name``."""
        return self._state[name]

    def update(self, name, value):
        """Set the next value of state ``name``."""
        if name not in self._state:
            raise TwinrotorInputError(f"disturbance {self._name!r} updates state {name!r}, which it "
                                      f"does not declare (declared: {', '.join(self._state) or 'none'})")
        self.next[name] = value

    def set(self, name, value):
        """Set the initial value of state ``name`` (in :meth:`Disturbance.init`)."""
        self.values[name] = value

    def state_names(self):
        return tuple(self._state)


def _check_injection(v):
    if v["disturbance.kind"] == "random" and not v["disturbance.random_hold"] >= v["sim.dt"]:
        raise TwinrotorInputError(
            f"disturbance.random_hold = {v['disturbance.random_hold']} s: must be at least "
            f"sim.dt = {v['sim.dt']} s")


def _gain(axis):
    return lambda c: c.value("disturbance.gain") if c.value("disturbance.gain") > 0 \
        else c.value(f"disturbance.gain_{axis}")


#: The injection's parameters (every kind is scaled by these gains).
INJECTION_PARAMS = (
    Param("disturbance.kind", "none", "-", "disturbance signal", choices=DISTURBANCES.names),
    Param("disturbance.gain", 0.0, "N m", "injection gain for both axes (0 = use gain_pitch, "
          "gain_yaw)", lo=0.0, hi=1e3, vector=False),
    Param("disturbance.gain_pitch", 0.076, "N m", "injection gain on pitch, per unit of the "
          "signal (fitted to the paper's PID rows)", lo=0.0, hi=1e3, vector=False),
    Param("disturbance.gain_yaw", 0.063, "N m", "injection gain on yaw, per unit of the signal "
          "(fitted to the paper's PID rows)", lo=0.0, hi=1e3, vector=False),
    Param("disturbance.smoothing", 0.0, "s", "time constant of a first-order lag on the signal "
          "(0 = none)", lo=0.0, hi=100.0),
)
INJECTION_DERIVED = (
    Derived("disturbance.torque_gain_pitch", "N m", "injection gain in use, pitch", _gain("pitch")),
    Derived("disturbance.torque_gain_yaw", "N m", "injection gain in use, yaw", _gain("yaw")),
)
#: The injection's state: the (smoothed) signal on the two axes.
INJECTION_STATE = (State("s_theta", "-", "injected signal, pitch"),
                   State("s_psi", "-", "injected signal, yaw"))
register_params(INJECTION_PARAMS, INJECTION_DERIVED, check=_check_injection)


class NoDisturbance(Disturbance):
    """No disturbance."""

    name, description = "none", "no disturbance"

    def signal(self, ctx):
        return ca.SX(0)


class Sine(Disturbance):
    """s = A sin(2 pi f t)."""

    name, description = "sine", "s = A sin(2 pi f t) (section 4.1: A = 5, f = 0.08 Hz)"
    params = (Param("disturbance.sine_amplitude", 5.0, "-", "sine amplitude (the paper's '5 rad')",
                    lo=-1e6, hi=1e6),
              Param("disturbance.sine_frequency", 0.08, "Hz", "sine frequency", lo=0.0, lo_open=True,
                    hi=1e3))

    def signal(self, ctx):
        return ctx.param("disturbance.sine_amplitude") * ca.sin(
            2 * ca.pi * ctx.param("disturbance.sine_frequency") * ctx.t)


class Pulse(Disturbance):
    """A pulse train (a Simulink Pulse Generator)."""

    name, description = "pulse", "pulses of A every period, width x period long, from delay"
    params = (Param("disturbance.pulse_amplitude", 10.0, "-", "pulse amplitude (the paper's '10 rad')",
                    lo=-1e6, hi=1e6),
              Param("disturbance.pulse_period", 2.0, "s", "pulse period", lo=1e-6, hi=1e6),
              Param("disturbance.pulse_width", 0.3, "-", "pulse width, fraction of the period",
                    lo=0.0, hi=1.0, lo_open=True, hi_open=True),
              Param("disturbance.pulse_delay", 1.0, "s", "time of the first pulse", lo=0.0,
                    hi=1e6))

    def signal(self, ctx):
        t = ctx.t
        pd = ctx.param("disturbance.pulse_delay")
        phase = (t - pd) / ctx.param("disturbance.pulse_period")
        frac = phase - ca.floor(phase)  # exact floor-based modulo (fmod is slow and no better)
        return ca.if_else(ca.logic_and(t >= pd, frac < ctx.param("disturbance.pulse_width")),
                          ctx.param("disturbance.pulse_amplitude"), 0)


class Random(Disturbance):
    """Uniform random values held over ``random_hold`` (MINSTD generator)."""

    name, description = "random", "uniform random values on [low, high], held for random_hold"
    params = (Param("disturbance.random_low", -10.0, "-", "lower bound of the uniform random signal",
                    lo=-1e6, hi=1e6),
              Param("disturbance.random_high", 10.0, "-", "upper bound of the uniform random signal",
                    lo=-1e6, hi=1e6),
              Param("disturbance.random_hold", 0.1, "s", "hold time of each random value",
                    lo=0.0, lo_open=True, hi=1e6),
              Param("disturbance.seed", 0, "-", "seed of the random signal", integer=True, lo=0,
                    hi=2 ** 31 - 2, vector=False, why="a seed of the MINSTD generator"))
    derived = (Derived("disturbance.seed_state", "-", "initial MINSTD state of the seed",
                       lambda c: float(seed_state(c.value("disturbance.seed")))),)
    state = (State("rng_state", "-", "MINSTD generator state"),
             State("rng_value", "-", "current random value"))

    def init(self, ctx):
        ctx.set("rng_state", ctx.param("disturbance.seed_state"))

    def signal(self, ctx):
        k, dt = ctx.k, ctx.dt
        n_hold = ca.floor(ctx.param("disturbance.random_hold") / dt + 0.5)
        new = (k - n_hold * ca.floor(k / n_hold)) == 0
        s_next = _minstd(ctx.state("rng_state"))
        lo, hi = ctx.param("disturbance.random_low"), ctx.param("disturbance.random_high")
        value = ca.if_else(new, lo + (hi - lo) * (s_next - 1) / (_M - 2), ctx.state("rng_value"))
        ctx.update("rng_state", ca.if_else(new, s_next, ctx.state("rng_state")))
        ctx.update("rng_value", value)
        return value

    def check(self, v):
        if not v["disturbance.random_high"] > v["disturbance.random_low"]:
            raise TwinrotorInputError("disturbance.random_high must exceed disturbance.random_low")


class UserArray(Disturbance):
    """The user's signal, one value (or one per axis) per sample."""

    name, description = "array", "a user signal (--disturbance-file, or simulate(disturbance=...))"
    external = True

    def signal(self, ctx):
        return ctx.w_ext


for _d in (NoDisturbance(), Sine(), Pulse(), Random(), UserArray()):
    register(_d)


def disturbance_state_names(kinds) -> tuple[str, ...]:
    """The disturbance block's state names for the kinds ``kinds`` (in order)."""
    return tuple(s.name for s in INJECTION_STATE) + tuple(
        f"{d.name}.{s.name}" for d in kinds for s in d.state)


def disturbance_function(kinds, P_layout: Layout) -> tuple[ca.Function, ca.Function]:
    """``(dist_init(P) -> ds0, dist(k, ds, w_ext, P) -> (d, ds_next, s))`` for ``kinds``.

    ``ds`` is laid out as :func:`disturbance_state_names`; ``d`` the torques (N m), ``s`` the
    injected (smoothed) signal per axis. The kind runs by the index of ``disturbance.kind`` in
    ``kinds``.
    """
    names = disturbance_state_names(kinds)
    L = Layout(names)
    k, w_ext = ca.SX.sym("k"), ca.SX.sym("w_ext", 2)
    ds, P = ca.SX.sym("ds", len(names)), ca.SX.sym("P", len(P_layout))
    dt = P_layout.get(P, "sim.dt")
    code = P_layout.get(P, "disturbance.kind")
    sig, nxt, init = ca.SX.zeros(2), {}, {}
    signals = []
    for d in kinds:
        own = {s.name: L.get(ds, f"{d.name}.{s.name}") for s in d.state}
        ctx = DisturbanceContext(d.name, k, dt, w_ext, own, P, P_layout)
        try:
            s_d = ca.SX(d.signal(ctx))
        except TwinrotorInputError as exc:
            raise TwinrotorInputError(f"{describe(d)}: {exc}" if getattr(d, "source", None)
                                      else str(exc)) from None
        if s_d.numel() == 1:
            s_d = ca.vertcat(s_d, s_d)
        if s_d.numel() != 2:
            raise TwinrotorInputError(f"{describe(d)}: signal must be 1 or 2 values, "
                                      f"got shape {s_d.shape}")
        signals.append(s_d)
        for s in d.state:
            nxt[f"{d.name}.{s.name}"] = ctx.next.get(s.name, own[s.name])
        ictx = DisturbanceContext(d.name, ca.SX(0), dt, ca.SX.zeros(2), dict(own), P, P_layout)
        d.init(ictx)
        for s in d.state:
            init[f"{d.name}.{s.name}"] = ictx.values.get(s.name, s.init)
    for i in reversed(range(len(kinds))):
        sig = ca.if_else(code == i, signals[i], sig)
    prev = L.sub(ds, ["s_theta", "s_psi"])
    tau = P_layout.get(P, "disturbance.smoothing")
    smooth = prev + (dt / (tau + dt)) * (sig - prev)
    gains = P_layout.sub(P, ["disturbance.torque_gain_pitch", "disturbance.torque_gain_yaw"])
    d_out = gains * smooth
    nxt["s_theta"], nxt["s_psi"] = smooth[0], smooth[1]
    init["s_theta"] = init["s_psi"] = 0.0
    f_init = ca.Function("dist_init", [P], [ca.vertcat(*[init[n] for n in names])], ["P"], ["ds0"])
    f = ca.Function("dist", [k, ds, w_ext, P], [d_out, ca.vertcat(*[nxt[n] for n in names]), smooth],
                    ["k", "ds", "w_ext", "P"], ["d", "ds_next", "s"])
    return f_init, f


def _minstd(s):
    x = _A * s  # < 2^46: exact in double
    return x - _M * ca.floor(x / _M)
