"""Scoring a run from the truth only: the emulator's truth records, the fence, the formation.

`usv-hil rig` scores each boat from ``truth_<boat>.csv`` (written by `usv-hil serve`, the plant's
body-origin state) at the controller's pivot point against the boat's own path, with the same
figures of merit as the in-process simulator (:mod:`hil.metrics`); `usv-hil sim` and the rig
share :func:`fence_area_of` so both score the fence against the same area. A run of several
boats adds the closest approach between body origins (docs/rig.md) and each boat's time spent
avoiding. Nothing here reads what an onboard process believes, except what it reports over
MAVLink (NAMED_VALUE_FLOAT: counters, the separation layer's state) into the truth rows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hil.metrics import (
    FORMATION_CONVERGED_M,
    BoatTrace,
    compute_metrics,
    fence_metrics,
    formation_errors,
    formation_metrics,
    separation_metrics,
    time_in_state_s,
)
from hil.scenario import ResolvedScenario, boat_path_spec, boat_speed_mps
from onboard.app.files import build_fence_area
from onboard.core.fence import AllowedArea
from onboard.core.formation import along_track
from onboard.core.geo import LocalFrame
from onboard.core.path import Path as Track
from onboard.core.path import build_path, errors, project, slot_path
from onboard.core.thrusters import normalised_to_forces
from onboard.core.vessel import VesselModel

__all__ = [
    "RigScores",
    "fence_area_of",
    "live_mask",
    "load_truth",
    "own_path_of",
    "recovery_times",
    "score_truth",
    "trace_from_truth",
    "xi_from_truth",
]


def fence_area_of(resolved: ResolvedScenario) -> AllowedArea | None:
    """The scenario's fence in its local frame (hil.datum), or None without one."""
    cfg = resolved.config
    if not cfg.fence.enabled:
        return None
    return build_fence_area(cfg.fence, LocalFrame(cfg.hil.datum), resolved.source.parent)


def load_truth(path: Path) -> dict[str, np.ndarray]:
    data = np.genfromtxt(path, delimiter=",", names=True, dtype=float)
    return {name: np.atleast_1d(data[name]) for name in data.dtype.names or ()}


def own_path_of(r: ResolvedScenario, boat: str) -> Track:
    """The path a boat follows: its own (a fleet without formation), the scenario's, or its
    formation slot's offset of the reference."""
    reference = build_path(boat_path_spec(r.config, boat))
    formation = r.config.formation
    return slot_path(reference, 0.0 if formation is None else formation.slot(boat).lateral_m)


def trace_from_truth(
    r: ResolvedScenario, truth: dict[str, np.ndarray], boat: str | None = None
) -> BoatTrace:
    """Score at the controller's pivot point, from the emulator's truth only."""
    vessel = VesselModel(r.vessel)
    path = own_path_of(r, boat) if boat is not None else build_path(r.config.path)
    x, y, psi = truth["x_m"], truth["y_m"], truth["psi_rad"]
    x_b = x + vessel.eps_m * np.cos(psi)
    y_b = y + vessel.eps_m * np.sin(psi)
    y_e = np.empty_like(x_b)
    w = path.nearest(float(x_b[0]), float(y_b[0]))
    for i in range(len(x_b)):
        w = project(path, float(x_b[i]), float(y_b[i]), w)
        y_e[i] = errors(path.frame(w), float(x_b[i]), float(y_b[i]))[1]
    thr = r.config.hil.thrusters
    forces = [
        normalised_to_forces(thr, a, b)
        for a, b in zip(truth["throttle"], truth["steering"], strict=True)
    ]
    T_u = np.array([f[0] for f in forces])
    T_r = np.array([f[1] for f in forces])
    u_c = truth.get("u_c", np.full_like(psi, np.nan))
    u_d = boat_speed_mps(r.config, boat) if boat is not None else r.config.mission.speed_mps
    u_ref = np.where(np.isfinite(u_c), u_c, u_d)
    psi_d = truth.get("psi_d", np.full_like(psi, np.nan))
    psi_d = np.where(np.isfinite(psi_d), psi_d, psi)  # before the first report: no error
    px, py = path.sample(400)
    return BoatTrace(
        t_s=truth["t_s"], x_m=x_b, y_m=y_b, psi_rad=psi, u_mps=truth["u_mps"],
        r_rad_s=truth["r_rad_s"], y_e_m=y_e, psi_d_rad=psi_d,
        u_mission_mps=u_ref, T_u_n=T_u, T_r_nm=T_r, path_x_m=px, path_y_m=py,
    )  # fmt: skip


def xi_from_truth(
    r: ResolvedScenario, boat: str, trace: BoatTrace, reference: Track | None = None
) -> np.ndarray:
    """xi_j = s_j - a_j from the true pivot positions, s_j in reference arc length
    (docs/method.md §6.1); on the scenario's path, or on `reference` (a fleet mission's)."""
    assert r.config.formation is not None
    reference = build_path(r.config.path) if reference is None else reference
    a = r.config.formation.slot(boat).along_m
    xi = np.empty_like(trace.x_m)
    w = reference.nearest(float(trace.x_m[0]), float(trace.y_m[0]))
    for i in range(len(xi)):
        at = along_track(reference, float(trace.x_m[i]), float(trace.y_m[i]), 0.0, 0.0, w)
        w = at.w
        xi[i] = at.s_m - a
    return xi


def live_mask(t_s: np.ndarray, boats: list[str], events: list[dict[str, Any]]) -> np.ndarray:
    """Which boats are part of the formation at each tick: not while killed or stopped."""
    live = np.ones((len(t_s), len(boats)), dtype=bool)
    for k, boat in enumerate(boats):
        down_since: float | None = None
        for e in sorted((e for e in events if e["boat"] == boat), key=lambda e: e["t_s"]):
            if e["action"] in ("kill", "stop"):
                down_since = e["t_s"] if down_since is None else down_since
            elif e["action"] in ("restart", "cont") and down_since is not None:
                live[(t_s >= down_since) & (t_s < e["t_s"]), k] = False
                down_since = None
        if down_since is not None:
            live[t_s >= down_since, k] = False
    return live


def _cumulative(series: np.ndarray) -> int:
    """Total of a counter sampled over a run in which the counting process restarted."""
    values = np.nan_to_num(np.asarray(series, dtype=float), nan=0.0)
    total = 0.0
    last = 0.0
    for v in values:
        if v < last:  # reset: the process restarted
            total += last
        last = v
    return int(total + last)


def recovery_times(
    t_s: np.ndarray, xi: np.ndarray, live: np.ndarray, events: list[dict[str, Any]]
) -> list[dict[str, Any]]:
    """For each restart/cont: how long until every live |formation error| < 2 m and stays so
    (or until the next fault)."""
    err = np.abs(np.nan_to_num(formation_errors(xi, live), nan=0.0))
    bad = np.any(err >= FORMATION_CONVERGED_M, axis=1)
    out = []
    times = sorted(e["t_s"] for e in events)
    for e in events:
        if e["action"] not in ("restart", "cont"):
            continue
        t0 = e["t_s"]
        later = [t for t in times if t > t0]
        t1 = later[0] if later else math.inf
        seg = (t_s >= t0) & (t_s < t1)
        idx = np.flatnonzero(seg)
        if idx.size == 0:
            continue
        bad_idx = idx[bad[idx]]
        if bad_idx.size == 0:
            rec: float | None = 0.0
        elif bad_idx[-1] == idx[-1]:
            rec = None  # still out at the end of the segment
        else:
            rec = float(t_s[bad_idx[-1] + 1] - t0)
        out.append({"t_s": t0, "boat": e["boat"], "action": e["action"], "recovered_after_s": rec})
    return out


# NAMED_VALUE_FLOAT "avoid" is 0 clear, 1 avoiding, 2 blind: above this the boat was not clear.
_AVOID_ACTIVE = 0.5


@dataclass(frozen=True)
class RigScores:
    """A rig run's figures: per boat (path following, fence, counters) and for the fleet."""

    boats: dict[str, dict[str, Any]]
    # A formation's figures, and for every run of several boats the closest approach
    # (min_separation_m, min_separation_pair); None for a lone boat.
    formation: dict[str, Any] | None


def score_truth(r: ResolvedScenario, out_dir: Path, events: list[dict[str, Any]]) -> RigScores:
    """Score a finished rig run from the truth records in out_dir.

    `events` are the process faults as applied ({t_s, boat, action}): a boat is not part of
    the formation while it is killed or stopped. Each boat's scored trace is written beside its
    truth, as ``<variant>_<boat>.csv`` (the same layout `usv-hil sim` writes).
    """
    cfg = r.config
    boats = list(cfg.boats)
    fleet = len(boats) > 1
    per_boat: dict[str, Any] = {}
    traces = {}
    truths = {}
    window = (cfg.steady_start_s, cfg.steady_end_s)
    for b in cfg.boats:
        truth = truths[b] = load_truth(out_dir / f"truth_{b}.csv")
        trace = traces[b] = trace_from_truth(r, truth, b)
        trace.to_csv(out_dir / f"{r.variant}_{b}.csv")
        per_boat[b] = compute_metrics(trace, cfg.settle_band_m, window).to_dict()
        if fleet:
            # Reported by each usv-onboard over MAVLink (NAMED_VALUE_FLOAT), counted across
            # restarts (a restarted process starts its counters from zero).
            for name in ("peer_rej", "fallbacks"):
                per_boat[b][name] = _cumulative(truth.get(name, np.zeros(1)))
            # Avoiding or blind (the separation layer's "avoid" report), zero-order hold.
            avoid = np.nan_to_num(truth.get("avoid", np.zeros_like(truth["t_s"])), nan=0.0)
            per_boat[b]["avoid_time_s"] = time_in_state_s(truth["t_s"], avoid > _AVOID_ACTIVE)
    area = fence_area_of(r)
    if area is not None:
        for b, tr in traces.items():
            per_boat[b].update(fence_metrics(area, tr.x_m, tr.y_m))
    formation: dict[str, Any] | None = None
    if fleet:
        n = min(len(tr.t_s) for tr in traces.values())
        t = traces[boats[0]].t_s[:n]
        formation = {}
        if cfg.formation is not None:
            xi = np.column_stack([xi_from_truth(r, b, traces[b])[:n] for b in boats])
            x = np.column_stack([traces[b].x_m[:n] for b in boats])
            y = np.column_stack([traces[b].y_m[:n] for b in boats])
            live = live_mask(t, boats, events)
            formation.update(formation_metrics(t, xi, x, y, window, live).to_dict())
            formation["recovery"] = recovery_times(t, xi, live, events)
        # The closest approach between body origins (the truth's x_m, y_m, not the pivot points
        # the path figures use), as docs/rig.md defines min_separation_m.
        formation.update(
            separation_metrics(
                boats,
                np.column_stack([truths[b]["x_m"][:n] for b in boats]),
                np.column_stack([truths[b]["y_m"][:n] for b in boats]),
            )
        )
    return RigScores(per_boat, formation)
