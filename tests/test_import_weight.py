"""What `--help` and the driver cost: neither imports the filter (filterpy) nor scipy, ~1 s of imports."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("filterpy", "scipy")
DRIVER = ("drivers.robot", "drivers.session", "drivers.replay", "drivers.capture", "drivers.odometry")


def _imported_after(code: str) -> list[str]:
    probe = f"import sys\n{code}\nprint(sorted(m for m in {HEAVY!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True, cwd=ROOT)
    return eval(out.stdout.strip().splitlines()[-1])  # a list of names: what the probe printed


def test_the_driver_imports_no_filter():
    assert _imported_after("\n".join(f"import {m}" for m in DRIVER)) == []


# run and agent import the run loop (and with it the filter) when their module loads: their --help is
# lighter only once the CLI imports it inside `main`
@pytest.mark.parametrize("command", ["probe", "drive", "ports", "plot", "replay", "train"])
def test_help_of_a_subcommand_imports_no_filter(command):
    code = ("from p3dx_hil.cli import main\n"
            f"try:\n    main([{command!r}, '--help'])\nexcept SystemExit:\n    pass")
    assert _imported_after(code) == []
