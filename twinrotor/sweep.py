"""Sweeps: many closed-loop scenarios through the compiled loop, results as a table.

A :class:`Sweep` is declared by *axes* (a parameter key and its values, as for
``twinrotor simulate --set``; the axis ``controller`` picks the scheme) and optional Monte-Carlo
draws of relative plant perturbations (``perturb.<field>`` uniform in +/- a spread). Its
scenarios are the Cartesian product of the axes (first axis outermost) times the draws
(innermost); scenario i is decoded from its index, so nothing is listed in memory.

:func:`run_sweep` evaluates the scenarios chunk by chunk with the compiled closed loop
(:mod:`twinrotor.codegen.loop`) on all cores, or on a Dask cluster, and returns a pandas
DataFrame: one row per scenario with its axis values and its metrics (SI units, angles in
radians: see :data:`twinrotor.metrics.METRIC_UNITS`; column names ``pitch_settling_time``,
...). With an output directory, each chunk is written as it finishes, atomically (a temporary
file renamed into place), and a rerun of the same sweep skips the chunks on disk; a directory
holding another sweep's results is refused, and left as it is.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import itertools
import json
import math
import os
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

from twinrotor.closed_loop import closed_loop
from twinrotor.components import load_plugin, loaded_plugins
from twinrotor.controllers.user import is_scheme_file, resolve_scheme
from twinrotor.errors import TwinrotorInputError
from twinrotor.metrics import column_units, metric_columns
from twinrotor.model.plant import PARAM_NAMES
from twinrotor.params import Config, param_table

__all__ = ["Sweep", "run_sweep", "run_chunk", "load_sweep_toml", "plot_sweep"]

_FORMATS = ("parquet", "csv")


@dataclasses.dataclass(frozen=True)
class Sweep:
    """A declared sweep.

    Parameters
    ----------
    axes : tuple of (key, tuple of values)
        ``("controller", ("pid", "pid-afc"))``, ``("disturbance.kind", ("sine", "pulse"))``,
        ``("disturbance.gain", (0.05, 0.1))``, ``("perturb.m_h", (-0.1, 0.0, 0.1))``, ... Any
        key of ``twinrotor simulate --list-params``, typed values (text is converted by the
        declared type). Controllers are registered names or Python files defining ``SCHEME``.
    base : mapping or tuple of (key, value)
        Overrides applied to every scenario before the axes.
    draws : int
        Monte-Carlo draws per axis combination (0: none).
    spread : tuple of (plant field, fraction)
        Each draw sets ``perturb.<field>`` uniform in [-fraction, +fraction].
    mc_seed : int
        Seed of the draws (draw j uses ``numpy.random.default_rng([mc_seed, j])``, the same for
        every axis combination: common random numbers).
    chunk_size : int
        Scenarios per chunk (the unit of resumption and of distribution).
    plugins : tuple of str
        Python files whose components the sweep uses (loaded on every worker); the files on the
        controller axis and every file loaded in this process are added by themselves.
    """

    axes: tuple = (("controller", ("pid-afc",)),)
    base: tuple = ()
    draws: int = 0
    spread: tuple = ()
    mc_seed: int = 0
    chunk_size: int = 200
    plugins: tuple = ()

    def __post_init__(self):
        for name in ("draws", "mc_seed", "chunk_size"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < (1 if name == "chunk_size" else 0):
                raise TwinrotorInputError(f"sweep {name} = {v!r}: must be an integer >= "
                                          f"{1 if name == 'chunk_size' else 0}")
        axes_in = tuple(self.axes)
        keys = [str(k) for k, _ in axes_in]
        if len(set(keys)) != len(keys):
            raise TwinrotorInputError(f"sweep axes repeat a key: {', '.join(keys)}")
        if "controller" not in keys:
            raise TwinrotorInputError("a sweep needs a controller axis (controller = [...])")
        plugins = [str(Path(p).expanduser().resolve()) for p in self.plugins]
        for path in plugins:
            load_plugin(path)
        # the components loaded in this process travel with the declaration (Dask workers load them)
        plugins += [p for p in loaded_plugins() if p not in plugins]
        axes = []
        for k, values in axes_in:
            k = str(k)
            values = tuple(_plain(x) for x in values)
            if not values:
                raise TwinrotorInputError(f"sweep axis {k} has no values: the sweep is empty")
            if k == "controller":
                for v in values:
                    resolve_scheme(v)  # a clear error for an unknown name or a broken file
                    if is_scheme_file(v) and str(Path(v).resolve()) not in plugins:
                        plugins.append(str(Path(v).resolve()))
            else:
                values = tuple(_convert(k, x) for x in values)
            if len(set(map(repr, values))) != len(values):
                raise TwinrotorInputError(f"sweep axis {k} repeats a value: {', '.join(map(str, values))}")
            axes.append((k, values))
        object.__setattr__(self, "axes", tuple(axes))
        object.__setattr__(self, "plugins", tuple(plugins))
        base = self.base.items() if isinstance(self.base, dict) else self.base
        pairs = []
        for item in base:
            if isinstance(item, str):
                if "=" not in item:
                    raise TwinrotorInputError(f"sweep base {item!r}: expected KEY=VALUE")
                item = item.split("=", 1)
            k, v = item
            pairs.append((str(k).strip(), _convert(str(k).strip(), _plain(v))))
        object.__setattr__(self, "base", tuple(pairs))
        spread = []
        for k, v in self.spread:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise TwinrotorInputError(f"spread {k} = {v!r}: must be a fraction in [0, 1)")
            spread.append((str(k), float(v)))
        object.__setattr__(self, "spread", tuple(spread))
        if self.draws and not self.spread:
            raise TwinrotorInputError("Monte-Carlo draws need a spread (e.g. spread m_h = 0.1)")
        for f, v in self.spread:
            if f not in PARAM_NAMES:
                raise TwinrotorInputError(f"unknown spread field {f!r}; valid: {', '.join(PARAM_NAMES)}")
            if not (math.isfinite(v) and 0 <= v < 1):
                raise TwinrotorInputError(f"spread {f} = {v}: must be a fraction in [0, 1)")
            if f"perturb.{f}" in keys:
                raise TwinrotorInputError(f"perturb.{f} is both an axis and a Monte-Carlo spread")
        self._validate()

    def _validate(self):
        """Every axis value, and every combination of the axes that can interact, is a valid
        configuration for every controller (so that a sweep never stops half way on bad input)."""
        base = self.base_config()
        axes = dict(self.axes)
        kinds = axes.get("disturbance.kind", (base.value("disturbance.kind"),))
        if "array" in kinds:
            raise TwinrotorInputError("disturbance.kind = array (a user signal) cannot be swept; "
                                      "use twinrotor simulate --disturbance-file, or sine, pulse, random")
        schemes = [resolve_scheme(v) for v in axes["controller"]]
        configs = []
        for key, values in self.axes:
            if key != "controller":
                configs += [base.with_overrides({key: v}) for v in values]
        # combinations: the seed cannot interact with anything, the others may (sim.dt and
        # sim.duration, disturbance.kind and random_hold, a scheme's gains, ...)
        rest = [(k, v) for k, v in self.axes if k not in ("controller", "disturbance.seed")
                and len(v) > 1]
        if len(rest) > 1 and math.prod(len(v) for _, v in rest) <= 200_000:
            configs += [base.with_overrides({k: x for (k, _), x in zip(rest, combo)})
                        for combo in itertools.product(*(v for _, v in rest))]
        for scheme in schemes:
            for cfg in configs or [base]:
                scheme.validate(cfg)

    # ----------------------------------------------------------------------------------------
    @property
    def n_scenarios(self) -> int:
        n = 1
        for _, values in self.axes:
            n *= len(values)
        return n * max(self.draws, 1)

    @property
    def n_chunks(self) -> int:
        return -(-self.n_scenarios // self.chunk_size)

    def base_config(self) -> Config:
        """The configuration every scenario starts from."""
        return Config().with_overrides(dict(self.base))

    def columns(self) -> list[str]:
        """The columns of the result table that describe the scenario (before the metrics)."""
        cols = ["scenario"] + [k for k, _ in self.axes]
        if self.draws:
            cols += ["draw"] + [f"perturb.{f}" for f, _ in self.spread]
        return cols

    def scenario(self, i: int):
        """(controller, overrides {key: typed value}, row of axis values) of scenario ``i``."""
        if not 0 <= i < self.n_scenarios:
            raise IndexError(i)
        draw = i % max(self.draws, 1)
        rest = i // max(self.draws, 1)
        idx = []
        for _, values in reversed(self.axes):
            idx.append(rest % len(values))
            rest //= len(values)
        idx.reverse()
        row = {"scenario": i}
        overrides = {}
        controller = None
        for (key, values), j in zip(self.axes, idx):
            v = values[j]
            row[key] = v
            if key == "controller":
                controller = v
            else:
                overrides[key] = v
        if self.draws:
            rng = np.random.default_rng([self.mc_seed, draw])
            row["draw"] = draw
            for f, spread in self.spread:
                v = float(rng.uniform(-spread, spread))
                row[f"perturb.{f}"] = v
                overrides[f"perturb.{f}"] = v
        return controller, overrides, row

    def to_dict(self) -> dict:
        """The declaration as plain JSON-able data (:meth:`from_dict` inverts it)."""
        return {"axes": [[k, list(v)] for k, v in self.axes], "base": [[k, v] for k, v in self.base],
                "draws": self.draws, "spread": [[k, v] for k, v in self.spread],
                "mc_seed": self.mc_seed, "chunk_size": self.chunk_size,
                "plugins": list(self.plugins)}

    @classmethod
    def from_dict(cls, d: dict) -> "Sweep":
        """The sweep of a :meth:`to_dict` declaration."""
        return cls(axes=tuple((k, tuple(v)) for k, v in d["axes"]),
                   base=tuple((k, v) for k, v in d.get("base", ())),
                   draws=int(d.get("draws", 0)), spread=tuple((k, v) for k, v in d.get("spread", ())),
                   mc_seed=int(d.get("mc_seed", 0)), chunk_size=int(d.get("chunk_size", 200)),
                   plugins=tuple(d.get("plugins", ())))

    def digest(self) -> str:
        """Identity of the sweep's results (declaration, package source, user files)."""
        text = json.dumps(self.to_dict(), sort_keys=True) + _code_identity()
        for p in self.plugins:
            text += hashlib.sha256(Path(p).read_bytes()).hexdigest()
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def load_sweep_toml(path) -> Sweep:
    """A sweep declared in TOML::

        [axes]
        controller = ["pid", "pid-afc"]
        "disturbance.kind" = ["sine", "pulse", "random"]
        "disturbance.gain" = [0.05, 0.1, 0.2]
        [base]
        "sim.duration" = 30
        [monte_carlo]
        draws = 100
        seed = 0
        spread = { m_h = 0.1, J_p = 0.2 }
        [sweep]
        chunk_size = 200
    """
    from twinrotor.model.plant import _toml_loads

    path = Path(path)
    try:
        data = _toml_loads(path.read_text())
    except OSError as exc:
        raise TwinrotorInputError(f"cannot read sweep file {path}: {exc.strerror}") from None
    except ValueError as exc:
        raise TwinrotorInputError(f"sweep file {path} is not valid TOML: {exc}") from None
    unknown = set(data) - {"axes", "base", "monte_carlo", "sweep"}
    if unknown:
        raise TwinrotorInputError(f"sweep file {path}: unknown table(s) {', '.join(sorted(unknown))}; "
                                  "valid: axes, base, monte_carlo, sweep")
    tables = {}
    for name in ("axes", "base", "monte_carlo", "sweep"):
        t = data.get(name, {})
        if not isinstance(t, dict):
            raise TwinrotorInputError(f"sweep file {path}: [{name}] must be a table")
        tables[name] = t
    axes, mc = tables["axes"], tables["monte_carlo"]
    for k, v in axes.items():
        if not isinstance(v, list):
            raise TwinrotorInputError(f"sweep file {path}: axis {k} must be a list of values")
    spread = mc.get("spread", {})
    if not isinstance(spread, dict):
        raise TwinrotorInputError(f"sweep file {path}: monte_carlo.spread must be a table "
                                  "of fractions, e.g. spread = { m_h = 0.1 }")
    unknown = set(mc) - {"draws", "seed", "spread"}
    if unknown:
        raise TwinrotorInputError(f"sweep file {path}: unknown monte_carlo key(s) "
                                  f"{', '.join(sorted(unknown))}; valid: draws, seed, spread")
    try:
        return Sweep(axes=tuple((k, tuple(v)) for k, v in axes.items()),
                     base=tuple(tables["base"].items()),
                     draws=mc.get("draws", 0), spread=tuple(spread.items()),
                     mc_seed=mc.get("seed", 0),
                     chunk_size=tables["sweep"].get("chunk_size", 200))
    except TwinrotorInputError as exc:
        raise TwinrotorInputError(f"sweep file {path}: {exc}") from None


def run_sweep(sweep: Sweep, out=None, workers: int | None = None, scheduler: str | None = None,
              backend: str = "c", fmt: str = "parquet", progress: bool | None = None) -> pd.DataFrame:
    """Run ``sweep``; return the result table (one row per scenario).

    Parameters
    ----------
    out : path, optional
        Directory for the chunk files and ``results.<fmt>``; finished chunks found there are
        reused (resume).
    workers : int, optional
        Threads of the compiled loop (default: all cores).
    scheduler : str, optional
        Address of a Dask scheduler: the chunks run on its workers, each building or loading the
        compiled loop from its own cache.
    backend : {"c", "vm"}
        Compiled C (default) or the CasADi virtual machine.
    progress : bool, optional
        A progress bar; default: when standard error is a terminal.
    """
    if fmt not in _FORMATS:
        raise TwinrotorInputError(f"unknown format {fmt!r}; valid: {', '.join(_FORMATS)}")
    if workers is not None and workers < 1:
        raise TwinrotorInputError(f"workers = {workers}: must be at least 1")
    store = _Store(Path(out), sweep, fmt) if out is not None else None
    todo = [c for c in range(sweep.n_chunks) if store is None or not store.has(c)]
    frames = {} if store is None else None
    if progress is None:
        progress = sys.stderr.isatty()
    from tqdm import tqdm

    bar = tqdm(total=sweep.n_chunks, initial=sweep.n_chunks - len(todo), unit="chunk",
               disable=not progress, desc="sweep")
    spec = sweep.to_dict()

    def done(c, df):
        if store is not None:
            store.write(c, df)
        else:
            frames[c] = df
        bar.update(1)

    try:
        if scheduler:
            _run_dask(scheduler, spec, todo, backend, done)
        else:
            for c in todo:
                done(c, run_chunk(spec, c, backend=backend, threads=workers))
    finally:
        bar.close()
    if store is not None:
        return store.collect()
    parts = [frames[c] for c in sorted(frames)]
    return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame(columns=sweep.columns())


def run_chunk(spec: dict, chunk: int, backend: str = "c", threads: int | None = None) -> pd.DataFrame:
    """Evaluate chunk ``chunk`` of the sweep ``spec`` (:meth:`Sweep.to_dict`) into a DataFrame.

    A plain function of picklable arguments, so that Dask workers can run it.
    """
    from twinrotor.codegen.loop import compiled_loop

    sweep = _sweep_of(json.dumps(spec, sort_keys=True))
    base = sweep.base_config()
    lo = chunk * sweep.chunk_size
    hi = min(lo + sweep.chunk_size, sweep.n_scenarios)
    rows, groups = [], {}
    for i in range(lo, hi):
        controller, overrides, row = sweep.scenario(i)
        cfg = base.with_overrides(overrides)
        loop = closed_loop(controller, cfg)
        groups.setdefault(loop, []).append((len(rows), loop.vector(cfg)))
        rows.append(row)
    metrics = [None] * len(rows)
    for loop, items in groups.items():
        P = np.array([p for _, p in items])
        Z = compiled_loop(loop, backend).run(P, threads)
        for (j, p), z in zip(items, Z):
            metrics[j] = loop.metrics_of(z, p)
    out = [dict(row, **m) for row, m in zip(rows, metrics)]
    return pd.DataFrame(out, columns=sweep.columns() + list(metric_columns()))


def plot_sweep(df: pd.DataFrame, metric: str, axis: str, path, title=None):
    """Draw ``metric`` (a result column) against ``axis`` (a swept key), one line per controller
    (mean over the other axes, with the min-max range shaded)."""
    from twinrotor.plots import _save, plt

    cols = metric_columns()
    if metric not in cols:
        raise TwinrotorInputError(f"unknown metric {metric!r}; valid: {', '.join(cols)}")
    if axis not in df.columns or axis in cols:
        raise TwinrotorInputError(f"unknown axis {axis!r}; valid: "
                                  + ", ".join(c for c in df.columns if c not in cols))
    fig, ax = plt.subplots(figsize=(7, 4.5))
    numeric = pd.api.types.is_numeric_dtype(df[axis])
    for ctrl, g in df.groupby("controller", sort=False):
        s = g.groupby(axis, sort=True)[metric].agg(["mean", "min", "max"])
        x = s.index.values if numeric else np.arange(len(s))
        ax.plot(x, s["mean"], marker="o", label=str(ctrl).upper())
        ax.fill_between(x, s["min"], s["max"], alpha=0.15)
        if not numeric:
            ax.set_xticks(x, [str(v) for v in s.index])
    unit = column_units()[metric]
    ax.set_xlabel(f"{axis} [{_unit_of(axis)}]")
    ax.set_ylabel(f"{metric} [{unit}]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    return _save(fig, path)


# ------------------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def _code_identity() -> str:
    """A hash of the package's source: results computed by other code are another sweep."""
    import twinrotor

    h = hashlib.sha256(twinrotor.__version__.encode())
    root = Path(twinrotor.__file__).parent
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


@functools.lru_cache(maxsize=8)
def _sweep_of(spec_json: str) -> Sweep:
    """The Sweep of a declaration, validated once per process (not once per chunk)."""
    return Sweep.from_dict(json.loads(spec_json))


def _unit_of(key):
    for k, _, unit, _ in param_table():
        if k == key:
            return unit
    return "-"


def _plain(v):
    """A Python builtin for a numpy scalar (so declarations serialise and compare exactly)."""
    if isinstance(v, np.generic):
        return v.item()
    return v


def _convert(key, v):
    """The typed value of an axis or base value of ``key`` (refused with the key named)."""
    group, _, name = key.partition(".")
    if group in ("plant", "perturb"):
        if name not in PARAM_NAMES:
            raise TwinrotorInputError(f"unknown key {key!r}; valid: "
                                      + ", ".join(f"{group}.{n}" for n in PARAM_NAMES))
        try:
            return float(v)
        except (TypeError, ValueError):
            raise TwinrotorInputError(f"{key} = {v!r}: not a number") from None
    from twinrotor.params import _param

    p = _param(key)  # names the key and the valid ones
    v = p.convert(v)
    p.validate(v)
    return v


def _run_dask(address, spec, todo, backend, done):
    try:
        from dask.distributed import Client, as_completed
    except ImportError:  # pragma: no cover - dask is a dependency
        raise TwinrotorInputError("--scheduler needs dask[distributed]") from None
    try:
        client = Client(address, timeout="10s")
    except (OSError, TimeoutError) as exc:
        raise TwinrotorInputError(f"cannot reach the Dask scheduler at {address}: {exc}") from None
    try:
        futures = {client.submit(run_chunk, spec, c, backend, 1, pure=False): c for c in todo}
        for fut in as_completed(futures):
            done(futures[fut], fut.result())
    finally:
        client.close()


class _Store:
    """A sweep's directory: ``sweep.json``, ``chunks/chunk-NNNNNN.<fmt>``, ``results.<fmt>``."""

    def __init__(self, root: Path, sweep: Sweep, fmt: str):
        self.root, self.sweep, self.fmt = root, sweep, fmt
        try:
            (root / "chunks").mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise TwinrotorInputError(f"cannot create output directory {root}: {exc.strerror}") from None
        if not os.access(root / "chunks", os.W_OK):
            raise TwinrotorInputError(f"output directory {root} is not writable")
        meta = root / "sweep.json"
        decl = {"digest": sweep.digest(), "format": fmt, "n_scenarios": sweep.n_scenarios,
                "sweep": sweep.to_dict()}
        if meta.exists():
            try:
                old = json.loads(meta.read_text())
            except ValueError:
                raise TwinrotorInputError(f"{meta} is not a sweep declaration; use another --out") from None
            if old.get("digest") != decl["digest"] or old.get("format") != fmt:
                raise TwinrotorInputError(
                    f"{root} holds partial results of a different sweep (digest "
                    f"{old.get('digest')}, format {old.get('format')}; this sweep: "
                    f"{decl['digest']}, {fmt}): its files are kept; use another --out or remove it")
        else:
            _atomic_write_text(meta, json.dumps(decl, indent=2))

    def path(self, chunk):
        return self.root / "chunks" / f"chunk-{chunk:06d}.{self.fmt}"

    def has(self, chunk):
        return self.path(chunk).exists()

    def write(self, chunk, df):
        _write_table(df, self.path(chunk), self.fmt)

    def collect(self):
        parts = [_read_table(self.path(c), self.fmt) for c in range(self.sweep.n_chunks)]
        df = pd.concat(parts, ignore_index=True)
        _write_table(df, self.root / f"results.{self.fmt}", self.fmt)
        return df


def _write_table(df, target: Path, fmt):
    """Write ``df`` to ``target`` atomically: a temporary file in the same directory, renamed."""
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", dir=target.parent)
    os.close(fd)
    try:
        if fmt == "parquet":
            df.to_parquet(tmp, index=False)
        else:
            df.to_csv(tmp, index=False)
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; results are for everyone who can read DIR
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _read_table(path, fmt):
    return pd.read_parquet(path) if fmt == "parquet" else pd.read_csv(path)


def _atomic_write_text(path: Path, text: str):
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", dir=path.parent)
    with os.fdopen(fd, "w") as fh:
        fh.write(text)
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)
