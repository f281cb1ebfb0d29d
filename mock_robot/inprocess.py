"""In-process link: robots registered by name, opened as `p3dxsim://NAME` through pyserial.

The analogue of python-can's virtual bus: no sockets, no threads on a `SimClock`, so a whole fleet
and the host driver step in lock-step. One client per robot at a time, like the other transports.
"""

from __future__ import annotations

import threading

from drivers.errors import LinkError
from mock_robot.firmware import Firmware
from mock_robot.link import FaultyLink

_registry: dict[str, FaultyLink] = {}  # each robot behind its link
_lock = threading.Lock()


def register(name: str, firmware: Firmware) -> str:
    """Make `firmware` reachable as p3dxsim://NAME and start it on its clock; returns the URL."""
    with _lock:
        link = _registry.get(name)
        if link is not None and link.firmware is not firmware:
            raise LinkError(f"an emulated robot named {name!r} is already registered")
        if link is None:
            link = _registry[name] = FaultyLink(firmware)
    link.start()
    return f"p3dxsim://{name}"


def unregister(name: str) -> None:
    """Stop serving `p3dxsim://name`, and its emulated robot."""
    with _lock:
        link = _registry.pop(name, None)
    if link is not None:
        link.stop()


def lookup(name: str) -> FaultyLink:
    """The link to the robot registered as p3dxsim://NAME."""
    with _lock:
        link = _registry.get(name)
    if link is None:
        raise LinkError(f"no emulated robot registered as p3dxsim://{name} (known: {', '.join(sorted(_registry)) or 'none'})")
    return link


class Endpoint:
    """The host's end of an in-process link: a receive buffer the firmware's `send` fills."""

    def __init__(self, link: FaultyLink) -> None:
        self.link = link
        self._buf = bytearray()
        self._cond = threading.Condition()
        if link.attached:
            raise LinkError(f"emulated robot {link.settings.name!r} already has a client")
        link.attach(self._deliver)

    def _deliver(self, data: bytes) -> None:
        with self._cond:
            self._buf += data
            self._cond.notify_all()

    @property
    def pending(self) -> int:
        return len(self._buf)

    def take(self, size: int, timeout: float | None) -> bytes:
        """Up to `size` bytes; waits up to `timeout` (None: until `size` arrive, 0: not at all)."""
        with self._cond:
            if timeout != 0:
                self._cond.wait_for(lambda: len(self._buf) >= size, timeout)
            out = bytes(self._buf[:size])
            del self._buf[:size]
            return out

    def clear(self) -> None:
        with self._cond:
            self._buf.clear()

    def close(self) -> None:
        self.link.detach()
        self.link.link_closed()
