"""Sphinx extension: the provenance of every executed page, tabled in the appendix.

Each notebook ends with ``execution.report()`` (pandalab.provenance), whose HTML
output carries its figures as JSON in ``data-provenance``. At ``doctree-read``
this extension collects that block from every notebook page, whichever way the
notebook was executed (myst-nb with jupyter-cache in ``make book``, nbmake before
an execution-off build in ``make test``: both leave the outputs in the doctree),
and warns about a notebook page without one (an error under ``-W``). Two directives:

``{pandalab-execution-table}``
    one row per notebook, in the order of the table of contents: execution time,
    CPU time, date, commit and seeds. Filled at ``doctree-resolved``, once every page
    was read, so it is never typed and never stale.
``{pandalab-benchmarks}``
    the figures of every ``benchmarks/results/*.json`` (benchmarks/_record.py), each
    with the command, date, commit and machine it comes from. The folder is the
    config value ``pandalab_benchmark_results`` (relative to the book's folder).

Pages holding either directive are re-read on every build.
"""

from __future__ import annotations

import html
import io
import json
import re
from pathlib import Path
from typing import Any

from docutils import nodes
from sphinx import addnodes
from sphinx.util import logging
from sphinx.util.docutils import SphinxDirective

logger = logging.getLogger(__name__)

HTML_CLASS = "pandalab-provenance"   # pandalab.provenance.HTML_CLASS
_DATA = re.compile(r'<table class="' + HTML_CLASS + r'" data-provenance="([^"]*)"')
_KEYS = ("version", "commit", "executed", "seeds", "seconds", "cpu_seconds")


class execution_table(nodes.General, nodes.Element):   # noqa: N801 (docutils style)
    """Placeholder, replaced at doctree-resolved."""


def _store(env) -> dict:
    if not hasattr(env, "pandalab_provenance"):
        env.pandalab_provenance = {}
    return env.pandalab_provenance


def _live_docs(env) -> set:
    if not hasattr(env, "pandalab_live_docs"):
        env.pandalab_live_docs = set()
    return env.pandalab_live_docs


def _harvest(app, doctree) -> None:
    env = app.env
    docname = env.docname
    blocks = []
    for raw in doctree.findall(nodes.raw):
        for match in _DATA.finditer(raw.astext()):
            blocks.append(json.loads(html.unescape(match.group(1))))
    if not str(env.doc2path(docname)).endswith(".ipynb"):
        return
    if len(blocks) != 1 or set(blocks[0]) != set(_KEYS):
        logger.warning("notebook %s shows %d provenance blocks (expected one, from "
                       "execution.report() in its last cell)", docname, len(blocks),
                       location=docname, type="pandalab", subtype="provenance")
        return
    _store(env)[docname] = blocks[0]


def _purge(app, env, docname) -> None:
    _store(env).pop(docname, None)
    _live_docs(env).discard(docname)


def _merge(app, env, docnames, other) -> None:
    for name in docnames:
        if name in getattr(other, "pandalab_provenance", {}):
            _store(env)[name] = other.pandalab_provenance[name]
        if name in getattr(other, "pandalab_live_docs", set()):
            _live_docs(env).add(name)


def _always_reread(app, env, added, changed, removed) -> list[str]:
    return sorted(_live_docs(env) - set(removed))


class ExecutionTable(SphinxDirective):
    """``{pandalab-execution-table}``: how long each notebook took, filled in later."""

    def run(self) -> list[nodes.Node]:
        _live_docs(self.env).add(self.env.docname)
        return [execution_table("")]


def _toc_order(env, root: str) -> list[tuple[str, str]]:
    # (part caption, docname) in reading order, from the toctrees under the root.
    order, seen = [], set()

    def walk(docname: str, caption: str) -> None:
        if docname in seen:
            return
        seen.add(docname)
        order.append((caption, docname))
        try:
            tree = env.get_doctree(docname)
        except FileNotFoundError:
            return
        for toctree in tree.findall(addnodes.toctree):
            for child in toctree["includefiles"]:
                walk(child, toctree.get("caption") or caption)

    walk(root, "")
    return order


def _cell(content: str | nodes.Node) -> nodes.entry:
    entry = nodes.entry()
    if isinstance(content, nodes.Node):
        entry += content if isinstance(content, nodes.paragraph) else nodes.paragraph("", "",
                                                                                       content)
    else:
        entry += nodes.paragraph(text=content)
    return entry


def _table(header: list[str], rows: list[list], classes: list[str]) -> nodes.table:
    table = nodes.table(classes=classes)
    group = nodes.tgroup(cols=len(header))
    table += group
    group.extend(nodes.colspec(colwidth=1) for _ in header)
    head = nodes.thead()
    head += nodes.row("", *(_cell(h) for h in header))
    body = nodes.tbody()
    body.extend(nodes.row("", *(_cell(c) for c in row)) for row in rows)
    group += head
    group += body
    return table


def _fill_execution_tables(app, doctree, fromdocname) -> None:
    placeholders = list(doctree.findall(execution_table))
    if not placeholders:
        return
    env, store = app.env, _store(app.env)
    rows, total, cpu = [], 0.0, 0.0
    for part, docname in _toc_order(env, app.config.root_doc):
        if docname not in store:
            continue
        p = store[docname]
        link = nodes.reference("", "", nodes.Text(env.titles[docname].astext()),
                               internal=True,
                               refuri=app.builder.get_relative_uri(fromdocname, docname))
        rows.append([part, link, f"{p['seconds']:.1f}", f"{p['cpu_seconds']:.1f}",
                     p["executed"].replace("T", " ").replace("+00:00", ""),
                     p["commit"], ", ".join(p["seeds"]) or "none"])
        total += p["seconds"]
        cpu += p["cpu_seconds"]
    missing = sorted(set(store) - {d for _, d in _toc_order(env, app.config.root_doc)})
    for docname in missing:
        logger.warning("notebook %s has provenance but is not in the toc", docname,
                       location=fromdocname, type="pandalab", subtype="provenance")
    versions = sorted({store[d]["version"] for _, d in _toc_order(env, app.config.root_doc)
                       if d in store})
    rows.append(["", nodes.strong(text=f"all {len(rows)} notebooks"), f"{total:.1f}",
                 f"{cpu:.1f}", "", "", ""])
    header = ["Part", "Notebook", "Wall [s]", "CPU [s]", "Executed (UTC)", "Commit", "Seeds"]
    note = nodes.paragraph(text=f"pandalab version on these pages: {', '.join(versions)}.")
    for node in placeholders:
        node.replace_self([_table(header, rows, ["pandalab-execution-table"]), note.deepcopy()])


# ------------------------------------------------------------------ benchmarks
def _fmt(v: Any) -> str:
    if isinstance(v, bool) or v is None:
        return str(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):   # e.g. one value per joint: short, space-separated
        return " ".join(f"{x:.3g}" if isinstance(x, float) else _fmt(x) for x in v)
    if isinstance(v, dict):
        return "; ".join(f"{k}: {_fmt(x)}" for k, x in v.items())
    return str(v)


# Units the benchmarks write as key suffixes (benchmarks/_record.py's convention).
_UNITS = {"pct": "%", "s": "s", "ms": "ms", "us": "µs", "mm": "mm", "m": "m", "rad": "rad",
          "mrad": "mrad", "rad_s": "rad/s", "mb": "MB", "kg": "kg", "rel": "relative"}
_UNIT_SUFFIX = re.compile(r"_(" + "|".join(sorted(_UNITS, key=len, reverse=True)) + r")$")


def label(key: str) -> str:
    """A figure's key as a reader reads it: words, and its unit in brackets.

    >>> label("placement_median_mm"), label("mass_within_5pct"), label("time_ms")
    ('placement median [mm]', 'mass within 5 %', 'time [ms]')
    """
    words, unit = key, ""
    match = _UNIT_SUFFIX.search(key)
    if match and match.start() > 0:
        words, unit = key[:match.start()], f" [{_UNITS[match.group(1)]}]"
    words = re.sub(r"(\d+)pct\b", r"\1 %", words.replace("_", " "))
    return words + unit


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flat(v, key + " / "))
        else:
            out[key] = v
    return out


def _is_records(v: Any) -> bool:
    return (isinstance(v, list) and len(v) > 0 and all(isinstance(r, dict) for r in v))


def _is_keyed_records(v: Any) -> bool:
    return (isinstance(v, dict) and len(v) > 1 and all(isinstance(r, dict) for r in v.values())
            and len({tuple(_flat(r)) for r in v.values()}) == 1)


def _is_columns(v: Any) -> bool:
    return (isinstance(v, dict) and len(v) > 1
            and all(isinstance(c, list) and not _is_records(c) for c in v.values())
            and len({len(c) for c in v.values()}) == 1)


def _numeric(value: Any) -> float | None:
    """A plottable number: a float or int, or the first of a [median, max] pair."""
    if isinstance(value, bool):
        return None
    if isinstance(value, int | float):
        return float(value)
    if isinstance(value, list) and value and all(isinstance(x, int | float) for x in value):
        return float(value[0])
    return None


def _chart(title: str, cols: list[str], rows: list[list[Any]]) -> nodes.Node | None:
    """Bars of each numeric column per row (the first column names the rows), as SVG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pandalab import style

    names = [str(r[0]) for r in rows]
    numeric = [i for i in range(1, len(cols))
               if all(_numeric(r[i]) is not None for r in rows)
               and len({_numeric(r[i]) for r in rows}) > 1]
    if len(rows) < 2 or not numeric:
        return None
    numeric = numeric[:4]
    style.use_book_style()
    height = 0.35 * len(rows) + 0.9
    fig, axes = style.column_figure(len(numeric), height=height)
    for ax, i in zip(axes, numeric, strict=True):
        values = [_numeric(r[i]) for r in rows]
        ax.barh(range(len(rows)), values, color=style.PALETTE[0])
        ax.set_yticks(range(len(rows)), names)
        ax.invert_yaxis()
        ax.set_xlabel(cols[i])
        if min(values) > 0 and max(values) / min(values) > 100:
            ax.set_xscale("log")
    buffer = io.StringIO()
    fig.savefig(buffer, format="svg")
    plt.close(fig)
    svg = buffer.getvalue()
    svg = svg[svg.index("<svg"):]
    figure = nodes.figure(classes=["pandalab-benchmark-chart"])
    figure += nodes.raw("", svg, format="html")
    caption = f"{title}: the table's numeric columns per row"
    if any(isinstance(r[i], list) for r in rows for i in numeric):
        caption += " (of a [median, max] pair, the median)"
    figure += nodes.caption(text=caption + ".")
    return figure


def _benchmark_nodes(data: dict) -> list[nodes.Node]:
    name, machine = data["benchmark"], data["machine"]
    out: list[nodes.Node] = [nodes.rubric(text=name)]
    meta = nodes.paragraph()
    meta += nodes.Text("Run ")
    meta += nodes.literal(text=data["command"])
    meta += nodes.Text(
        f" on {data['date'].replace('T', ' ').replace('+00:00', ' UTC')}, commit "
        f"{data['commit']}, {data['seconds']:.0f} s, {machine['cores']} cores at load "
        f"average {_fmt(machine['load_average'])} (1, 5, 15 min), {machine['platform']}, "
        f"Python {machine['python']}.")
    if data.get("peers"):
        meta += nodes.Text(" Compared with: " + "; ".join(f"{k} ({v})" for k, v
                                                        in data["peers"].items()) + ".")
    out.append(meta)
    scalars, tables = [], []
    for key, value in data["figures"].items():
        if _is_records(value):
            records = [_flat(r) for r in value]
            cols = list(dict.fromkeys(k for r in records for k in r))
            tables.append((key, cols, [[r.get(c) for c in cols] for r in records]))
        elif _is_keyed_records(value):
            records = {k: _flat(r) for k, r in value.items()}
            cols = list(next(iter(records.values())))
            tables.append((key, ["", *cols],
                           [[k, *(r[c] for c in cols)] for k, r in records.items()]))
        elif _is_columns(value):
            cols = list(value)
            tables.append((key, cols, [list(row) for row in zip(*value.values(), strict=True)]))
        elif isinstance(value, dict):
            scalars.extend((f"{label(key)} / {label(k)}", v) for k, v in _flat(value).items())
        else:
            scalars.append((label(key), value))
    if scalars:
        out.append(_table(["Figure", "Value"], [[k, _fmt(v)] for k, v in scalars],
                          ["pandalab-benchmark"]))
    for key, cols, rows in tables:
        cols = [label(c) for c in cols]
        out.append(nodes.paragraph("", "", nodes.emphasis(text=label(key))))
        chart = _chart(label(key), cols, rows)
        text_rows = [[_fmt(x) for x in row] for row in rows]
        if len(cols) > 6 and len(rows) < len(cols) - 1:
            # Wide and short (e.g. one column per case and figure): one row per column.
            first, *rest = cols
            cols, text_rows = ([first, *(r[0] for r in text_rows)],
                               [[c, *(r[i] for r in text_rows)]
                                for i, c in enumerate(rest, start=1)])
        out.append(_table(cols, text_rows, ["pandalab-benchmark"]))
        if chart is not None:
            out.append(chart)
    return out


class Benchmarks(SphinxDirective):
    """``{pandalab-benchmarks}``: the recorded figures of every benchmark."""

    def run(self) -> list[nodes.Node]:
        _live_docs(self.env).add(self.env.docname)
        folder = Path(self.config.pandalab_benchmark_results)
        if not folder.is_absolute():
            folder = Path(self.env.srcdir) / folder
        files = sorted(folder.glob("*.json"))
        if not files:
            logger.warning("no benchmark results in %s", folder, location=self.get_location(),
                           type="pandalab", subtype="benchmarks")
            return []
        out: list[nodes.Node] = []
        for path in files:
            self.env.note_dependency(str(path))
            try:
                out.extend(_benchmark_nodes(json.loads(path.read_text())))
            except (KeyError, TypeError, ValueError) as e:
                logger.warning("%s is not a benchmarks/_record.py file: %r", path, e,
                               location=self.get_location(), type="pandalab",
                               subtype="benchmarks")
        return out


def setup(app) -> dict[str, Any]:
    app.add_config_value("pandalab_benchmark_results", "../benchmarks/results", "env")
    app.add_node(execution_table)
    app.add_directive("pandalab-execution-table", ExecutionTable)
    app.add_directive("pandalab-benchmarks", Benchmarks)
    app.connect("doctree-read", _harvest)
    app.connect("env-purge-doc", _purge)
    app.connect("env-merge-info", _merge)
    app.connect("env-get-outdated", _always_reread)
    app.connect("doctree-resolved", _fill_execution_tables)
    return {"parallel_read_safe": True, "parallel_write_safe": True, "env_version": 1}
