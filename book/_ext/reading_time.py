"""Sphinx extension: a reading time under the title of every chapter.

The time is counted from the page itself at ``doctree-read``, so it cannot go
stale: prose at :data:`WORDS_PER_MINUTE`, every displayed equation
:data:`MINUTES_PER_EQUATION`, and every visible line of code
:data:`MINUTES_PER_CODE_LINE` (code is read slowly, to follow what it does).
Outputs, hidden cells and the provenance block are not counted, and running a
notebook yourself takes longer. The total is rounded up to
:data:`ROUND_TO_MINUTES`. Pages listed in :data:`SKIP` (reference pages) get
none. tests/test_browser.py checks that every chapter shows one.
"""

from __future__ import annotations

import math
from typing import Any

from docutils import nodes

HTML_CLASS = "pandalab-reading-time"
WORDS_PER_MINUTE = 200
MINUTES_PER_EQUATION = 0.5
MINUTES_PER_CODE_LINE = 0.05          # 20 lines a minute
ROUND_TO_MINUTES = 5
SKIP = ("appendix/api", "appendix/bibliography", "appendix/provenance")


def _is_output(node: nodes.Node) -> bool:
    classes = getattr(node, "attributes", {}).get("classes", [])
    return any(c in ("cell_output", "output") for c in classes)


def _hidden(node: nodes.Node) -> bool:
    """A cell whose input the reader does not see by default (hide-/remove- tags)."""
    while node is not None:
        classes = getattr(node, "attributes", {}).get("classes", [])
        if any(c.startswith(("tag_hide", "tag_remove")) for c in classes):
            return True
        node = node.parent
    return False


def count(doctree: nodes.document) -> dict[str, int]:
    """Words of prose, displayed equations and visible code lines of one page."""
    words = equations = code_lines = 0
    for node in doctree.findall(nodes.Text):
        parent = node.parent
        if any(_is_output(a) for a in _ancestors(parent)):
            continue
        if isinstance(parent, nodes.literal_block):
            if not _hidden(parent):
                code_lines += len(node.astext().strip().splitlines())
        elif isinstance(parent, nodes.math_block):
            equations += 1
        elif not isinstance(parent, (nodes.raw, nodes.comment, nodes.math)):
            words += len(node.astext().split())
    return {"words": words, "equations": equations, "code_lines": code_lines}


def _ancestors(node: nodes.Node):
    while node is not None:
        yield node
        node = node.parent


def minutes(counts: dict[str, int]) -> int:
    """Reading time of a page [min], rounded up to ROUND_TO_MINUTES (at least that)."""
    raw = (counts["words"] / WORDS_PER_MINUTE + counts["equations"] * MINUTES_PER_EQUATION
           + counts["code_lines"] * MINUTES_PER_CODE_LINE)
    return max(ROUND_TO_MINUTES, ROUND_TO_MINUTES * math.ceil(raw / ROUND_TO_MINUTES))


def _add_reading_time(app, doctree) -> None:
    if app.env.docname.startswith(SKIP):
        return
    title = next(iter(doctree.findall(nodes.title)), None)
    if title is None:
        return
    text = f"Reading time: about {minutes(count(doctree))} min"
    note = nodes.paragraph("", "", nodes.emphasis(text, text), classes=[HTML_CLASS])
    section = title.parent
    section.insert(section.index(title) + 1, note)


def setup(app) -> dict[str, Any]:
    app.connect("doctree-read", _add_reading_time)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
