"""The ``twinrotor sil`` command: its arguments (:func:`add_parser`) and its run (:func:`run`)."""

from __future__ import annotations

import json
import math

from twinrotor.cli.common import CONTROLLER_HELP, base_config, config_arg, force_arg, out_dir, plugin_arg
from twinrotor.errors import TwinrotorInputError

__all__ = ["add_parser", "run"]


def add_parser(sub):
    """Add the ``sil`` command to the subparsers ``sub``."""
    p = sub.add_parser("sil", help="software in the loop: the exported C in its real-time "
                       "runner against the plant server, logged, timed and compared with simulate",
                       description="Writes and compiles the runner of export-controller --runner, "
                                   "serves the configuration's plant on loopback UDP (or a pty "
                                   "pair, --serial), runs both, and writes DIR/sil.csv (simulate "
                                   "--out's format with the runner's timing columns rt_*), "
                                   "DIR/sil.json (the metrics beside simulate's, the timing "
                                   "statistics) and DIR/timing.png. In lock-step the metrics "
                                   "equal simulate's (exit 1 if not, to 1e-9); in real time they "
                                   "are reported with their difference.")
    p.add_argument("--controller", required=True, metavar="NAME|FILE.py", help=CONTROLLER_HELP)
    p.add_argument("--duration", required=True, type=float, metavar="S", help="the run (s)")
    p.add_argument("--out", required=True, metavar="DIR", help="directory for the log, the "
                   "statistics, the figure and the runner")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", dest="mode", action="store_const", const="lockstep",
                      help="the plant answers each command before the next sample (default)")
    mode.add_argument("--realtime", dest="mode", action="store_const", const="realtime",
                      help="runner and plant on their own clocks (timing measured)")
    p.set_defaults(mode="lockstep")
    p.add_argument("--serial", action="store_true", help="over a pty pair with the serial frames "
                   "instead of UDP")
    p.add_argument("--runner-arg", action="append", default=[], metavar="ARG",
                   help="an option for the runner (repeatable), e.g. --runner-arg=--no-rt or "
                        "--runner-arg=--theta-limit=0.8")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter (repeatable); see `twinrotor simulate --list-params`")
    p.add_argument("--plant", metavar="FILE", help="plant TOML file (default: Table 3 preset)")
    p.add_argument("--json", action="store_true", help="print sil.json")
    p.add_argument("--ideal", action="store_true",
                   help="the default configuration's ideal loop instead of the rig (without "
                        "--rig and --config, sil runs --rig quanser: encoders, rotor lag, T' "
                        "from the command, what an exported controller meets on the rig)")
    force_arg(p)
    config_arg(p)
    plugin_arg(p)
    p.set_defaults(func=run)


def run(args) -> int:
    """``twinrotor sil``: run it, write the files, print the metrics beside simulate's; returns
    the exit status (1: a lock-step run that differs from simulate)."""
    from twinrotor.codegen.controller import controller_functions
    from twinrotor.controllers.user import resolve_scheme
    from twinrotor.params import parse_assignments
    from twinrotor.rt.sil import SIL_FILES, run_sil

    scheme = resolve_scheme(args.controller)
    if args.ideal and (args.rig or args.config):
        raise TwinrotorInputError("--ideal excludes --rig and --config (it is the default "
                                  "configuration without a rig)")
    if not (args.ideal or args.rig or args.config):
        args.rig = "quanser"  # the rig an exported controller is for (sil's default)
        print("sil: --rig quanser (the default of sil; --ideal for the ideal loop)")
    if not (args.duration > 0 and math.isfinite(args.duration)):
        raise TwinrotorInputError(f"--duration {args.duration:g}: must be a positive number of seconds")
    config = base_config(args).with_overrides({**parse_assignments(args.set),
                                               "sim.duration": args.duration})
    runner_args = _runner_args(args.runner_arg)
    owner = out_dir(args.out, "sil", SIL_FILES, args.force)
    controller_functions(scheme, config)  # what cannot be exported is refused before any work
    out = owner.create()
    s = run_sil(scheme, config, args.mode, "serial" if args.serial else "udp",
                workdir=out / "runner", runner_args=runner_args)
    paths = s.write(out)
    if args.json:
        print(json.dumps(s.to_dict(), indent=2, allow_nan=False))
    else:
        _print(s, paths)
    return 1 if args.mode == "lockstep" and not s.equal else 0


def _print(s, paths):
    from twinrotor.metrics import AXES

    r, ref = s.result.metrics, s.reference.metrics
    print(f"{s.result.controller}: {s.mode} over {s.transport}, {s.timing['samples']} samples")
    from twinrotor.text import text_table

    keys = [k for k in r if k.split("_", 1)[0] in AXES and isinstance(r[k], float)
            and not (math.isnan(r[k]) and math.isnan(ref.get(k, math.nan)))]
    print(text_table([(k, f"{r[k]:.6g}", f"{ref[k]:.6g}", f"{s.differences.get(k, math.nan):.3g}")
                      for k in keys], header=("metric", "sil", "simulate", "difference")))
    t = s.timing
    per, jit = t["period"], t["jitter"]
    us = lambda v: "-" if v is None else f"{v * 1e6:.2f}"  # noqa: E731
    if per["n"] and s.mode == "realtime":
        print(f"period p50 / p99 / max {us(per['p50'])} / {us(per['p99'])} / {us(per['max'])} us "
              f"(dt {t['dt'] * 1e6:g} us), jitter p99 {us(jit['p99'])} us, {t['misses']} deadline "
              f"misses, {t['stale']} stale samples")
    rtt, comp = t["rtt"], t["compute"]
    print(f"compute p50 / p99 {us(comp['p50'])} / {us(comp['p99'])} us; I/O round trip p50 / p99 "
          f"{us(rtt['p50'])} / {us(rtt['p99'])} us; SCHED_FIFO "
          f"{'on' if t['runner']['sched_fifo'] else 'off'}, mlockall "
          f"{'on' if t['runner']['mlockall'] else 'off'}")
    if s.mode == "lockstep":
        print(f"lock-step: the largest metric difference to simulate is {s.max_difference:.3g} "
              + ("(equal within 1e-9)" if s.equal else "(NOT equal within 1e-9)" if s.complete
                 else f"over {s.timing['samples']} of {s.timing['runner']['samples_requested']} "
                      "samples (NOT complete)"))
    else:
        print(f"real time: the largest metric difference to simulate is {s.max_difference:.3g} "
              "(timing, not a fault: the plant ran on its own clock)")
    if t["runner"]["watchdog_at"] >= 0:
        print(f"warning: the watchdog zeroed the voltages from sample {t['runner']['watchdog_at']}")
    if t["runner"]["safety_at"] >= 0:
        print(f"warning: the safety limit zeroed the voltages from sample {t['runner']['safety_at']}")
    for w in s.result.warnings:
        print(f"warning: {w}")
    for p in paths:
        print(f"wrote {p}")


#: Runner options ``sil`` sets itself (its transport, length, files and mode).
_SIL_SETS = ("--udp", "--bind", "--serial", "--log", "--summary", "--samples", "--duration",
             "--lockstep")
#: Runner options that take a value (twinrotor.rt.runner_c's option parser).
_RUNNER_VALUES = ("--baud", "--timeout", "--budget", "--watchdog", "--theta-limit",
                  "--start-timeout", "--priority")
_RUNNER_FLAGS = ("--no-rt",)


def _runner_args(items) -> tuple:
    """The runner's argv from ``--runner-arg`` items: ``--opt=value`` split in two, a value
    option followed by its value as the next item; ``sil``'s own options and unknown ones
    refused in one line."""
    out, it = [], iter(items)
    for item in it:
        name, eq, value = item.partition("=")
        if name in _SIL_SETS:
            raise TwinrotorInputError(f"--runner-arg {item!r}: sil sets {name} itself (use sil's "
                                      "own --duration, --serial, --lockstep/--realtime)")
        if name in _RUNNER_FLAGS and not eq:
            out.append(name)
        elif name in _RUNNER_VALUES:
            if not eq:
                value = next(it, None)
                if value is None:
                    raise TwinrotorInputError(f"--runner-arg {name}: needs a value "
                                              f"(--runner-arg={name}=VALUE)")
            out += [name, value]
        else:
            raise TwinrotorInputError(f"--runner-arg {item!r}: not an option of the runner; valid: "
                                      + ", ".join(_RUNNER_FLAGS + tuple(f"{v}=VALUE" for v in
                                                                        _RUNNER_VALUES)))
    return tuple(out)
