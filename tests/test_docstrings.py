"""Every module says what it is for and every public name it exports is documented."""

import importlib
import inspect
import pkgutil

import twinrotor


def _modules():
    for info in pkgutil.walk_packages(twinrotor.__path__, "twinrotor."):
        if info.name.endswith("__main__"):
            continue
        yield importlib.import_module(info.name)


def test_public_names_have_docstrings():
    """Each module has a docstring; each function and class in its __all__ has one too."""
    missing = []
    for mod in _modules():
        if not (mod.__doc__ or "").strip():
            missing.append(mod.__name__)
        for name in getattr(mod, "__all__", ()):
            obj = getattr(mod, name)
            if (inspect.isfunction(obj) or inspect.isclass(obj)) and obj.__module__ == mod.__name__:
                if not (obj.__doc__ or "").strip():
                    missing.append(f"{mod.__name__}.{name}")
    assert not missing, missing


def test_all_lists_existing_names():
    """Every name listed in a module's __all__ exists."""
    for mod in _modules():
        for name in getattr(mod, "__all__", ()):
            assert hasattr(mod, name), f"{mod.__name__}.{name}"


# numpydoc's validation codes a name of ``import twinrotor as tr`` must pass: a docstring with a
# summary, every parameter documented and none unknown, a Returns section where the function
# returns something, and an Examples section.
_REQUIRED = {"GL08", "SS01", "PR01", "PR02", "RT01", "EX01"}


def _api_objects():
    """``(public name, import path)`` of each function and class of ``twinrotor.__all__``."""
    for name in twinrotor.__all__:
        obj = getattr(twinrotor, name)
        if inspect.isfunction(obj) or inspect.isclass(obj):
            yield name, f"{obj.__module__}.{obj.__qualname__}"


def _failures(path):
    from numpydoc.validate import validate

    return sorted((code, msg) for code, msg in validate(path)["errors"] if code in _REQUIRED)


def test_api_docstrings_are_full_numpydoc():
    """Every function and class of ``import twinrotor as tr`` has a full numpydoc docstring:
    numpydoc's own validator finds none of the required sections missing."""
    bad = {name: _failures(path) for name, path in _api_objects()}
    bad = {name: errs for name, errs in bad.items() if errs}
    assert not bad, "\n".join(f"tr.{n}: {e}" for n, e in bad.items())


def _pointer(controller, config=None):
    """Run the comparison (module docstring)."""


def _full(controller, config=None):
    """Run one thing.

    Parameters
    ----------
    controller : str
        The scheme.
    config : Config, optional
        The configuration.

    Returns
    -------
    float
        A number.

    Examples
    --------
    >>> _full("pid")
    """
    return 0.0


def test_docstring_check_rejects_a_pointer_docstring():
    """The check above is not vacuous: a docstring that points elsewhere fails it (its
    parameters undocumented, no Returns, no Examples), and a full one passes."""
    codes = {code for code, _ in _failures(f"{__name__}._pointer")}
    assert {"PR01", "EX01"} <= codes
    assert {code for code, _ in _failures(f"{__name__}._full")} == set()


def test_api_examples_run(monkeypatch, tmp_path):
    """The Examples of every docstring of the package, those the API reference shows, run and
    print what they show (doctest, ELLIPSIS; examples that need minutes or files of the user's
    are marked ``+SKIP``): the public API's classes and functions and every module's names."""
    import doctest
    from pathlib import Path

    monkeypatch.chdir(Path(__file__).resolve().parents[1])  # the examples name examples/...
    finder = doctest.DocTestFinder()
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    names = set()
    for mod in _modules():
        for test in finder.find(mod, mod.__name__, globs={}):
            if test.examples and test.name not in names:
                names.add(test.name)
                runner.run(test)
    result = runner.summarize(verbose=False)
    assert result.attempted > 60 and result.failed == 0, result
    # the public API's own examples are among them
    public = {f"{obj.__module__}.{obj.__qualname__}" for obj in
              (getattr(twinrotor, n) for n, _ in _api_objects())}
    assert {"twinrotor.engines.run.simulate", "twinrotor.params.Config"} <= public & names
