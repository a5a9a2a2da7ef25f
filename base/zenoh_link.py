"""The base station's Zenoh adapter (docs/base-station.md, docs/design.md §4).

As `onboard.io.peers.FleetLink`: Zenoh's callbacks only copy (key, bytes) into bounded queues
(the oldest dropped and counted as "queue-overflow"); the web server's loop takes them
(`take()`) and feeds them to the pure `base.fleet_view.FleetView`, so all state lives on one
thread.

Keys (`prefix` = `--key-prefix`, default "usv"); the base listens to

    {prefix}/{fleet}/*/state         the boats' state samples (onboard.core.peer_codec)
    {prefix}/{fleet}/*/event         the boats' STATUSTEXT-level events (fleet_mission.FleetEvent)
    {prefix}/{fleet}/*/mission-ack   the boats' answers to missions and commands
    {prefix}/{fleet}/mission         mission documents (the mission master's; others' bases')
    {prefix}/{fleet}/*/alive         liveliness tokens, with history

and publishes mission documents on `{prefix}/{fleet}/mission` and fleet commands on
`{prefix}/{fleet}/command`. It holds no liveliness token: it is not a boat, and a boat's peer
table would count its token as an unknown one.

Transport: plain TCP on an insecure fleet; on a secure one mutual TLS with the fleet CA and the
fleet's access control, exactly as a boat's session (`onboard.io.zenoh_config.zenoh_settings`,
docs/transport-security.md): the base's certificate (role "base" in the keyring) is what lets it
put the mission and commands, and every endpoint must be `tls/`. Zenoh's own warnings go to
stderr then, as on a boat: a refused handshake leaves no other trace.

Wall time: on the rig, Zenoh's lease and reconnect period are divided by the rig's speed factor
with the boats' floors (`onboard.io.peers.scaled_timing`), so the base's session lives by the
same rule as the boats'.

Close the link on every exit path: a process whose session still has a callback subscriber hangs
at exit. An atexit hook closes it as a last resort.
"""

from __future__ import annotations

import atexit
import collections
import threading
from typing import TYPE_CHECKING, Any

from base.fleet_view import BaseInbox
from onboard.core.fleet_mission import ENVELOPE_OVERHEAD_BYTES, MAX_DOCUMENT_BYTES
from onboard.core.peer_codec import MAX_PAYLOAD_BYTES, is_valid_id
from onboard.io.peers import (
    alive_key,
    build_zenoh_config,
    close_session,
    command_key,
    enable_zenoh_warnings,
    event_key,
    mission_ack_key,
    mission_key,
    mission_request_key,
    scaled_timing,
    state_key,
    status_key,
)
from onboard.io.zenoh_config import TransportSecurity, ZenohConfig, zenoh_settings

if TYPE_CHECKING:
    import zenoh

__all__ = ["ZenohBaseLink"]

MAX_EVENT_BYTES = 1024  # decode_event's and decode_ack's limit
MAX_ACK_BYTES = 1024


def _copy(sample: zenoh.Sample, limit: int) -> bytes | None:
    """The payload's bytes, or None (not copied) when it is above `limit`."""
    payload = sample.payload
    return payload.to_bytes() if len(payload) <= limit else None


class ZenohBaseLink:
    """The base station's Zenoh session: the fleet's traffic into queues, documents out."""

    QUEUE_LEN = 1024

    def __init__(
        self,
        cfg: ZenohConfig,
        fleet_id: str,
        wall_time_scale: float = 1.0,
        queue_len: int = QUEUE_LEN,
        security: TransportSecurity | None = None,
    ) -> None:
        """`security`: mutual TLS and the fleet's access control (`transport_for`); None runs
        plain TCP (a fleet file's `insecure: true`). A ValueError names what cannot be used:
        a plain endpoint or multicast scouting on a secure fleet is refused here, before any
        session, as a boat refuses it."""
        if not is_valid_id(fleet_id):
            raise ValueError(f"fleet_id: not a valid id ({fleet_id!r})")
        if queue_len < 1:
            raise ValueError(f"queue_len: must be >= 1 (got {queue_len})")
        self.lease_s, self.connect_retry_s = scaled_timing(cfg, wall_time_scale)
        zenoh_settings(cfg, 1000, 200, security)  # checked only: open() builds the real one
        self.cfg = cfg
        self.security = security
        self.fleet_id = fleet_id
        self.wall_time_scale = wall_time_scale
        prefix = cfg.key_prefix
        self.mission_key = mission_key(prefix, fleet_id)
        self.command_key = command_key(prefix, fleet_id)
        self._head = f"{prefix}/{fleet_id}/"
        self.counters: collections.Counter[str] = collections.Counter()
        # Written by Zenoh's threads (deque.append is atomic), read by the loop thread only.
        self._rx_states: collections.deque[tuple[str, bytes | None]] = collections.deque(
            maxlen=queue_len
        )
        self._rx_events: collections.deque[tuple[str, bytes | None]] = collections.deque(
            maxlen=queue_len
        )
        self._rx_acks: collections.deque[tuple[str, bytes | None]] = collections.deque(
            maxlen=queue_len
        )
        self._rx_missions: collections.deque[bytes | None] = collections.deque(maxlen=64)
        self._rx_requests = 0  # boats that asked for the current mission
        self._rx_statuses: collections.deque[tuple[str, bytes | None]] = collections.deque(
            maxlen=queue_len
        )
        self._rx_alive: collections.deque[tuple[str, bool]] = collections.deque(maxlen=queue_len)
        self._overflow_lock = threading.Lock()
        self._overflow = 0
        self._session: zenoh.Session | None = None
        self._entities: list[Any] = []  # undeclared when collected: keep every one
        self._mission_pub: zenoh.Publisher | None = None
        self._command_pub: zenoh.Publisher | None = None
        self._opened = False

    # ----------------------------------------------------------- lifecycle

    def open(self) -> None:
        """Open the session, declare the subscribers and the two publishers."""
        import zenoh

        if self._opened:
            raise RuntimeError("ZenohBaseLink.open: already opened (a link opens once)")
        self._opened = True
        if self.security is not None:
            enable_zenoh_warnings()
        session = zenoh.open(build_zenoh_config(self.cfg, self.wall_time_scale, self.security))
        self._session = session
        atexit.register(self.close)
        try:
            prefix, fleet = self.cfg.key_prefix, self.fleet_id
            remote = zenoh.Locality.REMOTE
            for key, callback in (
                (state_key(prefix, fleet, "*"), self._on_state),
                (event_key(prefix, fleet, "*"), self._on_event),
                (mission_ack_key(prefix, fleet, "*"), self._on_ack),
                # Our own documents are recorded when sent, not looped back.
                (self.mission_key, self._on_mission),
                (mission_request_key(prefix, fleet), self._on_mission_request),
                (status_key(prefix, fleet, "*"), self._on_status),
            ):
                self._entities.append(
                    session.declare_subscriber(key, callback, allowed_origin=remote)
                )
            self._entities.append(
                session.liveliness().declare_subscriber(
                    alive_key(prefix, fleet, "*"), self._on_alive, history=True
                )
            )
            self._mission_pub = session.declare_publisher(self.mission_key, express=True)
            self._command_pub = session.declare_publisher(self.command_key, express=True)
            self._entities += [self._mission_pub, self._command_pub]
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Close the session (idempotent); callbacks stop."""
        session, self._session = self._session, None
        self._mission_pub = self._command_pub = None
        entities, self._entities = self._entities, []
        if session is None:
            return
        atexit.unregister(self.close)
        close_session(session, entities, self.counters)

    def __enter__(self) -> ZenohBaseLink:
        self.open()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        return self._session is not None

    # ----------------------------------------------------------- Zenoh's threads

    def _push(self, queue: collections.deque[Any], item: Any) -> None:
        if len(queue) == queue.maxlen:
            with self._overflow_lock:  # held for an increment only: never blocks Zenoh
                self._overflow += 1
        queue.append(item)

    def _on_state(self, sample: zenoh.Sample) -> None:
        self._push(self._rx_states, (str(sample.key_expr), _copy(sample, MAX_PAYLOAD_BYTES)))

    def _on_event(self, sample: zenoh.Sample) -> None:
        self._push(self._rx_events, (str(sample.key_expr), _copy(sample, MAX_EVENT_BYTES)))

    def _on_ack(self, sample: zenoh.Sample) -> None:
        self._push(self._rx_acks, (str(sample.key_expr), _copy(sample, MAX_ACK_BYTES)))

    def _on_status(self, sample: zenoh.Sample) -> None:
        self._push(self._rx_statuses, (str(sample.key_expr), _copy(sample, 1024)))

    def _on_mission_request(self, sample: zenoh.Sample) -> None:
        with self._overflow_lock:
            self._rx_requests += 1

    def _on_mission(self, sample: zenoh.Sample) -> None:
        # A signed document is its envelope's few bytes longer (docs/security.md).
        self._push(self._rx_missions, _copy(sample, MAX_DOCUMENT_BYTES + ENVELOPE_OVERHEAD_BYTES))

    def _on_alive(self, sample: zenoh.Sample) -> None:
        import zenoh

        self._push(self._rx_alive, (str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

    # ----------------------------------------------------------- the loop thread

    def boat_of(self, key: str, suffix: str) -> str | None:
        """The boat chunk of `{prefix}/{fleet}/{boat}{suffix}`, or None if it does not parse."""
        if not (key.startswith(self._head) and key.endswith(suffix)):
            return None
        boat = key[len(self._head) : len(key) - len(suffix)]
        return boat if is_valid_id(boat) else None

    def _keyed(
        self, queue: collections.deque[tuple[str, bytes | None]], suffix: str, what: str
    ) -> tuple[tuple[str | None, bytes | None], ...]:
        out = []
        for _ in range(len(queue)):
            key, payload = queue.popleft()
            out.append((self.boat_of(key, suffix), payload))
        self.counters[f"rx-{what}"] += len(out)
        return tuple(out)

    def take(self) -> BaseInbox:
        """Everything queued since the last call, keys parsed, for the view to validate."""
        alive = []
        for _ in range(len(self._rx_alive)):
            key, up = self._rx_alive.popleft()
            boat = self.boat_of(key, "/alive")
            if boat is None:
                self.counters["alive-ignored"] += 1
            else:
                alive.append((boat, up))
        states = self._keyed(self._rx_states, "/state", "state")
        events = self._keyed(self._rx_events, "/event", "event")
        acks = self._keyed(self._rx_acks, "/mission-ack", "ack")
        statuses = self._keyed(self._rx_statuses, "/status", "status")
        missions = tuple(self._rx_missions.popleft() for _ in range(len(self._rx_missions)))
        self.counters["rx-mission"] += len(missions)
        with self._overflow_lock:
            overflow, self._overflow = self._overflow, 0
            requests, self._rx_requests = self._rx_requests, 0
        if overflow:
            self.counters["queue-overflow"] += overflow
        return BaseInbox(states, events, acks, missions, tuple(alive), requests, statuses)

    def _put(self, publisher: zenoh.Publisher | None, payload: bytes, what: str) -> bool:
        if publisher is None:
            raise RuntimeError(f"ZenohBaseLink.publish_{what}: not open")
        try:
            publisher.put(payload)
        except Exception:
            self.counters[f"publish-{what}-error"] += 1
            return False
        self.counters[f"published-{what}"] += 1
        return True

    def publish_mission(self, payload: bytes) -> bool:
        """A mission document (onboard.core.fleet_mission.encode_mission); False on a Zenoh
        error (counted)."""
        return self._put(self._mission_pub, payload, "mission")

    def publish_command(self, payload: bytes) -> bool:
        """A fleet command (onboard.core.fleet_mission.encode_command)."""
        return self._put(self._command_pub, payload, "command")

    def peers_connected(self) -> int:
        """Zenoh nodes (peers and routers) this session has a transport to right now."""
        if self._session is None:
            return 0
        info = self._session.info
        return len(info.peers_zid()) + len(info.routers_zid())
