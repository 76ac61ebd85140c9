"""A rig's log: time, the applied voltages and the measured angles, read and checked.

:class:`Log` is what identification and replay read: ``t`` (N, s, uniform), ``u`` (N x 2, V:
u_theta, u_psi), ``y`` (N x 2, rad: theta, psi as measured), a name and the sha256 digest of the
file it came from; ``r`` (N x 2, rad) the references when the log has them, ``flags`` the
warnings its check raised (voltage limit stretches, resampling) and ``notes`` what the reader
converted (units). :meth:`Log.from_result` makes one from a :func:`twinrotor.simulate` result
(the encoders' angles ``theta_meas``, ``psi_meas``, which equal the true angles with ideal
sensors).

:func:`read_logs` reads each file through :func:`twinrotor.logfile.read_signals`, the one reader
of every command's logs:

- **CSV** with the header ``t,u_theta,u_psi,theta,psi`` (s, V, rad); lines starting with ``#``
  are comments, other columns are ignored. Where the file has ``theta_meas`` and ``psi_meas`` (a
  CSV of ``simulate --out``) they are the measured angles and ``theta``, ``psi`` (the simulated
  truth) are ignored. References are ``r_theta``, ``r_psi`` (or ``ref_theta``, ``ref_psi`` as
  ``simulate --out`` writes them). Other names map with ``columns={"t": "time", "theta":
  "pitch"}`` (``--columns t=time,theta=pitch``).
- **Parquet** with the same columns.
- **MATLAB .mat** (v4, v5 compressed or not, v7.3) as QUARC's *To File* block writes it: one
  matrix whose rows are time then the signals, in the order ``rows`` (default
  :data:`DEFAULT_ROWS`, ``--rows``).

Units in the header (``theta [deg]``, ``t [ms]``), in ``columns`` (``theta=pitch[deg]``) or in
``rows`` (``t[ms]``) are honoured: converted to SI and stated in one line (:attr:`Log.notes`); a
time column without a unit whose sample period is that of a log in milliseconds is read as ms,
and said so (:mod:`twinrotor.logfile`).

Every log is checked (:func:`check_log`) before it is returned; what cannot be used is refused
with a :class:`~twinrotor.errors.TwinrotorInputError` naming the rows, times or column: fewer
than :data:`~twinrotor.ident.bounded.MIN_SAMPLES` rows, a sample period outside ``sim.dt``'s
range, a NaN or infinite value, time that does not increase, a gap (a step of more than
:data:`GAP` sample periods), sample-period jitter beyond :data:`JITTER`, a pitch outside the
rig's range. Files are read within bounds (:mod:`twinrotor.bounded`: sized from their
headers, only the needed columns, complex data refused) and a CSV must be whole
(:mod:`twinrotor.trailer`). A jitter below :data:`JITTER` is resampled onto the uniform grid, a voltage that sits
at its limit and a yaw that looks like degrees are warnings (``warnings.warn``; also kept in
:attr:`Log.flags`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import warnings

import numpy as np

from twinrotor.errors import TwinrotorInputError
from twinrotor.logfile import DEFAULT_ROWS

__all__ = ["Log", "read_logs", "read_log", "check_log", "parse_columns", "CANONICAL",
           "DEFAULT_ROWS", "JITTER", "GAP", "ANGLE_TOL"]

#: The columns a log is made of (s, V, V, rad, rad, rad, rad); the last two optional.
CANONICAL = ("t", "u_theta", "u_psi", "theta", "psi", "r_theta", "r_psi")
_REQUIRED = CANONICAL[:5]
_KINDS = {"t": "time", "u_theta": "voltage", "u_psi": "voltage", "theta": "angle",
          "psi": "angle", "r_theta": "angle", "r_psi": "angle"}
#: Largest sample-period jitter (fraction of dt) that is resampled; beyond it a log is refused.
JITTER = 0.01
#: Jitter below this fraction of dt is the rounding of printed times: the grid is taken as is.
_ROUNDING = 1e-4
#: A time step longer than GAP x dt is a gap (samples lost): refused.
GAP = 1.5
#: Pitch beyond +/- (plant.theta_max + ANGLE_TOL) is outside the rig's range (rad): a few encoder
#: counts of a log that rests on a stop.
ANGLE_TOL = 2e-3
#: The columns that stand in for a canonical one when the file has them (simulate --out).
_ALIASES = {"theta": ("theta_meas", "theta"), "psi": ("psi_meas", "psi"),
            "r_theta": ("r_theta", "ref_theta"), "r_psi": ("r_psi", "ref_psi")}


@dataclasses.dataclass(frozen=True)
class Log:
    """One experiment on the rig: the applied voltages and the measured angles at uniform times.

    Parameters
    ----------
    t : ndarray (N,)
        Sample times (s), uniform.
    u : ndarray (N, 2)
        The applied voltages u_theta, u_psi (V).
    y : ndarray (N, 2)
        The measured angles theta, psi (rad).
    name : str
        Where it came from (a file name).
    digest : str
        The sha256 of the file it was read from ("" for arrays).
    r : ndarray (N, 2) or None
        The references (rad) when logged: the log is then closed-loop data.
    flags : tuple of str
        The warnings its check raised (voltage limits, resampling).
    notes : tuple of str
        What the reader converted (units), one line each.

    Examples
    --------
    >>> import numpy as np
    >>> from twinrotor.ident.logs import check_log
    >>> t = np.arange(200) * 1e-3
    >>> log = check_log(t, np.zeros((200, 2)), np.zeros((200, 2)), name="still")
    >>> log.n, log.dt
    (200, 0.001)
    """

    t: np.ndarray
    u: np.ndarray
    y: np.ndarray
    name: str = "log"
    digest: str = ""
    r: np.ndarray | None = None
    flags: tuple = ()
    notes: tuple = ()

    @property
    def closed_loop(self) -> bool:
        """The log has references: its voltages came from a controller reading its angles."""
        return self.r is not None

    def slice(self, start: int = 0, stop: int | None = None, name: str | None = None) -> "Log":
        """Samples ``start`` to ``stop`` (exclusive) as a log of their own (times kept)."""
        sl = slice(start, stop)
        return dataclasses.replace(self, t=self.t[sl], u=self.u[sl], y=self.y[sl],
                                   r=None if self.r is None else self.r[sl],
                                   name=self.name if name is None else name)

    @property
    def dt(self) -> float:
        """The sample period (s)."""
        return float(self.t[1] - self.t[0])

    @property
    def n(self) -> int:
        return int(self.t.size)

    @property
    def duration(self) -> float:
        """n dt (s): the duration a simulation of the log runs."""
        return self.n * self.dt

    @classmethod
    def from_result(cls, result, name: str = "simulated") -> "Log":
        """The log a rig would have recorded of a simulated run (applied voltages, measured
        angles, references)."""
        t = np.asarray(result.t, dtype=float)
        u = np.column_stack([result["u_theta"], result["u_psi"]])
        y = np.column_stack([result["theta_meas"], result["psi_meas"]])
        r = np.column_stack([result["ref_theta"], result["ref_psi"]])
        h = hashlib.sha256(np.ascontiguousarray(np.column_stack([t, u, y])).tobytes()).hexdigest()
        return cls(t, u, y, name, h, r)


def read_logs(paths, *, columns=None, rows=None, plant=None) -> list:
    """The checked :class:`Log` of each file in ``paths`` (CSV, Parquet or .mat, by suffix).

    Parameters
    ----------
    paths : path or sequence of paths
    columns : mapping, optional
        ``{canonical: name in the file}`` for CSV and Parquet (canonical names :data:`CANONICAL`;
        a name may carry its unit, ``"pitch [deg]"``).
    rows : sequence of str, optional
        The row order of a .mat matrix (default :data:`DEFAULT_ROWS`; may add r_theta, r_psi;
        each may carry its unit, ``"t [ms]"``).
    plant : Plant, optional
        The rig's limits (voltages, pitch range) the check uses; default the Quanser preset.

    Returns
    -------
    list of Log
        One per file, in order; units converted to SI (:attr:`Log.notes` says which).

    Examples
    --------
    >>> import twinrotor as tr
    >>> logs = tr.read_logs(["rig_run.csv"], columns={"theta": "pitch [deg]"})  # doctest: +SKIP
    """
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    paths = list(paths)
    if not paths:
        raise TwinrotorInputError("no log given")
    return [read_log(p, columns=columns, rows=rows, plant=plant) for p in paths]


def read_log(path, *, columns=None, rows=None, plant=None) -> Log:
    """The checked :class:`Log` of one file (:func:`read_logs`), read by
    :func:`twinrotor.logfile.read_signals` (time in ms detected from its sample period)."""
    from twinrotor.logfile import read_signals

    if isinstance(columns, str):
        columns = parse_columns(columns)
    if isinstance(rows, str):
        rows = [r.strip() for r in rows.split(",") if r.strip()]
    sig = read_signals(path, columns, rows, need=_REQUIRED, optional=CANONICAL[5:],
                       aliases=_ALIASES, kinds=_KINDS, detect_ms=True, what="log",
                       keep_all=False)
    data = sig.data
    r = None
    if "r_theta" in data and "r_psi" in data:
        r = np.column_stack([data["r_theta"], data["r_psi"]])
    return check_log(data["t"], np.column_stack([data["u_theta"], data["u_psi"]]),
                     np.column_stack([data["theta"], data["psi"]]), sig.name, sig.digest, r, plant,
                     where=f"log {sig.path}", notes=sig.notes)


def check_log(t, u, y, name="log", digest="", r=None, plant=None, where=None,
              notes=()) -> Log:
    """A :class:`Log` of the arrays (t (N,), u, y, r (N, 2)), checked (module docstring).

    Rows are numbered from 1 (the first data row; a file's header and comments not counted).
    """
    from twinrotor.ident.bounded import check_sampling
    from twinrotor.model.plant import Plant

    plant = plant or Plant()
    where = where or f"log {name}"
    t = np.asarray(t, dtype=float).ravel()
    u, y = np.asarray(u, dtype=float), np.asarray(y, dtype=float)
    r = None if r is None else np.asarray(r, dtype=float)
    n = t.size
    if n == 0:
        raise TwinrotorInputError(f"{where}: empty (no data rows)")
    if n == 1:
        raise TwinrotorInputError(f"{where}: a single row; a log needs at least 2 samples")
    sig = np.column_stack([t, u, y] + ([r] if r is not None else []))
    names = list(_REQUIRED) + (["r_theta", "r_psi"] if r is not None else [])
    bad = ~np.isfinite(sig)
    if bad.any():
        rows_bad = np.flatnonzero(bad.any(axis=1))
        cols = [names[j] for j in np.flatnonzero(bad.any(axis=0))]
        raise TwinrotorInputError(f"{where}: NaN, infinite or non-numeric values in "
                                  f"{_rows_text(rows_bad)} (columns {', '.join(cols)})")
    step = np.diff(t)
    back = np.flatnonzero(step <= 0)
    if back.size:
        i = back[0]
        what = "repeats" if step[i] == 0 else "goes back"
        raise TwinrotorInputError(
            f"{where}: time {what} at {_rows_text(back + 1)} (the first: t = {t[i + 1]:.10g} s "
            f"after t = {t[i]:.10g} s in row {i + 1}); valid: strictly increasing time")
    dt = float(np.median(step))
    check_sampling(n, dt, where)  # enough samples, a period sim.dt can take
    gaps = np.flatnonzero(step > GAP * dt)
    if gaps.size:
        i = gaps[0]
        raise TwinrotorInputError(
            f"{where}: {gaps.size} gap(s) in time, the first from t = {t[i]:.10g} s to "
            f"{t[i + 1]:.10g} s (rows {i + 1}-{i + 2}, {step[i] / dt:.3g} sample periods of "
            f"{dt:.6g} s); valid: steps of at most {GAP:g} dt (samples lost cannot be replayed)")
    flags = []
    jitter = float(np.max(np.abs(step - dt)) / dt)
    if jitter <= _ROUNDING:  # printed times: the mean period, to the digits a period is given in
        dt = float(f"{(t[-1] - t[0]) / (n - 1):.12g}")
    grid = t[0] + dt * np.arange(n)
    if jitter > JITTER:
        i = int(np.argmax(np.abs(step - dt)))
        raise TwinrotorInputError(
            f"{where}: the sample period varies by {100 * jitter:.3g} % of dt = {dt:.6g} s (rows "
            f"{i + 1}-{i + 2}: a step of {step[i]:.6g} s); valid: a uniform period, jitter below "
            f"{100 * JITTER:g} % (resampled)")
    if jitter > _ROUNDING:
        u, y = _interp(grid, t, u), _interp(grid, t, y)
        r = None if r is None else _interp(grid, t, r)
        msg = (f"{where}: the sample period jitters by up to {100 * jitter:.3g} % of dt = "
               f"{dt:.6g} s: resampled linearly onto the uniform grid")
        warnings.warn(msg, stacklevel=2)
        flags.append(msg)
    theta, psi = y[:, 0], y[:, 1]
    degrees = float(np.max(np.abs(theta))) > math.pi / 2
    out = np.flatnonzero(np.abs(theta) > plant.theta_max + ANGLE_TOL)
    if out.size:
        i = out[0]
        hint = ("; it looks like degrees: convert to rad" if degrees else "")
        raise TwinrotorInputError(
            f"{where}: pitch outside the rig's range +/- {math.degrees(plant.theta_max):.4g} deg "
            f"(plant.theta_max) from row {i + 1} (t = {t[i]:.10g} s, theta = {theta[i]:.6g} rad) "
            f"on, in {out.size} rows{hint}")
    if float(np.max(np.abs(psi))) > 2 * math.pi:
        j = int(np.argmax(np.abs(psi)))
        msg = (f"{where}: psi reaches {psi[j]:.6g} rad = {psi[j] / (2 * math.pi):.3g} revolutions "
               f"at t = {t[j]:.10g} s: it looks like degrees (the log's angles are rad)")
        warnings.warn(msg, stacklevel=2)
        flags.append(msg)
    for k, (axis, lim) in enumerate((("u_theta", plant.u_p_max), ("u_psi", plant.u_y_max))):
        spans = _spans(np.abs(u[:, k]) >= lim * (1 - 1e-9))
        if spans:
            total = sum(b - a + 1 for a, b in spans)
            a, b = spans[0]
            msg = (f"{where}: {axis} sits at its limit +/- {lim:g} V in {len(spans)} stretch(es), "
                   f"{total} samples ({100 * total / n:.3g} %), the first from t = {grid[a]:.10g} "
                   f"to {grid[b]:.10g} s: the rotor may not follow what the log says")
            warnings.warn(msg, stacklevel=2)
            flags.append(msg)
    return Log(grid, np.ascontiguousarray(u), np.ascontiguousarray(y), str(name), digest,
               None if r is None else np.ascontiguousarray(r), tuple(flags), tuple(notes))


def parse_columns(text) -> dict:
    """``"t=time,theta=pitch"`` (the ``--columns`` option) as ``{"t": "time", "theta": "pitch"}``
    (:func:`twinrotor.logfile.parse_columns` with the names :data:`CANONICAL`)."""
    from twinrotor.logfile import parse_columns as parse

    return parse(text, CANONICAL)


# ------------------------------------------------------------------------------------------------
def _interp(grid, t, a):
    return np.column_stack([np.interp(grid, t, a[:, j]) for j in range(a.shape[1])])


def _spans(mask):
    """``[(first, last), ...]`` index ranges where ``mask`` is true."""
    if not mask.any():
        return []
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1
    return list(zip(starts.tolist(), ends.tolist()))


def _rows_text(idx) -> str:
    """Row numbers (1-based) of 0-based indices, the first few: ``rows 3, 7, 9 (of 12)``."""
    idx = [int(i) + 1 for i in idx]
    head = ", ".join(map(str, idx[:5]))
    return (f"row {head}" if len(idx) == 1 else
            f"rows {head}" + (f" and {len(idx) - 5} more" if len(idx) > 5 else ""))
