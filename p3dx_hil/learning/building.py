"""How a `FormationEnv` is built from what an RL user gives in code: its run config (a run or learn config, as a path
or loaded, or a number of robots), and the folder of each of its copies."""

from __future__ import annotations

import itertools
from pathlib import Path

from p3dx_hil.config.file import load_yaml
from p3dx_hil.config.learn import LearnConfig, load_learn_config
from p3dx_hil.config.run import RunConfig, default_config, load_run_config
from p3dx_hil.learning.formations import line_formation


class UnknownAgent(KeyError):
    """A name that is not one of the env's agents."""

    def __str__(self) -> str:
        return str(self.args[0])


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
