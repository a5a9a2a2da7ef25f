"""`usv-hil serve` through a real pty, driven by a pymavlink client like usv-onboard would be.

Each run is a 10-20 s scenario at 5x real time, so every wall-clock wait is bounded and short.
Assertions use simulated time (message time stamps, the clock file, the truth CSV), never the
wall clock, so a slow machine makes the runs lag, not fail. The peer on the link keeps the
emulator's lockstep as `usv-onboard` does (onboard.io.clock): simulated time starts when the peer
is up and does not run ahead of it, so what the peer does happens at the same simulated times
however loaded the machine is. How fast `usv-hil serve` runs is measured in bench/bench_serve.py.
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from hil.boat import TRUTH_COLUMNS, forces_from_outputs
from hil.faults import FaultSpec, FaultyTransport
from hil.fc_emulator import EmulatorConfig, FlightControllerEmulator
from hil.scenario import ResolvedScenario, load_scenario, resolve_mapping
from hil.serve import ServeResult, serve
from onboard.core.schema import ConfigError, build, deep_merge
from onboard.core.thrusters import ThrusterConfig, normalised_to_forces
from onboard.io.clock import AckFollower, SharedClock, ack_path_for

pytestmark = pytest.mark.process

ROOT = Path(__file__).resolve().parents[1]
BASE_SCENARIO = ROOT / "config" / "scenarios" / "paper-straight.yaml"
SPEED = 5.0
UINT16_MAX = 65535
WALL_MARGIN_S = 20.0  # beyond the nominal wall duration of a run, before a test gives up
BOAT = "usv1"


def scenario(
    duration_s: float, hil: dict[str, Any], more: dict[str, Any] | None = None
) -> ResolvedScenario:
    """paper-straight, shortened, with a hil section (its variants dropped). The stand-ins here
    send thrust from their first frame, unlike usv-onboard (neutral until armed): the bench
    operator arms without the stick check, so a stand-in's override never races the arm."""
    base, _ = load_scenario(BASE_SCENARIO)
    hil = {"emulator": {"arming_check": False}, **hil}
    changes = {"duration_s": duration_s, "hil": {"speed_factor": SPEED, **hil}, **(more or {})}
    merged = deep_merge(base, changes)
    return resolve_mapping(BASE_SCENARIO, "test", merged, is_variant=False)


@dataclass
class Run:
    out: Path
    link: Path
    clock_path: Path
    result: ServeResult | None = None
    error: BaseException | None = None

    def truth(self, boat: str = "usv1") -> np.ndarray:
        data = np.genfromtxt(self.out / f"truth_{boat}.csv", delimiter=",", names=True)
        assert data.dtype.names == TRUTH_COLUMNS
        return data

    def serve_json(self) -> dict[str, Any]:
        doc: dict[str, Any] = json.loads((self.out / "serve.json").read_text())
        return doc

    @property
    def ack_path(self) -> Path:
        return ack_path_for(self.clock_path, BOAT)


@contextmanager
def serving(
    tmp_path: Path, resolved: ResolvedScenario, stall_wall_s: float = WALL_MARGIN_S
) -> Iterator[Run]:
    """serve() in a thread; yields once the link exists; joins (bounded) on exit.

    Simulated time starts once the boat's peer has created its ack file, and the lockstep waits
    for a silent peer for `stall_wall_s` of wall time before it lets time go on without it: the
    test's own margin by default, so that a stalled test slows the scenario down rather than
    missing part of it; AckFollower.STALL_WALL_S (what the rig uses) for a peer that is killed.
    """
    run = Run(tmp_path / "out", tmp_path / "links" / f"{BOAT}.pty", tmp_path / "clock")
    ready = threading.Event()
    stop = threading.Event()

    def target() -> None:
        try:
            run.result = serve(
                resolved, run.out, run.link.parent, run.clock_path, stop, ready.set, WALL_MARGIN_S
            )
        except BaseException as exc:
            run.error = exc
            ready.set()

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(AckFollower, "STALL_WALL_S", stall_wall_s)
        thread = threading.Thread(target=target, name="serve", daemon=True)
        thread.start()
        assert ready.wait(10.0), "serve never became ready"
        if run.error is not None:
            raise run.error
        finished = False
        try:
            yield run
            finished = True
        finally:
            if not finished:
                stop.set()  # the test failed: end the run now rather than wait it out
            # The hold for the peer, then the run at SPEED, then the margin.
            thread.join(WALL_MARGIN_S + resolved.config.duration_s / SPEED + WALL_MARGIN_S)
            if thread.is_alive():
                stop.set()
                thread.join(10.0)
                pytest.fail("serve did not finish in time")
    if run.error is not None:
        raise run.error
    assert run.result is not None


@dataclass
class Client:
    """A ground-control-like pymavlink peer on the boat's pty, timed by the clock file.

    It acknowledges every clock reading in its ack file, as `usv-onboard` acknowledges its
    ticks: the emulator does not run more than a control period ahead of it.
    """

    link: Path
    clock_path: Path
    ack_path: Path
    received: list[tuple[float, Any]] = field(default_factory=list)  # (clock at receipt, msg)
    clock_samples: list[float] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.conn: Any = mavutil.mavlink_connection(
            str(self.link), baud=921600, source_system=255, source_component=191
        )
        self.clock = SharedClock(self.clock_path, self.ack_path)
        self._next_heartbeat_s = 0.0

    def close(self) -> None:
        # A peer that is done releases the lockstep: the rest of the scenario runs unwaited.
        self.clock.tick_done(math.inf)
        self.conn.close()
        self.clock.close()

    def now_s(self) -> float:
        t = self.clock.now_s()
        self.clock.tick_done(t)
        self.clock_samples.append(t)
        return t

    def pump(self, wait_s: float = 0.004) -> None:
        """Acknowledge the clock, then receive what is there (waiting at most wait_s wall for
        the first message): the emulator goes on only while the client keeps acknowledging."""
        self.now_s()
        msg = self.conn.recv_match(blocking=True, timeout=wait_s)
        while msg is not None:
            mtype = msg.get_type()
            if mtype != "BAD_DATA" and not mtype.startswith("UNKNOWN"):
                self.received.append((self.now_s(), msg))
            msg = self.conn.recv_match(blocking=False)

    def heartbeat_due(self) -> None:
        t = self.now_s()
        if t >= self._next_heartbeat_s:
            self.conn.mav.heartbeat_send(
                mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 4
            )
            self._next_heartbeat_s = t + 1.0

    def heartbeats(self) -> list[float]:
        """Clock readings at which a HEARTBEAT came in."""
        return [t for t, m in self.received if m.get_type() == "HEARTBEAT"]

    def wait_heartbeat(self) -> None:
        deadline = time.monotonic() + WALL_MARGIN_S
        while not self.heartbeats():
            assert time.monotonic() < deadline, "no HEARTBEAT from the emulator"
            self.pump()

    def request_rates(self, rates_hz: dict[str, float]) -> None:
        pending = {getattr(mavlink2, f"MAVLINK_MSG_ID_{name}"): hz for name, hz in rates_hz.items()}
        acks = 0
        for msg_id, hz in pending.items():
            self.conn.mav.command_long_send(
                1, 1, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 1e6 / hz, 0, 0, 0, 0, 0
            )
        deadline = time.monotonic() + 10.0
        while acks < len(pending) and time.monotonic() < deadline:
            self.pump()
            acks = sum(
                1
                for _, m in self.received
                if m.get_type() == "COMMAND_ACK"
                and m.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
                and m.result == mavlink2.MAV_RESULT_ACCEPTED
            )
        assert acks == len(pending), "rate requests not all accepted"

    def override(self, throttle_us: int, steering_us: int = 1500) -> None:
        chans = [steering_us, UINT16_MAX, throttle_us] + [UINT16_MAX] * 5
        self.conn.mav.rc_channels_override_send(1, 1, *chans)

    def run_until(self, t_end_s: float, each: Callable[[float], None]) -> None:
        """Pump and call `each(sim time)` until the clock reaches t_end_s (bounded in wall)."""
        deadline = time.monotonic() + t_end_s / SPEED + WALL_MARGIN_S
        while time.monotonic() < deadline:
            self.pump()
            t = self.now_s()
            if t >= t_end_s or self.clock.finished():
                return
            self.heartbeat_due()
            each(t)
        pytest.fail(f"clock never reached {t_end_s} s")

    def stamped(self, mtype: str) -> np.ndarray:
        """Emission times [s] of the received messages of one type, from their own stamps."""
        out = []
        for _, m in self.received:
            if m.get_type() != mtype:
                continue
            out.append(m.time_usec / 1e6 if mtype == "GPS_RAW_INT" else m.time_boot_ms / 1e3)
        return np.asarray(out)


@contextmanager
def client(run: Run) -> Iterator[Client]:
    c = Client(run.link, run.clock_path, run.ack_path)
    try:
        yield c
    finally:
        c.close()


@contextmanager
def _clock(path: Path) -> Iterator[SharedClock]:
    clk = SharedClock(path)
    try:
        yield clk
    finally:
        clk.close()


def rows(truth: np.ndarray, t0: float, t1: float) -> np.ndarray:
    t = truth["t_s"]
    return truth[(t >= t0 - 1e-9) & (t <= t1 + 1e-9)]


def at(truth: np.ndarray, t: float) -> Any:
    return truth[int(np.argmin(np.abs(truth["t_s"] - t)))]


# --------------------------------------------------------------------------- end to end


def test_serve_override_telemetry_and_onboard_values(tmp_path: Path) -> None:
    resolved = scenario(20.0, {})
    schedule: dict[str, float] = {}
    with serving(tmp_path, resolved) as run, client(run) as c:
        c.wait_heartbeat()
        t_req = c.now_s()
        c.request_rates({"ATTITUDE": 20.0, "GLOBAL_POSITION_INT": 10.0, "GPS_RAW_INT": 5.0})
        next_override = [0.0]

        def drive(t: float) -> None:
            if "on" not in schedule and t >= 3.0:
                schedule["on"] = t
            if "on" in schedule and "off" not in schedule:
                if t >= schedule["on"] + 6.0:
                    schedule["off"] = schedule["last"]
                elif t >= next_override[0]:
                    c.override(1900)
                    schedule["last"] = t
                    next_override[0] = t + 0.1
            if "values" not in schedule and t >= 5.0:
                c.conn.mav.named_value_float_send(int(t * 1e3), b"xte", 1.25)
                c.conn.mav.named_value_float_send(int(t * 1e3), b"psi_d", -0.5)
                c.conn.mav.named_value_float_send(int(t * 1e3), b"state", 2.0)
                c.conn.mav.named_value_float_send(int(t * 1e3), b"other", 9.0)
                c.conn.mav.statustext_send(mavlink2.MAV_SEVERITY_NOTICE, b"hello rig")
                text = b"a long status text that needs two chunks to get there: " + b"x" * 20
                c.conn.mav.statustext_send(mavlink2.MAV_SEVERITY_INFO, text[:50], 7, 0)
                c.conn.mav.statustext_send(mavlink2.MAV_SEVERITY_INFO, text[50:], 7, 1)
                schedule["values"] = t

        c.run_until(19.5, drive)
    truth = run.truth()
    on, off, sent = schedule["on"], schedule["off"], schedule["values"]

    # The clock advanced through the whole run, and finished.
    assert run.result is not None and run.result.sim_time_s == pytest.approx(20.0)
    samples = np.asarray(c.clock_samples)
    assert samples[0] < 0.1  # held at t = 0 until the client was there (then the lead)
    assert np.all(np.diff(samples) >= 0.0) and samples[-1] >= 19.5
    with _clock(run.clock_path) as clk:
        assert clk.finished() and clk.now_s() == pytest.approx(20.0)
    assert not run.link.exists()

    # Telemetry at the requested rates, in simulated time.
    t_end = min(c.stamped("ATTITUDE")[-1], 19.0)
    for mtype, hz in (("ATTITUDE", 20.0), ("GLOBAL_POSITION_INT", 10.0), ("GPS_RAW_INT", 5.0)):
        stamps = c.stamped(mtype)
        window = stamps[(stamps >= t_req + 1.0) & (stamps < t_end)]
        rate = len(window) / (t_end - t_req - 1.0)
        assert rate == pytest.approx(hz, rel=0.1), mtype
    gpi = [m for _, m in c.received if m.get_type() == "GLOBAL_POSITION_INT"][-1]
    assert gpi.lat == pytest.approx(35.70e7, abs=0.01e7)
    assert gpi.lon == pytest.approx(120.15e7, abs=0.01e7)

    # Full throttle while the overrides come: the boat accelerates under 20 N.
    during = rows(truth, on + 0.5, off)
    assert np.all(during["override_active"] == 1) and np.all(during["throttle"] == 1.0)
    assert at(truth, on + 1.0)["T_u_n"] == pytest.approx(20.0, rel=0.01)
    assert at(truth, off)["u_mps"] > at(truth, on)["u_mps"] + 1.5
    # RC_OVERRIDE_TIME: back to neutral 3 s (sim) after the last override, not before.
    assert at(truth, off + 2.5)["override_active"] == 1
    after = rows(truth, off + 3.5, 20.0)
    assert np.all(after["override_active"] == 0) and np.all(after["throttle"] == 0.0)
    assert abs(at(truth, off + 4.5)["T_u_n"]) < 0.1
    assert np.all(np.diff(truth["u_mps"][truth["t_s"] > off + 3.5]) < 0.0)

    # What the onboard side sent shows up in the records; unknown names are ignored.
    last = truth[-1]
    assert last["xte"] == 1.25 and last["psi_d"] == -0.5 and last["state"] == 2.0
    assert math.isnan(last["u_ref"])
    assert math.isnan(at(truth, sent - 0.5)["xte"])
    log = (run.out / "statustext_usv1.log").read_text().splitlines()
    assert log[0] == "t_s\tseverity\tsrc_system\ttext"
    entries = [line.split("\t") for line in log[1:]]
    texts = {e[3]: (float(e[0]), int(e[1]), int(e[2])) for e in entries}
    assert "hello rig" in texts and sent <= texts["hello rig"][0] <= sent + 0.5
    assert texts["hello rig"][1:] == (mavlink2.MAV_SEVERITY_NOTICE, 255)
    assert "a long status text that needs two chunks to get there: " + "x" * 20 in texts

    counters = run.serve_json()["boats"]["usv1"]
    assert counters["bytes_in"] > 0 and counters["bytes_out"] > 0
    assert counters["dropped_frames"] == 0
    doc = run.serve_json()
    assert doc["sim_time_s"] == pytest.approx(20.0) and doc["speed_factor"] == SPEED
    assert doc["achieved_speed_factor"] == pytest.approx(doc["sim_time_s"] / doc["wall_time_s"])


def test_serve_telemetry_stop_gnss_dropout_nan_position(tmp_path: Path) -> None:
    faults = [
        {"kind": "nan_position", "at_s": 3.0},
        {"kind": "gnss_dropout", "start_s": 4.5, "duration_s": 2.0},
        {"kind": "telemetry_stop", "start_s": 8.0, "duration_s": 5.0},
    ]
    resolved = scenario(16.0, {"faults": faults})
    with serving(tmp_path, resolved) as run, client(run) as c:
        c.wait_heartbeat()
        c.request_rates({"ATTITUDE": 20.0, "GLOBAL_POSITION_INT": 10.0, "GPS_RAW_INT": 5.0})
        # In lockstep the emulator answers within a few plant steps of simulated time.
        t_rates = c.now_s()
        assert t_rates < 2.5, f"rates accepted at t = {t_rates:.2f} s, not before the faults"
        c.run_until(15.5, lambda t: None)
    truth = run.truth()

    # telemetry_stop: nothing emitted in [8, 13), while the clock and the plant ran on.
    for mtype in ("ATTITUDE", "GLOBAL_POSITION_INT", "GPS_RAW_INT"):
        stamps = c.stamped(mtype)
        assert not np.any((stamps >= 8.0) & (stamps < 13.0)), mtype
        assert np.any((stamps > 7.0) & (stamps < 8.0)) and np.any(stamps >= 13.0), mtype
    quiet = [t for t in c.clock_samples if 8.5 < t < 12.5]
    assert quiet and max(quiet) - min(quiet) > 3.0  # the client saw time pass in the silence
    window = rows(truth, 7.0, 14.0)
    assert np.allclose(np.diff(window["t_s"]), 0.05)
    muted = window["telemetry_muted"] == 1
    assert np.array_equal(muted, (window["t_s"] >= 8.0) & (window["t_s"] < 13.0))

    # gnss_dropout: no fix and a frozen position in [4.5, 6.5); back afterwards.
    gps = [m for _, m in c.received if m.get_type() == "GPS_RAW_INT"]
    for m in gps:
        t = m.time_usec / 1e6
        if 4.5 <= t < 6.5:
            assert m.fix_type == 0 and m.satellites_visible == 0
        elif 3.5 < t < 4.4 or 6.8 < t < 8.0:
            assert m.fix_type == 3
    frozen = {
        (m.lat, m.lon)
        for _, m in c.received
        if m.get_type() == "GLOBAL_POSITION_INT" and 4.6 <= m.time_boot_ms / 1e3 < 6.5
    }
    assert len(frozen) == 1
    dropout = rows(truth, 4.5, 6.45)
    assert np.all(dropout["fix_type"] == 0)

    # nan_position: one fix with NaN lat/lon, which Rover's integer fields carry as 0.
    zero = [
        m.time_boot_ms / 1e3 if m.get_type() == "GLOBAL_POSITION_INT" else m.time_usec / 1e6
        for _, m in c.received
        if m.get_type() in ("GLOBAL_POSITION_INT", "GPS_RAW_INT") and m.lat == 0 and m.lon == 0
    ]
    assert zero and all(3.0 <= t < 3.2 + 1e-6 for t in zero)
    assert run.serve_json()["boats"]["usv1"]["serve"]["nan_positions"] == 1


def test_serve_survives_corrupt_bytes(tmp_path: Path) -> None:
    faults = [{"kind": "corrupt_bytes", "probability": 0.01, "burst_rate_hz": 2, "burst_bytes": 64}]
    resolved = scenario(10.0, {"faults": faults, "seed": 11})
    with serving(tmp_path, resolved) as run, client(run) as c:
        c.wait_heartbeat()
        sent: list[float] = []
        next_request = [0.0]

        def drive(t: float) -> None:
            if not sent or t >= sent[-1] + 0.05:
                c.override(1900)
                sent.append(t)
            if t >= next_request[0]:  # a robust client repeats what may have been lost
                c.conn.mav.command_long_send(
                    1, 1, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 30, 50000, 0, 0, 0, 0, 0
                )
                next_request[0] = t + 1.0

        c.run_until(9.5, drive)
    truth = run.truth()
    boat = run.serve_json()["boats"]["usv1"]
    faults_seen = boat["faults"]
    for key in ("rx_corrupted_bytes", "tx_corrupted_bytes", "rx_garbage_bytes", "tx_garbage_bytes"):
        assert faults_seen.get(key, 0) > 0, key
    assert boat["emulator"].get("rx_bad_frame", 0) + boat["emulator"].get("rx_garbage_bytes", 0)
    # The client still hears the boat (lost frames are expected, exceptions are not).
    assert any(t > sent[0] + 1.0 for t in c.heartbeats())
    assert sum(1 for _, m in c.received if m.get_type() == "ATTITUDE") >= 20
    # Most overrides still get through, over most of the run, and the boat goes.
    steady = rows(truth, sent[0] + 1.0, 10.0)
    assert len(steady) >= 100, f"overrides from t = {sent[0]:.2f} s leave under 5 s to judge"
    assert np.mean(steady["override_active"]) > 0.9
    assert truth["u_mps"][-1] > truth["u_mps"][0] + 1.0


# An onboard process as far as the emulator can tell: heartbeats, full-throttle overrides and
# the lockstep's acknowledgements, until it SIGKILLs itself at t_kill (simulated).
_ONBOARD_STANDIN = """
import os, signal, sys, time
from pathlib import Path
from pymavlink import mavutil
from onboard.io.clock import SharedClock
link, clock, ack = (Path(arg) for arg in sys.argv[1:4])
t_kill = float(sys.argv[4])
deadline = time.monotonic() + 30.0
while not (link.exists() and clock.exists()) and time.monotonic() < deadline:
    time.sleep(0.01)
conn = mavutil.mavlink_connection(str(link), baud=921600, source_system=255, source_component=191)
clk = SharedClock(clock, ack)
next_hb = next_ov = 0.0
print("connected", clk.now_s(), flush=True)
while not clk.finished():
    conn.recv_match(blocking=True, timeout=0.005)
    t = clk.now_s()
    if t >= t_kill:
        print("killed", t, flush=True)
        os.kill(os.getpid(), signal.SIGKILL)  # no goodbye, the pty just goes quiet
    if t >= next_hb:
        conn.mav.heartbeat_send(18, 8, 0, 0, 4)
        next_hb = t + 1.0
    if t >= next_ov:
        chans = [1500, 65535, 1900] + [65535] * 5
        conn.mav.rc_channels_override_send(1, 1, *chans)
        next_ov = t + 0.05
    clk.tick_done(t)
"""


def test_serve_neutralises_after_onboard_sigkill_and_accepts_a_new_one(tmp_path: Path) -> None:
    resolved = scenario(20.0, {})
    link, clock_path = tmp_path / "links" / f"{BOAT}.pty", tmp_path / "clock"
    ack = ack_path_for(clock_path, BOAT)
    standin = subprocess.Popen(
        [sys.executable, "-c", _ONBOARD_STANDIN, str(link), str(clock_path), str(ack), "4.0"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        # The rig's lockstep: time goes on half a wall second after the stand-in falls silent.
        with serving(tmp_path, resolved, AckFollower.STALL_WALL_S) as run:
            assert standin.stdout is not None
            # Bounded: the stand-in gives up waiting for the link after 30 s, and the emulator
            # waits for no acknowledgement once the stand-in is dead.
            line = standin.stdout.readline()
            assert line.startswith("connected"), line
            line = standin.stdout.readline()
            assert line.startswith("killed"), line
            t_kill = float(line.split()[1])
            assert standin.wait(WALL_MARGIN_S) == -signal.SIGKILL
            # The link outlives the dead process: a new one connects and is heard.
            with client(run) as c:
                c.wait_heartbeat()
                c.run_until(19.5, lambda t: None)
    finally:
        if standin.poll() is None:
            standin.kill()
            standin.wait()
    truth = run.truth()
    assert 4.0 <= t_kill < 4.2  # the stand-in's last clock reading
    before = rows(truth, t_kill - 1.0, t_kill - 0.2)
    assert len(before) > 0
    assert np.all(before["override_active"] == 1) and np.all(before["throttle"] == 1.0)
    after = rows(truth, t_kill + 3.5, 20.0)
    assert len(after) > 0
    assert np.all(after["override_active"] == 0) and np.all(after["throttle"] == 0.0)
    assert np.allclose(np.diff(truth["t_s"]), 0.05)  # time never stopped
    assert sum(1 for t in c.heartbeats() if t > t_kill) >= 2


def test_serve_two_boats_faults_per_boat(tmp_path: Path) -> None:
    stop = {"kind": "telemetry_stop", "start_s": 1.0, "duration_s": 1.0, "boats": ["usv2"]}
    usv2 = {"initial": {"x_m": 30, "y_m": -120, "psi_deg": 45, "u_mps": 0.5}}
    resolved = scenario(4.0, {"speed_factor": 100, "faults": [stop]}, {"boats": {"usv2": usv2}})
    boats = resolved.config.boats
    out, links = tmp_path / "out", tmp_path / "links"
    links_seen: list[bool] = []
    result = serve(
        resolved,
        out,
        links,
        tmp_path / "clock",
        ready=lambda: links_seen.append(all((links / f"{b}.pty").exists() for b in boats)),
    )
    assert links_seen == [True] and not any(links.iterdir())
    assert result.sim_time_s == pytest.approx(4.0) and not result.stopped_early
    t1 = np.genfromtxt(out / "truth_usv1.csv", delimiter=",", names=True)
    t2 = np.genfromtxt(out / "truth_usv2.csv", delimiter=",", names=True)
    assert len(t1) == len(t2) == 81
    assert np.all(t1["telemetry_muted"] == 0)
    assert np.array_equal(t2["telemetry_muted"] == 1, (t2["t_s"] >= 1.0) & (t2["t_s"] < 2.0))
    assert t2["y_m"][0] == -120.0 and t1["y_m"][0] == -100.0
    doc = json.loads((out / "serve.json").read_text())
    assert set(doc["boats"]) == {"usv1", "usv2"}
    assert doc["boats"]["usv2"]["telemetry_muted_bytes"] > 0
    assert doc["boats"]["usv1"]["telemetry_muted_bytes"] == 0


def test_cli_serve_stops_cleanly_on_sigterm(tmp_path: Path) -> None:
    scen = tmp_path / "scen.yaml"
    scen.write_text(
        BASE_SCENARIO.read_text().replace("../vessels/", f"{BASE_SCENARIO.parent}/../vessels/")
        + "\nhil: {speed_factor: 5}\n"
    )
    link = tmp_path / "links" / "usv1.pty"
    clock = tmp_path / "clock"
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "hil.cli", "serve", str(scen), "--variant", "recommended"]
    cmd += ["--out", str(out), "--link-dir", str(link.parent), "--clock", str(clock)]
    proc = subprocess.Popen(
        [*cmd, "--speed", "5"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    try:
        deadline = time.monotonic() + 30.0
        while not (link.exists() and clock.exists()):
            assert proc.poll() is None, proc.communicate()[0]
            assert time.monotonic() < deadline, "serve never created its link and clock"
            time.sleep(0.02)
        with _clock(clock) as clk:
            while clk.now_s() < 1.0:
                assert time.monotonic() < deadline, "the clock never reached 1 s"
                time.sleep(0.02)
            proc.send_signal(signal.SIGTERM)
            output, _ = proc.communicate(timeout=20.0)
            assert proc.returncode == 0, output
            assert clk.finished()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert not link.exists()
    doc = json.loads((out / "serve.json").read_text())
    assert doc["stopped_early"] and doc["sim_time_s"] >= 1.0
    assert "stopped early" in output


# --------------------------------------------------------------------------- units


class FakeTransport:
    def __init__(self) -> None:
        self.counters: dict[str, int] = {}
        self.sent: list[bytes] = []
        self.incoming = b""

    def write(self, data: bytes) -> bool:
        self.sent.append(data)
        return True

    def read(self) -> bytes:
        data, self.incoming = self.incoming, b""
        return data

    def close(self) -> None:
        pass


def _faults(*specs: dict[str, Any]) -> list[FaultSpec]:
    return [build(FaultSpec, s, "test.yaml", f"hil.faults[{i}]") for i, s in enumerate(specs)]


def test_link_cut_drops_both_directions_only_in_its_window() -> None:
    inner = FakeTransport()
    link = FaultyTransport(
        inner,
        _faults({"kind": "link_cut", "start_s": 1.0, "duration_s": 2.0}),
        np.random.default_rng(0),
    )
    for t, expect in ((0.5, True), (1.0, False), (2.9, False), (3.0, True)):
        link.advance(t)
        inner.incoming = b"abc"
        assert (link.read() == b"abc") is expect
        inner.sent.clear()
        link.write(b"xyz")
        assert (inner.sent == [b"xyz"]) is expect
    assert link.counters == {"rx_cut_bytes": 6, "tx_cut_bytes": 6}


def test_corrupt_bytes_rate_bursts_and_determinism() -> None:
    corrupt = {"kind": "corrupt_bytes", "probability": 0.01, "burst_rate_hz": 5.0}
    spec = _faults({**corrupt, "burst_bytes": 10})
    data = bytes(range(256)) * 400

    def once() -> tuple[bytes, bytes, dict[str, int], list[bytes]]:
        inner = FakeTransport()
        link = FaultyTransport(inner, spec, np.random.default_rng(42))
        link.advance(0.0)
        inner.incoming = data
        rx = link.read()
        link.write(data)
        tx = inner.sent[-1]
        for k in range(1, 1001):
            link.advance(k * 0.01)  # 10 s
        return rx, tx, link.counters, inner.sent

    rx, tx, counters, sent = once()
    for got, key in ((rx, "rx_corrupted_bytes"), (tx, "tx_corrupted_bytes")):
        changed = int(
            np.count_nonzero(np.frombuffer(got, np.uint8) != np.frombuffer(data, np.uint8))
        )
        assert changed == counters[key]
        assert changed == pytest.approx(0.01 * len(data), rel=0.15)
    for direction in ("rx", "tx"):
        assert counters[f"{direction}_garbage_bursts"] == pytest.approx(50, abs=25)
        assert (
            counters[f"{direction}_garbage_bytes"] == 10 * counters[f"{direction}_garbage_bursts"]
        )
    assert len(sent) == 1 + counters["tx_garbage_bursts"]
    assert once()[:3] == (rx, tx, counters)  # seeded


def test_fault_spec_validation() -> None:
    bad: list[tuple[dict[str, Any], str]] = [
        ({"kind": "telemetry_stop", "start_s": 1.0}, "hil.faults[0].start_s"),
        ({"kind": "nan_position"}, "hil.faults[0].at_s"),
        ({"kind": "nan_position", "at_s": 1.0, "start_s": 1.0}, "hil.faults[0].at_s"),
        ({"kind": "link_cut", "start_s": 0, "duration_s": 1, "probability": 0.1}, "probability"),
        ({"kind": "corrupt_bytes"}, "hil.faults[0].probability"),
        ({"kind": "corrupt_bytes", "burst_rate_hz": 1.0}, "hil.faults[0].burst_bytes"),
        ({"kind": "corrupt_bytes", "probability": 2.0}, "hil.faults[0].probability"),
        ({"kind": "wind"}, "hil.faults[0].kind"),
    ]
    for spec, key in bad:
        with pytest.raises(ConfigError) as err:
            _faults(spec)
        assert err.value.key.endswith(key), (spec, str(err.value))
    windowed = _faults({"kind": "corrupt_bytes", "probability": 0.1, "start_s": 2.0})[0]
    assert not windowed.active(1.9) and windowed.active(1e6)


def test_scenario_hil_section_defaults_and_unknown_boat() -> None:
    hil = scenario(20.0, {}).config.hil
    assert hil.thrusters.kind == "separate" and hil.thrusters.max_forward_thrust_n == 20.0
    assert hil.thrust_lag_s == 0.15 and hil.emulator.rc_override_timeout_s == 3.0
    assert (hil.datum.lat0_deg, hil.datum.lon0_deg) == (35.70, 120.15)
    with pytest.raises(ConfigError, match=r"hil: faults\[0\] names unknown boat"):
        scenario(20.0, {"faults": [{"kind": "nan_position", "at_s": 1.0, "boats": ["usv9"]}]})
    with pytest.raises(ConfigError, match=r"hil\.thrusters\.lever_arm_m"):
        skid = {"kind": "skid", "max_forward_thrust_n": 10, "max_reverse_thrust_n": 5}
        scenario(20.0, {"thrusters": skid})


def test_skid_forces_from_motor_outputs_match_the_thruster_model() -> None:
    cfg = ThrusterConfig("skid", 10.0, 5.0, lever_arm_m=0.4)
    emu = FlightControllerEmulator(
        EmulatorConfig(armed_at_start=True, frame="skid", rc_override_timeout_s=-1.0)
    )
    enc: Any = mavlink2.MAVLink(None, srcSystem=255, srcComponent=191)
    for steer_us, thr_us in ((1500, 1900), (1700, 1700), (1300, 1600), (1900, 1300)):
        chans = [steer_us, UINT16_MAX, thr_us] + [UINT16_MAX] * 5 + [0] * 10
        emu.receive(enc.rc_channels_override_encode(1, 1, *chans).pack(enc), 1.0)
        out = emu.outputs(1.0)
        expected = normalised_to_forces(cfg, out.throttle, out.steering)
        assert forces_from_outputs(cfg, out) == pytest.approx(expected, abs=1e-9)
