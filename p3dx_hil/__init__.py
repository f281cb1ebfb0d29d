"""Distributed RL formation control on Pioneer P3-DX robots: the application (configs, run loop, safety, telemetry, CLI).

The front door of a script: everything an experiment needs is importable from here (the robot, the
clocks, the run config, the experiment and its listeners, the RL environment and learning on the robots,
the emulator and how to serve it), e.g.
`from p3dx_hil import SimClock, default_config, run_experiment`. Each name is imported when first
used, so `import p3dx_hil` (and with it `p3dx-hil --help`) stays cheap.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from controllers.deployment import ControlStep
    from drivers.clock import SimClock, WallClock
    from drivers.robot import P3dx
    from mock_robot.faults import Faults
    from mock_robot.firmware import Firmware
    from mock_robot.inprocess import register as serve_in_process
    from mock_robot.inprocess import unregister as stop_in_process
    from mock_robot.settings import RobotSettings
    from mock_robot.tcp import TcpRobotServer
    from p3dx_hil.compose.runner import Experiment, RunResult, open_experiment, run_experiment
    from p3dx_hil.config.learn import load_learn_config
    from p3dx_hil.config.run import RunConfig, default_config, load_run_config
    from p3dx_hil.core.listener import Listener
    from p3dx_hil.core.snapshot import RobotSnapshot, TickSnapshot
    from p3dx_hil.learning.env import FormationEnv
    from p3dx_hil.learning.session import learn

# name -> (module, its name there)
_EXPORTS: dict[str, tuple[str, str]] = {
    "P3dx": ("drivers.robot", "P3dx"),  # the robot (a URL: serial port, socket://, p3dxsim://)
    "WallClock": ("drivers.clock", "WallClock"),
    "SimClock": ("drivers.clock", "SimClock"),  # lock-step: sleeping on it steps the embedded emulators
    "RunConfig": ("p3dx_hil.config.run", "RunConfig"),
    "load_run_config": ("p3dx_hil.config.run", "load_run_config"),
    "default_config": ("p3dx_hil.config.run", "default_config"),
    "Experiment": ("p3dx_hil.compose.runner", "Experiment"),
    "RunResult": ("p3dx_hil.compose.runner", "RunResult"),
    "run_experiment": ("p3dx_hil.compose.runner", "run_experiment"),
    "open_experiment": ("p3dx_hil.compose.runner", "open_experiment"),  # the loop connected, to drive step by step
    "ControlStep": ("controllers.deployment", "ControlStep"),  # what a controller's step returns
    "FormationEnv": ("p3dx_hil.learning.env", "FormationEnv"),  # the robots as a PettingZoo ParallelEnv (the rl extra)
    # learning by experience on the robots: `learn(load_learn_config(path), out_dir)`
    "learn": ("p3dx_hil.learning.session", "learn"),
    "load_learn_config": ("p3dx_hil.config.learn", "load_learn_config"),
    "Listener": ("p3dx_hil.core.listener", "Listener"),  # a sink of the run: on_tick, on_event, close
    "TickSnapshot": ("p3dx_hil.core.snapshot", "TickSnapshot"),
    "RobotSnapshot": ("p3dx_hil.core.snapshot", "RobotSnapshot"),
    "Firmware": ("mock_robot.firmware", "Firmware"),  # the emulated robot
    "RobotSettings": ("mock_robot.settings", "RobotSettings"),
    "Faults": ("mock_robot.faults", "Faults"),
    "TcpRobotServer": ("mock_robot.tcp", "TcpRobotServer"),  # serves a Firmware on socket://host:port
    "serve_in_process": ("mock_robot.inprocess", "register"),  # ... as p3dxsim://NAME, no sockets
    "stop_in_process": ("mock_robot.inprocess", "unregister"),
}

__all__ = [
    "ControlStep", "Experiment", "Faults", "Firmware", "FormationEnv", "Listener", "P3dx", "RobotSettings",
    "RobotSnapshot", "RunConfig", "RunResult", "SimClock", "TcpRobotServer", "TickSnapshot", "WallClock",
    "default_config", "learn", "load_learn_config", "load_run_config", "open_experiment", "run_experiment",
    "serve_in_process", "stop_in_process",
]


def __getattr__(name: str) -> Any:
    try:
        module, attr = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), attr)
    globals()[name] = value  # once imported, a plain attribute
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])
