"""Benchmark: how fast `usv-hil serve` runs simulated time (issue #3).

Runs one boat of the straight scenario (`paper-straight.yaml` with a hil section, no onboard
process on the link, so no lockstep) and prints, as a table:
- the speed factor serve achieves when asked for 5x (what tests/test_serve.py runs at), as a
  fraction of the requested one;
- serve unpaced (asked for far more than it can do): its speed factor, i.e. the fastest it
  keeps simulated time, with the pty writes, truth records and clock file;
- baseline in the same run: the simulated boat alone (hil.boat, no pty, no files, no clock),
  stepped as serve steps it, which is the floor serve's I/O sits on: its speed factor and the
  wall time of one plant step (median, p99).

Target on this machine: at 5x, serve keeps >= 0.9 of the requested speed factor.
Usage: `python -m bench.bench_serve [--duration-s S]`.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.table import print_table
from hil.boat import SimulatedBoat
from hil.scenario import ResolvedScenario, load_scenario, resolve_mapping
from hil.serve import serve, with_speed
from onboard.core.geo import LocalFrame
from onboard.core.schema import deep_merge

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "config" / "scenarios" / "paper-straight.yaml"
PACED_SPEED = 5.0
UNPACED_SPEED = 1e6  # far beyond what one core does: serve runs as fast as it can
TARGET_PACED_FRACTION = 0.9


def scenario(duration_s: float) -> ResolvedScenario:
    base, _ = load_scenario(SCENARIO)
    merged = deep_merge(base, {"duration_s": duration_s, "hil": {"speed_factor": PACED_SPEED}})
    return resolve_mapping(SCENARIO, "bench", merged, is_variant=False)


def serve_speed(r: ResolvedScenario, work: Path) -> float:
    """Simulated seconds per wall second over the whole call. Not serve's own figure: that one
    leaves out the stalls serve absorbs by pausing simulated time, which unpaced is every step."""
    t0 = time.perf_counter()
    result = serve(r, work / "out", work / "links", work / "clock")
    return result.sim_time_s / (time.perf_counter() - t0)


def boat_alone(r: ResolvedScenario) -> tuple[float, np.ndarray]:
    """The serve loop's per-step work on the simulated boat, without I/O: (speed factor, wall
    seconds per plant step)."""
    cfg = r.config
    dt_s = 1.0 / cfg.plant_rate_hz
    n_sub = round(cfg.plant_rate_hz / cfg.control_rate_hz)
    n_steps = math.floor(cfg.duration_s / dt_s + 1e-9)
    boat = SimulatedBoat("usv1", 0, r, LocalFrame(cfg.hil.datum))
    vx, vy = cfg.current.velocity(0.0)
    boat.sense(0.0, vx, vy)
    boat.transmit(0.0)
    steps = np.empty(n_steps)
    t0 = time.perf_counter()
    for k in range(n_steps):
        s0 = time.perf_counter()
        t_s = k * dt_s
        boat.receive(b"", t_s)
        if k % n_sub == 0:
            boat.truth_row(t_s, *cfg.current.velocity(t_s), link_cut=False)
        boat.step(t_s, dt_s)
        t1_s = (k + 1) * dt_s
        boat.sense(t1_s, *cfg.current.velocity(t1_s))
        boat.transmit(t1_s)
        steps[k] = time.perf_counter() - s0
    return cfg.duration_s / (time.perf_counter() - t0), steps


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration-s", type=float, default=60.0)
    args = parser.parse_args()
    r = scenario(args.duration_s)
    with tempfile.TemporaryDirectory(prefix="bench-serve-") as tmp:
        paced = serve_speed(r, Path(tmp) / "paced")
        unpaced = serve_speed(with_speed(r, UNPACED_SPEED), Path(tmp) / "unpaced")
    alone, steps = boat_alone(r)
    p50_us, p99_us = np.percentile(steps, [50.0, 99.0]) * 1e6
    ok = print_table(
        [
            (
                f"serve at {PACED_SPEED:g}x: achieved / requested speed factor",
                paced / PACED_SPEED,
                (">=", TARGET_PACED_FRACTION),
            ),
            ("serve unpaced: speed factor [x real time]", unpaced, None),
            ("  baseline: the simulated boat alone, no I/O [x real time]", alone, None),
            ("  baseline: boat step median [us]", float(p50_us), None),
            ("  baseline: boat step p99 [us]", float(p99_us), None),
        ]
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
