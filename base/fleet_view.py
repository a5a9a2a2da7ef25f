"""The fleet as the base station sees it (docs/base-station.md). Pure: decoded inputs in, fleet
time passed in, a JSON-able snapshot out; no clock, no I/O.

What it keeps:

- per boat, the newest valid state sample, checked exactly as a boat checks its peers'
  (`onboard.core.peer_table.PeerTable`, with the base station as the "self" that is no boat:
  fleet, unknown boat, wrong boat for the key, future, stale, replay, superseded epoch; each
  rejection counted by reason), its position in the fleet file's local frame, its recent track,
  and what the boat's events say about it (supervisor state, encounters, graph split);
- the event log: the boats' STATUSTEXT-level events, the last `EVENTS_KEPT`, each numbered so a
  page can ask only for those it has not seen;
- the answers: per mission or command id, per boat, accepted or rejected with the reason and the
  delay from when the base sent it (fleet time of arrival minus fleet time of sending);
- the mission documents heard on the mission key from the mission master or the base itself,
  each checked with the boats' rules, and which one is in force at a fleet time: a document
  takes force at max(valid_from, when it was heard), unless a newer valid one was heard before
  that (a boat keeps only its newest pending mission).

Geometry (reference path, every slot's offset path, the fence) changes only with the mission in
force or pending; `geometry_version` counts those changes so the WebSocket need not resend it.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from onboard.core.fc_mission import one_line
from onboard.core.fence import AllowedArea, Circle, FenceConfig, Polygon
from onboard.core.fleet_mission import (
    BoatStatus,
    FleetCommand,
    FleetMission,
    PathKind,
    decode_ack,
    decode_event,
    decode_mission,
    decode_status,
    fleet_plan,
)
from onboard.core.formation import Slot, graph_pieces, has_spanning_tree
from onboard.core.geo import LocalFrame
from onboard.core.path import Path, PathSpec, build_path, errors, slot_path
from onboard.core.peer_codec import PeerSample, StatusFlags
from onboard.core.peer_table import PeerTable
from onboard.core.plan import PlanRefusedError
from onboard.core.supervisor import Mode

__all__ = [
    "EVENTS_KEPT",
    "TRACK_WINDOW_S",
    "BaseFleet",
    "BaseInbox",
    "FleetView",
    "mission_problem",
    "path_points",
]

EVENTS_KEPT = 500
TRACK_WINDOW_S = 120.0  # fleet s of track kept per boat
TRACK_STEP_S = 1.0  # one track point per this many fleet s
ACK_ENTRIES_KEPT = 50  # missions and commands whose answers are kept
MISSIONS_KEPT = 20
PATH_SAMPLES = 400  # points per drawn path (a straight one needs 2)
SEVERITY_NAMES = ("emergency", "alert", "critical", "error", "warning", "notice", "info", "debug")
_MODES = frozenset(m.value for m in Mode)
_FAILSAFE_MODES = frozenset(
    m.value for m in Mode if m not in (Mode.ACTIVE, Mode.PATH_COMPLETE, Mode.STARTING)
)


@dataclass(frozen=True)
class BaseFleet:
    """What the base needs of the fleet file (`base.fleet_file.load_fleet` makes it)."""

    fleet_id: str
    frame: LocalFrame
    boats: tuple[str, ...]  # every boat, in the fleet file's order
    slots: Mapping[str, Slot]  # empty: a fleet without a formation
    listens: Mapping[str, frozenset[str]]  # whom each boat's law listens to
    reference: PathSpec | None  # the fleet file's reference path (local metres); None: no formation
    path_kind: PathKind  # a new mission's defaults: the fleet file's path kind and corner radius
    turn_radius_m: float
    speed_mps: float  # the fleet file's u_d (its constant part)
    area: AllowedArea | None  # the fleet file's fence; None: none
    fence_margin_m: float
    mission_master: str | None
    base_station: str | None  # the id whose missions and commands the boats take
    mission_lead_s: float  # a new mission's valid_from is this far ahead
    stale_after_s: float  # a sample older than this is rejected on arrival, as the boats do
    max_extrapolation_s: float = 2.0
    source: str = ""


@dataclass(frozen=True, slots=True)
class BaseInbox:
    """What the Zenoh link received since the last drain, in arrival order.

    Keyed entries carry the boat named by the key (None: the key does not parse) and the payload
    (None: too large to copy). `alive`: (boat, token present) liveliness changes.
    """

    states: tuple[tuple[str | None, bytes | None], ...] = ()
    events: tuple[tuple[str | None, bytes | None], ...] = ()
    acks: tuple[tuple[str | None, bytes | None], ...] = ()
    missions: tuple[bytes | None, ...] = ()
    alive: tuple[tuple[str, bool], ...] = ()
    mission_requests: int = 0  # boats that asked for the current mission (a late joiner)
    statuses: tuple[tuple[str | None, bytes | None], ...] = ()


def mission_problem(fleet: BaseFleet, m: FleetMission) -> str | None:
    """None when every boat would take `m`, else the one-line reason the first boat that would
    refuse it gives (`fleet_plan`, each boat with its own slot, the fleet file's fence)."""
    if not fleet.slots:
        return "fleet mission: this fleet has no formation, so no fleet path to set"
    for k, boat in enumerate(fleet.boats):
        # Every boat's call checks every slot's path against the fence, the same check with the
        # same inputs: the first call makes it (the costly part), the others build their plans.
        area = fleet.area if k == 0 else None
        try:
            fleet_plan(
                m, fleet.frame, fleet.slots, boat, area, FenceConfig(margin_m=fleet.fence_margin_m)
            )
        except PlanRefusedError as exc:
            return str(exc)
        except ValueError as exc:  # the reverse path, which the boat builds after its checks
            return f"fleet mission: {one_line(exc)}"
    return None


def path_points(path: Path, n: int = PATH_SAMPLES) -> list[list[float]]:
    """A path as [[north_m, east_m], ...] for drawing (a straight one as its two ends)."""
    xs, ys = path.sample(2 if math.isinf(path.min_radius_m) else n)
    return [[round(float(x), 2), round(float(y), 2)] for x, y in zip(xs, ys, strict=True)]


def _w_at_arc(path: Path, s_m: float) -> float:
    """The path parameter at arc length s (bisection; beyond the ends along the tangents)."""
    lo, hi = path.w_start, path.w_end
    span = max(hi - lo, 1.0)
    for _ in range(60):
        if path.arc_length(lo) <= s_m:
            break
        lo -= span
    for _ in range(60):
        if path.arc_length(hi) >= s_m:
            break
        hi += span
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if path.arc_length(mid) < s_m:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _next_id(max_seen: int, t_fleet_s: float) -> int:
    floor = int(t_fleet_s) if math.isfinite(t_fleet_s) and 0.0 <= t_fleet_s < 2**32 - 1 else 0
    return min(max(max_seen + 1, floor), 2**32 - 1)


def _r(value: float | None, digits: int = 2) -> float | None:
    return None if value is None or not math.isfinite(value) else round(value, digits)


@dataclass(slots=True)
class _Boat:
    local: tuple[float, float] | None = None  # of the newest sample; None: no estimate
    track: collections.deque[tuple[float, float, float]] = field(
        default_factory=lambda: collections.deque(maxlen=int(TRACK_WINDOW_S / TRACK_STEP_S) + 8)
    )
    alive: bool | None = None  # liveliness token; None: never reported
    supervisor: str | None = None  # the last state the boat's events named
    avoiding: set[str] = field(default_factory=set)  # boats it is giving way to or standing on
    blind: bool = False
    reported_split: bool | None = None  # the boat's own "fleet: graph split/whole"
    operator: str | None = None  # the last fleet command it accepted
    status: BoatStatus | None = None  # its newest status (state, fix, flight controller)
    cross_track_cache: tuple[tuple[int, int, int], float | None] | None = None


@dataclass(slots=True)
class _Answer:
    accepted: bool
    reason: str
    rx_fleet_s: float


@dataclass(slots=True)
class _AckEntry:
    of: str  # "mission" | "command"
    ident: int
    what: str
    sent_fleet_s: float | None = None  # None: not sent by this base (or before it started)
    answers: dict[str, _Answer] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class _Heard:
    mission: FleetMission
    heard_fleet_s: float
    problem: str | None  # the boats' reason to refuse it; None: valid
    own: bool  # published by this base station


@dataclass(frozen=True, slots=True)
class _Event:
    n: int
    boat: str
    t_fleet_s: float
    rx_fleet_s: float
    severity: int
    text: str


class FleetView:
    """The base station's picture of the fleet; every method takes the fleet time it runs at."""

    def __init__(self, fleet: BaseFleet, base_id: str) -> None:
        if base_id in fleet.boats:
            raise ValueError(f"base id {base_id!r} is a boat of fleet {fleet.fleet_id}")
        self.fleet = fleet
        self.base_id = base_id
        boats = frozenset(fleet.boats)
        # The boats' own checks, with the base as "self": a sample claiming to be the base is
        # rejected as "self", one from a boat not in the fleet file as "unknown-boat".
        self.table = PeerTable(
            fleet.fleet_id, base_id, boats | {base_id}, boats, fleet.stale_after_s
        )
        self.rejections: dict[str, collections.Counter[str]] = {
            "event": collections.Counter(),
            "ack": collections.Counter(),
            "mission": collections.Counter(),
            "status": collections.Counter(),
        }
        self.accepted: collections.Counter[str] = collections.Counter()
        self._boats = {b: _Boat() for b in fleet.boats}
        # An optional map-tile URL template ({z}/{x}/{y}, Web Mercator) drawn under the map; the
        # page needs none (no tile server at sea), and loads none without it.
        self.tiles_url = ""
        self._events: collections.deque[_Event] = collections.deque(maxlen=EVENTS_KEPT)
        self._event_n = 0
        self._acks: collections.OrderedDict[tuple[str, int], _AckEntry] = collections.OrderedDict()
        self._max_id = {"mission": 0, "command": 0}
        self._missions: dict[int, _Heard] = {}
        self._geometry_key: tuple[int | None, int | None] | None = None
        self._geometry: dict[str, Any] = {}
        self._geometry_version = 0
        self._paths: dict[str, Path] = {}  # in force: "reference" and each boat's own path
        self._fence = self._fence_geometry()

    # ----------------------------------------------------------- inputs

    def ingest(self, inbox: BaseInbox, t_fleet_s: float) -> None:
        """Everything the link received, liveliness first, at fleet time `t_fleet_s`."""
        for boat, up in inbox.alive:
            self.set_alive(boat, up)
        for key_boat, payload in inbox.states:
            self.offer_state(key_boat, payload, t_fleet_s)
        for payload in inbox.missions:
            self.offer_mission(payload, t_fleet_s)
        for key_boat, payload in inbox.events:
            self.offer_event(key_boat, payload, t_fleet_s)
        for key_boat, payload in inbox.acks:
            self.offer_ack(key_boat, payload, t_fleet_s)
        for key_boat, payload in inbox.statuses:
            self.offer_status(key_boat, payload)

    def set_alive(self, boat: str, up: bool) -> None:
        """A boat's liveliness token appeared or went; other ids are ignored."""
        if boat in self._boats:
            self._boats[boat].alive = up
            self.table.set_alive(boat, up)

    def offer_state(
        self, key_boat: str | None, payload: bytes | None, t_fleet_s: float
    ) -> str | None:
        """A state sample on `key_boat`'s key: None if taken, else the reason (counted)."""
        if key_boat is None:
            self.table.count_rejection("bad-key")
            return "bad-key"
        if payload is None:
            self.table.count_rejection("size")
            return "size"
        reason = self.table.offer(key_boat, payload, t_fleet_s)
        if reason is not None:
            return reason
        sample = self.table.newest(key_boat)
        assert sample is not None
        self._took_state(self._boats[key_boat], sample)
        return None

    def _took_state(self, b: _Boat, s: PeerSample) -> None:
        no_estimate = s.flags & StatusFlags.FAILSAFE and s.lat_deg == 0.0 and s.lon_deg == 0.0
        b.local = None if no_estimate else self.fleet.frame.to_ned(s.lat_deg, s.lon_deg)
        if b.local is None:
            return
        if not b.track or s.t_fleet_s - b.track[-1][0] >= TRACK_STEP_S:
            b.track.append((s.t_fleet_s, *b.local))

    def _reject(self, channel: str, reason: str) -> str:
        self.rejections[channel][reason] += 1
        return reason

    def offer_status(self, key_boat: str | None, payload: bytes | None) -> str | None:
        """A boat's status: None if taken (the newest kept), else the reason (counted)."""
        status = decode_status(payload)
        if status is None:
            return self._reject("status", "malformed")
        if status.boat not in self._boats or status.boat != key_boat:
            return self._reject("status", "wrong-boat")
        held = self._boats[status.boat].status
        if held is None or status.t_fleet_s >= held.t_fleet_s:
            self._boats[status.boat].status = status
        self.accepted["status"] += 1
        return None

    def offer_event(
        self, key_boat: str | None, payload: bytes | None, t_fleet_s: float
    ) -> str | None:
        """A boat's event: None if logged, else the reason (counted)."""
        if key_boat is None:
            return self._reject("event", "bad-key")
        event = decode_event(payload)
        if event is None:
            return self._reject("event", "malformed")
        if event.boat not in self._boats:
            return self._reject("event", "unknown-boat")
        if event.boat != key_boat:
            return self._reject("event", "wrong-boat")
        self._event_n += 1
        self._events.append(
            _Event(self._event_n, event.boat, event.t_fleet_s, t_fleet_s, event.severity,
                   event.text)
        )  # fmt: skip
        self.accepted["event"] += 1
        self._read_event(self._boats[event.boat], event.text)
        return None

    @staticmethod
    def _read_event(b: _Boat, text: str) -> None:
        """What an event says of its boat's state (the texts of docs/ground-station.md)."""
        body = text[4:] if text.startswith("USV ") else text
        head, _, rest = body.partition(":")
        if head in _MODES or body in _MODES:
            b.supervisor = head if head in _MODES else body
        elif head == "avoid":
            words = rest.split()
            if words[:2] == ["clear", "of"] and len(words) >= 3:
                b.avoiding.discard(words[2])
            elif words:
                b.avoiding.add(words[0])
        elif head == "blind":
            b.blind = rest.strip().startswith("no fleet data")
        elif body == "fleet: graph split":
            b.reported_split = True
        elif body == "fleet: graph whole":
            b.reported_split = False

    def _entry(self, of: str, ident: int) -> _AckEntry:
        key = (of, ident)
        entry = self._acks.get(key)
        if entry is None:
            entry = _AckEntry(of, ident, f"{of} {ident}")
            self._acks[key] = entry
            while len(self._acks) > ACK_ENTRIES_KEPT:
                self._acks.popitem(last=False)
        self._max_id[of] = max(self._max_id[of], ident)
        return entry

    def offer_ack(
        self, key_boat: str | None, payload: bytes | None, t_fleet_s: float
    ) -> str | None:
        """A boat's answer to a mission or a command: None if kept, else the reason (counted)."""
        if key_boat is None:
            return self._reject("ack", "bad-key")
        ack = decode_ack(payload)
        if ack is None:
            return self._reject("ack", "malformed")
        if ack.fleet_id != self.fleet.fleet_id:
            return self._reject("ack", "fleet")
        if ack.boat not in self._boats:
            return self._reject("ack", "unknown-boat")
        if ack.boat != key_boat:
            return self._reject("ack", "wrong-boat")
        if not 0 <= ack.mission_id < 2**32:
            return self._reject("ack", "malformed")
        entry = self._entry(ack.of, ack.mission_id)
        if ack.boat in entry.answers:
            return self._reject("ack", "duplicate")  # the first answer and its delay count
        entry.answers[ack.boat] = _Answer(ack.accepted, ack.reason, t_fleet_s)
        self.accepted["ack"] += 1
        if ack.of == "command" and ack.accepted and entry.what in ("pause", "stop", "return"):
            self._boats[ack.boat].operator = entry.what
        elif ack.of == "command" and ack.accepted and entry.what == "resume":
            self._boats[ack.boat].operator = None
        return None

    def offer_mission(self, payload: bytes | None, t_fleet_s: float) -> str | None:
        """A document heard on the mission key: None if kept (or a republication), else why."""
        doc = decode_mission(payload)
        if isinstance(doc, str):
            return self._reject("mission", "malformed")
        if doc.fleet_id != self.fleet.fleet_id:
            return self._reject("mission", "fleet")
        self._max_id["mission"] = max(self._max_id["mission"], doc.mission_id)
        if doc.origin not in (self.fleet.mission_master, self.fleet.base_station, self.base_id):
            return self._reject("mission", "origin")
        known = self._missions.get(doc.mission_id)
        if known is not None:
            if known.mission != doc:
                return self._reject("mission", "conflicting-id")
            self.accepted["mission-republished"] += 1
            return None
        self._keep_mission(_Heard(doc, t_fleet_s, mission_problem(self.fleet, doc), own=False))
        self.accepted["mission"] += 1
        return None

    def _keep_mission(self, heard: _Heard) -> None:
        self._missions[heard.mission.mission_id] = heard
        for old in sorted(self._missions)[:-MISSIONS_KEPT]:
            del self._missions[old]

    def sent_mission(self, m: FleetMission, t_fleet_s: float, problem: str | None = None) -> None:
        """The base published `m` at fleet time `t_fleet_s`; `problem`: the boats' reason to
        refuse it, when it was sent unchecked."""
        self._keep_mission(_Heard(m, t_fleet_s, problem, own=True))
        entry = self._entry("mission", m.mission_id)
        entry.sent_fleet_s = t_fleet_s
        self._max_id["mission"] = max(self._max_id["mission"], m.mission_id)

    def sent_command(self, c: FleetCommand, t_fleet_s: float) -> None:
        """The base published `c` at fleet time `t_fleet_s`."""
        entry = self._entry("command", c.command_id)
        entry.what, entry.sent_fleet_s = c.command, t_fleet_s

    # ----------------------------------------------------------- derived

    def next_mission_id(self, t_fleet_s: float) -> int:
        """Above every mission id seen (in documents of any origin and in the boats' answers),
        and at least the whole fleet seconds now: a boat takes only a newer id and drops an
        older one unanswered, and a restarted base has seen nothing yet, so the ids of a base
        that restarts keep increasing as long as fleet time does."""
        return _next_id(self._max_id["mission"], t_fleet_s)

    def next_command_id(self, t_fleet_s: float) -> int:
        """As `next_mission_id`, for commands (a boat ignores a command id it has passed)."""
        return _next_id(self._max_id["command"], t_fleet_s)

    def _schedule(self) -> list[tuple[float, _Heard]]:
        """(switch time, document) of every valid document that takes force, in order."""
        valid = [self._missions[k] for k in sorted(self._missions)]
        valid = [h for h in valid if h.problem is None]
        out = []
        for k, h in enumerate(valid):
            switch = max(h.mission.valid_from_fleet_s, h.heard_fleet_s)
            if k + 1 < len(valid) and valid[k + 1].heard_fleet_s <= switch:
                continue  # a newer one replaced it before it took force
            out.append((switch, h))
        return out

    def mission_in_force(self, t_fleet_s: float) -> FleetMission | None:
        """The newest document in force at `t_fleet_s`; None: the fleet file's path."""
        current = [h for switch, h in self._schedule() if switch <= t_fleet_s]
        return current[-1].mission if current else None

    def mission_pending(self, t_fleet_s: float) -> FleetMission | None:
        """A valid document that has not taken force yet at `t_fleet_s`."""
        later = [h for switch, h in self._schedule() if switch > t_fleet_s]
        return later[-1].mission if later else None

    def own_current_mission(self) -> FleetMission | None:
        """The base's own document while it is the newest valid one (the base republishes it)."""
        valid = [h for h in self._missions.values() if h.problem is None]
        newest = max(valid, key=lambda h: h.mission.mission_id, default=None)
        return newest.mission if newest is not None and newest.own else None

    @property
    def geometry_version(self) -> int:
        return self._geometry_version

    def _reference(self, m: FleetMission | None) -> Path | None:
        if m is not None:
            return build_path(m.reference_spec(self.fleet.frame))
        return None if self.fleet.reference is None else build_path(self.fleet.reference)

    def _paths_geometry(self, reference: Path | None) -> dict[str, Any] | None:
        if reference is None:
            return None
        return {
            "reference": path_points(reference),
            "offset_paths": {
                b: path_points(slot_path(reference, s.lateral_m))
                for b, s in self.fleet.slots.items()
            },
        }

    def _update_geometry(self, t_fleet_s: float) -> None:
        in_force, pending = self.mission_in_force(t_fleet_s), self.mission_pending(t_fleet_s)
        key = (
            None if in_force is None else in_force.mission_id,
            None if pending is None else pending.mission_id,
        )
        if key == self._geometry_key:
            return
        self._geometry_key = key
        self._geometry_version += 1
        reference = self._reference(in_force)
        self._paths = {}
        if reference is not None:
            self._paths["reference"] = reference
            for b, s in self.fleet.slots.items():
                self._paths[b] = slot_path(reference, s.lateral_m)
        self._geometry = {
            **(self._paths_geometry(reference) or {"reference": None, "offset_paths": {}}),
            "mission_id": key[0],
            "pending": None
            if pending is None
            else {"mission_id": key[1], **(self._paths_geometry(self._reference(pending)) or {})},
            "fence": self._fence,
        }

    def _fence_geometry(self) -> dict[str, Any] | None:
        area = self.fleet.area
        if area is None:
            return None

        def zones(zs: Iterable[Polygon | Circle]) -> list[dict[str, Any]]:
            out: list[dict[str, Any]] = []
            for z in zs:
                if isinstance(z, Polygon):
                    pts = [[round(float(x), 2), round(float(y), 2)] for x, y in z.vertices]
                    out.append({"kind": "polygon", "points": pts})
                else:
                    out.append({"kind": "circle", "center": [round(z.cx, 2), round(z.cy, 2)],
                                "radius_m": z.r})  # fmt: skip
            return out

        return {
            "margin_m": self.fleet.fence_margin_m,
            "inclusions": zones(area.inclusions),
            "exclusions": zones(area.exclusions),
        }

    def _usable(self, boat: str, t_fleet_s: float) -> PeerSample | None:
        """The boat's sample if it counts in the law as a neighbour sees it (docs/fleet.md, "Who
        counts"): fresh, token not gone, neither failsafe nor finished."""
        s = self._fresh(boat, t_fleet_s)
        if s is None or s.flags & (StatusFlags.FAILSAFE | StatusFlags.PATH_COMPLETE):
            return None
        return s

    def _fresh(self, boat: str, t_fleet_s: float) -> PeerSample | None:
        s = self.table.newest(boat)
        if s is None or t_fleet_s - s.t_fleet_s > self.fleet.stale_after_s:
            return None
        if self._boats[boat].alive is False:
            return None
        return s

    def _xi_now(self, boat: str, s: PeerSample, t_fleet_s: float) -> float:
        """xi = s - a, s extrapolated to now with its rate (at most max_extrapolation_s)."""
        dt = min(max(t_fleet_s - s.t_fleet_s, 0.0), self.fleet.max_extrapolation_s)
        return s.s_m + s.s_dot_mps * dt - self.fleet.slots[boat].along_m

    def _cross_track(self, boat: str, s: PeerSample, b: _Boat) -> float | None:
        path = self._paths.get(boat) or self._paths.get("reference")
        if path is None or b.local is None:
            return None
        key = (s.boot_epoch, s.seq, self._geometry_version)
        if b.cross_track_cache is not None and b.cross_track_cache[0] == key:
            return b.cross_track_cache[1]
        x, y = b.local
        _, y_e = errors(path.frame(path.nearest(x, y)), x, y)
        value = y_e if math.isfinite(y_e) else None
        b.cross_track_cache = (key, value)
        return value

    def _graph(self, t_fleet_s: float) -> dict[str, Any]:
        """The communication graph, which boats look live from here (fresh sample, token not
        gone: the boats' own split rule) and whether the live part still has a spanning tree."""
        listens = self.fleet.listens
        pairs: dict[tuple[str, str], bool] = {}
        order = {b: k for k, b in enumerate(self.fleet.boats)}
        for j, heard in listens.items():
            for i in heard:
                a, b = sorted((i, j), key=order.__getitem__)
                if (a, b) in pairs:
                    pairs[(a, b)] = True  # both ways
                else:
                    pairs[(a, b)] = False
        edges = []
        for (a, b), both in pairs.items():
            direction = (
                "both" if both else (f"{a}->{b}" if a in listens.get(b, ()) else f"{b}->{a}")
            )
            edges.append({"a": a, "b": b, "dir": direction})
        live = frozenset(b for b in self.fleet.boats if self._fresh(b, t_fleet_s) is not None)
        split = bool(listens) and not has_spanning_tree(listens, live)
        return {
            "edges": edges,
            "live": [b for b in self.fleet.boats if b in live],
            "split": split,
            "pieces": self._pieces(live),
            "reported_split": [b for b in self.fleet.boats if self._boats[b].reported_split],
        }

    def _pieces(self, live: frozenset[str]) -> list[list[str]]:
        """The live part of the graph in its connected pieces, each in the fleet file's order."""
        listens = {b: heard & live for b, heard in self.fleet.listens.items() if b in live}
        order = [b for b in self.fleet.boats if b in live]
        pieces = [[b for b in order if b in p] for p in graph_pieces(listens)]
        return sorted(pieces, key=lambda p: order.index(p[0]))

    def _state(self, b: _Boat, s: PeerSample, fresh: bool) -> str:
        """One word for the table, worst first."""
        flags = StatusFlags(s.flags)
        if not fresh:
            return "stale"
        if flags & StatusFlags.FAILSAFE:
            sup = b.supervisor
            return sup if sup is not None and sup in _FAILSAFE_MODES | {"starting"} else "failsafe"
        if b.operator == "stop":
            return "stopped"
        if b.operator == "pause":
            return "paused"
        if flags & StatusFlags.FENCE_HOLD:
            return "fence hold"
        if b.operator == "return":
            return "returning"
        if flags & StatusFlags.PATH_COMPLETE:
            return "path complete"
        if flags & StatusFlags.ENGAGED:
            return "avoiding" if b.avoiding else "active"
        return "idle"

    def _boat_row(
        self, boat: str, t_fleet_s: float, xi_usable: Mapping[str, float]
    ) -> dict[str, Any]:
        b = self._boats[boat]
        s = self.table.newest(boat)
        slot = self.fleet.slots.get(boat)
        heard = self.fleet.listens.get(boat, frozenset())
        row: dict[str, Any] = {
            "id": boat,
            "alive": b.alive,
            "supervisor": b.supervisor,
            "avoiding": sorted(b.avoiding),
            "blind": b.blind,
            "reported_split": b.reported_split,
            "operator": b.operator,
            "status": None
            if b.status is None
            else {
                "state": b.status.state,
                "reason": b.status.reason,
                "fix_age_s": _r(b.status.fix_age_s, 2),
                "fc_mode": b.status.fc_mode,
                "fc_armed": b.status.fc_armed,
                "fc_alive": b.status.fc_alive,
                "age_s": _r(t_fleet_s - b.status.t_fleet_s, 2),
            },
            "slot": None
            if slot is None
            else {"along_m": slot.along_m, "lateral_m": slot.lateral_m},
            "neighbours": [
                {"id": n, "live": n in xi_usable} for n in self.fleet.boats if n in heard
            ],
            "track": [
                [round(x, 1), round(y, 1)] for t, x, y in b.track if t_fleet_s - t <= TRACK_WINDOW_S
            ],
        }
        if s is None:
            row.update(has_sample=False, state="no data", age_s=None)
            return row
        fresh = self._fresh(boat, t_fleet_s) is not None
        flags = StatusFlags(s.flags)
        error_m = None  # none without a usable neighbour (the boat runs u_c = u_d)
        if boat in xi_usable:
            terms = [xi_usable[boat] - xi_usable[n] for n in heard if n in xi_usable]
            error_m = sum(terms) if terms else None
        row.update(
            has_sample=True,
            state=self._state(b, s, fresh),
            age_s=_r(t_fleet_s - s.t_fleet_s, 3),
            t_fleet_s=s.t_fleet_s,
            epoch=f"{s.boot_epoch:016x}",
            seq=s.seq,
            flags={
                "engaged": bool(flags & StatusFlags.ENGAGED),
                "failsafe": bool(flags & StatusFlags.FAILSAFE),
                "fence_hold": bool(flags & StatusFlags.FENCE_HOLD),
                "fallback": bool(flags & StatusFlags.FALLBACK),
                "path_complete": bool(flags & StatusFlags.PATH_COMPLETE),
            },
            x_m=None if b.local is None else round(b.local[0], 2),
            y_m=None if b.local is None else round(b.local[1], 2),
            lat_deg=None if b.local is None else round(s.lat_deg, 7),
            lon_deg=None if b.local is None else round(s.lon_deg, 7),
            heading_deg=round(math.degrees(s.heading_rad) % 360.0, 1),
            speed_mps=round(s.speed_mps, 2),
            s_m=round(s.s_m, 2),
            s_dot_mps=round(s.s_dot_mps, 2),
            cross_track_m=_r(self._cross_track(boat, s, b)),
            formation_error_m=_r(error_m),
        )
        return row

    def _slot_targets(self, xi_usable: Mapping[str, float]) -> dict[str, Any]:
        """Each slot's place now: on its offset path at the usable boats' mean xi plus its
        along-track offset (where the formation would put it)."""
        reference = self._paths.get("reference")
        out: dict[str, Any] = {}
        xi_mean = sum(xi_usable.values()) / len(xi_usable) if xi_usable else None
        for boat, slot in self.fleet.slots.items():
            target = None
            if reference is not None and xi_mean is not None:
                f = slot_path(reference, slot.lateral_m).frame(
                    _w_at_arc(reference, xi_mean + slot.along_m)
                )
                target = [round(f.x_m, 2), round(f.y_m, 2)]
            out[boat] = {"along_m": slot.along_m, "lateral_m": slot.lateral_m, "target": target}
        return out

    def _mission_json(self, h: _Heard | None, t_fleet_s: float) -> dict[str, Any] | None:
        if h is None:
            return None
        m = h.mission
        return {
            "id": m.mission_id,
            "origin": m.origin,
            "valid_from": m.valid_from_fleet_s,
            "waypoints": [list(p) for p in m.waypoints],
            "kind": m.kind,
            "turn_radius_m": m.turn_radius_m,
            "speed_mps": m.speed_mps,
            "heard_fleet_s": h.heard_fleet_s,
            "problem": h.problem,
            "own": h.own,
            "in_force": self.mission_in_force(t_fleet_s) == m,
        }

    def acks(self) -> dict[str, dict[str, Any]]:
        """Every kept mission and command with each boat's answer, newest first, keyed
        "mission 12" or "command 3"."""
        out = {}
        for entry in reversed(self._acks.values()):
            answers = {}
            for boat in self.fleet.boats:
                a = entry.answers.get(boat)
                if a is None:
                    continue
                delay = None if entry.sent_fleet_s is None else a.rx_fleet_s - entry.sent_fleet_s
                answers[boat] = {"accepted": a.accepted, "reason": a.reason,
                                 "rx_fleet_s": a.rx_fleet_s, "delay_s": _r(delay, 3)}  # fmt: skip
            out[f"{entry.of} {entry.ident}"] = {
                "of": entry.of, "id": entry.ident, "what": entry.what,
                "sent_fleet_s": entry.sent_fleet_s, "answers": answers,
            }  # fmt: skip
        return out

    def events(self, after: int = 0) -> list[dict[str, Any]]:
        """Logged events numbered above `after`, oldest first."""
        return [
            {"n": e.n, "boat": e.boat, "t_fleet_s": e.t_fleet_s, "rx_fleet_s": e.rx_fleet_s,
             "severity": e.severity, "severity_name": SEVERITY_NAMES[e.severity], "text": e.text}
            for e in self._events if e.n > after
        ]  # fmt: skip

    def snapshot(
        self, t_fleet_s: float, geometry: bool = True, events_after: int = 0
    ) -> dict[str, Any]:
        """The whole picture at fleet time `t_fleet_s`, JSON-able (docs/base-station.md).

        `geometry` False leaves out the paths and fence (unchanged while `geometry_version` is);
        `events_after` leaves out the events numbered up to it."""
        self._update_geometry(t_fleet_s)
        usable: dict[str, float] = {}
        if self.fleet.slots:
            for boat in self.fleet.boats:
                s = self._usable(boat, t_fleet_s)
                if s is not None:
                    usable[boat] = self._xi_now(boat, s, t_fleet_s)
        in_force, pending = self.mission_in_force(t_fleet_s), self.mission_pending(t_fleet_s)
        by_id = {h.mission.mission_id: h for h in self._missions.values()}
        f = self.fleet
        speed = (
            f.speed_mps if in_force is None or in_force.speed_mps is None else in_force.speed_mps
        )
        snap: dict[str, Any] = {
            "v": 1,
            "t_fleet_s": t_fleet_s,
            "fleet": {
                "id": f.fleet_id,
                "base_id": self.base_id,
                "boats": list(f.boats),
                "formation": bool(f.slots),
                "mission_master": f.mission_master,
                "base_station": f.base_station,
                "mission_lead_s": f.mission_lead_s,
                "stale_after_s": f.stale_after_s,
                "datum": {"lat0_deg": f.frame.datum.lat0_deg, "lon0_deg": f.frame.datum.lon0_deg},
                "tiles_url": self.tiles_url,
                "path_kind": f.path_kind,
                "turn_radius_m": f.turn_radius_m,
                "speed_mps": f.speed_mps,
            },
            "speed_ref_mps": speed,
            "geometry_version": self._geometry_version,
            "boats": [self._boat_row(b, t_fleet_s, usable) for b in f.boats],
            "graph": self._graph(t_fleet_s),
            "slots": self._slot_targets(usable),
            "along_track_spread_m": _r(max(usable.values()) - min(usable.values()))
            if len(usable) > 1
            else None,
            "events": self.events(events_after),
            "acks": self.acks(),
            "mission": {
                "in_force": self._mission_json(
                    None if in_force is None else by_id.get(in_force.mission_id), t_fleet_s
                ),
                "pending": self._mission_json(
                    None if pending is None else by_id.get(pending.mission_id), t_fleet_s
                ),
                "recent": [
                    self._mission_json(by_id[k], t_fleet_s) for k in sorted(by_id, reverse=True)
                ],
                "next_id": self.next_mission_id(t_fleet_s),
            },
            "counters": {
                "accepted": {"state": self.table.accepted, **self.accepted},
                "rejected": {
                    "state": dict(self.table.rejections),
                    **{k: dict(v) for k, v in self.rejections.items()},
                },
            },
        }
        if geometry:
            snap["geometry"] = self._geometry
        return snap
