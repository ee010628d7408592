"""Lifetimes of what pandalab opens: PyBullet physics clients and files being written."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Self

from pandalab._pybullet import p


def write_atomic(path: os.PathLike | str, data: str | bytes, mode: int = 0o644) -> Path:
    """Write ``data`` to ``path`` so that the file is complete or not there at all.

    The data go to a temporary file in the same folder, which is flushed to disk and
    renamed over ``path`` (a rename within a file system is atomic): a write that is
    interrupted, by an exception or a killed process, leaves the previous file as it
    was and no temporary file behind (but for a killed process).

    Parameters
    ----------
    path : path-like
        Destination; its folder must exist.
    data : str or bytes
        Text (written as UTF-8) or bytes.
    mode : int
        Permissions of the new file (``mkstemp`` would leave 0600).
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode("utf-8") if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise
    return path


class OwnsClient:
    """Disconnects ``self._client`` on :meth:`close`, on leaving a ``with`` block,
    and when garbage-collected, so no physics client outlives its owner."""

    _client: int | None = None

    def close(self) -> None:
        """Disconnect the physics client (closing twice is harmless)."""
        if self._client is not None:
            p.disconnect(physicsClientId=self._client)
            self._client = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:  # interpreter shutdown: pybullet may be gone already
            pass
