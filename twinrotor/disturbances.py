"""External disturbance signals of section 4.1, generated inside the symbolic loop.

Every kind is a signal s(t) injected as a torque d = gain * s on each axis (N m), with one gain per
axis (:class:`twinrotor.params.DisturbanceParams`). The paper states the amplitudes in "rad",
which cannot be a torque, hence the explicit gains.

- ``sine``: s = A sin(2 pi f t), A = 5, f = 0.08 Hz;
- ``pulse``: s = A while t >= delay and ((t - delay) mod period) < width * period, else 0;
  A = 10, period 2 s, width 30 %, delay 1 s (a Simulink Pulse Generator);
- ``random``: uniform on [low, high] = [-10, 10], a new value every ``hold`` seconds (0.1 s by
  default, a Uniform Random Number block with that sample time), the same value on both axes;
- ``array``: a user signal, one value (or one per axis) per sample.

The random values come from a MINSTD generator (s <- 16807 s mod (2^31 - 1)) written with exact
double arithmetic (floor-based modulo), so the VM, the generated C and integer arithmetic give
the same stream, with no per-scenario noise arrays.
"""

from __future__ import annotations

import functools

import casadi as ca

__all__ = ["DIST_PARAMS", "disturbance_step"]

_M = 2147483647.0  # 2^31 - 1
_A = 16807.0

#: Inputs of :func:`disturbance_step`'s parameter vector, in order (keys of the layout).
DIST_PARAMS = ("disturbance.kind_code", "disturbance.gain_pitch", "disturbance.gain_yaw",
               "disturbance.sine_amplitude", "disturbance.sine_frequency",
               "disturbance.pulse_amplitude", "disturbance.pulse_period",
               "disturbance.pulse_width", "disturbance.pulse_delay", "disturbance.random_low",
               "disturbance.random_high", "disturbance.random_hold", "disturbance.smoothing",
               "sim.dt")


@functools.lru_cache(maxsize=None)
def disturbance_step() -> ca.Function:
    """``disturbance_step(k, ds, w_ext, q) -> (d, ds_next, s)``.

    k: sample index (t = k dt); ds = [generator state, current random value, smoothed signal
    on the two axes]; w_ext: the user's signal at this sample (2 values, used by kind
    ``array``); q: the values of :data:`DIST_PARAMS`. Returns the torques d (N m), the next
    disturbance state and the injected signal s per axis.

    ``disturbance.smoothing`` > 0 passes s(t) through a first-order lag of that time constant
    (backward Euler at dt) before injection, so that pulse edges and random jumps become finite
    torque rates; 0 (default) injects s(t) as it is.
    """
    k = ca.SX.sym("k")
    rng = ca.SX.sym("ds", 4)
    w_ext = ca.SX.sym("w_ext", 2)
    q = ca.SX.sym("q", len(DIST_PARAMS))
    (kind, g_p, g_y, sa, sf, pa, pT, pw, pd, lo, hi, hold, tau, dt) = (
        q[i] for i in range(q.numel()))
    t = k * dt
    sine = sa * ca.sin(2 * ca.pi * sf * t)
    phase = (t - pd) / pT
    frac = phase - ca.floor(phase)  # exact floor-based modulo (fmod is slow and no better)
    pulse = ca.if_else(ca.logic_and(t >= pd, frac < pw), pa, 0)
    n_hold = ca.floor(hold / dt + 0.5)
    new = (k - n_hold * ca.floor(k / n_hold)) == 0
    s_next = _minstd(rng[0])
    state = ca.if_else(new, s_next, rng[0])
    value = ca.if_else(new, lo + (hi - lo) * (s_next - 1) / (_M - 2), rng[1])
    sig = ca.if_else(kind == 1, sine, ca.if_else(kind == 2, pulse, ca.if_else(kind == 3, value, 0)))
    sig2 = ca.if_else(kind == 4, w_ext, ca.vertcat(sig, sig))
    smooth = rng[2:4] + (dt / (tau + dt)) * (sig2 - rng[2:4])
    d = ca.vertcat(g_p, g_y) * smooth
    return ca.Function("disturbance_step", [k, rng, w_ext, q],
                       [d, ca.vertcat(state, value, smooth), smooth],
                       ["k", "ds", "w_ext", "q"], ["d", "ds_next", "s"])


def _minstd(s):
    x = _A * s  # < 2^46: exact in double
    return x - _M * ca.floor(x / _M)
