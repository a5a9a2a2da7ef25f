"""A mission and a fence from the flight controller as a ship file would give them
(onboard/core/fc_mission.py), pure: plain item records in, waypoints, speeds and zones out, and
every refusal as one line that fits a STATUSTEXT."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from onboard.app.config import PathConfig
from onboard.core import fc_mission
from onboard.core.fc_mission import (
    FcMission,
    MissionError,
    MissionItem,
    NoMissionError,
    SpeedChange,
    fence_from_items,
    mission_from_items,
    one_line,
)
from onboard.core.fence import CircleZone, FenceConfig, FenceError, PolygonZone, build_area
from onboard.core.geo import GeoDatum, LocalFrame
from onboard.core.path import build_path

FRAME = LocalFrame(GeoDatum(47.0, 8.0))
WP, SPEED = 16, 178
INC_POLY, EXC_POLY, INC_CIRCLE, EXC_CIRCLE, RETURN_POINT = 5001, 5002, 5003, 5004, 5000
GLOBAL, RELATIVE_ALT = 0, 3


def e7(deg: float) -> int:
    return round(deg * 1e7)


Row = dict[str, float]


def wp(lat: float, lon: float, frame: int = RELATIVE_ALT, **kw: float) -> Row:
    return {"command": WP, "frame": frame, "x": e7(lat), "y": e7(lon), **kw}


def speed(u: float, speed_type: float = 1.0) -> Row:
    # As QGroundControl writes it for a rover: frame MAV_FRAME_MISSION, no position.
    return {"command": SPEED, "frame": 2, "param1": speed_type, "param2": u, "param3": -1.0}


def items(*rows: Row) -> list[MissionItem]:
    """MissionItems numbered from 0 in order."""
    out = []
    for seq, row in enumerate(rows):
        r = dict(row)
        out.append(
            MissionItem(
                seq=seq,
                frame=int(r.pop("frame", GLOBAL)),
                command=int(r.pop("command")),
                param1=r.pop("param1", 0.0),
                param2=r.pop("param2", 0.0),
                param3=r.pop("param3", 0.0),
                param4=r.pop("param4", 0.0),
                x_lat_e7=int(r.pop("x", 0)),
                y_lon_e7=int(r.pop("y", 0)),
                z=r.pop("z", 0.0),
            )
        )
        assert not r, r
    return out


def close(got: tuple[tuple[float, float], ...], want: tuple[tuple[float, float], ...]) -> bool:
    return len(got) == len(want) and all(
        math.isclose(a, c, abs_tol=1e-9) and math.isclose(b, d, abs_tol=1e-9)
        for (a, b), (c, d) in zip(got, want, strict=True)
    )


HOME = wp(47.0, 8.0, frame=GLOBAL)
# A dog-leg: 200 m north, 200 m east, 200 m north again (about 0.0018 deg lat, 0.0026 deg lon).
A, B, C, D = (47.0005, 8.0005), (47.0023, 8.0005), (47.0023, 8.0031), (47.0041, 8.0031)


def dog_leg() -> list[MissionItem]:
    return items(HOME, speed(1.5), wp(*A), wp(*B), speed(2.5, 0.0), wp(*C), wp(*D))


def check_reason(exc: BaseException, expected: str) -> None:
    text = one_line(exc)
    assert text == expected
    assert len(text) <= 50, text  # one STATUSTEXT


# ---- the mission ---------------------------------------------------------------------------


def test_the_dog_leg_becomes_four_geodetic_waypoints_with_its_speeds() -> None:
    m = mission_from_items(dog_leg())
    assert close(m.geodetic_waypoints, (A, B, C, D))
    assert m.waypoint_seqs == (2, 3, 5, 6)
    # Before the first waypoint: from the start; after waypoint B (index 1): from B on.
    assert m.speed_changes == (SpeedChange(-1, 1.5), SpeedChange(1, 2.5))
    assert [m.speed_after(k, 2.0) for k in (-1, 0, 1, 2, 3)] == [1.5, 1.5, 2.5, 2.5, 2.5]


def test_the_mission_validates_as_a_path_from_a_file() -> None:
    m = mission_from_items(dog_leg())
    spec = PathConfig(geodetic_waypoints=m.geodetic_waypoints).spec(FRAME)
    path = build_path(spec)
    north, east = spec.waypoints[1]
    assert north == pytest.approx(0.0023 * 111_200.0, rel=0.01)  # ~256 m north of the datum
    assert east == pytest.approx(0.0005 * 75_850.0, rel=0.01)
    assert path.w_end > path.w_start


def test_home_is_skipped_whatever_it_holds() -> None:
    # ArduPilot sends home as 0/0 before it has a position, or anything at all later.
    for home in (wp(0.0, 0.0, frame=GLOBAL), wp(95.0, 500.0, frame=10), {"command": 0}):
        m = mission_from_items(items(home, wp(*A), wp(*B)))
        assert close(m.geodetic_waypoints, (A, B))
        assert m.waypoint_seqs == (1, 2)
    # A waypoint just like home is a waypoint (home is item 0, not a position).
    m = mission_from_items(items(HOME, HOME, wp(*A)))
    assert close(m.geodetic_waypoints[:1], ((47.0, 8.0),))


def test_no_waypoint_is_no_mission_not_a_broken_one() -> None:
    for rows in ((), (HOME,), (HOME, speed(2.0))):
        with pytest.raises(NoMissionError) as exc:
            mission_from_items(items(*rows))
        check_reason(exc.value, "mission: no waypoint, a path needs 2")


def test_speed_no_change_default_and_the_last_one_at_a_waypoint() -> None:
    m = mission_from_items(
        items(HOME, wp(*A), speed(-1.0), wp(*B), speed(3.0), speed(1.0), wp(*C), speed(-2.0))
    )
    assert m.speed_changes == (SpeedChange(1, 1.0), SpeedChange(2, None))
    assert [m.speed_after(k, 2.0) for k in (-1, 0, 1, 2)] == [2.0, 2.0, 1.0, 2.0]
    assert FcMission(((47.0, 8.0), (47.1, 8.0)), (1, 2)).speed_after(5, 4.0) == 4.0


def test_other_params_of_a_waypoint_are_ignored_nan_yaw_included() -> None:
    # QGroundControl writes NaN for "keep yaw"; acceptance radius and altitude mean nothing here.
    m = mission_from_items(
        items(HOME, wp(*A, param2=5.0, param4=math.nan, z=30.0), wp(*B, frame=GLOBAL))
    )
    assert len(m.geodetic_waypoints) == 2


@pytest.mark.parametrize(
    ("rows", "reason"),
    [
        ((HOME, wp(*A)), "mission: 1 waypoint, a path needs 2"),
        ((HOME, wp(*A), wp(*B, frame=2), wp(*C)), "mission item 2: cmd 16 frame 2 unsupported"),
        ((HOME, wp(*A), wp(*B, frame=10)), "mission item 2: cmd 16 frame 10 unsupported"),
        ((HOME, wp(*A), {"command": 19, "frame": 3}), "mission item 2: cmd 19 unsupported"),
        ((HOME, wp(*A), {"command": 20}, wp(*B)), "mission item 2: cmd 20 unsupported"),
        ((HOME, wp(*A), wp(*A)), "mission items 1, 2: same position"),
        ((HOME, wp(*A), wp(0.0, 0.0)), "mission item 2: no position (0, 0)"),
        ((HOME, wp(*A), wp(91.0, 8.0)), "mission item 2: latitude 91 out of range"),
        ((HOME, wp(*A), wp(47.0, -180.5)), "mission item 2: longitude -180.5 out of range"),
        ((HOME, wp(*A), wp(*B, z=math.nan)), "mission item 2: altitude not a number"),
        ((HOME, wp(*A), wp(*B, param1=5.0)), "mission item 2: hold 5 s unsupported, only 0"),
        ((HOME, wp(*A), wp(*B, param1=math.nan)), "mission item 2: hold time not a number"),
        ((HOME, speed(2.0, 2.0), wp(*A), wp(*B)), "mission item 1: speed type 2 unsupported"),
        (
            (HOME, speed(2.0, math.nan), wp(*A), wp(*B)),
            "mission item 1: speed type nan unsupported",
        ),
        ((HOME, speed(math.nan), wp(*A), wp(*B)), "mission item 1: speed not a number"),
        ((HOME, speed(0.0), wp(*A), wp(*B)), "mission item 1: speed 0 m/s not in (0, 30]"),
        ((HOME, speed(45.0), wp(*A), wp(*B)), "mission item 1: speed 45 m/s not in (0, 30]"),
        ((HOME, speed(-3.0), wp(*A), wp(*B)), "mission item 1: speed -3 m/s not in (0, 30]"),
    ],
)
def test_each_refusal_is_one_short_line(rows: tuple[Row, ...], reason: str) -> None:
    with pytest.raises(MissionError) as exc:
        mission_from_items(items(*rows))
    assert not isinstance(exc.value, NoMissionError)
    check_reason(exc.value, reason)


def test_items_out_of_sequence_are_refused() -> None:
    rows = items(HOME, wp(*A), wp(*B))
    with pytest.raises(MissionError) as exc:
        mission_from_items([rows[0], rows[2], rows[1]])
    check_reason(exc.value, "mission item 1: has seq 2")


def test_path_and_fence_errors_after_conversion_are_one_line() -> None:
    # The caller validates as for a file: what PathConfig/PathSpec/build_area say is one line.
    m = mission_from_items(dog_leg())
    with pytest.raises(ValueError) as exc:
        PathConfig(geodetic_waypoints=m.geodetic_waypoints, kind="line").spec(FRAME)
    assert one_line(exc.value) == "waypoints: a line takes exactly two waypoints (got 4)"
    bow_tie = fence_from_items(items(*(poly(INC_POLY, [A, C, B, D]))))
    with pytest.raises(FenceError) as fexc:
        build_area(FenceConfig(), FRAME, bow_tie)
    assert (
        one_line(fexc.value) == "inclusion polygon 0: the polygon intersects itself (edges 1 and 3)"
    )
    assert one_line(ValueError("two\n  lines\there")) == "two lines here"
    assert one_line(ValueError()) == "ValueError"


# ---- the fence -----------------------------------------------------------------------------


def poly(command: int, points: list[tuple[float, float]], count: int = 0) -> list[Row]:
    n = float(count or len(points))
    return [{"command": command, "param1": n, "x": e7(a), "y": e7(b)} for a, b in points]


def circle(command: int, center: tuple[float, float], radius: float) -> Row:
    return {"command": command, "param1": radius, "x": e7(center[0]), "y": e7(center[1])}


SQUARE = [(46.999, 7.999), (47.006, 7.999), (47.006, 8.005), (46.999, 8.005)]
ISLAND = [(47.0030, 8.0010), (47.0035, 8.0010), (47.0035, 8.0015)]


def test_a_fence_becomes_the_zones_a_plan_file_gives() -> None:
    zones = fence_from_items(
        items(
            circle(RETURN_POINT, (47.001, 8.001), 0.0),  # ignored: we return to the nearest point
            *poly(INC_POLY, SQUARE),
            *poly(EXC_POLY, ISLAND),
            circle(EXC_CIRCLE, (47.002, 8.004), 40.0),
            circle(INC_CIRCLE, (47.003, 8.002), 900.0),
        )
    )
    assert zones.inclusion_polygons == (PolygonZone(tuple(SQUARE)),)
    assert zones.exclusion_polygons == (PolygonZone(tuple(ISLAND)),)
    assert zones.exclusion_circles == (CircleZone((47.002, 8.004), 40.0),)
    assert zones.inclusion_circles == (CircleZone((47.003, 8.002), 900.0),)
    area = build_area(FenceConfig(), FRAME, zones)
    assert area.signed_distance(*FRAME.to_ned(47.002, 8.002)) > 0.0
    assert area.signed_distance(*FRAME.to_ned(47.002, 8.004)) < 0.0  # in the excluded circle


def test_polygons_of_one_kind_follow_one_another() -> None:
    other = [(47.010, 8.000), (47.012, 8.000), (47.012, 8.002), (47.010, 8.002)]
    zones = fence_from_items(items(*poly(INC_POLY, SQUARE), *poly(INC_POLY, other)))
    assert [len(p.points) for p in zones.inclusion_polygons] == [4, 4]
    assert close(zones.inclusion_polygons[1].points, tuple(other))


def test_an_empty_fence_is_empty_zones_and_build_area_says_so() -> None:
    zones = fence_from_items([])
    assert zones == fence_from_items(items(circle(RETURN_POINT, (47.0, 8.0), 0.0)))
    with pytest.raises(FenceError, match="no inclusion zone"):
        build_area(FenceConfig(), FRAME, zones)


@pytest.mark.parametrize(
    ("rows", "reason"),
    [
        (poly(INC_POLY, SQUARE[:3], count=4), "fence item 0: polygon of 4 has 3 vertices"),
        (
            [*poly(INC_POLY, SQUARE[:2]), *poly(EXC_POLY, ISLAND)],
            "fence item 0: polygon needs 3-255 vertices, says 2",
        ),
        (
            [*poly(INC_POLY, SQUARE[:2], count=4), *poly(EXC_POLY, ISLAND)],
            "fence item 0: polygon of 4 has 2 vertices",
        ),
        (
            [*poly(INC_POLY, SQUARE[:2], count=4), *poly(INC_POLY, SQUARE[2:], count=5)],
            "fence item 2: vertex count 5, not 4",
        ),
        (
            [{"command": INC_POLY, "param1": 4.5, "x": e7(47.0), "y": e7(8.0)}],
            "fence item 0: vertex count 4.5 invalid",
        ),
        (
            [{"command": INC_POLY, "param1": math.nan, "x": e7(47.0), "y": e7(8.0)}],
            "fence item 0: vertex count nan invalid",
        ),
        (
            [*poly(INC_POLY, SQUARE)[:3], {**poly(INC_POLY, SQUARE)[3], "param1": math.nan}],
            "fence item 3: vertex count nan, not 4",
        ),
        (
            [{**poly(INC_POLY, SQUARE)[0], "frame": 1}, *poly(INC_POLY, SQUARE)[1:]],
            "fence item 0: cmd 5001 frame 1 unsupported",
        ),
        (
            [*poly(INC_POLY, SQUARE)[:3], {**poly(INC_POLY, SQUARE)[3], "x": e7(-95.0)}],
            "fence item 3: latitude -95 out of range",
        ),
        ([circle(INC_CIRCLE, (47.0, 8.0), 0.0)], "fence item 0: radius 0 m not in (0, 1e+06]"),
        ([circle(EXC_CIRCLE, (47.0, 8.0), -5.0)], "fence item 0: radius -5 m not in (0, 1e+06]"),
        (
            [circle(INC_CIRCLE, (47.0, 8.0), math.inf)],
            "fence item 0: radius inf m not in (0, 1e+06]",
        ),
        ([circle(INC_CIRCLE, (0.0, 0.0), 50.0)], "fence item 0: no position (0, 0)"),
        ([circle(RETURN_POINT, (47.0, 200.0), 0.0)], "fence item 0: longitude 200 out of range"),
        ([wp(47.0, 8.0)], "fence item 0: cmd 16 unsupported"),
    ],
)
def test_each_fence_refusal_is_one_short_line(rows: list[Row], reason: str) -> None:
    with pytest.raises(MissionError) as exc:
        fence_from_items(items(*rows))
    check_reason(exc.value, reason)


def test_the_mavlink_numbers_are_the_dialects() -> None:
    assert fc_mission.MAV_CMD_NAV_WAYPOINT == mavlink2.MAV_CMD_NAV_WAYPOINT
    assert fc_mission.MAV_CMD_DO_CHANGE_SPEED == mavlink2.MAV_CMD_DO_CHANGE_SPEED
    for name in (
        "RETURN_POINT",
        "POLYGON_VERTEX_INCLUSION",
        "POLYGON_VERTEX_EXCLUSION",
        "CIRCLE_INCLUSION",
        "CIRCLE_EXCLUSION",
    ):
        assert getattr(fc_mission, f"MAV_CMD_NAV_FENCE_{name}") == getattr(
            mavlink2, f"MAV_CMD_NAV_FENCE_{name}"
        )
    frames = ("GLOBAL", "GLOBAL_RELATIVE_ALT", "GLOBAL_INT", "GLOBAL_RELATIVE_ALT_INT")
    assert {getattr(mavlink2, f"MAV_FRAME_{f}") for f in frames} == fc_mission.GLOBAL_FRAMES
    assert (fc_mission.SPEED_TYPE_AIRSPEED, fc_mission.SPEED_TYPE_GROUNDSPEED) == (
        mavlink2.SPEED_TYPE_AIRSPEED,
        mavlink2.SPEED_TYPE_GROUNDSPEED,
    )
