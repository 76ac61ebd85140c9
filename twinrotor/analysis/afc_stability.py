"""Stability of an AFC loop against the estimated inertia and the sampling period.

The model
    The coupled two-axis discrete loop of :func:`twinrotor.analysis.loop.loop_model` of any
    scheme with an AFC (one that holds ``afc.IN``): its own step linearised, the IN it uses held
    and set to each value scanned. For PID-AFC, at sample k, per axis::

        alpha'_k = (w_k - w_{k-1}) / dt                       measured acceleration, one sample old
        T'_k     = K u_{k-1}                                  measured torque of the previous sample
        D'_k     = T'_k - (1 - ff_in_estimate) K_nom [u_ff_{k-1}, 0] - IN alpha'_k     eqs (20)-(21)
        Q*_k     = WF D'_k                                    eq. (19)
        u_k      = u_pid_k + [u_ff_k, 0] + K_nom^-1 Q*_k      (no saturation)

    with K the true thrust gains (the torque sensor measures the real plant), K_nom, IN, WF the
    controller's. The plant is the zero-order-hold discretisation of the true plant's
    linearisation at theta0. Nothing is decoupled: the cross thrust gains, the feed-forward's
    cross torque and, at theta0 != 0, the inertia coupling all stay in.

The ratio
    rho = IN / J_true, the estimated over the true effective inertia at theta0 (eqs 7-8), per
    axis. For ``axis = "pitch"`` (``"yaw"``) the ratio of that axis varies and the other axis
    keeps its configured IN; for ``"both"`` both axes have the same rho (what ``afc.inertia_scale``
    sets when the true plant is the nominal one).

    The closed-loop matrix is affine in (IN_pitch, IN_yaw) (IN enters the controller's output
    equation linearly and neither the plant nor the sensor has a direct feedthrough), so it is
    built three times and the scan only computes eigenvalues. For PID-AFC-IL the learnt IN is
    held at its initial value, for PID-AFC-FL the fuzzy IN at its value at the operating point.

Stability criterion
    Every closed-loop pole strictly inside the unit circle (spectral radius < 1). The interval
    [low, high] of stable ratios that contains the configured ratio is found by a scan of
    ``n`` ratios on [0, ``rho_max``] and bisection of both edges to a relative tolerance ``tol``.

    Why there is an upper edge near 2: without damping and PID, with the plant's ZOH update
    w_{k+1} = w_k + dt tau_k / J, the measured acceleration is alpha'_k = tau_{k-1} / J, so the AFC
    torque obeys tau_k = WF (1 - rho) tau_{k-1} + (PID): a pole at z = WF (1 - rho), inside the
    unit circle for 1 - 1/WF < rho < 1 + 1/WF. Damping, the PID and the coupling move the edges
    (see :func:`inertia_ratio_range`); the one-sample delay is what makes an over-estimated
    inertia destabilising, at about half the sampling frequency.

The linear analysis ignores voltage saturation; :func:`verify_boundary` checks a predicted edge by
nonlinear simulation (:func:`twinrotor.closed_loop.simulate`) with unbounded voltages.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from twinrotor.analysis.linearize import at_operating_point
from twinrotor.analysis.loop import AXES, loop_model
from twinrotor.errors import TwinrotorInputError
from twinrotor.params import Config

__all__ = ["RATIO_AXES", "InertiaModel", "SampleInertiaModel", "inertia_model",
           "sample_inertia_model", "RatioRange", "inertia_ratio_range", "ratio_range_vs_dt",
           "ratio_range_vs_delay",
           "BoundaryCheck", "verify_boundary", "has_afc"]

#: Which ratio a scan varies.
RATIO_AXES = ("pitch", "yaw", "both")


def has_afc(controller, config: Config | None = None) -> bool:
    """Whether ``controller`` has an AFC whose IN the analysis can set (it holds ``afc.IN``)."""
    from twinrotor.closed_loop import closed_loop

    return any(n == "afc.IN" for n, _ in closed_loop(controller, config).controller_analysis()[2])


@dataclasses.dataclass
class InertiaModel:
    """The closed-loop matrix of the PID-AFC loop as an affine function of IN.

    A(IN) = A0 + IN_pitch A1 + IN_yaw A2 (exact); ``J_true`` the true effective inertias at
    theta0 (kg m^2); ``IN_config`` the configured estimate (kg m^2); ``dt`` (s).
    """

    A0: np.ndarray
    A1: np.ndarray
    A2: np.ndarray
    J_true: np.ndarray
    IN_config: np.ndarray
    dt: float
    theta0: float

    def inertia(self, rho: float, axis: str) -> np.ndarray:
        """IN (kg m^2) for ratio ``rho`` on ``axis`` (the other axis at its configured IN)."""
        IN = self.IN_config.copy()
        if axis in ("pitch", "both"):
            IN[0] = rho * self.J_true[0]
        if axis in ("yaw", "both"):
            IN[1] = rho * self.J_true[1]
        return IN

    def matrix(self, IN) -> np.ndarray:
        return self.A0 + IN[0] * self.A1 + IN[1] * self.A2

    def radius(self, rho: float, axis: str) -> float:
        """Spectral radius of the closed loop at ratio ``rho`` on ``axis``."""
        return float(np.max(np.abs(np.linalg.eigvals(self.matrix(self.inertia(rho, axis))))))

    @property
    def ratio_config(self) -> np.ndarray:
        return self.IN_config / self.J_true


class SampleInertiaModel:
    """The closed loop's sample map linearised at the operating point, as a function of the IN
    the AFC uses: the Jacobian of one sample of plant and controller
    (:meth:`twinrotor.closed_loop.ClosedLoop.sample_map`: every substep, the algebraic loop of a
    zero-delay AFC solved) with respect to the plant state, the controller's non-frozen state and
    the previous voltages. For loops that :class:`InertiaModel` does not cover (``afc.delay`` = 0,
    ``afc.substeps`` > 1); same interface. A matrix that cannot be formed (at IN = 0 the
    zero-delay loop has no solution) counts as unstable."""

    def __init__(self, jac, args, h, sl, J_true, IN_config, dt, theta0):
        self._jac, self._args, self._h, self._sl = jac, args, h, sl
        self.J_true, self.IN_config, self.dt, self.theta0 = J_true, IN_config, dt, theta0

    inertia = InertiaModel.inertia
    ratio_config = InertiaModel.ratio_config

    def matrix(self, IN) -> np.ndarray:
        h = self._h.copy()
        h[self._sl] = IN
        with np.errstate(all="ignore"):
            return np.array(self._jac(*self._args, h))

    def radius(self, rho: float, axis: str) -> float:
        A = self.matrix(self.inertia(rho, axis))
        if not np.all(np.isfinite(A)):
            return math.inf
        return float(np.max(np.abs(np.linalg.eigvals(A))))


def sample_inertia_model(config: Config | None = None, theta0: float = 0.0,
                         controller="pid-afc") -> SampleInertiaModel:
    """Build :class:`SampleInertiaModel` of ``controller`` at pitch ``theta0``."""
    import casadi as ca

    from twinrotor.analysis.linearize import operating_point, trim

    config = at_operating_point(config or Config(), theta0)
    op = operating_point(controller, config, theta0)
    loop = op.loop
    f, _ = loop.sample_map()
    ins = [f.sx_in(i) for i in range(f.n_in())]
    outs = f.call(ins)
    keep = [i for i, n in enumerate(loop.c.names) if n not in loop.frozen]
    x, c, u_prev, sat, act, io = ins[0], ins[1], ins[2], ins[3], ins[4], ins[6]
    z_in = ca.vertcat(x, c[keep] if keep else ca.SX(0, 1), u_prev, sat, act, io)
    z_out = ca.vertcat(outs[0], outs[1][keep] if keep else ca.SX(0, 1), outs[2], outs[3], outs[4],
                       outs[6])
    jac = ca.Function("sample_jac", ins, [ca.jacobian(z_out, z_in)])
    true = config.true_plant()
    u0 = trim(true, theta0)
    io0 = [u0[0 if n.endswith("_theta") else 1] if n != "jit_rng" else 1.0 for n in loop.io.names]
    args = [op.y0, op.c0, u0, np.zeros(2), u0 if loop.lag else np.zeros(0),
            np.ones(len(loop.sens)), np.array(io0, float), 0.0, op.r0, np.zeros(2), op.P,
            np.zeros(4)]
    return SampleInertiaModel(jac, args, op.h, op.offsets["afc.IN"], true.inertia(theta0),
                              op.held("afc.IN"), config.value("sim.dt"), float(theta0))


def inertia_model(config: Config | None = None, theta0: float = 0.0,
                  controller="pid-afc"):
    """The closed loop as a function of the IN the AFC uses: :class:`InertiaModel` (affine, from
    three loop models: IN = 0, unit pitch, unit yaw) for the one-sample-delay AFC run once per
    sample, :class:`SampleInertiaModel` otherwise; the configured IN is the one the scheme holds
    at the operating point."""
    from twinrotor.closed_loop import closed_loop

    config = at_operating_point(config or Config(), theta0)
    if not has_afc(controller, config):
        raise TwinrotorInputError(f"controller {getattr(controller, 'name', controller)!r} has no "
                                  "AFC (it holds no afc.IN): no stability range in IN/J")
    loop = closed_loop(controller, config)
    if loop.uses_now or loop.n_substeps > 1:
        return sample_inertia_model(config, theta0, controller)
    base = loop_model(config, controller, theta0)
    ms = [loop_model(config, controller, theta0, holds={"afc.IN": IN})
          for IN in ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0))]
    A0 = ms[0].closed.A
    return InertiaModel(A0, ms[1].closed.A - A0, ms[2].closed.A - A0, ms[0].inertia_true,
                        np.asarray(base.inertia, float), config.value("sim.dt"), float(theta0))


@dataclasses.dataclass
class RatioRange:
    """The interval of inertia ratios with a stable closed loop.

    Attributes
    ----------
    axis : str
        ``"pitch"``, ``"yaw"`` or ``"both"`` (see the module docstring).
    low, high : float or None
        Edges of the stable interval containing the configured ratio (or the widest one if that
        ratio is unstable); ``low`` = 0.0 when stable down to rho = 0, ``high`` None when stable up
        to the scan's end ``rho_max`` (see ``reasons``). None for both if nothing is stable.
    ratio_config : float
        The configured ratio on ``axis`` (pitch's for ``"both"``).
    config_stable : bool
        Whether the configured ratio lies inside the stable interval.
    rho, radius : ndarray
        The scan: ratios and spectral radii.
    dt : float
        Sampling period (s).
    reasons : dict
    """

    axis: str
    low: float | None
    high: float | None
    ratio_config: float
    config_stable: bool
    rho: np.ndarray
    radius: np.ndarray
    dt: float
    reasons: dict

    def as_list(self):
        return [self.low, self.high]


def inertia_ratio_range(config: Config | None = None, theta0: float = 0.0, axis: str = "pitch",
                        rho_max: float = 5.0, n: int = 1001, tol: float = 1e-7,
                        model: InertiaModel | None = None, controller="pid-afc") -> RatioRange:
    """The interval [low, high] of ratios rho = IN / J_true with every closed-loop pole in |z| < 1.

    Scan of ``n`` ratios on [0, ``rho_max``], then bisection of each edge between the last stable
    and the first unstable scan point until its width is below ``tol`` (relative to the edge).

    Parameters
    ----------
    config : Config, optional
        As for :func:`~twinrotor.analysis.linear.loop_model` (``sim.dt`` matters).
    theta0 : float
        Operating pitch (rad).
    axis : {"pitch", "yaw", "both"}
        Which ratio varies (module docstring).
    rho_max, n, tol : float, int, float
        Scan range, scan points, relative tolerance of the edges.
    model : InertiaModel, optional
        A prebuilt :func:`inertia_model` (then ``config``, ``theta0`` and ``controller`` are not
        used).
    controller : str or Scheme
        A scheme with an AFC (default ``"pid-afc"``).

    Returns
    -------
    RatioRange
    """
    if axis not in RATIO_AXES:
        raise TwinrotorInputError(f"axis = {axis!r}: valid values are {', '.join(RATIO_AXES)}")
    if not (rho_max > 0 and n >= 3):
        raise TwinrotorInputError(f"rho_max = {rho_max!r}, n = {n!r}: need rho_max > 0, n >= 3")
    m = model or inertia_model(config, theta0, controller)
    rho = np.linspace(0.0, rho_max, n)
    rad = np.array([m.radius(r, axis) for r in rho])
    stable = rad < 1.0
    r_cfg = float(m.ratio_config[0 if axis in ("pitch", "both") else 1])
    reasons = {}
    runs = _runs(stable)
    if not runs:
        other = ("" if axis == "both" else
                 f" with the {'yaw' if axis == 'pitch' else 'pitch'} axis at its configured IN")
        reasons["low"] = reasons["high"] = f"no stable ratio in [0, {rho_max:g}]{other}"
        return RatioRange(axis, None, None, r_cfg, False, rho, rad, m.dt, reasons)
    hit = [ab for ab in runs if rho[ab[0]] <= r_cfg <= rho[ab[1]]]
    i0, i1 = hit[0] if hit else max(runs, key=lambda ab: ab[1] - ab[0])

    def f(r):
        return m.radius(r, axis) < 1.0

    if i0 == 0:
        low = 0.0
        reasons["low"] = "stable down to rho = 0 (IN = 0)"
    else:
        low = _bisect(f, rho[i0 - 1], rho[i0], tol)
    if i1 == n - 1:
        high = None
        reasons["high"] = f"stable up to the end of the scan, rho_max = {rho_max:g}"
    else:
        high = _bisect(f, rho[i1 + 1], rho[i1], tol)
    ok = (high is None or r_cfg < high) and r_cfg >= low and f(r_cfg)
    return RatioRange(axis, low, high, r_cfg, bool(ok), rho, rad, m.dt, reasons)


def ratio_range_vs_dt(config: Config | None = None, theta0: float = 0.0, axis: str = "pitch",
                      dts=(2.5e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2, 2e-2), controller="pid-afc",
                      **kw) -> list:
    """:func:`inertia_ratio_range` at each sampling period in ``dts`` (s), the gains unchanged."""
    config = config or Config()
    out = []
    for dt in dts:
        dur = max(config.value("sim.duration"), 10 * dt)
        dur = round(dur / dt) * dt
        c = config.with_overrides({"sim.dt": float(dt), "sim.duration": float(dur)})
        out.append(inertia_ratio_range(c, theta0, axis,
                                       model=inertia_model(c, theta0, controller), **kw))
    return out


def ratio_range_vs_delay(config: Config | None = None, theta0: float = 0.0, axis: str = "both",
                         delays=(0, 1, 2, 3, 4, 5), controller="pid-afc", **kw) -> list:
    """:func:`inertia_ratio_range` at each I/O delay in ``delays`` (samples, ``sim.io_delay``:
    z^-d states in the loop, :mod:`twinrotor.model.timing`), everything else unchanged.

    Where the AFC's T' is its own command (``afc.torque = command`` or ``model``, as on the rig)
    the torque it subtracts is d samples ahead of the one the measured acceleration responds to:
    without damping and PID the AFC torque then obeys tau_k = WF (tau_{k-1} - rho tau_{k-1-d}),
    whose upper edge at WF = 1 is rho = 2 sin(pi / (2 (2 d + 1))) (2 at d = 0, 1 at d = 1). A
    torque sensor (``afc.torque = true``) measures the delayed torque itself and keeps that edge."""
    config = config or Config()
    return [inertia_ratio_range(c, theta0, axis, model=inertia_model(c, theta0, controller), **kw)
            for c in (config.with_overrides({"sim.io_delay": int(d)}) for d in delays)]


@dataclasses.dataclass
class BoundaryCheck:
    """One nonlinear run at a ratio near a predicted stability edge.

    Attributes
    ----------
    rho : float
        The ratio simulated.
    axis : str
        Which ratio (:data:`RATIO_AXES`).
    stable_predicted : bool
        The linear prediction (spectral radius < 1).
    diverged : bool
        simulate's verdict (a state non-finite or beyond 1e6); ``t_diverged`` (s) when it was seen.
    growth : float
        Growth of the oscillation: the largest second difference |y_{k+1} - 2 y_k + y_{k-1}|
        (rad) of pitch and yaw over the last fifth of the run divided by that over the second
        fifth (the second difference suppresses the slow PID transient and keeps the fast AFC
        modes); inf if the run diverged.
    settled : bool
        Both axes inside their settling band at the end of the run.
    final_error : float
        max |r - y| (rad) at the last sample (inf if diverged).
    """

    rho: float
    axis: str
    stable_predicted: bool
    diverged: bool
    t_diverged: float | None
    growth: float
    settled: bool
    final_error: float

    @property
    def outcome(self) -> str:
        """``"diverged"``, ``"growing"`` (oscillation growth > 2) or ``"settled"`` (else ``"bounded"``)."""
        if self.diverged:
            return "diverged"
        if self.growth > 2.0:
            return "growing"
        return "settled" if self.settled else "bounded"

    @property
    def agrees(self) -> bool:
        """Whether the nonlinear run confirms the prediction (stable: settled and not growing;
        unstable: diverged or growing)."""
        if self.stable_predicted:
            return self.outcome == "settled" and self.growth < 1.0
        return self.outcome in ("diverged", "growing")


def verify_boundary(config: Config | None, theta0: float, axis: str, rhos, model=None,
                    duration: float = 5.0, step=(math.radians(2.0), math.radians(2.0)),
                    u_max: float = 1e9, controller="pid-afc") -> list:
    """Simulate ``controller`` (an AFC scheme whose IN is the configured one, PID-AFC by default)
    at each ratio in ``rhos``, voltage limits ``u_max`` (V), no disturbance.

    The linear analysis ignores saturation, so the voltage limits are lifted (``plant.u_p_max``
    and ``plant.u_y_max`` = ``u_max``) lest saturation hide an instability. IN is set through
    ``afc.inertia_pitch``/``afc.inertia_yaw`` as rho times the true effective inertia at theta0
    (for ``axis = "both"`` with an unperturbed plant through ``afc.inertia_scale = rho``, the
    same thing). The run starts at rest at theta0 and steps the references by ``step`` (rad): a
    small step keeps the pitch near theta0, where the yaw inertia, hence the yaw ratio, is the
    one analysed (J_yaw varies as cos^2 theta). ``duration`` (s): long enough to settle inside
    the edge (about 5 s); near the lower edge the critical mode grows slowly (take 20 s).
    """
    config = at_operating_point(config or Config(), theta0, step)
    m = model or inertia_model(config, theta0)
    base = config.with_overrides({"plant.u_p_max": u_max, "plant.u_y_max": u_max,
                                  "disturbance.kind": "none", "sim.duration": float(duration)})
    from twinrotor.closed_loop import simulate

    out = []
    for rho in rhos:
        rho = float(rho)
        if axis == "both" and not base.perturb:
            sets = {"afc.inertia_scale": rho, "afc.inertia_pitch": 0.0, "afc.inertia_yaw": 0.0}
        else:
            IN = m.inertia(rho, axis)
            sets = {"afc.inertia_pitch": float(IN[0]), "afc.inertia_yaw": float(IN[1])}
        cfg = base.with_overrides(sets)
        tr = simulate(controller, cfg)
        s = cfg.sim
        y = tr.states[:2]
        n = y.shape[1]
        if tr.diverged or not np.all(np.isfinite(y)):
            growth, settled, fin = math.inf, False, math.inf
        else:
            d2 = np.abs(y[:, 2:] - 2.0 * y[:, 1:-1] + y[:, :-2])
            early, late = np.max(d2[:, n // 5:2 * n // 5]), np.max(d2[:, 4 * n // 5:])
            growth = float(late / early) if early > 0 else (0.0 if late == 0 else math.inf)
            settled = all(tr.metrics[f"{a}_settled"] for a in AXES)
            fin = float(np.max(np.abs(y[:, -1] - [s.ref_pitch, s.ref_yaw])))
        out.append(BoundaryCheck(rho, axis, m.radius(rho, axis) < 1.0, tr.diverged,
                                 tr.metrics["t_diverged"], growth, settled, fin))
    return out


# ------------------------------------------------------------------------------------------------
def _runs(mask):
    """Index intervals [i0, i1] of consecutive True entries."""
    out, start = [], None
    for i, v in enumerate(mask):
        if v and start is None:
            start = i
        elif not v and start is not None:
            out.append((start, i - 1))
            start = None
    if start is not None:
        out.append((start, len(mask) - 1))
    return out


def _bisect(is_stable, bad, good, tol):
    """The edge between an unstable ratio ``bad`` and a stable ratio ``good``."""
    while abs(good - bad) > tol * max(abs(good), abs(bad), 1e-12):
        mid = 0.5 * (good + bad)
        if is_stable(mid):
            good = mid
        else:
            bad = mid
    return 0.5 * (good + bad)
