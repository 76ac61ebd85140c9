"""An inertia estimator that holds on the rig: the AFC's IN from a recursive least-squares
regression of the measured torque on the filtered motion, with the same state-variable filter
on both sides.

The regression. Per axis the rigid body gives (eqs 7-8, the centre-of-mass terms of the
controller's model, ml^2 = m_h l_cm^2)

    pitch:  T_p = J_p theta'' + D_p theta' + G cos(theta) + ml^2 psi'^2 sin(theta) cos(theta) - d_p
    yaw:    T_y = d/dt((J_y + ml^2 cos^2 theta) psi') + D_y psi' - d_y

with T the actuator torques, J_p the effective pitch inertia (J_p + m_h l_cm^2 of Table 3), J_y
the yaw's own inertia (its effective inertia is J_y + ml^2 cos^2 theta: the yaw equation written
in its momentum form, exact where the pitch moves) and G = m_h g l_cm the gravity torque.

The regression runs at its own period h_r = ``rls.period`` (20 ms: 10 times the low-pass's
cut-off below its Nyquist rate), a whole multiple of the loop's samples. Each of its samples
takes the mean of each input over the loop's samples since the last (this one included: a
moving sum, the only work between the regression's samples), so every signal below is the mean
B[x] over the window; the mean of the yaw's backward differences is its difference over the
window (exact), and the known terms take it with the window's mean cos(theta) and the sample's
pitch. Both sides pass through one linear filter F(s) = H(s)^2 W(s) at h_r: two first-order
high-passes H(s) = s / (s + w_h) (``rls.highpass``; backward Euler) and a second-order low-pass
W(s) = w_f^2 / (s^2 + 2 zeta w_f s + w_f^2) (``rls.bandwidth``, zeta = :data:`ZETA`; the
trapezoidal rule). The mean and F are linear and time-invariant, so they commute with the
derivatives, and

    pitch:  F[T_p - ml^2 psi'^2 s c] = J_p D^2 F[theta] + D_p D F[theta] + G F[cos theta]
    yaw:    F[T_y] - ml^2 D F[cos^2(theta) psi'] = J_y D^2 F[psi] + D_y D F[psi]

hold for the filtered signals up to the filtered disturbance, with D and D^2 the five-point
central differences of the filtered samples (:func:`stencils`: within (w h_r)^4 / 30 of the
derivatives at frequency w, 2e-5 at the cut-off), centred two regression samples back, where
the other signals enter. [J_p, D_p, G] and [J_y, D_y] are the regression's unknowns: gravity and
damping are in the regressor, not in an offset. ``rls.period = sim.dt`` runs it at every
sample; what the period costs in accuracy ``scripts/rls_inertia.py --set rls.period=...``
measures (the docs' estimator page has the figures). The
angles are the measured ones (``y``), never the loop estimator's rates or accelerations (the
estimate does not depend on ``est.*``). The torque is the AFC's T'
(``afc.torque``: on the rig the controller's model of the thrust through its lag model of the
rotors, ``afc.lag_model_*``, times K_nom) of the applied voltages, so it holds while the command
saturates; the feed-forward torque is not subtracted (gravity is a regressor).

Why these choices: the high-pass removes what the regression cannot model (a slowly varying
disturbance, the offset of the trim) and the low-pass the encoders' quantisation noise, which
in an acceleration regressor biases the estimate towards zero (errors in variables); the same
filter on both sides makes the estimate independent of the filter's phase. At rest on a pitch
stop (a measured pitch within one count of +/-``plant.theta_max`` with the net torque T_p - G
cos theta pressing into it) the stop's reaction balances the torques: the pitch equation holds
there with T_p, cos theta and the gyroscopic term multiplied by 0 (and theta' = theta'' = 0), so
those inputs are masked, and the filter runs through the contact without a transient.

The estimator is a Kalman filter of the constant unknowns (recursive least squares), the
residual white with standard deviation ``rls.noise`` (N m, in the filtered domain). The
disturbance the regression does not model enters its residual: a step of it (a pulse's edge)
shows as an innovation beyond ``rls.gate`` standard deviations, after which the update pauses for
``rls.hold`` seconds, the filter's memory of the step (a slowly varying one the high-pass
removes). With ``rls.forgetting`` < 1 the covariance is inflated by 1 / lambda at each update.

The AFC then uses IN = ``rls.scale`` x the estimated effective inertia at the measured pitch,
clamped to [``rls.in_min``, ``rls.in_max``] times the controller's model of the effective
inertia (the AFC's stable range with one sample of delay is 0 < IN / J < 2). The estimate starts
at the configured IN (:func:`~twinrotor.controllers.afc.inertia_estimates`; the yaw's own part at
the same fraction of the model's) with a standard deviation of ``rls.p0`` times it; the damping
and the gravity torque at the controller's model's values, with standard deviations of the model's
damping and a quarter of its gravity torque.

What it reports: the logged ``J_est_*`` (the effective inertias at the measured pitch) and
``J_std_*``, their standard deviations: the regression's covariance scaled by the mean
normalised innovation squared of its updates (the a-posteriori variance factor of least squares,
1 when the residual is as ``rls.noise`` says). The final values are the metrics
``pitch_inertia_estimate``, ``yaw_inertia_estimate`` and ``*_inertia_estimate_std`` (kg m^2;
NaN for other schemes), the yaw's carried to the final pitch. The standard deviation holds for
the model class: a white residual. A disturbance correlated with the motion biases the estimate
beyond it; that is what the gate and the high-pass are for, and ``scripts/rls_inertia.py`` measures
the estimate against the truth on the rig.

Assumptions: J is identifiable only while the motion excites it (the rise from the stop, a
reference step, the pulses' responses); without excitation the estimate stays where it is (no
forgetting by default).
"""

from __future__ import annotations

import functools
import math

import casadi as ca

from twinrotor.components import Param, Size, State, axis_signals
from twinrotor.controllers.afc import AFC_DERIVED
from twinrotor.controllers.base import Part, sample_multiple
from twinrotor.errors import TwinrotorInputError

__all__ = ["RLS_PARAMS", "ZETA", "RLSInertia", "rls_update", "stencils", "svf_step",
           "variance_factor"]

#: Damping ratio of the regression filter's low-pass.
ZETA = 0.85

RLS_PARAMS = (
    Param("rls.scale", 1.0, "-", "IN = scale x the estimated inertia", lo=0.0, hi=10.0,
          tunable=True),
    Param("rls.bandwidth", 2.0, "Hz", "cut-off of the regression filter's low-pass (the same "
          "filter on the torque and on the angles)", lo=0.01, hi=1e3),
    Param("rls.highpass", 0.5, "Hz", "corner of the regression filter's two high-passes (they "
          "remove slowly varying torques the regression does not model)", lo=1e-3, hi=1e3),
    Param("rls.noise", 0.02, "N m", "standard deviation of the filtered regression's residual",
          lo=1e-9, hi=1e3),
    Param("rls.gate", 3.0, "-", "an innovation beyond this many standard deviations is a step "
          "of the unmodelled torque: the update pauses for rls.hold", lo=0.5, hi=1e6),
    Param("rls.hold", 1.0, "s", "the update's pause after a step of the unmodelled torque",
          lo=0.0, hi=1e3),
    Param("rls.forgetting", 1.0, "-", "forgetting factor per update (1 = none)", lo=0.9,
          hi=1.0),
    Param("rls.p0", 1.0, "-", "initial standard deviation of the inertia, a fraction of the "
          "configured IN", lo=1e-6, hi=100.0),
    Param("rls.in_min", 0.2, "-", "least IN, a fraction of the model's effective inertia",
          lo=0.0, hi=100.0),
    Param("rls.in_max", 1.8, "-", "largest IN, a fraction of the model's effective inertia",
          lo=1e-3, hi=100.0),
    Param("rls.period", 0.02, "s", "sample period of the regression (a whole multiple of "
          "sim.dt): its filter and update run on the means of the samples since the last",
          lo=1e-5, hi=1.0),
)

#: The regression filter's state per filtered signal: the high-pass's previous input, the two
#: high-passes' outputs, the low-pass's filtered value and rate.
_SVF = ("in", "h1", "h2", "x1", "x2")
#: The filtered signals per axis: the angle, the (masked) torque, and the known terms.
_SIGNALS = {"theta": ("ang", "tq", "cs"), "psi": ("ang", "tq", "cw")}
#: The filtered signals a regressor differentiates (the five-point stencils over the last four
#: filtered values and this one); the others enter at the stencils' centre, two samples back.
_STENCIL = ("ang", "cw")
#: The signals summed at every sample for the regression's means (per axis; ``fr`` the pitch
#: stop's mask, 1 where the pitch moves freely); the known terms are formed from the means.
_SUMMED = {"theta": ("ang", "tq", "cs", "fr", "co"), "psi": ("ang", "tq")}
#: The unknowns per axis and their units.
_UNKNOWNS = {"theta": (("J", "kg m^2", "effective inertia J_p + m_h l_cm^2"),
                       ("D", "N m s/rad", "damping"), ("G", "N m", "gravity torque m_h g l_cm")),
             "psi": (("J", "kg m^2", "own inertia J_y (without m_h l_cm^2 cos^2 theta)"),
                     ("D", "N m s/rad", "damping"))}


def _cov_names(n):
    return tuple(f"p{r}{c}" for r in range(n) for c in range(r, n))


def reciprocal(x):
    """1 / x, written 2 / (2 x) (the same double: doubling is exact) so that CasADi keeps a
    product by it as a product (it rewrites x * (1 / y) as x / y): one division shared by the
    products instead of one division each."""
    return 2 / (2 * x)


@functools.lru_cache(maxsize=None)
def svf_step() -> ca.Function:
    """``svf_step(s, x, first, a_hp, w_f, zeta, h) -> (s_next, y)``: one sample of the regression
    filter F(s) = (s / (s + w_h))^2 w_f^2 / (s^2 + 2 zeta w_f s + w_f^2) (module docstring).

    s = [previous input, first and second high-pass outputs, low-pass value, low-pass rate];
    x the input; ``first`` = 1 at the first sample (the input then counts as constant before
    it: the filter starts at rest); a_hp = 1 / (1 + w_h h) (each high-pass by backward Euler,
    y_k = a_hp (y_{k-1} + x_k - x_{k-1})); the low-pass by the trapezoidal rule. Returns the next
    state and y = [F x, s F x, s^2 F x] (the filtered value, rate and acceleration).
    """
    s, x, first = ca.SX.sym("s", 5), ca.SX.sym("x"), ca.SX.sym("first")
    a, wf, zeta, h = (ca.SX.sym(n) for n in ("a_hp", "w_f", "zeta", "h"))
    x_prev = ca.if_else(first > 0.5, x, s[0])
    h1 = a * (s[1] + x - x_prev)
    h2 = a * (s[2] + h1 - s[1])
    # trapezoidal rule on x1' = x2, x2' = wf^2 (u - x1) - 2 zeta wf x2 with u = h2
    a21, a22, b2 = -wf * wf, -2 * zeta * wf, wf * wf
    r1 = s[3] + 0.5 * h * s[4]
    r2 = s[4] + 0.5 * h * (a21 * s[3] + a22 * s[4]) + 0.5 * h * b2 * (s[2] + h2)
    m12, m21, m22 = -0.5 * h, -0.5 * h * a21, 1 - 0.5 * h * a22
    inv_det = reciprocal(m22 - m12 * m21)  # one division (the same for every signal filtered)
    x1 = (m22 * r1 - m12 * r2) * inv_det
    x2 = (r2 - m21 * r1) * inv_det
    acc = a21 * x1 + a22 * x2 + b2 * h2
    return ca.Function("svf_step", [s, x, first, a, wf, zeta, h],
                       [ca.vertcat(x, h1, h2, x1, x2), ca.vertcat(x1, x2, acc)],
                       ["s", "x", "first", "a_hp", "w_f", "zeta", "h"], ["s_next", "y"])


def rls_update(theta, P, phi, y, noise_var, lam, gate, paused):
    """One Kalman step of the regression y = phi' theta + v, v white of variance ``noise_var``
    (module docstring), for n unknowns (SX, P symmetric n x n).

    Returns ``(theta_next, P_next, step, updated, nu)``: ``step`` = 1 where the innovation lies
    beyond ``gate`` standard deviations (a step of the unmodelled torque: no update), ``updated``
    = 1 where the estimate was updated, ``nu`` the normalised innovation (the innovation over its
    predicted standard deviation). ``paused`` > 0.5: no update, no step.
    """
    inv_lam = reciprocal(lam)
    Pphi = ca.mtimes(P, phi) * inv_lam
    s = ca.mtimes(phi.T, Pphi) + noise_var
    inv_s = reciprocal(s)  # the update's one division by data (products by its reciprocal)
    innov = y - ca.mtimes(phi.T, theta)
    nu = innov * ca.sqrt(inv_s)
    step = ca.logic_and(paused < 0.5, nu * nu > gate * gate)
    upd = ca.logic_and(paused < 0.5, ca.logic_not(step))
    g = Pphi * inv_s
    theta_next = ca.if_else(upd, theta + g * innov, theta)
    # the upper triangle (the covariance is symmetric), mirrored
    n = P.shape[0]
    P_new = ca.SX(n, n)
    for r in range(n):
        for c in range(r, n):
            P_new[r, c] = P_new[c, r] = P[r, c] * inv_lam - g[r] * Pphi[c]
    P_next = ca.if_else(upd, P_new, P)
    return theta_next, P_next, step, upd, nu


def _fmax(a, b):
    """C99's fmax on floats (as CasADi computes it): a NaN operand gives the other."""
    return a if (a > b or b != b) else b


def _fmin(a, b):
    """C99's fmin on floats: a NaN operand gives the other."""
    return a if (a < b or b != b) else b


def variance_factor(nis_sum, lag1_sum, count):
    """The factor on the regression's covariance that its residual implies: the mean normalised
    innovation squared (the a-posteriori variance factor of least squares) times (1 + rho) /
    (1 - rho), rho the lag-one correlation of consecutive normalised innovations clamped to
    [0, 0.999] (the effective-sample-size factor of an AR(1) residual: the filtered residual is
    far from white). 1 before any update. Works on numbers (in plain floats, the same operations:
    a run's final metrics, row by row) and SX alike."""
    if all(isinstance(v, (int, float)) for v in (nis_sum, lag1_sum, count)):
        nis_sum, lag1_sum, count = float(nis_sum), float(lag1_sum), float(count)
        n = _fmax(count, 1.0)
        rho = _fmin(_fmax(lag1_sum / _fmax(nis_sum, 1e-300), 0.0), 0.999)
        return nis_sum / n * (1 + rho) / (1 - rho) if count > 0.5 else 1.0
    n = ca.fmax(count, 1)
    rho = ca.fmin(ca.fmax(lag1_sum / ca.fmax(nis_sum, 1e-300), 0), 0.999)
    return ca.if_else(count > 0.5, nis_sum / n * (1 + rho) / (1 - rho), 1)


def stencils(g, H):
    """``(acc, rate)``: the five-point central differences of the samples ``g`` = [g_k, g_(k-1),
    ..., g_(k-4)], H apart, at their centre k - 2: (-g_k + 16 g_(k-1) - 30 g_(k-2) + 16 g_(k-3)
    - g_(k-4)) / (12 H^2) and (-g_k + 8 g_(k-1) - 8 g_(k-3) + g_(k-4)) / (12 H), exact for a
    quartic, for a sinusoid of frequency w within (w H)^4 / 90 and (w H)^4 / 30 relative."""
    acc = (-g[0] + 16 * g[1] - 30 * g[2] + 16 * g[3] - g[4]) * reciprocal(12 * H * H)
    rate = (-g[0] + 8 * g[1] - 8 * g[3] + g[4]) * reciprocal(12 * H)
    return acc, rate


class RLSInertia(Part):
    """IN from the filtered regression of the torque on the motion (module docstring). Its
    states are frozen for the linear analysis (held at the configured IN)."""

    params = RLS_PARAMS
    derived = AFC_DERIVED

    def __init__(self):
        st = []
        for a, ax in (("theta", "pitch"), ("psi", "yaw")):
            unk = _UNKNOWNS[a]
            st += [State(f"rls_{n}_{a}", u, f"estimated {d}, {ax}", frozen=True)
                   for n, u, d in unk]
            st += [State(f"rls_{p}_{a}", "-", f"covariance entry {p} of the estimate, {ax}",
                         frozen=True) for p in _cov_names(len(unk))]
            st += [State(f"rls_{sig}_{k}_{a}", "-", f"regression filter state {k} of {sig}, {ax}",
                         frozen=True) for sig in _SIGNALS[a] for k in _SVF]
            st += [State(f"rls_{sig}_sum_{a}", "-", f"sum of {sig} over the samples since the "
                         f"regression's last, {ax}", frozen=True) for sig in _SUMMED[a]]
            st += [State(f"rls_{sig}_g{i}_{a}", "-", f"filtered {sig} of {i} regression samples "
                         f"before, {ax}", frozen=True)
                   for sig in _SIGNALS[a] for i in range(1, 5 if sig in _STENCIL else 3)]
            st += [State(f"rls_hold_{a}", "s", f"remaining pause of the update, {ax}",
                         frozen=True),
                   State(f"rls_nis_{a}", "-", f"sum of the normalised innovations squared, {ax}",
                         frozen=True),
                   State(f"rls_lag1_{a}", "-", "sum of the products of consecutive normalised "
                         f"innovations, {ax}", frozen=True),
                   State(f"rls_nu_{a}", "-", f"normalised innovation of the last update, {ax}",
                         frozen=True),
                   State(f"rls_n_{a}", "-", f"number of updates, {ax}", frozen=True)]
        st += [State("rls_count", "-", "samples summed since the regression's last sample",
                     frozen=True),
               State("rls_prev_psi", "rad", "measured yaw at the regression's last sample",
                     frozen=True)]
        self.state = tuple(st)

    internals = (*axis_signals("J_est", "kg m^2", "estimated effective inertia"),
                 *axis_signals("J_std", "kg m^2", "standard deviation of the estimated effective "
                               "inertia (the regression's covariance, scaled by the residual)"))

    def generated_size(self, build):
        """The means' sums (about 25 operations a sample) and, at the regression's samples, its
        six filters, differences and two updates (about 450 operations; the whole step's
        allowance)."""
        return (Size(800),)

    def init(self, ctx):
        IN0 = ctx.param("afc.in")
        p0 = ctx.param("rls.p0")
        nom = ctx.nom
        # the yaw's own inertia at the configured IN's fraction of the model's effective inertia
        Jy0 = IN0[1] / nom.J[1] * nom.field("J_y")
        prior = {"theta": ((IN0[0], p0 * IN0[0]), (nom.field("D_p"), nom.field("D_p")),
                           (nom.mgl, 0.25 * nom.mgl)),
                 "psi": ((Jy0, p0 * Jy0), (nom.field("D_y"), nom.field("D_y")))}
        for a in ("theta", "psi"):
            for (n, _, _), (v, sd) in zip(_UNKNOWNS[a], prior[a]):
                ctx.set(f"rls_{n}_{a}", v)
            for j, (_, sd) in enumerate(prior[a]):
                ctx.set(f"rls_p{j}{j}_{a}", sd * sd)
        ctx.set("rls_prev_psi", ctx.y0[1])

    def _effective(self, ctx, J_y, theta):
        ml2 = ctx.nom.field("m_h") * ctx.nom.field("l_cm") ** 2
        return J_y + ml2 * ca.cos(theta) ** 2

    def value(self, ctx):
        J = ca.vertcat(ctx.state("rls_J_theta"),
                       self._effective(ctx, ctx.state("rls_J_psi"), ctx.y[0]))
        lo, hi = ctx.param("rls.in_min") * ctx.nom.J, ctx.param("rls.in_max") * ctx.nom.J
        return ca.fmin(ca.fmax(ctx.param("rls.scale") * J, lo), hi)

    def update(self, ctx, tau=None, alpha=None, torque=None, saturated=None):
        """The next estimate from the AFC's measured torque ``torque`` (N m, the whole T', the
        feed-forward's share included) and the measured angles."""
        if torque is None:
            raise TwinrotorInputError("RLSInertia.update needs the AFC's measured torque")
        nom, h = ctx.nom, ctx.dt_fast
        H = ctx.param("rls.period")  # the regression's sample period
        ml2 = nom.field("m_h") * nom.field("l_cm") ** 2
        f = svf_step()
        a_hp = reciprocal(1 + 2 * math.pi * ctx.param("rls.highpass") * H)
        wf = 2 * math.pi * ctx.param("rls.bandwidth")
        first = ctx.k + ctx.substep < 0.5
        # the regression's samples: every rls.period, at the first substep of the sample
        at = ctx.every(H) if ctx.n_substeps == 1 else ctx.every(H) * ctx.slow
        th, ps = ctx.y[0], ctx.y[1]
        # at rest on a pitch stop the stop's reaction balances the torques (module docstring)
        if ctx.build("stops.model") == "on":
            q = 2 * math.pi / ctx.param("sensor.counts_pitch")
            net = torque[0] - nom.mgl * ca.cos(th)
            free = 1 - ca.logic_and(ca.fabs(th) >= nom.field("theta_max") - q,
                                    ca.sign(th) * net >= 0)
        else:
            free = 1
        summed = {"theta": {"ang": th, "tq": free * torque[0], "cs": free * ca.cos(th),
                            "fr": free, "co": ca.cos(th)},
                  "psi": {"ang": ps, "tq": torque[1]}}
        count = ctx.state("rls_count")
        ctx.update("rls_count", ca.if_else(at, 0, count + 1))
        nv = ctx.param("rls.noise") ** 2
        lam, gate = ctx.param("rls.forgetting"), ctx.param("rls.gate")
        J_eff, J_std = [], []
        # the means of the samples since the regression's last sample, this one included
        n_win = count + 1
        inv_n = reciprocal(n_win)
        means = {}
        for a in ("theta", "psi"):
            for sig, x in summed[a].items():
                total = ctx.state(f"rls_{sig}_sum_{a}") + x
                means[a, sig] = total * inv_n
                ctx.update(f"rls_{sig}_sum_{a}", ca.if_else(at, 0, total))
        # the known terms from the means: the window's mean yaw rate is the measured yaw's
        # difference over it (the sum of its backward differences), at the window's mean pitch
        ps_prev = ctx.state("rls_prev_psi")
        ctx.update_at(at, "rls_prev_psi", ps)
        w_psi = (ps - ps_prev) * (inv_n * reciprocal(h))
        # the pitch's known gyroscopic term enters its torque before the filter (one filter of
        # the difference: the filter is linear)
        gy = means["theta", "fr"] * w_psi ** 2 * ca.sin(th) * ca.cos(th)
        inputs = {"theta": {"ang": means["theta", "ang"], "tq": means["theta", "tq"] - ml2 * gy,
                            "cs": means["theta", "cs"]},
                  "psi": {"ang": means["psi", "ang"], "tq": means["psi", "tq"],
                          "cw": means["theta", "co"] ** 2 * w_psi}}
        for a in ("theta", "psi"):
            st = lambda n: ctx.state(f"rls_{n}_{a}")  # noqa: E731
            g = {}
            for sig, mean in inputs[a].items():
                s = ca.vertcat(*[st(f"{sig}_{k}") for k in _SVF])
                s_next, y = f(s, mean, first, a_hp, wf, ZETA, H)
                for k, name in enumerate(_SVF):
                    ctx.update_at(at, f"rls_{sig}_{name}_{a}", s_next[k])
                hist = [y[0]] + [st(f"{sig}_g{i}") for i in range(1, 5 if sig in _STENCIL else 3)]
                for i in range(1, len(hist)):
                    ctx.update_at(at, f"rls_{sig}_g{i}_{a}", hist[i - 1])
                g[sig] = hist
            acc, rate = stencils(g["ang"], H)
            if a == "theta":
                phi = ca.vertcat(acc, rate, g["cs"][2])
                y = g["tq"][2]
            else:
                phi = ca.vertcat(acc, rate)
                y = g["tq"][2] - ml2 * stencils(g["cw"], H)[1]
            names = [n for n, _, _ in _UNKNOWNS[a]]
            n = len(names)
            theta = ca.vertcat(*[st(m) for m in names])
            P = ca.SX(n, n)
            for r in range(n):
                for c in range(r, n):
                    P[r, c] = P[c, r] = st(f"p{r}{c}")
            hold = st("hold")
            th_n, P_n, step, upd, nu = rls_update(theta, P, phi, y, nv, lam, gate,
                                                  hold > 0.5 * H)
            th_n = ca.if_else(at, th_n, theta)
            P_n = ca.if_else(at, P_n, P)
            upd = at * upd  # 0/1 (a product, which the hold's build folds to 0)
            for k, m in enumerate(names):
                ctx.update(f"rls_{m}_{a}", th_n[k])
            for r in range(n):
                for c in range(r, n):
                    ctx.update(f"rls_p{r}{c}_{a}", P_n[r, c])
            ctx.update_at(at, f"rls_hold_{a}", ca.if_else(step, ctx.param("rls.hold"),
                                                          ca.fmax(hold - H, 0)))
            nu = ca.if_else(upd, nu, 0)
            nis_sum, lag1 = st("nis") + nu * nu, st("lag1") + nu * st("nu")
            n_upd = st("n") + ca.if_else(upd, 1, 0)
            ctx.update(f"rls_nis_{a}", nis_sum)
            ctx.update(f"rls_lag1_{a}", lag1)
            ctx.update(f"rls_nu_{a}", ca.if_else(upd, nu, st("nu")))
            ctx.update(f"rls_n_{a}", n_upd)
            J_eff.append(th_n[0] if a == "theta" else self._effective(ctx, th_n[0], th))
            J_std.append(ca.sqrt(ca.fmax(P_n[0, 0], 0) * variance_factor(nis_sum, lag1, n_upd)))
        ctx.log("J_est", ca.vertcat(*J_eff))
        ctx.log("J_std", ca.vertcat(*J_std))

    def final_metrics(self, z, P):
        """``pitch_inertia_estimate``, ``yaw_inertia_estimate`` (kg m^2): the estimates at the
        end of the run, the yaw's at the final pitch (J_y + m_h l_cm^2 cos^2 theta), their
        standard deviations ``*_inertia_estimate_std`` and ``*_inertia_estimate_residual``, the
        mean normalised innovation squared of the updates (module docstring)."""
        ml2 = P["nom.m_h"] * P["nom.l_cm"] ** 2
        out = {"pitch_inertia_estimate": z["c.rls_J_theta"],
               "yaw_inertia_estimate": z["c.rls_J_psi"] + ml2 * math.cos(z["x.theta"]) ** 2}
        for ax, a in (("pitch", "theta"), ("yaw", "psi")):
            n, nis = z[f"c.rls_n_{a}"], z[f"c.rls_nis_{a}"]
            f = float(variance_factor(nis, z[f"c.rls_lag1_{a}"], n))
            out[f"{ax}_inertia_estimate_std"] = math.sqrt(max(z[f"c.rls_p00_{a}"], 0.0) * f)
            out[f"{ax}_inertia_estimate_residual"] = nis / n if n > 0 else math.nan
        return out

    def check(self, v):
        if not v["rls.in_min"] <= v["rls.in_max"]:
            raise TwinrotorInputError("rls.in_min must not exceed rls.in_max")

    def validate(self, config):
        sample_multiple(config, "rls.period")
