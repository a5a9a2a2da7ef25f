"""Reading the mission and the fence from the flight controller, sans-I/O, as a ground station does.

Three pieces, none of which opens, reads a clock or writes anything (time comes in as
``now_s``):

* :class:`MissionDownload`: one download of one item list (MAV_MISSION_TYPE_MISSION or _FENCE)
  with MAVLink's mission protocol, the client side of ArduPilot's MissionItemProtocol;
* :class:`MissionChangeDetector`: when to download again, and whether what came down is new;
* :class:`FcPlanSync`: the two together, the one object the loop drives.

Each takes decoded pymavlink messages with :meth:`on_message` and the passing time with
:meth:`poll`, and returns the messages to send as pymavlink message objects of the
``ardupilotmega`` dialect, which the session packs with its own MAVLink instance (its system and
component ids, its sequence numbers), as :class:`onboard.io.fc_session.FcSession` packs the rest
of its outbox. Nothing here raises on what the link delivers: garbage is counted and ignored, and
a download that cannot finish fails with a one-line ``reason``.

The download, as MAVProxy's and QGroundControl's (ArduPilot GCS_MAVLink/MissionItemProtocol.cpp
is the server side):

    -> MISSION_REQUEST_LIST(mission_type)
    <- MISSION_COUNT(count)                        (re-requested after ``timeout_s``)
    -> MISSION_REQUEST_INT(seq)  for seq = 0 .. count-1, one at a time, in order
    <- MISSION_ITEM_INT(seq)                       (re-requested after ``timeout_s``)
    -> MISSION_ACK(MAV_MISSION_ACCEPTED)

ArduPilot facts it relies on: the FC answers the requester's system and component ids; it answers
a request while someone uploads with MISSION_ACK(MAV_MISSION_DENIED) and a request it cannot serve
with another error code, which ends the download (the reason names the code); mission item 0 is
home and can always be read; it keeps no state for a download, so the closing ACK (or a
MISSION_ACK(MAV_MISSION_OPERATION_CANCELLED) when we give up) is courtesy, as the protocol asks.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Literal

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from onboard.core.fc_mission import MissionItem

__all__ = [
    "FENCE",
    "MISSION",
    "FcPlanSync",
    "MissionChangeDetector",
    "MissionDownload",
    "PlanEvent",
    "item_from_message",
    "mission_type_name",
]

MISSION = mavlink2.MAV_MISSION_TYPE_MISSION  # 0
FENCE = mavlink2.MAV_MISSION_TYPE_FENCE  # 1
_TYPE_ALL = mavlink2.MAV_MISSION_TYPE_ALL  # 255: MISSION_CLEAR_ALL of every list
_CANCELLED = mavlink2.MAV_MISSION_OPERATION_CANCELLED
_NAMES = {MISSION: "mission", FENCE: "fence"}
# Above anything a boat's path or fence needs, below what turns a garbage count into minutes
# of requests (and a spline through thousands of waypoints is a large dense solve).
DEFAULT_MAX_ITEMS = 1000

State = Literal["count", "items", "done", "failed"]


def mission_type_name(mission_type: int) -> str:
    """``mission`` or ``fence``, as the reasons and counters say it."""
    return _NAMES.get(mission_type, f"type {mission_type}")


def _result_name(result: int) -> str:
    entry = mavlink2.enums["MAV_MISSION_RESULT"].get(result)
    return entry.name.removeprefix("MAV_MISSION_") if entry is not None else str(result)


def item_from_message(msg: Any) -> MissionItem:
    """The plain record of a MISSION_ITEM_INT (any object with its fields). Values are copied
    as they are, NaN included: what is usable is :mod:`onboard.core.fc_mission`'s rule."""
    return MissionItem(
        seq=int(msg.seq),
        frame=int(msg.frame),
        command=int(msg.command),
        param1=float(msg.param1),
        param2=float(msg.param2),
        param3=float(msg.param3),
        param4=float(msg.param4),
        x_lat_e7=int(msg.x),
        y_lon_e7=int(msg.y),
        z=float(msg.z),
    )


class MissionDownload:
    """One download of the flight controller's mission or fence.

    Starts at construction (MISSION_REQUEST_LIST in the outbox). Feed it every MISSION_COUNT,
    MISSION_ITEM_INT and MISSION_ACK the link delivers with :meth:`on_message`, and call
    :meth:`poll` as time passes; both return what to send now. It ends ``done`` with
    :attr:`items` (every item, ArduPilot's home as item 0 of a mission), or ``failed`` with
    :attr:`reason`.

    Only the flight controller's replies count: a message from another system or component, for
    another mission type, or (when ``source_system``/``source_component`` are given) addressed to
    someone else, such as a ground station's own download on a shared link, is ignored. An item
    other than the one requested (a duplicate, a late reply to a re-request, out of order) is
    ignored; the requested one is asked for again after ``timeout_s``, at most ``retries`` times
    in a row, then the download fails. A count above ``max_items`` fails at once.
    """

    def __init__(
        self,
        mission_type: int,
        target_system: int,
        target_component: int,
        now_s: float,
        *,
        source_system: int | None = None,
        source_component: int | None = None,
        timeout_s: float = 1.0,
        retries: int = 5,
        max_items: int = DEFAULT_MAX_ITEMS,
        counters: dict[str, int] | None = None,
    ) -> None:
        if mission_type not in _NAMES:
            raise ValueError(f"mission_type must be MISSION (0) or FENCE (1), got {mission_type}")
        if not (timeout_s > 0.0 and retries >= 0 and max_items >= 0):
            raise ValueError("timeout_s must be > 0, retries and max_items >= 0")
        self.mission_type = mission_type
        self.target_system = target_system
        self.target_component = target_component
        self.source_system = source_system
        self.source_component = source_component
        self.timeout_s = timeout_s
        self.retries = retries
        self.max_items = max_items
        self.counters: dict[str, int] = counters if counters is not None else {}
        self.name = mission_type_name(mission_type)
        self.state: State = "count"
        self.reason = ""
        self.fc_result: int | None = None  # the FC's MAV_MISSION_RESULT when it refused
        self.count: int | None = None
        self._items: list[MissionItem] = []
        self._outbox: list[Any] = []
        self._sent_s = now_s
        self._resends = 0
        self._request(now_s)

    # ---- state -----------------------------------------------------------------------------

    @property
    def done(self) -> bool:
        return self.state == "done"

    @property
    def failed(self) -> bool:
        return self.state == "failed"

    @property
    def finished(self) -> bool:
        return self.state in ("done", "failed")

    @property
    def items(self) -> tuple[MissionItem, ...]:
        """Every item once ``done``; the ones received so far before that."""
        return tuple(self._items)

    # ---- input -----------------------------------------------------------------------------

    def take_outbox(self) -> list[Any]:
        """What to send, in order, since the last call (the first request after construction)."""
        out, self._outbox = self._outbox, []
        return out

    def on_message(self, msg: Any, now_s: float) -> list[Any]:
        """A decoded message from the link; returns what to send now. Never raises."""
        try:
            self._handle(msg, now_s)
        except Exception:
            self._count("bad_message")
        return self.take_outbox()

    def poll(self, now_s: float) -> list[Any]:
        """Time passes: re-request after ``timeout_s``; fail after ``retries`` re-requests."""
        if not self.finished and now_s - self._sent_s >= self.timeout_s:
            if self._resends >= self.retries:
                what = "MISSION_COUNT" if self.state == "count" else f"item {len(self._items)}"
                tries = self._resends + 1
                self._fail(f"{self.name} download: no {what} after {tries} requests")
            else:
                self._resends += 1
                self._count("retries")
                self._request(now_s)
        return self.take_outbox()

    def _handle(self, msg: Any, now_s: float) -> None:
        if self.finished:
            return
        mtype = msg.get_type()
        if mtype not in ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ACK", "MISSION_ITEM"):
            return
        if not self._from_fc_to_us(msg):
            self._count("rx_not_ours")
            return
        if mtype == "MISSION_ITEM":
            self._count("rx_ignored_MISSION_ITEM")  # we ask for MISSION_ITEM_INT only
        elif mtype == "MISSION_ACK":
            self._on_ack(msg)
        elif mtype == "MISSION_COUNT":
            self._on_count(int(msg.count), now_s)
        else:
            self._on_item(msg, now_s)

    def _from_fc_to_us(self, msg: Any) -> bool:
        if msg.get_srcSystem() != self.target_system:
            return False
        if msg.get_srcComponent() != self.target_component:
            return False
        if getattr(msg, "mission_type", MISSION) != self.mission_type:
            return False
        if self.source_system is not None and msg.target_system not in (0, self.source_system):
            return False
        return self.source_component is None or msg.target_component in (0, self.source_component)

    def _on_ack(self, msg: Any) -> None:
        result = int(msg.type)
        if result == mavlink2.MAV_MISSION_ACCEPTED:
            self._count("rx_ignored_ack")
            return
        self.fc_result = result
        self._fail(f"{self.name} download: FC says {_result_name(result)}", ack=None)

    def _on_count(self, count: int, now_s: float) -> None:
        if self.state == "items":
            if count == self.count:
                self._count("rx_duplicate_count")  # the reply to a re-sent request list
                return
            self._fail(f"{self.name} changed during download ({self.count} -> {count})")
            return
        if count > self.max_items:
            reason = f"{self.name} download: count {count} > {self.max_items}"
            self._fail(reason, ack=mavlink2.MAV_MISSION_NO_SPACE)
            return
        self.count = count
        self.state = "items"
        self._resends = 0
        if count == 0:
            self._finish()
        else:
            self._request(now_s)

    def _on_item(self, msg: Any, now_s: float) -> None:
        if self.state != "items":
            self._count("rx_early_item")
            return
        seq = int(msg.seq)
        if seq != len(self._items):
            self._count("rx_duplicate_item" if seq < len(self._items) else "rx_out_of_order_item")
            return
        self._items.append(item_from_message(msg))
        self._resends = 0
        if len(self._items) == self.count:
            self._finish()
        else:
            self._request(now_s)

    # ---- output ----------------------------------------------------------------------------

    def _request(self, now_s: float) -> None:
        ts, tc, mt = self.target_system, self.target_component, self.mission_type
        if self.state == "count":
            msg: Any = mavlink2.MAVLink_mission_request_list_message(ts, tc, mt)
        else:
            msg = mavlink2.MAVLink_mission_request_int_message(ts, tc, len(self._items), mt)
        self._outbox.append(msg)
        self._sent_s = now_s

    def _ack(self, result: int) -> None:
        ts, tc = self.target_system, self.target_component
        self._outbox.append(mavlink2.MAVLink_mission_ack_message(ts, tc, result, self.mission_type))

    def _finish(self) -> None:
        self.state = "done"
        self._count("done")
        self._ack(mavlink2.MAV_MISSION_ACCEPTED)

    def _fail(self, reason: str, ack: int | None = _CANCELLED) -> None:
        # We give up: tell the FC with ``ack``; None when the FC's own refusal ended it.
        self.state = "failed"
        self.reason = reason
        self._count("failed")
        if ack is not None:
            self._ack(ack)

    def _count(self, key: str) -> None:
        k = f"{self.name}_dl_{key}"
        self.counters[k] = self.counters.get(k, 0) + 1


# ---- change detection ------------------------------------------------------------------------


def _content_key(mission_type: int, items: Iterable[MissionItem]) -> tuple[Any, ...]:
    # NaN compares unequal to itself: a NaN parameter would make every download look new.
    # ArduPilot moves home (item 0 of a mission) when it gets a fix and when it arms; that is not
    # a new mission.
    rows = []
    for item in items:
        if mission_type == MISSION and item.seq == 0:
            continue
        row = dataclasses.astuple(item)
        rows.append(tuple("nan" if isinstance(v, float) and math.isnan(v) else v for v in row))
    return tuple(rows)


class MissionChangeDetector:
    """When to download the FC's mission and fence again, and whether what came down is new.

    What ArduPilot offers (Rover 4.x; GCS_Common.cpp ``send_mission_current``,
    MissionItemProtocol*.cpp), and what is used:

    * **MISSION_CURRENT.total**, used: ArduPilot fills it with the number of mission items
      without home, so an upload of another length shows at once (the FC streams
      MISSION_CURRENT; request it at 1 Hz or more). It says nothing of the fence, nor of an edit
      that keeps the length.
    * **MISSION_CURRENT.mission_id / fence_id** (MAVLink's opaque plan ids): ArduPilot does not
      fill them (``send_mission_current`` sends seq, total, mission_state and mission_mode; the
      opaque-id pull request is not merged) and pymavlink's ``ardupilotmega`` dialect has no
      such fields yet. Read when present and non-zero (PX4 fills them), so nothing changes here
      once ArduPilot does.
    * **MISSION_ACK(ACCEPTED) from the FC to another system or component**, used when seen: the
      end of someone else's upload or MISSION_CLEAR_ALL. ArduPilot sends it on the uploader's
      link only and does not route its own messages, so the companion sees it only when it
      shares the ground station's link (MAVProxy spliced in between, a router that forwards
      everything).
    * **A periodic download** every ``check_interval_s`` per item list, compared item by item
      with the last one: the one signal that always works with ArduPilot, and the only one for
      the fence and for a same-length edit. It costs about 100 bytes per item per check (a
      5-item list every 3 s is ~170 B/s, 3 % of a 57600-baud radio).

    A signal makes the list due at once; a signal during its download makes it due again when
    that download ends. A failed download is retried after ``retry_s`` (while a ground station
    uploads, ArduPilot answers MISSION_ACK DENIED). ArduPilot writes mission items to storage as
    they arrive and keeps them when an upload times out, so a partial mission is found like any
    change and must pass the same validation; a fence is written only when its upload completes.
    """

    def __init__(
        self,
        target_system: int,
        target_component: int,
        source_system: int,
        source_component: int,
        now_s: float,
        *,
        mission_types: tuple[int, ...] = (MISSION, FENCE),
        check_interval_s: float = 3.0,
        retry_s: float = 1.0,
    ) -> None:
        if not mission_types or any(t not in _NAMES for t in mission_types):
            raise ValueError(f"mission_types must be MISSION (0) and/or FENCE (1): {mission_types}")
        self.target_system = target_system
        self.target_component = target_component
        self.source_system = source_system
        self.source_component = source_component
        self.mission_types = mission_types
        self.check_interval_s = check_interval_s
        self.retry_s = retry_s
        self.signals: dict[str, int] = {}  # which signal fired, how often
        self._next_s = dict.fromkeys(mission_types, now_s)  # the first check is due at once
        self._signalled: set[int] = set()  # signals since the list's download started
        self._started_s: dict[int, float] = {}
        self._known: dict[int, tuple[Any, ...]] = {}
        self._total: int | None = None
        self._plan_ids: dict[str, int] = {}

    def on_message(self, msg: Any, now_s: float) -> None:
        """MISSION_CURRENT and MISSION_ACK as the link delivers them (others are ignored)."""
        try:
            if msg.get_srcSystem() != self.target_system:
                return
            if msg.get_srcComponent() != self.target_component:
                return
            mtype = msg.get_type()
            if mtype == "MISSION_CURRENT":
                self._on_current(msg, now_s)
            elif mtype == "MISSION_ACK":
                self._on_ack(msg, now_s)
        except Exception:
            self.signals["bad_message"] = self.signals.get("bad_message", 0) + 1

    def _on_current(self, msg: Any, now_s: float) -> None:
        total = getattr(msg, "total", None)
        if total is not None:
            if self._total is not None and total != self._total:
                self._signal(MISSION, "mission_current_total", now_s)
            self._total = int(total)
        for field, mission_type in (("mission_id", MISSION), ("fence_id", FENCE)):
            plan_id = getattr(msg, field, 0) or 0
            if not plan_id:
                continue
            last = self._plan_ids.get(field)
            if last is not None and plan_id != last:
                self._signal(mission_type, f"mission_current_{field}", now_s)
            self._plan_ids[field] = int(plan_id)

    def _on_ack(self, msg: Any, now_s: float) -> None:
        if int(msg.type) != mavlink2.MAV_MISSION_ACCEPTED:
            return
        to_us = (msg.target_system, msg.target_component) == (
            self.source_system,
            self.source_component,
        )
        if not to_us:
            mission_type = int(getattr(msg, "mission_type", MISSION))
            for t in self.mission_types if mission_type == _TYPE_ALL else (mission_type,):
                self._signal(t, "mission_ack", now_s)

    def _signal(self, mission_type: int, name: str, now_s: float) -> None:
        if mission_type not in self._next_s:
            return
        self.signals[name] = self.signals.get(name, 0) + 1
        self._signalled.add(mission_type)
        self._next_s[mission_type] = min(self._next_s[mission_type], now_s)

    def request(self, mission_type: int, now_s: float) -> None:
        """Download this list again as soon as possible (an operator asked)."""
        self._signal(mission_type, "request", now_s)

    def take_due(self, now_s: float) -> int | None:
        """The item list to download now (marked as being downloaded), or None."""
        due = [
            (t_next, mission_type)
            for mission_type, t_next in self._next_s.items()
            if mission_type not in self._started_s and t_next <= now_s
        ]
        if not due:
            return None
        _, mission_type = min(due)
        self._started_s[mission_type] = now_s
        self._signalled.discard(mission_type)  # this download answers the signals so far
        return mission_type

    def downloaded(self, mission_type: int, items: Iterable[MissionItem], now_s: float) -> bool:
        """A download of ``mission_type`` finished with ``items``: whether they differ from the
        last download's (the first one always does)."""
        key = _content_key(mission_type, items)
        changed = self._known.get(mission_type) != key
        self._known[mission_type] = key
        self._end(mission_type, now_s, self.check_interval_s)
        return changed

    def download_failed(self, mission_type: int, now_s: float) -> None:
        """A download of ``mission_type`` failed: try again after ``retry_s``."""
        self._end(mission_type, now_s, self.retry_s)

    def _end(self, mission_type: int, now_s: float, wait_s: float) -> None:
        self._started_s.pop(mission_type, None)
        signalled_during = mission_type in self._signalled
        self._signalled.discard(mission_type)
        self._next_s[mission_type] = now_s if signalled_during else now_s + wait_s


# ---- the two together --------------------------------------------------------------------------


@dataclass(frozen=True)
class PlanEvent:
    """What :class:`FcPlanSync` found: new ``items`` of ``mission_type`` (a first download, or a
    change), or a download that failed (``items`` None) with its ``reason``."""

    mission_type: int
    items: tuple[MissionItem, ...] | None
    reason: str = ""


class FcPlanSync:
    """The flight controller's mission and fence, kept in view: downloaded at start, on a change
    signal and every ``check_interval_s`` (:class:`MissionChangeDetector`), one download at a
    time (:class:`MissionDownload`).

    Feed it the link's MISSION_COUNT, MISSION_ITEM_INT, MISSION_ACK and MISSION_CURRENT with
    :meth:`on_message` and call :meth:`poll` every tick; send what both return. :meth:`take_events`
    returns each download whose items are new, and each failure once (again only after a
    success or with another reason), so the caller can validate and tell the operator. A
    MAV_MISSION_DENIED is not a failure to report: ArduPilot says it while someone uploads (and
    MISSION_CURRENT.total moves during a mission upload, so it is common); it is retried.
    """

    def __init__(
        self,
        target_system: int,
        target_component: int,
        source_system: int,
        source_component: int,
        now_s: float,
        *,
        mission_types: tuple[int, ...] = (MISSION, FENCE),
        check_interval_s: float = 3.0,
        retry_s: float = 1.0,
        timeout_s: float = 1.0,
        retries: int = 5,
        max_items: int = DEFAULT_MAX_ITEMS,
        counters: dict[str, int] | None = None,
    ) -> None:
        self.detector = MissionChangeDetector(
            target_system,
            target_component,
            source_system,
            source_component,
            now_s,
            mission_types=mission_types,
            check_interval_s=check_interval_s,
            retry_s=retry_s,
        )
        self.counters: dict[str, int] = counters if counters is not None else {}
        self.timeout_s = timeout_s
        self.retries = retries
        self.max_items = max_items
        self.download: MissionDownload | None = None
        self._events: list[PlanEvent] = []
        self._last_failure: dict[int, str] = {}

    def on_message(self, msg: Any, now_s: float) -> list[Any]:
        """A decoded message from the link; returns what to send now. Never raises."""
        self.detector.on_message(msg, now_s)
        out: list[Any] = []
        if self.download is not None:
            out += self.download.on_message(msg, now_s)
            self._collect(now_s)
        return out

    def poll(self, now_s: float) -> list[Any]:
        """Time passes: retries, and the next due download; returns what to send now."""
        out: list[Any] = []
        if self.download is not None:
            out += self.download.poll(now_s)
            self._collect(now_s)
        if self.download is None:
            mission_type = self.detector.take_due(now_s)
            if mission_type is not None:
                d = self.detector
                self.download = MissionDownload(
                    mission_type,
                    d.target_system,
                    d.target_component,
                    now_s,
                    source_system=d.source_system,
                    source_component=d.source_component,
                    timeout_s=self.timeout_s,
                    retries=self.retries,
                    max_items=self.max_items,
                    counters=self.counters,
                )
                out += self.download.take_outbox()
        return out

    def take_events(self) -> list[PlanEvent]:
        events, self._events = self._events, []
        return events

    def _collect(self, now_s: float) -> None:
        dl = self.download
        if dl is None or not dl.finished:
            return
        self.download = None
        if dl.done:
            self._last_failure.pop(dl.mission_type, None)
            if self.detector.downloaded(dl.mission_type, dl.items, now_s):
                self._events.append(PlanEvent(dl.mission_type, dl.items))
            return
        self.detector.download_failed(dl.mission_type, now_s)
        if dl.fc_result == mavlink2.MAV_MISSION_DENIED:
            return  # busy with an upload: retried, and the upload's end signals again
        if self._last_failure.get(dl.mission_type) != dl.reason:
            self._last_failure[dl.mission_type] = dl.reason
            self._events.append(PlanEvent(dl.mission_type, None, dl.reason))
