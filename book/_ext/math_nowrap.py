"""Sphinx extension: an inline formula and the characters glued to it share a line.

MathJax draws an inline formula as an inline box, and a browser may break a line
on either side of such a box, even before a comma: "gives $F$, so" can end one
line with F and start the next with ", so", which print never does. At
``doctree-read`` every inline formula whose neighbouring text touches it without a
space (a comma, a bracket, "'s") is wrapped with that text in a span of class
:data:`HTML_CLASS`, which _static/pandalab.css keeps on one line. Formulas in
titles are left alone (the table of contents copies them). tests/test_browser.py
checks the rendered pages.
"""

from __future__ import annotations

import re
from typing import Any

from docutils import nodes

HTML_CLASS = "pandalab-nowrap"
_LEADING = re.compile(r"\A\S+")
_TRAILING = re.compile(r"\S+\Z")   # not $, which also matches before a final newline


def _touching(node: nodes.Node | None, pattern: re.Pattern) -> str:
    """The part of a text node that touches the formula, or '' (not text, or a space)."""
    if not isinstance(node, nodes.Text):
        return ""
    match = pattern.search(node.astext())
    return match.group() if match else ""


def _shorten(parent: nodes.Element, node: nodes.Text, text: str) -> None:
    if text:
        parent.replace(node, nodes.Text(text))
    else:
        parent.remove(node)


def glue(math: nodes.math) -> None:
    """Wrap `math` and the text that touches it on either side in one nowrap span."""
    parent = math.parent
    at = parent.index(math)
    before = parent[at - 1] if at > 0 else None
    after = parent[at + 1] if at + 1 < len(parent) else None
    head, tail = _touching(before, _TRAILING), _touching(after, _LEADING)
    if not (head or tail):
        return
    if tail:
        _shorten(parent, after, after.astext()[len(tail):])
    if head:
        _shorten(parent, before, before.astext()[:-len(head)])
    span = nodes.inline(classes=[HTML_CLASS])
    parent.replace(math, span)
    span.extend([nodes.Text(head)] if head else [])
    span.append(math)
    span.extend([nodes.Text(tail)] if tail else [])


def glue_all(doctree: nodes.document) -> None:
    """:func:`glue` every inline formula of a page, except those in titles."""
    for math in list(doctree.findall(nodes.math)):
        parent = math.parent
        if isinstance(parent, nodes.title) or HTML_CLASS in parent.get("classes", []):
            continue
        glue(math)


def _on_doctree_read(app: Any, doctree: nodes.document) -> None:
    glue_all(doctree)


def setup(app: Any) -> dict[str, Any]:
    app.connect("doctree-read", _on_doctree_read)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
