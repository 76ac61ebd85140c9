"""The result of one simulated run, in the shape of python-control's time responses.

:class:`SimulationResult` holds the logged signals indexed (signal, time), their names and units,
the run's flat metrics record (the same keys and units as a sweep's columns) and its warnings.
``states`` (the plant state), ``inputs`` (the voltages and disturbance torques acting on the plant)
and ``outputs`` (the pitch and yaw angles) are arrays with ``*_labels``;
:meth:`~SimulationResult.to_response` gives a :class:`control.TimeResponseData`,
:meth:`~SimulationResult.to_pandas` a DataFrame indexed by time, :meth:`~SimulationResult.plot`
a figure.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from twinrotor.metrics import AXES

__all__ = ["SimulationResult", "STATE_LABELS", "INPUT_LABELS", "OUTPUT_LABELS", "provenance_lines",
           "provenance_text",
           "metric_findings", "json_safe", "CHATTER_V", "SATURATION_FRACTION", "SOLVER_FRACTION"]

#: Voltage chatter (RMS of the sample-to-sample change, V) above which a run is flagged.
CHATTER_V = 1.0
#: Share of saturated samples above which a run is flagged.
SATURATION_FRACTION = 0.05
#: Share of a scheme's solves ending above its tolerance (``mpc.tol``) above which a run is flagged.
SOLVER_FRACTION = 0.05

STATE_LABELS = ("theta", "psi", "theta_dot", "psi_dot")
INPUT_LABELS = ("u_theta", "u_psi", "d_theta", "d_psi")
OUTPUT_LABELS = ("theta", "psi")


@dataclasses.dataclass
class SimulationResult:
    """One simulated run, as :func:`twinrotor.simulate` returns it.

    The signals are indexed (signal, time) as in python-control; ``states``, ``inputs``,
    ``outputs`` and ``internals`` select their rows by name.

    Parameters
    ----------
    controller : str
        The scheme's name.
    config : Config
        The configuration it ran with.
    t : ndarray, shape (N,)
        Sample times (s); empty when the run kept no log.
    signals : ndarray, shape (n_signals, N)
        Every logged signal (rows named by ``names``, units ``units``).
    names : tuple of str
        The names of the rows of ``signals``.
    units : dict
        ``{name: unit}``.
    metrics : dict
        The flat metrics record (``pitch_settling_time``, ..., ``diverged``, ``t_diverged``);
        units :func:`twinrotor.metrics.metric_units`.
    warnings : list of str, optional
        What looks wrong with the run although it finished (chattering, saturation, ...).
    internal_names : tuple of str, optional
        The scheme's logged internals among ``names``.

    See Also
    --------
    SimulationResult.to_pandas, SimulationResult.to_response, SimulationResult.plot

    Examples
    --------
    >>> import twinrotor as tr
    >>> r = tr.simulate("pid", {"sim.duration": 2.0})
    >>> r.outputs.shape, r.metrics["diverged"]
    ((2, 2000), False)
    >>> df = r.to_pandas()          # one column per signal, indexed by time
    """

    controller: str
    config: object
    t: np.ndarray
    signals: np.ndarray
    names: tuple
    units: dict
    metrics: dict
    warnings: list = dataclasses.field(default_factory=list)
    internal_names: tuple = ()

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.signals[self.names.index(name)]
        except ValueError:
            raise KeyError(f"no signal {name!r}; signals: {', '.join(self.names)}") from None

    def _rows(self, labels):
        if not self.names:
            return np.empty((len(labels), 0))
        return np.vstack([self[n] for n in labels])

    @property
    def states(self) -> np.ndarray:
        """The plant state (4, N): :data:`STATE_LABELS` (rad, rad/s)."""
        return self._rows(STATE_LABELS)

    @property
    def inputs(self) -> np.ndarray:
        """What acts on the plant (4, N): :data:`INPUT_LABELS` (V, V, N m, N m)."""
        return self._rows(INPUT_LABELS)

    @property
    def outputs(self) -> np.ndarray:
        """The angles (2, N): :data:`OUTPUT_LABELS` (rad)."""
        return self._rows(OUTPUT_LABELS)

    state_labels = STATE_LABELS
    input_labels = INPUT_LABELS
    output_labels = OUTPUT_LABELS

    @property
    def internals(self) -> dict:
        """The controller's internal signals, ``{name: array (N,)}``."""
        return {n: self[n] for n in self.internal_names}

    @property
    def diverged(self) -> bool:
        return bool(self.metrics["diverged"])

    def to_pandas(self):
        """Every signal as a DataFrame indexed by time (s), one column per signal."""
        import pandas as pd

        df = pd.DataFrame(self.signals.T, columns=list(self.names))
        df.index = pd.Index(self.t, name="t")
        return df

    def to_response(self):
        """A :class:`control.TimeResponseData` with labelled states, inputs and outputs."""
        import control as ct

        return ct.TimeResponseData(self.t, self.outputs, self.states, self.inputs,
                                   output_labels=list(OUTPUT_LABELS),
                                   state_labels=list(STATE_LABELS),
                                   input_labels=list(INPUT_LABELS),
                                   title=f"{self.controller} closed loop",
                                   sysname=f"twinrotor {self.controller}")

    def to_csv(self, path) -> None:
        """Write time and every signal as CSV with a header of names and units, after comment
        lines (each starting with ``#``) of the run's provenance
        (:meth:`twinrotor.params.Config.provenance`)."""
        header = ",".join(["t [s]"] + [f"{n} [{self.units[n]}]" for n in self.names])
        np.savetxt(path, np.vstack([self.t, self.signals]).T, delimiter=",",
                   header="\n".join(provenance_lines(self.controller, self.config) + [header]),
                   comments="", fmt="%.10g")

    def plot(self, path=None):
        """The run as a figure (angles, voltages with limits, disturbance, AFC internals);
        saved as PNG when ``path`` is given. Returns the figure (or the path)."""
        from twinrotor.plots import plot_run

        return plot_run(self, path)


def provenance_text(config) -> str:
    """One line of a result's provenance (:meth:`twinrotor.params.Config.provenance`): the
    version, the configuration's name and its digest (the head of every written report)."""
    p = config.provenance()
    return f"twinrotor {p['version']}; config {p['config']}; digest {p['digest']}"


def provenance_lines(controller, config) -> list[str]:
    """The provenance of a run as comment lines (each starting with ``#``) for the head of a CSV:
    version, scheme, configuration and digest; the changed values and the seeds as JSON."""
    import json

    p = config.provenance()
    return [f"# {provenance_text(config)}; controller {controller}",
            f"# changed: {json.dumps(p['changed'], sort_keys=True)}",
            f"# seeds: {json.dumps(p['seeds'], sort_keys=True)}"]


def metric_findings(metrics: dict, plant) -> list[tuple[str, str]]:
    """:func:`twinrotor.diagnostics.metric_warnings` as ``(kind, message)`` pairs, kind one of ``"chatter"``,
    ``"saturation"``, ``"solver"``, ``"pitch range"``."""
    out = []
    if metrics.get("diverged"):
        return out
    for ax in AXES:
        c = metrics.get(f"{ax}_voltage_chatter_rms", 0.0)
        if c > CHATTER_V:
            out.append(("chatter", f"{ax} voltage chatters: its sample-to-sample change has RMS "
                        f"{c:.3g} V (above {CHATTER_V:g} V); the metrics describe a chattering loop"))
        s = metrics.get(f"{ax}_saturation_fraction", 0.0)
        if s > SATURATION_FRACTION:
            out.append(("saturation", f"{ax} voltage saturated in {100 * s:.3g} % of the samples "
                        f"(above {100 * SATURATION_FRACTION:g} %)"))
    f = metrics.get("solver_unconverged_fraction", math.nan)
    if f > SOLVER_FRACTION:
        out.append(("solver", f"the controller's solver ended above its tolerance in {100 * f:.3g} % "
                    f"of its solves (above {100 * SOLVER_FRACTION:g} %; the last iterate, within the "
                    "voltage limits, was applied): raise mpc.iterations"))
    a = metrics.get("pitch_max_abs_angle", 0.0)
    if a > plant.theta_max * (1 + 1e-9):
        out.append(("pitch range", f"pitch reached {math.degrees(a):.4g} deg, beyond its mechanical "
                    f"range +/-{math.degrees(plant.theta_max):.4g} deg (the stops are not modelled)"))
    return out


def json_safe(obj):
    """Replace non-finite floats by None (their reasons are in the report) and numpy scalars by Python."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    return obj
