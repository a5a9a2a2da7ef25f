"""A mission or fence from the flight controller, validated as a ship file's would be
(docs/ground-station.md, "Missions from the flight controller").

Pure: items in (as :mod:`onboard.core.fc_mission` reads them), a plan the tick can switch to out,
or a :class:`PlanRefusedError` with the one-line reason the operator is told. The rules are the ship
file's: the same waypoint rules (`PathConfig`, `PathSpec`), the same fence rules (`build_area`),
the boat's own path inside the fence (`fence.path_outside`), and, for a new fence, the boat
inside it now.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

from onboard.core.fc_mission import (
    FcMission,
    MissionItem,
    fence_from_items,
    mission_from_items,
    one_line,
)
from onboard.core.fence import AllowedArea, FenceConfig, FenceError, build_area, path_leaves_area
from onboard.core.geo import LocalFrame
from onboard.core.path import Path, PathSpec, build_path, slot_path

PlanKind = Literal["mission", "fence"]
# How densely a path is sampled for the inside-the-fence check (as at load).
_FENCE_CHECK_SAMPLES = 2000


class PlanRefusedError(ValueError):
    """A mission or fence the boat will not take: one line saying why."""


@dataclass(frozen=True, slots=True)
class PlanUpdate:
    """What a download from the FC brought: new items, or a failure (items None) and why."""

    kind: PlanKind
    items: tuple[MissionItem, ...] | None
    reason: str = ""


@dataclass(frozen=True, slots=True)
class MissionPlan:
    """A validated mission: the path this boat follows, its reverse (for a return), where each
    waypoint lies on the path (path parameter) and the mission's speed changes."""

    mission: FcMission | None  # None: a fleet mission (its speed is the document's)
    path: Path
    return_path: Path
    waypoint_w: tuple[float, ...]

    def waypoints_passed(self, w: float) -> int:
        """Index of the last waypoint the path parameter has passed (-1: none yet)."""
        passed = -1
        for k, wk in enumerate(self.waypoint_w):
            if w >= wk:
                passed = k
        return passed

    def speed_at(self, w: float, default_mps: float) -> float:
        """u_d at path parameter w: the last DO_CHANGE_SPEED passed, else the default."""
        if self.mission is None:
            return default_mps
        return self.mission.speed_after(self.waypoints_passed(w), default_mps)


def path_outside(area: AllowedArea, path: Path) -> bool:
    """Whether a path leaves the allowed area anywhere (sampled as at load)."""
    xs, ys = path.sample(_FENCE_CHECK_SAMPLES)
    return path_leaves_area(area, list(zip(xs.tolist(), ys.tolist(), strict=True))) is not None


def mission_plan(
    items: Sequence[MissionItem],
    frame: LocalFrame,
    kind: Literal["auto", "line", "spline", "legs"],
    turn_radius_m: float,
    lateral_offset_m: float,
    area: AllowedArea | None,
) -> MissionPlan:
    """The FC's mission items as the path to follow; PlanRefusedError with the reason if not.
    `auto` is legs here: straight between the waypoints, as the ground station drew them."""
    try:
        mission = mission_from_items(items)
        points = tuple(frame.to_ned(lat, lon) for lat, lon in mission.geodetic_waypoints)
        spec = PathSpec(points, "legs" if kind == "auto" else kind, turn_radius_m)
        reference = build_path(spec)
    except ValueError as exc:
        raise PlanRefusedError(one_line(exc)) from exc
    path = slot_path(reference, lateral_offset_m)
    if area is not None and path_outside(area, path):
        raise PlanRefusedError("mission: path leaves the fence")
    back = dataclasses.replace(spec, waypoints=spec.waypoints[::-1])
    return_path = slot_path(build_path(back), -lateral_offset_m)
    waypoint_w = tuple(path.nearest(x, y) for x, y in points)
    return MissionPlan(mission, path, return_path, waypoint_w)


def fence_area(
    items: Sequence[MissionItem],
    cfg: FenceConfig,
    frame: LocalFrame,
    path: Path | None,
    position: tuple[float, float] | None,
) -> AllowedArea:
    """The FC's fence items as the allowed area, with the boat's path and position inside it;
    PlanRefusedError with the reason if not."""
    try:
        area = build_area(cfg, frame, fence_from_items(items))
    except (ValueError, FenceError) as exc:
        reason = one_line(exc)
        reason = reason if reason.startswith("fence") else f"fence: {reason}"
        raise PlanRefusedError(reason) from exc
    if position is not None:
        margin = area.signed_distance(*position)
        if margin < 0.0:
            raise PlanRefusedError(f"fence: boat {-margin:.0f} m outside it")
    if path is not None and cfg.path_outside == "refuse" and path_outside(area, path):
        raise PlanRefusedError("fence: the boat's path leaves it")
    return area
