"""The resynchronising frame scanner (onboard/mavframes.py), byte by byte."""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from onboard.io.mavframes import FrameScanner


def _attitude_frames(count: int) -> bytes:
    mav: Any = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    return b"".join(
        bytes(mav.attitude_encode(k, 0.0, 0.0, 0.1 * k, 0.0, 0.0, 0.01).pack(mav))
        for k in range(count)
    )


def _scan(data: bytes) -> tuple[list[Any], dict[str, int]]:
    counts: dict[str, int] = {}

    def count(key: str, n: int) -> None:
        counts[key] = counts.get(key, 0) + n

    return list(FrameScanner(count).feed(data)), counts


def test_good_frames_behind_a_stray_start_byte_are_not_held_back() -> None:
    """A 0xFD claiming 255 bytes: the frames behind it come out now, not 267 bytes later."""
    good = _attitude_frames(3)  # 3 x 40 bytes (no zeros to trim), far short of 267
    strays = (
        # v2, an id the dialect lacks
        (bytes([0xFD, 255, 0, 0, 7, 1, 1, 0x77, 0x77, 0x77]), "rx_unknown"),
        # v2, ATTITUDE claiming 255 > 28 bytes
        (bytes([0xFD, 255, 0, 0, 7, 1, 1, 30, 0, 0]), "rx_bad_frame"),
        # v1, ATTITUDE claiming 255 bytes
        (bytes([0xFE, 255, 7, 1, 1, 30]), "rx_bad_frame"),
    )
    for stray, counter in strays:
        msgs, counts = _scan(stray + good)
        assert [m.time_boot_ms for m in msgs] == [0, 1, 2], stray
        assert counts[counter] >= 1 and counts["rx_frames"] == 3, counts


def test_a_frame_split_across_feeds_and_a_damaged_one_between_good_ones() -> None:
    good = _attitude_frames(3)
    damaged = bytearray(good[40:80])
    damaged[20] ^= 0xFF  # payload byte: the CRC fails
    data = good[:40] + bytes(damaged) + good[80:]
    counts: dict[str, int] = {}
    scanner = FrameScanner(lambda k, n: counts.__setitem__(k, counts.get(k, 0) + n))
    msgs = [m for chunk in (data[:5], data[5:57], data[57:]) for m in scanner.feed(chunk)]
    assert [m.time_boot_ms for m in msgs] == [0, 2]
    assert counts["rx_bad_frame"] >= 1
