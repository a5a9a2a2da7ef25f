"""systemd's notification protocol (sd_notify(3)), and when the control loop uses it.

The protocol is one datagram of `KEY=value` lines to the AF_UNIX socket named by NOTIFY_SOCKET
(a path, or `@name` for the abstract namespace). Implemented here in a few lines rather than
through a library: it is all the service needs, and it must never block or raise inside the
control loop. With NOTIFY_SOCKET unset (a terminal, the bench rig) every call is a no-op.

`ServiceNotifier` is the policy, kept pure so the tests can drive it with synthetic times:
READY=1 once the boat is really ready, WATCHDOG=1 only from ticks that met their deadline (so a
hung or starved loop stops pinging and systemd restarts it), STATUS= for `systemctl status`.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Mapping

log = logging.getLogger("usv.sdnotify")


class SdNotify:
    """A sender of notifications to the service manager; disabled when there is none."""

    def __init__(self, address: str | None, watchdog_interval_s: float | None = None) -> None:
        self._sock: socket.socket | None = None
        self._failed = False
        if address is not None:
            try:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            except OSError as exc:
                log.warning("no AF_UNIX socket for sd_notify (%s): notifications off", exc)
                address = None
        self.address = address
        self.enabled = address is not None
        self.watchdog_interval_s = watchdog_interval_s if self.enabled else None

    @classmethod
    def from_env(cls, environ: Mapping[str, str] = os.environ, pid: int | None = None) -> SdNotify:
        """From NOTIFY_SOCKET, WATCHDOG_USEC and WATCHDOG_PID, as sd_watchdog_enabled(3) reads
        them: the watchdog is ours only if WATCHDOG_PID is unset or our pid (`pid`, default
        os.getpid()), so a child that inherited the environment does not ping for us."""
        raw = environ.get("NOTIFY_SOCKET", "")
        if not raw:
            return cls(None)
        if raw.startswith("@"):
            address = "\0" + raw[1:]  # Linux abstract namespace
        elif raw.startswith("/"):
            address = raw
        else:
            log.warning("NOTIFY_SOCKET=%r is not a path or @name: notifications off", raw)
            return cls(None)
        return cls(address, _watchdog_interval_s(environ, os.getpid() if pid is None else pid))

    def notify(self, *fields: str) -> bool:
        """Send the fields as one datagram; False if disabled or it failed. Never blocks: a full
        socket queue drops the message (the next tick sends again). Never raises."""
        if self._sock is None or self.address is None or not fields:
            return False
        try:
            self._sock.sendto("\n".join(fields).encode(), socket.MSG_DONTWAIT, self.address)
        except OSError as exc:
            if not self._failed:
                log.warning("sd_notify to %r failed (%s); further failures not logged",
                            self.address, exc)  # fmt: skip
                self._failed = True
            return False
        return True

    def ready(self) -> None:
        self.notify("READY=1")

    def status(self, text: str) -> None:
        self.notify(status_field(text))

    def watchdog(self) -> None:
        self.notify("WATCHDOG=1")

    def stopping(self) -> None:
        self.notify("STOPPING=1")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        self.enabled = False


def _watchdog_interval_s(environ: Mapping[str, str], pid: int) -> float | None:
    try:
        usec = int(environ.get("WATCHDOG_USEC", ""))
        if "WATCHDOG_PID" in environ and int(environ["WATCHDOG_PID"]) != pid:
            return None
    except ValueError:
        return None
    return usec / 1e6 if usec > 0 else None


def status_field(text: str) -> str:
    """STATUS= takes one line: the protocol is line-based."""
    return "STATUS=" + " ".join(text.split())


class ServiceNotifier:
    """Policy on top of SdNotify, driven by the control loop (pure timing logic). `wall_s` is
    wall-clock monotonic time (time.monotonic()), never the rig's simulated clock: systemd's
    watchdog counts wall seconds.

    - READY=1 once, on the first tick whose `ready` is True (link up, GNSS fix, fleet session).
    - WATCHDOG=1 at most every half watchdog interval (sd_watchdog_enabled(3)'s advice), and only
      from ticks that are `on_time`: a loop that hangs, or is starved past its overrun fault on
      every tick, stops pinging and is restarted.
    - Until READY, EXTEND_TIMEOUT_USEC from on-time ticks every `start_extend_s / 3`: a boat
      waiting at the dock for a GNSS fix outlives TimeoutStartSec=, a hung start-up does not.
    - STATUS=<status> when it changed, at most every `status_interval_s`.
    Everything a tick has to say goes in one datagram; one that could not be sent is sent again
    by the next tick.
    """

    def __init__(
        self, sd: SdNotify, status_interval_s: float = 1.0, start_extend_s: float = 15.0
    ) -> None:
        self.sd = sd
        self.status_interval_s = status_interval_s
        self.start_extend_s = start_extend_s
        self.ready_sent = False
        self._last_ping_s: float | None = None
        self._last_extend_s: float | None = None
        self._last_status_s: float | None = None
        self._status: str | None = None

    def tick(self, wall_s: float, on_time: bool, ready: bool, status: str) -> None:
        if not self.sd.enabled:
            return
        send_ready = ready and not self.ready_sent
        interval = self.sd.watchdog_interval_s
        ping = on_time and interval is not None and _due(self._last_ping_s, wall_s, interval / 2)
        extend = (
            on_time
            and not ready
            and not self.ready_sent
            and _due(self._last_extend_s, wall_s, self.start_extend_s / 3)
        )
        new_status = status != self._status and _due(
            self._last_status_s, wall_s, self.status_interval_s
        )
        fields = [
            *(["READY=1"] if send_ready else []),
            *(["WATCHDOG=1"] if ping else []),
            *([f"EXTEND_TIMEOUT_USEC={round(self.start_extend_s * 1e6)}"] if extend else []),
            *([status_field(status)] if new_status else []),
        ]
        if not fields or not self.sd.notify(*fields):
            return  # nothing to say, or not sent: the next tick tries again
        self.ready_sent |= send_ready
        if ping:
            self._last_ping_s = wall_s
        if extend:
            self._last_extend_s = wall_s
        if new_status:
            self._status, self._last_status_s = status, wall_s

    def stopping(self, status: str) -> None:
        self.sd.notify("STOPPING=1", status_field(status))
        self._status = status


def _due(last_s: float | None, now_s: float, every_s: float) -> bool:
    return last_s is None or now_s - last_s >= every_s
