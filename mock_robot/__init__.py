"""Robot side of the P3-DX wire: a firmware emulator over TCP, a pty or an in-process link."""

import serial

from mock_robot.faults import Faults
from mock_robot.firmware import Counters, Firmware, State
from mock_robot.settings import RobotSettings, SipTypePolicy

if "mock_robot" not in serial.protocol_handler_packages:
    serial.protocol_handler_packages.append("mock_robot")  # p3dxsim://NAME

__all__ = ["Counters", "Faults", "Firmware", "RobotSettings", "SipTypePolicy", "State"]
