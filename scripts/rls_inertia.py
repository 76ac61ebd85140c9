"""pid-afc-rls's final inertia estimates on the rig against the true effective inertias.

Runs `pid-afc-rls` on ``--rig quanser`` under each disturbance for the true J_p and J_y each at
-30 %, 0 and +50 % (``perturb.J_p``, ``perturb.J_y``: all nine pairs), and, on the nominal plant,
for the loop estimator's bandwidths ``est.bandwidth`` 10, 20 and 40 Hz (only the observer
changes). Prints per run the final estimates (``pitch_inertia_estimate``,
``yaw_inertia_estimate``), their reported standard deviations, and the true effective
inertias of the true plant at the final pitch (J_p + m_h l_cm^2, J_y + m_h l_cm^2 cos^2 theta:
``Plant.inertia``), as a Markdown table.

    python scripts/rls_inertia.py                    # sine and pulse, 30 s runs
    python scripts/rls_inertia.py --disturbance sine pulse random none
    python scripts/rls_inertia.py --quick            # the nominal plant and the extremes, 10 s
    python scripts/rls_inertia.py --set rls.period=0.001   # the regression at every sample
"""

import argparse
import json

import twinrotor as tr

FRACTIONS = (-0.3, 0.0, 0.5)
BANDWIDTHS = (10.0, 20.0, 40.0)


def estimate_rows(disturbances=("sine", "pulse"), fractions=FRACTIONS, bandwidths=BANDWIDTHS,
                  duration=30.0, overrides=None):
    """One row per run: ``{"disturbance", "J_p", "J_y", "est.bandwidth", "pitch", "yaw"}``,
    ``pitch``/``yaw`` = {"estimate", "std", "true", "ratio"} (kg m^2, ratio estimate / true);
    ``overrides``: more settings of every run (``{"rls.period": 0.001}``)."""
    base = tr.Config.rig("quanser").with_overrides({"sim.duration": float(duration),
                                                    **(overrides or {})})
    cases = [(d, jp, jy, 20.0) for d in disturbances for jp in fractions for jy in fractions]
    cases += [(d, 0.0, 0.0, bw) for d in disturbances for bw in bandwidths if bw != 20.0]
    rows = []
    for d, jp, jy, bw in cases:
        cfg = base.with_overrides({"disturbance.kind": d, "perturb.J_p": jp, "perturb.J_y": jy,
                                   "est.bandwidth": bw})
        r = tr.simulate("pid-afc-rls", cfg)
        m = r.metrics
        true = cfg.true_plant().inertia(float(r["theta"][-1]))
        row = {"disturbance": d, "J_p": jp, "J_y": jy, "est.bandwidth": bw}
        for i, ax in enumerate(("pitch", "yaw")):
            est = float(m[f"{ax}_inertia_estimate"])
            row[ax] = {"estimate": est, "std": float(m[f"{ax}_inertia_estimate_std"]),
                       "true": float(true[i]), "ratio": est / float(true[i])}
        rows.append(row)
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--disturbance", nargs="+", default=["sine", "pulse"],
                    help="disturbance kinds (default: sine pulse)")
    ap.add_argument("--duration", type=float, default=30.0, help="run length (s)")
    ap.add_argument("--quick", action="store_true", help="J at -30 %% and +50 %%, 10 s runs")
    ap.add_argument("--json", action="store_true", help="the rows as JSON")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a setting of every run (repeatable), e.g. rls.period=0.001")
    a = ap.parse_args()
    overrides = {}
    for item in a.set:
        key, sep, value = item.partition("=")
        if not sep:
            ap.error(f"--set {item!r}: expected KEY=VALUE")
        overrides[key.strip()] = value.strip()
    fractions = FRACTIONS
    if a.quick:
        fractions, a.duration = (-0.3, 0.5), 10.0
    try:
        tr.Config.rig("quanser").with_overrides(overrides)
    except tr.TwinrotorInputError as exc:
        ap.error(str(exc))
    rows = estimate_rows(a.disturbance, fractions, duration=a.duration, overrides=overrides)
    if a.json:
        print(json.dumps(rows, indent=1))
        return
    print(f"pid-afc-rls on --rig quanser, {a.duration:g} s runs; estimates and true effective "
          "inertias in kg m^2 (the true plant's at the final pitch), std = the reported standard "
          "deviation")
    print()
    print("| disturbance | perturb.J_p | perturb.J_y | est.bandwidth (Hz) | pitch: estimate (std) "
          "| true | ratio | yaw: estimate (std) | true | ratio |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        cells = [r["disturbance"], f"{r['J_p']:+g}", f"{r['J_y']:+g}", f"{r['est.bandwidth']:g}"]
        for ax in ("pitch", "yaw"):
            v = r[ax]
            cells += [f"{v['estimate']:.5f} ({v['std']:.2g})", f"{v['true']:.5f}",
                      f"{v['ratio']:.4f}"]
        print("| " + " | ".join(cells) + " |")
    print()
    for d in a.disturbance:
        sel = [r for r in rows if r["disturbance"] == d]
        worst = max(abs(r[ax]["ratio"] - 1) for r in sel for ax in ("pitch", "yaw"))
        nominal = [r for r in sel if r["J_p"] == 0 and r["J_y"] == 0]
        moved = max(max(r[ax]["estimate"] for r in nominal) / min(r[ax]["estimate"]
                                                                  for r in nominal) - 1
                    for ax in ("pitch", "yaw"))
        print(f"{d}: largest |estimate / true - 1| {100 * worst:.2f} %; largest spread over the "
              f"observer's bandwidths {', '.join(f'{b:g}' for b in BANDWIDTHS)} Hz "
              f"{100 * moved:.2f} %")

if __name__ == "__main__":
    main()
