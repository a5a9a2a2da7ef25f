"""Benchmark: what signed peer samples cost a boat (docs/security.md).

A boat of the paper's formation (fleet `paper5`, boat ids `usvN`) signs its own sample and
verifies each of its 4 neighbours' at 20 Hz: per second 20 `encode_signed` and 80 `PeerTable.offer`
of a signed sample (decode, identity checks, Ed25519 verification, window and replay). Timed in
CPU time of this thread, over several rounds; the figure is the best round's median, as % of one
core. Baselines in the same run: the same traffic unsigned (version-1 `encode` and `offer` with
no keyring), the bare Ed25519 sign and verify of libsodium (what the boat uses) and of OpenSSL,
and the floor they set: the same traffic's bare signatures and verifications alone. Sizes: the
signed sample with the paper's ids and with the longest ids.

Targets: sign + verify at 20 Hz from 4 neighbours <= 0.5 % of one core (what signing adds over
the unsigned baseline), a signed sample <= 200 bytes.
Usage: `python -m bench.bench_signing [--json PATH]`.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time
from collections.abc import Callable

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
from nacl.signing import SigningKey

from bench.table import Row, report
from onboard.core.peer_codec import PeerSample, StatusFlags, encode, encode_signed
from onboard.core.peer_table import PeerTable
from onboard.core.signing import Keyring, MessageAuth, NodeEntry, Signer

FLEET = "paper5"
BOATS = ("usv1", "usv2", "usv3", "usv4", "usv5")
RATE_HZ = 20.0
NEIGHBOURS = 4
ROUNDS = 7
TICKS_PER_ROUND = 200  # 10 s of traffic per round


def _sample(boat: str, seq: int, t_s: float) -> PeerSample:
    return PeerSample(
        fleet_id=FLEET, boat_id=boat, boot_epoch=0x5EED, seq=seq, t_fleet_s=t_s,
        s_m=100.0 + seq, s_dot_mps=5.0, lat_deg=35.7, lon_deg=120.15, heading_rad=2.25,
        speed_mps=5.25, flags=int(StatusFlags.ENGAGED),
    )  # fmt: skip


def _cpu_us(fn: Callable[[], object], n: int) -> float:
    """CPU time of this thread per call of `fn` [us], over `n` calls."""
    t0 = time.thread_time()
    for _ in range(n):
        fn()
    return 1e6 * (time.thread_time() - t0) / n


def _traffic(signed: bool) -> tuple[float, float]:
    """(own encode [us], one neighbour's offer [us]): medians over the rounds' means."""
    signers = {b: Signer(b, Ed25519PrivateKey.generate()) for b in BOATS}
    ring = Keyring(
        {b: NodeEntry(b, "boat", s.public_raw, None, "0" * 64) for b, s in signers.items()},
        FLEET,
    )
    own = signers["usv1"]
    encode_us, offer_us = [], []
    for r in range(ROUNDS):
        table = PeerTable(
            FLEET, "usv1", frozenset(BOATS), frozenset({"usv2"}),
            auth=MessageAuth(ring) if signed else None,
        )  # fmt: skip
        t0 = 1000.0 + 100.0 * r
        # Neighbours' payloads made beforehand: only the receiving side is timed for them.
        inbound = [
            (b, encode_signed(_sample(b, k + 1, t0 + k / RATE_HZ), signers[b]) if signed
             else encode(_sample(b, k + 1, t0 + k / RATE_HZ)))
            for k in range(TICKS_PER_ROUND) for b in BOATS[1 : 1 + NEIGHBOURS]
        ]  # fmt: skip
        outbound = [_sample("usv1", k + 1, t0 + k / RATE_HZ) for k in range(TICKS_PER_ROUND)]
        c0 = time.thread_time()
        for s in outbound:
            encode_signed(s, own) if signed else encode(s)
        c1 = time.thread_time()
        for k, (boat, payload) in enumerate(inbound):
            reason = table.offer(boat, payload, t0 + (k // NEIGHBOURS) / RATE_HZ)
            assert reason in (None, "not-neighbour"), reason
        c2 = time.thread_time()
        encode_us.append(1e6 * (c1 - c0) / len(outbound))
        offer_us.append(1e6 * (c2 - c1) / len(inbound))
    return statistics.median(encode_us), statistics.median(offer_us)


def _core_pct(encode_us: float, offer_us: float) -> float:
    """% of one core: one sample out and NEIGHBOURS in, RATE_HZ times a second."""
    return 100.0 * RATE_HZ * (encode_us + NEIGHBOURS * offer_us) / 1e6


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    args = parser.parse_args(argv)
    base_enc, base_offer = _traffic(signed=False)
    enc, offer = _traffic(signed=True)
    key = Ed25519PrivateKey.generate()
    pub = key.public_key()
    msg = bytes(140)
    sig = key.sign(msg)
    ossl_sign = min(_cpu_us(lambda: key.sign(msg), 500) for _ in range(3))
    ossl_verify = min(_cpu_us(lambda: pub.verify(sig, msg), 500) for _ in range(3))
    sodium = SigningKey.generate()
    sodium_sig = sodium.sign(msg).signature
    sodium_pub = sodium.verify_key
    raw_sign = min(_cpu_us(lambda: sodium.sign(msg), 500) for _ in range(3))
    raw_verify = min(_cpu_us(lambda: sodium_pub.verify(msg, sodium_sig), 500) for _ in range(3))
    paper = encode_signed(_sample("usv1", 1, 0.0), Signer("usv1", key))
    longest = dataclasses.replace(_sample("u" * 31, 1, 0.0), fleet_id="f" * 31)
    big = encode_signed(longest, Signer("u" * 31, key))
    unsigned = encode(_sample("usv1", 1, 0.0))
    signed_pct = _core_pct(enc, offer)
    base_pct = _core_pct(base_enc, base_offer)
    rows: list[Row] = [
        ("sign + verify at 20 Hz, 4 neighbours [% of a core]", signed_pct - base_pct, ("<=", 0.5)),
        ("  signed traffic, all of it [% of a core]", signed_pct, None),
        ("  baseline: unsigned traffic [% of a core]", base_pct, None),
        ("  encode_signed [us] (baseline encode)", enc, None),
        ("  baseline: encode [us]", base_enc, None),
        ("  offer of a signed sample [us]", offer, None),
        ("  baseline: offer of an unsigned sample [us]", base_offer, None),
        ("  floor: the bare sign and verifications alone [% of a core]",
         _core_pct(raw_sign, raw_verify), None),
        ("  Ed25519 sign alone [us] (libsodium, what signs)", raw_sign, None),
        ("  Ed25519 verify alone [us] (libsodium, what verifies)", raw_verify, None),
        ("  baseline: Ed25519 sign alone [us] (OpenSSL)", ossl_sign, None),
        ("  baseline: Ed25519 verify alone [us] (OpenSSL)", ossl_verify, None),
        ("signed sample, longest ids [bytes]", float(len(big)), ("<=", 200.0)),
        ("  signed sample, ids paper5/usv1 [bytes]", float(len(paper)), None),
        ("  baseline: unsigned, ids paper5/usv1 [bytes]", float(len(unsigned)), None),
    ]  # fmt: skip
    return report("bench_signing", rows, args.json)


if __name__ == "__main__":
    sys.exit(main())
