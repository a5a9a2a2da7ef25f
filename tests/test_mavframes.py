"""MAVLink framing (onboard/io/mavframes.py): the resynchronising scanner byte by byte, frame
lengths and splitting, STATUSTEXT chunking and reassembly."""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v10 import ardupilotmega as mavlink1
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from onboard.io.mavframes import (
    STATUSTEXT_MAX_CHUNKS,
    FrameScanner,
    StatustextAssembler,
    StatustextChunker,
    frame_length,
    split_frames,
    statustext_chunks,
)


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


# ---- frame length and splitting -------------------------------------------------------------


def _v2(sign: bool = False) -> Any:
    mav: Any = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    if sign:
        mav.signing.secret_key = bytes(32)
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = 1
    return mav


def test_frame_length_of_v1_v2_and_signed_frames() -> None:
    mav = _v2()
    v1: Any = mavlink1.MAVLink(None, srcSystem=1, srcComponent=1)
    signed = _v2(sign=True)
    frames = [
        bytes(mav.heartbeat_encode(1, 2, 3, 4, 5).pack(mav)),
        bytes(mav.statustext_encode(4, b"x" * 50, 7, 0).pack(mav)),
        bytes(v1.attitude_encode(1, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0).pack(v1)),
        bytes(signed.heartbeat_encode(1, 2, 3, 4, 5).pack(signed)),
    ]
    assert frames[2][0] == 0xFE and frames[3][2] & mavlink2.MAVLINK_IFLAG_SIGNED
    for frame in frames:
        assert frame_length(frame) == len(frame)
        assert frame_length(b"junk" + frame, 4) == len(frame)
    assert frame_length(frames[0][:2]) is None  # v2: the incompat flags are not there yet
    assert frame_length(frames[0][:3]) == len(frames[0])
    assert frame_length(frames[2][:1]) is None  # v1: the length byte is not there yet
    assert frame_length(b"\x00\xfd\x09") is None  # not a start byte at i
    assert frame_length(b"") is None


def test_split_frames_cuts_at_frame_boundaries() -> None:
    mav = _v2()
    frames = [bytes(mav.attitude_encode(k, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0).pack(mav)) for k in (1, 2)]
    frames.append(bytes(mav.heartbeat_encode(1, 2, 3, 4, 5).pack(mav)))
    frames.append(bytes(_v2(sign=True).heartbeat_encode(1, 2, 3, 4, 5).pack(_v2(sign=True))))
    data = b"".join(frames)
    assert split_frames(data) == frames
    assert split_frames(b"") == []
    # A frame cut short at the end is a short last piece; bytes that start no frame stay
    # together with everything after them.
    assert split_frames(data[:-5]) == [*frames[:-1], frames[-1][:-5]]
    assert split_frames(frames[0] + b"\x00\x01" + frames[1]) == [frames[0], b"\x00\x01" + frames[1]]


# ---- STATUSTEXT -----------------------------------------------------------------------------


def test_statustext_chunks_and_their_limit() -> None:
    assert statustext_chunks("ok") == [b"ok"]
    assert statustext_chunks("") == [b""]
    assert statustext_chunks("x" * 50) == [b"x" * 50]
    assert statustext_chunks("x" * 100) == [b"x" * 50, b"x" * 50, b""]
    assert statustext_chunks("x" * 200) == [b"x" * 50] * STATUSTEXT_MAX_CHUNKS  # no room left
    assert len(statustext_chunks("y" * 1000)) == STATUSTEXT_MAX_CHUNKS
    assert statustext_chunks("y" * 1000, max_chunks=None) == [b"y" * 50] * 20 + [b""]
    assert statustext_chunks("\u00e6") == [b"?"]


def test_statustext_chunker_numbers_multi_chunk_texts_and_wraps() -> None:
    chunker = StatustextChunker()
    assert chunker.split("short") == [(0, 0, b"short")]
    assert chunker.split("z" * 60) == [(1, 0, b"z" * 50), (1, 1, b"z" * 10)]
    assert chunker.split("z" * 60)[0][0] == 2
    ids = [chunker.split("z" * 60)[0][0] for _ in range(65534)]
    assert ids[-2:] == [65535, 1]  # 0 means "not chunked": never used for a chunked text


class _Counts(dict[str, int]):
    def __call__(self, key: str, n: int) -> None:
        self[key] = self.get(key, 0) + n


def _statustext_msgs(
    text: str, chunker: StatustextChunker, src: int = 1, comp: int = 1
) -> list[Any]:
    mav: Any = mavlink2.MAVLink(None, srcSystem=src, srcComponent=comp)
    return [
        mav.decode(bytearray(mav.statustext_encode(6, chunk, text_id, seq).pack(mav)))
        for text_id, seq, chunk in chunker.split(text)
    ]


def test_statustext_assembler_round_trips_interleaved_texts() -> None:
    counts = _Counts()
    assembler = StatustextAssembler(counts)
    chunker = StatustextChunker()
    a = _statustext_msgs("a" * 120, chunker)
    b = _statustext_msgs("b" * 100, chunker, src=2)  # full last piece: a terminator follows
    done = [assembler.add(m) for m in (a[0], b[0], a[1], b[1], b[2], a[2])]
    assert [d for d in done if d is not None] == [(6, 2, "b" * 100), (6, 1, "a" * 120)]
    assert assembler.add(_statustext_msgs("one piece", chunker)[0]) == (6, 1, "one piece")
    assert counts == {"statustext_chunks": 7}


def test_statustext_assembler_counts_a_lost_piece_and_bounds_a_text() -> None:
    counts = _Counts()
    assembler = StatustextAssembler(counts, max_chunks=8)
    pieces = _statustext_msgs("c" * 120, StatustextChunker())
    assert assembler.add(pieces[0]) is None
    assert assembler.add(pieces[2]) == (6, 1, "c" * 50 + "c" * 20)  # the middle piece was lost
    assert counts["statustext_chunks_lost"] == 1
    # A sender that never ends its text: the max_chunks-th piece ends it.
    endless = _statustext_msgs("d" * 1000, StatustextChunker(max_chunks=None))
    results = [assembler.add(m) for m in endless[:8]]
    assert results[:7] == [None] * 7 and results[7] == (6, 1, "d" * 400)


def test_statustext_assembler_forgets_texts_that_never_end() -> None:
    counts = _Counts()
    assembler = StatustextAssembler(counts)
    chunker = StatustextChunker()
    texts = [_statustext_msgs("e" * 120, chunker) for _ in range(40)]
    for pieces in texts:
        assert assembler.add(pieces[0]) is None
    # The oldest was forgotten: its last piece arrives alone, out of sequence.
    assert assembler.add(texts[0][2]) == (6, 1, "e" * 20)
    assert counts["statustext_chunks_lost"] == 1
    # The newest is still being reassembled.
    assert assembler.add(texts[-1][1]) is None
    assert assembler.add(texts[-1][2]) == (6, 1, "e" * 120)
