"""The geofence geometry and its layered response (issue #5), pure: no I/O, no clock."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.app.files import build_fence_area, load_plan_zones
from onboard.core.fence import (
    AllowedArea,
    Circle,
    CircleZone,
    FenceConfig,
    FenceError,
    FenceGuard,
    FenceInput,
    Polygon,
    PolygonZone,
    build_area,
    path_leaves_area,
    polygon_problem,
    stopping_distance_m,
)
from onboard.core.geo import GeoDatum, LocalFrame

DATUM = GeoDatum(35.7072377, 120.150320)
FRAME = LocalFrame(DATUM)


# ---- an independent reference ---------------------------------------------------------------


def _ref_segment_distance(
    px: float, py: float, a: tuple[float, float], b: tuple[float, float]
) -> float:
    ax, ay = a
    bx, by = b
    dx, dy = bx - ax, by - ay
    l2 = dx * dx + dy * dy
    t = 0.0 if l2 == 0 else max(0.0, min(1.0, ((px - ax) * dx + (py - ay) * dy) / l2))
    return math.hypot(ax + t * dx - px, ay + t * dy - py)


def _ref_winding(px: float, py: float, pts: list[tuple[float, float]]) -> int:
    """Winding number by summed angles (a different method from the crossing count)."""
    total = 0.0
    for i in range(len(pts)):
        ax, ay = pts[i][0] - px, pts[i][1] - py
        bx, by = pts[(i + 1) % len(pts)][0] - px, pts[(i + 1) % len(pts)][1] - py
        total += math.atan2(ax * by - ay * bx, ax * bx + ay * by)
    return round(total / (2 * math.pi))


def _ref_signed(px: float, py: float, pts: list[tuple[float, float]]) -> float:
    d = min(_ref_segment_distance(px, py, pts[i], pts[(i + 1) % len(pts)]) for i in range(len(pts)))
    return d if _ref_winding(px, py, pts) != 0 else -d


@st.composite
def star_polygons(draw: st.DrawFn) -> list[tuple[float, float]]:
    """Random simple polygons: vertices at increasing angles around a centre (star-shaped)."""
    n = draw(st.integers(3, 24))
    gaps = draw(st.lists(st.floats(0.2, 1.0), min_size=n, max_size=n))
    total = sum(gaps)
    radii = draw(st.lists(st.floats(20.0, 500.0), min_size=n, max_size=n))
    angle = draw(st.floats(0, 2 * math.pi))
    pts = []
    for g, r in zip(gaps, radii, strict=True):
        angle += 2 * math.pi * g / total
        pts.append((r * math.cos(angle), r * math.sin(angle)))
    return pts


@settings(max_examples=150, deadline=None)
@given(star_polygons(), st.floats(-600, 600), st.floats(-600, 600))
def test_signed_distance_matches_brute_force(
    pts: list[tuple[float, float]], x: float, y: float
) -> None:
    ref = _ref_signed(x, y, pts)
    if abs(ref) < 1e-6:
        return  # on the boundary: either sign is right
    assert Polygon(pts).signed_distance(x, y) == pytest.approx(ref, abs=1e-6)


SQUARE = [(0.0, 0.0), (100.0, 0.0), (100.0, 100.0), (0.0, 100.0)]


@pytest.mark.parametrize(
    ("x", "y", "inside"),
    [
        (50.0, 1e-3, True), (50.0, -1e-3, False),  # just inside / outside an edge
        (1e-3, 1e-3, True), (-1e-3, -1e-3, False),  # near a vertex
        (100 - 1e-3, 50.0, True), (100 + 1e-3, 50.0, False),
        (1e-3, 100 - 1e-3, True), (-1e-3, 100 + 1e-3, False),
        (50.0, 50.0, True), (150.0, 100.0, False),  # a ray through a vertex
    ],
)  # fmt: skip
def test_inside_outside_near_vertices_and_edges(x: float, y: float, inside: bool) -> None:
    sd = Polygon(SQUARE).signed_distance(x, y)
    assert (sd > 0) == inside, sd


def test_area_is_intersection_minus_exclusions() -> None:
    area = AllowedArea([Polygon(SQUARE), Circle(50, 50, 60)], [Circle(50, 50, 10)])
    assert area.signed_distance(50, 50) == pytest.approx(-10.0)  # in the exclusion's centre
    assert area.signed_distance(50, 25) == pytest.approx(15.0)  # between exclusion and edge
    assert area.signed_distance(2, 2) < 0  # inside the square, outside the circle
    nx, ny = area.inward_normal(50, 95)
    assert (nx, ny) == pytest.approx((0.0, -1.0), abs=1e-6)
    px, py = area.point_inside(50, 120, 20.0)
    assert area.signed_distance(px, py) == pytest.approx(20.0, abs=0.1)


@pytest.mark.parametrize(
    ("pts", "why"),
    [
        ([(0, 0), (10, 0)], "at least three"),
        ([(0, 0), (10, 0), (20, 0)], "zero area"),
        ([(0, 0), (10, 10), (10, 0), (0, 10)], "intersects itself"),  # a bow tie
        ([(0, 0), (10, 0), (float("nan"), 5)], "finite"),
    ],
)
def test_invalid_polygons_are_rejected(pts: list[tuple[float, float]], why: str) -> None:
    problem = polygon_problem(pts)
    assert problem is not None and why in problem


def _geo(points: list[tuple[float, float]]) -> tuple[tuple[float, float], ...]:
    return tuple(FRAME.to_geodetic(x, y) for x, y in points)


def test_invalid_fences_fail_with_one_line() -> None:
    bow = PolygonZone(_geo([(0, 0), (100, 100), (100, 0), (0, 100)]))
    with pytest.raises(FenceError, match="intersects itself"):
        build_area(FenceConfig(inclusion_polygons=(bow,)), FRAME)
    square = PolygonZone(_geo(SQUARE))
    big = CircleZone(FRAME.to_geodetic(50, 50), 500.0)
    with pytest.raises(FenceError, match="empty"):
        build_area(FenceConfig(inclusion_polygons=(square,), exclusion_circles=(big,)), FRAME)
    with pytest.raises(FenceError, match="no inclusion"):
        build_area(FenceConfig(exclusion_circles=(big,)), FRAME)


def test_qgc_plan_import(tmp_path: Path) -> None:
    """QGroundControl's .plan: geoFence polygons and circles, inclusion and exclusion."""
    inc = [list(p) for p in _geo([(-500, -500), (500, -500), (500, 500), (-500, 500)])]
    exc = [list(p) for p in _geo([(100, 100), (200, 100), (200, 200)])]
    plan = {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "QGroundControl",
        "mission": {"items": []},
        "rallyPoints": {"points": []},
        "geoFence": {
            "version": 2,
            "polygons": [
                {"inclusion": True, "polygon": inc, "version": 1},
                {"inclusion": False, "polygon": exc, "version": 1},
            ],
            "circles": [
                {"inclusion": True, "circle": {"center": list(FRAME.to_geodetic(0, 0)),
                                               "radius": 450}, "version": 1},
                {"inclusion": False, "circle": {"center": list(FRAME.to_geodetic(-300, 0)),
                                                "radius": 50}, "version": 1},
            ],
        },
    }  # fmt: skip
    (tmp_path / "bay.plan").write_text(json.dumps(plan))
    zones = load_plan_zones(tmp_path / "bay.plan")
    counts = [len(zones.inclusion_polygons), len(zones.inclusion_circles)]
    counts += [len(zones.exclusion_polygons), len(zones.exclusion_circles)]
    assert counts == [1, 1, 1, 1]
    area = build_fence_area(FenceConfig(plan_file="bay.plan"), FRAME, tmp_path)
    assert area.signed_distance(0, 0) == pytest.approx(450.0 - 0.0, abs=0.5) or (
        area.signed_distance(0, 0) > 0
    )
    assert area.signed_distance(170, 130) < 0  # in the exclusion triangle
    assert area.signed_distance(-300, 0) < 0  # in the exclusion circle
    assert area.signed_distance(480, 0) < 0  # inside the square, outside the inclusion circle
    (tmp_path / "bad.plan").write_text('{"mission": {}}')
    with pytest.raises(FenceError, match="no geoFence"):
        load_plan_zones(tmp_path / "bad.plan")


def test_stopping_distance_against_integration() -> None:
    m11, d11, b11, T = 25.8, 2.0, 1.0, 20.0
    u, s, dt = 3.0, 0.0, 1e-4
    while u > 0:
        s += u * dt
        u += dt * (-d11 * u - b11 * T) / m11
    assert stopping_distance_m(3.0, m11, d11, b11, T) == pytest.approx(s, rel=1e-3)
    assert stopping_distance_m(0.0, m11, d11, b11, T) == 0.0


def _input(
    x: float, y: float, vx: float, vy: float, cx: float = 0.0, cy: float = 0.0
) -> FenceInput:
    return FenceInput(x, y, vx, vy, cx, cy, 2.0, math.atan2(vy, vx), math.hypot(vx, vy))


def test_layers_from_clear_to_give_up() -> None:
    cfg = FenceConfig(margin_m=10.0, horizon_s=5.0, give_up_distance_m=50.0)
    guard = FenceGuard(AllowedArea([Polygon(SQUARE)]), cfg)
    assert guard.update(_input(50, 50, 0, 0)).layer == "clear"
    # 25 m from the north edge, 3 m/s towards it: 5 s (15 m) + 2 m stopping leaves 8 m < 10.
    state = guard.update(_input(75, 50, 3, 0))
    assert state.layer == "margin" and state.command is not None
    assert state.predicted_margin_m < 10.0
    assert guard.update(_input(101, 50, 0, 0)).layer == "breach"
    assert guard.update(_input(160, 50, 0, 0)).layer == "give-up"
    assert guard.update(_input(160, 50, 0, 0)).command == pytest.approx(
        guard.update(_input(160, 50, 0, 0)).command
    )


def test_return_keeps_station_against_the_current() -> None:
    """At its target, the command is bow into the current at the current's speed."""
    cfg = FenceConfig(margin_m=10.0, hysteresis_m=5.0, horizon_s=5.0, return_speed_mps=1.0)
    guard = FenceGuard(AllowedArea([Polygon(SQUARE)]), cfg)
    first = guard.update(_input(105, 50, 0.5, 0, cx=0.5, cy=0.0))  # pushed out northwards
    assert first.layer == "breach" and first.target is not None
    tx, ty = first.target
    assert tx == pytest.approx(85.0, abs=0.2) and ty == pytest.approx(50.0, abs=0.2)
    assert first.command is not None and not first.command.neutral
    assert math.cos(first.command.psi_d_rad) < -0.99  # heading south, back in
    at = guard.update(_input(tx, ty, 0.0, 0.0, cx=0.5, cy=0.0))
    assert at.layer == "margin"  # held: the path still points out
    assert at.command is not None
    assert at.command.psi_d_rad == pytest.approx(math.pi, abs=1e-6)  # bow into the current
    assert at.command.u_mps == pytest.approx(0.5, abs=1e-6)


def test_release_needs_the_paths_own_prediction_clear() -> None:
    cfg = FenceConfig(margin_m=10.0, hysteresis_m=5.0, horizon_s=5.0)
    guard = FenceGuard(AllowedArea([Polygon(SQUARE)]), cfg)
    guard.update(_input(95, 50, 2, 0))  # margin
    # Back 20 m inside (past margin + hysteresis) but the path still heads north at 3 m/s:
    # 5 s x 3 m/s + 2 m stopping would end 3 m from the edge.
    held = guard.update(FenceInput(80, 50, 0, 0, 0, 0, 2.0, 0.0, 3.0))
    assert held.layer == "margin"
    free = guard.update(FenceInput(80, 50, 0, 0, 0, 0, 2.0, math.pi, 3.0))  # path turns south
    assert free.layer == "clear" and free.command is None


def test_hold_and_report_actions() -> None:
    area = AllowedArea([Polygon(SQUARE)])
    hold = FenceGuard(area, FenceConfig(action="hold")).update(_input(101, 50, 0, 0))
    assert hold.command is not None and hold.command.neutral
    report = FenceGuard(area, FenceConfig(action="report")).update(_input(101, 50, 0, 0))
    assert report.layer == "breach" and report.command is None


def test_path_leaving_the_area_is_found() -> None:
    area = AllowedArea([Polygon(SQUARE)])
    assert path_leaves_area(area, [(10, 10), (50, 50), (90, 90)]) is None
    assert path_leaves_area(area, [(10, 10), (50, 50), (120, 50)]) == (120, 50)


# ---- the fence in a boat's configuration and in the simulator -------------------------------

ROOT = Path(__file__).resolve().parents[1]


def _ship_with_fence(tmp_path: Path, fence: dict[str, object]) -> Path:
    import yaml

    data = yaml.safe_load((ROOT / "config" / "single-boat.yaml").read_text())
    data["vessel"] = str(ROOT / "config" / "vessels" / "paper-model.yaml")
    data["fence"] = fence
    path = tmp_path / "ship.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _square_ll(x0: float, y0: float, x1: float, y1: float) -> list[list[float]]:
    return [list(FRAME.to_geodetic(x, y)) for x, y in ((x0, y0), (x1, y0), (x1, y1), (x0, y1))]


def test_a_path_leaving_the_fence_is_refused_or_warned(tmp_path: Path) -> None:
    from onboard.app.config import load_ship
    from onboard.core.schema import ConfigError

    # single-boat's path runs from (0, -200) to (0, 3000) east: this fence ends at 1000 m.
    small = {"inclusion_polygons": [{"points": _square_ll(-100, -300, 100, 1000)}]}
    with pytest.raises(ConfigError) as info:
        load_ship(_ship_with_fence(tmp_path, small))
    assert info.value.key == "fence" and "path leaves the fence" in info.value.reason
    ship = load_ship(_ship_with_fence(tmp_path, {**small, "path_outside": "warn"}))
    assert ship.fence_area is not None and "path leaves" in ship.warnings[0]
    big = {"inclusion_polygons": [{"points": _square_ll(-100, -300, 100, 3100)}]}
    assert load_ship(_ship_with_fence(tmp_path, big)).warnings == ()
    tie = ((0, 0), (100, 100), (100, 0), (0, 100))
    bow = {"inclusion_polygons": [{"points": [list(FRAME.to_geodetic(x, y)) for x, y in tie]}]}
    with pytest.raises(ConfigError, match="intersects itself"):
        load_ship(_ship_with_fence(tmp_path, bow))


@pytest.mark.slow
def test_fence_current_in_process_stops_short_and_keeps_station() -> None:
    """The path runs out through the corner with the current behind it: never outside."""
    from hil.scenario import resolve
    from hil.sim import metrics_for, run

    (r,) = resolve(ROOT / "config" / "scenarios" / "fence-current.yaml", None)
    result = run(r)
    m = metrics_for(r, result)
    boat = m["boats"]["usv1"]  # type: ignore[index]
    assert boat["fence_breaches"] == 0 and boat["fence_min_margin_m"] >= 0.0, boat
    tr = result.traces["usv1"]
    # It ends keeping station: the last minute within a few metres, in the margin layer.
    last = tr.t_s >= tr.t_s[-1] - 60.0
    assert float(np.ptp(tr.x_m[last])) < 5.0 and float(np.ptp(tr.y_m[last])) < 5.0
    assert [e["layer"] for e in result.fence_events] == ["margin"]  # entered once, held
    assert boat["peak_thrust_n"] <= 20.0 + 1e-9 and boat["peak_torque_nm"] <= 20.0 + 1e-9


@pytest.mark.slow
def test_paper_field_in_process_forms_up_inside_the_fence() -> None:
    """The Froude-scaled field trial (docs/method.md §6.1, 9 (d)) with the scaled recommended gains,
    in process (true state): the issue's rig thresholds hold with room, and the fence is never
    approached (its margin band starts 100 m in)."""
    from hil.scenario import resolve
    from hil.sim import metrics_for, run

    (r,) = resolve(ROOT / "config" / "scenarios" / "paper-field.yaml", "recommended")
    m = metrics_for(r, run(r))
    f = m["formation"]  # type: ignore[index]
    assert f["converge_time_s"] is not None and f["converge_time_s"] <= 300.0
    assert f["along_track_rms_m"] <= 1.3
    # Forming up from Table 3 the paths of usv1 and usv2 cross: two field-boat hulls kept.
    assert f["min_separation_m"] >= 2 * 8.283
    for boat, b in m["boats"].items():  # type: ignore[attr-defined]
        assert b["cross_track_rms_m"] <= 1.0, boat
        assert b["heading_err_rms_deg"] <= 1.5, boat
        assert b["speed_err_rms_mps"] <= 0.25 * 0.514444, boat  # 0.25 kn
        assert b["fence_breaches"] == 0 and b["fence_min_margin_m"] > 100.0, boat
        assert b["peak_thrust_n"] <= 5750.0 + 1e-6 and b["peak_torque_nm"] <= 38000.0 + 1e-6
