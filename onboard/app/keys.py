"""The fleet's keys: a fleet CA, each node's TLS certificate and signing key, the keyring
(docs/security.md), and `usv-onboard keys ...`, the commands that manage them.

Layout of a fleet key directory DIR (a contract: the transport layer and deploy/install.sh rely
on these names):

    DIR/ca.crt                   the fleet CA's self-signed certificate
    DIR/ca.key                   its private key: it never leaves the machine that keeps DIR
    DIR/keyring.yaml             every node's public signing keys (KEYRING)
    DIR/nodes/<id>/tls.crt       the node's TLS certificate, signed by the CA: CN and DNS SAN
                                 the node id, optional IP SANs, server and client auth
    DIR/nodes/<id>/tls.key       its private key
    DIR/nodes/<id>/sign.key      the node's Ed25519 signing key
    DIR/nodes/<id>/sign.next.key during a rotation: the new signing key, until promoted
    DIR/nodes/<id>/ca.crt        copies, so that DIR/nodes/<id>/ is exactly what is installed
    DIR/nodes/<id>/keyring.yaml  on node <id> (as /etc/usv/keys/)

Private keys are PKCS#8 PEM, unencrypted (a service reads them at boot, unattended), written
mode 0600, and refused by `check_private_key_file` when group or others can read them. TLS keys
and the CA are ECDSA P-256 (what every TLS stack takes); signing keys Ed25519. Certificates,
keys and signatures are the `cryptography` library's; nothing here is cryptography of our own.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import hashlib
import ipaddress
import os
import stat
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import yaml
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from onboard.core.peer_codec import is_valid_id
from onboard.core.signing import (
    Keyring,
    KeyringError,
    MessageAuth,
    NodeEntry,
    Role,
    Signer,
    key_id,
    public_bytes,
)

__all__ = [
    "CA_CERT",
    "CA_KEY",
    "DEFAULT_KEYS_DIR",
    "EXPIRY_WARNING_DAYS",
    "KEYRING",
    "NODES",
    "SIGN_KEY",
    "SIGN_NEXT_KEY",
    "TLS_CERT",
    "TLS_KEY",
    "KeyFileError",
    "Keyring",
    "NodeKeys",
    "ResolvedSecurity",
    "SecurityConfig",
    "add_node",
    "certificate_fingerprint",
    "check_private_key_file",
    "init_fleet",
    "key_report",
    "load_keyring",
    "load_node_keys",
    "load_signing_key",
    "main",
    "node_dir",
    "promote",
    "resolve_security",
    "rotate",
]

CA_CERT = "ca.crt"
CA_KEY = "ca.key"
KEYRING = "keyring.yaml"
NODES = "nodes"
TLS_CERT = "tls.crt"
TLS_KEY = "tls.key"
SIGN_KEY = "sign.key"
SIGN_NEXT_KEY = "sign.next.key"
DEFAULT_KEYS_DIR = "/etc/usv/keys"  # where deploy/install.sh --keys puts a node's directory
# --check warns this long before a certificate's notAfter: time to issue and install a new one.
EXPIRY_WARNING_DAYS = 30
# A certificate is valid from a little before it was made: a node whose clock is slightly
# behind the machine that issued it must not refuse it as not yet valid.
_BACKDATE = dt.timedelta(hours=1)


class KeyFileError(Exception):
    """A key file or directory that cannot be used; the message is one line with the fix."""


def node_dir(dir: Path, node_id: str) -> Path:
    """Where node `node_id`'s files are under the fleet key directory `dir`."""
    return Path(dir) / NODES / node_id


# --------------------------------------------------------------------------- files


def _write(path: Path, data: bytes, mode: int) -> None:
    """Write atomically (a temporary file in the same directory, renamed over), with `mode`
    from the moment the file exists: a private key is never readable by others, not even
    between its creation and a chmod."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        os.fchmod(fd, mode)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _write_private(path: Path, key: ec.EllipticCurvePrivateKey | Ed25519PrivateKey) -> None:
    pem = key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )
    _write(path, pem, 0o600)


def _write_cert(path: Path, cert: x509.Certificate) -> None:
    _write(path, cert.public_bytes(serialization.Encoding.PEM), 0o644)


def _write_keyring(path: Path, keyring: Keyring) -> None:
    text = "# The fleet's keyring (docs/security.md): written by usv-onboard keys.\n"
    text += yaml.safe_dump(keyring.to_document(), sort_keys=False)
    _write(path, text.encode("utf-8"), 0o644)


def check_private_key_file(path: Path) -> str | None:
    """None when `path` is a private key file fit to use (a regular file of this user that
    group and others cannot read); else the problem, one line naming the file and the fix."""
    path = Path(path)
    try:
        st = path.stat()
    except FileNotFoundError:
        return f"{path}: no such key file (make one with usv-onboard keys add-boat, install it)"
    except OSError as exc:
        return f"{path}: cannot be read ({exc.strerror}): fix the directory's permissions"
    if not stat.S_ISREG(st.st_mode):
        return f"{path}: not a regular file"
    uid = os.geteuid()
    if st.st_uid != uid and uid != 0:
        return (
            f"{path}: owned by uid {st.st_uid}, not this user (uid {uid}): "
            f"chown {uid} {path} (the service user, e.g. chown usv:usv {path})"
        )
    if st.st_mode & 0o077:  # any access by group or others: read, write or run
        return (
            f"{path}: readable by group or others (mode {stat.S_IMODE(st.st_mode):04o}): "
            f"chmod 600 {path}"
        )
    if not os.access(path, os.R_OK):
        return f"{path}: not readable by its owner: chmod 600 {path}"
    return None


def load_signing_key(path: Path) -> Ed25519PrivateKey:
    """An Ed25519 private key from a PKCS#8 PEM file, after `check_private_key_file`;
    KeyFileError (one line) if it is unfit or not such a key."""
    problem = check_private_key_file(path)
    if problem is not None:
        raise KeyFileError(problem)
    try:
        key = serialization.load_pem_private_key(Path(path).read_bytes(), password=None)
    except (ValueError, TypeError) as exc:
        why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise KeyFileError(f"{path}: not an unencrypted PEM private key ({why})") from exc
    if not isinstance(key, Ed25519PrivateKey):
        raise KeyFileError(f"{path}: not an Ed25519 key ({type(key).__name__})")
    return key


def load_keyring(path: Path) -> Keyring:
    """The keyring file; KeyFileError (one line naming the file) if it cannot be used."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise KeyFileError(f"{path}: no keyring (usv-onboard keys init-fleet makes one)") from exc
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise KeyFileError(f"{path}: cannot be read as YAML ({exc})".replace("\n", " ")) from exc
    try:
        return Keyring.from_document(doc)
    except KeyringError as exc:
        raise KeyFileError(f"{path}: {exc}") from exc


def certificate_fingerprint(cert: x509.Certificate) -> str:
    """SHA-256 over the certificate's DER, lowercase hex (what the keyring records)."""
    return hashlib.sha256(cert.public_bytes(serialization.Encoding.DER)).hexdigest()


def _load_cert(path: Path) -> x509.Certificate:
    try:
        return x509.load_pem_x509_certificate(Path(path).read_bytes())
    except FileNotFoundError as exc:
        raise KeyFileError(f"{path}: no such certificate") from exc
    except ValueError as exc:
        raise KeyFileError(f"{path}: not a PEM certificate ({exc})") from exc


def _load_ca(dir: Path) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    cert = _load_cert(dir / CA_CERT)
    problem = check_private_key_file(dir / CA_KEY)
    if problem is not None:
        raise KeyFileError(problem)
    key = serialization.load_pem_private_key((dir / CA_KEY).read_bytes(), password=None)
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise KeyFileError(f"{dir / CA_KEY}: not the fleet CA's EC key")
    return cert, key


def _save_keyring(dir: Path, keyring: Keyring) -> None:
    """The keyring in DIR and its copy in every node's directory, so that whichever node
    directory is installed carries the whole fleet's keys."""
    _write_keyring(dir / KEYRING, keyring)
    nodes = dir / NODES
    if nodes.is_dir():
        for d in sorted(p for p in nodes.iterdir() if p.is_dir()):
            _write_keyring(d / KEYRING, keyring)


# --------------------------------------------------------------------------- the operations


def _key_usage(ca: bool) -> x509.KeyUsage:
    """A CA signs certificates (and revocation lists) only; a node's TLS key signs its TLS
    handshakes only (ECDHE with an ECDSA certificate needs digitalSignature and nothing else)."""
    return x509.KeyUsage(
        digital_signature=not ca,
        content_commitment=False,
        key_encipherment=False,
        data_encipherment=False,
        key_agreement=False,
        key_cert_sign=ca,
        crl_sign=ca,
        encipher_only=False,
        decipher_only=False,
    )


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def init_fleet(dir: Path, fleet_id: str, days: int = 3650) -> None:
    """A new fleet key directory: the CA (certificate and key) and an empty keyring. Refuses a
    directory that already has a CA: issuing a second CA would orphan every node's certificate."""
    dir = Path(dir)
    if not is_valid_id(fleet_id):
        raise KeyFileError(f"fleet id {fleet_id!r}: 1..31 characters of [A-Za-z0-9_-]")
    if not 1 <= days <= 36500:
        raise KeyFileError(f"--days {days}: must be 1..36500")
    if (dir / CA_KEY).exists() or (dir / CA_CERT).exists():
        raise KeyFileError(f"{dir}: already has a fleet CA ({CA_CERT}); keep it, or use another")
    dir.mkdir(parents=True, exist_ok=True)
    os.chmod(dir, 0o700)
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, f"usv fleet {fleet_id}"),
            x509.NameAttribute(NameOID.COMMON_NAME, f"{fleet_id} fleet CA"),
        ]
    )
    now = _now()
    ski = x509.SubjectKeyIdentifier.from_public_key(key.public_key())
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - _BACKDATE)
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(_key_usage(ca=True), critical=True)
        .add_extension(ski, critical=False)
        .sign(key, hashes.SHA256())
    )
    _write_private(dir / CA_KEY, key)
    _write_cert(dir / CA_CERT, cert)
    _save_keyring(dir, Keyring({}, fleet_id))


def _node_cert(
    ca_cert: x509.Certificate,
    ca_key: ec.EllipticCurvePrivateKey,
    node_id: str,
    key: ec.EllipticCurvePrivateKey,
    ips: Sequence[str],
    days: int,
) -> x509.Certificate:
    now = _now()
    not_after = min(now + dt.timedelta(days=days), ca_cert.not_valid_after_utc)
    sans: list[x509.GeneralName] = [x509.DNSName(node_id)]
    for ip in ips:
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(ip)))
        except ValueError as exc:
            raise KeyFileError(f"--ip {ip!r}: not an IP address") from exc
    fleet_o = ca_cert.subject.get_attributes_for_oid(NameOID.ORGANIZATION_NAME)
    attrs = (
        [x509.NameAttribute(NameOID.ORGANIZATION_NAME, str(fleet_o[0].value))] if fleet_o else []
    )
    return (
        x509.CertificateBuilder()
        .subject_name(x509.Name([*attrs, x509.NameAttribute(NameOID.COMMON_NAME, node_id)]))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - _BACKDATE)
        .not_valid_after(not_after)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(_key_usage(ca=False), critical=True)
        .add_extension(
            x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
            ),
            critical=False,
        )
        .add_extension(x509.SubjectAlternativeName(sans), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
            critical=False,
        )
        .sign(ca_key, hashes.SHA256())
    )


def _issue_tls(
    dir: Path, node_id: str, ips: Sequence[str], days: int
) -> tuple[Path, x509.Certificate]:
    """The node's directory with a new TLS key, its CA-signed certificate and the CA's
    certificate written in it: (the directory, the certificate)."""
    ca_cert, ca_key = _load_ca(dir)
    out = node_dir(dir, node_id)
    out.mkdir(parents=True, exist_ok=True)
    os.chmod(out, 0o700)
    tls_key = ec.generate_private_key(ec.SECP256R1())
    cert = _node_cert(ca_cert, ca_key, node_id, tls_key, ips, days)
    _write_private(out / TLS_KEY, tls_key)
    _write_cert(out / TLS_CERT, cert)
    _write_cert(out / CA_CERT, ca_cert)
    return out, cert


def add_node(
    dir: Path,
    node_id: str,
    role: Literal["boat", "base"],
    ips: Sequence[str] = (),
    days: int = 825,
) -> Path:
    """A new node: its TLS key and CA-signed certificate, its signing key, its keyring entry;
    returns its directory (what is installed on it). Refuses a node the keyring already has."""
    dir = Path(dir)
    if not is_valid_id(node_id):
        raise KeyFileError(f"node id {node_id!r}: 1..31 characters of [A-Za-z0-9_-]")
    if role not in ("boat", "base"):
        raise KeyFileError(f"role {role!r}: 'boat' or 'base'")
    if not 1 <= days <= 36500:
        raise KeyFileError(f"--days {days}: must be 1..36500")
    keyring = load_keyring(dir / KEYRING)
    if node_id in keyring.nodes:
        raise KeyFileError(f"{dir / KEYRING}: {node_id} is in the keyring already")
    out, cert = _issue_tls(dir, node_id, ips, days)
    sign_key = Ed25519PrivateKey.generate()
    _write_private(out / SIGN_KEY, sign_key)
    (out / SIGN_NEXT_KEY).unlink(missing_ok=True)
    entry = NodeEntry(
        node_id, role, public_bytes(sign_key.public_key()), None, certificate_fingerprint(cert)
    )
    _save_keyring(dir, Keyring({**keyring.nodes, node_id: entry}, keyring.fleet_id))
    return out


def renew(dir: Path, node_id: str, ips: Sequence[str] = (), days: int = 825) -> Path:
    """A node's TLS certificate renewed (a certificate expiring, or new addresses for its SANs):
    a new TLS key and CA-signed certificate with the same name, the keyring's fingerprint of it
    updated; its signing key is kept. Returns the node's directory. Peers check the chain to the
    CA, not the fingerprint, so the old and new certificates both link while the change is
    installed."""
    dir = Path(dir)
    if not 1 <= days <= 36500:
        raise KeyFileError(f"--days {days}: must be 1..36500")
    keyring = load_keyring(dir / KEYRING)
    entry = keyring.nodes.get(node_id)
    if entry is None:
        raise KeyFileError(f"{dir / KEYRING}: no node {node_id} (add it first)")
    out, cert = _issue_tls(dir, node_id, ips, days)
    new = dataclasses.replace(entry, certificate_fingerprint=certificate_fingerprint(cert))
    _save_keyring(dir, Keyring({**keyring.nodes, node_id: new}, keyring.fleet_id))
    return out


def rotate(dir: Path, node_id: str) -> Path:
    """Step 1 of a signing-key rotation: a new key, kept in the node's directory as
    `sign.next.key` and listed as the node's `next_signing_key`, which every receiver accepts
    alongside the current one once it has this keyring. Returns the new key's file."""
    dir = Path(dir)
    keyring = load_keyring(dir / KEYRING)
    entry = keyring.nodes.get(node_id)
    if entry is None:
        raise KeyFileError(f"{dir / KEYRING}: no node {node_id} (add it first)")
    if entry.next_signing_key is not None:
        raise KeyFileError(
            f"{dir / KEYRING}: {node_id} has a next key already: install it, then "
            f"usv-onboard keys rotate {dir} {node_id} --promote"
        )
    out = node_dir(dir, node_id)
    out.mkdir(parents=True, exist_ok=True)
    key = Ed25519PrivateKey.generate()
    while key_id(public_bytes(key.public_key())) == key_id(entry.signing_key):
        key = Ed25519PrivateKey.generate()  # the two keys of a node must be told apart
    _write_private(out / SIGN_NEXT_KEY, key)
    new = NodeEntry(
        node_id, entry.role, entry.signing_key, public_bytes(key.public_key()),
        entry.certificate_fingerprint,
    )  # fmt: skip
    _save_keyring(dir, Keyring({**keyring.nodes, node_id: new}, keyring.fleet_id))
    return out / SIGN_NEXT_KEY


def promote(dir: Path, node_id: str) -> Path:
    """Step 2 of a rotation: the next key becomes the node's signing key (`sign.key`), the old
    one leaves the keyring. Returns the node's directory."""
    dir = Path(dir)
    keyring = load_keyring(dir / KEYRING)
    entry = keyring.nodes.get(node_id)
    if entry is None:
        raise KeyFileError(f"{dir / KEYRING}: no node {node_id}")
    out = node_dir(dir, node_id)
    if entry.next_signing_key is None:
        raise KeyFileError(
            f"{dir / KEYRING}: {node_id} has no next key: usv-onboard keys rotate {dir} {node_id}"
        )
    key = load_signing_key(out / SIGN_NEXT_KEY)
    if public_bytes(key.public_key()) != entry.next_signing_key:
        raise KeyFileError(f"{out / SIGN_NEXT_KEY}: not the key the keyring lists as next")
    os.replace(out / SIGN_NEXT_KEY, out / SIGN_KEY)
    new = NodeEntry(
        node_id, entry.role, entry.next_signing_key, None, entry.certificate_fingerprint
    )
    _save_keyring(dir, Keyring({**keyring.nodes, node_id: new}, keyring.fleet_id))
    return out


# --------------------------------------------------------------------------- a node's keys


@dataclass(frozen=True)
class NodeKeys:
    """What a node loads from its installed key directory (/etc/usv/keys)."""

    dir: Path
    node_id: str
    keyring: Keyring
    signer: Signer
    ca_cert: Path
    tls_cert: Path
    tls_key: Path


def load_node_keys(keys_dir: Path, node_id: str, role: Role | None = None) -> NodeKeys:
    """A node's installed keys, checked: the keyring (listing the node, in `role` if given),
    the signing key (private, and listed in the keyring under this node), the TLS files
    present and private. KeyFileError, one line naming the file and the fix, for the first
    problem."""
    d = Path(keys_dir)
    if not d.is_dir():
        raise KeyFileError(
            f"{d}: no key directory: install this node's keys there (deploy/install.sh --keys "
            f"FLEETDIR/nodes/{node_id}, docs/security.md)"
        )
    keyring = load_keyring(d / KEYRING)
    entry = keyring.nodes.get(node_id)
    if entry is None:
        raise KeyFileError(
            f"{d / KEYRING}: no node {node_id} (usv-onboard keys add-boat DIR {node_id})"
        )
    if role is not None and entry.role != role:
        raise KeyFileError(f"{d / KEYRING}: {node_id} is a {entry.role}, not a {role}")
    key = load_signing_key(d / SIGN_KEY)
    if public_bytes(key.public_key()) not in entry.public_keys():
        raise KeyFileError(
            f"{d / SIGN_KEY}: not a key the keyring lists for {node_id} (install the node's "
            "sign.key and keyring.yaml together)"
        )
    for name in (CA_CERT, TLS_CERT):
        if not (d / name).is_file():
            raise KeyFileError(f"{d / name}: missing (install the node's whole key directory)")
    problem = check_private_key_file(d / TLS_KEY)
    if problem is not None:
        raise KeyFileError(problem)
    return NodeKeys(
        d, node_id, keyring, Signer(node_id, key), d / CA_CERT, d / TLS_CERT, d / TLS_KEY
    )


def key_report(keys: NodeKeys, now: dt.datetime | None = None) -> tuple[list[str], list[str]]:
    """(`--check` lines, warnings): each certificate's fingerprint and notAfter, the signing
    key's id; a warning for a certificate within EXPIRY_WARNING_DAYS of its end (or past it),
    or one that does not match the keyring."""
    now = now or _now()
    lines: list[str] = []
    warnings: list[str] = []
    entry = keys.keyring.nodes[keys.node_id]
    for label, path in (("ca", keys.ca_cert), ("tls", keys.tls_cert)):
        cert = _load_cert(path)
        end = cert.not_valid_after_utc
        left_days = (end - now).total_seconds() / 86400.0
        lines.append(
            f"keys        {label} {path}: sha256 {certificate_fingerprint(cert)[:16]}..., "
            f"valid until {end:%Y-%m-%d} ({left_days:.0f} days)"
        )
        fix = (
            f"usv-onboard keys renew FLEET_DIR {keys.node_id}, and install it"
            if label == "tls"
            else "a new fleet CA, and every node's keys from it"
        )
        if left_days < 0:
            warnings.append(f"{path}: expired on {end:%Y-%m-%d}: {fix}")
        elif left_days < EXPIRY_WARNING_DAYS:
            warnings.append(f"{path}: expires on {end:%Y-%m-%d}, in {left_days:.0f} days: {fix}")
    if certificate_fingerprint(_load_cert(keys.tls_cert)) != entry.certificate_fingerprint:
        warnings.append(f"{keys.tls_cert}: not the certificate the keyring records for this node")
    kid = keys.signer.key_id.hex()
    state = "next" if keys.signer.public_raw == entry.next_signing_key else "current"
    lines.append(
        f"keys        signing key {keys.dir / SIGN_KEY}: id {kid} ({state}), keyring of "
        f"{len(keys.keyring.nodes)} nodes"
    )
    return lines, warnings


# --------------------------------------------------------------------------- a fleet's policy


@dataclass(frozen=True)
class SecurityConfig:
    """A fleet file's `security:` section (docs/security.md).

    Secure unless it says otherwise: TLS between nodes and every message signed, with each
    node's keys in `keys_dir` (relative to the fleet file; default /etc/usv/keys). `insecure:
    true` (a bench without keys) turns TLS and the signature requirement off, and every boat says
    so at start and in --check; with a `keys_dir` as well the boat still signs what it sends and
    refuses a signed message that does not verify. `require_signatures: false` (a fleet being
    moved to signatures) takes unsigned messages from boats not yet signing, and verifies every
    signed one.
    """

    keys_dir: str | None = None
    insecure: bool = False
    require_signatures: bool = True


@dataclass(frozen=True)
class ResolvedSecurity:
    """What a node's fleet link does about security, resolved from the fleet file."""

    insecure: bool  # no TLS, no signature required
    require_signatures: bool
    keys: NodeKeys | None  # None: no keys (insecure without a keys_dir), or not read
    warnings: tuple[str, ...] = ()
    keys_dir: Path | None = None  # where the keys are, read or not

    @property
    def signer(self) -> Signer | None:
        return None if self.keys is None else self.keys.signer

    def auth(self) -> MessageAuth | None:
        """What received messages are checked against; None: nothing checked."""
        if self.keys is None:
            return None
        return MessageAuth(self.keys.keyring, self.require_signatures)

    def summary(self) -> str:
        """One line for --check and the start-up log."""
        if self.keys is None and self.keys_dir is not None:
            what = (
                "INSECURE (security.insecure: true): no TLS"
                if self.insecure
                else "TLS and signatures"
            )
            return f"{what}, keys {self.keys_dir} (not read: --no-keys-probe)"
        if self.insecure:
            signed = (
                f"signs with key {self.keys.signer.key_id.hex()}, unsigned messages taken"
                if self.keys is not None
                else "no keys: nothing signed or verified"
            )
            return f"INSECURE (fleet file security.insecure: true): no TLS; {signed}"
        assert self.keys is not None
        needs = "required" if self.require_signatures else "verified, unsigned taken"
        return (
            f"TLS and signatures ({needs}), keys {self.keys.dir}, signing key "
            f"{self.keys.signer.key_id.hex()}, keyring of {len(self.keys.keyring.nodes)} nodes"
        )


def resolve_security(
    cfg: SecurityConfig | None,
    fleet_file: Path,
    node_id: str,
    role: Role,
    bench: bool,
    keys_dir: Path | None = None,
    probe: bool = True,
) -> ResolvedSecurity:
    """The fleet file's security for node `node_id`, its keys loaded and checked.

    `keys_dir`: this node's own key directory, which overrides the fleet file's (a ship file's
    `fleet.keys_dir`, usv-base's `--keys`: on the bench every node's keys are elsewhere).
    A fleet file without a `security:` section is refused at sea (a missing section must not
    silently mean no security); on the bench (`bench`: the rig's clock) it means insecure, with
    a warning. KeyFileError, one line, when the keys cannot be used. `probe` False reads no key
    file (a file checked for another machine): the result then has no keys."""
    if cfg is None:
        if not bench:
            raise KeyFileError(
                "missing: give the fleet's keys (security: {keys_dir: /etc/usv/keys}, "
                "docs/security.md), or say security: {insecure: true} for a bench without keys"
            )
        cfg = SecurityConfig(insecure=True)
        warnings: tuple[str, ...] = ("no security section: insecure on the bench",)
    else:
        warnings = ()
    if keys_dir is None and cfg.keys_dir is not None:
        keys_dir = Path(cfg.keys_dir)
        if not keys_dir.is_absolute():
            keys_dir = fleet_file.parent / keys_dir
    if cfg.insecure and keys_dir is None:
        return ResolvedSecurity(True, False, None, warnings)
    keys_dir = keys_dir or Path(DEFAULT_KEYS_DIR)
    require = cfg.require_signatures and not cfg.insecure
    if not probe:
        return ResolvedSecurity(cfg.insecure, require, None, warnings, keys_dir)
    keys = load_node_keys(keys_dir, node_id, role)
    warnings += tuple(key_report(keys)[1])
    return ResolvedSecurity(cfg.insecure, require, keys, warnings, keys_dir)


# --------------------------------------------------------------------------- the commands


def main(argv: list[str]) -> int:
    """`usv-onboard keys init-fleet|add-boat|add-base|renew|rotate ...`; exit 2 on an error."""
    parser = argparse.ArgumentParser(
        prog="usv-onboard keys",
        description="Make and manage a fleet's keys (docs/security.md). DIR is the fleet key "
        "directory; keep it (ca.key above all) off the boats. DIR/nodes/ID/ is what gets "
        "installed on node ID (as /etc/usv/keys).",
    )
    sub = parser.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("init-fleet", help="a fleet CA and an empty keyring in DIR")
    p.add_argument("dir", type=Path)
    p.add_argument("--fleet-id", help="the fleet's id (default: DIR's name)")
    p.add_argument("--days", type=int, default=3650, help="the CA's validity (default 3650)")
    # The commands that issue a node's certificate: its addresses (SANs) and validity.
    for name, role, what in (
        ("add-boat", "boat", "a boat: TLS certificate and key, signing key"),
        ("add-base", "base", "a base: TLS certificate and key, signing key"),
        ("renew", None, "a node's TLS certificate issued again (same signing key)"),
    ):
        p = sub.add_parser(name, help=what)
        p.add_argument("dir", type=Path)
        p.add_argument("node_id")
        p.add_argument(
            "--ip", action="append", default=[], metavar="A.B.C.D",
            help="an IP address the node is reached at, as a SAN (repeatable)",
        )  # fmt: skip
        p.add_argument("--days", type=int, default=825, help="certificate validity (825)")
        p.set_defaults(role=role)
    p = sub.add_parser(
        "rotate", help="a new signing key listed as next; --promote: make it current"
    )
    p.add_argument("dir", type=Path)
    p.add_argument("node_id")
    p.add_argument("--promote", action="store_true")
    args = parser.parse_args(argv)
    try:
        if args.cmd == "init-fleet":
            fleet_id = args.fleet_id or args.dir.resolve().name
            init_fleet(args.dir, fleet_id, args.days)
            print(f"fleet {fleet_id}: CA {args.dir / CA_CERT}, keyring {args.dir / KEYRING}")
            print(f"keep {args.dir / CA_KEY} off the boats; add nodes with keys add-boat")
        elif args.cmd in ("add-boat", "add-base"):
            out = add_node(args.dir, args.node_id, args.role, args.ip, args.days)
            print(f"{args.node_id} ({args.role}): {out}")
            print(
                f"install it on {args.node_id} as /etc/usv/keys "
                f"(deploy/install.sh --keys {out}), and the new keyring.yaml on every node"
            )
        elif args.cmd == "renew":
            out = renew(args.dir, args.node_id, args.ip, args.days)
            print(f"{args.node_id}: new TLS certificate {out / TLS_CERT}")
            print(
                f"install {out} on {args.node_id} (deploy/install.sh --keys {out}), and the "
                "new keyring.yaml on every node"
            )
        elif args.promote:
            out = promote(args.dir, args.node_id)
            print(f"{args.node_id}: the next key is its signing key ({out / SIGN_KEY})")
            print(f"install {out} on {args.node_id} first, then keyring.yaml on every other node")
        else:
            path = rotate(args.dir, args.node_id)
            print(f"{args.node_id}: new signing key {path}, listed as next in the keyring")
            print(
                "install keyring.yaml on every node; then keys rotate --promote and install "
                f"{args.node_id}'s directory on it"
            )
    except KeyFileError as exc:
        print(f"usv-onboard keys: {exc}", file=sys.stderr)
        return 2
    return 0
