"""The device end of a raw pseudo-terminal, which the serial emulators (STM32, SIYI) serve on."""

from __future__ import annotations

import asyncio
import os
import tty
from collections.abc import Callable


class DevicePty:
    """A pty whose master the emulator reads and writes (non-blocking) and whose slave ``path`` the
    host opens. Raw: no echo (the host's commands would come back as telemetry), no CR/LF mangling.
    The slave stays open here so that writes never hit EIO before the host opens it."""

    def __init__(self, on_readable: Callable[[], None]) -> None:
        self._on_readable = on_readable
        self.master_fd: int | None = None
        self._slave_fd: int | None = None

    def open(self) -> str:
        """Open the pty and watch the master in the running loop; returns the slave's path."""
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self.master_fd, self._slave_fd = master, slave
        self.resume()
        return os.ttyname(slave)

    def pause(self) -> None:
        """Stop reading the host's bytes (they wait in the pty) until :meth:`resume`."""
        if self.master_fd is not None:
            asyncio.get_running_loop().remove_reader(self.master_fd)

    def resume(self) -> None:
        if self.master_fd is not None:
            asyncio.get_running_loop().add_reader(self.master_fd, self._on_readable)

    def close(self) -> None:
        """Close both ends (the host sees a hang-up); idempotent."""
        if self.master_fd is not None:
            self.pause()
            os.close(self.master_fd)
            self.master_fd = None
        if self._slave_fd is not None:
            os.close(self._slave_fd)
            self._slave_fd = None
