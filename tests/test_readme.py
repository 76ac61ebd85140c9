"""The README is a door: at most 250 lines, both commands in it, every ``twinrotor ...`` command
it shows known to the parser (the command and each of its options); the files beside it
(CHANGELOG.md, CITATION.cff) agree with the package; the shell completion completes what the
parser accepts."""

import re
import shutil
import subprocess
from pathlib import Path

import pytest

import twinrotor as tr
from doc_commands import commands, fenced_blocks, problems
from twinrotor.cli import parser

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")

#: The README's length limit (lines).
MAX_LINES = 250


def test_readme_is_at_most_250_lines_and_has_both_commands():
    """At most :data:`MAX_LINES` lines; the quickstart's two commands each install and run: one
    ends in ``twinrotor reproduce``, the other in ``scripts/test`` and is, character for
    character, the command .ci/run runs."""
    assert len(README.splitlines()) <= MAX_LINES, len(README.splitlines())
    lines = [ln.strip() for info, body, _ in fenced_blocks(README) if info == "sh"
             for ln in body.splitlines()]
    venv = "python3 -m venv .venv && . .venv/bin/activate && pip install -q -e "
    assert venv + ". && twinrotor reproduce" in lines
    test = venv + "'.[test]' && scripts/test"
    assert test in lines
    ci = [ln.strip() for ln in (ROOT / ".ci" / "run").read_text().splitlines()
          if ln.strip() and not ln.startswith("#")]
    assert ci[-1] == test


def test_every_readme_command_exists_in_the_parser():
    """Every ``twinrotor ...`` command of the README's blocks and inline code names a command of
    ``twinrotor.cli.parser()`` and options that command has (a made-up option is caught)."""
    found = commands(README)
    assert len(found) >= 20
    assert problems(parser(), found) == []
    wrong = problems(parser(), [("twinrotor simulate --no-such-flag", "x"),
                                ("twinrotor frobnicate", "y")])
    assert [w[2] for w in wrong] == ["simulate has no option --no-such-flag",
                                     "no command 'frobnicate'"]


def test_readme_links_reach_files_of_the_repository():
    """Every relative link of the README points at a file or directory that exists (anchors
    after ``#`` dropped)."""
    missing = [link for link in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", README)
               if not link.startswith("http") and not (ROOT / link).exists()]
    assert not missing, missing


def test_changelog_has_every_release_of_the_history():
    """CHANGELOG.md has a section for every version pyproject.toml has had (from ``git log -p``),
    the current one first."""
    text = (ROOT / "CHANGELOG.md").read_text(encoding="utf-8")
    heads = re.findall(r"^## (\d+\.\d+\.\d+)", text, re.M)
    assert heads[0] == tr.__version__
    if shutil.which("git") and (ROOT / ".git").exists():
        log = subprocess.run(["git", "log", "-p", "--format=", "--", "pyproject.toml"], cwd=ROOT,
                             capture_output=True, text=True).stdout
        versions = set(re.findall(r'^\+version = "([^"]+)"', log, re.M))
        if versions:  # a shallow clone may hold none
            assert versions <= set(heads), versions - set(heads)


def test_citation_names_this_version_and_the_paper():
    """CITATION.cff: the package's version, and the paper it follows as the preferred
    citation (its title as the paper gives it)."""
    text = (ROOT / "CITATION.cff").read_text(encoding="utf-8")
    assert re.search(rf"^version: {re.escape(tr.__version__)}$", text, re.M)
    assert "preferred-citation:" in text and "Intelligent Active Force Control" in text
    assert "cff-version: 1.2.0" in text


@pytest.mark.skipif(not shutil.which("bash"), reason="completion is tested in bash")
@pytest.mark.parametrize("words, expect", [
    (["sim"], {"simulate"}),
    (["simulate", "--con"], {"--controller", "--config"}),
    (["simulate", "--rig", ""], {"quanser"}),
    (["completion", "--"], {"--help"}),
])
def test_bash_completion_completes_what_the_parser_accepts(tmp_path, words, expect):
    """``twinrotor completion bash`` sourced in bash completes a command's name, its options
    and an option's choices: the words the parser's own lists hold for that prefix."""
    from twinrotor.cli import main

    script = tmp_path / "c.sh"
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["completion", "bash"]) == 0
    script.write_text(buf.getvalue())
    words_q = " ".join(f"'{w}'" for w in ["twinrotor", *words])
    out = subprocess.run(["bash", "-c", f"source {script}; COMP_WORDS=({words_q}); "
                          f"COMP_CWORD={len(words)}; _twinrotor; printf '%s\\n' \"${{COMPREPLY[@]}}\""],
                         capture_output=True, text=True, check=True).stdout.split()
    assert set(out) == expect
    p = parser()
    subs = next(a for a in p._actions if hasattr(a, "choices") and isinstance(a.choices, dict))
    if words == ["sim"]:
        assert set(out) == {n for n in subs.choices if n.startswith("sim")}
