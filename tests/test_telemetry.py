"""Live telemetry: the terminal dashboard reads at a glance; without a terminal, plain periodic lines."""

from __future__ import annotations

import io
import re
import threading
import time

from rich.console import Console
from rich.text import Text
from test_recording import synthetic_tick

from p3dx_hil.output.telemetry import Telemetry, dashboard, robot_rows

ANSI = re.compile(r"\x1b\[[0-9;]*m")


def terminal(width: int = 160) -> Console:
    return Console(file=io.StringIO(), force_terminal=True, width=width, color_system="standard")


def rendered(tick, width: int = 160) -> str:
    console = terminal(width)
    console.print(dashboard(tick))
    return console.file.getvalue()


def test_dashboard_shows_robots_step_and_formation() -> None:
    text = ANSI.sub("", rendered(synthetic_tick(120, error=0.05)))
    assert "r0" in text and "r1" in text
    assert "step 120/500" in text and "phase straight" in text
    assert "1.050 m" in text  # separation
    assert "5.0 cm" in text  # its error
    assert "+0.10/+0.10" in text  # commanded / measured v
    assert "12.6" in text and "on" in text and "10.0" in text  # battery, motors, SIP rate
    assert "stopped" not in text


def test_stale_link_and_old_sip_are_highlighted() -> None:
    out = rendered(synthetic_tick(120, link="stale", sip_age_s=0.7))
    assert re.search(r"\x1b\[1;33m *stale\x1b", out)  # bold yellow link state
    assert re.search(r"\x1b\[1;31m *0\.70\x1b", out)  # SIP older than stale_after in bold red
    healthy = rendered(synthetic_tick(120))
    assert "stale" not in healthy and "\x1b[1;31m" not in healthy


def test_stop_reason_is_shown_when_the_run_ends() -> None:
    text = ANSI.sub("", rendered(synthetic_tick(500, stop_reason="robots closer than 0.40 m")))
    assert "stopped" in text and "robots closer than 0.40 m" in text and "step 500/500" in text


def test_narrow_terminal_still_names_every_robot() -> None:
    text = ANSI.sub("", rendered(synthetic_tick(3), width=80))
    assert "r0" in text and "r1" in text and "step 3/500" in text


def test_terminal_mode_renders_live_without_blocking_the_loop() -> None:
    console = terminal()
    telemetry = Telemetry(console)
    for step in range(1, 30):
        telemetry.on_tick(synthetic_tick(step))  # only stores: returns at once
    assert telemetry.latest is not None and telemetry.latest.step == 29
    telemetry.close(synthetic_tick(30, stop_reason="steps done"))
    telemetry.close()
    text = ANSI.sub("", console.file.getvalue())
    assert "step 30/500" in text and "steps done" in text
    # Live stopped: rich signals its refresh thread and does not join it, so give it a moment to end
    deadline = time.monotonic() + 5.0
    while any("refresh" in type(t).__name__.lower() for t in threading.enumerate()):
        assert time.monotonic() < deadline, "the refresh thread is still running"
        time.sleep(0.01)


def test_plain_mode_prints_one_line_per_second_and_the_final_one() -> None:
    console = Console(file=io.StringIO(), width=80)
    assert not console.is_terminal
    with Telemetry(console) as telemetry:
        for step in range(1, 36):
            telemetry.on_tick(synthetic_tick(step))
        telemetry.close(synthetic_tick(35, stop_reason="steps done"))
    lines = console.file.getvalue().splitlines()
    assert [line.split()[3] for line in lines] == ["1/500", "10/500", "20/500", "30/500", "35/500"]
    assert "\x1b[" not in console.file.getvalue()
    assert lines[-1].endswith("stopped: steps done")
    assert "r1 (+0.35,-1.02)" in lines[-1] and "sep 1.020m" in lines[-1]


def cell(tick, label: str, robot: int = 0, **limits) -> Text:
    """The dashboard's cell of one quantity (a row) for one robot (a column)."""
    return next(row for row in robot_rows(tick, **limits) if row.label == label).cells[robot]


def test_the_battery_warns_below_the_configured_level() -> None:
    tick = synthetic_tick(120)  # batteries read 12.6 V

    def battery_style(warn: float) -> str:
        return str(cell(tick, "battery V", battery_warn=warn).style)

    assert battery_style(12.0) == "" and battery_style(13.0) == "bold yellow"


def test_the_dashboard_warns_at_the_run_configs_safety_distance_by_default() -> None:
    from dataclasses import replace

    from p3dx_hil.config.run import default_config

    safety = default_config().safety_distance  # 0.6 m
    tick = replace(synthetic_tick(120), min_separation_so_far=safety - 0.1)  # closer than it: bold red
    assert re.search(rf"\x1b\[1;31m{safety - 0.1:.3f} m", rendered(tick))
    assert "\x1b[1;31m" not in rendered(replace(tick, min_separation_so_far=safety + 0.1))


def test_the_pose_age_of_each_command_shows_in_ms_and_an_old_one_warns() -> None:
    from dataclasses import replace

    fresh = synthetic_tick(120)  # its robots' last commands came from poses 1 ms old
    assert str(cell(fresh, "pose age ms")) == "1" and str(cell(fresh, "pose age ms").style) == ""
    old = replace(fresh, robots=tuple(replace(r, pose_age_s=0.048) for r in fresh.robots))
    assert str(cell(old, "pose age ms")) == "48" and str(cell(old, "pose age ms").style) == "yellow"
    assert str(cell(synthetic_tick(1), "pose age ms")) == "-"  # no command yet


def team_tick(robots: int, *, link: str = "ok", stop_reason: str | None = None):
    """A tick of `robots` robots spread over the field, with negative poses and speeds; all but the last are
    simulators (a true pose, a drift), the last a peer's real robot (no truth, no pose age of ours)."""
    import math
    from dataclasses import replace

    from p3dx_hil.core.snapshot import RobotSnapshot

    def robot(i: int) -> RobotSnapshot:
        simulator = i < robots - 1
        return RobotSnapshot(
            name=f"r{i}", x=-3.27 + 1.5 * i, y=1.04 - 0.9 * i, theta=math.radians(-170 + 50 * i),
            v=0.31 - 0.05 * i, omega=-0.42 + 0.1 * i, v_cmd=0.3 - 0.05 * i, omega_cmd=-0.4 + 0.1 * i,
            battery_v=12.3 - 0.2 * i, motors_enabled=i != 1, sip_rate_hz=10.0 - 0.1 * i, sips_received=1200,
            checksum_errors=i, dropped_bytes=17 * i, sip_age_s=0.04 + 0.01 * i, e_norm=0.012 * (i + 1),
            dead_time=0.1, link=link if i == 1 else "ok", pose_age_s=0.002 * (i + 1) if simulator else math.nan,
            true_x=-3.257 + 1.5 * i if simulator else math.nan, true_y=1.019 - 0.9 * i if simulator else math.nan,
            true_theta=math.radians(-171 + 50 * i) if simulator else math.nan,
            drift=0.025 if simulator else math.nan,
        )

    return replace(synthetic_tick(120, error=0.05, stop_reason=stop_reason), robots=tuple(robot(i) for i in range(robots)),
                   true_separation=1.031, true_separation_error=0.031)


def laid_out(tick, width: int, height: int | None = None) -> list[str]:
    """The dashboard as a `width`-column terminal shows it (as tall as `height` would be the live display)."""
    console = Console(width=width, height=height or 25, record=True, file=io.StringIO())
    console.print(dashboard(tick, fit_height=height is not None))
    return console.export_text().splitlines()


def assert_whole(lines: list[str], tick, width: int, hidden: tuple[str, ...] = ()) -> None:
    """No cell truncated or wrapped: every line fits; each quantity's line(s) hold every robot's value whole
    and in robot order (several lines when the robots come in blocks)."""
    from rich.cells import cell_len

    text = "\n".join(lines)
    assert "…" not in text
    assert all(cell_len(line) <= width for line in lines), max(lines, key=cell_len)
    for label, cells in [("", [r.name for r in tick.robots])] + [
        (row.label, [c.plain for c in row.cells]) for row in robot_rows(tick) if row.label not in hidden
    ]:
        own = " ".join(line for line in lines if re.match(rf"│ {re.escape(label)} +[^ ]", line))
        assert own, f"no line for {label!r}"
        at = 0
        for value in cells:
            found = own.find(f" {value} ", at)
            assert found >= 0, f"{label!r}: {value!r} not whole after column {at} of {own!r}"
            at = found + len(value) + 1
    for row in robot_rows(tick):
        assert (row.label in hidden) == (not any(line.startswith(f"│ {row.label} ") for line in lines)), row.label


def test_every_cell_is_whole_at_80_100_and_120_columns_for_2_and_4_robots() -> None:
    for robots in (2, 4):
        tick = team_tick(robots, link="reconnecting", stop_reason="robots closer than 0.40 m")
        for width in (80, 100, 120):
            lines = laid_out(tick, width)
            assert_whole(lines, tick, width)
            text = "\n".join(lines)
            # the values put in, written out here: poses, commanded/measured speeds, the truth, a peer's "-"
            x_line = next(line for line in lines if line.startswith("│ x m "))
            assert x_line.split()[3:5] == ["-3.27", "-1.77"]
            v_line = next(line for line in lines if line.startswith("│ v cmd/meas "))
            assert "+0.30/+0.31" in v_line and "+0.25/+0.26" in v_line
            true_x = next(line for line in lines if line.startswith("│ true x m "))
            assert true_x.split()[4] == "-3.26" and true_x.split()[-2] == "-"  # the peer's robot: no truth
            assert "reconnecting" in text and "step 120/500" in text and "phase straight" in text
            assert "1.050 m" in text and "5.0 cm" in text and "3.1 cm" in text and "deadline misses" in text
            assert "stopped robots closer than 0.40 m" in text


def test_eight_robots_fit_one_block_at_120_columns_and_two_at_80() -> None:
    tick = team_tick(8)
    wide = laid_out(tick, 120)
    assert_whole(wide, tick, 120)  # and no row dropped: every quantity's line is there
    assert robot_headers(wide) == [[f"r{i}" for i in range(8)]]  # all eight side by side
    narrow = laid_out(tick, 80)
    assert_whole(narrow, tick, 80)
    assert robot_headers(narrow) == [["r0", "r1", "r2", "r3"], ["r4", "r5", "r6", "r7"]]


def robot_headers(lines: list[str]) -> list[list[str]]:
    """The robots' names above each block of columns."""
    return [line.split()[1:-1] for line in lines if re.match(r"│ +r\d", line)]


def test_a_short_live_terminal_hides_the_least_wanted_rows_never_a_warning() -> None:
    tick = team_tick(4)  # r1..r3 have checksum errors: that row warns and stays
    lines = laid_out(tick, 100, height=24)
    assert len(lines) <= 24
    hidden = ("true θ °", "true x m", "true y m", "drift cm", "dead time ms")
    assert_whole(lines, tick, 100, hidden=hidden)
    assert "5 rows hidden: terminal too short" in lines[-1]
    tall = laid_out(tick, 100, height=60)
    assert_whole(tall, tick, 100) and "hidden" not in "\n".join(tall)
    assert_whole(laid_out(tick, 100), tick, 100)  # not the live display: everything, however tall


def test_sixteen_robots_read_whole_in_blocks_at_80_and_120_columns() -> None:
    """A 16-robot formation: every robot and quantity whole, in two blocks of eight at 120 columns and four of
    four at 80; on a 24-line live terminal the wanted-least rows go, never the link state nor a warning."""
    tick = team_tick(16)
    wide = laid_out(tick, 120)
    assert_whole(wide, tick, 120)
    assert robot_headers(wide) == [[f"r{i}" for i in range(k, k + 8)] for k in (0, 8)]
    narrow = laid_out(tick, 80)
    assert_whole(narrow, tick, 80)
    assert robot_headers(narrow) == [[f"r{i}" for i in range(k, k + 4)] for k in (0, 4, 8, 12)]
    short = laid_out(tick, 80, height=24)
    assert len(short) <= 24 and robot_headers(short) and any(line.startswith("│ link ") for line in short)
    assert any(line.startswith("│ pose age ms ") for line in short)  # some of it yellow: it stays
    assert "rows hidden: terminal too short" in short[-1]


def test_a_plain_line_sums_up_a_large_team_and_names_its_robots_in_trouble() -> None:
    from dataclasses import replace

    from p3dx_hil.output.telemetry import plain_line

    tick = team_tick(16, link="stale")  # r1 stale; r15 a peer's robot: no pose age of ours
    line = plain_line(tick)
    assert len(line) < 400 and "r7 (" not in line  # not robot by robot
    assert "16 robots: links 15 ok, 1 stale (r1)" in line
    assert "|e_i| max 0.192m r15" in line and "pose age max 30ms r14" in line and "sip min 8Hz r15" in line
    assert "drift max" in line
    done = replace(tick, robots=tuple(replace(r, link="closed") for r in tick.robots), stop_reason="completed")
    assert "links 16 closed," in plain_line(done) and plain_line(done).endswith("stopped: completed")
    assert "r1 (" in plain_line(team_tick(4))  # a small team still robot by robot


def test_plain_lines_to_an_output_nobody_reads_never_hold_the_loop_and_say_what_they_dropped() -> None:
    """A pipe whose reader stopped (a `less` paused at a page): once its buffer is full, the writer thread waits;
    the loop's `on_tick` never does, lines past the backlog are dropped and the next line written counts them."""
    import os
    import re

    from p3dx_hil.output.telemetry import PLAIN_BACKLOG

    read_end, write_end = os.pipe()
    console = Console(file=open(write_end, "w"), width=200, force_terminal=False)  # noqa: SIM115 (closed below)
    telemetry = Telemetry(console)
    ticks = 20_000  # a line a second of run time: 2000 lines, far more than the pipe holds
    done = threading.Event()

    def loop() -> None:
        for step in range(1, ticks + 1):
            telemetry.on_tick(synthetic_tick(step, steps_total=ticks + 1))
        done.set()

    threading.Thread(target=loop, daemon=True).start()
    assert done.wait(60), "on_tick blocked behind an output nobody reads"
    out: list[bytes] = []
    reader = threading.Thread(target=lambda: out.extend(iter(lambda: os.read(read_end, 65536), b"")), daemon=True)
    reader.start()  # the reader comes back
    telemetry.close(synthetic_tick(ticks + 1, steps_total=ticks + 1, stop_reason="steps done"))
    console.file.close()
    reader.join(10)
    os.close(read_end)
    lines = b"".join(out).decode().splitlines()
    said = [int(m.group(1)) for line in lines if (m := re.match(r"\((\d+) lines not shown: the output was not read\)", line))]
    assert said and sum(said) > 0
    assert len(lines) + sum(said) == 1 + ticks // 10 + 1  # every line (t 0.1 s, each second, the final) written or counted
    assert len(lines) < ticks // 10 - PLAIN_BACKLOG  # the pipe held some, the backlog some: the rest dropped
    assert lines[-1].endswith("stopped: steps done")
