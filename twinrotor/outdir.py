"""Output directories a command owns: it never overwrites a user's files, never follows a link.

Every command that writes a directory (``export-controller``, ``tune``, ``compare``,
``reproduce``, ``rig-study``, ``sweep``) claims it through :class:`OutputDir`, one rule for all:

- The directory is new, or empty, or carries the marker :data:`MARKER` naming this command and
  holds only files of the names this command writes (glob patterns relative to the directory,
  its temporary ``.tmp-*`` files included). Anything else is a *foreign* file: the directory is
  refused before anything is written (:class:`~twinrotor.errors.TwinrotorInputError`, one line
  naming the directory and the foreign file), unless ``force``. A directory another command
  marked is refused the same way.
- The directory must be the user's own and writable by nobody else, and every ancestor owned by
  the user or root and not writable by others unless sticky (:func:`unsafe_chain`, the cache's
  rule): otherwise another local user could swap a link into it mid-run, below the checks.
- Symbolic links are refused, never followed, even with ``force``: the directory itself, or any
  file, directory or ``.lock`` below it (a dangling link included, so nothing is created through
  it).
- :meth:`OutputDir.create` makes the directory (its last component never through a link) and
  writes the marker; :func:`write_text`, :func:`write_bytes` and :func:`atomic_path` replace a
  file by renaming a temporary file over it, so a link put in its place later is replaced, not
  followed, and no half-written file is left under the real name.

The marker holds only the command's name, so a rerun writes the same bytes.
"""

from __future__ import annotations

import contextlib
import fnmatch
import json
import os
import stat
import tempfile
from pathlib import Path, PurePosixPath

from twinrotor.errors import TwinrotorInputError

__all__ = ["MARKER", "OutputDir", "atomic_path", "write_text", "write_bytes", "open_nofollow",
           "unsafe_chain", "why_not_ancestor", "why_not_private"]

#: The file that marks a directory as a command's output: ``{"twinrotor_output": 1, "command": ...}``.
MARKER = ".twinrotor.json"


class OutputDir:
    """The output directory ``root`` of the command ``command``, which writes files matching
    ``files`` (glob patterns such as ``"report.md"``, ``"figures/*.png"``; ``*`` stays within a
    directory).

    :meth:`check` refuses a directory the command may not write (module docstring) and writes
    nothing; :meth:`create` checks again, then makes the directory and writes the marker.
    """

    def __init__(self, root, command: str, files, force: bool = False):
        self.root = Path(root)
        self.command = str(command)
        self.files = tuple(str(f) for f in files)
        self.force = bool(force)

    def owns(self, rel: str, is_dir: bool = False) -> bool:
        """Whether the entry ``rel`` (a path relative to the directory, with ``/``) is of a name
        this command writes: a file matching a pattern, a temporary ``.tmp-*`` file beside one,
        or a directory that holds such files."""
        parts = PurePosixPath(rel).parts
        if rel == MARKER:
            return not is_dir
        if is_dir:
            return any(PurePosixPath(f).parts[:len(parts)] == parts and len(PurePosixPath(f).parts) > len(parts)
                       for f in self.files)
        for f in self.files:
            fp = PurePosixPath(f).parts
            if len(fp) == len(parts) and all(fnmatch.fnmatchcase(a, b) for a, b in zip(parts, fp)):
                return True
            if len(fp) == len(parts) and parts[-1].startswith(".tmp-") and fp[:-1] == parts[:-1]:
                return True
        return False

    def check(self) -> None:
        """Refuse (one line, exit 2 at the command line) unless the command may write the
        directory; writes nothing."""
        try:
            st = os.lstat(self.root)
        except FileNotFoundError:
            why = unsafe_chain(self.root)
            if why:
                raise TwinrotorInputError(f"--out {self.root}: {why}, so another user could "
                                          "redirect what is written there; use a directory only "
                                          "you can write") from None
            return  # a new directory
        except OSError as exc:
            raise TwinrotorInputError(f"--out {self.root}: cannot inspect it ({exc.strerror})") from None
        if stat.S_ISLNK(st.st_mode):
            raise TwinrotorInputError(f"--out {self.root} is a symbolic link: refused (links are "
                                      "never followed); give the directory itself")
        if not stat.S_ISDIR(st.st_mode):
            raise TwinrotorInputError(f"--out {self.root}: exists and is not a directory")
        why = unsafe_chain(self.root)
        if why:
            raise TwinrotorInputError(f"--out {self.root}: {why}, so another user could redirect "
                                      "what is written there; use a directory only you can write")
        entries = self._entries()
        links = [rel for rel, kind in entries if kind == "link"]
        if links:
            raise TwinrotorInputError(f"{self.root} holds the symbolic link {links[0]}: refused (links "
                                      "are never followed); remove it or use another --out")
        marked = self._marker(entries)
        if self.force:
            return
        if marked is not None and marked != self.command:
            raise TwinrotorInputError(f"{self.root} is the output of `twinrotor {marked}`, not of "
                                      f"`twinrotor {self.command}`; nothing written: use another "
                                      "--out, or --force to write there anyway")
        foreign = sorted(rel for rel, kind in entries
                         if marked is None and rel != MARKER or kind == "other"
                         or not self.owns(rel, kind == "dir"))
        if foreign:
            more = f" and {len(foreign) - 1} more" if len(foreign) > 1 else ""
            raise TwinrotorInputError(
                f"{self.root} holds files that no twinrotor {self.command} wrote ({foreign[0]}{more}); "
                "nothing written: use an empty or new --out, or --force to write there anyway")

    def create(self) -> Path:
        """Check again, make the directory (parents as needed) and write the marker; returns the
        directory's path."""
        self.check()
        try:
            missing = [p for p in (self.root, *self.root.parents) if not os.path.lexists(p)]
            for p in reversed(missing[1:]):
                try:
                    os.mkdir(p, 0o755)  # never group-writable, whatever the umask
                except FileExistsError:
                    pass
            try:
                os.mkdir(self.root, 0o755)  # the last component is never created through a link
            except FileExistsError:
                pass
            self.check()  # what exists now (a link put there since is refused here)
            if not os.access(self.root, os.W_OK):
                raise TwinrotorInputError(f"--out {self.root}: the directory is not writable")
            write_text(self.root / MARKER,
                       json.dumps({"twinrotor_output": 1, "command": self.command}) + "\n")
        except OSError as exc:
            raise TwinrotorInputError(f"cannot create output directory {self.root}: "
                                      f"{exc.strerror or exc}") from None
        return self.root

    # ------------------------------------------------------------------------------------------
    def _entries(self):
        """Every entry below the directory as (relative path, "file" | "dir" | "link" | "other"),
        links not followed."""
        out, stack = [], [(self.root, "")]
        while stack:
            d, prefix = stack.pop()
            try:
                with os.scandir(d) as it:
                    items = list(it)
            except OSError as exc:
                raise TwinrotorInputError(f"--out {self.root}: cannot read {d} ({exc.strerror})") from None
            for e in items:
                rel = prefix + e.name
                if e.is_symlink():
                    kind = "link"
                elif e.is_dir(follow_symlinks=False):
                    kind = "dir"
                    stack.append((Path(e.path), rel + "/"))
                elif e.is_file(follow_symlinks=False):
                    kind = "file"
                else:
                    kind = "other"
                out.append((rel, kind))
        return out

    def _marker(self, entries):
        """The command the marker names (None: no marker, or not one)."""
        if (MARKER, "file") not in entries:
            return None
        try:
            data = json.loads((self.root / MARKER).read_text())
        except (OSError, ValueError, UnicodeDecodeError):
            return None
        if isinstance(data, dict) and data.get("twinrotor_output") == 1:
            return str(data.get("command"))
        return None


@contextlib.contextmanager
def atomic_path(path):
    """A temporary file's path beside ``path``; on a clean exit it is renamed over ``path``
    (mode 0644), else removed. The rename replaces a link at ``path``; it never follows one."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; outputs are for everyone who can read DIR
        os.replace(tmp, path)
    finally:
        if os.path.lexists(tmp):
            os.unlink(tmp)


def write_bytes(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (:func:`atomic_path`); returns the path."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)
    return Path(path)


def write_text(path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (:func:`atomic_path`); returns the path."""
    return write_bytes(path, text.encode("utf-8"))


def why_not_private(st: os.stat_result, directory: bool | None) -> str | None:
    """Why the file or directory of ``st`` (an ``lstat``/``fstat``) is not the user's own: a
    link, not of the kind asked, another user's, writable by group or others; None if it is."""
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


def why_not_ancestor(st: os.stat_result) -> str | None:
    """Why a directory of ``st`` cannot hold the user's private files: owned by another user than
    the user or root, or writable by group or others without the sticky bit; None if it can."""
    if hasattr(os, "getuid") and st.st_uid not in (os.getuid(), 0):
        return f"is owned by another user (uid {st.st_uid})"
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH) and not st.st_mode & stat.S_ISVTX:
        return f"is writable by others and not sticky (mode {stat.S_IMODE(st.st_mode):o})"
    return None


def unsafe_chain(path) -> str | None:
    """Why another local user could change what ``path`` names: the directory itself (if it
    exists) must pass :func:`why_not_private`, every existing ancestor of its real path
    :func:`why_not_ancestor`; None if they do."""
    path = Path(os.path.abspath(path))
    try:
        st = os.lstat(path)
        why = why_not_private(st, True) if not stat.S_ISLNK(st.st_mode) else None
        if why:
            return f"it {why}"
    except FileNotFoundError:
        pass
    except OSError as exc:
        return f"it cannot be inspected ({exc.strerror})"
    real = Path(os.path.realpath(path))
    for anc in real.parents:
        try:
            st = os.stat(anc)
        except FileNotFoundError:
            continue
        except OSError as exc:
            return f"its ancestor {anc} cannot be inspected ({exc.strerror})"
        why = why_not_ancestor(st)
        if why:
            return f"its ancestor {anc} {why}"
    return None


def open_nofollow(path, flags: int = os.O_RDWR | os.O_CREAT, mode: int = 0o644) -> int:
    """A file descriptor of ``path`` opened without following a link at its last component
    (a link, dangling or not, raises a TwinrotorInputError and creates nothing)."""
    try:
        return os.open(path, flags | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0), mode)
    except OSError as exc:
        if os.path.islink(path):
            raise TwinrotorInputError(f"{path} is a symbolic link: refused (links are never "
                                      "followed); remove it") from None
        raise
