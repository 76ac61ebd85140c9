"""Linear analysis of the twin-rotor loops: trim and linearisation of what runs
(:mod:`.linearize`), the discrete two-axis loop broken at the plant inputs (:mod:`.loop`), stability
margins (:mod:`.margins`), the robustness measures a tuning is held to and the margins over a
plant spread (:mod:`.robustness`), the AFC's stability range in the estimated inertia
(:mod:`.afc_stability`) and the report behind ``twinrotor margins`` (:mod:`.report`).

Correct margins of a discrete loop with python-control: evaluate the frequency response from the
state space and pass (magnitude, phase, omega) to :func:`control.stability_margins` (:func:`margins`
evaluates it the same way and locates the crossings on the exact loop); ``control.margin(L)`` on
the loop object converts it to a transfer function,
which at dt = 1 ms loses every digit (see :mod:`.margins`).
"""

from twinrotor.analysis.linearize import (
    CONTROLLER_INPUTS, ControllerModel, at_operating_point, controller_model, discrete_plant,
    command_delay, jacobians, linearize, torque_sensor, trim,
)
from twinrotor.analysis.margins import Margins, disk_margin_mimo, frequency_grid, margins
from twinrotor.analysis.loop import (
    AXES, LoopAnalysis, LoopModel, StepComparison, analyze_loops, loop_model, loop_transfer,
    step_comparison,
)
from twinrotor.analysis.afc_stability import (
    BoundaryCheck, InertiaModel, RatioRange, has_afc, inertia_model, inertia_ratio_range,
    ratio_range_vs_delay, ratio_range_vs_dt, verify_boundary,
)
from twinrotor.analysis.robustness import Robustness, margin_spread, robustness
from twinrotor.analysis.report import margins_report

__all__ = [
    "AXES", "CONTROLLER_INPUTS", "jacobians", "trim", "linearize", "at_operating_point",
    "discrete_plant", "torque_sensor", "command_delay", "ControllerModel", "controller_model", "LoopModel",
    "loop_model", "loop_transfer", "Margins", "margins", "frequency_grid", "disk_margin_mimo",
    "LoopAnalysis", "analyze_loops", "StepComparison", "step_comparison", "has_afc",
    "InertiaModel", "inertia_model", "RatioRange", "inertia_ratio_range", "ratio_range_vs_dt",
    "ratio_range_vs_delay", "BoundaryCheck", "verify_boundary", "margins_report", "Robustness",
    "robustness", "margin_spread",
]
