"""Where the loop's time comes from (DESIGN.md section 5).

- At sea: `MonotonicClock`. Loop time is the monotonic clock; fleet time (timestamps that leave
  the boat) is the system's UTC, which the companion computer disciplines from GNSS (chrony with
  the flight controller's GPS time or a PPS line; see README "Deployment").
- On the bench: `SharedClock`. The emulator owns simulated time and publishes it in a small
  memory-mapped file of its own (not over the MAVLink link: when the link is cut, time must go on,
  or no link-loss watchdog could ever fire). Loop time and fleet time are both that clock.

The file holds one record, written with a sequence lock so a reader never sees a torn value:
`<Q seq, d sim_time_s, d speed_factor, Q flags>` (little-endian, 32 bytes); seq is odd while the
writer is mid-update; flag bit 0 means the rig has finished.
"""

from __future__ import annotations

import mmap
import os
import struct
import time
from pathlib import Path
from typing import Protocol

CLOCK_RECORD = struct.Struct("<QddQ")
FLAG_FINISHED = 1


class Clock(Protocol):
    def now_s(self) -> float:
        """Loop time [s]: monotonic, comparable only within this process."""
        ...

    def fleet_time_s(self) -> float:
        """Fleet time [s]: shared by every boat (UTC at sea, the rig's clock on the bench)."""
        ...

    def sleep_until(self, t_s: float) -> bool:
        """Block until loop time reaches t_s; False if the clock has stopped for good."""
        ...


class MonotonicClock:
    def now_s(self) -> float:
        return time.monotonic()

    def fleet_time_s(self) -> float:
        return time.time()

    def sleep_until(self, t_s: float) -> bool:
        delay = t_s - time.monotonic()
        if delay > 0.0:
            time.sleep(delay)
        return True


class SharedClockWriter:
    """The emulator's side: publishes simulated time."""

    def __init__(self, path: str | Path, speed_factor: float) -> None:
        self.path = Path(path)
        self.speed_factor = speed_factor
        tmp = self.path.with_suffix(self.path.suffix + ".tmp")
        tmp.write_bytes(CLOCK_RECORD.pack(0, 0.0, speed_factor, 0))
        os.replace(tmp, self.path)  # readers never see a half-created file
        self._fd = os.open(self.path, os.O_RDWR)
        self._map = mmap.mmap(self._fd, CLOCK_RECORD.size)
        self._seq = 0
        self._flags = 0

    def publish(self, sim_time_s: float) -> None:
        self._seq += 1  # odd: update in progress
        self._map[0:8] = struct.pack("<Q", self._seq)
        self._map[8:] = CLOCK_RECORD.pack(0, sim_time_s, self.speed_factor, self._flags)[8:]
        self._seq += 1
        self._map[0:8] = struct.pack("<Q", self._seq)
        self._last = sim_time_s

    def finish(self) -> None:
        self._flags |= FLAG_FINISHED
        self.publish(getattr(self, "_last", 0.0))

    def close(self) -> None:
        self._map.close()
        os.close(self._fd)


class SharedClock:
    """An onboard process's side on the bench: reads the rig's simulated time."""

    POLL_S = 0.0002
    STALL_TIMEOUT_S = 30.0  # wall seconds without progress before the clock counts as stopped

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._fd = os.open(self.path, os.O_RDONLY)
        self._map = mmap.mmap(self._fd, CLOCK_RECORD.size, access=mmap.ACCESS_READ)

    def _read(self) -> tuple[float, float, int]:
        while True:
            seq0, t, speed, flags = CLOCK_RECORD.unpack(self._map[:])
            if seq0 % 2 == 0:
                (seq1,) = struct.unpack("<Q", self._map[0:8])
                if seq1 == seq0:
                    return t, speed, flags

    def now_s(self) -> float:
        return self._read()[0]

    def fleet_time_s(self) -> float:
        return self._read()[0]

    def speed_factor(self) -> float:
        return self._read()[1]

    def finished(self) -> bool:
        return bool(self._read()[2] & FLAG_FINISHED)

    def sleep_until(self, t_s: float) -> bool:
        last_t = -1.0
        last_progress = time.monotonic()
        while True:
            now, _, flags = self._read()
            if now >= t_s:
                return True
            if flags & FLAG_FINISHED:
                return False
            if now != last_t:
                last_t, last_progress = now, time.monotonic()
            elif time.monotonic() - last_progress > self.STALL_TIMEOUT_S:
                return False
            time.sleep(self.POLL_S)

    def close(self) -> None:
        self._map.close()
        os.close(self._fd)
