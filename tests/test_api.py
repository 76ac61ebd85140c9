"""One shape for the public API (``import twinrotor as tr``): the controller first, then the
configuration, then the options by keyword; every function shown by its own name in ``help()``;
``Config`` and its groups complete in IPython (``__dir__``); the result's ``.time``."""

import inspect
import math
import pydoc

import pytest

import twinrotor as tr

#: The names a controller argument has (one scheme, or the schemes compared).
CONTROLLER = ("controller", "controllers")
CONFIG = ("config",)
#: The names of the data a function works on, which come before its controller (a log).
DATA = ("log", "logs")


def _functions():
    for name in tr.__all__:
        obj = getattr(tr, name)
        if inspect.isfunction(obj):
            yield name, obj


def test_every_public_function_shows_its_own_name_in_help():
    """``help(tr.X)`` names ``X``: pydoc's text of each function of ``tr.__all__`` starts its
    signature line with the public name (not an alias's ``Y = X(...)`` nor another name)."""
    wrong = []
    for name, obj in _functions():
        text = pydoc.plain(pydoc.render_doc(obj, renderer=pydoc.plaintext))
        sig = next(line for line in text.splitlines() if "(" in line)
        if obj.__name__ != name or not sig.startswith(f"{name}("):
            wrong.append((name, obj.__name__, sig))
    assert not wrong, wrong


def test_controller_first_then_config_then_options_by_keyword():
    """Each function of ``tr.__all__`` that takes a controller or a configuration takes the
    controller first, the configuration next (or first, without a controller) and every other
    argument by keyword only -- after the data it works on, where it has some (a log:
    ``tr.replay(log, controller, config, ...)``); a function with neither takes no argument
    named like them."""
    wrong = []
    for name, obj in _functions():
        params = list(inspect.signature(obj).parameters.values())
        if params and params[0].name in DATA:  # the data the function works on come first
            params = params[1:]
        names = [p.name for p in params]
        takes = [n for n in names if n in CONTROLLER + CONFIG]
        if not takes:
            continue
        lead = [n for n in names if n in CONTROLLER][:1] + [n for n in names if n in CONFIG][:1]
        if names[:len(lead)] != lead:
            wrong.append((name, "order", names))
            continue
        rest = params[len(lead):]
        positional = [p.name for p in rest if p.kind in (p.POSITIONAL_ONLY,
                                                         p.POSITIONAL_OR_KEYWORD)]
        if positional:
            wrong.append((name, "options not keyword-only", positional))
    assert not wrong, wrong
    # the rule covers what the API runs (an independent list of the functions that run a loop)
    covered = {n for n, o in _functions() if {"controller", "controllers", "config"}
               & set(inspect.signature(o).parameters)}
    assert {"simulate", "margins_report", "export_controller", "tune_gains", "compare_schemes",
            "feasibility_map", "param_table"} <= covered


def test_classes_taking_a_controller_take_it_first():
    """A class of ``tr.__all__`` built from a controller (``ClosedLoop``, ``SimulationResult``)
    takes it first and its configuration, if any, next."""
    for name in tr.__all__:
        obj = getattr(tr, name)
        if not inspect.isclass(obj) or issubclass(obj, BaseException):
            continue
        names = list(inspect.signature(obj).parameters)
        if names and names[0] in ("controller", "scheme"):
            assert "config" not in names or names[1] == "config", (name, names)
        else:
            assert not {"controller", "scheme"} & set(names), (name, names)


def test_config_and_its_groups_list_their_names():
    """``dir(Config())`` holds every parameter group beside the methods, and ``dir(cfg.pid)``
    exactly the names of the pid group's keys, as the declared parameter table lists them."""
    cfg = tr.Config()
    keys = [row[0] for row in tr.param_table()]  # (key, default, unit, description)
    groups = {k.partition(".")[0] for k in keys} - {"plant", "perturb"}
    listed = dir(cfg)
    assert groups <= set(listed), groups - set(listed)
    assert {"value", "with_overrides", "as_dict", "rig", "paper"} <= set(listed)
    assert sorted(dir(cfg.pid)) == sorted(k.partition(".")[2] for k in keys
                                          if k.startswith("pid."))
    assert all(getattr(cfg.pid, n) == cfg.value(f"pid.{n}") for n in dir(cfg.pid))


def test_config_used_as_a_dict_says_how_to_read_it():
    """``cfg.get(key)`` (a dict's habit) is an AttributeError that names ``value`` and
    ``with_overrides``, not "no parameter group 'get'"."""
    cfg = tr.Config()
    with pytest.raises(AttributeError, match=r"not a dict.*config\.value\(key\).*with_overrides"):
        cfg.get("pid.kp_pitch")
    with pytest.raises(AttributeError, match="groups: .*pid"):
        cfg.nonsense
    assert cfg["pid.kp_pitch"] == cfg.value("pid.kp_pitch") == cfg.pid.kp_pitch


def test_config_of_none_a_mapping_or_a_config():
    """``Config.of``: None is the defaults, a mapping the defaults overridden (as
    ``with_overrides`` makes them), a Config itself; anything else is refused naming the type."""
    assert tr.Config.of(None) == tr.Config()
    assert tr.Config.of({"sim.dt": 2e-3}) == tr.Config().with_overrides({"sim.dt": 2e-3})
    cfg = tr.Config.rig("quanser")
    assert tr.Config.of(cfg) is cfg
    with pytest.raises(tr.TwinrotorInputError, match="got list"):
        tr.Config.of(["sim.dt=0.002"])


def test_result_time_is_python_controls_name_for_t():
    """``result.time`` is ``result.t``, and the ``control.TimeResponseData`` of the result has
    the same time vector (python-control as the reference of the name)."""
    r = tr.simulate("pid", {"sim.duration": 0.5}, check=False)
    assert r.time is r.t and len(r.time) == 500
    assert (r.to_response().time == r.time).all()


def test_margins_report_takes_radians_and_degrees_with_deg():
    """``margins_report(theta0=)`` is in rad; ``deg=True`` reads it in degrees: 12 deg and
    radians(12) give the same operating point and margins to 1e-12."""
    a, _ = tr.margins_report("pid", theta0=math.radians(12.0), quick=True)
    b, _ = tr.margins_report("pid", theta0=12.0, deg=True, quick=True)
    assert a["run"]["theta0_deg"] == pytest.approx(12.0, abs=1e-12)
    assert b["run"]["theta0_deg"] == pytest.approx(12.0, abs=1e-12)
    for ax in ("pitch", "yaw"):
        assert b[ax]["phase_margin_deg"] == pytest.approx(a[ax]["phase_margin_deg"], abs=1e-9)


def test_examples_of_the_text_helpers_and_config_of_run():
    """The doctests of :mod:`twinrotor.text` and of ``Config.of`` print what they show."""
    import doctest

    import twinrotor.text

    assert doctest.testmod(twinrotor.text).failed == 0
    finder, runner = doctest.DocTestFinder(recurse=False), doctest.DocTestRunner()
    for test in finder.find(tr.Config.of, "Config.of", globs={}):
        runner.run(test)
    assert runner.summarize(verbose=False).failed == 0
