"""Downloading the mission and fence from the flight controller (onboard/io/fc_mission_client.py),
in memory: a scripted FC answers with real pymavlink messages, packed and parsed as on the wire,
and can lose, repeat, reorder or garble them."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from onboard.core.fc_mission import MissionItem, fence_from_items, mission_from_items
from onboard.io.fc_mission_client import (
    FENCE,
    MISSION,
    FcPlanSync,
    MissionChangeDetector,
    MissionDownload,
    PlanEvent,
    item_from_message,
)

US = (255, 191)  # usv-onboard: MAV_GCS_SYSID, MAV_COMP_ID_ONBOARD_COMPUTER
GCS = (255, 190)  # a ground station sharing the link
FC_IDS = (1, 1)
_PARSER = mavlink2.MAVLink(None)
_SENDERS: dict[tuple[int, int], Any] = {}


def wire(msg: Any, sender: tuple[int, int] = FC_IDS) -> Any:
    """``msg`` packed by ``sender`` and parsed back, as the link delivers it."""
    mav = _SENDERS.setdefault(
        sender, mavlink2.MAVLink(None, srcSystem=sender[0], srcComponent=sender[1])
    )
    return _PARSER.decode(bytearray(msg.pack(mav)))


def item_msg(mission_type: int, seq: int, to: tuple[int, int] = US, **kw: Any) -> Any:
    fields: dict[str, Any] = {
        "frame": 3 if mission_type == MISSION else 0,
        "command": 16 if mission_type == MISSION else 5001,
        "current": 0,
        "autocontinue": 1,
        "param1": 0.0 if mission_type == MISSION else 4.0,
        "param2": 0.0,
        "param3": 0.0,
        "param4": 0.0,
        "x": 470_000_000 + 10_000 * seq,
        "y": 80_000_000 + 7_000 * (seq % 2) + 3_000 * (seq // 2),
        "z": 0.0,
    }
    fields.update(kw)
    return mavlink2.MAVLink_mission_item_int_message(*to, seq, mission_type=mission_type, **fields)


class ScriptedFc:
    """ArduPilot's download side for one mission and one fence list, with faults on demand:
    ``drop(reply)`` true loses a reply, ``extra(reply)`` adds (wired) messages after it."""

    def __init__(self, mission: int = 4, fence: int = 4) -> None:
        self.lists: dict[int, list[Any]] = {
            MISSION: [item_msg(MISSION, s) for s in range(mission)],
            FENCE: [item_msg(FENCE, s) for s in range(fence)],
        }
        self.drop: Callable[[Any], bool] = lambda m: False
        self.extra: Callable[[Any], list[Any]] = lambda m: []
        self.received: list[Any] = []
        self.uploading = False

    def answer(self, out: Any) -> list[Any]:
        msg = wire(out, US)  # what we send must pack, from our ids
        self.received.append(msg)
        assert (msg.target_system, msg.target_component) == FC_IDS
        mtype, mt = msg.get_type(), msg.mission_type
        replies: list[Any] = []
        if self.uploading and mtype != "MISSION_ACK":
            replies = [mavlink2.MAVLink_mission_ack_message(*US, mavlink2.MAV_MISSION_DENIED, mt)]
        elif mtype == "MISSION_REQUEST_LIST":
            replies = [mavlink2.MAVLink_mission_count_message(*US, len(self.lists[mt]), mt)]
        elif mtype == "MISSION_REQUEST_INT":
            items = self.lists[mt]
            if msg.seq < len(items):
                replies = [items[msg.seq]]
            else:
                replies = [
                    mavlink2.MAVLink_mission_ack_message(*US, mavlink2.MAV_MISSION_ERROR, mt)
                ]
        out_msgs = []
        for r in replies:
            if not self.drop(r):
                out_msgs.append(wire(r))
            out_msgs += self.extra(r)
        return out_msgs


Client = MissionDownload | FcPlanSync


def run(client: Client, fc: ScriptedFc, t0: float, t1: float, dt: float = 0.05) -> float:
    """Drive ``client`` against ``fc`` from t0 to t1 in steps of dt (zero link latency); for a
    download, stop when it finishes. Returns the time reached."""
    t = t0
    pending = client.take_outbox() if isinstance(client, MissionDownload) else []
    while t <= t1 + 1e-9:
        pending += client.poll(t)
        while pending:
            for reply in fc.answer(pending.pop(0)):
                pending += client.on_message(reply, t)
        if isinstance(client, MissionDownload) and client.finished:
            return t
        t += dt
    return t


def sent_types(fc: ScriptedFc) -> list[str]:
    out = []
    for m in fc.received:
        name = m.get_type().removeprefix("MISSION_")
        out.append(f"{name}:{m.seq}" if name == "REQUEST_INT" else name)
    return out


def download(mission_type: int = MISSION, **kw: Any) -> MissionDownload:
    return MissionDownload(
        mission_type, *FC_IDS, 0.0, source_system=US[0], source_component=US[1], **kw
    )


# ---- one download ----------------------------------------------------------------------------


def test_a_mission_downloads_item_by_item_and_ends_with_an_ack() -> None:
    fc = ScriptedFc(mission=4)
    dl = download()
    run(dl, fc, 0.0, 5.0)
    assert dl.done and not dl.failed and dl.reason == ""
    assert [i.seq for i in dl.items] == [0, 1, 2, 3]
    assert dl.items[2] == item_from_message(fc.lists[MISSION][2])
    assert sent_types(fc) == [
        "REQUEST_LIST", "REQUEST_INT:0", "REQUEST_INT:1", "REQUEST_INT:2", "REQUEST_INT:3", "ACK",
    ]  # fmt: skip
    ack = fc.received[-1]
    assert (ack.type, ack.mission_type) == (mavlink2.MAV_MISSION_ACCEPTED, MISSION)
    assert all(m.mission_type == MISSION for m in fc.received)


def test_a_fence_downloads_with_its_mission_type_and_ignores_mission_items() -> None:
    fc = ScriptedFc(fence=4)
    # A mission item with the same seq, as a ground station's concurrent download would get.
    fc.extra = lambda r: (
        [wire(item_msg(MISSION, r.seq))] if r.get_type() == "MISSION_ITEM_INT" else []
    )
    dl = download(FENCE)
    run(dl, fc, 0.0, 5.0)
    assert dl.done and [i.command for i in dl.items] == [5001] * 4
    assert {m.mission_type for m in fc.received} == {FENCE}
    zones = fence_from_items(dl.items)
    assert len(zones.inclusion_polygons) == 1 and len(zones.inclusion_polygons[0].points) == 4


def test_an_empty_list_is_done_at_once() -> None:
    fc = ScriptedFc(fence=0)
    dl = download(FENCE)
    run(dl, fc, 0.0, 5.0)
    assert dl.done and dl.items == () and sent_types(fc) == ["REQUEST_LIST", "ACK"]


def test_a_lost_reply_is_requested_again_after_the_timeout() -> None:
    fc = ScriptedFc(mission=4)
    lost: set[str] = set()

    def drop_once(r: Any) -> bool:
        key = f"{r.get_type()}:{getattr(r, 'seq', '')}"
        if key in ("MISSION_COUNT:", "MISSION_ITEM_INT:2") and key not in lost:
            lost.add(key)
            return True
        return False

    fc.drop = drop_once
    dl = download(timeout_s=1.0)
    t = run(dl, fc, 0.0, 10.0)
    assert dl.done and [i.seq for i in dl.items] == [0, 1, 2, 3]
    assert sent_types(fc).count("REQUEST_LIST") == 2
    assert sent_types(fc).count("REQUEST_INT:2") == 2
    assert dl.counters["mission_dl_retries"] == 2
    assert 2.0 <= t < 2.2  # two timeouts of 1 s, nothing else waited for


def test_duplicates_late_and_out_of_order_items_are_ignored() -> None:
    fc = ScriptedFc(mission=5)

    # After each item: a repeat of it and the one after next (out of order); after the count, a
    # second count (the reply to a re-sent request list).
    def noise(r: Any) -> list[Any]:
        if r.get_type() == "MISSION_COUNT":
            return [wire(mavlink2.MAVLink_mission_count_message(*US, r.count, MISSION))]
        if r.get_type() != "MISSION_ITEM_INT":
            return []
        out = [wire(item_msg(MISSION, r.seq))]
        if r.seq + 2 < 5:
            out.append(wire(item_msg(MISSION, r.seq + 2, param1=99.0)))
        return out

    fc.extra = noise
    dl = download()
    run(dl, fc, 0.0, 5.0)
    assert dl.done and [i.seq for i in dl.items] == [0, 1, 2, 3, 4]
    assert all(i.param1 == 0.0 for i in dl.items)  # none of the early copies was kept
    c = dl.counters
    assert c["mission_dl_rx_duplicate_item"] >= 4 and c["mission_dl_rx_out_of_order_item"] >= 3
    assert c["mission_dl_rx_duplicate_count"] == 1
    assert "mission_dl_retries" not in c


def test_it_gives_up_with_a_reason_after_the_retries() -> None:
    fc = ScriptedFc(mission=4)
    fc.drop = lambda r: r.get_type() == "MISSION_ITEM_INT" and r.seq == 2
    dl = download(timeout_s=0.5, retries=3)
    t = run(dl, fc, 0.0, 30.0)
    assert dl.failed and not dl.done
    assert dl.reason == "mission download: no item 2 after 4 requests"
    assert t == pytest.approx(2.0, abs=0.06)  # four requests, each waited for 0.5 s
    assert sent_types(fc).count("REQUEST_INT:2") == 4
    assert fc.received[-1].type == mavlink2.MAV_MISSION_OPERATION_CANCELLED
    assert dl.poll(100.0) == [] and dl.failed  # finished: nothing more

    silent = ScriptedFc()
    silent.drop = lambda r: True
    dl = download(FENCE)
    run(dl, silent, 0.0, 30.0)
    assert dl.reason == "fence download: no MISSION_COUNT after 6 requests"


def test_the_fc_refusing_ends_the_download_with_its_code() -> None:
    fc = ScriptedFc()
    fc.uploading = True  # ArduPilot: someone is uploading, downloads are DENIED
    dl = download()
    run(dl, fc, 0.0, 5.0)
    assert dl.failed and dl.reason == "mission download: FC says DENIED"
    assert dl.fc_result == mavlink2.MAV_MISSION_DENIED
    assert sent_types(fc) == ["REQUEST_LIST"]  # no cancel for the FC's own refusal


@pytest.mark.parametrize(
    ("count", "max_items", "reason"),
    [
        (60000, 1000, "mission download: count 60000 > 1000"),
        (11, 10, "mission download: count 11 > 10"),
    ],
)
def test_a_count_beyond_max_items_fails_at_once(count: int, max_items: int, reason: str) -> None:
    dl = download(max_items=max_items)
    out = dl.on_message(wire(mavlink2.MAVLink_mission_count_message(*US, count, MISSION)), 0.1)
    assert dl.failed and dl.reason == reason
    assert [m.get_type() for m in out] == ["MISSION_REQUEST_LIST", "MISSION_ACK"]
    assert out[1].type == mavlink2.MAV_MISSION_NO_SPACE


def test_a_count_that_changes_mid_download_fails() -> None:
    dl = download()
    dl.on_message(wire(mavlink2.MAVLink_mission_count_message(*US, 4, MISSION)), 0.1)
    dl.on_message(wire(item_msg(MISSION, 0)), 0.2)
    dl.on_message(wire(mavlink2.MAVLink_mission_count_message(*US, 6, MISSION)), 0.3)
    assert dl.failed and dl.reason == "mission changed during download (4 -> 6)"


def test_garbage_is_counted_never_raised() -> None:
    dl = download()
    count = wire(mavlink2.MAVLink_mission_count_message(*US, 3, MISSION))
    dl.on_message(count, 0.1)

    class Junk:
        def get_type(self) -> str:
            return "MISSION_ITEM_INT"

    noise = [
        Junk(),  # no fields at all
        object(),  # not even a message
        wire(item_msg(MISSION, 0), sender=(2, 1)),  # another vehicle
        wire(item_msg(MISSION, 0), sender=(1, 154)),  # another component of the FC
        wire(item_msg(MISSION, 0, to=GCS)),  # the FC's answer to a ground station
        wire(item_msg(FENCE, 0)),  # another list
        wire(mavlink2.MAVLink_mission_item_message(*US, 0, 3, 16, 0, 1, 0, 0, 0, 0, 47.0, 8.0, 0)),
        wire(mavlink2.MAVLink_heartbeat_message(11, 3, 0, 0, 0, 3)),
        wire(item_msg(MISSION, 7)),  # beyond the count
        wire(mavlink2.MAVLink_mission_ack_message(*US, mavlink2.MAV_MISSION_ACCEPTED, MISSION)),
    ]
    for msg in noise:
        assert dl.on_message(msg, 0.2) == []
    assert not dl.finished and dl.items == ()
    c = dl.counters
    assert c["mission_dl_bad_message"] == 2
    assert c["mission_dl_rx_not_ours"] == 4
    assert c["mission_dl_rx_ignored_MISSION_ITEM"] == 1
    # NaN parameters are carried, not judged: the conversion refuses them with a reason.
    nan_item = item_msg(MISSION, 0, param1=math.nan, param4=math.nan, z=math.nan)
    for seq, msg in enumerate([nan_item, item_msg(MISSION, 1), item_msg(MISSION, 2)]):
        assert seq == msg.seq
        dl.on_message(wire(msg), 0.3)
    assert dl.done and math.isnan(dl.items[0].param1)
    nan_wp = [
        dl.items[0],
        dl.items[1],
        MissionItem(2, 3, 16, math.nan, 0, 0, 0, 470_000_000, 80_010_000, 0.0),
    ]
    with pytest.raises(ValueError, match="mission item 2: hold time not a number"):
        mission_from_items(nan_wp)


def test_only_mission_and_fence_lists() -> None:
    with pytest.raises(ValueError, match="MISSION"):
        MissionDownload(2, *FC_IDS, 0.0)


# ---- change detection ------------------------------------------------------------------------


def current(total: int) -> Any:
    return wire(mavlink2.MAVLink_mission_current_message(0, total, 0, 0))


def detector(**kw: Any) -> MissionChangeDetector:
    return MissionChangeDetector(*FC_IDS, *US, 0.0, **kw)


def items_of(*params: float) -> list[MissionItem]:
    return [
        MissionItem(s, 3, 16, p, 0, 0, 0, 470_000_000 + s, 80_000_000, 0)
        for s, p in enumerate(params)
    ]


def finish_all(d: MissionChangeDetector, t: float, got: dict[int, list[MissionItem]]) -> list[int]:
    done = []
    while (mission_type := d.take_due(t)) is not None:
        d.downloaded(mission_type, got[mission_type], t)
        done.append(mission_type)
    return done


def test_both_lists_are_due_at_start_and_then_every_interval() -> None:
    d = detector(check_interval_s=3.0)
    got = {MISSION: items_of(0, 0), FENCE: []}
    assert finish_all(d, 0.0, got) == [MISSION, FENCE]
    assert d.take_due(2.9) is None
    assert d.take_due(3.0) == MISSION and d.take_due(3.0) == FENCE and d.take_due(3.0) is None
    assert d.downloaded(MISSION, items_of(0, 0), 3.1) is False  # same items: no change
    assert d.downloaded(FENCE, [], 3.1) is False


def test_mission_current_total_makes_the_mission_due_at_once() -> None:
    d = detector()
    finish_all(d, 0.0, {MISSION: items_of(0, 0), FENCE: []})
    d.on_message(current(1), 0.5)  # the first value is a baseline
    assert d.take_due(0.6) is None
    d.on_message(current(1), 0.7)
    assert d.take_due(0.8) is None
    d.on_message(current(3), 0.9)
    assert d.take_due(0.9) == MISSION and d.take_due(0.9) is None
    assert d.signals == {"mission_current_total": 1}
    # MISSION_CURRENT from someone else than the FC is not the FC's.
    d.downloaded(MISSION, items_of(0, 0, 0), 1.0)
    d.on_message(wire(mavlink2.MAVLink_mission_current_message(0, 9, 0, 0), sender=GCS), 1.1)
    assert d.take_due(1.2) is None


def test_an_ack_of_someone_elses_upload_makes_its_list_due() -> None:
    d = detector()
    finish_all(d, 0.0, {MISSION: items_of(0, 0), FENCE: []})
    ok = mavlink2.MAV_MISSION_ACCEPTED
    d.on_message(wire(mavlink2.MAVLink_mission_ack_message(*US, ok, FENCE)), 0.5)  # to us
    d.on_message(
        wire(mavlink2.MAVLink_mission_ack_message(*GCS, mavlink2.MAV_MISSION_ERROR, FENCE)), 0.5
    )
    d.on_message(wire(mavlink2.MAVLink_mission_ack_message(*FC_IDS, ok, FENCE), sender=GCS), 0.5)
    assert d.take_due(0.6) is None
    d.on_message(wire(mavlink2.MAVLink_mission_ack_message(*GCS, ok, FENCE)), 0.7)
    assert d.take_due(0.7) == FENCE and d.take_due(0.7) is None
    d.downloaded(FENCE, [], 0.8)
    d.on_message(wire(mavlink2.MAVLink_mission_ack_message(*GCS, ok, 255)), 0.9)  # clear all
    assert finish_all(d, 0.9, {MISSION: items_of(0, 0), FENCE: []}) == [MISSION, FENCE]


def test_a_signal_during_a_download_makes_it_due_again_and_failures_retry() -> None:
    d = detector(check_interval_s=3.0, retry_s=1.0)
    d.on_message(current(1), 0.0)
    assert d.take_due(0.0) == MISSION
    d.on_message(current(2), 0.2)  # uploaded while we were reading the old one
    d.downloaded(MISSION, items_of(0, 0), 0.4)
    assert d.take_due(0.4) == FENCE  # the earlier one first
    d.download_failed(FENCE, 0.5)
    assert d.take_due(0.5) == MISSION
    d.downloaded(MISSION, items_of(0, 0, 0), 0.6)
    assert d.take_due(1.4) is None and d.take_due(1.5) == FENCE


def test_home_moving_and_nan_parameters_are_not_changes() -> None:
    d = detector(mission_types=(MISSION,))
    assert d.take_due(0.0) == MISSION
    assert d.downloaded(MISSION, items_of(0, math.nan, 0), 0.0) is True
    moved_home = [MissionItem(0, 0, 16, 0, 0, 0, 0, 123, 456, 0), *items_of(0, math.nan, 0)[1:]]
    assert d.take_due(3.0) == MISSION
    assert d.downloaded(MISSION, moved_home, 3.0) is False
    assert d.take_due(6.0) == MISSION
    assert d.downloaded(MISSION, items_of(0, math.nan, 1), 6.0) is True


# ---- the two together ------------------------------------------------------------------------


def sync(**kw: Any) -> FcPlanSync:
    return FcPlanSync(*FC_IDS, *US, 0.0, **kw)


def test_plan_sync_reports_both_lists_then_only_changes() -> None:
    fc = ScriptedFc(mission=3, fence=4)
    s = sync(check_interval_s=3.0)
    run(s, fc, 0.0, 1.0)
    events = s.take_events()
    assert [(e.mission_type, len(e.items or ())) for e in events] == [(MISSION, 3), (FENCE, 4)]
    run(s, fc, 1.05, 7.0)  # two more checks of each, nothing new
    assert s.take_events() == []
    assert sent_types(fc).count("REQUEST_LIST") == 6
    # Someone moves a fence vertex (same count): found by the next periodic check.
    fc.lists[FENCE][1] = item_msg(FENCE, 1, x=470_100_000)
    run(s, fc, 7.05, 10.0)
    (event,) = s.take_events()
    assert event.mission_type == FENCE and event.items is not None
    assert event.items[1].x_lat_e7 == 470_100_000


def test_plan_sync_follows_mission_current_and_reports_a_failure_once() -> None:
    fc = ScriptedFc(mission=3, fence=0)
    s = sync(check_interval_s=30.0, retry_s=1.0, timeout_s=0.2, retries=1)
    run(s, fc, 0.0, 0.5)
    assert len(s.take_events()) == 2
    out = s.on_message(current(2), 0.6)  # the baseline: ArduPilot's total is count - 1
    assert out == []
    fc.lists[MISSION].append(item_msg(MISSION, 3))
    s.on_message(current(3), 1.0)
    run(s, fc, 1.0, 1.5)
    (event,) = s.take_events()
    assert event.mission_type == MISSION and event.items is not None and len(event.items) == 4
    # The FC stops answering: one failure event, however many retries.
    fc.drop = lambda r: True
    s.on_message(current(4), 2.0)
    run(s, fc, 2.0, 8.0)
    events = s.take_events()
    assert events == [
        PlanEvent(MISSION, None, "mission download: no MISSION_COUNT after 2 requests")
    ]
    fc.drop = lambda r: False
    run(s, fc, 8.05, 10.0)
    assert s.take_events() == []  # back, and the same four items as before
    fc.drop = lambda r: True
    s.on_message(current(5), 10.05)
    run(s, fc, 10.05, 11.0)
    assert [e.reason for e in s.take_events()] == [events[0].reason]  # reported again


# ---- against the Rover emulator --------------------------------------------------------------


class Uploader:
    """A ground station's upload (as MAVProxy's ``wp load``), answering the FC's requests."""

    def __init__(self, mission_type: int, rows: list[tuple[int, int, float, float, float, float]]):
        self.mission_type = mission_type
        self.items = [
            mavlink2.MAVLink_mission_item_int_message(
                *FC_IDS, seq, frame, cmd, current=0, autocontinue=1, param1=p1, param2=p2,
                param3=-1.0 if cmd == 178 else 0.0, param4=0.0, x=round(lat * 1e7),
                y=round(lon * 1e7), z=0.0, mission_type=mission_type,
            )
            for seq, (cmd, frame, p1, p2, lat, lon) in enumerate(rows)
        ]  # fmt: skip
        self.result: int | None = None

    def start(self) -> list[Any]:
        return [mavlink2.MAVLink_mission_count_message(*FC_IDS, len(self.items), self.mission_type)]

    def on_message(self, msg: Any) -> list[Any]:
        if (getattr(msg, "target_system", None), getattr(msg, "target_component", None)) != GCS:
            return []
        if getattr(msg, "mission_type", None) != self.mission_type:
            return []
        if msg.get_type() in ("MISSION_REQUEST", "MISSION_REQUEST_INT"):
            return [self.items[msg.seq]]
        if msg.get_type() == "MISSION_ACK":
            self.result = msg.type
        return []


_TYPES = (MISSION, FENCE)
# A dog-leg of four waypoints and a square fence around it (as in test_fc_mission_items.py).
A, B, C, D = (47.0005, 8.0005), (47.0023, 8.0005), (47.0023, 8.0031), (47.0041, 8.0031)
SQUARE = [(46.999, 7.999), (47.006, 7.999), (47.006, 8.005), (46.999, 8.005)]


def test_download_from_the_rover_emulator_after_a_ground_station_upload() -> None:
    # The emulator's mission protocol (hil/fc_mission.py) is newer than this client.
    pytest.importorskip("hil.fc_mission", reason="the emulator has no mission protocol yet")
    from hil.fc_emulator import EmulatorConfig, FlightControllerEmulator, SensorSnapshot

    emu = FlightControllerEmulator(EmulatorConfig(), boot_time_s=0.0)
    sensors = SensorSnapshot(47.0, 8.0)
    ours = mavlink2.MAVLink(None, srcSystem=US[0], srcComponent=US[1])
    gcs = mavlink2.MAVLink(None, srcSystem=GCS[0], srcComponent=GCS[1])
    parser = mavlink2.MAVLink(None)
    s = sync(check_interval_s=30.0)  # only a signal can find the upload in time
    mission = Uploader(MISSION, [
        (16, 0, 0.0, 0.0, 47.0, 8.0),  # home
        (178, 2, 1.0, 1.5, 0.0, 0.0),  # DO_CHANGE_SPEED 1.5 m/s from the start (QGC's frame)
        (16, 3, 0.0, 0.0, *A), (16, 3, 0.0, 0.0, *B),
        (178, 2, 0.0, 2.5, 0.0, 0.0),  # 2.5 m/s from B on
        (16, 3, 0.0, 0.0, *C), (16, 3, 0.0, 0.0, *D),
    ])  # fmt: skip
    fence = Uploader(FENCE, [(5001, 0, 4.0, 0.0, lat, lon) for lat, lon in SQUARE])
    events: list[PlanEvent] = []
    found_at: dict[int, float] = {}  # when each list's latest event came
    t = 0.0
    for step in range(200):  # 10 s at 20 Hz, as the loop runs
        t = step * 0.05
        to_fc = [(m, ours) for m in s.poll(t)]
        if step == 20:  # t = 1 s: the operator uploads mission and fence
            to_fc += [(m, gcs) for m in mission.start() + fence.start()]
        for msg in parser.parse_buffer(emu.tick(t, sensors)) or []:
            to_fc += [(m, ours) for m in s.on_message(msg, t)]
            to_fc += [(m, gcs) for m in mission.on_message(msg) + fence.on_message(msg)]
        for m, sender in to_fc:
            emu.receive(m.pack(sender), t)
        for e in s.take_events():
            events.append(e)
            found_at[e.mission_type] = t
    ok = mavlink2.MAV_MISSION_ACCEPTED
    assert (mission.result, fence.result) == (ok, ok)
    # Before the upload: nothing stored (ArduPilot writes home as item 0 only once it has one);
    # after it, the new mission and fence, found by the ground station's ACK on this shared link.
    per_type = {t: [len(e.items or ()) for e in events if e.mission_type == t] for t in _TYPES}
    assert per_type == {MISSION: [0, 7], FENCE: [0, 4]}
    assert all(e.reason == "" for e in events)
    assert s.detector.signals["mission_ack"] == 2
    assert 1.0 < found_at[MISSION] < 3.0 and 1.0 < found_at[FENCE] < 3.0  # within 5 s
    new_mission, new_fence = (
        next(e.items for e in reversed(events) if e.mission_type == t) for t in _TYPES
    )
    m = mission_from_items(new_mission or ())
    assert len(m.geodetic_waypoints) == 4 and m.waypoint_seqs == (2, 3, 5, 6)
    assert [tuple(c) for c in m.speed_changes] == [(-1, 1.5), (1, 2.5)]
    zones = fence_from_items(new_fence or ())
    assert len(zones.inclusion_polygons) == 1
    for (lat, lon), (want_lat, want_lon) in zip(
        zones.inclusion_polygons[0].points, SQUARE, strict=True
    ):
        assert (lat, lon) == pytest.approx((want_lat, want_lon), abs=1e-7)


def test_plan_sync_waits_out_an_upload_without_reporting_it() -> None:
    fc = ScriptedFc(mission=3, fence=0)
    fc.uploading = True  # DENIED to every request until the upload ends
    s = sync(check_interval_s=30.0, retry_s=1.0)
    run(s, fc, 0.0, 2.5)
    assert s.take_events() == []  # DENIED is "busy", not a failure to tell the operator about
    assert sent_types(fc).count("REQUEST_LIST") >= 3  # retried every retry_s
    fc.uploading = False
    run(s, fc, 2.55, 4.0)
    assert [e.mission_type for e in s.take_events()] == [MISSION, FENCE]
