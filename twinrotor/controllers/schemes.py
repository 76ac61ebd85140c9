"""The paper's five control schemes as one discrete controller step each.

=============  ==========================================================================
``pid``        PID per axis (eq. 13) with the pitch gravity feed-forward (eq. 16)
``pid-afc``    PID plus active force control with a fixed estimated inertia (eqs 17-21)
``pid-afc-il`` PID-AFC whose IN is learnt by the PD-type iterative learning law (eqs 22-24)
``pid-afc-fl`` PID-AFC whose IN is a Mamdani fuzzy function of |e| and |y| (Table 1)
``st-pid-afc`` PID-AFC whose Kp, Kd, rho (and Ki = Kp^2/(rho Kd), eq. 27) are fuzzy-scheduled
               from e and de/dt (Zhao, Tomizuka and Isaka 1993; Table 2)
=============  ==========================================================================

:func:`controller_step` returns ``ctrl_<scheme>(c, y, tau_meas, k, P) -> (c_next, u, w)``: the
controller state ``c`` (layout :data:`CTRL_STATE`, the same for every scheme), the measured state
``y`` = [theta, psi, theta_dot, psi_dot], the measured actuator torque of the previous sample
``tau_meas`` (N m), the sample index ``k`` and the parameter vector ``P``
(:data:`twinrotor.params.LAYOUT`). It returns the next state, the saturated voltages ``u`` (V)
and the internals ``w`` (names :data:`INTERNALS`).

The torque demand of the PID (and feed-forward) is completed by the AFC's Q* and mapped to
voltages through the inverse of the controller's model of the thrust-gain matrix:
u = u_pid + [u_ff, 0] + K_nom^-1 Q*, then saturated at the plant's voltage limits.
"""

from __future__ import annotations

import functools

import casadi as ca

from twinrotor.controllers import fuzzy
from twinrotor.controllers.afc import afc_estimate, il_update
from twinrotor.controllers.pid import NC_PID, feedforward, pid_step
from twinrotor.params import CONTROLLERS, LAYOUT

__all__ = ["CTRL_STATE", "INTERNALS", "controller_step", "controller_init", "param"]

#: Controller state, the same layout for every scheme (unused entries stay constant).
CTRL_STATE = ("ie_theta", "ds_theta", "df_theta", "ie_psi", "ds_psi", "df_psi",
              "w_prev_theta", "w_prev_psi", "IN_theta", "IN_psi", "il_on_theta", "il_on_psi",
              "e_prev_theta", "e_prev_psi", "u_ff_prev", "sat_theta", "sat_psi")
#: Internal signals returned by every controller step.
INTERNALS = ("IN_theta", "IN_psi", "kp_theta", "kp_psi", "ki_theta", "ki_psi", "kd_theta",
             "kd_psi", "dest_theta", "dest_psi", "u_pid_theta", "u_pid_psi", "u_ff",
             "u_afc_theta", "u_afc_psi")
NC = len(CTRL_STATE)
_IDX = {n: i for i, n in enumerate(LAYOUT)}


def param(P, name):
    """The entry ``name`` of a parameter vector P (SX/MX/DM) laid out as :data:`LAYOUT`."""
    return P[_IDX[name]]


def _params(P, *names):
    return ca.vertcat(*[param(P, n) for n in names])


@functools.lru_cache(maxsize=None)
def controller_init() -> ca.Function:
    """``ctrl_init(y0, P) -> c0``: the controller state at t = 0 for the measured state y0.

    The derivative memories start from the initial error (no kick from the step at t = 0), the
    previous rates from the initial rates, IN from the AFC's estimate and learning switched on.
    """
    y0 = ca.SX.sym("y0", 4)
    P = ca.SX.sym("P", len(LAYOUT))
    r = _params(P, "sim.ref_pitch", "sim.ref_yaw")
    e0 = r - y0[:2]
    mode = param(P, "pid.derivative")
    s0 = ca.if_else(mode > 0.5, -y0[:2], e0)
    u_ff0 = param(P, "sim.start_trimmed") * feedforward()(y0[0], param(P, "pid.k_ff"),
                                                           param(P, "nom.ff_gain"))
    c0 = ca.vertcat(0, s0[0], 0, 0, s0[1], 0, y0[2], y0[3],
                    param(P, "nom.in_pitch"), param(P, "nom.in_yaw"), 1, 1, e0[0], e0[1],
                    u_ff0, 0, 0)
    return ca.Function("ctrl_init", [y0, P], [c0], ["y0", "P"], ["c0"])


@functools.lru_cache(maxsize=None)
def controller_step(scheme: str, build_key: tuple = (41, "paper", 41)) -> ca.Function:
    """The controller step of ``scheme`` (one of :data:`twinrotor.params.CONTROLLERS`).

    ``build_key`` = (FL grid, Kd rules, ST grid), :meth:`twinrotor.params.Config.build_key`.
    """
    if scheme not in CONTROLLERS:
        raise ValueError(f"unknown controller {scheme!r}; valid: {', '.join(CONTROLLERS)}")
    fl_grid, kd_rules, st_grid = build_key
    c = ca.SX.sym("c", NC)
    y = ca.SX.sym("y", 4)
    tau_meas = ca.SX.sym("tau_meas", 2)
    k = ca.SX.sym("k")
    P = ca.SX.sym("P", len(LAYOUT))
    dt = param(P, "sim.dt")
    t = k * dt
    r = _params(P, "sim.ref_pitch", "sim.ref_yaw")
    e = r - y[:2]
    e_prev = c[12:14]
    J_nom = _params(P, "nom.J_pitch", "nom.J_yaw")

    # -- gains: Table 4, or fuzzy-scheduled (eqs 25-27)
    kp = _params(P, "pid.kp_pitch", "pid.kp_yaw")
    ki = _params(P, "pid.ki_pitch", "pid.ki_yaw")
    kd = _params(P, "pid.kd_pitch", "pid.kd_yaw")
    if scheme == "st-pid-afc":
        table = fuzzy.st_gain_table(st_grid, kd_rules)
        e_n = e / param(P, "st.e_scale")
        de_n = (e - e_prev) / dt / param(P, "st.de_scale")
        kps, kds, kis = [], [], []
        for i in range(2):
            out = table(e_n[i], de_n[i])
            kp_n, kd_n, rho = out[0], out[1], out[2]
            kp_i = kp[i] * (param(P, "st.kp_min") + kp_n * (param(P, "st.kp_max") - param(P, "st.kp_min")))
            kd_i = kd[i] * (param(P, "st.kd_min") + kd_n * (param(P, "st.kd_max") - param(P, "st.kd_min")))
            kps.append(kp_i)
            kds.append(kd_i)
            kis.append(kp_i**2 / (rho * kd_i))  # eq. (27)
        kp, kd, ki = ca.vertcat(*kps), ca.vertcat(*kds), ca.vertcat(*kis)

    # -- PID per axis (eq. 13)
    opts = _params(P, "pid.derivative", "pid.d_filter", "pid.anti_windup", "sim.dt")
    pid = pid_step()
    c_pid, u_pid = [], []
    for i in range(2):
        ci = c[NC_PID * i:NC_PID * (i + 1)]
        cn, ui, _ = pid(ci, e[i], y[i], ca.vertcat(kp[i], ki[i], kd[i]), opts, c[15 + i])
        c_pid.append(cn)
        u_pid.append(ui)
    u_pid = ca.vertcat(*u_pid)
    u_ff = feedforward()(y[0], param(P, "pid.k_ff"), param(P, "nom.ff_gain"))  # eq. (16)

    # -- AFC (eqs 17-21)
    IN = c[8:10]
    il_on = c[10:12]
    IN_next, il_next = IN, il_on
    if scheme in ("pid-afc", "pid-afc-il"):
        IN = c[8:10]
    elif scheme == "pid-afc-fl":
        table = fuzzy.fl_in_table(fl_grid)
        lo, hi = param(P, "fl.in_min"), param(P, "fl.in_max")
        ns = [table(ca.fabs(e[i]) / param(P, "fl.e_scale"), ca.fabs(y[i]) / param(P, "fl.y_scale"))
              for i in range(2)]
        IN = J_nom * (lo + ca.vertcat(*ns) * (hi - lo))
        IN_next = IN
    elif scheme == "st-pid-afc":
        IN = c[8:10]
    if scheme == "pid":
        q_star = ca.SX.zeros(2)
        d_est = ca.SX.zeros(2)
    else:
        alpha_meas = (y[2:4] - c[6:8]) / dt  # one sample old
        K_nom = ca.reshape(_params(P, "nom.K_00", "nom.K_10", "nom.K_01", "nom.K_11"), 2, 2)
        ff_torque = ca.mtimes(K_nom, ca.vertcat(c[14], 0))
        tau_afc = tau_meas - (1 - param(P, "afc.ff_in_estimate")) * ff_torque
        WF = _params(P, "afc.weight_pitch", "afc.weight_yaw")
        q_star, d_est = afc_estimate()(tau_afc, alpha_meas, IN, WF)
    if scheme == "pid-afc-il":
        ilf = il_update()
        lims = ca.vertcat(param(P, "il.in_min"), param(P, "il.in_max"))
        nxt = []
        for i, ax in enumerate(("pitch", "yaw")):
            g = _params(P, f"il.phi_{ax}", f"il.psi_{ax}", "il.stop_error", "il.stop_time")
            nxt.append(ilf(IN[i], il_on[i], e[i], e_prev[i], t, g, J_nom[i] * lims, dt))
        IN_next = ca.vertcat(nxt[0][0], nxt[1][0])
        il_next = ca.vertcat(nxt[0][1], nxt[1][1])
    Kinv = ca.reshape(_params(P, "nom.Kinv_00", "nom.Kinv_10", "nom.Kinv_01", "nom.Kinv_11"), 2, 2)
    u_afc = ca.mtimes(Kinv, q_star)
    u_cmd = u_pid + ca.vertcat(u_ff, 0) + u_afc
    u_max = _params(P, "plant.u_p_max", "plant.u_y_max")
    u = ca.fmin(ca.fmax(u_cmd, -u_max), u_max)
    sat = ca.if_else(u_cmd > u_max, 1, 0) - ca.if_else(u_cmd < -u_max, 1, 0)
    c_next = ca.vertcat(c_pid[0], c_pid[1], y[2:4], IN_next, il_next, e, u_ff, sat)
    w = ca.vertcat(IN, kp, ki, kd, d_est, u_pid, u_ff, u_afc)
    name = "ctrl_" + scheme.replace("-", "_")
    return ca.Function(name, [c, y, tau_meas, k, P], [c_next, u, w],
                       ["c", "y", "tau_meas", "k", "P"], ["c_next", "u", "w"])
