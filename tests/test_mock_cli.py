"""`p3dx-mock` as a user runs it: a subprocess that prints URLs, serves, and stops on SIGINT."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys

from drivers.sip import encode_command
from mock_robot.cli import build_parser, robots_from
from mock_robot.response import RESPONSE_PROFILES


def start(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "mock_robot.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def test_tcp_robots_print_urls_serve_and_stop_on_sigint():
    proc = start("--robots", "2", "--tcp", "127.0.0.1:0", "--seed", "4")
    try:
        urls = [proc.stdout.readline().strip() for _ in range(2)]
        assert all(u.startswith("socket://127.0.0.1:") for u in urls)
        ports = [int(u.rsplit(":", 1)[1]) for u in urls]
        for port in ports:
            with socket.create_connection(("127.0.0.1", port), timeout=5) as sock:
                sock.sendall(encode_command(0))
                assert sock.recv(100) == encode_command(0)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0
        assert "Traceback" not in proc.stderr.read()
        for port in ports:
            probe = socket.socket()
            assert probe.connect_ex(("127.0.0.1", port)) != 0  # the listeners are closed
            probe.close()
    finally:
        proc.kill()
        proc.wait()


def test_port_in_use_is_one_line_and_exit_2():
    blocker = socket.socket()
    blocker.bind(("127.0.0.1", 0))
    blocker.listen(1)
    try:
        proc = start("--tcp", f"127.0.0.1:{blocker.getsockname()[1]}")
        out, err = proc.communicate(timeout=20)
        assert proc.returncode == 2 and out == ""
        assert len(err.strip().splitlines()) == 1 and "in use" in err and "Traceback" not in err
    finally:
        blocker.close()


def test_pty_robots_print_device_paths():
    proc = start("--robots", "2", "--pty")
    try:
        paths = [proc.stdout.readline().strip() for _ in range(2)]
        assert all(os.path.exists(p) for p in paths) and paths[0] != paths[1]
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0
    finally:
        proc.kill()
        proc.wait()


def test_response_profile_and_dead_time_flags():
    parse = build_parser().parse_args
    assert robots_from(parse([]))[0].settings.response == RESPONSE_PROFILES["ideal"]
    (fw,) = robots_from(parse(["--response", "amrisim", "--dead-time", "250"]))
    assert fw.settings.response == RESPONSE_PROFILES["amrisim"].with_dead_time(250)
    proc = start("--response", "amrisim", "--dead-time", "-5")
    _out, err = proc.communicate(timeout=20)
    assert proc.returncode == 2 and "--dead-time" in err and len(err.strip().splitlines()) == 1


def test_simulator_and_one_client_options():
    robots = robots_from(build_parser().parse_args(["--robots", "2", "--simulator", "--one-client"]))
    assert [fw.settings.serial for fw in robots] == ["SIM", "SIM"]
    assert all(fw.faults.one_client for fw in robots)
    plain = robots_from(build_parser().parse_args([]))
    assert plain[0].settings.serial != "SIM" and not plain[0].faults.one_client
