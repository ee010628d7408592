"""Static checks of the book's sources (the build itself runs in `make test`).

Cheap enough for every pytest run: the table of contents matches the files,
notebooks are stored without outputs and open with a title, execution errors
are fatal, math is served locally, and citations and API pages resolve.
"""

from __future__ import annotations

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


def test_every_citation_is_in_references_bib():
    bib = (BOOK / "references.bib").read_text()
    keys = set(re.findall(r"^@\w+\{([^,\s]+),", bib, re.M))
    cited = set()
    for group in re.findall(r"\{cite(?::\w+)?\}`([^`]+)`", _markdown_text()):
        cited.update(k.strip() for k in group.split(","))
    assert cited, "no citation found"
    assert not cited - keys, f"cited but not in references.bib: {sorted(cited - keys)}"


def test_api_page_documents_only_modules_that_exist():
    text = (BOOK / "appendix" / "api.md").read_text()
    modules = re.findall(r"automodule::\s+([\w.]+)", text)
    assert modules
    missing = [m for m in modules if importlib.util.find_spec(m) is None]
    assert not missing, f"api.md documents modules that do not exist: {missing}"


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
    assert entries.index("appendix/provenance") == entries.index("appendix/api") + 1
    text = (BOOK / "appendix" / "provenance.md").read_text()
    assert "```{pandalab-execution-table}" in text and "```{pandalab-benchmarks}" in text
    assert "automodule:: pandalab.provenance" in (BOOK / "appendix" / "api.md").read_text()


def test_benchmark_results_were_recorded():
    results = sorted((BOOK.parent / "benchmarks" / "results").glob("*.json"))
    assert results, "no benchmarks/results/*.json for the appendix"
    for path in results:
        data = json.loads(path.read_text())
        assert data["benchmark"] == path.stem
        assert set(data) >= {"date", "commit", "command", "options", "machine", "figures"}
        assert data["machine"]["cores"] >= 1 and len(data["machine"]["load_average"]) == 3
        assert data["figures"], f"{path.name} has no figures"
