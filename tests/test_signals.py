"""SIGINT, SIGTERM and SIGHUP to every command that moves robots, as real processes: `run`, `agent`, `learn`,
`drive` and a script that owns a `FormationEnv`. Each answers every signal alike: the robots stopped on the
wire (VEL 0, RVEL 0, ENABLE 0, then CLOSE, and no motion after), one line on stderr, the shell's code
(130 / 143 / 129), and the records whole.

The robots are emulators in this test process behind real TCP sockets, so their command logs are the wire.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import yaml

from drivers.clock import WallClock
from drivers.sip import Command
from helpers import free_port
from mock_robot.firmware import Firmware
from mock_robot.settings import RobotSettings
from mock_robot.tcp import TcpRobotServer
from wire import STOP, from_the_stop, motion_after_the_stop

ROOT = Path(__file__).resolve().parents[1]
SIGNALS = [(signal.SIGINT, 130, "interrupted (Ctrl-C)"), (signal.SIGTERM, 143, "terminated (SIGTERM)"),
           (signal.SIGHUP, 129, "terminated (SIGHUP)")]
IDS = ["SIGINT", "SIGTERM", "SIGHUP"]


@pytest.fixture
def robots():
    """Two emulated robots over TCP that say they are simulators (serial SIM), as AMRISim's do."""
    servers = [TcpRobotServer(Firmware(RobotSettings(name=f"tcp{i}", serial="SIM"), WallClock())).start()
               for i in range(2)]
    yield servers
    for s in servers:
        s.stop()


def config_on(path: Path, servers, base: str = "p3dx_hil/configs/two_robot_embedded.yaml", **top) -> Path:
    data = yaml.safe_load((ROOT / base).read_text())
    for robot, server in zip(data["robots"], servers, strict=True):
        robot["port"] = server.url
    data.update(top)
    path.write_text(yaml.safe_dump(data))
    return path


def moving(server: TcpRobotServer) -> bool:
    return any(c.arg for _, c in server.firmware.commands(Command.VEL))


def signal_when(proc: subprocess.Popen, ready, sig: int, timeout: float = 60.0) -> str:
    """Send `sig` once `ready()` holds; the process's stderr once it has ended."""
    try:
        deadline = time.monotonic() + timeout
        while not ready():
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the command never got going"
            time.sleep(0.05)
        proc.send_signal(sig)
        try:
            _, stderr = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:  # hung: its threads' stacks (faulthandler, on SIGABRT) say where
            proc.send_signal(signal.SIGABRT)
            _, stderr = proc.communicate(timeout=10)
            raise AssertionError(f"still running 60 s after {signal.Signals(sig).name}:\n{stderr[-8000:]}") from None
    finally:
        if proc.poll() is None:
            proc.kill()
    return stderr


def start(*args: str, cwd: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-X", "faulthandler", *args], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def assert_stopped_on_the_wire(*servers: TcpRobotServer) -> None:
    for server in servers:
        sent = from_the_stop(server.firmware)
        assert sent[:len(STOP)] == STOP and (Command.CLOSE, 1) in sent, sent
        assert not motion_after_the_stop(server.firmware), f"motion after the stop: {sent}"


def assert_one_line(proc: subprocess.Popen, code: int, stderr: str) -> None:
    assert proc.returncode == code, stderr
    assert "Traceback" not in stderr and len(stderr.strip().splitlines()) == 1, stderr


@pytest.mark.parametrize("sig,code,reason", SIGNALS, ids=IDS)
def test_run(tmp_path, robots, sig, code, reason):
    config, out = config_on(tmp_path / "run.yaml", robots), tmp_path / "run"
    proc = start("-m", "p3dx_hil.cli", "run", str(config), "--out", str(out), "--no-plot", cwd=tmp_path)
    ticks = out / "ticks.csv"
    stderr = signal_when(proc, lambda: ticks.exists() and len(ticks.read_text().splitlines()) > 15, sig)
    assert_one_line(proc, code, stderr)
    assert_stopped_on_the_wire(*robots)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["finished"] and summary["stop_reason"] == reason
    assert len(ticks.read_text().splitlines()) - 1 == summary["steps_done"]


@pytest.mark.parametrize("sig,code,reason", SIGNALS, ids=IDS)
def test_drive(tmp_path, robots, sig, code, reason):
    proc = start("-m", "p3dx_hil.cli", "drive", robots[0].url, "--v", "0.2", "--seconds", "60", cwd=tmp_path)
    stderr = signal_when(proc, lambda: moving(robots[0]), sig)
    assert_one_line(proc, code, stderr)
    assert "robot stopped" in stderr
    assert_stopped_on_the_wire(robots[0])


@pytest.mark.parametrize("sig,code,reason", SIGNALS, ids=IDS)
def test_learn(tmp_path, robots, sig, code, reason):
    config = config_on(tmp_path / "learn.yaml", robots, base="configs/learn/two_robot.yaml")
    out = tmp_path / "learning"
    proc = start("-m", "p3dx_hil.cli", "learn", str(config), "--episodes", "5", "--steps", "30", "--out", str(out),
                 cwd=tmp_path)
    second = out / "episodes" / "episode-0002" / "ticks.csv"  # an episode kept, then the signal mid-episode
    stderr = signal_when(proc, lambda: second.exists() and len(second.read_text().splitlines()) > 5, sig)
    assert_one_line(proc, code, stderr)
    assert "--resume" in stderr
    assert_stopped_on_the_wire(*robots)
    cut = json.loads((out / "episodes" / "episode-0002" / "summary.json").read_text())
    assert cut["finished"] and cut["stop_reason"] == reason
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stopped"] == reason and summary["episodes"] == 1
    assert (out / "learned.npz").exists() and json.loads((out / "state.json").read_text())["records"]


@pytest.mark.parametrize("sig,code,reason", SIGNALS, ids=IDS)
def test_a_script_that_owns_the_environment(tmp_path, robots, sig, code, reason):
    # a user's script with no handler of its own: the env's guard stops the robots; SIGTERM and SIGHUP end it
    # with the shell's code and one line; a Ctrl-C is the script's KeyboardInterrupt, its traceback its own
    config, out = config_on(tmp_path / "env.yaml", robots), tmp_path / "env"
    script = tmp_path / "owner.py"
    script.write_text(textwrap.dedent(f"""
        from drivers.clock import WallClock
        from p3dx_hil.learning.env import FormationEnv

        env = FormationEnv({str(config)!r}, steps=100000, clock=WallClock(), run_dir={str(out)!r})
        env.reset(seed=1)
        while True:
            env.step({{a: (0.05, 0.0) for a in env.agents}})
    """))
    proc = start(str(script), cwd=tmp_path)
    ticks = out / "episode-0001" / "ticks.csv"
    stderr = signal_when(proc, lambda: ticks.exists() and len(ticks.read_text().splitlines()) > 10, sig)
    assert_stopped_on_the_wire(*robots)
    if sig == signal.SIGINT:
        assert proc.returncode in (1, 130, -signal.SIGINT) and "KeyboardInterrupt" in stderr, stderr
    else:
        assert_one_line(proc, code, stderr)
    summary = json.loads((out / "episode-0001" / "summary.json").read_text())
    assert summary["finished"] and summary["stop_reason"] == reason



@pytest.mark.parametrize("sig,code,reason", SIGNALS, ids=IDS)
def test_agent(tmp_path, robots, sig, code, reason):
    pytest.importorskip("zenoh")
    data = yaml.safe_load((ROOT / "configs" / "run" / "two_robot_agents.yaml").read_text())
    for robot, server in zip(data["robots"], robots, strict=True):
        robot["port"] = server.url
    data["agents"]["endpoints"] = {name: f"tcp/127.0.0.1:{free_port()}" for name in ("r0", "r1")}
    data["agents"]["key_prefix"] = f"p3dx/test{free_port()}"
    config = tmp_path / "agents.yaml"
    config.write_text(yaml.safe_dump(data))
    procs = {name: start("-m", "p3dx_hil.cli", "agent", str(config), "--robot", name, "--out", str(tmp_path / name),
                         "--no-plot", cwd=tmp_path) for name in ("r0", "r1")}
    try:
        ticks = tmp_path / "r0" / "ticks.csv"
        stderr = signal_when(procs["r0"], lambda: ticks.exists() and len(ticks.read_text().splitlines()) > 15, sig)
        _, other = procs["r1"].communicate(timeout=60)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
    assert_one_line(procs["r0"], code, stderr)
    assert procs["r1"].returncode == 1 and reason in other, other  # the other agent stopped on ours
    assert_stopped_on_the_wire(*robots)
    summary = json.loads((tmp_path / "r0" / "summary.json").read_text())
    assert summary["finished"] and summary["stop_reason"] == reason
