"""The result of one simulated run, in the shape of python-control's time responses.

:class:`SimulationResult` holds the logged signals indexed (signal, time), their names and units,
the run's flat metrics record (the same keys and units as a sweep's columns) and its warnings.
``states`` (the plant state), ``inputs`` (the voltages and disturbance torques acting on the plant)
and ``outputs`` (the pitch and yaw angles) are arrays with ``*_labels``;
:meth:`~SimulationResult.to_response` gives a :class:`control.TimeResponseData`,
:meth:`~SimulationResult.to_pandas` a DataFrame indexed by time, :meth:`~SimulationResult.plot`
a figure.
"""

from __future__ import annotations

import dataclasses
import functools
import io
import math

import numpy as np

from twinrotor.metrics import AXES

__all__ = ["SimulationResult", "csv_rows", "write_csv", "STATE_LABELS", "INPUT_LABELS",
           "OUTPUT_LABELS", "provenance_lines", "provenance_text", "disturbance_error",
           "metric_findings", "metric_findings_many", "json_safe",
           "CHATTER_V", "SATURATION_FRACTION", "SOLVER_FRACTION"]

#: Voltage chatter (RMS of the sample-to-sample change, V) above which a run is flagged.
CHATTER_V = 1.0
#: Share of saturated samples above which a run is flagged.
SATURATION_FRACTION = 0.05
#: Share of a scheme's solves ending above its tolerance (``mpc.tol``) above which a run is flagged.
SOLVER_FRACTION = 0.05

STATE_LABELS = ("theta", "psi", "theta_dot", "psi_dot")
INPUT_LABELS = ("u_theta", "u_psi", "d_theta", "d_psi")
OUTPUT_LABELS = ("theta", "psi")


@dataclasses.dataclass
class SimulationResult:
    """One simulated run, as :func:`twinrotor.simulate` returns it.

    The signals are indexed (signal, time) as in python-control; ``states``, ``inputs``,
    ``outputs`` and ``internals`` select their rows by name.

    Parameters
    ----------
    controller : str
        The scheme's name.
    config : Config
        The configuration it ran with.
    t : ndarray, shape (N,)
        Sample times (s); empty when the run kept no log. ``time`` is the same array, by
        python-control's name.
    signals : ndarray, shape (n_signals, N)
        Every logged signal (rows named by ``names``, units ``units``).
    names : tuple of str
        The names of the rows of ``signals``.
    units : dict
        ``{name: unit}``.
    metrics : dict
        The flat metrics record (``pitch_settling_time``, ..., ``diverged``, ``t_diverged``);
        units :func:`twinrotor.metrics.metric_units`.
    warnings : list of str, optional
        What looks wrong with the run although it finished (chattering, saturation, ...).
    internal_names : tuple of str, optional
        The scheme's logged internals among ``names``.

    See Also
    --------
    SimulationResult.to_pandas, SimulationResult.to_response, SimulationResult.plot

    Examples
    --------
    >>> import twinrotor as tr
    >>> r = tr.simulate("pid", {"sim.duration": 2.0})
    >>> r.outputs.shape, r.metrics["diverged"]
    ((2, 2000), False)
    >>> r.time is r.t               # python-control's name beside the short one
    True
    >>> df = r.to_pandas()          # one column per signal, indexed by time
    """

    controller: str
    config: object
    t: np.ndarray
    signals: np.ndarray
    names: tuple
    units: dict
    metrics: dict
    warnings: list = dataclasses.field(default_factory=list)
    internal_names: tuple = ()

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.signals[self.names.index(name)]
        except ValueError:
            raise KeyError(f"no signal {name!r}; signals: {', '.join(self.names)}") from None

    def _rows(self, labels):
        if not self.names:
            return np.empty((len(labels), 0))
        return np.vstack([self[n] for n in labels])

    @property
    def time(self) -> np.ndarray:
        """The sample times (s), :attr:`t` by python-control's name (``TimeResponseData.time``)."""
        return self.t

    @property
    def states(self) -> np.ndarray:
        """The plant state (4, N): :data:`STATE_LABELS` (rad, rad/s)."""
        return self._rows(STATE_LABELS)

    @property
    def inputs(self) -> np.ndarray:
        """What acts on the plant (4, N): :data:`INPUT_LABELS` (V, V, N m, N m); with an I/O
        delay (``sim.io_delay``) the voltages are the commands, which reach the plant that many
        samples later (``v_theta``, ``v_psi``: :mod:`twinrotor.model.timing`)."""
        return self._rows(INPUT_LABELS)

    @property
    def outputs(self) -> np.ndarray:
        """The angles (2, N): :data:`OUTPUT_LABELS` (rad)."""
        return self._rows(OUTPUT_LABELS)

    state_labels = STATE_LABELS
    input_labels = INPUT_LABELS
    output_labels = OUTPUT_LABELS

    @property
    def internals(self) -> dict:
        """The controller's internal signals, ``{name: array (N,)}``."""
        return {n: self[n] for n in self.internal_names}

    @property
    def diverged(self) -> bool:
        return bool(self.metrics["diverged"])

    def to_pandas(self):
        """Every signal as a DataFrame indexed by time (s), one column per signal."""
        import pandas as pd

        df = pd.DataFrame(self.signals.T, columns=list(self.names))
        df.index = pd.Index(self.t, name="t")
        return df

    def to_response(self):
        """A :class:`control.TimeResponseData` with labelled states, inputs and outputs."""
        import control as ct

        return ct.TimeResponseData(self.t, self.outputs, self.states, self.inputs,
                                   output_labels=list(OUTPUT_LABELS),
                                   state_labels=list(STATE_LABELS),
                                   input_labels=list(INPUT_LABELS),
                                   title=f"{self.controller} closed loop",
                                   sysname=f"twinrotor {self.controller}")

    def to_csv(self, path) -> None:
        """Write time and every signal as CSV with a header of names and units, after comment
        lines (each starting with ``#``) of the run's provenance
        (:meth:`twinrotor.params.Config.provenance`)."""
        header = ",".join(["t [s]"] + [f"{n} [{self.units[n]}]" for n in self.names])
        head = "\n".join(provenance_lines(self.controller, self.config) + [header])
        write_csv(path, head, [self.t, *self.signals])

    def plot(self, path=None):
        """The run as a figure (angles, voltages with limits, disturbance, AFC internals);
        saved as PNG when ``path`` is given. Returns the figure (or the path)."""
        from twinrotor.viz.plots import plot_run

        return plot_run(self, path)


def disturbance_error(disturbed, undisturbed, t0: float = 0.0) -> dict:
    """``{pitch_dist_error, yaw_dist_error}`` (rad): the RMS over the samples at t >= ``t0`` (s;
    0: the whole run) of theta and psi of the disturbed run minus the undisturbed one (two
    :class:`SimulationResult` of the same configuration but the disturbance, both logged); NaN if
    either diverged."""
    out = {}
    for a, sig in (("pitch", "theta"), ("yaw", "psi")):
        if disturbed.diverged or undisturbed.diverged:
            out[f"{a}_dist_error"] = math.nan
            continue
        d = np.asarray(disturbed[sig], float) - np.asarray(undisturbed[sig], float)
        if t0 > 0:
            d = d[np.asarray(disturbed.t) >= t0 - 1e-9 * max(t0, 1.0)]
        out[f"{a}_dist_error"] = float(np.sqrt(np.mean(d ** 2)))
    return out


def provenance_text(config) -> str:
    """One line of a result's provenance (:meth:`twinrotor.params.Config.provenance`): the
    version, the configuration's name and its digest (the head of every written report)."""
    p = config.provenance()
    return f"twinrotor {p['version']}; config {p['config']}; digest {p['digest']}"


def provenance_lines(controller, config) -> list[str]:
    """The provenance of a run as comment lines (each starting with ``#``) for the head of a CSV:
    version, scheme, configuration and digest; the changed values and the seeds as JSON."""
    import json

    p = config.provenance()
    return [f"# {provenance_text(config)}; controller {controller}",
            f"# changed: {json.dumps(p['changed'], sort_keys=True)}",
            f"# seeds: {json.dumps(p['seeds'], sort_keys=True)}"]


def metric_findings(metrics: dict, plant) -> list[tuple[str, str]]:
    """:func:`twinrotor.diagnostics.metric_warnings` as ``(kind, message)`` pairs, kind one of ``"chatter"``,
    ``"saturation"``, ``"estimate"``, ``"solver"``, ``"pitch range"``: :func:`metric_findings_many`
    of one record (none for a diverged run)."""
    if metrics.get("diverged"):
        return []
    return metric_findings_many({k: (metrics[k],) for k in _FINDING_KEYS if k in metrics},
                                (plant.theta_max,), sparse=True).get(0, [])


#: The metrics :func:`metric_findings_many` reads.
_FINDING_KEYS = ("diverged", "solver_unconverged_fraction", "pitch_max_abs_angle",
                 *(f"{ax}_{m}" for ax in AXES for m in ("voltage_chatter_rms", "saturation_fraction",
                                                         "inertia_estimate_residual")))


def metric_findings_many(columns, theta_max, sparse: bool = False):
    """:func:`metric_findings` of every row of a table: ``columns`` maps a metric key to its
    column (an array or a sequence of numbers, one a row; None reads as NaN, text is refused; a
    key it lacks reads as no finding), ``theta_max`` the true plants' pitch ranges (rad), one a row. A list
    of each row's findings; with ``sparse``, ``{row: its findings}`` of the rows that have any.
    The thresholds are compared on whole columns and only the rows that show a finding are
    written out, so a table of many quiet runs costs a few array operations."""
    theta_max = np.asarray(theta_max, dtype=float)
    n = theta_max.shape[0]

    def col(key, default):
        if key not in columns:
            return np.full(n, default)
        a = np.asarray(columns[key])
        if a.dtype.kind == "O":
            a = np.array([math.nan if v is None else v for v in a.ravel()], dtype=object)
            bad = [v for v in a if not isinstance(v, (int, float, np.number, np.bool_))]
            if bad:
                raise TypeError(f"metric {key}: its values must be numbers, got {bad[0]!r}")
        elif a.dtype.kind not in "biuf":
            raise TypeError(f"metric {key}: its values must be numbers, got dtype {a.dtype}")
        return a.astype(float)

    live = (~np.asarray(columns["diverged"], dtype=bool) if "diverged" in columns
            else np.ones(n, dtype=bool))
    checks = []  # (kind, rows that show it, message of a row), in the order a row reports them
    for ax in AXES:
        c = col(f"{ax}_voltage_chatter_rms", 0.0)
        checks.append(("chatter", c > CHATTER_V, lambda j, ax=ax, c=c: (
            f"{ax} voltage chatters: its sample-to-sample change has RMS {float(c[j]):.3g} V "
            f"(above {CHATTER_V:g} V); the metrics describe a chattering loop")))
        s = col(f"{ax}_saturation_fraction", 0.0)
        checks.append(("saturation", s > SATURATION_FRACTION, lambda j, ax=ax, s=s: (
            f"{ax} voltage saturated in {100 * float(s[j]):.3g} % of the samples "
            f"(above {100 * SATURATION_FRACTION:g} %)")))
    for ax in AXES:
        r = col(f"{ax}_inertia_estimate_residual", math.nan)
        checks.append(("estimate", r > 1, lambda j, ax=ax, r=r: (
            f"{ax} inertia estimate: the regression's residual has {float(r[j]):.3g} times the "
            "variance it assumes (rls.noise): a torque it does not model moves the axis, and the "
            "estimate and its standard deviation are not to be trusted")))
    f = col("solver_unconverged_fraction", math.nan)
    checks.append(("solver", f > SOLVER_FRACTION, lambda j: (
        f"the controller's solver ended above its tolerance in {100 * float(f[j]):.3g} % of its "
        f"solves (above {100 * SOLVER_FRACTION:g} %; the last iterate, within the voltage limits, "
        "was applied): raise mpc.iterations")))
    a = col("pitch_max_abs_angle", 0.0)
    checks.append(("pitch range", a > theta_max * (1 + 1e-9), lambda j: (
        f"pitch reached {math.degrees(float(a[j])):.4g} deg, beyond its mechanical range "
        f"+/-{math.degrees(float(theta_max[j])):.4g} deg (the stops are not modelled)")))
    out = {}
    for kind, rows, message in checks:
        for j in np.flatnonzero(rows & live).tolist():
            out.setdefault(j, []).append((kind, message(j)))
    return out if sparse else [out.get(j, []) for j in range(n)]


def json_safe(obj):
    """Replace non-finite floats by None (their reasons are in the report) and numpy scalars by Python."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    return obj


# ------------------------------------------------------------------------------------------------
#: Values formatted per call of :func:`_g10`: its temporary arrays (about 40 bytes per value)
#: stay within the CPU's second-level cache.
_CHUNK = 1 << 14
_P0 = 300  # _pow10()[_P0 + k] = 10.0 ** k


@functools.lru_cache(maxsize=1)
def _pow10():
    return 10.0 ** np.arange(-_P0, _P0 + 1, dtype=np.float64)


@functools.lru_cache(maxsize=1)
def _digits4():
    """The four ASCII digits of 0 .. 9999 (10000 x 4, uint8) and their trailing zeros (4 for 0)."""
    k = np.arange(10000)
    digits = np.stack([k // 1000, k // 100 % 10, k // 10 % 10, k % 10], axis=1)
    zeros = np.argmax(digits[:, ::-1] != 0, axis=1)
    zeros[0] = 4
    return (digits + 48).astype(np.uint8), zeros.astype(np.int64)


def csv_rows(X) -> bytes:
    """The rows of the 2-D array ``X`` as CSV text: each value as ``"%.10g" % value`` (Python's
    formatting, so ``nan``, ``inf``, ``-0``), separated by commas, each row ended by a newline.

    The same bytes as ``np.savetxt(f, X, fmt="%.10g", delimiter=",")``, faster: the digits of
    many values are computed at once (the mantissa ``rint(|x| 10^(9 - e))``, exact where it is
    not within 5e-5 of a rounding tie), those of the few values near a tie or outside
    1e-290 .. 1e290 from Python's ``"%.9e"`` of each (the same rounding as ``%.10g``)."""
    X = np.asarray(X)
    if X.ndim != 2:
        raise ValueError(f"csv_rows takes a 2-D array, got {X.ndim} dimensions")
    if X.dtype.kind not in "biuf":
        raise TypeError(f"csv_rows takes real numbers, got dtype {X.dtype}")
    if X.shape[1] == 0:
        return b"\n" * X.shape[0]
    flat, ncol = np.ascontiguousarray(X, dtype=np.float64).ravel(), X.shape[1]
    return b"".join(_g10(flat[i:i + _CHUNK], i, ncol) for i in range(0, flat.size, _CHUNK))


def write_csv(path, head: str, columns) -> None:
    """Write ``head`` (lines, no final newline) then the rows of ``columns`` (equal-length 1-D
    arrays) as :func:`csv_rows` text, then the trailer (:mod:`twinrotor.trailer`: the rows and
    the SHA-256 of everything above it), to ``path`` (``.gz``: gzip-compressed; atomically:
    :func:`twinrotor.outdir.atomic_path`) or to an open file (text or binary), a block of rows at
    a time (the text is never held whole)."""
    import contextlib
    import gzip

    from twinrotor.outdir import atomic_path
    from twinrotor.trailer import TrailerHash

    n = len(columns[0]) if columns else 0
    rows = max(1, _CHUNK // max(len(columns), 1))
    with contextlib.ExitStack() as stack:
        if hasattr(path, "write"):
            fh = path
        else:
            tmp = stack.enter_context(atomic_path(path))
            fh = stack.enter_context((gzip.open if str(path).endswith(".gz") else open)(tmp, "wb"))
        binary = not isinstance(fh, io.TextIOBase)
        trailer = TrailerHash()

        def put(data: bytes):
            trailer.update(data)
            fh.write(data if binary else data.decode())

        put((head + "\n").encode())
        for a in range(0, n, rows):
            put(csv_rows(np.stack([np.asarray(c)[a:a + rows] for c in columns], axis=1)))
        fh.write(trailer.line().encode() if binary else trailer.line())


def _g10(v, start, ncol) -> bytes:
    """``"%.10g"`` of each of ``v`` followed by "," or (at the end of a row of ``ncol``) "\\n"."""
    n = v.size
    a = np.abs(v)
    finite = np.isfinite(v)
    num = finite & (a != 0.0)  # a mantissa of ten digits and an exponent
    fast = num & (a >= 1e-290) & (a <= 1e290)
    pow10 = _pow10()
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        e = np.floor(np.log10(np.where(fast, a, 1.0))).astype(np.int64)
        p = a * pow10[_P0 + 9 - e]
        near = np.abs(p - np.floor(p) - 0.5) < 5e-5
        for _ in range(2):  # log10 may be one off at a power of ten; the rounding may carry
            m = np.rint(p)
            step = (fast & (m >= 1e10)).astype(np.int64) - (fast & (m < 1e9))
            if not step.any():
                break
            e += step
            p = a * pow10[_P0 + 9 - e]
            near |= np.abs(p - np.floor(p) - 0.5) < 5e-5
        mant = np.where(fast, np.rint(p), 0.0).astype(np.int64)
    for i in np.flatnonzero(num & (~fast | near)):  # Python's rounding: "d.ddddddddde+XX"
        text = "%.9e" % a[i]
        mant[i], e[i] = int(text[0] + text[2:11]), int(text[12:])
    # the ten digits D_0 (most significant) .. D_9 as ASCII, four at a time through a table
    t4, z4 = _digits4()
    q, low = np.divmod(mant, 10000)
    high, mid = np.divmod(q, 10000)
    d_high, d_mid, d_low = t4[high], t4[mid], t4[low]
    # significant digits: ten less the trailing zeros (1 for 0)
    sig = 10 - np.where(low != 0, z4[low], 4 + np.where(mid != 0, z4[mid], 4 + z4[high]))
    sig[mant == 0] = 1
    sci = num & ((e < -4) | (e >= 10))
    fixed_int = ~sci & (e >= 0)  # d..d[.d..d], and 0, nan, inf in D_0..D_2
    fixed_frac = ~sci & (e < 0)  # 0.0..0d..d
    bad = np.flatnonzero(~finite)
    if bad.size:  # "nan" or "inf" in D_0 .. D_2
        e[bad], sig[bad] = 2, 3
        d_high[bad] = np.where(np.isnan(v[bad])[:, None], np.array([48, 48, 110, 97], np.uint8),
                               np.array([48, 48, 105, 110], np.uint8))
        d_mid[bad, 0] = np.where(np.isnan(v[bad]), 110, 102)
    ex = np.abs(e)
    W = 32
    chars, keep = np.empty((n, W), np.uint8), np.empty((n, W), bool)
    chars[:, 0], keep[:, 0] = 45, np.signbit(v) & ~np.isnan(v)  # "-"
    chars[:, 1], chars[:, 2], keep[:, 1], keep[:, 2] = 48, 46, fixed_frac, fixed_frac  # "0."
    for i in range(1, 4):  # the zeros after the point, -e - 1 of them
        chars[:, 2 + i], keep[:, 2 + i] = 48, fixed_frac & (-e - 1 >= i)
    for j in range(10):
        digit = d_high[:, j + 2] if j < 2 else d_mid[:, j - 2] if j < 6 else d_low[:, j - 6]
        chars[:, 6 + 2 * j], keep[:, 6 + 2 * j] = digit, (j < sig) | (fixed_int & (j <= e))
        point = fixed_int & (e == j) & (sig > j + 1)  # the point after D_j
        if j == 0:
            point |= sci & (sig > 1)
        chars[:, 7 + 2 * j], keep[:, 7 + 2 * j] = 46, point
    chars[:, 26], keep[:, 26] = 101, sci  # "e", its sign and two or three digits
    chars[:, 27], keep[:, 27] = np.where(e < 0, 45, 43), sci
    chars[:, 28], keep[:, 28] = ex // 100 + 48, sci & (ex >= 100)
    chars[:, 29], keep[:, 29] = ex // 10 % 10 + 48, sci
    chars[:, 30], keep[:, 30] = ex % 10 + 48, sci
    last = (np.arange(start, start + n) % ncol) == ncol - 1
    chars[:, 31], keep[:, 31] = np.where(last, 10, 44), True  # "\\n" or ","
    return np.compress(keep.ravel(), chars.ravel()).tobytes()
