"""ArduPilot's mission item protocol for the Rover emulator: mission and fence, sans-I/O.

:class:`MissionStore` is fed decoded MISSION_* messages and time and returns the messages a
Rover sends back, each as a :class:`Reply` naming the link it goes out on: the one the request
came in on, the uploader's for re-requests and timeouts, None (every link) for the texts
ArduPilot sends with ``GCS_SEND_TEXT``. The emulator has one link (0) and sends every reply on
it. It never raises on input. Its storage is the flight controller's EEPROM:
:meth:`MissionStore.reboot` keeps it.

Modelled on ArduPilot master, read in these files:

* ``GCS_MAVLink/MissionItemProtocol.cpp`` (one protocol object per mission type, shared by
  every link): MISSION_COUNT cancels an upload only when it comes from the uploader (same
  system *and* component id), otherwise MAV_MISSION_DENIED; more items than storage holds is
  MAV_MISSION_NO_SPACE plus "Only N items are supported"; count 0 completes at once. The FC
  then asks for each item with **MISSION_REQUEST** (``queued_request_send`` sends the legacy
  message, not MISSION_REQUEST_INT; ground stations answer with MISSION_ITEM_INT). An item
  whose seq is not the one asked for is answered MAV_MISSION_INVALID_SEQUENCE and the upload
  goes on; the right seq from another system or component is MAV_MISSION_DENIED; an item the
  backend refuses ends the upload with that result. ``update``: the request is sent again when
  more than 1000 ms passed since the last one (no ``stream_slowdown_ms`` here), and more than
  8000 ms (``upload_timeout_ms``) after the last accepted item the upload ends with
  MAV_MISSION_OPERATION_CANCELLED to the uploader and "Mission/Fence upload timeout". While an
  upload runs, MISSION_REQUEST_LIST and MISSION_REQUEST_INT of that type are DENIED (legacy
  MISSION_REQUEST is served, with a one-off "got MISSION_REQUEST; use MISSION_REQUEST_INT!").
  A MISSION_REQUEST_INT past the end is answered MISSION_COUNT then
  MAV_MISSION_INVALID_SEQUENCE. MISSION_CLEAR_ALL cancels the sender's own upload (another
  sender's upload: DENIED then ERROR). MISSION_WRITE_PARTIAL_LIST rewrites a range.
* ``GCS_MAVLink/GCS_Common.cpp``: a mission type with no protocol (rally here, and
  MAV_MISSION_TYPE_ALL) is MAV_MISSION_UNSUPPORTED for COUNT, REQUEST_LIST and CLEAR_ALL and
  ignored for requests; an item when no upload runs is MAV_MISSION_ERROR; legacy MISSION_ITEM
  is converted (float degrees times 1e7 in float32, lat/lon checked) with a one-off "got
  MISSION_ITEM; GCS should send MISSION_ITEM_INT"; a mission item with ``current`` 2 (guided
  target) is MAV_MISSION_ERROR outside GUIDED, 3 (altitude change) is accepted and not stored.
  MISSION_SET_CURRENT moves the current item and is answered with MISSION_CURRENT carrying the
  requested seq; MISSION_CURRENT carries seq, total (count minus home), mission_state and
  mission_mode only (master fills no mission_id/fence_id, and pymavlink's dialect has none).
  Every reply goes to the requester's system and component.
* ``GCS_MAVLink/MissionItemProtocol_Waypoints.cpp`` + ``AP_Mission/AP_Mission.cpp``: the
  waypoint upload is **not atomic**: MISSION_COUNT truncates the stored mission to the new
  count and every accepted item is written to storage at once, so an upload that fails or
  times out leaves the new items before the failure over the old ones, truncated to the new
  count (what ArduPilot does). Item 0 is home: an uploaded item 0 is stored, but reading item
  0 always returns the AHRS home (NAV_WAYPOINT, MAV_FRAME_GLOBAL, absolute altitude). Items are
  checked (``sanity_check_params``: NaN only where allowed, never infinity;
  command 0 MAV_MISSION_INVALID; unknown command MAV_MISSION_UNSUPPORTED; lat/lon
  MAV_MISSION_INVALID_PARAM5_X/6_Y; altitude NaN or beyond 83 km MAV_MISSION_INVALID_PARAM7;
  frames other than GLOBAL/RELATIVE_ALT/TERRAIN (plain or _INT) MAV_MISSION_UNSUPPORTED_FRAME;
  DO_JUMP to 0 or past the mission MAV_MISSION_ERROR) and stored as ArduPilot stores them, so
  a download returns what Rover returns: ``_INT`` frames come back plain, NAV_WAYPOINT keeps
  only its hold time (uint16), DO_CHANGE_SPEED its speed type (uint8), speed and throttle,
  altitudes go through integer centimetres, the ``current`` flag is set where the item's
  command id equals the current item's index (ArduPilot's own comparison) and autocontinue
  is 1. "Flight plan received" follows a complete upload.
* ``GCS_MAVLink/MissionItemProtocol_Fence.cpp`` + ``AC_Fence/AC_PolyFence_loader.cpp``: the
  fence upload is **atomic**: items are collected apart and only a complete, valid fence
  replaces the stored one (``write_fence``). Items: polygon vertices (param1 the vertex
  count, 0..255), circles (param1 the radius) and the return point, in a GLOBAL, RELATIVE_ALT
  or TERRAIN frame (plain or _INT); param1 must be finite. ``validate_fence``: a polygon needs
  at least 3 vertices, all of one type with one count, in a row; circles need a positive
  radius; one return point at most; lat/lon in range; the failure is MAV_MISSION_ERROR with
  "Fence validation failed" after the reason. Storage holds 84 items on a Pixhawk (672
  bytes, ``fence_storage_space_required`` checked too). A download returns frame GLOBAL,
  z 0, autocontinue 0.

Not modelled: rally points (Rover has them; here MAV_MISSION_UNSUPPORTED), the home circle
fence item (not in pymavlink's dialect), MAVLink 1 links ("Need mavlink2 for item
transfer"), mission execution (the emulator has no AUTO mode: mission_state is NO_MISSION or
NOT_STARTED and mission_mode 0), DO_JUMP chains when setting the current item, home updates
after the first 3D fix (Rover moves home while disarmed), and the commands outside
``_COMMANDS`` (Rover stores more; they are answered MAV_MISSION_UNSUPPORTED here).

Detecting a change from a companion: ArduPilot sends the MISSION_ACK and "Flight plan
received" only on the uploader's link and fills no mission_id/fence_id. A companion sharing
the uploader's link (the emulator has one) can watch for a MISSION_ACK with
MAV_MISSION_ACCEPTED of each type going by; on a link of its own it should watch
MISSION_CURRENT (``total`` and ``mission_state`` change when the mission's length or presence
does) and also download mission and fence again periodically and compare, since a same-length
upload, and any fence upload, changes no field it can see.
"""

from __future__ import annotations

import abc
import math
import struct
from collections.abc import Callable, Hashable
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

MISSION = int(mavlink2.MAV_MISSION_TYPE_MISSION)
FENCE = int(mavlink2.MAV_MISSION_TYPE_FENCE)

# What MissionStore.handle takes; the emulator routes these names to it.
MISSION_MESSAGE_TYPES = frozenset(
    {
        "MISSION_COUNT",
        "MISSION_REQUEST_LIST",
        "MISSION_REQUEST_INT",
        "MISSION_REQUEST",
        "MISSION_ITEM_INT",
        "MISSION_ITEM",
        "MISSION_ACK",
        "MISSION_CLEAR_ALL",
        "MISSION_SET_CURRENT",
        "MISSION_WRITE_PARTIAL_LIST",
    }
)

UPLOAD_TIMEOUT_MS = 8000  # MissionItemProtocol::upload_timeout_ms
REQUEST_RESEND_MS = 1000  # update(): 1000 + stream_slowdown_ms (0 here)
# StorageManager's Rover layout on a 16 kB board (Pixhawk): 724 waypoints, 84 fence points.
PIXHAWK_MISSION_ITEMS = 724  # AP_Mission::num_commands_max: (10866 - 4) / 15
PIXHAWK_FENCE_BYTES = 672  # AC_PolyFence_loader::max_items: 672 / 8 = 84
LOCATION_ALT_MAX_M = 83000.0  # AP_Common/Location.h: 24-bit centimetre altitude

_ACCEPTED = int(mavlink2.MAV_MISSION_ACCEPTED)
_ERROR = int(mavlink2.MAV_MISSION_ERROR)
_UNSUPPORTED_FRAME = int(mavlink2.MAV_MISSION_UNSUPPORTED_FRAME)
_UNSUPPORTED = int(mavlink2.MAV_MISSION_UNSUPPORTED)
_NO_SPACE = int(mavlink2.MAV_MISSION_NO_SPACE)
_INVALID = int(mavlink2.MAV_MISSION_INVALID)
_INVALID_PARAM = (
    int(mavlink2.MAV_MISSION_INVALID_PARAM1),
    int(mavlink2.MAV_MISSION_INVALID_PARAM2),
    int(mavlink2.MAV_MISSION_INVALID_PARAM3),
    int(mavlink2.MAV_MISSION_INVALID_PARAM4),
)
_INVALID_X = int(mavlink2.MAV_MISSION_INVALID_PARAM5_X)
_INVALID_Y = int(mavlink2.MAV_MISSION_INVALID_PARAM6_Y)
_INVALID_Z = int(mavlink2.MAV_MISSION_INVALID_PARAM7)
_INVALID_SEQUENCE = int(mavlink2.MAV_MISSION_INVALID_SEQUENCE)
_DENIED = int(mavlink2.MAV_MISSION_DENIED)
_CANCELLED = int(mavlink2.MAV_MISSION_OPERATION_CANCELLED)

_WARNING = int(mavlink2.MAV_SEVERITY_WARNING)
_INFO = int(mavlink2.MAV_SEVERITY_INFO)

_FRAME_GLOBAL = int(mavlink2.MAV_FRAME_GLOBAL)
_FRAME_RELATIVE = int(mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT)
_FRAME_TERRAIN = int(mavlink2.MAV_FRAME_GLOBAL_TERRAIN_ALT)
# mavlink_int_to_mission_cmd: frame -> (relative_alt, terrain_alt).
_WAYPOINT_FRAMES = {
    int(mavlink2.MAV_FRAME_MISSION): (False, False),
    _FRAME_GLOBAL: (False, False),
    int(mavlink2.MAV_FRAME_GLOBAL_INT): (False, False),
    _FRAME_RELATIVE: (True, False),
    int(mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT): (True, False),
    _FRAME_TERRAIN: (True, True),
    int(mavlink2.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT): (True, True),
}
# convert_MISSION_ITEM_INT_to_AC_PolyFenceItem accepts these frames.
_FENCE_FRAMES = frozenset(
    {
        _FRAME_GLOBAL,
        int(mavlink2.MAV_FRAME_GLOBAL_INT),
        _FRAME_RELATIVE,
        int(mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT),
        _FRAME_TERRAIN,
        int(mavlink2.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT),
    }
)

_CMD_NAV_WAYPOINT = int(mavlink2.MAV_CMD_NAV_WAYPOINT)
_CMD_LOITER_UNLIM = int(mavlink2.MAV_CMD_NAV_LOITER_UNLIM)
_CMD_LOITER_TURNS = int(mavlink2.MAV_CMD_NAV_LOITER_TURNS)
_CMD_LOITER_TIME = int(mavlink2.MAV_CMD_NAV_LOITER_TIME)
_CMD_NAV_LAND = int(mavlink2.MAV_CMD_NAV_LAND)
_CMD_DO_JUMP = int(mavlink2.MAV_CMD_DO_JUMP)
_CMD_DO_DIGICAM_CONFIGURE = int(mavlink2.MAV_CMD_DO_DIGICAM_CONFIGURE)
_CMD_DO_DIGICAM_CONTROL = int(mavlink2.MAV_CMD_DO_DIGICAM_CONTROL)
_NAV_LAST = 95  # MAV_CMD_NAV_LAST: AP_Mission::is_nav_cmd
_CMD_NAV_SET_YAW_SPEED = 213

# How AP_Mission stores each param of a command and gives it back: a C type the float is
# converted to ("f" float, "u8" ... "i16", "p1" the uint16 p1), or None (not stored, read
# back as 0). The bool: the command's location is stored (stored_in_location).
_Conv = str | None
_COMMANDS: dict[int, tuple[tuple[_Conv, _Conv, _Conv, _Conv], bool]] = {
    _CMD_NAV_WAYPOINT: (("p1", None, None, None), True),  # hold time (not Plane)
    int(mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH): ((None, None, None, None), False),
    int(mavlink2.MAV_CMD_NAV_TAKEOFF): (("p1", None, None, None), True),
    int(mavlink2.MAV_CMD_NAV_SPLINE_WAYPOINT): (("p1", None, None, None), True),
    int(mavlink2.MAV_CMD_NAV_GUIDED_ENABLE): (("p1", None, None, None), True),
    int(mavlink2.MAV_CMD_NAV_DELAY): (("f", "i8", "i8", "i8"), False),
    int(mavlink2.MAV_CMD_CONDITION_DELAY): (("f", None, None, None), False),
    int(mavlink2.MAV_CMD_CONDITION_DISTANCE): (("f", None, None, None), False),
    int(mavlink2.MAV_CMD_CONDITION_YAW): (("f", "f", "i8", "u8"), False),
    _CMD_DO_JUMP: (("u16", "i16", None, None), False),
    int(mavlink2.MAV_CMD_DO_CHANGE_SPEED): (("u8", "f", "f", None), False),
    int(mavlink2.MAV_CMD_DO_SET_HOME): (("p1", None, None, None), True),
    int(mavlink2.MAV_CMD_DO_SET_RELAY): (("u8", "i8", None, None), False),
    int(mavlink2.MAV_CMD_DO_REPEAT_RELAY): (("u8", "i16", "f", None), False),
    int(mavlink2.MAV_CMD_DO_SET_SERVO): (("u8", "u16", None, None), False),
    int(mavlink2.MAV_CMD_DO_REPEAT_SERVO): (("u8", "u16", "i16", "f"), False),
    int(mavlink2.MAV_CMD_DO_LAND_START): ((None, None, None, None), True),
    int(mavlink2.MAV_CMD_DO_SET_REVERSE): (("p1", None, None, None), False),
    int(mavlink2.MAV_CMD_DO_SET_ROI): (("p1", None, None, None), True),
    int(mavlink2.MAV_CMD_DO_FENCE_ENABLE): (("p1", None, None, None), False),
    int(mavlink2.MAV_CMD_DO_GUIDED_LIMITS): (("p1", "f", "f", "f"), False),
    # Stored specially (AP_Mission::mavlink_int_to_mission_cmd), see _store_params.
    _CMD_LOITER_UNLIM: ((None, None, None, None), True),
    _CMD_LOITER_TURNS: ((None, None, None, None), True),
    _CMD_LOITER_TIME: ((None, None, None, None), True),
    _CMD_NAV_LAND: ((None, None, None, None), True),
}

# AP_Mission::sanity_check_params: the params that may be NaN (0-based), per command.
_NAN_OK = {
    _CMD_NAV_WAYPOINT: (3,),
    _CMD_NAV_LAND: (3,),
    int(mavlink2.MAV_CMD_NAV_TAKEOFF): (3,),
    int(mavlink2.MAV_CMD_NAV_VTOL_TAKEOFF): (3,),
    int(mavlink2.MAV_CMD_NAV_VTOL_LAND): (2, 3),
}

# AC_PolyFenceType.
_POLY_INCLUSION = 98
_POLY_EXCLUSION = 97
_RETURN_POINT = 95
_CIRCLE_EXCLUSION = 93
_CIRCLE_INCLUSION = 92
_FENCE_COMMANDS = {
    int(mavlink2.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION): _POLY_INCLUSION,
    int(mavlink2.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION): _POLY_EXCLUSION,
    int(mavlink2.MAV_CMD_NAV_FENCE_RETURN_POINT): _RETURN_POINT,
    int(mavlink2.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION): _CIRCLE_EXCLUSION,
    int(mavlink2.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION): _CIRCLE_INCLUSION,
}
_FENCE_TYPE_TO_COMMAND = {kind: command for command, kind in _FENCE_COMMANDS.items()}

_INDEX_NONE = 65535  # AP_MISSION_CMD_INDEX_NONE
_FLT_EPSILON = 1.1920929e-07
_FLOAT32_MAX = 3.4028234663852886e38


def _f32(value: float) -> float:
    """Round to float32 as a C float assignment does; beyond its range becomes infinity."""
    if not math.isfinite(value):
        return value
    try:
        return float(struct.unpack("<f", struct.pack("<f", value))[0])
    except OverflowError:
        return math.copysign(math.inf, value)


def _c_cast(value: float, ctype: str) -> int:
    """float -> C integer on a Cortex-M: VCVT to 32 bits (NaN 0, saturating, truncating),
    then the narrowing store keeps the low bits."""
    signed = ctype.startswith("i")
    bits = int(ctype[1:])
    if math.isnan(value):
        wide = 0
    elif signed:
        wide = int(max(-(2.0**31), min(value, 2.0**31 - 1)))
    else:
        wide = int(max(0.0, min(value, 2.0**32 - 1)))
    wide &= (1 << bits) - 1
    if signed and wide >= 1 << (bits - 1):
        wide -= 1 << bits
    return wide


def _c_min(a: float, b: float) -> float:
    """ArduPilot's MIN(a, b): ``a < b ? a : b`` (so NaN in b wins)."""
    return a if a < b else b


def _check_lat_e7(lat: int) -> bool:
    return abs(lat) <= 900_000_000


def _check_lng_e7(lng: int) -> bool:
    return abs(lng) <= 1_800_000_000


@dataclass(frozen=True)
class MissionItem:
    """One item as the flight controller gives it back on download (MISSION_ITEM_INT)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int

    def message(self, target_system: int, target_component: int) -> Any:
        return mavlink2.MAVLink_mission_item_int_message(
            target_system,
            target_component,
            self.seq,
            self.frame,
            self.command,
            self.current,
            self.autocontinue,
            self.param1,
            self.param2,
            self.param3,
            self.param4,
            self.x,
            self.y,
            self.z,
            self.mission_type,
        )


class Reply(NamedTuple):
    """A message for the link ``link`` (what the request came in on); None: every link."""

    link: Hashable | None
    msg: Any


@dataclass
class _Item:
    """The MISSION_ITEM_INT fields of an item being uploaded (legacy items converted)."""

    seq: int
    frame: int
    command: int
    current: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int


@dataclass(frozen=True)
class _FenceItem:
    """AC_PolyFenceItem."""

    kind: int
    lat: int
    lng: int
    vertex_count: int = 0
    radius: float = 0.0


def _item_from_int(msg: Any) -> _Item:
    return _Item(
        seq=int(msg.seq),
        frame=int(msg.frame),
        command=int(msg.command),
        current=int(msg.current),
        param1=float(msg.param1),
        param2=float(msg.param2),
        param3=float(msg.param3),
        param4=float(msg.param4),
        x=int(msg.x),
        y=int(msg.y),
        z=float(msg.z),
        mission_type=int(msg.mission_type),
    )


def _item_from_float(msg: Any) -> tuple[int, _Item | None]:
    """AP_Mission::convert_MISSION_ITEM_to_MISSION_ITEM_INT."""
    command = int(msg.command)
    x, y = float(msg.x), float(msg.y)
    if command in (_CMD_DO_DIGICAM_CONTROL, _CMD_DO_DIGICAM_CONFIGURE):
        x_int, y_int = _c_cast(x, "i32"), _c_cast(y, "i32")
    else:
        if not abs(x) <= 90.0:
            return _INVALID_X, None
        if not abs(y) <= 180.0:
            return _INVALID_Y, None
        x_int = _c_cast(_f32(_f32(x) * _f32(1.0e7)), "i32")
        y_int = _c_cast(_f32(_f32(y) * _f32(1.0e7)), "i32")
    item = _item_from_int(msg)
    item.x, item.y = x_int, y_int
    return _ACCEPTED, item


def _float_message(item: MissionItem, target_system: int, target_component: int) -> Any:
    """AP_Mission::convert_MISSION_ITEM_INT_to_MISSION_ITEM (its lat/lon check cannot fail on
    stored items, which were checked on the way in)."""
    if item.command in (_CMD_DO_DIGICAM_CONTROL, _CMD_DO_DIGICAM_CONFIGURE):
        x, y = float(item.x), float(item.y)
    else:
        # int32 * float: the integer becomes a float32 first.
        x = _f32(_f32(float(item.x)) * _f32(1.0e-7))
        y = _f32(_f32(float(item.y)) * _f32(1.0e-7))
    return mavlink2.MAVLink_mission_item_message(
        target_system,
        target_component,
        item.seq,
        item.frame,
        item.command,
        item.current,
        item.autocontinue,
        item.param1,
        item.param2,
        item.param3,
        item.param4,
        x,
        y,
        item.z,
        item.mission_type,
    )


def _text(severity: int, text: str) -> Any:
    return mavlink2.MAVLink_statustext_message(severity, text.encode()[:50], 0, 0)


def _store_params(item: _Item) -> tuple[float, float, float, float]:
    """The params as AP_Mission gives them back after storing them."""
    params = (item.param1, item.param2, item.param3, item.param4)
    command = item.command
    if command == _CMD_LOITER_UNLIM:
        radius = float(_c_cast(abs(item.param3), "u16"))
        return 0.0, 0.0, -radius if item.param3 < 0 else radius, 0.0
    if command == _CMD_LOITER_TURNS:
        turns = _c_cast(_c_min(255.0, item.param1), "u16")
        radius_m = abs(item.param3)
        scaled = not radius_m <= 255.0
        stored_radius = _c_cast(_c_min(255.0, radius_m * 0.1) if scaled else radius_m, "u8")
        radius = float(stored_radius) * (10.0 if scaled else 1.0)
        return (
            float(turns & 0xFF),
            0.0,
            -radius if item.param3 < 0 else radius,
            1.0 if item.param4 > 0 else 0.0,
        )
    if command == _CMD_LOITER_TIME:
        return (
            float(_c_cast(item.param1, "u16")),
            0.0,
            -1.0 if item.param3 < 0 else 1.0,
            1.0 if item.param4 > 0 else 0.0,
        )
    if command == _CMD_NAV_LAND:
        ccw = not math.isnan(item.param4) and item.param4 < 0
        return float(_c_cast(item.param1, "u16")), 0.0, 0.0, -1.0 if ccw else 1.0
    convs = _COMMANDS[command][0]
    out = []
    for value, conv in zip(params, convs, strict=True):
        if conv is None:
            out.append(0.0)
        elif conv == "f":
            out.append(_f32(value))
        elif conv == "p1":
            out.append(float(_c_cast(value, "u16")))
        else:
            out.append(float(_c_cast(value, conv)))
    return out[0], out[1], out[2], out[3]


def _to_storage(item: _Item) -> tuple[int, MissionItem | None]:
    """AP_Mission::mavlink_int_to_mission_cmd then mission_cmd_to_mavlink_int: the result code
    and the item as a download returns it (None unless accepted)."""
    nan_ok = _NAN_OK.get(item.command, ())
    for i, value in enumerate((item.param1, item.param2, item.param3, item.param4)):
        if math.isinf(value) or (math.isnan(value) and i not in nan_ok):
            return _INVALID_PARAM[i], None
    if item.command == 0:
        return _INVALID, None
    spec = _COMMANDS.get(item.command)
    if spec is None:
        return _UNSUPPORTED, None
    p1, p2, p3, p4 = _store_params(item)
    frame, x, y, z = 0, 0, 0, 0.0
    if spec[1]:
        if not _check_lat_e7(item.x):
            return _INVALID_X, None
        if not _check_lng_e7(item.y):
            return _INVALID_Y, None
        if math.isnan(item.z) or abs(item.z) >= LOCATION_ALT_MAX_M:
            return _INVALID_Z, None
        flags = _WAYPOINT_FRAMES.get(item.frame)
        if flags is None:
            return _UNSUPPORTED_FRAME, None
        relative, terrain = flags
        alt_cm = _c_cast(_f32(item.z * 100.0), "i32")
        x, y, z = item.x, item.y, _f32(alt_cm * _f32(0.01))
        frame = _FRAME_TERRAIN if terrain else _FRAME_RELATIVE if relative else _FRAME_GLOBAL
    stored = MissionItem(
        seq=item.seq,
        frame=frame,
        command=item.command,
        current=0,
        autocontinue=1,
        param1=p1,
        param2=p2,
        param3=p3,
        param4=p4,
        x=x,
        y=y,
        z=z,
        mission_type=MISSION,
    )
    return _ACCEPTED, stored


def _to_fence_item(item: _Item) -> tuple[int, _FenceItem | None]:
    """MissionItemProtocol_Fence::convert_MISSION_ITEM_INT_to_AC_PolyFenceItem."""
    if item.frame not in _FENCE_FRAMES:
        return _UNSUPPORTED_FRAME, None
    if not math.isfinite(item.param1):
        return _INVALID_PARAM[0], None
    kind = _FENCE_COMMANDS.get(item.command)
    if kind is None:
        return _UNSUPPORTED, None
    if kind in (_POLY_INCLUSION, _POLY_EXCLUSION):
        if not 0.0 <= item.param1 <= 255.0:
            return _INVALID_PARAM[0], None
        return _ACCEPTED, _FenceItem(kind, item.x, item.y, vertex_count=int(item.param1))
    if kind == _RETURN_POINT:
        return _ACCEPTED, _FenceItem(kind, item.x, item.y)
    return _ACCEPTED, _FenceItem(kind, item.x, item.y, radius=_f32(item.param1))


def _validate_fence(items: list[_FenceItem]) -> str | None:
    """AC_PolyFence_loader::validate_fence: the STATUSTEXT explaining why the items are no
    fence (all WARNING but "Incorrect item count", INFO), None when they are one."""
    expecting = 0
    expected_left = 0
    first_count = 0
    seen_return_point = False
    for item in items:
        if item.kind in (_POLY_INCLUSION, _POLY_EXCLUSION):
            if item.vertex_count < 3:
                return f"Invalid vertex count ({item.vertex_count})"
            if expected_left == 0:
                expected_left = first_count = item.vertex_count
                expecting = item.kind
            elif item.kind != expecting:
                return f"Received incorrect vertex type (want={expecting} got={item.kind})"
            elif item.vertex_count != first_count:
                return f"Unexpected vertex count want={first_count} got={item.vertex_count}"
            expected_left -= 1
        else:
            if expected_left:
                return f"Received incorrect type (want={expecting} got={item.kind})"
            if item.kind == _RETURN_POINT:
                if seen_return_point:
                    return "Multiple return points"
                seen_return_point = True
            elif not item.radius > _FLT_EPSILON:
                return "Non-positive circle radius"
        if not (_check_lat_e7(item.lat) and _check_lng_e7(item.lng)):
            return "Bad lat or lon"
    if expected_left:
        return "Incorrect item count"
    return None


def _fence_storage_bytes(items: list[_FenceItem]) -> int:
    """AC_PolyFence_loader::fence_storage_space_required."""
    size = 4
    i = 0
    while i < len(items):
        item = items[i]
        size += 1
        if item.kind in (_POLY_INCLUSION, _POLY_EXCLUSION):
            size += 1 + 8 * item.vertex_count
            i += item.vertex_count - 1
        elif item.kind == _RETURN_POINT:
            size += 8
        else:
            size += 12
        i += 1
    return size


class _Protocol(abc.ABC):
    """MissionItemProtocol: the upload state of one mission type, shared by all links."""

    mission_type = MISSION
    name = ""  # counter prefix
    timeout_text = ""

    def __init__(self, count: Callable[[str, int], None]) -> None:
        self._count = count
        self.receiving = False
        self.link: Hashable | None = None
        self.dest_sysid = 0
        self.dest_compid = 0
        self.request_i = 0
        self.request_last = 0
        self.timelast_receive_ms = 0
        self.timelast_request_ms = 0
        self.item_warning_sent = False
        self.request_warning_sent = False

    # ---- backend (MissionItemProtocol_Waypoints / _Fence) ----------------------------------

    @abc.abstractmethod
    def item_count(self) -> int: ...

    @abc.abstractmethod
    def max_items(self) -> int: ...

    @abc.abstractmethod
    def get_item(self, seq: int) -> tuple[int, MissionItem | None]: ...

    @abc.abstractmethod
    def truncate(self, count: int) -> None: ...

    @abc.abstractmethod
    def allocate_receive(self, count: int) -> None: ...

    @abc.abstractmethod
    def allocate_update(self) -> None: ...

    @abc.abstractmethod
    def free_upload(self) -> None: ...

    @abc.abstractmethod
    def store_item(self, item: _Item) -> int:
        """replace_item / append_item."""
        ...

    @abc.abstractmethod
    def complete(self, link: Hashable) -> tuple[int, list[Reply]]: ...

    @abc.abstractmethod
    def clear_all(self) -> bool: ...

    # ---- protocol --------------------------------------------------------------------------

    def ack(self, link: Hashable | None, sysid: int, compid: int, result: int) -> Reply:
        name = mavlink2.enums["MAV_MISSION_RESULT"][result].name.removeprefix("MAV_MISSION_")
        self._count(f"tx_MISSION_ACK_{name}", 1)
        return Reply(
            link, mavlink2.MAVLink_mission_ack_message(sysid, compid, result, self.mission_type)
        )

    def request(self, now_ms: int) -> Reply:
        """queued_request_send: the legacy MISSION_REQUEST for the next item."""
        self.timelast_request_ms = now_ms
        self._count("tx_MISSION_REQUEST", 1)
        return Reply(
            self.link,
            mavlink2.MAVLink_mission_request_message(
                self.dest_sysid, self.dest_compid, self.request_i, self.mission_type
            ),
        )

    def cancel_upload(self, link: Hashable, sysid: int, compid: int) -> list[Reply] | None:
        """None when no upload runs or the sender's own was cancelled; else the DENIED ack."""
        if self.receiving:
            if sysid != self.dest_sysid or compid != self.dest_compid:
                return [self.ack(link, sysid, compid, _DENIED)]
            self.free_upload()
            self.receiving = False
            self.link = None
        return None

    def init_send_requests(
        self, link: Hashable, sysid: int, compid: int, first: int, last: int, now_ms: int
    ) -> list[Reply]:
        self.timelast_receive_ms = now_ms
        self.receiving = True
        self.request_i = first
        self.request_last = last
        self.dest_sysid = sysid
        self.dest_compid = compid
        self.link = link
        self.item_warning_sent = False
        self.request_warning_sent = False
        self._count(f"{self.name}_upload_started", 1)
        return [self.request(now_ms)]

    def transfer_complete(self, link: Hashable, sysid: int, compid: int) -> list[Reply]:
        result, replies = self.complete(link)
        self.free_upload()
        self.receiving = False
        self.link = None
        self._count(f"{self.name}_upload_{'stored' if result == _ACCEPTED else 'failed'}", 1)
        return [*replies, self.ack(link, sysid, compid, result)]

    def handle_count(
        self, link: Hashable, sysid: int, compid: int, count: int, now_ms: int
    ) -> list[Reply]:
        denied = self.cancel_upload(link, sysid, compid)
        if denied is not None:
            return denied
        if count > self.max_items():
            return [
                self.ack(link, sysid, compid, _NO_SPACE),
                Reply(None, _text(_WARNING, f"Only {self.max_items()} items are supported")),
            ]
        self.allocate_receive(count)
        self.truncate(count)
        if count == 0:
            self.receiving = True
            self.link = link
            self.dest_sysid, self.dest_compid = sysid, compid
            self.timelast_receive_ms = now_ms
            return self.transfer_complete(link, sysid, compid)
        return self.init_send_requests(link, sysid, compid, 0, count - 1, now_ms)

    def handle_partial_list(
        self, link: Hashable, sysid: int, compid: int, start: int, end: int, now_ms: int
    ) -> list[Reply]:
        if self.receiving:
            return [self.ack(link, sysid, compid, _DENIED)]
        count = self.item_count()
        # (unsigned) casts in ArduPilot: a negative index is out of range.
        if start < 0 or end < 0 or start > count or end > count or end < start:
            return [
                Reply(None, _text(_WARNING, "Flight plan update rejected")),
                self.ack(link, sysid, compid, _ERROR),
            ]
        self.allocate_update()
        return self.init_send_requests(link, sysid, compid, start, end, now_ms)

    def handle_request_list(self, link: Hashable, sysid: int, compid: int) -> list[Reply]:
        if self.receiving:
            return [self.ack(link, sysid, compid, _DENIED)]
        self._count("tx_MISSION_COUNT", 1)
        return [
            Reply(
                link,
                mavlink2.MAVLink_mission_count_message(
                    sysid, compid, self.item_count(), self.mission_type
                ),
            )
        ]

    def handle_request_int(self, link: Hashable, sysid: int, compid: int, seq: int) -> list[Reply]:
        if self.receiving:
            return [self.ack(link, sysid, compid, _DENIED)]
        result, item = self.get_item(seq)
        if item is None:
            replies = []
            if result == _INVALID_SEQUENCE:
                # "try to educate the GCS on the actual size of the mission"
                replies = self.handle_request_list(link, sysid, compid)
            return [*replies, self.ack(link, sysid, compid, result)]
        self._count("tx_MISSION_ITEM_INT", 1)
        return [Reply(link, item.message(sysid, compid))]

    def handle_request(self, link: Hashable, sysid: int, compid: int, seq: int) -> list[Reply]:
        """Legacy MISSION_REQUEST, served even during an upload (ArduPilot checks no upload)."""
        result, item = self.get_item(seq)
        if item is None:
            return [self.ack(link, sysid, compid, result)]
        replies = []
        if not self.request_warning_sent:
            self.request_warning_sent = True
            replies.append(
                Reply(None, _text(_WARNING, "got MISSION_REQUEST; use MISSION_REQUEST_INT!"))
            )
        self._count("tx_MISSION_ITEM", 1)
        return [*replies, Reply(link, _float_message(item, sysid, compid))]

    def item_warning(self) -> list[Reply]:
        if self.item_warning_sent:
            return []
        self.item_warning_sent = True
        return [Reply(None, _text(_WARNING, "got MISSION_ITEM; GCS should send MISSION_ITEM_INT"))]

    def handle_item(self, sysid: int, compid: int, item: _Item, now_ms: int) -> list[Reply]:
        link = self.link
        if item.seq != self.request_i:
            return [self.ack(link, sysid, compid, _INVALID_SEQUENCE)]
        if sysid != self.dest_sysid or compid != self.dest_compid:
            return [self.ack(link, sysid, compid, _DENIED)]
        count = self.item_count()
        result = self.store_item(item) if item.seq <= count else _ERROR
        if result != _ACCEPTED:
            self.receiving = False
            self.link = None
            self.free_upload()
            self._count(f"{self.name}_upload_failed", 1)
            return [self.ack(link, sysid, compid, result)]
        self.timelast_receive_ms = now_ms
        self.request_i += 1
        if self.request_i > self.request_last:
            return self.transfer_complete(link, sysid, compid)
        return [self.request(now_ms)]

    def handle_clear_all(self, link: Hashable, sysid: int, compid: int) -> list[Reply]:
        denied = self.cancel_upload(link, sysid, compid)
        if denied is not None:
            return [*denied, self.ack(link, sysid, compid, _ERROR)]
        if not self.clear_all():
            return [self.ack(link, sysid, compid, _ERROR)]
        self._count(f"{self.name}_cleared", 1)
        return [self.ack(link, sysid, compid, _ACCEPTED)]

    def update(self, now_ms: int) -> list[Reply]:
        if not self.receiving:
            return []
        if now_ms - self.timelast_receive_ms > UPLOAD_TIMEOUT_MS:
            link = self.link
            self.receiving = False
            self.link = None
            self.free_upload()
            self._count(f"{self.name}_upload_timeout", 1)
            return [
                Reply(link, _text(_WARNING, self.timeout_text)),
                self.ack(link, self.dest_sysid, self.dest_compid, _CANCELLED),
            ]
        if now_ms - self.timelast_request_ms > REQUEST_RESEND_MS:
            return [self.request(now_ms)]
        return []

    def reboot(self) -> None:
        self.free_upload()
        self.receiving = False
        self.link = None


class _Waypoints(_Protocol):
    """MissionItemProtocol_Waypoints + AP_Mission: writes straight to storage."""

    mission_type = MISSION
    name = "mission"
    timeout_text = "Mission upload timeout"

    def __init__(self, count: Callable[[str, int], None], max_items: int) -> None:
        super().__init__(count)
        self._max = max_items
        # Storage slots: slot 0 is written by an upload but reads give home.
        self.slots: list[MissionItem] = []
        self.home = (0, 0, 0)  # lat, lon (1e-7 deg), alt (cm): AHRS home, zero until set
        self.current_nav_index = _INDEX_NONE

    def item_count(self) -> int:
        return len(self.slots)

    def max_items(self) -> int:
        return self._max

    def read(self, seq: int) -> MissionItem | None:
        """AP_Mission::read_cmd_from_storage + mission_cmd_to_mavlink_int + get_item."""
        if seq == 0:
            lat, lon, alt_cm = self.home
            item = MissionItem(
                seq=0,
                frame=_FRAME_GLOBAL,
                command=_CMD_NAV_WAYPOINT,
                current=0,
                autocontinue=1,
                param1=0.0,
                param2=0.0,
                param3=0.0,
                param4=0.0,
                x=lat,
                y=lon,
                z=_f32(alt_cm * _f32(0.01)),
                mission_type=MISSION,
            )
        elif seq < len(self.slots):
            item = replace(self.slots[seq], seq=seq)
        else:
            return None
        # ArduPilot compares the command id with the current item's index here.
        return replace(item, current=1 if item.command == self.current_nav_index else 0)

    def get_item(self, seq: int) -> tuple[int, MissionItem | None]:
        item = self.read(seq)
        return (_INVALID_SEQUENCE, None) if item is None else (_ACCEPTED, item)

    def truncate(self, count: int) -> None:
        del self.slots[count:]

    def allocate_receive(self, count: int) -> None:
        pass

    def allocate_update(self) -> None:
        pass

    def free_upload(self) -> None:
        pass

    def store_item(self, item: _Item) -> int:
        result, stored = _to_storage(item)
        if stored is None:
            return result
        if stored.command == _CMD_DO_JUMP:
            target = int(stored.param1)
            if target == 0 or (target >= self.item_count() and target > self.request_last):
                return _ERROR
        if item.seq < len(self.slots):
            self.slots[item.seq] = stored
        else:
            self.slots.append(stored)
        return _ACCEPTED

    def complete(self, link: Hashable) -> tuple[int, list[Reply]]:
        return _ACCEPTED, [Reply(link, _text(_INFO, "Flight plan received"))]

    def clear_all(self) -> bool:
        self.slots.clear()
        self.current_nav_index = _INDEX_NONE
        return True

    def set_current(self, seq: int) -> bool:
        """AP_Mission::set_current_cmd while the mission is not running (no AUTO here); a
        DO_JUMP is stepped over rather than followed."""
        total = len(self.slots)
        if seq >= total or total == 1:
            return False
        index = max(seq, 1)
        while index < total:
            command = self.slots[index].command
            if command <= _NAV_LAST or command == _CMD_NAV_SET_YAW_SPEED:
                self.current_nav_index = index
                return True
            index += 1
        self.current_nav_index = _INDEX_NONE
        return False


class _Fence(_Protocol):
    """MissionItemProtocol_Fence + AC_PolyFence_loader: collects, then writes the whole."""

    mission_type = FENCE
    name = "fence"
    timeout_text = "Fence upload timeout"

    def __init__(self, count: Callable[[str, int], None], storage_bytes: int) -> None:
        super().__init__(count)
        self._storage_bytes = storage_bytes
        self.stored: list[_FenceItem] = []
        self._new: list[_FenceItem | None] | None = None

    def item_count(self) -> int:
        if self.receiving and self._new is not None:
            return len(self._new)
        return len(self.stored)

    def max_items(self) -> int:
        return self._storage_bytes // 8

    def read(self, seq: int) -> MissionItem | None:
        """MissionItemProtocol_Fence::get_item_as_mission_item."""
        if not 0 <= seq < len(self.stored):
            return None
        item = self.stored[seq]
        if item.kind in (_POLY_INCLUSION, _POLY_EXCLUSION):
            param1 = float(item.vertex_count)
        elif item.kind == _RETURN_POINT:
            param1 = 0.0
        else:
            param1 = item.radius
        return MissionItem(
            seq=seq,
            frame=_FRAME_GLOBAL,
            command=_FENCE_TYPE_TO_COMMAND[item.kind],
            current=0,
            autocontinue=0,
            param1=param1,
            param2=0.0,
            param3=0.0,
            param4=0.0,
            x=item.lat,
            y=item.lng,
            z=0.0,
            mission_type=FENCE,
        )

    def get_item(self, seq: int) -> tuple[int, MissionItem | None]:
        item = self.read(seq)
        return (_INVALID_SEQUENCE, None) if item is None else (_ACCEPTED, item)

    def truncate(self, count: int) -> None:
        pass

    def allocate_receive(self, count: int) -> None:
        self._new = [None] * count

    def allocate_update(self) -> None:
        # The items not sent again keep their stored value.
        self._new = list(self.stored)

    def free_upload(self) -> None:
        self._new = None

    def store_item(self, item: _Item) -> int:
        if self._new is None:
            return _ERROR
        if item.seq >= len(self._new):
            return _INVALID_SEQUENCE
        result, fence_item = _to_fence_item(item)
        if fence_item is None:
            return result
        self._new[item.seq] = fence_item
        return _ACCEPTED

    def complete(self, link: Hashable) -> tuple[int, list[Reply]]:
        new = [item for item in self._new or [] if item is not None]
        if len(new) != len(self._new or []):
            return _ERROR, []
        reason = _validate_fence(new)
        if reason is not None:
            severity = _INFO if reason == "Incorrect item count" else _WARNING
            return _ERROR, [
                Reply(None, _text(severity, reason)),
                Reply(None, _text(_WARNING, "Fence validation failed")),
            ]
        if _fence_storage_bytes(new) > self._storage_bytes:
            return _ERROR, [Reply(None, _text(_WARNING, "Fence exceeds storage size"))]
        self.stored = new
        return _ACCEPTED, []

    def clear_all(self) -> bool:
        self.stored = []
        return True


class MissionStore:
    """Rover's mission and fence protocol and storage. :meth:`handle` a decoded MISSION_*
    message, :meth:`update` every tick for re-requests and timeouts; both return
    :class:`Reply` lists. Time is passed in, in seconds."""

    def __init__(
        self,
        count: Callable[[str, int], None] | None = None,
        max_mission_items: int = PIXHAWK_MISSION_ITEMS,
        fence_storage_bytes: int = PIXHAWK_FENCE_BYTES,
    ) -> None:
        self._count = count or (lambda _key, _n: None)
        self._waypoints = _Waypoints(self._count, max_mission_items)
        self._fence = _Fence(self._count, fence_storage_bytes)
        self._protocols: dict[int, _Protocol] = {MISSION: self._waypoints, FENCE: self._fence}
        self._home_set = False

    # ---- state -----------------------------------------------------------------------------

    @property
    def mission_items(self) -> tuple[MissionItem, ...]:
        """The mission as a download returns it now: item 0 is home (nothing when no mission
        is stored, as MISSION_COUNT then says 0)."""
        waypoints = self._waypoints
        count = waypoints.item_count()
        return tuple(item for seq in range(count) if (item := waypoints.read(seq)))

    @property
    def fence_items(self) -> tuple[MissionItem, ...]:
        """The stored fence as a download returns it."""
        fence = self._fence
        return tuple(item for seq in range(len(fence.stored)) if (item := fence.read(seq)))

    def uploading(self, mission_type: int) -> bool:
        protocol = self._protocols.get(mission_type)
        return protocol is not None and protocol.receiving

    def set_home(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        """The AHRS home: item 0 of the mission. Ignores non-finite values."""
        if not all(math.isfinite(v) for v in (lat_deg, lon_deg, alt_m)):
            return
        if not (abs(lat_deg) <= 90.0 and abs(lon_deg) <= 180.0):
            return
        alt_cm = _c_cast(alt_m * 100.0, "i32")
        self._waypoints.home = (round(lat_deg * 1e7), round(lon_deg * 1e7), alt_cm)
        self._home_set = True

    def observe_fix(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        """A 3D fix: home is set at the first one after boot."""
        if not self._home_set:
            self.set_home(lat_deg, lon_deg, alt_m)

    def reboot(self) -> None:
        """Power-cycle: uploads in progress and home are lost, storage is kept."""
        for protocol in self._protocols.values():
            protocol.reboot()
        self._waypoints.home = (0, 0, 0)
        self._waypoints.current_nav_index = _INDEX_NONE
        self._home_set = False

    def mission_current(self, mode_requires_mission: bool = False) -> Any:
        """GCS_MAVLINK::send_mission_current for Rover (mission never running here)."""
        waypoints = self._waypoints
        total = waypoints.item_count()
        index = waypoints.current_nav_index
        state = (
            mavlink2.MISSION_STATE_NOT_STARTED if total > 1 else mavlink2.MISSION_STATE_NO_MISSION
        )
        return mavlink2.MAVLink_mission_current_message(
            0 if index == _INDEX_NONE else index,
            max(0, total - 1),
            state,
            1 if mode_requires_mission else 0,
        )

    # ---- input -----------------------------------------------------------------------------

    def handle(self, msg: Any, now_s: float, link: Hashable = 0) -> list[Reply]:
        """The replies to one decoded MISSION_* message from ``link``. Never raises."""
        try:
            return self._handle(msg, _ms(now_s), link)
        except Exception:
            self._count("mission_internal_error", 1)
            return []

    def update(self, now_s: float) -> list[Reply]:
        """Re-requests and timeouts due at ``now_s``. Never raises."""
        try:
            now_ms = _ms(now_s)
            return [reply for p in self._protocols.values() for reply in p.update(now_ms)]
        except Exception:
            self._count("mission_internal_error", 1)
            return []

    def _handle(self, msg: Any, now_ms: int, link: Hashable) -> list[Reply]:
        mtype = msg.get_type()
        sysid, compid = int(msg.get_srcSystem()), int(msg.get_srcComponent())
        if mtype in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            return self._handle_item(msg, mtype, sysid, compid, now_ms, link)
        if mtype == "MISSION_SET_CURRENT":
            if not self._waypoints.set_current(int(msg.seq)):
                return []
            current = self.mission_current()
            current.seq = int(msg.seq)
            self._count("tx_MISSION_CURRENT", 1)
            return [Reply(link, current)]
        if mtype == "MISSION_ACK":
            return []  # "not used"
        mission_type = int(getattr(msg, "mission_type", 0))
        protocol = self._protocols.get(mission_type)
        if protocol is None:
            if mtype in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
                return []
            self._count("tx_MISSION_ACK_UNSUPPORTED", 1)
            ack = mavlink2.MAVLink_mission_ack_message(
                sysid, compid, _UNSUPPORTED, mission_type & 0xFF
            )
            return [Reply(link, ack)]
        if mtype == "MISSION_COUNT":
            return protocol.handle_count(link, sysid, compid, int(msg.count), now_ms)
        if mtype == "MISSION_REQUEST_LIST":
            return protocol.handle_request_list(link, sysid, compid)
        if mtype == "MISSION_REQUEST_INT":
            return protocol.handle_request_int(link, sysid, compid, int(msg.seq))
        if mtype == "MISSION_REQUEST":
            return protocol.handle_request(link, sysid, compid, int(msg.seq))
        if mtype == "MISSION_CLEAR_ALL":
            return protocol.handle_clear_all(link, sysid, compid)
        if mtype == "MISSION_WRITE_PARTIAL_LIST":
            start, end = int(msg.start_index), int(msg.end_index)
            return protocol.handle_partial_list(link, sysid, compid, start, end, now_ms)
        return []

    def _handle_item(
        self, msg: Any, mtype: str, sysid: int, compid: int, now_ms: int, link: Hashable
    ) -> list[Reply]:
        warn = mtype == "MISSION_ITEM"
        if warn:
            result, item = _item_from_float(msg)
            if item is None:
                return [self._bare_ack(link, sysid, compid, result, int(msg.mission_type))]
        else:
            item = _item_from_int(msg)
        if item.mission_type == MISSION and item.current in (2, 3):
            # A guided-mode target (2) or an altitude change (3), never stored.
            result, _ = _to_storage(item)
            if result == _ACCEPTED and item.current == 2:
                result = _ERROR  # handle_guided_request: not in GUIDED
            return [self._waypoints.ack(link, sysid, compid, result)]
        protocol = self._protocols.get(item.mission_type)
        if protocol is None:
            return [self._bare_ack(link, sysid, compid, _UNSUPPORTED, item.mission_type)]
        replies = protocol.item_warning() if warn else []
        if not protocol.receiving:
            return [*replies, protocol.ack(link, sysid, compid, _ERROR)]
        return [*replies, *protocol.handle_item(sysid, compid, item, now_ms)]

    def _bare_ack(
        self, link: Hashable, sysid: int, compid: int, result: int, mission_type: int
    ) -> Reply:
        name = mavlink2.enums["MAV_MISSION_RESULT"][result].name.removeprefix("MAV_MISSION_")
        self._count(f"tx_MISSION_ACK_{name}", 1)
        return Reply(
            link, mavlink2.MAVLink_mission_ack_message(sysid, compid, result, mission_type)
        )


def _ms(now_s: float) -> int:
    """AP_HAL::millis from the caller's time."""
    return int(now_s * 1000.0) if math.isfinite(now_s) else 0
