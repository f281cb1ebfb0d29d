"""`p3dx-hil train` end to end, and its config errors."""

from __future__ import annotations

import json
import multiprocessing
from pathlib import Path

import pytest

from controllers.pretrained import load_pretrained
from p3dx_hil.cli import main


def test_train_writes_weights_metadata_and_figure(tmp_path, capsys) -> None:
    assert main(["train", "--episodes", "2", "--out", str(tmp_path), "--seed", "3"]) == 0
    for suffix in ("npz", "json", "png"):
        assert (tmp_path / f"two_robot_1m.{suffix}").stat().st_size > 0
    meta = json.loads((tmp_path / "two_robot_1m.json").read_text())
    assert meta["seed"] == 3 and meta["config"]["episodes"] == 2 and len(meta["history"]["cost_ratio"]) == 2
    assert load_pretrained(tmp_path / "two_robot_1m.npz").actor.shape == (2, 3)
    assert "episode 2/2" in capsys.readouterr().out


def test_a_figure_that_cannot_be_written_fails_the_command_and_leaves_no_process(tmp_path) -> None:
    (tmp_path / "two_robot_1m.png").mkdir()  # drawn in a child process: its error must reach the command
    with pytest.raises(IsADirectoryError):
        main(["train", "--episodes", "1", "--out", str(tmp_path)])
    assert (tmp_path / "two_robot_1m.npz").exists() and not multiprocessing.active_children()


def test_where_no_process_can_fork_the_command_draws_the_figure_itself(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(multiprocessing, "get_all_start_methods", lambda: ["spawn"])  # as on Windows
    assert main(["train", "--episodes", "1", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "two_robot_1m.png").stat().st_size > 10_000 and not multiprocessing.active_children()


def test_no_plot_writes_no_figure(tmp_path, capsys) -> None:
    assert main(["train", "--episodes", "1", "--out", str(tmp_path), "--no-plot"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["two_robot_1m.json", "two_robot_1m.npz"]
    assert ".png" not in capsys.readouterr().out


@pytest.mark.parametrize(
    "text, key",
    [
        ("scenario: nope\n", "scenario"),
        ("actor_rate: 0\n", "actor_rate"),
        ("critic_rate: -2\n", "critic_rate"),
        ("episodes: 0\n", "episodes"),
        ("initial_weights: [1.5, -1.0, 1.0]\n", "initial_weights"),
        ("initial_weights: [1.5, 1.0]\n", "initial_weights"),
        ("actr_rate: 0.5\n", "actr_rate"),
        ("excitation_frequencies: []\n", "excitation_frequencies"),
        ("benchmark:\n  q_wieght: 1.0\n", "benchmark.q_wieght"),
        ("benchmark:\n  r_self: 0\n", "benchmark.r_self"),
        ("benchmark: 1.0\n", "benchmark"),
        ("seed: 1.5\n", "seed"),
        ("steps: many\n", "steps"),
        ("scenario: {a: 1}\n", "scenario"),
        ("excitation_frequencies: 3\n", "excitation_frequencies"),
        ("initial_weights: [1.5, one, 1.0]\n", "initial_weights"),
    ],
)
def test_bad_configs_are_one_line_and_exit_2(tmp_path, capsys, text, key) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    assert main(["train", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(path) in err and key in err
    assert not (tmp_path / "out").exists()


def test_shipped_configs_match_the_shipped_actors() -> None:
    from p3dx_hil.cli.train import read_config

    folder = Path(__file__).resolve().parents[1] / "configs" / "train"
    shipped = {"two_robot_1m.yaml": "two_robot_1m", "four_robot.yaml": "four_robot_sim", "wedge_8.yaml": "wedge_8",
               "ring_16.yaml": "ring_16"}
    assert sorted(p.name for p in folder.glob("*.yaml")) == sorted(shipped)  # every training config is a shipped actor's
    for config, name in shipped.items():
        assert read_config(folder / config) == load_pretrained(name).config
