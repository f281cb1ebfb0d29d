"""Formations by shape: each shape's offsets, starts and pinning; the `formation` block of run and learn configs and
its one-line refusals; the shipped 8-robot configs hold the formation and retrain their shipped actor."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from controllers.errors import UnknownNameError
from controllers.graph import effective_pinning, pinned_laplacian, range_adjacency
from controllers.pretrained import SHIPPED, load_pretrained
from controllers.scenarios import SHAPES, get_scenario, shape_scenario
from p3dx_hil.cli import main
from p3dx_hil.config.file import ConfigError
from p3dx_hil.config.learn import load_learn_config
from p3dx_hil.config.run import load_run_config

ROOT = Path(__file__).resolve().parents[1]
WEDGE_RUN, WEDGE_LEARN = ROOT / "configs" / "run" / "wedge_8_sim.yaml", ROOT / "configs" / "learn" / "wedge_8.yaml"
R2, R3 = math.sqrt(2.0), 2.0 / math.sqrt(3.0)  # the 3-robot wedge's arm step, the 3-robot ring's radius

THREE = {  # shape: (offsets, pinned robot) at 3 robots 2 m apart, worked by hand (centred on the centroid)
    "line": ([(0, 2), (0, 0), (0, -2)], 1),
    "column": ([(2, 0), (0, 0), (-2, 0)], 1),
    "wedge": ([(2 * R2 / 3, 0), (-R2 / 3, R2), (-R2 / 3, -R2)], 0),
    "ring": ([(R3, 0), (-R3 / 2, 1), (-R3 / 2, -1)], 0),
    "grid": ([(2 / 3, 2 / 3), (2 / 3, -4 / 3), (-4 / 3, 2 / 3)], 0),
}
EIGHT_PINNED = {"line": [3, 7], "column": [3, 7], "wedge": [1, 6], "ring": [1, 5], "grid": [0, 4]}


@pytest.mark.parametrize("shape", SHAPES)
def test_three_robots_of_each_shape_sit_where_worked_by_hand(shape):
    scenario = get_scenario(f"{shape}_3")
    offsets, pinned = THREE[shape]
    assert np.allclose(scenario.formation.offset_array, offsets, atol=1e-8)
    assert scenario.formation.pinning == tuple(1.0 if i == pinned else 0.0 for i in range(3))
    assert np.allclose(scenario.start_array, 1.25 * np.array(offsets), atol=1e-8)
    assert scenario.formation.comm_range == 5.0 and scenario.reference_name == "paper_sinusoid"


@pytest.mark.parametrize("shape", SHAPES)
def test_eight_robots_of_each_shape(shape):
    """Neighbours 2 m apart (no pair closer), the centroid on the reference, two pins spread out, and the slowest
    mode of the pinned Laplacian at the Section V square's (0.21) rather than falling as 1/N."""
    scenario = get_scenario(f"{shape}_8")
    offsets = scenario.formation.offset_array
    dist = np.linalg.norm(offsets[:, None] - offsets[None], axis=-1) + np.eye(8) * 99
    assert dist.min() == pytest.approx(2.0) and np.allclose(dist.min(axis=1), 2.0)  # every robot has a 2 m neighbour
    assert np.allclose(offsets.mean(axis=0), 0.0, atol=1e-8)
    assert [i for i, b in enumerate(scenario.formation.pinning) if b] == EIGHT_PINNED[shape]
    assert np.allclose(scenario.start_array, 1.25 * offsets)
    for points in (offsets, scenario.start_array):
        adjacency = range_adjacency(points, scenario.formation.comm_range)
        pinning = effective_pinning(adjacency, scenario.formation.pinning_array)
        assert np.array_equal(pinning, scenario.formation.pinning_array)  # no robot left unheard
    adjacency = range_adjacency(offsets, scenario.formation.comm_range)
    slowest = np.linalg.eigvalsh(pinned_laplacian(adjacency, scenario.formation.pinning_array))[0]
    assert 0.19 <= slowest <= 0.24  # one pin alone: 0.10-0.11


def test_shape_names_name_one_scenario_each():
    assert get_scenario("line_3_s1.5_r4").formation.comm_range == 4.0
    assert get_scenario("ring_5_s3").formation.comm_range == 7.5
    assert shape_scenario("wedge", 8, 2.0, 5.0).name == "wedge_8"
    for name in ("wedge_8_s2", "wedge_1", "star_8", "line_8_r1"):  # a default spelt out, N < 2, no such shape, unheard
        with pytest.raises(UnknownNameError):
            get_scenario(name)


def run_yaml(tmp_path: Path, formation: dict | None = None, drop: str | None = None, **top) -> Path:
    data = yaml.safe_load(WEDGE_RUN.read_text())
    data["formation"].update(formation or {})
    if drop:
        del data["formation"][drop]
    data.update(top)
    path = tmp_path / "shape.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


def test_the_formation_block_lays_out_the_robots(tmp_path):
    config = load_run_config(WEDGE_RUN)
    scenario = get_scenario("wedge_8")
    assert [r.name for r in config.robots] == [f"r{i}" for i in range(8)] and all(r.embedded for r in config.robots)
    assert [r.offset for r in config.robots] == list(scenario.formation.offsets)
    assert [r.start_pose[:2] for r in config.robots] == list(scenario.starts)
    assert {r.start_pose[2] for r in config.robots} == {round(math.atan2(0.2, 0.05), 6)}  # facing the reference
    assert [r.pinned for r in config.robots] == [b > 0 for b in scenario.formation.pinning]
    ports = load_run_config(run_yaml(tmp_path, {"port": "socket://127.0.0.1:8101"})).robots
    assert [r.port for r in ports] == [f"socket://127.0.0.1:{8101 + i}" for i in range(8)]
    effective = tmp_path / "effective.yaml"  # a run folder's config.yaml lists the robots: it loads back equal
    effective.write_text(yaml.safe_dump(config.to_dict()), encoding="utf-8")
    assert load_run_config(effective).robots == config.robots


@pytest.mark.parametrize("formation, drop, top, message", [
    ({"robots": 1}, None, {}, "formation.robots: found 1, allowed an integer in [2, 100]"),
    ({"spacing": 0}, None, {}, "formation.spacing: found 0, allowed a number > 0"),
    ({"spacing": -2.0}, None, {}, "formation.spacing: found -2.0, allowed a number > 0"),
    ({"spacing": 0.5, "range": 1.0}, None, {},
     "formation.spacing: found 0.5, allowed a spacing >= safety_distance 0.6 m (neighbours sit spacing apart)"),
    ({"range": 2.4}, None, {}, "formation.range: found 2.4, allowed a range above 2.5 m (the longest link the "
                               "wedge's starts, 1.25 x spread, need to connect every robot)"),
    ({"shape": "star"}, None, {}, "formation.shape: found 'star', allowed one of line, column, wedge, ring, grid"),
    ({"port": "/dev/ttyUSB0"}, None, {}, "formation.port: found '/dev/ttyUSB0', allowed 'embedded', or "
     "socket://host:port (robot i on port + i: MobileSim/AMRISim's robots), the last port <= 65535 for 8 robots"),
    ({"port": "socket://127.0.0.1:65530"}, None, {}, "formation.port: found 'socket://127.0.0.1:65530', allowed "
     "'embedded', or socket://host:port (robot i on port + i: MobileSim/AMRISim's robots), the last port <= 65535 "
     "for 8 robots"),
    ({"spokes": 3}, None, {}, "formation.spokes: found 3, allowed known keys only (port, range, robots, shape, spacing)"),
    ({}, "shape", {}, "formation.shape: found 'nothing (key missing)', allowed a value; this key is required"),
    ({}, None, {"robots": [{"name": "a", "port": "embedded", "offset": [0, 0], "start_pose": [0, 0, 0]}]},
     "robots: found 'a robots list beside a formation block', allowed a formation or a robots list, not both"),
])
def test_bad_shapes_are_refused_in_one_line_naming_the_key(tmp_path, formation, drop, top, message):
    path = run_yaml(tmp_path, formation, drop, **top)
    with pytest.raises(ConfigError) as caught:
        load_run_config(path)
    assert str(caught.value) == f"{path}: {message}"


def test_a_bad_shape_stops_the_run_command_with_exit_2(tmp_path, capsys):
    path = run_yaml(tmp_path, {"robots": 1})
    assert main(["run", str(path), "--fast"]) == 2
    assert capsys.readouterr().err.splitlines() == [
        f"p3dx-hil run: error: {path}: formation.robots: found 1, allowed an integer in [2, 100]"]


def test_an_actor_for_another_shape_size_is_refused(tmp_path):
    with pytest.raises(ConfigError, match=r"controller: found 'wedge_8', allowed an actor for the 16 robots"):
        load_run_config(run_yaml(tmp_path, {"robots": 16}), list(SHIPPED))


def test_listing_robots_still_works():
    config = load_run_config(ROOT / "configs" / "run" / "four_robot_sim.yaml")
    assert [r.offset for r in config.robots] == [(-1, -1), (1, -1), (1, 1), (-1, 1)]
    assert [r.pinned for r in config.robots] == [True, False, False, False]


def learn_yaml(tmp_path: Path, formation: dict | None = None, **learning) -> Path:
    data = yaml.safe_load(WEDGE_LEARN.read_text())
    data["formation"].update(formation or {})
    data["learning"].update(learning)
    data["learning"] = {k: v for k, v in data["learning"].items() if v is not None}
    path = tmp_path / "learn.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


def test_a_shape_learns_on_its_own_scenario(tmp_path):
    assert load_learn_config(WEDGE_LEARN).training.scenario == "wedge_8"
    assert load_learn_config(learn_yaml(tmp_path, scenario=None)).training.scenario == "wedge_8"  # the default


@pytest.mark.parametrize("formation, learning, message", [
    ({}, {"scenario": "ring_8"}, "learning.scenario: found 'ring_8', allowed wedge_8, the formation's scenario (or no "
                                 "scenario key)"),
    ({}, {"arena": [-7.0, -9.0, 7.0, 9.0]}, "learning.arena: found [-7.0, -9.0, 7.0, 9.0], allowed an arena holding "
     "the wedge_8 formation's starts and its places over an episode: x -4.0..4.3, y -6.7..10.9 m"),
])
def test_bad_shape_learn_configs_are_one_line(tmp_path, formation, learning, message):
    path = learn_yaml(tmp_path, formation, **learning)
    with pytest.raises(ConfigError) as caught:
        load_learn_config(path)
    assert str(caught.value) == f"{path}: {message}"


def test_the_shipped_wedge_holds_its_formation(tmp_path):
    """`p3dx-hil run configs/run/wedge_8_sim.yaml --fast`, 900 ticks on eight emulated robots (~10 s): after they
    gather, the true separation error stays within 3 cm, 1.5 cm RMS (measured 1.71 cm, 1.15 cm)."""
    path = run_yaml(tmp_path, record={"out_dir": str(tmp_path / "runs"), "mcap": False})
    assert main(["run", str(path), "--fast"]) == 0
    (summary,) = (json.loads(p.read_text()) for p in (tmp_path / "runs").glob("*/summary.json"))
    assert summary["stop_reason"] == "completed" and summary["steps_done"] == 900
    after = summary["true_separation_error"]["after_step_400"]
    assert after["max_m"] <= 0.03 and after["rms_m"] <= 0.015


@pytest.mark.parametrize("config, actor", [("wedge_8.yaml", "wedge_8"), ("ring_16.yaml", "ring_16")])
def test_train_on_a_shape_config_gives_the_shipped_actor(tmp_path, config, actor):
    """200 episodes on the error model of 8 (16) robots, ~2 s (~4 s): the same weights, bit for bit."""
    assert main(["train", str(ROOT / "configs" / "train" / config), "--out", str(tmp_path), "--no-plot"]) == 0
    trained, shipped = load_pretrained(tmp_path / f"{actor}.npz"), load_pretrained(actor)
    assert np.array_equal(trained.actor, shipped.actor) and trained.gains == shipped.gains
    ratios = json.loads((tmp_path / f"{actor}.json").read_text())["cost_ratios"]
    assert ratios["formation_continuous_to_lqr"] < ratios["formation_continuous_initial_to_lqr"]  # it learned
