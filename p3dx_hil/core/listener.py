"""What the run loop tells its sinks, as python-can's `Notifier` tells its `Listener`s.

The loop calls every listener in order, on its own thread, once per tick: so a sink adds no thread of
its own unless it wants one, and a slow sink slows the tick (the recorder flushes; the dashboard only
stores the tick). A listener that raises stops the run like any other fault: the robots are halted
and every listener is still closed. Add a sink (a ROS bridge, a CSV of your own) with
`run_experiment(..., listeners=[sink])`; the run folder's `RunRecorder` is always the first.
"""

from __future__ import annotations

from typing import Protocol

from p3dx_hil.core.snapshot import TickSnapshot


class Listener(Protocol):
    """A sink of the run. Subclass it and write `on_tick` (as python-can's `Listener.on_message_received`);
    `on_event` and `close` do nothing unless overridden."""

    def on_tick(self, tick: TickSnapshot) -> None:
        """One frozen snapshot per tick, after every command of the tick is out."""

    def on_event(self, t: float, kind: str, text: str) -> None:
        """Something happened in the loop at run time `t`: kind `gate` (an odometry jump rejected),
        `deadline` (a tick ended late). (The connects and the stop are in the recorder's events.log.)"""
        return None

    def close(self, final: TickSnapshot | None, reason: str) -> None:
        """The run is over and every robot halted: `final` is the last tick with commands zeroed (None
        if no tick ran), `reason` why it ended. Called exactly once by the loop."""
        return None
