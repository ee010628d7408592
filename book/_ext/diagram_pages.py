"""Sphinx extension: the schematics of ``pandalab.diagrams`` on any page, as inline SVG.

The part overviews are Markdown pages, which execute no code; this directive
draws a diagram at build time, from the library's own geometry:

````markdown
```{pandalab-diagram} pipeline
:highlight: control
:caption: The loop of the whole course; the Control part opens the highlighted box.
:alt: Block diagram: simulator, estimation and perception, planning, adaptive controller.
```
````

The argument is one of ``DIAGRAMS`` (the functions of ``pandalab.diagrams`` that
draw one); ``:highlight:`` is passed on to those that take it (``pipeline``).
``:caption:`` is required, and parsed as inline markup (math, roles); ``:alt:``
(default: the caption's text) becomes the SVG's accessible name; ``:name:`` is a
label for ``{numref}``. The result is a ``figure`` node holding the SVG, drawn with
matplotlib's Agg backend and ``svg.hashsalt`` fixed, so that an unchanged diagram
gives byte-identical pages; its ids are prefixed per figure, so that two diagrams
on one page do not share any. A page is re-read whenever a pandalab module it
drew from changes.
"""

from __future__ import annotations

import html
import inspect
import io
import re
import sys
from typing import Any

from docutils import nodes
from docutils.parsers.rst import directives
from sphinx.util.docutils import SphinxDirective

DIAGRAMS = ("pipeline", "scene_from_above", "adaptive_loop", "two_link_arm", "panda_frames",
            "camera_model")
"""The diagrams a page may ask for: functions of pandalab.diagrams."""

_SALT = "pandalab-diagram"
_ID_OR_REFERENCE = re.compile(r'(\bid="|href="#|url\(#)')


def render_svg(name: str, prefix: str, **options: Any) -> str:
    """The diagram ``name`` drawn with ``options`` as an inline ``<svg>`` element.

    Deterministic: the same diagram, options and ``prefix`` give the same text.
    Every id (and every reference to one) starts with ``prefix``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.figure import Figure

    from pandalab import diagrams

    # The page is the figure as laid out: glyphs as paths, no cropping, fixed ids.
    rc = {"svg.hashsalt": _SALT, "svg.fonttype": "path", "savefig.bbox": "standard"}
    with matplotlib.rc_context(rc):
        drawing = getattr(diagrams, name)(**options)
        figure = drawing if isinstance(drawing, Figure) else drawing.figure
        buffer = io.StringIO()
        try:
            figure.savefig(buffer, format="svg", metadata={"Date": None})
        finally:
            plt.close(figure)
    svg = buffer.getvalue()
    svg = svg[svg.index("<svg"):]                     # no XML declaration or DOCTYPE
    return _ID_OR_REFERENCE.sub(lambda m: m.group(1) + prefix, svg)


def _accessible(svg: str, alt: str) -> str:
    """The SVG scaled to its container's width, named ``alt`` for screen readers."""
    head_end = svg.index(">") + 1
    head = re.sub(r'\s(width|height)="[^"]*"', "", svg[:head_end])
    head = head[:-1] + (f' role="img" aria-label="{html.escape(alt)}" '
                        'style="width: 100%; height: auto">')
    return f"{head}<title>{html.escape(alt)}</title>{svg[head_end:]}"


class PandalabDiagram(SphinxDirective):
    """``{pandalab-diagram} NAME``: one of ``DIAGRAMS`` as a captioned figure."""

    required_arguments = 1
    option_spec = {
        "caption": directives.unchanged_required,
        "alt": directives.unchanged,
        "highlight": directives.unchanged_required,
        "name": directives.unchanged,
    }

    def run(self) -> list[nodes.Node]:
        name = self.arguments[0]
        if name not in DIAGRAMS:
            raise self.error(f"pandalab-diagram: unknown diagram {name!r}; "
                             f"choose one of {', '.join(DIAGRAMS)}")
        caption = self.options.get("caption", "").strip()
        if not caption:
            raise self.error(f"pandalab-diagram {name}: a :caption: is required (what should "
                             "the reader see in the figure?)")
        options = self._diagram_options(name)
        serial = self.env.new_serialno("pandalab-diagram")
        try:
            svg = render_svg(name, f"{name}-{serial}-", **options)
        except ValueError as error:
            raise self.error(f"pandalab-diagram {name}: {error}") from error
        self._note_library_files()
        alt = self.options.get("alt") or caption
        figure = nodes.figure("", nodes.raw("", _accessible(svg, alt), format="html"),
                              classes=["pandalab-diagram"])
        text_nodes, messages = self.state.inline_text(caption, self.lineno)
        figure += nodes.caption(caption, "", *text_nodes)
        self.set_source_info(figure)
        self.add_name(figure)
        return [figure, *messages]

    def _diagram_options(self, name: str) -> dict[str, str]:
        if "highlight" not in self.options:
            return {}
        from pandalab import diagrams

        if "highlight" not in inspect.signature(getattr(diagrams, name)).parameters:
            raise self.error(f"pandalab-diagram {name}: the :highlight: option is for "
                             "pipeline only")
        return {"highlight": self.options["highlight"]}

    def _note_library_files(self) -> None:
        """Re-read the page when any pandalab module (the geometry drawn) changes."""
        for module_name, module in sorted(sys.modules.items()):
            path = getattr(module, "__file__", None)
            if path and (module_name == "pandalab" or module_name.startswith("pandalab.")):
                self.env.note_dependency(path)


def setup(app) -> dict[str, Any]:
    app.add_directive("pandalab-diagram", PandalabDiagram)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
