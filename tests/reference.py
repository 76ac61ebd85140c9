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


def typed_eqs_7_8(x, u, d, P):
    """Equations (7)-(8) of the paper, typed independently, with d added to the generalised
    forces: the state derivative of x = [theta, psi, theta_dot, psi_dot] (SI)."""
    th, ps, thd, psd = x
    m, l, g = P.m_h, P.l_cm, P.g
    delta = m * l**2 * psd**2 * math.sin(th) * math.cos(th)
    beta = m * g * l * math.cos(th)
    gamma = 2 * m * l**2 * math.sin(th) * math.cos(th) * thd * psd
    thdd = (P.K_pp * u[0] + P.K_py * u[1] + d[0] - P.D_p * thd - delta - beta) / (P.J_p + m * l**2)
    psdd = (P.K_yp * u[0] + P.K_yy * u[1] + d[1] - P.D_y * psd + gamma) / (
        P.J_y + m * l**2 * math.cos(th) ** 2)
    return np.array([thd, psd, thdd, psdd])


def rk4(f, x, h):
    """One classical Runge-Kutta step of x' = f(x)."""
    k1 = f(x)
    k2 = f(x + 0.5 * h * k1)
    k3 = f(x + 0.5 * h * k2)
    k4 = f(x + h * k3)
    return x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
