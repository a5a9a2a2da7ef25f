"""The base station with its sockets (docs/base-station.md): the aiohttp application in process
on a real Zenoh session, a second Zenoh peer on loopback standing in for the boats (their real
state samples, events and answers), and `usv-base` itself as a process on the rig's clock."""

from __future__ import annotations

import asyncio
import json
import math
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from collections.abc import AsyncIterator, Awaitable, Callable, Iterator
from contextlib import asynccontextmanager, suppress
from pathlib import Path
from typing import Any

import pytest
import zenoh
from aiohttp import test_utils

from base.fleet_file import load_fleet
from base.fleet_view import BaseFleet
from base.server import BaseStation, UtcClock, make_app
from base.zenoh_link import ZenohBaseLink
from onboard.core.fleet_mission import (
    FleetCommand,
    FleetEvent,
    FleetMission,
    MissionAck,
    decode_command,
    decode_mission,
    encode_ack,
    encode_event,
)
from onboard.core.peer_codec import PeerSample, StatusFlags, encode
from onboard.io.clock import SharedClockWriter
from onboard.io.peers import ZenohConfig

pytestmark = pytest.mark.process

ROOT = Path(__file__).resolve().parents[1]
FLEET_FILE = ROOT / "config" / "fleets" / "paper-formation.yaml"
DOGLEG = [[-707.1, 707.1], [1734.2, -1734.2], [5598.0, -698.9]]
GOOD = {"frame": "local", "waypoints": DOGLEG, "speed_mps": 4.0, "kind": "legs",
        "turn_radius_m": 400.0}  # fmt: skip
BAD = {**GOOD, "turn_radius_m": 40.0}  # the outer slots' 113 m offsets need >= 141 m corners


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


class Boats:
    """A Zenoh peer speaking for usv1 and usv2: state samples, events, answers; it records the
    base's missions and commands as they arrive."""

    def __init__(self, fleet: BaseFleet, connect: str) -> None:
        self.fleet = fleet
        cfg = zenoh.Config()
        cfg.insert_json5("connect/endpoints", json.dumps([connect]))
        cfg.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(cfg)
        self.missions: list[bytes] = []
        self.commands: list[bytes] = []
        self.seq = 0
        prefix = f"usv/{fleet.fleet_id}"
        self.prefix = prefix
        self._subs = [
            self.session.declare_subscriber(
                f"{prefix}/mission", lambda s: self.missions.append(s.payload.to_bytes())
            ),
            self.session.declare_subscriber(
                f"{prefix}/command", lambda s: self.commands.append(s.payload.to_bytes())
            ),
        ]

    def states(self) -> None:
        self.seq += 1
        now = time.time()
        for k, boat in enumerate(("usv1", "usv2")):
            lat, lon = self.fleet.frame.to_geodetic(100.0 * k, -100.0 * k)
            sample = PeerSample(
                self.fleet.fleet_id, boat, 11 + k, self.seq, now, 200.0 + k, 5.0, lat, lon,
                math.radians(315.0), 5.1, int(StatusFlags.ENGAGED),
            )  # fmt: skip
            self.session.put(f"{self.prefix}/{boat}/state", encode(sample))

    def event(self, boat: str, text: str) -> None:
        self.session.put(f"{self.prefix}/{boat}/event",
                         encode_event(FleetEvent(boat, time.time(), 5, text)))  # fmt: skip

    def answer(self, boat: str, ident: int, of: str = "mission") -> None:
        ack = MissionAck(self.fleet.fleet_id, boat, ident, True, "", of)  # type: ignore[arg-type]
        self.session.put(f"{self.prefix}/{boat}/mission-ack", encode_ack(ack))

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()  # type: ignore[no-untyped-call]
        self.session.close()  # type: ignore[no-untyped-call]


async def until(cond: Callable[[], Awaitable[bool]], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not await cond():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout_s} s waiting for {what}")
        await asyncio.sleep(0.05)


@asynccontextmanager
async def running() -> AsyncIterator[tuple[test_utils.TestClient[Any, Any], Boats]]:
    """usv-base's application on a real Zenoh session, the boats' peer publishing at 20 Hz."""
    fleet = load_fleet(FLEET_FILE)
    port = free_port()
    link = ZenohBaseLink(ZenohConfig(listen=(endpoint(port),)), fleet.fleet_id)
    link.open()
    boats: Boats | None = None
    try:
        boats = Boats(fleet, endpoint(port))
        app = make_app(BaseStation(fleet, link, UtcClock(), "base"))

        async def publish(boats: Boats) -> None:
            while True:
                boats.states()
                await asyncio.sleep(0.05)

        task = asyncio.create_task(publish(boats))
        try:
            async with test_utils.TestClient(test_utils.TestServer(app)) as client:
                yield client, boats
        finally:
            task.cancel()
    finally:
        if boats is not None:
            boats.close()
        link.close()  # on every exit path: a session with callbacks left open hangs exit


async def state(client: test_utils.TestClient[Any, Any]) -> dict[str, Any]:
    resp = await client.get("/api/state")
    assert resp.status == 200
    got: dict[str, Any] = await resp.json()
    return got


def test_the_page_api_and_websocket_show_the_boats_and_their_events() -> None:
    async def main() -> None:
        async with running() as (client, boats):

            async def both_fresh() -> bool:
                rows = {b["id"]: b for b in (await state(client))["boats"]}
                return all(
                    rows[b]["has_sample"] and rows[b]["age_s"] < 2.0 for b in ("usv1", "usv2")
                )

            await until(both_fresh, 15.0, "both boats' samples")
            snap = await state(client)
            rows = {b["id"]: b for b in snap["boats"]}
            assert rows["usv2"]["x_m"] == pytest.approx(100.0, abs=0.01)
            assert rows["usv2"]["heading_deg"] == pytest.approx(315.0, abs=0.1)
            assert rows["usv3"]["has_sample"] is False
            boats.event("usv1", "USV fleet: usv3 lost")

            async def logged() -> bool:
                return any(
                    e["text"] == "USV fleet: usv3 lost" for e in (await state(client))["events"]
                )

            await until(logged, 5.0, "the event in the log")
            resp = await client.get("/")
            page = await resp.text()
            assert resp.status == 200 and 'id="mission-form"' in page and "/static/app.js" in page
            for asset in ("app.js", "style.css"):
                assert (await client.get(f"/static/{asset}")).status == 200
            async with client.ws_connect("/ws") as ws:
                first = await ws.receive_json(timeout=5.0)
                second = await ws.receive_json(timeout=5.0)
            assert "geometry" in first and "geometry" not in second  # unchanged: not resent
            assert [e["text"] for e in first["events"]][-1] == "USV fleet: usv3 lost"
            assert second["events"] == []  # already sent
            assert 0.0 < second["t_fleet_s"] - first["t_fleet_s"] < 1.0

    asyncio.run(main())


def test_missions_and_commands_reach_the_boats_and_bad_ones_do_not() -> None:
    async def main() -> None:
        async with running() as (client, boats):
            resp = await client.post("/api/mission", json=GOOD)
            reply = await resp.json()
            assert resp.status == 200 and reply["accepted"] is True, reply
            mid = reply["mission_id"]

            async def heard(ident: int) -> bool:
                docs = [decode_mission(p) for p in list(boats.missions)]
                return any(isinstance(d, FleetMission) and d.mission_id == ident for d in docs)

            await until(lambda: heard(mid), 10.0, "the mission document")
            doc = decode_mission(boats.missions[0])
            assert isinstance(doc, FleetMission) and doc.origin == "base"
            assert doc.valid_from_fleet_s == reply["valid_from"] and doc.speed_mps == 4.0
            # A bad one: 400 with the boats' reason, and not published.
            resp = await client.post("/api/mission", json=BAD)
            bad = await resp.json()
            assert resp.status == 400 and bad["accepted"] is False
            assert bad["reason"] == (
                "fleet mission: usv1: lateral offset +113.1 m exceeds 0.8 x the path's minimum "
                "radius 40.0 m"
            )
            # One more good one: the same publisher's documents arrive in order, so once it is
            # here the bad one would have been too.
            resp = await client.post("/api/mission", json={**GOOD, "speed_mps": 3.0})
            later = (await resp.json())["mission_id"]
            await until(lambda: heard(later), 10.0, "the second mission document")
            docs = [decode_mission(p) for p in boats.missions]
            assert all(isinstance(d, FleetMission) and d.turn_radius_m == 400.0 for d in docs)
            # An answer, with its delay from the sending.
            boats.answer("usv1", later)

            async def answered() -> bool:
                acks = (await state(client))["acks"]
                return "usv1" in acks.get(f"mission {later}", {}).get("answers", {})

            await until(answered, 5.0, "usv1's answer")
            delay = (await state(client))["acks"][f"mission {later}"]["answers"]["usv1"]["delay_s"]
            assert 0.0 <= delay < 2.0
            # A command.
            resp = await client.post("/api/command", json={"command": "pause"})
            cmd = await resp.json()
            assert resp.status == 200 and cmd["command"] == "pause"

            async def commanded() -> bool:
                return any(
                    isinstance(c := decode_command(p), FleetCommand)
                    and c.command_id == cmd["command_id"]
                    for p in list(boats.commands)
                )

            await until(commanded, 10.0, "the command")
            c = decode_command(boats.commands[-1])
            assert isinstance(c, FleetCommand) and (c.origin, c.command) == ("base", "pause")
            assert (await client.post("/api/command", json={"command": "x"})).status == 400
            assert (await client.post("/api/mission", data=b"{")).status == 400

    asyncio.run(main())


@pytest.fixture
def rig_clock(tmp_path: Path) -> Iterator[tuple[Path, SharedClockWriter]]:
    path = tmp_path / "clock"
    writer = SharedClockWriter(path, 4.0)
    writer.publish(123.25)
    yield path, writer
    writer.close()


def test_usv_base_runs_on_the_rig_clock_and_stops_cleanly(
    rig_clock: tuple[Path, SharedClockWriter], tmp_path: Path
) -> None:
    from onboard.app.keys import add_node, init_fleet

    clock_path, _ = rig_clock
    # The shipped fleet file is secure: the base gets keys of its own (docs/security.md) and
    # listens on TLS, as a boat of that fleet must.
    init_fleet(tmp_path / "keys", "paper5")
    base_keys = add_node(tmp_path / "keys", "base", "base")
    argv = [
        sys.executable, "-m", "base.cli", "--fleet", str(FLEET_FILE), "--listen", "127.0.0.1:0",
        "--zenoh-listen", f"tls/127.0.0.1:{free_port()}", "--clock", str(clock_path),
        "--keys", str(base_keys),
    ]  # fmt: skip
    proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)  # fmt: skip
    lines: queue.Queue[str] = queue.Queue()

    def read() -> None:
        for line in proc.stdout or ():
            lines.put(line)

    threading.Thread(target=read, daemon=True).start()
    try:
        out: list[str] = []
        deadline = time.monotonic() + 30.0
        while not any("page at http://" in x for x in out):
            assert proc.poll() is None, "".join(out)
            assert time.monotonic() < deadline, "".join(out)
            with suppress(queue.Empty):
                out.append(lines.get(timeout=0.5))
        text = "".join(out)
        # The rig's speed factor (4) scales the lease to its 0.5 s floor; the fleet file names
        # no base_station, which it says.
        assert "lease 0.5 s wall" in text and "base_station names none" in text
        assert "mutual TLS, fleet CA sha256 " in text, text
        url = text.split("page at ")[1].split()[0]
        with urllib.request.urlopen(f"{url}api/state", timeout=5.0) as resp:
            snap = json.loads(resp.read())
        assert snap["t_fleet_s"] == 123.25 and snap["fleet"]["id"] == "paper5"
        req = urllib.request.Request(f"{url}api/command", data=b'{"command": "resume"}',
                                     headers={"Content-Type": "application/json"})  # fmt: skip
        with urllib.request.urlopen(req, timeout=5.0) as resp:
            assert json.loads(resp.read())["command_id"] == 123
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=15.0) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
