"""Benchmark: usv-onboard as a real process against the emulator (issue #3).

Prints, as a table, for `usv-onboard` on the monotonic clock (the emulator at real-time speed):
- loop period error (median, p99) at 20 Hz and at 50 Hz;
- compute time per tick with the estimator in (median, p99);
- read-to-write latency: the newest telemetry read in a tick to the command written (median);
- CPU of usv-onboard at 20 Hz against the full telemetry stream, beside a baseline process in
  the same run that only reads the same stream (same rates, same pymavlink parser);
- the rig's real-time factor on the 300 s straight scenario (`noisy`), at a requested 30x.

The loop runs SCHED_FIFO (priority 50), as it should on the vessel computer: on this machine
the normal scheduler stalls a process for tens of milliseconds now and then.

Targets on this machine: p99 period error <= 2 ms at 50 Hz, median read-to-write <= 2 ms, CPU
<= 5 % of one core at 20 Hz, rig >= 10x for one boat. Usage:
`python -m bench.bench_onboard [--json PATH]`.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

from bench.table import Row, report
from hil.rig import run_variant
from hil.scenario import load_scenario, resolve_mapping
from hil.serve import with_speed
from hil.shipfiles import ship_file_for
from onboard.core.schema import deep_merge

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "config" / "scenarios" / "hil-straight.yaml"
RUN_S = 40.0
REALTIME_PRIORITY = 50  # as the systemd unit will run it (CPUSchedulingPolicy=fifo)
CLK_TCK = os.sysconf("SC_CLK_TCK")

BASELINE_READER = r"""
import sys, time
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as m
c = mavutil.mavlink_connection(sys.argv[1], baud=921600, source_system=254)
c.wait_heartbeat(timeout=30)
for msg_id, hz in ((33, 10), (30, 20), (24, 5), (1, 1), (36, 2)):
    c.mav.command_long_send(
        1, 1, m.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 1e6 / hz, 0, 0, 0, 0, 0
    )
last_hb = 0.0
while True:
    c.recv_match(blocking=True, timeout=0.05)
    if time.monotonic() - last_hb >= 1.0:
        c.mav.heartbeat_send(m.MAV_TYPE_ONBOARD_CONTROLLER, m.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        last_hb = time.monotonic()
"""


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK  # utime + stime


def _wait(path: Path, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        if time.monotonic() > deadline:
            raise TimeoutError(f"bench: {path} did not appear")
        time.sleep(0.01)


def realtime_run(rate_hz: float, work: Path, records: bool = True) -> dict[str, float]:
    """The emulator at 1x with two boats: usv-onboard on usv1, the baseline reader on usv2."""
    base, _ = load_scenario(SCENARIO)
    over: dict[str, Any] = {
        "duration_s": RUN_S + 15.0,
        "control_rate_hz": rate_hz,
        "plant_rate_hz": 100.0 if rate_hz == 20.0 else 200.0,
        "boats": {"usv1": base["boats"]["usv1"], "usv2": base["boats"]["usv1"]},
        "hil": {"speed_factor": 1.0, "emulator": {"gcs_failsafe_enabled": False}},
    }
    r = resolve_mapping(SCENARIO, "bench", deep_merge(base, over), is_variant=False)
    scenario_file = work / f"bench-{rate_hz:.0f}.yaml"
    scenario_file.write_text(
        yaml.safe_dump(r.raw | {"vessel": str(SCENARIO.parent / r.config.vessel)})
    )
    links, clock = work / f"links{rate_hz:.0f}", work / f"clock{rate_hz:.0f}"
    ship = ship_file_for(r, "usv1", links, clock, work / "records")
    ship["clock"] = {"source": "monotonic"}
    ship["loop"] = {**ship["loop"], "realtime_priority": REALTIME_PRIORITY}
    ship["records"] = {**ship["records"], "tlog": records, "csv": records}
    ship_path = work / f"ship{rate_hz:.0f}.yaml"
    ship_path.write_text(yaml.safe_dump(ship))
    log_path = work / f"onboard{rate_hz:.0f}.log"
    serve = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "serve", str(scenario_file), "--out", str(work / "out"),
         "--link-dir", str(links), "--clock", str(clock)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    procs: list[subprocess.Popen[bytes]] = [serve]
    try:
        _wait(links / "usv2.pty", 30.0)
        with open(log_path, "wb") as log:
            onboard = subprocess.Popen(
                [sys.executable, "-m", "onboard.app.cli", "--config", str(ship_path)],
                stdout=log, stderr=subprocess.STDOUT,
            )  # fmt: skip
            reader = subprocess.Popen(
                [sys.executable, "-c", BASELINE_READER, str(links / "usv2.pty")]
            )
            procs += [onboard, reader]
            time.sleep(5.0)  # start-up (imports, link, rates) is not the steady state
            c0 = {p.pid: cpu_s(p.pid) for p in (onboard, reader)}
            t0 = time.monotonic()
            time.sleep(RUN_S)
            wall = time.monotonic() - t0
            cpu = {p.pid: (cpu_s(p.pid) - c0[p.pid]) / wall * 100.0 for p in (onboard, reader)}
            onboard.send_signal(signal.SIGTERM)
            onboard.wait(10.0)
    finally:
        # Readers first: the emulator closing its ptys under them would make them raise.
        for p in reversed(procs):
            if p.poll() is None:
                p.terminate()
                p.wait(10.0)
    match = re.search(r"loop stats (\{.*\})", log_path.read_text())
    stats: dict[str, float] = json.loads(match.group(1)) if match else {}
    stats["cpu_onboard_pct"] = cpu[onboard.pid]
    stats["cpu_baseline_pct"] = cpu[reader.pid]
    return stats


def rig_factor(work: Path) -> float:
    base, variants = load_scenario(SCENARIO)
    r = resolve_mapping(SCENARIO, "noisy", deep_merge(base, variants["noisy"]))
    doc = run_variant(with_speed(r, 30.0), work / "rig", progress=None)
    return float(doc["real_time_factor"])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-records", action="store_true", help="no .tlog or CSV (diagnosis)")
    parser.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    args = parser.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="usv-bench-"))
    s20 = realtime_run(20.0, work, not args.no_records)
    s50 = realtime_run(50.0, work, not args.no_records)
    rig = rig_factor(work)
    rows: list[Row] = [
        ("period error median [ms] @20 Hz", s20.get("period_error_ms_median"), None),
        ("period error p99 [ms] @20 Hz", s20.get("period_error_ms_p99"), None),
        ("period error median [ms] @50 Hz", s50.get("period_error_ms_median"), None),
        ("period error p99 [ms] @50 Hz", s50.get("period_error_ms_p99"), ("<=", 2.0)),
        ("tick compute median [us] (estimator in)", s20.get("tick_compute_us_median"), None),
        ("tick compute p99 [us]", s20.get("tick_compute_us_p99"), None),
        ("read-to-write median [ms]", s20.get("read_to_write_ms_median"), ("<=", 2.0)),
        ("CPU usv-onboard @20 Hz [% of a core]", s20.get("cpu_onboard_pct"), ("<=", 5.0)),
        ("  baseline: reader of the same stream [%]", s20.get("cpu_baseline_pct"), None),
        ("rig real-time factor (300 s, asked 30x)", rig, (">=", 10.0)),
    ]
    return report("bench_onboard", rows, args.json)


if __name__ == "__main__":
    sys.exit(main())
