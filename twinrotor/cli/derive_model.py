"""The ``twinrotor derive-model`` command: its arguments (:func:`add_parser`) and its run (:func:`run`)."""

from __future__ import annotations

import sys
from pathlib import Path

from twinrotor.errors import TwinrotorInputError

__all__ = ["add_parser", "add_arguments", "run", "HELP"]

HELP = ("Derive the helicopter model symbolically and write the equations (Markdown) and "
        "the generated C of heli_ode and heli_step into generated/.")


def add_parser(sub):
    """Add the ``derive-model`` command to the subparsers ``sub``."""
    p = sub.add_parser("derive-model", help="derive the model and write generated/",
                       description=HELP)
    add_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    """``twinrotor derive-model``: derive the model and write generated/; returns the exit
    status."""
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


def add_arguments(p):
    """The arguments of ``derive-model`` (also the ``derive-model`` console script's)."""
    p.add_argument("--out", default="generated", metavar="DIR",
                   help="directory of the generated files (default: ./generated)")
    p.add_argument("--check", action="store_true",
                   help="write nothing; exit 1 if DIR differs from what the code derives")
    p.add_argument("--plant", metavar="FILE",
                   help="plant TOML file: also print its effective inertias and hover voltages")
