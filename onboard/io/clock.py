"""Where the loop's time comes from (docs/design.md §5).

- At sea: `MonotonicClock`. Loop time is the monotonic clock; fleet time (timestamps that leave
  the boat) is the system's UTC, which the companion computer disciplines from GNSS (chrony with
  the flight controller's GPS time or a PPS line; see docs/deployment.md "Time").
- On the bench: `SharedClock`. The emulator owns simulated time and publishes it in a small
  memory-mapped file of its own (not over the MAVLink link: when the link is cut, time must go on,
  or no link-loss watchdog could ever fire). Loop time and fleet time are both that clock.

Lockstep on the bench: this machine's scheduler stalls a process for up to ~100 ms now and then,
which at 10x would look like a second of lost time to the onboard loop. So each onboard process
acknowledges every tick in a file of its own (`ack_path`, same record format), and the emulator
does not run more than about one control period ahead of a RESPONSIVE onboard process. One that
has not acknowledged for half a wall second (killed, stopped, hung) is not waited for: time goes
on through every fault.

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

    def tick_done(self, t_s: float) -> None:
        """The loop finished its tick of time t_s (the bench's lockstep; a no-op at sea)."""
        ...

    def speed_factor(self) -> float:
        """Loop seconds per wall second: 1 at sea; the rig's factor on the bench (docs/design.md
        §5)."""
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

    def tick_done(self, t_s: float) -> None:
        pass

    def speed_factor(self) -> float:
        return 1.0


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
        self._last = 0.0

    def publish(self, sim_time_s: float) -> None:
        self._seq += 1  # odd: update in progress
        self._map[0:8] = struct.pack("<Q", self._seq)
        self._map[8:] = CLOCK_RECORD.pack(0, sim_time_s, self.speed_factor, self._flags)[8:]
        self._seq += 1
        self._map[0:8] = struct.pack("<Q", self._seq)
        self._last = sim_time_s

    def finish(self) -> None:
        self._flags |= FLAG_FINISHED
        self.publish(self._last)

    def close(self) -> None:
        self._map.close()
        os.close(self._fd)


class SharedClock:
    """An onboard process's side on the bench: reads the rig's simulated time."""

    POLL_S = 0.0002
    STALL_TIMEOUT_S = 30.0  # wall seconds without progress before the clock counts as stopped

    def __init__(self, path: str | Path, ack_path: str | Path | None = None) -> None:
        self.path = Path(path)
        self._fd = os.open(self.path, os.O_RDONLY)
        self._map = mmap.mmap(self._fd, CLOCK_RECORD.size, access=mmap.ACCESS_READ)
        self._ack = SharedClockWriter(ack_path, 0.0) if ack_path else None

    def tick_done(self, t_s: float) -> None:
        if self._ack is not None:
            self._ack.publish(t_s)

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
            now, speed, flags = self._read()
            if now >= t_s:
                return True
            if flags & FLAG_FINISHED:
                return False
            if now != last_t:
                last_t, last_progress = now, time.monotonic()
            elif time.monotonic() - last_progress > self.STALL_TIMEOUT_S:
                return False
            # Sleep half the wall time still expected, then look again: a fixed fine poll cost
            # each process ~10 % of a core, which five boats on two cores cannot afford.
            expected_wall_s = (t_s - now) / speed if speed > 0.0 else 0.0
            time.sleep(min(max(0.5 * expected_wall_s, self.POLL_S), 0.05))

    def close(self) -> None:
        self._map.close()
        os.close(self._fd)
        if self._ack is not None:
            self._ack.close()


def ack_path_for(clock_path: str | Path, boat_id: str) -> Path:
    """Where a boat's onboard process acknowledges its ticks on the bench (the lockstep)."""
    p = Path(clock_path)
    return p.with_name(f"{p.name}.{boat_id}.ack")


class AckFollower:
    """The emulator's side of the lockstep with one onboard process.

    `wait_until(t)` returns once the onboard process has acknowledged a tick no older than
    `t - lead_s`, or at once if it has no ack file yet, or once it has been silent for
    `stall_wall_s` of wall time (killed, stopped or hung: time must go on through faults).
    """

    STALL_WALL_S = 0.5
    POLL_S = 0.0002

    def __init__(self, path: Path) -> None:
        self.path = path
        self._reader: SharedClock | None = None
        self._inode = -1
        self._last = -1.0
        self._last_change_wall = time.monotonic()
        self.waits = 0

    def _open(self) -> bool:
        try:
            inode = os.stat(self.path).st_ino
            if self._reader is not None and inode == self._inode:
                return True
            reader = SharedClock(self.path)  # a restarted process writes a new file
        except (OSError, ValueError):
            return False
        if self._reader is not None:
            self._reader.close()
        self._reader, self._inode = reader, inode
        self._last_change_wall = time.monotonic()
        return True

    def started(self) -> bool:
        """The onboard process has created its ack file, i.e. its loop is running."""
        return self._reader is not None or self._open()

    def wait_until(self, t_s: float, lead_s: float) -> None:
        if self._reader is None and not self._open():
            return
        waited = False
        while True:
            assert self._reader is not None
            acked = self._reader.now_s()
            if acked >= t_s - lead_s:
                break
            now = time.monotonic()
            if acked != self._last:
                self._last, self._last_change_wall = acked, now
            elif now - self._last_change_wall > self.STALL_WALL_S:
                self._open()  # silent: perhaps restarted under a new file; do not wait
                break
            waited = True
            time.sleep(self.POLL_S)
        self.waits += waited

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None
