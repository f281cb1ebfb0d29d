"""`drivers.robot.P3dx` against the fixture robot: lock-step on a SimClock, and real TCP and pty."""

from __future__ import annotations

import math
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import drivers.robot as robot_mod
from drivers.clock import SimClock
from drivers.errors import HandshakeError, InputError, LinkFault
from drivers.robot import P3dx, clamp_velocity
from drivers.sip import Command, PacketReader, decode_command
from tests.robot_fixture import FixtureRobot, MemoryLink, PtyFixture, TcpFixture
from helpers import wait_until

# --- helpers -----------------------------------------------------------------------------------


def lockstep(fixture: FixtureRobot | None = None, **kwargs) -> tuple[P3dx, FixtureRobot, MemoryLink, SimClock]:
    """A robot wired to the fixture through memory, both stepping on one simulated clock."""
    clock = SimClock()
    fixture = fixture or FixtureRobot()
    link = MemoryLink(fixture, clock)
    robot = P3dx("mem://fixture", clock=clock, threaded=False, opener=link.opener, **kwargs)
    return robot, fixture, link, clock


def run_for(robot: P3dx, clock: SimClock, seconds: float, step: float = 0.1) -> None:
    for _ in range(int(round(seconds / step))):
        clock.sleep(step)
        robot.poll()



def commands_written(link: MemoryLink) -> list:
    reader = PacketReader()
    return [decode_command(p) for w in link.writes for p in reader.feed(w)]


def closing_sequence(fixture: FixtureRobot) -> list[tuple[int, int | None]]:
    return [(c.command, c.arg) for _, c in fixture.commands[-4:]]


CLOSE_ORDER = [(Command.VEL, 0), (Command.RVEL, 0), (Command.ENABLE, 0), (Command.CLOSE, 1)]

# --- connect -----------------------------------------------------------------------------------


def test_connect_follows_arias_sequence():
    robot, fixture, _, clock = lockstep()
    identity = robot.connect()
    clock.sleep(0.01)  # the robot reads on the next clock step
    assert (identity.name, identity.subclass) == ("Fixture", "p3dx")
    assert [c.command for _, c in fixture.commands] == [0, 1, 2, Command.OPEN, Command.CONFIG, Command.SONAR,
                                                        Command.ENABLE]
    assert fixture.sent(Command.SONAR)[-1].arg == 0  # the run reads no sonar: off, the SIPs are shorter
    assert fixture.sent(Command.OPEN)[-1].arg == 1  # [0] is SYNC1, same number
    assert robot.config is not None and robot.config.serial == "FIX"
    assert not robot.fault and robot.health.state in ("ok", "stale")
    robot.close()


def test_connect_over_tcp_reads_sips_in_a_thread():
    with TcpFixture(FixtureRobot()) as server, P3dx(server.url) as robot:
        sample = robot.wait_sample()
        wait_until(lambda: robot.latest.seq >= sample.seq + 3)
        assert robot.health.state == "ok" and robot.health.sips >= 4
        assert robot.latest.odometry.x == pytest.approx(0.0, abs=1e-9)  # anchored at the start pose


def test_connect_over_pty_sends_wms2_and_reads_sips():
    with PtyFixture(FixtureRobot()) as server, P3dx(server.path) as robot:
        robot.wait_sample()
        assert server.robot._reader.stats.garbage_bytes >= len(b"WMS2\r")  # the robot skipped ARIA's wake-up
        assert robot.health.state == "ok"


@pytest.mark.parametrize("transport", ["memory", "pty"])
def test_stale_session_is_closed_then_synced(transport):
    fixture = FixtureRobot(streaming=True)
    if transport == "memory":
        robot, *_ = lockstep(fixture)
        robot.connect()
    else:
        with PtyFixture(fixture) as server:
            robot = P3dx(server.path)
            robot.connect()
            robot.close()
    codes = [c.command for _, c in fixture.commands]
    first_close = codes.index(Command.CLOSE)
    assert codes[:first_close] == [0]  # SYNC0 answered by a SIP of the dead session
    assert codes[first_close + 1 :].count(2) >= 1 and fixture.sent(Command.OPEN)
    assert robot.identity is not None


def test_silent_port_names_port_and_baud():
    robot, *_ = lockstep(FixtureRobot(silent=True))
    with pytest.raises(HandshakeError) as err:
        robot.connect()
    assert str(err.value) == (
        "no robot responding on mem://fixture at 9600 baud (no reply to SYNC0 in 6 tries of 1 s; nothing heard)"
    )


def test_noise_only_suggests_a_wrong_baud_rate():
    robot, _, link, clock = lockstep(FixtureRobot(silent=True))
    clock.add_listener(lambda now: link._to_host.extend(b"\x80\x00\xf8"))  # what 38400 looks like at 9600
    with pytest.raises(HandshakeError, match=r"bytes of noise heard: wrong baud rate\?\)$"):
        robot.connect()


def test_unknown_subclass_is_refused_and_closed():
    robot, fixture, _, clock = lockstep(FixtureRobot(subclass="box"))
    with pytest.raises(HandshakeError, match="subclass 'box' has no parameters"):
        robot.connect()
    clock.sleep(0.01)
    assert fixture.commands[-1][1].command == Command.CLOSE


def test_expected_subclass_mismatch_is_refused():
    robot, *_ = lockstep(FixtureRobot(subclass="p3dx"), subclass="p3dx-sh")
    with pytest.raises(HandshakeError, match="expects 'p3dx-sh'"):
        robot.connect()


def test_config_packet_is_optional():
    robot, fixture, _, clock = lockstep(FixtureRobot(answer_config=False))
    robot.connect()
    clock.sleep(0.01)
    assert robot.config is None
    assert len(fixture.sent(Command.CONFIG)) >= 4  # re-asked every 200 ms for 1 s
    assert fixture.sent(Command.ENABLE)[0].arg == 1


@pytest.mark.parametrize("honour", [True, False])
def test_hostbaud_switch_is_verified_or_reverted(honour):
    with PtyFixture(FixtureRobot(honour_hostbaud=honour)) as server:
        with P3dx(server.path, hostbaud=True) as robot:
            assert server.robot.sent(Command.HOSTBAUD)[0].arg == 2
            assert robot.baud == (38400 if honour else 9600)
            assert robot._link.port.baudrate == robot.baud


def test_constructor_refuses_limits_above_the_project_limit():
    for kwargs in ({"v_max": 0.41}, {"w_max": 0.5}, {"v_max": 0.0}, {"w_max": -0.1}, {"v_max": math.nan}):
        with pytest.raises(InputError):
            P3dx("mem://x", **kwargs)


# --- the clamp ---------------------------------------------------------------------------------

floats = st.floats(allow_nan=True, allow_infinity=True)


@given(floats, floats)
def test_clamp_keeps_every_float_within_limits(v, w):
    cv, cw = clamp_velocity(v, w)
    assert abs(cv) <= 0.4 and abs(cw) <= 0.4
    if not (math.isfinite(v) and math.isfinite(w)):
        assert (cv, cw) == (0.0, 0.0)


def test_bytes_on_the_wire_decode_to_the_clamped_command():
    robot, _, link, _ = lockstep(v_max=0.3, w_max=0.4)
    robot.connect()

    @settings(max_examples=300, deadline=None)
    @given(floats, floats)
    def check(v, w):
        link.writes.clear()
        sent_v, sent_w = robot.set_velocity(v, w)
        vel, rvel = commands_written(link)
        assert (vel.command, rvel.command) == (Command.VEL, Command.RVEL)
        assert vel.arg == round(sent_v * 1000) and abs(vel.arg) <= 300
        assert math.radians(rvel.arg) == pytest.approx(sent_w) and abs(rvel.arg) <= 22  # 22 deg/s <= 0.4 rad/s
        cv, cw = clamp_velocity(v, w, 0.3, 0.4)
        assert abs(sent_v - cv) <= 0.0005 + 1e-12
        assert abs(sent_w - cw) <= math.radians(0.5) + 0.02  # nearest whole deg/s, capped at 22
        if math.isnan(v) or math.isnan(w):
            assert (vel.arg, rvel.arg) == (0, 0)

    check()


def test_a_turn_rate_between_whole_degrees_is_kept_on_average():
    """RVEL carries whole deg/s: 2.4 deg/s sent as 2 forever would turn 17 % short; the rounding left over
    is carried into the next command, so the mean is what was asked, and zero is still exactly zero."""
    robot, _, link, _ = lockstep()
    robot.connect()
    sent = []
    for _ in range(50):
        link.writes.clear()
        robot.set_velocity(0.1, math.radians(2.4))
        sent.append(commands_written(link)[1].arg)
    assert set(sent) == {2, 3} and sum(sent) / len(sent) == pytest.approx(2.4, abs=0.02)
    link.writes.clear()
    assert robot.set_velocity(0.1, 0.0) == (0.1, 0.0) and commands_written(link)[1].arg == 0
    for _ in range(20):  # at the clamp the carry does not wind up: the first command below it is not pushed over
        robot.set_velocity(0.0, 1.0)
    link.writes.clear()
    robot.set_velocity(0.0, math.radians(10.0))
    assert commands_written(link)[1].arg in (10, 11)


# --- keep-alive, staleness, faults ---------------------------------------------------------------


def receive_gaps(fixture: FixtureRobot, since: float) -> list[float]:
    times = [t for t, _ in fixture.commands if t >= since]
    return [b - a for a, b in zip(times, times[1:])]


def test_keep_alive_pulses_at_least_every_500_ms_when_idle():
    robot, fixture, _, clock = lockstep()
    robot.connect()
    start = clock.now()
    run_for(robot, clock, 10.0)
    gaps = receive_gaps(fixture, start)
    assert len(gaps) >= 19 and max(gaps) <= 0.5 + 1e-9
    assert {c.command for t, c in fixture.commands if t > start + 0.1} == {Command.PULSE}  # after ENABLE


def test_keep_alive_re_sends_the_command_then_zero_when_commands_stop():
    robot, fixture, _, clock = lockstep(command_timeout=2.0)
    robot.connect()
    robot.set_velocity(0.2, 0.1)
    start = clock.now()
    run_for(robot, clock, 10.0)
    assert max(receive_gaps(fixture, start)) <= 0.5 + 1e-9
    vels = [(t, c.arg) for t, c in fixture.commands if c.command == Command.VEL and t >= start]
    assert [a for t, a in vels if t < start + 1.9] and all(a == 200 for t, a in vels if t < start + 1.9)
    assert all(a == 0 for t, a in vels if t > start + 2.6)  # a dead control loop cannot keep it driving


def test_staleness_follows_the_sip_stream():
    robot, fixture, _, clock = lockstep()
    robot.connect()
    run_for(robot, clock, 1.5)
    assert not robot.stale and robot.health.state == "ok" and robot.health.sip_rate_hz == pytest.approx(10, rel=0.2)
    fixture.silent = True
    run_for(robot, clock, 0.7)
    assert robot.stale and robot.health.state == "stale" and robot.health.last_sip_age > 0.5
    fixture.silent = False
    run_for(robot, clock, 0.3)
    assert not robot.stale


def test_checksum_errors_are_counted_and_skipped():
    robot, _, _, clock = lockstep(FixtureRobot(corrupt_every=4))
    robot.connect()
    run_for(robot, clock, 2.0)
    health = robot.health
    assert health.checksum_errors >= 4 and health.dropped_bytes > 0 and health.state == "ok"


def test_odometry_is_in_the_world_frame_from_the_start_pose():
    robot, _, _, clock = lockstep(start_pose=(1.0, 2.0, math.pi / 2))
    robot.connect()
    for _ in range(10):
        robot.set_velocity(0.2, 0.0)
        clock.sleep(0.1)
        robot.poll()
    odo = robot.latest.odometry
    assert odo.x == pytest.approx(1.0, abs=0.01) and odo.y == pytest.approx(2.2, abs=0.03)
    assert odo.theta == pytest.approx(math.pi / 2, abs=0.01) and odo.v == pytest.approx(0.2)


def test_poll_failure_becomes_a_fault():
    robot, _, link, _ = lockstep()
    robot.connect()
    link.read_error = OSError(5, "Input/output error")
    with pytest.raises(LinkFault, match="Input/output error"):
        robot.poll()
    assert isinstance(robot.fault, OSError) and robot.health.state == "fault"
    with pytest.raises(LinkFault):
        robot.set_velocity(0.1, 0.0)
    robot.close()  # never raises after a fault
    assert [c.command for c in commands_written(link)[-4:]] == [c for c, _ in CLOSE_ORDER]


class PullableCable:
    """A real link whose reads fail once `pulled` is set."""

    def __init__(self, link):
        self.__dict__["_link"], self.__dict__["pulled"] = link, False

    def __getattr__(self, name):
        return getattr(self._link, name)

    def __setattr__(self, name, value):
        if name == "pulled":
            self.__dict__[name] = value
        else:
            setattr(self._link, name, value)

    def read(self, size=1):
        if self.pulled:
            raise OSError(5, "cable pulled")
        return self._link.read(size)


def test_reader_thread_failure_surfaces_as_fault():
    cables = []

    def opener(url, **kwargs):
        cables.append(PullableCable(robot_mod.open_link(url, **kwargs)))
        return cables[0]

    with TcpFixture(FixtureRobot()) as server:
        robot = P3dx(server.url, opener=opener)
        robot.connect()
        robot.wait_sample()
        cables[0].pulled = True
        wait_until(lambda: robot.fault is not None)
        assert robot.health.state == "fault" and "cable pulled" in robot.health.fault
        with pytest.raises(LinkFault, match="cable pulled"):
            robot.set_velocity(0.1, 0.0)
        robot.close()
        wait_until(lambda: server.robot.sent(Command.CLOSE))  # the write side still told the robot


def test_odometry_exception_in_the_reader_is_a_fault(monkeypatch):
    with TcpFixture(FixtureRobot()) as server:
        robot = P3dx(server.url)
        robot.connect()

        def broken(self, sip):
            raise ZeroDivisionError("odometry broke")

        monkeypatch.setattr(robot_mod.OdometryTracker, "update", broken)
        wait_until(lambda: robot.fault is not None)
        with pytest.raises(LinkFault, match="odometry broke"):
            robot.poll()
        robot.close()


def test_peer_hang_up_is_a_fault():
    server = TcpFixture(FixtureRobot())
    with server:
        robot = P3dx(server.url)
        robot.connect()
        robot.wait_sample()
    wait_until(lambda: robot.fault is not None)  # the server is gone: 'socket disconnected'
    assert robot.health.state == "fault"
    robot.close()


# --- stop, e-stop, close -----------------------------------------------------------------------


def test_close_sends_the_closing_sequence_once():
    robot, fixture, link, _ = lockstep()
    robot.connect()
    robot.set_velocity(0.3, 0.2)
    robot.close()
    assert closing_sequence(fixture) == CLOSE_ORDER
    count = len(link.writes)
    robot.close()
    assert len(link.writes) == count and not link.is_open
    assert robot.health.state == "closed"
    with pytest.raises(LinkFault, match="closed"):
        robot.set_velocity(0.1, 0.0)


def test_close_over_tcp_reaches_the_robot():
    with TcpFixture(FixtureRobot()) as server:
        with P3dx(server.url) as robot:
            robot.set_velocity(0.1, 0.0)
        wait_until(lambda: server.robot.state == "nosync")
        assert closing_sequence(server.robot) == CLOSE_ORDER


def test_e_stop_is_latched():
    robot, fixture, _, clock = lockstep()
    robot.connect()
    robot.set_velocity(0.3, 0.3)
    assert robot.e_stop()
    clock.sleep(0.01)
    assert [c.command for _, c in fixture.commands[-4:]] == [Command.E_STOP, Command.VEL, Command.RVEL, Command.ENABLE]
    assert robot.set_velocity(0.3, 0.3) == (0.0, 0.0)
    run_for(robot, clock, 1.0)
    assert all(c.arg == 0 for c in fixture.sent(Command.VEL)[-3:]) and robot.estopped
    robot.close()


def test_stop_sends_zero_and_is_not_latched():
    robot, fixture, _, clock = lockstep()
    robot.connect()
    robot.stop()
    assert robot.set_velocity(0.1, 0.0) == (0.1, 0.0)
    clock.sleep(0.01)
    assert [c.arg for c in fixture.sent(Command.VEL)] == [0, 100]
    robot.close()


def test_atexit_hook_closes_open_robots():
    robot, fixture, _, _ = lockstep()
    robot.connect()
    robot_mod._close_all()
    assert robot.health.state == "closed" and closing_sequence(fixture) == CLOSE_ORDER


def test_calls_before_connect_are_refused():
    robot, *_ = lockstep()
    assert robot.health.state == "connecting" and robot.stale
    with pytest.raises(LinkFault, match="not connected"):
        robot.set_velocity(0.1, 0.0)
    robot.close()


# --- against the emulator (mock_robot) ---------------------------------------------------------


@pytest.fixture
def emulated():
    """One emulated robot in-process as p3dxsim://NAME on a SimClock, stepped by the driver's waits."""
    from mock_robot import Firmware, RobotSettings, inprocess  # noqa: F401 - registers p3dxsim://

    clock = SimClock()
    firmware = Firmware(RobotSettings(name="emu"), clock)
    url = inprocess.register("emu-client-test", firmware)
    yield url, firmware, clock
    inprocess.unregister("emu-client-test")


def test_lockstep_with_the_emulator_drives_and_keeps_alive(emulated):
    url, firmware, clock = emulated
    robot = P3dx(url, clock=clock, threaded=False, start_pose=(0.0, 0.0, 0.0))
    robot.connect()
    for _ in range(30):
        robot.set_velocity(0.3, 0.2)
        clock.sleep(0.1)
        robot.poll()
    x, y, theta = firmware.true_pose
    odo = robot.latest.odometry
    assert (odo.x, odo.y, odo.theta) == pytest.approx((x, y, theta), abs=0.02)  # lags by at most one SIP
    idle_from = clock.now()
    robot.stop()
    run_for(robot, clock, 10.0)
    times = [t for t, _ in firmware.commands(since=idle_from)]
    assert max(b - a for a, b in zip(times, times[1:])) <= 0.5 + 1e-9
    robot.close()
    assert [(c.command, c.arg) for _, c in firmware.commands()[-4:]] == CLOSE_ORDER


def test_emulator_stale_session_over_a_pty_is_closed():
    from mock_robot import Firmware, RobotSettings
    from mock_robot.pty import PtyRobot

    firmware = Firmware(RobotSettings(name="stale"))
    with PtyRobot(firmware) as server:
        crashed = P3dx(server.path, threaded=False, hostbaud=False)
        crashed.connect()
        crashed._close_port()  # the host process dies: no CLOSE, the robot keeps streaming
        before = len(firmware.commands())
        with P3dx(server.path) as robot:
            robot.wait_sample()
        codes = [c.command for t, c in firmware.commands()[before:]]
        codes = codes[codes.index(0):]  # the crashed client's ENABLE may still have been in flight
        assert codes[:2] == [0, Command.CLOSE]  # SYNC0 met SIPs: CLOSE, then a fresh handshake
        assert codes[2:6] == [0, 1, 2, Command.OPEN] and robot.identity.name == "stale"


def test_emulator_over_tcp_in_a_thread():
    from mock_robot import Firmware, RobotSettings
    from mock_robot.tcp import TcpRobotServer

    with TcpRobotServer(Firmware(RobotSettings(name="tcp-emu"))) as server, P3dx(server.url) as robot:
        first = robot.wait_sample()
        robot.set_velocity(0.2, 0.0)
        wait_until(lambda: robot.latest.odometry.v > 0.1 and robot.latest.seq > first.seq + 3)
        assert robot.health.state == "ok"


def test_halt_stops_at_once_and_close_then_lets_the_port_go():
    robot, fixture, link, clock = lockstep()
    robot.connect()
    robot.set_velocity(0.3, 0.1)
    robot.halt()
    clock.sleep(0.01)
    assert closing_sequence(fixture) == CLOSE_ORDER and link.is_open and robot.health.state == "closed"
    writes = len(link.writes)
    robot.halt()
    robot.close()
    assert len(link.writes) == writes and not link.is_open
