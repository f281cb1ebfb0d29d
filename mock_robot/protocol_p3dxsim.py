"""pyserial URL handler `p3dxsim://NAME`: a serial port onto an in-process emulated robot.

pyserial finds it because `mock_robot/__init__.py` appends "mock_robot" to
`serial.protocol_handler_packages`. On a simulated clock `read()` returns at once with what is
buffered (time only moves when the runner advances it); on the wall clock it honours the timeout.
"""

from __future__ import annotations

import urllib.parse

from serial.serialutil import PortNotOpenError, SerialBase, SerialException

from drivers.errors import LinkError
from mock_robot.inprocess import Endpoint, lookup


class Serial(SerialBase):
    """A pyserial port whose far end is `mock_robot.inprocess.lookup(NAME)`."""

    is_open: bool  # pyserial's, set by SerialBase

    def open(self) -> None:
        if self.is_open:
            raise SerialException("port is already open")
        if self._port is None:
            raise SerialException("port must be configured before it can be used")
        parts = urllib.parse.urlsplit(self._port)
        if parts.scheme != "p3dxsim" or not parts.netloc:
            raise SerialException(f"expected p3dxsim://NAME, got {self._port!r}")
        try:
            self._endpoint = Endpoint(lookup(parts.netloc))
        except LinkError as exc:
            raise SerialException(str(exc)) from None
        self.is_open = True

    def close(self) -> None:
        if self.is_open:
            self.is_open = False
            self._endpoint.close()
        super().close()

    def _reconfigure_port(self) -> None:
        pass  # baud, parity and the rest mean nothing in-process

    def _check(self) -> Endpoint:
        if not self.is_open:
            raise PortNotOpenError()
        return self._endpoint

    @property
    def in_waiting(self) -> int:
        return self._check().pending

    def read(self, size: int = 1) -> bytes:
        endpoint = self._check()
        timeout = 0 if getattr(endpoint.link.clock, "simulated", False) else self._timeout
        return endpoint.take(size, timeout)

    def write(self, data: bytes) -> int:
        endpoint = self._check()
        data = bytes(data)
        endpoint.link.receive(data)
        return len(data)

    def reset_input_buffer(self) -> None:
        self._check().clear()

    def reset_output_buffer(self) -> None:
        self._check()

    @property
    def out_waiting(self) -> int:
        self._check()
        return 0
