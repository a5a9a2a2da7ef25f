"""Benchmark: the separation layer's cost per tick with 20 fleet boats (docs/separation.md).

Own boat (the paper's 1.25 m model at 2 m/s, 20 Hz) and 19 others: 4 threats on collision
courses (crossing from starboard and from port, head-on, overtaking), 6 near boats on
harmless courses and 9 far away. The geometry is redrawn (fixed seed) every 10 s episode with
a fresh layer, and the own boat follows the layer's command, so the timed ticks include the
candidate search of real encounters, not just the prediction. One `SeparationLayer.update` per
tick with the 19 newest states.

The candidate search runs at most every `replan_interval_s` (0.25 s) and whenever an encounter
begins or ends; its ticks are also reported on their own. Baselines in the same run: a plain
CPA loop over the 19 boats (the prediction alone, scalar Python), and the same loop through the
layer with `enabled: false` (tracks, extrapolation and the recorded CPA, no encounters, no
search). Target on this machine: <= 100 us median per tick.
Usage: `python -m bench.bench_separation [--json PATH]`.
"""

from __future__ import annotations

import argparse
import math
import random
import statistics
import sys
import time

from bench.table import Row, report
from onboard.core.estimate import NavState
from onboard.core.separation import (
    Neighbour,
    SeparationConfig,
    SeparationInput,
    SeparationLayer,
    cpa,
)

EPISODES = 100
TICKS_PER_EPISODE = 200  # 10 s at 20 Hz
DT_S = 0.05
LENGTH_M = 1.255
SPEED_MPS = 2.0
R_MAX_RAD_S = 0.275  # the paper model's envelope at 2 m/s with 40 N m


def _episode(rng: random.Random) -> list[tuple[float, float, float, float]]:
    """(x, y, vx, vy) at t = 0 of the 19 others; own boat at the origin heading north."""
    boats: list[tuple[float, float, float, float]] = []
    # Threats: where own boat will be at t_hit, approached from a bearing.
    for course_deg in (270.0, 90.0, 180.0, 0.0):  # from starboard, from port, head-on, overtaken
        t_hit = rng.uniform(6.0, 14.0)
        speed = 1.0 if course_deg == 0.0 else rng.uniform(1.5, 2.5)
        chi = math.radians(course_deg + rng.uniform(-5.0, 5.0))
        vx, vy = speed * math.cos(chi), speed * math.sin(chi)
        hx, hy = SPEED_MPS * t_hit, rng.uniform(-1.0, 1.0)
        boats.append((hx - vx * t_hit, hy - vy * t_hit, vx, vy))
    for _ in range(6):  # near, sailing alongside
        side = rng.choice((-1.0, 1.0))
        boats.append((rng.uniform(-30, 30), side * rng.uniform(15, 40), SPEED_MPS, 0.0))
    for _ in range(9):  # far
        a = rng.uniform(0.0, 2.0 * math.pi)
        d = rng.uniform(300.0, 1000.0)
        chi = rng.uniform(0.0, 2.0 * math.pi)
        boats.append((d * math.cos(a), d * math.sin(a), 2.0 * math.cos(chi), 2.0 * math.sin(chi)))
    return boats


def _run(cfg: SeparationConfig, seed: int) -> tuple[list[float], list[float], list[float], int]:
    """Per-tick times of the layer, of the plain CPA loop and of the ticks that re-planned
    [us], and the ticks with a resolution."""
    rng = random.Random(seed)
    layer_us: list[float] = []
    plain_us: list[float] = []
    replan_us: list[float] = []
    searched = 0
    t_s = 0.0
    for _ in range(EPISODES):
        others = _episode(rng)
        ids = [f"usv{k + 2}" for k in range(len(others))]
        layer = SeparationLayer(cfg, "usv1", LENGTH_M)
        x, y, psi, u = 0.0, 0.0, 0.0, SPEED_MPS
        t0_s = t_s
        for _ in range(TICKS_PER_EPISODE):
            tau = t_s - t0_s
            neighbours = [
                Neighbour(b, t_s, bx + bvx * tau, by + bvy * tau, math.atan2(bvy, bvx), 2.0)
                for b, (bx, by, bvx, bvy) in zip(ids, others, strict=True)
            ]
            nav = NavState(x, y, psi, u, 0.0, 0.0, u * math.cos(psi), u * math.sin(psi))
            inp = SeparationInput(nav, 0.0, SPEED_MPS, neighbours, 0.0, y, R_MAX_RAD_S, 0.5)
            a = time.perf_counter()
            out = layer.update(t_s, inp)
            b = time.perf_counter()
            h = out.horizon_s
            for n in neighbours:
                cpa(
                    n.x_m - x,
                    n.y_m - y,
                    n.speed_mps * math.cos(n.course_rad) - nav.vg_x_mps,
                    n.speed_mps * math.sin(n.course_rad) - nav.vg_y_mps,
                    h,
                )
            c = time.perf_counter()
            layer_us.append((b - a) * 1e6)
            plain_us.append((c - b) * 1e6)
            if out.replanned:
                replan_us.append((b - a) * 1e6)
            searched += out.target_offset_rad != 0.0 or out.target_speed_mps is not None
            # Own boat follows the command (kinematic, turn-rate limited).
            psi_c = out.heading_offset_rad
            u_c = SPEED_MPS if out.speed_cap_mps is None else min(SPEED_MPS, out.speed_cap_mps)
            r = max(-R_MAX_RAD_S, min(R_MAX_RAD_S, psi_c - psi))
            psi += r * DT_S
            u += max(-0.5 * DT_S, min(0.5 * DT_S, u_c - u))
            x += u * math.cos(psi) * DT_S
            y += u * math.sin(psi) * DT_S
            t_s += DT_S
    return layer_us, plain_us, replan_us, searched


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    args = parser.parse_args(argv)
    on, plain, replan, searched = _run(SeparationConfig(), seed=1)
    off, _, _, _ = _run(SeparationConfig(enabled=False), seed=1)
    on.sort()
    med = statistics.median(on)
    p99 = on[int(0.99 * len(on))]
    rows: list[Row] = [
        ("separation tick median [us] (19 others, 4 threats)", med, ("<=", 100.0)),
        ("separation tick p99 [us]", p99, None),
        ("  ticks with a resolution [%]", 100.0 * searched / len(on), None),
        ("  ticks that re-planned (<= 4 Hz) [%]", 100.0 * len(replan) / len(on), None),
        ("  re-planning tick median [us]", statistics.median(replan), None),
        ("  baseline: layer disabled, median [us]", statistics.median(off), None),
        (
            "  baseline: plain CPA loop over 19 boats, median [us]",
            statistics.median(plain),
            None,
        ),
    ]
    return report("bench_separation", rows, args.json)


if __name__ == "__main__":
    sys.exit(main())
