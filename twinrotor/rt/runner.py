"""The real-time runner: the exported controller in a periodic C99 + POSIX loop, with its I/O.

:func:`runner_files` writes, beside the exported controller (:mod:`twinrotor.codegen.controller`):

- ``twinrotor_runner.c`` / ``.h``: the loop. Absolute-time wake-ups (``clock_nanosleep`` on
  ``CLOCK_MONOTONIC`` with ``TIMER_ABSTIME``), ``SCHED_FIFO`` and ``mlockall`` when permitted
  (one warning each when not, and the loop runs on), a log per sample of the measurement, the
  reference, the voltages and the timing (wake-up latency, compute time, I/O round trip, the
  period, deadline misses), a watchdog (a stale measurement holds the last voltages; stale for
  longer than ``--watchdog`` seconds: zero voltages, latched) and safety limits (a pitch beyond
  ``--theta-limit``, the stops plus a margin, or a non-finite reading: zero voltages, latched).
  ``--lockstep`` waits for each sample's measurement instead of waking on the clock (the plant,
  or a card's clock, paces the loop);
- ``twinrotor_io.h`` and two back-ends behind it, ``twinrotor_io_udp.c`` (one datagram per
  message) and ``twinrotor_io_serial.c`` (termios, framed with a CRC), the message format in
  ``twinrotor_proto.h`` (:mod:`twinrotor.rt.protocol`);
- ``twinrotor_ref.c`` / ``.h``: the configuration's reference generator (``ref.*``, ``sim.ref_*``)
  as CasADi C with its parameters baked in, the run's duration and the safety limit;
- a ``Makefile`` and the README's section on running it.

:func:`build_runner` compiles the program (pinned flags, ``-ffp-contract=off``: the loop's bits)
and :func:`runner_library` the same loop as a shared library without ``main``, which
:mod:`twinrotor.rt.quanser` drives with a back-end written in Python.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import casadi as ca
import numpy as np

from twinrotor.codegen.build import compiler
from twinrotor.codegen.controller import clean_c, controller_files, controller_functions
from twinrotor.codegen.sources import generate_c
from twinrotor.errors import TwinrotorInputError
from twinrotor.rt import runner_c
from twinrotor.rt.protocol import C_HEADER

__all__ = ["RUNNER_FILES", "runner_files", "reference_files", "write_runner", "build_runner", "runner_library",
           "SAFETY_MARGIN", "RUN_CFLAGS"]

#: The files :func:`runner_files` adds to the controller's.
RUNNER_FILES = ("twinrotor_runner.c", "twinrotor_runner.h", "twinrotor_io.h",
                "twinrotor_io_udp.c", "twinrotor_io_serial.c", "twinrotor_proto.h",
                "twinrotor_ref.c", "twinrotor_ref.h", "Makefile", "RUNNER.md")
#: The safety limit's margin beyond the pitch stops (rad, 1 deg): a reading beyond
#: ``plant.theta_max`` + this is a fault (a slipped encoder, a wrong offset), not the rig.
SAFETY_MARGIN = float(np.deg2rad(1.0))
#: Flags the runner is compiled with (the controller's bits: no FMA contraction).
RUN_CFLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-Wall", "-Wextra", "-pedantic")


def reference_files(loop, config, P):
    """The configuration's reference as C: ``twinrotor_ref_init(rs)``, ``twinrotor_ref_peek(k,
    rs, r)`` (r of sample k) and ``twinrotor_ref_value(k, rs, r)`` (r, and the state advanced)."""
    if loop.n_ext > 2:
        raise TwinrotorInputError("ref.kind = file: the runner generates its references itself; "
                                  "choose a generated reference (step, square, sine, ...)")
    Pr = loop.reference_parameters(ca.DM(P))
    nrs = int(loop.reference_init.numel_out(0))
    k, rs = ca.SX.sym("k"), ca.SX.sym("rs", nrs)
    r, _, rs_next = loop.reference(k, rs, ca.DM.zeros(6), Pr)
    step = ca.Function("twinrotor_ref_cs", [k, rs], [r, rs_next], ["k", "rs"], ["r", "rs_next"])
    init = ca.Function("twinrotor_ref_init_cs", [], [loop.reference_init(Pr)], [], ["rs0"])
    code = generate_c([init, step], "twinrotor_ref", with_header=False)["twinrotor_ref.c"]
    na = max(step.sz_arg(), init.sz_arg(), 1)
    nr = max(step.sz_res(), init.sz_res(), 1)
    ni = max(step.sz_iw(), init.sz_iw(), 1)
    nw = max(step.sz_w(), init.sz_w(), 1)
    theta_limit = config.true_plant().theta_max + SAFETY_MARGIN
    kinds = (config.value("ref.kind_pitch"), config.value("ref.kind_yaw"))
    header = f"""/* twinrotor runner: the experiment's reference ({kinds[0]} pitch, {kinds[1]} yaw: the
 * configuration's ref.* and sim.ref_*, baked in), its duration and the safety limit. */
#ifndef TWINROTOR_REF_H
#define TWINROTOR_REF_H

#define TWINROTOR_REF_NRS {nrs}
/* samples run by default: sim.duration / sim.dt */
#define TWINROTOR_CTRL_DURATION {config.value("sim.duration")!r}
/* |pitch| beyond which the voltages go to zero, latched (rad): the stops + {SAFETY_MARGIN:.6g} */
#define TWINROTOR_CTRL_THETA_LIMIT {theta_limit!r}

void twinrotor_ref_init(double *rs);
void twinrotor_ref_peek(long k, const double *rs, double r[2]);
void twinrotor_ref_value(long k, double *rs, double r[2]);

#endif
"""
    source = clean_c(code).replace("(void) iw; (void) w; (void) mem;",
                                  "(void) arg; (void) res; (void) iw; (void) w; (void) mem;") + f"""
/* ---- the API (twinrotor_ref.h) ---------------------------------------------------------- */
#include "twinrotor_ref.h"

void twinrotor_ref_init(double *rs) {{
  const casadi_real* arg[{na}];
  casadi_real* res[{nr}];
  casadi_int iw[{ni}];
  casadi_real w[{nw}];
  res[0] = rs;
  arg[0] = 0;
  twinrotor_ref_init_cs(arg, res, iw, w, 0);
}}

void twinrotor_ref_peek(long k, const double *rs, double r[2]) {{
  const casadi_real* arg[{na}];
  casadi_real* res[{nr}];
  casadi_int iw[{ni}];
  casadi_real w[{nw}];
  double kk = (double) k, rn[{max(nrs, 1)}];
  arg[0] = &kk; arg[1] = rs;
  res[0] = r; res[1] = rn;
  twinrotor_ref_cs(arg, res, iw, w, 0);
}}

void twinrotor_ref_value(long k, double *rs, double r[2]) {{
  double rn[{max(nrs, 1)}];
  const casadi_real* arg[{na}];
  casadi_real* res[{nr}];
  casadi_int iw[{ni}];
  casadi_real w[{nw}];
  double kk = (double) k;
  int i;
  arg[0] = &kk; arg[1] = rs;
  res[0] = r; res[1] = rn;
  twinrotor_ref_cs(arg, res, iw, w, 0);
  for (i = 0; i < TWINROTOR_REF_NRS; ++i) rs[i] = rn[i];
}}
"""
    return {"twinrotor_ref.c": source, "twinrotor_ref.h": header}


def runner_files(scheme, config, precision: str = "double") -> dict[str, str]:
    """``{filename: text}``: the exported controller's files (its README included) and the
    runner's (:data:`RUNNER_FILES`), module docstring."""
    ex = controller_functions(scheme, config)
    files = controller_files(ex, precision)
    from twinrotor.closed_loop import closed_loop

    loop = closed_loop(ex.scheme, config)
    files.update(reference_files(loop, config, loop.vector(config)))
    files.update({"twinrotor_runner.c": runner_c.RUNNER_C, "twinrotor_runner.h": runner_c.RUNNER_H,
                  "twinrotor_io.h": runner_c.IO_H, "twinrotor_io_udp.c": runner_c.IO_UDP,
                  "twinrotor_io_serial.c": runner_c.IO_SERIAL, "twinrotor_proto.h": C_HEADER,
                  "Makefile": runner_c.MAKEFILE, "RUNNER.md": _readme(ex, config)})
    return files


def write_runner(scheme, config, out, precision: str = "double") -> list[Path]:
    """Write :func:`runner_files` into the directory ``out`` (each file atomically); returns the
    paths."""
    from twinrotor.outdir import write_text

    files = runner_files(scheme, config, precision)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise TwinrotorInputError(f"--out {out}: exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
        return [write_text(out / name, text) for name, text in files.items()]
    except OSError as exc:
        raise TwinrotorInputError(f"--out {out}: cannot write ({exc.strerror})") from None


def _cc():
    cc = compiler()
    if cc is None:
        raise TwinrotorInputError("the runner needs a C compiler (set CC or install gcc)")
    return cc[0]


def build_runner(directory) -> Path:
    """Compile the runner written by :func:`write_runner` in ``directory`` into
    ``directory/twinrotor_runner`` (:data:`RUN_CFLAGS`, libm only); returns its path."""
    d = Path(directory)
    exe = d / "twinrotor_runner"
    tmp = d / ".tmp-twinrotor_runner"
    proc = subprocess.run([_cc(), *RUN_CFLAGS, "-o", str(tmp), *(str(d / f) for f in runner_c.SOURCES),
                           "-lm"], capture_output=True, text=True, timeout=600)
    if proc.returncode != 0:
        raise RuntimeError(f"compiling the runner in {d} failed: {proc.stderr.strip()[-2000:]}")
    os.replace(tmp, exe)
    return exe


def runner_library(directory) -> Path:
    """The runner of ``directory`` as a shared library without ``main`` (``twinrotor_run``:
    the loop over a back-end of the caller's), compiled beside it as
    ``libtwinrotor_runner.so``; returns its path."""
    d = Path(directory)
    lib = d / "libtwinrotor_runner.so"
    tmp = d / ".tmp-libtwinrotor_runner.so"
    proc = subprocess.run([_cc(), *RUN_CFLAGS, "-fPIC", "-shared", "-DTWINROTOR_RUNNER_NO_MAIN",
                           "-o", str(tmp), *(str(d / f) for f in runner_c.SOURCES), "-lm"],
                          capture_output=True, text=True, timeout=600)
    if proc.returncode != 0:
        raise RuntimeError(f"compiling the runner library in {d} failed: "
                           f"{proc.stderr.strip()[-2000:]}")
    os.replace(tmp, lib)
    return lib


def _readme(ex, config) -> str:
    dt = ex.dt
    n = int(round(config.value("sim.duration") / dt))
    limit = np.rad2deg(config.true_plant().theta_max + SAFETY_MARGIN)
    return f"""# The runner of `{ex.scheme}`

`make` builds `twinrotor_runner` (C99 + POSIX, libm only). It runs the controller of
`twinrotor_ctrl.c` every {dt:g} s against a plant over UDP or a serial line:

```sh
./twinrotor_runner --udp 127.0.0.1:47800 --log run.csv --summary run.json           # periodic
./twinrotor_runner --udp 127.0.0.1:47800 --lockstep --log run.csv                    # paced by the plant
./twinrotor_runner --serial /dev/ttyUSB0 --baud 115200 --log run.csv                 # a bridge
```

`twinrotor plant-server --udp 127.0.0.1:47800` is a simulated rig that answers it
(`twinrotor sil` starts both and compares the run with `simulate`).

- **Timing.** The loop wakes at absolute times on `CLOCK_MONOTONIC` (`clock_nanosleep`,
  `TIMER_ABSTIME`: no drift). It asks for `SCHED_FIFO` (priority `--priority`, 80) and
  `mlockall`; without the privileges it says so once each and runs on, with more jitter
  (`--no-rt`: do not ask). The summary (`--summary`) says what it got.
- **Each sample**: read the newest measurement (waiting at most `--budget` s, half a period by
  default; `--lockstep`: at most `--timeout` s for this sample's), the reference of the sample,
  the controller's step, the voltages sent. The log (`--log`, CSV) has per sample the reading,
  reference, voltages and saturation flags, the state (0 run, 1 hold, 2 watchdog, 3 safety), the
  wake-up time and its latency behind the planned time, the compute time, the time the command
  was sent and its round trip (until a measurement acknowledges it), the period since the last
  wake-up, and a deadline miss (1: the sample's work ended after the next wake-up time). Its
  last line is the trailer of every CSV twinrotor writes (the row count and the SHA-256 of the
  bytes above it), so that twinrotor's readers refuse a log cut short.
- **Watchdog.** No new measurement: the last voltages are held; none for longer than
  `--watchdog` s (0.05): zero voltages, latched until the end of the run.
- **Safety.** A pitch beyond +/-{limit:.4g} deg (the stops + 1 deg; `--theta-limit` in rad) or a
  non-finite reading: zero voltages, latched. The run ends with zero voltages in any case
  (also on SIGINT/SIGTERM).
- **Duration.** {n} samples by default (`sim.duration`), or `--samples N`, `--duration S`. The
  log is held in memory ({8 * len(runner_c.LOG_COLUMNS)} bytes a sample) and written at the end.
- **The wire.** One message per UDP datagram, or per serial frame (0xA5 0x5A, the message,
  CRC-16/CCITT-FALSE): a 32-byte header (magic "TRT1", kind, value count, sequence number,
  acknowledged sequence number, sample time) and little-endian doubles; `twinrotor_proto.h` has
  the layout and its encoder. A microcontroller bridge answers START with the reading of sample
  0 and each CMD k with the reading of sample k + 1.
- **Your own I/O.** Fill a `twinrotor_io` (`twinrotor_io.h`: start, read, write, close) and call
  `twinrotor_run` (`twinrotor_runner.h`); compile with `-DTWINROTOR_RUNNER_NO_MAIN`.
"""
