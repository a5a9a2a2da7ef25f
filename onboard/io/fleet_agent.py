"""The fleet link's shell: one zenoh link, drained and fed once per control tick."""

from __future__ import annotations

from onboard.core.coordinator import Coordinator
from onboard.core.estimate import NavState
from onboard.core.peer_codec import StatusFlags
from onboard.io.peers import FleetLink


class FleetAgent:
    """The shell: one zenoh link, drained and fed once per control tick."""

    def __init__(self, coordinator: Coordinator, link: FleetLink) -> None:
        self.coordinator = coordinator
        self.link = link

    def receive(self, t_fleet_s: float) -> None:
        self.link.drain(t_fleet_s)

    def send(self, t_fleet_s: float, nav: NavState | None, flags: StatusFlags) -> None:
        if self.link.publish_due(t_fleet_s):
            self.link.publish(self.coordinator.sample(t_fleet_s, nav, flags))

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
