"""The ``twinrotor`` command line: parse, call the library, write files.

Refused input (a bad parameter, file or value) prints one line on standard error and exits with
status 2, without a traceback.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from twinrotor.errors import TwinrotorInputError

__all__ = ["main", "derive_model_main"]


def main(argv=None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    return _run(args.func, args)


def derive_model_main(argv=None) -> int:
    """Entry point of the ``derive-model`` console script (same as ``twinrotor derive-model``)."""
    parser = argparse.ArgumentParser(prog="derive-model", description=_DERIVE_HELP)
    _derive_args(parser)
    return _run(_cmd_derive_model, parser.parse_args(argv))


def _run(func, args) -> int:
    try:
        return int(func(args) or 0)
    except TwinrotorInputError as exc:
        print(f"twinrotor: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("twinrotor: interrupted", file=sys.stderr)
        return 130


_DERIVE_HELP = ("Derive the helicopter model symbolically and write the equations (Markdown) and "
                "the generated C of heli_ode and heli_step into generated/.")


def _parser():
    parser = argparse.ArgumentParser(
        prog="twinrotor",
        description="Twin-rotor helicopter: symbolic model, PID and active force control, "
                    "generated C and fast sweeps.")
    sub = parser.add_subparsers(title="commands", metavar="COMMAND")
    p = sub.add_parser("derive-model", help="derive the model and write generated/",
                       description=_DERIVE_HELP)
    _derive_args(p)
    p.set_defaults(func=_cmd_derive_model)
    return parser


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
    if args.check:
        stale = check_generated(args.out)
        if stale:
            print(f"{args.out}/ is stale: {', '.join(stale)} differ from the derivation; "
                  "run `twinrotor derive-model`", file=sys.stderr)
            return 1
        print(f"{args.out}/ matches the derivation")
        return 0
    names = write_generated(args.out)
    print(f"wrote {', '.join(str(Path(args.out) / n) for n in names)}")
    if args.plant:
        J = plant.inertia(0.0)
        u = hover_voltages(plant, 0.0)
        print(f"plant {args.plant}: effective inertia at theta = 0 deg: pitch {J[0]:.6g} kg m^2, "
              f"yaw {J[1]:.6g} kg m^2; hover voltages u_theta = {u[0]:.4f} V, "
              f"u_psi = {u[1]:.4f} V")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
