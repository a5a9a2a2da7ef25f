"""What the flight controller tells the tick: typed telemetry, frozen, in SI units.

The MAVLink adapter (`onboard.io.fc_messages.decode`) makes these from pymavlink messages and
drops any that fail a plausibility rule; the core consumes them and never sees pymavlink.
"""

from __future__ import annotations

from dataclasses import dataclass

MAV_MODE_FLAG_SAFETY_ARMED = 128  # MAV_MODE_FLAG (MAVLink common.xml)
# Rover's mode numbers (Rover/mode.h): MANUAL passes our overrides to the thrusters.
ROVER_MODE_MANUAL = 0
ROVER_MODE_HOLD = 4
ROVER_MODE_NAMES = {
    0: "MANUAL", 1: "ACRO", 3: "STEERING", 4: "HOLD", 5: "LOITER", 6: "FOLLOW", 7: "SIMPLE",
    8: "DOCK", 9: "CIRCLE", 10: "AUTO", 11: "RTL", 12: "SMART_RTL", 15: "GUIDED",
    16: "INITIALISING",
}  # fmt: skip


def rover_mode_name(custom_mode: int) -> str:
    """Rover's name for a mode number, as a ground station shows it (`mode 42` if unknown)."""
    return ROVER_MODE_NAMES.get(custom_mode, f"mode {custom_mode}")


@dataclass(frozen=True)
class Heartbeat:
    """The flight controller's HEARTBEAT; custom_mode is Rover's mode number (Rover/mode.h)."""

    t_rx_s: float
    sysid: int
    compid: int
    type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)


@dataclass(frozen=True)
class GlobalPosition:
    t_rx_s: float
    time_boot_ms: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    vn_mps: float
    ve_mps: float
    vd_mps: float
    hdg_rad: float | None  # [0, 2 pi), clockwise from north; None if the FC does not know


@dataclass(frozen=True)
class Attitude:
    t_rx_s: float
    time_boot_ms: int
    roll: float  # rad
    pitch: float  # rad
    yaw_rad: float  # -pi..pi, clockwise from north
    yawspeed_rad_s: float


@dataclass(frozen=True)
class GpsRaw:
    t_rx_s: float
    time_usec: int
    fix_type: int  # GPS_FIX_TYPE; position is meaningless below 2 (2D fix)
    satellites_visible: int  # 255 if unknown
    hdop: float | None  # GPS_RAW_INT.eph is HDOP * 100 (unitless), not metres
    h_acc_m: float | None  # horizontal position uncertainty, None when not reported (0)
    vel_mps: float | None
    cog_rad: float | None  # [0, 2 pi)
    lat_deg: float
    lon_deg: float


@dataclass(frozen=True)
class ServoOutput:
    t_rx_s: float
    servo_us: tuple[int, ...]  # SERVO1..SERVO16


@dataclass(frozen=True)
class SysStatus:
    t_rx_s: float
    sensors_present: int
    sensors_enabled: int
    sensors_health: int
    load_frac: float  # main loop load, 0..1
    battery_voltage_v: float | None
    battery_current_a: float | None
    battery_remaining_frac: float | None
    errors_comm: int


@dataclass(frozen=True)
class CommandAck:
    t_rx_s: float
    command: int
    result: int
    target_system: int
    target_component: int


@dataclass(frozen=True)
class StatusText:
    t_rx_s: float
    severity: int
    text: str


Telemetry = (
    Heartbeat
    | GlobalPosition
    | Attitude
    | GpsRaw
    | ServoOutput
    | SysStatus
    | CommandAck
    | StatusText
)
