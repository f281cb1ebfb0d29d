"""`drivers.link.open_link`: every kind of link opens, every bad port is one exact line."""

from __future__ import annotations

import os
import socket
import sys
import tty

import pytest
import serial
import serial.serialposix

from drivers.errors import LinkError
from drivers.link import is_serial_device, open_link


@pytest.fixture
def pty_path():
    master, slave = os.openpty()
    tty.setraw(slave)
    yield os.ttyname(slave)
    os.close(master)
    os.close(slave)


def test_socket_url_opens_and_carries_bytes():
    with socket.create_server(("127.0.0.1", 0)) as server:
        link = open_link(f"socket://127.0.0.1:{server.getsockname()[1]}")
        conn, _ = server.accept()
        with conn:
            link.write(b"\xfa\xfb\x03\x00\x00\x00")
            assert conn.recv(16) == b"\xfa\xfb\x03\x00\x00\x00"
            assert not is_serial_device(link)
        link.close()


def test_pty_opens_as_a_serial_device_with_the_baud(pty_path):
    link = open_link(pty_path, baud=38400, low_latency=True)  # low latency is refused by a pty: still opens
    assert is_serial_device(link)
    assert link.baudrate == 38400
    link.close()


def test_missing_port_is_one_line():
    with pytest.raises(LinkError) as err:
        open_link("/dev/ttyUSB_p3dx_missing")
    assert str(err.value) == (
        "no such port /dev/ttyUSB_p3dx_missing: is the robot's USB-serial adapter plugged in? (see `p3dx-hil ports`)"
    )


def test_refused_tcp_port_is_one_line():
    with socket.socket() as bound:  # bound, not listening: the port is ours and refuses connections
        bound.bind(("127.0.0.1", 0))
        url = f"socket://127.0.0.1:{bound.getsockname()[1]}"
        with pytest.raises(LinkError) as err:
            open_link(url)
    assert str(err.value) == (
        f"connection refused at {url}: is MobileSim/AMRISim or p3dx-mock listening there? AMRISim accepts one "
        "client per robot per run: if this robot had a client before (a probe, an earlier run), restart the simulator"
    )
    assert "\n" not in str(err.value)


def test_busy_port_is_one_line(pty_path):
    first = open_link(pty_path)
    try:
        with pytest.raises(LinkError) as err:
            open_link(pty_path)
        assert str(err.value) == (
            f"{pty_path} is busy: another program holds it open (another p3dx-hil, ARIA, minicom?); close it first"
        )
        open_link(pty_path, exclusive=False).close()  # without the lock a second open is allowed
    finally:
        first.close()


def test_permission_denied_names_dialout(pty_path, monkeypatch):
    # We run as root, where chmod 000 does not stop open(); make pyserial's own os.open fail with
    # EACCES for this path instead, so the real pyserial wrapping is what gets explained.
    real_open = os.open

    def denying_open(path, *args, **kwargs):
        if path == pty_path:
            raise PermissionError(13, "Permission denied", path)
        return real_open(path, *args, **kwargs)

    monkeypatch.setattr(serial.serialposix.os, "open", denying_open)
    with pytest.raises(LinkError) as err:
        open_link(pty_path)
    assert str(err.value) == (
        f"permission denied on {pty_path}: add your user to the 'dialout' group "
        "(sudo usermod -aG dialout $USER) and log out and in again"
    )


def test_unknown_scheme_is_one_line():
    with pytest.raises(LinkError) as err:
        open_link("nosuchscheme://robot")
    assert str(err.value) == "unknown link URL nosuchscheme://robot: invalid URL, protocol 'nosuchscheme' not known"


def test_registered_url_scheme_opens(tmp_path, monkeypatch):
    """A scheme registered in serial.protocol_handler_packages (as the emulator's p3dxsim://) opens."""
    package = tmp_path / "fixture_handlers"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "protocol_fixturesim.py").write_text(
        "from serial.urlhandler.protocol_loop import Serial as _Loop\n"
        "def serial_class_for_url(url):\n"
        "    return 'loop://', _Loop\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(serial, "protocol_handler_packages", [*serial.protocol_handler_packages, "fixture_handlers"])
    link = open_link("fixturesim://robot1")
    link.write(b"ping")
    assert link.read(4) == b"ping"
    link.close()
    sys.modules.pop("fixture_handlers", None)
    sys.modules.pop("fixture_handlers.protocol_fixturesim", None)
