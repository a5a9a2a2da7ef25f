"""The base station on a secure fleet (docs/base-station.md, docs/transport-security.md):
`usv-base --keys` on mutual TLS with the fleet CA, beside real `usv-onboard` processes on the rig.

config/scenarios/base-station.yaml cut to two boats (usv2, usv3) for 40 s simulated, with
`hil.security: secure`: the rig makes the base's keys with the boats' (`usv-onboard keys
add-base`) and starts usv-base with them on the boats' TLS endpoints. The base sees the boats'
states, and the mission and the command it sends are accepted by both boats. The bite: the same
run with the base's certificate and TLS key from another CA of the same name (its signing key,
keyring and trusted CA still the fleet's, so only the TLS identity is wrong): every boat refuses
its handshakes (`invalid peer certificate: BadSignature`), the base sees nothing, and no boat
answers or takes its mission or command. And a base given plain TCP
endpoints on a secure fleet refuses to start, in one line, as a boat does.

About 15 s of wall time per rig run at the scenario's 4x.
"""

from __future__ import annotations

import re
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml
from cryptography import x509

import hil.rig
from base.cli import main as base_main
from hil.base_rig import BaseRun
from hil.rig import run_variant
from hil.scenario import ResolvedScenario, load_scenario, resolve_mapping
from hil.shipfiles import RigKeys, fleet_file_for, make_fleet_keys
from onboard.app.keys import (
    CA_CERT,
    TLS_CERT,
    TLS_KEY,
    add_node,
    certificate_fingerprint,
    init_fleet,
    node_dir,
)
from onboard.core.schema import deep_merge

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "config" / "scenarios" / "base-station.yaml"
BOATS = ("usv2", "usv3")
DURATION_S = 40.0
MISSION_AT_S, COMMAND_AT_S = 10.0, 20.0
# A boat's log line for a link that came up, with the peer's certificate name (FleetAgent).
BASE_LINK = re.compile(r"fleet: link up to \w+ \(base, ")


def secure_two_boats() -> ResolvedScenario:
    """base-station.yaml with usv2 and usv3 only, on a secure fleet, for DURATION_S; the base
    pushes the scenario's own path at a new speed, then pauses the fleet."""
    base, _ = load_scenario(SCENARIO)
    doc = deep_merge(base, {
        "duration_s": DURATION_S, "steady_start_s": DURATION_S / 2.0,
        "hil": {"security": "secure"},
        "base": {"process_faults": [], "actions": [
            {"at_s": MISSION_AT_S, "label": "slower",
             "mission": {"frame": "local", "waypoints": base["path"]["waypoints"],
                         "speed_mps": 4.0}},
            {"at_s": COMMAND_AT_S, "label": "pause", "command": "pause"},
        ]},
    })  # fmt: skip
    doc["boats"] = {b: doc["boats"][b] for b in BOATS}
    doc["formation"]["slots"] = {b: doc["formation"]["slots"][b] for b in BOATS}
    doc["formation"]["graph"] = ["usv2-usv3"]
    return resolve_mapping(SCENARIO, "secure-base", doc, is_variant=False)


class Run:
    """One rig run's output directory, metrics.json entry and every view usv-base gave the rig
    (its /api/state at the end of each action's answer window, and at the end)."""

    def __init__(self, out: Path, doc: dict[str, Any], views: list[dict[str, Any]]) -> None:
        self.out, self.doc, self.views = out, doc, views

    def action(self, label: str) -> dict[str, Any]:
        return next(a for a in self.doc["base"]["actions"] if a["label"] == label)

    def log(self, name: str) -> str:
        return (self.out / name).read_text(errors="replace")


def _run(
    out: Path, keys_hook: Callable[[RigKeys], None] | None = None
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The rig on `secure_two_boats()`, with every base view kept, and `keys_hook` applied to
    the run's keys once they are made (before any process starts)."""
    views: list[dict[str, Any]] = []

    class WatchedBase(BaseRun):
        def state(self) -> Any:
            view = super().state()
            if isinstance(view, dict):
                views.append(view)
            return view

    def hooked_keys(r: ResolvedScenario, out_dir: Path) -> RigKeys:
        keys = make_fleet_keys(r, out_dir)
        if keys_hook is not None:
            keys_hook(keys)
        return keys

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(hil.rig, "BaseRun", WatchedBase)
        mp.setattr(hil.rig, "make_fleet_keys", hooked_keys)
        doc = run_variant(secure_two_boats(), out, progress=None)
    return doc, views


def _foreign_tls_identity(keys: RigKeys) -> None:
    """The base's certificate and TLS key replaced by ones another CA issued for the same id
    and address; its signing key, keyring and trusted CA stay the fleet's."""
    assert keys.base_dir is not None
    other = keys.keys_dir.parent / "other-ca"
    init_fleet(other, "base-station")
    issued = add_node(other, "base", "base", ips=("127.0.0.1",))
    for name in (TLS_CERT, TLS_KEY):
        shutil.copy2(issued / name, keys.base_dir / name)


def _sent(action: dict[str, Any]) -> bool:
    """The base's own answer says it signed and published the document (POST /api/mission's
    `accepted`, /api/command's `command_id`)."""
    answer = action["answer"]
    return bool(answer.get("accepted")) or isinstance(answer.get("command_id"), int)


@pytest.fixture(scope="module")
def secure(tmp_path_factory: pytest.TempPathFactory) -> Run:
    out = tmp_path_factory.mktemp("secure-base")
    return Run(out, *_run(out))


@pytest.fixture(scope="module")
def foreign(tmp_path_factory: pytest.TempPathFactory) -> Run:
    out = tmp_path_factory.mktemp("foreign-base")
    return Run(out, *_run(out, _foreign_tls_identity))


@pytest.mark.rig
def test_the_base_joins_the_secure_fleet_and_the_boats_take_its_mission_and_command(
    secure: Run,
) -> None:
    doc = secure.doc
    assert all(code == 0 for code in doc["exit_codes"].values()), doc["exit_codes"]
    # Its own keys and the boats' TLS endpoints; the start-up line names the fleet CA.
    base_log = secure.log("base.log")
    ca = secure.out / "keys" / CA_CERT
    fingerprint = certificate_fingerprint(x509.load_pem_x509_certificate(ca.read_bytes()))
    assert f"mutual TLS, fleet CA sha256 {fingerprint}" in base_log, base_log
    assert "connect ['tls/127.0.0.1:" in base_log and "tcp/" not in base_log, base_log
    for boat in BOATS:
        assert BASE_LINK.search(secure.log(f"onboard_{boat}.log")), boat  # by its certificate
        assert doc["boats"][boat]["tls_refused"] == {"certificate": 0, "not-tls": 0}, boat
    # The boats' states, fresh, in every view it gave during the run (the last is taken after
    # the emulator stopped, when the samples age).
    during = secure.views[:-1]
    assert during, secure.views
    for view in during:
        rows = {row["id"]: row for row in view["boats"]}
        for boat in BOATS:
            row = rows[boat]
            assert row["has_sample"] and row["age_s"] <= 2.0, (view["t_fleet_s"], row)
        assert view["counters"]["accepted"]["state"] > 0, view["counters"]
    # Both answered the mission and the command, accepted; both switched to the mission.
    mission, command = secure.action("slower"), secure.action("pause")
    assert _sent(mission) and _sent(command), (mission, command)
    for action in (mission, command):
        acks = action["acks"]
        assert set(acks) == set(BOATS) and all(a["accepted"] for a in acks.values()), action
    mission_id = str(mission["answer"]["mission_id"])
    for boat in BOATS:
        assert mission_id in doc["base"]["switch_fleet_time_s"][boat], (boat, doc["base"])


@pytest.mark.rig
def test_a_base_certified_by_another_ca_is_refused_and_never_obeyed(foreign: Run) -> None:
    doc = foreign.doc
    assert all(code == 0 for code in doc["exit_codes"].values()), doc["exit_codes"]
    # It ran, and signed and sent both documents, but no link to it ever came up.
    mission, command = foreign.action("slower"), foreign.action("pause")
    assert _sent(mission) and _sent(command), (mission, command)
    for action in (mission, command):
        assert action["acks"] == {}, action  # no boat answered
    for boat in BOATS:
        log = foreign.log(f"onboard_{boat}.log")
        assert not BASE_LINK.search(log), boat
        assert doc["boats"][boat]["tls_refused"]["certificate"] > 0, (boat, doc["boats"][boat])
        assert doc["base"]["switch_fleet_time_s"][boat] == {}, (boat, doc["base"])
    # It heard nothing from the fleet.
    assert foreign.views
    for view in foreign.views:
        assert all(not row["has_sample"] for row in view["boats"]), view["boats"]
        assert set(view["acks"]) <= {mission["key"], command["key"]}  # its own, unanswered
        assert all(entry["answers"] == {} for entry in view["acks"].values()), view["acks"]


def test_plain_endpoints_on_a_secure_fleet_are_refused_at_start(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Before any session opens: exit 2, one line naming the endpoint."""
    r = secure_two_boats()
    keys = tmp_path / "keys"
    init_fleet(keys, "base-station")
    for boat in BOATS:
        add_node(keys, boat, "boat")
    add_node(keys, "base", "base")
    fleet = tmp_path / "fleet.yaml"
    fleet.write_text(yaml.safe_dump(fleet_file_for(r), sort_keys=False))
    argv = ["--fleet", str(fleet), "--keys", str(node_dir(keys, "base")), "--listen",
            "127.0.0.1:0", "--zenoh-connect", "tls/127.0.0.1:7447,tcp/127.0.0.1:7448"]  # fmt: skip
    assert base_main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("usv-base: zenoh: a secure fleet talks TLS only; not TLS: "
                              "tcp/127.0.0.1:7448 "), err  # fmt: skip
    assert not any("page at" in line for line in err)
