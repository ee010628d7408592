"""Record a benchmark's figures in benchmarks/results/<name>.json, for the book's appendix.

The benchmarks are too slow to run at build time; each one, run with ``--record``,
writes its figures here with the date, the git commit and the machine they come
from, and the appendix page (book/_ext/provenance_pages.py) tables those files at
build time. Usage in a benchmark::

    from _record import add_record_option, record

    parser = argparse.ArgumentParser(...)
    add_record_option(parser)
    args = parser.parse_args()
    ...
    if args.record:
        record("bench_x", figures, options=vars(args), peers={"peer": "what it is"})

``figures`` is any JSON-ready mapping; the appendix shows scalars as rows, a list of
records (dicts with the same keys) and a mapping of equal-length lists as tables.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path

from pandalab._lifetime import write_atomic
from pandalab.provenance import git_commit

RESULTS = Path(__file__).resolve().parent / "results"
"""Where the results files live (committed with the benchmarks)."""

_start = time.perf_counter()   # the benchmark imports this module first thing


def add_record_option(parser: argparse.ArgumentParser) -> None:
    """Add ``--record``: write the figures to benchmarks/results/<name>.json."""
    parser.add_argument("--record", action="store_true",
                        help="write the figures to benchmarks/results/ for the book's appendix")


def _jsonable(x):
    # numpy scalars and arrays, tuples, and non-finite floats (JSON has no inf/nan).
    if hasattr(x, "tolist"):
        x = x.tolist()
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    return x


def record(name: str, figures: Mapping, options: Mapping | None = None,
           peers: Mapping[str, str] | None = None, results: Path = RESULTS) -> Path:
    """Write ``figures`` with their provenance to ``results/<name>.json`` (atomically).

    Parameters
    ----------
    name : the benchmark's name, e.g. ``"bench_control"`` (a file name stem).
    figures : the measured figures, JSON-ready (numpy values are converted).
    options : the command-line options of the run (``vars(args)``): the sizes used.
    peers : what the figures are compared with, peer -> description or version.
    results : the folder to write in.

    Returns the path written.
    """
    if not name or not name.replace("_", "").isalnum():
        raise ValueError(f"name = {name!r} must be a non-empty identifier-like file stem")
    if not isinstance(figures, Mapping):
        raise ValueError(f"figures must be a mapping, got {type(figures).__name__}")
    data = {
        "benchmark": name,
        "date": datetime.now(UTC).replace(microsecond=0).isoformat(),
        "commit": git_commit(Path(__file__).resolve().parent),
        "command": " ".join(["python", f"benchmarks/{Path(sys.argv[0]).name}", *sys.argv[1:]]),
        "options": _jsonable({k: v for k, v in (options or {}).items() if k != "record"}),
        "peers": dict(peers or {}),
        "seconds": round(time.perf_counter() - _start, 1),
        "machine": {
            "cores": os.cpu_count(),
            "load_average": [round(v, 2) for v in os.getloadavg()],
            "platform": platform.platform(),
            "python": platform.python_version(),
        },
        "figures": _jsonable(figures),
    }
    results.mkdir(parents=True, exist_ok=True)
    path = results / f"{name}.json"
    write_atomic(path, json.dumps(data, indent=1) + "\n")
    print(f"recorded {path}")
    return path
