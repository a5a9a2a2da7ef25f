"""Operator commands from a ground station, judged and carried out (docs/ground-station.md).

A pure state machine: each command comes in as an :class:`OperatorCommand` (a COMMAND_LONG or
COMMAND_INT addressed to this companion, decoded by the MAVLink adapter) and gets a MAV_RESULT
and a one-line reason. What is in force is read by the tick each cycle:

* ``MAV_CMD_DO_CHANGE_SPEED`` (param1 speed type 0 or 1, param2 m/s; -1 keeps the speed):
  u_d from now on, through the water (the speed the autopilot holds), until another change or
  a new mission.
* ``MAV_CMD_DO_PAUSE_CONTINUE`` (param1 0 pause, 1 continue): pause keeps station where the
  boat comes to rest (its position plus its stopping distance along its course over ground),
  against the current, with the fence's station-keeping law; continue rejoins the path from
  wherever the boat is.
* ``MAV_CMD_NAV_RETURN_TO_LAUNCH``: back along the path to its start (the boat's own path,
  reversed; out of formation while it returns).
* ``MAV_CMD_MISSION_START``: download the mission from the flight controller again (with
  ``path.source: fc``) and follow it from where the boat is.

Anything else is answered UNSUPPORTED. The flight controller's own modes still rule: an
operator's HOLD on the FC stops the boat whatever this layer says.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from onboard.core.fence import FenceCommand, station_keeping

# MAV_CMD and MAV_RESULT numbers (MAVLink common.xml).
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_DO_PAUSE_CONTINUE = 193
MAV_CMD_MISSION_START = 300
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4

MAX_SPEED_MPS = 30.0  # the same bound as mission.speed_mps


@dataclass(frozen=True, slots=True)
class OperatorCommand:
    """A COMMAND_LONG / COMMAND_INT for this companion (params as floats; x, y of a
    COMMAND_INT as their raw integers)."""

    t_rx_s: float
    src_system: int
    src_component: int
    command: int
    params: tuple[float, float, float, float, float, float, float]


@dataclass(frozen=True, slots=True)
class CommandAck:
    """COMMAND_ACK to send: the command, its MAV_RESULT, and to whom."""

    command: int
    result: int
    target_system: int
    target_component: int


@dataclass(frozen=True, slots=True)
class Verdict:
    result: int
    text: str  # one line for the operator (STATUSTEXT), empty when nothing needs saying
    mission_reload: bool = False
    rejoin_path: bool = False  # the guidance restarts from where the boat is
    start_return: bool = False


@dataclass(frozen=True, slots=True)
class StationTarget:
    x_m: float
    y_m: float


class OperatorState:
    """What the operator asked for that is still in force."""

    def __init__(self, can_reload: bool) -> None:
        self.can_reload = can_reload
        self.speed_mps: float | None = None  # DO_CHANGE_SPEED, through the water
        self.pause_target: StationTarget | None = None
        self.returning = False
        self._psi_last = 0.0

    @property
    def paused(self) -> bool:
        return self.pause_target is not None

    def judge(
        self, cmd: OperatorCommand, position: tuple[float, float, float, float] | None
    ) -> Verdict:
        """Decide on one command. ``position``: (x, y, course over ground rad, stopping
        distance m) of the boat now, None without an estimate."""
        p = cmd.params
        if cmd.command == MAV_CMD_DO_CHANGE_SPEED:
            speed_type, speed = p[0], p[1]
            if not (math.isfinite(speed_type) and math.isfinite(speed)):
                return Verdict(MAV_RESULT_DENIED, "speed: not a number")
            if int(speed_type) not in (0, 1):
                return Verdict(MAV_RESULT_DENIED, f"speed: type {speed_type:g} not for a boat")
            if speed == -1.0:
                return Verdict(MAV_RESULT_ACCEPTED, "")
            if not 0.0 < speed <= MAX_SPEED_MPS:
                return Verdict(MAV_RESULT_DENIED, f"speed {speed:g} m/s outside (0, 30]")
            self.speed_mps = speed
            return Verdict(MAV_RESULT_ACCEPTED, f"speed set to {speed:.2f} m/s")
        if cmd.command == MAV_CMD_DO_PAUSE_CONTINUE:
            if not math.isfinite(p[0]) or int(p[0]) not in (0, 1):
                return Verdict(MAV_RESULT_DENIED, "pause/continue: param1 must be 0 or 1")
            if int(p[0]) == 0:
                if position is None:
                    return Verdict(MAV_RESULT_TEMPORARILY_REJECTED, "pause: no position yet")
                if self.pause_target is None:
                    x, y, course, stop_m = position
                    self.pause_target = StationTarget(
                        x + stop_m * math.cos(course), y + stop_m * math.sin(course)
                    )
                    self._psi_last = course
                return Verdict(MAV_RESULT_ACCEPTED, "paused: keeping station")
            if self.pause_target is None:
                return Verdict(MAV_RESULT_ACCEPTED, "")
            self.pause_target = None
            return Verdict(MAV_RESULT_ACCEPTED, "continuing on the path", rejoin_path=True)
        if cmd.command == MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self.pause_target = None
            if self.returning:
                return Verdict(MAV_RESULT_ACCEPTED, "")
            self.returning = True
            return Verdict(MAV_RESULT_ACCEPTED, "returning along the path", start_return=True)
        if cmd.command == MAV_CMD_MISSION_START:
            if not self.can_reload:
                return Verdict(MAV_RESULT_DENIED, "mission: path is from the ship file")
            return Verdict(MAV_RESULT_ACCEPTED, "mission: reloading from the FC", True)
        return Verdict(MAV_RESULT_UNSUPPORTED, "")

    def new_mission(self) -> None:
        """A new mission replaces what the operator set for the old one."""
        self.speed_mps = None
        self.pause_target = None
        self.returning = False

    def station_command(
        self,
        x_m: float,
        y_m: float,
        current_x_mps: float,
        current_y_mps: float,
        gain_per_s: float,
        max_speed_mps: float,
    ) -> FenceCommand | None:
        """While paused, the heading and speed through the water that keep station."""
        target = self.pause_target
        if target is None:
            return None
        cmd = station_keeping(
            target.x_m - x_m, target.y_m - y_m, current_x_mps, current_y_mps,
            gain_per_s, max_speed_mps, self._psi_last,
        )  # fmt: skip
        self._psi_last = cmd.psi_d_rad
        return cmd
