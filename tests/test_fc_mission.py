"""The emulator's mission protocol (hil/fc_mission.py): against pymavlink's own mission helpers
(mavwp's loaders, driven the way MAVProxy's wp and fence modules drive them), and byte-level
against the result codes ArduPilot's MissionItemProtocol sends. In memory, simulated time."""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink import mavwp
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from hil.fc_emulator import EmulatorConfig, FlightControllerEmulator, SensorSnapshot

SENSORS = SensorSnapshot(lat_deg=59.9, lon_deg=10.7, alt_m=12.5)
HOME = (599_000_000, 107_000_000)
DT_S = 0.01
MISSION = mavlink2.MAV_MISSION_TYPE_MISSION
FENCE = mavlink2.MAV_MISSION_TYPE_FENCE
ACCEPTED = mavlink2.MAV_MISSION_ACCEPTED

# A dog-leg as MAVProxy's `wp load` reads it: home, 2 waypoints, a speed change, 2 waypoints.
MISSION_FILE = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t59.900000\t10.700000\t12.500000\t1
1\t0\t3\t16\t0\t0\t0\t0\t59.900500\t10.700000\t0.000000\t1
2\t0\t3\t16\t2\t0\t0\t0\t59.901000\t10.701000\t0.000000\t1
3\t0\t3\t178\t1\t2.5\t-1\t0\t0\t0\t0\t1
4\t0\t3\t16\t0\t0\t0\t0\t59.901500\t10.701000\t0.000000\t1
5\t0\t3\t16\t0\t0\t0\t0\t59.902000\t10.702000\t0.000000\t1
"""


class Gcs:
    """A ground station in memory: pymavlink's MAVLink 2 encoder and parser, no mavutil."""

    def __init__(self, sysid: int = 255, compid: int = 190) -> None:
        self.sysid, self.compid = sysid, compid
        self.out = bytearray()
        self.mav: Any = mavlink2.MAVLink(self, srcSystem=sysid, srcComponent=compid)
        self.parser: Any = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True

    def write(self, buf: bytes) -> None:
        self.out += buf

    def take(self) -> bytes:
        data = bytes(self.out)
        self.out.clear()
        return data

    def mine(self, data: bytes) -> list[Any]:
        """The messages in ``data`` a real GCS would act on: addressed to it, or broadcast."""
        msgs = [m for m in self.parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
        return [
            m
            for m in msgs
            if getattr(m, "target_system", self.sysid) in (0, self.sysid)
            and getattr(m, "target_component", self.compid) in (0, self.compid)
        ]


class Bench:
    """An emulator and its ground stations on one link, in simulated time."""

    def __init__(self, *gcses: Gcs) -> None:
        self.emu = FlightControllerEmulator(EmulatorConfig())
        self.gcses = gcses or (Gcs(),)
        self.t = 0.0
        self.step()  # a first fix: home is set

    @property
    def gcs(self) -> Gcs:
        return self.gcses[0]

    def step(self) -> list[list[Any]]:
        """One tick: what every GCS sent goes in, and each gets what is addressed to it."""
        self.t = round(self.t + DT_S, 6)
        for gcs in self.gcses:
            self.emu.receive(gcs.take(), self.t)
        data = self.emu.tick(self.t, SENSORS)
        return [gcs.mine(data) for gcs in self.gcses]

    def run(self, seconds: float) -> list[list[Any]]:
        """Steps for ``seconds``: the messages each GCS got, with their arrival times."""
        got: list[list[Any]] = [[] for _ in self.gcses]
        for _ in range(round(seconds / DT_S)):
            for k, msgs in enumerate(self.step()):
                for m in msgs:
                    m.t = self.t
                    got[k].append(m)
        return got

    def reply(self, gcs: Gcs | None = None) -> list[Any]:
        """One step's messages for ``gcs``, telemetry left out."""
        gcs = gcs or self.gcs
        msgs = self.step()[self.gcses.index(gcs)]
        return [m for m in msgs if m.get_type() not in _TELEMETRY]


_TELEMETRY = {
    "HEARTBEAT",
    "SYS_STATUS",
    "GPS_RAW_INT",
    "ATTITUDE",
    "GLOBAL_POSITION_INT",
    "SERVO_OUTPUT_RAW",
    "MISSION_CURRENT",
}


def as_item_int(wp: Any, target_system: int = 1, target_component: int = 1) -> Any:
    """MAVProxy's wp_to_mission_item_int: a loader's MISSION_ITEM sent as MISSION_ITEM_INT."""
    if wp.get_type() == "MISSION_ITEM_INT":
        x, y = wp.x, wp.y
    else:
        x, y = int(wp.x * 1.0e7), int(wp.y * 1.0e7)
    return mavlink2.MAVLink_mission_item_int_message(
        target_system,
        target_component,
        wp.seq,
        wp.frame,
        wp.command,
        wp.current,
        wp.autocontinue,
        wp.param1,
        wp.param2,
        wp.param3,
        wp.param4,
        x,
        y,
        wp.z,
        getattr(wp, "mission_type", 0),  # mavutil's MAVLink 1 item has none
    )


def upload(bench: Bench, loader: mavwp.MissionItemProtocol, mission_type: int) -> Any:
    """MAVProxy's upload: MISSION_COUNT, then each requested item from the loader, until the
    MISSION_ACK of that type. Returns the ack."""
    gcs = bench.gcs
    gcs.mav.mission_count_send(1, 1, loader.count(), mission_type)
    for _ in range(2000):
        for msg in bench.reply():
            mtype = msg.get_type()
            if mtype in ("MISSION_REQUEST", "MISSION_REQUEST_INT"):
                assert msg.mission_type == mission_type
                item = as_item_int(loader.item(msg.seq))
                item.mission_type = mission_type
                gcs.mav.send(item)
            elif mtype == "MISSION_ACK" and msg.mission_type == mission_type:
                return msg
    raise AssertionError("no MISSION_ACK")


def download(bench: Bench, loader: mavwp.MissionItemProtocol, mission_type: int) -> int:
    """MAVProxy's `wp list` / `fence list`: MISSION_REQUEST_LIST, every item by
    MISSION_REQUEST_INT into ``loader``, then the final MISSION_ACK. Returns the count."""
    gcs = bench.gcs
    gcs.mav.mission_request_list_send(1, 1, mission_type)
    count: int | None = None
    loader.clear()
    for _ in range(2000):
        for msg in bench.reply():
            mtype = msg.get_type()
            if mtype == "MISSION_COUNT" and msg.mission_type == mission_type:
                count = msg.count
            elif mtype == "MISSION_ITEM_INT" and msg.mission_type == mission_type:
                loader.set(msg, msg.seq)
            else:
                continue
            assert count is not None
            if loader.count() < count:
                gcs.mav.mission_request_int_send(1, 1, loader.count(), mission_type)
            else:
                gcs.mav.mission_ack_send(1, 1, ACCEPTED, mission_type)
                bench.step()
                return count
    raise AssertionError("download did not finish")


def fence_loader(items: Iterable[tuple[int, float, float, float]]) -> mavwp.MissionItemProtocol:
    """pymavlink's fence loader holding (command, param1, lat, lon) items, as `fence load`
    makes them (MAV_FRAME_GLOBAL, lat/lon in 1e-7 degrees)."""
    loader = mavwp.MissionItemProtocol_Fence(target_system=1, target_component=1)
    loader.add(
        [
            mavlink2.MAVLink_mission_item_int_message(
                1,
                1,
                0,
                mavlink2.MAV_FRAME_GLOBAL,
                command,
                0,
                0,
                param1,
                0,
                0,
                0,
                round(lat * 1e7),
                round(lon * 1e7),
                0,
                FENCE,
            )
            for command, param1, lat, lon in items
        ]
    )
    return loader


INCLUSION = mavlink2.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
EXCLUSION = mavlink2.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
CIRCLE_EXCLUSION = mavlink2.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
RETURN_POINT = mavlink2.MAV_CMD_NAV_FENCE_RETURN_POINT
FENCE_ITEMS = [
    (RETURN_POINT, 0.0, 59.9005, 10.7005),
    (INCLUSION, 4.0, 59.8990, 10.6990),
    (INCLUSION, 4.0, 59.9030, 10.6990),
    (INCLUSION, 4.0, 59.9030, 10.7030),
    (INCLUSION, 4.0, 59.8990, 10.7030),
    (CIRCLE_EXCLUSION, 15.5, 59.9012, 10.7012),
]


def mission_loader(tmp_path: Path) -> mavwp.MAVWPLoader:
    path = tmp_path / "dogleg.txt"
    path.write_text(MISSION_FILE)
    loader = mavwp.MAVWPLoader(target_system=1, target_component=1)
    assert loader.load(str(path)) == 6
    return loader


def upload_both(bench: Bench, tmp_path: Path) -> tuple[mavwp.MAVWPLoader, Any]:
    wps = mission_loader(tmp_path)
    assert upload(bench, wps, MISSION).type == ACCEPTED
    fence = fence_loader(FENCE_ITEMS)
    assert upload(bench, fence, FENCE).type == ACCEPTED
    return wps, fence


def assert_mission_is(downloaded: mavwp.MissionItemProtocol, uploaded: mavwp.MAVWPLoader) -> None:
    """What Rover gives back: item 0 is home; NAV_WAYPOINT keeps its hold time only,
    DO_CHANGE_SPEED its speed type, speed and throttle (no location: frame 0, x = y = z = 0)."""
    assert downloaded.count() == uploaded.count()
    home = downloaded.item(0)
    assert (home.command, home.frame, home.x, home.y) == (16, 0, *HOME)
    assert math.isclose(home.z, 12.5, abs_tol=0.01)
    for seq in range(1, uploaded.count()):
        sent, got = as_item_int(uploaded.item(seq)), downloaded.item(seq)
        assert got.seq == seq and got.command == sent.command and got.autocontinue == 1
        assert (got.param1, got.param2, got.param3, got.param4) == (
            sent.param1,
            sent.param2,
            sent.param3,
            0.0,
        )
        if sent.command == mavlink2.MAV_CMD_DO_CHANGE_SPEED:
            assert (got.frame, got.x, got.y, got.z) == (0, 0, 0, 0.0)
        else:
            assert (got.frame, got.x, got.y) == (sent.frame, sent.x, sent.y)
            assert math.isclose(got.z, sent.z, abs_tol=0.01)


def assert_fence_is(downloaded: mavwp.MissionItemProtocol, uploaded: Any) -> None:
    assert downloaded.count() == uploaded.count()
    for seq in range(uploaded.count()):
        sent, got = uploaded.item(seq), downloaded.item(seq)
        assert (got.command, got.frame, got.param1, got.x, got.y, got.z) == (
            sent.command,
            mavlink2.MAV_FRAME_GLOBAL,
            sent.param1,
            sent.x,
            sent.y,
            0.0,
        )


# ---- (1) pymavlink's mission helpers ----------------------------------------------------------


def test_mission_and_fence_round_trip_through_pymavlink_loaders(tmp_path: Path) -> None:
    bench = Bench()
    wps, fence = upload_both(bench, tmp_path)
    got = mavwp.MAVWPLoader(target_system=1, target_component=1)
    assert download(bench, got, MISSION) == 6
    assert_mission_is(got, wps)
    got_fence = mavwp.MissionItemProtocol_Fence(target_system=1, target_component=1)
    assert download(bench, got_fence, FENCE) == len(FENCE_ITEMS)
    assert_fence_is(got_fence, fence)
    # The rig's read-only view is what a download gives.
    assert [m.x for m in bench.emu.mission_items] == [got.item(i).x for i in range(6)]
    assert [m.command for m in bench.emu.fence_items] == [c for c, *_ in FENCE_ITEMS]
    assert bench.emu.internal_errors() == {}


def test_upload_is_answered_as_rover_does(tmp_path: Path) -> None:
    """Requests are the legacy MISSION_REQUEST (ArduPilot's queued_request_send), to the
    uploader's ids; "Flight plan received" then the ack; MISSION_CURRENT counts the items
    without home."""
    bench = Bench()
    gcs = bench.gcs
    wps = mission_loader(tmp_path)
    gcs.mav.mission_count_send(1, 1, wps.count(), MISSION)
    seen: list[Any] = []
    for _ in range(100):
        for msg in bench.reply():
            seen.append(msg)
            if msg.get_type() == "MISSION_REQUEST":
                gcs.mav.send(as_item_int(wps.item(msg.seq)))
    requests = [m for m in seen if m.get_type() == "MISSION_REQUEST"]
    assert [m.seq for m in requests] == list(range(6))
    assert all((m.target_system, m.target_component) == (255, 190) for m in requests)
    texts = [m.text for m in seen if m.get_type() == "STATUSTEXT"]
    assert texts == ["Flight plan received"]
    assert seen[-1].get_type() == "MISSION_ACK" and seen[-1].type == ACCEPTED
    current = [m for m in bench.run(1.1)[0] if m.get_type() == "MISSION_CURRENT"][-1]
    assert (current.seq, current.total, current.mission_state, current.mission_mode) == (
        0,
        5,
        mavlink2.MISSION_STATE_NOT_STARTED,
        0,
    )


def test_legacy_item_and_request_are_served_with_ardupilots_warnings() -> None:
    bench = Bench()
    gcs = bench.gcs
    gcs.mav.mission_count_send(1, 1, 2, MISSION)
    bench.reply()
    wp = mavlink2.MAVLink_mission_item_message(1, 1, 0, 0, 16, 0, 1, 0, 0, 0, 0, 59.9, 10.7, 0)
    gcs.mav.send(wp)
    gcs.mav.send(
        mavlink2.MAVLink_mission_item_message(1, 1, 1, 3, 16, 0, 1, 0, 0, 0, 0, 59.9, 10.7654321, 5)
    )
    msgs = bench.reply()
    texts = [m.text for m in msgs if m.get_type() == "STATUSTEXT"]
    assert texts == ["got MISSION_ITEM; GCS should send MISSION_ITEM_INT", "Flight plan received"]
    assert msgs[-1].type == ACCEPTED
    # float degrees * 1e7 in float32, as convert_MISSION_ITEM_to_MISSION_ITEM_INT does
    assert bench.emu.mission_items[1].y == 107_654_320  # not ...321
    gcs.mav.mission_request_send(1, 1, 1, MISSION)
    msgs = bench.reply()
    assert [m.get_type() for m in msgs] == ["STATUSTEXT", "MISSION_ITEM"]
    assert msgs[0].text == "got MISSION_REQUEST; use MISSION_REQUEST_INT!"
    assert (msgs[1].frame, round(msgs[1].y, 6), msgs[1].z) == (3, 10.765432, 5.0)


def test_clear_set_current_and_mission_current(tmp_path: Path) -> None:
    bench = Bench()
    upload_both(bench, tmp_path)
    gcs = bench.gcs
    gcs.mav.mission_set_current_send(1, 1, 3)  # a DO item: the next NAV item becomes current
    # The answer echoes the requested seq (ahead of any streamed MISSION_CURRENT).
    current = next(m for m in bench.step()[0] if m.get_type() == "MISSION_CURRENT")
    assert (current.seq, current.total) == (3, 5)
    streamed = [m for m in bench.run(1.1)[0] if m.get_type() == "MISSION_CURRENT"]
    assert streamed[-1].seq == 4
    gcs.mav.mission_set_current_send(1, 1, 9)  # past the end: no answer (as ArduPilot)
    assert [m.seq for m in bench.step()[0] if m.get_type() == "MISSION_CURRENT"] in ([], [4])
    gcs.mav.mission_clear_all_send(1, 1, FENCE)
    (ack,) = bench.reply()
    assert (ack.type, ack.mission_type) == (ACCEPTED, FENCE)
    assert not bench.emu.fence_items
    assert [m.seq for m in bench.emu.mission_items] == list(range(6))
    gcs.mav.mission_clear_all_send(1, 1, MISSION)
    assert bench.reply()[0].type == ACCEPTED
    assert not bench.emu.mission_items
    streamed = [m for m in bench.run(1.1)[0] if m.get_type() == "MISSION_CURRENT"]
    assert (streamed[-1].seq, streamed[-1].total, streamed[-1].mission_state) == (
        0,
        0,
        mavlink2.MISSION_STATE_NO_MISSION,
    )


# ---- (2) ArduPilot's result codes, byte by byte -----------------------------------------------


def payload(msg: Any) -> bytes:
    """The MAVLink 2 payload bytes of a received frame (after the 10-byte header)."""
    buf = bytes(msg.get_msgbuf())
    return buf[10 : 10 + buf[1]]


def ack_bytes(target: tuple[int, int], result: int, mission_type: int = MISSION) -> bytes:
    """MISSION_ACK's MAVLink 2 payload: target system, component, result, mission type, with
    trailing zeros trimmed as MAVLink 2 sends it."""
    return bytes([*target, result, mission_type]).rstrip(b"\0")


def test_bad_sequence_denied_uploader_and_timeout_byte_for_byte(tmp_path: Path) -> None:
    a, b, a2 = Gcs(255, 190), Gcs(254, 190), Gcs(255, 191)
    bench = Bench(a, b, a2)
    old = mission_loader(tmp_path)
    assert upload(bench, old, MISSION).type == ACCEPTED
    before = bench.emu.mission_items

    a.mav.mission_count_send(1, 1, 3, MISSION)
    (request,) = bench.reply(a)
    assert request.get_msgId() == mavlink2.MAVLINK_MSG_ID_MISSION_REQUEST  # 40, not 51
    assert payload(request) == bytes([0, 0, 255, 190])  # seq 0 to 255/190

    new = [as_item_int(old.item(k)) for k in range(6)]
    for item in new:
        item.x += 100  # 1.1 cm north: a different mission
    a.mav.send(new[1])  # out of order: the FC asked for item 0
    (ack,) = bench.reply(a)
    assert ack.get_msgId() == mavlink2.MAVLINK_MSG_ID_MISSION_ACK
    assert payload(ack) == ack_bytes((255, 190), mavlink2.MAV_MISSION_INVALID_SEQUENCE)
    # The upload goes on, and belongs to 255/190: another system or component is denied.
    denied = ack_bytes((254, 190), mavlink2.MAV_MISSION_DENIED)
    b.mav.mission_count_send(1, 1, 2, MISSION)
    assert [payload(m) for m in bench.reply(b)] == [denied]
    b.mav.mission_request_list_send(1, 1, MISSION)
    assert [payload(m) for m in bench.reply(b)] == [denied]
    b.mav.send(new[0])  # the right seq from the wrong sender; its ack goes on the upload link
    assert [payload(m) for m in bench.reply(b)] == [denied]
    a2.mav.mission_count_send(1, 1, 2, MISSION)
    assert [payload(m) for m in bench.reply(a2)] == [
        ack_bytes((255, 191), mavlink2.MAV_MISSION_DENIED)
    ]
    # The fence is another protocol: free.
    b.mav.mission_request_list_send(1, 1, FENCE)
    assert [m.get_type() for m in bench.reply(b)] == ["MISSION_COUNT"]

    a.mav.send(new[0])
    (request,) = bench.reply(a)
    assert payload(request) == bytes([1, 0, 255, 190])
    request.t = item0_t = bench.t
    # Then silence: item 1 asked again each time more than 1000 ms passed, and more than
    # 8000 ms after the last accepted item the upload is cancelled.
    got = [m for m in bench.run(9.0)[0] if m.get_type() not in _TELEMETRY]
    resent = [m for m in got if m.get_type() == "MISSION_REQUEST"]
    assert all(payload(m) == bytes([1, 0, 255, 190]) for m in resent)
    gaps = [round(q.t - p.t, 3) for p, q in zip([request, *resent], resent, strict=False)]
    assert len(resent) == 7 and all(1.0 < gap <= 1.02 for gap in gaps), gaps
    text, cancelled = got[-2:]
    assert text.get_type() == "STATUSTEXT" and text.text == "Mission upload timeout"
    assert payload(cancelled) == ack_bytes((255, 190), mavlink2.MAV_MISSION_OPERATION_CANCELLED)
    assert 8.0 < round(cancelled.t - item0_t, 3) <= 8.02
    # ArduPilot's waypoint upload is not atomic: MISSION_COUNT truncated the mission to 3 and
    # item 0 was written (home is read in its place), so the old items 1 and 2 remain.
    assert bench.emu.mission_items == before[:3]
    # With no upload running, an item is refused.
    a.mav.send(new[1])
    assert [payload(m) for m in bench.reply(a)] == [
        ack_bytes((255, 190), mavlink2.MAV_MISSION_ERROR)
    ]
    # And the other GCS may upload now.
    b.mav.mission_count_send(1, 1, 2, MISSION)
    assert [m.get_type() for m in bench.reply(b)] == ["MISSION_REQUEST"]
    assert bench.emu.internal_errors() == {}


def send_fence(bench: Bench, items: list[tuple[int, float, float, float]], n: int) -> list[Any]:
    """MISSION_COUNT for ``items`` and the first ``n`` of them; the replies."""
    loader = fence_loader(items)
    gcs = bench.gcs
    gcs.mav.mission_count_send(1, 1, len(items), FENCE)
    replies = bench.reply()
    for seq in range(n):
        gcs.mav.send(as_item_int(loader.item(seq)))
        replies += bench.reply()
    return replies


def test_fence_upload_is_atomic(tmp_path: Path) -> None:
    bench = Bench()
    upload_both(bench, tmp_path)
    fence = bench.emu.fence_items
    # Timed out halfway: the stored fence is unchanged.
    send_fence(bench, FENCE_ITEMS[1:5], 2)
    got = [m for m in bench.run(8.2)[0] if m.get_type() not in _TELEMETRY]
    assert [m.get_type() for m in got][-2:] == ["STATUSTEXT", "MISSION_ACK"]
    assert got[-2].text == "Fence upload timeout"
    assert payload(got[-1]) == ack_bytes(
        (255, 190), mavlink2.MAV_MISSION_OPERATION_CANCELLED, FENCE
    )
    assert bench.emu.fence_items == fence
    # Complete but invalid (AC_PolyFence_loader::validate_fence): refused as a whole.
    bad = [*FENCE_ITEMS[1:4], (INCLUSION, 3.0, 59.8990, 10.7030)]
    replies = send_fence(bench, bad, len(bad))
    texts = [m.text for m in replies if m.get_type() == "STATUSTEXT"]
    assert texts == ["Unexpected vertex count want=4 got=3", "Fence validation failed"]
    assert payload(replies[-1]) == ack_bytes((255, 190), mavlink2.MAV_MISSION_ERROR, FENCE)
    assert bench.emu.fence_items == fence


def one_item(bench: Bench, **fields: Any) -> Any:
    """A one-item mission upload (after item 0) whose item 1 has ``fields``; its ack."""
    gcs = bench.gcs
    gcs.mav.mission_count_send(1, 1, 2, MISSION)
    bench.reply()
    gcs.mav.mission_item_int_send(1, 1, 0, 0, 16, 0, 1, 0, 0, 0, 0, *HOME, 0)
    bench.reply()
    item = dict(
        frame=3, command=16, param1=0.0, param2=0.0, param3=0.0, param4=0.0, x=HOME[0], y=HOME[1]
    )
    item.update(fields)
    gcs.mav.mission_item_int_send(
        1,
        1,
        1,
        item["frame"],
        item["command"],
        0,
        1,
        item["param1"],
        item["param2"],
        item["param3"],
        item["param4"],
        item["x"],
        item["y"],
        fields.get("z", 0.0),
    )
    (ack,) = [m for m in bench.reply() if m.get_type() == "MISSION_ACK"]
    return ack


def test_item_checks_use_ardupilots_codes() -> None:
    bench = Bench()
    cases = [
        ({"frame": mavlink2.MAV_FRAME_LOCAL_NED}, mavlink2.MAV_MISSION_UNSUPPORTED_FRAME),
        ({"param1": math.nan}, mavlink2.MAV_MISSION_INVALID_PARAM1),
        ({"param4": math.nan}, ACCEPTED),  # NAV_WAYPOINT's param4 may be NaN
        ({"param2": math.inf}, mavlink2.MAV_MISSION_INVALID_PARAM2),
        ({"x": 900_000_001}, mavlink2.MAV_MISSION_INVALID_PARAM5_X),
        ({"y": -1_800_000_001}, mavlink2.MAV_MISSION_INVALID_PARAM6_Y),
        ({"z": 83_000.0}, mavlink2.MAV_MISSION_INVALID_PARAM7),
        ({"command": 0}, mavlink2.MAV_MISSION_INVALID),
        ({"command": 31000}, mavlink2.MAV_MISSION_UNSUPPORTED),
        ({"command": mavlink2.MAV_CMD_DO_JUMP, "param1": 0}, mavlink2.MAV_MISSION_ERROR),
    ]
    for fields, code in cases:
        assert one_item(bench, **fields).type == code, fields
    gcs = bench.gcs
    gcs.mav.mission_count_send(1, 1, 725, MISSION)
    msgs = bench.reply()
    assert [m.get_type() for m in msgs] == ["MISSION_ACK", "STATUSTEXT"]
    assert (msgs[0].type, msgs[1].text) == (
        mavlink2.MAV_MISSION_NO_SPACE,
        "Only 724 items are supported",
    )
    gcs.mav.mission_count_send(1, 1, 85, FENCE)
    assert bench.reply()[1].text == "Only 84 items are supported"
    for mission_type in (mavlink2.MAV_MISSION_TYPE_RALLY, mavlink2.MAV_MISSION_TYPE_ALL):
        gcs.mav.mission_count_send(1, 1, 1, mission_type)
        (ack,) = bench.reply()
        assert (ack.type, ack.mission_type) == (mavlink2.MAV_MISSION_UNSUPPORTED, mission_type)
    # A request past the end: the count, to educate the GCS, then INVALID_SEQUENCE.
    gcs.mav.mission_request_int_send(1, 1, 7, MISSION)
    count, ack = bench.reply()
    assert count.get_type() == "MISSION_COUNT"
    assert ack.type == mavlink2.MAV_MISSION_INVALID_SEQUENCE
    # A guided target (current = 2) outside GUIDED is refused and not stored.
    gcs.mav.mission_item_int_send(1, 1, 0, 3, 16, 2, 1, 0, 0, 0, 0, *HOME, 0)
    (ack,) = bench.reply()
    assert ack.type == mavlink2.MAV_MISSION_ERROR
    assert bench.emu.internal_errors() == {}


# ---- (3) the storage is the FC's ------------------------------------------------------------


def test_mission_and_fence_survive_reboot_and_an_upload_does_not(tmp_path: Path) -> None:
    bench = Bench()
    wps, fence = upload_both(bench, tmp_path)
    bench.gcs.mav.mission_count_send(1, 1, 2, FENCE)  # (a mission upload would truncate)
    bench.reply()
    bench.emu.reboot(bench.t)
    bench.step()  # a fix: home again
    got = mavwp.MAVWPLoader(target_system=1, target_component=1)
    download(bench, got, MISSION)
    assert_mission_is(got, wps)
    got_fence = mavwp.MissionItemProtocol_Fence(target_system=1, target_component=1)
    download(bench, got_fence, FENCE)
    assert_fence_is(got_fence, fence)
    # The upload in progress was lost: its next item is refused.
    bench.gcs.mav.send(as_item_int(fence.item(0)))
    (ack,) = bench.reply()
    assert (ack.type, ack.mission_type) == (mavlink2.MAV_MISSION_ERROR, FENCE)
    assert bench.emu.counters["reboots"] == 1


# ---- (4) garbage never raises ---------------------------------------------------------------

_u8 = st.integers(0, 255)
_u16 = st.integers(0, 65535)
_i32 = st.integers(-(2**31), 2**31 - 1)
_f = st.floats(width=32)
_target = st.sampled_from([0, 1])
_type = st.sampled_from([0, 1, 2, 255, 7])

MISSION_MESSAGES = st.one_of(
    st.builds(mavlink2.MAVLink_mission_count_message, _target, _u8, _u16, _type),
    st.builds(mavlink2.MAVLink_mission_request_list_message, _target, _u8, _type),
    st.builds(mavlink2.MAVLink_mission_request_int_message, _target, _u8, _u16, _type),
    st.builds(mavlink2.MAVLink_mission_request_message, _target, _u8, _u16, _type),
    st.builds(mavlink2.MAVLink_mission_clear_all_message, _target, _u8, _type),
    st.builds(mavlink2.MAVLink_mission_set_current_message, _target, _u8, _u16),
    st.builds(mavlink2.MAVLink_mission_ack_message, _target, _u8, _u8, _type),
    st.builds(
        mavlink2.MAVLink_mission_write_partial_list_message,
        _target,
        _u8,
        st.integers(-32768, 32767),
        st.integers(-32768, 32767),
        _type,
    ),
    st.builds(
        mavlink2.MAVLink_mission_item_int_message,
        _target,
        _u8,
        st.integers(0, 8),
        _u8,
        st.sampled_from([0, 16, 17, 18, 19, 21, 177, 178, 5000, 5001, 5002, 5003, 5004, 65535]),
        st.integers(0, 3),
        _u8,
        _f,
        _f,
        _f,
        _f,
        _i32,
        _i32,
        _f,
        _type,
    ),
    st.builds(
        mavlink2.MAVLink_mission_item_message,
        _target,
        _u8,
        st.integers(0, 8),
        _u8,
        st.sampled_from([0, 16, 18, 178, 202, 5001]),
        st.integers(0, 3),
        _u8,
        _f,
        _f,
        _f,
        _f,
        _f,
        _f,
        _f,
        _type,
    ),
)


@settings(max_examples=60, deadline=None)
@given(
    msgs=st.lists(
        st.tuples(MISSION_MESSAGES, st.sampled_from([(255, 190), (254, 1)])), max_size=40
    ),
    garbage=st.binary(max_size=300),
)
def test_malformed_mission_messages_never_raise_and_are_counted(
    msgs: list[tuple[Any, tuple[int, int]]], garbage: bytes
) -> None:
    emu = FlightControllerEmulator(EmulatorConfig())
    senders = {ids: Gcs(*ids) for ids in {(255, 190), (254, 1)}}
    t = 0.0
    for msg, ids in msgs:
        senders[ids].mav.send(msg)
        t += 0.5
        emu.receive(senders[ids].take(), t)
        emu.tick(t, SENSORS)
    counted = sum(n for key, n in emu.counters.items() if key.startswith("rx_MISSION_"))
    assert counted == len(msgs)
    emu.receive(garbage, t)
    emu.tick(t + 20.0, SENSORS)  # any upload left times out
    assert emu.internal_errors() == {}, emu.counters
