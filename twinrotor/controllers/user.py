"""Schemes written by users in their own Python files.

A file defines ``SCHEME``, an instance of a subclass of :class:`twinrotor.Scheme`
(:mod:`twinrotor.controllers.base`); ``twinrotor ... --controller path/to/file.py`` and
:func:`load_scheme` load it, register it under its name and return it. See
``examples/custom_controller.py`` and the README section "Your own controller".
"""

from __future__ import annotations

from pathlib import Path

from twinrotor.components import SCHEMES, load_plugin
from twinrotor.errors import TwinrotorInputError

__all__ = ["load_scheme", "resolve_scheme", "is_scheme_file"]


def is_scheme_file(value) -> bool:
    """Whether a ``--controller`` value names a Python file rather than a registered scheme."""
    return isinstance(value, (str, Path)) and str(value).endswith(".py")


def load_scheme(path):
    """The scheme defined as ``SCHEME`` in the Python file ``path``, registered."""
    ns = load_plugin(path)
    scheme = ns.get("SCHEME")
    if scheme is None:
        raise TwinrotorInputError(f"{path}: defines no SCHEME (the scheme to run)")
    return scheme


def resolve_scheme(value):
    """A scheme from a registered name, a Python file, or a scheme instance."""
    if getattr(value, "kind", None) == "scheme":
        return value
    if is_scheme_file(value):
        return load_scheme(value)
    return SCHEMES[value]
