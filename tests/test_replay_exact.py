"""`p3dx-hil replay` of a run's capture lands on the run's own filtered poses, to float rounding, for each kind
of robot a run drives in real time: embedded emulators, emulators over TCP (`p3dx-mock`), and a simulator
(an emulator that says serial "SIM": placed with SIM_SET_POSE, its true pose in SIMSTAT).

Each robot's command follows its own SIP, so between two rows its filter is also predicted to the other
robots' turns; the row's `filter_steps` record every such step, and the replay redoes them."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import pytest
import yaml

from drivers.clock import WallClock
from mock_robot.firmware import Firmware
from mock_robot.settings import RobotSettings
from mock_robot.tcp import TcpRobotServer
from p3dx_hil.cli import main

ROOT = Path(__file__).resolve().parents[1]
EXACT = 1e-9  # m and rad: the same floats through the same code differ by nothing; this is the bar
STEPS = 20  # 2 s of real time a run


def _csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def replay_off_by(run: Path, robot: str, tmp_path: Path, exact: bool = True) -> tuple[float, float, float]:
    """Max |replayed - recorded| of the robot's filtered x, y (m) and theta (rad) over the run's ticks. Replayed
    `exact`ly (by the row's filter steps), each row took the very SIP the run's did; lined up by tick times, a
    SIP that came within the tick's slack of its start may fall on either side (under load, it does)."""
    out = tmp_path / f"{run.name}-{robot}.csv"
    assert main(["replay", str(run / f"{robot}.wire.jsonl"), "--quiet", "--csv", str(out)]) == 0
    ticks, replayed = _csv(run / "ticks.csv"), _csv(out)
    assert len(replayed) == len(ticks) >= STEPS - 1
    off = [0.0, 0.0, 0.0]
    for got, want in zip(replayed, ticks, strict=True):
        seq_off = int(got["seq"]) - int(want[f"{robot}.sip_seq"])  # the SIP the row's estimate took last
        assert seq_off == 0 if exact else abs(seq_off) <= 1
        d = (float(got["f_x"]) - float(want[f"{robot}.x"]), float(got["f_y"]) - float(want[f"{robot}.y"]),
             math.remainder(float(got["f_theta"]) - float(want[f"{robot}.theta"]), math.tau))
        off = [max(o, abs(e)) for o, e in zip(off, d, strict=True)]
    return off[0], off[1], off[2]


def write_config(path: Path, servers: list[TcpRobotServer], **top: object) -> Path:
    config = yaml.safe_load((ROOT / "p3dx_hil" / "configs" / "two_robot_embedded.yaml").read_text())
    for robot, server in zip(config["robots"], servers, strict=True):
        robot["port"] = server.url
    config.update(top)
    path.write_text(yaml.safe_dump(config))
    return path


def tcp_robots(n: int, **settings: object) -> list[TcpRobotServer]:
    return [TcpRobotServer(Firmware(RobotSettings(**{"name": f"tcp{i}", **settings}), WallClock())).start()  # type: ignore[arg-type]
            for i in range(n)]


def test_a_real_time_embedded_run_replays_exactly(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["run", "--capture", "--steps", str(STEPS), "--no-plot", "--out", str(run)]) == 0
    ticks = _csv(run / "ticks.csv")
    # other robots' turns predicted each filter between its SIPs: what the old replay could not know
    assert max(len(r["r0.filter_steps"].split()) for r in ticks[1:]) >= 3
    for robot in ("r0", "r1"):
        assert max(replay_off_by(run, robot, tmp_path)) <= EXACT, robot
    assert "off the recorded filtered poses by at most" in capsys.readouterr().out
    # the same capture without the steps is lined up by its marks and tick times: close, not exact
    for row in ticks:
        for robot in ("r0", "r1"):
            del row[f"{robot}.filter_steps"]
    with open(run / "ticks.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, list(ticks[0]))
        writer.writeheader()
        writer.writerows(ticks)
    assert max(replay_off_by(run, "r0", tmp_path, exact=False)) > 1e-6


@pytest.mark.parametrize("cycle", ["sip", "timer"])
def test_a_run_on_tcp_emulators_replays_exactly(tmp_path, cycle):
    servers = tcp_robots(2)
    try:
        config = write_config(tmp_path / "run.yaml", servers, cycle=cycle)
        run = tmp_path / "run"
        assert main(["run", str(config), "--steps", str(STEPS), "--no-plot", "--out", str(run)]) == 0
    finally:
        for s in servers:
            s.stop()
    for robot in ("r0", "r1"):  # not embedded: captured by default
        assert max(replay_off_by(run, robot, tmp_path)) <= EXACT, robot


def test_a_simulator_run_replays_exactly(tmp_path):
    """The driver anchors a simulator's odometry where SIM_SET_POSE put it (1 mm, 1 degree), not at the
    config's start pose: a start pose off the wire's grid shows whether the replay does the same."""
    servers = tcp_robots(2, serial="SIM")
    try:
        config = write_config(tmp_path / "run.yaml", servers)
        data = yaml.safe_load(config.read_text())
        data["robots"][0]["start_pose"] = [0.0004, 0.0, 0.3]  # 17.19 degrees: the wire carries 17
        data["robots"][1]["start_pose"] = [-1.0, -1.4996, 0.0]
        config.write_text(yaml.safe_dump(data))
        run = tmp_path / "run"
        assert main(["run", str(config), "--steps", str(STEPS), "--no-plot", "--out", str(run)]) == 0
    finally:
        for s in servers:
            s.stop()
    ticks = _csv(run / "ticks.csv")
    assert all(math.isfinite(float(r["r0.true_x"])) for r in ticks[1:])  # a simulator: its truth came
    for robot in ("r0", "r1"):
        assert max(replay_off_by(run, robot, tmp_path)) <= EXACT, robot


@pytest.mark.parametrize("cell, expected", [
    ("4@nope 1.5", "found '4@nope', expected a SIP taken (SEQ@STAMP) or an instant (s)"),
    ("99999@1.5 1.6", "SIP 99999 is not in the capture"),
], ids=["bad-token", "unknown-sip"])
def test_a_bad_filter_step_is_one_line_naming_row_and_column_exit_2(tmp_path, capsys, cell, expected):
    run = tmp_path / "run"
    assert main(["run", "--fast", "--capture", "--steps", "5", "--no-plot", "--out", str(run)]) == 0
    ticks = _csv(run / "ticks.csv")
    ticks[1]["r0.filter_steps"] = cell
    with open(run / "ticks.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, list(ticks[0]))
        writer.writeheader()
        writer.writerows(ticks)
    capsys.readouterr()
    assert main(["replay", str(run / "r0.wire.jsonl"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert f"{run / 'ticks.csv'}: row 2, column 'r0.filter_steps': {expected}" in err
