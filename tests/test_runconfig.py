"""The run config: every shipped file loads, and every bad one is refused with its exact one-line message."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
import yaml

from drivers.clock import SimClock
from mock_robot.response import RESPONSE_PROFILES
from p3dx_hil.compose.embedded import start_embedded
from p3dx_hil.config.file import ConfigError
from p3dx_hil.config.run import (
    PACKAGED_DEFAULT,
    RunConfig,
    default_config,
    load_run_config,
    parse_run_config,
    valid_port,
)

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ROOT / "p3dx_hil" / "configs" / PACKAGED_DEFAULT  # the one home of `p3dx-hil run`'s default (package data)
SHIPPED = [DEFAULT, *sorted((ROOT / "configs" / "run").glob("*.yaml"))]  # every shipped run config
CONTROLLERS = ["two_robot_1m", "four_robot_sim", "wedge_8", "ring_16"]


def minimal() -> dict:
    return {
        "controller": "two_robot_1m",
        "robots": [
            {"name": "a", "port": "embedded", "start_pose": [0, 0, 0], "offset": [0, 0], "pinned": True},
            {"name": "b", "port": "embedded", "start_pose": [-1, -1.5, 0], "offset": [0, -1]},
        ],
    }


def refused(data: dict | str, tmp_path: Path) -> str:
    path = tmp_path / "bad.yaml"
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data), encoding="utf-8")
    with pytest.raises(ConfigError) as caught:
        load_run_config(path, CONTROLLERS)
    message = str(caught.value)
    assert "\n" not in message
    return message.replace(str(path), "FILE")


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_every_shipped_config_loads(path: Path) -> None:
    config = load_run_config(path, CONTROLLERS)
    assert config.source == str(path)
    assert config.limits.v_max <= 0.4 and config.limits.w_max <= 0.4
    assert any(r.pinned for r in config.robots)


def test_every_line_of_the_user_configs_is_commented() -> None:
    for path in SHIPPED:
        for n, line in enumerate(path.read_text().splitlines(), 1):
            assert not line.strip() or "#" in line, f"{path.name}:{n} has no comment"


def test_the_documented_default_path_is_what_run_loads_with_no_config() -> None:
    assert len(SHIPPED) > 1  # the run folder is found
    assert load_run_config(DEFAULT, CONTROLLERS) == replace(default_config(CONTROLLERS), source=str(DEFAULT))


def test_default_config_is_the_two_robot_embedded_experiment() -> None:
    config = default_config(CONTROLLERS)
    assert config.controller == "two_robot_1m" and config.steps == 500
    assert [r.port for r in config.robots] == ["embedded", "embedded"]
    assert [r.start_pose[:2] for r in config.robots] == [(0.0, 0.0), (-1.0, -1.5)]
    assert [r.offset for r in config.robots] == [(0.0, 0.0), (0.0, -1.0)]
    assert [r.pinned for r in config.robots] == [True, False]
    assert all(r.embedded for r in config.robots)


def test_four_robot_scenario_matches_the_paper() -> None:
    config = load_run_config(ROOT / "configs" / "run" / "four_robot_sim.yaml", CONTROLLERS)
    assert config.controller == "four_robot_sim" and config.steps == 900
    assert [r.start_pose[:2] for r in config.robots] == [(-3, -3), (3, -1), (0, 0), (-1, 3)]
    assert [r.offset for r in config.robots] == [(-1, -1), (1, -1), (1, 1), (-1, 1)]
    assert [r.pinned for r in config.robots] == [True, False, False, False]


def test_defaults_fill_what_is_left_out() -> None:
    config = parse_run_config(minimal(), "m.yaml", CONTROLLERS)
    assert (config.steps, config.rate_hz, config.safety_distance, config.stale_after) == (500, 10.0, 0.6, 0.5)
    assert config.robots[0].baud == 9600 and config.robots[0].hostbaud and config.robots[0].subclass is None
    assert not config.robots[0].sonar
    assert config.record.out_dir == Path("runs") and config.record.mcap
    assert config.dt == pytest.approx(0.1)
    assert (config.emulator.response, config.emulator.dead_time_ms) == ("amrisim", None)  # the honest lag


def test_shipped_emulated_runs_answer_like_amrisim() -> None:
    for path in (DEFAULT, ROOT / "configs" / "run" / "four_robot_sim.yaml"):
        assert load_run_config(path, CONTROLLERS).emulator.response == "amrisim"
    assert default_config(CONTROLLERS).emulator.response == "amrisim"


def test_emulator_response_and_dead_time_reach_the_embedded_robots() -> None:
    data = minimal()
    data["emulator"] = {"response": "ideal", "dead_time_ms": 250}
    config = parse_run_config(data, "m.yaml", CONTROLLERS)
    with start_embedded(config, SimClock()) as fleet:
        responses = {r.firmware.settings.response for r in fleet.robots.values()}
    assert responses == {RESPONSE_PROFILES["ideal"].with_dead_time(250)}
    dumped = yaml.safe_load(yaml.safe_dump(config.to_dict()))
    assert parse_run_config(dumped, "m.yaml", CONTROLLERS) == config


def test_effective_config_loads_back_equal() -> None:
    config = default_config(CONTROLLERS)
    dumped = yaml.safe_load(yaml.safe_dump(config.to_dict()))
    assert parse_run_config(dumped, config.source, CONTROLLERS) == config
    assert isinstance(config, RunConfig)


def test_yaml_syntax_error_names_the_line(tmp_path: Path) -> None:
    text = "controller: two_robot_1m\nrobots:\n  - name: a\n   port: embedded\n"
    assert refused(text, tmp_path) == (
        "FILE: line 4: found \"expected <block end>, but found '<block mapping start>'\", allowed valid YAML"
    )


def test_missing_key(tmp_path: Path) -> None:
    data = minimal()
    del data["robots"][1]["offset"]
    assert refused(data, tmp_path) == (
        "FILE: robots[1].offset: found 'nothing (key missing)', allowed a value; this key is required"
    )


def test_missing_robots(tmp_path: Path) -> None:
    data = minimal()
    data["robots"] = []
    assert refused(data, tmp_path) == "FILE: robots: found [], allowed a non-empty list of mappings"


@pytest.mark.parametrize(
    "where, expected",
    [
        ((), "FILE: stepz: found 500, allowed known keys only (agents, controller, cycle, dead_time, emulator, filter, limits, "
             "look_ahead, "
             "rate_hz, record, robots, safety, safety_distance, settle_step, stale_after, steps)"),
        (("limits",), "FILE: limits.stepz: found 500, allowed known keys only (v_max, w_max)"),
        (("robots", 0), "FILE: robots[0].stepz: found 500, allowed known keys only (baud, hostbaud, name, "
                        "offset, pinned, port, simulator, sonar, start_pose, subclass, subtype)"),
    ],
)
def test_unknown_key_anywhere(tmp_path: Path, where: tuple, expected: str) -> None:
    data = minimal()
    target = data
    for step in where:
        target = target.setdefault(step, {}) if isinstance(step, str) else target[step]
    target["stepz"] = 500
    assert refused(data, tmp_path) == expected


@pytest.mark.parametrize(
    "key, value, expected",
    [
        ("v_max", 0.5, "FILE: limits.v_max: found 0.5, allowed a number in (0, 0.4]"),
        ("w_max", 0.41, "FILE: limits.w_max: found 0.41, allowed a number in (0, 0.4]"),
        ("v_max", 0, "FILE: limits.v_max: found 0, allowed a number in (0, 0.4]"),
        ("v_max", "fast", "FILE: limits.v_max: found 'fast', allowed a number in (0, 0.4]"),
    ],
)
def test_speed_limits_above_the_ceiling_are_refused(tmp_path: Path, key: str, value: object, expected: str) -> None:
    data = minimal()
    data["limits"] = {key: value}
    assert refused(data, tmp_path) == expected


@pytest.mark.parametrize(
    "key, value, expected",
    [
        ("steps", 0, "FILE: steps: found 0, allowed an integer >= 1"),
        ("steps", 2.5, "FILE: steps: found 2.5, allowed an integer >= 1"),
        ("steps", True, "FILE: steps: found True, allowed an integer >= 1"),
        ("rate_hz", 60, "FILE: rate_hz: found 60, allowed a number in (0, 50]"),
        ("look_ahead", 1.6, "FILE: look_ahead: found 1.6, allowed a number in [0.05, 1.5]"),
        ("dead_time", 0.6, "FILE: dead_time: found 0.6, allowed auto, or a number of seconds in [0, 0.5]"),
        ("dead_time", "fast", "FILE: dead_time: found 'fast', allowed auto, or a number of seconds in [0, 0.5]"),
        ("safety_distance", 0, "FILE: safety_distance: found 0, allowed a number > 0"),
        ("stale_after", 0.1, "FILE: stale_after: found 0.1, allowed a number in (0.1, 2]"),
        ("controller", "three_robot", "FILE: controller: found 'three_robot', allowed one of two_robot_1m, "
                                      "four_robot_sim, wedge_8, ring_16, or the path of a trained .npz"),
        ("filter", [1], "FILE: filter: found [1], allowed a mapping"),
        ("emulator", {"slip": 1.0}, "FILE: emulator.slip: found 1.0, allowed a relative std dev in [0, 1)"),
        ("emulator", {"response": "mobilesim"}, "FILE: emulator.response: found 'mobilesim', allowed one of "
                                                "amrisim, ideal"),
        ("emulator", {"dead_time_ms": 0.2}, "FILE: emulator.dead_time_ms: found 0.2, allowed an integer in [0, 1000]"),
        ("emulator", {"dead_time_ms": None}, "FILE: emulator.dead_time_ms: found None, allowed an integer in [0, 1000]"),
        ("record", {"mcap": "yes"}, "FILE: record.mcap: found 'yes', allowed true or false"),
    ],
)
def test_bad_top_level_values(tmp_path: Path, key: str, value: object, expected: str) -> None:
    data = minimal()
    data[key] = value
    assert refused(data, tmp_path) == expected


@pytest.mark.parametrize(
    "key, value, expected",
    [
        ("baud", 4800, "FILE: robots[1].baud: found 4800, allowed one of auto, 9600, 19200, 38400, 57600, 115200"),
        ("baud", "9600", "FILE: robots[1].baud: found '9600', allowed one of auto, 9600, 19200, 38400, 57600, 115200"),
        ("hostbaud", 1, "FILE: robots[1].hostbaud: found 1, allowed true or false"),
        ("start_pose", [0, 0], "FILE: robots[1].start_pose: found [0, 0], allowed a list of 3 numbers"),
        ("offset", ["a", 0], "FILE: robots[1].offset: found ['a', 0], allowed a list of 2 numbers"),
        ("subtype", "p3at", "FILE: robots[1].subtype: found 'p3at', allowed one of p3dx, p3dx-sh"),
        ("subclass", "p3at", "FILE: robots[1].subclass: found 'p3at', allowed one of p3dx, p3dx-sh"),
        ("name", "a", "FILE: robots[1].name: found 'a', allowed a name no other robot uses"),
        ("name", "r 1", "FILE: robots[1].name: found 'r 1', allowed letters, digits, '_' or '-' "
                        "(it names CSV columns and MCAP topics)"),
        ("name", 7, "FILE: robots[1].name: found 7, allowed a string"),
        ("offset", [0.1, 0.1], "FILE: robots[1].offset: found [0.1, 0.1], allowed an offset at least "
                               "safety_distance 0.6 m from 'a''s"),
        ("start_pose", [0.2, 0, 0], "FILE: robots[1].start_pose: found [0.2, 0.0, 0.0], allowed a start at least "
                                    "safety_distance 0.6 m from 'a''s"),
    ],
)
def test_bad_robot_values(tmp_path: Path, key: str, value: object, expected: str) -> None:
    data = minimal()
    data["robots"][1][key] = value
    assert refused(data, tmp_path) == expected


def test_subclass_is_also_read_as_subtype(tmp_path: Path) -> None:
    data = minimal()
    data["robots"][0]["subtype"], data["robots"][1]["subclass"] = "p3dx-sh", "p3dx"
    path = tmp_path / "run.yaml"
    path.write_text(yaml.safe_dump(data))
    config = load_run_config(path)
    assert [r.subclass for r in config.robots] == ["p3dx-sh", "p3dx"]
    assert config.to_dict()["robots"][0]["subclass"] == "p3dx-sh" and "subtype" not in config.to_dict()["robots"][0]
    data["robots"][0]["subclass"] = "p3dx-sh"
    assert refused(data, tmp_path) == ("FILE: robots[0].subtype: found 'p3dx-sh', allowed no subtype beside "
                                       "subclass (two names for one field)")


def test_robot_ports_must_differ(tmp_path: Path) -> None:
    data = minimal()
    for robot in data["robots"]:
        robot["port"] = "/dev/ttyUSB0"
    assert refused(data, tmp_path) == (
        "FILE: robots[1].port: found '/dev/ttyUSB0', allowed a port no other robot uses (robot 'a' has it)"
    )


def test_some_robot_must_be_pinned(tmp_path: Path) -> None:
    data = minimal()
    data["robots"][0]["pinned"] = False
    assert refused(data, tmp_path) == (
        "FILE: robots: found 'no robot pinned', allowed at least one robot with pinned: true (it gets the reference)"
    )


@pytest.mark.parametrize("port", ["", " /dev/ttyUSB0", "ttyUSB0", "socket://", "socket://host", "socket://h:99999",
                                  "socket://h:port", "/", "http//x", "/dev/tty USB0://"])
def test_malformed_ports_are_refused(tmp_path: Path, port: str) -> None:
    assert not valid_port(port)
    data = minimal()
    data["robots"][0]["port"] = port
    assert refused(data, tmp_path) == (
        f"FILE: robots[0].port: found {port!r}, allowed a device path (/dev/ttyUSB0, a pty path), "
        "a URL (socket://host:port) or 'embedded'"
    )


@pytest.mark.parametrize("port", ["embedded", "/dev/ttyUSB0", "/dev/pts/7", "COM3", "socket://127.0.0.1:8101",
                                  "socket://localhost:8102", "socket://[::1]:8101", "rfc2217://host:7000", "loop://",
                                  "/dev/serial/by-id/usb-FTDI_FT232R_USB_UART_A1-if00-port0"])
def test_well_formed_ports_pass_without_being_opened(port: str) -> None:
    assert valid_port(port)


def test_missing_file() -> None:
    with pytest.raises(ConfigError) as caught:
        load_run_config("/nonexistent/run.yaml", CONTROLLERS)
    assert str(caught.value) == "/nonexistent/run.yaml: found 'no such file', allowed a readable YAML file"


@pytest.mark.parametrize("value, expected", [("auto", None), (True, True), (False, False)])
def test_simulator_key(tmp_path: Path, value: object, expected: object) -> None:
    data = minimal()
    data["robots"][0]["simulator"] = value
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(data))
    config = load_run_config(path, CONTROLLERS)
    assert config.robots[0].simulator is expected
    assert config.to_dict()["robots"][0]["simulator"] == value


def test_bad_simulator_key_is_one_line(tmp_path: Path) -> None:
    data = minimal()
    data["robots"][0]["simulator"] = "yes"
    assert refused(data, tmp_path) == "FILE: robots[0].simulator: found 'yes', allowed auto, true or false"


def test_record_capture_key(tmp_path: Path) -> None:
    data = minimal()
    data["record"] = {"capture": "sometimes"}
    assert refused(data, tmp_path) == "FILE: record.capture: found 'sometimes', allowed auto, true or false"
    data["record"] = {"capture": True}
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(data))
    config = load_run_config(path, CONTROLLERS)
    assert config.record.capture is True and config.to_dict()["record"]["capture"] is True
    assert default_config(CONTROLLERS).record.captures(default_config(CONTROLLERS).robots[0]) is False  # embedded
# --- hostile files (issue 11 #4, #9) -----------------------------------------------------------


@pytest.mark.parametrize("command", [["run"], ["train"], ["agent", "--robot", "a"]])
def test_a_config_that_is_not_utf8_is_one_line_naming_the_byte(tmp_path, command, capsys):
    from p3dx_hil.cli import main

    path = tmp_path / "latin.yaml"
    path.write_bytes(b"controller: \xff\xfe\n")
    assert main([command[0], str(path), *command[1:]]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{path}: line 1, byte offset 12: found b'\\xff', allowed UTF-8 text" in err


def test_a_nul_in_a_config_is_one_line(tmp_path):
    assert "FILE: character 13: found '\\x00', allowed printable text" in refused("controller: a\x00\n", tmp_path)


def _laughs(levels: int, width: int) -> str:
    lines = ['l0: &l0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    lines += [f"l{i}: &l{i} [" + ", ".join([f"*l{i - 1}"] * width) + "]" for i in range(1, levels + 1)]
    return "\n".join(lines) + f"\nbogus: *l{levels}\n"


def test_a_yaml_alias_bomb_is_refused_at_its_line(tmp_path):
    text = yaml.safe_dump(minimal()) + _laughs(8, 9)  # 9**9 strings if expanded
    message = refused(text, tmp_path)
    line = len(yaml.safe_dump(minimal()).splitlines()) + 4  # l3: its 3rd alias is the 21st
    assert f"FILE: line {line}: found 'more than 20 aliases (*name)', allowed valid YAML" in message


def test_an_echoed_value_is_bounded(tmp_path):
    text = yaml.safe_dump(minimal()) + _laughs(2, 9) + "huge: " + "x" * 100_000 + "\n"
    message = refused(text, tmp_path)  # a few aliases are fine; what is echoed is short
    assert message.startswith("FILE: bogus: found [[['lol', ") and len(message) < 300
    data = {**minimal(), "steps": "y" * 100_000}
    message = refused(data, tmp_path)
    assert message.startswith("FILE: steps: found 'yyy") and "..." in message and len(message) < 200


def test_each_filter_key_feeds_its_own_noise(tmp_path):
    from p3dx_hil.core.estimation import FilterNoise, filter_noise

    stds = {"position_std": 0.03, "heading_std": 0.04, "velocity_std": 0.05, "turn_rate_std": 0.06, "gate": 4.0}
    noise = filter_noise(parse_run_config({**minimal(), "filter": stds}, "x.yaml").filter)
    assert (noise.position, noise.heading, noise.velocity, noise.turn_rate, noise.gate) == (0.03, 0.04, 0.05, 0.06, 4.0)
    assert filter_noise(default_config(None).filter) == FilterNoise()  # one set of defaults: the run's are the filter's
    assert refused({**minimal(), "filter": {"turn_rate_std": 0}}, tmp_path) == (
        "FILE: filter.turn_rate_std: found 0, allowed a number > 0")


def test_safety_keys_are_checked(tmp_path):
    config = parse_run_config({**minimal(), "safety": {"stop_on_stall": False, "battery_floor": 10.5}}, "x.yaml")
    assert not config.safety.stop_on_stall and config.safety.battery_floor == 10.5
    assert config.safety.battery_warn == 11.5 and config.safety.max_jump == 0.5
    assert refused({**minimal(), "safety": {"battery_floor": 12.0, "battery_warn": 11.5}}, tmp_path) == (
        "FILE: safety.battery_warn: found 11.5, allowed a number in [12, 15]")
    assert refused({**minimal(), "safety": {"stop_on_stall": "no"}}, tmp_path) == (
        "FILE: safety.stop_on_stall: found 'no', allowed true or false")
    assert refused({**minimal(), "safety": {"max_jump": 0}}, tmp_path) == (
        "FILE: safety.max_jump: found 0, allowed a number in (0, 10]")


def test_an_actor_for_another_team_is_refused_naming_both_counts(tmp_path, capsys):
    from p3dx_hil.cli import main

    data = yaml.safe_load((ROOT / "p3dx_hil" / "configs" / "two_robot_embedded.yaml").read_text())
    data["controller"] = "four_robot_sim"  # the shipped 4-robot actor in a 2-robot config
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(data))
    out = tmp_path / "run"
    assert main(["run", str(path), "--fast", "--steps", "5", "--no-plot", "--out", str(out)]) == 2
    assert capsys.readouterr().err == (f"p3dx-hil run: error: {path}: controller: found 'four_robot_sim', allowed an "
                                       "actor for the 2 robots under robots (its scenario four_robot_sim has 4)\n")
    assert not out.exists()
