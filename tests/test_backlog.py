"""The frame-aligned write backlog (onboard/io/backlog.py) on a real non-blocking pipe."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

import pytest

from onboard.io.backlog import WriteBacklog


class Counts(dict[str, int]):
    def __call__(self, key: str, n: int) -> None:
        self[key] = self.get(key, 0) + n


@pytest.fixture
def pipe() -> Iterator[tuple[int, int]]:
    r, w = os.pipe()
    os.set_blocking(r, False)
    os.set_blocking(w, False)
    yield r, w
    for fd in (r, w):
        with contextlib.suppress(OSError):  # a test may have closed one end
            os.close(fd)


def _drain(fd: int) -> bytes:
    out = b""
    while True:
        try:
            chunk = os.read(fd, 1 << 16)
        except BlockingIOError:
            return out
        if not chunk:
            return out
        out += chunk


def test_writes_go_straight_through_when_the_fd_takes_them(pipe: tuple[int, int]) -> None:
    r, w = pipe
    counts = Counts()
    backlog = WriteBacklog(1000, counts)
    assert backlog.write(w, b"abc") and backlog.write(w, b"") and backlog.write(w, b"de")
    assert _drain(r) == b"abcde"
    assert backlog.pending_bytes == 0 and counts == {"tx_bytes": 5}


def test_a_full_fd_keeps_whole_units_and_drops_whole_units(pipe: tuple[int, int]) -> None:
    r, w = pipe
    counts = Counts()
    backlog = WriteBacklog(3000, counts)
    units = [bytes([k % 251]) * 1000 for k in range(300)]  # far more than a pipe holds
    accepted = [backlog.write(w, unit) for unit in units]
    assert not all(accepted)
    assert 0 < backlog.pending_bytes <= 3000
    assert counts["tx_dropped_chunks"] == accepted.count(False)
    assert counts["tx_dropped_bytes"] == 1000 * accepted.count(False)
    # The reader catches up: what it gets is the accepted units, whole and in order.
    got = b""
    for _ in range(100):
        got += _drain(r)
        backlog.flush(w)
        if backlog.pending_bytes == 0:
            break
    got += _drain(r)
    assert got == b"".join(u for u, ok in zip(units, accepted, strict=True) if ok)
    assert counts["tx_bytes"] == len(got)


def test_a_write_error_is_counted_and_the_data_kept(pipe: tuple[int, int]) -> None:
    r, w = pipe
    os.close(r)  # no reader: EPIPE
    counts = Counts()
    backlog = WriteBacklog(1000, counts)
    assert backlog.write(w, b"frame")
    assert counts == {"tx_error_EPIPE": 1}
    assert backlog.pending_bytes == 5
    backlog.flush(w)
    assert counts == {"tx_error_EPIPE": 2} and backlog.pending_bytes == 5
    assert backlog.clear() == 5 and backlog.pending_bytes == 0


def test_the_cap_must_be_positive() -> None:
    with pytest.raises(ValueError):
        WriteBacklog(0, Counts())
