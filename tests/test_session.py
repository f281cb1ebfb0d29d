"""The connect sequence on its own (`drivers.session`), over a packet link to the in-process emulator."""

from __future__ import annotations

import pytest

from drivers.clock import SimClock
from drivers.errors import HandshakeError
from drivers.link import open_link
from drivers.session import PacketLink, connect_session
from drivers.sip import Command
from mock_robot import Firmware, RobotSettings, inprocess


@pytest.fixture
def emulator():
    clock = SimClock()
    firmware = Firmware(RobotSettings(name="sess"), clock)
    url = inprocess.register("session-test", firmware)
    link = PacketLink(open_link(url, timeout=0.0), clock, url, 9600)
    yield firmware, link
    link.close()
    inprocess.unregister("session-test")


def test_a_session_is_open_not_enabled_and_says_what_it_found(emulator):
    firmware, link = emulator
    session = connect_session(link)
    assert session.identity.name == "sess" and session.params.subclass == "p3dx"
    assert session.config is not None and session.baud == 9600 and not session.simulator and session.placed is None
    sent = [c.command for _, c in firmware.commands()]
    assert Command.OPEN in sent and Command.CONFIG in sent and Command.ENABLE not in sent  # ENABLE is the caller's


def test_a_session_refuses_another_subclass_than_expected(emulator):
    _, link = emulator
    with pytest.raises(HandshakeError, match="expects 'p3dx-sh'"):
        connect_session(link, subclass="p3dx-sh")
