"""An informative closed-loop experiment on the rig, designed within the voltage limits, and what
it will pin down.

:func:`excite` runs the configuration (``--rig quanser``: encoders, rotor lag, stops, the start on
the lower stop) under a controller (PID by default) with references that excite both axes within
the pitch range, ``signal``:

- ``"chirp"`` (default): pitch a chirp about :data:`PITCH_OFFSET` of amplitude
  :data:`PITCH_AMPLITUDE` from :data:`F0` to :data:`F1` Hz, yaw a chirp of amplitude
  :data:`YAW_AMPLITUDE` from :data:`YAW_F0` to :data:`YAW_F1` Hz, both over the first 80 % of the
  run and then at their last frequency (gravity at several angles, damping and inertia over a
  decade of frequency, the cross gains from both axes moving at different frequencies);
- ``"multisine"``: periodic multisines for a frequency response (:mod:`twinrotor.ident.frf`): a
  period of ``duration / 6`` (2 to 10 s) repeated, pitch on the odd harmonics of the period up to
  :data:`MULTISINE_F1` Hz, yaw on the even ones up to :data:`MULTISINE_YAW_F1` Hz (zippered:
  each frequency excites one axis), amplitudes falling as 1 / f (the voltages then about flat in
  frequency above the loop's bandwidth), Schroeder's phases (a low crest factor), faded in over
  the first second; the peaks :data:`PITCH_AMPLITUDE` and :data:`MULTISINE_YAW_AMPLITUDE`. Run as the
  ``file`` reference kind (the log holds it: ``simulate --reference-file LOG`` runs it again).

**Within the voltage limits**: the run is simulated, and while an axis's voltage sits at its
limit in more than :data:`SATURATION` (1 %) of the samples after the first :data:`SETTLE`
seconds (the lift-off from the stop saturates whatever the amplitude), that axis's amplitude is
scaled by :data:`SHRINK` and the run repeated, at most :data:`DESIGN_RUNS` times
(:attr:`Experiment.scale`, :attr:`Experiment.saturated`). ``seed`` seeds the measurement noise
(``sensor.seed``, when ``sensor.noise_*`` > 0) and the multisine's phases' offsets.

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

__all__ = ["excite", "Experiment", "experiment_config", "multisine_reference", "write_log",
           "predicted_errors", "Prediction", "fisher_work", "SIGNALS", "FREE", "PINNED",
           "PITCH_OFFSET", "PITCH_AMPLITUDE", "YAW_AMPLITUDE", "MULTISINE_YAW_AMPLITUDE", "F0",
           "F1", "YAW_F0", "YAW_F1",
           "MULTISINE_F1", "MULTISINE_YAW_F1", "SATURATION", "SETTLE", "SHRINK", "DESIGN_RUNS"]

#: The experiments :func:`excite` designs.
SIGNALS = ("chirp", "multisine")
#: The parameters the experiment is to identify (m_h, g and the limits fixed: module docstring).
FREE = ("K_pp", "K_py", "K_yp", "K_yy", "D_p", "D_y", "l_cm", "J_p", "J_y")
#: Relative standard error above which a parameter is not pinned down.
PINNED = 0.01
PITCH_OFFSET = math.radians(0.0)  # rad
PITCH_AMPLITUDE = math.radians(20.0)  # rad
YAW_AMPLITUDE = math.radians(40.0)  # rad, the chirp (yaw has no stops)
MULTISINE_YAW_AMPLITUDE = math.radians(20.0)  # rad, the multisine's peak
F0, F1 = 0.05, 0.8  # Hz, the pitch chirp
YAW_F0, YAW_F1 = 0.03, 0.4  # Hz, the yaw chirp
MULTISINE_F1, MULTISINE_YAW_F1 = 5.0, 5.0  # Hz, the multisines' highest lines
#: The largest share of samples an axis's voltage may sit at its limit (after SETTLE).
SATURATION = 0.01
#: The first seconds (the lift-off from the stop) are not counted by the design.
SETTLE = 1.0
#: The factor an axis's amplitude is scaled by while its voltage saturates too often.
SHRINK = 0.75
#: The most runs of the design.
DESIGN_RUNS = 6


@dataclasses.dataclass(frozen=True)
class Experiment:
    """The result of :func:`excite`.

    Attributes
    ----------
    log : Log
        The log a rig would have recorded (applied voltages, encoders' angles, references).
    result : SimulationResult
        The run.
    config : Config
        Its configuration (``sim.duration``, the references, ``sensor.seed``).
    signal : str
        ``"chirp"`` or ``"multisine"``.
    scale : tuple of float
        The amplitudes' scale per axis (pitch, yaw) the design settled on (1: as designed).
    amplitude : tuple of float
        The references' peak amplitudes (rad).
    saturated : tuple of float
        The share of samples each voltage sits at its limit, over the whole log.
    saturated_after_settle : tuple of float
        The same after the first :data:`SETTLE` seconds (what the design bounds).
    runs : int
        The simulations the design took.
    reference : ndarray or None
        The multisine's samples (N x 2, rad), passed to the loop as the ``file`` reference.
    """

    log: object
    result: object
    config: object
    signal: str
    scale: tuple
    amplitude: tuple
    saturated: tuple
    saturated_after_settle: tuple
    runs: int
    reference: np.ndarray | None = None

    @property
    def within_limits(self) -> bool:
        """Each voltage at its limit in at most :data:`SATURATION` of the samples after the
        lift-off."""
        return all(s <= SATURATION for s in self.saturated_after_settle)

    def summary(self) -> str:
        """One line: the signal, the amplitudes, the saturation."""
        return (f"{self.signal} references, peak {math.degrees(self.amplitude[0]):.3g} deg pitch, "
                f"{math.degrees(self.amplitude[1]):.3g} deg yaw (scale {self.scale[0]:.3g}, "
                f"{self.scale[1]:.3g}; {self.runs} design run(s)); voltage at its limit in "
                f"{100 * self.saturated[0]:.2g} % (u_theta), {100 * self.saturated[1]:.2g} % "
                f"(u_psi) of the samples ({100 * self.saturated_after_settle[0]:.2g} %, "
                f"{100 * self.saturated_after_settle[1]:.2g} % after the first {SETTLE:g} s; "
                f"target at most {100 * SATURATION:g} %)")


def experiment_config(config, duration: float = 60.0, seed: int = 0, signal: str = "chirp",
                      scale=(1.0, 1.0)):
    """``config`` with the experiment's references and ``duration`` (module docstring); the
    amplitudes scaled by ``scale`` (pitch, yaw)."""
    if not (math.isfinite(duration) and duration > 0):
        raise TwinrotorInputError(f"--duration {duration!r}: must be a positive number of seconds")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise TwinrotorInputError(f"--seed {seed!r}: must be a whole number >= 0")
    if signal not in SIGNALS:
        raise TwinrotorInputError(f"--signal {signal!r}: unknown; valid: {', '.join(SIGNALS)}")
    over = {"sim.duration": float(duration), "sensor.seed": int(seed)}
    if signal == "chirp":
        over.update({
            "ref.kind_pitch": "chirp", "ref.offset_pitch": PITCH_OFFSET,
            "ref.amplitude_pitch": PITCH_AMPLITUDE * scale[0], "ref.f0_pitch": F0,
            "ref.f1_pitch": F1, "ref.chirp_duration_pitch": 0.8 * float(duration),
            "ref.kind_yaw": "chirp", "ref.offset_yaw": 0.0,
            "ref.amplitude_yaw": YAW_AMPLITUDE * scale[1], "ref.f0_yaw": YAW_F0,
            "ref.f1_yaw": YAW_F1, "ref.chirp_duration_yaw": 0.8 * float(duration)})
    else:
        over.update({"ref.kind_pitch": "file", "ref.kind_yaw": "file"})
    return config.with_overrides(over)


def multisine_reference(n: int, dt: float, seed: int = 0, scale=(1.0, 1.0)) -> np.ndarray:
    """The multisine references (n x 2, rad) of ``signal="multisine"`` (module docstring)."""
    duration = n * dt
    period = min(10.0, max(2.0, duration / 6.0))
    period = max(2, int(round(period / dt))) * dt
    t = np.arange(n) * dt
    rng = np.random.default_rng(int(seed))
    out = np.empty((n, 2))
    for i, (odd, f1, peak) in enumerate(((True, MULTISINE_F1, PITCH_AMPLITUDE),
                                         (False, MULTISINE_YAW_F1, MULTISINE_YAW_AMPLITUDE))):
        k = np.arange(1 if odd else 2, int(f1 * period) + 1, 2)
        m = k.size
        phase = -math.pi * np.arange(m) * (np.arange(m) + 1) / m + rng.uniform(0, 2 * math.pi)
        amp = 1.0 / k
        r = (amp[:, None] * np.sin(2 * math.pi * k[:, None] / period * t[None, :]
                                   + phase[:, None])).sum(axis=0)
        one = (amp[:, None] * np.sin(2 * math.pi * k[:, None] / period
                                     * np.arange(int(round(period / dt)))[None, :] * dt
                                     + phase[:, None])).sum(axis=0)
        r *= peak * scale[i] / np.max(np.abs(one))
        fade = np.clip(t / SETTLE, 0.0, 1.0)
        out[:, i] = r * (0.5 - 0.5 * np.cos(math.pi * fade))
    out[:, 0] += PITCH_OFFSET
    return out


def excite(controller="pid", config=None, *, duration: float = 60.0, seed: int = 0,
           signal: str = "chirp") -> Experiment:
    """Design and run the experiment within the voltage limits (module docstring).

    Parameters
    ----------
    controller : str or Scheme
        The controller that flies it (default PID).
    config : Config, optional
        The rig (default ``Config.rig("quanser")``).
    duration : float
        Its length (s).
    seed : int
        The measurement noise's seed and the multisine's phases.
    signal : str
        ``"chirp"`` or ``"multisine"``.

    Returns
    -------
    Experiment
        The log, the run, the design's scale and saturation.

    Raises
    ------
    TwinrotorInputError
        A bad option, or a run that diverged.

    Examples
    --------
    >>> import twinrotor as tr
    >>> exp = tr.excite(duration=5.0)
    >>> exp.log.n, exp.signal
    (5000, 'chirp')
    """
    from twinrotor.closed_loop import simulate
    from twinrotor.ident.logs import check_log
    from twinrotor.params import Config

    config = Config.rig("quanser") if config is None else config
    scale = [1.0, 1.0]
    experiment_config(config, duration, seed, signal, scale)  # the options, before any run
    for run in range(1, DESIGN_RUNS + 1):
        cfg = experiment_config(config, duration, seed, signal, scale)
        fisher_work(cfg.n_steps, len(FREE))  # before the run: the prediction's memory too
        ref = (multisine_reference(cfg.n_steps, cfg.value("sim.dt"), seed, scale)
               if signal == "multisine" else None)
        res = simulate(controller, cfg, reference=ref)
        if res.diverged:
            raise TwinrotorInputError(f"the experiment diverged under {res.controller} at t = "
                                      f"{res.metrics['t_diverged']:.4g} s: no log")
        plant = cfg.true_plant()
        u = np.column_stack([res["u_theta"], res["u_psi"]])
        at = np.abs(u) >= np.array([plant.u_p_max, plant.u_y_max]) * (1 - 1e-9)
        late = res.t >= SETTLE
        sat = tuple(float(v) for v in at.mean(axis=0))
        sat_late = tuple(float(v) for v in (at[late].mean(axis=0) if late.any()
                                             else np.zeros(2)))
        over = [i for i in range(2) if sat_late[i] > SATURATION]
        if not over or run == DESIGN_RUNS:
            break
        for i in over:
            scale[i] *= SHRINK
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        log = check_log(res.t, u, np.column_stack([res["theta_meas"], res["psi_meas"]]),
                        "excite", "", np.column_stack([res["ref_theta"], res["ref_psi"]]),
                        cfg.true_plant())
    # a voltage that saturates only while lifting off the stop: in the design's summary, not a
    # warning about the log
    lift_off = [f"{name} sits at its limit" for i, name in enumerate(("u_theta", "u_psi"))
                if not at[late, i].any()]
    for w in caught:
        if not any(text in str(w.message) for text in lift_off):
            warnings.warn(w.message, stacklevel=2)
    amp = (PITCH_AMPLITUDE * scale[0],
           (YAW_AMPLITUDE if signal == "chirp" else MULTISINE_YAW_AMPLITUDE) * scale[1])
    if any(v > SATURATION for v in sat_late):
        warnings.warn(f"excite: after {run} design runs a voltage still sits at its limit in "
                      f"{100 * max(sat_late):.2g} % of the samples after the lift-off (target "
                      f"{100 * SATURATION:g} %): a gentler controller or a smaller experiment",
                      stacklevel=2)
    return Experiment(log, res, cfg, signal, tuple(scale), amp, sat, sat_late, run, ref)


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
    replay's step (:func:`twinrotor.model.hardware.plant_step`) on the voltages it holds (the
    configuration's delay), from ``x0``."""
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
    from twinrotor.ident.replay import hardware_vector, start_and_inputs

    hwv = hardware_vector(config)
    xv0, u_held = start_and_inputs(log, config, x0)  # the replay's start and held voltages
    z0 = np.concatenate([xv0, np.zeros(6 * nf)])
    Z = np.asarray(F(z0, u_held[:-1].T, p[idx], p, hwv, log.dt))
    Z = np.hstack([z0[:, None], Z])  # (6 + 6 nf) x N
    sens = Z[6:].reshape(nf, 6, -1)  # vec is column-major: column i of S is rows 6i..6i+5
    return np.transpose(sens[:, 0:2, :], (2, 1, 0))
