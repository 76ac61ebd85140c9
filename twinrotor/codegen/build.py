"""Compile generated C into a shared library, cached by a content hash, and load it back.

A build is named by the SHA-256 of everything that decides the binary: the C text, the compiler
identity (``cc --version``), the pinned flags, the CasADi version and the twinrotor version. It is
compiled in a temporary directory inside the (private, :mod:`twinrotor.cache`) cache, its
library's SHA-256 is recorded in a manifest written after it, and the directory is renamed into
place, so concurrent processes (threads, worker processes, Dask workers sharing a file system)
never load half a build. A finished build is reused only after it is verified: its files are the
user's own and the library's hash equals its manifest's (a damaged entry is rebuilt).

Flags are pinned and contain ``-ffp-contract=off`` and no ``-march``: the compiled code then
computes the same bits as the CasADi virtual machine, whatever the CPU's FMA support. The loop's
lane step (:mod:`twinrotor.codegen.lanes`) adds the vector instruction sets this CPU has, named
one by one (``-mavx2 -mavx512f ...``, never ``-march=native``), so they are part of the key: a
cache shared with a machine without them never hands it their build.
``-fno-semantic-interposition`` lets the compiler inline CasADi's small helper functions
(``sq``, ``fabs``, ``sign``), which are global symbols of the library (about 25 % faster, same
bits).

The cache lives in ``$TWINROTOR_CACHE`` if set, else ``$XDG_CACHE_HOME/twinrotor`` or
``~/.cache/twinrotor`` (see :mod:`twinrotor.cache` for what makes it trusted).
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import casadi as ca

import twinrotor
from twinrotor.cache import cache_dir, check_private, sha256_file, write_private

__all__ = ["CFLAGS", "compiler", "build_key", "build_shared", "load_external",
           "NoCompilerWarning", "BuildFailedWarning"]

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


class BuildFailedWarning(UserWarning):
    """A library could not be built or stored: the CasADi VM is used instead (same results)."""


def build_key(c_source: str, name: str, extra_sources=None, extra_flags=(),
              libs=()) -> tuple[str, tuple]:
    """The content hash naming a build, and the flags, for :func:`build_shared`."""
    cc = compiler()
    flags = CFLAGS + tuple(extra_flags)
    libs = tuple(libs)
    h = hashlib.sha256()
    for part in (c_source, *(f"{k}\0{v}" for k, v in sorted((extra_sources or {}).items())),
                 cc[1] if cc else "", " ".join(flags + libs), ca.__version__, twinrotor.__version__, name):
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()[:24], flags


def build_shared(c_source: str, name: str, extra_sources: dict[str, str] | None = None,
                 extra_flags: tuple[str, ...] = (), libs: tuple[str, ...] = ()) -> Path | None:
    """Compile ``c_source`` (plus ``extra_sources`` {filename: text}) into ``lib<name>.so``, or
    reuse a verified build from the cache.

    A cached entry is used only if its directory, library and manifest are the user's own and not
    writable by others, and the library's SHA-256 equals the one its manifest recorded when it was
    built; any other entry (truncated, half-written, without its library, foreign) is removed and
    rebuilt. ``libs`` are linked after the sources (``-lmvec``).
    Returns the library path, or None with one warning (:class:`NoCompilerWarning`,
    :class:`BuildFailedWarning`) when there is no compiler, the compiler fails or the cache
    cannot be written: the caller then uses the CasADi VM.
    """
    cc = compiler()
    if cc is None:
        warnings.warn("no C compiler found (set CC or install gcc): falling back to the CasADi "
                      "virtual machine, which gives the same results more slowly",
                      NoCompilerWarning, stacklevel=2)
        return None
    key, flags = build_key(c_source, name, extra_sources, extra_flags, libs)
    root = cache_dir()
    final = root / f"{name}-{key}"
    lib = final / f"lib{name}.so"
    if _verified(final, lib, key):
        return lib
    try:
        if os.path.lexists(final):
            _discard(final, root)
        tmp = Path(tempfile.mkdtemp(prefix=f".build-{name}-", dir=root))
    except OSError as exc:
        warnings.warn(f"the build cache {root} cannot be written ({exc.strerror}): falling back to "
                      "the CasADi virtual machine (same results, slower)", BuildFailedWarning,
                      stacklevel=2)
        return None
    try:
        src = tmp / f"{name}.c"
        src.write_text(c_source)
        for fname, text in (extra_sources or {}).items():
            (tmp / fname).write_text(text)
        c_files = [str(src)] + [str(tmp / f) for f in (extra_sources or {}) if f.endswith(".c")]
        try:
            proc = subprocess.run([cc[0], *flags, "-o", str(tmp / f"lib{name}.so"), *c_files, *libs, "-lm"],
                                  capture_output=True, text=True, cwd=tmp, timeout=600)
        except (OSError, subprocess.SubprocessError) as exc:
            proc = None
            err = str(exc)
        if proc is None or proc.returncode != 0:
            err = err if proc is None else (proc.stderr.strip().splitlines() or ["?"])[-1]
            warnings.warn(f"compiling {name} with {cc[0]} failed ({err[:300]}): falling back to the "
                          "CasADi virtual machine (same results, slower)", BuildFailedWarning,
                          stacklevel=2)
            return None
        built = tmp / f"lib{name}.so"
        os.chmod(built, 0o600)
        for f in tmp.iterdir():
            if f != built:
                f.unlink()
        manifest = {"name": name, "key": key, "library": built.name, "sha256": sha256_file(built),
                    "compiler": cc[1], "flags": list(flags)}
        write_private(tmp / "manifest.json", json.dumps(manifest, indent=1).encode())
        try:
            os.rename(tmp, final)  # the entry appears whole, or not at all
        except OSError:
            if not _verified(final, lib, key):  # a rival's entry must pass the same checks
                raise
    except OSError as exc:
        warnings.warn(f"the build cache {root} cannot be written ({exc.strerror}): falling back to "
                      "the CasADi virtual machine (same results, slower)", BuildFailedWarning,
                      stacklevel=2)
        return None
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return lib


def _verified(entry: Path, lib: Path, key: str) -> bool:
    """Whether a cache entry is complete, the user's own, and its library matches its manifest."""
    manifest = entry / "manifest.json"
    if any(check_private(p, d) for p, d in ((entry, True), (manifest, False), (lib, False))):
        return False
    try:
        m = json.loads(manifest.read_text())
        return (isinstance(m, dict) and m.get("key") == key and m.get("library") == lib.name
                and m.get("sha256") == sha256_file(lib))
    except (OSError, ValueError, UnicodeDecodeError):
        return False


def _discard(entry: Path, root: Path) -> None:
    """Move a damaged entry out of the way (atomically), then delete it."""
    trash = Path(tempfile.mkdtemp(prefix=".trash-", dir=root))
    os.rename(entry, trash / "entry")
    shutil.rmtree(trash, ignore_errors=True)


def load_external(name: str, lib: Path) -> ca.Function:
    """Load the generated Function ``name`` from the shared library ``lib``."""
    return ca.external(name, str(lib))
