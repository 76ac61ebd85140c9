"""The timing of the sampled loop: the I/O delay of the commands, the jitter of the sampling
instant and missed deadlines.

By default the loop is ideal: at t_k = k dt the controller reads y_k and the plant holds the
command u_k computed from it over [t_k, t_{k+1}). Two build options (they shape the generated
loop) and three run-time parameters make it a real-time loop:

I/O delay (``sim.io_delay`` = d, whole samples, build option)
    The command computed from y_k reaches the plant d samples later: the plant holds u_{k-d} over
    [t_k, t_{k+1}) (a 1 kHz real-time loop typically has one sample of I/O latency: the command
    is written at the next sample). The commands on their way are loop state, a z^-d chain
    (the block ``io.`` of the loop state: ``loop.u_prev_*`` is u_{k-1}, ``io.u_delay<i>_*`` is
    u_{k-i} for i = 2..d), so the generated C, the SIMD lanes, the VM, the linear analysis
    (``twinrotor margins``: z^-d states in the discrete loop) and the logs all see it. The
    controller knows only its own commands: its ``ctx.u_prev`` is the command it computed at the
    previous sample; the torque a sensor reads (``afc.torque = true``) is that of the voltage the
    plant holds (``io.u_plant_*``, the voltage of the previous sample at the plant). The log's
    ``u_theta``/``u_psi`` are the commands (what the controller wrote, as a rig's log records
    them), ``v_theta``/``v_psi`` the voltages that drive the thrust (the delayed commands, or
    without a rotor lag the held voltage itself), ``tau_*`` the torques they make.

Sampling jitter (``sim.jitter_model``, build option: ``ideal`` | ``uniform``)
    ``uniform``: sample k is taken a wake-up latency e_k after t_k, e_k uniform on
    [0, ``sim.jitter`` dt] (a timer wakes late, never early), independent from sample to sample;
    the measurement is that of the state at t_k + e_k and the new command reaches the plant at
    t_k + e_k, so the plant holds the previous voltage over [t_k, t_k + e_k) and the new one
    over [t_k + e_k, t_{k+1}) (two RK4 steps per sample, of e_k and dt - e_k). The controller
    still assumes the nominal period dt. With probability ``sim.jitter_miss`` a sample misses its
    deadline: its command is not written, and the plant keeps the voltage it held (the
    controller's state and its chain of commands advance as usual: it computed, too late). The
    draws come from the loop's own MINSTD generator (two draws per sample, seeded by
    ``sim.jitter_seed``), written with exact double arithmetic as the random disturbance's:
    identical streams in the VM, the generated C, the lanes and numpy. With ``sim.jitter`` = 0
    and ``sim.jitter_miss`` = 0 the loop equals the ideal one exactly. The linear analysis is of
    the nominal timing; the jitter's effect is measured by Monte-Carlo runs over the seed
    (``scripts/timing_study.py``).

The latency adds a mean delay of ``sim.jitter`` dt / 2 besides its spread. A scheme that runs
several times per sample (``afc.substeps`` > 1) and the non-causal zero-delay AFC
(``afc.delay = 0``) run with the ideal timing only.
"""

from __future__ import annotations

import functools

import casadi as ca

from twinrotor.components import Param, Size
from twinrotor.errors import TwinrotorInputError

__all__ = ["TIMING_PARAMS", "TIMING_BUILD", "MAX_IO_DELAY", "check_timing", "timing_size",
           "timing_state_names",
           "delay_names", "timing_draw", "JITTER_SEED_OFFSET"]

#: The largest I/O delay (samples): each sample of delay is two more states of the loop.
MAX_IO_DELAY = 50
#: The timing generator of seed s starts where the random disturbance's seed s + this offset
#: would (:func:`twinrotor.disturbances.seed_state`): the two streams of equal seeds differ.
JITTER_SEED_OFFSET = 2 ** 30

_M = 2147483647.0  # MINSTD modulus 2^31 - 1
_A = 16807.0

TIMING_PARAMS = (
    Param("sim.io_delay", 0, "samples", "I/O delay: the command computed from y_k reaches the "
          "plant at sample k + io_delay (a z^-d chain of commands in the loop state; 0: the "
          "ideal loop)", integer=True, lo=0, hi=MAX_IO_DELAY, build=True,
          why="each sample of delay is two more states of the generated loop"),
    Param("sim.jitter_model", "ideal", "-", "the sampling instant: ideal (at t_k, never late) or "
          "uniform (a wake-up latency uniform on [0, sim.jitter dt], deadline misses with "
          "probability sim.jitter_miss)", choices=("ideal", "uniform"), build=True),
    Param("sim.jitter", 0.0, "-", "the largest wake-up latency of a sample as a fraction of dt "
          "(sim.jitter_model = uniform)", lo=0.0, hi=1.0, hi_open=True,
          why="a sample is taken before the next one is due"),
    Param("sim.jitter_miss", 0.0, "-", "probability that a sample misses its deadline: its "
          "command is not written and the plant keeps its voltage (sim.jitter_model = uniform)",
          lo=0.0, hi=1.0),
    Param("sim.jitter_seed", 0, "-", "seed of the timing generator (sim.jitter_model = uniform)",
          integer=True, lo=0, hi=2 ** 31 - 2, vector=False, why="a seed of the MINSTD generator"),
)
#: The build options of the loop's timing.
TIMING_BUILD = tuple(p.key for p in TIMING_PARAMS if p.build)


def check_timing(v) -> None:
    """Cross-field checks of the timing parameters (``v`` a mapping key -> value)."""
    if v["sim.jitter_model"] == "ideal":
        for key in ("sim.jitter", "sim.jitter_miss"):
            if v[key] != 0:
                raise TwinrotorInputError(f"{key} = {v[key]:g} needs sim.jitter_model = uniform "
                                          "(the ideal timing has no jitter and misses no deadline)")
    timed = v["sim.io_delay"] > 0 or v["sim.jitter_model"] != "ideal"
    if timed and v["afc.substeps"] > 1:
        raise TwinrotorInputError(
            f"afc.substeps = {v['afc.substeps']} runs with the ideal timing only; set "
            "sim.io_delay = 0 and sim.jitter_model = ideal, or afc.substeps = 1")
    if timed and v["afc.delay"] == 0:
        raise TwinrotorInputError(
            "afc.delay = 0 (this sample's torque, a non-causal bound) runs with the ideal timing "
            "only; set sim.io_delay = 0 and sim.jitter_model = ideal, or afc.delay = 1")


def timing_size(build) -> tuple:
    """What the timing adds to the generated loop under the build options ``build``
    (:meth:`twinrotor.components.Component.generated_size`'s parts): the chain of
    ``sim.io_delay`` commands (about 4 operations a sample of delay: 200 at 50 on the rig) and,
    with jitter, a second RK4 step and the generator (about 310)."""
    d = int(build.get("sim.io_delay", 0))
    out = (Size(6 * d + (20 if d else 0), driver="sim.io_delay"),) if d else ()
    if build.get("sim.jitter_model", "ideal") != "ideal":
        out += (Size(400, driver="sim.jitter_model"),)
    return out


def delay_names(delay: int) -> tuple[str, ...]:
    """The chain's states beyond ``loop.u_prev_*``: u_{k-i} for i = 2..delay, per axis."""
    return tuple(f"u_delay{i}_{ax}" for i in range(2, int(delay) + 1) for ax in ("theta", "psi"))


def timing_state_names(delay: int, jitter: bool) -> tuple[str, ...]:
    """The loop's timing state (block ``io.``): the chain of commands (:func:`delay_names`), the
    voltage the plant held over the previous sample (``u_plant_*``, with a delay or jitter) and
    the timing generator (``jit_rng``, with jitter); empty for the ideal loop."""
    names = delay_names(delay)
    if delay > 0 or jitter:
        names += ("u_plant_theta", "u_plant_psi")
    if jitter:
        names += ("jit_rng",)
    return names


@functools.lru_cache(maxsize=None)
def timing_draw() -> ca.Function:
    """``timing_draw(rng, jitter, dt, miss) -> (latency, missed, rng_next)``: one sample's
    wake-up latency (s), uniform on [0, jitter dt], and whether it misses its deadline (1 with
    probability ``miss``), from two MINSTD draws (module docstring)."""
    rng, jitter, dt, miss = (ca.SX.sym(n) for n in ("rng", "jitter", "dt", "miss"))
    s1 = _minstd(rng)
    s2 = _minstd(s1)
    latency = jitter * dt * ((s1 - 1) / (_M - 2))  # [0, jitter dt]
    missed = s2 / _M < miss  # s2 / M in (0, 1): never with 0, always with 1
    return ca.Function("timing_draw", [rng, jitter, dt, miss], [latency, missed, s2],
                       ["rng", "jitter", "dt", "miss"], ["latency", "missed", "rng_next"])


def _minstd(s):
    x = _A * s  # < 2^46: exact in double
    return x - _M * ca.floor(x / _M)
