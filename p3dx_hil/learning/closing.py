"""How an env's robots are let go when its owner does not close it: at the interpreter's exit, or when the env is
garbage collected (`weakref.finalize`), its episode's run is closed (every robot stopped, the summary saying why),
then its session's robots, then its claim on its run folder."""

from __future__ import annotations

from contextlib import ExitStack
from pathlib import Path

from p3dx_hil.core.loop import Experiment
from p3dx_hil.learning.building import RUN_DIRS
from p3dx_hil.learning.placement import SessionRobots

AT_EXIT = "closed at exit (the env was never closed)"


def close_at_exit(live: list[Experiment | None], episode: ExitStack, session: SessionRobots, claimed: list[Path]) -> None:
    """The episode's run closed (a no-op if it had ended: `live` holds the loop of the episode going on, if any),
    then the session's robots; the run folder let go."""
    try:
        try:
            if live[0] is not None:
                live[0].close(AT_EXIT)
        finally:
            episode.close()
    finally:
        session.close()
        RUN_DIRS.release(claimed)
