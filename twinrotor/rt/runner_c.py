"""The C99 + POSIX text of the real-time runner (written by :mod:`twinrotor.rt.runner`).

Kept apart from the Python that assembles it so that each file reads as the C it is:
:data:`IO_H` (the I/O interface), :data:`IO_UDP` and :data:`IO_SERIAL` (its two back-ends),
:data:`RUNNER_H` and :data:`RUNNER_C` (the loop, its timing log, watchdog and safety limits, and
the command line), :data:`MAKEFILE`.
"""

__all__ = ["IO_H", "IO_UDP", "IO_SERIAL", "RUNNER_H", "RUNNER_C", "MAKEFILE", "LOG_COLUMNS", "SOURCES"]

#: The runner's log columns (name, unit), in the order of ``twinrotor_runner.h``'s enum.
LOG_COLUMNS = (("k", "-"), ("t", "s"), ("theta_meas", "rad"), ("psi_meas", "rad"),
               ("theta_dot_meas", "rad/s"), ("psi_dot_meas", "rad/s"), ("ref_theta", "rad"),
               ("ref_psi", "rad"), ("u_theta", "V"), ("u_psi", "V"), ("sat_theta", "-"),
               ("sat_psi", "-"), ("state", "-"), ("stale", "samples"), ("meas_seq", "-"),
               ("wake", "s"), ("latency", "s"), ("compute", "s"), ("sent", "s"), ("rtt", "s"),
               ("period", "s"), ("miss", "-"))

IO_H = r"""/* twinrotor runner: the I/O interface. A back-end fills a twinrotor_io with its functions; the
 * loop (twinrotor_runner.c) calls only these. Two back-ends come with it: UDP
 * (twinrotor_io_udp.c) and a serial line (twinrotor_io_serial.c, the template for a
 * microcontroller bridge); Quanser's HIL SDK is a third, in Python (twinrotor.rt.quanser). */
#ifndef TWINROTOR_IO_H
#define TWINROTOR_IO_H

#include <stdint.h>
#include "twinrotor_proto.h"

typedef struct twinrotor_io twinrotor_io;
struct twinrotor_io {
  void *ctx;
  /* Send START until the measurement of sample 0 arrives, for at most timeout_s: m gets it
   * (n = 4, or 8 with the reading at rest after it). 0 on success, -1 otherwise. */
  int (*start)(twinrotor_io *io, twinrotor_msg *m, double timeout_s);
  /* The newest measurement that has arrived with seq > after (after = TWINROTOR_NONE: any),
   * waiting at most timeout_s for one: 1 got one, 0 none in time, -1 an error. */
  int (*read)(twinrotor_io *io, uint64_t after, twinrotor_msg *m, double timeout_s);
  /* Send the command of sample seq, computed from the measurement ack: 0 sent, -1 an error. */
  int (*write)(twinrotor_io *io, uint64_t seq, uint64_t ack, double t, const double u[2]);
  /* Send STOP and release the transport. */
  void (*close)(twinrotor_io *io);
  long refused; /* messages that arrived malformed (size, magic, kind, count, a NaN, the CRC) */
};

/* UDP to host:port (a dotted IPv4 address or a name; loopback is 127.0.0.1), from
 * bind_host:bind_port (NULL, 0: any). 0 on success, -1 with a message on stderr. */
int twinrotor_udp_open(twinrotor_io *io, const char *host, int port, const char *bind_host,
                       int bind_port);
/* A serial line (termios, raw 8N1) at baud (9600 ... 921600; a pty ignores it). */
int twinrotor_serial_open(twinrotor_io *io, const char *device, long baud);

/* Seconds on CLOCK_MONOTONIC (the loop's clock; the back-ends time their waits with it). */
double twinrotor_now(void);

#endif
"""

_COMMON = r"""#define _POSIX_C_SOURCE 200809L
#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <string.h>
#include <sys/select.h>
#include <sys/time.h>
#include <unistd.h>
#include "twinrotor_io.h"

/* Wait until fd is readable or timeout_s has passed: 1 readable, 0 timed out, -1 error. */
static int wait_readable(int fd, double timeout_s) {
  fd_set set;
  struct timeval tv;
  int r;
  if (timeout_s < 0) timeout_s = 0;
  FD_ZERO(&set);
  FD_SET(fd, &set);
  tv.tv_sec = (time_t) timeout_s;
  tv.tv_usec = (suseconds_t) ((timeout_s - (double) tv.tv_sec) * 1e6);
  r = select(fd + 1, &set, NULL, NULL, &tv);
  if (r < 0 && errno == EINTR) return 0;
  return r < 0 ? -1 : (r > 0);
}
"""

IO_UDP = _COMMON + r"""#include <netdb.h>
#include <sys/socket.h>
#include <sys/types.h>

/* UDP back-end: one connected socket (datagrams from any other address are dropped by the
 * kernel); one message per datagram (twinrotor_proto.h). One instance per process, no
 * allocation. */
typedef struct { int fd; } udp_ctx;
static udp_ctx udp_state;

static int udp_send(twinrotor_io *io, unsigned kind, uint64_t seq, uint64_t ack, double t,
                    const double *v, unsigned n) {
  udp_ctx *c = (udp_ctx *) io->ctx;
  twinrotor_msg m;
  unsigned char buf[TWINROTOR_MAX_MESSAGE];
  size_t len;
  unsigned i;
  m.kind = kind; m.n = n; m.seq = seq; m.ack = ack; m.t = t;
  for (i = 0; i < n; ++i) m.v[i] = v[i];
  len = twinrotor_encode(&m, buf);
  if (send(c->fd, buf, len, 0) != (ssize_t) len) {
    /* nobody listening yet (an ICMP "port unreachable" came back): not an error of ours */
    if (errno == ECONNREFUSED || errno == EAGAIN || errno == EWOULDBLOCK) return 0;
    return -1;
  }
  return 0;
}

static int udp_read(twinrotor_io *io, uint64_t after, twinrotor_msg *m, double timeout_s) {
  udp_ctx *c = (udp_ctx *) io->ctx;
  unsigned char buf[TWINROTOR_MAX_MESSAGE + 1];
  twinrotor_msg tmp;
  double deadline = twinrotor_now() + timeout_s;
  int got = 0;
  for (;;) {
    for (;;) { /* drain: keep the newest */
      ssize_t r = recv(c->fd, buf, sizeof buf, 0);
      if (r < 0) {
        if (errno == EAGAIN || errno == EWOULDBLOCK || errno == ECONNREFUSED) break;
        if (errno == EINTR) continue;
        return -1;
      }
      if (twinrotor_decode(buf, (size_t) r, &tmp) != 0) { io->refused++; continue; }
      if (after != TWINROTOR_NONE && tmp.seq <= after) continue; /* old news */
      if (!got || tmp.seq > m->seq) { *m = tmp; got = 1; }
    }
    if (got) return 1;
    {
      double left = deadline - twinrotor_now();
      int w;
      if (left <= 0) return 0;
      w = wait_readable(c->fd, left);
      if (w < 0) return -1;
    }
  }
}

static int udp_start(twinrotor_io *io, twinrotor_msg *m, double timeout_s) {
  double end = twinrotor_now() + timeout_s;
  while (twinrotor_now() < end) {
    double left = end - twinrotor_now();
    if (udp_send(io, TWINROTOR_START, 0, TWINROTOR_NONE, 0.0, NULL, 0) != 0) return -1;
    if (udp_read(io, TWINROTOR_NONE, m, left < 0.1 ? left : 0.1) == 1 && m->seq == 0) return 0;
  }
  return -1;
}

static int udp_write(twinrotor_io *io, uint64_t seq, uint64_t ack, double t, const double u[2]) {
  return udp_send(io, TWINROTOR_CMD, seq, ack, t, u, 2);
}

static void udp_close(twinrotor_io *io) {
  udp_ctx *c = (udp_ctx *) io->ctx;
  udp_send(io, TWINROTOR_STOP, 0, TWINROTOR_NONE, 0.0, NULL, 0);
  close(c->fd);
}

static int resolve(const char *host, int port, struct sockaddr_storage *out, socklen_t *len) {
  struct addrinfo hints, *res = NULL;
  char service[16];
  memset(&hints, 0, sizeof hints);
  hints.ai_family = AF_INET;
  hints.ai_socktype = SOCK_DGRAM;
  snprintf(service, sizeof service, "%d", port);
  if (getaddrinfo(host, service, &hints, &res) != 0 || res == NULL) return -1;
  memcpy(out, res->ai_addr, res->ai_addrlen);
  *len = (socklen_t) res->ai_addrlen;
  freeaddrinfo(res);
  return 0;
}

int twinrotor_udp_open(twinrotor_io *io, const char *host, int port, const char *bind_host,
                       int bind_port) {
  struct sockaddr_storage addr;
  socklen_t len;
  int fd = socket(AF_INET, SOCK_DGRAM, 0);
  if (fd < 0) { perror("twinrotor_runner: socket"); return -1; }
  if (bind_host || bind_port) {
    if (resolve(bind_host ? bind_host : "0.0.0.0", bind_port, &addr, &len) != 0 ||
        bind(fd, (struct sockaddr *) &addr, len) != 0) {
      fprintf(stderr, "twinrotor_runner: cannot bind %s:%d\n", bind_host ? bind_host : "0.0.0.0",
              bind_port);
      close(fd);
      return -1;
    }
  }
  if (resolve(host, port, &addr, &len) != 0 || connect(fd, (struct sockaddr *) &addr, len) != 0) {
    fprintf(stderr, "twinrotor_runner: cannot reach %s:%d\n", host, port);
    close(fd);
    return -1;
  }
  fcntl(fd, F_SETFL, fcntl(fd, F_GETFL) | O_NONBLOCK);
  udp_state.fd = fd;
  io->ctx = &udp_state;
  io->start = udp_start;
  io->read = udp_read;
  io->write = udp_write;
  io->close = udp_close;
  io->refused = 0;
  return 0;
}
"""

IO_SERIAL = _COMMON + r"""#include <termios.h>

/* Serial back-end (termios, raw 8N1): frames of 0xA5 0x5A, one message (twinrotor_proto.h) and
 * its CRC-16/CCITT-FALSE, little-endian. A microcontroller bridge implements the other end: it
 * answers START and each CMD with a MEAS frame, drops frames whose CRC is wrong. */
typedef struct {
  int fd;
  unsigned char buf[4 * (TWINROTOR_MAX_MESSAGE + 4)];
  size_t len;
} serial_ctx;
static serial_ctx serial_state;

static int write_all(int fd, const unsigned char *p, size_t n) {
  while (n > 0) {
    ssize_t w = write(fd, p, n);
    if (w < 0) {
      if (errno == EINTR) continue;
      if (errno == EAGAIN || errno == EWOULDBLOCK) {
        fd_set set;
        FD_ZERO(&set);
        FD_SET(fd, &set);
        if (select(fd + 1, NULL, &set, NULL, NULL) < 0 && errno != EINTR) return -1;
        continue;
      }
      return -1;
    }
    p += w;
    n -= (size_t) w;
  }
  return 0;
}

static int serial_send(twinrotor_io *io, unsigned kind, uint64_t seq, uint64_t ack, double t,
                       const double *v, unsigned n) {
  serial_ctx *c = (serial_ctx *) io->ctx;
  twinrotor_msg m;
  unsigned char buf[TWINROTOR_MAX_MESSAGE + 4];
  size_t len;
  unsigned i;
  uint16_t crc;
  m.kind = kind; m.n = n; m.seq = seq; m.ack = ack; m.t = t;
  for (i = 0; i < n; ++i) m.v[i] = v[i];
  buf[0] = TWINROTOR_SYNC0;
  buf[1] = TWINROTOR_SYNC1;
  len = twinrotor_encode(&m, buf + 2);
  crc = twinrotor_crc16(buf + 2, len);
  buf[2 + len] = (unsigned char) (crc & 0xFF);
  buf[3 + len] = (unsigned char) (crc >> 8);
  return write_all(c->fd, buf, len + 4);
}

/* One complete frame out of the buffer: 1 (m filled), 0 none yet; bad frames are dropped. */
static int next_frame(twinrotor_io *io, serial_ctx *c, twinrotor_msg *m) {
  for (;;) {
    size_t i = 0, n, size;
    while (i + 1 < c->len && !(c->buf[i] == TWINROTOR_SYNC0 && c->buf[i + 1] == TWINROTOR_SYNC1)) ++i;
    if (i + 1 >= c->len) { /* no sync: keep a last 0xA5 */
      if (c->len && c->buf[c->len - 1] == TWINROTOR_SYNC0) { c->buf[0] = TWINROTOR_SYNC0; c->len = 1; }
      else c->len = 0;
      return 0;
    }
    memmove(c->buf, c->buf + i, c->len - i);
    c->len -= i;
    if (c->len < 2 + TWINROTOR_HEADER) return 0;
    n = (size_t) c->buf[8] | ((size_t) c->buf[9] << 8);
    if (n > TWINROTOR_MAX_VALUES) { io->refused++; memmove(c->buf, c->buf + 1, --c->len); continue; }
    size = 2 + TWINROTOR_HEADER + 8 * n + 2;
    if (c->len < size) return 0;
    {
      uint16_t crc = (uint16_t) (c->buf[size - 2] | (c->buf[size - 1] << 8));
      int ok = crc == twinrotor_crc16(c->buf + 2, size - 4) &&
               twinrotor_decode(c->buf + 2, size - 4, m) == 0;
      if (!ok) { io->refused++; memmove(c->buf, c->buf + 1, --c->len); continue; }
      memmove(c->buf, c->buf + size, c->len - size);
      c->len -= size;
      return 1;
    }
  }
}

static int serial_read(twinrotor_io *io, uint64_t after, twinrotor_msg *m, double timeout_s) {
  serial_ctx *c = (serial_ctx *) io->ctx;
  twinrotor_msg tmp;
  double deadline = twinrotor_now() + timeout_s;
  int got = 0;
  for (;;) {
    for (;;) {
      ssize_t r;
      while (next_frame(io, c, &tmp)) {
        if (after != TWINROTOR_NONE && tmp.seq <= after) continue;
        if (!got || tmp.seq > m->seq) { *m = tmp; got = 1; }
      }
      if (c->len >= sizeof c->buf) c->len = 0; /* garbage that fills the buffer: dropped */
      r = read(c->fd, c->buf + c->len, sizeof c->buf - c->len);
      if (r < 0) {
        if (errno == EAGAIN || errno == EWOULDBLOCK) break;
        if (errno == EINTR) continue;
        return -1;
      }
      if (r == 0) break;
      c->len += (size_t) r;
    }
    if (got) return 1;
    {
      double left = deadline - twinrotor_now();
      if (left <= 0) return 0;
      if (wait_readable(c->fd, left) < 0) return -1;
    }
  }
}

static int serial_start(twinrotor_io *io, twinrotor_msg *m, double timeout_s) {
  double end = twinrotor_now() + timeout_s;
  while (twinrotor_now() < end) {
    double left = end - twinrotor_now();
    if (serial_send(io, TWINROTOR_START, 0, TWINROTOR_NONE, 0.0, NULL, 0) != 0) return -1;
    if (serial_read(io, TWINROTOR_NONE, m, left < 0.1 ? left : 0.1) == 1 && m->seq == 0) return 0;
  }
  return -1;
}

static int serial_write(twinrotor_io *io, uint64_t seq, uint64_t ack, double t, const double u[2]) {
  return serial_send(io, TWINROTOR_CMD, seq, ack, t, u, 2);
}

static void serial_close(twinrotor_io *io) {
  serial_ctx *c = (serial_ctx *) io->ctx;
  serial_send(io, TWINROTOR_STOP, 0, TWINROTOR_NONE, 0.0, NULL, 0);
  tcdrain(c->fd);
  close(c->fd);
}

static speed_t baud_code(long baud) {
  switch (baud) {
    case 9600: return B9600;
    case 19200: return B19200;
    case 38400: return B38400;
    case 57600: return B57600;
    case 115200: return B115200;
#ifdef B230400
    case 230400: return B230400;
#endif
#ifdef B460800
    case 460800: return B460800;
#endif
#ifdef B921600
    case 921600: return B921600;
#endif
    default: return (speed_t) 0;
  }
}

int twinrotor_serial_open(twinrotor_io *io, const char *device, long baud) {
  struct termios tio;
  speed_t speed = baud_code(baud);
  int fd;
  if (speed == (speed_t) 0) {
    fprintf(stderr, "twinrotor_runner: --baud %ld: valid: 9600, 19200, 38400, 57600, 115200, "
            "230400, 460800, 921600\n", baud);
    return -1;
  }
  fd = open(device, O_RDWR | O_NOCTTY | O_NONBLOCK);
  if (fd < 0) { fprintf(stderr, "twinrotor_runner: cannot open %s: %s\n", device, strerror(errno)); return -1; }
  if (tcgetattr(fd, &tio) != 0) {
    fprintf(stderr, "twinrotor_runner: %s is not a serial line: %s\n", device, strerror(errno));
    close(fd);
    return -1;
  }
  tio.c_iflag &= (tcflag_t) ~(IGNBRK | BRKINT | PARMRK | ISTRIP | INLCR | IGNCR | ICRNL | IXON | IXOFF);
  tio.c_oflag &= (tcflag_t) ~OPOST;
  tio.c_lflag &= (tcflag_t) ~(ECHO | ECHONL | ICANON | ISIG | IEXTEN);
  tio.c_cflag &= (tcflag_t) ~(CSIZE | PARENB | CSTOPB);
  tio.c_cflag |= CS8 | CREAD | CLOCAL;
  tio.c_cc[VMIN] = 0;
  tio.c_cc[VTIME] = 0;
  cfsetispeed(&tio, speed);
  cfsetospeed(&tio, speed);
  if (tcsetattr(fd, TCSANOW, &tio) != 0) {
    fprintf(stderr, "twinrotor_runner: cannot configure %s: %s\n", device, strerror(errno));
    close(fd);
    return -1;
  }
  tcflush(fd, TCIOFLUSH);
  serial_state.fd = fd;
  serial_state.len = 0;
  io->ctx = &serial_state;
  io->start = serial_start;
  io->read = serial_read;
  io->write = serial_write;
  io->close = serial_close;
  io->refused = 0;
  return 0;
}
"""

RUNNER_H = r"""/* twinrotor runner: the periodic loop around the exported controller (twinrotor_ctrl.h), as a
 * function a program of your own can call with a back-end of its own (twinrotor_io.h). */
#ifndef TWINROTOR_RUNNER_H
#define TWINROTOR_RUNNER_H

#include "twinrotor_io.h"

typedef struct {
  long n;              /* samples to run */
  double period;       /* the sampling period (s): the controller's */
  int lockstep;        /* 1: wait for each sample's measurement (the plant or the card paces the
                          loop); 0: periodic, woken on CLOCK_MONOTONIC at absolute times */
  double timeout;      /* lock-step: the longest wait for a measurement (s) */
  double budget;       /* periodic: the longest wait after the wake-up for a new measurement (s) */
  double watchdog;     /* input stale for longer than this (s): zero voltages, latched */
  double theta_limit;  /* |pitch| beyond this (rad), or a non-finite reading: zero, latched */
  int rt;              /* ask for SCHED_FIFO and mlockall (one warning each when refused) */
  int priority;        /* the SCHED_FIFO priority */
  double start_timeout;/* the longest wait for the plant's answer to START (s) */
} twinrotor_run_opts;

/* the log's columns, one row of TWINROTOR_NCOL doubles per sample */
enum {
  TWINROTOR_L_K, TWINROTOR_L_T, TWINROTOR_L_Y0, TWINROTOR_L_Y1, TWINROTOR_L_Y2, TWINROTOR_L_Y3,
  TWINROTOR_L_R0, TWINROTOR_L_R1, TWINROTOR_L_U0, TWINROTOR_L_U1, TWINROTOR_L_S0, TWINROTOR_L_S1,
  TWINROTOR_L_STATE, TWINROTOR_L_STALE, TWINROTOR_L_SEQ, TWINROTOR_L_WAKE, TWINROTOR_L_LAT,
  TWINROTOR_L_COMP, TWINROTOR_L_SENT, TWINROTOR_L_RTT, TWINROTOR_L_PER, TWINROTOR_L_MISS,
  TWINROTOR_NCOL
};

/* the loop's state in each sample (column state) */
#define TWINROTOR_RUN 0      /* the controller stepped on a new measurement */
#define TWINROTOR_HOLD 1     /* no new measurement: the last voltages held */
#define TWINROTOR_WATCHDOG 2 /* stale for longer than the watchdog: zero voltages, latched */
#define TWINROTOR_SAFETY 3   /* pitch beyond the limit or a non-finite reading: zero, latched */

typedef struct {
  long samples, misses, stale, holds, watchdog_at, safety_at; /* *_at: the sample, -1 never */
  int sched_fifo, mlocked, status; /* status 0 ok, 1 no answer to START, 2 an I/O error,
                                      3 stopped by a signal */
  long refused;
  double z_final[256];  /* the controller's state at the end (twinrotor_run_nz() entries) */
} twinrotor_run_summary;

/* Run o->n samples; log: o->n rows of TWINROTOR_NCOL doubles (allocated by the caller). */
int twinrotor_run(twinrotor_io *io, const twinrotor_run_opts *o, double *log,
                  twinrotor_run_summary *s);
int twinrotor_run_nz(void);
int twinrotor_run_ncol(void);
/* Ask the loop to stop after this sample (from a signal handler or another thread). */
void twinrotor_run_stop(void);

#endif
"""

RUNNER_C = r"""/* twinrotor runner: the exported controller (twinrotor_ctrl.c) in an absolute-time periodic loop
 * (clock_nanosleep on CLOCK_MONOTONIC, TIMER_ABSTIME), SCHED_FIFO and mlockall when permitted,
 * a timing log per sample, a watchdog and safety limits, over the I/O interface of
 * twinrotor_io.h. Generated by twinrotor export-controller --runner; see README.md. */
#define _POSIX_C_SOURCE 200809L
#include <errno.h>
#include <math.h>
#include <sched.h>
#include <signal.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <time.h>
#include "twinrotor_ctrl.h"
#include "twinrotor_ref.h"
#include "twinrotor_runner.h"

static volatile sig_atomic_t stop_flag = 0;

void twinrotor_run_stop(void) { stop_flag = 1; }
int twinrotor_run_nz(void) { return TWINROTOR_CTRL_NZ; }
int twinrotor_run_ncol(void) { return TWINROTOR_NCOL; }

double twinrotor_now(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (double) ts.tv_sec + 1e-9 * (double) ts.tv_nsec;
}

static double ts_seconds(const struct timespec *ts) {
  return (double) ts->tv_sec + 1e-9 * (double) ts->tv_nsec;
}

static void ts_add(struct timespec *ts, long ns) {
  ts->tv_nsec += ns;
  while (ts->tv_nsec >= 1000000000L) { ts->tv_nsec -= 1000000000L; ts->tv_sec += 1; }
}

static void privileges(const twinrotor_run_opts *o, twinrotor_run_summary *s) {
  s->sched_fifo = s->mlocked = 0;
  if (!o->rt) return;
  {
    struct sched_param sp;
    memset(&sp, 0, sizeof sp);
    sp.sched_priority = o->priority;
    if (sched_setscheduler(0, SCHED_FIFO, &sp) == 0) s->sched_fifo = 1;
    else fprintf(stderr, "twinrotor_runner: warning: SCHED_FIFO not permitted (%s): running "
                 "under the default scheduler, with more jitter\n", strerror(errno));
  }
  if (mlockall(MCL_CURRENT | MCL_FUTURE) == 0) s->mlocked = 1;
  else fprintf(stderr, "twinrotor_runner: warning: mlockall not permitted (%s): pages may be "
               "swapped out, with more jitter\n", strerror(errno));
}

int twinrotor_run(twinrotor_io *io, const twinrotor_run_opts *o, double *log,
                  twinrotor_run_summary *s) {
  static twinrotor_ctrl_state ctrl; /* fixed size, no allocation */
  twinrotor_msg m;
  twinrotor_ctrl_real yc[4], rc[2], uc[2], r0c[2], yr[4];
  double y[4], u[2] = {0.0, 0.0}, r[2], rs[TWINROTOR_REF_NRS > 0 ? TWINROTOR_REF_NRS : 1];
  double t0, prev_wake = 0.0;
  struct timespec next;
  long period_ns = (long) (o->period * 1e9 + 0.5), k, stale = 0;
  uint64_t last_seq;
  int latched = TWINROTOR_RUN, i;

  memset(s, 0, sizeof *s);
  s->watchdog_at = s->safety_at = -1;
  for (k = 0; k < o->n * TWINROTOR_NCOL; ++k) log[k] = NAN; /* touch every page before the loop */
  privileges(o, s);
  stop_flag = 0;
  if (io->start(io, &m, o->start_timeout) != 0) {
    fprintf(stderr, "twinrotor_runner: no answer to START within %g s\n", o->start_timeout);
    s->status = 1;
    return 1;
  }
  for (i = 0; i < 4; ++i) {
    y[i] = m.v[i];
    yr[i] = (twinrotor_ctrl_real) (m.n == 8 ? m.v[4 + i] : m.v[i]);
  }
  last_seq = m.seq;
  twinrotor_ref_init(rs);
  twinrotor_ref_peek(0, rs, r);
  r0c[0] = (twinrotor_ctrl_real) r[0];
  r0c[1] = (twinrotor_ctrl_real) r[1];
  twinrotor_ctrl_init(&ctrl, r0c, yr);
  clock_gettime(CLOCK_MONOTONIC, &next);
  t0 = ts_seconds(&next);
  for (k = 0; k < o->n && !stop_flag; ++k) {
    double *row = log + k * TWINROTOR_NCOL, wake, planned = ts_seconds(&next), tc = NAN, done;
    int fresh = k == 0, state;
    if (!o->lockstep && k > 0) {
      ts_add(&next, period_ns);
      planned = ts_seconds(&next);
      while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, NULL) == EINTR && !stop_flag) {}
    }
    wake = twinrotor_now();
    if (k > 0) {
      int st = io->read(io, last_seq, &m, o->lockstep ? o->timeout : o->budget);
      if (st < 0) { s->status = 2; break; }
      if (st == 1) {
        double now = twinrotor_now() - t0;
        for (i = 0; i < 4; ++i) y[i] = m.v[i];
        last_seq = m.seq;
        fresh = 1;
        /* the round trip of the command this measurement acknowledges, the first time */
        if (m.ack != TWINROTOR_NONE && m.ack < (uint64_t) k) {
          double *acked = log + (long) m.ack * TWINROTOR_NCOL;
          if (isnan(acked[TWINROTOR_L_RTT]) && !isnan(acked[TWINROTOR_L_SENT]))
            acked[TWINROTOR_L_RTT] = now - acked[TWINROTOR_L_SENT];
        }
      }
    }
    stale = fresh ? 0 : stale + 1;
    twinrotor_ref_value(k, rs, r); /* the reference of sample k; its state advances */
    if (latched == TWINROTOR_RUN &&
        (!(fabs(y[0]) <= o->theta_limit) || !isfinite(y[1]) || !isfinite(y[2]) || !isfinite(y[3]))) {
      latched = TWINROTOR_SAFETY;
      s->safety_at = k;
    }
    if (latched == TWINROTOR_RUN && stale > 0 && (double) stale * o->period > o->watchdog) {
      latched = TWINROTOR_WATCHDOG;
      s->watchdog_at = k;
    }
    if (latched != TWINROTOR_RUN) {
      u[0] = u[1] = 0.0;
      state = latched;
    } else if (!fresh) {
      state = TWINROTOR_HOLD; /* no new measurement: the last voltages, held */
      s->holds++;
    } else {
      double c0 = twinrotor_now();
      for (i = 0; i < 4; ++i) yc[i] = (twinrotor_ctrl_real) y[i];
      rc[0] = (twinrotor_ctrl_real) r[0];
      rc[1] = (twinrotor_ctrl_real) r[1];
      twinrotor_ctrl_step(&ctrl, rc, yc, uc);
      u[0] = (double) uc[0];
      u[1] = (double) uc[1];
      tc = twinrotor_now() - c0;
      state = TWINROTOR_RUN;
    }
    row[TWINROTOR_L_SENT] = twinrotor_now() - t0;
    if (io->write(io, (uint64_t) k, last_seq, (double) k * o->period, u) != 0) { s->status = 2; break; }
    done = twinrotor_now();
    row[TWINROTOR_L_K] = (double) k;
    row[TWINROTOR_L_T] = (double) k * o->period;
    for (i = 0; i < 4; ++i) row[TWINROTOR_L_Y0 + i] = y[i];
    row[TWINROTOR_L_R0] = r[0];
    row[TWINROTOR_L_R1] = r[1];
    row[TWINROTOR_L_U0] = u[0];
    row[TWINROTOR_L_U1] = u[1];
    row[TWINROTOR_L_S0] = (double) ctrl.z[TWINROTOR_CTRL_SAT];
    row[TWINROTOR_L_S1] = (double) ctrl.z[TWINROTOR_CTRL_SAT + 1];
    row[TWINROTOR_L_STATE] = (double) state;
    row[TWINROTOR_L_STALE] = (double) stale;
    row[TWINROTOR_L_SEQ] = (double) last_seq;
    row[TWINROTOR_L_WAKE] = wake - t0;
    row[TWINROTOR_L_LAT] = o->lockstep || k == 0 ? NAN : wake - planned;
    row[TWINROTOR_L_COMP] = tc;
    row[TWINROTOR_L_PER] = k == 0 ? NAN : wake - prev_wake;
    /* a deadline miss: this sample's work ended after the next sample's wake-up time */
    row[TWINROTOR_L_MISS] = o->lockstep ? 0.0 : (double) (done > planned + o->period);
    s->misses += (long) row[TWINROTOR_L_MISS];
    if (!fresh) s->stale++;
    prev_wake = wake;
  }
  s->samples = k;
  if (stop_flag && k < o->n && !s->status) s->status = 3;
  u[0] = u[1] = 0.0; /* the rig is left with zero voltages */
  io->write(io, (uint64_t) k, last_seq, (double) k * o->period, u);
  s->refused = io->refused;
  for (i = 0; i < TWINROTOR_CTRL_NZ && i < 256; ++i) s->z_final[i] = (double) ctrl.z[i];
  return s->status;
}

#ifndef TWINROTOR_RUNNER_NO_MAIN
static const char *COLUMNS[TWINROTOR_NCOL] = {
    "k", "t [s]", "theta_meas [rad]", "psi_meas [rad]", "theta_dot_meas [rad/s]",
    "psi_dot_meas [rad/s]", "ref_theta [rad]", "ref_psi [rad]", "u_theta [V]", "u_psi [V]",
    "sat_theta [-]", "sat_psi [-]", "state [-]", "stale [samples]", "meas_seq [-]", "wake [s]",
    "latency [s]", "compute [s]", "sent [s]", "rtt [s]", "period [s]", "miss [-]"};

static void on_signal(int sig) { (void) sig; stop_flag = 1; }

static void usage(void) {
  fprintf(stderr,
          "usage: twinrotor_runner (--udp HOST:PORT [--bind HOST:PORT] | --serial DEVICE [--baud N])\n"
          "         [--samples N | --duration S] [--lockstep] [--timeout S] [--budget S]\n"
          "         [--watchdog S] [--theta-limit RAD] [--no-rt] [--priority P]\n"
          "         [--start-timeout S] [--log FILE.csv] [--summary FILE.json]\n");
}

static int split_host(const char *arg, char *host, size_t size, int *port) {
  const char *colon = strrchr(arg, ':');
  char *end;
  long p;
  if (!colon || (size_t) (colon - arg) >= size) return -1;
  memcpy(host, arg, (size_t) (colon - arg));
  host[colon - arg] = 0;
  p = strtol(colon + 1, &end, 10);
  if (*end || p <= 0 || p > 65535) return -1;
  *port = (int) p;
  return 0;
}

static int number(const char *flag, const char *text, double lo, double hi, double *out) {
  char *end;
  double v = strtod(text, &end);
  if (*end || !(v >= lo && v <= hi)) {
    fprintf(stderr, "twinrotor_runner: error: %s %s: expected a number in [%g, %g]\n", flag, text, lo, hi);
    return -1;
  }
  *out = v;
  return 0;
}

/* SHA-256 (FIPS 180-4) of the log as it is written, for its trailer line: the same last line as
 * every CSV twinrotor writes, "# end of twinrotor log: N rows, sha256 HEX" over every byte
 * before it, so that a log cut short (a full disk, an interrupted copy) is refused by readers. */
typedef struct { uint32_t h[8]; unsigned char b[64]; uint64_t len; size_t nb; } log_sha;

static uint32_t sha_rotr(uint32_t x, int n) { return (x >> n) | (x << (32 - n)); }

static void sha_block(log_sha *s, const unsigned char *p) {
  static const uint32_t K[64] = {
    0x428a2f98u, 0x71374491u, 0xb5c0fbcfu, 0xe9b5dba5u, 0x3956c25bu, 0x59f111f1u, 0x923f82a4u,
    0xab1c5ed5u, 0xd807aa98u, 0x12835b01u, 0x243185beu, 0x550c7dc3u, 0x72be5d74u, 0x80deb1feu,
    0x9bdc06a7u, 0xc19bf174u, 0xe49b69c1u, 0xefbe4786u, 0x0fc19dc6u, 0x240ca1ccu, 0x2de92c6fu,
    0x4a7484aau, 0x5cb0a9dcu, 0x76f988dau, 0x983e5152u, 0xa831c66du, 0xb00327c8u, 0xbf597fc7u,
    0xc6e00bf3u, 0xd5a79147u, 0x06ca6351u, 0x14292967u, 0x27b70a85u, 0x2e1b2138u, 0x4d2c6dfcu,
    0x53380d13u, 0x650a7354u, 0x766a0abbu, 0x81c2c92eu, 0x92722c85u, 0xa2bfe8a1u, 0xa81a664bu,
    0xc24b8b70u, 0xc76c51a3u, 0xd192e819u, 0xd6990624u, 0xf40e3585u, 0x106aa070u, 0x19a4c116u,
    0x1e376c08u, 0x2748774cu, 0x34b0bcb5u, 0x391c0cb3u, 0x4ed8aa4au, 0x5b9cca4fu, 0x682e6ff3u,
    0x748f82eeu, 0x78a5636fu, 0x84c87814u, 0x8cc70208u, 0x90befffau, 0xa4506cebu, 0xbef9a3f7u,
    0xc67178f2u};
  uint32_t w[64], a, b, c, d, e, f, g, h, t1, t2;
  int i;
  for (i = 0; i < 16; ++i)
    w[i] = (uint32_t) p[4 * i] << 24 | (uint32_t) p[4 * i + 1] << 16 | (uint32_t) p[4 * i + 2] << 8 | p[4 * i + 3];
  for (i = 16; i < 64; ++i)
    w[i] = (sha_rotr(w[i - 2], 17) ^ sha_rotr(w[i - 2], 19) ^ (w[i - 2] >> 10)) + w[i - 7] +
           (sha_rotr(w[i - 15], 7) ^ sha_rotr(w[i - 15], 18) ^ (w[i - 15] >> 3)) + w[i - 16];
  a = s->h[0]; b = s->h[1]; c = s->h[2]; d = s->h[3]; e = s->h[4]; f = s->h[5]; g = s->h[6]; h = s->h[7];
  for (i = 0; i < 64; ++i) {
    t1 = h + (sha_rotr(e, 6) ^ sha_rotr(e, 11) ^ sha_rotr(e, 25)) + ((e & f) ^ (~e & g)) + K[i] + w[i];
    t2 = (sha_rotr(a, 2) ^ sha_rotr(a, 13) ^ sha_rotr(a, 22)) + ((a & b) ^ (a & c) ^ (b & c));
    h = g; g = f; f = e; e = d + t1; d = c; c = b; b = a; a = t1 + t2;
  }
  s->h[0] += a; s->h[1] += b; s->h[2] += c; s->h[3] += d; s->h[4] += e; s->h[5] += f; s->h[6] += g; s->h[7] += h;
}

static void sha_init(log_sha *s) {
  static const uint32_t H0[8] = {0x6a09e667u, 0xbb67ae85u, 0x3c6ef372u, 0xa54ff53au,
                                 0x510e527fu, 0x9b05688cu, 0x1f83d9abu, 0x5be0cd19u};
  memcpy(s->h, H0, sizeof H0);
  s->len = 0;
  s->nb = 0;
}

static void sha_update(log_sha *s, const char *data, size_t n) {
  const unsigned char *p = (const unsigned char *) data;
  s->len += n;
  while (n--) {
    s->b[s->nb++] = *p++;
    if (s->nb == 64) { sha_block(s, s->b); s->nb = 0; }
  }
}

static void sha_hex(log_sha *s, char out[65]) {
  uint64_t bits = s->len * 8;
  int i;
  unsigned char pad = 0x80, zero = 0, len[8];
  sha_update(s, (const char *) &pad, 1);
  while (s->nb != 56) sha_update(s, (const char *) &zero, 1);
  for (i = 0; i < 8; ++i) len[i] = (unsigned char) (bits >> (56 - 8 * i));
  sha_update(s, (const char *) len, 8);
  for (i = 0; i < 8; ++i) sprintf(out + 8 * i, "%08lx", (unsigned long) s->h[i]);
}

/* fputs that also hashes: the log's every byte before its trailer */
static int log_put(FILE *f, log_sha *s, const char *text) {
  size_t n = strlen(text);
  sha_update(s, text, n);
  return fwrite(text, 1, n, f) == n ? 0 : -1;
}

static int write_log(const char *path, const double *log, long n) {
  FILE *f = fopen(path, "w");
  log_sha sha;
  char line[128], hex[65];
  long k;
  int c, bad = 0;
  if (!f) { perror(path); return -1; }
  sha_init(&sha);
  snprintf(line, sizeof line, "# twinrotor runner log: %s, sampled at %.17g s\n", TWINROTOR_CTRL_NAME,
           TWINROTOR_CTRL_DT);
  bad |= log_put(f, &sha, line);
  for (c = 0; c < TWINROTOR_NCOL; ++c) {
    bad |= log_put(f, &sha, c ? "," : "");
    bad |= log_put(f, &sha, COLUMNS[c]);
  }
  bad |= log_put(f, &sha, "\n");
  for (k = 0; k < n; ++k)
    for (c = 0; c < TWINROTOR_NCOL; ++c) {
      snprintf(line, sizeof line, "%.17g%c", log[k * TWINROTOR_NCOL + c], c + 1 < TWINROTOR_NCOL ? ',' : '\n');
      bad |= log_put(f, &sha, line);
    }
  sha_hex(&sha, hex);
  fprintf(f, "# end of twinrotor log: %ld rows, sha256 %s\n", n, hex);
  return fclose(f) == 0 && !bad ? 0 : -1;
}

static int write_summary(const char *path, const twinrotor_run_summary *s, const twinrotor_run_opts *o) {
  FILE *f = fopen(path, "w");
  int i;
  if (!f) { perror(path); return -1; }
  fprintf(f, "{\"controller\": \"%s\", \"dt\": %.17g, \"lockstep\": %d, \"samples\": %ld, "
          "\"samples_requested\": %ld, \"misses\": %ld, \"stale\": %ld, \"holds\": %ld, "
          "\"watchdog_at\": %ld, \"safety_at\": %ld, \"sched_fifo\": %d, \"mlockall\": %d, "
          "\"rt_requested\": %d, \"refused\": %ld, \"status\": %d, \"z_final\": [",
          TWINROTOR_CTRL_NAME, TWINROTOR_CTRL_DT, o->lockstep, s->samples, o->n, s->misses,
          s->stale, s->holds, s->watchdog_at, s->safety_at, s->sched_fifo, s->mlocked, o->rt,
          s->refused, s->status);
  for (i = 0; i < TWINROTOR_CTRL_NZ; ++i) fprintf(f, "%s%.17g", i ? ", " : "", s->z_final[i]);
  fprintf(f, "]}\n");
  return fclose(f) == 0 ? 0 : -1;
}

int main(int argc, char **argv) {
  twinrotor_run_opts o;
  twinrotor_run_summary s;
  twinrotor_io io;
  const char *udp = NULL, *bind_arg = NULL, *serial = NULL, *log_path = NULL, *summary = NULL;
  double v, baud = 115200;
  char host[256], bhost[256];
  int port = 0, bport = 0, a, status;
  double *log;
  struct sigaction sa;

  memset(&o, 0, sizeof o);
  o.n = (long) (TWINROTOR_CTRL_DURATION / TWINROTOR_CTRL_DT + 0.5);
  o.period = TWINROTOR_CTRL_DT;
  o.timeout = 1.0;
  o.budget = 0.5 * TWINROTOR_CTRL_DT;
  o.watchdog = 0.05;
  o.theta_limit = TWINROTOR_CTRL_THETA_LIMIT;
  o.rt = 1;
  o.priority = 80;
  o.start_timeout = 5.0;
  for (a = 1; a < argc; ++a) {
    const char *f = argv[a], *x = a + 1 < argc ? argv[a + 1] : NULL;
    int takes = 1;
    if (!strcmp(f, "--lockstep")) { o.lockstep = 1; takes = 0; }
    else if (!strcmp(f, "--no-rt")) { o.rt = 0; takes = 0; }
    else if (!strcmp(f, "--help") || !strcmp(f, "-h")) { usage(); return 0; }
    else if (!x) { fprintf(stderr, "twinrotor_runner: error: %s needs a value\n", f); usage(); return 2; }
    else if (!strcmp(f, "--udp")) udp = x;
    else if (!strcmp(f, "--bind")) bind_arg = x;
    else if (!strcmp(f, "--serial")) serial = x;
    else if (!strcmp(f, "--log")) log_path = x;
    else if (!strcmp(f, "--summary")) summary = x;
    else if (!strcmp(f, "--baud")) { if (number(f, x, 1, 1e7, &baud)) return 2; }
    else if (!strcmp(f, "--samples")) { if (number(f, x, 1, 1e9, &v)) return 2; o.n = (long) v; }
    else if (!strcmp(f, "--duration")) { if (number(f, x, 1e-9, 1e7, &v)) return 2; o.n = (long) (v / o.period + 0.5); if (o.n < 1) o.n = 1; }
    else if (!strcmp(f, "--timeout")) { if (number(f, x, 1e-6, 3600, &o.timeout)) return 2; }
    else if (!strcmp(f, "--budget")) { if (number(f, x, 0, 1, &o.budget)) return 2; }
    else if (!strcmp(f, "--watchdog")) { if (number(f, x, 0, 3600, &o.watchdog)) return 2; }
    else if (!strcmp(f, "--theta-limit")) { if (number(f, x, 0, 10, &o.theta_limit)) return 2; }
    else if (!strcmp(f, "--start-timeout")) { if (number(f, x, 0, 3600, &o.start_timeout)) return 2; }
    else if (!strcmp(f, "--priority")) { if (number(f, x, 1, 99, &v)) return 2; o.priority = (int) v; }
    else { fprintf(stderr, "twinrotor_runner: error: unknown option %s\n", f); usage(); return 2; }
    a += takes;
  }
  if ((udp != NULL) == (serial != NULL)) {
    fprintf(stderr, "twinrotor_runner: error: give one of --udp HOST:PORT and --serial DEVICE\n");
    usage();
    return 2;
  }
  if (udp && split_host(udp, host, sizeof host, &port)) {
    fprintf(stderr, "twinrotor_runner: error: --udp %s: expected HOST:PORT\n", udp);
    return 2;
  }
  if (bind_arg && split_host(bind_arg, bhost, sizeof bhost, &bport)) {
    fprintf(stderr, "twinrotor_runner: error: --bind %s: expected HOST:PORT\n", bind_arg);
    return 2;
  }
  log = malloc(sizeof(double) * (size_t) o.n * TWINROTOR_NCOL); /* before the loop, once */
  if (!log) { fprintf(stderr, "twinrotor_runner: error: no memory for a log of %ld samples\n", o.n); return 2; }
  if (udp ? twinrotor_udp_open(&io, host, port, bind_arg ? bhost : NULL, bport)
          : twinrotor_serial_open(&io, serial, (long) baud)) { free(log); return 2; }
  memset(&sa, 0, sizeof sa);
  sa.sa_handler = on_signal;
  sigaction(SIGINT, &sa, NULL);
  sigaction(SIGTERM, &sa, NULL);
  status = twinrotor_run(&io, &o, log, &s);
  io.close(&io);
  if (log_path && write_log(log_path, log, s.samples)) status = status ? status : 2;
  if (summary && write_summary(summary, &s, &o)) status = status ? status : 2;
  fprintf(stderr, "twinrotor_runner: %ld of %ld samples, %ld deadline misses, %ld stale, "
          "SCHED_FIFO %s, mlockall %s%s%s\n", s.samples, o.n, s.misses, s.stale,
          s.sched_fifo ? "on" : "off", s.mlocked ? "on" : "off",
          s.watchdog_at >= 0 ? ", watchdog tripped" : "", s.safety_at >= 0 ? ", safety limit tripped" : "");
  free(log);
  return status;
}
#endif
"""

#: The C files of the runner program, in link order (the controller's and the reference's too).
SOURCES = ("twinrotor_runner.c", "twinrotor_ctrl.c", "twinrotor_ref.c", "twinrotor_io_udp.c",
           "twinrotor_io_serial.c")

MAKEFILE = """# twinrotor runner: cc (C99 + POSIX), libm only. `make`, then ./twinrotor_runner --help
CC ?= cc
CFLAGS ?= -std=c99 -O2 -ffp-contract=off -Wall -Wextra -pedantic
SRC = """ + " ".join(SOURCES) + """

twinrotor_runner: $(SRC) *.h
\t$(CC) $(CFLAGS) -o $@ $(SRC) -lm

clean:
\trm -f twinrotor_runner
"""
