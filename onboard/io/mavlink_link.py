"""Flight-controller adapter: MAVLink bytes <-> typed telemetry and stick commands.

The protocol logic is sans-I/O where it can be: :func:`decode` is a pure function from a
pymavlink message to a typed, SI-unit, validated message; the command encoders are pure too.
:class:`FlightControllerLink` is the thin shell around ``mavutil.mavlink_connection`` (serial
via pyserial, ``udpin:``/``udpout:``/``tcp:`` URLs), fed the time by its caller.

pymavlink facts this relies on (2.4.50, read in ``mavutil.py``):

* ``mavfile`` starts with the MAVLink 1 "all" dialect and switches the *process-wide* dialect to
  MAVLink 2 (``os.environ["MAVLINK20"]``) on the first 0xFD byte it reads. We instead give the
  connection its own MAVLink 2 ``ardupilotmega`` parser/encoder, as ``auto_mavlink_version``
  itself does, so we always speak MAVLink 2 and touch no global state.
* ``recv_match(blocking=False)`` returns None when no complete message is buffered; the robust
  parser returns ``BAD_DATA`` for garbage and ``UNKNOWN_<id>`` for ids outside the dialect.
* ``setup_logfile`` writes only *received* messages, stamped with ``time.time()``; so the tlog
  here is our own writer, same format (8-byte big-endian microseconds, low 2 bits cleared for
  the link id, then the raw packet), both directions.
* ``mavserial.write`` is a blocking pyserial write, and with ``write_timeout=0`` it spins on
  EAGAIN; a blocked write would stall the control loop. So serial writes go straight to the
  non-blocking fd through a small frame-aligned backlog that drops, counted, when full.

ArduPilot facts (Rover, master, read in GCS_Common.cpp and Rover/*.cpp):

* RC_CHANNELS_OVERRIDE and MANUAL_CONTROL are honoured only from ``MAV_GCS_SYSID``
  (``SYSID_MYGCS``); ch1-8: UINT16_MAX = ignore, 0 = release to RC; ch9-18: 0 / UINT16_MAX =
  ignore. MANUAL_CONTROL for Rover: steering = **y**, throttle = **z** (not x/r), each turned
  into an RC override ``radio_min + (radio_max - radio_min) * (v + 1000) / 2000``; its
  ``target`` must be the vehicle's system id.
* With ``PILOT_STEER_TYPE=0`` (default) Rover negates steering while the integer throttle
  control_in is negative. ``send_command`` compensates on exactly that integer reading, so the
  yaw moment keeps the sign the controller asked for. Set
  ``fc_reverses_steering_when_reversing=False`` when the vehicle has ``PILOT_STEER_TYPE=3``.
* MAV_CMD_SET_MESSAGE_INTERVAL replies with one COMMAND_ACK (no message id in it), DENIED
  above 80 % of SCHED_LOOP_RATE (40 Hz at Rover's 50 Hz). Requests therefore go one at a time
  and are retried until acknowledged.
"""

from __future__ import annotations

import math
import os
import struct
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, BinaryIO, Literal

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from onboard.core.thrusters import PwmChannel, normalised_to_pwm
from onboard.io.mavframes import FrameScanner

UINT16_MAX = 65535
INT16_MAX = 32767

# ---- plausibility limits (each rule documented where it is applied) ------------------------
MAX_SPEED_MPS = 100.0  # no surface vessel of ours; int16 cm/s would allow 327 m/s of garbage
MAX_RATE_RAD_S = 35.0  # 2000 deg/s, the largest gyro range on Pixhawk-class boards
MAX_ANGLE_RAD = math.pi + 1e-3  # ATTITUDE angles are -pi..pi; a little slack for float32
MAX_ALT_M = 10_000.0  # |altitude| beyond this is not a boat

STANDARD_BAUDS = (
    9600,
    19200,
    38400,
    57600,
    115200,
    230400,
    460800,
    500000,
    921600,
    1000000,
    1500000,
    2000000,
)
TELEMETRY_MESSAGE_IDS: Mapping[str, int] = MappingProxyType(
    {
        "GLOBAL_POSITION_INT": mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        "ATTITUDE": mavlink2.MAVLINK_MSG_ID_ATTITUDE,
        "GPS_RAW_INT": mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT,
        "SYS_STATUS": mavlink2.MAVLINK_MSG_ID_SYS_STATUS,
        "SERVO_OUTPUT_RAW": mavlink2.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
        "HEARTBEAT": mavlink2.MAVLINK_MSG_ID_HEARTBEAT,
    }
)
MAX_TELEMETRY_RATE_HZ = 40.0  # Rover refuses faster at its default 50 Hz loop
STATUSTEXT_MAX_CHUNKS = 4  # 200 characters; more is a log line, not a status


def _default_rates() -> Mapping[str, float]:
    return MappingProxyType(
        {
            "GLOBAL_POSITION_INT": 10.0,
            # Twice the 20 Hz loop: one lost frame still leaves a gyro sample in the tick. At
            # 20 Hz a lossy link (1 % byte errors lose a third of these 40-byte frames) left
            # gyro gaps the yaw-unstable hull turned into heading oscillations (README).
            "ATTITUDE": 40.0,
            "GPS_RAW_INT": 5.0,
            "SYS_STATUS": 1.0,
            "SERVO_OUTPUT_RAW": 2.0,
        }
    )


# ---- typed telemetry ------------------------------------------------------------------------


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
        return bool(self.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)


# Rover mode numbers (Rover/mode.h).
ROVER_MODE_MANUAL = 0
ROVER_MODE_HOLD = 4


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


# ---- configuration --------------------------------------------------------------------------


@dataclass(frozen=True)
class LinkConfig:
    device: str  # /dev/ttyACM0, a pty symlink, or udpin:0.0.0.0:14550 / udpout:h:p / tcp:h:p
    baud: int = 115200
    source_system: int = 255  # our system id: must equal the FC's MAV_GCS_SYSID (SYSID_MYGCS)
    source_component: int = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER
    target_system: int = 1
    target_component: int = mavlink2.MAV_COMP_ID_AUTOPILOT1
    command: Literal["rc_override", "manual_control"] = "rc_override"
    command_rate_hz: float = (
        10.0  # the service's send_command rate; Rover's RC_OVERRIDE_TIME is 3 s
    )
    # Ten 1 Hz heartbeat periods: lost heartbeats on a lossy link must not look like a dead FC.
    # With 1 % byte errors a 21-byte HEARTBEAT is lost 19 % of the time, and five in a row (the
    # old 5 s) happened in about one 300 s run in ten (measured: hil-straight fault-corrupt-bytes).
    # Silence of the whole link (FailsafeConfig.link_timeout_s, 1 s) is the fast detector.
    heartbeat_timeout_s: float = 10.0
    # Each command frame is sent this many times: on a lossy radio or UART a lost override
    # leaves the previous thrust applied for a whole period, and the controller's model of the
    # applied thrust (estimator, thrust-lag extension) goes wrong by it. 2 x 32 bytes at 20 Hz.
    command_copies: int = 2
    telemetry_rates_hz: Mapping[str, float] = field(default_factory=_default_rates)
    steering_channel: PwmChannel = field(default_factory=PwmChannel)  # RC1
    throttle_channel: PwmChannel = field(default_factory=PwmChannel)  # RC3
    fc_reverses_steering_when_reversing: bool = True  # PILOT_STEER_TYPE = 0 on the FC
    rate_request_retry_s: float = 0.5
    # Rover enters HOLD on a GCS failsafe (our heartbeat stopped: we died or the link did) and
    # stays there. When HOLD began while we were not in control, ask for MANUAL back; a HOLD an
    # operator chose while we were in control is respected (README "Flight-controller modes").
    resume_manual_from_hold: bool = True
    max_messages_per_poll: int = 1000
    reconnect_interval_s: float = 1.0
    tx_backlog_max_bytes: int = 4096

    def __post_init__(self) -> None:
        def fail(key: str, reason: str) -> None:
            raise ValueError(f"{key}: {reason}")

        if not self.device:
            fail("device", "must not be empty")
        if self.baud not in STANDARD_BAUDS:
            fail("baud", f"{self.baud} is not a standard rate {STANDARD_BAUDS}")
        for key in ("source_system", "target_system"):
            if not 1 <= getattr(self, key) <= 255:
                fail(key, f"must be in 1..255, got {getattr(self, key)}")
        for key in ("source_component", "target_component"):
            if not 0 <= getattr(self, key) <= 255:
                fail(key, f"must be in 0..255, got {getattr(self, key)}")
        if self.command not in ("rc_override", "manual_control"):
            fail("command", f"must be 'rc_override' or 'manual_control', got {self.command!r}")
        if not 10.0 <= self.command_rate_hz <= 20.0:
            fail("command_rate_hz", f"must be in [10, 20], got {self.command_rate_hz}")
        for key in ("heartbeat_timeout_s", "rate_request_retry_s", "reconnect_interval_s"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0.0):
                fail(key, f"must be finite and > 0, got {value}")
        for name, hz in self.telemetry_rates_hz.items():
            if name not in TELEMETRY_MESSAGE_IDS:
                fail("telemetry_rates_hz", f"unknown message {name!r}")
            if not (math.isfinite(hz) and 0.0 < hz <= MAX_TELEMETRY_RATE_HZ):
                fail("telemetry_rates_hz", f"{name}={hz} Hz outside (0, {MAX_TELEMETRY_RATE_HZ}]")
        if not 1 <= self.command_copies <= 3:
            fail("command_copies", f"must be 1, 2 or 3, got {self.command_copies}")
        if self.max_messages_per_poll < 1 or self.tx_backlog_max_bytes < 300:
            fail("max_messages_per_poll", "and tx_backlog_max_bytes (>= 300) must be positive")


# ---- command encoding (pure) ----------------------------------------------------------------


def _trunc_div(a: int, b: int) -> int:
    q = abs(a) // abs(b)
    return q if (a >= 0) == (b > 0) else -q


def fc_control_in(ch: PwmChannel, pwm: int, high_in: int) -> int:
    """The integer control_in ArduPilot reads from a PWM (RC_Channel::pwm_to_angle_dz_trim)."""
    r_in = min(max(pwm, ch.min_us), ch.max_us)
    trim_high = ch.trim_us + ch.dead_zone_us
    trim_low = ch.trim_us - ch.dead_zone_us
    sign = -1 if ch.reversed else 1
    if r_in > trim_high:
        return sign * _trunc_div(high_in * (r_in - trim_high), ch.max_us - trim_high)
    if r_in < trim_low:
        return sign * _trunc_div(high_in * (r_in - trim_low), trim_low - ch.min_us)
    return 0


def pwm_to_manual_control_axis(ch: PwmChannel, pwm: int) -> int:
    """MANUAL_CONTROL axis value whose RC override (GCS_MAVLINK::manual_override, truncating)
    is exactly ``pwm``."""
    span = ch.max_us - ch.min_us
    value = -_trunc_div(-(pwm - ch.min_us) * 2000, span) - 1000  # ceiling division
    return max(-1000, min(1000, value))


def manual_control_axis_to_pwm(ch: PwmChannel, value: int) -> int:
    return ch.min_us + _trunc_div((ch.max_us - ch.min_us) * (value + 1000), 2000)


@dataclass(frozen=True)
class StickCommand:
    """What one ``send_command`` put on the wire."""

    steering_pwm_us: int
    throttle_pwm_us: int
    steering_flipped: bool  # pre-compensated for PILOT_STEER_TYPE = 0


def encode_sticks(cfg: LinkConfig, throttle: float, steering: float) -> StickCommand:
    """PWM for the mixer-level (throttle, steering) in [-1, 1]; non-finite counts as 0."""
    throttle = throttle if math.isfinite(throttle) else 0.0
    steering = steering if math.isfinite(steering) else 0.0
    thr_pwm = normalised_to_pwm(cfg.throttle_channel, throttle)
    if cfg.command == "manual_control":
        # The FC rebuilds the PWM from the axis value; decide on what it will see.
        axis = pwm_to_manual_control_axis(cfg.throttle_channel, thr_pwm)
        thr_pwm = manual_control_axis_to_pwm(cfg.throttle_channel, axis)
    flipped = (
        cfg.fc_reverses_steering_when_reversing
        and fc_control_in(cfg.throttle_channel, thr_pwm, 100) < 0
    )
    steer_pwm = normalised_to_pwm(cfg.steering_channel, -steering if flipped else steering)
    return StickCommand(steer_pwm, thr_pwm, flipped)


def statustext_chunks(text: str) -> list[bytes]:
    """50-byte STATUSTEXT pieces (MAVLink 2 chunking); a final empty chunk terminates a text
    whose last piece is full. At most STATUSTEXT_MAX_CHUNKS pieces."""
    raw = text.encode("ascii", "replace")[: 50 * STATUSTEXT_MAX_CHUNKS]
    chunks = [raw[k : k + 50] for k in range(0, len(raw), 50)] or [b""]
    if len(chunks) > 1 and len(chunks[-1]) == 50 and len(chunks) < STATUSTEXT_MAX_CHUNKS:
        chunks.append(b"")
    return chunks


# ---- the link -------------------------------------------------------------------------------


class _TxSink:
    """pymavlink writes each packed frame here; we log it and send it without blocking."""

    def __init__(self, link: FlightControllerLink) -> None:
        self._link = link

    def write(self, buf: bytes) -> None:
        self._link._transmit(bytes(buf))


class _TlogWriter:
    """Standard .tlog: per packet an 8-byte big-endian microsecond timestamp, then the bytes."""

    def __init__(self, path: str, clock_s: Callable[[], float]) -> None:
        self._file: BinaryIO = open(path, "wb")  # noqa: SIM115 - closed by close()
        self._clock_s = clock_s
        self._last_flush_s = clock_s()
        self._dirty = False

    def write(self, packet: bytes) -> None:
        usec = int(self._clock_s() * 1e6) & ~3  # low bits: link id, as mavutil writes it
        self._file.write(struct.pack(">Q", usec) + packet)
        self._dirty = True
        self.maybe_flush()

    def maybe_flush(self) -> None:
        now_s = self._clock_s()
        if self._dirty and now_s - self._last_flush_s >= 1.0:
            self.flush()

    def flush(self) -> None:
        self._file.flush()
        self._dirty = False
        self._last_flush_s = self._clock_s()

    def close(self) -> None:
        self.flush()
        self._file.close()


class FlightControllerLink:
    """The companion's side of the MAVLink link to ArduPilot. Call :meth:`poll` every tick,
    :meth:`send_heartbeat` at 1 Hz and :meth:`send_command` at ``command_rate_hz``."""

    def __init__(self, cfg: LinkConfig, wall_clock_s: Callable[[], float] = time.time) -> None:
        # wall_clock_s stamps tlog records only (fleet time: GNSS-disciplined UTC at sea).
        self.cfg = cfg
        self.counters: dict[str, int] = {}
        self._wall_clock_s = wall_clock_s
        self._conn: Any = None
        self._mav: Any = None
        self._tx_pending = bytearray()
        self._tlog: _TlogWriter | None = None
        self._last_fc_heartbeat_s: float | None = None
        self.last_fc_heartbeat: Heartbeat | None = None
        self._rate_queue: list[str] = []
        self._rate_inflight: tuple[str, float] | None = None
        self.rate_results: dict[str, int] = {}
        self._last_reconnect_s: float | None = None
        self._last_time_boot_ms: int | None = None
        self._statustext_id = 0
        self._scanner = FrameScanner(self._count)
        self.last_command: StickCommand | None = None

    # ---- lifecycle -------------------------------------------------------------------------

    def open(self) -> None:
        """Connect. A serial device that is not there yet (FC still booting, USB not yet
        enumerated) is not an error: pymavlink's ``force_connected`` stands in a dummy port and
        :meth:`poll` retries every ``reconnect_interval_s``; :attr:`connected` tells."""
        cfg = self.cfg
        conn = mavutil.mavlink_connection(
            cfg.device,
            baud=cfg.baud,
            source_system=cfg.source_system,
            source_component=cfg.source_component,
            autoreconnect=True,
            force_connected=True,
        )
        mav = mavlink2.MAVLink(
            _TxSink(self), srcSystem=cfg.source_system, srcComponent=cfg.source_component
        )
        mav.robust_parsing = True
        conn.mav = mav
        conn.first_byte = False  # we chose MAVLink 2; do not let mavutil switch dialects
        conn.WIRE_PROTOCOL_VERSION = "2.0"
        self._conn = conn
        self._mav = mav

    def close(self) -> None:
        self.stop_tlog()
        if self._conn is not None:
            try:
                self._flush_tx()
                self._conn.close()
            except Exception:
                self._count("close_error")
        self._conn = None

    def __enter__(self) -> FlightControllerLink:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def connected(self) -> bool:
        return self._conn is not None and not self._port_missing()

    def _port_missing(self) -> bool:
        return isinstance(self._conn, mavutil.mavserial) and isinstance(
            getattr(self._conn, "port", None), mavutil.FakeSerial
        )

    def fileno(self) -> int | None:
        """The fd to select() on for incoming bytes, when the connection has one."""
        fd = getattr(self._conn, "fd", None)
        return fd if isinstance(fd, int) else None

    def start_tlog(self, path: str) -> None:
        """Record all traffic, both directions, as a .tlog (readable by mavlogdump.py)."""
        self.stop_tlog()
        self._tlog = _TlogWriter(path, self._wall_clock_s)

    def stop_tlog(self) -> None:
        if self._tlog is not None:
            self._tlog.close()
            self._tlog = None

    # ---- receive ---------------------------------------------------------------------------

    def _count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    def poll(self, now_s: float) -> list[Telemetry]:
        """Drain what has arrived, without blocking. Never raises."""
        out: list[Telemetry] = []
        if self._conn is None:
            return out
        try:
            if self._port_missing():
                self._maybe_reconnect(now_s)
                if self._port_missing():
                    self._service(now_s)
                    return out
            self._flush_tx()
            received = 0
            while received < self.cfg.max_messages_per_poll:
                try:
                    data = self._conn.recv(4096)
                except Exception:
                    self._count("read_error")
                    self._maybe_reconnect(now_s)
                    break
                if not data:
                    break
                # Our own scanner, not mavutil's parser: it resynchronises after a bad frame
                # instead of letting garbage swallow the good frames behind it (onboard.io.mavframes).
                for msg in self._scanner.feed(bytes(data)):
                    self._handle_rx(msg, now_s, out)
                    received += 1
            else:
                self._count("poll_cap_reached")
            self._service(now_s)
        except Exception:
            self._count("internal_error")
        return out

    def _handle_rx(self, msg: Any, now_s: float, out: list[Telemetry]) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self._count("drop_bad_data")
            return
        if self._tlog is not None:
            self._tlog.write(bytes(msg.get_msgbuf()))
        if mtype.startswith("UNKNOWN"):
            self._count("drop_unknown")
            return
        if msg.get_srcSystem() != self.cfg.target_system:
            self._count("drop_other_sysid")
            return
        tel = decode(msg, now_s)
        if tel is None:
            self._count(f"drop_invalid_{mtype}" if mtype in DECODED_TYPES else f"ignored_{mtype}")
            return
        self._count(f"rx_{mtype}")
        if isinstance(tel, Heartbeat):
            self._on_heartbeat(tel, now_s)
        elif isinstance(tel, CommandAck):
            self._on_ack(tel, now_s)
        elif isinstance(tel, GlobalPosition | Attitude):
            self._check_reboot(tel.time_boot_ms, now_s)
        out.append(tel)

    def _on_heartbeat(self, hb: Heartbeat, now_s: float) -> None:
        # Only the autopilot component's vehicle heartbeat counts: other components of the
        # same system (cameras, companions) send heartbeats that say nothing about the FC.
        if hb.compid != self.cfg.target_component or hb.autopilot == mavlink2.MAV_AUTOPILOT_INVALID:
            return
        if hb.type in (
            mavlink2.MAV_TYPE_GCS,
            mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
            mavlink2.MAV_TYPE_GIMBAL,
            mavlink2.MAV_TYPE_ADSB,
        ):
            return
        alive_before = self.fc_alive(now_s)
        self._last_fc_heartbeat_s = now_s
        self.last_fc_heartbeat = hb
        if not alive_before:
            # First contact, or back after a timeout (reboot, cable): its stream rates may be
            # back to the defaults, so ask again; a round still going just carries on (with
            # 1 Hz heartbeats one lost heartbeat already looks like a timeout).
            self._count("fc_connected")
            if not self.rates_pending:
                self.request_rates(now_s)

    def _check_reboot(self, time_boot_ms: int, now_s: float) -> None:
        # time_boot_ms going backwards by more than reordering could explain: the FC rebooted
        # and forgot our stream rates, even if no heartbeat timeout was seen.
        last = self._last_time_boot_ms
        self._last_time_boot_ms = time_boot_ms
        if last is not None and time_boot_ms + 1000 < last:
            self._count("fc_reboot_detected")
            self._rate_inflight = None
            self.request_rates(now_s)

    def _on_ack(self, ack: CommandAck, now_s: float) -> None:
        if ack.command != mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL or self._rate_inflight is None:
            return
        if ack.target_system not in (0, self.cfg.source_system):
            return
        name, _ = self._rate_inflight
        if ack.result in (
            mavlink2.MAV_RESULT_TEMPORARILY_REJECTED,
            mavlink2.MAV_RESULT_IN_PROGRESS,
        ):
            return  # retried by _service
        self.rate_results[name] = ack.result
        if ack.result != mavlink2.MAV_RESULT_ACCEPTED:
            self._count(f"rate_refused_{name}")
        self._rate_inflight = None
        self._send_next_rate(now_s)

    def fc_alive(self, now_s: float) -> bool:
        last = self._last_fc_heartbeat_s
        return last is not None and now_s - last <= self.cfg.heartbeat_timeout_s

    @property
    def last_fc_heartbeat_s(self) -> float | None:
        return self._last_fc_heartbeat_s

    def _service(self, now_s: float) -> None:
        inflight = self._rate_inflight
        if (
            inflight is not None
            and now_s - inflight[1] >= self.cfg.rate_request_retry_s
            and self.fc_alive(now_s)
        ):
            self._count("rate_request_retries")
            self._rate_inflight = None
            self._rate_queue.insert(0, inflight[0])
            self._send_next_rate(now_s)
        if self._tlog is not None:
            self._tlog.maybe_flush()

    def _maybe_reconnect(self, now_s: float) -> None:
        last = self._last_reconnect_s
        if last is not None and now_s - last < self.cfg.reconnect_interval_s:
            return
        self._last_reconnect_s = now_s
        reset = getattr(self._conn, "reset", None)
        if isinstance(self._conn, mavutil.mavserial) and reset is not None:
            self._count("reconnect_attempts")
            try:
                reopened = reset()
            except Exception:
                reopened = False
            if reopened:
                # Whatever was queued for the old port is stale: do not replay it.
                self._count("reconnects")
                self._tx_pending.clear()
            else:
                self._count("reconnect_failed")

    # ---- transmit --------------------------------------------------------------------------

    def _serial_fd(self) -> int | None:
        conn = self._conn
        fd = getattr(conn, "fd", None) if isinstance(conn, mavutil.mavserial) else None
        return fd if isinstance(fd, int) else None

    def _transmit(self, frame: bytes) -> None:
        if self._tlog is not None:
            self._tlog.write(frame)
        if self._conn is not None and not self._port_missing() and self._serial_fd() is None:
            # Sockets: one frame per datagram, through mavutil's non-blocking socket write.
            self._conn.write(frame)
            self._count("tx_frames")
            return
        self._flush_tx()
        if len(self._tx_pending) + len(frame) > self.cfg.tx_backlog_max_bytes:
            self._count("tx_dropped")
            return
        self._tx_pending += frame
        self._count("tx_frames")
        self._flush_tx()

    def _flush_tx(self) -> None:
        conn = self._conn
        if conn is None or not self._tx_pending:
            return
        if self._port_missing():
            self._count("tx_no_port", len(self._tx_pending))
            self._tx_pending.clear()
            return
        fd = self._serial_fd()
        if fd is None:
            conn.write(bytes(self._tx_pending))
            self._tx_pending.clear()
            return
        while self._tx_pending:
            try:
                n = os.write(fd, self._tx_pending)
            except BlockingIOError:
                return
            except OSError:
                self._count("tx_error")
                return
            if n <= 0:
                return
            del self._tx_pending[:n]

    def _sending(self) -> bool:
        if self._mav is None:
            self._count("tx_not_open")
            return False
        return True

    def request_rates(self, now_s: float) -> None:
        """(Re)request every configured stream rate with MAV_CMD_SET_MESSAGE_INTERVAL, one at a
        time (an ACK does not say which request it answers), retried until acknowledged.

        A request already in flight stays in flight, so its late ACK is not credited to the
        next one."""
        inflight = self._rate_inflight[0] if self._rate_inflight is not None else None
        self._rate_queue = [name for name in self.cfg.telemetry_rates_hz if name != inflight]
        self.rate_results = {}
        if inflight is None:
            self._send_next_rate(now_s)

    def _send_next_rate(self, now_s: float) -> None:
        if not self._rate_queue or not self._sending():
            return
        name = self._rate_queue.pop(0)
        interval_us = 1e6 / self.cfg.telemetry_rates_hz[name]
        self._mav.command_long_send(
            self.cfg.target_system,
            self.cfg.target_component,
            mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
            0,
            float(TELEMETRY_MESSAGE_IDS[name]),
            float(interval_us),
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        )
        self._rate_inflight = (name, now_s)
        self._count("rate_requests")

    @property
    def rates_pending(self) -> bool:
        return self._rate_inflight is not None or bool(self._rate_queue)

    def send_heartbeat(self) -> None:
        """Our HEARTBEAT, so the FC's GCS failsafe (FS_GCS_ENABLE) can stop the boat if we die.

        Sent `command_copies` times: the FC's failsafe counts seconds without one, and on a
        lossy link a single copy lost five times running put a live boat in HOLD."""
        for _ in range(self.cfg.command_copies if self._sending() else 0):
            self._mav.heartbeat_send(
                mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
                mavlink2.MAV_AUTOPILOT_INVALID,
                0,
                0,
                mavlink2.MAV_STATE_ACTIVE,
            )

    def send_command(self, throttle: float, steering: float) -> StickCommand | None:
        """Mixer-level throttle and steering in [-1, 1] (as from
        ``onboard.core.thrusters.forces_to_normalised``) as RC override or MANUAL_CONTROL."""
        if not self._sending():
            return None
        cmd = encode_sticks(self.cfg, throttle, steering)
        if self.cfg.command == "rc_override":
            self._send_override(cmd.steering_pwm_us, cmd.throttle_pwm_us)
        else:
            self._mav.manual_control_send(
                self.cfg.target_system,
                INT16_MAX,  # x: unused by Rover, marked invalid
                pwm_to_manual_control_axis(self.cfg.steering_channel, cmd.steering_pwm_us),
                pwm_to_manual_control_axis(self.cfg.throttle_channel, cmd.throttle_pwm_us),
                INT16_MAX,  # r: unused by Rover
                0,
            )
        self.last_command = cmd
        self._count("tx_commands")
        return cmd

    def _send_override(self, ch1_us: int, ch3_us: int) -> None:
        # ch1-8: UINT16_MAX leaves a channel alone; ch9-18: 0 does (and trims the frame).
        self._mav.rc_channels_override_send(
            self.cfg.target_system,
            self.cfg.target_component,
            ch1_us,
            UINT16_MAX,
            ch3_us,
            *([UINT16_MAX] * 5),
            *([0] * 10),
        )

    def send_neutral(self) -> None:
        """Explicit trim on steering and throttle (keeps control; unlike :meth:`release`)."""
        self.send_command(0.0, 0.0)

    def release(self) -> None:
        """Hand steering and throttle back to the RC transmitter."""
        if not self._sending():
            return
        if self.cfg.command == "rc_override":
            self._send_override(0, 0)
        else:
            self._mav.manual_control_send(
                self.cfg.target_system, INT16_MAX, INT16_MAX, INT16_MAX, INT16_MAX, 0
            )

    def send_set_mode(self, custom_mode: int) -> None:
        """MAV_CMD_DO_SET_MODE, e.g. back to MANUAL (0) after a GCS failsafe put Rover in HOLD."""
        if self._sending():
            self._mav.command_long_send(
                self.cfg.target_system,
                self.cfg.target_component,
                mavlink2.MAV_CMD_DO_SET_MODE,
                0,
                float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                float(custom_mode),
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
            )

    def send_statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT, chunked in 50-byte pieces (MAVLink 2 id/chunk_seq), at most 200 chars."""
        if not self._sending():
            return
        chunks = statustext_chunks(text)
        text_id = 0
        if len(chunks) > 1:
            self._statustext_id = self._statustext_id % UINT16_MAX + 1
            text_id = self._statustext_id
        for seq, chunk in enumerate(chunks):
            self._mav.statustext_send(severity, chunk, text_id, seq)

    def send_named_float(self, name: str, value: float, time_boot_ms: int) -> None:
        """NAMED_VALUE_FLOAT (shown by MAVProxy/QGC); ``name`` is ASCII, at most 10 chars."""
        raw = name.encode("ascii")
        if not 1 <= len(raw) <= 10:
            raise ValueError(f"NAMED_VALUE_FLOAT name must be 1..10 ASCII chars, got {name!r}")
        if self._sending():
            self._mav.named_value_float_send(time_boot_ms & 0xFFFFFFFF, raw, float(value))
