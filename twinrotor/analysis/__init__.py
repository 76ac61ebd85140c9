"""Linear analysis of the twin-rotor loops: trim, linearisation, discrete PID and PID-AFC loops,
stability margins and the AFC's stability range in the estimated inertia (:mod:`.linear`,
:mod:`.afc_stability`); the ``twinrotor margins`` command (:mod:`.command`)."""

from twinrotor.analysis.linear import (
    AXES, LoopAnalysis, LoopModel, Margins, StepComparison, analyze_loops, at_operating_point,
    discrete_plant, disk_margin_mimo, jacobians, linearize, loop_model, loop_transfer, margins,
    pid_controller, step_comparison, torque_sensor, trim,
)
from twinrotor.analysis.afc_stability import (
    BoundaryCheck, InertiaModel, RatioRange, afc_controller, inertia_model, inertia_ratio_range,
    ratio_range_vs_dt, verify_boundary,
)

__all__ = [
    "AXES", "jacobians", "trim", "linearize", "at_operating_point", "discrete_plant",
    "torque_sensor", "pid_controller", "LoopModel", "loop_model", "loop_transfer", "Margins",
    "margins", "disk_margin_mimo", "LoopAnalysis", "analyze_loops", "StepComparison",
    "step_comparison",
    "afc_controller", "InertiaModel", "inertia_model", "RatioRange", "inertia_ratio_range",
    "ratio_range_vs_dt", "BoundaryCheck", "verify_boundary",
]
