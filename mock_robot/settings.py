"""What one emulated robot is: identity, FLASH defaults, motion model, noise, SIP policy.

Defaults reproduce the CONFIG packet of `tests/data/protocol_vectors.json` (accepted by AriaCoda),
so an ARIA client pushes back SETV 1500, SETA 300, SETRV 100, SETRA 100 exactly as seen on the wire.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from enum import Enum

from drivers.params import RobotParams, params_for
from drivers.sip import ConfigPacket, Identity
from mock_robot.kinematics import MotionLimits
from mock_robot.response import RESPONSE_PROFILES, Response


class SipTypePolicy(str, Enum):
    """Which SIP type byte the firmware sends.

    BY_MOTION follows the manual (0x32 stopped, 0x33 moving). ALWAYS_STOPPED follows MobileSim and
    AMRISim (always 0x32), the only type ARIA recognises as a stale session while it re-syncs (as an
    unmodified ARIA client showed on the wire).
    """

    BY_MOTION = "by-motion"
    ALWAYS_STOPPED = "always-0x32"


@dataclass(frozen=True)
class RobotSettings:
    """One robot's identity and FLASH parameters (units as on the wire: mm, mm/s, deg/s, ...)."""

    name: str = "MockP3DX"
    subclass: str = "p3dx"
    robot_class: str = "Pioneer"
    serial: str = "MOCK0001"  # "SIM" makes ARIA treat the robot as a simulator
    firmware_version: str = "MOCK-1.0"
    # absolute maxima ("...Top") and the power-on current values
    trans_vel_top: int = 2200
    rot_vel_top: int = 500
    trans_accel_top: int = 1000
    rot_accel_top: int = 300
    trans_vel_max: int = 1500
    rot_vel_max: int = 100
    trans_accel: int = 300
    trans_decel: int = 300
    rot_accel: int = 100
    rot_decel: int = 100
    sip_cycle_ms: int = 100
    serial_baud: int = 9600  # the serial port's rate at power-on and again after every session (FLASH HostBaud)
    watchdog_ms: int = 2000  # 0 disables the command watchdog (MobileSim only warns)
    ticks_mm: int = 128  # encoder ticks per mm of wheel travel (ENCODER packets)
    sip_type: SipTypePolicy = SipTypePolicy.BY_MOTION
    reported_subclass: str | None = None  # what SYNC2 and CONFIG name if not `subclass` (a model the host may not know)
    answers_config: bool = True  # False: CONFIG is never answered (the packet is optional; old firmware lacks it)
    honours_hostbaud: bool = True  # False: HOSTBAUD is ignored, the port staying at serial_baud
    # sensors and power
    sonar_range_mm: int | None = None  # None: no readings in SIPs; a number: every disc reads it
    sonar_discs: int = 16
    battery_v: float = 12.5
    battery_drain_v_per_h: float = 0.2
    # kinematics
    substep_s: float = 0.01
    encoder_noise: float = 0.0  # relative std of each wheel's measured travel per substep
    slip: float = 0.0  # relative std of each wheel's ground travel against its rotation per substep
    seed: int = 0
    response: Response = RESPONSE_PROFILES["ideal"]  # dead time and drive (mock_robot.response)

    @property
    def params(self) -> RobotParams:
        """Conversion factors of the subclass (refuses an unknown one, as ARIA would)."""
        return params_for(self.subclass)

    @property
    def identity(self) -> Identity:
        return Identity(self.name, self.robot_class, self.reported_subclass or self.subclass)

    @property
    def limits(self) -> MotionLimits:
        """The power-on current limits (SETV/SETA/SETRV/SETRA change them until the session ends)."""
        return MotionLimits(
            self.trans_vel_max, self.rot_vel_max, self.trans_accel, self.trans_decel, self.rot_accel, self.rot_decel
        )

    @property
    def tops(self) -> MotionLimits:
        """The absolute maxima: no SET command goes past them; E_STOP decelerates with them."""
        return MotionLimits(
            self.trans_vel_top, self.rot_vel_top, self.trans_accel_top, self.trans_accel_top,
            self.rot_accel_top, self.rot_accel_top,
        )

    def config(self, current: MotionLimits | None = None) -> ConfigPacket:
        """The CONFIG (0x20) packet reporting `current` limits (default: the power-on ones)."""
        cur = current or self.limits
        return ConfigPacket(
            robot_class=self.robot_class,
            subclass=self.reported_subclass or self.subclass,
            serial=self.serial,
            rot_vel_top=self.rot_vel_top,
            trans_vel_top=self.trans_vel_top,
            rot_accel_top=self.rot_accel_top,
            trans_accel_top=self.trans_accel_top,
            pwm_max=1000,
            name=self.name,
            sip_cycle_ms=self.sip_cycle_ms,
            front_sonar=1,
            rear_sonar=1,
            low_battery=110,
            rev_count=16570,
            watchdog_ms=self.watchdog_ms,
            stall_val=400,
            stall_count=100,
            joy_vel=300,
            joy_rot_vel=50,
            rot_vel_max=int(cur.rot_vel_max),
            trans_vel_max=int(cur.trans_vel_max),
            rot_accel=int(cur.rot_accel),
            rot_decel=int(cur.rot_decel),
            rot_kp=40,
            rot_kv=20,
            trans_accel=int(cur.trans_accel),
            trans_decel=int(cur.trans_decel),
            trans_kp=40,
            trans_kv=30,
            front_bumps=5,
            rear_bumps=5,
            sonar_cycle=40,
            reset_baud=2,  # ARIA sends HOSTBAUD on serial links only when this is 2
            ticks_mm=self.ticks_mm,
            firmware_version=self.firmware_version,
        )

    def numbered(self, index: int) -> RobotSettings:
        """The settings of robot `index` (1-based) of a fleet: its own name, serial and seed."""
        return replace(self, name=f"{self.name}{index}", serial=f"{self.serial}-{index}", seed=self.seed + index)

