"""The files `usv-hil rig` writes for its processes: the resolved scenario, fleet and ship files.

Each boat's `usv-onboard` gets a ship file in the same format as at sea (its pty as the flight
controller link, the rig clock, the scenario's controller settings). A fleet (a formation, or
several boats without one) adds one fleet file every boat shares and each boat's Zenoh endpoints
on loopback: a formation's fleet file holds the reference path and the slots, a fleet without a
formation lists its boats and each ship file gives the boat's own path and mission. Every fleet
file carries the scenario's `separation:` (docs/fleet.md). `usv-hil serve` gets the variant as
the rig resolved it, as a scenario file of its own.

A secure fleet (`hil.security: secure`, docs/transport-security.md) gets its keys made for the
run in the variant's directory (`keys/`, the keys API's layout), TLS endpoints, and in each ship
file `fleet.keys_dir` naming that boat's node directory (at sea each boat has its own
/etc/usv/keys); a base station its own node directory (role "base", for `usv-base --keys`);
its rogue gets the identities it attacks with (`rogue/`): a copy of the insider's certificate
and TLS key, and a self-signed certificate.
"""

from __future__ import annotations

import json
import shutil
import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from hil.scenario import ResolvedScenario, ScenarioConfig, boat_path_spec, boat_speed_mps
from onboard.core.path import PathSpec
from onboard.core.schema import ConfigError, to_plain
from onboard.io.clock import ack_path_for

__all__ = [
    "RigKeys",
    "check_rig_scenario",
    "fleet_file_for",
    "fleet_id_of",
    "fleet_sections_for",
    "free_tcp_ports",
    "is_fleet",
    "make_fleet_keys",
    "ship_file_for",
    "write_resolved_scenario",
    "zenoh_endpoints",
]


def write_resolved_scenario(r: ResolvedScenario, out_dir: Path) -> Path:
    """The variant as the rig resolved it (overrides included), as a scenario file of its own,
    so `usv-hil serve` runs exactly that: file paths in it made absolute. The file's one
    variant, empty, carries the variant's name: `usv-hil serve --variant NAME` runs and
    reports it under that name."""
    raw: dict[str, Any] = json.loads(json.dumps(r.raw))  # a deep copy of plain data
    raw["variants"] = {r.variant: {}}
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


def is_fleet(cfg: ScenarioConfig) -> bool:
    """A fleet over Zenoh: a formation, or several boats sharing their states for separation."""
    return cfg.formation is not None or len(cfg.boats) > 1


def check_rig_scenario(r: ResolvedScenario) -> None:
    """The rig-only settings that need the whole scenario (ConfigError naming the key)."""
    cfg = r.config
    if cfg.hil.trial is not None and len(cfg.boats) != 1:
        raise ConfigError(str(r.source), "hil.trial", "a sea trial is run by one boat alone")
    hil = cfg.hil
    for key, named in (
        ("hil.rogue_spoof", hil.rogue_spoof),
        ("hil.rogue_insider", (hil.rogue_insider,) if hil.rogue_insider else ()),
    ):
        unknown = sorted(set(named) - set(cfg.boats))
        if unknown:
            raise ConfigError(str(r.source), key, f"not boats of the scenario: {unknown}")
    if hil.security != "none" and not is_fleet(cfg):
        raise ConfigError(str(r.source), "hil.security", "a lone boat has no fleet link")
    drop = cfg.hil.peer_drop
    if drop is None:
        return
    if not is_fleet(cfg):
        raise ConfigError(str(r.source), "hil.peer_drop", "a lone boat has no peers to drop")
    if drop.boat not in cfg.boats:
        known = ", ".join(cfg.boats)
        raise ConfigError(
            str(r.source), "hil.peer_drop.boat", f"unknown boat {drop.boat!r} (boats: {known})"
        )


def _path_plain(spec: PathSpec) -> dict[str, Any]:
    return {
        "waypoints": [list(p) for p in spec.waypoints],
        "kind": spec.kind,
        "turn_radius_m": spec.turn_radius_m,
    }


def fleet_file_for(r: ResolvedScenario) -> dict[str, Any]:
    """The fleet file every boat shares: datum, u_d and separation, and a formation's reference
    path, slots, graph and gains, or a fleet without one's list of boats; and the `security:`
    `hil.security` asks for (none: no section)."""
    cfg = r.config
    raw_sep = r.raw.get("separation")
    fleet: dict[str, Any] = {
        "fleet_id": fleet_id_of(r),
        "datum": to_plain(cfg.hil.datum),
        "mission": {
            "speed_mps": cfg.mission.speed_mps,
            "speed_reference": cfg.mission.speed_reference,
        },
    }
    if cfg.formation is not None:
        fleet["path"] = _path_plain(cfg.path)
        fleet["formation"] = r.raw["formation"]
    else:
        fleet["boats"] = list(cfg.boats)
    fleet["separation"] = dict(raw_sep) if isinstance(raw_sep, dict) else to_plain(cfg.separation)
    if cfg.base is not None:
        fleet["base_station"] = cfg.base.id
    if cfg.hil.security == "secure":
        fleet["security"] = {"require_signatures": True}  # keys: each ship file's keys_dir
    elif cfg.hil.security == "insecure":
        fleet["security"] = {"insecure": True}
    return fleet


@dataclass(frozen=True)
class RigKeys:
    """A secure run's keys: the fleet key directory (`keys_dir/nodes/<boat>` is what each boat
    gets), the base station's node directory (None without a base), and the rogue's identities
    (None where the run has no insider)."""

    keys_dir: Path
    stranger_dir: Path
    insider_dir: Path | None
    base_dir: Path | None = None


def make_fleet_keys(r: ResolvedScenario, out_dir: Path) -> RigKeys:
    """The fleet's keys for this run, made afresh with the keys API (a CA, each boat's
    certificate for 127.0.0.1 and signing key, and the base station's, role "base", when the
    scenario has one: `usv-onboard keys add-base`), and the rogue's identities: a copy of the
    insider's certificate and TLS key only (not its signing key), and a self-signed certificate
    for the first boat the rogue spoofs. Every node directory holds the whole keyring (the keys
    API rewrites each one at every add), so each boat's access control lets the base put the
    mission and commands (`onboard.io.fleet_agent.transport_security`)."""
    from hil.rogue import self_signed_identity
    from onboard.app.keys import TLS_CERT, TLS_KEY, add_node, init_fleet, node_dir

    cfg = r.config
    keys_dir = out_dir / "keys"
    rogue_dir = out_dir / "rogue"
    for d in (keys_dir, rogue_dir):
        shutil.rmtree(d, ignore_errors=True)
    init_fleet(keys_dir, fleet_id_of(r))
    for boat in cfg.boats:
        add_node(keys_dir, boat, "boat", ips=("127.0.0.1",))
    base_dir = None
    if cfg.base is not None:
        base_dir = add_node(keys_dir, cfg.base.id, "base", ips=("127.0.0.1",))
    victim = (*cfg.hil.rogue_spoof, *cfg.boats)[0]
    stranger = self_signed_identity(rogue_dir / "self-signed", victim, ips=("127.0.0.1",))
    insider = None
    if cfg.hil.rogue_insider is not None:
        insider = rogue_dir / f"insider-{cfg.hil.rogue_insider}"
        insider.mkdir(parents=True)
        for name in (TLS_CERT, TLS_KEY):
            shutil.copy2(node_dir(keys_dir, cfg.hil.rogue_insider) / name, insider / name)
    return RigKeys(keys_dir, stranger, insider, base_dir)


def fleet_sections_for(
    r: ResolvedScenario,
    fleet_path: Path,
    ports: list[int],
    keys: RigKeys | None = None,
) -> dict[str, dict[str, Any]]:
    """Each boat's ship-file `fleet:` section: the shared fleet file, its Zenoh session on
    loopback (TLS on a secure fleet, with the scenario's `onboard.fleet.zenoh` settings), its
    own key directory under `keys` on a secure fleet, and for every boat but the one
    `hil.peer_drop` names, that boat's lossy radio (`drop_samples_from`, bench only)."""
    from onboard.app.keys import node_dir

    boats = list(r.config.boats)
    proto = "tls" if r.config.hil.security == "secure" else "tcp"
    zenoh = zenoh_endpoints(boats, ports, proto)
    extra_zenoh = (r.raw.get("onboard") or {}).get("fleet", {}).get("zenoh", {})
    drop = r.config.hil.peer_drop
    sections: dict[str, dict[str, Any]] = {}
    for b in boats:
        section: dict[str, Any] = {"file": str(fleet_path), "zenoh": {**extra_zenoh, **zenoh[b]}}
        if keys is not None:
            section["keys_dir"] = str(node_dir(keys.keys_dir, b))
        if drop is not None and b != drop.boat:
            section["drop_samples_from"] = to_plain(drop)
        sections[b] = section
    return sections


def zenoh_endpoints(
    boats: list[str], ports: list[int], proto: str = "tcp"
) -> dict[str, dict[str, Any]]:
    """Each boat listens on its own loopback port and connects to a few others as seeds;
    gossip completes the mesh (docs/design.md §4). Small fleets connect to everyone."""
    eps = [f"{proto}/127.0.0.1:{p}" for p in ports]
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

    `fleet` is the ship file's fleet section ({file, zenoh, ...}) for a fleet scenario. A
    formation boat takes its path and mission from the fleet file; a boat of a fleet without a
    formation gives its own, as a lone boat does (with its datum too).
    """
    cfg = r.config
    hil = cfg.hil
    vessel_path = (r.source.parent / cfg.vessel).resolve()
    mission = {
        "path": _path_plain(boat_path_spec(cfg, boat)),
        "mission": {
            "speed_mps": boat_speed_mps(cfg, boat),
            "speed_reference": cfg.mission.speed_reference,
        },
    }
    own: dict[str, Any]
    if fleet is None:
        own = {"datum": to_plain(hil.datum), **mission}
    elif cfg.formation is not None:
        own = {"fleet": fleet}
    else:
        own = {"fleet": fleet, **mission}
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
        if key in ("path", "fence") and isinstance(value, dict) and value.get("source") == "fc":
            ship[key] = value  # from the flight controller: the scenario's own is not given
            continue
        ship[key] = value if not isinstance(value, dict) else {**ship.get(key, {}), **value}
    return ship
