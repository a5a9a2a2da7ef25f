"""What keeps the flight-controller link from working, said so that a person can fix it.

The link itself never fails loudly: a missing serial device is retried every
``reconnect_interval_s``, a silent or garbled port and a flight controller with another system
id only show as missing telemetry. :class:`LinkWatch` turns what the link observed into one
named problem:

* the serial device does not open: `/dev/ttyUSB9: no such device, retrying every 1 s`, or
  permission denied (and which group the user is missing from);
* the device opens but no valid MAVLink frame arrives for :data:`NO_MAVLINK_AFTER_S`:
  `no MAVLink from /dev/ttyUSB0 in 5 s (2311 bytes, not one valid frame): wrong baud? ...`;
* an autopilot answers, but as another system than ``link.target_system`` (both ids named).

:class:`LinkReporter` decides when to say it: at once when a problem starts or changes, again
every :data:`REMINDER_INTERVAL_S` while it lasts, and once when it clears. Both are pure (time
and observations come in as arguments); :class:`LinkMonitor` feeds them from a real
:class:`~onboard.io.mavlink_link.FlightControllerLink`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING

from onboard.io.link_config import LinkConfig

if TYPE_CHECKING:
    from onboard.io.mavlink_link import FlightControllerLink

# An open port this long without one valid frame (at start, or since the last one) is a problem.
# Rover sends a heartbeat every second on a MAVLink port even before any stream is requested.
NO_MAVLINK_AFTER_S = 5.0
# How often a problem that lasts is said again.
REMINDER_INTERVAL_S = 30.0

_MAVLINK2_STX = 0xFD
_MAVLINK1_STX = 0xFE
_HEARTBEAT_ID = 0
_MAV_AUTOPILOT_INVALID = 8
# MAV_TYPE of heartbeats that say nothing about a vehicle: GCS, onboard controller, gimbal, ADS-B.
_NOT_A_VEHICLE = frozenset({6, 18, 26, 27})


def autopilot_heartbeat_sysid(frame: bytes) -> tuple[int, int] | None:
    """(system id, component id) of a whole MAVLink frame when it is a vehicle autopilot's
    HEARTBEAT, else None. Reads the header and payload bytes only (MAVLink 2 truncates trailing
    zero bytes of a payload: they read as 0)."""
    if len(frame) >= 10 and frame[0] == _MAVLINK2_STX:
        msgid = frame[7] | frame[8] << 8 | frame[9] << 16
        sysid, compid, payload = frame[5], frame[6], frame[10 : 10 + frame[1]]
    elif len(frame) >= 6 and frame[0] == _MAVLINK1_STX:
        msgid, sysid, compid, payload = frame[5], frame[3], frame[4], frame[6 : 6 + frame[1]]
    else:
        return None
    if msgid != _HEARTBEAT_ID:
        return None
    payload = payload.ljust(9, b"\0")
    mav_type, autopilot = payload[4], payload[5]
    if autopilot == _MAV_AUTOPILOT_INVALID or mav_type in _NOT_A_VEHICLE:
        return None
    return sysid, compid


@dataclass(frozen=True)
class LinkFacts:
    """What the link observed, at one moment."""

    open_problem: str | None  # why the serial device did not open at the latest attempt
    connected: bool  # a port or socket is open
    serial: bool
    bytes_received: int  # since the link was opened
    frames_received: int  # valid MAVLink frames, from any system
    fc_alive: bool  # the configured flight controller's heartbeat is fresh


@dataclass(frozen=True)
class LinkProblem:
    """One problem of the link: `key` tells one problem from another (the wording of `text`
    may change while it lasts), `text` says it, `fixed` is what to say once it has cleared."""

    key: str
    text: str
    fixed: str


class LinkWatch:
    """The link's problem, if any, from its observations over time (pure)."""

    def __init__(self, cfg: LinkConfig) -> None:
        self.cfg = cfg
        self._quiet_since_s: float | None = None  # connected, and no frame since
        self._bytes_at_quiet = 0
        self._frames = 0
        self._other_heard: int | None = None  # a foreign autopilot's sysid, since problem()
        self._other: tuple[int, float] | None = None  # (sysid, loop time) of a foreign autopilot

    def on_frame(self, frame: bytes) -> None:
        """Every valid frame received, before any filter."""
        ids = autopilot_heartbeat_sysid(frame)
        if ids is not None and ids[0] != self.cfg.target_system:
            self._other_heard = ids[0]

    def problem(self, now_s: float, facts: LinkFacts) -> LinkProblem | None:
        """The problem now (None: none known), from the facts and the frames seen since the
        last call."""
        cfg = self.cfg
        device = cfg.device
        if self._other_heard is not None:
            self._other, self._other_heard = (self._other_heard, now_s), None
        if facts.open_problem is not None:
            return LinkProblem(
                f"open:{facts.open_problem}",
                f"{device}: {facts.open_problem}, retrying every {cfg.reconnect_interval_s:g} s",
                f"{device}: opened",
            )
        if not facts.connected:
            self._quiet_since_s = None
            return None
        if self._quiet_since_s is None or facts.frames_received != self._frames:
            self._quiet_since_s = now_s
            self._bytes_at_quiet = facts.bytes_received
            self._frames = facts.frames_received
        if facts.fc_alive:
            return None
        other = self._other
        if other is not None and now_s - other[1] <= NO_MAVLINK_AFTER_S:
            return LinkProblem(
                f"sysid:{other[0]}",
                f"{device}: the flight controller answers as system {other[0]}, but "
                f"link.target_system is {cfg.target_system} (set the FC's SYSID_THISMAV to "
                f"{cfg.target_system}, or link.target_system to {other[0]})",
                f"{device}: flight controller system {cfg.target_system} heard",
            )
        quiet_s = now_s - self._quiet_since_s
        if quiet_s < NO_MAVLINK_AFTER_S:
            return None
        n = facts.bytes_received - self._bytes_at_quiet
        text = f"no MAVLink from {device} in {quiet_s:.0f} s"
        if facts.serial and n:
            text += (
                f" ({n} bytes, not one valid frame): wrong baud? (link.baud is {cfg.baud}; "
                "the FC's SERIALn_BAUD must match, and SERIALn_PROTOCOL be 2)"
            )
        elif facts.serial:
            text += " (nothing received): flight controller off, wrong port or wrong baud?"
        else:
            text += f" ({n} bytes, not one valid frame)" if n else " (nothing received)"
        return LinkProblem("no-mavlink", text, f"MAVLink from {device}")


class LinkReporter:
    """When to say a link problem (pure): at once when it starts or changes, every
    `reminder_interval_s` while it lasts, and once when it clears."""

    def __init__(self, reminder_interval_s: float = REMINDER_INTERVAL_S) -> None:
        self.reminder_interval_s = reminder_interval_s
        self.current: LinkProblem | None = None
        self._since_s = 0.0
        self._said_s = 0.0

    def update(self, now_s: float, problem: LinkProblem | None) -> list[tuple[int, str]]:
        """The (logging level, line) pairs to log now."""
        last = self.current
        self.current = problem
        if problem is None:
            return [] if last is None else [(logging.INFO, f"link: {last.fixed}")]
        if last is None or last.key != problem.key:
            self._since_s = self._said_s = now_s
            return [(logging.WARNING, f"link: {problem.text}")]
        if now_s - self._said_s >= self.reminder_interval_s:
            self._said_s = now_s
            return [(logging.WARNING, f"link: {problem.text} (for {now_s - self._since_s:.0f} s)")]
        return []

    def status(self, status: str) -> str:
        """The service's status line, led by the link's problem while there is one."""
        return status if self.current is None else f"link: {self.current.text} | {status}"


class LinkMonitor:
    """A :class:`LinkWatch` and a :class:`LinkReporter` on a real link: call :meth:`update`
    after each poll of the link."""

    def __init__(
        self, link: FlightControllerLink, reminder_interval_s: float = REMINDER_INTERVAL_S
    ) -> None:
        self.link = link
        self.watch = LinkWatch(link.cfg)
        self.reporter = LinkReporter(reminder_interval_s)
        tap = link.session.rx_frame_tap

        def on_frame(frame: bytes) -> None:
            if tap is not None:
                tap(frame)
            self.watch.on_frame(frame)

        link.session.rx_frame_tap = on_frame

    def update(self, now_s: float) -> list[tuple[int, str]]:
        """The lines to log now, from what the link observed up to its latest poll."""
        transport = self.link.transport
        facts = LinkFacts(
            open_problem=transport.open_problem,
            connected=transport.connected,
            serial=transport.is_serial,
            bytes_received=transport.bytes_received,
            frames_received=self.link.session.frames_received,
            fc_alive=self.link.fc_alive(now_s),
        )
        return self.reporter.update(now_s, self.watch.problem(now_s, facts))

    def status(self, status: str) -> str:
        return self.reporter.status(status)
