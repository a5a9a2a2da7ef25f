"""A MAVLink frame scanner that resynchronises one byte after any bad frame. Sans-I/O.

pymavlink's own parser skips a whole claimed length after a bad frame, so one stray start byte
with a large length in garbage swallows the good frames behind it (measured on the bench: with
1 % byte errors and garbage bursts, runs of lost telemetry long enough to trip the 1 s link-loss
failsafe). Rescanning from the next byte loses only the damaged frame. CRC and CRC_EXTRA are
checked by pymavlink's decoder; UNKNOWN message ids are dropped (nothing to check them by).

The header is judged before the frame's claimed length is awaited: a start byte whose message id
is not in the dialect, or whose length exceeds that message's full payload, is rejected at once.
Without that, a stray start byte claiming 255 bytes held every good frame behind it until 267
bytes had arrived: on the bench with 1 % byte errors, commands and gyro samples reached the other
side up to 0.3 s late, long enough for this yaw-unstable hull to spin up to 8 deg/s.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

MAX_BUFFER_BYTES = 65536
_V2_HEADER_BYTES = 10  # magic, len, incompat, compat, seq, sysid, compid, msgid (3)
_V1_HEADER_BYTES = 6  # magic, len, seq, sysid, compid, msgid
# Largest payload per message id: every field, extensions included (v2 trims only trailing zeros).
_MAX_PAYLOAD_BYTES: dict[int, int] = {
    msgid: int(cls.unpacker.size) for msgid, cls in mavlink2.mavlink_map.items()
}


def _header_problem(msgid: int, payload_len: int) -> str | None:
    """The counter a header is rejected under, or None when its frame is worth awaiting."""
    max_len = _MAX_PAYLOAD_BYTES.get(msgid)
    if max_len is None:
        return "rx_unknown"  # no CRC_EXTRA to check it by: do not trust its length
    return "rx_bad_frame" if payload_len > max_len else None


class FrameScanner:
    def __init__(self, count: Callable[[str, int], None]) -> None:
        self._buf = bytearray()
        self._decoder: Any = mavlink2.MAVLink(None)
        self._count = count

    def feed(self, data: bytes) -> Iterator[Any]:
        """Add bytes and yield every complete, valid frame (decoded pymavlink messages)."""
        self._buf += data
        if len(self._buf) > MAX_BUFFER_BYTES:
            self._count("rx_overflow_bytes", len(self._buf))
            self._buf.clear()
        buf = self._buf
        i = 0
        try:
            while True:
                n = len(buf)
                starts = [k for k in (buf.find(0xFD, i), buf.find(0xFE, i)) if k >= 0]
                if not starts:
                    if n > i:
                        self._count("rx_garbage_bytes", n - i)
                    i = n
                    return
                j = min(starts)
                if j > i:
                    self._count("rx_garbage_bytes", j - i)
                i = j
                if buf[i] == 0xFD:
                    if n - i < _V2_HEADER_BYTES:
                        return
                    incompat = buf[i + 2]
                    signed = incompat & mavlink2.MAVLINK_IFLAG_SIGNED
                    problem = (
                        "rx_bad_frame"
                        if incompat & ~mavlink2.MAVLINK_IFLAG_SIGNED
                        else _header_problem(
                            buf[i + 7] | buf[i + 8] << 8 | buf[i + 9] << 16, buf[i + 1]
                        )
                    )
                    total = 12 + buf[i + 1] + (13 if signed else 0)
                else:
                    if n - i < _V1_HEADER_BYTES:
                        return
                    problem = _header_problem(buf[i + 5], buf[i + 1])
                    total = 8 + buf[i + 1]
                if problem is not None:
                    self._count(problem, 1)
                    i += 1
                    continue
                if n - i < total:
                    return
                try:
                    msg = self._decoder.decode(bytearray(buf[i : i + total]))
                except Exception:
                    self._count("rx_bad_frame", 1)
                    i += 1
                    continue
                i += total
                self._count("rx_frames", 1)
                yield msg
        finally:
            del buf[:i]
