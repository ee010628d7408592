"""Execute the book's notebooks that the cache lacks, several at a time, into the cache.

``jupyter-book build`` in cache mode (``book/_config.yml``) executes every notebook
whose code changed, one after the other. This runs those notebooks first, ``--jobs``
at a time, each in its own folder as myst-nb would, and stores the results in the
same jupyter-cache; the build then finds every notebook there and only renders.
A notebook whose code is unchanged since its last run is not executed again.

    python book/_tools/execute_parallel.py CACHE_DIR NOTEBOOK... [--jobs 2] [--force]

Exits with status 1, naming the notebooks and their errors, if any fails.
"""

from __future__ import annotations

import argparse
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import nbformat
from jupyter_cache import get_cache
from jupyter_cache.base import CacheBundleIn
from jupyter_cache.executors.utils import single_nb_execution

TIMEOUT = 600   # seconds per cell, as book/_config.yml's execute.timeout


def execute(path: str) -> tuple[str, nbformat.NotebookNode, float, str | None]:
    """Run one notebook in its folder: (path, executed notebook, seconds, error or None)."""
    notebook = nbformat.read(path, as_version=4)
    result = single_nb_execution(notebook, cwd=str(Path(path).parent.resolve()),
                                 timeout=TIMEOUT, allow_errors=False, meta_override=True)
    return path, notebook, result.time, result.exc_string if result.err else None


def missing(cache, paths: list[str], force: bool) -> list[str]:
    """The notebooks whose code cells the cache has no executed copy of."""
    if force:
        return paths
    todo = []
    for path in paths:
        try:
            cache.match_cache_notebook(nbformat.read(path, as_version=4))
        except KeyError:
            todo.append(path)
    return todo


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cache", help="the jupyter-cache folder the book build reads")
    parser.add_argument("notebooks", nargs="+")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--force", action="store_true", help="execute every notebook")
    args = parser.parse_args()
    if args.jobs < 1:
        parser.error(f"--jobs must be at least 1, got {args.jobs}")
    cache = get_cache(args.cache)
    todo = missing(cache, args.notebooks, args.force)
    print(f"executing {len(todo)} of {len(args.notebooks)} notebooks, {args.jobs} at a time")
    failures = []
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        for path, notebook, seconds, error in pool.map(execute, todo):
            if error:
                failures.append(f"{path}:\n{error}")
                continue
            cache.cache_notebook_bundle(
                CacheBundleIn(notebook, str(Path(path).resolve()),
                              data={"execution_seconds": seconds}),
                check_validity=False, overwrite=True)
            print(f"  {path}: {seconds:.0f} s")
    if failures:
        print("these notebooks failed:\n" + "\n".join(failures), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
