"""Checkers for the exercises of the Control part."""

from __future__ import annotations

__all__: list[str] = []
