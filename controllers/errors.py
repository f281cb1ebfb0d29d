"""The controllers' own errors: `str()` is one line that says what is wrong and what is allowed."""

from __future__ import annotations

from typing import Any


class ControllersError(ValueError):
    """Base of every error raised by `controllers` for a bad name, config or file."""


class UnknownNameError(ControllersError):
    """A scenario, reference or weighting looked up by a name nobody registered."""

    def __init__(self, kind: str, name: str, allowed: list[str]) -> None:
        self.kind, self.name, self.allowed = kind, name, allowed
        super().__init__(f"unknown {kind} {name!r}; allowed: {', '.join(allowed)}")


class TrainingConfigError(ControllersError):
    """A training config that must not be run; carries the key so a CLI can name it in its own terms."""

    def __init__(self, key: str, found: Any, allowed: str) -> None:
        self.key, self.found, self.allowed = key, found, allowed
        super().__init__(f"training config {key}: found {found!r}, allowed {allowed}")


class PretrainedError(ControllersError):
    """A shipped or user weights file that is missing or malformed."""

    def __init__(self, path: str, problem: str) -> None:
        self.path, self.problem = path, problem
        super().__init__(f"{path}: {problem}")
