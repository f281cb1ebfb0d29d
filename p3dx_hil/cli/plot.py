"""`p3dx-hil plot RUN_DIR [--out PNG]`: draw a recorded run like the paper's Fig. 3."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from p3dx_hil.record import FIGURE_PNG  # the drawing (matplotlib, ~0.5 s) only in `main`


def configure(parser: argparse.ArgumentParser, name: str) -> None:
    parser.add_argument("run_dir", metavar="RUN_DIR", type=Path, help="a run folder (holding ticks.csv)")
    parser.add_argument("--out", metavar="PNG", type=Path, default=None,
                        help=f"where to write the figure (default RUN_DIR/{FIGURE_PNG})")


def main(args: argparse.Namespace) -> int:
    from p3dx_hil.output.plots import plot_run

    print(plot_run(args.run_dir, args.out, warn=lambda note: print(f"p3dx-hil plot: {note}", file=sys.stderr)))
    return 0
