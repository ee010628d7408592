"""Checkers for the exercises of the Integration part."""

from __future__ import annotations

__all__: list[str] = []
