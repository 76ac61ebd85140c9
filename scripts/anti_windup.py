"""Windup before and after: the step response of saturating loops with each anti-windup mode.

Two saturating scenarios on ``--rig quanser`` (the start resting on the lower stop, a step to
20 deg pitch and yaw): ``pitch-14V``, pid and pid-afc with a 14 V pitch amplifier
(``plant.u_p_max = 14``; the hover needs 12.4 V, so the rise from the stop saturates), and
``yaw-5V``, pid-afc-il with a 5 V yaw amplifier and a 60 deg yaw step (``plant.u_y_max = 5``,
``sim.ref_yaw = 60deg``). Each with ``pid.anti_windup`` = off, on (conditional integration) and
back-calculation; prints per run the overshoot (%), settling time (s), IAE (rad s) and saturated
share of the samples (%) of the saturating axis, as a Markdown table; ``--plot FILE.png`` draws
the saturating axis's angle and voltage over time.

    python scripts/anti_windup.py
    python scripts/anti_windup.py --plot windup.png
"""

import argparse
import math

import numpy as np

import twinrotor as tr

SCENARIOS = {
    "pitch-14V": ("pitch", {"plant.u_p_max": 14.0}, ("pid", "pid-afc")),
    "yaw-5V": ("yaw", {"plant.u_y_max": 5.0, "sim.ref_yaw": math.radians(60.0)}, ("pid-afc-il",)),
}
MODES = ("off", "on", "back-calculation")


def windup_runs(duration=15.0):
    """``[(scenario, axis, controller, mode, SimulationResult)]`` for every scenario and mode."""
    out = []
    for name, (axis, over, ctrls) in SCENARIOS.items():
        base = tr.Config.rig("quanser").with_overrides({**over, "sim.duration": float(duration)})
        for ctrl in ctrls:
            for mode in MODES:
                r = tr.simulate(ctrl, base.with_overrides({"pid.anti_windup": mode}))
                out.append((name, axis, ctrl, mode, r))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=15.0, help="run length (s)")
    ap.add_argument("--plot", help="write the responses to this PNG")
    a = ap.parse_args()
    runs = windup_runs(a.duration)
    print(f"--rig quanser, {a.duration:g} s; the saturating axis's step metrics")
    print()
    print("| scenario | controller | pid.anti_windup | overshoot (%) | settling time (s) | "
          "IAE (rad s) | saturated (%) |")
    print("|---|---|---|---|---|---|---|")
    for name, axis, ctrl, mode, r in runs:
        m = r.metrics
        print(f"| {name} | {ctrl} | {mode} | {m[f'{axis}_overshoot']:.3g} | "
              f"{m[f'{axis}_settling_time']:.3g} | {m[f'{axis}_iae']:.3g} | "
              f"{100 * m[f'{axis}_saturation_fraction']:.3g} |")
    if a.plot:
        from twinrotor.plots import plt, save_figure

        keys = [(n, c) for n, _, c, _, _ in runs]
        keys = list(dict.fromkeys(keys))
        fig, axes = plt.subplots(2, len(keys), figsize=(4.2 * len(keys), 6), sharex=True,
                                 squeeze=False)
        for j, (name, ctrl) in enumerate(keys):
            axis = SCENARIOS[name][0]
            sig = "theta" if axis == "pitch" else "psi"
            for n, _, c, mode, r in runs:
                if (n, c) != (name, ctrl):
                    continue
                axes[0, j].plot(r.t, np.degrees(r[sig]), lw=1.1, label=mode)
                axes[1, j].plot(r.t, r[f"u_{sig}"], lw=0.5, label=mode)
            axes[0, j].plot(r.t, np.degrees(r[f"ref_{sig}"]), "k--", lw=0.8, label="reference")
            axes[0, j].set_title(f"{name}: {ctrl}")
            axes[0, j].set_ylabel(f"{axis} angle (deg)")
            axes[1, j].set_ylabel(f"{axis} voltage applied (V)")
            axes[1, j].set_xlabel("Time (s)")
            for ax in axes[:, j]:
                ax.grid(alpha=0.3)
            axes[0, j].legend(fontsize=8)
        fig.suptitle("Windup on the rig: pid.anti_windup off, on (conditional), back-calculation")
        print(f"\nwrote {save_figure(fig, a.plot)}")


if __name__ == "__main__":
    main()
