"""The files `usv-hil rig` writes for its processes: the resolved scenario, fleet and ship files.

Each boat's `usv-onboard` gets a ship file in the same format as at sea (its pty as the flight
controller link, the rig clock, the scenario's controller settings); a formation adds one fleet
file every boat shares and each boat's Zenoh endpoints on loopback. `usv-hil serve` gets the
variant as the rig resolved it, as a scenario file of its own.
"""

from __future__ import annotations

import json
import socket
from pathlib import Path
from typing import Any

import yaml

from hil.scenario import ResolvedScenario
from onboard.core.schema import to_plain
from onboard.io.clock import ack_path_for

__all__ = [
    "fleet_file_for",
    "fleet_id_of",
    "free_tcp_ports",
    "ship_file_for",
    "write_resolved_scenario",
    "zenoh_endpoints",
]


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
    gossip completes the mesh (docs/design.md §4). Small fleets connect to everyone."""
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
