"""Named rig configurations: the hardware a controller meets on a real laboratory helicopter.

``--rig quanser`` (:meth:`twinrotor.params.Config.rig`) switches on, over any configuration:

=====================  ====================================================================
``sensor.model``       ``encoder``: 4096 counts/rev on pitch, 8192 on yaw (Quanser 2DOF
                       Helicopter user manual, Sec. 2.1.4); no added noise or bias
``actuator.model``     ``lag``: first-order thrust lag, 0.05 s per rotor (an estimate, see
                       :mod:`twinrotor.model.hardware`); no dead zone
``stops.model``        ``on``: pitch stops at +/-40.5 deg, inelastic
``sim.start``          ``on-stop``: the helicopter starts resting on the lower stop, unpowered
``est.kind``           the observer at 20 Hz (with ``afc.inertia_scale`` 0.5): the rig study's
                       closest setting at the default 50 ms rotor lag, which beats PID on error
                       but saturates 19 % of the time, so that no setting qualifies under the
                       study's 5 % saturation cap there (``reports/rig/report.md``; at a true
                       lag of 20 ms it is the recommended one)
``rls.scale``          0.5: ``pid-afc-rls`` applies the same IN/J to its estimated inertia
``pid.derivative``     ``estimate``: the PID's derivative from the estimated rate (as Quanser's
                       own controller uses its filtered rate)
``pid.anti_windup``    ``on``: conditional integration while saturated (Quanser's lab
                       controller limits its integrators)
``afc.torque``         ``model``: the rig has no torque sensor; T' is K_nom times the applied
                       voltages through the controller's model of the rotor lag, whose time
                       constant ``afc.lag_model_*`` follows ``actuator.tau_*`` (0.05 s; set
                       ``actuator.tau_*`` to your rig's and the model follows)
``sim.io_delay``       ``1``: one sample of I/O delay (1 ms at the 1 kHz usual with QUARC): the
                       command computed from the encoders' sample k reaches the amplifier at
                       sample k + 1, the latency typical of a 1 kHz real-time loop
                       (:mod:`twinrotor.model.timing`; measure yours: a voltage step and the
                       first encoder count that answers it); the sampling instant is taken as
                       exact (``sim.jitter_model = ideal``, a hardware-clocked loop); the timing
                       study (``reports/timing/report.md``) shows what more delay and jitter do
``lqr.*``, ``mpc.*``   the model-based designs' weights for the rig (their Kalman filters and
                       design models are on by default): ``lqr-i`` heavier on the angles,
                       ``mpc`` at 10 ms with 15 samples of horizon, 12 iterations, no
                       integral states and a stiffer soft penalty; chosen under the pulse
                       disturbance for the smallest disturbance-induced error with at most 5 %
                       of the samples saturated (``scripts/rig_disturbance.py``)
=====================  ====================================================================

The plant's parameters are the Quanser ones already (Table 3 of the paper is the manual's).
Without ``--rig`` everything is the paper's idealisation.
"""

from __future__ import annotations

from twinrotor.errors import TwinrotorInputError

__all__ = ["RIGS", "rig_overrides", "MEASUREMENT", "measurement_overrides", "measurement_text"]

#: ``{name: overrides}`` of the named rigs.
RIGS = {
    "quanser": {
        "sensor.model": "encoder",
        "sensor.counts_pitch": 4096,
        "sensor.counts_yaw": 8192,
        "actuator.model": "lag",
        "actuator.tau_pitch": 0.05,
        "actuator.tau_yaw": 0.05,
        "stops.model": "on",
        "stops.restitution": 0.0,
        "sim.start": "on-stop",
        "est.kind": "observer",
        "est.bandwidth": 20.0,
        "afc.inertia_scale": 0.5,
        "rls.scale": 0.5,
        "pid.derivative": "estimate",
        "pid.anti_windup": "on",
        "afc.torque": "model",
        "sim.io_delay": 1,
        # lqr-i (Quanser's lab weights are the defaults: 200, 200, 100, 100, 50, 50; R = I)
        "lqr.q_theta": 6500.0, "lqr.q_psi": 16000.0, "lqr.q_theta_dot": 300.0,
        "lqr.q_psi_dot": 250.0, "lqr.q_int_theta": 200.0, "lqr.q_int_psi": 200.0,
        "lqr.r_pitch": 0.75, "lqr.r_yaw": 1.8,
        # mpc
        "mpc.period": 0.01, "mpc.horizon": 15, "mpc.iterations": 12, "mpc.rho": 1e4,
        "mpc.q_theta": 12000.0, "mpc.q_psi": 8800.0, "mpc.q_theta_dot": 30.0,
        "mpc.q_psi_dot": 100.0, "mpc.q_int_theta": 0.0, "mpc.q_int_psi": 0.0,
        "mpc.r_pitch": 0.11, "mpc.r_yaw": 0.3,
    },
}


#: The measurement chain that ``twinrotor compare`` and ``twinrotor tune`` put every scheme
#: through by default (``--ideal-sensors``: none, the paper's exact state): the rig's
#: quadrature encoders (4096 counts/rev on pitch, 8192 on yaw: a quantum of 0.0879 / 0.0439 deg,
#: a quantisation error of q / sqrt(12) = 0.0254 / 0.0127 deg RMS while the angle moves; no
#: analogue noise is added: an optical encoder has none), one rate and acceleration estimator
#: for every scheme that reads the loop's (Quanser's second-order differentiating filter of the
#: encoder angle at 20 Hz, zeta 0.85, :mod:`twinrotor.controllers.estimators`), the PID's
#: derivative from that filtered rate (the derivative filter), and no torque sensor (the AFC's
#: T' is K_nom times its own previous command). A scheme with an estimator of its own
#: (:attr:`twinrotor.controllers.base.Scheme.own_estimator`) reads the same encoders.
MEASUREMENT = {
    "sensor.model": "encoder",
    "sensor.counts_pitch": 4096,
    "sensor.counts_yaw": 8192,
    "sensor.noise_pitch": 0.0,
    "sensor.noise_yaw": 0.0,
    "sensor.bias_pitch": 0.0,
    "sensor.bias_yaw": 0.0,
    "est.kind": "quanser",
    "est.bandwidth": 20.0,
    "est.zeta": 0.85,
    "pid.derivative": "estimate",
    "afc.torque": "command",
}


def measurement_overrides(config=None) -> dict:
    """The overrides of :data:`MEASUREMENT` that ``config`` does not set itself (a key the
    configuration overrides, from a file, ``--set`` or a named configuration, keeps its value)."""
    own = config.overrides() if config is not None else {}
    return {k: v for k, v in MEASUREMENT.items() if k not in own}


def measurement_text(config) -> str:
    """One line: the measurement chain ``config`` runs (sensors, estimator, torque)."""
    v = config.value
    if v("sensor.model") == "encoder":
        q = [360.0 / v(f"sensor.counts_{a}") for a in ("pitch", "yaw")]
        noise = [v(f"sensor.noise_{a}") for a in ("pitch", "yaw")]
        sens = (f"encoders of {v('sensor.counts_pitch'):g} / {v('sensor.counts_yaw'):g} counts/rev "
                f"(quantum {q[0]:.4g} / {q[1]:.4g} deg)" +
                (f", white noise {noise[0]:g} / {noise[1]:g} rad" if any(noise) else
                 ", no added noise"))
    else:
        sens = "ideal angles (no quantisation, no noise)"
    kind = v("est.kind")
    est = {"exact": "the exact rates (an idealisation)",
           "difference": "backward differences of the measured angle",
           "quanser": f"Quanser's differentiating filter at {v('est.bandwidth'):g} Hz "
                      f"(zeta {v('est.zeta'):g})",
           "observer": f"an alpha-beta-gamma observer at {v('est.bandwidth'):g} Hz"}[kind]
    torque = {"true": "a torque sensor (an idealisation)",
              "command": "K_nom times the previous command (no torque sensor)",
              "model": "K_nom times the command through a model of the rotor lag"}[
        v("afc.torque")]
    return (f"sensors: {sens}; rates and accelerations: {est}; PID derivative: "
            f"{v('pid.derivative')}; the AFC's torque T': {torque}")


def rig_overrides(name: str) -> dict:
    """The overrides of the rig ``name`` (:data:`RIGS`)."""
    try:
        return dict(RIGS[name])
    except (KeyError, TypeError):
        raise TwinrotorInputError(f"unknown rig {name!r}; valid: {', '.join(RIGS)}") from None
