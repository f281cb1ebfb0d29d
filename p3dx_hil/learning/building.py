"""How a `FormationEnv` is built from what an RL user gives in code: its run config (a run or learn config, as a path
or loaded, or a number of robots), its run folder (its own, even where two envs are given one) and the folder of
each of its copies."""

from __future__ import annotations

import itertools
import logging
import threading
from pathlib import Path

from p3dx_hil.config.file import load_yaml
from p3dx_hil.config.learn import LearnConfig, load_learn_config
from p3dx_hil.config.run import RunConfig, default_config, load_run_config
from p3dx_hil.learning.formations import line_formation


class UnknownAgent(KeyError):
    """A name that is not one of the env's agents."""

    def __str__(self) -> str:
        return str(self.args[0])


log = logging.getLogger("p3dx_hil.learning.env")
COPIES = itertools.count(1)  # copies made in this process (an unrecorded copy's seed)


def run_config_of(config: RunConfig | LearnConfig | str | Path | None,
                  robots: int | None) -> tuple[RunConfig, LearnConfig | None]:
    """The run config of `config` (a run or learn config, as a path or loaded), and the learn config if it is one;
    with `robots`, N embedded robots in a line on its settings."""
    learn = None
    if isinstance(config, (str, Path)):
        if "learning" in load_yaml(config):
            learn = load_learn_config(config)
        else:
            config = load_run_config(str(config))
    if isinstance(config, LearnConfig):
        learn = config
    run = learn.run if learn is not None else (default_config() if config is None else config)
    if not isinstance(run, RunConfig):
        raise TypeError(f"FormationEnv(config=...): a RunConfig, a LearnConfig or a config's path, got {type(run).__name__}")
    return (run if robots is None else line_formation(robots, run)), learn


def claim_copy_dir(base: Path) -> tuple[Path, int]:
    """`base/copy-N/` for the first N no other copy has: made here, so that two copies never share one."""
    for n in itertools.count(1):
        path = base / f"copy-{n}"
        try:
            path.mkdir(parents=True)
            return path, n
        except FileExistsError:
            continue
    raise AssertionError("unreachable")


def new_run_dir(config: RunConfig) -> Path:
    """A new `runs/<stamp>-env/` (under the config's `record.out_dir`), made here."""
    from p3dx_hil.record.folder import new_run_dir as made

    return Path(made(config.record.out_dir, suffix="-env"))


class RunDirs:
    """The run folders this process's recording envs hold, so that no two record in one (each episode is
    `RUN_DIR/episode-NNNN/`, counted per env: the second would write over the first's). An env given a folder that
    a live env holds records in its own `RUN_DIR/env-N/` instead (N from 2: the first no env holds), and says so in
    one line (a warning); what an RL user's two envs on one folder (a training and an evaluation env) expect, as
    copies take `RUN_DIR/copy-N/`. A folder is held from the env's construction to its close or its garbage
    collection. Envs of other processes are not seen: give each its own folder."""

    def __init__(self) -> None:
        self._held: set[Path] = set()
        self._lock = threading.Lock()

    def claim(self, run_dir: Path) -> Path:
        """`run_dir`, or the first `run_dir/env-N/` no live env holds, now held by the caller."""
        with self._lock:
            path, n = run_dir, 1
            while path.resolve() in self._held:
                n += 1
                path = run_dir / f"env-{n}"
            self._held.add(path.resolve())
        if path != run_dir:
            log.warning("FormationEnv: %s is another live env's run folder; this env records in %s", run_dir, path)
        return path

    def release(self, claimed: list[Path]) -> None:
        """Let go of the folders in `claimed`, which is emptied (a second release is a no-op)."""
        with self._lock:
            self._held.difference_update(p.resolve() for p in claimed)
            claimed.clear()


RUN_DIRS = RunDirs()  # this process's
