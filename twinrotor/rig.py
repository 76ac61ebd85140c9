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

__all__ = ["RIGS", "rig_overrides"]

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


def rig_overrides(name: str) -> dict:
    """The overrides of the rig ``name`` (:data:`RIGS`)."""
    try:
        return dict(RIGS[name])
    except (KeyError, TypeError):
        raise TwinrotorInputError(f"unknown rig {name!r}; valid: {', '.join(RIGS)}") from None
