"""Live telemetry of a run: a rich dashboard on a terminal, plain periodic lines anywhere else.

A listener of the run loop (`p3dx_hil.core.listener`). Pull model: `on_tick` only stores the latest
TickSnapshot (one assignment, never blocks the 10 Hz loop); rich's `Live` refresh thread renders it at
~4 Hz. Without a terminal (CI, a pipe) one plain line is printed per second of run time, plus the final
one at `close`.
"""

from __future__ import annotations

import math
from types import TracebackType

from rich import box
from rich.console import Console, Group, RenderableType
from rich.live import Live
from rich.panel import Panel
from rich.progress_bar import ProgressBar
from rich.table import Table
from rich.text import Text

from drivers.health import LinkState
from p3dx_hil.config.run import RunConfig, SafetyConfig
from p3dx_hil.core.listener import Listener
from p3dx_hil.core.snapshot import RobotSnapshot, TickSnapshot

REFRESH_HZ = 4
PLAIN_PERIOD_S = 1.0
# the run config's defaults (one home): a SIP this old shows red, a pair this close, a battery this low yellow
STALE_AFTER, SAFETY_DISTANCE, BATTERY_WARN = RunConfig.stale_after, RunConfig.safety_distance, SafetyConfig.battery_warn
POSE_AGE_WARN = 0.02  # s: a command from a pose older than a fifth of the SIP cycle shows yellow
LINK_STYLES = {
    LinkState.CONNECTING: "bold yellow",
    LinkState.OK: "green",
    LinkState.STALE: "bold yellow",
    LinkState.RECONNECTING: "bold yellow",
    LinkState.FAULT: "bold red",
    LinkState.CLOSED: "dim",
}


class Telemetry(Listener):
    """Shows the latest tick; `close(final_tick)` leaves the final state (and why the run ended) on screen."""

    def __init__(self, console: Console | None = None, *, stale_after: float = STALE_AFTER,
                 safety_distance: float = SAFETY_DISTANCE, battery_warn: float = BATTERY_WARN):
        self.console = console or Console()
        self.stale_after, self.safety_distance, self.battery_warn = stale_after, safety_distance, battery_warn
        self.latest: TickSnapshot | None = None
        self._next_plain_t = 0.0
        self._live: Live | None = None
        if self.console.is_terminal:
            self._live = Live(console=self.console, get_renderable=self._renderable,
                              refresh_per_second=REFRESH_HZ, transient=False)

    def on_tick(self, tick: TickSnapshot) -> None:
        """Store the tick for the next refresh (the terminal case) or print a line once per second (plain)."""
        self.latest = tick
        if self._live is not None:
            if not self._live.is_started:
                self._live.start()
        elif tick.t + 1e-9 >= self._next_plain_t:
            self._next_plain_t = math.floor(tick.t / PLAIN_PERIOD_S + 1e-9) * PLAIN_PERIOD_S + PLAIN_PERIOD_S
            self.console.out(plain_line(tick), highlight=False)

    def close(self, final_tick: TickSnapshot | None = None, reason: str | None = None) -> None:
        """Render the final state once more and stop refreshing; safe to call twice. (`reason` is in the
        final tick already: its stop reason.)"""
        if final_tick is not None:
            self.latest = final_tick
        if self._live is not None:
            if self._live.is_started:
                self._live.stop()  # stop() refreshes once with the latest tick
            elif self.latest is not None:
                self.console.print(dashboard(self.latest, self.stale_after, self.safety_distance, self.battery_warn))
            self._live = None
        elif final_tick is not None:
            self.console.out(plain_line(final_tick), highlight=False)

    def _renderable(self) -> RenderableType:
        if self.latest is None:
            return Text("waiting for the first tick...", style="dim")
        return dashboard(self.latest, self.stale_after, self.safety_distance, self.battery_warn)

    def __enter__(self) -> Telemetry:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()


def dashboard(tick: TickSnapshot, stale_after: float = STALE_AFTER, safety_distance: float = SAFETY_DISTANCE,
              battery_warn: float = BATTERY_WARN) -> RenderableType:
    """The whole screen: a header with progress, one row per robot, the formation panel."""
    robots = Panel(robots_table(tick, stale_after, battery_warn), title="robots", title_align="left", expand=False)
    return Group(_header(tick), robots, formation_panel(tick, safety_distance))


def _header(tick: TickSnapshot) -> RenderableType:
    grid = Table.grid(padding=(0, 1))
    grid.add_row(
        Text("p3dx-hil", style="bold"),
        Text(f"step {tick.step}/{tick.steps_total}"),
        ProgressBar(total=max(tick.steps_total, 1), completed=tick.step, width=30),
        Text(f"t {tick.t:6.1f} s"),
        Text(f"phase {tick.phase}", style="cyan"),
    )
    return grid


def has_truth(tick: TickSnapshot) -> bool:
    """Whether any robot of the tick reports a true pose (a simulator's); a real robot's columns stay away."""
    return any(math.isfinite(r.true_x) for r in tick.robots)


def robots_table(tick: TickSnapshot, stale_after: float = STALE_AFTER, battery_warn: float = BATTERY_WARN) -> Table:
    table = Table(box=box.SIMPLE_HEAD, pad_edge=False, expand=False)
    truth = has_truth(tick)
    columns = ("robot", "x m", "y m", "θ°", "v cmd/meas", "ω cmd/meas", "batt V", "motors",
               "SIP Hz", "cksum", "dropped", "SIP age", "pose ms", "link", "|e_i|")
    for column in columns + (("true x, y m", "drift cm") if truth else ()):
        table.add_column(column, justify="left" if column in ("robot", "motors", "link") else "right")
    for r in tick.robots:
        extra: tuple[str, ...] = ()
        if truth:
            known = math.isfinite(r.true_x)
            extra = (f"{r.true_x:+.2f}, {r.true_y:+.2f}" if known else "-", f"{r.drift * 100:.1f}" if known else "-")
        table.add_row(
            Text(r.name, style="bold"),
            f"{r.x:+.2f}",
            f"{r.y:+.2f}",
            f"{math.degrees(r.theta):+.0f}",
            f"{r.v_cmd:+.2f}/{r.v:+.2f}",
            f"{r.omega_cmd:+.2f}/{r.omega:+.2f}",
            Text(f"{r.battery_v:.1f}", style="bold yellow" if r.battery_v < battery_warn else ""),
            Text("on" if r.motors_enabled else "off", style="green" if r.motors_enabled else "dim"),
            f"{r.sip_rate_hz:.1f}",
            Text(str(r.checksum_errors), style="yellow" if r.checksum_errors else ""),
            str(r.dropped_bytes),
            _sip_age(r, stale_after),
            _pose_age(r),
            Text(r.link, style=LINK_STYLES.get(r.link, "")),
            f"{r.e_norm:.3f}",
            *extra,
        )
    return table


def _sip_age(robot: RobotSnapshot, stale_after: float) -> Text:
    age = robot.sip_age_s
    style = "bold red" if age >= stale_after else "yellow" if age >= stale_after / 2 else ""
    return Text(f"{age:.2f} s", style=style)


def _pose_age(robot: RobotSnapshot) -> Text:
    """How old the pose of its last command was: a few ms on its own SIP, up to a cycle on a timer ("-": none
    yet, or another laptop's robot)."""
    age = robot.pose_age_s
    if not math.isfinite(age):
        return Text("-", style="dim")
    return Text(f"{age * 1000:.0f}", style="yellow" if age >= POSE_AGE_WARN else "")


def formation_panel(tick: TickSnapshot, safety_distance: float = SAFETY_DISTANCE) -> Panel:
    grid = Table.grid(padding=(0, 2))
    too_close = "bold red" if tick.min_separation_so_far < safety_distance else ""
    grid.add_row("separation", f"{tick.separation:.3f} m", "error", f"{tick.separation_error * 100:.1f} cm")
    if math.isfinite(tick.true_separation_error):  # from the simulators' true poses: what really happened
        grid.add_row(Text("true separation", style="cyan"), f"{tick.true_separation:.3f} m",
                     Text("true error", style="cyan"), f"{tick.true_separation_error * 100:.1f} cm")
    grid.add_row("min separation", f"{tick.min_separation:.3f} m",
                 "min so far", Text(f"{tick.min_separation_so_far:.3f} m", style=too_close))
    grid.add_row("reference", f"({tick.reference[0]:+.2f}, {tick.reference[1]:+.2f})",
                 "deadline misses", Text(str(tick.deadline_misses), style="yellow" if tick.deadline_misses else ""))
    if tick.stop_reason is not None:
        grid.add_row(Text("stopped", style="bold red"), Text(tick.stop_reason, style="bold"), "", "")
    return Panel(grid, title="formation", title_align="left", expand=False)


def plain_line(tick: TickSnapshot) -> str:
    """One line per second for logs and CI: progress, formation, then each robot's pose, speed and link."""
    robots = " | ".join(
        f"{r.name} ({r.x:+.2f},{r.y:+.2f}) v {r.v:+.2f} w {r.omega:+.2f} sip {r.sip_rate_hz:.0f}Hz {r.link}"
        for r in tick.robots
    )
    line = (
        f"t {tick.t:6.1f}s step {tick.step}/{tick.steps_total} {tick.phase} "
        f"sep {tick.separation:.3f}m err {tick.separation_error * 100:.1f}cm min {tick.min_separation_so_far:.3f}m "
        f"miss {tick.deadline_misses} | {robots}"
    )
    if math.isfinite(tick.true_separation_error):
        drift = " ".join(f"{r.name} {r.drift * 100:.1f}cm" for r in tick.robots if math.isfinite(r.drift))
        line += f" | true err {tick.true_separation_error * 100:.1f}cm drift {drift}"
    return line if tick.stop_reason is None else f"{line} | stopped: {tick.stop_reason}"
