"""The stop: once it has begun nothing but the stop reaches the robot, whoever else was writing.

Over a pty, as over a serial line, the robot reads what follows a CLOSE (a TCP emulator hangs up on
CLOSE and would hide it)."""

from __future__ import annotations

import threading
import time

import drivers.robot as robot_mod
from drivers.errors import LinkFault
from drivers.link import open_link
from drivers.robot import P3dx
from drivers.sip import Command, PacketReader, decode_command
from mock_robot import Firmware, RobotSettings
from mock_robot.pty import PtyRobot
from wire import STOP, from_the_stop, motion_after_the_stop


class HeldWrites:
    """A real link whose writes of motion wait `hold` seconds before they go out: a thread preempted
    in the middle of its write. `motion` is set while such a write is being held."""

    def __init__(self, link, hold: float) -> None:
        self.__dict__.update(_link=link, hold=hold, motion=threading.Event())

    def __getattr__(self, name):
        return getattr(self._link, name)

    def __setattr__(self, name, value):
        setattr(self._link, name, value)

    def write(self, data: bytes) -> int:
        commands = [decode_command(p) for p in PacketReader().feed(data)]
        if any(c.command in (Command.VEL, Command.RVEL) and c.arg for c in commands):
            self.motion.set()
            time.sleep(self.hold)
            self.motion.clear()
        return self._link.write(data)


def _connected(server: PtyRobot, hold: float) -> tuple[P3dx, HeldWrites]:
    links: list[HeldWrites] = []

    def opener(url, **kwargs):
        links.append(HeldWrites(open_link(url, **kwargs), hold))
        return links[-1]

    robot = P3dx(server.path, opener=opener)
    robot.connect()
    robot.wait_sample()
    return robot, links[0]


def _only_the_stop_after_it(firmware: Firmware) -> None:
    time.sleep(0.2)  # the emulator's reader takes the last bytes
    sent = from_the_stop(firmware)
    assert sent[:len(STOP)] == STOP and (Command.CLOSE, 1) in sent, sent
    assert not motion_after_the_stop(firmware), sent


def test_the_keep_alive_in_the_middle_of_a_write_never_follows_the_stop(monkeypatch):
    monkeypatch.setattr(robot_mod, "REFRESH_S", 0.0)  # the keep-alive re-sends the command on every pass
    for trial in range(3):
        firmware = Firmware(RobotSettings(name=f"keepalive{trial}"))
        with PtyRobot(firmware) as server:
            robot, link = _connected(server, hold=0.01 * (trial + 1))
            robot.set_velocity(0.3, 0.2)
            assert link.motion.wait(5.0)  # the keep-alive thread is in the middle of writing it again
            robot.close()
            _only_the_stop_after_it(firmware)


def test_a_tick_that_checked_the_link_before_the_stop_never_follows_it():
    """The tick is held between its check of the link and its write until the stop has gone out (or
    0.3 s, if the stop has to wait for the tick): a preempted control thread."""
    firmware = Firmware(RobotSettings(name="tick"))
    with PtyRobot(firmware) as server:
        robot, _link = _connected(server, hold=0.0)
        checked, halted = threading.Event(), threading.Event()
        real_check = robot._check_usable

        def check_then_stall() -> None:
            real_check()
            if threading.current_thread() is tick:
                checked.set()
                halted.wait(0.3)

        robot._check_usable = check_then_stall  # type: ignore[method-assign]

        def ticks() -> None:
            try:
                while True:
                    robot.set_velocity(0.3, 0.2)
            except LinkFault:
                pass  # the stop began: refused from then on

        tick = threading.Thread(target=ticks)
        tick.start()
        assert checked.wait(5.0)
        robot.halt()
        halted.set()
        tick.join(5.0)
        robot.close()
        _only_the_stop_after_it(firmware)
