"""What the commands of :mod:`twinrotor.cli` share: the parser class, the run boundary (exit
statuses, one line per error), the arguments of the configuration, output paths and files,
and the parsers of angles, seeds and ranges."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from twinrotor.errors import TwinrotorInputError

__all__ = [
    'EXIT_INTERNAL', 'debug_flag', 'Parser', 'load_user_files', 'check_environment',
    'showwarning', 'run_command', 'decoder_errors', 'fail', 'CONTROLLER_HELP', 'plugin_arg', 'force_arg', 'out_dir',
    'config_arg', 'choice', 'whole', 'seconds', 'run_script', 'base_config', 'spread_needs_draws', 'split_pair', 'split',
    'out_file', 'input_paths', 'log_args', 'log_notes', 'protocol_args', 'protocol_of',
]

#: Exit status of an internal error (a bug in twinrotor, not refused input); 2 is refused input,
#: 1 a result that failed (a diverged run, an unstable loop), 130 an interrupt.
EXIT_INTERNAL = 3


def debug_flag(argv):
    """``(argv without --debug, whether it was given)``: ``--debug`` may stand anywhere."""
    argv = [str(a) for a in argv]
    return [a for a in argv if a != "--debug"], "--debug" in argv


class Parser(argparse.ArgumentParser):
    """argparse, with a usage error in two lines: the usage (short) and the error."""

    def error(self, message):
        one = " ".join(str(message).split())
        self.exit(2, f"usage: {self.prog} [options] (see {self.prog} --help)\n"
                     f"twinrotor: error: {one}\n")


def load_user_files(args):
    """Load ``--plugin`` files and ``--controller`` files first, so that their parameters are
    known when ``--set``, ``--axis`` and ``--list-params`` are read."""
    import twinrotor.params  # noqa: F401  (the built-in components first: user files come after)
    from twinrotor.components import load_plugin
    from twinrotor.controllers.user import is_scheme_file

    for path in getattr(args, "plugin", None) or ():
        load_plugin(path)
    value = getattr(args, "controller", None) or ()
    values = value if isinstance(value, list) else split(value) if isinstance(value, str) else ()
    for v in values:
        if is_scheme_file(v):
            load_plugin(v)


def check_environment():
    """Refuse a bad ``TWINROTOR_ISA`` before any work (it decides every build's flags)."""
    from twinrotor.codegen.lanes import isa_name

    isa_name()


def showwarning(message, category, filename, lineno, file=None, line=None):
    """A Python warning as one line on standard error (``twinrotor: warning: ...``), no source excerpt."""
    print(f"twinrotor: warning: {message}", file=sys.stderr)


def run_command(func, args) -> int:
    """Run a command at the CLI boundary: refused input (TwinrotorInputError), what the system or
    the numbers refuse (OSError: a full disk, a read-only directory; OverflowError, LinAlgError,
    ValueError, MemoryError) and what a decoder of an input file raises (:func:`decoder_errors`:
    corrupt compressed data, a truncated structure) are one line on standard error and exit 2;
    any other exception is a bug in twinrotor: one line and exit :data:`EXIT_INTERNAL`.
    ``--debug`` prints the traceback before the line. The output directories' locks the command
    took are released (:func:`twinrotor.outdir.release_locks`) however it ends."""
    import warnings

    import numpy as np

    from twinrotor.outdir import release_locks

    warnings.showwarning = showwarning  # one line per warning, no source excerpt
    try:
        check_environment()
        load_user_files(args)
        return int(func(args) or 0)
    except KeyboardInterrupt:
        print("twinrotor: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into a reader that stopped (e.g. head)
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except TwinrotorInputError as exc:
        return fail(args, f"twinrotor: error: {exc}", 2)
    except MemoryError as exc:
        return fail(args, f"twinrotor: error: out of memory{f' ({exc})' if str(exc) else ''}", 2)
    except OverflowError as exc:
        return fail(args, f"twinrotor: error: a number too large to handle ({exc}); check the "
                          "values given", 2)
    except (OSError, np.linalg.LinAlgError, ValueError) as exc:
        return fail(args, f"twinrotor: error: {type(exc).__name__}: {exc}", 2)
    except Exception as exc:  # a decoder's error, or a genuine bug: say so in one line
        if isinstance(exc, decoder_errors()):
            return fail(args, f"twinrotor: error: cannot decode an input file "
                              f"({type(exc).__name__}: {exc})", 2)
        return fail(args, f"twinrotor: internal error: {type(exc).__name__}: {exc} (a bug in "
                           "twinrotor: run again with --debug for the traceback, and report it)",
                     EXIT_INTERNAL)
    finally:
        release_locks()


def decoder_errors() -> tuple:
    """The exception classes of the decoders of input files (zlib, struct, and those of scipy's
    MATLAB reader and pyarrow where loaded; h5py raises OSError and ValueError): a file they fail
    on is refused input."""
    import struct
    import zlib

    out = [zlib.error, struct.error, EOFError, UnicodeError]
    mods = sys.modules
    if "scipy.io.matlab" in mods:
        out.append(getattr(mods["scipy.io.matlab"], "MatReadError", EOFError))
    if "pyarrow" in mods:
        out.append(getattr(mods["pyarrow"], "ArrowException", EOFError))
    return tuple(out)


def fail(args, message, status) -> int:
    """Print ``message`` as one line (at most 1,000 characters) on standard error, the traceback
    before it with ``--debug``, and return ``status``."""
    if getattr(args, "debug", False):
        import traceback

        traceback.print_exc()
    one = " ".join(message.split())
    print(one if len(one) <= 1000 else one[:997] + "...", file=sys.stderr)
    return status


CONTROLLER_HELP = ("control scheme: a registered name (twinrotor simulate --list-controllers) or "
                    "a Python file defining SCHEME")


def plugin_arg(p):
    """Add ``--plugin FILE.py`` (repeatable) to the parser ``p``."""
    p.add_argument("--plugin", action="append", default=[], metavar="FILE.py",
                   help="a Python file registering schemes, disturbances or metrics (repeatable)")


def force_arg(p, what="--out"):
    """Add ``--force`` (write into an output directory holding foreign files, or replace an
    output file twinrotor did not write; ``what`` names the outputs) to ``p``."""
    p.add_argument("--force", action="store_true",
                   help=f"write {what} although twinrotor did not write what is there (symbolic "
                        "links and the command's own inputs are refused all the same)")


def out_dir(out, command, files, force, flag="--out"):
    """The output directory ``out`` of ``command`` (given by the option ``flag``), checked before
    any work (:class:`twinrotor.outdir.OutputDir`: no foreign file unless --force, no symbolic
    link)."""
    from twinrotor.outdir import OutputDir

    owner = OutputDir(out, command, files, force=force, flag=flag)
    owner.check()
    return owner


def log_args(p, what="the log's"):
    """``--columns`` and ``--rows``: how every command that reads logs maps the file's names and
    units (:func:`twinrotor.logfile.read_signals`)."""
    p.add_argument("--columns", metavar="NAME=COL,...",
                   help=f"map {what} column names, with an optional unit: e.g. "
                        "t=time,theta=pitch[deg] (units in the header, as theta [deg] or t [ms], "
                        "are honoured too)")
    p.add_argument("--rows", metavar="NAME,...",
                   help=f"row order of {what} .mat matrix, each with an optional unit (default "
                        "t,u_theta,u_psi,theta,psi; e.g. t[ms],u_theta,u_psi,theta[deg],psi[deg])")


def log_notes(logs):
    """Say what the reader converted in each log (units): one ``twinrotor: note:`` line each on
    standard error (standard output stays the command's, JSON included)."""
    for log in logs:
        for note in getattr(log, "notes", ()):
            print(f"twinrotor: note: {note}", file=sys.stderr)


def config_arg(p):
    """Add ``--config NAME|FILE.toml`` and ``--rig NAME`` to the parser ``p``."""
    p.add_argument("--config", metavar="NAME|FILE.toml",
                   help="start from a named configuration (default, paper, paper-il-phi0, "
                        "paper-per-sample-jerk) or a TOML file (Config.save writes one)")
    from twinrotor.rig import RIGS

    p.add_argument("--rig", choices=tuple(RIGS), default=None,
                   help="on a real rig: encoders, rotor lag, pitch stops, start on the stop, the "
                        "recommended rate estimator, T' from the controller's thrust model "
                        "(applied after --config, before --set)")


def choice(valid, what):
    """An argparse type that accepts one of ``valid`` and names ``what`` and the valid values
    otherwise."""
    def parse(text):
        if text not in valid:
            raise argparse.ArgumentTypeError(
                f"unknown {what} {text!r}; valid: {', '.join(valid)}")
        return text
    return parse


def whole(low: int = 1, high: int | None = None):
    """An argparse type: a whole number from ``low`` (to ``high``); argparse names the option
    and exits 2 otherwise."""
    def parse(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if v < low or (high is not None and v > high):
            span = f"from {low}" + (f" to {high}" if high is not None else "")
            raise argparse.ArgumentTypeError(f"{v} is out of range: a whole number {span}")
        return v
    return parse


def seconds(text):
    """An argparse type: a finite number of seconds above 0."""
    import math

    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"{text}: must be a finite number of seconds above 0")
    return v


def run_script(name: str, func, *args) -> int:
    """``func(*args)`` for a script of ``scripts/``: refused input (TwinrotorInputError) is one
    line on standard error, ``name: message``, and exit 2; otherwise func's status."""
    try:
        return int(func(*args) or 0)
    except TwinrotorInputError as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 2


def base_config(args):
    """The configuration of ``--config``, ``--plant`` and ``--rig`` (in that order), before
    ``--set``."""
    import dataclasses

    from twinrotor.model import load_plant
    from twinrotor.params import Config

    config = Config.resolve(args.config) if getattr(args, "config", None) else Config()
    if getattr(args, "plant", None):
        config = dataclasses.replace(config, plant=load_plant(args.plant))
    if getattr(args, "rig", None):
        config = config.with_rig(args.rig)
    return config


def spread_needs_draws(spread, draws):
    """``--spread`` without Monte-Carlo draws would be ignored: refused instead."""
    if spread and not draws:
        raise TwinrotorInputError(f"--spread {spread[0]} needs --draws N > 0 (the spread is that "
                                  "of the Monte-Carlo plants; without draws there are none)")


def split_pair(text, what):
    """``"FIELD=FRACTION"`` as ``(field, float)``; anything else is refused naming ``what``."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise TwinrotorInputError(f"{what} {text!r}: expected FIELD=FRACTION")
    try:
        return key.strip(), float(value)
    except ValueError:
        raise TwinrotorInputError(f"{what} {text!r}: {value!r} is not a number") from None


def split(text):
    """A comma-separated list without empty items or surrounding spaces."""
    return [t.strip() for t in text.split(",") if t.strip()]


def out_file(path, flag, force=False, suffixes=None, args=None):
    """The single output file ``path`` of the option ``flag``, checked before any work
    (:func:`twinrotor.outdir.check_file`: a file twinrotor did not write is refused unless
    ``force``; a link, a directory or one of the command's inputs (:func:`input_paths` of
    ``args``) always). Write it with :func:`twinrotor.outdir.write_file`."""
    from twinrotor.outdir import check_file

    return check_file(path, flag, force, suffixes, input_paths(args))


def input_paths(args) -> tuple:
    """The files a command reads, from its arguments (configuration, plant, controller and
    plug-in files, disturbance, reference and log files): none of them is ever an output."""
    if args is None:
        return ()
    out = []
    for name in ("config", "plant", "controller", "disturbance_file", "reference_file", "file",
                 "run", "validate", "plugin", "logs"):
        v = getattr(args, name, None)
        for item in (v if isinstance(v, (list, tuple)) else [v]):
            if isinstance(item, str) and item:
                out.extend(split(item) if name == "controller" else [item])
    return tuple(Path(p) for p in out if Path(p).is_file())


def protocol_args(p):
    """The arguments of the tuning protocol (:class:`twinrotor.engines.tune.Protocol`): the
    measurement chain and the robustness bounds, shared by ``tune`` and ``compare``."""
    from twinrotor.engines.tune import MAX_MS, MAX_NOISE_GAIN, MIN_DISK_MARGIN

    p.add_argument("--ideal-sensors", action="store_true",
                   help="no common measurement chain: the configuration's own sensors (the "
                        "defaults' exact angles and rates, the paper's idealisation) instead "
                        "of the rig's encoders and one 20 Hz rate filter for every scheme")
    p.add_argument("--max-ms", default=None, metavar="MS",
                   help=f"largest peak sensitivity of either loop (default {MAX_MS:g}; 'inf': none)")
    p.add_argument("--min-disk-margin", default=None, metavar="ALPHA",
                   help=f"smallest balanced disk margin of either loop (default "
                        f"{MIN_DISK_MARGIN:g}; 0: none)")
    p.add_argument("--max-noise-gain", default=None, metavar="V/RAD",
                   help=f"largest noise-to-control gain ||K S||inf, V/rad (default "
                        f"{MAX_NOISE_GAIN:,.0f}; 'inf': none)")


def protocol_of(args):
    """The :class:`twinrotor.engines.tune.Protocol` of :func:`protocol_args`' arguments."""
    import math

    from twinrotor.engines.tune import MAX_MS, MAX_NOISE_GAIN, MIN_DISK_MARGIN, Protocol

    def bound(text, flag, default, none_at):
        if text is None:
            return default
        try:
            v = float(str(text).replace(",", "").replace("_", ""))  # 15,000 as the help writes it
        except ValueError:
            raise TwinrotorInputError(f"{flag} {text!r}: not a number "
                                      f"({'0' if none_at == 0 else 'inf'}: no bound)") from None
        if math.isnan(v):
            raise TwinrotorInputError(f"{flag} {text!r}: not a number")
        return None if v == none_at else v

    return Protocol(sensors=not args.ideal_sensors,
                    max_ms=bound(args.max_ms, "--max-ms", MAX_MS, math.inf),
                    min_disk_margin=bound(args.min_disk_margin, "--min-disk-margin",
                                          MIN_DISK_MARGIN, 0.0),
                    max_noise_gain=bound(args.max_noise_gain, "--max-noise-gain", MAX_NOISE_GAIN,
                                         math.inf))
