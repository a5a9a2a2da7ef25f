"""usv-onboard under systemd's notify protocol, against a real AF_UNIX datagram socket.

A real `usv-onboard` process drives the emulator's boat over a real pty; the test plays
systemd: it opens NOTIFY_SOCKET, sets WATCHDOG_USEC, and checks READY=1 once the link and a
fix are up, STATUS= lines, WATCHDOG=1 pings from the loop, no pings while the loop is stalled
on purpose (its clock held: the process is alive, its loop cannot tick), pings again after, and
on SIGTERM: STOPPING=1, neutral thrust, records closed, exit 0 within 2 s.

The stall: the onboard process reads its loop clock from a file the test writes, mirroring the
emulator's clock; holding the mirror freezes the loop while the emulator's time goes on.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import yaml

from hil.rig import ship_file_for
from hil.scenario import load_scenario, resolve_mapping
from hil.serve import serve
from onboard.core.schema import deep_merge
from onboard.io.clock import SharedClock, SharedClockWriter
from onboard.io.records import read_rows

pytestmark = pytest.mark.process

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "config" / "scenarios" / "hil-straight.yaml"
SPEED = 2.0
DURATION_S = 60.0


class Mirror:
    """Copies the emulator's clock into the onboard's clock file, unless held."""

    def __init__(self, source: Path, target: Path) -> None:
        self.source = source
        self.writer = SharedClockWriter(target, SPEED)
        self.hold = threading.Event()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        reader = SharedClock(self.source)
        try:
            while not self.stop.is_set():
                if not self.hold.is_set():
                    self.writer.publish(reader.now_s())
                    if reader.finished():
                        self.writer.finish()
                        return
                time.sleep(0.001)
        finally:
            reader.close()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5.0)
        self.writer.close()


class Notifications:
    """The systemd side: a datagram socket, and what arrived on it with wall times."""

    def __init__(self, path: Path) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.got: list[tuple[float, str]] = []

    def wait_for(self, field: str, timeout_s: float) -> float:
        """Wall time at which a datagram with `field` arrived (bounded wait)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.sock.settimeout(max(deadline - time.monotonic(), 0.01))
            try:
                data = self.sock.recv(4096).decode()
            except TimeoutError:
                break
            now = time.monotonic()
            self.got.append((now, data))
            if any(line.startswith(field) for line in data.splitlines()):
                return now
        raise AssertionError(f"no {field!r} within {timeout_s} s; got {self.got[-5:]}")

    def collect(self, duration_s: float) -> list[tuple[float, str]]:
        out = []
        deadline = time.monotonic() + duration_s
        while (left := deadline - time.monotonic()) > 0:
            self.sock.settimeout(left)
            try:
                data = self.sock.recv(4096).decode()
            except TimeoutError:
                break
            out.append((time.monotonic(), data))
        self.got += out
        return out


@contextmanager
def emulator(tmp_path: Path) -> Iterator[tuple[Path, Path, threading.Event]]:
    base, variants = load_scenario(SCENARIO)
    merged = deep_merge(deep_merge(base, variants["noisy"]), {"duration_s": DURATION_S})
    merged["hil"]["speed_factor"] = SPEED
    r = resolve_mapping(SCENARIO, "noisy", merged)
    links, clock = tmp_path / "links", tmp_path / "clock"
    ready, stop = threading.Event(), threading.Event()
    errors: list[BaseException] = []

    def target() -> None:
        try:
            serve(r, tmp_path / "out", links, clock, stop, ready.set)
        except BaseException as exc:
            errors.append(exc)
            ready.set()

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    assert ready.wait(20.0) and not errors, errors
    ship = ship_file_for(r, "usv1", links, tmp_path / "onboard-clock", tmp_path / "records")
    ship["clock"].pop("ack_path")  # no lockstep: the test's mirror owns the onboard's time
    ship_path = tmp_path / "ship.yaml"
    ship_path.write_text(yaml.safe_dump(ship))
    try:
        yield ship_path, clock, stop
    finally:
        stop.set()
        thread.join(30.0)


def test_ready_status_watchdog_stall_and_clean_stop(tmp_path: Path) -> None:
    with emulator(tmp_path) as (ship_path, emulator_clock, _):
        mirror = Mirror(emulator_clock, tmp_path / "onboard-clock")
        notify = Notifications(tmp_path / "notify.sock")
        env = {
            **os.environ,
            "NOTIFY_SOCKET": str(tmp_path / "notify.sock"),
            "WATCHDOG_USEC": "1000000",  # pings every 0.5 s while healthy
        }
        env.pop("WATCHDOG_PID", None)
        proc = subprocess.Popen(
            [sys.executable, "-m", "onboard.app.cli", "--config", str(ship_path)],
            env=env,
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            notify.wait_for("READY=1", 60.0)
            notify.wait_for("STATUS=active", 30.0)
            pings = [t for t, d in notify.collect(3.0) if "WATCHDOG=1" in d]
            assert len(pings) >= 4, notify.got[-10:]  # 0.5 s cadence over 3 s
            # Stall the loop on purpose: its clock stops, the process stays alive.
            mirror.hold.set()
            stalled = notify.collect(2.5)
            assert not [d for _, d in stalled if "WATCHDOG=1" in d], stalled
            assert proc.poll() is None
            mirror.hold.clear()
            notify.wait_for("WATCHDOG=1", 10.0)  # back on time: pings again
            t_term = time.monotonic()
            proc.send_signal(signal.SIGTERM)
            notify.wait_for("STOPPING=1", 5.0)
            code = proc.wait(5.0)
            elapsed = time.monotonic() - t_term
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            mirror.close()
        assert code == 0, proc.stderr.read() if proc.stderr else ""
        assert elapsed <= 2.0, elapsed
        readies = [d for _, d in notify.got if "READY=1" in d]
        assert len(readies) == 1
        statuses = [d for _, d in notify.got if "STATUS=" in d]
        assert any("xte" in s for s in statuses), statuses
        print("last STATUS lines:", *statuses[-3:], sep="\n")  # for the README
    # The run's records are closed and whole: the CSV parses to its last line.
    (run_dir,) = (tmp_path / "records").iterdir()
    header, rows = read_rows(run_dir / "state.csv")
    assert header[0] == "t_s" and len(rows) > 100
    assert rows[-1][2] == "stopping"  # the last row is the neutral-thrust shutdown state
    assert (run_dir / "mavlink.tlog").stat().st_size > 0
    assert "stopped: overruns" in (run_dir / "onboard.log").read_text()


def test_a_stop_request_racing_a_finished_run_leaves_exit_0(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Once `run` has returned, SIGTERM and SIGINT are ignored through interpreter shutdown."""
    import onboard.app.cli
    import onboard.app.loop

    monkeypatch.setattr(onboard.app.loop, "run", lambda *_args: 0)
    saved = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        assert onboard.app.cli.main(["--config", str(ROOT / "config" / "single-boat.yaml")]) == 0
        assert signal.getsignal(signal.SIGTERM) == signal.SIG_IGN
        assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)
