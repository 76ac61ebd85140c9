"""What a control scheme is: declared parameters, state and internals, and a CasADi step.

A :class:`Scheme` is a component (:mod:`twinrotor.components`) that the closed loop calls once per
sample. It declares

- ``params``: its :class:`~twinrotor.components.Param` entries (keys ``group.name``);
- ``state``: its :class:`~twinrotor.components.State` entries (the controller state ``c``);
- ``internals``: the :class:`~twinrotor.components.Signal` entries it logs at every sample;

and writes ``step(ctx)``, which reads the measurements and its state from a :class:`StepContext`
with CasADi operations, records the next state (``ctx.update``) and its internals (``ctx.log``),
and returns the commanded voltages ``u`` (2 values, V). The loop saturates them at the plant's
voltage limits. ``init(ctx)`` may set initial state values from an :class:`InitContext` (the
measured state at t = 0); states it leaves alone start at their declared ``init``.

The same step serves numeric calls, the symbolic closed loop, the generated C and the linear
analysis: ``twinrotor margins`` linearises it by ``ca.jacobian`` at the operating point. Values
that a scheme schedules or learns (fuzzy gains, a learnt inertia) are marked with
``ctx.hold(expr, name)`` (and states with ``State(..., frozen=True)``): the analysis holds them
at their operating values, and may set them (the AFC's stability range in IN sets ``afc.IN``).

Parts (:class:`Part`) are reusable pieces of schemes (the PID, the AFC, the inertia estimators,
the gain schedulers); a part declares what a scheme does and is composed into one
(:mod:`twinrotor.controllers.schemes`).

Per-axis names: parameters ``stem_pitch``/``stem_yaw``, states and signals
``stem_theta``/``stem_psi``; ``ctx.param(stem)``, ``ctx.state(stem)``, ``ctx.update(stem, v)``
and ``ctx.log(stem, v)`` take the stem for both axes at once (a 2-vector).
"""

from __future__ import annotations

import casadi as ca

from twinrotor.components import Component
from twinrotor.errors import TwinrotorInputError
from twinrotor.layout import AXIS_SUFFIXES, PARAM_SUFFIXES

__all__ = ["Scheme", "Part", "StepContext", "InitContext", "Nominal", "sample_multiple"]


def sample_multiple(config, key: str) -> int:
    """The samples of ``sim.dt`` in the period ``key`` (s) of a multirate part
    (:meth:`StepContext.every`); a period that is not a whole multiple of at least one sample is
    refused, naming the key and a valid value."""
    dt, period = config.value("sim.dt"), config.value(key)
    m = period / dt
    if abs(m - round(m)) > 1e-9 * max(m, 1.0) or round(m) < 1:
        raise TwinrotorInputError(
            f"{key} = {period:g} s must be a whole multiple of sim.dt = {dt:g} s "
            f"(e.g. {max(round(m), 1) * dt:g} s)")
    return round(m)


class Scheme(Component):
    """A control scheme: its declared parameters, state and internals, and one sample's step.

    Subclass it, set the declarations and write :meth:`step` (the module docstring is the
    contract).

    Attributes
    ----------
    name : str
        The name users select it by (``--controller NAME``).
    description : str
        One line.
    params, derived, state, internals : tuple
        Declarations (:mod:`twinrotor.components`).

    Examples
    --------
    A PD law with gravity feed-forward (``examples/custom_controller.py`` adds an integral):

    >>> import casadi as ca
    >>> import twinrotor as tr
    >>> class PD(tr.Scheme):
    ...     name, description = "pd-demo", "PD on the rates + gravity feed-forward"
    ...     params = (*tr.axis_params("pdd.kp", (40.0, 50.0), "V/rad", "proportional gain"),
    ...               *tr.axis_params("pdd.kd", (12.0, 20.0), "V s/rad", "rate gain"))
    ...     def step(self, ctx):
    ...         u_ff = ca.vertcat(ctx.nom.ff_gain * ca.cos(ctx.y[0]), 0)
    ...         return ctx.param("pdd.kp") * ctx.e - ctx.param("pdd.kd") * ctx.y[2:4] + u_ff
    >>> tr.simulate(tr.register(PD()), {"sim.duration": 2.0}).metrics["diverged"]  # doctest: +SKIP
    False
    """

    kind = "scheme"
    internals: tuple = ()
    #: The operations of a scheme's step that nothing it declares makes grow (the default of
    #: :meth:`~twinrotor.components.Component.generated_size`): a PID, an LQR or an ADRC step
    #: adds 100 to 400 to the loop's; a scheme whose step grows with a parameter declares it
    #: there (:class:`~twinrotor.controllers.mpc.MPC`: ``mpc.iterations``).
    operations = 500
    #: What the scheme estimates the rates with when it does not read the loop's estimator
    #: (:mod:`twinrotor.controllers.estimators`: ``ctx.y[2:4]``, ``ctx.alpha``), e.g. its own
    #: observer; empty: it reads the loop's (the common measurement chain of
    #: :data:`twinrotor.rig.MEASUREMENT` then applies to it).
    own_estimator: str = ""

    def init(self, ctx: "InitContext") -> None:
        """Set initial state values (``ctx.set``); the default keeps every declared ``init``."""

    def step(self, ctx: "StepContext"):
        """One sample: update the state, log the internals, return the voltages u (2, V)."""
        raise NotImplementedError

    def validate(self, config) -> None:
        """Refuse configurations the scheme cannot run (default: none)."""

    def loop_state(self, build) -> tuple:
        """The scheme's state in a loop of the build options ``build`` (``((key, value), ...)``,
        the loop's own among them): its declared ``state`` (default), and what a build adds
        (a chain of commands as long as the loop's I/O delay)."""
        return tuple(self.state)

    def build_options(self, config) -> tuple:
        """``((key, value), ...)`` of this scheme's build parameters (they change its C)."""
        return tuple((p.key, config.value(p.key)) for p in self.params if p.build)

    def n_substeps(self, build: dict) -> int:
        """How many times per sample the step runs for these build options (default 1)."""
        return 1

    def final_metrics(self, z: dict, P: dict) -> dict:
        """Metrics the scheme reports from the loop's final state ``z`` and parameters ``P``
        (``{name: value}`` by layout name), ``{"pitch_inertia_estimate": ...}``; default none."""
        return {}

    def export_notes(self, config) -> str:
        """Lines for the exported controller's header and README (``export-controller``), e.g.
        a solver's worst-case iteration count (default none)."""
        return ""

    def analysis_config(self, config):
        """The configuration the linear analysis linearises under (default ``config``); a
        scheme that holds its command over several samples (:meth:`StepContext.every`) returns
        ``config`` sampled at its own period, at which its loop is time-invariant."""
        return config

    def schedule_trims(self, config) -> tuple:
        """The trims (pitch angles, rad) at which a gain-scheduled scheme is designed under
        ``config``; ``twinrotor margins`` reports the margins at each (default: none)."""
        return ()

    def design(self, config) -> dict:
        """What the scheme was designed with under ``config`` (gains computed from the model,
        weights), as JSON-ready values; ``twinrotor margins`` reports it (default: nothing)."""
        return {}


class Part:
    """A piece of a scheme: its own declarations, composed by the scheme that uses it.

    A part declares ``params``, ``derived``, ``state`` and ``internals`` as a scheme does; the
    scheme that holds it takes the union of its parts' declarations as its own, as
    :class:`~twinrotor.controllers.schemes.PaperScheme` does with its PID, gain source and AFC.

    Examples
    --------
    >>> from twinrotor.controllers.base import Part
    >>> from twinrotor.controllers.pid import PIDPart
    >>> isinstance(PIDPart(), Part), [p.key for p in PIDPart().params][:2]
    (True, ['pid.kp_pitch', 'pid.kp_yaw'])
    """

    params: tuple = ()
    derived: tuple = ()
    state: tuple = ()
    internals: tuple = ()

    def init(self, ctx: "InitContext") -> None:
        """Set initial values of the part's states (default: the declared ``init``)."""

    def check(self, values) -> None:
        """Cross-field checks of the part's parameters."""

    def validate(self, config) -> None:
        """Refuse configurations the part cannot run (default: none)."""

    def generated_size(self, build) -> tuple:
        """What the part adds to the generated loop (as
        :meth:`~twinrotor.components.Component.generated_size`; the scheme that holds it adds
        its parts' up): default nothing beyond the scheme's own allowance."""
        return ()


class Nominal:
    """The controller's model of the plant (symbolic): what the controller was designed for.

    Attributes
    ----------
    ff_gain : SX
        m g l_cm / K_pp (V): the gravity feed-forward's gain (eq. 16).
    mgl : SX
        m g l_cm (N m).
    K, Kinv : SX (2 x 2)
        Thrust-gain matrix (N m/V, eq. 4) and its inverse.
    J : SX (2)
        Effective inertias at the initial pitch (kg m^2, eqs 7-8).
    """

    def __init__(self, P, layout):
        g = lambda n: layout.get(P, n)
        self.ff_gain = g("nom.ff_gain")
        self.mgl = g("nom.mgl")
        self.K = ca.reshape(layout.sub(P, ["nom.K_00", "nom.K_10", "nom.K_01", "nom.K_11"]), 2, 2)
        self.Kinv = ca.reshape(layout.sub(P, ["nom.Kinv_00", "nom.Kinv_10", "nom.Kinv_01",
                                              "nom.Kinv_11"]), 2, 2)
        self.J = layout.sub(P, ["nom.J_pitch", "nom.J_yaw"])
        self._P, self._layout = P, layout

    def field(self, name: str):
        """A field of the nominal plant (``"m_h"``, ``"l_cm"``, ...)."""
        return self._layout.get(self._P, f"nom.{name}")


class _Base:
    """What both contexts share: parameters and build options by key."""

    def __init__(self, scheme_name, P, P_layout, build, state_names):
        self._scheme = scheme_name
        self._P, self._PL = P, P_layout
        self._build = dict(build)
        self._state_names = tuple(state_names)
        self.nom = Nominal(P, P_layout)
        self.dt = P_layout.get(P, "sim.dt")

    def param(self, key: str):
        """The parameter ``key`` (SX); a per-axis stem gives both axes (2-vector)."""
        if key in self._PL:
            return self._PL.get(self._P, key)
        pair = [key + s for s in PARAM_SUFFIXES]
        if all(n in self._PL for n in pair):
            return self._PL.sub(self._P, pair)
        raise TwinrotorInputError(
            f"scheme {self._scheme!r} reads parameter {key!r}, which it does not declare")

    def build(self, key: str):
        """The value of a build parameter (a Python value: it shapes the generated code)."""
        try:
            return self._build[key]
        except KeyError:
            raise TwinrotorInputError(
                f"scheme {self._scheme!r} reads build option {key!r}, which it does not declare") from None

    def _names(self, name):
        if name in self._state_names:
            return [name]
        pair = [name + s for s in AXIS_SUFFIXES]
        if all(n in self._state_names for n in pair):
            return pair
        raise TwinrotorInputError(
            f"scheme {self._scheme!r} uses state {name!r}, which it does not declare "
            f"(declared: {', '.join(self._state_names) or 'none'})")

    @staticmethod
    def _split(name, names, value):
        v = ca.SX(value) if not isinstance(value, ca.SX) else value
        if v.numel() != len(names):
            raise TwinrotorInputError(f"{name}: expected {len(names)} value(s), got shape {v.shape}")
        return {n: v[i] for i, n in enumerate(names)}


class InitContext(_Base):
    """The symbolic context of :meth:`Scheme.init`.

    Attributes
    ----------
    y0 : SX (4)
        Measured state at t = 0: [theta, psi, theta_dot, psi_dot] (rad, rad/s).
    r : SX (2)
        References (rad).
    e0 : SX (2)
        r - y0[:2] (rad).
    nom : Nominal
    dt : SX
    """

    def __init__(self, scheme_name, y0, r, P, P_layout, build, state_names):
        super().__init__(scheme_name, P, P_layout, build, state_names)
        self.y0, self.r = y0, r
        self.e0 = r - y0[:2]
        self.values = {}

    def set(self, name: str, value) -> None:
        """Set the initial value of state ``name`` (a per-axis stem takes a 2-vector)."""
        self.values.update(self._split(name, self._names(name), value))


class StepContext(_Base):
    """The symbolic context of :meth:`Scheme.step` at sample k.

    Attributes
    ----------
    y : SX (4)
        Measured state [theta, psi, theta_dot, psi_dot] (rad, rad/s).
    r, e : SX (2)
        References and errors r - y[:2] (rad).
    r_dot, r_ddot : SX (2)
        The references' rates (rad/s) and accelerations (rad/s^2) where the generator gives them
        (``sine``, ``chirp``, ``trapezoid``, ``min-jerk``, ``file``), else 0
        (:mod:`twinrotor.references`); the exported controller reads them as 0.
    tau_meas : SX (2)
        The actuator torques a torque sensor would read at this sample (N m, eq. 21): the true
        thrust gains times the voltages of the previous sample (with a rotor lag, times the
        thrust voltages now). The AFC's ``afc.torque`` chooses between this idealisation and the
        controller's model of the thrust.
    u_prev : SX (2)
        The voltages applied in the previous sample (V, after saturation): what the controller
        commanded.
    alpha : SX (2)
        The estimated angular accelerations (rad/s^2) of the loop's estimator
        (:mod:`twinrotor.controllers.estimators`); ``y``'s rates are the estimated rates.
    sat : SX (2)
        +1 / -1 where the previous command saturated high / low, else 0.
    k, t, dt : SX
        Sample index, time k dt (s), sampling period (s).
    nom : Nominal
        The controller's model of the plant.
    alpha_now, tau_now : SX (2)
        The angular accelerations (rad/s^2) and actuator torques (N m) of *this* sample, those
        that the command being computed causes (a zero-delay measurement, as an algebraic loop of
        a continuous block diagram computes it). A step that reads them makes the closed loop
        solve the loop's algebraic equation for the command (exactly, when the step is affine in
        them; :mod:`twinrotor.closed_loop`).
    substep, n_substeps, dt_fast, slow
        A scheme may run parts of its step faster than the sampling period: with ``n_substeps``
        = N > 1 (a build option of the scheme) the step is called N times per sample, at
        ``substep`` = 0 .. N - 1, ``dt_fast`` = dt / N apart; ``slow`` is 1 at substep 0 (the
        sample of the slow part), else 0. :meth:`update_slow` and :meth:`held` keep the slow
        part's state and outputs over the substeps.
    """

    def __init__(self, scheme_name, c, state_names, y, r, tau_meas, sat, k, P, P_layout, build,
                 frozen=(), analysis=False, alpha_now=None, tau_now=None, substep=None,
                 n_substeps: int = 1, u_prev=None, r_rate=None, phase=None):
        super().__init__(scheme_name, P, P_layout, build, state_names)
        # None: every() and shortcut() symbolic; 0: the step of a sample where every() is 0;
        # 1: the step where every shortcut() condition is 1; 2: the step where every every() is 1
        # (a multirate scheme without shortcut() conditions, at its own samples)
        self.phase = phase
        self.flags = []  # the expressions of every() in this step
        self.shortcuts = []  # (internal signal, condition) of shortcut() in this step
        self.y, self.r, self.tau_meas, self.sat, self.k = y, r, tau_meas, sat, k
        r_rate = ca.SX.zeros(4) if r_rate is None else r_rate
        self.r_dot, self.r_ddot = r_rate[0:2], r_rate[2:4]
        self.u_prev = ca.SX.zeros(2) if u_prev is None else u_prev
        self.alpha = ca.SX.zeros(2)
        self.e = r - y[:2]
        self.alpha_now = ca.SX.zeros(2) if alpha_now is None else alpha_now
        self.tau_now = ca.SX.zeros(2) if tau_now is None else tau_now
        self.n_substeps = int(n_substeps)
        self.substep = ca.SX(0) if substep is None else substep
        self.dt_fast = self.dt / self.n_substeps
        self.slow = ca.SX(1) if self.n_substeps == 1 else (self.substep < 0.5)
        self.t = k * self.dt + self.substep * self.dt_fast
        self.analysis = analysis
        self.holds = []  # (name, symbol, expression), in order
        self._c = {n: c[i] for i, n in enumerate(state_names)}
        if analysis:
            for n in state_names:
                if n in frozen:
                    self._c[n] = self.hold(self._c[n], f"state.{n}")
        self.next = {}
        self.logged = {}

    def state(self, name: str):
        """The current value of state ``name`` (a per-axis stem gives a 2-vector)."""
        names = self._names(name)
        return self._c[names[0]] if len(names) == 1 else ca.vertcat(*[self._c[n] for n in names])

    def update(self, name: str, value) -> None:
        """Set the next value of state ``name``."""
        self.next.update(self._split(name, self._names(name), value))

    def update_slow(self, name: str, value) -> None:
        """Set the next value of state ``name`` at the slow sample; keep it over the substeps."""
        if self.n_substeps == 1:
            self.update(name, value)
        else:
            self.update(name, ca.if_else(self.slow, value, self.state(name)))

    def held(self, name: str, value):
        """``value`` at the slow sample, else the state ``name`` (which :meth:`update_slow` keeps):
        a slow output held over the substeps."""
        if self.n_substeps == 1:
            self.update(name, value)
            return value
        out = ca.if_else(self.slow, value, self.state(name))
        self.update(name, out)
        return out

    def every(self, period):
        """1 at the samples k = 0, m, 2m, ... (m = round(period / dt)), else 0: a scheme that
        runs at ``period`` (a multiple of ``sim.dt``, the scheme's :meth:`Scheme.validate`
        checks it) recomputes there and holds its command and state between them
        (:meth:`update_at`; return ``ca.if_else(flag, u, ctx.u_prev)``). The linear analysis
        samples such a loop at ``period`` (:meth:`Scheme.analysis_config`), where the flag is 1.

        The compiled loops run the step in two builds: the whole step at the samples where a
        flag is 1, and, between them, the step built with every flag the constant 0, which
        CasADi reduces to what the hold computes (the recomputation drops out of it). A scheme
        without :meth:`shortcut` conditions has a third: the step built with every flag the
        constant 1 (its selects between the sample and the hold drop out), which they run for a
        group of lanes at the samples of every lane."""
        m = ca.floor(period / self.dt + 0.5)
        flag = self.k - m * ca.floor(self.k / m) < 0.5  # k mod m, exact for whole k and m
        self.flags.append(flag)
        return ca.SX(0) if self.phase == 0 else ca.SX(1) if self.phase == 2 else flag

    def shortcut(self, cond, name: str):
        """``cond`` (1 or 0), logged as the declared internal signal ``name``: the scheme's
        promise that where ``cond`` is 1 its step computes what the step built with ``cond`` the
        constant 1 computes, which the scheme keeps by selecting with it, ``ca.if_else(cond,
        cheap, whole)`` (the MPC: the unconstrained solution where no limit is active, the
        iterations elsewhere). The compiled loops evaluate the conditions at the samples of
        :meth:`every` and run the build with them 1 for a group of lanes where they are 1 in
        every lane (:attr:`twinrotor.closed_loop.ClosedLoop.step_shortcut`); the result is the same
        bit for bit, the work is the cheap branch's."""
        self.log(name, cond)
        self.shortcuts.append((name, cond))
        return ca.SX(1) if self.phase == 1 else cond

    def update_at(self, flag, name: str, value) -> None:
        """Set the next value of state ``name`` where ``flag`` is 1; keep it elsewhere."""
        self.update(name, ca.if_else(flag, value, self.state(name)))

    def log(self, name: str, value) -> None:
        """Record the internal signal ``name`` (declared in ``internals``; a stem for both axes)."""
        v = ca.SX(value) if not isinstance(value, ca.SX) else value
        if v.numel() == 2:
            names = [name + s for s in AXIS_SUFFIXES]
        elif v.numel() == 1:
            names = [name]
        else:
            raise TwinrotorInputError(f"internal {name}: expected 1 or 2 values, got shape {v.shape}")
        self.logged.update({n: v[i] for i, n in enumerate(names)})

    def hold(self, expr, name: str):
        """``expr``, held at its operating value by the linear analysis (and settable there)."""
        if not self.analysis:
            return expr
        expr = ca.SX(expr)
        sym = ca.SX.sym(f"hold_{name}", expr.numel())
        self.holds.append((name, sym, expr))
        return sym
