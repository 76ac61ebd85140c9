"""FMI 2.0 co-simulation FMUs of the exported controller and of the derived plant.

:func:`export_controller_fmu` packs the controller of :mod:`twinrotor.codegen.controller` at its
sample time: inputs ``r_theta``, ``r_psi``, ``theta``, ``psi``, ``theta_dot``, ``psi_dot`` (rad,
rad/s), outputs ``u_theta``, ``u_psi`` (V). Its outputs depend directly on its inputs (declared in
the model structure): set the inputs of t_k, read u_k, then ``fmi2DoStep(t_k, dt)`` commits the
controller's state of that sample, which is how the loop runs it (u_k from y_k).
``fmi2ExitInitializationMode`` initialises the controller from the inputs set by then (r_0, y_0).

:func:`export_plant_fmu` packs the derived model with the configuration's plant and rig options
(rotor lag, stops, Coulomb friction, encoders: fixed at export, they shape the code): inputs
``u_theta``, ``u_psi`` (V, limited to the amplifier's range as the loop limits them) and the
disturbance torques ``d_theta``, ``d_psi`` (N m), held over a step; outputs ``theta``, ``psi``,
``theta_dot``, ``psi_dot`` (the state), ``theta_meas``, ``psi_meas`` (the encoders' reading, the
angles themselves with ideal sensors) and ``v_theta``, ``v_psi`` (the rotors' thrust voltages);
with the configuration's I/O delay (``sim.io_delay`` = d, the rig's: :mod:`twinrotor.model.timing`)
the voltages set for step k act over step k + d, the initial thrust voltages before;
``fmi2DoStep`` integrates one RK4 step of ``sim.dt`` (the loop's own step function,
:func:`twinrotor.model.hardware.plant_step`). Every parameter the generated code takes as an
input is a tunable parameter (``plant.*``, ``actuator.*``, ``stops.restitution``,
``friction.coulomb_*``, ``sensor.counts_*``, ``sensor.noise_*``, ``sensor.bias_*``), bounded by its
declared range; the initial angles and thrust voltages are fixed parameters.

Both FMUs step at ``sim.dt`` only (``canHandleVariableCommunicationStepSize`` false, the step in
``DefaultExperiment``), refuse bad input with ``fmi2Error`` and a message naming it
(:mod:`twinrotor.rt.fmu_c`), and carry a Linux x86-64 binary and their C sources
(``sources/``, compiled with the FMI 2.0 headers). The headers come from FMPy (the optional extra
``twinrotor[fmi]``) at build time.
"""

from __future__ import annotations

import hashlib
import math
import shutil
import subprocess
import tempfile
import zipfile
from pathlib import Path
from xml.sax.saxutils import escape

import casadi as ca
import numpy as np

import twinrotor
from twinrotor.codegen.build import compiler
from twinrotor.codegen.controller import clean_c, controller_files, controller_functions
from twinrotor.codegen.sources import generate_c
from twinrotor.errors import TwinrotorInputError
from twinrotor.model.derive import rk4_with_rate
from twinrotor.model.hardware import HW_KEYS, encoder, plant_step
from twinrotor.model.plant import PARAM_NAMES, RANGES, UNITS
from twinrotor.rt.fmu_c import WRAPPER

__all__ = ["export_controller_fmu", "export_plant_fmu", "fmi_headers", "FMU_CFLAGS",
           "CONTROLLER_VARIABLES", "PLANT_IO"]

#: Flags of the FMU's binary (the loop's bits: no FMA contraction).
FMU_CFLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-fPIC", "-shared", "-Wall", "-Wextra")
#: The controller FMU's variables: (name, causality, unit, description).
CONTROLLER_VARIABLES = (
    ("r_theta", "input", "rad", "pitch reference"), ("r_psi", "input", "rad", "yaw reference"),
    ("theta", "input", "rad", "measured pitch"), ("psi", "input", "rad", "measured yaw"),
    ("theta_dot", "input", "rad/s", "pitch rate (read only by the exact estimator)"),
    ("psi_dot", "input", "rad/s", "yaw rate (read only by the exact estimator)"),
    ("u_theta", "output", "V", "pitch motor voltage"), ("u_psi", "output", "V", "yaw motor voltage"))
#: The plant FMU's inputs and outputs.
PLANT_IO = (
    ("u_theta", "input", "V", "pitch motor voltage"), ("u_psi", "input", "V", "yaw motor voltage"),
    ("d_theta", "input", "N.m", "disturbance torque on pitch"),
    ("d_psi", "input", "N.m", "disturbance torque on yaw"),
    ("theta", "output", "rad", "pitch angle"), ("psi", "output", "rad", "yaw angle"),
    ("theta_dot", "output", "rad/s", "pitch rate"), ("psi_dot", "output", "rad/s", "yaw rate"),
    ("theta_meas", "output", "rad", "pitch as the encoder reads it"),
    ("psi_meas", "output", "rad", "yaw as the encoder reads it"),
    ("v_theta", "output", "V", "pitch rotor's thrust voltage"),
    ("v_psi", "output", "V", "yaw rotor's thrust voltage"))

# twinrotor's units as FMI unit names and SI base-unit exponents
_UNIT = {"rad": ("rad", {"rad": 1}), "rad/s": ("rad/s", {"rad": 1, "s": -1}),
         "V": ("V", {"kg": 1, "m": 2, "s": -3, "A": -1}), "N m": ("N.m", {"kg": 1, "m": 2, "s": -2}),
         "N.m": ("N.m", {"kg": 1, "m": 2, "s": -2}), "m/s^2": ("m/s2", {"m": 1, "s": -2}),
         "N m/V": ("N.m/V", {"s": 1, "A": 1}),
         "N m s/rad": ("N.m.s/rad", {"kg": 1, "m": 2, "s": -1, "rad": -1}),
         "kg": ("kg", {"kg": 1}), "m": ("m", {"m": 1}), "kg m^2": ("kg.m2", {"kg": 1, "m": 2}),
         "s": ("s", {"s": 1}), "-": ("1", {}), "counts/rev": ("1/rev", {"rad": -1})}


def fmi_headers() -> Path:
    """The directory of FMPy's FMI 2.0 headers (``fmi2Functions.h``); refused in one line
    without FMPy."""
    try:
        import fmpy
    except ImportError:
        raise TwinrotorInputError("an FMU needs the FMI 2.0 headers, which FMPy provides: "
                                  "pip install 'twinrotor[fmi]'") from None
    d = Path(fmpy.__file__).parent / "c-code"
    if not (d / "fmi2Functions.h").exists():
        raise TwinrotorInputError(f"FMPy {fmpy.__version__} at {d.parent} has no fmi2Functions.h")
    return d


def _var(name, causality, unit, desc, start, lo=-math.inf, hi=math.inf):
    return {"name": name, "causality": causality, "unit": unit, "desc": desc,
            "start": float(start), "min": lo, "max": hi}


# ------------------------------------------------------------------------------------------------
def export_controller_fmu(scheme, config, path) -> Path:
    """Write the controller of ``scheme`` under ``config`` as an FMI 2.0 co-simulation FMU at
    ``path`` (module docstring); returns the path.

    Parameters
    ----------
    scheme : str or Scheme
    config : Config
    path : str or path
        The ``.fmu`` file (written atomically).

    Returns
    -------
    Path
    """
    ex = controller_functions(scheme, config)
    files = controller_files(ex)
    r0 = (config.value("sim.ref_pitch"), config.value("sim.ref_yaw"))
    from twinrotor.params import start_angle

    starts = (*r0, start_angle(config), config.value("sim.psi0"), 0.0, 0.0, 0.0, 0.0)
    variables = [_var(n, c, u, d, s) for (n, c, u, d), s in zip(CONTROLLER_VARIABLES, starts)]
    hooks = r"""#include "twinrotor_ctrl.h"
typedef struct { twinrotor_ctrl_state ctrl; } model_t;
static twinrotor_ctrl_state scratch; /* the outputs' step, not committed (one call at a time) */

static void model_start(inst_t *c) {
  twinrotor_ctrl_init(&c->m.ctrl, c->v, c->v + 2);
}

static void model_outputs(inst_t *c) {
  scratch = c->m.ctrl;
  twinrotor_ctrl_step(&scratch, c->v, c->v + 2, c->v + 6);
}

static void model_step(inst_t *c) {
  double u[2];
  twinrotor_ctrl_step(&c->m.ctrl, c->v, c->v + 2, u);
}
"""
    model = f"twinrotor_ctrl_{_ident(ex.scheme)}"
    desc = (f"twinrotor controller '{ex.scheme}' sampled at {ex.dt:g} s (the exported C of "
            f"export-controller); the configuration's parameters baked in")
    deps = {"u_theta": range(1, 7), "u_psi": range(1, 7)}
    sources = {"twinrotor_ctrl.c": files["twinrotor_ctrl.c"],
               "twinrotor_ctrl.h": files["twinrotor_ctrl.h"]}
    return _pack(path, model, desc, variables, hooks, sources, ex.dt, config, deps, "discrete")


def export_plant_fmu(config, path) -> Path:
    """Write the derived plant with the configuration's plant and rig options as an FMI 2.0
    co-simulation FMU at ``path`` (module docstring); returns the path.

    Parameters
    ----------
    config : Config
    path : str or path
        The ``.fmu`` file (written atomically).

    Returns
    -------
    Path
    """
    from twinrotor.closed_loop import closed_loop
    from twinrotor.components import PARAMS
    from twinrotor.params import start_angle

    config.validate()
    loop = closed_loop("pid", config)
    P = loop.vector(config)
    get = lambda k: float(loop.P.get(P, k))  # noqa: E731
    true = config.true_plant()
    u_trim = _trim(config)
    variables = [_var(n, c, u, d, 0.0) for n, c, u, d in PLANT_IO]
    x0 = (start_angle(config), config.value("sim.psi0"))
    params = [(f"plant.{n}", getattr(true, n), UNITS[n], f"plant parameter {n}", *RANGES[n])
              for n in PARAM_NAMES]
    for k in HW_KEYS + ("sensor.counts_pitch", "sensor.counts_yaw", "sensor.noise_pitch",
                        "sensor.noise_yaw", "sensor.bias_pitch", "sensor.bias_yaw"):
        p = PARAMS[k]
        params.append((k, get(k), p.unit, p.doc, p.lo if p.lo is not None else -1e12,
                       p.hi if p.hi is not None else 1e12))
    variables += [_var(n, "tunable", u, d, s, lo, hi) for n, s, u, d, lo, hi in params]
    variables += [_var("theta0", "fixed", "rad", "initial pitch", x0[0], -math.pi / 2, math.pi / 2),
                  _var("psi0", "fixed", "rad", "initial yaw", x0[1], -1e6, 1e6),
                  _var("v_theta0", "fixed", "V", "initial pitch thrust voltage", u_trim[0], -1e6, 1e6),
                  _var("v_psi0", "fixed", "V", "initial yaw thrust voltage", u_trim[1], -1e6, 1e6)]
    n_io, n_p = len(PLANT_IO), len(PARAM_NAMES)
    n_hw = len(HW_KEYS)
    # the plant's functions with the tunable parameters as inputs
    x, v, u_in, d = ca.SX.sym("x", 4), ca.SX.sym("v", 2), ca.SX.sym("u", 2), ca.SX.sym("d", 2)
    p, hw, sens = ca.SX.sym("p", n_p), ca.SX.sym("hw", n_hw), ca.SX.sym("sens", 6)
    ns = ca.SX.sym("ns", 2)
    i_umax = [PARAM_NAMES.index("u_p_max"), PARAM_NAMES.index("u_y_max")]
    u = ca.fmin(ca.fmax(u_in, -p[i_umax]), p[i_umax])
    dt = get("sim.dt")
    if loop.lag or loop.stops or loop.coulomb:
        x_next, v_next, _ = plant_step(loop.lag, loop.stops, loop.coulomb)(
            x, v if loop.lag else u, u, d, p, hw, dt)
        if not loop.lag:
            v_next = u
    else:
        x_next = rk4_with_rate()(x, u, d, p, dt)[0]
        v_next = u
    step = ca.Function("pf_step", [x, v, u_in, d, p, hw], [x_next, v_next],
                       ["x", "v", "u", "d", "p", "hw"], ["x_next", "v_next"])
    if loop.encoder:
        meas, ns_next = encoder()(x[0:2], ns, sens[0:2], sens[2:4], sens[4:6])
    else:
        meas, ns_next = x[0:2], ns
    measure = ca.Function("pf_measure", [x, ns, sens], [meas, ns_next], ["x", "ns", "sens"],
                          ["y", "ns_next"])
    code = clean_c(generate_c([step, measure], "twinrotor_plant_fmu", with_header=True)[
        "twinrotor_plant_fmu.c"])
    header = generate_c([step, measure], "twinrotor_plant_fmu", with_header=True)[
        "twinrotor_plant_fmu.h"]
    ns0 = (get("sensor.ns0_a"), get("sensor.ns0_b")) if loop.encoder else (0.0, 0.0)
    P0 = n_io  # the first parameter's value reference
    delay = int(config.value("sim.io_delay"))
    hooks = f"""#include "twinrotor_plant_fmu.h"
#define IO_DELAY {delay}  /* sim.io_delay: an input reaches the plant this many steps later */
typedef struct {{ double x[4], v[2], ns[2], y[2], q[2 * IO_DELAY + 2]; }} model_t;
#define VR_P {P0}
#define VR_HW {P0 + n_p}
#define VR_SENS {P0 + n_p + n_hw}
#define VR_X0 {P0 + n_p + n_hw + 6}

static int call(int (*f)(const casadi_real**, casadi_real**, casadi_int*, casadi_real*, int),
                const double **arg, double **res) {{
  casadi_int iw[64];
  casadi_real w[4096];
  return f(arg, res, iw, w, 0);
}}

static void measure(inst_t *c) {{
  const double *arg[3];
  double *res[2], ns[2];
  arg[0] = c->m.x; arg[1] = c->m.ns; arg[2] = c->v + VR_SENS;
  res[0] = c->m.y; res[1] = ns;
  call(pf_measure, arg, res);
  c->m.ns[0] = ns[0];
  c->m.ns[1] = ns[1];
}}

static void model_start(inst_t *c) {{
  c->m.x[0] = c->v[VR_X0];
  c->m.x[1] = c->v[VR_X0 + 1];
  c->m.x[2] = c->m.x[3] = 0.0;
  c->m.v[0] = c->v[VR_X0 + 2];
  c->m.v[1] = c->v[VR_X0 + 3];
  for (int i = 0; i < IO_DELAY; ++i) {{ /* the voltages held before t = 0 are on their way */
    c->m.q[2 * i] = c->v[VR_X0 + 2];
    c->m.q[2 * i + 1] = c->v[VR_X0 + 3];
  }}
  c->m.ns[0] = {ns0[0]!r};
  c->m.ns[1] = {ns0[1]!r};
  measure(c); /* the reading of sample 0, as the loop's first sample reads it */
}}

static void model_outputs(inst_t *c) {{
  int i;
  for (i = 0; i < 4; ++i) c->v[4 + i] = c->m.x[i];
  c->v[8] = c->m.y[0];
  c->v[9] = c->m.y[1];
  c->v[10] = c->m.v[0];
  c->v[11] = c->m.v[1];
}}

static void model_step(inst_t *c) {{
  const double *arg[6];
  double *res[2], xn[4], vn[2], ua[2];
  int i;
  ua[0] = c->v[0];
  ua[1] = c->v[1];
  if (IO_DELAY > 0) {{ /* the input of IO_DELAY steps before; this one joins the queue */
    ua[0] = c->m.q[0];
    ua[1] = c->m.q[1];
    for (i = 0; i + 2 < 2 * IO_DELAY; ++i) c->m.q[i] = c->m.q[i + 2];
    c->m.q[2 * IO_DELAY - 2] = c->v[0];
    c->m.q[2 * IO_DELAY - 1] = c->v[1];
  }}
  arg[0] = c->m.x; arg[1] = c->m.v; arg[2] = ua; arg[3] = c->v + 2;
  arg[4] = c->v + VR_P; arg[5] = c->v + VR_HW;
  res[0] = xn; res[1] = vn;
  call(pf_step, arg, res);
  for (i = 0; i < 4; ++i) c->m.x[i] = xn[i];
  c->m.v[0] = vn[0];
  c->m.v[1] = vn[1];
  measure(c);
}}
"""
    if max(step.sz_w(), measure.sz_w()) > 4096 or max(step.sz_iw(), measure.sz_iw()) > 64:
        raise RuntimeError("the plant's generated code needs larger work arrays")
    hwo = [k for k, _ in loop.build if k.endswith(".model")]
    opts = ", ".join(f"{k} = {config.value(k)}" for k in hwo)
    desc = (f"twinrotor plant: the derived model of the 2-DOF helicopter, RK4 at {dt:g} s; {opts}"
            + (f"; I/O delay {delay} step{'s' if delay > 1 else ''} (sim.io_delay: the voltages of "
               f"step k act over step k + {delay}, the trim's before)" if delay else ""))
    deps = {n: () for n, c, _, _ in PLANT_IO if c == "output"}
    sources = {"twinrotor_plant_fmu.c": code, "twinrotor_plant_fmu.h": header}
    return _pack(path, "twinrotor_plant", desc, variables, hooks, sources, dt, config, deps,
                 "continuous")


def _trim(config):
    """The loop's initial thrust voltages: the trim voltages of the controller's model that hold
    the rig at rest before t = 0 (zero without ``sim.start_trimmed``), as the plant server
    starts (:attr:`twinrotor.rt.plant.PlantSide.start`)."""
    from twinrotor.rt.plant import PlantSide

    ps = PlantSide(config)
    return np.array(ps.start(ps.P)[3], dtype=float).ravel()


def _ident(name):
    from twinrotor.components import c_identifier

    return c_identifier(name)


def _units_xml(variables) -> str:
    names = {}
    for v in variables:
        fmi, base = _UNIT.get(v["unit"], _UNIT.get(v["unit"].replace(".", " "), ("1", {})))
        v["fmi_unit"] = fmi
        names[fmi] = base
    out = ["  <UnitDefinitions>"]
    for name, base in sorted(names.items()):
        attrs = "".join(f' {k}="{e}"' for k, e in base.items())
        out.append(f'    <Unit name="{escape(name)}"><BaseUnit{attrs}/></Unit>')
    out.append("  </UnitDefinitions>")
    return "\n".join(out)


def _model_description(model, desc, variables, dt, config, deps, out_variability, guid):
    units = _units_xml(variables)
    rows = []
    for vr, v in enumerate(variables):
        caus = {"input": "input", "output": "output", "fixed": "parameter",
                "tunable": "parameter"}[v["causality"]]
        if v["causality"] == "input":
            attrs, real = 'causality="input" variability="continuous"', f'start="{v["start"]!r}"'
        elif v["causality"] == "output":
            attrs, real = (f'causality="output" variability="{out_variability}" '
                           'initial="calculated"', "")
        else:
            var = "tunable" if v["causality"] == "tunable" else "fixed"
            attrs = f'causality="{caus}" variability="{var}" initial="exact"'
            real = f'start="{v["start"]!r}"'
        bounds = "".join(f' {k}="{v[k]!r}"' for k in ("min", "max") if math.isfinite(v[k]))
        rows.append(f'    <ScalarVariable name="{escape(v["name"])}" valueReference="{vr}" '
                    f'description="{escape(v["desc"])}" {attrs}>\n'
                    f'      <Real unit="{escape(v["fmi_unit"])}" {real}{bounds}/>\n'
                    "    </ScalarVariable>")
    index = {v["name"]: i + 1 for i, v in enumerate(variables)}
    outs = []
    for v in variables:
        if v["causality"] == "output":
            dep = " ".join(str(i) for i in deps.get(v["name"], ()))
            outs.append(f'      <Unknown index="{index[v["name"]]}" dependencies="{dep}"/>')
    duration = config.value("sim.duration")
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="{escape(model)}" guid="{guid}"
  description="{escape(desc)}" generationTool="twinrotor {twinrotor.__version__}"
  variableNamingConvention="flat" numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="{model}" canHandleVariableCommunicationStepSize="false"
    canBeInstantiatedOnlyOncePerProcess="false" canNotUseMemoryManagementFunctions="true"
    canGetAndSetFMUstate="false" canSerializeFMUstate="false"
    providesDirectionalDerivative="false"/>
{units}
  <DefaultExperiment startTime="0" stopTime="{duration!r}" stepSize="{dt!r}"/>
  <ModelVariables>
{chr(10).join(rows)}
  </ModelVariables>
  <ModelStructure>
    <Outputs>
{chr(10).join(outs)}
    </Outputs>
    <InitialUnknowns>
{chr(10).join(outs)}
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
"""


def _pack(path, model, desc, variables, hooks, sources, dt, config, deps, out_variability):
    cc = compiler()
    if cc is None:
        raise TwinrotorInputError("an FMU's binary needs a C compiler (set CC or install gcc)")
    headers = fmi_headers()
    path = Path(path)
    if path.suffix != ".fmu":
        raise TwinrotorInputError(f"--fmu {path}: the file must end in .fmu")
    if path.exists() and path.is_dir():
        raise TwinrotorInputError(f"--fmu {path}: is a directory")
    h = hashlib.sha256()
    for name in sorted(sources):
        h.update(name.encode() + b"\0" + sources[name].encode())
    h.update(hooks.encode() + repr(variables).encode())
    digest = h.hexdigest()
    guid = "{%s-%s-%s-%s-%s}" % (digest[:8], digest[8:12], digest[12:16], digest[16:20], digest[20:32])
    for v in variables:
        v.setdefault("fmi_unit", "1")
    md = _model_description(model, desc, variables, dt, config, deps, out_variability, guid)
    names = ", ".join(f'"{v["name"]}"' for v in variables)
    caus = ", ".join({"input": "C_INPUT", "output": "C_OUTPUT", "fixed": "C_FIXED",
                      "tunable": "C_TUNABLE"}[v["causality"]] for v in variables)
    num = lambda x: ("-HUGE_VAL" if x < 0 else "HUGE_VAL") if not math.isfinite(x) else repr(float(x))  # noqa: E731
    wrapper = WRAPPER % {
        "model": model, "model_files": ", ".join(sorted(sources)), "includes": "",
        "nv": len(variables), "guid": guid, "dt": float(dt), "names": names, "causality": caus,
        "mins": ", ".join(num(v["min"]) for v in variables),
        "maxs": ", ".join(num(v["max"]) for v in variables),
        "starts": ", ".join(num(v["start"]) for v in variables),
        "model_decl": hooks.split("\nstatic", 1)[0],
        "model_code": "static" + hooks.split("\nstatic", 1)[1]}
    srcs = {**sources, "fmu.c": wrapper}
    with tempfile.TemporaryDirectory(prefix="twinrotor-fmu-") as tmp:
        t = Path(tmp)
        for name, text in srcs.items():
            (t / name).write_text(text)
        lib = t / f"{model}.so"
        proc = subprocess.run([cc[0], *FMU_CFLAGS, f"-I{headers}", "-o", str(lib),
                               *(str(t / n) for n in srcs if n.endswith(".c")), "-lm"],
                              capture_output=True, text=True, timeout=600)
        if proc.returncode != 0:
            raise RuntimeError(f"compiling the FMU {model} failed: {proc.stderr.strip()[-2000:]}")
        tmp_fmu = t / "out.fmu"
        with zipfile.ZipFile(tmp_fmu, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.writestr("modelDescription.xml", md)
            zf.write(lib, f"binaries/linux64/{model}.so")
            for name, text in sorted(srcs.items()):
                zf.writestr(f"sources/{name}", text)
            zf.writestr("documentation/README.txt", _doc(model, desc, variables, dt))
        from twinrotor.outdir import atomic_path

        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as dst:
            shutil.copyfile(tmp_fmu, dst)
    return path


def _doc(model, desc, variables, dt):
    lines = [f"{model}: {desc}.", "", f"FMI 2.0 co-simulation, fixed step {dt:g} s "
             "(fmi2DoStep with any other step size returns fmi2Error).", "",
             "Variables (value reference, name, causality, unit):"]
    for vr, v in enumerate(variables):
        lines.append(f"  {vr:3d} {v['name']:28s} {v['causality']:8s} {v['fmi_unit']}")
    lines += ["", "sources/: the C of this FMU (fmu.c wraps the model's code); compile it with the "
              "FMI 2.0 headers (fmi2Functions.h), e.g. cc -std=c99 -shared -fPIC -I<headers> "
              "sources/*.c -lm."]
    return "\n".join(lines) + "\n"
