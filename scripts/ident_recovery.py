"""Benchmark of `twinrotor identify`: recovery of a perturbed rig from 60 s logs over noise seeds.

The rig is `--rig quanser` (encoders, 30 ms rotor lag, stops) started trimmed at level flight,
PID on square references (pitch +/-10 deg every 4 s, yaw +/-20 deg every 6 s), the true plant the
Table-3 one with J_p +15 %, J_y -10 %, K_pp +8 %, K_yy -7 %, D_p -20 %, D_y +20 %, and white
measurement noise of ``--noise`` rad added before the encoders' quantisation (``sensor.seed``
varies). For each seed the free parameters (default set and the two rotor time constants) are
estimated from the nominal plant and a 50 ms lag; printed: the worst relative error per
parameter, the coverage (share of seeds with the truth within 3 s.e.), the spread of the
estimates against the mean reported s.e., and the time of one log's identification.

    python scripts/ident_recovery.py                 # 20 seeds of 60 s (about 15 min)
    python scripts/ident_recovery.py --quick         # 3 seeds of 10 s
"""

import argparse
import math
import time

import numpy as np

import twinrotor as tr
from twinrotor.ident.estimate import identify
from twinrotor.ident.logs import Log

PERTURB = {"J_p": 0.15, "J_y": -0.10, "K_pp": 0.08, "K_yy": -0.07, "D_p": -0.2, "D_y": 0.2}
TAU = 0.03


def config(duration, seed, noise):
    over = {f"perturb.{k}": v for k, v in PERTURB.items()}
    over.update({"ref.kind_pitch": "square", "ref.kind_yaw": "square",
                 "ref.amplitude_pitch": math.radians(10.0), "ref.amplitude_yaw": math.radians(20.0),
                 "ref.period_pitch": 4.0, "ref.period_yaw": 6.0, "sim.duration": duration,
                 "sim.start": "trimmed", "actuator.tau_pitch": TAU, "actuator.tau_yaw": TAU,
                 "sensor.noise_pitch": noise, "sensor.noise_yaw": noise, "sensor.seed": seed})
    return tr.Config.rig("quanser").with_overrides(over)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--noise", type=float, default=1e-3, help="white noise sd (rad)")
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    if a.quick:
        a.seeds, a.duration = 3, 10.0
    truth = None
    rows = []
    for seed in range(a.seeds):
        cfg = config(a.duration, seed + 1, a.noise)
        true = cfg.true_plant()
        truth = {n: getattr(true, n) for n in PERTURB} | {"tau_pitch": TAU, "tau_yaw": TAU}
        log = Log.from_result(tr.simulate("pid", cfg, check=False), name=f"seed{seed + 1}")
        t0, c0 = time.perf_counter(), time.process_time()
        est = identify([log], rotor_lag=True)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        rows.append((est, wall, cpu))
        z = [(v - truth[n]) / e for n, _, v, e, _ in est.table()]
        print(f"seed {seed + 1:2d}: {est.status}, {est.iterations} it, {wall:.1f} s wall, "
              f"{cpu:.1f} s cpu ({', '.join(f'{k} {v:.1f}' for k, v in est.timings.items())}); "
              f"max |z| {max(map(abs, z)):.2f}; fit {est.fits[0].fit[0]:.2f} / {est.fits[0].fit[1]:.2f} %",
              flush=True)
    names = rows[0][0].names
    vals = np.array([r[0].value for r in rows])
    ses = np.array([r[0].se for r in rows])
    tv = np.array([truth[n] for n in names])
    inside = np.abs(vals - tv) <= 3 * ses
    print(f"\n{a.seeds} seeds, {a.duration:g} s logs at 1 kHz, noise {a.noise:g} rad")
    print(f"{'param':10s} {'truth':>10s} {'mean est':>10s} {'max err %':>9s} {'sd est':>9s} "
          f"{'mean se':>9s} {'coverage':>8s}")
    for i, n in enumerate(names):
        print(f"{n:10s} {tv[i]:10.5g} {vals[:, i].mean():10.5g} "
              f"{100 * np.max(np.abs(vals[:, i] / tv[i] - 1)):9.3f} "
              f"{vals[:, i].std(ddof=1) if len(rows) > 1 else 0:9.3g} {ses[:, i].mean():9.3g} "
              f"{inside[:, i].mean():8.2f}")
    print(f"all parameters inside 3 s.e.: {np.all(inside, axis=1).mean():.2f} of seeds")
    walls = [r[1] for r in rows]
    cpus = [r[2] for r in rows]
    print(f"time per log: wall median {np.median(walls):.1f} s (max {max(walls):.1f}), "
          f"cpu median {np.median(cpus):.1f} s (one thread)")


if __name__ == "__main__":
    main()
