"""Static checks of the book's sources (the build itself runs in `make test`).

Cheap enough for every pytest run: the table of contents matches the files,
notebooks are stored without outputs and open with a title, execution errors
are fatal, math is served locally, and citations and API pages resolve.
"""

from __future__ import annotations

import ast
import doctest
import functools
import importlib.util
import json
import re
from pathlib import Path

import pytest
import yaml

BOOK = Path(__file__).resolve().parents[1] / "book"
SKIP_DIRS = {"_build", "_extra", ".ipynb_checkpoints"}
SOURCE_SUFFIXES = (".md", ".ipynb")


def _sources() -> list[Path]:
    return sorted(
        p
        for p in BOOK.rglob("*")
        if p.suffix in SOURCE_SUFFIXES
        and p.is_file()
        and not SKIP_DIRS.intersection(p.relative_to(BOOK).parts)
    )


def _notebooks() -> list[Path]:
    return [p for p in _sources() if p.suffix == ".ipynb"]


def _config() -> dict:
    return yaml.safe_load((BOOK / "_config.yml").read_text())


def _toc_entries() -> list[str]:
    toc = yaml.safe_load((BOOK / "_toc.yml").read_text())
    assert toc["format"] == "jb-book"
    entries = [toc["root"]]

    def walk(items):
        for item in items or []:
            if "file" in item:
                entries.append(item["file"])
            walk(item.get("sections"))
            walk(item.get("chapters"))

    for part in toc.get("parts", []):
        walk(part.get("chapters"))
    walk(toc.get("chapters"))
    return entries


def _resolve(entry: str) -> Path | None:
    path = BOOK / entry
    if path.suffix in SOURCE_SUFFIXES:
        return path if path.is_file() else None
    found = [path.with_suffix(s) for s in SOURCE_SUFFIXES if path.with_suffix(s).is_file()]
    return found[0] if len(found) == 1 else None


def test_toc_lists_only_files_that_exist():
    missing = [e for e in _toc_entries() if _resolve(e) is None]
    assert not missing, f"_toc.yml entries without exactly one .md/.ipynb file: {missing}"


def test_every_page_is_in_the_toc():
    # A page outside the toc is a warning, hence an error in the -W build.
    listed = {_resolve(e) for e in _toc_entries()}
    orphans = [p.relative_to(BOOK).as_posix() for p in _sources() if p not in listed]
    assert not orphans, f"pages under book/ missing from _toc.yml: {orphans}"


def test_toc_has_the_course_parts():
    toc = yaml.safe_load((BOOK / "_toc.yml").read_text())
    captions = [p["caption"] for p in toc["parts"]]
    assert captions == ["Modeling", "Perception & Planning", "Control", "Integration", "Appendix"]


def test_there_are_notebooks():
    assert _notebooks(), "no notebook under book/"


@pytest.mark.parametrize("path", _notebooks(), ids=lambda p: p.relative_to(BOOK).as_posix())
def test_notebook_is_stored_without_outputs(path):
    nb = json.loads(path.read_text())
    dirty = [
        i
        for i, cell in enumerate(nb["cells"])
        if cell["cell_type"] == "code" and (cell.get("outputs") or cell.get("execution_count"))
    ]
    assert not dirty, (
        f"cells {dirty} have outputs or execution counts: run 'nbstripout {path.name}'"
    )


@pytest.mark.parametrize("path", _notebooks(), ids=lambda p: p.relative_to(BOOK).as_posix())
def test_every_cell_has_its_own_id(path):
    # nbformat 4.5 requires ids; without them nbformat warns on every read.
    nb = json.loads(path.read_text())
    ids = [cell.get("id") for cell in nb["cells"]]
    missing = [i for i, cell_id in enumerate(ids) if not cell_id]
    assert not missing, f"cells {missing} have no id: run nbformat's normalize() on {path.name}"
    assert len(set(ids)) == len(ids), f"{path.name} repeats a cell id"


@pytest.mark.parametrize("path", _notebooks(), ids=lambda p: p.relative_to(BOOK).as_posix())
def test_notebook_opens_with_a_title(path):
    nb = json.loads(path.read_text())
    assert nb["cells"], "empty notebook"
    first = nb["cells"][0]
    source = "".join(first["source"]) if isinstance(first["source"], list) else first["source"]
    assert first["cell_type"] == "markdown", "the first cell must be markdown"
    assert source.startswith("# "), "the first cell must start with a '# ' title"


@pytest.mark.parametrize("path", _notebooks(), ids=lambda p: p.relative_to(BOOK).as_posix())
def test_notebook_runs_on_the_python3_kernel(path):
    nb = json.loads(path.read_text())
    assert nb["metadata"].get("kernelspec", {}).get("name") == "python3"


def test_execution_errors_are_fatal():
    config = _config()
    execute = config["execute"]
    assert execute["execute_notebooks"] in ("cache", "force")
    assert execute["allow_errors"] is False
    assert execute["timeout"] >= 600
    assert config["sphinx"]["config"]["nb_execution_raise_on_error"] is True


def test_mathjax_is_served_from_the_site():
    sphinx = _config()["sphinx"]["config"]
    assert "_extra" in sphinx["html_extra_path"]
    path = sphinx["mathjax_path"]
    assert "://" not in path and not path.startswith("//"), "MathJax must not come from a CDN"
    # Sphinx joins a relative mathjax_path to _static/.
    assert path == "../mathjax/tex-chtml.js"


def test_extensions_for_the_api_pages():
    extensions = _config()["sphinx"]["extra_extensions"]
    for ext in ("sphinx.ext.autodoc", "sphinx.ext.napoleon", "sphinx.ext.viewcode"):
        assert ext in extensions


@functools.cache
def _library_sources() -> tuple[tuple[str, str, ast.Module], ...]:
    """(file name, text, syntax tree) of every module of the library, read once."""
    return tuple((path.name, text, ast.parse(text))
                 for path in sorted((BOOK.parent / "pandalab").rglob("*.py"))
                 for text in [path.read_text()])


ATTRIBUTES = re.compile(r"\n( *)Attributes\n\1-{5,}\n(.*?)"
                        r"(?=\n\1[A-Z][a-z]+\n\1-{5,}|\"\"\")", re.S)   # up to the next section


def test_api_attributes_name_one_attribute_each():
    # In an Attributes section napoleon reads "q, dq : ndarray" as the attribute dq of
    # type "q,": the API page loses the type and one name. Parameters may share a line.
    shared = []
    for name, text, _ in _library_sources():
        for match in ATTRIBUTES.finditer(text):
            indent = match.group(1)
            shared += [f"{name}: {line.strip()}" for line in match.group(2).splitlines()
                       if re.match(rf"{indent}\w+(, *\w+)+ *:", line)]
    assert not shared, f"one attribute per entry: {shared}"


DOCTEST_LINE_LIMIT = 84   # characters: a longer line is cut at the API page's column


def _library_docstrings() -> list[tuple[str, str]]:
    """(where, docstring) of every module, class and function of the library."""
    found = []
    for name, _, tree in _library_sources():
        for node in ast.walk(tree):
            if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef)):
                doc = ast.get_docstring(node)
                if doc:
                    found.append((f"{name}:{getattr(node, 'name', 'module')}", doc))
    return found


def test_api_examples_fit_the_column():
    # An API page shows a docstring's examples in a box as wide as its text column;
    # at 1280 px an 87-character line overflows it, and the reader has to scroll.
    parser, long = doctest.DocTestParser(), []
    for where, doc in _library_docstrings():
        for example in parser.get_examples(doc):
            lines = [(">>> " if i == 0 else "... ") + line
                     for i, line in enumerate(example.source.splitlines())]
            lines += (example.want + (example.exc_msg or "")).splitlines()
            long += [f"{where}: {line}" for line in lines if len(line) > DOCTEST_LINE_LIMIT]
    assert not long, f"longer than {DOCTEST_LINE_LIMIT} characters:\n" + "\n".join(long)


SECTION = re.compile(r"^(\w[\w ]*)\n-{3,}$", re.M)


def _sections(doc: str) -> list[tuple[str, str]]:
    """(heading, body) of each numpy-style section of a docstring."""
    return list(zip(SECTION.findall(doc), SECTION.split(doc)[2::2], strict=True))


def test_api_examples_have_their_own_section():
    # Napoleon reads everything up to the next heading as part of a section: a doctest
    # right after Returns or Parameters became entries of that list on the API page.
    misplaced = []
    for where, doc in _library_docstrings():
        for section, body in _sections(doc):
            if section not in ("Examples", "Notes") and re.search(r"^>>> ", body, re.M):
                misplaced.append(f"{where}: a doctest in {section}")
    assert not misplaced, "give them an Examples heading:\n" + "\n".join(misplaced)


def _markdown_text() -> str:
    parts = []
    for p in _sources():
        if p.suffix == ".md":
            parts.append(p.read_text())
        else:
            for cell in json.loads(p.read_text())["cells"]:
                if cell["cell_type"] == "markdown":
                    src = cell["source"]
                    parts.append("".join(src) if isinstance(src, list) else src)
    return "\n".join(parts)


INLINE_BAR_LIMIT = 12   # characters of TeX under an inline \overline


def test_no_inline_formula_draws_a_bar_over_a_long_expression():
    # Inline, the bar of \overline{...} over a tall expression sits just under the line
    # above and reads as an underline of its words; a mean is written out there.
    inline = re.findall(r"(?<![$\\])\$([^$\n]+)\$(?!\$)", _markdown_text())
    long = [m for m in inline for arg in re.findall(r"\\overline\{((?:[^{}]|\{[^{}]*\})*)\}", m)
            if len(arg) > INLINE_BAR_LIMIT]
    assert not long, f"a long inline \\overline (write 'the mean of ...'): {long}"


def test_every_citation_is_in_references_bib():
    bib = (BOOK / "references.bib").read_text()
    keys = set(re.findall(r"^@\w+\{([^,\s]+),", bib, re.M))
    cited = set()
    for group in re.findall(r"\{cite(?::\w+)?\}`([^`]+)`", _markdown_text()):
        cited.update(k.strip() for k in group.split(","))
    assert cited, "no citation found"
    assert not cited - keys, f"cited but not in references.bib: {sorted(cited - keys)}"


def _api_pages() -> dict[str, str]:
    """The API reference's pages (one per module) by the module each documents."""
    pages = {}
    for path in sorted((BOOK / "appendix" / "api").glob("*.md")):
        modules = re.findall(r"automodule::\s+([\w.]+)", path.read_text())
        assert len(modules) == 1, f"{path.name} documents {modules}: one module a page"
        pages[modules[0]] = path.stem
    return pages


def test_api_reference_has_one_page_per_module_of_the_library():
    import pkgutil

    import pandalab

    pages = _api_pages()
    missing = [m for m in pages if importlib.util.find_spec(m) is None]
    assert not missing, f"API pages document modules that do not exist: {missing}"
    public = {m.name for m in pkgutil.walk_packages(pandalab.__path__, "pandalab.")
              if not m.name.rsplit(".", 1)[-1].startswith("_")
              and m.name != "pandalab.learning"          # a package: its modules have pages
              and not m.name.startswith("pandalab.check.")}   # documented on check's page
    assert set(pages) == public, (f"modules without an API page: {sorted(public - set(pages))}; "
                                  f"pages without a module: {sorted(set(pages) - public)}")
    index = (BOOK / "appendix" / "api.md").read_text()
    entries = _toc_entries()
    for module, stem in pages.items():
        assert f"(api/{stem}.md)" in index, f"appendix/api.md does not link {module}"
        assert f"appendix/api/{stem}" in entries, f"_toc.yml does not list {module}'s page"


def test_api_entries_put_their_description_under_the_type():
    # "version : pandalab's __version__." renders the sentence as the entry's type.
    entry = re.compile(r"^(\w+) : (.*)$")
    wrong = []
    for where, doc in _library_docstrings():
        for section, body in _sections(doc):
            if section in ("Parameters", "Attributes", "Returns", "Other Parameters"):
                wrong += [f"{where}: {line}" for line in body.splitlines()
                          if (m := entry.match(line)) and re.search(r"\.$|:\w+:`", m[2])]
    assert not wrong, "a description in the type's place:\n" + "\n".join(wrong)


def _attribute_docstrings(tree: ast.Module) -> list[ast.Constant]:
    """The docstrings of a module's constants, class attributes and properties."""
    found = []
    for parent in ast.walk(tree):
        body = getattr(parent, "body", None)
        if isinstance(body, list):
            found += [b.value for a, b in zip(body, body[1:], strict=False)
                      if isinstance(a, (ast.Assign, ast.AnnAssign)) and isinstance(b, ast.Expr)
                      and isinstance(b.value, ast.Constant) and isinstance(b.value.value, str)]
        if isinstance(parent, ast.FunctionDef) and ast.get_docstring(parent) and any(
                getattr(d, "id", None) == "property" for d in parent.decorator_list):
            found.append(parent.body[0].value)
    return found


def test_api_constants_do_not_start_with_a_type():
    # Napoleon reads the first line of a constant's, attribute's or property's docstring
    # (or #: comment) as "type: description": "Longest edge of an obstacle [m]: ten
    # times the robot's reach." became the description "ten times ..." of that type.
    roles = re.compile(r":\w+:`[^`]*`|``[^`]*``|`[^`]*`")
    typed = []
    for name, text, tree in _library_sources():
        firsts = [(doc.lineno, doc.value.strip().splitlines()[0])
                  for doc in _attribute_docstrings(tree)]
        firsts += [(n, line.strip()[3:]) for n, line in enumerate(text.splitlines(), 1)
                   if line.lstrip().startswith("#: ")]          # a field's doc comment
        typed += [f"{name}:{n}: {first}" for n, first in firsts
                  if ":" in roles.sub("", first)]
    assert not typed, "a colon in the first line:\n" + "\n".join(typed)


def test_api_record_fields_are_documented():
    # A dataclass's or NamedTuple's field shows on its API page only with a doc: a
    # "#:" comment above it, a string below it, or an entry in the class's Attributes.
    bare = []
    for name, text, tree in _library_sources():
        lines = text.splitlines()
        for node in ast.walk(tree):
            if not isinstance(node, ast.ClassDef) or node.name.startswith("_") or not (
                    any("dataclass" in ast.unparse(d) for d in node.decorator_list)
                    or any(ast.unparse(b) == "NamedTuple" for b in node.bases)):
                continue
            doc = "\n" + (ast.get_docstring(node) or "")
            for field, after in zip(node.body, [*node.body[1:], None], strict=True):
                if not isinstance(field, ast.AnnAssign) or field.target.id.startswith("_"):
                    continue
                documented = (lines[field.lineno - 2].lstrip().startswith("#:")
                              or isinstance(after, ast.Expr)
                              and isinstance(after.value, ast.Constant)
                              or f"\n{field.target.id} :" in doc)
                if not documented:
                    bare.append(f"{name}: {node.name}.{field.target.id}")
    assert not bare, "fields without a doc:\n" + "\n".join(bare)


def test_an_api_page_is_led_by_its_module_docstring():
    # A sentence of the page's own above the docstring's summary said the same thing
    # twice, and the two drifted apart (control's still named the loop it had lost).
    for path in sorted((BOOK / "appendix" / "api").glob("*.md")):
        title, rest = path.read_text().split("\n", 1)
        assert title.startswith("# `pandalab."), f"{path.name}: title {title!r}"
        assert rest.lstrip().startswith("```{eval-rst}"), (
            f"{path.name}: text before the automodule; the module's docstring leads")


def test_launch_buttons_binder_colab_and_download():
    config = _config()
    launch = config["launch_buttons"]
    assert launch["binderhub_url"] == "https://mybinder.org"
    assert launch["colab_url"] == "https://colab.research.google.com"
    # Thebe would load its library from a CDN (offline_pages drops it while off).
    assert launch["thebe"] is False
    # Binder and Colab links are built from the repository (a GitHub URL,
    # a placeholder until published) and the book's folder in it.
    repo = config["repository"]
    assert re.fullmatch(r"https://github\.com/[\w.-]+/pandalab", repo["url"])
    assert repo["path_to_book"] == "book"
    assert (BOOK.parent / "environment.yml").is_file(), "Binder builds environment.yml"
    assert config["sphinx"]["config"]["html_theme_options"]["use_download_button"] is True


def test_offline_pages_extension_is_loaded():
    sphinx = _config()["sphinx"]
    # Merging (not replacing) keeps the theme options derived from _config.yml.
    assert sphinx["recursive_update"] is True
    path = sphinx["local_extensions"]["offline_pages"]
    assert (BOOK / path / "offline_pages.py").is_file()
    assert path in _config()["exclude_patterns"]


def _extension(name: str):
    """A local Sphinx extension of book/_config.yml, imported from its file."""
    spec = importlib.util.spec_from_file_location(
        name, BOOK / _config()["sphinx"]["local_extensions"][name] / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _launch_links():
    return _extension("launch_links")


def test_an_inline_formula_keeps_the_characters_that_touch_it():
    from docutils import nodes

    nowrap = _extension("math_nowrap")
    paragraph = nodes.paragraph("", "", nodes.Text("gives ("), nodes.math("", "F"),
                                nodes.Text("), so "), nodes.math("", "B"),
                                nodes.Text(" and "), nodes.math("", "M"), nodes.Text("'s"))
    title = nodes.title("", "", nodes.Text("Tuning "), nodes.math("", "Q"), nodes.Text(":"))
    document = nodes.document(None, None)
    document += [paragraph, title]
    nowrap.glue_all(document)
    spans = [(c.astext(), c["classes"]) for c in paragraph if isinstance(c, nodes.inline)]
    assert spans == [("(F),", [nowrap.HTML_CLASS]), ("M's", [nowrap.HTML_CLASS])]
    assert paragraph.astext() == "gives (F), so B and M's"     # the text is unchanged
    assert [type(c) for c in title] == [nodes.Text, nodes.math, nodes.Text]
    nowrap.glue_all(document)                                   # a second pass: no change
    assert len([c for c in paragraph if isinstance(c, nodes.inline)]) == 2
    # A docstring's line break before or after a formula is a space: nothing to glue.
    broken = nodes.paragraph("", "", nodes.Text("curvature in\n"), nodes.math("", "m"),
                             nodes.Text("\nand"))
    document += broken
    nowrap.glue_all(document)
    assert broken.astext() == "curvature in\nm\nand"
    assert not any(isinstance(c, nodes.inline) for c in broken)


def test_launch_buttons_are_left_out_while_the_repository_is_the_placeholder():
    links = _launch_links()
    assert links.is_placeholder("https://github.com/OWNER/pandalab")
    assert links.is_placeholder("") and links.is_placeholder(None)
    assert not links.is_placeholder("https://github.com/franka-course/pandalab")

    class Config:
        html_theme_options = {"repository_url": "https://github.com/OWNER/pandalab",
                              "launch_buttons": {"binderhub_url": "https://mybinder.org",
                                                 "colab_url": "https://colab.research.google.com",
                                                 "thebe": False}}

    links._drop_launchers_while_placeholder(None, Config)
    assert Config.html_theme_options["launch_buttons"] == {"thebe": False}
    Config.html_theme_options = {"repository_url": "https://github.com/a/pandalab",
                                 "launch_buttons": {"colab_url": "https://colab.x"}}
    links._drop_launchers_while_placeholder(None, Config)
    assert Config.html_theme_options["launch_buttons"] == {"colab_url": "https://colab.x"}


# ------------------------------------------------- Colab cell and provenance
def _code_cells(path: Path) -> list[dict]:
    cells = json.loads(path.read_text())["cells"]
    out = []
    for cell in cells:
        if cell["cell_type"] == "code":
            src = cell["source"]
            out.append({**cell, "source": "".join(src) if isinstance(src, list) else src})
    return out


@pytest.mark.parametrize("path", _notebooks(), ids=lambda p: p.relative_to(BOOK).as_posix())
def test_first_code_cell_installs_pandalab_on_colab(path):
    # It installs from the repository the launch buttons name, only when pandalab
    # is missing (so it costs nothing and prints nothing in the book's builds).
    url = _config()["repository"]["url"]
    first = _code_cells(path)[0]
    source = first["source"]
    assert 'importlib.util.find_spec("pandalab") is None' in source, source[:200]
    assert re.search(r'^\s+%pip install --quiet "pandalab @ git\+' + re.escape(url) + r'"$',
                     source, re.M), f"the install line must name repository.url {url}"
    assert "placeholder" in source.lower(), "say that the URL is the placeholder to change"
    code_lines = [ln for ln in source.splitlines() if ln.strip() and not ln.startswith("#")]
    assert len(code_lines) == 3, f"only the import, the test and %pip: {code_lines}"
    assert "remove-cell" in first["metadata"].get("tags", []), "keep it off the rendered page"


@pytest.mark.parametrize("path", _notebooks(), ids=lambda p: p.relative_to(BOOK).as_posix())
def test_notebook_starts_and_ends_its_provenance(path):
    cells = _code_cells(path)
    imports = cells[1]["source"]
    assert re.search(r"^from pandalab import .*\bprovenance\b", imports, re.M), imports[:300]
    assert re.search(r"^execution = provenance\.start\(\)", imports, re.M), (
        "the imports cell (the second code cell) must start the provenance run")
    last = cells[-1]
    assert re.match(r"execution\.report\(\)", last["source"]), (
        f"the last code cell must be execution.report(), got {last['source'][:80]!r}")
    assert "remove-input" in last["metadata"].get("tags", [])


def test_provenance_extension_and_appendix_page():
    sphinx = _config()["sphinx"]
    path = sphinx["local_extensions"]["provenance_pages"]
    assert (BOOK / path / "provenance_pages.py").is_file()
    assert sphinx["config"]["pandalab_benchmark_results"] == "../benchmarks/results"
    entries = _toc_entries()
    api_pages = [e for e in entries if e.startswith("appendix/api/")]
    assert entries.index("appendix/provenance") == entries.index(api_pages[-1]) + 1
    text = (BOOK / "appendix" / "provenance.md").read_text()
    assert "```{pandalab-execution-table}" in text and "```{pandalab-benchmarks}" in text
    assert "pandalab.provenance" in _api_pages()


def test_benchmark_results_were_recorded():
    results = sorted((BOOK.parent / "benchmarks" / "results").glob("*.json"))
    assert results, "no benchmarks/results/*.json for the appendix"
    for path in results:
        data = json.loads(path.read_text())
        assert data["benchmark"] == path.stem
        assert set(data) >= {"date", "commit", "command", "options", "machine", "figures"}
        assert data["machine"]["cores"] >= 1 and len(data["machine"]["load_average"]) == 3
        assert data["figures"], f"{path.name} has no figures"


# ------------------------------------------------------- pages students learn from
CODE_LINE_LIMIT = 88   # characters; book/_static/pandalab.css fits this in the column
EXERCISE_TAG, SOLUTION_TAG = "exercise", "solution"   # pandalab.check's tags


def _chapters() -> list[Path]:
    return [p for p in _notebooks() if p.parent.name != "appendix"]


def _tags(cell: dict) -> list[str]:
    return cell.get("metadata", {}).get("tags", [])


@pytest.mark.parametrize("path", _notebooks(), ids=lambda p: p.relative_to(BOOK).as_posix())
def test_code_lines_fit_the_column(path):
    long = [(i, line) for i, cell in enumerate(_code_cells(path))
            for line in cell["source"].splitlines() if len(line) > CODE_LINE_LIMIT]
    assert not long, "\n".join(f"cell {i}: {len(t)} > {CODE_LINE_LIMIT}: {t}" for i, t in long)


@pytest.mark.parametrize("path", _chapters(), ids=lambda p: p.relative_to(BOOK).as_posix())
def test_exercises_hide_their_answers_and_one_asks_why(path):
    from pandalab import check

    assert (EXERCISE_TAG, SOLUTION_TAG) == (check.EXERCISE_TAG, check.SOLUTION_TAG)
    cells = _code_cells(path)
    exercises = [c for c in cells if EXERCISE_TAG in _tags(c)]
    assert exercises, "no cell tagged 'exercise'"
    untagged = [c["source"][:60] for c in cells if EXERCISE_TAG not in _tags(c)
                and re.search(r"^answer = None", c["source"], re.M)]
    assert not untagged, f"an exercise cell not tagged 'exercise' (its solution shows): {untagged}"
    kinds = []
    for k, cell in enumerate(cells):
        if EXERCISE_TAG not in _tags(cell):
            continue
        source = cell["source"]
        called = re.findall(r"check\.(\w+)\(\s*answer\b", source)
        assert re.search(r"^answer = None", source, re.M), f"no 'answer = None': {source}"
        assert len(called) == 1 and called[0] in check.EXERCISES, (
            f"an exercise cell must call one registered checker with its answer: {source}")
        assert "compare(" not in source, f"the reference is in sight: {source}"
        kinds.append(check.EXERCISES[called[0]])
        solution = cells[k + 1] if k + 1 < len(cells) else {}
        # hide-cell folds the output too: a checker's verdict would tell the answer.
        assert {SOLUTION_TAG, "hide-cell"} <= set(_tags(solution)), (
            f"the cell after an exercise must be its solution, tagged solution and "
            f"hide-cell: {solution.get('source', '')[:80]!r}")
        prompt = solution["metadata"].get("mystnb", {}).get("code_prompt_show", "")
        assert prompt.startswith("Solution"), f"the solution's fold reads {prompt!r}"
        assert f"check.{called[0]}(" in solution["source"]
    assert "why" in kinds, "no conceptual exercise (a checker of kind 'why')"


@pytest.mark.parametrize("path", _chapters(), ids=lambda p: p.relative_to(BOOK).as_posix())
def test_chapter_states_prerequisites_and_ends_with_a_summary(path):
    cells = json.loads(path.read_text())["cells"]
    first = "".join(cells[0]["source"])
    assert "**Prerequisites**" in first, "the first cell names no prerequisites"
    headings = [line for c in cells if c["cell_type"] == "markdown"
                for line in "".join(c["source"]).splitlines() if line.startswith("## ")]
    assert "## Summary" in headings, f"no '## Summary' section: {headings}"
    assert headings.index("## Summary") < headings.index("## Exercises")


@pytest.mark.parametrize("path", _chapters(), ids=lambda p: p.relative_to(BOOK).as_posix())
def test_figures_have_captions_and_the_book_style(path):
    cells = _code_cells(path)
    assert any("style.use_book_style()" in c["source"] for c in cells[:3]), (
        "the imports cell does not call style.use_book_style()")
    plotting = [c for c in cells if re.search(r"\b(plt\.|viz\.plot_|diagrams\.|fig, )",
                                               c["source"])]
    missing = [c["source"][:60] for c in plotting
               if not c["metadata"].get("mystnb", {}).get("figure", {}).get("caption")]
    assert not missing, f"figure cells without a caption: {missing}"


@pytest.mark.parametrize("path", _notebooks(), ids=lambda p: p.relative_to(BOOK).as_posix())
def test_no_private_names_or_machine_notes(path):
    text = "\n".join("".join(c["source"]) for c in json.loads(path.read_text())["cells"])
    private = sorted(set(re.findall(r"\b(?:[a-z]\w*)\.(_[a-zA-Z]\w*)", text)))
    assert not private, f"private names: {private}"
    notes = re.findall(r"[^\n]*(?:shared cores|two cores|this machine|the issue|\bCI\b)[^\n]*",
                       text)
    assert not notes, f"machine or tracker wording: {notes}"
