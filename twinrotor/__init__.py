"""twinrotor: symbolic modelling, analysis, code generation and fast simulation of a 2-DOF
twin-rotor helicopter under PID and intelligent active force control.

The public API, in python-control's conventions (SI units, radians; results with labelled
signals)::

    import twinrotor as tr

    r = tr.simulate("pid-afc", {"disturbance.kind": "sine"})
    r.metrics["pitch_settling_time"], r.to_pandas(), r.to_response(), r.plot("run.png")

    cfg = tr.Config().with_overrides({"pid.kp_pitch": 60.0})
    df = tr.run_sweep(tr.Sweep(axes=(("controller", ("pid", "pid-afc")),
                                     ("disturbance.kind", ("sine", "pulse")))))
    m = tr.margins_report("pid-afc", cfg)[0]          # or tr.analysis for the pieces

    class MyScheme(tr.Scheme): ...                    # a controller of your own
    tr.register(MyScheme()); tr.load_scheme("examples/custom_controller.py")

    rig = tr.Config.rig("quanser")                    # encoders, rotor lag, stops, no torque sensor
    tr.export_controller("pid-afc", rig, out="ctrl/") # the controller alone as C99
    res = tr.tune_gains("pid-afc", budget=60.0)       # gains through the compiled loop
    cmp = tr.compare_schemes(["pid", "pid-afc"], draws=5)   # the schemes under the same tests
    study = tr.feasibility_map(rig, quick=True)       # the AFC on the rig

    exp = tr.excite("pid", rig, duration=60.0)        # an experiment within the voltage limits
    est = tr.identify(tr.read_logs(["log.csv"]), rotor_lag=True, delay=True)
    est.headline, est.residual_tests, est.to_config() # held-out fit, checks, the identified rig
    tr.replay(exp.log, config=est.to_config()).fit    # the model on a log

Every function takes the controller first, then the configuration (a :class:`Config`, a mapping
of overrides by dotted key, or None for the defaults), then its options by keyword. Angles are
in radians; where a function also takes degrees it says so with ``deg=True``. Names are
imported on first use, so ``import twinrotor`` stays light.
"""

__version__ = "0.3.0"

_API = {
    "simulate": "twinrotor.engines.run",
    "closed_loop": "twinrotor.closed_loop",
    "ClosedLoop": "twinrotor.closed_loop",
    "SimulationResult": "twinrotor.result",
    "Config": "twinrotor.params",
    "param_table": "twinrotor.params",
    "Sweep": "twinrotor.engines.sweep",
    "run_sweep": "twinrotor.engines.sweep",
    "load_sweep_toml": "twinrotor.engines.sweep",
    "PRESETS": "twinrotor.model.plant",
    "Plant": "twinrotor.model.plant",
    "load_plant": "twinrotor.model.plant",
    "Scheme": "twinrotor.controllers.base",
    "Part": "twinrotor.controllers.base",
    "load_scheme": "twinrotor.controllers.user",
    "Disturbance": "twinrotor.disturbances",
    "Metric": "twinrotor.metrics",
    "Param": "twinrotor.components",
    "State": "twinrotor.components",
    "Signal": "twinrotor.components",
    "Output": "twinrotor.components",
    "Derived": "twinrotor.components",
    "axis_params": "twinrotor.components",
    "axis_states": "twinrotor.components",
    "axis_signals": "twinrotor.components",
    "register": "twinrotor.components",
    "load_plugin": "twinrotor.components",
    "SCHEMES": "twinrotor.components",
    "DISTURBANCES": "twinrotor.components",
    "METRICS": "twinrotor.components",
    "margins_report": "twinrotor.analysis.report",
    "export_controller": "twinrotor.codegen.controller",
    "feasibility_map": "twinrotor.studies.rig_study",
    "compare_schemes": "twinrotor.studies.compare",
    "tune_gains": "twinrotor.engines.tune",
    "RIGS": "twinrotor.rig",
    "read_logs": "twinrotor.ident.logs",
    "Log": "twinrotor.ident.logs",
    "identify": "twinrotor.ident.estimate",
    "excite": "twinrotor.ident.excite",
    "replay": "twinrotor.ident.replay",
    "TwinrotorInputError": "twinrotor.errors",
}

__all__ = ["__version__", *_API]


def __getattr__(name):
    try:
        module = _API[name]
    except KeyError:
        raise AttributeError(f"module 'twinrotor' has no attribute {name!r}") from None
    import importlib

    mod = importlib.import_module(module)
    if module != "twinrotor.params" and name in ("SCHEMES", "DISTURBANCES", "METRICS", "register",
                                                  "load_plugin", "load_scheme"):
        importlib.import_module("twinrotor.params")  # the built-in components, registered
    value = getattr(mod, name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(__all__)
