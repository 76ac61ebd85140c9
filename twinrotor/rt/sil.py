"""Software in the loop: the exported C in its runner against the plant server, logged and timed.

:func:`run_sil` writes the runner of a scheme and configuration (:mod:`twinrotor.rt.runner`),
compiles it, serves the configuration's plant (:mod:`twinrotor.rt.server`) on loopback UDP or on
a pty pair (the serial path), runs the runner as its own process, and merges the two sides' logs
into a run in :func:`twinrotor.simulate`'s format: the plant's signals from the server, the
references, voltages and saturation flags from the runner, the metrics' logs and the metrics
themselves computed by the loop's own metric block over those signals
(:attr:`twinrotor.closed_loop.ClosedLoop.metric`), the controller's final state from the
runner's summary. The scheme's internal signals are not in it: the exported C does not expose
them.

In lock-step the runner waits for each measurement and the plant answers each command, so the
run is the loop's: its metrics equal ``simulate``'s (1e-9 by default, ``tol``; what
:attr:`SilResult.equal` says). In real time both run on their clocks; the metrics are reported
beside ``simulate``'s with their difference. The runner's timing columns (wake-up latency, compute
time, round trip, period, deadline misses, the loop's state) are added to the log, and
:func:`timing_stats` summarises them (period p50 / p99 / max, jitter, misses).
:meth:`SilResult.write` writes ``sil.csv`` (``replay`` and ``identify`` read it), ``sil.json``
and ``timing.png``.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import subprocess
import tempfile
import threading
import tty
from pathlib import Path

import numpy as np

from twinrotor.closed_loop import BLOCK, CORE_LOG
from twinrotor.controllers.user import resolve_scheme
from twinrotor.errors import TwinrotorInputError
from twinrotor.result import SimulationResult, metric_findings, provenance_lines, write_csv
from twinrotor.rt.plant import ROW, PlantSide
from twinrotor.rt.runner import build_runner, write_runner
from twinrotor.rt.runner_c import LOG_COLUMNS
from twinrotor.rt.server import MODES, PlantServer, SerialTransport, UdpTransport

__all__ = ["SilResult", "run_sil", "timing_stats", "TRANSPORTS", "SIL_FILES", "TIMING_COLUMNS",
           "LOCKSTEP_TOL", "read_runner_log"]

TRANSPORTS = ("udp", "serial")
#: The files :meth:`SilResult.write` writes.
SIL_FILES = ("sil.csv", "sil.json", "timing.png", "runner/*", "runner/.sources.sha256")
#: The runner's columns added to the log (with the prefix ``rt_``), and their units.
TIMING_COLUMNS = (("state", "-"), ("stale", "samples"), ("wake", "s"), ("latency", "s"),
                  ("compute", "s"), ("rtt", "s"), ("period", "s"), ("miss", "-"))
#: The largest difference of a metric between a lock-step run and ``simulate`` that is equality.
LOCKSTEP_TOL = 1e-9
_COL = {name: i for i, (name, _) in enumerate(LOG_COLUMNS)}
_ROW = {name: i for i, name in enumerate(ROW)}


class SilResult:
    """A software-in-the-loop run (:func:`run_sil`).

    Attributes
    ----------
    result : SimulationResult
        The run in ``simulate``'s format (signals, metrics, warnings).
    reference : SimulationResult
        ``simulate``'s run of the same scheme and configuration.
    mode, transport : str
    timing : dict
        :func:`timing_stats` of the runner's log, with the runner's summary (privileges got,
        watchdog and safety trips) and the plant server's counters.
    runner_log : ndarray
        The runner's log (samples x :data:`~twinrotor.rt.runner_c.LOG_COLUMNS`).
    differences : dict
        ``{metric: SIL - simulate}`` (NaN where both are NaN: not applicable).
    """

    def __init__(self, result, reference, mode, transport, timing, runner_log, tol):
        self.result, self.reference = result, reference
        self.mode, self.transport, self.timing = mode, transport, timing
        self.runner_log, self.tol = runner_log, tol
        self.differences = {}
        for key, v in result.metrics.items():
            w = reference.metrics.get(key)
            if isinstance(v, bool) or isinstance(w, bool):
                self.differences[key] = 0.0 if v == w else math.inf
            elif isinstance(v, (int, float)) and isinstance(w, (int, float)):
                both_nan = math.isnan(v) and math.isnan(w)
                self.differences[key] = math.nan if both_nan else float(v) - float(w)

    @property
    def max_difference(self) -> float:
        """The largest |SIL - simulate| over the metrics (inf where one is NaN and not the other)."""
        d = [abs(v) if not math.isnan(v) else 0.0 for v in self.differences.values()]
        nan_one = [k for k, v in self.differences.items() if isinstance(v, float) and math.isnan(v)
                   and not (math.isnan(self.result.metrics[k]) and math.isnan(self.reference.metrics[k]))]
        return math.inf if nan_one else max(d, default=0.0)

    @property
    def complete(self) -> bool:
        """Whether the run has every sample the runner was asked for."""
        r = self.timing.get("runner", {})
        return self.timing.get("samples") == r.get("samples_requested", self.timing.get("samples"))

    @property
    def equal(self) -> bool:
        """Whether the run is complete and every metric within :attr:`tol` of ``simulate``'s
        (the lock-step claim)."""
        return self.complete and self.max_difference <= self.tol

    def to_dict(self) -> dict:
        """The run's metrics beside ``simulate``'s, their differences and the timing."""
        from twinrotor.metrics import column_units
        from twinrotor.result import json_safe

        units = column_units()
        return json_safe({
            "controller": self.result.controller, "mode": self.mode, "transport": self.transport,
            "provenance": self.result.config.provenance(),
            "metrics": dict(self.result.metrics), "simulate": dict(self.reference.metrics),
            "difference": self.differences, "units": units,
            "max_abs_difference": self.max_difference, "tolerance": self.tol,
            "equal": self.equal if self.mode == "lockstep" else None,
            "timing": self.timing, "warnings": list(self.result.warnings)})

    def write(self, out) -> list[Path]:
        """``sil.csv`` (the run in ``simulate --out``'s format, then the ``rt_*`` timing
        columns), ``sil.json`` (:meth:`to_dict`) and ``timing.png`` into ``out``; returns the
        paths."""
        from twinrotor.outdir import atomic_path, write_text

        out = Path(out)
        r = self.result
        n = r.t.size
        tl = self.runner_log[:n]
        header = ",".join(["t [s]"] + [f"{k} [{r.units[k]}]" for k in r.names]
                          + [f"rt_{k} [{u}]" for k, u in TIMING_COLUMNS])
        head = "\n".join(provenance_lines(r.controller, r.config)
                         + [f"# sil: {self.mode} over {self.transport}; rt_* the runner's timing "
                            "(state 0 run, 1 hold, 2 watchdog, 3 safety)", header])
        cols = [r.t, *r.signals] + [tl[:, _COL[k]] for k, _ in TIMING_COLUMNS]
        paths = []
        with atomic_path(out / "sil.csv") as tmp:
            write_csv(tmp, head, cols)
        paths.append(out / "sil.csv")
        paths.append(write_text(out / "sil.json", json.dumps(self.to_dict(), indent=2,
                                                             allow_nan=False) + "\n"))
        paths.append(plot_timing(self, out / "timing.png"))
        return paths


def read_runner_log(path) -> np.ndarray:
    """The runner's CSV log (``--log``) as an array (samples x
    :data:`~twinrotor.rt.runner_c.LOG_COLUMNS`), after its trailer is checked
    (:func:`twinrotor.trailer.check_csv`: a log cut short or edited is refused in one line)."""
    from twinrotor.trailer import check_csv

    check_csv(path, f"runner log {path}")
    with open(path) as fh:
        lines = [ln for ln in fh if not ln.startswith("#")]
    if len(lines) < 1:
        raise TwinrotorInputError(f"{path}: not a runner log (no header)")
    if len(lines) == 1:
        return np.empty((0, len(LOG_COLUMNS)))
    data = np.loadtxt(lines[1:], delimiter=",", ndmin=2)
    if data.shape[1] != len(LOG_COLUMNS):
        raise TwinrotorInputError(f"{path}: {data.shape[1]} columns, a runner log has "
                                  f"{len(LOG_COLUMNS)}")
    return data


def timing_stats(log: np.ndarray, dt: float) -> dict:
    """Percentiles of the runner's timing columns (s): the period (p50, p99, max), its jitter
    (|period - dt|: p99, max, and its standard deviation), the wake-up latency, the compute time
    and the round trip (p50, p99, max each), and the counts of deadline misses, stale samples,
    held samples."""
    def pct(col):
        v = log[:, _COL[col]]
        v = v[np.isfinite(v)]
        if not v.size:
            return {"p50": None, "p99": None, "max": None, "n": 0}
        return {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99)),
                "max": float(v.max()), "n": int(v.size)}

    per = log[:, _COL["period"]]
    per = per[np.isfinite(per)]
    jit = np.abs(per - dt)
    state = log[:, _COL["state"]]
    return {
        "dt": dt, "samples": int(log.shape[0]),
        "period": pct("period"),
        "jitter": {"p99": float(np.percentile(jit, 99)) if jit.size else None,
                   "max": float(jit.max()) if jit.size else None,
                   "sd": float(per.std()) if per.size else None},
        "latency": pct("latency"), "compute": pct("compute"), "rtt": pct("rtt"),
        "misses": int(np.nansum(log[:, _COL["miss"]])),
        "stale": int(np.sum(log[:, _COL["stale"]] > 0)),
        "held": int(np.sum(state == 1)), "zeroed": int(np.sum(state >= 2)),
    }


def plot_timing(sil: SilResult, path) -> Path:
    """Histograms of the period, the wake-up latency, the compute time and the round trip (us),
    counts on a log scale; written atomically to ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from twinrotor.outdir import atomic_path

    log, dt = sil.runner_log, sil.timing["dt"]
    fig, axes = plt.subplots(2, 2, figsize=(9, 6))
    for ax, (col, label) in zip(axes.ravel(), (("period", "period"), ("latency", "wake-up latency"),
                                                ("compute", "compute time"),
                                                ("rtt", "I/O round trip"))):
        v = log[:, _COL[col]]
        v = v[np.isfinite(v)] * 1e6
        if v.size:
            ax.hist(v, bins=60, color="tab:blue")
            ax.set_yscale("log")
            p99 = np.percentile(v, 99)
            ax.axvline(p99, color="tab:red", lw=1, label=f"p99 {p99:.1f} us")
            if col == "period":
                ax.axvline(dt * 1e6, color="k", lw=1, ls="--", label=f"dt {dt * 1e6:g} us")
            ax.legend(fontsize=8)
        else:
            ax.text(0.5, 0.5, "not measured in this mode", ha="center", va="center",
                    transform=ax.transAxes)
        ax.set_xlabel(f"{label} [us]")
        ax.set_ylabel("samples")
    t = sil.timing
    fig.suptitle(f"{sil.result.controller}, {sil.mode} over {sil.transport}: "
                 f"{t['samples']} samples, {t['misses']} deadline misses, {t['stale']} stale; "
                 f"SCHED_FIFO {'on' if t['runner'].get('sched_fifo') else 'off'}", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=90)
    plt.close(fig)
    return path


def _sources_digest(directory: Path) -> str:
    import hashlib

    from twinrotor.rt.runner_c import SOURCES

    h = hashlib.sha256()
    for name in sorted(p.name for p in directory.iterdir() if p.suffix in (".c", ".h")):
        h.update(name.encode() + b"\0" + (directory / name).read_bytes() + b"\0")
    assert SOURCES  # the sources named there are among the .c files hashed
    return h.hexdigest()


def prepare_runner(scheme, config, directory) -> Path:
    """Write the runner of ``scheme`` under ``config`` into ``directory`` and compile it, unless
    the program there was built from the same sources; returns the executable."""
    d = Path(directory)
    write_runner(scheme, config, d)
    digest = _sources_digest(d)
    stamp, exe = d / ".sources.sha256", d / "twinrotor_runner"
    if exe.exists() and stamp.exists() and stamp.read_text().strip() == digest:
        return exe
    exe = build_runner(d)
    from twinrotor.outdir import write_text

    write_text(stamp, digest + "\n")
    return exe


def run_sil(controller, config, mode: str = "lockstep", transport: str = "udp",
            workdir=None, runner_args=(), tol: float = LOCKSTEP_TOL,
            timeout: float | None = None) -> SilResult:
    """Run ``controller``'s exported C in its runner against the plant server (module docstring).

    Parameters
    ----------
    controller : str or Scheme
    config : Config
        The run (``sim.duration``, the rig's options, the reference, the disturbance).
    mode : {"lockstep", "realtime"}
    transport : {"udp", "serial"}
        Loopback UDP, or a pty pair (``os.openpty``) for the serial path.
    workdir : path, optional
        Where the runner is written and compiled (reused when its sources are unchanged);
        a temporary directory if None.
    runner_args : sequence of str
        More options for the runner (``--no-rt``, ``--watchdog 0.1``).
    tol : float
        The lock-step equality's tolerance on the metrics (default 1e-9).
    timeout : float, optional
        Seconds to wait for the runner (default: twice the run's duration + 30 s).

    Returns
    -------
    SilResult
    """
    if mode not in MODES:
        raise TwinrotorInputError(f"mode {mode!r}: valid: {', '.join(MODES)}")
    if transport not in TRANSPORTS:
        raise TwinrotorInputError(f"transport {transport!r}: valid: {', '.join(TRANSPORTS)}")
    scheme = resolve_scheme(controller)
    config.validate()
    scheme.validate(config)
    if mode == "lockstep" and config.value("sim.jitter_model") != "ideal":
        raise TwinrotorInputError(
            f"sim.jitter_model = {config.value('sim.jitter_model')}: a lock-step run has the "
            "nominal timing (the plant answers each command before the next sample); the jitter "
            "of a real loop is what a --realtime run measures (sim.jitter_model = ideal here)")
    plant = PlantSide(config, scheme)
    with contextlib.ExitStack() as stack:
        if workdir is None:
            workdir = stack.enter_context(tempfile.TemporaryDirectory(prefix="twinrotor-sil-"))
        workdir = Path(workdir)
        exe = prepare_runner(scheme, config, workdir)
        log_path, summary_path = workdir / "runner_log.csv", workdir / "runner_summary.json"
        for p in (log_path, summary_path):
            if p.exists():
                p.unlink()
        if transport == "udp":
            tr = UdpTransport("127.0.0.1", 0)
            stack.callback(tr.close)
            where = ["--udp", f"127.0.0.1:{tr.address[1]}"]
        else:
            master, slave = os.openpty()
            tty.setraw(slave)
            stack.callback(os.close, master)
            stack.callback(os.close, slave)
            tr = SerialTransport(master)
            where = ["--serial", os.ttyname(slave)]
        server = PlantServer(plant, tr, mode)
        thread = threading.Thread(target=server.serve, kwargs={"idle_timeout": 30.0}, daemon=True)
        thread.start()
        argv = [str(exe), *where, "--samples", str(plant.n), "--log", str(log_path),
                "--summary", str(summary_path), *(["--lockstep"] if mode == "lockstep" else []),
                *runner_args]
        limit = timeout if timeout is not None else 2 * plant.n * plant.dt + 30
        try:
            proc = subprocess.run(argv, capture_output=True, text=True, timeout=limit)
        except subprocess.TimeoutExpired:
            server.stop()
            thread.join()
            raise RuntimeError(f"the runner did not finish within {limit:g} s") from None
        # the server may not have read the runner's last datagrams when the runner exits (its
        # own clock trails the runner's in real time): let it finish, then stop it
        thread.join(timeout=2.0 + 0.1 * plant.n * plant.dt if mode == "realtime" else 5.0)
        server.stop()
        thread.join()
        if not summary_path.exists():
            if proc.returncode == 2:  # the runner refused its options or a value: the user's
                raise TwinrotorInputError("the runner refused its options: "
                                          + proc.stderr.strip().splitlines()[0][:500])
            raise RuntimeError(f"the runner failed (exit {proc.returncode}): "
                               f"{proc.stderr.strip()[-1000:]}")
        summary = json.loads(summary_path.read_text())
        rlog = read_runner_log(log_path)
        run = server.run
    n = min(rlog.shape[0], run.samples)
    if n == 0:
        raise RuntimeError(f"the runner ran no sample (exit {proc.returncode}): "
                           f"{proc.stderr.strip()[-1000:]}")
    result = _merged(scheme, config, plant, run, rlog[:n], summary)
    from twinrotor.engines.run import simulate

    reference = simulate(scheme, result.config)  # as long as the SIL run
    timing = timing_stats(rlog[:n], plant.dt)
    timing["runner"] = {k: summary[k] for k in ("sched_fifo", "mlockall", "rt_requested",
                                                "watchdog_at", "safety_at", "status", "refused",
                                                "samples", "samples_requested")}
    timing["runner"]["warnings"] = [ln for ln in proc.stderr.splitlines() if "warning" in ln]
    timing["server"] = dict(server.counters)
    return SilResult(result, reference, mode, transport, timing, rlog[:n], tol)


def _merged(scheme, config, plant, run, rlog, summary) -> SimulationResult:
    """The run in ``simulate``'s format from the plant's rows and the runner's log."""
    loop = plant.loop
    n = rlog.shape[0]
    rows = run.rows[:n]
    col = lambda name: rows[:, _ROW[name]]  # noqa: E731
    r = rlog[:, [_COL["ref_theta"], _COL["ref_psi"]]]
    sat = np.abs(rlog[:, [_COL["sat_theta"], _COL["sat_psi"]]])
    # a run cut short (a real-time plant ended by the runner's STOP) is a run of n samples:
    # the metrics that depend on the length (the steady-state window) are those of n
    cfg = config.with_overrides({"sim.duration": n * plant.dt}) if n != plant.n else config
    P = loop.vector(cfg)
    y0 = loop.P.sub(P, ["sim.theta0", "sim.psi0"])
    acc, mlog = _metrics_over(loop, P, rows, r, np.asarray(y0, dtype=float).ravel(), sat)
    core = {"theta": col("theta"), "psi": col("psi"), "theta_dot": col("theta_dot"),
            "psi_dot": col("psi_dot"), "u_theta": col("u_theta"), "u_psi": col("u_psi"),
            "d_theta": col("d_theta"), "d_psi": col("d_psi"), "tau_theta": col("tau_theta"),
            "tau_psi": col("tau_psi"), "alpha_theta": col("alpha_theta"),
            "alpha_psi": col("alpha_psi"), "s_theta": col("s_theta"), "s_psi": col("s_psi"),
            "ref_theta": r[:, 0], "ref_psi": r[:, 1], "theta_meas": run.y[:n, 0],
            "psi_meas": run.y[:n, 1], "v_theta": col("v_theta"), "v_psi": col("v_psi")}
    from twinrotor.metrics import metric_log_names

    mnames = [m for m, _ in metric_log_names(loop.metrics)]
    names = tuple(k for k, _ in CORE_LOG) + tuple(mnames)
    signals = np.vstack([core[k] for k, _ in CORE_LOG] + ([mlog] if len(mnames) else []))
    # the final loop state the metrics and the scheme's final metrics read
    z = np.zeros(len(loop.z))
    z[loop.z.slice("m.")] = acc
    z[loop.z.slice("x.")] = rows[-1, [_ROW[k] for k in ("xn_theta", "xn_psi", "xn_theta_dot",
                                                         "xn_psi_dot")]]
    nc = len(loop.c)
    if nc:
        z[loop.z.slice("c.")] = np.asarray(summary["z_final"][:nc], dtype=float)
    metrics = loop.metrics_of(z, P)
    units = {k: u for k, u in CORE_LOG} | {m: u for m, u in metric_log_names(loop.metrics)}
    res = SimulationResult(scheme.name, cfg, np.arange(n) * plant.dt, signals, names, units,
                           metrics)
    res.warnings = [msg for _, msg in metric_findings(metrics, cfg.true_plant())]
    return res


def _metrics_over(loop, P, rows, r, y0, sat):
    """The metric block run over the logged signals: ``(final accumulators, logs)``."""
    met, n = loop.metric, rows.shape[0]
    acc = np.array(loop.metric_init.call([])[0]).ravel()
    nlog = int(met.numel_out(1))
    logs = np.empty((nlog, n))
    ang = rows[:, [_ROW["theta"], _ROW["psi"]]].T
    u = rows[:, [_ROW["u_theta"], _ROW["u_psi"]]].T
    alpha = rows[:, [_ROW["alpha_theta"], _ROW["alpha_psi"]]].T
    xn = rows[:, [_ROW[k] for k in ("xn_theta", "xn_psi", "xn_theta_dot", "xn_psi_dot")]].T
    done = 0
    while done < n:
        b = min(BLOCK, n - done)
        f = _block(met, b)
        s = slice(done, done + b)
        accs, lg = f(acc, np.arange(done, done + b, dtype=float)[None, :], ang[:, s], r[s].T,
                     np.repeat(y0[:, None], b, axis=1), u[:, s], sat[s].T, alpha[:, s], xn[:, s],
                     np.repeat(np.asarray(P, dtype=float)[:, None], b, axis=1))
        acc = np.array(accs)[:, -1]
        if nlog:
            logs[:, s] = np.array(lg)
        done += b
    return acc, logs


_BLOCKS = {}


def _block(met, b):
    key = (id(met), b)
    if key not in _BLOCKS:
        _BLOCKS[key] = (met, met.mapaccum(f"met_block_{b}", b))
    return _BLOCKS[key][1]
