"""Robustness of a scheme's exact discrete loop: the measures a tuning is held to, and the
distribution of the margins over a spread of plants and operating pitches.

:func:`robustness` measures one loop (the RK4 plant step and the scheme's own step linearised at
the trim, :func:`twinrotor.analysis.loop.loop_blocks`, the loop that ``twinrotor margins``
analyses) from :func:`twinrotor.analysis.loop.sensitivity_system`, whose response H gives

- the input sensitivity (I + L)^-1 = I + H[ud, du]: its diagonal entry i is S_i = 1 / (1 + L_i),
  L_i the loop of axis i broken at its plant input with the other axis closed. The **peak
  sensitivity** Ms_i = max |S_i| and the balanced **disk margin** alpha_i = 1 / max |S_i - 1/2|
  (skew 0) are those ``twinrotor margins`` reports for the axis;
- the **noise-to-control gain** ||K S||inf = max over omega of the largest singular value of
  H[u, n], the transfer from noise on the measured angles (before the loop's estimator) to the
  controller's voltages (V/rad): how much voltage one radian of measurement error at the worst
  frequency makes (one count of the pitch encoder, 1.53e-3 rad, times it is volts);
- the **spectral radius** of the closed loop (its largest pole magnitude; < 1: stable).

Each maximum is taken on a log grid up to the Nyquist frequency and refined between the grid
points around it (:func:`twinrotor.analysis.margins.refine_peak`). For smc the linearisation is
that of the law inside its boundary layer (the saturation of s / phi is linear there), for mpc
that of the unconstrained solver (no constraint is active at the trim): both are the Jacobians
of the steps that run.

:func:`margin_spread` (``twinrotor margins --draws N --spread FIELD=FRAC``): the per-axis gain,
phase and disk margins, Ms and the spectral radius of the nominal loop and of ``N`` Monte-Carlo
plants (each field uniform within +/- its fraction, the draws of ``twinrotor sweep --draws``:
``numpy.random.default_rng([mc_seed, j])``), optionally each at a pitch drawn uniformly in a
range; the distribution's worst value, 5th percentile, median and the fraction of unstable
plants. An unstable plant has no margin: it counts as a margin of 0 (and an Ms of infinity) in
the distribution, and in the unstable fraction.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from twinrotor.analysis.loop import AXES, loop_blocks, loop_model, loop_transfer, sensitivity_system
from twinrotor.analysis.margins import Response, frequency_grid, margins, refine_peak
from twinrotor.errors import TwinrotorInputError

__all__ = ["Robustness", "robustness", "robustness_of", "MarginSpread", "margin_spread",
           "spread_draws", "SPREAD_QUANTITIES", "GRID_POINTS", "MAX_DRAWS", "check_spread"]

#: The most Monte-Carlo plants :func:`margin_spread` analyses (each a linearisation and a
#: frequency response of about 25 ms on one core: 20,000 take some 8 minutes).
MAX_DRAWS = 20_000
#: Points of the frequency grid :func:`robustness` locates its peaks on (then refined).
GRID_POINTS = 1500
#: The quantities of :func:`margin_spread`, per axis: (key, unit, what, the worse direction).
SPREAD_QUANTITIES = (("disk_margin", "-", "balanced disk margin", "low"),
                     ("gain_margin_db", "dB", "upper gain margin", "low"),
                     ("phase_margin_deg", "deg", "phase margin", "low"),
                     ("peak_sensitivity", "-", "peak sensitivity Ms", "high"))


@dataclasses.dataclass(frozen=True)
class Robustness:
    """The robustness measures of one loop (module docstring); SI, per axis (pitch, yaw).

    Attributes
    ----------
    controller : str
    theta0 : float
        Operating pitch (rad).
    stable : bool
        Every closed-loop pole strictly inside the unit circle.
    spectral_radius : float
    peak_sensitivity, disk_margin : tuple of float or None
        Ms and alpha per axis; None when the loop is unstable (no margin).
    noise_gain : float or None
        ||K S||inf (V/rad); None when unstable.
    noise_gain_rad_s : float or None
        Its frequency (rad/s, the grid point of the peak).
    reason : str
        Why the measures are None ("" otherwise).
    """

    controller: str
    theta0: float
    stable: bool
    spectral_radius: float
    peak_sensitivity: tuple | None
    disk_margin: tuple | None
    noise_gain: float | None
    noise_gain_rad_s: float | None
    reason: str = ""

    def as_dict(self) -> dict:
        """JSON-ready (None for an undefined measure)."""
        out = dataclasses.asdict(self)
        for k in ("peak_sensitivity", "disk_margin"):
            out[k] = None if out[k] is None else [float(v) for v in out[k]]
        return out


def robustness(config, controller="pid", theta0: float | None = None, omega=None,
               n: int = GRID_POINTS) -> Robustness:
    """The robustness measures of ``controller``'s loop at pitch ``theta0`` (module docstring).

    Parameters
    ----------
    config : Config
        Plant (and its perturbation: the true plant), gains, sensors and estimator, ``sim.dt``.
    controller : str or Scheme
    theta0 : float, optional
        Operating pitch (rad; default the pitch reference ``sim.ref_pitch``, where the loop holds
        the disturbance once the step is over).
    omega : array_like, optional
        The frequency grid (rad/s; default ``n`` log-spaced points up to the Nyquist frequency).
    n : int
        Points of the default grid.

    Returns
    -------
    Robustness

    Raises
    ------
    TwinrotorInputError
        As :func:`twinrotor.analysis.loop.loop_model` (an operating point the plant cannot hold,
        a refused configuration), or a zero-delay AFC (an algebraic loop, a bound).
    """
    theta0 = config.value("sim.ref_pitch") if theta0 is None else float(theta0)
    blocks = loop_blocks(config, controller, theta0)
    sys = sensitivity_system(blocks)
    if sys is None:
        raise TwinrotorInputError(f"{blocks.scheme.name} with afc.delay = 0 measures this sample's "
                                  "torque (an algebraic loop, a non-causal bound): it has no "
                                  "robustness measures")
    return robustness_of(sys, blocks.scheme.name, theta0, omega, n)


def robustness_of(sys, controller: str = "", theta0: float = 0.0, omega=None,
                  n: int = GRID_POINTS) -> Robustness:
    """:func:`robustness` of a :func:`~twinrotor.analysis.loop.sensitivity_system` ``sys``."""
    rho = float(np.max(np.abs(np.linalg.eigvals(sys.A)))) if sys.nstates else 0.0
    if not rho < 1.0:
        return Robustness(controller, theta0, False, rho, None, None, None, None,
                          f"undefined: the closed loop is unstable (spectral radius {rho:.6g})")
    omega = frequency_grid(sys.dt, n) if omega is None else np.asarray(omega, float)
    resp = Response(sys)
    H = resp(omega)
    ms, dm = [], []
    for i in range(2):
        S = 1.0 + H[:, i, i]
        one = lambda w, i=i: 1.0 + resp.at(w)[i, i]  # noqa: E731
        ms.append(refine_peak(lambda w: abs(one(w)), omega, np.abs(S))[0])
        dm.append(1.0 / refine_peak(lambda w: abs(one(w) - 0.5), omega, np.abs(S - 0.5))[0])
    ks, w_ks = refine_peak(lambda w: _sigma_max(resp.at(w)[None, 2:4, 2:4])[0], omega,
                           _sigma_max(H[:, 2:4, 2:4]))
    return Robustness(controller, theta0, True, rho, tuple(ms), tuple(dm), float(ks),
                      float(w_ks))


@dataclasses.dataclass
class MarginSpread:
    """The margins of :func:`margin_spread`: ``nominal`` and each of ``draws`` (dicts of
    :func:`_margin_record`), the ``summary`` per axis and quantity, and the ``settings``."""

    controller: str
    nominal: dict
    draws: list
    summary: dict
    settings: dict

    def as_dict(self) -> dict:
        """JSON-ready (the caller's :func:`twinrotor.result.json_safe` turns inf into None)."""
        return {"controller": self.controller, "settings": self.settings,
                "nominal": self.nominal, "summary": self.summary, "draws": self.draws}


def spread_draws(spread, draws: int, mc_seed: int = 0) -> list:
    """``[{"perturb.<field>": fraction, ...}, ...]``: the Monte-Carlo plants of ``twinrotor sweep
    --draws`` (draw j: ``numpy.random.default_rng([mc_seed, j])``, each field uniform within +/-
    its fraction, in the order given)."""
    out = []
    for j in range(int(draws)):
        rng = np.random.default_rng([mc_seed, j])
        out.append({f"perturb.{f}": float(rng.uniform(-v, v)) for f, v in spread})
    return out


def check_spread(draws, spread, mc_seed=0) -> None:
    """Refuse, in one line naming the option, what :func:`margin_spread` cannot run: ``draws``
    outside [1, :data:`MAX_DRAWS`], a negative ``mc_seed``, no ``spread`` or a field in it
    twice."""
    if isinstance(draws, bool) or not isinstance(draws, (int, np.integer)) or not (
            1 <= draws <= MAX_DRAWS):
        raise TwinrotorInputError(f"--draws {draws!r}: a whole number of Monte-Carlo plants in "
                                  f"[1, {MAX_DRAWS:,}] (each a linearisation of about 25 ms)")
    if isinstance(mc_seed, bool) or not isinstance(mc_seed, (int, np.integer)) or mc_seed < 0:
        raise TwinrotorInputError(f"--mc-seed {mc_seed!r}: must be a whole number >= 0")
    if not spread:
        raise TwinrotorInputError("--draws needs --spread FIELD=FRAC (which plant fields vary)")
    fields = [f for f, _ in spread]
    if len(set(fields)) < len(fields):
        dup = next(f for f in fields if fields.count(f) > 1)
        raise TwinrotorInputError(f"--spread {dup}: given more than once; give each field once")


def margin_spread(config, controller="pid", draws: int = 200, spread=(), theta0: float = 0.0,
                  pitch_range=None, mc_seed: int = 0, other: str = "closed",
                  progress=None) -> MarginSpread:
    """The margins of the nominal loop and of ``draws`` Monte-Carlo plants (module docstring).

    Parameters
    ----------
    config : Config
        The configuration (the controller keeps its nominal model; each draw perturbs the true
        plant through ``perturb.<field>``).
    controller : str or Scheme
    draws : int
        Monte-Carlo plants.
    spread : sequence of (str, float)
        ``(plant field, fraction)``.
    theta0 : float
        Operating pitch of the nominal loop and, without ``pitch_range``, of every draw (rad).
    pitch_range : (float, float), optional
        Each draw's pitch uniform in [lo, hi] (rad; ``numpy.random.default_rng([mc_seed, j,
        1])``, apart from the plant's draws).
    mc_seed : int
    other : {"closed", "open"}
        The other axis while one is broken (:func:`twinrotor.analysis.loop.loop_transfer`).
    progress : callable, optional
        Called with the number of draws done, now and then.

    Returns
    -------
    MarginSpread
    """
    check_spread(draws, spread, mc_seed)
    if pitch_range is not None:
        lo, hi = (float(v) for v in pitch_range)
        tmax = config.plant.theta_max
        if not (-tmax <= lo <= hi <= tmax):
            raise TwinrotorInputError(
                f"--pitch-range {math.degrees(lo):g},{math.degrees(hi):g} deg: must be an interval "
                f"LO <= HI inside +/-{math.degrees(tmax):.4g} deg (plant.theta_max)")
    nominal = _margin_record(config, controller, theta0, other)
    records = []
    for j, over in enumerate(spread_draws(spread, draws, mc_seed)):
        th = theta0 if pitch_range is None else float(
            np.random.default_rng([mc_seed, j, 1]).uniform(*pitch_range))
        rec = _margin_record(config.with_overrides(over), controller, th, other)
        records.append({"draw": j, "perturb": {k[len("perturb."):]: v for k, v in over.items()},
                        **rec})
        if progress is not None and (j + 1) % 20 == 0:
            progress(j + 1)
    summary = {"unstable_fraction": float(np.mean([not r["stable"] for r in records])),
               "spectral_radius": _stats([r["spectral_radius"] for r in records], "high")}
    for ax in AXES:
        summary[ax] = {key: _stats([_as_number(r[ax][key], key, r["stable"]) for r in records],
                                   worse) for key, _, _, worse in SPREAD_QUANTITIES}
    settings = {"draws": int(draws), "spread": {f: float(v) for f, v in spread},
                "mc_seed": int(mc_seed), "theta0_deg": math.degrees(theta0),
                "pitch_range_deg": None if pitch_range is None else
                [math.degrees(v) for v in pitch_range], "other_axis": other,
                "unstable": "a draw whose loop is unstable counts as margin 0 and Ms infinite",
                "percentiles": "the 5th of the margins and the 95th of Ms: the order statistic "
                               "on the worse side (numpy.percentile, method lower / higher)",
                "units": {k: u for k, u, _, _ in SPREAD_QUANTITIES}}
    return MarginSpread(nominal["controller"], nominal, records, summary, settings)


# ------------------------------------------------------------------------------------------------
def _sigma_max(M):
    """Largest singular value of each 2x2 matrix of ``M`` (N, 2, 2), in closed form."""
    f = np.sum(np.abs(M) ** 2, axis=(1, 2))
    det = np.abs(M[:, 0, 0] * M[:, 1, 1] - M[:, 0, 1] * M[:, 1, 0])
    return np.sqrt(0.5 * (f + np.sqrt(np.maximum(f * f - 4.0 * det * det, 0.0))))


def _margin_record(config, controller, theta0, other):
    """The per-axis margins (:func:`twinrotor.analysis.margins.margins`) and the spectral radius
    of one loop, as ``twinrotor margins`` computes them."""
    model = loop_model(config, controller, theta0)
    rho = float(np.max(np.abs(model.poles())))
    out = {"controller": model.controller, "theta0_deg": math.degrees(theta0),
           "stable": bool(rho < 1.0), "spectral_radius": rho}
    for ax in AXES:
        m = margins(loop_transfer(model, ax, other), ax)
        out[ax] = {key: getattr(m, key) for key, _, _, _ in SPREAD_QUANTITIES}
        out[ax]["reasons"] = {k: v for k, v in m.reasons.items()
                              if k in dict((q[0], 1) for q in SPREAD_QUANTITIES)}
    return out


def _as_number(v, key, stable):
    """A margin for the distribution: an unstable loop has none (0; Ms infinite); an infinite
    margin (None with a stable loop) is infinite."""
    if not stable:
        return math.inf if key == "peak_sensitivity" else 0.0
    return math.inf if v is None else float(v)


def _stats(values, worse):
    """Worst, 5th percentile of the worse side (an order statistic, never an interpolation with
    an infinite margin), median of ``values``."""
    v = np.asarray(values, float)
    if worse == "low":
        return {"worst": float(np.min(v)), "p5": float(np.percentile(v, 5, method="lower")),
                "median": float(np.median(v))}
    return {"worst": float(np.max(v)), "p95": float(np.percentile(v, 95, method="higher")),
            "median": float(np.median(v))}
