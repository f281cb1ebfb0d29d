"""`p3dx-hil run` as a user meets it: the default experiment, and bad input refused in one line, exit 2."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from p3dx_hil.cli import main

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = yaml.safe_load((ROOT / "p3dx_hil" / "configs" / "two_robot_embedded.yaml").read_text())


def test_fast_default_run_writes_the_whole_run_folder(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "--fast", "--steps", "60", "--out", str(out)]) == 0
    for name in ("ticks.csv", "events.log", "run.mcap", "summary.json", "config.yaml", "formation.png"):
        assert (out / name).stat().st_size > 0, name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["finished"] and summary["stop_reason"] == "completed" and summary["steps_done"] == 60
    assert "completed after 60 of 60 steps" in capsys.readouterr().out


def bad(tmp_path, change) -> dict:
    data = json.loads(json.dumps(DEFAULT))
    change(data)
    return data


@pytest.mark.parametrize(
    "change,expected",
    [
        (lambda d: d.pop("robots"), "robots: found 'nothing (key missing)'"),
        (lambda d: d.update(speed=1), "speed: found 1, allowed known keys only"),
        (lambda d: d["limits"].update(v_max=0.5), "limits.v_max: found 0.5, allowed a number in (0, 0.4]"),
        (lambda d: d["limits"].update(w_max=0.41), "limits.w_max: found 0.41"),
        (lambda d: d["robots"][1].update(port="/dev/ttyNOSUCH"), "no such port /dev/ttyNOSUCH"),
        (lambda d: d.update(controller="nope"), "controller: found 'nope', allowed one of"),
    ],
    ids=["missing-key", "unknown-key", "v_max-above-0.4", "w_max-above-0.4", "missing-port", "unknown-controller"],
)
def test_bad_config_is_one_line_exit_2_and_touches_nothing(tmp_path, capsys, change, expected):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(bad(tmp_path, change)))
    out = tmp_path / "run"
    assert main(["run", str(path), "--steps", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and expected in err and str(path) in err
    assert not out.exists()  # refused before any robot was started or any folder written


def test_fast_refuses_real_robots(tmp_path, capsys):
    path = tmp_path / "real.yaml"
    path.write_text((ROOT / "configs" / "run" / "two_robot_mobilesim.yaml").read_text())
    assert main(["run", str(path), "--fast", "--out", str(tmp_path / "run")]) == 2
    assert "only embedded robots with --fast" in capsys.readouterr().err


def test_a_freshly_trained_actor_runs_from_a_path_beside_the_config(tmp_path, capsys):
    assert main(["train", "--episodes", "2", "--out", str(tmp_path / "trained"), "--name", "mine"]) == 0
    data = json.loads(json.dumps(DEFAULT))
    data["controller"] = "trained/mine.npz"  # relative to the config's folder, not to the working directory
    path = tmp_path / "mine.yaml"
    path.write_text(yaml.safe_dump(data))
    out = tmp_path / "run"
    assert main(["run", str(path), "--fast", "--steps", "20", "--out", str(out), "--no-plot"]) == 0
    assert yaml.safe_load((out / "config.yaml").read_text())["controller"] == str(tmp_path / "trained" / "mine.npz")
    (tmp_path / "trained" / "mine.npz").write_bytes(b"not a zip")
    capsys.readouterr()
    assert main(["run", str(path), "--fast", "--steps", "20", "--out", str(tmp_path / "run2")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "mine.npz" in err and "not a readable .npz" in err
    assert not (tmp_path / "run2").exists()  # refused before any robot was started or any folder written
    data["controller"] = "trained/gone.npz"
    path.write_text(yaml.safe_dump(data))
    assert main(["run", str(path), "--fast", "--out", str(tmp_path / "run3")]) == 2
    assert "controller: found 'trained/gone.npz'" in capsys.readouterr().err
