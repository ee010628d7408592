"""Checkers for the exercises of the learning chapters: gravity, mass matrix, friction."""

from __future__ import annotations

__all__: list[str] = []
