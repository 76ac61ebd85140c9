"""The ``twinrotor ...`` commands a Markdown page shows, and their check against the parser:
shared by the README's test and the docs' (tests/test_readme.py, tests/test_docs_code.py).

A command is a line of a fenced shell block that starts with ``twinrotor`` (continued lines
joined, the comment dropped) or an inline code span that starts with ``twinrotor ``. Its check:
the command exists in :func:`twinrotor.cli.parser`, and every option it names (``--x``, also
inside ``[--x]`` or ``--x=V`` placeholders) is an option of that command or of ``twinrotor``.
"""

import argparse
import re

__all__ = ["fenced_blocks", "commands", "problems"]

_FENCE = re.compile(r"^(?P<indent> *)(?P<fence>```+|~~~+)(?P<info>[^\n]*)$")


def fenced_blocks(text):
    """``(info, body, line)`` of each fenced block of ``text`` (info: the text after the fence,
    e.g. ``sh`` or ``{code-block} python``; line: 1-based, of the opening fence)."""
    lines = text.splitlines()
    out, i = [], 0
    while i < len(lines):
        m = _FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        fence, info = m.group("fence"), m.group("info").strip()
        j = i + 1
        while j < len(lines) and lines[j].strip() != fence:
            j += 1
        out.append((info, "\n".join(lines[i + 1:j]), i + 1))
        i = j + 1
    return out


def shell_lines(body):
    """The logical lines of a shell block: continuations (a trailing backslash) joined."""
    out, cur = [], ""
    for line in body.splitlines():
        if line.rstrip().endswith("\\"):
            cur += line.rstrip()[:-1] + " "
            continue
        out.append((cur + line).strip())
        cur = ""
    if cur:
        out.append(cur.strip())
    return [line for line in out if line and not line.startswith("#")]


def _strip_comment(line):
    return re.sub(r"\s+#.*$", "", line)


def commands(text):
    """Every ``twinrotor`` command of ``text``: ``(command text, where)``."""
    out = []
    for info, body, line in fenced_blocks(text):
        if info.split()[:1] in (["sh"], ["bash"], ["console"]):
            for cmd in shell_lines(body):
                cmd = _strip_comment(cmd)
                if cmd.startswith("twinrotor"):
                    out.append((cmd, f"block at line {line}"))
    prose = re.sub(r"^(```|~~~).*?^\1", "", text, flags=re.S | re.M)
    for m in re.finditer(r"`(twinrotor [^`]+)`", prose):
        out.append((m.group(1).replace("\\|", "|"), "inline"))
    return out


def _subparsers(parser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action.choices
    return {}


def problems(parser, found):
    """The commands of ``found`` (:func:`commands`) that the parser does not know, each with
    what is wrong; empty when every command and option exists."""
    subs = _subparsers(parser)
    top = {o for a in parser._actions for o in a.option_strings}
    bad = []
    for cmd, where in found:
        words = cmd.split()
        rest = [w for w in words[1:]]
        name = next((w for w in rest if not w.startswith("-")), None)
        if name is None:
            if not all(w.strip("[]") in top for w in rest):
                bad.append((cmd, where, "no such option of twinrotor"))
            continue
        if name not in subs:
            bad.append((cmd, where, f"no command {name!r}"))
            continue
        known = {o for a in subs[name]._actions for o in a.option_strings} | top
        for w in rest:
            for opt in re.findall(r"(?<![\w-])(--[a-zA-Z][\w-]*)", w.split("=")[0]):
                if opt not in known:
                    bad.append((cmd, where, f"{name} has no option {opt}"))
    return bad
