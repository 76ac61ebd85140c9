"""python-control, imported where it is first used: ``from twinrotor.analysis.lazy import ct``
gives a handle whose attributes are python-control's (``ct.ss``, ``ct.StateSpace``, ...), so that
importing the analysis, which a run's stability check does, costs no import of python-control
and SciPy's signal processing (about a second) until a loop model is built."""

from __future__ import annotations

import importlib

__all__ = ["ct"]


class _Module:
    """A module imported on its first attribute lookup."""

    def __init__(self, name: str):
        self._name = name

    def __getattr__(self, attr):
        return getattr(importlib.import_module(self._name), attr)

    def __repr__(self):
        return f"<{self._name}, imported when first used>"


#: python-control.
ct = _Module("control")
