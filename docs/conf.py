"""Sphinx configuration of the twinrotor documentation (``sphinx-build -W -b html docs OUT``)."""

import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "_ext"))

import twinrotor  # noqa: E402

project = "twinrotor"
version = release = twinrotor.__version__
author = "the twinrotor authors"

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.mathjax",
    "numpydoc",
    "myst_parser",
    "cliref",
    "apiref",
    "benchref",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build", "_commands.md", "benchmarks/*.json"]
root_doc = "index"

autodoc_member_order = "bysource"
autodoc_typehints = "none"            # the numpydoc Parameters sections carry the types
autodoc_mock_imports = []
numpydoc_show_class_members = False   # members are listed by autodoc's :members:
numpydoc_class_members_toctree = False
numpydoc_validation_checks = set()    # tests/test_docstrings.py checks the sections

smartquotes = False                   # option names keep their two hyphens
myst_heading_anchors = 3
suppress_warnings = ["myst.header"]   # the reports start below a level-1 heading

html_theme = "furo"                   # a maintained theme: readable code blocks, a search, dark mode
html_title = f"twinrotor {release}"
html_static_path = []
pygments_style = "sphinx"
pygments_dark_style = "monokai"


def _escape_bars(app, what, name, obj, options, lines):
    """The docstrings write |x| for an absolute value, which reST reads as a substitution:
    escape each bar outside inline literals and tables."""
    import re

    for i, line in enumerate(lines):
        text = line.strip()
        if re.fullmatch(r"\+[-=+]+\+", text) or (text.startswith("|") and text.endswith("|")
                                                   and text.count("|") > 2):
            continue
        parts = re.split(r"(``.*?``)", line)
        lines[i] = "".join(p if p.startswith("``") else re.sub(r"(?<!\\)\|", r"\\|", p)
                           for p in parts)


def setup(app):
    app.connect("autodoc-process-docstring", _escape_bars, priority=400)
