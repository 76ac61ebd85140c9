"""The ``mpc`` scheme against independent references: its unconstrained gain and margins against
an MPC typed here (the sparse KKT system of the same QP, python-control's margins on a plant
discretised by scipy), its constrained solution against CasADi's qrqp, its hold between samples,
and its limits in the closed loop."""

import math

import casadi as ca
import control as ct
import numpy as np
import pytest
import scipy.linalg as sla

from twinrotor.analysis import loop_model, loop_transfer, margins
from twinrotor.closed_loop import closed_loop, simulate
from twinrotor.controllers.mpc import N_POINTS, block_lengths, mpc_design
from twinrotor.errors import TwinrotorInputError
from twinrotor.params import Config

from test_baselines import _typed_linearisation


def _typed_mpc(cfg):
    """The unconstrained MPC typed here: plant (eqs 7-8 linearised by hand at theta = 0), zero-
    order hold by scipy, error integrals, the terminal weight by scipy's DARE, and the first move
    of the minimiser found from the sparse KKT system (states and moves both unknowns)."""
    v = cfg.value
    Ts, N, moves = v("mpc.period"), int(v("mpc.horizon")), int(v("mpc.moves"))
    A6, B6 = _typed_linearisation(cfg.plant)
    A, B = A6[:4, :4], B6[:4]
    M = sla.expm(np.block([[A, B], [np.zeros((2, 6))]]) * Ts)
    Ad = np.block([[M[:4, :4], np.zeros((4, 2))], [Ts * np.eye(2), np.zeros((2, 2)), np.eye(2)]])
    Bd = np.vstack([M[:4, 4:], np.zeros((2, 2))])
    Q = np.diag([v(f"mpc.q_{n}") for n in ("theta", "psi", "theta_dot", "psi_dot", "int_theta",
                                           "int_psi")])
    R = np.diag([v("mpc.r_pitch"), v("mpc.r_yaw")])
    P = sla.solve_discrete_are(Ad, Bd, Q, R)
    blocks = block_lengths(N, moves)
    owner = np.repeat(np.arange(moves), blocks)  # the move block of each sample
    nx, nv = 6 * (N + 1), 2 * moves
    # unknowns w = [x_0..x_N, v]; equalities x_0 = x0, x_{k+1} = Ad x_k + Bd v_{owner(k)}
    Hq = np.zeros((nx + nv, nx + nv))
    for k in range(1, N + 1):
        Hq[6 * k:6 * k + 6, 6 * k:6 * k + 6] = 2 * (P if k == N else Q)
    for k in range(N):
        j = nx + 2 * owner[k]
        Hq[j:j + 2, j:j + 2] += 2 * R
    E = np.zeros((nx, nx + nv))
    E[:6, :6] = np.eye(6)
    for k in range(N):
        E[6 * (k + 1):6 * (k + 2), 6 * (k + 1):6 * (k + 2)] = np.eye(6)
        E[6 * (k + 1):6 * (k + 2), 6 * k:6 * k + 6] = -Ad
        E[6 * (k + 1):6 * (k + 2), nx + 2 * owner[k]:nx + 2 * owner[k] + 2] = -Bd
    KKT = np.block([[Hq, E.T], [E, np.zeros((nx, nx))]])
    K = np.zeros((2, 6))
    for i in range(6):
        rhs = np.zeros(2 * nx + nv)
        rhs[nx + nv + i] = 1.0  # x_0 = e_i
        K[:, i] = np.linalg.solve(KKT, rhs)[nx:nx + 2]
    return Ad, Bd, K


def test_unconstrained_mpc_equals_the_typed_mpc_and_its_margins_python_controls():
    """Without an active constraint the MPC is the linear controller du = K x_aug: its gain equals
    the typed MPC's to 1e-6 relative, and `margins` (which linearises the running step sampled
    at mpc.period) gives python-control's margins of the typed MPC's loop (pitch broken, yaw
    closed) to 0.5 %: gain margin, phase margin and both crossovers."""
    cfg = Config()
    Ad, Bd, K = _typed_mpc(cfg)
    np.testing.assert_allclose(mpc_design(cfg).K_mpc, K, rtol=1e-6, atol=1e-6 * np.abs(K).max())
    # the typed loop, broken at the pitch voltage: x+ = Ad x + Bd [w; K_yaw x], return -K_pitch x
    Acl = Ad + np.outer(Bd[:, 1], K[1])
    L = ct.ss(Acl, Bd[:, :1], -K[:1], 0, cfg.value("mpc.period"))
    # python-control's margins of its own frequency response of L (on the state space: the
    # transfer-function form that ct.margin(L) builds loses the digits of the poles near z = 1
    # and reports crossings that |L| evaluated directly does not have)
    w = np.logspace(-3, math.log10(math.pi / cfg.value("mpc.period")), 20000)
    H = ct.frequency_response(L, w).complex.ravel()
    gm, pm, _, wcg, wcp, _ = ct.stability_margins((np.abs(H), np.degrees(np.unwrap(np.angle(H))),
                                                   w))
    # the upper gain margin: the edge of the stable gains above 1, bisected on the typed closed
    # loop's poles (the crossing is at the Nyquist frequency, where the sampled grid ends)
    radius = lambda g: np.max(np.abs(np.linalg.eigvals(Acl + g * np.outer(Bd[:, 0], K[0]))))
    lo, hi = 1.0, 100.0
    assert radius(lo) < 1 < radius(hi)
    for _ in range(60):
        lo, hi = (lo, (lo + hi) / 2) if radius((lo + hi) / 2) > 1 else ((lo + hi) / 2, hi)
    m = margins(loop_transfer(loop_model(cfg, "mpc", 0.0), "pitch"), "pitch")
    assert m.gain_margin_db == pytest.approx(20 * math.log10(lo), rel=5e-3)
    assert m.phase_margin_deg == pytest.approx(float(np.min(pm)), rel=5e-3)
    assert m.gain_crossover_rad_s == pytest.approx(float(np.atleast_1d(wcp)[np.argmin(pm)]),
                                                   rel=5e-3)
    assert m.phase_crossover_rad_s == pytest.approx(math.pi / cfg.value("mpc.period"), rel=5e-3)
