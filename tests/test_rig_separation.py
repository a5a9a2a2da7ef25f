"""Collision avoidance with real processes: `usv-hil serve` + one `usv-onboard` per boat + Zenoh.

Fleets without a formation (each boat on its own path, sharing its state for the separation
layer only) in the encounters of config/scenarios/crossing.yaml and swap.yaml, on the rig's clock
at the scenarios' 4x with their fixed seeds; times are simulated seconds. The closest approach
comes from the emulator's truth (body origins, `formation.min_separation_m`); that a boat avoided
comes from its own NAMED_VALUE_FLOAT "avoid" in the truth rows and its STATUSTEXT.

`avoid-lossy` adds a lossy radio (every other boat drops 20 % of usv2's samples, seeded) and a
rogue publisher on the fleet's keys. CI runs crossing and swap `avoid-lossy` at 8x (about 25 s
of wall time each); `-m full` adds every encounter's `avoid` and the `off` variants, which show the
encounters are real: without the layer the boats come within one hull length.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest
import yaml

from hil.rig import fleet_counters_of, run_variant, write_run_files
from hil.scenario import ResolvedScenario, load_scenario, resolve, resolve_mapping
from hil.serve import with_speed
from hil.shipfiles import (
    check_rig_scenario,
    fleet_file_for,
    fleet_sections_for,
    free_tcp_ports,
    ship_file_for,
)
from onboard.app.config import load_ship
from onboard.core.schema import ConfigError, deep_merge

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "config" / "scenarios"

pytestmark = pytest.mark.rig

# CI's two encounter runs at 8x instead of the scenarios' 4x, to keep the default suite short:
# two boats leave the two cores the headroom (`-m full` runs every encounter at 4x).
LOSSY_RIG_SPEED = 8.0

# Kept apart: at least two hull lengths between body origins (the layer's safe distance is 2.5).
KEEP_HULLS = 2.0
# Without the layer these encounters are collisions: closer than one hull length.
OFF_HULLS = 1.0


def _run(
    tmp_path_factory: pytest.TempPathFactory, scenario: str, variant: str, speed: float = 0.0
) -> tuple[ResolvedScenario, Path, dict[str, Any]]:
    """`speed` > 0 runs the rig at that factor instead of the scenario's."""
    r = resolve(SCENARIOS / f"{scenario}.yaml", variant)[0]
    if speed > 0.0:
        r = with_speed(r, speed)
    out = tmp_path_factory.mktemp(f"{scenario}-{variant}")
    return r, out, run_variant(r, out, progress=None)


def _avoid_texts(out: Path, boat: str) -> list[str]:
    """The boat's "USV avoid: ..." and "USV blind: ..." STATUSTEXTs, in order."""
    texts = [ln.split("\t")[-1] for ln in (out / f"statustext_{boat}.log").read_text().splitlines()]
    return [t for t in texts if t.startswith(("USV avoid: ", "USV blind: "))]


def _check_kept_apart(r: ResolvedScenario, out: Path, doc: dict[str, Any]) -> None:
    f = doc["formation"]
    limit = KEEP_HULLS * r.vessel.length_m
    assert f["min_separation_m"] >= limit, (f, limit)
    assert all(code == 0 for code in doc["exit_codes"].values()), doc["exit_codes"]
    avoided = [b for b, m in doc["boats"].items() if m["avoid_time_s"] > 0.0]
    assert avoided, doc["boats"]  # the layer acted (the give-way boat at least)
    for boat, m in doc["boats"].items():
        texts = _avoid_texts(out, boat)
        # A boat that avoided said so on entry, and was clear again by the end.
        assert (boat in avoided) == bool(texts), (boat, m["avoid_time_s"], texts)
        assert not texts or "clear of" in texts[-1] or "data back" in texts[-1], (boat, texts)
        assert m["peak_thrust_n"] <= 30.0 + 1e-6 and m["peak_torque_nm"] <= 40.0 + 1e-6, m


def _check_lossy(out: Path, doc: dict[str, Any]) -> None:
    """Every boat but usv2 dropped about a fifth of what came on usv2's key; the rogue's
    samples were rejected."""
    published = fleet_counters_of(out / "onboard_usv2.log")["link_published"]
    for boat, m in doc["boats"].items():
        assert m["peer_rej"] > 0, (boat, m)
        if boat == "usv2":
            assert "injected_drops" not in m, m
            continue
        # usv2's own samples plus the rogue's on its key; 20 % of at least the former.
        assert m["injected_drops"] >= 0.15 * published, (boat, m, published)
        rx = fleet_counters_of(out / f"onboard_{boat}.log")["link_rx"]
        assert m["injected_drops"] <= 0.25 * rx, (boat, m, rx)


def test_rig_files_for_a_fleet_without_formation(tmp_path: Path) -> None:
    """What the rig writes before it starts anything: the fleet file lists the boats and carries
    the separation settings, each ship file gives its boat's own path and mission, and every
    boat but usv2 gets usv2's lossy radio."""
    r = resolve(SCENARIOS / "crossing.yaml", "avoid-lossy")[0]
    fleet = fleet_file_for(r)
    assert fleet["boats"] == ["usv1", "usv2"] and "path" not in fleet and "formation" not in fleet
    assert fleet["separation"]["enabled"] is True
    fleet_path = tmp_path / "fleet.yaml"
    fleet_path.write_text(yaml.safe_dump(fleet))
    sections = fleet_sections_for(r, fleet_path, free_tcp_ports(2))
    assert sections["usv1"]["drop_samples_from"] == {"boat": "usv2", "fraction": 0.2, "seed": 1}
    assert "drop_samples_from" not in sections["usv2"]
    for boat, first in (("usv1", (-150.0, 0.0)), ("usv2", (0.0, -150.0))):
        path = tmp_path / f"ship_{boat}.yaml"
        ship = ship_file_for(r, boat, tmp_path, tmp_path / "clock", tmp_path, sections[boat])
        path.write_text(yaml.safe_dump(ship))
        resolved = load_ship(path)
        assert resolved.path.waypoints[0] == first and resolved.mission.speed_mps == 2.0
        assert resolved.fleet is not None and resolved.fleet.slot is None
    off = fleet_file_for(resolve(SCENARIOS / "crossing.yaml", "off")[0])
    assert off["separation"] == {"enabled": False}
    formation = fleet_file_for(resolve(SCENARIOS / "paper-formation.yaml", "compensated")[0])
    assert "formation" in formation and formation["separation"]["enabled"] is True


@pytest.mark.parametrize(
    ("scenario", "drop", "key"),
    [
        ("crossing.yaml", {"boat": "usv9", "fraction": 0.2}, "hil.peer_drop.boat"),
        ("hil-straight.yaml", {"boat": "usv1", "fraction": 0.2}, "hil.peer_drop"),
    ],
)
def test_peer_drop_must_name_another_boat_of_a_fleet(
    scenario: str, drop: dict[str, Any], key: str
) -> None:
    base, _ = load_scenario(SCENARIOS / scenario)
    merged = deep_merge(base, {"hil": {"peer_drop": drop}})
    r = resolve_mapping(SCENARIOS / scenario, "base", merged, is_variant=False)
    with pytest.raises(ConfigError, match=re.escape(key)):
        check_rig_scenario(r)
    with pytest.raises(ConfigError, match=r"hil\.peer_drop\.fraction"):
        resolve_mapping(
            SCENARIOS / scenario,
            "base",
            deep_merge(base, {"hil": {"peer_drop": {"boat": "usv1", "fraction": 1.5}}}),
            is_variant=False,
        )


@pytest.mark.full
@pytest.mark.parametrize("scenario", ["crossing", "head-on", "overtaking", "swap"])
def test_every_encounter_keeps_two_hull_lengths(
    tmp_path_factory: pytest.TempPathFactory, scenario: str
) -> None:
    r, out, doc = _run(tmp_path_factory, scenario, "avoid")
    _check_kept_apart(r, out, doc)


@pytest.mark.parametrize("scenario", ["crossing", "swap"])
def test_over_a_lossy_radio_with_a_rogue_two_hull_lengths_are_kept(
    tmp_path_factory: pytest.TempPathFactory, scenario: str
) -> None:
    r, out, doc = _run(tmp_path_factory, scenario, "avoid-lossy", LOSSY_RIG_SPEED)
    _check_kept_apart(r, out, doc)
    _check_lossy(out, doc)


@pytest.mark.full
@pytest.mark.parametrize("scenario", ["crossing", "swap"])
def test_without_the_layer_the_boats_collide(
    tmp_path_factory: pytest.TempPathFactory, scenario: str
) -> None:
    r, out, doc = _run(tmp_path_factory, scenario, "off")
    f = doc["formation"]
    assert f["min_separation_m"] < OFF_HULLS * r.vessel.length_m, f
    for boat, m in doc["boats"].items():
        assert m["avoid_time_s"] == 0.0 and not _avoid_texts(out, boat), (boat, m)


@pytest.mark.parametrize(
    ("scenario", "variant"), [("crossing", "avoid"), ("paper-formation", "compensated")]
)
def test_a_relative_out_dir_gives_ship_files_that_load(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, scenario: str, variant: str
) -> None:
    """`usv-hil rig ... --out out/x` (relative, as in the README): the fleet file and records
    a ship file names are absolute, not doubled under the ship file's own directory."""
    monkeypatch.chdir(tmp_path)
    r = resolve(SCENARIOS / f"{scenario}.yaml", variant)[0]
    out = Path("out") / "rig" / variant
    out.mkdir(parents=True)
    ships, _ = write_run_files(r, out, tmp_path / "links", tmp_path / "clock")
    for path in ships.values():
        ship = load_ship(path)
        assert ship.fleet is not None and ship.fleet.source == (out / "fleet.yaml").resolve()
        assert ship.records_dir == (out / "records").resolve()
