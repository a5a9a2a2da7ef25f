"""Faults the rig injects (issue #3): their scenario spec, and the byte-level ones as a transport.

Every fault acts in the emulator or on the bytes of the link, never inside usv-onboard:

- ``telemetry_stop`` (start_s, duration_s): the emulator sends nothing (hil.serve mutes it).
- ``gnss_dropout`` (start_s, duration_s): GPS_RAW_INT reports fix_type 0 and the position stops
  updating (hil.serve).
- ``nan_position`` (at_s): the first GNSS fix at or after at_s carries NaN latitude and
  longitude onto the wire (hil.serve; the emulator encodes it as a real flight controller would).
- ``corrupt_bytes`` (probability per byte, burst_rate_hz, burst_bytes; whole run, or a window
  when start_s is given): bytes flipped and bursts of random garbage, both directions
  (:class:`FaultyTransport`).
- ``link_cut`` (start_s, duration_s): every byte dropped, both directions
  (:class:`FaultyTransport`).

Each fault names the boats it hits (``boats``; empty = every boat). Times are simulated seconds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from hil.transport import ByteTransport
from onboard.core.schema import integer, num

__all__ = ["FaultKind", "FaultSpec", "FaultyTransport"]

FaultKind = Literal["telemetry_stop", "gnss_dropout", "nan_position", "corrupt_bytes", "link_cut"]

_WINDOWED: tuple[str, ...] = ("telemetry_stop", "gnss_dropout", "link_cut")


@dataclass(frozen=True)
class FaultSpec:
    """One fault of a scenario's ``hil.faults`` list; which fields apply depends on ``kind``."""

    kind: FaultKind
    start_s: float | None = num(default=None, min=0.0, unit="s")
    duration_s: float | None = num(default=None, gt=0.0, unit="s")
    at_s: float | None = num(default=None, min=0.0, unit="s")  # nan_position only
    probability: float = num(default=0.0, min=0.0, max=1.0, doc="per byte, corrupt_bytes")
    burst_rate_hz: float = num(default=0.0, min=0.0, max=1000.0, unit="Hz")  # per direction
    burst_bytes: int = integer(default=0, min=0, max=65536)
    boats: tuple[str, ...] = ()  # empty: every boat

    def __post_init__(self) -> None:
        corrupt = self.kind == "corrupt_bytes"
        if self.kind in _WINDOWED and (self.start_s is None or self.duration_s is None):
            raise ValueError(f"start_s: {self.kind} needs start_s and duration_s")
        if self.kind == "nan_position":
            if self.at_s is None:
                raise ValueError("at_s: nan_position needs at_s")
            if self.start_s is not None or self.duration_s is not None:
                raise ValueError("at_s: nan_position takes at_s, not start_s/duration_s")
        elif self.at_s is not None:
            raise ValueError(f"at_s: only nan_position takes at_s, not {self.kind}")
        if corrupt:
            if self.duration_s is not None and self.start_s is None:
                raise ValueError("start_s: a corrupt_bytes window with duration_s needs start_s")
            if self.probability == 0.0 and self.burst_rate_hz == 0.0:
                raise ValueError("probability: corrupt_bytes needs probability or burst_rate_hz")
            if (self.burst_rate_hz > 0.0) != (self.burst_bytes > 0):
                raise ValueError("burst_bytes: give both burst_rate_hz and burst_bytes, or neither")
        elif self.probability or self.burst_rate_hz or self.burst_bytes:
            raise ValueError("probability: only corrupt_bytes takes probability/burst_*")

    def applies_to(self, boat_id: str) -> bool:
        return not self.boats or boat_id in self.boats

    def active(self, t_s: float) -> bool:
        """Within the window [start_s, start_s + duration_s); no start: the whole run."""
        if self.start_s is None:
            return True
        end_s = math.inf if self.duration_s is None else self.start_s + self.duration_s
        return self.start_s <= t_s < end_s


class FaultyTransport:
    """Wraps a ByteTransport and applies ``link_cut`` and ``corrupt_bytes`` in both directions.

    Simulated time comes in through :meth:`advance` (once per plant step, before read/write);
    garbage bursts are Poisson in simulated time. Seeded: the same rng and the same bytes give
    the same corruption. Never blocks, never raises on data.
    """

    def __init__(
        self, inner: ByteTransport, faults: Sequence[FaultSpec], rng: np.random.Generator
    ) -> None:
        self.inner = inner
        self.counters: dict[str, int] = {}
        self._cuts = [f for f in faults if f.kind == "link_cut"]
        self._corrupt = [f for f in faults if f.kind == "corrupt_bytes"]
        self._rng = rng
        self._now_s: float | None = None
        self._rx_garbage = bytearray()  # bursts due towards the emulator, delivered on read()
        self._cut = False

    def _count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    @property
    def cut(self) -> bool:
        return self._cut

    def advance(self, now_s: float) -> None:
        """Move to simulated time now_s: window states, and the garbage bursts since last time."""
        dt_s = 0.0 if self._now_s is None else max(0.0, now_s - self._now_s)
        self._now_s = now_s
        self._cut = any(f.active(now_s) for f in self._cuts)
        if dt_s <= 0.0:
            return
        for f in self._corrupt:
            if f.burst_rate_hz <= 0.0 or not f.active(now_s):
                continue
            # Two independent processes: towards the emulator and towards the onboard side.
            for direction in ("rx", "tx"):
                n = int(self._rng.poisson(f.burst_rate_hz * dt_s))
                for _ in range(n):
                    burst = self._rng.integers(0, 256, f.burst_bytes, dtype=np.uint8).tobytes()
                    self._count(f"{direction}_garbage_bursts")
                    self._count(f"{direction}_garbage_bytes", len(burst))
                    if direction == "rx":
                        self._rx_garbage += burst
                    else:
                        self._send(burst)

    def _corrupted(self, data: bytes, direction: str) -> bytes:
        if not data or self._now_s is None:
            return data
        buf: np.ndarray | None = None
        for f in self._corrupt:
            if f.probability <= 0.0 or not f.active(self._now_s):
                continue
            k = int(self._rng.binomial(len(data), f.probability))
            if k == 0:
                continue
            if buf is None:
                buf = np.frombuffer(data, dtype=np.uint8).copy()
            where = self._rng.choice(len(data), size=k, replace=False)
            # XOR with a non-zero byte: every counted corruption really changes the byte.
            buf[where] ^= self._rng.integers(1, 256, k, dtype=np.uint8)
            self._count(f"{direction}_corrupted_bytes", k)
        return data if buf is None else buf.tobytes()

    def _send(self, data: bytes) -> bool:
        if self._cut:
            self._count("tx_cut_bytes", len(data))
            return True  # lost on the wire: the sender cannot tell
        return self.inner.write(data)

    def write(self, data: bytes) -> bool:
        """Towards the onboard side, after the faults. Never blocks."""
        if not data:
            return True
        if self._cut:
            return self._send(data)
        return self._send(self._corrupted(data, "tx"))

    def read(self) -> bytes:
        """From the onboard side, after the faults. Never blocks."""
        data = self.inner.read()  # drained even while cut, so nothing backs up behind the cut
        if self._cut:
            if data:
                self._count("rx_cut_bytes", len(data))
            if self._rx_garbage:
                self._rx_garbage.clear()
            return b""
        data = self._corrupted(data, "rx")
        if self._rx_garbage:
            data = bytes(self._rx_garbage) + data
            self._rx_garbage.clear()
        return data

    def close(self) -> None:
        self.inner.close()
