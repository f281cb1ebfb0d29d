"""The run folder: written as the run goes, readable after a crash, statistics right on known data.

`synthetic_tick` / `record_run` are shared with test_telemetry and test_plots.
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader

from p3dx_hil.core.snapshot import RobotSnapshot, TickSnapshot, separation_measures
from p3dx_hil.record import CONFIG_YAML, EVENTS_LOG, RUN_MCAP, SUMMARY_JSON, TICKS_CSV
from p3dx_hil.record.folder import RunRecorder, new_run_dir
from p3dx_hil.record.mcap_log import iter_mcap_messages

NAMES = ("r0", "r1")
CIRCLE_FROM = 351  # the test reference: straight at 0.1 m/s for steps 1..350, then a 1 m circle


def reference(step: int) -> tuple[tuple[float, float], str]:
    t = step * 0.1
    if step < CIRCLE_FROM:
        return (0.1 * t, 0.0), "straight"
    angle = 0.1 * (t - 35.0)
    return (3.5 + math.sin(angle), 1.0 - math.cos(angle)), "circle"


def synthetic_tick(
    step: int,
    *,
    steps_total: int = 500,
    error: float = 0.02,
    link: str = "ok",
    sip_age_s: float = 0.05,
    stop_reason: str | None = None,
) -> TickSnapshot:
    """Robot r0 on the reference, r1 at (1 + error) m to its right."""
    (x, y), phase = reference(step)
    positions = [(x, y), (x, y - 1.0 - error)]
    measures = separation_measures(positions, [(0.0, 0.0), (0.0, -1.0)])
    robots = tuple(
        RobotSnapshot(
            name=name, x=px, y=py, theta=0.0, v=0.1, omega=0.0, v_cmd=0.1, omega_cmd=0.0, battery_v=12.6,
            motors_enabled=True, sip_rate_hz=10.0, sips_received=step, checksum_errors=i, dropped_bytes=2 * i,
            sip_age_s=sip_age_s if i == 1 else 0.05, e_norm=abs(error), link=link if i == 1 else "ok",
            pose_age_s=math.nan if step == 1 else 0.001 * (step % 7),  # no command before the first tick's
        )
        for i, (name, (px, py)) in enumerate(zip(NAMES, positions, strict=True))
    )
    return TickSnapshot(
        step=step, steps_total=steps_total, t=step * 0.1, robots=robots, reference=(x, y), phase=phase,
        separation=measures.separation, min_separation=measures.min_separation,
        separation_error=measures.separation_error, min_separation_so_far=measures.min_separation,
        deadline_misses=step // 100, stop_reason=stop_reason,
    )


START_UTC_NS = 1_797_365_000_123_456_789  # 2026-12-15T...: the run's first tick, in wall-clock UTC


def record_run(run_dir: Path, steps: int = 500) -> dict:
    """A whole synthetic run, the last tick carrying its stop reason as the run loop's does."""
    with RunRecorder(run_dir, {"controller": "two_robot_1m"}, NAMES, source="test.yaml") as recorder:
        recorder.event(0.0, "connect", "r0 on embedded")
        recorder.start(START_UTC_NS)
        for step in range(1, steps + 1):
            recorder.record(synthetic_tick(step, stop_reason="steps done" if step == steps else None))
        return recorder.finish("steps done")


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_a_finished_run_reads_back(tmp_path: Path) -> None:
    summary = record_run(tmp_path, steps=30)
    rows = read_csv(tmp_path / TICKS_CSV)
    assert len(rows) == 30
    assert rows[4]["step"] == "5" and float(rows[4]["r1.y"]) == pytest.approx(-1.02)
    assert rows[0]["r0.motors_enabled"] == "1" and rows[0]["r1.link"] == "ok" and rows[0]["stop_reason"] == ""
    events = (tmp_path / EVENTS_LOG).read_text().splitlines()
    assert [line.split()[2] for line in events] == ["connect", "stop"]
    assert events[-1].endswith("stop     steps done")
    assert json.loads((tmp_path / SUMMARY_JSON).read_text()) == summary
    assert summary["finished"] and summary["stop_reason"] == "steps done" and summary["steps_done"] == 30
    assert yaml.safe_load((tmp_path / CONFIG_YAML).read_text()) == {"controller": "two_robot_1m"}
    with open(tmp_path / RUN_MCAP, "rb") as f:
        reader = make_reader(f)
        topics = {c.topic: reader.get_summary().schemas[c.schema_id].name
                  for c in reader.get_summary().channels.values()}
        messages = list(reader.iter_messages())
    assert topics["/r0/pose"] == topics["/r1/pose"] == "foxglove.PoseInFrame"
    assert topics["/events"] == "foxglove.Log"
    assert {"/r0/telemetry", "/r1/telemetry", "/formation", "/reference/pose"} <= set(topics)
    assert len(messages) == 30 * 6 + 2
    assert list(iter_mcap_messages(tmp_path / RUN_MCAP))[-1][2]["message"] == "steps done"


def test_mcap_pose_and_telemetry_content(tmp_path: Path) -> None:
    record_run(tmp_path, steps=3)
    by_topic: dict[str, list] = {}
    for topic, log_time, payload in iter_mcap_messages(tmp_path / RUN_MCAP):
        by_topic.setdefault(topic, []).append((log_time, payload))
    log_time, pose = by_topic["/r1/pose"][1]  # t = 0.2 s: UTC of the start plus 0.2 s, not 1970
    assert log_time == START_UTC_NS + 200_000_000
    assert pose["timestamp"] == {"sec": 1_797_365_000, "nsec": 323_456_789}
    assert "/r1/true_pose" not in by_topic  # no simulator: no truth
    assert pose["frame_id"] == "world" and pose["pose"]["position"]["y"] == pytest.approx(-1.02)
    assert pose["pose"]["orientation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    telemetry = by_topic["/r1/telemetry"][2][1]
    assert telemetry["step"] == 3 and telemetry["v_cmd"] == 0.1 and telemetry["checksum_errors"] == 1
    formation = by_topic["/formation"][0][1]
    assert formation["separation"] == pytest.approx(1.02) and formation["phase"] == "straight"


CRASHING_RUN = textwrap.dedent(
    """
    import os, sys
    sys.path.insert(0, {tests!r})
    from test_recording import NAMES, synthetic_tick
    from p3dx_hil.record.folder import RunRecorder
    recorder = RunRecorder({run_dir!r}, {{"controller": "two_robot_1m"}}, NAMES, source="crash.yaml")
    recorder.event(0.0, "connect", "both robots")
    for step in range(1, 26):
        recorder.record(synthetic_tick(step))
    recorder.event(2.5, "fault", "r1 link stale")
    os._exit(3)  # a crash: no finish, no close, no atexit, no flush beyond what the recorder did
    """
)


def test_a_crashed_run_leaves_everything_readable(tmp_path: Path) -> None:
    script = CRASHING_RUN.format(tests=str(Path(__file__).parent), run_dir=str(tmp_path))
    assert subprocess.run([sys.executable, "-c", script], timeout=60).returncode == 3
    assert [row["step"] for row in read_csv(tmp_path / TICKS_CSV)] == [str(k) for k in range(1, 26)]
    assert (tmp_path / EVENTS_LOG).read_text().splitlines()[-1].endswith("fault    r1 link stale")
    summary = json.loads((tmp_path / SUMMARY_JSON).read_text())
    assert not summary["finished"] and summary["stop_reason"] is None and summary["steps_done"] == 20
    with open(tmp_path / RUN_MCAP, "rb") as f, pytest.raises(Exception):  # noqa: B017 - mcap's reader names no error type
        list(make_reader(f).iter_messages())  # no footer: the indexed reader gives up
    messages = list(iter_mcap_messages(tmp_path / RUN_MCAP))
    assert len(messages) == 25 * 6 + 2
    assert messages[-1][0] == "/events" and messages[-1][2]["level"] == 4
    assert [m[2]["step"] for m in messages if m[0] == "/formation"] == list(range(1, 26))
    assert not list(tmp_path.glob("*.tmp"))


def test_summary_statistics_on_known_data(tmp_path: Path) -> None:
    with RunRecorder(tmp_path, {}, NAMES, mcap=False) as recorder:
        for step in range(1, 501):
            straight = step < CIRCLE_FROM
            error = 0.01 if straight else (0.03 if step % 2 else 0.04)
            recorder.record(synthetic_tick(step, error=error, sip_age_s=0.3 if step == 400 else 0.05,
                                           link="stale" if step in (400, 401) else "ok"))
    summary = recorder.summary
    assert not (tmp_path / RUN_MCAP).exists()
    separation = summary["separation_error"]
    circle_rms = math.sqrt((0.03**2 + 0.04**2) / 2)
    assert separation["by_phase"]["straight"] == {"rms_m": pytest.approx(0.01), "max_m": pytest.approx(0.01),
                                                  "ticks": 350}
    assert separation["by_phase"]["circle"] == {"rms_m": pytest.approx(circle_rms), "max_m": pytest.approx(0.04),
                                                "ticks": 150}
    assert separation["last_150_steps"]["rms_m"] == pytest.approx(circle_rms)
    assert separation["after_step_200"] == {"rms_m": pytest.approx(math.sqrt((150 * 0.01**2 + 75 * 0.03**2
                                                                             + 75 * 0.04**2) / 300)),
                                            "max_m": pytest.approx(0.04), "ticks": 300}
    assert summary["min_separation_m"] == pytest.approx(1.01)
    assert summary["deadline_misses"] == 5 and summary["steps_done"] == 500 and summary["duration_s"] == 50.0
    assert summary["stop_reason"] == "ended"
    r1 = summary["links"]["r1"]
    assert r1 == {"sips_received": 500, "mean_sip_rate_hz": pytest.approx(10.0), "checksum_errors": 1,
                  "dropped_bytes": 2, "max_sip_age_s": 0.3, "max_pose_age_s": pytest.approx(0.006),
                  "unhealthy_ticks": 2, "final_link": "ok",
                  "dead_time_s": None}


def test_summary_is_rewritten_during_the_run_and_skips_undefined_errors(tmp_path: Path) -> None:
    recorder = RunRecorder(tmp_path, {}, NAMES, mcap=False, summary_every=10)
    read = lambda: json.loads((tmp_path / SUMMARY_JSON).read_text())  # noqa: E731
    assert read()["steps_done"] == 0
    for step in range(1, 16):
        recorder.record(synthetic_tick(step))
        if step == 1:
            assert read()["steps_done"] == 1
    assert read()["steps_done"] == 10
    tick = synthetic_tick(16)
    recorder.record(TickSnapshot(**{**tick.__dict__, "separation_error": math.nan, "min_separation": math.inf}))
    summary = recorder.finish()
    assert summary["separation_error"]["all"]["ticks"] == 15 and summary["steps_done"] == 16


def test_finish_is_idempotent_and_runs_after_an_exception(tmp_path: Path) -> None:
    with pytest.raises(ZeroDivisionError):
        with RunRecorder(tmp_path, {}, NAMES) as recorder:
            recorder.record(synthetic_tick(1))
            raise ZeroDivisionError("division by zero")
    assert recorder.summary["stop_reason"] == "error: ZeroDivisionError: division by zero"
    assert recorder.finish("again") is recorder.summary
    assert (tmp_path / EVENTS_LOG).read_text().count(" stop ") == 1
    with open(tmp_path / RUN_MCAP, "rb") as f:
        assert len(list(make_reader(f).iter_messages())) == 7
    with pytest.raises(RuntimeError):
        recorder.record(synthetic_tick(2))


def test_a_tick_with_other_robots_is_refused(tmp_path: Path) -> None:
    with RunRecorder(tmp_path, {}, ("r0", "rX"), mcap=False) as recorder, pytest.raises(ValueError):
        recorder.record(synthetic_tick(1))


def test_new_run_dir_never_reuses_a_folder(tmp_path: Path) -> None:
    first, second = new_run_dir(tmp_path / "runs"), new_run_dir(tmp_path / "runs")
    assert first != second and first.is_dir() and second.is_dir()
    assert second.name.startswith(first.name[:15]) and len(first.name) == 15


def test_separation_measures_for_four_robots() -> None:
    positions = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.2), (-1.0, 1.0)]
    offsets = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
    measures = separation_measures(positions, offsets, neighbour_pairs=[(1, 0), (1, 2), (2, 3)])
    assert measures.min_separation == pytest.approx(2.0)
    assert measures.separation == measures.min_separation
    assert measures.separation_error == pytest.approx(0.2)
    assert separation_measures([(0, 0), (0, 1.1)], [(0, 0), (0, 1)]).separation == pytest.approx(1.1)
    assert separation_measures([(0, 0)], [(0, 0)]).min_separation == math.inf
