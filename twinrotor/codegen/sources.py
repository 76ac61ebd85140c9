"""C sources generated from the symbolic model, as committed in ``generated/``.

:func:`model_sources` returns the C file and header of ``heli_ode`` and ``heli_step``;
:func:`generated_files` adds the readable equations. ``twinrotor derive-model`` writes them and
``derive-model --check`` compares them with what is on disk.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import casadi as ca

from twinrotor.model import derive

__all__ = ["generate_c", "model_sources", "generated_files", "write_generated", "check_generated"]


def generate_c(functions, basename: str, with_header: bool = True,
               options=None) -> dict[str, str]:
    """Generate C for ``functions`` into ``{basename}.c`` (and ``.h``); returns {filename: text}.
    ``options``: more options of CasADi's ``CodeGenerator`` (``{"casadi_real": "float"}``)."""
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{basename}.c", {"with_header": with_header, **(options or {})})
        for f in functions:
            cg.add(f)
        cg.generate(str(tmp) + "/")
        return {p.name: p.read_text() for p in sorted(Path(tmp).iterdir())}


def model_sources() -> dict[str, str]:
    """``heli_model.c`` and ``heli_model.h``: ``heli_ode`` and ``heli_step``."""
    return generate_c([derive.derive_dynamics(), derive.rk4_step()], "heli_model")


def generated_files() -> dict[str, str]:
    """Every file of ``generated/`` by name."""
    from twinrotor.model.equations import equations_markdown

    files = dict(model_sources())
    files["equations.md"] = equations_markdown()
    return files


def write_generated(directory) -> list[str]:
    """Write :func:`generated_files` into ``directory``; returns the names written."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    files = generated_files()
    from twinrotor.outdir import write_text

    for name, text in files.items():
        write_text(directory / name, text)  # atomically
    return sorted(files)


def check_generated(directory) -> list[str]:
    """Names of the files in ``directory`` that differ from (or miss) what the code derives."""
    directory = Path(directory)
    stale = []
    for name, text in generated_files().items():
        path = directory / name
        if not path.exists() or path.read_text() != text:
            stale.append(name)
    return stale
