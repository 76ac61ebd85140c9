"""Plain text for the command line and the figures' titles: tables whose columns are as wide as
their widest cell, whatever the length of a name (a user's parameter, metric or scheme), and a
run described in words.

::

    print(text_table([("J_p", "0.0384"), ("deadzone_pitch", "0.3")], header=("name", "value")))
    run_words("pid-afc", config)   # 'pid-afc, no disturbance, step reference'
"""

from __future__ import annotations

__all__ = ["text_table", "run_words"]


def text_table(rows, header=None, align=None, indent: str = "", gap: int = 2) -> str:
    """The rows as aligned text, one line per row (no trailing spaces).

    Parameters
    ----------
    rows : sequence of sequence
        The cells, row by row; each is written with ``str`` (format numbers before).
    header : sequence of str, optional
        The column heads, a first line.
    align : str, optional
        One character per column, ``"<"`` (left) or ``">"`` (right); default: the first column
        left, the others right (names, then numbers).
    indent : str, default ""
        Put before every line.
    gap : int, default 2
        Spaces between columns.

    Returns
    -------
    str
        The lines joined by newlines.

    Examples
    --------
    >>> from twinrotor.text import text_table
    >>> print(text_table([("a", "1.5"), ("long_name", "10")], header=("name", "value")))
    name       value
    a            1.5
    long_name     10
    """
    table = [[str(c) for c in r] for r in ([header] if header else []) + [list(r) for r in rows]]
    if not table:
        return ""
    n = max(len(r) for r in table)
    table = [r + [""] * (n - len(r)) for r in table]
    align = align or "<" + ">" * (n - 1)
    if len(align) != n or set(align) - {"<", ">"}:
        raise ValueError(f"align {align!r}: one of '<' or '>' per column ({n})")
    widths = [max(len(r[i]) for r in table) for i in range(n)]
    sep = " " * gap
    return "\n".join(
        (indent + sep.join(c.ljust(w) if a == "<" else c.rjust(w)
                           for c, w, a in zip(r, widths, align))).rstrip()
        for r in table)


def run_words(controller, config) -> str:
    """One run in words: the scheme, the disturbance and the reference of ``config``.

    Parameters
    ----------
    controller : str
        The scheme's name, as registered (written as it is).
    config : Config
        The run's configuration (``disturbance.kind``, ``ref.kind_pitch``, ``ref.kind_yaw``).

    Returns
    -------
    str
        E.g. ``"pid-afc, no disturbance, step reference"`` or ``"pid, sine disturbance, square
        reference (pitch), step reference (yaw)"``.

    Examples
    --------
    >>> import twinrotor as tr
    >>> from twinrotor.text import run_words
    >>> run_words("pid-afc", tr.Config())
    'pid-afc, no disturbance, step reference'
    >>> run_words("pid", tr.Config().with_overrides({"disturbance.kind": "sine",
    ...                                              "ref.kind_pitch": "square"}))
    'pid, sine disturbance, square reference (pitch), step reference (yaw)'
    """
    kind = config.value("disturbance.kind")
    dist = "no disturbance" if kind == "none" else f"{kind} disturbance"
    kp, ky = config.value("ref.kind_pitch"), config.value("ref.kind_yaw")
    ref = f"{kp} reference" if kp == ky else f"{kp} reference (pitch), {ky} reference (yaw)"
    return f"{controller}, {dist}, {ref}"
