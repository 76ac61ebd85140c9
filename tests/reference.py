"""Independent reference implementations used by the tests (plain numpy / Python)."""

import math

import numpy as np


def step_metrics(t, y, r, y0, band=0.02):
    """Step metrics of one axis from sampled arrays: settling time, overshoot %, peak time, IAE."""
    t, y = np.asarray(t), np.asarray(y)
    S = r - y0
    e = r - y
    outside = np.nonzero(np.abs(e) > band * abs(S))[0]
    dt = t[1] - t[0]
    ts = t[outside[-1]] + dt if outside.size else 0.0
    prog = np.sign(S) * (y - y0)
    i = int(np.argmax(prog))
    return {
        "settling_time": ts,
        "overshoot": max(0.0, (prog[i] - abs(S)) / abs(S) * 100),
        "peak_time": t[i],
        "iae": float(np.sum(np.abs(e)) * dt),
        "ise": float(np.sum(e * e) * dt),
        "itae": float(np.sum(t * np.abs(e)) * dt),
    }


def minstd(state, n):
    """n MINSTD states after ``state``, in Python integers."""
    out = []
    for _ in range(n):
        state = (16807 * state) % 2147483647
        out.append(state)
    return out


def disturbance_signal(kind, k, dt, p, seed_state):
    """The disturbance signal s at samples k (numpy), typed from the paper's section 4.1."""
    k = np.asarray(k)
    t = k * dt
    if kind == "sine":
        return p.sine_amplitude * np.sin(2 * math.pi * p.sine_frequency * t)
    if kind == "pulse":
        out = np.zeros_like(t)
        for i, ti in enumerate(t):
            if ti >= p.pulse_delay:
                phase = math.fmod(ti - p.pulse_delay, p.pulse_period)
                out[i] = p.pulse_amplitude if phase < p.pulse_width * p.pulse_period else 0.0
        return out
    if kind == "random":
        n_hold = int(round(p.random_hold / dt))
        draws = minstd(seed_state, int(k.max()) // n_hold + 1)
        vals = [p.random_low + (p.random_high - p.random_low) * (s - 1) / (2147483647 - 2)
                for s in draws]
        return np.array([vals[int(ki) // n_hold] for ki in k])
    return np.zeros_like(t)
