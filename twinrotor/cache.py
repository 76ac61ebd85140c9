"""The user's private cache of compiled loops and simplified model expressions, held open as a
directory handle.

Location: ``$TWINROTOR_CACHE`` if set (a relative path is made absolute once, against the
working directory of the first use), else ``$XDG_CACHE_HOME/twinrotor`` (an empty or relative
``XDG_CACHE_HOME`` counts as unset, as the XDG rule says) or ``~/.cache/twinrotor``.

What is in the cache runs inside this process (a shared library's constructors run when it is
loaded), so the cache must be the user's own, and stay so while it is used:

- the root is opened once, component by component from ``/`` with ``O_DIRECTORY | O_NOFOLLOW``
  (missing components are created 0700). Every **ancestor** must be owned by the user or root and
  not writable by group or others unless it is sticky (``/tmp``); the root itself must be owned
  by the user, writable by nobody else, not a symbolic link, not inside the twinrotor package,
  and writable by the user. Every later operation is relative to that handle (``dir_fd=``), so
  renaming or exchanging a directory on the path afterwards changes nothing for this process;
- a cache that fails a check is not used: one :class:`CacheWarning` says why, and the cache is
  the first private one of the default location, ``$XDG_RUNTIME_DIR/twinrotor`` and
  ``<tmp>/twinrotor-cache-<uid>``, reused by later runs (a new temporary directory only if none of
  these passes);
- entries are created 0700 (directories) and 0600 (files); every file read back is opened
  relative to its verified directory with ``O_NOFOLLOW``, checked on the open descriptor
  (``fstat``: a regular file, the user's own, not writable by others) and, by its user, against a
  content hash recorded when it was written (:mod:`twinrotor.codegen.build`). A library is loaded
  from the very descriptor that was hashed (``/proc/self/fd/N``, :func:`hold_library`).
"""

from __future__ import annotations

import atexit
import functools
import hashlib
import os
import shutil
import stat
import tempfile
import warnings
from pathlib import Path

from twinrotor.outdir import why_not_ancestor, why_not_private

__all__ = ["Cache", "CacheWarning", "cache", "cache_dir", "hold_library", "library_origin",
           "read_record", "write_record", "sha256_fd", "sha256_file"]

_DIR_FLAGS = os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0)
_FILE_FLAGS = os.O_RDONLY | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0)


class CacheWarning(UserWarning):
    """The configured cache could not be used safely; another (private) one is used."""


class Cache:
    """The cache root, held open as a directory descriptor ``fd``; ``path`` is for messages."""

    def __init__(self, path: Path, fd: int):
        self.path, self.fd = path, fd

    # -- files directly in the root or in an entry (``dir_fd`` from :meth:`open_dir`) ----------
    def open_dir(self, name: str, dir_fd: int | None = None) -> int | None:
        """A descriptor of the private directory ``name`` (None if absent or not private)."""
        return self._open(name, _DIR_FLAGS, True, dir_fd)

    def open_file(self, name: str, dir_fd: int | None = None) -> int | None:
        """A read-only descriptor of the private regular file ``name`` (None if absent or not
        private: a link, another user's, writable by others)."""
        return self._open(name, _FILE_FLAGS, False, dir_fd)

    def _open(self, name, flags, directory, dir_fd):
        try:
            fd = os.open(name, flags, dir_fd=self.fd if dir_fd is None else dir_fd)
        except OSError:
            return None
        if why_not_private(os.fstat(fd), directory=directory):
            os.close(fd)
            return None
        return fd

    def read(self, name: str, dir_fd: int | None = None) -> bytes | None:
        """The bytes of the private file ``name`` (None if absent, not private or unreadable)."""
        fd = self.open_file(name, dir_fd)
        if fd is None:
            return None
        try:
            with os.fdopen(fd, "rb") as fh:
                return fh.read()
        except OSError:
            return None

    def write(self, name: str, data: bytes, dir_fd: int | None = None) -> None:
        """Write ``data`` to ``name`` atomically (a 0600 temporary file, renamed); OSError if the
        cache cannot be written."""
        d = self.fd if dir_fd is None else dir_fd
        tmp = f".tmp-{os.getpid()}-{os.urandom(6).hex()}"
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600, dir_fd=d)
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
            os.rename(tmp, name, src_dir_fd=d, dst_dir_fd=d)
        finally:
            try:
                os.unlink(tmp, dir_fd=d)
            except OSError:
                pass

    def make_private_dir(self, prefix: str) -> tuple[str, int]:
        """A new 0700 directory ``prefix<random>`` in the root: its name and a descriptor."""
        for _ in range(100):
            name = f"{prefix}{os.urandom(6).hex()}"
            try:
                os.mkdir(name, 0o700, dir_fd=self.fd)
            except FileExistsError:
                continue
            fd = self.open_dir(name)
            if fd is None:
                raise PermissionError(13, "the new build directory is not private", name)
            return name, fd
        raise FileExistsError(17, "no free temporary name", prefix)

    def rename(self, src: str, dst: str) -> None:
        """Rename the root's entry ``src`` to ``dst`` (atomic; fails if ``dst`` is a non-empty
        directory)."""
        os.rename(src, dst, src_dir_fd=self.fd, dst_dir_fd=self.fd)

    def remove(self, name: str) -> None:
        """Remove the root's entry ``name`` (a file or a directory tree), never following a link:
        moved out of the way atomically first, so nobody sees it half removed."""
        trash, tfd = self.make_private_dir(".trash-")
        os.close(tfd)
        try:
            os.rename(name, f"{trash}/entry", src_dir_fd=self.fd, dst_dir_fd=self.fd)
        except OSError:
            pass
        shutil.rmtree(trash, dir_fd=self.fd, ignore_errors=True)

    def exists(self, name: str) -> bool:
        """Whether the root holds an entry ``name`` (of any kind, links included)."""
        try:
            os.stat(name, dir_fd=self.fd, follow_symlinks=False)
            return True
        except OSError:
            return False


def cache() -> Cache:
    """The private cache, opened and checked once per configured location (module docstring)."""
    return _resolve(str(_configured()))


def cache_dir() -> Path:
    """The path of the private cache directory (for messages and listings: operations go through
    :func:`cache`)."""
    return cache().path


def hold_library(fd: int, origin: str) -> Path:
    """The path that loads the library open on ``fd``, the descriptor that was hashed:
    ``/proc/self/fd/N``. The descriptor stays open for the life of the process, so the number is
    never reused for another file while the library is loaded (the dynamic loader knows a
    library by its path); a file already held (the same device and inode) is not held twice."""
    st = os.fstat(fd)
    held = _BY_INODE.get((st.st_dev, st.st_ino))
    if held is not None:
        os.close(fd)
        fd = held
    _BY_INODE[(st.st_dev, st.st_ino)] = fd
    _HELD[fd] = origin
    return Path(f"/proc/self/fd/{fd}")


def library_origin(path) -> str:
    """Where a library returned by :func:`hold_library` came from (its cache path)."""
    p = str(path)
    if p.startswith("/proc/self/fd/"):
        return _HELD.get(int(p.rsplit("/", 1)[1]), p)
    return p


def read_record(kind: str, key: dict):
    """The value that :func:`write_record` stored for ``kind`` and ``key`` (a JSON-able dict of
    everything the value depends on), or None: the entry must be private, hold this very key
    (compared in full, not only its hash in the name) and the SHA-256 of its value."""
    import json

    raw = cache().read(_record_name(kind, key))
    if raw is None:
        return None
    try:
        rec = json.loads(raw)
        if not (isinstance(rec, dict) and rec.get("kind") == kind
                and _canonical(rec.get("key")) == _canonical(key) and "value" in rec):
            return None
        if hashlib.sha256(_canonical(rec["value"]).encode()).hexdigest() != rec.get("sha256"):
            return None
        return rec["value"]
    except (ValueError, TypeError, RecursionError):  # damaged or foreign: recomputed
        return None


def write_record(kind: str, key: dict, value) -> bool:
    """Store ``value`` (JSON-able) for :func:`read_record`, atomically; False (and nothing
    stored) if the cache cannot be written."""
    import json

    text = json.dumps({"kind": kind, "key": key, "value": value,
                       "sha256": hashlib.sha256(_canonical(value).encode()).hexdigest()},
                      sort_keys=True, allow_nan=False)
    try:
        cache().write(_record_name(kind, key), text.encode())
        return True
    except OSError:
        return False


def sha256_fd(fd: int) -> str:
    """The SHA-256 (hex) of the whole file open on ``fd`` (read with ``pread``: the offset stays)."""
    h = hashlib.sha256()
    off = 0
    while True:
        block = os.pread(fd, 1 << 20, off)
        if not block:
            return h.hexdigest()
        h.update(block)
        off += len(block)


def sha256_file(path: Path) -> str:
    """The SHA-256 (hex) of a file's bytes (:func:`sha256_fd` of the opened file)."""
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_CLOEXEC", 0))
    try:
        return sha256_fd(fd)
    finally:
        os.close(fd)


# ------------------------------------------------------------------------------------------------
_HELD: dict[int, str] = {}
_BY_INODE: dict[tuple[int, int], int] = {}
_ABSOLUTE: dict[str, Path] = {}


def _canonical(obj) -> str:
    import json

    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def _record_name(kind: str, key: dict) -> str:
    return f"record-{kind}-{hashlib.sha256(_canonical(key).encode()).hexdigest()[:24]}.json"


def _configured() -> Path:
    env = os.environ.get("TWINROTOR_CACHE")
    if env:
        # made absolute once: a later chdir (a build's, a user's) does not move the cache
        return _ABSOLUTE.setdefault(env, Path(os.path.abspath(Path(env).expanduser())))
    return _default()


def _default() -> Path:
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    base = Path(xdg) if xdg and os.path.isabs(xdg) else _home() / ".cache"
    return base / "twinrotor"


def _home() -> Path:
    """``$HOME`` if absolute, else the user's home from the password database (an empty or
    relative HOME would put the cache at / or under the working directory)."""
    home = os.environ.get("HOME", "")
    if home and os.path.isabs(home):
        return Path(home)
    try:
        import pwd

        return Path(pwd.getpwuid(os.getuid()).pw_dir)
    except (ImportError, KeyError, OSError):
        return Path(tempfile.gettempdir())


def _fallbacks() -> list[Path]:
    out = [_default()]
    run = os.environ.get("XDG_RUNTIME_DIR", "")
    if run and os.path.isabs(run):
        out.append(Path(run) / "twinrotor")
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    out.append(Path(tempfile.gettempdir()) / f"twinrotor-cache-{uid}")
    return out


def _open_root(root: Path) -> tuple[int | None, str | None]:
    """Open ``root`` (absolute) from ``/`` one component at a time (``O_NOFOLLOW``), creating
    missing components 0700 and checking each; the descriptor, or None and why not."""
    import twinrotor

    if os.path.islink(root):
        return None, f"{root} is a symbolic link"
    real = Path(os.path.realpath(root))
    package = Path(os.path.realpath(Path(twinrotor.__file__).parent))
    if real == package or package in real.parents:
        return None, f"{root} is inside the twinrotor package ({package})"
    fd = os.open("/", _DIR_FLAGS)
    here = Path("/")
    try:
        parts = real.parts[1:]
        for i, part in enumerate(parts):
            why = why_not_ancestor(os.fstat(fd))
            if why:
                return None, f"its ancestor {here} {why}"
            try:
                nfd = os.open(part, _DIR_FLAGS, dir_fd=fd)
            except FileNotFoundError:
                try:
                    os.mkdir(part, 0o700, dir_fd=fd)
                    nfd = os.open(part, _DIR_FLAGS, dir_fd=fd)
                except OSError as exc:
                    return None, f"{here / part} cannot be created ({exc.strerror})"
            except OSError as exc:
                return None, f"{here / part} cannot be opened ({exc.strerror})"
            os.close(fd)
            fd, here = nfd, here / part
        why = why_not_private(os.fstat(fd), directory=True)
        if why:
            return None, f"{root} {why}"
        if not _writable(fd):
            return None, f"{root} cannot be written (mode {stat.S_IMODE(os.fstat(fd).st_mode):o})"
        good, fd = fd, None
        return good, None
    finally:
        if fd is not None:
            os.close(fd)


def _writable(fd: int) -> bool:
    return os.access(".", os.W_OK | os.X_OK, dir_fd=fd)


@functools.lru_cache(maxsize=None)
def _resolve(configured: str) -> Cache:
    root = Path(configured)
    fd, why = _open_root(root)
    if fd is not None:
        return Cache(root, fd)
    skipped = []
    for alt in _fallbacks():
        if alt == root:
            continue
        afd, alt_why = _open_root(alt)
        if afd is not None:
            chosen = Cache(alt, afd)
            break
        skipped.append(alt_why)
    else:
        tmp = Path(tempfile.mkdtemp(prefix="twinrotor-cache-"))
        atexit.register(shutil.rmtree, tmp, True)
        afd, _ = _open_root(tmp)
        chosen = Cache(tmp, afd if afd is not None else os.open(tmp, _DIR_FLAGS))
        why += "; no private fallback either (" + "; ".join(skipped) + "), so builds last this run only"
    risk = (" (code in a cache others can change would run in this process)"
            if ("others" in why or "another user" in why or "link" in why) else "")
    warnings.warn(f"cache directory {root} not used: {why}{risk}; using {chosen.path} instead",
                  CacheWarning, stacklevel=3)
    return chosen
