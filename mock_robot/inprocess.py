"""In-process link: robots registered by name, opened as `p3dxsim://NAME` through pyserial.

The analogue of python-can's virtual bus: no sockets, no threads on a `SimClock`, so a whole fleet
and the host driver step in lock-step. One client per robot at a time, like the other transports.
"""

from __future__ import annotations

import threading

from drivers.errors import LinkError
from mock_robot.firmware import Firmware

_registry: dict[str, Firmware] = {}
_lock = threading.Lock()


def register(name: str, firmware: Firmware) -> str:
    """Make `firmware` reachable as p3dxsim://NAME and start it on its clock; returns the URL."""
    with _lock:
        if name in _registry and _registry[name] is not firmware:
            raise LinkError(f"an emulated robot named {name!r} is already registered")
        _registry[name] = firmware
    firmware.start()
    return f"p3dxsim://{name}"


def unregister(name: str) -> None:
    with _lock:
        firmware = _registry.pop(name, None)
    if firmware is not None:
        firmware.stop()


def lookup(name: str) -> Firmware:
    with _lock:
        firmware = _registry.get(name)
    if firmware is None:
        raise LinkError(f"no emulated robot registered as p3dxsim://{name} (known: {', '.join(sorted(_registry)) or 'none'})")
    return firmware


class Endpoint:
    """The host's end of an in-process link: a receive buffer the firmware's `send` fills."""

    def __init__(self, firmware: Firmware) -> None:
        self.firmware = firmware
        self._buf = bytearray()
        self._cond = threading.Condition()
        if firmware.attached:
            raise LinkError(f"emulated robot {firmware.settings.name!r} already has a client")
        firmware.attach(self._deliver)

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
        self.firmware.detach()
        self.firmware.link_closed()
