"""Non-blocking byte transports for the flight-controller emulator.

The emulator owns simulated time and must keep running through every fault, so nothing here
ever blocks: writes queue whole chunks (each ``write`` call is one unit, normally one frame) up
to a backlog cap and drop new chunks, counted, once backlogged; reads return what is there now,
possibly nothing. The backlog is :class:`onboard.io.backlog.WriteBacklog`, the one the onboard
link's serial port uses too. A pty holds only a few KB unread and has no baud limit, so a
stalled reader fills it quickly: that is the case the backlog cap is for.
"""

from __future__ import annotations

import abc
import contextlib
import errno
import os
import socket
import tty
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import Any, Protocol, Self

from onboard.io.backlog import WriteBacklog

_READ_CHUNK_BYTES = 65536


class ByteTransport(Protocol):
    counters: dict[str, int]

    def write(self, data: bytes) -> bool: ...

    def read(self) -> bytes: ...

    def close(self) -> None: ...


def _counting(counters: dict[str, int]) -> Callable[[str, int], None]:
    def count(key: str, n: int) -> None:
        counters[key] = counters.get(key, 0) + n

    return count


def _read_fd(fd: int, counters: dict[str, int]) -> bytes:
    chunks: list[bytes] = []
    while True:
        try:
            chunk = os.read(fd, _READ_CHUNK_BYTES)
        except BlockingIOError:
            break
        except OSError as exc:
            key = f"rx_error_{errno.errorcode.get(exc.errno or 0, exc.errno)}"
            counters[key] = counters.get(key, 0) + 1
            break
        if not chunk:
            break
        chunks.append(chunk)
        if len(chunk) < _READ_CHUNK_BYTES:
            break
    data = b"".join(chunks)
    counters["rx_bytes"] = counters.get("rx_bytes", 0) + len(data)
    return data


class _Closing(abc.ABC):
    """`with transport:` closes it on every exit path."""

    @abc.abstractmethod
    def close(self) -> None: ...

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class PtyTransport(_Closing):
    """A pseudo-terminal pair: the emulator keeps the master, the onboard process opens the
    slave through a stable symlink (e.g. ``/tmp/usv1-fc``) as if it were ``/dev/ttyACM0``."""

    def __init__(self, link_path: str | Path, backlog_max_bytes: int = 16384) -> None:
        self.counters: dict[str, int] = {}
        self.link_path = Path(link_path)
        self._backlog = WriteBacklog(backlog_max_bytes, _counting(self.counters))
        master_fd, slave_fd = os.openpty()
        try:
            # Raw: no echo, no line editing, no CR/LF translation of binary frames.
            tty.setraw(slave_fd)
            os.set_blocking(master_fd, False)
            self.slave_name = os.ttyname(slave_fd)
            self._make_link()
        except BaseException:
            os.close(master_fd)
            os.close(slave_fd)
            raise
        self._master_fd: int | None = master_fd
        # We hold the slave open too, so the master never reads EIO while the onboard side is
        # not connected (between restarts): the emulator runs on regardless.
        self._slave_fd: int | None = slave_fd

    def _make_link(self) -> None:
        if self.link_path.exists() and not self.link_path.is_symlink():
            raise FileExistsError(f"{self.link_path} exists and is not a symlink; not replacing it")
        tmp = self.link_path.with_name(f".{self.link_path.name}.{os.getpid()}.tmp")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        os.symlink(self.slave_name, tmp)
        os.replace(tmp, self.link_path)  # atomic: a reader never sees a missing link

    def fileno(self) -> int:
        """The master fd, for select()."""
        if self._master_fd is None:
            raise ValueError("transport is closed")
        return self._master_fd

    @property
    def backlog_bytes(self) -> int:
        return self._backlog.pending_bytes

    def write(self, data: bytes) -> bool:
        """Queue one chunk; False if dropped because the backlog is full. Never blocks."""
        if self._master_fd is None:
            return False
        return self._backlog.write(self._master_fd, data)

    def flush(self) -> None:
        if self._master_fd is not None:
            self._backlog.flush(self._master_fd)

    def read(self) -> bytes:
        """Whatever the onboard side has written, possibly b''. Never blocks."""
        if self._master_fd is None:
            return b""
        return _read_fd(self._master_fd, self.counters)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            if os.readlink(self.link_path) == self.slave_name:
                self.link_path.unlink()
        for fd in (self._master_fd, self._slave_fd):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master_fd = self._slave_fd = None


class UdpTransport(_Closing):
    """Datagrams to and from the onboard side. Bind with ``bind``; send to ``remote``, or, when
    it is None, to whoever sent the last datagram (like ``udpin:`` in mavutil)."""

    def __init__(
        self,
        bind: tuple[str, int] | None = None,
        remote: tuple[str, int] | None = None,
        max_datagrams_per_read: int = 256,
    ) -> None:
        if bind is None and remote is None:
            raise ValueError("UdpTransport needs bind, remote or both")
        self.counters: dict[str, int] = {}
        self.remote = remote
        self._fixed_remote = remote is not None
        self._max_datagrams = max_datagrams_per_read
        self._sock: socket.socket | None = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        if bind is not None:
            self._sock.bind(bind)

    @property
    def address(self) -> tuple[str, int]:
        if self._sock is None:
            raise ValueError("transport is closed")
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    def fileno(self) -> int:
        """The socket fd, for select()."""
        if self._sock is None:
            raise ValueError("transport is closed")
        return self._sock.fileno()

    def _count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    def write(self, data: bytes) -> bool:
        if self._sock is None or self.remote is None or not data:
            if data:
                self._count("tx_no_peer_bytes", len(data))
            return False
        try:
            self._sock.sendto(data, self.remote)
        except (BlockingIOError, OSError):
            # A full socket buffer or ICMP port unreachable: drop, the link is lossy anyway.
            self._count("tx_dropped_chunks")
            return False
        self._count("tx_bytes", len(data))
        return True

    def read(self) -> bytes:
        if self._sock is None:
            return b""
        chunks: list[bytes] = []
        for _ in range(self._max_datagrams):
            try:
                data, addr = self._sock.recvfrom(_READ_CHUNK_BYTES)
            except (BlockingIOError, OSError):
                break
            if not self._fixed_remote:
                self.remote = (str(addr[0]), int(addr[1]))
            chunks.append(data)
        joined = b"".join(chunks)
        self._count("rx_bytes", len(joined))
        return joined

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


class SerialTransport(_Closing):
    """A real serial port (bench cable to a companion computer), via pyserial, non-blocking."""

    def __init__(self, device: str, baud: int = 921600, backlog_max_bytes: int = 16384) -> None:
        import serial  # only needed on the bench

        self.counters: dict[str, int] = {}
        self._backlog = WriteBacklog(backlog_max_bytes, _counting(self.counters))
        self._port: Any = serial.Serial(device, baud, timeout=0, write_timeout=None)
        self._fd: int | None = self._port.fileno()
        if self._fd is not None:
            os.set_blocking(self._fd, False)

    def write(self, data: bytes) -> bool:
        if self._fd is None:
            return False
        return self._backlog.write(self._fd, data)

    def read(self) -> bytes:
        if self._fd is None:
            return b""
        return _read_fd(self._fd, self.counters)

    def close(self) -> None:
        if self._fd is not None:
            with contextlib.suppress(Exception):
                self._port.close()
            self._fd = None
