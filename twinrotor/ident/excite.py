"""An informative closed-loop experiment on the rig, and what it will pin down.

:func:`experiment` runs the configuration (``--rig quanser``: encoders, rotor lag, stops, the
start on the lower stop) under a controller (PID by default) with references that excite both
axes within the pitch range and the voltage limits:

- pitch: a chirp about :data:`PITCH_OFFSET` of amplitude :data:`PITCH_AMPLITUDE`, from
  :data:`F0` to :data:`F1` Hz over the first 80 % of the run (gravity at several angles, damping
  and inertia over a decade of frequency);
- yaw: a square wave of amplitude :data:`YAW_AMPLITUDE` and period ``duration / 6`` (the yaw
  inertia and damping from its steps, the cross gains from both axes moving together), its phase
  drawn from ``seed`` (which seeds the measurement noise too, ``sensor.seed``, when
  ``sensor.noise_*`` > 0).

The log (:class:`~twinrotor.ident.logs.Log`, written by :func:`write_log`) holds the applied
voltages, the encoders' angles and the references.

:func:`predicted_errors` says which parameters the log will pin down: the Fisher information
J^T W J of the open-loop output-error problem -- J the sensitivities of the model's angles to the
relative parameters (d y / d ln p), integrated along the log with the log's voltages (forward
sensitivities through the same RK4 step as the simulation, mapped with ``mapaccum``), W the
inverse variance of the encoders' quantisation noise ((2 pi / counts)^2 / 12) -- gives the
relative standard errors sqrt(diag((J^T W J)^-1)) a least-squares fit would reach with that noise
alone (a lower bound: no model error, no other noise). A parameter above :data:`PINNED` (1 %) is
"not pinned down".

The moving mass ``m_h`` is not among the free parameters (:data:`FREE`): scaling the inertias,
m_h, the thrust gains and the dampings by one factor leaves the motion unchanged (g is fixed), so
voltages and angles cannot give the scale; the mass is weighed.
"""

from __future__ import annotations

import dataclasses
import math

import casadi as ca
import numpy as np

from twinrotor.errors import TwinrotorInputError

__all__ = ["experiment", "experiment_config", "write_log", "predicted_errors", "Prediction",
           "fisher_work",
           "FREE", "PINNED", "PITCH_OFFSET", "PITCH_AMPLITUDE", "YAW_AMPLITUDE", "F0", "F1"]

#: The parameters the experiment is to identify (m_h, g and the limits fixed: module docstring).
FREE = ("K_pp", "K_py", "K_yp", "K_yy", "D_p", "D_y", "l_cm", "J_p", "J_y")
#: Relative standard error above which a parameter is not pinned down.
PINNED = 0.01
PITCH_OFFSET = math.radians(0.0)  # rad
PITCH_AMPLITUDE = math.radians(20.0)  # rad
YAW_AMPLITUDE = math.radians(15.0)  # rad
F0, F1 = 0.05, 0.8  # Hz


def experiment_config(config, duration: float = 60.0, seed: int = 0):
    """``config`` with the experiment's references and ``duration`` (module docstring)."""
    if not (math.isfinite(duration) and duration > 0):
        raise TwinrotorInputError(f"--duration {duration!r}: must be a positive number of seconds")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise TwinrotorInputError(f"--seed {seed!r}: must be a whole number >= 0")
    phase = float(np.random.default_rng(int(seed)).uniform(0.0, 2.0 * math.pi))
    return config.with_overrides({
        "sim.duration": float(duration),
        "ref.kind_pitch": "chirp", "ref.offset_pitch": PITCH_OFFSET,
        "ref.amplitude_pitch": PITCH_AMPLITUDE, "ref.f0_pitch": F0, "ref.f1_pitch": F1,
        "ref.chirp_duration_pitch": 0.8 * float(duration),
        "ref.kind_yaw": "square", "ref.amplitude_yaw": YAW_AMPLITUDE,
        "ref.period_yaw": float(duration) / 6.0, "ref.phase_yaw": phase,
        "sensor.seed": int(seed),
    })


def experiment(config, controller="pid", duration: float = 60.0, seed: int = 0):
    """Run the experiment: ``(log, result)``, the checked :class:`~twinrotor.ident.logs.Log`
    (warnings for voltage-limit stretches) and the :class:`~twinrotor.result.SimulationResult`."""
    from twinrotor.closed_loop import simulate
    from twinrotor.ident.logs import check_log

    cfg = experiment_config(config, duration, seed)
    fisher_work(cfg.n_steps, len(FREE))  # before the run: the prediction's memory too
    res = simulate(controller, cfg)
    if res.diverged:
        raise TwinrotorInputError(f"the experiment diverged under {res.controller} at t = "
                                  f"{res.metrics['t_diverged']:.4g} s: no log")
    t = res.t
    log = check_log(t, np.column_stack([res["u_theta"], res["u_psi"]]),
                    np.column_stack([res["theta_meas"], res["psi_meas"]]), "excite", "",
                    np.column_stack([res["ref_theta"], res["ref_psi"]]), cfg.true_plant())
    return log, res


def write_log(log, path, comments=()) -> None:
    """Write ``log`` as CSV (``# `` comment lines, then ``t [s],u_theta [V],u_psi [V],theta
    [rad],psi [rad]`` and, with references, ``r_theta [rad],r_psi [rad]``; %.10g, then the
    trailer of :mod:`twinrotor.trailer`), atomically."""
    from twinrotor.result import write_csv

    cols = [log.t, log.u[:, 0], log.u[:, 1], log.y[:, 0], log.y[:, 1]]
    header = "t [s],u_theta [V],u_psi [V],theta [rad],psi [rad]"
    if log.r is not None:
        cols += [log.r[:, 0], log.r[:, 1]]
        header += ",r_theta [rad],r_psi [rad]"
    text = "".join(f"# {' '.join(str(c).split())}\n" for c in comments) + header
    write_csv(path, text, cols)


@dataclasses.dataclass(frozen=True)
class Prediction:
    """The relative standard errors a log predicts (module docstring).

    Attributes
    ----------
    free : tuple of str
    values : ndarray
        The parameters' values (SI).
    rel_se : ndarray
        Relative standard errors (fraction; inf where the information is singular).
    sigma : ndarray (2,)
        The noise standard deviations assumed (rad): pitch, yaw.
    fisher : ndarray
        J^T W J in the relative parameters.
    """

    free: tuple
    values: np.ndarray
    rel_se: np.ndarray
    sigma: np.ndarray
    fisher: np.ndarray

    def pinned(self) -> dict:
        """``{name: bool}``: rel. s.e. at most :data:`PINNED`."""
        return {n: bool(s <= PINNED) for n, s in zip(self.free, self.rel_se)}

    def table(self) -> str:
        """One line per parameter: value, predicted rel. s.e., pinned down or not."""
        from twinrotor.text import text_table

        rows = [(n, f"{v:.6g}", f"{100 * s:.3g} %" if math.isfinite(s) else "inf",
                 "" if s <= PINNED else "not pinned down")
                for n, v, s in zip(self.free, self.values, self.rel_se)]
        return text_table(rows, header=("parameter", "value", "rel. s.e.", ""), align="<>><")


def fisher_work(n: int, n_free: int):
    """The work limit (:func:`twinrotor.limits.check_work`) of the sensitivities of ``n``
    samples to ``n_free`` parameters (the state, 6, and its sensitivities, 6 per parameter, at
    every sample, held twice: CasADi's output and its copy)."""
    from twinrotor.limits import Work, check_work

    return check_work(Work(f"the Fisher information of {n:,} samples x {n_free} parameters", 1,
                           n, values=2 * n * 6 * (1 + n_free)),
                      hint="a shorter experiment (--duration)")


def predicted_errors(log, config, free=FREE, sigma=None) -> Prediction:
    """The Fisher information of ``log`` about the parameters ``free`` of ``config``'s plant,
    and the relative standard errors it predicts (module docstring). ``sigma`` (rad, pitch and
    yaw): the noise; default the encoders' quantisation (``sensor.counts_*``) / sqrt(12), plus
    ``sensor.noise_*``."""
    from twinrotor.ident.replay import initial_state
    from twinrotor.model.plant import PARAM_NAMES

    free = tuple(free)
    unknown = [n for n in free if n not in PARAM_NAMES]
    if unknown or not free:
        raise TwinrotorInputError(f"free parameters {', '.join(unknown) or '(none)'}: valid: "
                                  f"{', '.join(PARAM_NAMES)}")
    if sigma is None:
        q = np.array([2 * math.pi / config.value(f"sensor.counts_{a}") for a in ("pitch", "yaw")])
        noise = np.array([config.value(f"sensor.noise_{a}") for a in ("pitch", "yaw")])
        sigma = np.sqrt(q ** 2 / 12.0 + noise ** 2)
    sigma = np.asarray(sigma, float)
    fisher_work(log.n, len(free))
    plant = config.true_plant()
    p = plant.vector()
    idx = [PARAM_NAMES.index(n) for n in free]
    S = _sensitivities(log, config, p, idx, initial_state(log, config))  # (N, 2, nf)
    S = S * p[idx][None, None, :]  # d y / d ln p
    Sw = S / sigma[None, :, None]
    F = np.einsum("kai,kaj->ij", Sw, Sw)
    try:
        cov = np.linalg.inv(F)
        d = np.diag(cov)
        rel = np.where(d > 0, np.sqrt(np.abs(d)), np.inf)
    except np.linalg.LinAlgError:
        rel = np.full(len(free), np.inf)
    if np.linalg.cond(F) > 1e14:
        rel = np.full(len(free), np.inf)
    return Prediction(free, p[idx], rel, sigma, F)


# ------------------------------------------------------------------------------------------------
def _sensitivities(log, config, p, idx, x0):
    """d (theta, psi) / d p[idx] at each sample (N x 2 x nf): forward sensitivities through the
    replay's step (:func:`twinrotor.model.hardware.plant_step`), from ``x0``."""
    from twinrotor.model.hardware import plant_step

    from twinrotor.ident.replay import step_options

    step = plant_step(*step_options(config))
    nf = len(idx)
    xv, u = ca.SX.sym("xv", 6), ca.SX.sym("u", 2)
    pf, pr = ca.SX.sym("pf", nf), ca.SX.sym("p", len(p))
    hw, h = ca.SX.sym("hw", step.size1_in(5)), ca.SX.sym("h")
    S = ca.SX.sym("S", 6, nf)
    pfull = ca.vertcat(*[pf[idx.index(i)] if i in idx else pr[i] for i in range(len(p))])
    x_next, v_next, _ = step(xv[:4], xv[4:], u, ca.DM.zeros(2), pfull, hw, h)
    xv_next = ca.vertcat(x_next, v_next)
    S_next = ca.mtimes(ca.jacobian(xv_next, xv), S) + ca.jacobian(xv_next, pf)
    z = ca.vertcat(xv, ca.vec(S))
    f = ca.Function("sens_step", [z, u, pf, pr, hw, h],
                    [ca.vertcat(xv_next, ca.vec(S_next))])
    F = f.mapaccum("sens", log.n - 1, [0], [0])
    from twinrotor.ident.replay import hardware_vector, initial_thrust

    hwv = hardware_vector(config)
    xv0 = x0 if len(x0) == 6 else np.concatenate([x0, initial_thrust(log, config)])
    z0 = np.concatenate([xv0, np.zeros(6 * nf)])
    Z = np.asarray(F(z0, log.u[:-1].T, p[idx], p, hwv, log.dt))
    Z = np.hstack([z0[:, None], Z])  # (6 + 6 nf) x N
    sens = Z[6:].reshape(nf, 6, -1)  # vec is column-major: column i of S is rows 6i..6i+5
    return np.transpose(sens[:, 0:2, :], (2, 1, 0))
