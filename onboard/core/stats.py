"""Summary figures of a sample: the median and the 99th percentile the benchmarks report."""

from __future__ import annotations

import math
from collections.abc import Iterable


def median_p99(values: Iterable[float]) -> tuple[float, float] | None:
    """(median, 99th percentile) of the finite values, nearest rank; None when there are none."""
    v = sorted(x for x in values if math.isfinite(x))
    if not v:
        return None
    return v[len(v) // 2], v[min(len(v) - 1, int(0.99 * len(v)))]
