"""Checkers for the exercises of the Perception and Planning part."""

from __future__ import annotations

__all__: list[str] = []
