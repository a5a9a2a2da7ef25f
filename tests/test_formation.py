"""The coordination law (docs/method.md §6): slots, graph, Laplacian, speed law, closed-form
cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.core.formation import (
    AlongTrack,
    CoordinationConfig,
    FormationMember,
    FormationSpec,
    NeighbourState,
    Slot,
    SlotSpec,
    along_track,
    check_offsets_feasible,
    has_spanning_tree,
    laplacian,
    parse_graph,
    resolve_slot,
    spanning_tree_problem,
)
from onboard.core.path import SplinePath, StraightPath

CHAIN = ("usv1-usv2", "usv2-usv3", "usv3-usv4", "usv4-usv5")
BOATS = frozenset(f"usv{i}" for i in range(1, 6))
SLOT0 = SlotSpec(along_m=0, lateral_m=0)


def test_fig16_slots_from_bearings() -> None:
    """docs/method.md §6.1 table: 80 m and 160 m at +-135 deg, starboard positive."""
    s = resolve_slot(SlotSpec(distance_m=80, bearing_deg=135), "starboard")
    assert s.along_m == pytest.approx(-56.5685, abs=1e-4)
    assert s.lateral_m == pytest.approx(56.5685, abs=1e-4)
    p = resolve_slot(SlotSpec(distance_m=160, bearing_deg=-135), "starboard")
    assert (p.along_m, p.lateral_m) == pytest.approx((-113.137, -113.137), abs=1e-3)
    # The other convention flips the side, not the along-track offset.
    q = resolve_slot(SlotSpec(distance_m=80, bearing_deg=135), "port")
    assert (q.along_m, q.lateral_m) == pytest.approx((-56.5685, -56.5685), abs=1e-4)
    assert resolve_slot(SlotSpec(along_m=-10, lateral_m=3), "port") == Slot(-10, 3)


@pytest.mark.parametrize(
    "kwargs",
    [{}, {"distance_m": 10}, {"along_m": 1}, {"distance_m": 1, "bearing_deg": 2, "along_m": 3}],
)
def test_slot_needs_exactly_one_form(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        SlotSpec(**kwargs)


def test_graph_edges_directed_and_undirected() -> None:
    listens = parse_graph(("usv1-usv2", "usv2->usv3"), frozenset({"usv1", "usv2", "usv3"}))
    assert listens == {
        "usv1": frozenset({"usv2"}),
        "usv2": frozenset({"usv1"}),
        "usv3": frozenset({"usv2"}),
    }
    for bad in ("usv1", "usv1-usv9", "usv1-usv1", "usv1->", "a-b-c"):
        with pytest.raises(ValueError, match="graph"):
            parse_graph((bad,), frozenset({"usv1", "usv2"}))


def test_chain_laplacian_eigenvalues() -> None:
    """docs/method.md §6.3: chain eig(L) = 0, 0.382, 1.382, 2.618, 3.618; L 1 = 0."""
    order = sorted(BOATS)
    lap = np.array(laplacian(parse_graph(CHAIN, BOATS), order))
    assert np.allclose(lap @ np.ones(5), 0.0)
    eig = np.sort(np.linalg.eigvalsh(lap))
    assert eig == pytest.approx([0.0, 0.382, 1.382, 2.618, 3.618], abs=1e-3)


def test_spanning_tree_and_split() -> None:
    listens = parse_graph(CHAIN, BOATS)
    assert has_spanning_tree(listens, BOATS)
    assert not has_spanning_tree(listens, BOATS - {"usv3"})  # {1,2} and {4,5}
    assert has_spanning_tree(listens, BOATS - {"usv5"})
    # Directed: a leader heard by everyone is a spanning tree; the reverse is not.
    star = parse_graph(("usv1->usv2", "usv1->usv3"), frozenset({"usv1", "usv2", "usv3"}))
    assert has_spanning_tree(star, frozenset({"usv1", "usv2", "usv3"}))
    rev = parse_graph(("usv2->usv1", "usv3->usv1"), frozenset({"usv1", "usv2", "usv3"}))
    assert not has_spanning_tree(rev, frozenset({"usv1", "usv2", "usv3"}))


def test_a_graph_without_spanning_tree_names_its_parts() -> None:
    three = frozenset({"usv1", "usv2", "usv3"})
    assert spanning_tree_problem(parse_graph(CHAIN, BOATS)) is None
    assert spanning_tree_problem(parse_graph(("usv1->usv2", "usv1->usv3"), three)) is None
    split = parse_graph(("usv1-usv2", "usv3-usv4", "usv4-usv5"), BOATS)
    assert spanning_tree_problem(split) == (
        "fleet graph has no spanning tree: {usv1,usv2} | {usv3,usv4,usv5}"
    )
    lonely = parse_graph(("usv1-usv10",), frozenset({"usv1", "usv2", "usv10"}))
    assert spanning_tree_problem(lonely) == (
        "fleet graph has no spanning tree: {usv1,usv10} | {usv2}"
    )
    # In one piece, but usv2 and usv3 each listen to nobody: neither hears the other.
    rev = parse_graph(("usv2->usv1", "usv3->usv1"), three)
    assert spanning_tree_problem(rev) == (
        "fleet graph has no spanning tree: no boat is heard by all: {usv2} and {usv3} hear no "
        "boat outside themselves"
    )
    with pytest.raises(ValueError, match=r"^graph: fleet graph has no spanning tree"):
        FormationSpec(graph=("usv2->usv1", "usv3->usv1"), slots=dict.fromkeys(three, SLOT0))


def test_speed_law_matches_closed_form_on_a_fixed_graph() -> None:
    """u_c = u_d - h (2/pi) atan([L xi]_j / ell) for every boat of the chain (docs/method.md
    §6.2)."""
    spec = FormationSpec(
        graph=CHAIN,
        slots={f"usv{i}": SlotSpec(along_m=-10.0 * i, lateral_m=0.0) for i in range(1, 6)},
        coordination=CoordinationConfig(h_mps=1.0, ell_m=5.0, extrapolate=False),
    )
    order = [f"usv{i}" for i in range(1, 6)]
    s = np.array([-8.0, -22.0, -27.0, -41.0, -45.0])
    a = np.array([-10.0 * i for i in range(1, 6)])
    e = np.array(laplacian(spec.listens_to(), order)) @ (s - a)
    states = {b: NeighbourState(float(s[k]), 0.0, 0.0) for k, b in enumerate(order)}
    for k, b in enumerate(order):
        member = FormationMember.from_spec(spec, b)
        own = AlongTrack(float(s[k]), 0.0, 0.0, 0.0, 0.0)
        out = member.speed_command(0.0, own, states, 3.0)
        assert out.e_m == pytest.approx(e[k])
        assert out.u_c_mps == pytest.approx(3.0 - (2 / math.pi) * math.atan(e[k] / 5.0))
        assert 2.0 < out.u_c_mps < 4.0  # within (u_d - h, u_d + h)


def _simulate_integrators(
    spec: FormationSpec, xi0: list[float], t_end_s: float, dt_s: float = 1e-3
) -> np.ndarray:
    """Boats that move exactly at their u_c (an ideal speed loop): s_j_dot = u_cj."""
    order = sorted(spec.slots)
    members = {b: FormationMember.from_spec(spec, b) for b in order}
    a = np.array([spec.slot(b).along_m for b in order])
    s = np.array(xi0) + a
    for k in range(round(t_end_s / dt_s)):
        t = k * dt_s
        states = {b: NeighbourState(float(s[i]), 0.0, t) for i, b in enumerate(order)}
        u = [
            members[b].speed_command(t, AlongTrack(float(s[i]), 0, 0, 0, 0), states, 2.0).u_c_mps
            for i, b in enumerate(order)
        ]
        s = s + dt_s * np.array(u)
    return s - a - 2.0 * t_end_s


def test_two_boats_converge_at_the_linearised_rate() -> None:
    """Small disagreement d obeys d_dot = -2 Gamma'(0) d, Gamma'(0) = (2/pi) h / ell."""
    spec = FormationSpec(
        graph=("usv1-usv2",),
        slots={
            "usv1": SlotSpec(along_m=0, lateral_m=0),
            "usv2": SlotSpec(along_m=-20, lateral_m=5),
        },
        coordination=CoordinationConfig(h_mps=1.0, ell_m=5.0),
    )
    d0, t_end = 0.05, 3.0
    xi = _simulate_integrators(spec, [d0 / 2, -d0 / 2], t_end)
    rate = 2.0 * (2.0 / math.pi) * 1.0 / 5.0
    assert xi[0] - xi[1] == pytest.approx(d0 * math.exp(-rate * t_end), rel=2e-3)
    assert xi[0] + xi[1] == pytest.approx(0.0, abs=1e-9)  # the mean is invariant


def test_chain_slowest_mode_decays_at_lambda2_rate() -> None:
    """The Fiedler mode of the 5-chain decays at Gamma'(0) * 0.382 (docs/method.md §6.3)."""
    spec = FormationSpec(
        graph=CHAIN,
        slots={f"usv{i}": SlotSpec(along_m=0, lateral_m=0) for i in range(1, 6)},
        coordination=CoordinationConfig(h_mps=1.0, ell_m=5.0),
    )
    order = sorted(spec.slots)
    lap = np.array(laplacian(spec.listens_to(), order))
    w, v = np.linalg.eigh(lap)
    fiedler = v[:, 1] * 0.05
    t_end = 10.0
    xi = _simulate_integrators(spec, list(fiedler), t_end)
    expected = fiedler * math.exp(-(2 / math.pi) / 5.0 * w[1] * t_end)
    assert xi == pytest.approx(expected, abs=2e-5)


def test_lonely_boat_falls_back_to_u_d() -> None:
    spec = FormationSpec(
        graph=("usv1-usv2",),
        slots={
            "usv1": SlotSpec(along_m=0, lateral_m=0),
            "usv2": SlotSpec(along_m=-20, lateral_m=5),
        },
    )
    out = FormationMember.from_spec(spec, "usv1").speed_command(
        0.0, AlongTrack(100.0, 3.0, 0, 0, 0), {}, 3.0
    )
    assert out.fallback and out.u_c_mps == 3.0 and out.neighbours_used == 0


def test_received_progress_is_extrapolated_with_its_rate() -> None:
    spec = FormationSpec(
        graph=("usv1-usv2",),
        slots={"usv1": SlotSpec(along_m=0, lateral_m=0), "usv2": SlotSpec(along_m=0, lateral_m=5)},
    )
    member = FormationMember.from_spec(spec, "usv1")
    own = AlongTrack(100.0, 3.0, 0, 0, 0)
    # usv2 was at 99.4 m 0.2 s ago moving at 3 m/s: it is level with us now.
    out = member.speed_command(10.0, own, {"usv2": NeighbourState(99.4, 3.0, 9.8)}, 3.0)
    assert out.e_m == pytest.approx(0.0, abs=1e-9)
    # A frozen sample is not extrapolated past max_extrapolation_s.
    out = member.speed_command(100.0, own, {"usv2": NeighbourState(0.0, 3.0, 0.0)}, 3.0)
    assert out.e_m == pytest.approx(100.0 - 6.0)


def test_curvature_scaling_and_offset_feasibility() -> None:
    path = SplinePath(((0, 0), (100, 100), (150, 200), (150, 300), (200, 400), (250, 600)))
    assert not check_offsets_feasible(path, {"a": Slot(0, 10.0)})
    problems = check_offsets_feasible(path, {"a": Slot(0, 0.0), "b": Slot(-113, 113.14)})
    assert len(problems) == 1 and problems[0].startswith("b:")
    spec = FormationSpec(graph=(), slots={"usv1": SlotSpec(along_m=0, lateral_m=10)})
    member = FormationMember.from_spec(spec, "usv1")
    at = AlongTrack(50.0, 3.0, 0.0, 10.0, 0.01)
    out = member.speed_command(0.0, at, {}, 3.0)
    assert out.u_own_mps == pytest.approx((1 - 0.01 * 10) * 3.0)


def test_along_track_on_a_straight_reference() -> None:
    ref = StraightPath((0.0, 0.0), (100.0, -100.0))
    # 10 m along, 5 m to starboard of the reference; moving along it at 2 m/s.
    c, s = math.cos(-math.pi / 4), math.sin(-math.pi / 4)
    x, y = 10 * c - 5 * s, 10 * s + 5 * c
    at = along_track(ref, x, y, 2 * c, 2 * s, 0.0)
    assert at.s_m == pytest.approx(10.0)
    assert at.lateral_m == pytest.approx(5.0)
    assert at.s_dot_mps == pytest.approx(2.0)
