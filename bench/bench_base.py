"""Benchmark: the base station (issue #16): `usv-base` as a real process, Zenoh on loopback.

Five simulated boats in one helper process, each a real `FleetLink` publishing `PeerSample`s at
20 Hz on `{prefix}/{fleet}/{boat}/state` with fleet time = UTC (1x), moving in formation along a
straight reference path, connect to `usv-base`'s Zenoh endpoint. A WebSocket client on `/ws`
(what the page reads) stamps every snapshot on arrival; prints, as a table:
- state-to-page latency: receive wall time minus each boat's newest sample's `t_fleet_s`, over
  every boat and every snapshot after a warm-up (median, p99); at 1x fleet time is wall UTC;
- the snapshot rate, and the state samples usv-base accepted per second;
- the CPU of `usv-base` over the measuring window as % of one core (/proc/PID/stat);
- baseline, the same window: the CPU of a bare Zenoh subscriber process receiving the same five
  streams (subscribe, count), so a busy machine shows as a slow baseline.

Targets: latency p99 <= 500 ms, usv-base CPU <= 10 % of a core at 5 boats and 20 Hz. Usage:
`python -m bench.bench_base [--seconds N] [--json PATH]`.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import queue
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Sequence
from pathlib import Path
from types import FrameType
from typing import Any

import aiohttp
import yaml

from bench.table import Row, report
from onboard.core.stats import median_p99

ROOT = Path(__file__).resolve().parents[1]
CLK_TCK = os.sysconf("SC_CLK_TCK")
FLEET_ID = "bench5"
BASE_ID = "base"
KEY_PREFIX = "usv"
BOATS = ("usv1", "usv2", "usv3", "usv4", "usv5")
PUBLISH_RATE_HZ = 20.0
SPEED_MPS = 5.144444444444445  # u_d = 10 kn, as paper-formation
START_S_M = 400.0  # the apex's along-track coordinate at the helper's start
WARMUP_S = 5.0  # after every boat is fresh on the page: connections, caches, first geometry
START_TIMEOUT_S = 60.0  # each bounded wait: usv-base up, the helpers ready, every boat shown
STOP_TIMEOUT_S = 10.0

# The paper's five-boat formation (config/fleets/paper-formation.yaml) under its own fleet id,
# naming the bench's base station; its path is straight, so path parameter = arc length.
FLEET: dict[str, Any] = {
    "fleet_id": FLEET_ID,
    "base_station": BASE_ID,
    "security": {"insecure": True},  # what it measures is the view, not signatures
    "datum": {"lat0_deg": 35.7072377, "lon0_deg": 120.150320},
    "path": {"waypoints": [[-707.1067811865476, 707.1067811865476],
                           [3535.533905932738, -3535.533905932738]]},
    "mission": {"speed_mps": SPEED_MPS},
    "formation": {
        "graph": ["usv1-usv2", "usv2-usv3", "usv3-usv4", "usv4-usv5"],
        "bearing_positive": "starboard",
        "slots": {
            "usv1": {"distance_m": 160, "bearing_deg": 135},
            "usv2": {"distance_m": 80, "bearing_deg": 135},
            "usv3": {"along_m": 0, "lateral_m": 0},
            "usv4": {"distance_m": 80, "bearing_deg": -135},
            "usv5": {"distance_m": 160, "bearing_deg": -135},
        },
        "coordination": {"h_mps": 1.0, "ell_m": 5.0, "stale_after_s": 2.0},
    },
}  # fmt: skip

# The baseline: a bare Zenoh subscriber on the same streams, with the boats' and the base's
# session settings. Prints "ready" once subscribed, its count on SIGUSR1; SIGTERM or SIGINT (a
# terminal's Ctrl-C reaches the whole group) closes its session and exits.
BASELINE_SUBSCRIBER = r"""
import signal, sys
import zenoh
from onboard.io.peers import ZenohConfig, build_zenoh_config
count = [0]
def on_sample(_sample):
    count[0] += 1
stop = []
signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
signal.signal(signal.SIGINT, lambda *_: stop.append(1))
signal.signal(signal.SIGUSR1, lambda *_: print(count[0], flush=True))
cfg = ZenohConfig(listen=("tcp/127.0.0.1:0",), connect=(sys.argv[1],))
session = zenoh.open(build_zenoh_config(cfg))
sub = session.declare_subscriber(sys.argv[2], on_sample)
print("ready", flush=True)
while not stop:
    signal.pause()
sub.undeclare()
session.close()
"""

# The boats' helper process: `boats_main` below.
BOATS_HELPER = (
    "import sys; from bench.bench_base import boats_main; sys.exit(boats_main(sys.argv[1:]))"
)


def cpu_s(pid: int) -> float:
    """utime + stime of a process, every thread [s]."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# --------------------------------------------------------------------------- the boats' helper


def boats_main(argv: Sequence[str]) -> int:
    """`FLEET_FILE ENDPOINT`: every boat of the fleet file as a FleetLink connected to ENDPOINT,
    publishing at 20 Hz (the boats' phases spread over the period) with fleet time = UTC.
    Prints "ready" once every link is open, the total published on SIGUSR1; SIGTERM or SIGINT
    closes the links and exits."""
    from onboard.app.config import FleetConfig
    from onboard.app.files import load_yaml_file
    from onboard.core.geo import LocalFrame
    from onboard.core.path import build_path, slot_path
    from onboard.core.peer_codec import PeerSample, StatusFlags
    from onboard.core.peer_table import PeerTable
    from onboard.core.schema import build
    from onboard.io.peers import FleetLink, new_boot_epoch
    from onboard.io.zenoh_config import ZenohConfig

    fleet_file, endpoint = argv
    cfg = build(FleetConfig, load_yaml_file(fleet_file), fleet_file)
    if cfg.formation is None or cfg.path is None:
        print("boats: the fleet file has no formation", file=sys.stderr)
        return 2
    frame = LocalFrame(cfg.datum)
    reference = build_path(cfg.path.spec(frame))
    boats = tuple(cfg.formation.slots)
    listens = cfg.formation.listens_to()
    zcfg = ZenohConfig(listen=("tcp/127.0.0.1:0",), connect=(endpoint,), key_prefix=KEY_PREFIX,
                       publish_rate_hz=PUBLISH_RATE_HZ)  # fmt: skip
    stop = threading.Event()

    def on_term(_sig: int, _frame: FrameType | None) -> None:
        stop.set()

    links: list[FleetLink] = []
    published = [0]
    signal.signal(signal.SIGTERM, on_term)
    signal.signal(signal.SIGINT, on_term)
    signal.signal(signal.SIGUSR1, lambda *_: print(published[0], flush=True))
    try:
        for b in boats:
            table = PeerTable(cfg.fleet_id, b, frozenset(boats), listens.get(b, frozenset()))
            link = FleetLink(zcfg, table)
            links.append(link)
            link.open()
        print("ready", flush=True)
        epochs = [new_boot_epoch() for _ in boats]
        slots = [cfg.formation.slot(b) for b in boats]
        paths = [slot_path(reference, s.lateral_m) for s in slots]
        period = 1.0 / PUBLISH_RATE_HZ
        t0 = time.time()
        due = [time.monotonic() + k * period / len(boats) for k in range(len(boats))]
        seq = [0] * len(boats)
        while not stop.is_set():
            k = min(range(len(boats)), key=due.__getitem__)
            stop.wait(max(due[k] - time.monotonic(), 0.0))
            if stop.is_set():
                break
            now = time.time()
            s_m = START_S_M + SPEED_MPS * (now - t0) + slots[k].along_m
            f = paths[k].frame(s_m)
            lat, lon = frame.to_geodetic(f.x_m, f.y_m)
            seq[k] += 1
            links[k].publish(PeerSample(
                cfg.fleet_id, boats[k], epochs[k], seq[k], now, s_m, SPEED_MPS, lat, lon,
                f.gamma_p_rad % (2.0 * math.pi), SPEED_MPS, int(StatusFlags.ENGAGED),
            ))  # fmt: skip
            published[0] += 1
            links[k].drain(now)  # what a boat does with its peers' samples each tick
            due[k] = max(due[k] + period, time.monotonic() - period)
    finally:
        for link in links:
            link.close()
    return 0


# --------------------------------------------------------------------------- child processes


class Child:
    """A child process whose output lines are read by a thread, so waits on them are bounded."""

    def __init__(self, name: str, argv: list[str]) -> None:
        self.name = name
        self.proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True)  # fmt: skip
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def _read(self) -> None:
        for line in self.proc.stdout or ():
            self.lines.put(line.rstrip("\n"))

    def expect(self, test: Callable[[str], bool], timeout_s: float, what: str) -> str:
        """The first line `test(line)` holds for; RuntimeError after `timeout_s` or on exit."""
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0.0:
                raise RuntimeError(f"{self.name}: no {what} within {timeout_s:g} s{self.tail()}")
            try:
                line = self.lines.get(timeout=min(left, 0.5))
            except queue.Empty:
                if self.proc.poll() is not None and self.lines.empty():
                    raise RuntimeError(
                        f"{self.name} exited {self.proc.returncode} before {what}{self.tail()}"
                    ) from None
                continue
            self.seen.append(line)
            if test(line):
                return line

    def ask_count(self) -> None:
        """SIGUSR1: it prints its counter as it is now (read it later with `count`)."""
        self.proc.send_signal(signal.SIGUSR1)

    def count(self, timeout_s: float = 5.0) -> int:
        """The next counter it printed."""
        return int(self.expect(lambda s: s.strip().isdigit(), timeout_s, "count"))

    def tail(self) -> str:
        with contextlib.suppress(queue.Empty):
            while True:
                self.seen.append(self.lines.get_nowait())
        return "".join(f"\n  {x}" for x in self.seen[-20:])

    def stop(self) -> int | None:
        """SIGTERM, a bounded wait, then SIGKILL; its exit code (None: it had to be killed)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
                return None
        return self.proc.returncode


# --------------------------------------------------------------------------- the measurement


def get_state(url: str) -> dict[str, Any] | None:
    """GET /api/state, or None while it does not answer."""
    try:
        with urllib.request.urlopen(f"{url}api/state", timeout=2.0) as resp:
            doc: dict[str, Any] = json.loads(resp.read())
            return doc
    except (urllib.error.URLError, OSError, ValueError):
        return None


def wait_for_boats(url: str, base: Child, timeout_s: float) -> None:
    """Until /api/state shows every boat with a sample under 1 s old."""
    deadline = time.monotonic() + timeout_s
    while True:
        snap = get_state(url)
        rows = [] if snap is None else snap["boats"]
        fresh = [r["id"] for r in rows if r["has_sample"] and r["age_s"] < 1.0]
        if len(fresh) == len(BOATS):
            return
        if base.proc.poll() is not None:
            raise RuntimeError(f"usv-base exited {base.proc.returncode}{base.tail()}")
        if time.monotonic() > deadline:
            silent = "" if snap is not None else " (it does not answer)"
            raise RuntimeError(f"after {timeout_s:g} s /api/state shows fresh only {fresh}{silent}")
        time.sleep(0.2)


async def measure(
    url: str, window_s: float, base: Child, baseline: Child, boats: Child
) -> dict[str, Any]:
    """The WebSocket client over the warm-up and the window; CPU and counters over the window."""
    latencies: list[float] = []
    snapshots = 0
    accepted: list[tuple[float, int]] = []  # (snapshot fleet time, state samples accepted)
    marks: dict[str, float] = {}
    async with (
        aiohttp.ClientSession() as session,
        session.ws_connect(f"{url.replace('http', 'ws', 1)}ws", heartbeat=10.0) as ws,
    ):
        start = time.monotonic() + WARMUP_S
        end = start + window_s
        measuring = False
        while True:
            now = time.monotonic()
            if not measuring and now >= start:
                measuring = True
                marks.update(t0=now, cpu_base0=cpu_s(base.pid), cpu_sub0=cpu_s(baseline.pid))
                baseline.ask_count()
                boats.ask_count()
            if now >= end:
                marks.update(t1=now, cpu_base1=cpu_s(base.pid), cpu_sub1=cpu_s(baseline.pid))
                baseline.ask_count()
                boats.ask_count()
                break
            msg = await ws.receive(timeout=max(end - now, 0.0) + 5.0)
            t_rx = time.time()
            if msg.type != aiohttp.WSMsgType.TEXT:
                raise RuntimeError(f"/ws: {msg.type.name} before the window ended{base.tail()}")
            if not measuring:
                continue
            snap = json.loads(msg.data)
            snapshots += 1
            for row in snap["boats"]:
                if row["has_sample"]:
                    latencies.append(t_rx - row["t_fleet_s"])
            accepted.append((snap["t_fleet_s"], snap["counters"]["accepted"]["state"]))
    # Asked at the window's ends, read after it: the loop never waits on them inside it.
    for child, key in ((baseline, "sub"), (boats, "pub")):
        marks[f"{key}0"] = await asyncio.to_thread(child.count)
        marks[f"{key}1"] = await asyncio.to_thread(child.count)
    wall = marks["t1"] - marks["t0"]
    fleet_s = accepted[-1][0] - accepted[0][0] if len(accepted) > 1 else 0.0
    return {
        "latencies_s": latencies,
        "snapshot_hz": snapshots / wall,
        "accepted_hz": (accepted[-1][1] - accepted[0][1]) / fleet_s if fleet_s > 0 else None,
        "published_hz": (marks["pub1"] - marks["pub0"]) / wall,
        "baseline_hz": (marks["sub1"] - marks["sub0"]) / wall,
        "cpu_base_pct": 100.0 * (marks["cpu_base1"] - marks["cpu_base0"]) / wall,
        "cpu_baseline_pct": 100.0 * (marks["cpu_sub1"] - marks["cpu_sub0"]) / wall,
        "window_s": wall,
    }


def run(work: Path, window_s: float) -> dict[str, Any]:
    """Start usv-base, the boats and the baseline; measure; stop every process on every path."""
    fleet_file = work / f"{FLEET_ID}.yaml"
    fleet_file.write_text(yaml.safe_dump(FLEET, sort_keys=False))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    children: list[Child] = []
    try:
        base = Child("usv-base", [
            sys.executable, "-m", "base.cli", "--fleet", str(fleet_file),
            "--listen", "127.0.0.1:0", "--id", BASE_ID, "--zenoh-listen", endpoint,
            "--key-prefix", KEY_PREFIX,
        ])  # fmt: skip
        children.append(base)
        line = base.expect(lambda s: "page at http://" in s, START_TIMEOUT_S, "page address")
        url = line.split("page at ")[1].split()[0]
        deadline = time.monotonic() + START_TIMEOUT_S
        while get_state(url) is None:
            if time.monotonic() > deadline:
                raise RuntimeError(f"{url}api/state did not answer in {START_TIMEOUT_S:g} s")
            time.sleep(0.1)
        boats = Child("boats", [sys.executable, "-c", BOATS_HELPER, str(fleet_file), endpoint])
        children.append(boats)
        baseline = Child("baseline subscriber", [
            sys.executable, "-c", BASELINE_SUBSCRIBER, endpoint,
            f"{KEY_PREFIX}/{FLEET_ID}/*/state",
        ])  # fmt: skip
        children.append(baseline)
        for child in (boats, baseline):
            child.expect(lambda s: s == "ready", START_TIMEOUT_S, "ready")
        wait_for_boats(url, base, START_TIMEOUT_S)
        got = asyncio.run(measure(url, window_s, base, baseline, boats))
        got["url"] = url
        got["exit_codes"] = {c.name: c.stop() for c in reversed(children)}
        return got
    finally:
        # Last started, first stopped: the helpers before usv-base.
        for child in reversed(children):
            child.stop()


def _raise_exit(signum: int, _frame: FrameType | None) -> None:
    raise SystemExit(128 + signum)  # unwinds through `run`'s cleanup


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=30.0,
                        help="the measuring window after the warm-up [s] (default 30)")  # fmt: skip
    parser.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    args = parser.parse_args(argv)
    if not (math.isfinite(args.seconds) and args.seconds >= 1.0):
        parser.error("--seconds: must be >= 1")
    signal.signal(signal.SIGTERM, _raise_exit)
    with tempfile.TemporaryDirectory(prefix="usv-bench-base-") as tmp:
        try:
            r = run(Path(tmp), args.seconds)
        except (RuntimeError, TimeoutError, OSError, aiohttp.ClientError) as exc:
            print(f"bench_base: {exc}", file=sys.stderr)
            return 1
        except KeyboardInterrupt:
            print("bench_base: interrupted", file=sys.stderr)
            return 130
    lat = median_p99(r["latencies_s"])
    med_ms, p99_ms = (None, None) if lat is None else (1e3 * lat[0], 1e3 * lat[1])
    n = len(BOATS)
    rows: list[Row] = [
        (f"state to page latency, median [ms] ({n} boats, {PUBLISH_RATE_HZ:g} Hz, 1x)", med_ms,
         None),
        ("state to page latency, p99 [ms]", p99_ms, ("<=", 500.0)),
        ("  WebSocket snapshots [Hz]", r["snapshot_hz"], None),
        ("  state samples accepted by usv-base [Hz]", r["accepted_hz"], None),
        ("  state samples published by the boats [Hz]", r["published_hz"], None),
        ("CPU usv-base [% of a core]", r["cpu_base_pct"], ("<=", 10.0)),
        ("baseline: CPU of a bare subscriber to the same streams [%]", r["cpu_baseline_pct"],
         None),
        ("  baseline: samples it received [Hz]", r["baseline_hz"], None),
    ]  # fmt: skip
    codes = json.dumps(r["exit_codes"])
    note = (f"window {r['window_s']:.1f} s after {WARMUP_S:g} s warm-up; "
            f"{len(r['latencies_s'])} latencies; exit codes {codes}")  # fmt: skip
    extra = {"window_s": r["window_s"], "exit_codes": r["exit_codes"]}
    return report("bench_base", rows, args.json, extra, (note,))


if __name__ == "__main__":
    sys.exit(main())
