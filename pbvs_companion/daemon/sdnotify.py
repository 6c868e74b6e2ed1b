"""systemd's notify protocol (READY/WATCHDOG/STATUS/STOPPING), without a dependency (docs/deploy.md).

Does nothing when the process is not run by systemd (no ``NOTIFY_SOCKET``).
"""

from __future__ import annotations

import os
import socket


class SystemdNotifier:
    """Send sd_notify datagrams to ``$NOTIFY_SOCKET``; every call is a no-op outside systemd."""

    def __init__(self, socket_path: str | None = None) -> None:
        path = socket_path if socket_path is not None else os.environ.get("NOTIFY_SOCKET", "")
        self._address: str | bytes | None = None
        if path:
            # A leading '@' names the abstract namespace.
            self._address = b"\0" + path[1:].encode() if path.startswith("@") else path
        self._sock: socket.socket | None = None
        watchdog_usec = os.environ.get("WATCHDOG_USEC", "")
        self.watchdog_interval_s: float | None = int(watchdog_usec) / 2e6 if watchdog_usec.isdigit() else None

    @property
    def enabled(self) -> bool:
        return self._address is not None

    def notify(self, message: str) -> bool:
        """Send one message; False (never an exception) when it cannot be sent."""
        if self._address is None:
            return False
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.sendto(message.encode(), self._address)
        except OSError:
            return False
        return True

    def ready(self) -> bool:
        return self.notify("READY=1")

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={text}")

    def stopping(self) -> bool:
        return self.notify("STOPPING=1")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
