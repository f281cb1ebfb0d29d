"""A formation of `p3dx-hil agent` or `p3dx-hil learn --robot` processes, one robot each, over Zenoh on 127.0.0.1,
their robots emulators in this process behind real TCP sockets (imported as `fleet`: pytest puts this folder on
the path; benchmarks/bench_agents_kill.py puts it there itself).

The robots are in this process so that what a robot received is judged on its own side of the wire: a stop's
instant is when its firmware took the stop's bytes (`stop_received_at`), on the monotonic clock this process also
kills an agent on, never what an agent process says of itself.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from drivers.clock import WallClock
from drivers.sip import Command
from helpers import free_port
from mock_robot.firmware import Firmware
from mock_robot.settings import RobotSettings
from mock_robot.tcp import TcpRobotServer
from p3dx_hil.config.robots import RobotEntry
from wire import STOP, motion_after_the_stop

ROOT = Path(__file__).resolve().parents[1]


def agents_yaml(source: Path, folder: Path, ports: Sequence[str] | None = None, **agents: Any) -> Path:
    """`source` (a run or learn config with an `agents` section) with fresh endpoints (a free port each) and a key
    of its own (no crosstalk with another run on the machine); `ports`: each robot's in turn, the `formation`
    block's robots then listed (a shape gives robot i port P + i, which free ports need not be); `agents`: keys of
    the agents section to set (`start_timeout`, `peer_timeout`)."""
    data = yaml.safe_load(source.read_text())
    robots = robots_of(source, data)
    if ports is not None:
        data.pop("formation", None)
        data["robots"] = [{"name": r.name, "port": port, "start_pose": list(r.start_pose), "offset": list(r.offset),
                           "pinned": r.pinned} for r, port in zip(robots, ports, strict=True)]
    data.setdefault("agents", {}).update(agents, key_prefix=f"p3dx/fleet{free_port()}",
                          endpoints={r.name: f"tcp/127.0.0.1:{free_port()}" for r in robots})
    path = folder / f"{source.stem}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def robots_of(source: Path, data: dict[str, Any]) -> tuple[RobotEntry, ...]:
    """The robots of a run config, or of a learn config (one with a `learning` block), as the loaders give them."""
    from p3dx_hil.cli.options import available_controllers
    from p3dx_hil.config.learn import load_learn_config
    from p3dx_hil.config.run import load_run_config

    if "learning" in data:
        return load_learn_config(source, available_controllers()).run.robots
    return load_run_config(source, available_controllers()).robots


def emulators(n: int, simulator: bool = False) -> list[TcpRobotServer]:
    """`n` emulated P3-DXs on the wall clock, each on a free TCP port of 127.0.0.1; `simulator`: each saying it is
    one, as AMRISim's robots do (serial SIM: a learning session places them by SIM_SET_POSE)."""
    settings = [RobotSettings(name=f"tcp{i}", **({"serial": "SIM"} if simulator else {})) for i in range(n)]
    return [TcpRobotServer(Firmware(s, WallClock())).start() for s in settings]


def stop_received_at(firmware: Firmware, since: float) -> float | None:
    """When the robot took the host's stop (VEL 0, RVEL 0, ENABLE 0 in a row: its first packet), from `since`
    on, by its own log; None if none came."""
    log = firmware.commands(since=since)
    names = [(c.command, c.arg) for _, c in log]
    return next((log[i][0] for i in range(len(log)) if names[i:i + len(STOP)] == STOP), None)


def stops_after_a_kill(names: Sequence[str], servers: Sequence[TcpRobotServer], victim: str,
                       killed: float) -> dict[str, float]:
    """Seconds from the kill to each other robot's stop, by its own firmware's log; each must have taken one and
    been sent no motion after it."""
    late = {}
    for name, server in zip(names, servers, strict=True):
        if name == victim:
            continue
        at = stop_received_at(server.firmware, killed)
        assert at is not None, f"{name}'s robot took no stop"
        assert not motion_after_the_stop(server.firmware), name
        late[name] = at - killed
    return late


def moving_after(firmware: Firmware, since: float) -> bool:
    """Whether a non-zero VEL or RVEL came after `since`."""
    return any(c.command in (Command.VEL, Command.RVEL) and c.arg for _, c in firmware.commands(since=since))


@dataclass
class Fleet:
    """One process per robot of the config at `path`: `p3dx-hil agent` (`command="agent"`) or `p3dx-hil learn`,
    each with `--robot NAME --out folder/NAME` and `args`."""

    path: Path
    names: Sequence[str]
    folder: Path
    command: str = "agent"
    args: Sequence[str] = ()
    procs: dict[str, subprocess.Popen[str]] = field(default_factory=dict)
    said: dict[str, tuple[int, str, str]] = field(default_factory=dict)  # (exit code, stdout, stderr) of each ended

    def start(self) -> Fleet:
        env = {**os.environ, "MPLBACKEND": "Agg"}
        extra = ["--no-plot"] if self.command == "agent" else []
        for name in self.names:
            self.procs[name] = subprocess.Popen(
                [sys.executable, "-m", "p3dx_hil.cli", self.command, str(self.path), "--robot", name,
                 "--out", str(self.out(name)), *extra, *self.args],
                cwd=self.folder, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        return self

    def out(self, name: str) -> Path:
        return self.folder / name

    def ticks(self, name: str, run: str = "") -> int:
        """Rows so far of the ticks.csv of `name`'s run folder (`run`: a learner's episode's, under its folder:
        `episodes/episode-0003`); 0 before it has one."""
        path = self.out(name) / run / "ticks.csv"
        return max(len(path.read_text().splitlines()) - 1, 0) if path.exists() else 0

    def wait_for_ticks(self, name: str, rows: int, timeout: float, run: str = "") -> None:
        """Until `name`'s agent has recorded `rows` ticks (of `run`: the team is past its start barrier and driving)."""
        deadline = time.monotonic() + timeout
        while self.ticks(name, run) < rows:
            dead = {n: p.returncode for n, p in self.procs.items() if p.poll() is not None}
            if dead or time.monotonic() > deadline:
                said = {n: (code, err.strip().splitlines()[-2:]) for n, (code, _, err) in self.stop(10.0).items()}
                raise RuntimeError(f"{name} did not record {rows} ticks within {timeout:g} s (ended: {dead}): {said}")
            time.sleep(0.02)

    def kill(self, name: str, how: signal.Signals = signal.SIGKILL) -> float:
        """SIGKILL `name`'s process (no handler runs, nothing it says; SIGSTOP: it hangs, its sockets open); the
        monotonic time just before."""
        at = time.monotonic()
        self.procs[name].send_signal(how)
        return at

    def wait(self, timeout: float) -> dict[str, tuple[int, str, str]]:
        """Every process's (exit code, stdout, stderr), each given what is left of `timeout`
        (`subprocess.TimeoutExpired` past it)."""
        deadline = time.monotonic() + timeout
        for name, proc in self.procs.items():
            if name not in self.said:
                out, err = proc.communicate(timeout=max(deadline - time.monotonic(), 1.0))
                self.said[name] = (proc.returncode, out, err)
        return dict(self.said)

    def stop(self, timeout: float) -> dict[str, tuple[int, str, str]]:
        """End every process still running (SIGTERM: its robot stopped as on any signal; SIGCONT after it, so that
        a frozen one takes it too), SIGKILL those still running after `timeout`; then what each said."""
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                proc.send_signal(signal.SIGCONT)
        try:
            return self.wait(timeout)
        except subprocess.TimeoutExpired:
            for name, proc in self.procs.items():
                if name not in self.said:
                    proc.kill()
                    out, err = proc.communicate()
                    self.said[name] = (proc.returncode, out, err)
            return dict(self.said)
