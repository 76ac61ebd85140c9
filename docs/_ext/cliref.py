"""The ``twinrotor-cli`` directive: the command reference, generated from the argparse parser.

``.. twinrotor-cli::`` walks :func:`twinrotor.cli.parser` and emits one section per subcommand
with its usage line, description and a table of its options, so the page cannot drift from the
parser the command runs.
"""

import argparse

from docutils import nodes
from docutils.statemachine import StringList
from sphinx.util.docutils import SphinxDirective

__all__ = ["cli_rst", "setup"]


def cli_rst(parser: argparse.ArgumentParser) -> list[str]:
    """The reStructuredText lines of ``parser``'s reference, one section per subcommand."""
    lines = [*_block(parser.format_usage().strip()), _escape(parser.description or ""), ""]
    lines += _options(parser)
    for name, sub, help_text in _subcommands(parser):
        title = f"twinrotor {name}"
        lines += [f".. _cli-{name}:", "", title, "-" * len(title), "", _escape(help_text), ""]
        if sub.description and sub.description != help_text:
            lines += [_escape(sub.description), ""]
        lines += _block(sub.format_usage().strip().replace("usage: ", "", 1))
        lines += _options(sub)
    return lines


def _subcommands(parser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help for a in action._choices_actions}
            for name, sub in action.choices.items():
                yield name, sub, helps.get(name) or ""


def _options(parser):
    rows = []
    for action in parser._actions:
        if isinstance(action, (argparse._HelpAction, argparse._SubParsersAction)):
            continue
        if action.help == argparse.SUPPRESS:
            continue
        if action.option_strings:
            metavar = _metavar(action)
            names = ", ".join(f"{o} {metavar}".strip() for o in action.option_strings)
        else:
            names = _metavar(action) or action.dest
        text = action.help or ""
        if "%(" in text:
            text = text % {**vars(action), "prog": parser.prog}
        if action.default not in (None, False, [], (), argparse.SUPPRESS) \
                and action.option_strings and "default" not in text \
                and not isinstance(action, argparse._VersionAction):
            text += f" (default: {action.default})"
        rows.append((names, text))
    if not rows:
        return []
    out = [".. list-table::", "   :widths: 30 70", ""]
    for names, text in rows:
        out += [f"   * - ``{names}``", f"     - {_escape(text) or '-'}"]
    return out + [""]


def _metavar(action):
    if action.nargs == 0:
        return ""
    if action.metavar is not None:
        m = action.metavar if isinstance(action.metavar, str) else " ".join(action.metavar)
    elif action.choices is not None:
        m = "{" + ",".join(map(str, action.choices)) + "}"
    else:
        m = action.dest.upper()
    return f"{m} ..." if action.nargs in ("+", "*") else m


def _block(text):
    return ["::", "", *("    " + line for line in text.splitlines()), ""]


def _escape(text):
    text = " ".join(str(text).split())
    for ch in ("\\", "*", "`", "|", "_"):
        text = text.replace(ch, "\\" + ch)
    return text


class CliDirective(SphinxDirective):
    """``.. twinrotor-cli::``: the reference of every subcommand of ``twinrotor``."""

    has_content = False

    def run(self):
        from twinrotor.cli import parser

        node = nodes.section()
        node.document = self.state.document
        self.state.nested_parse(StringList(cli_rst(parser()), "<twinrotor-cli>"),
                                self.content_offset, node, match_titles=True)
        return node.children


def setup(app):
    """Register the directive."""
    app.add_directive("twinrotor-cli", CliDirective)
    return {"version": "1", "parallel_read_safe": True}
