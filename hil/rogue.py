"""A rogue publisher for fault tests: it puts bad payloads on a fleet's state keys.

    python -m hil.rogue --fleet F --boats usv1,usv2 --connect tcp/127.0.0.1:7447 \\
        --rate-hz 20 --duration-s 10 --seed 1

Its own Zenoh peer session (no multicast scouting) publishes, in rotation, on the state keys of
the given boats:

- "garbage": random bytes, random length (some past the size cap, some behind a valid header);
- "wrong-version": a well-formed sample with another format version;
- "non-finite": a sample with one float set to NaN or +-inf;
- "replay": a real sample it captured from the fleet, put again `--replay-delay-s` later on the
  key it came from (to be rejected as stale, replay or old epoch);
- "wrong-boat": a real (or made-up) sample of one boat put on another boat's key.

It never publishes well-formed, plausible spoofed samples: stopping a compromised node from
speaking for a boat needs mTLS plus an access-control rule binding each boat's keys to its
certificate (docs/design.md §4), which is out of scope for this tool and for the codec.

Runs for `--duration-s` wall seconds, exits cleanly on SIGTERM/SIGINT (closing the session), and
prints a one-line JSON summary of what it sent, by kind.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import random
import signal
import sys
import threading
import time
from types import FrameType
from typing import Any

from onboard.core.peer_codec import (
    MAGIC,
    MAX_PAYLOAD_BYTES,
    PEER_FORMAT_VERSION,
    PeerSample,
    StatusFlags,
    decode,
    encode,
    encode_unchecked,
)
from onboard.io.peers import ZenohConfig, build_zenoh_config, state_key

KINDS = ("garbage", "wrong-version", "non-finite", "replay", "wrong-boat")
_FLOAT_FIELDS = ("t_fleet_s", "s_m", "s_dot_mps", "lat_deg", "lon_deg", "heading_rad", "speed_mps")


def _split(values: list[str]) -> tuple[str, ...]:
    return tuple(v for arg in values for v in arg.split(",") if v)


def _parse(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m hil.rogue", description=__doc__.splitlines()[0])
    p.add_argument("--fleet", required=True)
    p.add_argument("--boats", required=True, help="comma-separated boat ids whose keys to hit")
    p.add_argument("--connect", action="append", default=[], help="endpoint(s), comma-separated")
    p.add_argument("--rate-hz", type=float, default=20.0)
    p.add_argument("--duration-s", type=float, default=10.0, help="wall seconds")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--replay-delay-s", type=float, default=3.0, help="wall seconds")
    p.add_argument("--key-prefix", default="usv")
    args = p.parse_args(argv)
    args.boats = _split([args.boats])
    args.connect = _split(args.connect)
    if not args.boats:
        p.error("--boats: at least one boat id")
    if not args.rate_hz > 0.0 or not args.duration_s >= 0.0 or not args.replay_delay_s >= 0.0:
        p.error("--rate-hz must be > 0, --duration-s and --replay-delay-s >= 0")
    return args


class Rogue:
    """The payload generator; pure apart from its random source and the captured samples."""

    def __init__(self, fleet: str, boats: tuple[str, ...], prefix: str, seed: int) -> None:
        self.fleet = fleet
        self.boats = boats
        self.prefix = prefix
        self.rng = random.Random(seed)
        self.sent: collections.Counter[str] = collections.Counter()
        # (wall time captured, key, payload), appended by Zenoh's thread.
        self.captured: collections.deque[tuple[float, str, bytes]] = collections.deque(maxlen=4096)
        self.captured_total = 0
        self._turn = 0

    def on_sample(self, key: str, payload: bytes) -> None:
        self.captured.append((time.monotonic(), key, payload))
        self.captured_total += 1

    def _template(self) -> PeerSample:
        """A real captured sample if there is one, else a made-up one (never sent as-is)."""
        for _, _, payload in reversed(self.captured):
            got = decode(payload)
            if isinstance(got, PeerSample):
                return got
        return PeerSample(
            fleet_id=self.fleet,
            boat_id=self.rng.choice(self.boats),
            boot_epoch=self.rng.getrandbits(64),
            seq=self.rng.getrandbits(16),
            t_fleet_s=time.time(),
            s_m=self.rng.uniform(0.0, 500.0),
            s_dot_mps=1.0,
            lat_deg=59.9,
            lon_deg=10.7,
            heading_rad=0.5,
            speed_mps=1.0,
            flags=int(StatusFlags.ENGAGED),
        )

    def _key(self, boat: str | None = None) -> str:
        return state_key(self.prefix, self.fleet, boat or self.rng.choice(self.boats))

    def _garbage(self) -> bytes:
        n = self.rng.choice((0, 1, 3, 40, 64, 80, 123, MAX_PAYLOAD_BYTES + 1, 1000))
        body = self.rng.randbytes(n)
        if self.rng.random() < 0.5 and n > 4:  # get past the magic and version checks
            body = MAGIC + bytes([PEER_FORMAT_VERSION]) + body[3:]
        return body

    def _replay(self, now_wall_s: float, delay_s: float) -> tuple[str, bytes] | None:
        """The newest capture at least `delay_s` old (older ones are dropped): a steady age."""
        got: tuple[str, bytes] | None = None
        while self.captured and now_wall_s - self.captured[0][0] >= delay_s:
            _, key, payload = self.captured.popleft()
            got = (key, payload)
        return got

    def next_message(self, now_wall_s: float, replay_delay_s: float) -> tuple[str, str, bytes]:
        """(kind, key, payload) of the next put, rotating through KINDS."""
        for _ in range(len(KINDS)):
            kind = KINDS[self._turn % len(KINDS)]
            self._turn += 1
            if kind == "garbage":
                return kind, self._key(), self._garbage()
            if kind == "wrong-version":
                version = self.rng.choice((0, PEER_FORMAT_VERSION + 1, 255))
                return kind, self._key(), encode_unchecked(self._template(), version=version)
            if kind == "non-finite":
                name = self.rng.choice(_FLOAT_FIELDS)
                value = self.rng.choice((float("nan"), float("inf"), float("-inf")))
                changes: dict[str, Any] = {name: value}
                bad = dataclasses.replace(self._template(), **changes)
                return kind, self._key(), encode_unchecked(bad)
            if kind == "replay":
                got = self._replay(now_wall_s, replay_delay_s)
                if got is not None:
                    return kind, got[0], got[1]
                continue  # nothing old enough captured yet
            template = self._template()
            others = [b for b in self.boats if b != template.boat_id] or ["rogue-boat"]
            return kind, self._key(self.rng.choice(others)), encode(template)
        raise AssertionError("unreachable: garbage is always possible")


def _close(session: Any) -> None:
    session.close()  # through Any: the zenoh stubs leave close() untyped


def main(argv: list[str] | None = None) -> int:
    import zenoh

    args = _parse(argv)
    rogue = Rogue(args.fleet, args.boats, args.key_prefix, args.seed)
    stop = threading.Event()

    def on_signal(_signum: int, _frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    cfg = ZenohConfig(connect=args.connect, key_prefix=args.key_prefix)
    session = zenoh.open(build_zenoh_config(cfg))
    try:
        sub = session.declare_subscriber(  # noqa: F841 (kept: undeclared when collected)
            state_key(args.key_prefix, args.fleet, "*"),
            lambda s: rogue.on_sample(str(s.key_expr), s.payload.to_bytes()),
            allowed_origin=zenoh.Locality.REMOTE,
        )
        period_s = 1.0 / args.rate_hz
        t0 = time.monotonic()
        next_s = t0
        while not stop.is_set() and time.monotonic() - t0 < args.duration_s:
            kind, key, payload = rogue.next_message(time.monotonic(), args.replay_delay_s)
            session.put(key, payload)
            rogue.sent[kind] += 1
            next_s += period_s
            stop.wait(max(0.0, next_s - time.monotonic()))
    finally:
        _close(session)  # undeclares the subscriber too
    summary = {"sent": dict(sorted(rogue.sent.items())), "captured": rogue.captured_total}
    print(json.dumps(summary), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
