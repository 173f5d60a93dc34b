"""systemd's notify protocol, spoken directly on ``$NOTIFY_SOCKET`` (no libsystemd).

The service manager passes an ``AF_UNIX`` datagram socket path in ``NOTIFY_SOCKET`` (a leading
``@`` means the Linux abstract namespace) and, with ``WatchdogSec=``, the watchdog period in
``WATCHDOG_USEC`` (for the process ``WATCHDOG_PID`` when set). Each notification is one datagram
of newline-separated ``KEY=value`` assignments (``sd_notify(3)``). Without ``NOTIFY_SOCKET`` every
call is a no-op, so the daemon runs the same from a terminal.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Mapping

log = logging.getLogger(__name__)


def _address(path: str) -> str | bytes:
    if path.startswith("@"):
        return b"\0" + path[1:].encode()
    return path


class Notifier:
    """Sends READY/WATCHDOG/STATUS/STOPPING notifications; silent when not run by systemd."""

    def __init__(self, env: Mapping[str, str] | None = None) -> None:
        env = os.environ if env is None else env
        self.path = env.get("NOTIFY_SOCKET") or None
        self.watchdog_s: float | None = None
        usec = env.get("WATCHDOG_USEC")
        pid = env.get("WATCHDOG_PID")
        if usec:
            try:
                value = int(usec)
                if value > 0 and (not pid or int(pid) == os.getpid()):
                    self.watchdog_s = value / 1e6
            except ValueError:
                log.warning("ignoring malformed WATCHDOG_USEC=%r / WATCHDOG_PID=%r", usec, pid)
        self._sock: socket.socket | None = None
        self.sent = 0
        self.failed = 0
        self._last_status: str | None = None

    @property
    def enabled(self) -> bool:
        return self.path is not None

    @property
    def watchdog_interval_s(self) -> float | None:
        """How often to send ``WATCHDOG=1``: half the manager's watchdog period (sd_notify(3))."""
        return None if self.watchdog_s is None else self.watchdog_s / 2

    def notify(self, **fields: str | int) -> bool:
        """Send one datagram ``KEY=value`` per keyword (``READY=1`` etc.); True if delivered."""
        if self.path is None:
            return False
        payload = "\n".join(f"{k}={v}" for k, v in fields.items()).encode()
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.sendto(payload, _address(self.path))
        except OSError as e:
            self.failed += 1
            if self.failed == 1 or self.failed % 100 == 0:
                log.warning("sd_notify to %s failed (%s), %d failures", self.path, e, self.failed)
            return False
        self.sent += 1
        return True

    def ready(self, status: str) -> bool:
        self._last_status = status
        return self.notify(READY=1, STATUS=status)

    def watchdog(self) -> bool:
        return self.notify(WATCHDOG=1)

    def status(self, status: str) -> bool:
        """Send ``STATUS=`` only when the line changed (keeps the manager's traffic low)."""
        if status == self._last_status:
            return True
        self._last_status = status
        return self.notify(STATUS=status)

    def stopping(self, status: str = "stopping") -> bool:
        return self.notify(STOPPING=1, STATUS=status)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
