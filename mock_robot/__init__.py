"""Robot side of the P3-DX wire: a firmware emulator over TCP, a pty or an in-process link."""
