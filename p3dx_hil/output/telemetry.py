"""Live telemetry of a run: a rich dashboard on a terminal, plain periodic lines anywhere else.

A listener of the run loop (`p3dx_hil.core.listener`). Pull model: `on_tick` only stores the latest
TickSnapshot (one assignment, never blocks the 10 Hz loop); rich's `Live` refresh thread renders it at
~4 Hz. Without a terminal (CI, a pipe) one plain line is printed per second of run time, plus the final
one at `close`, by a thread of their own (`PlainLines`): an output nobody reads holds that thread, never the
loop. On a terminal `run` draws it in a process of its own, fed the ticks through a pipe
(`p3dx_hil.output.display`), so that no frame holds the run loop's Python lock.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import TracebackType

from rich.cells import cell_len
from rich.console import Console, ConsoleOptions, Group, RenderableType, RenderResult
from rich.live import Live
from rich.panel import Panel
from rich.progress_bar import ProgressBar
from rich.segment import Segment
from rich.table import Table
from rich.text import Text

from drivers.health import LinkState
from p3dx_hil.config.run import RunConfig, SafetyConfig
from p3dx_hil.core.listener import Listener
from p3dx_hil.core.snapshot import RobotSnapshot, TickSnapshot

REFRESH_HZ = 4
PLAIN_PERIOD_S = 1.0
PLAIN_BACKLOG = 30  # plain lines that may wait for an output not read (a paused `less`, a full pipe); more are dropped
PLAIN_CLOSE_S = 2.0  # s `close` waits for the waiting lines to be written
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
        self._plain: PlainLines | None = None
        if self.console.is_terminal:
            self._live = Live(console=self.console, get_renderable=self._renderable,
                              refresh_per_second=REFRESH_HZ, transient=False)
        else:
            self._plain = PlainLines(self.console)

    def on_tick(self, tick: TickSnapshot) -> None:
        """Store the tick for the next refresh (the terminal case) or print a line once per second (plain)."""
        self.latest = tick
        if self._live is not None:
            if not self._live.is_started:
                self._live.start()
        elif self._plain is not None and tick.t + 1e-9 >= self._next_plain_t:
            self._next_plain_t = math.floor(tick.t / PLAIN_PERIOD_S + 1e-9) * PLAIN_PERIOD_S + PLAIN_PERIOD_S
            self._plain.put(plain_line(tick))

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
        elif self._plain is not None:
            if final_tick is not None:
                self._plain.put(plain_line(final_tick))
            self._plain.close()
            self._plain = None

    def _renderable(self) -> RenderableType:
        if self.latest is None:
            return Text("waiting for the first tick...", style="dim")
        return dashboard(self.latest, self.stale_after, self.safety_distance, self.battery_warn, fit_height=True)

    def __enter__(self) -> Telemetry:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()


class PlainLines:
    """Lines written to a console by a thread of their own, in order. An output that is not read (a `less` paused
    at a page, a pipe whose reader stopped) blocks a write once its buffer is full: that holds this thread, not the
    run loop, which only queues; past `PLAIN_BACKLOG` lines waiting the oldest is dropped (the latest tells most),
    and the next line written says how many were. `close` writes what waits, for at most `PLAIN_CLOSE_S`."""

    def __init__(self, console: Console) -> None:
        self.console = console
        self.dropped = 0  # lines dropped since the last one written
        self._waiting: deque[str] = deque()
        self._ready = threading.Condition()
        self._closing = False
        self._writer: threading.Thread | None = None

    def put(self, line: str) -> None:
        with self._ready:
            if len(self._waiting) >= PLAIN_BACKLOG:
                self._waiting.popleft()
                self.dropped += 1
            self._waiting.append(line)
            self._ready.notify()
        if self._writer is None:
            self._writer = threading.Thread(target=self._write, name="plain telemetry", daemon=True)
            self._writer.start()

    def close(self) -> None:
        with self._ready:
            self._closing = True
            self._ready.notify()
        if self._writer is not None:
            self._writer.join(PLAIN_CLOSE_S)  # an output still blocked: what waits is lost with it

    def _write(self) -> None:
        while True:
            with self._ready:
                self._ready.wait_for(lambda: self._waiting or self._closing)
                if not self._waiting:
                    return
                line, dropped, self.dropped = self._waiting.popleft(), self.dropped, 0
            if dropped:
                line = f"({dropped} lines not shown: the output was not read) {line}"
            try:
                self.console.out(line, highlight=False)
            except (OSError, ValueError):  # the output is gone (a closed pipe): the run's records are whole
                return


def dashboard(tick: TickSnapshot, stale_after: float = STALE_AFTER, safety_distance: float = SAFETY_DISTANCE,
              battery_warn: float = BATTERY_WARN, *, fit_height: bool = False) -> Dashboard:
    """The whole screen for one tick, laid out for the width it is rendered at (see `Dashboard`)."""
    return Dashboard(tick, stale_after, safety_distance, battery_warn, fit_height=fit_height)


class Dashboard:
    """A run panel (progress, formation, why it stopped) above a robots panel: robots as columns, quantities
    as rows, so a robot costs one narrow column (about 13 characters) and 80 to 120 columns hold 2 to 8.

    Laid out at each render for the width rich gives it, never truncating a cell:
    - robots that do not fit side by side are split into blocks of columns stacked one under the other
      (e.g. 8 robots at 80 columns: two blocks of 4); every robot and every quantity stays on screen;
    - with `fit_height` (the live display) rows a terminal too short cannot hold are hidden, the least
      wanted first (`Row.priority`: dead time, checksum/dropped bytes, true heading, true pose, drift, SIP rate,
      pose age, ...), never the link state nor a row that shows a warning; the panel's subtitle counts them.
    Below about 30 columns not even one robot fits and rich squeezes the cells.
    The screen only shows: every field of every tick is in the run folder whatever is hidden here.
    """

    def __init__(self, tick: TickSnapshot, stale_after: float = STALE_AFTER,
                 safety_distance: float = SAFETY_DISTANCE, battery_warn: float = BATTERY_WARN,
                 *, fit_height: bool = False):
        self.tick, self.stale_after, self.safety_distance = tick, stale_after, safety_distance
        self.battery_warn, self.fit_height = battery_warn, fit_height

    def __rich_console__(self, console: Console, options: ConsoleOptions) -> RenderResult:
        width = options.max_width
        lines = console.render_lines(run_panel(self.tick, self.safety_distance, width), options, pad=False)
        for line in lines:  # rendered once: yielded as is, and its height known for the budget
            yield from line
            yield Segment.line()
        budget = (options.height or options.size.height) - len(lines) if self.fit_height else None
        yield robots_panel(self.tick, width, robot_rows(self.tick, self.stale_after, self.battery_warn), budget)


def run_panel(tick: TickSnapshot, safety_distance: float = SAFETY_DISTANCE, width: int = 80) -> Panel:
    """Progress, the formation's spacing (four label/value pairs a line where the width holds them, else
    two or one), deadline misses and why the run stopped."""
    inner = width - 4  # the panel's border and padding
    texts = [Text(f"step {tick.step}/{tick.steps_total}"), Text(f"t {tick.t:.1f} s"),
             Text(f"phase {tick.phase}", style="cyan")]
    bar_width = min(30, inner - sum(t.cell_len for t in texts) - len(texts))  # a space between cells
    progress = Table.grid(padding=(0, 1))
    cells: list[RenderableType] = [texts[0]]
    if bar_width >= 5:
        cells.append(ProgressBar(total=max(tick.steps_total, 1), completed=tick.step, width=bar_width))
    progress.add_row(*cells, *texts[1:])

    too_close = "bold red" if tick.min_separation_so_far < safety_distance else ""
    pairs: list[tuple[Text, Text]] = [
        (Text("separation"), Text(f"{tick.separation:.3f} m")),
        (Text("error"), Text(f"{tick.separation_error * 100:.1f} cm")),
        (Text("min separation"), Text(f"{tick.min_separation:.3f} m")),
        (Text("min so far"), Text(f"{tick.min_separation_so_far:.3f} m", style=too_close)),
    ]
    if math.isfinite(tick.true_separation_error):  # from the simulators' true poses: what really happened
        pairs += [(Text("true separation", style="cyan"), Text(f"{tick.true_separation:.3f} m")),
                  (Text("true error", style="cyan"), Text(f"{tick.true_separation_error * 100:.1f} cm"))]
    pairs += [
        (Text("reference"), Text(f"({tick.reference[0]:+.2f}, {tick.reference[1]:+.2f})")),
        (Text("deadline misses"), Text(str(tick.deadline_misses), style="yellow" if tick.deadline_misses else "")),
    ]
    per_line = next((n for n in (4, 2) if _pairs_width(pairs, n) <= inner), 1)
    parts: list[RenderableType] = [progress, _pairs_grid(pairs, per_line)]
    if tick.stop_reason is not None:
        parts.append(Text.assemble(("stopped ", "bold red"), (tick.stop_reason, "bold")))
    return Panel(Group(*parts), title="p3dx-hil", title_align="left", expand=False)


def _pairs_width(pairs: Sequence[tuple[Text, Text]], per_line: int) -> int:
    """The width of `_pairs_grid`: its columns, two spaces between each."""
    lines = [[cell for pair in pairs[start:start + per_line] for cell in pair] for start in range(0, len(pairs), per_line)]
    columns = [max(line[c].cell_len for line in lines if c < len(line)) for c in range(2 * min(per_line, len(pairs)))]
    return sum(columns) + 2 * (len(columns) - 1)


def _pairs_grid(pairs: Sequence[tuple[Text, Text]], per_line: int) -> Table:
    grid = Table.grid(padding=(0, 2))
    for start in range(0, len(pairs), per_line):
        line = [cell for pair in pairs[start:start + per_line] for cell in pair]
        grid.add_row(*line, *[""] * (2 * per_line - len(line)))
    return grid


WARNING_STYLES = frozenset({"yellow", "bold yellow", "bold red"})


@dataclass(frozen=True)
class Row:
    """One quantity across the team: its label, one cell per robot, and how much a short screen wants it
    (0 first: hidden last; the link state's 0 is never hidden)."""

    label: str
    priority: int
    cells: tuple[Text, ...]

    @property
    def warns(self) -> bool:
        return any(str(cell.style) in WARNING_STYLES for cell in self.cells)


def has_truth(tick: TickSnapshot) -> bool:
    """Whether any robot of the tick reports a true pose (a simulator's); a real robot's rows stay away."""
    return any(math.isfinite(r.true_x) for r in tick.robots)


def robot_rows(tick: TickSnapshot, stale_after: float = STALE_AFTER, battery_warn: float = BATTERY_WARN) -> list[Row]:
    """The robots panel's rows in screen order; "-" where a robot has no such value (no truth, no command yet)."""

    def row(label: str, priority: int, cell: Callable[[RobotSnapshot], Text | str]) -> Row:
        cells = (cell(r) for r in tick.robots)
        return Row(label, priority, tuple(c if isinstance(c, Text) else Text(c) for c in cells))

    rows = [
        row("x m", 1, lambda r: _signed(r.x)),
        row("y m", 1, lambda r: _signed(r.y)),
        row("θ °", 5, lambda r: _signed(math.degrees(r.theta), 0)),
        row("v cmd/meas", 2, lambda r: f"{_signed(r.v_cmd)}/{_signed(r.v)}"),  # m/s
        row("ω cmd/meas", 2, lambda r: f"{_signed(r.omega_cmd)}/{_signed(r.omega)}"),  # rad/s
    ]
    if has_truth(tick):
        rows += [
            row("true x m", 9, lambda r: _finite(r.true_x, _signed(r.true_x))),
            row("true y m", 9, lambda r: _finite(r.true_y, _signed(r.true_y))),
            row("true θ °", 10, lambda r: _finite(r.true_theta, _signed(math.degrees(r.true_theta), 0))),
            row("drift cm", 8, lambda r: _finite(r.drift, f"{r.drift * 100:.1f}")),
        ]
    rows += [
        row("|e_i| m", 3, lambda r: f"{r.e_norm:.3f}"),
        row("link", 0, lambda r: Text(str(r.link), style=LINK_STYLES.get(r.link, ""))),
        row("SIP Hz", 7, lambda r: f"{r.sip_rate_hz:.1f}"),
        row("SIP age s", 4, lambda r: _sip_age(r, stale_after)),
        row("pose age ms", 6, _pose_age),
        row("dead time ms", 12, lambda r: _finite(r.dead_time, f"{r.dead_time * 1000:.0f}")),
        row("battery V", 4, lambda r: Text(f"{r.battery_v:.1f}", style="bold yellow" if r.battery_v < battery_warn else "")),
        row("motors", 5, lambda r: Text("on" if r.motors_enabled else "off", style="green" if r.motors_enabled else "dim")),
        row("cksum/drop", 11, lambda r: Text(f"{r.checksum_errors}/{r.dropped_bytes}",
                                             style="yellow" if r.checksum_errors else "")),  # errors / bytes
    ]
    return rows


def _signed(value: float, digits: int = 2) -> str:
    """With its sign; a value that rounds to zero is "+0.00", never "-0.00"."""
    return f"{round(value, digits) + 0.0:+.{digits}f}"


def _finite(value: float, text: str) -> Text:
    return Text(text) if math.isfinite(value) else Text("-", style="dim")


def _sip_age(robot: RobotSnapshot, stale_after: float) -> Text:
    age = robot.sip_age_s
    style = "bold red" if age >= stale_after else "yellow" if age >= stale_after / 2 else ""
    return Text(f"{age:.2f}", style=style)


def _pose_age(robot: RobotSnapshot) -> Text:
    """How old the pose of its last command was: a few ms on its own SIP, up to a cycle on a timer ("-": none
    yet, or another laptop's robot)."""
    age = robot.pose_age_s
    if not math.isfinite(age):
        return Text("-", style="dim")
    return Text(f"{age * 1000:.0f}", style="yellow" if age >= POSE_AGE_WARN else "")


def robots_panel(tick: TickSnapshot, width: int, rows: Sequence[Row], height: int | None = None) -> Panel:
    """The rows in blocks of robots that fit `width`; at most `height` lines tall if it is given and hiding
    the wanted-least rows (see `Dashboard`) can make it so."""
    names = [r.name for r in tick.robots]
    shown = list(rows)
    blocks = robot_blocks(names, shown, width)
    hideable = sorted((r for r in rows if r.priority > 0 and not r.warns), key=lambda r: -r.priority)
    for row in hideable:
        if height is None or _panel_height(blocks, shown) <= height:
            break
        shown.remove(row)
        blocks = robot_blocks(names, shown, width)  # a narrower row out: the robots may fit in fewer blocks
    label = max((cell_len(r.label) for r in shown), default=0)
    tables: list[RenderableType] = []
    for block in blocks:
        lines = block_lines([names[i] for i in block], [[row.cells[i] for i in block] for row in shown],
                            [row.label for row in shown], label)
        tables += [Text(""), *lines] if tables else lines
    hidden = len(rows) - len(shown)
    subtitle = f"{hidden} rows hidden: terminal too short" if hidden else None
    return Panel(Group(*tables), title="robots", title_align="left", subtitle=subtitle, subtitle_align="left",
                 expand=False)


def block_lines(names: Sequence[str], cells: Sequence[Sequence[Text]], labels: Sequence[str], label: int) -> list[Text]:
    """One block of robots as a table's lines: the names over a rule, then a line a quantity, its label left in
    `label` columns, each robot's value right-aligned in its column, two spaces between columns. Laid out here
    from the widths already known (`robot_blocks` measured them), not by rich's Table, whose measuring and
    wrapping cost 10-20 ms a frame at 16 robots on the display's thread, holding Python's lock the run loop
    needs on every robot's turn."""
    widths = [max([cell_len(name)] + [row[c].cell_len for row in cells]) for c, name in enumerate(names)]
    header = Text(" " * label)
    for name, w in zip(names, widths, strict=True):
        header.append(" " * (w - cell_len(name) + 2))
        header.append(name, style="bold")
    lines = [header, Text("─" * (label + sum(w + 2 for w in widths)))]
    for text, row in zip(labels, cells, strict=True):
        line = Text(text + " " * (label - cell_len(text)))
        for cell, w in zip(row, widths, strict=True):
            line.append(" " * (w - cell.cell_len + 2))
            line.append_text(cell)
        lines.append(line)
    for line in lines:
        line.no_wrap, line.overflow = True, "crop"
    return lines


def robot_blocks(names: Sequence[str], rows: Sequence[Row], width: int) -> list[range]:
    """The robots split into the fewest blocks of (nearly) equal size whose tables fit `width`."""
    label = max((cell_len(r.label) for r in rows), default=0)
    columns = [max([cell_len(name)] + [r.cells[i].cell_len for r in rows]) for i, name in enumerate(names)]
    for count in range(1, len(names) + 1):
        size = -(-len(names) // count)
        blocks = [range(start, min(start + size, len(names))) for start in range(0, len(names), size)]
        # between two columns the box's divider and a space of padding; the panel's border and padding: 4
        if all(4 + label + sum(columns[i] + 2 for i in block) <= width for block in blocks):
            return blocks
    return [range(i, i + 1) for i in range(len(names))]


def _panel_height(blocks: Sequence[range], rows: Sequence[Row]) -> int:
    """Two border lines; per block its header, the rule under it and the rows; a blank line between blocks."""
    return 2 + len(blocks) * (2 + len(rows)) + len(blocks) - 1


PLAIN_ROBOTS = 4  # robots a plain line lists one by one; a larger team is summed up (`team_summary`)


def plain_line(tick: TickSnapshot) -> str:
    """One line per second for logs and CI: progress, formation, then each robot's pose, speed and link (for more
    than PLAIN_ROBOTS robots, the team summed up: a 16-robot line robot by robot ran to 1500 characters)."""
    many = len(tick.robots) > PLAIN_ROBOTS
    robots = team_summary(tick) if many else " | ".join(
        f"{r.name} ({r.x:+.2f},{r.y:+.2f}) v {r.v:+.2f} w {r.omega:+.2f} sip {r.sip_rate_hz:.0f}Hz {r.link}"
        for r in tick.robots
    )
    line = (
        f"t {tick.t:6.1f}s step {tick.step}/{tick.steps_total} {tick.phase} "
        f"sep {tick.separation:.3f}m err {tick.separation_error * 100:.1f}cm min {tick.min_separation_so_far:.3f}m "
        f"miss {tick.deadline_misses} | {robots}"
    )
    if math.isfinite(tick.true_separation_error):
        drifts = [r for r in tick.robots if math.isfinite(r.drift)]
        if many and drifts:
            worst = max(drifts, key=lambda r: r.drift)
            drift = f"max {worst.name} {worst.drift * 100:.1f}cm"
        else:
            drift = " ".join(f"{r.name} {r.drift * 100:.1f}cm" for r in drifts)
        line += f" | true err {tick.true_separation_error * 100:.1f}cm drift {drift}"
    return line if tick.stop_reason is None else f"{line} | stopped: {tick.stop_reason}"


def team_summary(tick: TickSnapshot) -> str:
    """A team in a few words: how many robots, each link state's count (the robots named where some are not ok), the speed
    range, the largest |e_i|, pose age and SIP age, the lowest SIP rate, with the robot each is of."""
    robots = tick.robots
    states: dict[str, list[str]] = {}
    for r in robots:
        states.setdefault(str(r.link), []).append(r.name)
    links = ", ".join(f"{len(names)} {state}" + ("" if state == str(LinkState.OK) or len(names) == len(robots)
                                                 else f" ({' '.join(names)})") for state, names in states.items())
    aged = [r for r in robots if math.isfinite(r.pose_age_s)]
    worst_e = max(robots, key=lambda r: r.e_norm)
    oldest = max(robots, key=lambda r: r.sip_age_s)
    slowest = min(robots, key=lambda r: r.sip_rate_hz)
    parts = [f"{len(robots)} robots: links {links}",
             f"v {min(r.v for r in robots):+.2f}..{max(r.v for r in robots):+.2f}",
             f"|e_i| max {worst_e.e_norm:.3f}m {worst_e.name}"]
    if aged:
        age = max(aged, key=lambda r: r.pose_age_s)
        parts.append(f"pose age max {age.pose_age_s * 1000:.0f}ms {age.name}")
    parts += [f"sip age max {oldest.sip_age_s:.2f}s {oldest.name}", f"sip min {slowest.sip_rate_hz:.0f}Hz {slowest.name}"]
    return ", ".join(parts)
