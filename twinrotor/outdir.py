"""Outputs a command writes: whole or absent, never over a user's file, never through a link.

One mechanism for every output of every command: a directory it owns (:class:`OutputDir`) or a
single file (:func:`check_file` before the work, :func:`write_file` to write it). Both follow the
same rules; a refusal is one :class:`~twinrotor.errors.TwinrotorInputError` line (exit 2 at the
command line), given before any work and checked again just before writing.

**Whole or absent.** Every file is written to a temporary file ``.tmp-*`` in its own directory,
flushed to the disk (``fsync``), then renamed over its name, and the directory flushed
(:func:`atomic_path`): a reader sees the old file or the new one, never half of either; a full
disk or a kill leaves the earlier file byte for byte as it was (and no temporary file).

**Never over a user's file.**

- A directory is new, or empty, or carries the marker :data:`MARKER` naming this command and
  holds only files of the names this command writes (glob patterns relative to the directory,
  its temporary ``.tmp-*`` files and :data:`LOCK` included). Anything else is a *foreign* file:
  refused (one line naming the directory and the foreign file), unless ``force``. A directory
  another command marked is refused the same way.
- A single file is new, or carries the tool's signature (:data:`SIGNATURES`, by suffix): the CSV
  trailer (:mod:`twinrotor.trailer`), a PNG ``tEXt`` chunk, a GIF comment, an MP4 ``free`` box,
  a TOML file's first comment line ``# twinrotor``, a zip archive's (an FMU's) comment;
  :func:`write_file` adds it as it writes. An
  existing file without it is the user's: refused unless ``force``. An output that is one of the
  command's input files is refused, ``force`` or not.

**Never through a link, never where another user could redirect it.** Symbolic links are
refused, never followed, even with ``force``: the output itself, any file, directory or
``.lock`` below a directory (a dangling link included, so nothing is created through it). The
directory must be the user's own and writable by nobody else, and every ancestor (of a single
file: its directory too) owned by the user or root and not writable by others unless sticky
(:func:`unsafe_chain`, the cache's rule): otherwise another local user could swap a link into it
mid-run, below the checks. A directory or file that cannot be created or written there (a
read-only parent) is refused before the work.

**One writer at a time.** :meth:`OutputDir.create` takes an exclusive lock on ``DIR/.lock``
(``flock``; the holder writes its pid and command there) for as long as the command writes; a
second command into the same directory is refused in one line naming the holder's pid.
:meth:`OutputDir.close` (or the command line's boundary, :func:`release_locks`, after every
command) releases it and removes ``.lock``; a killed holder's lock is released by the system.

How a new output adopts the rules (``sil --log``, a plant server's log, an FMU)::

    from twinrotor.outdir import OutputDir, check_file, write_file

    path = check_file(args.out, "--out", args.force, suffixes=(".csv",))  # before the work
    ...                                                                  # the work
    write_file(path, data, flag="--out", force=args.force)   # bytes, str, or writer(tmp_path)

    owner = OutputDir(args.out, "my-command", ("log.csv", "figures/*.png"), args.force)
    owner.check()                          # before the work
    with owner:                            # create, mark, lock; released at the end
        write_text(owner.root / "log.csv", text)   # atomic; or atomic_path for a writer

A format not in :data:`SIGNATURES` is replaced only with ``force``; :func:`register_signature`
adds one (a check and a signer).
"""

from __future__ import annotations

import contextlib
import fnmatch
import json
import os
import stat
import tempfile
import time
import zlib
from pathlib import Path, PurePosixPath

from twinrotor.errors import TwinrotorInputError

__all__ = ["MARKER", "LOCK", "SIGNATURE", "SIGNATURES", "OutputDir", "check_file", "write_file",
           "is_signed", "register_signature", "release_locks", "atomic_path", "write_text",
           "write_bytes", "open_nofollow", "unsafe_chain", "why_not_ancestor", "why_not_private"]

#: The file that marks a directory as a command's output: ``{"twinrotor_output": 1, "command": ...}``.
MARKER = ".twinrotor.json"
#: The lock file of a directory being written (its holder's pid and command).
LOCK = ".lock"
#: The text by which the tool recognises a single file it wrote (module docstring).
SIGNATURE = "written by twinrotor"

#: The locks this process holds: ``{(st_dev, st_ino) of the lock file: OutputDir}``.
_HELD: dict = {}


class OutputDir:
    """The output directory ``root`` of the command ``command``, which writes files matching
    ``files`` (glob patterns such as ``"report.md"``, ``"figures/*.png"``; ``*`` stays within a
    directory).

    :meth:`check` refuses a directory the command may not write (module docstring) and writes
    nothing; :meth:`create` checks again, then makes the directory, takes its lock and writes
    the marker; :meth:`close` releases the lock. As a context manager it creates on entry and
    closes on exit.
    """

    def __init__(self, root, command: str, files, force: bool = False, flag: str = "--out"):
        self.root = Path(root)
        self.flag = str(flag)  # the option that named it, in every message
        self.command = str(command)
        self.files = tuple(str(f) for f in files)
        self.force = bool(force)
        self._fd = None
        self._made = []

    def __enter__(self) -> Path:
        return self.create()

    def __exit__(self, *exc) -> None:
        self.close()

    def owns(self, rel: str, is_dir: bool = False) -> bool:
        """Whether the entry ``rel`` (a path relative to the directory, with ``/``) is of a name
        this command writes: the marker, the lock, a file matching a pattern, a temporary
        ``.tmp-*`` file beside one, or a directory that holds such files."""
        parts = PurePosixPath(rel).parts
        if rel in (MARKER, LOCK):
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
                raise TwinrotorInputError(f"{self.flag} {self.root}: {why}, so another user could "
                                          "redirect what is written there; use a directory only "
                                          "you can write") from None
            anc = _existing_ancestor(self.root)
            if not os.path.isdir(anc) or not os.access(anc, os.W_OK | os.X_OK):
                raise TwinrotorInputError(f"{self.flag} {self.root}: cannot create it: {anc} is not a "
                                          "writable directory; use a directory you can write")
            return  # a new directory
        except OSError as exc:
            raise TwinrotorInputError(f"{self.flag} {self.root}: cannot inspect it ({exc.strerror})") from None
        if stat.S_ISLNK(st.st_mode):
            raise TwinrotorInputError(f"{self.flag} {self.root} is a symbolic link: refused (links are "
                                      "never followed); give the directory itself")
        if not stat.S_ISDIR(st.st_mode):
            raise TwinrotorInputError(f"{self.flag} {self.root}: exists and is not a directory")
        why = unsafe_chain(self.root)
        if why:
            raise TwinrotorInputError(f"{self.flag} {self.root}: {why}, so another user could redirect "
                                      "what is written there; use a directory only you can write")
        if not os.access(self.root, os.W_OK | os.X_OK):
            raise TwinrotorInputError(f"{self.flag} {self.root}: the directory is not writable")
        entries = self._entries()
        links = [rel for rel, kind in entries if kind == "link"]
        if links:
            raise TwinrotorInputError(f"{self.root} holds the symbolic link {links[0]}: refused (links "
                                      "are never followed); remove it or use another --out")
        self.check_lock()
        marked = self._marker(entries)
        if self.force:
            return
        if marked is not None and marked != self.command:
            raise TwinrotorInputError(f"{self.root} is the output of `twinrotor {marked}`, not of "
                                      f"`twinrotor {self.command}`; nothing written: use another "
                                      "--out, or --force to write there anyway")
        foreign = sorted(rel for rel, kind in entries
                         if marked is None and rel not in (MARKER, LOCK) or kind == "other"
                         or not self.owns(rel, kind == "dir"))
        if foreign:
            more = f" and {len(foreign) - 1} more" if len(foreign) > 1 else ""
            raise TwinrotorInputError(
                f"{self.root} holds files that no twinrotor {self.command} wrote ({foreign[0]}{more}); "
                "nothing written: use an empty or new --out, or --force to write there anyway")

    def check_lock(self) -> None:
        """Refuse the directory while another command holds its lock (its pid named); creates
        nothing (an existing regular ``.lock`` is opened read-only, a link left to
        :meth:`check`)."""
        path = self.root / LOCK
        try:
            fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK
                         | getattr(os, "O_CLOEXEC", 0))
        except OSError:
            return
        try:
            st = os.fstat(fd)
            if _HELD.get((st.st_dev, st.st_ino)) is self:
                return
            try:
                import fcntl
            except ImportError:  # pragma: no cover - not POSIX: no lock
                return
            try:
                fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except OSError:
                raise self._busy(fd) from None
        finally:
            os.close(fd)

    def create(self, lock: bool = True) -> Path:
        """Check again, make the directory (parents as needed), take its lock (``lock``) and
        write the marker; returns the directory's path."""
        self.check()
        try:
            missing = [p for p in (self.root, *self.root.parents) if not os.path.lexists(p)]
            for p in reversed(missing):
                try:
                    os.mkdir(p, 0o755)  # never group-writable, whatever the umask; the last
                    self._made.append(p)  # component is never created through a link
                except FileExistsError:
                    pass
            self.check()  # what exists now (a link put there since is refused here)
            if lock:
                self._lock()
                self.check()  # again, under the lock
            write_text(self.root / MARKER,
                       json.dumps({"twinrotor_output": 1, "command": self.command}) + "\n")
        except OSError as exc:
            self.close()
            raise TwinrotorInputError(f"cannot create output directory {self.root}: "
                                      f"{exc.strerror or exc}") from None
        except BaseException:
            self.close()
            raise
        return self.root

    def close(self) -> None:
        """Release the lock (and remove ``.lock``); nothing if none is held."""
        fd, self._fd = self._fd, None
        if fd is None:
            return
        try:
            st = os.fstat(fd)
            _HELD.pop((st.st_dev, st.st_ino), None)
            cur = os.lstat(self.root / LOCK)
            if (cur.st_dev, cur.st_ino) == (st.st_dev, st.st_ino):
                os.unlink(self.root / LOCK)  # under the lock: a rival that opened it retries
        except OSError:
            pass
        finally:
            os.close(fd)

    def discard(self) -> None:
        """Undo :meth:`create` when nothing was written: release the lock and remove the marker
        and the directories it made, if they hold nothing else."""
        self.close()
        if not self._made:
            return
        with contextlib.suppress(OSError):
            os.unlink(self.root / MARKER)
        for p in reversed(self._made):  # the deepest first
            with contextlib.suppress(OSError):
                os.rmdir(p)
        self._made = []

    # ------------------------------------------------------------------------------------------
    def _lock(self):
        """Take the exclusive lock on ``.lock`` (a link there is refused, never followed)."""
        try:
            import fcntl
        except ImportError:  # pragma: no cover - not POSIX: no lock
            return
        path = self.root / LOCK
        for attempt in range(60):
            fd = open_nofollow(path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                if attempt < 5:  # a rival's check holds a shared lock for an instant
                    os.close(fd)
                    time.sleep(0.02)
                    continue
                err = self._busy(fd)
                os.close(fd)
                raise err from None
            st = os.fstat(fd)
            try:
                cur = os.lstat(path)
            except FileNotFoundError:
                cur = None
            if cur is None or (cur.st_dev, cur.st_ino) != (st.st_dev, st.st_ino):
                os.close(fd)  # its holder removed it as it released it: take the new one
                continue
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()} {self.command}\n".encode())
            self._fd = fd
            _HELD[(st.st_dev, st.st_ino)] = self
            return
        raise TwinrotorInputError(f"cannot take the lock {path}: it keeps being replaced")

    def _busy(self, fd) -> TwinrotorInputError:
        try:
            text = os.pread(fd, 200, 0).decode("utf-8", "replace").split()
        except OSError:
            text = []
        pid = text[0] if text and text[0].isdigit() else "unknown"
        cmd = text[1] if len(text) > 1 and text[1].replace("-", "").isalpha() else "command"
        return TwinrotorInputError(
            f"another twinrotor {cmd} is running in {self.root} (pid {pid} holds "
            f"{self.root / LOCK}); nothing written: wait for it to finish or use another --out")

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
                raise TwinrotorInputError(f"{self.flag} {self.root}: cannot read {d} ({exc.strerror})") from None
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
            with open(self.root / MARKER, "rb") as fh:
                data = json.loads(fh.read(4096))
        except (OSError, ValueError, UnicodeDecodeError, RecursionError):
            return None
        if isinstance(data, dict) and data.get("twinrotor_output") == 1:
            return str(data.get("command"))
        return None


def release_locks() -> None:
    """Release every output directory's lock this process holds (the command line's boundary
    calls it after each command)."""
    for owner in list(_HELD.values()):
        owner.close()


# ------------------------------------------------------------------------------------------------
# single files
def check_file(path, flag: str = "--out", force: bool = False, suffixes=None, inputs=()) -> Path:
    """``path`` as a single output file that may be written (module docstring), else a
    TwinrotorInputError naming ``flag``: a suffix among ``suffixes`` (lower case, e.g.
    ``(".csv",)``), not a link, a directory or another kind of file, not one of ``inputs``
    (paths the command reads), the tool's own file if it exists (unless ``force``), in a
    directory only the user can redirect, which exists or can be created and can be written.
    Writes nothing."""
    p = Path(path)
    where = f"{flag} {p}"
    try:
        st = os.lstat(p)
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise TwinrotorInputError(f"{where}: cannot inspect it ({exc.strerror})") from None
    if st is not None:
        if stat.S_ISLNK(st.st_mode):
            raise TwinrotorInputError(f"{where} is a symbolic link: refused (links are never "
                                      "followed); give another name or remove the link")
        if stat.S_ISDIR(st.st_mode):
            raise TwinrotorInputError(f"{where} is a directory: give a file name"
                                      + (f" ending in {' or '.join(suffixes)}" if suffixes else ""))
        if not stat.S_ISREG(st.st_mode):
            raise TwinrotorInputError(f"{where}: exists and is not a regular file")
    if suffixes and p.suffix.lower() not in tuple(suffixes):
        raise TwinrotorInputError(f"{where}: the file name must end in {' or '.join(suffixes)}")
    if st is not None:
        for i in inputs or ():
            try:
                same = i is not None and os.path.samefile(p, i)
            except OSError:
                same = False
            if same:
                raise TwinrotorInputError(f"{where} is also an input of this command ({i}): an "
                                          "output never replaces an input; give another name")
    parent = p.parent if str(p.parent) else Path(".")
    why = _unsafe_parents(parent)
    if why:
        raise TwinrotorInputError(f"{where}: {why}, so another user could redirect what is "
                                  "written there; write into a directory only you can write")
    anc = _existing_ancestor(p) if st is None else parent
    if not os.path.isdir(anc):
        raise TwinrotorInputError(f"{where}: {anc} is not a directory")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise TwinrotorInputError(f"{where}: cannot write there ({anc} is not writable)")
    if st is not None and not force and not is_signed(p):
        raise TwinrotorInputError(f"{where} exists and twinrotor did not write it; nothing "
                                  "written: give another name, or --force to replace it")
    return p


def write_file(path, content, flag: str = "--out", force: bool = False, suffixes=None,
               inputs=()) -> Path:
    """Write the single output file ``path`` atomically under the rules of :func:`check_file`
    (checked again just before): ``content`` is bytes, text (UTF-8) or a callable that writes
    the temporary file whose path it is given (``lambda tmp: fig.savefig(tmp)``). The tool's
    signature is added (:data:`SIGNATURES`). A failure (a full disk) is one TwinrotorInputError
    line, and leaves the earlier file as it was. Returns the path."""
    p = check_file(path, flag, force, suffixes, inputs)
    existed = os.path.lexists(p)
    try:
        parent = p.parent if str(p.parent) else Path(".")
        for d in reversed([d for d in (parent, *parent.parents) if not os.path.lexists(d)]):
            with contextlib.suppress(FileExistsError):
                os.mkdir(d, 0o755)
        with atomic_path(p) as tmp:
            if callable(content):
                content(tmp)
            else:
                with open(tmp, "wb") as fh:
                    fh.write(content.encode("utf-8") if isinstance(content, str) else content)
            _sign(tmp, p.suffix.lower())
    except OSError as exc:
        kept = "the earlier file is kept as it was" if existed else "nothing written"
        raise TwinrotorInputError(f"{flag} {p}: cannot write it ({exc.strerror or exc}); {kept}") \
            from None
    return p


def is_signed(path) -> bool:
    """Whether the file ``path`` carries the tool's signature for its suffix (False for a format
    without one, or a file that cannot be read)."""
    entry = SIGNATURES.get(Path(path).suffix.lower())
    if entry is None:
        return False
    try:
        return bool(entry[0](Path(path)))
    except (OSError, ValueError):
        return False


def register_signature(suffix: str, check, sign) -> None:
    """Add the signature of a format: ``check(path) -> bool`` (reads little: a header, a tail),
    ``sign(path)`` (adds it to a file just written, in place)."""
    SIGNATURES[str(suffix).lower()] = (check, sign)


def _sign(tmp: Path, suffix: str) -> None:
    entry = SIGNATURES.get(suffix)
    if entry is not None and not entry[0](tmp):
        entry[1](tmp)


_SIG = SIGNATURE.encode()
_PNG = b"\x89PNG\r\n\x1a\n"
_PNG_TEXT = b"Comment\0" + _SIG


def _png_signed(p):
    with open(p, "rb") as fh:
        if fh.read(8) != _PNG:
            return False
        while True:
            head = fh.read(8)
            if len(head) < 8:
                return False
            n, kind = int.from_bytes(head[:4], "big"), head[4:]
            if kind == b"IEND":
                return False
            if kind == b"tEXt" and n == len(_PNG_TEXT):
                if fh.read(n) == _PNG_TEXT:
                    return True
                fh.seek(4, 1)
            else:
                fh.seek(n + 4, 1)


def _png_sign(p):
    """A tEXt chunk ``Comment`` before the IEND chunk."""
    with open(p, "r+b") as fh:
        fh.seek(-12, 2)
        iend = fh.read(12)
        if iend[4:8] != b"IEND":
            return
        fh.seek(-12, 2)
        fh.write(len(_PNG_TEXT).to_bytes(4, "big") + b"tEXt" + _PNG_TEXT
                 + zlib.crc32(b"tEXt" + _PNG_TEXT).to_bytes(4, "big") + iend)


_GIF_COMMENT = b"\x21\xfe" + bytes([len(_SIG)]) + _SIG + b"\x00"


def _gif_head(fh):
    """The bytes before a GIF's first block (its header, screen descriptor and colour table)."""
    head = fh.read(13)
    if len(head) < 13 or head[:3] != b"GIF":
        return None
    return 13 + (3 << ((head[10] & 7) + 1) if head[10] & 0x80 else 0)


def _gif_signed(p):
    """A comment extension with the signature among the extensions before the first image."""
    with open(p, "rb") as fh:
        pos = _gif_head(fh)
        if pos is None:
            return False
        fh.seek(pos)
        for _ in range(64):
            intro = fh.read(2)
            if len(intro) < 2 or intro[0] != 0x21:
                return False
            data = []
            while True:
                n = fh.read(1)
                if not n or n == b"\0":
                    break
                data.append(fh.read(n[0]))
            if intro[1] == 0xFE and b"".join(data) == _SIG:
                return True
    return False


def _gif_sign(p):
    """A comment extension after the header (where readers look), the file copied a block at a
    time into a temporary file beside it."""
    with open(p, "rb") as fh:
        pos = _gif_head(fh)
        if pos is None:
            return
        fh.seek(0)
        tmp = Path(str(p) + ".sig")
        with open(tmp, "wb") as out:
            out.write(fh.read(pos) + _GIF_COMMENT)
            for block in iter(lambda: fh.read(1 << 20), b""):
                out.write(block)
    os.replace(tmp, p)


_FREE = (8 + len(_SIG)).to_bytes(4, "big") + b"free" + _SIG


def _mp4_signed(p):
    size = os.path.getsize(p)
    with open(p, "rb") as fh:
        pos = 0
        while pos + 8 <= size:
            fh.seek(pos)
            head = fh.read(16)
            n, kind = int.from_bytes(head[:4], "big"), head[4:8]
            if n == 1:
                n = int.from_bytes(head[8:16], "big")
            elif n == 0:
                n = size - pos
            if n < 8:
                return False
            if kind == b"free" and n == len(_FREE):
                fh.seek(pos)
                if fh.read(n) == _FREE:
                    return True
            pos += n
    return False


def _mp4_sign(p):
    """A top-level ``free`` box (ignored by players) at the end."""
    with open(p, "ab") as fh:
        fh.write(_FREE)


def _toml_signed(p):
    with open(p, "rb") as fh:
        return fh.read(12) in (b"# twinrotor ", b"# twinrotor:")


def _toml_sign(p):
    data = Path(p).read_bytes()
    Path(p).write_bytes(b"# twinrotor: " + _SIG + b"\n" + data)


def _zip_signed(p):
    size = os.path.getsize(p)
    with open(p, "rb") as fh:
        fh.seek(max(size - 22 - len(_SIG), 0))
        tail = fh.read()
    i = tail.rfind(b"PK\x05\x06")
    return i >= 0 and tail[i + 20:i + 22] == len(_SIG).to_bytes(2, "little") \
        and tail[i + 22:] == _SIG


def _zip_sign(p):
    """The archive's comment (the end of its central directory), when it has none."""
    with open(p, "r+b") as fh:
        fh.seek(-22, 2)
        eocd = fh.read(22)
        if eocd[:4] != b"PK\x05\x06" or eocd[20:22] != b"\0\0":
            return
        fh.seek(-2, 2)
        fh.write(len(_SIG).to_bytes(2, "little") + _SIG)


def _csv_signed(p):
    from twinrotor.trailer import read_trailer

    return read_trailer(p) is not None


def _csv_sign(p):
    from twinrotor.trailer import append_trailer

    append_trailer(p)


#: ``{suffix: (check, sign)}``: how the tool recognises and marks a single file it wrote.
SIGNATURES = {".csv": (_csv_signed, _csv_sign), ".png": (_png_signed, _png_sign),
              ".gif": (_gif_signed, _gif_sign), ".mp4": (_mp4_signed, _mp4_sign),
              ".toml": (_toml_signed, _toml_sign), ".fmu": (_zip_signed, _zip_sign),
              ".zip": (_zip_signed, _zip_sign)}


# ------------------------------------------------------------------------------------------------
@contextlib.contextmanager
def atomic_path(path):
    """A temporary file's path beside ``path``; on a clean exit it is flushed to the disk
    (``fsync``), renamed over ``path`` (mode 0644) and the directory flushed, else removed. The
    rename replaces a link at ``path``; it never follows one."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        fd = os.open(tmp, os.O_RDONLY | os.O_NOFOLLOW)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; outputs are for everyone who can read DIR
        os.replace(tmp, path)
        _fsync_dir(path.parent)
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


def _fsync_dir(d) -> None:
    try:
        fd = os.open(d if str(d) else ".", os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _existing_ancestor(path) -> Path:
    """The nearest existing ancestor of ``path`` (itself excluded)."""
    p = Path(os.path.abspath(path))
    for anc in p.parents:
        if os.path.lexists(anc):
            return anc
    return Path("/")


def _unsafe_parents(parent) -> str | None:
    """Why another user could change what a file in ``parent`` names: ``parent`` and each of
    its existing ancestors (real path) must pass :func:`why_not_ancestor`."""
    real = Path(os.path.realpath(parent))
    for d in (real, *real.parents):
        try:
            st = os.stat(d)
        except FileNotFoundError:
            continue
        except OSError as exc:
            return f"{d} cannot be inspected ({exc.strerror})"
        why = why_not_ancestor(st)
        if why:
            return f"its directory {d} {why}"
    return None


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
