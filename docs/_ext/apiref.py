"""The ``twinrotor-api`` directive: a table of the names of ``import twinrotor as tr``.

Each row links the public name to the object's home module (documented in the API reference)
with the first line of its docstring, read from ``twinrotor.__all__`` so the table cannot drift.
"""

import inspect

from docutils import nodes
from docutils.statemachine import StringList
from sphinx.util.docutils import SphinxDirective

__all__ = ["api_rst", "setup"]


def api_rst() -> list[str]:
    """The reStructuredText lines of the table of ``twinrotor.__all__``."""
    import twinrotor

    out = [".. list-table::", "   :header-rows: 1", "   :widths: 25 75", "",
           "   * - ``tr.`` name", "     - what it is"]
    for name in twinrotor.__all__:
        if name == "__version__":
            continue
        obj = getattr(twinrotor, name)
        module, attr = twinrotor._API[name], name
        if inspect.ismodule(obj):
            ref, doc = f":mod:`{obj.__name__}`", inspect.getdoc(obj)
        elif inspect.isclass(obj):
            ref, doc = f":class:`{name} <{module}.{attr}>`", inspect.getdoc(obj)
        elif inspect.isfunction(obj):
            ref, doc = f":func:`{name} <{module}.{attr}>`", inspect.getdoc(obj)
        elif isinstance(obj, dict):
            ref = f"``{name}``"
            doc = f"a table of :mod:`{module}`, by name: " + ", ".join(f"``{k}``" for k in obj)
        else:
            ref = f"``{name}``"
            doc = f"{inspect.getdoc(type(obj))} (:mod:`{module}`): " \
                + ", ".join(f"``{c.name}``" for c in obj)
        first = (doc or "").strip().split("\n\n")[0].replace("\n", " ").rstrip(":")
        out += [f"   * - {ref}", f"     - {first}"]
    return out + [""]


class ApiDirective(SphinxDirective):
    """``.. twinrotor-api::``: the table of the public names."""

    has_content = False

    def run(self):
        node = nodes.section()
        node.document = self.state.document
        self.state.nested_parse(StringList(api_rst(), "<twinrotor-api>"), self.content_offset,
                                node)
        return node.children


def setup(app):
    """Register the directive."""
    app.add_directive("twinrotor-api", ApiDirective)
    return {"version": "1", "parallel_read_safe": True}
