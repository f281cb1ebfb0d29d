"""Open the byte link to one robot: a serial device, a TCP socket, a pty or an emulator URL.

Everything goes through `serial.serial_for_url`, so one string names any link: ``/dev/ttyUSB0``,
``/dev/serial/by-id/...``, a pty path, ``socket://host:8101`` (MobileSim/AMRISim, our emulator) or any
scheme registered in `serial.protocol_handler_packages` (the emulator's in-process ``p3dxsim://NAME``).
Opening failures become one `LinkError` line that names the port and what to do about it.
"""

from __future__ import annotations

import errno
import logging
import struct

import serial
from serial.urlhandler import protocol_socket

try:
    from fcntl import ioctl
    from termios import FIONREAD
except ImportError:  # Windows: pyserial's own count
    ioctl = None  # type: ignore[assignment]

from drivers.errors import LinkError

log = logging.getLogger(__name__)

# AMRISim as shipped never reopens a robot's port after its first client: the one line that says so
ONE_CLIENT_HINT = ("AMRISim accepts one client per robot per run: if this robot had a client before "
                   "(a probe, an earlier run), restart the simulator")
WRITE_TIMEOUT_S = 1.0  # a write that cannot drain in 1 s means the link is gone, not slow

_MISSING = {errno.ENOENT, errno.ENODEV, errno.ENXIO}
_DENIED = {errno.EACCES, errno.EPERM}
_BUSY = {errno.EAGAIN, errno.EWOULDBLOCK, errno.EBUSY}


class SocketLink(protocol_socket.Serial):
    """pyserial's ``socket://`` with a true `in_waiting`: pyserial's says 1 however many bytes wait, so a
    reader that asks for what waits took a SIP a byte a call (~3 ms a SIP on loopback, every byte a pass
    through the reader). The socket's receive queue says how many there are (FIONREAD)."""

    @property
    def in_waiting(self) -> int:
        if ioctl is None or not self.is_open:
            return int(super().in_waiting)
        return int(struct.unpack("i", ioctl(self.fileno(), FIONREAD, b"\0\0\0\0"))[0])


def is_url(port: str) -> bool:
    """True for ``scheme://...`` names, which pyserial hands to a protocol handler."""
    return "://" in port


def is_serial_device(link: serial.SerialBase) -> bool:
    """True for a real tty (USB-serial adapter, pty): where baud rates and "WMS2\\r" mean something.
    A capture wrapper (`drivers.capture.CapturedLink`) is asked about the link it wraps."""
    return isinstance(getattr(link, "wrapped", link), serial.Serial)


def _errno_chain(exc: BaseException) -> set[int]:
    """Every errno in the exception and what it was raised from (pyserial wraps OSError)."""
    found: set[int] = set()
    cur: BaseException | None = exc
    while cur is not None:
        code = getattr(cur, "errno", None)
        if isinstance(code, int):
            found.add(code)
        if isinstance(cur, ConnectionRefusedError):
            found.add(errno.ECONNREFUSED)
        cur = cur.__cause__ or cur.__context__
    return found


def explain_open_error(port: str, exc: BaseException) -> str:
    """One line saying why `port` did not open and what the user can do."""
    codes = _errno_chain(exc)
    text = str(exc)
    if codes & _DENIED or isinstance(exc, PermissionError):
        return (
            f"permission denied on {port}: add your user to the 'dialout' group "
            "(sudo usermod -aG dialout $USER) and log out and in again"
        )
    if codes & _BUSY or "exclusively lock" in text:
        return f"{port} is busy: another program holds it open (another p3dx-hil, ARIA, minicom?); close it first"
    if errno.ECONNREFUSED in codes or "refused" in text.lower():
        return f"connection refused at {port}: is MobileSim/AMRISim or p3dx-mock listening there? {ONE_CLIENT_HINT}"
    if codes & _MISSING or isinstance(exc, FileNotFoundError):
        return f"no such port {port}: is the robot's USB-serial adapter plugged in? (see `p3dx-hil ports`)"
    if isinstance(exc, ValueError) and "protocol" in text:
        return f"unknown link URL {port}: {text}"
    return f"could not open {port}: {text}"


def open_link(
    url: str,
    baud: int = 9600,
    timeout: float = 0.05,
    exclusive: bool = True,
    low_latency: bool = False,
) -> serial.SerialBase:
    """Open `url` with `baud` and a read `timeout` (s); `exclusive` locks real serial devices.

    `low_latency` asks an FTDI-style adapter for ASYNC_LOW_LATENCY (1 ms instead of 16 ms latency
    timer); where the driver cannot do it the link still opens and a debug line says so.
    """
    kwargs: dict[str, object] = {"baudrate": baud, "timeout": timeout, "write_timeout": WRITE_TIMEOUT_S}
    if not is_url(url):
        kwargs["exclusive"] = exclusive
    try:
        link = SocketLink(url, **kwargs) if url.startswith("socket://") else serial.serial_for_url(url, **kwargs)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise LinkError(explain_open_error(url, exc)) from exc
    if low_latency and is_serial_device(link):
        try:
            link.set_low_latency_mode(True)
        except (ValueError, OSError, AttributeError) as exc:
            log.debug("%s: low-latency mode not available: %s", url, exc)
    return link
