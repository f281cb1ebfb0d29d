"""The emulator over real TCP sockets, ptys and the in-process pyserial URL (127.0.0.1, port 0)."""

from __future__ import annotations

import signal
import socket
import time
from itertools import pairwise

import pytest
import serial

import mock_robot  # noqa: F401  (registers p3dxsim://)
from drivers.clock import SimClock, WallClock
from drivers.errors import LinkError
from drivers.sip import Command, PacketReader, PacketType, decode_identity, decode_sip, encode_command
from helpers import wait_until
from mock_robot import Firmware, RobotSettings, State, inprocess
from mock_robot.pty import PtyRobot
from mock_robot.tcp import Fleet, TcpRobotServer
from wire import ARIA_CONNECT_SERIAL_PREFIX, ARIA_DISCONNECT, ARIA_DRIVE, ARIA_OPEN, ARIA_SYNC


class Host:
    """A raw host: writes bytes, reads whole packets with the shared PacketReader."""

    def __init__(self, write, read) -> None:
        self.write, self._read, self.reader, self.pending = write, read, PacketReader(), []

    def packets(self, count: int, timeout: float = 5.0):
        deadline = time.monotonic() + timeout
        while len(self.pending) < count and time.monotonic() < deadline:
            data = self._read()
            if data == b"":
                break
            self.pending += self.reader.feed(data or b"")
        out, self.pending = self.pending[:count], self.pending[count:]
        return out

    def ask(self, data: bytes, count: int = 1):
        self.write(data)
        return self.packets(count)


def tcp_host(port: int) -> tuple[Host, socket.socket]:
    sock = socket.create_connection(("127.0.0.1", port), timeout=5)
    sock.settimeout(0.2)

    def read():
        try:
            return sock.recv(4096)
        except TimeoutError:
            return None

    return Host(sock.sendall, read), sock


def received(fw: Firmware, count: int) -> None:
    """Wait until the firmware has decoded `count` commands in all (the transport thread delivers them)."""
    wait_until(lambda: len(fw.log) >= count, what=f"{count} commands at the robot")


def aria_session(host: Host, clock: SimClock, fw: Firmware, serial_link: bool, switch_baud=None) -> None:
    """ARIA's connect, drive and disconnect, checking each reply; `switch_baud(rate)` moves the
    host's end of a serial line to the rate HOSTBAUD asked for."""
    if serial_link:
        host.write(ARIA_CONNECT_SERIAL_PREFIX)
    replies = [host.ask(data)[0] for _, data in ARIA_SYNC]
    assert [p.id for p in replies] == [0, 1, 2] and decode_identity(replies[2]).subclass == "p3dx"
    host.write(ARIA_OPEN[0][1])
    assert [p.id for p in host.ask(ARIA_OPEN[1][1])] == [PacketType.CONFIG]
    if serial_link:  # ResetBaud is 2, so ARIA switches the baud on serial links
        host.write(encode_command(Command.HOSTBAUD, 2))
        switch_baud(38400)
        host.write(encode_command(Command.PULSE))
    sent = len(fw.log)
    for _, data in ARIA_OPEN[2:] + ARIA_DRIVE:
        host.write(data)
    received(fw, sent + len(ARIA_OPEN[2:] + ARIA_DRIVE))  # before time moves
    for _ in range(20):
        clock.advance(0.1)
    sips = [decode_sip(p) for p in host.packets(20)]
    assert len(sips) == 20 and sips[-1].motors_enabled and sips[-1].moving and sips[-1].lvel == 250
    for _, data in ARIA_DISCONNECT:
        host.write(data)


def test_aria_sequence_over_tcp_and_close_closes_the_socket():
    clock = SimClock()
    fw = Firmware(RobotSettings(), clock)
    with TcpRobotServer(fw) as server:
        assert server.url == f"socket://127.0.0.1:{server.port}"
        host, sock = tcp_host(server.port)
        aria_session(host, clock, fw, serial_link=False)
        assert host.packets(1, timeout=5) == []  # EOF: the robot closed the socket on CLOSE
        sock.close()
        assert fw.state is State.NOSYNC and fw.host_baud is None
        host, sock = tcp_host(server.port)  # the next client is served
        assert [p.id for p in host.ask(encode_command(0))] == [0]
        sock.close()


def test_second_tcp_client_is_refused_immediately():
    with TcpRobotServer(Firmware(RobotSettings(), SimClock())) as server:
        first, s1 = tcp_host(server.port)
        assert [p.id for p in first.ask(encode_command(0))] == [0]
        s2 = socket.create_connection(("127.0.0.1", server.port), timeout=5)
        s2.settimeout(5)
        assert s2.recv(10) == b""
        s2.close()
        assert server.clients_refused == 1
        assert [p.id for p in first.ask(encode_command(1))] == [1]  # the first client is unharmed
        s1.close()


def test_port_in_use_is_one_clear_line():
    blocker = socket.socket()
    blocker.bind(("127.0.0.1", 0))
    blocker.listen(1)
    port = blocker.getsockname()[1]
    try:
        with pytest.raises(LinkError) as err:
            TcpRobotServer(Firmware(RobotSettings(), SimClock()), port=port).start()
        assert "in use" in str(err.value) and str(port) in str(err.value) and "\n" not in str(err.value)
    finally:
        blocker.close()


def _free_run(n: int) -> int:
    for _ in range(20):
        socks = []
        try:
            first = socket.socket()
            first.bind(("127.0.0.1", 0))
            socks.append(first)
            base = first.getsockname()[1]
            for i in range(1, n):
                s = socket.socket()
                s.bind(("127.0.0.1", base + i))
                socks.append(s)
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    pytest.skip("no run of free ports")


def test_fleet_on_consecutive_ports_and_on_free_ports():
    clock = SimClock()
    base = _free_run(3)
    robots = [Firmware(RobotSettings().numbered(i + 1), clock) for i in range(3)]
    with Fleet(robots, port=base) as fleet:
        assert fleet.ports == [base, base + 1, base + 2]
        names = []
        for port in fleet.ports:
            host, sock = tcp_host(port)
            for _, data in ARIA_SYNC[:2]:
                host.ask(data)
            names.append(decode_identity(host.ask(ARIA_SYNC[2][1])[0]).name)
            sock.close()
        assert names == ["MockP3DX1", "MockP3DX2", "MockP3DX3"]
    with Fleet([Firmware(RobotSettings(), clock) for _ in range(2)]) as fleet:
        assert len(set(fleet.ports)) == 2 and all(u.startswith("socket://127.0.0.1:") for u in fleet.urls)


def test_fleet_start_failure_stops_the_started_ones():
    blocker = socket.socket()
    blocker.bind(("127.0.0.1", 0))
    blocker.listen(1)
    taken = blocker.getsockname()[1]
    try:
        fleet = Fleet([Firmware(RobotSettings(), SimClock()) for _ in range(2)], port=taken - 1)
        with pytest.raises(LinkError):
            fleet.start()
        assert fleet.servers[0]._listener is not None and fleet.servers[0]._listener.fileno() == -1
    finally:
        blocker.close()


def test_wall_clock_streams_sips_over_tcp():
    fw = Firmware(RobotSettings(), WallClock())
    with TcpRobotServer(fw) as server:
        host, sock = tcp_host(server.port)
        for _, data in ARIA_SYNC:
            host.ask(data)
        host.write(encode_command(Command.OPEN, 1))
        sips = host.packets(5, timeout=10)
        assert [p.id for p in sips] == [PacketType.SIP_STOPPED] * 5
        assert len(fw.sip_lateness) >= 5
        sock.close()


def pty_host(path: str, baud: int = 9600) -> tuple[Host, serial.Serial]:
    port = serial.Serial(path, baud, timeout=0.2)
    return Host(port.write, lambda: port.read(max(1, port.in_waiting))), port


def drain_then_switch(port: serial.Serial):
    def switch(baud: int) -> None:
        port.flush()  # tcdrain, as a UART must before its rate changes
        time.sleep(0.01)  # as ARIA does
        port.baudrate = baud
    return switch


def test_aria_sequence_over_a_pty_then_a_stale_session():
    clock = SimClock()
    fw = Firmware(RobotSettings(), clock)
    # unpaced: this host does not move the simulated time its bytes would take on the line
    with PtyRobot(fw, paced=False) as robot:
        host, port = pty_host(robot.path)
        aria_session(host, clock, fw, serial_link=True, switch_baud=drain_then_switch(port))
        wait_until(lambda: fw.state is State.NOSYNC)
        assert fw.host_baud == 38400
        host.write(encode_command(0))  # the session is over, and its HOSTBAUD with it: 38400 meets noise
        assert host.packets(1, timeout=0.5) == [] and fw.line_baud == 9600
        drain_then_switch(port)(9600)
        # a client that dies while the robot streams leaves a stale session for the next one
        host.write(encode_command(0))
        host.packets(1)
        host.write(encode_command(1))
        host.packets(1)
        host.write(encode_command(2))
        host.packets(1)
        host.write(encode_command(Command.OPEN, 1))
        wait_until(lambda: fw.state is State.OPEN)
        port.close()
        for _ in range(20):  # the wheels are still ramping down from the first session's VEL 250
            clock.advance(0.1)
        host, port = pty_host(robot.path)  # pyserial flushes what was queued on open
        sent = len(fw.log)
        host.write(encode_command(0))  # SYNC0 meets an open robot: a SIP comes back, not an echo
        received(fw, sent + 1)
        clock.advance(0.1)
        assert [p.id for p in host.packets(1)] == [PacketType.SIP_STOPPED]
        host.write(encode_command(Command.CLOSE, 1))
        wait_until(lambda: fw.state is State.NOSYNC)
        assert [p.id for p in host.ask(encode_command(0))] == [0]
        port.close()


def test_in_process_url_on_a_sim_clock_reads_without_blocking():
    clock = SimClock()
    fw = Firmware(RobotSettings(), clock)
    url = inprocess.register("lockstep-1", fw)
    try:
        port = serial.serial_for_url(url, timeout=5)
        host = Host(port.write, lambda: port.read(4096))
        started = time.monotonic()
        assert port.read(100) == b""  # nothing buffered: returns at once despite timeout=5
        assert time.monotonic() - started < 4
        for _, data in ARIA_SYNC + ARIA_OPEN + ARIA_DRIVE:
            port.write(data)
        clock.advance(1.0)
        packets = host.packets(12)
        assert packets[3].id == PacketType.CONFIG and packets[-1].id == PacketType.SIP_MOVING
        with pytest.raises(serial.SerialException):
            serial.serial_for_url(url)  # one client per robot
        port.close()
        assert fw.state is State.NOSYNC
        with pytest.raises(serial.SerialException):
            serial.serial_for_url("p3dxsim://nobody")
    finally:
        inprocess.unregister("lockstep-1")


def test_in_process_url_on_the_wall_clock_honours_the_timeout():
    fw = Firmware(RobotSettings(), WallClock())
    url = inprocess.register("wall-1", fw)
    try:
        port = serial.serial_for_url(url, timeout=2)
        for _, data in ARIA_SYNC + ARIA_OPEN[:1]:
            port.write(data)
        reader = PacketReader()
        got = []
        deadline = time.monotonic() + 10
        while len(got) < 5 and time.monotonic() < deadline:
            got += reader.feed(port.read(1))
        assert [p.id for p in got] == [0, 1, 2, PacketType.SIP_STOPPED, PacketType.SIP_STOPPED]
        port.close()
    finally:
        inprocess.unregister("wall-1")



def test_a_client_that_never_reads_does_not_freeze_the_other_robots():
    # issue 11 #6: a `p3dx-mock --robots 2`; robot 1's client floods CONFIG requests with a tiny receive
    # buffer and never reads. Both robots share one ticker thread, and a send to robot 1 once blocked it
    # under robot 1's lock: robot 2's SIPs stopped for seconds. (The emulator runs in its own process,
    # as a user runs it, so the flood's work does not starve this process's reader of the GIL.)
    import subprocess
    import sys
    import threading

    from drivers.robot import P3dx

    mock = subprocess.Popen([sys.executable, "-m", "mock_robot.cli", "--robots", "2", "--tcp", "127.0.0.1:0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        urls = [mock.stdout.readline().strip() for _ in range(2)]
        with P3dx(urls[1]) as honest:
            honest.wait_sample()
            hostile = socket.socket()
            hostile.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1024)
            hostile.connect(("127.0.0.1", int(urls[0].rsplit(":", 1)[1])))
            hostile.settimeout(0.05)
            stop, flooded = threading.Event(), [0]

            def flooding() -> None:
                data = b"".join(b for _, b in ARIA_SYNC) + encode_command(Command.OPEN, 1)
                while not stop.is_set():
                    try:
                        hostile.sendall(data)
                        flooded[0] += len(data)
                        data = encode_command(Command.CONFIG, 1) * 300
                    except (TimeoutError, OSError):
                        pass

            thread = threading.Thread(target=flooding, daemon=True)
            thread.start()
            try:
                times, seq = [], None
                end = time.monotonic() + 2.0
                while time.monotonic() < end:
                    sample = honest.latest
                    if sample is not None and sample.seq != seq:
                        seq = sample.seq
                        times.append(sample.received_at)
                    time.sleep(0.005)
                times.append(time.monotonic())  # a stall at the end counts too
            finally:
                stop.set()
                thread.join(timeout=5)
                hostile.close()
        gaps = [b - a for a, b in pairwise(times)]
        assert max(gaps) < 0.3 and len(times) >= 16, gaps  # robot 2 kept its 10 Hz SIPs
        assert flooded[0] > 200_000  # while robot 1 was asked for far more CONFIG replies than any buffer holds
    finally:
        mock.send_signal(signal.SIGINT)
        mock.wait(timeout=20)
