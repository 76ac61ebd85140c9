"""Every code block of the docs runs: each page's blocks, in order, in one fresh directory
(with the repository's ``examples/`` and ``scripts/`` linked into it), as a reader would run them.

- ``sh``: each command ``twinrotor ...`` runs in-process through :func:`twinrotor.cli.main` and
  must exit 0, ``make -C DIR`` builds what a command wrote; an install line must be the steps
  .ci/run takes (CI runs them).
- ``python``: executed, the page's blocks sharing one namespace.
- ``{code-block} LANG`` with ``:caption: FILE``: the file, written into the directory for the
  commands after it (and executed if it is Python and not a plug-in).
- ``toml``: parsed (and loaded as a sweep where it declares ``[axes]``); ``c``: every line
  of the declarations is in the header ``export-controller`` writes.
- ``text``: output shown, not run. Any other language fails, so nothing is shown that is not run.

Every ``twinrotor ...`` command written inline in the docs is checked against the parser as the
README's are (tests/test_readme.py).
"""

import contextlib
import io
import os
import re
import shlex
from pathlib import Path

import pytest

from doc_commands import commands, fenced_blocks, problems, shell_lines

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
PAGES = sorted(p for p in DOCS.rglob("*.md") if "_build" not in p.parts
               and "reports" not in p.relative_to(DOCS).parts)
RUN = ("sh", "python", "toml", "c", "text")


def _blocks(page):
    """``(language, body, caption, line)`` of the page's code blocks (directives other than
    ``code-block`` skipped: toctree, eval-rst, glossary, include, literalinclude)."""
    out = []
    for info, body, line in fenced_blocks(page.read_text(encoding="utf-8")):
        caption = None
        if info.startswith("{code-block}"):
            lang = info.split()[1]
            opts = re.findall(r"^:(\w+):\s*(.*)$", body, re.M)
            caption = dict(opts).get("caption")
            body = "\n".join(ln for ln in body.splitlines() if not re.match(r"^:\w+:", ln))
        elif info.startswith("{"):
            continue
        else:
            lang = info.split()[0] if info else ""
        out.append((lang, body.strip("\n"), caption, line))
    return out


RUNNABLE = [p for p in PAGES if _blocks(p)]


def test_the_pages_show_only_blocks_that_run():
    """Every block has a language this test runs, and the tutorials and the index have some."""
    bad = [(p.name, line, lang) for p in PAGES for lang, _, _, line in _blocks(p)
           if lang not in RUN]
    assert not bad, bad
    names = {p.relative_to(DOCS).as_posix() for p in RUNNABLE}
    assert {"index.md", "tutorials/rig-owner.md", "tutorials/researcher.md",
            "tutorials/own-controller.md"} <= names


def test_inline_commands_of_the_docs_exist_in_the_parser():
    """Every ``twinrotor ...`` command of the docs (blocks and inline code) names a command and
    options the parser has."""
    from twinrotor.cli import parser

    found = [(cmd, f"{p.relative_to(DOCS)} {where}") for p in PAGES
             for cmd, where in commands(p.read_text(encoding="utf-8"))]
    assert len(found) > 50
    assert problems(parser(), found) == []


@pytest.mark.parametrize("page", RUNNABLE, ids=lambda p: p.relative_to(DOCS).as_posix())
def test_page_code_runs(page, tmp_path, monkeypatch):
    """The page's blocks run in order in a fresh directory and do what they say (exit 0, no
    exception)."""
    for d in ("examples", "scripts"):  # linked: a user file is the same file on every page
        (tmp_path / d).symlink_to(ROOT / d, target_is_directory=True)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    namespace = {"__name__": "__docs__"}
    import twinrotor.closed_loop  # noqa: F401 - the built-in components registered before the snapshot
    from twinrotor.components import (DISTURBANCES, METRICS, REFERENCES, SCHEMES, register,
                                      unregister)

    regs = (SCHEMES, DISTURBANCES, METRICS, REFERENCES)
    before = [{n: r[n] for n in r.names()} for r in regs]
    try:
        _run_page(page, tmp_path, namespace)
    finally:  # the page's plug-ins leave the registries as they were (the next test's own names)
        for r, b in zip(regs, before):
            for n in r.names():
                if b.get(n) is not r[n]:
                    unregister(r[n])
                    if n in b:
                        register(b[n], replace=True)


def _run_page(page, tmp_path, namespace):
    """Each block of ``page`` in order (the test's docstring)."""
    for lang, body, caption, line in _blocks(page):
        where = f"{page.relative_to(DOCS)}:{line}"
        if caption:
            path = tmp_path / caption
            assert not (ROOT / caption).exists() or (ROOT / caption).read_text() == body + "\n", \
                f"{where}: the block differs from the repository's {caption}"
            path.write_text(body + "\n")
            continue
        if lang == "sh":
            for cmd in shell_lines(body):
                _run_shell(cmd, where)
        elif lang == "python":
            exec(compile(body, where, "exec"), namespace)  # noqa: S102 - the page's own code
        elif lang == "toml":
            _check_toml(body, tmp_path, where)
        elif lang == "c":
            _check_c(body, tmp_path, where)


def _run_shell(cmd, where):
    from twinrotor.cli import main

    line = re.sub(r"\s+#.*$", "", cmd).strip()
    if "pip install" in line or line.startswith("python3 -m venv"):
        _check_install(line, where)
        return
    argv = shlex.split(line)
    if argv[:2] == ["make", "-C"]:  # a Makefile the page's command wrote
        import subprocess

        subprocess.run(argv, check=True, capture_output=True)
        return
    assert argv[0] == "twinrotor", f"{where}: a docs block runs twinrotor commands only: {line!r}"
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv[1:])
    assert rc == 0, f"{where}: {line!r} exited {rc}\n{err.getvalue()[-2000:]}"


def _check_install(line, where):
    """An install line: each part is a step .ci/run takes (the extra aside), or the install of
    an extra pyproject.toml declares."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]

    def norm(part):
        return re.sub(r"'?\.\[\w+\]'?", ".", part.replace(" -q", "")).strip()

    ci = {norm(p) for p in (ROOT / ".ci" / "run").read_text().splitlines()[-1].split("&&")}
    for part in line.split("&&"):
        m = re.fullmatch(r"pip install '?twinrotor\[(\w+)\]'?", part.strip())
        assert (m and m.group(1) in extras) or norm(part) in ci, \
            f"{where}: {part.strip()!r} is not a step of .ci/run"


def _check_toml(body, tmp_path, where):
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    data = tomllib.loads(body)
    if "axes" in data:
        import twinrotor as tr

        path = tmp_path / "block.toml"
        path.write_text(body)
        sweep = tr.load_sweep_toml(path)
        assert sweep.n_scenarios > 0, where


def _check_c(body, tmp_path, where):
    import twinrotor as tr

    out = tmp_path / "c-block"
    if not out.exists():
        tr.export_controller("pid", out=out)
    header = " ".join((out / "twinrotor_ctrl.h").read_text().split())
    for decl in re.split(r";\s*", " ".join(body.split())):
        if decl:
            assert decl in header, f"{where}: {decl!r} is not in the exported header"

