"""Training, shipped actors, deployment on unicycles."""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pytest

from controllers.deployment import FormationController, Policy, simulate_deployment
from controllers.errors import PretrainedError, TrainingConfigError
from controllers.evaluation import scenario_comparison
from controllers.learning import CostWeights
from controllers.lqr import shared_gain
from controllers.pretrained import PRETRAINED_DIR, load_pretrained
from controllers.scenarios import get_scenario
from controllers.training import TrainingConfig, train

TWO_ROBOT_STARTS = np.array([[0.0, 0.0, 0.0], [-1.0, -1.5, 0.0]])


def test_training_is_deterministic_and_keeps_consensus() -> None:
    config = TrainingConfig(scenario="four_robot_sim", episodes=3, steps=60, seed=7)
    a, b = train(config, track_cost=False), train(config, track_cost=False)
    assert np.array_equal(a.actor, b.actor) and np.array_equal(a.critic, b.critic)
    assert a.history.actor_disagreement[-1] < 1e-12  # complete graph: gossip averages exactly
    assert not np.array_equal(train(dataclasses.replace(config, seed=8), track_cost=False).actor, a.actor)


@pytest.mark.parametrize(
    "change, key",
    [
        ({"scenario": "three_robot"}, "scenario"),
        ({"critic_rate": 0.0}, "critic_rate"),
        ({"actor_rate": -1.0}, "actor_rate"),
        ({"dt": 0.0}, "dt"),
        ({"initial_weights": (1.5, -1.0, 1.0)}, "initial_weights"),
        ({"initial_weights": (1.5, 1.0, 60.0)}, "initial_weights"),  # stable in continuous time, not at 10 Hz
    ],
)
def test_bad_configs_are_refused_before_work(change, key) -> None:
    with pytest.raises(TrainingConfigError) as info:
        train(dataclasses.replace(TrainingConfig(), **change))
    assert info.value.key == key and "\n" not in str(info.value)


def test_shipped_actors_load_and_beat_their_initial_policy() -> None:
    for name, target in (("two_robot_1m", 1.05), ("four_robot_sim", 1.003)):
        actor = load_pretrained(name)
        ratios = actor.metadata["cost_ratios"]
        assert ratios["formation_continuous_to_lqr"] < ratios["formation_continuous_initial_to_lqr"]
        assert ratios["formation_continuous_to_lqr"] <= target
        assert sum(actor.metadata["history"]["collisions"]) == 0
        assert actor.gains == (actor.metadata["k_q"], actor.metadata["k_p"])
        assert isinstance(actor.controller(), FormationController)
    assert load_pretrained("four_robot_sim").metadata["cost_ratios"]["start_continuous_to_lqr"] <= 1.04


def test_cost_ratios_are_in_the_benchmark_cost_not_the_training_cost() -> None:
    config = TrainingConfig(episodes=2, steps=100, q_weight=2.0)
    result = train(config)
    gain = shared_gain(*result.gains)
    paper = scenario_comparison(get_scenario(config.scenario), "formation").ratio(gain)
    own = scenario_comparison(get_scenario(config.scenario), "formation", q_weight=2.0).ratio(gain)
    assert result.history.cost_ratio[-1] == pytest.approx(paper, rel=1e-12) and abs(paper - own) > 1e-3
    changed = train(dataclasses.replace(config, benchmark=CostWeights(q_weight=2.0)))
    assert changed.history.cost_ratio[-1] == pytest.approx(own, rel=1e-12)
    assert np.array_equal(changed.actor, result.actor)  # the benchmark judges, it does not train
    assert TrainingConfig.from_dict(json.loads(json.dumps(changed.config.to_dict()))) == changed.config


def test_retraining_from_the_shipped_json_gives_the_same_weights() -> None:
    actor = load_pretrained("two_robot_1m")
    result = train(actor.config, track_cost=False)
    assert np.abs(result.actor - actor.actor).max() < 1e-9
    assert np.abs(result.critic - actor.critic).max() < 1e-9


def test_retraining_the_four_robot_actor() -> None:
    actor = load_pretrained("four_robot_sim")
    assert np.abs(train(actor.config, track_cost=False).actor - actor.actor).max() < 1e-9


def test_malformed_weights_files_are_one_line_errors(tmp_path) -> None:
    for suffix in (".npz", ".json"):
        shutil.copy(PRETRAINED_DIR / f"two_robot_1m{suffix}", tmp_path / f"a{suffix}")
    assert load_pretrained(tmp_path / "a.npz").gains == load_pretrained("two_robot_1m").gains
    (tmp_path / "missing.npz").write_bytes(b"")
    cases = {
        tmp_path / "nothere.npz": "no such file",
        tmp_path / "missing.npz": "not a readable",
    }
    np.savez(tmp_path / "b.npz", actor=np.zeros((2, 3)))
    shutil.copy(tmp_path / "a.json", tmp_path / "b.json")
    cases[tmp_path / "b.npz"] = "missing array 'critic'"
    shutil.copy(tmp_path / "a.npz", tmp_path / "c.npz")
    meta = json.loads((tmp_path / "a.json").read_text())
    meta["config"]["actor_rate"] = -1
    (tmp_path / "c.json").write_text(json.dumps(meta))
    cases[tmp_path / "c.npz"] = "actor_rate"
    for path, problem in cases.items():
        with pytest.raises(PretrainedError) as info:
            load_pretrained(path)
        named = path.with_suffix(".json") if problem == "actor_rate" else path
        assert str(named) in str(info.value) and problem in str(info.value) and "\n" not in str(info.value)


def test_controller_step_is_unclamped_and_keeps_nan() -> None:
    controller = load_pretrained("two_robot_1m").controller()
    out = controller.step(0.0, np.array([[0.0, 0.0, 0.0], [-1.0, -1.5, 0.0]]), np.array([[5.0, 0.0], [0.0, 0.0]]))
    assert out.v[0] > 0.4 and out.errors.shape == (2, 4) and out.adjacency.tolist() == [[0, 1], [1, 0]]
    bad = controller.step(0.0, np.array([[np.nan, 0.0, 0.0], [-1.0, -1.5, 0.0]]), np.zeros((2, 2)))
    assert not np.all(np.isfinite(bad.v))


def test_learned_gain_keeps_the_1m_spacing_on_the_circle() -> None:
    controller = load_pretrained("two_robot_1m").controller()
    result = simulate_deployment(controller, TWO_ROBOT_STARTS, velocity_noise=(0.005, 0.01), pose_noise=(0.005, 0.005))
    assert result.phases["circle"].rms <= 0.02 and result.phases["circle"].max <= 0.02
    assert result.phases["last_150"].rms <= 0.03 * 0.5 and result.phases["after_settle"].max <= 0.05 * 0.7
    assert np.all(np.abs(result.commands) <= 0.4 + 1e-12)


def test_a_weak_gain_does_not_keep_the_spacing() -> None:  # the deployment test above can fail
    sc = load_pretrained("two_robot_1m").scenario
    controller = FormationController(sc.formation, sc.reference(), Policy(0.05, 0.2))
    assert simulate_deployment(controller, TWO_ROBOT_STARTS).phases["circle"].rms > 0.02
