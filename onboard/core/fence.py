"""The geofence: the allowed area, its signed distance, and the layered response. Pure.

Anchors: ArduPilot's AC_Fence (inclusion and exclusion polygons and circles, a margin, actions,
a pre-arm check) and MOOS-IvP's OpRegion (a soft zone that steers back in, a hard zone that
stops).

Allowed area = the intersection of every inclusion zone minus the union of the exclusion zones,
in the local NED frame (x north, y east) of the boat's datum. Its signed distance sd(p) is
positive inside (the distance to the nearest boundary) and negative outside:

    sd(p) = min( min_i sd_incl_i(p), min_e -sd_excl_e(p) )

(exact inside the area, where it matters; a lower bound of the true distance outside).

Layers, worst first (each named in the status and announced once on entry and once on exit):
- `give-up`: more than `give_up_distance_m` outside: neutral thrust and a loud alarm;
- `breach`: outside: the configured action, `return` (steer to the nearest point `margin_m`
  inside at `return_speed_mps`, then keep station there against the current), `hold` (neutral
  thrust: in a current the boat drifts further out; prefer `return`), or `report`;
- `margin`: inside the margin band, or the predicted position (now + ground velocity x horizon
  + the stopping distance along the track) inside the band or outside: `return`'s station-keeping
  target replaces the path until the path's own prediction is clear again (with hysteresis);
- `clear`: path following (or the formation) as usual.

Station keeping for an under-actuated boat (docs/method.md §2): a ground velocity towards the
target, v_d = k (target - p) capped at the return speed, needs the water velocity v_r = v_d - V_c;
the heading is its direction and the surge its magnitude. At the target that is bow into the current
at the current's speed.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from onboard.core.control import LimitsConfig
from onboard.core.estimate import NavState
from onboard.core.geo import LocalFrame
from onboard.core.schema import num
from onboard.core.vessel import VesselParams

Point = tuple[float, float]
Layer = Literal["clear", "margin", "breach", "give-up"]
LAYER_RANK: dict[str, int] = {"clear": 0, "margin": 1, "breach": 2, "give-up": 3}


# ---- configuration ----------------------------------------------------------------------------


@dataclass(frozen=True)
class PolygonZone:
    """A polygon of [lat_deg, lon_deg] vertices (not closed: the last joins the first)."""

    points: tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class CircleZone:
    center: tuple[float, float]  # [lat_deg, lon_deg]
    radius_m: float = num(gt=0.0, max=1e6, unit="m")


@dataclass(frozen=True)
class FenceConfig:
    """`fence:` in a ship or fleet file. Zones in latitude/longitude, or from a QGC .plan."""

    inclusion_polygons: tuple[PolygonZone, ...] = ()
    inclusion_circles: tuple[CircleZone, ...] = ()
    exclusion_polygons: tuple[PolygonZone, ...] = ()
    exclusion_circles: tuple[CircleZone, ...] = ()
    plan_file: str = ""  # QGroundControl .plan; its geoFence zones are added to the above
    margin_m: float = num(default=20.0, gt=0.0, max=10_000.0, unit="m")
    hysteresis_m: float = num(default=5.0, min=0.0, max=1000.0, unit="m")
    horizon_s: float = num(default=10.0, min=0.0, max=600.0, unit="s")
    action: Literal["return", "hold", "report"] = "return"
    return_speed_mps: float = num(default=1.0, gt=0.0, max=20.0, unit="m/s")
    station_gain_per_s: float = num(default=0.1, gt=0.0, max=10.0, unit="1/s")
    give_up_distance_m: float = num(default=200.0, gt=0.0, unit="m")
    path_outside: Literal["refuse", "warn"] = "refuse"  # the boat's own path leaves the area
    # `fc`: the zones are the flight controller's fence (docs/ground-station.md); none here.
    source: Literal["file", "fc"] = "file"

    def __post_init__(self) -> None:
        if self.source == "fc" and (
            self.inclusion_polygons or self.inclusion_circles or self.exclusion_polygons
            or self.exclusion_circles or self.plan_file
        ):  # fmt: skip
            raise ValueError("source: fc takes the zones from the FC; give none here")

    @property
    def enabled(self) -> bool:
        return self.source == "fc" or bool(
            self.inclusion_polygons
            or self.inclusion_circles
            or self.exclusion_polygons
            or self.exclusion_circles
            or self.plan_file
        )


class FenceError(ValueError):
    """An invalid fence, or a start-up check that fails: one line saying why."""


@dataclass(frozen=True, slots=True)
class PlanZones:
    """The zones of a QGroundControl .plan file's geoFence section."""

    inclusion_polygons: tuple[PolygonZone, ...] = ()
    inclusion_circles: tuple[CircleZone, ...] = ()
    exclusion_polygons: tuple[PolygonZone, ...] = ()
    exclusion_circles: tuple[CircleZone, ...] = ()


def parse_plan_zones(text: str, source: str) -> PlanZones:
    """The geoFence section of a QGroundControl .plan file's text (JSON, version 2).

    geoFence.polygons: [{"inclusion": bool, "polygon": [[lat, lon], ...], "version": 1}],
    geoFence.circles: [{"inclusion": bool, "circle": {"center": [lat, lon], "radius": m}}].
    """
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise FenceError(f"cannot read QGC plan {source!r}: {exc}") from exc
    fence = doc.get("geoFence") if isinstance(doc, dict) else None
    if not isinstance(fence, dict):
        raise FenceError(f"{source}: no geoFence section (is it a QGroundControl .plan?)")
    inc_p: list[PolygonZone] = []
    exc_p: list[PolygonZone] = []
    inc_c: list[CircleZone] = []
    exc_c: list[CircleZone] = []
    where = "polygons"
    try:
        for item in fence.get("polygons", []):
            pts = tuple((float(a), float(b)) for a, b in item["polygon"])
            (inc_p if item.get("inclusion", True) else exc_p).append(PolygonZone(pts))
        where = "circles"
        for item in fence.get("circles", []):
            c = item["circle"]
            lat, lon = (float(v) for v in c["center"])
            zone = CircleZone((lat, lon), float(c["radius"]))
            (inc_c if item.get("inclusion", True) else exc_c).append(zone)
    except (KeyError, TypeError, ValueError) as exc:
        raise FenceError(f"{source}: a geoFence {where} entry is malformed ({exc!r})") from exc
    return PlanZones(tuple(inc_p), tuple(inc_c), tuple(exc_p), tuple(exc_c))


# ---- geometry (local NED metres) ---------------------------------------------------------------


class Polygon:
    """A simple polygon: signed distance (+ inside) by nearest edge and even-odd crossing."""

    def __init__(self, vertices: Sequence[Point]) -> None:
        pts = np.asarray(vertices, dtype=float)
        self.vertices = pts
        self.ax, self.ay = pts[:, 0].copy(), pts[:, 1].copy()
        nxt = np.roll(pts, -1, axis=0)
        self.bx, self.by = nxt[:, 0].copy(), nxt[:, 1].copy()
        self.dx, self.dy = self.bx - self.ax, self.by - self.ay
        self.len2 = np.maximum(self.dx**2 + self.dy**2, 1e-300)
        self.lo = pts.min(axis=0)
        self.hi = pts.max(axis=0)
        # Crossing test: x_cross > x  <=>  px dy < py dx when dy > 0 (flipped if dy < 0).
        self._up = self.dy > 0.0

    @property
    def area_m2(self) -> float:
        return 0.5 * abs(float(np.sum(self.ax * self.by - self.bx * self.ay)))

    def contains(self, x: float, y: float) -> bool:
        return self.signed_distance(x, y) > 0.0

    def boundary_distance(self, x: float, y: float) -> float:
        return abs(self.signed_distance(x, y))

    def bbox_distance(self, x: float, y: float) -> float:
        """Distance to the bounding box (0 inside it): a lower bound of the boundary distance
        for a point outside the polygon."""
        dx = max(self.lo[0] - x, 0.0, x - self.hi[0])
        dy = max(self.lo[1] - y, 0.0, y - self.hi[1])
        return math.hypot(dx, dy)

    def signed_distance(self, x: float, y: float) -> float:
        """Nearest-edge distance, positive inside (even-odd crossing count), in one pass."""
        px, py = x - self.ax, y - self.ay
        t = np.clip((px * self.dx + py * self.dy) / self.len2, 0.0, 1.0)
        ex, ey = px - t * self.dx, py - t * self.dy
        d = math.sqrt(float(np.min(ex * ex + ey * ey)))
        # Crossing count of a ray towards +x: edges straddling y whose crossing is right of x.
        straddle = (self.ay > y) != (self.by > y)
        cross = px * self.dy < py * self.dx  # sign test, no division
        inside = int(np.count_nonzero(straddle & (cross == self._up))) % 2 == 1
        return d if inside else -d


class Circle:
    def __init__(self, cx: float, cy: float, radius_m: float) -> None:
        self.cx, self.cy, self.r = cx, cy, radius_m

    def signed_distance(self, x: float, y: float) -> float:
        return self.r - math.hypot(x - self.cx, y - self.cy)

    def contains(self, x: float, y: float) -> bool:
        return self.signed_distance(x, y) > 0.0


Zone = Polygon | Circle


def segments_intersect(p1: Point, p2: Point, q1: Point, q2: Point) -> bool:
    """Proper or touching intersection of two closed segments."""

    def orient(a: Point, b: Point, c: Point) -> float:
        return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])

    def on(a: Point, b: Point, c: Point) -> bool:
        return min(a[0], b[0]) <= c[0] <= max(a[0], b[0]) and min(a[1], b[1]) <= c[1] <= max(
            a[1], b[1]
        )

    d1, d2 = orient(q1, q2, p1), orient(q1, q2, p2)
    d3, d4 = orient(p1, p2, q1), orient(p1, p2, q2)
    if ((d1 > 0 > d2) or (d1 < 0 < d2)) and ((d3 > 0 > d4) or (d3 < 0 < d4)):
        return True
    return (
        (d1 == 0 and on(q1, q2, p1))
        or (d2 == 0 and on(q1, q2, p2))
        or (d3 == 0 and on(p1, p2, q1))
        or (d4 == 0 and on(p1, p2, q2))
    )


def polygon_problem(vertices: Sequence[Point]) -> str | None:
    """Why a polygon is not a usable fence (None if it is)."""
    n = len(vertices)
    if n < 3:
        return f"a polygon needs at least three vertices (got {n})"
    if not all(math.isfinite(c) for p in vertices for c in p):
        return "a vertex is not a finite number"
    for i in range(n):
        a1, a2 = vertices[i], vertices[(i + 1) % n]
        for j in range(i + 1, n):
            if j == i or (j + 1) % n == i or j == (i + 1) % n:
                continue  # adjacent edges share a vertex
            if segments_intersect(a1, a2, vertices[j], vertices[(j + 1) % n]):
                return f"the polygon intersects itself (edges {i} and {j})"
    if Polygon(vertices).area_m2 < 1.0:
        return "the polygon has (almost) zero area"
    return None


@dataclass
class AllowedArea:
    """The intersection of the inclusion zones minus the exclusion zones (local NED)."""

    inclusions: list[Zone] = field(default_factory=list)
    exclusions: list[Zone] = field(default_factory=list)

    def signed_distance(self, x: float, y: float) -> float:
        sd = math.inf
        for z in self.inclusions:
            sd = min(sd, z.signed_distance(x, y))
        for z in self.exclusions:
            # Outside an exclusion's bounding box its -sd is at least the box distance: skip it
            # when that cannot lower the minimum (most ticks, most zones).
            if isinstance(z, Polygon) and z.bbox_distance(x, y) >= sd:
                continue
            sd = min(sd, -z.signed_distance(x, y))
        return sd

    def inward_normal(self, x: float, y: float, step_m: float = 0.5) -> Point:
        """Unit vector of steepest increase of sd (central differences)."""
        gx = self.signed_distance(x + step_m, y) - self.signed_distance(x - step_m, y)
        gy = self.signed_distance(x, y + step_m) - self.signed_distance(x, y - step_m)
        n = math.hypot(gx, gy)
        return (gx / n, gy / n) if n > 1e-9 else (0.0, 0.0)

    def point_inside(self, x: float, y: float, depth_m: float, iterations: int = 8) -> Point:
        """A point about `depth_m` inside, reached from (x, y) along the inward gradient."""
        px, py = x, y
        for _ in range(iterations):
            sd = self.signed_distance(px, py)
            if abs(sd - depth_m) < 0.05:
                break
            nx, ny = self.inward_normal(px, py)
            if nx == 0.0 and ny == 0.0:
                break
            px += (depth_m - sd) * nx
            py += (depth_m - sd) * ny
        return px, py

    def bounds(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) of the inclusion zones."""
        xs: list[float] = []
        ys: list[float] = []
        for z in self.inclusions:
            if isinstance(z, Polygon):
                xs += [float(z.lo[0]), float(z.hi[0])]
                ys += [float(z.lo[1]), float(z.hi[1])]
            else:
                xs += [z.cx - z.r, z.cx + z.r]
                ys += [z.cy - z.r, z.cy + z.r]
        return min(xs), min(ys), max(xs), max(ys)

    def has_interior(self, samples: int = 60) -> bool:
        """Whether any point of the inclusion's bounding box is inside (a grid search)."""
        x0, y0, x1, y1 = self.bounds()
        for i in range(samples + 1):
            for j in range(samples + 1):
                x = x0 + (x1 - x0) * i / samples
                y = y0 + (y1 - y0) * j / samples
                if self.signed_distance(x, y) > 0.0:
                    return True
        return False


def build_area(cfg: FenceConfig, frame: LocalFrame, plan: PlanZones | None = None) -> AllowedArea:
    """The allowed area of a fence config (and the zones of its plan file, read by the caller)
    in a boat's local frame; FenceError if invalid."""
    plan = plan or PlanZones()
    inc_p = [*cfg.inclusion_polygons, *plan.inclusion_polygons]
    inc_c = [*cfg.inclusion_circles, *plan.inclusion_circles]
    exc_p = [*cfg.exclusion_polygons, *plan.exclusion_polygons]
    exc_c = [*cfg.exclusion_circles, *plan.exclusion_circles]
    if not (inc_p or inc_c):
        raise FenceError("the fence has no inclusion zone (the boat would be allowed nowhere)")
    area = AllowedArea()
    for kind, polys, circles, target in (
        ("inclusion", inc_p, inc_c, area.inclusions),
        ("exclusion", exc_p, exc_c, area.exclusions),
    ):
        for k, poly in enumerate(polys):
            for lat, lon in poly.points:
                if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                    raise FenceError(f"{kind} polygon {k}: ({lat}, {lon}) is not a lat/lon")
            local = [frame.to_ned(lat, lon) for lat, lon in poly.points]
            problem = polygon_problem(local)
            if problem is not None:
                raise FenceError(f"{kind} polygon {k}: {problem}")
            target.append(Polygon(local))
        for circle in circles:
            cx, cy = frame.to_ned(*circle.center)
            target.append(Circle(cx, cy, circle.radius_m))
    if not area.has_interior():
        raise FenceError("the allowed area is empty (the exclusions cover the inclusion)")
    return area


# ---- the layered response ----------------------------------------------------------------------


def stopping_distance_m(
    u_mps: float, m11: float, d11: float, b11: float, reverse_thrust_n: float
) -> float:
    """Distance to stop from surge u with full reverse thrust, linear surge damping:
    m11 u_dot = -d11 u - b11 T  =>  s = (m11/d11) [u - (b11 T/d11) ln(1 + d11 u / (b11 T))]."""
    if u_mps <= 0.0:
        return 0.0
    k = b11 * max(reverse_thrust_n, 1e-6)
    return (m11 / d11) * (u_mps - (k / d11) * math.log1p(d11 * u_mps / k))


@dataclass(frozen=True, slots=True)
class FenceInput:
    """What the guard needs each tick (local NED, ground and current velocities)."""

    x_m: float
    y_m: float
    vg_x_mps: float
    vg_y_mps: float
    current_x_mps: float
    current_y_mps: float
    stopping_distance_m: float
    path_course_rad: float  # the course path following wants (for the release test)
    path_speed_mps: float  # and its speed through the water


def fence_input(
    nav: NavState,
    vessel: VesselParams,
    limits: LimitsConfig,
    path_course_rad: float,
    path_speed_mps: float,
) -> FenceInput:
    """The guard's input from the navigation state: the stopping distance with full reverse
    thrust (the forward limit where no reverse one is set) from the hull's surge model."""
    reverse_n = limits.max_reverse_surge_force_n or limits.max_surge_force_n or 1.0
    stop_m = stopping_distance_m(
        max(nav.u_mps, 0.0), vessel.mass.m11, vessel.damping.d11, vessel.input.b11, reverse_n
    )
    return FenceInput(
        nav.x_m, nav.y_m, nav.vg_x_mps, nav.vg_y_mps, nav.current_x_mps, nav.current_y_mps,
        stop_m, path_course_rad, path_speed_mps,
    )  # fmt: skip


@dataclass(frozen=True, slots=True)
class FenceCommand:
    """Replaces path following while the fence has priority."""

    neutral: bool  # hold / give-up: no thrust at all
    psi_d_rad: float
    u_mps: float


@dataclass(frozen=True, slots=True)
class FenceState:
    layer: Layer
    margin_m: float  # signed distance now (+ inside)
    predicted_margin_m: float
    command: FenceCommand | None  # None: path following has the helm
    target: Point | None


class FenceGuard:
    """Per tick: the layer, and the command that overrides guidance when the fence has priority."""

    def __init__(self, area: AllowedArea, cfg: FenceConfig) -> None:
        self.area = area
        self.cfg = cfg
        self.layer: Layer = "clear"
        self._target: Point | None = None
        self._psi_last = 0.0

    def _predicted(self, x: float, y: float, vx: float, vy: float, stop_m: float) -> float:
        h = self.cfg.horizon_s
        speed = math.hypot(vx, vy)
        ahead = (stop_m / speed) if speed > 1e-6 else 0.0
        return self.area.signed_distance(x + vx * (h + ahead), y + vy * (h + ahead))

    def update(self, f: FenceInput) -> FenceState:
        cfg = self.cfg
        sd = self.area.signed_distance(f.x_m, f.y_m)
        sd_pred = self._predicted(f.x_m, f.y_m, f.vg_x_mps, f.vg_y_mps, f.stopping_distance_m)
        if sd < -cfg.give_up_distance_m:
            layer: Layer = "give-up"
        elif sd < 0.0:
            layer = "breach"
        elif sd < cfg.margin_m or sd_pred < cfg.margin_m:
            layer = "margin"
        elif self.layer in ("margin", "breach"):
            # Release only when following the path again would stay clear: the path's own
            # course and speed (plus the current), not the station-keeping motion.
            vx = f.path_speed_mps * math.cos(f.path_course_rad) + f.current_x_mps
            vy = f.path_speed_mps * math.sin(f.path_course_rad) + f.current_y_mps
            stop = f.stopping_distance_m
            release = cfg.margin_m + cfg.hysteresis_m
            path_pred = self._predicted(f.x_m, f.y_m, vx, vy, stop)
            layer = "clear" if sd >= release and path_pred >= release else "margin"
        else:
            layer = "clear"
        if layer == "clear":
            self._target = None
        elif self._target is None or self.area.signed_distance(*self._target) < cfg.margin_m:
            # Hold a point inside the margin band, nearest to where the boat is now.
            self._target = self.area.point_inside(f.x_m, f.y_m, cfg.margin_m + cfg.hysteresis_m)
        self.layer = layer
        return FenceState(layer, sd, sd_pred, self._command(layer, f), self._target)

    def _command(self, layer: Layer, f: FenceInput) -> FenceCommand | None:
        cfg = self.cfg
        if layer == "clear" or (layer == "breach" and cfg.action == "report"):
            return None
        if layer == "give-up" or (layer == "breach" and cfg.action == "hold"):
            return FenceCommand(True, self._psi_last, 0.0)
        assert self._target is not None
        tx, ty = self._target
        cmd = station_keeping(
            tx - f.x_m, ty - f.y_m, f.current_x_mps, f.current_y_mps,
            cfg.station_gain_per_s, cfg.return_speed_mps, self._psi_last,
        )  # fmt: skip
        self._psi_last = cmd.psi_d_rad
        return cmd


def station_keeping(
    dx_m: float,
    dy_m: float,
    current_x_mps: float,
    current_y_mps: float,
    gain_per_s: float,
    max_speed_mps: float,
    psi_last_rad: float,
) -> FenceCommand:
    """Station keeping: towards a point (dx, dy away) at gain x distance over ground, capped,
    steered through the water as the desired ground velocity minus the current. Below 5 cm/s
    through the water the last heading is kept (the fence's return and an operator's pause)."""
    vdx, vdy = gain_per_s * dx_m, gain_per_s * dy_m
    speed = math.hypot(vdx, vdy)
    if speed > max_speed_mps:
        vdx, vdy = vdx * max_speed_mps / speed, vdy * max_speed_mps / speed
    vrx, vry = vdx - current_x_mps, vdy - current_y_mps
    u = math.hypot(vrx, vry)
    psi = math.atan2(vry, vrx) if u > 0.05 else psi_last_rad
    return FenceCommand(False, psi, u)


def path_leaves_area(area: AllowedArea, points: Sequence[Point]) -> Point | None:
    """The first sampled point of a path outside the allowed area (None if it stays in)."""
    for x, y in points:
        if area.signed_distance(x, y) < 0.0:
            return x, y
    return None
