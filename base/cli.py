"""`usv-base --fleet FLEET.yaml [--listen 127.0.0.1:8080] ...`: the base station
(docs/base-station.md).

Joins the fleet's Zenoh network (peer by default; router where the radio needs one) as the boats
do: mutual TLS with the fleet CA and its access control on a secure fleet, plain TCP only where
the fleet file says `security: {insecure: true}` (docs/transport-security.md). Serves the page
and the API, prints the page's address, and on SIGTERM or SIGINT closes the web server and
then the Zenoh session (on every exit path: a session with callbacks left open hangs the exit).
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import signal
import sys
from collections.abc import Sequence
from pathlib import Path

from aiohttp import web
from cryptography import x509

from base.fleet_file import load_fleet, load_security
from base.fleet_view import BaseFleet
from base.server import BaseStation, FleetClock, UtcClock, make_app
from base.zenoh_link import ZenohBaseLink
from onboard.app.keys import certificate_fingerprint
from onboard.core.peer_codec import is_valid_id
from onboard.core.schema import ConfigError
from onboard.io.clock import SharedClock
from onboard.io.fleet_agent import transport_for
from onboard.io.zenoh_config import TransportSecurity, ZenohConfig

log = logging.getLogger("usv-base")


def _endpoints(text: str) -> tuple[str, ...]:
    return tuple(p.strip() for p in text.split(",") if p.strip())


def _host_port(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"not HOST:PORT ({text!r})")
    return host.strip("[]") or "127.0.0.1", int(port)


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value > 0.0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a number > 0 (got {text!r})")
    return value


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="usv-base",
        description="The base station: a live map of the fleet and its mission in the browser.",
    )
    p.add_argument("--fleet", required=True, help="the fleet file every boat shares")
    p.add_argument(
        "--listen",
        type=_host_port,
        default=("127.0.0.1", 8080),
        help="HOST:PORT of the page and API (default 127.0.0.1:8080; port 0: any)",
    )
    p.add_argument(
        "--id",
        default=None,
        dest="base_id",
        help="the base station's id, the origin of its documents (default: the fleet file's "
        "base_station, else base)",
    )
    p.add_argument("--zenoh-mode", choices=("peer", "router", "client"), default="peer")
    p.add_argument(
        "--zenoh-listen",
        type=_endpoints,
        default=(),
        help="comma-separated Zenoh endpoints to listen on, e.g. tcp/0.0.0.0:7447",
    )
    p.add_argument(
        "--zenoh-connect",
        type=_endpoints,
        default=(),
        help="comma-separated Zenoh endpoints to connect to (a few boats)",
    )
    p.add_argument("--key-prefix", default="usv", help="the fleet's key prefix (default usv)")
    p.add_argument(
        "--lease-s",
        type=_positive,
        default=1.0,
        help="Zenoh lease [s of fleet time], as the boats' lease_s (default 1)",
    )
    p.add_argument(
        "--clock", default="", help="the rig's clock file: run on its simulated time (default: UTC)"
    )
    p.add_argument("--speed", type=_positive, default=None,
                   help="the rig's speed factor for Zenoh's wall-time lease (default: the "
                        "clock file's, else 1)")  # fmt: skip
    p.add_argument(
        "--tiles",
        default="",
        help="optional map tiles under the map: a URL template with {z}, {x}, {y} (Web "
        "Mercator, e.g. a tile server on the boat's network); none by default",
    )
    p.add_argument(
        "--keys",
        default=None,
        help="the base station's key directory (default: the fleet file's security.keys_dir, "
        "else /etc/usv/keys; docs/security.md)",
    )
    p.add_argument("--verbose", action="store_true", help="log every request")
    return p.parse_args(argv)


async def serve(
    station: BaseStation, host: str, port: int, stop: asyncio.Event, quiet: bool = True
) -> None:
    """Serve until `stop` is set; prints the page's address once it is bound."""
    app = make_app(station)
    runner = web.AppRunner(app, shutdown_timeout=2.0, access_log=None if quiet else log)
    await runner.setup()
    try:
        site = web.TCPSite(runner, host, port)
        await site.start()
        bound = runner.addresses[0]
        shown = f"[{bound[0]}]" if ":" in str(bound[0]) else str(bound[0])
        fleet = station.fleet
        print(
            f"usv-base: fleet {fleet.fleet_id} ({len(fleet.boats)} boats), id {station.base_id}; "
            f"page at http://{shown}:{bound[1]}/",
            flush=True,
        )
        await stop.wait()
    finally:
        await runner.cleanup()


def _transport(security: TransportSecurity | None) -> str:
    """The start-up line's word on the link: the fleet CA by its SHA-256 fingerprint (what the
    keyring's certificates chain to), so an operator sees which fleet's CA the base trusts."""
    if security is None:
        return "plain TCP (insecure)"
    try:
        ca = x509.load_pem_x509_certificate(Path(security.tls.ca_cert).read_bytes())
        fingerprint = certificate_fingerprint(ca)
    except (OSError, ValueError) as exc:  # checked at load; gone or changed since
        fingerprint = f"unreadable ({exc})"
    return f"mutual TLS, fleet CA sha256 {fingerprint}"


def _describe(
    fleet: BaseFleet, link: ZenohBaseLink, cfg: ZenohConfig, security: TransportSecurity | None
) -> str:
    return (
        f"usv-base: zenoh {cfg.mode}, listen {list(cfg.listen)}, connect {list(cfg.connect)}, "
        f"lease {link.lease_s:g} s wall; keys {cfg.key_prefix}/{fleet.fleet_id}/...; "
        f"{_transport(security)}"
    )


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="usv-base: %(message)s")  # fmt: skip
    try:
        fleet = load_fleet(args.fleet)
    except ConfigError as exc:
        print(f"usv-base: {exc}", file=sys.stderr)
        return 2
    base_id = args.base_id or fleet.base_station or "base"
    if not is_valid_id(base_id) or base_id in fleet.boats:
        print(f"usv-base: --id {base_id!r}: must be 1-31 characters of [A-Za-z0-9_-] and "
              f"not a boat of fleet {fleet.fleet_id}", file=sys.stderr)  # fmt: skip
        return 2
    if fleet.base_station != base_id:
        # Not refused: the page still shows the fleet; the boats drop what it sends.
        named = "names none" if fleet.base_station is None else f"names {fleet.base_station!r}"
        print(f"usv-base: warning: the fleet file's base_station {named}: the boats will drop "
              f"this base's ({base_id!r}) missions and commands", file=sys.stderr)  # fmt: skip
    try:
        security = load_security(
            args.fleet, base_id, bench=bool(args.clock),
            keys_dir=None if args.keys is None else Path(args.keys),
        )  # fmt: skip
    except ConfigError as exc:
        print(f"usv-base: {exc}", file=sys.stderr)
        return 2
    if security.insecure:
        print(f"usv-base: warning: {security.summary()}", file=sys.stderr)
    for warning in security.warnings:
        print(f"usv-base: warning: keys: {warning}", file=sys.stderr)
    try:
        zcfg = ZenohConfig(
            mode=args.zenoh_mode, listen=args.zenoh_listen, connect=args.zenoh_connect,
            lease_s=args.lease_s, key_prefix=args.key_prefix,
        )  # fmt: skip
    except ValueError as exc:
        print(f"usv-base: zenoh: {exc}", file=sys.stderr)
        return 2
    rig: SharedClock | None = None
    clock: FleetClock = UtcClock()
    if args.clock:
        try:
            rig = SharedClock(args.clock)
        except (OSError, ValueError) as exc:
            print(f"usv-base: --clock {args.clock}: cannot read the rig's clock ({exc})",
                  file=sys.stderr)  # fmt: skip
            return 2
        clock = rig
    speed = args.speed if args.speed is not None else (rig.speed_factor() if rig else 1.0)
    transport = transport_for(security, fleet.fleet_id, fleet.mission_master)
    try:
        link = ZenohBaseLink(
            zcfg, fleet.fleet_id, wall_time_scale=speed if speed > 0 else 1.0, security=transport
        )
    except ValueError as exc:  # a plain endpoint on a secure fleet: refused, as a boat does
        if rig is not None:
            rig.close()
        print(f"usv-base: zenoh: {str(exc).removeprefix('zenoh: ')}", file=sys.stderr)
        return 2
    try:
        try:
            link.open()
        except Exception as exc:  # zenoh's own error type: an endpoint it cannot listen on
            print(f"usv-base: zenoh: {exc}", file=sys.stderr)
            return 1
        print(_describe(fleet, link, zcfg, transport), flush=True)
        station = BaseStation(fleet, link, clock, base_id, args.tiles, security)
        asyncio.run(_run(station, args.listen, quiet=not args.verbose))
    except OSError as exc:  # the address is taken, or Zenoh cannot listen
        print(f"usv-base: {exc}", file=sys.stderr)
        return 1
    finally:
        link.close()
        if rig is not None:
            rig.close()
    return 0


async def _run(station: BaseStation, listen: tuple[str, int], quiet: bool) -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    await serve(station, listen[0], listen[1], stop, quiet=quiet)


if __name__ == "__main__":
    sys.exit(main())
