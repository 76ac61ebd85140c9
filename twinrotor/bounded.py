"""Log files read within bounds: sized from their headers before any data is read or
decompressed, only what is needed decoded, every defect one line.

The readers that :func:`twinrotor.logfile.read_signals` (the one reader of every command's logs)
decodes ``.mat`` and Parquet files with. A hostile file is small and claims much: a compressed
``.mat`` of a few MB that inflates to GB, a 105-byte MATLAB v4 header claiming a 5 x 2e9 matrix,
a Parquet file whose metadata claims billions of rows or whose unused column inflates. The
readers here

- read a file's structure (a ``.mat`` variable's class, dimensions and name; a Parquet file's
  footer, schema and column chunk sizes) and refuse, before allocating, what its header claims
  beyond the file (an uncompressed matrix larger than the bytes that follow) or beyond the work
  limit (:func:`twinrotor.limits.log_work`: a log's samples, each held by a replay);
- decompress a ``.mat`` v5 variable as a stream (``zlib.decompressobj`` with ``max_length``),
  its header first (a few hundred bytes), its data only for the one numeric matrix a log is,
  never more than its header claimed, so a bomb stops at the limit;
- read only the columns a log needs from a Parquet file (an unused column is never read);
- read a v7.3 ``.mat`` (HDF5, with ``h5py``) dataset only once its shape, type and chunk size
  are within the limit;
- refuse complex data (an imaginary part would be dropped), and turn every decoder error
  (corrupt zlib data, a truncated element, an unreadable HDF5 or Parquet structure) into one
  :class:`~twinrotor.errors.TwinrotorInputError` line naming the file.

:func:`twinrotor.ident.bounded.check_sampling` holds a log to what a simulation of it can run.

:func:`read_mat` gives ``{name: 2-D float64 array}`` of a file's real numeric matrices (v4, v5
compressed or not, v7.3); :func:`read_parquet` a DataFrame of the columns asked for.
"""

from __future__ import annotations

import os
import struct
import zlib

import numpy as np

from twinrotor.errors import TwinrotorInputError
from twinrotor.limits import log_work

__all__ = ["read_mat", "mat_version", "read_parquet", "parquet_columns"]

#: The most bytes of a compressed variable inflated to read its header (class, size, name).
_HEADER_BYTES = 1 << 16
#: The most dimensions and name bytes a variable's header may declare.
_MAX_DIMS, _MAX_NAME = 32, 4096
#: Compressed bytes read from the file per step of a stream.
_BLOCK = 1 << 20
#: The largest Parquet footer (metadata) accepted, bytes.
_MAX_FOOTER = 64 << 20
#: The most bytes a Parquet column of numbers may inflate to per value (8 for a double, and its
#: pages' levels and headers).
_PER_VALUE = 32
#: The largest HDF5 chunk accepted (bytes): one chunk is inflated at a time.
_MAX_CHUNK = 256 << 20

# MATLAB level-5 element types and array classes
_MI = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 9: "f8", 12: "i8", 13: "u8"}
_MI_MATRIX, _MI_COMPRESSED = 14, 15
_NUMERIC_CLASSES = {6: "double", 7: "single", 8: "int8", 9: "uint8", 10: "int16", 11: "uint16",
                    12: "int32", 13: "uint32", 14: "int64", 15: "uint64"}
_COMPLEX, _LOGICAL = 0x0800, 0x0200
# MATLAB v4 precisions (the P digit of MOPT)
_V4 = {0: "f8", 1: "f4", 2: "i4", 3: "i2", 4: "u2", 5: "u1"}


# ------------------------------------------------------------------------------------------------
def mat_version(path) -> str:
    """``"4"``, ``"5"`` or ``"7.3"``: the MATLAB file format of ``path``, from its first bytes."""
    with open(path, "rb") as fh:
        head = fh.read(528)
    if len(head) >= 520 and head[512:520] == b"\x89HDF\r\n\x1a\n":
        return "7.3"
    if len(head) >= 128 and head[126:128] in (b"IM", b"MI"):
        return "5"
    if len(head) >= 20:
        return "4"
    raise TwinrotorInputError("too short for a MATLAB file")


def read_mat(path, where: str) -> dict:
    """The real numeric 2-D matrices of the MATLAB file ``path`` (v4, v5, v7.3) as
    ``{name: float64 array}``, each sized from its header and checked against the work limit
    before it is read (module docstring); other variables (text, cells, structures) are skipped
    unread. Refused in one line: a defect, complex data, a matrix over the limit."""
    try:
        size = os.path.getsize(path)
        version = mat_version(path)
        if version == "7.3":
            return _read_mat73(path, where)
        with open(path, "rb") as fh:
            if version == "5":
                return _read_mat5(fh, size, where)
            return _read_mat4(fh, size, where)
    except TwinrotorInputError:
        raise
    except (zlib.error, struct.error, EOFError, ValueError, OverflowError) as exc:
        raise TwinrotorInputError(f"{where}: not a readable MATLAB file: corrupt or truncated "
                                  f"data ({type(exc).__name__}: {' '.join(str(exc).split())})") \
            from None
    except OSError as exc:
        raise TwinrotorInputError(f"{where}: cannot read it ({exc.strerror or exc})") from None


def _check_matrix(where, name, dims, itemsize, cls_text, held):
    """Refuse a matrix of ``dims`` that would take the file's matrices read so far (``held``:
    ``[samples, values]``, updated) beyond the work limit, before it is read; False for one
    that is not 2-D (not read)."""
    if len(dims) != 2:
        return False
    m, n = int(dims[0]), int(dims[1])
    held[0] += max(m, n)
    held[1] += m * n
    log_work(f"{where}: matrix {name!r} ({m:,} x {n:,} {cls_text}, from its header)",
             held[0], held[1])
    return True


def _read_mat4(fh, size, where):
    out, pos, held = {}, 0, [0, 0]
    while pos < size:
        fh.seek(pos)
        head = fh.read(20)
        if len(head) < 20:
            raise TwinrotorInputError(f"{where}: a MATLAB v4 header cut short at byte {pos}")
        for endian in ("<", ">"):
            mopt, mrows, ncols, imagf, namlen = struct.unpack(endian + "5i", head)
            if 0 <= mopt <= 4052 and mopt // 1000 in (0, 1) and mrows >= 0 and ncols >= 0 \
                    and imagf in (0, 1) and 0 < namlen <= _MAX_NAME:
                break
        else:
            raise TwinrotorInputError(f"{where}: not a MATLAB file (no v5 header, and the bytes "
                                      "at the start are not a v4 matrix header)")
        m_, o_, p_, t_ = mopt // 1000, mopt // 100 % 10, mopt // 10 % 10, mopt % 10
        if o_ != 0 or p_ not in _V4:
            raise TwinrotorInputError(f"{where}: a MATLAB v4 matrix of unknown precision "
                                      f"(MOPT {mopt})")
        dtype = np.dtype(_V4[p_]).newbyteorder(">" if m_ == 1 else "<")
        name = fh.read(namlen).split(b"\0")[0].decode("latin-1")
        count = mrows * ncols
        data_bytes = count * dtype.itemsize * (2 if imagf else 1)
        start = pos + 20 + namlen
        if start + data_bytes > size:
            raise TwinrotorInputError(
                f"{where}: matrix {name!r}: its header claims {mrows:,} x {ncols:,} values "
                f"({data_bytes:,} bytes) but the file holds {max(size - start, 0):,} more bytes; "
                "valid: a complete MATLAB v4 file")
        if t_ == 0:
            if imagf:
                raise TwinrotorInputError(f"{where}: matrix {name!r} is complex; valid: real "
                                          "numbers (the imaginary part would be dropped)")
            if _check_matrix(where, name, (mrows, ncols), dtype.itemsize, dtype.name, held):
                fh.seek(start)
                a = np.fromfile(fh, dtype=dtype, count=count)
                out[name] = a.reshape((mrows, ncols), order="F").astype(np.float64)
        pos = start + data_bytes
    return out


def _read_mat5(fh, size, where):
    head = fh.read(128)
    endian = "<" if head[126:128] == b"IM" else ">"
    out, pos, held = {}, 128, [0, 0]
    while pos + 8 <= size:
        fh.seek(pos)
        mtype, nbytes, small = _tag(fh.read(8), endian)
        if small:
            pos += 8
            continue
        end = pos + 8 + nbytes
        if end > size:
            raise TwinrotorInputError(f"{where}: a variable at byte {pos} claims {nbytes:,} bytes "
                                      f"but the file ends {size - pos - 8:,} bytes later; valid: "
                                      "a complete MATLAB file")
        if mtype == _MI_COMPRESSED:
            info = _compressed_header(fh, pos + 8, nbytes, endian, where)
            if info is not None:
                name, dims, cls, flags = info[:4]
                if _keep(where, name, dims, cls, flags, held):
                    out[name] = _compressed_data(fh, pos + 8, nbytes, endian, info, where)
        elif mtype == _MI_MATRIX:
            fh.seek(pos + 8)
            info = _matrix_header(fh.read(min(nbytes, _HEADER_BYTES)), endian, where)
            if info is not None:
                name, dims, cls, flags, data_type, data_len, offset = info
                if _keep(where, name, dims, cls, flags, held):
                    dtype = np.dtype(_MI[data_type]).newbyteorder(endian)
                    if offset + data_len > nbytes or data_len != _count(dims) * dtype.itemsize:
                        raise TwinrotorInputError(f"{where}: matrix {name!r}: its data does not "
                                                  "fit its declared size; a damaged file")
                    fh.seek(pos + 8 + offset)
                    a = np.fromfile(fh, dtype=dtype, count=_count(dims))
                    out[name] = a.reshape(tuple(dims), order="F").astype(np.float64)
        pos = end + (-nbytes % 8 if mtype != _MI_COMPRESSED else 0)
    return out


def _tag(raw, endian):
    """``(type, nbytes, small)`` of a data element's tag (the small format packs both in 4 bytes)."""
    if len(raw) < 8:
        raise TwinrotorInputError("a data element cut short")
    word, nbytes = struct.unpack(endian + "II", raw)
    if word >> 16:
        return word & 0xFFFF, word >> 16, True
    return word, nbytes, False


def _count(dims):
    n = 1
    for d in dims:
        n *= int(d)
    return n


def _keep(where, name, dims, cls, flags, held):
    """Whether a variable is a real numeric 2-D matrix to read (checked against the limit);
    complex data refused."""
    if cls not in _NUMERIC_CLASSES or flags & _LOGICAL:
        return False
    if flags & _COMPLEX:
        raise TwinrotorInputError(f"{where}: matrix {name!r} is complex; valid: real numbers (the "
                                  "imaginary part would be dropped)")
    return _check_matrix(where, name, dims, 8, _NUMERIC_CLASSES[cls], held)


def _matrix_header(buf, endian, where):
    """``(name, dims, class, flags, data type, data bytes, data offset)`` of a miMATRIX
    element's content ``buf`` (its first bytes), or None for an empty or unknown variable."""
    pos, parts = 0, []
    for _ in range(4):  # flags, dimensions, name, then the real part's tag
        if pos + 8 > len(buf):
            if len(parts) < 3:
                raise TwinrotorInputError(f"{where}: a variable's header is cut short")
            return None
        mtype, nbytes, small = _tag(buf[pos:pos + 8], endian)
        if small:
            data, step = buf[pos + 4:pos + 4 + nbytes], 8
        else:
            if len(parts) < 3 and nbytes > _HEADER_BYTES:
                raise TwinrotorInputError(f"{where}: a variable's header claims {nbytes:,} bytes")
            data, step = buf[pos + 8:pos + 8 + nbytes], 8 + nbytes + (-nbytes % 8)
        parts.append((mtype, nbytes, data, pos + (4 if small else 8)))
        pos += step
        if len(parts) == 1:
            flags_word = struct.unpack(endian + "I", data[:4])[0]
            if (flags_word & 0xFF) not in _NUMERIC_CLASSES:
                return None  # text, cells, structures, sparse: not a log's matrix
    (_, _, flags_raw, _), (_, dbytes, dims_raw, _), (_, _, name_raw, _), (dtype_, dlen, _, off) = parts
    flags_word = struct.unpack(endian + "I", flags_raw[:4])[0]
    ndims = dbytes // 4
    if not 1 <= ndims <= _MAX_DIMS:
        raise TwinrotorInputError(f"{where}: a variable declares {ndims} dimensions")
    dims = struct.unpack(endian + f"{ndims}i", dims_raw[:4 * ndims])
    if any(d < 0 for d in dims):
        raise TwinrotorInputError(f"{where}: a variable declares negative dimensions {dims}")
    name = name_raw.split(b"\0")[0].decode("latin-1")
    if dtype_ not in _MI:
        raise TwinrotorInputError(f"{where}: matrix {name!r} has data of unknown type {dtype_}")
    return name, dims, flags_word & 0xFF, flags_word & 0xFF00, dtype_, dlen, off


def _inflate(fh, start, nbytes, want, where, what):
    """The first ``want`` bytes of the zlib stream of ``nbytes`` at ``start`` (fewer if it ends),
    never more: the file is read and inflated a block at a time, ``max_length`` bounding what
    each step may give."""
    d = zlib.decompressobj()
    out, got, left = [], 0, nbytes
    fh.seek(start)
    pending = b""
    while got < want:
        if not pending:
            if left <= 0 or d.eof:
                break
            pending = fh.read(min(_BLOCK, left))
            left -= len(pending)
            if not pending:
                break
        chunk = d.decompress(pending, min(want - got, _BLOCK))
        pending = d.unconsumed_tail
        if chunk:
            out.append(chunk)
            got += len(chunk)
        elif not pending and (d.eof or left <= 0):
            break
    return b"".join(out)


def _compressed_header(fh, start, nbytes, endian, where):
    """The header of a compressed variable (:func:`_matrix_header` of its inflated start)."""
    buf = _inflate(fh, start, nbytes, _HEADER_BYTES + 8, where, "header")
    if len(buf) < 8:
        raise TwinrotorInputError(f"{where}: a compressed variable holds no data element")
    mtype, inner, _ = _tag(buf[:8], endian)
    if mtype != _MI_MATRIX:
        return None
    info = _matrix_header(buf[8:], endian, where)
    if info is None:
        return None
    return info[:6] + (info[6] + 8,)


def _compressed_data(fh, start, nbytes, endian, info, where):
    """The matrix of a compressed variable, inflated up to its declared end and no further."""
    name, dims, cls, flags, data_type, data_len, offset = info
    dtype = np.dtype(_MI[data_type]).newbyteorder(endian)
    count = _count(dims)
    if data_len != count * dtype.itemsize:
        raise TwinrotorInputError(f"{where}: matrix {name!r}: {data_len:,} bytes of data for "
                                  f"{count:,} values of {dtype.itemsize} bytes; a damaged file")
    buf = _inflate(fh, start, nbytes, offset + data_len, where, "data")
    if len(buf) < offset + data_len:
        raise TwinrotorInputError(f"{where}: matrix {name!r}: the compressed data ends after "
                                  f"{max(len(buf) - offset, 0):,} of its {data_len:,} bytes; a "
                                  "truncated or corrupt file")
    a = np.frombuffer(buf, dtype=dtype, count=count, offset=offset)
    return a.reshape(tuple(dims), order="F").astype(np.float64)


def _read_mat73(path, where):
    try:
        import h5py
    except ImportError:  # pragma: no cover - a dependency
        raise TwinrotorInputError(f"{where}: a MATLAB v7.3 (HDF5) file needs h5py "
                                  "(pip install h5py), or save it with -v7") from None
    out, held = {}, [0, 0]
    try:
        with h5py.File(path, "r") as f:
            for name, ds in f.items():
                if not isinstance(ds, h5py.Dataset):
                    continue
                cls = ds.attrs.get("MATLAB_class", b"")
                cls = cls.decode() if isinstance(cls, bytes) else str(cls)
                if ds.dtype.names and {"real", "imag"} <= set(ds.dtype.names):
                    raise TwinrotorInputError(f"{where}: matrix {name!r} is complex; valid: real "
                                              "numbers (the imaginary part would be dropped)")
                if cls not in _NUMERIC_CLASSES.values() or ds.dtype.kind not in "iuf" \
                        or ds.attrs.get("MATLAB_empty", 0):
                    continue
                dims = tuple(reversed(ds.shape))  # HDF5 holds MATLAB's column-major transposed
                if not _check_matrix(where, name, dims, ds.dtype.itemsize, cls, held):
                    continue
                if ds.chunks is not None:
                    chunk = _count(ds.chunks) * ds.dtype.itemsize
                    if chunk > _MAX_CHUNK:
                        raise TwinrotorInputError(f"{where}: matrix {name!r} is stored in chunks "
                                                  f"of {chunk:,} bytes; at most {_MAX_CHUNK:,}")
                out[name] = np.asarray(ds[()], dtype=np.float64).T
    except TwinrotorInputError:
        raise
    except (OSError, ValueError, KeyError, TypeError, RuntimeError) as exc:
        raise TwinrotorInputError(f"{where}: not a readable MATLAB v7.3 (HDF5) file: "
                                  f"{' '.join(str(exc).split())}") from None
    return out


# ------------------------------------------------------------------------------------------------
def parquet_columns(path, where: str) -> list:
    """The column names of the Parquet file ``path``, from its footer (its size checked
    first); nothing else is read."""
    return list(_parquet_file(path, where).schema_arrow.names)


def read_parquet(path, where: str, columns):
    """A DataFrame of the columns ``columns`` (names in the file) of the Parquet file ``path``:
    the rows and each column chunk's inflated size read from the footer and checked against the
    work limit first; other columns are never read."""
    import pyarrow as pa

    pf = _parquet_file(path, where)
    meta = pf.metadata
    schema = pf.schema_arrow
    names = list(schema.names)
    columns = [c for c in dict.fromkeys(columns) if c in names]
    for c in columns:
        kind = schema.field(c).type
        if not (pa.types.is_integer(kind) or pa.types.is_floating(kind)
                or pa.types.is_decimal(kind) or pa.types.is_boolean(kind)):
            raise TwinrotorInputError(f"{where}: column {c!r} holds {kind} values; a log's "
                                      "columns are numbers")
    rows = int(meta.num_rows)
    idx = {}
    for j in range(meta.num_columns):
        idx.setdefault(meta.schema.column(j).path.split(".")[0], []).append(j)
    inflated = 0
    for g in range(meta.num_row_groups):
        rg = meta.row_group(g)
        for c in columns:
            for j in idx.get(c, ()):
                inflated += max(int(rg.column(j).total_uncompressed_size), 0)
    log_work(f"{where} ({rows:,} rows and {inflated:,} bytes in the columns read, from its "
             "footer)", rows, max(rows * len(columns), inflated // 8))
    if inflated > _PER_VALUE * max(rows, 1) * max(len(columns), 1) + _BLOCK:
        raise TwinrotorInputError(f"{where}: its columns of numbers claim {inflated:,} bytes for "
                                  f"{rows:,} rows, more than {_PER_VALUE} bytes a value; a "
                                  "damaged or hostile file")
    try:
        table = pf.read(columns=columns)
        return table.to_pandas()
    except (pa.ArrowException, OSError, ValueError, MemoryError) as exc:
        raise TwinrotorInputError(f"{where}: not a readable Parquet file: "
                                  f"{' '.join(str(exc).split())[:300]}") from None


def _parquet_file(path, where):
    import pyarrow as pa
    import pyarrow.parquet as pq

    size = os.path.getsize(path)
    try:
        with open(path, "rb") as fh:
            if size < 12 or fh.read(4) != b"PAR1":
                raise TwinrotorInputError(f"{where}: not a Parquet file (no PAR1 magic)")
            fh.seek(size - 8)
            tail = fh.read(8)
        footer = struct.unpack("<I", tail[:4])[0]
        if tail[4:] != b"PAR1" or footer + 12 > size:
            raise TwinrotorInputError(f"{where}: not a readable Parquet file: its footer is "
                                      "missing or claims more than the file holds")
        if footer > _MAX_FOOTER:
            raise TwinrotorInputError(f"{where}: a Parquet footer of {footer:,} bytes; at most "
                                      f"{_MAX_FOOTER:,}")
        return pq.ParquetFile(path, thrift_string_size_limit=_MAX_FOOTER,
                              thrift_container_size_limit=1 << 20)
    except TwinrotorInputError:
        raise
    except (pa.ArrowException, OSError, ValueError) as exc:
        raise TwinrotorInputError(f"{where}: not a readable Parquet file: "
                                  f"{' '.join(str(exc).split())[:300]}") from None
