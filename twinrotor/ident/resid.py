"""Residual analysis of an identified model, as MATLAB's ``resid``; the long-run covariance of a
series for robust error bars; the detection of feedback in a log.

Residual tests (:func:`residual_tests`)
    The residuals e = y - y_hat of each output (the model run on the log's voltages), pooled over
    the contiguous segments they come in, demeaned. Their **autocorrelation** rho_ee(tau), tau =
    0..M, is tested at lags 1..M: under the hypothesis that the residuals are white, rho_ee(tau)
    has the standard deviation 1 / sqrt(N). Their **cross-correlation** rho_ex(tau) with each
    input x at the same lags (x leading the residual by tau samples) is tested under the
    hypothesis that the residuals do not depend on the input's past: the standard deviation of
    rho_ex(tau) is then sqrt(sum_k w_k rho_ee(k) rho_xx(k) / N) (Bartlett's formula, which
    allows for correlated residuals; w_k a Bartlett taper over the residuals' correlation
    time). Each test draws the pointwise 99 % band (2.576 standard deviations) and fails when a
    lag it tests lies outside the Bonferroni band of the lags it tests (family-wise 1 %: one
    false alarm in a hundred logs of a correct model per test). A failing autocorrelation says
    the residuals are correlated in time (a model error, or correlated noise such as encoder
    quantisation of a slow motion): error bars that assume white residuals are optimistic. A
    failing cross-correlation says the model misses how the input moves the output (a delay, a
    lag, friction, a gain).

    In closed loop the voltages are computed from the measured angles, so the measurement noise
    in the residual feeds into the voltages of the following samples: rho_eu is then not zero
    even for a correct model. The cross-correlation of closed-loop data is therefore taken with
    the loop's external inputs, its references r (which the noise does not reach), where the log
    has them; without references, with the voltages at lags 1..M and a caveat.

Long-run covariance (:func:`long_run_covariance`)
    The covariance of the sum of a series psi_t (N x p) whose terms are correlated in time: N /
    b times the mean of S S^T over every window S of b consecutive terms (overlapping batch
    means: the Bartlett-kernel estimate of the series' spectral density at frequency zero),
    with the bandwidth b of Andrews (1991) for the Bartlett kernel from AR(1) fits of each
    component, at most a fifth of the shortest segment.

Feedback (:func:`feedback_test`)
    Do the voltages depend on the measured angles? An F test (Granger) of the regression of each
    voltage on its own and the other voltage's last :data:`FEEDBACK_LAGS` samples against the
    same with the angles of this and the last :data:`FEEDBACK_LAGS` samples added: in open loop
    (voltages set in advance) the angles add nothing; a controller reading them makes them
    significant.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

__all__ = ["ResidualTest", "residual_tests", "long_run_covariance", "feedback_test", "Feedback",
           "DEFAULT_LAG_TIME", "MIN_LAGS", "LEVEL", "FEEDBACK_LAGS"]

#: The lags tested by default span this time (s): M = max(MIN_LAGS, round(0.1 s / dt)).
DEFAULT_LAG_TIME = 0.1
#: At least this many lags (MATLAB's default).
MIN_LAGS = 25
#: The level of each test (family-wise over its lags) and of the pointwise bands' complement.
LEVEL = 0.01
#: Lags of the feedback test's regressions.
FEEDBACK_LAGS = 10
_Z99 = 2.5758293035489004  # the two-sided 99 % quantile of the standard normal


@dataclasses.dataclass(frozen=True)
class ResidualTest:
    """One residual test (module docstring).

    Attributes
    ----------
    test : str
        ``"autocorrelation"`` or ``"cross-correlation"``.
    output : str
        ``"theta"`` or ``"psi"``: the residuals tested.
    input : str or None
        The signal the residuals are correlated with (``u_theta``, ``u_psi``, ``r_theta``,
        ``r_psi``); None for the autocorrelation.
    lags : ndarray of int
        0..M (samples; the input leading the residual).
    dt : float
        The sample period (s).
    values : ndarray
        The correlation coefficients at the lags.
    band : ndarray
        The pointwise 99 % half-width at each lag.
    limit : ndarray
        The half-width the test decides with (family-wise 1 % over the lags tested).
    tested : ndarray of bool
        The lags the test decides on.
    samples : int
        N, the residuals pooled.
    """

    test: str
    output: str
    input: str | None
    lags: np.ndarray
    dt: float
    values: np.ndarray
    band: np.ndarray
    limit: np.ndarray
    tested: np.ndarray
    samples: int

    @property
    def outside(self) -> np.ndarray:
        """The tested lags whose correlation lies outside the test's limit."""
        return self.lags[self.tested & (np.abs(self.values) > self.limit)]

    @property
    def passed(self) -> bool:
        """No tested lag outside the limit."""
        return self.outside.size == 0

    @property
    def name(self) -> str:
        """``"autocorrelation of theta"``, ``"cross-correlation of psi with u_theta"``."""
        return (f"autocorrelation of {self.output}" if self.input is None else
                f"cross-correlation of {self.output} with {self.input}")

    def line(self) -> str:
        """The warning of a failed test (one line): the test, the output, the input, the lags."""
        out = self.outside
        i = int(np.argmax(np.where(self.tested, np.abs(self.values) / self.limit, 0)))
        what = (f"residual test: the {self.output} residuals are correlated in time"
                if self.input is None else
                f"residual test: the {self.output} residuals depend on the past of {self.input}")
        tail = ("the standard errors that assume white residuals (Gauss-Newton) are optimistic; "
                "a model error, or correlated noise (encoder quantisation of a slow motion)"
                if self.input is None else
                "the model misses how the input moves this output (a delay, a lag, friction, a "
                "gain)")
        return (f"{what} ({self.name} outside its 99 % band at lags {_ranges(out)} of "
                f"{self.lags[self.tested][0]}-{self.lags[-1]} samples of {self.dt * 1e3:.3g} ms; "
                f"largest {self.values[i]:+.3f} at lag {self.lags[i]}, limit {self.limit[i]:.3f}): "
                f"{tail}")

    def to_dict(self) -> dict:
        """A JSON-ready record (lags in samples and s)."""
        return {"test": self.test, "output": self.output, "input": self.input,
                "passed": self.passed, "samples": self.samples, "dt_s": self.dt,
                "lags": self.lags.tolist(), "values": [float(v) for v in self.values],
                "band_99": [float(v) for v in self.band],
                "limit": [float(v) for v in self.limit],
                "tested": [bool(v) for v in self.tested],
                "outside_lags": self.outside.tolist()}


def residual_tests(residuals, signals, names, dt: float, lags=None, skip_zero: bool = False,
                   outputs=("theta", "psi")) -> tuple:
    """The residual tests (module docstring) of residuals pooled over segments.

    Parameters
    ----------
    residuals : sequence of ndarray (n_s, 2)
        The residuals of each contiguous segment (theta, psi; rad).
    signals : sequence of ndarray (n_s, k)
        The signals to cross-correlate with, at the same samples.
    names : sequence of str
        The k signals' names.
    dt : float
        The sample period (s).
    lags : int, optional
        M (default: :data:`DEFAULT_LAG_TIME` of samples, at least :data:`MIN_LAGS`).
    skip_zero : bool
        Leave lag 0 of the cross-correlations untested (closed-loop voltages).

    Returns
    -------
    tuple of ResidualTest
        The autocorrelation of each output, then each output's cross-correlation with each
        signal.
    """
    from scipy.special import ndtri  # the normal quantile (scipy.stats is slow to import)

    E = [np.asarray(e, float) for e in residuals]
    X = [np.asarray(x, float) for x in signals]
    n_min = min(e.shape[0] for e in E)
    M = int(lags) if lags is not None else max(MIN_LAGS, int(round(DEFAULT_LAG_TIME / dt)))
    M = max(1, min(M, n_min - 1))
    N = sum(e.shape[0] for e in E)
    E = _demean(E)
    X = _demean(X)
    lag = np.arange(M + 1)
    z_auto = float(ndtri(1 - LEVEL / (2 * M)))
    out = []
    rho_e = []
    for o in range(E[0].shape[1]):
        e = [a[:, o] for a in E]
        r = _corr(e, e, n_min - 1)
        rho = r / r[0] if r[0] > 0 else np.zeros_like(r)
        rho_e.append(rho)
        tested = lag >= 1
        band = np.full(M + 1, _Z99 / math.sqrt(N))
        out.append(ResidualTest("autocorrelation", outputs[o], None, lag, dt, rho[:M + 1], band,
                                np.full(M + 1, z_auto / math.sqrt(N)), tested, N))
    first = 1 if skip_zero else 0
    z_cross = float(ndtri(1 - LEVEL / (2 * (M + 1 - first))))
    for o in range(E[0].shape[1]):
        e = [a[:, o] for a in E]
        K = _correlation_window(rho_e[o], n_min)
        w = 1.0 - np.arange(K + 1) / (K + 1.0)
        for i, name in enumerate(names):
            x = [a[:, i] for a in X]
            rxx = _corr(x, x, K)
            ree0, rxx0 = _corr(e, e, 0)[0], rxx[0]
            if not (ree0 > 0 and rxx0 > 0):
                vals = np.zeros(M + 1)
                sd = np.full(M + 1, 1 / math.sqrt(N))
            else:
                vals = _corr(e, x, M) / math.sqrt(ree0 * rxx0)
                rho_x = rxx / rxx0
                s = float(w[0] * rho_e[o][0] * rho_x[0]
                          + 2 * np.sum(w[1:] * rho_e[o][1:K + 1] * rho_x[1:K + 1]))
                sd = np.full(M + 1, math.sqrt(max(s, 1.0) / N))
            tested = lag >= first
            out.append(ResidualTest("cross-correlation", outputs[o], name, lag, dt, vals,
                                    _Z99 * sd, z_cross * sd, tested, N))
    return tuple(out)


def long_run_covariance(series, max_fraction: float = 0.2) -> tuple:
    """``(covariance, bandwidth, capped)`` of the sum of a series over segments (module
    docstring): ``series`` a sequence of (n_s, p) arrays, ``bandwidth`` the window b (samples),
    ``capped`` true when b was held at ``max_fraction`` of the shortest segment."""
    S = [np.asarray(s, float) for s in series]
    p = S[0].shape[1]
    n_min = min(s.shape[0] for s in S)
    b = _andrews_bandwidth(S)
    cap = max(1, int(max_fraction * n_min))
    capped = b > cap
    b = int(min(max(1, round(b)), cap))
    cov = np.zeros((p, p))
    for s in S:
        s = s - s.mean(axis=0)
        c = np.vstack([np.zeros((1, p)), np.cumsum(s, axis=0)])
        W = c[b:] - c[:-b]  # every window of b consecutive terms
        cov += s.shape[0] / b * (W.T @ W) / W.shape[0]
    return cov, b, bool(capped)


@dataclasses.dataclass(frozen=True)
class Feedback:
    """The feedback test of a log (module docstring).

    Attributes
    ----------
    detected : bool
        The angles explain the voltages beyond their own past (p below 0.001 for an input).
    f : tuple of float
        The F statistic per input (u_theta, u_psi).
    p : tuple of float
        Its p-value per input.
    references : bool
        The log has references (a closed loop by construction).
    """

    detected: bool
    f: tuple
    p: tuple
    references: bool

    @property
    def closed_loop(self) -> bool:
        """Closed-loop data: references logged or feedback detected."""
        return self.references or self.detected

    def text(self) -> str:
        """One sentence: what the data are and why it matters for output-error estimation."""
        if not self.closed_loop:
            return ("open-loop data (no references in the logs, and the measured angles do not "
                    f"explain the voltages: F = {_fmt(self.f)}, p = {_fmt(self.p, '.2g')})")
        why = (("references logged" if self.references else "")
               + ("; " if self.references and self.detected else "")
               + (f"the measured angles explain the voltages, F = {_fmt(self.f)}"
                  if self.detected else ""))
        return (f"closed-loop data ({why}): the voltages depend on the measured angles, so an "
                "output-error estimate is consistent only when the model class is right (the "
                "residual is then the measurement noise); a model error makes the voltages "
                "correlate with it and biases the estimates -- the residual tests are the check")


def feedback_test(u, y, has_references: bool = False, lags: int = FEEDBACK_LAGS) -> Feedback:
    """The feedback test (module docstring) of voltages ``u`` (N x 2) and angles ``y`` (N x 2)."""
    from scipy.special import fdtrc  # the F distribution's survival function

    u, y = np.asarray(u, float), np.asarray(y, float)
    n = u.shape[0]
    p = int(lags)
    if n <= 4 * (4 * p + 4):
        return Feedback(False, (math.nan, math.nan), (math.nan, math.nan), has_references)
    rows = np.arange(p, n)
    U = np.column_stack([u[rows - j, i] for j in range(1, p + 1) for i in range(2)])
    Y = np.column_stack([y[rows - j, i] for j in range(0, p + 1) for i in range(2)])
    A = np.hstack([np.ones((rows.size, 1)), U, Y])  # the restricted regressors come first
    A /= np.maximum(np.abs(A).max(axis=0), 1e-300)  # scaled columns
    G = A.T @ A  # the normal equations: one small Gram matrix for both fits and inputs
    k_r = 1 + U.shape[1]
    fs, ps = [], []
    for i in range(2):
        b = u[rows, i]
        c = A.T @ b
        rss = []
        for k in (k_r, A.shape[1]):
            coef = np.linalg.lstsq(G[:k, :k], c[:k], rcond=1e-13)[0]
            res = b - A[:, :k] @ coef  # the residual itself, not b'b - c'coef (cancellation)
            rss.append(float(res @ res))
        rss_r, rss_f = rss
        q, dof = Y.shape[1], rows.size - A.shape[1]
        spread = float(np.sum((b - b.mean()) ** 2))
        if rss_r <= 1e-9 * spread or dof <= 0:  # a voltage its own past predicts exactly: set
            fs.append(0.0)                       # in advance (open loop), nothing to test
            ps.append(1.0)
            continue
        F = max(0.0, (rss_r - rss_f) / q) / (rss_f / dof)
        fs.append(float(F))
        ps.append(float(fdtrc(q, dof, F)))
    return Feedback(bool(min(ps) < 1e-3), tuple(fs), tuple(ps), bool(has_references))


# ------------------------------------------------------------------------------------------------
def _demean(parts):
    n = sum(a.shape[0] for a in parts)
    mean = sum(a.sum(axis=0) for a in parts) / n
    return [a - mean for a in parts]


def _corr(a, b, maxlag):
    """sum over segments and t of a[t + tau] b[t] / N, tau = 0..maxlag (by FFT)."""
    n_tot = sum(x.shape[0] for x in a)
    out = np.zeros(maxlag + 1)
    for x, z in zip(a, b):
        n = x.shape[0]
        m = 1 << int(math.ceil(math.log2(2 * n)))
        c = np.fft.irfft(np.fft.rfft(x, m) * np.conj(np.fft.rfft(z, m)), m)[:min(maxlag, n - 1) + 1]
        out[:c.size] += c
    return out / n_tot


def _correlation_window(rho, n_min):
    """K: five integrated autocorrelation times of a series (Sokal's window), at least 1, at most
    a tenth of the shortest segment."""
    tau, K = 1.0, 1
    for k in range(1, min(rho.size, max(2, n_min // 10))):
        tau += 2.0 * rho[k]
        K = k
        if k >= 5 * tau:
            break
    return max(1, min(K, rho.size - 1, max(1, n_min // 10)))


def _andrews_bandwidth(S):
    """Andrews' (1991) bandwidth of the Bartlett kernel from AR(1) fits of each component."""
    num = den = 0.0
    n = sum(s.shape[0] for s in S)
    for a in range(S[0].shape[1]):
        x0 = np.concatenate([s[:-1, a] - s[:, a].mean() for s in S])
        x1 = np.concatenate([s[1:, a] - s[:, a].mean() for s in S])
        d = float(x0 @ x0)
        if d <= 0:
            continue
        rho = min(float(x0 @ x1) / d, 0.999999)
        sig2 = float(np.mean((x1 - rho * x0) ** 2))
        num += 4 * rho ** 2 * sig2 ** 2 / ((1 - rho) ** 6 * (1 + rho) ** 2)
        den += sig2 ** 2 / (1 - rho) ** 4
    if den <= 0:
        return 1.0
    return 1.1447 * (num / den * n) ** (1.0 / 3.0)


def _ranges(lags):
    """``[1, 2, 3, 7]`` as ``"1-3, 7"``."""
    lags = [int(v) for v in lags]
    parts, i = [], 0
    while i < len(lags):
        j = i
        while j + 1 < len(lags) and lags[j + 1] == lags[j] + 1:
            j += 1
        parts.append(str(lags[i]) if i == j else f"{lags[i]}-{lags[j]}")
        i = j + 1
    if len(parts) > 6:
        parts = parts[:6] + [f"... ({len(lags)} lags)"]
    return ", ".join(parts)


def _fmt(v, spec=".3g"):
    return " / ".join(format(x, spec) for x in v)
