"""A scenario's `base:` section: `usv-base` beside the rig and the operator's actions on it, in
simulated time, performed through the same HTTP API the page uses (docs/base-station.md).

    base:
      id: base                      # the base station's id (the fleet file's base_station)
      actions:
        - {at_s: 300, label: dogleg, mission: {frame: local, waypoints: [[x, y], ...],
                                              speed_mps: 4.0, turn_radius_m: 200}}
        - {at_s: 400, label: bad, mission: {...}, validate: false}   # sent even if invalid
        - {at_s: 700, label: pause, command: pause}
      process_faults: [{at_s: 500, action: kill}, {at_s: 520, action: restart}]
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

from onboard.core.schema import num


@dataclass(frozen=True)
class BaseAction:
    """One operator action: a mission pushed (POST /api/mission) or a command (POST
    /api/command) at a simulated time."""

    at_s: float = num(min=0.0, unit="s")
    label: str = ""
    mission: dict[str, Any] | None = None
    command: Literal["pause", "resume", "stop", "return"] | None = None
    validate: bool = True  # false: send a mission the base would refuse, for the boats to judge

    def __post_init__(self) -> None:
        if (self.mission is None) == (self.command is None):
            raise ValueError("give exactly one of mission or command")


@dataclass(frozen=True)
class BaseFault:
    at_s: float = num(min=0.0, unit="s")
    action: Literal["kill", "restart"] = "kill"


@dataclass(frozen=True)
class BaseSpec:
    id: str = "base"
    actions: tuple[BaseAction, ...] = ()
    process_faults: tuple[BaseFault, ...] = ()
    # How long after an action the rig waits for every boat's answer (simulated s).
    ack_window_s: float = num(default=10.0, gt=0.0, max=120.0, unit="s")
    tiles_url: str = ""  # usv-base --tiles: an optional map-tile URL template for the page
    labels: tuple[str, ...] = field(default=(), init=False)

    def __post_init__(self) -> None:
        labels = tuple(a.label or f"action{i}" for i, a in enumerate(self.actions))
        if len(set(labels)) != len(labels):
            raise ValueError("actions: labels must differ")
        object.__setattr__(self, "labels", labels)
