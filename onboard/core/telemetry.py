"""What the flight controller tells the tick: typed telemetry, no pymavlink objects.

Temporarily re-exported from the MAVLink adapter while it is split.
"""

from __future__ import annotations

from onboard.io.mavlink_link import (
    ROVER_MODE_HOLD,
    ROVER_MODE_MANUAL,
    Attitude,
    GlobalPosition,
    GpsRaw,
    StatusText,
    Telemetry,
)

__all__ = [
    "ROVER_MODE_HOLD",
    "ROVER_MODE_MANUAL",
    "Attitude",
    "GlobalPosition",
    "GpsRaw",
    "StatusText",
    "Telemetry",
]
