"""The configuration of a simulation: every parameter by dotted key, typed, validated.

A :class:`Config` holds the plant the controllers are designed for (``plant``), the relative
perturbations of the *true* plant that the simulation integrates (``perturb``), and the values of
the parameters that the registered components declare (:data:`twinrotor.components.PARAMS`):
``pid.kp_pitch``, ``afc.inertia_scale``, ``disturbance.kind``, ``sim.dt``, ... Only the values
that differ from the defaults are stored; every other key reads its declared default, so a
component registered later (a user's scheme) has its parameters at once.

::

    cfg = Config().with_overrides({"pid.kp_pitch": 60.0, "disturbance.kind": "sine"})
    cfg.pid.kp_pitch, cfg["sim.dt"]           # 60.0, 0.001
    cfg.with_overrides(["afc.inertia_scale=1.6"])   # KEY=VALUE text, as typed on the CLI

Values are typed (floats, ints, text choices); text is converted once, by the declared type.
Validation names the key and what is valid (:class:`~twinrotor.errors.TwinrotorInputError`).

The simulation settings (the ``sim`` group) are declared here; every other group by its
component. :func:`param_table` lists every key with its default, unit and description
(``twinrotor simulate --list-params``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import field

import numpy as np

# the built-in components register their parameters on import
import twinrotor.controllers.adrc  # noqa: F401  (registers adrc)
import twinrotor.controllers.dob  # noqa: F401  (registers pid-dob)
import twinrotor.controllers.lqr  # noqa: F401  (registers lqr-i)
import twinrotor.controllers.mpc  # noqa: F401  (registers mpc)
import twinrotor.controllers.schemes  # noqa: F401
import twinrotor.controllers.smc  # noqa: F401  (registers smc)
import twinrotor.disturbances  # noqa: F401
import twinrotor.metrics  # noqa: F401
import twinrotor.references  # noqa: F401  (registers the reference generators)
from twinrotor import paper as _paper
from twinrotor.components import PARAMS, SCHEMES, Param, bound_text, parse_quantity, register_params
from twinrotor.errors import TwinrotorInputError
from twinrotor.controllers.estimators import EST_PARAMS
from twinrotor.model.hardware import HARDWARE_PARAMS, start_angle
from twinrotor.model.timing import TIMING_PARAMS, check_timing
from twinrotor.model.plant import PARAM_NAMES, RANGES, UNITS, Plant

__all__ = ["Config", "Variants", "WHOLE", "stale", "SIM_PARAMS", "DIGEST_OPTIONAL", "MAX_STEPS",
           "MAX_PERTURB", "NAMED_CONFIGS", "param_table", "parse_assignments", "convert_value",
           "param_spec"]

#: At most this many samples in one run (about 28 h at 1 ms).
MAX_STEPS = 100_000_000
#: The largest relative perturbation ``perturb.<field>`` (the true field at most 101 times the
#: nominal; the true plant must also lie in :data:`twinrotor.model.plant.RANGES`).
MAX_PERTURB = 100.0

_PITCH_RANGE = "the pitch range, +/- plant.theta_max, lies within +/- 90 deg"

#: The simulation settings: a step of the references at t = 0 from rest.
SIM_PARAMS = (
    Param("sim.dt", 1e-3, "s", "sampling period of the controller and step of RK4",
          lo=1e-6, hi=0.05),
    Param("sim.duration", 30.0, "s", "simulated time", lo=0.0, lo_open=True, hi=1e6),
    Param("sim.ref_pitch", math.radians(20.0), "rad", "pitch reference (step at t = 0)",
          lo=-math.pi / 2, hi=math.pi / 2, why=_PITCH_RANGE),
    Param("sim.ref_yaw", math.radians(20.0), "rad", "yaw reference (step at t = 0)",
          lo=-100.0, hi=100.0),
    Param("sim.theta0", 0.0, "rad", "initial pitch", lo=-math.pi / 2, hi=math.pi / 2,
          why=_PITCH_RANGE),
    Param("sim.psi0", 0.0, "rad", "initial yaw", lo=-100.0, hi=100.0),
    Param("sim.start_trimmed", 1.0, "-", "1: held at rest by the trim voltages before t = 0 "
          "(the AFC's first measured torque); 0: zero voltages before t = 0", lo=0.0, hi=1.0),
    Param("sim.start", "trimmed", "-", "trimmed: at rest at sim.theta0 (as sim.start_trimmed "
          "says); on-stop: resting on the lower pitch stop, unpowered (pitch -plant.theta_max, no "
          "voltage before t = 0; needs stops.model = on)", choices=("trimmed", "on-stop"),
          vector=False),
    Param("sim.settle_band", 0.02, "-", "settling band, fraction of the step", lo=0.0, lo_open=True,
          hi=1.0),
    Param("sim.sse_window", 0.0, "s", "steady-state error: mean |e| over this final window "
          "(0 = |e| at the final sample)", lo=0.0, hi=1e6),
) + TIMING_PARAMS

#: Keys that :meth:`Config.digest` leaves out while they hold their default: the loop's timing
#: (:mod:`twinrotor.model.timing`), whose defaults are the ideal loop that results were computed
#: with before the keys existed, so that those results keep their digest.
DIGEST_OPTIONAL = tuple(p.key for p in TIMING_PARAMS)


def _digest_optional(key: str) -> bool:
    p = PARAMS.params.get(key)
    return bool(p is not None and p.digest_optional)


def _check_sim(v):
    dt, dur = v["sim.dt"], v["sim.duration"]
    if dur < 10 * dt:
        raise TwinrotorInputError(
            f"sim.duration = {dur} s is shorter than 10 steps of sim.dt = {dt} s")
    n = dur / dt
    if n > MAX_STEPS:
        raise TwinrotorInputError(
            f"sim.duration / sim.dt = {n:.3g} samples: at most {MAX_STEPS:.0e} in one run")
    if abs(n - round(n)) > 1e-6 * n:
        raise TwinrotorInputError(
            f"sim.duration = {dur} s is not a whole number of steps of sim.dt = {dt} s")
    lim = v["plant.theta_max"]
    for key in ("sim.theta0", "sim.ref_pitch"):
        if abs(v[key]) > lim * (1 + 1e-12):
            raise TwinrotorInputError(
                f"{key} = {v[key]:.6g} rad ({math.degrees(v[key]):.4g} deg) is outside the pitch "
                f"range +/-{lim:.6g} rad (+/-{math.degrees(lim):.4g} deg, plant.theta_max)")
    for axis, start in (("pitch", "sim.theta0"), ("yaw", "sim.psi0")):
        if v[f"ref.kind_{axis}"] == "step" and v[f"sim.ref_{axis}"] == v[start]:
            raise TwinrotorInputError(f"sim.ref_{axis} must differ from {start} with ref.kind_"
                                      f"{axis} = step (the metrics are those of a step)")
    if v["friction.model"] != "coulomb":
        for axis in ("pitch", "yaw"):
            if v[f"friction.coulomb_{axis}"] != 0:
                raise TwinrotorInputError(
                    f"friction.coulomb_{axis} = {v[f'friction.coulomb_{axis}']:g} N m needs "
                    "friction.model = coulomb (the viscous model has no Coulomb torque)")
    if v["sim.start"] == "on-stop" and v["stops.model"] != "on":
        raise TwinrotorInputError("sim.start = on-stop needs stops.model = on (without the stop "
                                  "nothing holds the helicopter there)")


def start_trimmed(config) -> float:
    """1 if the helicopter is held at rest by the trim voltages before t = 0, else 0."""
    return 0.0 if config.value("sim.start") == "on-stop" else config.value("sim.start_trimmed")


register_params(SIM_PARAMS + HARDWARE_PARAMS + EST_PARAMS, check=_check_sim)
register_params((), check=check_timing)


class _Group:
    """Read-only attribute view of one parameter group (``config.pid.kp_pitch``)."""

    __slots__ = ("_name", "_values")

    def __init__(self, name, values):
        object.__setattr__(self, "_name", name)
        object.__setattr__(self, "_values", values)

    def __getattr__(self, attr):
        try:
            return self._values[attr]
        except KeyError:
            raise AttributeError(
                f"no parameter {self._name}.{attr}; valid: "
                + ", ".join(f"{self._name}.{k}" for k in self._values)) from None

    def __setattr__(self, attr, value):
        raise AttributeError("configuration groups are read-only; use Config.with_overrides")

    def __dir__(self):
        return list(self._values)  # what IPython completes after ``config.pid.``

    def __repr__(self):
        return f"{self._name}({', '.join(f'{k}={v!r}' for k, v in self._values.items())})"


#: What a dict has and a Config has not: named in the error of ``config.get(...)``.
_MAPPING_METHODS = ("get", "keys", "items", "update", "setdefault", "pop", "copy")


class _Values(Mapping):
    """Mapping key -> value of a Config (overrides, else the declared default)."""

    def __init__(self, config):
        self._c = config

    def __getitem__(self, key):
        return self._c.value(key)

    def __iter__(self):
        return iter(PARAMS.params)

    def __len__(self):
        return len(PARAMS.params)


@dataclasses.dataclass(frozen=True)
class Config:
    """Everything a closed-loop run needs besides the controller: the plant, its perturbation and
    the parameters that differ from their defaults (the module docstring lists the groups).

    A Config is immutable: :meth:`with_overrides` returns a new one. ``Config.paper()`` is the
    report's configuration, ``Config.rig("quanser")`` the real rig's.

    Parameters
    ----------
    plant : Plant, optional
        The plant the controllers are designed for (their nominal model); default the Table 3
        preset.
    perturb : dict, optional
        ``{plant field: fraction}``: the true plant is ``plant`` with each field times
        (1 + fraction).
    values : dict, optional
        The parameters that differ from their defaults, ``{key: typed value}``.
    name : str, default "default"
        Where the configuration came from: ``"default"``, a named configuration (``"paper"``),
        ``"rig:quanser"`` (``+rig:quanser`` after another name) or a TOML file's path. It labels
        results (:meth:`provenance`) and is not compared: equal values are equal configurations.

    Examples
    --------
    >>> import twinrotor as tr
    >>> cfg = tr.Config().with_overrides({"pid.kp_pitch": 60.0, "sim.duration": 5.0})
    >>> cfg.value("pid.kp_pitch")
    60.0
    >>> tr.Config.rig("quanser").name
    'rig:quanser'
    """

    plant: Plant = field(default_factory=Plant)
    perturb: dict = field(default_factory=dict)
    values: dict = field(default_factory=dict)
    name: str = field(default="default", compare=False)

    def __post_init__(self):
        object.__setattr__(self, "values", _checked_values(self.values))
        object.__setattr__(self, "perturb", _checked_perturb(self.perturb))
        self._check_true_plant()
        self.validate()

    def _check_true_plant(self):
        try:
            self.true_plant()
        except TwinrotorInputError as exc:  # in range alone, out of range times the nominal field
            keys = ", ".join(f"perturb.{k} = {v:g}" for k, v in self.perturb.items())
            raise TwinrotorInputError(f"{keys}: the true plant is out of range: {exc}") from None

    def validate(self) -> None:
        """Run every registered cross-field check (each names the key at fault)."""
        view = _Values(self)
        for check in PARAMS.checks:
            check(view)

    # ----------------------------------------------------------------------------------------
    def __getattr__(self, group):
        if group.startswith("_") or group in ("plant", "perturb", "values"):
            raise AttributeError(group)
        if group in _MAPPING_METHODS:
            raise AttributeError(
                f"Config has no method {group!r}: it is not a dict; read a value with "
                "config.value(key) or config[key] (config.pid.kp_pitch by group), every value "
                "with config.as_dict(), the changed ones with config.overrides(); change values "
                "with config.with_overrides({key: value})")
        if group not in PARAMS.groups:
            raise AttributeError(f"Config has no attribute or parameter group {group!r}; groups: "
                                 + ", ".join(PARAMS.groups))
        return _Group(group, {p.name: self.value(p.key) for p in PARAMS.in_group(group)})

    def __dir__(self):
        # the methods and fields, then the parameter groups (config.pid, config.sim, ...), so
        # that IPython completes both
        return sorted(set(object.__dir__(self)) | set(PARAMS.groups))

    def value(self, key: str):
        """The value of ``key`` (a parameter key, ``plant.<field>`` or ``perturb.<field>``)."""
        vals = object.__getattribute__(self, "values")
        if key in vals:
            return vals[key]
        group, _, name = key.partition(".")
        if group == "plant":
            return getattr(self.plant, name)
        if group == "perturb":
            return self.perturb.get(name, 0.0)
        return param_spec(key).default

    __getitem__ = value

    def as_dict(self) -> dict:
        """Every registered parameter's value, ``{key: value}`` (the plant and perturbations too)."""
        out = {f"plant.{n}": getattr(self.plant, n) for n in PARAM_NAMES}
        out.update({f"perturb.{k}": v for k, v in self.perturb.items()})
        out.update({k: self.value(k) for k in PARAMS.params})
        return out

    @property
    def n_steps(self) -> int:
        """Samples of one run, ``sim.duration / sim.dt``."""
        return int(round(self.value("sim.duration") / self.value("sim.dt")))

    def true_plant(self) -> Plant:
        """The plant the simulation integrates: :attr:`plant` with :attr:`perturb` applied."""
        if not self.perturb:
            return self.plant
        return self.plant.replace(**{k: getattr(self.plant, k) * (1.0 + v)
                                     for k, v in self.perturb.items()})

    def with_overrides(self, items) -> "Config":
        """A copy with parameters changed; validated.

        ``items``: a mapping ``{key: value}`` (typed values, or text converted by the declared
        type), or an iterable of ``"KEY=VALUE"`` strings or ``(key, value)`` pairs. Keys are
        parameter keys, ``plant.<field>`` (the nominal plant) or ``perturb.<field>``.
        """
        values, plant_changes, perturb = _split_overrides(items)
        values, perturb = {**self.values, **values}, {**self.perturb, **perturb}
        plant = self.plant.replace(**plant_changes) if plant_changes else self.plant
        return Config(plant=plant, perturb=perturb, values=values, name=self.name)

    @classmethod
    def of(cls, config) -> "Config":
        """The configuration a public function was given: ``None`` (the defaults), a
        :class:`Config` (itself) or a mapping of overrides of the defaults by dotted key.

        Examples
        --------
        >>> import twinrotor as tr
        >>> tr.Config.of({"sim.duration": 5.0}).value("sim.duration")
        5.0
        """
        if config is None:
            return cls()
        if isinstance(config, cls):
            return config
        if isinstance(config, Mapping):
            return cls().with_overrides(config)
        raise TwinrotorInputError("config must be a Config, a mapping of overrides by dotted key "
                                  f"or None, got {type(config).__name__}")

    @classmethod
    def from_mapping(cls, mapping, plant: Plant | None = None) -> "Config":
        """``Config(plant).with_overrides(mapping)``."""
        return cls(plant=plant or Plant()).with_overrides(mapping or {})

    @classmethod
    def named(cls, name: str) -> "Config":
        """A named configuration (:data:`NAMED_CONFIGS`): ``"default"``, ``"paper"``, ..."""
        try:
            values = NAMED_CONFIGS[name]
        except KeyError:
            raise TwinrotorInputError(f"unknown configuration {name!r}; named: "
                                      f"{', '.join(NAMED_CONFIGS)} (or a .toml file)") from None
        return cls(name=name).with_overrides(values)

    @classmethod
    def rig(cls, name: str = "quanser") -> "Config":
        """The defaults with the rig ``name`` switched on (:mod:`twinrotor.rig`)."""
        return cls().with_rig(name)

    def with_rig(self, name: str) -> "Config":
        """This configuration on the rig ``name``: its hardware, estimator and T' source."""
        from twinrotor.rig import rig_overrides

        label = f"rig:{name}" if self.name == "default" else f"{self.name}+rig:{name}"
        return dataclasses.replace(self.with_overrides(rig_overrides(name)), name=label)

    @classmethod
    def paper(cls) -> "Config":
        """The configuration of ``twinrotor reproduce`` (:data:`twinrotor.paper.PAPER_CONFIG`)."""
        return cls.named("paper")

    def overrides(self) -> dict:
        """Every value that differs from the defaults, as ``{key: value}`` (``plant.*`` for the
        nominal plant's fields, ``perturb.*``): ``Config().with_overrides(c.overrides()) == c``."""
        base = Plant()
        out = {f"plant.{n}": getattr(self.plant, n) for n in PARAM_NAMES
               if getattr(self.plant, n) != getattr(base, n)}
        out.update({f"perturb.{k}": v for k, v in self.perturb.items()})
        out.update(self.values)
        return out

    def rig_name(self) -> str | None:
        """The rig this configuration runs on: the one its :attr:`name` names (``rig:quanser``),
        else the one whose every setting it holds (:data:`twinrotor.rig.RIGS`), else None."""
        from twinrotor.rig import RIGS

        for rig, values in RIGS.items():
            if f"rig:{rig}" in self.name.split("+") or all(
                    _same(self.value(k), v) for k, v in values.items()):
                return rig
        return None

    def changed(self) -> dict:
        """The values that differ from :class:`Config()`'s, ``{key: value}`` (SI): the named
        configuration's own changes and every override, without those set to their default."""
        base = Config()
        return {k: v for k, v in self._canonical().items() if not _same(v, base.value(k))}

    def digest(self) -> str:
        """SHA-256 (hex) of every parameter value and the nominal plant, canonically serialised
        (keys sorted, floats by repr, every ``perturb.*`` too; the keys of
        :data:`DIGEST_OPTIONAL` and those declared ``digest_optional`` only where they differ
        from their default): equal configurations
        have equal digests however they were built; the name is not part of it."""
        import hashlib
        import json

        values = {k: v for k, v in self._canonical().items()
                  if not (k in DIGEST_OPTIONAL or _digest_optional(k))
                  or not _same(v, PARAMS[k].default)}
        text = json.dumps({k: _canonical_value(v) for k, v in values.items()},
                          sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    def provenance(self) -> dict:
        """How a result was made, JSON-ready: ``version`` (of twinrotor), ``config`` (the
        :attr:`name`), ``changed`` (:meth:`changed`), ``digest`` (:meth:`digest`) and ``seeds``
        (every parameter whose key ends in ``seed``; the timing generator's ``sim.jitter_seed``
        only in a jittered loop, where it acts). Written by every command's results."""
        import twinrotor

        values = self._canonical()
        idle = {"sim.jitter_seed"} if values["sim.jitter_model"] == "ideal" else set()
        return {"version": twinrotor.__version__, "config": self.name,
                "changed": self.changed(), "digest": self.digest(),
                "seeds": {k: v for k, v in values.items() if k.endswith("seed") and k not in idle}}

    def _canonical(self) -> dict:
        """:meth:`as_dict` with every ``perturb.<field>`` (0 when unset), in a fixed order."""
        out = {f"plant.{n}": float(getattr(self.plant, n)) for n in PARAM_NAMES}
        out.update({f"perturb.{n}": float(self.perturb.get(n, 0.0)) for n in PARAM_NAMES})
        out.update({k: self.value(k) for k in PARAMS.params})
        return out

    def save(self, path) -> None:
        """Write :meth:`overrides` as a TOML file that :meth:`load` (and ``--config FILE``) reads
        (atomically: :func:`twinrotor.outdir.write_text`)."""
        from pathlib import Path

        from twinrotor.outdir import write_text

        lines = ["# twinrotor configuration: the values that differ from the defaults (SI units)",
                 "[config]"]
        for k, v in self.overrides().items():
            lines.append(f'"{k}" = {_toml_value(v)}')
        write_text(Path(path), "\n".join(lines) + "\n")  # atomically

    @classmethod
    def load(cls, path) -> "Config":
        """A configuration from a TOML file: keys under ``[config]`` (or at the top level), any
        key of ``--list-params``; a named configuration under ``base = "paper"`` is applied first."""
        from twinrotor.model.plant import read_toml

        data = read_toml(path, "configuration file")
        table = data.get("config", data)
        if not isinstance(table, dict):
            raise TwinrotorInputError(f"configuration file {path}: [config] must be a table")
        table = dict(table)
        base = table.pop("base", "default")
        if not isinstance(base, str):
            raise TwinrotorInputError(f"configuration file {path}: base = {base!r} must be a name")
        extra = set(data) - {"config"} if "config" in data else set()
        if extra:
            raise TwinrotorInputError(f"configuration file {path}: unknown table(s) "
                                      f"{', '.join(sorted(extra))}; valid: config")
        try:
            return dataclasses.replace(cls.named(base).with_overrides(table), name=str(path))
        except TwinrotorInputError as exc:
            raise TwinrotorInputError(f"configuration file {path}: {exc}") from None

    @classmethod
    def resolve(cls, name_or_path) -> "Config":
        """``--config``: a named configuration or a ``.toml`` file."""
        if str(name_or_path).endswith(".toml"):
            return cls.load(name_or_path)
        return cls.named(str(name_or_path))


#: What :meth:`Variants.reads` records besides parameter keys: a field read whole.
_FIELDS = ("plant", "perturb", "values", "__dict__")
#: Reads that depend on every key (a field read whole): stale after any change.
WHOLE = frozenset({"@values", "@__dict__"})


def stale(reads, changed) -> bool:
    """Whether something that read the keys ``reads`` (:meth:`Variants.reads`) may differ
    after the keys ``changed`` (:meth:`Variants.changed`) changed."""
    return bool(changed) and not (reads.isdisjoint(changed) and reads.isdisjoint(WHOLE))


class _Recording(Config):
    """A Config that records what is read of it (:meth:`Variants.evaluate`): every parameter key
    read through :meth:`Config.value` (which groups, ``Config.n_steps``, the checks' views and
    every other reader go through), ``@plant`` and ``@perturb`` for the plant models, and
    ``@values`` or ``@__dict__`` when the stored values are read whole."""

    _records_reads = True  # (twinrotor.components.remember_reads); _records: the configuration

    def __getattribute__(self, name):
        if name in _FIELDS:
            object.__getattribute__(self, "_reads").add("@" + name)
        return object.__getattribute__(self, name)

    def value(self, key):
        object.__getattribute__(self, "_reads").add(key)
        return Config.value(self, key)

    __getitem__ = value


class Variants:
    """Configurations that differ from one base configuration in a few keys (the scenarios of a
    sweep), built and checked incrementally.

    :meth:`config` is ``base.with_overrides(overrides)``: the same values, the same refusals
    (every value converted and validated, the true plant checked when the plant or its
    perturbation changes), but of the cross-field checks it runs only those that read a changed
    key. :meth:`reads` tells which keys a function of the configuration reads, evaluated once on
    the base, so that a caller recomputes only what a change can reach
    (:meth:`twinrotor.closed_loop.ClosedLoop.vectors`). Both rest on one fact: a deterministic
    function of the configuration that reads none of the changed keys takes the path it took on
    the base, read by read, and returns what it returned; reading a stored field whole
    (:data:`WHOLE`) counts as reading every key.

    Examples
    --------
    >>> import twinrotor as tr
    >>> from twinrotor.params import Variants
    >>> v = Variants(tr.Config())
    >>> c = v.config({"disturbance.seed": 3})
    >>> c == tr.Config().with_overrides({"disturbance.seed": 3})
    True
    >>> "disturbance.seed" in v.reads("n", lambda c: c.n_steps)
    False
    """

    def __init__(self, base: Config):
        self.base = base
        self._memo = {}
        self._checks = tuple((check, self.evaluate(lambda c, check=check: check(_Values(c)))[1])
                             for check in PARAMS.checks)

    @staticmethod
    def changed(overrides) -> frozenset:
        """The keys ``overrides`` (a mapping, or ``KEY=VALUE`` items) changes, as :meth:`reads`
        names them."""
        out = set()
        for key, _ in _items(overrides):
            out.add(key)
            group = key.partition(".")[0]
            if group in ("plant", "perturb"):
                out.add("@" + group)
        return frozenset(out)

    def config(self, overrides, changed: frozenset | None = None) -> Config:
        """``base.with_overrides(overrides)`` (``overrides`` a mapping of typed values or
        text), checked incrementally (class docstring). ``changed``, when the caller has it,
        must be :meth:`changed` of ``overrides`` (the cross-field checks run are those that
        read it)."""
        values, plant_changes, perturb = _split_overrides(overrides)
        base = self.base
        cfg = object.__new__(Config)
        object.__setattr__(cfg, "plant", base.plant.replace(**plant_changes) if plant_changes
                           else base.plant)
        for key, v in values.items():  # converted by _split_overrides (Param.convert is
            param_spec(key).validate(v)  # idempotent): validated, in the order of with_overrides
        object.__setattr__(cfg, "values", {**base.values, **values})
        object.__setattr__(cfg, "perturb", {**base.perturb, **_checked_perturb(perturb)})
        object.__setattr__(cfg, "name", base.name)
        if plant_changes or perturb:
            cfg._check_true_plant()
        if changed is None:
            changed = self.changed(overrides)
        checks = self._memo.get(("checks", changed))
        if checks is None:
            checks = self._memo[("checks", changed)] = tuple(
                check for check, reads in self._checks if stale(reads, changed))
        view = _Values(cfg)
        for check in checks:
            check(view)
        return cfg

    def evaluate(self, fn):
        """``(fn(base), keys it read)``: ``fn`` called with the base configuration, every read
        of it recorded (:class:`_Recording`: a new one for each call, so that no memo keyed by
        a configuration object returns a result without its reads; those of
        :func:`twinrotor.controllers.design.per_config` count them again,
        :func:`twinrotor.components.remember_reads`)."""
        rec = object.__new__(_Recording)
        base = self.base
        for f in ("plant", "perturb", "values", "name"):
            object.__setattr__(rec, f, object.__getattribute__(base, f))
        object.__setattr__(rec, "_records", base)
        object.__setattr__(rec, "_reads", set())
        value = fn(rec)
        return value, frozenset(object.__getattribute__(rec, "_reads"))

    def reads(self, key, fn) -> frozenset:
        """The keys ``fn`` reads of the base configuration (:meth:`evaluate`), kept by ``key``."""
        return self.memo(("reads", key), lambda: self.evaluate(fn)[1])

    def memo(self, key, make):
        """``make()``, computed once per ``key`` for this base (a caller's derived tables)."""
        try:
            return self._memo[key]
        except KeyError:
            value = self._memo[key] = make()
            return value


def _same(a, b) -> bool:
    """Equal values (NaN equals NaN; 1 and 1.0 are equal)."""
    if isinstance(a, str) or isinstance(b, str):
        return a == b
    return a == b or (a != a and b != b)


def _canonical_value(v):
    """A value as the digest reads it: text as text, a number by the repr of the float it equals
    exactly (a default typed 4096 and a value set as 4096.0 are one value), else its digits."""
    if isinstance(v, str):
        return v
    if isinstance(v, (tuple, list, np.ndarray)):  # a vector-valued parameter: element by element
        return [_canonical_value(x) for x in v]
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        try:
            f = float(v)
        except OverflowError:
            return str(int(v))
        return repr(f) if f == v else str(int(v))
    return repr(float(v))


def _toml_value(v):
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (tuple, list)):  # a schedule: an array of (time, value) pairs
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    v = float(v)
    return "nan" if v != v else ("inf" if v == math.inf else "-inf" if v == -math.inf else repr(v))


#: The lab experiment ``square-lab``: square waves on both axes about level flight, pitch
#: +/-10 deg and yaw +/-20 deg, period 20 s, for three periods (60 s). Chosen from the rig's
#: range, not from a published lab sheet: the pitch peaks of every built-in scheme stay within
#: 16.2 deg (LQR+I with ``--rig quanser``), far from the +/-40.5 deg stops, and each settles into
#: the 2 % band within 7.0 s of every transition (LQR+I the slowest), so each half period of 10 s
#: shows a whole transition and its settled tail. Every tracking metric is on (``metrics.tracking
#: = full``: each transition's rise, overshoot and settling, the delay and amplitude ratio).
SQUARE_LAB = {"ref.kind_pitch": "square", "ref.kind_yaw": "square",
              "ref.amplitude_pitch": math.radians(10.0), "ref.amplitude_yaw": math.radians(20.0),
              "ref.period_pitch": 20.0, "ref.period_yaw": 20.0, "sim.duration": 60.0,
              "metrics.tracking": "full"}

#: Named configurations: ``default`` (the library's defaults), ``paper`` (the reproduction's
#: choices) and its variants (:data:`twinrotor.paper.PAPER_VARIANTS`), and the lab experiment
#: ``square-lab`` (:data:`SQUARE_LAB`).
NAMED_CONFIGS = {"default": {}, "paper": _paper.PAPER_CONFIG, **_paper.PAPER_VARIANTS,
                 "square-lab": SQUARE_LAB}


def convert_value(key: str, raw):
    """The typed value of ``raw`` for ``key`` (a parameter key, ``plant.<field>`` or
    ``perturb.<field>``): text converted by the declared type; an unknown key is refused with
    the valid ones named. The one conversion of text to values."""
    group, _, name = key.partition(".")
    if group in ("plant", "perturb"):
        if name not in PARAM_NAMES:
            raise TwinrotorInputError(f"unknown key {key!r}; valid {group} keys: "
                                      + ", ".join(f"{group}.{n}" for n in PARAM_NAMES))
        if hasattr(raw, "item") and type(raw).__module__ == "numpy":
            raw = raw.item()
        if isinstance(raw, str):
            return parse_quantity(key, raw, UNITS[name] if group == "plant" else "-")
        return raw
    return param_spec(key).convert(raw)


def parse_assignments(texts) -> dict:
    """``{key: typed value}`` from ``"KEY=VALUE"`` strings (the command line's ``--set``)."""
    return {key: convert_value(key, raw) for key, raw in _items(list(texts))}


def param_table(config: Config | None = None):
    """List every settable parameter with its value, unit and valid values.

    Parameters
    ----------
    config : Config, optional
        The configuration whose values are listed (default: the defaults).

    Returns
    -------
    list of tuple
        Rows ``(key, value, unit, doc)``, the plant's fields first (``plant.*``), then each
        registered component's parameters; ``doc`` ends with the valid values (the choices, or
        ``valid [lo, hi]``: what the validator accepts), as ``--list-params`` prints them.

    Examples
    --------
    >>> import twinrotor as tr
    >>> rows = {key: (value, unit) for key, value, unit, _ in tr.param_table()}
    >>> rows["sim.dt"]
    (0.001, 's')
    """
    config = config or Config()
    rows = [(f"plant.{n}", getattr(config.plant, n), UNITS[n], "plant parameter (Table 3); "
             f"valid [{bound_text(RANGES[n][0], False)}, {bound_text(RANGES[n][1], True)}]")
            for n in PARAM_NAMES]
    rows += [(f"perturb.{n}", config.perturb.get(n, 0.0), "-",
              f"relative change of the true plant's field (0.1 = +10 %); valid (-1, {MAX_PERTURB:g}]")
             for n in PARAM_NAMES]
    for group in PARAMS.groups:
        for p in PARAMS.in_group(group):
            doc = p.doc
            choices = p.valid_choices()
            if choices:
                doc += f" ({'|'.join(choices)})"
            else:
                doc += f"; valid {p.range_text()}"
            rows.append((p.key, config.value(p.key), p.unit, doc))
    return rows


# ------------------------------------------------------------------------------------------------
def param_spec(key: str) -> Param:
    """The declared :class:`~twinrotor.components.Param` of ``key`` (an error names the valid keys)."""
    try:
        return PARAMS[key]
    except KeyError:
        pass
    group, _, _ = key.partition(".")
    if group in PARAMS.groups:
        raise TwinrotorInputError(
            f"unknown key {key!r}; valid {group} keys: "
            + ", ".join(p.key for p in PARAMS.in_group(group))) from None
    raise TwinrotorInputError(
        f"unknown key {key!r}; keys start with one of: "
        + ", ".join(["plant", "perturb", *PARAMS.groups]) + " (see --list-params)") from None


def _checked_values(values) -> dict:
    """``{key: typed value}`` of parameter values, each converted and validated (naming it)."""
    vals = {}
    for key, raw in dict(values).items():
        p = param_spec(key)
        v = p.convert(raw)
        p.validate(v)
        vals[key] = v
    return vals


def _checked_perturb(perturb) -> dict:
    """``{plant field: fraction}`` of perturbations, each checked (naming it)."""
    pert = {}
    for k, v in dict(perturb).items():
        if k not in PARAM_NAMES:
            raise TwinrotorInputError(
                f"unknown key perturb.{k}; valid: perturb.<plant field> ({', '.join(PARAM_NAMES)})")
        if isinstance(v, str):
            v = _to_float(f"perturb.{k}", v)
        if isinstance(v, bool) or not (isinstance(v, (int, float, np.floating))
                                       and -1.0 < v <= MAX_PERTURB):
            text = repr(v) if len(repr(v)) <= 40 else f"{repr(v)[:20]}..."
            raise TwinrotorInputError(f"perturb.{k} = {text}: must be a fraction in "
                                      f"(-1, {MAX_PERTURB:g}] (the true field is times 1 + it)")
        pert[k] = float(v)
    return pert


def _split_overrides(items) -> tuple[dict, dict, dict]:
    """``(values, plant changes, perturbations)`` of overrides (:meth:`Config.with_overrides`'s
    ``items``), each value converted by its declaration, in the order given."""
    values, plant_changes, perturb = {}, {}, {}
    for key, raw in _items(items):
        v = convert_value(key, raw)
        group, _, name = key.partition(".")
        if group == "plant":
            plant_changes[name] = v
        elif group == "perturb":
            perturb[name] = v
        else:
            values[key] = v
    return values, plant_changes, perturb


def _items(items):
    if isinstance(items, Mapping):
        yield from ((str(k).strip(), v) for k, v in items.items())
        return
    if isinstance(items, str):
        items = [items]
    for item in items:
        if isinstance(item, str):
            if "=" not in item:
                raise TwinrotorInputError(f"{item!r}: expected KEY=VALUE")
            key, raw = item.split("=", 1)
            yield key.strip(), raw
        else:
            key, raw = item
            yield str(key).strip(), raw


def _to_float(key, raw):
    try:
        return float(raw)
    except (TypeError, ValueError):
        raise TwinrotorInputError(f"{key} = {raw!r}: not a number") from None


def schemes() -> tuple[str, ...]:
    """Names of the registered control schemes."""
    return SCHEMES.names()
