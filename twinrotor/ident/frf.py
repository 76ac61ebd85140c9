"""The empirical frequency response of each axis of a log, the identified model's beside it, and
the rotor lag and delay read from its phase.

Estimate (:func:`frequency_response`)
    Per axis (u_theta -> theta, u_psi -> psi), Welch's averaged cross-spectra (Hann window,
    segments of ``nperseg`` samples, half overlapping). Open loop, the H1 estimate
    G = P_uy / P_uu. Closed loop, where the log has its references, G = P_ry / P_ru: the
    measurement noise that the controller feeds back into u correlates with y and biases H1, but
    not the references, so the ratio of the two cross-spectra with r is consistent. The
    coherence of the estimate is gamma^2 (of u and y, or the smaller of r-u's and r-y's); a
    frequency with gamma^2 below ``coherence_min`` (0.8), or where the excitation's power is
    below :data:`EXCITED` of its peak, is drawn but not used.

The model's response
    The identified model (:class:`~twinrotor.ident.estimate.Estimate`, or a configuration)
    linearised about the trim at the log's mean pitch (the Jacobians of the derived dynamics,
    :func:`twinrotor.model.derive.derive_dynamics`): the diagonal element G_ii(j w) of its rigid
    body, times the zero-order hold's half sample exp(-j w dt / 2) (the log's voltages are held,
    its angles sampled), the rotor lag 1 / (tau j w + 1) and the delay exp(-j w d).

Lag and delay from the phase
    The measured phase over the rigid body's, phi(w) = arg G(j w) - arg G_rigid(j w), is fitted
    by -atan(w tau) - w d (weighted least squares at the coherent frequencies, weights 2 n
    gamma^2 / (1 - gamma^2), the inverse variance of Welch's phase over n averages); the
    standard errors come from that weighting. An estimate independent of the time-domain fit's
    lag and delay (it uses only its rigid-body parameters), where the log excites frequencies
    above 1 / (2 pi tau): a chirp or multisine reference (``excite --signal multisine``).
"""

from __future__ import annotations

import dataclasses
import math

import casadi as ca
import numpy as np

from twinrotor.errors import TwinrotorInputError

__all__ = ["AxisResponse", "FrequencyResponse", "frequency_response", "model_response",
           "COHERENCE_MIN", "EXCITED"]

#: Frequencies whose coherence is below this are not used for the lag and delay.
COHERENCE_MIN = 0.8
#: Nor those where the excitation (the reference's power; open loop the input's) is below this
#: fraction of its peak: a high coherence there is chance (few averages, deterministic signals).
EXCITED = 1e-4
_AXES = (("pitch", "u_theta", "theta"), ("yaw", "u_psi", "psi"))


@dataclasses.dataclass(frozen=True)
class AxisResponse:
    """The frequency response of one axis (module docstring).

    Attributes
    ----------
    axis, input, output : str
        ``pitch``, ``u_theta``, ``theta`` or ``yaw``, ``u_psi``, ``psi``.
    f : ndarray
        Frequencies (Hz).
    H : ndarray (complex)
        The empirical response (rad/V).
    coherence : ndarray
        gamma^2 at each frequency.
    H_model : ndarray (complex)
        The model's response (rigid body, lag, delay).
    H_rigid : ndarray (complex)
        The model's rigid body alone (with the hold's half sample).
    used : ndarray of bool
        The frequencies the lag and delay are fitted at.
    tau, tau_se, delay, delay_se : float
        The rotor lag and delay from the phase (s) and their standard errors (NaN when too few
        frequencies are coherent).
    corr : float
        The correlation of the two estimates: beyond 0.99 in magnitude the phase cannot tell
        the lag from the delay (the excitation stops below 1 / (2 pi tau)).
    """

    axis: str
    input: str
    output: str
    f: np.ndarray
    H: np.ndarray
    coherence: np.ndarray
    H_model: np.ndarray
    H_rigid: np.ndarray
    used: np.ndarray
    tau: float
    tau_se: float
    delay: float
    delay_se: float
    corr: float = math.nan

    @property
    def separable(self) -> bool:
        """The phase tells the lag from the delay (their correlation within 0.99)."""
        return math.isfinite(self.corr) and abs(self.corr) <= 0.99

    def to_dict(self) -> dict:
        """A JSON-ready record (frequencies in Hz, magnitudes in rad/V, phases in deg wrapped to
        +/-180; null where not finite, as at 0 Hz)."""
        def num(v):
            return float(v) if math.isfinite(v) else None

        def nums(a):
            return [num(v) for v in a]

        return {"axis": self.axis, "input": self.input, "output": self.output,
                "f_hz": nums(self.f), "magnitude": nums(np.abs(self.H)),
                "phase_deg": nums(np.degrees(np.angle(self.H))),
                "coherence": nums(self.coherence),
                "model_magnitude": nums(np.abs(self.H_model)),
                "model_phase_deg": nums(np.degrees(np.angle(self.H_model))),
                "used": [bool(v) for v in self.used],
                "tau_s": num(self.tau), "tau_se_s": num(self.tau_se),
                "delay_s": num(self.delay), "delay_se_s": num(self.delay_se),
                "corr": num(self.corr), "separable": self.separable}


@dataclasses.dataclass(frozen=True)
class FrequencyResponse:
    """The frequency responses of a log's two axes (module docstring).

    Attributes
    ----------
    name : str
        The log's name.
    method : str
        ``"H1 (u -> y)"`` or ``"references (P_ry / P_ru)"``.
    nperseg : int
        The Welch segment (samples).
    averages : int
        The number of segments averaged.
    theta0 : float
        The pitch the model is linearised at (rad).
    axes : tuple of AxisResponse
        Pitch, yaw.
    time_domain : dict
        The time-domain estimate's lags and delays (s) for comparison, where given.
    """

    name: str
    method: str
    nperseg: int
    averages: int
    theta0: float
    axes: tuple
    time_domain: dict = dataclasses.field(default_factory=dict)

    def to_dict(self) -> dict:
        """A JSON-ready record."""
        return {"log": self.name, "method": self.method, "nperseg": self.nperseg,
                "averages": self.averages, "theta0_rad": self.theta0,
                "axes": [a.to_dict() for a in self.axes], "time_domain": dict(self.time_domain)}

    def summary_lines(self) -> list:
        """One line per axis: the lag and delay from the phase, beside the time domain's."""
        out = []
        for a in self.axes:
            td = self.time_domain.get(a.axis, {})
            tail = ""
            if td:
                tail = (" (time domain: lag " + _ms(td.get("tau")) + ", delay "
                        + _ms(td.get("delay")) + ")")
            sep = "" if a.separable else (f" (not separable: correlation {a.corr:+.3f}; excite "
                                          "higher frequencies)")
            out.append(f"frequency response {self.name} {a.axis}: {int(a.used.sum())} coherent "
                       f"frequencies; from the phase lag {_ms(a.tau, a.tau_se)}, delay "
                       f"{_ms(a.delay, a.delay_se)}{sep}{tail}")
        return out

    def report_lines(self, figure: str) -> list:
        """The report's section of this log."""
        lines = [f"{self.name}: {self.method}, Welch, Hann segments of {self.nperseg} samples "
                 f"({self.averages} averages); the model linearised at theta0 = "
                 f"{math.degrees(self.theta0):.3g} deg.", "",
                 "| axis | coherent frequencies | band (Hz) | lag from phase | delay from phase |"
                 " lag (time domain) | delay (time domain) |", "|---|---|---|---|---|---|---|"]
        for a in self.axes:
            td = self.time_domain.get(a.axis, {})
            band = (f"{a.f[a.used].min():.3g}-{a.f[a.used].max():.3g}" if a.used.any() else "-")
            lines.append(f"| {a.axis} | {int(a.used.sum())} | {band} | {_ms(a.tau, a.tau_se)} | "
                         f"{_ms(a.delay, a.delay_se)} | {_ms(td.get('tau'))} | "
                         f"{_ms(td.get('delay'))} |")
        lines += ["", f"![frequency response](figures/{figure})"]
        return lines

    def plot(self, path):
        """Magnitude (dB), phase (deg) and coherence per axis against frequency (Hz), the
        model's response over the estimate; PNG at ``path``."""
        from twinrotor.viz.plots import plt, save_figure

        fig, axes = plt.subplots(3, 2, figsize=(11, 8), sharex=True)
        for j, a in enumerate(self.axes):
            keep = a.f > 0
            f = a.f[keep]
            ph = np.degrees(np.unwrap(np.angle(a.H[keep])))
            phm = np.degrees(np.unwrap(np.angle(a.H_model[keep])))
            # the estimate's phase on the model's branch (a whole number of turns apart)
            ph += 360.0 * np.round((phm[a.used[keep]] - ph[a.used[keep]]).mean() / 360.0) \
                if a.used.any() else 0.0
            ok = a.used[keep]
            f_hi = min(f[-1], 3 * f[ok].max()) if ok.any() else f[-1]
            ax = axes[0, j]
            ax.semilogx(f[~ok], 20 * np.log10(np.abs(a.H[keep][~ok])), ".", color="0.75", ms=2,
                        label="estimate, not coherent")
            ax.semilogx(f[ok], 20 * np.log10(np.abs(a.H[keep][ok])), "k.", ms=3,
                        label="estimate")
            ax.semilogx(f, 20 * np.log10(np.abs(a.H_model[keep])), "C1", lw=1.2,
                        label="identified model")
            ax.set_ylabel(f"|{a.output} / {a.input}| (dB rad/V)")
            ax.set_title(f"{a.axis}", fontsize=10)
            ax.legend(fontsize=8)
            ax = axes[1, j]
            ax.semilogx(f[~ok], ph[~ok], ".", color="0.75", ms=2)
            ax.semilogx(f[ok], ph[ok], "k.", ms=3, label="estimate")
            ax.semilogx(f, phm, "C1", lw=1.2, label="model (lag, delay)")
            ax.semilogx(f, np.degrees(np.unwrap(np.angle(a.H_rigid[keep]))), "C2--", lw=0.8,
                        label="rigid body alone")
            ax.set_ylabel("phase (deg)")
            ax.legend(fontsize=8)
            ax = axes[2, j]
            ax.semilogx(f, a.coherence[keep], "C0", lw=1)
            ax.axhline(COHERENCE_MIN, color="C3", ls=":", lw=0.8)
            ax.set_ylim(0, 1.05)
            ax.set_ylabel("coherence (-)")
            ax.set_xlabel("frequency (Hz)")
            for r in range(3):
                axes[r, j].grid(alpha=0.3, which="both")
                axes[r, j].set_xlim(f[0], f_hi)
            lo = np.concatenate([ph[ok], phm[f <= f_hi]]) if ok.any() else phm
            axes[1, j].set_ylim(lo.min() - 20, lo.max() + 20)
            mags = 20 * np.log10(np.abs(np.concatenate([a.H[keep][ok], a.H_model[keep][f <= f_hi]])))
            axes[0, j].set_ylim(mags.min() - 10, mags.max() + 10)
        fig.suptitle(f"{self.name}: frequency response ({self.method})", fontsize=10)
        return save_figure(fig, path)


def frequency_response(log, model=None, nperseg=None, coherence_min: float = COHERENCE_MIN,
                       f_max: float | None = None) -> FrequencyResponse:
    """The frequency response of each axis of ``log`` (module docstring).

    Parameters
    ----------
    log : Log
    model : Estimate or Config, optional
        The model to overlay (an :class:`~twinrotor.ident.estimate.Estimate`: its plant, lags and
        delays; a configuration: its plant, ``actuator.tau_*`` with ``actuator.model = lag``, its
        loop delay); default the Table-3 plant, no lag.
    nperseg : int, optional
        The Welch segment (default the largest power of 2 at most an eighth of the log, at least
        256 samples).
    coherence_min : float
        The coherence below which a frequency is not used.
    f_max : float, optional
        The highest frequency used (Hz; default a quarter of the sampling rate).

    Returns
    -------
    FrequencyResponse
    """
    from scipy import signal

    n, dt = log.n, log.dt
    if nperseg is None:
        nperseg = max(256, 1 << int(math.floor(math.log2(max(n // 8, 2)))))
    nperseg = int(min(nperseg, n))
    if n < 256 or nperseg < 64:
        raise TwinrotorInputError(f"log {log.name}: {n} samples are too few for a frequency "
                                  "response (at least 256)")
    fs = 1.0 / dt
    f_max = fs / 4 if f_max is None else float(f_max)
    plant, tau, delay, time_domain = _model_of(model)
    theta0 = float(np.mean(log.y[:, 0]))
    kw = dict(fs=fs, nperseg=nperseg, window="hann", noverlap=nperseg // 2, detrend="linear")
    averages = max(1, (n - nperseg) // (nperseg // 2) + 1)
    axes = []
    for i, (axis, uname, yname) in enumerate(_AXES):
        u, y = log.u[:, i], log.y[:, i]
        if log.r is not None:
            r = log.r[:, i]
            _, Pex = signal.welch(r, **kw)
            f, Pry = signal.csd(r, y, **kw)
            _, Pru = signal.csd(r, u, **kw)
            with np.errstate(all="ignore"):
                H = Pry / Pru
            _, c1 = signal.coherence(r, y, **kw)
            _, c2 = signal.coherence(r, u, **kw)
            coh = np.minimum(c1, c2)
            method = "references (P_ry / P_ru)"
        else:
            f, Puy = signal.csd(u, y, **kw)
            _, Puu = signal.welch(u, **kw)
            Pex = Puu
            with np.errstate(all="ignore"):
                H = Puy / Puu
            _, coh = signal.coherence(u, y, **kw)
            method = "H1 (u -> y)"
        coh = np.nan_to_num(coh)
        s = 2j * math.pi * f
        G = model_response(plant, theta0, f)[i] * np.exp(-s * dt / 2)  # the hold's half sample
        lag = 1.0 / (tau[i] * s + 1.0) if tau is not None else np.ones_like(s)
        dly = np.exp(-s * delay[i]) if delay is not None else np.ones_like(s)
        excited = Pex >= EXCITED * np.max(Pex[f > 0])  # a coherence without excitation: chance
        used = (coh >= coherence_min) & excited & (f > 0) & (f <= f_max) & np.isfinite(H)
        t_est, t_se, d_est, d_se, corr = _phase_fit(f, H, G, coh, used, averages, dt)
        axes.append(AxisResponse(axis, uname, yname, f, H, coh, G * lag * dly, G, used,
                                 t_est, t_se, d_est, d_se, corr))
    return FrequencyResponse(log.name, method, nperseg, averages, theta0, tuple(axes),
                             time_domain)


def model_response(plant, theta0: float, f) -> tuple:
    """The diagonal elements (G_theta,u_theta, G_psi,u_psi) of the rigid body linearised about
    the trim at ``theta0`` (rad), at the frequencies ``f`` (Hz)."""
    from twinrotor.model.derive import derive_dynamics
    from twinrotor.model.plant import hover_voltages

    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 2)
    xdot = derive_dynamics()(x, u, ca.DM.zeros(2), plant.vector())
    jac = ca.Function("lin", [x, u], [ca.jacobian(xdot, x), ca.jacobian(xdot, u)])
    x0 = [theta0, 0.0, 0.0, 0.0]
    A, B = (np.asarray(m) for m in jac(x0, hover_voltages(plant, theta0)))
    out = []
    for i in range(2):
        G = np.empty(len(f), complex)
        for k, fk in enumerate(f):
            G[k] = np.linalg.solve(2j * math.pi * fk * np.eye(4) - A, B[:, i])[i] \
                if fk > 0 else np.nan
        out.append(G)
    return tuple(out)


# ------------------------------------------------------------------------------------------------
def _model_of(model):
    """(plant, lags or None, delays or None, the time-domain values to show)."""
    from twinrotor.model.plant import Plant

    if model is None:
        return Plant(), None, None, {}
    if hasattr(model, "names") and hasattr(model, "plant"):  # an Estimate
        td = {}
        for i, axis in enumerate(("pitch", "yaw")):
            td[axis] = {"tau": None if model.tau is None else model.tau[i],
                        "delay": None if model.delay is None else model.delay[i]}
        return model.plant, model.tau, model.delay, td
    from twinrotor.ident.replay import io_delay_seconds

    tau = None
    if model.value("actuator.model") == "lag":
        tau = (model.value("actuator.tau_pitch"), model.value("actuator.tau_yaw"))
    d = io_delay_seconds(model)
    return model.true_plant(), tau, (d, d) if d else None, {}


def _phase_fit(f, H, G, coh, used, averages, dt):
    """(tau, se, delay, se, correlation) of -atan(w tau) - w d fitted to the phase of H over G
    (module docstring); NaN where fewer than 4 frequencies are used."""
    from scipy.optimize import least_squares

    nan = (math.nan,) * 5
    if used.sum() < 4:
        return nan
    w = 2 * math.pi * f[used]
    ratio = H[used] / G[used]
    phi = np.unwrap(np.angle(ratio))
    phi -= 2 * math.pi * np.round(phi[0] / (2 * math.pi))  # the branch through 0 at low w
    g = np.clip(coh[used], 1e-6, 1 - 1e-9)
    wt = np.sqrt(2 * averages * g / (1 - g))

    def res(p):
        return wt * (phi - (-np.arctan(w * p[0]) - w * p[1]))

    sol = least_squares(res, [0.03, 0.0], bounds=([0.0, -dt], [10.0, 1.0]))
    J = sol.jac
    try:
        cov = np.linalg.inv(J.T @ J)
        se = np.sqrt(np.maximum(np.diag(cov), 0.0))
        corr = float(cov[0, 1] / (se[0] * se[1])) if se[0] > 0 and se[1] > 0 else math.nan
    except np.linalg.LinAlgError:
        se, corr = np.array([math.nan, math.nan]), math.nan
    return float(sol.x[0]), float(se[0]), float(sol.x[1]), float(se[1]), corr


def _ms(v, se=None):
    if v is None or not math.isfinite(v):
        return "-"
    text = f"{v * 1e3:.3g} ms"
    if se is not None and math.isfinite(se):
        text += f" +/- {se * 1e3:.2g}"
    return text
