"""Output directories a command owns: it never overwrites a user's files, never follows a link.

Every command that writes a directory (``export-controller``, ``tune``, ``compare``,
``reproduce``, ``rig-study``, ``sweep``) claims it through :class:`OutputDir`, one rule for all:

- The directory is new, or empty, or carries the marker :data:`MARKER` naming this command and
  holds only files of the names this command writes (glob patterns relative to the directory,
  its temporary ``.tmp-*`` files included). Anything else is a *foreign* file: the directory is
  refused before anything is written (:class:`~twinrotor.errors.TwinrotorInputError`, one line
  naming the directory and the foreign file), unless ``force``. A directory another command
  marked is refused the same way.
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

__all__ = ["MARKER", "OutputDir", "atomic_path", "write_text", "write_bytes", "open_nofollow"]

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
            return  # a new directory
        except OSError as exc:
            raise TwinrotorInputError(f"--out {self.root}: cannot inspect it ({exc.strerror})") from None
        if stat.S_ISLNK(st.st_mode):
            raise TwinrotorInputError(f"--out {self.root} is a symbolic link: refused (links are "
                                      "never followed); give the directory itself")
        if not stat.S_ISDIR(st.st_mode):
            raise TwinrotorInputError(f"--out {self.root}: exists and is not a directory")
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
            if str(self.root.parent):
                self.root.parent.mkdir(parents=True, exist_ok=True)
            try:
                os.mkdir(self.root)  # the last component is never created through a link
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
