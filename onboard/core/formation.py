"""Formation: slots, the communication graph and the coordination speed law (docs/method.md §6).
Pure.

Every boat follows its own offset path p_p(w) + l_j n(w) about one common reference path and
adjusts its relative-surge reference so that the slot-normalised along-track positions
xi_j = s_j - a_j agree (docs/method.md §6.2):

    e_j  = sum_{i in N_j} (xi_j - xi_i)                  ([L xi]_j, unit edge weights)
    u_cj = u_d(t) - h (2/pi) atan(e_j / ell)             in (u_d - h, u_d + h)

and on a curved reference each boat commands its own surge (1 - kappa(s_j) l_j) u_cj so that all
slots advance at the same reference arc-length rate. Neighbours' s_i are extrapolated to the
present with their rates (docs/method.md §6.3, "Messages"). Nothing here knows about Zenoh or
clocks: neighbour states and the time come in as arguments.

Slot bearing convention (a configuration item; the paper does not state one): a slot at
distance L and bearing phi from the reference point, phi measured from the formation's heading,
positive towards starboard (clockwise seen from above, NED) by default:
a = L cos(phi), l = L sin(phi), so a boat at bearing 135 deg sits behind on the starboard side.
`bearing_positive: port` flips the sign of phi.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Literal

from onboard.core.path import Path, errors, project
from onboard.core.schema import num

# Fraction of the path's minimum radius a lateral offset may use (|kappa l| <= this): beyond it
# the inner slot's own path turns too tightly for the hull (docs/method.md §6.2, "Curved
# reference").
MAX_OFFSET_RADIUS_FRACTION = 0.8


@dataclass(frozen=True)
class SlotSpec:
    """A slot by distance and bearing from the reference point, or by along/lateral offsets."""

    distance_m: float | None = num(default=None, min=0.0, max=1e5, unit="m")
    bearing_deg: float | None = num(default=None, min=-360.0, max=360.0, unit="deg")
    along_m: float | None = num(default=None, min=-1e5, max=1e5, unit="m")
    lateral_m: float | None = num(default=None, min=-1e5, max=1e5, unit="m")

    def __post_init__(self) -> None:
        polar = self.distance_m is not None or self.bearing_deg is not None
        cartesian = self.along_m is not None or self.lateral_m is not None
        if polar == cartesian:
            raise ValueError(
                "distance_m: give either distance_m and bearing_deg, or along_m and lateral_m"
            )
        if polar and (self.distance_m is None or self.bearing_deg is None):
            raise ValueError("distance_m: a slot by bearing needs both distance_m and bearing_deg")
        if cartesian and (self.along_m is None or self.lateral_m is None):
            raise ValueError("along_m: a slot by offsets needs both along_m and lateral_m")


@dataclass(frozen=True, slots=True)
class Slot:
    """Resolved slot: along-track offset a (- = behind), lateral offset l (+ = starboard)."""

    along_m: float
    lateral_m: float


@dataclass(frozen=True)
class CoordinationConfig:
    """Gains of the speed law (docs/method.md §6.2) and when a neighbour drops out of it (6.3)."""

    h_mps: float = num(default=1.0, gt=0.0, max=10.0, unit="m/s")  # largest speed correction
    # docs/method.md §6.2 recommends 5 m
    ell_m: float = num(default=5.0, gt=0.0, max=1000.0, unit="m")
    stale_after_s: float = num(default=2.0, gt=0.0, max=60.0, unit="s")
    curvature_scaling: bool = True
    extrapolate: bool = True  # s_i + s_i_dot (t - t_stamp)
    # A received s older than this is not extrapolated further (a frozen peer is not a mover).
    max_extrapolation_s: float = num(default=2.0, min=0.0, max=60.0, unit="s")


@dataclass(frozen=True)
class FormationSpec:
    """The formation part of a fleet file: graph, slots, gains."""

    graph: tuple[str, ...]  # "usv1-usv2" (both listen) or "usv1->usv2" (usv2 listens to usv1)
    slots: dict[str, SlotSpec]
    bearing_positive: Literal["starboard", "port"] = "starboard"
    coordination: CoordinationConfig = field(default_factory=CoordinationConfig)

    def __post_init__(self) -> None:
        if not self.slots:
            raise ValueError("slots: a formation needs at least one boat")
        listens = parse_graph(self.graph, frozenset(self.slots))  # raises naming the edge
        problem = spanning_tree_problem(listens)
        if problem is not None:
            raise ValueError(f"graph: {problem}")

    def slot(self, boat_id: str) -> Slot:
        return resolve_slot(self.slots[boat_id], self.bearing_positive)

    def listens_to(self) -> dict[str, frozenset[str]]:
        return parse_graph(self.graph, frozenset(self.slots))


def resolve_slot(spec: SlotSpec, bearing_positive: Literal["starboard", "port"]) -> Slot:
    """docs/method.md §6.1: a = L cos(phi), l = L sin(phi), phi positive to starboard (NED)."""
    if spec.along_m is not None and spec.lateral_m is not None:
        return Slot(spec.along_m, spec.lateral_m)
    assert spec.distance_m is not None and spec.bearing_deg is not None
    phi = math.radians(spec.bearing_deg) * (1.0 if bearing_positive == "starboard" else -1.0)
    return Slot(spec.distance_m * math.cos(phi), spec.distance_m * math.sin(phi))


def parse_graph(edges: Iterable[str], boats: frozenset[str]) -> dict[str, frozenset[str]]:
    """Edge list -> for each boat, the boats it listens to (row j of A, docs/method.md §6.3)."""
    listens: dict[str, set[str]] = {b: set() for b in boats}
    for edge in edges:
        text = edge.replace(" ", "")
        if "->" in text:
            parts, directed = text.split("->"), True
        else:
            parts, directed = text.split("-"), False
        if len(parts) != 2 or not all(parts):
            raise ValueError(f"graph: cannot read edge {edge!r} (use 'a-b' or 'a->b')")
        a, b = parts
        for name in (a, b):
            if name not in boats:
                raise ValueError(f"graph: edge {edge!r} names {name!r}, which has no slot")
        if a == b:
            raise ValueError(f"graph: edge {edge!r} joins a boat to itself")
        listens[b].add(a)  # a -> b: b receives a's state
        if not directed:
            listens[a].add(b)
    return {b: frozenset(s) for b, s in listens.items()}


def reachable_from(
    root: str, listens: Mapping[str, frozenset[str]], live: frozenset[str]
) -> set[str]:
    """Boats that (transitively) hear `root` over live edges: information flows i -> j."""
    seen = {root}
    frontier = [root]
    while frontier:
        i = frontier.pop()
        for j in live:
            if j not in seen and i in listens.get(j, frozenset()):
                seen.add(j)
                frontier.append(j)
    return seen


def has_spanning_tree(listens: Mapping[str, frozenset[str]], live: frozenset[str]) -> bool:
    """Paper Theorem 1's condition on the live subgraph: some boat is heard by all (docs/method.md
    §6.3)."""
    if len(live) <= 1:
        return True
    return any(reachable_from(root, listens, live) >= live for root in live)


def spanning_tree_problem(listens: Mapping[str, frozenset[str]]) -> str | None:
    """None when the whole graph has a spanning tree (`has_spanning_tree`: some boat is heard,
    directly or through others, by every boat), else one line naming the parts that keep it
    from having one.

    A graph in pieces names its connected pieces (`{usv1,usv2} | {usv3,usv4,usv5}`; a boat
    without an edge is a piece of its own). A graph in one piece whose directed edges leave no
    boat heard by all names the groups that hear no boat outside themselves: there are two or
    more, and none of them hears another.
    """
    boats = frozenset(listens)
    if has_spanning_tree(listens, boats):
        return None
    prefix = "fleet graph has no spanning tree: "
    pieces = graph_pieces(listens)
    if len(pieces) > 1:
        return prefix + " | ".join(_boat_set(p) for p in pieces)
    heard_by = {b: frozenset(reachable_from(b, listens, boats)) for b in boats}
    hears = {b: frozenset(c for c in boats if b in heard_by[c]) for b in boats}
    # b's group hears no one outside it when everyone b hears also hears b.
    deaf = sorted({hears[b] for b in boats if hears[b] <= heard_by[b]}, key=_first_boat)
    return (
        prefix
        + "no boat is heard by all: "
        + " and ".join(_boat_set(g) for g in deaf)
        + " hear no boat outside themselves"
    )


def graph_pieces(listens: Mapping[str, frozenset[str]]) -> list[frozenset[str]]:
    """The connected pieces of the graph, edges taken both ways."""
    links: dict[str, set[str]] = {b: set(s) for b, s in listens.items()}
    for b, heard in listens.items():
        for a in heard:
            links[a].add(b)
    left = set(links)
    pieces = []
    while left:
        start = min(left, key=_natural)
        piece, frontier = {start}, [start]
        while frontier:
            for other in links[frontier.pop()]:
                if other not in piece:
                    piece.add(other)
                    frontier.append(other)
        left -= piece
        pieces.append(frozenset(piece))
    return pieces


def _natural(name: str) -> tuple[tuple[int, int | str], ...]:
    """usv2 before usv10."""
    return tuple((0, int(t)) if t.isdigit() else (1, t) for t in re.split(r"(\d+)", name) if t)


def _first_boat(group: frozenset[str]) -> tuple[tuple[int, int | str], ...]:
    return min(_natural(b) for b in group)


def _boat_set(group: frozenset[str]) -> str:
    return "{" + ",".join(sorted(group, key=_natural)) + "}"


def laplacian(listens: Mapping[str, frozenset[str]], order: list[str]) -> list[list[float]]:
    """L = diag(row sums of A) - A with unit weights (docs/method.md §6.3); rows in `order`."""
    index = {b: k for k, b in enumerate(order)}
    lap = [[0.0] * len(order) for _ in order]
    for j in order:
        for i in listens[j]:
            lap[index[j]][index[i]] -= 1.0
            lap[index[j]][index[j]] += 1.0
    return lap


def coordination_error_m(xi_self_m: float, xi_neighbours_m: Iterable[float]) -> float:
    """e_j = sum_i (xi_j - xi_i) (docs/method.md §6.2)."""
    return sum(xi_self_m - xi for xi in xi_neighbours_m)


def coordinated_speed_mps(u_d_mps: float, e_m: float, cfg: CoordinationConfig) -> float:
    """u_cj = u_d - h (2/pi) atan(e_j / ell) (docs/method.md §6.2, paper eq. 36 corrected)."""
    return u_d_mps - cfg.h_mps * (2.0 / math.pi) * math.atan(e_m / cfg.ell_m)


def check_offsets_feasible(path: Path, slots: Mapping[str, Slot]) -> list[str]:
    """Every lateral offset must satisfy |kappa l| <= MAX_OFFSET_RADIUS_FRACTION (docs/method.md
    §6.2).

    Returns one line per infeasible slot (empty when all are feasible).
    """
    r_min = path.min_radius_m
    problems = []
    for boat, slot in slots.items():
        if abs(slot.lateral_m) > MAX_OFFSET_RADIUS_FRACTION * r_min:
            problems.append(
                f"{boat}: lateral offset {slot.lateral_m:+.1f} m exceeds "
                f"{MAX_OFFSET_RADIUS_FRACTION:g} x the path's minimum radius {r_min:.1f} m"
            )
    return problems


@dataclass(frozen=True, slots=True)
class AlongTrack:
    """A boat's progress on the reference path: s (arc length of its projection) and s_dot."""

    s_m: float
    s_dot_mps: float
    w: float  # reference-path parameter of the projection (warm start for the next one)
    lateral_m: float  # signed distance from the reference path (+ starboard)
    kappa_per_m: float  # reference curvature at the projection


def along_track(
    reference: Path, x_m: float, y_m: float, vg_x_mps: float, vg_y_mps: float, w_guess: float
) -> AlongTrack:
    """Project a position onto the reference path (docs/method.md §6.1: s_j in reference arc
    length).

    s_dot is the ground velocity along the tangent, scaled from the boat's offset line to the
    reference line: on a curve a boat at lateral distance d covers (1 - kappa d) times the arc.
    """
    w = project(reference, x_m, y_m, w_guess)
    frame = reference.frame(w)
    _, lateral = errors(frame, x_m, y_m)
    along_v = vg_x_mps * math.cos(frame.gamma_p_rad) + vg_y_mps * math.sin(frame.gamma_p_rad)
    scale = 1.0 - frame.kappa_per_m * lateral
    s_dot = along_v / scale if scale > 0.1 else along_v
    return AlongTrack(reference.arc_length(w), s_dot, w, lateral, frame.kappa_per_m)


@dataclass(frozen=True, slots=True)
class NeighbourState:
    """What the law needs of a neighbour: its s and s_dot at fleet time t_stamp."""

    s_m: float
    s_dot_mps: float
    t_fleet_s: float


@dataclass(frozen=True, slots=True)
class FormationOutput:
    u_c_mps: float  # the formation's speed reference for this slot (before curvature scaling)
    u_own_mps: float  # what this boat commands: (1 - kappa l) u_c
    e_m: float  # coordination error [L xi]_j
    xi_m: float  # own slot-normalised along-track position
    neighbours_used: int
    fallback: bool  # no live neighbour: u_c = u_d


class FormationMember:
    """One boat's side of the law: its slot and the neighbours it listens to."""

    def __init__(
        self,
        boat_id: str,
        slots: Mapping[str, Slot],
        neighbours: frozenset[str],
        cfg: CoordinationConfig,
    ) -> None:
        self.boat_id = boat_id
        self.slots = dict(slots)
        self.slot = self.slots[boat_id]
        self.neighbours = neighbours
        self.cfg = cfg

    @classmethod
    def from_spec(cls, spec: FormationSpec, boat_id: str) -> FormationMember:
        slots = {b: spec.slot(b) for b in spec.slots}
        return cls(boat_id, slots, spec.listens_to()[boat_id], spec.coordination)

    def speed_command(
        self,
        t_fleet_s: float,
        own: AlongTrack,
        live: Mapping[str, NeighbourState],
        u_d_mps: float,
    ) -> FormationOutput:
        """u_c from the neighbours that are live now (the caller has dropped stale ones)."""
        cfg = self.cfg
        xi_self = own.s_m - self.slot.along_m
        xi_others = []
        for boat in self.neighbours:
            state = live.get(boat)
            if state is None:
                continue
            s_i = state.s_m
            if cfg.extrapolate:
                age = min(max(t_fleet_s - state.t_fleet_s, 0.0), cfg.max_extrapolation_s)
                s_i += state.s_dot_mps * age
            xi_others.append(s_i - self.slots[boat].along_m)
        if not xi_others:
            u_c = u_d_mps
            e = 0.0
        else:
            e = coordination_error_m(xi_self, xi_others)
            u_c = coordinated_speed_mps(u_d_mps, e, cfg)
        scale = 1.0 - own.kappa_per_m * self.slot.lateral_m if cfg.curvature_scaling else 1.0
        return FormationOutput(u_c, scale * u_c, e, xi_self, len(xi_others), not xi_others)
