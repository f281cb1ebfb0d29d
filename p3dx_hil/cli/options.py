"""The options `run` and `agent` share, and how each changes the run config.

Light to import (argparse only): `--help` builds its parser from here; the config modules come with `main`.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from p3dx_hil.config.run import RunConfig


def add_run_options(parser: argparse.ArgumentParser, out_default: str) -> None:
    parser.add_argument("--out", type=Path, help=f"the run folder (default: {out_default})")
    parser.add_argument("--steps", type=int, help="override the number of 10 Hz ticks")
    parser.add_argument("--no-plot", action="store_true", help="do not draw the figure at the end")
    parser.add_argument("--capture", action=argparse.BooleanOptionalAction, default=None,
                        help="record every link's raw bytes into <robot>.wire.jsonl in the run folder "
                             "(default: record.capture, auto = every robot that is not embedded)")
    parser.add_argument("--ros", action="store_true",
                        help="also publish each tick on ROS 1 (the master of ROS_MASTER_URI; topics in docs/ros.md)")


def with_options(config: RunConfig, args: argparse.Namespace) -> RunConfig:
    """The config with `--steps` and `--capture`/`--no-capture` applied, where given."""
    from dataclasses import replace

    from p3dx_hil.config.file import ConfigError

    if args.steps is not None:
        if args.steps < 1:
            raise ConfigError("--steps", "", args.steps, "an integer >= 1")
        config = replace(config, steps=args.steps)
    if args.capture is not None:
        config = replace(config, record=replace(config.record, capture=args.capture))
    return config


def available_controllers() -> list[str]:
    from controllers.pretrained import SHIPPED

    return list(SHIPPED)
