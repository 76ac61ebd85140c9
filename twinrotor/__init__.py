"""twinrotor: symbolic modelling, analysis, code generation and fast simulation of a 2-DOF
twin-rotor helicopter under PID and intelligent active force control."""

__version__ = "0.1.0"
