"""Rover emulator core, fed bytes from a real pymavlink encoder; time is simulated."""

from __future__ import annotations

import math
import random
from dataclasses import replace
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

UINT16_MAX = 65535
SENSORS = SensorSnapshot(lat_deg=59.9, lon_deg=10.7, vn_mps=1.0, ve_mps=0.5, yaw_rad=0.3)


class Encoder:
    """A companion (or impostor) producing MAVLink 2 bytes."""

    def __init__(self, sysid: int = 255, compid: int = 191) -> None:
        self.out = bytearray()
        self.mav: Any = mavlink2.MAVLink(self, srcSystem=sysid, srcComponent=compid)

    def write(self, buf: bytes) -> None:
        self.out += buf

    def take(self) -> bytes:
        data = bytes(self.out)
        self.out.clear()
        return data

    def heartbeat(self) -> bytes:
        self.mav.heartbeat_send(
            mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 4
        )
        return self.take()

    def override(self, ch1: int, ch3: int, target: int = 1) -> bytes:
        chans = [ch1, UINT16_MAX, ch3] + [UINT16_MAX] * 5 + [0] * 10
        self.mav.rc_channels_override_send(target, 1, *chans)
        return self.take()

    def manual_control(self, y: int, z: int, target: int = 1) -> bytes:
        self.mav.manual_control_send(target, 32767, y, z, 32767, 0)
        return self.take()

    def set_interval(self, msg_id: int, interval_us: float, p3: float = 0.0) -> bytes:
        self.mav.command_long_send(
            1, 1, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, interval_us, p3, 0, 0, 0, 0
        )
        return self.take()

    def set_mode(self, custom_mode: int) -> bytes:
        self.mav.command_long_send(
            1,
            1,
            mavlink2.MAV_CMD_DO_SET_MODE,
            0,
            mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            custom_mode,
            0,
            0,
            0,
            0,
            0,
        )
        return self.take()


def decode_all(data: bytes) -> list[Any]:
    parser: Any = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    return [m for m in parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]


def run(emu: FlightControllerEmulator, t0_s: float, t1_s: float, dt_s: float = 0.001) -> list[Any]:
    """Tick over (t0, t1] every dt; return the decoded messages."""
    out = bytearray()
    steps = round((t1_s - t0_s) / dt_s)
    for k in range(1, steps + 1):
        out += emu.tick(t0_s + k * dt_s, SENSORS)
    return decode_all(bytes(out))


def test_override_accepted_from_gcs() -> None:
    emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True))
    gcs = Encoder()
    emu.receive(gcs.heartbeat() + gcs.override(ch1=1600, ch3=1700), 1.0)
    out = emu.outputs(1.1)
    assert out.override_active
    # RC_Channel::pwm_to_angle_dz with a 30 us dead zone, integer control_in.
    assert out.throttle == pytest.approx((100 * 170 // 370) / 100)
    assert out.steering == pytest.approx((4500 * 70 // 370) / 4500)
    assert out.left == pytest.approx(out.throttle + out.steering)
    assert out.right == pytest.approx(out.throttle - out.steering)
    assert out.servo_us[0] == int(1500 + out.left * 400)
    assert out.servo_us[2] == int(1500 + out.right * 400)


def test_override_ignored_from_another_sysid() -> None:
    emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True))
    emu.receive(Encoder(sysid=42).override(ch1=1900, ch3=1900), 1.0)
    out = emu.outputs(1.1)
    assert not out.override_active
    assert (out.throttle, out.steering) == (0.0, 0.0)
    assert out.servo_us[0] == out.servo_us[2] == 1500
    assert emu.counters["rc_override_wrong_sysid"] == 1


def test_override_for_another_vehicle_is_ignored() -> None:
    emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True))
    emu.receive(Encoder().override(ch1=1900, ch3=1900, target=7), 1.0)
    assert not emu.outputs(1.1).override_active


def test_outputs_return_to_neutral_three_seconds_after_last_override() -> None:
    emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True))
    gcs = Encoder()
    emu.receive(gcs.override(ch1=1500, ch3=1900), 10.0)
    assert emu.outputs(12.999).throttle == 1.0
    out = emu.outputs(13.0)
    assert not out.override_active and out.throttle == 0.0
    assert out.servo_us[0] == out.servo_us[2] == 1500


def test_zero_releases_and_uint16_max_leaves_channel_unchanged() -> None:
    emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True))
    gcs = Encoder()
    emu.receive(gcs.override(ch1=1900, ch3=1900), 0.0)
    emu.receive(gcs.override(ch1=UINT16_MAX, ch3=0), 0.5)
    out = emu.outputs(0.6)
    assert out.throttle == 0.0  # ch3 released back to (absent) RC
    assert out.steering == 1.0  # ch1 untouched


def test_manual_control_axes_as_rover_reads_them() -> None:
    emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True))
    gcs = Encoder()
    # y = steering, z = throttle: radio_min + (max - min) * (v + 1000) / 2000.
    emu.receive(gcs.manual_control(y=500, z=1000), 0.0)
    out = emu.outputs(0.1)
    assert out.steering == pytest.approx((4500 * (1700 - 1530) // 370) / 4500)
    assert out.throttle == 1.0
    emu.receive(gcs.manual_control(y=0, z=0, target=2), 0.2)  # not for us: ignored
    assert emu.outputs(0.3).throttle == 1.0
    emu.receive(Encoder(sysid=9).manual_control(y=0, z=0), 0.4)
    assert emu.outputs(0.5).throttle == 1.0
    assert emu.counters["manual_control_not_for_us"] == 1
    assert emu.counters["manual_control_wrong_sysid"] == 1


def test_steering_reverses_with_negative_throttle_by_default() -> None:
    for steer_type, expected_sign in (("default", -1.0), ("dir_unchanged", 1.0)):
        emu = FlightControllerEmulator(
            EmulatorConfig(armed_at_start=True, pilot_steer_type=steer_type)
        )  # type: ignore[arg-type]
        emu.receive(Encoder().override(ch1=1900, ch3=1100), 0.0)
        out = emu.outputs(0.1)
        assert out.throttle == -1.0
        assert out.steering == expected_sign


def test_skid_mixer_and_saturation() -> None:
    emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True))
    gcs = Encoder()
    emu.receive(gcs.override(ch1=1900, ch3=1900), 0.0)
    out = emu.outputs(0.1)
    # |t| + |s| = 2: MOT_STR_THR_MIX 0.5 scales both by half -> left full, right stopped.
    assert (out.left, out.right) == (1.0, 0.0)
    assert out.servo_us[0] == 1900 and out.servo_us[2] == 1500
    emu.receive(gcs.override(ch1=1100, ch3=1715), 0.2)
    out = emu.outputs(0.3)
    assert out.throttle == 0.5 and out.steering == -1.0
    # Saturation 1.5: steering scaled to -2/3, throttle gets what is left (1/3).
    assert out.left == pytest.approx(-1 / 3)
    assert out.right == pytest.approx(1.0)


def test_separate_frame_outputs() -> None:
    emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True, frame="separate"))
    emu.receive(Encoder().override(ch1=1100, ch3=1900), 0.0)
    out = emu.outputs(0.1)
    assert out.servo_us[0] == 1100  # steering full left
    assert out.servo_us[2] == 1900  # throttle full ahead
    assert out.left == out.right == 1.0


def test_rudder_keeps_its_sign_in_reverse_and_skid_steering_is_negated_once() -> None:
    """Rover 4.7 SITL motorboat: RC1 1700 gave SERVO1 1680 with RC3 at 1700 and at 1300
    (Mode::get_pilot_input and AP_MotorsUGV::output_regular both negate while reversing)."""
    rudder = FlightControllerEmulator(EmulatorConfig(armed_at_start=True, frame="separate"))
    skid = FlightControllerEmulator(EmulatorConfig(armed_at_start=True, frame="skid"))
    gcs = Encoder()
    for t, ch3 in ((0.0, 1700), (1.0, 1300)):
        frame = gcs.override(ch1=1700, ch3=ch3)
        rudder.receive(frame, t)
        skid.receive(frame, t)
        out = rudder.outputs(t + 0.1)
        assert out.servo_us[0] > 1500 and out.steering > 0.0  # same rudder side both ways
        mixed = skid.outputs(t + 0.1)
        assert (mixed.steering > 0.0) == (ch3 > 1500)  # negated once while reversing


def _arm(emu: FlightControllerEmulator, t_s: float, force: bool = False) -> list[Any]:
    gcs = Encoder()
    gcs.mav.command_long_send(
        1, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 21196 if force else 0, 0, 0, 0, 0, 0
    )
    emu.receive(gcs.take(), t_s)
    return run(emu, t_s, t_s + 0.01)


def test_boots_disarmed_outputs_trim_and_refuses_to_arm_off_neutral() -> None:
    emu = FlightControllerEmulator(EmulatorConfig(frame="separate"))
    assert not emu.armed
    hb = [m for m in run(emu, 0.0, 1.1) if m.get_type() == "HEARTBEAT"][-1]
    assert not hb.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == mavlink2.MAV_STATE_STANDBY
    emu.receive(Encoder().override(ch1=1700, ch3=1600), 2.0)
    out = emu.outputs(2.0)
    assert (out.throttle, out.steering) == (0.0, 0.0)
    assert out.servo_us[0] == out.servo_us[2] == 1500 and not out.armed
    msgs = _arm(emu, 2.1)
    acks = [m for m in msgs if m.get_type() == "COMMAND_ACK"]
    assert acks[-1].result == mavlink2.MAV_RESULT_FAILED and not emu.armed
    texts = [m.text for m in msgs if m.get_type() == "STATUSTEXT"]
    assert "Arm: Roll (RC1) is not neutral" in texts
    assert "Arm: Throttle (RC3) is not neutral" in texts
    # Within the 30 us dead zone counts as neutral.
    emu.receive(Encoder().override(ch1=1520, ch3=1490), 3.0)
    acks = [m for m in _arm(emu, 3.1) if m.get_type() == "COMMAND_ACK"]
    assert acks[-1].result == mavlink2.MAV_RESULT_ACCEPTED and emu.armed
    emu.receive(Encoder().override(ch1=1700, ch3=1700), 3.2)
    assert emu.outputs(3.3).throttle > 0.0
    emu.reboot(4.0)
    assert not emu.armed  # a reboot comes back disarmed


def test_forced_arm_skips_the_stick_check() -> None:
    emu = FlightControllerEmulator(EmulatorConfig())
    emu.receive(Encoder().override(ch1=1700, ch3=1700), 0.0)
    _arm(emu, 0.1, force=True)
    assert emu.armed and emu.outputs(0.2).throttle > 0.0


def test_sys_status_shows_no_fence_breach_to_a_ground_station() -> None:
    """MAVProxy's fence module says "fence breach" when the GEOFENCE health bit drops."""
    emu = FlightControllerEmulator(EmulatorConfig())
    emu.receive(Encoder().set_interval(mavlink2.MAVLINK_MSG_ID_SYS_STATUS, 100_000), 0.0)
    status = [m for m in run(emu, 0.0, 0.5) if m.get_type() == "SYS_STATUS"][-1]
    fence = mavlink2.MAV_SYS_STATUS_GEOFENCE
    assert status.onboard_control_sensors_present & fence
    assert status.onboard_control_sensors_health & fence
    assert not status.onboard_control_sensors_enabled & fence
    assert status.onboard_control_sensors_health & mavlink2.MAV_SYS_STATUS_SENSOR_GPS


def test_gcs_failsafe_neutralises_and_holds() -> None:
    cfg = EmulatorConfig(
        armed_at_start=True, rc_override_timeout_s=-1.0
    )  # isolate the failsafe from the timeout
    emu = FlightControllerEmulator(cfg)
    gcs = Encoder()
    assert not emu.gcs_failsafe_active(100.0)  # never seen: never failsafe
    for k in range(11):
        emu.receive(gcs.heartbeat(), float(k))
    emu.receive(gcs.override(ch1=1500, ch3=1800), 10.0)
    # FS_GCS_TIMEOUT 5 s, then FS_TIMEOUT 1.5 s before the action.
    assert emu.outputs(16.5).throttle > 0.0
    out = emu.outputs(16.51)
    assert out.gcs_failsafe and out.mode == MODE_HOLD
    assert (out.throttle, out.steering) == (0.0, 0.0)
    # Heartbeats again: failsafe clears but HOLD stays until a mode change, like Rover.
    emu.receive(gcs.heartbeat() + gcs.override(ch1=1500, ch3=1800), 20.0)
    out = emu.outputs(20.1)
    assert not out.gcs_failsafe and out.mode == MODE_HOLD and out.throttle == 0.0
    emu.receive(gcs.set_mode(MODE_MANUAL) + gcs.override(ch1=1500, ch3=1800), 20.2)
    assert emu.outputs(20.3).throttle > 0.0
    acks = [m for m in run(emu, 20.3, 20.4) if m.get_type() == "COMMAND_ACK"]
    assert [(a.command, a.result) for a in acks] == [
        (mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_RESULT_ACCEPTED)
    ]
    assert acks[0].target_system == 255 and acks[0].target_component == 191


def test_failsafe_action_none_only_clears_overrides() -> None:
    emu = FlightControllerEmulator(
        EmulatorConfig(armed_at_start=True, rc_override_timeout_s=-1.0, failsafe_action="none")
    )
    gcs = Encoder()
    emu.receive(gcs.heartbeat() + gcs.override(ch1=1500, ch3=1900), 0.0)
    out = emu.outputs(6.6)
    assert out.gcs_failsafe and out.mode == MODE_MANUAL and out.throttle == 0.0


def count(messages: list[Any], mtype: str) -> int:
    return sum(1 for m in messages if m.get_type() == mtype)


def test_message_interval_request_is_honoured() -> None:
    emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True))
    gcs = Encoder()
    msg_id = mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
    emu.receive(gcs.set_interval(msg_id, 50_000), 0.0)  # 20 Hz
    messages = run(emu, 0.0, 10.0)
    assert count(messages, "GLOBAL_POSITION_INT") == 200
    assert count(messages, "ATTITUDE") == 11  # untouched default, 1 Hz: due at 0, 1, .., 10
    assert count(messages, "HEARTBEAT") == 11
    acks = [m for m in messages if m.get_type() == "COMMAND_ACK"]
    assert [(a.command, a.result) for a in acks] == [
        (mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAV_RESULT_ACCEPTED)
    ]


def test_forty_hz_is_accepted_and_faster_is_refused() -> None:
    emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True))
    gcs = Encoder()
    att = mavlink2.MAVLINK_MSG_ID_ATTITUDE
    emu.receive(gcs.set_interval(att, 25_000), 0.0)  # 40 Hz = 80 % of SCHED_LOOP_RATE 50
    emu.receive(gcs.set_interval(mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT, 1e6 / 41), 0.0)
    messages = run(emu, 0.0, 10.0)
    assert count(messages, "ATTITUDE") == 400
    assert count(messages, "GPS_RAW_INT") == 11  # refused: stays at its 1 Hz default
    results = [m.result for m in messages if m.get_type() == "COMMAND_ACK"]
    assert results == [mavlink2.MAV_RESULT_ACCEPTED, mavlink2.MAV_RESULT_DENIED]
    chunks = [m for m in messages if m.get_type() == "STATUSTEXT"]
    assert len({m.id for m in chunks}) == 1 and chunks[0].id != 0
    assert [m.chunk_seq for m in chunks] == [0, 1]
    text = "".join(m.text for m in chunks)
    assert text == "Requested rate for message ID 24 too fast. Increase SCHED_LOOP_RATE"


@pytest.mark.parametrize(
    ("msg_id", "interval_us", "p3", "result", "interval_s"),
    [
        (mavlink2.MAVLINK_MSG_ID_ATTITUDE, -1, 0.0, mavlink2.MAV_RESULT_ACCEPTED, None),
        (mavlink2.MAVLINK_MSG_ID_ATTITUDE, 0, 0.0, mavlink2.MAV_RESULT_ACCEPTED, 1.0),
        (mavlink2.MAVLINK_MSG_ID_ATTITUDE, -5, 0.0, mavlink2.MAV_RESULT_DENIED, 1.0),
        (mavlink2.MAVLINK_MSG_ID_ATTITUDE, 100_000, 1.0, mavlink2.MAV_RESULT_DENIED, 1.0),
        (mavlink2.MAVLINK_MSG_ID_ATTITUDE, math.nan, 0.0, mavlink2.MAV_RESULT_DENIED, 1.0),
        (mavlink2.MAVLINK_MSG_ID_RANGEFINDER, 100_000, 0.0, mavlink2.MAV_RESULT_DENIED, None),
    ],
)
def test_message_interval_edge_cases(
    msg_id: int, interval_us: float, p3: float, result: int, interval_s: float | None
) -> None:
    emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True))
    emu.receive(Encoder().set_interval(msg_id, interval_us, p3), 0.0)
    acks = [m for m in run(emu, 0.0, 0.01) if m.get_type() == "COMMAND_ACK"]
    assert [a.result for a in acks] == [result]
    if msg_id == mavlink2.MAVLINK_MSG_ID_ATTITUDE:
        assert emu.stream_interval_s("ATTITUDE") == interval_s


def test_reboot_restores_default_rates() -> None:
    emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True))
    emu.receive(Encoder().set_interval(mavlink2.MAVLINK_MSG_ID_ATTITUDE, 50_000), 0.0)
    assert emu.stream_interval_s("ATTITUDE") == pytest.approx(0.05)
    emu.reboot(5.0)
    assert emu.stream_interval_s("ATTITUDE") == 1.0
    assert emu.counters["reboots"] == 1


def test_telemetry_muted() -> None:
    emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True))
    emu.muted = True
    assert emu.tick(0.0, SENSORS) == b""
    emu.muted = False
    assert count(decode_all(emu.tick(1.0, SENSORS)), "HEARTBEAT") == 1


def test_telemetry_content_and_units() -> None:
    emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True))
    msgs = {m.get_type(): m for m in decode_all(emu.tick(0.0, SENSORS))}
    assert set(msgs) == {
        "HEARTBEAT",
        "SYS_STATUS",
        "GPS_RAW_INT",
        "ATTITUDE",
        "GLOBAL_POSITION_INT",
        "SERVO_OUTPUT_RAW",
        "MISSION_CURRENT",
    }
    hb = msgs["HEARTBEAT"]
    assert (hb.type, hb.autopilot, hb.custom_mode) == (
        mavlink2.MAV_TYPE_SURFACE_BOAT,
        mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
        MODE_MANUAL,
    )
    assert hb.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    gp = msgs["GLOBAL_POSITION_INT"]
    assert (gp.lat, gp.lon, gp.vx, gp.vy) == (599_000_000, 107_000_000, 100, 50)
    assert gp.hdg == int(math.degrees(0.3) * 100)
    gps = msgs["GPS_RAW_INT"]
    assert gps.eph == 80 and gps.vel == int(math.hypot(1.0, 0.5) * 100)
    assert gps.cog == int(math.degrees(math.atan2(0.5, 1.0)) * 100)


def test_broken_sensor_values_go_on_the_wire_without_raising() -> None:
    emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True))
    broken = replace(
        SENSORS, lat_deg=math.nan, yaw_rad=math.nan, yawspeed_rad_s=math.inf, vn_mps=1e9
    )
    msgs = {m.get_type(): m for m in decode_all(emu.tick(0.0, broken))}
    assert math.isnan(msgs["ATTITUDE"].yaw) and math.isinf(msgs["ATTITUDE"].yawspeed)
    gp = msgs["GLOBAL_POSITION_INT"]
    assert gp.lat == 0 and gp.hdg == UINT16_MAX and gp.vx == 32767


def assert_no_internal_error(emu: FlightControllerEmulator) -> None:
    """The emulator catches its own exceptions so as to keep running; only its counters tell."""
    assert emu.internal_errors() == {}, emu.counters


@settings(max_examples=200, deadline=None)
@given(data=st.binary(max_size=2000), chunk=st.integers(min_value=1, max_value=300))
def test_arbitrary_bytes_never_raise(data: bytes, chunk: int) -> None:
    emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True))
    gcs = Encoder()
    for k in range(0, len(data), chunk):
        emu.receive(data[k : k + chunk], 0.0)
    # Then a valid frame, so that the handlers run too, behind whatever the garbage left.
    emu.receive(bytes(300) + gcs.heartbeat() + gcs.set_interval(30, 100_000), 0.1)
    emu.outputs(0.1)
    emu.tick(0.1, SENSORS)
    assert emu.counters.get("rx_COMMAND_LONG") == 1
    assert_no_internal_error(emu)


@pytest.mark.parametrize(
    ("target", "counter"),
    [
        ("_handle", "rx_handler_error"),  # a message handler
        ("_scanner", "rx_internal_error"),  # the frame scanner under receive()
        ("_encode", "tx_encode_error_HEARTBEAT"),  # a telemetry encoder under tick()
    ],
)
def test_an_exception_inside_the_emulator_fails_the_check(
    monkeypatch: pytest.MonkeyPatch, target: str, counter: str
) -> None:
    """What makes the checks above able to fail: a swallowed exception is in the counters."""

    def boom(*args: object) -> Any:
        raise RuntimeError("emulator bug")

    class Broken:
        def feed(self, data: bytes) -> Any:
            raise RuntimeError("emulator bug")

    emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True))
    if target == "_scanner":
        monkeypatch.setattr(emu._links[0], "scanner", Broken())
    else:
        monkeypatch.setattr(emu, target, boom)
    emu.receive(Encoder().heartbeat(), 0.0)
    emu.tick(0.0, SENSORS)
    assert emu.internal_errors().get(counter, 0) >= 1
    with pytest.raises(AssertionError):
        assert_no_internal_error(emu)


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(min_value=0, max_value=2**32 - 1))
def test_valid_frames_survive_interleaved_garbage(seed: int) -> None:
    rng = random.Random(seed)
    emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True, rc_override_timeout_s=-1.0))
    gcs = Encoder()
    stream = bytearray()
    n_frames = 60
    for _ in range(n_frames):
        garbage = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 40)))
        if rng.random() < 0.5:  # make it nasty: a fake start byte with a big length
            garbage += bytes([0xFD, rng.randrange(256)])
        stream += garbage + gcs.override(ch1=1500 + rng.randrange(400), ch3=1500)
    stream += bytes(300)  # let any pending fake frame expire
    k = 0
    while k < len(stream):
        size = rng.randrange(1, 64)
        emu.receive(bytes(stream[k : k + size]), 0.0)
        k += size
    assert emu.counters.get("rx_RC_CHANNELS_OVERRIDE", 0) >= 0.95 * n_frames
    assert_no_internal_error(emu)


def test_split_frames_reassemble() -> None:
    emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True))
    gcs = Encoder()
    data = b"".join(gcs.override(1600, 1600) for _ in range(20))
    for b in data:
        emu.receive(bytes([b]), 0.0)
    assert emu.counters["rx_RC_CHANNELS_OVERRIDE"] == 20
    assert_no_internal_error(emu)


# ---- a ground-station link: routing as ArduPilot's MAVLink_routing -------------------------------


def test_gcs_link_sees_the_companion_and_reaches_it_and_each_link_has_its_own_rates() -> None:
    emu = FlightControllerEmulator(EmulatorConfig(armed_at_start=True, gcs_links=1))
    companion, gcs = Encoder(255, 191), Encoder(254, 190)
    emu.receive(companion.heartbeat(), 0.0, link=0)
    emu.receive(gcs.heartbeat(), 0.0, link=1)
    companion.mav.statustext_send(6, b"USV active: engaged")
    companion.mav.named_value_float_send(0, b"xte", 0.25)
    emu.receive(companion.take(), 0.1, link=0)
    at_gcs = decode_all(emu.take_link_output(1))
    assert {m.get_type() for m in at_gcs} >= {"HEARTBEAT", "STATUSTEXT", "NAMED_VALUE_FLOAT"}
    assert all(m.get_srcSystem() == 255 for m in at_gcs)  # forwarded unchanged
    # A command for the companion: forwarded to its link, not answered by the FC.
    gcs.mav.command_long_send(255, 191, 178, 0, 1, 2.5, -1, 0, 0, 0, 0)
    emu.receive(gcs.take(), 0.2, link=1)
    assert [m.get_type() for m in decode_all(emu.tick(0.2, SENSORS))
            if m.get_srcSystem() == 254] == ["HEARTBEAT", "COMMAND_LONG"]  # fmt: skip
    assert not [m for m in decode_all(emu.take_link_output(1)) if m.get_type() == "COMMAND_ACK"]
    # A command for the FC from the GCS: answered on the GCS's link only.
    gcs.mav.command_long_send(1, 1, mavlink2.MAV_CMD_DO_SET_MODE, 0, 1, MODE_HOLD, 0, 0, 0, 0, 0)
    emu.receive(gcs.take(), 0.3, link=1)
    assert emu.mode == MODE_HOLD
    assert [m.result for m in decode_all(emu.take_link_output(1))
            if m.get_type() == "COMMAND_ACK"] == [mavlink2.MAV_RESULT_ACCEPTED]  # fmt: skip
    assert not [m for m in decode_all(emu.tick(0.3, SENSORS)) if m.get_type() == "COMMAND_ACK"]
    # Rates per link: the GCS asks for positions at 4 Hz, the companion's stay as they are.
    gcs.mav.request_data_stream_send(1, 1, mavlink2.MAV_DATA_STREAM_POSITION, 4, 1)
    emu.receive(gcs.take(), 1.0, link=1)
    assert emu.stream_interval_s("GLOBAL_POSITION_INT", link=1) == pytest.approx(0.25)
    assert emu.stream_interval_s("GLOBAL_POSITION_INT", link=0) == pytest.approx(1.0)
    out = bytearray()
    for k in range(1, 2001):
        emu.tick(1.0 + k * 0.001, SENSORS)
        out += emu.take_link_output(1)
    positions = [m for m in decode_all(bytes(out)) if m.get_type() == "GLOBAL_POSITION_INT"]
    assert 7 <= len(positions) <= 9  # 4 Hz over 2 s


def test_a_mission_uploaded_on_the_gcs_link_is_answered_there() -> None:
    emu = FlightControllerEmulator(EmulatorConfig(gcs_links=1))
    gcs = Encoder(254, 190)
    gcs.mav.mission_count_send(1, 1, 2, mavlink2.MAV_MISSION_TYPE_MISSION)
    emu.receive(gcs.take(), 0.0, link=1)
    requests = [
        m for m in decode_all(emu.take_link_output(1)) if m.get_type().startswith("MISSION_REQ")
    ]
    assert requests and requests[0].seq == 0
    assert not [m for m in decode_all(emu.tick(0.0, SENSORS)) if m.get_type().startswith("MISSION")
                and m.get_type() != "MISSION_CURRENT"]  # fmt: skip
