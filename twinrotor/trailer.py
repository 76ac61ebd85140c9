"""Logs that prove they are whole: the last line of every CSV the tool writes, and its check.

Every CSV the tool writes (``simulate --out``, ``excite --out``, a sweep's ``results.csv`` and
chunks) ends with the *trailer*, one comment line::

    # end of twinrotor log: 30000 rows, sha256 <64 hex digits>

``rows`` counts the data rows (the lines before the trailer that are not comments, less the
header); the SHA-256 is that of every byte before the trailer line (the comment lines, the
header and the rows). A reader of CSV (:func:`check_csv`) refuses, with one
:class:`~twinrotor.errors.TwinrotorInputError` line naming the file,

- a file whose trailer does not match what precedes it (rows or checksum): damaged or edited;
- a file the tool wrote (its first line is a ``# twinrotor`` provenance line) without a trailer:
  cut short, e.g. by a full disk or an interrupted copy, even at a row boundary;

and accepts a CSV without a trailer that the tool did not write (a rig's log, a spreadsheet's
export) once its last row is complete: as many cells as the header, none of them empty. Readers
that parse with ``comment="#"`` (pandas, ``numpy.loadtxt``) skip the trailer as they skip the
provenance lines.

Writers hash as they write (:class:`TrailerHash`: :meth:`~TrailerHash.update` with each block,
then :meth:`~TrailerHash.line`); :func:`append_trailer` adds the trailer to a CSV another writer
made (pandas' ``to_csv``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import re

from twinrotor.errors import TwinrotorInputError

__all__ = ["TRAILER_PREFIX", "TrailerHash", "append_trailer", "read_trailer", "check_csv",
           "CsvCheck", "HEAD_PREFIX"]

#: The start of the trailer line.
TRAILER_PREFIX = "# end of twinrotor log: "
#: The start of the first line of a CSV the tool wrote with a provenance head.
HEAD_PREFIX = "# twinrotor "
_TRAILER = re.compile(rb"# end of twinrotor log: (\d{1,15}) rows, sha256 ([0-9a-f]{64})\n?\Z")
#: Bytes of the end of a file read to find its trailer or its last row (a row of the widest
#: tool-written log is about 1 kB).
_TAIL = 1 << 16
#: Bytes of the head of a foreign file read to find its header line.
_HEAD = 1 << 20
_BLOCK = 1 << 20


class TrailerHash:
    """The rows and the SHA-256 of a CSV as it is written: :meth:`update` with every block of
    bytes in order (the head, then the rows), then :meth:`line` is the trailer."""

    def __init__(self):
        self._h = hashlib.sha256()
        self._lines = 0     # newlines seen
        self._comments = 0  # lines starting with "#"
        self._at_start = True  # the next byte starts a line

    def update(self, data: bytes) -> None:
        """Add the next ``data`` written."""
        if not data:
            return
        self._h.update(data)
        self._lines += data.count(b"\n")
        self._comments += data.count(b"\n#")
        if self._at_start and data[:1] == b"#":
            self._comments += 1
        self._at_start = data.endswith(b"\n")

    @property
    def rows(self) -> int:
        """Data rows so far: lines that are not comments, less the header."""
        return max(self._lines - self._comments - 1, 0)

    def line(self) -> str:
        """The trailer line (with its newline) of what was written."""
        return f"{TRAILER_PREFIX}{self.rows} rows, sha256 {self._h.hexdigest()}\n"


def append_trailer(path) -> None:
    """Append the trailer to the CSV ``path`` (written without one, e.g. by pandas), which must
    end with a newline."""
    h = TrailerHash()
    with open(path, "rb") as fh:
        while True:
            block = fh.read(_BLOCK)
            if not block:
                break
            h.update(block)
    with open(path, "ab") as fh:
        fh.write(h.line().encode())


def read_trailer(path):
    """``(rows, sha256, offset)`` of the trailer of ``path`` (offset: where the trailer line
    starts), or None if its last line is not a trailer. Reads the file's last line only."""
    size = os.path.getsize(path)
    with open(path, "rb") as fh:
        fh.seek(max(size - 256, 0))
        tail = fh.read()
    start = tail.rfind(b"\n", 0, len(tail) - 1) + 1
    m = _TRAILER.match(tail, start)
    if m is None:
        return None
    return int(m.group(1)), m.group(2).decode(), size - len(tail) + start


@dataclasses.dataclass(frozen=True)
class CsvCheck:
    """What :func:`check_csv` found: ``rows`` (the trailer's count, or None for a foreign file),
    ``size`` (the bytes before the trailer: what a reader parses) and ``tool`` (whether the tool
    wrote it)."""

    rows: int | None
    size: int
    tool: bool


def check_csv(path, where: str) -> CsvCheck:
    """Check that the CSV ``path`` is whole (module docstring); ``where`` names it in messages
    (``"log run.csv"``). Reads it once, a block at a time."""
    size = os.path.getsize(path)
    found = read_trailer(path)
    with open(path, "rb") as fh:
        head = fh.read(len(HEAD_PREFIX))
    tool = head == HEAD_PREFIX.encode()
    if found is None:
        if tool:
            raise TwinrotorInputError(
                f"{where}: written by twinrotor but without its last line (the trailer "
                f"'{TRAILER_PREFIX}...'): the file was cut short (a full disk, an interrupted "
                "copy); nothing read: write it again")
        _check_last_row(path, size, where)
        return CsvCheck(None, size, False)
    rows, digest, offset = found
    h = TrailerHash()
    with open(path, "rb") as fh:
        left = offset
        while left > 0:
            block = fh.read(min(_BLOCK, left))
            if not block:
                break
            h.update(block)
            left -= len(block)
    if h.rows != rows or h.line() != f"{TRAILER_PREFIX}{rows} rows, sha256 {digest}\n":
        what = (f"holds {h.rows:,} rows where its trailer says {rows:,}" if h.rows != rows
                else "its SHA-256 differs from its trailer's")
        raise TwinrotorInputError(f"{where}: {what}: the file was damaged or edited after "
                                  "twinrotor wrote it; nothing read")
    return CsvCheck(rows, offset, True)


def _check_last_row(path, size, where):
    """A foreign CSV: its last row has as many cells as its header, none empty."""
    with open(path, "rb") as fh:
        head = fh.read(min(size, _HEAD))
        fh.seek(max(size - _TAIL, 0))
        tail = fh.read()
    header = None
    for line in head.split(b"\n")[:-1] if size > _HEAD else head.split(b"\n"):
        s = line.strip()
        if s and not s.startswith(b"#"):
            header = s
            break
    if header is None:
        return  # no header within reach: the parser says what it finds
    lines = [ln.strip() for ln in tail.split(b"\n")]
    if size > _TAIL:
        lines = lines[1:]  # the first may be cut by the window
    last = next((ln for ln in reversed(lines) if ln and not ln.startswith(b"#")), None)
    if last is None or last == header:
        return
    want, cells = header.count(b",") + 1, last.split(b",")
    empty = [i for i, c in enumerate(cells) if not c.strip()]
    if len(cells) != want or empty:
        text = last[:60].decode("utf-8", "replace")
        raise TwinrotorInputError(
            f"{where}: its last row ({text!r}{'...' if len(last) > 60 else ''}) has "
            f"{len(cells) - len(empty)} of the header's {want} values: the file looks cut short; "
            "nothing read")
