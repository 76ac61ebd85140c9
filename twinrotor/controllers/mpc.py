"""``mpc``: linear model-predictive control with hard voltage limits, soft pitch and rate limits, on
the plant in use, offset-free through a Kalman filter's disturbance estimate.

The prediction model is the design model of :mod:`twinrotor.controllers.design`: ``ca.jacobian``
of the simulation's own plant step (RK4, with the rotors' thrust lag ``actuator.tau_*`` when
``actuator.model = lag``, as under ``--rig quanser`` or an identified configuration) of the
configuration's nominal plant at the hover trim at ``mpc.theta_design`` (0 rad), composed over
the MPC's period ``mpc.period`` (20 ms) with the I/O delay (``sim.io_delay``, up to one period:
the last command as a state), the pitch gravity feed-forward u_ff = m g l_cm cos(theta) / K_pp
(eq. 16) inside it (the MPC decides the voltages on top of the feed-forward), and, where
``mpc.q_int_*`` weight them, augmented with the integrals of the angle errors,
q_{k+1} = q_k + T_s (y_k - r) (rad s).

The state comes from the Kalman filter of :mod:`twinrotor.controllers.kalman` run at the MPC's
samples (``mpc.observer = kalman``): angles, rates, thrust voltages and the input disturbance
torques d from the encoders' angles. The steady state the MPC regulates to holds the reference
against the estimated torques in the nominal plant, u_s = -K^-1 (tau_g(r) + d), x_s = [r, 0,
0, u_s]: the prediction includes the disturbance, and the tracking is offset-free without
integral states (``mpc.q_int_* = 0`` leaves them out, and with them their slow mode, which the
rig's settings do). ``mpc.observer = loop`` uses the loop estimator's rates, the thrust of the
lag model and no disturbance estimate (then the integrals make it offset-free).

Each period the MPC solves, in deviation variables about that steady state, the condensed
quadratic programme::

    min_v  sum_{k<N} x_k' Q x_k + du_k' R du_k + x_N' P x_N  + rho sum over the soft rows of
           max(0, |z| - z_max)^2
    s.t.   -u_max <= u_ff + u_s + du_k <= u_max         (hard: the amplifier limits)

over N = ``mpc.horizon`` samples (30: 0.6 s) with the moves blocked into ``mpc.moves`` (4) blocks
of 1, 2, 4, ... samples (the last to the horizon's end), P the discrete Riccati solution of the
unconstrained problem (so that without active constraints the MPC is the infinite-horizon LQR of
its blocked moves), and soft rows z: the predicted pitch within +/- ``mpc.theta_limit`` (35 deg,
inside the 40.5 deg stops) at every one of the N samples of the horizon, and the predicted pitch
and yaw rates within ``mpc.rate_max_*`` at :data:`N_RATE_POINTS` (3) samples spread over it,
with the quadratic exterior penalty ``mpc.rho``.

The default weights are Quanser's LQR weights on the angles and rates (those of ``lqr-i``'s lab
design), heavier integral weights (``mpc.q_int_* = 400``) and lighter voltage weights
(``mpc.r_* = 0.2``), none on the thrust and the past command; the filter's process noise
``mpc.kf_dist_*`` = 0.85, 0.9 N m/s^0.5, ``mpc.kf_torque_*`` = 0.0005, 0.004 N m s^0.5.
``--rig quanser`` (:mod:`twinrotor.rig`) sets the rig's: Q = diag(12000, 8800, 30, 100),
R = diag(0.11, 0.3), no integral states, a 10 ms period, 15 samples of horizon (0.15 s, with
the Riccati terminal weight), 12 iterations and rho = 1e4, chosen under the pulse disturbance
for the smallest disturbance-induced error with a voltage chatter below 0.8 V
(``python scripts/rig_disturbance.py``; at 20 ms the same search ended at about 0.72 deg of yaw
error). The soft limits hold with a stiff penalty: the constraint study keeps the pitch within
its soft limit plus 0.5 deg with rho = 1e5, and the default 1e3 lets it pass by 2 deg.

The solver is an accelerated projected gradient (FISTA) with a fixed number of iterations
``mpc.iterations`` (15), step 1/L with L the largest eigenvalue of the penalised Hessian. It starts
from the better (by the cost) of the unconstrained solution clipped to the limits and the previous
period's solution shifted by one block (the warm start). Every iterate is projected onto the
voltage limits, so the command never exceeds them, converged or not; when the fixed-point
residual of the last projected-gradient step (how far it moved its point, in volts) exceeds
``mpc.tol`` (0.01 V), the last iterate is used and the internal ``mpc_converged`` is 0 (the
residual is logged as ``mpc_residual``). Each gradient step is ``Mw w + c + Bt clip(z)``: the
penalty's gradient split into its linear part, folded with the step 1/L into ``Mw`` (a derived
matrix), and the soft rows clipped to their ranges. Without an active
constraint the unconstrained solution is the exact minimiser: where it lies within the voltage
limits with every soft row within its range (the internal ``mpc_unconstrained`` is 1; one matrix
product, Sx + Svw Kw, gives its soft rows) the command is it, exactly, with no iteration and a
residual of 0, and the MPC is the linear controller du = K_mpc x (:func:`mpc_design` gives
K_mpc), which with the filter is what ``twinrotor margins`` analyses (at its sample period,
:meth:`MPC.analysis_config`). The compiled loops run, at the samples, the step built with that
condition the constant 1 (:meth:`twinrotor.controllers.base.StepContext.shortcut`), and the
whole step only for a group of lanes where a lane's limit is active: the same result bit for
bit, without the iterations' work where no limit binds (about 94 % of the samples of the
benchmark's random disturbance). The exported controller runs the whole step (its worst case
is the fixed count).

The solver is written in CasADi operations, so it is part of the loop's one expression graph: the
generated C loop, the SIMD lanes, the sweeps and ``export-controller`` run it as they run every
scheme (no allocation, a fixed operation count: the worst case is the fixed iteration count).
CasADi's ``qrqp`` active-set solver generates C too, but as a Function with data-dependent
iterations it cannot be inlined in the loop's expression graph that the lanes vectorise; the tests
check this solver's solution against ``qrqp`` on the same QP.

The MPC holds its command between its samples: ``mpc.period`` is a multiple of ``sim.dt``, and the
step recomputes (the filter, the target, the solve) only at the samples k = 0, m, 2m, ...
(m = period / dt), through :meth:`twinrotor.controllers.base.StepContext.every`, which any scheme
can use; the compiled loops run, between the samples, the step built with that flag the constant
0, where no solve and no filter update is left (:attr:`twinrotor.closed_loop.ClosedLoop.step_hold`).
"""

from __future__ import annotations

import functools
import math
import warnings

import casadi as ca
import numpy as np

from twinrotor.components import (
    Derived, Param, Signal, Size, State, axis_signals, axis_states, register,
)
from twinrotor.controllers.base import Scheme, sample_multiple
from twinrotor.controllers.design import (
    config_model, embed, io_delay, kalman_design, matrix_derived, per_config, read_matrix,
)
from twinrotor.controllers.design import PLANT_STATES
from twinrotor.controllers.kalman import ModelObserver, chain_names, target
from twinrotor.controllers.pid import feedforward
from twinrotor.errors import TwinrotorInputError

__all__ = ["MPC", "MPC_PARAMS", "mpc_design", "mpc_filter", "MPCDesign", "MAX_MOVES", "MAX_HORIZON",
           "N_RATE_POINTS", "block_lengths"]

#: Largest number of blocked moves per axis (the state holds the previous solution's moves).
MAX_MOVES = 6
#: Largest horizon (MPC samples): the pitch's soft rows are one per sample of it.
MAX_HORIZON = 100
#: Samples of the horizon at which the rates' soft limits are imposed (each rate).
N_RATE_POINTS = 3
#: The past commands the MPC holds: one period (an I/O delay up to mpc.period).
MPC_PAST = 1
#: The state of the prediction (columns of the QP's maps): the plant, the past command, the
#: integrals.
_AUG = PLANT_STATES + chain_names(MPC_PAST) + ("q_theta", "q_psi")
_NX = len(_AUG)

MPC_PARAMS = (
    Param("mpc.period", 0.02, "s", "MPC sample period: a multiple of sim.dt; the command is held "
          "between samples", lo=0.0, lo_open=True, hi=1.0),
    Param("mpc.horizon", 30, "-", "prediction horizon (MPC samples)", lo=10, hi=MAX_HORIZON,
          integer=True, build=True),
    Param("mpc.moves", 4, "-", "blocked moves per axis (blocks of 1, 2, 4, ... samples)", lo=1,
          hi=MAX_MOVES, integer=True, build=True),
    Param("mpc.iterations", 15, "-", "fixed iterations of the QP solver per sample (the worst "
          "case)", lo=1, hi=500, integer=True, build=True),
    Param("mpc.q_theta", 200.0, "1/rad^2", "state weight, pitch angle error", lo=0.0, hi=1e6,
          tunable=True),
    Param("mpc.q_psi", 200.0, "1/rad^2", "state weight, yaw angle error", lo=0.0, hi=1e6,
          tunable=True),
    Param("mpc.q_theta_dot", 100.0, "s^2/rad^2", "state weight, pitch rate", lo=0.0, hi=1e6,
          tunable=True),
    Param("mpc.q_psi_dot", 100.0, "s^2/rad^2", "state weight, yaw rate", lo=0.0, hi=1e6,
          tunable=True),
    Param("mpc.q_int_theta", 400.0, "1/(rad^2 s^2)", "weight of the pitch error integral (0 for "
          "both: no integral states; the disturbance estimate makes the tracking offset-free)",
          lo=0.0, hi=1e7, tunable=True),
    Param("mpc.q_int_psi", 400.0, "1/(rad^2 s^2)", "weight of the yaw error integral (0 for "
          "both: no integral states)", lo=0.0, hi=1e7, tunable=True),
    Param("mpc.r_pitch", 0.2, "1/V^2", "input weight, pitch voltage", lo=1e-6, hi=1e6,
          tunable=True),
    Param("mpc.r_yaw", 0.2, "1/V^2", "input weight, yaw voltage", lo=1e-6, hi=1e6, tunable=True),
    Param("mpc.theta_limit", math.radians(35.0), "rad", "soft limit of the predicted pitch "
          "(+/-)", lo=0.0, lo_open=True, hi=math.pi / 2),
    Param("mpc.rate_max_pitch", 3.0, "rad/s", "soft limit of the predicted pitch rate (+/-)",
          lo=0.0, lo_open=True, hi=1e3),
    Param("mpc.rate_max_yaw", 3.0, "rad/s", "soft limit of the predicted yaw rate (+/-)",
          lo=0.0, lo_open=True, hi=1e3),
    Param("mpc.rho", 1e3, "1/rad^2", "weight of the soft limits' quadratic penalty", lo=0.0,
          hi=1e9),
    Param("mpc.int_limit", 10.0, "rad s", "limit of each integral state (+/-)", lo=0.0,
          lo_open=True, hi=1e6),
    Param("mpc.tol", 0.01, "V", "residual below which a solve counts as converged", lo=0.0,
          lo_open=True, hi=1e3),
    Param("mpc.theta_design", 0.0, "rad", "pitch of the linearisation the MPC predicts with",
          lo=-1.5, hi=1.5),
)


class MPCDesign:
    """The condensed QP of :class:`MPC` under one configuration (:func:`mpc_design`).

    Attributes
    ----------
    Ts : float
        Sample period (s).
    model : DesignModel
        The prediction's design model (:mod:`twinrotor.controllers.design`).
    names : tuple of str
        The augmented model's states (the plant's, the past commands, the integrals).
    Ad, Bd : ndarray
        The augmented discrete model with the feed-forward inside (state ``names``).
    blocks : list of int
        Lengths of the blocked moves (samples).
    H, F : ndarray
        The QP's Hessian (n x n) and linear map (n x len(names)): cost 1/2 v'Hv + (F x)'v,
        n = 2 moves.
    K_unc : ndarray
        -H^-1 F: the unconstrained solution; its first two rows are K_mpc.
    Sx, Sv : ndarray
        The soft rows z = Sx x + Sv v: the pitch at every sample of the horizon, then the pitch
        rate and the yaw rate at each of ``rate_points``.
    points, rate_points : list of int
        The horizon samples of the pitch rows (1 .. N) and of the rate rows.
    inv_L : float
        Step of the projected gradient, 1 / lambda_max(H + 2 rho Sv'Sv).
    Hw, Fw, Kw, Svw, D : ndarray
        The problem in the Jacobi-scaled variable w, v = D w (the solver's).
    Mw : ndarray
        I - inv_L (Hw + 2 rho Svw'Svw) (n x n): the gradient step's linear part in w, so that
        w - inv_L grad(w) = Mw w - inv_L (Fw x + 2 rho Svw' Sx x) + 2 rho inv_L Svw' clip(z).
    P : ndarray
        The terminal weight (the discrete Riccati solution).
    Fx, Kx, Sxx, Szx : ndarray
        F, -H^-1 F (scaled: Kw), Sx and Sx + Svw Kw (the soft rows under the unconstrained
        solution) in the fixed layout of the step's state (the plant's states, the past command,
        the integrals).
    """

    def __init__(self, **kw):
        self.__dict__.update(kw)

    @property
    def K_mpc(self) -> np.ndarray:
        """The unconstrained MPC's gain on the augmented state ``names`` (2 x n, V per state
        unit)."""
        return self.K_unc[:2]


def block_lengths(horizon: int, moves: int) -> list[int]:
    """Lengths of the blocked moves: 1, 2, 4, ... and the rest of the horizon in the last."""
    out, left = [], horizon
    for j in range(moves - 1):
        n = min(2 ** j, left - (moves - 1 - j))
        out.append(max(n, 1))
        left -= out[-1]
    out.append(left)
    return out


@per_config
def mpc_design(config) -> MPCDesign:
    """The MPC's prediction model and condensed QP under ``config`` (module docstring)."""
    v = config.value
    model = config_model(config, float(v("mpc.theta_design")), Ts=float(v("mpc.period")))
    key = (model, int(v("mpc.horizon")), int(v("mpc.moves")),
           tuple(float(v(f"mpc.q_{n}")) for n in ("theta", "psi", "theta_dot", "psi_dot",
                                                   "int_theta", "int_psi")),
           (float(v("mpc.r_pitch")), float(v("mpc.r_yaw"))), float(v("mpc.rho")))
    return _design(*key)


@functools.lru_cache(maxsize=32)
def _design(model, N, moves, q, r, rho):
    import scipy.linalg as sla

    Ts = model.Ts
    # the integral states only where they are weighted (unweighted, their pole at 1 would be
    # neither controlled nor stable)
    Ad, Bd, names = model.augmented(integrals=q[4] + q[5] > 0)
    nx = len(names)
    w = {"theta": q[0], "psi": q[1], "theta_dot": q[2], "psi_dot": q[3], "q_theta": q[4],
         "q_psi": q[5]}
    Q, R = np.diag([w.get(n, 0.0) for n in names]), np.diag(r)
    try:
        with warnings.catch_warnings():  # a degenerate weight: the failure is reported below
            warnings.simplefilter("ignore", RuntimeWarning)
            P = sla.solve_discrete_are(Ad, Bd, Q, R)
    except (ValueError, np.linalg.LinAlgError) as exc:
        weights = ", ".join(f"mpc.{k} = {x:g}" for k, x in zip(
            ("q_theta", "q_psi", "q_theta_dot", "q_psi_dot", "q_int_theta", "q_int_psi",
             "r_pitch", "r_yaw"), tuple(q) + tuple(r)))
        raise TwinrotorInputError(f"the MPC's terminal weight (discrete Riccati equation) has no "
                                  f"solution for {weights}: weight the angles, and the integrals "
                                  f"either well above 0 or not at all (0 for both) "
                                  f"({type(exc).__name__})") from None
    blocks = block_lengths(N, moves)
    n = 2 * moves
    T = np.zeros((2 * N, n))  # du_k = T v
    k = 0
    for j, length in enumerate(blocks):
        for _ in range(length):
            T[2 * k:2 * k + 2, 2 * j:2 * j + 2] = np.eye(2)
            k += 1
    # predictions x_k = Phi_k x0 + Gam_k du, k = 0..N
    Phi = [np.eye(nx)]
    Gam = [np.zeros((nx, 2 * N))]
    for k in range(N):
        Phi.append(Ad @ Phi[-1])
        G = Ad @ Gam[-1]
        G[:, 2 * k:2 * k + 2] += Bd
        Gam.append(G)
    Hs = np.zeros((2 * N, 2 * N))
    Fs = np.zeros((2 * N, nx))
    for k in range(1, N + 1):
        W = P if k == N else Q
        Hs += Gam[k].T @ W @ Gam[k]
        Fs += Gam[k].T @ W @ Phi[k]
    Hs += np.kron(np.eye(N), R)
    H = 2.0 * T.T @ Hs @ T
    F = 2.0 * T.T @ Fs
    H = 0.5 * (H + H.T)
    K_unc = -np.linalg.solve(H, F)
    points = list(range(1, N + 1))
    rate_points = [int(round(N * (i + 1) / N_RATE_POINTS)) for i in range(N_RATE_POINTS)]
    i_th, i_thd, i_psd = (names.index(s) for s in ("theta", "theta_dot", "psi_dot"))
    rows = [(i_th, kk) for kk in points] + [(i, kk) for i in (i_thd, i_psd) for kk in rate_points]
    Sx = np.vstack([Phi[kk][i] for i, kk in rows])
    Sv = np.vstack([(Gam[kk] @ T)[i] for i, kk in rows])
    # Jacobi scaling v = D w (boxes stay boxes): the long last block would otherwise dominate
    # the Hessian; with the defaults it takes the penalised condition number from ~2e3 to ~50
    Dg = 1.0 / np.sqrt(np.diag(H + 2.0 * rho * Sv.T @ Sv))
    Hw, Fw, Svw = Dg[:, None] * H * Dg[None, :], Dg[:, None] * F, Sv * Dg[None, :]
    Hp = Hw + 2.0 * rho * Svw.T @ Svw  # the penalised Hessian with every soft row outside
    L = float(np.max(np.linalg.eigvalsh(Hp)))
    Mw = np.eye(n) - Hp / L
    Kw = K_unc / Dg[:, None]
    return MPCDesign(Ts=Ts, model=model, names=names, Ad=Ad, Bd=Bd, blocks=blocks, H=H, F=F,
                     K_unc=K_unc, Sx=Sx, Sv=Sv, inv_L=1.0 / L, P=P, points=points,
                     rate_points=rate_points, D=Dg[None, :], Hw=Hw, Fw=Fw, Kw=Kw, Svw=Svw,
                     Mw=Mw, Fx=embed(Fw, names, _AUG), Kx=embed(Kw, names, _AUG),
                     Sxx=embed(Sx, names, _AUG), Szx=embed(Sx + Svw @ Kw, names, _AUG))


def _scalar(name, config):
    return float(getattr(mpc_design(config), name))


@per_config
def mpc_filter(config):
    """``(model, Kf)``: the design model the Kalman filter runs on and its steady-state gain
    (:func:`~twinrotor.controllers.design.kalman_design`)."""
    model = mpc_design(config).model
    return model, kalman_design(config, model, "mpc")[0]


_NV = 2 * MAX_MOVES
_NZ = MAX_HORIZON + 2 * N_RATE_POINTS
#: The QP's matrices as derived entries ``mpc.<name>_<i>_<j>``: attribute of the design, shape.
_MATRICES = {"Mw": ("Mw", (_NV, _NV)), "Fw": ("Fx", (_NV, _NX)),
             "Kw": ("Kx", (_NV, _NX)), "Svw": ("Svw", (_NZ, _NV)), "D": ("D", (1, _NV))}
_OBSERVER = ModelObserver("mpc", mpc_filter, dist=(0.85, 0.9), torque=(0.0005, 0.004),
                          n_past=MPC_PAST)


@per_config
def _rows_matrix(config, name):
    """A soft-row matrix in the fixed layout: the pitch rows padded to MAX_HORIZON, then the
    rate rows."""
    d = mpc_design(config)
    M = getattr(d, name)
    N = len(d.points)
    out = np.zeros((_NZ, M.shape[1]))
    out[:N], out[MAX_HORIZON:] = M[:N], M[N:]
    return out


_DERIVED = tuple(
    d for key, (attr, shape) in _MATRICES.items() if key != "Svw"
    for d in matrix_derived("mpc", key, shape, lambda c, attr=attr: getattr(mpc_design(c), attr),
                            f"MPC design: {attr}")) + (
    matrix_derived("mpc", "Sx", (_NZ, _NX), lambda c: _rows_matrix(c, "Sxx"),
                   "MPC design: soft rows' state map")
    + matrix_derived("mpc", "Svw", (_NZ, _NV), lambda c: _rows_matrix(c, "Svw"),
                     "MPC design: soft rows' move map")
    + matrix_derived("mpc", "Sz", (_NZ, _NX), lambda c: _rows_matrix(c, "Szx"),
                     "MPC design: soft rows' state map under the unconstrained solution")
    + (Derived("mpc.inv_L", "-", "step of the projected gradient",
               functools.partial(_scalar, "inv_L")),
       Derived("mpc.integrals", "-", "1 where the design has the integral states (mpc.q_int_* "
               "weighted), else 0: unweighted, they stay 0",
               lambda c: float("q_theta" in mpc_design(c).names)),
       Derived("mpc.u_max_pitch", "V", "the controller's pitch voltage limit",
               lambda c: float(c.plant.u_p_max)),
       Derived("mpc.u_max_yaw", "V", "the controller's yaw voltage limit",
               lambda c: float(c.plant.u_y_max)))
    + _OBSERVER.derived)


class MPC(Scheme):
    """Linear MPC with hard voltage limits and soft pitch and rate limits (module docstring)."""

    name = "mpc"
    description = ("linear MPC: condensed QP on the design model (rotor lag, delay) with a Kalman "
                   "filter's disturbance estimate and integral states, hard voltage limits, soft "
                   "pitch and rate limits")
    params = MPC_PARAMS + _OBSERVER.params
    derived = _DERIVED
    state = (*axis_states("q", "rad s", "integral of the angle error y - r"),
             *(State(f"v{j}_{ax}", "V", f"previous solution's move {j} ({ax}), the warm start")
               for j in range(MAX_MOVES) for ax in ("theta", "psi")),
             # counters, not dynamics: held out of the linear analysis
             State("mpc_solves", "-", "solves so far", frozen=True),
             State("mpc_unconverged", "-", "solves so far that ended above mpc.tol", frozen=True),
             # the last solve's, logged between the samples (where no solve runs)
             State("mpc_last_residual", "V", "the last solve's mpc_residual", frozen=True),
             State("mpc_last_converged", "-", "the last solve's mpc_converged", init=1.0,
                   frozen=True),
             *_OBSERVER.state)
    internals = (Signal("u_ff", "V", "gravity feed-forward voltage"),
                 Signal("mpc_residual", "V", "fixed-point residual of the solve's last "
                        "projected-gradient step (between the samples: the last solve's)"),
                 Signal("mpc_converged", "-", "1 when the residual is below mpc.tol, else 0 "
                        "(the last iterate is used; between the samples: the last solve's)"),
                 Signal("mpc_sample", "-", "1 at the MPC's samples, 0 where the command is held"),
                 Signal("mpc_unconstrained", "-", "1 where no limit is active at the solution "
                        "(the unconstrained solution, within the voltage limits and every soft "
                        "row within its range: the QP's minimiser, used exactly without "
                        "iterations), else 0 (and 0 between the samples)"),
                 Signal("mpc_shortcut", "-", "1 where the step computes no iteration: between "
                        "the samples, and at a sample where mpc_unconstrained is 1 (the compiled "
                        "loops' shortcut build, StepContext.shortcut)"),
                 *axis_signals("d_hat", "N m", "Kalman filter's disturbance torque estimate "
                               "(between the samples: the last one's)"))

    def generated_size(self, build):
        """The step's operations from its build options: with n = 2 ``mpc.moves`` variables and
        nz = ``mpc.horizon`` + 2 :data:`N_RATE_POINTS` soft rows, the set-up (the filter, the
        steady state, the warm starts and their costs, the gradient's constant, the test of the
        unconstrained solution) about 500 + 85 n + 5 n^2 + 70 nz + 6 nz n, and each of the
        ``mpc.iterations``
        projected-gradient steps (Mw w + c + Bt clip(z), z = z0 + Sv w and the projection)
        1 + 5 n + 2 n^2 + 2 nz + 4 nz n (fitted to the built step's count on the rig for
        n = 2 .. 12 and horizons of 10 .. 60; 5 % added)."""
        n = 2 * int(build.get("mpc.moves", 4))
        nz = int(build.get("mpc.horizon", 30)) + 2 * N_RATE_POINTS
        it = int(build.get("mpc.iterations", 15))
        setup = math.ceil(1.05 * (500 + 85 * n + 5 * n * n + 70 * nz + 6 * nz * n))
        per = math.ceil(1.05 * (1 + 5 * n + 2 * n * n + 2 * nz + 4 * nz * n))
        return (Size(setup, driver="mpc.horizon"), Size(it * per, driver="mpc.iterations"))

    def validate(self, config) -> None:
        m = sample_multiple(config, "mpc.period")
        if io_delay(config) > MPC_PAST * m:
            raise TwinrotorInputError(f"sim.io_delay = {io_delay(config)}: the MPC's design holds "
                                      f"one past command, so the delay may be at most one period "
                                      f"(mpc.period / sim.dt = {m} samples)")
        mpc_design(config)
        mpc_filter(config)

    def init(self, ctx):
        _OBSERVER.init(ctx)

    def final_metrics(self, z, P) -> dict:
        """``solver_unconverged_fraction``: the share of the run's solves that ended above
        ``mpc.tol`` (a run warns above 5 %)."""
        return {"solver_unconverged_fraction": z["c.mpc_unconverged"] / max(z["c.mpc_solves"], 1.0)}

    def export_notes(self, config) -> str:
        """The solver's fixed (worst-case) iteration count and the hold, for the export."""
        v = config.value
        m = int(round(v("mpc.period") / v("sim.dt")))
        return (f"MPC: each solve runs exactly {int(v('mpc.iterations'))} projected-gradient "
                f"iterations (the worst case is the fixed count; no allocation, a fixed operation "
                f"count), on {2 * int(v('mpc.moves'))} variables; the command (and its Kalman "
                f"filter) is recomputed every {m} samples (mpc.period = {v('mpc.period'):g} s) "
                "and held between them.")

    def analysis_config(self, config):
        """The configuration the linear analysis uses: the loop sampled at the MPC's period (its
        command is held over the period, so the loop is linear time-invariant at that period).
        An I/O delay of d samples of ``sim.dt`` becomes ceil(d dt / Ts) whole periods there (the
        analysed loop's delay is at least the run's: a bound, not the exact fraction of a
        period, which the sampled loop cannot hold)."""
        Ts, dt = float(config.value("mpc.period")), float(config.value("sim.dt"))
        m = int(round(Ts / dt))
        # the metrics do not enter the linear analysis; the jerk filter must stay slow beside Ts
        jerk = min(float(config.value("metrics.jerk_bandwidth")), 0.25 / Ts)
        return config.with_overrides({"sim.dt": Ts, "mpc.period": Ts,
                                      "metrics.jerk_bandwidth": jerk,
                                      "sim.io_delay": -(-io_delay(config) // m)})

    def step(self, ctx):
        Nu = int(ctx.build("mpc.moves"))
        N = int(ctx.build("mpc.horizon"))
        iters = int(ctx.build("mpc.iterations"))
        n = 2 * Nu
        p = ctx.param
        slow = ctx.every(p("mpc.period"))
        Ts = p("mpc.period")

        # the columns of the prediction's state the build's model has: the thrust voltages only
        # with the rotor lag, the past command only with an I/O delay (structural zeros else)
        lag, delayed = ctx.build("actuator.model") == "lag", int(ctx.build("sim.io_delay")) > 0
        cols = [j for j, s in enumerate(_AUG) if (lag or not s.startswith("thrust"))
                and (delayed or not s.startswith("c1"))]

        def matrix(name, ni, nj, rows=None, state=False):
            M = read_matrix(ctx, "mpc", name, (_NZ if rows else ni, nj),
                            rows=(list(range(N)) + list(range(MAX_HORIZON, _NZ))) if rows
                            else None, cols=cols if state else None)
            return ca.vertcat(M[:N, :], M[MAX_HORIZON:, :]) if rows else M

        # the scaled problem in w, v = D w
        F = matrix("Fw", n, _NX, state=True)
        K_unc = matrix("Kw", n, _NX, state=True)
        Sx = matrix("Sx", None, _NX, rows=True, state=True)
        Sv = matrix("Svw", None, n, rows=True)
        D = ca.vertcat(*[p(f"mpc.D_0_{j}") for j in range(n)])
        inv_L, rho = p("mpc.inv_L"), p("mpc.rho")
        u_max = ca.vertcat(p("mpc.u_max_pitch"), p("mpc.u_max_yaw"))
        y, r = ctx.y, ctx.r
        q = ctx.state("q")
        post = _OBSERVER.correct(ctx)
        x_hat, d_hat = post[0:6], post[6:8]
        ctx.log("d_hat", ca.if_else(slow, d_hat, ca.vertcat(ctx.state("kf_d_theta"),
                                                            ctx.state("kf_d_psi"))))
        u_s, x_s = target(ctx, r, d_hat)
        chain = _OBSERVER.chain(ctx)
        xa = ca.vertcat(x_hat - x_s, chain - ca.repmat(u_s, MPC_PAST, 1), q)
        u_ff = feedforward()(y[0], 1.0, ctx.nom.ff_gain)
        ctx.log("u_ff", u_ff)
        base = ca.vertcat(u_ff - feedforward()(r[0], 1.0, ctx.nom.ff_gain), 0) + u_s
        lo = ca.repmat(-u_max - base, Nu, 1) / D
        hi = ca.repmat(u_max - base, Nu, 1) / D
        clip = lambda w: ca.fmin(ca.fmax(w, lo), hi)
        g = ca.mtimes(F, xa)
        z0 = ca.mtimes(Sx, xa)
        th_lim, rates = p("mpc.theta_limit"), ca.vertcat(p("mpc.rate_max_pitch"),
                                                         p("mpc.rate_max_yaw"))
        z_hi = ca.vertcat(ca.repmat(th_lim - r[0], N, 1),
                          ca.repmat(rates[0], N_RATE_POINTS, 1),
                          ca.repmat(rates[1], N_RATE_POINTS, 1))
        z_lo = ca.vertcat(ca.repmat(-th_lim - r[0], N, 1),
                          ca.repmat(-rates[0], N_RATE_POINTS, 1),
                          ca.repmat(-rates[1], N_RATE_POINTS, 1))

        def clip_z(z):  # the soft rows' nearest point in their ranges (z_lo < z_hi)
            return ca.fmin(ca.fmax(z, z_lo), z_hi)

        def cost(w, z):  # z = z0 + Sv w; w'Hw w = w'(I - M) w / inv_L - 2 rho |Sv w|^2
            e, s = z - clip_z(z), z - z0
            quad = (ca.dot(w, w) - ca.dot(w, ca.mtimes(M, w))) / inv_L - 2.0 * rho * ca.dot(s, s)
            return 0.5 * quad + ca.dot(g, w) + rho * ca.dot(e, e)

        # the gradient step w - inv_L grad(w) = M w + c + Bt clip_z(z), z = z0 + Sv w: the
        # penalty's gradient 2 rho Sv'(z - clip_z(z)) split into its linear part (in M) and the
        # clipped rows, every scalar folded into M (a parameter), Bt and c (once a sample)
        M = matrix("Mw", n, n)
        Bt = (2.0 * rho * inv_L) * Sv.T
        c = -inv_L * g - ca.mtimes(Bt, z0)

        def gradient_step(w, z):
            return ca.mtimes(M, w) + c + ca.mtimes(Bt, clip_z(z))

        v_prev = ca.vertcat(*[ctx.state(f"v{j}_{ax}") for j in range(Nu)
                              for ax in ("theta", "psi")])
        shifted = ca.vertcat(v_prev[2:], v_prev[n - 2:]) if Nu > 1 else v_prev
        # the unconstrained solution within the voltage limits with every soft row within its
        # range is the QP's minimiser: the command is it, exactly, and no iteration runs
        w_unc = ca.mtimes(K_unc, xa)
        z_unc = ca.mtimes(matrix("Sz", None, _NX, rows=True, state=True), xa)
        within = ca.mmax(ca.vertcat(lo - w_unc, w_unc - hi, z_lo - z_unc, z_unc - z_hi)) <= 0
        ctx.log("mpc_unconstrained", ca.if_else(slow, within, 0))
        # the step needs no iteration between the samples either (nothing of the solve is used
        # there), so that a group of lanes whose samples fall apart takes the shortcut too
        free = ctx.shortcut(ca.if_else(slow, within, 1), "mpc_shortcut")
        w_a, w_b = clip(w_unc), clip(shifted / D)
        z_a, z_b = z0 + ca.mtimes(Sv, w_a), z0 + ca.mtimes(Sv, w_b)
        first = cost(w_a, z_a) <= cost(w_b, z_b)
        w, z_y = ca.if_else(first, w_a, w_b), ca.if_else(first, z_a, z_b)
        y_k, t = w, 1.0
        for _ in range(iters):  # FISTA, its momentum coefficients numbers
            w_new = clip(gradient_step(y_k, z_y))
            y_last = y_k
            t_new = 0.5 * (1.0 + math.sqrt(1.0 + 4.0 * t * t))
            y_k = w_new + ((t - 1.0) / t_new) * (w_new - w)
            z_y = z0 + ca.mtimes(Sv, y_k)
            w, t = w_new, t_new
        # the fixed-point residual of the last projected-gradient step, in volts: how far the
        # step moved its point (0 at the solution); w is the step's result
        residual = ca.if_else(free, 0, ca.mmax(ca.fabs(D * (w - y_last))))
        v = D * ca.if_else(free, w_unc, w)
        converged = ca.if_else(residual <= p("mpc.tol"), 1, 0)
        # logged: this sample's solve, or between the samples the last one's (so that the step
        # between the samples computes no solve, logged or not)
        ctx.log("mpc_residual", ca.if_else(slow, residual, ctx.state("mpc_last_residual")))
        ctx.log("mpc_converged", ca.if_else(slow, converged, ctx.state("mpc_last_converged")))
        ctx.update_at(slow, "mpc_last_residual", residual)
        ctx.update_at(slow, "mpc_last_converged", converged)
        ctx.update_at(slow, "mpc_solves", ctx.state("mpc_solves") + 1)
        ctx.update_at(slow, "mpc_unconverged", ctx.state("mpc_unconverged") + 1 - converged)
        ctx.log("mpc_sample", slow)
        u = ca.fmin(ca.fmax(base + v[0:2], -u_max), u_max)
        lim = p("mpc.int_limit")
        ctx.update_at(slow, "q", p("mpc.integrals") * ca.fmin(ca.fmax(q + Ts * (y[0:2] - r), -lim),
                                                             lim))
        for j in range(MAX_MOVES):
            for a, ax in enumerate(("theta", "psi")):
                name = f"v{j}_{ax}"
                if j < Nu:
                    ctx.update_at(slow, name, v[2 * j + a])
                else:  # a move this build does not use
                    ctx.update(name, 0)
        nxt, chain_next = _OBSERVER.predict(ctx, post, u, 1 if delayed else 0)
        _OBSERVER.update(ctx, nxt, chain_next, at=slow)
        # between the samples the last command (the chain's newest: what was computed, not
        # what the I/O delay lets through)
        return ca.if_else(slow, u, chain[0:2])

    def design(self, config) -> dict:
        """The prediction model, the blocks, the unconstrained gain and the filter (``twinrotor
        margins``)."""
        d = mpc_design(config)
        v = config.value
        out = {"mpc_gain_unconstrained": d.K_mpc.tolist(),
               "mpc_state": list(d.names), "design_model": d.model.describe(),
               "blocks": d.blocks, "sample_period_s": d.Ts, "horizon": int(v("mpc.horizon")),
               "iterations": int(v("mpc.iterations")),
               "soft_rows": {"pitch_at_samples": d.points, "rates_at_samples": d.rate_points},
               "weights": {"Q": [v(f"mpc.q_{n}") for n in ("theta", "psi", "theta_dot",
                                                            "psi_dot", "int_theta", "int_psi")],
                           "R": [v("mpc.r_pitch"), v("mpc.r_yaw")]},
               "method": "linear MPC without an active constraint is the linear controller "
                         "du = K_mpc x_aug (the unconstrained solution's first move), with "
                         "the error integrals as its state; on the design model at the hover "
                         f"trim at theta = {v('mpc.theta_design'):g} rad sampled at "
                         f"{d.Ts:g} s"}
        if v("mpc.observer") == "kalman":
            out["kalman_gain"] = mpc_filter(config)[1].tolist()
            out["kalman_state"] = list(d.model.states) + ["d_theta", "d_psi"]
        return out


MPC_SCHEME = register(MPC())
