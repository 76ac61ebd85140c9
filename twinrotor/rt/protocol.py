"""The wire format between the real-time runner and a plant: one datagram, one serial frame.

Both transports carry the same message, little-endian, IEEE-754 doubles::

    offset  size  field
         0     4  magic   the bytes "TRT1"
         4     2  kind    1 START (runner -> plant), 2 MEAS (plant -> runner),
                          3 CMD (runner -> plant), 4 STOP (runner -> plant)   (uint16)
         6     2  n       the number of values that follow (uint16)
         8     8  seq     the sample number k (uint64)
        16     8  ack     MEAS: the seq of the last command the plant applied; CMD: the seq of
                          the measurement the command was computed from; NONE (2^64 - 1): none
        24     8  t       the sample time k dt (s, double)
        32    8n  values  doubles: CMD [u_theta, u_psi] (V); MEAS [theta, psi, theta_dot,
                          psi_dot] (rad, rad/s), the reply to START optionally followed by the
                          four values of the reading at rest (what the controller's init takes)

A UDP datagram is exactly one message (32 + 8 n bytes). A serial frame is the two sync bytes
0xA5 0x5A, the message, and its CRC-16/CCITT-FALSE (polynomial 0x1021, initial value 0xFFFF, no
reflection, no final XOR) over the message bytes, as a little-endian uint16: a microcontroller
bridge reads the sync bytes, the 32-byte header (n gives the rest), the values and the CRC, and
drops a frame whose CRC or size is wrong.

The exchange: the runner sends START until it receives the MEAS of sample 0; then, each sample
k, it sends CMD k (the voltages computed from the measurement of sample k); the plant answers
with MEAS k + 1 (lock-step), or sends a MEAS every sample on its own clock, applying the newest
command it has (real time). STOP ends the run.

:data:`C_HEADER` is the same format as C (``twinrotor_proto.h``, written beside the runner).
"""

from __future__ import annotations

import math
import struct

__all__ = ["MAGIC", "START", "MEAS", "CMD", "STOP", "NONE", "HEADER_SIZE", "MAX_VALUES",
           "SYNC", "KIND_VALUES", "Message", "pack", "unpack", "crc16", "frame", "FrameReader",
           "check", "C_HEADER"]

MAGIC = b"TRT1"
START, MEAS, CMD, STOP = 1, 2, 3, 4
#: "no sequence number" in ``ack``.
NONE = 2 ** 64 - 1
HEADER_SIZE = 32
#: The most values a message carries (the reply to START: two readings).
MAX_VALUES = 8
SYNC = b"\xa5\x5a"
#: The value counts each kind may carry.
KIND_VALUES = {START: (0,), MEAS: (4, 8), CMD: (2,), STOP: (0,)}
_HEAD = struct.Struct("<4sHHQQd")


class Message:
    """One decoded message (module docstring): ``kind``, ``seq``, ``ack``, ``t``, ``values``."""

    __slots__ = ("kind", "seq", "ack", "t", "values")

    def __init__(self, kind, seq, ack, t, values):
        self.kind, self.seq, self.ack, self.t, self.values = kind, seq, ack, t, values

    def __repr__(self):
        return (f"Message(kind={self.kind}, seq={self.seq}, ack={self.ack}, t={self.t!r}, "
                f"values={self.values!r})")


def pack(kind: int, seq: int, ack: int, t: float, values=()) -> bytes:
    """The message's bytes (module docstring)."""
    values = tuple(float(v) for v in values)
    return _HEAD.pack(MAGIC, kind, len(values), seq, ack, t) + struct.pack(f"<{len(values)}d",
                                                                           *values)


def unpack(data: bytes):
    """``(Message, None)`` or ``(None, reason)`` for bytes that are not a valid message, the reason
    one of ``"size"``, ``"magic"``, ``"kind"``, ``"count"``, ``"value"`` (what
    :func:`check` refuses)."""
    if len(data) < HEADER_SIZE:
        return None, "size"
    magic, kind, n, seq, ack, t = _HEAD.unpack_from(data)
    if magic != MAGIC:
        return None, "magic"
    if len(data) != HEADER_SIZE + 8 * n:
        return None, "size"
    if kind not in KIND_VALUES:
        return None, "kind"
    if n not in KIND_VALUES[kind]:
        return None, "count"
    values = struct.unpack_from(f"<{n}d", data, HEADER_SIZE)
    if not (math.isfinite(t) and all(math.isfinite(v) for v in values)):
        return None, "value"
    return Message(kind, seq, ack, t, values), None


def check(data: bytes) -> str | None:
    """Why ``data`` is not a valid message (a reason of :func:`unpack`), or None."""
    return unpack(data)[1]


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (module docstring); ``crc16(b"123456789") == 0x29B1``."""
    crc = 0xFFFF
    for b in data:
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def frame(message: bytes) -> bytes:
    """The serial frame of a message: sync bytes, message, CRC (module docstring)."""
    return SYNC + message + struct.pack("<H", crc16(message))


class FrameReader:
    """Serial frames out of a byte stream: :meth:`feed` bytes, get the complete messages' bytes;
    a frame with a bad CRC or an impossible size is dropped (counted in :attr:`refused`) and the
    search for the sync bytes goes on after its first byte."""

    def __init__(self):
        self.buf = bytearray()
        self.refused = 0

    def feed(self, data: bytes) -> list[bytes]:
        """The messages completed by ``data``, in order."""
        self.buf += data
        out = []
        while True:
            i = self.buf.find(SYNC)
            if i < 0:
                del self.buf[:max(len(self.buf) - 1, 0)]  # keep a last 0xA5
                return out
            del self.buf[:i]
            if len(self.buf) < 2 + HEADER_SIZE:
                return out
            n = int.from_bytes(self.buf[8:10], "little")
            if n > MAX_VALUES:
                self.refused += 1
                del self.buf[:1]
                continue
            size = 2 + HEADER_SIZE + 8 * n + 2
            if len(self.buf) < size:
                return out
            msg = bytes(self.buf[2:size - 2])
            if int.from_bytes(self.buf[size - 2:size], "little") != crc16(msg):
                self.refused += 1
                del self.buf[:1]
                continue
            out.append(msg)
            del self.buf[:size]


#: The format as C: constants, encode/decode and the CRC (``twinrotor_proto.h``).
C_HEADER = r"""/* twinrotor runner <-> plant messages (generated by twinrotor; the format is documented in
 * twinrotor/rt/protocol.py and the README beside this file). Little-endian, IEEE-754 doubles. */
#ifndef TWINROTOR_PROTO_H
#define TWINROTOR_PROTO_H

#include <stdint.h>
#include <string.h>

#define TWINROTOR_START 1
#define TWINROTOR_MEAS 2
#define TWINROTOR_CMD 3
#define TWINROTOR_STOP 4
#define TWINROTOR_NONE UINT64_MAX
#define TWINROTOR_HEADER 32
#define TWINROTOR_MAX_VALUES 8
#define TWINROTOR_MAX_MESSAGE (TWINROTOR_HEADER + 8 * TWINROTOR_MAX_VALUES)
#define TWINROTOR_SYNC0 0xA5
#define TWINROTOR_SYNC1 0x5A

typedef struct {
  unsigned kind, n;
  uint64_t seq, ack;
  double t;
  double v[TWINROTOR_MAX_VALUES];
} twinrotor_msg;

static inline void twinrotor_put_u64(unsigned char *p, uint64_t x) {
  int i;
  for (i = 0; i < 8; ++i) p[i] = (unsigned char) (x >> (8 * i));
}

static inline uint64_t twinrotor_get_u64(const unsigned char *p) {
  uint64_t x = 0;
  int i;
  for (i = 7; i >= 0; --i) x = (x << 8) | p[i];
  return x;
}

static inline void twinrotor_put_f64(unsigned char *p, double d) {
  uint64_t x;
  memcpy(&x, &d, 8);
  twinrotor_put_u64(p, x);
}

static inline double twinrotor_get_f64(const unsigned char *p) {
  uint64_t x = twinrotor_get_u64(p);
  double d;
  memcpy(&d, &x, 8);
  return d;
}

/* Encode m into buf (at least TWINROTOR_MAX_MESSAGE bytes); returns the message's size. */
static inline size_t twinrotor_encode(const twinrotor_msg *m, unsigned char *buf) {
  unsigned i;
  buf[0] = 'T'; buf[1] = 'R'; buf[2] = 'T'; buf[3] = '1';
  buf[4] = (unsigned char) (m->kind & 0xFF); buf[5] = (unsigned char) (m->kind >> 8);
  buf[6] = (unsigned char) (m->n & 0xFF); buf[7] = (unsigned char) (m->n >> 8);
  twinrotor_put_u64(buf + 8, m->seq);
  twinrotor_put_u64(buf + 16, m->ack);
  twinrotor_put_f64(buf + 24, m->t);
  for (i = 0; i < m->n; ++i) twinrotor_put_f64(buf + TWINROTOR_HEADER + 8 * i, m->v[i]);
  return TWINROTOR_HEADER + 8 * (size_t) m->n;
}

/* Decode len bytes; 0 if they are one valid message of the plant (MEAS with 4 or 8 finite
 * values), else -1 (size, magic, kind, count or a non-finite value). */
static inline int twinrotor_decode(const unsigned char *buf, size_t len, twinrotor_msg *m) {
  unsigned i;
  if (len < TWINROTOR_HEADER || memcmp(buf, "TRT1", 4) != 0) return -1;
  m->kind = (unsigned) buf[4] | ((unsigned) buf[5] << 8);
  m->n = (unsigned) buf[6] | ((unsigned) buf[7] << 8);
  if (m->n > TWINROTOR_MAX_VALUES || len != TWINROTOR_HEADER + 8 * (size_t) m->n) return -1;
  if (m->kind != TWINROTOR_MEAS || (m->n != 4 && m->n != 8)) return -1;
  m->seq = twinrotor_get_u64(buf + 8);
  m->ack = twinrotor_get_u64(buf + 16);
  m->t = twinrotor_get_f64(buf + 24);
  if (!(m->t - m->t == 0.0)) return -1;  /* NaN or inf */
  for (i = 0; i < m->n; ++i) {
    m->v[i] = twinrotor_get_f64(buf + TWINROTOR_HEADER + 8 * i);
    if (!(m->v[i] - m->v[i] == 0.0)) return -1;
  }
  return 0;
}

/* CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF): the serial frame's checksum. */
static inline uint16_t twinrotor_crc16(const unsigned char *p, size_t len) {
  uint16_t crc = 0xFFFF;
  size_t i;
  int b;
  for (i = 0; i < len; ++i) {
    crc = (uint16_t) (crc ^ ((uint16_t) p[i] << 8));
    for (b = 0; b < 8; ++b)
      crc = (uint16_t) ((crc & 0x8000) ? ((crc << 1) ^ 0x1021) : (crc << 1));
  }
  return crc;
}

#endif
"""
