"""Shipped trained actors: `<name>.npz` (weights) + `<name>.json` (scenario, config, seed, costs, history).

`load_pretrained(name)` reads one (a name shipped in `controllers/pretrained/`, or a path to a `.npz`);
anything missing or malformed is a `PretrainedError` naming the file and the problem.
"""

from __future__ import annotations

import json
import platform
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controllers.actor_critic import gain_matrix, make_basis
from controllers.deployment import DEFAULT_LOOKAHEAD, FormationController, Policy
from controllers.errors import ControllersError, PretrainedError
from controllers.evaluation import cost_report
from controllers.graph import Array
from controllers.lqr import shared_gain
from controllers.scenarios import Scenario, get_scenario
from controllers.training import TrainingConfig, TrainingResult

PRETRAINED_DIR = Path(__file__).with_name("pretrained")
SHIPPED = ("two_robot_1m", "four_robot_sim", "wedge_8", "ring_16")
FORMAT = 1


@dataclass(frozen=True)
class Pretrained:
    """A trained shared policy with its provenance."""

    name: str
    actor: Array  # (N, F) final actor weights per agent
    critic: Array  # (N, F)
    gains: tuple[float, float]  # (k_q, k_p) of u = -k_q e_q - k_p e_p
    metadata: dict[str, Any]

    @property
    def config(self) -> TrainingConfig:
        return TrainingConfig.from_dict(self.metadata["config"])

    @property
    def scenario(self) -> Scenario:
        return get_scenario(self.metadata["scenario"])

    def policy(self, feedforward: bool = False) -> Policy:
        return Policy(self.gains[0], self.gains[1], feedforward)

    def controller(
        self, lookahead: float = DEFAULT_LOOKAHEAD, dt: float | None = None, feedforward: bool = False
    ) -> FormationController:
        """The deployed controller of this actor's scenario (formation, reference) at `dt` (default: training's)."""
        scenario = self.scenario
        return FormationController(
            scenario.formation, scenario.reference(), self.policy(feedforward), lookahead, dt or self.config.dt
        )


def metadata_for(result: TrainingResult, name: str) -> dict[str, Any]:
    """Everything the JSON holds: enough to retrain the same weights and to judge them."""
    config = result.config
    basis = make_basis(config.basis)
    initial = gain_matrix(basis, basis.lift(np.array(config.initial_weights)), config.r_self)
    k_q, k_p = result.gains
    return {
        "format": FORMAT,
        "name": name,
        "scenario": config.scenario,
        "seed": config.seed,
        "config": config.to_dict(),
        "episodes_run": int(result.history.steps.size),
        "k_q": k_q,
        "k_p": k_p,
        "gain_matrix": result.gain.tolist(),
        "actor": result.actor.tolist(),
        "critic": result.critic.tolist(),
        "cost_ratios": cost_report(get_scenario(config.scenario), shared_gain(k_q, k_p), initial, config.dt,
                                   **config.benchmark_weights),
        "history": result.history.to_dict(),
        "deployment": {"lookahead": DEFAULT_LOOKAHEAD, "feedforward": False},
        "versions": {"python": platform.python_version(), "numpy": np.__version__},  # training is numpy only
    }


def weight_arrays(result: TrainingResult) -> dict[str, Any]:
    """The arrays of the `.npz`."""
    return {"actor": result.actor, "critic": result.critic, "gains": np.array(result.gains)}


def load_pretrained(name: str | Path) -> Pretrained:
    """A shipped actor by name (one of `SHIPPED`) or a `.npz` path with its `.json` beside it."""
    path = Path(name)
    if path.suffix != ".npz":
        if str(name) not in SHIPPED:
            raise ControllersError(f"unknown pretrained actor {str(name)!r}; shipped: {', '.join(SHIPPED)} (or a .npz path)")
        path = PRETRAINED_DIR / f"{name}.npz"
    meta_path = path.with_suffix(".json")
    arrays = _read_npz(path)
    metadata = _read_json(meta_path)
    for key in ("scenario", "config", "k_q", "k_p"):
        if key not in metadata:
            raise PretrainedError(str(meta_path), f"no {key!r} entry")
    try:
        config = TrainingConfig.from_dict(metadata["config"])
        config.validate()
    except (ControllersError, TypeError) as exc:
        raise PretrainedError(str(meta_path), f"bad training config ({exc})") from None
    n, f = get_scenario(config.scenario).size, make_basis(config.basis).size
    for key in ("actor", "critic"):
        value = arrays[key]
        if value.shape != (n, f) or not np.all(np.isfinite(value)):
            raise PretrainedError(str(path), f"{key!r} must be {n}x{f} finite numbers, found shape {value.shape}")
    gains = (float(metadata["k_q"]), float(metadata["k_p"]))
    if not np.allclose(gains, arrays["gains"], rtol=0, atol=1e-12):
        raise PretrainedError(str(path), f"gains {arrays['gains'].tolist()} disagree with the JSON's {list(gains)}")
    return Pretrained(path.stem, arrays["actor"], arrays["critic"], gains, metadata)


def _read_npz(path: Path) -> dict[str, Array]:
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {key: np.asarray(data[key], dtype=float) for key in data.files}
    except FileNotFoundError:
        raise PretrainedError(str(path), "no such file") from None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise PretrainedError(str(path), f"not a readable .npz weights file ({exc.__class__.__name__})") from None
    missing = [key for key in ("actor", "critic", "gains") if key not in arrays]
    if missing:
        raise PretrainedError(str(path), f"missing array {missing[0]!r} (has {', '.join(sorted(arrays)) or 'none'})")
    return arrays


def _read_json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise PretrainedError(str(path), "no such file (the metadata must sit beside the weights)") from None
    except (OSError, ValueError) as exc:
        raise PretrainedError(str(path), f"not readable JSON ({exc.__class__.__name__})") from None
    if not isinstance(data, dict):
        raise PretrainedError(str(path), "the top level must be an object")
    return data
