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

__all__ = ["load_scheme", "resolve_scheme", "is_scheme_file", "step_voltages", "user_code_error",
           "IF_ELSE_HINT"]

#: What a step that branches on a symbolic value, or returns something else than numbers, is told.
IF_ELSE_HINT = ("the step is traced once with CasADi symbols, not run per sample: write a choice "
                "between values as ca.if_else(cond, a, b) (ca.fmin, ca.fmax, ca.logic_and, "
                "ca.logic_or), not with if/and/or/min/max")


def is_scheme_file(value) -> bool:
    """Whether a ``--controller`` value names a Python file rather than a registered scheme."""
    return isinstance(value, (str, Path)) and str(value).endswith(".py")


def load_scheme(path):
    """Load the scheme a user's Python file defines as ``SCHEME`` and register it.

    Parameters
    ----------
    path : str or path
        A Python file (``.py``) defining ``SCHEME``, an instance of a :class:`twinrotor.Scheme`
        subclass with a unique ``name``.

    Returns
    -------
    Scheme
        The registered scheme (``tr.SCHEMES[scheme.name]``), accepted wherever a scheme's name is.

    Raises
    ------
    TwinrotorInputError
        No such file, a syntax error or exception in it, a missing or wrong ``SCHEME``, or a step
        that does not trace (one line naming the file, the line and the problem).

    Examples
    --------
    >>> import twinrotor as tr
    >>> scheme = tr.load_scheme("examples/custom_controller.py")
    >>> scheme.name
    'pd-ff-i'
    >>> tr.simulate(scheme, {"sim.duration": 2.0}).metrics["diverged"]
    False
    """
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
    if not isinstance(value, str):
        raise TwinrotorInputError(f"controller {_short(value)}: expected a scheme's name or a "
                                  f"Python file; valid names: {', '.join(SCHEMES.names())}")
    return SCHEMES[value]


def step_voltages(scheme, u):
    """The voltages ``u`` that ``scheme.step`` returned, as a CasADi SX (None stays None); a value
    that is not numbers or CasADi expressions (text, a dict, a list of those) is one
    :class:`TwinrotorInputError` naming the file and line of the step's ``return``."""
    import casadi as ca

    if u is None:
        return None
    bad = (TypeError, NotImplementedError, RuntimeError, ValueError)
    if not isinstance(u, (str, bytes, dict, set)):
        try:
            return ca.SX(u)
        except bad:
            try:
                if isinstance(u, (list, tuple)):
                    return ca.SX(ca.vertcat(*u))
            except bad:
                pass
    raise TwinrotorInputError(
        f"{_where(scheme, 'step')}: step of scheme {scheme.name!r} returned {_short(u)} "
        f"({type(u).__name__}): it must return the 2 voltages [u_theta, u_psi] as numbers or "
        f"CasADi expressions, e.g. ca.vertcat(u_theta, u_psi); {IF_ELSE_HINT}")


def user_code_error(scheme, what, exc):
    """The :class:`TwinrotorInputError` for an exception ``exc`` raised by a scheme's ``what``
    (``"step"``, ``"init"``) in a user's file: the file and line of the user's frame, and for a
    branch on a symbolic value (``if ctx.e[0] > 0``) the advice to use ``ca.if_else``."""
    import traceback

    src = getattr(scheme, "source", None)
    tb = [f for f in traceback.extract_tb(exc.__traceback__) if f.filename == src]
    where = f"{src}, line {tb[-1].lineno}" if tb else _where(scheme, what)
    if "truth value" in str(exc) and ("SX" in str(exc) or "MX" in str(exc) or "symbolic" in str(exc)):
        return TwinrotorInputError(f"{where}: {what} of scheme {scheme.name!r} branches on a "
                                   f"symbolic value; {IF_ELSE_HINT}")
    if isinstance(exc, SystemExit):
        return TwinrotorInputError(f"{where}: {what} of scheme {scheme.name!r} exits "
                                   f"(SystemExit {exc.code!r}); it returns the voltages")
    return TwinrotorInputError(f"{where}: {what} of scheme {scheme.name!r} failed: "
                               f"{type(exc).__name__}: {exc}")


def _where(scheme, method):
    """``"file, line N"`` of the last ``return`` in ``scheme.<method>`` (or its ``def``)."""
    import inspect

    fn = getattr(type(scheme), method, None)
    try:
        lines, start = inspect.getsourcelines(fn)
        path = inspect.getsourcefile(fn)
    except (OSError, TypeError):
        return getattr(scheme, "source", None) or f"scheme {scheme.name!r}"
    returns = [start + i for i, line in enumerate(lines) if line.strip().startswith("return")]
    return f"{path}, line {returns[-1] if returns else start}"


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
