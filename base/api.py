"""The operator's requests to the base station, checked before anything is published. Pure:
a parsed JSON body (or a file's text) in, a document or a one-line reason out.

- a mission (`mission_request`): waypoints in latitude/longitude or in the fleet's local metres,
  an optional speed, path kind and corner radius; the document is then checked with the boats'
  own rules (`base.fleet_view.mission_problem`), so the reason the page shows is the one every
  boat would answer;
- a fleet command (`command_request`): pause, resume, stop, return;
- a file for the mission editor (`plan_import`): a QGroundControl `.plan` (its mission through
  the flight controller's rules, `onboard.core.fc_mission.mission_from_items`, and its geoFence)
  or a GeoJSON LineString; waypoints back, nothing published;
- conversions between the two frames for the page (`convert_request`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from typing import Any, cast

from base.fleet_view import BaseFleet, mission_problem, path_points
from onboard.core.fc_mission import (
    MissionError,
    MissionItem,
    mission_from_items,
    one_line,
)
from onboard.core.fence import FenceConfig, FenceError, PlanZones, build_area, parse_plan_zones
from onboard.core.fleet_mission import (
    MAX_WAYPOINTS,
    FleetCommand,
    FleetCommandName,
    FleetMission,
    PathKind,
    decode_mission,
    encode_mission,
    is_number,
    zones_document,
)
from onboard.core.path import build_path, slot_path

__all__ = [
    "command_request",
    "convert_request",
    "mission_document",
    "mission_preview",
    "mission_request",
    "plan_import",
]

_KINDS = ("auto", "line", "spline", "legs")
_COMMANDS = ("pause", "resume", "stop", "return")
_MAV_CMD_NAV_WAYPOINT = 16
_MAV_CMD_DO_CHANGE_SPEED = 178
_MAV_FRAME_GLOBAL_RELATIVE_ALT = 3


def _points(raw: object, what: str, least: int) -> list[tuple[float, float]] | str:
    if not isinstance(raw, list) or not least <= len(raw) <= MAX_WAYPOINTS:
        return f"{what}: needs {least} to {MAX_WAYPOINTS} points"
    out = []
    for k, p in enumerate(raw):
        if not (isinstance(p, list | tuple) and len(p) == 2 and all(is_number(v) for v in p)):
            return f"{what}[{k}]: not a pair of numbers"
        out.append((float(p[0]), float(p[1])))
    return out


def _geodetic(
    fleet: BaseFleet, frame: object, raw: object, what: str = "waypoints", least: int = 2
) -> list[tuple[float, float]] | str:
    """Points as [lat_deg, lon_deg], from either frame."""
    if frame not in ("geodetic", "local"):
        return f"frame: 'geodetic' or 'local', not {frame!r}"
    points = _points(raw, what, least)
    if isinstance(points, str):
        return points
    if frame == "local":
        if any(math.hypot(n, e) > 50_000.0 for n, e in points):
            return f"{what}: more than 50 km from the datum"
        return [fleet.frame.to_geodetic(n, e) for n, e in points]
    for k, (lat, lon) in enumerate(points):
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return f"{what}[{k}]: ({lat}, {lon}) is not a latitude/longitude"
    return points


def mission_request(
    body: object, fleet: BaseFleet, origin: str, mission_id: int, now_fleet_s: float
) -> FleetMission | str:
    """The document a POST /api/mission body asks for, checked as every boat will check it
    (the document's own rules, then `fleet_plan` for every slot with the fleet file's fence);
    else the one-line reason. `valid_from` is now + the fleet file's `mission_lead_s`."""
    m = mission_document(body, fleet, origin, mission_id, now_fleet_s)
    if isinstance(m, str):
        return m
    problem = mission_problem(fleet, m)
    return m if problem is None else problem


def mission_document(
    body: object, fleet: BaseFleet, origin: str, mission_id: int, now_fleet_s: float
) -> FleetMission | str:
    """The document a body asks for, as the boats will decode it, not yet checked against the
    slots and the fence (`mission_problem`); else why there is no document."""
    if not isinstance(body, dict):
        return "the body must be a JSON object"
    if not fleet.slots:
        return "fleet mission: this fleet has no formation, so no fleet path to set"
    points = _geodetic(fleet, body.get("frame", "geodetic"), body.get("waypoints"))
    if isinstance(points, str):
        return points
    speed = body.get("speed_mps")
    if speed is not None and not is_number(speed):
        return "speed_mps: a number of m/s, or null for the fleet file's"
    kind = body.get("kind") or fleet.path_kind
    if kind not in _KINDS:
        return f"kind: one of {', '.join(_KINDS)} (got {kind!r})"
    radius = body.get("turn_radius_m")
    radius = fleet.turn_radius_m if radius is None else radius
    if not is_number(radius):
        return "turn_radius_m: a number of metres"
    m = FleetMission(
        fleet.fleet_id, origin, mission_id, now_fleet_s + fleet.mission_lead_s, tuple(points),
        cast(PathKind, kind), float(radius), None if speed is None else float(speed),
    )  # fmt: skip
    # The boats decode the bytes: check what they will read, with their decoder. A new fence
    # (zones as the document carries them) and new slots ({boat: [along_m, lateral_m]}) ride
    # along when the body gives them.
    try:
        raw = json.loads(encode_mission(m))
    except ValueError as exc:
        return one_line(exc)
    for key in ("fence", "slots", "speed_schedule"):
        if body.get(key) is not None:
            raw[key] = body[key]
    relative = body.get("speed_schedule_after_switch")
    if relative is not None:
        # The page's schedule counts from the switch; the document's is in fleet time.
        if not (isinstance(relative, list) and all(
            isinstance(p, list) and len(p) == 2 and all(is_number(v) for v in p) for p in relative
        )):  # fmt: skip
            return "speed_schedule_after_switch: [[s after the switch, m/s], ...]"
        raw["speed_schedule"] = [[m.valid_from_fleet_s + p[0], p[1]] for p in relative]
    try:
        data = json.dumps(raw, allow_nan=False).encode()
    except ValueError as exc:
        return one_line(exc)
    return decode_mission(data)


def mission_preview(fleet: BaseFleet, m: FleetMission) -> dict[str, Any]:
    """A checked document's paths in local metres, for the editor to draw."""
    reference = build_path(m.reference_spec(fleet.frame))
    return {
        "waypoints_local": [list(fleet.frame.to_ned(lat, lon)) for lat, lon in m.waypoints],
        "reference": path_points(reference),
        "offset_paths": {
            b: path_points(slot_path(reference, s.lateral_m)) for b, s in fleet.slots.items()
        },
    }


def draft_points(body: object, fleet: BaseFleet) -> list[list[float]] | None:
    """A refused body's waypoints in local metres, when they parse (to draw the draft)."""
    if not isinstance(body, dict):
        return None
    points = _geodetic(fleet, body.get("frame", "geodetic"), body.get("waypoints"))
    if isinstance(points, str):
        return None
    return [list(fleet.frame.to_ned(lat, lon)) for lat, lon in points]


def command_request(
    body: object, fleet: BaseFleet, origin: str, command_id: int
) -> FleetCommand | str:
    """The command a POST /api/command body asks for, else the one-line reason."""
    if not isinstance(body, dict):
        return "the body must be a JSON object"
    name = body.get("command")
    if name not in _COMMANDS:
        return f"command: one of {', '.join(_COMMANDS)} (got {name!r})"
    return FleetCommand(fleet.fleet_id, origin, command_id, cast(FleetCommandName, name))


def convert_request(body: object, fleet: BaseFleet) -> dict[str, Any] | str:
    """{frame, points} -> the points in both frames: {local: [[n, e]], geodetic: [[lat, lon]]}."""
    if not isinstance(body, dict):
        return "the body must be a JSON object"
    geodetic = _geodetic(fleet, body.get("frame", "geodetic"), body.get("points"), "points", 1)
    if isinstance(geodetic, str):
        return geodetic
    return {
        "geodetic": [[round(lat, 8), round(lon, 8)] for lat, lon in geodetic],
        "local": [[round(v, 3) for v in fleet.frame.to_ned(lat, lon)] for lat, lon in geodetic],
    }


# ---- files for the mission editor ---------------------------------------------------------------


def _param(params: Sequence[object], k: int) -> float:
    """A .plan item's param k; QGroundControl writes NaN as null."""
    v = params[k] if k < len(params) else None
    return float(v) if is_number(v) else math.nan  # type: ignore[arg-type]


def _plan_items(mission: Mapping[str, Any]) -> list[MissionItem] | str:
    """A .plan's mission items as the FC would hold them: item 0 its planned home, as
    ArduPilot keeps it, so that item k here is item k as QGroundControl numbers it."""
    home = mission.get("plannedHomePosition") or [0.0, 0.0, 0.0]
    items_raw = mission.get("items")
    if not isinstance(items_raw, list):
        return "plan: mission.items is not a list"
    try:
        lat0, lon0 = float(home[0]), float(home[1])
    except (TypeError, ValueError, IndexError):
        return "plan: mission.plannedHomePosition is not [lat, lon, alt]"
    items = [MissionItem(0, 0, _MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, 0.0, 0.0,
                         round(lat0 * 1e7), round(lon0 * 1e7), 0.0)]  # fmt: skip
    for k, raw in enumerate(items_raw, start=1):
        if not isinstance(raw, dict):
            return f"plan: mission item {k} is not an object"
        if raw.get("type", "SimpleItem") != "SimpleItem":
            kind = raw.get("complexItemType", raw.get("type"))
            return f"plan: mission item {k}: {kind} unsupported, only waypoints and speed changes"
        params = raw.get("params")
        command = raw.get("command")
        if not isinstance(params, list) or not isinstance(command, int):
            return f"plan: mission item {k}: no command or params"
        lat, lon = _param(params, 4), _param(params, 5)
        frame = raw.get("frame", _MAV_FRAME_GLOBAL_RELATIVE_ALT)
        pos = command == _MAV_CMD_NAV_WAYPOINT
        if pos and not (math.isfinite(lat) and math.isfinite(lon)):
            return f"plan: mission item {k}: no position"
        items.append(
            MissionItem(
                k, frame if isinstance(frame, int) else -1, command,
                _param(params, 0), _param(params, 1), _param(params, 2), _param(params, 3),
                round(lat * 1e7) if pos else 0, round(lon * 1e7) if pos else 0,
                _param(params, 6) if pos else 0.0,
            )
        )  # fmt: skip
    return items


def _zones_json(zones: PlanZones, fleet: BaseFleet) -> dict[str, Any]:
    def local(points: Sequence[tuple[float, float]]) -> list[list[float]]:
        return [[round(v, 2) for v in fleet.frame.to_ned(lat, lon)] for lat, lon in points]

    def group(polys: Sequence[Any], circles: Sequence[Any]) -> list[dict[str, Any]]:
        out: list[dict[str, Any]] = [{"kind": "polygon", "points": local(p.points)} for p in polys]
        out += [{"kind": "circle", "center": local([c.center])[0], "radius_m": c.radius_m}
                for c in circles]  # fmt: skip
        return out

    return {
        "inclusions": group(zones.inclusion_polygons, zones.inclusion_circles),
        "exclusions": group(zones.exclusion_polygons, zones.exclusion_circles),
    }


def _qgc_plan(doc: Mapping[str, Any], text: str, fleet: BaseFleet) -> dict[str, Any] | str:
    mission = doc.get("mission")
    if not isinstance(mission, dict):
        return "plan: no mission section (is it a QGroundControl .plan?)"
    items = _plan_items(mission)
    if isinstance(items, str):
        return items
    try:
        fc = mission_from_items(items)
    except MissionError as exc:
        return f"plan: {one_line(exc)}"
    notes = []
    speed = fc.speed_after(-1, math.nan)
    later = [c for c in fc.speed_changes if c.from_waypoint >= 0]
    if later:
        notes.append("speed changes after the first waypoint are left out: a fleet mission has one")
    fence = None
    fence_document: dict[str, Any] | None = None
    geofence = doc.get("geoFence")
    if isinstance(geofence, dict) and (geofence.get("polygons") or geofence.get("circles")):
        try:
            zones = parse_plan_zones(text, "plan")
            build_area(FenceConfig(), fleet.frame, zones)
        except FenceError as exc:
            return f"plan: fence: {one_line(exc)}"
        fence = _zones_json(zones, fleet)
        fence_document = zones_document(zones)
        notes.append("the plan has a fence: tick 'send the plan's fence' to make it the fleet's")
    return {
        "source": "qgc-plan",
        "waypoints": [list(p) for p in fc.geodetic_waypoints],
        "speed_mps": None if not math.isfinite(speed) else speed,
        "fence": fence,
        "fence_document": fence_document,
        "notes": notes,
    }


def _geojson_line(doc: Mapping[str, Any]) -> list[list[float]] | str:
    geometry: Any = doc
    if doc.get("type") == "FeatureCollection":
        features = doc.get("features")
        lines = [
            f.get("geometry") for f in features or []
            if isinstance(f, dict) and isinstance(f.get("geometry"), dict)
            and f["geometry"].get("type") == "LineString"
        ]  # fmt: skip
        if not lines:
            return "geojson: no LineString feature"
        geometry = lines[0]
    elif doc.get("type") == "Feature":
        geometry = doc.get("geometry")
    if not isinstance(geometry, dict) or geometry.get("type") != "LineString":
        return "geojson: not a LineString"
    coords = geometry.get("coordinates")
    if not isinstance(coords, list):
        return "geojson: LineString without coordinates"
    out = []
    for k, c in enumerate(coords):
        # GeoJSON positions are [longitude, latitude(, altitude)] (RFC 7946 §3.1.1).
        if not (isinstance(c, list) and len(c) >= 2 and is_number(c[0]) and is_number(c[1])):
            return f"geojson: position {k} is not [lon, lat]"
        lon, lat = float(c[0]), float(c[1])
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return f"geojson: position {k} ({lon}, {lat}) is not a longitude/latitude"
        out.append([lat, lon])
    if not 2 <= len(out) <= MAX_WAYPOINTS:
        return f"geojson: needs 2 to {MAX_WAYPOINTS} positions"
    return out


def plan_import(text: str, fleet: BaseFleet) -> dict[str, Any] | str:
    """A QGroundControl .plan or a GeoJSON LineString as the editor's waypoints
    ({source, waypoints: [[lat, lon]], speed_mps, fence, notes}); else the one-line reason."""
    try:
        doc = json.loads(text)
    except (json.JSONDecodeError, RecursionError):
        return "not JSON: a QGroundControl .plan or GeoJSON file is JSON"
    if not isinstance(doc, dict):
        return "not a .plan or GeoJSON object"
    if doc.get("fileType") == "Plan" or "mission" in doc:
        return _qgc_plan(doc, text, fleet)
    if doc.get("type") in ("FeatureCollection", "Feature", "LineString"):
        line = _geojson_line(doc)
        if isinstance(line, str):
            return line
        return {"source": "geojson", "waypoints": line, "speed_mps": None, "fence": None,
                "fence_document": None,
                "notes": []}  # fmt: skip
    return "neither a QGroundControl .plan (fileType Plan) nor GeoJSON"
