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
import sys

from twinrotor.cli import (
    animate, bench, compare, completion, derive_model, excite, export_controller, export_plant,
    identify, margins, plant_server, replay, reproduce, rig_study, sil, simulate, sweep, tune,
)
from twinrotor.cli.common import EXIT_INTERNAL, Parser, debug_flag, run_command

__all__ = ["main", "derive_model_main", "parser", "COMMANDS", "EXIT_INTERNAL"]

#: The commands in the order of ``twinrotor --help``: one module each, with ``add_parser(sub)``
#: and ``run(args)``.
COMMANDS = (derive_model, simulate, animate, sweep, reproduce, rig_study, compare, tune,
            export_controller, export_plant, plant_server, sil, identify, bench, margins, excite,
            replay, completion)


def main(argv=None) -> int:
    """Entry point of the ``twinrotor`` command; returns the exit status."""
    argv, debug = debug_flag(sys.argv[1:] if argv is None else argv)
    parser = _parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    args.debug = debug
    return run_command(args.func, args)


def derive_model_main(argv=None) -> int:
    """Entry point of the ``derive-model`` console script (same as ``twinrotor derive-model``)."""
    argv, debug = debug_flag(sys.argv[1:] if argv is None else argv)
    parser = Parser(prog="derive-model", description=derive_model.HELP)
    derive_model.add_arguments(parser)
    args = parser.parse_args(argv)
    args.debug = debug
    return run_command(derive_model.run, args)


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

    parser = Parser(
        prog="twinrotor",
        description="Twin-rotor helicopter: symbolic model, PID and active force control, "
                    "generated C and fast sweeps.")
    parser.add_argument("--version", action="version", version=f"twinrotor {twinrotor.__version__}")
    parser.add_argument("--debug", action="store_true",
                        help="on an error, print the traceback too (may stand anywhere)")
    sub = parser.add_subparsers(title="commands", metavar="COMMAND")
    for command in COMMANDS:
        command.add_parser(sub)
    return parser
