"""How a boat joins the fleet's Zenoh network: a plain config type, importable without zenoh."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from onboard.core.peer_codec import is_valid_id
from onboard.core.schema import num


def _check_endpoints(name: str, endpoints: tuple[str, ...]) -> None:
    for ep in endpoints:
        proto, sep, addr = ep.partition("/")
        if not (sep and proto and addr) or any(c.isspace() for c in ep):
            raise ValueError(f"{name}: not a Zenoh endpoint like 'tcp/10.0.0.2:7447' ({ep!r})")


@dataclass(frozen=True)
class ZenohConfig:
    """How a boat joins the fleet's Zenoh network; times are wall time at sea."""

    mode: Literal["peer", "router", "client"] = "peer"
    listen: tuple[str, ...] = ()  # empty: Zenoh's default (a peer listens on tcp/[::]:0)
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    gossip: bool = True
    lease_s: float = num(1.0, min=0.1, max=60.0, unit="s", doc="transport/link/tx/lease")
    connect_retry_s: float = num(0.2, min=0.01, max=60.0, unit="s", doc="connect/retry period")
    publish_rate_hz: float = num(20.0, min=5.0, max=200.0, unit="Hz")
    key_prefix: str = "usv"

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "router", "client"):
            raise ValueError(f"mode: must be 'peer', 'router' or 'client' (got {self.mode!r})")
        _check_endpoints("listen", self.listen)
        _check_endpoints("connect", self.connect)
        for name, value, lo, hi in (
            ("lease_s", self.lease_s, 0.1, 60.0),
            ("connect_retry_s", self.connect_retry_s, 0.01, 60.0),
            ("publish_rate_hz", self.publish_rate_hz, 5.0, 200.0),
        ):
            if not (math.isfinite(value) and lo <= value <= hi):
                raise ValueError(f"{name}: must be in [{lo}, {hi}] (got {value!r})")
        if not all(is_valid_id(chunk) for chunk in self.key_prefix.split("/")):
            raise ValueError(
                f"key_prefix: must be '/'-separated chunks of [A-Za-z0-9_-] ({self.key_prefix!r})"
            )
        if self.mode == "client" and self.listen:
            raise ValueError("listen: a client does not listen; use mode 'peer' or 'router'")
