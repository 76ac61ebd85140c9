"""Grey-box output-error estimation of the derived model's parameters from a rig's logs, with the
checks that say when the result is not to be trusted.

The model is the one every other part of twinrotor runs: the Euler-Lagrange dynamics of
:func:`twinrotor.model.derive.derive_dynamics` integrated by RK4 in the rig's step
:func:`twinrotor.model.hardware.plant_step`, with the rotors' first-order thrust lag when
``rotor_lag``, the voltage dead zone of that lag (``actuator.deadzone_*``) when ``deadzone``, the
Coulomb friction -F_c tanh(w / 0.01 rad/s) per axis (``friction.coulomb_*``) when ``coulomb``,
and a transport delay per input when ``delay``. Its parameter vector is the Function input ``p``
(:data:`twinrotor.model.plant.PARAM_NAMES`); the free entries are decision variables, scaled as
ratios to their starting values (the dead zones, Coulomb torques and delays, which may start at
0, as multiples of :data:`HW_SCALE`), the others stay at the starting plant and hardware.

Method (multiple shooting, output error)
    Each log is cut into shooting intervals of ``interval`` seconds (default 0.05 s). Inside an
    interval RK4 runs at the log's sample period with the log's voltages held over each sample
    (zero-order hold), from a node state that is a decision variable (angles, rates and, with the
    lag, the two thrust voltages). The cost is the sum of squared angle residuals, measured minus
    model, at every sample; consecutive intervals are joined by continuity constraints. One
    interval is one CasADi Function mapped over all intervals (``Function.map``), so the graph
    does not grow with the log's length. IPOPT (shipped with CasADi) solves it. Several logs share
    one parameter vector and have their own node states. Intervals in which the measured pitch
    reaches the mechanical stops (within 0.25 deg of ``plant.theta_max``) are left out: the model
    of the stops is an impact law, not a smooth one, and a body at rest on a stop says nothing of
    its inertia; the intervals on either side of a gap start free segments.

Input delay (``delay``)
    The plant holds each voltage ``delay_pitch`` (u_theta) or ``delay_yaw`` (u_psi) seconds
    late: the held input of sample k is sum_j K(s - j) u[k - j], s = delay / dt, K the
    Catmull-Rom kernel of :func:`twinrotor.ident.replay.delayed_inputs` (a whole number of
    samples is an exact shift, as the loop's ``sim.io_delay``; between them an interpolation of
    the held samples, differentiable in the delay). The delays are estimated with the other
    parameters, between -1 sample and ``delay_max``; ``identified.toml`` gets what the loop can
    simulate (:func:`twinrotor.ident.replay.io_delay_overrides`), the report the estimates in s.

Validation on data not fitted
    By default the last :data:`HOLDOUT` (30 %) of each log is held out: the parameters come from
    the first 70 %, and the model then runs open loop on the rest from an initial state estimated
    from it (:func:`twinrotor.ident.replay.initial_state`); with ``validate`` (a log of its own)
    nothing is held out of the estimation logs. The held-out fit is the headline figure
    (:attr:`Estimate.headline`).

Identifiability (before optimising)
    The Fisher information of the free parameters (ratios; dead zones, Coulomb torques and delays
    in units of :data:`HW_SCALE`) is J^T J of the output sensitivities at the starting values,
    with the node states eliminated interval by interval (the information each interval carries
    alone, a lower bound of the estimator's). If it is singular or its condition number exceeds
    :data:`COND_LIMIT`, :func:`identify` refuses, naming the combination that cannot be told
    apart (the eigenvector of the smallest eigenvalue). The mass ``m_h`` and the centre-of-mass
    distance ``l_cm`` are fixed by default: inertias, gains, damping and mass scaled together
    leave the motion unchanged, so one of them must be known (weigh the body, measure the arm).

Standard errors
    **Gauss-Newton** (``se_gn``): at the optimum, the covariance of the constrained Gauss-Newton
    problem, the parameter block of K^-1 [J^T S J] K^-1 with K = [[J^T J, G^T], [G, 0]] (J the
    residuals' Jacobian, G the continuity constraints', S = diag of each output's residual
    variance sigma_k^2 estimated from the residuals). It holds for white residuals. **Robust**
    (``se``, the default, ``se_robust``): the sandwich covariance of the same linearised
    estimator with the residuals' correlation in time: the estimate's linear response to the
    residuals, delta s = sum_t psi_t with psi_t the contribution of sample t, has the covariance
    of a sum of correlated terms, its long-run covariance
    (:func:`twinrotor.ident.resid.long_run_covariance`, the Bartlett estimate of the spectrum of
    psi at frequency zero). With white residuals both agree; with correlated ones (encoder
    quantisation, a model error) the robust one is the larger. Neither covers the bias of a wrong
    model class: that is what the residual tests are for.

Checks (:attr:`Estimate.warnings`, each also a ``warnings.warn``)
    - **residual tests** (:func:`twinrotor.ident.resid.residual_tests`): the residuals' whiteness
      and their independence of the inputs' past (of the references in closed loop);
    - **bounds**: an estimate within :data:`BOUND_TOL` (1 %) of a bound of its search range (of
      the bound's value, or of the parameter's unit where the bound is 0) is a failure
      (:attr:`Estimate.at_bound`): ``identify`` exits 1 and writes no ``identified.toml`` unless
      ``--allow-bound``;
    - **correlations**: a pair of estimates whose correlation exceeds :data:`CORR_LIMIT` (0.99) in
      magnitude cannot be told apart by the logs;
    - **closed loop** (:func:`twinrotor.ident.resid.feedback_test`): stated, since an output-error
      estimate from closed-loop data is consistent only for a correct model class.

Open-loop fits (the model on each log from its estimated initial state) run
:func:`twinrotor.ident.replay.open_loop_angles` on :meth:`Estimate.to_config` with the pitch stops,
the run ``twinrotor replay --config identified.toml`` makes, with the delays as estimated.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
import warnings

import casadi as ca
import numpy as np

from twinrotor.errors import TwinrotorInputError
from twinrotor.limits import MAX_MEMORY
from twinrotor.model.derive import NX
from twinrotor.model.hardware import plant_step
from twinrotor.model.plant import PARAM_NAMES, Plant, RANGES

__all__ = ["DEFAULT_FREE", "ALWAYS_FIXED", "LAG_NAMES", "DEADZONE_NAMES", "COULOMB_NAMES",
           "DELAY_NAMES", "HW_SCALE", "COND_LIMIT", "STOP_MARGIN", "HOLDOUT", "DELAY_MAX",
           "BOUND_TOL", "CORR_LIMIT", "UNITS", "Estimate", "LogFit", "Bound", "free_names",
           "identify", "fisher_information", "identifiability", "fit_percent", "IPOPT_QUIET"]

#: IPOPT's options for silence: no iteration log, no banner (``sb``: "This program contains
#: Ipopt ..." on the first solve of a process), no timing table; the command prints its own.
IPOPT_QUIET = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False}

#: Free by default: inertias, direct thrust gains and viscous damping of both axes.
DEFAULT_FREE = ("J_p", "J_y", "K_pp", "K_yy", "D_p", "D_y")
#: Fields that do not enter the dynamics (limits), never free.
ALWAYS_FIXED = ("u_p_max", "u_y_max", "theta_max")
#: The rotor lag's time constants (s), free with ``rotor_lag``, stored as ``actuator.tau_*``.
LAG_NAMES = ("tau_pitch", "tau_yaw")
#: The dead zones' half-widths (V), free with ``deadzone``, stored as ``actuator.deadzone_*``.
DEADZONE_NAMES = ("deadzone_pitch", "deadzone_yaw")
#: The Coulomb friction torques (N m), free with ``coulomb``, stored as ``friction.coulomb_*``.
COULOMB_NAMES = ("coulomb_pitch", "coulomb_yaw")
#: The transport delays (s) of u_theta and u_psi, free with ``delay``.
DELAY_NAMES = ("delay_pitch", "delay_yaw")
#: The unit of the scaled dead zones (V), Coulomb torques (N m) and delays (s) that start at 0.
HW_SCALE = {"deadzone_pitch": 0.1, "deadzone_yaw": 0.1, "coulomb_pitch": 0.01,
            "coulomb_yaw": 0.01, "delay_pitch": 1e-3, "delay_yaw": 1e-3}
#: The configuration key of each hardware parameter.
HW_KEY = {"tau_pitch": "actuator.tau_pitch", "tau_yaw": "actuator.tau_yaw",
          "deadzone_pitch": "actuator.deadzone_pitch", "deadzone_yaw": "actuator.deadzone_yaw",
          "coulomb_pitch": "friction.coulomb_pitch", "coulomb_yaw": "friction.coulomb_yaw"}
#: The largest condition number of the scaled Fisher information that :func:`identify` accepts.
COND_LIMIT = 1e10
#: Intervals whose measured pitch comes this close (rad) to a stop are left out.
STOP_MARGIN = math.radians(0.25)
#: The fraction of each log held out for validation when no validation log is given.
HOLDOUT = 0.3
#: The largest delay searched (s).
DELAY_MAX = 0.02
#: An estimate this close to a bound (a fraction of the bound, or of the unit where it is 0)
#: sits at it.
BOUND_TOL = 0.01
#: Pairs of estimates correlated beyond this (in magnitude) are flagged.
CORR_LIMIT = 0.99

_FREEABLE = tuple(n for n in PARAM_NAMES if n not in ALWAYS_FIXED)
_TAU_RANGE = (1e-4, 10.0)  # s, as actuator.tau_*
_HW_NAMES = DEADZONE_NAMES + COULOMB_NAMES  # additive: scaled by HW_SCALE, lower bound 0
#: Memory per sample and sensitivity (bytes): the residual Jacobian's nonzeros held as the
#: intervals' blocks, the assembled sparse matrix, its product and the covariance's copy.
_BYTES_PER_SAMPLE = 2 * 8 * 4


def _units():
    from twinrotor.model.plant import UNITS as PLANT_UNITS

    return dict(PLANT_UNITS, tau_pitch="s", tau_yaw="s", deadzone_pitch="V", deadzone_yaw="V",
                coulomb_pitch="N m", coulomb_yaw="N m", delay_pitch="s", delay_yaw="s")


#: The unit of every parameter identify can free.
UNITS = _units()


@dataclasses.dataclass(frozen=True)
class LogFit:
    """The model against one log: the open-loop simulation from the estimated initial state.

    ``fit`` = (pitch, yaw) fit in percent, 100 (1 - ||y - yhat|| / ||y - mean(y)||) as MATLAB's
    ``compare``; ``t``, ``y`` measured and ``yhat`` simulated angles (rad, N x 2);
    ``held_out`` true for data the estimation did not see.
    """

    name: str
    digest: str
    t: np.ndarray
    y: np.ndarray
    yhat: np.ndarray
    fit: tuple
    held_out: bool = False

    def to_dict(self) -> dict:
        """A JSON-ready record (fit in %)."""
        return {"log": self.name, "digest": self.digest, "held_out": self.held_out,
                "samples": int(self.t.size), "t0_s": float(self.t[0]), "t1_s": float(self.t[-1]),
                "fit_percent": {"theta": _num(self.fit[0]), "psi": _num(self.fit[1])}}


@dataclasses.dataclass(frozen=True)
class Bound:
    """An estimate at a bound of its search range.

    ``name``, ``value`` and ``bound`` (SI), ``side`` "lower" or "upper"."""

    name: str
    value: float
    bound: float
    side: str

    def line(self) -> str:
        """One line: what sits where and what to do."""
        unit = UNITS.get(self.name, "")
        hint = {"delay_pitch": "raise delay_max (--delay-max)",
                "delay_yaw": "raise delay_max (--delay-max)"}.get(
            self.name, "the model class is likely wrong (check the residual tests), or fix it "
                       "(--fix) at a value you know")
        if self.bound == 0.0 and self.side == "lower":
            hint = (f"the logs show none, or the model wants a negative one: fix it at 0 (--fix "
                    f"{self.name}) or drop the option that freed it")
        return (f"{self.name} = {self.value:.6g} {unit} sits at its {self.side} bound "
                f"{self.bound:.6g} {unit}: not an estimate; {hint}")


@dataclasses.dataclass(frozen=True)
class Estimate:
    """The result of :func:`identify`: estimates, their error bars and the checks of their model.

    Attributes
    ----------
    names : tuple of str
        The free parameters: plant fields, then ``tau_pitch``, ``tau_yaw`` with the lag, the
        dead zones, the Coulomb torques, the delays ``delay_pitch``, ``delay_yaw``.
    start, value : ndarray
        Their starting and estimated values (SI, :data:`UNITS`).
    se : ndarray
        The robust standard errors (residuals correlated in time allowed for; the default).
    se_gn : ndarray
        The Gauss-Newton standard errors (white residuals).
    corr, corr_gn : ndarray
        The correlation matrices of the robust and the Gauss-Newton covariance.
    plant : Plant
        The identified plant (fixed fields as started).
    tau : tuple or None
        The rotor time constants (s).
    delay : tuple or None
        The estimated delays of u_theta, u_psi (s), with ``delay``.
    sigma : ndarray
        The residual standard deviation per output (rad).
    fits : tuple of LogFit
        Each estimation log, then the held-out data.
    residual_tests : tuple of ResidualTest
        :func:`twinrotor.ident.resid.residual_tests` of the estimation residuals.
    feedback : Feedback
        Whether the logs are closed-loop data.
    at_bound : tuple of Bound
        The estimates at a bound of their search range (a failure).
    warnings : tuple of str
        Every check that failed, one line each.
    cond : float
        The condition number of the scaled Fisher information at the start.
    converged, status, iterations
        IPOPT's verdict.
    seconds, timings
        The wall time in all and per phase (build, fisher, solve, covariance, fits).
    interval, n_intervals, n_left_out
        The shooting intervals (s, kept, left out at the stops).
    bandwidth : int
        The robust covariance's window (samples); ``bandwidth_capped`` when held at its limit.
    hardware : dict
        The model's hardware as configuration values (estimated or as started).
    base : Config
        The configuration identify started from.
    """

    names: tuple
    start: np.ndarray
    value: np.ndarray
    se: np.ndarray
    corr: np.ndarray
    plant: Plant
    tau: tuple | None
    sigma: np.ndarray
    fits: tuple
    cond: float
    converged: bool
    status: str
    iterations: int
    seconds: float
    interval: float
    n_intervals: int
    n_left_out: int
    timings: dict = dataclasses.field(default_factory=dict)
    hardware: dict = dataclasses.field(default_factory=dict)
    base: object = None
    se_gn: np.ndarray | None = None
    corr_gn: np.ndarray | None = None
    delay: tuple | None = None
    residual_tests: tuple = ()
    feedback: object = None
    at_bound: tuple = ()
    warnings: tuple = ()
    bandwidth: int = 1
    bandwidth_capped: bool = False
    dt: float = 0.0

    @property
    def se_robust(self) -> np.ndarray:
        """The robust standard errors (the same as :attr:`se`)."""
        return self.se

    @property
    def headline(self) -> tuple:
        """The fit (pitch, yaw, %) on data the estimation did not see: the mean over the
        held-out fits; the estimation logs' where nothing was held out (:attr:`headline_kind`)."""
        fits = [f.fit for f in self.fits if f.held_out] or [f.fit for f in self.fits]
        return tuple(float(np.mean([f[j] for f in fits])) for j in range(2))

    @property
    def headline_kind(self) -> str:
        """``"held-out"`` or ``"estimation"``: which data :attr:`headline` is of."""
        return "held-out" if any(f.held_out for f in self.fits) else "estimation"

    @property
    def residuals_white(self) -> bool:
        """Every residual test passed."""
        return all(t.passed for t in self.residual_tests)

    @property
    def failed(self) -> tuple:
        """The reasons not to write the result (an estimate at a bound, no convergence)."""
        out = [] if self.converged else [f"the fit did not converge ({self.status} after "
                                         f"{self.iterations} iterations)"]
        return tuple(out + [b.line() for b in self.at_bound])

    def to_config(self, base=None):
        """The configuration of the identified model: ``base`` (default: :attr:`base`, else the
        defaults; the rig's sensors, stops and start the logs came from) with the identified
        plant, :attr:`hardware` and the delay the loop can simulate
        (:func:`twinrotor.ident.replay.io_delay_overrides`). ``--config identified.toml`` is this
        configuration.

        Parameters
        ----------
        base : Config, optional
            The rig's configuration to put the identified model in.

        Returns
        -------
        Config
        """
        from twinrotor.params import Config

        base = base or self.base or Config()
        cfg = dataclasses.replace(base, plant=self.plant, perturb={})
        return cfg.with_overrides({**self.hardware, **self.delay_overrides(cfg)[0]})

    config = to_config

    def delay_overrides(self, base=None) -> tuple:
        """``(overrides, note)`` of the estimated delays (:func:`twinrotor.ident.replay.
        io_delay_overrides`); ``({}, "")`` without ``delay``."""
        from twinrotor.ident.replay import io_delay_overrides

        if self.delay is None:
            return {}, ""
        se = [e for n, e in zip(self.names, self.se) if n in DELAY_NAMES]
        return io_delay_overrides(self.delay, base or self.base or _default_config(),
                                  se if len(se) == len(self.delay) else None)

    def table(self):
        """Rows ``(name, start, estimate, se, se %)`` with the robust s.e."""
        return [(n, s, v, e, 100.0 * e / abs(v) if v else math.inf) for n, s, v, e in
                zip(self.names, self.start, self.value, self.se)]

    def to_dict(self) -> dict:
        """The result as a JSON-ready record (SI units; the checks with their values)."""
        ov, note = self.delay_overrides()
        return {
            "parameters": {n: {"unit": UNITS.get(n, ""), "start": float(s), "value": float(v),
                               "se": _num(e), "se_gn": _num(g),
                               "se_percent": _num(100 * e / abs(v)) if v else None}
                           for n, s, v, e, g in zip(self.names, self.start, self.value, self.se,
                                                    self.se_gn if self.se_gn is not None
                                                    else self.se)},
            "correlation": {"names": list(self.names), "robust": _matrix(self.corr),
                            "gauss_newton": _matrix(self.corr_gn)},
            "delay_s": None if self.delay is None else [float(d) for d in self.delay],
            "delay_config": ov, "delay_note": note,
            "headline_fit_percent": {"data": self.headline_kind,
                                     "theta": _num(self.headline[0]),
                                     "psi": _num(self.headline[1])},
            "fits": [f.to_dict() for f in self.fits],
            "residual_tests": [t.to_dict() for t in self.residual_tests],
            "residuals_white": self.residuals_white,
            "closed_loop": None if self.feedback is None else {
                "closed_loop": self.feedback.closed_loop, "references": self.feedback.references,
                "feedback_detected": self.feedback.detected,
                "F": [_num(v) for v in self.feedback.f], "p": [_num(v) for v in self.feedback.p],
                "text": self.feedback.text()},
            "at_bound": [dataclasses.asdict(b) for b in self.at_bound],
            "warnings": list(self.warnings), "failed": list(self.failed),
            "sigma_rad": [float(v) for v in self.sigma], "condition_number": _num(self.cond),
            "converged": self.converged, "status": self.status, "iterations": self.iterations,
            "seconds": self.seconds, "interval_s": self.interval, "intervals": self.n_intervals,
            "intervals_left_out": self.n_left_out, "robust_bandwidth_samples": self.bandwidth,
            "robust_bandwidth_capped": self.bandwidth_capped, "hardware": dict(self.hardware),
        }


def free_names(free=(), fix=(), rotor_lag: bool = False, deadzone: bool = False,
               coulomb: bool = False, delay: bool = False) -> tuple:
    """The free parameters: :data:`DEFAULT_FREE` plus ``free`` minus ``fix`` (plant field names),
    then :data:`LAG_NAMES` with ``rotor_lag``, :data:`DEADZONE_NAMES` with ``deadzone`` (which
    needs the lag: the dead zone acts on the lag's voltage, as in
    :func:`twinrotor.model.hardware.plant_step`), :data:`COULOMB_NAMES` with ``coulomb``,
    :data:`DELAY_NAMES` with ``delay``. An unknown name is refused with the valid ones."""
    if deadzone and not rotor_lag:
        raise TwinrotorInputError("--deadzone: the dead zone acts on the rotors' thrust lag "
                                  "(actuator.model = lag, as the simulation models it); add "
                                  "--rotor-lag")
    valid = _FREEABLE + LAG_NAMES + _HW_NAMES + DELAY_NAMES
    for opt, keys in (("--free", free), ("--fix", fix)):
        bad = [k for k in keys if k not in valid]
        if bad:
            more = (f" ({', '.join(b for b in bad if b in ALWAYS_FIXED)} do not enter the dynamics)"
                    if any(b in ALWAYS_FIXED for b in bad) else "")
            raise TwinrotorInputError(f"{opt}: unknown parameter(s) {', '.join(bad)}{more}; valid: "
                                      f"{', '.join(valid)}")
        for group, flag, on in ((LAG_NAMES, "--rotor-lag", rotor_lag),
                                (DEADZONE_NAMES, "--deadzone", deadzone),
                                (COULOMB_NAMES, "--coulomb", coulomb),
                                (DELAY_NAMES, "--delay", delay)):
            keys_in = [k for k in keys if k in group]
            if keys_in and not on:
                raise TwinrotorInputError(f"{opt} {', '.join(keys_in)}: estimated only with "
                                          f"{flag}")
    both = sorted(set(free) & set(fix))
    if both:
        raise TwinrotorInputError(f"{', '.join(both)} both in --free and --fix")
    names = [n for n in _FREEABLE if (n in DEFAULT_FREE or n in free) and n not in fix]
    for group, on in ((LAG_NAMES, rotor_lag), (DEADZONE_NAMES, deadzone),
                      (COULOMB_NAMES, coulomb), (DELAY_NAMES, delay)):
        if on:
            names += [n for n in group if n not in fix]
    if not names:
        raise TwinrotorInputError("no free parameter left (--fix took them all)")
    return tuple(names)


def identify(logs, *, plant: Plant | None = None, free=None, rotor_lag: bool = False,
             tau0=None, validate=None, interval: float = 0.05, cond_limit: float = COND_LIMIT,
             max_iter: int = 100, deadzone: bool = False, coulomb: bool = False,
             base=None, delay: bool = False, delay_max: float = DELAY_MAX, holdout=None,
             lags=None, columns=None, rows=None) -> Estimate:
    """Estimate the free parameters of the derived model from ``logs`` and check the result (see
    the module docstring).

    Parameters
    ----------
    logs : sequence of Log or of paths
        The experiments (:class:`twinrotor.ident.logs.Log`, or files read by
        :func:`twinrotor.ident.logs.read_logs`); one shared parameter vector.
    plant : Plant, optional
        The starting plant (default: ``base``'s, the Table-3 preset); the fixed fields stay at
        its values.
    free : sequence of str, optional
        The free parameters (default :func:`free_names` with ``rotor_lag``, ``deadzone``,
        ``coulomb``, ``delay``).
    rotor_lag : bool
        Model each rotor's thrust as a first-order lag, time constants starting at ``tau0`` (s;
        default ``base``'s ``actuator.tau_*``).
    tau0 : sequence of float, optional
        The lags' starting values (s).
    validate : Log or path, optional
        A log of its own for validation (then nothing is held out of ``logs``).
    interval : float
        Length of a shooting interval (s).
    cond_limit : float
        The largest condition number of the Fisher information accepted.
    max_iter : int
        IPOPT's iteration limit.
    deadzone : bool
        Estimate the voltage dead zones (V, with ``rotor_lag``); without, they stay at
        ``base``'s ``actuator.deadzone_*`` (0 by default).
    coulomb : bool
        Model and estimate the Coulomb friction torques (N m); without, they stay at ``base``'s
        ``friction.coulomb_*`` (with ``friction.model = coulomb``; else none).
    base : Config, optional
        The configuration of the rig the logs came from: the start and fixed values of the
        hardware, and the base of :meth:`Estimate.to_config`.
    delay : bool
        Estimate a transport delay per input (s), from -1 sample to ``delay_max``.
    delay_max : float
        The largest delay searched (s).
    holdout : float, optional
        The fraction of each log held out for validation (default :data:`HOLDOUT` without
        ``validate``, 0 with it).
    lags : int, optional
        The lags of the residual tests (samples; default 0.1 s of samples, at least 25).
    columns, rows : optional
        How to read ``logs`` given as paths (:func:`twinrotor.ident.logs.read_logs`).

    Returns
    -------
    Estimate
        The estimates with both standard errors, the fits (held-out last), the residual tests
        and the checks; :attr:`Estimate.failed` says why it is not a result (bound, no
        convergence), :attr:`Estimate.warnings` what not to trust.

    Raises
    ------
    TwinrotorInputError
        A bad log or option, or free parameters that the logs cannot tell apart (the
        combination named).

    Examples
    --------
    >>> import twinrotor as tr
    >>> log = tr.Log.from_result(tr.simulate("pid", tr.Config.rig("quanser")))  # doctest: +SKIP
    >>> est = tr.identify([log], rotor_lag=True)                                  # doctest: +SKIP
    >>> est.headline, est.residuals_white, est.to_config()                        # doctest: +SKIP
    """
    from twinrotor.ident import resid
    from twinrotor.params import Config

    t_start = time.perf_counter()
    base = base or Config()
    plant = plant or base.plant
    logs = _as_logs(logs, columns, rows, plant)
    if not logs:
        raise TwinrotorInputError("identify needs at least one log")
    if validate is not None and not hasattr(validate, "u"):
        validate = _as_logs([validate], columns, rows, plant)[0]
    names = (tuple(free) if free is not None else
             free_names(rotor_lag=rotor_lag, deadzone=deadzone, coulomb=coulomb, delay=delay))
    if any(n in LAG_NAMES + DEADZONE_NAMES for n in names) and not rotor_lag:
        raise TwinrotorInputError("tau_pitch/tau_yaw and the dead zones are free only with "
                                  "rotor_lag")
    delay = delay or any(n in DELAY_NAMES for n in names)
    if not (math.isfinite(delay_max) and delay_max > 0):
        raise TwinrotorInputError(f"--delay-max {delay_max!r}: must be a positive number of "
                                  "seconds")
    if holdout is None:
        holdout = 0.0 if validate is not None else HOLDOUT
    if not (0.0 <= float(holdout) < 0.9):
        raise TwinrotorInputError(f"--holdout {holdout!r}: must be a fraction in [0, 0.9)")
    tau0 = tuple(base.value(HW_KEY[n]) for n in LAG_NAMES) if tau0 is None else tuple(tau0)
    coulomb_on = coulomb or any(n in COULOMB_NAMES for n in names)
    if base.value("friction.model") == "coulomb":
        hw0 = {n: base.value(HW_KEY[n]) for n in _HW_NAMES}
        coulomb_on = True
    else:
        hw0 = {n: (base.value(HW_KEY[n]) if n in DEADZONE_NAMES else 0.0) for n in _HW_NAMES}
    if not rotor_lag:
        hw0.update({n: 0.0 for n in DEADZONE_NAMES})  # no lag: the dead zone does not act
    from twinrotor.ident.replay import io_delay_seconds

    d0 = io_delay_seconds(base)
    hw0.update({n: d0 for n in DELAY_NAMES})
    for j, log in enumerate(logs):
        _check_log(log, f"log {j + 1} ({log.name})")
    splits = _splits(logs, float(holdout), interval)
    fit_logs = [log.slice(0, k) if k < log.n else log for log, k in zip(logs, splits)]
    clock = [time.perf_counter()]
    timings = {}

    def lap(what):
        clock.append(time.perf_counter())
        timings[what] = clock[-1] - clock[-2]

    prob = _Problem(fit_logs, plant, names, rotor_lag, np.asarray(tau0, float), interval, hw0,
                    coulomb_on, delay, float(delay_max))
    lap("build")
    info = fisher_information(prob)
    cond = identifiability(info, names, cond_limit)
    lap("fisher")
    sol = prob.solve(max_iter)
    lap("solve")
    cov = prob.covariance(sol)
    lap("covariance")
    est = cov["s"]
    values = est * prob.scale
    new_plant = prob.plant_of(est)
    tau = prob.tau_of(est) if rotor_lag else None
    hw = prob.hw_of(est)
    hardware = {"actuator.model": "lag" if rotor_lag else "ideal"}
    if rotor_lag:
        hardware.update({HW_KEY[n]: v for n, v in zip(LAG_NAMES, tau)})
        hardware.update({HW_KEY[n]: hw[n] for n in DEADZONE_NAMES})
    if coulomb_on:
        hardware["friction.model"] = "coulomb"
        hardware.update({HW_KEY[n]: hw[n] for n in COULOMB_NAMES})
    delays = tuple(hw[n] for n in DELAY_NAMES) if delay else None
    # the residual tests, of the estimation residuals, segment by segment
    segs = cov["segments"]
    refs = all(log.closed_loop for log in fit_logs)
    fb = resid.feedback_test(np.vstack([log.u for log in fit_logs]),
                             np.vstack([log.y for log in fit_logs]), refs)
    signals = [(fit_logs[j].r if refs else fit_logs[j].u)[a:b] for j, a, b, _ in segs]
    tests = resid.residual_tests([e for _, _, _, e in segs], signals,
                                 ("r_theta", "r_psi") if refs else ("u_theta", "u_psi"),
                                 prob.h, lags, skip_zero=fb.closed_loop and not refs)
    lap("tests")
    out = Estimate(names=names, start=prob.start.copy(), value=values,
                   se=cov["se"] * np.abs(prob.scale), corr=cov["corr"], plant=new_plant, tau=tau,
                   sigma=cov["sigma"], fits=(), cond=cond, converged=sol["converged"],
                   status=sol["status"], iterations=sol["iter"], seconds=0.0,
                   interval=prob.M * prob.h, n_intervals=prob.n_int, n_left_out=prob.n_left_out,
                   timings=timings, hardware=hardware, base=base,
                   se_gn=cov["se_gn"] * np.abs(prob.scale), corr_gn=cov["corr_gn"],
                   delay=delays, residual_tests=tests, feedback=fb,
                   at_bound=prob.at_bounds(est), bandwidth=cov["bandwidth"],
                   bandwidth_capped=cov["capped"], dt=prob.h)
    # the fits with the model as replay runs it (the pitch stops on: the rig has them), the
    # delays as estimated
    model = out.to_config().with_overrides({"stops.model": "on"})
    fits = [_log_fit(log, model, *prob.first_node(sol, j), False, delays)
            for j, log in enumerate(fit_logs)]
    from twinrotor.ident.replay import initial_state

    for j, (log, k) in enumerate(zip(logs, splits)):
        if k >= log.n:
            continue
        # the held-out part from the estimated state where the estimation's last interval ends
        x_end, e = prob.last_state(sol, j)
        if k - e > prob.M:  # that interval was left out (at a stop): from the held-out data
            x_end, e = initial_state(log, model, delay=delays, start=k), k
        fits.append(_log_fit(log, model, x_end, e, True, delays, keep=k))
    if validate is not None:
        _check_log(validate, "--validate")
        fits.append(_log_fit(validate, model, initial_state(validate, model, delay=delays), 0,
                             True, delays))
    lap("fits")
    out = dataclasses.replace(out, fits=tuple(fits))
    lines = _warnings(out)
    for line in lines:
        warnings.warn(line, stacklevel=2)
    return dataclasses.replace(out, warnings=tuple(lines), seconds=time.perf_counter() - t_start)


def fisher_information(prob) -> np.ndarray:
    """The Fisher information (up to the noise variance) of the scaled free parameters at the
    starting values: the sum over intervals of J_p^T J_p - J_p^T J_x (J_x^T J_x)^-1 J_x^T J_p, J
    the interval's output sensitivities to the parameters (p) and its node state (x)."""
    return prob.fisher()


def identifiability(info: np.ndarray, names, cond_limit: float = COND_LIMIT) -> float:
    """The condition number of ``info``; refuses (naming the combination of the eigenvector of
    the smallest eigenvalue) if it is singular or above ``cond_limit``."""
    info = 0.5 * (info + info.T)
    lam, vec = np.linalg.eigh(info)
    lmax = max(lam[-1], 0.0)
    cond = math.inf if lam[0] <= lmax * 1e-300 or lmax == 0.0 else lam[-1] / lam[0]
    if cond > cond_limit:
        v = vec[:, 0] / np.max(np.abs(vec[:, 0]))
        v = v if v[np.argmax(np.abs(v))] > 0 else -v
        part = [(n, c) for n, c in zip(names, v) if abs(c) >= 0.1]
        which = [n for n, _ in part]
        listed = which[0] if len(which) == 1 else ", ".join(which[:-1]) + " and " + which[-1]
        if len(part) == 1:
            what = f"{listed} does not change the measured angles"
        elif all(c > 0 for _, c in part):
            what = f"{listed} scale together"
        else:
            what = f"{listed} trade off against each other"
        comps = ", ".join(f"{n} {c:+.2f}" for n, c in part)
        ctext = "singular" if math.isinf(cond) else f"condition number {cond:.3g} > {cond_limit:g}"
        raise TwinrotorInputError(
            f"the logs cannot tell the free parameters apart: {what} (relative changes {comps} "
            f"leave the outputs unchanged; Fisher information {ctext}); fix one of them (--fix) or "
            "log a richer experiment")
    return float(cond)


def fit_percent(y, yhat) -> tuple:
    """Fit (percent) per column, 100 (1 - ||y - yhat|| / ||y - mean(y)||), as MATLAB's compare
    (:func:`twinrotor.ident.replay.fit_percent` of each column)."""
    from twinrotor.ident.replay import fit_percent as fit_one

    y, yhat = np.asarray(y, float), np.asarray(yhat, float)
    y, yhat = y.reshape(len(y), -1), yhat.reshape(len(yhat), -1)
    return tuple(fit_one(y[:, k], yhat[:, k]) for k in range(y.shape[1]))


# ------------------------------------------------------------------------------------------------
class _Problem:
    """The multiple-shooting problem of a set of logs."""

    def __init__(self, logs, plant, names, lag, tau0, interval, hw0, coulomb, delay=False,
                 delay_max=DELAY_MAX):
        from twinrotor.ident.replay import delay_taps

        for j, log in enumerate(logs):
            _check_log(log, f"log {j + 1} ({log.name})")
        h = logs[0].dt
        for log in logs[1:]:
            if abs(log.dt - h) > 1e-9 * h:
                raise TwinrotorInputError(f"log {log.name}: sample period {log.dt:g} s differs from "
                                          f"{h:g} s of {logs[0].name}; resample to one period")
        M = max(2, int(round(interval / h)))
        self.logs, self.plant0, self.names, self.lag, self.h, self.M = logs, plant, names, lag, h, M
        self.nx = NX + (2 if lag else 0)
        self.nq = len(names)
        p0 = plant.vector()
        self.tau0, self.hw0, self.coulomb, self.delay = tau0, dict(hw0), coulomb, delay
        self.delay_max = delay_max
        self.start = np.array([tau0[LAG_NAMES.index(n)] if n in LAG_NAMES else
                               hw0[n] if n in _HW_NAMES + DELAY_NAMES else
                               p0[PARAM_NAMES.index(n)] for n in names])
        # a ratio to the start; the dead zones and Coulomb torques, which may start at 0, and the
        # delays in units
        self.scale = np.array([HW_SCALE[n] if (n in _HW_NAMES and s == 0) or n in DELAY_NAMES
                               else s for n, s in zip(names, self.start)])
        self.s0 = self.start / self.scale
        if np.any(self.scale == 0):
            zero = [n for n, s in zip(names, self.scale) if s == 0]
            raise TwinrotorInputError(f"free parameter(s) {', '.join(zero)} start at 0: the "
                                      "estimate is a ratio to the start; start elsewhere (--plant)")
        self.p0 = p0
        # the taps of the delayed inputs: from -1 sample to delay_max
        # a delay that is not free but known (the rig's sim.io_delay) is in the model all the same
        fixed = [hw0[n] / h for n in DELAY_NAMES]
        self.delayed = bool(delay) or any(abs(d) > 0 for d in fixed)
        self.taps = (delay_taps(-1.0, max(delay_max / h, *fixed)) if delay else
                     delay_taps(min(fixed), max(fixed)) if self.delayed else (0, 0))
        jlo, jhi = self.taps
        self.W = M + jhi - jlo
        # intervals: (log index, first sample); kept unless the pitch reaches a stop
        kept, left_out = [], 0
        lim = plant.theta_max - STOP_MARGIN
        for j, log in enumerate(logs):
            for i in range((log.n - 1) // M):
                k = i * M
                if np.any(np.abs(log.y[k:k + M + 1, 0]) >= lim):
                    left_out += 1
                    continue
                kept.append((j, k))
        if not kept:
            raise TwinrotorInputError("no interval of the logs is free of the pitch stops: nothing "
                                      "to identify")
        self.kept, self.n_left_out, self.n_int = kept, left_out, len(kept)
        need = len(kept) * M * _BYTES_PER_SAMPLE * (self.nx + self.nq)
        if need > MAX_MEMORY:
            raise TwinrotorInputError(
                f"{len(kept) * M:,} samples with {self.nx + self.nq} sensitivities each need about "
                f"{need / 1e9:.1f} GB (over the limit of {MAX_MEMORY / 1e9:g} GB); identify from "
                "shorter logs or fewer at once")
        # continuity: interval a ends where interval b starts
        self.links = [(a, a + 1) for a in range(len(kept) - 1)
                      if kept[a + 1][0] == kept[a][0] and kept[a + 1][1] == kept[a][1] + M]
        # each interval's voltages: its M samples, or with a delay the window of samples
        # k - jhi .. k + M - 1 - jlo its delayed inputs read (the log's ends repeated)
        self.U = np.hstack([logs[j].u[np.clip(np.arange(k - jhi, k - jhi + self.W), 0,
                                              logs[j].n - 1)].T for j, k in kept])
        self.Y = np.hstack([logs[j].y[k:k + M].T for j, k in kept])
        self._build()

    # the parameter vector of the model from the scaled free parameters s -----------------------
    def _model_params(self, s):
        """(p, hw, delays) of the model from the scaled s: ``p`` and ``hw`` of
        :func:`~twinrotor.model.hardware.plant_step`, the delays (s) of u_theta and u_psi."""
        p = [ca.DM(v) for v in self.p0]
        hw = {**{n: ca.DM(v) for n, v in zip(LAG_NAMES, self.tau0)},
              **{n: ca.DM(v) for n, v in self.hw0.items()}}
        for i, n in enumerate(self.names):
            if n in hw:
                hw[n] = s[i] * self.scale[i]
            else:
                p[PARAM_NAMES.index(n)] = s[i] * self.scale[i]
        hwv = ca.vertcat(*[hw[n] for n in LAG_NAMES + DEADZONE_NAMES], 0, *[hw[n] for n in
                                                                             COULOMB_NAMES])
        return ca.vertcat(*p), hwv, ca.vertcat(*[hw[n] for n in DELAY_NAMES])

    def plant_of(self, s):
        vals = {n: float(s[i] * self.scale[i]) for i, n in enumerate(self.names)
                if n in PARAM_NAMES}
        for n, v in vals.items():
            lo, hi = RANGES[n]
            if not lo <= v <= hi:
                raise TwinrotorInputError(f"the estimate of {n} = {v:g} is outside its range "
                                          f"[{lo:g}, {hi:g}]: the fit failed")
        return self.plant0.replace(**vals)

    def tau_of(self, s):
        tau = list(self.tau0)
        for i, n in enumerate(self.names):
            if n in LAG_NAMES:
                tau[LAG_NAMES.index(n)] = float(s[i] * self.scale[i])
        return tuple(tau)

    def hw_of(self, s):
        """The dead zones, Coulomb torques and delays: estimated or as started."""
        hw = {n: float(v) for n, v in self.hw0.items()}
        for i, n in enumerate(self.names):
            if n in _HW_NAMES + DELAY_NAMES:
                hw[n] = float(s[i] * self.scale[i])
        return hw

    def _build(self):
        from twinrotor.ident.replay import delay_kernel

        M, nx, nq = self.M, self.nx, self.nq
        x0 = ca.SX.sym("x0", nx)
        U = ca.SX.sym("U", 2, self.W)
        Y = ca.SX.sym("Y", 2, M)
        s = ca.SX.sym("s", nq)
        p, hw, dly = self._model_params(s)
        step = plant_step(self.lag, False, self.coulomb)
        if self.delayed:  # u_eff[k] = sum_j K(d / h - j) u[k - j], the window's column k - j + jhi
            jlo, jhi = self.taps
            wts = {j: ca.vertcat(delay_kernel(dly[0] / self.h - j), delay_kernel(dly[1] / self.h - j))
                   for j in range(jlo, jhi + 1)}

            def held(k):
                return sum((wts[j] * U[:, k - j + jhi] for j in range(jlo, jhi + 1)),
                           ca.SX.zeros(2))
        else:
            def held(k):
                return U[:, k]
        x, res = x0, []
        for k in range(M):
            res.append(Y[:, k] - x[:2])
            uk = held(k)
            if self.lag:
                xn, vn, _ = step(x[:NX], x[NX:], uk, ca.SX.zeros(2), p, hw, self.h)
                x = ca.vertcat(xn, vn)
            else:
                x = step(x, uk, uk, ca.SX.zeros(2), p, hw, self.h)[0]
        R = ca.vec(ca.horzcat(*res))  # sample by sample: theta, psi
        z = ca.vertcat(x0, s)
        jx, jr = ca.jacobian(x, z), ca.jacobian(R, z)
        self.F = ca.Function("shoot", [x0, U, Y, s], [x, R], ["x0", "U", "Y", "s"], ["x_end", "R"])
        # its Jacobians, evaluated once per iterate (IPOPT's constraint Jacobian and Hessian
        # callbacks share them through _Derivatives) instead of by AD through the map in each
        self.FJ = ca.Function("shoot_jac", [x0, U, Y, s],
                              [x, R, jx[:, :nx], jx[:, nx:].T, jr[:, :nx], jr[:, nx:].T],
                              ["x0", "U", "Y", "s"], ["x_end", "R", "Ax", "AsT", "Rx", "RsT"])
        n = self.n_int
        self.Fm, self.FJm = self.F.map(n), self.FJ.map(n)
        # the NLP over w = [s, node states]
        w = ca.MX.sym("w", nq + nx * n)
        X0 = ca.reshape(w[nq:], nx, n)
        Xe, Rall = self.Fm(X0, ca.DM(self.U), ca.DM(self.Y), w[:nq])
        a = [l[0] for l in self.links]
        b = [l[1] for l in self.links]
        g = ca.vec(Xe[:, a] - X0[:, b]) if self.links else ca.MX(0, 1)
        r = ca.vec(Rall)
        self.w, self.g, self.r = w, g, r
        self.nlp = {"x": w, "f": 0.5 * ca.sumsqr(r), "g": g}
        # the Jacobians assembled from the intervals' blocks: the nonzeros of a block-diagonal
        # matrix of dense blocks, column by column, are the blocks side by side
        nr = 2 * M
        Ax, AsT = ca.MX.sym("Ax", nx, nx * n), ca.MX.sym("AsT", nq, nx * n)
        Rx, RsT = ca.MX.sym("Rx", nr, nx * n), ca.MX.sym("RsT", nq, nr * n)
        Jr = ca.horzcat(RsT.T, ca.MX(_blockdiag(nr, nx, n), ca.vec(Rx)))
        if self.links:
            Sa, Sb = _selector(a, nx, n), _selector(b, nx, n)
            G = ca.horzcat(ca.mtimes(Sa, AsT.T),
                           ca.mtimes(Sa, ca.MX(_blockdiag(nx, nx, n), ca.vec(Ax))) - Sb)
        else:
            G = ca.MX(0, w.numel())
        # Gauss-Newton Hessian J^T J of the residuals: positive semi-definite, no second
        # derivatives of the RK4 chain, exact at a zero-residual optimum
        self.assemble = ca.Function("assemble", [Ax, AsT, Rx, RsT],
                                    [G, ca.triu(ca.mtimes(Jr.T, Jr)), Jr],
                                    ["Ax", "AsT", "Rx", "RsT"], ["G", "triu_H", "Jr"])
        self.derivs = _Derivatives(self)

    def initial_nodes(self):
        """Angles measured, rates by a smoothed central difference, thrust voltages = u."""
        cols = []
        for j, k in self.kept:
            log = self.logs[j]
            a, b = max(0, k - 10), min(log.n - 1, k + 10)
            rate = (log.y[b] - log.y[a]) / ((b - a) * log.dt)
            col = [log.y[k, 0], log.y[k, 1], rate[0], rate[1]]
            if self.lag:
                col += list(log.u[max(0, k - 1)])
            cols.append(col)
        return np.array(cols).T

    def w0(self):
        """The starting iterate: the scaled starts (ratios 1), the initial nodes."""
        return np.r_[self.s0, self.initial_nodes().ravel(order="F")]

    def fisher(self):
        d = self.derivs.at(self.w0())  # the solver's first iterate: evaluated once for both
        nr, n = 2 * self.M, self.n_int
        Jx = d["Rx"].reshape(nr, self.nx, n, order="F").transpose(2, 0, 1)
        Js = d["RsT"].reshape(self.nq, nr, n, order="F").transpose(2, 1, 0)
        A = np.einsum("nri,nrj->ij", Js, Js)
        B = np.einsum("nri,nrj->nij", Js, Jx)
        C = np.einsum("nri,nrj->nij", Jx, Jx)
        corr = np.einsum("nij,njk,nlk->il", B, np.linalg.pinv(C, rcond=1e-12, hermitian=True), B,
                         optimize=True)
        return A - corr

    def bounds(self):
        """The scaled search range of each free parameter: its field's valid range within 1/50
        to 50 times the start; dead zones and Coulomb torques 0 to 50 units; delays -1 sample to
        delay_max."""
        lo, hi = np.empty(self.nq), np.empty(self.nq)
        for i, n in enumerate(self.names):
            if n in DELAY_NAMES:
                lo[i], hi[i] = -self.h / self.scale[i], self.delay_max / self.scale[i]
                continue
            if n in _HW_NAMES:  # >= 0, at most 50 units (5 V, 0.5 N m from 0)
                lo[i], hi[i] = 0.0, max(50.0, 2.0 * self.s0[i])
                continue
            a_, b_ = _TAU_RANGE if n in LAG_NAMES else RANGES[n]
            a, b = sorted((a_ / self.start[i], b_ / self.start[i]))
            lo[i], hi[i] = max(a, -50.0 if a < 0 else 0.02), min(b, 50.0)
        return lo, hi

    def at_bounds(self, s) -> tuple:
        """The estimates within :data:`BOUND_TOL` of a bound (module docstring)."""
        lo, hi = self.bounds()
        out = []
        for i, n in enumerate(self.names):
            v = float(s[i] * self.scale[i])
            unit = HW_SCALE.get(n, abs(float(self.start[i])) or 1.0)
            for side, b in (("lower", lo[i]), ("upper", hi[i])):
                b = float(b * self.scale[i])
                if self.scale[i] < 0:
                    side = "upper" if side == "lower" else "lower"
                tol = BOUND_TOL * (abs(b) if b != 0 else unit)
                if abs(v - b) <= tol:
                    out.append(Bound(n, v, b, side))
        return tuple(out)

    def solve(self, max_iter):
        opts = {**IPOPT_QUIET, "ipopt.max_iter": max_iter, "ipopt.tol": 1e-10,
                "ipopt.acceptable_tol": 1e-7,
                "hess_lag": self.derivs.hess, "jac_g": self.derivs.jac_g}
        solver = ca.nlpsol("S", "ipopt", self.nlp, opts)
        lbx = np.full(self.w.numel(), -np.inf)
        ubx = np.full(self.w.numel(), np.inf)
        lbx[:self.nq], ubx[:self.nq] = self.bounds()
        ng = self.g.numel()
        res = solver(x0=self.w0(), lbx=lbx, ubx=ubx, lbg=np.zeros(ng), ubg=np.zeros(ng))
        st = solver.stats()
        status = st.get("return_status", "unknown")
        return {"w": np.asarray(res["x"]).ravel(), "status": status,
                "converged": bool(st.get("success")), "iter": int(st.get("iter_count", -1))}

    def first_node(self, sol, j):
        """The estimated state at log j's first kept interval, and that interval's sample."""
        idx = next(i for i, (jj, _) in enumerate(self.kept) if jj == j)
        k = self.kept[idx][1]
        x = sol["w"][self.nq + idx * self.nx: self.nq + (idx + 1) * self.nx]
        return x, k

    def last_state(self, sol, j):
        """The estimated state at the end of log j's last kept interval, and that sample."""
        idx = max(i for i, (jj, _) in enumerate(self.kept) if jj == j)
        k = self.kept[idx][1]
        x = sol["w"][self.nq + idx * self.nx: self.nq + (idx + 1) * self.nx]
        xe, _ = self.F(x, self.U[:, idx * self.W:(idx + 1) * self.W],
                       self.Y[:, idx * self.M:(idx + 1) * self.M], sol["w"][:self.nq])
        return np.asarray(xe).ravel(), k + self.M

    def segments(self):
        """The contiguous runs of kept intervals: ``[(log index, first sample, end sample,
        first interval, intervals), ...]``."""
        out, i = [], 0
        while i < self.n_int:
            j, k = self.kept[i]
            m = 1
            while (i + m < self.n_int and self.kept[i + m][0] == j
                   and self.kept[i + m][1] == k + m * self.M):
                m += 1
            out.append((j, k, k + m * self.M, i, m))
            i += m
        return out

    def covariance(self, sol):
        """The estimate's Gauss-Newton and robust covariance (module docstring), and the
        residuals by segment."""
        import scipy.sparse as sp
        import scipy.sparse.linalg as spl

        from twinrotor.ident.resid import long_run_covariance

        w = sol["w"]
        s = w[:self.nq]
        d = self.derivs.at(w)
        Jr, G = _to_scipy(d["Jr"]), _to_scipy(d["G"])
        r = np.asarray(d["r"]).ravel()
        nw = w.size
        ng = G.shape[0]
        # per-output residual variance, degrees of freedom = residuals - (variables - constraints)
        dof = r.size - (nw - ng)
        ssr = np.array([np.sum(r[k::2] ** 2) for k in range(2)])
        sigma2 = ssr / (r.size / 2.0) * r.size / max(dof, 1)
        H = (Jr.T @ Jr).tocsc()
        K = sp.bmat([[H, G.T], [G, None]], format="csc") if ng else H
        E = np.zeros((K.shape[0], self.nq))
        E[np.arange(self.nq), np.arange(self.nq)] = 1.0
        X = spl.splu(K).solve(E)[:nw]
        wts = np.tile(sigma2, r.size // 2)
        JX = np.asarray(Jr @ X)
        cov_gn = JX.T @ (wts[:, None] * JX)
        # the linearised estimator: delta s = JX^T r = sum over samples of psi_t
        psi = (JX.reshape(-1, 2, self.nq) * r.reshape(-1, 2, 1)).sum(axis=1)
        res = r.reshape(-1, 2)
        segs, resid_segs, psi_segs = self.segments(), [], []
        for j, a, b, i0, m in segs:
            rows = slice(i0 * self.M, (i0 + m) * self.M)
            resid_segs.append(res[rows])
            psi_segs.append(psi[rows])
        cov_rob, bw, capped = long_run_covariance(psi_segs)
        out = {"s": s, "sigma": np.sqrt(sigma2), "r": r, "bandwidth": bw, "capped": capped,
               "segments": [(j, a, b, e) for (j, a, b, _, _), e in zip(segs, resid_segs)]}
        for key, cov in (("gn", cov_gn), ("rob", cov_rob)):
            se = np.sqrt(np.maximum(np.diag(cov), 0.0))
            with np.errstate(invalid="ignore", divide="ignore"):
                corr = cov / np.outer(se, se)
            out["se_gn" if key == "gn" else "se"] = se
            out["corr_gn" if key == "gn" else "corr"] = corr
        return out


def _to_scipy(m):
    return ca.DM(m).tocsc()


class _Derivatives:
    """The constraint Jacobian and the Gauss-Newton Hessian of a :class:`_Problem`, from one
    evaluation of the intervals' Jacobians per iterate (cached on the iterate's bytes)."""

    def __init__(self, prob):
        self.prob, self._key, self._val = prob, None, None
        nw, ng = prob.w.numel(), prob.g.numel()
        sp_g = prob.assemble.sparsity_out("G")
        sp_h = prob.assemble.sparsity_out("triu_H")
        derivs = self
        dense = ca.Sparsity.dense

        class _JacG(ca.Callback):
            def __init__(self):
                ca.Callback.__init__(self)
                self.construct("jac_g", {})

            def get_n_in(self): return 2
            def get_n_out(self): return 2
            def get_name_in(self, i): return ("x", "p")[i]
            def get_name_out(self, i): return ("g", "jac_g_x")[i]
            def get_sparsity_in(self, i): return (dense(nw, 1), dense(0, 1))[i]
            def get_sparsity_out(self, i): return (dense(ng, 1), sp_g)[i]

            def eval(self, arg):
                d = derivs.at(np.asarray(arg[0]).ravel())
                return [d["g"], d["G"]]

        class _Hess(ca.Callback):
            def __init__(self):
                ca.Callback.__init__(self)
                self.construct("gn_hess", {})

            def get_n_in(self): return 4
            def get_n_out(self): return 1
            def get_name_in(self, i): return ("x", "p", "lam_f", "lam_g")[i]
            def get_name_out(self, i): return "triu_hess"
            def get_sparsity_in(self, i): return (dense(nw, 1), dense(0, 1), dense(1, 1),
                                                  dense(ng, 1))[i]
            def get_sparsity_out(self, i): return sp_h

            def eval(self, arg):
                return [float(arg[2]) * derivs.at(np.asarray(arg[0]).ravel())["H"]]

        self.jac_g, self.hess = _JacG(), _Hess()

    def at(self, w):
        key = np.asarray(w, float).tobytes()
        if key != self._key:
            p = self.prob
            X0 = w[p.nq:].reshape(p.nx, p.n_int, order="F")
            Xe, R, Ax, AsT, Rx, RsT = p.FJm(X0, p.U, p.Y, w[:p.nq])
            G, H, Jr = p.assemble(Ax, AsT, Rx, RsT)
            Xe = np.asarray(Xe)
            a = [l[0] for l in p.links]
            b = [l[1] for l in p.links]
            g = (Xe[:, a] - X0[:, b]).ravel(order="F")
            self._key, self._val = key, {"g": ca.DM(g), "G": G, "H": H, "Jr": Jr,
                                         "r": np.asarray(R).ravel(order="F"),
                                         "Rx": np.asarray(Rx), "RsT": np.asarray(RsT)}
        return self._val


def _blockdiag(nr, nc, n):
    """The sparsity of n dense nr x nc blocks on the diagonal."""
    i, j, k = np.meshgrid(np.arange(n), np.arange(nc), np.arange(nr), indexing="ij")
    rows, cols = (i * nr + k).ravel(), (i * nc + j).ravel()  # column by column, block by block
    return ca.Sparsity.triplet(n * nr, n * nc, rows.tolist(), cols.tolist())


def _selector(idx, nx, n):
    """The constant matrix that picks the node blocks ``idx`` out of n blocks of nx rows."""
    rows = np.repeat(np.arange(len(idx)) * nx, nx) + np.tile(np.arange(nx), len(idx))
    cols = np.repeat(np.asarray(idx) * nx, nx) + np.tile(np.arange(nx), len(idx))
    return ca.DM(ca.Sparsity.triplet(len(idx) * nx, n * nx, rows.tolist(), cols.tolist()),
                 np.ones(rows.size))


def _check_log(log, what):
    t = np.asarray(log.t, float)
    if t.ndim != 1 or t.size < 3:
        raise TwinrotorInputError(f"{what}: needs at least 3 samples")
    dt = np.diff(t)
    if not np.all(np.isfinite(log.u)) or not np.all(np.isfinite(log.y)):
        raise TwinrotorInputError(f"{what}: non-finite voltages or angles")
    if dt.min() <= 0 or (dt.max() - dt.min()) > 1e-6 * dt.mean():
        raise TwinrotorInputError(f"{what}: the samples are not uniform in time "
                                  f"(steps {dt.min():g} to {dt.max():g} s)")


def _log_fit(log, model, x0, k, held_out, delay=None, keep=None):
    """The open-loop run of ``model`` (a configuration) on ``log`` from its sample k, state x0
    (the inputs before k feed the delays), scored from sample ``keep`` (default k) on."""
    from twinrotor.ident.replay import open_loop_angles

    with np.errstate(all="ignore"):
        yhat = open_loop_angles(log, model, x0, delay=delay, start=k)
    keep = k if keep is None else keep
    yhat = yhat[keep - k:]
    return LogFit(log.name, log.digest, log.t[keep:], log.y[keep:], yhat,
                  fit_percent(log.y[keep:], yhat), held_out)


def _as_logs(logs, columns, rows, plant):
    """Logs, the paths among them read (:func:`twinrotor.ident.logs.read_logs`)."""
    from twinrotor.ident.logs import read_logs

    if isinstance(logs, (str, os.PathLike)) or hasattr(logs, "u"):
        logs = [logs]
    out = []
    for item in logs:
        out += [item] if hasattr(item, "u") else read_logs([item], columns=columns, rows=rows,
                                                             plant=plant)
    return out


def _splits(logs, holdout, interval):
    """The first held-out sample of each log (n where nothing is held out); a held-out part
    needs at least two shooting intervals and so does the part estimated from."""
    out = []
    for log in logs:
        if holdout <= 0:
            out.append(log.n)
            continue
        k = int(round((1.0 - holdout) * log.n))
        need = 2 * max(2, int(round(interval / log.dt))) + 1
        if k < need or log.n - k < need:
            raise TwinrotorInputError(
                f"log {log.name}: {log.n} samples are too few to hold {100 * holdout:.0f} % out "
                f"for validation (each part needs {need}: two shooting intervals); a longer log, "
                "--holdout 0 or --validate LOG")
        out.append(k)
    return out


def _warnings(est) -> list:
    """The lines of every check that failed (module docstring)."""
    lines = [t.line() for t in est.residual_tests if not t.passed]
    n = len(est.names)
    for name, corr in (("", est.corr), (" (Gauss-Newton)", est.corr_gn)):
        if corr is None:
            continue
        for i in range(n):
            for j in range(i + 1, n):
                c = corr[i, j]
                if np.isfinite(c) and abs(c) > CORR_LIMIT and not (
                        name and abs(est.corr[i, j]) > CORR_LIMIT):
                    lines.append(f"{est.names[i]} and {est.names[j]} are correlated {c:+.4f}"
                                 f"{name}: the logs cannot tell them apart; fix one (--fix) or "
                                 "log a richer experiment")
    lines += [b.line() for b in est.at_bound]
    if est.bandwidth_capped:
        lines.append(f"the residuals are correlated over more than a fifth of the logs: the "
                     f"robust standard errors (window {est.bandwidth} samples) are themselves "
                     "uncertain")
    if not est.converged:
        lines.append(f"the fit did not converge ({est.status} after {est.iterations} iterations)")
    note = est.delay_overrides()[1]
    if note:
        lines.append(note)
    return lines


def _default_config():
    from twinrotor.params import Config

    return Config()


def _num(v):
    v = float(v)
    return v if math.isfinite(v) else None


def _matrix(m):
    if m is None:
        return None
    return [[_num(v) for v in row] for row in np.asarray(m)]
