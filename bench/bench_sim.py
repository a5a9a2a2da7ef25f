"""Benchmark: the in-process simulator's real-time factor and the cost of one control tick.

Runs the 300 s straight scenario (`paper-straight.yaml`, variant `recommended`: plant RK4 at
100 Hz, control at 20 Hz) and prints, as a table:
- the real-time factor of the whole simulation, against a baseline in the same run: the same
  loop with the plant alone (no controller), which is the floor the simulator cannot beat;
- the median and 99th-percentile compute time of one control tick (Autopilot.tick), against a
  baseline tick of plain LOS (no adaptation, no reference model) in the same run;
- where a tick's time goes: path frame, guidance, control laws, the rest.

Targets (issue #2): >= 200x real time, tick median <= 150 us. Usage:
    python -m bench.bench_sim [--repeat N] [--json PATH]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

from bench.table import Row, write_json
from hil.plant import Plant, PlantState
from hil.scenario import ResolvedScenario, resolve
from hil.sim import run
from onboard.core import control as ctl
from onboard.core.autopilot import Autopilot
from onboard.core.control import HeadingReference
from onboard.core.estimate import nav_from_body_state
from onboard.core.guidance import guide
from onboard.core.path import build_path
from onboard.core.vessel import VesselModel

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "config" / "scenarios" / "paper-straight.yaml"
TARGET_RT_FACTOR = 200.0
TARGET_TICK_MEDIAN_US = 150.0


def plant_only_rt_factor(r: ResolvedScenario) -> float:
    """The same time loop with a fixed command and no controller: the simulator's floor."""
    cfg = r.config
    plant = Plant(r.plant, cfg.current)
    ini = cfg.boats["usv1"].initial
    s = PlantState(ini.x_m, ini.y_m, math.radians(ini.psi_deg), ini.u_mps, 0.0, 0.0)
    dt = 1.0 / cfg.plant_rate_hz
    n = round(cfg.duration_s * cfg.plant_rate_hz)
    t0 = time.perf_counter()
    for i in range(n):
        # A steady command that keeps this unstable hull bounded is not needed for timing:
        # hold a small turn so the state stays finite over 300 s.
        plant.step(s, i * dt, dt, 5.0, -0.5 * s.r_rad_s - 2.0 * s.psi_rad)
    return cfg.duration_s / (time.perf_counter() - t0)


def tick_times_us(r: ResolvedScenario) -> list[float]:
    """Time every control tick of a full closed-loop run (plant stepped between ticks)."""
    cfg = r.config
    vessel = VesselModel(r.vessel)
    plant = Plant(r.plant, cfg.current)
    path = build_path(cfg.path)
    pilot = Autopilot(vessel, path, cfg.autopilot)
    ini = cfg.boats["usv1"].initial
    s = PlantState(ini.x_m, ini.y_m, math.radians(ini.psi_deg), ini.u_mps, 0.0, 0.0)
    dt_c = 1.0 / cfg.control_rate_hz
    n_sub = round(cfg.plant_rate_hz / cfg.control_rate_hz)
    out_us = []
    for k in range(round(cfg.duration_s / dt_c)):
        t = k * dt_c
        Vx, Vy = cfg.current.velocity(t)
        nav = nav_from_body_state(
            vessel, s.x_m, s.y_m, s.psi_rad, s.u_mps, s.v_mps, s.r_rad_s, Vx, Vy
        )
        t0 = time.perf_counter_ns()
        cmd = pilot.tick(nav, t, cfg.mission.speed_mps)
        out_us.append((time.perf_counter_ns() - t0) / 1000.0)
        for i in range(n_sub):
            plant.step(s, t + i * dt_c / n_sub, dt_c / n_sub, cmd.surge_force_n, cmd.yaw_moment_nm)
    return out_us


def component_us(r: ResolvedScenario, n: int = 20000) -> dict[str, float]:
    """Median cost of the pieces of a tick, called on a representative state."""
    cfg = r.config
    vessel = VesselModel(r.vessel)
    path = build_path(cfg.path)
    nav = nav_from_body_state(vessel, 100.0, 0.3, 0.02, 3.0, 0.01, 0.001, 0.17, 0.1)
    g = cfg.autopilot.guidance
    c = cfg.autopilot.control
    ref = HeadingReference(0.0, 0.0, 0.0)

    def timed(fn: Callable[[], object]) -> float:
        samples = []
        for _ in range(5):
            t0 = time.perf_counter_ns()
            for _ in range(n // 5):
                fn()
            samples.append((time.perf_counter_ns() - t0) / (n // 5) / 1000.0)
        return statistics.median(samples)

    return {
        "path.frame": timed(lambda: path.frame(100.0)),
        "guidance.guide": timed(lambda: guide(g, vessel, path, nav, 100.0, 0.01, 1.0, False, 0.0)),
        "control laws": timed(
            lambda: (
                ctl.heading_moment(vessel, c, 3.0, 0.01, 0.001, 0.02, ref),
                ctl.surge_force(vessel, c, 3.0, 0.01, 0.001, 3.0, 0.0),
            )
        ),
        "nav_from_body_state": timed(
            lambda: nav_from_body_state(vessel, 100.0, 0.3, 0.02, 3.0, 0.01, 0.001, 0.17, 0.1)
        ),
    }


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="runs per figure (best is kept)")
    parser.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    args = parser.parse_args(argv)
    variants = {r.variant: r for r in resolve(SCENARIO, None)}
    rec, plain = variants["recommended"], variants["plain-los"]

    rt_full = max(rec.config.duration_s / run(rec).wall_time_s for _ in range(args.repeat))
    rt_plant = max(plant_only_rt_factor(rec) for _ in range(args.repeat))
    ticks = min((tick_times_us(rec) for _ in range(args.repeat)), key=statistics.median)
    ticks_plain = min((tick_times_us(plain) for _ in range(args.repeat)), key=statistics.median)
    parts = component_us(rec)

    med, p99 = statistics.median(ticks), percentile(ticks, 0.99)
    rows = [
        (
            "sim real-time factor (recommended, 300 s)",
            f"{rt_full:8.0f}x",
            f">= {TARGET_RT_FACTOR:.0f}x",
        ),
        ("  baseline: plant alone, same loop", f"{rt_plant:8.0f}x", "floor"),
        ("tick median [us] (recommended)", f"{med:8.1f}", f"<= {TARGET_TICK_MEDIAN_US:.0f}"),
        ("tick p99 [us] (recommended)", f"{p99:8.1f}", ""),
        ("  baseline: tick median [us] (plain LOS)", f"{statistics.median(ticks_plain):8.1f}", ""),
        ("  baseline: tick p99 [us] (plain LOS)", f"{percentile(ticks_plain, 0.99):8.1f}", ""),
    ] + [(f"  part: {k} [us]", f"{v:8.2f}", "") for k, v in parts.items()]
    width = max(len(r[0]) for r in rows)
    print(f"{'figure':<{width}}  {'value':>9}  target")
    for name, value, target in rows:
        print(f"{name:<{width}}  {value:>9}  {target}")
    ok = rt_full >= TARGET_RT_FACTOR and med <= TARGET_TICK_MEDIAN_US
    print("targets met" if ok else "TARGETS MISSED")
    if args.json:
        figures: list[Row] = [
            ("sim real-time factor (recommended, 300 s)", rt_full, (">=", TARGET_RT_FACTOR)),
            ("baseline: plant alone, same loop", rt_plant, None),
            ("tick median [us] (recommended)", med, ("<=", TARGET_TICK_MEDIAN_US)),
            ("tick p99 [us] (recommended)", p99, None),
            ("baseline: tick median [us] (plain LOS)", statistics.median(ticks_plain), None),
            ("baseline: tick p99 [us] (plain LOS)", percentile(ticks_plain, 0.99), None),
            *((f"part: {k} [us]", v, None) for k, v in parts.items()),
        ]
        write_json(args.json, "bench_sim", figures, ok)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
