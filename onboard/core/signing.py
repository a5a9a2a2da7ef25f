"""Who may speak for whom in the fleet: the keyring and Ed25519 origin authentication
(docs/security.md).

Every node of a fleet (each boat, the base station) has an Ed25519 signing key; the fleet's
keyring lists each node's public key, and during a rotation a second, `next` key accepted
alongside it. A message names its sender (a boat id, a document's origin) and carries the
4-byte key id of the key that signed it; `verify` answers whether that node's key signed those
bytes, and if not, why, as a stable counter key:

- `unknown-key`: the sender is not in the keyring, or the key id is none of its keys (and
  verifies with no other node's key either);
- `signature`: the key id is one of the sender's keys, but the signature does not verify;
- `wrong-sender`: the signature verifies, but with another node's key: a node speaking for
  another (a compromised boat can speak only for itself).

The key id is the first 4 bytes of SHA-256 over the raw 32-byte public key, not an index
(current / next): a node and its receivers install a rotated keyring at different times, and an
index would name different keys on either side of that moment, a fingerprint never.

Pure: the keyring is built from a mapping (the file is read by `onboard.app.keys`), keys are
objects passed in. Keys are stored and parsed with the `cryptography` library (PKCS#8, X.509 in
`onboard.app.keys`); signing and verification are libsodium's Ed25519 through PyNaCl, which
verifies in about half OpenSSL's time (docs/benchmarks.md, `bench_signing`). No cryptography of
our own.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey
from cryptography.hazmat.primitives.serialization import (
    Encoding,
    NoEncryption,
    PrivateFormat,
    PublicFormat,
)
from nacl.exceptions import BadSignatureError
from nacl.signing import SigningKey, VerifyKey

from onboard.core.peer_codec import KEY_ID_BYTES, SIGNATURE_BYTES, is_valid_id

__all__ = [
    "KEYRING_VERSION",
    "KEY_ID_BYTES",
    "PUBLIC_KEY_BYTES",
    "SIGNATURE_BYTES",
    "Keyring",
    "KeyringError",
    "MessageAuth",
    "NodeEntry",
    "Role",
    "Signer",
    "key_id",
    "public_bytes",
]

KEYRING_VERSION = 1
PUBLIC_KEY_BYTES = 32
Role = Literal["boat", "base"]
_ROLES = ("boat", "base")
_FINGERPRINT_RE = re.compile(r"[0-9a-f]{64}")


class KeyringError(ValueError):
    """A keyring document that cannot be used; the message is one line naming the node."""


def public_bytes(key: Ed25519PublicKey) -> bytes:
    """The raw 32-byte form of a public key (what the keyring holds, in base64)."""
    return key.public_bytes(Encoding.Raw, PublicFormat.Raw)


def key_id(public_raw: bytes) -> bytes:
    """The id a message names its key by: SHA-256 of the raw public key, first 4 bytes."""
    return hashlib.sha256(public_raw).digest()[:KEY_ID_BYTES]


@dataclass(frozen=True)
class NodeEntry:
    """One node of the keyring: its role and public keys, its TLS certificate's fingerprint."""

    node_id: str
    role: Role
    signing_key: bytes  # raw 32-byte Ed25519 public key
    next_signing_key: bytes | None  # the rotation's new key, accepted alongside
    certificate_fingerprint: str  # SHA-256 of the TLS certificate's DER, lowercase hex

    def public_keys(self) -> tuple[bytes, ...]:
        return (self.signing_key,) + (
            (self.next_signing_key,) if self.next_signing_key is not None else ()
        )

    def to_document(self) -> dict[str, Any]:
        return {
            "role": self.role,
            "signing_key": base64.b64encode(self.signing_key).decode("ascii"),
            "next_signing_key": (
                None
                if self.next_signing_key is None
                else base64.b64encode(self.next_signing_key).decode("ascii")
            ),
            "certificate_fingerprint": self.certificate_fingerprint,
        }


def _raw_key(node: str, name: str, value: Any) -> bytes:
    if not isinstance(value, str):
        raise KeyringError(f"nodes.{node}.{name}: not a base64 string")
    try:
        raw = base64.b64decode(value.encode("ascii"), validate=True)
    except (binascii.Error, UnicodeEncodeError) as exc:
        raise KeyringError(f"nodes.{node}.{name}: not base64 ({exc})") from exc
    if len(raw) != PUBLIC_KEY_BYTES:
        raise KeyringError(
            f"nodes.{node}.{name}: {len(raw)} bytes, an Ed25519 public key has {PUBLIC_KEY_BYTES}"
        )
    try:
        Ed25519PublicKey.from_public_bytes(raw)
    except ValueError as exc:
        raise KeyringError(f"nodes.{node}.{name}: not an Ed25519 public key ({exc})") from exc
    return raw


@dataclass(frozen=True)
class Keyring:
    """The fleet's nodes and their public keys (docs/security.md, `keyring.yaml`)."""

    nodes: Mapping[str, NodeEntry]
    fleet_id: str | None = None
    version: int = KEYRING_VERSION
    # key id -> (node, public key object): built once, so a verification looks up, never parses.
    _by_key_id: dict[bytes, list[tuple[str, VerifyKey]]] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        for node_id, entry in self.nodes.items():
            for raw in entry.public_keys():
                self._by_key_id.setdefault(key_id(raw), []).append((node_id, VerifyKey(raw)))

    @classmethod
    def from_document(cls, doc: Any) -> Keyring:
        """A keyring from its YAML mapping; KeyringError (one line) for anything unusable."""
        if not isinstance(doc, Mapping):
            raise KeyringError("not a mapping with version and nodes")
        unknown = sorted(set(doc) - {"version", "fleet_id", "nodes"})
        if unknown:
            raise KeyringError(f"{unknown[0]}: unknown key (version, fleet_id, nodes)")
        if doc.get("version") != KEYRING_VERSION:
            raise KeyringError(f"version: {doc.get('version')!r}, this program reads version 1")
        fleet_id = doc.get("fleet_id")
        if fleet_id is not None and not (isinstance(fleet_id, str) and is_valid_id(fleet_id)):
            raise KeyringError(f"fleet_id: not a fleet id ({fleet_id!r})")
        nodes_doc = doc.get("nodes") or {}
        if not isinstance(nodes_doc, Mapping):
            raise KeyringError("nodes: not a mapping of node ids")
        nodes: dict[str, NodeEntry] = {}
        for node_id, entry in nodes_doc.items():
            if not (isinstance(node_id, str) and is_valid_id(node_id)):
                raise KeyringError(f"nodes: {node_id!r} is not a node id")
            if not isinstance(entry, Mapping):
                raise KeyringError(f"nodes.{node_id}: not a mapping")
            extra = sorted(
                set(entry) - {"role", "signing_key", "next_signing_key", "certificate_fingerprint"}
            )
            if extra:
                raise KeyringError(f"nodes.{node_id}.{extra[0]}: unknown key")
            role = entry.get("role")
            if role not in _ROLES:
                raise KeyringError(f"nodes.{node_id}.role: {role!r}, not 'boat' or 'base'")
            current = _raw_key(node_id, "signing_key", entry.get("signing_key"))
            nxt_doc = entry.get("next_signing_key")
            nxt = None if nxt_doc is None else _raw_key(node_id, "next_signing_key", nxt_doc)
            if nxt is not None and key_id(nxt) == key_id(current):
                raise KeyringError(f"nodes.{node_id}.next_signing_key: the same key id as current")
            fp = entry.get("certificate_fingerprint")
            if not (isinstance(fp, str) and _FINGERPRINT_RE.fullmatch(fp)):
                raise KeyringError(
                    f"nodes.{node_id}.certificate_fingerprint: not 64 lowercase hex digits"
                )
            nodes[node_id] = NodeEntry(node_id, role, current, nxt, fp)
        return cls(nodes, fleet_id)

    def to_document(self) -> dict[str, Any]:
        doc: dict[str, Any] = {"version": self.version}
        if self.fleet_id is not None:
            doc["fleet_id"] = self.fleet_id
        doc["nodes"] = {n: e.to_document() for n, e in sorted(self.nodes.items())}
        return doc

    def role(self, node_id: str) -> Role | None:
        entry = self.nodes.get(node_id)
        return None if entry is None else entry.role

    def verify(self, sender: str, kid: bytes, signature: bytes, data: bytes) -> str | None:
        """None when `sender`'s key `kid` signed `data`; else `unknown-key`, `signature` or
        `wrong-sender` (module docstring). Never raises."""
        candidates = self._by_key_id.get(bytes(kid), ())
        own = [k for node, k in candidates if node == sender]
        if own:
            return None if _verifies(own[0], signature, data) else "signature"
        # Not one of the sender's keys: a node speaking for another is told from a stranger.
        for _node, key in candidates:
            if _verifies(key, signature, data):
                return "wrong-sender"
        return "unknown-key"


def _verifies(key: VerifyKey, signature: bytes, data: bytes) -> bool:
    try:
        key.verify(bytes(data), bytes(signature))
    except (BadSignatureError, ValueError, TypeError):
        return False
    return True


@dataclass(frozen=True)
class Signer:
    """This node's signing key: signs what the codecs hand it (they prepend their context)."""

    node_id: str
    private_key: Ed25519PrivateKey = field(repr=False)
    key_id: bytes = field(init=False)
    # The same key as libsodium's (its 32-byte seed), which signs.
    _sodium_key: SigningKey = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "key_id", key_id(public_bytes(self.private_key.public_key())))
        seed = self.private_key.private_bytes(Encoding.Raw, PrivateFormat.Raw, NoEncryption())
        object.__setattr__(self, "_sodium_key", SigningKey(seed))

    @property
    def public_raw(self) -> bytes:
        return public_bytes(self.private_key.public_key())

    def sign(self, data: bytes) -> bytes:
        return self._sodium_key.sign(bytes(data)).signature


@dataclass(frozen=True)
class MessageAuth:
    """What a receiver checks messages against: the keyring, and whether an unsigned message
    is refused (`require`, the default: reason `unsigned`) or taken (a fleet being moved to
    signatures, every signed message still verified)."""

    keyring: Keyring
    require: bool = True
