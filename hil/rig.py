"""`usv-hil rig`: the real processes on the bench: one emulator, one `usv-onboard` per boat.

The rig writes a ship file per boat (the boat's pty, the rig clock, the scenario's controller
settings), starts `usv-hil serve` and then each `usv-onboard` as separate processes, injects the
process faults the scenario names (SIGKILL, SIGSTOP/SIGCONT, restart) at simulated times, and
stops everything cleanly: children get SIGTERM, then SIGKILL after a grace period, and die with
the rig if the rig itself dies (PR_SET_PDEATHSIG). `usv-onboard` gets nothing from the simulator
but MAVLink bytes and the clock; metrics come only from the emulator's truth records.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
import yaml

from hil.metrics import BoatTrace, compute_metrics, formation_metrics
from hil.scenario import ResolvedScenario, resolve
from hil.serve import with_speed
from hil.sim import fence_area_of, fence_metrics
from onboard.core.formation import along_track
from onboard.core.path import OffsetPath, build_path, errors, project
from onboard.core.path import Path as Track
from onboard.core.schema import ConfigError, to_plain
from onboard.core.thrusters import normalised_to_forces
from onboard.core.vessel import VesselModel
from onboard.io.clock import SharedClock, ack_path_for

Progress = Callable[[str], None]
_PR_SET_PDEATHSIG = 1
_CLK_TCK = os.sysconf("SC_CLK_TCK")


def _die_with_parent() -> None:  # pragma: no cover - runs in the child before exec
    """Children must not outlive the rig, even if it is SIGKILLed (Linux prctl)."""
    with contextlib.suppress(OSError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


@dataclass
class Child:
    name: str
    argv: list[str]
    log_path: Path
    proc: subprocess.Popen[bytes] | None = None
    _log: IO[bytes] | None = None
    cpu_done_s: float = 0.0  # CPU of earlier incarnations (a restarted process)
    _cpu_now_s: float = 0.0  # the running one's, as last sampled

    def sample_cpu(self) -> None:
        """User + system CPU of the running process, from /proc (Linux)."""
        if self.proc is None or self.proc.poll() is not None:
            return
        try:
            fields = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
            self._cpu_now_s = (int(fields[11]) + int(fields[12])) / _CLK_TCK
        except (OSError, IndexError, ValueError):
            pass

    @property
    def cpu_s(self) -> float:
        return self.cpu_done_s + self._cpu_now_s

    def start(self) -> None:
        self.cpu_done_s += self._cpu_now_s
        self._cpu_now_s = 0.0
        self._log = open(self.log_path, "ab")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            self.argv,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            preexec_fn=_die_with_parent,  # safe: the rig holds no threads or zenoh session
        )

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def signal(self, sig: int) -> None:
        if self.alive():
            assert self.proc is not None
            self.proc.send_signal(sig)

    def stop(self, grace_s: float = 5.0) -> int | None:
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)  # a stopped process cannot act on SIGTERM
            self.proc.terminate()
            try:
                self.proc.wait(grace_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5.0)
        if self._log is not None:
            self._log.close()
            self._log = None
        return self.proc.returncode


def write_resolved_scenario(r: ResolvedScenario, out_dir: Path) -> Path:
    """The variant as the rig resolved it (overrides included), as a scenario file of its own,
    so `usv-hil serve` runs exactly that: file paths in it made absolute."""
    raw: dict[str, Any] = json.loads(json.dumps(r.raw))  # a deep copy of plain data
    raw.pop("variants", None)
    base = r.source.parent
    raw["vessel"] = str((base / raw["vessel"]).resolve())
    plant = raw.get("plant") or {}
    if plant.get("vessel"):
        plant["vessel"] = str((base / plant["vessel"]).resolve())
    fence = raw.get("fence") or {}
    if fence.get("plan_file"):
        fence["plan_file"] = str((base / fence["plan_file"]).resolve())
    path = out_dir / "scenario.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


def free_tcp_ports(n: int) -> list[int]:
    """n loopback ports nobody listens on right now (the kernel picks them)."""
    sockets = [socket.socket(socket.AF_INET, socket.SOCK_STREAM) for _ in range(n)]
    try:
        for sock in sockets:
            sock.bind(("127.0.0.1", 0))
        return [sock.getsockname()[1] for sock in sockets]
    finally:
        for sock in sockets:
            sock.close()


def fleet_id_of(r: ResolvedScenario) -> str:
    return r.config.name[:31]


def fleet_file_for(r: ResolvedScenario) -> dict[str, Any]:
    """The fleet file every boat shares: reference path, u_d, slots, graph, gains."""
    cfg = r.config
    return {
        "fleet_id": fleet_id_of(r),
        "datum": to_plain(cfg.hil.datum),
        "path": {"waypoints": [list(p) for p in cfg.path.waypoints], "kind": cfg.path.kind},
        "mission": {"speed_mps": cfg.mission.speed_mps},
        "formation": r.raw["formation"],
    }


def zenoh_endpoints(boats: list[str], ports: list[int]) -> dict[str, dict[str, Any]]:
    """Each boat listens on its own loopback port and connects to a few others as seeds;
    gossip completes the mesh (DESIGN 4). Small fleets connect to everyone."""
    eps = [f"tcp/127.0.0.1:{p}" for p in ports]
    n = len(boats)
    out = {}
    for k, boat in enumerate(boats):
        seeds = range(n) if n <= 6 else {0, (k - 1) % n, (k + 1) % n, (k + 2) % n}
        out[boat] = {"listen": [eps[k]], "connect": [eps[i] for i in sorted(seeds) if i != k]}
    return out


def ship_file_for(
    r: ResolvedScenario,
    boat: str,
    link_dir: Path,
    clock_path: Path,
    records_dir: Path,
    fleet: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The ship file a boat's `usv-onboard` gets on the bench (same format as at sea).

    `fleet` is the ship file's fleet section ({file, zenoh}) for a formation scenario.
    """
    cfg = r.config
    hil = cfg.hil
    vessel_path = (r.source.parent / cfg.vessel).resolve()
    own: dict[str, Any] = (
        {"fleet": fleet}
        if fleet is not None
        else {
            "datum": to_plain(hil.datum),
            "path": {"waypoints": [list(p) for p in cfg.path.waypoints], "kind": cfg.path.kind},
            "mission": {"speed_mps": cfg.mission.speed_mps},
        }
    )
    ship: dict[str, Any] = {
        "boat_id": boat,
        "vessel": str(vessel_path),
        **own,
        "link": {
            "device": str(link_dir / f"{boat}.pty"),
            "baud": 921600,
            "command_rate_hz": min(20.0, cfg.control_rate_hz),
        },
        "thrusters": to_plain(hil.thrusters),
        "autopilot": r.raw.get("autopilot", {}),
        "loop": {"rate_hz": cfg.control_rate_hz},
        "clock": {
            "source": "rig",
            "path": str(clock_path),
            "ack_path": str(ack_path_for(clock_path, boat)),
        },
        "records": {"dir": str(records_dir)},
    }
    if cfg.fence.enabled:
        fence = dict(r.raw["fence"])
        if fence.get("plan_file"):
            fence["plan_file"] = str((r.source.parent / fence["plan_file"]).resolve())
        ship["fence"] = fence
    for key, value in (r.raw.get("onboard") or {}).items():
        if key == "fleet":
            continue  # merged into the fleet section by the caller
        ship[key] = value if not isinstance(value, dict) else {**ship.get(key, {}), **value}
    return ship


def _wait_for(predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise TimeoutError(f"rig: timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(0.01)


def load_truth(path: Path) -> dict[str, np.ndarray]:
    data = np.genfromtxt(path, delimiter=",", names=True, dtype=float)
    return {name: np.atleast_1d(data[name]) for name in data.dtype.names or ()}


def own_path_of(r: ResolvedScenario, boat: str) -> Track:
    """The path a boat follows: the reference, or its formation slot's offset of it."""
    reference = build_path(r.config.path)
    formation = r.config.formation
    lateral = 0.0 if formation is None else formation.slot(boat).lateral_m
    return OffsetPath(reference, lateral) if lateral else reference


def trace_from_truth(
    r: ResolvedScenario, truth: dict[str, np.ndarray], boat: str | None = None
) -> BoatTrace:
    """Score at the controller's pivot point, from the emulator's truth only."""
    vessel = VesselModel(r.vessel)
    path = own_path_of(r, boat) if boat is not None else build_path(r.config.path)
    x, y, psi = truth["x_m"], truth["y_m"], truth["psi_rad"]
    x_b = x + vessel.eps_m * np.cos(psi)
    y_b = y + vessel.eps_m * np.sin(psi)
    y_e = np.empty_like(x_b)
    w = path.nearest(float(x_b[0]), float(y_b[0]))
    for i in range(len(x_b)):
        w = project(path, float(x_b[i]), float(y_b[i]), w)
        y_e[i] = errors(path.frame(w), float(x_b[i]), float(y_b[i]))[1]
    thr = r.config.hil.thrusters
    forces = [
        normalised_to_forces(thr, a, b)
        for a, b in zip(truth["throttle"], truth["steering"], strict=True)
    ]
    T_u = np.array([f[0] for f in forces])
    T_r = np.array([f[1] for f in forces])
    u_c = truth.get("u_c", np.full_like(psi, np.nan))
    u_ref = np.where(np.isfinite(u_c), u_c, r.config.mission.speed_mps)
    psi_d = truth.get("psi_d", np.full_like(psi, np.nan))
    psi_d = np.where(np.isfinite(psi_d), psi_d, psi)  # before the first report: no error
    px, py = path.sample(400)
    return BoatTrace(
        t_s=truth["t_s"], x_m=x_b, y_m=y_b, psi_rad=psi, u_mps=truth["u_mps"],
        r_rad_s=truth["r_rad_s"], y_e_m=y_e, psi_d_rad=psi_d,
        u_mission_mps=u_ref, T_u_n=T_u, T_r_nm=T_r, path_x_m=px, path_y_m=py,
    )  # fmt: skip


def xi_from_truth(r: ResolvedScenario, boat: str, trace: BoatTrace) -> np.ndarray:
    """xi_j = s_j - a_j from the true pivot positions, s_j in reference arc length (METHOD 6.1)."""
    assert r.config.formation is not None
    reference = build_path(r.config.path)
    a = r.config.formation.slot(boat).along_m
    xi = np.empty_like(trace.x_m)
    w = reference.nearest(float(trace.x_m[0]), float(trace.y_m[0]))
    for i in range(len(xi)):
        at = along_track(reference, float(trace.x_m[i]), float(trace.y_m[i]), 0.0, 0.0, w)
        w = at.w
        xi[i] = at.s_m - a
    return xi


def live_mask(t_s: np.ndarray, boats: list[str], events: list[dict[str, Any]]) -> np.ndarray:
    """Which boats are part of the formation at each tick: not while killed or stopped."""
    live = np.ones((len(t_s), len(boats)), dtype=bool)
    for k, boat in enumerate(boats):
        down_since: float | None = None
        for e in sorted((e for e in events if e["boat"] == boat), key=lambda e: e["t_s"]):
            if e["action"] in ("kill", "stop"):
                down_since = e["t_s"] if down_since is None else down_since
            elif e["action"] in ("restart", "cont") and down_since is not None:
                live[(t_s >= down_since) & (t_s < e["t_s"]), k] = False
                down_since = None
        if down_since is not None:
            live[t_s >= down_since, k] = False
    return live


def run_variant(
    r: ResolvedScenario, out_dir: Path, progress: Progress | None = print
) -> dict[str, Any]:
    """Run one variant with real processes; returns its metrics.json entry."""
    cfg = r.config
    out_dir.mkdir(parents=True, exist_ok=True)
    # Short paths: a pty symlink path must stay well below the socket/termios limits.
    work = Path(tempfile.mkdtemp(prefix="usv-rig-"))
    link_dir = work / "links"
    link_dir.mkdir()
    clock_path = work / "clock"
    records = out_dir / "records"
    ships = {}
    boats = list(cfg.boats)
    fleet_sections: dict[str, dict[str, Any]] = {}
    endpoints: list[str] = []
    if cfg.formation is not None:
        fleet_path = out_dir / "fleet.yaml"
        fleet_path.write_text(yaml.safe_dump(fleet_file_for(r), sort_keys=False))
        zenoh = zenoh_endpoints(boats, free_tcp_ports(len(boats)))
        extra_zenoh = (r.raw.get("onboard") or {}).get("fleet", {}).get("zenoh", {})
        for b in boats:
            fleet_sections[b] = {"file": str(fleet_path), "zenoh": {**extra_zenoh, **zenoh[b]}}
            endpoints += zenoh[b]["listen"]
    for boat in cfg.boats:
        ship = ship_file_for(r, boat, link_dir, clock_path, records, fleet_sections.get(boat))
        ship_path = out_dir / f"ship_{boat}.yaml"
        ship_path.write_text(yaml.safe_dump(ship, sort_keys=False))
        ships[boat] = ship_path
    # Validate every ship file before starting anything (errors name the ship file).
    from onboard.app.config import load_ship

    for ship_path in ships.values():
        load_ship(ship_path)
    serve = Child(
        "serve",
        [sys.executable, "-m", "hil.cli", "serve", str(write_resolved_scenario(r, out_dir)),
         "--out", str(out_dir), "--link-dir", str(link_dir), "--clock", str(clock_path),
         "--speed", str(cfg.hil.speed_factor), "--wait-onboard-s", "60"],
        out_dir / "serve.log",
    )  # fmt: skip
    onboards = {
        b: Child(
            b,
            [sys.executable, "-m", "onboard.app.cli", "--config", str(p)],
            out_dir / f"onboard_{b}.log",
        )
        for b, p in ships.items()
    }
    rogue_argv = [
        sys.executable, "-m", "hil.rogue", "--fleet", fleet_id_of(r), "--boats", ",".join(boats),
        "--connect", ",".join(endpoints), "--rate-hz", str(cfg.hil.rogue_rate_hz),
        "--duration-s", "86400", "--seed", str(cfg.hil.seed),
    ]  # fmt: skip
    with_rogue = cfg.hil.rogue_rate_hz > 0.0 and cfg.formation is not None
    rogue = Child("rogue", rogue_argv, out_dir / "rogue.log") if with_rogue else None
    wall0 = time.monotonic()
    events: list[dict[str, Any]] = []
    try:
        serve.start()
        _wait_for(
            lambda: clock_path.exists() and all((link_dir / f"{b}.pty").exists() for b in ships),
            60.0,
            "the emulator's links and clock",
        )
        clock = SharedClock(clock_path)
        for child in onboards.values():
            child.start()
        if rogue is not None:
            rogue.start()
        faults = sorted(cfg.hil.process_faults, key=lambda f: f.at_s)
        next_report = 0.0
        last_cpu_sample = time.monotonic()
        while serve.alive():
            now = clock.now_s()
            while faults and now >= faults[0].at_s:
                f = faults.pop(0)
                _apply_process_fault(f.action, onboards[f.boat])
                events.append({"t_s": now, "boat": f.boat, "action": f.action})
                if progress:
                    progress(f"  t={now:6.1f} s  {f.action} {f.boat}")
            if progress and now >= next_report:
                progress(f"  [{r.variant}] t={now:6.1f} s / {cfg.duration_s:.0f} s")
                next_report += 50.0
            for b, child in onboards.items():
                code = child.proc.poll() if child.proc is not None else None
                faulted = any(e["boat"] == b for e in events)
                if code not in (None, 0) and not faulted:
                    raise RuntimeError(
                        f"rig: usv-onboard for {b} exited with {code}; see {child.log_path}"
                    )
            if time.monotonic() - last_cpu_sample >= 1.0:
                for child in (serve, *onboards.values(), *([rogue] if rogue else [])):
                    child.sample_cpu()
                last_cpu_sample = time.monotonic()
            time.sleep(0.02)
        clock.close()
    finally:
        codes = {b: c.stop() for b, c in onboards.items()}
        if rogue is not None:
            codes["rogue"] = rogue.stop()
        serve_code = serve.stop()
        shutil.rmtree(work, ignore_errors=True)
    wall = time.monotonic() - wall0
    if serve_code != 0:
        raise RuntimeError(f"rig: usv-hil serve exited with {serve_code}; see {serve.log_path}")
    per_boat: dict[str, Any] = {}
    traces = {}
    window = (cfg.steady_start_s, cfg.steady_end_s)
    for b in cfg.boats:
        truth = load_truth(out_dir / f"truth_{b}.csv")
        trace = traces[b] = trace_from_truth(r, truth, b)
        trace.to_csv(out_dir / f"{r.variant}_{b}.csv")
        per_boat[b] = compute_metrics(trace, cfg.settle_band_m, window).to_dict()
        if cfg.formation is not None:
            # Reported by each usv-onboard over MAVLink (NAMED_VALUE_FLOAT), counted across
            # restarts (a restarted process starts its counters from zero).
            for name in ("peer_rej", "fallbacks"):
                per_boat[b][name] = _cumulative(truth.get(name, np.zeros(1)))
    area = fence_area_of(r)
    if area is not None:
        for b, tr in traces.items():
            per_boat[b].update(fence_metrics(area, tr.x_m, tr.y_m))
    formation: dict[str, Any] | None = None
    if cfg.formation is not None:
        n = min(len(tr.t_s) for tr in traces.values())
        t = traces[boats[0]].t_s[:n]
        xi = np.column_stack([xi_from_truth(r, b, traces[b])[:n] for b in boats])
        x = np.column_stack([traces[b].x_m[:n] for b in boats])
        y = np.column_stack([traces[b].y_m[:n] for b in boats])
        live = live_mask(t, boats, events)
        formation = dict(formation_metrics(t, xi, x, y, window, live).to_dict())
        formation["recovery"] = recovery_times(t, xi, live, events)
    serve_stats = (
        json.loads((out_dir / "serve.json").read_text())
        if (out_dir / "serve.json").exists()
        else {}
    )
    return {
        "sim_time_s": cfg.duration_s,
        "wall_time_s": wall,
        "real_time_factor": cfg.duration_s / wall if wall > 0 else math.inf,
        "config": to_plain(cfg) | {"plant_params": to_plain(r.plant)},
        "boats": per_boat,
        **({"formation": formation} if formation is not None else {}),
        "exit_codes": {"serve": serve_code, **codes},
        "events": events,
        "serve": serve_stats,
        # CPU seconds per process over the run (sampled once a wall second), for bench/.
        "cpu_s": {
            c.name: round(c.cpu_s, 3)
            for c in (serve, *onboards.values(), *([rogue] if rogue else []))
        },
    }


def _cumulative(series: np.ndarray) -> int:
    """Total of a counter sampled over a run in which the counting process restarted."""
    values = np.nan_to_num(np.asarray(series, dtype=float), nan=0.0)
    total = 0.0
    last = 0.0
    for v in values:
        if v < last:  # reset: the process restarted
            total += last
        last = v
    return int(total + last)


def recovery_times(
    t_s: np.ndarray, xi: np.ndarray, live: np.ndarray, events: list[dict[str, Any]]
) -> list[dict[str, Any]]:
    """For each restart/cont: how long until every live |formation error| < 2 m and stays so
    (or until the next fault)."""
    from hil.metrics import FORMATION_CONVERGED_M, formation_errors

    err = np.abs(np.nan_to_num(formation_errors(xi, live), nan=0.0))
    bad = np.any(err >= FORMATION_CONVERGED_M, axis=1)
    out = []
    times = sorted(e["t_s"] for e in events)
    for e in events:
        if e["action"] not in ("restart", "cont"):
            continue
        t0 = e["t_s"]
        later = [t for t in times if t > t0]
        t1 = later[0] if later else math.inf
        seg = (t_s >= t0) & (t_s < t1)
        idx = np.flatnonzero(seg)
        if idx.size == 0:
            continue
        bad_idx = idx[bad[idx]]
        if bad_idx.size == 0:
            rec: float | None = 0.0
        elif bad_idx[-1] == idx[-1]:
            rec = None  # still out at the end of the segment
        else:
            rec = float(t_s[bad_idx[-1] + 1] - t0)
        out.append({"t_s": t0, "boat": e["boat"], "action": e["action"], "recovered_after_s": rec})
    return out


def _apply_process_fault(action: str, child: Child) -> None:
    if action == "kill":
        child.signal(signal.SIGKILL)
    elif action == "stop":
        child.signal(signal.SIGSTOP)
    elif action == "cont":
        child.signal(signal.SIGCONT)
    elif action == "restart":
        child.stop(grace_s=0.0)  # a no-op on a process that is already gone
        child.start()


def rig_main(
    scenario: str,
    out: str,
    variant: str | None,
    speed: float | None = None,
    progress: Progress | None = print,
) -> int:
    try:
        resolved = resolve(scenario, variant)
        if speed is not None:
            resolved = [with_speed(r, speed) for r in resolved]
    except ConfigError as exc:
        print(f"usv-hil: config error: {exc}", file=sys.stderr)
        return 2
    out_dir = Path(out)
    runs = {}
    for r in resolved:
        if progress:
            progress(
                f"{r.config.name} / {r.variant}: rig, {len(r.config.boats)} boat(s), "
                f"{r.config.duration_s:.0f} s"
            )
        runs[r.variant] = run_variant(r, out_dir / r.variant, progress)
        if progress:
            for b, m in runs[r.variant]["boats"].items():
                progress("  " + b + ": " + ", ".join(f"{k}={v}" for k, v in m.items()))
    doc = {"scenario": resolved[0].config.name, "runs": runs}
    (out_dir / "metrics.json").write_text(json.dumps(doc, indent=2, default=str) + "\n")
    if progress:
        progress(f"wrote {out_dir / 'metrics.json'}")
    return 0
