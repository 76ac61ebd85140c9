"""Plant parameters of the 2-DOF (Quanser-type) twin-rotor helicopter.

One frozen dataclass :class:`Plant` holds every physical parameter in SI units. Symbolic code
never reads the dataclass: it takes :meth:`Plant.vector` as a Function input, so one derived or
compiled artifact serves a whole parameter sweep.

Presets
-------
``"quanser"`` (default)
    Table 3 of Abdelmaksoud, Mailah and Abdallah (2021), which quotes Xin, Qin and Sun (2019),
    Mech. Syst. Signal Process. 116, 843-857. These are the Quanser 2-DOF helicopter
    specification values (Quanser 2-DOF Helicopter User Manual, Table 2).
``"quanser-reference-manual"``
    The older set that circulates with the Quanser 2-DOF Helicopter Reference Manual and papers
    built on it: J_p = 0.0178 kg m^2 and J_y = 0.0084 kg m^2, all other values as in Table 3.

The voltage limits (+/-24 V pitch, +/-15 V yaw) and the pitch range (+/-40.5 deg) are those of
section 4.2 of the paper (after Xin et al. 2019). The pitch range is recorded for analysis and
reporting; the dynamics do not model the mechanical stops.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from twinrotor.components import bound_text
from twinrotor.errors import TwinrotorInputError
from twinrotor.limits import MAX_DEPTH, check_depth

__all__ = ["Plant", "PRESETS", "PARAM_NAMES", "UNITS", "RANGES", "preset", "load_plant", "save_plant",
           "hover_voltages", "read_toml"]


@dataclasses.dataclass(frozen=True)
class Plant:
    """Physical parameters of the twin-rotor helicopter (SI units, angles in radians).

    The defaults are Table 3 of Abdelmaksoud, Mailah and Abdallah (2021); :data:`PRESETS` holds
    other rigs' values. Every field is checked against its range (:data:`RANGES`) on construction.

    Parameters
    ----------
    g : float, default 9.81
        Gravitational acceleration (m/s^2).
    K_pp : float, default 0.2040
        Thrust torque on pitch from the pitch rotor (N m/V).
    K_py : float, default 0.0068
        Cross torque on pitch from the yaw rotor (N m/V).
    K_yp : float, default 0.0219
        Cross torque on yaw from the pitch rotor (N m/V).
    K_yy : float, default 0.0720
        Thrust torque on yaw from the yaw rotor (N m/V).
    D_p : float, default 0.8
        Pitch viscous damping (N m s/rad).
    D_y : float, default 0.318
        Yaw viscous damping (N m s/rad).
    m_h : float, default 1.3872
        Total moving mass (kg).
    l_cm : float, default 0.186
        Centre-of-mass distance from the pitch axis (m).
    J_p : float, default 0.0384
        Equivalent moment of inertia about the pitch axis (kg m^2).
    J_y : float, default 0.0432
        Equivalent moment of inertia about the yaw axis (kg m^2).
    u_p_max : float, default 24.0
        Pitch motor voltage limit, symmetric (V).
    u_y_max : float, default 15.0
        Yaw motor voltage limit, symmetric (V).
    theta_max : float, default radians(40.5)
        Mechanical pitch range, symmetric (rad).

    Raises
    ------
    TwinrotorInputError
        A field that is not a number, not finite or outside its range, naming it.

    Examples
    --------
    >>> import twinrotor as tr
    >>> heavier = tr.Plant(m_h=1.5)
    >>> tr.Config(plant=heavier).plant.m_h
    1.5
    """

    g: float = 9.81  # m/s^2, gravitational acceleration
    K_pp: float = 0.2040  # N m/V, thrust torque on pitch from the pitch rotor
    K_py: float = 0.0068  # N m/V, cross torque on pitch from the yaw rotor
    K_yp: float = 0.0219  # N m/V, cross torque on yaw from the pitch rotor
    K_yy: float = 0.0720  # N m/V, thrust torque on yaw from the yaw rotor
    D_p: float = 0.8  # N m s/rad, pitch viscous damping
    D_y: float = 0.318  # N m s/rad, yaw viscous damping
    m_h: float = 1.3872  # kg, total moving mass
    l_cm: float = 0.186  # m, centre-of-mass distance from the pitch axis
    J_p: float = 0.0384  # kg m^2, equivalent moment of inertia about the pitch axis
    J_y: float = 0.0432  # kg m^2, equivalent moment of inertia about the yaw axis
    u_p_max: float = 24.0  # V, pitch motor voltage limit (symmetric)
    u_y_max: float = 15.0  # V, yaw motor voltage limit (symmetric)
    theta_max: float = math.radians(40.5)  # rad, mechanical pitch range (symmetric)

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
                raise TwinrotorInputError(
                    f"plant.{f.name} = {v!r}: must be a number ({_UNITS[f.name]})")
            lo, hi = RANGES[f.name]
            try:
                x = float(v)
            except OverflowError:  # an integer of hundreds of digits
                x = math.inf
            if not (math.isfinite(x) and lo <= x <= hi):
                text = repr(v) if len(repr(v)) <= 40 else f"{repr(v)[:20]}..."
                raise TwinrotorInputError(
                    f"plant.{f.name} = {text}: must be {'finite and ' if not math.isfinite(x) else ''}"
                    f"in [{bound_text(lo, False)}, {bound_text(hi, True)}] ({_UNITS[f.name]})")
            object.__setattr__(self, f.name, x)
        det = self.K_pp * self.K_yy - self.K_py * self.K_yp
        if det <= 0.0:
            raise TwinrotorInputError(
                f"plant thrust-gain matrix [[K_pp, K_py], [K_yp, K_yy]] has determinant {det:g}:"
                " it must be positive (each rotor must dominate its own axis)")

    def vector(self) -> np.ndarray:
        """The numeric parameter vector ``p`` in the order of :data:`PARAM_NAMES`."""
        return np.array([getattr(self, n) for n in PARAM_NAMES], dtype=float)

    def replace(self, **changes) -> "Plant":
        """A copy with some fields changed (validated like the original)."""
        unknown = sorted(set(changes) - set(PARAM_NAMES))
        if unknown:
            raise TwinrotorInputError(
                f"unknown plant field(s) {', '.join(unknown)}; valid: {', '.join(PARAM_NAMES)}")
        return dataclasses.replace(self, **changes)

    @property
    def K(self) -> np.ndarray:
        """Thrust-gain matrix (N m/V): torques = K @ [u_theta, u_psi] (eq. 4)."""
        return np.array([[self.K_pp, self.K_py], [self.K_yp, self.K_yy]])

    @property
    def u_max(self) -> np.ndarray:
        """Voltage limits (V) as [pitch, yaw]."""
        return np.array([self.u_p_max, self.u_y_max])

    def inertia(self, theta: float = 0.0) -> np.ndarray:
        """Effective inertias (kg m^2) of pitch and yaw at pitch angle ``theta`` (rad), eqs (7)-(8)."""
        ml2 = self.m_h * self.l_cm**2
        return np.array([self.J_p + ml2, self.J_y + ml2 * math.cos(theta) ** 2])


#: Field names in the order of :meth:`Plant.vector`.
PARAM_NAMES = tuple(f.name for f in dataclasses.fields(Plant))

#: The valid range ``(lo, hi)`` of each field, both included: the physical sign, and magnitudes
#: that cover any bench-top twin-rotor (and generous room around it) while the products the model
#: forms (m_h l_cm^2, m_h g l_cm, K u_max, D / J) stay finite in double.
RANGES = {
    "g": (0.01, 100.0),  # m/s^2: gravity pulls down
    "K_pp": (1e-6, 100.0), "K_yy": (1e-6, 100.0),  # N m/V: each rotor pushes its own axis
    "K_py": (-100.0, 100.0), "K_yp": (-100.0, 100.0),  # N m/V: cross torques, either sign
    "D_p": (1e-6, 1e3), "D_y": (1e-6, 1e3),  # N m s/rad: damping dissipates
    "m_h": (1e-3, 1e3),  # kg
    "l_cm": (1e-4, 10.0),  # m: the centre of mass below the pitch axis is a different rig
    "J_p": (1e-6, 1e3), "J_y": (1e-6, 1e3),  # kg m^2
    "u_p_max": (1e-3, 1e12), "u_y_max": (1e-3, 1e12),  # V (1e12: never saturated)
    "theta_max": (1e-3, math.pi / 2),  # rad: the pitch range stays below vertical
}
_UNITS = {
    "g": "m/s^2", "K_pp": "N m/V", "K_py": "N m/V", "K_yp": "N m/V", "K_yy": "N m/V",
    "D_p": "N m s/rad", "D_y": "N m s/rad", "m_h": "kg", "l_cm": "m", "J_p": "kg m^2",
    "J_y": "kg m^2", "u_p_max": "V", "u_y_max": "V", "theta_max": "rad",
}
UNITS = dict(_UNITS)

#: Named parameter sets from the literature (see the module docstring for sources).
PRESETS = {
    "quanser": Plant(),
    "quanser-reference-manual": Plant(J_p=0.0178, J_y=0.0084),
}


def preset(name: str) -> Plant:
    """The preset ``name`` (one of :data:`PRESETS`)."""
    try:
        return PRESETS[name]
    except (KeyError, TypeError):
        raise TwinrotorInputError(
            f"unknown plant preset {name!r}; valid: {', '.join(PRESETS)}") from None


def load_plant(path) -> Plant:
    """Read a plant from a TOML file.

    The file holds every field of :class:`Plant` as ``name = value`` (SI units), optionally under
    a ``[plant]`` table; ``preset = "NAME"`` (:data:`PRESETS`) may stand in for the fields not
    given.

    Parameters
    ----------
    path : str or path
        The TOML file.

    Returns
    -------
    Plant
        The plant, validated.

    Raises
    ------
    TwinrotorInputError
        A missing or unknown key, or a non-numeric, non-finite or non-positive value, naming it.

    Examples
    --------
    >>> import twinrotor as tr
    >>> plant = tr.load_plant("my_rig.toml")    # doctest: +SKIP
    >>> tr.Config(plant=plant).plant.J_p       # doctest: +SKIP
    """
    path = Path(path)
    data = read_toml(path, "plant file")
    if "plant" in data and isinstance(data["plant"], dict):
        data = data["plant"]
    base = None
    if "preset" in data:
        name = data.pop("preset")
        if not isinstance(name, str):
            raise TwinrotorInputError(f"plant file {path}: preset = {name!r} must be a preset's "
                                      f"name: {', '.join(PRESETS)}")
        base = preset(name)
    unknown = sorted(set(data) - set(PARAM_NAMES))
    if unknown:
        raise TwinrotorInputError(
            f"plant file {path}: unknown key(s) {', '.join(unknown)}; valid: {', '.join(PARAM_NAMES)}")
    if base is None:
        missing = [n for n in PARAM_NAMES if n not in data]
        if missing:
            raise TwinrotorInputError(
                f"plant file {path}: missing key(s) {', '.join(missing)}"
                " (give every field, or preset = \"quanser\" for the defaults)")
        base = Plant()
    try:
        return dataclasses.replace(base, **data)
    except TwinrotorInputError as exc:
        raise TwinrotorInputError(f"plant file {path}: {exc}") from None


def save_plant(plant: Plant, path) -> None:
    """Write ``plant`` as TOML (every field, SI units in comments)."""
    lines = ["# twinrotor plant parameters, SI units", "[plant]"]
    for n in PARAM_NAMES:
        lines.append(f"{n} = {getattr(plant, n)!r}  # {_UNITS[n]}")
    from twinrotor.outdir import write_text

    write_text(Path(path), "\n".join(lines) + "\n")  # atomically


def read_toml(path, what: str) -> dict:
    """The TOML file ``path`` as a dict; any problem (unreadable, not UTF-8, not TOML) is one
    :class:`TwinrotorInputError` naming ``what`` and the file."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as exc:
        raise TwinrotorInputError(f"cannot read {what} {path}: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise TwinrotorInputError(f"{what} {path} is not UTF-8 text (a TOML file is)") from None
    try:
        data = _toml_loads(text)
    except RecursionError:
        raise TwinrotorInputError(f"{what} {path}: nested more than {MAX_DEPTH} levels deep "
                                  f"(arrays or tables within each other); valid: at most "
                                  f"{MAX_DEPTH}") from None
    except ValueError as exc:
        raise TwinrotorInputError(f"{what} {path} is not valid TOML: {exc}") from None
    return check_depth(data, f"{what} {path}")


def _toml_loads(text):
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(str(exc)) from None


def hover_voltages(plant: Plant, theta: float = 0.0) -> np.ndarray:
    """Voltages (V) that hold pitch ``theta`` (rad) at rest: K u = [m g l_cm cos(theta), 0]."""
    rhs = np.array([plant.m_h * plant.g * plant.l_cm * math.cos(theta), 0.0])
    return np.linalg.solve(plant.K, rhs)
