"""The documentation site builds with warnings as errors, and its pages hold what they promise.

``sphinx-build -W -b html docs OUT`` (the README's command) runs in a subprocess; the command
reference is then checked against the parser itself (every subcommand and every option string),
the API reference against ``twinrotor.__all__``.
"""

import argparse
import html
import re
import subprocess
import sys
from pathlib import Path

import pytest

import twinrotor as tr

ROOT = Path(__file__).resolve().parents[1]


def test_docs_site(tmp_path):
    """The site builds with ``-W`` (one build, one test: pytest-xdist would build it once per
    worker for tests that share a fixture), then each page is checked by the functions below."""
    site = _build(tmp_path)
    _index_links_every_page(site)
    _cli_page_documents_every_subcommand_and_option(site)
    _api_pages_document_the_public_names(site)
    _reports_are_included(site)
    _gallery_shows_every_shipped_figure(site)
    _glossary_defines_the_terms(site)
    _benchmarks_tables_come_from_the_records(site)


def _build(out):
    """The built site's directory (the build itself must pass with ``-W``)."""
    pytest.importorskip("sphinx")
    proc = subprocess.run([sys.executable, "-m", "sphinx", "-W", "-q", "-b", "html",
                           "-d", str(out / ".doctrees"), str(ROOT / "docs"), str(out / "html")],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "WARNING" not in proc.stderr and "ERROR" not in proc.stderr, proc.stderr
    return out / "html"


def _text(path):
    return html.unescape(re.sub(r"<[^>]+>", "", path.read_text(encoding="utf-8")))


def _subparsers(parser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action.choices
    raise AssertionError("the parser has no subcommands")


def _index_links_every_page(site):
    """The index exists, is built with the furo theme, and its tables of contents reach the
    tutorials, the gallery, the glossary, the contract, the references and the reports."""
    index = (site / "index.html").read_text(encoding="utf-8")
    assert "furo" in index
    for page in ("tutorials/rig-owner.html", "tutorials/identification.html",
                 "tutorials/researcher.html", "tutorials/own-controller.html", "gallery.html",
                 "glossary.html", "contract.html", "api/index.html", "cli.html", "python-api.html",
                 "benchmarks.html", "conventions.html", "reports.html", "changelog.html"):
        assert f'href="{page}' in index, page
        assert (site / page).is_file(), page


def _cli_page_documents_every_subcommand_and_option(site):
    """cli.html has a section per subcommand of twinrotor.cli.parser() and names each of its
    option strings (the parser is the reference: the page is generated from it)."""
    from twinrotor.cli import parser

    page = (site / "cli.html").read_text(encoding="utf-8")
    text = _text(site / "cli.html")
    subs = _subparsers(parser())
    assert len(subs) >= 14
    missing = []
    for name, sub in subs.items():
        if f'id="twinrotor-{name}"' not in page and f'id="cli-{name}"' not in page:
            missing.append(name)
        for action in sub._actions:
            if action.help == argparse.SUPPRESS or isinstance(action, argparse._HelpAction):
                continue  # --help is in every command's usage line, not in its table
            missing += [f"{name} {o}" for o in action.option_strings if o not in text]
    assert not missing, missing
    assert not re.search(r"\u2013[a-z]", text), "an option's -- became a dash in the help text"


def _api_pages_document_the_public_names(site):
    """Every function and class of twinrotor.__all__ has an entry (an anchor at its home
    module's path) in the API reference, and the table of public names lists each."""
    pages = "".join(p.read_text(encoding="utf-8") for p in (site / "api").glob("*.html"))
    top = _text(site / "api" / "top.html")
    missing = []
    for name in tr.__all__:
        obj = getattr(tr, name)
        if name != "__version__" and name not in top:
            missing.append(f"table: {name}")
        if callable(obj) and hasattr(obj, "__qualname__"):
            anchor = f'id="{obj.__module__}.{obj.__qualname__}"'
            if anchor not in pages:
                missing.append(anchor)
    assert not missing, missing


def _reports_are_included(site):
    """The reports page carries the paper's report (its first heading), with its figures
    copied into the site."""
    report = (ROOT / "reports" / "paper" / "report.md").read_text(encoding="utf-8")
    heading = next(ln for ln in report.splitlines() if ln.startswith("# "))[2:].strip()
    assert heading in _text(site / "reports" / "paper.html")
    figures = {p.name for p in (ROOT / "reports" / "paper" / "figures").glob("*.png")}
    linked = set(re.findall(r'src="\.\./_images/([^"]+\.png)"',
                            (site / "reports" / "paper.html").read_text(encoding="utf-8")))
    assert linked and linked <= figures | {p.name for p in (site / "_images").glob("*.png")}


def _gallery_shows_every_shipped_figure(site):
    """Every PNG committed under reports/ is an image of the gallery, with the command that
    writes its directory beside it."""
    page = (site / "gallery.html").read_text(encoding="utf-8")
    shown = len(re.findall(r"<img [^>]*src=\"_images/", page))
    shipped = sorted((ROOT / "reports").rglob("*.png"))
    assert shown == len(shipped) > 15, (shown, len(shipped))
    source = (ROOT / "docs" / "gallery.md").read_text(encoding="utf-8")
    for png in shipped:
        assert f"../{png.relative_to(ROOT).as_posix()}" in source, png
    text = _text(site / "gallery.html")
    for cmd in ("twinrotor reproduce", "twinrotor rig-study", "twinrotor compare --tune 150"):
        assert cmd in text


def _glossary_defines_the_terms(site):
    """The glossary defines the terms a newcomer meets first, each as a term of the page."""
    page = (site / "glossary.html").read_text(encoding="utf-8")
    for term in ("J_p, J_y", "effective inertia", "J_true", "IN/J", "afc.inertia_scale",
                 "the crude J_p", "not applicable", "tracking metrics"):
        assert re.search(r'<dt id="term-[^"]*">' + re.escape(html.escape(term, quote=False)),
                         page), term


def _benchmarks_tables_come_from_the_records(site):
    """The benchmarks page has one table per record of docs/benchmarks/, headed by its machine
    and date, holding each scheme's all-core figure as the record gives it."""
    import json

    text = _text(site / "benchmarks.html")
    records = sorted((ROOT / "docs" / "benchmarks").glob("*.json"))
    assert records
    for path in records:
        rec = json.loads(path.read_text())
        assert rec["machine"]["cpu"] in text and rec["date"] in text
        for r in rec["results"]:
            assert f"{r['steps_per_second']['c-all'] / 1e6:.4g} M" in text, r["controller"]
