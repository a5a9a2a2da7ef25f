"""Decoding flight-controller telemetry into the typed values of `onboard.core.telemetry`.

:func:`decode` is pure: a pymavlink message object in, a typed message (or None) out. Each
plausibility rule is stated where it is applied; a message that fails one is dropped, not
clamped, because a corrupted value that passed the CRC is still not a measurement.

Imports no pymavlink (``decode`` reads the message's attributes only), so code that consumes
telemetry, and its tests, need not have it; tests/test_fc_session.py checks the MAVLink
numbers written out here against the dialect.
"""

from __future__ import annotations

import math
from typing import Any

from onboard.core.operator import OperatorCommand
from onboard.core.telemetry import (
    Attitude,
    CommandAck,
    GlobalPosition,
    GpsRaw,
    Heartbeat,
    ServoOutput,
    StatusText,
    SysStatus,
    Telemetry,
)

__all__ = [
    "DECODED_TYPES",
    "Attitude",
    "CommandAck",
    "GlobalPosition",
    "GpsRaw",
    "Heartbeat",
    "ServoOutput",
    "StatusText",
    "SysStatus",
    "Telemetry",
    "decode",
]

UINT16_MAX = 65535

# ---- plausibility limits (each rule documented where it is applied) ------------------------
MAX_SPEED_MPS = 100.0  # no surface vessel of ours; int16 cm/s would allow 327 m/s of garbage
MAX_RATE_RAD_S = 35.0  # 2000 deg/s, the largest gyro range on Pixhawk-class boards
MAX_ANGLE_RAD = math.pi + 1e-3  # ATTITUDE angles are -pi..pi; a little slack for float32
MAX_ALT_M = 10_000.0  # |altitude| beyond this is not a boat


DECODED_TYPES = frozenset(
    {
        "HEARTBEAT",
        "GLOBAL_POSITION_INT",
        "ATTITUDE",
        "GPS_RAW_INT",
        "SERVO_OUTPUT_RAW",
        "SYS_STATUS",
        "COMMAND_ACK",
        "STATUSTEXT",
    }
)


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def _lat_lon_ok(lat_deg: float, lon_deg: float) -> bool:
    # Rule: WGS-84 ranges.
    return abs(lat_deg) <= 90.0 and abs(lon_deg) <= 180.0


def _cdeg_to_rad(cdeg: int) -> float | None:
    # Rule: UINT16_MAX means unknown; anything else beyond 359.99 deg is not a heading.
    if cdeg == UINT16_MAX or not 0 <= cdeg < 36000:
        return None
    return math.radians(cdeg / 100.0)


def decode_operator_command(msg: Any, t_rx_s: float) -> OperatorCommand | None:
    """A COMMAND_LONG or COMMAND_INT as an operator command (a COMMAND_INT's x and y as
    their integers), or None when malformed. Never raises."""
    try:
        mtype = msg.get_type()
        if mtype == "COMMAND_LONG":
            params = tuple(float(getattr(msg, f"param{k}")) for k in range(1, 8))
        elif mtype == "COMMAND_INT":
            params = (
                *(float(getattr(msg, f"param{k}")) for k in range(1, 5)),
                float(msg.x),
                float(msg.y),
                float(msg.z),
            )
        else:
            return None
        return OperatorCommand(
            t_rx_s, msg.get_srcSystem(), msg.get_srcComponent(), int(msg.command),
            params,  # type: ignore[arg-type]
        )  # fmt: skip
    except (AttributeError, TypeError, ValueError):
        return None


def decode(msg: Any, t_rx_s: float) -> Telemetry | None:
    """Typed, SI-unit copy of a pymavlink message, or None when it is not one we decode or
    fails a plausibility rule. Pure; never raises on a message object of the right type."""
    try:
        mtype = msg.get_type()
        if mtype == "HEARTBEAT":
            return Heartbeat(
                t_rx_s,
                msg.get_srcSystem(),
                msg.get_srcComponent(),
                msg.type,
                msg.autopilot,
                msg.base_mode,
                msg.custom_mode,
                msg.system_status,
            )
        if mtype == "GLOBAL_POSITION_INT":
            return _decode_global_position(msg, t_rx_s)
        if mtype == "ATTITUDE":
            return _decode_attitude(msg, t_rx_s)
        if mtype == "GPS_RAW_INT":
            return _decode_gps_raw(msg, t_rx_s)
        if mtype == "SERVO_OUTPUT_RAW":
            servo = tuple(int(getattr(msg, f"servo{k}_raw", 0) or 0) for k in range(1, 17))
            return ServoOutput(t_rx_s, servo)
        if mtype == "SYS_STATUS":
            return _decode_sys_status(msg, t_rx_s)
        if mtype == "COMMAND_ACK":
            return CommandAck(
                t_rx_s,
                msg.command,
                msg.result,
                getattr(msg, "target_system", 0),
                getattr(msg, "target_component", 0),
            )
        if mtype == "STATUSTEXT":
            text = msg.text
            if isinstance(text, bytes):
                text = text.decode("ascii", "replace")
            return StatusText(t_rx_s, msg.severity, str(text).rstrip("\x00"))
    except (AttributeError, TypeError, ValueError):
        return None
    return None


def _decode_global_position(msg: Any, t_rx_s: float) -> GlobalPosition | None:
    lat_deg, lon_deg = msg.lat * 1e-7, msg.lon * 1e-7
    if not _lat_lon_ok(lat_deg, lon_deg):
        return None
    # Rule: ArduPilot sends 0/0 before it has a position (and a NaN cast to int gives 0).
    if msg.lat == 0 and msg.lon == 0:
        return None
    vn, ve, vd = msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01
    # Rule: speeds beyond MAX_SPEED_MPS are corruption or a saturated cast, not a boat.
    if math.hypot(vn, ve, vd) > MAX_SPEED_MPS:
        return None
    alt_m = msg.alt * 1e-3
    if abs(alt_m) > MAX_ALT_M:
        return None
    return GlobalPosition(
        t_rx_s, msg.time_boot_ms, lat_deg, lon_deg, alt_m, vn, ve, vd, _cdeg_to_rad(msg.hdg)
    )


def _decode_attitude(msg: Any, t_rx_s: float) -> Attitude | None:
    angles = (msg.roll, msg.pitch, msg.yaw)
    rates = (msg.rollspeed, msg.pitchspeed, msg.yawspeed)
    # Rule: floats must be finite (a broken AHRS sends NaN).
    if not _finite(*angles, *rates):
        return None
    # Rule: angles are -pi..pi; rates within the gyro range.
    if any(abs(a) > MAX_ANGLE_RAD for a in angles) or any(abs(r) > MAX_RATE_RAD_S for r in rates):
        return None
    return Attitude(t_rx_s, msg.time_boot_ms, msg.roll, msg.pitch, msg.yaw, msg.yawspeed)


def _decode_gps_raw(msg: Any, t_rx_s: float) -> GpsRaw | None:
    lat_deg, lon_deg = msg.lat * 1e-7, msg.lon * 1e-7
    if not _lat_lon_ok(lat_deg, lon_deg):
        return None
    vel = None if msg.vel == UINT16_MAX else msg.vel * 0.01  # Rule: UINT16_MAX = unknown
    if vel is not None and vel > MAX_SPEED_MPS:
        return None
    hdop = None if msg.eph == UINT16_MAX else msg.eph * 0.01
    h_acc_mm = getattr(msg, "h_acc", 0)
    h_acc_m = h_acc_mm * 1e-3 if h_acc_mm else None  # Rule: 0 = not reported
    return GpsRaw(
        t_rx_s,
        msg.time_usec,
        msg.fix_type,
        msg.satellites_visible,
        hdop,
        h_acc_m,
        vel,
        _cdeg_to_rad(msg.cog),
        lat_deg,
        lon_deg,
    )


def _decode_sys_status(msg: Any, t_rx_s: float) -> SysStatus:
    # Rules: UINT16_MAX voltage and -1 current/remaining mean "not sent".
    voltage = None if msg.voltage_battery == UINT16_MAX else msg.voltage_battery * 1e-3
    current = None if msg.current_battery == -1 else msg.current_battery * 0.01
    remaining = None if msg.battery_remaining < 0 else msg.battery_remaining * 0.01
    return SysStatus(
        t_rx_s,
        msg.onboard_control_sensors_present,
        msg.onboard_control_sensors_enabled,
        msg.onboard_control_sensors_health,
        msg.load * 1e-3,
        voltage,
        current,
        remaining,
        msg.errors_comm,
    )
