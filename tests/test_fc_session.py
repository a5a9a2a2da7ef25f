"""The sans-I/O flight-controller session against the Rover emulator: bytes and simulated time
in, typed telemetry, outbox frames and state out. No pty, no socket, no clock."""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from hil.fc_emulator import (
    MODE_HOLD,
    MODE_MANUAL,
    EmulatorConfig,
    FlightControllerEmulator,
    SensorSnapshot,
)
from onboard.core import telemetry
from onboard.io import link_config
from onboard.io.fc_messages import Attitude, GlobalPosition, GpsRaw, Heartbeat, StatusText
from onboard.io.fc_session import FcSession, FcTimeMap, fc_rebooted
from onboard.io.link_config import UNUSED_ROVER_STREAM_IDS, LinkConfig
from onboard.io.mavframes import StatustextAssembler, split_frames

ROOT = Path(__file__).resolve().parents[1]
CFG = LinkConfig(device="never-opened")
SENSORS = SensorSnapshot(lat_deg=59.91, lon_deg=10.76, vn_mps=1.2, ve_mps=-0.4, yaw_rad=0.3)
DT_S = 0.01


def decode_frames(frames: list[bytes]) -> list[Any]:
    parser: Any = mavlink2.MAVLink(None)
    return [parser.decode(bytearray(frame)) for frame in frames]


def rate_requests(msgs: list[Any]) -> list[tuple[int, float]]:
    """(message id, interval us) of every MAV_CMD_SET_MESSAGE_INTERVAL among ``msgs``."""
    return [
        (int(m.param1), m.param2)
        for m in msgs
        if m.get_type() == "COMMAND_LONG" and m.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
    ]


class Encoder:
    """Another MAVLink node (the FC's other components, another vehicle) making frames."""

    def __init__(self, sysid: int, compid: int) -> None:
        self.out = bytearray()
        self.mav: Any = mavlink2.MAVLink(self, srcSystem=sysid, srcComponent=compid)

    def write(self, buf: bytes) -> None:
        self.out += buf

    def heartbeat(self, mav_type: int = mavlink2.MAV_TYPE_SURFACE_BOAT) -> bytes:
        self.mav.heartbeat_send(mav_type, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 129, 0, 4)
        data = bytes(self.out)
        self.out.clear()
        return data


class Pair:
    """Session and emulator back to back: each step the session's outbox goes to the emulator
    (unless ``lose_outbox``) and the emulator's telemetry to the session."""

    def __init__(self, cfg: LinkConfig = CFG, emu_cfg: EmulatorConfig | None = None) -> None:
        self.session = FcSession(cfg)
        self.emu = FlightControllerEmulator(emu_cfg or EmulatorConfig(armed_at_start=True))
        self.t = 0.0
        self.k = 0
        self.telemetry: list[Any] = []
        self.sent: list[Any] = []
        self.max_requests_per_step = 0
        self.lose_outbox = False

    def step(self) -> None:
        self.k += 1
        self.t = self.k * DT_S
        self.session.tick(self.t)
        out = self.session.take_outbox()
        msgs = decode_frames(out)
        self.sent += msgs
        self.max_requests_per_step = max(self.max_requests_per_step, len(rate_requests(msgs)))
        if not self.lose_outbox:
            self.emu.receive(b"".join(out), self.t)
        self.telemetry += self.session.receive(self.emu.tick(self.t, SENSORS), self.t)

    def run(self, sim_s: float) -> None:
        for _ in range(round(sim_s / DT_S)):
            self.step()

    def until(self, cond: Any, sim_timeout_s: float) -> None:
        for _ in range(round(sim_timeout_s / DT_S)):
            self.step()
            if cond():
                return
        raise AssertionError(f"condition not met within {sim_timeout_s} s simulated")

    def of(self, cls: type[Any]) -> list[Any]:
        return [m for m in self.telemetry if isinstance(m, cls)]


# ---- rate requests and acknowledgements ----------------------------------------------------


def test_first_heartbeat_starts_the_rate_requests_one_at_a_time() -> None:
    session = FcSession(CFG)
    emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True))
    assert not session.fc_alive(0.0) and not session.rates_pending
    session.receive(emu.tick(0.0, SENSORS), 0.0)
    assert session.fc_alive(0.0) and session.counters["fc_connected"] == 1
    out = session.take_outbox()
    assert split_frames(b"".join(out)) == out  # whole frames, one per entry
    assert rate_requests(decode_frames(out)) == [
        (mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 100_000.0)
    ]
    assert session.rates_pending and session.take_outbox() == []
    # Its ACK sends the next one, and only the next one.
    emu.receive(b"".join(out), 0.01)
    session.receive(emu.tick(0.01, SENSORS), 0.01)
    assert rate_requests(decode_frames(session.take_outbox())) == [
        (mavlink2.MAVLINK_MSG_ID_ATTITUDE, 25_000.0)
    ]
    assert session.rate_results == {"GLOBAL_POSITION_INT": mavlink2.MAV_RESULT_ACCEPTED}


def test_all_rates_are_acknowledged_and_the_streams_run_at_them() -> None:
    pair = Pair()
    pair.until(lambda: pair.session.fc_alive(pair.t) and not pair.session.rates_pending, 2.0)
    assert pair.max_requests_per_step == 1
    # The configured rates, then Rover's default streams we do not read turned off.
    expected = [*CFG.telemetry_rates_hz, *UNUSED_ROVER_STREAM_IDS]
    assert pair.session.rate_results == dict.fromkeys(expected, mavlink2.MAV_RESULT_ACCEPTED)
    for name, hz in CFG.telemetry_rates_hz.items():
        assert pair.emu.stream_interval_s(name) == pytest.approx(1.0 / hz)
    assert pair.emu.stream_interval_s("MISSION_CURRENT") is None  # streamed by default: off
    before = len(pair.of(Attitude))
    pair.run(1.0)
    assert 39 <= len(pair.of(Attitude)) - before <= 41
    assert pair.session.counters["rate_requests"] == len(expected)


def test_unused_streams_stay_on_when_asked_and_mission_current_is_kept_for_the_sync() -> None:
    pair = Pair(LinkConfig(device="x", stop_unused_streams=False))
    pair.until(lambda: pair.session.fc_alive(pair.t) and not pair.session.rates_pending, 2.0)
    assert set(pair.session.rate_results) == set(CFG.telemetry_rates_hz)
    synced = Pair()
    synced.session.plan_types = (mavlink2.MAV_MISSION_TYPE_MISSION,)
    synced.until(
        lambda: synced.session.fc_alive(synced.t) and not synced.session.rates_pending, 2.0
    )
    assert synced.emu.stream_interval_s("MISSION_CURRENT") == pytest.approx(1.0)
    assert synced.emu.stream_interval_s("SYS_STATUS") == pytest.approx(1.0)


def test_a_refused_rate_is_recorded_and_the_round_goes_on() -> None:
    cfg = LinkConfig(
        device="x",
        telemetry_rates_hz={"ATTITUDE": 40.0, "GPS_RAW_INT": 5.0},
        stop_unused_streams=False,
    )
    # SCHED_LOOP_RATE 25 Hz: 40 Hz is faster than 80 % of it, so Rover refuses.
    pair = Pair(cfg, EmulatorConfig(armed_at_start=True, sched_loop_rate_hz=25))
    pair.until(lambda: pair.session.fc_alive(pair.t) and not pair.session.rates_pending, 2.0)
    assert pair.session.rate_results == {
        "ATTITUDE": mavlink2.MAV_RESULT_DENIED,
        "GPS_RAW_INT": mavlink2.MAV_RESULT_ACCEPTED,
    }
    assert pair.session.counters["rate_refused_ATTITUDE"] == 1
    # The FC says why, in two STATUSTEXT pieces (the session hands them on as they come).
    assert "".join(m.text for m in pair.of(StatusText)).endswith("Increase SCHED_LOOP_RATE")


def test_a_lost_request_is_retried_after_the_retry_interval() -> None:
    pair = Pair()
    pair.lose_outbox = True
    pair.until(lambda: bool(rate_requests(pair.sent)), 2.0)
    t_first = pair.t
    pair.until(lambda: len(rate_requests(pair.sent)) == 2, 2.0)
    first, retry = rate_requests(pair.sent)
    assert first == retry and pair.t - t_first == pytest.approx(CFG.rate_request_retry_s, abs=0.02)
    assert pair.session.counters["rate_request_retries"] == 1
    pair.lose_outbox = False
    pair.until(lambda: not pair.session.rates_pending, 3.0)
    assert set(pair.session.rate_results.values()) == {mavlink2.MAV_RESULT_ACCEPTED}


def test_no_retry_while_the_fc_is_silent() -> None:
    session = FcSession(CFG)
    session.receive(
        FlightControllerEmulator(EmulatorConfig(armed_at_start=True)).tick(0.0, SENSORS), 0.0
    )
    assert len(rate_requests(decode_frames(session.take_outbox()))) == 1
    session.tick(0.4)
    assert session.take_outbox() == []
    session.tick(0.5)
    assert len(rate_requests(decode_frames(session.take_outbox()))) == 1
    session.tick(CFG.heartbeat_timeout_s + 1.0)  # no heartbeat since 0: nobody to ask
    assert session.take_outbox() == [] and session.rates_pending


# ---- liveness, reboots ---------------------------------------------------------------------


def test_only_the_autopilots_vehicle_heartbeat_counts() -> None:
    session = FcSession(CFG)
    camera = Encoder(sysid=1, compid=100)
    gcs_type = Encoder(sysid=1, compid=1)
    other_boat = Encoder(sysid=7, compid=1)
    session.receive(camera.heartbeat(), 0.0)
    session.receive(gcs_type.heartbeat(mavlink2.MAV_TYPE_GCS), 0.0)
    session.receive(other_boat.heartbeat(), 0.0)
    assert not session.fc_alive(0.0) and session.last_fc_heartbeat is None
    assert session.counters["drop_other_sysid"] == 1
    assert session.take_outbox() == []
    hb = session.receive(Encoder(sysid=1, compid=1).heartbeat(), 2.0)
    assert isinstance(hb[0], Heartbeat) and session.last_fc_heartbeat == hb[0]
    assert session.last_fc_heartbeat_s == 2.0 and hb[0].armed
    assert session.fc_alive(2.0 + CFG.heartbeat_timeout_s)
    assert not session.fc_alive(2.0 + CFG.heartbeat_timeout_s + 0.01)


def test_back_after_a_heartbeat_timeout_asks_for_the_rates_again() -> None:
    pair = Pair()
    pair.until(lambda: not pair.session.rates_pending and pair.session.fc_alive(pair.t), 2.0)
    pair.emu.reboot(pair.t)
    pair.emu.muted = True  # a reboot takes seconds; nothing comes out meanwhile
    pair.until(lambda: not pair.session.fc_alive(pair.t), CFG.heartbeat_timeout_s + 1.0)
    pair.emu.muted = False
    pair.until(lambda: pair.emu.stream_interval_s("ATTITUDE") == pytest.approx(0.025), 2.0)
    assert pair.session.counters["fc_connected"] == 2


def test_a_reboot_without_heartbeat_timeout_is_detected_from_boot_time() -> None:
    pair = Pair()
    pair.until(lambda: not pair.session.rates_pending and pair.session.fc_alive(pair.t), 2.0)
    pair.run(3.0)
    pair.emu.reboot(pair.t)  # instant: the heartbeat never stops
    pair.until(lambda: pair.emu.stream_interval_s("ATTITUDE") == pytest.approx(0.025), 2.0)
    assert pair.session.counters["fc_reboot_detected"] == 1
    assert pair.session.counters["fc_connected"] == 1


def test_boot_time_going_back_a_little_is_reordering_not_a_reboot() -> None:
    assert not fc_rebooted(None, 0)
    assert not fc_rebooted(5000, 4000)
    assert fc_rebooted(5000, 3999)


def test_time_map_offset_is_the_smallest_delay_in_its_window() -> None:
    fc = FcTimeMap()
    # Transport delay 20-60 ms, FC clock 100 s behind the loop's.
    delays = [0.06, 0.02, 0.05, 0.04]
    for k in range(40):
        t_boot = 0.1 * k
        t_loop = fc.to_loop(round(t_boot * 1000), 100.0 + t_boot + delays[k % 4])
        assert t_loop == pytest.approx(100.0 + t_boot + 0.02, abs=1e-9) or k < 2
    # A reboot (boot time goes back) starts again from the next message.
    assert fc.to_loop(500, 200.0) == pytest.approx(200.0)
    # A receive time stamped too early (a stall between reading the clock and the link) pulls
    # the offset down, but only until it leaves the window.
    fc = FcTimeMap()
    assert fc.to_loop(1000, 10.0) == pytest.approx(10.0)
    assert fc.to_loop(6000, 10.05) == pytest.approx(10.05)  # sent at 15.0, stamped 10.05
    assert fc.to_loop(7000, 15.5) == pytest.approx(11.05)  # 4.45 s early: the stall's offset
    assert fc.to_loop(8000, 17.0) == pytest.approx(16.5)  # out of the window: forgotten


# ---- telemetry -----------------------------------------------------------------------------


def test_telemetry_comes_out_typed_and_in_si_units() -> None:
    pair = Pair()
    pair.until(lambda: all(pair.of(c) for c in (GlobalPosition, Attitude, GpsRaw)), 2.0)
    gp: GlobalPosition = pair.of(GlobalPosition)[-1]
    assert (gp.lat_deg, gp.lon_deg) == pytest.approx((59.91, 10.76), abs=1e-7)
    assert (gp.vn_mps, gp.ve_mps) == pytest.approx((1.2, -0.4), abs=0.01)
    assert pair.of(Attitude)[-1].yaw_rad == pytest.approx(0.3, abs=1e-6)
    assert pair.of(GpsRaw)[-1].vel_mps == pytest.approx(math.hypot(1.2, 0.4), abs=0.01)
    assert all(m.t_rx_s <= pair.t for m in pair.telemetry)


def test_the_rx_tap_sees_every_valid_frame_before_any_filter() -> None:
    session = FcSession(CFG)
    tapped: list[bytes] = []
    session.rx_frame_tap = tapped.append
    ours = FlightControllerEmulator(EmulatorConfig(armed_at_start=True)).tick(0.0, SENSORS)
    theirs = FlightControllerEmulator(EmulatorConfig(armed_at_start=True, system_id=7)).tick(
        0.0, SENSORS
    )
    session.receive(b"\x00garbage" + ours + theirs, 0.0)
    assert tapped == split_frames(ours) + split_frames(theirs)
    assert session.counters["drop_other_sysid"] == len(split_frames(theirs))
    assert session.frames_received == len(tapped)


@settings(max_examples=100, deadline=None)
@given(data=st.binary(max_size=2000), chunk=st.integers(min_value=1, max_value=300))
def test_arbitrary_bytes_never_raise_and_good_frames_still_come_through(
    data: bytes, chunk: int
) -> None:
    session = FcSession(CFG)
    for k in range(0, len(data), chunk):
        session.receive(data[k : k + chunk], 0.0)
    good = FlightControllerEmulator(EmulatorConfig(armed_at_start=True)).tick(1.0, SENSORS)
    # Zeros first: a stray start byte in the garbage may claim up to 280 bytes.
    got = session.receive(bytes(300) + good, 1.0)
    assert any(isinstance(m, Heartbeat) for m in got)
    assert "internal_error" not in session.counters


def test_an_internal_error_is_counted_not_raised(monkeypatch: pytest.MonkeyPatch) -> None:
    session = FcSession(CFG)

    def boom(*args: object) -> None:
        raise RuntimeError("session bug")

    monkeypatch.setattr(session, "_handle_rx", boom)
    assert (
        session.receive(
            FlightControllerEmulator(EmulatorConfig(armed_at_start=True)).tick(0.0, SENSORS), 0.0
        )
        == []
    )
    assert session.counters["internal_error"] == 1


# ---- what goes out -------------------------------------------------------------------------


def test_rc_override_reaches_the_emulators_mixer() -> None:
    session = FcSession(CFG)
    emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True))
    cmd = session.send_command(-0.5, 0.3)
    (msg,) = decode_frames(session.take_outbox())
    assert msg.get_type() == "RC_CHANNELS_OVERRIDE"
    assert (msg.get_srcSystem(), msg.target_system, msg.target_component) == (255, 1, 1)
    assert (msg.chan1_raw, msg.chan3_raw) == (cmd.steering_pwm_us, cmd.throttle_pwm_us)
    assert msg.chan2_raw == msg.chan8_raw == 65535 and msg.chan9_raw == msg.chan18_raw == 0
    assert cmd.steering_flipped and session.last_command == cmd
    assert session.counters["tx_commands"] == 1
    emu.receive(msg.get_msgbuf(), 0.0)
    out = emu.outputs(0.0)
    # Reversing: Rover negates steering, which the encoding compensated for.
    assert out.throttle == pytest.approx(-0.5, abs=0.011)
    assert out.steering == pytest.approx(0.3, abs=0.01)
    session.release()
    emu.receive(b"".join(session.take_outbox()), 0.1)
    assert not emu.outputs(0.1).override_active


def test_manual_control_axes_and_release() -> None:
    session = FcSession(LinkConfig(device="x", command="manual_control"))
    emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True))
    session.send_command(0.6, -0.4)
    (msg,) = decode_frames(session.take_outbox())
    assert msg.get_type() == "MANUAL_CONTROL" and msg.target == 1
    assert (msg.x, msg.r) == (32767, 32767)  # unused by Rover: marked invalid
    emu.receive(msg.get_msgbuf(), 0.0)
    out = emu.outputs(0.0)
    assert out.throttle == pytest.approx(0.6, abs=0.011)
    assert out.steering == pytest.approx(-0.4, abs=0.01)
    session.release()
    (release,) = decode_frames(session.take_outbox())
    assert (release.x, release.y, release.z, release.r) == (32767,) * 4
    emu.receive(release.get_msgbuf(), 0.1)
    assert not emu.outputs(0.1).override_active


def test_heartbeats_set_mode_and_named_floats() -> None:
    session = FcSession(CFG)
    emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True))
    session.send_heartbeat()
    heartbeats = decode_frames(session.take_outbox())
    assert [m.get_type() for m in heartbeats] == ["HEARTBEAT"] * CFG.command_copies
    assert heartbeats[0].type == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER
    assert heartbeats[0].get_srcComponent() == mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER
    session.send_set_mode(MODE_HOLD)
    emu.receive(b"".join(session.take_outbox()), 0.0)
    assert emu.mode == MODE_HOLD
    session.send_set_mode(MODE_MANUAL)
    emu.receive(b"".join(session.take_outbox()), 0.1)
    assert emu.mode == MODE_MANUAL
    session.send_named_float("xte", 1.5, 2**32 + 7)
    (named,) = decode_frames(session.take_outbox())
    assert (named.name, named.value, named.time_boot_ms) == ("xte", 1.5, 7)
    for bad in ("", "much_too_long", "\u00e6"):
        with pytest.raises(ValueError):
            session.send_named_float(bad, 1.0, 0)
    assert session.take_outbox() == []


def test_a_long_statustext_arrives_whole_and_capped() -> None:
    session = FcSession(CFG)
    emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True))
    session.send_statustext(mavlink2.MAV_SEVERITY_WARNING, "fence margin breach " * 5)
    session.send_statustext(mavlink2.MAV_SEVERITY_INFO, "ok")
    session.send_statustext(mavlink2.MAV_SEVERITY_INFO, "z" * 500)
    emu.receive(b"".join(session.take_outbox()), 0.0)
    assembler = StatustextAssembler(lambda key, n: None)
    texts = [t for t in (assembler.add(m) for m in emu.inbox) if t is not None]
    assert texts[:2] == [
        (mavlink2.MAV_SEVERITY_WARNING, 255, "fence margin breach " * 5),
        (mavlink2.MAV_SEVERITY_INFO, 255, "ok"),
    ]
    assert [m.id for m in emu.inbox] == [1, 1, 1, 0, 2, 2, 2, 2]
    assert emu.internal_errors() == {}


# ---- no I/O, and configuration without pymavlink -------------------------------------------


def _run_python(code: str) -> None:
    subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=ROOT, check=True, timeout=60)


@pytest.mark.process
def test_the_session_imports_nothing_that_does_io() -> None:
    _run_python(
        """
        import sys
        import onboard.io.fc_session
        loaded = {"pymavlink.mavutil", "serial", "socket", "select", "selectors", "zenoh"}
        assert not loaded & set(sys.modules), loaded & set(sys.modules)
        """
    )


@pytest.mark.process
def test_config_messages_and_sticks_load_where_pymavlink_does_not() -> None:
    _run_python(
        """
        import importlib.abc
        import sys

        class Missing(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] in ("pymavlink", "serial", "zenoh"):
                    raise ImportError(f"{name} is not installed here")
                return None

        sys.meta_path.insert(0, Missing())
        from onboard.io.fc_messages import Heartbeat
        from onboard.io.link_config import LinkConfig
        from onboard.io.sticks import encode_sticks

        cfg = LinkConfig(device="/dev/ttyACM0", telemetry_rates_hz={"ATTITUDE": 20.0})
        assert encode_sticks(cfg, 0.5, 0.0).throttle_pwm_us > 1500
        assert Heartbeat(0.0, 1, 1, 10, 3, 129, 0, 4).armed
        try:
            LinkConfig(device="/dev/ttyACM0", baud=12345)
        except ValueError:
            pass
        else:
            raise AssertionError("bad baud accepted")
        """
    )


def test_the_plain_mavlink_numbers_are_the_dialects() -> None:
    for name, msg_id in (
        *link_config.TELEMETRY_MESSAGE_IDS.items(),
        *link_config.UNUSED_ROVER_STREAM_IDS.items(),
    ):
        assert msg_id == getattr(mavlink2, f"MAVLINK_MSG_ID_{name}"), name
    assert link_config.MAV_COMP_ID_AUTOPILOT1 == mavlink2.MAV_COMP_ID_AUTOPILOT1
    assert link_config.MAV_COMP_ID_ONBOARD_COMPUTER == mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER
    assert telemetry.MAV_MODE_FLAG_SAFETY_ARMED == mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    assert (telemetry.ROVER_MODE_MANUAL, telemetry.ROVER_MODE_HOLD) == (MODE_MANUAL, MODE_HOLD)


# ---- steering while reversing ---------------------------------------------------------------


@pytest.mark.parametrize("kind", ["separate", "skid"])
def test_braking_turns_the_way_the_controller_asked(kind: str) -> None:
    """Reverse thrust (braking on a speed step down) with a starboard yaw command: the FC's
    outputs turn starboard for both thruster kinds (Rover negates a rudder boat's steering
    twice while reversing and a skid boat's once)."""
    session = FcSession(CFG, thruster_kind=kind)  # type: ignore[arg-type]
    emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True, frame=kind))  # type: ignore[arg-type]
    session.send_command(-0.6, 0.3)
    emu.receive(b"".join(session.take_outbox()), 0.0)
    out = emu.outputs(0.0)
    assert out.throttle < 0.0
    turning = out.steering if kind == "separate" else 0.5 * (out.left - out.right)
    assert turning > 0.0


def test_a_skid_compensation_on_a_rudder_boat_turns_the_wrong_way() -> None:
    """What the single flip of a skid boat does on a rudder boat: the rudder goes the wrong
    way whenever it reverses (the case the thruster kind decides)."""
    session = FcSession(CFG, thruster_kind="skid")
    emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True, frame="separate"))
    session.send_command(-0.6, 0.3)
    emu.receive(b"".join(session.take_outbox()), 0.0)
    assert emu.outputs(0.0).steering < 0.0
