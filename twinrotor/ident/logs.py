"""A rig's log: time, the applied voltages and the measured angles.

:class:`Log` is what identification and replay read: ``t`` (N, s, uniform), ``u`` (N x 2, V:
u_theta, u_psi), ``y`` (N x 2, rad: theta, psi as measured), a name and the sha256 digest of the
file it came from. :meth:`Log.from_result` makes one from a :func:`twinrotor.simulate` result (the
encoders' angles ``theta_meas``, ``psi_meas``, which equal the true angles with ideal sensors).
"""

from __future__ import annotations

import dataclasses
import hashlib

import numpy as np

__all__ = ["Log"]


@dataclasses.dataclass(frozen=True)
class Log:
    """One experiment (see the module docstring)."""

    t: np.ndarray
    u: np.ndarray
    y: np.ndarray
    name: str = "log"
    digest: str = ""

    @property
    def dt(self) -> float:
        """The sample period (s)."""
        return float(self.t[1] - self.t[0])

    @property
    def n(self) -> int:
        return int(self.t.size)

    @classmethod
    def from_result(cls, result, name: str = "simulated") -> "Log":
        """The log a rig would have recorded of a simulated run (applied voltages, measured
        angles)."""
        t = np.asarray(result.t, dtype=float)
        u = np.column_stack([result["u_theta"], result["u_psi"]])
        y = np.column_stack([result["theta_meas"], result["psi_meas"]])
        h = hashlib.sha256(np.ascontiguousarray(np.column_stack([t, u, y])).tobytes()).hexdigest()
        return cls(t, u, y, name, h)
