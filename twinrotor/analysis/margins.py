"""Stability margins of discrete (or continuous) loops: gain, phase and disk margins, peak
sensitivity, the two-axis disk margin and the closed-loop poles.

For a discrete loop the frequency is omega in (0, pi/dt] rad/s and L is evaluated at
z = exp(j omega dt); gain and phase margins are those of the Nyquist plot of L(exp(j omega dt))
against -1 (as :func:`control.stability_margins` finds them on the frequency response evaluated
from the state space), with the Nyquist criterion counting open-loop poles outside the unit circle
(by more than :data:`POLE_TOL`; a cluster of poles within :data:`CLUSTER_TOL` is judged by its
mean);
closed-loop stability means every pole strictly inside it.

Note on python-control: ``control.margin(L)`` / ``control.stability_margins(L)`` called on a
discrete loop *object* converts it to a transfer function first; with poles clustered near
z = 1 at dt = 1 ms that conversion loses every digit (for the PID-AFC loop it reports a phase
margin of -42 deg at 794 rad/s where the loop has 63.8 deg at 32.6 rad/s). :func:`margins`
works on the frequency response evaluated from the state space instead (passing magnitude,
phase and omega to :func:`control.stability_margins` is what to do when calling python-control
directly on an exported loop, :func:`twinrotor.analysis.loop_transfer`).
"""

from __future__ import annotations

import dataclasses
import math
import warnings

from twinrotor.analysis.lazy import ct
import numpy as np

__all__ = ["Margins", "POLE_TOL", "Response", "frequency_grid", "margins", "refine_peak",
           "disk_margin_mimo"]

#: A pole within this distance of the stability boundary (| |z| - 1 | for a discrete loop, |Re s|
#: in 1/s for a continuous one) is on it: marginal, neither stable nor unstable. At dt = 1 ms,
#: 1e-6 is a time constant of dt / 1e-6 = 1000 s, far beyond any run of the rig, and a hundred
#: times the round-off seen in the poles of the loops' double pole at z = 1 (1.3e-7: the pitch
#: double integrator at theta0 = 0 whose eigenvalues LAPACK splits differently on AVX2 and
#: AVX-512 kernels).
POLE_TOL = 1e-6
#: Poles closer than this (relative to their modulus) are one cluster, judged by its mean: a
#: multiple eigenvalue that round-off splits by about the square root of the perturbation.
CLUSTER_TOL = 1e-4


@dataclasses.dataclass(frozen=True)
class Margins:
    """Stability margins of one SISO loop L (discrete or continuous).

    A field is None when the margin is infinite or undefined; ``reasons[field]`` then says why.

    Attributes
    ----------
    gain_margin_db : float or None
        Upper gain margin (dB): the smallest loop-gain increase that makes the closed loop unstable.
    gain_margin_lower_db : float or None
        Lower gain margin (dB, negative): the gain *reduction* that destabilises, for a
        conditionally stable loop (always so when the open loop is unstable; possible when it is
        stable).
    phase_margin_deg : float or None
        Phase margin (deg) at the gain crossover closest to instability.
    gain_crossover_rad_s, phase_crossover_rad_s : float or None
        Frequencies (rad/s) where |L| = 1 and where arg L = -180 deg (of the upper gain margin).
    disk_margin : float or None
        Balanced disk margin alpha (skew 0, :func:`control.disk_margins`): the closed loop stays
        stable when L is multiplied by any f = (1 + delta/2) / (1 - delta/2) with complex
        |delta| < alpha (simultaneous gain and phase changes; Blight, Dailey, Gangsaas 1994).
    disk_gain_margin_db, disk_phase_margin_deg : float or None
        The gain (dB) and phase (deg) margins guaranteed by that disk.
    peak_sensitivity : float or None
        Ms = max |1 / (1 + L)| over the frequency grid.
    peak_sensitivity_rad_s : float or None
        Its frequency (rad/s).
    open_loop_unstable : int
        Open-loop poles outside the unit circle (right half-plane for continuous L).
    closed_loop_stable : bool
        Whether 1 / (1 + L) is stable; if not, no margin is defined.
    reasons : dict
        Why a field is None.
    """

    axis: str
    gain_margin_db: float | None
    gain_margin_lower_db: float | None
    phase_margin_deg: float | None
    gain_crossover_rad_s: float | None
    phase_crossover_rad_s: float | None
    disk_margin: float | None
    disk_gain_margin_db: float | None
    disk_phase_margin_deg: float | None
    peak_sensitivity: float | None
    peak_sensitivity_rad_s: float | None
    open_loop_unstable: int
    closed_loop_stable: bool
    reasons: dict

    def as_dict(self) -> dict:
        """The fields as a JSON-safe dict (None for infinite or undefined, never NaN)."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out["reasons"] = dict(self.reasons)
        return out


def frequency_grid(dt: float | None, n: int = 4000, w_min: float = 1e-3) -> np.ndarray:
    """Log-spaced frequencies (rad/s) from ``w_min`` to the Nyquist frequency pi/dt (or 1e4 rad/s)."""
    w_max = math.pi / dt if dt else 1e4
    # logspace's last point may round above pi/dt, where python-control warns
    return np.minimum(np.logspace(math.log10(w_min), math.log10(w_max), n), w_max)


def margins(L, axis: str = "", omega=None) -> Margins:
    """Gain, phase and disk margins, crossovers and peak sensitivity of the SISO loop ``L``.

    Parameters
    ----------
    L : control.StateSpace
        SISO loop transfer function, discrete (margins on 0 < omega <= pi/dt) or continuous.
    axis : str
        Label stored in the result.
    omega : array_like, optional
        Frequency grid (rad/s).

    Returns
    -------
    Margins

    The frequency response of ``L`` is evaluated from the state space (:class:`Response`) on
    ``omega`` (default :func:`frequency_grid`, 4000 log-spaced points up to the Nyquist
    frequency). Classical margins: every crossing of the grid (arg L = -180 deg where L is on the
    negative real axis, |L| = 1) is located by Brent's method on the exact L, as
    :func:`control.stability_margins` (``returnall``) locates them on an interpolation of the
    grid, with the same definitions of the gain margin 1/|L| and the phase margin;
    each gain-margin candidate g = 1/|L| at a phase crossover is confirmed as a stability
    boundary by the closed-loop poles of k L at k = g (1 -/+ delta): stable on one side and unstable
    on the other, each by more than :data:`POLE_TOL` from the boundary, at the first of
    delta = 1e-6, 1e-4, 1e-2 that classifies both sides. A crossing where the poles stay within
    ``POLE_TOL`` of the boundary (a phase hovering at -180 deg, which round-off splits into a
    crossing on some machines) is therefore no margin. The reported upper and lower gain margins
    are the edges of the interval of stable gains that contains k = 1, whatever the open loop's
    stability: a stable open loop can be conditionally stable and have a lower margin. The disk
    margin is :func:`control.disk_margins`' balanced one (skew 0), 1 / max |S - 1/2| with
    S = 1/(1 + L), and the peak sensitivity Ms = max |S|; each maximum is refined between the grid
    points around it (:func:`refine_peak`). If the nominal closed loop is
    unstable, every margin is None with the reason.
    """
    dt = L.dt if L.isdtime() else None
    omega = frequency_grid(dt) if omega is None else np.asarray(omega, float)
    n_unst = int(np.sum(_unstable(L.poles(), dt)))
    reasons = {}
    stable = _closed_stable(L, 1.0)
    keys = ("gain_margin_db", "gain_margin_lower_db", "phase_margin_deg", "gain_crossover_rad_s",
            "phase_crossover_rad_s", "disk_margin", "disk_gain_margin_db",
            "disk_phase_margin_deg", "peak_sensitivity", "peak_sensitivity_rad_s")
    if not stable:
        r = float(np.max(np.abs(ct.feedback(L, 1).poles())))
        why = (f"undefined: the closed loop is unstable (largest closed-loop pole |z| = {r:.6g}"
               if dt else f"undefined: the closed loop is unstable (largest pole real part {r:.6g}")
        why += (f", {n_unst} open-loop pole(s) outside the {'unit circle' if dt else 'left half-plane'}"
                "); a margin measures the distance to instability of a stable loop")
        return Margins(axis, *([None] * len(keys)), n_unst, False, {k: why for k in keys})
    # The margins are found on the frequency response evaluated from the state space (solves at
    # z = exp(j w dt)): converting a discrete loop with poles clustered near z = 1 to a transfer
    # function, as stability_margins does for an LTI argument, loses every digit at dt = 1 ms.
    resp = Response(L)
    H = resp(omega)[:, 0, 0]
    gm, pm, wpc, wgc = _crossings(resp, H, omega)
    if dt:
        # a real loop's phase at the Nyquist frequency (z = -1) is 0 or -180 deg exactly: a
        # crossing that ends the grid, which the search between grid points does not see
        with warnings.catch_warnings():  # z = -1 is the Nyquist frequency itself, not above it
            warnings.simplefilter("ignore")
            L_nyq = complex(resp.at_z(-1.0)[0, 0])
        w_nyq = math.pi / dt
        if (L_nyq.real < 0 and abs(L_nyq.imag) <= 1e-9 * abs(L_nyq)
                and not np.any(np.isclose(wpc, w_nyq, rtol=1e-6))):
            gm, wpc = np.append(gm, 1.0 / abs(L_nyq)), np.append(wpc, w_nyq)
    # upper and lower gain margins: edges of the interval of stable gains around k = 1
    up, lo = [], []
    for g, w in zip(gm, wpc):
        if not (np.isfinite(g) and g > 0) or abs(g - 1.0) < 1e-9:
            continue
        below, above = _crossing(L, g, gm[np.isfinite(gm)])
        if g > 1 and below is True and above is False:
            up.append((g, w))
        elif g < 1 and above is True and below is False:
            lo.append((g, w))
    if up:
        g, w = min(up)
        gm_db, w_pc = 20 * math.log10(g), float(w)
    else:
        gm_db = w_pc = None
        reasons["gain_margin_db"] = reasons["phase_crossover_rad_s"] = (
            "infinite: no phase crossover (arg L = -180 deg) where a gain increase destabilises; "
            "the closed loop stays stable for every larger loop gain")
    if lo:
        g, _ = max(lo)
        gm_lo_db = 20 * math.log10(g)
    else:
        gm_lo_db = None
        reasons["gain_margin_lower_db"] = (
            "none: no phase crossover where a gain reduction destabilises; the closed loop stays "
            "stable for every smaller loop gain" if n_unst == 0 else
            f"none found: {n_unst} open-loop pole(s) outside the "
            f"{'unit circle' if dt else 'left half-plane'} but no phase crossover on the grid where "
            "a gain reduction destabilises")
    ok = np.isfinite(pm) & np.isfinite(wgc)
    if np.any(ok):
        k = int(np.argmin(np.abs(pm[ok])))
        pm_deg, w_gc = float(pm[ok][k]), float(wgc[ok][k])
    else:
        pm_deg = w_gc = None
        reasons["phase_margin_deg"] = reasons["gain_crossover_rad_s"] = (
            "infinite: |L| never crosses 1 on the frequency axis")
    # balanced disk margin (skew 0): 1 / max |S - 1/2| (control.disk_margins' definition),
    # and Ms = max |S|; each maximum refined between the grid points around it
    S = 1.0 / (1.0 + H)
    one = lambda w: 1.0 / (1.0 + resp.at(w)[0, 0])  # noqa: E731
    d_max, _ = refine_peak(lambda w: abs(one(w) - 0.5), omega, np.abs(S - 0.5))
    dm = 1.0 / d_max
    dgm, dpm = _disk_gain_phase(dm, 0.0)
    dm, dgm, dpm = (_finite_or_none(v) for v in (dm, dgm, dpm))
    for key, v in (("disk_gain_margin_db", dgm), ("disk_phase_margin_deg", dpm)):
        if v is None:
            reasons[key] = "infinite: the disk contains every gain (phase) change"
    ms, w_ms = refine_peak(lambda w: abs(one(w)), omega, np.abs(S))
    return Margins(axis, gm_db, gm_lo_db, pm_deg, w_gc, w_pc, dm, dgm, dpm, float(ms),
                   float(w_ms), n_unst, True, reasons)


def disk_margin_mimo(L, omega=None, skew: float = 0.0) -> dict:
    """The two-axis (multi-loop) disk margin of the 2x2 loop ``L``: simultaneous, independent disk
    perturbations of both plant inputs.

    alpha = 1 / max_omega mu(S + (skew - 1)/2 I) with S = (I + L)^-1 and mu the structured
    singular value for two complex scalar blocks. :func:`control.disk_margins` needs slycot's
    ``ab13md`` for MIMO loops; it is used when available. Otherwise mu is computed here as the
    D-scaled upper bound min_d sigma_max(D M D^-1), D = diag(d, 1), which for two complex scalar
    blocks equals mu (Doyle 1982); the returned ``mu_lower`` at the worst frequency, the maximum
    over phi of the spectral radius of diag(1, exp(j phi)) M, is a lower bound that confirms it.

    Returns
    -------
    dict
        ``disk_margin``, ``disk_gain_margin_db``, ``disk_phase_margin_deg``, ``frequency_rad_s``
        (worst frequency), ``method``, ``mu_upper``, ``mu_lower``.
    """
    dt = L.dt if L.isdtime() else None
    omega = frequency_grid(dt) if omega is None else np.asarray(omega, float)
    H = Response(L)(omega)  # (N, 2, 2)
    M = np.linalg.inv(np.eye(2) + H) + 0.5 * (skew - 1.0) * np.eye(2)
    try:
        from slycot import ab13md  # noqa: F401
        dm, dgm, dpm = ct.disk_margins(L, omega, skew=skew)
        method = "control.disk_margins (slycot ab13md)"
        dm_all = ct.disk_margins(L, omega, skew=skew, returnall=True)[0]
        iw = int(np.argmin(dm_all))
        mu_up = 1.0 / float(dm)
    except ImportError:
        mu_all = _mu_upper_grid(M)
        iw = int(np.argmax(mu_all))
        mu_up = _mu_upper(M[iw])
        dm = 1.0 / mu_up
        dgm, dpm = _disk_gain_phase(dm, skew)
        method = "D-scaled upper bound of mu (exact for two complex scalar blocks)"
    return {"disk_margin": float(dm), "disk_gain_margin_db": _finite_or_none(dgm),
            "disk_phase_margin_deg": _finite_or_none(dpm), "frequency_rad_s": float(omega[iw]),
            "method": method, "mu_upper": float(mu_up), "mu_lower": _mu_lower(M[iw])}


class Response:
    """The frequency response of a state-space system, evaluated from its matrices.

    ``Response(sys)(omega)`` is H(exp(j omega dt)) (discrete) or H(j omega) (continuous) at every
    frequency, shape (N, outputs, inputs): the system is brought to upper Hessenberg form once
    (an orthogonal similarity, :func:`scipy.linalg.hessenberg`) and (z I - H) x = Q^T B is solved
    at all frequencies at once by Gaussian elimination with partial pivoting, vectorised across
    them (the Hessenberg method of Laub 1981: O(n^2) per frequency instead of O(n^3)).
    :meth:`at` evaluates one frequency with a dense solve (for root finding and peaks).
    """

    def __init__(self, sys):
        from scipy.linalg import hessenberg

        self.dt = sys.dt if sys.isdtime() else None
        A, B = np.asarray(sys.A, float), np.asarray(sys.B, float)
        self.C, self.D = np.asarray(sys.C, float), np.asarray(sys.D, float)
        self.A, self.B = A, B
        if A.shape[0]:
            self.Hm, Q = hessenberg(A, calc_q=True)
            self.QB, self.CQ = Q.T @ B, self.C @ Q
        else:
            self.Hm, self.QB, self.CQ = A, B, self.C

    def point(self, w):
        """z = exp(j w dt), or s = j w."""
        w = np.asarray(w, float)
        return np.exp(1j * w * self.dt) if self.dt else 1j * w

    def __call__(self, omega) -> np.ndarray:
        z = self.point(np.atleast_1d(np.asarray(omega, float)))
        n, m = self.QB.shape
        if n == 0:
            return np.broadcast_to(self.D, (z.size, *self.D.shape)).astype(complex)
        out = np.empty((z.size, *self.D.shape), complex)
        for lo in range(0, z.size, 2048):  # bounded memory: N x n x (n + m) at a time
            zz = z[lo:lo + 2048]
            W = np.empty((zz.size, n, n + m), complex)
            W[:, :, :n] = -self.Hm
            W[:, np.arange(n), np.arange(n)] += zz[:, None]
            W[:, :, n:] = self.QB
            for k in range(n - 1):  # eliminate the subdiagonal, pivoting between rows k, k+1
                swap = np.abs(W[:, k + 1, k]) > np.abs(W[:, k, k])
                if swap.any():
                    top = W[swap, k, k:].copy()
                    W[swap, k, k:] = W[swap, k + 1, k:]
                    W[swap, k + 1, k:] = top
                f = W[:, k + 1, k] / W[:, k, k]
                W[:, k + 1, k:] -= f[:, None] * W[:, k, k:]
            X = np.empty((zz.size, n, m), complex)
            for k in range(n - 1, -1, -1):
                acc = W[:, k, n:] - np.einsum("ij,ijk->ik", W[:, k, k + 1:n], X[:, k + 1:, :])
                X[:, k, :] = acc / W[:, k, k][:, None]
            out[lo:lo + zz.size] = np.einsum("ij,njk->nik", self.CQ, X) + self.D
        return out

    def at(self, w) -> np.ndarray:
        """H at one frequency ``w`` (rad/s), (outputs, inputs)."""
        return self.at_z(complex(self.point(float(w))))

    def at_z(self, z) -> np.ndarray:
        """H at one point ``z`` of the complex plane (z, or s for a continuous system)."""
        n = self.A.shape[0]
        if n == 0:
            return self.D.astype(complex)
        return self.C @ np.linalg.solve(z * np.eye(n) - self.A, self.B) + self.D


def refine_peak(f, omega, values, candidates: int = 3):
    """The largest value of the positive function ``f(w)`` and where: its grid ``values`` (on
    ``omega``) locate the ``candidates`` largest local maxima, each then refined between its
    neighbouring grid points (bounded Brent search on log w, 1e-12 in log w), so the value does
    not depend on the grid's spacing for a peak the grid sees. Returns ``(value, w)`` with w the
    grid frequency of the peak found: a maximum's location is ill-conditioned (round-off of
    relative size e in f moves it by about sqrt(e)), its value is not."""
    from scipy.optimize import minimize_scalar

    v = np.asarray(values, float)
    n = v.size
    if n < 3:
        i = int(np.argmax(v))
        return float(v[i]), float(omega[i])
    inner = np.nonzero((v[1:-1] >= v[:-2]) & (v[1:-1] >= v[2:]))[0] + 1
    ends = [i for i, j in ((0, 1), (n - 1, n - 2)) if v[i] >= v[j]]
    idx = sorted(set(inner.tolist()) | set(ends), key=lambda i: -v[i])[:candidates]
    best_v, best_w = float(v[idx[0]]), float(omega[idx[0]])
    lw = np.log(omega)
    for i in idx:
        a, b = lw[max(i - 1, 0)], lw[min(i + 1, n - 1)]
        if not b > a:
            continue
        r = minimize_scalar(lambda x: -f(math.exp(x)), bounds=(a, b), method="bounded",
                            options={"xatol": 1e-12})
        if -r.fun > best_v:
            best_v, best_w = float(-r.fun), float(omega[i])
    return best_v, best_w


def _crossings(resp, H, omega):
    """Every phase crossover (arg L = -180 deg) and gain crossover (|L| = 1) of the SISO response
    ``H`` on ``omega``, each located between grid points by Brent's method on the exact L (as
    :func:`control.stability_margins` finds them on an interpolation of the grid): ``(gain
    margins, phase margins (deg), phase crossovers, gain crossovers)``."""
    from scipy.optimize import brentq

    one = lambda w: complex(resp.at(w)[0, 0])  # noqa: E731
    arg = lambda w: float(np.angle(-one(w)))  # noqa: E731
    mod = lambda w: abs(one(w)) - 1.0  # noqa: E731
    def roots(f, idx):
        out = []
        for i in idx:  # the exact L decides: a change of sign the grid's rounding made is none
            a, b = omega[i], omega[i + 1]
            fa, fb = f(a), f(b)
            if fa == 0.0:
                out.append(a)
            elif fa * fb < 0.0:
                out.append(brentq(f, a, b, xtol=1e-14))
        return np.array(out)

    a = np.angle(-H)
    idx = np.nonzero(np.diff(np.sign(a)))[0]
    idx = idx[H[idx].real <= 0]  # a sign change of arg(-L) where L is on the negative real axis
    w180 = roots(arg, idx)
    wc = roots(mod, np.nonzero(np.diff(np.sign(np.abs(H) - 1.0)))[0])
    with np.errstate(all="ignore"):  # |L| = 0 is fine: an infinite margin
        gm = np.array([1.0 / abs(one(w)) for w in w180])
    pm = np.array([np.remainder(np.angle(one(w), deg=True), 360.0) - 180.0 for w in wc])
    return gm, pm, w180, wc


# ------------------------------------------------------------------------------------------------
def _unstable(poles, dt):
    """Which poles are unstable by more than POLE_TOL, each cluster judged by its mean."""
    return _cluster_edges(poles, dt) > POLE_TOL


def _cluster_edges(poles, dt):
    """Each pole's distance outside the stability boundary (|z| - 1, or Re s), taken as that of
    the mean of its cluster: poles within CLUSTER_TOL of each other (a chain) are one multiple
    eigenvalue split by round-off, and a cluster's mean is far better conditioned than its
    members (the pitch double integrator at z = 1 splits into 1 +/- 2e-5 on some BLAS kernels)."""
    p = np.asarray(poles, complex).ravel()
    label = np.arange(p.size)
    for i in range(p.size):  # union of chains: tiny n (the loop's states)
        for j in range(i + 1, p.size):
            if abs(p[i] - p[j]) < CLUSTER_TOL * max(1.0, abs(p[i])):
                label[label == label[j]] = label[i]
    edge = np.empty(p.size)
    for lab in np.unique(label):
        m = p[label == lab].mean()
        edge[label == lab] = abs(m) - 1.0 if dt else m.real
    return edge


def _crossing(L, g, others):
    """Stability (True, False, or None for marginal) of the closed loops of g (1 -/+ delta) L, at
    the first delta of 1e-6, 1e-4, 1e-2, 1e-1 that classifies both sides (see :data:`POLE_TOL`)
    and keeps both gains closer to g than to any other candidate in ``others``."""
    room = min((abs(math.log(o / g)) / 2 for o in others if o > 0 and o != g), default=math.inf)
    below = above = None
    for delta in (1e-6, 1e-4, 1e-2, 1e-1):
        if delta >= room:
            break
        below, above = (_classify(L, g * f) for f in (1 - delta, 1 + delta))
        if below is not None and above is not None:
            break
    return below, above


def _classify(L, k):
    """True if every closed-loop pole of k L is inside the stability boundary by more than
    :data:`POLE_TOL`, False if one is outside by more than it, None (marginal) otherwise."""
    edge = np.max(_cluster_edges(ct.feedback(k * L, 1).poles(), L.isdtime()))
    return True if edge < -POLE_TOL else False if edge > POLE_TOL else None


def _closed_stable(L, k):
    p = ct.feedback(k * L, 1).poles()
    dt = L.dt if L.isdtime() else None
    return bool(np.all(np.abs(p) < 1.0)) if dt else bool(np.all(p.real < 0.0))


def _mu_upper_grid(M):
    """D-scaled bound sigma_max(D M D^-1) minimised over a grid of d, for every frequency."""
    d = np.logspace(-6, 6, 241)
    a, b, c, e = M[:, 0, 0], M[:, 0, 1], M[:, 1, 0], M[:, 1, 1]
    Ms = np.empty((M.shape[0], d.size, 2, 2), complex)
    Ms[..., 0, 0] = a[:, None]
    Ms[..., 0, 1] = b[:, None] * d[None, :]
    Ms[..., 1, 0] = c[:, None] / d[None, :]
    Ms[..., 1, 1] = e[:, None]
    return np.linalg.svd(Ms, compute_uv=False)[..., 0].min(axis=1)


def _mu_upper(M):
    from scipy.optimize import minimize_scalar

    def f(logd):
        D = np.diag([math.exp(logd), 1.0])
        return np.linalg.svd(D @ M @ np.linalg.inv(D), compute_uv=False)[0]

    grid = np.linspace(-14, 14, 281)
    vals = [f(g) for g in grid]
    g0 = grid[int(np.argmin(vals))]
    res = minimize_scalar(f, bounds=(g0 - 0.2, g0 + 0.2), method="bounded",
                          options={"xatol": 1e-10})
    return float(min(res.fun, min(vals)))


def _mu_lower(M):
    from scipy.optimize import minimize_scalar

    def neg(phi):
        U = np.diag([1.0, np.exp(1j * phi)])
        return -np.max(np.abs(np.linalg.eigvals(U @ M)))

    grid = np.linspace(-math.pi, math.pi, 721)
    vals = [neg(g) for g in grid]
    g0 = grid[int(np.argmin(vals))]
    res = minimize_scalar(neg, bounds=(g0 - 0.01, g0 + 0.01), method="bounded",
                          options={"xatol": 1e-12})
    return float(-min(res.fun, min(vals)))


def _disk_gain_phase(dm, skew):
    # as control.disk_margins: the real-axis intercepts of the disk
    g_min = (1 - 0.5 * dm * (1 - skew)) / (1 + 0.5 * dm * (1 + skew))
    den = 1 - 0.5 * dm * (1 + skew)
    if den <= 0:
        return math.inf, 90.0
    g_max = (1 + 0.5 * dm * (1 - skew)) / den
    dgm = 20 * math.log10(min(1 / g_min, g_max)) if g_min > 0 else math.inf
    c = (1 + g_min * g_max) / (g_min + g_max)
    dpm = math.degrees(math.acos(c)) if abs(c) < 1 else math.inf
    return dgm, dpm


def _finite_or_none(v):
    v = float(np.asarray(v).ravel()[0]) if np.ndim(v) else float(v)
    return v if math.isfinite(v) else None
