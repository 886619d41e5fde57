"""The one error type for rejected user input (sweep files, CLI flags, storage URLs)."""

from __future__ import annotations


class BadInput(ValueError):
    """Input rejected before any work starts, printed as one line: where, key, problem, fix."""

    def __init__(self, where: str, key: str, problem: str, fix: str = "") -> None:
        head = f"{where}: key '{key}'" if key else where
        super().__init__(f"{head}: {problem}" + (f"; {fix}" if fix else ""))
