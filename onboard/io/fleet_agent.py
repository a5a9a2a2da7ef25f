"""The fleet's shell: the coordinator (pure) with the zenoh link the loop drains and feeds."""

from __future__ import annotations

from onboard.core.coordinator import Coordinator
from onboard.io.peers import FleetLink


class FleetAgent:
    """The coordinator and its zenoh link; the loop takes payloads and publishes samples."""

    def __init__(self, coordinator: Coordinator, link: FleetLink) -> None:
        self.coordinator = coordinator
        self.link = link

    def counters(self) -> dict[str, float]:
        table = self.coordinator.table
        ages = sorted(self.coordinator.peer_ages_s)
        age_stats = (
            {
                "peer_age_ms_median": 1e3 * ages[len(ages) // 2],
                "peer_age_ms_p99": 1e3 * ages[min(len(ages) - 1, int(0.99 * len(ages)))],
            }
            if ages
            else {}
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
