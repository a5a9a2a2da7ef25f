"""Paths (docs/method.md §3): spline against scipy, the paper's curve, projection, extensions,
offsets.

scipy's CubicSpline is the independent reference for the C2 chord-length spline (docs/method.md §3.1
[choice]); it is a test-only dependency. Tolerances are stated next to every comparison.
"""

from __future__ import annotations

import itertools
import math
from functools import cache

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad
from scipy.interpolate import CubicSpline

from onboard.core.path import (
    LegsPath,
    OffsetPath,
    PathFrame,
    PathSpec,
    SplinePath,
    StraightPath,
    build_path,
    errors,
    project,
)

PAPER_WAYPOINTS = ((0.0, 0.0), (100.0, 100.0), (150.0, 200.0), (150.0, 300.0), (200.0, 400.0),
                   (250.0, 600.0))  # fmt: skip

FAST = settings(derandomize=True, deadline=None, max_examples=150)


@cache
def paper_path() -> SplinePath:
    return SplinePath(PAPER_WAYPOINTS)


def chord_knots(pts: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])


def reference(pts: np.ndarray) -> tuple[np.ndarray, CubicSpline]:
    knots = chord_knots(pts)
    return knots, CubicSpline(knots, pts, bc_type="not-a-knot")


def ref_frame(cs: CubicSpline, w: np.ndarray) -> tuple[np.ndarray, ...]:
    """Position, gamma_p, kappa, |p'| from scipy's derivatives (docs/method.md §3.1 formulas)."""
    p, d1, d2 = cs(w), cs(w, 1), cs(w, 2)
    speed = np.hypot(d1[:, 0], d1[:, 1])
    gamma = np.arctan2(d1[:, 1], d1[:, 0])
    kappa = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / speed**3
    return p, gamma, kappa, speed


def angle_diff(a: float, b: float) -> float:
    return abs(math.remainder(a - b, 2.0 * math.pi))


@cache
def paper_dense() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Brute-force sample of the paper's path including 60 m of both tangent extensions."""
    path = paper_path()
    w = np.arange(-60.0, path.w_end + 60.0, 0.02)
    frames = [path.frame(float(v)) for v in w]
    return w, np.array([f.x_m for f in frames]), np.array([f.y_m for f in frames])


@cache
def paper_kappa_dense() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    path = paper_path()
    w = np.linspace(0.0, path.w_end, 67119)  # step ~0.01
    frames = [path.frame(float(v)) for v in w]
    kappa = np.array([f.kappa_per_m for f in frames])
    speed = np.array([f.ds_dw for f in frames])
    return w, kappa, speed


# --------------------------------------------------------------------------- spline vs scipy


@st.composite
def waypoint_sets(draw: st.DrawFn) -> np.ndarray:
    """3-8 waypoints: chords 5-200 m, turns of at most ~140 deg between legs."""
    n = draw(st.integers(min_value=3, max_value=8))
    start = draw(st.tuples(*[st.floats(-500.0, 500.0)] * 2))
    heading = draw(st.floats(-math.pi, math.pi))
    pts = [np.array(start)]
    for _ in range(n - 1):
        heading += draw(st.floats(-2.4, 2.4))
        length = draw(st.floats(5.0, 200.0))
        pts.append(pts[-1] + length * np.array([math.cos(heading), math.sin(heading)]))
    return np.array(pts)


@FAST
@given(pts=waypoint_sets(), fractions=st.lists(st.floats(0.0, 1.0), min_size=5, max_size=10))
def test_spline_matches_scipy_not_a_knot(pts: np.ndarray, fractions: list[float]) -> None:
    path = SplinePath([tuple(p) for p in pts])
    knots, cs = reference(pts)
    assert path.w_start == 0.0
    assert path.w_end == pytest.approx(knots[-1], rel=1e-12)
    # The knots themselves, the ends, and random interior parameters.
    w = np.unique(np.concatenate([knots, np.array(fractions) * knots[-1]]))
    p, gamma, kappa, speed = ref_frame(cs, w)
    scale = float(np.abs(pts).max() + knots[-1])  # coordinate scale for positions
    # Curvature scale: the largest curvature, or 1/length for (nearly) straight sets.
    kappa_max = float(np.abs(ref_frame(cs, np.linspace(0, knots[-1], 401))[2]).max())
    kappa_scale = max(kappa_max, 1.0 / float(knots[-1]))
    for i, wi in enumerate(w):
        f = path.frame(float(wi))
        # Relative tolerance 1e-9 throughout (positions relative to the coordinate scale,
        # curvature relative to the path's largest curvature, angle in rad scaled by 1/|p'|).
        assert abs(f.x_m - p[i, 0]) <= 1e-9 * scale
        assert abs(f.y_m - p[i, 1]) <= 1e-9 * scale
        assert f.ds_dw == pytest.approx(speed[i], rel=1e-9)
        assert angle_diff(f.gamma_p_rad, gamma[i]) <= 1e-9 * max(1.0, 1.0 / speed[i])
        assert abs(f.kappa_per_m - kappa[i]) <= 1e-9 * kappa_scale * max(1.0, 1.0 / speed[i] ** 3)
    # It interpolates every waypoint (1e-9 relative).
    for k, q in zip(knots, pts, strict=True):
        f = path.frame(float(k))
        assert math.hypot(f.x_m - q[0], f.y_m - q[1]) <= 1e-9 * scale


def test_three_waypoints_give_scipy_parabola() -> None:
    pts = np.array([(0.0, 0.0), (30.0, 10.0), (50.0, 40.0)])
    path = SplinePath([tuple(p) for p in pts])
    knots, cs = reference(pts)
    w = np.linspace(0.0, knots[-1], 51)
    p, _, kappa, _ = ref_frame(cs, w)
    for i, wi in enumerate(w):
        f = path.frame(float(wi))
        assert f.x_m == pytest.approx(p[i, 0], abs=1e-9)
        assert f.y_m == pytest.approx(p[i, 1], abs=1e-9)
        assert f.kappa_per_m == pytest.approx(kappa[i], rel=1e-9, abs=1e-12)
    # A single parabola per coordinate: second derivative constant, so the third is 0.
    assert np.allclose(cs(w, 3), 0.0, atol=1e-12)


# --------------------------------------------------------------------------- the paper's curve


def test_paper_spline_parameter_range_and_length() -> None:
    path = paper_path()
    assert path.w_end == pytest.approx(671.18, abs=0.005)  # docs/method.md §3.1: 0..671.18
    assert path.length_m == pytest.approx(688.0, abs=0.5)  # docs/method.md §3.1: 688 m
    # Arc length by adaptive quadrature of scipy's |p'| (independent of the path's table).
    _, cs = reference(np.array(PAPER_WAYPOINTS))
    knots = chord_knots(np.array(PAPER_WAYPOINTS))

    def speed(w: float) -> float:
        return float(np.hypot(*cs(w, 1)))

    total = sum(quad(speed, a, b, epsabs=1e-10)[0] for a, b in itertools.pairwise(knots))
    assert path.length_m == pytest.approx(total, abs=0.01)  # tabulated trapezoid, 1 cm
    for w in (0.0, 50.0, 141.42, 300.0, 500.0, path.w_end):
        inside = sum(
            quad(speed, a, min(b, w), epsabs=1e-10)[0]
            for a, b in itertools.pairwise(knots)
            if a < w
        )
        assert path.arc_length(w) == pytest.approx(inside, abs=0.01)


def test_paper_spline_curvature_speed_and_tangent() -> None:
    path = paper_path()
    w, kappa, speed = paper_kappa_dense()
    i = int(np.argmax(np.abs(kappa)))
    assert abs(kappa[i]) == pytest.approx(0.00854, abs=5e-6)  # docs/method.md §3.1: 0.00854 1/m
    assert 1.0 / abs(kappa[i]) == pytest.approx(117.0, abs=0.5)  # R_min 117 m
    assert w[i] == pytest.approx(353.0, abs=1.0)  # at w ~ 353
    f = path.frame(float(w[i]))
    assert math.hypot(f.x_m - 150.0, f.y_m - 300.0) < 10.0  # near (150, 300)
    assert speed.min() == pytest.approx(0.84, abs=0.005)  # |p'| from 0.84 ...
    assert speed.max() == pytest.approx(1.34, abs=0.01)  # ... to 1.34 (1.335 printed as 1.34)
    assert math.degrees(path.frame(0.0).gamma_p_rad) == pytest.approx(46.1, abs=0.05)


def test_paper_spline_min_radius_is_not_overstated() -> None:
    _, kappa, _ = paper_kappa_dense()
    r_min_dense = 1.0 / float(np.abs(kappa).max())
    assert paper_path().min_radius_m <= r_min_dense * (1.0 + 1e-4)


# --------------------------------------------------------------------------- projection


@FAST
@given(w0=st.floats(0.0, 671.18), offset=st.floats(-30.0, 30.0), guess=st.floats(-3.0, 3.0))
def test_nearest_on_paper_spline_is_orthogonal_and_global(
    w0: float, offset: float, guess: float
) -> None:
    path = paper_path()
    f0 = path.frame(w0)
    x = f0.x_m - offset * math.sin(f0.gamma_p_rad)
    y = f0.y_m + offset * math.cos(f0.gamma_p_rad)
    w_star = path.nearest(x, y)
    f = path.frame(w_star)
    x_e, y_e = errors(f, x, y)
    assert abs(x_e) < 1e-6  # orthogonal projection
    dist = math.hypot(f.x_m - x, f.y_m - y)
    assert dist == pytest.approx(abs(y_e), abs=1e-9)
    _, xd, yd = paper_dense()
    brute = float(np.min(np.hypot(xd - x, yd - y)))
    assert dist <= brute + 1e-6  # global: no sampled point is nearer
    assert dist <= abs(offset) + 1e-6  # never worse than the generating point
    # Newton projection from a nearby guess converges to the same point (1e-6 in w).
    w_proj = project(path, x, y, w_star + guess)
    assert w_proj == pytest.approx(w_star, abs=1e-6)


def test_project_stays_put_inside_centre_of_curvature() -> None:
    # Far inside the tightest turn (beyond the centre of curvature) 1 - kappa y_e <= 0: no step.
    path = paper_path()
    w0 = 353.24
    f0 = path.frame(w0)
    side = -400.0  # kappa < 0 there, so the centre of curvature is on the -n side
    x = f0.x_m - side * math.sin(f0.gamma_p_rad)
    y = f0.y_m + side * math.cos(f0.gamma_p_rad)
    assert f0.kappa_per_m < 0.0
    assert project(path, x, y, w0) == w0


# --------------------------------------------------------------------------- tangent extensions


def test_point_behind_start_projects_onto_extension() -> None:
    path = paper_path()
    f0 = path.frame(0.0)
    x = f0.x_m - 7.0 * math.cos(f0.gamma_p_rad)
    y = f0.y_m - 7.0 * math.sin(f0.gamma_p_rad)
    w = path.nearest(x, y)
    assert w < 0.0
    assert w == pytest.approx(-7.0 / f0.ds_dw, abs=1e-9)
    f = path.frame(w)
    assert math.hypot(f.x_m - x, f.y_m - y) < 1e-9  # the point is on the straight extension
    assert f.kappa_per_m == 0.0
    assert f.gamma_p_rad == f0.gamma_p_rad
    assert f.ds_dw == f0.ds_dw
    assert path.arc_length(w) == pytest.approx(-7.0, abs=1e-9)
    # Off to the side of the extension: still projects there, with the lateral offset as y_e.
    x2, y2 = x - 3.0 * math.sin(f0.gamma_p_rad), y + 3.0 * math.cos(f0.gamma_p_rad)
    w2 = path.nearest(x2, y2)
    x_e, y_e = errors(path.frame(w2), x2, y2)
    assert w2 == pytest.approx(w, abs=1e-9)
    assert abs(x_e) < 1e-9
    assert y_e == pytest.approx(3.0, abs=1e-9)


def test_point_past_end_projects_onto_extension() -> None:
    path = paper_path()
    fe = path.frame(path.w_end)
    x = fe.x_m + 7.0 * math.cos(fe.gamma_p_rad)
    y = fe.y_m + 7.0 * math.sin(fe.gamma_p_rad)
    w = path.nearest(x, y)
    assert w > path.w_end
    assert w == pytest.approx(path.w_end + 7.0 / fe.ds_dw, abs=1e-9)
    f = path.frame(w)
    assert math.hypot(f.x_m - x, f.y_m - y) < 1e-9
    assert f.kappa_per_m == 0.0
    assert f.gamma_p_rad == fe.gamma_p_rad
    assert path.arc_length(w) == pytest.approx(path.length_m + 7.0, abs=1e-9)
    # The extension is the tangent line, not the cubic: the cubic would bend away.
    _, cs = reference(np.array(PAPER_WAYPOINTS))
    cubic = cs(w)
    assert math.hypot(cubic[0] - f.x_m, cubic[1] - f.y_m) > 1e-3


@pytest.mark.parametrize("at", ["start", "end"])
def test_frames_continuous_across_path_ends(at: str) -> None:
    path = paper_path()
    w_join = 0.0 if at == "start" else path.w_end
    for h in (1e-3, 1e-6):
        a, b = path.frame(w_join - h), path.frame(w_join + h)
        # Position and tangent continuous: jumps are O(h) (|p'| < 1.4, |kappa| |p'| < 0.012).
        assert math.hypot(a.x_m - b.x_m, a.y_m - b.y_m) <= 1.4 * 2 * h * (1 + 1e-6)
        assert angle_diff(a.gamma_p_rad, b.gamma_p_rad) <= 0.012 * 2 * h
        assert a.ds_dw == pytest.approx(b.ds_dw, abs=0.05 * 2 * h)
    # Direction of travel is the same on both sides of the joint.
    a, b = path.frame(w_join - 1.0), path.frame(w_join + 1.0)
    ahead, _ = errors(PathFrame(a.x_m, a.y_m, b.gamma_p_rad, 0.0, 1.0), b.x_m, b.y_m)
    assert ahead == pytest.approx(math.hypot(b.x_m - a.x_m, b.y_m - a.y_m), rel=1e-4)


# --------------------------------------------------------------------------- straight path


@FAST
@given(
    start=st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3)),
    heading=st.floats(-math.pi, math.pi),
    length=st.floats(1.0, 2e3),
    point=st.tuples(st.floats(-3e3, 3e3), st.floats(-3e3, 3e3)),
)
def test_straight_nearest_closed_form(
    start: tuple[float, float], heading: float, length: float, point: tuple[float, float]
) -> None:
    end = (start[0] + length * math.cos(heading), start[1] + length * math.sin(heading))
    path = StraightPath(start, end)
    assert path.w_end == pytest.approx(length, rel=1e-12)
    assert angle_diff(path.frame(0.0).gamma_p_rad, heading) < 1e-9
    w = path.nearest(*point)
    f = path.frame(w)
    assert f.kappa_per_m == 0.0 and f.ds_dw == 1.0
    x_e, y_e = errors(f, *point)
    assert abs(x_e) < 1e-9 * (1.0 + abs(w))  # orthogonal
    # |y_e| is the distance to the (infinite) line: cross product / |d|.
    dx, dy = end[0] - start[0], end[1] - start[1]
    cross = (dx * (point[1] - start[1]) - dy * (point[0] - start[0])) / math.hypot(dx, dy)
    assert y_e == pytest.approx(cross, abs=1e-8)
    # Newton projection agrees with the closed form from any guess in one step.
    assert project(path, *point, w + 123.0) == pytest.approx(w, abs=1e-8)
    assert path.arc_length(w) == w


def test_errors_sign_convention() -> None:
    # docs/method.md §1: n = [-sin g, cos g], y_e = (p - p_p).n: along +x, a point at +y has y_e >
    # 0.
    east = StraightPath((0.0, 0.0), (100.0, 0.0))
    w = east.nearest(10.0, 5.0)
    assert w == 10.0
    assert errors(east.frame(w), 10.0, 5.0) == (0.0, 5.0)
    assert errors(east.frame(0.0), 10.0, 5.0) == (10.0, 5.0)  # ahead of the frame: x_e > 0
    assert errors(east.frame(w), 10.0, -5.0)[1] == -5.0
    # Along +y, n = [-1, 0]: a point at -x is on the +n side.
    north = StraightPath((0.0, 0.0), (0.0, 100.0))
    x_e, y_e = errors(north.frame(20.0), -4.0, 25.0)
    assert x_e == pytest.approx(5.0, abs=1e-12)
    assert y_e == pytest.approx(4.0, abs=1e-12)
    with pytest.raises(ValueError):
        StraightPath((1.0, 2.0), (1.0, 2.0))


# --------------------------------------------------------------------------- offset path


def fd_frame(path: OffsetPath, w: float, h: float) -> tuple[float, float, float]:
    """(gamma, kappa, |p'|) from central differences of the offset path's points."""
    pm, p0, pp = (np.array([path.frame(v).x_m, path.frame(v).y_m]) for v in (w - h, w, w + h))
    d1 = (pp - pm) / (2 * h)
    d2 = (pp - 2 * p0 + pm) / (h * h)
    speed = float(np.hypot(*d1))
    return (
        math.atan2(d1[1], d1[0]),
        float(d1[0] * d2[1] - d1[1] * d2[0]) / speed**3,
        speed,
    )


@pytest.mark.parametrize("lat", [-60.0, -20.0, 15.0, 80.0])
def test_offset_path_geometry_against_finite_differences(lat: float) -> None:
    base = paper_path()
    off = OffsetPath(base, lat)
    assert off.w_start == base.w_start and off.w_end == base.w_end
    for w in np.linspace(2.0, base.w_end - 2.0, 37):
        f, fl = base.frame(float(w)), off.frame(float(w))
        # Frame point at distance |l| along n (1e-9 m), same tangent.
        n = (-math.sin(f.gamma_p_rad), math.cos(f.gamma_p_rad))
        assert fl.x_m - f.x_m == pytest.approx(lat * n[0], abs=1e-9)
        assert fl.y_m - f.y_m == pytest.approx(lat * n[1], abs=1e-9)
        assert fl.gamma_p_rad == f.gamma_p_rad
        scale = 1.0 - lat * f.kappa_per_m
        assert fl.kappa_per_m == pytest.approx(f.kappa_per_m / scale, rel=1e-12)
        assert fl.ds_dw == pytest.approx(f.ds_dw * scale, rel=1e-12)
        gamma_fd, kappa_fd, speed_fd = fd_frame(off, float(w), 1e-2)
        # h = 1e-2: truncation O(h^2) and round-off ~1e-9; tolerances 1e-6 in |p'| and angle,
        # 1e-6 1/m in curvature (curvatures are ~1e-2 1/m).
        assert fl.ds_dw == pytest.approx(speed_fd, abs=1e-6)
        assert angle_diff(fl.gamma_p_rad, gamma_fd) < 1e-6
        assert fl.kappa_per_m == pytest.approx(kappa_fd, abs=1e-6)


@FAST
@given(w0=st.floats(0.0, 671.18), offset=st.floats(-20.0, 20.0), lat=st.floats(-60.0, 60.0))
def test_offset_nearest_is_orthogonal(w0: float, offset: float, lat: float) -> None:
    off = OffsetPath(paper_path(), lat)
    f0 = off.frame(w0)
    x = f0.x_m - offset * math.sin(f0.gamma_p_rad)
    y = f0.y_m + offset * math.cos(f0.gamma_p_rad)
    w = off.nearest(x, y)
    x_e, y_e = errors(off.frame(w), x, y)
    assert abs(x_e) < 1e-6
    assert abs(y_e) <= abs(offset) + 1e-6


@pytest.mark.parametrize("lat", [-200.0, -120.0, 118.0, 120.0, 500.0])
def test_offset_beyond_min_radius_raises(lat: float) -> None:
    with pytest.raises(ValueError, match="lateral offset"):
        OffsetPath(paper_path(), lat)


def test_offset_just_inside_true_min_radius_raises() -> None:
    with pytest.raises(ValueError):
        OffsetPath(paper_path(), -117.5)


def test_offset_on_straight_path_any_offset() -> None:
    line = StraightPath((0.0, 0.0), (100.0, 0.0))
    off = OffsetPath(line, -1e4)
    f = off.frame(10.0)
    assert (f.x_m, f.y_m, f.kappa_per_m, f.ds_dw) == (10.0, -1e4, 0.0, 1.0)
    assert off.nearest(50.0, 3.0) == pytest.approx(50.0, abs=1e-9)


# --------------------------------------------------------------------------- PathSpec


def test_build_path_kinds() -> None:
    line = build_path(PathSpec(((0.0, 0.0), (10.0, 0.0))))
    assert isinstance(line, StraightPath)
    assert line.w_end == 10.0
    spline = build_path(PathSpec(PAPER_WAYPOINTS))
    assert isinstance(spline, SplinePath)
    assert spline.w_end == pytest.approx(671.18, abs=0.005)
    assert isinstance(build_path(PathSpec(PAPER_WAYPOINTS[:3], kind="spline")), SplinePath)
    assert isinstance(build_path(PathSpec(PAPER_WAYPOINTS[:2], kind="line")), StraightPath)


@pytest.mark.parametrize("waypoints", [(), ((1.0, 2.0),)])
def test_pathspec_needs_two_waypoints(waypoints: tuple[tuple[float, float], ...]) -> None:
    with pytest.raises(ValueError, match="waypoints"):
        PathSpec(waypoints)


@pytest.mark.parametrize(
    "waypoints",
    [
        ((0.0, 0.0), (0.0, 0.0)),
        ((0.0, 0.0), (5.0, 5.0), (5.0, 5.0), (10.0, 0.0)),
        ((0.0, 0.0), (5.0, 5.0), (10.0, 0.0), (10.0, 0.0)),
    ],
)
def test_pathspec_rejects_repeated_consecutive_waypoints(
    waypoints: tuple[tuple[float, float], ...],
) -> None:
    with pytest.raises(ValueError, match="waypoints"):
        PathSpec(waypoints)


def test_pathspec_kind_mismatch_and_spline_constructor_checks() -> None:
    with pytest.raises(ValueError, match="waypoints"):
        PathSpec(PAPER_WAYPOINTS[:3], kind="line")
    with pytest.raises(ValueError, match="waypoints"):
        PathSpec(PAPER_WAYPOINTS[:2], kind="spline")
    with pytest.raises(ValueError):
        SplinePath(PAPER_WAYPOINTS[:2])
    with pytest.raises(ValueError):
        SplinePath(((0.0, 0.0), (1.0, 1.0), (1.0, 1.0)))


# ---- legs: straight legs joined by arcs --------------------------------------------------------


def _dense(path: LegsPath, n: int = 20001) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ws = np.linspace(path.w_start, path.w_end, n)
    frames = [path.frame(float(w)) for w in ws]
    return ws, np.array([f.x_m for f in frames]), np.array([f.y_m for f in frames])


def test_legs_path_is_continuous_through_waypoints_corners_and_its_nearest_is_global() -> None:
    wps = [(0.0, -150.0), (0.0, 0.0), (40.0, 69.3), (40.0, 1000.0), (-200.0, 1000.0)]
    path = LegsPath(wps, 10.0)
    ws, xs, ys = _dense(path)
    step = np.hypot(np.diff(xs), np.diff(ys))
    assert step.max() == pytest.approx(ws[1] - ws[0], rel=1e-6)  # unit speed, no jumps
    gammas = np.unwrap([path.frame(float(w)).gamma_p_rad for w in ws])
    assert np.abs(np.diff(gammas)).max() < 0.01  # the heading never jumps
    assert path.min_radius_m == 10.0
    # The straight parts lie on the legs: the middle of each leg is on the segment.
    for (ax, ay), (bx, by) in itertools.pairwise(wps):
        w = path.nearest(0.5 * (ax + bx), 0.5 * (ay + by))
        f = path.frame(w)
        assert math.hypot(f.x_m - 0.5 * (ax + bx), f.y_m - 0.5 * (ay + by)) < 1e-6
    rng = np.random.default_rng(3)
    for x, y in rng.uniform((-260.0, -200.0), (90.0, 1060.0), size=(300, 2)):
        w = path.nearest(float(x), float(y))
        f = path.frame(w)
        brute = float(np.min(np.hypot(xs - x, ys - y)))
        assert math.hypot(x - f.x_m, y - f.y_m) <= brute + 1e-6


def test_legs_corner_radius_shrinks_where_the_legs_are_short() -> None:
    path = LegsPath([(0.0, 0.0), (0.0, 10.0), (10.0, 10.0)], 50.0)
    # A right angle between two 10 m legs holds at most a 5 m radius (half of each leg).
    assert path.min_radius_m == pytest.approx(5.0)
    assert build_path(
        PathSpec(((0.0, 0.0), (0.0, 10.0), (10.0, 10.0)), "legs", 50.0)
    ).min_radius_m == pytest.approx(5.0)
