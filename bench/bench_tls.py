"""Benchmark: what mutual TLS costs the fleet link (issue #18), against plain TCP in the same run.

Prints, as a table, for plain TCP (the fleet file's `insecure: true`) and for the secure fleet
(mutual TLS with access control and size caps, every sample signed and verified):

- the age of neighbours' data at the moment the law uses it (median, p99 over every boat and
  tick, fleet time), from each usv-onboard's exit summary as bench/bench_fleet.py measures it:
  three boats of `paper-formation` on the rig at real time (fleet ms = wall ms);
- the one-way latency of a state put between two processes on loopback (half the median round
  trip of 20 Hz puts echoed back), the transport alone.

Target on this 2-core machine: TLS adds at most 2 ms to the peer-data age median. The secure
run also signs and verifies each sample, so its difference bounds what TLS alone adds. Usage:
`python -m bench.bench_tls [--duration-s S] [--json PATH]`.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from bench.bench_fleet import _fleet_summaries
from bench.table import Row, report
from hil.rig import run_variant
from hil.scenario import formation_chain, resolve_mapping

ROOT = Path(__file__).resolve().parents[1]
FORMATION = ROOT / "config" / "scenarios" / "paper-formation.yaml"
THREE = ("usv2", "usv3", "usv4")
ECHO_COUNT = 400

# The echo: a session on the given endpoint (argv[1], JSON: listen, tls files or null), which
# puts back on `.../echo` every payload it gets on `.../ping`, until it gets b"stop".
ECHO = r"""
import json, sys, threading
import zenoh
from onboard.io.peers import build_zenoh_config
from onboard.io.zenoh_config import FleetAccess, TlsFiles, TransportSecurity, ZenohConfig
a = json.loads(sys.argv[1])
sec = None
if a["tls"] is not None:
    sec = TransportSecurity(TlsFiles(**a["tls"]), FleetAccess("b", ("n1", "n2")))
session = zenoh.open(build_zenoh_config(ZenohConfig(listen=(a["listen"],)), 1.0, sec))
done = threading.Event()
def on(sample):
    data = sample.payload.to_bytes()
    if data == b"stop":
        done.set()
    else:
        session.put("usv/b/n2/echo", data)
sub = session.declare_subscriber("usv/b/n1/ping", on)
print("ready", flush=True)
done.wait(120)
sub.undeclare()
session.close()
"""


def formation_run(work: Path, variant: str, duration_s: float) -> dict[str, Any]:
    """Three boats of paper-formation (`variant`'s security), at real time; the age figures."""
    doc = formation_chain(FORMATION, variant, THREE, duration_s)
    doc["hil"]["speed_factor"] = 1.0
    doc["hil"]["rogue_rate_hz"] = 0.0  # the link's own cost, no attacker
    r = resolve_mapping(FORMATION, variant, doc)
    out = work / variant
    run_variant(r, out, progress=print)
    summaries = _fleet_summaries(out)
    medians = [s["peer_age_ms_median"] for s in summaries.values() if "peer_age_ms_median" in s]
    p99s = [s["peer_age_ms_p99"] for s in summaries.values() if "peer_age_ms_p99" in s]
    return {
        "age_median": statistics.median(medians) if medians else None,
        "age_p99": max(p99s) if p99s else None,
    }


def echo_latency_ms(work: Path, secure: bool) -> float:
    """Half the median round trip of ECHO_COUNT puts at 20 Hz through a child's echo."""
    import socket

    import zenoh

    from onboard.app.keys import add_node, init_fleet, node_dir
    from onboard.io.peers import build_zenoh_config
    from onboard.io.zenoh_config import FleetAccess, TlsFiles, TransportSecurity, ZenohConfig

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proto = "tls" if secure else "tcp"
    tls: dict[str, dict[str, str] | None] = {"n1": None, "n2": None}
    if secure:
        keys = work / "echo-keys"
        if not keys.exists():
            init_fleet(keys, "b")
            for n in ("n1", "n2"):
                add_node(keys, n, "boat", ips=("127.0.0.1",))
        for n in ("n1", "n2"):
            d = node_dir(keys, n)
            tls[n] = {"ca_cert": str(d / "ca.crt"), "cert": str(d / "tls.crt"),
                      "key": str(d / "tls.key")}  # fmt: skip
    args = {"listen": f"{proto}/127.0.0.1:{port}", "tls": tls["n2"]}
    child = subprocess.Popen(
        [sys.executable, "-c", ECHO, json.dumps(args)], cwd=ROOT, stdout=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    assert child.stdout is not None
    assert child.stdout.readline().strip() == "ready"
    own = tls["n1"]
    sec = (
        None if own is None else TransportSecurity(TlsFiles(**own), FleetAccess("b", ("n1", "n2")))
    )
    cfg = ZenohConfig(connect=(f"{proto}/127.0.0.1:{port}",))
    session = zenoh.open(build_zenoh_config(cfg, 1.0, sec))
    sent: dict[int, float] = {}
    rtts: list[float] = []

    def on_echo(sample: zenoh.Sample) -> None:
        k = int.from_bytes(sample.payload.to_bytes()[:4], "little")
        if k in sent:
            rtts.append(time.perf_counter() - sent.pop(k))

    sub = session.declare_subscriber("usv/b/n2/echo", on_echo)
    try:
        deadline = time.monotonic() + 10.0
        while not session.info.peers_zid() and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(0.5)  # the subscriptions' declarations cross before the first ping
        for k in range(ECHO_COUNT):
            sent[k] = time.perf_counter()
            session.put("usv/b/n1/ping", k.to_bytes(4, "little") + bytes(150), express=True)
            time.sleep(0.05)
        time.sleep(0.2)
        session.put("usv/b/n1/ping", b"stop")
    finally:
        sub.undeclare()  # type: ignore[no-untyped-call]
        session.close()  # type: ignore[no-untyped-call]
        child.wait(timeout=30)
    if len(rtts) < ECHO_COUNT // 2:
        raise RuntimeError(f"echo: {len(rtts)} of {ECHO_COUNT} came back")
    return 1e3 * statistics.median(rtts) / 2.0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration-s", type=float, default=60.0, help="each rig run, real time")
    parser.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    args = parser.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="usv-bench-tls-"))
    plain = formation_run(work, "insecure-spoof", args.duration_s)
    tls = formation_run(work, "secure-rogue", args.duration_s)
    echo_plain = echo_latency_ms(work, secure=False)
    echo_tls = echo_latency_ms(work, secure=True)
    added = (
        tls["age_median"] - plain["age_median"]
        if tls["age_median"] is not None and plain["age_median"] is not None
        else None
    )
    rows: list[Row] = [
        ("peer-data age at use, median, plain TCP [ms]", plain["age_median"], None),
        ("peer-data age at use, median, TLS + signatures [ms]", tls["age_median"], None),
        ("  added by TLS + signatures [ms]", added, ("<=", 2.0)),
        ("peer-data age at use, p99, plain TCP [ms]", plain["age_p99"], None),
        ("peer-data age at use, p99, TLS + signatures [ms]", tls["age_p99"], None),
        ("one-way put latency, median, plain TCP [ms]", echo_plain, None),
        ("one-way put latency, median, TLS [ms]", echo_tls, None),
    ]
    return report("bench_tls", rows, args.json)


if __name__ == "__main__":
    sys.exit(main())
