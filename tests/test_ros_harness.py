"""The ROS tests leave nothing running however their pytest ends: SIGTERM (a CI job's timeout, `kill`), SIGINT
(Ctrl-C) or SIGKILL to a pytest that holds a roscore; afterwards no process of that master (roscore, rosmaster,
rosout) is left. A real pytest in a subprocess on a tiny test file, a real roscore on a free port (marked `ros`).
"""

from __future__ import annotations

import itertools
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("rospy", reason="ROS 1's rospy is not importable here (a venv from /usr/bin/python3 "
                                    "--system-site-packages)")
if shutil.which("roscore") is None:
    pytest.skip("no roscore on PATH (Debian: apt-get install ros-base)", allow_module_level=True)

from helpers import wait_until

pytestmark = [pytest.mark.ros, pytest.mark.timeout(120)]

TESTS = Path(__file__).resolve().parent

HOLD = '''
import sys
import time

sys.path.insert(0, {tests!r})

import rosgraph

from ros_harness import Master


def test_hold(tmp_path):
    master = Master(tmp_path / "roshome")  # a local, not a fixture: only the harness's own cleanup can end it
    api = rosgraph.Master("/hold", master_uri=master.uri)
    while not any(topic == "/rosout_agg" for topic, _ in api.getSystemState()[0]):  # rosout is up
        time.sleep(0.1)
    open({ready!r}, "w").write(str(master.port))
    time.sleep(600)
'''


def of_master(port: int) -> list[int]:
    """Live processes (not zombies) of the master on `port`: its `-p PORT` on their command line, or its URI in
    their environment (rosout has neither flag nor port on its command line)."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == os.getpid():
            continue
        try:
            state = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()[0]
            argv = Path(f"/proc/{entry}/cmdline").read_bytes().split(b"\0")
            env = Path(f"/proc/{entry}/environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if state == "Z":
            continue
        flag = any(a == b"-p" and b == str(port).encode() for a, b in itertools.pairwise(argv))
        uri = any(e.startswith(b"ROS_MASTER_URI=") and e.rstrip(b"/").endswith(f":{port}".encode()) for e in env)
        if flag or uri:
            found.append(int(entry))
    return found


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGKILL], ids=["SIGTERM", "SIGINT", "SIGKILL"])
def test_a_signalled_pytest_leaves_no_process_of_its_master(tmp_path, sig):
    ready = tmp_path / "ready"
    test_file = tmp_path / "test_hold.py"
    test_file.write_text(HOLD.format(tests=str(TESTS), ready=str(ready)))
    env = {k: v for k, v in os.environ.items() if not k.startswith("ROS_")}
    env["PYTHONPATH"] = os.pathsep.join([str(TESTS.parent), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    with open(tmp_path / "pytest.log", "wb") as log:
        proc = subprocess.Popen([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(test_file)],
                                cwd=tmp_path, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        wait_until(lambda: ready.exists() or proc.poll() is not None, 60.0, "the held roscore up")
        assert ready.exists(), (tmp_path / "pytest.log").read_text()
        port = int(ready.read_text())
        assert len(of_master(port)) >= 3  # roscore, rosmaster, rosout: what must go
        os.kill(proc.pid, sig)  # to pytest alone, as a CI runner's timeout or `kill` sends it
        code = proc.wait(60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    # SIGKILL: roscore's own shutdown, on the SIGTERM the kernel sends it when its parent dies (not synchronous)
    wait_until(lambda: not of_master(port), 30.0, f"no process of the master on {port}")
    assert code == {signal.SIGTERM: -signal.SIGTERM, signal.SIGINT: 2, signal.SIGKILL: -signal.SIGKILL}[sig]
