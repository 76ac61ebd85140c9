"""The single-precision controller's difference to the double-precision one over a run.

:func:`precision_difference` compiles the exported controller twice, in double and in single
precision (:func:`twinrotor.codegen.controller.controller_files`), each with the runner's reference
(:mod:`twinrotor.rt.runner`) and a small driver, and closes each around the compiled plant
(:mod:`twinrotor.rt.plant`) for the configuration's run, sample by sample, as the plant server
in lock-step does. The double-precision run is the loop's own (``simulate``'s); the difference of
the single-precision run to it (voltages and angles, largest and RMS) is what float32 costs on
the rig's model, for this scheme and configuration.
"""

from __future__ import annotations

import collections
import ctypes
import dataclasses
import math

import numpy as np

from twinrotor.codegen.build import build_shared
from twinrotor.codegen.controller import controller_files, controller_functions
from twinrotor.errors import TwinrotorInputError
from twinrotor.rt.plant import ROW, PlantSide

__all__ = ["PrecisionDifference", "precision_difference", "controller_library"]

_DRIVER = r"""
#include "twinrotor_ctrl.h"
#include "twinrotor_ref.h"
static twinrotor_ctrl_state s;
static double rs[TWINROTOR_REF_NRS > 0 ? TWINROTOR_REF_NRS : 1];

void tc_init(const double *y0) {
  twinrotor_ctrl_real r[2], y[4];
  double rd[2];
  int i;
  twinrotor_ref_init(rs);
  twinrotor_ref_peek(0, rs, rd);
  for (i = 0; i < 2; ++i) r[i] = (twinrotor_ctrl_real) rd[i];
  for (i = 0; i < 4; ++i) y[i] = (twinrotor_ctrl_real) y0[i];
  twinrotor_ctrl_init(&s, r, y);
}

void tc_step(long k, const double *yd, double *ud, double *rd) {
  twinrotor_ctrl_real r[2], y[4], u[2];
  int i;
  twinrotor_ref_value(k, rs, rd);
  for (i = 0; i < 2; ++i) r[i] = (twinrotor_ctrl_real) rd[i];
  for (i = 0; i < 4; ++i) y[i] = (twinrotor_ctrl_real) yd[i];
  twinrotor_ctrl_step(&s, r, y, u);
  for (i = 0; i < 2; ++i) ud[i] = (double) u[i];
}
"""


@dataclasses.dataclass(frozen=True)
class PrecisionDifference:
    """Single minus double precision over one run: the largest and RMS difference of the
    voltages (V) and of the angles (rad), per axis (pitch, yaw), over ``samples`` samples."""

    scheme: str
    samples: int
    du_max: tuple
    du_rms: tuple
    dangle_max: tuple
    dangle_rms: tuple

    def text(self) -> str:
        """One line of the figures (angles in degrees)."""
        return (f"single vs double precision over {self.samples} samples: voltage difference "
                f"max {self.du_max[0]:.3g} / {self.du_max[1]:.3g} V, RMS {self.du_rms[0]:.3g} / "
                f"{self.du_rms[1]:.3g} V (pitch / yaw); angle difference max "
                f"{math.degrees(self.dangle_max[0]):.3g} / {math.degrees(self.dangle_max[1]):.3g} "
                f"deg, RMS {math.degrees(self.dangle_rms[0]):.3g} / "
                f"{math.degrees(self.dangle_rms[1]):.3g} deg")


def controller_library(scheme, config, precision: str = "double"):
    """The exported controller with the runner's reference as a loaded library (``tc_init``,
    ``tc_step``), built in the verified cache."""
    from twinrotor.closed_loop import closed_loop
    from twinrotor.rt.runner import reference_files

    ex = controller_functions(scheme, config)
    files = controller_files(ex, precision)
    loop = closed_loop(ex.scheme, config)
    files.update(reference_files(loop, config, loop.vector(config)))
    extra = {k: v for k, v in files.items() if k != "README.md" and k != "twinrotor_ctrl.c"}
    path = build_shared(files["twinrotor_ctrl.c"] + "\n" + _DRIVER, f"twinrotor_ctrl_{precision}",
                        extra_sources=extra)
    if path is None:
        raise TwinrotorInputError("comparing precisions needs a C compiler (set CC or install gcc)")
    lib = ctypes.CDLL(str(path))
    lib.tc_init.argtypes = [ctypes.c_void_p]
    lib.tc_step.argtypes = [ctypes.c_long, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
    return lib


def _closed_run(lib, plant):
    """The controller library closed around the compiled plant: the commands (saturated at the
    amplifier's limits, as the loop logs them) and the angles, sample by sample; the command of
    sample k reaches the plant at k + ``sim.io_delay`` (the trim voltages before)."""
    c = plant.compiled()
    P = plant.P
    zp, y, y_rest, ut = np.zeros(len(plant.zp)), np.zeros(4), np.zeros(4), np.zeros(2)
    c.start(P, zp, y, y_rest, ut)
    lib.tc_init(y_rest.ctypes.data)
    n = plant.n
    U, X = np.empty((n, 2)), np.empty((n, 2))
    u, r, w, row = np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(len(ROW))
    L = plant.loop.P
    u_max = np.array([P[L.index("plant.u_p_max")], P[L.index("plant.u_y_max")]])
    queue = collections.deque([ut.copy() for _ in range(int(plant.config.value("sim.io_delay")))])
    for k in range(n):
        lib.tc_step(k, y.ctypes.data, u.ctypes.data, r.ctypes.data)
        queue.append(u.copy())
        c.cmd(P, zp, queue.popleft(), w, y, row)
        U[k], X[k] = np.fmin(np.fmax(u, -u_max), u_max), row[0:2]
    return U, X


def precision_difference(scheme, config) -> PrecisionDifference:
    """Close the double- and the single-precision controller around the compiled plant for the
    configuration's run and return their difference (module docstring)."""
    plant = PlantSide(config, scheme)
    Ud, Xd = _closed_run(controller_library(scheme, config, "double"), plant)
    Us, Xs = _closed_run(controller_library(scheme, config, "single"), plant)
    du, dx = Us - Ud, Xs - Xd
    f = lambda a: tuple(float(v) for v in a)  # noqa: E731
    return PrecisionDifference(plant.loop.scheme.name, plant.n, f(np.abs(du).max(axis=0)),
                               f(np.sqrt((du ** 2).mean(axis=0))), f(np.abs(dx).max(axis=0)),
                               f(np.sqrt((dx ** 2).mean(axis=0))))
