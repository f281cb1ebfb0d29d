"""MobileSim/AMRISim as robots: the simulator-only byte formats, the emulator answering 224/225/237 as the simulator
does, the driver placing a simulator's robot at its start pose and reading its true pose, and the
one-client trap."""

from __future__ import annotations

import math
import socket
import time

import pytest

from drivers.clock import SimClock
from drivers.errors import HandshakeError, LinkError
from drivers.robot import P3dx
from drivers.sip import (
    CodecError,
    Command,
    Packet,
    PacketReader,
    PacketType,
    SimPose,
    SimStat,
    decode_command,
    decode_identity,
    decode_sim_set_pose,
    decode_simstat,
    encode_identity,
    encode_sim_set_pose,
    encode_simstat,
)
from mock_robot.faults import Faults
from mock_robot.firmware import Firmware
from mock_robot.pty import PtyRobot
from mock_robot.settings import RobotSettings
from mock_robot.tcp import TcpRobotServer
from wire import sim_robot


def _vector(vectors: dict, name: str) -> bytes:
    return bytes.fromhex(next(v["bytes_hex"] for v in vectors["vectors"] if v["name"] == name))


# --- codec -------------------------------------------------------------------------------------


def test_sim_set_pose_vectors_both_directions(protocol_vectors):
    for name, pose in (("SIM_SET_POSE x=-1000 y=-1500 th=0", SimPose(-1000, -1500, 0)),
                       ("SIM_SET_POSE x=2500 y=0 th=-90", SimPose(2500, 0, -90))):
        wire = _vector(protocol_vectors, name)
        assert encode_sim_set_pose(pose) == wire
        (packet,) = PacketReader().feed(wire)
        assert packet.id == Command.SIM_SET_POSE and packet.data[0] == 0  # type byte 0, then 3 x int32
        assert decode_sim_set_pose(decode_command(packet).data) == pose


def test_sim_pose_units_are_mm_and_degrees():
    assert SimPose.from_si(-1.0, -1.5, math.pi / 2) == SimPose(-1000, -1500, 90)
    assert SimPose(0, 0, 270).to_si()[2] == pytest.approx(-math.pi / 2)  # wrapped to [-pi, pi)


def test_simstat_vector_round_trip(protocol_vectors):
    wire = _vector(protocol_vectors, "SIMSTAT 0x62 (robot->client)")
    (packet,) = PacketReader().feed(wire)
    stat = decode_simstat(packet)
    assert packet.id == PacketType.SIMSTAT == 0x62
    assert (stat.text1, stat.text2, stat.x_mm, stat.y_mm, stat.th_deg, stat.gps_dop_x100) == ("", "", -1000, 2500, -90, -1)
    assert encode_simstat(stat) == wire


def test_amrisim_identity_golden_bytes(protocol_vectors):
    wire = _vector(protocol_vectors, "SYNC2 reply (robot->client, AMRISim)")
    (packet,) = PacketReader().feed(wire)
    identity = decode_identity(packet)
    assert (identity.name, identity.subclass) == ("AMRISim", "p3dx")
    assert encode_identity(identity) == wire


def test_simstat_cut_before_the_true_pose_is_refused():
    (packet,) = PacketReader().feed(encode_simstat(SimStat(x_mm=5)))
    with pytest.raises(CodecError, match="byte"):
        decode_simstat(Packet(0x62, packet.data[:20]))


# --- the emulator as the simulator -------------------------------------------------------------


def test_emulator_moves_its_true_pose_not_its_odometry():
    r = sim_robot()
    r.connect()
    r.send(encode_sim_set_pose(SimPose(-1000, 2500, 90)))
    assert r.firmware.true_pose == pytest.approx((-1.0, 2.5, math.pi / 2))
    assert r.firmware.odometry == (0.0, 0.0, 0.0)
    r.command(Command.SIM_RESET)
    assert r.firmware.true_pose == (0.0, 0.0, 0.0)


def test_emulator_sends_a_simstat_before_every_sip_after_sim_stat_2():
    r = sim_robot()
    r.connect()
    r.send(encode_sim_set_pose(SimPose(300, -400, -30)))
    r.command(Command.SIM_STAT, 1)
    (one,) = r.sent.take()
    assert decode_simstat(one).pose == SimPose(300, -400, -30)
    r.command(Command.SIM_STAT, 2)
    r.run(0.5, pulse=True)
    ids = r.sent.ids()
    assert ids[:4] == [0x62, 0x32, 0x62, 0x32]  # AMRISim's order: SIMSTAT, then the SIP of the same cycle
    r.sent.take()
    r.command(Command.SIM_STAT, 0)
    r.run(0.3, pulse=True)
    assert 0x62 not in r.sent.ids()


# --- the driver --------------------------------------------------------------------------------


def _drive_straight(robot: P3dx, clock: SimClock, seconds: float) -> None:
    robot.wait_sample()  # the first SIP anchors the odometry: take it at rest, as the run loop does
    for _ in range(int(seconds * 10)):
        robot.set_velocity(0.3, 0.1)
        clock.sleep(0.1)
        robot.poll()


@pytest.fixture
def simulator():
    """An emulator that identifies as a simulator (CONFIG serial "SIM"), in lock-step."""
    from mock_robot import inprocess

    clock = SimClock()
    firmware = Firmware(RobotSettings(name="Sim", serial="SIM"), clock)
    url = inprocess.register("simulator-test", firmware)
    yield url, firmware, clock
    inprocess.unregister("simulator-test")


def test_driver_places_a_simulator_robot_at_its_start_pose_and_reads_the_truth(simulator):
    url, firmware, clock = simulator
    start = (-1.0, -1.5, 0.5)
    robot = P3dx(url, clock=clock, threaded=False, start_pose=start)
    robot.connect()
    assert robot.simulator
    assert firmware.true_pose == pytest.approx((-1.0, -1.5, math.radians(29)), abs=1e-9)  # 0.5 rad: 29 whole degrees
    _drive_straight(robot, clock, 3.0)
    truth, sample = robot.truth, robot.latest
    assert truth is not None and truth.seq == sample.seq  # the SIMSTAT came with the latest SIP
    x, y, _th = firmware.true_pose
    assert (truth.x, truth.y) == pytest.approx((x, y), abs=0.032)  # one SIP old at 0.3 m/s, 1 mm steps
    assert truth.drift == pytest.approx(math.hypot(sample.odometry.x - truth.x, sample.odometry.y - truth.y))
    # the heading went out as 29 whole degrees; the odometry is anchored there too, so no drift grows
    assert sample.odometry.theta == pytest.approx(truth.theta, abs=math.radians(1.0))  # SIMSTAT: whole degrees
    assert truth.drift < 0.002  # mm and 0.5 mm/unit rounding only: this emulator has no noise
    robot.close()


def test_a_probe_does_not_move_a_simulators_robot(simulator):
    url, firmware, clock = simulator
    robot = P3dx(url, clock=clock, threaded=False, start_pose=(3.0, 3.0, 0.0), place=False)
    robot.connect()
    _drive_straight(robot, clock, 0.5)
    assert robot.simulator and robot.truth is not None and (robot.truth.x, robot.truth.y) == pytest.approx((0, 0), abs=0.03)
    assert not firmware.commands(Command.SIM_SET_POSE) and firmware.commands(Command.SIM_STAT)
    robot.close()


def test_probe_cli_shows_a_simulators_true_pose(capsys):
    from p3dx_hil.cli import main

    firmware = Firmware(RobotSettings(name="AMRISim", serial="SIM"))
    with TcpRobotServer(firmware) as server:
        assert main(["probe", server.url]) == 0
    out = capsys.readouterr().out
    assert "simulator true pose x +0.000 m  y +0.000 m" in out and "restart it before `run`" in out
    assert not firmware.commands(Command.SIM_SET_POSE)


def test_a_real_robot_gets_no_simulator_commands(simulator):
    url, firmware, clock = simulator
    robot = P3dx(url, clock=clock, threaded=False, simulator=False)
    robot.connect()
    _drive_straight(robot, clock, 1.0)
    assert not robot.simulator and robot.truth is None
    assert not firmware.commands(Command.SIM_SET_POSE) and not firmware.commands(Command.SIM_STAT)
    robot.close()


def test_a_simulator_over_tcp_and_a_pty_is_detected_by_its_serial():
    """Real sockets and a real pty: the emulator answers 224 and 237 as the simulator does."""
    for serve in (TcpRobotServer, PtyRobot):
        firmware = Firmware(RobotSettings(name="SimBox", serial="SIM"))
        with serve(firmware) as server:
            robot = P3dx(getattr(server, "url", None) or server.path, start_pose=(2.0, -1.0, 0.0))
            robot.connect()
            for _ in range(100):  # the first SIMSTAT comes with the first SIP after SIM_STAT 2
                if robot.truth is not None:
                    break
                time.sleep(0.02)
            assert robot.truth is not None and (robot.truth.x, robot.truth.y) == pytest.approx((2.0, -1.0))
            robot.close()
        assert firmware.commands(Command.SIM_SET_POSE)


def test_mobilesim_is_a_simulator_by_its_name():
    from drivers.session import is_simulator
    from drivers.sip import ConfigPacket, Identity

    assert is_simulator(Identity("MobileSim"), None) and is_simulator(Identity("AMRISim"), None)
    assert is_simulator(Identity("x"), ConfigPacket(serial="SIM"))
    assert not is_simulator(Identity("Emulated-r0"), ConfigPacket(serial="EMU0000"))


# --- the one-client trap -----------------------------------------------------------------------


def test_second_client_of_a_one_client_simulator_is_told_to_restart_it():
    """AMRISim as shipped keeps its port bound but never accepts again: the second connect hears nothing."""
    firmware = Firmware(RobotSettings(name="AMRISim", serial="SIM"), faults=Faults(one_client=True))
    with TcpRobotServer(firmware) as server:
        url = server.url
        first = P3dx(url)
        first.connect()
        first.close()
        second = P3dx(url, clock=SimClock(), threaded=False)  # simulated waits: no 6 s of real time
        with pytest.raises(HandshakeError) as err:
            second.connect()
    message = str(err.value)
    assert "\n" not in message and message.startswith(f"no robot responding on {url}")
    assert "restart the simulator" in message and "one client per robot per run" in message


def test_refused_simulator_port_says_what_to_do():
    with socket.socket() as bound:  # bound, not listening: refuses connections
        bound.bind(("127.0.0.1", 0))
        url = f"socket://127.0.0.1:{bound.getsockname()[1]}"
        with pytest.raises(LinkError, match="restart the simulator"):
            P3dx(url).connect()


def test_amrisim_config_and_sip_golden_bytes(protocol_vectors):
    """Observed AMRISim packets: the CONFIG says serial SIM (a simulator), the SIP round-trips."""
    from drivers.session import is_simulator
    from drivers.sip import Identity, decode_config, decode_sip, encode_config, encode_sip

    (config_packet,) = PacketReader().feed(_vector(protocol_vectors, "CONFIG reply 0x20 (robot->client, AMRISim)"))
    config = decode_config(config_packet)
    assert (config.serial, config.name, config.subclass, config.reset_baud) == ("SIM", "AMRISim", "p3dx", 2)
    assert is_simulator(Identity("AMRISim"), config)
    assert encode_config(config) == config_packet.to_bytes()
    wire = _vector(protocol_vectors, "SIP 0x32 (robot->client, AMRISim)")
    (sip_packet,) = PacketReader().feed(wire)
    sip = decode_sip(sip_packet)
    assert len(sip.sonars) == 16 and {r for _, r in sip.sonars} == {5000} and sip.battery == 130
    assert encode_sip(sip) == wire


def test_probe_of_a_refused_simulator_port_is_one_line_exit_2(capsys):
    from p3dx_hil.cli import main

    with socket.socket() as bound:
        bound.bind(("127.0.0.1", 0))
        url = f"socket://127.0.0.1:{bound.getsockname()[1]}"
        assert main(["probe", url]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith(f"p3dx-hil probe: error: connection refused at {url}")
    assert err.endswith("restart the simulator") and "Traceback" not in err
