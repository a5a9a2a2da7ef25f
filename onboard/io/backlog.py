"""A frame-aligned write backlog for a non-blocking file descriptor. Never blocks.

Used by the onboard link's serial port and by the emulator's pty and serial transports. A
blocked write would stall the control loop (onboard) or simulated time (the emulator), so
bytes go to the non-blocking fd straight away and what the fd will not take now waits here.
Each ``write`` call is one unit (a frame, or a tick's frames): it is queued whole or dropped
whole, counted, when the backlog would exceed its cap, and a unit partly written is finished
before anything after it goes. A reader that never drains sees whole frames go missing, never
half frames that would cost the next good one too.

Counters (through the ``count`` callback): ``tx_bytes`` written to the fd,
``tx_dropped_chunks``/``tx_dropped_bytes`` for units refused, ``tx_error_<ERRNO>`` for a write
error other than EAGAIN (the data is kept: EIO on a pty with no reader passes).
"""

from __future__ import annotations

import errno
import os
from collections.abc import Callable


class WriteBacklog:
    def __init__(self, max_bytes: int, count: Callable[[str, int], None]) -> None:
        if max_bytes <= 0:
            raise ValueError(f"backlog max_bytes must be > 0, got {max_bytes}")
        self.max_bytes = max_bytes
        self._pending = bytearray()
        self._count = count

    @property
    def pending_bytes(self) -> int:
        return len(self._pending)

    def write(self, fd: int, data: bytes) -> bool:
        """Queue ``data`` as one unit and write what the fd takes; False if it was dropped."""
        self.flush(fd)
        if not data:
            return True
        if len(self._pending) + len(data) > self.max_bytes:
            self._count("tx_dropped_chunks", 1)
            self._count("tx_dropped_bytes", len(data))
            return False
        self._pending += data
        self.flush(fd)
        return True

    def flush(self, fd: int) -> None:
        """Write what the fd takes now."""
        while self._pending:
            try:
                n = os.write(fd, self._pending)
            except BlockingIOError:
                return
            except OSError as exc:
                self._count(f"tx_error_{errno.errorcode.get(exc.errno or 0, exc.errno)}", 1)
                return
            if n <= 0:
                return
            self._count("tx_bytes", n)
            del self._pending[:n]

    def clear(self) -> int:
        """Forget everything queued (the fd it was meant for is gone); the bytes dropped."""
        n = len(self._pending)
        self._pending.clear()
        return n
