"""The sd_notify protocol against real AF_UNIX datagram sockets, and the loop's notify policy."""

from __future__ import annotations

import logging
import os
import socket
import subprocess
import sys
import tempfile
import textwrap
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from onboard.io.sdnotify import SdNotify, ServiceNotifier

pytestmark = pytest.mark.process

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def listener() -> Iterator[tuple[socket.socket, str]]:
    """A service manager's end: a bound datagram socket and the NOTIFY_SOCKET naming it."""
    # A short directory: sun_path holds 108 bytes, pytest's tmp_path can be longer.
    with tempfile.TemporaryDirectory(prefix="sdn") as tmp:
        path = os.path.join(tmp, "notify")
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        sock.bind(path)
        yield sock, path
        sock.close()


def drain(sock: socket.socket) -> list[str]:
    out = []
    while True:
        try:
            out.append(sock.recv(4096, socket.MSG_DONTWAIT).decode())
        except BlockingIOError:
            return out


def test_unset_notify_socket_is_a_silent_no_op() -> None:
    sd = SdNotify.from_env({})
    assert not sd.enabled and sd.watchdog_interval_s is None
    assert sd.notify("READY=1") is False
    sd.ready()
    sd.status("x")
    sd.watchdog()
    sd.stopping()
    notifier = ServiceNotifier(sd)
    notifier.tick(0.0, True, True, "running")
    notifier.stopping("bye")
    sd.close()


def test_path_socket_gets_one_datagram_per_notify(listener: tuple[socket.socket, str]) -> None:
    sock, path = listener
    sd = SdNotify.from_env({"NOTIFY_SOCKET": path})
    assert sd.enabled and sd.watchdog_interval_s is None
    assert sd.notify("READY=1", "STATUS=up")
    sd.status("two\nlines  here")
    sd.watchdog()
    sd.stopping()
    assert drain(sock) == [
        "READY=1\nSTATUS=up",
        "STATUS=two lines here",
        "WATCHDOG=1",
        "STOPPING=1",
    ]
    sd.close()
    assert sd.notify("READY=1") is False  # closed: a no-op


def test_abstract_namespace_socket() -> None:
    name = f"usv-sdnotify-test-{uuid.uuid4().hex}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    try:
        sd = SdNotify.from_env({"NOTIFY_SOCKET": "@" + name})
        sd.ready()
        assert drain(sock) == ["READY=1"]
        sd.close()
    finally:
        sock.close()


@pytest.mark.parametrize(
    ("env", "expected"),
    [
        ({"WATCHDOG_USEC": "5000000"}, 5.0),
        ({"WATCHDOG_USEC": "5000000", "WATCHDOG_PID": "4242"}, 5.0),
        ({"WATCHDOG_USEC": "5000000", "WATCHDOG_PID": "1"}, None),  # someone else's watchdog
        ({"WATCHDOG_USEC": "0"}, None),
        ({"WATCHDOG_USEC": "soon"}, None),
        ({"WATCHDOG_USEC": "5000000", "WATCHDOG_PID": "x"}, None),
        ({}, None),
    ],
)
def test_watchdog_interval_follows_sd_watchdog_enabled(
    listener: tuple[socket.socket, str], env: dict[str, str], expected: float | None
) -> None:
    sd = SdNotify.from_env({"NOTIFY_SOCKET": listener[1], **env}, pid=4242)
    assert sd.watchdog_interval_s == expected
    sd.close()


def test_not_a_socket_address_disables() -> None:
    assert not SdNotify.from_env({"NOTIFY_SOCKET": "vsock:2:1234"}).enabled


def test_send_failure_never_raises_and_logs_once(caplog: pytest.LogCaptureFixture) -> None:
    with tempfile.TemporaryDirectory(prefix="sdn") as tmp:
        sd = SdNotify.from_env({"NOTIFY_SOCKET": os.path.join(tmp, "nobody-listens")})
        with caplog.at_level(logging.WARNING, logger="usv.sdnotify"):
            assert [sd.notify("WATCHDOG=1") for _ in range(3)] == [False, False, False]
        assert len(caplog.records) == 1
        sd.close()


def test_full_queue_drops_instead_of_blocking(listener: tuple[socket.socket, str]) -> None:
    """A manager that does not read (hung PID 1) must not stall the control loop."""
    sd = SdNotify.from_env({"NOTIFY_SOCKET": listener[1]})
    results = [sd.notify("WATCHDOG=1") for _ in range(2000)]
    assert results[0] and not results[-1]
    sd.close()


# Ticks at 16 Hz, a 1 s watchdog: every time below is exact in binary floating point.
DT = 1 / 16


def run_ticks(
    notifier: ServiceNotifier,
    sock: socket.socket,
    t0: float,
    t1: float,
    on_time: bool,
    ready: bool,
    status: str,
) -> list[tuple[float, str]]:
    got = []
    t = t0
    while t < t1:
        notifier.tick(t, on_time, ready, status)
        got += [(t, d) for d in drain(sock)]
        t += DT
    return got


def test_service_notifier_datagrams(listener: tuple[socket.socket, str]) -> None:
    sock, path = listener
    sd = SdNotify.from_env({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "1000000"})
    n = ServiceNotifier(sd, status_interval_s=1.0, start_extend_s=6.0)

    # Start-up, not ready yet: pings every 0.5 s, start timeout extended every 2 s.
    got = run_ticks(n, sock, 0.0, 2.5, on_time=True, ready=False, status="waiting for GNSS fix")
    assert got == [
        (0.0, "WATCHDOG=1\nEXTEND_TIMEOUT_USEC=6000000\nSTATUS=waiting for GNSS fix"),
        (0.5, "WATCHDOG=1"),
        (1.0, "WATCHDOG=1"),
        (1.5, "WATCHDOG=1"),
        (2.0, "WATCHDOG=1\nEXTEND_TIMEOUT_USEC=6000000"),
    ]

    # Ready: READY=1 at once, in one datagram with the ping and the new status.
    got = run_ticks(n, sock, 2.5, 4.0, on_time=True, ready=True, status="engaged")
    assert got == [
        (2.5, "READY=1\nWATCHDOG=1\nSTATUS=engaged"),
        (3.0, "WATCHDOG=1"),
        (3.5, "WATCHDOG=1"),
    ]

    # A status that changes every tick is sent at most once a second, the latest value.
    got = []
    t = 4.0
    for k in range(24):
        n.tick(t, True, True, f"xte {k}")
        got += [(t, d) for d in drain(sock)]
        t += DT
    assert got == [
        (4.0, "WATCHDOG=1\nSTATUS=xte 0"),
        (4.5, "WATCHDOG=1"),
        (5.0, "WATCHDOG=1\nSTATUS=xte 16"),
    ]

    # A starved loop (every tick late past the overrun fault): no more WATCHDOG=1, so systemd
    # kills it after WatchdogSec; status changes still go out.
    got = run_ticks(n, sock, 5.5, 8.0, on_time=False, ready=True, status="overrun")
    assert got == [(6.0, "STATUS=overrun")]

    # On time again: pinging resumes on the first on-time tick. READY=1 is never repeated.
    got = run_ticks(n, sock, 8.0, 8.5, on_time=True, ready=True, status="engaged")
    assert got == [(8.0, "WATCHDOG=1\nSTATUS=engaged")]

    n.stopping("stopping: SIGTERM")
    assert drain(sock) == ["STOPPING=1\nSTATUS=stopping: SIGTERM"]
    sd.close()


def test_no_watchdog_configured_sends_no_pings(listener: tuple[socket.socket, str]) -> None:
    sock, path = listener
    n = ServiceNotifier(SdNotify.from_env({"NOTIFY_SOCKET": path}), start_extend_s=3.0)
    got = run_ticks(n, sock, 0.0, 1.5, on_time=True, ready=False, status="starting")
    assert got == [
        (0.0, "EXTEND_TIMEOUT_USEC=3000000\nSTATUS=starting"),
        (1.0, "EXTEND_TIMEOUT_USEC=3000000"),
    ]
    got = run_ticks(n, sock, 1.5, 3.0, on_time=True, ready=True, status="starting")
    assert got == [(1.5, "READY=1")]


CHILD = textwrap.dedent(
    """
    import time
    from onboard.io.sdnotify import SdNotify, ServiceNotifier

    notifier = ServiceNotifier(SdNotify.from_env(), status_interval_s=0.05)
    end = time.monotonic() + 1.0
    while time.monotonic() < end:  # a real 50 Hz loop, on time
        notifier.tick(time.monotonic(), True, True, "engaged")
        time.sleep(0.02)
    notifier.sd.status("stalled")  # marker: the loop stops calling tick from here on
    time.sleep(60)  # hung: a blocking read that never returns
    """
)


def test_a_hung_process_stops_pinging(listener: tuple[socket.socket, str]) -> None:
    sock, path = listener
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NOTIFY_", "WATCHDOG_"))}
    env.update(NOTIFY_SOCKET=path, WATCHDOG_USEC="200000")  # pings at most every 0.1 s
    child = subprocess.Popen([sys.executable, "-c", CHILD], cwd=REPO, env=env)
    try:
        sock.settimeout(30.0)  # generous bound for a slow start (imports); never hit normally
        datagrams: list[tuple[float, str]] = []
        while True:
            data = sock.recv(4096).decode()
            datagrams.append((time.monotonic(), data))
            if data == "STATUS=stalled":
                break
        fields = [f for _, d in datagrams for f in d.split("\n")]
        assert fields.count("READY=1") == 1
        pings = [t for t, d in datagrams if "WATCHDOG=1" in d.split("\n")]
        assert len(pings) >= 5  # about 10 in the loop's second
        # Hung: nothing more arrives within three watchdog intervals (the manager would have
        # killed it after one).
        sock.settimeout(0.6)
        with pytest.raises(TimeoutError):
            extra = sock.recv(4096)
            pytest.fail(f"a hung loop still sent {extra!r}")
        assert child.poll() is None  # it is alive, just not pinging
    finally:
        child.kill()
        child.wait()


def test_a_datagram_that_could_not_be_sent_is_sent_by_the_next_tick() -> None:
    """READY=1 lost to a manager that was not listening yet must not leave the unit starting."""
    with tempfile.TemporaryDirectory(prefix="sdn") as tmp:
        path = os.path.join(tmp, "notify")
        sd = SdNotify.from_env({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "1000000"})
        n = ServiceNotifier(sd)
        n.tick(0.0, True, True, "engaged")  # nobody listens: not sent
        assert not n.ready_sent
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        sock.bind(path)
        try:
            n.tick(DT, True, True, "engaged")
            assert drain(sock) == ["READY=1\nWATCHDOG=1\nSTATUS=engaged"]
            n.tick(2 * DT, True, True, "engaged")
            assert drain(sock) == []
        finally:
            sock.close()
            sd.close()
