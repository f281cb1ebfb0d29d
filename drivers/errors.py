"""Errors a user can act on: `str()` is one line that names what was wrong and where."""

from __future__ import annotations


class P3dxError(Exception):
    """Base of every user-facing error of the driver, the emulator and the runner."""


class LinkError(P3dxError):
    """The link could not be opened or reached: no such port or URL, permission, busy, refused, nothing
    listening. Raised before any byte is exchanged; once a link is open, what goes wrong is a `LinkFault`."""


class HandshakeError(P3dxError):
    """The robot did not complete the SYNC0/1/2 handshake, or refused to open."""


class WrongRobotError(HandshakeError):
    """Another robot than the one expected answered on the port (adapters swapped when re-plugged)."""


class LinkFault(P3dxError):
    """A link that was open went bad or cannot be used: the peer hung up (also mid-connect), the reader
    thread died, no good SIP in time, a reconnect gave up or met another robot, or the robot was closed."""


class InputError(P3dxError):
    """Bad input data (a malformed file, an impossible option value)."""
