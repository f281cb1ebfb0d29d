"""Errors a user can act on: `str()` is one line that names what was wrong and where."""

from __future__ import annotations


class P3dxError(Exception):
    """Base of every user-facing error of the driver, the emulator and the runner."""


class LinkError(P3dxError):
    """The link could not be opened or was lost (port, URL, permission, refused connection)."""


class HandshakeError(P3dxError):
    """The robot did not complete the SYNC0/1/2 handshake, or refused to open."""


class WrongRobotError(HandshakeError):
    """Another robot than the one expected answered on the port (adapters swapped when re-plugged)."""


class LinkFault(P3dxError):
    """The link is up but unusable: the reader thread died, or no good SIP arrived in time."""


class InputError(P3dxError):
    """Bad input data (a malformed file, an impossible option value)."""
