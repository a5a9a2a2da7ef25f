"""The inter-vessel separation layer (docs/separation.md), pure: in memory, no I/O, no clock."""

from __future__ import annotations

import itertools
import math
import random
from dataclasses import dataclass, field

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from onboard.core.angles import wrap
from onboard.core.estimate import NavState
from onboard.core.geo import GeoDatum, LocalFrame
from onboard.core.peer_codec import PeerSample, StatusFlags
from onboard.core.schema import ConfigError, build
from onboard.core.separation import (
    PORT_TO_PORT,
    STARBOARD_TO_STARBOARD,
    FenceLimit,
    Neighbour,
    SeparationCommand,
    SeparationConfig,
    SeparationInput,
    SeparationLayer,
    SeparationOutput,
    _cpa_two_segment,
    classify_encounter,
    cpa,
    cpa_arrays,
    neighbour_from_sample,
    slots_too_close,
)

FAST = settings(derandomize=True, deadline=None, max_examples=150)
PAPER_L_M = 1.255  # config/vessels/paper-model.yaml
FIELD_L_M = 8.283  # config/vessels/field-boat.yaml


def nav_at(x: float, y: float, course: float, speed: float) -> NavState:
    """A boat moving along its heading at `speed` (no current, no sideslip)."""
    return NavState(
        x, y, course, speed, 0.0, 0.0, speed * math.cos(course), speed * math.sin(course)
    )


def decide(
    cfg: SeparationConfig,
    own_id: str,
    own: tuple[float, float, float, float],
    others: list[tuple[str, float, float, float, float]],
    *,
    length_m: float = PAPER_L_M,
    r_max: float = 5.0,
    accel: float = 10.0,
    fence: FenceLimit | None = None,
    fence_commanding: bool = False,
) -> SeparationOutput:
    """One boat's first decision from its own view: own (x, y, course, speed) and the others'
    (id, x, y, course, speed), all states at t = 0, its path along its present course."""
    x, y, course, speed = own
    layer = SeparationLayer(cfg, own_id, length_m)
    inp = SeparationInput(
        nav_at(x, y, course, speed),
        course,
        speed,
        [Neighbour(b, 0.0, bx, by, bc, bs, length_m) for b, bx, by, bc, bs in others],
        path_course_rad=course,
        r_max_rad_s=r_max,
        accel_limit_mps2=accel,
        fence=fence,
        fence_commanding=fence_commanding,
    )
    return layer.update(0.0, inp)


def commanded_velocity(course: float, speed: float, out: SeparationOutput) -> complex:
    """The velocity the decision asks for: the target offset on the course, the target cap."""
    u = speed if out.target_speed_mps is None else out.target_speed_mps
    return u * complex(
        math.cos(course + out.target_offset_rad), math.sin(course + out.target_offset_rad)
    )


def brute_cpa(p: complex, v: complex, horizon_s: float, n: int = 20001) -> tuple[float, float]:
    t = np.linspace(0.0, horizon_s, n)
    d = np.abs(p + v * t)
    k = int(np.argmin(d))
    return float(d[k]), float(t[k])


# ---- prediction (§2) ------------------------------------------------------------------------


coord = st.floats(-500.0, 500.0, allow_nan=False)
vel = st.floats(-15.0, 15.0, allow_nan=False)


@FAST
@given(coord, coord, vel, vel, st.floats(0.5, 200.0))
def test_cpa_matches_brute_force_sampling(
    px: float, py: float, vx: float, vy: float, horizon: float
) -> None:
    d, t = cpa(px, py, vx, vy, horizon)
    ref_d, _ = brute_cpa(complex(px, py), complex(vx, vy), horizon)
    step = horizon / 20000
    assert 0.0 <= t <= horizon
    # Never above a sampled distance; never below by more than the sampling step allows.
    assert d <= ref_d + 1e-9
    assert d >= ref_d - math.hypot(vx, vy) * step - 1e-9
    # TCPA is where that distance is reached.
    assert math.hypot(px + vx * t, py + vy * t) == pytest.approx(d, abs=1e-9)
    a_d, a_t = cpa_arrays(np.array([px]), np.array([py]), np.array([vx]), np.array([vy]), horizon)
    assert float(a_d[0]) == pytest.approx(d, abs=1e-9)
    assert float(a_t[0]) == pytest.approx(t, abs=1e-9)


@FAST
@given(coord, coord, vel, vel, vel, vel, st.floats(0.0, 40.0), st.floats(1.0, 100.0))
def test_two_segment_cpa_matches_brute_force(
    px: float, py: float, ax: float, ay: float, bx: float, by: float, tau: float, horizon: float
) -> None:
    """Relative velocity a until tau, then b: the search's delayed-manoeuvre prediction (§2)."""
    p, w0, w1 = complex(px, py), complex(ax, ay), complex(bx, by)
    cc, _ = _cpa_two_segment(
        np.array([p]), np.array([w0]), np.array([[w1]]), np.array([[tau]]), horizon
    )
    tau_c = min(tau, horizon)
    t = np.linspace(0.0, horizon, 40001)
    pos = np.where(t <= tau_c, p + w0 * t, p + w0 * tau_c + w1 * (t - tau_c))
    ref = float(np.min(np.abs(pos)))
    slack = max(abs(w0), abs(w1)) * horizon / 40000
    assert float(cc[0, 0]) <= ref + 1e-9
    assert float(cc[0, 0]) >= ref - slack - 1e-9


def test_horizon_scales_with_speed_and_turning_ability() -> None:
    cfg = SeparationConfig()
    # factor * (90 deg at the turn rate + time to stop), with a floor and a ceiling (§2).
    h = cfg.horizon_for(2.0, 0.2, 0.5)
    assert h == pytest.approx(1.5 * (0.5 * math.pi / 0.2 + 2.0 / 0.5))
    assert cfg.horizon_for(0.0, 5.0, 5.0) == cfg.horizon_min_s
    assert cfg.horizon_for(7.7, 0.01, 0.5) == cfg.horizon_max_s
    assert SeparationConfig(horizon_s=42.0).horizon_for(7.7, 0.02, 0.5) == 42.0


def test_config_from_yaml_data_and_its_checks() -> None:
    cfg = build(SeparationConfig, {"safe_distance_hulls": 3, "hysteresis": 0.5}, "ship.yaml")
    assert cfg.pair_safe_distance_m(1.0, 8.0) == pytest.approx(24.0)  # the larger hull
    assert SeparationConfig(safe_distance_m=5.0).pair_safe_distance_m(1.0, 8.0) == 5.0
    with pytest.raises(ConfigError, match=r"separation\.drop_after_s: must be >= stale_after_s"):
        build(SeparationConfig, {"stale_after_s": 5.0, "drop_after_s": 2.0}, "s.yaml", "separation")
    with pytest.raises(ConfigError, match="safe_distance_hulls: must be > 0"):
        build(SeparationConfig, {"safe_distance_hulls": 0}, "s.yaml")
    with pytest.raises(ConfigError, match="unknown key"):
        build(SeparationConfig, {"horizon": 10}, "s.yaml")


# ---- the rule: consistency (§4, §6) ------------------------------------------------------------

CONSISTENCY_CFG = SeparationConfig(horizon_s=40.0)
boat_ids = st.lists(
    st.sampled_from(["usv1", "usv2", "usv3", "usv10", "a", "B-7"]),
    min_size=2,
    max_size=2,
    unique=True,
)


@settings(derandomize=True, deadline=None, max_examples=300)
@given(
    ids=boat_ids,
    course_a=st.floats(-math.pi, math.pi),
    course_b=st.floats(-math.pi, math.pi),
    speed_a=st.floats(0.5, 4.0),
    speed_b=st.floats(0.5, 4.0),
    tcpa=st.floats(2.0, 35.0),
    miss=st.floats(-1.0, 1.0),
)
def test_two_boats_never_both_give_way_into_each_other(
    ids: list[str],
    course_a: float,
    course_b: float,
    speed_a: float,
    speed_b: float,
    tcpa: float,
    miss: float,
) -> None:
    """Each boat decides from its own view; applying both decisions never brings the boats
    closer than neither acting (docs/separation.md §6)."""
    va = speed_a * complex(math.cos(course_a), math.sin(course_a))
    vb = speed_b * complex(math.cos(course_b), math.sin(course_b))
    w = vb - va
    assume(abs(w) > 0.3)
    # B's position such that, unchanged, it passes `miss` safe distances from A at `tcpa`.
    safe = CONSISTENCY_CFG.pair_safe_distance_m(PAPER_L_M, PAPER_L_M) + 1.0
    at_cpa = miss * safe * 1j * w / abs(w)
    pb = at_cpa - w * tcpa
    a_id, b_id = ids
    out_a = decide(
        CONSISTENCY_CFG,
        a_id,
        (0.0, 0.0, course_a, speed_a),
        [(b_id, pb.real, pb.imag, course_b, speed_b)],
    )
    out_b = decide(
        CONSISTENCY_CFG,
        b_id,
        (pb.real, pb.imag, course_b, speed_b),
        [(a_id, 0.0, 0.0, course_a, speed_a)],
    )
    horizon = CONSISTENCY_CFG.horizon_s
    assert horizon is not None
    none_d, _ = cpa(pb.real, pb.imag, w.real, w.imag, horizon)
    wa, wb = (
        commanded_velocity(course_a, speed_a, out_a),
        commanded_velocity(course_b, speed_b, out_b),
    )
    both = wb - wa
    both_d, _ = cpa(pb.real, pb.imag, both.real, both.imag, horizon)
    assert both_d >= none_d - 1e-6
    # The two boats agree on who gives way.
    if out_a.role is not None and out_b.role is not None:
        roles = {out_a.role, out_b.role}
        assert roles in ({"give-way", "stand-on"}, {"mutual"})


def _after_reaction(course: float, speed: float, out: SeparationOutput, r_max: float) -> float:
    """When the layer expects its command to take effect: half the time to reach it at the
    offset's turn rate and the acceleration limit (docs/separation.md §2)."""
    u = speed if out.target_speed_mps is None else out.target_speed_mps
    r_turn = CONSISTENCY_CFG.turn_rate_share * r_max
    return 0.5 * (abs(out.target_offset_rad) / r_turn + abs(speed - u) / 0.5)


@settings(derandomize=True, deadline=None, max_examples=200)
@given(
    ids=boat_ids,
    course_a=st.floats(-math.pi, math.pi),
    course_b=st.floats(-math.pi, math.pi),
    speed_a=st.floats(0.5, 3.0),
    speed_b=st.floats(0.5, 3.0),
    tcpa=st.floats(3.0, 35.0),
    miss=st.floats(-1.5, 1.5),
)
def test_consistency_within_the_paper_models_envelope(
    ids: list[str],
    course_a: float,
    course_b: float,
    speed_a: float,
    speed_b: float,
    tcpa: float,
    miss: float,
) -> None:
    """As above, with the paper model's turn rate (0.3 rad/s) and acceleration limit: each boat
    holds its velocity until its command takes effect, then flies it."""
    va = speed_a * complex(math.cos(course_a), math.sin(course_a))
    vb = speed_b * complex(math.cos(course_b), math.sin(course_b))
    w = vb - va
    assume(abs(w) > 0.3)
    safe = CONSISTENCY_CFG.pair_safe_distance_m(PAPER_L_M, PAPER_L_M) + 1.0
    pb = miss * safe * 1j * w / abs(w) - w * tcpa
    a_id, b_id = ids
    out_a = decide(
        CONSISTENCY_CFG, a_id, (0.0, 0.0, course_a, speed_a),
        [(b_id, pb.real, pb.imag, course_b, speed_b)], r_max=0.3, accel=0.5,
    )  # fmt: skip
    out_b = decide(
        CONSISTENCY_CFG, b_id, (pb.real, pb.imag, course_b, speed_b),
        [(a_id, 0.0, 0.0, course_a, speed_a)], r_max=0.3, accel=0.5,
    )  # fmt: skip
    ta = _after_reaction(course_a, speed_a, out_a, 0.3)
    tb = _after_reaction(course_b, speed_b, out_b, 0.3)
    wa = commanded_velocity(course_a, speed_a, out_a)
    wb = commanded_velocity(course_b, speed_b, out_b)
    t = np.linspace(0.0, 40.0, 40001)
    track_a = np.where(t < ta, va * t, va * ta + wa * (t - ta))
    track_b = pb + np.where(t < tb, vb * t, vb * tb + wb * (t - tb))
    both_d = float(np.min(np.abs(track_b - track_a)))
    none_d = float(np.min(np.abs(pb + w * t)))
    assert both_d >= none_d - 1e-6


def _pair(
    a: tuple[float, float, float, float], b: tuple[float, float, float, float]
) -> tuple[SeparationOutput, SeparationOutput]:
    cfg = CONSISTENCY_CFG
    out_a = decide(cfg, "usv1", a, [("usv2", *b)])
    out_b = decide(cfg, "usv2", b, [("usv1", *a)])
    return out_a, out_b


def _bearing_rate_sign(p: complex, w: complex) -> float:
    return math.copysign(1.0, (p.conjugate() * w).imag)


def test_head_on_both_alter_to_starboard() -> None:
    north, south = 0.0, math.pi
    out_a, out_b = _pair((0.0, 0.0, north, 2.0), (60.0, 0.0, south, 2.0))
    assert out_a.role == out_b.role == "mutual"
    assert out_a.target_offset_rad > 0.0 and out_b.target_offset_rad > 0.0  # starboard
    va = commanded_velocity(north, 2.0, out_a)
    vb = commanded_velocity(south, 2.0, out_b)
    # Port to port: the other boat draws left, seen from either.
    assert _bearing_rate_sign(60.0 + 0j, vb - va) == PORT_TO_PORT


def test_head_on_already_passing_starboard_to_starboard_widens_that_pass() -> None:
    """Between fleet boats the pass they are already making is kept, when it is clearly one
    side (docs/separation.md §4): both then alter to port."""
    out_a, out_b = _pair((0.0, 0.0, 0.0, 2.0), (60.0, 2.5, math.pi, 2.0))
    assert out_a.role == out_b.role == "mutual"
    assert out_a.target_offset_rad < 0.0 and out_b.target_offset_rad < 0.0
    enc = classify_encounter(
        (0.0, 0.0, 2.0, 0.0), (60.0, 2.5, -2.0, 0.0), head_on_rad=0.3, keep_side_m=1.0
    )
    assert enc.side == STARBOARD_TO_STARBOARD


def test_crossing_from_starboard_gives_way_and_passes_astern() -> None:
    # usv1 north-bound, usv2 west-bound from usv1's starboard; both reach the origin at t = 20 s.
    a = (-40.0, 0.0, 0.0, 2.0)
    b = (0.0, 40.0, -0.5 * math.pi, 2.0)
    out_a, out_b = _pair(a, b)
    assert out_a.role == "give-way" and out_b.role == "stand-on"
    # Stand-on: course and speed kept (Rule 17).
    assert out_b.target_offset_rad == 0.0 and out_b.target_speed_mps is None
    # Give-way: to starboard and/or slower, never to port across the other's bow.
    assert out_a.target_offset_rad >= 0.0
    assert out_a.target_offset_rad > 0.0 or out_a.target_speed_mps is not None
    va = commanded_velocity(0.0, 2.0, out_a)
    vb = 2.0 * complex(math.cos(b[2]), math.sin(b[2]))
    p = complex(b[0] - a[0], b[1] - a[1])
    d, _ = cpa(p.real, p.imag, (vb - va).real, (vb - va).imag, 40.0)
    assert d >= out_a.safe_distance_m
    assert _bearing_rate_sign(p, vb - va) == PORT_TO_PORT  # usv2 crosses ahead: we pass astern


def test_crossing_from_port_stands_on() -> None:
    a = (-40.0, 0.0, 0.0, 2.0)
    b = (0.0, -40.0, 0.5 * math.pi, 2.0)  # east-bound, from usv1's port side
    out_a, out_b = _pair(a, b)
    assert out_a.role == "stand-on" and out_b.role == "give-way"
    assert out_a.target_offset_rad == 0.0 and out_a.target_speed_mps is None
    assert out_b.target_offset_rad >= 0.0
    assert out_b.target_offset_rad > 0.0 or out_b.target_speed_mps is not None


def test_overtaking_boat_keeps_clear() -> None:
    slow = (0.0, 0.0, 0.0, 1.0)
    fast = (-20.0, 0.0, 0.0, 2.5)  # same line, from astern
    out_slow, out_fast = _pair(slow, fast)
    assert out_fast.role == "give-way" and out_slow.role == "stand-on"
    assert out_slow.target_offset_rad == 0.0 and out_slow.target_speed_mps is None
    assert out_fast.target_offset_rad != 0.0 or out_fast.target_speed_mps is not None


def test_a_boat_not_under_command_is_given_way_to() -> None:
    """Crossing from port would make us stand on; a boat in failsafe cannot give way."""
    cfg = CONSISTENCY_CFG
    own = (-40.0, 0.0, 0.0, 2.0)
    layer = SeparationLayer(cfg, "usv1", PAPER_L_M)
    inp = SeparationInput(
        nav_at(*own),
        0.0,
        2.0,
        [Neighbour("usv2", 0.0, 0.0, -40.0, 0.5 * math.pi, 2.0, manoeuvring=False)],
        path_course_rad=0.0,
        r_max_rad_s=5.0,
        accel_limit_mps2=10.0,
    )
    out = layer.update(0.0, inp)
    assert out.role == "give-way"
    assert out.target_offset_rad != 0.0 or out.target_speed_mps is not None


def test_classification_does_not_depend_on_which_boat_computes_it() -> None:
    """Swapping the pair swaps the roles: off measure-zero ties (where the canonical order,
    lower id first, decides) the rule is symmetric (docs/separation.md §4)."""
    rng = random.Random(7)
    for _ in range(3000):
        a = (rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-3, 3), rng.uniform(-3, 3))
        b = (rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-3, 3), rng.uniform(-3, 3))
        e1 = classify_encounter(a, b, head_on_rad=0.26, keep_side_m=1.0)
        e2 = classify_encounter(b, a, head_on_rad=0.26, keep_side_m=1.0)
        assert (e1.kind, e1.side) == (e2.kind, e2.side)
        assert (e1.role_first, e1.role_second) == (e2.role_second, e2.role_first)
        assert {e1.role_first, e1.role_second} in ({"give-way", "stand-on"}, {"mutual"})


# ---- closed loop (§5-§8) ------------------------------------------------------------------------


@dataclass
class SimBoat:
    """Kinematic unicycle: heading rate limited by a speed-dependent envelope (about the paper
    model's TorqueBudget.r_max with 40 N m: c / u^2 capped at r_cap), first-order speed with
    an acceleration limit, and line-of-sight path following along a straight path."""

    boat_id: str
    start: tuple[float, float]
    goal: tuple[float, float]
    u_d: float
    length_m: float
    turn_c: float = 1.1
    r_cap: float = 1.0
    x: float = 0.0
    y: float = 0.0
    psi: float = 0.0
    u: float = 0.0
    chi: float = 0.0
    changes: int = 0
    state: str = "clear"
    events: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.x, self.y = self.start
        self.chi = math.atan2(self.goal[1] - self.start[1], self.goal[0] - self.start[0])
        self.psi, self.u = self.chi, self.u_d

    def r_max(self) -> float:
        return min(self.r_cap, self.turn_c / max(self.u, 0.1) ** 2)

    def cross_track(self) -> float:
        dx, dy = self.x - self.start[0], self.y - self.start[1]
        return -dx * math.sin(self.chi) + dy * math.cos(self.chi)

    def psi_d(self) -> float:
        return wrap(self.chi - math.atan(self.cross_track() / (10.0 * self.length_m)))


def simulate(
    boats: list[SimBoat],
    duration_s: float,
    *,
    enabled: bool = True,
    seed: int = 1,
    dt: float = 0.1,
    publish_s: float = 0.2,
    gnss_sigma_m: float = 0.1,
) -> float:
    """Run every boat's layer on the others' published states; the smallest separation [m]."""
    rng = random.Random(seed)
    cfg = SeparationConfig(enabled=enabled)
    layers = {b.boat_id: SeparationLayer(cfg, b.boat_id, b.length_m) for b in boats}
    published: dict[str, Neighbour] = {}
    closest = math.inf
    steps = round(duration_s / dt)
    every = round(publish_s / dt)
    for k in range(steps):
        t = k * dt
        if k % every == 0:  # each boat publishes a noisy fix, heading and speed
            for b in boats:
                published[b.boat_id] = Neighbour(
                    b.boat_id,
                    t,
                    b.x + rng.gauss(0.0, gnss_sigma_m),
                    b.y + rng.gauss(0.0, gnss_sigma_m),
                    b.psi,
                    b.u,
                    b.length_m,
                )
        commands = []
        for b in boats:
            psi_d = b.psi_d()
            out = layers[b.boat_id].update(
                t,
                SeparationInput(
                    nav_at(b.x, b.y, b.psi, b.u),
                    psi_d,
                    b.u_d,
                    [n for i, n in published.items() if i != b.boat_id],
                    path_course_rad=b.chi,
                    cross_track_m=b.cross_track(),
                    r_max_rad_s=b.r_max(),
                    accel_limit_mps2=0.5,
                ),
            )
            if out.state != b.state:
                b.changes += 1
                b.state = out.state
            b.events += out.events
            cmd = out.command
            if cmd is None:
                commands.append((psi_d, b.u_d))
            else:
                psi_c, _, u_c = cmd.apply(psi_d, 0.0, b.u_d)
                commands.append((psi_c, u_c))
        for b, (psi_c, u_c) in zip(boats, commands, strict=True):
            r = max(-b.r_max(), min(b.r_max(), 1.0 * wrap(psi_c - b.psi)))
            b.psi = wrap(b.psi + r * dt)
            b.u += max(-0.5 * dt, min(0.5 * dt, (u_c - b.u) * dt))
            b.x += b.u * math.cos(b.psi) * dt
            b.y += b.u * math.sin(b.psi) * dt
        for i, bi in enumerate(boats):
            for bj in boats[i + 1 :]:
                closest = min(closest, math.hypot(bi.x - bj.x, bi.y - bj.y))
    return closest


def scenario(
    name: str, d_m: float, u: float, length_m: float, turn_c: float = 1.1, r_cap: float = 1.0
) -> list[SimBoat]:
    """Paths that meet at the origin at the same time (overtaking: on one line)."""

    def boat(i: int, a: tuple[float, float], b: tuple[float, float], speed: float) -> SimBoat:
        return SimBoat(f"usv{i}", a, b, speed, length_m, turn_c, r_cap)

    if name == "crossing":
        return [boat(1, (-d_m, 0), (d_m, 0), u), boat(2, (0, d_m), (0, -d_m), u)]
    if name == "head-on":
        return [boat(1, (-d_m, 0), (d_m, 0), u), boat(2, (d_m, 0), (-d_m, 0), u)]
    if name == "overtaking":
        return [boat(1, (-d_m / 2, 0), (4 * d_m, 0), u / 2), boat(2, (-d_m, 0), (4 * d_m, 0), u)]
    assert name == "four-boat swap"
    return [
        boat(1, (-d_m, 0), (d_m, 0), u),
        boat(2, (0, d_m), (0, -d_m), u),
        boat(3, (d_m, 0), (-d_m, 0), u),
        boat(4, (0, -d_m), (0, d_m), u),
    ]


@pytest.mark.parametrize("name", ["crossing", "head-on", "overtaking", "four-boat swap"])
def test_closed_loop_keeps_two_hull_lengths_and_disabled_does_not(name: str) -> None:
    """The paper's 1.25 m model at 2 m/s: with the layer every pair stays >= 2 hull lengths
    apart; without it they come within one (docs/separation.md §5)."""
    duration = 160.0 if name == "overtaking" else 80.0
    boats = scenario(name, 60.0, 2.0, PAPER_L_M)
    closest = simulate(boats, duration, seed=11)
    assert closest >= 2.0 * PAPER_L_M
    for b in boats:
        assert b.changes <= 4, (b.boat_id, b.events)  # no chattering
        assert b.state == "clear"
    off = simulate(scenario(name, 60.0, 2.0, PAPER_L_M), duration, enabled=False, seed=11)
    assert off < 1.0 * PAPER_L_M


def test_closed_loop_field_boats_at_15_knots() -> None:
    """8.3 m boats at 7.7 m/s turning at most 0.024 rad/s at speed (the field hull's envelope):
    without the layer four of them swapping sides collide; with it they keep >= 2 hull lengths."""

    def boats() -> list[SimBoat]:
        return scenario("four-boat swap", 1500.0, 7.7, FIELD_L_M, turn_c=1.44, r_cap=0.389)

    def run(fleet: list[SimBoat], enabled: bool) -> float:
        return simulate(fleet, 420.0, enabled=enabled, seed=5, dt=0.2, gnss_sigma_m=0.5)

    fleet = boats()
    assert run(fleet, True) >= 2 * FIELD_L_M
    for b in fleet:
        assert b.changes <= 4, (b.boat_id, b.events)
    assert run(boats(), False) < FIELD_L_M


# ---- hysteresis, envelope (§7, §8) -----------------------------------------------------------


def _stationary_ahead(layer: SeparationLayer, t: float, lateral_m: float) -> SeparationOutput:
    """Own boat at the origin heading north at 2 m/s; usv2 stopped 30 m ahead, `lateral_m`
    to starboard: the CPA is |lateral_m| in 15 s."""
    return layer.update(
        t,
        SeparationInput(
            nav_at(0.0, 0.0, 0.0, 2.0),
            0.0,
            2.0,
            [Neighbour("usv2", t, 30.0, lateral_m, 0.0, 0.0, PAPER_L_M)],
            path_course_rad=0.0,
            r_max_rad_s=0.275,
        ),
    )


def test_hysteresis_enters_below_safe_and_leaves_above_the_band() -> None:
    cfg = SeparationConfig()
    layer = SeparationLayer(cfg, "usv1", PAPER_L_M)
    r = cfg.pair_safe_distance_m(PAPER_L_M, PAPER_L_M) + 2.0 * cfg.gnss_accuracy_m
    states: list[str] = []
    events: list[str] = []
    t = 0.0
    # A CPA flickering across the safe distance, then inside the band, then above it.
    for lateral in [0.95 * r, 1.05 * r] * 40 + [1.25 * r] * 20 + [1.35 * r] * 5:
        out = _stationary_ahead(layer, t, lateral)
        states.append(out.state)
        events += out.events
        t += 0.05
    changes = sum(a != b for a, b in itertools.pairwise(states))
    assert states[0] == "avoiding" and states[-1] == "clear"
    assert changes == 1
    assert events[0] == "avoid: usv2 CPA 3.9 m in 15.0 s (stationary, give-way)"
    assert events[1:] == ["avoid: clear of usv2"]


def test_a_threat_that_is_past_is_released() -> None:
    layer = SeparationLayer(SeparationConfig(), "usv1", PAPER_L_M)
    assert _stationary_ahead(layer, 0.0, 1.0).state == "avoiding"
    # The same boat now astern of us: the range is opening.
    out = layer.update(
        0.1,
        SeparationInput(
            nav_at(0.0, 0.0, 0.0, 2.0),
            0.0,
            2.0,
            [Neighbour("usv2", 0.1, -3.0, 1.0, 0.0, 0.0, PAPER_L_M)],
            path_course_rad=0.0,
        ),
    )
    assert out.state == "clear" and out.events == ("avoid: clear of usv2",)


def test_command_stays_in_the_envelope_and_returns_smoothly() -> None:
    """Rate-limited offset (turn-rate share) and cap (acceleration limit); back to zero and
    no cap once clear (docs/separation.md §8)."""
    cfg = SeparationConfig()
    layer = SeparationLayer(cfg, "usv1", PAPER_L_M)
    dt, r_max, accel = 0.05, 0.275, 0.5
    rate = min(cfg.max_offset_rate_rad_s, cfg.turn_rate_share * r_max)
    # usv2 crosses from starboard; both boats move along their paths (the command is only
    # observed here, the closed-loop tests fly it).
    outs = []
    for k in range(900):
        t = k * dt
        own = nav_at(-40.0 + 2.0 * t, 0.0, 0.0, 2.0)
        other = Neighbour("usv2", t, 0.0, 40.0 - 2.0 * t, -0.5 * math.pi, 2.0, PAPER_L_M)
        inp = SeparationInput(own, 0.0, 2.0, [other], 0.0, 0.0, r_max, accel)
        outs.append(layer.update(t, inp))
    assert any(o.heading_offset_rad != 0.0 or o.speed_cap_mps is not None for o in outs)
    for a, b in itertools.pairwise(outs):
        assert abs(b.heading_offset_rad - a.heading_offset_rad) <= rate * dt + 1e-12
        assert abs(b.heading_offset_rad) <= cfg.max_heading_offset_rad
        cap_a = 2.0 if a.speed_cap_mps is None else a.speed_cap_mps
        cap_b = 2.0 if b.speed_cap_mps is None else b.speed_cap_mps
        assert abs(cap_b - cap_a) <= accel * dt + 1e-12
    assert outs[-1].state == "clear" and outs[-1].command is None
    assert outs[-1].events == () and outs[-1].threats == ()


# ---- fence priority (§9) ---------------------------------------------------------------------


def test_no_resolution_leaves_the_fence() -> None:
    """Head-on: the rule says starboard, but the fence is 3 m to starboard: the layer slows
    down instead of turning out of it."""
    horizon_cfg = SeparationConfig(horizon_s=20.0)
    free = decide(horizon_cfg, "usv1", (0.0, 0.0, 0.0, 2.0), [("usv2", 50.0, 0.0, math.pi, 2.0)])
    assert free.target_offset_rad > 0.0
    fence = FenceLimit(lambda x, y: 3.0 - y, margin_m=1.0)
    fenced = decide(
        horizon_cfg, "usv1", (0.0, 0.0, 0.0, 2.0), [("usv2", 50.0, 0.0, math.pi, 2.0)], fence=fence
    )
    v = commanded_velocity(0.0, 2.0, fenced)
    for t in np.linspace(0.0, 20.0, 41):
        assert fence.signed_distance(v.real * t, v.imag * t) >= fence.margin_m - 1e-9
    assert fenced.target_speed_mps is not None and fenced.target_speed_mps < 2.0


def test_with_the_fence_commanding_only_the_speed_is_reduced() -> None:
    a = (-40.0, 0.0, 0.0, 2.0)
    b = ("usv2", 0.0, 40.0, -0.5 * math.pi, 2.0)  # crossing from starboard: we give way
    out = decide(CONSISTENCY_CFG, "usv1", a, [b], fence_commanding=True)
    assert out.role == "give-way"
    assert out.heading_offset_rad == 0.0 and out.target_offset_rad == 0.0
    assert out.target_speed_mps is not None and out.target_speed_mps < 2.0


# ---- degraded data (§3, §10) ------------------------------------------------------------------


def _alone(layer: SeparationLayer, t: float, neighbours: list[Neighbour]) -> SeparationOutput:
    return layer.update(t, SeparationInput(nav_at(0.0, 0.0, 0.0, 2.0), 0.0, 2.0, neighbours, 0.0))


def test_stale_neighbour_is_extrapolated_with_a_growing_radius_then_dropped() -> None:
    cfg = SeparationConfig()
    layer = SeparationLayer(cfg, "usv1", PAPER_L_M)
    base = cfg.pair_safe_distance_m(PAPER_L_M, PAPER_L_M) + 2.0 * cfg.gnss_accuracy_m
    # usv2 10 m north of us heading east at 1 m/s, last heard of at t = 0.
    sample = Neighbour("usv2", 0.0, 10.0, 0.0, 0.5 * math.pi, 1.0, PAPER_L_M)
    first = _alone(layer, 0.0, [sample])
    assert first.safe_distance_m == pytest.approx(base)
    for t in (2.0, 9.0):
        out = _alone(layer, t, [sample])  # the peer table keeps handing on the old sample
        assert out.stale == ("usv2",)
        assert out.safe_distance_m == pytest.approx(base + cfg.uncertainty_growth_mps * t)
        # Predicted where its last velocity took it: 10 m north, t m east.
        assert out.min_cpa_m <= math.hypot(10.0 - 2.0 * 0.0, t) + 1e-9
    stale_events = [e for e in _alone(SeparationLayer(cfg, "usv1", PAPER_L_M), 0.0, []).events]
    assert stale_events == []
    out = _alone(layer, 10.5, [])
    assert out.events == ("sep: usv2 dropped (no data for 10.5 s)",)
    assert out.min_cpa_boat is None and out.min_cpa_m == math.inf and out.stale == ()


def test_stale_event_once() -> None:
    layer = SeparationLayer(SeparationConfig(), "usv1", PAPER_L_M)
    sample = Neighbour("usv2", 0.0, 100.0, 50.0, 0.0, 1.0, PAPER_L_M)
    events: list[str] = []
    for k in range(40):
        events += _alone(layer, 0.1 * k, [sample]).events
    assert events == ["sep: usv2 stale (no data for 1.1 s)"]


def test_blind_boat_slows_to_the_safe_speed_and_says_so() -> None:
    cfg = SeparationConfig()
    layer = SeparationLayer(cfg, "usv1", PAPER_L_M)
    seen = Neighbour("usv2", 0.0, 40.0, 20.0, math.pi, 1.0, PAPER_L_M)
    outs = [_alone(layer, 0.0, [seen])]
    outs += [_alone(layer, 0.1 * k, []) for k in range(1, 121)]  # 12 s of silence
    events = [e for o in outs for e in o.events]
    blind = [o for o in outs if o.state == "blind"]
    assert blind and blind[0].events[0].startswith("blind: no fleet data for 3.1 s, usv2")
    assert all(o.target_speed_mps == cfg.safe_speed_mps for o in blind)
    assert blind[-1].speed_cap_mps == pytest.approx(cfg.safe_speed_mps)  # ramped down to it
    # Still blind after the neighbour is dropped: it was last predicted near us.
    assert "sep: usv2 dropped (no data for 10.0 s)" in events or any(
        e.startswith("sep: usv2 dropped") for e in events
    )
    assert outs[-1].state == "blind"
    back = _alone(layer, 12.1, [Neighbour("usv2", 12.0, 60.0, 20.0, math.pi, 1.0, PAPER_L_M)])
    assert back.state == "clear" and "blind: fleet data back" in back.events


def test_no_blind_slow_down_far_from_every_known_boat() -> None:
    layer = SeparationLayer(SeparationConfig(), "usv1", PAPER_L_M)
    _alone(layer, 0.0, [Neighbour("usv2", 0.0, 5000.0, 0.0, 0.0, 1.0, PAPER_L_M)])
    assert all(_alone(layer, 0.5 * k, []).state == "clear" for k in range(1, 30))
    # And a boat that never heard of anyone is not blind either.
    lone = SeparationLayer(SeparationConfig(), "usv1", PAPER_L_M)
    assert all(_alone(lone, 1.0 * k, []).state == "clear" for k in range(10))


# ---- formation check, interface ----------------------------------------------------------------


def test_slot_check() -> None:
    # The paper's five-boat formation (config/fleets/paper-formation.yaml): 80 m apart.
    def polar(d: float, b_deg: float) -> tuple[float, float]:
        return d * math.cos(math.radians(b_deg)), d * math.sin(math.radians(b_deg))

    slots = {
        "usv1": polar(160, 135),
        "usv2": polar(80, 135),
        "usv3": (0.0, 0.0),
        "usv4": polar(80, -135),
        "usv5": polar(160, -135),
    }
    safe = SeparationConfig().pair_safe_distance_m(PAPER_L_M, PAPER_L_M)
    assert slots_too_close(slots, safe) is None
    tight = {"usv1": (0.0, 0.0), "usv2": (-1.0, 0.98), "usv3": (-50.0, 0.0)}
    msg = slots_too_close(tight, safe)
    assert msg is not None and "\n" not in msg
    assert msg.startswith("slots usv1 and usv2 are 1.40 m apart")
    assert slots_too_close({"usv1": (0.0, 0.0)}, safe) is None


def test_disabled_layer_reports_but_never_commands() -> None:
    layer = SeparationLayer(SeparationConfig(enabled=False), "usv1", PAPER_L_M)
    out = _stationary_ahead(layer, 0.0, 0.5)
    assert out.state == "clear" and out.command is None and out.threats == ()
    assert out.min_cpa_m == pytest.approx(0.5) and out.min_cpa_boat == "usv2"


def test_command_apply() -> None:
    cmd = SeparationCommand(0.3, 0.05, 1.5)
    psi, rate, u = cmd.apply(math.pi - 0.1, 0.01, 2.0)
    assert psi == pytest.approx(wrap(math.pi + 0.2)) and rate == pytest.approx(0.06)
    assert u == 1.5
    assert SeparationCommand(0.0, 0.0, None).apply(0.2, 0.0, 2.0) == pytest.approx((0.2, 0.0, 2.0))


def test_neighbour_from_peer_sample() -> None:
    frame = LocalFrame(GeoDatum(35.7072377, 120.150320))
    lat, lon = frame.to_geodetic(100.0, 50.0)

    def sample(flags: StatusFlags) -> PeerSample:
        return PeerSample("f", "usv2", 1, 7, 12.5, 0.0, 0.0, lat, lon, 1.0, 2.5, int(flags))

    n = neighbour_from_sample(sample(StatusFlags.ENGAGED), frame, 8.3)
    assert (n.boat_id, n.t_s, n.course_rad, n.speed_mps, n.length_m) == (
        "usv2",
        12.5,
        1.0,
        2.5,
        8.3,
    )
    assert n.x_m == pytest.approx(100.0, abs=1e-6) and n.y_m == pytest.approx(50.0, abs=1e-6)
    assert n.manoeuvring
    assert not neighbour_from_sample(sample(StatusFlags.FAILSAFE), frame).manoeuvring
    done = StatusFlags.ENGAGED | StatusFlags.PATH_COMPLETE
    assert not neighbour_from_sample(sample(done), frame).manoeuvring
    assert neighbour_from_sample(
        sample(StatusFlags.ENGAGED | StatusFlags.FENCE_HOLD), frame
    ).manoeuvring


def test_own_id_and_older_samples_are_ignored() -> None:
    layer = SeparationLayer(SeparationConfig(), "usv1", PAPER_L_M)
    newer = Neighbour("usv2", 5.0, 30.0, 0.5, 0.0, 0.0, PAPER_L_M)
    older = Neighbour("usv2", 4.0, 300.0, 300.0, 0.0, 0.0, PAPER_L_M)
    me = Neighbour("usv1", 5.0, 1.0, 0.0, 0.0, 0.0, PAPER_L_M)
    out = _alone(layer, 5.0, [newer, older, me])
    assert out.min_cpa_boat == "usv2" and out.min_cpa_m == pytest.approx(0.5, abs=1e-9)
    with pytest.raises(ValueError, match="own_length_m"):
        SeparationLayer(SeparationConfig(), "usv1", 0.0)


def test_off_the_path_predictions_follow_guidance_not_the_path() -> None:
    """Forming up: own boat 200 m west of its path (which runs north), heading north-east to
    join it; usv2 comes from the east on a collision course with that motion. Predicted along
    the path's course from the point on the path, nothing would be in the way."""

    def encounter(cross_track_m: float) -> SeparationOutput:
        layer = SeparationLayer(SeparationConfig(), "usv1", PAPER_L_M)
        heading = math.radians(45.0)
        # Both reach (20, 20) at 14.1 s.
        other = Neighbour("usv2", 0.0, 20.0, 48.3, math.radians(-90.0), 2.0, PAPER_L_M)
        return layer.update(
            0.0,
            SeparationInput(
                nav_at(0.0, 0.0, heading, 2.0),
                heading,  # guidance's heading towards the path
                2.0,
                [other],
                path_course_rad=0.0,
                cross_track_m=cross_track_m,
                r_max_rad_s=0.275,
            ),
        )

    far = encounter(-200.0)
    assert far.state == "avoiding" and far.avoiding == "usv2"
    # The same geometry read as on the path: the path's course hides the encounter.
    assert encounter(0.0).state == "clear"


def test_an_encounter_at_the_horizons_end_does_not_flicker() -> None:
    """A slow overtaking whose CPA first appears at the end of a long horizon (a boat turning
    slowly: r_max 0.05 rad/s gives about 74 s). The clamped CPA there moves with every metre
    closed and with the give-way boat's own slowing; entered there and cleared by it, the
    encounter flickered on and off (3 changes in 20 s on this geometry)."""
    layer = SeparationLayer(SeparationConfig(), "usv5", PAPER_L_M)
    rng = random.Random(3)
    states = []
    for k in range(400):
        t = k * 0.05
        other_x = 30.0 + (5.14 - 0.35) * t + rng.gauss(0.0, 0.3)
        other = Neighbour("usv4", t, other_x, 1.5 + rng.gauss(0.0, 0.3), 0.0, 5.14 - 0.35)
        out = layer.update(
            t,
            SeparationInput(
                nav_at(5.14 * t, 0.0, 0.0, 5.14),
                0.0,
                5.14,
                [other],
                path_course_rad=0.0,
                r_max_rad_s=0.05,
            ),
        )
        states.append(out.state)
    changes = sum(a != b for a, b in itertools.pairwise(states))
    assert changes <= 1 and states[-1] == "avoiding"
