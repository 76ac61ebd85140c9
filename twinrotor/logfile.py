"""Files of logged signals -- CSV, Parquet, MATLAB ``.mat`` -- opened, decoded and named in one
place, their units honoured.

Every command that reads a log goes through :func:`read_signals`: ``identify`` and ``replay``
(:func:`twinrotor.ident.logs.read_logs`), ``animate`` (:func:`twinrotor.viz.animate.read_run`)
and ``simulate --reference-file`` (:func:`twinrotor.references.read_reference_file`). Opening and
decoding a file happens in :func:`_decode` alone, within bounds: a CSV must be whole
(:mod:`twinrotor.trailer`: its trailer, or a foreign file's complete last row) and its rows within
the work limit (:func:`twinrotor.limits.log_work`) before it is parsed; ``.mat`` and Parquet
files are sized from their headers and decoded by :mod:`twinrotor.bounded`.

Formats (by suffix)
    **CSV** (``.csv``, ``.txt``): ``#`` lines at the head are the file's comments (its
    provenance, :attr:`Signals.header`), then one header line naming the columns, then one row
    per sample. **Parquet** (``.parquet``, ``.pq``): named columns. **MATLAB .mat** (v4, v5
    compressed or not, v7.3) as QUARC's *To File* block writes it: one numeric matrix whose rows are the signals, named by
    ``rows`` (``--rows``; default :data:`DEFAULT_ROWS`, time first).

Names
    A column is found by its name in the file, without the unit (``theta [rad]`` is
    ``theta``), or by the name ``columns`` maps it to: ``{"t": "time", "theta": "pitch"}``
    (``--columns t=time,theta=pitch``). Where the caller accepts several names for one signal
    (``aliases``: ``theta_meas`` before ``theta`` in a log), the first present is taken.

Units
    A unit in brackets after a column's name (``theta [deg]``, ``t [ms]``), in ``columns``
    (``--columns theta=pitch[deg]``) or in ``rows`` (``--rows t[ms],u_theta,...``) is honoured:
    the values are converted to SI (:data:`UNITS`: deg to rad, ms to s, deg/s to rad/s, mV to
    V, ...), and the conversions are stated in one line (:attr:`Signals.notes`). A signal the
    caller needs in a given quantity (time, angle, voltage: ``kinds``) with a unit of another
    quantity or one that is not known is refused, naming the valid units; other columns keep a
    unit that is not in the table, unconverted.

    A time column without a unit is seconds, unless its sample period says otherwise
    (``detect_ms``, for logs sampled at a fixed rate): a median step from :data:`MS_STEPS`
    (0.1 to 50) would be a log at 0.02 to 10 Hz in seconds, too slow for a rig, and is a log at
    20 Hz to 10 kHz in milliseconds: it is read as ms and said so; a step between 0.05 and 0.1 is
    refused as ambiguous, one above 50 as neither (declare the unit: ``t [s]``, ``t [ms]``).

What cannot be read is refused in one line (:class:`~twinrotor.errors.TwinrotorInputError`)
naming the file and what is valid: a missing file, an unknown format, a file that does not
parse, a missing column (with the columns the file has).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import re
from pathlib import Path

import numpy as np

from twinrotor.errors import TwinrotorInputError

__all__ = ["Signals", "read_signals", "parse_columns", "split_unit", "UNITS", "KIND_UNITS",
           "DEFAULT_ROWS", "MS_STEPS", "SUFFIXES", "is_number"]

#: ``{unit: (quantity, factor to SI, SI unit)}`` of the units honoured (synonyms included).
UNITS = {
    "s": ("time", 1.0, "s"), "sec": ("time", 1.0, "s"), "ms": ("time", 1e-3, "s"),
    "us": ("time", 1e-6, "s"), "\u00b5s": ("time", 1e-6, "s"),
    "rad": ("angle", 1.0, "rad"), "deg": ("angle", math.pi / 180.0, "rad"),
    "mrad": ("angle", 1e-3, "rad"),
    "rad/s": ("rate", 1.0, "rad/s"), "deg/s": ("rate", math.pi / 180.0, "rad/s"),
    "rad/s^2": ("acceleration", 1.0, "rad/s^2"),
    "deg/s^2": ("acceleration", math.pi / 180.0, "rad/s^2"),
    "rad/s^3": ("jerk", 1.0, "rad/s^3"), "deg/s^3": ("jerk", math.pi / 180.0, "rad/s^3"),
    "V": ("voltage", 1.0, "V"), "mV": ("voltage", 1e-3, "V"),
}
_SYNONYMS = {"second": "s", "seconds": "s", "degree": "deg", "degrees": "deg", "radian": "rad",
             "radians": "rad", "v": "V", "volt": "V", "volts": "V", "msec": "ms"}
#: The units each quantity may be given in.
KIND_UNITS = {kind: tuple(u for u, (k, _, _) in UNITS.items() if k == kind)
              for kind in ("time", "angle", "rate", "voltage")}
#: The row order of a QUARC .mat log (To File block: time first, then the signals).
DEFAULT_ROWS = ("t", "u_theta", "u_psi", "theta", "psi")
#: An undeclared time column whose median step lies in this range (inclusive) is milliseconds.
MS_STEPS = (0.1, 50.0)
#: The formats by suffix.
SUFFIXES = {".csv": "csv", ".txt": "csv", ".parquet": "parquet", ".pq": "parquet", ".mat": "mat"}
#: Characters of the comment lines (``#``) at the head of a CSV at most (a run's provenance).
_CSV_COMMENTS = 1 << 20


@dataclasses.dataclass(frozen=True)
class Signals:
    """The columns of one log file, named and in SI units (module docstring).

    Attributes
    ----------
    name : str
        The file's name (for messages and reports).
    path : Path
    digest : str
        sha256 of the file's bytes.
    header : tuple of str
        A CSV's comment lines at its head, without their ``#``.
    data : dict
        ``{name: ndarray (N,)}`` of every column, in SI units where the unit is known; the
        signals the caller asked for under their canonical names.
    units : dict
        ``{name: unit}`` after conversion (``"-"`` where the file gives none).
    notes : tuple of str
        One line stating the conversions made (empty when there were none).
    """

    name: str
    path: Path
    digest: str
    header: tuple
    data: dict
    units: dict
    notes: tuple = ()

    def __getitem__(self, key):
        return self.data[key]

    def __contains__(self, key):
        return key in self.data


def read_signals(path, columns=None, rows=None, need=(), optional=(), aliases=None, kinds=None,
                 detect_ms=False, what="log", time="t", default_rows=DEFAULT_ROWS,
                 keep_all: bool = True) -> Signals:
    """The columns of the file ``path`` (module docstring).

    Parameters
    ----------
    path : path
        A ``.csv``, ``.txt``, ``.parquet``, ``.pq`` or ``.mat`` file.
    columns : mapping, optional
        ``{name: column in the file}`` (a column may carry its unit: ``"pitch [deg]"``); the
        names must be among ``need`` and ``optional``.
    rows : sequence of str, optional
        The row names of a .mat matrix, each with an optional unit (default ``default_rows``).
    need, optional : sequence of str
        The signals the caller needs and those it takes when present.
    aliases : mapping, optional
        ``{name: (file names, first preferred)}``.
    kinds : mapping, optional
        ``{name: quantity}`` ("time", "angle", "voltage", "rate") of the needed and optional
        signals: their units must be of that quantity.
    detect_ms : bool
        Read an undeclared time column in ms when its sample period says so.
    what : str
        What the file is, for messages ("log", "run log", "reference file").
    time : str
        The name of the time column.
    keep_all : bool
        Keep every column (False: only the signals asked for are decoded from a Parquet file,
        and :attr:`Signals.data` holds only them).
    default_rows : sequence of str
        The rows of a .mat matrix when ``rows`` is not given (:data:`DEFAULT_ROWS`).

    Returns
    -------
    Signals

    Raises
    ------
    TwinrotorInputError
        What cannot be read (module docstring), in one line.
    """
    path = Path(path)
    where = f"{what} {path}"
    wanted = tuple(need) + tuple(n for n in optional if n not in need)
    aliases = {k: tuple(v) for k, v in (aliases or {}).items()}
    kinds = dict(kinds or {})
    columns = {k: split_unit(v) for k, v in (columns or {}).items()}
    for k in columns:
        if k not in wanted:
            raise TwinrotorInputError(f"{where}: --columns: unknown name {k!r}; valid: "
                                      f"{', '.join(wanted)}")
    if not path.is_file():
        raise TwinrotorInputError(f"{where}: no such file")
    fmt = SUFFIXES.get(path.suffix.lower())
    if fmt is None:
        raise TwinrotorInputError(f"{where}: unknown format {path.suffix or '(no suffix)'!r}; "
                                  "valid: .csv, .parquet, .mat")
    if fmt == "mat" and columns:
        raise TwinrotorInputError(f"{where}: --columns maps CSV and Parquet columns; a .mat "
                                  "matrix is described by --rows")
    if fmt != "mat" and rows:
        raise TwinrotorInputError(f"{where}: --rows describes a .mat matrix; a table names its "
                                  "columns (--columns)")
    if fmt == "mat":
        rows = [split_unit(r) for r in (rows or default_rows)]
        names = [n for n, _ in rows]
        unknown = [n for n in names if wanted and n not in wanted]
        if unknown or len(set(names)) != len(names) or any(n not in names for n in need):
            extra = [n for n in optional if n not in need]
            raise TwinrotorInputError(
                f"--rows {','.join(names)}: expected each of {', '.join(need)} once"
                + (f" (optionally {', '.join(extra)})" if extra else "")
                + (f"; unknown {', '.join(unknown)}" if unknown else ""))
    want = None  # a Parquet file's columns read: what the caller can use, when it says
    if wanted and not keep_all:
        want = set(wanted) | {a for v in aliases.values() for a in v} | {c for c, _ in
                                                                         columns.values()}
    header, raw = _decode(path, fmt, len(rows) if fmt == "mat" else None, where, want)
    if fmt == "mat":
        table = [(n, u, values) for (n, u), (_, values) in zip(rows, raw)]
    else:
        table = [split_unit(str(c)) + (values,) for c, values in raw]
        if table and all(is_number(n) for n, _, _ in table):
            raise TwinrotorInputError(f"{where}: no header line: the first line must name the "
                                      f"columns ({', '.join(need) or 'the signals'})")
    by_name = {}
    for i, (n, u, _) in enumerate(table):
        by_name.setdefault(n, i)
    picked = {}  # canonical name -> (index in table, unit override)
    for key in wanted:
        if key in columns:
            col, unit = columns[key]
            if col not in by_name:
                raise TwinrotorInputError(
                    f"{where}: --columns {key}={col}: no column {col!r} (it has "
                    f"{_listing(table)})")
            picked[key] = (by_name[col], unit)
            continue
        hit = next((by_name[a] for a in aliases.get(key, (key,)) if a in by_name), None)
        if hit is not None:
            picked[key] = (hit, None)
    missing = [k for k in need if k not in picked]
    if missing:
        si = {k: KIND_UNITS[kinds[k]][0] for k in missing if k in kinds}
        want = ", ".join(f"{k} [{si[k]}]" if k in si else k for k in missing)
        raise TwinrotorInputError(
            f"{where}: no column {want}; valid: a header naming {', '.join(need)}, or --columns "
            f"NAME=COLUMN (it has {_listing(table) or 'no columns'})")
    data, units, converted = {}, {}, []
    taken = {i for i, _ in picked.values()}
    for i, (n, u, values) in enumerate(table):  # the other columns under their own names
        if keep_all and i not in taken and n not in data and n not in picked:
            v, unit, _ = _to_si(values, u, None, n, where)
            data[n], units[n] = v, unit
    for key, (i, unit) in picked.items():
        n, u, values = table[i]
        unit = unit if unit is not None else u
        v, si, said = _to_si(values, unit, kinds.get(key), key, where)
        data[key], units[key] = v, si
        if said:
            converted.append((key, said))
    notes = []
    if time in data and units.get(time) == "-" and detect_ms:
        data[time], note = _detect_ms(data[time], time, where)
        if note:
            units[time] = "s"
            notes.append(note)
    if converted:
        groups = {}
        for key, said in converted:
            groups.setdefault(said, []).append(key)
        notes.insert(0, f"{where}: units converted to SI: " + "; ".join(
            f"{', '.join(keys)} {said}" for said, keys in groups.items()))
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    return Signals(path.name, path, digest, tuple(header), data, units, tuple(notes))


def parse_columns(text, valid=None) -> dict:
    """``"t=time,theta=pitch[deg]"`` (the ``--columns`` option) as ``{"t": "time", "theta":
    "pitch[deg]"}``; ``valid`` the names it may map (refused otherwise, with the list)."""
    out = {}
    for item in str(text).split(","):
        if not item.strip():
            continue
        key, sep, value = item.partition("=")
        key, value = key.strip(), value.strip()
        if not sep or not key or not value:
            raise TwinrotorInputError(f"--columns {text!r}: expected NAME=COLUMN,..."
                                      + (f" (names: {', '.join(valid)})" if valid else ""))
        if valid is not None and key not in valid:
            raise TwinrotorInputError(f"--columns: unknown name {key!r}; valid: "
                                      f"{', '.join(valid)}")
        out[key] = value
    return out


def split_unit(text) -> tuple:
    """``"theta [deg]"`` as ``("theta", "deg")``; ``"theta"`` as ``("theta", None)``. Brackets
    or parentheses: ``t (ms)``, ``t[ms]``."""
    text = str(text).strip()
    m = re.fullmatch(r"(.*?)\s*[\[(]\s*([^\[\]()]*?)\s*[\])]", text)
    if m and m.group(1):
        return m.group(1).strip(), m.group(2)
    return text, None


# ------------------------------------------------------------------------------------------------
def _decode(path, fmt, n_rows, where, wanted=None):
    """``(header lines, [(column name, float array), ...])`` of the file: the one place a log
    file is opened and decoded, within bounds -- a CSV whole (:func:`twinrotor.trailer.
    check_csv`) and its rows counted against the work limit before it is parsed; a Parquet file's
    ``wanted`` columns only and a ``.mat`` matrix sized from its header (:mod:`twinrotor.
    bounded`). A cell that is not a number becomes NaN, which the caller's check refuses with its
    row."""
    from twinrotor.limits import check_csv_file, log_work

    if fmt == "csv":
        import pandas as pd

        from twinrotor.trailer import check_csv

        check_csv_file(path, where)
        try:
            whole = check_csv(path, where)  # its trailer, or a foreign file's complete last row
        except OSError as exc:
            raise TwinrotorInputError(f"{where}: cannot read it: {exc.strerror}") from None
        log_work(where, whole.rows if whole.rows is not None else _lines(path))  # before parsing
        header = []
        try:
            with open(path, encoding="utf-8") as fh:
                used = 0
                line = fh.readline(_CSV_COMMENTS)
                while line.startswith("#") and used < _CSV_COMMENTS:
                    header.append(line[1:].strip())
                    used += len(line)
                    line = fh.readline(_CSV_COMMENTS)
            df = pd.read_csv(path, comment="#", skipinitialspace=True)
        except pd.errors.EmptyDataError:
            raise TwinrotorInputError(f"{where}: empty (no header, no data rows)") from None
        except UnicodeDecodeError:
            raise TwinrotorInputError(f"{where}: not a UTF-8 text file") from None
        except (OSError, ValueError, pd.errors.ParserError) as exc:
            raise TwinrotorInputError(f"{where}: not a readable CSV: "
                                      f"{' '.join(str(exc).split())}") from None
        return header, [(c, pd.to_numeric(df[c], errors="coerce").to_numpy(float))
                        for c in df.columns]
    if fmt == "parquet":
        import pandas as pd

        from twinrotor.bounded import parquet_columns, read_parquet

        names = parquet_columns(path, where)
        use = [c for c in names if wanted is None or c in wanted
               or split_unit(str(c))[0] in wanted]
        df = read_parquet(path, where, use)
        return [], [(c, pd.to_numeric(df[c], errors="coerce").to_numpy(float))
                    for c in df.columns]
    from twinrotor.bounded import read_mat

    arrays = read_mat(path, where)  # sized from its headers, streamed, complex refused
    arrays = {k: v for k, v in arrays.items() if isinstance(v, np.ndarray) and v.ndim == 2}
    if len(arrays) != 1:
        raise TwinrotorInputError(
            f"{where}: expected one numeric matrix (QUARC To File: one row per signal, time "
            f"first), found {len(arrays)}{': ' + ', '.join(arrays) if arrays else ''}")
    (var, m), = arrays.items()
    if m.shape[0] != n_rows:
        raise TwinrotorInputError(
            f"{where}: matrix {var!r} has {m.shape[0]} rows (shape {m.shape}); --rows names "
            f"{n_rows} (time first, one row per signal)")
    m = np.asarray(m, float)
    return [], [(str(i), m[i]) for i in range(n_rows)]


def _lines(path) -> int:
    """Newlines in the file ``path`` (an upper bound of a CSV's rows), a block at a time."""
    n = 0
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            n += block.count(b"\n")
    return n


def _to_si(values, unit, kind, name, where):
    """``(values in SI, SI unit, what was converted or "")``; a unit of the wrong quantity or
    unknown for a signal of a known ``kind`` is refused."""
    if unit is None or unit == "" or unit == "-":
        return values, "-", ""
    key = unit if unit in UNITS else _SYNONYMS.get(unit.lower(), unit)
    if key not in UNITS:
        if kind is not None:
            raise TwinrotorInputError(f"{where}: {name} [{unit}]: unknown unit for a {kind}; "
                                      f"valid: {', '.join(KIND_UNITS[kind])}")
        return values, unit, ""
    k, factor, si = UNITS[key]
    if kind is not None and k != kind:
        raise TwinrotorInputError(f"{where}: {name} [{unit}] is a {k}, not a {kind}; valid: "
                                  f"{', '.join(KIND_UNITS[kind])}")
    if factor == 1.0:
        return values, si, ""
    return values * factor, si, f"{unit} -> {si}"


def _detect_ms(t, name, where):
    """The time column without a unit: ``(seconds, note)`` (module docstring)."""
    if t.size < 2 or not np.all(np.isfinite(t)):
        return t, ""  # the caller's check names the rows
    step = float(np.median(np.diff(t)))
    lo, hi = MS_STEPS
    if step <= 0.05 or step <= 0:
        return t, ""
    if step < lo * (1 - 1e-9):  # (printed times: 0.1 may step by 0.09999999999999998)
        raise TwinrotorInputError(
            f"{where}: {name} has no unit and steps of {step:.6g}: seconds ({1 / step:.3g} Hz) "
            f"or milliseconds ({1e3 / step:.3g} Hz)? declare it in the header: {name} [s] or "
            f"{name} [ms]")
    if step > hi * (1 + 1e-9):
        raise TwinrotorInputError(
            f"{where}: {name} has no unit and steps of {step:.6g}: neither seconds nor "
            f"milliseconds of a rig's log; declare its unit in the header ({name} [us], "
            f"{name} [ms], {name} [s])")
    return t * 1e-3, (f"{where}: {name} has no unit and steps of {step:.6g} (a {1 / step:.3g} "
                      f"Hz log in seconds): read as ms ({1e3 / step:.4g} Hz); declare {name} "
                      "[s] if it is seconds")


def _listing(table):
    names = [n if u is None else f"{n} [{u}]" for n, u, _ in table]
    return ", ".join(names[:12]) + (", ..." if len(names) > 12 else "")


def is_number(text) -> bool:
    """Whether ``text`` reads as a number (a data row's cell, not a header's name)."""
    try:
        float(text)
    except ValueError:
        return False
    return True
