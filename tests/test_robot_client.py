"""`drivers.robot.P3dx` against the emulator (mock_robot): lock-step in process on a SimClock, and
over real TCP and pty links."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import drivers.robot as robot_mod
from drivers.clock import SimClock
from drivers.errors import HandshakeError, InputError, LinkFault
from drivers.link import open_link
from drivers.odometry import OdometryTracker
from drivers.robot import LinkSettings, P3dx, SessionOptions, clamp_velocity
from drivers.sip import Command, CommandPacket, encode_command
from helpers import wait_until
from mock_robot import Firmware, RobotSettings, inprocess
from mock_robot.faults import Faults
from mock_robot.firmware import State
from mock_robot.pty import PtyRobot
from mock_robot.response import Response
from mock_robot.tcp import TcpRobotServer
from wire import ARIA_DRIVE, ARIA_OPEN, ARIA_SYNC

# --- helpers -----------------------------------------------------------------------------------

_names = itertools.count()


@pytest.fixture
def emulate():
    """`emulate(settings, faults)`: a robot in process as p3dxsim://NAME on its own SimClock, stepped by
    the driver's waits; (url, firmware, clock). Unregistered after the test."""
    names: list[str] = []

    def make(settings: RobotSettings | None = None, faults: Faults | None = None):
        clock = SimClock()
        firmware = Firmware(settings or RobotSettings(name="Emu"), clock, faults or Faults())
        names.append(f"client-test-{next(_names)}")
        return inprocess.register(names[-1], firmware), firmware, clock

    yield make
    for name in names:
        inprocess.unregister(name)


@pytest.fixture
def lockstep(emulate):
    """`lockstep(settings, faults, **P3dx kwargs)`: an unthreaded P3dx on an emulated robot, both on
    one simulated clock; (robot, firmware, clock). Closed after the test."""
    robots: list[P3dx] = []

    def make(settings: RobotSettings | None = None, faults: Faults | None = None, **kwargs):
        url, firmware, clock = emulate(settings, faults)
        robots.append(P3dx(url, clock=clock, threaded=False, **kwargs))
        return robots[-1], firmware, clock

    yield make
    for robot in robots:
        robot.close()


def run_for(robot: P3dx, clock: SimClock, seconds: float, step: float = 0.1) -> None:
    for _ in range(int(round(seconds / step))):
        clock.sleep(step)
        robot.poll()


def run_until(robot: P3dx, clock: SimClock, t: float, step: float = 0.1) -> None:
    while clock.now() < t - 1e-9:
        clock.sleep(min(step, t - clock.now()))
        robot.poll()


def sent(firmware: Firmware, number: int) -> list[CommandPacket]:
    """What the robot received of one command, in order."""
    return [c for _, c in firmware.commands(number)]


def closing_sequence(firmware: Firmware) -> list[tuple[int, int | None]]:
    return [(c.command, c.arg) for _, c in firmware.commands()[-4:]]


CLOSE_ORDER = [(Command.VEL, 0), (Command.RVEL, 0), (Command.ENABLE, 0), (Command.CLOSE, 1)]

# --- connect -----------------------------------------------------------------------------------


def test_connect_follows_arias_sequence(lockstep):
    robot, firmware, _ = lockstep(RobotSettings(name="Emu", serial="EMU7"))
    identity = robot.connect()
    assert (identity.name, identity.subclass) == ("Emu", "p3dx")
    assert [c.command for _, c in firmware.commands()] == [0, 1, 2, Command.OPEN, Command.CONFIG, Command.SONAR,
                                                           Command.ENABLE]
    assert sent(firmware, Command.SONAR)[-1].arg == 0  # the run reads no sonar: off, the SIPs are shorter
    assert sent(firmware, Command.OPEN)[-1].arg == 1  # [0] is SYNC1, same number
    assert robot.config is not None and robot.config.serial == "EMU7"
    assert not robot.fault and robot.health.state in ("ok", "stale")
    robot.close()


def test_connect_over_tcp_reads_sips_in_a_thread():
    with TcpRobotServer(Firmware(RobotSettings(name="tcp"))) as server, P3dx(server.url) as robot:
        sample = robot.wait_sample()
        wait_until(lambda: robot.latest.seq >= sample.seq + 3)
        assert robot.health.state == "ok" and robot.health.sips >= 4
        assert robot.latest.odometry.x == pytest.approx(0.0, abs=1e-9)  # anchored at the start pose


def test_connect_over_pty_sends_wms2_and_reads_sips():
    firmware = Firmware(RobotSettings(name="pty"))
    with PtyRobot(firmware) as server, P3dx(server.path) as robot:
        robot.wait_sample()
        assert firmware.reader.stats.garbage_bytes >= len(b"WMS2\r")  # the robot skipped ARIA's wake-up
        assert robot.health.state == "ok"


@pytest.mark.parametrize("transport", ["memory", "pty"])
def test_stale_session_is_closed_then_synced(transport, lockstep):
    stale = Faults(stale_session=True)  # at power-on still streaming for a client that died
    if transport == "memory":
        robot, firmware, _ = lockstep(faults=stale)
        robot.connect()
    else:
        firmware = Firmware(RobotSettings(name="stale"), faults=stale)
        with PtyRobot(firmware) as server:
            robot = P3dx(server.path)
            robot.connect()
            robot.close()
    codes = [c.command for _, c in firmware.commands()]
    first_close = codes.index(Command.CLOSE)
    assert codes[:first_close] == [0]  # SYNC0 answered by a SIP of the dead session
    assert codes[first_close + 1 :].count(2) >= 1 and sent(firmware, Command.OPEN)
    assert robot.identity is not None


def test_silent_port_names_port_and_baud(lockstep):
    robot, *_ = lockstep(faults=Faults(disconnect_at=0.0))  # in process: no robot answers, from power-on
    with pytest.raises(HandshakeError) as err:
        robot.connect()
    assert str(err.value) == (
        f"no robot responding on {robot.url} at 9600 baud (no reply to SYNC0 in 6 tries of 1 s; nothing heard)"
    )


def test_noise_only_suggests_a_wrong_baud_rate(lockstep):
    robot, *_ = lockstep(faults=Faults(corrupt_rate=1.0))  # every byte garbled, as a robot at another rate
    with pytest.raises(HandshakeError, match=r"bytes of noise heard: wrong baud rate\?\)$"):
        robot.connect()


def test_unknown_subclass_is_refused_and_closed(lockstep):
    robot, firmware, _ = lockstep(RobotSettings(reported_subclass="box"))
    with pytest.raises(HandshakeError, match="subclass 'box' has no parameters"):
        robot.connect()
    assert firmware.commands()[-1][1].command == Command.CLOSE and firmware.state is State.NOSYNC


def test_expected_subclass_mismatch_is_refused(lockstep):
    robot, *_ = lockstep(RobotSettings(subclass="p3dx"), subclass="p3dx-sh")
    with pytest.raises(HandshakeError, match="expects 'p3dx-sh'"):
        robot.connect()


def test_config_packet_is_optional(lockstep):
    robot, firmware, _ = lockstep(RobotSettings(answers_config=False))
    robot.connect()
    assert robot.config is None
    assert len(sent(firmware, Command.CONFIG)) >= 4  # re-asked every 200 ms for 1 s
    assert sent(firmware, Command.ENABLE)[0].arg == 1


@pytest.mark.parametrize("honour", [True, False])
def test_hostbaud_switch_is_verified_or_reverted(honour):
    firmware = Firmware(RobotSettings(honours_hostbaud=honour))
    with PtyRobot(firmware) as server:
        with P3dx(server.path, hostbaud=True) as robot:
            assert sent(firmware, Command.HOSTBAUD)[0].arg == 2
            assert robot.baud == (38400 if honour else 9600)
            assert robot._link.port.baudrate == robot.baud == firmware.line_baud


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


def received_after(firmware: Firmware, mark: int) -> list[CommandPacket]:
    """What the robot received after its first `mark` commands (in process a write is delivered at once)."""
    return [c for _, c in firmware.commands()[mark:]]


def test_bytes_on_the_wire_decode_to_the_clamped_command(lockstep):
    robot, firmware, _ = lockstep(v_max=0.3, w_max=0.4)
    robot.connect()

    @settings(max_examples=300, deadline=None)
    @given(floats, floats)
    def check(v, w):
        mark = len(firmware.commands())
        sent_v, sent_w = robot.set_velocity(v, w)
        vel, rvel = received_after(firmware, mark)
        assert (vel.command, rvel.command) == (Command.VEL, Command.RVEL)
        assert vel.arg == round(sent_v * 1000) and abs(vel.arg) <= 300
        assert math.radians(rvel.arg) == pytest.approx(sent_w) and abs(rvel.arg) <= 22  # 22 deg/s <= 0.4 rad/s
        cv, cw = clamp_velocity(v, w, 0.3, 0.4)
        assert abs(sent_v - cv) <= 0.0005 + 1e-12
        assert abs(sent_w - cw) <= math.radians(0.5) + 0.02  # nearest whole deg/s, capped at 22
        if math.isnan(v) or math.isnan(w):
            assert (vel.arg, rvel.arg) == (0, 0)

    check()


def test_a_turn_rate_between_whole_degrees_is_kept_on_average(lockstep):
    """RVEL carries whole deg/s: 2.4 deg/s sent as 2 forever would turn 17 % short; the rounding left over
    is carried into the next command, so the mean is what was asked, and zero is still exactly zero."""
    robot, firmware, _ = lockstep()
    robot.connect()

    def rvel_sent(v: float, omega: float) -> int:
        mark = len(firmware.commands())
        robot.set_velocity(v, omega)
        return received_after(firmware, mark)[1].arg

    rvels = [rvel_sent(0.1, math.radians(2.4)) for _ in range(50)]
    assert set(rvels) == {2, 3} and sum(rvels) / len(rvels) == pytest.approx(2.4, abs=0.02)
    mark = len(firmware.commands())
    assert robot.set_velocity(0.1, 0.0) == (0.1, 0.0) and received_after(firmware, mark)[1].arg == 0
    for _ in range(20):  # at the clamp the carry does not wind up: the first command below it is not pushed over
        robot.set_velocity(0.0, 1.0)
    assert rvel_sent(0.0, math.radians(10.0)) in (10, 11)


# --- keep-alive, staleness, faults ---------------------------------------------------------------


def receive_gaps(firmware: Firmware, since: float) -> list[float]:
    times = [t for t, _ in firmware.commands(since=since)]
    return [b - a for a, b in itertools.pairwise(times)]


def test_keep_alive_pulses_at_least_every_500_ms_when_idle(lockstep):
    robot, firmware, clock = lockstep()
    robot.connect()
    start = clock.now()
    run_for(robot, clock, 10.0)
    gaps = receive_gaps(firmware, start)
    assert len(gaps) >= 19 and max(gaps) <= 0.5 + 1e-9
    assert {c.command for _, c in firmware.commands(since=start + 0.1)} == {Command.PULSE}  # after ENABLE


def test_keep_alive_re_sends_the_command_then_zero_when_commands_stop(lockstep):
    robot, firmware, clock = lockstep(command_timeout=2.0)
    robot.connect()
    robot.set_velocity(0.2, 0.1)
    start = clock.now()
    run_for(robot, clock, 10.0)
    assert max(receive_gaps(firmware, start)) <= 0.5 + 1e-9
    vels = [(t, c.arg) for t, c in firmware.commands(Command.VEL, since=start)]
    assert [a for t, a in vels if t < start + 1.9] and all(a == 200 for t, a in vels if t < start + 1.9)
    assert all(a == 0 for t, a in vels if t > start + 2.6)  # a dead control loop cannot keep it driving


def test_staleness_follows_the_sip_stream(lockstep):
    stall = (2.95, 3.65)  # no SIPs for 0.7 s (the slots 3.0 to 3.6), the robot still reading
    robot, firmware, clock = lockstep(faults=Faults(sip_stall=stall))
    robot.connect()
    assert clock.now() - firmware.t0 <= stall[0] - 1.5  # 1.5 s of SIPs, at least, before the stall
    run_until(robot, clock, firmware.t0 + stall[0])
    assert not robot.stale and robot.health.state == "ok" and robot.health.sip_rate_hz == pytest.approx(10, rel=0.2)
    run_until(robot, clock, firmware.t0 + stall[1])
    assert robot.stale and robot.health.state == "stale" and robot.health.last_sip_age > 0.5
    run_until(robot, clock, firmware.t0 + stall[1] + 0.3)
    assert not robot.stale


def test_checksum_errors_are_counted_and_skipped(lockstep):
    robot, _, clock = lockstep(faults=Faults(bad_checksum_every=4))
    robot.connect()
    run_for(robot, clock, 2.0)
    health = robot.health
    assert health.checksum_errors >= 4 and health.dropped_bytes > 0 and health.state == "ok"


INSTANT = Response(trans_accel=1e5, trans_decel=1e5, rot_accel=1e5, rot_decel=1e5)  # a drive without ramps


def test_odometry_is_in_the_world_frame_from_the_start_pose(lockstep):
    robot, firmware, clock = lockstep(RobotSettings(response=INSTANT), start_pose=(1.0, 2.0, math.pi / 2))
    for _, packet in ARIA_SYNC + ARIA_OPEN + ARIA_DRIVE[:1]:  # an earlier session drove it: XPOS is not 0
        firmware.receive(packet)
    for command, arg in ((Command.VEL, 300), (Command.RVEL, 20), (Command.CLOSE, 1)):
        firmware.receive(encode_command(command, arg))
        clock.sleep(1.0)
    x_mm, y_mm, theta = firmware.odometry
    assert math.hypot(x_mm, y_mm) > 200 and abs(theta) > 0.3  # the host must not read XPOS as absolute
    robot.connect()
    for _ in range(10):
        robot.set_velocity(0.2, 0.0)
        clock.sleep(0.1)
        robot.poll()
    odo = robot.latest.odometry
    assert odo.x == pytest.approx(1.0, abs=0.01) and odo.y == pytest.approx(2.2, abs=0.03)
    assert odo.theta == pytest.approx(math.pi / 2, abs=0.01) and odo.v == pytest.approx(0.2)


def test_poll_failure_becomes_a_fault(lockstep):
    cables = []

    def opener(url, **kwargs):
        cables.append(PullableCable(open_link(url, **kwargs)))
        return cables[-1]

    robot, firmware, _ = lockstep(opener=opener)
    robot.connect()
    cables[0].error = OSError(5, "Input/output error")
    with pytest.raises(LinkFault, match="Input/output error"):
        robot.poll()
    assert isinstance(robot.fault, OSError) and robot.health.state == "fault"
    with pytest.raises(LinkFault):
        robot.set_velocity(0.1, 0.0)
    robot.close()  # never raises after a fault
    assert [c for c, _ in closing_sequence(firmware)] == [c for c, _ in CLOSE_ORDER]  # the write side still works


class PullableCable:
    """A real link whose reads raise `error` once it is set (a pulled cable, a dead adapter)."""

    def __init__(self, link):
        self.__dict__["_link"], self.__dict__["error"] = link, None

    def __getattr__(self, name):
        return getattr(self._link, name)

    def __setattr__(self, name, value):
        if name == "error":
            self.__dict__[name] = value
        else:
            setattr(self._link, name, value)

    def read(self, size=1):
        if self.error is not None:
            raise self.error
        return self._link.read(size)


def test_reader_thread_failure_surfaces_as_fault():
    cables = []

    def opener(url, **kwargs):
        cables.append(PullableCable(robot_mod.open_link(url, **kwargs)))
        return cables[0]

    firmware = Firmware(RobotSettings(name="cable"))
    with TcpRobotServer(firmware) as server:
        robot = P3dx(server.url, opener=opener)
        robot.connect()
        robot.wait_sample()
        cables[0].error = OSError(5, "cable pulled")
        wait_until(lambda: robot.fault is not None)
        assert robot.health.state == "fault" and "cable pulled" in robot.health.fault
        with pytest.raises(LinkFault, match="cable pulled"):
            robot.set_velocity(0.1, 0.0)
        robot.close()
        wait_until(lambda: sent(firmware, Command.CLOSE))  # the write side still told the robot


def test_odometry_exception_in_the_reader_is_a_fault(monkeypatch):
    with TcpRobotServer(Firmware(RobotSettings(name="odo"))) as server:
        robot = P3dx(server.url)
        robot.connect()

        def broken(self, sip):
            raise ZeroDivisionError("odometry broke")

        monkeypatch.setattr(OdometryTracker, "update", broken)
        wait_until(lambda: robot.fault is not None)
        with pytest.raises(LinkFault, match="odometry broke"):
            robot.poll()
        robot.close()


def test_peer_hang_up_is_a_fault():
    with TcpRobotServer(Firmware(RobotSettings(name="gone"))) as server:
        robot = P3dx(server.url)
        robot.connect()
        robot.wait_sample()
    wait_until(lambda: robot.fault is not None)  # the server is gone: 'socket disconnected'
    assert robot.health.state == "fault"
    robot.close()


# --- stop, e-stop, close -----------------------------------------------------------------------


def test_close_sends_the_closing_sequence_once(lockstep):
    robot, firmware, _ = lockstep()
    robot.connect()
    robot.set_velocity(0.3, 0.2)
    robot.close()
    assert closing_sequence(firmware) == CLOSE_ORDER
    count = len(firmware.commands())
    robot.close()
    assert len(firmware.commands()) == count and not firmware.attached  # nothing more, and the port let go
    assert robot.health.state == "closed"
    with pytest.raises(LinkFault, match="closed"):
        robot.set_velocity(0.1, 0.0)


def test_close_over_tcp_reaches_the_robot():
    firmware = Firmware(RobotSettings(name="bye"))
    with TcpRobotServer(firmware) as server:
        with P3dx(server.url) as robot:
            robot.set_velocity(0.1, 0.0)
        wait_until(lambda: firmware.state is State.NOSYNC)
        assert closing_sequence(firmware) == CLOSE_ORDER


def test_e_stop_is_latched(lockstep):
    robot, firmware, clock = lockstep()
    robot.connect()
    robot.set_velocity(0.3, 0.3)
    assert robot.e_stop()
    assert [c.command for _, c in firmware.commands()[-4:]] == [Command.E_STOP, Command.VEL, Command.RVEL,
                                                               Command.ENABLE]
    assert robot.set_velocity(0.3, 0.3) == (0.0, 0.0)
    run_for(robot, clock, 1.0)
    assert all(c.arg == 0 for c in sent(firmware, Command.VEL)[-3:])
    robot.close()


def test_stop_sends_zero_and_is_not_latched(lockstep):
    robot, firmware, _ = lockstep()
    robot.connect()
    robot.stop()
    assert robot.set_velocity(0.1, 0.0) == (0.1, 0.0)
    assert [c.arg for c in sent(firmware, Command.VEL)] == [0, 100]
    robot.close()


def test_atexit_hook_closes_open_robots(lockstep):
    robot, firmware, _ = lockstep()
    robot.connect()
    robot_mod._close_all()
    assert robot.health.state == "closed" and closing_sequence(firmware) == CLOSE_ORDER


def test_calls_before_connect_are_refused(lockstep):
    robot, *_ = lockstep()
    assert robot.health.state == "connecting" and robot.stale
    with pytest.raises(LinkFault, match="not connected"):
        robot.set_velocity(0.1, 0.0)
    robot.close()


def test_halt_stops_at_once_and_close_then_lets_the_port_go(lockstep):
    robot, firmware, _ = lockstep()
    robot.connect()
    robot.set_velocity(0.3, 0.1)
    robot.halt()
    assert closing_sequence(firmware) == CLOSE_ORDER and firmware.attached and robot.health.state == "closed"
    count = len(firmware.commands())
    robot.halt()
    robot.close()
    assert len(firmware.commands()) == count and not firmware.attached


# --- driving the emulator, a crashed client -----------------------------------------------------


def test_lockstep_with_the_emulator_drives_and_keeps_alive(lockstep):
    robot, firmware, clock = lockstep(start_pose=(0.0, 0.0, 0.0))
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
    assert max(receive_gaps(firmware, idle_from)) <= 0.5 + 1e-9
    robot.close()
    assert closing_sequence(firmware) == CLOSE_ORDER


def test_emulator_stale_session_over_a_pty_is_closed():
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
    with TcpRobotServer(Firmware(RobotSettings(name="tcp-emu"))) as server, P3dx(server.url) as robot:
        first = robot.wait_sample()
        robot.set_velocity(0.2, 0.0)
        wait_until(lambda: robot.latest.odometry.v > 0.1 and robot.latest.seq > first.seq + 3)
        assert robot.health.state == "ok"


def test_settings_come_grouped_or_field_by_field():
    link, session = LinkSettings(baud=38400, stale_after=0.8), SessionOptions(v_max=0.3, start_pose=(1.0, 0.0, 0.0))
    robot = P3dx("p3dxsim://nobody", link, session, baud=19200, clock=SimClock())
    assert robot.settings == LinkSettings(baud=19200, stale_after=0.8) and robot.options == session
    assert robot.baud == 19200 and robot.stale_after == 0.8 and not robot.threaded
    with pytest.raises(TypeError, match="unexpected keyword arguments: bogus"):
        P3dx("p3dxsim://nobody", bogus=1)


def test_close_reports_what_the_robot_showed_of_the_stop(lockstep):
    robot, firmware, clock = lockstep()
    robot.connect()
    run_for(robot, clock, 0.5)
    robot.close()  # the emulator ends its SIP stream on CLOSE
    assert robot.stop_report == f"{robot.url}: stop confirmed: no SIP for 0.25 s after 1 stop(s) (the robot took CLOSE)"
    hung, firmware, clock = lockstep(faults=Faults(sips_stop_after=3), name="hung")
    hung.connect()
    run_for(hung, clock, 1.0)
    hung.close()  # silence after the stop proves nothing when there was silence before it
    assert hung.stop_report.startswith("hung: stop sent, not confirmed: no SIP came for ")
    assert closing_sequence(firmware) == CLOSE_ORDER
