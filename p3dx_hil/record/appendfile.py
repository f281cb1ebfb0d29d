"""A record file written in whole flushes: a flush that fails (a full disk) is cut back to the last whole
one, so ticks.csv ends at a whole row and run.mcap at a whole record, each readable up to the fault."""

from __future__ import annotations

import os
from pathlib import Path
from types import TracebackType


class AppendFile:
    """Text or bytes, held until `flush`, then written at once; what `tell` says is what a reader will find."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pending = bytearray()
        self._written = 0  # bytes on disk: whole flushes only

    def write(self, data: str | bytes) -> int:
        self._pending += data.encode("utf-8") if isinstance(data, str) else data
        return len(data)

    def tell(self) -> int:
        return self._written + len(self._pending)

    def flush(self) -> None:
        """Write what is held; on an OSError cut the file back to its last whole flush and drop what was held."""
        data, self._pending = bytes(self._pending), bytearray()
        done = 0
        try:
            while done < len(data):  # a full disk may take part of it first
                done += os.pwrite(self._fd, data[done:], self._written + done)
        except OSError:
            os.ftruncate(self._fd, self._written)
            raise
        self._written += done

    def close(self) -> None:
        """Flush, then close (also when the flush fails); later calls do nothing."""
        if self._fd < 0:
            return
        try:
            self.flush()
        finally:
            os.close(self._fd)
            self._fd = -1

    def __enter__(self) -> AppendFile:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()
