"""`p3dx-hil export RUN_DIR --bag OUT.bag | --rosbag2 OUT_DIR`: a run folder as a ROS bag (p3dx_hil.ros.bag).

The topics and types are those `run --ros` publishes; the ROS 1 bag plays with `rosbag play`, the ROS 2
one (MCAP storage) with `ros2 bag play`. Needs the rosbags library (`pip install 'p3dx-hil[bags]'`), no ROS.
A missing or bad run folder, or an output that exists, is one line and exit 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

# rosbags, numpy and the run's modules are imported by `main`: `export --help` builds its parser from argparse alone.


def configure(parser: argparse.ArgumentParser, name: str) -> None:
    parser.add_argument("run_dir", metavar="RUN_DIR", type=Path, help="a run folder (ticks.csv, events.log)")
    parser.add_argument("--bag", type=Path, metavar="OUT.bag", help="write a ROS 1 bag (v2.0) here")
    parser.add_argument("--rosbag2", type=Path, metavar="OUT_DIR", help="write a ROS 2 bag (MCAP storage) in this new folder")


def main(args: argparse.Namespace) -> int:
    from drivers.errors import InputError

    if args.bag is None and args.rosbag2 is None:
        raise InputError("nothing to write: give --bag OUT.bag, --rosbag2 OUT_DIR, or both")
    for out in (args.bag, args.rosbag2):
        if out is not None and out.exists():
            raise InputError(f"{out}: exists already (a bag is never written over)")
    from p3dx_hil.ros.bag import read_run, write_bag, write_rosbag2

    record = read_run(args.run_dir, lambda text: print(f"p3dx-hil export: {text}", file=sys.stderr))
    for out, write, kind in ((args.bag, write_bag, "ROS 1 bag"), (args.rosbag2, write_rosbag2, "ROS 2 bag (MCAP)")):
        if out is not None:
            try:
                count = write(record, out)
            except OSError as exc:
                raise InputError(f"{out}: {exc.strerror or exc}") from None
            print(f"{out}: {kind}, {count} messages, {len(record.ticks)} ticks of {', '.join(record.robots)}")
    return 0
