"""Recovery study of `twinrotor identify`: what it recovers, with what error bars, and whether it
says so, when the model class is exact and when it is not.

**Mismatch cases** (``--study mismatch``, the default): logs of 60 s at 1 kHz from an independent
simulator (tests/rigsim.py: the paper's eq. (11) typed again, its own RK4 with two substeps per
hold piece or scipy's solve_ivp, its own PID, transport delay on the command path, Coulomb
friction of its own shape, encoders), the Table-3 plant, identified from the nominal plant with a
50 ms lag (``identify --rotor-lag``, optionally ``--delay``; the default 30 % held out):

====  =====================================================================  ==================
case  log                                                                    identify
====  =====================================================================  ==================
1     40 ms lag + 4 ms I/O delay, encoders                                   --rotor-lag
2     the same log                                                           --rotor-lag --delay
3     solve_ivp, 50 ms lag + 4 ms delay, 0.03 deg noise                       --rotor-lag
4     the same log                                                           --rotor-lag --delay
5     40 ms lag + 0.02 N m yaw Coulomb friction, 0.5 mrad noise              --rotor-lag
6     solve_ivp, 50 ms lag + 4 ms delay + 0.02 N m yaw Coulomb friction      --rotor-lag
7     the same log                                                           --rotor-lag --delay
====  =====================================================================  ==================

For each: per parameter the error, the Gauss-Newton and the robust s.e. and the error in units of
each; which residual tests fired; the estimates at a bound; the exit status ``identify`` gives (1
when an estimate sits at a bound or the fit did not converge, identified.toml then not written).

**Exact model class** (``--study exact``): the package's own rig model (``--rig quanser``,
encoders, 30 ms rotor lag, stops; no I/O delay, as the model identified) started trimmed at
level flight, PID on square references
(pitch +/-10 deg every 4 s, yaw +/-20 deg every 6 s), the true plant the Table-3 one with J_p
+15 %, J_y -10 %, K_pp +8 %, K_yy -7 %, D_p -20 %, D_y +20 %, white noise of ``--noise`` rad
before the encoders (``sensor.seed`` varies; ``--noise 0`` for quantisation alone), estimated
from the nominal plant and a 50 ms lag over ``--seeds`` seeds: the worst error per parameter, the
coverage of 3 Gauss-Newton and 3 robust s.e., the spread of the estimates against the mean s.e.,
the share of seeds whose residual tests fired, the time per log.

    python scripts/ident_recovery.py                       # the seven mismatch cases (~20 min)
    python scripts/ident_recovery.py --cases 1,2           # some of them
    python scripts/ident_recovery.py --study exact         # 20 seeds of 60 s (about 15 min)
    python scripts/ident_recovery.py --quick               # 10 s logs (both studies: 3 seeds)
"""

import argparse
import math
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import rigsim  # noqa: E402  (the independent simulator)

import twinrotor as tr  # noqa: E402
from twinrotor.ident.estimate import identify  # noqa: E402
from twinrotor.ident.logs import Log, check_log  # noqa: E402

PERTURB = {"J_p": 0.15, "J_y": -0.10, "K_pp": 0.08, "K_yy": -0.07, "D_p": -0.2, "D_y": 0.2}
TAU = 0.03

#: case -> (log options of rigsim.rig_log, identify options, what it shows)
CASES = {
    1: (dict(tau=(0.04, 0.04), delay=0.004), dict(rotor_lag=True),
        "40 ms lag + 4 ms delay, no --delay"),
    2: (dict(tau=(0.04, 0.04), delay=0.004), dict(rotor_lag=True, delay=True),
        "40 ms lag + 4 ms delay, --delay"),
    3: (dict(tau=(0.05, 0.05), delay=0.004, noise=(math.radians(0.03),) * 2, integrator="ivp"),
        dict(rotor_lag=True), "solve_ivp, 50 ms lag + 4 ms delay, 0.03 deg noise, no --delay"),
    4: (dict(tau=(0.05, 0.05), delay=0.004, noise=(math.radians(0.03),) * 2, integrator="ivp"),
        dict(rotor_lag=True, delay=True),
        "solve_ivp, 50 ms lag + 4 ms delay, 0.03 deg noise, --delay"),
    5: (dict(tau=(0.04, 0.04), coulomb=(0.0, 0.02), noise=(5e-4, 5e-4)), dict(rotor_lag=True),
        "40 ms lag + 0.02 N m yaw Coulomb (not freed), 0.5 mrad noise"),
    6: (dict(tau=(0.05, 0.05), delay=0.004, coulomb=(0.0, 0.02), integrator="ivp"),
        dict(rotor_lag=True),
        "solve_ivp, 50 ms lag + 4 ms delay + 0.02 N m yaw Coulomb (not freed), no --delay"),
    7: (dict(tau=(0.05, 0.05), delay=0.004, coulomb=(0.0, 0.02), integrator="ivp"),
        dict(rotor_lag=True, delay=True),
        "solve_ivp, 50 ms lag + 4 ms delay + 0.02 N m yaw Coulomb (not freed), --delay"),
}


def mismatch(args):
    logs = {}
    rows = []
    for case in args.cases:
        opts, iopts, what = CASES[case]
        key = tuple(sorted((k, str(v)) for k, v in opts.items()))
        if key not in logs:
            t0 = time.perf_counter()
            L = rigsim.rig_log(args.duration, seed=case, **opts)
            logs[key] = (check_log(L["t"], L["u"], L["y"], f"case{case}", r=L["r"]),
                         time.perf_counter() - t0)
        log, t_sim = logs[key]
        truth = dict(rigsim.TABLE3, tau_pitch=opts["tau"][0], tau_yaw=opts["tau"][1],
                     delay_pitch=opts.get("delay", 0.0), delay_yaw=opts.get("delay", 0.0))
        t0, c0 = time.perf_counter(), time.process_time()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            est = identify([log], **iopts)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        status = 1 if est.failed else 0
        print(f"\ncase {case}: {what} ({args.duration:g} s log, simulated in {t_sim:.0f} s; "
              f"identify {est.status}, {est.iterations} it, {wall:.0f} s wall, {cpu:.0f} s cpu)")
        print(f"  {'param':12s} {'truth':>10s} {'estimate':>10s} {'err %':>8s} {'GN se %':>8s} "
              f"{'rob se %':>8s} {'err/GN':>7s} {'err/rob':>7s}")
        for i, n in enumerate(est.names):
            v, t = est.value[i], truth[n]
            g, r = est.se_gn[i], est.se[i]
            mark = "  AT A BOUND" if any(b.name == n for b in est.at_bound) else ""
            print(f"  {n:12s} {t:10.5g} {v:10.5g} {100 * (v / t - 1):+8.3f} "
                  f"{100 * g / abs(v):8.3g} {100 * r / abs(v):8.3g} {abs(v - t) / g:7.1f} "
                  f"{abs(v - t) / r:7.1f}{mark}")
        fired = [t.name for t in est.residual_tests if not t.passed]
        cross = [t for t in fired if t.startswith("cross")]
        print(f"  residual tests fired: {', '.join(fired) if fired else 'none'}")
        print(f"  held-out fit {est.headline[0]:.2f} / {est.headline[1]:.2f} %; exit status "
              f"{status}" + (f" ({'; '.join(est.failed)})" if est.failed else ""))
        rows.append((case, what, est, truth, bool(fired), bool(cross), status))
    print("\nsummary")
    print(f"{'case':>4s}  {'J_p err %':>9s} {'J_y err %':>9s} {'worst err/GN':>12s} "
          f"{'worst err/rob':>13s} {'resid fired':>11s} {'cross fired':>11s} {'exit':>4s}  log")
    for case, what, est, truth, fired, cross, status in rows:
        z_gn = max(abs(v - truth[n]) / g for n, v, g in zip(est.names, est.value, est.se_gn))
        z_r = max(abs(v - truth[n]) / r for n, v, r in zip(est.names, est.value, est.se))
        jp = 100 * (est.value[est.names.index("J_p")] / truth["J_p"] - 1)
        jy = 100 * (est.value[est.names.index("J_y")] / truth["J_y"] - 1)
        print(f"{case:4d}  {jp:+9.3f} {jy:+9.3f} {z_gn:12.1f} {z_r:13.1f} {str(fired):>11s} "
              f"{str(cross):>11s} {status:4d}  {what}")


def exact_config(duration, seed, noise):
    over = {f"perturb.{k}": v for k, v in PERTURB.items()}
    over.update({"ref.kind_pitch": "square", "ref.kind_yaw": "square",
                 "ref.amplitude_pitch": math.radians(10.0), "ref.amplitude_yaw": math.radians(20.0),
                 "ref.period_pitch": 4.0, "ref.period_yaw": 6.0, "sim.duration": duration,
                 "sim.start": "trimmed", "actuator.tau_pitch": TAU, "actuator.tau_yaw": TAU,
                 "sensor.noise_pitch": noise, "sensor.noise_yaw": noise, "sensor.seed": seed,
                 "sim.io_delay": 0})  # the model identified has no delay: the class is exact
    return tr.Config.rig("quanser").with_overrides(over)


def exact(args):
    truth = None
    rows = []
    for seed in range(args.seeds):
        cfg = exact_config(args.duration, seed + 1, args.noise)
        true = cfg.true_plant()
        truth = {n: getattr(true, n) for n in PERTURB} | {"tau_pitch": TAU, "tau_yaw": TAU}
        log = Log.from_result(tr.simulate("pid", cfg, check=False), name=f"seed{seed + 1}")
        t0, c0 = time.perf_counter(), time.process_time()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            est = identify([log], rotor_lag=True)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        rows.append((est, wall, cpu))
        z = [(v - truth[n]) / e for n, _, v, e, _ in est.table()]
        print(f"seed {seed + 1:2d}: {est.status}, {est.iterations} it, {wall:.1f} s wall, "
              f"{cpu:.1f} s cpu; max |z| robust {max(map(abs, z)):.2f}; held-out fit "
              f"{est.headline[0]:.2f} / {est.headline[1]:.2f} %; residual tests fired: "
              f"{sum(not t.passed for t in est.residual_tests)}", flush=True)
    names = rows[0][0].names
    vals = np.array([r[0].value for r in rows])
    se_r = np.array([r[0].se for r in rows])
    se_g = np.array([r[0].se_gn for r in rows])
    tv = np.array([truth[n] for n in names])
    in_r = np.abs(vals - tv) <= 3 * se_r
    in_g = np.abs(vals - tv) <= 3 * se_g
    print(f"\n{args.seeds} seeds, {args.duration:g} s logs at 1 kHz (70 % estimated), noise "
          f"{args.noise:g} rad")
    print(f"{'param':10s} {'truth':>10s} {'mean est':>10s} {'max err %':>9s} {'sd est':>9s} "
          f"{'mean GN se':>10s} {'mean rob se':>11s} {'cov GN':>6s} {'cov rob':>7s}")
    for i, n in enumerate(names):
        print(f"{n:10s} {tv[i]:10.5g} {vals[:, i].mean():10.5g} "
              f"{100 * np.max(np.abs(vals[:, i] / tv[i] - 1)):9.3f} "
              f"{vals[:, i].std(ddof=1) if len(rows) > 1 else 0:9.3g} {se_g[:, i].mean():10.3g} "
              f"{se_r[:, i].mean():11.3g} {in_g[:, i].mean():6.2f} {in_r[:, i].mean():7.2f}")
    fired = np.mean([not r[0].residuals_white for r in rows])
    print(f"all parameters inside 3 s.e.: Gauss-Newton {np.all(in_g, axis=1).mean():.2f}, robust "
          f"{np.all(in_r, axis=1).mean():.2f} of seeds; residual tests fired in {fired:.2f}")
    walls = [r[1] for r in rows]
    cpus = [r[2] for r in rows]
    print(f"time per log: wall median {np.median(walls):.1f} s (max {max(walls):.1f}), "
          f"cpu median {np.median(cpus):.1f} s")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--study", choices=("mismatch", "exact"), default="mismatch")
    ap.add_argument("--cases", default=",".join(map(str, CASES)),
                    help="mismatch cases (comma list of 1-7)")
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--noise", type=float, default=1e-3, help="white noise sd (rad), exact study")
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    a.cases = [int(c) for c in a.cases.split(",") if c.strip()]
    if a.quick:
        a.seeds, a.duration = 3, 10.0
    print(f"machine: {_machine()}")
    (mismatch if a.study == "mismatch" else exact)(a)


def _machine():
    import os
    import platform

    cpu = platform.processor() or "cpu"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return f"{cpu}, {os.cpu_count()} cores, load {load:.1f}"


if __name__ == "__main__":
    main()
