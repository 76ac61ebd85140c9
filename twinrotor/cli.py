"""The ``twinrotor`` command line: parse, call the library, write files.

Text from the command line (``--set KEY=VALUE``, ``--axis KEY=V1,V2``) is converted here, once, by
the declared type of each key; the library receives typed values. Refused input (a bad
parameter, file or value) prints one line on standard error and exits with status 2, without a
traceback; so does what the system or the numbers refuse later (OSError, OverflowError,
LinAlgError, ValueError, MemoryError). Any other exception is a bug: one line, status 3, and the
traceback with ``--debug``. A usage error is the usage line and one error line (status 2).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from twinrotor.errors import TwinrotorInputError

__all__ = ["main", "derive_model_main", "parser"]


#: Exit status of an internal error (a bug in twinrotor, not refused input); 2 is refused input,
#: 1 a result that failed (a diverged run, an unstable loop), 130 an interrupt.
EXIT_INTERNAL = 3


def main(argv=None) -> int:
    """Entry point of the ``twinrotor`` command; returns the exit status."""
    argv, debug = _debug_flag(sys.argv[1:] if argv is None else argv)
    parser = _parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    args.debug = debug
    return _run(args.func, args)


def derive_model_main(argv=None) -> int:
    """Entry point of the ``derive-model`` console script (same as ``twinrotor derive-model``)."""
    argv, debug = _debug_flag(sys.argv[1:] if argv is None else argv)
    parser = _Parser(prog="derive-model", description=_DERIVE_HELP)
    _derive_args(parser)
    args = parser.parse_args(argv)
    args.debug = debug
    return _run(_cmd_derive_model, args)


def _debug_flag(argv):
    """``(argv without --debug, whether it was given)``: ``--debug`` may stand anywhere."""
    argv = [str(a) for a in argv]
    return [a for a in argv if a != "--debug"], "--debug" in argv


class _Parser(argparse.ArgumentParser):
    """argparse, with a usage error in two lines: the usage (short) and the error."""

    def error(self, message):
        one = " ".join(str(message).split())
        self.exit(2, f"usage: {self.prog} [options] (see {self.prog} --help)\n"
                     f"twinrotor: error: {one}\n")


def _load_user_files(args):
    """Load ``--plugin`` files and ``--controller`` files first, so that their parameters are
    known when ``--set``, ``--axis`` and ``--list-params`` are read."""
    import twinrotor.params  # noqa: F401  (the built-in components first: user files come after)
    from twinrotor.components import load_plugin
    from twinrotor.controllers.user import is_scheme_file

    for path in getattr(args, "plugin", None) or ():
        load_plugin(path)
    value = getattr(args, "controller", None) or ()
    values = value if isinstance(value, list) else _split(value) if isinstance(value, str) else ()
    for v in values:
        if is_scheme_file(v):
            load_plugin(v)


def _check_environment():
    """Refuse a bad ``TWINROTOR_ISA`` before any work (it decides every build's flags)."""
    from twinrotor.codegen.lanes import isa_name

    isa_name()


def _showwarning(message, category, filename, lineno, file=None, line=None):
    print(f"twinrotor: warning: {message}", file=sys.stderr)


def _run(func, args) -> int:
    """Run a command at the CLI boundary: refused input (TwinrotorInputError) and what the
    system or the numbers refuse (OSError: a full disk, a read-only directory; OverflowError,
    LinAlgError, ValueError, MemoryError) are one line on standard error and exit 2; any other
    exception is a bug in twinrotor: one line and exit :data:`EXIT_INTERNAL`. ``--debug`` prints
    the traceback before the line."""
    import warnings

    import numpy as np

    warnings.showwarning = _showwarning  # one line per warning, no source excerpt
    try:
        _check_environment()
        _load_user_files(args)
        return int(func(args) or 0)
    except KeyboardInterrupt:
        print("twinrotor: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into a reader that stopped (e.g. head)
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except TwinrotorInputError as exc:
        return _fail(args, f"twinrotor: error: {exc}", 2)
    except MemoryError as exc:
        return _fail(args, f"twinrotor: error: out of memory{f' ({exc})' if str(exc) else ''}", 2)
    except (OSError, OverflowError, np.linalg.LinAlgError, ValueError) as exc:
        return _fail(args, f"twinrotor: error: {type(exc).__name__}: {exc}", 2)
    except Exception as exc:  # a genuine bug: say so in one line, the traceback with --debug
        return _fail(args, f"twinrotor: internal error: {type(exc).__name__}: {exc} (a bug in "
                           "twinrotor: run again with --debug for the traceback, and report it)",
                     EXIT_INTERNAL)


def _fail(args, message, status) -> int:
    if getattr(args, "debug", False):
        import traceback

        traceback.print_exc()
    one = " ".join(message.split())
    print(one if len(one) <= 1000 else one[:997] + "...", file=sys.stderr)
    return status


_DERIVE_HELP = ("Derive the helicopter model symbolically and write the equations (Markdown) and "
                "the generated C of heli_ode and heli_step into generated/.")
_CONTROLLER_HELP = ("control scheme: a registered name (twinrotor simulate --list-controllers) or "
                    "a Python file defining SCHEME")
_MARGINS_HELP = "stability margins of the discrete loop of any scheme at an operating point"
_MARGINS_DESCRIPTION = (
    "Linearise the helicopter about the trim at pitch THETA0 and the scheme's own controller step "
    "(ca.jacobian of what simulate runs), build the discrete loop at the sampling period, and "
    "report per axis the gain and phase margins with their crossover frequencies, the disk margin "
    "and the peak sensitivity (loop broken at the plant input, the other axis closed unless "
    "--other open), the two-axis disk margin, the closed-loop poles with damping ratios, the "
    "linear reference step beside the nonlinear one and, for schemes with AFC, the interval of "
    "stable estimated-to-true inertia ratios IN/J and its dependence on the sampling period. "
    "Scheduled gains and learnt inertias are held at their operating values (listed). Exit 0: "
    "stable; 1: the nominal closed loop is unstable; 2: refused input.")


def parser() -> argparse.ArgumentParser:
    """The ``twinrotor`` argument parser, every subcommand included.

    Returns
    -------
    argparse.ArgumentParser
        The parser that :func:`main` runs; the documentation's command reference is generated
        from it.

    Examples
    --------
    >>> from twinrotor.cli import parser
    >>> parser().parse_args(["simulate", "--controller", "pid"]).controller
    'pid'
    """
    return _parser()


def _parser():
    import twinrotor

    parser = _Parser(
        prog="twinrotor",
        description="Twin-rotor helicopter: symbolic model, PID and active force control, "
                    "generated C and fast sweeps.")
    parser.add_argument("--version", action="version", version=f"twinrotor {twinrotor.__version__}")
    parser.add_argument("--debug", action="store_true",
                        help="on an error, print the traceback too (may stand anywhere)")
    sub = parser.add_subparsers(title="commands", metavar="COMMAND")
    p = sub.add_parser("derive-model", help="derive the model and write generated/",
                       description=_DERIVE_HELP)
    _derive_args(p)
    p.set_defaults(func=_cmd_derive_model)

    p = sub.add_parser("simulate", help="simulate one closed-loop run and print its metrics",
                       description="Simulate a 20 deg pitch and yaw step under one control scheme "
                                   "and one disturbance; print the step metrics.")
    _config_args(p)
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    p.add_argument("--plot", metavar="FILE.png", help="draw angles, voltages, disturbance (and AFC internals)")
    p.add_argument("--out", metavar="FILE.csv", help="write every logged signal as CSV")
    p.add_argument("--animate", metavar="FILE.gif|FILE.mp4",
                   help="write the run as an animation (as twinrotor animate does with --out's CSV)")
    p.add_argument("--record", metavar="FILE.toml",
                   help="write the run's whole configuration (every value that differs from the "
                        "defaults, the plant's too): simulate --config FILE.toml replays the run")
    p.add_argument("--list-params", action="store_true",
                   help="list the keys of --set with defaults and units, and exit")
    p.add_argument("--list-controllers", action="store_true",
                   help="list the registered schemes, disturbances and metrics, and exit")
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("animate", help="animate a run: the helicopter in 3-D beside its angle "
                       "and voltage traces (GIF, or MP4 with ffmpeg)",
                       description="Read the CSV of twinrotor simulate --out and write an "
                                   "animation: the base, the beam pitching and yawing, the two "
                                   "rotors with thrust arrows scaled by their voltage, beside the "
                                   "pitch, yaw (deg) and voltage traces with a moving time cursor. "
                                   "One frame every SPEED/FPS seconds of the run.")
    p.add_argument("run", metavar="RUN.csv", help="a run's log, as twinrotor simulate --out writes it")
    p.add_argument("--out", required=True, metavar="FILE.gif|FILE.mp4",
                   help="the animation: .gif (Pillow) or .mp4 (needs ffmpeg)")
    p.add_argument("--fps", type=float, default=20.0, help="frames per second (default 20)")
    p.add_argument("--speed", type=float, default=1.0,
                   help="run seconds per second of playback (default 1: real time)")
    p.add_argument("--start", type=float, default=None, metavar="S",
                   help="first time shown (s, default the log's start)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="length of the window shown (s, default to the log's end)")
    p.set_defaults(func=_cmd_animate)

    p = sub.add_parser("sweep", help="run many scenarios through the compiled loop",
                       description="Run a sweep over controllers, disturbances and parameters "
                                   "(declared in TOML or on the command line) with the compiled "
                                   "closed loop; results go to DIR, chunk by chunk, and a rerun "
                                   "resumes.")
    p.add_argument("file", nargs="?", metavar="SWEEP.toml", help="sweep declaration (TOML)")
    p.add_argument("--controller", metavar="LIST",
                   help="controller axis, comma-separated (names or Python files)")
    p.add_argument("--disturbance", metavar="LIST", help="disturbance.kind axis, comma-separated")
    p.add_argument("--axis", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="another axis (repeatable); any key of simulate --list-params")
    p.add_argument("--seeds", metavar="N|A-B", help="disturbance.seed axis: 0..N-1 or A..B")
    p.add_argument("--draws", type=int, default=None, help="Monte-Carlo draws per combination")
    p.add_argument("--spread", action="append", default=[], metavar="FIELD=FRACTION",
                   help="Monte-Carlo spread of a plant field (uniform +/- fraction; repeatable)")
    p.add_argument("--mc-seed", type=int, default=None, help="seed of the Monte-Carlo draws")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter in every scenario (repeatable)")
    p.add_argument("--duration", type=float, metavar="S", help="simulated time per scenario (s)")
    p.add_argument("--dt", type=float, metavar="S", help="sampling period (s)")
    p.add_argument("--chunk-size", type=int, default=None, help="scenarios per chunk (default 200)")
    p.add_argument("--out", metavar="DIR", help="result directory (default sweeps/<digest>)")
    _force_arg(p)
    p.add_argument("--format", default="parquet", type=_choice(("parquet", "csv"), "format"),
                   help="table format on disk: parquet (default) or csv")
    p.add_argument("--workers", type=int, default=None, help="threads (default: all cores)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on this Dask scheduler (needs the cluster extra: pip install "
                        "'twinrotor[cluster]')")
    p.add_argument("--scheduler-timeout", type=float, default=60.0, metavar="S",
                   help="give up when the Dask cluster has had no worker for this long (s, default 60)")
    p.add_argument("--backend", default="c", type=_choice(("c", "vm"), "backend"),
                   help="compiled C (default) or the CasADi VM")
    p.add_argument("--plot", metavar="FILE.png", help="draw a metric against an axis per controller")
    p.add_argument("--plot-metric", default="pitch_settling_time", help="result column to plot")
    p.add_argument("--plot-axis", default=None, help="axis for the plot's x (default: the last numeric axis)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _config_arg(p)
    _plugin_arg(p)
    p.set_defaults(func=_cmd_sweep)

    p = sub.add_parser("reproduce", help="reproduce the paper's Tables 5-8 and Figures 10-15",
                       description="Calibrate the disturbance gain, run all five schemes under the "
                                   "three disturbances with the compiled loop, and write a "
                                   "Markdown report with figures beside the published numbers.")
    p.add_argument("--out", default="reports/paper", metavar="DIR",
                   help="report directory (default reports/paper)")
    _force_arg(p)
    p.add_argument("--quick", action="store_true", help="coarser grids and fewer seeds (seconds)")
    p.add_argument("--workers", type=int, default=None, help="threads (default: all cores)")
    p.set_defaults(func=_cmd_reproduce)

    p = sub.add_parser("rig-study", help="the AFC's feasibility map on the rig (--rig quanser): "
                       "estimator bandwidth x IN/J against PID",
                       description="Sweeps the rate/acceleration estimator and the AFC's IN/J for "
                                   "the AFC schemes and PID on the rig, under each disturbance; "
                                   "writes DIR/report.md and its figures.")
    p.add_argument("--out", default="reports/rig", metavar="DIR",
                   help="report directory (default reports/rig)")
    _force_arg(p)
    p.add_argument("--quick", action="store_true", help="a coarse grid (about a minute)")
    p.add_argument("--workers", type=int, default=None, help="threads (default: all cores)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter of the rig configuration (repeatable)")
    p.add_argument("--config", metavar="NAME|FILE.toml",
                   help="start from a named configuration or a TOML file (then --rig quanser)")
    _plugin_arg(p)
    p.set_defaults(func=_cmd_rig_study)

    p = sub.add_parser("compare", help="every registered scheme under the same tests, nominal "
                       "and Monte-Carlo plants, ranked; the AFC against a disturbance observer",
                       description="Settling, overshoot, IAE/ITAE, error RMS, effort, chatter, "
                                   "jerk, saturation and the share of stable, settled runs, mean "
                                   "+/- sd; writes DIR/compare.md and its figures.")
    p.add_argument("--out", default="reports/compare", metavar="DIR",
                   help="report directory (default reports/compare)")
    _force_arg(p)
    p.add_argument("--draws", type=int, default=20, help="Monte-Carlo plants (default 20; 0: none)")
    p.add_argument("--spread", action="append", default=None, metavar="FIELD=FRAC",
                   help="plant field and fraction of the Monte-Carlo spread (repeatable; default "
                        "+/-0.2 on J_p, J_y, m_h, l_cm, K_pp, K_yy, D_p, D_y)")
    p.add_argument("--controller", default=None, metavar="LIST",
                   help="comma-separated schemes (default: every registered one)")
    p.add_argument("--workers", type=int, default=None, help="threads (default: all cores)")
    p.add_argument("--no-dob-study", action="store_true", help="skip the AFC/DOB study")
    p.add_argument("--tune", type=int, default=None, metavar="N",
                   help="tune every scheme first with the same optimiser, N evaluations and the "
                        "training set, and rank the tuned results on the held-out set")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter (repeatable)")
    _config_arg(p)
    _plugin_arg(p)
    p.set_defaults(func=_cmd_compare)

    p = sub.add_parser("tune", help="optimise a scheme's tunable gains through the compiled loop",
                       description="Differential evolution (SciPy) over the parameters the scheme "
                                   "marks tunable; objective a weighted sum of metrics over the "
                                   "disturbances and Monte-Carlo plants; constraints: stable, "
                                   "settled, saturation below a bound. Resumable; writes "
                                   "DIR/tuned.toml (simulate --config DIR/tuned.toml), tune.json "
                                   "and before_after.png.")
    p.add_argument("--controller", required=True, metavar="NAME|FILE.py", help=_CONTROLLER_HELP)
    p.add_argument("--objective", default=None, metavar="EXPR",
                   help="weighted sum of metric names, e.g. 'itae + 0.001*jerk_rms + "
                        "0.01*effort_rms' (the default); each summed over the axes")
    p.add_argument("--disturbance", default="sine,pulse,random", metavar="LIST",
                   help="comma-separated disturbances (default sine,pulse,random)")
    p.add_argument("--draws", type=int, default=3,
                   help="Monte-Carlo plants per disturbance, besides the nominal (default 3: the "
                        "objective is their mean, or with --worst-case their worst)")
    p.add_argument("--worst-case", action="store_true",
                   help="each term of the objective at its worst scenario, not the mean")
    p.add_argument("--max-overshoot", type=float, default=None, metavar="PERCENT",
                   help="largest overshoot allowed in any run (%%, default 25; 'inf': none)")
    p.add_argument("--max-chatter", type=float, default=None, metavar="V",
                   help="largest RMS voltage chatter allowed in any run (V, default the "
                        "warnings' threshold, 1 V)")
    p.add_argument("--spread", action="append", default=None, metavar="FIELD=FRAC",
                   help="Monte-Carlo spread (repeatable; default +/-0.2 on the compare fields)")
    p.add_argument("--budget", type=float, default=120.0, metavar="S",
                   help="seconds of search (default 120)")
    p.add_argument("--max-evaluations", type=int, default=None, metavar="N",
                   help="stop after N candidate points (the start included), or at --budget "
                        "seconds, whichever comes first")
    p.add_argument("--max-saturation", type=float, default=0.05,
                   help="largest saturation fraction allowed in any run (default 0.05)")
    p.add_argument("--out", default=None, metavar="DIR", help="result directory (default "
                                                              "tune/<controller>)")
    _force_arg(p)
    p.add_argument("--workers", type=int, default=None, help="threads (default: all cores)")
    p.add_argument("--seed", type=int, default=0, help="seed of the search")
    p.add_argument("--allow-infeasible", action="store_true",
                   help="write tuned.toml even when no candidate meets the constraints (marked)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter of the starting configuration (repeatable)")
    _config_arg(p)
    _plugin_arg(p)
    p.set_defaults(func=_cmd_tune)

    p = sub.add_parser("export-controller", help="write the controller alone as C99 (source, "
                       "header, README) for a real-time loop on the rig",
                       description="The loop's estimator and the scheme's step, every parameter "
                                   "baked in, a fixed-size state struct, no allocation: "
                                   "twinrotor_ctrl_init(s, r0, y0) and twinrotor_ctrl_step(s, r, y, u).")
    p.add_argument("--controller", required=True, metavar="NAME|FILE.py", help=_CONTROLLER_HELP)
    p.add_argument("--out", required=True, metavar="DIR", help="directory for the three files")
    _force_arg(p)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter (repeatable); see `twinrotor simulate --list-params`")
    p.add_argument("--plant", metavar="FILE", help="plant TOML file (default: Table 3 preset)")
    p.add_argument("--json", action="store_true", help="print what was written as JSON")
    _config_arg(p)
    _plugin_arg(p)
    p.set_defaults(func=_cmd_export)

    p = sub.add_parser("identify", help="estimate the model's parameters from rig logs "
                       "(grey-box output error, multiple shooting, IPOPT)",
                       description="Fit the free parameters of the derived model to logged "
                                   "voltages and angles; refuse free parameters the logs cannot "
                                   "tell apart; write DIR/identified.toml (a --config file), "
                                   "DIR/report.md (estimates +/- s.e., correlation, fit %) and "
                                   "figures. Exit 1 if the fit did not converge.")
    p.add_argument("logs", nargs="+", metavar="LOG", help="log file(s): CSV or Parquet "
                   "t,u_theta,u_psi,theta,psi (s, V, V, rad, rad), or a .mat (see replay)")
    p.add_argument("--free", default="", metavar="KEYS", help="plant fields to free besides the "
                   "default J_p,J_y,K_pp,K_yy,D_p,D_y (comma list)")
    p.add_argument("--fix", default="", metavar="KEYS", help="fields to hold at the starting plant "
                   "(comma list; m_h and l_cm are fixed unless --free names them)")
    p.add_argument("--rotor-lag", action="store_true", help="model a first-order thrust lag per "
                   "rotor and estimate tau_pitch, tau_yaw (s)")
    p.add_argument("--deadzone", action="store_true", help="estimate the voltage dead zone of "
                   "each rotor, deadzone_pitch, deadzone_yaw (V; with --rotor-lag, on whose "
                   "voltage it acts)")
    p.add_argument("--coulomb", action="store_true", help="model Coulomb friction -F_c tanh(w / "
                   "0.01 rad/s) per axis and estimate coulomb_pitch, coulomb_yaw (N m)")
    p.add_argument("--validate", metavar="LOG", help="a held-out log: its fit with the identified "
                   "model, simulated open loop")
    p.add_argument("--plant", metavar="FILE", help="starting plant TOML file (default: Table 3 preset)")
    p.add_argument("--interval", type=float, default=0.05, metavar="S",
                   help="shooting interval (s, default 0.05)")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter of the rig the logs came from (repeatable)")
    _force_arg(p)
    _config_arg(p)  # the rig the logs came from: hardware start values, base of identified.toml
    p.set_defaults(func=_cmd_identify)

    p = sub.add_parser("bench", help="benchmark the closed loop (steps per second, ratios)",
                       description="Closed-loop steps per second of pure Python loops, the "
                                   "CasADi VM, the compiled C on one thread (CasADi's, in SIMD "
                                   "lanes, typed by hand) and on all cores, measured in one run.")
    p.add_argument("--controller", action="append", default=None, metavar="NAME|FILE.py",
                   help="scheme to measure (repeatable; default every registered scheme)")
    p.add_argument("--scenarios", type=int, default=1000, help="scenarios for the all-core runs")
    p.add_argument("--duration", type=float, default=30.0, help="simulated seconds per scenario")
    p.add_argument("--workers", type=int, default=None, help="threads (default: all cores)")
    p.add_argument("--quick", action="store_true", help="a few scenarios of 1 s (seconds to run)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    _plugin_arg(p)
    p.set_defaults(func=_cmd_bench)

    p = sub.add_parser("margins", help=_MARGINS_HELP, description=_MARGINS_DESCRIPTION)
    p.add_argument("--controller", default="pid", metavar="NAME|FILE.py",
                   help=_CONTROLLER_HELP + " (default pid)")
    p.add_argument("--theta0", default="0", metavar="DEG|ref-min|ref-mean|ref-max",
                   help="operating point: the trim at this pitch reference (a bare number in deg, "
                        "default 0, or with a unit: 20deg, 0.35rad; within +/- plant.theta_max), "
                        "or the least, mean or largest value of the configured pitch reference")
    p.add_argument("--dt", type=float, metavar="S", help="sampling period (s, default 0.001)")
    p.add_argument("--plant", metavar="FILE", help="plant TOML file (default: Table 3 preset)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter (repeatable); see `twinrotor simulate --list-params`")
    p.add_argument("--other", default="closed", type=_choice(("closed", "open"), "other"),
                   help="the other axis' loop while one axis is broken: closed (default) or open")
    p.add_argument("--step", metavar="DEG",
                   help="reference step of both axes for the linear/nonlinear comparison "
                        "(a bare number in deg, or 20deg, 0.35rad; default the config's 20 deg)")
    p.add_argument("--duration", type=float, metavar="S",
                   help="duration of the step comparison (s, default sim.duration)")
    p.add_argument("--quick", action="store_true",
                   help="skip the nonlinear step and the sampling-period table")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", metavar="DIR",
                   help="write Bode, Nyquist, step and (AFC) stability-region PNGs into DIR")
    _config_arg(p)
    _plugin_arg(p)
    p.set_defaults(func=_cmd_margins)

    p = sub.add_parser("excite", help="run an informative closed-loop experiment and write its "
                       "log; say which parameters it pins down",
                       description="Pitch chirp and yaw square wave under a controller (PID by "
                                   "default) on the rig (--rig quanser), within the pitch range; "
                                   "writes the log (t, u_theta, u_psi, theta, psi as measured, "
                                   "r_theta, r_psi) and prints the relative standard errors the "
                                   "Fisher information of the log predicts per parameter.")
    p.add_argument("--out", required=True, metavar="LOG.csv", help="the log to write (CSV)")
    p.add_argument("--duration", type=float, default=60.0, metavar="S",
                   help="experiment length (s, default 60)")
    p.add_argument("--controller", default="pid", metavar="NAME|FILE.py",
                   help=_CONTROLLER_HELP + " (default pid)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the yaw square wave's phase and of the measurement noise")
    p.add_argument("--plant", metavar="FILE", help="plant TOML file (default: Table 3 preset)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter (repeatable); see `twinrotor simulate --list-params`")
    p.add_argument("--json", action="store_true", help="print the prediction as JSON")
    _config_arg(p)
    _plugin_arg(p)
    p.set_defaults(func=_cmd_excite)

    p = sub.add_parser("replay", help="run the model on a log's voltages (or references) and "
                       "report the fit per output",
                       description="Open loop (default): the model driven by the log's voltages "
                                   "from the log's initial state; --closed-loop: the log's "
                                   "references through --controller and the model. Fit per "
                                   "output: 100 (1 - ||y - y_hat|| / ||y - mean(y)||) %. Logs: "
                                   "CSV or Parquet with t,u_theta,u_psi,theta,psi (s, V, rad; "
                                   "theta_meas/psi_meas preferred when present), or a QUARC .mat "
                                   "matrix (--rows).")
    p.add_argument("logs", nargs="+", metavar="LOG", help="log files (.csv, .parquet, .mat)")
    p.add_argument("--columns", metavar="NAME=COL,...",
                   help="map the log's column names, e.g. t=time,theta=pitch")
    p.add_argument("--rows", metavar="NAME,...",
                   help="row order of a .mat matrix (default t,u_theta,u_psi,theta,psi)")
    p.add_argument("--closed-loop", action="store_true",
                   help="replay the log's references (r_theta, r_psi) in closed loop")
    p.add_argument("--controller", default=None, metavar="NAME|FILE.py",
                   help=_CONTROLLER_HELP + " (with --closed-loop; default pid)")
    p.add_argument("--plant", metavar="FILE", help="plant TOML file (default: Table 3 preset)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter (repeatable); see `twinrotor simulate --list-params`")
    p.add_argument("--plot", metavar="DIR", help="write measured against simulated angles, one "
                                                 "PNG per log, into DIR")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    _config_arg(p)
    _plugin_arg(p)
    p.set_defaults(func=_cmd_replay)
    return parser


def _plugin_arg(p):
    p.add_argument("--plugin", action="append", default=[], metavar="FILE.py",
                   help="a Python file registering schemes, disturbances or metrics (repeatable)")


def _force_arg(p):
    p.add_argument("--force", action="store_true",
                   help="write into --out although it holds files twinrotor did not write "
                        "(symbolic links are refused all the same)")


def _out_dir(out, command, files, force):
    """The output directory ``out`` of ``command``, checked before any work
    (:class:`twinrotor.outdir.OutputDir`: no foreign file unless --force, no symbolic link)."""
    from twinrotor.outdir import OutputDir

    owner = OutputDir(out, command, files, force=force)
    owner.check()
    return owner


def _config_args(p):
    p.add_argument("--controller", default="pid-afc", metavar="NAME|FILE.py",
                   help=_CONTROLLER_HELP + " (default pid-afc)")
    p.add_argument("--disturbance", default=None, metavar="KIND",
                   help="disturbance.kind: none (default), sine, pulse, random, array (needs "
                        "--disturbance-file) or a registered one")
    p.add_argument("--disturbance-file", metavar="FILE",
                   help="user disturbance signal: a .npy or .csv of N or N x 2 values, one per sample")
    p.add_argument("--reference", metavar="KIND",
                   help="reference generator of both axes (ref.kind_pitch, ref.kind_yaw): step "
                        "(default), steps, square, sine, chirp, trapezoid, min-jerk, file or a "
                        "registered one")
    p.add_argument("--reference-file", metavar="FILE.csv",
                   help="references of both axes: a CSV t,r_theta,r_psi (s, rad), interpolated "
                        "at the samples (sets ref.kind_* = file)")
    p.add_argument("--seed", type=int, help="seed of the random disturbance")
    p.add_argument("--duration", type=float, metavar="S", help="simulated time (s, default 30)")
    p.add_argument("--dt", type=float, metavar="S", help="sampling period and RK4 step (s, default 0.001)")
    p.add_argument("--plant", metavar="FILE", help="plant TOML file (default: Table 3 preset)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter (repeatable); see --list-params")
    p.add_argument("--seeds", type=int, metavar="N",
                   help="average the random disturbance over seeds 0..N-1 (mean and sd of every "
                        "metric; compiled loop)")
    _config_arg(p)
    _plugin_arg(p)


def _config_arg(p):
    p.add_argument("--config", metavar="NAME|FILE.toml",
                   help="start from a named configuration (default, paper, paper-il-phi0, "
                        "paper-per-sample-jerk) or a TOML file (Config.save writes one)")
    from twinrotor.rig import RIGS

    p.add_argument("--rig", choices=tuple(RIGS), default=None,
                   help="on a real rig: encoders, rotor lag, pitch stops, start on the stop, the "
                        "recommended rate estimator, T' from the controller's thrust model "
                        "(applied after --config, before --set)")


def _choice(valid, what):
    def parse(text):
        if text not in valid:
            raise argparse.ArgumentTypeError(
                f"unknown {what} {text!r}; valid: {', '.join(valid)}")
        return text
    return parse


def _base_config(args):
    import dataclasses

    from twinrotor.model import load_plant
    from twinrotor.params import Config

    config = Config.resolve(args.config) if getattr(args, "config", None) else Config()
    if getattr(args, "plant", None):
        config = dataclasses.replace(config, plant=load_plant(args.plant))
    if getattr(args, "rig", None):
        config = config.with_rig(args.rig)
    return config


def _config_from_args(args):
    from twinrotor.params import parse_assignments

    config = _base_config(args)
    over = {}
    if getattr(args, "disturbance", None) is not None:
        over["disturbance.kind"] = args.disturbance
    if getattr(args, "seed", None) is not None:
        over["disturbance.seed"] = args.seed
    if getattr(args, "reference", None) is not None:
        over["ref.kind_pitch"] = over["ref.kind_yaw"] = args.reference
    if getattr(args, "reference_file", None):
        if getattr(args, "reference", None) not in (None, "file"):
            raise TwinrotorInputError(f"--reference {args.reference} and --reference-file exclude "
                                      "each other (the file is the reference)")
        over["ref.kind_pitch"] = over["ref.kind_yaw"] = "file"
    if args.duration is not None:
        over["sim.duration"] = args.duration
    if args.dt is not None:
        over["sim.dt"] = args.dt
    over.update(parse_assignments(args.set))
    return config.with_overrides(over)


def _load_disturbance_file(path, n=None):
    """The user's signal: a .npy, or a CSV of one or two columns (pitch, yaw), with or without a
    header; a CSV written by ``simulate --out`` gives its injected signal (``s_theta``,
    ``s_psi``). With ``n`` (duration / dt), a file that cannot hold n samples is refused from its
    header or size, before it is read."""
    import numpy as np

    if path is None:
        return None
    from twinrotor.limits import check_csv_file, check_npy_file

    try:
        if str(path).endswith(".npy"):
            shape, _ = check_npy_file(path)  # from its header: nothing allocated for a file that lies
            if n is not None and shape not in ((n,), (n, 2)):
                raise TwinrotorInputError(f"disturbance file {path}: its header claims shape "
                                          f"{tuple(shape)}; expected ({n},) or ({n}, 2) "
                                          f"(duration / dt = {n} samples)")
            return np.load(path, allow_pickle=False)
        size = check_csv_file(path)  # from its size, before it is parsed
        with open(path, encoding="utf-8") as fh:
            head, first = 0, fh.readline(1 << 20)
            while first.startswith("#") and head < _CSV_COMMENTS:  # simulate --out's provenance
                head, first = head + len(first), fh.readline(1 << 20)
        cells = [c.strip() for c in first.split(",")]
        if n is not None and size > head + len(first) + n * max(2, len(cells)) * _CSV_CELL:
            raise TwinrotorInputError(f"disturbance file {path}: {size:,} bytes is more than "
                                      f"{n:,} rows of {max(2, len(cells))} cells hold "
                                      f"({_CSV_CELL} characters each at most); expected "
                                      f"duration / dt = {n} rows")
        if all(_is_number(c) for c in cells):
            return np.loadtxt(path, delimiter=",", ndmin=1, comments="#")
        import pandas as pd

        df = pd.read_csv(path, comment="#")
        names = {c.split(" [")[0].strip(): c for c in df.columns}
        if "s_theta" in names and "s_psi" in names:
            return df[[names["s_theta"], names["s_psi"]]].to_numpy(float)
        if df.shape[1] in (1, 2):
            return df.to_numpy(float)
        raise ValueError(f"a CSV with a header needs the columns s_theta and s_psi (as "
                         f"simulate --out writes) or one or two columns; it has {df.shape[1]}")
    except TwinrotorInputError:
        raise
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        raise TwinrotorInputError(f"cannot read disturbance file {path}: {exc}") from None


def _load_reference_file(path, config):
    """The ``file`` reference: a CSV with the header ``t,r_theta,r_psi`` (s, rad; other columns
    ignored), size-checked before it is parsed like a disturbance file, then interpolated at the
    run's samples (:func:`twinrotor.references.file_samples`)."""
    if path is None:
        return None
    from twinrotor.limits import check_csv_file
    from twinrotor.references import file_samples

    try:
        check_csv_file(path, "reference file")
        import pandas as pd

        df = pd.read_csv(path, comment="#")
        names = {c.split(" [")[0].strip(): c for c in df.columns}
        missing = [c for c in ("t", "r_theta", "r_psi") if c not in names]
        if missing:
            raise ValueError(f"needs the columns t, r_theta, r_psi (s, rad); missing "
                             f"{', '.join(missing)} (it has {', '.join(map(str, df.columns))})")
        t = pd.to_numeric(df[names["t"]], errors="coerce").to_numpy(float)
        v = df[[names["r_theta"], names["r_psi"]]].apply(pd.to_numeric, errors="coerce").to_numpy(float)
    except TwinrotorInputError:
        raise
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        raise TwinrotorInputError(f"cannot read reference file {path}: {exc}") from None
    return file_samples(t, v, config.n_steps, config.value("sim.dt"), where=f"reference file {path}")


#: Characters of one CSV cell at most (a double's repr, a sign, spaces and the separator).
_CSV_CELL = 40
#: Characters of the comment lines (``#``) at the head of a CSV at most (simulate --out's provenance).
_CSV_COMMENTS = 1 << 20


def _is_number(text):
    try:
        float(text)
    except ValueError:
        return False
    return True


def _derive_args(p):
    p.add_argument("--out", default="generated", metavar="DIR",
                   help="directory of the generated files (default: ./generated)")
    p.add_argument("--check", action="store_true",
                   help="write nothing; exit 1 if DIR differs from what the code derives")
    p.add_argument("--plant", metavar="FILE",
                   help="plant TOML file: also print its effective inertias and hover voltages")


def _cmd_derive_model(args) -> int:
    from twinrotor.codegen.sources import check_generated, write_generated
    from twinrotor.model import Plant, hover_voltages, load_plant

    plant = load_plant(args.plant) if args.plant else Plant()
    out = Path(args.out)
    if args.check:
        if not out.is_dir():
            print(f"{out}/ does not exist: nothing to check (run `twinrotor derive-model --out "
                  f"{out}` to write it)", file=sys.stderr)
            return 1
        stale = check_generated(out)
        if stale:
            missing = [n for n in stale if not (out / n).exists()]
            differ = [n for n in stale if n not in missing]
            parts = ([f"{', '.join(differ)} differ from the derivation"] if differ else []) + \
                ([f"{', '.join(missing)} missing"] if missing else [])
            print(f"{out}/ is stale: {'; '.join(parts)}; run `twinrotor derive-model`",
                  file=sys.stderr)
            return 1
        print(f"{out}/ matches the derivation")
        return 0
    if out.exists() and not out.is_dir():
        raise TwinrotorInputError(f"--out {out} is a file: give a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise TwinrotorInputError(f"--out {out}: cannot create the directory ({exc.strerror})") from None
    import os

    if not os.access(out, os.W_OK):
        raise TwinrotorInputError(f"--out {out}: the directory is not writable")
    names = write_generated(out)
    print(f"wrote {', '.join(str(Path(args.out) / n) for n in names)}")
    if args.plant:
        J = plant.inertia(0.0)
        u = hover_voltages(plant, 0.0)
        print(f"plant {args.plant}: effective inertia at theta = 0 deg: pitch {J[0]:.6g} kg m^2, "
              f"yaw {J[1]:.6g} kg m^2; hover voltages u_theta = {u[0]:.4f} V, "
              f"u_psi = {u[1]:.4f} V")
    return 0


def _cmd_simulate(args) -> int:
    from twinrotor.params import param_table

    if args.list_params:
        config = _config_from_args(args)
        changed = config.changed()
        for key, value, unit, doc in param_table(config):
            print(f"{key:32s} {'*' if key in changed else ' '} {value!s:>22s}  [{unit}]  {doc}")
        print(f"* = changed from the defaults by the configuration {config.name} (--config, --rig, "
              f"--plant, --set): {len(changed)} value(s)")
        return 0
    if args.list_controllers:
        from twinrotor.components import DISTURBANCES, METRICS, REFERENCES, SCHEMES

        for title, reg in (("controllers", SCHEMES), ("disturbances", DISTURBANCES),
                           ("references", REFERENCES), ("metrics", METRICS)):
            print(f"{title}:")
            for c in reg:
                print(f"  {c.name:20s} {c.description}")
        return 0
    from twinrotor.controllers.user import resolve_scheme
    from twinrotor.diagnostics import simulate

    scheme = resolve_scheme(args.controller)
    config = _config_from_args(args)
    out = _writable(args.out, ".csv") if args.out else None
    plot = _writable(args.plot, ".png") if args.plot else None
    record = _writable(args.record, ".toml") if getattr(args, "record", None) else None
    animate = None
    if getattr(args, "animate", None):
        from twinrotor.viz.animate import check_output

        animate = check_output(args.animate, "--animate")
    if args.disturbance_file:
        if args.disturbance not in (None, "array"):
            raise TwinrotorInputError(f"--disturbance {args.disturbance} and --disturbance-file "
                                      "exclude each other (the file is the disturbance)")
        config = config.with_overrides({"disturbance.kind": "array"})
    w = _load_disturbance_file(args.disturbance_file, config.n_steps)
    ref = _load_reference_file(args.reference_file, config)
    if args.seeds is not None:
        if plot or out or animate or w is not None or ref is not None:
            raise TwinrotorInputError("--seeds averages metrics over runs: it takes no --plot, --out, "
                                      "--animate or --disturbance-file")
        result = _seeds_json(scheme, config, args.seeds)
        if args.json:
            print(json.dumps(result, indent=2, allow_nan=False))
        else:
            _print_metrics(result)
        return 0
    if config.n_steps > 1_000_000:  # a progress bar for long runs only (tqdm: 0.1 s to import)
        from tqdm import tqdm

        with tqdm(total=config.n_steps, unit="sample", desc="simulate", unit_scale=True,
                  disable=None) as bar:
            tr = simulate(scheme, config, disturbance=w, log=bool(plot or out or animate),
                          progress=bar.update, reference=ref)
    else:
        tr = simulate(scheme, config, disturbance=w, log=bool(plot or out or animate),
                      reference=ref)
    result = _result_json(tr)
    if record:
        from twinrotor.outdir import atomic_path

        with atomic_path(Path(record)) as tmp:
            tr.config.save(tmp)
        result["provenance"]["recorded"] = str(record)
    if out:
        tr.to_csv(out)
    if plot:
        tr.plot(plot)
    if animate:
        if tr.diverged:
            print(f"twinrotor: warning: --animate {animate}: the run diverged; no animation "
                  "written", file=sys.stderr)
        else:
            from twinrotor.plots import run_title
            from twinrotor.viz.animate import animate_run, log_of_result

            plant = tr.config.true_plant()
            animate_run(log_of_result(tr), animate, u_max=(plant.u_p_max, plant.u_y_max),
                        title=run_title(tr.controller, tr.config))
    if args.json:
        print(json.dumps(result, indent=2, allow_nan=False))
    else:
        _print_metrics(result)
    return 1 if tr.diverged else 0


def _cmd_animate(args) -> int:
    from twinrotor.viz.animate import animate_run, check_output, frame_times, read_run

    out = check_output(args.out)
    log = read_run(args.run)
    frames = frame_times(log.t, args.fps, args.speed, args.start, args.duration)
    u_max, title = _recorded_run(log)
    animate_run(log, out, args.fps, args.speed, args.start, args.duration, u_max=u_max,
                title=title)
    print(f"wrote {out}: {len(frames)} frames at {args.fps:g} frames/s, run time "
          f"{frames[0]:g}-{frames[-1]:g} s at speed {args.speed:g}")
    return 0


def _recorded_run(log):
    """The voltage limits and the figure title of a logged run, from the configuration its
    header records (``# changed:``); ``(None, None)`` where that does not rebuild (a key of a
    plug-in not loaded): the view then scales to the log."""
    import dataclasses

    from twinrotor.params import Config
    from twinrotor.plots import run_title

    prov = log.provenance()
    try:
        config = Config().with_overrides(prov["changed"])
    except (TwinrotorInputError, TypeError, ValueError):
        return None, None
    config = dataclasses.replace(config, name=prov.get("config", config.name))
    plant = config.true_plant()
    return (plant.u_p_max, plant.u_y_max), run_title(prov.get("controller", log.name), config)


def _result_json(tr):
    """The run as a JSON-ready dict: the flat metrics (SI units, NaN as null), units and run data."""
    from twinrotor.metrics import column_units
    from twinrotor.result import json_safe

    c = tr.config
    return json_safe({
        "controller": tr.controller,
        "provenance": c.provenance(),
        "metrics": dict(tr.metrics),
        "units": column_units(),
        "warnings": list(tr.warnings),
        "run": {"controller": tr.controller, "disturbance": c.value("disturbance.kind"),
                "seed": c.value("disturbance.seed"), "duration_s": c.value("sim.duration"),
                "dt_s": c.value("sim.dt"),
                "reference_kind": [c.value("ref.kind_pitch"), c.value("ref.kind_yaw")],
                "reference_rad": [c.value("sim.ref_pitch"), c.value("sim.ref_yaw")],
                **_jerk_settings(c),
                "diverged": tr.diverged, "t_diverged_s": tr.metrics["t_diverged"]},
    })


def _jerk_settings(config):
    """How the jerk metric of a run is defined (shown with every jerk figure)."""
    return {"jerk_bandwidth_hz": config.value("metrics.jerk_bandwidth"),
            "jerk_t0_s": config.value("metrics.jerk_t0")}


def _seeds_json(scheme, config, n):
    """The mean and sd of every metric over seeds 0..n-1 of the random disturbance (compiled)."""
    from twinrotor.components import DISTURBANCES
    from twinrotor.diagnostics import simulate_seeds
    from twinrotor.result import json_safe
    from twinrotor.metrics import column_units

    kind = config.value("disturbance.kind")
    if not any(p.key == "disturbance.seed" for p in DISTURBANCES[kind].params):
        raise TwinrotorInputError(f"--seeds: the disturbance {kind!r} does not depend on the seed "
                                  "(use --disturbance random)")
    if n < 1:
        raise TwinrotorInputError(f"--seeds {n}: must be at least 1")
    st = simulate_seeds(scheme, config, n)  # chunk by chunk: the memory of one chunk
    return json_safe({
        "controller": scheme.name, "provenance": config.provenance(), "metrics": st.mean,
        "metrics_sd": st.sd, "units": column_units(),
        "warnings": [f"{v} of {n} seeds show {k}" for k, v in st.findings.items()],
        "run": {"controller": scheme.name, "disturbance": kind, "seeds": n,
                "duration_s": config.value("sim.duration"), "dt_s": config.value("sim.dt"),
                "reference_rad": [config.value("sim.ref_pitch"), config.value("sim.ref_yaw")],
                **_jerk_settings(config),
                "diverged": st.diverged,
                "t_diverged_s": None, "note": "mean over the seeds (booleans: the share of seeds); "
                "metrics_sd: their standard deviation"}})


def _print_metrics(result):
    from twinrotor.metrics import AXES

    run, m, units = result["run"], result["metrics"], result["units"]
    print(f"{run['controller']} under {run['disturbance']} disturbance, "
          f"{run['duration_s']:g} s at dt = {run['dt_s']:g} s"
          + (f", mean and sd over seeds 0-{run['seeds'] - 1}" if "seeds" in run else ""))
    if run["diverged"]:
        t = run["t_diverged_s"]
        print("DIVERGED" + (f" at t = {t:.3f} s" if t is not None else "") + ": no metrics")
    else:
        keys = [k[len("pitch_"):] for k in m if k.startswith("pitch_") and k != "pitch_settled"]
        sd = result.get("metrics_sd")  # --seeds: the sd over the seeds beside each mean
        if sd is None:
            print(f"{'metric':30s} {'pitch':>12s} {'yaw':>12s}")
        else:
            print(f"{'metric':30s} {'pitch mean':>12s} {'pitch sd':>10s} {'yaw mean':>12s} "
                  f"{'yaw sd':>10s}")
        for k in keys:
            label = f"{k} [{units[f'pitch_{k}']}]"
            cells = []
            for ax in AXES:
                v = m[f"{ax}_{k}"]
                cells.append("           -" if v is None else f"{v:12.5g}")
                if sd is not None:
                    e = sd.get(f"{ax}_{k}")
                    cells.append("         -" if e is None else f"{e:10.3g}")
            print(f"{label:30s} " + " ".join(cells))
        bw = run["jerk_bandwidth_hz"]
        print("jerk_rms: " + (f"band-limited at {bw:g} Hz" if bw > 0 else "per sample")
              + f", RMS from t = {run['jerk_t0_s']:g} s (metrics.jerk_bandwidth, metrics.jerk_t0)")
        for ax in AXES:
            if not m[f"{ax}_settled"]:
                print(f"note: {ax} is outside the settling band at the end of the run")
            elif m[f"{ax}_settled"] is not True and m[f"{ax}_settled"] < 1:
                print(f"note: {ax} settled in {100 * m[f'{ax}_settled']:.0f} % of the seeds")
    for w in result["warnings"]:
        print(f"warning: {w}")


def _cmd_sweep(args) -> int:
    import time

    from twinrotor.model import PARAM_NAMES
    from twinrotor.params import parse_assignments
    from twinrotor.sweep import Sweep, check_output, load_sweep_toml, plot_sweep, run_sweep

    sw = load_sweep_toml(args.file) if args.file else None
    axes = dict(sw.axes) if sw else {}
    from twinrotor.params import Config

    cfg = Config.resolve(args.config) if args.config else Config()
    if args.rig:
        cfg = cfg.with_rig(args.rig)
    base = cfg.overrides()
    base.update(dict(sw.base) if sw else {})
    draws, spread, mc_seed = ((sw.draws, dict(sw.spread), sw.mc_seed) if sw else (0, {}, 0))
    chunk = sw.chunk_size if sw else 200
    if args.controller:
        axes["controller"] = tuple(_split(args.controller))
    if args.disturbance:
        axes["disturbance.kind"] = tuple(_split(args.disturbance))
    if args.seeds:
        axes["disturbance.seed"] = _seed_range(args.seeds)  # a range: cheap however long
    given = set()
    for item in args.axis:
        key, sep, vals = item.partition("=")
        if not sep or not vals:
            raise TwinrotorInputError(f"--axis {item!r}: expected KEY=V1,V2,...")
        key = key.strip()
        if key in given or key in ("controller", "disturbance.kind", "disturbance.seed") and (
                {"controller": args.controller, "disturbance.kind": args.disturbance,
                 "disturbance.seed": args.seeds}[key]):
            raise TwinrotorInputError(f"--axis {key} is given twice; give each axis once")
        given.add(key)
        axes[key] = tuple(parse_assignments([f"{key}={v}"])[key] for v in _split(vals))
    if "controller" not in axes:
        axes = {"controller": ("pid-afc",), **axes}
    else:
        axes = {"controller": axes.pop("controller"), **axes}
    if args.duration is not None:
        base["sim.duration"] = args.duration
    if args.dt is not None:
        base["sim.dt"] = args.dt
    base.update(parse_assignments(args.set))
    if args.draws is not None:
        draws = args.draws
    _spread_needs_draws(args.spread, draws)
    for item in args.spread:
        f, sep, v = item.partition("=")
        if not sep:
            raise TwinrotorInputError(f"--spread {item!r}: expected FIELD=FRACTION "
                                      f"(fields: {', '.join(PARAM_NAMES)})")
        try:
            spread[f.strip()] = float(v)
        except ValueError:
            raise TwinrotorInputError(f"--spread {item!r}: {v!r} is not a number") from None
    if args.mc_seed is not None:
        mc_seed = args.mc_seed
    if args.chunk_size is not None:
        chunk = args.chunk_size
    sweep = Sweep(axes=tuple(axes.items()), base=tuple(base.items()), draws=draws,
                  spread=tuple(spread.items()), mc_seed=mc_seed, chunk_size=chunk,
                  plugins=tuple(args.plugin) + (sw.plugins if sw else ()), config=cfg.name)
    sweep.check_table()  # the work limit, before anything is printed or claimed
    out = Path(args.out) if args.out else Path("sweeps") / f"sweep-{sweep.digest()}"
    plot_axis = None
    if args.plot:
        from twinrotor.metrics import metric_columns

        _writable(args.plot, ".png")
        if args.plot_metric not in metric_columns():
            raise TwinrotorInputError(f"--plot-metric {args.plot_metric!r}: valid: "
                                      + ", ".join(metric_columns()))
        plot_axis = args.plot_axis or next(
            (k for k, v in reversed(sweep.axes) if k != "controller"
             and all(isinstance(x, (int, float)) for x in v)), None)
        if plot_axis is None:
            raise TwinrotorInputError("--plot needs a numeric axis (--plot-axis KEY)")
        if plot_axis not in dict(sweep.axes) and plot_axis != "draw":
            raise TwinrotorInputError(f"--plot-axis {plot_axis!r} is not an axis of this sweep; "
                                      f"axes: {', '.join(k for k, _ in sweep.axes)}")
    from twinrotor.components import DISTURBANCES

    kinds = dict(sweep.axes).get("disturbance.kind", (sweep.base_config().value("disturbance.kind"),))
    seeded = [k for k in kinds if any(p.key == "disturbance.seed" for p in DISTURBANCES[k].params)]
    if "disturbance.seed" in dict(sweep.axes) and not seeded:
        print("twinrotor: warning: the seed axis changes no disturbance of this sweep ("
              f"{', '.join(kinds)}): its scenarios repeat", file=sys.stderr)
    check_output(sweep, out, args.format, args.force)  # before any line: a refusal is one line
    print(f"sweep {sweep.digest()}: {sweep.n_scenarios} scenarios in {sweep.n_chunks} chunks "
          f"-> {out}", file=sys.stderr)
    t0 = time.perf_counter()
    df = run_sweep(sweep, out=out, workers=args.workers, scheduler=args.scheduler,
                   backend=args.backend, fmt=args.format,
                   progress=None if not args.no_progress else False,
                   scheduler_timeout=args.scheduler_timeout, force=args.force)
    elapsed = time.perf_counter() - t0
    print(f"{len(df)} scenarios, {elapsed:.2f} s; results in {out / ('results.' + args.format)}")
    summary_keys = [k for k, _ in sweep.axes if k in ("controller", "disturbance.kind")]
    cols = ["pitch_settling_time", "yaw_settling_time", "pitch_overshoot", "yaw_overshoot"]
    print(df.groupby(summary_keys)[cols + ["diverged"]].mean().to_string(float_format="%.3f"))
    _sweep_warnings(df, sweep)
    if args.plot:
        from twinrotor.plots import config_label

        plot_sweep(df, args.plot_metric, plot_axis, args.plot,
                   title=config_label(sweep.base_config()))
        print(f"wrote {args.plot}")
    return 0


def _sweep_warnings(df, sweep):
    """One line per kind of warning in the table's ``warnings`` column: how many scenarios show
    it, and the first of them named by their axis values (an axis that did not settle is a
    note, as in simulate: a short run need not settle)."""
    keys = [k for k, _ in sweep.axes] + (["draw"] if sweep.draws else [])
    counts, named = {}, {}
    for lo in range(0, len(df), 10_000):  # a slice of records at a time: bounded memory
        for rec in df.iloc[lo:lo + 10_000][keys + ["warnings"]].to_dict("records"):
            text = rec["warnings"] if isinstance(rec["warnings"], str) else ""  # CSV: NaN if none
            for kind in filter(None, text.split("; ")):
                counts[kind] = counts.get(kind, 0) + 1
                if len(named.setdefault(kind, [])) < 3:
                    named[kind].append(", ".join(f"{k}={rec[k]}" for k in keys
                                                 if not (isinstance(rec[k], float) and rec[k] != rec[k])))
    for kind, n in counts.items():
        more = f" and {n - len(named[kind])} more" if n > len(named[kind]) else ""
        level = "note" if kind.endswith(" did not settle") else "warning"
        print(f"twinrotor: {level}: {n} of {len(df)} scenarios show {kind}: "
              + "; ".join(f"({s})" for s in named[kind]) + more
              + " (simulate one of them for the details)", file=sys.stderr)


def _cmd_reproduce(args) -> int:
    from twinrotor.reproduce import OUTPUT_FILES, reproduce

    out = _out_dir(args.out, "reproduce", OUTPUT_FILES, args.force).create()
    res = reproduce(out, quick=args.quick, workers=args.workers,
                    progress=lambda msg: print(msg, file=sys.stderr, flush=True))
    cal = res.calibration
    afc = res.table[(res.table["scheme"] == "pid-afc")
                    & (res.table["metric"] != "steady_state_error")]
    print(f"fitted disturbance gains: pitch {cal.gain_pitch:.4g} N m, yaw {cal.gain_yaw:.4g} N m; "
          f"PID feed-forward k_ff = {cal.k_ff:g}; AFC IN = {cal.inertia_scale:.3g} x J")
    print(f"PID-AFC rows: largest difference {100 * afc['rel_diff'].abs().max():.1f} % "
          f"(settling time, overshoot, peak time)")
    for _, r in res.headline.iterrows():
        bw = (f"jerk band-limited to {r['bandwidth']:g} Hz" if r["bandwidth"] > 0
              else "per-sample jerk")
        print(f"jerk improvement of PID-AFC-IL over PID ({bw}), {r['disturbance']} "
              f"{r['axis']}: ours {r['ours']:.0f} %, paper {r['paper']:.0f} %")
    print(f"report written to {res.report} ({res.seconds:.0f} s)")
    return 0


def _cmd_rig_study(args) -> int:
    from twinrotor.params import Config, parse_assignments
    from twinrotor.rig_report import OUTPUT_FILES, write_report
    from twinrotor.rig_study import rig_study

    owner = _out_dir(args.out, "rig-study", OUTPUT_FILES, args.force)
    if args.workers is not None and args.workers < 1:
        raise TwinrotorInputError(f"--workers {args.workers}: must be at least 1")
    config = (Config.resolve(args.config) if args.config else Config()).with_rig("quanser")
    config = config.with_overrides(parse_assignments(args.set))
    config.validate()
    out = owner.create()
    res = rig_study(quick=args.quick, workers=args.workers, config=config,
                    progress=lambda msg: print(msg, file=sys.stderr, flush=True))
    report = write_report(res, out)
    rec = res.recommended
    sat = rec.get("saturation_max")
    sat = "" if sat is None else f", saturated up to {100 * sat:.1f} % of the time"
    print(f"{'recommended' if rec.get('qualifies', rec['beats_pid']) else 'no setting qualifies; closest'}: "
          f"est.kind = {rec['est.kind']}, est.bandwidth = {rec['est.bandwidth']:g} Hz, "
          f"afc.inertia_scale = {rec['afc.inertia_scale']:g} (PID-AFC "
          f"{'beats' if rec['beats_pid'] else 'does not beat'} PID there{sat})")
    print(f"report written to {report} ({res.seconds:.0f} s)")
    return 0


def _cmd_compare(args) -> int:
    from twinrotor.compare import OUTPUT_FILES, SPREAD, compare, write_report
    from twinrotor.controllers.user import resolve_scheme
    from twinrotor.params import Config, parse_assignments

    _spread_needs_draws(args.spread, args.draws)
    owner = _out_dir(args.out, "compare", OUTPUT_FILES, args.force)
    if args.draws < 0:
        raise TwinrotorInputError(f"--draws {args.draws}: must be >= 0")
    if args.workers is not None and args.workers < 1:
        raise TwinrotorInputError(f"--workers {args.workers}: must be at least 1")
    spread = SPREAD
    if args.spread:
        spread = tuple((k, float(v)) for k, v in (_split_pair(s, "--spread") for s in args.spread))
    from twinrotor.sweep import Sweep

    Sweep(axes=(("controller", ("pid",)),), draws=1, spread=tuple(spread))  # checked before the runs
    schemes = None
    if args.controller:
        schemes = tuple(resolve_scheme(c.strip()).name for c in args.controller.split(","))
    config = (Config.resolve(args.config) if args.config else Config())
    config = config.with_overrides(parse_assignments(args.set))
    if args.rig:
        config.with_rig(args.rig).validate()
    config.validate()
    from twinrotor.compare import compare_work
    from twinrotor.components import SCHEMES

    compare_work(schemes or SCHEMES.names(), args.draws, config, not args.no_dob_study,
                 args.tune)  # before --out
    out = owner.create()
    res = compare(config, draws=args.draws, spread=spread, workers=args.workers, schemes=schemes,
                  rig=args.rig, dob=not args.no_dob_study, tune=args.tune,
                  progress=lambda msg: print(msg, file=sys.stderr, flush=True))
    path = write_report(res, out)
    from twinrotor.compare import headline

    print(headline(res))
    print(f"report written to {path} ({res.seconds:.0f} s)")
    return 0


def _spread_needs_draws(spread, draws):
    """``--spread`` without Monte-Carlo draws would be ignored: refused instead."""
    if spread and not draws:
        raise TwinrotorInputError(f"--spread {spread[0]} needs --draws N > 0 (the spread is that "
                                  "of the Monte-Carlo plants; without draws there are none)")


def _split_pair(text, what):
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise TwinrotorInputError(f"{what} {text!r}: expected FIELD=FRACTION")
    try:
        return key.strip(), float(value)
    except ValueError:
        raise TwinrotorInputError(f"{what} {text!r}: {value!r} is not a number") from None


def _cmd_tune(args) -> int:
    from twinrotor.compare import SPREAD
    from twinrotor.components import DISTURBANCES
    from twinrotor.controllers.user import resolve_scheme
    from twinrotor.params import parse_assignments
    from twinrotor.result import CHATTER_V
    from twinrotor.tune import (DEFAULT_OBJECTIVE, MAX_OVERSHOOT, OUTPUT_FILES, check_search,
                                parse_objective, tune, tune_work)

    scheme = resolve_scheme(args.controller)
    objective = args.objective or DEFAULT_OBJECTIVE
    parse_objective(objective)
    kinds = tuple(k.strip() for k in args.disturbance.split(",") if k.strip())
    for k in kinds:
        DISTURBANCES[k]  # unknown names are refused here
    check_search(kinds, args.max_saturation, args.seed)
    if args.draws < 0:
        raise TwinrotorInputError(f"--draws {args.draws}: must be >= 0")
    _spread_needs_draws(args.spread, args.draws)
    if not (args.budget > 0):
        raise TwinrotorInputError(f"--budget {args.budget}: must be a positive number of seconds")
    if args.workers is not None and args.workers < 1:
        raise TwinrotorInputError(f"--workers {args.workers}: must be at least 1")
    tune_work(kinds, args.draws, sum(p.tunable for p in scheme.params),  # the work limit, first
              _base_config(args).with_overrides(parse_assignments(args.set)))
    spread = SPREAD if args.spread is None else tuple(_split_pair(s, "--spread") for s in args.spread)
    from twinrotor.sweep import Sweep

    Sweep(axes=(("controller", ("pid",)),), draws=1, spread=tuple(spread))  # checked before the runs
    config = _base_config(args).with_overrides(parse_assignments(args.set))
    out = _out_dir(Path(args.out) if args.out else Path("tune") / scheme.name, "tune",
                   OUTPUT_FILES, args.force).create()
    res = tune(scheme, config, objective, kinds, args.draws, spread if args.draws else (),
               args.budget, out, args.max_saturation, args.workers, args.seed,
               progress=lambda msg: print(msg, file=sys.stderr, flush=True),
               allow_infeasible=args.allow_infeasible,
               max_overshoot=_limit_arg(args.max_overshoot, "--max-overshoot", MAX_OVERSHOOT),
               max_chatter=_limit_arg(args.max_chatter, "--max-chatter", CHATTER_V),
               aggregate="worst" if args.worst_case else "mean", max_evaluations=args.max_evaluations)
    for k in res.keys:
        print(f"{k}: {res.start[k]:.6g} -> {res.best[k]:.6g}")
    print(f"objective: {res.objective_start:.6g} -> {res.objective_best:.6g} "
          f"({res.evaluations} points, {res.seconds:.0f} s)")
    if res.held_out:
        h = res.held_out
        print(f"held-out set ({h['scenarios']} scenarios: random seeds "
              f"{h['set']['random seeds'][0]}-{h['set']['random seeds'][-1]}, sine "
              f"{h['set']['disturbance.sine_frequency']:g} Hz, pulses every "
              f"{h['set']['disturbance.pulse_period']:g} s, other plants): objective "
              f"{h['start']:.6g} at the start, {h['tuned']:.6g} tuned"
              + ("" if h["tuned"] <= h["start"] else " (worse than the start: the search "
                 "fitted its training set)"))
    if not res.feasible:
        print(res.failure(), file=sys.stderr)
        if args.allow_infeasible:
            print(f"written anyway (--allow-infeasible), marked infeasible: {out / 'tuned.toml'}")
        else:
            print(f"tune: no tuned.toml written (--allow-infeasible writes it, marked); the "
                  f"search is in {out / 'tune.json'}", file=sys.stderr)
        return 1
    print(f"use: twinrotor simulate --config {out / 'tuned.toml'} --controller {res.controller}")
    return 0


def _cmd_export(args) -> int:
    from twinrotor.codegen.controller import EXPORT_FILES, controller_functions, export_controller
    from twinrotor.controllers.user import resolve_scheme
    from twinrotor.params import parse_assignments

    scheme = resolve_scheme(args.controller)
    config = _base_config(args).with_overrides(parse_assignments(args.set))
    owner = _out_dir(args.out, "export-controller", EXPORT_FILES, args.force)
    ex = controller_functions(scheme, config)  # refused configurations stop here
    paths = export_controller(scheme, config, owner.create())
    if args.json:
        print(json.dumps({"controller": ex.scheme, "files": [str(p) for p in paths],
                          "dt_s": ex.dt, "reads_rates": ex.reads_rates,
                          "state_size": len(ex.names), "state": list(ex.names)}, indent=2))
    else:
        for p in paths:
            print(p)
        print(f"{ex.scheme}: call twinrotor_ctrl_step every {ex.dt:g} s; "
              + ("it reads the measured rates y[2], y[3]" if ex.reads_rates
                 else "it estimates the rates itself (y[2], y[3] ignored)"))
    return 0


def _cmd_identify(args) -> int:
    from twinrotor.ident.estimate import free_names, identify
    from twinrotor.ident.logs import read_log, read_logs
    from twinrotor.ident.report import OUTPUT_FILES, write_outputs
    from twinrotor.params import parse_assignments

    owner = _out_dir(args.out, "identify", OUTPUT_FILES, args.force)
    if not 0 < args.interval <= 10:
        raise TwinrotorInputError(f"--interval {args.interval}: must be in (0, 10] s")
    names = free_names(_split(args.free), _split(args.fix), args.rotor_lag, args.deadzone,
                       args.coulomb)
    base = _base_config(args).with_overrides(parse_assignments(args.set))
    plant = base.plant
    logs = read_logs(args.logs, plant=plant)
    validate = read_log(args.validate, plant=plant) if args.validate else None
    est = identify(logs, plant=plant, free=names, rotor_lag=args.rotor_lag, validate=validate,
                   interval=args.interval, deadzone=args.deadzone, coulomb=args.coulomb,
                   base=base)
    if not est.converged:
        print(f"twinrotor: identify did not converge ({est.status} after {est.iterations} "
              "iterations); nothing written", file=sys.stderr)
        return 1
    paths = write_outputs(est, owner.create())
    for n, s, v, e, ep in est.table():
        print(f"{n:10s} {v:12.6g} +/- {e:.3g} ({ep:.2g} %)")
    for f in est.fits:
        print(f"fit {f.name}{' (held out)' if f.held_out else ''}: pitch {f.fit[0]:.2f} %, "
              f"yaw {f.fit[1]:.2f} %")
    print(f"written: {paths['config']}, {paths['report']} ({est.seconds:.1f} s)")
    return 0


def _cmd_bench(args) -> int:
    from twinrotor.bench import format_table, run_benchmark
    from twinrotor.controllers.user import resolve_scheme

    from twinrotor.closed_loop import scheme_names

    controllers = [resolve_scheme(c) for c in (args.controller or scheme_names())]
    n, dur = (20, 1.0) if args.quick else (args.scenarios, args.duration)
    if n < 1 or not dur > 0:
        raise TwinrotorInputError("--scenarios must be >= 1 and --duration > 0")
    results = [run_benchmark(c, scenarios=n, duration=dur, workers=args.workers,
                             python_steps=500 if args.quick else 3000) for c in controllers]
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        print(format_table(results))
    return 0


def _cmd_margins(args) -> int:
    from twinrotor.analysis.report import json_safe, margins_report, print_report, report_figures
    from twinrotor.controllers.user import resolve_scheme
    from twinrotor.params import parse_assignments

    scheme = resolve_scheme(args.controller)
    config = _base_config(args)
    over = {}
    if args.dt is not None:
        if not (math.isfinite(args.dt) and args.dt > 0):
            raise TwinrotorInputError(f"--dt {args.dt!r}: must be a positive number of seconds")
        over["sim.dt"] = args.dt
        if args.duration is None:  # keep the default duration a whole number of samples
            over["sim.duration"] = max(round(config.value("sim.duration") / args.dt), 10) * args.dt
    if args.duration is not None:
        over["sim.duration"] = args.duration
    over.update(parse_assignments(args.set))
    config = config.with_overrides(over)
    theta0 = _theta0_arg(args.theta0, config)
    step = None
    if args.step is not None:
        a = _angle_arg("--step", args.step)
        if a == 0:
            raise TwinrotorInputError(f"--step {args.step!r}: must be a nonzero angle (deg)")
        step = (a, a)
    plot_dir = _writable_dir(args.plot) if args.plot else None
    report, extras = margins_report(config, scheme, theta0,
                                    other=args.other, step=step, quick=args.quick)
    if plot_dir is not None:
        report["run"]["figures"] = [str(p) for p in report_figures(report, extras, plot_dir)]
    if args.json:
        print(json.dumps(json_safe(report), indent=2, allow_nan=False))
    else:
        print_report(report)
    return 0 if report["closed_loop"]["stable"] else 1


def _cmd_excite(args) -> int:
    import twinrotor
    from twinrotor.controllers.user import resolve_scheme
    from twinrotor.ident.excite import experiment, predicted_errors, write_log
    from twinrotor.params import parse_assignments
    from twinrotor.result import provenance_lines

    scheme = resolve_scheme(args.controller)
    out = _writable(args.out, ".csv")
    config = _base_config(args).with_overrides(parse_assignments(args.set))
    log, res = experiment(config, scheme, args.duration, args.seed)
    pred = predicted_errors(log, res.config)
    over = res.config.overrides()
    # the run's provenance as simulate --out writes it (version, config, digest, changed, seeds)
    prov = [line[2:] for line in provenance_lines(res.controller, res.config)]
    write_log(log, out, prov + [
        f"twinrotor {twinrotor.__version__} excite: controller {res.controller}, rig "
        f"{args.rig or 'none'}, duration {args.duration:g} s, dt {res.config.value('sim.dt'):g} s, "
        f"seed {args.seed}",
        "columns: t [s], u_theta u_psi [V] applied, theta psi [rad] measured (encoders), "
        "r_theta r_psi [rad] references",
        "config: " + ", ".join(f"{k}={v}" for k, v in over.items()),
        f"plant: {res.config.true_plant()}"])
    pinned = pred.pinned()
    if args.json:
        print(json.dumps({"log": str(out), "samples": log.n, "dt_s": log.dt,
                          "sigma_rad": [float(s) for s in pred.sigma],
                          "parameters": {n: {"value": float(v), "rel_se": (float(s) if
                                                                          math.isfinite(s) else None),
                                             "pinned": pinned[n]}
                                         for n, v, s in zip(pred.free, pred.values, pred.rel_se)},
                          "warnings": list(log.flags)}, indent=2, allow_nan=False))
    else:
        print(f"wrote {out}: {log.n} samples at {log.dt:g} s under {res.controller}")
        print(f"relative standard errors predicted by the Fisher information of this log (noise: "
              f"encoder quantisation, sigma = {pred.sigma[0]:.3g} rad pitch, {pred.sigma[1]:.3g} "
              f"rad yaw; m_h, g and the limits fixed):")
        print(pred.table())
        bad = [n for n, ok in pinned.items() if not ok]
        print("not pinned down (rel. s.e. > 1 %): " + (", ".join(bad) if bad else "none"))
    return 0


def _cmd_replay(args) -> int:
    from twinrotor.ident.logs import parse_columns, read_logs
    from twinrotor.ident.replay import replay
    from twinrotor.params import parse_assignments

    config = _base_config(args).with_overrides(parse_assignments(args.set))
    if args.controller and not args.closed_loop:
        raise TwinrotorInputError("--controller is for a closed-loop replay (--closed-loop); the "
                                  "open-loop replay runs the log's voltages")
    columns = parse_columns(args.columns) if args.columns else None
    rows = _split(args.rows) if args.rows else None
    plot_dir = Path(args.plot) if args.plot else None
    if plot_dir is not None and plot_dir.exists() and not plot_dir.is_dir():
        raise TwinrotorInputError(f"--plot {plot_dir}: is a file; give a directory")
    if args.controller:
        from twinrotor.controllers.user import resolve_scheme

        resolve_scheme(args.controller)
    logs = read_logs(args.logs, columns, rows, config.true_plant())
    reps = [replay(log, config, args.closed_loop, args.controller) for log in logs]
    figures = []
    if plot_dir is not None:  # after every replay: a refused log leaves no figure, no directory
        plot_dir = _writable_dir(plot_dir)
        stems = [Path(rp.log.name).stem for rp in reps]
        for rp, stem in zip(reps, stems):
            if stems.count(stem) > 1:  # a.csv and a.mat: both figures kept
                stem = rp.log.name.replace(".", "_")
            figures.append(str(rp.plot(plot_dir / f"{stem}_replay.png")))
    if args.json:
        recs = [rp.to_dict() for rp in reps]
        for rec, f in zip(recs, figures or [None] * len(recs)):
            rec["figure"] = f
        print(json.dumps({"replays": recs}, indent=2, allow_nan=False))
    else:
        for rp in reps:
            f = rp.fit
            what = rp.mode + (f" under {rp.controller}" if rp.controller else "")
            fits = ", ".join(f"{label} {'-' if not math.isfinite(f[k]) else f'{f[k]:.2f}'} %"
                             for k, label in (("theta", "pitch"), ("psi", "yaw")))
            print(f"{rp.log.name}: {what} replay, {rp.log.n} samples at {rp.log.dt:g} s: fit {fits}")
            for note in rp.notes:
                print(f"note: {note}")
        for f in figures:
            print(f"wrote {f}")
    return 1 if any(rp.diverged for rp in reps) else 0


def _limit_arg(value, flag, default):
    """A constraint's limit from the command line: ``default`` when not given, None (no limit)
    for inf; a negative or NaN value is refused."""
    if value is None:
        return default
    if not value >= 0:
        raise TwinrotorInputError(f"{flag} {value!r}: must be >= 0 (inf: no limit)")
    return None if math.isinf(value) else float(value)


def _theta0_arg(text, config) -> float:
    """``--theta0``: degrees, or ``ref-min``/``ref-mean``/``ref-max`` of the configured pitch
    reference (rad)."""
    text = str(text).strip()
    if text in ("ref-min", "ref-mean", "ref-max"):
        from twinrotor.references import check_reference, reference_signal

        if "file" in (config.value("ref.kind_pitch"), config.value("ref.kind_yaw")):
            raise TwinrotorInputError(f"--theta0 {text}: the file reference is read by simulate; "
                                      "give the angle in degrees")
        check_reference(config)
        r = reference_signal(config)[0]
        return float({"ref-min": r.min, "ref-mean": r.mean, "ref-max": r.max}[text]())
    return _angle_arg("--theta0", text, ", or ref-min, ref-mean, ref-max")


def _angle_arg(flag, text, more="") -> float:
    """An angle option (rad): a bare number is in degrees (``--theta0 20``), a number with the
    suffix ``deg`` or ``rad`` in that unit (``20deg``, ``0.35rad``); finite."""
    from twinrotor.components import parse_quantity

    text = str(text).strip()
    try:
        value = math.radians(float(text))
    except ValueError:
        try:
            value = parse_quantity(flag, text, "rad")
        except TwinrotorInputError:
            raise TwinrotorInputError(f"{flag} {text!r}: an angle in degrees, or a number with "
                                      f"the unit deg or rad (20deg, 0.35rad){more}") from None
    if not math.isfinite(value):
        raise TwinrotorInputError(f"{flag} {text!r}: must be a finite angle (deg)")
    return value


def _split(text):
    return [t.strip() for t in text.split(",") if t.strip()]


def _seed_range(text):
    try:
        if "-" in text:
            a, b = text.split("-", 1)
            a, b = int(a), int(b)
            if b < a or a < 0:
                raise ValueError
            return range(a, b + 1)
        n = int(text)
        if n < 1:
            raise ValueError
        return range(n)
    except ValueError:
        raise TwinrotorInputError(f"--seeds {text!r}: expected N (seeds 0..N-1) or A-B "
                                  "(whole numbers, A <= B)") from None


def _writable(path, suffix=None):
    """``path`` as a Path of a file that can be written (its directory exists and is writable; it
    is not a directory; it ends in ``suffix``), else a TwinrotorInputError. Checked before any
    long work."""
    import os

    p = Path(path)
    if p.is_dir():
        raise TwinrotorInputError(f"{p} is a directory: give a file name"
                                  + (f" ending in {suffix}" if suffix else ""))
    if suffix and p.suffix.lower() != suffix:
        raise TwinrotorInputError(f"{p}: the file name must end in {suffix}")
    parent = p.parent if str(p.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise TwinrotorInputError(f"cannot create directory {parent}: {exc.strerror}") from None
    if not os.access(parent, os.W_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise TwinrotorInputError(f"cannot write {p}: permission denied")
    return p


def _writable_dir(path):
    import os

    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise TwinrotorInputError(f"--plot {path}: cannot create the directory: {exc.strerror}") from None
    if not os.access(p, os.W_OK):
        raise TwinrotorInputError(f"--plot {path}: directory is not writable")
    return p


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
