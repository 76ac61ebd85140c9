"""Disturbance rejection on a configuration: the disturbance-induced error of schemes and how
much of the time their voltages sit at the limits.

:func:`disturbance_rejection` runs one scheme twice under one configuration, with the disturbance
and without it (``disturbance.kind`` = ``none``, everything else equal), and reports the
disturbance-induced error, the RMS over t >= ``t0`` of the difference of the two runs' angles
(:func:`twinrotor.result.disturbance_error`; after the step has settled), with the disturbed
run's saturation: the loop's ``*_saturation_fraction`` (commands beyond the limits) and the share
of samples whose applied voltage is at a limit (``*_at_limit_fraction``, which also counts a
scheme that limits its own command, as ``mpc`` does). ``scripts/rig_disturbance.py`` prints the
table of several schemes on ``--rig quanser`` under the pulse disturbance.
"""

from __future__ import annotations

import math

import numpy as np

from twinrotor.engines.run import simulate
from twinrotor.params import Config
from twinrotor.result import disturbance_error

__all__ = ["disturbance_rejection", "rejection_table", "ERROR_T0"]

#: The error's RMS starts here (s): after the step of the default run has settled.
ERROR_T0 = 10.0


def disturbance_rejection(controller, config: Config, disturbance: str = "pulse",
                          t0: float = ERROR_T0) -> dict:
    """The disturbance-induced error and the saturation of ``controller`` under ``config``
    with the disturbance ``disturbance`` (module docstring).

    Returns
    -------
    dict
        ``pitch_dist_error``, ``yaw_dist_error`` (rad, RMS over t >= ``t0``),
        ``pitch_saturation_fraction``, ``yaw_saturation_fraction`` (the disturbed run's metric),
        ``pitch_at_limit_fraction``, ``yaw_at_limit_fraction`` (the disturbed run's applied
        voltage at a limit), ``diverged`` (either run).
    """
    on = simulate(controller, config.with_overrides({"disturbance.kind": disturbance}))
    off = simulate(controller, config.with_overrides({"disturbance.kind": "none"}))
    out = disturbance_error(on, off, t0)
    plant = config.true_plant()
    for ax, sig, lim in (("pitch", "u_theta", plant.u_p_max), ("yaw", "u_psi", plant.u_y_max)):
        out[f"{ax}_saturation_fraction"] = float(on.metrics[f"{ax}_saturation_fraction"])
        out[f"{ax}_at_limit_fraction"] = float(np.mean(np.abs(on[sig]) >= lim * (1 - 1e-12)))
    out["diverged"] = bool(on.diverged or off.diverged)
    return out


def rejection_table(rows: dict) -> str:
    """``{scheme: disturbance_rejection(...)}`` as a Markdown table (degrees and percent at
    this edge)."""
    head = ("| scheme | error pitch (deg) | error yaw (deg) | saturated pitch / yaw (%) | "
            "at the limit pitch / yaw (%) |\n|---|---|---|---|---|\n")
    lines = []
    for name, r in rows.items():
        e = [math.degrees(r[f"{a}_dist_error"]) for a in ("pitch", "yaw")]
        s = [100 * r[f"{a}_saturation_fraction"] for a in ("pitch", "yaw")]
        lim = [100 * r[f"{a}_at_limit_fraction"] for a in ("pitch", "yaw")]
        label = f"{name} (diverged)" if r["diverged"] else name
        lines.append(f"| {label} | {e[0]:.3f} | {e[1]:.3f} | {s[0]:.2f} / {s[1]:.2f} | "
                     f"{lim[0]:.2f} / {lim[1]:.2f} |")
    return head + "\n".join(lines) + "\n"
