"""The controller alone as embedded C99: what runs on the rig's real-time target.

:func:`export_controller` writes, for one scheme and configuration, a self-contained C99 source
and header (and a README) with the API::

    void twinrotor_ctrl_init(twinrotor_ctrl_state *s, const double r0[2], const double y0[4]);
    void twinrotor_ctrl_step(twinrotor_ctrl_state *s, const double r[2], const double y[4],
                             double u[2]);

with ``r`` = [r_theta, r_psi] the references (rad) of this sample, an argument of every step (the
caller generates them: a setpoint, a square wave, a trajectory), and ``r0`` those of the first
sample, which init needs because a scheme's initial state may depend on the initial error (the
loop's own init reads the reference at t = 0 the same way).

The controller is the loop's own (:attr:`twinrotor.closed_loop.ClosedLoop.controller`): the
rate/acceleration estimator and the scheme's step (fuzzy tables included), then the saturation at
the amplifier limits of the configuration's plant. Every parameter is baked in as a constant
(CasADi folds them into the expressions); the state struct has a fixed size and holds the
controller's state, the voltages it commanded last, the saturation flags, the sample counter and
the work arrays of the generated code, so a step allocates nothing and touches nothing but the
struct (and its arguments). The generated file comes from CasADi's code generator, its internal
symbols prefixed ``twinrotor_ctrl_``; the only mutable memory is the struct. The loop's I/O delay
(``sim.io_delay``) and jitter are the rig's, not the controller's: the README states those the
controller was simulated with, and how a plant server reproduces the delay.

What cannot run on a rig is refused before anything is written: a step that reads the true
rotor torque (``afc.torque = true`` needs a torque sensor; ``command`` or ``model`` compute T'
from the applied voltages), a zero-delay AFC (``afc.delay = 0``: an algebraic loop through the
plant model), an AFC faster than the controller's sample (``afc.substeps`` > 1) and a step that
reads the reference's rate or acceleration (``ctx.r_dot``, ``ctx.r_ddot``: a reference
feed-forward such as ``pid.r_ff``): the exported step is given r alone, and the loop's r_rate input
is held at 0, so such a controller would run without its feed-forward. Whether a step reads them
is decided by CasADi's sparsity of (c_next, u) in r_rate with the configuration's parameters
folded in, so a feed-forward whose gain is 0 is accepted.
"""

from __future__ import annotations

import re
from pathlib import Path

import casadi as ca
import numpy as np

from twinrotor.closed_loop import closed_loop
from twinrotor.codegen.size import check_function, check_loop
from twinrotor.codegen.sources import generate_c
from twinrotor.errors import TwinrotorInputError
from twinrotor.outdir import write_text

__all__ = ["ControllerExport", "controller_functions", "controller_files", "export_controller",
           "clean_c", "EXPORT_FILES", "PRECISIONS", "single_precision"]

#: The files :func:`export_controller` writes.
EXPORT_FILES = ("twinrotor_ctrl.c", "twinrotor_ctrl.h", "README.md")
#: The arithmetic of the exported controller: C double (the default, the loop's own bits) or
#: float (``single``: float32 state and arithmetic, for microcontrollers without a double FPU).
PRECISIONS = ("double", "single")
_PREFIX = "twinrotor_ctrl"
#: C99 <math.h> functions and their float forms (``single``).
_MATH = ("sin", "cos", "tan", "asin", "acos", "atan", "atan2", "sinh", "cosh", "tanh", "exp",
         "log", "log10", "sqrt", "floor", "ceil", "fabs", "fmod", "fmin", "fmax", "pow", "erf",
         "round", "trunc", "copysign", "hypot", "cbrt", "expm1", "log1p")


class ControllerExport:
    """The exported controller's CasADi functions and layout (:func:`controller_functions`).

    Attributes
    ----------
    init : casadi.Function
        ``init(r0, y0) -> z0``.
    step : casadi.Function
        ``step(z, r, y) -> (z_next, u)``.
    names : tuple
        The entries of z: the controller state ``c.*``, ``u_prev_*``, ``sat_*``, ``k``.
    reads_rates : bool
        Whether the step reads y's rate entries (only the ``exact`` estimator does).
    dt : float
        The sampling period it was built for (s).
    """

    def __init__(self, init, step, names, reads_rates, dt, scheme, config):
        self.init, self.step, self.names = init, step, names
        self.reads_rates, self.dt, self.scheme, self.config = reads_rates, dt, scheme, config


def controller_functions(scheme, config) -> ControllerExport:
    """The exported controller of ``scheme`` under ``config`` as CasADi functions (module
    docstring); refuses what cannot run on a rig."""
    config.validate()
    loop = closed_loop(scheme, config)
    loop.scheme.validate(config)
    check_loop(loop)  # from the build options, before anything is built
    name = loop.scheme.name
    if loop.n_substeps > 1:
        raise TwinrotorInputError(f"{name}: afc.substeps = {loop.n_substeps}: the exported "
                                  "controller runs once per sample; set afc.substeps = 1")
    if loop.uses_now:
        raise TwinrotorInputError(f"{name}: afc.delay = 0 solves an algebraic loop through the "
                                  "plant model, which a controller alone cannot; set afc.delay = 1")
    f = loop.controller
    P = loop.vector(config)
    ins = [ca.SX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
    args = list(ins)
    args[6] = ca.DM(P)  # the configuration's parameters: the choices they make are folded in
    c_of, u_of = f.call(args)[:2]
    u_of = ca.Function("u_of", ins, [c_of, u_of])
    if u_of.sparsity_jac(f.index_in("tau_meas"), 1).nnz():
        raise TwinrotorInputError(
            f"{name}: its AFC reads the true rotor torque (afc.torque = true), which the rig cannot "
            "measure; set afc.torque = command or model (--rig quanser sets model)")
    i_rate = f.index_in("r_rate")
    if u_of.sparsity_jac(i_rate, 0).nnz() or u_of.sparsity_jac(i_rate, 1).nnz():
        raise TwinrotorInputError(
            f"{name}: its step reads the reference's rate or acceleration (ctx.r_dot, ctx.r_ddot: "
            "a reference feed-forward such as pid.r_ff), which the exported step, given r alone, "
            "does not have; set its gain to 0 (pid.r_ff = 0) to export it")
    nc = len(loop.c)
    names = tuple(f"c.{n}" for n in loop.c.names) + ("u_prev_theta", "u_prev_psi", "sat_theta",
                                                    "sat_psi", "k")
    z, r, y = ca.SX.sym("z", len(names)), ca.SX.sym("r", 2), ca.SX.sym("y", 4)
    c, u_prev, sat, k = z[:nc], z[nc:nc + 2], z[nc + 2:nc + 4], z[nc + 4]
    zero = ca.DM.zeros(2)
    # r_rate = [r_dot, r_ddot] = 0: the exported step is given r alone (refused above if read)
    c_next, u_cmd, _ = f(c, y, r, zero, sat, k, P, 0, zero, zero, u_prev, ca.DM.zeros(4))
    u_max = config.plant.u_max
    u = ca.fmin(ca.fmax(u_cmd, -u_max), u_max)
    sat_next = ca.if_else(u_cmd > u_max, 1, 0) - ca.if_else(u_cmd < -u_max, 1, 0)
    z_next = ca.vertcat(c_next, u, sat_next, k + 1)
    # one common-subexpression pass over both outputs: u and z_next share the step (a pass per
    # output would write the shared part twice)
    both = ca.cse(ca.vertcat(z_next, u))
    step = ca.Function(f"{_PREFIX}_step_cs", [z, r, y], [both[:len(names)], both[len(names):]],
                       ["z", "r", "y"], ["z_next", "u"])
    check_function(step, f"the exported controller of {name}", loop.scheme, dict(loop.build))
    reads_rates = _reads(step, (2, 3))
    r0, y0 = ca.SX.sym("r0", 2), ca.SX.sym("y0", 4)
    L = loop.P
    c0 = loop.controller_init(y0, r0, P)
    nom = config.plant
    mgl = nom.m_h * nom.g * nom.l_cm
    u0 = L.get(P, "sim.start_trimmed") * ca.mtimes(np.linalg.inv(nom.K),
                                                   ca.vertcat(mgl * ca.cos(y0[0]), 0))
    z0 = ca.vertcat(c0, u0, zero, 0)
    init = ca.Function(f"{_PREFIX}_init_cs", [r0, y0], [z0], ["r0", "y0"], ["z0"])
    return ControllerExport(init, step, names, reads_rates, config.value("sim.dt"), name, config)


def _reads(step, entries) -> bool:
    """Whether an output of ``step`` depends on the entries ``entries`` of its input y."""
    i = step.index_in("y")
    cols = set(step.sparsity_jac(i, 0).get_col()) | set(step.sparsity_jac(i, 1).get_col())
    return any(e in cols for e in entries)


def controller_files(ex: ControllerExport, precision: str = "double") -> dict[str, str]:
    """``{filename: text}`` of :data:`EXPORT_FILES` for the exported controller ``ex`` in the
    arithmetic ``precision`` (:data:`PRECISIONS`)."""
    if precision not in PRECISIONS:
        raise TwinrotorInputError(f"precision {precision!r}: valid: {', '.join(PRECISIONS)}")
    opts = {"casadi_real": "float"} if precision == "single" else {}
    code = generate_c([ex.init, ex.step], _PREFIX, with_header=False, options=opts)[f"{_PREFIX}.c"]
    if precision == "single":
        code = single_precision(code)
    sizes = {fn.name(): (fn.sz_arg(), fn.sz_res(), fn.sz_iw(), fn.sz_w()) for fn in (ex.init, ex.step)}
    return {f"{_PREFIX}.c": _c_source(code, ex, sizes, precision),
            f"{_PREFIX}.h": _header(ex, sizes, precision), "README.md": _readme(ex, precision)}


def single_precision(code: str) -> str:
    """CasADi's C with ``casadi_real`` float made float throughout: every <math.h> call its
    float form (``cosf``), every floating literal a float literal (``2.5f``), so that no
    operation is done in double (``-Wdouble-promotion`` is clean)."""
    code = re.sub(r"\b(" + "|".join(_MATH) + r")\(", r"\1f(", code)
    lit = re.compile(r"(?<![\w.])((?:\d+\.\d*|\.\d+)(?:[eE][+-]?\d+)?|\d+[eE][+-]?\d+)(?![\w.])")
    out = []
    for line in code.splitlines(keepends=True):
        stripped = line.lstrip()
        if stripped.startswith(("/*", "*", "#")):
            out.append(line)
        else:
            out.append(lit.sub(r"\1f", line))
    return "".join(out)


def export_controller(controller, config=None, *, out, precision: str = "double") -> list[Path]:
    """Write the controller alone as C99: :data:`EXPORT_FILES` in the directory ``out``.

    ``twinrotor_ctrl_init(s, r0, y0)`` and ``twinrotor_ctrl_step(s, r, y, u)``, with the reference
    ``r = [pitch, yaw]`` (rad) an argument of each step, the configuration's parameters baked in,
    a fixed-size state and no allocation; the README in ``out`` lists the sizes and the calls.

    Parameters
    ----------
    controller : str or Scheme
        The scheme (a registered name, a user file or a Scheme).
    config : Config or mapping, optional
        The configuration whose parameters are baked in (e.g. ``Config.rig("quanser")``;
        default: the defaults, the paper's idealised loop).
    out : str or path
        The directory (created if missing); keyword only.
    precision : {"double", "single"}
        The C type of the state and the arithmetic: ``double`` (the loop's own bits) or ``float``
        (``single``: float32 throughout, for a microcontroller; ``twinrotor.rt.precision``
        measures its difference over a run).

    Returns
    -------
    list of Path
        The paths written: the C source, its header and the README.

    Raises
    ------
    TwinrotorInputError
        ``out`` exists and is not a directory, or a scheme whose step reads what the exported
        controller cannot have (the reference's rate or acceleration).

    Examples
    --------
    >>> import twinrotor as tr
    >>> paths = tr.export_controller("pid-afc", tr.Config.rig("quanser"), out="ctrl")  # doctest: +SKIP
    >>> [p.name for p in paths]                                                         # doctest: +SKIP
    ['twinrotor_ctrl.c', 'twinrotor_ctrl.h', 'README.md']
    """
    from twinrotor.params import Config

    ex = controller_functions(controller, Config.of(config))
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise TwinrotorInputError(f"--out {out}: exists and is not a directory")
    files = controller_files(ex, precision)
    try:
        out.mkdir(parents=True, exist_ok=True)
        paths = []
        for fname, text in files.items():
            p = out / fname
            write_text(p, text)
            paths.append(p)
    except OSError as exc:
        raise TwinrotorInputError(f"--out {out}: cannot write ({exc.strerror})") from None
    return paths


def clean_c(code: str) -> str:
    """CasADi's C, quiet under -Wall -Wextra: unused parameters cast to void."""
    sig = re.compile(r"^(.*\((?:const )?casadi_real\*\* arg, casadi_real\*\* res, casadi_int\* iw, "
                     r"casadi_real\* w, int mem\)\s*\{)$", re.M)
    code = sig.sub(r"\1\n  (void) iw; (void) w; (void) mem;", code)
    code = re.sub(r"^(CASADI_SYMBOL_EXPORT void \w+_release\(int mem\)\s*\{)$",
                  r"\1\n  (void) mem;", code, flags=re.M)
    return code


def _c_source(code, ex, sizes, precision="double") -> str:
    n_arg = max(s[0] for s in sizes.values())
    n_res = max(s[1] for s in sizes.values())
    real = "float" if precision == "single" else "double"
    return (_banner(ex, precision) + "\n" + clean_c(code) + f"""

/* ---- the API (twinrotor_ctrl.h) ---------------------------------------------------------- */
#include "{_PREFIX}.h"

void twinrotor_ctrl_init(twinrotor_ctrl_state *s, const {real} r0[2], const {real} y0[4]) {{
  const casadi_real* arg[{n_arg}];
  casadi_real* res[{n_res}];
  arg[0] = r0;
  arg[1] = y0;
  res[0] = s->z;
  {_PREFIX}_init_cs(arg, res, s->iw, s->w, 0);
}}

void twinrotor_ctrl_step(twinrotor_ctrl_state *s, const {real} r[2], const {real} y[4],
                         {real} u[2]) {{
  const casadi_real* arg[{n_arg}];
  casadi_real* res[{n_res}];
  int i;
  arg[0] = s->z;
  arg[1] = r;
  arg[2] = y;
  res[0] = s->z_next;
  res[1] = u;
  {_PREFIX}_step_cs(arg, res, s->iw, s->w, 0);
  for (i = 0; i < TWINROTOR_CTRL_NZ; ++i) s->z[i] = s->z_next[i];
}}
""")


def _banner(ex, precision="double") -> str:
    what = " in single precision (float32)" if precision == "single" else ""
    return (f"/* twinrotor controller '{ex.scheme}'{what}, sampled at {ex.dt:g} s: generated by "
            f"twinrotor export-controller.\n * Parameters baked in; see README.md. */\n")


def _header(ex, sizes, precision="double") -> str:
    n_iw = max(s[2] for s in sizes.values())
    n_w = max(s[3] for s in sizes.values())
    nz = len(ex.names)
    idx = {n: i for i, n in enumerate(ex.names)}
    real = "float" if precision == "single" else "double"
    rates = ("the rate entries y[2], y[3] are read (the exact estimator: give measured rates)"
             if ex.reads_rates else "y[2], y[3] are ignored (the controller estimates the rates "
             "from the angles)")
    single = ("\n * Single precision: float32 state and arithmetic (the sample counter is exact "
              "up to 2^24\n * samples, 4.6 h at 1 kHz)." if precision == "single" else "")
    return f"""/* twinrotor controller '{ex.scheme}' (C99): one call per sample of {ex.dt:g} s.
 * r = [r_theta, r_psi] (rad): the references of this sample (pitch, yaw), given by the caller at
 * every step; their rates are not used.
 * y = [theta, psi, theta_dot, psi_dot] (rad, rad/s): {rates}.
 * u = [u_theta, u_psi] (V), saturated at +/-{ex.config.plant.u_p_max:g} V and
 * +/-{ex.config.plant.u_y_max:g} V.{_notes(ex, " * ", " * ")}{single} */
#ifndef TWINROTOR_CTRL_H
#define TWINROTOR_CTRL_H

#define TWINROTOR_CTRL_NAME "{ex.scheme}"
#define TWINROTOR_CTRL_NZ {nz}
#define TWINROTOR_CTRL_DT {ex.dt!r}
/* indices into z */
#define TWINROTOR_CTRL_U_PREV {idx["u_prev_theta"]}
#define TWINROTOR_CTRL_SAT {idx["sat_theta"]}
#define TWINROTOR_CTRL_K {idx["k"]}

typedef {real} twinrotor_ctrl_real;  /* the controller's arithmetic */

typedef struct {{
  {real} z[TWINROTOR_CTRL_NZ];      /* controller state, last voltages (V), saturation flags,
                                       sample counter */
  {real} z_next[TWINROTOR_CTRL_NZ];
  long long iw[{max(n_iw, 1)}];               /* work arrays of the generated code */
  {real} w[{max(n_w, 1)}];
}} twinrotor_ctrl_state;

/* At rest, before the first sample: r0 the references of the first sample (rad; the initial
 * state may depend on the initial error), y0 the measured [theta, psi, theta_dot, psi_dot]. */
void twinrotor_ctrl_init(twinrotor_ctrl_state *s, const {real} r0[2], const {real} y0[4]);
/* One sample: the references r (rad) and the measurements y in, the voltages u (V) out. */
void twinrotor_ctrl_step(twinrotor_ctrl_state *s, const {real} r[2], const {real} y[4],
                         {real} u[2]);

#endif
"""


def _notes(ex, first, rest) -> str:
    """The scheme's export notes (:meth:`~twinrotor.controllers.base.Scheme.export_notes`),
    wrapped, on new lines: the first prefixed ``first``, the others ``rest``."""
    import textwrap

    text = closed_loop(ex.scheme, ex.config).scheme.export_notes(ex.config)
    lines = textwrap.wrap(text, 94 - len(rest)) if text else []
    return "".join("\n" + (first if i == 0 else rest) + line for i, line in enumerate(lines))


def _timing(ex) -> str:
    """The loop timing the controller was simulated and analysed with (``sim.io_delay``,
    ``sim.jitter*``: :mod:`twinrotor.model.timing`), for the README."""
    import textwrap

    v = ex.config.value
    d = int(v("sim.io_delay"))
    if d == 0:
        text = ("Timing: simulated with the ideal loop (`sim.io_delay = 0`): the command returned "
                "by a step acts on the plant at once, until the next step.")
    else:
        text = (f"Timing: simulated and analysed with an I/O delay of {d} "
                f"sample{'s' if d > 1 else ''} (`sim.io_delay = {d}`, {d * ex.dt * 1e3:g} ms): "
                f"the command returned by step k reaches the plant at step k + {d}, as the rig's "
                "I/O does; the controller does not add it (its state holds only its own last "
                "command). A plant server or test harness that is to reproduce `twinrotor "
                f"simulate` applies the command of step k over step k + {d}, and before the first "
                "command arrives the voltages held before t = 0 (the trim voltages, or 0 V from "
                "rest on the stop).")
    if v("sim.jitter_model") != "ideal":
        text += (f" The simulation also jittered the sampling instant (latency uniform on [0, "
                 f"{v('sim.jitter'):g} dt], deadline misses with probability "
                 f"{v('sim.jitter_miss'):g}): properties of the loop that runs it, not of this "
                 "code.")
    return "\n  ".join(textwrap.wrap(text, 92))


def _readme(ex, precision="double") -> str:
    cfg = ex.config
    keys = [k for k in sorted(cfg.overrides())]
    over = ", ".join(f"`{k} = {cfg.overrides()[k]!r}`" for k in keys) or "none (the defaults)"
    return f"""# twinrotor controller `{ex.scheme}`

Generated by `twinrotor export-controller`. Files: `twinrotor_ctrl.c` (C99, self-contained:
the controller, its estimator and lookup tables, every parameter a constant) and
`twinrotor_ctrl.h` (the API).

Configuration (what differs from the library's defaults): {over}.

## Calling it from a {1 / ex.dt:g} Hz loop

```c
#include "twinrotor_ctrl.h"

static twinrotor_ctrl_state ctrl;      /* fixed size, no allocation anywhere */

void on_start(const double r0[2], const double y0[4]) {{  /* at rest, before the first sample */
    twinrotor_ctrl_init(&ctrl, r0, y0);
}}

void every_{ex.dt * 1e3:g}_ms(const double r[2], const double y[4], double u[2]) {{
    twinrotor_ctrl_step(&ctrl, r, y, u);  /* r: references (rad); y: measured angles (rad)
                                             and rates; u: volts */
}}
```

- Call `twinrotor_ctrl_step` exactly once every {ex.dt:g} s: the estimator, the PID's
  integral and derivative and the AFC are discretised for that period.{_notes(ex, "- ", "  ")}
- {_timing(ex)}
- `y = [theta, psi, theta_dot, psi_dot]` in rad and rad/s, pitch 0 with the beam horizontal,
  positive with the front rotor up; yaw positive counter-clockwise seen from above (the signs of
  the paper's assumptions). {"The rates are read." if ex.reads_rates else "The rates are ignored: the controller estimates them from the angles."}
  On a Quanser rig with QUARC: the encoder counts times 2 pi / 4096 (pitch) and 2 pi / 8192
  (yaw), with the pitch offset of the rest position (-40.5 deg on the lower stop) added.
- `u` is the amplifier command in volts, already limited to +/-{cfg.plant.u_p_max:g} V (pitch)
  and +/-{cfg.plant.u_y_max:g} V (yaw); divide by the amplifier's gain if it takes a
  normalised command.
- `r = [r_theta, r_psi]` are the references of this sample in rad (pitch, yaw; the same signs
  as y), an argument of every step: a fixed setpoint, a square wave or any trajectory your loop
  generates. Only r is read, not its rate or acceleration (a controller that would need them, a
  reference feed-forward, is refused by the export). `r0` of init is the reference of the first
  sample (the PID schemes start their previous error at r0 - y0). The configuration's
  `sim.ref_*` and `ref.*` are not baked in: the reference is yours.
- In QUARC or Simulink Coder: compile the two files into an S-function or a C-caller block
  running at {ex.dt:g} s, or call them from any real-time loop of your own.

Build: `cc -std=c99 -O2 -c twinrotor_ctrl.c` (links against libm only).{_single_note(precision)}
"""


def _single_note(precision) -> str:
    if precision != "single":
        return ""
    return ("\n\nSingle precision: `twinrotor_ctrl_real` is `float`; the state, the work arrays "
            "and every\noperation are float32 (`cosf`, `2.5f`: `-Wdouble-promotion` is clean), "
            "and the file compiles\nwith `-ffreestanding` (it needs libm's float functions "
            "only). The sample counter is\nexact up to 2^24 samples (4.6 h at 1 kHz). "
            "`twinrotor export-controller --precision single`\nprints its difference to the "
            "double-precision controller over a run.")
