"""An authenticated fleet on the rig (docs/transport-security.md): real `usv-onboard` processes
on mutual TLS with access control and signatures required, their keys made for the run, against
the full rogue; and the same lie on an insecure fleet, where it breaks the formation (the bite).

The default runs are three boats of `paper-formation` (usv2, usv3, usv4: a chain around the
apex) for 40 s simulated, about 15 s of wall time each: the links come up on TLS, every attack
is refused and counted, and nothing forged reaches a speed law. The five-boat 600 s runs with
the formation's thresholds are under `-m full`. Times are simulated seconds.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from hil.rig import run_variant
from hil.scenario import ResolvedScenario, formation_chain, resolve, resolve_mapping
from hil.serve import with_speed

ROOT = Path(__file__).resolve().parents[1]
FORMATION = ROOT / "config" / "scenarios" / "paper-formation.yaml"
THREE = ("usv2", "usv3", "usv4")

pytestmark = pytest.mark.rig

# Two cores: the five-boat runs at 2x as tests/test_rig_formation.py does.
RIG_SPEED = 2.0
# |recorded e - e from the truth| a boat's law may see from estimation and transport delay
# alone (measured below 1 m on these runs); the spoof moves s 50 m.
LAW_INPUT_TOLERANCE_M = 5.0
SPOOF_SEEN_M = 40.0
# What the signature check must have counted at every boat but the insider's: the lies about
# usv2 on its own key.
SIGNATURE_REASONS = ("signature", "unknown-key", "unsigned")
INSIDER = "usv2"  # whose certificate the rogue holds (the scenario's hil.rogue_insider)


def three_boats(variant: str, duration_s: float = 40.0) -> ResolvedScenario:
    """`variant` with usv2, usv3 and usv4 only, in a chain, for `duration_s`."""
    doc = formation_chain(FORMATION, variant, THREE, duration_s)
    return resolve_mapping(FORMATION, variant, doc)


@pytest.fixture(scope="module")
def secure3(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp("secure3")
    return out, run_variant(three_boats("secure-rogue"), out, progress=None)


@pytest.fixture(scope="module")
def insecure3(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp("insecure3")
    return out, run_variant(three_boats("insecure-spoof"), out, progress=None)


def check_refused_and_counted(doc: dict[str, Any]) -> None:
    """The boats linked to each other over TLS; the self-signed certificate and plain TCP were
    refused at every attempt (the rogue's count) and the certificate's handshakes seen refused
    on every boat (the boats' count); every attack on the payloads counted by its reason."""
    assert all(code == 0 for code in doc["exit_codes"].values()), doc["exit_codes"]
    rogue = doc["rogue"]
    assert set(rogue["linked"]) == set(doc["boats"]), rogue  # the insider's valid certificate
    for identity in ("self-signed", "plain-tcp"):
        tries = rogue["refused"][identity]
        assert tries["attempts"] > 0 and tries["refused"] == tries["attempts"], rogue
        assert tries["linked"] == {}, rogue
    for kind in ("spoof", "unsigned", "wrong-key", "bad-signature", "wrong-boat", "replay"):
        assert rogue["sent"].get(kind, 0) > 0, (kind, rogue["sent"])
    for boat, m in doc["boats"].items():
        assert m["links_up"] >= len(doc["boats"]) - 1, (boat, m)
        assert m["tls_refused"]["certificate"] > 0, (boat, m)
        assert m["tls_refused"]["not-tls"] > 0, (boat, m)
        rej = m["peer_rejections"]
        # The insider's own boat takes the lies about itself for what they say they are: its own
        # samples (`self`), before any signature is looked at.
        reasons = ("self",) if boat == INSIDER else SIGNATURE_REASONS
        for reason in (*reasons, "version", "non-finite", "wrong-boat"):
            assert rej.get(reason, 0) > 0, (boat, reason, rej)
        # Nothing forged reached the law: what it used matches the boats' true progress.
        assert m["law_input_error_max_m"] <= LAW_INPUT_TOLERANCE_M, (boat, m)


def test_secure_fleet_refuses_and_counts_every_attack(secure3: tuple[Path, dict[str, Any]]) -> None:
    out, doc = secure3
    check_refused_and_counted(doc)
    # Each boat ran on its own keys, on TLS endpoints only.
    for boat in THREE:
        ship = (out / f"ship_{boat}.yaml").read_text()
        assert "tcp/" not in ship and "tls/127.0.0.1:" in ship, ship
        assert f"keys_dir: {out / 'keys' / 'nodes' / boat}" in ship, ship
        log = (out / f"onboard_{boat}.log").read_text()
        assert "fleet: link up" in log and "INSECURE" not in log


def test_the_same_lie_on_an_insecure_fleet_reaches_the_law(
    insecure3: tuple[Path, dict[str, Any]],
) -> None:
    """The bite: no TLS, nothing signed, and usv3's neighbours take the spoof as its state."""
    _, doc = insecure3
    assert doc["rogue"]["sent"]["spoof"] > 0
    seen = {b: doc["boats"][b]["law_input_error_max_m"] for b in ("usv2", "usv4")}
    assert max(seen.values()) >= SPOOF_SEEN_M, seen


# --------------------------------------------------------------------------- five boats, -m full


def _rig(tmp_path_factory: pytest.TempPathFactory, name: str) -> tuple[Path, dict[str, Any]]:
    r = with_speed(resolve(FORMATION, name)[0], RIG_SPEED)
    out = tmp_path_factory.mktemp(name)
    return out, run_variant(r, out, progress=None)


@pytest.fixture(scope="module")
def secure5(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    return _rig(tmp_path_factory, "secure-rogue")


@pytest.fixture(scope="module")
def insecure5(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    return _rig(tmp_path_factory, "insecure-spoof")


@pytest.mark.full
def test_compensated_thresholds_hold_on_a_secure_fleet_under_the_full_rogue(
    secure5: tuple[Path, dict[str, Any]],
) -> None:
    _, doc = secure5
    check_refused_and_counted(doc)
    f = doc["formation"]
    assert f["converge_time_s"] is not None and f["converge_time_s"] <= 300.0, f
    assert f["along_track_rms_m"] <= 1.0, f
    assert f["along_track_max_m"] <= 3.0, f
    r = resolve(FORMATION, "compensated")[0]
    assert f["min_separation_m"] >= 2.0 * r.vessel.length_m, f
    for boat, m in doc["boats"].items():
        assert m["cross_track_rms_m"] <= 0.6, (boat, m)
        assert m["peak_thrust_n"] <= 30.0 + 1e-6, (boat, m)
        assert m["peak_torque_nm"] <= 40.0 + 1e-6, (boat, m)
        assert m["fallbacks"] <= 1, (boat, m)  # at most the start, before neighbours appear


@pytest.mark.full
def test_the_spoof_breaks_an_insecure_formation(insecure5: tuple[Path, dict[str, Any]]) -> None:
    _, doc = insecure5
    assert doc["formation"]["along_track_max_m"] > 3.0, doc["formation"]
    seen = {b: doc["boats"][b]["law_input_error_max_m"] for b in ("usv2", "usv4")}
    assert max(seen.values()) >= SPOOF_SEEN_M, seen
