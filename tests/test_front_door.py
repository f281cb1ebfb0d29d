"""The front door: a script imports from `p3dx_hil` alone, cheaply, and the README's example runs."""

from __future__ import annotations

import importlib
import subprocess
import sys
from pathlib import Path

import p3dx_hil
from drivers.clock import SimClock, WallClock
from drivers.robot import P3dx

ROOT = Path(__file__).resolve().parents[1]


def test_every_exported_name_is_the_object_of_its_home():
    for name, (module, attr) in p3dx_hil._EXPORTS.items():
        assert getattr(p3dx_hil, name) is getattr(importlib.import_module(module), attr), name
    assert sorted(p3dx_hil.__all__) == sorted(p3dx_hil._EXPORTS) and set(p3dx_hil.__all__) <= set(dir(p3dx_hil))


def test_importing_the_package_imports_none_of_its_parts():
    """`p3dx-hil --help` and the CLI's early Ctrl-C rest on this: the names come when first used."""
    heavy = ("numpy", "serial", "drivers.robot", "mock_robot", "p3dx_hil.compose.runner", "p3dx_hil.record.folder")
    code = f"import sys, p3dx_hil; print([m for m in {heavy!r} if m in sys.modules])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == "[]"


def test_a_robot_on_a_simulated_clock_is_unthreaded_by_default():
    assert P3dx("p3dxsim://nobody", clock=SimClock()).threaded is False
    assert P3dx("p3dxsim://nobody", clock=WallClock()).threaded is True
    assert P3dx("p3dxsim://nobody").threaded is True
    assert P3dx("p3dxsim://nobody", clock=SimClock(), threaded=True).threaded is True


def test_the_readme_example_runs(tmp_path, monkeypatch, capsys):
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    section = readme.split("## Scripting an experiment", 1)[1]
    code = section.split("```python\n", 1)[1].split("```", 1)[0]
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "readme_example"}
    exec(compile(code, "README.md", "exec"), namespace)
    result, spacing = namespace["result"], namespace["spacing"]
    assert result.completed and result.steps == len(spacing.errors) == 300
    assert (tmp_path / "runs" / "scripted" / "summary.json").exists()
    assert capsys.readouterr().out.startswith("completed last error ")


def test_a_script_serves_an_emulator_and_drives_it_from_the_front_door_alone():
    from p3dx_hil import Firmware, P3dx, RobotSettings, SimClock, serve_in_process, stop_in_process

    clock = SimClock()
    firmware = Firmware(RobotSettings(), clock)
    url = serve_in_process("front-door", firmware)
    try:
        with P3dx(url, clock=clock) as robot:  # unthreaded on the simulated clock: the script polls
            assert not robot.threaded
            for _ in range(20):
                robot.set_velocity(0.2, 0.0)
                robot.poll()
                clock.sleep(0.1)
        assert firmware.true_pose[0] > 0.2
    finally:
        stop_in_process("front-door")
