"""The boat-to-boat state message: a versioned, compact binary format (docs/design.md §4).

Zenoh carries bytes; versioning and validation are ours. Every boat publishes one `PeerSample`
per publish period; a receiver decodes it with `decode`, which never raises for any input and
returns a `Rejection` with a short stable reason (used as a counter key) for anything it will
not hand on. `encode` refuses what `decode` would reject, so a boat cannot emit a message its
peers drop.

Layout, version 1 (little-endian, 64..124 bytes):

    offset  size  type   field
    0       2     2s     magic b"US"
    2       1     u8     version (= PEER_FORMAT_VERSION)
    3       1     u8     n_fleet: length of fleet_id (1..31)
    4       n     ascii  fleet_id, [A-Za-z0-9_-]
    4+n     1     u8     n_boat: length of boat_id (1..31)
    5+n     m     ascii  boat_id, [A-Za-z0-9_-]
    5+n+m   57    fixed  the block below, no padding

    fixed block (struct "<QIddfddffB"):
    +0      8     u64    boot_epoch   random at every start of usv-onboard
    +8      4     u32    seq          +1 per sample within an epoch (wraps in ~6.8 years at 20 Hz)
    +12     8     f64    t_fleet_s    fleet time of the state [s]
    +20     8     f64    s_m          along-track coordinate on the reference path [m]
    +28     4     f32    s_dot_mps    its rate [m/s]
    +32     8     f64    lat_deg      WGS-84 latitude [deg]
    +40     8     f64    lon_deg      WGS-84 longitude [deg]
    +48     4     f32    heading_rad  course over ground (hull heading at a standstill) [rad]
    +52     4     f32    speed_mps    ground speed [m/s]
    +56     1     u8     flags        StatusFlags; unknown bits are rejected

Rejection reasons, checked in this order: "size" (shorter than a header or than a v1 message, or
longer than MAX_PAYLOAD_BYTES, which leaves room for later versions to be told apart by
"version"), "magic", "version", "malformed" (bad id lengths, ids not in the alphabet, trailing or
missing bytes), "non-finite", "out-of-range" (see the LIMIT constants; unknown flag bits).
A decoded message is canonical: `encode(decode(x)) == x` for every accepted `x`.
"""

from __future__ import annotations

import enum
import math
import re
import struct
from dataclasses import dataclass

__all__ = [
    "MAX_PAYLOAD_BYTES",
    "PEER_FORMAT_VERSION",
    "PeerSample",
    "Rejection",
    "StatusFlags",
    "decode",
    "encode",
    "encode_unchecked",
    "is_valid_id",
]

PEER_FORMAT_VERSION = 1
MAGIC = b"US"
MAX_ID_LEN = 31
MAX_PAYLOAD_BYTES = 256

LAT_LIMIT_DEG = 90.0
LON_LIMIT_DEG = 180.0
S_LIMIT_M = 1.0e7
S_DOT_LIMIT_MPS = 50.0
SPEED_LIMIT_MPS = 50.0
# 2*pi rounded to f32 is slightly above 2*pi: the margin keeps a wrapped heading encodable.
HEADING_LIMIT_RAD = 2.0 * math.pi + 1.0e-3

_HEADER = struct.Struct("<2sBB")  # magic, version, n_fleet
_FIXED = struct.Struct("<QIddfddffB")
MIN_PAYLOAD_BYTES = _HEADER.size + 1 + 1 + 1 + _FIXED.size  # one-character ids
_ID_RE = re.compile(rb"[A-Za-z0-9_-]{1,31}")
_U32_MAX = 2**32 - 1
_U64_MAX = 2**64 - 1


class StatusFlags(enum.IntFlag):
    ENGAGED = 1
    FAILSAFE = 2
    FENCE_HOLD = 4
    FALLBACK = 8
    PATH_COMPLETE = 16


_KNOWN_FLAGS = int(
    StatusFlags.ENGAGED
    | StatusFlags.FAILSAFE
    | StatusFlags.FENCE_HOLD
    | StatusFlags.FALLBACK
    | StatusFlags.PATH_COMPLETE
)


@dataclass(frozen=True, slots=True)
class PeerSample:
    """One boat's state as its peers see it; `decode` only returns plausible ones."""

    fleet_id: str
    boat_id: str
    boot_epoch: int
    seq: int
    t_fleet_s: float
    s_m: float
    s_dot_mps: float
    lat_deg: float
    lon_deg: float
    heading_rad: float
    speed_mps: float
    flags: int


@dataclass(frozen=True, slots=True)
class Rejection:
    """Why a payload was not accepted; `reason` is a stable counter key."""

    reason: str
    detail: str = ""


def is_valid_id(text: str) -> bool:
    """A fleet or boat id: 1..31 characters of [A-Za-z0-9_-] (also a safe Zenoh key chunk)."""
    return text.isascii() and _ID_RE.fullmatch(text.encode("ascii")) is not None


def _check_values(s: PeerSample) -> Rejection | None:
    floats = {
        "t_fleet_s": s.t_fleet_s,
        "s_m": s.s_m,
        "s_dot_mps": s.s_dot_mps,
        "lat_deg": s.lat_deg,
        "lon_deg": s.lon_deg,
        "heading_rad": s.heading_rad,
        "speed_mps": s.speed_mps,
    }
    for name, value in floats.items():
        if not math.isfinite(value):
            return Rejection("non-finite", f"{name}={value!r}")
    limits = (
        ("lat_deg", abs(s.lat_deg) <= LAT_LIMIT_DEG),
        ("lon_deg", abs(s.lon_deg) <= LON_LIMIT_DEG),
        ("s_m", abs(s.s_m) <= S_LIMIT_M),
        ("s_dot_mps", abs(s.s_dot_mps) <= S_DOT_LIMIT_MPS),
        ("speed_mps", 0.0 <= s.speed_mps <= SPEED_LIMIT_MPS),
        ("heading_rad", abs(s.heading_rad) <= HEADING_LIMIT_RAD),
    )
    for name, ok in limits:
        if not ok:
            return Rejection("out-of-range", f"{name}={floats[name]!r}")
    if s.flags & ~_KNOWN_FLAGS:
        return Rejection("out-of-range", f"flags=0x{s.flags:x}: unknown bits")
    return None


def encode_unchecked(sample: PeerSample, version: int = PEER_FORMAT_VERSION) -> bytes:
    """Pack without validating values (ids must still fit): for fault injection and tests only."""
    fleet = sample.fleet_id.encode("ascii", errors="replace")
    boat = sample.boat_id.encode("ascii", errors="replace")
    return (
        _HEADER.pack(MAGIC, version, len(fleet))
        + fleet
        + bytes([len(boat)])
        + boat
        + _FIXED.pack(
            sample.boot_epoch,
            sample.seq,
            sample.t_fleet_s,
            sample.s_m,
            sample.s_dot_mps,
            sample.lat_deg,
            sample.lon_deg,
            sample.heading_rad,
            sample.speed_mps,
            sample.flags,
        )
    )


def encode(sample: PeerSample) -> bytes:
    """Pack a sample; ValueError if any receiver would reject it."""
    for name in ("fleet_id", "boat_id"):
        if not is_valid_id(getattr(sample, name)):
            raise ValueError(f"{name}: must be 1..{MAX_ID_LEN} characters of [A-Za-z0-9_-]")
    for name, top in (("boot_epoch", _U64_MAX), ("seq", _U32_MAX), ("flags", 0xFF)):
        value = getattr(sample, name)
        if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= top:
            raise ValueError(f"{name}: must be an integer in 0..{top} (got {value!r})")
    problem = _check_values(sample)
    if problem is not None:
        raise ValueError(f"{problem.detail.partition('=')[0]}: {problem.reason} ({problem.detail})")
    try:
        payload = encode_unchecked(sample)
    except (struct.error, OverflowError, TypeError) as e:
        raise ValueError(f"sample: cannot pack ({e})") from e
    # f32 fields round: check what the receiver will actually see, so both sides agree.
    back = decode(payload)
    if isinstance(back, Rejection):
        raise ValueError(f"sample: {back.reason} after f32 rounding ({back.detail})")
    return payload


def decode(payload: bytes | bytearray | memoryview) -> PeerSample | Rejection:
    """Unpack and validate; never raises, whatever the bytes."""
    try:
        return _decode(bytes(payload))
    except Exception as e:  # a bug here must cost one message, never the control loop
        return Rejection("malformed", f"decoder error: {type(e).__name__}")


def _decode(payload: bytes) -> PeerSample | Rejection:
    n = len(payload)
    if n < len(MAGIC) + 1 or n > MAX_PAYLOAD_BYTES:
        return Rejection("size", f"{n} bytes")
    if payload[: len(MAGIC)] != MAGIC:
        return Rejection("magic", repr(payload[: len(MAGIC)]))
    if payload[len(MAGIC)] != PEER_FORMAT_VERSION:
        return Rejection("version", f"version {payload[len(MAGIC)]}")
    if n < MIN_PAYLOAD_BYTES:
        return Rejection("size", f"{n} bytes")
    _, _, n_fleet = _HEADER.unpack_from(payload, 0)
    pos = _HEADER.size
    fleet_raw = payload[pos : pos + n_fleet]
    pos += n_fleet
    if not 1 <= n_fleet <= MAX_ID_LEN or _ID_RE.fullmatch(fleet_raw) is None:
        return Rejection("malformed", "fleet_id")
    n_boat = payload[pos]
    pos += 1
    boat_raw = payload[pos : pos + n_boat]
    pos += n_boat
    if not 1 <= n_boat <= MAX_ID_LEN or _ID_RE.fullmatch(boat_raw) is None:
        return Rejection("malformed", "boat_id")
    if n != pos + _FIXED.size:
        return Rejection("malformed", f"{n} bytes, expected {pos + _FIXED.size}")
    epoch, seq, t, s, s_dot, lat, lon, heading, speed, flags = _FIXED.unpack_from(payload, pos)
    sample = PeerSample(
        fleet_id=fleet_raw.decode("ascii"),
        boat_id=boat_raw.decode("ascii"),
        boot_epoch=epoch,
        seq=seq,
        t_fleet_s=t,
        s_m=s,
        s_dot_mps=s_dot,
        lat_deg=lat,
        lon_deg=lon,
        heading_rad=heading,
        speed_mps=speed,
        flags=flags,
    )
    problem = _check_values(sample)
    return sample if problem is None else problem
