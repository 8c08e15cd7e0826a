"""Minimal sd_notify(3): READY=1, WATCHDOG=1, STATUS=..., STOPPING=1 over $NOTIFY_SOCKET.

No libsystemd: one AF_UNIX datagram socket, opened once, non-blocking, so a
send from the control loop never waits (a full socket buffer drops the
datagram, which systemd's watchdog then notices, as it should). Without
$NOTIFY_SOCKET (not started by systemd) every call is a no-op.

The watchdog ping must come from the control loop itself (a tick that stops
stops the pings and systemd restarts the unit); watchdog_period_s() tells how
often: half of $WATCHDOG_USEC, as sd_watchdog_enabled(3) recommends.
"""

from __future__ import annotations

import os
import socket

_NS_PER_US = 1000


class SdNotifier:
    def __init__(self, environ: dict[str, str] | None = None):
        env = os.environ if environ is None else environ
        self.address = env.get("NOTIFY_SOCKET") or None
        self.watchdog_usec = 0
        usec = env.get("WATCHDOG_USEC")
        pid = env.get("WATCHDOG_PID")
        # WATCHDOG_PID, if set, names the process the watchdog is meant for.
        if usec and (not pid or pid == str(os.getpid())):
            try:
                self.watchdog_usec = max(0, int(usec))
            except ValueError:
                self.watchdog_usec = 0
        self.sent = 0
        self.send_errors = 0
        self._sock: socket.socket | None = None
        self._addr: str | bytes | None = None
        self._next_watchdog_ns = 0
        if self.address:
            # '@' means the Linux abstract namespace: a leading NUL byte.
            self._addr = ("\0" + self.address[1:]) if self.address[0] == "@" else self.address
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.setblocking(False)

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def watchdog_period_s(self) -> float | None:
        """How often to send WATCHDOG=1 (half the systemd timeout), None if no watchdog."""
        return self.watchdog_usec / 2e6 if self.watchdog_usec else None

    def notify(self, state: str) -> bool:
        """Send one state string (lines KEY=VALUE); False if not sent."""
        sock, addr = self._sock, self._addr   # both set, or both None (__init__)
        if sock is None or addr is None:
            return False
        try:
            sock.sendto(state.encode(), addr)
        except OSError:
            self.send_errors += 1
            return False
        self.sent += 1
        return True

    def ready(self, status: str | None = None) -> bool:
        return self.notify("READY=1" + (f"\nSTATUS={status}" if status else ""))

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={text}")

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def watchdog_due(self, t_ns: int) -> bool:
        """Call every tick with the tick's time: pings at most every watchdog_period_s.

        Costs one comparison on ticks where nothing is due.
        """
        if not self.watchdog_usec or t_ns < self._next_watchdog_ns:
            return False
        self._next_watchdog_ns = t_ns + self.watchdog_usec * _NS_PER_US // 2
        return self.watchdog()

    def stopping(self, status: str | None = None) -> bool:
        return self.notify("STOPPING=1" + (f"\nSTATUS={status}" if status else ""))

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> SdNotifier:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
