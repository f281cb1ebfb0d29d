"""Each injected fault, seen from the host side (SimClock, plus one real TCP socket)."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys

import serial

from drivers.clock import SimClock
from drivers.sip import Command, PacketReader, PacketType, decode_sip, encode_command
from mock_robot import Faults, Firmware, RobotSettings, State
from mock_robot.pty import PtyRobot
from mock_robot.tcp import TcpRobotServer
from wire import ARIA_SYNC, Recorder, sim_robot


def streaming(faults: Faults, settings: RobotSettings | None = None):
    r = sim_robot(settings or RobotSettings(), faults)
    r.connect()
    return r


def test_corrupted_bytes_fail_the_hosts_checksum_deterministically():
    runs = []
    for _ in range(2):
        r = streaming(Faults(corrupt_rate=0.01, seed=3))
        r.run(10.0, pulse=True)
        host = PacketReader()
        host.feed(bytes(r.sent.raw))
        runs.append(bytes(r.sent.raw))
        assert host.stats.bad_checksum > 0 and 0 < host.stats.packets < 100
    assert runs[0] == runs[1]


def test_dropped_bytes_lose_packets():
    r = streaming(Faults(drop_rate=0.01, seed=1))
    r.run(10.0, pulse=True)
    assert r.link.bytes_dropped > 0 and len(r.sent.packets) < r.firmware.counters.sips_sent


def test_inbound_corruption_is_counted_by_the_firmware():
    r = streaming(Faults(rx_corrupt_rate=0.05, seed=2))
    for _ in range(100):
        r.command(Command.VEL, 100)
    assert r.firmware.reader.stats.dropped > 0 and r.firmware.counters.commands[Command.VEL] < 100


def test_link_faults_act_on_the_link_and_never_in_the_firmware():
    lossy = Faults(drop_rate=1.0, rx_corrupt_rate=1.0, latency_s=5.0)
    bare = Firmware(RobotSettings(), SimClock(), lossy)  # no link in front: nothing is lost or late
    heard = Recorder()
    bare.attach(heard)
    bare.receive(encode_command(0))
    assert heard.ids() == [0] and bare.reader.stats.dropped == 0
    r = sim_robot(faults=Faults(drop_rate=1.0))  # behind its link every byte out is lost
    r.send(encode_command(0))
    assert len(r.firmware.commands()) == 1 and r.sent.raw == b""
    assert r.link.bytes_dropped == len(encode_command(0))


def test_disconnect_on_a_pty_is_silence_until_the_link_is_back():
    clock = SimClock()
    fw = Firmware(RobotSettings(), clock, Faults(disconnect_at=1.0, disconnect_for=1.0))
    with PtyRobot(fw, paced=False) as robot:
        port = serial.Serial(robot.path, 9600, timeout=0.5)
        try:
            port.write(encode_command(0))
            assert port.read(6) == encode_command(0)
            clock.advance(1.1)
            port.write(encode_command(0))
            assert port.read(6) == b"" and len(fw.commands(0)) == 1  # the SYNC0 never reached the robot
            clock.advance(1.0)
            port.write(encode_command(0))
            assert port.read(6) == encode_command(0)
        finally:
            port.close()


def test_latency_delays_replies_both_ways():
    r = sim_robot(faults=Faults(latency_s=0.25))
    r.send(ARIA_SYNC[0][1])
    r.clock.advance(0.2)
    assert r.sent.ids() == [] and r.firmware.commands() == []  # still on the wire inbound
    r.clock.advance(0.1)  # the command arrived at 0.25 s; its echo leaves at 0.5 s
    assert r.sent.ids() == [] and len(r.firmware.commands()) == 1
    r.clock.advance(0.25)
    assert r.sent.ids() == [0]


def test_stalled_sip_stream():
    r = streaming(Faults(sip_stall=(1.0, 2.0)))
    r.run(3.0, pulse=True)
    c = r.firmware.counters
    assert 9 <= c.sips_stalled <= 11 and c.sips_stalled + c.sips_sent == 30 and r.firmware.state is State.OPEN


def test_power_loss_is_silence_then_a_fresh_boot():
    r = streaming(Faults(power_loss_at=2.0, power_off_s=1.0))
    r.command(Command.VEL, 300)
    r.run(2.0, pulse=True)
    r.sent.take()
    r.run(0.9, pulse=True)
    assert r.sent.take() == [] and r.firmware.state is State.OFF
    x_at_loss = r.firmware.true_pose[0]
    r.run(0.2)
    assert r.firmware.state is State.NOSYNC and r.firmware.counters.boots == 2
    assert r.firmware.true_pose[0] == x_at_loss and r.firmware.odometry == (0.0, 0.0, 0.0)
    r.connect(enable=False)
    r.run(0.2)
    sip = decode_sip(r.sent.take()[-1])
    assert (sip.xpos, sip.ypos, sip.motors_enabled) == (0, 0, False)


def test_disconnect_in_process_is_silence():
    r = streaming(Faults(disconnect_at=1.0, disconnect_for=1.0))
    r.run(1.0, pulse=True)
    r.sent.take()
    r.run(0.9, pulse=True)
    assert r.sent.take() == []
    r.run(0.5, pulse=True)
    assert PacketType.SIP_STOPPED in r.sent.ids()


def test_disconnect_over_tcp_closes_the_socket_and_refuses_until_back():
    clock = SimClock()
    fw = Firmware(RobotSettings(), clock, Faults(disconnect_at=1.0, disconnect_for=1.0))
    with TcpRobotServer(fw) as server:
        sock = socket.create_connection(("127.0.0.1", server.port), timeout=5)
        sock.sendall(encode_command(0))
        assert sock.recv(100) == encode_command(0)
        clock.advance(1.1)
        assert sock.recv(100) == b""  # the robot hung up
        sock.close()
        refused = socket.create_connection(("127.0.0.1", server.port), timeout=5)
        assert refused.recv(100) == b""
        refused.close()
        clock.advance(1.0)
        back = socket.create_connection(("127.0.0.1", server.port), timeout=5)
        back.sendall(encode_command(0))
        assert back.recv(100) == encode_command(0)
        back.close()


def test_sip_faults_from_the_command_line():
    # what the run's supervisor checks must be injectable into a p3dx-mock a user starts
    from drivers.robot import P3dx

    args = ["--tcp", "127.0.0.1:0", "--wheel-stall", "0:60", "--battery-drop", "0:10.2", "--pose-jump", "0:3"]
    proc = subprocess.Popen([sys.executable, "-m", "mock_robot.cli", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        url = proc.stdout.readline().strip()
        with P3dx(url) as robot:
            sip = robot.wait_sample(timeout=5).sip
            assert sip.stall_bumpers == 0x0101 and sip.battery_volts == 10.2
            assert abs(sip.xpos * 0.485 - 3000) < 1  # 3 m further than the robot is (at its origin)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0
    finally:
        proc.kill()
        proc.wait()
