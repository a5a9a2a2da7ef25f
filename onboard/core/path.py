"""Paths for guidance: straight lines, C2 splines through waypoints, and lateral offsets
(docs/method.md §3).

A path is p_p(w) with parameter w in [w_start, w_end]. Guidance needs, at a given w, the point, the
tangent angle gamma_p = atan2(y', x') (docs/method.md §3.1; not arctan(y'/x')), the curvature kappa
and the parameter speed |p'| = ds/dw. Every path is extended by its tangent lines before w_start and
after w_end, so a boat that starts behind the start or runs past the end is still guided (the spline
is never extrapolated as a cubic).

Frames: any right-handed horizontal frame (x, y); in NED x is north and y east, so gamma_p is the
compass course of the path and the normal n = [-sin gamma_p, cos gamma_p] points to starboard.
"""

from __future__ import annotations

import bisect
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np


@dataclass(frozen=True, slots=True)
class PathFrame:
    """Path quantities at one parameter value (docs/method.md §3.1)."""

    x_m: float
    y_m: float
    gamma_p_rad: float  # tangent direction
    kappa_per_m: float  # signed curvature, positive turning from +x towards +y (starboard in NED)
    ds_dw: float  # |p'(w)|: arc length per unit parameter


class Path(Protocol):
    """What guidance needs from a path."""

    @property
    def w_start(self) -> float: ...

    @property
    def w_end(self) -> float: ...

    @property
    def min_radius_m(self) -> float: ...

    def frame(self, w: float) -> PathFrame: ...

    def nearest(self, x_m: float, y_m: float) -> float: ...

    def arc_length(self, w: float) -> float: ...

    def sample(self, n: int) -> tuple[np.ndarray, np.ndarray]: ...


def errors(frame: PathFrame, x_m: float, y_m: float) -> tuple[float, float]:
    """Along-track and cross-track errors (x_e, y_e) of a point (docs/method.md §3.2, paper eq.
    19)."""
    c, s = math.cos(frame.gamma_p_rad), math.sin(frame.gamma_p_rad)
    dx, dy = x_m - frame.x_m, y_m - frame.y_m
    return dx * c + dy * s, -dx * s + dy * c


def project(path: Path, x_m: float, y_m: float, w_guess: float, iterations: int = 4) -> float:
    """Orthogonal projection near w_guess by Newton steps on x_e(w) = 0.

    d x_e / dw = -|p'| (1 - kappa y_e), so each step is x_e / (|p'| (1 - kappa y_e)).
    """
    w = w_guess
    for _ in range(iterations):
        f = path.frame(w)
        x_e, y_e = errors(f, x_m, y_m)
        denom = f.ds_dw * (1.0 - f.kappa_per_m * y_e)
        if denom <= 1e-9:
            break  # inside the centre of curvature: the projection is not unique; stay put
        step = x_e / denom
        w += step
        if abs(step) < 1e-9:
            break
    return w


class StraightPath:
    """p_p(w) = p0 + w t with w arc length in [0, length] (docs/method.md §3.1)."""

    def __init__(self, start: tuple[float, float], end: tuple[float, float]) -> None:
        dx, dy = end[0] - start[0], end[1] - start[1]
        length = math.hypot(dx, dy)
        if length <= 0.0:
            raise ValueError("a straight path needs two distinct points")
        self.start = start
        self.end = end
        self._length = length
        self._gamma = math.atan2(dy, dx)
        self._c, self._s = dx / length, dy / length

    @property
    def w_start(self) -> float:
        return 0.0

    @property
    def w_end(self) -> float:
        return self._length

    @property
    def min_radius_m(self) -> float:
        return math.inf

    def frame(self, w: float) -> PathFrame:
        return PathFrame(
            self.start[0] + w * self._c, self.start[1] + w * self._s, self._gamma, 0.0, 1.0
        )

    def nearest(self, x_m: float, y_m: float) -> float:
        # Closed form on a line (docs/method.md §3.2, "Initialisation").
        return (x_m - self.start[0]) * self._c + (y_m - self.start[1]) * self._s

    def arc_length(self, w: float) -> float:
        return w

    def sample(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        w = np.linspace(0.0, self._length, max(n, 2))
        return self.start[0] + w * self._c, self.start[1] + w * self._s


def _not_a_knot_coefficients(knots: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Coefficients (a, b, c, d) per segment of the not-a-knot cubic interpolant.

    Solves the 4n x 4n system directly: interpolation at both ends of every segment, C1 and C2 at
    interior knots, and continuity of the third derivative at the first and last interior knots
    (for three points: one parabola, as scipy's CubicSpline gives).
    """
    n = len(knots) - 1
    h = np.diff(knots)
    A = np.zeros((4 * n, 4 * n))
    rhs = np.zeros(4 * n)
    row = 0
    for k in range(n):
        A[row, 4 * k] = 1.0
        rhs[row] = values[k]
        row += 1
        A[row, 4 * k : 4 * k + 4] = [1.0, h[k], h[k] ** 2, h[k] ** 3]
        rhs[row] = values[k + 1]
        row += 1
    for k in range(n - 1):  # C1 and C2 at knot k+1
        A[row, 4 * k : 4 * k + 4] = [0.0, 1.0, 2 * h[k], 3 * h[k] ** 2]
        A[row, 4 * (k + 1) + 1] = -1.0
        row += 1
        A[row, 4 * k : 4 * k + 4] = [0.0, 0.0, 2.0, 6 * h[k]]
        A[row, 4 * (k + 1) + 2] = -2.0
        row += 1
    if n == 2:
        A[row, 3] = 1.0
        A[row + 1, 7] = 1.0
    else:
        A[row, 3], A[row, 7] = 1.0, -1.0
        A[row + 1, 4 * (n - 2) + 3], A[row + 1, 4 * (n - 1) + 3] = 1.0, -1.0
    return np.linalg.solve(A, rhs).reshape(n, 4)


class SplinePath:
    """C2 parametric cubic spline through waypoints, chord-length parameter (docs/method.md §3.1
    [choice]).

    Not-a-knot ends, as scipy's CubicSpline; the parameter is cumulative chord length, not arc
    length, so every formula divides by |p'|. Arc length is tabulated for formation bookkeeping.
    """

    _SAMPLES_PER_SEGMENT = 64

    def __init__(self, waypoints: list[tuple[float, float]] | tuple[tuple[float, float], ...]):
        pts = np.asarray(waypoints, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 3:
            raise ValueError("a spline path needs at least three (x, y) waypoints")
        chords = np.hypot(np.diff(pts[:, 0]), np.diff(pts[:, 1]))
        if np.any(chords <= 0.0):
            raise ValueError("consecutive waypoints must differ")
        knots = np.concatenate([[0.0], np.cumsum(chords)])
        self.waypoints = [(float(p[0]), float(p[1])) for p in pts]
        self._knots: list[float] = [float(k) for k in knots]
        cx = _not_a_knot_coefficients(knots, pts[:, 0])
        cy = _not_a_knot_coefficients(knots, pts[:, 1])
        self._cx: list[tuple[float, float, float, float]] = [tuple(map(float, c)) for c in cx]  # type: ignore[misc]
        self._cy: list[tuple[float, float, float, float]] = [tuple(map(float, c)) for c in cy]  # type: ignore[misc]
        # Dense table of parameter -> (arc length, position) for arc length and nearest point.
        w_tab = np.linspace(0.0, knots[-1], self._SAMPLES_PER_SEGMENT * (len(knots) - 1) + 1)
        frames = [self._inside(float(w)) for w in w_tab]
        speed = np.array([f.ds_dw for f in frames])
        s_tab = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(w_tab))])
        self._w_tab = w_tab
        self._s_tab = s_tab
        self._x_tab = np.array([f.x_m for f in frames])
        self._y_tab = np.array([f.y_m for f in frames])
        kappa_max = self._max_abs_curvature(w_tab)
        self._min_radius = math.inf if kappa_max == 0.0 else 1.0 / kappa_max
        self._start = frames[0]
        self._end = frames[-1]

    def _max_abs_curvature(self, w_tab: np.ndarray) -> float:
        """max |kappa|, refined by golden-section search around each sampled local maximum.

        The offset-feasibility check (|l kappa| < 1) depends on it, so the table's sampling
        must not miss the peak.
        """

        def k_abs(w: float) -> float:
            return abs(self._inside(w).kappa_per_m)

        samples = [k_abs(float(w)) for w in w_tab]
        best = max(samples)
        inv_phi = (math.sqrt(5.0) - 1.0) / 2.0
        for i in range(1, len(samples) - 1):
            if samples[i] >= samples[i - 1] and samples[i] >= samples[i + 1]:
                a, b = float(w_tab[i - 1]), float(w_tab[i + 1])
                for _ in range(40):
                    c, d = b - inv_phi * (b - a), a + inv_phi * (b - a)
                    if k_abs(c) > k_abs(d):
                        b = d
                    else:
                        a = c
                best = max(best, k_abs(0.5 * (a + b)))
        return best

    @property
    def w_start(self) -> float:
        return 0.0

    @property
    def w_end(self) -> float:
        return self._knots[-1]

    @property
    def min_radius_m(self) -> float:
        return self._min_radius

    @property
    def length_m(self) -> float:
        return float(self._s_tab[-1])

    def _inside(self, w: float) -> PathFrame:
        k = min(max(bisect.bisect_right(self._knots, w) - 1, 0), len(self._cx) - 1)
        s = w - self._knots[k]
        ax, bx, cx, dx = self._cx[k]
        ay, by, cy, dy = self._cy[k]
        x = ax + s * (bx + s * (cx + s * dx))
        y = ay + s * (by + s * (cy + s * dy))
        x1 = bx + s * (2.0 * cx + 3.0 * s * dx)
        y1 = by + s * (2.0 * cy + 3.0 * s * dy)
        x2 = 2.0 * cx + 6.0 * s * dx
        y2 = 2.0 * cy + 6.0 * s * dy
        speed = math.hypot(x1, y1)
        # docs/method.md §3.1: gamma_p = atan2(y', x'), kappa = (x' y'' - y' x'') / |p'|^3.
        return PathFrame(x, y, math.atan2(y1, x1), (x1 * y2 - y1 * x2) / speed**3, speed)

    def frame(self, w: float) -> PathFrame:
        if w < 0.0:
            return _tangent_extension(self._start, w)
        if w > self._knots[-1]:
            return _tangent_extension(self._end, w - self._knots[-1])
        return self._inside(w)

    def nearest(self, x_m: float, y_m: float) -> float:
        """Global nearest point (docs/method.md §3.2 "Initialisation"), refined by Newton steps."""
        d2 = (self._x_tab - x_m) ** 2 + (self._y_tab - y_m) ** 2
        # Newton steps through frame() continue onto the tangent extensions, so a point behind
        # the start or past the end lands there from the nearest end sample.
        return project(self, x_m, y_m, float(self._w_tab[int(np.argmin(d2))]), iterations=8)

    def arc_length(self, w: float) -> float:
        if w < 0.0:
            return w * self._start.ds_dw
        if w > self._knots[-1]:
            return float(self._s_tab[-1]) + (w - self._knots[-1]) * self._end.ds_dw
        return float(np.interp(w, self._w_tab, self._s_tab))

    def sample(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        w = np.linspace(0.0, self._knots[-1], max(n, 2))
        frames = [self._inside(float(v)) for v in w]
        return np.array([f.x_m for f in frames]), np.array([f.y_m for f in frames])


def _tangent_extension(anchor: PathFrame, dw: float) -> PathFrame:
    """Straight continuation of a path from an end point, at the end's parameter speed."""
    ds = dw * anchor.ds_dw
    return PathFrame(
        anchor.x_m + ds * math.cos(anchor.gamma_p_rad),
        anchor.y_m + ds * math.sin(anchor.gamma_p_rad),
        anchor.gamma_p_rad,
        0.0,
        anchor.ds_dw,
    )


class OffsetPath:
    """p_l(w) = p_p(w) + l n(w): a formation slot's path (docs/method.md §3.1, "Offset path").

    Same tangent; |p_l'| = |p'| (1 - l kappa); curvature kappa / (1 - l kappa). Valid while
    |l kappa| < 1 everywhere, which the constructor checks.
    """

    def __init__(self, base: Path, lateral_offset_m: float) -> None:
        self.base = base
        self.lateral_offset_m = lateral_offset_m
        if abs(lateral_offset_m) >= base.min_radius_m:
            raise ValueError(
                f"lateral offset {lateral_offset_m:.1f} m is not feasible: the path's minimum "
                f"radius is {base.min_radius_m:.1f} m (need |l kappa| < 1)"
            )

    @property
    def w_start(self) -> float:
        return self.base.w_start

    @property
    def w_end(self) -> float:
        return self.base.w_end

    @property
    def min_radius_m(self) -> float:
        return self.base.min_radius_m - abs(self.lateral_offset_m)

    def frame(self, w: float) -> PathFrame:
        f = self.base.frame(w)
        offset = self.lateral_offset_m
        scale = 1.0 - offset * f.kappa_per_m
        return PathFrame(
            f.x_m - offset * math.sin(f.gamma_p_rad),
            f.y_m + offset * math.cos(f.gamma_p_rad),
            f.gamma_p_rad,
            f.kappa_per_m / scale,
            f.ds_dw * scale,
        )

    def nearest(self, x_m: float, y_m: float) -> float:
        return project(self, x_m, y_m, self.base.nearest(x_m, y_m), iterations=8)

    def arc_length(self, w: float) -> float:
        # Formation bookkeeping measures along-track progress on the reference path (docs/method.md
        # §6.1).
        return self.base.arc_length(w)

    def sample(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        w = np.linspace(self.w_start, self.w_end, max(n, 2))
        frames = [self.frame(float(v)) for v in w]
        return np.array([f.x_m for f in frames]), np.array([f.y_m for f in frames])


class LegsPath:
    """Straight legs between waypoints joined by circular arcs (docs/method.md §3.1, "Legs"):
    what a ground station draws for a mission, with each corner rounded so the heading stays
    continuous. w is arc length. Each corner's arc has the configured turn radius, smaller
    where the legs beside it are too short to hold it (the arc takes at most half of each
    neighbouring leg); min_radius_m is the smallest used. Curvature steps at the tangent
    points; guidance's reference model smooths the turn rate."""

    def __init__(self, waypoints: Sequence[tuple[float, float]], turn_radius_m: float) -> None:
        pts = [(float(x), float(y)) for x, y in waypoints]
        if len(pts) < 2:
            raise ValueError("a legs path needs at least two waypoints")
        if not turn_radius_m > 0.0:
            raise ValueError(f"turn_radius_m must be > 0, got {turn_radius_m}")
        legs = []
        for (x0, y0), (x1, y1) in itertools.pairwise(pts):
            length = math.hypot(x1 - x0, y1 - y0)
            if length <= 0.0:
                raise ValueError("a legs path needs consecutive waypoints to differ")
            legs.append((length, math.atan2(y1 - y0, x1 - x0)))
        # Per corner: signed turn angle, radius, tangent distance from the waypoint.
        corners: list[tuple[float, float, float]] = []
        for k in range(1, len(pts) - 1):
            turn = math.remainder(legs[k][1] - legs[k - 1][1], 2.0 * math.pi)
            if abs(turn) < 1e-9:
                corners.append((0.0, math.inf, 0.0))
                continue
            half = math.tan(abs(turn) / 2.0)
            room = 0.5 * min(legs[k - 1][0], legs[k][0])
            radius = min(turn_radius_m, room / half)
            corners.append((turn, radius, radius * half))
        # Segments: (s0, length, kind, data); a line's data is (x0, y0, gamma), an arc's is
        # (cx, cy, radius, gamma0, sign).
        self._segments: list[tuple[float, float, str, tuple[float, ...]]] = []
        s0 = 0.0
        cut_in = 0.0  # how much of the current leg's start the previous arc took
        for k, (length, gamma) in enumerate(legs):
            cut_out = corners[k][2] if k < len(corners) else 0.0
            x0 = pts[k][0] + cut_in * math.cos(gamma)
            y0 = pts[k][1] + cut_in * math.sin(gamma)
            line_len = length - cut_in - cut_out
            if line_len > 0.0:
                self._segments.append((s0, line_len, "line", (x0, y0, gamma)))
                s0 += line_len
            if k < len(corners) and corners[k][0] != 0.0:
                turn, radius, _ = corners[k]
                sign = 1.0 if turn > 0.0 else -1.0
                tx = x0 + line_len * math.cos(gamma)
                ty = y0 + line_len * math.sin(gamma)
                # The centre lies on the side the path turns to (normal n = [-sin, cos]).
                cx, cy = tx - sign * radius * math.sin(gamma), ty + sign * radius * math.cos(gamma)
                arc_len = radius * abs(turn)
                self._segments.append((s0, arc_len, "arc", (cx, cy, radius, gamma, sign)))
                s0 += arc_len
            cut_in = cut_out
        self._starts = [seg[0] for seg in self._segments]
        self._length = s0
        radii = [c[1] for c in corners if c[0] != 0.0]
        self._min_radius = min(radii) if radii else math.inf
        self.waypoints = tuple(pts)

    @property
    def w_start(self) -> float:
        return 0.0

    @property
    def w_end(self) -> float:
        return self._length

    @property
    def min_radius_m(self) -> float:
        return self._min_radius

    @property
    def length_m(self) -> float:
        return self._length

    def _at(self, seg: tuple[float, float, str, tuple[float, ...]], sigma: float) -> PathFrame:
        _, _, kind, d = seg
        if kind == "line":
            x0, y0, gamma = d
            return PathFrame(x0 + sigma * math.cos(gamma), y0 + sigma * math.sin(gamma), gamma,
                             0.0, 1.0)  # fmt: skip
        cx, cy, radius, gamma0, sign = d
        gamma = gamma0 + sign * sigma / radius
        return PathFrame(cx + sign * radius * math.sin(gamma), cy - sign * radius * math.cos(gamma),
                         gamma, sign / radius, 1.0)  # fmt: skip

    def frame(self, w: float) -> PathFrame:
        if w <= 0.0 or w >= self._length:
            # Beyond the ends: the tangent lines.
            anchor = self._at(self._segments[0], 0.0) if w <= 0.0 else self._end_frame()
            dw = w if w <= 0.0 else w - self._length
            return _tangent_extension(anchor, dw)
        i = bisect.bisect_right(self._starts, w) - 1
        seg = self._segments[i]
        return self._at(seg, w - seg[0])

    def _end_frame(self) -> PathFrame:
        seg = self._segments[-1]
        return self._at(seg, seg[1])

    def nearest(self, x_m: float, y_m: float) -> float:
        """Global nearest point over every segment, the ends' tangent lines included."""
        best_w, best_d = 0.0, math.inf
        for s0, length, kind, d in self._segments:
            if kind == "line":
                x0, y0, gamma = d
                sigma = (x_m - x0) * math.cos(gamma) + (y_m - y0) * math.sin(gamma)
            else:
                cx, cy, radius, gamma0, sign = d
                # The point's direction from the centre, as the arc's tangent angle.
                phi = math.atan2(sign * (x_m - cx), -sign * (y_m - cy))
                sigma = sign * math.remainder(phi - gamma0, 2.0 * math.pi) * radius
            lo = -math.inf if s0 == 0.0 else 0.0
            hi = math.inf if s0 + length >= self._length else length
            sigma = min(max(sigma, lo), hi)
            w = s0 + sigma
            f = self.frame(w)
            dist = math.hypot(x_m - f.x_m, y_m - f.y_m)
            if dist < best_d:
                best_w, best_d = w, dist
        return best_w

    def arc_length(self, w: float) -> float:
        return w

    def sample(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        frames = [self.frame(float(w)) for w in np.linspace(0.0, self._length, max(n, 2))]
        return np.array([f.x_m for f in frames]), np.array([f.y_m for f in frames])


DEFAULT_TURN_RADIUS_M = 10.0  # a legs path's corner radius unless the path says otherwise


@dataclass(frozen=True)
class PathSpec:
    """A path as configured: local (x, y) waypoints in metres.

    kind `auto` is a straight line for two waypoints and a C2 spline for three or more;
    `legs` is straight legs joined by arcs of `turn_radius_m` (a ground station's mission).
    """

    waypoints: tuple[tuple[float, float], ...]
    kind: Literal["auto", "line", "spline", "legs"] = "auto"
    turn_radius_m: float = DEFAULT_TURN_RADIUS_M  # `legs`: the radius of each corner's arc

    def __post_init__(self) -> None:
        n = len(self.waypoints)
        if n < 2:
            raise ValueError(f"waypoints: a path needs at least two waypoints (got {n})")
        if self.kind == "line" and n != 2:
            raise ValueError(f"waypoints: a line takes exactly two waypoints (got {n})")
        if self.kind == "spline" and n < 3:
            raise ValueError(f"waypoints: a spline takes at least three waypoints (got {n})")
        repeated = repeated_waypoint(self.waypoints)
        if repeated is not None:
            raise ValueError(f"waypoints: {repeated}")
        if not (math.isfinite(self.turn_radius_m) and 0.0 < self.turn_radius_m <= 10_000.0):
            raise ValueError(f"turn_radius_m: {self.turn_radius_m} outside (0, 10000] m")


def repeated_waypoint(points: Sequence[tuple[float, float]]) -> str | None:
    """None when consecutive points differ, else which point repeats the one before it, by
    index (from 0, as a key path counts) and as written: `[3] [35.70724, 120.15032] repeats
    [2]: consecutive waypoints must differ`."""
    for i in range(1, len(points)):
        if points[i] == points[i - 1]:
            a, b = points[i]
            return f"[{i}] [{a!r}, {b!r}] repeats [{i - 1}]: consecutive waypoints must differ"
    return None


def build_path(spec: PathSpec) -> StraightPath | SplinePath | LegsPath:
    if spec.kind == "legs" and len(spec.waypoints) > 2:
        return LegsPath(spec.waypoints, spec.turn_radius_m)
    if len(spec.waypoints) == 2:
        return StraightPath(spec.waypoints[0], spec.waypoints[1])
    return SplinePath(spec.waypoints)


def slot_path(reference: Path, lateral_offset_m: float) -> Path:
    """The path a boat follows: the reference, or its formation slot's offset of it."""
    return OffsetPath(reference, lateral_offset_m) if lateral_offset_m else reference
