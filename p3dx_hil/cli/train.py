"""`p3dx-hil train [CONFIG]`: train the consensus actor-critic in simulation, write weights, metadata and a figure.

With no CONFIG it trains the default 2-robot scenario (`two_robot_1m`) with its shipped settings.
Writes `<out>/<name>.npz`, `<name>.json` (loadable by `controllers.pretrained.load_pretrained`) and, unless
`--no-plot`, the figure `<name>.png`, drawn by a forked child that imports matplotlib while the parent trains.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import signal
import sys
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from controllers.training import EpisodeSummary, TrainingConfig, TrainingResult

# The training's modules (numpy, the controllers) are imported by the functions that use them: `train --help`
# builds its parser from argparse alone.

DEFAULT_SOURCE = "(built-in defaults)"


def configure(parser: argparse.ArgumentParser, name: str = "train") -> None:
    parser.add_argument("config", nargs="?", metavar="CONFIG", help="training YAML, e.g. configs/train/*.yaml "
                        "(default: the 2-robot scenario)")
    parser.add_argument("--out", type=Path, default=Path("trained"), help="directory for the weights (default: ./trained)")
    parser.add_argument("--name", help="file name stem (default: the scenario's name)")
    parser.add_argument("--seed", type=int, help="override the config's seed")
    parser.add_argument("--episodes", type=int, help="override the config's number of episodes")
    parser.add_argument("--no-plot", action="store_true", help="do not draw the figure")


def read_config(path: str | Path) -> TrainingConfig:
    """A validated TrainingConfig from YAML (its keys and their rules are TrainingConfig's); every problem is one
    `ConfigError` naming the file and key."""
    from controllers.errors import TrainingConfigError
    from controllers.training import TrainingConfig
    from p3dx_hil.config.file import ConfigError, load_yaml

    source = str(path)
    try:
        config = TrainingConfig.from_dict(load_yaml(path))
    except TrainingConfigError as exc:
        raise ConfigError(source, exc.key, exc.found, exc.allowed) from None
    return checked(config, source)


def checked(config: TrainingConfig, source: str) -> TrainingConfig:
    """Validate before any work; a bad value becomes the CLI's one-line ConfigError."""
    from controllers.errors import TrainingConfigError
    from p3dx_hil.config.file import ConfigError

    try:
        config.validate()
    except TrainingConfigError as exc:
        raise ConfigError(source, exc.key, exc.found, exc.allowed) from None
    return config


def main(args: argparse.Namespace) -> int:
    import numpy as np

    from controllers.pretrained import metadata_for, weight_arrays
    from controllers.training import TrainingConfig

    source = args.config or DEFAULT_SOURCE
    config = read_config(args.config) if args.config else TrainingConfig()
    overrides = {k: getattr(args, k) for k in ("seed", "episodes") if getattr(args, k) is not None}
    if overrides or not args.config:
        config = checked(dataclasses.replace(config, **overrides), f"{source} (with options)" if overrides else source)
    name = args.name or config.scenario
    print(f"training {config.scenario}: {config.episodes} episodes of {config.episode_steps} steps, seed {config.seed}")
    with _FigureProcess(enabled=not args.no_plot) as figure, single_threaded_blas():
        result = _train_with_progress(config)
        metadata = metadata_for(result, name)
        out: Path = args.out
        out.mkdir(parents=True, exist_ok=True)
        np.savez(out / f"{name}.npz", **weight_arrays(result))
        (out / f"{name}.json").write_text(json.dumps(metadata, indent=1) + "\n", encoding="utf-8")
        figure.draw(result, out / f"{name}.png")
        ratios = metadata["cost_ratios"]
        print(
            f"k_q={metadata['k_q']:.4f} k_p={metadata['k_p']:.4f}  cost/LQR {ratios['formation_continuous_to_lqr']:.4f} "
            f"(initial {ratios['formation_continuous_initial_to_lqr']:.4f})  collisions {int(result.history.collisions.sum())}"
        )
        figure.wait()
    print(f"wrote {out / (name + '.npz')}, {name}.json" + ("" if args.no_plot else f", {name}.png"))
    return 0


class _FigureProcess:
    """The training figure, drawn by a child forked before the training: its matplotlib import (0.4 s, two thirds of
    the figure's cost) runs beside the training. `draw` sends it the result; `wait` returns when the PNG is written
    and raises what drawing raised; leaving the context ends the child in every case (a closed pipe is its
    signal to exit), so none outlives the command. Disabled (`--no-plot`), all three do nothing; where a process
    cannot fork (Windows), `draw` draws the figure itself."""

    def __init__(self, enabled: bool) -> None:
        self._process: Any = None
        self.enabled = enabled
        if enabled:
            import multiprocessing  # not for --no-plot

            if "fork" not in multiprocessing.get_all_start_methods():
                return
            context = multiprocessing.get_context("fork")
            self._conn, child = context.Pipe()
            for stream in (sys.stdout, sys.stderr):  # the child flushes its copy of the buffers when it ends
                stream.flush()
            self._process = context.Process(target=_draw_when_sent, args=(child, self._conn), daemon=True)
            self._process.start()
            child.close()

    def __enter__(self) -> _FigureProcess:
        return self

    def draw(self, result: TrainingResult, path: Path) -> None:
        if self._process is not None:
            self._conn.send((result, path))
        elif self.enabled:
            from p3dx_hil.output.plots import plot_training

            plot_training(result, path)

    def wait(self) -> None:
        if self._process is None:
            return
        try:
            error = self._conn.recv()
        except EOFError:
            error = RuntimeError(f"the figure's process ended (exit code {self._process.exitcode}) without drawing it")
        if error is not None:
            raise error

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None, tb: TracebackType | None) -> None:
        if self._process is not None:
            self._conn.close()
            self._process.join()


def _draw_when_sent(conn: Any, parents_end: Any) -> None:
    """The figure process: import the plotting, then draw what the parent sends and answer None or the error."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a Ctrl-C is the parent's to handle; it closes the pipe
    parents_end.close()  # so that the parent's end closing, even by its death, is an end of file here
    from p3dx_hil.output.plots import plot_training

    try:
        result, path = conn.recv()
    except EOFError:  # the parent ended before the figure (an error, Ctrl-C)
        return
    try:
        plot_training(result, path)
    except Exception as exc:
        conn.send(exc)
    else:
        conn.send(None)


def single_threaded_blas() -> Any:
    """A context in which BLAS runs on one thread: training's matrices are tiny (4N x 4N at most), threads only
    wait for each other, and on a busy machine an `expm` or a 32-robot product then takes milliseconds."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1, user_api="blas")


def _train_with_progress(config: TrainingConfig) -> TrainingResult:
    from controllers.training import train

    if not sys.stdout.isatty():
        def line(episode: int, s: EpisodeSummary) -> None:
            print(f"episode {episode + 1}/{s.episodes} cost/LQR {s.cost_ratio:.4f} disagreement {s.disagreement:.2e}"
                  + (" COLLISION" if s.collision else ""), flush=True)
        return train(config, line)
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    with Progress(TextColumn("episode"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[status]}"),
                  TimeRemainingColumn()) as bar:
        task = bar.add_task("train", total=config.episodes, status="")

        def update(episode: int, s: EpisodeSummary) -> None:
            bar.update(task, completed=episode + 1,
                       status=f"cost/LQR {s.cost_ratio:.4f}  disagreement {s.disagreement:.1e}")
        return train(config, update)
