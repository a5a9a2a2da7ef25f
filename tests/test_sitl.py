"""usv-onboard against ArduPilot's own Rover firmware in software-in-the-loop (the motorboat
frame): what the emulator models, checked on the real thing. Rover boots disarmed and refuses to
arm with the sticks off neutral, so usv-onboard must hold neutral until an operator arms; it
turns off the default streams it does not read; an operator's arm from a ground station on
another port is accepted; then it drives the boat.

Needs the SITL build at ../shared/ardupilot-sitl (a development machine's, not a user's): the
test is skipped where it is absent. Runs at 1x wall time (about a minute).
"""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml

from onboard.io.link_config import UNUSED_ROVER_STREAM_IDS

pytestmark = pytest.mark.process

ROOT = Path(__file__).resolve().parents[1]
SITL = ROOT.parent / "shared" / "ardupilot-sitl"
HOME = (63.44, 10.40)  # where the SITL boat starts


def _wait(what: str, cond: Callable[[], bool], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, f"not within {timeout_s} s: {what}"
        time.sleep(0.1)


@pytest.mark.skipif(not (SITL / "ardurover").exists(), reason="no ArduPilot SITL build here")
def test_usv_onboard_holds_neutral_while_disarmed_and_drives_once_armed(tmp_path: Path) -> None:
    from pymavlink import mavutil

    instance = 7  # ports 5760 + 10 I, 5762 + 10 I
    serial0, serial1 = 5760 + 10 * instance, 5762 + 10 * instance
    sitl = subprocess.Popen(
        [str(SITL / "ardurover"), "--model", "motorboat", "--home", f"{HOME[0]},{HOME[1]},0,0",
         f"-I{instance}", "--serial0", "tcp:0",
         "--defaults", f"{SITL / 'rover.parm'},{SITL / 'motorboat.parm'}"],
        cwd=tmp_path, stdout=(tmp_path / "sitl.log").open("w"), stderr=subprocess.STDOUT,
    )  # fmt: skip
    onboard: subprocess.Popen[bytes] | None = None
    try:
        ship = yaml.safe_load((ROOT / "config" / "single-boat.yaml").read_text())
        ship["vessel"] = str(ROOT / "config" / ship["vessel"])
        ship["datum"] = {"lat0_deg": HOME[0], "lon0_deg": HOME[1]}
        ship["path"] = {"waypoints": [[0, 0], [0, 2000]]}
        ship["mission"] = {"speed_mps": 1.0}
        ship["link"].update(
            device=f"tcp:127.0.0.1:{serial0}",
            # SITL's RC1 and RC3 span 1000-2000 us (rover.parm).
            steering_channel={"min_us": 1000, "trim_us": 1500, "max_us": 2000},
            throttle_channel={"min_us": 1000, "trim_us": 1500, "max_us": 2000},
        )
        ship["records"] = {"dir": str(tmp_path / "records")}
        (tmp_path / "ship.yaml").write_text(yaml.safe_dump(ship))
        _wait("SITL's serial0", lambda: _listening(serial0), 30.0)
        gcs: Any = mavutil.mavlink_connection(
            f"tcp:127.0.0.1:{serial1}", source_system=254, source_component=190
        )
        gcs.wait_heartbeat(timeout=30)
        onboard = subprocess.Popen(
            [sys.executable, "-m", "onboard.app.cli", "--config", str(tmp_path / "ship.yaml")],
            stdout=(tmp_path / "onboard.log").open("w"), stderr=subprocess.STDOUT,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )  # fmt: skip
        texts: list[str] = []
        servo: list[tuple[int, int]] = []

        def pump() -> None:
            while (msg := gcs.recv_match(blocking=False)) is not None:
                if msg.get_type() == "STATUSTEXT" and msg.get_srcSystem() == 255:
                    texts.append(msg.text)
                elif msg.get_type() == "SERVO_OUTPUT_RAW":
                    servo.append((msg.servo1_raw, msg.servo3_raw))

        gcs.mav.request_data_stream_send(1, 1, mavutil.mavlink.MAV_DATA_STREAM_ALL, 4, 1)
        _wait(
            "usv-onboard disarmed", lambda: (pump(), any("disarmed" in t for t in texts))[1], 60.0
        )
        servo.clear()
        _wait("servo reports", lambda: (pump(), len(servo) >= 8)[1], 10.0)
        assert set(servo) == {(1500, 1500)}  # trim out: usv-onboard's overrides are neutral
        # The operator arms from the ground station; Rover's checks (sticks neutral) pass once
        # its GPS and EKF are ready.
        armed = False
        deadline = time.monotonic() + 60.0
        while not armed and time.monotonic() < deadline:
            gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1,
                                      0, 0, 0, 0, 0, 0)  # fmt: skip
            ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=2)
            armed = ack is not None and ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED
            pump()
            if not armed:
                time.sleep(1.0)
        refusals = [t for t in texts if "not neutral" in t]
        assert armed, (texts, refusals)
        _wait("engaged", lambda: (pump(), any("armed, engaged" in t for t in texts))[1], 10.0)
        servo.clear()
        _wait("thrust", lambda: (pump(), any(s3 > 1530 for _, s3 in servo))[1], 20.0)
    finally:
        if onboard is not None:
            onboard.terminate()
            onboard.wait(timeout=20)
        sitl.terminate()
        try:
            sitl.wait(timeout=10)
        except subprocess.TimeoutExpired:
            sitl.kill()
    log = (tmp_path / "onboard.log").read_text()
    # Rover's default streams were turned off: of the ~20 types it streams, none arrived more
    # than a few times (before the requests got through).
    ignored = {m: int(n) for m, n in re.findall(r"'ignored_([A-Z0-9_]+)': (\d+)", log)}
    assert ignored, "no counters in the exit summary"
    streamed = {m: n for m, n in ignored.items() if m in UNUSED_ROVER_STREAM_IDS}
    assert all(n <= 10 for n in streamed.values()), streamed


def _listening(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0
