"""The emulator against a recorded AMRISim session: the recorded commands replayed at their recorded
ticks, the emulator's SIP velocities compared row by row with the simulator's (tests/data/amrisim).

Tolerances: v within 5 mm/s on every row (a sixth of one SIP's ramp step, 30 mm/s; the residual is
the wheels' 1 mm/s rounding), omega within 2.5 deg/s on every row and within 1.5 deg/s on all but
one. The one: Stage applies its 2.9 deg/s snap only at its 100 ms updates, the emulator's drive
continuously, so a snap may land one SIP early (-9 -> +3 deg/s shows 1 then 3 in AMRISim, 3 at once
in the emulator). The `ideal` profile answers one to two SIPs early and must fail the comparison.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from drivers.robot import wire_velocity
from drivers.sip import Command, PacketType, decode_sip
from mock_robot import RobotSettings
from mock_robot.response import RESPONSE_PROFILES, Response
from wire import sim_robot

RECORDING = Path(__file__).parent / "data" / "amrisim" / "step_profile.csv"
V_TOL = 0.005  # m/s
W_TOL = math.radians(2.5)  # rad/s, every row
W_CLOSE = math.radians(1.5)  # rad/s, all rows but W_OUTLIERS
W_OUTLIERS = 1


@dataclass
class Errors:
    v: np.ndarray  # emulator - recording, m/s, one per CSV row
    w: np.ndarray  # rad/s

    def within_tolerance(self) -> bool:
        return (np.abs(self.v).max() <= V_TOL and np.abs(self.w).max() <= W_TOL
                and int(np.sum(np.abs(self.w) > W_CLOSE)) <= W_OUTLIERS)

    def summary(self) -> str:
        rms = lambda e: float(np.sqrt(np.mean(e**2)))  # noqa: E731
        return (f"v max {np.abs(self.v).max() * 1000:.1f} rms {rms(self.v) * 1000:.1f} mm/s, "
                f"omega max {math.degrees(np.abs(self.w).max()):.1f} rms {math.degrees(rms(self.w)):.2f} deg/s")


def recording() -> list[dict[str, float]]:
    with RECORDING.open(newline="") as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def replay(response: Response, lead_s: float) -> Errors:
    """Tick as the recording's client did, `lead_s` before each SIP: read the latest SIP, then send
    the row's VEL and RVEL through the real codec."""
    rows = recording()
    r = sim_robot(RobotSettings(response=response))
    r.connect()  # OPEN at t = 0: SIP slots at k * 0.1 s
    params = r.firmware.params
    t0 = 1.0 - lead_s
    latest = None
    ev, ew = [], []
    for row in rows:
        r.clock.advance(t0 + row["t"] - r.clock.now())
        for packet in r.sent.take():
            if packet.id in (PacketType.SIP_STOPPED, PacketType.SIP_MOVING):
                latest = decode_sip(packet)
        assert latest is not None
        v = (latest.lvel + latest.rvel) / 2.0 * params.vel_conv_mm_s / 1000.0
        w = math.radians(latest.rotvel_x10 / 10.0)
        ev.append(v - row["v"])
        ew.append(w - row["omega"])
        vel, rvel, _ = wire_velocity(row["v_cmd"], row["omega_cmd"])  # no carry: the recorded client rounded
        r.command(Command.VEL, vel)
        r.command(Command.RVEL, rvel)
    return Errors(np.array(ev), np.array(ew))


@pytest.mark.parametrize("lead_s", [0.006, 0.089])  # the recorded range of command-to-next-SIP
def test_amrisim_profile_matches_the_recorded_session(lead_s):
    errors = replay(RESPONSE_PROFILES["amrisim"], lead_s)
    assert errors.within_tolerance(), errors.summary()
    assert np.sqrt(np.mean(errors.v**2)) < 0.001 and np.sqrt(np.mean(errors.w**2)) < math.radians(0.25)


@pytest.mark.parametrize("lead_s", [0.006, 0.089])
def test_ideal_profile_does_not(lead_s):
    errors = replay(RESPONSE_PROFILES["ideal"], lead_s)
    assert not errors.within_tolerance(), errors.summary()
    assert np.abs(errors.v).max() > 0.04 and np.abs(errors.w).max() > math.radians(15)


@pytest.mark.parametrize("dead_time_ms", [0, 200])
def test_a_dead_time_one_cycle_off_does_not_either(dead_time_ms):
    assert not replay(RESPONSE_PROFILES["amrisim"].with_dead_time(dead_time_ms), 0.05).within_tolerance()
