"""The user's private cache of compiled loops and simplified model expressions.

Location: ``$TWINROTOR_CACHE`` if set, else ``$XDG_CACHE_HOME/twinrotor`` or
``~/.cache/twinrotor``. What is in the cache runs inside this process (a shared library's
constructors run when it is loaded), so the cache must be the user's own:

- the directory must be owned by the user and writable by nobody else (no group or other write
  bit, not a symbolic link); otherwise the tool warns once and uses a private directory
  instead (the default location if that one is private, else a new temporary directory of mode
  0700), and never reads the unsafe one;
- entries are created 0700 (directories) and 0600 (files);
- every file read back is checked the same way (:func:`check_private`) and, by its user,
  against a content hash recorded when it was written (:mod:`twinrotor.codegen.build`).
"""

from __future__ import annotations

import functools
import os
import stat
import tempfile
import warnings
from pathlib import Path

__all__ = ["cache_dir", "check_private", "CacheWarning", "sha256_file", "write_private"]


class CacheWarning(UserWarning):
    """The configured cache could not be used safely; another (private) one is used."""


def _configured() -> Path:
    env = os.environ.get("TWINROTOR_CACHE")
    if env:
        return Path(env).expanduser()
    return _default()


def _default() -> Path:
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "twinrotor"


def check_private(path: Path, directory: bool | None = None) -> str | None:
    """Why ``path`` is not safe to trust (None if it is): it must exist, not be a symbolic link,
    be owned by this user and not be writable by group or others."""
    try:
        st = os.lstat(path)
    except OSError as exc:
        return f"cannot be inspected ({exc.strerror})"
    if stat.S_ISLNK(st.st_mode):
        return "is a symbolic link"
    if directory is True and not stat.S_ISDIR(st.st_mode):
        return "is not a directory"
    if directory is False and not stat.S_ISREG(st.st_mode):
        return "is not a regular file"
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        return f"is owned by another user (uid {st.st_uid})"
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return f"is writable by others (mode {stat.S_IMODE(st.st_mode):o})"
    return None


def _make_private(root: Path) -> str | None:
    """Create ``root`` (0700) if missing; why it cannot serve as a private cache, or None."""
    try:
        root.mkdir(parents=True, exist_ok=True, mode=0o700)
    except OSError as exc:
        return f"cannot be created ({exc.strerror})"
    return check_private(root, directory=True)


def cache_dir() -> Path:
    """The private build cache directory (created if needed; see the module docstring)."""
    return _resolve(str(_configured()))


@functools.lru_cache(maxsize=None)
def _resolve(configured: str) -> Path:
    root = Path(configured)
    why = _make_private(root)
    if why is None:
        return root
    fallback = _default()
    if fallback != root and _make_private(fallback) is None:
        chosen = fallback
    else:
        chosen = Path(tempfile.mkdtemp(prefix="twinrotor-cache-"))
    warnings.warn(f"cache directory {root} {why}: not used (code in a cache others can write would "
                  f"run in this process); using {chosen} instead", CacheWarning, stacklevel=3)
    return chosen


def write_private(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (a 0600 temporary file in the same directory, renamed)."""
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.chmod(tmp, 0o600)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def sha256_file(path: Path) -> str:
    """The SHA-256 (hex) of a file's bytes, read in blocks."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
