"""The chattering trade-off of `smc`: voltage chatter and tracking error against the layer width.

Runs `smc` (``smc.kind = boundary``, the defaults otherwise) under the paper's pulse disturbance
for each boundary-layer width phi (both axes) and prints, per phi, the toolkit's
``voltage_chatter_rms`` (V, RMS of u_k - u_{k-1}), ``error_rms`` over t >= 1 s (rad, the
disturbance-rejection error after the step, reported in deg) and ``itae`` (rad s^2) per axis.

    python scripts/smc_chatter.py                    # 6 widths, 30 s each
    python scripts/smc_chatter.py --quick            # 3 widths, 4 s each
    python scripts/smc_chatter.py --phi 0.5 0.05 --json
"""

import argparse
import json
import math

import twinrotor as tr

#: The widths of the table (rad/s): from a layer whose pole k/phi is near the PID's crossover to
#: one narrower than a sample's switching resolves (phi < k dt / 2 = 0.0075 rad/s).
PHIS = (1.0, 0.3, 0.1, 0.03, 0.01, 0.003)
_KEYS = ("voltage_chatter_rms", "error_rms", "itae")


def chatter_rows(phis=PHIS, duration=30.0, config=None):
    """``[{"phi": phi, "pitch_voltage_chatter_rms": ..., ...}]``, one row per width."""
    base = (config or tr.Config()).with_overrides({
        "disturbance.kind": "pulse", "sim.duration": float(duration), "metrics.error_t0": 1.0})
    rows = []
    for phi in phis:
        cfg = base.with_overrides({"smc.phi_pitch": float(phi), "smc.phi_yaw": float(phi)})
        m = tr.simulate("smc", cfg, log=False).metrics
        rows.append({"phi": float(phi)} | {f"{ax}_{k}": float(m[f"{ax}_{k}"])
                                           for ax in ("pitch", "yaw") for k in _KEYS})
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--phi", type=float, nargs="+", default=list(PHIS), help="widths (rad/s)")
    ap.add_argument("--duration", type=float, default=30.0, help="run length (s)")
    ap.add_argument("--quick", action="store_true", help="3 widths of 4 s")
    ap.add_argument("--json", action="store_true", help="the rows as JSON")
    a = ap.parse_args()
    if a.quick:
        a.phi, a.duration = [0.3, 0.03, 0.003], 4.0
    rows = chatter_rows(a.phi, a.duration)
    if a.json:
        print(json.dumps(rows, indent=1))
        return
    print(f"smc, pulse disturbance, {a.duration:g} s; error RMS over t >= 1 s")
    print(f"{'phi rad/s':>10} {'chatter pitch V':>16} {'chatter yaw V':>14} "
          f"{'err RMS pitch deg':>18} {'err RMS yaw deg':>16} {'ITAE pitch':>11} {'ITAE yaw':>9}")
    for r in rows:
        print(f"{r['phi']:>10g} {r['pitch_voltage_chatter_rms']:>16.4f} "
              f"{r['yaw_voltage_chatter_rms']:>14.4f} "
              f"{math.degrees(r['pitch_error_rms']):>18.4f} "
              f"{math.degrees(r['yaw_error_rms']):>16.4f} {r['pitch_itae']:>11.4f} "
              f"{r['yaw_itae']:>9.4f}")


if __name__ == "__main__":
    main()
