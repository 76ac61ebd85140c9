"""The files of ``twinrotor identify``: the identified configuration, the report and its figures.

- ``identified.toml``: a configuration (:meth:`twinrotor.params.Config.save`): the rig's
  configuration identify started from (``identify --config/--rig``: sensors, stops, start) with
  the identified plant (``plant.*``) and hardware: ``actuator.model`` (``lag`` with
  ``actuator.tau_*`` and ``actuator.deadzone_*``, or ``ideal``) and, with Coulomb friction,
  ``friction.model = "coulomb"`` and ``friction.coulomb_*`` (:meth:`~twinrotor.ident.estimate.
  Estimate.config`); ``--config identified.toml`` alone runs every command on that rig.
  Comments record twinrotor's version, the logs' digests, the fit and the standard errors.
- ``report.md``: the estimates +/- standard errors, the correlation matrix, the fit per log.
- ``figures/fit_<k>.png``: measured against simulated angles per axis, and the residuals.

The tables and the figures come from the same :class:`~twinrotor.ident.estimate.Estimate`.
"""

from __future__ import annotations


import numpy as np

from twinrotor.model.plant import UNITS
from twinrotor.outdir import atomic_path, write_text

__all__ = ["OUTPUT_FILES", "identified_config", "write_outputs"]

#: The files ``identify`` writes (patterns relative to --out).
OUTPUT_FILES = ("identified.toml", "report.md", "figures/*.png")

_UNITS = dict(UNITS, tau_pitch="s", tau_yaw="s", deadzone_pitch="V", deadzone_yaw="V",
              coulomb_pitch="N m", coulomb_yaw="N m")


def identified_config(est, base=None):
    """The configuration of the identified model (:meth:`~twinrotor.ident.estimate.Estimate.
    config`): ``base`` (default: the one identify started from) with the identified plant and
    hardware."""
    return est.config(base)


def write_outputs(est, out) -> dict:
    """Write the three outputs into the directory ``out`` (already claimed); returns their paths."""
    import twinrotor

    from pathlib import Path

    out = Path(out)
    (out / "figures").mkdir(exist_ok=True)
    cfg = identified_config(est)
    head = [f"# twinrotor {twinrotor.__version__} identify: the identified model",
            f"# free: {', '.join(est.names)}; solver {est.status} after {est.iterations} "
            f"iterations; Fisher condition number {est.cond:.3g}"]
    for n, s, v, e, ep in est.table():
        head.append(f"#   {n} = {v:.6g} +/- {e:.3g} {_UNITS[n]} (1 s.e., {ep:.2g} %; start {s:.6g})")
    for f in est.fits:
        head.append(f"# fit {'(held out) ' if f.held_out else ''}{f.name} sha256:{f.digest or '-'}: "
                    f"pitch {f.fit[0]:.2f} %, yaw {f.fit[1]:.2f} %")
    with atomic_path(out / "identified.toml") as tmp:
        cfg.save(tmp)
        body = tmp.read_text()
        tmp.write_text("\n".join(head) + "\n" + body)
    figs = []
    for k, f in enumerate(est.fits, 1):
        figs.append(_plot_fit(f, out / "figures" / f"fit_{k}.png"))
    write_text(out / "report.md", _report(est, figs, out))
    return {"config": out / "identified.toml", "report": out / "report.md", "figures": figs}


def _report(est, figs, out) -> str:
    lines = ["# Identification of the rig's model", "",
             f"Grey-box output error, multiple shooting ({est.n_intervals} intervals of "
             f"{est.interval * 1e3:.0f} ms"
             + (f", {est.n_left_out} left out at the pitch stops" if est.n_left_out else "")
             + f"), IPOPT: {est.status} after {est.iterations} iterations, {est.seconds:.1f} s. "
             f"Fisher information of the free parameters (ratios to the start) at the start: "
             f"condition number {est.cond:.3g}.", "",
             "## Estimates", "",
             "| parameter | unit | start | estimate | s.e. | s.e. % |", "|---|---|---|---|---|---|"]
    for n, s, v, e, ep in est.table():
        lines.append(f"| {n} | {_UNITS[n]} | {s:.6g} | {v:.6g} | {e:.3g} | {ep:.2g} |")
    lines += ["", "Standard errors: the constrained Gauss-Newton covariance at the optimum with each "
              f"output's residual variance (pitch {est.sigma[0]:.3g} rad, yaw {est.sigma[1]:.3g} "
              "rad rms). They assume white residuals: encoder quantisation alone is correlated in "
              "time and makes them optimistic.", "", "## Correlation", "",
              "| | " + " | ".join(est.names) + " |", "|---" * (len(est.names) + 1) + "|"]
    for i, n in enumerate(est.names):
        lines.append(f"| {n} | " + " | ".join(f"{c:+.3f}" for c in est.corr[i]) + " |")
    lines += ["", "## Fit", "",
              "Open-loop simulation on each log's voltages from its estimated initial state; fit "
              "= 100 (1 - ||y - yhat|| / ||y - mean(y)||) (MATLAB's compare).", "",
              "| log | sha256 | role | pitch fit % | yaw fit % | figure |", "|---|---|---|---|---|---|"]
    for f, fig in zip(est.fits, figs):
        lines.append(f"| {f.name} | {(f.digest or '-')[:12]} | {'validation' if f.held_out else 'estimation'} "
                     f"| {f.fit[0]:.2f} | {f.fit[1]:.2f} | [{fig.name}](figures/{fig.name}) |")
    hw = ", ".join(f"{k} = {v}" for k, v in est.hardware.items())
    lines += ["", f"The model's hardware (estimated or as started): {hw}.", ""]
    return "\n".join(lines)


def _plot_fit(f, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 6), sharex=True)
    for j, label in enumerate(("Pitch", "Yaw")):
        ax = axes[0, j]
        ax.plot(f.t, np.degrees(f.y[:, j]), "k", lw=1, label="measured")
        ax.plot(f.t, np.degrees(f.yhat[:, j]), "C1--", lw=1, label="simulated")
        ax.set_ylabel(f"{label} (deg)")
        ax.set_title(f"{label}: fit {f.fit[j]:.1f} %")
        ax.legend(loc="best", fontsize=8)
        ax = axes[1, j]
        ax.plot(f.t, np.degrees(f.y[:, j] - f.yhat[:, j]), "C3", lw=0.8)
        ax.set_ylabel(f"{label} residual (deg)")
        ax.set_xlabel("time (s)")
    fig.suptitle(f"{f.name}{' (held out)' if f.held_out else ''}: measured vs simulated")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    plt.close(fig)
    return path
