"""The live dashboard in its own process: drawn there, never by the run's process, and never holding the run up.

Real processes, a real pipe and a real pty: `DisplayProcess` starts `python -m p3dx_hil.output` as `run` does.
"""

from __future__ import annotations

import os
import pty
import re
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
from test_recording import synthetic_tick

from p3dx_hil.output import display as display_module
from p3dx_hil.output import telemetry as telemetry_module
from p3dx_hil.output.display import DisplayProcess

ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")
ROOT = Path(__file__).resolve().parents[1]


def drawn(path: Path) -> str:
    return ANSI.sub("", path.read_text(encoding="utf-8", errors="replace"))


def alive(pid: int) -> bool:
    """Whether the process runs (a zombie waiting for its reaper does not)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def read_to_end(main: int) -> bytes:
    """All a pty's programs wrote to it, until the last of them is gone (then reading is EIO); closes it."""
    out = b""
    while True:
        try:
            chunk = os.read(main, 65536)
        except OSError:
            break
        if not chunk:
            break
        out += chunk
    os.close(main)
    return out


def test_the_display_process_draws_the_ticks_and_the_lines_printed_meanwhile_above_them(tmp_path, monkeypatch) -> None:
    def no_frame_here(*_args, **_kwargs):
        raise AssertionError("the run's process drew a frame")

    monkeypatch.setattr(telemetry_module, "dashboard", no_frame_here)  # this process must not render one
    monkeypatch.setattr(telemetry_module.Dashboard, "__rich_console__", no_frame_here)
    screen = tmp_path / "screen"
    display = DisplayProcess(output=str(screen), size=(100, 60))
    for step in range(1, 21):
        display.on_tick(synthetic_tick(step))
        if step == 10:
            display.print_above("a line printed by the run\n")
        time.sleep(0.02)
    display.close(synthetic_tick(21, stop_reason="steps done"))
    assert display.process.returncode == 0
    text = drawn(screen)
    assert "step 21/500" in text and "stopped steps done" in text  # the final frame
    assert text.count("a line printed by the run") == 1
    assert text.index("a line printed by the run") < text.rindex("step 21/500")  # above the frame after it
    display.close()  # twice: nothing more


def test_what_the_run_prints_while_the_dashboard_is_live_goes_above_it_and_back_after(tmp_path) -> None:
    """With no `output` the display draws on this process's stdout and takes over sys.stdout and sys.stderr."""
    script = textwrap.dedent("""
        import sys
        sys.path.insert(0, "tests")
        from test_recording import synthetic_tick
        from p3dx_hil.output.display import DisplayProcess
        display = DisplayProcess()
        display.on_tick(synthetic_tick(1))
        print("printed while live")
        print("an error while live", file=sys.stderr)
        display.close(synthetic_tick(2, stop_reason="steps done"))
        print("printed after")
    """)
    main, secondary = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=ROOT, stdin=secondary, stdout=secondary,
                            stderr=secondary, env={**os.environ, "COLUMNS": "100", "LINES": "60"})
    os.close(secondary)
    out = read_to_end(main)
    assert proc.wait(10) == 0
    text = ANSI.sub("", out.decode(errors="replace"))
    assert text.count("printed while live") == 1 and text.count("an error while live") == 1
    assert text.index("an error while live") < text.rindex("step 2/500") < text.index("printed after")
    assert "stopped steps done" in text


def test_a_frozen_display_never_blocks_the_run_and_is_killed_at_close(tmp_path) -> None:
    """Ctrl-S on the terminal stops the display's writes: the pipe fills, the hand-over thread waits, the loop
    never does."""
    display = DisplayProcess(output=os.devnull, size=(120, 40), close_timeout=1.0)
    os.kill(display.process.pid, signal.SIGSTOP)
    try:
        for _ in range(40):  # more than the pipe holds: the hand-over thread blocks in its write
            display.print_above("x" * 8000 + "\n")
        done = threading.Event()

        def run_ticks() -> None:
            for step in range(1, 2001):
                display.on_tick(synthetic_tick(step))
            done.set()

        threading.Thread(target=run_ticks, daemon=True).start()
        assert done.wait(30), "on_tick blocked behind a frozen display"
        started = time.monotonic()
        display.close(synthetic_tick(2001, stop_reason="steps done"))
        assert time.monotonic() - started < 10
        assert display.process.returncode == -signal.SIGKILL
    finally:
        if display.process.returncode is None:
            display.process.kill()
    assert not isinstance(sys.stdout, display_module._Above)


def test_a_dead_display_leaves_the_run_going_and_says_so_once(tmp_path, capfd) -> None:
    display = DisplayProcess(output=os.devnull, size=(100, 40))
    display.on_tick(synthetic_tick(1))
    display.process.kill()
    display.process.wait()
    for step in range(2, 200):
        display.on_tick(synthetic_tick(step))  # nothing raised
        display.print_above(f"line {step}\n")
    display.close(synthetic_tick(200))
    lines = [line for line in capfd.readouterr().err.splitlines() if "dashboard" in line]
    assert lines == [f"p3dx-hil: the dashboard's process ended early (exit {-signal.SIGKILL}); the run's records are whole"]


def test_ctrl_c_is_the_runs_and_the_display_draws_the_final_tick_after_it(tmp_path) -> None:
    screen = tmp_path / "screen"
    display = DisplayProcess(output=str(screen), size=(100, 60))
    display.on_tick(synthetic_tick(1))
    time.sleep(1.0)  # past its imports
    for sig in (signal.SIGINT, signal.SIGTERM):  # a terminal's Ctrl-C and a `kill` reach the whole group
        os.kill(display.process.pid, sig)
    time.sleep(0.2)
    assert display.process.poll() is None
    display.close(synthetic_tick(2, stop_reason="interrupted (SIGINT)"))
    assert display.process.returncode == 0
    assert "stopped interrupted (SIGINT)" in drawn(screen)
    assert "Traceback" not in drawn(screen)


def test_the_display_process_ends_with_the_run_s_even_after_a_sigkill(tmp_path) -> None:
    script = textwrap.dedent("""
        import os, signal, sys, time
        sys.path.insert(0, "tests")
        from test_recording import synthetic_tick
        from p3dx_hil.output.display import DisplayProcess
        display = DisplayProcess(output=os.devnull, size=(100, 40))
        display.on_tick(synthetic_tick(1))
        print(display.process.pid, flush=True)
        time.sleep(0.5)
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    run = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert run.returncode == -signal.SIGKILL
    pid = int(run.stdout.split()[0])
    deadline = time.monotonic() + 10
    while alive(pid):
        assert time.monotonic() < deadline, "the display process outlived the run's"
        time.sleep(0.05)


@pytest.mark.parametrize("width", [80, 120])
def test_run_on_a_terminal_shows_the_dashboard_then_its_lines(tmp_path, width) -> None:
    """`p3dx-hil run` in a pty: the final frame, drawn by the display process, before the run's last lines."""
    main, secondary = pty.openpty()
    out_dir = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "p3dx_hil.cli", "run", "--fast", "--steps", "30", "--no-plot",
                             "--out", str(out_dir)], cwd=tmp_path, stdin=secondary, stdout=secondary,
                            stderr=secondary, env={**os.environ, "COLUMNS": str(width), "LINES": "60"})
    os.close(secondary)
    out = read_to_end(main)
    assert proc.wait(60) == 0
    text = ANSI.sub("", out.decode(errors="replace"))
    assert "step 30/30" in text and "robots" in text and "stopped completed" in text
    assert text.rindex("stopped completed") < text.index(f"run folder: {out_dir}")
    assert "Traceback" not in text
