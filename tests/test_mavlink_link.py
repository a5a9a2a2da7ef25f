"""FlightControllerLink against the Rover emulator through a real pty, in simulated time.

The test drives both sides in one loop. The only real-time waits are select() calls bounded
to a couple of milliseconds, for the kernel to hand bytes across the pty; every assertion
waits on a condition with a bounded simulated (and real) time budget.
"""

from __future__ import annotations

import math
import os
import random
import select
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from hil.fc_emulator import (
    MODE_HOLD,
    MODE_MANUAL,
    EmulatorConfig,
    FlightControllerEmulator,
    SensorSnapshot,
)
from hil.transport import PtyTransport, UdpTransport
from onboard.core.thrusters import ThrusterConfig, forces_to_normalised, normalised_to_forces
from onboard.io.link_config import UNUSED_ROVER_STREAM_IDS
from onboard.io.mavlink_link import (
    Attitude,
    CommandAck,
    FlightControllerLink,
    GlobalPosition,
    GpsRaw,
    Heartbeat,
    LinkConfig,
    ServoOutput,
    Telemetry,
    decode,
    statustext_chunks,
)

pytestmark = pytest.mark.process

SENSORS = SensorSnapshot(
    lat_deg=59.9123456,
    lon_deg=10.7654321,
    alt_m=12.3,
    vn_mps=1.23,
    ve_mps=-0.5,
    vd_mps=0.1,
    yaw_rad=-0.3,
    yawspeed_rad_s=0.05,
    hdop=0.8,
    h_acc_m=0.45,
    satellites=14,
)
EPOCH_S = 1.7e9  # tlog stamps: a plausible UTC, advanced with simulated time
REAL_BUDGET_S = 20.0


class Rig:
    """Emulator + pty + link, stepped in simulated time; the companion side sends a heartbeat
    at 1 Hz and, when ``command`` is set, sticks at 10 Hz like the service would."""

    def __init__(
        self,
        tmp_path: Path,
        emu_cfg: EmulatorConfig | None = None,
        corrupt_p: float = 0.0,
        seed: int = 1,
        **link_kwargs: Any,
    ) -> None:
        self.path = tmp_path / "fc"
        self.transport = PtyTransport(self.path)
        self.emu = FlightControllerEmulator(emu_cfg or EmulatorConfig(armed_at_start=True))
        self.t = 0.0
        self.link = FlightControllerLink(
            LinkConfig(device=str(self.path), **link_kwargs), wall_clock_s=lambda: EPOCH_S + self.t
        )
        self.link.open()
        self.sensors = SENSORS
        self.received: list[Telemetry] = []
        self.command: tuple[float, float] | None = None
        self.heartbeat = True
        self.corrupt_p = corrupt_p
        self.rng = random.Random(seed)
        self._k = 0

    def corrupt(self, data: bytes) -> bytes:
        if not self.corrupt_p or not data:
            return data
        out = bytearray(data)
        for i in range(len(out)):
            if self.rng.random() < self.corrupt_p:
                out[i] = self.rng.randrange(256)
        return bytes(out)

    def step(self, dt_s: float = 0.01) -> None:
        self._k += 1
        self.t = self._k * dt_s
        if self.heartbeat and self._k % 100 == 1:
            self.link.send_heartbeat()
        if self.command is not None and self._k % 10 == 0:
            self.link.send_command(*self.command)
        data = self.emu.tick(self.t, self.sensors)
        if data:
            self.transport.write(self.corrupt(data))
            fd = self.link.fileno()
            if fd is not None:
                select.select([fd], [], [], 0.002)  # bounded: bytes are in flight
        self.received += self.link.poll(self.t)
        self.emu.receive(self.corrupt(self.transport.read()), self.t)

    def run(self, sim_s: float) -> None:
        self.until(lambda: False, sim_s, must=False)

    def until(self, cond: Callable[[], bool], sim_timeout_s: float, must: bool = True) -> None:
        end_s = self.t + sim_timeout_s
        real_deadline = time.monotonic() + REAL_BUDGET_S
        while self.t < end_s - 1e-9:
            self.step()
            if cond():
                return
            assert time.monotonic() < real_deadline, "real-time budget exceeded"
        if must:
            raise AssertionError(f"condition not met within {sim_timeout_s} s simulated")

    def of(self, cls: type[Any]) -> list[Any]:
        return [m for m in self.received if isinstance(m, cls)]

    def close(self) -> None:
        self.link.close()
        self.transport.close()


@pytest.fixture
def rig_factory(tmp_path: Path) -> Any:
    rigs: list[Rig] = []

    def make(**kwargs: Any) -> Rig:
        rig = Rig(tmp_path, **kwargs)
        rigs.append(rig)
        return rig

    yield make
    for rig in rigs:
        rig.close()


def test_link_sees_heartbeats_and_requests_rates(rig_factory: Any) -> None:
    rig = rig_factory()
    rig.until(lambda: rig.link.fc_alive(rig.t) and not rig.link.rates_pending, 5.0)
    assert set(rig.link.rate_results.values()) == {mavlink2.MAV_RESULT_ACCEPTED}
    assert len(rig.link.rate_results) == 5 + len(UNUSED_ROVER_STREAM_IDS)  # the rest off
    assert rig.emu.stream_interval_s("ATTITUDE") == pytest.approx(0.025)
    assert rig.emu.stream_interval_s("GLOBAL_POSITION_INT") == pytest.approx(0.1)
    assert rig.emu.stream_interval_s("GPS_RAW_INT") == pytest.approx(0.2)
    hb = rig.link.last_fc_heartbeat
    assert hb is not None and hb.type == mavlink2.MAV_TYPE_SURFACE_BOAT and hb.armed
    # Streams now run at the requested rates: ~40 ATTITUDE per simulated second.
    before = len(rig.of(Attitude))
    rig.run(2.0)
    assert 78 <= len(rig.of(Attitude)) - before <= 82
    assert not rig.link.fc_alive(rig.t + rig.link.cfg.heartbeat_timeout_s + 0.5)


def test_typed_telemetry_with_unit_conversion(rig_factory: Any) -> None:
    rig = rig_factory()
    rig.until(lambda: all(rig.of(c) for c in (GlobalPosition, Attitude, GpsRaw, ServoOutput)), 5.0)
    gp: GlobalPosition = rig.of(GlobalPosition)[-1]
    assert gp.lat_deg == pytest.approx(59.9123456, abs=1e-7)
    assert gp.lon_deg == pytest.approx(10.7654321, abs=1e-7)
    assert gp.alt_m == pytest.approx(12.3, abs=1e-3)
    assert (gp.vn_mps, gp.ve_mps, gp.vd_mps) == pytest.approx((1.23, -0.5, 0.1), abs=0.01)
    assert gp.hdg_rad == pytest.approx(2 * math.pi - 0.3, abs=2e-4)  # centidegrees
    att: Attitude = rig.of(Attitude)[-1]
    assert att.yaw_rad == pytest.approx(-0.3, abs=1e-6)
    assert att.yawspeed_rad_s == pytest.approx(0.05, abs=1e-6)
    gps: GpsRaw = rig.of(GpsRaw)[-1]
    assert gps.fix_type == 3 and gps.satellites_visible == 14
    assert gps.hdop == pytest.approx(0.8) and gps.h_acc_m == pytest.approx(0.45)
    assert gps.vel_mps == pytest.approx(math.hypot(1.23, 0.5), abs=0.01)
    assert gps.cog_rad == pytest.approx(math.atan2(-0.5, 1.23) % (2 * math.pi), abs=2e-4)
    servo: ServoOutput = rig.of(ServoOutput)[-1]
    assert len(servo.servo_us) == 16 and servo.servo_us[0] == servo.servo_us[2] == 1500


@pytest.mark.parametrize("command", ["rc_override", "manual_control"])
def test_commands_reach_the_mixer_with_the_requested_forces(rig_factory: Any, command: str) -> None:
    rig = rig_factory(command=command)
    thrusters = ThrusterConfig(
        kind="skid", max_forward_thrust_n=40.0, max_reverse_thrust_n=25.0, lever_arm_m=0.3
    )
    for T_u, T_r in ((30.0, 4.0), (-20.0, 3.0), (10.0, -6.0)):
        throttle, steering, saturated = forces_to_normalised(thrusters, T_u, T_r)
        assert not saturated
        rig.command = (throttle, steering)

        def applied(t: float = throttle, s: float = steering) -> bool:
            out = rig.emu.outputs(rig.t)
            return bool(
                out.override_active
                and abs(out.throttle - t) < 0.011
                and abs(out.steering - s) < 0.01
            )

        rig.until(applied, 2.0)
        out = rig.emu.outputs(rig.t)
        # The FC's integer stick reading costs at most 1 % throttle; the yaw moment keeps its
        # sign even in reverse (PILOT_STEER_TYPE=0 compensation).
        got_u, got_r = normalised_to_forces(thrusters, out.throttle, out.steering)
        assert got_u == pytest.approx(T_u, abs=0.01 * 2 * 40.0)
        assert got_r == pytest.approx(T_r, abs=0.4)
        assert math.copysign(1.0, got_r) == math.copysign(1.0, T_r)
        assert out.left == pytest.approx(out.throttle + out.steering)


def test_override_stops_three_seconds_after_the_companion_goes_quiet(rig_factory: Any) -> None:
    rig = rig_factory()
    rig.command = (0.6, 0.0)
    rig.until(lambda: rig.emu.outputs(rig.t).throttle > 0.5, 2.0)
    rig.command = None
    t_quiet = rig.t
    rig.until(lambda: rig.emu.outputs(rig.t).throttle == 0.0, 4.0)
    assert 2.8 <= rig.t - t_quiet <= 3.1


def test_gcs_failsafe_then_recovery_through_the_link(rig_factory: Any) -> None:
    rig = rig_factory(emu_cfg=EmulatorConfig(armed_at_start=True, rc_override_timeout_s=-1.0))
    rig.command = (0.5, 0.0)
    rig.until(lambda: rig.emu.outputs(rig.t).throttle > 0.4, 3.0)
    rig.command, rig.heartbeat = None, False  # the companion dies
    rig.until(lambda: rig.emu.outputs(rig.t).gcs_failsafe, 8.0)

    def fc_reports_hold() -> bool:
        hb = rig.link.last_fc_heartbeat
        return hb is not None and hb.custom_mode == MODE_HOLD

    rig.until(fc_reports_hold, 2.0)
    assert rig.emu.outputs(rig.t).throttle == 0.0
    rig.heartbeat = True
    rig.link.send_set_mode(MODE_MANUAL)
    rig.command = (0.5, 0.0)
    rig.until(lambda: rig.emu.mode == MODE_MANUAL and rig.emu.outputs(rig.t).throttle > 0.4, 3.0)


def test_fc_reboot_makes_the_link_ask_for_its_rates_again(rig_factory: Any) -> None:
    rig = rig_factory()
    rig.until(lambda: not rig.link.rates_pending and rig.link.fc_alive(rig.t), 5.0)
    rig.emu.reboot(rig.t)
    rig.emu.muted = True  # a reboot takes seconds; nothing comes out meanwhile
    rig.until(lambda: not rig.link.fc_alive(rig.t), rig.link.cfg.heartbeat_timeout_s + 1.0)
    assert rig.emu.stream_interval_s("ATTITUDE") == 1.0
    rig.emu.muted = False
    rig.until(lambda: rig.emu.stream_interval_s("ATTITUDE") == pytest.approx(0.025), 5.0)
    assert rig.link.counters["fc_connected"] == 2


def test_fc_reboot_without_heartbeat_timeout_is_detected(rig_factory: Any) -> None:
    rig = rig_factory()
    rig.until(lambda: not rig.link.rates_pending and rig.link.fc_alive(rig.t), 5.0)
    rig.run(3.0)  # time_boot_ms is now ~3 s
    rig.emu.reboot(rig.t)  # instant reboot: the heartbeat never times out
    rig.until(lambda: rig.emu.stream_interval_s("ATTITUDE") == pytest.approx(0.025), 3.0)
    assert rig.link.counters["fc_reboot_detected"] == 1


def test_nan_in_sensors_is_rejected_and_counted(rig_factory: Any) -> None:
    rig = rig_factory()
    rig.sensors = replace(SENSORS, yaw_rad=math.nan)
    rig.until(lambda: rig.link.counters.get("drop_invalid_ATTITUDE", 0) >= 3, 5.0)
    assert not rig.of(Attitude)
    gps = rig.of(GlobalPosition)
    assert gps and all(g.hdg_rad is None for g in gps)  # FC says "heading unknown"
    rig.sensors = replace(SENSORS, vn_mps=math.inf)  # saturates the int16 cm/s field
    n_gp = len(rig.of(GlobalPosition))
    rig.until(lambda: rig.link.counters.get("drop_invalid_GLOBAL_POSITION_INT", 0) >= 3, 5.0)
    assert len(rig.of(GlobalPosition)) == n_gp


def test_one_percent_corruption_both_ways(rig_factory: Any) -> None:
    rig = rig_factory(corrupt_p=0.01, seed=7)
    rig.command = (0.4, 0.1)
    rig.run(20.0)
    assert "internal_error" not in rig.link.counters
    assert rig.emu.internal_errors() == {}
    sent = rig.emu.counters["tx_ATTITUDE"]
    got = len(rig.of(Attitude))
    survived = got / sent
    assert survived > 0.5, (got, sent)
    # Lost requests are retried until acknowledged, and the boat is still being driven.
    rig.until(lambda: not rig.link.rates_pending, 10.0)
    assert rig.emu.stream_interval_s("ATTITUDE") == pytest.approx(0.025)
    assert rig.emu.outputs(rig.t).throttle == pytest.approx(0.4, abs=0.011)
    overrides = rig.emu.counters.get("rx_RC_CHANNELS_OVERRIDE", 0)
    assert overrides > 0.5 * rig.link.counters["tx_commands"]
    print(f"ATTITUDE survived {survived:.0%}; link counters {rig.link.counters}")


def test_link_survives_an_emulator_restart_on_the_same_path(rig_factory: Any) -> None:
    rig = rig_factory()
    rig.until(lambda: rig.link.fc_alive(rig.t) and not rig.link.rates_pending, 5.0)
    rig.transport.close()  # the HIL process dies: the pty and its symlink go away
    rig.run(rig.link.cfg.heartbeat_timeout_s + 0.5)
    assert rig.link.counters.get("read_error", 0) > 0
    assert not rig.link.fc_alive(rig.t)
    rig.transport = PtyTransport(rig.path)  # restarted: a new pty behind the same symlink
    rig.emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True), boot_time_s=rig.t)
    rig.until(lambda: rig.emu.stream_interval_s("ATTITUDE") == pytest.approx(0.025), 5.0)
    assert rig.link.counters["reconnects"] >= 1 and rig.link.counters["fc_connected"] == 2
    assert "internal_error" not in rig.link.counters


def test_link_opened_before_the_fc_exists_connects_when_it_appears(tmp_path: Path) -> None:
    path = tmp_path / "late-fc"
    link = FlightControllerLink(LinkConfig(device=str(path)))
    link.open()  # nothing there yet: no exception
    try:
        for k in range(5):
            assert link.poll(k * 0.5) == []
            link.send_heartbeat()
        assert not link.connected and link.counters["reconnect_failed"] >= 2
        with PtyTransport(path) as transport:
            emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True))
            t = 3.0
            real_deadline = time.monotonic() + REAL_BUDGET_S
            while not link.fc_alive(t):
                t += 0.01
                transport.write(emu.tick(t, SENSORS))
                fd = link.fileno()
                if fd is not None:
                    select.select([fd], [], [], 0.002)
                link.poll(t)
                assert t < 10.0 and time.monotonic() < real_deadline
            assert link.connected
    finally:
        link.close()


def test_garbage_from_the_fc_side_never_raises(rig_factory: Any) -> None:
    rig = rig_factory()
    rng = random.Random(3)
    for _ in range(50):
        rig.transport.write(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 200))))
        rig.step()
    n = len(rig.of(Attitude))
    rig.until(lambda: len(rig.of(Attitude)) > n + 5, 3.0)
    assert "internal_error" not in rig.link.counters
    # Counted by the resynchronising scanner (onboard.io.mavframes): garbage and bad frames.
    assert rig.link.counters.get("rx_bad_frame", 0) > 0
    assert rig.link.counters.get("rx_garbage_bytes", 0) > 0


def test_messages_from_another_system_are_dropped(rig_factory: Any) -> None:
    rig = rig_factory()
    other = FlightControllerEmulator(EmulatorConfig(armed_at_start=True, system_id=7))
    for k in range(1, 300):
        rig.transport.write(other.tick(k * 0.01, SENSORS))
        rig.step()
    assert rig.link.counters.get("drop_other_sysid", 0) > 10
    assert all(m.sysid == 1 for m in rig.of(Heartbeat))


def test_statustext_and_named_float_go_out(rig_factory: Any) -> None:
    rig = rig_factory()
    rig.link.send_statustext(mavlink2.MAV_SEVERITY_WARNING, "fence margin breach " * 5)
    rig.link.send_named_float("xte_m", 1.25, 1234)
    rig.until(lambda: rig.emu.counters.get("rx_NAMED_VALUE_FLOAT", 0) == 1, 1.0)
    assert rig.emu.counters["rx_STATUSTEXT"] == 3  # 2 full chunks + terminator
    named = [m for m in rig.emu.inbox if m.get_type() == "NAMED_VALUE_FLOAT"]
    assert named and named[0].name == "xte_m" and named[0].value == pytest.approx(1.25)
    with pytest.raises(ValueError):
        rig.link.send_named_float("much_too_long", 1.0, 0)


def test_tlog_has_both_directions_and_reads_back(rig_factory: Any, tmp_path: Path) -> None:
    rig = rig_factory()
    tlog = tmp_path / "flight.tlog"
    rig.link.start_tlog(str(tlog))
    rig.command = (0.3, -0.2)
    rig.until(lambda: rig.emu.counters.get("rx_RC_CHANNELS_OVERRIDE", 0) >= 10, 3.0)
    rig.link.stop_tlog()
    sent = rig.link.last_command
    assert sent is not None
    # The stock tool, in its own process (it switches pymavlink's global dialect).
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "pymavlink.tools.mavlogdump",
            "--types",
            "RC_CHANNELS_OVERRIDE,ATTITUDE",
            str(tlog),
        ],
        capture_output=True,
        text=True,
        timeout=30,
        check=True,
        env={**os.environ, "TZ": "UTC"},  # it prints local time
    )
    lines = result.stdout.splitlines()
    overrides = [line for line in lines if "RC_CHANNELS_OVERRIDE" in line]
    assert len(overrides) >= 10
    assert f"chan3_raw : {sent.throttle_pwm_us}" in overrides[-1]
    assert any("ATTITUDE" in line for line in lines)
    assert "2023-11-14" in overrides[0]  # stamped with the injected clock (EPOCH_S)


def test_decode_rules() -> None:
    mav: Any = mavlink2
    assert (
        decode(mav.MAVLink_global_position_int_message(1, 910_000_000, 0, 0, 0, 0, 0, 0, 0), 0.0)
        is None
    )
    assert decode(mav.MAVLink_global_position_int_message(1, 0, 0, 0, 0, 0, 0, 0, 0), 0.0) is None
    assert (
        decode(mav.MAVLink_global_position_int_message(1, 1, 1, 0, 0, 12000, 0, 0, 0), 0.0) is None
    )
    gp = decode(mav.MAVLink_global_position_int_message(1, 1, 1, 0, 0, 100, 0, 0, 36000), 0.0)
    assert isinstance(gp, GlobalPosition) and gp.hdg_rad is None and gp.vn_mps == 1.0
    gps = decode(
        mav.MAVLink_gps_raw_int_message(5, 0, 0, 0, 0, 65535, 65535, 65535, 65535, 255), 0.0
    )
    assert isinstance(gps, GpsRaw)
    assert (gps.hdop, gps.vel_mps, gps.cog_rad, gps.h_acc_m) == (None, None, None, None)
    assert decode(mav.MAVLink_gps_raw_int_message(5, 3, 0, 0, 0, 1, 1, 20000, 0, 9), 0.0) is None
    assert decode(mav.MAVLink_attitude_message(1, 0.0, 0.0, math.nan, 0, 0, 0), 0.0) is None
    assert decode(mav.MAVLink_attitude_message(1, 0.0, 0.0, 4.0, 0, 0, 0), 0.0) is None
    assert decode(mav.MAVLink_attitude_message(1, 0.0, 0.0, 0.0, 0, 0, 50.0), 0.0) is None
    ack = decode(mav.MAVLink_command_ack_message(511, 0, 0, 0, 255, 191), 0.0)
    assert isinstance(ack, CommandAck) and ack.target_system == 255
    assert decode(mav.MAVLink_vfr_hud_message(0, 0, 0, 0, 0, 0), 0.0) is None


def test_statustext_chunks() -> None:
    assert statustext_chunks("ok") == [b"ok"]
    assert statustext_chunks("x" * 50) == [b"x" * 50]
    assert statustext_chunks("x" * 100) == [b"x" * 50, b"x" * 50, b""]
    assert len(statustext_chunks("y" * 1000)) == 4
    assert statustext_chunks("\u00e6") == [b"?"]


@pytest.mark.parametrize(
    "kwargs",
    [
        {"baud": 12345},
        {"command_rate_hz": 5.0},
        {"telemetry_rates_hz": {"ATTITUDE": 50.0}},
        {"telemetry_rates_hz": {"VFR_HUD": 5.0}},
        {"source_system": 0},
        {"heartbeat_timeout_s": 0.0},
        {"device": ""},
    ],
)
def test_link_config_validation(kwargs: dict[str, Any]) -> None:
    args: dict[str, Any] = {"device": "/dev/ttyACM0"} | kwargs
    with pytest.raises(ValueError):
        LinkConfig(**args)


def test_pty_transport_is_raw_never_blocks_and_cleans_up(tmp_path: Path) -> None:
    link_path = tmp_path / "fc"
    with PtyTransport(link_path, backlog_max_bytes=8192) as transport:
        assert link_path.is_symlink() and os.readlink(link_path) == transport.slave_name
        slave = os.open(link_path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            every_byte = bytes(range(256)) * 4  # CR, LF, ^C, ^S: nothing may be translated
            assert transport.write(every_byte)
            got = b""
            real_deadline = time.monotonic() + 5.0
            while len(got) < len(every_byte) and time.monotonic() < real_deadline:
                select.select([slave], [], [], 0.05)
                got += os.read(slave, 65536)
            assert got == every_byte
            os.write(slave, every_byte)
            back = b""
            while len(back) < len(every_byte) and time.monotonic() < real_deadline:
                select.select([transport.fileno()], [], [], 0.05)
                back += transport.read()
            assert back == every_byte
            # Nobody reads the slave now: the pty fills, then whole chunks are dropped.
            t0 = time.monotonic()
            results = [transport.write(bytes(1000)) for _ in range(200)]
            assert time.monotonic() - t0 < 1.0
            assert not all(results) and transport.counters["tx_dropped_chunks"] > 0
            assert transport.backlog_bytes <= 8192
        finally:
            os.close(slave)
    assert not link_path.exists()


def test_link_over_udp(tmp_path: Path) -> None:
    with UdpTransport(bind=("127.0.0.1", 0)) as transport:
        host, port = transport.address
        link = FlightControllerLink(LinkConfig(device=f"udpout:{host}:{port}"))
        link.open()
        try:
            emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True))
            t = 0.0
            real_deadline = time.monotonic() + REAL_BUDGET_S
            # The emulator answers whoever spoke last, so the companion speaks first.
            while not (link.fc_alive(t) and not link.rates_pending):
                t += 0.01
                if round(t * 100) % 100 == 1:
                    link.send_heartbeat()
                select.select([transport.fileno()], [], [], 0.002)
                emu.receive(transport.read(), t)
                transport.write(emu.tick(t, SENSORS))
                fd = link.fileno()
                if fd is not None:
                    select.select([fd], [], [], 0.002)
                link.poll(t)
                assert t < 10.0 and time.monotonic() < real_deadline
            assert set(link.rate_results.values()) == {mavlink2.MAV_RESULT_ACCEPTED}
        finally:
            link.close()


def test_sends_outside_open_and_close_are_counted_not_encoded(tmp_path: Path) -> None:
    link = FlightControllerLink(LinkConfig(device=str(tmp_path / "fc")))
    assert link.send_command(0.5, 0.0) is None
    link.send_heartbeat()
    link.send_statustext(mavlink2.MAV_SEVERITY_INFO, "hello")
    with pytest.raises(ValueError):
        link.send_named_float("much_too_long", 1.0, 0)  # a bad name raises, open or not
    assert link.counters == {"tx_not_open": 3}
    assert link.poll(0.0) == [] and link.last_command is None
    assert link.session.take_outbox() == []


def test_a_stalled_fc_port_drops_whole_frames_without_blocking(tmp_path: Path) -> None:
    path = tmp_path / "fc"
    with PtyTransport(path) as transport:
        link = FlightControllerLink(LinkConfig(device=str(path)))
        link.open()
        try:
            t0 = time.monotonic()
            for _ in range(3000):  # nobody reads the FC side: the pty, then the backlog, fill
                link.send_command(0.1, 0.0)
            assert time.monotonic() - t0 < 2.0
            sent, dropped = link.counters["tx_frames"], link.counters["tx_dropped_chunks"]
            assert dropped > 0 and sent + dropped == 3000
            emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True))
            real_deadline = time.monotonic() + REAL_BUDGET_S
            while emu.counters.get("rx_RC_CHANNELS_OVERRIDE", 0) < sent:
                select.select([transport.fileno()], [], [], 0.01)
                emu.receive(transport.read(), 0.0)
                link.poll(0.0)  # keeps the backlog moving
                assert time.monotonic() < real_deadline
            # Whole frames only: nothing was cut, so nothing after a drop was damaged either.
            assert "rx_bad_frame" not in emu.counters and "rx_garbage_bytes" not in emu.counters
            assert emu.internal_errors() == {}
        finally:
            link.close()
