"""The rig's hardware around the rigid-body model: encoders, rotor thrust lag, mechanical stops,
Coulomb friction.

Everything here is off by default: the loop then is the paper's (the controller reads the exact
state, the thrust follows the voltage instantly, pitch is unbounded). Each part is switched on by a
build option (it changes the structure of the generated loop) and has run-time parameters;
``--rig quanser`` (:mod:`twinrotor.rig`) switches them all on with the Quanser values.

Sensors (group ``sensor``, ``sensor.model`` = ``ideal`` | ``encoder``)
    ``encoder``: each angle is read by a quadrature encoder of ``sensor.counts_*`` counts per
    revolution, quantised to q = 2 pi / counts as q floor(angle / q + 1/2) (an encoder zeroed at a
    count boundary), plus an optional bias ``sensor.bias_*`` (rad) and white Gaussian noise of
    standard deviation ``sensor.noise_*`` (rad; Box-Muller on two MINSTD streams seeded by
    ``sensor.seed``), added before quantisation. Defaults: the Quanser 2DOF Helicopter's
    4096 counts/rev on pitch (0.0879 deg) and 8192 on yaw (0.0439 deg) (user manual, Sec. 2.1.4).
    The controller receives the measured angles; the rates it is handed are the true ones, which
    only the ``exact`` estimator reads (:mod:`twinrotor.controllers.estimators`).

Actuators (group ``actuator``, ``actuator.model`` = ``ideal`` | ``lag``)
    ``lag``: each rotor's thrust follows its voltage through a first-order lag, v' = (u_dz - v) /
    tau (``actuator.tau_*``), integrated with the rigid body by RK4 (the thrust torques are K v);
    u_dz is the saturated voltage through an optional dead zone of half-width
    ``actuator.deadzone_*`` (V): u_dz = sign(u) max(|u| - dz, 0). The manual gives no thrust time
    constant; the default 0.05 s is the order of the mechanical time constant J_r R_m / k_t^2 of
    the pitch motor (R_m 0.83 ohm, k_t 0.0182 N m/A, manual Table 3) with an 8-inch propeller of
    about 2e-5 kg m^2 (0.05 s); aerodynamic drag makes the real one shorter. A parameter: measure
    it on your rig (a voltage step, the thrust's rise time / 2.2).

Mechanical stops (group ``stops``, ``stops.model`` = ``off`` | ``on``)
    ``on``: pitch is limited to +/- ``plant.theta_max`` (40.5 deg on the rig) by an impact law
    applied after each RK4 step: a state past a stop is put on it, and a rate into the stop is
    reversed and scaled by the restitution ``stops.restitution`` (0 = inelastic, the default; a
    rate away from the stop is kept). Resting on a stop with the torque pushing into it is
    therefore exact (the projection holds the angle, the rate is 0), and the law is stable at any
    step. Yaw has no stop (the rig's slip ring lets it turn freely).

Friction (group ``friction``, ``friction.model`` = ``viscous`` | ``coulomb``)
    ``viscous``: only the plant's damping D_p, D_y. ``coulomb``: besides, a Coulomb friction
    torque -F_c tanh(w / w_eps) on each axis (``friction.coulomb_*``, N m; w the axis rate,
    w_eps = :data:`COULOMB_RATE` = 0.01 rad/s, a smooth sign that RK4 and the identification's
    derivatives can take). It enters the derived model's generalised forces through the
    disturbance input d of :func:`~twinrotor.model.derive.derive_dynamics` (additive, eq. 5), at
    every RK4 stage. ``identify --coulomb`` estimates F_c.
"""

from __future__ import annotations

import functools
import math

import casadi as ca

from twinrotor.components import Param, axis_params
from twinrotor.model.derive import derive_dynamics
from twinrotor.model.plant import PARAM_NAMES

__all__ = ["start_angle", "SENSOR_PARAMS", "ACTUATOR_PARAMS", "STOP_PARAMS", "FRICTION_PARAMS",
           "HARDWARE_PARAMS", "HARDWARE_BUILD", "HW_KEYS", "COULOMB_RATE", "QUANSER_COUNTS",
           "encoder", "deadzone", "coulomb_torque", "plant_step", "apply_stops"]

#: Encoder counts per revolution of the Quanser 2DOF Helicopter (pitch, yaw), user manual 2.1.4.
QUANSER_COUNTS = (4096, 8192)

SENSOR_PARAMS = (
    Param("sensor.model", "ideal", "-", "what the controller reads: the exact angles (ideal) or "
          "encoder counts (encoder: quantised, with optional noise and bias)",
          choices=("ideal", "encoder"), build=True),
    *axis_params("sensor.counts", QUANSER_COUNTS, "counts/rev", "encoder resolution "
                 "(Quanser manual 2.1.4)", lo=1.0, hi=1e9),
    *axis_params("sensor.noise", 0.0, "rad", "standard deviation of white measurement noise",
                 lo=0.0, hi=10.0),
    *axis_params("sensor.bias", 0.0, "rad", "constant measurement offset", lo=-10.0,
                 hi=10.0),
    Param("sensor.seed", 0, "-", "seed of the measurement noise", integer=True, lo=0,
          hi=2 ** 31 - 2, why="a seed of the MINSTD generator"),
)
ACTUATOR_PARAMS = (
    Param("actuator.model", "ideal", "-", "thrust follows the voltage instantly (ideal) or "
          "through a first-order lag per rotor (lag), with an optional dead zone",
          choices=("ideal", "lag"), build=True),
    *axis_params("actuator.tau", 0.05, "s", "rotor thrust time constant (estimate, module "
                 "docstring)", lo=1e-4, hi=10.0),
    *axis_params("actuator.deadzone", 0.0, "V", "half-width of the voltage dead zone", lo=0.0,
                 hi=1e3),
)
STOP_PARAMS = (
    Param("stops.model", "off", "-", "pitch limited to +/- plant.theta_max by mechanical stops "
          "(on) or unbounded (off)", choices=("off", "on"), build=True),
    Param("stops.restitution", 0.0, "-", "coefficient of restitution of the pitch stops "
          "(0 inelastic, 1 elastic)", lo=0.0, hi=1.0),
)
FRICTION_PARAMS = (
    Param("friction.model", "viscous", "-", "the axes' friction: the plant's viscous damping "
          "alone (viscous) or with a Coulomb torque -F_c tanh(w / 0.01 rad/s) per axis (coulomb)",
          choices=("viscous", "coulomb"), build=True),
    *axis_params("friction.coulomb", 0.0, "N m", "Coulomb friction torque F_c (with "
                 "friction.model = coulomb)", lo=0.0, hi=1e3),
)
HARDWARE_PARAMS = SENSOR_PARAMS + ACTUATOR_PARAMS + STOP_PARAMS + FRICTION_PARAMS
#: The run-time hardware vector ``hw`` of :func:`plant_step`, in order.
HW_KEYS = ("actuator.tau_pitch", "actuator.tau_yaw", "actuator.deadzone_pitch",
           "actuator.deadzone_yaw", "stops.restitution", "friction.coulomb_pitch",
           "friction.coulomb_yaw")
#: w_eps of the smooth Coulomb friction -F_c tanh(w / w_eps) (rad/s).
COULOMB_RATE = 0.01
#: The build options of the hardware (they shape the generated loop).
HARDWARE_BUILD = tuple(p.key for p in HARDWARE_PARAMS if p.build)

_M = 2147483647.0  # MINSTD modulus 2^31 - 1
_A = 16807.0


def _minstd(s):
    x = _A * s  # < 2^46: exact in double
    return x - _M * ca.floor(x / _M)


@functools.lru_cache(maxsize=None)
def encoder() -> ca.Function:
    """``encoder(angles, ns, counts, noise, bias) -> (measured, ns_next)``, both axes.

    ``ns`` = the two MINSTD states of the noise (module docstring); ``counts`` (counts/rev),
    ``noise`` (rad, standard deviation), ``bias`` (rad) per axis.
    """
    ang, ns = ca.SX.sym("angles", 2), ca.SX.sym("ns", 2)
    counts, noise, bias = ca.SX.sym("counts", 2), ca.SX.sym("noise", 2), ca.SX.sym("bias", 2)
    s1, s2 = _minstd(ns[0]), _minstd(ns[1])
    u1, u2 = s1 / _M, s2 / _M  # in (0, 1)
    rad = ca.sqrt(-2.0 * ca.log(u1))
    g = ca.vertcat(rad * ca.cos(2 * math.pi * u2), rad * ca.sin(2 * math.pi * u2))  # Box-Muller
    q = 2 * math.pi / counts
    raw = ang + bias + noise * g
    meas = q * ca.floor(raw / q + 0.5)  # round half up
    return ca.Function("encoder", [ang, ns, counts, noise, bias], [meas, ca.vertcat(s1, s2)],
                       ["angles", "ns", "counts", "noise", "bias"], ["measured", "ns_next"])


def deadzone(u, dz):
    """sign(u) max(|u| - dz, 0), elementwise (V); dz = 0 returns u exactly."""
    return ca.sign(u) * ca.fmax(ca.fabs(u) - dz, 0)


def coulomb_torque(x, fc):
    """The Coulomb friction torques -F_c tanh(w / w_eps) (N m) of a state x (module docstring)."""
    return -fc * ca.tanh(x[2:4] / COULOMB_RATE)


@functools.lru_cache(maxsize=None)
def plant_step(lag: bool, stops: bool, coulomb: bool = False) -> ca.Function:
    """``rig_step(x, v, u, d, p, hw, h) -> (x_next, v_next, xdot)``: one RK4 step of the rigid
    body (and, with ``lag``, of the rotors' thrust voltages v) with u held, then the stops.

    ``hw`` = the values of :data:`HW_KEYS` (tau_pitch, tau_yaw, deadzone_pitch, deadzone_yaw,
    restitution, coulomb_pitch, coulomb_yaw); without ``lag`` the thrust voltages are u itself (v
    is passed through) and the dead zone does not act; without ``coulomb`` the Coulomb entries are
    not read. ``xdot`` is RK4's first stage (the accelerations the loop logs).
    """
    x, v, u, d = ca.SX.sym("x", 4), ca.SX.sym("v", 2), ca.SX.sym("u", 2), ca.SX.sym("d", 2)
    p, hw, h = ca.SX.sym("p", len(PARAM_NAMES)), ca.SX.sym("hw", len(HW_KEYS)), ca.SX.sym("h")
    ode = derive_dynamics()
    if coulomb:
        def f(xs, us, ds, ps):  # the friction torque is a generalised force, as d (eq. 5)
            return ode(xs, us, ds + coulomb_torque(xs, hw[5:7]), ps)
    else:
        f = ode
    if lag:
        tau, target = hw[0:2], deadzone(u, hw[2:4])

        def F(xa):
            xs, vs = xa[:4], xa[4:]
            return ca.vertcat(f(xs, vs, d, p), (target - vs) / tau)

        xa = ca.vertcat(x, v)
        k1 = F(xa)
        k2 = F(xa + 0.5 * h * k1)
        k3 = F(xa + 0.5 * h * k2)
        k4 = F(xa + h * k3)
        xa_next = xa + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        x_next, v_next, xdot = xa_next[:4], xa_next[4:], k1[:4]
    else:
        k1 = f(x, u, d, p)
        k2 = f(x + 0.5 * h * k1, u, d, p)
        k3 = f(x + 0.5 * h * k2, u, d, p)
        k4 = f(x + h * k3, u, d, p)
        x_next, v_next, xdot = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4), u, k1
    if stops:
        x_next = apply_stops(x_next, p[PARAM_NAMES.index("theta_max")], hw[4])
    return ca.Function("rig_step", [x, v, u, d, p, hw, h], [x_next, v_next, xdot],
                       ["x", "v", "u", "d", "p", "hw", "h"], ["x_next", "v_next", "xdot"])


def apply_stops(x, theta_max, e):
    """The impact law of the pitch stops on a state x (module docstring)."""
    th, w = x[0], x[2]
    hi, lo = th > theta_max, th < -theta_max
    th_c = ca.if_else(hi, theta_max, ca.if_else(lo, -theta_max, th))
    into = ca.logic_or(ca.logic_and(hi, w > 0), ca.logic_and(lo, w < 0))
    w_c = ca.if_else(into, -e * w, w)
    return ca.vertcat(th_c, x[1], w_c, x[3])


def start_angle(config) -> float:
    """The initial pitch (rad) of ``config``: ``sim.theta0``, or the lower stop with
    ``sim.start = on-stop``."""
    if config.value("sim.start") == "on-stop":
        return -config.true_plant().theta_max
    return config.value("sim.theta0")
