"""Benchmark: the fence check per tick (issue #5).

A 100-vertex inclusion polygon (a wobbly circle of about 1 km radius) with five exclusion
zones (three polygons, two circles), and a boat moving through it: one `FenceGuard.update` per
tick, which evaluates the signed distance now and at the predicted position (and, in the margin
layer, the release prediction and the station-keeping target). Baseline in the same run: the
signed distance alone, once. Target on this machine: <= 50 us median per tick.
Usage: `python -m bench.bench_fence [--json PATH]`.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time

from bench.table import Row, report
from onboard.core.fence import (
    AllowedArea,
    Circle,
    FenceConfig,
    FenceGuard,
    FenceInput,
    Polygon,
)

TICKS = 20_000


def area() -> AllowedArea:
    outer = [
        (
            (1000 + 40 * math.sin(7 * a)) * math.cos(a),
            (1000 + 40 * math.sin(7 * a)) * math.sin(a),
        )
        for a in (2 * math.pi * k / 100 for k in range(100))
    ]
    holes: list[Polygon | Circle] = [
        Polygon([(300, 300), (400, 300), (400, 400), (300, 400)]),
        Polygon([(-500, 100), (-400, 150), (-450, 250)]),
        Polygon([(0, -600), (100, -650), (150, -550), (50, -500), (-20, -540)]),
        Circle(-300, -300, 50),
        Circle(600, -200, 80),
    ]
    return AllowedArea([Polygon(outer)], holes)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    args = parser.parse_args(argv)
    a = area()
    guard = FenceGuard(a, FenceConfig(margin_m=20.0, horizon_s=10.0))
    ticks, sd_only = [], []
    for k in range(TICKS):
        # A boat on a figure-of-eight through the area at 3 m/s, 20 Hz.
        t = 0.05 * k
        x, y = 900 * math.sin(0.003 * t), 450 * math.sin(0.006 * t)
        vx, vy = 2.7 * math.cos(0.003 * t), 2.7 * math.cos(0.006 * t)
        f = FenceInput(x, y, vx, vy, 0.2, 0.1, 3.0, math.atan2(vy, vx), 3.0)
        t0 = time.perf_counter()
        guard.update(f)
        t1 = time.perf_counter()
        a.signed_distance(x, y)
        t2 = time.perf_counter()
        ticks.append((t1 - t0) * 1e6)
        sd_only.append((t2 - t1) * 1e6)
    ticks.sort()
    med = statistics.median(ticks)
    p99 = ticks[int(0.99 * len(ticks))]
    base = statistics.median(sd_only)
    rows: list[Row] = [
        ("fence tick median [us] (100 vertices, 5 exclusions)", med, ("<=", 50.0)),
        ("fence tick p99 [us]", p99, None),
        ("  baseline: one signed distance, median [us]", base, None),
    ]
    return report("bench_fence", rows, args.json)


if __name__ == "__main__":
    sys.exit(main())
