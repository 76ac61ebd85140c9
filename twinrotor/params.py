"""Every tunable number of a simulation, its unit and default, by dotted key.

A :class:`Config` groups the plant (what the controllers are designed for), the relative
perturbations of the *true* plant (what the simulation integrates), the controllers' parameter
dataclasses, the disturbance and the simulation settings. Keys are ``group.field``
(``pid.kp_pitch``, ``afc.inertia_scale``, ``disturbance.gain``, ``plant.m_h``,
``perturb.m_h``, ``sim.dt``); :func:`param_table` lists them with defaults and units and
:meth:`Config.with_overrides` applies ``KEY=VALUE`` strings.

Symbolic code never reads these dataclasses: :meth:`Config.vector` flattens them into the
numeric parameter vector ``P`` (layout :data:`LAYOUT`) that the closed-loop Functions take as an
input, so one compiled closed loop serves a whole sweep. Options that change the structure of the
loop (the fuzzy grid, the Kd rule table) are read at build time instead; :meth:`Config.build_key`
names them.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import field

import numpy as np

from twinrotor.errors import TwinrotorInputError
from twinrotor.model.plant import PARAM_NAMES, UNITS, Plant

__all__ = [
    "PIDParams", "AFCParams", "ILParams", "FLParams", "STParams", "DisturbanceParams",
    "SimParams", "Config", "LAYOUT", "DISTURBANCE_KINDS", "CONTROLLERS", "ST_POSITIVE",
    "MAX_STEPS", "param_table",
]

#: The five control schemes of the paper, by CLI name.
CONTROLLERS = ("pid", "pid-afc", "pid-afc-il", "pid-afc-fl", "st-pid-afc")
#: Keys that must be positive for st-pid-afc, whose Ki = Kp^2 / (rho Kd) divides by Kd.
ST_POSITIVE = ("pid.kd_pitch", "pid.kd_yaw", "st.kd_min")
#: At most this many samples in one run (about 28 h at 1 ms).
MAX_STEPS = 100_000_000
#: Disturbance kinds; "array" is a user-supplied signal.
DISTURBANCE_KINDS = ("none", "sine", "pulse", "random", "array")


def _f(default, unit, doc, choices=None, build=False):
    meta = {"unit": unit, "doc": doc}
    if choices:
        meta["choices"] = tuple(choices)
    if build:
        meta["build"] = True
    return field(default=default, metadata=meta)


@dataclasses.dataclass(frozen=True)
class PIDParams:
    """Parallel PID per axis (eq. 13) with the pitch gravity feed-forward (eq. 16).

    Gains are Table 4's, in volts per radian of error. The derivative is a backward difference at
    the sampling period, filtered by a first-order lag of time constant ``d_filter`` (0 = no
    filter); it acts on the error (default, as eq. 14) or on the measurement. The derivative
    memory starts from the initial error, so a step applied at t = 0 gives no derivative kick,
    like Simulink's Derivative block, whose first output is 0. The integral is a forward sum of
    e dt; anti-windup (stop integrating while the voltage saturates in the direction of the error)
    is off by default, as in the paper.
    """

    kp_pitch: float = _f(55.0, "V/rad", "proportional gain, pitch (Table 4)")
    ki_pitch: float = _f(30.0, "V/(rad s)", "integral gain, pitch (Table 4)")
    kd_pitch: float = _f(15.0, "V s/rad", "derivative gain, pitch (Table 4)")
    kp_yaw: float = _f(65.0, "V/rad", "proportional gain, yaw (Table 4)")
    ki_yaw: float = _f(35.0, "V/(rad s)", "integral gain, yaw (Table 4)")
    kd_yaw: float = _f(25.0, "V s/rad", "derivative gain, yaw (Table 4)")
    k_ff: float = _f(1.0, "-", "gravity feed-forward gain of eq. (16): 1 on, 0 off")
    derivative: str = _f("error", "-", "derivative acts on the error or the measurement",
                         choices=("error", "measurement"))
    d_filter: float = _f(0.0, "s", "time constant of the derivative's low-pass filter (0 = none)")
    anti_windup: str = _f("off", "-", "conditional integration while saturated",
                          choices=("off", "on"))


@dataclasses.dataclass(frozen=True)
class AFCParams:
    """Active force control (Hewit and Burdess; eqs 17-21).

    The estimated disturbance D' = T' - IN alpha' (eq. 20) is formed from the measured actuator
    torque T' = K u of the previous sample and the measured angular acceleration alpha', the
    backward difference of the measured rates over the previous sample (so both measurements are
    one sample old). Q* = WF D' is added to the PID's torque demand and mapped to voltages through
    the inverse of the controller's thrust-gain matrix.

    The estimated inertia IN defaults to the crude estimate J_p, J_y of Table 3 (the rotational
    inertias alone, without the m_h l_cm^2 term of the centre of mass): 0.0384 and 0.0432 kg m^2,
    about 44 % and 47 % of the model's effective inertias at theta = 0. ``inertia_scale`` > 0
    replaces it by that fraction of the model's effective inertias (eqs 7-8 at the initial pitch
    ``sim.theta0``, 0 by default);
    ``inertia_pitch``/``inertia_yaw`` > 0 set IN in kg m^2 directly (they win over both).

    The AFC estimate contains the gravity torque m g l cos(theta), which the pitch feed-forward
    also supplies. With ``ff_in_estimate`` = 0 (default) the feed-forward torque of the previous
    sample is subtracted from T', so the AFC estimates only what the feed-forward does not
    supply and gravity is compensated once. With 1, T' is the whole measured torque and gravity
    appears in both paths; the PID's integral then absorbs the excess.
    """

    weight_pitch: float = _f(1.0, "-", "weighting function WF, pitch (eq. 19)")
    weight_yaw: float = _f(1.0, "-", "weighting function WF, yaw (eq. 19)")
    inertia_scale: float = _f(0.0, "-", "IN as a fraction of the model's effective inertia "
                              "(0 = use the crude estimate J_p, J_y)")
    inertia_pitch: float = _f(0.0, "kg m^2", "IN for pitch, explicit (0 = from inertia_scale or crude)")
    inertia_yaw: float = _f(0.0, "kg m^2", "IN for yaw, explicit (0 = from inertia_scale or crude)")
    ff_in_estimate: float = _f(0.0, "-", "1: the feed-forward torque stays in T' (gravity "
                               "compensated twice); 0: subtracted from T'")


@dataclasses.dataclass(frozen=True)
class ILParams:
    """PD-type iterative learning of IN (eqs 22-24), one iteration per sample.

    IN_{k+1} = IN_k + phi e_k + psi (e_k - e_{k-1}) / dt, per axis, with e the tracking error in
    radians, IN clamped to [in_min, in_max] times the model's effective inertia. Stopping
    criterion: learning on an axis stops for good once |e| < ``stop_error`` (or after
    ``stop_time``).

    phi and psi are per-sample gains: the learning rate per second is phi / dt, so they scale
    with the sampling period. With phi = 0 the D term telescopes to IN_k = IN_0 +
    (psi / dt)(e_k - e_0) while learning is on.

    The paper leaves open whether an "iteration" is a sample or a repeated trial. It is a sample
    here: the learning acts within the one 30 s run the paper reports. The trial reading, one
    update of a constant IN per repeated run, amounts to searching IN over runs, which
    ``twinrotor sweep --axis afc.inertia_scale=...`` does directly (and ``twinrotor reproduce``
    fits IN that way); it is not offered as a separate law.
    """

    phi_pitch: float = _f(2e-4, "kg m^2/rad", "P learning parameter, pitch (per sample)")
    psi_pitch: float = _f(1e-6, "kg m^2 s/rad", "D learning parameter, pitch (per sample)")
    phi_yaw: float = _f(2e-4, "kg m^2/rad", "P learning parameter, yaw (per sample)")
    psi_yaw: float = _f(1e-6, "kg m^2 s/rad", "D learning parameter, yaw (per sample)")
    stop_error: float = _f(math.radians(0.4), "rad", "learning stops once |e| is below this")
    stop_time: float = _f(30.0, "s", "learning stops at this time at the latest")
    in_min: float = _f(0.2, "-", "lower bound of IN as a fraction of the model's effective inertia")
    in_max: float = _f(1.5, "-", "upper bound of IN as a fraction of the model's effective inertia")


@dataclasses.dataclass(frozen=True)
class FLParams:
    """Mamdani fuzzy estimate of IN from |e| and |y| (Table 1; :mod:`twinrotor.controllers.fuzzy`).

    Inputs are normalised by ``e_scale`` and ``y_scale`` and clamped to [0, 1]; the output n in
    [0, 1] maps to IN = J (in_min + n (in_max - in_min)), J the model's effective inertia.
    """

    e_scale: float = _f(math.radians(20.0), "rad", "|e| that counts as Large")
    y_scale: float = _f(math.radians(20.0), "rad", "|y| that counts as Large")
    in_min: float = _f(0.4, "-", "IN for the S level, as a fraction of the model's effective inertia")
    in_max: float = _f(1.0, "-", "IN for the L level, as a fraction of the model's effective inertia")
    grid: int = _f(41, "-", "points per axis of the lookup table", build=True)


@dataclasses.dataclass(frozen=True)
class STParams:
    """Fuzzy self-tuning PID (Zhao, Tomizuka and Isaka 1993; eqs 25-27) inside the AFC loop.

    e and de/dt are normalised by ``e_scale`` and ``de_scale`` and clamped to [-1, 1]; the
    normalised outputs kp_n, kd_n in [0, 1] map to Kp = Kp4 (kp_min + kp_n (kp_max - kp_min)),
    Kd likewise, with Kp4, Kd4 the Table 4 gains; Ki = Kp^2 / (rho Kd) (eq. 27).
    """

    e_scale: float = _f(math.radians(20.0), "rad", "error that counts as VL")
    de_scale: float = _f(1.0, "rad/s", "error rate that counts as VL")
    kp_min: float = _f(0.8, "-", "Kp at level S, times Table 4's Kp")
    kp_max: float = _f(1.6, "-", "Kp at level B, times Table 4's Kp")
    kd_min: float = _f(0.6, "-", "Kd at level S, times Table 4's Kd")
    kd_max: float = _f(1.2, "-", "Kd at level B, times Table 4's Kd")
    kd_rules: str = _f("paper", "-", "Kd rule table: the paper's Table 2 or Zhao et al.'s",
                       choices=("paper", "zhao"), build=True)
    grid: int = _f(41, "-", "points per axis of the lookup table", build=True)


@dataclasses.dataclass(frozen=True)
class DisturbanceParams:
    """External disturbance torques (section 4.1), d = gain * s(t) on each axis.

    The paper gives the amplitudes of s(t) in "rad", which is no torque unit: ``gain_pitch`` and
    ``gain_yaw`` (N m per unit of s) make the injection explicit. ``gain`` > 0 sets both axes.
    Their defaults are the least-squares fit of ``twinrotor reproduce`` to the paper's PID rows
    of Tables 5 and 6 (0.0761 and 0.0626 N m, rounded here to 0.076 and 0.063).
    """

    kind: str = _f("none", "-", "disturbance signal", choices=DISTURBANCE_KINDS)
    gain: float = _f(0.0, "N m", "injection gain for both axes (0 = use gain_pitch, gain_yaw)")
    gain_pitch: float = _f(0.076, "N m", "injection gain on pitch, per unit of the signal "
                           "(fitted to the paper's PID rows)")
    gain_yaw: float = _f(0.063, "N m", "injection gain on yaw, per unit of the signal "
                         "(fitted to the paper's PID rows)")
    sine_amplitude: float = _f(5.0, "-", "sine amplitude (the paper's '5 rad')")
    sine_frequency: float = _f(0.08, "Hz", "sine frequency")
    pulse_amplitude: float = _f(10.0, "-", "pulse amplitude (the paper's '10 rad')")
    pulse_period: float = _f(2.0, "s", "pulse period")
    pulse_width: float = _f(0.3, "-", "pulse width, fraction of the period")
    pulse_delay: float = _f(1.0, "s", "time of the first pulse")
    random_low: float = _f(-10.0, "-", "lower bound of the uniform random signal")
    random_high: float = _f(10.0, "-", "upper bound of the uniform random signal")
    random_hold: float = _f(0.1, "s", "hold time of each random value")
    smoothing: float = _f(0.0, "s", "time constant of a first-order lag on the signal (0 = none)")
    seed: int = _f(0, "-", "seed of the random signal")


@dataclasses.dataclass(frozen=True)
class SimParams:
    """Fixed-step simulation settings: a step of the references at t = 0 from rest."""

    dt: float = _f(1e-3, "s", "sampling period of the controller and step of RK4")
    duration: float = _f(30.0, "s", "simulated time")
    ref_pitch: float = _f(math.radians(20.0), "rad", "pitch reference (step at t = 0)")
    ref_yaw: float = _f(math.radians(20.0), "rad", "yaw reference (step at t = 0)")
    theta0: float = _f(0.0, "rad", "initial pitch")
    psi0: float = _f(0.0, "rad", "initial yaw")
    start_trimmed: float = _f(1.0, "-", "1: held at rest by the trim voltages before t = 0 "
                              "(the AFC's first measured torque); 0: zero voltages before t = 0")
    settle_band: float = _f(0.02, "-", "settling band, fraction of the step")
    sse_window: float = _f(0.0, "s", "steady-state error: mean |e| over this final window "
                           "(0 = |e| at the final sample)")


_GROUPS = {"pid": PIDParams, "afc": AFCParams, "il": ILParams, "fl": FLParams, "st": STParams,
           "disturbance": DisturbanceParams, "sim": SimParams}


def _numeric_fields(cls):
    return [f for f in dataclasses.fields(cls)
            if not f.metadata.get("build") and f.name not in ("kind", "seed")]


def _layout():
    names = [f"plant.{n}" for n in PARAM_NAMES]
    # the controllers' own model of the plant (what they were designed for)
    names += ["nom.ff_gain", "nom.K_00", "nom.K_01", "nom.K_10", "nom.K_11",
              "nom.Kinv_00", "nom.Kinv_01", "nom.Kinv_10", "nom.Kinv_11",
              "nom.J_pitch", "nom.J_yaw", "nom.in_pitch", "nom.in_yaw"]
    for g, cls in _GROUPS.items():
        for f in _numeric_fields(cls):
            names.append(f"{g}.{f.name}")
    names += ["disturbance.kind_code", "disturbance.seed_state", "sim.n_steps"]
    return tuple(names)


#: Names of the entries of the parameter vector ``P`` in order.
LAYOUT = _layout()


@dataclasses.dataclass(frozen=True)
class Config:
    """Everything a closed-loop simulation needs besides the controller's name."""

    plant: Plant = field(default_factory=Plant)
    perturb: dict = field(default_factory=dict)  # relative changes of the true plant, {field: fraction}
    pid: PIDParams = field(default_factory=PIDParams)
    afc: AFCParams = field(default_factory=AFCParams)
    il: ILParams = field(default_factory=ILParams)
    fl: FLParams = field(default_factory=FLParams)
    st: STParams = field(default_factory=STParams)
    disturbance: DisturbanceParams = field(default_factory=DisturbanceParams)
    sim: SimParams = field(default_factory=SimParams)

    def __post_init__(self):
        for g, cls in _GROUPS.items():
            _validate_group(g, getattr(self, g))
        for k, v in self.perturb.items():
            if k not in PARAM_NAMES:
                raise TwinrotorInputError(
                    f"unknown key perturb.{k}; valid: perturb.<plant field> ({', '.join(PARAM_NAMES)})")
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > -1.0):
                raise TwinrotorInputError(f"perturb.{k} = {v!r}: must be a fraction > -1")
        s = self.sim
        if not (s.dt > 0 and math.isfinite(s.dt)):
            raise TwinrotorInputError(f"sim.dt = {s.dt!r}: must be a positive number of seconds")
        if not (s.duration > 0 and math.isfinite(s.duration)):
            raise TwinrotorInputError(f"sim.duration = {s.duration!r}: must be positive (s)")
        if s.duration < 10 * s.dt:
            raise TwinrotorInputError(
                f"sim.duration = {s.duration} s is shorter than 10 steps of sim.dt = {s.dt} s")
        if s.dt > 0.05:
            raise TwinrotorInputError(
                f"sim.dt = {s.dt} s: too coarse for this plant and controller; use <= 0.05 s")
        n = s.duration / s.dt
        if n > MAX_STEPS:
            raise TwinrotorInputError(
                f"sim.duration / sim.dt = {n:.3g} samples: at most {MAX_STEPS:.0e} in one run")
        if abs(n - round(n)) > 1e-6 * n:
            raise TwinrotorInputError(
                f"sim.duration = {s.duration} s is not a whole number of steps of sim.dt = {s.dt} s")
        if self.sim.ref_pitch == self.sim.theta0 or self.sim.ref_yaw == self.sim.psi0:
            raise TwinrotorInputError("sim.ref_pitch/ref_yaw must differ from the initial angles "
                                      "(the metrics are those of a step)")
        d = self.disturbance
        if d.kind == "random" and not d.random_hold >= s.dt:
            raise TwinrotorInputError(
                f"disturbance.random_hold = {d.random_hold} s: must be at least sim.dt = {s.dt} s")

    # ----------------------------------------------------------------------------------------
    @property
    def n_steps(self) -> int:
        return int(round(self.sim.duration / self.sim.dt))

    def true_plant(self) -> Plant:
        """The plant the simulation integrates: :attr:`plant` with :attr:`perturb` applied."""
        if not self.perturb:
            return self.plant
        return self.plant.replace(**{k: getattr(self.plant, k) * (1.0 + v)
                                     for k, v in self.perturb.items()})

    def inertia_estimates(self) -> np.ndarray:
        """The AFC's IN (kg m^2) for pitch and yaw, as documented in :class:`AFCParams`."""
        a = self.afc
        J = self.plant.inertia(self.sim.theta0)
        est = np.array([self.plant.J_p, self.plant.J_y])
        if a.inertia_scale > 0:
            est = a.inertia_scale * J
        if a.inertia_pitch > 0:
            est[0] = a.inertia_pitch
        if a.inertia_yaw > 0:
            est[1] = a.inertia_yaw
        return est

    def vector(self) -> np.ndarray:
        """The parameter vector ``P`` in the order of :data:`LAYOUT`."""
        vals = {f"plant.{n}": v for n, v in zip(PARAM_NAMES, self.true_plant().vector())}
        nom = self.plant
        Kinv = np.linalg.inv(nom.K)
        J = nom.inertia(self.sim.theta0)
        IN = self.inertia_estimates()
        vals.update({
            "nom.ff_gain": nom.m_h * nom.g * nom.l_cm / nom.K_pp,
            "nom.K_00": nom.K_pp, "nom.K_01": nom.K_py, "nom.K_10": nom.K_yp, "nom.K_11": nom.K_yy,
            "nom.Kinv_00": Kinv[0, 0], "nom.Kinv_01": Kinv[0, 1],
            "nom.Kinv_10": Kinv[1, 0], "nom.Kinv_11": Kinv[1, 1],
            "nom.J_pitch": J[0], "nom.J_yaw": J[1], "nom.in_pitch": IN[0], "nom.in_yaw": IN[1],
        })
        for g, cls in _GROUPS.items():
            obj = getattr(self, g)
            for f in _numeric_fields(cls):
                v = getattr(obj, f.name)
                if "choices" in f.metadata:
                    v = float(f.metadata["choices"].index(v))
                vals[f"{g}.{f.name}"] = float(v)
        d = self.disturbance
        if d.gain > 0:
            vals["disturbance.gain_pitch"] = vals["disturbance.gain_yaw"] = d.gain
        vals["disturbance.kind_code"] = float(DISTURBANCE_KINDS.index(d.kind))
        vals["disturbance.seed_state"] = float(seed_state(d.seed))
        vals["sim.n_steps"] = float(self.n_steps)
        return np.array([vals[n] for n in LAYOUT], dtype=float)

    def build_key(self) -> tuple:
        """The options that change the structure of the loop (part of every build's identity)."""
        return (self.fl.grid, self.st.kd_rules, self.st.grid)

    def with_overrides(self, pairs) -> "Config":
        """A copy with ``KEY=VALUE`` strings (or (key, value) pairs) applied; validated."""
        groups = {g: {} for g in _GROUPS}
        plant_changes, perturb = {}, dict(self.perturb)
        for item in pairs:
            if isinstance(item, str):
                if "=" not in item:
                    raise TwinrotorInputError(f"--set {item!r}: expected KEY=VALUE")
                key, raw = item.split("=", 1)
            else:
                key, raw = item
            key = key.strip()
            group, _, name = key.partition(".")
            if group == "plant":
                if name not in PARAM_NAMES:
                    raise TwinrotorInputError(f"unknown key {key!r}; valid plant keys: "
                                              + ", ".join(f"plant.{n}" for n in PARAM_NAMES))
                plant_changes[name] = _to_float(key, raw)
            elif group == "perturb":
                if name not in PARAM_NAMES:
                    raise TwinrotorInputError(f"unknown key {key!r}; valid: "
                                              + ", ".join(f"perturb.{n}" for n in PARAM_NAMES))
                perturb[name] = _to_float(key, raw)
            elif group in _GROUPS:
                fields = {f.name: f for f in dataclasses.fields(_GROUPS[group])}
                if name not in fields:
                    raise TwinrotorInputError(
                        f"unknown key {key!r}; valid {group} keys: "
                        + ", ".join(f"{group}.{n}" for n in fields))
                groups[group][name] = _convert(key, fields[name], raw)
            else:
                raise TwinrotorInputError(
                    f"unknown key {key!r}; keys start with one of: "
                    + ", ".join(["plant", "perturb", *_GROUPS]) + " (see --list-params)")
        plant = self.plant.replace(**plant_changes) if plant_changes else self.plant
        changes = {g: dataclasses.replace(getattr(self, g), **v) for g, v in groups.items() if v}
        return dataclasses.replace(self, plant=plant, perturb=perturb, **changes)


def param_table(config: Config | None = None):
    """Rows ``(key, default, unit, doc)`` of every settable parameter."""
    config = config or Config()
    rows = [(f"plant.{n}", getattr(config.plant, n), UNITS[n], "plant parameter (Table 3)")
            for n in PARAM_NAMES]
    rows += [(f"perturb.{n}", 0.0, "-", "relative change of the true plant's field (0.1 = +10 %)")
             for n in PARAM_NAMES]
    for g, cls in _GROUPS.items():
        obj = getattr(config, g)
        for f in dataclasses.fields(cls):
            doc = f.metadata["doc"]
            if "choices" in f.metadata:
                doc += f" ({'|'.join(f.metadata['choices'])})"
            rows.append((f"{g}.{f.name}", getattr(obj, f.name), f.metadata["unit"], doc))
    return rows


def seed_state(seed: int) -> int:
    """The initial state in [1, 2^31 - 2] of the MINSTD generator for a seed."""
    m = 2147483647
    return int((int(seed) * 2654435761 + 12345) % (m - 1)) + 1


# ------------------------------------------------------------------------------------------------
def _validate_group(group, obj):
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        key = f"{group}.{f.name}"
        if "choices" in f.metadata:
            if v not in f.metadata["choices"]:
                raise TwinrotorInputError(
                    f"{key} = {v!r}: valid values are {', '.join(f.metadata['choices'])}")
            continue
        if f.name in ("seed", "grid"):
            if isinstance(v, bool) or not isinstance(v, int) or v < (0 if f.name == "seed" else 5):
                raise TwinrotorInputError(f"{key} = {v!r}: must be an integer"
                                          + (" >= 0" if f.name == "seed" else " >= 5"))
            continue
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise TwinrotorInputError(f"{key} = {v!r}: must be a finite number ({f.metadata['unit']})")
    _check_positive(group, obj)


_POSITIVE = {
    "pid": (), "afc": (), "il": ("stop_error", "in_max"),
    "fl": ("e_scale", "y_scale", "in_max"), "st": ("e_scale", "de_scale", "kp_max", "kd_max"),
    "disturbance": ("sine_frequency", "pulse_period", "pulse_width", "random_hold"),
    "sim": ("dt", "duration", "settle_band"),
}
_NON_NEGATIVE = {
    "pid": ("kp_pitch", "ki_pitch", "kd_pitch", "kp_yaw", "ki_yaw", "kd_yaw", "k_ff", "d_filter"),
    "afc": ("inertia_scale", "inertia_pitch", "inertia_yaw"),
    "il": ("stop_time", "in_min"), "fl": ("in_min",), "st": ("kp_min", "kd_min"),
    "disturbance": ("gain", "gain_pitch", "gain_yaw", "pulse_delay", "smoothing"),
    "sim": ("sse_window",),
}


def _check_positive(group, obj):
    for name in _POSITIVE.get(group, ()):
        v = getattr(obj, name)
        if not v > 0:
            raise TwinrotorInputError(f"{group}.{name} = {v!r}: must be positive")
    for name in _NON_NEGATIVE.get(group, ()):
        v = getattr(obj, name)
        if not v >= 0:
            raise TwinrotorInputError(f"{group}.{name} = {v!r}: must be >= 0")
    if group == "disturbance":
        if not obj.pulse_width < 1:
            raise TwinrotorInputError(f"disturbance.pulse_width = {obj.pulse_width}: must be in (0, 1)")
        if not obj.random_high > obj.random_low:
            raise TwinrotorInputError("disturbance.random_high must exceed disturbance.random_low")
    for name in ("ff_in_estimate", "start_trimmed"):
        if hasattr(obj, name) and not 0 <= getattr(obj, name) <= 1:
            raise TwinrotorInputError(f"{group}.{name} = {getattr(obj, name)!r}: must be 0 or 1 "
                                      "(or a blend in between)")
    for lo, hi in (("in_min", "in_max"), ("kp_min", "kp_max"), ("kd_min", "kd_max")):
        if hasattr(obj, lo) and not getattr(obj, lo) <= getattr(obj, hi):
            raise TwinrotorInputError(f"{group}.{lo} must not exceed {group}.{hi}")


def _to_float(key, raw):
    try:
        v = float(raw)
    except (TypeError, ValueError):
        raise TwinrotorInputError(f"{key} = {raw!r}: not a number") from None
    return v


def _convert(key, f, raw):
    if not isinstance(raw, str):
        return raw
    if "choices" in f.metadata:
        return raw.strip()
    if f.name in ("seed", "grid"):
        try:
            return int(raw)
        except ValueError:
            raise TwinrotorInputError(f"{key} = {raw!r}: must be an integer") from None
    return _to_float(key, raw)
