"""The library's layers, as the README's module map lists them: nothing imports upward."""

import ast
import re
from pathlib import Path

import pandalab

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = Path(pandalab.__file__).parent
# Forwarding aliases for names that moved down a layer's neighbour (PEP 562 module
# __getattr__): they import lazily, on first use of an old name, and only that.
ALIASES = {"__getattr__"}


def _layers() -> list[set[str]]:
    """The module map's rows, top first, each the set of module names it lists."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    block = readme.split("The library's modules, in the order of its layers")[1]
    block = block.split("```")[1]
    rows = []
    for line in block.splitlines():
        if line and not line[0].isspace():
            names = re.split(r",\s*", line.split("  ")[0].strip())
            rows.append({name.rstrip("/") for name in names})
    return rows


def _module_of(path: Path) -> str:
    """The first-level module a file belongs to: 'kinematics', 'learning', 'check'."""
    return path.relative_to(PACKAGE).parts[0].removesuffix(".py")


def _imports(path: Path) -> set[str]:
    """First-level pandalab modules that ``path`` imports, outside alias functions."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    skipped = {id(node) for fn in ast.walk(tree)
               if isinstance(fn, ast.FunctionDef) and fn.name in ALIASES
               for node in ast.walk(fn)}
    found = set()
    for node in ast.walk(tree):
        if id(node) in skipped:
            continue
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            parts = node.module.split(".")
            if parts[0] == "pandalab":
                found |= {parts[1]} if len(parts) > 1 else {a.name for a in node.names}
        elif isinstance(node, ast.Import):
            found |= {a.name.split(".")[1] for a in node.names
                      if a.name.startswith("pandalab.")}
    return found


def test_the_module_map_lists_every_module_once():
    listed = [name for row in _layers() for name in row]
    assert len(listed) == len(set(listed)), listed
    actual = {_module_of(p) for p in PACKAGE.rglob("*.py")} - {"__init__", "__main__"}
    assert set(listed) == actual, (f"not in the map: {sorted(actual - set(listed))}; "
                                   f"in the map only: {sorted(set(listed) - actual)}")


def test_no_module_imports_a_layer_below_it():
    layers = _layers()
    rank = {name: i for i, row in enumerate(layers) for name in row}
    upward = []
    for path in sorted(PACKAGE.rglob("*.py")):
        module = _module_of(path)
        if module in ("__init__", "__main__"):
            continue
        for used in _imports(path) - {module}:
            if used in rank and rank[used] > rank[module]:
                upward.append(f"{path.relative_to(ROOT)} imports {used}")
    assert not upward, upward
