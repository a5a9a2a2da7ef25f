"""A boat whose path (and fence) come from the flight controller's mission: waiting without
one, switching to a valid one, refusing an invalid one, DO_CHANGE_SPEED from its waypoint on.
Through the pure tick in closed loop with the plant (tests/closed_loop.py)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from closed_loop import SINGLE_BOAT, Boat

from onboard.app.config import load_ship
from onboard.core.fc_mission import (
    MAV_CMD_DO_CHANGE_SPEED,
    MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
    MAV_CMD_NAV_WAYPOINT,
    MissionItem,
)
from onboard.core.geo import LocalFrame
from onboard.core.plan import PlanUpdate
from onboard.core.schema import ConfigError
from onboard.core.supervisor import Mode

FRAME_GLOBAL_RELATIVE_ALT = 3


def _ship(tmp_path: Path, fence_from_fc: bool = False) -> Path:
    doc: dict[str, Any] = yaml.safe_load(SINGLE_BOAT.read_text())
    doc["vessel"] = str(SINGLE_BOAT.parent / doc["vessel"])
    doc["path"] = {"source": "fc"}
    doc["records"] = {"dir": str(tmp_path / "records")}
    if fence_from_fc:
        doc["fence"] = {"source": "fc", "margin_m": 10.0}
    path = tmp_path / "ship.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def _frame(ship_file: Path) -> LocalFrame:
    return load_ship(ship_file).frame


def _item(
    seq: int,
    command: int,
    frame: LocalFrame,
    at: tuple[float, float] | None = None,
    p1: float = 0.0,
    p2: float = 0.0,
) -> MissionItem:
    lat, lon = frame.to_geodetic(*at) if at is not None else (0.0, 0.0)
    return MissionItem(
        seq, FRAME_GLOBAL_RELATIVE_ALT, command, p1, p2, 0.0, 0.0,
        round(lat * 1e7), round(lon * 1e7), 0.0,
    )  # fmt: skip


def _mission(frame: LocalFrame, points: list[tuple[float, float]],
             speed_after: dict[int, float] | None = None) -> PlanUpdate:  # fmt: skip
    """Home (item 0), then the waypoints, each optionally followed by a DO_CHANGE_SPEED."""
    items = [_item(0, MAV_CMD_NAV_WAYPOINT, frame, (0.0, -200.0))]
    for k, (x, y) in enumerate(points):
        items.append(_item(len(items), MAV_CMD_NAV_WAYPOINT, frame, (x, y)))
        if speed_after and k in speed_after:
            items.append(_item(len(items), MAV_CMD_DO_CHANGE_SPEED, frame, p1=1, p2=speed_after[k]))
    return PlanUpdate("mission", tuple(items))


def _texts(boat: Boat, results: list[Any]) -> list[str]:
    return [text for r in results for _, text in r.statustexts]


def test_without_a_mission_the_boat_waits_neutral_and_says_so(tmp_path: Path) -> None:
    boat = Boat(_ship(tmp_path))
    results = boat.run(10.0)
    assert boat.core.supervisor.mode is Mode.STARTING
    assert "no mission on the FC" in boat.core.supervisor.reason
    assert "USV starting: no mission on the FC" in _texts(boat, results)
    assert all(r.command in (None, (0.0, 0.0)) for r in results)
    r = boat.step(plans=(PlanUpdate("mission", ()),))
    assert "USV mission: none on the FC yet, waiting" in _texts(boat, [r])


def test_a_valid_mission_is_followed_an_invalid_one_refused_and_the_old_kept(
    tmp_path: Path,
) -> None:
    ship = _ship(tmp_path)
    frame = _frame(ship)
    boat = Boat(ship)
    boat.run(2.0)
    r = boat.step(plans=(_mission(frame, [(0.0, -200.0), (0.0, 3000.0)]),))
    assert "USV mission: 2 waypoints from the FC" in _texts(boat, [r])
    results = boat.run(60.0)
    assert boat.core.supervisor.mode is Mode.ACTIVE
    line = boat.core.autopilot.path
    # One waypoint, and a path that repeats a waypoint: refused, with the reason, path kept.
    for bad, reason in (
        ([(0.0, 500.0)], "USV mission: 1 waypoint, a path needs 2; old one kept"),
        ([(0.0, 500.0), (0.0, 500.0), (0.0, 900.0)], "; old one kept"),
    ):
        r = boat.step(plans=(_mission(frame, bad),))
        texts = _texts(boat, [r])
        assert any(t.endswith(reason) for t in texts), texts
        assert boat.core.autopilot.path is line
    results = boat.run(90.0)
    xte = [abs(boat.core.last_control.y_e_m)] if boat.core.last_control else []
    assert xte and xte[0] < 0.5
    assert not any("refused" in t for t in _texts(boat, results))


def test_a_new_mission_is_joined_and_its_speed_changes_apply_from_their_waypoint(
    tmp_path: Path,
) -> None:
    """A dog-leg uploaded while the boat runs east along x = 0: the boat switches at once,
    joins the new path (x = 40 m after the leg) and takes 2.5 m/s from its second waypoint."""
    ship = _ship(tmp_path)
    frame = _frame(ship)
    boat = Boat(ship)
    boat.step(plans=(_mission(frame, [(0.0, -200.0), (0.0, 3000.0)]),))
    boat.run(40.0)
    dogleg = [(0.0, -150.0), (0.0, 0.0), (40.0, 69.3), (40.0, 1000.0)]
    r = boat.step(plans=(_mission(frame, dogleg, speed_after={1: 2.5}),))
    assert "USV mission: 4 waypoints from the FC" in _texts(boat, [r])
    boat.run(60.0)
    assert boat.core.last_control is not None
    assert boat.core.last_control.u_mission_mps == 1.5  # before waypoint 1 (y = 0)
    boat.run(260.0)
    assert boat.core.last_control.u_mission_mps == 2.5
    track = boat.track(230.0, 260.0)
    assert np.abs(track[:, 0] - 40.0).max() < 0.5  # on the new path's last leg
    assert np.mean(track[:, 2]) == pytest.approx(2.5, abs=0.1)


def test_a_fence_from_the_fc_is_checked_against_the_boat_and_its_path(tmp_path: Path) -> None:
    ship = _ship(tmp_path, fence_from_fc=True)
    frame = _frame(ship)
    boat = Boat(ship)
    boat.step(plans=(_mission(frame, [(0.0, -200.0), (0.0, 3000.0)]),))
    results = boat.run(5.0)
    assert "no fence on the FC" in boat.core.supervisor.reason
    assert boat.core.supervisor.mode is Mode.STARTING

    def square(x0: float, x1: float, y0: float, y1: float) -> PlanUpdate:
        corners = [(x0, y0), (x0, y1), (x1, y1), (x1, y0)]
        return PlanUpdate("fence", tuple(
            _item(k, MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, frame, (x, y), p1=4)
            for k, (x, y) in enumerate(corners)
        ))  # fmt: skip

    # Away from the boat (it sits at y = -200): refused, nothing taken.
    r = boat.step(plans=(square(500.0, 900.0, 500.0, 900.0),))
    texts = _texts(boat, [r])
    assert any(t.startswith("USV fence: boat") and "outside" in t for t in texts), texts
    assert boat.core.fence is None
    # Around the boat but cutting the path: refused (the path must stay inside).
    r = boat.step(plans=(square(-300.0, 300.0, -400.0, 1000.0),))
    assert "USV fence: the boat's path leaves it" in _texts(boat, [r])
    # Around boat and path: taken; the boat starts.
    r = boat.step(plans=(square(-300.0, 300.0, -400.0, 3500.0),))
    assert "USV fence: 4 items from the FC" in _texts(boat, [r])
    results = boat.run(20.0)
    assert boat.core.supervisor.mode is Mode.ACTIVE
    assert boat.core.fence_state is not None and boat.core.fence_state.layer == "clear"
    assert math.isfinite(boat.core.fence_state.margin_m) and results


def test_fc_sources_are_for_a_boat_on_its_own_and_take_no_waypoints(tmp_path: Path) -> None:
    doc: dict[str, Any] = yaml.safe_load(SINGLE_BOAT.read_text())
    doc["vessel"] = str(SINGLE_BOAT.parent / doc["vessel"])
    doc["path"] = {"source": "fc", "waypoints": [[0, 0], [0, 100]]}
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError, match="give no waypoints"):
        load_ship(bad)


def test_armed_without_a_mission_the_boat_does_not_engage(tmp_path: Path) -> None:
    boat = Boat(_ship(tmp_path))
    boat.run(5.0)
    assert boat.core.supervisor.mode is Mode.STARTING  # armed (the harness arms) but no mission
    assert boat.core.supervisor.reason == "refusing to start: no mission on the FC"
    assert boat.core.last_control is None


def test_a_new_mission_after_the_end_of_the_path_starts_the_boat_again(tmp_path: Path) -> None:
    ship = _ship(tmp_path)
    frame = _frame(ship)
    boat = Boat(ship)
    boat.step(plans=(_mission(frame, [(0.0, -200.0), (0.0, -150.0)]),))  # 50 m: soon done
    boat.run(60.0)
    assert boat.core.supervisor.mode is Mode.PATH_COMPLETE
    r = boat.step(plans=(_mission(frame, [(0.0, -150.0), (0.0, 500.0)]),))
    assert "USV mission: 2 waypoints from the FC" in _texts(boat, [r])
    boat.run(70.0)
    assert boat.core.supervisor.mode is Mode.ACTIVE
    assert boat.state.y_m > -140.0  # under way on the new path


def test_a_file_fence_with_a_path_from_the_fc_loads(tmp_path: Path) -> None:
    ship = _ship(tmp_path)
    doc = yaml.safe_load(ship.read_text())
    lat, lon = 35.7072377, 120.150320
    doc["fence"] = {
        "inclusion_polygons": [
            {
                "points": [
                    [lat + 0.01, lon + 0.01],
                    [lat + 0.01, lon + 0.05],
                    [lat + 0.02, lon + 0.05],
                    [lat + 0.02, lon + 0.01],
                ]
            }
        ],
    }  # fmt: skip  (a fence away from the datum: only the FC's path must lie inside it)
    ship.write_text(yaml.safe_dump(doc))
    assert load_ship(ship).fence_area is not None
