"""The paper's five control schemes, composed from parts, and registered.

==============  ==========================================================================
``pid``         PID per axis (eq. 13) with the pitch gravity feed-forward (eq. 16)
``pid-afc``     PID plus active force control with a fixed estimated inertia (eqs 17-21)
``pid-afc-il``  PID-AFC whose IN is learnt by the PD-type iterative learning law (eqs 22-24)
``pid-afc-fl``  PID-AFC whose IN is a Mamdani fuzzy function of |e| and |y| (Table 1)
``st-pid-afc``  PID-AFC whose Kp, Kd, rho (and Ki = Kp^2/(rho Kd), eq. 27) are fuzzy-scheduled
                from e and de/dt (Zhao, Tomizuka and Isaka 1993; Table 2)
==============  ==========================================================================

and ``pid-afc-rls``, PID-AFC whose IN a recursive least-squares regression of the measured
torque on the filtered motion estimates (:mod:`twinrotor.controllers.rls`).

Each is a :class:`PaperScheme`: a gain source (:class:`~twinrotor.controllers.pid.TableGains` or
:class:`~twinrotor.controllers.fuzzy.FuzzyGains`), the PID with its feed-forward
(:class:`~twinrotor.controllers.pid.PIDPart`) and, for the AFC schemes, the AFC
(:class:`~twinrotor.controllers.afc.AFCPart`) with an inertia estimator (fixed, learnt or fuzzy).
Other compositions are one line, e.g. AFC with the fuzzy IN and self-tuned gains::

    register(PaperScheme("st-pid-afc-fl", "...", gains=FuzzyGains(), inertia=FuzzyInertia()))

The torque demand of the PID (and feed-forward) is completed by the AFC's Q* and mapped to
voltages through the inverse of the controller's model of the thrust-gain matrix:
u = u_pid + [u_ff, 0] + K_nom^-1 Q*; the closed loop saturates it at the voltage limits.
"""

from __future__ import annotations

import casadi as ca

from twinrotor.components import SCHEMES, Size, axis_signals, register
from twinrotor.controllers.afc import AFCPart, FixedInertia, LearntInertia, initial_feedforward
from twinrotor.controllers.base import Scheme
from twinrotor.controllers.fuzzy import FuzzyGains, FuzzyInertia
from twinrotor.controllers.pid import PIDPart, TableGains
from twinrotor.controllers.rls import RLSInertia

__all__ = ["PaperScheme", "PAPER_SCHEMES", "SCHEMES", "SUBSTEP_OPERATIONS"]

#: Operations of the plant's RK4 step with its sensors and lag, run once more per AFC substep
#: (``afc.substeps``) with the AFC and its inertia estimator (whose operations are added): one
#: more substep of PID-AFC adds 435 on the rig, of PID-AFC-RLS 690.
SUBSTEP_OPERATIONS = 250


def _union(*groups):
    out, seen = [], set()
    for group in groups:
        for item in group:
            key = getattr(item, "key", None) or item.name
            if key not in seen:
                seen.add(key)
                out.append(item)
    return tuple(out)


class PaperScheme(Scheme):
    """PID (fixed or scheduled gains) with gravity feed-forward, optionally with AFC.

    Parameters
    ----------
    name, description : str
    gains : Part
        :class:`TableGains` (Table 4) or :class:`FuzzyGains` (self-tuned).
    inertia : Part or None
        The AFC's inertia estimator (:class:`FixedInertia`, :class:`LearntInertia`,
        :class:`FuzzyInertia`); None for no AFC.
    afc : Part, optional
        An AFC-like part of its own (the disturbance observer of
        :mod:`twinrotor.controllers.dob`) instead of ``AFCPart(inertia)``.
    """

    def __init__(self, name: str, description: str, gains=None, inertia=None, afc=None):
        self.name, self.description = name, description
        self.gains = gains or TableGains()
        self.pid = PIDPart()
        self.afc = afc if afc is not None else (AFCPart(inertia) if inertia is not None else None)
        parts = [self.pid, self.gains] + ([self.afc] if self.afc else [])
        self.parts = tuple(parts)
        self.params = _union(*(p.params for p in parts))
        self.derived = _union(*(p.derived for p in parts))
        self.state = _union(*(p.state for p in parts))
        self.internals = _union(axis_signals("kp", "V/rad", "proportional gain in use"),
                                axis_signals("ki", "V/(rad s)", "integral gain in use"),
                                axis_signals("kd", "V s/rad", "derivative gain in use"),
                                *(p.internals for p in parts))

    def init(self, ctx):
        self.pid.init(ctx)
        if self.afc:
            self.afc.init(ctx, initial_feedforward(ctx))

    def step(self, ctx):
        kp, ki, kd = self.gains.gains(ctx)
        ctx.log("kp", kp)
        ctx.log("ki", ki)
        ctx.log("kd", kd)
        u_pid = self.pid.step(ctx, kp, ki, kd)
        u_ff = self.pid.feedforward(ctx)
        u = u_pid + ca.vertcat(u_ff, 0)
        if self.afc:
            u = u + self.afc.step(ctx, u_ff)
        self.pid.anti_windup(ctx, kp, ki, kd, u)  # the integral tracks the whole command
        return u

    def loop_state(self, build):
        """The declared state and the AFC's chain of commands under an I/O delay."""
        extra = self.afc.loop_state(build) if self.afc else ()
        return tuple(self.state) + tuple(extra)

    def schedule_trims(self, config):
        """The pitch trims (rad) of the gain source's schedule (``pid.schedule``); none without."""
        f = getattr(self.gains, "schedule_trims", None)
        return tuple(f(config)) if f else ()

    def design(self, config):
        """The gain source's design (the schedule's gains at its trims), when it has one."""
        f = getattr(self.gains, "design", None)
        return f(config) if f else {}

    def final_metrics(self, z, P):
        """The AFC's inertia estimator's final estimates, when it has them."""
        fm = getattr(getattr(self.afc, "inertia", None), "final_metrics", None)
        return fm(z, P) if fm else {}

    def n_substeps(self, build):
        """``afc.substeps`` for the AFC schemes, else 1."""
        return int(build.get("afc.substeps", 1)) if self.afc else 1

    #: The PID and its gain source (its parts add theirs: :meth:`generated_size`).
    operations = 300

    def generated_size(self, build):
        """The PID's operations, its parts' (the AFC, an inertia estimator, a fuzzy table) and,
        per AFC substep beyond the first, :data:`SUBSTEP_OPERATIONS` and the AFC's again (driver
        ``afc.substeps``)."""
        out = [Size(self.operations)]
        for p in self.parts:
            out.extend(p.generated_size(build))
        n = self.n_substeps(build)
        if n > 1:
            afc = sum(q.operations for q in self.afc.generated_size(build))
            out.append(Size((SUBSTEP_OPERATIONS + afc) * (n - 1), driver="afc.substeps"))
        return tuple(out)

    def check(self, values):
        for p in self.parts:
            p.check(values)

    def validate(self, config):
        for p in self.parts:
            p.validate(config)


#: The five schemes of the paper, registered under these names.
PAPER_SCHEMES = tuple(register(s) for s in (
    PaperScheme("pid", "PID per axis with the pitch gravity feed-forward (eqs 13-16)"),
    PaperScheme("pid-afc", "PID-AFC with the configured (crude) estimated inertia (eqs 17-21)",
                inertia=FixedInertia()),
    PaperScheme("pid-afc-il", "PID-AFC with IN learnt by the PD-type law (eqs 22-24)",
                inertia=LearntInertia()),
    PaperScheme("pid-afc-fl", "PID-AFC with IN from the fuzzy system of Table 1",
                inertia=FuzzyInertia()),
    PaperScheme("st-pid-afc", "fuzzy self-tuned PID (Table 2, eq. 27) with AFC",
                gains=FuzzyGains(), inertia=FixedInertia()),
))
#: PID-AFC whose IN is estimated by a recursive least-squares regression of T' on the filtered
#: motion (:mod:`twinrotor.controllers.rls`), not one of the paper's schemes.
RLS_SCHEME = register(PaperScheme(
    "pid-afc-rls", "PID-AFC with IN estimated by recursive least squares of T' on the filtered "
    "motion", inertia=RLSInertia()))
