"""Ground truth in simulated runs: the simulator's true pose beside the filtered one, the true separation
error next to the odometric one, the odometry's drift; nothing of it for a robot that is not a simulator."""

from __future__ import annotations

import csv
import math
from dataclasses import replace
from pathlib import Path

import pytest
from test_recording import synthetic_tick
from test_telemetry import ANSI, rendered

import p3dx_hil.compose.embedded as embedded
from drivers.clock import SimClock
from drivers.sip import Command
from p3dx_hil.compose.runner import run_experiment
from p3dx_hil.config.run import default_config
from p3dx_hil.output.telemetry import plain_line
from p3dx_hil.record.mcap_log import iter_mcap_messages


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


class Witness:
    """A listener: at every tick, the emulators' own true separation error at that instant (the witness)."""

    def __init__(self, fleets):
        self.fleets, self.errors = fleets, []

    def on_tick(self, tick):
        a, b = (r.true_world_pose()[:2] for r in self.fleets[0].robots.values())
        self.errors.append(abs(math.dist(a, b) - 1.0))

    def on_event(self, t, kind, text):
        pass

    def close(self, final, reason):
        pass


def test_true_separation_error_is_what_the_emulators_really_did(tmp_path, monkeypatch):
    """As it will be tried on AMRISim: after step 200 the reported true error is the simulator's within 1 cm."""
    fleets = []
    start = embedded.start_embedded
    monkeypatch.setattr(embedded, "start_embedded", lambda *a, **k: fleets.append(start(*a, **k)) or fleets[-1])
    config = replace(default_config(None), steps=260)
    witness = Witness(fleets)
    result, _fleet = run_experiment(config, clock=SimClock(), run_dir=tmp_path, listeners=[witness])
    assert result.completed and len(witness.errors) == 260
    rows = _rows(tmp_path / "ticks.csv")
    reported = [float(r["true_separation_error"]) for r in rows]
    after = [abs(got - want) for k, (got, want) in enumerate(zip(reported, witness.errors, strict=True), 1) if k > 200]
    assert max(after) < 0.01
    # the truth is not the odometry: with 2 % encoder noise the two part, and the summary says by how much
    summary = result.summary
    drift = summary["odometry_drift"]
    assert set(drift) == {"r0", "r1"} and all(d["max_m"] > 0.005 for d in drift.values())
    true_after = summary["true_separation_error"]["after_step_200"]
    assert true_after["ticks"] == 60
    assert true_after["max_m"] == pytest.approx(max(reported[200:]))
    # the world frames agree: the simulator placed each robot at its configured start pose
    assert (float(rows[0]["r1.true_x"]), float(rows[0]["r1.true_y"])) == pytest.approx((-1.0, -1.5), abs=0.002)
    topics = {topic for topic, _, _ in iter_mcap_messages(tmp_path / "run.mcap")}
    assert {"/r0/true_pose", "/r1/true_pose"} <= topics


def test_a_robot_that_is_not_a_simulator_has_no_truth(tmp_path):
    config = default_config(None)
    robots = (config.robots[0], replace(config.robots[1], simulator=False))
    result, fleet = run_experiment(replace(config, robots=robots, steps=30), clock=SimClock(), run_dir=tmp_path)
    assert result.completed
    rows = _rows(tmp_path / "ticks.csv")
    assert all(math.isnan(float(r["r1.true_x"])) and math.isnan(float(r["r1.drift"])) for r in rows)
    assert all(math.isnan(float(r["true_separation_error"])) for r in rows)  # needs every robot's truth
    assert all(math.isfinite(float(r["r0.true_x"])) for r in rows)
    assert not fleet.robots["r1"].firmware.commands(Command.SIM_SET_POSE)
    summary = result.summary
    assert summary["true_separation_error"] is None and set(summary["odometry_drift"]) == {"r0"}
    topics = {topic for topic, _, _ in iter_mcap_messages(tmp_path / "run.mcap")}
    assert "/r0/true_pose" in topics and "/r1/true_pose" not in topics


def test_dashboard_shows_the_truth_only_when_there_is_one():
    plain = synthetic_tick(120, error=0.05)
    text = ANSI.sub("", rendered(plain))
    assert "true error" not in text and "drift" not in text and "true err" not in plain_line(plain)
    robots = tuple(replace(r, true_x=r.x + 0.01, true_y=r.y, true_theta=r.theta, drift=0.012) for r in plain.robots)
    truthful = replace(plain, robots=robots, true_separation=1.03, true_separation_error=0.03)
    text = ANSI.sub("", rendered(truthful, width=200))
    assert "true error" in text and "3.0 cm" in text and "drift cm" in text and "1.2" in text
    assert "true err 3.0cm drift r0 1.2cm r1 1.2cm" in plain_line(truthful)


def test_four_robot_scenario_on_four_simulator_robots_over_tcp(tmp_path):
    """configs/run/four_robot_mobilesim.yaml, its ports pointed at four emulators that identify as simulators."""
    from drivers.clock import WallClock
    from drivers.sip import decode_sim_set_pose
    from mock_robot.firmware import Firmware
    from mock_robot.settings import RobotSettings
    from mock_robot.tcp import Fleet
    from p3dx_hil.config.run import load_run_config

    config = load_run_config(Path(__file__).resolve().parents[1] / "configs" / "run" / "four_robot_mobilesim.yaml", None)
    assert all(r.port.startswith("socket://127.0.0.1:810") for r in config.robots)
    firmwares = [Firmware(RobotSettings(name="AMRISim", serial="SIM", seed=i)) for i in range(4)]
    with Fleet(firmwares) as fleet:
        robots = tuple(replace(r, port=url) for r, url in zip(config.robots, fleet.urls, strict=True))
        run = replace(config, robots=robots, steps=12, record=replace(config.record, out_dir=tmp_path))
        result, _ = run_experiment(run, clock=WallClock(), run_dir=tmp_path)
    assert result.completed
    for rc, fw in zip(config.robots, firmwares, strict=True):
        ((_, cmd),) = fw.commands(Command.SIM_SET_POSE)
        x, y, th = decode_sim_set_pose(cmd.data).to_si()
        # on the wire: whole mm and whole degrees
        assert (x, y) == pytest.approx(rc.start_pose[:2], abs=5e-4)
        assert th == pytest.approx(rc.start_pose[2], abs=math.radians(0.5))
    rows = _rows(tmp_path / "ticks.csv")
    assert math.isfinite(float(rows[-1]["true_separation_error"]))
    assert {p.name for p in tmp_path.glob("*.wire.jsonl")} == {f"r{i}.wire.jsonl" for i in range(4)}  # captured by default


def test_after_a_move_no_truth_until_a_simstat_shows_the_robot_where_it_was_placed():
    # AMRISim may send one SIMSTAT from before it took SIM_SET_POSE: the truth of the episode's first tick was then
    # the pose before the move, metres off (issue 27, item 4)
    from drivers.decoder import SipDecoder
    from drivers.params import params_for
    from drivers.sip import PacketReader, SimStat, StandardSip, encode_simstat, encode_sip

    def packet(data: bytes):
        return PacketReader().feed(data)[0]

    def simstat(x: float, y: float, th_deg: int):
        return packet(encode_simstat(SimStat(x_mm=round(x * 1000), y_mm=round(y * 1000), th_deg=th_deg)))

    sip = packet(encode_sip(StandardSip(xpos=0, ypos=0, thpos=0)))
    rx = SipDecoder("sim")
    rx.start(params_for("p3dx"), (1.0, 2.0, 0.0))
    rx.placed = (1.0, 2.0, 0.0)  # as P3dx.relocate leaves it on a simulator
    rx.feed(simstat(-2.5, 0.4, 90), 0.0)  # the old pose
    rx.feed(sip, 0.1)
    assert rx.truth is None
    rx.feed(simstat(1.001, 2.0, 0), 0.15)  # the move done
    rx.feed(sip, 0.2)
    assert rx.truth is not None and math.isclose(rx.truth.x, 1.001) and rx.placed is None
    rx.feed(simstat(3.0, 2.0, 0), 0.25)  # from then on, wherever it goes
    rx.feed(sip, 0.3)
    assert math.isclose(rx.truth.x, 3.0)
