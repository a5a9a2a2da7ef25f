"""`usv-hil rig`: the real processes on the bench: one emulator, one `usv-onboard` per boat.

The rig writes a ship file per boat (the boat's pty, the rig clock, the scenario's controller
settings; for a fleet, a shared fleet file and Zenoh on loopback), starts `usv-hil serve` and
then each `usv-onboard` as separate processes, injects the process faults the scenario names
(SIGKILL, SIGSTOP/SIGCONT, restart) at simulated times, and stops everything cleanly: children
get SIGTERM, then SIGKILL after a grace period, and die with the rig if the rig itself dies
(PR_SET_PDEATHSIG). `usv-onboard` gets nothing from the simulator but MAVLink bytes and the
clock; metrics come only from the emulator's truth records.

This module runs a variant from start to metrics; what it runs with lives beside it: the child
processes and process faults in :mod:`hil.procs`, the files each process gets in
:mod:`hil.shipfiles`, the scoring from the truth records in :mod:`hil.scoring`.

A variant with `hil.trial` runs its boat's `usv-onboard trial` instead of the service
(docs/sea-trials.md): the run ends when the trial process exits, the metrics say how the trial
ended instead of scoring a path, and `plant.json` beside the records holds the true plant
parameters the records can be identified against.
"""

from __future__ import annotations

import json
import math
import re
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from hil.base_rig import BaseRun, switch_times
from hil.procs import Child, apply_process_fault, wait_for
from hil.scenario import ResolvedScenario, resolve
from hil.scoring import load_truth, score_truth, trace_from_truth, xi_from_truth
from hil.serve import parse_gcs, with_speed
from hil.shipfiles import (
    check_rig_scenario,
    fleet_file_for,
    fleet_id_of,
    fleet_sections_for,
    free_tcp_ports,
    is_fleet,
    make_fleet_keys,
    ship_file_for,
    write_resolved_scenario,
)
from onboard.app.config import with_thruster_limits
from onboard.app.keys import node_dir
from onboard.core.peer_table import NOT_REJECTIONS
from onboard.core.schema import ConfigError, to_plain
from onboard.io.clock import SharedClock
from onboard.io.records import list_runs, read_rows

# run_variant and rig_main are the rig's own; the rest is re-exported for the callers that
# import the rig's helpers from here (process handling, ship files and scoring live in
# hil.procs, hil.shipfiles and hil.scoring).
__all__ = [
    "fleet_counters_of",
    "hil_defaults_warning",
    "load_truth",
    "rig_main",
    "run_variant",
    "ship_file_for",
    "trace_from_truth",
    "xi_from_truth",
]

Progress = Callable[[str], None]


def write_run_files(
    r: ResolvedScenario, out_dir: Path, link_dir: Path, clock_path: Path
) -> tuple[dict[str, Path], dict[str, dict[str, Any]]]:
    """The fleet file (for a fleet) and one ship file per boat, each loaded and validated before
    anything starts (errors name the ship file); returns the ship files and each fleet boat's
    `fleet:` section."""
    from onboard.app.config import load_ship

    # Absolute: a ship file resolves the paths in it relative to itself, not to our cwd.
    out_dir = out_dir.resolve()
    check_rig_scenario(r)
    cfg = r.config
    fleet_sections: dict[str, dict[str, Any]] = {}
    if is_fleet(cfg):
        # Every boat of a fleet is on Zenoh: a formation's for the speed law, and every fleet's
        # for the separation layer (docs/fleet.md).
        fleet_path = out_dir / "fleet.yaml"
        fleet_path.write_text(yaml.safe_dump(fleet_file_for(r), sort_keys=False))
        # A secure fleet's keys, made for this run (docs/transport-security.md).
        keys = make_fleet_keys(r, out_dir) if cfg.hil.security == "secure" else None
        ports = free_tcp_ports(len(cfg.boats))
        fleet_sections = fleet_sections_for(r, fleet_path, ports, keys)
    ships = {}
    records = out_dir / "records"
    for boat in cfg.boats:
        ship = ship_file_for(r, boat, link_dir, clock_path, records, fleet_sections.get(boat))
        ship_path = out_dir / f"ship_{boat}.yaml"
        ship_path.write_text(yaml.safe_dump(ship, sort_keys=False))
        ships[boat] = ship_path
    for ship_path in ships.values():
        load_ship(ship_path)
    return ships, fleet_sections


def run_variant(
    r: ResolvedScenario,
    out_dir: Path,
    progress: Progress | None = print,
    gcs: str | None = None,
) -> dict[str, Any]:
    """Run one variant with real processes; returns its metrics.json entry. ``gcs``
    (`udpout:HOST:PORT`) gives each boat's flight controller a ground-station link."""
    cfg = r.config
    # Absolute: a ship file resolves the paths in it relative to itself, not to our cwd.
    out_dir = out_dir.resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    # Short paths: a pty symlink path must stay well below the socket/termios limits.
    work = Path(tempfile.mkdtemp(prefix="usv-rig-"))
    link_dir = work / "links"
    link_dir.mkdir()
    clock_path = work / "clock"
    boats = list(cfg.boats)
    fleet = is_fleet(cfg)
    ships, fleet_sections = write_run_files(r, out_dir, link_dir, clock_path)
    endpoints = [
        ep for b in boats if b in fleet_sections for ep in fleet_sections[b]["zenoh"]["listen"]
    ]
    serve = Child(
        "serve",
        [sys.executable, "-m", "hil.cli", "serve", str(write_resolved_scenario(r, out_dir)),
         "--variant", r.variant, "--out", str(out_dir), "--link-dir", str(link_dir),
         "--clock", str(clock_path), "--speed", str(cfg.hil.speed_factor),
         "--wait-onboard-s", "60", *(["--gcs", gcs] if gcs is not None else [])],
        out_dir / "serve.log",
    )  # fmt: skip
    trial = cfg.hil.trial
    mode = [] if trial is None else ["trial"]  # `usv-onboard trial --config FILE ...`
    extra = [] if trial is None else trial.argv()
    onboards = {
        b: Child(
            b,
            [sys.executable, "-m", "onboard.app.cli", *mode, "--config", str(p), *extra],
            out_dir / f"onboard_{b}.log",
        )
        for b, p in ships.items()
    }
    if trial is not None:
        write_plant_json(r, out_dir)
    key_prefix = fleet_sections[boats[0]]["zenoh"].get("key_prefix", "usv") if fleet else "usv"
    rogue_argv = [
        sys.executable, "-m", "hil.rogue", "--fleet", fleet_id_of(r), "--boats", ",".join(boats),
        "--connect", ",".join(endpoints), "--rate-hz", str(cfg.hil.rogue_rate_hz),
        "--duration-s", "86400", "--seed", str(cfg.hil.seed), "--key-prefix", str(key_prefix),
        *rogue_identity_argv(r, out_dir),
    ]  # fmt: skip
    with_rogue = cfg.hil.rogue_rate_hz > 0.0 and fleet
    rogue = Child("rogue", rogue_argv, out_dir / "rogue.log") if with_rogue else None
    base = None
    if cfg.base is not None:
        # Dialling the boats' listeners: TLS endpoints on a secure fleet, as the boats' own.
        # On a secure fleet its own node directory (make_fleet_keys), as each boat's
        # fleet.keys_dir: the fleet file's security section names no keys_dir on the rig.
        base_keys = (
            node_dir(out_dir / "keys", cfg.base.id) if cfg.hil.security == "secure" else None
        )
        base = BaseRun(cfg.base, out_dir / "fleet.yaml", out_dir, clock_path, endpoints,
                       cfg.hil.speed_factor, free_tcp_ports(1)[0], base_keys)  # fmt: skip
    wall0 = time.monotonic()
    # The records' run directories are named by this clock (UTC, to the second).
    started_utc = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    events: list[dict[str, Any]] = []
    try:
        serve.start()
        wait_for(
            lambda: clock_path.exists() and all((link_dir / f"{b}.pty").exists() for b in ships),
            60.0,
            "the emulator's links and clock",
        )
        clock = SharedClock(clock_path)
        for child in onboards.values():
            child.start()
        if rogue is not None:
            rogue.start()
        if base is not None:
            base.start()
            if progress:
                progress(f"  base station: {base.url}")
        faults = sorted(cfg.hil.process_faults, key=lambda f: f.at_s)
        next_report = 0.0
        last_cpu_sample = time.monotonic()
        while serve.alive():
            now = clock.now_s()
            while faults and now >= faults[0].at_s:
                f = faults.pop(0)
                apply_process_fault(f.action, onboards[f.boat])
                events.append({"t_s": now, "boat": f.boat, "action": f.action})
                if progress:
                    progress(f"  t={now:6.1f} s  {f.action} {f.boat}")
            if base is not None:
                base.poll(now)
            if progress and now >= next_report:
                progress(f"  [{r.variant}] t={now:6.1f} s / {cfg.duration_s:.0f} s")
                next_report += 50.0
            if trial is not None and all(c.exit_code() is not None for c in onboards.values()):
                break  # the trial is over (its outcome is in its record, scored below)
            for b, child in onboards.items():
                code = child.exit_code()
                faulted = any(e["boat"] == b for e in events)
                if code not in (None, 0) and not faulted and trial is None:
                    raise RuntimeError(
                        f"rig: usv-onboard for {b} exited with {code}; see {child.log_path}"
                    )
            if time.monotonic() - last_cpu_sample >= 1.0:
                for child in (serve, *onboards.values(), *([rogue] if rogue else [])):
                    child.sample_cpu()
                last_cpu_sample = time.monotonic()
            time.sleep(0.02)
        clock.close()
        base_state = base.state() if base is not None else None
    finally:
        if base is not None:
            base.stop()
        codes = {b: c.stop() for b, c in onboards.items()}
        if rogue is not None:
            codes["rogue"] = rogue.stop()
        serve_code = serve.stop()
        shutil.rmtree(work, ignore_errors=True)
    wall = time.monotonic() - wall0
    if serve_code != 0:
        raise RuntimeError(f"rig: usv-hil serve exited with {serve_code}; see {serve.log_path}")
    serve_stats = (
        json.loads((out_dir / "serve.json").read_text())
        if (out_dir / "serve.json").exists()
        else {}
    )
    if trial is not None:
        sim_s = float(serve_stats.get("sim_time_s", cfg.duration_s))
        return {
            "sim_time_s": sim_s,
            "wall_time_s": wall,
            "real_time_factor": sim_s / wall if wall > 0 else math.inf,
            "started_utc": started_utc,
            "config": to_plain(cfg) | {"plant_params": to_plain(r.plant)},
            "boats": {b: trial_outcome(out_dir, b, started_utc, codes.get(b)) for b in boats},
            "exit_codes": {"serve": serve_code, **codes},
            "events": events,
            "serve": serve_stats,
            "cpu_s": {c.name: round(c.cpu_s, 3) for c in (serve, *onboards.values())},
        }
    scores = score_truth(r, out_dir, events)
    if fleet:
        for b, child in onboards.items():
            scores.boats[b].update(link_security_counts(child.log_path))
        if cfg.formation is not None and rogue is not None:
            law = law_input_errors(r, out_dir, boats)
            for b in boats:
                scores.boats[b]["law_input_error_max_m"] = law.get(b)
    rogue_summary = rogue_summary_of(out_dir / "rogue.log") if rogue is not None else None
    drop = cfg.hil.peer_drop
    if drop is not None:
        for b, child in onboards.items():
            if b != drop.boat:
                counts = fleet_counters_of(child.log_path)
                scores.boats[b]["injected_drops"] = int(counts.get("link_injected-drop", 0))
    base_metrics = _base_metrics(base, base_state, out_dir, boats) if base is not None else None
    if base_metrics is not None:
        for b in boats:  # when each boat switched to each fleet mission (by mission id)
            scores.boats[b]["switch_fleet_time_s"] = base_metrics["switch_fleet_time_s"][b]
    return {
        "sim_time_s": cfg.duration_s,
        "wall_time_s": wall,
        "real_time_factor": cfg.duration_s / wall if wall > 0 else math.inf,
        "started_utc": started_utc,
        "config": to_plain(cfg) | {"plant_params": to_plain(r.plant)},
        "boats": scores.boats,
        **({"formation": scores.formation} if scores.formation is not None else {}),
        **({"base": base_metrics} if base_metrics is not None else {}),
        **({"rogue": rogue_summary} if rogue_summary is not None else {}),
        "exit_codes": {"serve": serve_code, **codes},
        "events": events,
        "serve": serve_stats,
        # CPU seconds per process over the run (sampled once a wall second), for bench/.
        "cpu_s": {
            c.name: round(c.cpu_s, 3)
            for c in (serve, *onboards.values(), *([rogue] if rogue else []))
        },
    }


# The true plant's parameters a trial's records are identified against (plant.json): the linear
# model's, the actuator lag the rig simulated (hil.thrust_lag_s, which replaces the plant's own)
# and the quadratic surge drag.
PLANT_JSON_KEYS = (
    "m11", "m22", "m23", "m33", "d11", "d22", "d23", "d32", "d33", "b11", "b22", "b32",
    "thrust_lag_s", "x_uu",
)  # fmt: skip


def write_plant_json(r: ResolvedScenario, out_dir: Path) -> Path:
    """plant.json in the variant's directory: what the water really did (docs/sea-trials.md)."""
    plant = to_plain(r.plant) | {"thrust_lag_s": r.config.hil.thrust_lag_s}
    doc = {k: float(plant[k]) for k in PLANT_JSON_KEYS}
    path = out_dir / "plant.json"
    path.write_text(json.dumps(doc, indent=2) + "\n")
    return path


def trial_record_dir(out_dir: Path, boat: str, started_utc: str) -> Path | None:
    """The run directory a boat's trial recorded into during this variant (the newest of the
    boat's runs under DIR/VARIANT/records with a trial.json, named no earlier than the
    variant's start)."""
    found = None
    for run in list_runs(out_dir / "records"):
        name = run.name
        if not name.startswith(f"{boat}-") or not (run / "trial.json").exists():
            continue
        stamp = name[len(boat) + 1 :].split("-", 1)[0]
        if stamp >= started_utc:
            found = run
    return found


def trial_outcome(
    out_dir: Path, boat: str, started_utc: str, exit_code: int | None
) -> dict[str, Any]:
    """What a trial variant reports for its boat instead of path metrics: how the trial ended
    (its trial.json), its record, its phases and whether its last command was neutral."""
    run = trial_record_dir(out_dir, boat, started_utc)
    if run is None:
        return {"trial_completed": False, "trial_end_reason": "no trial record",
                "trial_exit_code": exit_code}  # fmt: skip
    doc = json.loads((run / "trial.json").read_text())
    header, rows = read_rows(run / "trial.csv") if (run / "trial.csv").exists() else ([], [])
    col = {name: i for i, name in enumerate(header)}
    phases: list[str] = []
    for row in rows:
        if row[col["phase"]] not in phases:
            phases.append(row[col["phase"]])
    last = rows[-1] if rows else None
    neutral = last is not None and all(
        last[col[c]] in ("", "0.0000", "-0.0000") for c in ("throttle", "steering")
    )
    running = [float(row[col["t_s"]]) for row in rows if row[col["phase"]] not in _NOT_RUNNING]
    truth_path = out_dir / f"truth_{boat}.csv"
    truth = load_truth(truth_path) if truth_path.exists() else {}
    # What the flight controller's mixer received last, from the emulator's truth.
    fc_neutral = bool(truth) and truth["throttle"][-1] == 0.0 and truth["steering"][-1] == 0.0
    return {
        "trial": doc.get("manoeuvre"),
        "trial_completed": bool(doc.get("completed")),
        "trial_end_reason": doc.get("end_reason"),
        "trial_exit_code": exit_code,
        "trial_record": str(run),
        "trial_rows": len(rows),
        "trial_phases": phases,
        "trial_time_s": (running[-1] - running[0]) if running else 0.0,
        "trial_neutral_at_end": neutral,
        "fc_neutral_at_end": fc_neutral,
    }


# Phase names of trial rows before the trial starts and after it ends.
_NOT_RUNNING = ("wait", "done", "aborted", "refused")


def _base_metrics(base: BaseRun, state: Any, out_dir: Path, boats: list[str]) -> dict[str, Any]:
    """The base station's part of metrics.json: each action with the base's answer, each
    boat's answer to it as the base heard it, and when each boat switched to each mission."""
    final = state.get("acks", {}) if isinstance(state, dict) else {}
    for entry in base.actions:  # an action too close to the end for its window: the last view
        if entry["acks"] is None:
            entry["acks"] = final.get(entry["key"], {}).get("answers", {})
    return {
        "actions": base.actions,
        # Per action label: each boat's answer (accepted, reason, delay_s) as the base heard it.
        "acks": {entry["label"]: entry["acks"] for entry in base.actions},
        "process_events": base.events,
        "switch_fleet_time_s": {b: switch_times(out_dir / f"statustext_{b}.log") for b in boats},
    }


def rogue_identity_argv(r: ResolvedScenario, out_dir: Path) -> list[str]:
    """The rogue's kinds and, on a secure fleet, the identities `make_fleet_keys` made for it
    (the fleet CA and keyring are public; the insider's TLS files; a self-signed identity)."""
    hil = r.config.hil
    argv: list[str] = []
    if hil.rogue_kinds:
        argv += ["--kinds", ",".join(hil.rogue_kinds)]
    if hil.rogue_spoof:
        argv += ["--spoof-boats", ",".join(hil.rogue_spoof)]
    if hil.security != "secure":
        return argv
    keys = out_dir / "keys"
    argv += ["--fleet-ca", str(keys / "ca.crt"), "--keyring", str(keys / "keyring.yaml"),
             "--stranger", str(out_dir / "rogue" / "self-signed"), "--plain-tcp"]  # fmt: skip
    if hil.rogue_insider is not None:
        argv += ["--insider", str(out_dir / "rogue" / f"insider-{hil.rogue_insider}"),
                 "--insider-id", hil.rogue_insider]  # fmt: skip
    return argv


def rogue_summary_of(log_path: Path) -> dict[str, Any] | None:
    """The rogue's exit summary (its last JSON line), or None if it left none."""
    if not log_path.exists():
        return None
    for line in reversed(log_path.read_text(errors="replace").splitlines()):
        if line.startswith("{"):
            try:
                doc = json.loads(line)
            except ValueError:
                continue
            if isinstance(doc, dict) and "sent" in doc:
                return doc
    return None


# Zenoh's TLS listener logs one warning per handshake it refuses: for the peer's certificate
# (its chain, name or dates), or because the peer does not speak TLS at all (plain TCP on a TLS
# port). The boat's side of a refused stranger (docs/transport-security.md).
_TLS_REFUSED = {
    "certificate": re.compile(r"WARN.*zenoh_link_tls.*certificate"),
    "not-tls": re.compile(r"WARN.*zenoh_link_tls.*corrupt message"),
}
_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def link_security_counts(log_path: Path) -> dict[str, Any]:
    """A boat's fleet-link security figures from its log: `peer_rejections` by reason (the exit
    summaries' `rejected_*`, summed over restarts; not the valid samples the table keeps out
    of the law, `NOT_REJECTIONS`), `links_up` (links to other nodes that came
    up), `tls_refused` (handshakes Zenoh's TLS listener refused, by why: the peer's
    `certificate`, or `not-tls`)."""
    counts = fleet_counters_of(log_path)
    rejections = {
        reason: int(v)
        for k, v in counts.items()
        if k.startswith("rejected_")
        and (reason := k.removeprefix("rejected_")) not in NOT_REJECTIONS
    }
    text = log_path.read_text(errors="replace") if log_path.exists() else ""
    plain = _ANSI.sub("", text)
    return {
        "peer_rejections": dict(sorted(rejections.items())),
        "links_up": int(counts.get("link_linked", 0)),
        "tls_refused": {
            why: sum(1 for line in plain.splitlines() if pattern.search(line))
            for why, pattern in _TLS_REFUSED.items()
        },
    }


def law_input_errors(r: ResolvedScenario, out_dir: Path, boats: list[str]) -> dict[str, float]:
    """What reached each boat's speed law, checked against the truth: the largest difference
    between the coordination error e it recorded (state.csv) and e from the true positions of
    the same neighbours, over the ticks where every graph neighbour was live. Estimation and
    transport delay keep it within a few metres; a neighbour's forged state shows as the lie's
    size (hil/rogue.py's spoof moves s 50 m)."""
    from onboard.core.formation import coordination_error_m

    assert r.config.formation is not None
    listens = r.config.formation.listens_to()
    truth_xi: dict[str, tuple[Any, Any]] = {}
    for b in boats:
        trace = trace_from_truth(r, load_truth(out_dir / f"truth_{b}.csv"), b)
        truth_xi[b] = (trace.t_s, xi_from_truth(r, b, trace))
    out: dict[str, float] = {}
    for b in boats:
        neighbours = sorted(listens[b])
        worst = 0.0
        for run in list_runs(out_dir / "records"):
            if not run.name.startswith(f"{b}-") or not (run / "state.csv").exists():
                continue
            header, rows = read_rows(run / "state.csv")
            col = {name: i for i, name in enumerate(header)}
            for row in rows:
                try:
                    live = int(row[col["neighbours_live"]])
                    e_rec = float(row[col["coordination_error_m"]])
                    t = float(row[col["t_s"]])
                except (ValueError, IndexError):
                    continue
                if live != len(neighbours) or not math.isfinite(e_rec):
                    continue
                xi = {j: float(np.interp(t, *truth_xi[j])) for j in (b, *neighbours)}
                e_true = coordination_error_m(xi[b], (xi[j] for j in neighbours))
                worst = max(worst, abs(e_rec - e_true))
        out[b] = worst
    return out


def fleet_counters_of(log_path: Path) -> dict[str, float]:
    """The fleet counters a `usv-onboard` logs at exit ("fleet counters {json}"), summed over
    its runs (a restarted process logs its own, counted from zero)."""
    total: dict[str, float] = {}
    if not log_path.exists():
        return total
    for line in log_path.read_text(errors="replace").splitlines():
        _, sep, tail = line.partition("fleet counters ")
        if not sep:
            continue
        try:
            counts = json.loads(tail)
        except ValueError:
            continue
        for key, value in counts.items():
            if isinstance(value, int | float) and not key.startswith("peer_age"):
                total[key] = total.get(key, 0.0) + float(value)
    return total


def hil_defaults_warning(r: ResolvedScenario) -> str | None:
    """One line saying which bench defaults a scenario without a `hil:` section runs on (None
    when it has one): `usv-hil sim` ignores them, so the rig's figures differ from sim's."""
    if "hil" in r.raw:
        return None
    cfg = r.config
    hil = cfg.hil
    limits = with_thruster_limits(cfg.autopilot, hil.thrusters).control.limits
    lag = cfg.autopilot.control.thrust_lag
    modelled = (
        f"the controller's thrust_lag models {lag.tau_c_s:g} s"
        if lag.enabled
        else "the controller does not model it"
    )
    return (
        f"usv-hil rig: warning: {r.source.name} has no hil: section, so the bench runs on its "
        f"defaults: {hil.thrusters.kind} thrusters, T_u in "
        f"[-{limits.max_reverse_surge_force_n:g}, {limits.max_surge_force_n:g}] N, "
        f"|T_r| <= {limits.max_yaw_moment_nm:g} N m (the controller's limits too); "
        f"thrust lag {hil.thrust_lag_s:g} s ({modelled}); default sensor noise, seed "
        f"{hil.seed}; {hil.speed_factor:g}x. Expect worse figures than usv-hil sim "
        f"(see docs/rig.md)"
    )


def rig_main(
    scenario: str,
    out: str,
    variant: str | None,
    speed: float | None = None,
    progress: Progress | None = print,
    plots: bool = True,
    gcs: str | None = None,
) -> int:
    try:
        if gcs is not None:
            host, port = parse_gcs(gcs)
        resolved = resolve(scenario, variant)
        if speed is not None:
            resolved = [with_speed(r, speed) for r in resolved]
        for r in resolved:
            check_rig_scenario(r)
    except ConfigError as exc:
        print(f"usv-hil: config error: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"usv-hil rig: --gcs: {exc}", file=sys.stderr)
        return 2
    if gcs is not None and progress:
        for i, b in enumerate(resolved[0].config.boats):
            progress(f"ground station: {b}'s flight controller sends to udp {host}:{port + i}")
    warning = next((w for r in resolved if (w := hil_defaults_warning(r)) is not None), None)
    if warning is not None:
        print(warning, file=sys.stderr, flush=True)
    out_dir = Path(out)
    runs: dict[str, Any] = {}
    for r in resolved:
        if progress:
            progress(
                f"{r.config.name} / {r.variant}: rig, {len(r.config.boats)} boat(s), "
                f"{r.config.duration_s:.0f} s"
            )
        runs[r.variant] = run_variant(r, out_dir / r.variant, progress, gcs)
        if progress:
            run = runs[r.variant]
            codes = run["exit_codes"]
            clean = "all 0" if not any(codes.values()) else json.dumps(codes)
            progress(
                f"  done: {run['sim_time_s']:.1f} s simulated in {run['wall_time_s']:.1f} s "
                f"({run['real_time_factor']:.1f}x), exit codes {clean}"
            )
    doc = {"scenario": resolved[0].config.name, "runs": runs}
    (out_dir / "metrics.json").write_text(json.dumps(doc, indent=2, default=str) + "\n")
    trials = [r for r in resolved if r.config.hil.trial is not None]
    unfinished = [
        f"{r.variant}/{b}: {m.get('trial_end_reason')}"
        for r in trials
        for b, m in runs[r.variant]["boats"].items()
        if not m.get("trial_completed")
    ]
    if progress:
        for r in trials:
            for b, m in runs[r.variant]["boats"].items():
                how = "completed" if m.get("trial_completed") else "NOT completed"
                progress(
                    f"trial {r.variant}/{b}: {how} ({m.get('trial_end_reason')}), "
                    f"{m.get('trial_time_s', 0.0):.0f} s, record {m.get('trial_record')}"
                )
    resolved = [r for r in resolved if r.config.hil.trial is None]  # trials have no path
    if plots and resolved:
        from hil.plots import MatplotlibMissingError

        try:
            from hil.rig_plots import rig_figures

            files = rig_figures(resolved, out_dir, runs)
            if progress:
                progress(f"plots: {', '.join(str(p.relative_to(out_dir)) for p in files)}")
        except MatplotlibMissingError as exc:  # metrics and CSVs are written all the same
            if progress:
                progress(f"plots skipped: {exc}")
    if progress:
        from hil.sim import summary_table

        if resolved:
            progress(summary_table({r.variant: runs[r.variant] for r in resolved}))
        progress(f"wrote {out_dir / 'metrics.json'}")
    if unfinished:
        print(f"usv-hil rig: trial not completed: {'; '.join(unfinished)}", file=sys.stderr)
        return 1
    return 0
