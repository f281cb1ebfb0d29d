"""Every script in benchmarks/ runs, in its short mode (`--quick`), so that none rots: it exits 0 and prints figures.

Found by glob: a new script is run too, and must take `--quick`. What the figures are is not judged here (the
machine is shared; speed is the benchmarks' to print, not a test's to assert).
"""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted((ROOT / "benchmarks").glob("*.py"))
# a measured figure: a decimal (1.035, 0.22), or a whole number with its unit (1 ms, 50 %); not a bare count
FIGURE = re.compile(r"\d\.\d|\d\s*(?:ms|us|s|cm|MB)\b|\d\s*%")


def test_the_benchmarks_are_found():
    assert len(SCRIPTS) >= 12 and (ROOT / "benchmarks" / "bench_driver.py") in SCRIPTS


@pytest.mark.timeout(120)
@pytest.mark.parametrize("script", SCRIPTS, ids=[s.stem for s in SCRIPTS])
def test_a_benchmark_runs_in_its_short_mode(script, tmp_path):
    needs = re.search(r"^REQUIRES = \(([^)]*)\)", script.read_text(), re.M)  # what a script cannot run without
    for module in re.findall(r"[\"']([\w.]+)[\"']", needs.group(1)) if needs else ():
        if importlib.util.find_spec(module) is None:
            pytest.skip(f"{script.name} needs {module}, not importable here")
    env = {**os.environ, "MPLBACKEND": "Agg"}
    done = subprocess.run([sys.executable, str(script), "--quick"], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=110)
    assert done.returncode == 0, f"{script.name} --quick exited {done.returncode}:\n{done.stderr[-3000:]}"
    lines = [line for line in done.stdout.splitlines() if FIGURE.search(line)]
    assert lines, f"{script.name} --quick printed no figure:\n{done.stdout[-2000:]}"
    assert not re.search(r"\bnan\b", done.stdout), f"{script.name} --quick printed nan:\n{done.stdout[-2000:]}"
