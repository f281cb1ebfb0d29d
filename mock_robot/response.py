"""How fast an emulated robot answers a motion command: dead time, cycle latching, the ramps it uses.

A real controller or a simulator does not obey a VEL the instant its last byte arrives: it latches
setpoints in its servo loop, and its drive may accelerate otherwise than CONFIG reports. `ideal` is a
zero-lag drive (the firmware as first written); `amrisim` is fitted to a recorded AMRISim session
(tests/data/amrisim): a setpoint takes effect at the first SIP slot at least 100 ms after it is
received, so the first SIP to show it is the 2nd after the command (0.20-0.29 s later, as recorded);
translation decelerates at 600 mm/s^2 though CONFIG says 300; both axes follow Stage's velocity law.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from mock_robot.kinematics import MotionLimits


@dataclass(frozen=True)
class Response:
    """Lag and drive of one robot. Accelerations left None are the current (CONFIG/SET*) ones."""

    dead_time_ms: float = 0.0  # a motion setpoint takes effect this long after receipt
    on_cycle: bool = False  # ... and then only at a SIP slot (a simulator's update loop)
    stage_ramp: bool = False  # Stage's (MobileSim/AMRISim) velocity law instead of a plain ramp
    trans_accel: float | None = None  # mm/s^2 the drive really uses
    trans_decel: float | None = None
    rot_accel: float | None = None  # deg/s^2
    rot_decel: float | None = None

    @property
    def lags(self) -> bool:
        return self.dead_time_ms > 0 or self.on_cycle

    def with_dead_time(self, ms: float) -> Response:
        """The same drive with another dead time (lag sweeps)."""
        if ms < 0:
            raise ValueError(f"dead time must be >= 0 ms, got {ms}")
        return replace(self, dead_time_ms=float(ms))

    def drive_limits(self, current: MotionLimits) -> MotionLimits:
        """The limits the drive integrates with: `current` with this response's overrides."""
        overrides = {k: v for k in ("trans_accel", "trans_decel", "rot_accel", "rot_decel")
                     if (v := getattr(self, k)) is not None}
        return current.with_(**overrides) if overrides else current


RESPONSE_PROFILES: dict[str, Response] = {
    "ideal": Response(),
    "amrisim": Response(dead_time_ms=100.0, on_cycle=True, stage_ramp=True, trans_decel=600.0),
}


def with_dead_time(ms: float, profile: str = "amrisim") -> Response:
    """A named profile with another dead time, e.g. `with_dead_time(250)` for a lag sweep."""
    return RESPONSE_PROFILES[profile].with_dead_time(ms)
