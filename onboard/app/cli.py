"""`usv-onboard --config ship1.yaml [--check [--full]]`: the autopilot service on a companion
computer; `usv-onboard trial --config ship1.yaml --manoeuvre NAME`: a sea trial
(docs/sea-trials.md); `usv-onboard keys ...`: the fleet's keys (docs/security.md)."""

from __future__ import annotations

import argparse
import hashlib
import logging
import math
import sys
import threading

import yaml

from onboard.app.config import ResolvedShip, load_ship
from onboard.core.path import Path as Track
from onboard.core.path import build_path
from onboard.core.schema import ConfigError, to_plain
from onboard.core.vessel import VesselModel
from onboard.io.clock import Clock, MonotonicClock, SharedClock
from onboard.io.link_config import SigningConfig
from onboard.io.mav_signing import load_key_file
from onboard.io.records import RecordsDirError, records_dir_problem


def check_report(
    ship: ResolvedShip, full: bool = False, records_note: str = "not tried", keys_probe: bool = True
) -> list[str]:
    """The start-up checks' summary, without touching any hardware; with `full`, the whole
    resolved configuration too. `records_note` says what became of the records directory's
    probe (:func:`onboard.io.records.records_dir_problem`, which the caller runs); `keys_probe`
    False reads no key file (`--no-keys-probe`)."""
    cfg = ship.config
    vessel = VesselModel(ship.vessel)
    path = build_path(ship.path)
    u_d = ship.mission.speed_mps
    control = ship.autopilot.control
    lim = control.limits
    fs = cfg.failsafe
    lines = [
        f"config      {ship.source}",
        f"boat        {cfg.boat_id}",
        f"vessel      {ship.vessel.name}: eps {vessel.eps_m:+.4f} m, g_r {vessel.g_r:.5f}",
        "thrust lag  " + _thrust_lags(ship),
        f"datum       {ship.datum.lat0_deg:.7f} N {ship.datum.lon0_deg:.7f} E",
        "path        " + _path_line(ship, path),
        f"mission     u_d {u_d:.2f} m/s "
        + (
            "through the water"
            if ship.mission.speed_reference == "through_water"
            else "over ground along the path (the current estimate subtracted)"
        ),
        *_fleet_lines(ship),
        f"thrusters   {cfg.thrusters.kind}: T_u in [{-(lim.max_reverse_surge_force_n or 0):.1f}, "
        f"{lim.max_surge_force_n or math.inf:.1f}] N, "
        f"|T_r| <= {lim.max_yaw_moment_nm or math.inf:.1f} N m",
        f"link        {cfg.link.device} @ {cfg.link.baud} baud, sysid {cfg.link.source_system}, "
        f"{cfg.link.command} at {cfg.link.command_rate_hz:.0f} Hz",
        "fc signing  " + _signing_line(cfg.link.signing, keys_probe),
        f"failsafe    no telemetry {fs.link_timeout_s:g} s, no FC heartbeat "
        f"{cfg.link.heartbeat_timeout_s:g} s, no fix {fs.gnss_timeout_s:g} s, "
        f"recovery {fs.recovery_s:g} s",
        f"loop        {cfg.loop.rate_hz:.0f} Hz, clock {cfg.clock.source}",
        f"records     {ship.records_dir} ({records_note})",
        "fence       " + _fence_line(ship),
    ]
    budget_r = control.reference_model.eta * vessel.g_r * (lim.max_yaw_moment_nm or 0.0)
    c = abs(vessel.steady_turn_coefficient(u_d))
    if c > 0 and budget_r > 0:
        lines.append(
            f"turning     at u_d the torque budget sustains {min(budget_r / c, 1.0):.3f} rad/s "
            f"(radius {u_d / min(budget_r / c, 1.0):.1f} m)"
        )
    lines += [f"warning     {w}" for w in ship.warnings]
    if full:
        lines.append("resolved configuration:")
        lines += [
            "  " + line for line in yaml.safe_dump(to_plain(cfg), sort_keys=False).splitlines()
        ]
    lines.append("checks      OK")
    return lines


def _signing_line(signing: SigningConfig | None, keys_probe: bool) -> str:
    """MAVLink 2 signing on the flight-controller link, and which key (docs/mavlink-signing.md):
    the key's fingerprint (SHA-256 of the secret, first 8 bytes) tells two machines' keys apart
    without showing either."""
    if signing is None:
        return "off: frames unsigned, any sender on the link is taken (link.signing)"
    if not keys_probe:
        return f"on, key {signing.key_file} (not read: --no-keys-probe)"
    fingerprint = hashlib.sha256(load_key_file(signing.key_file)).hexdigest()[:16]
    return (
        f"on, key {signing.key_file} (fingerprint {fingerprint}): every frame sent signed, "
        "unsigned or badly signed frames dropped"
    )


def _thrust_lags(ship: ResolvedShip) -> str:
    """The three beliefs about the thrusters' lag, labelled: the vessel file's, the heading
    law's extension (docs/method.md §5.6) and the estimator's (the extension's tau_c unless
    the estimator names its own)."""
    lag = ship.autopilot.control.thrust_lag
    vessel_s = ship.vessel.thrust_lag_s
    ext = f"controller extension {f'on, tau_c {lag.tau_c_s:.3f} s' if lag.enabled else 'off'}"
    own = ship.config.estimator.thrust_lag_s
    if own is not None:
        est = f"estimator uses {own:.3f} s (estimator.thrust_lag_s)"
    else:
        est = f"estimator uses {lag.tau_c_s if lag.enabled else vessel_s:.3f} s"
    return f"vessel file {vessel_s:.3f} s; {ext}; {est}"


def _path_line(ship: ResolvedShip, path: Track) -> str:
    cfg = ship.config.path
    if cfg is not None and cfg.source == "fc":
        kind = "legs" if cfg.kind == "auto" else cfg.kind
        return (
            f"from the flight controller's mission ({kind}, turn radius {cfg.turn_radius_m:g} m): "
            "downloaded at start and on every change; until a valid one arrives the boat waits "
            "in starting, neutral (docs/ground-station.md)"
        )
    return (
        f"{len(ship.path.waypoints)} waypoints, {path.arc_length(path.w_end):.1f} m, "
        f"min radius {path.min_radius_m:.1f} m"
    )


def _fence_line(ship: ResolvedShip) -> str:
    fence, area = ship.fence, ship.fence_area
    if fence.source == "fc":
        return (
            f"from the flight controller's fence, margin {fence.margin_m:g} m, on a breach "
            f"{fence.action}; checked against the boat and its path when it arrives"
        )
    if area is None:
        return "none"
    zones = f"{len(area.inclusions)} inclusion, {len(area.exclusions)} exclusion zone(s)"
    return f"{zones}, margin {fence.margin_m:g} m, on a breach {fence.action}"


def _fleet_lines(ship: ResolvedShip) -> list[str]:
    fleet = ship.fleet
    if fleet is None:
        return []
    spec = fleet.config.formation
    offset = ship.own_path()
    fx, fy = offset.sample(2)
    z = fleet.zenoh
    sep = fleet.config.separation
    lines = [
        f"fleet       {fleet.config.fleet_id} ({fleet.source}), {len(fleet.config.members)} boats"
        + (f", graph {', '.join(spec.graph) or 'none'}" if spec is not None else ", no formation"),
    ]
    if spec is not None and fleet.slot is not None:
        co = spec.coordination
        slot = fleet.slot
        lines += [
            f"slot        along {slot.along_m:+.2f} m, lateral {slot.lateral_m:+.2f} m "
            f"(+ = starboard; bearings positive to {spec.bearing_positive})",
            f"offset path ({fx[0]:.1f}, {fy[0]:.1f}) -> ({fx[-1]:.1f}, {fy[-1]:.1f}) m, "
            f"min radius {offset.min_radius_m:.1f} m",
            f"neighbours  {', '.join(sorted(fleet.neighbours)) or 'none (u_c = u_d)'}",
            f"speed law   h {co.h_mps:g} m/s, ell {co.ell_m:g} m, "
            f"stale after {co.stale_after_s:g} s",
        ]
    safe_m = sep.pair_safe_distance_m(ship.vessel.length_m, ship.vessel.length_m)
    lines += [
        "separation  " + (f"safe distance {safe_m:.2f} m (same hulls)" if sep.enabled else "off"),
        f"zenoh       {z.mode}, listen {list(z.listen)}, connect {list(z.connect)}, "
        f"lease {z.lease_s:g} s",
    ]
    lines += _security_lines(ship)
    ref = ship.config.fleet
    drop = ref.drop_samples_from if ref is not None else None
    if drop is not None:
        # A bench fault injection: printed so that nobody ships a file carrying it unnoticed.
        lines.append(
            f"BENCH FAULT drops {100.0 * drop.fraction:g} % of {drop.boat}'s samples "
            f"(seed {drop.seed}): remove fleet.drop_samples_from before going to sea"
        )
    return lines


def _security_lines(ship: ResolvedShip) -> list[str]:
    """What the fleet link requires, each key's fingerprint and expiry, and the warnings
    (a certificate within 30 days of its end, an insecure fleet): docs/security.md."""
    assert ship.fleet is not None
    security = ship.fleet.security
    lines = [f"security    {security.summary()}"]
    if security.keys is not None:
        from onboard.app.keys import key_report

        lines += key_report(security.keys)[0]
    lines += [f"warning     {w}" for w in security.warnings]
    if security.insecure:
        lines.append(
            "warning     the fleet is INSECURE: anyone on its network can speak for any boat; "
            "not for use at sea (docs/security.md)"
        )
    return lines


def _clock(ship: ResolvedShip) -> Clock:
    c = ship.config.clock
    return SharedClock(c.path, c.ack_path or None) if c.source == "rig" else MonotonicClock()


def _logging(level: str) -> None:
    logging.basicConfig(
        level=getattr(logging, str(level).upper(), logging.INFO),
        format="%(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )


def trial_main(argv: list[str]) -> int:
    """`usv-onboard trial`: one manoeuvre from where the boat is, recorded; exit 0 when it
    completed, 1 when it was refused or aborted, 2 on a configuration error."""
    from onboard.core.trial import MANOEUVRES, make_plan

    parser = argparse.ArgumentParser(
        prog="usv-onboard trial",
        description="Run a sea trial from the boat's present position, with every failsafe of "
        "the service, inside the fence, and record it (docs/sea-trials.md). It starts when the "
        "operator arms the flight controller in MANUAL and ends in neutral.",
    )
    parser.add_argument("--config", required=True, help="ship file (e.g. /etc/usv/ship1.yaml)")
    parser.add_argument("--manoeuvre", required=True, choices=MANOEUVRES)
    parser.add_argument(
        "--heading",
        type=float,
        metavar="DEG",
        help="the base heading, clockwise from north (default: the heading at the start); "
        "speed-steps runs its line on it",
    )
    parser.add_argument(
        "--speed",
        type=float,
        metavar="MPS",
        help="the trial speed, the highest steady speed through the water asked for in the "
        "vessel file's surge model (default: the ship file's mission speed)",
    )
    parser.add_argument("--log-level", default="INFO", help="DEBUG, INFO, WARNING")
    args = parser.parse_args(argv)
    _logging(args.log_level)
    try:
        ship = load_ship(args.config)
    except ConfigError as exc:
        print(f"usv-onboard: config error: {exc}", file=sys.stderr)
        return 2
    speed = ship.mission.speed_mps if args.speed is None else args.speed
    heading = None if args.heading is None else math.radians(args.heading)
    try:
        plan = make_plan(args.manoeuvre, ship.vessel, ship.autopilot.control, speed, heading)
    except ValueError as exc:
        print(f"usv-onboard trial: {exc}", file=sys.stderr)
        return 2

    from onboard.app.loop import ignore_late_signals, install_signal_handlers, run

    stop = threading.Event()
    install_signal_handlers(stop)
    try:
        code = run(ship, _clock(ship), stop, plan)
    except RecordsDirError as exc:
        print(f"usv-onboard: config error: {ship.source}: records.dir: {exc}", file=sys.stderr)
        return 2
    ignore_late_signals()
    return code


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "trial":
        return trial_main(argv[1:])
    if argv and argv[0] == "keys":
        from onboard.app.keys import main as keys_main

        return keys_main(argv[1:])
    parser = argparse.ArgumentParser(
        prog="usv-onboard",
        description=__doc__,
        epilog="usv-onboard trial --config FILE --manoeuvre speed-steps|zigzag|spin: a sea "
        "trial (usv-onboard trial --help); usv-onboard keys "
        "init-fleet|add-boat|add-base|renew|rotate: the fleet's keys (usv-onboard keys --help)",
    )
    parser.add_argument("--config", required=True, help="ship file (e.g. /etc/usv/ship1.yaml)")
    parser.add_argument(
        "--check",
        action="store_true",
        help="validate the ship file and what it names, try the records directory, print a "
        "summary; opens no port",
    )
    parser.add_argument(
        "--full", action="store_true", help="with --check: print the whole resolved configuration"
    )
    parser.add_argument(
        "--no-records-probe",
        action="store_true",
        help="with --check: do not try records.dir (a file checked for another machine)",
    )
    parser.add_argument(
        "--no-keys-probe",
        action="store_true",
        help="with --check: do not read the fleet's key files (a file checked for another machine)",
    )
    parser.add_argument("--log-level", default="INFO", help="DEBUG, INFO, WARNING")
    args = parser.parse_args(argv)
    _logging(args.log_level)
    if (args.full or args.no_records_probe or args.no_keys_probe) and not args.check:
        parser.error("--full, --no-records-probe and --no-keys-probe go with --check")
    try:
        ship = load_ship(args.config, keys_probe=not args.no_keys_probe)
    except ConfigError as exc:
        print(f"usv-onboard: config error: {exc}", file=sys.stderr)
        return 2
    if args.check:
        if args.no_records_probe:
            note = "not tried: --no-records-probe"
        else:
            problem = records_dir_problem(ship.records_dir)
            if problem is not None:
                print(
                    f"usv-onboard: config error: {ship.source}: records.dir: {problem} "
                    "(checking a file for another machine: --no-records-probe)",
                    file=sys.stderr,
                )
                return 2
            note = "a run can create its directory here"
        print("\n".join(check_report(ship, args.full, note, not args.no_keys_probe)))
        return 0

    from onboard.app.loop import ignore_late_signals, install_signal_handlers, run

    stop = threading.Event()
    install_signal_handlers(stop)
    try:
        code = run(ship, _clock(ship), stop)
    except RecordsDirError as exc:
        # A configuration error like any other: exit 2, which systemd does not restart on.
        print(f"usv-onboard: config error: {ship.source}: records.dir: {exc}", file=sys.stderr)
        return 2
    ignore_late_signals()
    return code


if __name__ == "__main__":
    sys.exit(main())
