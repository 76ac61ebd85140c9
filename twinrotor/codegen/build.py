"""Compile generated C into a shared library, cached by a content hash, and load it back.

A build is named by the SHA-256 of everything that decides the binary: the C text, the compiler
identity (``cc --version``), the pinned flags, the CasADi version and the twinrotor version. It is
compiled in a temporary directory inside the cache and renamed into place, so concurrent
processes (threads, worker processes, Dask workers sharing a file system) never load half a
build; a finished build is reused as is.

Flags are pinned and contain no ``-march`` and ``-ffp-contract=off``: the compiled code then
computes the same bits as the CasADi virtual machine, whatever the CPU's FMA support.
``-fno-semantic-interposition`` lets the compiler inline CasADi's small helper functions
(``sq``, ``fabs``, ``sign``), which are global symbols of the library (about 25 % faster, same
bits).

The cache lives in ``$TWINROTOR_CACHE`` if set, else ``$XDG_CACHE_HOME/twinrotor`` or
``~/.cache/twinrotor``.
"""

from __future__ import annotations

import functools
import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import casadi as ca

import twinrotor
from twinrotor.cache import cache_dir

__all__ = ["CFLAGS", "compiler", "build_shared", "load_external", "NoCompilerWarning"]

#: Pinned compiler flags (bit-for-bit agreement with the CasADi VM; see module docstring).
CFLAGS = ("-O3", "-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math", "-std=c99",
          "-fno-strict-aliasing", "-fno-semantic-interposition", "-pthread")


class NoCompilerWarning(UserWarning):
    """No C compiler was found: the CasADi virtual machine is used instead (slower, same results)."""


@functools.lru_cache(maxsize=None)
def compiler() -> tuple[str, str] | None:
    """``(path, identity)`` of the C compiler (``$CC`` or ``cc``/``gcc``), or None if absent."""
    for name in ([os.environ["CC"]] if os.environ.get("CC") else []) + ["cc", "gcc", "clang"]:
        path = shutil.which(name)
        if path:
            try:
                ident = subprocess.run([path, "--version"], capture_output=True, text=True,
                                       timeout=30).stdout.splitlines()[0]
            except (OSError, subprocess.SubprocessError, IndexError):
                continue
            return path, ident
    return None


def build_shared(c_source: str, name: str, extra_sources: dict[str, str] | None = None,
                 extra_flags: tuple[str, ...] = ()) -> Path | None:
    """Compile ``c_source`` (plus ``extra_sources`` {filename: text}) into ``lib<name>.so``.

    Returns the library path, or None (with a :class:`NoCompilerWarning`) if no compiler exists.
    """
    cc = compiler()
    if cc is None:
        warnings.warn("no C compiler found (set CC or install gcc): falling back to the CasADi "
                      "virtual machine, which gives the same results more slowly",
                      NoCompilerWarning, stacklevel=2)
        return None
    flags = CFLAGS + tuple(extra_flags)
    h = hashlib.sha256()
    for part in (c_source, *(f"{k}\0{v}" for k, v in sorted((extra_sources or {}).items())),
                 cc[1], " ".join(flags), ca.__version__, twinrotor.__version__, name):
        h.update(part.encode())
        h.update(b"\0")
    key = h.hexdigest()[:24]
    root = cache_dir()
    final = root / f"{name}-{key}"
    lib = final / f"lib{name}.so"
    if lib.exists():
        return lib
    tmp = Path(tempfile.mkdtemp(prefix=f".build-{name}-", dir=root))
    try:
        src = tmp / f"{name}.c"
        src.write_text(c_source)
        for fname, text in (extra_sources or {}).items():
            (tmp / fname).write_text(text)
        c_files = [str(src)] + [str(tmp / f) for f in (extra_sources or {}) if f.endswith(".c")]
        proc = subprocess.run([cc[0], *flags, "-o", str(tmp / f"lib{name}.so"), *c_files, "-lm"],
                              capture_output=True, text=True, cwd=tmp)
        if proc.returncode != 0:
            raise RuntimeError(f"compiling {name} failed:\n{proc.stderr[-4000:]}")
        os.chmod(tmp, 0o755)  # mkdtemp makes 0700; the cache may be shared by workers
        try:
            os.rename(tmp, final)
        except OSError:
            if not lib.exists():  # lost the race to a half-finished rival: impossible by rename
                raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return lib


def load_external(name: str, lib: Path) -> ca.Function:
    """Load the generated Function ``name`` from the shared library ``lib``."""
    return ca.external(name, str(lib))
