"""The plant side of the loop, without its controller: what the plant server and the SIL run.

:class:`PlantSide` takes the closed loop of a configuration (:func:`twinrotor.closed_loop.closed_loop`)
apart at the controller: the plant with the rig's hardware (rotor lag, stops, friction:
:func:`twinrotor.model.hardware.plant_step`), the measurement (the encoders,
:meth:`~twinrotor.closed_loop.ClosedLoop.measure`), the disturbance block and the sample counter,
as two CasADi Functions of the loop's own pieces:

``ps_start(P) -> (zp0, y0, y_rest, u_trim)``
    the plant at rest at the configured start (the loop's ``cl_init``), the measurement of sample 0
    (``y0``, noisy where the sensors are), the reading at rest the controller's init takes
    (``y_rest``, without noise, as the loop's init reads it) and the trim voltages that hold it
    there before t = 0 (what the plant applies until the first command arrives);
``ps_cmd(zp, u, w_ext, P) -> (zp_next, y_next, row)``
    one sample: the voltages ``u`` (saturated at the amplifier limits, as the loop saturates
    them) and this sample's disturbance held while RK4 integrates, then the measurement of the
    next sample; ``row`` is what the loop logs of the plant in this sample (:data:`ROW`).

The loop's timing is kept: the controller reads y_k, commands u_k, and u_k and d_k act over
[t_k, t_k+1]. So a run that feeds ``ps_cmd`` the exported controller's voltages of y_k, sample after
sample (the plant server in lock-step), is :func:`twinrotor.simulate`'s run (a test: 1e-9).
The library (:meth:`PlantSide.compiled`) is the CasADi C of the two Functions with a small driver,
built with the pinned flags in the verified cache (:func:`twinrotor.codegen.build.build_shared`)
and called through ctypes with the parameter vector ``P`` as an input, so one build serves every
configuration of the same build options.
"""

from __future__ import annotations

import ctypes
import functools

import casadi as ca

from twinrotor.closed_loop import closed_loop
from twinrotor.codegen.build import build_shared
from twinrotor.codegen.sources import generate_c
from twinrotor.disturbances import disturbance_state_names
from twinrotor.errors import TwinrotorInputError
from twinrotor.layout import Layout
from twinrotor.model.derive import STATE_NAMES, rk4_with_rate
from twinrotor.model.hardware import HW_KEYS, plant_step
from twinrotor.model.plant import PARAM_NAMES

__all__ = ["PlantSide", "plant_side", "ROW", "CompiledPlant"]

#: The plant's entries of the loop's log for one sample, in the order of ``ps_cmd``'s ``row``:
#: the state x_k, the applied voltages, the disturbance torques, the thrust torques and
#: accelerations, the injected signal, the thrust voltages, and x_k+1 as the metrics read it
#: (non-finite where the command was).
ROW = ("theta", "psi", "theta_dot", "psi_dot", "u_theta", "u_psi", "d_theta", "d_psi",
       "tau_theta", "tau_psi", "alpha_theta", "alpha_psi", "s_theta", "s_psi", "v_theta", "v_psi",
       "xn_theta", "xn_psi", "xn_theta_dot", "xn_psi_dot")


class PlantSide:
    """The loop of ``scheme`` under ``config`` without its controller (module docstring).

    Parameters
    ----------
    config : Config
    scheme : str or Scheme, default "pid"
        The scheme whose loop gives the layouts (the plant side does not depend on it; the SIL
        passes the scheme it runs, so that its metrics are that loop's).

    Attributes
    ----------
    loop : ClosedLoop
    P : ndarray
        The configuration's parameter vector (the loop's layout).
    zp : Layout
        The plant side's state: ``x.``, ``act.``, ``sens.``, ``d.``, ``k``.
    """

    def __init__(self, config, scheme="pid"):
        config.validate()
        self.config = config
        self.loop = loop = closed_loop(scheme, config)
        if loop.n_ext > 2:
            raise TwinrotorInputError("ref.kind = file: the runner generates its references itself "
                                      "and has no file; choose a generated reference (step, "
                                      "square, sine, ...)")
        if config.value("disturbance.kind") == "array":
            raise TwinrotorInputError("disturbance.kind = array: the plant server generates its "
                                      "disturbance itself; choose a generated one (none, sine, "
                                      "pulse, random)")
        self.P = loop.vector(config)
        self.dt = float(config.value("sim.dt"))
        self.n = int(config.n_steps)
        self.zp = Layout.concat([("x.", STATE_NAMES), ("act.", loop.act.names),
                                 ("sens.", loop.sens.names),
                                 ("d.", disturbance_state_names(loop.disturbances)), ("", ("k",))])

    # ----------------------------------------------------------------------------------------
    @functools.cached_property
    def start(self) -> ca.Function:
        """``ps_start(P) -> (zp0, y0, y_rest, u_trim)`` (module docstring)."""
        loop, L = self.loop, self.loop.P
        P = ca.SX.sym("P", len(L))
        x0 = ca.vertcat(L.get(P, "sim.theta0"), L.get(P, "sim.psi0"), 0, 0)
        ns0 = L.sub(P, ["sensor.ns0_a", "sensor.ns0_b"]) if loop.encoder else ca.SX(0, 1)
        y_rest = loop.measure()(x0, ns0, P, 0)[0]
        y0, ns1 = loop.measure()(x0, ns0, P, 1)
        # the loop's init: held at rest by the trim voltages of the controller's model
        Kinv = ca.reshape(L.sub(P, ["nom.Kinv_00", "nom.Kinv_10", "nom.Kinv_01", "nom.Kinv_11"]), 2, 2)
        mgl = L.get(P, "nom.ff_gain") * L.get(P, "nom.K_00")
        u_trim = L.get(P, "sim.start_trimmed") * ca.mtimes(Kinv, ca.vertcat(mgl * ca.cos(y_rest[0]), 0))
        zp0 = self.zp.assemble({"x.": x0, "act.": u_trim if loop.lag else ca.SX(0, 1),
                                "sens.": ns1, "d.": loop.disturbance_init(P), "k": 0})
        return ca.Function("ps_start", [P], [zp0, y0, y_rest, u_trim], ["P"],
                           ["zp0", "y0", "y_rest", "u_trim"])

    @functools.cached_property
    def cmd(self) -> ca.Function:
        """``ps_cmd(zp, u, w_ext, P) -> (zp_next, y_next, row)`` (module docstring)."""
        loop, L, Z = self.loop, self.loop.P, self.zp
        zp, u_in = ca.SX.sym("zp", len(Z)), ca.SX.sym("u", 2)
        w_ext, P = ca.SX.sym("w_ext", 2), ca.SX.sym("P", len(L))
        x, act, ns, ds = Z.part(zp, "x."), Z.part(zp, "act."), Z.part(zp, "sens."), Z.part(zp, "d.")
        k = Z.get(zp, "k")
        d, ds_next, s = loop.disturbance(k, ds, w_ext, P)
        p = L.sub(P, [f"plant.{n}" for n in PARAM_NAMES])
        u_max = L.sub(P, ["plant.u_p_max", "plant.u_y_max"])
        u = ca.fmin(ca.fmax(u_in, -u_max), u_max)  # the amplifier's limits (the loop's saturation)
        dt = L.get(P, "sim.dt")
        hw = L.sub(P, list(HW_KEYS))
        if loop.lag or loop.stops or loop.coulomb:
            v = act if loop.lag else u
            x_next, v_next, xdot = plant_step(loop.lag, loop.stops, loop.coulomb)(x, v, u, d, p, hw, dt)
        else:
            v = u
            x_next, xdot = rk4_with_rate()(x, u, d, p, dt)
            v_next = act
        finite = ca.sum1(ca.fabs(u_in)) < ca.inf
        x_check = x_next / ca.if_else(finite, 1, 0)
        y_next, ns_next = loop.measure()(x_next, ns, P, 1)
        K = ca.reshape(L.sub(P, ["plant.K_pp", "plant.K_yp", "plant.K_py", "plant.K_yy"]), 2, 2)
        tau = ca.mtimes(K, v)
        row = ca.vertcat(x, u, d, tau, xdot[2:4], s, v, x_check)
        zp_next = Z.assemble({"x.": x_next, "act.": v_next if loop.lag else ca.SX(0, 1),
                              "sens.": ns_next, "d.": ds_next, "k": k + 1})
        return ca.Function("ps_cmd", [zp, u_in, w_ext, P], [zp_next, y_next, row],
                           ["zp", "u", "w_ext", "P"], ["zp_next", "y_next", "row"])

    # ----------------------------------------------------------------------------------------
    def compiled(self) -> "CompiledPlant":
        """The two Functions as a compiled library (built once per build options and cached)."""
        return _compiled(self.loop, self.start, self.cmd, len(self.zp))

    def sources(self) -> dict[str, str]:
        """``{filename: text}``: the generated C of both Functions and the driver."""
        return _sources(self.start, self.cmd, len(self.zp), len(self.loop.P))


def plant_side(config, scheme="pid") -> PlantSide:
    """The :class:`PlantSide` of ``config`` (the layouts of ``scheme``'s loop)."""
    return PlantSide(config, scheme)


_DRIVER = r"""
/* twinrotor plant side: ps_start and ps_cmd with plain arrays (work arrays on the stack). */
#include "twinrotor_plant.h"

#define TP_NZ {nz}
#define TP_NP {np_}
#define TP_NROW {nrow}

int tp_start(const double* P, double* zp, double* y0, double* yrest, double* utrim) {{
  const casadi_real* arg[{sa}];
  casadi_real* res[{sr}];
  casadi_int iw[{si}];
  casadi_real w[{sw}];
  arg[0] = P;
  res[0] = zp; res[1] = y0; res[2] = yrest; res[3] = utrim;
  return ps_start(arg, res, iw, w, 0);
}}

int tp_cmd(const double* P, double* zp, const double* u, const double* wext, double* y,
           double* row) {{
  const casadi_real* arg[{sa}];
  casadi_real* res[{sr}];
  casadi_int iw[{si}];
  casadi_real w[{sw}];
  double zn[TP_NZ];
  int i, status;
  arg[0] = zp; arg[1] = u; arg[2] = wext; arg[3] = P;
  res[0] = zn; res[1] = y; res[2] = row;
  status = ps_cmd(arg, res, iw, w, 0);
  for (i = 0; i < TP_NZ; ++i) zp[i] = zn[i];
  return status;
}}

int tp_nz(void) {{ return TP_NZ; }}
int tp_np(void) {{ return TP_NP; }}
int tp_nrow(void) {{ return TP_NROW; }}
"""


def _sources(start, cmd, nz, np_):
    files = generate_c([start, cmd], "twinrotor_plant")
    sz = [max(f.sz_arg(), 1) for f in (start, cmd)], [max(f.sz_res(), 1) for f in (start, cmd)]
    si = max(start.sz_iw(), cmd.sz_iw(), 1)
    sw = max(start.sz_w(), cmd.sz_w(), 1)
    files["tp_driver.c"] = _DRIVER.format(nz=nz, np_=np_, nrow=len(ROW), sa=max(sz[0]),
                                          sr=max(sz[1]), si=si, sw=sw)
    return files


class CompiledPlant:
    """The compiled plant side (:meth:`PlantSide.compiled`): :meth:`start` and :meth:`cmd` on
    numpy arrays, a few microseconds a call."""

    def __init__(self, path, nz, nrow):
        self.path = path
        self._lib = ctypes.CDLL(str(path))
        self._start, self._cmd = self._lib.tp_start, self._lib.tp_cmd
        self._start.argtypes = [ctypes.c_void_p] * 5
        self._cmd.argtypes = [ctypes.c_void_p] * 6
        self._start.restype = self._cmd.restype = ctypes.c_int
        if (self._lib.tp_nz(), self._lib.tp_nrow()) != (nz, nrow):
            raise RuntimeError(f"{path} was built for another plant layout")
        self.nz, self.nrow = nz, nrow

    def start(self, P, zp, y0, y_rest, u_trim) -> None:
        """Fill ``zp``, ``y0``, ``y_rest``, ``u_trim`` (float64 arrays) from ``P``."""
        self._check(self._start(P.ctypes.data, zp.ctypes.data, y0.ctypes.data,
                                y_rest.ctypes.data, u_trim.ctypes.data))

    def cmd(self, P, zp, u, w, y, row) -> None:
        """One sample: ``zp`` updated in place, ``y`` the next measurement, ``row`` the log."""
        self._check(self._cmd(P.ctypes.data, zp.ctypes.data, u.ctypes.data, w.ctypes.data,
                              y.ctypes.data, row.ctypes.data))

    def _check(self, status):
        if status:
            raise RuntimeError(f"the compiled plant {self.path} failed (status {status})")


@functools.lru_cache(maxsize=16)
def _compiled_cached(name, files_key, nz):
    files = dict(files_key)
    main = files.pop("twinrotor_plant.c")
    lib = build_shared(main, name, extra_sources=files)
    if lib is None:
        raise TwinrotorInputError("the plant side needs a C compiler (set CC or install gcc): "
                                  "the plant server runs compiled code")
    return CompiledPlant(lib, nz, len(ROW))


def _compiled(loop, start, cmd, nz):
    files = _sources(start, cmd, nz, len(loop.P))
    return _compiled_cached("twinrotor_plant", tuple(sorted(files.items())), nz)
