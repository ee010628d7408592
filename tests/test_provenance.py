"""pandalab.provenance: the block every executed notebook page ends with."""

from __future__ import annotations

import html
import json
import re
import shutil
import subprocess
import time
from datetime import UTC, datetime

import pytest

from pandalab import __version__, provenance


def test_report_measures_the_execution():
    run = provenance.start()
    time.sleep(0.05)
    block = run.report(sources=[], namespace={})
    assert block.version == __version__
    assert block.seconds >= 0.05
    assert block.cpu_seconds >= 0.0
    started = datetime.fromisoformat(block.executed)
    assert started.tzinfo is not None and started.utcoffset().total_seconds() == 0
    assert abs((datetime.now(UTC) - started).total_seconds()) < 60
    assert block.seeds == ()


def test_commit_of_this_checkout():
    if shutil.which("git") is None:
        pytest.skip("no git")
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                          text=True, cwd=provenance.Path(provenance.__file__).parent)
    if head.returncode != 0:
        assert provenance.git_commit() == provenance.NOT_A_CHECKOUT
        return
    commit = provenance.git_commit()
    assert commit.removesuffix(provenance.LOCAL_CHANGES) == head.stdout.strip()


def test_untracked_folder_is_not_a_checkout(tmp_path):
    # An installed wheel: pandalab's files are not tracked by any git repository.
    (tmp_path / "__init__.py").write_text("")
    assert provenance.git_commit(tmp_path) == provenance.NOT_A_CHECKOUT


def test_dirty_tree_says_local_changes(tmp_path):
    if shutil.which("git") is None:
        pytest.skip("no git")

    def git(*args):
        subprocess.run(["git", "-C", str(tmp_path), *args], check=True, capture_output=True)

    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("x = 1\n")
    git("init", "-q")
    git("add", "pkg/__init__.py")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "one")
    clean = provenance.git_commit(pkg)
    assert re.fullmatch(r"[0-9a-f]{7,}", clean), clean
    (pkg / "__init__.py").write_text("x = 2\n")
    assert provenance.git_commit(pkg) == clean + provenance.LOCAL_CHANGES


@pytest.mark.parametrize("source, namespace, seeds", [
    ("PandaSim(seed=0)\nnp.random.default_rng(1)\ntorch.manual_seed(2)", {}, ("0", "1", "2")),
    ("SEED = 4\nrun(seed=SEED)", {"SEED": 4}, ("4",)),
    # a parameter's values are its default and the call sites, not a leftover global
    ("def track(f, seed=5):\n    return sim(seed=seed)", {"seed": 9}, ("5",)),
    ("plan = lambda seed: rrt(rng=seed)\nfor seed in range(3):\n    plan(seed)",
     {"seed": 2}, ("0", "1", "2")),
    ("for i in range(3):\n    go(seed=int(i))", {"i": 2}, ("int(i)",)),
    ("x = np.random.default_rng()\nf(rng=None, seed=True)", {}, ()),
    ("this is not python", {}, ()),
])
def test_seeds_in_the_code(source, namespace, seeds):
    assert provenance.seeds_in([source], namespace) == seeds


def test_seeds_from_the_ipython_history(monkeypatch):
    shell = type("Shell", (), {"user_ns": {"In": ["", "sim = PandaSim(seed=7)"]}})()
    monkeypatch.setattr("IPython.get_ipython", lambda: shell)
    assert provenance.start().report().seeds == ("7",)


def test_html_carries_the_data_the_book_harvests():
    block = provenance.start().report(sources=["f(seed=3)"], namespace={})
    page = block._repr_html_()
    assert f'class="{provenance.HTML_CLASS}"' in page
    data = json.loads(html.unescape(re.search(r'data-provenance="([^"]*)"', page).group(1)))
    assert data == block.as_dict()
    assert data["seeds"] == ["3"]
    for label in ("pandalab", "commit", "executed", "seeds", "execution time"):
        assert f"<th>{label}</th>" in page
    assert "execution time" in str(block)
