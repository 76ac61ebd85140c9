"""Declarations that components make about themselves, and the registries that collect them.

A *component* (a control scheme, a disturbance, a metric) says which parameters it owns
(:class:`Param`), which numbers it derives from the configuration (:class:`Derived`), which state
it carries (:class:`State`) and which signals it exposes (:class:`Signal`). Registering it
(:func:`register`) adds it to the registry of its kind (:data:`SCHEMES`, :data:`DISTURBANCES`,
:data:`METRICS`) and its parameters to :data:`PARAMS`; everything else (the configuration and its
validation, ``--list-params``, the CLI's choices, the layouts of the closed loop, sweep columns,
the analysis) reads these registries. Adding a component is adding one module that registers it.

Parameter keys are ``group.name`` (``pid.kp_pitch``); per-axis parameters end in ``_pitch`` and
``_yaw``, per-axis states and signals in ``_theta`` and ``_psi`` (:mod:`twinrotor.layout`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
import sys
from collections.abc import Callable, Iterable
from typing import Any

from twinrotor.errors import TwinrotorInputError
from twinrotor.layout import AXIS_SUFFIXES, PARAM_SUFFIXES

__all__ = [
    "Param", "Derived", "State", "Signal", "Output", "Component", "Size", "Registry", "ParamRegistry",
    "PARAMS", "SCHEMES", "DISTURBANCES", "METRICS", "REFERENCES", "register", "register_params", "unregister", "c_identifier", "identity", "code_identity", "code_identities", "describe", "generation", "load_plugin", "loaded_plugins",
    "axis_params", "axis_states", "axis_signals", "TABLES", "register_table", "MAX_MAGNITUDE",
    "bound_text", "recorded_config", "remember_reads", "replay_reads",
    "MAX_INTEGER", "ANGLE_SUFFIXES", "parse_quantity", "valid_suffixes",
]

#: A number whose declaration gives no bound is limited to ``|value| <= MAX_MAGNITUDE``: squares
#: and products of a few such numbers stay finite in double (the built-in parameters all declare
#: their own, physical, bounds; this is the net under a user's parameters).
MAX_MAGNITUDE = 1e12
#: An integer parameter without a declared bound is limited to ``|value| <= MAX_INTEGER`` (2^53:
#: exact in double, the type of the parameter vector ``P``).
MAX_INTEGER = 2 ** 53


@dataclasses.dataclass(frozen=True)
class Param:
    """One settable parameter.

    Parameters
    ----------
    key : str
        ``group.name``, e.g. ``"pid.kp_pitch"``.
    default
        Default value; its type fixes the parameter's type (float, int or, with ``choices``, str).
    unit : str
        SI unit (``"-"`` for none).
    doc : str
        One line: what it is, and where it comes from.
    choices : tuple of str or callable, optional
        The valid values of a text parameter (a callable is asked each time, e.g. a registry).
    lo, hi : float, optional
        Bounds. Every number is also finite, and a side
        without a bound is limited to :data:`MAX_MAGNITUDE` (:data:`MAX_INTEGER` for integers) in
        magnitude. The built-in parameters declare both bounds: the physically sensible range,
        with magnitudes whose squares and products stay finite in double.
    lo_open, hi_open : bool
        Make ``lo`` / ``hi`` strict bounds.
    integer : bool
        An integer parameter.
    build : bool
        Changes the structure of the generated loop (a table grid, a rule set): part of the build
        key, not an entry of ``P``.
    vector : bool
        Whether the value is an entry of the parameter vector ``P`` (text values as the index of
        their choice). Parameters read only through :class:`Derived` entries set it False.
    tunable : bool
        A gain that ``twinrotor tune`` may optimise.
    tune_range : (float, float), optional
        The factors of its starting value that ``twinrotor tune`` searches between (log-uniform;
        default :data:`twinrotor.tune.RANGE`, 0.25-4), inside ``lo`` and ``hi``.
    why : str
        Why the bounds are what they are (said when a value is refused).
    digest_optional : bool
        Left out of the configuration's digest (:meth:`twinrotor.params.Config.digest`) while it
        holds its default: a key added after results were computed with the behaviour its
        default gives, so that those results keep their digest.

    Examples
    --------
    >>> import twinrotor as tr
    >>> p = tr.Param("pdi.kp_pitch", 40.0, "V/rad", "proportional gain, pitch", lo=0.0,
    ...              tunable=True)
    >>> p.key, p.unit
    ('pdi.kp_pitch', 'V/rad')
    """

    key: str
    default: Any
    unit: str
    doc: str
    choices: Any = None
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    integer: bool = False
    build: bool = False
    vector: bool = True
    tunable: bool = False
    why: str = ""
    digest_optional: bool = False
    tune_range: tuple | None = None

    def __post_init__(self):
        if "." not in self.key:
            raise ValueError(f"parameter key {self.key!r} must be group.name")

    @property
    def group(self) -> str:
        return self.key.split(".", 1)[0]

    @property
    def name(self) -> str:
        return self.key.split(".", 1)[1]

    def valid_choices(self) -> tuple[str, ...] | None:
        """The valid values of a text parameter (None for a number)."""
        if self.choices is None:
            return None
        return tuple(self.choices() if callable(self.choices) else self.choices)

    def convert(self, raw):
        """The typed value of ``raw`` (a string from the command line, or already typed). A
        typed value converts to itself (a configuration converts its stored values again when
        it is made), so an override may be converted once or twice with the same result."""
        if hasattr(raw, "item") and type(raw).__module__ == "numpy":  # numpy scalars: builtins
            raw = raw.item()
        if self.choices is not None:
            return raw.strip() if isinstance(raw, str) else raw
        if self.integer:
            if isinstance(raw, str):
                try:
                    f = float(raw)
                except ValueError:
                    raise TwinrotorInputError(f"{self.key} = {raw!r}: must be an integer") from None
                if not f.is_integer():
                    raise TwinrotorInputError(f"{self.key} = {raw!r}: must be an integer")
                return int(f)
            if isinstance(raw, float) and raw.is_integer():
                return int(raw)
            return raw
        if isinstance(raw, str):
            return parse_quantity(self.key, raw, self.unit)
        if isinstance(raw, int) and not isinstance(raw, bool):
            try:
                return float(raw)
            except OverflowError:  # an integer of hundreds of digits
                raise TwinrotorInputError(f"{self.key} = {_short(raw)}: must be a finite number"
                                          f"{self._range_text()}") from None
        return raw

    def validate(self, value) -> None:
        """Raise :class:`TwinrotorInputError` naming the key if ``value`` is not valid."""
        choices = self.valid_choices()
        if choices is not None:
            if value not in choices:
                raise TwinrotorInputError(f"{self.key} = {_short(value)}: valid values are "
                                          f"{', '.join(choices)}")
            return
        if self.integer:
            if isinstance(value, bool) or not isinstance(value, int):
                raise TwinrotorInputError(f"{self.key} = {_short(value)}: must be an integer"
                                          f"{self._range_text()}")
        elif isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise TwinrotorInputError(f"{self.key} = {_short(value)}: must be a finite number"
                                      f"{self._range_text()}")
        lo, hi = self.bounds()
        ok = value > lo if self.lo_open and self.lo is not None else value >= lo
        ok &= value < hi if self.hi_open and self.hi is not None else value <= hi
        if not ok:
            raise TwinrotorInputError(f"{self.key} = {_short(value)}: must be{self._range_text()}"
                                      + (f" ({self.why})" if self.why else ""))

    def bounds(self) -> tuple:
        """``(lo, hi)``: the declared bounds, :data:`MAX_MAGNITUDE` (or :data:`MAX_INTEGER`) in
        magnitude where none is declared."""
        cap = MAX_INTEGER if self.integer else MAX_MAGNITUDE
        return (-cap if self.lo is None else self.lo, cap if self.hi is None else self.hi)

    def range_text(self) -> str | None:
        """The valid range as text, e.g. ``"[0, 100000]"``, ``"(0, 1e+06]"`` (None for a text
        parameter): what ``--list-params`` shows and the validator applies."""
        if self.valid_choices() is not None:
            return None
        lo, hi = self.bounds()
        if self.integer:
            a, b = str(int(lo)), str(int(hi))
        else:
            a, b = bound_text(lo, upper=False), bound_text(hi, upper=True)
        return (f"{'(' if self.lo_open and self.lo is not None else '['}{a}, {b}"
                f"{')' if self.hi_open and self.hi is not None else ']'}")

    def _range_text(self) -> str:
        if self.valid_choices() is not None:
            return ""
        return f" in {self.range_text()}" + (f" ({self.unit})" if self.unit != "-" else "")

    def as_vector_value(self, value) -> float:
        """The entry of ``P`` for ``value`` (the index of a text choice)."""
        choices = self.valid_choices()
        if choices is not None:
            return float(choices.index(value))
        return float(value)


def bound_text(v: float, upper: bool, digits: int = 6) -> str:
    """``v`` in ``digits`` significant digits, rounded toward the inside of the range it bounds
    (down for an upper bound, up for a lower one), so that a value copied from the printed range
    is accepted (pi/2 prints as 1.57079 for an upper bound, not 1.5708)."""
    if v == 0 or not math.isfinite(v):
        return f"{v:g}"
    x = float(f"{v:.{digits}g}")
    if (x > v) if upper else (x < v):
        step = 10.0 ** (math.floor(math.log10(abs(v))) - digits + 1)
        x = float(f"{(x - step) if upper else (x + step):.{digits}g}")
    return f"{x:.{digits}g}"


@dataclasses.dataclass(frozen=True)
class Derived:
    """An entry of ``P`` computed from the configuration (e.g. the AFC's estimated inertia).

    Parameters
    ----------
    key : str
        ``group.name`` like a parameter's.
    unit : str
        SI unit.
    doc : str
        One line: what it is.
    fn : callable
        ``fn(config) -> float``.

    Examples
    --------
    >>> import twinrotor as tr
    >>> d = tr.Derived("demo.twice_kp", "V/rad", "twice the pitch gain",
    ...                lambda c: 2 * c.value("pid.kp_pitch"))
    >>> d.fn(tr.Config().with_overrides({"pid.kp_pitch": 10.0}))
    20.0
    """

    key: str
    unit: str
    doc: str
    fn: Callable


@dataclasses.dataclass(frozen=True)
class State:
    """One entry of a component's state.

    Parameters
    ----------
    name : str
        Unique within the loop's state block of the component.
    unit, doc : str
    init : float
        Initial value when the component's ``init`` does not set it.
    frozen : bool
        Held at its operating value in the linear analysis (e.g. a learnt inertia): the entry is
        removed from the linear state and read as a constant.

    Examples
    --------
    >>> import twinrotor as tr
    >>> s = tr.State("in_hat", "kg m^2", "learnt inertia", init=0.04, frozen=True)
    >>> s.frozen
    True
    """

    name: str
    unit: str
    doc: str
    init: float = 0.0
    frozen: bool = False


@dataclasses.dataclass(frozen=True)
class Signal:
    """A logged signal (a controller's internal, a metric's per-sample value).

    Parameters
    ----------
    name : str
        Unique among the loop's logged signals.
    unit : str
        SI unit (``"-"`` for none).
    doc : str
        One line: what it is.

    Examples
    --------
    >>> import twinrotor as tr
    >>> tr.Signal("u_ff", "V", "gravity feed-forward").name
    'u_ff'
    """

    name: str
    unit: str
    doc: str


@dataclasses.dataclass(frozen=True)
class Output:
    """One number a metric reports per run (per axis for per-axis metrics).

    Parameters
    ----------
    name : str
        The metric's key (``pitch_`` / ``yaw_`` are prefixed for per-axis metrics).
    unit : str
        SI unit (``"-"`` for none).
    doc : str
        One line: what it measures.
    boolean : bool, default False
        A yes/no result (stored as 0/1).

    Examples
    --------
    >>> import twinrotor as tr
    >>> tr.Output("peak_rate", "rad/s", "largest |rate|").unit
    'rad/s'
    """

    name: str
    unit: str
    doc: str
    boolean: bool = False


#: The unit suffixes a value of an angle parameter may carry, by the declared (SI) unit, with
#: the factor to it: ``--set sim.ref_pitch=20deg``, ``0.35rad``; a bare number is in the
#: declared unit.
ANGLE_SUFFIXES = {
    "rad": {"rad": 1.0, "deg": math.pi / 180.0},
    "rad/s": {"rad/s": 1.0, "deg/s": math.pi / 180.0},
    "rad/s^2": {"rad/s^2": 1.0, "deg/s^2": math.pi / 180.0},
}

_QUANTITY = re.compile(r"\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(\S.*?)?\s*")


def valid_suffixes(unit: str) -> tuple[str, ...]:
    """The unit suffixes a value declared in ``unit`` accepts: ``deg``/``rad`` and their rates
    for an angle unit (:data:`ANGLE_SUFFIXES`), else the declared unit itself (none for ``-``)."""
    if unit in ANGLE_SUFFIXES:
        return tuple(ANGLE_SUFFIXES[unit])
    return () if unit in ("-", "") else (unit,)


def parse_quantity(key: str, text: str, unit: str) -> float:
    """The number ``text`` for the parameter ``key`` declared in ``unit``: a bare number is in
    ``unit``; a number with a suffix of :func:`valid_suffixes` is converted to it (``20deg``,
    ``20 deg`` -> 0.349... rad). Any other suffix is refused in one line naming the key, its
    unit and the valid suffixes."""
    try:
        return float(text)
    except ValueError:
        pass
    m = _QUANTITY.fullmatch(text)
    if not m or m.group(2) is None:
        raise TwinrotorInputError(f"{key} = {text!r}: not a number ({unit})")
    number, suffix = float(m.group(1)), m.group(2)
    if unit in ANGLE_SUFFIXES and suffix in ANGLE_SUFFIXES[unit]:
        return number * ANGLE_SUFFIXES[unit][suffix]
    if suffix == unit:
        return number
    valid = valid_suffixes(unit)
    raise TwinrotorInputError(
        f"{key} = {text!r}: unit {suffix!r} does not fit {key}, which is in {unit}; valid: a bare "
        + (f"number in {unit} or a suffix {', '.join(valid)}" if valid else
           "number (no unit suffix)")
        + ("" if unit in ANGLE_SUFFIXES else
           "; deg and rad are for the angle parameters (rad, rad/s, rad/s^2)"))


def _short(value) -> str:
    """``repr(value)``, cut to 40 characters (a 400-digit integer stays readable)."""
    text = repr(value)
    return text if len(text) <= 40 else f"{text[:20]}...({len(text)} characters)"


def axis_params(stem: str, defaults, unit: str, doc: str, **kw) -> tuple[Param, Param]:
    """Declare one parameter per axis: ``stem_pitch`` and ``stem_yaw``.

    Parameters
    ----------
    stem : str
        The key without its axis suffix, ``group.name`` (e.g. ``"pdi.kp"``).
    defaults : float or (float, float)
        One default for both axes, or ``(pitch, yaw)``.
    unit : str
        The unit of both (SI; ``"-"`` for none).
    doc : str
        What the parameter is; ``", pitch"`` and ``", yaw"`` are appended.
    **kw
        Further fields of :class:`Param` (``lo``, ``hi``, ``tunable``, ...), the same for both.

    Returns
    -------
    tuple of Param
        ``(stem_pitch, stem_yaw)``.

    Examples
    --------
    >>> import twinrotor as tr
    >>> [p.key for p in tr.axis_params("pdi.kp", (40.0, 50.0), "V/rad", "gain", lo=0.0)]
    ['pdi.kp_pitch', 'pdi.kp_yaw']
    """
    if not isinstance(defaults, (tuple, list)):
        defaults = (defaults, defaults)
    return tuple(Param(stem + s, d, unit, f"{doc}, {ax}", **kw)
                 for s, d, ax in zip(PARAM_SUFFIXES, defaults, ("pitch", "yaw")))


def axis_states(stem: str, unit: str, doc: str, init=0.0, frozen: bool = False) -> tuple[State, State]:
    """Declare one state entry per axis: ``stem_theta`` and ``stem_psi``.

    Parameters
    ----------
    stem : str
        The name without its axis suffix (e.g. ``"ie"``).
    unit : str
        The unit of both.
    doc : str
        What the state is; ``", pitch"`` and ``", yaw"`` are appended.
    init : float or (float, float), default 0.0
        The initial value, for both axes or ``(pitch, yaw)``.
    frozen : bool, default False
        Held at its operating value by the linear analysis (a scheduled or learnt value).

    Returns
    -------
    tuple of State
        ``(stem_theta, stem_psi)``.

    Examples
    --------
    >>> import twinrotor as tr
    >>> [s.name for s in tr.axis_states("ie", "rad s", "integral of the error")]
    ['ie_theta', 'ie_psi']
    """
    if not isinstance(init, (tuple, list)):
        init = (init, init)
    return tuple(State(stem + s, unit, f"{doc}, {ax}", i, frozen)
                 for s, i, ax in zip(AXIS_SUFFIXES, init, ("pitch", "yaw")))


def axis_signals(stem: str, unit: str, doc: str) -> tuple[Signal, Signal]:
    """Declare one logged signal per axis: ``stem_theta`` and ``stem_psi``.

    Parameters
    ----------
    stem : str
        The name without its axis suffix (e.g. ``"u_afc"``).
    unit : str
        The unit of both.
    doc : str
        What the signal is; ``", pitch"`` and ``", yaw"`` are appended.

    Returns
    -------
    tuple of Signal
        ``(stem_theta, stem_psi)``.

    Examples
    --------
    >>> import twinrotor as tr
    >>> [s.name for s in tr.axis_signals("u_ff", "V", "feed-forward")]
    ['u_ff_theta', 'u_ff_psi']
    """
    return tuple(Signal(stem + s, unit, f"{doc}, {ax}") for s, ax in zip(AXIS_SUFFIXES, ("pitch", "yaw")))


@dataclasses.dataclass(frozen=True)
class Size:
    """A part of the generated loop that a component accounts for
    (:meth:`Component.generated_size`).

    Parameters
    ----------
    operations : int
        CasADi instructions it adds to one step of the loop (what the generated C and its
        compile grow with).
    table_values : int
        Numbers of the lookup tables it adds (constant data in the C).
    driver : str
        The parameter key whose value makes this part grow (``"mpc.iterations"``), named when a
        build is refused; ``""`` for a part no parameter drives.
    """

    operations: int = 0
    table_values: int = 0
    driver: str = ""


class Component:
    """Base of every registered component: a name, a description and what it declares.

    Subclasses set ``kind`` (``"scheme"``, ``"disturbance"``, ``"metric"``, ``"reference"``) and fill the
    declarations; :meth:`check` validates a configuration's values across fields (one line naming
    the key, :class:`~twinrotor.errors.TwinrotorInputError`); :meth:`generated_size` estimates
    what it adds to the generated loop.
    """

    kind: str = ""
    name: str = ""
    description: str = ""
    params: tuple = ()
    derived: tuple = ()
    state: tuple = ()
    #: Operations of one step that nothing the component declares makes grow: what the default
    #: :meth:`generated_size` reports (0: a small step, within the loop's own allowance).
    operations: int = 0

    def check(self, values) -> None:
        """Cross-field checks of ``values`` (a mapping key -> typed value); default none."""

    def generated_size(self, build) -> tuple:
        """What this component adds to the generated loop under the build options ``build``
        (``{key: value}``, the ``Param(build=True)`` values), estimated from them alone, before
        anything is built: a tuple of :class:`Size` parts.

        The default, one part of :attr:`operations`, suits a component whose step does not grow
        with its parameters. One whose step does (an iteration count, a table grid, a chain of
        delays, substeps) overrides it, one part per parameter that drives it, so that a build
        over the limit is refused before it starts, naming that parameter
        (:mod:`twinrotor.codegen.size`, which also checks the built step's exact count).
        """
        return (Size(int(self.operations)),) if self.operations else ()

    def __repr__(self) -> str:
        return f"<{self.kind} {self.name!r}>"


def describe(component) -> str:
    """``"<file>: metric 'x'"`` (or without the file for built-ins), for messages."""
    src = getattr(component, "source", None)
    what = f"{component.kind} {component.name!r}"
    return f"{src}: {what}" if src else what


class Registry:
    """The registered components of one kind, by name, in registration order."""

    def __init__(self, kind: str):
        self.kind = kind
        self._items: dict[str, Component] = {}

    def add(self, item: Component, replace: bool = False) -> None:
        name = item.name
        if not name or not isinstance(name, str):
            raise TwinrotorInputError(f"a {self.kind} needs a non-empty name")
        if name in self._items and self._items[name] is not item and not replace:
            raise TwinrotorInputError(f"a {self.kind} named {name!r} is already registered")
        self._items[name] = item

    def __getitem__(self, name: str) -> Component:
        try:
            return self._items[name]
        except KeyError:
            raise TwinrotorInputError(
                f"unknown {self.kind} {name!r}; valid: {', '.join(self._items)}") from None

    def get(self, name, default=None):
        return self._items.get(name, default)

    def __contains__(self, name) -> bool:
        return name in self._items

    def __iter__(self):
        return iter(self._items.values())

    def __len__(self) -> int:
        return len(self._items)

    def names(self) -> tuple[str, ...]:
        """Registered names, in order."""
        return tuple(self._items)


class ParamRegistry:
    """Every declared parameter by key, the derived entries and the cross-field checks."""

    def __init__(self):
        self.params: dict[str, Param] = {}
        self.derived: dict[str, Derived] = {}
        self.checks: list[Callable] = []
        self.groups: list[str] = []

    def add_params(self, params: Iterable[Param], owner: str = "", replace: bool = False) -> None:
        for p in params:
            old = self.params.get(p.key)
            if old is not None and old != p and not replace:
                raise TwinrotorInputError(
                    f"parameter {p.key} is declared twice with different definitions"
                    + (f" (by {owner})" if owner else ""))
            self.params[p.key] = p
            if p.group not in self.groups:
                self.groups.append(p.group)

    def add_derived(self, derived: Iterable[Derived]) -> None:
        for d in derived:
            old = self.derived.get(d.key)
            if old is not None and old.fn is not d.fn:
                raise TwinrotorInputError(f"derived entry {d.key} is declared twice")
            self.derived[d.key] = d

    def add_check(self, fn: Callable) -> None:
        if fn not in self.checks:
            self.checks.append(fn)

    def __getitem__(self, key: str) -> Param:
        return self.params[key]

    def __contains__(self, key) -> bool:
        return key in self.params

    def in_group(self, group: str) -> list[Param]:
        """Parameters of ``group``, in declaration order."""
        return [p for p in self.params.values() if p.group == group]


#: Every declared parameter.
PARAMS = ParamRegistry()
#: Control schemes by name.
SCHEMES = Registry("controller")
#: Disturbances by name.
DISTURBANCES = Registry("disturbance")
#: Metrics by name.
METRICS = Registry("metric")
#: Reference generators by name.
REFERENCES = Registry("reference")

_KINDS = {"scheme": SCHEMES, "disturbance": DISTURBANCES, "metric": METRICS,
          "reference": REFERENCES}
_generation = [0]
#: The components the package registers itself, by id (:func:`code_identities`).
_BUILTIN: dict = {}


_NAME = __import__("re").compile(r"^[A-Za-z][A-Za-z0-9._+-]*$")


def c_identifier(name: str) -> str:
    """A C identifier for a component's name (runs of other characters become one ``_``)."""
    import re

    return re.sub(r"[^A-Za-z0-9]+", "_", name).strip("_") or "unnamed"


def register(component: Component, replace: bool = False) -> Component:
    """Register a component (a scheme, disturbance, metric or reference) and its parameters.

    Registering a new component changes the generation (:func:`generation`), so closed loops built
    before are rebuilt with it.

    Parameters
    ----------
    component : Component
        An instance of a :class:`~twinrotor.controllers.base.Scheme`,
        :class:`~twinrotor.disturbances.Disturbance`, :class:`~twinrotor.metrics.Metric` or
        :class:`~twinrotor.references.Reference` subclass.
    replace : bool, default False
        Replace a registered component of the same kind and name (else refused).

    Returns
    -------
    Component
        ``component`` itself.

    Raises
    ------
    TwinrotorInputError
        Not a component, a name that cannot be typed in a comma-separated list, a name or
        parameter key already taken (without ``replace``), or a metric output another metric
        reports.

    Examples
    --------
    >>> import twinrotor as tr
    >>> class Zero(tr.Disturbance):
    ...     name, description = "zero-demo", "no torque"
    ...     def signal(self, ctx):
    ...         return 0 * ctx.t, 0 * ctx.t
    >>> tr.register(Zero()).name in tr.DISTURBANCES   # doctest: +SKIP
    True
    """
    reg = _KINDS.get(getattr(component, "kind", None))
    if reg is None:
        raise TwinrotorInputError(f"{component!r} is not a scheme, disturbance, metric or reference")
    name = getattr(component, "name", "")
    if not isinstance(name, str) or not _NAME.match(name):
        raise TwinrotorInputError(
            f"{component.kind} name {name!r}: use a letter, then letters, digits, '.', '_', '+' "
            "or '-' (no spaces or commas: names are typed in comma-separated lists)")
    if component.kind == "metric":
        taken = {o.name: m.name for m in METRICS if m.name != name for o in m.outputs}
        clash = [o.name for o in component.outputs if o.name in taken]
        if clash:
            raise TwinrotorInputError(f"metric {name!r}: output {clash[0]!r} is already reported by "
                                      f"metric {taken[clash[0]]!r}; choose another output name")
    PARAMS.add_params(component.params, owner=f"{component.kind} {component.name}", replace=replace)
    PARAMS.add_derived(component.derived)
    PARAMS.add_check(component.check)
    reg.add(component, replace=replace)
    caller = sys._getframe(1).f_globals.get("__name__", "")
    if caller.startswith("twinrotor.") and getattr(component, "source", None) is None:
        _BUILTIN[id(component)] = component  # registered by the package itself, at its import
    _generation[0] += 1
    return component


def unregister(component: Component) -> None:
    """Remove a registered component (its parameters stay declared); for notebooks and tests."""
    reg = _KINDS[component.kind]
    if reg.get(component.name) is component:
        del reg._items[component.name]
    for key, ns in list(_LOADED.items()):
        if component in ns.get("COMPONENTS", ()) or ns.get("SCHEME") is component:
            del _LOADED[key]
    _generation[0] += 1


def identity(component: Component) -> str:
    """Text that changes when the component's code or declarations change: the source of its
    class (for components defined outside twinrotor) and its declarations."""
    import inspect

    cls = type(component)
    if cls.__module__.startswith("twinrotor.") and not cls.__module__.startswith("twinrotor_plugin"):
        return f"{cls.__module__}.{cls.__qualname__}"  # the package's source is hashed as a whole
    try:
        text = inspect.getsource(cls)
    except (OSError, TypeError):
        text = getattr(component, "source", "") or cls.__qualname__
    return "\n".join([text, repr(component.params), repr(component.state)])


def code_identity() -> str:
    """A hash of the package's source (and version): what the package computes changes only
    when it changes. Read once per process."""
    return _code_identity()


def code_identities(components) -> list[str] | None:
    """``identity`` text per component, for keys of cached results: one the package registered
    itself by its name and class (:func:`code_identity` covers its code), one from a user file
    by the SHA-256 of that file; None if a component's code cannot be named (registered in a
    session: its class or its construction may be the session's), so that nothing computed
    with it is cached across processes."""
    import hashlib

    out = []
    for c in components:
        src = getattr(c, "source", None)
        if src is not None:
            try:
                with open(src, "rb") as fh:
                    out.append(f"{c.kind} {c.name} {hashlib.sha256(fh.read()).hexdigest()}")
            except OSError:
                return None
        elif _BUILTIN.get(id(c)) is c:
            out.append(f"{c.kind} {c.name} {identity(c)}")
        else:
            return None
    return out


def loaded_plugins() -> tuple[str, ...]:
    """The user files loaded in this process whose components are still registered."""
    out = []
    for (path, _), ns in _LOADED.items():
        items = list(ns.get("COMPONENTS", ())) + ([ns["SCHEME"]] if "SCHEME" in ns else [])
        if any(_KINDS[i.kind].get(i.name) is i for i in items) and path not in out:
            out.append(path)
    return tuple(out)


def register_params(params: Iterable[Param], derived: Iterable[Derived] = (), check=None) -> None:
    """Register parameters that belong to no single component (the simulation settings)."""
    PARAMS.add_params(params)
    PARAMS.add_derived(derived)
    if check is not None:
        PARAMS.add_check(check)
    _generation[0] += 1


def generation() -> int:
    """A counter that changes whenever a component is registered."""
    return _generation[0]


_LOADED: dict = {}


def load_plugin(path) -> dict:
    """Run a user's Python file and register the components it defines.

    The file may define ``SCHEME`` (a scheme: what ``--controller FILE.py`` runs) and
    ``COMPONENTS`` (an iterable of schemes, disturbances, metrics and references). Loading the same
    file again (same content) returns the first result; a changed file replaces its components.

    Parameters
    ----------
    path : str or path
        The Python file.

    Returns
    -------
    dict
        The file's namespace (its module globals).

    Raises
    ------
    TwinrotorInputError
        No such file, a file that is not UTF-8, a syntax error, an exception while it runs, or a
        missing or wrong ``SCHEME`` / ``COMPONENTS``: one line naming the file.

    Examples
    --------
    >>> import twinrotor as tr
    >>> ns = tr.load_plugin("examples/custom_controller.py")
    >>> ns["SCHEME"].name
    'pd-ff-i'
    """
    import hashlib
    import importlib.util
    import sys
    import traceback
    from pathlib import Path

    p = Path(path).expanduser()
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise TwinrotorInputError(f"cannot read {path}: {exc.strerror}") from None
    key = (str(p.resolve()), hashlib.sha256(data).hexdigest())
    if key in _LOADED:
        return _LOADED[key]
    for old in [k for k in _LOADED if k[0] == key[0]]:  # the file changed: its new version wins
        del _LOADED[old]
    try:
        source = data.decode("utf-8")
    except UnicodeDecodeError:
        raise TwinrotorInputError(f"{path}: not a UTF-8 Python file") from None
    name = f"twinrotor_plugin_{key[1][:16]}"
    real = str(p.resolve())  # the name its frames carry (a relative path's lines found too)
    try:
        code = compile(source, real, "exec")
    except SyntaxError as exc:
        raise TwinrotorInputError(f"{path}, line {exc.lineno}: syntax error: {exc.msg}") from None
    module = importlib.util.module_from_spec(importlib.util.spec_from_loader(name, loader=None))
    module.__file__ = real
    sys.modules[name] = module
    try:
        exec(code, module.__dict__)
    except TwinrotorInputError as exc:
        raise TwinrotorInputError(f"{path}: {exc}") from None
    except (Exception, SystemExit) as exc:  # the user's code failed (or exited): where and what
        tb = [f for f in traceback.extract_tb(exc.__traceback__) if f.filename == real]
        where = f", line {tb[-1].lineno}" if tb else ""
        what = (f"exits when it is loaded (SystemExit {exc.code!r}); a plugin defines its "
                "components and returns" if isinstance(exc, SystemExit)
                else f"{type(exc).__name__}: {exc}")
        raise TwinrotorInputError(f"{path}{where}: {what}") from None
    ns = module.__dict__
    items = list(ns.get("COMPONENTS", ()))
    if "SCHEME" in ns:
        items.insert(0, ns["SCHEME"])
    if not items:
        raise TwinrotorInputError(f"{path}: defines neither SCHEME (a twinrotor.Scheme) nor "
                                  "COMPONENTS (schemes, disturbances, metrics)")
    src = str(p.resolve())
    for item in items:
        if getattr(item, "kind", None) not in _KINDS or isinstance(item, type):
            raise TwinrotorInputError(
                f"{path}: {item!r} is not a scheme, disturbance, metric or reference instance "
                "(SCHEME = MyScheme(), not the class)")
        item.source = src
        old = _KINDS[item.kind].get(getattr(item, "name", None))
        try:
            register(item, replace=old is not None and getattr(old, "source", None) == src)
        except TwinrotorInputError as exc:
            raise TwinrotorInputError(f"{path}: {exc}") from None
    _LOADED[key] = ns
    return ns


#: ``{interpolant name: (grids, values in CasADi's layout, number of outputs)}``: the linear
#: interpolants on uniform grids (``lookup_mode`` exact) that the loop calls, by the name of the
#: CasADi Function; the lane writer (:mod:`twinrotor.codegen.lanes`) writes them as index
#: arithmetic. A name must name one table's data (put the grid and rule set in it).
TABLES: dict[str, tuple] = {}


def register_table(name: str, grids, values, n_out: int) -> None:
    """Record the data of the linear interpolant ``name`` (see :data:`TABLES`)."""
    import numpy as np

    TABLES[name] = (tuple(np.asarray(g, dtype=float) for g in grids),
                    np.asarray(values, dtype=float).ravel(), int(n_out))


@functools.lru_cache(maxsize=None)
def _code_identity() -> str:
    import hashlib
    from pathlib import Path

    import twinrotor

    h = hashlib.sha256(twinrotor.__version__.encode())
    root = Path(twinrotor.__file__).parent
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def recorded_config(config):
    """The configuration ``config`` records the reads of (:meth:`twinrotor.params.Variants.evaluate`
    makes a new recording for each function it evaluates), else ``config`` itself: the object
    whose identity a memo of results per configuration keys them by, with
    :func:`remember_reads` and :func:`replay_reads` (so that a result computed once counts its
    reads in every recording that uses it)."""
    if getattr(type(config), "_records_reads", False):
        return object.__getattribute__(config, "_records")
    return config


def remember_reads(config, compute):
    """``(compute(), keys of config it read)`` where ``config`` records its reads (its type says
    ``_records_reads``: :meth:`twinrotor.params.Variants.evaluate`; the keys are also counted as
    read there), else ``(compute(), None)``: for a memo of results per configuration
    (:func:`recorded_config`), which gives the keys back with :func:`replay_reads` when it
    returns a remembered result."""
    if not getattr(type(config), "_records_reads", False):
        return compute(), None
    outer = object.__getattribute__(config, "_reads")
    inner = set()
    object.__setattr__(config, "_reads", inner)
    try:
        value = compute()
    finally:
        object.__setattr__(config, "_reads", outer)
    outer |= inner
    return value, frozenset(inner)


def replay_reads(config, reads) -> None:
    """Count ``reads`` (:func:`remember_reads`) as read of ``config`` when it records its reads."""
    if reads and getattr(type(config), "_records_reads", False):
        object.__getattribute__(config, "_reads").update(reads)
