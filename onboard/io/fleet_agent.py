"""The fleet's shell: the coordinator (pure) with the zenoh link the loop drains and feeds."""

from __future__ import annotations

from onboard.core.coordinator import Coordinator
from onboard.core.stats import median_p99
from onboard.io.peers import FleetLink


class FleetAgent:
    """The coordinator and its zenoh link; the loop takes payloads and publishes samples."""

    def __init__(self, coordinator: Coordinator, link: FleetLink) -> None:
        self.coordinator = coordinator
        self.link = link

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
