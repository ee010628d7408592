"""PyBullet, imported without the banner its C extension writes to stderr.

``import pybullet`` writes "pybullet build time: ..." straight to file descriptor
2: in a terminal a stray line before a program's own output, in a notebook an
output of the cell that first imports the simulator. pandalab's modules import
PyBullet from here (``from pandalab._pybullet import p``), with descriptor 2 on
the null device for the moment of the import. An import that fails still raises,
and its traceback is printed once stderr is back.
"""

from __future__ import annotations

import os
import sys
from types import ModuleType


def _import_quietly() -> ModuleType:
    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    sys.stderr.flush()
    saved, devnull = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        import pybullet
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)
    return pybullet


p = _import_quietly()
