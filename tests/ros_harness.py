"""A real ROS 1 master and the node as a real process, for the ROS tests and benchmark.

`Master` starts `roscore -p PORT` on a free port in its own process group and ends that group;
`NodeProcess` runs `p3dx-hil ros URL ...` (this interpreter, this checkout) against it, its output in
files, in its own process group too, so nothing either started outlives a test.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from helpers import free_port

REPO = Path(__file__).resolve().parent.parent



def end_group(proc: subprocess.Popen, first: int = signal.SIGINT, wait: float = 10.0) -> int:
    """Signal `proc`'s process group, wait, then SIGKILL what is left; returns the exit code."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, first)
    try:
        return proc.wait(wait)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        return proc.wait(5.0)


def group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


class Master:
    """`roscore -p PORT` (a free port), ROS_HOME in `home`; `env` is what a client needs to reach it."""

    def __init__(self, home: Path) -> None:
        self.port = free_port()
        self.uri = f"http://127.0.0.1:{self.port}"
        home.mkdir(parents=True, exist_ok=True)
        self.env = {**os.environ, "ROS_MASTER_URI": self.uri, "ROS_HOME": str(home), "ROS_IP": "127.0.0.1",
                    "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
        self.env.pop("ROS_HOSTNAME", None)
        self.env.pop("ROS_NAMESPACE", None)
        self._log = open(home / "roscore.log", "wb")  # noqa: SIM115 (closed in stop)
        self.proc = subprocess.Popen(["roscore", "-p", str(self.port)], env=self.env, stdout=self._log,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
        self._wait_online(20.0)

    def _wait_online(self, timeout: float) -> None:
        import rosgraph

        deadline = time.monotonic() + timeout
        while not rosgraph.is_master_online(self.uri):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.stop()
                raise RuntimeError(f"roscore -p {self.port} did not come up (see {self._log.name})")
            time.sleep(0.1)

    def stop(self) -> None:
        end_group(self.proc)
        self._log.close()


class NodeProcess:
    """`python -m p3dx_hil.cli ros ARGS...` with the master's environment; stdout/stderr in `folder`."""

    def __init__(self, master: Master, args: Sequence[str], folder: Path, env: dict[str, str] | None = None,
                 command: Sequence[str] | None = None) -> None:
        """`command` replaces `python -m p3dx_hil.cli ros` (the bench's traced node)."""
        folder.mkdir(parents=True, exist_ok=True)
        self.stdout_path, self.stderr_path = folder / "node.out", folder / "node.err"
        command = list(command or [sys.executable, "-m", "p3dx_hil.cli", "ros"])
        with open(self.stdout_path, "wb") as out, open(self.stderr_path, "wb") as err:
            self.proc = subprocess.Popen([*command, *args], env=env or master.env,
                                         stdout=out, stderr=err, stdin=subprocess.DEVNULL, start_new_session=True)

    @property
    def stderr(self) -> str:
        return self.stderr_path.read_text()

    @property
    def stdout(self) -> str:
        return self.stdout_path.read_text()

    def wait_ready(self, master: Master, node: str = "/RosAria", timeout: float = 20.0) -> None:
        """Until the node has advertised and subscribed all it does (its cmd_vel subscription comes last)."""
        import rosgraph

        api = rosgraph.Master("/p3dx_hil_test_harness", master_uri=master.uri)
        deadline = time.monotonic() + timeout
        while True:
            publishers, subscribers, _ = api.getSystemState()
            if f"{node}/pose" in dict(publishers) and any(node in nodes for _, nodes in subscribers):
                return
            if self.proc.poll() is not None:
                raise AssertionError(f"the node exited {self.proc.returncode} before it was ready: {self.stderr}")
            if time.monotonic() > deadline:
                raise AssertionError(f"{node} not ready within {timeout:g} s: {self.stderr}")
            time.sleep(0.05)

    def interrupt(self, wait: float = 10.0) -> int:
        """Ctrl-C, as a terminal sends it: SIGINT to the whole group; the exit code."""
        return end_group(self.proc, signal.SIGINT, wait)
