"""The learning folder (`--out DIR`), written as a session goes: `episodes/episode-NNNN/` (each episode's run
folder, as `run` writes it), `episodes.csv` and `learning.mcap` (one record per episode: how it ended, its cost,
every agent's weights, their disagreement after the gossip, the actor's gains and cost over LQR), `learned.npz` +
`learned.json` (the agents' last good actor, written at the end and on every way out, deployable as
`controller: DIR/learned.npz`, with its provenance), `summary.json`, `learning.png` (like the paper's Fig.
2g/2h) and `state.json` (where `--resume DIR` goes on from: the commit point, written after an episode's other
records, which `--resume` rewrites from it). A new session goes into a new or empty folder only.
"""

from __future__ import annotations

import csv
import json
import math
import os
import platform
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from controllers.experience import ConsensusLearner, EpisodeRecord
from controllers.pretrained import metadata_for, weight_arrays
from controllers.training import TrainingConfig, TrainingHistory, TrainingResult, settled
from p3dx_hil.config.file import ConfigError
from p3dx_hil.config.learn import LearnConfig
from p3dx_hil.core.stops import StopKind

LEARNED = "learned"  # learned.npz, learned.json


# what a learning folder holds: a folder holding any of these is a session's (or what is left of one)
SESSION_FILES = ("state.json", "config.json", "episodes.csv", "learning.mcap", "summary.json", "episodes")


def new_folder(out: Path) -> None:
    """A new session goes into a new or empty folder: never over another session's records (nor mixed with them)."""
    if out.exists() and not out.is_dir():
        raise ConfigError("--out", "", str(out), "a folder for the learning session, not a file")
    if not out.is_dir() or not any(out.iterdir()):
        return
    if (out / "state.json").is_file():
        raise ConfigError("--out", "", str(out), f"a new or empty folder: it holds a learning session (go on with "
                                                 f"--resume {out}, or choose another --out)")
    held = sorted(p.name for p in out.iterdir())
    session = [name for name in SESSION_FILES if name in held]
    listed = ", ".join(held[:3]) + (", ..." if len(held) > 3 else "")
    what = f"a stopped session's {', '.join(session)}" if session else f"other files ({listed})"
    raise ConfigError("--out", "", str(out), f"a new or empty folder: it holds {what}")


def set_aside(folder: Path) -> None:
    """Rename a run folder of an episode that was not kept, so that the episode's new run has the name."""
    if folder.exists():
        k = 1
        while folder.with_name(f"{folder.name}.interrupted-{k}").exists():
            k += 1
        folder.rename(folder.with_name(f"{folder.name}.interrupted-{k}"))


def read_state(out: Path) -> dict[str, Any]:
    path = out / "state.json"
    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, NotADirectoryError):
        raise ConfigError(str(out), "--resume", str(out), "a learning folder with a state.json (from p3dx-hil learn)") from None
    except ValueError as exc:
        raise ConfigError(str(path), "", "not JSON", f"the state learn writes ({exc})") from None


def write_episode(out: Path, learner: ConsensusLearner, records: list[EpisodeRecord]) -> None:
    """The episodes so far (episodes.csv, learning.mcap), then the weights and records to resume from: state.json,
    written last, is the commit point (an episode is kept once it is in), and each file is replaced whole, so a kill
    at any instant leaves every file whole and the others at most one episode ahead of it (`--resume` rewrites them
    from it)."""
    write_records(out, records)
    write_atomically(out / "state.json", json.dumps({"weights": learner.weights.tolist(),
                                            "records": [asdict(r) for r in records]}))


def write_records(out: Path, records: list[EpisodeRecord]) -> None:
    """episodes.csv and learning.mcap of `records`, each rewritten whole (a few hundred small rows)."""
    rows = [r.row() for r in records]
    tmp = out / ".episodes.csv.tmp"
    with tmp.open("w", newline="") as f:
        if rows:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
    os.replace(tmp, out / "episodes.csv")
    write_mcap(out / "learning.mcap", records)


def history(records: list[EpisodeRecord]) -> TrainingHistory:
    return TrainingHistory(
        actor_sum=np.array([r.actor_sum for r in records]), critic_sum=np.array([r.critic_sum for r in records]),
        actor_disagreement=np.array([r.disagreement for r in records]),
        critic_disagreement=np.array([r.disagreement for r in records]),
        collisions=np.array([ended_as(r) == StopKind.SAFETY_DISTANCE.value for r in records]),  # the paper's collisions
        steps=np.array([r.steps for r in records]), cost_ratio=np.array([r.cost_over_lqr for r in records]),
    )


def write_actor(out: Path, learner: ConsensusLearner, config: LearnConfig, records: list[EpisodeRecord],
                 identities: dict[str, Any]) -> None:
    """learned.npz and its JSON: loadable by `load_pretrained`, so a run config can deploy it."""
    f = learner.size
    weights = learner.good
    result = TrainingResult(config.training, weights[:, :f].copy(), weights[:, f:].copy(), history(records),
                            np.zeros((0, weights.shape[0], 2)), np.zeros((0, 2)))
    metadata = metadata_for(result, LEARNED)
    metadata["learned_on"] = {"config": config.run.to_dict(), "source": config.source, "robots": identities,
                              "episodes": len(records), "arena": config.arena, "reset": config.reset,
                              "host": platform.node()}
    arrays = weight_arrays(result)
    tmp = out / f".{LEARNED}.tmp.npz"
    np.savez(tmp, **arrays)
    os.replace(tmp, out / f"{LEARNED}.npz")
    write_atomically(out / f"{LEARNED}.json", json.dumps(metadata, indent=1) + "\n")


def write_summary(out: Path, config: LearnConfig, learner: ConsensusLearner, records: list[EpisodeRecord],
             stopped: str | None, identities: dict[str, Any]) -> dict[str, Any]:
    last = records[-1] if records else None
    summary = {
        "episodes": len(records),
        "settled": bool(records) and not stopped and settled_on(records, config.training),  # the stop rule ended it
        "stopped": stopped,
        "cost_over_lqr": float(learner.cost_over_lqr()),  # on the formation's graph, as `train` reports it
        "cost_over_lqr_start": float(learner.cost_over_lqr("start")),  # on the starts' graph (a star on 4 robots)
        "weight_disagreement": learner.disagreement(),
        "k_q": last.k_q if last else math.nan,
        "k_p": last.k_p if last else math.nan,
        "ended": ended_counts(records),
        "spacing_during_learning": spacing_stats(records),
        "robots": identities,
        "learned": str(out / f"{LEARNED}.npz"),
    }
    write_atomically(out / "summary.json", json.dumps(summary, indent=1) + "\n")
    return summary


def settled_on(records: list[EpisodeRecord], training: TrainingConfig) -> bool:
    """`train`'s stop rule (the recipe's: the mean actor's moving average settled) on the episodes so far. Every
    agent holds the team's weights (one laptop's too: it forms the team's update), so all stop at one episode."""
    f = len(records[0].weights[0]) // 2
    means = [np.asarray(r.weights)[:, f:].mean(0) for r in records]
    return settled(means, training.stop_window, training.stop_tolerance)


def ended_counts(records: list[EpisodeRecord]) -> dict[str, int]:
    """How many episodes ended which way, by kind of stop (completed, safety distance, arena, stale link, spacing
    bound, ...), or the stop reason's first words for a kind the core does not name (a signal, an exception; the
    full reasons are in episodes.csv)."""
    kinds = [ended_as(r) for r in records]
    return {k: kinds.count(k) for k in sorted(set(kinds))}


def ended_as(record: EpisodeRecord) -> str:
    """An episode's end as `ended_counts` counts it. A record resumed from a session's state of before kinds were
    kept is read by its words."""
    first_words = record.ended.split(":", 1)[0]
    if record.ended_kind:
        return first_words if record.ended_kind == StopKind.OTHER.value else record.ended_kind
    for kind in (StopKind.SAFETY_DISTANCE, StopKind.STALE_LINK, StopKind.SPACING):
        if kind.value in record.ended:
            return kind.value
    return StopKind.ARENA.value if "left the arena" in record.ended else first_words


def figure(out: Path, training: TrainingConfig, records: list[EpisodeRecord]) -> None:
    """Like the paper's Fig. 2g/2h: the weight sums per agent and their disagreement, per episode."""
    if not records:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    episodes = [r.episode for r in records]
    axes[0].plot(episodes, [r.actor_sum for r in records])
    axes[0].plot(episodes, [r.critic_sum for r in records], "--")
    axes[0].set(title="sum of each agent's weights (actor -, critic --)", xlabel="episode")
    axes[1].semilogy(episodes, np.maximum([r.disagreement for r in records], 1e-17))
    axes[1].set(title="max ||W_i - W_j|| after the gossip", xlabel="episode")
    axes[2].plot(episodes, [r.cost_over_lqr for r in records])
    axes[2].set(title="cost over the centralised LQR", xlabel="episode")
    fig.suptitle(f"learned on the robots ({training.scenario}): k_q={records[-1].k_q:.3f}, k_p={records[-1].k_p:.3f}")
    fig.tight_layout()
    fig.savefig(out / "learning.png", dpi=100)
    plt.close(fig)


def write_mcap(path: Path, records: list[EpisodeRecord]) -> None:
    """The episodes so far as `/learning/episode` messages (rewritten whole: a few hundred small records)."""
    from mcap.writer import Writer

    tmp = path.with_name(f".{path.name}.tmp")
    with tmp.open("wb") as f:
        writer = Writer(f)
        writer.start()
        schema = writer.register_schema("p3dx_hil.LearningEpisode", "jsonschema",
                                        json.dumps({"type": "object"}).encode())
        channel = writer.register_channel("/learning/episode", "json", schema)
        for r in records:
            ns = r.episode * 1_000_000_000
            writer.add_message(channel, log_time=ns, publish_time=ns, data=json.dumps(asdict(r)).encode())
        writer.finish()
    os.replace(tmp, path)


def write_atomically(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def resumed_weights(out: Path, state: dict[str, Any], config: LearnConfig) -> np.ndarray:
    weights = np.array(state["weights"], dtype=float)
    robots = len(config.run.robots)
    if weights.ndim != 2 or len(weights) != robots:
        raise ConfigError("--resume", "", str(out), f"a learning folder of the {robots} robots of {config.source} "
                                                    f"(its state.json holds {len(weights)} agents' weights)")
    return weights


def spacing_stats(records: list[EpisodeRecord]) -> dict[str, Any] | None:
    """What exploring cost the formation: the episodes' RMS separation errors, their median and worst (m)."""
    rms = sorted(r.spacing_rms for r in records if math.isfinite(r.spacing_rms))
    if not rms:
        return None
    return {"median_rms_m": float(np.median(rms)), "max_rms_m": rms[-1], "episodes": len(rms)}
