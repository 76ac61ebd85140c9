"""The one work limit of every command: closed-loop samples, and the memory they imply.

Every command that runs the closed loop describes its work as a :class:`Work` before anything
runs -- N scenarios x M samples each, the scenarios whose data is in memory at once, and any
array it holds (a logged run, a user's disturbance file) -- and :func:`check_work` refuses it,
with a :class:`~twinrotor.errors.TwinrotorInputError` that gives the arithmetic and what is
valid, when

- N x M exceeds :data:`MAX_SAMPLES` (1e7 scenarios of 30 s at 1 ms: about 6 h at 15 M samples/s
  on the project's 2-core machine), or
- the memory it implies exceeds :data:`MAX_MEMORY` (4 GB): :data:`SCENARIO_BYTES` per scenario
  held (its parameter row, final state, metric record and result-table row) plus 8 bytes per
  array value.

A scenario that is run and summarised chunk by chunk (``simulate --seeds``) is not held; a sweep
holds its whole result table; ``tune`` holds one generation. :func:`check_npy_file` and
:func:`check_csv_file` refuse a disturbance file from its header or its size, before it is read.

A log (a rig's record, read by ``replay`` and ``identify``) is held with everything a replay
builds of it: :data:`LOG_SAMPLE_BYTES` per sample (:func:`log_work`), checked from the file's
header before its data is read or decompressed. Inputs that nest (TOML tables and arrays, JSON)
are refused deeper than :data:`MAX_DEPTH` levels (:func:`check_depth`, :func:`loads_json`),
before the code that walks them recurses.
"""

from __future__ import annotations

import dataclasses
import math
import os

from twinrotor.errors import TwinrotorInputError

__all__ = ["MAX_SAMPLES", "MAX_MEMORY", "SCENARIO_BYTES", "LOG_SAMPLE_BYTES", "MAX_DEPTH",
           "MAX_OPERATIONS", "MAX_TABLE_VALUES", "Work",
           "check_work", "check_npy_file", "check_csv_file", "log_work", "limit_text",
           "nesting_depth", "check_depth", "loads_json", "DEFAULT_CHUNK_SIZE"]

#: Scenarios per chunk of a sweep unless it says otherwise (what a sweep holds in memory at once,
#: and its unit of resumption and distribution): 50 groups of 8 lanes. Each chunk's end costs the
#: compiled loop a little (its last groups, its threads), which larger chunks share out: against
#: the compiled loop's 1,000 scenarios in one call, sweeps in chunks of 400 ran at 0.948, 0.963,
#: 0.966 and 0.937 (PID-AFC-RLS, PID, PID-AFC, SMC) and in chunks of 200 at 0.926, 0.958, 0.943
#: and 0.924 (docs/benchmarks.md).
DEFAULT_CHUNK_SIZE = 400

#: At most this many closed-loop samples (scenarios x samples per scenario) in one command.
MAX_SAMPLES = 3e11
#: At most this much memory (bytes) implied by one command's scenarios and arrays.
MAX_MEMORY = 4e9
#: Memory per scenario held at once (bytes): a CLI sweep with ``--out`` grew by 0.76 kB per
#: scenario from 20,000 to 200,000 scenarios (peak RSS 302 -> 439 MB); 2 kB leaves room for
#: wider tables (more axes, a plugin's metrics) and the parameter rows of a batch.
SCENARIO_BYTES = 2000
#: Memory per sample of a log (bytes): a replay of a 300,000-sample log (1 kHz, 5 min) peaked at
#: 894 MB resident, 2.1 kB per sample above the 250 MB of the modules it loads (the log, its
#: resampled copies, the simulated run and its logged signals); 2.5 kB leaves room for the
#: references and a closed-loop replay.
LOG_SAMPLE_BYTES = 2500
#: At most this many operations (CasADi instructions) in one step of a generated loop, estimated
#: before the build and counted after it (:mod:`twinrotor.codegen.size`): the loop of
#: mpc.iterations = 50 (36,724 operations) compiled in 13.5 s with 489 MB of compiler memory,
#: that of 100 (70,674) in 83 s with 1.06 GB (gcc -O3, 2 cores at load 4): the compile grows
#: faster than the code.
MAX_OPERATIONS = 40_000
#: At most this many numbers of lookup tables in one generated loop (about 25 bytes of C each:
#: 50 MB): two 401 x 401 fuzzy tables hold 643,204 and compile in seconds.
MAX_TABLE_VALUES = 2_000_000
#: The deepest nesting of arrays, tables or objects accepted in a TOML or JSON input (a
#: configuration is two levels deep, a sweep's declaration three).
MAX_DEPTH = 32
#: The reference rate of the time estimate in the messages (samples/s, 2 cores).
_RATE = 15e6


def limit_text() -> str:
    """The limit in words (for messages and the README)."""
    return (f"at most {MAX_SAMPLES:.0e} scenario-samples (about "
            f"{MAX_SAMPLES / _RATE / 3600:.0f} h at {_RATE / 1e6:.0f} M samples/s) and "
            f"{MAX_MEMORY / 1e9:.0f} GB of memory per command")


@dataclasses.dataclass(frozen=True)
class Work:
    """The work of one command, computed before it runs.

    Parameters
    ----------
    what : str
        The command or step, as the message names it (``"sweep"``, ``"tune --draws 1000"``).
    scenarios : int
        Closed-loop runs.
    samples : int
        Samples of the longest run (``sim.duration / sim.dt``).
    held : int
        Scenarios whose data is in memory at once.
    values : int
        Array values (float64) held besides: a logged run's signals, a disturbance file.
    """

    what: str
    scenarios: int
    samples: int
    held: int = 0
    values: int = 0

    @property
    def total(self) -> int:
        """Closed-loop samples: scenarios x samples."""
        return int(self.scenarios) * int(self.samples)

    @property
    def memory(self) -> int:
        """Bytes implied: :data:`SCENARIO_BYTES` per scenario held, 8 per array value."""
        return int(self.held) * SCENARIO_BYTES + 8 * int(self.values)


def check_work(work: Work, hint: str = "") -> Work:
    """``work`` if it is within the limit (module docstring), else a TwinrotorInputError naming
    the numbers; ``hint`` says how to shrink it (e.g. "fewer --seeds")."""
    hint = hint or "fewer scenarios (seeds, draws, axis values) or a shorter sim.duration"
    if work.total > MAX_SAMPLES:
        raise TwinrotorInputError(
            f"{work.what}: {_n(work.scenarios)} scenarios x {_n(work.samples)} samples = "
            f"{work.total:.3g} samples exceeds the limit of {MAX_SAMPLES:.0e} samples; valid: "
            f"{limit_text()}: {hint}")
    if work.memory > MAX_MEMORY:
        parts = []
        if work.held:
            parts.append(f"{_n(work.held)} scenarios held x {SCENARIO_BYTES / 1e3:g} kB")
        if work.values:
            parts.append(f"{_n(work.values)} array values x 8 B")
        raise TwinrotorInputError(
            f"{work.what}: {' + '.join(parts)} = {_bytes(work.memory)} of memory exceeds the "
            f"limit of {_bytes(MAX_MEMORY)}; valid: {limit_text()}: {hint}")
    return work


def check_npy_file(path, what: str = "disturbance file") -> tuple:
    """The ``(shape, dtype)`` of the ``.npy`` file ``path`` read from its header alone, refused
    when the header claims more data than the file holds, or more values than the memory limit
    allows; nothing is allocated."""
    import numpy as np
    from numpy.lib import format as npf

    size = os.path.getsize(path)
    with open(path, "rb") as fh:
        try:
            version = npf.read_magic(fh)
            if version == (1, 0):
                shape, _, dtype = npf.read_array_header_1_0(fh)
            elif version == (2, 0):
                shape, _, dtype = npf.read_array_header_2_0(fh)
            else:
                raise ValueError(f"unsupported .npy format version {version[0]}.{version[1]} "
                                 "(valid: 1.0, 2.0)")
        except ValueError as exc:
            raise TwinrotorInputError(f"{what} {path}: not a readable .npy header: {exc}") from None
        data = size - fh.tell()
    count = math.prod(int(s) for s in shape)
    if dtype.hasobject:
        raise TwinrotorInputError(f"{what} {path}: holds Python objects (dtype {dtype}); "
                                  "valid: real numbers")
    need = count * dtype.itemsize
    if need > data:
        raise TwinrotorInputError(
            f"{what} {path}: its header claims shape {tuple(shape)} of {dtype} "
            f"({_bytes(need)}) but the file holds {_bytes(data)} of data; valid: a complete .npy "
            "(numpy.save)")
    check_work(Work(f"{what} {path}", 1, count, values=count),
               hint="a signal of duration / dt samples, one or two columns")
    return tuple(shape), np.dtype(dtype)


def check_csv_file(path, what: str = "disturbance file") -> int:
    """The size of the CSV file ``path`` (bytes), refused when the values it can hold (at most
    one per two bytes: a digit and a separator) exceed the memory limit; nothing is read."""
    size = os.path.getsize(path)
    values = size // 2
    check_work(Work(f"{what} {path} ({_bytes(size)}, up to {_n(values)} values)", 1, 0,
                    values=values),
               hint="a signal of duration / dt samples, one or two columns")
    return size


def log_work(where: str, samples: int, values: int = 0) -> Work:
    """Refuse a log of ``samples`` samples (and ``values`` numbers decoded from its file) whose
    replay would exceed the memory limit: :data:`LOG_SAMPLE_BYTES` per sample; returns the
    :class:`Work`. Checked from a file's header, before its data is read."""
    work = Work(where, 1, 0, values=max(int(values), int(samples) * LOG_SAMPLE_BYTES // 8))
    if work.memory > MAX_MEMORY:
        most = int(MAX_MEMORY // LOG_SAMPLE_BYTES)
        raise TwinrotorInputError(
            f"{where}: a log of {_n(samples)} samples would take about {_bytes(work.memory)} "
            f"in a replay ({LOG_SAMPLE_BYTES / 1e3:g} kB per sample), over the limit of "
            f"{_bytes(MAX_MEMORY)}; valid: at most {most:,} samples ({most / 1e3 / 60:.0f} min "
            "at 1 kHz): split the log")
    return work


def nesting_depth(obj) -> int:
    """How deeply ``obj`` nests lists, tuples and dicts (0: a scalar), walked without recursion."""
    depth, stack = 0, [(obj, 1)]
    while stack:
        o, d = stack.pop()
        if isinstance(o, dict):
            items = o.values()
        elif isinstance(o, (list, tuple)):
            items = o
        else:
            continue
        depth = max(depth, d)
        if d > MAX_DEPTH:
            return d
        stack.extend((v, d + 1) for v in items)
    return depth


def check_depth(obj, what: str):
    """``obj`` if it nests at most :data:`MAX_DEPTH` levels, else a TwinrotorInputError naming
    ``what``."""
    d = nesting_depth(obj)
    if d > MAX_DEPTH:
        raise TwinrotorInputError(f"{what}: nested more than {MAX_DEPTH} levels deep (arrays or "
                                  f"tables within each other); valid: at most {MAX_DEPTH}")
    return obj


def loads_json(text, what: str):
    """``json.loads(text)``, nested at most :data:`MAX_DEPTH` levels; anything else (not JSON,
    nested too deeply for the parser or the limit) is a TwinrotorInputError naming ``what``."""
    import json

    try:
        obj = json.loads(text)
    except RecursionError:
        raise TwinrotorInputError(f"{what}: nested more than {MAX_DEPTH} levels deep; valid: "
                                  f"at most {MAX_DEPTH}") from None
    except (ValueError, TypeError) as exc:
        raise TwinrotorInputError(f"{what}: not valid JSON: {exc}") from None
    return check_depth(obj, what)


def _n(x) -> str:
    x = int(x)
    return f"{x:,}" if x < 1e9 else f"{x:.3g}"


def _bytes(b) -> str:
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if b >= scale:
            return f"{b / scale:.3g} {unit}"
    return f"{int(b)} B"
