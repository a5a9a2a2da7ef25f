"""The fleet's Zenoh transport on this machine: mutual TLS with the fleet CA, access control by
certificate name, the ingress size caps (onboard/io/zenoh_config.py, docs/transport-security.md).

Each test runs a real `FleetLink` here and a second Zenoh session in a child process with the
configuration `zenoh_settings` makes, and shows the feature bite: the same attack on a plain
(insecure) session gets through, on the secure one it does not.
"""

from __future__ import annotations

import collections
import json
import logging
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from hil.rogue import self_signed_identity
from onboard.app.keys import add_node, init_fleet, node_dir
from onboard.core.peer_codec import PeerSample, StatusFlags, encode
from onboard.core.peer_table import PeerTable
from onboard.core.tick import SEVERITY_NOTICE, SEVERITY_WARNING
from onboard.io.fleet_agent import NO_LINK_WARN_S, FleetAgent, transport_security
from onboard.io.peers import FleetLink, LinkEvent
from onboard.io.zenoh_config import (
    STATE_CAP_BYTES,
    FleetAccess,
    TlsFiles,
    TransportSecurity,
    ZenohConfig,
    access_control,
    plain_endpoints,
    zenoh_settings,
)

ROOT = Path(__file__).resolve().parents[1]
FLEET = "f"
BOATS = ("usv1", "usv2", "usv3")

# The child: a Zenoh session from zenoh_settings (argv[1], JSON: config, security, puts), which
# puts each round's (key, payload) in order at 20 Hz for `rounds` rounds, then prints the links
# it had (remote certificate names) as JSON and closes.
CHILD = r"""
import json, sys, time
import zenoh
from onboard.io.peers import build_zenoh_config
from onboard.io.zenoh_config import FleetAccess, TlsFiles, TransportSecurity, ZenohConfig
a = json.loads(sys.argv[1])
cfg = ZenohConfig(listen=tuple(a["listen"]), connect=tuple(a["connect"]),
                  verify_name_on_connect=a.get("verify", True))
sec = None
if a["tls"] is not None:
    sec = TransportSecurity(TlsFiles(**a["tls"]), FleetAccess(**a["access"]))
session = zenoh.open(build_zenoh_config(cfg, 1.0, sec))
names = set()
try:
    deadline = time.monotonic() + a["link_timeout_s"]
    while not session.info.peers_zid() and time.monotonic() < deadline:
        time.sleep(0.02)
    for _ in range(a["rounds"]):
        for key, hexpayload in a["puts"]:
            session.put(key, bytes.fromhex(hexpayload))
        names |= {str(l.auth_identifier) for l in session.info.links()}
        time.sleep(0.05)
finally:
    session.close()
print(json.dumps({"links": sorted(names)}), flush=True)
"""

pytestmark = pytest.mark.process


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def sample(boat: str, s_m: float = 10.0, seq: int = 1) -> PeerSample:
    return PeerSample(
        fleet_id=FLEET, boat_id=boat, boot_epoch=7, seq=seq, t_fleet_s=time.time(), s_m=s_m,
        s_dot_mps=1.0, lat_deg=59.9, lon_deg=10.7, heading_rad=0.3, speed_mps=1.2,
        flags=int(StatusFlags.ENGAGED),
    )  # fmt: skip


@pytest.fixture(scope="module")
def keys(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The fleet's keys (the keys API), IP SAN 127.0.0.1; a stranger's self-signed certificate
    for usv3; usv9: a fleet certificate without the IP SAN."""
    d = tmp_path_factory.mktemp("keys")
    init_fleet(d, FLEET)
    for boat in BOATS:
        add_node(d, boat, "boat", ips=("127.0.0.1",))
    add_node(d, "usv9", "boat")
    self_signed_identity(d / "stranger", "usv3", ips=("127.0.0.1",))
    return d


def security_for(keys: Path, node: str) -> TransportSecurity:
    nd = node_dir(keys, node)
    nodes = {b: "boat" for b in (*BOATS, "usv9")}
    return transport_security(
        FLEET, nodes, str(nd / "ca.crt"), str(nd / "tls.crt"), str(nd / "tls.key"), None
    )


def child_args(sec: TransportSecurity | None, **kw: Any) -> dict[str, Any]:
    tls = None if sec is None else {"ca_cert": sec.tls.ca_cert, "cert": sec.tls.cert,
                                    "key": sec.tls.key}  # fmt: skip
    access = None if sec is None else {
        "fleet_id": sec.access.fleet_id, "nodes": list(sec.access.nodes)
    }  # fmt: skip
    return {"listen": [], "connect": [], "tls": tls, "access": access, "puts": [],
            "rounds": 40, "link_timeout_s": 5.0, **kw}  # fmt: skip


def run_child(args: dict[str, Any]) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-c", CHILD, json.dumps(args)], cwd=ROOT, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def child_result(child: subprocess.Popen[str]) -> dict[str, Any]:
    out, err = child.communicate(timeout=30)
    assert child.returncode == 0, err
    return dict(json.loads(out.strip().splitlines()[-1]))


@pytest.fixture
def boat1(keys: Path) -> Iterator[Callable[..., FleetLink]]:
    """usv1's FleetLink listening on a fresh loopback port, secure or plain."""
    links: list[FleetLink] = []

    def make(secure: bool, port: int) -> FleetLink:
        proto = "tls" if secure else "tcp"
        cfg = ZenohConfig(listen=(f"{proto}/127.0.0.1:{port}",))
        table = PeerTable(FLEET, "usv1", frozenset(BOATS), frozenset({"usv2", "usv3"}))
        link = FleetLink(cfg, table, security=security_for(keys, "usv1") if secure else None)
        link.open()
        links.append(link)
        return link

    yield make
    for link in links:
        link.close()


def drain_until(
    link: FleetLink, pred: Callable[[list[tuple[str | None, Any]]], bool], timeout_s: float
) -> list[tuple[str | None, Any]]:
    """Every state payload taken until `pred` holds on them (bounded)."""
    got: list[tuple[str | None, Any]] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got += list(link.take(time.time()).states)
        if pred(got):
            return got
        time.sleep(0.02)
    return got


# --------------------------------------------------------------------------- the config (pure)


def test_plain_endpoints_are_refused_on_a_secure_fleet(keys: Path) -> None:
    sec = security_for(keys, "usv1")
    cfg = ZenohConfig(listen=("tls/0.0.0.0:7447",), connect=("tcp/10.0.0.2:7447",))
    assert plain_endpoints(cfg) == ["tcp/10.0.0.2:7447"]
    with pytest.raises(ValueError, match=r"tcp/10\.0\.0\.2:7447"):
        zenoh_settings(cfg, 1000, 200, sec)
    plain = zenoh_settings(cfg, 1000, 200, None)  # insecure: as Zenoh's default, no TLS keys
    assert "transport/link/protocols" not in plain and "access_control" not in plain


def test_secure_settings_are_tls_only_mutual_with_one_certificate(keys: Path) -> None:
    sec = security_for(keys, "usv1")
    s = zenoh_settings(ZenohConfig(connect=("tls/10.0.0.2:7447",)), 1000, 200, sec)
    assert s["transport/link/protocols"] == ["tls"]
    assert s["listen/endpoints"] == []  # Zenoh's default listener is plain TCP
    tls = s["transport/link/tls"]
    assert tls["enable_mtls"] is True
    assert tls["listen_certificate"] == tls["connect_certificate"] == sec.tls.cert
    assert tls["listen_private_key"] == tls["connect_private_key"] == sec.tls.key
    assert s["access_control"]["default_permission"] == "deny"
    caps = {c["id"]: c["size_limit"] for c in s["low_pass_filter"]}
    assert caps["state"] == STATE_CAP_BYTES


def test_access_binds_each_node_to_its_own_keys() -> None:
    acl = access_control("usv", FleetAccess("f", ("base", "usv1", "usv2"), ("base",), ("base",)))
    rules = {r["id"]: r for r in acl["rules"]}
    assert rules["own-usv2"]["key_exprs"] == ["usv/f/usv2/**"]
    assert rules["own-usv2"]["messages"] == ["put", "delete"]
    assert all(r["permission"] == "allow" for r in acl["rules"])  # a deny would beat an allow
    policies = {p["id"]: p for p in acl["policies"]}
    assert policies["own-usv2"]["subjects"] == ["cn-usv2"]
    assert policies["command"]["subjects"] == ["cn-base"]
    subjects = {s["id"]: s for s in acl["subjects"]}
    assert subjects["cn-usv2"]["cert_common_names"] == ["usv2"]
    with pytest.raises(ValueError, match="origins"):
        FleetAccess("f", ("usv1",), ("base",))


# --------------------------------------------------------------------------- on the wire


def test_mutual_tls_links_and_names_both_ends(keys: Path, boat1: Callable[..., FleetLink]) -> None:
    port = free_port()
    link = boat1(True, port)
    child = run_child(child_args(
        security_for(keys, "usv2"), connect=[f"tls/127.0.0.1:{port}"],
        puts=[[f"usv/{FLEET}/usv2/state", encode(sample("usv2")).hex()]],
    ))  # fmt: skip
    got = drain_until(link, lambda g: len(g) >= 5, 15.0)
    names = {e.cert_name for e in link.links()}
    result = child_result(child)
    assert len(got) >= 5 and all(boat == "usv2" for boat, _ in got)
    assert names == {"usv2"}  # the listener sees the dialler's certificate name
    assert result["links"] == ["usv1"]  # and the dialler the listener's


@pytest.mark.parametrize("identity", ["self-signed", "plain-tcp"])
def test_a_stranger_is_refused(keys: Path, boat1: Callable[..., FleetLink], identity: str) -> None:
    """A certificate that does not chain to the fleet CA, or no TLS at all: no link either way,
    nothing delivered; the same child with the fleet's certificate links (the bite)."""
    port = free_port()
    link = boat1(True, port)
    payload = [[f"usv/{FLEET}/usv3/state", encode(sample("usv3")).hex()]]
    if identity == "self-signed":
        stranger = keys / "stranger"
        sec = security_for(keys, "usv3")
        sec = TransportSecurity(
            # It trusts the fleet CA (public): the refusal is the boat's, not its own.
            TlsFiles(str(keys / "ca.crt"), str(stranger / "tls.crt"),
                     str(stranger / "tls.key")), sec.access,
        )  # fmt: skip
        args = child_args(sec, connect=[f"tls/127.0.0.1:{port}"], puts=payload,
                          link_timeout_s=2.0, rounds=10)  # fmt: skip
    else:
        args = child_args(None, connect=[f"tcp/127.0.0.1:{port}"], puts=payload,
                          link_timeout_s=2.0, rounds=10)  # fmt: skip
    result = child_result(run_child(args))
    assert result["links"] == []
    assert not link.wait_linked(0.0) and link.links() == []
    assert list(link.take(time.time()).states) == []
    # The bite: usv3's own fleet certificate links at once.
    good = run_child(child_args(security_for(keys, "usv3"), connect=[f"tls/127.0.0.1:{port}"],
                                puts=payload))  # fmt: skip
    got = drain_until(link, lambda g: len(g) >= 3, 15.0)
    assert child_result(good)["links"] == ["usv1"] and len(got) >= 3


@pytest.mark.parametrize("secure", [True, False])
def test_access_control_stops_a_node_putting_on_another_boats_key(
    keys: Path, boat1: Callable[..., FleetLink], secure: bool
) -> None:
    """usv2's valid certificate, publishing a well-formed sample as usv3 on usv3's key: the
    access control drops it inside Zenoh; on the plain session it arrives (the bite). Each
    round puts usv2's own sample, then the spoof, on one ordered link: once round k+1's own
    sample is in, round k's spoof would be too."""
    port = free_port()
    link = boat1(secure, port)
    proto = "tls" if secure else "tcp"
    spoof = encode(sample("usv3", s_m=60.0))
    args = child_args(
        security_for(keys, "usv2") if secure else None, connect=[f"{proto}/127.0.0.1:{port}"],
        puts=[[f"usv/{FLEET}/usv2/state", encode(sample("usv2")).hex()],
              [f"usv/{FLEET}/usv3/state", spoof.hex()]],
    )  # fmt: skip
    child = run_child(args)
    got = drain_until(link, lambda g: sum(b == "usv2" for b, _ in g) >= 10, 15.0)
    child_result(child)
    own = sum(b == "usv2" for b, _ in got)
    spoofed = sum(b == "usv3" for b, _ in got)
    assert own >= 10
    if secure:
        assert spoofed == 0
    else:
        assert spoofed >= own - 1


@pytest.mark.parametrize("secure", [True, False])
def test_oversize_state_puts_are_dropped_on_ingress(
    keys: Path, boat1: Callable[..., FleetLink], secure: bool
) -> None:
    """A state put past STATE_CAP_BYTES never reaches the callback on a secure session; on a
    plain one it arrives (and the adapter rejects it as `size`)."""
    port = free_port()
    link = boat1(secure, port)
    proto = "tls" if secure else "tcp"
    args = child_args(
        security_for(keys, "usv2") if secure else None, connect=[f"{proto}/127.0.0.1:{port}"],
        puts=[[f"usv/{FLEET}/usv2/state", encode(sample("usv2")).hex()],
              [f"usv/{FLEET}/usv2/state", (b"US\x01" + bytes(STATE_CAP_BYTES)).hex()]],
    )  # fmt: skip
    child = run_child(args)
    got = drain_until(link, lambda g: sum(p is not None for _, p in g) >= 10, 15.0)
    child_result(child)
    big = sum(p is None for _, p in got)
    assert sum(p is not None for _, p in got) >= 10
    assert (big == 0) if secure else (big >= 9)


@pytest.mark.parametrize("verify", [True, False])
def test_dialled_address_must_be_in_the_certificate_unless_told_not_to_check(
    keys: Path, boat1: Callable[..., FleetLink], verify: bool
) -> None:
    """usv9's fleet certificate has no IP SAN: the dialler refuses it by name when checking
    names (usv1's has 127.0.0.1, so here usv9 listens and usv1's certificate dials)."""
    port = free_port()
    sec9 = security_for(keys, "usv9")
    listener = run_child(child_args(sec9, listen=[f"tls/127.0.0.1:{port}"], rounds=60,
                                    link_timeout_s=0.0))  # fmt: skip
    cfg = ZenohConfig(connect=(f"tls/127.0.0.1:{port}",), verify_name_on_connect=verify)
    table = PeerTable(FLEET, "usv1", frozenset((*BOATS, "usv9")), frozenset())
    with FleetLink(cfg, table, security=security_for(keys, "usv1")) as link:
        linked = link.wait_linked(4.0)
        names = {e.cert_name for e in link.links()}
    child_result(listener)
    assert linked is not verify
    assert names == (set() if verify else {"usv9"})


# --------------------------------------------------------------------------- who we reach


class _FakeLink:
    def __init__(self) -> None:
        self.events: list[LinkEvent] = []
        self.counters: collections.Counter[str] = collections.Counter()

    def take_link_events(self) -> list[LinkEvent]:
        out, self.events = self.events, []
        return out


def test_a_boat_that_reaches_nobody_says_so(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO)
    now = [0.0]
    link = _FakeLink()
    agent = FleetAgent(None, link, wall_clock_s=lambda: now[0])  # type: ignore[arg-type]
    agent.note_links()
    assert "no link" not in caplog.text
    now[0] = NO_LINK_WARN_S
    agent.note_links()
    agent.note_links()
    assert caplog.text.count("no link to any peer 5 s after opening") == 1
    assert link.counters["no-link-after-open"] == 1
    # The ground station is told too, once, in a STATUSTEXT's 50 characters.
    assert agent.take_texts() == [(SEVERITY_WARNING, "USV fleet: no link to any peer (certs?)")]
    assert agent.take_texts() == []
    link.events = [LinkEvent(True, "ab" * 16, "usv2", "tls/127.0.0.1:1")]
    agent.note_links()
    assert agent.linked_names() == ["usv2"] and "link up" in caplog.text
    assert agent.take_texts() == [(SEVERITY_NOTICE, "USV fleet: linked again (usv2)")]
    link.events = [LinkEvent(False, "ab" * 16, "usv2", "tls/127.0.0.1:1")]
    agent.note_links()
    assert "every link went down" in caplog.text and agent.linked_names() == []
    assert agent.take_texts() == [(SEVERITY_WARNING, "USV fleet: no link to any peer")]
    agent.note_links()
    assert agent.take_texts() == []


# --------------------------------------------------------------------------- the ship file


@pytest.mark.parametrize("insecure", [False, True])
def test_a_secure_fleets_ship_file_with_a_plain_endpoint_is_refused_at_load(
    tmp_path: Path, insecure: bool
) -> None:
    """The shipped ship files are TLS; one dialling tcp/ loads only if its fleet says insecure."""
    import shutil

    import yaml

    from onboard.app.config import load_ship
    from onboard.core.schema import ConfigError

    config = ROOT / "config"
    for sub in ("fleets", "vessels"):
        shutil.copytree(config / sub, tmp_path / sub)
    load_ship(config / "ship3.yaml", keys_probe=False)  # as shipped: TLS endpoints
    ship = yaml.safe_load((config / "ship3.yaml").read_text())
    ship["fleet"]["zenoh"]["connect"] = ["tcp/10.42.0.2:7447"]
    if insecure:
        fleet_file = tmp_path / "fleets" / "paper-formation.yaml"
        fleet = yaml.safe_load(fleet_file.read_text())
        fleet["security"] = {"insecure": True}
        fleet_file.write_text(yaml.safe_dump(fleet))
    (tmp_path / "ship3.yaml").write_text(yaml.safe_dump(ship))
    if insecure:
        assert load_ship(tmp_path / "ship3.yaml", keys_probe=False).fleet is not None
    else:
        with pytest.raises(ConfigError, match=r"tls/HOST:PORT, not tcp/10\.42\.0\.2:7447") as err:
            load_ship(tmp_path / "ship3.yaml", keys_probe=False)
        assert err.value.key == "fleet.zenoh"
