"""The ``twinrotor plant-server`` command: its arguments (:func:`add_parser`) and its run (:func:`run`)."""

from __future__ import annotations

import json
import sys

from twinrotor.cli.common import base_config, config_arg, force_arg, input_paths, out_file
from twinrotor.errors import TwinrotorInputError

__all__ = ["add_parser", "run"]


def add_parser(sub):
    """Add the ``plant-server`` command to the subparsers ``sub``."""
    p = sub.add_parser("plant-server", help="serve the compiled plant to a runner over UDP or a "
                       "serial line (a simulated rig)",
                       description="The compiled plant of the configuration (the derived model "
                                   "with the rig's actuator and sensor options) answering the "
                                   "runner of export-controller --runner: lock-step (each "
                                   "command answered before the next sample: simulate's run) or "
                                   "real time (the plant on its own clock). Malformed messages "
                                   "are counted and refused. It stops after --duration, on the "
                                   "runner's STOP, or on SIGINT/SIGTERM.")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--udp", metavar="HOST:PORT", default=None,
                       help="listen on this UDP address (default 127.0.0.1:47800, loopback)")
    where.add_argument("--serial", metavar="DEVICE|pty",
                       help="a serial line (raw 8N1), or 'pty' for a new pty pair whose other "
                            "end is printed")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", dest="mode", action="store_const", const="lockstep",
                      help="answer each command before the next sample (default)")
    mode.add_argument("--realtime", dest="mode", action="store_const", const="realtime",
                      help="run the plant on its own clock at sim.dt")
    p.set_defaults(mode="lockstep")
    p.add_argument("--duration", type=float, metavar="S",
                   help="the experiment's length (s, default sim.duration)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter (repeatable); see `twinrotor simulate --list-params`")
    p.add_argument("--plant", metavar="FILE", help="plant TOML file (default: Table 3 preset)")
    p.add_argument("--log", metavar="FILE.csv", help="write the plant's log at the end")
    force_arg(p, "--log")
    p.add_argument("--json", action="store_true", help="print the counters as JSON at the end")
    config_arg(p)
    p.set_defaults(func=run)


def run(args) -> int:
    """``twinrotor plant-server``: serve until the end, STOP or a signal; returns the exit
    status."""
    import os
    import signal
    import tty

    from twinrotor.params import parse_assignments
    from twinrotor.rt.plant import ROW, PlantSide
    from twinrotor.rt.server import PlantServer, SerialTransport, UdpTransport, parse_address

    log = out_file(args.log, "--log", args.force, (".csv",), args) if args.log else None
    over = parse_assignments(args.set)
    if args.duration is not None:
        if not args.duration > 0:
            raise TwinrotorInputError(f"--duration {args.duration:g}: must be positive")
        over["sim.duration"] = args.duration
    config = base_config(args).with_overrides(over)
    plant = PlantSide(config)
    fds = []
    if args.serial:
        if args.serial == "pty":
            master, slave = os.openpty()
            tty.setraw(slave)
            fds += [master, slave]
            where = f"pty {os.ttyname(slave)} (the runner's --serial)"
        else:
            try:
                master = os.open(args.serial, os.O_RDWR | os.O_NOCTTY)
            except OSError as exc:
                raise TwinrotorInputError(f"--serial {args.serial}: cannot open ({exc.strerror})") from None
            tty.setraw(master)
            fds.append(master)
            where = f"serial {args.serial}"
        transport = SerialTransport(master)
    else:
        host, port = parse_address(args.udp or "127.0.0.1:47800")
        transport = UdpTransport(host, port)
        where = f"udp {transport.address[0]}:{transport.address[1]}"
    server = PlantServer(plant, transport, args.mode)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: server.stop())
    print(f"plant server on {where}, {args.mode}, {plant.n} samples of {plant.dt:g} s: waiting "
          "for a runner", file=sys.stderr, flush=True)
    try:
        result = server.serve()
    finally:
        transport.close()
        for fd in fds:
            os.close(fd)
    c = server.counters
    if log:
        from twinrotor.outdir import write_file
        from twinrotor.result import write_csv

        n = result.samples
        head = ",".join(["k"] + list(ROW) + ["theta_meas", "psi_meas", "applied_seq"])
        write_file(log, lambda tmp: write_csv(
            tmp, f"# twinrotor plant-server log ({args.mode})\n{head}",
            [list(range(n)), *result.rows[:n].T, result.y[:n, 0], result.y[:n, 1],
             result.applied_seq[:n]]), "--log", args.force, inputs=input_paths(args))
    refused = {k[len("refused_"):]: v for k, v in c.items() if k.startswith("refused_") and v}
    if args.json:
        print(json.dumps({"samples": result.samples, "counters": c}, indent=2))
    else:
        print(f"served {result.samples} of {plant.n} samples; {c['received']} messages received, "
              f"{c['accepted']} accepted, refused: "
              + (", ".join(f"{k} {v}" for k, v in refused.items()) or "none")
              + (f"; {c['overruns']} late ticks caught up" if c["overruns"] else ""))
    return 0
