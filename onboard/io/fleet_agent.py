"""The fleet's shell: the coordinator (pure) with the zenoh link the loop drains and feeds.

It also says who this boat is linked to. Zenoh's `open()` returns whether or not any peer took
the session (a refused certificate, an unreachable radio), so the agent reports the links as
they come and go, with each peer's certificate name, and warns when `NO_LINK_WARN_S` wall seconds
after opening, or later at any time, no link is up (docs/transport-security.md).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING

from onboard.core.coordinator import Coordinator
from onboard.core.peer_table import PeerInbox
from onboard.core.stats import median_p99
from onboard.core.tick import SEVERITY_NOTICE, SEVERITY_WARNING
from onboard.io.peers import FleetLink, LinkEvent
from onboard.io.zenoh_config import FleetAccess, TlsFiles, TransportSecurity

if TYPE_CHECKING:
    from onboard.app.keys import ResolvedSecurity

log = logging.getLogger(__name__)

# Wall seconds after opening without any link before the boat says it reaches nobody: the
# first TLS link on loopback takes about 0.5 s.
NO_LINK_WARN_S = 5.0


def transport_security(
    fleet_id: str,
    nodes: Mapping[str, str],
    ca_cert: str,
    tls_cert: str,
    tls_key: str,
    mission_master: str | None,
) -> TransportSecurity:
    """Mutual TLS with this node's certificate and the access control for the fleet's nodes
    (`nodes`: id -> role, "boat" or "base", from the keyring): a base station may put the
    mission and commands, the mission master the mission."""
    bases = tuple(sorted(n for n, role in nodes.items() if role == "base"))
    masters = (*([mission_master] if mission_master is not None else []), *bases)
    access = FleetAccess(fleet_id, tuple(sorted(nodes)), masters, bases)
    return TransportSecurity(TlsFiles(ca_cert, tls_cert, tls_key), access)


def transport_for(
    security: ResolvedSecurity, fleet_id: str, mission_master: str | None
) -> TransportSecurity | None:
    """The transport a fleet file's security asks for: None (plain TCP) when it says
    `insecure: true`, else mutual TLS with the node's installed keys and the access control for
    every node of its keyring."""
    keys = security.keys
    if security.insecure or keys is None:
        return None
    nodes = {node: entry.role for node, entry in keys.keyring.nodes.items()}
    return transport_security(
        fleet_id, nodes, str(keys.ca_cert), str(keys.tls_cert), str(keys.tls_key), mission_master
    )


class FleetAgent:
    """The coordinator and its zenoh link; the loop takes payloads and publishes samples."""

    def __init__(
        self,
        coordinator: Coordinator,
        link: FleetLink,
        wall_clock_s: Callable[[], float] = time.monotonic,
    ) -> None:
        self.coordinator = coordinator
        self.link = link
        self._wall_clock_s = wall_clock_s
        self._opened_wall_s = wall_clock_s()
        # (zid, remote locator) -> the link: a peer may briefly have two (both dialled).
        self._up: dict[tuple[str, str], LinkEvent] = {}
        self._ever_linked = False
        self._said_alone = False
        # (severity, text) for the ground station: the shell sends them as STATUSTEXT.
        self._texts: list[tuple[int, str]] = []

    def take(self, t_fleet_s: float) -> PeerInbox:
        """The link's payloads for this tick (`FleetLink.take`), after noting its links."""
        self.note_links()
        return self.link.take(t_fleet_s)

    def note_links(self) -> None:
        """Log each link up and down, with the peer's certificate name, and say once (log and
        `take_texts`) when no link is up NO_LINK_WARN_S after opening, or when the last one
        goes, and again when a link comes back after that."""
        counters = self.link.counters
        for event in self.link.take_link_events():
            name = event.cert_name or "no certificate"
            if event.up:
                self._up[(event.zid, event.remote)] = event
                self._ever_linked = True
                if self._said_alone:
                    self._texts.append((SEVERITY_NOTICE, f"USV fleet: linked again ({name})"))
                self._said_alone = False
                counters["linked"] += 1
                log.info("fleet: link up to %s (%s, %s)", event.zid[:8], name, event.remote)
            elif self._up.pop((event.zid, event.remote), None) is not None:
                counters["unlinked"] += 1
                log.info("fleet: link down to %s (%s)", event.zid[:8], name)
        waited_s = self._wall_clock_s() - self._opened_wall_s
        if self._up or self._said_alone:
            return
        if self._ever_linked:
            log.warning("fleet: no link to any peer (every link went down)")
            self._texts.append((SEVERITY_WARNING, "USV fleet: no link to any peer"))
        elif waited_s >= NO_LINK_WARN_S:
            counters["no-link-after-open"] += 1
            log.warning(
                "fleet: no link to any peer %.0f s after opening (peers down, out of reach, "
                "or refusing our certificate: see docs/transport-security.md)",
                waited_s,
            )
            self._texts.append((SEVERITY_WARNING, "USV fleet: no link to any peer (certs?)"))
        else:
            return
        self._said_alone = True

    def take_texts(self) -> list[tuple[int, str]]:
        """What `note_links` has to say to the ground station since the last call."""
        out, self._texts = self._texts, []
        return out

    def linked_names(self) -> list[str]:
        """The certificate names (or zids on plain TCP) of the peers linked right now."""
        return sorted({e.cert_name or e.zid[:8] for e in self._up.values()})

    def counters(self) -> dict[str, float]:
        table = self.coordinator.table
        ages = median_p99(1e3 * a for a in self.coordinator.peer_ages_s)
        age_stats = (
            {"peer_age_ms_median": ages[0], "peer_age_ms_p99": ages[1]} if ages is not None else {}
        )
        return {
            **age_stats,
            "accepted": table.accepted,
            "fallbacks": self.coordinator.fallbacks,
            **{f"rejected_{k}": v for k, v in sorted(table.rejections.items())},
            **{f"link_{k}": v for k, v in sorted(self.link.counters.items())},
        }

    def close(self) -> None:
        self.link.close()
