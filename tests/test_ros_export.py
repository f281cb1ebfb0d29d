"""`p3dx-hil export`: a run folder as ROS bags, read back with the rosbags library (no ROS needed), checked
against the run's own ticks.csv and events.log; the formation's topics from a tick; `--ros` without rospy."""

from __future__ import annotations

import csv
import importlib.util
import json
import math
from pathlib import Path

import pytest

from p3dx_hil.cli import main
from p3dx_hil.core.snapshot import RobotSnapshot, TickSnapshot
from p3dx_hil.ros.formation import WARN, FormationTopics, Stamp

STEPS = 40
TOPICS = {
    "/tf": "tf2_msgs/msg/TFMessage", "/tf_static": "tf2_msgs/msg/TFMessage",
    "/formation/reference": "geometry_msgs/msg/PointStamped", "/formation/separation": "std_msgs/msg/Float64",
    "/formation/separation_error": "std_msgs/msg/Float64", "/formation/true_separation_error": "std_msgs/msg/Float64",
    **{f"/{r}/RosAria/pose": "nav_msgs/msg/Odometry" for r in ("r0", "r1")},
    **{f"/{r}/RosAria/battery_voltage": "std_msgs/msg/Float64" for r in ("r0", "r1")},
    **{f"/{r}/RosAria/motors_state": "std_msgs/msg/Bool" for r in ("r0", "r1")},
    **{f"/{r}/command": "geometry_msgs/msg/TwistStamped" for r in ("r0", "r1")},
    **{f"/{r}/controlled_point": "geometry_msgs/msg/PointStamped" for r in ("r0", "r1")},
    **{f"/{r}/true_pose": "geometry_msgs/msg/PoseStamped" for r in ("r0", "r1")},
}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A --fast run of the two embedded robots (simulators: true poses known)."""
    out = tmp_path_factory.mktemp("export") / "run"
    assert main(["run", "--fast", "--steps", str(STEPS), "--no-plot", "--out", str(out)]) == 0
    return out


def rows(run_dir: Path) -> list[dict[str, str]]:
    with open(run_dir / "ticks.csv", newline="") as f:
        return list(csv.DictReader(f))


def start_ns(run_dir: Path) -> int:
    from p3dx_hil.ros.bag import _utc_ns

    return _utc_ns(json.loads((run_dir / "summary.json").read_text())["start_utc"])


def yaw(q) -> float:
    return 2 * math.atan2(q.z, q.w)


def read_bag(path: Path, ros2: bool):
    """{topic: [(bag time, message)]} and {topic: msgtype}, through rosbags' reader."""
    pytest.importorskip("rosbags", reason="rosbags not installed (pip install -e '.[test]')")
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    from p3dx_hil.ros.bag import typestore

    store = typestore(ros2=False) if not ros2 else get_typestore(Stores.ROS2_HUMBLE)
    out: dict[str, list] = {}
    with AnyReader([path], default_typestore=store) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for c, t, raw in reader.messages():
            out.setdefault(c.topic, []).append((t, reader.deserialize(raw, c.msgtype)))
        latched = {c.topic for c in reader.connections if ros2 and any(
            q.durability.name == "TRANSIENT_LOCAL" for q in c.ext.offered_qos_profiles)}
    return out, types, latched


@pytest.mark.parametrize("ros2", [False, True], ids=["bag", "rosbag2"])
def test_the_bag_holds_the_run_folder(run_dir, tmp_path, capsys, ros2):
    pytest.importorskip("rosbags", reason="rosbags not installed (pip install -e '.[test]')")
    out = tmp_path / ("run2" if ros2 else "run.bag")
    assert main(["export", str(run_dir), "--rosbag2" if ros2 else "--bag", str(out)]) == 0
    assert f"{STEPS} ticks of r0, r1" in capsys.readouterr().out
    if ros2:
        assert sorted(p.suffix for p in out.iterdir()) == [".mcap", ".yaml"]
    messages, types, latched = read_bag(out, ros2)
    assert types == {**TOPICS, "/rosout": "rcl_interfaces/msg/Log" if ros2 else "rosgraph_msgs/msg/Log"}
    ticks, t0 = rows(run_dir), start_ns(run_dir)
    assert len(ticks) == STEPS
    for r in ("r0", "r1"):
        poses, truths = messages[f"/{r}/RosAria/pose"], messages[f"/{r}/true_pose"]
        assert len(poses) == len(truths) == STEPS
        for row, (t, odom), (_, true) in zip(ticks, poses, truths, strict=True):
            stamp = t0 + round(float(row["t"]) * 1e9)
            assert t == stamp and odom.header.stamp.sec * 10**9 + odom.header.stamp.nanosec == stamp
            assert (odom.header.frame_id, odom.child_frame_id) == (f"{r}/odom", f"{r}/base_link")
            p = odom.pose.pose
            assert (p.position.x, p.position.y) == (float(row[f"{r}.x"]), float(row[f"{r}.y"]))
            assert yaw(p.orientation) == pytest.approx(float(row[f"{r}.theta"]), abs=1e-12)
            assert odom.twist.twist.linear.x == float(row[f"{r}.v"])
            assert true.pose.position.x == float(row[f"{r}.true_x"]) and true.header.frame_id == "world"
        motors = messages[f"/{r}/RosAria/motors_state"]
        assert [m.data for _, m in motors] == [True]  # on change only, as RosAria: the motors stayed on
    errors = [m.data for _, m in messages["/formation/separation_error"]]
    assert errors == [float(row["separation_error"]) for row in ticks]
    ref = [(m.point.x, m.point.y) for _, m in messages["/formation/reference"]]
    assert ref == [(float(row["ref_x"]), float(row["ref_y"])) for row in ticks]
    tf = messages["/tf"][-1][1].transforms
    assert [(x.header.frame_id, x.child_frame_id) for x in tf] == [("r0/odom", "r0/base_link"), ("r1/odom", "r1/base_link")]
    assert [x.child_frame_id for x in messages["/tf_static"][0][1].transforms] == ["r0/odom", "r1/odom"]
    # the events, every line of events.log, in time order
    lines = (run_dir / "events.log").read_text().splitlines()
    logs = messages["/rosout"]
    assert len(logs) == len(lines) and [t for t, _ in logs] == sorted(t for t, _ in logs)
    assert sorted(m.msg for _, m in logs) == sorted(f"{ln.split()[2]}: {' '.join(ln.split()[3:])}" for ln in lines)
    stop = next(m for _, m in logs if m.msg == "stop: completed")
    assert stop.level == (30 if ros2 else WARN)
    if ros2:
        assert latched == {"/tf_static", "/r0/RosAria/motors_state", "/r1/RosAria/motors_state"}


def test_ros1_tf_message_is_ros1s():
    """The TFMessage type the ROS 1 bag declares has ROS 1's md5 (else rosbag play's subscribers refuse it)."""
    pytest.importorskip("rosbags", reason="rosbags not installed")
    from p3dx_hil.ros.bag import TF_MESSAGE_MD5, typestore

    assert typestore(ros2=False).generate_msgdef("tf2_msgs/msg/TFMessage")[1] == TF_MESSAGE_MD5


def robot(name: str, **kw) -> RobotSnapshot:
    base = {"x": 1.0, "y": 2.0, "theta": math.pi / 2, "v": 0.1, "omega": 0.0, "v_cmd": 0.2, "omega_cmd": 0.1,
            "battery_v": 12.5, "motors_enabled": True, "sip_rate_hz": 10.0, "sips_received": 5, "checksum_errors": 0,
            "dropped_bytes": 0, "sip_age_s": 0.0, "e_norm": 0.0}
    return RobotSnapshot(name=name, **{**base, **kw})


def tick(step: int, *robots: RobotSnapshot) -> TickSnapshot:
    return TickSnapshot(step=step, steps_total=10, t=step / 10, robots=robots, reference=(0.5, 0.0), phase="",
                        separation=1.0, min_separation=1.0, separation_error=0.02, min_separation_so_far=1.0,
                        deadline_misses=0)


def test_formation_topics_of_a_tick():
    topics = FormationTopics(["a"], look_ahead=0.3)
    first = {m.topic.name: m for m in topics.tick(tick(1, robot("a")), Stamp(5))}
    # no truth (a real robot): no true pose, no true separation error
    assert "/a/true_pose" not in first and "/formation/true_separation_error" not in first
    assert first["/a/controlled_point"].data["point"]["x"] == pytest.approx(1.0)
    assert first["/a/controlled_point"].data["point"]["y"] == pytest.approx(2.3)
    assert first["/a/command"].data["twist"]["angular"]["z"] == 0.1
    assert first["/a/RosAria/pose"].data["header"]["stamp"] == 5
    second = {m.topic.name for m in topics.tick(tick(2, robot("a")), Stamp(6))}
    assert "/a/RosAria/motors_state" not in second  # unchanged
    third = {m.topic.name: m for m in topics.tick(tick(3, robot("a", motors_enabled=False, x=math.nan,
                                                                true_x=0.0, true_y=0.0, true_theta=0.0)), Stamp(7))}
    assert third["/a/RosAria/motors_state"].data == {"data": False}
    assert "/a/RosAria/pose" not in third and "/tf" not in third  # no pose known: nothing for tf to choke on
    assert third["/a/true_pose"].data["pose"]["orientation"]["w"] == 1.0
    assert topics.event("fault", "r0: link lost", Stamp(8)).data["level"] == 8  # rosgraph_msgs/Log ERROR


def test_bad_run_folders_are_one_line_and_exit_2(run_dir, tmp_path, capsys):
    pytest.importorskip("rosbags", reason="rosbags not installed")
    cases = {}
    cases["missing"] = tmp_path / "nowhere"
    empty = tmp_path / "empty"
    empty.mkdir()
    cases["no ticks"] = empty
    bad_events = tmp_path / "bad_events"
    bad_events.mkdir()
    (bad_events / "ticks.csv").write_bytes((run_dir / "ticks.csv").read_bytes())
    (bad_events / "events.log").write_text("this is not an event\n")
    cases["bad events"] = bad_events
    bad_cell = tmp_path / "bad_cell"
    bad_cell.mkdir()
    text = (run_dir / "ticks.csv").read_text().splitlines()
    header = text[0].split(",")
    cells = text[2].split(",")
    cells[header.index("r1.link")] = "sideways"
    (bad_cell / "ticks.csv").write_text("\n".join([text[0], text[1], ",".join(cells), *text[3:]]) + "\n")
    (bad_cell / "events.log").write_bytes((run_dir / "events.log").read_bytes())
    cases["bad cell"] = bad_cell
    said = {}
    for name, folder in cases.items():
        assert main(["export", str(folder), "--bag", str(tmp_path / f"{name}.bag")]) == 2, name
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("p3dx-hil export: error: "), err
        said[name] = err
        assert not (tmp_path / f"{name}.bag").exists()
    assert "no such run folder" in said["missing"]
    assert "ticks.csv: no such file" in said["no ticks"]
    assert "events.log: line 1" in said["bad events"]
    assert "row 2, column 'r1.link': found 'sideways'" in said["bad cell"]
    existing = tmp_path / "there.bag"
    existing.write_bytes(b"x")
    assert main(["export", str(run_dir), "--bag", str(existing)]) == 2
    assert "exists already" in capsys.readouterr().err and existing.read_bytes() == b"x"
    assert main(["export", str(run_dir)]) == 2
    assert "nothing to write" in capsys.readouterr().err


@pytest.mark.skipif(importlib.util.find_spec("rospy") is not None, reason="rospy is importable here")
def test_run_ros_without_rospy_is_one_line_and_exit_2(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "--fast", "--steps", "5", "--ros", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "rospy" in err and "apt-get install" in err
    assert not out.exists()  # refused before any robot connected


def test_the_snapshots_read_back_are_the_ticks(run_dir):
    """Each ticks.csv row read back is the TickSnapshot that wrote it, field for field (as far as the CSV keeps)."""
    from p3dx_hil.record.ticks import csv_row
    from p3dx_hil.ros.bag import read_run

    record = read_run(run_dir)
    with open(run_dir / "ticks.csv", newline="") as f:
        written = list(csv.reader(f))[1:]
    assert len(record.ticks) == len(written) == STEPS
    for snap, row in zip(record.ticks, written, strict=True):
        assert [str(c) for c in csv_row(snap)] == row
