"""Provenance of an executed notebook: what ran, from which commit, when, with which seeds.

Every notebook of the book starts a :class:`Run` in its imports cell and shows its
:meth:`Run.report` in its last cell, so each executed page states the pandalab
version, the git commit of the checkout pandalab was imported from, the UTC date
of the execution, the seeds in the code the kernel executed and how long the
notebook took. Nothing in the block is typed: it is all measured by the kernel.

>>> run = start()
>>> cells = ["sim = PandaSim(seed=3)", "rng = np.random.default_rng(1)"]
>>> block = run.report(sources=cells)
>>> block.seeds
('1', '3')
>>> block.seconds >= 0.0
True
"""

from __future__ import annotations

import ast
import html
import json
import re
import subprocess
import time
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from pathlib import Path

import pandalab

NOT_A_CHECKOUT = "not a git checkout"
"""The commit reported when pandalab was not imported from a git working tree (an
installed wheel, an exported copy): no commit can be named."""

LOCAL_CHANGES = " + local changes"
"""Appended to the short hash when tracked files differ from the commit."""

HTML_CLASS = "pandalab-provenance"
"""Class of the HTML table; book/_ext/provenance_pages.py finds the block by it."""

# Keyword arguments and parameters that carry a seed, and the calls whose first
# positional argument is one (np.random.default_rng(1), torch.manual_seed(0), ...).
_SEED_NAME = re.compile(r"^(seed|rng|random_state|\w+_seed|seed_\w+)$")
_SEEDING_CALLS = frozenset({"default_rng", "manual_seed", "RandomState", "seed"})


@dataclass(frozen=True)
class Provenance:
    """What one execution of a notebook reports about itself.

    Attributes
    ----------
    version : str
        pandalab's ``__version__``.
    commit : str
        Short hash, with ``" + local changes"`` if the tree was dirty, or
        :data:`NOT_A_CHECKOUT`.
    executed : str
        Start of the execution, UTC, ISO 8601 to the second.
    seeds : tuple of str
        The seeds found in the executed code (see :func:`seeds_in`).
    seconds : float
        Wall time from :func:`start` to :meth:`Run.report` [s].
    cpu_seconds : float
        The kernel's CPU time over the same span [s].
    """

    version: str
    commit: str
    executed: str
    seeds: tuple[str, ...]
    seconds: float
    cpu_seconds: float

    def as_dict(self) -> dict:
        """The fields as JSON-ready values (``seeds`` as a list)."""
        d = asdict(self)
        d["seeds"] = list(self.seeds)
        return d

    def _rows(self) -> list[tuple[str, str]]:
        return [
            ("pandalab", self.version),
            ("commit", self.commit),
            ("executed", self.executed.replace("T", " ").replace("+00:00", " UTC")),
            ("seeds", ", ".join(self.seeds) if self.seeds else "none (no seeded random source)"),
            ("execution time", f"{self.seconds:.1f} s wall, {self.cpu_seconds:.1f} s CPU "
                               "(imports cell to last cell)"),
        ]

    def __str__(self) -> str:
        return "\n".join(f"{k:>15s}: {v}" for k, v in self._rows())

    def _repr_html_(self) -> str:
        # The JSON copy in data-provenance is what the book's extension harvests.
        data = html.escape(json.dumps(self.as_dict()), quote=True)
        rows = "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>"
                       for k, v in self._rows())
        return (f'<table class="{HTML_CLASS}" data-provenance="{data}">'
                f"<caption>Provenance of this page</caption><tbody>{rows}</tbody></table>")


def git_commit(path: str | Path | None = None) -> str:
    """Short commit of the git checkout holding the folder ``path``.

    ``path`` defaults to pandalab's own folder. Returns e.g. ``"1a2b3c4"``,
    ``"1a2b3c4 + local changes"`` when tracked files were modified, or
    :data:`NOT_A_CHECKOUT` when the folder is not tracked by git (an installed
    wheel, even inside some other repository) or git is missing.
    """
    folder = Path(pandalab.__file__).resolve().parent if path is None else Path(path).resolve()

    def git(*args: str) -> str | None:
        try:
            done = subprocess.run(["git", "-C", str(folder), *args], capture_output=True,
                                  text=True, timeout=20, check=False)
        except (OSError, subprocess.SubprocessError):
            return None
        return done.stdout.strip() if done.returncode == 0 else None

    # ls-files: the folder's own files must be tracked, not merely lie in a work tree.
    if git("ls-files", "--error-unmatch", ".") is None:
        return NOT_A_CHECKOUT
    commit = git("rev-parse", "--short", "HEAD")
    if commit is None:
        return NOT_A_CHECKOUT
    dirty = git("status", "--porcelain", "--untracked-files=no")
    return commit + (LOCAL_CHANGES if dirty else "")


def seeds_in(sources: Iterable[str], namespace: Mapping | None = None) -> tuple[str, ...]:
    """The seeds in Python ``sources``: keyword arguments and defaults named like a seed.

    Found: ``seed=0``, ``rng=1``, ``random_state=...``, ``*_seed=...`` in calls and as
    parameter defaults, the first argument of ``default_rng``, ``manual_seed``,
    ``RandomState`` and ``seed`` calls, and ``for seed in range(...)`` loops. A name is
    looked up in ``namespace`` (the notebook's globals), unless it is a parameter
    of the enclosing function; anything else is reported as its source text (e.g.
    ``int(i)``). Sources that do not parse are skipped. Returns integers first,
    ascending, then the expressions.
    """
    namespace = {} if namespace is None else namespace
    found: set[str] = set()
    for source in sources:
        try:
            tree = ast.parse(source)
        except SyntaxError:
            continue
        _collect(tree, frozenset(), namespace, found)
    ints = sorted((s for s in found if s.lstrip("-").isdigit()), key=int)
    return tuple(ints) + tuple(sorted(found.difference(ints)))


def _collect(node: ast.AST, params: frozenset, namespace: Mapping, found: set) -> None:
    if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
        args = node.args
        positional = args.posonlyargs + args.args
        pairs = list(zip(positional[len(positional) - len(args.defaults):], args.defaults,
                         strict=True))
        pairs += [(a, d) for a, d in zip(args.kwonlyargs, args.kw_defaults, strict=True)
                  if d is not None]
        for arg, default in pairs:
            if _SEED_NAME.match(arg.arg):
                _add(default, params, namespace, found)
        params = params | {a.arg for a in positional + args.kwonlyargs}
    elif isinstance(node, ast.Call):
        for kw in node.keywords:
            if kw.arg and _SEED_NAME.match(kw.arg):
                _add(kw.value, params, namespace, found)
        func = node.func
        name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
        if name in _SEEDING_CALLS and node.args:
            _add(node.args[0], params, namespace, found)
    elif (isinstance(node, ast.For) and isinstance(node.target, ast.Name)
          and _SEED_NAME.match(node.target.id)):
        _add(node.iter, params, namespace, found)
    for child in ast.iter_child_nodes(node):
        _collect(child, params, namespace, found)


def _add(value: ast.expr, params: frozenset, namespace: Mapping, found: set) -> None:
    if isinstance(value, ast.Constant):
        if value.value is not None and not isinstance(value.value, bool):
            found.add(str(value.value))
        return
    if isinstance(value, ast.Name):
        if value.id in params:
            return   # a parameter: its values are the defaults and call sites seen elsewhere
        bound = namespace.get(value.id)
        if isinstance(bound, int) and not isinstance(bound, bool):
            found.add(str(bound))
            return
    if (isinstance(value, ast.Call) and getattr(value.func, "id", "") == "range"
            and all(isinstance(a, ast.Constant) and isinstance(a.value, int) for a in value.args)):
        found.update(str(i) for i in range(*(a.value for a in value.args)))
        return
    found.add(ast.unparse(value))


class Run:
    """One execution of a notebook, from :func:`start` to :meth:`report`."""

    def __init__(self) -> None:
        self._wall = time.perf_counter()
        self._cpu = time.process_time()
        self.executed = datetime.now(UTC).replace(microsecond=0).isoformat()
        self.version = pandalab.__version__
        self.commit = git_commit()

    def report(self, sources: Iterable[str] | None = None,
               namespace: Mapping | None = None) -> Provenance:
        """The provenance of the execution so far, to show as the notebook's last output.

        ``sources`` and ``namespace`` default to the IPython kernel's executed cells
        (``In``) and its globals, so the seeds are those of the code that ran;
        outside IPython (and with no ``sources``) no seed is found.
        """
        if sources is None or namespace is None:
            shell_sources, shell_ns = _ipython_history()
            sources = shell_sources if sources is None else sources
            namespace = shell_ns if namespace is None else namespace
        return Provenance(
            version=self.version,
            commit=self.commit,
            executed=self.executed,
            seeds=seeds_in(sources, namespace),
            seconds=time.perf_counter() - self._wall,
            cpu_seconds=time.process_time() - self._cpu,
        )


def _ipython_history() -> tuple[list[str], Mapping]:
    try:
        from IPython import get_ipython
    except ImportError:
        return [], {}
    shell = get_ipython()
    if shell is None:
        return [], {}
    ns = shell.user_ns
    return [s for s in ns.get("In", []) if isinstance(s, str)], ns


def start() -> Run:
    """Start timing this notebook's execution (call it in the imports cell)."""
    return Run()
