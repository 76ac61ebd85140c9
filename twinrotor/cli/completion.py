"""The ``twinrotor completion`` command: a shell completion script for bash or zsh, generated
from the parser itself (the commands, each command's options and the choices of those that have
them), so that it cannot drift from what ``twinrotor`` accepts.

    eval "$(twinrotor completion bash)"      # in ~/.bashrc
    eval "$(twinrotor completion zsh)"       # in ~/.zshrc (through zsh's bashcompinit)
"""

from __future__ import annotations

import argparse
import shlex

from twinrotor.cli.common import choice

__all__ = ["add_parser", "run", "completion_script", "SHELLS"]

#: The shells a script is written for.
SHELLS = ("bash", "zsh")


def add_parser(sub):
    """Add the ``completion`` command to the subparsers ``sub``."""
    p = sub.add_parser("completion", help="print a shell completion script (bash or zsh)",
                       description="Print a completion script for the shell: the commands, each "
                                   "command's options and their choices, from this parser. "
                                   'Load it with eval "$(twinrotor completion bash)" in '
                                   "~/.bashrc, or zsh in ~/.zshrc.")
    p.add_argument("shell", type=choice(SHELLS, "shell"), metavar="{bash,zsh}",
                   help="the shell to complete in")
    p.set_defaults(func=run)


def run(args) -> int:
    """``twinrotor completion``: print the completion script; returns the exit status."""
    from twinrotor.cli import parser

    print(completion_script(parser(), args.shell), end="")
    return 0


def completion_script(parser: argparse.ArgumentParser, shell: str = "bash") -> str:
    """The completion script of ``parser`` for ``shell`` (:data:`SHELLS`).

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The ``twinrotor`` parser (:func:`twinrotor.cli.parser`).
    shell : {"bash", "zsh"}
        zsh's script loads bash's through ``bashcompinit``.

    Returns
    -------
    str
        The script: a function ``_twinrotor`` and its ``complete`` line.
    """
    subs = _subcommands(parser)
    top = " ".join(_options(parser) + list(subs))
    cases = []
    for name, sub in subs.items():
        cases.append(f"        {shlex.quote(name)}) opts={shlex.quote(' '.join(_options(sub)))} ;;")
    choices = []
    for name, sub in subs.items():
        for action in sub._actions:
            if action.option_strings and action.choices:
                for o in action.option_strings:
                    words = " ".join(str(c) for c in action.choices)
                    choices.append(f"        {shlex.quote(name + ' ' + o)}) "
                                   f"COMPREPLY=($(compgen -W {shlex.quote(words)} -- \"$cur\")); "
                                   "return ;;")
    script = f"""# twinrotor completion for {shell}: eval "$(twinrotor completion {shell})"
_twinrotor() {{
    local cur prev cmd opts i
    cur="${{COMP_WORDS[COMP_CWORD]}}"
    prev="${{COMP_WORDS[COMP_CWORD-1]}}"
    cmd=""
    for ((i = 1; i < COMP_CWORD; i++)); do
        case "${{COMP_WORDS[i]}}" in
            -*) ;;
            *) cmd="${{COMP_WORDS[i]}}"; break ;;
        esac
    done
    if [ -z "$cmd" ]; then
        COMPREPLY=($(compgen -W {shlex.quote(top)} -- "$cur"))
        return
    fi
    case "$cmd $prev" in
{chr(10).join(choices)}
    esac
    case "$cmd" in
{chr(10).join(cases)}
        *) opts="" ;;
    esac
    if [[ "$cur" == -* ]]; then
        COMPREPLY=($(compgen -W "$opts" -- "$cur"))
    else
        COMPREPLY=($(compgen -f -- "$cur"))
    fi
}}
complete -o filenames -F _twinrotor twinrotor
"""
    if shell == "zsh":
        script = ("autoload -U +X compinit && compinit\n"
                  "autoload -U +X bashcompinit && bashcompinit\n" + script)
    return script


def _subcommands(parser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def _options(parser):
    return [o for a in parser._actions if a.help != argparse.SUPPRESS
            for o in a.option_strings]
