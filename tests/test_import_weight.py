"""What `--help` and the driver cost: neither imports the filter (filterpy), scipy, matplotlib or numpy.

Checked by what the process imported (`-X importtime` names every module), which is exact where a timing is not:
the filter alone was ~0.9 s of `run --help`, matplotlib ~0.5 s of `plot --help`.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from p3dx_hil.cli import COMMANDS

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("filterpy", "scipy")
HELP_HEAVY = ("filterpy", "scipy", "matplotlib", "numpy", "zenoh")  # none is needed to build a parser
DRIVER = ("drivers.robot", "drivers.session", "drivers.replay", "drivers.capture", "drivers.odometry")


def _imported_after(code: str) -> list[str]:
    probe = f"import sys\n{code}\nprint(sorted(m for m in {HEAVY!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True, cwd=ROOT)
    return eval(out.stdout.strip().splitlines()[-1])  # a list of names: what the probe printed


def test_the_driver_imports_no_filter():
    assert _imported_after("\n".join(f"import {m}" for m in DRIVER)) == []


def _help(command: str) -> tuple[subprocess.CompletedProcess[str], set[str]]:
    """`python -X importtime -m p3dx_hil.cli COMMAND --help` as a user runs it, and the top packages it imported."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONIMPORTTIME"}
    done = subprocess.run([sys.executable, "-X", "importtime", "-m", "p3dx_hil.cli", command, "--help"],
                          capture_output=True, text=True, cwd=ROOT, env=env, timeout=60)
    # lines "import time: self | cumulative | <indent>module"
    modules = {line.rsplit("|", 1)[1].strip() for line in done.stderr.splitlines() if line.startswith("import time:")}
    return done, {m.split(".")[0] for m in modules}


def test_importtime_is_read():
    """The probe sees what a command imports (else every test below would pass on nothing)."""
    _, packages = _help("probe")
    assert {"argparse", "p3dx_hil", "drivers"} <= packages


@pytest.mark.parametrize("command", list(COMMANDS))
def test_help_of_a_subcommand_imports_nothing_heavy(command):
    done, packages = _help(command)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.startswith(f"usage: p3dx-hil {command}")
    assert sorted(packages & set(HELP_HEAVY)) == []
