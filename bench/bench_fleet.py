"""Benchmark: the fleet on the bench (issue #4): real processes, zenoh on loopback.

Prints, as a table:
- the full 600 s `paper-formation` (`compensated`) run through the rig: its real-time factor
  and the CPU of each process type (emulator, one usv-onboard) as % of one core;
- the age of neighbours' data at the moment the law uses it, at 20 Hz publishing (median, p99
  over every boat and tick, in fleet time), from each usv-onboard's exit summary;
- a scale run: 20 boats on a ring graph on a straight path (no formation slots offset, 120 s),
  its real-time factor, CPU per boat, and whether any boat fell back to u_c = u_d after its
  neighbours first appeared.

Targets on this 2-core machine: 5 boats >= 4x real time, peer-data age median <= 60 ms,
20 boats complete with no boat falling back. Usage: `python -m bench.bench_fleet [--quick]`
(--quick: 200 s of the formation instead of 600 s; --json PATH: also write the figures as JSON).
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import sys
import tempfile
from pathlib import Path
from typing import Any

import yaml

from bench.table import Row, report
from hil.rig import run_variant
from hil.scenario import load_scenario, resolve_mapping
from onboard.core.schema import deep_merge

ROOT = Path(__file__).resolve().parents[1]
FORMATION = ROOT / "config" / "scenarios" / "paper-formation.yaml"
SCALE_BOATS = 20
SCALE_DURATION_S = 120.0
SCALE_SPEED = 1.0  # 20 processes on 2 cores: real time
# Asked of the rig for the five boats: the scenario's 4x leaves nothing for the start-up, which
# the real-time factor includes; the emulator never runs faster than it is asked to.
FORMATION_SPEED = 5.0


def _fleet_summaries(out: Path) -> dict[str, dict[str, float]]:
    """Each boat's `fleet counters {json}` exit line (its last start)."""
    found = {}
    for log in sorted(out.glob("onboard_*.log")):
        lines = re.findall(r"fleet counters (\{.*\})", log.read_text())
        if lines:
            found[log.stem.removeprefix("onboard_")] = json.loads(lines[-1])
    return found


def formation_run(work: Path, duration_s: float | None, speed: float) -> dict[str, Any]:
    base, variants = load_scenario(FORMATION)
    merged = deep_merge(base, variants["compensated"])
    merged["hil"]["speed_factor"] = speed
    if duration_s is not None:
        merged["duration_s"] = duration_s
    r = resolve_mapping(FORMATION, "compensated", merged)
    out = work / "formation"
    doc = run_variant(r, out, progress=print)
    wall = doc["wall_time_s"]
    cpu = doc["cpu_s"]
    onboard_cpu = [100.0 * v / wall for k, v in cpu.items() if k.startswith("usv")]
    summaries = _fleet_summaries(out)
    medians = [s["peer_age_ms_median"] for s in summaries.values() if "peer_age_ms_median" in s]
    p99s = [s["peer_age_ms_p99"] for s in summaries.values() if "peer_age_ms_p99" in s]
    return {
        "rt": doc["real_time_factor"],
        "rt_running": doc["serve"].get("achieved_speed_factor"),
        "cpu_serve": 100.0 * cpu["serve"] / wall,
        "cpu_onboard": statistics.mean(onboard_cpu),
        "age_median": statistics.median(medians) if medians else None,
        "age_p99": max(p99s) if p99s else None,
        "formation": doc["formation"],
    }


def scale_scenario(work: Path) -> Path:
    """20 boats in line abreast on a straight path, each listening to its two ring neighbours."""
    base, _ = load_scenario(FORMATION)
    boats = [f"b{i:02d}" for i in range(SCALE_BOATS)]
    spacing_m = 12.0
    doc = dict(base)
    doc.update(
        name="scale20",
        vessel=str((FORMATION.parent / base["vessel"]).resolve()),
        duration_s=SCALE_DURATION_S,
        steady_start_s=60.0,
        current={"speed_mps": 0.2, "direction_deg": 30.0},
        path={"waypoints": [[-100.0, 0.0], [5000.0, 0.0]]},
        mission={"speed_mps": 1.5},
        boats={
            b: {"initial": {"x_m": 0.0, "y_m": (k - SCALE_BOATS / 2) * spacing_m, "u_mps": 1.0}}
            for k, b in enumerate(boats)
        },
        formation={
            "graph": [f"{boats[k]}-{boats[(k + 1) % SCALE_BOATS]}" for k in range(SCALE_BOATS)],
            "slots": {
                b: {"along_m": 0.0, "lateral_m": (k - SCALE_BOATS / 2) * spacing_m}
                for k, b in enumerate(boats)
            },
            "coordination": {"h_mps": 0.5, "ell_m": 5.0},
        },
        onboard={"estimator": {"current_process": 0.003}},
    )
    doc["autopilot"] = {
        "guidance": {"delta_min_m": 6, "delta_chi_m": 8, "sigma": 3, "gamma": 0.002},
        "control": {"k1": 10, "k2": 25, "k3": 5, "reference_model": {"enabled": True},
                    "thrust_lag": {"enabled": True, "tau_c_s": 0.175}},
    }  # fmt: skip
    doc["hil"] = {**base["hil"], "speed_factor": SCALE_SPEED}
    path = work / "scale20.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def scale_run(work: Path) -> dict[str, Any]:
    path = scale_scenario(work)
    base, _ = load_scenario(path)
    r = resolve_mapping(path, "base", base, is_variant=False)
    out = work / "scale"
    doc = run_variant(r, out, progress=print)
    wall = doc["wall_time_s"]
    per_boat_cpu = [100.0 * v / wall for k, v in doc["cpu_s"].items() if k != "serve"]
    fallbacks = [int(m.get("fallbacks", 0)) for m in doc["boats"].values()]
    return {
        "rt": doc["real_time_factor"],
        "cpu_boat": statistics.mean(per_boat_cpu),
        "cpu_serve": 100.0 * doc["cpu_s"]["serve"] / wall,
        # The first fallback is the start, before any neighbour has been heard.
        "late_fallbacks": sum(max(f - 1, 0) for f in fallbacks),
        "boats": len(fallbacks),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="200 s of the formation, not 600")
    parser.add_argument("--no-scale", action="store_true", help="skip the 20-boat run")
    parser.add_argument(
        "--speed",
        type=float,
        default=FORMATION_SPEED,
        help="the speed asked of the rig for the formation (the figure is what it achieves)",
    )
    parser.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    args = parser.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="usv-bench-fleet-"))
    f = formation_run(work, 200.0 if args.quick else None, args.speed)
    s = scale_run(work) if not args.no_scale else None
    rows: list[Row] = [
        (f"paper-formation rig real-time factor (asked {args.speed:g}x)", f["rt"], (">=", 4.0)),
        ("  once running (the emulator's own figure)", f["rt_running"], None),
        ("  CPU usv-hil serve [% of a core]", f["cpu_serve"], None),
        ("  CPU usv-onboard, mean per boat [%]", f["cpu_onboard"], None),
        ("peer-data age at use, median [ms]", f["age_median"], ("<=", 60.0)),
        ("peer-data age at use, p99 [ms]", f["age_p99"], None),
    ]
    if s is not None:
        rows += [
            (f"scale: {s['boats']} boats, ring, real-time factor", s["rt"], None),
            ("  CPU per boat [% of a core]", s["cpu_boat"], None),
            ("  CPU usv-hil serve [%]", s["cpu_serve"], None),
            ("  fallbacks after start (all boats)", float(s["late_fallbacks"]), ("<=", 0.0)),
        ]
    notes = ("formation: " + json.dumps(f["formation"]),)
    return report("bench_fleet", rows, args.json, {"formation": f["formation"]}, notes)


if __name__ == "__main__":
    sys.exit(main())
