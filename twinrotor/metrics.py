"""Step-response and effort metrics, accumulated online inside the closed loop.

The metrics are computed while the loop runs (one accumulator per axis in the loop state), so a
sweep never keeps trajectories. :func:`metric_step` is that accumulator; :func:`finalize` turns
its final value into numbers. Definitions, for a step of the reference from y0 to r at t = 0,
step size S = r - y0 and error e = r - y:

- **settling time** (s): the first sample time after which |e| stays within ``settle_band`` |S|
  (2 % by default) to the end; ``settled`` is False if the last sample is outside the band;
- **overshoot** (%): 100 max(0, max_t sign(S) (y - y0) - |S|) / |S|;
- **peak time** (s): the first time of that maximum;
- **steady-state error** (rad): |e| at the final sample, or its mean over the final
  ``sse_window`` seconds;
- **body jerk** (eq. 12): jerk_k = (alpha_k - alpha_{k-1}) / dt with alpha_k the angular
  acceleration of the plant at sample k (the model's right-hand side with the voltages and
  disturbance held over the sample), i.e. the rate of change of the sum of torques divided by
  the inertia; ``jerk_rms`` (rad/s^3) is its root mean square (eq. 29) over samples 1..N-1;
- **IAE, ISE, ITAE**: sums of |e| dt, e^2 dt, t |e| dt (rad s, rad^2 s, rad s^2);
- **control energy** (V^2 s): sum of u^2 dt; **saturation fraction**: share of samples where
  the command exceeded the voltage limit.

A run diverges when a state becomes non-finite or exceeds 1e6 in magnitude; ``t_diverged`` is the
time at which that was first seen (negative if never).
"""

from __future__ import annotations

import functools
import math

import casadi as ca
import numpy as np

__all__ = ["ACC_FIELDS", "NACC", "metric_step", "metric_init", "finalize", "step_response_metrics",
           "METRIC_UNITS"]

#: Accumulator fields per axis, in order.
ACC_FIELDS = ("t_out", "peak", "t_peak", "iae", "ise", "itae", "jerk_ss", "energy", "sat_n",
              "sse_sum", "sse_n")
NA = len(ACC_FIELDS)
#: Size of the whole accumulator: two axes plus the divergence time.
NACC = 2 * NA + 1

#: Units of the reported metrics (in the API; reports may show degrees).
METRIC_UNITS = {
    "settling_time": "s", "overshoot": "%", "peak_time": "s", "steady_state_error": "rad",
    "jerk_rms": "rad/s^3", "iae": "rad s", "ise": "rad^2 s", "itae": "rad s^2",
    "control_energy": "V^2 s", "saturation_fraction": "-",
}


@functools.lru_cache(maxsize=None)
def metric_init() -> ca.Function:
    """``metric_init() -> acc0``: the empty accumulator."""
    acc = []
    for _ in range(2):
        acc += [-1.0, -ca.inf, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    acc.append(-1.0)
    return ca.Function("metric_init", [], [ca.vertcat(*acc)], [], ["acc0"])


@functools.lru_cache(maxsize=None)
def metric_step() -> ca.Function:
    """``metric_step(acc, k, y, r, y0, u, sat, jerk, x_next, q) -> acc_next``.

    k: sample index; y, r, y0: angles, references and initial angles (rad); u: applied voltages
    (V); sat: 1 where the command saturated; jerk: body jerk at this sample (rad/s^3, ignored at
    k = 0); x_next: the plant state after the step (divergence check); q = [dt, duration,
    settle_band, sse_window].
    """
    acc = ca.SX.sym("acc", NACC)
    k = ca.SX.sym("k")
    y, r, y0, u, sat, jerk = (ca.SX.sym(n, 2) for n in ("y", "r", "y0", "u", "sat", "jerk"))
    x_next = ca.SX.sym("x_next", 4)
    q = ca.SX.sym("q", 4)
    dt, T, band, win = q[0], q[1], q[2], q[3]
    t = k * dt
    out = []
    last = t >= T - ca.fmax(win, dt) - 0.5 * dt
    for i in range(2):
        a = acc[NA * i:NA * (i + 1)]
        S = r[i] - y0[i]
        e = r[i] - y[i]
        ae = ca.fabs(e)
        prog = ca.sign(S) * (y[i] - y0[i])
        better = prog > a[1]
        out += [
            ca.if_else(ae > band * ca.fabs(S), t, a[0]),
            ca.if_else(better, prog, a[1]),
            ca.if_else(better, t, a[2]),
            a[3] + ae * dt,
            a[4] + e * e * dt,
            a[5] + t * ae * dt,
            a[6] + ca.if_else(k > 0.5, jerk[i] * jerk[i], 0),
            a[7] + u[i] * u[i] * dt,
            a[8] + sat[i],
            a[9] + ca.if_else(last, ae, 0),
            a[10] + ca.if_else(last, 1, 0),
        ]
    bad = ca.logic_not(ca.mmax(ca.fabs(x_next)) < 1e6)
    out.append(ca.if_else(ca.logic_and(bad, acc[-1] < 0), t + dt, acc[-1]))
    return ca.Function("metric_step", [acc, k, y, r, y0, u, sat, jerk, x_next, q],
                       [ca.vertcat(*out)],
                       ["acc", "k", "y", "r", "y0", "u", "sat", "jerk", "x_next", "q"],
                       ["acc_next"])


def finalize(acc, ref, y0, dt: float, n_steps: int) -> dict:
    """Metrics from a final accumulator: ``{"pitch": {...}, "yaw": {...}, "diverged": ..., "t_diverged": ...}``.

    ``ref``, ``y0``: references and initial angles (rad). Angles in radians, see
    :data:`METRIC_UNITS`.
    """
    acc = np.asarray(acc, dtype=float).ravel()
    t_div = float(acc[-1])
    res = {"diverged": bool(t_div >= 0) or not np.all(np.isfinite(acc[:-1])),
           "t_diverged": t_div if t_div >= 0 else None}
    for i, axis in enumerate(("pitch", "yaw")):
        a = dict(zip(ACC_FIELDS, acc[NA * i:NA * (i + 1)]))
        S = abs(ref[i] - y0[i])
        t_end = (n_steps - 1) * dt
        settled = a["t_out"] < t_end - 0.5 * dt
        res[axis] = {
            "settling_time": float(a["t_out"] + dt) if a["t_out"] >= 0 else 0.0,
            "settled": bool(settled),
            "overshoot": float(max(0.0, (a["peak"] - S) / S * 100.0)),
            "peak_time": float(a["t_peak"]),
            "steady_state_error": float(a["sse_sum"] / a["sse_n"]) if a["sse_n"] > 0 else math.nan,
            "jerk_rms": float(math.sqrt(a["jerk_ss"] / max(n_steps - 1, 1))),
            "iae": float(a["iae"]),
            "ise": float(a["ise"]),
            "itae": float(a["itae"]),
            "control_energy": float(a["energy"]),
            "saturation_fraction": float(a["sat_n"] / n_steps),
        }
    return res


def step_response_metrics(t, y, r, y0=(0.0, 0.0), settle_band: float = 0.02,
                          sse_window: float = 0.0) -> dict:
    """The same metrics for sampled step responses given as arrays (e.g. of a linear model).

    ``t`` (N,) uniformly spaced from 0 (s); ``y`` (2, N) pitch and yaw (rad); ``r``, ``y0``
    references and initial angles (rad). Runs :func:`metric_step` over the samples; the effort
    metrics (jerk, energy, saturation) are zero here since only the angles are given.
    """
    t = np.asarray(t, dtype=float)
    y = np.atleast_2d(np.asarray(y, dtype=float))
    if y.shape[0] != 2 or y.shape[1] != t.size or t.size < 3:
        raise ValueError(f"y must have shape (2, {t.size}), got {y.shape}")
    dt = float(t[1] - t[0])
    n = t.size
    F = metric_step().mapaccum(n)
    zeros = np.zeros((2, n))
    x_next = np.zeros((4, n))
    q = [dt, n * dt, settle_band, sse_window]
    acc = np.array(F(metric_init().call([])[0], np.arange(n), y, np.asarray(r, float),
                     np.asarray(y0, float), zeros, zeros, zeros, x_next, q))[:, -1]
    return finalize(acc, r, y0, dt, n)
