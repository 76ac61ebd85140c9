"""The files of ``twinrotor identify``: the identified configuration, the report and its figures.

- ``identified.toml``: a configuration (:meth:`twinrotor.params.Config.save`): the rig's
  configuration identify started from (``identify --config/--rig``: sensors, stops, start) with
  the identified plant (``plant.*``) and hardware: ``actuator.model`` (``lag`` with
  ``actuator.tau_*`` and ``actuator.deadzone_*``, or ``ideal``), with Coulomb friction
  ``friction.model = "coulomb"`` and ``friction.coulomb_*``, with ``--delay`` the delay the loop
  can simulate (:meth:`~twinrotor.ident.estimate.Estimate.to_config`); ``--config
  identified.toml`` alone runs every command on that rig. Comments record twinrotor's version,
  the logs' digests, the held-out fit, both standard errors and every warning. It is not written
  when an estimate sits at a bound, unless ``allow_bound``: then its first line says so.
- ``report.md``: the headline (the fit on data not fitted), what the data are (closed loop, units
  converted), the estimates with robust and Gauss-Newton standard errors, the checks that
  failed, the residual tests, the correlation matrix, the delays, the fit per log, and the
  frequency responses where computed.
- ``figures/fit_<k>.png``: measured against simulated angles per axis, and the residuals;
  ``figures/residuals.png``: the residual tests with their bands; ``figures/frf_<k>.png``: the
  empirical frequency responses against the model's.

The tables and the figures come from the same :class:`~twinrotor.ident.estimate.Estimate`.
"""

from __future__ import annotations

import math

import numpy as np

from twinrotor.outdir import atomic_path, write_text

__all__ = ["OUTPUT_FILES", "identified_config", "write_outputs", "plot_residual_tests"]

#: The files ``identify`` writes (patterns relative to --out).
OUTPUT_FILES = ("identified.toml", "report.md", "figures/*.png")


def identified_config(est, base=None):
    """The configuration of the identified model (:meth:`~twinrotor.ident.estimate.Estimate.
    to_config`): ``base`` (default: the one identify started from) with the identified plant and
    hardware."""
    return est.to_config(base)


def write_outputs(est, out, allow_bound: bool = False, logs=(), frf=()) -> dict:
    """Write the outputs into the directory ``out`` (already claimed); returns their paths
    (``config`` None where ``identified.toml`` was not written: an estimate at a bound without
    ``allow_bound``, or no convergence). ``logs``: the logs read (their notes and flags go into
    the report); ``frf``: :class:`~twinrotor.ident.frf.FrequencyResponse` of each log."""
    from pathlib import Path

    import twinrotor
    from twinrotor.ident.estimate import UNITS

    out = Path(out)
    (out / "figures").mkdir(exist_ok=True)
    config_path = None
    if est.converged and (allow_bound or not est.at_bound):
        cfg = identified_config(est)
        head = []
        if est.at_bound:
            head.append("# AT A BOUND (written with --allow-bound; not an estimate): "
                        + "; ".join(f"{b.name} = {b.value:.6g} at its {b.side} bound"
                                    for b in est.at_bound))
        head += [f"# twinrotor {twinrotor.__version__} identify: the identified model",
                 f"# free: {', '.join(est.names)}; solver {est.status} after {est.iterations} "
                 f"iterations; Fisher condition number {est.cond:.3g}",
                 f"# headline: {est.headline_kind} fit pitch {est.headline[0]:.2f} %, yaw "
                 f"{est.headline[1]:.2f} %"]
        gn = est.se_gn if est.se_gn is not None else est.se
        for (n, s, v, e, ep), g in zip(est.table(), gn):
            head.append(f"#   {n} = {v:.6g} +/- {e:.3g} {UNITS[n]} (1 robust s.e., {ep:.2g} %; "
                        f"Gauss-Newton {g:.3g}; start {s:.6g})")
        for f in est.fits:
            head.append(f"# fit {'(held out) ' if f.held_out else ''}{f.name} sha256:"
                        f"{f.digest or '-'}: pitch {f.fit[0]:.2f} %, yaw {f.fit[1]:.2f} %")
        head += [f"# warning: {' '.join(w.split())}" for w in est.warnings]
        config_path = out / "identified.toml"
        with atomic_path(config_path) as tmp:
            cfg.save(tmp)
            body = tmp.read_text()
            tmp.write_text("\n".join(head) + "\n" + body)
    figs = [_plot_fit(f, out / "figures" / f"fit_{k}.png") for k, f in enumerate(est.fits, 1)]
    resid_fig = (plot_residual_tests(est.residual_tests, out / "figures" / "residuals.png")
                 if est.residual_tests else None)
    frf_figs = [fr.plot(out / "figures" / f"frf_{k}.png") for k, fr in enumerate(frf, 1)]
    write_text(out / "report.md", _report(est, figs, resid_fig, frf, frf_figs, logs,
                                          config_path is not None, allow_bound))
    return {"config": config_path, "report": out / "report.md", "figures": figs,
            "residuals": resid_fig, "frf": frf_figs}


def plot_residual_tests(tests, path):
    """The residual tests (:func:`twinrotor.ident.resid.residual_tests`): one panel per output
    for the autocorrelation and one per output and input for the cross-correlation, the
    correlation against the lag (ms) with its 99 % band and the test's limit; PNG at ``path``."""
    from twinrotor.viz.plots import plt, save_figure

    outputs = list(dict.fromkeys(t.output for t in tests))
    inputs = list(dict.fromkeys(t.input for t in tests if t.input is not None))
    fig, axes = plt.subplots(len(outputs), 1 + len(inputs), figsize=(4 * (1 + len(inputs)),
                                                                      3 * len(outputs)),
                             squeeze=False)
    for t in tests:
        ax = axes[outputs.index(t.output), 0 if t.input is None else 1 + inputs.index(t.input)]
        lag_ms = t.lags * t.dt * 1e3
        ax.vlines(lag_ms, 0, t.values, color="C0", lw=1)
        ax.plot(lag_ms, t.band, "k:", lw=0.8, label="99 % band")
        ax.plot(lag_ms, -t.band, "k:", lw=0.8)
        ax.plot(lag_ms[t.tested], t.limit[t.tested], "C3--", lw=0.8, label="test limit")
        ax.plot(lag_ms[t.tested], -t.limit[t.tested], "C3--", lw=0.8)
        ax.axhline(0, color="0.5", lw=0.5)
        ax.set_title(f"{t.name}: {'pass' if t.passed else 'FAIL'}", fontsize=9,
                     color="k" if t.passed else "C3")
        ax.set_xlabel("lag (ms)")
        ax.set_ylabel("correlation (-)")
        if t.input is None:
            ax.set_ylim(-0.3, 1.05)
        ax.legend(fontsize=7, loc="upper right")
        ax.grid(alpha=0.3)
    fig.suptitle("Residual tests (estimation data)", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)


def _report(est, figs, resid_fig, frf, frf_figs, logs, written, allow_bound) -> str:
    from twinrotor.ident.estimate import UNITS

    kind = est.headline_kind
    lines = ["# Identification of the rig's model", "",
             f"**Fit on {'data not fitted' if kind == 'held-out' else 'the estimation data'}"
             f" ({kind}): pitch {est.headline[0]:.2f} %, yaw {est.headline[1]:.2f} %** "
             "(open-loop simulation, 100 (1 - ||y - yhat|| / ||y - mean(y)||), MATLAB's "
             "compare)" + ("" if kind == "held-out" else "; nothing was held out, so this is "
                           "not a validation") + ".", ""]
    if est.failed:
        lines += ["**Not a result**" + (" (identified.toml written with --allow-bound)" if
                                        written else " (no identified.toml written)") + ":", ""]
        lines += [f"- {f}" for f in est.failed] + [""]
    lines += ["## The data", ""]
    if est.feedback is not None:
        lines += [est.feedback.text()[0].upper() + est.feedback.text()[1:] + ".", ""]
    for log in logs:
        for note in getattr(log, "notes", ()):
            lines.append(f"- {note}")
        for flag in getattr(log, "flags", ()):
            lines.append(f"- warning: {flag}")
    if any(getattr(log, "notes", ()) or getattr(log, "flags", ()) for log in logs):
        lines.append("")
    lines += [f"Grey-box output error, multiple shooting ({est.n_intervals} intervals of "
              f"{est.interval * 1e3:.0f} ms"
              + (f", {est.n_left_out} left out at the pitch stops" if est.n_left_out else "")
              + f"), IPOPT: {est.status} after {est.iterations} iterations, {est.seconds:.1f} s. "
              "Fisher information of the free parameters (ratios to the start) at the start: "
              f"condition number {est.cond:.3g}.", ""]
    if est.warnings:
        lines += ["## Warnings", ""] + [f"- {w}" for w in est.warnings] + [""]
    gn = est.se_gn if est.se_gn is not None else est.se
    lines += ["## Estimates", "",
              "| parameter | unit | start | estimate | robust s.e. | robust s.e. % | "
              "Gauss-Newton s.e. | at a bound |", "|---|---|---|---|---|---|---|---|"]
    bounds = {b.name: b for b in est.at_bound}
    for (n, s, v, e, ep), g in zip(est.table(), gn):
        b = bounds.get(n)
        lines.append(f"| {n} | {UNITS[n]} | {s:.6g} | {v:.6g} | {e:.3g} | {ep:.2g} | {g:.3g} | "
                     f"{'**' + b.side + ' ' + format(b.bound, '.6g') + '**' if b else ''} |")
    lines += ["", "Robust s.e. (the default): the sandwich covariance of the linearised estimator "
              "with the residuals' correlation in time (Bartlett window of "
              f"{est.bandwidth} samples{', held at its limit' if est.bandwidth_capped else ''}). "
              "Gauss-Newton s.e.: the same with white residuals (residual standard deviation "
              f"pitch {est.sigma[0]:.3g} rad, yaw {est.sigma[1]:.3g} rad). Neither covers the "
              "bias of a wrong model class: the residual tests below are the check.", ""]
    if est.delay is not None:
        ov, note = est.delay_overrides()
        lines += ["## Delays", "",
                  f"Estimated transport delays: u_theta {est.delay[0] * 1e3:.3f} ms, u_psi "
                  f"{est.delay[1] * 1e3:.3f} ms (sub-sample; the log's sample period "
                  f"{est.dt * 1e3:.3g} ms). identified.toml: "
                  + (", ".join(f"{k} = {v}" for k, v in ov.items()) if ov else "no delay key")
                  + (f" ({note})" if note else "") + ".", ""]
    if est.residual_tests:
        lines += ["## Residual tests", "",
                  "Estimation residuals; autocorrelation at lags 1..M (white residuals), "
                  "cross-correlation with each input at lags "
                  f"{int(np.argmax(est.residual_tests[-1].tested))}..M (the input leading; "
                  "independence of its past). A test fails when a lag lies outside its limit "
                  "(Bonferroni over the lags tested, 1 % in all).", "",
                  "| test | N | M | largest magnitude | at lag | its limit | lags outside | result |",
                  "|---|---|---|---|---|---|---|---|"]
        for t in est.residual_tests:
            i = int(np.argmax(np.where(t.tested, np.abs(t.values) / t.limit, 0)))
            lines.append(f"| {t.name} | {t.samples} | {t.lags[-1]} | {abs(t.values[i]):.3f} | "
                         f"{t.lags[i]} | {t.limit[i]:.3f} | {t.outside.size} | "
                         f"{'pass' if t.passed else '**fail**'} |")
        lines += ["", f"![residual tests](figures/{resid_fig.name})", ""]
    lines += ["## Correlation (robust)", "",
              "| | " + " | ".join(est.names) + " |", "|---" * (len(est.names) + 1) + "|"]
    for i, n in enumerate(est.names):
        lines.append(f"| {n} | " + " | ".join(f"{c:+.3f}" for c in est.corr[i]) + " |")
    lines += ["", "## Fit", "",
              "Open-loop simulation on each log's voltages: the estimation data from its "
              "estimated initial state, the held-out data from the estimated state where the "
              "estimation data end (a validation log from its own initial state); fit = 100 (1 - "
              "||y - yhat|| / ||y - mean(y)||) (MATLAB's compare).", "",
              "| log | sha256 | data | from (s) | to (s) | pitch fit % | yaw fit % | figure |",
              "|---|---|---|---|---|---|---|---|"]
    for f, fig in zip(est.fits, figs):
        lines.append(f"| {f.name} | {(f.digest or '-')[:12]} | "
                     f"{'held out' if f.held_out else 'estimation'} | {f.t[0]:.3f} | "
                     f"{f.t[-1]:.3f} | {f.fit[0]:.2f} | {f.fit[1]:.2f} | "
                     f"[{fig.name}](figures/{fig.name}) |")
    if frf:
        lines += ["", "## Frequency response", ""]
        for fr, fig in zip(frf, frf_figs):
            lines += fr.report_lines(fig.name) + [""]
    hw = ", ".join(f"{k} = {v}" for k, v in est.hardware.items())
    lines += ["", f"The model's hardware (estimated or as started): {hw}.", ""]
    return "\n".join(lines)


def _plot_fit(f, path):
    from twinrotor.viz.plots import plt, save_figure

    fig, axes = plt.subplots(2, 2, figsize=(11, 6), sharex=True)
    for j, label in enumerate(("Pitch", "Yaw")):
        ax = axes[0, j]
        ax.plot(f.t, np.degrees(f.y[:, j]), "k", lw=1, label="measured")
        ax.plot(f.t, np.degrees(f.yhat[:, j]), "C1--", lw=1, label="simulated")
        ax.set_ylabel(f"{label} (deg)")
        fit = f.fit[j]
        ax.set_title(f"{label}: fit {fit:.1f} %" if math.isfinite(fit) else f"{label}: diverged")
        ax.legend(loc="best", fontsize=8)
        ax = axes[1, j]
        ax.plot(f.t, np.degrees(f.y[:, j] - f.yhat[:, j]), "C3", lw=0.8)
        ax.set_ylabel(f"{label} residual (deg)")
        ax.set_xlabel("time (s)")
    fig.suptitle(f"{f.name}{' (held out)' if f.held_out else ''}: measured vs simulated")
    fig.tight_layout()
    return save_figure(fig, path)
