"""PNG figures with labelled axes and units (angles in degrees at this edge).

Matplotlib runs on the non-interactive Agg backend: nothing opens a window.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib
import matplotlib.ticker

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from twinrotor.outdir import atomic_path  # noqa: E402

__all__ = ["plot_run", "plot_signals", "save_figure", "config_label", "run_title",
           "plain_log_ticks", "PlainLogFormatter", "scheme_styles", "legend_outside"]

_AXES = (("theta", "Pitch", "ref_theta"), ("psi", "Yaw", "ref_psi"))


def plot_run(result, path=None, title=None):
    """One run as an engineer reads it: angles against the references (deg; the encoders'
    reading too when the sensors are encoders), the voltages with their limits (V; the rotors'
    thrust voltage with a rotor lag), the true and the estimated rates (deg/s), the disturbance
    torques (N m) and, for AFC schemes, the estimated disturbance (dashed, over the true one
    drawn wide and light) and, where it changes during the run, the inertia IN (a constant IN,
    the fixed-inertia schemes', gets no panel). Saved as PNG when ``path`` is given (returns
    the path), else the figure is returned."""
    names = set(result.names)
    cfg = result.config
    afc = {"dest_theta", "IN_theta"} <= names
    encoder = cfg.value("sensor.model") == "encoder"
    lag = cfg.value("actuator.model") == "lag"
    learns = afc and not all(_constant(result[f"IN_{s}"]) for s, _, _ in _AXES)
    n = 5 if learns else 4
    fig, axes = plt.subplots(n, 2, figsize=(13, 2.2 * n + 0.8), sharex=True, squeeze=False,
                             layout="constrained")
    t = result.t
    plant = cfg.true_plant()
    for j, (sig, label, ref) in enumerate(_AXES):
        ax = axes[0, j]
        ax.plot(t, np.degrees(result[ref]), "k--", lw=1, label="reference")
        ax.plot(t, np.degrees(result[sig]), lw=1.2, label=str(result.controller))
        if encoder:
            ax.plot(t, np.degrees(result[f"{sig}_meas"]), lw=0.6, color="C7", alpha=0.8,
                    label="encoder reading")
        ax.set_ylabel(f"{label} angle (deg)")
        _side_legend(ax)
        u = result["u_theta" if j == 0 else "u_psi"]
        lim = plant.u_p_max if j == 0 else plant.u_y_max
        ax = axes[1, j]
        ax.plot(t, u, lw=0.9, color="C1", label="command")
        if lag:
            ax.plot(t, result[f"v_{sig}"], lw=0.9, color="C5", label="thrust (rotor lag)")
            _side_legend(ax)
        for s in (-1, 1):
            ax.axhline(s * lim, color="r", lw=0.8, ls=":")
        ax.set_ylabel(f"u_{sig} (V); dotted: limits")
        ax = axes[2, j]
        ax.plot(t, np.degrees(result[f"{sig}_dot"]), lw=1.0, color="k", label="true")
        ax.plot(t, np.degrees(result[f"rate_est_{sig}"]), lw=0.7, color="C0", alpha=0.8,
                label=f"estimated ({cfg.value('est.kind')})")
        ax.set_ylabel(f"{label.lower()} rate (deg/s)")
        _side_legend(ax)
        ax = axes[3, j]
        ax.plot(t, result[f"d_{sig}"], lw=2.4, color="C2", alpha=0.45, label="true disturbance")
        if afc:
            # D' = T' - IN alpha' (eq. 20) is the torque the AFC adds: minus its estimate of the
            # disturbance (and of the other torques the feed-forward leaves); dashed and thin
            # over the wide true trace, so that both stay visible where they agree
            ax.plot(t, -result[f"dest_{sig}"], lw=0.8, color="k", ls=(0, (4, 2)),
                    label="-D' (AFC's estimate, eq. 20)")
            _side_legend(ax)
        ax.set_ylabel(f"torque on {label.lower()} (N m)")
        if learns:
            ax = axes[4, j]
            ax.plot(t, result[f"IN_{sig}"], lw=1.0, color="C4")
            ax.set_ylabel(f"IN, {label.lower()} (kg m$^2$)")
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("Time (s)")
    fig.suptitle(title or run_title(result.controller, result.config))
    if path is None:
        return fig
    return save_figure(fig, path)


def _side_legend(ax):
    """A panel's legend beside it, on the right: never on the traces."""
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0,
              frameon=False)


#: Colours, line styles and markers of :func:`scheme_styles`, each list without repeats; past
#: its end each is generated (hues along the golden angle, dash patterns, star polygons).
_COLOURS = ("k", "C0", "C1", "C2", "C3", "C4", "C5", "C6", "C8", "C9", "#7f0000", "#1a237e",
            "#2e7d32", "#e65100", "#880e4f", "#006064", "#827717", "#4a148c", "#795548", "#546e7a")
_LINES = ("-", "--", ":", "-.", (0, (6, 1.5, 1, 1.5)), (0, (1, 1)), (0, (8, 2)),
          (0, (3, 1, 1, 1, 1, 1)), (0, (6, 2, 2, 2)), (0, (2, 3)), (0, (10, 2, 2, 2, 2, 2)),
          (0, (4, 4)), (0, (1, 3)), (0, (8, 2, 1, 2)), (0, (12, 3)), (0, (5, 1, 5, 3)))
_MARKERS = ("o", "s", "^", "v", "D", "P", "X", "*", "<", ">", "p", "h", "d", "H", "8", "+", "x")


def scheme_styles(names) -> dict:
    """``{name: (colour, line style, marker)}``: every scheme its own colour, its own line style
    and its own marker (no two schemes share any of the three, for any number of schemes), in
    the order given, so a figure's legend tells them apart by each alone."""
    import colorsys

    out, used = {}, set()
    for i, name in enumerate(dict.fromkeys(names)):
        if i < len(_COLOURS):
            colour = _COLOURS[i]
        else:  # hues along the golden angle, alternating lightness, never one used before
            j, colour = i - len(_COLOURS), None
            while colour is None or colour in used:
                r, g, b = colorsys.hsv_to_rgb((0.61803398875 * j) % 1.0, 0.85,
                                              0.55 + 0.3 * (j % 2))
                colour = f"#{round(255 * r):02x}{round(255 * g):02x}{round(255 * b):02x}"
                j += 7919  # another hue when two rounded to the same colour
        used.add(colour)
        line = _LINES[i] if i < len(_LINES) else (0, (2 + i - len(_LINES), 1.5))
        marker = _MARKERS[i] if i < len(_MARKERS) else (5 + i - len(_MARKERS), 1, 0)
        out[name] = (colour, line, marker)
    return out


def legend_outside(fig, handles=None, labels=None, **kw):
    """A figure legend beside the axes, on the right (never on the data); ``handles`` and
    ``labels`` default to those of the first axes."""
    if handles is None:
        handles, labels = fig.axes[0].get_legend_handles_labels()
    if fig.get_layout_engine() is None:  # "outside" places it in the constrained layout
        fig.set_layout_engine("constrained")
    kw = {"loc": "outside right center", "fontsize": 8, "frameon": False, **kw}
    return fig.legend(handles, labels, **kw)


def _constant(x) -> bool:
    """Whether a logged signal keeps one value (to 1e-12 of its size) over the run."""
    x = np.asarray(x, float)
    return x.size == 0 or float(np.ptp(x)) <= 1e-12 * max(float(np.max(np.abs(x))), 1e-300)


def config_label(config) -> str:
    """The configuration a figure shows, for its title: its name, the rig (if any), the seeds
    and the digest's first 12 characters (:meth:`twinrotor.params.Config.provenance`)."""
    p = config.provenance()
    rig = config.rig_name()
    seeds = ", ".join(f"{k} {v}" for k, v in p["seeds"].items())
    return (f"config {p['config']}" + (f", rig {rig}" if rig else ", no rig")
            + f"; {seeds}; digest {p['digest'][:12]}")


def run_title(controller, config) -> str:
    """The title of one run's figure: the scheme, the disturbance and the reference in words
    (:func:`twinrotor.text.run_words`; the scheme's name as registered), then
    :func:`config_label`."""
    from twinrotor.text import run_words

    return run_words(controller, config) + "\n" + config_label(config)


def plot_signals(t, rows, path, title=None):
    """Stacked panels: ``rows`` is a list of (values, y label with unit, legend label or None)."""
    fig, axes = plt.subplots(len(rows), 1, figsize=(8, 2.2 * len(rows) + 0.8), sharex=True,
                             squeeze=False)
    for ax, (values, ylabel, label) in zip(axes[:, 0], rows):
        ax.plot(t, values, lw=1, label=label)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        if label:
            ax.legend(fontsize=8)
    axes[-1, 0].set_xlabel("Time (s)")
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)


class PlainLogFormatter(matplotlib.ticker.LogFormatter):
    """Tick labels of a log (or symlog) axis as plain numbers, ``%g``: 0.01, 2, 500, 1e+06,
    never 2x10^0; the decades always, the other ticks where matplotlib labels them (a span of a
    few decades)."""

    def __call__(self, x, pos=None):
        s = super().__call__(abs(x), pos)  # the base class drops the sign (symlog)
        return self.fix_minus("-" + s) if x < 0 and s else s

    def _num_to_string(self, x, vmin, vmax):
        return f"{x:g}"


def plain_log_ticks(fig_or_ax, which="xy"):
    """Give every log and symlog axis of a figure (or of one Axes) :class:`PlainLogFormatter`
    labels, major and minor; ``which``: the axes' ``x``, ``y`` or both. Returns its argument."""
    axes = fig_or_ax.axes if hasattr(fig_or_ax, "get_axes") and not hasattr(fig_or_ax, "xaxis") \
        else [fig_or_ax]
    for ax in axes:
        for name in which:
            axis = getattr(ax, f"{name}axis", None)
            if axis is None or axis.get_scale() not in ("log", "symlog"):
                continue
            axis.set_major_formatter(PlainLogFormatter())
            axis.set_minor_formatter(PlainLogFormatter(labelOnlyBase=False))
    return fig_or_ax


def save_figure(fig, path):
    """Save ``fig`` as PNG at ``path`` (directories created), close it; returns the path. Log
    axes are labelled in plain numbers (:func:`plain_log_ticks`)."""
    path = Path(path)
    plain_log_ticks(fig)
    path.parent.mkdir(parents=True, exist_ok=True)
    if fig.get_layout_engine() is None:  # a figure with its own layout (constrained) keeps it
        fig.tight_layout()
    with atomic_path(path) as tmp:  # a link at path is replaced, never written through
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return path
