"""Live telemetry: the terminal dashboard reads at a glance; without a terminal, plain periodic lines."""

from __future__ import annotations

import io
import re
import threading
import time

from rich.console import Console
from test_recording import synthetic_tick

from p3dx_hil.output.telemetry import Telemetry, dashboard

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
    assert re.search(r"\x1b\[1;33mstale", out)  # bold yellow link state
    assert re.search(r"\x1b\[1;31m 0\.70 s", out)  # SIP older than stale_after in bold red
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


def test_the_battery_warns_below_the_configured_level() -> None:
    from p3dx_hil.output.telemetry import robots_table

    tick = synthetic_tick(120)  # batteries read 12.6 V

    def battery_style(warn: float) -> str:
        table = robots_table(tick, battery_warn=warn)
        return str(table.columns[6]._cells[0].style)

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

    from p3dx_hil.output.telemetry import robots_table

    def pose_cell(tick, row: int = 0):
        table = robots_table(tick)
        column = next(c for c in table.columns if c.header == "pose ms")
        return column._cells[row]

    fresh = synthetic_tick(120)  # its robots' last commands came from poses 1 ms old
    assert str(pose_cell(fresh)) == "1" and str(pose_cell(fresh).style) == ""
    old = replace(fresh, robots=tuple(replace(r, pose_age_s=0.048) for r in fresh.robots))
    assert str(pose_cell(old)) == "48" and str(pose_cell(old).style) == "yellow"
    assert str(pose_cell(synthetic_tick(1))) == "-"  # no command yet
