"""onboard/app/keys.py: the fleet's key directory (docs/security.md): layout, permissions,
certificates that chain to the fleet CA with the node's name, rotation, refusals."""

from __future__ import annotations

import base64
import datetime as dt
import ipaddress
import os
import stat
from pathlib import Path

import pytest
import yaml
from cryptography import x509
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from onboard.app import keys
from onboard.app.keys import KeyFileError
from onboard.core.signing import key_id, public_bytes


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("fleetkeys") / "paper5"
    keys.init_fleet(d, "paper5")
    keys.add_node(d, "usv1", "boat", ips=("10.42.0.1",))
    keys.add_node(d, "usv2", "boat")
    keys.add_node(d, "base", "base", ips=("10.42.0.100", "fd00::64"))
    return d


def mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def cert(path: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def test_layout_and_private_files_are_0600(fleet: Path) -> None:
    assert {p.name for p in fleet.iterdir()} == {"ca.crt", "ca.key", "keyring.yaml", "nodes"}
    assert mode(fleet / "ca.key") == 0o600
    assert sorted(p.name for p in (fleet / "nodes").iterdir()) == ["base", "usv1", "usv2"]
    for node in ("usv1", "usv2", "base"):
        d = keys.node_dir(fleet, node)
        assert {p.name for p in d.iterdir()} == {
            "tls.crt", "tls.key", "sign.key", "ca.crt", "keyring.yaml",
        }  # fmt: skip
        for private in ("tls.key", "sign.key"):
            assert mode(d / private) == 0o600, (node, private)
            assert keys.check_private_key_file(d / private) is None
        # The node's copies are the fleet's: the directory is exactly what gets installed.
        assert (d / "ca.crt").read_bytes() == (fleet / "ca.crt").read_bytes()
        assert (d / "keyring.yaml").read_bytes() == (fleet / "keyring.yaml").read_bytes()
        assert "ca.key" not in {p.name for p in d.iterdir()}


def test_keyring_document(fleet: Path) -> None:
    doc = yaml.safe_load((fleet / "keyring.yaml").read_text())
    assert doc["version"] == 1 and doc["fleet_id"] == "paper5"
    assert set(doc["nodes"]) == {"usv1", "usv2", "base"}
    assert doc["nodes"]["base"]["role"] == "base" and doc["nodes"]["usv1"]["role"] == "boat"
    ring = keys.load_keyring(fleet / "keyring.yaml")
    for node in ("usv1", "usv2", "base"):
        entry = doc["nodes"][node]
        assert entry["next_signing_key"] is None
        signer = keys.load_signing_key(keys.node_dir(fleet, node) / "sign.key")
        assert base64.b64decode(entry["signing_key"]) == public_bytes(signer.public_key())
        tls = cert(keys.node_dir(fleet, node) / "tls.crt")
        assert entry["certificate_fingerprint"] == keys.certificate_fingerprint(tls)
        assert ring.nodes[node].role == entry["role"]


def test_certificates_chain_to_the_ca_with_name_san_and_eku(fleet: Path) -> None:
    ca = cert(fleet / "ca.crt")
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    for node, ips in (("usv1", ["10.42.0.1"]), ("usv2", []), ("base", ["10.42.0.100", "fd00::64"])):
        c = cert(keys.node_dir(fleet, node) / "tls.crt")
        c.verify_directly_issued_by(ca)  # raises if the CA did not sign it
        assert c.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == node
        san = c.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert san.get_values_for_type(x509.DNSName) == [node]
        assert san.get_values_for_type(x509.IPAddress) == [ipaddress.ip_address(a) for a in ips]
        eku = c.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert set(eku) == {ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH}
        assert not c.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
        assert c.not_valid_after_utc <= ca.not_valid_after_utc
        assert isinstance(c.public_key(), ec.EllipticCurvePublicKey)


def test_a_second_ca_or_a_node_twice_is_refused(fleet: Path, tmp_path: Path) -> None:
    with pytest.raises(KeyFileError, match="already has a fleet CA"):
        keys.init_fleet(fleet, "paper5")
    with pytest.raises(KeyFileError, match="usv1 is in the keyring already"):
        keys.add_node(fleet, "usv1", "boat")
    with pytest.raises(KeyFileError, match="not an IP address"):
        keys.add_node(fleet, "usv9", "boat", ips=("not-an-ip",))
    with pytest.raises(KeyFileError, match="node id"):
        keys.add_node(fleet, "bad/id", "boat")


def test_a_world_readable_key_is_refused_with_the_fix(fleet: Path, tmp_path: Path) -> None:
    leaked = tmp_path / "sign.key"
    leaked.write_bytes((keys.node_dir(fleet, "usv1") / "sign.key").read_bytes())
    os.chmod(leaked, 0o644)
    problem = keys.check_private_key_file(leaked)
    assert problem is not None and str(leaked) in problem and f"chmod 600 {leaked}" in problem
    assert "\n" not in problem
    with pytest.raises(KeyFileError, match="chmod 600"):
        keys.load_signing_key(leaked)
    os.chmod(leaked, 0o640)  # group-readable is refused too
    assert keys.check_private_key_file(leaked) is not None
    os.chmod(leaked, 0o600)
    assert keys.check_private_key_file(leaked) is None
    missing = keys.check_private_key_file(tmp_path / "nope.key")
    assert missing is not None and "no such key file" in missing


def test_rotation_next_then_promote(tmp_path: Path) -> None:
    d = tmp_path / "f"
    keys.init_fleet(d, "f")
    keys.add_node(d, "usv1", "boat")
    keys.add_node(d, "usv2", "boat")
    old = keys.load_keyring(d / "keyring.yaml").nodes["usv1"].signing_key
    new_file = keys.rotate(d, "usv1")
    assert new_file == keys.node_dir(d, "usv1") / "sign.next.key" and mode(new_file) == 0o600
    ring = keys.load_keyring(d / "keyring.yaml")
    new = public_bytes(keys.load_signing_key(new_file).public_key())
    assert ring.nodes["usv1"].signing_key == old and ring.nodes["usv1"].next_signing_key == new
    assert key_id(new) != key_id(old)
    # Every node's copy has the next key: whoever installs it accepts both.
    other = keys.load_keyring(keys.node_dir(d, "usv2") / "keyring.yaml")
    assert other.nodes["usv1"].next_signing_key == new
    with pytest.raises(KeyFileError, match="has a next key already"):
        keys.rotate(d, "usv1")
    keys.promote(d, "usv1")
    ring = keys.load_keyring(d / "keyring.yaml")
    assert ring.nodes["usv1"].signing_key == new and ring.nodes["usv1"].next_signing_key is None
    sign = keys.load_signing_key(keys.node_dir(d, "usv1") / "sign.key")
    assert public_bytes(sign.public_key()) == new
    assert not (keys.node_dir(d, "usv1") / "sign.next.key").exists()
    with pytest.raises(KeyFileError, match="has no next key"):
        keys.promote(d, "usv1")


def test_node_keys_load_and_check_report(fleet: Path) -> None:
    nk = keys.load_node_keys(keys.node_dir(fleet, "usv1"), "usv1")
    assert nk.signer.node_id == "usv1" and set(nk.keyring.nodes) == {"usv1", "usv2", "base"}
    lines, warnings = keys.key_report(nk)
    assert warnings == []
    assert any("tls" in line and "valid until" in line for line in lines)
    fp = keys.certificate_fingerprint(cert(nk.tls_cert))
    assert any(fp[:16] in line for line in lines)
    # A keys directory of another node does not serve as this one's.
    with pytest.raises(KeyFileError, match="not a key the keyring lists for usv2"):
        keys.load_node_keys(keys.node_dir(fleet, "usv1"), "usv2")


def test_expiry_warning_within_30_days(tmp_path: Path) -> None:
    d = tmp_path / "f"
    keys.init_fleet(d, "f")
    out = keys.add_node(d, "usv1", "boat", days=20)
    _, warnings = keys.key_report(keys.load_node_keys(out, "usv1"))
    assert len(warnings) == 1 and "tls.crt: expires on" in warnings[0]
    later = dt.datetime.now(dt.UTC) + dt.timedelta(days=25)
    _, warnings = keys.key_report(keys.load_node_keys(out, "usv1"), now=later)
    assert "expired" in warnings[0]


def test_renew_issues_a_new_certificate_and_keeps_the_signing_key(tmp_path: Path) -> None:
    d = tmp_path / "f"
    keys.init_fleet(d, "f")
    out = keys.add_node(d, "usv1", "boat", days=20)
    before = keys.load_node_keys(out, "usv1")
    _, warnings = keys.key_report(before)
    assert warnings == [
        f"{before.tls_cert}: expires on {cert(before.tls_cert).not_valid_after_utc:%Y-%m-%d}, "
        "in 20 days: usv-onboard keys renew FLEET_DIR usv1, and install it"
    ]
    old_cert = cert(before.tls_cert)
    assert keys.renew(d, "usv1", ips=("10.42.0.9",)) == out
    after = keys.load_node_keys(out, "usv1")
    new_cert = cert(after.tls_cert)
    assert new_cert.serial_number != old_cert.serial_number
    assert new_cert.subject == old_cert.subject
    sans = new_cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert ipaddress.ip_address("10.42.0.9") in sans.get_values_for_type(x509.IPAddress)
    # The keyring records the new certificate; the signing key is the same one.
    assert after.keyring.nodes["usv1"].certificate_fingerprint == keys.certificate_fingerprint(
        new_cert
    )
    assert after.signer.public_raw == before.signer.public_raw
    assert keys.key_report(after)[1] == []
    assert mode(out / "tls.key") == 0o600
    with pytest.raises(KeyFileError, match="no node usv9"):
        keys.renew(d, "usv9")


def test_the_commands(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from onboard.app.cli import main

    d = tmp_path / "harbour"
    assert main(["keys", "init-fleet", str(d)]) == 0
    assert keys.load_keyring(d / "keyring.yaml").fleet_id == "harbour"
    assert main(["keys", "add-boat", str(d), "usv3", "--ip", "10.0.0.3"]) == 0
    assert main(["keys", "add-base", str(d), "base"]) == 0
    assert keys.load_keyring(d / "keyring.yaml").nodes["base"].role == "base"
    assert main(["keys", "rotate", str(d), "usv3"]) == 0
    assert main(["keys", "rotate", str(d), "usv3", "--promote"]) == 0
    assert main(["keys", "renew", str(d), "usv3", "--ip", "10.0.0.3", "--days", "365"]) == 0
    assert "usv3: new TLS certificate" in capsys.readouterr().out
    capsys.readouterr()
    assert main(["keys", "add-boat", str(d), "usv3"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("usv-onboard keys: ") and err.count("\n") == 1


# --------------------------------------------------------------------------- the fleet file

CONFIG = Path(__file__).resolve().parents[1] / "config"


def ship_file(
    tmp_path: Path, security: object, keys_dir: Path | None = None, **ship: object
) -> Path:
    """ship2 of the paper's formation, its fleet file's `security:` replaced (None: removed)."""
    fleet = yaml.safe_load((CONFIG / "fleets" / "paper-formation.yaml").read_text())
    fleet.pop("security", None)
    if security is not None:
        fleet["security"] = security
    (tmp_path / "fleet.yaml").write_text(yaml.safe_dump(fleet))
    data = yaml.safe_load((CONFIG / "ship2.yaml").read_text())
    data["vessel"] = str(CONFIG / "vessels" / "paper-model.yaml")
    data["fleet"]["file"] = "fleet.yaml"
    data["records"] = {"dir": str(tmp_path / "records")}
    if keys_dir is not None:
        data["fleet"]["keys_dir"] = str(keys_dir)
    data.update(ship)
    path = tmp_path / "ship2.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def check(capsys: pytest.CaptureFixture[str], path: Path) -> tuple[int, str, str]:
    from onboard.app.cli import main

    code = main(["--config", str(path), "--check", "--no-records-probe"])
    out, err = capsys.readouterr()
    return code, out, err


def test_the_shipped_fleet_files_are_secure() -> None:
    for name in ("paper-formation.yaml", "paper-field.yaml"):
        doc = yaml.safe_load((CONFIG / "fleets" / name).read_text())
        assert doc["security"] == {"keys_dir": "/etc/usv/keys"}, name


def test_a_fleet_file_without_security_is_refused_at_sea(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, err = check(capsys, ship_file(tmp_path, None))
    assert code == 2 and not out
    assert err.startswith(
        f"usv-onboard: config error: {tmp_path / 'fleet.yaml'}: security: missing"
    )
    assert "insecure: true" in err and err.count("\n") == 1


def test_without_security_on_the_bench_it_is_insecure_and_says_so(tmp_path: Path) -> None:
    from onboard.app.config import load_ship

    rig = {"clock": {"source": "rig", "path": str(tmp_path / "clock")}}
    ship = load_ship(ship_file(tmp_path, None, **rig))
    assert ship.fleet is not None and ship.fleet.security.insecure
    assert ship.fleet.security.auth() is None and ship.fleet.security.signer is None
    assert any("insecure on the bench" in w for w in ship.fleet.security.warnings)


def test_insecure_is_announced_by_check(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = check(capsys, ship_file(tmp_path, {"insecure": True}))
    assert code == 0
    assert "security    INSECURE (fleet file security.insecure: true): no TLS" in out
    assert "warning     the fleet is INSECURE" in out


def test_a_secure_fleet_loads_the_boats_keys_and_check_prints_them(
    fleet: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from onboard.app.config import load_ship

    usv2 = keys.node_dir(fleet, "usv2")
    ship = load_ship(ship_file(tmp_path, {"keys_dir": str(usv2)}))
    assert ship.fleet is not None
    sec = ship.fleet.security
    assert not sec.insecure and sec.require_signatures
    assert sec.signer is not None and sec.signer.node_id == "usv2"
    auth = sec.auth()
    assert auth is not None and auth.require and set(auth.keyring.nodes) == {"usv1", "usv2", "base"}
    code, out, _ = check(capsys, ship_file(tmp_path, {}, keys_dir=usv2))  # the ship file's dir
    fp = keys.certificate_fingerprint(cert(usv2 / "tls.crt"))
    assert code == 0 and "security    TLS and signatures (required)" in out
    assert f"keys        tls {usv2 / 'tls.crt'}: sha256 {fp[:16]}" in out and "warning" not in out
    # Taking unsigned messages while a fleet is moved over.
    ship = load_ship(ship_file(tmp_path, {"keys_dir": str(usv2), "require_signatures": False}))
    assert ship.fleet is not None and ship.fleet.security.auth() is not None
    assert not ship.fleet.security.require_signatures


def test_a_world_readable_key_refuses_the_start(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = tmp_path / "f"
    keys.init_fleet(d, "paper5")
    usv2 = keys.add_node(d, "usv2", "boat")
    keys.add_node(d, "base", "base")
    os.chmod(usv2 / "sign.key", 0o644)
    code, _, err = check(capsys, ship_file(tmp_path, {"keys_dir": str(usv2)}))
    assert code == 2
    assert f"readable by group or others (mode 0644): chmod 600 {usv2 / 'sign.key'}" in err
    os.chmod(usv2 / "sign.key", 0o600)
    os.chmod(usv2 / "tls.key", 0o640)
    code, _, err = check(capsys, ship_file(tmp_path, {"keys_dir": str(usv2)}))
    assert code == 2 and f"chmod 600 {usv2 / 'tls.key'}" in err
    os.chmod(usv2 / "tls.key", 0o600)
    # Another node's directory, or the base's, is not this boat's.
    code, _, err = check(capsys, ship_file(tmp_path, {"keys_dir": str(d / "nodes" / "base")}))
    assert code == 2 and "not a key the keyring lists for usv2" in err
    assert check(capsys, ship_file(tmp_path, {"keys_dir": str(usv2)}))[0] == 0


def test_a_base_keys_are_not_a_boats(fleet: Path) -> None:
    with pytest.raises(KeyFileError, match="base is a base, not a boat"):
        keys.load_node_keys(keys.node_dir(fleet, "base"), "base", "boat")
