"""Compile generated C into a shared library, cached by a content hash, and load it back.

A build is named by the SHA-256 of everything that decides the binary: the C text, the compiler
identity (``cc --version``), the pinned flags, the CasADi version and the twinrotor version. It is
compiled in a private temporary directory inside the (private, :mod:`twinrotor.cache`) cache,
reached only through the cache's directory handle; its library's SHA-256 is recorded in a
manifest written after it, and the directory is renamed into place, so concurrent processes
(threads, worker processes, Dask workers sharing a file system) never load half a build. A build,
new or reused, is loaded only after it is verified from the descriptor that is loaded: its files
are the user's own and the library's hash equals its manifest's (a damaged entry is rebuilt).

Flags are pinned and contain ``-ffp-contract=off`` and no ``-march``: the compiled code then
computes the same bits as the CasADi virtual machine, whatever the CPU's FMA support. The loop's
lane step (:mod:`twinrotor.codegen.lanes`) adds the vector instruction sets this CPU has, named
one by one (``-mavx2 -mavx512f ...``, never ``-march=native``), so they are part of the key: a
cache shared with a machine without them never hands it their build.
``-fno-semantic-interposition`` lets the compiler inline CasADi's small helper functions
(``sq``, ``fabs``, ``sign``), which are global symbols of the library (about 25 % faster, same
bits).

The cache lives in ``$TWINROTOR_CACHE`` if set, else ``$XDG_CACHE_HOME/twinrotor`` or
``~/.cache/twinrotor`` (see :mod:`twinrotor.cache` for what makes it trusted). Libraries are
loaded with ``ctypes`` from the verified descriptor (``/proc/self/fd/N``); ``casadi.external``
is not used, since it opens a library by a name that ends in ``.so``.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import shutil
import subprocess
import warnings
from pathlib import Path

import casadi as ca

import twinrotor
from twinrotor.cache import cache, hold_library, sha256_fd

__all__ = ["CFLAGS", "compiler", "build_key", "build_shared", "load_shared",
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
    reuse a verified build from the cache; the returned path loads the verified file itself.

    Everything goes through the cache's directory handle (:class:`twinrotor.cache.Cache`): the
    build runs in a private temporary directory under it, which the compiler reaches as
    ``/proc/self/fd/N`` (inherited), never by a name another user could redirect. After the
    build, and for a reused entry, the library is opened relative to its verified entry,
    checked (the user's own, not writable by others), hashed from that descriptor and compared
    with its manifest; the returned ``/proc/self/fd/N`` (:func:`twinrotor.cache.hold_library`)
    loads that same descriptor. Any other entry (truncated, half-written, without its library,
    foreign) is removed and rebuilt. ``libs`` are linked after the sources (``-lmvec``).
    Returns None with one warning (:class:`NoCompilerWarning`, :class:`BuildFailedWarning`) when
    there is no compiler, the compiler fails or the cache cannot be written: the caller then
    uses the CasADi VM.
    """
    cc = compiler()
    if cc is None:
        warnings.warn("no C compiler found (set CC or install gcc): falling back to the CasADi "
                      "virtual machine, which gives the same results more slowly",
                      NoCompilerWarning, stacklevel=2)
        return None
    key, flags = build_key(c_source, name, extra_sources, extra_flags, libs)
    store = cache()
    entry, libname = f"{name}-{key}", f"lib{name}.so"
    fd = _open_verified(store, entry, libname, key)
    if fd is not None:
        return hold_library(fd, str(store.path / entry / libname))
    tmp = tfd = None
    try:
        if store.exists(entry):
            store.remove(entry)
        tmp, tfd = store.make_private_dir(f".build-{name}-")
        here = f"/proc/self/fd/{tfd}"
        sources = {f"{name}.c": c_source, **(extra_sources or {})}
        for fname, text in sources.items():
            store.write(fname, text.encode(), dir_fd=tfd)
        c_files = [f"{here}/{f}" for f in sources if f.endswith(".c")]
        err = None
        try:
            proc = _compile([cc[0], *flags, "-o", f"{here}/{libname}", *c_files, *libs, "-lm"],
                            tfd)
        except (OSError, subprocess.SubprocessError) as exc:
            proc, err = None, str(exc)
        if proc is None or proc.returncode != 0:
            err = err if proc is None else (proc.stderr.strip().splitlines() or ["?"])[-1]
            warnings.warn(f"compiling {name} with {cc[0]} failed ({err[:300]}): falling back to the "
                          "CasADi virtual machine (same results, slower)", BuildFailedWarning,
                          stacklevel=2)
            return None
        for fname in sources:
            os.unlink(fname, dir_fd=tfd)
        lfd = os.open(libname, os.O_RDONLY | os.O_NOFOLLOW, dir_fd=tfd)
        try:
            os.fchmod(lfd, 0o600)
            digest = sha256_fd(lfd)
        finally:
            os.close(lfd)
        manifest = {"name": name, "key": key, "library": libname, "sha256": digest,
                    "compiler": cc[1], "flags": list(flags)}
        store.write("manifest.json", json.dumps(manifest, indent=1).encode(), dir_fd=tfd)
        try:
            store.rename(tmp, entry)  # the entry appears whole, or not at all
            tmp = None
        except OSError:
            pass  # a rival's entry: it must pass the same checks below
    except OSError as exc:
        warnings.warn(f"the build cache {store.path} cannot be written ({exc.strerror}): falling "
                      "back to the CasADi virtual machine (same results, slower)",
                      BuildFailedWarning, stacklevel=2)
        return None
    finally:
        if tfd is not None:
            os.close(tfd)
        if tmp is not None:
            shutil.rmtree(tmp, dir_fd=store.fd, ignore_errors=True)
    fd = _open_verified(store, entry, libname, key)  # verified again, from the loaded descriptor
    if fd is None:
        warnings.warn(f"the library just built for {name} in {store.path} does not match its "
                      "manifest: not loaded; falling back to the CasADi virtual machine (same "
                      "results, slower)", BuildFailedWarning, stacklevel=2)
        return None
    return hold_library(fd, str(store.path / entry / libname))


def load_shared(name: str, key: str) -> Path | None:
    """The cache's build ``name`` with key ``key`` (:func:`build_key`), verified as
    :func:`build_shared` verifies a reused entry (its manifest names this key, its library's
    SHA-256 equals the manifest's, both the user's own); None if there is no such entry."""
    store = cache()
    entry, libname = f"{name}-{key}", f"lib{name}.so"
    fd = _open_verified(store, entry, libname, key)
    return None if fd is None else hold_library(fd, str(store.path / entry / libname))


def _compile(argv: list[str], dir_fd: int) -> subprocess.CompletedProcess:
    """Run the compiler with the build directory's descriptor inherited (the paths in ``argv``
    name it as ``/proc/self/fd/N``); a test double can stand in for it."""
    return subprocess.run(argv, capture_output=True, text=True, pass_fds=(dir_fd,),
                          cwd=f"/proc/self/fd/{dir_fd}", timeout=600)


def _open_verified(store, entry: str, libname: str, key: str) -> int | None:
    """A descriptor of the entry's library if the entry is complete, the user's own and the
    library's SHA-256 (read from that descriptor) equals its manifest's; else None."""
    efd = store.open_dir(entry)
    if efd is None:
        return None
    lfd = None
    try:
        raw = store.read("manifest.json", dir_fd=efd)
        m = json.loads(raw) if raw is not None else None
        if not (isinstance(m, dict) and m.get("key") == key and m.get("library") == libname):
            return None
        lfd = store.open_file(libname, dir_fd=efd)
        if lfd is not None and sha256_fd(lfd) == m.get("sha256"):
            good, lfd = lfd, None
            return good
        return None
    except (OSError, ValueError, UnicodeDecodeError, RecursionError):  # damaged: rebuilt
        return None
    finally:
        os.close(efd)
        if lfd is not None:
            os.close(lfd)
