"""A real ROS 1 master and the node as a real process, for the ROS tests and benchmark.

`Master` starts `roscore -p PORT` on a free port in its own process group; `NodeProcess` runs
`p3dx-hil ros URL ...` (this interpreter, this checkout) against it, its output in files, in its own
process group too. Nothing either started outlives the test process, however it ends:

- a test's own end (`Master.stop`, `NodeProcess.interrupt`) ends the process group and then every process
  the master had started: roslaunch puts rosmaster and rosout in sessions of their own (`os.setsid`), so
  the group alone does not reach them, and a roscore that has died has orphaned them;
- SIGTERM to the test process (a CI job's timeout, `kill`): a handler, installed with the first process
  started, ends them all the same way, then lets the signal take the process as it would have;
- SIGINT (Ctrl-C): pytest's KeyboardInterrupt runs the fixtures' teardown, and an `atexit` ends whatever
  is left, as at any other exit of the interpreter;
- the test process killed outright (SIGKILL): roscore is started under `setpriv --pdeathsig TERM`, so the
  kernel sends it SIGTERM when its parent dies and roscore shuts its master and rosout down itself.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from types import FrameType

from helpers import free_port

REPO = Path(__file__).resolve().parent.parent
END_ALL_WAIT_S = 5.0  # on a signal: how long the groups get to end on SIGINT before SIGKILL

_live: dict[int, subprocess.Popen] = {}  # pid -> every process (group leader) started here and not yet ended
_live_lock = threading.Lock()
_handlers_installed = False


def descendants(pid: int) -> list[int]:
    """Every process below `pid` now (children, theirs, ...), read from /proc (Linux)."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])  # after "(comm)": state, ppid
        children.setdefault(ppid, []).append(int(entry))
    out, todo = [], [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            out.append(child)
            todo.append(child)
    return out


def _kill_all(pids: Sequence[int], sig: int = signal.SIGKILL) -> None:
    for pid in pids:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(pid, sig)


def _track(proc: subprocess.Popen) -> None:
    with _live_lock:
        _live[proc.pid] = proc
    _install_handlers()


def _untrack(proc: subprocess.Popen) -> None:
    with _live_lock:
        _live.pop(proc.pid, None)


def end_group(proc: subprocess.Popen, first: int = signal.SIGINT, wait: float = 10.0) -> int:
    """Signal `proc`'s process group, wait, then SIGKILL what is left of the group and of every process
    below `proc` (those in sessions of their own too); returns the exit code."""
    below = descendants(proc.pid)  # before the leader goes: an orphan's parent is no longer `proc`
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, first)
    try:
        code = proc.wait(wait)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        code = proc.wait(5.0)
    _kill_all(below)  # what the leader's own shutdown left (a graceful roscore leaves nothing)
    _untrack(proc)
    return code


def end_all(wait: float = END_ALL_WAIT_S) -> None:
    """End every process this module started and has not ended: SIGINT to each group at once, `wait` for all
    of them together, then SIGKILL what is left of each group and of everything below it."""
    with _live_lock:
        procs = list(_live.values())
    below = {proc.pid: descendants(proc.pid) for proc in procs}
    for proc in procs:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGINT)
    deadline = time.monotonic() + wait
    for proc in procs:
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(max(deadline - time.monotonic(), 0.0))
    for proc in procs:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        _kill_all(below[proc.pid])
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(1.0)
        _untrack(proc)


def _on_sigterm(signum: int, frame: FrameType | None) -> None:
    """End what was started here, then let SIGTERM do what it would have done without this handler."""
    end_all()
    previous = _previous_sigterm
    if callable(previous):
        previous(signum, frame)
        return
    signal.signal(signum, signal.SIG_DFL if previous is None else previous)
    if previous in (signal.SIG_DFL, None):
        os.kill(os.getpid(), signum)


_previous_sigterm: object = None


def _install_handlers() -> None:
    """Once a process: `end_all` at exit and on SIGTERM (from the main thread only: Python's rule)."""
    global _handlers_installed, _previous_sigterm
    if _handlers_installed:
        return
    _handlers_installed = True
    atexit.register(end_all)
    if threading.current_thread() is threading.main_thread():
        _previous_sigterm = signal.getsignal(signal.SIGTERM)
        signal.signal(signal.SIGTERM, _on_sigterm)


def spawn(argv: Sequence[str], **popen: object) -> subprocess.Popen:
    """`argv` in a process group of its own, ended with the others if this process is signalled or exits
    (`end_group` ends it in a test)."""
    proc = subprocess.Popen(list(argv), start_new_session=True, **popen)  # type: ignore[call-overload]
    _track(proc)
    return proc


def _with_parent_death(argv: list[str]) -> list[str]:
    """`argv` run so that the kernel sends it SIGTERM if this process dies (setpriv, util-linux; Linux only).
    Not with preexec_fn: it is not safe in a process with threads (rospy's), and the harness runs in one."""
    setpriv = shutil.which("setpriv")
    return [setpriv, "--pdeathsig", "TERM", *argv] if setpriv and sys.platform.startswith("linux") else argv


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
        self.proc = subprocess.Popen(_with_parent_death(["roscore", "-p", str(self.port)]), env=self.env,
                                     stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     start_new_session=True)
        _track(self.proc)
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
        _track(self.proc)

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
