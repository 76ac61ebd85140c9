"""Sweeps: many closed-loop scenarios through the compiled loop, results as a table.

A :class:`Sweep` is declared by *axes* (a parameter key and its values, as for
``twinrotor simulate --set``; the axis ``controller`` picks the scheme) and optional Monte-Carlo
draws of relative plant perturbations (``perturb.<field>`` uniform in +/- a spread). Its
scenarios are the Cartesian product of the axes (the controller outermost, then the others in
their order) times the draws (innermost); scenario i is decoded from its index, so nothing is
listed in memory. An axis of a scheme's own parameter (a key some registered scheme declares,
``pid.kp_pitch``, ``afc.inertia_scale``) applies only to the schemes that declare it: the others
run once for that axis, at the base value, the axis recorded as empty (NaN) in their rows, so a
scheme is never repeated identically nor drawn against a value it ignores. The keys of the
loop-wide groups (``sim``, ``plant``, ``perturb``, ``disturbance``, ``sensor``, ``actuator``,
``stops``, ``est``, ``metrics``: every group that no scheme declares) apply to every scheme.

:func:`run_sweep` evaluates the scenarios chunk by chunk with the compiled closed loop
(:mod:`twinrotor.codegen.loop`) on all cores (the loop of one chunk beside the Python of the
next and of the one before: each scenario's configuration and parameter row built from the
base's by what its overrides change, :class:`twinrotor.params.Variants`, and a chunk's metrics
finalised in array operations, :meth:`twinrotor.closed_loop.ClosedLoop.metrics_many`; the
profile of ``scripts/sweep_profile.py`` says where the rest goes), or on a Dask cluster
(``docs/cluster.md``), and returns a pandas
DataFrame: one row per scenario with its axis values and its metrics (the keys and units of
every run's record, :func:`twinrotor.metrics.column_units`; SI, angles in radians) and a
``warnings`` column (what the run's metrics show: saturation, chatter, pitch range, an axis
that did not settle; ``"; "``-separated, empty when none).

With an output directory the sweep owns it, under the rule of every command's output
(:mod:`twinrotor.outdir`: a marker, no foreign file, no symbolic link, ``force`` to write into
a directory with foreign files anyway): it must be new or empty, or hold this very sweep
(``sweep.json`` names it by its digest); another sweep's directory, or one holding files no
sweep wrote, is refused and left as it is. The controllers are built and the directory checked
before anything is written in it. A lock (``.lock``, never through a link) keeps a second run
out while one runs. Each chunk is written atomically (a temporary file renamed into place) with a
manifest written after it (the sweep's digest, the chunk's scenario ids, the file's SHA-256); a
rerun verifies every chunk against its manifest and its contents (readable, the right scenario
ids) and recomputes those that fail, so a copied, truncated or foreign chunk never enters the
results. The metric units and the base configuration's provenance
(:meth:`twinrotor.params.Config.provenance`) are stored in ``sweep.json`` and in the Parquet
files' metadata (keys ``twinrotor.units``, ``twinrotor.provenance``).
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
from pathlib import Path

import numpy as np
import pandas as pd

from twinrotor.cache import sha256_file
from twinrotor.closed_loop import closed_loop
from twinrotor.components import (
    DISTURBANCES, METRICS, PARAMS, SCHEMES, code_identity, generation, identity, load_plugin,
    loaded_plugins,
)
from twinrotor.controllers.user import is_scheme_file, resolve_scheme
from twinrotor.errors import TwinrotorInputError
from twinrotor.limits import DEFAULT_CHUNK_SIZE, Work, check_work, loads_json
from twinrotor.metrics import AXES, column_units, metric_columns
from twinrotor.model.plant import PARAM_NAMES
from twinrotor.outdir import OutputDir, atomic_path, write_text
from twinrotor.params import Config, param_table
from twinrotor.result import metric_findings_many
from twinrotor.trailer import append_trailer, check_csv

__all__ = ["Sweep", "run_sweep", "check_output", "check_sizes", "run_chunk", "load_sweep_toml",
           "plot_sweep", "sweep_figure", "scenario_warnings", "warnings_column"]

_FORMATS = ("parquet", "csv")
#: The names a sweep writes in its directory (:class:`twinrotor.outdir.OutputDir`).
_FILES = ("sweep.json", ".lock", "results.parquet", "results.csv", "chunks/chunk-*.parquet",
          "chunks/chunk-*.csv", "chunks/chunk-*.json")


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
        Scenarios per chunk (the unit of resumption and of distribution; default
        :data:`twinrotor.limits.DEFAULT_CHUNK_SIZE`). The compiled loop
        runs a chunk's scenarios in groups of the SIMD lanes (8 with AVX-512, 4 with AVX2): a
        multiple of 8 leaves no lane of a chunk's last group idle (250 scenarios run 32 groups
        for 31.25 groups' work).
    plugins : tuple of str
        Python files whose components the sweep uses (loaded on every worker); the files on the
        controller axis and every file loaded in this process are added by themselves.
    config : str
        The name of the configuration ``base`` came from (:attr:`twinrotor.params.Config.name`):
        it labels the results' provenance and is no part of the declaration or its digest.

    Examples
    --------
    >>> import twinrotor as tr
    >>> sweep = tr.Sweep(axes=(("controller", ("pid", "pid-afc")),
    ...                        ("disturbance.gain", (0.05, 0.1))),
    ...                  base={"sim.duration": 5.0}, draws=3, spread=(("m_h", 0.1),))
    >>> len(tr.run_sweep(sweep))    # 2 x 2 combinations x (3 draws)  # doctest: +SKIP
    12
    """

    axes: tuple = (("controller", ("pid-afc",)),)
    base: tuple = ()
    draws: int = 0
    spread: tuple = ()
    mc_seed: int = 0
    chunk_size: int = DEFAULT_CHUNK_SIZE
    plugins: tuple = ()
    config: str = dataclasses.field(default="default", compare=False)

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
            if isinstance(values, range):  # kept as a range: a million seeds cost nothing
                if not values:
                    raise TwinrotorInputError(f"sweep axis {k} has no values: the sweep is empty")
                for x in (values[0], values[-1]):
                    _convert(k, x)
                axes.append((k, values))
                continue
            values = tuple(_plain(x) for x in values)
            if not values:
                raise TwinrotorInputError(f"sweep axis {k} has no values: the sweep is empty")
            if k == "controller":
                values = tuple(_controller_value(v) for v in values)
                for v in values:
                    if is_scheme_file(v) and v not in plugins:
                        plugins.append(v)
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
        check_work(self.work(), hint="fewer scenarios (seeds, draws, axis values), a smaller "
                   "chunk_size or a shorter sim.duration")  # one chunk in memory at a time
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
        object.__setattr__(self, "_valid_at", generation())  # the components it was checked with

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
                # every value is valid on its own (checked above); its configuration is checked
                # whole for up to 10,000 values, else at both ends and the extremes
                if isinstance(values, range) or len(values) > 10_000:
                    numeric = all(isinstance(v, (int, float)) for v in values[:1000])
                    values = {values[0], values[-1]} | ({min(values), max(values)} if numeric else set())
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
        from twinrotor.components import REFERENCES
        from twinrotor.references import check_reference

        for cfg in configs or [base]:
            for k in ("ref.kind_pitch", "ref.kind_yaw"):
                if REFERENCES[cfg.value(k)].external:
                    raise TwinrotorInputError(f"{k} = {cfg.value(k)} (the user's samples) cannot be "
                                              "swept; use twinrotor simulate --reference-file, or a "
                                              "generator (steps, square, sine, chirp, trapezoid, "
                                              "min-jerk)")
            check_reference(cfg)

    # ----------------------------------------------------------------------------------------
    @property
    def n_scenarios(self) -> int:
        return self._layout[-1][3]

    def applies(self, controller, key: str) -> bool:
        """Whether the axis ``key`` changes the scheme ``controller`` (module docstring): a
        parameter it declares, or one of a loop-wide group."""
        group = key.partition(".")[0]
        own = {p.key for p in resolve_scheme(controller).params}
        return key in own or group not in _scheme_groups()

    @functools.cached_property
    def _layout(self):
        """Per controller value: (value, radices of the other axes (0 where the axis does not
        apply: one value, the base's), index of its first scenario, index after its last)."""
        out, lo = [], 0
        for c in dict(self.axes)["controller"]:
            radices = tuple(len(v) if self.applies(c, k) else 0
                            for k, v in self.axes if k != "controller")
            hi = lo + math.prod(max(r, 1) for r in radices) * max(self.draws, 1)
            out.append((c, radices, lo, hi))
            lo = hi
        return tuple(out)

    def work(self, held: int | None = None) -> Work:
        """The sweep's work (:mod:`twinrotor.limits`): every scenario at the longest
        ``sim.duration / sim.dt`` of its axes, ``held`` scenarios in memory at once (default one
        chunk)."""
        axes, base = dict(self.axes), self.base_config()
        longest = max(axes.get("sim.duration", (base.value("sim.duration"),)))
        shortest = min(axes.get("sim.dt", (base.value("sim.dt"),)))
        n = self.n_scenarios
        return Work("sweep", n, round(longest / shortest),
                    held=min(n, self.chunk_size) if held is None else held)

    def check_table(self) -> Work:
        """:meth:`work` with every scenario's row held (what :func:`run_sweep` returns), refused
        over the limit (:mod:`twinrotor.limits`)."""
        return check_work(self.work(held=self.n_scenarios),
                          hint="split the sweep, or fewer scenarios (seeds, draws, axis values)")

    @property
    def n_chunks(self) -> int:
        return -(-self.n_scenarios // self.chunk_size)

    def base_config(self) -> Config:
        """The configuration every scenario starts from (named :attr:`config`)."""
        return dataclasses.replace(Config().with_overrides(dict(self.base)), name=self.config)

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
        return next(self.scenarios(i, i + 1))

    def scenarios(self, lo: int, hi: int):
        """:meth:`scenario` of ``lo``, ``lo + 1``, ... ``hi - 1`` (an iterator)."""
        lo, hi = max(lo, 0), min(hi, self.n_scenarios)
        draws = max(self.draws, 1)
        drawn = {}  # draw -> its perturbations, in the order of self.spread
        for controller, radices, first, last in self._layout:
            if last <= lo or first >= hi:
                continue
            # the table shows the scheme's name, the declaration its file
            name = resolve_scheme(controller).name if is_scheme_file(controller) else controller
            for i in range(max(lo, first), min(hi, last)):
                draw, rest = (i - first) % draws, (i - first) // draws
                idx = []
                for r in reversed(radices):
                    idx.append(rest % max(r, 1))
                    rest //= max(r, 1)
                idx.reverse()
                row = {"scenario": i}
                overrides = {}
                others = iter(zip(radices, idx))
                for key, values in self.axes:
                    if key == "controller":
                        row[key] = name
                        continue
                    r, j = next(others)
                    if r == 0:  # an axis this scheme does not declare: the base value, as NaN
                        row[key] = math.nan
                        continue
                    row[key] = overrides[key] = values[j]
                if self.draws:
                    values = drawn.get(draw)
                    if values is None:
                        rng = np.random.default_rng([self.mc_seed, draw])
                        values = drawn[draw] = [float(rng.uniform(-spread, spread))
                                                for _, spread in self.spread]
                    row["draw"] = draw
                    for (f, _), v in zip(self.spread, values):
                        row[f"perturb.{f}"] = overrides[f"perturb.{f}"] = v
                yield controller, overrides, row

    def to_dict(self) -> dict:
        """The declaration as plain JSON-able data (:meth:`from_dict` inverts it)."""
        axes = [[k, {"range": [v.start, v.stop, v.step]} if isinstance(v, range) else list(v)]
                for k, v in self.axes]
        return {"axes": axes, "base": [[k, v] for k, v in self.base],
                "draws": self.draws, "spread": [[k, v] for k, v in self.spread],
                "mc_seed": self.mc_seed, "chunk_size": self.chunk_size,
                "plugins": list(self.plugins)}

    @classmethod
    def from_dict(cls, d: dict) -> "Sweep":
        """The sweep of a :meth:`to_dict` declaration."""
        return cls(axes=tuple((k, range(*v["range"]) if isinstance(v, dict) else tuple(v))
                              for k, v in d["axes"]),
                   base=tuple((k, v) for k, v in d.get("base", ())),
                   draws=int(d.get("draws", 0)), spread=tuple((k, v) for k, v in d.get("spread", ())),
                   mc_seed=int(d.get("mc_seed", 0)),
                   chunk_size=int(d.get("chunk_size", DEFAULT_CHUNK_SIZE)),
                   plugins=tuple(d.get("plugins", ())))

    def digest(self) -> str:
        """Identity of the sweep's results: the declaration, the package's source, the user files
        and the code of every component the loops contain (the schemes on the controller axis,
        every registered disturbance and metric)."""
        text = json.dumps(self.to_dict(), sort_keys=True) + code_identity()
        for p in self.plugins:
            text += hashlib.sha256(Path(p).read_bytes()).hexdigest()
        comps = [resolve_scheme(v) for v in dict(self.axes)["controller"]]
        for c in comps + list(DISTURBANCES) + list(METRICS):
            text += identity(c)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def load_sweep_toml(path) -> Sweep:
    """Read a sweep declared in TOML.

    Parameters
    ----------
    path : str or path
        The TOML file: ``[axes]`` (key = list of values), ``[base]`` (key = value),
        ``[monte_carlo]`` (``draws``, ``seed``, ``spread``), ``[sweep]`` (``chunk_size``).

    Returns
    -------
    Sweep
        The declared sweep, its keys and values checked.

    Raises
    ------
    TwinrotorInputError
        An unknown table, key or value, naming it.

    Examples
    --------
    A file such as::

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
        chunk_size = 400

    is read and run by

    >>> import twinrotor as tr
    >>> df = tr.run_sweep(tr.load_sweep_toml("scripts/example_sweep.toml"))   # doctest: +SKIP
    """
    from twinrotor.model.plant import read_toml

    path = Path(path)
    data = read_toml(path, "sweep file")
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
    unknown = set(tables["sweep"]) - {"chunk_size", "plugins"}
    if unknown:
        raise TwinrotorInputError(f"sweep file {path}: unknown [sweep] key(s) "
                                  f"{', '.join(sorted(unknown))}; valid: chunk_size, plugins")
    plugins = tables["sweep"].get("plugins", [])
    if not (isinstance(plugins, list) and all(isinstance(p, str) for p in plugins)):
        raise TwinrotorInputError(f"sweep file {path}: [sweep] plugins must be a list of file names")
    try:
        return Sweep(axes=tuple((k, tuple(v)) for k, v in axes.items()),
                     base=tuple(tables["base"].items()),
                     draws=mc.get("draws", 0), spread=tuple(spread.items()),
                     mc_seed=mc.get("seed", 0),
                     chunk_size=tables["sweep"].get("chunk_size", DEFAULT_CHUNK_SIZE),
                     plugins=tuple(str((path.parent / p)) for p in plugins))
    except TwinrotorInputError as exc:
        raise TwinrotorInputError(f"sweep file {path}: {exc}") from None


def run_sweep(sweep: Sweep, *, out=None, workers: int | None = None,
              scheduler: str | None = None, backend: str = "c", fmt: str = "parquet",
              progress: bool | None = None, scheduler_timeout: float = 60.0,
              force: bool = False) -> pd.DataFrame:
    """Run a sweep through the compiled loop and return its result table.

    Parameters
    ----------
    sweep : Sweep
        The declared sweep (axes, base overrides, Monte-Carlo draws).
    out : path, optional
        Directory for the chunk files and ``results.<fmt>``; finished chunks found there are
        reused (resume).
    workers : int, optional
        Threads of the compiled loop (default: all cores).
    scheduler : str, optional
        Address of a Dask scheduler: the chunks run on its workers, each building or loading the
        compiled loop from its own cache.
    backend : {"c", "vm"}, default "c"
        Compiled C or the CasADi virtual machine.
    fmt : {"parquet", "csv"}, default "parquet"
        Format of the files in ``out``.
    progress : bool, optional
        A progress bar; default: when standard error is a terminal.
    scheduler_timeout : float, default 60.0
        Seconds without any Dask worker after which the sweep stops with an error (the finished
        chunks are kept).
    force : bool, default False
        Write into ``out`` although it holds files no sweep wrote, or another sweep's results
        (symbolic links are refused all the same).

    Returns
    -------
    pandas.DataFrame
        One row per scenario: the swept values, the draw and seed, and every metric (the keys and
        units of ``SimulationResult.metrics``).

    Raises
    ------
    TwinrotorInputError
        A bad axis, key or value, an unknown format, an ``out`` directory that another sweep owns,
        a scheduler that does not answer, or work over the limit of :mod:`twinrotor.limits`.

    Examples
    --------
    >>> import twinrotor as tr
    >>> sweep = tr.Sweep(axes=(("controller", ("pid", "pid-afc")),
    ...                        ("disturbance.kind", ("sine", "pulse"))),
    ...                  base=(("sim.duration", 5.0),))
    >>> df = tr.run_sweep(sweep)
    >>> len(df)
    4
    """
    if not (scheduler_timeout > 0):
        raise TwinrotorInputError(f"scheduler timeout {scheduler_timeout!r}: must be positive (s)")
    if fmt not in _FORMATS:
        raise TwinrotorInputError(f"unknown format {fmt!r}; valid: {', '.join(_FORMATS)}")
    if workers is not None and workers < 1:
        raise TwinrotorInputError(f"workers = {workers}: must be at least 1")
    sweep.check_table()
    client = _connect(scheduler, scheduler_timeout) if scheduler else None  # before any file
    try:
        return _run(sweep, out, workers, client, backend, fmt, progress, scheduler_timeout, force)
    finally:
        if client is not None:
            client.close()


def check_output(sweep: Sweep, out, fmt: str = "parquet", force: bool = False,
                 backend: str = "c") -> None:
    """Refuse the output directory ``out`` of ``sweep`` as :func:`run_sweep` would (a broken
    controller, a generated loop over the size limit, another sweep's directory, foreign files,
    a symbolic link), writing nothing."""
    base = sweep.base_config()
    for controller in dict(sweep.axes)["controller"]:
        closed_loop(controller, base).controller  # a broken step is refused before --out is claimed
    if backend != "vm":
        check_sizes(sweep)
    if out is not None:
        _Store(Path(out), sweep, fmt, force, claim=False)


def check_sizes(sweep: Sweep) -> None:
    """Refuse a sweep any of whose generated loops (each controller with each combination of
    the build parameters on its axes) exceeds the size limit (:mod:`twinrotor.codegen.size`),
    before its first chunk."""
    from twinrotor.closed_loop import loop_build_options
    from twinrotor.codegen.size import check_estimate
    from twinrotor.references import reference_kinds

    base = sweep.base_config()
    axes = dict(sweep.axes)
    keys = [k for k in axes if k != "controller" and k in PARAMS.params and PARAMS[k].build]
    for controller in axes["controller"]:
        scheme = resolve_scheme(controller)
        build0 = dict(loop_build_options(scheme, base))
        for combo in itertools.product(*(axes[k] for k in keys)):
            build = dict(build0, **{k: v for k, v in zip(keys, combo) if k in build0})
            comps = (*DISTURBANCES, *(m for m in METRICS if m.active(build)),
                     *dict.fromkeys(reference_kinds(build)))
            check_estimate(scheme, build, comps)


def _run(sweep, out, workers, client, backend, fmt, progress, scheduler_timeout, force=False):
    for path in sweep.plugins:
        load_plugin(path)  # a file changed since the sweep was made: its components again
    if sweep._valid_at != generation():  # components registered since: checked again with them
        sweep = dataclasses.replace(sweep)
    check_output(sweep, out, fmt, force, backend)
    store = _Store(Path(out), sweep, fmt, force) if out is not None else None
    try:
        todo = [c for c in range(sweep.n_chunks) if store is None or not store.has(c)]
        frames = {} if store is None else None
        if progress is None:
            progress = sys.stderr.isatty()
        from tqdm import tqdm

        bar = tqdm(total=sweep.n_chunks, initial=sweep.n_chunks - len(todo), unit="chunk",
                   disable=not progress, desc="sweep")
        spec = sweep.to_dict()
        _remember(sweep, json.dumps(spec, sort_keys=True))  # checked with these components

        def done(c, df):
            if store is not None:
                store.write(c, df)
            else:
                frames[c] = df
            bar.update(1)

        try:
            if client is not None:
                _run_dask(client, spec, todo, backend, done, scheduler_timeout)
            else:
                _run_local(spec, todo, backend, workers, done)
        finally:
            bar.close()
        if store is not None:
            return store.collect()
        parts = [frames[c] for c in sorted(frames)]
        return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame(columns=sweep.columns())
    finally:
        if store is not None:
            store.close()


def run_chunk(spec: dict, chunk: int, backend: str = "c", threads: int | None = None) -> pd.DataFrame:
    """Evaluate chunk ``chunk`` of the sweep ``spec`` (:meth:`Sweep.to_dict`) into a DataFrame.

    A plain function of picklable arguments, so that Dask workers can run it. In three steps,
    which a local sweep overlaps (:func:`_run_local`): the scenarios' parameter rows
    (:func:`_prepare_chunk`), the compiled loop over them (:func:`_compute_chunk`, outside the
    GIL) and the table of their metrics (:func:`_finish_chunk`).
    """
    job = _prepare_chunk(spec, chunk, backend)
    return _finish_chunk(job, _compute_chunk(job, threads))


def _run_local(spec, todo, backend, threads, done):
    """Run the chunks ``todo`` in this process: the compiled loop of a chunk (which releases the
    GIL) runs while the next chunks are prepared and the table of the one before is made, and
    the next chunk's loop is already running when a chunk's last batches finish (two in flight,
    so that no core waits at a chunk's end); each result goes to ``done`` in order."""
    if not todo:
        return
    import collections
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(_IN_FLIGHT, thread_name_prefix="twinrotor-loop") as pool:
        flight = collections.deque()
        nxt = iter(todo)

        def launch():
            c = next(nxt, None)
            if c is not None:
                job = _prepare_chunk(spec, c, backend)
                flight.append((c, job, pool.submit(_compute_chunk, job, threads)))

        for _ in range(_IN_FLIGHT):
            launch()
        while flight:
            c, job, running = flight.popleft()
            Z = running.result()
            launch()
            done(c, _finish_chunk(job, Z))


#: Chunks whose compiled loops run at once in a local sweep (:func:`_run_local`).
_IN_FLIGHT = 2


class _Chunk:
    """A chunk's scenarios ready to run: their table rows, true plants and, per closed loop,
    the row indices, parameter rows and runner."""

    __slots__ = ("sweep", "rows", "plants", "groups")

    def __init__(self, sweep, rows, plants, groups):
        self.sweep, self.rows, self.plants, self.groups = sweep, rows, plants, groups


@functools.lru_cache(maxsize=8)
def _variants_of(spec_json: str, gen: int):
    """The :class:`~twinrotor.params.Variants` of a sweep's base configuration (per process and
    generation of the registries: a component registered since builds its loops again)."""
    from twinrotor.params import Variants

    return Variants(_sweep_of(spec_json).base_config())


def _prepare_chunk(spec: dict, chunk: int, backend: str) -> _Chunk:
    """The scenarios of chunk ``chunk``: each configuration built from the base's by its
    overrides (:class:`~twinrotor.params.Variants`: the checks and parameter entries a changed
    key can reach, recomputed), grouped by closed loop, with their parameter rows."""
    from twinrotor.closed_loop import loop_build_options
    from twinrotor.codegen.loop import compiled_loop
    from twinrotor.params import stale

    key = json.dumps(spec, sort_keys=True)
    sweep, variants = _sweep_of(key), _variants_of(key, generation())
    lo = chunk * sweep.chunk_size
    hi = min(lo + sweep.chunk_size, sweep.n_scenarios)
    rows, plants, groups = [], [], {}
    shared = {}  # (controller, changed keys) -> its closed loop where they leave it the base's
    changes = {}  # the keys overridden -> Variants.changed of them
    for controller, overrides, row in sweep.scenarios(lo, hi):
        keys = tuple(overrides)
        changed = changes.get(keys)
        if changed is None:
            changed = changes[keys] = variants.changed(overrides)
        cfg = variants.config(overrides, changed)
        loop = shared.get((controller, changed))
        if loop is None:
            scheme = resolve_scheme(controller)
            build = variants.reads(("build", controller),
                                   lambda c, scheme=scheme: loop_build_options(scheme, c))
            if stale(build, changed):
                loop = closed_loop(scheme, cfg)
            else:
                loop = shared[controller, changed] = variants.memo(
                    ("loop", controller), lambda scheme=scheme: closed_loop(scheme, variants.base))
        groups.setdefault(loop, []).append((len(rows), cfg, changed))
        rows.append(row)
        plants.append(cfg.true_plant())
    return _Chunk(sweep, rows, plants, [
        ([j for j, _, _ in items], loop.vectors(variants, [(c, ch) for _, c, ch in items]),
         loop, compiled_loop(loop, backend)) for loop, items in groups.items()])


def _compute_chunk(job: _Chunk, threads: int | None) -> list:
    """The final loop states of a prepared chunk, one array per closed loop."""
    return [runner.run(P, threads) for _, P, _, runner in job.groups]


def _finish_chunk(job: _Chunk, Zs: list) -> pd.DataFrame:
    """The table of a chunk: its rows' axis values, each scenario's metrics
    (:meth:`~twinrotor.closed_loop.ClosedLoop.metrics_many`, a loop's scenarios at once) and
    warnings."""
    n = len(job.rows)
    names = list(metric_columns())
    parts = [(idx, loop.metrics_many(Z, P)) for (idx, P, loop, _), Z in zip(job.groups, Zs)]
    metrics = {}
    for k in names:
        cols = [rec[k] for _, rec in parts]
        if all(isinstance(c, np.ndarray) for c in cols) and len({c.dtype for c in cols}) == 1:
            if len(parts) == 1:
                metrics[k] = cols[0]
                continue
            col = np.empty(n, dtype=cols[0].dtype)
        else:  # values as a list, their type found as a table of records finds it
            col, cols = [None] * n, [list(c) if isinstance(c, np.ndarray) else c for c in cols]
        for (idx, _), c in zip(parts, cols):
            for j, v in zip(idx, c):
                col[j] = v
        metrics[k] = col
    warn = warnings_column(metrics, job.plants)
    table = {c: [r[c] for r in job.rows] for c in job.sweep.columns()}
    table.update(metrics)
    table["warnings"] = warn
    return pd.DataFrame(table, columns=job.sweep.columns() + names + ["warnings"])


def scenario_warnings(metrics: dict, plant) -> list[str]:
    """The warnings one scenario's metrics show (the ``warnings`` column, joined by ``"; "``):
    the kinds of :func:`twinrotor.result.metric_findings` and every axis that did not settle;
    ``plant`` the true plant. A diverged run has its own column."""
    return _warning_rows({k: (v,) for k, v in metrics.items()}, (plant,)).get(0, [])


def warnings_column(columns, plants) -> list[str]:
    """The ``warnings`` column of a table (``columns`` a metric key's column, ``plants`` the
    rows' true plants): each row's :func:`scenario_warnings` joined by ``"; "``, ``""`` where it
    has none; computed on whole columns (:func:`twinrotor.result.metric_findings_many`), so a
    table of quiet runs costs a few array operations."""
    out = [""] * len(plants)
    for j, w in _warning_rows(columns, plants).items():
        out[j] = "; ".join(w)
    return out


def _warning_rows(columns, plants) -> dict[int, list[str]]:
    """``{row: its warnings}`` of the rows that have any (:func:`warnings_column`)."""
    n = len(plants)
    out = {j: list(dict.fromkeys(kind for kind, _ in found)) for j, found in
           metric_findings_many(columns, [p.theta_max for p in plants], sparse=True).items()}
    if n:
        live = (~np.asarray(columns["diverged"], dtype=bool) if "diverged" in columns
                else np.ones(n, dtype=bool))
        for ax in AXES:
            key = f"{ax}_settled"
            if key in columns:
                for j in np.flatnonzero(live & ~np.asarray(columns[key], dtype=bool)).tolist():
                    out.setdefault(j, []).append(f"{ax} did not settle")
    return out


def plot_sweep(df: pd.DataFrame, metric: str, axis: str, path, title=None):
    """Draw ``metric`` (a result column) against ``axis`` (a swept key) and save it as PNG at
    ``path`` (:func:`sweep_figure`); returns the path."""
    from twinrotor.viz.plots import save_figure

    return save_figure(sweep_figure(df, metric, axis, title), path)


def sweep_figure(df: pd.DataFrame, metric: str, axis: str, title=None):
    """``metric`` (a result column) against ``axis`` (a swept key): one panel per disturbance kind
    (when it is swept), one line per controller, each its own colour, line style and marker
    (:func:`twinrotor.viz.plots.scheme_styles`), the legend beside the panels; each point is the
    mean over the scenarios that share that x (the other axes, seeds and draws), the band their
    min-max. A settling time counts only where its axis settled: the runs that did not are left
    out of the mean and the band and marked at the top of the panel (an x, "k of n not
    settled"), never drawn as a time. Returns the figure."""
    from twinrotor.viz.plots import legend_outside, plt, scheme_styles

    cols = metric_columns()
    if metric not in cols:
        raise TwinrotorInputError(f"unknown metric {metric!r}; valid: {', '.join(cols)}")
    if axis not in df.columns or axis in cols:
        raise TwinrotorInputError(f"unknown axis {axis!r}; valid: "
                                  + ", ".join(c for c in df.columns if c not in cols))
    kinds = (list(dict.fromkeys(df["disturbance.kind"])) if "disturbance.kind" in df.columns
             and axis != "disturbance.kind" else [None])
    fig, axes = plt.subplots(1, len(kinds), figsize=(5.2 * len(kinds) + 2.4, 4.5), squeeze=False,
                             sharey=True, layout="constrained")
    numeric = pd.api.types.is_numeric_dtype(df[axis])
    style = scheme_styles(list(dict.fromkeys(df["controller"])))
    settle = (metric.endswith("_settling_time")
              and f"{metric[:-len('_settling_time')]}_settled" in df.columns)
    flag = f"{metric[:-len('_settling_time')]}_settled" if settle else None
    n_per, unsettled = 0, 0
    for a, kind in zip(axes[0], kinds):
        sub = df if kind is None else df[df["disturbance.kind"] == kind]
        for ctrl, g in sub.groupby("controller", sort=False):
            colour, ls, marker = style[ctrl]
            ok = g[g[flag].astype(bool)] if settle else g
            s = ok.groupby(axis, sort=True)[metric].agg(["mean", "min", "max", "count"])
            if settle:  # the runs that did not settle, per x: counted, not drawn as a time
                bad = g[~g[flag].astype(bool)].groupby(axis, sort=True).size()
                tot = g.groupby(axis, sort=True).size()
                for xv, k in bad.items():
                    xi = xv if numeric else list(tot.index).index(xv)
                    a.plot([xi], [1.0], marker="x", color=colour, ms=8, ls="none",
                           transform=a.get_xaxis_transform(), clip_on=False)
                    a.annotate(f"{k} of {tot[xv]} not settled", (xi, 1.0),
                               xycoords=a.get_xaxis_transform(), fontsize=6, color=colour,
                               rotation=90, va="bottom", ha="center")
                    unsettled += int(k)
            if s.empty:  # the scheme does not declare the axis (or nothing settled)
                continue
            n_per = max(n_per, int(s["count"].max()))
            x = s.index.values if numeric else np.arange(len(s))
            a.plot(x, s["mean"], marker=marker, color=colour, ls=ls, label=str(ctrl))
            a.fill_between(x, s["min"], s["max"], alpha=0.15, color=colour)
            if not numeric:
                a.set_xticks(x, [str(v) for v in s.index])
        a.set_xlabel(f"{axis} [{_unit_of(axis)}]")
        a.grid(alpha=0.3)
        if kind is not None:
            a.set_title(f"disturbance: {kind}")
    for a, kind in zip(axes[0], kinds):  # a scheme that does not declare the axis: its level
        sub = df if kind is None else df[df["disturbance.kind"] == kind]
        flat = sub[sub[axis].isna()] if numeric else sub.iloc[:0]
        for ctrl, g in flat.groupby("controller", sort=False):
            if settle:
                g = g[g[flag].astype(bool)]
            if len(g):
                colour, ls, _ = style[ctrl]
                a.axhline(g[metric].mean(), ls=ls, lw=1.2, color=colour,
                          label=f"{str(ctrl)} (no {axis})")
    axes[0, 0].set_ylabel(f"{metric} [{column_units()[metric]}]")
    handles = {}
    for a in axes[0]:
        for h, lab in zip(*a.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    legend_outside(fig, list(handles.values()), list(handles))
    fig.suptitle((title + "\n" if title else "")
                 + f"lines: mean over the {n_per} scenario(s) at each x; band: their min-max"
                 + (f"; x at the top: {unsettled} run(s) that did not settle, not counted"
                    if unsettled else ""), fontsize=10)
    return fig


# ------------------------------------------------------------------------------------------------
def _scheme_groups() -> set:
    """The parameter groups the registered schemes declare (the rest are loop-wide)."""
    return {p.key.partition(".")[0] for s in SCHEMES for p in s.params}


#: Declarations (their JSON) -> their Sweep, validated once per process (:func:`_sweep_of`).
_SWEEPS: dict = {}


def _sweep_of(spec_json: str) -> Sweep:
    """The Sweep of a declaration, validated once per process and generation of the registries
    (not once per chunk): the one :func:`run_sweep` was given, or built from the declaration (on
    a Dask worker)."""
    sweep = _SWEEPS.get(spec_json)
    if sweep is None or sweep._valid_at != generation():  # checked with other components
        sweep = _remember(Sweep.from_dict(json.loads(spec_json)), spec_json)
    return sweep


def _remember(sweep: Sweep, spec_json: str) -> Sweep:
    """Keep ``sweep`` (validated when it was made) as the Sweep of its declaration ``spec_json``."""
    if spec_json not in _SWEEPS and len(_SWEEPS) >= 8:
        _SWEEPS.pop(next(iter(_SWEEPS)))
    _SWEEPS[spec_json] = sweep
    return sweep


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


def _controller_value(v):
    """A controller axis value as the declaration stores it: a registered name, or the absolute
    path of a scheme file (a Scheme instance is stored by its name or file)."""
    if getattr(v, "kind", None) == "scheme":
        if getattr(v, "source", None):
            return v.source
        if SCHEMES.get(v.name) is not v:
            raise TwinrotorInputError(f"scheme {v.name!r} is not registered: "
                                      "twinrotor.register(it) first (sweeps name their schemes)")
        return v.name
    resolve_scheme(v)  # a clear error for an unknown name or a broken file
    return str(Path(v).expanduser().resolve()) if is_scheme_file(v) else v


def _convert(key, v):
    """The typed, validated value of an axis or base value of ``key`` (refused with the key named)."""
    from twinrotor.params import convert_value, param_spec

    v = convert_value(key, v)
    if not key.startswith(("plant.", "perturb.")):
        param_spec(key).validate(v)
    elif isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise TwinrotorInputError(f"{key} = {v!r}: must be a finite number")
    return v


def _dask():
    try:
        from dask.distributed import Client
    except ImportError:
        raise TwinrotorInputError("--scheduler needs Dask: pip install 'twinrotor[cluster]' "
                                  "(dask[distributed])") from None
    return Client


def _connect(address, worker_timeout: float):
    """A Dask client of the scheduler at ``address`` with at least one worker (else an error)."""
    Client = _dask()
    try:
        client = Client(address, timeout=f"{min(10.0, max(worker_timeout, 0.5)):g}s")  # within the timeout
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        raise TwinrotorInputError(f"cannot reach the Dask scheduler at {address!r}: {exc}") from None
    try:
        client.wait_for_workers(1, timeout=worker_timeout)
    except (TimeoutError, OSError):
        client.close()
        raise TwinrotorInputError(f"the Dask scheduler at {address} has no worker after "
                                  f"{worker_timeout:g} s; start workers (dask worker {address}) "
                                  "or run without --scheduler") from None
    return client


def _run_dask(client, spec, todo, backend, done, worker_timeout: float):
    """Run the chunks ``todo`` on the cluster; each result goes to ``done`` as it arrives. A
    cluster without any worker for ``worker_timeout`` seconds stops the sweep with an error."""
    import time

    from dask.distributed import wait

    futures = {client.submit(run_chunk, spec, c, backend, 1, pure=False): c for c in todo}
    pending = set(futures)
    seen = time.monotonic()
    while pending:
        try:
            finished, pending = wait(pending, timeout=min(1.0, worker_timeout),
                                     return_when="FIRST_COMPLETED")  # the timeout kept to 1 s
        except TimeoutError:
            finished = set()
        for fut in finished:
            done(futures[fut], fut.result())
        if client.scheduler_info().get("workers"):
            seen = time.monotonic()
        elif pending and time.monotonic() - seen > worker_timeout:
            raise TwinrotorInputError(f"the Dask cluster has had no worker for {worker_timeout:g} s; "
                                      f"{len(pending)} chunk(s) not run, the finished ones are kept "
                                      "(rerun to resume)")


class _Store:
    """A sweep's directory, owned by the sweep that created it (module docstring).

    Layout: the marker ``.twinrotor.json`` (:mod:`twinrotor.outdir`), ``sweep.json`` (the
    declaration, digest, format, units), ``.lock``, ``chunks/chunk-NNNNNN.<fmt>`` each with its
    manifest ``chunk-NNNNNN.<fmt>.json`` (digest, scenario ids, SHA-256 of the chunk file), and
    ``results.<fmt>``.
    """

    def __init__(self, root: Path, sweep: Sweep, fmt: str, force: bool = False, claim: bool = True):
        self.root, self.sweep, self.fmt, self.force = root, sweep, fmt, force
        self.digest = sweep.digest()
        self.provenance = sweep.base_config().provenance()
        self.owner = OutputDir(root, "sweep", _FILES, force=force)
        self._check(busy=True)  # before anything is created: a refusal leaves no .lock behind
        if not claim:
            return
        try:
            self.owner.create()  # the directory, its lock and the marker
            self._check()  # again, under the lock
            self._claim()
            try:
                (root / "chunks").mkdir(exist_ok=True)
                for d in (root, root / "chunks"):  # temporary files of a run that was killed
                    for p in d.glob(".tmp-*"):
                        p.unlink(missing_ok=True)
            except OSError as exc:
                raise TwinrotorInputError(f"cannot use {root / 'chunks'}: {exc.strerror or exc}; "
                                          "it must be a writable directory") from None
        except BaseException:
            self.close()
            raise

    def _check(self, busy=False):
        """Refuse another sweep's directory, a damaged declaration or foreign files, and with
        ``busy`` a directory whose lock a running sweep holds (writes nothing)."""
        meta = self.root / "sweep.json"
        if busy and not self.root.is_symlink():
            self.owner.check_lock()
        if not self.force and not self.root.is_symlink() and meta.is_file() and not meta.is_symlink():
            try:
                old = loads_json(meta.read_text(), str(meta))
            except (ValueError, OSError):  # TwinrotorInputError, UnicodeDecodeError included
                old = None
            if not isinstance(old, dict) or old.get("twinrotor_sweep") != 1:
                raise TwinrotorInputError(f"{meta} is not a twinrotor sweep declaration; use "
                                          "another --out (the directory is left as it is)")
            if old.get("digest") != self.digest:
                raise TwinrotorInputError(
                    f"{self.root} holds the results of a different sweep (digest "
                    f"{old.get('digest')}; this sweep: {self.digest}); its files are kept: use "
                    "another --out, remove it, or --force")
            if old.get("format") != self.fmt:
                raise TwinrotorInputError(
                    f"{self.root} holds this sweep written as {old.get('format')}; rerun with "
                    f"--format {old.get('format')} or use another --out")
        self.owner.check()
        chunks = self.root / "chunks"
        if os.path.lexists(chunks) and not chunks.is_dir():  # with --force too: it cannot be used
            raise TwinrotorInputError(f"{chunks} is not a directory: the sweep keeps its chunks "
                                      "there; remove it or use another --out")

    def _claim(self):
        meta = self.root / "sweep.json"
        decl = {"twinrotor_sweep": 1, "digest": self.digest, "format": self.fmt,
                "n_scenarios": self.sweep.n_scenarios, "n_chunks": self.sweep.n_chunks,
                "units": column_units(), "provenance": self.sweep.base_config().provenance(),
                "sweep": self.sweep.to_dict()}
        try:
            old = loads_json(meta.read_text(), str(meta)) if meta.is_file() else None
        except (ValueError, OSError):
            old = None
        if old != decl:
            try:
                write_text(meta, json.dumps(decl, indent=2))
            except OSError as exc:
                raise TwinrotorInputError(f"cannot write {meta}: {exc.strerror or exc}") from None

    def close(self):
        self.owner.close()

    def path(self, chunk):
        return self.root / "chunks" / f"chunk-{chunk:06d}.{self.fmt}"

    def _manifest(self, chunk):
        return self.path(chunk).with_name(self.path(chunk).name + ".json")

    def _ids(self, chunk):
        lo = chunk * self.sweep.chunk_size
        return list(range(lo, min(lo + self.sweep.chunk_size, self.sweep.n_scenarios)))

    def has(self, chunk) -> bool:
        """Whether chunk ``chunk`` is on disk, complete, this sweep's and intact."""
        return self._load(chunk) is not None

    def _load(self, chunk):
        path, man = self.path(chunk), self._manifest(chunk)
        try:
            m = json.loads(man.read_text())
            if not (isinstance(m, dict) and m.get("digest") == self.digest
                    and m.get("chunk") == chunk and m.get("sha256") == sha256_file(path)):
                return None
            df = _read_table(path, self.fmt)
        except Exception:  # unreadable, truncated, foreign: recomputed
            return None
        if "scenario" not in df.columns or df["scenario"].tolist() != self._ids(chunk):
            return None
        return df

    def write(self, chunk, df):
        path = self.path(chunk)
        try:
            _write_table(df, path, self.fmt, self.provenance)
            man = {"digest": self.digest, "chunk": chunk, "scenarios": [self._ids(chunk)[0],
                                                                        self._ids(chunk)[-1] + 1],
                   "sha256": sha256_file(path)}
            write_text(self._manifest(chunk), json.dumps(man))  # after the chunk: it vouches
        except OSError as exc:  # a full disk, a file size limit, a read-only chunks/
            raise TwinrotorInputError(
                f"cannot write chunk {chunk} to {path.parent}: {exc.strerror or exc}; the finished "
                "chunks are kept (rerun to resume)") from None

    def collect(self):
        parts = []
        for c in range(self.sweep.n_chunks):
            df = self._load(c)
            if df is None:
                raise RuntimeError(f"chunk {c} of {self.root} changed while the sweep ran")
            parts.append(df)
        df = pd.concat(parts, ignore_index=True)
        target = self.root / f"results.{self.fmt}"
        try:
            _write_table(df, target, self.fmt, self.provenance)
        except OSError as exc:
            raise TwinrotorInputError(f"cannot write {target}: {exc.strerror or exc}; the chunks "
                                      "are kept (rerun to collect them)") from None
        return df


def _write_table(df, target: Path, fmt, provenance=None):
    """Write ``df`` to ``target`` atomically (:func:`twinrotor.outdir.atomic_path`: a temporary
    file in the same directory, flushed, renamed); Parquet files carry the metric units in their
    schema metadata (key ``twinrotor.units``) and the sweep's ``provenance`` (key
    ``twinrotor.provenance``), CSV files end with the trailer (:mod:`twinrotor.trailer`)."""
    with atomic_path(target) as tmp:
        if fmt == "parquet":
            import pyarrow as pa
            import pyarrow.parquet as pq

            table = pa.Table.from_pandas(df, preserve_index=False)
            meta = dict(table.schema.metadata or {})
            meta[b"twinrotor.units"] = json.dumps(column_units()).encode()
            if provenance is not None:
                meta[b"twinrotor.provenance"] = json.dumps(provenance, sort_keys=True).encode()
            pq.write_table(table.replace_schema_metadata(meta), tmp)
        else:
            df.to_csv(tmp, index=False)
            append_trailer(tmp)


def _read_table(path, fmt):
    """A table :func:`_write_table` wrote (a CSV's trailer checked: a damaged one is refused)."""
    if fmt == "parquet":
        return pd.read_parquet(path)
    rows = check_csv(path, f"sweep table {path}").rows
    return pd.read_csv(path, nrows=rows)  # the trailer after the rows is not read
