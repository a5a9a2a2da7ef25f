"""The link's problems said plainly (onboard/io/link_health.py): a missing or forbidden serial
device, a port that sends no MAVLink, a flight controller with another system id; when they
are said; and a real usv-onboard saying the first one within 2 s of its start."""

from __future__ import annotations

import logging
import os
import select
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from pymavlink.dialects.v10 import ardupilotmega as mavlink1
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from onboard.io import fc_transport
from onboard.io.fc_transport import serial_open_problem
from onboard.io.link_config import LinkConfig
from onboard.io.link_health import (
    NO_MAVLINK_AFTER_S,
    LinkFacts,
    LinkProblem,
    LinkReporter,
    LinkWatch,
    autopilot_heartbeat_sysid,
)

ROOT = Path(__file__).resolve().parents[1]
CFG = LinkConfig(device="/dev/ttyUSB9", baud=57600)
UP = LinkFacts(None, True, True, 0, 0, False)


class _Sink:
    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, buf: bytes) -> None:
        self.frames.append(bytes(buf))


def _heartbeat(
    sysid: int, mav_type: int = mavlink2.MAV_TYPE_SURFACE_BOAT, v1: bool = False
) -> bytes:
    sink = _Sink()
    mav = (mavlink1 if v1 else mavlink2).MAVLink(sink, srcSystem=sysid, srcComponent=1)
    autopilot = (
        mavlink2.MAV_AUTOPILOT_INVALID
        if mav_type == mavlink2.MAV_TYPE_GCS
        else mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA
    )
    mav.heartbeat_send(mav_type, autopilot, 0, 0, mavlink2.MAV_STATE_ACTIVE)
    return sink.frames[0]


def test_a_vehicle_heartbeat_is_told_by_its_bytes() -> None:
    assert autopilot_heartbeat_sysid(_heartbeat(7)) == (7, 1)
    assert _heartbeat(3, v1=True)[0] == 0xFE
    assert autopilot_heartbeat_sysid(_heartbeat(3, v1=True)) == (3, 1)
    assert autopilot_heartbeat_sysid(_heartbeat(7, mavlink2.MAV_TYPE_GCS)) is None
    sink = _Sink()
    mavlink2.MAVLink(sink, srcSystem=7, srcComponent=1).system_time_send(1, 2)
    assert autopilot_heartbeat_sysid(sink.frames[0]) is None
    assert autopilot_heartbeat_sysid(b"\xfd\x00") is None


def test_a_device_that_does_not_open_is_named_with_the_reason() -> None:
    watch = LinkWatch(CFG)
    facts = LinkFacts("no such device", False, True, 0, 0, False)
    problem = watch.problem(0.0, facts)
    assert problem is not None
    assert problem.text == "/dev/ttyUSB9: no such device, retrying every 1 s"
    assert problem.fixed == "/dev/ttyUSB9: opened"


def test_an_open_port_without_mavlink_suggests_the_baud() -> None:
    watch = LinkWatch(CFG)
    assert watch.problem(0.0, UP) is None
    assert watch.problem(NO_MAVLINK_AFTER_S - 0.1, UP) is None  # not yet: the FC may be booting
    garbled = LinkFacts(None, True, True, 2311, 0, False)
    problem = watch.problem(NO_MAVLINK_AFTER_S, garbled)
    assert problem is not None and problem.key == "no-mavlink"
    assert problem.text.startswith(
        "no MAVLink from /dev/ttyUSB9 in 5 s (2311 bytes, not one valid frame): wrong baud?"
    )
    assert "link.baud is 57600" in problem.text
    silent = LinkWatch(CFG)
    silent.problem(0.0, UP)
    text = getattr(silent.problem(12.0, UP), "text", "")
    assert text == (
        "no MAVLink from /dev/ttyUSB9 in 12 s (nothing received): flight controller off, "
        "wrong port or wrong baud?"
    )
    # Valid frames keep it quiet, and so does a live flight controller.
    talking = LinkWatch(CFG)
    for k in range(20):
        assert talking.problem(float(k), LinkFacts(None, True, True, 100 * k, k, False)) is None
    assert LinkWatch(CFG).problem(60.0, LinkFacts(None, True, True, 0, 0, True)) is None


def test_a_flight_controller_with_another_system_id_names_both() -> None:
    watch = LinkWatch(CFG)
    watch.on_frame(_heartbeat(1, mavlink2.MAV_TYPE_GCS))  # not an autopilot: ignored
    assert watch.problem(0.0, LinkFacts(None, True, True, 30, 1, False)) is None
    watch.on_frame(_heartbeat(7))
    problem = watch.problem(0.5, LinkFacts(None, True, True, 60, 2, False))
    assert problem is not None
    assert problem.text.startswith(
        "/dev/ttyUSB9: the flight controller answers as system 7, but link.target_system is 1"
    )
    assert watch.problem(1.0, LinkFacts(None, True, True, 90, 3, True)) is None  # ours answers


def test_a_problem_is_said_at_once_reminded_slowly_and_cleared_once() -> None:
    reporter = LinkReporter(reminder_interval_s=30.0)
    missing = LinkProblem("open:no such device", "/dev/x: no such device", "/dev/x: opened")
    said: list[tuple[float, tuple[int, str]]] = []
    for k in range(1300):  # 65 s at 20 Hz
        t = k * 0.05
        said += [(t, line) for line in reporter.update(t, missing)]
    assert said == [
        (0.0, (logging.WARNING, "link: /dev/x: no such device")),
        (pytest.approx(30.0), (logging.WARNING, "link: /dev/x: no such device (for 30 s)")),
        (pytest.approx(60.0), (logging.WARNING, "link: /dev/x: no such device (for 60 s)")),
    ]
    assert reporter.status("starting: waiting | fence none") == (
        "link: /dev/x: no such device | starting: waiting | fence none"
    )
    denied = LinkProblem("open:permission denied", "/dev/x: permission denied", "/dev/x: opened")
    assert reporter.update(65.0, denied) == [(logging.WARNING, "link: /dev/x: permission denied")]
    assert reporter.update(66.0, None) == [(logging.INFO, "link: /dev/x: opened")]
    assert reporter.update(67.0, None) == []
    assert reporter.status("active") == "active"


def test_why_a_serial_device_does_not_open(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    assert serial_open_problem(str(tmp_path / "ttyUSB9")) == "no such device"
    (tmp_path / "file").write_text("")
    assert serial_open_problem(str(tmp_path / "file" / "ttyUSB9")) == "no such device"
    assert serial_open_problem(str(tmp_path / "file")).startswith("not a serial device")
    assert serial_open_problem("/dev/null").startswith("not a serial port")

    # A device the user may not open (faked: the tests may run as root, who may open anything).
    real_stat = os.stat

    class Denied:
        st_mode = real_stat("/dev/null").st_mode  # a character device
        st_gid = 4242  # a group this process is not in

    def no_open(*_args: Any) -> int:
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(fc_transport.os, "stat", lambda _p: Denied())
    monkeypatch.setattr(fc_transport.os, "open", no_open)
    monkeypatch.setattr(fc_transport.os, "getgroups", lambda: [])
    monkeypatch.setattr(fc_transport.os, "getegid", lambda: 0)
    problem = serial_open_problem("/dev/ttyUSB0")
    assert problem.startswith("permission denied: user ") and "not in group " in problem
    assert "usermod -aG" in problem


@pytest.mark.process
def test_a_port_of_garbage_then_another_system_id_through_a_real_link(tmp_path: Path) -> None:
    """A real FlightControllerLink on a pty: wrong-baud garbage, then a heartbeat from system 7."""
    from hil.transport import PtyTransport
    from onboard.io.link_health import LinkMonitor
    from onboard.io.mavlink_link import FlightControllerLink

    path = tmp_path / "fc"
    with PtyTransport(path) as fc:
        link = FlightControllerLink(LinkConfig(device=str(path)))
        link.open()
        monitor = LinkMonitor(link)
        said: list[str] = []
        try:
            t = 0.0
            deadline = time.monotonic() + 20.0
            while not any("wrong baud?" in line for line in said):
                t += 0.05
                fc.write(bytes(range(0x20, 0x60)))  # what MAVLink at another baud looks like
                fd = link.fileno()
                if fd is not None:
                    select.select([fd], [], [], 0.002)
                link.poll(t)
                said += [line for _, line in monitor.update(t)]
                assert t < 10.0 and time.monotonic() < deadline, said
            assert said[0].startswith(f"link: no MAVLink from {path} in 5 s (")
            while not any("system 7" in line for line in said):
                t += 0.05
                fc.write(_heartbeat(7))
                fd = link.fileno()
                if fd is not None:
                    select.select([fd], [], [], 0.002)
                link.poll(t)
                said += [line for _, line in monitor.update(t)]
                assert t < 20.0 and time.monotonic() < deadline, said
            assert "answers as system 7, but link.target_system is 1" in said[-1]
            assert monitor.status("starting").startswith(f"link: {path}: the flight controller")
        finally:
            link.close()


@pytest.mark.process
def test_usv_onboard_names_a_missing_device_within_2_s(tmp_path: Path) -> None:
    """The log line and systemd's STATUS name the device and the reason, early."""
    data: dict[str, Any] = yaml.safe_load((ROOT / "config" / "single-boat.yaml").read_text())
    data["vessel"] = str(ROOT / "config" / "vessels" / "paper-model.yaml")
    device = tmp_path / "ttyUSB9"
    data["link"]["device"] = str(device)
    data["records"] = {"dir": str(tmp_path / "records")}
    ship = tmp_path / "ship.yaml"
    ship.write_text(yaml.safe_dump(data))
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(tmp_path / "notify.sock"))
    env = {**os.environ, "NOTIFY_SOCKET": str(tmp_path / "notify.sock")}
    proc = subprocess.Popen(
        [sys.executable, "-m", "onboard.app.cli", "--config", str(ship)],
        env=env, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    expected = f"link: {device}: no such device, retrying every 1 s"
    try:
        assert proc.stderr is not None
        started = said = None
        deadline = time.monotonic() + 30.0
        while said is None:
            ready, _, _ = select.select([proc.stderr], [], [], max(deadline - time.monotonic(), 0))
            assert ready and time.monotonic() < deadline, "no link line from usv-onboard"
            line = proc.stderr.readline()
            assert line, "usv-onboard exited"
            if "records in" in line:
                started = time.monotonic()
            if expected in line:
                said = time.monotonic()
        assert started is not None and said - started <= 2.0, said - started
        status = ""
        while expected not in status:
            sock.settimeout(max(deadline - time.monotonic(), 0.01))
            data_ = sock.recv(4096).decode()
            status = next((f for f in data_.splitlines() if f.startswith("STATUS=")), status)
        assert status.startswith(f"STATUS={expected} | starting")
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10.0) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        sock.close()
