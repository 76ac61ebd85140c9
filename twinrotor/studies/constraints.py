"""Constraint study: ``mpc`` against a PID of the same closed-loop bandwidth, on a square pitch
reference under the paper's pulse disturbance, with a pitch range to keep.

The bandwidth of a scheme is the -3 dB frequency of its linear loop's pitch reference-to-angle
response (:func:`pitch_bandwidth`, :mod:`twinrotor.analysis.loop`, at the hover trim). The PID
of the same bandwidth keeps the shape of Table 4's gains and scales their frequency by lambda
(k_d lambda, k_p lambda^2, k_i lambda^3 on both axes), lambda found by bisection. The MPC keeps
its prediction inside ``range - margin`` (``mpc.theta_limit``, a soft limit at every sample of its
horizon); its peak is to stay within that soft limit plus 0.5 deg. The study reports, per run, the
pitch peak, the time outside the range, the largest commanded voltage against the limit and the
steady-state error at the end of each constant stretch of the reference, and draws the runs; a
third run, the same MPC without its pitch limit (:data:`UNLIMITED`), shows how far the limit
moved the peak.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from twinrotor.analysis import loop_model
from twinrotor.engines.run import simulate
from twinrotor.params import Config

__all__ = ["pitch_bandwidth", "same_bandwidth_pid", "ConstraintStudy", "constraint_study",
           "study_figure", "SCENARIO", "STUDY_MPC", "UNLIMITED"]

#: The study's scenario: a 15 deg pitch square (period 20 s) under the paper's pulses, 40 s.
SCENARIO = {"ref.kind_pitch": "square", "ref.amplitude_pitch": math.radians(15.0),
            "ref.period_pitch": 20.0, "disturbance.kind": "pulse", "sim.duration": 40.0}
#: The MPC's settings in the study: a heavier pitch weight, a lighter pitch voltage weight and a
#: heavier pitch integral than the defaults, so that the unconstrained step would overshoot the
#: soft limit (the constraint is active; no yaw integral: the disturbance estimate makes it
#: offset-free), a faster pitch disturbance estimate (the study's sensors are exact, so the
#: filter need not average out the encoders' quantisation) and a soft penalty stiff enough to
#: hold the limit (mpc.rho = 1e5); the PID is then scaled to the same bandwidth.
STUDY_MPC = {"mpc.q_theta": 2000.0, "mpc.r_pitch": 0.005, "mpc.q_int_theta": 1000.0,
             "mpc.q_int_psi": 0.0, "mpc.kf_dist_pitch": 3.0, "mpc.rho": 1e5}
#: The name of the study's third run: the same MPC without its pitch limit (how far the
#: constraint moved the peak).
UNLIMITED = "mpc, no pitch limit"
#: The constant disturbance of the steady-state check: the pulse held on from 1 s to the end.
HELD_PULSE = {"disturbance.pulse_period": 1e4, "disturbance.pulse_width": 0.999}


def pitch_bandwidth(config: Config, controller: str) -> float:
    """-3 dB frequency (rad/s) of the linear loop's pitch reference-to-angle response."""
    import control as ct

    lm = loop_model(config, controller, 0.0)
    G = lm.closed[lm.closed.output_labels.index("theta"), lm.closed.input_labels.index("r_theta")]
    w = np.logspace(-2, math.log10(math.pi / lm.dt) - 1e-6, 3000)
    mag = np.abs(ct.frequency_response(G, w).complex.ravel())
    below = np.nonzero(mag < mag[0] / math.sqrt(2.0))[0]
    return float(w[below[0]]) if below.size else float(w[-1])


def same_bandwidth_pid(config: Config, target: float, iters: int = 12) -> tuple[dict, float]:
    """Overrides of Table 4's PID scaled to the pitch bandwidth ``target`` (rad/s), and lambda."""
    v = config.value

    def gains(lam):
        return {f"pid.{k}_{ax}": v(f"pid.{k}_{ax}") * lam ** e for ax in ("pitch", "yaw")
                for k, e in (("kd", 1), ("kp", 2), ("ki", 3))}

    lo, hi = 0.05, 20.0
    for _ in range(iters):  # bisection on log lambda
        mid = math.sqrt(lo * hi)
        if pitch_bandwidth(config.with_overrides(gains(mid)), "pid") < target:
            lo = mid
        else:
            hi = mid
    lam = math.sqrt(lo * hi)
    return gains(lam), lam


@dataclasses.dataclass
class ConstraintStudy:
    """The two runs and their figures (:func:`constraint_study`).

    Attributes
    ----------
    range_rad, margin_rad : float
        The pitch range to keep (+/-, rad) and the MPC's margin inside it (rad).
    bandwidth_rad_s : dict
        ``{"mpc": ..., "pid": ..., UNLIMITED: ...}``: the pitch bandwidths (rad/s; the
        unconstrained MPC's is the MPC's: the same linear loop).
    pid_scale : float
        lambda of the PID's gains.
    runs : dict
        ``{"mpc": SimulationResult, "pid": SimulationResult, UNLIMITED: SimulationResult}``.
    rows : dict
        Per run: ``pitch_peak_rad``, ``time_outside_s``, ``u_cmd_max_V`` (largest |command|,
        before the loop's saturation), ``u_limit_V``, ``steady_error_rad`` (largest |r - y| at
        the ends of the reference's constant stretches, both axes), ``held_steady_error_rad``
        (the same with the pulse held on: a constant disturbance torque; NaN for the MPC without
        its limit, which is not run so), ``unconverged_fraction``
        (MPC samples whose solve ended above ``mpc.tol``).
    """

    range_rad: float
    margin_rad: float
    bandwidth_rad_s: dict
    pid_scale: float
    runs: dict
    rows: dict

    def table(self) -> str:
        """The rows as a Markdown table (degrees at the edge)."""
        head = ("| run | pitch bandwidth (rad/s) | pitch peak (deg) | time outside +/-"
                f"{math.degrees(self.range_rad):.4g} deg (s) | largest command (V, limit "
                f"{self.rows['mpc']['u_limit_V']:g}) | error at the stretches' ends (deg) | "
                "the same, pulse held on (deg) |\n"
                "|---|---|---|---|---|---|---|\n")
        lines = []
        for name, row in self.rows.items():
            h = row["held_steady_error_rad"]
            held = "-" if math.isnan(h) else f"{math.degrees(h):.4f}"
            lines.append(f"| {name} | {self.bandwidth_rad_s[name]:.3g} | "
                         f"{math.degrees(row['pitch_peak_rad']):.2f} | {row['time_outside_s']:.3f} "
                         f"| {row['u_cmd_max_V']:.2f} | {math.degrees(row['steady_error_rad']):.4f} "
                         f"| {held} |")
        return head + "\n".join(lines) + "\n"


def constraint_study(config: Config | None = None, range_deg: float = 20.0,
                     margin_deg: float = 3.0, mpc: dict | None = None,
                     bisections: int = 12) -> ConstraintStudy:
    """Run the study (module docstring) under ``config`` (default the defaults) with
    :data:`SCENARIO` applied, the MPC's weights ``mpc`` (default :data:`STUDY_MPC`)."""
    base = (config or Config()).with_overrides(SCENARIO)
    rng, margin = math.radians(range_deg), math.radians(margin_deg)
    mpc_cfg = base.with_overrides({**(STUDY_MPC if mpc is None else mpc),
                                   "mpc.theta_limit": rng - margin})
    bw_mpc = pitch_bandwidth(mpc_cfg, "mpc")
    pid_over, lam = same_bandwidth_pid(base, bw_mpc, bisections)
    pid_cfg = base.with_overrides(pid_over)
    bw_pid = pitch_bandwidth(pid_cfg, "pid")
    free_cfg = mpc_cfg.with_overrides({"mpc.theta_limit": math.pi / 2})
    runs = {"mpc": simulate("mpc", mpc_cfg), "pid": simulate("pid", pid_cfg),
            UNLIMITED: simulate("mpc", free_cfg)}
    held = {name: simulate(name, c.with_overrides(HELD_PULSE), log=True)
            for name, c in (("mpc", mpc_cfg), ("pid", pid_cfg))}
    umax = base.plant.u_p_max
    rows = {}
    for name, r in runs.items():
        th = np.asarray(r["theta"])
        dt = base.value("sim.dt")
        err = _ends_error(r, base)
        u_cmd = np.column_stack([r["u_theta"], r["u_psi"]])
        rows[name] = {"pitch_peak_rad": float(np.max(np.abs(th))),
                      "time_outside_s": float(np.sum(np.abs(th) > rng) * dt),
                      "u_cmd_max_V": float(np.max(np.abs(u_cmd[:, 0]))), "u_limit_V": umax,
                      "steady_error_rad": float(err),
                      "held_steady_error_rad": (_ends_error(held[name], base) if name in held
                                                else math.nan),
                      "unconverged_fraction": (float(np.mean(1 - np.asarray(r["mpc_converged"])[
                          np.asarray(r["mpc_sample"]) > 0])) if name != "pid" else 0.0)}
    return ConstraintStudy(rng, margin, {"mpc": bw_mpc, "pid": bw_pid, UNLIMITED: bw_mpc}, lam,
                           runs, rows)


def _ends_error(r, config):
    """Largest |r - y| (rad, both axes) at the last sample of each 10 s stretch of the square."""
    dt = config.value("sim.dt")
    ends = [int(round(t / dt)) - 1 for t in np.arange(10.0, config.value("sim.duration") + 1e-9,
                                                        10.0)]
    return float(max(max(abs(r["ref_theta"][i] - r["theta"][i]), abs(r["ref_psi"][i] - r["psi"][i]))
                     for i in ends))


def study_figure(study: ConstraintStudy, path) -> None:
    """The runs: pitch against the range and the MPC's limit, and the voltages against the
    limit (PNG; the MPC without its limit dashed)."""
    from twinrotor.viz.plots import plt, save_figure

    fig, ax = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    for name, style in (("pid", dict(color="tab:orange", lw=1.2)),
                        (UNLIMITED, dict(color="tab:green", lw=0.9, ls="--")),
                        ("mpc", dict(color="tab:blue", lw=1.2))):
        r = study.runs[name]
        ax[0].plot(r.t, np.degrees(r["theta"]), label=f"{name} "
                   f"(bandwidth {study.bandwidth_rad_s[name]:.3g} rad/s)", **style)
        ax[1].plot(r.t, r["u_theta"], label=name, **style)
    r = study.runs["mpc"]
    ax[0].plot(r.t, np.degrees(r["ref_theta"]), color="k", lw=0.8, ls="--", label="reference")
    for s in (1, -1):
        ax[0].axhline(s * math.degrees(study.range_rad), color="tab:red", lw=1.0,
                      label="range to keep" if s == 1 else None)
        ax[0].axhline(s * math.degrees(study.range_rad - study.margin_rad), color="tab:red",
                      lw=0.8, ls=":", label="mpc.theta_limit" if s == 1 else None)
        ax[1].axhline(s * study.rows["mpc"]["u_limit_V"], color="tab:red", lw=1.0,
                      label="voltage limit" if s == 1 else None)
    ax[0].set_ylabel("pitch (deg)")
    ax[1].set_ylabel("pitch voltage command (V)")
    ax[1].set_xlabel("time (s)")
    ax[0].legend(loc="upper right", fontsize=8)
    ax[1].legend(loc="upper right", fontsize=8)
    ax[0].set_title("MPC and a PID of the same pitch bandwidth: 15 deg square, pulse disturbance")
    save_figure(fig, path)
