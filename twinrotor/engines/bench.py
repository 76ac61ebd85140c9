"""Benchmark of the closed loop: steps per second of each way to run it, measured in one run.

Variants, for one scheme under random disturbance (30 s at 1 ms by default):

- ``python``: :func:`python_loop`, the same closed loop written in plain Python scalars, every
  vector operation unrolled by hand (the fastest pure-Python form; a test checks it agrees with
  the compiled loop);
- ``numpy``: :func:`numpy_loop`, the same loop written the usual way, with numpy arrays for the
  state, voltages and torques (also checked against the compiled loop);
- ``vm``: the CasADi virtual machine (``mapaccum`` in blocks, :func:`twinrotor.closed_loop.run_vector`);
- ``c-scalar-1``: CasADi's generated C of the step, one scenario per call, on one thread;
- ``c-exact-1``: the step over scenarios in SIMD lanes (:mod:`twinrotor.codegen.lanes`) with
  the C library's scalar sin and cos (the VM's bits), on one thread;
- ``c-1``: the loop's C as it runs, the same lanes with libmvec's vector sin and cos (to about
  1e-13 of the VM), on one thread;
- ``hand-c-1``: :data:`HAND_C`, the same PID-AFC(-IL) loop typed by hand in C, on one thread
  (without the metrics the generated loop accumulates), PID-AFC and PID-AFC-IL only;
- ``c-all``: the loop's C over a batch of scenarios on all cores;
- ``sweep``: :func:`twinrotor.engines.sweep.run_sweep` of the same batch, Python overhead
  included, alternated with ``c-all`` (``sweep_vs_c_all``), its table checked against the
  compiled loop's metrics bit for bit (``sweep_equals_c_all``).

Beside the speeds, the distance to the machine's limit (:mod:`twinrotor.engines.peak`): each
scheme's operations per step counted from the code the lanes run, the operations per second
achieved on all cores, and the machine's peak for the lanes' instruction set (cores x lanes x
FP pipes x clock, the pipes and the clock measured), so that ``fraction_of_peak`` says how much
of the machine the loop uses.

By default ``twinrotor bench`` measures every registered scheme. Each scheme's ``c-all`` is also
given as a ratio to PID-AFC's (:data:`REFERENCE_SCHEME`): the same scenarios through PID-AFC's
loop, alternated with the scheme's in its run, so that both see the same load. The all-core
variants run in :data:`ROUNDS` rounds (the reference, ``c-all``, the sweep, the square waves);
a speed is the fastest of its runs, a ratio the median over the rounds of the ratio of two
neighbouring runs. The machine is shared and noisy: compare the ratios of one run, not absolute
figures across runs.
"""

from __future__ import annotations

import ctypes
import functools
import math
import time
from pathlib import Path

import numpy as np

from twinrotor.controllers.afc import inertia_estimates
from twinrotor.controllers.user import resolve_scheme
from twinrotor.disturbances import seed_state
from twinrotor.errors import TwinrotorInputError
from twinrotor.params import Config

__all__ = ["python_loop", "numpy_loop", "handwritten_loop", "hand_parameters", "hand_index",
           "HAND_C", "REFERENCE_SCHEME", "check_benchmark", "run_benchmark", "format_table", "format_peak", "machine",
           "cpu_model"]


def python_loop(config: Config, n_steps: int | None = None, learn: bool = True) -> np.ndarray:
    """PID-AFC-IL closed loop (random or no disturbance) in plain Python; returns the final x.
    With ``learn`` False, PID-AFC (IN fixed at its configured value).

    Written independently of the symbolic code from the equations: eqs (7)-(8) for the plant
    with RK4, eq. (13)/(16) for the PID and feed-forward, eqs (20)-(21) for AFC, eq. (24) for
    the learning law, the MINSTD generator for the disturbance. Only the options' defaults
    (derivative on the error, no filter, no anti-windup) are implemented.
    """
    c = config
    P, nom = c.true_plant(), c.plant
    pid, afc, il, d, sim = c.pid, c.afc, c.il, c.disturbance, c.sim
    _check_supported(c, "python_loop")
    dt = sim.dt
    n = c.n_steps if n_steps is None else n_steps
    m, l, g = P.m_h, P.l_cm, P.g
    ml2, mgl = m * l * l, m * g * l
    Jp = P.J_p + ml2
    Kpp, Kpy, Kyp, Kyy, Dp, Dy = P.K_pp, P.K_py, P.K_yp, P.K_yy, P.D_p, P.D_y
    umax = (P.u_p_max, P.u_y_max)
    det = nom.K_pp * nom.K_yy - nom.K_py * nom.K_yp
    Ki00, Ki01, Ki10, Ki11 = nom.K_yy / det, -nom.K_py / det, -nom.K_yp / det, nom.K_pp / det
    ff_gain = nom.m_h * nom.g * nom.l_cm / nom.K_pp
    Jn = nom.inertia(sim.theta0)
    IN = list(inertia_estimates(c))
    lims = [(Jn[i] * il.in_min, Jn[i] * il.in_max) for i in range(2)]
    phi, psi = (il.phi_pitch, il.phi_yaw), (il.psi_pitch, il.psi_yaw)
    kp, ki, kd = (pid.kp_pitch, pid.kp_yaw), (pid.ki_pitch, pid.ki_yaw), (pid.kd_pitch, pid.kd_yaw)
    gains = (d.gain, d.gain) if d.gain > 0 else (d.gain_pitch, d.gain_yaw)
    ref = (sim.ref_pitch, sim.ref_yaw)
    n_hold = int(math.floor(d.random_hold / dt + 0.5))
    s_rng, v_rng = seed_state(d.seed), 0.0

    def f(th, ps, thd, psd, u0, u1, d0, d1):
        sc = math.sin(th) * math.cos(th)
        thdd = (Kpp * u0 + Kpy * u1 + d0 - Dp * thd - ml2 * psd * psd * sc - mgl * math.cos(th)) / Jp
        psdd = (Kyp * u0 + Kyy * u1 + d1 - Dy * psd + 2 * ml2 * sc * thd * psd) / (
            P.J_y + ml2 * math.cos(th) ** 2)
        return thd, psd, thdd, psdd

    x = [sim.theta0, sim.psi0, 0.0, 0.0]
    integ = [0.0, 0.0]
    e_prev = [ref[0] - x[0], ref[1] - x[1]]
    w_prev = [0.0, 0.0]
    # held at rest by the trim voltages before t = 0 (sim.start_trimmed)
    trim = sim.start_trimmed * nom.m_h * nom.g * nom.l_cm * math.cos(sim.theta0)
    u_prev = [Ki00 * trim, Ki10 * trim]
    uff_prev = sim.start_trimmed * pid.k_ff * ff_gain * math.cos(sim.theta0)
    active = [True, True]
    for k in range(n):
        t = k * dt
        e = [ref[0] - x[0], ref[1] - x[1]]
        u_pid = []
        for i in range(2):
            integ[i] += e[i] * dt
            u_pid.append(kp[i] * e[i] + ki[i] * integ[i] + kd[i] * (e[i] - e_prev[i]) / dt)
        u_ff = pid.k_ff * ff_gain * math.cos(x[0])
        alpha = [(x[2] - w_prev[0]) / dt, (x[3] - w_prev[1]) / dt]
        tau = [Kpp * u_prev[0] + Kpy * u_prev[1], Kyp * u_prev[0] + Kyy * u_prev[1]]
        sub = 1.0 - afc.ff_in_estimate
        tau[0] -= sub * nom.K_pp * uff_prev
        tau[1] -= sub * nom.K_yp * uff_prev
        q0 = afc.weight_pitch * (tau[0] - IN[0] * alpha[0])
        q1 = afc.weight_yaw * (tau[1] - IN[1] * alpha[1])
        u = [u_pid[0] + u_ff + Ki00 * q0 + Ki01 * q1, u_pid[1] + Ki10 * q0 + Ki11 * q1]
        u = [min(max(u[i], -umax[i]), umax[i]) for i in range(2)]
        for i in range(2 if learn else 0):
            still = active[i] and abs(e[i]) >= il.stop_error and t < il.stop_time
            if still:
                IN[i] = IN[i] + phi[i] * e[i] + psi[i] * (e[i] - e_prev[i]) / dt
            IN[i] = min(max(IN[i], lims[i][0]), lims[i][1])
            active[i] = still
        if d.kind == "random" and k % n_hold == 0:
            s_rng = (16807 * s_rng) % 2147483647
            v_rng = d.random_low + (d.random_high - d.random_low) * (s_rng - 1) / (2147483647 - 2)
        dist = v_rng if d.kind == "random" else 0.0
        d0, d1 = gains[0] * dist, gains[1] * dist
        k1 = f(*x, *u, d0, d1)
        k2 = f(*[x[j] + 0.5 * dt * k1[j] for j in range(4)], *u, d0, d1)
        k3 = f(*[x[j] + 0.5 * dt * k2[j] for j in range(4)], *u, d0, d1)
        k4 = f(*[x[j] + dt * k3[j] for j in range(4)], *u, d0, d1)
        w_prev = [x[2], x[3]]
        x = [x[j] + dt / 6 * (k1[j] + 2 * k2[j] + 2 * k3[j] + k4[j]) for j in range(4)]
        e_prev, u_prev, uff_prev = e, u, u_ff
    return np.array(x)


def numpy_loop(config: Config, n_steps: int | None = None, learn: bool = True) -> np.ndarray:
    """The loop of :func:`python_loop` written with numpy vectors and matrices; returns the final x."""
    c = config
    P, nom = c.true_plant(), c.plant
    pid, afc, il, d, sim = c.pid, c.afc, c.il, c.disturbance, c.sim
    _check_supported(c, "numpy_loop")
    dt = sim.dt
    n = c.n_steps if n_steps is None else n_steps
    ml2, mgl = P.m_h * P.l_cm**2, P.m_h * P.g * P.l_cm
    K, D = P.K, np.array([P.D_p, P.D_y])
    Kn = nom.K
    Kinv = np.linalg.inv(Kn)
    umax = P.u_max
    ff_gain = nom.m_h * nom.g * nom.l_cm / nom.K_pp
    Jn = nom.inertia(sim.theta0)
    IN = np.array(inertia_estimates(c), dtype=float)
    lo, hi = Jn * il.in_min, Jn * il.in_max
    phi, psi = np.array([il.phi_pitch, il.phi_yaw]), np.array([il.psi_pitch, il.psi_yaw])
    kp = np.array([pid.kp_pitch, pid.kp_yaw])
    ki = np.array([pid.ki_pitch, pid.ki_yaw])
    kd = np.array([pid.kd_pitch, pid.kd_yaw])
    WF = np.array([afc.weight_pitch, afc.weight_yaw])
    gains = np.full(2, d.gain) if d.gain > 0 else np.array([d.gain_pitch, d.gain_yaw])
    r = np.array([sim.ref_pitch, sim.ref_yaw])
    n_hold = int(math.floor(d.random_hold / dt + 0.5))
    s_rng, v_rng = seed_state(d.seed), 0.0

    def f(x, u, dist):
        sn, cs = np.sin(x[0]), np.cos(x[0])
        tau = K @ u + dist - D * x[2:]
        acc = np.array([(tau[0] - ml2 * x[3] ** 2 * sn * cs - mgl * cs) / (P.J_p + ml2),
                        (tau[1] + 2 * ml2 * sn * cs * x[2] * x[3]) / (P.J_y + ml2 * cs**2)])
        return np.concatenate([x[2:], acc])

    x = np.array([sim.theta0, sim.psi0, 0.0, 0.0])
    integ = np.zeros(2)
    e_prev = r - x[:2]
    w_prev = np.zeros(2)
    trim = sim.start_trimmed * nom.m_h * nom.g * nom.l_cm * math.cos(sim.theta0)
    u_prev = Kinv @ np.array([trim, 0.0])
    uff_prev = sim.start_trimmed * pid.k_ff * ff_gain * math.cos(sim.theta0)
    active = np.array([True, True])
    for k in range(n):
        t = k * dt
        e = r - x[:2]
        integ = integ + e * dt
        u_pid = kp * e + ki * integ + kd * (e - e_prev) / dt
        u_ff = pid.k_ff * ff_gain * math.cos(x[0])
        alpha = (x[2:] - w_prev) / dt
        tau = K @ u_prev - (1.0 - afc.ff_in_estimate) * Kn[:, 0] * uff_prev
        u = np.clip(u_pid + np.array([u_ff, 0.0]) + Kinv @ (WF * (tau - IN * alpha)), -umax, umax)
        if learn:
            still = active & (np.abs(e) >= il.stop_error) & (t < il.stop_time)
            IN = np.clip(np.where(still, IN + phi * e + psi * (e - e_prev) / dt, IN), lo, hi)
            active = still
        if d.kind == "random" and k % n_hold == 0:
            s_rng = (16807 * s_rng) % 2147483647
            v_rng = d.random_low + (d.random_high - d.random_low) * (s_rng - 1) / (2147483647 - 2)
        dist = gains * (v_rng if d.kind == "random" else 0.0)
        k1 = f(x, u, dist)
        k2 = f(x + 0.5 * dt * k1, u, dist)
        k3 = f(x + 0.5 * dt * k2, u, dist)
        k4 = f(x + dt * k3, u, dist)
        w_prev = x[2:].copy()
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        e_prev, u_prev, uff_prev = e, u, u_ff
    return x


#: The PID-AFC(-IL) closed loop typed by hand in C, for :func:`handwritten_loop`: written from the
#: equations as :func:`python_loop` is (not from the symbolic code), one scenario after another,
#: the state in locals; only what the loop needs (no metrics), so it is the speed to aim for.
HAND_C = r"""
#include <math.h>

enum { DT, N, M, L, G, JP, JY, KPP, KPY, KYP, KYY, DP, DY, UP, UY, KI00, KI01, KI10, KI11,
       KFF, IN0P, IN0Y, LOP, HIP, LOY, HIY, PHIP, PHIY, PSIP, PSIY, KPP_, KPY_, KIP, KIY, KDP,
       KDY, GP, GY, RP, RY, NHOLD, RLO, RHI, TH0, PS0, TRIM, UFF0, SUB, KNPP, KNYP, WFP, WFY,
       STOPE, STOPT, LEARN, RANDOM, NPRM };

static void rhs(const double* p, const double x[4], double u0, double u1, double d0, double d1,
                double k[4]) {
  double s = sin(x[0]), c = cos(x[0]), ml2 = p[M] * p[L] * p[L];
  k[0] = x[2];
  k[1] = x[3];
  k[2] = (p[KPP] * u0 + p[KPY] * u1 + d0 - p[DP] * x[2] - ml2 * x[3] * x[3] * s * c
          - p[M] * p[G] * p[L] * c) / p[JP];
  k[3] = (p[KYP] * u0 + p[KYY] * u1 + d1 - p[DY] * x[3] + 2.0 * ml2 * s * c * x[2] * x[3])
         / (p[JY] + ml2 * c * c);
}

int tr_hand_nprm(void) { return NPRM; }

/* Final states X (n_scen x 4) of n_scen runs that differ in their generator seed state. */
void tr_hand_run(const double* p, const long long* seeds, long n_scen, double* X) {
  const double dt = p[DT];
  const long n = (long) p[N], nhold = (long) p[NHOLD];
  for (long sc = 0; sc < n_scen; ++sc) {
    long long rng = seeds[sc];
    double v = 0.0;
    double x[4] = {p[TH0], p[PS0], 0.0, 0.0};
    double in[2] = {p[IN0P], p[IN0Y]}, integ[2] = {0.0, 0.0};
    double ep[2] = {p[RP] - x[0], p[RY] - x[1]}, wp[2] = {0.0, 0.0};
    double up[2] = {p[KI00] * p[TRIM], p[KI10] * p[TRIM]}, uffp = p[UFF0];
    int act[2] = {1, 1};
    for (long k = 0; k < n; ++k) {
      double t = k * dt, e[2] = {p[RP] - x[0], p[RY] - x[1]}, u[2];
      integ[0] += e[0] * dt;
      integ[1] += e[1] * dt;
      double upid0 = p[KPP_] * e[0] + p[KIP] * integ[0] + p[KDP] * (e[0] - ep[0]) / dt;
      double upid1 = p[KPY_] * e[1] + p[KIY] * integ[1] + p[KDY] * (e[1] - ep[1]) / dt;
      double uff = p[KFF] * cos(x[0]);
      double a0 = (x[2] - wp[0]) / dt, a1 = (x[3] - wp[1]) / dt;
      double t0 = p[KPP] * up[0] + p[KPY] * up[1] - p[SUB] * p[KNPP] * uffp;
      double t1 = p[KYP] * up[0] + p[KYY] * up[1] - p[SUB] * p[KNYP] * uffp;
      double q0 = p[WFP] * (t0 - in[0] * a0), q1 = p[WFY] * (t1 - in[1] * a1);
      u[0] = upid0 + uff + p[KI00] * q0 + p[KI01] * q1;
      u[1] = upid1 + p[KI10] * q0 + p[KI11] * q1;
      u[0] = u[0] < -p[UP] ? -p[UP] : (u[0] > p[UP] ? p[UP] : u[0]);
      u[1] = u[1] < -p[UY] ? -p[UY] : (u[1] > p[UY] ? p[UY] : u[1]);
      if (p[LEARN] != 0.0) {
        for (int i = 0; i < 2; ++i) {
          int still = act[i] && fabs(e[i]) >= p[STOPE] && t < p[STOPT];
          if (still) in[i] += p[PHIP + i] * e[i] + p[PSIP + i] * (e[i] - ep[i]) / dt;
          double lo = p[LOP + 2 * i], hi = p[HIP + 2 * i];
          in[i] = in[i] < lo ? lo : (in[i] > hi ? hi : in[i]);
          act[i] = still;
        }
      }
      if (p[RANDOM] != 0.0 && k % nhold == 0) {
        rng = (16807LL * rng) % 2147483647LL;
        v = p[RLO] + (p[RHI] - p[RLO]) * (double) (rng - 1) / 2147483645.0;
      }
      double d0 = p[GP] * v, d1 = p[GY] * v, k1[4], k2[4], k3[4], k4[4], xs[4];
      rhs(p, x, u[0], u[1], d0, d1, k1);
      for (int j = 0; j < 4; ++j) xs[j] = x[j] + 0.5 * dt * k1[j];
      rhs(p, xs, u[0], u[1], d0, d1, k2);
      for (int j = 0; j < 4; ++j) xs[j] = x[j] + 0.5 * dt * k2[j];
      rhs(p, xs, u[0], u[1], d0, d1, k3);
      for (int j = 0; j < 4; ++j) xs[j] = x[j] + dt * k3[j];
      rhs(p, xs, u[0], u[1], d0, d1, k4);
      wp[0] = x[2]; wp[1] = x[3];
      for (int j = 0; j < 4; ++j) x[j] += dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]);
      ep[0] = e[0]; ep[1] = e[1]; up[0] = u[0]; up[1] = u[1]; uffp = uff;
    }
    for (int j = 0; j < 4; ++j) X[sc * 4 + j] = x[j];
  }
}
"""


def hand_index() -> dict:
    """The entries of :func:`hand_parameters`' vector by name: the enum of :data:`HAND_C`."""
    import re

    names = re.search(r"enum \{(.*?)\};", HAND_C, re.S).group(1)
    return {n.strip(): i for i, n in enumerate(names.split(",")) if n.strip()}


def hand_parameters(config: Config, learn: bool) -> list[float]:
    """The parameter array of :data:`HAND_C` (its enum order) for ``config``."""
    c = config
    P, nom = c.true_plant(), c.plant
    pid, afc, il, d, sim = c.pid, c.afc, c.il, c.disturbance, c.sim
    _check_supported(c, "the hand-written C loop")
    det = nom.K_pp * nom.K_yy - nom.K_py * nom.K_yp
    ff_gain = nom.m_h * nom.g * nom.l_cm / nom.K_pp
    Jn = nom.inertia(sim.theta0)
    IN = inertia_estimates(c)
    gains = (d.gain, d.gain) if d.gain > 0 else (d.gain_pitch, d.gain_yaw)
    trim = sim.start_trimmed * nom.m_h * nom.g * nom.l_cm * math.cos(sim.theta0)
    m, l_ = P.m_h, P.l_cm
    return [sim.dt, c.n_steps, m, l_, P.g, P.J_p + m * l_ * l_, P.J_y, P.K_pp, P.K_py, P.K_yp,
            P.K_yy, P.D_p, P.D_y, P.u_p_max, P.u_y_max, nom.K_yy / det, -nom.K_py / det,
            -nom.K_yp / det, nom.K_pp / det, pid.k_ff * ff_gain, IN[0], IN[1],
            Jn[0] * il.in_min, Jn[0] * il.in_max, Jn[1] * il.in_min, Jn[1] * il.in_max,
            il.phi_pitch, il.phi_yaw, il.psi_pitch, il.psi_yaw, pid.kp_pitch, pid.kp_yaw,
            pid.ki_pitch, pid.ki_yaw, pid.kd_pitch, pid.kd_yaw, gains[0], gains[1],
            sim.ref_pitch, sim.ref_yaw, int(math.floor(d.random_hold / sim.dt + 0.5)),
            d.random_low, d.random_high, sim.theta0, sim.psi0, trim,
            sim.start_trimmed * pid.k_ff * ff_gain * math.cos(sim.theta0),
            1.0 - afc.ff_in_estimate, nom.K_pp, nom.K_yp, afc.weight_pitch, afc.weight_yaw,
            il.stop_error, il.stop_time, float(learn), float(d.kind == "random")]


@functools.cache
def _hand_library():
    from twinrotor.codegen.build import build_shared
    from twinrotor.codegen.lanes import isa_flags

    lib = build_shared(HAND_C, "twinrotor_hand_pid_afc", extra_flags=isa_flags()[0])
    if lib is None:
        return None
    dll = ctypes.CDLL(str(lib))
    dll.tr_hand_run.restype = None
    dll.tr_hand_run.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_long, ctypes.c_void_p]
    return dll


def handwritten_loop(config: Config, seeds=None, learn: bool | None = None) -> np.ndarray | None:
    """Final plant states (n, 4) of the hand-written C loop (:data:`HAND_C`): PID-AFC, or with
    ``learn`` PID-AFC-IL (default: learning when ``config`` is PID-AFC-IL's, i.e. always; pass
    False for PID-AFC), for the disturbance seeds ``seeds`` (default: the config's). None without
    a C compiler."""
    dll = _hand_library()
    if dll is None:
        return None
    learn = True if learn is None else learn
    prm = np.array(hand_parameters(config, learn), dtype=np.float64)
    if dll.tr_hand_nprm() != len(prm):
        raise RuntimeError("the hand-written loop's parameter list does not match its C")
    seeds = [config.disturbance.seed] if seeds is None else list(seeds)
    st = np.array([seed_state(s) for s in seeds], dtype=np.int64)
    X = np.empty((len(st), 4))
    dll.tr_hand_run(prm.ctypes.data, st.ctypes.data, len(st), X.ctypes.data)
    return X


#: Rounds of the all-core measurements (:func:`run_benchmark`).
ROUNDS = 5
#: The schemes with reference loops in Python and hand-written C, and whether IN learns.
REFERENCE_LOOPS = {"pid-afc-il": True, "pid-afc": False}
#: The scheme every scheme's all-core steps/s is compared with (:func:`run_benchmark`).
REFERENCE_SCHEME = "pid-afc"


def check_benchmark(controllers, scenarios: int, duration: float,
                    workers: int | None = None) -> list:
    """What :func:`run_benchmark` refuses, for every one of ``controllers`` before any is
    measured: no C compiler, the sizes (a TwinrotorInputError naming the option), the work's
    limits and each
    scheme's closed loop (traced, so that a scheme file's error comes before the first
    figure). Returns the schemes."""
    from twinrotor.closed_loop import closed_loop
    from twinrotor.limits import Work, check_work

    if not isinstance(scenarios, (int, np.integer)) or scenarios < 1:
        raise TwinrotorInputError(f"--scenarios = {scenarios}: must be a whole number >= 1")
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise TwinrotorInputError(f"--duration = {duration}: must be a finite number of "
                                  "seconds > 0")
    if workers is not None and (not isinstance(workers, (int, np.integer))
                                or not 1 <= workers <= MAX_WORKERS):
        raise TwinrotorInputError(f"--workers = {workers}: must be a whole number from 1 to "
                                  f"{MAX_WORKERS} (default: all cores)")
    from twinrotor.codegen.build import compiler

    if compiler() is None:
        raise TwinrotorInputError("bench measures the compiled loop, and no C compiler was found "
                                  "($CC, cc, gcc or clang on PATH)")
    schemes = [resolve_scheme(c) for c in controllers]
    seen = set()
    for sc in schemes:
        key = (sc.name, getattr(sc, "source", None))
        if key in seen:
            raise TwinrotorInputError(f"--controller {sc.name} is given twice: each scheme is "
                                      "measured once")
        seen.add(key)
    base = Config().with_overrides({"disturbance.kind": "random", "sim.duration": float(duration)})
    base.validate()
    from twinrotor.codegen.loop import CompiledLoop, compiled_loop

    loops = [closed_loop(sc, base) for sc in schemes]
    for sc, cl in zip(schemes, loops):
        cl.step_without_log  # traced here: a scheme file's error before any figure
        check_work(Work(f"bench --scenarios {scenarios} of {sc.name} (run twice)", 2 * scenarios,
                        base.n_steps, held=scenarios, values=_HELD_ROWS * scenarios * len(cl.P)),
                   hint="fewer --scenarios or a shorter --duration")
    for sc, cl in zip(schemes, loops):  # built here (and cached): a failed build before any figure
        if not isinstance(compiled_loop(cl), CompiledLoop):
            raise TwinrotorInputError(f"bench measures the compiled loop, and the C of "
                                      f"{sc.name}'s loop did not build (see the warning above); "
                                      "the CasADi VM is not timed under the compiled loop's name")
    return schemes


#: The most threads ``bench --workers`` takes.
MAX_WORKERS = 256


#: Parameter rows (len(P) values a scenario) :func:`run_benchmark` holds at once: the scheme's,
#: its two square-wave runs' and the reference's.
_HELD_ROWS = 4


def run_benchmark(controller="pid-afc-il", scenarios: int = 1000, duration: float = 30.0,
                  python_steps: int = 3000, workers: int | None = None,
                  reference: str | None = REFERENCE_SCHEME, peers: bool = False) -> dict:
    """Measure every variant for ``controller`` (a name, a ``.py`` file or a Scheme) under
    random disturbance; returns the figures.

    ``scenarios`` random-seed scenarios of ``duration`` seconds for the all-core variants;
    ``python_steps`` samples for the pure Python loops (they are slow; PID-AFC(-IL) only, like
    the hand-written C loop, :data:`REFERENCE_LOOPS`). ``reference`` (default
    :data:`REFERENCE_SCHEME`; None: none): the same scenarios run through that scheme's loop on
    all cores, alternated with ``c-all``, give ``vs_reference`` (``reference``, its ``c_all``
    steps/s and ``ratio``, ``c-all`` over it; 1 for the reference itself). ``peers``: the same
    loop in numba and JAX too (:mod:`twinrotor.engines.peers`, PID-AFC(-IL) only, like the
    hand-written C), checked against the compiled loop and timed alternately with it
    (``peers``: their steps/s, ``c_all / peer`` and largest difference of the final states).
    """
    from twinrotor.closed_loop import closed_loop
    from twinrotor.codegen.lanes import isa_name
    from twinrotor.codegen.loop import compiled_loop, default_threads
    from twinrotor.engines.sweep import Sweep, run_sweep

    scheme = check_benchmark([controller], scenarios, duration, workers)[0]
    over = {"disturbance.kind": "random", "sim.duration": float(duration)}
    base = Config().with_overrides(over)
    cl = closed_loop(scheme, base)
    n = base.n_steps
    P = np.array([cl.vector(base.with_overrides({"disturbance.seed": s})) for s in range(scenarios)])
    import datetime
    import os

    import twinrotor

    res = {"controller": scheme.name, "disturbance": "random", "duration_s": duration,
           "dt_s": base.value("sim.dt"), "scenarios": scenarios,
           "threads": workers or default_threads(),
           "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
           "twinrotor": twinrotor.__version__, "load_average": [os.getloadavg()[0]]}
    loop = compiled_loop(cl)
    scalar, exact = compiled_loop(cl, "c-scalar"), compiled_loop(cl, "c-exact")
    res["backend"], res["lanes"] = loop.backend, getattr(loop, "lanes", 1)
    res["isa"], res["cpu"] = isa_name(), cpu_model()
    ref_learn = (REFERENCE_LOOPS.get(scheme.name) if getattr(scheme, "source", None) is None
                 else None)
    rates = {}
    if ref_learn is not None:
        for name, fn in (("python", python_loop), ("numpy", numpy_loop)):
            best = math.inf  # the fastest of three: noise only ever slows a run down
            for _ in range(3):
                t0 = time.perf_counter()
                fn(base, python_steps, learn=ref_learn)
                best = min(best, time.perf_counter() - t0)
            rates[name] = python_steps / best
    t0 = time.perf_counter()
    cl.run(P[0])
    rates["vm"] = n / (time.perf_counter() - t0)
    # one core: a whole number of lane batches, the same scenarios for every variant
    k1 = max(1, min(scenarios, 3 * res["lanes"]))
    for name, runner in (("c-scalar-1", scalar), ("c-exact-1", exact), ("c-1", loop)):
        t0 = time.perf_counter()
        runner.run(P[:k1], 1)
        rates[name] = k1 * n / (time.perf_counter() - t0)
    if ref_learn is not None and _hand_library() is not None:
        t0 = time.perf_counter()
        handwritten_loop(base, seeds=range(k1), learn=ref_learn)
        rates["hand-c-1"] = k1 * n / (time.perf_counter() - t0)
        res["per_core_vs_hand_c"] = rates["c-1"] / rates["hand-c-1"]
    # the same scenarios tracking the square waves of square-lab, side by side with the step
    from twinrotor.params import SQUARE_LAB

    # (metrics.tracking = basic, as the step's loop; "-full": with every tracking metric)
    sq = {k: v for k, v in SQUARE_LAB.items() if k.startswith("ref.")}
    runs = []
    ref = None if reference is None else resolve_scheme(reference)
    if ref is not None and ref.name != scheme.name:
        cl_ref = closed_loop(ref, base)
        P_ref = np.array([cl_ref.vector(base.with_overrides({"disturbance.seed": s}))
                          for s in range(scenarios)])
        runs.append(("reference", compiled_loop(cl_ref), P_ref))
    runs.append(("c-all", loop, P))  # right after the reference, right before the sweep
    for name, extra in (("c-all-square", {}), ("c-all-square-full", {"metrics.tracking": "full"})):
        cfg = base.with_overrides({**sq, **extra})
        cl_sq = closed_loop(scheme, cfg)
        P_sq = np.array([cl_sq.vector(cfg.with_overrides({"disturbance.seed": s}))
                         for s in range(scenarios)])
        runs.append((name, compiled_loop(cl_sq), P_sq))
    # the sweep of the same scenarios (Python, chunks and table included; the sweep's default
    # chunk size, as a user's sweep runs), alternated with the compiled loop too; its table is
    # checked against the compiled loop's states, bit for bit
    sweep = Sweep(axes=(("controller", (getattr(scheme, "source", None) or scheme.name,)),
                        ("disturbance.seed", tuple(range(scenarios)))),
                  base=tuple(over.items()))
    # ROUNDS rounds, each: the reference, c-all, the sweep, the square waves; the speeds are the
    # fastest of each (noise only ever slows a run down), the ratios the median over the rounds
    # of the ratio of two neighbouring runs (which see about the same load)
    best = {name: math.inf for name, _, _ in runs}
    best["sweep"] = math.inf
    pairs = {"sweep": [], "reference": []}
    for _ in range(ROUNDS):
        took = {}
        for name, runner, rows in runs:
            t0 = time.perf_counter()
            Z = runner.run(rows, workers)
            took[name] = time.perf_counter() - t0
            best[name] = min(best[name], took[name])
            if name == "c-all":
                Z_all = Z
                t0 = time.perf_counter()
                table = run_sweep(sweep, workers=workers, progress=False)
                took["sweep"] = time.perf_counter() - t0
                best["sweep"] = min(best["sweep"], took["sweep"])
        pairs["sweep"].append(took["c-all"] / took["sweep"])
        if "reference" in took:
            pairs["reference"].append(took["reference"] / took["c-all"])
    el = best["c-all"]
    for name in best:
        if name != "reference":
            rates[name] = scenarios * n / best[name]
    if peers and ref_learn is not None:
        res["peers"] = _run_peers(base, loop, P, ref_learn, workers, Z_all[:, :4])
    res["sweep_vs_c_all"] = float(np.median(pairs["sweep"]))
    res["sweep_vs_c_all_rounds"] = pairs["sweep"]
    res["sweep_equals_c_all"] = _same_metrics(table, cl.metrics_many(Z_all, P))
    # what the measured runs did (a scheme that diverges or saturates is timed all the same);
    # an axis that did not settle under the random disturbance is what some schemes do there
    diverged = np.asarray(table["diverged"], dtype=bool) if "diverged" in table else np.zeros(0)
    found = [[k.strip() for k in w.split(";") if k.strip() and "did not settle" not in k]
             for w in (table["warnings"] if "warnings" in table else [])]
    res["scenario_findings"] = {"diverged": int(diverged.sum()),
                                "with_warnings": sum(1 for f in found if f),
                                "kinds": sorted({k for f in found for k in f})[:5]}
    if ref is not None:
        ref_rate = scenarios * n / best.get("reference", el)
        res["vs_reference"] = {"reference": ref.name, "c_all": ref_rate,
                               "ratio": (float(np.median(pairs["reference"])) if pairs["reference"]
                                         else 1.0), "rounds": pairs["reference"]}
    res["square_vs_step"] = rates["c-all-square"] / rates["c-all"]
    res["square_full_vs_step"] = rates["c-all-square-full"] / rates["c-all"]
    res["c_all_seconds"] = el
    res["sweep_seconds"] = best["sweep"]
    res["steps_per_second"] = rates
    # the distance to the machine's limit: operations per step from the generated code, the
    # operations per second achieved on all cores, the machine's measured peak
    from twinrotor.engines.peak import machine_peak, operation_counts

    ops = operation_counts(cl, base, runs=loop.step_counts() if hasattr(loop, "step_counts")
                           else None)
    res["operations_per_step"] = ops
    res["ops_per_second"] = ops["total"] * rates["c-all"]
    peak = machine_peak()
    res["peak"] = peak
    res["fraction_of_peak"] = None if peak is None else res["ops_per_second"] / peak["peak_ops"]
    res["step_time"] = step_times(scheme)
    res["load_average"].append(os.getloadavg()[0])  # at the start and at the end
    base_rate = rates.get("python", rates["vm"])
    res["ratio_to"] = "python" if "python" in rates else "vm"
    res["ratios"] = {k: v / base_rate for k, v in rates.items()}
    if "numpy" in rates:
        res["ratios_to_numpy"] = {k: v / rates["numpy"] for k, v in rates.items()}
    return res


def _run_peers(base, loop, P, learn, workers, X_ref) -> dict:
    """The loop in each of :data:`twinrotor.engines.peers.PEERS`, compiled first, then run
    alternately with the compiled loop (the fastest of two runs each); their final plant
    states against the compiled loop's ``X_ref``."""
    from twinrotor.engines.peers import PEERS, compiled_peer

    p = np.array(hand_parameters(base, learn), dtype=np.float64)
    seeds = np.array([seed_state(s) for s in range(len(P))], dtype=np.int64)
    runs = {name: compiled_peer(name, p, seeds, hand_index()) for name in PEERS}
    runs = {"c-all": lambda: loop.run(P, workers)[:, :4], **runs}
    best, diff = {k: math.inf for k in runs}, {}
    for _ in range(2):
        for name, run in runs.items():
            t0 = time.perf_counter()
            X = run()
            best[name] = min(best[name], time.perf_counter() - t0)
            if name != "c-all":
                diff[name] = float(np.max(np.abs(X - X_ref)))
    steps = len(P) * base.n_steps
    rates = {k: steps / v for k, v in best.items()}
    return {"steps_per_second": rates,
            "c_all_over": {k: rates["c-all"] / v for k, v in rates.items() if k != "c-all"},
            "max_difference": diff, "tolerance": PEER_TOLERANCE,
            "equal": all(d <= PEER_TOLERANCE for d in diff.values())}


#: The largest difference of a peer's final plant states from the compiled loop's (rad, rad/s).
PEER_TOLERANCE = 1e-9


def _same_metrics(table, columns) -> bool:
    """Whether every metric column of a sweep's ``table`` equals ``columns`` (the compiled
    loop's metrics of the same scenarios) value for value, NaN where NaN."""
    for k, v in columns.items():
        a, b = table[k].to_numpy(), np.asarray(v)
        if a.shape != b.shape:
            return False
        same = a == b
        if a.dtype.kind == "f" and b.dtype.kind == "f":
            same |= np.isnan(a) & np.isnan(b)
        if not bool(np.all(same)):
            return False
    return True


_TIMER_C = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "twinrotor_ctrl.h"
static twinrotor_ctrl_state s;
int main(int argc, char **argv) {
  long n = atol(argv[1]), k;
  FILE *fy = fopen(argv[2], "rb"), *ft = fopen(argv[3], "wb");
  double *y = malloc(sizeof(double) * 6 * n), u[2];
  double *dt = malloc(sizeof(double) * n);
  struct timespec a, b;
  if (!fy || !ft || !y || !dt || fread(y, sizeof(double), 6 * n, fy) != (size_t)(6 * n)) return 1;
  twinrotor_ctrl_init(&s, y + 4, y);
  for (k = 0; k < n; ++k) {
    clock_gettime(CLOCK_MONOTONIC, &a);
    twinrotor_ctrl_step(&s, y + 6 * k + 4, y + 6 * k, u);
    clock_gettime(CLOCK_MONOTONIC, &b);
    dt[k] = (b.tv_sec - a.tv_sec) * 1e9 + (b.tv_nsec - a.tv_nsec);
  }
  fwrite(dt, sizeof(double), n, ft);
  fclose(fy); fclose(ft);
  return 0;
}
"""


def step_times(controller, config: Config | None = None) -> dict:
    """The time of each controller step (ns) in compiled C: the exported controller
    (``export-controller``, -O2) driven by the measurements and references of a ``simulate``
    run (default: ``--rig quanser``, the pulse disturbance, 10 s), one ``clock_gettime`` pair around each call; median, p99 and max (for ``mpc``, the
    solve time per step: the solve runs at every sample, its result held between the MPC's
    samples). ``None`` where the scheme cannot be exported, or there is no C compiler (``$CC``,
    ``cc``, ``gcc`` or ``clang``) or its build fails."""
    import subprocess
    import tempfile

    from twinrotor.closed_loop import simulate
    from twinrotor.codegen.build import compiler
    from twinrotor.codegen.controller import export_controller

    cfg = config or Config.rig().with_overrides({"disturbance.kind": "pulse",
                                                 "sim.duration": 10.0})
    try:
        r = simulate(controller, cfg)
    except Exception:  # pragma: no cover - reported as not measured
        return None
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        try:
            export_controller(resolve_scheme(controller), cfg, out=d / "ex")
        except TwinrotorInputError:
            return None
        (d / "ex" / "timer.c").write_text(_TIMER_C)
        cc = compiler()
        if cc is None:
            return None
        Y = np.column_stack([r["theta_meas"], r["psi_meas"], r["theta_dot"], r["psi_dot"],
                             r["ref_theta"], r["ref_psi"]]).astype(float)
        Y.tofile(d / "y.bin")
        try:
            subprocess.run([cc[0], "-std=c99", "-O2", "-o", str(d / "timer"),
                            str(d / "ex" / "timer.c"), str(d / "ex" / "twinrotor_ctrl.c"), "-lm"],
                           check=True, capture_output=True)
            subprocess.run([str(d / "timer"), str(len(Y)), str(d / "y.bin"), str(d / "t.bin")],
                           check=True, capture_output=True)
        except (OSError, subprocess.CalledProcessError):  # reported as not measured
            return None
        t = np.fromfile(d / "t.bin")
    return {"steps": int(len(t)), "median_ns": float(np.median(t)),
            "p99_ns": float(np.percentile(t, 99)), "max_ns": float(np.max(t))}


def machine() -> dict:
    """What a figure was measured on: ``cpu`` (:func:`cpu_model`), ``isa`` and ``lanes`` (the
    instruction set the loops' lanes use, :func:`twinrotor.codegen.lanes.isa_name`) and ``cores``
    (available to this process)."""
    from twinrotor.codegen.lanes import isa_flags, isa_name
    from twinrotor.codegen.loop import default_threads

    return {"cpu": cpu_model(), "isa": isa_name(), "lanes": isa_flags()[1],
            "cores": default_threads()}


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), or the platform's processor string."""
    import platform

    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def format_peak(pk: dict) -> str:
    """The factors of :func:`twinrotor.engines.peak.machine_peak`'s peak, each stated."""
    kinds = ", ".join(f"{k} {v:.2f}" for k, v in pk["pipes_by_kind"].items())
    fma = ("" if pk["fma_pipes"] is None else
           f"; with FMA, {pk['fma_pipes']:.2f} a cycle counted twice: "
           f"{pk['peak_flops_fma'] / 1e9:,.0f} G flops/s")
    return (f"{pk['cores']} cores x {pk['lanes']} lanes ({pk['isa']}) x {pk['fp_pipes']:.2f} "
            f"FP pipes (measured, vector instructions a cycle: {kinds}) x "
            f"{pk['clock_hz'] / 1e9:.2f} GHz (measured: dependent integer additions){fma}")


def _check_supported(c: Config, name: str) -> None:
    """The reference loops implement the default PID options and the plain random disturbance."""
    if (c.pid.derivative, c.pid.d_filter, c.pid.anti_windup) != ("error", 0.0, "off"):
        raise ValueError(f"{name} implements the default PID options only")
    if c.disturbance.kind not in ("none", "random") or c.disturbance.smoothing != 0:
        raise ValueError(f"{name} implements the unsmoothed random disturbance only")


def format_table(results: list[dict]) -> str:
    """A plain-text table of :func:`run_benchmark` results."""
    lines = []
    for r in results:
        load = r.get("load_average", [])
        lines.append(f"{r['controller']} under random disturbance, {r['duration_s']:g} s at "
                     f"{r['dt_s'] * 1e3:g} ms, {r['scenarios']} scenarios, {r['threads']} "
                     f"threads, backend {r['backend']}, {r['isa']} ({r['lanes']} lanes) on "
                     f"{r['cpu']}" + (f", {r['date']}, load average "
                                      f"{' -> '.join(f'{x:.1f}' for x in load)}" if load else ""))
        extra = "ratios_to_numpy" in r
        lines.append(f"  {'variant':18s} {'steps/s':>14s} {'x ' + r['ratio_to']:>12s}"
                     + (f" {'x numpy':>10s}" if extra else ""))
        for k, v in r["steps_per_second"].items():
            lines.append(f"  {k:18s} {v:14,.0f} {r['ratios'][k]:12.1f}"
                         + (f" {r['ratios_to_numpy'][k]:10.1f}" if extra else ""))
        if "per_core_vs_hand_c" in r:
            lines.append(f"  per core, generated loop (with its metrics) / hand-written C loop "
                         f"(without): {r['per_core_vs_hand_c']:.2f}")
        if "square_vs_step" in r:
            lines.append(f"  square-wave references (square-lab) / step, all cores, same run: "
                         f"{r['square_vs_step']:.3f} (with every tracking metric, "
                         f"metrics.tracking = full: {r['square_full_vs_step']:.3f})")
        vs = r.get("vs_reference")
        if vs and vs["reference"] != r["controller"]:
            lines.append(f"  all cores, c-all / {vs['reference']}'s c-all (the same scenarios, "
                         f"alternated in this run): {vs['ratio']:.3f} ({vs['reference']} "
                         f"{vs['c_all']:,.0f} steps/s)")
        lines.append(f"  {r['scenarios']} scenarios: {r['c_all_seconds']:.2f} s compiled on all "
                     f"cores ({r['lanes']} lanes), {r['sweep_seconds']:.2f} s as a sweep: sweep / "
                     f"c-all {r['sweep_vs_c_all']:.3f} (alternated in this run; its table "
                     f"{'equals' if r['sweep_equals_c_all'] else 'DIFFERS FROM'} the compiled "
                     "loop's metrics bit for bit)")
        pe = r.get("peers")
        if pe:
            sp = r["steps_per_second"]
            lines.append(f"  the same loop in its peers, {r['scenarios']} x {r['duration_s']:g} s, "
                         "alternated with c-all in this run (M steps/s, c-all / it):")
            c_all = pe["steps_per_second"]["c-all"]
            rows = [("generated C, SIMD lanes, all cores (c-all)", c_all, c_all),
                    ("numba prange, all cores", pe["steps_per_second"]["numba"], c_all),
                    ("JAX vmap + lax.scan", pe["steps_per_second"]["jax"], c_all)]
            rows += [(what, sp[k], sp["c-all"]) for k, what in (
                ("sweep", "the sweep engine, all cores*"), ("c-1", "generated C, one core (c-1)*"),
                ("hand-c-1", "hand-written C, one core*"), ("python", "pure Python, one core*"))
                if k in sp]
            for what, v, ref in rows:
                lines.append(f"    {what:44s} {v / 1e6:10.2f} {ref / v:8.1f}")
            d = ", ".join(f"{k} {v:.1e}" for k, v in pe["max_difference"].items())
            lines.append(f"    (* measured earlier in this run, against the c-all of then.) Final "
                         f"states against the compiled loop's: largest difference {d}: "
                         f"{'equal' if pe['equal'] else 'NOT equal'} to {pe['tolerance']:g}")
        ops = r.get("operations_per_step")
        if ops:
            lines.append(f"  operations per step (from the generated code): {ops['total']:,.0f} "
                         f"({ops['arithmetic']:,.0f} arithmetic, {ops['compare_select']:,.0f} "
                         f"comparisons and selects, {ops['trig']:.0f} sin/cos/exp/log, "
                         f"{ops['table']:,.0f} in {ops['lookups']:.0f} table lookups)"
                         + (f"; the step at {100 * ops['sample_fraction']:.1f} % of the samples "
                            f"{ops['step']['total']:,.0f}, the hold between them "
                            f"{ops['hold']['total']:,.0f}" if "step" in ops else "")
                         + (f"; the shortcut build (its shortcut() conditions 1, or without them "
                            f"its flags: {ops['shortcut']['total']:,.0f}) sufficed at "
                            f"{100 * ops['shortcut_fraction']:.1f} % of the samples (per group of "
                            f"lanes)" if "shortcut" in ops else ""))
            pk = r.get("peak")
            line = f"  achieved on all cores: {r['ops_per_second'] / 1e9:,.1f} G operations/s"
            if pk:
                line += (f" = {100 * r['fraction_of_peak']:.1f} % of this machine's peak "
                         f"{pk['peak_ops'] / 1e9:,.0f} G operations/s ({format_peak(pk)})")
            lines.append(line)
        f = r.get("scenario_findings")
        if f and (f["diverged"] or f["with_warnings"]):
            lines.append(f"  warning: of the {r['scenarios']} scenarios timed, {f['diverged']} "
                         f"diverged and {f['with_warnings']} show "
                         + ("; ".join(f["kinds"]) if f["kinds"] else "warnings")
                         + " (the warnings a sweep of them gives): the speeds are of runs that "
                         "do that")
        st = r.get("step_time")
        if st:
            lines.append(f"  controller step in C (exported, -O2, one run of {st['steps']} steps): "
                         f"median {st['median_ns'] / 1e3:.2f} us, p99 {st['p99_ns'] / 1e3:.2f} us, "
                         f"max {st['max_ns'] / 1e3:.2f} us")
    vs = [r for r in results if r.get("vs_reference")]
    if vs:
        names = sorted({r["vs_reference"]["reference"] for r in vs})
        lines.append(f"all cores, each scheme's c-all / {' or '.join(names)}'s c-all, measured "
                     "alternately in the scheme's run, and its sweep / its c-all:")
        from twinrotor.text import text_table

        lines.append(text_table([(r["controller"], f"{r['steps_per_second']['c-all']:,.0f}",
                                  "steps/s", f"{r['vs_reference']['ratio']:.3f}", "sweep",
                                  f"{r['sweep_vs_c_all']:.3f}",
                                  "" if r.get("fraction_of_peak") is None else
                                  f"{100 * r['fraction_of_peak']:.1f} % of peak") for r in vs],
                                indent="  ", align="<><><>>"))
    return "\n".join(lines)
