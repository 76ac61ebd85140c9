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
