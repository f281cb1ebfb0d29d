"""Raw wire capture and `p3dx-hil replay`: a real AMRISim session decodes to the odometry it gave then,
and a capture made by a run replays to that run's own ticks.csv."""

from __future__ import annotations

import csv
import json
import math
import shutil
from pathlib import Path

import pytest

from drivers.capture import R2H, RUN_START, WireCapture, capturing, read_capture
from drivers.clock import WallClock
from drivers.errors import InputError
from drivers.link import open_link
from drivers.replay import replay_sips
from drivers.robot import P3dx
from drivers.sip import Command, PacketReader
from mock_robot.firmware import Firmware
from mock_robot.pty import PtyRobot
from mock_robot.settings import RobotSettings
from mock_robot.tcp import TcpRobotServer
from p3dx_hil.cli import main

AMRISIM = Path(__file__).parent / "data" / "amrisim"


def _csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_amrisim_capture_replays_to_the_odometry_recorded_with_it():
    replay = replay_sips(read_capture(AMRISIM / "step_profile.wire.jsonl"))
    assert replay.identity.name == "AMRISim" and replay.config.serial == "SIM" and len(replay.sips) == 500
    by_seq = {s.seq: s.odometry for s in replay.sips}
    rows = _csv(AMRISIM / "step_profile.csv")
    assert len(rows) == 498
    moved = 0
    for row in rows:
        odo = by_seq[int(row["seq"])]
        for field in ("x", "y", "theta", "v", "omega"):
            assert getattr(odo, field) == pytest.approx(float(row[field]), abs=5.1e-5), (row["seq"], field)  # 4 decimals
        moved += odo.x != 0.0
    assert moved > 400 and math.hypot(odo.x, odo.y) > 3.0  # the profile drives ~3 m: not a trivial match


def test_replay_cli_prints_what_the_run_saw_and_plots(tmp_path, capsys):
    out_csv, png = tmp_path / "r.csv", tmp_path / "r.png"
    assert main(["replay", str(AMRISIM / "step_profile.wire.jsonl"), "--csv", str(out_csv), "--plot", str(png)]) == 0
    out, err = capsys.readouterr()
    assert len(out.splitlines()) == 501  # header + one row a SIP
    assert "AMRISim (p3dx), 500 SIPs at 10.0 Hz, 0 bad checksums" in err
    rows = _csv(out_csv)
    assert float(rows[-1]["x"]) == pytest.approx(0.464, abs=1e-3) and png.stat().st_size > 10_000


def test_a_runs_capture_replays_to_its_own_ticks(tmp_path):
    run = tmp_path / "run"
    assert main(["run", "--fast", "--capture", "--steps", "80", "--no-plot", "--out", str(run)]) == 0
    ticks = _csv(run / "ticks.csv")
    for robot in ("r0", "r1"):
        capture = read_capture(run / f"{robot}.wire.jsonl")
        assert capture.header["robot"] == robot and RUN_START in capture.marks
        assert main(["replay", str(run / f"{robot}.wire.jsonl"), "--quiet", "--csv", str(tmp_path / f"{robot}.csv")]) == 0
        replayed = _csv(tmp_path / f"{robot}.csv")
        assert len(replayed) == len(ticks) == 80
        for got, want in zip(replayed, ticks, strict=True):
            assert float(got["t"]) == pytest.approx(float(want["t"]), abs=1e-9)
            for ours, theirs in (("f_x", "x"), ("f_y", "y"), ("f_theta", "theta"), ("f_v", "v"), ("f_omega", "omega"),
                                 ("true_x", "true_x"), ("true_y", "true_y")):
                assert float(got[ours]) == pytest.approx(float(want[f"{robot}.{theirs}"]), abs=1e-9), (robot, ours)
    assert float(ticks[-1]["r0.x"]) > 0.5  # the robots drove


def test_capture_over_tcp_has_both_directions_and_is_readable_while_open(tmp_path):
    firmware = Firmware(RobotSettings(name="AMRISim", serial="SIM"))
    path = tmp_path / "r0.wire.jsonl"
    with TcpRobotServer(firmware) as server:
        capture = WireCapture(path, WallClock(), robot="r0", url=server.url)
        robot = P3dx(server.url, opener=capturing(open_link, capture), start_pose=(1.0, 2.0, 0.0))
        robot.connect()
        robot.wait_sample()
        live = read_capture(path)  # the file is flushed chunk by chunk: a crash now would leave this
        robot.close()
        capture.close()
    sent = b"".join(c.data for c in live.chunks if c.direction != R2H)
    commands = [p.id for p in PacketReader().feed(sent)]
    assert commands[:3] == [0, 1, 2] and Command.SIM_SET_POSE in commands and Command.SIM_STAT in commands
    assert any(c.direction == R2H for c in live.chunks) and live.header["url"].startswith("socket://127.0.0.1:")


def test_capture_of_a_pty_link_is_still_a_serial_link(tmp_path):
    """The wrapper is asked as the link it wraps: on a pty the driver still writes WMS2 and may set baud."""
    firmware = Firmware(RobotSettings())
    capture = WireCapture(tmp_path / "pty.wire.jsonl", WallClock())
    with PtyRobot(firmware) as server:
        robot = P3dx(server.path, opener=capturing(open_link, capture))
        robot.connect()
        robot.close()
    capture.close()
    first = read_capture(tmp_path / "pty.wire.jsonl").chunks[0]
    assert first.direction == "h2r" and first.data == b"WMS2\r"


@pytest.mark.parametrize(
    "text, expected",
    [
        ('{"t": 0.1, "dir": "r2h", "hex": "fafb03000000"}\nnot json\n', ":2: not JSON"),
        ('{"t": 0.1, "dir": "sideways", "hex": "00"}\n', ':1: "dir" must be "h2r" or "r2h", found \'sideways\''),
        ('{"t": 0.1, "dir": "r2h", "hex": "zz"}\n', ':1: "hex" is not hexadecimal bytes'),
        ('{"t": "soon", "dir": "r2h", "hex": "00"}\n', ':1: "t" must be a number of seconds'),
        ('\n', ": no captured bytes"),
    ],
    ids=["not-json", "bad-dir", "bad-hex", "bad-t", "empty"],
)
def test_bad_capture_is_one_line_exit_2(tmp_path, capsys, text, expected):
    path = tmp_path / "bad.wire.jsonl"
    path.write_text(text)
    assert main(["replay", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"{path}{expected}" in err and "Traceback" not in err


def test_binary_capture_names_the_byte_offset(tmp_path):
    path = tmp_path / "bin.wire.jsonl"
    path.write_bytes(b'{"t": 0}\n\xff\xfe')
    with pytest.raises(InputError, match="byte offset 9"):
        read_capture(path)


def test_capture_in_a_folder_without_its_config_replays_per_sip(tmp_path):
    shutil.copy(AMRISIM / "step_profile.wire.jsonl", tmp_path / "r0.wire.jsonl")
    (tmp_path / "ticks.csv").write_text("t\n0.0\n")  # ticks but no marks: SIP rows
    assert main(["replay", str(tmp_path / "r0.wire.jsonl"), "--quiet", "--csv", str(tmp_path / "o.csv")]) == 0
    assert len(_csv(tmp_path / "o.csv")) == 500
    assert json.loads((tmp_path / "r0.wire.jsonl").read_text().splitlines()[0])["dir"] == "h2r"


class FullDisk:
    closed = False

    def write(self, text):
        raise OSError(28, "No space left on device")

    def flush(self):
        pass

    def close(self):
        pass


def test_a_failing_capture_never_keeps_the_stop_from_the_robot(tmp_path):
    """Safety first: a full disk ends the capture with a warning, and CLOSE still reaches the robot."""
    firmware = Firmware(RobotSettings())
    capture = WireCapture(tmp_path / "r0.wire.jsonl", WallClock())
    with TcpRobotServer(firmware) as server:
        robot = P3dx(server.url, opener=capturing(open_link, capture))
        robot.connect()
        capture._file = FullDisk()
        robot.set_velocity(0.1, 0.0)
        robot.close()
    assert capture.failed is not None and "No space left" in capture.failed
    assert [(c.command, c.arg) for _, c in firmware.commands()[-4:]] == [
        (Command.VEL, 0), (Command.RVEL, 0), (Command.ENABLE, 0), (Command.CLOSE, 1)]


def test_replay_needs_no_controller_but_a_sound_config(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["run", "--fast", "--capture", "--steps", "5", "--no-plot", "--out", str(run)]) == 0
    config = run / "config.yaml"
    config.write_text(config.read_text().replace("controller: two_robot_1m", "controller: trained/gone.npz"))
    assert main(["replay", str(run / "r0.wire.jsonl"), "--quiet"]) == 0
    config.write_text(config.read_text().replace("steps: 5", "steps: -5"))
    capsys.readouterr()
    assert main(["replay", str(run / "r0.wire.jsonl"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"{config}: steps: found -5" in err
