"""A mission and a fence read from the flight controller, turned into what a ship file gives. Pure.

The MAVLink adapter (:mod:`onboard.io.fc_mission_client`) downloads the items and makes a
:class:`MissionItem` of each MISSION_ITEM_INT; this module turns them into

* the path's geodetic waypoints, for ``PathConfig(geodetic_waypoints=...)``, and the speed
  changes along it (:func:`mission_from_items` -> :class:`FcMission`);
* the fence's zones as :class:`onboard.core.fence.PlanZones`, the type a QGroundControl .plan
  file's geoFence gives (:func:`fence_from_items`), so that ``build_area`` validates a fence from
  the flight controller with exactly the code that validates a file's.

The caller then validates the result as it validates a path or fence from a file (PathConfig,
PathSpec, build_area, the path-inside-fence check). Anything this module refuses raises a
:class:`MissionError` (a ValueError) whose text is one line, written to fit one 50-character
STATUSTEXT where it can, naming the item by its sequence number as a ground station shows it.
:func:`one_line` makes any other validation error one line as well.

Rules (ArduPilot facts from AP_Mission.cpp, MissionItemProtocol_Fence.cpp, Rover mode_auto.cpp):

* **Home.** ArduPilot keeps its home position as mission item 0 (a NAV_WAYPOINT, written once
  the vehicle has a position, moved when it gets a fix or arms) and its AUTO mode never drives
  to it. Item 0 is therefore skipped whatever it holds, and the path starts at the first
  NAV_WAYPOINT after it: the boat joins the path from where it is, as it joins any path.
* **Waypoints.** MAV_CMD_NAV_WAYPOINT in MAV_FRAME_GLOBAL or MAV_FRAME_GLOBAL_RELATIVE_ALT (or
  their deprecated _INT twins); ArduPilot returns GLOBAL_TERRAIN_ALT for terrain items, which a
  boat cannot use. The altitude is ignored (it must be a number); param1, Rover's hold time,
  must be 0 because the path does not stop at its waypoints; params 2-4 (acceptance and pass
  radius, yaw) mean nothing to a path follower and are ignored. Two consecutive waypoints at the
  same position are refused (PathSpec would refuse them too, with local coordinates).
* **Speed.** MAV_CMD_DO_CHANGE_SPEED: param2 is the speed in m/s, -1 "no change" (the item is
  skipped), -2 "back to the default" (``None``: the ship file's ``mission.speed_mps``). The speed
  becomes u_d, the relative surge speed the surge law holds (docs/configuration.md ``mission``):
  speed through the water. Speed type 0 (MAVLink's "airspeed", the speed through the medium) is
  exactly that; type 1 (ground speed, what QGroundControl writes for a rover) is taken as the
  same u_d, because the controller regulates speed through the water and the speed over ground
  differs from it by the current along the track (Rover itself ignores the type). Types 2 and 3
  (climb, descent) are refused. param3 (throttle) is ignored. The speed must be in (0, 30] m/s,
  the range of ``mission.speed_mps``. As in ArduPilot, a DO command runs when the NAV command
  before it completes: a speed change listed after waypoint k applies once the boat has passed
  waypoint k (index k of the path's waypoints, 0-based); one before the first waypoint applies
  from the start (index -1). Several at the same waypoint: the last one counts.
* **Anything else** in a mission (loiters, RTL, DO_JUMP, spline waypoints, ...) is refused:
  the path would not do what the ground station shows.
* **Fence.** MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION / _EXCLUSION: param1 is the polygon's
  vertex count n, repeated on each of its n consecutive items (ArduPilot's storage); polygons of
  the same kind follow one another directly. MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION / _EXCLUSION:
  param1 is the radius in metres, within CircleZone's range. MAV_CMD_NAV_FENCE_RETURN_POINT is
  ignored: our fence returns to the nearest point inside (docs/geofence.md). Positions in the
  global frames as for waypoints (ArduPilot returns MAV_FRAME_GLOBAL for fence items). An empty
  fence gives empty zones; whether that is acceptable is the caller's rule (``build_area``
  refuses a fence without an inclusion zone).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

from onboard.core.fence import CircleZone, PlanZones, PolygonZone

__all__ = [
    "GLOBAL_FRAMES",
    "MAV_CMD_DO_CHANGE_SPEED",
    "MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION",
    "MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION",
    "MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION",
    "MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION",
    "MAV_CMD_NAV_FENCE_RETURN_POINT",
    "MAV_CMD_NAV_WAYPOINT",
    "MAX_SPEED_MPS",
    "FcMission",
    "MissionError",
    "MissionItem",
    "NoMissionError",
    "SpeedChange",
    "fence_from_items",
    "mission_from_items",
    "one_line",
]

# MAVLink numbers (common.xml); tests/test_fc_mission_items.py checks them against the dialect.
MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_NAV_FENCE_RETURN_POINT = 5000
MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION = 5001
MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION = 5002
MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION = 5003
MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION = 5004
# MAV_FRAME_GLOBAL, GLOBAL_RELATIVE_ALT and their _INT twins: latitude and longitude in degE7.
GLOBAL_FRAMES = frozenset({0, 3, 5, 6})
SPEED_TYPE_AIRSPEED = 0
SPEED_TYPE_GROUNDSPEED = 1
SPEED_NO_CHANGE = -1.0
SPEED_DEFAULT = -2.0
MAX_SPEED_MPS = 30.0  # mission.speed_mps's range, (0, 30] m/s
MAX_POLYGON_VERTICES = 255  # ArduPilot stores the vertex count in a uint8

_CIRCLE_RADIUS = {f.name: f for f in dataclasses.fields(CircleZone)}["radius_m"].metadata


class MissionError(ValueError):
    """A mission or fence from the flight controller that cannot be used: one line saying why."""


class NoMissionError(MissionError):
    """The flight controller holds no waypoint at all (only ArduPilot's home, or nothing)."""


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One MISSION_ITEM_INT as the flight controller sent it, without the protocol fields.

    ``x_lat_e7`` and ``y_lon_e7`` are MISSION_ITEM_INT's x and y: degE7 in the global frames,
    plain integers for commands without a position."""

    seq: int
    frame: int
    command: int
    param1: float
    param2: float
    param3: float
    param4: float
    x_lat_e7: int
    y_lon_e7: int
    z: float

    @property
    def lat_deg(self) -> float:
        return self.x_lat_e7 / 1e7

    @property
    def lon_deg(self) -> float:
        return self.y_lon_e7 / 1e7


class SpeedChange(NamedTuple):
    """u_d from the moment the boat has passed waypoint ``from_waypoint`` (0-based index into
    the path's waypoints; -1 from the start); ``speed_mps`` None: back to the ship file's speed."""

    from_waypoint: int
    speed_mps: float | None


@dataclass(frozen=True)
class FcMission:
    """A mission as a ship file would give it: the path's geodetic waypoints [lat_deg, lon_deg],
    the mission item each came from, and the speed changes along the path (sorted, at most one
    per waypoint)."""

    geodetic_waypoints: tuple[tuple[float, float], ...]
    waypoint_seqs: tuple[int, ...]
    speed_changes: tuple[SpeedChange, ...] = ()

    def speed_after(self, waypoint_index: int, default_mps: float) -> float:
        """u_d once the boat has passed waypoint ``waypoint_index`` (-1: not yet the first):
        the last speed change at or before it, or ``default_mps`` (the ship file's speed)."""
        speed = default_mps
        for change in self.speed_changes:
            if change.from_waypoint > waypoint_index:
                break
            speed = default_mps if change.speed_mps is None else change.speed_mps
        return speed


def one_line(exc: BaseException) -> str:
    """An exception's text on one line (whitespace collapsed), as a STATUSTEXT carries it."""
    return " ".join(str(exc).split()) or type(exc).__name__


# ---- mission -----------------------------------------------------------------------------------


def mission_from_items(items: Sequence[MissionItem]) -> FcMission:
    """The path and speed changes of a downloaded mission (MAV_MISSION_TYPE_MISSION); item 0 is
    ArduPilot's home and is skipped. MissionError; NoMissionError when there is no waypoint."""
    _check_sequence(items, "mission")
    waypoints: list[tuple[float, float]] = []
    seqs: list[int] = []
    speeds: dict[int, float | None] = {}  # from waypoint index -> speed; a later one replaces
    for item in items[1:]:
        where = f"mission item {item.seq}"
        if item.command == MAV_CMD_NAV_WAYPOINT:
            point = _position(item, where)
            _check_waypoint_params(item, where)
            if waypoints and waypoints[-1] == point:
                raise MissionError(f"mission items {seqs[-1]}, {item.seq}: same position")
            waypoints.append(point)
            seqs.append(item.seq)
        elif item.command == MAV_CMD_DO_CHANGE_SPEED:
            speed = _speed(item, where)
            if speed != SPEED_NO_CHANGE:
                speeds[len(waypoints) - 1] = None if speed == SPEED_DEFAULT else speed
        else:
            raise MissionError(f"{where}: cmd {item.command} unsupported")
    if not waypoints:
        raise NoMissionError("mission: no waypoint, a path needs 2")
    if len(waypoints) < 2:
        raise MissionError("mission: 1 waypoint, a path needs 2")
    changes = tuple(SpeedChange(i, u) for i, u in sorted(speeds.items()))
    return FcMission(tuple(waypoints), tuple(seqs), changes)


def _check_waypoint_params(item: MissionItem, where: str) -> None:
    hold = item.param1
    if not math.isfinite(hold):
        raise MissionError(f"{where}: hold time not a number")
    if hold != 0.0:
        raise MissionError(f"{where}: hold {hold:g} s unsupported, only 0")


def _speed(item: MissionItem, where: str) -> float:
    speed_type, speed = item.param1, item.param2
    if speed_type not in (SPEED_TYPE_AIRSPEED, SPEED_TYPE_GROUNDSPEED):
        raise MissionError(f"{where}: speed type {speed_type:g} unsupported")
    if not math.isfinite(speed):
        raise MissionError(f"{where}: speed not a number")
    if speed in (SPEED_NO_CHANGE, SPEED_DEFAULT):
        return speed
    if not 0.0 < speed <= MAX_SPEED_MPS:
        raise MissionError(f"{where}: speed {speed:g} m/s not in (0, {MAX_SPEED_MPS:g}]")
    return speed


# ---- fence -------------------------------------------------------------------------------------


_POLYGONS = {
    MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION: True,
    MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION: False,
}
_CIRCLES = {MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION: True, MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION: False}


def fence_from_items(items: Sequence[MissionItem]) -> PlanZones:
    """The zones of a downloaded fence (MAV_MISSION_TYPE_FENCE; no home item), for
    ``build_area(cfg, frame, plan=...)``. MissionError when the items do not make zones."""
    _check_sequence(items, "fence")
    inc_p: list[PolygonZone] = []
    exc_p: list[PolygonZone] = []
    inc_c: list[CircleZone] = []
    exc_c: list[CircleZone] = []
    k = 0
    while k < len(items):
        item = items[k]
        where = f"fence item {item.seq}"
        if item.command in _POLYGONS:
            n = _vertex_count(item, where)
            vertices = [_position(item, where)]
            for j in range(k + 1, k + n):
                vertex = items[j] if j < len(items) else None
                if vertex is None or vertex.command != item.command:
                    raise MissionError(f"{where}: polygon of {n} has {j - k} vertices")
                if vertex.param1 != item.param1:
                    got = vertex.param1
                    raise MissionError(f"fence item {vertex.seq}: vertex count {got:g}, not {n}")
                vertices.append(_position(vertex, f"fence item {vertex.seq}"))
            (inc_p if _POLYGONS[item.command] else exc_p).append(PolygonZone(tuple(vertices)))
            k += n
            continue
        if item.command in _CIRCLES:
            zone = CircleZone(_position(item, where), _radius(item, where))
            (inc_c if _CIRCLES[item.command] else exc_c).append(zone)
        elif item.command == MAV_CMD_NAV_FENCE_RETURN_POINT:
            _position(item, where)  # ignored, but not if it is garbage
        else:
            raise MissionError(f"{where}: cmd {item.command} unsupported")
        k += 1
    return PlanZones(tuple(inc_p), tuple(inc_c), tuple(exc_p), tuple(exc_c))


def _vertex_count(item: MissionItem, where: str) -> int:
    n = item.param1
    if not (math.isfinite(n) and n == int(n)):
        raise MissionError(f"{where}: vertex count {n:g} invalid")
    if not 3 <= n <= MAX_POLYGON_VERTICES:
        raise MissionError(f"{where}: polygon needs 3-{MAX_POLYGON_VERTICES} vertices, says {n:g}")
    return int(n)


def _radius(item: MissionItem, where: str) -> float:
    r = item.param1
    gt, hi = _CIRCLE_RADIUS["gt"], _CIRCLE_RADIUS["max"]
    if not (math.isfinite(r) and gt < r <= hi):
        raise MissionError(f"{where}: radius {r:g} m not in ({gt:g}, {hi:g}]")
    return r


# ---- shared rules ------------------------------------------------------------------------------


def _check_sequence(items: Sequence[MissionItem], kind: str) -> None:
    for k, item in enumerate(items):
        if item.seq != k:
            raise MissionError(f"{kind} item {k}: has seq {item.seq}")


def _position(item: MissionItem, where: str) -> tuple[float, float]:
    if item.frame not in GLOBAL_FRAMES:
        raise MissionError(f"{where}: cmd {item.command} frame {item.frame} unsupported")
    if not math.isfinite(item.z):
        raise MissionError(f"{where}: altitude not a number")
    lat, lon = item.lat_deg, item.lon_deg
    if item.x_lat_e7 == 0 and item.y_lon_e7 == 0:
        raise MissionError(f"{where}: no position (0, 0)")
    if not -90.0 <= lat <= 90.0:
        raise MissionError(f"{where}: latitude {lat:.7g} out of range")
    if not -180.0 <= lon <= 180.0:
        raise MissionError(f"{where}: longitude {lon:.7g} out of range")
    return lat, lon
