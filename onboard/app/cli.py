"""`usv-onboard --config ship1.yaml [--check]`: the autopilot service on a companion computer."""

from __future__ import annotations

import argparse
import logging
import math
import sys
import threading

import yaml

from onboard.app.config import ResolvedShip, load_ship
from onboard.core.path import build_path
from onboard.core.schema import ConfigError, to_plain
from onboard.core.vessel import VesselModel
from onboard.io.clock import Clock, MonotonicClock, SharedClock


def check_report(ship: ResolvedShip) -> list[str]:
    """The resolved configuration and the start-up checks, without touching any hardware."""
    cfg = ship.config
    vessel = VesselModel(ship.vessel)
    path = build_path(ship.path)
    u_d = ship.mission.speed_mps
    lim = ship.autopilot.control.limits
    lines = [
        f"config      {ship.source}",
        f"boat        {cfg.boat_id}",
        f"vessel      {ship.vessel.name}: eps {vessel.eps_m:+.4f} m, g_r {vessel.g_r:.5f}, "
        f"thrust lag {ship.vessel.thrust_lag_s:.3f} s",
        f"datum       {ship.datum.lat0_deg:.7f} N {ship.datum.lon0_deg:.7f} E",
        f"path        {len(ship.path.waypoints)} waypoints, {path.arc_length(path.w_end):.1f} m, "
        f"min radius {path.min_radius_m:.1f} m",
        f"mission     u_d {u_d:.2f} m/s",
        *_fleet_lines(ship),
        f"thrusters   {cfg.thrusters.kind}: T_u in [{-(lim.max_reverse_surge_force_n or 0):.1f}, "
        f"{lim.max_surge_force_n or math.inf:.1f}] N, "
        f"|T_r| <= {lim.max_yaw_moment_nm or math.inf:.1f} N m",
        f"link        {cfg.link.device} @ {cfg.link.baud} baud, sysid {cfg.link.source_system}, "
        f"{cfg.link.command} at {cfg.link.command_rate_hz:.0f} Hz",
        f"loop        {cfg.loop.rate_hz:.0f} Hz, clock {cfg.clock.source}",
        f"records     {ship.records_dir}",
    ]
    budget_r = (
        ship.autopilot.control.reference_model.eta * vessel.g_r * (lim.max_yaw_moment_nm or 0.0)
    )
    c = abs(vessel.steady_turn_coefficient(u_d))
    if c > 0 and budget_r > 0:
        lines.append(
            f"turning     at u_d the torque budget sustains {min(budget_r / c, 1.0):.3f} rad/s "
            f"(radius {u_d / min(budget_r / c, 1.0):.1f} m)"
        )
    lines.append("resolved configuration:")
    lines += ["  " + line for line in yaml.safe_dump(to_plain(cfg), sort_keys=False).splitlines()]
    lines.append("checks      OK")
    return lines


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
    ref = ship.config.fleet
    drop = ref.drop_samples_from if ref is not None else None
    if drop is not None:
        # A bench fault injection: printed so that nobody ships a file carrying it unnoticed.
        lines.append(
            f"BENCH FAULT drops {100.0 * drop.fraction:g} % of {drop.boat}'s samples "
            f"(seed {drop.seed}): remove fleet.drop_samples_from before going to sea"
        )
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="usv-onboard", description=__doc__)
    parser.add_argument("--config", required=True, help="ship file (e.g. /etc/usv/ship1.yaml)")
    parser.add_argument(
        "--check", action="store_true", help="validate and print the resolved configuration"
    )
    parser.add_argument("--log-level", default="INFO", help="DEBUG, INFO, WARNING")
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=getattr(logging, str(args.log_level).upper(), logging.INFO),
        format="%(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    try:
        ship = load_ship(args.config)
    except ConfigError as exc:
        print(f"usv-onboard: config error: {exc}", file=sys.stderr)
        return 2
    if args.check:
        print("\n".join(check_report(ship)))
        return 0

    from onboard.app.loop import ignore_late_signals, install_signal_handlers, run

    stop = threading.Event()
    install_signal_handlers(stop)
    clock: Clock = (
        SharedClock(ship.config.clock.path, ship.config.clock.ack_path or None)
        if ship.config.clock.source == "rig"
        else MonotonicClock()
    )
    code = run(ship, clock, stop)
    ignore_late_signals()
    return code


if __name__ == "__main__":
    sys.exit(main())
