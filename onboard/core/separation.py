"""Inter-vessel separation: predict every closest approach, give way by one shared rule. Pure.

No I/O, no clock: the time and every input come in as arguments (docs/separation.md).

Per tick, `SeparationLayer.update(t_s, SeparationInput) -> SeparationOutput`:

1. every other boat's newest state is extrapolated to now at constant velocity, with an
   uncertainty radius that grows with the sample's age (§3);
2. the closest point of approach (CPA) and its time (TCPA) over the horizon, against the
   motion path following wants, find the threats (§2); hysteresis on entry and exit (§7);
3. each threat is classified once, in a canonical order both boats share, into give-way,
   stand-on or mutual (COLREGS Rules 13-15 plus a side rule) (§4);
4. a search over (heading offset, speed) candidates, within the turn-rate and thrust envelope
   and the fence, picks the cheapest candidate that clears every threat this boat must resolve,
   preferring that the other boat passes down our port side (§5, §6, §9);
5. the heading offset and the speed cap are rate-limited towards that candidate (§8), and go
   smoothly back to zero / no cap when clear.

The command enters the autopilot as a FenceCommand does: `SeparationCommand.apply` adds the
offset to the desired heading and caps the speed; with the fence commanding, only the cap (§9).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from onboard.core.angles import wrap
from onboard.core.estimate import NavState
from onboard.core.geo import LocalFrame
from onboard.core.peer_codec import PeerSample, StatusFlags
from onboard.core.schema import integer, num

__all__ = [
    "Encounter",
    "FenceLimit",
    "Neighbour",
    "SeparationCommand",
    "SeparationConfig",
    "SeparationInput",
    "SeparationLayer",
    "SeparationOutput",
    "classify_encounter",
    "cpa",
    "cpa_arrays",
    "neighbour_from_sample",
    "slots_too_close",
]

FloatArray = npt.NDArray[np.float64]
State = Literal["clear", "avoiding", "blind"]
Role = Literal["give-way", "stand-on", "mutual"]
Kind = Literal["head-on", "crossing", "overtaking", "passing", "stationary", "not-under-command"]

# A tick interval longer than this is a gap (a stalled loop), not a rate-limiter step.
MAX_STEP_S = 0.5
# Below this ground speed a boat has no course to classify by: the moving boat keeps clear (§4).
STATIONARY_MPS = 0.2
# COLREGS Rule 13: "more than 22.5 degrees abaft her beam" = more than 112.5 deg off the bow.
OVERTAKING_RAD = math.radians(112.5)
# Side of a pass, as the sign of the bearing rate (the same from both boats, §4):
PORT_TO_PORT = -1  # the other boat draws left, passing down our port side
STARBOARD_TO_STARBOARD = 1
# Cost weights of the candidate search (§5), relative to a full-offset turn costing 1.
PORT_TURN_EXTRA = 1.0  # a port turn costs twice a starboard one (COLREGS starboard preference)
STICKINESS = 0.2  # per full-range change from the previous target: no flip-flopping
SIDE_PENALTY_CROSSING = 0.5  # give-way crossing ahead of the stand-on boat (Rule 15)
SIDE_PENALTY_OTHER = 0.1  # any other pass with the other boat drawing right
STAND_ON_PENALTY = 2.0  # per safe distance lost against a boat that gives way to us
# An encounter is entered only with its CPA inside this share of the horizon, not at the
# horizon's end, where the clamped CPA moves with every metre the boats close (§7).
ENTRY_HORIZON_FRACTION = 0.9
# Fence prediction: own track sampled at these fractions of the horizon (§9).
FENCE_SAMPLES = (1.0 / 3.0, 2.0 / 3.0, 1.0)
# Candidates checked against the other nearby boats at once, best first (§5).
VETO_CHUNK = 12
# Best effort ranks clearances in steps of this, so that a slower candidate wins a near tie.
BEST_EFFORT_STEP_M = 0.1
_EPS = 1e-9


# ---- configuration ----------------------------------------------------------------------------


@dataclass(frozen=True)
class SeparationConfig:
    """`separation:` in a fleet file or a scenario (docs/separation.md §12)."""

    enabled: bool = True
    # The distance kept from every other boat: metres, or hull lengths of the larger boat.
    safe_distance_m: float | None = num(default=None, gt=0.0, max=10_000.0, unit="m")
    safe_distance_hulls: float = num(default=2.5, gt=0.0, max=100.0, unit="hull lengths")
    # Prediction horizon; unset: factor * (time to turn 90 deg + time to stop), clamped (§2).
    horizon_s: float | None = num(default=None, gt=0.0, max=600.0, unit="s")
    horizon_factor: float = num(default=1.5, gt=0.0, max=10.0)
    horizon_min_s: float = num(default=10.0, gt=0.0, max=600.0, unit="s")
    horizon_max_s: float = num(default=180.0, gt=0.0, max=600.0, unit="s")
    # Enter below R, leave above R * (1 + hysteresis) or once the threat is past (§7).
    hysteresis: float = num(default=0.3, min=0.0, max=5.0)
    # Uncertainty radius = 2 * gnss_accuracy_m + uncertainty_growth_mps * sample age (§3).
    gnss_accuracy_m: float = num(default=0.5, min=0.0, max=100.0, unit="m")
    uncertainty_growth_mps: float = num(default=0.5, min=0.0, max=50.0, unit="m/s")
    # Neighbour data: stale (reported, still extrapolated) and dropped (forgotten) (§10).
    stale_after_s: float = num(default=1.0, gt=0.0, max=600.0, unit="s")
    drop_after_s: float = num(default=10.0, gt=0.0, max=3600.0, unit="s")
    # Blind: no fleet data at all for this long, near a last known neighbour (§10).
    no_data_timeout_s: float = num(default=3.0, gt=0.0, max=600.0, unit="s")
    safe_speed_mps: float = num(default=1.0, min=0.0, max=20.0, unit="m/s")
    blind_range_m: float | None = num(default=None, gt=0.0, max=100_000.0, unit="m")
    # Envelope of the command (§8).
    max_heading_offset_rad: float = num(default=math.pi / 2.0, gt=0.0, max=2.5, unit="rad")
    max_offset_rate_rad_s: float = num(default=0.35, gt=0.0, max=5.0, unit="rad/s")
    turn_rate_share: float = num(default=0.8, gt=0.0, max=1.0)  # of the achievable turn rate
    turn_rate_rad_s: float = num(default=0.3, gt=0.0, max=5.0, unit="rad/s")  # if none given
    min_speed_mps: float = num(default=0.0, min=0.0, max=20.0, unit="m/s")
    # Encounter rule (§4).
    head_on_deg: float = num(default=15.0, gt=0.0, max=60.0, unit="deg")
    keep_side_fraction: float = num(default=0.25, min=0.0, max=10.0)
    # Candidate grid (§5): offsets every offset_step_deg, speeds u_d * (1 - k / speed_steps).
    offset_step_deg: float = num(default=7.5, min=1.0, max=45.0, unit="deg")
    speed_steps: int = integer(default=4, min=1, max=20)
    # Re-plan at most this often, and at once whenever the encounters change (§5); 0: every tick.
    replan_interval_s: float = num(default=0.25, min=0.0, max=5.0, unit="s")

    def __post_init__(self) -> None:
        if self.drop_after_s < self.stale_after_s:
            raise ValueError(
                f"drop_after_s: must be >= stale_after_s ({self.stale_after_s:g} s)"
                f" (got {self.drop_after_s:g}) [s]"
            )
        if self.horizon_max_s < self.horizon_min_s:
            raise ValueError(
                f"horizon_max_s: must be >= horizon_min_s ({self.horizon_min_s:g} s)"
                f" (got {self.horizon_max_s:g}) [s]"
            )

    def pair_safe_distance_m(self, length_a_m: float, length_b_m: float) -> float:
        """The safe distance between two hulls (docs/separation.md §3)."""
        if self.safe_distance_m is not None:
            return self.safe_distance_m
        return self.safe_distance_hulls * max(length_a_m, length_b_m)

    def horizon_for(self, speed_mps: float, turn_rate_rad_s: float, decel_mps2: float) -> float:
        """Prediction horizon (docs/separation.md §2)."""
        if self.horizon_s is not None:
            return self.horizon_s
        t_turn_s = (0.5 * math.pi) / max(turn_rate_rad_s, 1e-3)
        t_stop_s = max(speed_mps, 0.0) / max(decel_mps2, 1e-3)
        h = self.horizon_factor * (t_turn_s + t_stop_s)
        return min(max(h, self.horizon_min_s), self.horizon_max_s)


# ---- inputs and outputs -----------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Neighbour:
    """What this boat knows of another: its state at fleet time t_s, in our local NED frame."""

    boat_id: str
    t_s: float
    x_m: float
    y_m: float
    course_rad: float  # course over ground
    speed_mps: float  # ground speed
    length_m: float | None = None  # hull length; unknown: our own
    manoeuvring: bool = True  # engaged and running this layer (not failsafe, not stopped)


def neighbour_from_sample(
    sample: PeerSample, frame: LocalFrame, length_m: float | None = None
) -> Neighbour:
    """A peer sample in our local frame. Convert once per received sample, not per tick: the
    geodetic conversion costs about 12 us (onboard.core.geo)."""
    x_m, y_m = frame.to_ned(sample.lat_deg, sample.lon_deg)
    flags = StatusFlags(sample.flags)
    manoeuvring = bool(flags & StatusFlags.ENGAGED) and not (
        flags & (StatusFlags.FAILSAFE | StatusFlags.PATH_COMPLETE)
    )
    return Neighbour(
        sample.boat_id,
        sample.t_fleet_s,
        x_m,
        y_m,
        sample.heading_rad,
        sample.speed_mps,
        length_m,
        manoeuvring,
    )


@dataclass(frozen=True, slots=True)
class FenceLimit:
    """The fence as the separation layer sees it: signed distance (+ inside) and its margin."""

    signed_distance: Callable[[float, float], float]
    margin_m: float


@dataclass(frozen=True, slots=True)
class SeparationInput:
    """One tick's inputs (docs/separation.md §13)."""

    nav: NavState  # own pivot-point state, local NED
    psi_d_rad: float  # the heading path following / the fence wants, before the offset
    u_d_mps: float  # the speed it wants (mission, formation or fence), before the cap
    neighbours: Iterable[Neighbour] = ()  # newest state of any fleet boats (any subset)
    # The path's own course here (Autopilot.path_tangent_rad); None: psi_d_rad. Predictions
    # run along it, not along psi_d, whose line-of-sight correction is transient (§2).
    path_course_rad: float | None = None
    # Our offset from the path, + to starboard of it (TickOutput.y_e_m): the motion path
    # following wants starts from the path, where line of sight is taking the boat (§2).
    cross_track_m: float = 0.0
    r_max_rad_s: float | None = None  # achievable turn rate now (TorqueBudget.r_max)
    accel_limit_mps2: float = 0.5  # ControlConfig.accel_limit_mps2
    fence: FenceLimit | None = None
    fence_commanding: bool = False  # the fence guard has the helm: only slow down (§9)


@dataclass(frozen=True, slots=True)
class SeparationCommand:
    """Enters the autopilot tick beside a FenceCommand (docs/separation.md §13)."""

    heading_offset_rad: float  # added to the desired heading (+ = starboard)
    offset_rate_rad_s: float  # its rate, added to the desired heading's rate
    speed_cap_mps: float | None  # the commanded speed is min(speed, cap)

    def apply(
        self, psi_d_rad: float, psi_d_dot_rad_s: float, u_mps: float
    ) -> tuple[float, float, float]:
        """(psi_d, psi_d_dot, u) -> the same with the offset added and the speed capped."""
        u = u_mps if self.speed_cap_mps is None else min(u_mps, self.speed_cap_mps)
        return (
            wrap(psi_d_rad + self.heading_offset_rad),
            psi_d_dot_rad_s + self.offset_rate_rad_s,
            u,
        )


@dataclass(frozen=True, slots=True)
class SeparationOutput:
    """One tick's result: the command, why, and what to record (docs/separation.md §13)."""

    state: State
    heading_offset_rad: float  # rate-limited, added to the desired heading
    offset_rate_rad_s: float
    speed_cap_mps: float | None  # rate-limited; None: no cap
    target_offset_rad: float  # the resolution the command is moving towards
    target_speed_mps: float | None
    avoiding: str | None  # the boat being avoided (the worst threat)
    cpa_m: float | None  # its CPA [m] and TCPA [s] along the path's motion
    tcpa_s: float | None
    role: Role | None  # our role towards it
    min_cpa_m: float  # smallest predicted CPA over all boats along our actual motion (inf: none)
    min_cpa_boat: str | None
    safe_distance_m: float  # to min_cpa_boat (or our own hulls' if none)
    horizon_s: float
    threats: tuple[str, ...]  # every boat in an encounter with us, sorted
    stale: tuple[str, ...]  # neighbours whose data is stale, sorted
    events: tuple[str, ...]  # STATUSTEXT lines, each once, on entry and exit
    # The events that are warnings (entering avoidance, going blind); the rest are notices.
    warnings: tuple[str, ...]
    replanned: bool  # the candidate search ran this tick (§5)

    @property
    def command(self) -> SeparationCommand | None:
        """None when there is nothing to change (no offset, no cap)."""
        if self.heading_offset_rad == 0.0 and self.speed_cap_mps is None:
            return None
        return SeparationCommand(
            self.heading_offset_rad, self.offset_rate_rad_s, self.speed_cap_mps
        )


# ---- prediction (docs/separation.md §2) -------------------------------------------------------


def cpa(
    px_m: float, py_m: float, vx_mps: float, vy_mps: float, horizon_s: float
) -> tuple[float, float]:
    """CPA distance and TCPA of the relative track p + v t over t in [0, horizon] (§2).

    p: the other boat's position minus ours, v: its velocity minus ours.
    """
    v2 = vx_mps * vx_mps + vy_mps * vy_mps
    t = -(px_m * vx_mps + py_m * vy_mps) / max(v2, 1e-12)
    t = min(max(t, 0.0), horizon_s)
    return math.hypot(px_m + vx_mps * t, py_m + vy_mps * t), t


def cpa_arrays(
    px_m: FloatArray, py_m: FloatArray, vx_mps: FloatArray, vy_mps: FloatArray, horizon_s: float
) -> tuple[FloatArray, FloatArray]:
    """`cpa` elementwise (any broadcastable shapes) (§2)."""
    v2 = np.maximum(vx_mps * vx_mps + vy_mps * vy_mps, 1e-12)
    t = np.minimum(np.maximum(-(px_m * vx_mps + py_m * vy_mps) / v2, 0.0), horizon_s)
    return np.hypot(px_m + vx_mps * t, py_m + vy_mps * t), t


ComplexArray = npt.NDArray[np.complex128]


def _cpa_complex(
    p: ComplexArray, w: ComplexArray, horizon_s: float
) -> tuple[FloatArray, FloatArray]:
    """`cpa` on complex vectors x + iy: relative position p, relative velocity w (§2)."""
    wc = w.conjugate()
    t = -(p * wc).real / np.maximum((w * wc).real, 1e-12)
    t = np.minimum(np.maximum(t, 0.0), horizon_s)
    return np.abs(p + w * t), t


def _cpa_two_segment(
    p: ComplexArray,
    w0: ComplexArray,
    w1: ComplexArray,
    tau_s: FloatArray,
    horizon_s: float,
) -> tuple[FloatArray, FloatArray]:
    """CPA and side of each candidate (rows) against each boat (columns) (§2).

    p: the boats' positions relative to ours (J,); w0: their velocities relative to our present
    one (J,), held until tau (K, 1, clipped to the horizon); w1: relative to each candidate's
    velocity (K, J) after.
    The side is the sign of the bearing rate on the segment holding the CPA (§4).
    """
    tau_s = np.minimum(tau_s, horizon_s)
    w0c = w0.conjugate()
    t0 = -(p * w0c).real / np.maximum((w0 * w0c).real, 1e-12)
    t0 = np.minimum(np.maximum(t0, 0.0), tau_s)
    d0 = np.abs(p + w0 * t0)
    q = p + w0 * tau_s
    w1c = w1.conjugate()
    t1 = -(q * w1c).real / np.maximum((w1 * w1c).real, 1e-12)
    t1 = np.minimum(np.maximum(t1, 0.0), horizon_s - tau_s)
    d1 = np.abs(q + w1 * t1)
    first = d0 <= d1
    # Bearing rate sign: Im(conj(p) w) = px wy - py wx, the same on a whole segment.
    cross = np.where(first, (p.conjugate() * w0).imag, (q.conjugate() * w1).imag)
    return np.where(first, d0, d1), np.where(cross < 0.0, -1.0, 1.0)


# ---- encounters (docs/separation.md §4) -------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Encounter:
    """A pair's encounter, computed in the canonical order (lower boat id first)."""

    kind: Kind
    role_first: Role
    role_second: Role
    side: int  # PORT_TO_PORT or STARBOARD_TO_STARBOARD: the pass a mutual encounter makes


def classify_encounter(
    first: tuple[float, float, float, float],
    second: tuple[float, float, float, float],
    *,
    head_on_rad: float,
    keep_side_m: float,
    first_manoeuvring: bool = True,
    second_manoeuvring: bool = True,
) -> Encounter:
    """Roles of two boats, each given as (x, y, vx, vy) ground state (§4).

    Call it with the lower boat id first: both boats then evaluate the same expression on the
    same numbers, so they agree on the roles whenever they agree on the states.
    """
    x1, y1, vx1, vy1 = first
    x2, y2, vx2, vy2 = second
    dx, dy = x2 - x1, y2 - y1
    rvx, rvy = vx2 - vx1, vy2 - vy1
    # The side: the sign of the bearing rate, the same seen from either boat (§4).
    cross = dx * rvy - dy * rvx
    t = max(-(dx * rvx + dy * rvy) / max(rvx * rvx + rvy * rvy, 1e-12), 0.0)
    miss = math.hypot(dx + rvx * t, dy + rvy * t)
    side = STARBOARD_TO_STARBOARD if cross > 0.0 and miss >= keep_side_m else PORT_TO_PORT
    if not (first_manoeuvring and second_manoeuvring):
        if not first_manoeuvring and not second_manoeuvring:
            return Encounter("not-under-command", "give-way", "give-way", side)
        if first_manoeuvring:
            return Encounter("not-under-command", "give-way", "stand-on", side)
        return Encounter("not-under-command", "stand-on", "give-way", side)
    s1, s2 = math.hypot(vx1, vy1), math.hypot(vx2, vy2)
    if s1 < STATIONARY_MPS or s2 < STATIONARY_MPS:
        if s1 < STATIONARY_MPS and s2 < STATIONARY_MPS:
            return Encounter("stationary", "mutual", "mutual", side)
        if s2 < STATIONARY_MPS:
            return Encounter("stationary", "give-way", "stand-on", side)
        return Encounter("stationary", "stand-on", "give-way", side)
    chi1, chi2 = math.atan2(vy1, vx1), math.atan2(vy2, vx2)
    b12 = wrap(math.atan2(dy, dx) - chi1)  # where the second boat is, off the first's course
    b21 = wrap(math.atan2(-dy, -dx) - chi2)
    second_astern, first_astern = abs(b12) > OVERTAKING_RAD, abs(b21) > OVERTAKING_RAD
    if second_astern != first_astern:  # Rule 13: the boat coming up from astern keeps clear
        if second_astern:
            return Encounter("overtaking", "stand-on", "give-way", side)
        return Encounter("overtaking", "give-way", "stand-on", side)
    if second_astern:
        return Encounter("passing", "mutual", "mutual", side)
    reciprocal = abs(wrap(chi2 - chi1 - math.pi)) < head_on_rad
    if reciprocal and abs(b12) < 0.5 * math.pi and abs(b21) < 0.5 * math.pi:
        return Encounter("head-on", "mutual", "mutual", side)  # Rule 14
    if (b12 >= 0.0) != (b21 >= 0.0):  # Rule 15: give way to the boat on your starboard side
        if b12 >= 0.0:
            return Encounter("crossing", "give-way", "stand-on", side)
        return Encounter("crossing", "stand-on", "give-way", side)
    return Encounter("passing", "mutual", "mutual", side)  # each has the other on the same side


# ---- formation check (docs/separation.md §11) -------------------------------------------------


def slots_too_close(offsets: Mapping[str, tuple[float, float]], safe_m: float) -> str | None:
    """One line naming the closest two slots if they are nearer than `safe_m`, else None.

    `offsets`: boat -> (along_m, lateral_m) of its slot (any consistent frame in metres).
    """
    names = sorted(offsets)
    worst: tuple[float, str, str] | None = None
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            d = math.hypot(offsets[a][0] - offsets[b][0], offsets[a][1] - offsets[b][1])
            if worst is None or d < worst[0]:
                worst = (d, a, b)
    if worst is None or worst[0] >= safe_m:
        return None
    d, a, b = worst
    return (
        f"slots {a} and {b} are {d:.2f} m apart, closer than the separation distance"
        f" {safe_m:.2f} m (separation.safe_distance_m / safe_distance_hulls)"
    )


# ---- the layer --------------------------------------------------------------------------------

# A track is one tuple per neighbour, laid out so that a tick's array of them views as complex:
# (x + iy, vx + ivy, t + 0i). What changes only with the fleet is kept apart (_Static).
_X, _Y, _VX, _VY, _T = range(5)
_TRACK_FLOATS = 6
# Encounter codes of the candidate search's columns (§5).
_STAND_ON, _MUTUAL, _GIVE_WAY = 1, 2, 3
_ROLE_CODE: dict[Role, int] = {"stand-on": _STAND_ON, "mutual": _MUTUAL, "give-way": _GIVE_WAY}


@dataclass(frozen=True, slots=True)
class _Ghost:
    """Where a dropped neighbour was last predicted, for the blind case (§10)."""

    x_m: float
    y_m: float
    speed_mps: float
    radius_m: float
    length_m: float


@dataclass(frozen=True, slots=True)
class _Threat:
    kind: Kind
    role: Role
    side: int
    # The other boat's velocity when the encounter began. In a mutual encounter both boats plan
    # against the other's intent, not against its avoiding manoeuvre, and a stand-on boat holds
    # the encounter until past, whatever the give-way boat does (§7).
    v_mps: complex


@dataclass(frozen=True, slots=True)
class _Static:
    """A neighbour's hull and status: its safe distance plus the age-free radius (§3)."""

    r0_m: float
    manoeuvring: bool
    length_m: float


@dataclass(frozen=True, slots=True)
class _Plan:
    course_offset_rad: float  # from the reference course (§5)
    speed_mps: float


@dataclass(frozen=True, slots=True)
class _View:
    """This tick's picture of the others, in sorted id order; vectors as x + iy (§2, §3)."""

    ids: list[str]
    p: ComplexArray  # position relative to ours
    q: ComplexArray  # relative to our point on the path
    v: ComplexArray  # ground velocity
    r_safe: FloatArray  # safe distance plus uncertainty radius
    manoeuvring: FloatArray


class SeparationLayer:
    """What persists between ticks: tracks, encounters, the rate-limited command. No I/O."""

    def __init__(self, cfg: SeparationConfig, own_id: str, own_length_m: float) -> None:
        if not (math.isfinite(own_length_m) and own_length_m > 0.0):
            raise ValueError(f"own_length_m: must be > 0 (got {own_length_m!r}) [m]")
        self.cfg = cfg
        self.own_id = own_id
        self.own_length_m = own_length_m
        self._tracks: dict[str, tuple[float, float, float, float, float, float]] = {}
        self._static: dict[str, _Static] = {}
        self._r0_m: dict[float | None, float] = {}
        # Sorted ids and the static columns, rebuilt only when the fleet or a status changes.
        self._ids: list[str] = []
        self._index: dict[str, int] = {}
        self._static_r0 = np.zeros(0)
        self._static_man = np.zeros(0)
        self._static_dirty = True
        self._ghosts: dict[str, _Ghost] = {}
        self._threats: dict[str, _Threat] = {}
        self._threat_version = 0  # +1 whenever an encounter begins or ends
        self._stale: set[str] = set()
        self._t_last_s: float | None = None
        self._last_data_s: float | None = None
        self._blind = False
        self._off_path = False  # predictions from the boat along guidance's heading (§2)
        self._warnings: list[str] = []  # this tick's events that are warnings
        self._offset_rad = 0.0
        self._cap_mps: float | None = None
        self._plan: _Plan | None = None
        self._plan_t_s = -math.inf
        self._plan_key: tuple[object, ...] = ()
        # The candidate grid (§5): every offset with every speed fraction, the null first.
        n = max(1, round(cfg.max_heading_offset_rad / math.radians(cfg.offset_step_deg)))
        offsets = np.linspace(-cfg.max_heading_offset_rad, cfg.max_heading_offset_rad, 2 * n + 1)
        offsets = offsets[np.argsort(np.abs(offsets), kind="stable")]
        offsets[0] = 0.0
        fractions = 1.0 - np.arange(cfg.speed_steps + 1, dtype=float) / cfg.speed_steps
        self._grid_d = np.repeat(offsets, len(fractions))
        self._grid_f = np.tile(fractions, len(offsets))
        self._grid_rot = np.exp(1j * self._grid_d)
        # Cost of each candidate before the encounters' terms (§5).
        self._grid_cost = np.abs(self._grid_d) / cfg.max_heading_offset_rad * np.where(
            self._grid_d < 0.0, 1.0 + PORT_TURN_EXTRA, 1.0
        ) + (1.0 - self._grid_f)
        # With the fence commanding: speed only (§9).
        self._slow_d = np.zeros(len(fractions))
        self._slow_f = fractions
        self._slow_rot = np.ones(len(fractions), dtype=complex)
        self._slow_cost = 1.0 - fractions

    # ---- tracks -------------------------------------------------------------------------------

    def _ingest(self, neighbours: Iterable[Neighbour]) -> None:
        tracks, static = self._tracks, self._static
        cos, sin = math.cos, math.sin
        newest = self._last_data_s
        for n in neighbours:
            boat = n.boat_id
            old = tracks.get(boat)
            if (old is not None and n.t_s <= old[_T]) or boat == self.own_id:
                continue
            v = n.speed_mps
            tracks[boat] = (n.x_m, n.y_m, v * cos(n.course_rad), v * sin(n.course_rad), n.t_s, 0.0)
            st = static.get(boat)
            length = self.own_length_m if n.length_m is None else n.length_m
            if st is None or st.manoeuvring != n.manoeuvring or st.length_m != length:
                r0 = self._r0_m.get(n.length_m)
                if r0 is None:
                    r0 = self._r0_m[n.length_m] = self._base_radius_m(n.length_m)
                static[boat] = _Static(r0, n.manoeuvring, length)
                self._static_dirty = True
                self._ghosts.pop(boat, None)
            if newest is None or n.t_s > newest:
                newest = n.t_s
        self._last_data_s = newest

    def _base_radius_m(self, length_m: float | None) -> float:
        """The pair's safe distance plus the age-independent part of the radius (§3)."""
        other = self.own_length_m if length_m is None else length_m
        return self.cfg.pair_safe_distance_m(self.own_length_m, other) + self._radius_m(0.0)

    def _radius_m(self, age_s: float) -> float:
        """Uncertainty radius of a neighbour's predicted position (docs/separation.md §3)."""
        cfg = self.cfg
        return 2.0 * cfg.gnss_accuracy_m + cfg.uncertainty_growth_mps * max(age_s, 0.0)

    def _age_tracks(self, t_s: float, events: list[str]) -> None:
        cfg = self.cfg
        for boat, tr in list(self._tracks.items()):
            age = t_s - tr[_T]
            if age > cfg.drop_after_s:
                # Keep where it was last predicted: the blind case still needs it (§10).
                self._ghosts[boat] = _Ghost(
                    tr[_X] + tr[_VX] * cfg.drop_after_s,
                    tr[_Y] + tr[_VY] * cfg.drop_after_s,
                    math.hypot(tr[_VX], tr[_VY]),
                    self._radius_m(cfg.drop_after_s),
                    self._static[boat].length_m,
                )
                del self._tracks[boat]
                del self._static[boat]
                self._static_dirty = True
                self._stale.discard(boat)
                events.append(f"sep: {boat} dropped (no data for {age:.1f} s)")
                if self._threats.pop(boat, None) is not None:
                    self._threat_version += 1
                    events.append(f"avoid: clear of {boat} (dropped)")
            elif age > cfg.stale_after_s:
                if boat not in self._stale:
                    self._stale.add(boat)
                    events.append(f"sep: {boat} stale (no data for {age:.1f} s)")
            else:
                self._stale.discard(boat)

    def _view(
        self, t_s: float, inp: SeparationInput, path_dir: complex, e_m: float, events: list[str]
    ) -> _View:
        """Every track extrapolated to now, relative to us (§2), with its radius (§3)."""
        cfg = self.cfg
        nav = inp.nav
        if self._static_dirty:
            self._ids = sorted(self._tracks)
            self._index = {b: i for i, b in enumerate(self._ids)}
            self._static_r0 = np.array([self._static[b].r0_m for b in self._ids])
            self._static_man = np.array([float(self._static[b].manoeuvring) for b in self._ids])
            self._static_dirty = False
        ids = self._ids
        tracks = self._tracks
        flat = itertools.chain.from_iterable([tracks[b] for b in ids])
        a = np.fromiter(flat, float, _TRACK_FLOATS * len(ids)).view(np.complex128)
        a = a.reshape(len(ids), _TRACK_FLOATS // 2)
        age = t_s - a[:, 2].real
        if len(ids) and (self._stale or age.max() > cfg.stale_after_s):
            self._age_tracks(t_s, events)
            if self._static_dirty:
                return self._view(t_s, inp, path_dir, e_m, events)
        v = a[:, 1]
        p = a[:, 0] + v * age - complex(nav.x_m, nav.y_m)
        r_safe = self._static_r0 + cfg.uncertainty_growth_mps * np.maximum(age, 0.0)
        # Our point on the path is e_m to port of us (the path's starboard normal is i * dir).
        q = p if e_m == 0.0 else p + 1j * path_dir * e_m
        return _View(ids, p, q, v, r_safe, self._static_man)

    # ---- the tick -----------------------------------------------------------------------------

    def update(self, t_s: float, inp: SeparationInput) -> SeparationOutput:
        """One tick (docs/separation.md §13)."""
        cfg = self.cfg
        dt = 0.0 if self._t_last_s is None else t_s - self._t_last_s
        dt = dt if 0.0 < dt <= MAX_STEP_S else 0.0
        self._t_last_s = t_s
        events: list[str] = []
        self._warnings = []
        self._ingest(inp.neighbours)

        nav = inp.nav
        u_d = max(inp.u_d_mps, 0.0)
        r_max = inp.r_max_rad_s if inp.r_max_rad_s is not None else cfg.turn_rate_rad_s
        r_turn = max(cfg.turn_rate_share * r_max, 1e-3)
        accel = max(inp.accel_limit_mps2, 1e-3)
        chi_ref, e_m = self._reference(inp)
        path_dir = complex(math.cos(chi_ref), math.sin(chi_ref))
        v_act = complex(nav.vg_x_mps, nav.vg_y_mps)
        v_nom = u_d * path_dir + complex(nav.current_x_mps, nav.current_y_mps)  # §2
        horizon = cfg.horizon_for(max(abs(v_act), abs(v_nom)), r_turn, accel)

        view = self._view(t_s, inp, path_dir, e_m, events)
        n = len(view.ids)
        # Along our actual motion for the record, along the nominal one for the decision (§7).
        both_c, both_t = _cpa_complex(
            np.concatenate((view.p, view.q)),
            np.concatenate((view.v - v_act, view.v - v_nom)),
            horizon,
        )
        cpa_act, cpa_nom, tcpa_nom = both_c[:n], both_c[n:], both_t[n:]
        if n:
            k = int(cpa_act.argmin())
            min_cpa, min_boat, min_safe = float(cpa_act[k]), view.ids[k], float(view.r_safe[k])
        else:
            min_cpa, min_boat, min_safe = math.inf, None, self._base_radius_m(None)

        if cfg.enabled:
            self._update_threats(view, cpa_nom, tcpa_nom, nav, v_nom, horizon, events)
            blind = self._blind_check(t_s, nav, abs(v_nom), horizon, view)
        else:
            for boat in sorted(self._threats):
                events.append(f"avoid: clear of {boat} (disabled)")
                self._threat_version += 1
            self._threats.clear()
            blind = False
        if blind != self._blind:
            text = self._blind_event(blind, t_s, nav, view)
            events.append(text)
            if blind:
                self._warnings.append(text)
            self._blind = blind

        # Resolution (§5) and the blind slow-down (§10).
        target_off, target_speed = 0.0, u_d
        replanned = False
        if cfg.enabled and any(th.role != "stand-on" for th in self._threats.values()):
            key = (inp.fence_commanding, self._threat_version)
            plan = self._plan
            if (
                plan is None
                or key != self._plan_key
                or not 0.0 <= t_s - self._plan_t_s < cfg.replan_interval_s
            ):
                plan = self._plan = self._search(inp, view, horizon, r_turn, accel, chi_ref)
                self._plan_t_s, self._plan_key, replanned = t_s, key, True
            target_speed = min(plan.speed_mps, u_d)
            if plan.course_offset_rad != 0.0:
                # Hold the chosen course against line of sight's pull back to the path (§5).
                target_off = wrap(chi_ref + plan.course_offset_rad - inp.psi_d_rad)
                lim = cfg.max_heading_offset_rad
                target_off = min(max(target_off, -lim), lim)
        else:
            self._plan = None
        if blind:
            target_speed = min(target_speed, cfg.safe_speed_mps)
        cap_target = None if target_speed >= u_d else target_speed

        # Envelope (§8): the offset and the cap move towards the target at bounded rates.
        off_old = self._offset_rad
        if inp.fence_commanding:
            target_off = self._offset_rad = 0.0  # the fence's heading is not ours to change (§9)
        else:
            step = min(cfg.max_offset_rate_rad_s, r_turn) * dt
            self._offset_rad += min(max(target_off - self._offset_rad, -step), step)
        off_rate = (self._offset_rad - off_old) / dt if dt > 0.0 else 0.0
        self._rate_limit_cap(cap_target, u_d, nav.u_mps, accel * dt)

        state: State = "blind" if blind else ("avoiding" if self._threats else "clear")
        worst = self._worst(cpa_nom)
        w_cpa = w_tcpa = None
        w_role: Role | None = None
        if worst is not None:
            w_cpa, w_tcpa = float(cpa_nom[worst]), float(tcpa_nom[worst])
            w_role = self._threats[view.ids[worst]].role
        return SeparationOutput(
            state=state,
            heading_offset_rad=self._offset_rad,
            offset_rate_rad_s=off_rate,
            speed_cap_mps=self._cap_mps,
            target_offset_rad=target_off,
            target_speed_mps=cap_target,
            avoiding=None if worst is None else view.ids[worst],
            cpa_m=w_cpa,
            tcpa_s=w_tcpa,
            role=w_role,
            min_cpa_m=min_cpa,
            min_cpa_boat=min_boat,
            safe_distance_m=min_safe,
            horizon_s=horizon,
            threats=tuple(sorted(self._threats)),
            stale=tuple(sorted(self._stale)),
            events=tuple(events),
            warnings=tuple(self._warnings),
            replanned=replanned,
        )

    def _reference(self, inp: SeparationInput) -> tuple[float, float]:
        """(course the predictions and the candidates run along, cross-track offset they start
        from) (§2, §5). Near the path: the path's course from our point on the path, which
        the line-of-sight transients do not swing. Off it (forming up, rejoining, more than a
        safe distance out) the path's course says nothing about where the boat goes: guidance's
        heading from the boat itself. Under a fence command: the fence's heading. Which of the
        two is decided only while no encounter is on (§7): the avoidance's own offset takes the
        boat off its path, and switching the prediction then would make the encounter flicker."""
        if inp.fence_commanding or inp.path_course_rad is None:
            return inp.psi_d_rad, 0.0
        if not self._threats:
            self._off_path = abs(inp.cross_track_m) > self._base_radius_m(None)
        if self._off_path:
            return inp.psi_d_rad, 0.0
        return inp.path_course_rad, inp.cross_track_m

    def _rate_limit_cap(
        self, cap_target: float | None, u_d: float, u_now: float, step_mps: float
    ) -> None:
        if cap_target is not None:
            if self._cap_mps is None:
                self._cap_mps = max(u_d, u_now)  # start from the speed the boat has
            if cap_target < self._cap_mps:
                self._cap_mps = max(cap_target, self._cap_mps - step_mps)
            else:
                self._cap_mps = min(cap_target, self._cap_mps + step_mps)
        elif self._cap_mps is not None:
            self._cap_mps += step_mps
            if self._cap_mps >= u_d:
                self._cap_mps = None

    def _worst(self, cpa_nom: FloatArray) -> int | None:
        """The threat the record names: the closest one we act on, else the closest at all."""
        if not self._threats:
            return None
        best: tuple[int, float, int] | None = None
        for boat, th in self._threats.items():
            i = self._index[boat]
            key = (0 if th.role != "stand-on" else 1, float(cpa_nom[i]), i)
            if best is None or key < best:
                best = key
        return None if best is None else best[2]

    # ---- encounters (§4, §7) ------------------------------------------------------------------

    def _update_threats(
        self,
        view: _View,
        cpa_nom: FloatArray,
        tcpa_nom: FloatArray,
        nav: NavState,
        v_nom: complex,
        horizon: float,
        events: list[str],
    ) -> None:
        cfg = self.cfg
        threats = self._threats
        ids = view.ids
        r_safe = view.r_safe
        below = (cpa_nom < r_safe).tolist()
        entering = [i for i, hit in enumerate(below) if hit and ids[i] not in threats]
        for i in [self._index[b] for b in threats] + entering:
            boat = ids[i]
            c, t = float(cpa_nom[i]), float(tcpa_nom[i])
            th = threats.get(boat)
            if th is not None:
                if th.role != "give-way":
                    q, w = complex(view.q[i]), th.v_mps - v_nom
                    c, t = cpa(q.real, q.imag, w.real, w.imag, horizon)
                # Leave once past, or when the path's own motion clears it with margin within
                # the horizon. A CPA clamped at the horizon's end says nothing about clearing:
                # slowing down (the resolution itself) pushes it out of the horizon (§7).
                clear_within = c >= float(r_safe[i]) * (1.0 + cfg.hysteresis) and t < horizon
                if clear_within or t <= 0.0:
                    del threats[boat]
                    self._threat_version += 1
                    events.append(f"avoid: clear of {boat}")
            elif 0.0 < t <= ENTRY_HORIZON_FRACTION * horizon:
                p, v = complex(view.p[i]), complex(view.v[i])
                own = (nav.x_m, nav.y_m, nav.vg_x_mps, nav.vg_y_mps)
                other = (nav.x_m + p.real, nav.y_m + p.imag, v.real, v.imag)
                safe_m = cfg.pair_safe_distance_m(self.own_length_m, self._static[boat].length_m)
                manoeuvring = bool(view.manoeuvring[i])
                own_first = self.own_id < boat
                enc = classify_encounter(
                    own if own_first else other,
                    other if own_first else own,
                    head_on_rad=math.radians(cfg.head_on_deg),
                    keep_side_m=cfg.keep_side_fraction * safe_m,
                    first_manoeuvring=True if own_first else manoeuvring,
                    second_manoeuvring=manoeuvring if own_first else True,
                )
                role = enc.role_first if own_first else enc.role_second
                threats[boat] = _Threat(enc.kind, role, enc.side, v)
                self._threat_version += 1
                text = f"avoid: {boat} CPA {c:.1f} m in {t:.1f} s ({enc.kind}, {role})"
                events.append(text)
                self._warnings.append(text)

    # ---- resolution (§5, §6, §9) --------------------------------------------------------------

    def _search(
        self,
        inp: SeparationInput,
        view: _View,
        horizon: float,
        r_turn: float,
        accel: float,
        chi_ref: float,
    ) -> _Plan:
        cfg = self.cfg
        nav = inp.nav
        u_d = max(inp.u_d_mps, 0.0)
        if inp.fence_commanding:
            d_k, f_k, rot, cost = self._slow_d, self._slow_f, self._slow_rot, self._slow_cost
        else:
            d_k, f_k, rot, cost = self._grid_d, self._grid_f, self._grid_rot, self._grid_cost
        cost = cost.copy()
        null = 0  # zero offset at full speed comes first in both grids
        s_k = np.maximum(f_k * u_d, min(cfg.min_speed_mps, u_d))
        path_dir = complex(math.cos(chi_ref), math.sin(chi_ref))
        v_c = s_k * rot * path_dir + complex(nav.current_x_mps, nav.current_y_mps)
        v_act = complex(nav.vg_x_mps, nav.vg_y_mps)
        # Time to reach each candidate from the present motion, halved: a linear ramp of the
        # velocity ends where a switch at its midpoint would (§2).
        turn = np.abs(np.mod(wrap(chi_ref - nav.psi_rad) + d_k + math.pi, 2.0 * math.pi) - math.pi)
        tau = 0.5 * (turn / r_turn + np.abs(s_k - max(nav.u_mps, 0.0)) / accel)
        tau = tau[:, None]
        if self._plan is not None:
            cost += STICKINESS * (
                np.abs(d_k - self._plan.course_offset_rad) / cfg.max_heading_offset_rad
                + np.abs(s_k - self._plan.speed_mps) / max(u_d, _EPS)
            )

        # Columns: our encounters (every candidate is scored against them), and the other boats
        # a candidate could reach within the horizon (a veto, checked on the best few only).
        enc: list[int] = []
        code_l: list[int] = []
        side_l: list[float] = []
        pen_l: list[float] = []
        v_o = view.v.copy()
        for i, boat in enumerate(view.ids):
            th = self._threats.get(boat)
            if th is None:
                continue
            enc.append(i)
            code_l.append(_ROLE_CODE[th.role])
            side_l.append(float(th.side))
            if th.role == "mutual":
                v_o[i] = th.v_mps  # the other's intent (§7)
            pen_l.append(
                0.0
                if th.role != "give-way"
                else SIDE_PENALTY_CROSSING
                if th.kind == "crossing"
                else SIDE_PENALTY_OTHER
            )
        a = np.array(enc, dtype=np.intp)
        code = np.array(code_l, dtype=np.int64)
        side, penalty = np.array(side_l), np.array(pen_l)
        r_a = view.r_safe[a]
        target = r_a * (1.0 + cfg.hysteresis)
        p_a, v_a = view.p[a], v_o[a]
        cc, sc = _cpa_two_segment(p_a, v_a - v_act, v_a - v_c[:, None], tau, horizon)
        cc0, sc0 = cc[null], sc[null]

        # Constraints and costs (§5, §6).
        mutual = code == _MUTUAL
        m = np.where(code == _GIVE_WAY, cc - target, np.inf)
        if mutual.any():
            signed = side * sc * cc
            in_sense = signed >= side * sc0 * cc0 - 1e-6
            m = np.where(mutual, np.where(in_sense, signed - target, -np.inf), m)
        margin = np.minimum.reduce(m, axis=1)
        cost += np.add.reduce(np.where(sc > 0.0, penalty, 0.0), axis=1)
        stand_on = code == _STAND_ON
        if stand_on.any():
            lost = np.maximum(cc0 - cc, 0.0) * np.where(stand_on, STAND_ON_PENALTY / r_a, 0.0)
            cost += np.add.reduce(lost, axis=1)
        # Every candidate that clears everything, cheapest first; then the rest, best effort
        # (the fence may refuse the first ones).
        ok = margin >= 0.0
        if not ok.any():
            order = self._best_effort(margin, f_k, cost)
        else:
            idx = np.flatnonzero(ok)
            order = idx[np.argsort(cost[idx], kind="stable")]
            if inp.fence is not None:
                rest = self._best_effort(margin, f_k, cost)
                order = np.concatenate((order, rest[~ok[rest]]))

        # The veto: create no new conflict with a boat we have no encounter with, and make no
        # such near miss worse (§5).
        own_speed = float(s_k.max()) + math.hypot(nav.current_x_mps, nav.current_y_mps)
        near = np.abs(view.p) - view.r_safe <= (own_speed + np.abs(view.v)) * horizon
        near[a] = False
        o = np.flatnonzero(near)
        if len(o):
            p_o, v_oo, r_o = view.p[o], view.v[o], view.r_safe[o]
            w0 = v_oo - v_act
            rows_c = np.concatenate(([null], order[:VETO_CHUNK]))  # the null sets the floor
            co, _ = _cpa_two_segment(p_o, w0, v_oo - v_c[rows_c, None], tau[rows_c], horizon)
            floor = np.minimum(co[0], r_o) - 1e-6
            chunk = rows_c[1:]
            passed = chunk[(co[1:] >= floor).all(axis=1)]
            if len(passed) == 0 and len(order) > len(chunk):
                co, _ = _cpa_two_segment(p_o, w0, v_oo - v_c[:, None], tau, horizon)
                spoil = np.minimum.reduce(co - floor, axis=1)
                passed = order[spoil[order] >= 0.0]
                if len(passed) == 0:
                    # Nothing satisfies both: the worst clearance of either decides.
                    margin = np.minimum(margin, np.where(spoil >= 0.0, np.inf, spoil))
                    passed = self._best_effort(margin, f_k, cost)
            order = passed if len(passed) else order
        k = self._first_inside_fence(order, inp, d_k, v_c, tau[:, 0], horizon, null)
        return _Plan(float(d_k[k]), float(s_k[k]))

    @staticmethod
    def _best_effort(margin: FloatArray, f_k: FloatArray, cost: FloatArray) -> npt.NDArray[np.intp]:
        """Candidates when none clears everything: the largest worst-case clearance first (to
        BEST_EFFORT_STEP_M), then the slowest (more time for the others, less way on: Rule
        8(e)), then the cheapest (§5). The null is candidate 0."""
        steps = np.floor(np.maximum(margin, -1e6) / BEST_EFFORT_STEP_M)
        # Never above the null (doing nothing) with a worse clearance than it has.
        steps = np.where(margin < margin[0], np.minimum(steps, steps[0] - 1.0), steps)
        return np.lexsort((cost, f_k, -steps))

    def _first_inside_fence(
        self,
        order: npt.NDArray[np.intp],
        inp: SeparationInput,
        d_k: FloatArray,
        v_c: ComplexArray,
        tau: FloatArray,
        horizon: float,
        null: int,
    ) -> int:
        """The first candidate in `order` whose predicted track stays in the fence (§9)."""
        fence = inp.fence
        if fence is None:
            return int(order[0])
        nav = inp.nav
        sd = fence.signed_distance

        def worst_sd(k: int) -> float:
            t0 = min(float(tau[k]), horizon)
            x0 = nav.x_m + nav.vg_x_mps * t0
            y0 = nav.y_m + nav.vg_y_mps * t0
            v = complex(v_c[k])
            out = sd(x0, y0)
            for f in FENCE_SAMPLES:
                t = max(f * horizon - t0, 0.0)
                out = min(out, sd(x0 + v.real * t, y0 + v.imag * t))
            return out

        floor: float | None = None
        for k in order:
            k = int(k)
            if d_k[k] == 0.0:
                return k  # slowing on the reference course goes nowhere the path would not
            if floor is None:
                floor = min(fence.margin_m, worst_sd(null))
            if worst_sd(k) >= floor:
                return k
        return null

    # ---- degraded data (§10) ------------------------------------------------------------------

    def _blind_check(
        self, t_s: float, nav: NavState, speed_mps: float, horizon: float, view: _View
    ) -> bool:
        cfg = self.cfg
        if self._last_data_s is None or t_s - self._last_data_s <= cfg.no_data_timeout_s:
            return False
        reach = self._blind_reach(view.r_safe, speed_mps, np.abs(view.v), horizon)
        if bool((np.abs(view.p) < reach).any()):
            return True
        for g in self._ghosts.values():
            r = cfg.pair_safe_distance_m(self.own_length_m, g.length_m) + g.radius_m
            reach_g = self._blind_reach(r, speed_mps, g.speed_mps, horizon)
            if math.hypot(g.x_m - nav.x_m, g.y_m - nav.y_m) < reach_g:
                return True
        return False

    def _blind_reach(
        self,
        r_m: FloatArray | float,
        own_mps: float,
        other_mps: FloatArray | float,
        horizon: float,
    ) -> Any:
        """How near a last known neighbour counts as in range when blind (§10)."""
        if self.cfg.blind_range_m is not None:
            return r_m + self.cfg.blind_range_m
        return r_m + (own_mps + other_mps) * horizon

    def _blind_event(self, blind: bool, t_s: float, nav: NavState, view: _View) -> str:
        cfg = self.cfg
        if not blind:
            fresh = self._last_data_s is not None and (
                t_s - self._last_data_s <= cfg.no_data_timeout_s
            )
            return "blind: fleet data back" if fresh else "blind: clear of the last known boats"
        near: tuple[float, str] | None = None
        for i, boat in enumerate(view.ids):
            d = float(abs(view.p[i]))
            near = (d, boat) if near is None or d < near[0] else near
        for boat, g in self._ghosts.items():
            d = math.hypot(g.x_m - nav.x_m, g.y_m - nav.y_m)
            near = (d, boat) if near is None or d < near[0] else near
        age = t_s - (self._last_data_s if self._last_data_s is not None else t_s)
        where = "" if near is None else f", {near[1]} last predicted {near[0]:.0f} m away"
        return (
            f"blind: no fleet data for {age:.1f} s{where}: slowing to {cfg.safe_speed_mps:.1f} m/s"
        )
