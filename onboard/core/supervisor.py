"""Failsafe supervisor: which state the boat is in, and whether the autopilot may command thrust.

A pure state machine (time comes in as an argument), modelled on ArduPilot's named failsafes: each
cause has a state, a safe action (neutral thrust) and a one-line reason that the service sends as
STATUSTEXT and logs once on entry and once on recovery. Recovery is automatic once the cause has
been clear for `recovery_s`, so a flickering link does not make the thrusters flicker with it.

Priority when several causes hold at once (the first wins, so the operator is told the root
cause): link lost > FC mode > disarmed > GNSS lost > estimator fault > loop overrun.

Two of the states are the flight controller's, not faults of ours: `fc-mode` (the FC is not in
MANUAL, so our overrides do not reach the thrusters: an operator chose another mode, or a
failsafe of the FC's own did) and `disarmed` (Rover boots disarmed; it outputs trim and refuses
to arm while the sticks are off neutral). Both command neutral and hold the guidance and
controller states; leaving either restarts the autopilot from where the boat is.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from onboard.core.schema import integer, num


class Mode(enum.Enum):
    STARTING = "starting"  # waiting for the link, a fix and the estimator
    ACTIVE = "active"  # following the path
    LINK_LOST = "link-lost"  # no flight-controller heartbeat or telemetry
    GNSS_LOST = "gnss-lost"  # no fix, degraded or stale
    ESTIMATOR_FAULT = "estimator-fault"  # non-finite or diverged state estimate
    OVERRUN = "overrun"  # our own loop missed its deadlines
    PATH_COMPLETE = "path-complete"  # end of the path: stopped
    STOPPING = "stopping"  # shutting down
    DISARMED = "disarmed"  # the flight controller is disarmed: neutral until an operator arms
    FC_MODE = "fc-mode"  # the flight controller is not in MANUAL: our overrides do nothing


# NAMED_VALUE_FLOAT "state": a fixed number per state (docs/ground-station.md), never reused.
MODE_CODE = {
    Mode.STARTING: 0,
    Mode.ACTIVE: 1,
    Mode.LINK_LOST: 2,
    Mode.GNSS_LOST: 3,
    Mode.ESTIMATOR_FAULT: 4,
    Mode.OVERRUN: 5,
    Mode.PATH_COMPLETE: 6,
    Mode.STOPPING: 7,
    Mode.DISARMED: 8,
    Mode.FC_MODE: 9,
}


SAFE_MODES = frozenset(Mode) - {Mode.ACTIVE}


@dataclass(frozen=True)
class FailsafeConfig:
    """Timeouts and thresholds of the failsafes."""

    # Nothing at all from the flight controller for this long: the link is lost.
    link_timeout_s: float = num(default=1.0, gt=0.0, max=30.0, unit="s")
    # No usable fix for this long. Short gaps are bridged by the estimator's prediction: at 5 Hz
    # a lossy link drops several fixes in a row now and then, and neutral thrust at speed is
    # not free on a directionally unstable hull (it turns hard). Keep it <= the estimator's
    # max_fix_age_s.
    gnss_timeout_s: float = num(default=3.0, gt=0.0, max=30.0, unit="s")
    # GPS_RAW_INT fix_type below this is "no fix" (3 = 3D). Satellite count and eph limits are
    # the estimator's (EstimatorConfig.min_sats, max_eph_m): one place decides what a fix is worth.
    min_fix_type: int = integer(default=3, min=2, max=6)
    recovery_s: float = num(default=1.0, min=0.0, max=30.0, unit="s")
    # A tick later than this is a fault (neutral until on time again). Shorter lateness is an
    # overrun: counted and reported, not a failsafe; the estimator predicts across the gap.
    overrun_fault_s: float = num(default=0.5, gt=0.0, max=10.0, unit="s")


@dataclass(frozen=True, slots=True)
class Health:
    """What the service observed this tick."""

    link_ok: bool
    gnss_ok: bool
    estimator_ok: bool
    loop_on_time: bool
    reason: str = ""  # detail for the failing cause, e.g. "fix type 1 < 3"
    fc_mode_ok: bool = True  # the FC is in MANUAL
    armed: bool = True  # the FC is armed
    # A start-up check that holds the boat in STARTING (e.g. outside its fence); once running,
    # the fence's own layers handle a breach, so this never causes a failsafe.
    start_blocker: str = ""


@dataclass(frozen=True, slots=True)
class Transition:
    t_s: float
    old: Mode
    new: Mode
    reason: str

    def text(self) -> str:
        """The state and why, e.g. `fc-mode: HOLD, operator has control`."""
        return f"{self.new.value}: {self.reason}" if self.reason else self.new.value


def _cause(h: Health) -> Mode | None:
    if not h.link_ok:
        return Mode.LINK_LOST
    if not h.fc_mode_ok:
        return Mode.FC_MODE
    if not h.armed:
        return Mode.DISARMED
    if not h.gnss_ok:
        return Mode.GNSS_LOST
    if not h.estimator_ok:
        return Mode.ESTIMATOR_FAULT
    if not h.loop_on_time:
        return Mode.OVERRUN
    return None


class Supervisor:
    def __init__(self, cfg: FailsafeConfig) -> None:
        self.cfg = cfg
        self.mode = Mode.STARTING
        self._clear_since_s: float | None = None
        self.transitions = 0
        self.waiting_for = "start-up"  # while STARTING: what the boat is waiting for
        self.reason = "start-up"  # why the boat is in its current mode
        self._engaged_once = False

    @property
    def engaged(self) -> bool:
        """True only while the autopilot's thrust command may reach the actuators."""
        return self.mode is Mode.ACTIVE

    def _go(self, t_s: float, new: Mode, reason: str) -> Transition | None:
        if new is self.mode:
            return None
        if new is Mode.ACTIVE:
            self._engaged_once = True
        tr = Transition(t_s, self.mode, new, reason)
        self.mode = new
        self.reason = reason
        self.transitions += 1
        return tr

    def update(self, t_s: float, health: Health) -> Transition | None:
        """Advance the state machine; returns the transition if the mode changed."""
        if self.mode in (Mode.STOPPING, Mode.PATH_COMPLETE):
            return None
        cause = _cause(health)
        # Disarmed before ever engaging is still the start: leaving it for another cause (no
        # fix yet) or a start-up check (no mission, outside the fence) goes back to starting.
        not_yet_up = self.mode is Mode.STARTING or (
            self.mode is Mode.DISARMED and not self._engaged_once
        )
        if cause is not None:
            self._clear_since_s = None
            if not_yet_up and cause is not Mode.DISARMED:
                self.waiting_for = health.reason or cause.value  # not a failsafe: not yet up
                if self.mode is Mode.DISARMED:
                    return self._go(t_s, Mode.STARTING, self.waiting_for)
                self.reason = self.waiting_for  # e.g. "no telemetry", "no fix yet"
                return None
            return self._go(t_s, cause, health.reason or cause.value)
        if self.mode is Mode.ACTIVE:
            return None
        if not_yet_up and health.start_blocker:
            self.waiting_for = health.start_blocker
            reason = f"refusing to start: {health.start_blocker}"
            if self.mode is Mode.DISARMED:
                return self._go(t_s, Mode.STARTING, reason)
            self.reason = reason
            return None
        if self._clear_since_s is None:
            self._clear_since_s = t_s
        # Arming is an operator's deliberate act: engaged at once, like a start.
        at_once = self.mode in (Mode.STARTING, Mode.DISARMED)
        if t_s - self._clear_since_s >= self.cfg.recovery_s or at_once:
            reason = {Mode.STARTING: "engaged", Mode.DISARMED: "armed, engaged"}.get(
                self.mode, f"recovered from {self.mode.value}"
            )
            return self._go(t_s, Mode.ACTIVE, reason)
        return None

    def complete(self, t_s: float) -> Transition | None:
        return self._go(t_s, Mode.PATH_COMPLETE, "end of path reached, holding neutral")

    def new_path(self, t_s: float) -> Transition | None:
        """A new path after the end of the last one: start again (engaged once all is well)."""
        if self.mode is not Mode.PATH_COMPLETE:
            return None
        self.waiting_for = "a new path"
        return self._go(t_s, Mode.STARTING, "a new path")

    def stop(self, t_s: float, reason: str) -> Transition | None:
        return self._go(t_s, Mode.STOPPING, reason)
