"""Ownership of a PyBullet physics client, shared by every class that opens one."""

from __future__ import annotations

from typing import Self

import pybullet as p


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
