"""The twin-rotor helicopter model: parameters (:mod:`.plant`) and the symbolic derivation (:mod:`.derive`)."""

from twinrotor.model.plant import (
    PARAM_NAMES, PRESETS, UNITS, Plant, hover_voltages, load_plant, preset, save_plant,
)
from twinrotor.model.derive import (
    DISTURBANCE_NAMES, INPUT_NAMES, STATE_NAMES, derive_dynamics, energy, manipulator_terms,
    rk4_step,
)

__all__ = [
    "Plant", "PRESETS", "PARAM_NAMES", "UNITS", "preset", "load_plant", "save_plant",
    "hover_voltages",
    "STATE_NAMES", "INPUT_NAMES", "DISTURBANCE_NAMES",
    "derive_dynamics", "manipulator_terms", "energy", "rk4_step",
]
