"""The closed loop of plant, controller, disturbance and metrics, one sample at a time.

:func:`closed_loop` assembles, for one control scheme (and its build options), a
:class:`ClosedLoop`: the named layouts of the parameter vector ``P``, the loop state ``z`` and the
log, concatenated from what the components declare (the plant, the scheme, every registered
disturbance and metric), and one SX Function

    ``cl_step_<scheme>(z, w_ext, P) -> (z_next, log)``

with ``w_ext`` a user disturbance sample (the ``array`` kind). The same Function is mapped over
time with ``mapaccum`` in blocks for :func:`simulate`, and exported to C for sweeps
(:mod:`twinrotor.codegen`); the controller's own step, :attr:`ClosedLoop.controller`, is what the
linear analysis differentiates.

Blocks of ``z``: ``x.`` the plant state, ``act.`` the rotors' thrust voltages (with
``actuator.model = lag``), ``sens.`` the measurement noise's generator (with ``sensor.model =
encoder``), ``c.`` the controller state (the scheme's, then the loop estimator's ``est_*``),
``loop.`` the controller's voltages and saturation flags of the previous sample and the sample
index, ``io.`` the loop's timing (the commands on their way to the plant with ``sim.io_delay`` > 0,
the voltage the plant holds, the timing generator with ``sim.jitter_model = uniform``; empty in
the ideal loop), ``d.`` the disturbance state, ``m.`` the metric accumulators.

The hardware (:mod:`twinrotor.model.hardware`) and the estimator
(:mod:`twinrotor.controllers.estimators`) are the loop's, not the scheme's: their build options
(``sensor.model``, ``actuator.model``, ``stops.model``, ``est.kind``) join the scheme's in the
loop's build key, and every scheme runs behind the same sensors and estimator.

Timing within a sample k (t = k dt): the controller reads the measured state y_k (the exact
state, or the encoders' angles), its estimator gives the rates and accelerations, it reads the
actuator torque a sensor would see (the true thrust gains times the voltages of the previous
sample, eq. 21, or times the thrust voltages with a rotor lag) and the voltages it applied in
the previous sample, and sets u_k; u_k and d_k are held while RK4 integrates to x_{k+1} (with
the rotor lag, and then the stops' impact law). With an I/O delay of d samples the plant holds u_{k-d} instead, and with
jitter the sample is taken a random latency after t_k (:mod:`twinrotor.model.timing`; the
controller's previous voltages are then its own last command, the measured torque that of the
voltage the plant holds). Before t = 0 the helicopter is held
at rest by the trim voltages of the controller's model (``sim.start_trimmed`` = 1), so the AFC's
first measured torque balances gravity.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping

import casadi as ca
import numpy as np

from twinrotor.components import (
    DISTURBANCES, METRICS, PARAMS, SCHEMES, Derived, c_identifier, generation,
)
from twinrotor.controllers.base import InitContext, Scheme, StepContext
from twinrotor.controllers.estimators import EST_PARAMS, Estimator
from twinrotor.controllers.user import resolve_scheme, step_voltages, user_code_error
from twinrotor.disturbances import (
    INJECTION_DERIVED, INJECTION_PARAMS, disturbance_function, disturbance_state_names, seed_state,
)
from twinrotor.errors import TwinrotorInputError
from twinrotor.layout import Layout
from twinrotor.limits import Work, check_work
from twinrotor.metrics import (
    finalize_many, metric_columns, metric_function, record_of, metric_log_names, metric_state_names,
)
from twinrotor.model.derive import NX, STATE_NAMES, derive_dynamics, rk4_with_rate
from twinrotor.model.hardware import (HARDWARE_BUILD, HARDWARE_PARAMS, HW_KEYS, coulomb_torque,
                                      encoder, plant_step)
from twinrotor.model.plant import PARAM_NAMES
from twinrotor.model.timing import (JITTER_SEED_OFFSET, TIMING_BUILD, delay_names, timing_draw,
                                    timing_state_names)
from twinrotor.params import SIM_PARAMS, WHOLE, Config, Variants, stale, start_angle, start_trimmed
from twinrotor.references import (
    N_EXT_REF, REF_BUILD, check_reference, reference_function, reference_kinds, reference_layout,
    reference_state_names,
)
from twinrotor.result import SimulationResult

__all__ = ["ClosedLoop", "closed_loop", "simulate", "CORE_LOG", "NOMINAL_KEYS", "BLOCK",
           "SimulationResult", "LOOP_BUILD", "loop_build_options"]

#: Samples per mapaccum block in :func:`simulate`.
BLOCK = 1000
#: The largest share of the whole step's instructions at which the compiled loops run a multirate
#: scheme's hold between its samples (:meth:`ClosedLoop.multirate`): above it the flag's test
#: costs about what the hold saves.
HOLD_SHARE = 0.75
#: The largest share of the whole step's instructions at which they run the shortcut build first
#: at the samples (:meth:`ClosedLoop.shortcut_path`).
SHORTCUT_SHARE = 0.9


def _nominal(config):
    nom = config.plant
    Kinv = np.linalg.inv(nom.K)
    J = nom.inertia(config.value("sim.theta0"))
    return {"nom.ff_gain": nom.m_h * nom.g * nom.l_cm / nom.K_pp,
            "nom.mgl": nom.m_h * nom.g * nom.l_cm,
            "nom.K_00": nom.K_pp, "nom.K_01": nom.K_py, "nom.K_10": nom.K_yp, "nom.K_11": nom.K_yy,
            "nom.Kinv_00": Kinv[0, 0], "nom.Kinv_01": Kinv[0, 1],
            "nom.Kinv_10": Kinv[1, 0], "nom.Kinv_11": Kinv[1, 1],
            "nom.J_pitch": J[0], "nom.J_yaw": J[1]}


#: The controller's model of the plant as entries of P (what
#: :class:`~twinrotor.controllers.base.Nominal` reads): computed by :func:`_nominal`.
NOMINAL_KEYS = ("nom.ff_gain", "nom.mgl", "nom.K_00", "nom.K_01", "nom.K_10", "nom.K_11",
                "nom.Kinv_00", "nom.Kinv_01", "nom.Kinv_10", "nom.Kinv_11", "nom.J_pitch",
                "nom.J_yaw")

#: Signals every loop logs, before the metrics' and the controller's, with their units.
CORE_LOG = (("theta", "rad"), ("psi", "rad"), ("theta_dot", "rad/s"), ("psi_dot", "rad/s"),
            ("u_theta", "V"), ("u_psi", "V"), ("d_theta", "N m"), ("d_psi", "N m"),
            ("tau_theta", "N m"), ("tau_psi", "N m"), ("alpha_theta", "rad/s^2"),
            ("alpha_psi", "rad/s^2"), ("s_theta", "-"), ("s_psi", "-"), ("ref_theta", "rad"),
            ("ref_psi", "rad"), ("theta_meas", "rad"), ("psi_meas", "rad"), ("v_theta", "V"),
            ("v_psi", "V"))

#: The loop's own build options (hardware and estimator), after the scheme's.
LOOP_BUILD = HARDWARE_BUILD + ("est.kind",) + REF_BUILD + ("metrics.tracking",) + TIMING_BUILD


def loop_build_options(scheme, config) -> tuple:
    """The build options of ``scheme``'s loop under ``config``: the scheme's, then
    :data:`LOOP_BUILD`."""
    return tuple(scheme.build_options(config)) + tuple((k, config.value(k)) for k in LOOP_BUILD)

_N_STEPS = Derived("sim.n_steps", "-", "samples of the run", lambda c: float(c.n_steps))
#: ``sim.theta0`` and ``sim.start_trimmed`` as the loop uses them (``sim.start = on-stop``: the
#: lower stop, unpowered), and the measurement noise's initial generator states.
_START = (Derived("sim.theta0", "rad", "initial pitch", start_angle),
          Derived("sim.start_trimmed", "-", "held in trim before t = 0", start_trimmed),
          Derived("sensor.ns0_a", "-", "noise generator a", lambda c: float(
              seed_state(2 * c.value("sensor.seed") + 1))),
          Derived("sensor.ns0_b", "-", "noise generator b", lambda c: float(
              seed_state(2 * c.value("sensor.seed") + 2))),
          Derived("sim.jitter_rng0", "-", "timing generator", lambda c: float(
              seed_state(c.value("sim.jitter_seed") + JITTER_SEED_OFFSET))))
_STATES = Layout(STATE_NAMES)


class ClosedLoop:
    """The closed loop of one scheme with given build options: its named layouts and CasADi
    Functions (the module docstring describes the loop).

    Build it with :func:`closed_loop` (cached, from a Config's build options) rather than directly.

    Parameters
    ----------
    scheme : Scheme
        The controller.
    build : tuple of (str, value), default ()
        The build parameters (``Param(build=True)``: table grids, the AFC's timing, the hardware
        models); those not given take their defaults.

    Attributes
    ----------
    disturbances, metrics : tuple
        The components in the loop (every registered one, at build time).
    P, z : Layout
        The parameter vector and the loop state, by name.
    log_names, log_units
        The log's rows and ``{name: unit}``.

    Examples
    --------
    >>> import twinrotor as tr
    >>> loop = tr.closed_loop.closed_loop("pid-afc")
    >>> loop.log_names[:4]
    ('theta', 'psi', 'theta_dot', 'psi_dot')
    """

    def __init__(self, scheme, build=()):
        self.scheme = scheme
        self.build = tuple(build)
        opts = dict(self.build)
        for key in LOOP_BUILD:  # a loop built from the scheme's options alone: the defaults
            opts.setdefault(key, PARAMS[key].default)
        self.build = tuple(opts.items())
        self.lag = opts["actuator.model"] == "lag"
        self.encoder = opts["sensor.model"] == "encoder"
        self.stops = opts["stops.model"] == "on"
        self.coulomb = opts["friction.model"] == "coulomb"
        self.estimator = Estimator(opts["est.kind"])
        #: the loop's timing (:mod:`twinrotor.model.timing`): the I/O delay in samples, whether
        #: the sampling instant jitters, and the block ``io.`` of the loop state
        self.io_delay = int(opts["sim.io_delay"])
        self.jitter = opts["sim.jitter_model"] != "ideal"
        self.io = Layout(timing_state_names(self.io_delay, self.jitter))
        self.references = reference_kinds(opts)
        #: rows of the external input ``w_ext``: the disturbance samples, then (with the
        #: ``file`` reference) the reference's r, r_dot, r_ddot
        self.n_ext = 2 + (N_EXT_REF if any(g.external for g in self.references) else 0)
        self.disturbances = tuple(DISTURBANCES)
        #: the metrics in this loop (those active for its build) and those that are not (their
        #: outputs NaN in the record)
        self.metrics = tuple(m for m in METRICS if m.active(opts))
        self.inactive_metrics = tuple(m for m in METRICS if m not in self.metrics)
        self._P_sources = self._param_sources()
        self.P = Layout(k for k, _ in self._P_sources)
        own = getattr(scheme, "loop_state", None)
        self._state = (tuple(own(self.build)) if own else tuple(scheme.state)) + tuple(
            self.estimator.state)
        state = tuple(s.name for s in self._state)
        dup = sorted({n for n in state if state.count(n) > 1})
        if dup:
            raise TwinrotorInputError(f"{self._where()}: state {dup[0]!r} is declared twice "
                                      "(the loop's estimator uses est_*)")
        self.c = Layout(state)
        self.act = Layout(("v_theta", "v_psi") if self.lag else ())
        self.sens = Layout(("ns_a", "ns_b") if self.encoder else ())
        self.z = Layout.concat([
            ("x.", STATE_NAMES), ("act.", self.act.names), ("sens.", self.sens.names),
            ("c.", state),
            ("loop.", ("u_prev_theta", "u_prev_psi", "sat_theta", "sat_psi", "k")),
            ("io.", self.io.names),
            ("r.", reference_state_names(self.references)),
            ("d.", disturbance_state_names(self.disturbances)),
            ("m.", metric_state_names(self.metrics))])
        self._internals = tuple(scheme.internals) + tuple(self.estimator.internals)
        internals = tuple(s.name for s in self._internals)
        mlog = metric_log_names(self.metrics)
        clash = sorted(set(internals) & ({n for n, _ in CORE_LOG} | {n for n, _ in mlog}))
        if clash:
            raise TwinrotorInputError(f"{self._where()}: internal signal {clash[0]!r} has the name "
                                      "of a signal every loop logs; choose another name")
        self.internal_names = internals
        self.log = Layout(tuple(n for n, _ in CORE_LOG) + tuple(n for n, _ in mlog) + internals)
        self.log_names = self.log.names
        self.log_units = dict(CORE_LOG) | dict(mlog) | {s.name: s.unit for s in self._internals}
        self.frozen = tuple(s.name for s in self._state if s.frozen)
        self.n_substeps = int(scheme.n_substeps(dict(self.build)))

    # ----------------------------------------------------------------------------------------
    # the parameter vector
    def _param_sources(self):
        """``[(key, getter(config, true_plant, nominal) -> float)]`` in the order of ``P``."""
        src = [(f"plant.{n}", lambda c, t, nom, n=n: getattr(t, n)) for n in PARAM_NAMES]
        src += [(f"nom.{n}", lambda c, t, nom, n=n: getattr(c.plant, n)) for n in PARAM_NAMES]
        src += [(k, lambda c, t, nom, k=k: nom[k]) for k in NOMINAL_KEYS]
        params = (list(SIM_PARAMS) + list(HARDWARE_PARAMS) + list(EST_PARAMS)
                  + list(self.scheme.params) + list(INJECTION_PARAMS))
        derived = [_N_STEPS, *_START] + list(self.scheme.derived) + list(INJECTION_DERIVED)
        for g in dict.fromkeys(self.references):
            params += list(g.params)
            derived += list(g.derived)
        for d in self.disturbances:
            params += list(d.params)
            derived += list(d.derived)
        for m in self.metrics:
            params += list(m.params)
            derived += list(m.derived)
        seen = {k for k, _ in src} | {d.key for d in _START}  # the start's overrides come first
        for d in _START:
            src.append((d.key, lambda c, t, nom, d=d: d.fn(c)))
        own = set()
        for p in params:
            if p.vector and not p.build and p.key not in seen:
                src.append((p.key, lambda c, t, nom, p=p: p.as_vector_value(
                    c.values[p.key] if p.key in c.values else p.default)))
                seen.add(p.key)
                own.add(p.key)
        #: the entries that read their own key's value alone (:meth:`vectors`)
        self._P_own = frozenset(own)
        for d in derived:
            if d.key not in seen:
                src.append((d.key, lambda c, t, nom, d=d: d.fn(c)))
                seen.add(d.key)
        return src

    def vector(self, config: Config) -> np.ndarray:
        """The parameter vector ``P`` of ``config`` for this loop (layout :attr:`P`); a pitch
        reference that leaves the pitch range is refused (:func:`~twinrotor.references.check_reference`)."""
        check_reference(config)
        true, nom = config.true_plant(), _nominal(config)
        return np.array([get(config, true, nom) for _, get in self._P_sources], dtype=float)

    def vectors(self, variants: Variants, configs) -> np.ndarray:
        """The parameter vectors (rows, n x len(P)) of ``configs``, each made by
        ``variants.config(overrides)`` (:class:`~twinrotor.params.Variants`) and given with
        ``variants.changed(overrides)`` as ``(config, changed)`` pairs: row j equals
        :meth:`vector` of config j, bit for bit (and refuses what it refuses), but an entry
        that reads none of the changed keys (:meth:`~twinrotor.params.Variants.reads`) keeps
        the base configuration's value, so a sweep over seeds computes two entries a scenario."""
        configs = list(configs)
        base_row, deps, by_key, every, ref_reads, nom_reads = variants.memo(
            ("vector", self), lambda: self._vector_template(variants))
        rows = np.tile(base_row, (len(configs), 1))
        todo = {}
        for j, (cfg, changed) in enumerate(configs):
            if not changed:
                continue
            if stale(ref_reads, changed):
                check_reference(cfg)
            idx = todo.get(changed)
            if idx is None:
                idx = todo[changed] = sorted(every.union(*(by_key.get(k, ()) for k in changed)))
            if idx:
                true, nom = ((cfg.true_plant(), _nominal(cfg)) if stale(nom_reads, changed)
                             else variants.memo(("nominal",), lambda: (
                                 variants.base.true_plant(), _nominal(variants.base))))
                for i in idx:
                    rows[j, i] = self._P_sources[i][1](cfg, true, nom)
        return rows

    def _vector_template(self, variants):
        """The base's row, the keys each entry reads, which entries read each key, those that
        read everything, and the keys the reference check and the plant models read."""
        base = variants.base
        row = self.vector(base)
        nom_reads = variants.reads(("nominal",), lambda c: (c.true_plant(), _nominal(c)))
        ref_reads = variants.reads(("check_reference",), check_reference)
        true, nom = base.true_plant(), _nominal(base)
        deps, by_key, every = [], {}, set()
        for i, (key, get) in enumerate(self._P_sources):
            reads = (frozenset({key}) if key in self._P_own else
                     nom_reads | variants.evaluate(lambda c, get=get: get(c, true, nom))[1])
            deps.append(reads)
            if stale(reads, WHOLE):
                every.add(i)
            for k in reads:
                by_key.setdefault(k, set()).add(i)
        return row, deps, by_key, frozenset(every), ref_reads, nom_reads

    # ----------------------------------------------------------------------------------------
    # the controller
    @functools.cached_property
    def controller(self) -> ca.Function:
        """``ctrl(c, y, r, tau_meas, sat, k, P, substep, alpha_now, tau_now, u_prev, r_rate) ->
        (c_next, u_cmd, w)``: the loop's estimator and the scheme's step
        (:class:`~twinrotor.controllers.base.StepContext` for the inputs; ``r_rate`` = [r_dot,
        r_ddot] of both axes)."""
        return self._controller(analysis=False)[0]

    @functools.cached_property
    def uses_now(self) -> bool:
        """Whether the step reads this sample's acceleration or torque (an algebraic loop)."""
        f = self.controller
        u = f.call([ca.SX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())])[1]
        ins = [f.sx_in(i) for i in range(f.n_in())]
        g = ca.Function("u", ins, [f.call(ins)[1]])
        return bool(any(g.sparsity_jac(i, 0).nnz() for i in (8, 9))) or bool(u is None)

    @functools.cached_property
    def controller_init(self) -> ca.Function:
        """``ctrl_init(y0, r, P) -> c0``: the controller state at t = 0."""
        y0, r, P = ca.SX.sym("y0", 4), ca.SX.sym("r", 2), ca.SX.sym("P", len(self.P))
        ctx = InitContext(self.scheme.name, y0, r, P, self.P, self.build, self.c.names)
        self._user(lambda: self.scheme.init(ctx), "init")
        self.estimator.init(ctx)
        c0 = [ca.SX(ctx.values[s.name]) if s.name in ctx.values else ca.SX(s.init)
              for s in self._state]
        return ca.Function("ctrl_init", [y0, r, P], [ca.vertcat(*c0) if c0 else ca.SX(0, 1)],
                           ["y0", "r", "P"], ["c0"])

    def controller_analysis(self):
        """The step with its held values as inputs, for the linear analysis.

        Returns ``(f, held, holds)``: ``f(..., h) -> (c_next, u_cmd, w)`` with the inputs of
        :attr:`controller` and ``h``, ``held(..., h) -> h_expr`` (the held expressions) and
        ``holds`` = ``((name, size), ...)`` in the order of ``h``.
        """
        return self._controller(analysis=True)

    @functools.cached_property
    def controller_hold(self) -> ca.Function | None:
        """:attr:`controller` built with every flag of :meth:`StepContext.every` the constant 0:
        the step of the samples between a multirate scheme's own (which CasADi reduces to the
        hold); None for a scheme without such flags, or whose flags depend on more than the
        sample index and the parameters (then every sample runs the whole step)."""
        if self._controller(analysis=False)[1] is None:
            return None
        return self._controller(analysis=False, phase=0)[0]

    @functools.cached_property
    def controller_shortcut(self) -> ca.Function | None:
        """:attr:`controller` built with every condition of :meth:`StepContext.shortcut` the
        constant 1: the step of the samples where the conditions hold, which computes there what
        the whole step computes with less work. A multirate scheme without such a condition:
        built with every flag of :meth:`StepContext.every` the constant 1 (the step of its own
        samples, whose condition is then :attr:`sample_flag`). None without
        :attr:`controller_hold` (the conditions are evaluated only at a multirate scheme's
        samples)."""
        names = self._controller(analysis=False)[2]
        if self.controller_hold is None:
            return None
        if len(names) > 1:
            raise TwinrotorInputError(f"{self._where()}: one shortcut() condition per step, got "
                                      f"{len(names)} ({', '.join(names)}): combine them")
        return self._controller(analysis=False, phase=1 if names else 2)[0]

    @functools.lru_cache(maxsize=4)
    def _controller(self, analysis, phase=None):
        sc = self.scheme
        c = ca.SX.sym("c", len(self.c))
        y, r, tau, sat = (ca.SX.sym(n, m) for n, m in (("y", 4), ("r", 2), ("tau_meas", 2), ("sat", 2)))
        k, P, j = ca.SX.sym("k"), ca.SX.sym("P", len(self.P)), ca.SX.sym("substep")
        a_now, t_now = ca.SX.sym("alpha_now", 2), ca.SX.sym("tau_now", 2)
        u_prev, r_rate = ca.SX.sym("u_prev", 2), ca.SX.sym("r_rate", 4)
        ctx = StepContext(sc.name, c, self.c.names, y, r, tau, sat, k, P, self.P, self.build,
                          frozen=self.frozen, analysis=analysis, alpha_now=a_now, tau_now=t_now,
                          substep=j, n_substeps=self.n_substeps, u_prev=u_prev, r_rate=r_rate,
                          phase=phase)
        rates, ctx.alpha = self.estimator.step(ctx)  # the measured angles, the estimated rates
        ctx.y = ca.vertcat(y[0:2], rates)
        u = step_voltages(sc, self._user(lambda: sc.step(ctx), "step"))
        if u is None or u.numel() != 2:
            raise TwinrotorInputError(f"{self._where()}: step must return the 2 voltages "
                                      f"[u_theta, u_psi], got {None if u is None else u.shape}")
        u = ca.vec(u)
        missing = [s.name for s in self._state if s.name not in ctx.next]
        if missing:
            raise TwinrotorInputError(f"{self._where()}: step does not update state "
                                      f"{', '.join(missing)} (ctx.update)")
        extra = sorted(set(ctx.logged) - set(self.internal_names))
        lacking = [n for n in self.internal_names if n not in ctx.logged]
        if extra or lacking:
            raise TwinrotorInputError(
                f"{self._where()}: internals logged ({', '.join(sorted(ctx.logged)) or 'none'}) "
                f"differ from those declared ({', '.join(self.internal_names) or 'none'})")
        c_next = ca.vertcat(*[ca.SX(ctx.next[s.name]) for s in self._state]) if self._state \
            else ca.SX(0, 1)
        w = ca.vertcat(*[ca.SX(ctx.logged[n]) for n in self.internal_names]) if self.internal_names \
            else ca.SX(0, 1)
        ins = [c, y, r, tau, sat, k, P, j, a_now, t_now, u_prev, r_rate]
        names = ["c", "y", "r", "tau_meas", "sat", "k", "P", "substep", "alpha_now", "tau_now",
                 "u_prev", "r_rate"]
        fname = "ctrl_" + c_identifier(sc.name) + {0: "_hold", 1: "_shortcut",
                                                    2: "_sample"}.get(phase, "")
        if not analysis:
            flag = every = None
            if ctx.flags:
                try:  # the samples of the scheme's own: where any flag is 1; and where all are
                    fl = ca.vertcat(*ctx.flags)
                    flag = ca.Function("ctrl_flag", [k, P], [ca.sum1(fl) > 0.5], ["k", "P"],
                                       ["flag"])
                    every = ca.Function("ctrl_flag_all", [k, P], [ca.sum1(fl) > fl.numel() - 0.5],
                                        ["k", "P"], ["flag"])
                except RuntimeError:  # a flag of more than k and P (free variables)
                    flag = every = None
            return (ca.Function(fname, ins, [c_next, u, w], names, ["c_next", "u_cmd", "w"]), flag,
                    tuple(n for n, _ in ctx.shortcuts), every)
        h = ca.vertcat(*[s for _, s, _ in ctx.holds]) if ctx.holds else ca.SX(0, 1)
        hexpr = ca.vertcat(*[e for _, _, e in ctx.holds]) if ctx.holds else ca.SX(0, 1)
        f = ca.Function(fname + "_lin", ins + [h], [c_next, u, w], names + ["h"],
                        ["c_next", "u_cmd", "w"])
        held = ca.Function(fname + "_held", ins + [h], [hexpr], names + ["h"], ["h_expr"])
        return f, held, tuple((n, int(s.numel())) for n, s, _ in ctx.holds)

    def _user(self, fn, what):
        try:
            return fn()
        except TwinrotorInputError as exc:
            msg, src = str(exc), getattr(self.scheme, "source", None)
            if f"scheme {self.scheme.name!r}" in msg:  # already names the scheme: add the file
                raise TwinrotorInputError(f"{src}: {msg}" if src else msg) from None
            raise TwinrotorInputError(f"{self._where()}: {msg}") from None
        except (Exception, SystemExit) as exc:  # a user's step that exits: said, not obeyed
            if getattr(self.scheme, "source", None) is None:
                raise
            raise user_code_error(self.scheme, what, exc) from None

    def _where(self):
        src = getattr(self.scheme, "source", None)
        return f"{src}: scheme {self.scheme.name!r}" if src else f"scheme {self.scheme.name!r}"

    # ----------------------------------------------------------------------------------------
    # the loop
    @functools.cached_property
    def _blocks(self):
        d_init, dist = _component_call(self.disturbances, disturbance_function, self.disturbances, self.P)
        m_init, met = _component_call(self.metrics, metric_function, self.metrics, self.P)
        return d_init, dist, m_init, met

    @property
    def disturbance(self) -> ca.Function:
        """``dist(k, ds, w_ext, P) -> (d, ds_next, s)``: the disturbance block (all kinds)."""
        return self._blocks[1]

    @functools.cached_property
    def _reference_blocks(self):
        return reference_function(self.references)

    @property
    def reference(self) -> ca.Function:
        """``ref(k, rs, ext, Pr) -> (r, r_rate, rs_next)``: the reference block
        (:func:`twinrotor.references.reference_function`; ``Pr`` = :meth:`_ref_params` of P)."""
        return self._reference_blocks[1]

    @property
    def reference_init(self) -> ca.Function:
        """``ref_init(Pr) -> rs0``: the reference block's initial state."""
        return self._reference_blocks[0]

    def _ref_params(self, P):
        return self.P.sub(P, list(reference_layout(self.references).names))

    def reference_parameters(self, P):
        """The entries of ``P`` the reference block reads (its ``Pr``, :attr:`reference`)."""
        return self._ref_params(P)

    @property
    def metric(self) -> ca.Function:
        """``met(acc, k, y, r, y0, u, sat, alpha, x_next, P) -> (acc_next, logs)``: the metric
        block (:func:`twinrotor.metrics.metric_function`), what the step feeds each sample."""
        return self._blocks[3]

    @property
    def metric_init(self) -> ca.Function:
        """``acc_init() -> acc0``: the metric block's initial accumulators."""
        return self._blocks[2]

    def _ref_ext(self, w_ext):
        return w_ext[2:2 + N_EXT_REF] if self.n_ext > 2 else ca.DM.zeros(N_EXT_REF)

    @property
    def disturbance_init(self) -> ca.Function:
        """``dist_init(P) -> ds0``: the disturbance block's initial state."""
        return self._blocks[0]

    def torque_measurement(self) -> ca.Function:
        """``tau_meas(u_prev, v, P) -> tau``: what a torque sensor on the rotors reads, the true
        thrust gains times the voltages applied in the previous sample (eq. 21), or with a rotor
        lag times the thrust voltages ``v`` now."""
        u_prev, v, P = ca.SX.sym("u_prev", 2), ca.SX.sym("v", 2), ca.SX.sym("P", len(self.P))
        K = ca.reshape(self.P.sub(P, ["plant.K_pp", "plant.K_yp", "plant.K_py", "plant.K_yy"]), 2, 2)
        return ca.Function("tau_meas", [u_prev, v, P], [ca.mtimes(K, v if self.lag else u_prev)],
                           ["u_prev", "v", "P"], ["tau"])

    def measure(self) -> ca.Function:
        """``measure(x, ns, P, noisy) -> (y, ns_next)``: what the controller reads of the state x
        (the encoders' angles with ``sensor.model = encoder``, noise only if ``noisy``; the true
        rates), and the noise generator's next state."""
        x, P = ca.SX.sym("x", NX), ca.SX.sym("P", len(self.P))
        ns, noisy = ca.SX.sym("ns", len(self.sens)), ca.SX.sym("noisy")
        if not self.encoder:
            return ca.Function("measure", [x, ns, P, noisy], [x, ns], ["x", "ns", "P", "noisy"],
                               ["y", "ns_next"])
        L = self.P
        g = lambda stem: L.sub(P, [stem + "_pitch", stem + "_yaw"])  # noqa: E731
        ang, ns_next = encoder()(x[0:2], ns, g("sensor.counts"), noisy * g("sensor.noise"),
                                 g("sensor.bias"))
        return ca.Function("measure", [x, ns, P, noisy], [ca.vertcat(ang, x[2:4]), ns_next],
                           ["x", "ns", "P", "noisy"], ["y", "ns_next"])

    @functools.cached_property
    def init(self) -> ca.Function:
        """``cl_init(P) -> z0``: the loop at rest at the initial angles, accumulators empty.

        With ``sim.start_trimmed`` = 1 (default) the previous voltages are the trim voltages of
        the controller's model, as if the helicopter had been held at rest there before the step;
        with 0 they are zero.
        """
        L, P = self.P, ca.SX.sym("P", len(self.P))
        x0 = _STATES.assemble({"theta": L.get(P, "sim.theta0"), "psi": L.get(P, "sim.psi0"),
                               "theta_dot": 0, "psi_dot": 0})
        rs0 = self.reference_init(self._ref_params(P))
        ext0 = ca.SX.sym("ext0", N_EXT_REF)  # the file kind's first samples: an input of cl_init
        r = self.reference(0, rs0, ext0 if self.n_ext > 2 else ca.DM.zeros(N_EXT_REF),
                           self._ref_params(P))[0]
        ns0 = L.sub(P, ["sensor.ns0_a", "sensor.ns0_b"]) if self.encoder else ca.SX(0, 1)
        y0 = self.measure()(x0, ns0, P, 0)[0]  # the encoders at rest, without noise
        c0 = self.controller_init(y0, r, P)
        Kinv = ca.reshape(L.sub(P, ["nom.Kinv_00", "nom.Kinv_10", "nom.Kinv_01", "nom.Kinv_11"]), 2, 2)
        mgl = L.get(P, "nom.ff_gain") * L.get(P, "nom.K_00")
        u_trim = L.get(P, "sim.start_trimmed") * ca.mtimes(Kinv, ca.vertcat(
            mgl * ca.cos(y0[0]), 0))
        d_init, _, m_init, _ = self._blocks
        # the commands on their way and the voltage the plant holds: the trim's, as before t = 0
        io0 = {n: u_trim[0 if n.endswith("_theta") else 1] for n in self.io.names if n != "jit_rng"}
        if self.jitter:
            io0["jit_rng"] = L.get(P, "sim.jitter_rng0")
        z0 = self.z.assemble({"x.": x0, "act.": u_trim if self.lag else ca.SX(0, 1),
                              "sens.": ns0, "c.": c0, "loop.u_prev_theta": u_trim[0],
                              "loop.u_prev_psi": u_trim[1], "loop.sat_theta": 0, "loop.sat_psi": 0,
                              "loop.k": 0, "io.": self.io.assemble(io0) if len(self.io) else ca.SX(0, 1),
                              "r.": rs0, "d.": d_init(P), "m.": m_init.call([])[0]})
        if self.n_ext > 2:
            return ca.Function("cl_init", [P, ext0], [z0], ["P", "ext0"], ["z0"])
        return ca.Function("cl_init", [P], [z0], ["P"], ["z0"])

    def _sample(self, ctrl, extra=(), linear_sensor=False):
        """One sample of plant and controller (SX): ``(x, c, u_prev, sat, act, ns, io, k, r, d, P,
        r_rate, *extra) -> (x_next, c_next, u_last, sat_last, act_next, ns_next, io_next, u0,
        u_cmd0, w0, alpha0, sat0, y0, v0)``, the *0 being those of the first substep (what the log
        and the metrics see); ``act`` the thrust voltages (empty without a rotor lag), ``ns`` the
        measurement noise's generator (empty without encoders), ``io`` the loop's timing state
        (:mod:`twinrotor.model.timing`: the commands on their way to the plant, the voltage it
        holds, the timing generator; empty for the ideal loop). ``linear_sensor``: the encoders
        read the exact angles (their describing gain is 1) and the timing is the nominal one
        (no jitter, no missed deadline; the I/O delay stays): the linear analysis."""
        L = self.P
        x, c = ca.SX.sym("x", 4), ca.SX.sym("c", len(self.c))
        u_prev, sat, k, r, d = (ca.SX.sym(n, m) for n, m in (("u_prev", 2), ("sat", 2), ("k", 1),
                                                               ("r", 2), ("d", 2)))
        act, ns = ca.SX.sym("act", len(self.act)), ca.SX.sym("ns", len(self.sens))
        io = ca.SX.sym("io", len(self.io))
        P, r_rate = ca.SX.sym("P", len(L)), ca.SX.sym("r_rate", 4)
        ins = [x, c, u_prev, sat, act, ns, io, k, r, d, P, r_rate, *extra]
        p = L.sub(P, [f"plant.{n}" for n in PARAM_NAMES])
        dt_fast = L.get(P, "sim.dt") / self.n_substeps
        u_max = L.sub(P, ["plant.u_p_max", "plant.u_y_max"])
        K = ca.reshape(L.sub(P, ["plant.K_pp", "plant.K_yp", "plant.K_py", "plant.K_yy"]), 2, 2)
        hw = L.sub(P, list(HW_KEYS))
        rig = (plant_step(self.lag, self.stops, self.coulomb)
               if (self.lag or self.stops or self.coulomb) else None)
        timed = len(self.io) > 0
        if timed and (self.n_substeps > 1 or self.uses_now):
            raise TwinrotorInputError(f"{self._where()}: afc.substeps > 1 and afc.delay = 0 run "
                                      "with the ideal timing only (sim.io_delay = 0, "
                                      "sim.jitter_model = ideal)")
        Q = self.io
        # the voltage the plant held over the previous sample: the last command in the ideal loop
        u_hold = Q.sub(io, ["u_plant_theta", "u_plant_psi"]) if timed else u_prev
        chain = [u_prev] + [Q.sub(io, [f"u_delay{i}_theta", f"u_delay{i}_psi"])
                            for i in range(2, self.io_delay + 1)]  # u_{k-1}, ..., u_{k-d}
        jitter = self.jitter and not linear_sensor
        if jitter:
            lat, missed, rng_next = timing_draw()(Q.get(io, "jit_rng"), L.get(P, "sim.jitter"),
                                                  L.get(P, "sim.dt"), L.get(P, "sim.jitter_miss"))
        elif self.jitter:  # the nominal timing: the generator stands still
            lat, missed, rng_next = 0, 0, Q.get(io, "jit_rng")

        def plant(x, act, u, h):
            if rig is None:
                x_next, xdot = rk4_with_rate()(x, u, d, p, h)
                return x_next, act, xdot
            x_next, v_next, xdot = rig(x, act if self.lag else u_hold, u, d, p, hw, h)
            return x_next, (v_next if self.lag else act), xdot

        first = None
        for j in range(self.n_substeps):
            if jitter:  # the sample is taken e_k late: until then the plant holds its voltage
                x, act, _ = plant(x, act, u_hold, lat)
            v = act if self.lag else u_hold  # the thrust voltages now
            y, ns = (x, ns) if linear_sensor else self.measure()(x, ns, P, 1)
            tau_meas = self.torque_measurement()(u_hold, v, P)
            args = [c, y, r, tau_meas, sat, k, P, j]
            if self.uses_now:
                # the command that the acceleration and torque it causes imply: the plant's
                # acceleration is affine in u and the step affine in what it measures, so one
                # Newton step from u = 0 solves u = ctrl(alpha(u), K u) exactly
                u_s = ca.SX.sym("u_s", 2)
                d_all = d + coulomb_torque(x, hw[5:7]) if self.coulomb else d
                a_u = _STATES.sub(derive_dynamics()(x, u_s, d_all, p), ["theta_dot", "psi_dot"])
                F = u_s - ctrl(*args, a_u, ca.mtimes(K, u_s), u_prev, r_rate, *extra)[1]
                J = ca.jacobian(F, u_s)
                F0 = ca.substitute(F, u_s, ca.DM.zeros(2))
                J0 = ca.substitute(J, u_s, ca.DM.zeros(2))
                det = J0[0, 0] * J0[1, 1] - J0[0, 1] * J0[1, 0]
                u_star = -ca.vertcat(J0[1, 1] * F0[0] - J0[0, 1] * F0[1],
                                     J0[0, 0] * F0[1] - J0[1, 0] * F0[0]) / det
                a_now = ca.substitute(a_u, u_s, u_star)
                t_now = ca.mtimes(K, u_star)
            else:
                a_now = t_now = ca.DM.zeros(2)
            c, u_cmd, w = ctrl(*args, a_now, t_now, u_prev, r_rate, *extra)
            u = ca.fmin(ca.fmax(u_cmd, -u_max), u_max)
            sat = ca.if_else(u_cmd > u_max, 1, 0) - ca.if_else(u_cmd < -u_max, 1, 0)
            u_plant = chain[self.io_delay - 1] if self.io_delay else u  # u_{k-d}
            if jitter:  # a missed deadline: the command is not written, the plant keeps its own
                u_plant = ca.if_else(missed, u_hold, u_plant)
            x_next, v_next, xdot = plant(x, act, u_plant, dt_fast - lat if jitter else dt_fast)
            if first is None:
                first = (u, u_cmd, w, _STATES.sub(xdot, ["theta_dot", "psi_dot"]), sat, y,
                         v if self.lag else u_plant)
            x, u_prev, act, u_hold = x_next, u, v_next, u_plant
            chain = [u] + chain[:-1]
        io_next = {}
        if timed:
            io_next = dict(zip(delay_names(self.io_delay), ca.vertsplit(ca.vertcat(*chain[1:])))) \
                if self.io_delay > 1 else {}
            io_next |= {"u_plant_theta": u_hold[0], "u_plant_psi": u_hold[1]}
            if self.jitter:
                io_next["jit_rng"] = rng_next
        io_next = Q.assemble(io_next) if timed else ca.SX(0, 1)
        return ins, (x, c, u_prev, sat, act, ns, io_next, *first)

    @functools.cached_property
    def step(self) -> ca.Function:
        """``cl_step_<scheme>(z, w_ext, P) -> (z_next, log)``: one sample of the closed loop."""
        return self._step(self.controller, "")

    @functools.cached_property
    def sample_flag(self) -> ca.Function | None:
        """``cl_flag(z, P) -> flag``: 1 at the samples where a multirate scheme recomputes
        (:meth:`~twinrotor.controllers.base.StepContext.every`), else 0; None for a scheme that
        computes at every sample (see :attr:`controller_hold`). Where it is 0, :attr:`step_hold`
        computes what :attr:`step` computes (the compiled loops run it there)."""
        if self.controller_hold is None:
            return None
        z, P = ca.SX.sym("z", len(self.z)), ca.SX.sym("P", len(self.P))
        flag = self._controller(analysis=False)[1](self.z.get(z, "loop.k"), P)
        return ca.Function("cl_flag", [z, P], [flag], ["z", "P"], ["flag"])

    @functools.cached_property
    def step_hold(self) -> ca.Function | None:
        """``cl_step_<scheme>_hold(z, w_ext, P) -> (z_next, log)``: :attr:`step` where
        :attr:`sample_flag` is 0 (:attr:`controller_hold` in the loop); None without one."""
        return None if self.controller_hold is None else self._step(self.controller_hold, "_hold")

    @functools.cached_property
    def step_shortcut(self) -> ca.Function | None:
        """``cl_step_<scheme>_shortcut(z, w_ext, P) -> (z_next, log)``: :attr:`step` built with the
        scheme's :meth:`~twinrotor.controllers.base.StepContext.shortcut` condition the constant 1
        (:attr:`controller_shortcut` in the loop): where the condition, which its log holds at
        :attr:`shortcut_index` (without one: where every flag of its samples is 1), is 1, it computes
        what :attr:`step` computes; None without :attr:`controller_shortcut`."""
        return None if self.controller_shortcut is None else self._step(self.controller_shortcut,
                                                                     "_shortcut")

    @functools.cached_property
    def shortcut_index(self) -> int | None:
        """The row of the log that holds the scheme's shortcut() condition; None without one."""
        names = self._controller(analysis=False)[2]
        return None if self.controller_shortcut is None or not names \
            else self.log_names.index(names[0])

    @functools.cached_property
    def step_shortcut_without_log(self) -> ca.Function | None:
        """``cl_shortcut_step(z, w_ext, P) -> (z_next, shortcut)``: :attr:`step_shortcut`'s next state
        and its condition (1: z_next is :attr:`step`'s, else run :attr:`step`): the shortcut()
        condition, or without one where every flag of :meth:`StepContext.every` is 1 (all of a
        scheme's periods at their sample; :attr:`sample_flag` is 1 where any is)."""
        if self.step_shortcut is None:
            return None
        z, w = ca.SX.sym("z", len(self.z)), ca.SX.sym("w_ext", self.n_ext)
        P = ca.SX.sym("P", len(self.P))
        z_next, log = self.step_shortcut(z, w, P)
        if self.shortcut_index is not None:
            cond = log[self.shortcut_index]
        else:  # the build with every flag 1: where every flag is 1 (a scheme of several periods)
            cond = self._controller(analysis=False)[3](self.z.get(z, "loop.k"), P)
        out = ca.cse(ca.vertcat(z_next, cond))
        return ca.Function("cl_shortcut_step", [z, w, P], [out[:-1], out[-1]],
                           ["z", "w_ext", "P"], ["z_next", "shortcut"])

    def shortcut_path(self, log: bool = False):
        """:attr:`step_shortcut` (``log``; only with a shortcut() condition, which the log holds)
        or :attr:`step_shortcut_without_log` for the compiled loops, which run it first at a
        multirate scheme's samples and the whole step only where its condition is 0 (in any lane
        of a group), when it costs at most :data:`SHORTCUT_SHARE` of the whole step's
        instructions; else None."""
        if log and self.shortcut_index is None:
            return None
        fast = self.step_shortcut if log else self.step_shortcut_without_log
        full = self.step if log else self.step_without_log
        if self.multirate(log) is None or fast is None \
                or fast.n_instructions() > SHORTCUT_SHARE * full.n_instructions():
            return None
        return fast

    def _step(self, controller, suffix):
        L, Z = self.P, self.z
        z, w_ext = ca.SX.sym("z", len(Z)), ca.SX.sym("w_ext", self.n_ext)
        P = ca.SX.sym("P", len(L))
        x, c = Z.part(z, "x."), Z.part(z, "c.")
        act, ns = Z.part(z, "act."), Z.part(z, "sens.")
        u_prev = Z.sub(z, ["loop.u_prev_theta", "loop.u_prev_psi"])
        sat_prev = Z.sub(z, ["loop.sat_theta", "loop.sat_psi"])
        k = Z.get(z, "loop.k")
        ds, acc = Z.part(z, "d."), Z.part(z, "m.")
        rs = Z.part(z, "r.")
        r, r_rate, rs_next = self.reference(k, rs, self._ref_ext(w_ext), self._ref_params(P))
        _, dist, _, met = self._blocks
        d, ds_next, s = dist(k, ds, w_ext[0:2], P)
        ins, outs = self._sample(controller)
        sample = ca.Function("sample", ins, list(outs))
        io = Z.part(z, "io.")
        (x_next, c_next, u_last, sat_last, act_next, ns_next, io_next, u, u_cmd, w, alpha, sat, y,
         v) = sample(x, c, u_prev, sat_prev, act, ns, io, k, r, d, P, r_rate)
        # a non-finite command (hidden by the saturation's fmin/fmax) counts as divergence too
        finite = ca.sum1(ca.fabs(u_cmd)) < ca.inf
        # x_next / 0 where not: non-finite, written without a NaN select (which keeps the lane
        # writer's loops vectorisable)
        x_check = x_next / ca.if_else(finite, 1, 0)
        y0 = L.sub(P, ["sim.theta0", "sim.psi0"])
        angles = _STATES.sub(x, ["theta", "psi"])
        acc_next, mlog = met(acc, k, angles, r, y0, u, ca.fabs(sat), alpha, x_check, P)
        z_next = Z.assemble({"x.": x_next, "act.": act_next, "sens.": ns_next, "c.": c_next,
                             "loop.u_prev_theta": u_last[0],
                             "loop.u_prev_psi": u_last[1], "loop.sat_theta": sat_last[0],
                             "loop.sat_psi": sat_last[1], "loop.k": k + 1, "io.": io_next,
                             "r.": rs_next,
                             "d.": ds_next,
                             "m.": acc_next})
        K = ca.reshape(L.sub(P, ["plant.K_pp", "plant.K_yp", "plant.K_py", "plant.K_yy"]), 2, 2)
        tau = ca.mtimes(K, v)
        core = dict(zip(STATE_NAMES, ca.vertsplit(x))) | {
            "u_theta": u[0], "u_psi": u[1], "d_theta": d[0], "d_psi": d[1], "tau_theta": tau[0],
            "tau_psi": tau[1], "alpha_theta": alpha[0], "alpha_psi": alpha[1], "s_theta": s[0],
            "s_psi": s[1], "ref_theta": r[0], "ref_psi": r[1], "theta_meas": y[0],
            "psi_meas": y[1], "v_theta": v[0], "v_psi": v[1]}
        core |= dict(zip(self.log_names[len(CORE_LOG):], ca.vertsplit(ca.vertcat(mlog, w))))
        log = self.log.assemble(core)
        # "cl_step_" + the scheme: no scheme's name makes it "cl_init" or "cl_flag"
        return ca.Function("cl_step_" + c_identifier(self.scheme.name) + suffix, [z, w_ext, P],
                           [z_next, log], ["z", "w_ext", "P"], ["z_next", "log"])

    def sample_map(self):
        """The sample map for the linear analysis: ``(f, holds)`` with ``f(x, c, u_prev, sat, act,
        ns, io, k, r, d, P, r_rate, h) -> (x_next, c_next, u_prev_next, sat_next, act_next,
        ns_next, io_next, ...)`` (:meth:`_sample` with the nominal timing, the step with its held
        values as inputs ``h``)."""
        f, _, holds = self.controller_analysis()
        h = ca.SX.sym("h", sum(n for _, n in holds))
        ins, outs = self._sample(f, (h,), linear_sensor=True)
        return ca.Function("sample_lin", ins, list(outs)), holds

    @functools.cached_property
    def step_without_log(self) -> ca.Function:
        """``cl_step(z, w_ext, P) -> z_next``: :attr:`step` without its log, common
        subexpressions of the composed graph eliminated once."""
        return self._without_log(self.step, "cl_step")

    @functools.cached_property
    def step_hold_without_log(self) -> ca.Function | None:
        """``cl_hold(z, w_ext, P) -> z_next``: :attr:`step_hold` without its log; None without
        one."""
        return None if self.step_hold is None else self._without_log(self.step_hold, "cl_hold")

    def multirate(self, log: bool = False):
        """``(hold, flag)`` for the compiled loops: :attr:`step_hold` (``log``) or
        :attr:`step_hold_without_log` and :attr:`sample_flag`, where the hold step costs at most
        three quarters of the operations of the whole step (:data:`HOLD_SHARE`; what a scheme's
        log keeps computing at every sample stays in it); else None, and every sample runs the
        whole step."""
        hold = self.step_hold if log else self.step_hold_without_log
        full = self.step if log else self.step_without_log
        if hold is None or hold.n_instructions() > HOLD_SHARE * full.n_instructions():
            return None
        return hold, self.sample_flag

    def _without_log(self, step, name):
        z, w = ca.SX.sym("z", len(self.z)), ca.SX.sym("w_ext", self.n_ext)
        P = ca.SX.sym("P", len(self.P))
        z_next = ca.cse(step(z, w, P)[0])
        return ca.Function(name, [z, w, P], [z_next], ["z", "w_ext", "P"], ["z_next"])

    @functools.lru_cache(maxsize=None)
    def _block(self, n, with_log):
        f = self.step if with_log else self.step_without_log
        return f.mapaccum(f"cl_block_{n}", n)

    def run(self, P, W=None, log: bool = False, progress=None):
        """Run one parameter vector in the CasADi VM, in blocks of :data:`BLOCK` samples.

        Returns the final loop state (layout :attr:`z`) and the log (signals x samples; empty
        when ``log`` is False). ``W``: the external input (:attr:`n_ext` x N: the user
        disturbance, then the ``file`` reference's samples), zeros if None; ``progress``: called
        with the number of samples of each finished block.
        """
        P = np.asarray(P, dtype=float)
        n = int(self.P.get(P, "sim.n_steps"))
        zeros = np.zeros((self.n_ext, BLOCK))
        if self.n_ext > 2:
            if W is None or W.shape[0] != self.n_ext:
                raise TwinrotorInputError("ref.kind = file needs the reference's samples "
                                          "(--reference-file, or simulate(reference=...))")
            z = np.array(self.init(P, W[2:, 0])).ravel()
        else:
            z = np.array(self.init(P)).ravel()
        # the log is filled in place: peak memory is the log plus one block
        logs = np.empty((len(self.log_names), n if log else 0))
        done = 0
        while done < n:
            b = min(BLOCK, n - done)
            w = zeros[:, :b] if W is None else W[:, done:done + b]
            out = self._block(b, log)(z, w, P)
            if log:
                zs, lg = out
                logs[:, done:done + b] = np.asarray(lg)
            else:
                zs = out
            z = np.array(zs)[:, -1]
            done += b
            if progress is not None:
                progress(b)
        return z, logs

    def metrics_of(self, z, P) -> dict:
        """The flat metrics record of a final loop state ``z`` for parameters ``P``."""
        cols = self.metrics_many(np.asarray(z, dtype=float).reshape(1, -1),
                                 np.asarray(P, dtype=float).reshape(1, -1))
        return record_of(cols, 0)

    def metrics_many(self, Z, P) -> dict:
        """The metrics records of many runs as columns, ``{key: array or list}`` in the order of
        :meth:`metrics_of`'s record (:func:`twinrotor.metrics.finalize_many`): Z (n, len(z))
        the final loop states, P (n, len(P)) their parameters; row j is
        ``metrics_of(Z[j], P[j])``, value for value."""
        Z = np.asarray(Z, dtype=float).reshape(-1, len(self.z))
        P = np.asarray(P, dtype=float).reshape(len(Z), len(self.P))
        c = lambda n: P[:, self.P.index(n)]
        rec = finalize_many(self.metrics, Z[:, self.z.slice("m.")],
                            np.column_stack([c("sim.ref_pitch"), c("sim.ref_yaw")]),
                            np.column_stack([c("sim.theta0"), c("sim.psi0")]),
                            c("sim.dt"), np.floor(c("sim.n_steps")), _Columns(self.P, P))
        if type(self.scheme).final_metrics is not Scheme.final_metrics:
            diverged = rec.get("diverged")
            for j in range(len(Z)):
                if diverged is not None and diverged[j]:
                    continue
                extra = self.scheme.final_metrics(_Named(self.z, Z[j]), _Named(self.P, P[j]))
                unknown = sorted(set(extra) - set(rec))
                if unknown:
                    raise TwinrotorInputError(f"{self._where()}: final_metrics reports "
                                              f"{unknown[0]!r}, which no metric declares")
                for k, v in extra.items():
                    col = rec[k]
                    if isinstance(col, np.ndarray) and col.dtype != float:
                        col = rec[k] = col.astype(object)
                    col[j] = float(v)
        if not self.inactive_metrics:
            return rec
        rec |= {k: np.full(len(Z), math.nan) for k in metric_columns(self.inactive_metrics)}
        return {k: rec[k] for k in metric_columns()}


class _Columns(Mapping):
    """The columns of parameter rows by name (``{key: (n,) array}``, no dict built)."""

    def __init__(self, layout, rows):
        self._layout, self._rows = layout, rows

    def __getitem__(self, name):
        return self._rows[:, self._layout.index(name)]

    def __iter__(self):
        return iter(self._layout.names)

    def __len__(self):
        return len(self._layout.names)


class _Named(Mapping):
    """A vector read by name through its layout (no dict built: :meth:`ClosedLoop.metrics_of`
    runs once per scenario of every sweep)."""

    def __init__(self, layout, vec):
        self._layout, self._vec = layout, vec

    def __getitem__(self, name):
        return float(self._vec[self._layout.index(name)])

    def __iter__(self):
        return iter(self._layout.names)

    def __len__(self):
        return len(self._layout.names)


# ------------------------------------------------------------------------------------------------
def closed_loop(scheme, config: Config | None = None) -> ClosedLoop:
    """The :class:`ClosedLoop` of ``scheme`` (a name, a ``.py`` file or a Scheme) for the build
    options of ``config`` (default: the defaults); cached."""
    scheme = resolve_scheme(scheme)
    config = config or Config()
    return _loop(scheme, loop_build_options(scheme, config), generation())


@functools.lru_cache(maxsize=64)
def _loop(scheme, build, gen):
    return ClosedLoop(scheme, build)


def simulate(controller, config=None, disturbance=None, log: bool = True,
             progress=None, reference=None, runner=None) -> SimulationResult:
    """Simulate one closed-loop run (in the CasADi virtual machine, unless ``runner`` gives
    another way; :func:`twinrotor.simulate` runs the compiled C).

    Parameters
    ----------
    controller : str or Scheme
        A registered scheme's name (:data:`twinrotor.components.SCHEMES`), a Python file
        defining ``SCHEME``, or a Scheme.
    config : Config or mapping, optional
        The configuration, or a mapping of overrides of the defaults
        (``{"disturbance.kind": "sine"}``).
    disturbance : array_like, optional
        For ``disturbance.kind == "array"``: the user's signal, shape (N,) (both axes) or (N, 2),
        N = duration / dt samples; it is scaled by the injection gains.
    log : bool
        Keep the signals (False: only the metrics).
    progress : callable, optional
        Called with the number of samples done after each block of :data:`BLOCK`.
    reference : array_like, optional
        For ``ref.kind_* == "file"``: the references (rad) at the samples, shape (N, 2) (pitch,
        yaw), or the :func:`twinrotor.references.file_samples` of a file (6, N).
    runner : callable, optional
        ``runner(loop)``: a function with the signature and results of :meth:`ClosedLoop.run`
        for the loop, or None for :meth:`ClosedLoop.run` itself (the virtual machine).

    Returns
    -------
    SimulationResult
    """
    scheme = resolve_scheme(controller)
    config = Config.of(config)
    config.validate()
    scheme.validate(config)
    loop = closed_loop(scheme, config)
    n = config.n_steps
    check_work(Work("simulate" + (f" with {len(loop.log_names) + 1} signals logged" if log else ""),
                    1, n, values=n * (len(loop.log_names) + 1) if log else 0),
               hint="shorten sim.duration, or run without a log (metrics only: simulate "
                    "without --plot/--out, or a sweep)")
    W = _external(config, disturbance, n)
    R = _reference_input(loop, config, reference, n)
    check_reference(config, R)
    if R is not None:
        W = np.vstack([np.zeros((2, n)) if W is None else W, R])
    P = loop.vector(config)
    run = (runner(loop) if runner is not None else None) or loop.run
    z, sig = run(P, W, log, progress)
    metrics = loop.metrics_of(z, P)
    t = np.arange(n) * config.value("sim.dt")
    return SimulationResult(scheme.name, config, t if log else t[:0], sig, loop.log_names,
                            loop.log_units, metrics, internal_names=loop.internal_names)


def _component_call(components, fn, *args):
    """``fn(*args)`` (building the blocks of ``components``), a failure named by the component
    and its file: a user's broken disturbance or metric gives one line, not a traceback."""
    try:
        return fn(*args)
    except TwinrotorInputError:
        raise
    except Exception as exc:
        import traceback

        files = {getattr(c, "source", None) for c in components} - {None}
        tb = traceback.extract_tb(exc.__traceback__)
        hit = [f for f in tb if f.filename in files]
        if not hit:
            raise
        raise TwinrotorInputError(f"{hit[-1].filename}, line {hit[-1].lineno}: "
                                  f"{type(exc).__name__}: {exc}") from None


def _external(config, disturbance, n):
    if config.value("disturbance.kind") != "array":
        if disturbance is not None:
            raise TwinrotorInputError("a disturbance array was given but disturbance.kind is "
                                      f"{config.value('disturbance.kind')!r}; set disturbance.kind=array")
        return None
    if disturbance is None:
        raise TwinrotorInputError("disturbance.kind=array needs a disturbance array")
    a = np.asarray(disturbance)
    if not np.issubdtype(a.dtype, np.number) or np.iscomplexobj(a):
        raise TwinrotorInputError(f"disturbance array has dtype {a.dtype}: expected real numbers")
    a = a.astype(float)
    if a.ndim == 1:
        a = np.vstack([a, a])
    elif a.ndim == 2 and a.shape[1] == 2:
        a = a.T
    else:
        raise TwinrotorInputError(f"disturbance array has shape {a.shape}: expected (N,) or (N, 2)")
    if a.shape[1] != n:
        raise TwinrotorInputError(f"disturbance array has {a.shape[1]} samples: expected "
                                  f"duration / dt = {n}")
    if not np.all(np.isfinite(a)):
        raise TwinrotorInputError("disturbance array contains non-finite values")
    return np.ascontiguousarray(a)


def _reference_input(loop, config, reference, n):
    from twinrotor.references import file_samples

    if loop.n_ext == 2:
        if reference is not None:
            raise TwinrotorInputError("reference samples were given but no axis has ref.kind = "
                                      "file; set ref.kind_pitch=file and/or ref.kind_yaw=file")
        return None
    if reference is None:
        raise TwinrotorInputError("ref.kind = file needs the reference's samples "
                                  "(--reference-file, or simulate(reference=...))")
    a = np.asarray(reference, dtype=float)
    if a.shape == (N_EXT_REF, n):
        return np.ascontiguousarray(a)
    if a.ndim == 2 and a.shape == (n, 2):
        dt = config.value("sim.dt")
        return file_samples(np.arange(n) * dt, a, n, dt)
    raise TwinrotorInputError(f"reference array has shape {a.shape}: expected ({n}, 2) "
                              f"(duration / dt samples of pitch and yaw, rad)")


def scheme_names() -> tuple:
    """The registered schemes' names."""
    return SCHEMES.names()

