"""Small numeric helpers: the median and 99th percentile the benchmarks report, and a
piecewise-linear schedule."""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Sequence


def median_p99(values: Iterable[float]) -> tuple[float, float] | None:
    """(median, 99th percentile) of the finite values, nearest rank; None when there are none."""
    v = sorted(x for x in values if math.isfinite(x))
    if not v:
        return None
    return v[len(v) // 2], v[min(len(v) - 1, int(0.99 * len(v)))]


def piecewise_linear(points: Sequence[tuple[float, float]], x: float) -> float:
    """The value at x of a schedule of (x, y) points with x increasing: linear between points,
    held before the first and after the last (a speed schedule, docs/configuration.md)."""
    if x <= points[0][0]:
        return points[0][1]
    for (x0, y0), (x1, y1) in itertools.pairwise(points):
        if x <= x1:
            return y0 + (y1 - y0) * (x - x0) / (x1 - x0)
    return points[-1][1]
