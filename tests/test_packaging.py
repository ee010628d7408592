"""The three dependency files agree, and the package ships what it reads at run time.

pyproject.toml holds the direct dependencies and their ranges, requirements.txt
pins every package of the environment (the lock, written by `make lock`), and
environment.yml repeats the direct dependencies at the lock's versions.
"""

from __future__ import annotations

import fnmatch
import re
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest
import yaml
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]
PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([A-Za-z0-9.+!_-]+)$")


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def _direct() -> dict[str, Requirement]:
    """Direct dependencies: runtime plus every optional extra, by canonical name."""
    project = _pyproject()["project"]
    specs = list(project["dependencies"])
    for extra in project.get("optional-dependencies", {}).values():
        specs += extra
    reqs = [Requirement(s) for s in specs]
    by_name = {canonicalize_name(r.name): r for r in reqs}
    assert len(by_name) == len(reqs), "a dependency is listed twice in pyproject.toml"
    return by_name


def _lock() -> dict[str, str]:
    pins: dict[str, str] = {}
    for n, raw in enumerate((ROOT / "requirements.txt").read_text().splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        m = PIN.match(line)
        assert m, f"requirements.txt:{n}: {line!r} is not an exact 'name==version' pin"
        name = canonicalize_name(m[1])
        assert name not in pins, f"requirements.txt:{n}: {m[1]} is pinned twice"
        pins[name] = m[2]
    return pins


CPU_TORCH_INDEX = "--extra-index-url https://download.pytorch.org/whl/cpu"


def _environment() -> tuple[list, dict[str, str], list[str]]:
    """(conda dependencies, pip pins by canonical name, other pip lines)."""
    env = yaml.safe_load((ROOT / "environment.yml").read_text())
    conda = [d for d in env["dependencies"] if isinstance(d, str)]
    pip_sections = [d["pip"] for d in env["dependencies"] if isinstance(d, dict) and "pip" in d]
    assert len(pip_sections) == 1, "environment.yml needs exactly one pip section"
    pins, other = {}, []
    for line in pip_sections[0]:
        m = PIN.match(line)
        if m:
            pins[canonicalize_name(m[1])] = m[2]
        else:
            other.append(line)
    return conda, pins, other


def test_lock_header_says_how_to_regenerate():
    head = (ROOT / "requirements.txt").read_text().splitlines()[:6]
    assert any("make lock" in line for line in head if line.startswith("#"))


def test_lock_is_generated_by_make_lock():
    makefile = (ROOT / "Makefile").read_text()
    assert re.search(r"^lock:", makefile, re.M)
    assert "pip freeze" in makefile


def test_lock_excludes_pandalab_itself():
    assert "pandalab" not in _lock()


def test_every_direct_dependency_is_pinned_within_its_range():
    lock = _lock()
    missing = sorted(name for name in _direct() if name not in lock)
    assert not missing, f"not pinned in requirements.txt: {missing} (run 'make lock')"
    outside = {
        name: (str(req.specifier), lock[name])
        for name, req in _direct().items()
        if not req.specifier.contains(lock[name], prereleases=True)
    }
    assert not outside, f"lock versions outside pyproject ranges: {outside}"


def test_environment_yml_lists_the_direct_dependencies_at_the_lock_versions():
    conda, pins, other = _environment()
    assert "python=3.11" in conda
    assert "pip" in conda
    assert set(pins) == set(_direct()), (
        f"environment.yml pip section vs pyproject: only in environment.yml "
        f"{sorted(set(pins) - set(_direct()))}, missing {sorted(set(_direct()) - set(pins))}"
    )
    lock = _lock()
    stale = {name: (v, lock[name]) for name, v in pins.items() if v != lock[name]}
    assert not stale, f"environment.yml (version, lock version) disagree: {stale}"
    assert other == [CPU_TORCH_INDEX, "-e ."], f"unexpected pip lines in environment.yml: {other}"


def test_torch_is_the_cpu_release_2_13_0_everywhere():
    # Any other torch release pulls a multi-GB CUDA build on this stack.
    assert str(_direct()["torch"].specifier) == "==2.13.0"
    assert _lock()["torch"] == "2.13.0"
    assert _environment()[1]["torch"] == "2.13.0"
    # Binder and conda users build environment.yml: the pin there must find the CPU
    # build, which PyTorch's CPU index serves as 2.13.0+cpu (== 2.13.0 matches it).
    assert CPU_TORCH_INDEX in _environment()[2]


def test_jupyter_book_is_1_x_everywhere():
    # Jupyter Book 2 downloads its theme at build time and cannot build offline.
    spec = _direct()["jupyter-book"].specifier
    assert not spec.contains("2.0.0", prereleases=True)
    assert spec.contains(_lock()["jupyter-book"], prereleases=True)
    assert Version(_lock()["jupyter-book"]).major == 1
    assert Version(_environment()[1]["jupyter-book"]).major == 1


def test_python_is_3_11():
    assert _pyproject()["project"]["requires-python"] == ">=3.11"
    assert "Python 3.11" in (ROOT / "requirements.txt").read_text().split("\n\n")[0]


def _package_data_globs() -> list[str]:
    setuptools = _pyproject()["tool"]["setuptools"]
    return list(setuptools.get("package-data", {}).get("pandalab", []))


def _data_files() -> list[str]:
    data = ROOT / "pandalab" / "data"
    return sorted(
        p.relative_to(ROOT / "pandalab").as_posix()
        for p in data.rglob("*")
        if p.is_file() and "__pycache__" not in p.parts
    )


def test_data_csvs_are_declared_as_package_data():
    globs = _package_data_globs()
    assert "data/*.csv" in globs
    files = _data_files()
    assert any(f.endswith(".csv") for f in files)
    undeclared = [f for f in files if not any(fnmatch.fnmatch(f, g) for g in globs)]
    assert not undeclared, f"files in pandalab/data not covered by package-data: {undeclared}"


def test_wheel_contains_the_data_files(tmp_path):
    """Build a wheel without network (the installed setuptools) and look inside."""
    setuptools = pytest.importorskip("setuptools")
    if Version(setuptools.__version__) < Version("68"):
        pytest.skip(f"setuptools {setuptools.__version__} < 68 (pyproject build requirement)")
    # Build from a copy, so that no build/ or egg-info appears in the work tree.
    src = tmp_path / "src"
    shutil.copytree(ROOT / "pandalab", src / "pandalab",
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    out = tmp_path / "dist"
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
           "--no-index", "--quiet", "-w", str(out), str(src)]
    subprocess.run(cmd, check=True, capture_output=True, timeout=300)
    (wheel,) = out.glob("pandalab-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    missing = [f for f in _data_files() if f"pandalab/{f}" not in names]
    assert not missing, f"not in the wheel: {missing}"


def _text_files(folder: Path):
    for p in sorted(folder.rglob("*")):
        if p.is_file() and "__pycache__" not in p.parts and p.suffix != ".pyc":
            yield p


@pytest.mark.parametrize("folder", ["pandalab", "tests"])
def test_no_reference_to_the_shared_folder(folder):
    # The project's shared notes live outside the repository; the package and
    # its tests must not read from there. The needle is split so that this
    # file does not match itself.
    needles = ("shared" + "/", "../" + "shared")
    hits = [
        p.relative_to(ROOT).as_posix()
        for p in _text_files(ROOT / folder)
        if any(n in p.read_text(errors="ignore") for n in needles)
    ]
    assert not hits, f"files referring to the shared folder: {hits}"


def test_ci_script_runs_make_test():
    run = ROOT / ".ci" / "run"
    text = run.read_text()
    assert text.startswith("#!/usr/bin/env bash")
    assert "set -euo pipefail" in text
    assert "make test" in text
    assert run.stat().st_mode & 0o111, ".ci/run must be executable"


def _make_rule(target: str) -> str:
    """The prerequisites and recipe of one Makefile target, as text."""
    text = (ROOT / "Makefile").read_text()
    m = re.search(rf"^{re.escape(target)}:(.*?)(?=^\S[^\n]*:|\Z)", text, re.M | re.S)
    assert m, f"no '{target}:' rule in the Makefile"
    return m[1]


def test_make_test_runs_the_browser_and_wheel_tests():
    assert {"book-test", "wheel-test"} <= set(_make_rule("test").split("\n")[0].split())
    # The browser test skips unless PANDALAB_HTML names a built site: the make
    # targets must set it, or the browser test never runs.
    assert "browser-test" in _make_rule("book-test")
    assert "PANDALAB_HTML=" in _make_rule("browser-test")
    assert "tests/test_browser.py" in _make_rule("browser-test")


def test_wheel_test_runs_notebooks_outside_the_work_tree():
    rule = _make_rule("wheel-test")
    assert "pip wheel" in rule and "mktemp -d" in rule and "--nbmake" in rule
    # It installs the wheel before the .pth that reuses .venv's packages.
    assert rule.index("install --quiet --no-deps") < rule.index(".pth")


def test_ci_installs_chromium_for_the_browser_test():
    assert "chromium" in (ROOT / ".ci" / "run").read_text()
