"""What goes wrong between a learning session's episodes."""

from __future__ import annotations

from drivers.errors import P3dxError


class EpisodeOver(RuntimeError):
    """`FormationEnv.step` after the episode ended (a stop or its last step): call `reset` first."""


class CannotPlace(EpisodeOver, P3dxError):
    """A persistent session's robots cannot be placed at the next starts (stopped for good, or not a
    simulator for "auto"): a user's error too, so that `learn` says it in one line."""
