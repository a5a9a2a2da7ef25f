"""The ship file `usv-onboard --config ship1.yaml` reads, and what it resolves to.

Every key is a field of a frozen dataclass below or of the module that owns it (guidance,
control, estimator, link, thrusters, failsafe); `onboard.core.schema` turns the YAML into them and
reports any error as `file: key: reason` before any I/O happens. Relative paths in the file (the
vessel file, the record directory) are relative to the file itself.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from onboard.app.files import build_fence_area, load_yaml_file
from onboard.app.keys import KeyFileError, ResolvedSecurity, SecurityConfig, resolve_security
from onboard.core.autopilot import AutopilotConfig
from onboard.core.control import LimitsConfig, SpeedReference
from onboard.core.estimator import EstimatorConfig
from onboard.core.fence import AllowedArea, FenceConfig, FenceError, path_leaves_area
from onboard.core.formation import FormationSpec, Slot, check_offsets_feasible
from onboard.core.geo import GeoDatum, LocalFrame
from onboard.core.path import (
    DEFAULT_TURN_RADIUS_M,
    PathSpec,
    build_path,
    repeated_waypoint,
    slot_path,
)
from onboard.core.path import Path as Track
from onboard.core.schema import ConfigError, build, integer, num
from onboard.core.separation import SeparationConfig, slots_too_close
from onboard.core.stats import piecewise_linear
from onboard.core.supervisor import FailsafeConfig
from onboard.core.thrusters import ThrusterConfig, achievable_limits
from onboard.core.tick import TickSetup
from onboard.core.vessel import VesselParams
from onboard.io.link_config import LinkConfig
from onboard.io.mav_signing import SigningKeyError, load_key_file
from onboard.io.zenoh_config import ZenohConfig, plain_endpoints

# Until the FC's mission arrives a boat with `path.source: fc` holds neutral (docs/ground-
# station.md); the tick still needs a path to exist, never followed: this one.
FC_PATH_PLACEHOLDER = PathSpec(((0.0, 0.0), (1.0, 0.0)))


@dataclass(frozen=True)
class PathConfig:
    """The path to follow: local NED waypoints [north_m, east_m] about the datum, or geodetic
    waypoints [lat_deg, lon_deg]; exactly one of the two."""

    waypoints: tuple[tuple[float, float], ...] = ()
    geodetic_waypoints: tuple[tuple[float, float], ...] = ()
    # auto: a line for two waypoints, a spline for more (for a mission from the FC: legs).
    kind: Literal["auto", "line", "spline", "legs"] = "auto"
    turn_radius_m: float = num(
        default=DEFAULT_TURN_RADIUS_M, gt=0.0, max=10_000.0, unit="m"
    )  # legs' corners
    # `fc`: the flight controller's mission is the path (docs/ground-station.md); no waypoints.
    source: Literal["file", "fc"] = "file"

    def __post_init__(self) -> None:
        if self.source == "fc":
            if self.waypoints or self.geodetic_waypoints:
                raise ValueError("source: fc takes the path from the FC; give no waypoints")
            return
        if bool(self.waypoints) == bool(self.geodetic_waypoints):
            raise ValueError("waypoints: give exactly one of waypoints or geodetic_waypoints")
        for lat, lon in self.geodetic_waypoints:
            if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                raise ValueError(f"geodetic_waypoints: ({lat}, {lon}) is not a latitude/longitude")
        # Said here, in the coordinates as written: the path's own check sees local metres.
        key = "waypoints" if self.waypoints else "geodetic_waypoints"
        repeated = repeated_waypoint(self.waypoints or self.geodetic_waypoints)
        if repeated is not None:
            raise ValueError(f"{key}: {repeated}")

    def spec(self, frame: LocalFrame) -> PathSpec:
        if self.source == "fc":
            return FC_PATH_PLACEHOLDER
        points = self.waypoints or tuple(frame.to_ned(a, b) for a, b in self.geodetic_waypoints)
        return PathSpec(points, self.kind, self.turn_radius_m)


@dataclass(frozen=True)
class MissionConfig:
    """u_d(t): a constant `speed_mps`, or a `schedule` of [t_s, speed_mps] breakpoints in fleet
    seconds since `epoch_s` (piecewise linear, held before the first and after the last), so
    that every boat of a fleet changes speed at the same moment. On the bench fleet time starts
    at 0; at sea it is UTC, so set `epoch_s` to the mission's start as a UNIX time."""

    speed_mps: float = num(gt=0.0, max=30.0, unit="m/s")  # u_d
    # What u_d is: the surge speed through the water (the paper's), or the speed over ground
    # along the path (a survey line's, a formation's arrival time): docs/method.md §5.2.
    speed_reference: SpeedReference = "through_water"
    schedule: tuple[tuple[float, float], ...] = ()
    epoch_s: float = num(default=0.0, min=0.0, unit="s")

    def __post_init__(self) -> None:
        times = [t for t, _ in self.schedule]
        if any(b <= a for a, b in itertools.pairwise(times)):
            raise ValueError("schedule: times must increase")
        for t, u in self.schedule:
            if not (math.isfinite(t) and math.isfinite(u) and 0.0 < u <= 30.0):
                raise ValueError(f"schedule: ({t}, {u}) is not [time s, speed 0-30 m/s]")

    def speed_at(self, t_fleet_s: float) -> float:
        """u_d at a fleet time."""
        if not self.schedule:
            return self.speed_mps
        return piecewise_linear(self.schedule, t_fleet_s - self.epoch_s)

    @property
    def min_speed_mps(self) -> float:
        return min([self.speed_mps, *(u for _, u in self.schedule)])


@dataclass(frozen=True)
class LoopConfig:
    rate_hz: float = num(default=20.0, min=10.0, max=50.0, unit="Hz")
    status_rate_hz: float = num(default=2.0, min=0.1, max=10.0, unit="Hz")  # NAMED_VALUE_FLOAT
    heading_report_rate_hz: float = num(default=5.0, min=0.0, max=20.0, unit="Hz")  # psi_d
    # SCHED_FIFO priority for the loop (1-99; 0 = the normal scheduler). Needs CAP_SYS_NICE
    # (systemd: CPUSchedulingPolicy=fifo); without it the loop says so and runs normally.
    realtime_priority: int = integer(default=0, min=0, max=99)


@dataclass(frozen=True)
class ClockConfig:
    """`monotonic` at sea; `rig` on the bench: the emulator's shared clock file at `path`."""

    source: Literal["monotonic", "rig"] = "monotonic"
    path: str = ""
    ack_path: str = ""  # rig only: where this boat acknowledges its ticks (lockstep)

    def __post_init__(self) -> None:
        if self.source == "rig" and not self.path:
            raise ValueError("path: a rig clock needs the path of the rig's clock file")


@dataclass(frozen=True)
class RecordConfig:
    """Run records: the raw MAVLink traffic (.tlog) and a CSV of state, references and commands."""

    dir: str = "records"
    tlog: bool = True
    csv: bool = True
    flush_interval_s: float = num(default=0.5, gt=0.0, max=1.0, unit="s")
    # All runs under `dir` together; the oldest runs are removed first (never the current one).
    max_total_mb: float = num(default=2000.0, gt=0.0, unit="MB")


@dataclass(frozen=True)
class FleetConfig:
    """The fleet file every boat of a fleet shares: where, how fast, who is where.

    A formation (docs/method.md §6) names the reference path and u_d, and each boat follows its
    slot's offset path. A fleet without a formation lists its `boats`; each boat gives its own
    path (and may give its own mission) in its ship file. Every fleet boat shares its state with
    every other and keeps apart from them (`separation`, docs/separation.md).
    """

    fleet_id: str
    datum: GeoDatum
    mission: MissionConfig
    path: PathConfig | None = None  # the formation's reference path
    formation: FormationSpec | None = None
    boats: tuple[str, ...] = ()  # the fleet's boats, when it has no formation
    fence: FenceConfig = field(default_factory=FenceConfig)  # every boat's, unless its own
    # Inter-vessel collision avoidance (docs/separation.md): on unless `enabled: false`.
    separation: SeparationConfig = field(default_factory=SeparationConfig)
    # The boat whose flight controller's mission becomes the formation's path (docs/fleet.md),
    # and how far ahead of its arrival every boat switches to it.
    mission_master: str | None = None
    mission_lead_s: float = num(default=5.0, min=1.0, max=600.0, unit="s")
    # The base station's id (docs/base-station.md): its missions and commands are taken too.
    base_station: str | None = None
    # TLS and signed messages (docs/security.md): required, and refused when absent at sea.
    security: SecurityConfig | None = None

    def __post_init__(self) -> None:
        _check_name("fleet_id", self.fleet_id)
        if self.mission_master is not None and self.formation is None:
            raise ValueError("mission_master: only a formation has a fleet path to set")
        if self.base_station is not None:
            _check_name("base_station", self.base_station)
            if self.base_station in self.members_or_boats():
                raise ValueError(f"base_station: {self.base_station!r} is a boat's id")
        slots = self.formation.slots if self.formation is not None else {}
        if self.mission_master is not None and self.mission_master not in slots:
            raise ValueError(f"mission_master: {self.mission_master!r} has no slot")
        if self.formation is None:
            if self.path is not None:
                raise ValueError("path: a fleet without a formation has no reference path")
            if not self.boats:
                raise ValueError("boats: name the fleet's boats (or give it a formation)")
            for b in self.boats:
                _check_name("boats", b)
            if len(set(self.boats)) != len(self.boats):
                raise ValueError("boats: a boat is named twice")
            return
        if self.path is None:
            raise ValueError("path: a formation needs its reference path")
        if self.boats:
            raise ValueError("boats: a formation's boats are its slots")
        h = self.formation.coordination.h_mps
        if self.mission.min_speed_mps <= h:
            # docs/method.md §6.2: u_d in [u_min + h, u_max - h], so that u_c stays positive.
            raise ValueError(
                f"mission: u_d ({self.mission.min_speed_mps:g} m/s at its lowest) must exceed "
                f"the coordination bound h ({h:g} m/s)"
            )

    def members_or_boats(self) -> frozenset[str]:
        return frozenset(self.formation.slots if self.formation is not None else self.boats)

    @property
    def members(self) -> frozenset[str]:
        """Every boat of the fleet."""
        return frozenset(self.formation.slots if self.formation is not None else self.boats)


@dataclass(frozen=True)
class DropSamples:
    """A bench fault injection: drop `fraction` of `boat`'s state samples on arrival, with a
    random generator seeded by `seed`, as a lossy radio would. Never set it at sea: this boat
    would ignore a share of a real neighbour's positions (`--check` prints it)."""

    boat: str
    fraction: float = num(gt=0.0, max=1.0)
    seed: int = integer(default=0, min=0)

    def __post_init__(self) -> None:
        _check_name("boat", self.boat)


@dataclass(frozen=True)
class FleetRef:
    """A ship file's `fleet:` section: the shared fleet file and this boat's zenoh session.

    `drop_samples_from` is the rig's lossy-radio fault (:class:`DropSamples`), bench only.
    """

    file: str
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    drop_samples_from: DropSamples | None = None
    # This boat's key directory, over the fleet file's security.keys_dir (relative to this
    # file): where the keys of the boats sharing one fleet file are not all in one place.
    keys_dir: str | None = None


def _check_name(key: str, name: str) -> None:
    if not name or len(name) > 31 or not name.replace("-", "").replace("_", "").isalnum():
        raise ValueError(f"{key}: must be a short name like 'usv1' (letters, digits, - _)")


@dataclass(frozen=True)
class ShipConfig:
    boat_id: str
    vessel: str
    link: LinkConfig
    thrusters: ThrusterConfig
    # A single boat names its datum, path and mission here; a formation boat takes all three
    # from its fleet file (and must not give them here); a boat of a fleet without a formation
    # takes the datum (and, unless it gives its own, the mission) and gives its own path.
    datum: GeoDatum | None = None
    path: PathConfig | None = None
    mission: MissionConfig | None = None
    fleet: FleetRef | None = None
    fence: FenceConfig = field(default_factory=FenceConfig)  # this boat's; else the fleet's
    autopilot: AutopilotConfig = field(default_factory=AutopilotConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    failsafe: FailsafeConfig = field(default_factory=FailsafeConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    clock: ClockConfig = field(default_factory=ClockConfig)
    records: RecordConfig = field(default_factory=RecordConfig)

    def __post_init__(self) -> None:
        _check_name("boat_id", self.boat_id)
        own = {"datum": self.datum, "path": self.path, "mission": self.mission}
        if self.fleet is not None:
            if self.datum is not None:
                raise ValueError("datum: a fleet boat takes datum from its fleet file")
        else:
            for key, value in own.items():
                if value is None:
                    raise ValueError(f"{key}: missing (or name a fleet file under `fleet`)")


@dataclass(frozen=True)
class ResolvedFleet:
    """This boat's view of its fleet: the file, its slot, whom it listens to."""

    source: Path
    config: FleetConfig
    zenoh: ZenohConfig
    slot: Slot | None  # None: the fleet has no formation
    neighbours: frozenset[str]  # whom the formation law listens to (none without a formation)
    reference_path: PathSpec
    security: ResolvedSecurity  # this boat's keys and what it requires (docs/security.md)


@dataclass(frozen=True)
class ResolvedShip:
    """A ship file with everything it refers to loaded and derived."""

    source: Path
    config: ShipConfig
    vessel: VesselParams
    frame: LocalFrame
    path: PathSpec  # the reference path (a formation boat follows its slot's offset of it)
    autopilot: AutopilotConfig  # with actuator limits from the thruster model
    records_dir: Path
    datum: GeoDatum
    mission: MissionConfig
    fleet: ResolvedFleet | None = None
    fence: FenceConfig = field(default_factory=FenceConfig)
    fence_area: AllowedArea | None = None  # None: no fence configured
    warnings: tuple[str, ...] = ()  # start-up checks that passed with a warning

    @property
    def lateral_offset_m(self) -> float:
        if self.fleet is None or self.fleet.slot is None:
            return 0.0
        return self.fleet.slot.lateral_m

    def own_path(self) -> Track:
        """The path this boat follows: the reference, or its slot's offset of it."""
        return slot_path(build_path(self.path), self.lateral_offset_m)


def with_thruster_limits(cfg: AutopilotConfig, thrusters: ThrusterConfig) -> AutopilotConfig:
    """The controller's saturation limits: the thruster model's, or tighter ones if configured."""
    T_u_min, T_u_max, T_r_max = achievable_limits(thrusters)
    lim = cfg.control.limits

    def tighter(configured: float | None, physical: float) -> float:
        return physical if configured is None else min(configured, physical)

    limits = LimitsConfig(
        max_surge_force_n=tighter(lim.max_surge_force_n, T_u_max),
        max_reverse_surge_force_n=tighter(lim.max_reverse_surge_force_n, -T_u_min),
        max_yaw_moment_nm=tighter(lim.max_yaw_moment_nm, T_r_max),
    )
    return dataclasses.replace(cfg, control=dataclasses.replace(cfg.control, limits=limits))


def _with_signing_key(cfg: ShipConfig, file: Path, probe: bool = True) -> ShipConfig:
    """`link.signing.key_file` relative to the ship file, and (`probe`) the key in it usable (a
    key the file's group or others can read refuses the file: docs/mavlink-signing.md)."""
    signing = cfg.link.signing
    if signing is None:
        return cfg
    key_file = (file.parent / signing.key_file).absolute()
    try:
        if probe:
            load_key_file(key_file)
    except SigningKeyError as exc:
        raise ConfigError(str(file), "link.signing.key_file", str(exc)) from exc
    signing = dataclasses.replace(signing, key_file=str(key_file))
    return dataclasses.replace(cfg, link=dataclasses.replace(cfg.link, signing=signing))


def load_ship(path: str | Path, keys_probe: bool = True) -> ResolvedShip:
    """Read and validate a ship file and the vessel file it names. No I/O beyond reading.

    `keys_probe` False reads no key file (`--check --no-keys-probe`: a file checked for another
    machine); such a ResolvedShip has no keys and cannot run."""
    file = Path(path)
    source = str(file)
    cfg = _with_signing_key(build(ShipConfig, load_yaml_file(file), source), file, keys_probe)
    vessel_file = (file.parent / cfg.vessel).resolve()
    if not vessel_file.is_file():
        raise ConfigError(source, "vessel", f"vessel file {str(vessel_file)!r} does not exist")
    vessel = build(VesselParams, load_yaml_file(vessel_file), str(vessel_file))
    fleet_cfg: FleetConfig | None = None
    fleet_source = source
    if cfg.fleet is not None:
        fleet_file = (file.parent / cfg.fleet.file).resolve()
        if not fleet_file.is_file():
            raise ConfigError(
                source, "fleet.file", f"fleet file {str(fleet_file)!r} does not exist"
            )
        fleet_source = str(fleet_file)
        fleet_cfg = build(FleetConfig, load_yaml_file(fleet_file), fleet_source)
        path_source, datum, path_cfg, mission = _fleet_boat_mission(
            fleet_cfg, cfg, source, fleet_source
        )
        if path_cfg.source == "fc" or (cfg.path is not None and cfg.path.source == "fc"):
            raise ConfigError(
                path_source, "path.source", "fc is for a boat on its own: a fleet's path is the "
                "fleet file's",
            )  # fmt: skip
    else:
        assert cfg.datum is not None and cfg.path is not None and cfg.mission is not None
        path_source, datum, path_cfg, mission = source, cfg.datum, cfg.path, cfg.mission
    frame = LocalFrame(datum)
    try:
        spec = path_cfg.spec(frame)
    except ValueError as exc:
        raise ConfigError(path_source, "path", str(exc)) from exc
    far = max(math.hypot(n, e) for n, e in spec.waypoints)
    if far > 50_000.0:
        raise ConfigError(
            path_source,
            "datum",
            f"the path reaches {far / 1000:.0f} km from the datum; keep it near",
        )
    fleet = None
    if fleet_cfg is not None and cfg.fleet is not None:
        fleet = _resolve_fleet(
            fleet_cfg, cfg, fleet_source, spec, vessel.length_m, file.parent, keys_probe
        )
        plain = plain_endpoints(fleet.zenoh)
        if not fleet.security.insecure and plain:
            # A secure fleet talks TLS only (docs/transport-security.md): refused here, at
            # --check, rather than when the session opens.
            raise ConfigError(
                source, "fleet.zenoh",
                f"the fleet is secure: endpoints must be tls/HOST:PORT, not {', '.join(plain)} "
                "(or the fleet file says security: {insecure: true})",
            )  # fmt: skip
    records_dir = (file.parent / cfg.records.dir).resolve()
    autopilot = with_thruster_limits(cfg.autopilot, cfg.thrusters)
    fence, fence_source = cfg.fence, source
    if not fence.enabled and fleet_cfg is not None:
        fence, fence_source = fleet_cfg.fence, fleet_source
    if fence.source == "fc" and fleet_cfg is not None:
        raise ConfigError(
            fence_source, "fence.source", "fc is for a boat on its own: a fleet's fence is the "
            "fleet file's",
        )  # fmt: skip
    from_fc = path_cfg.source == "fc"
    area, warnings = _resolve_fence(fence, fence_source, frame, None if from_fc else spec, fleet)
    return ResolvedShip(
        file, cfg, vessel, frame, spec, autopilot, records_dir, datum, mission, fleet,
        fence, area, warnings,
    )  # fmt: skip


def _resolve_fence(
    fence: FenceConfig,
    source: str,
    frame: LocalFrame,
    spec: PathSpec | None,
    fleet: ResolvedFleet | None,
) -> tuple[AllowedArea | None, tuple[str, ...]]:
    """The allowed area, and the check that this boat's own path stays inside it (spec None:
    the path comes from the FC and is checked against the fence when it arrives)."""
    if not fence.enabled or fence.source == "fc":
        return None, ()  # a fence from the FC is checked when it arrives
    try:
        area = build_fence_area(fence, frame, Path(source).parent)
    except FenceError as exc:
        raise ConfigError(source, "fence", str(exc)) from exc
    if spec is None:
        return area, ()
    lateral_m = 0.0 if fleet is None or fleet.slot is None else fleet.slot.lateral_m
    own = slot_path(build_path(spec), lateral_m)
    xs, ys = own.sample(2000)
    outside = path_leaves_area(area, list(zip(xs.tolist(), ys.tolist(), strict=True)))
    if outside is None:
        return area, ()
    lat, lon = frame.to_geodetic(*outside)
    why = f"the boat's path leaves the fence at {lat:.6f} N {lon:.6f} E"
    if fence.path_outside == "refuse":
        raise ConfigError(source, "fence", why + " (set fence.path_outside: warn to allow)")
    return area, (why,)


def _fleet_boat_mission(
    fleet_cfg: FleetConfig, cfg: ShipConfig, source: str, fleet_source: str
) -> tuple[str, GeoDatum, PathConfig, MissionConfig]:
    """(file the path comes from, datum, path, mission) of a fleet boat."""
    if fleet_cfg.formation is not None:
        for key, value in (("path", cfg.path), ("mission", cfg.mission)):
            if value is not None:
                raise ConfigError(source, key, f"a formation boat takes {key} from its fleet file")
        assert fleet_cfg.path is not None
        return fleet_source, fleet_cfg.datum, fleet_cfg.path, fleet_cfg.mission
    if cfg.boat_id not in fleet_cfg.boats:
        known = ", ".join(fleet_cfg.boats)
        raise ConfigError(fleet_source, "boats", f"{cfg.boat_id!r} is not one of them ({known})")
    if cfg.path is None:
        raise ConfigError(source, "path", "missing: a boat of a fleet without formation gives it")
    return source, fleet_cfg.datum, cfg.path, cfg.mission or fleet_cfg.mission


def _resolve_fleet(
    fleet_cfg: FleetConfig,
    cfg: ShipConfig,
    fleet_source: str,
    spec: PathSpec,
    length_m: float,
    ship_dir: Path,
    keys_probe: bool = True,
) -> ResolvedFleet:
    assert cfg.fleet is not None
    try:
        own_keys = cfg.fleet.keys_dir
        security = resolve_security(
            fleet_cfg.security, Path(fleet_source), cfg.boat_id, "boat",
            bench=cfg.clock.source == "rig",
            keys_dir=None if own_keys is None else ship_dir / own_keys, probe=keys_probe,
        )  # fmt: skip
    except KeyFileError as exc:
        raise ConfigError(fleet_source, "security", str(exc)) from exc
    formation = fleet_cfg.formation
    if formation is None:
        return ResolvedFleet(
            Path(fleet_source), fleet_cfg, cfg.fleet.zenoh, None, frozenset(), spec, security
        )
    if cfg.boat_id not in formation.slots:
        known = ", ".join(sorted(formation.slots))
        raise ConfigError(
            fleet_source, "formation.slots", f"no slot for boat {cfg.boat_id!r} (slots: {known})"
        )
    slots = {b: formation.slot(b) for b in formation.slots}
    problems = check_offsets_feasible(build_path(spec), slots)
    if problems:
        raise ConfigError(fleet_source, "formation.slots", "; ".join(problems))
    sep = fleet_cfg.separation
    if sep.enabled:
        # Slots closer than the safe distance would have the boats avoid their own formation.
        offsets = {b: (slot.along_m, slot.lateral_m) for b, slot in slots.items()}
        too_close = slots_too_close(offsets, sep.pair_safe_distance_m(length_m, length_m))
        if too_close is not None:
            raise ConfigError(fleet_source, "formation.slots", too_close)
    return ResolvedFleet(
        Path(fleet_source),
        fleet_cfg,
        cfg.fleet.zenoh,
        slots[cfg.boat_id],
        formation.listens_to()[cfg.boat_id],
        spec,
        security,
    )


def tick_setup(ship: ResolvedShip) -> TickSetup:
    """The tick's view of a ship file."""
    cfg = ship.config
    fleet = ship.fleet
    from_fc = cfg.path is not None and cfg.path.source == "fc"
    path_cfg = (
        cfg.path if cfg.path is not None else fleet.config.path if fleet is not None else None
    )
    return TickSetup(
        boat_id=cfg.boat_id,
        vessel=ship.vessel,
        path=ship.own_path(),
        autopilot=ship.autopilot,
        estimator=cfg.estimator,
        failsafe=cfg.failsafe,
        thrusters=cfg.thrusters,
        frame=ship.frame,
        mission_speed_at=ship.mission.speed_at,
        speed_reference=ship.mission.speed_reference,
        command_rate_hz=cfg.link.command_rate_hz,
        status_rate_hz=cfg.loop.status_rate_hz,
        heading_report_rate_hz=cfg.loop.heading_report_rate_hz,
        resume_manual_from_hold=cfg.link.resume_manual_from_hold,
        fence=ship.fence,
        fence_area=ship.fence_area,
        publish_rate_hz=fleet.zenoh.publish_rate_hz if fleet is not None else 10.0,
        separation=(
            fleet.config.separation
            if fleet is not None and fleet.config.separation.enabled
            else None
        ),
        record=cfg.records.csv,
        return_path=None
        if from_fc
        else slot_path(
            build_path(dataclasses.replace(ship.path, waypoints=ship.path.waypoints[::-1])),
            -ship.lateral_offset_m,  # the same side of the reference, travelled backwards
        ),
        path_source="fc" if from_fc else "file",
        fleet_id=fleet.config.fleet_id if fleet is not None else "",
        slots=(
            {b: fleet.config.formation.slot(b) for b in fleet.config.formation.slots}
            if fleet is not None and fleet.config.formation is not None
            else {}
        ),
        mission_master=fleet.config.mission_master if fleet is not None else None,
        base_station=fleet.config.base_station if fleet is not None else None,
        mission_lead_s=fleet.config.mission_lead_s if fleet is not None else 5.0,
        fence_source=ship.fence.source,
        path_kind=path_cfg.kind if path_cfg is not None else "auto",
        path_turn_radius_m=(
            path_cfg.turn_radius_m if path_cfg is not None else DEFAULT_TURN_RADIUS_M
        ),
        lateral_offset_m=ship.lateral_offset_m,
    )
