"""An independent simulator of the rig for the identification tests and scripts/ident_recovery.py.

Nothing of twinrotor's loop is used: the equations are typed from the paper's eq. (11) (state
x = [theta, psi, theta_dot, psi_dot]) with Table 3's values, the rotors' thrust a first-order
lag per rotor v' = (u - v) / tau, a transport delay on the command path (the plant holds the
command of ``delay`` seconds earlier, whole or sub-sample), a Coulomb friction torque of the
piecewise-linear shape -F_c clip(w / W_STICK, -1, 1) (not the package's tanh), encoders that
quantise q floor(angle / q + 1/2) after white Gaussian noise (numpy's generator), and a PID of
its own per axis (gravity feed-forward, derivative from a filtered difference of the encoder
angle, integral clamped) sampled at dt with the command held between samples.

Integrators: ``"rk4"``, classical RK4 with ``substeps`` steps per hold piece, or ``"ivp"``,
scipy's ``solve_ivp`` (RK45, rtol 1e-9) restarted at every hold piece.
"""

import math

import numpy as np

#: Table 3 of the paper (SI).
TABLE3 = dict(g=9.81, K_pp=0.204, K_py=0.0068, K_yp=0.0219, K_yy=0.072, D_p=0.8, D_y=0.318,
              m_h=1.3872, l_cm=0.186, J_p=0.0384, J_y=0.0432)
U_MAX = (24.0, 15.0)
#: The half-width (rad/s) of the linear zone of the Coulomb friction.
W_STICK = 2e-3
#: The PID of Table 4 (kp, ki, kd per axis: pitch, yaw).
GAINS = ((55.0, 30.0, 15.0), (65.0, 35.0, 25.0))


def multisine(t, lines, amplitude, seed):
    """A sum of sines at ``lines`` (Hz) with equal amplitudes, random phases, scaled to a peak of
    ``amplitude`` (rad) over ``t``."""
    rng = np.random.default_rng(seed)
    ph = rng.uniform(0, 2 * np.pi, len(lines))
    s = sum(np.sin(2 * np.pi * f * t + p) for f, p in zip(lines, ph))
    return amplitude * s / np.max(np.abs(s))


def default_reference(t, seed=0):
    """Pitch: sines from 0.07 to 3 Hz, peak 15 deg; yaw: sines from 0.05 to 2 Hz, peak 25 deg."""
    rp = multisine(t, (0.07, 0.17, 0.31, 0.53, 0.83, 1.3, 1.9, 3.0), math.radians(15), seed)
    ry = multisine(t, (0.05, 0.11, 0.23, 0.43, 0.71, 1.1, 1.6, 2.0), math.radians(25), seed + 1)
    return np.column_stack([rp, ry])


def rig_log(duration, dt=1e-3, plant=None, tau=(0.04, 0.04), delay=0.0, coulomb=(0.0, 0.0),
            noise=(0.0, 0.0), counts=(4096, 8192), seed=0, integrator="rk4", substeps=2,
            reference=None, theta0=0.0):
    """A closed-loop run of the rig: ``{"t", "u", "y", "r", "x"}`` (times, commands (V), encoder
    angles (rad), references, true states), N = round(duration / dt) samples, starting at rest
    in trim at pitch ``theta0``."""
    P = dict(TABLE3, **(plant or {}))
    g, mh, l = P["g"], P["m_h"], P["l_cm"]
    ml2, mgl = mh * l * l, mh * g * l
    Jp, Jy = P["J_p"] + ml2, P["J_y"]
    Kpp, Kpy, Kyp, Kyy, Dp, Dy = (P[k] for k in ("K_pp", "K_py", "K_yp", "K_yy", "D_p", "D_y"))
    tp, ty = tau
    fcp, fcy = coulomb
    n = int(round(duration / dt))
    t = np.arange(n) * dt
    r = default_reference(t, seed) if reference is None else np.asarray(reference, float)
    r = r + np.array([theta0, 0.0])
    rng = np.random.default_rng(1000 + seed)
    q = [2 * math.pi / c for c in counts]

    def fric(w, fc):
        return -fc * max(-1.0, min(1.0, w / W_STICK)) if fc else 0.0

    def rhs(s, up, uy):
        th, ps, wt, wp, vt, vp = s
        sn, cs = math.sin(th), math.cos(th)
        a_t = (Kpp * vt + Kpy * vp - Dp * wt - ml2 * wp * wp * sn * cs - mgl * cs
               + fric(wt, fcp)) / Jp
        a_p = (Kyp * vt + Kyy * vp - Dy * wp + 2 * ml2 * sn * cs * wt * wp
               + fric(wp, fcy)) / (Jy + ml2 * cs * cs)
        return (wt, wp, a_t, a_p, (up - vt) / tp, (uy - vp) / ty)

    def advance(s, up, uy, h):
        if h <= 0:
            return s
        if integrator == "ivp":
            from scipy.integrate import solve_ivp

            sol = solve_ivp(lambda _, z: rhs(z, up, uy), (0.0, h), s, method="RK45",
                            rtol=1e-9, atol=1e-12)
            return tuple(sol.y[:, -1])
        hs = h / substeps
        for _ in range(substeps):
            k1 = rhs(s, up, uy)
            k2 = rhs(tuple(a + 0.5 * hs * b for a, b in zip(s, k1)), up, uy)
            k3 = rhs(tuple(a + 0.5 * hs * b for a, b in zip(s, k2)), up, uy)
            k4 = rhs(tuple(a + hs * b for a, b in zip(s, k3)), up, uy)
            s = tuple(a + hs / 6.0 * (b1 + 2 * b2 + 2 * b3 + b4)
                      for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4))
        return s

    # trim at theta0: K v = [m g l cos(theta0), 0]
    det = Kpp * Kyy - Kpy * Kyp
    v0 = (Kyy * mgl * math.cos(theta0) / det, -Kyp * mgl * math.cos(theta0) / det)
    s = (theta0, 0.0, 0.0, 0.0, v0[0], v0[1])
    m_whole = int(math.floor(delay / dt + 1e-9))
    frac = delay / dt - m_whole
    u_hist = [v0] * (m_whole + 2)  # commands before the log: the trim, as if held there
    a = math.exp(-2 * math.pi * 30.0 * dt)  # the rate filter's pole (30 Hz)
    y_prev, w_est, integ = None, [0.0, 0.0], [0.0, 0.0]
    U, Y, X = np.empty((n, 2)), np.empty((n, 2)), np.empty((n, 6))
    for k in range(n):
        X[k] = s
        y = [q[i] * math.floor((s[i] + noise[i] * rng.standard_normal()) / q[i] + 0.5)
             for i in range(2)]
        if y_prev is not None:
            for i in range(2):
                w_est[i] = a * w_est[i] + (1 - a) * (y[i] - y_prev[i]) / dt
        y_prev = y
        u = []
        for i in range(2):
            kp, ki, kd = GAINS[i]
            e = r[k, i] - y[i]
            ui = kp * e + ki * integ[i] - kd * w_est[i]
            if i == 0:
                ui += mgl * math.cos(y[0]) / Kpp
            ui = max(-U_MAX[i], min(U_MAX[i], ui))
            if abs(ui) < U_MAX[i]:  # conditional integration
                integ[i] = max(-0.5, min(0.5, integ[i] + e * dt))
            u.append(ui)
        U[k], Y[k] = u, y
        u_hist.append(tuple(u))
        # the plant over [t_k, t_k+1): the command of delay earlier (two pieces if sub-sample)
        new, old = u_hist[-1 - m_whole], u_hist[-2 - m_whole]
        s = advance(s, old[0], old[1], frac * dt)
        s = advance(s, new[0], new[1], (1 - frac) * dt)
        del u_hist[0]
    return {"t": t, "u": U, "y": Y, "r": r, "x": X}


def write_csv(path, log, header="t [s],u_theta [V],u_psi [V],theta [rad],psi [rad],r_theta [rad],r_psi [rad]"):
    """The log as a CSV (%.10g) with the given header line."""
    data = np.column_stack([log["t"], log["u"], log["y"], log["r"]])
    np.savetxt(path, data, delimiter=",", header=header, comments="", fmt="%.10g")
    return path
