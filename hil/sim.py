"""In-process simulator: the control tick called directly, the plant integrated between ticks.

The controller gets the plant's true state (converted to its pivot point with ITS OWN model), as
the paper assumes; the estimator comes with the MAVLink work. Commands are held between ticks
(zero-order hold); a bench thrust curve (docs/method.md §2.6) takes them through the thruster
model to the propellers first. Metrics are computed from the plant's truth only.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hil.hull import forces_through_thrusters
from hil.metrics import (
    BoatTrace,
    compute_metrics,
    fence_metrics,
    formation_metrics,
    separation_metrics,
    time_in_state_s,
)
from hil.plant import Plant, PlantState
from hil.scenario import ResolvedScenario, boat_speed_mps, resolve
from hil.scoring import fence_area_of
from onboard.core.autopilot import Autopilot, TickOutput
from onboard.core.control import through_water_speed
from onboard.core.estimate import nav_from_body_state
from onboard.core.fence import FenceGuard, fence_input
from onboard.core.formation import (
    AlongTrack,
    FormationMember,
    NeighbourState,
    along_track,
    check_offsets_feasible,
)
from onboard.core.path import Path as Track
from onboard.core.path import build_path, errors, project, slot_path
from onboard.core.schema import to_plain
from onboard.core.separation import FenceLimit, Neighbour, SeparationLayer
from onboard.core.tick import AVOID_STATE_CODE, separation_input
from onboard.core.vessel import VesselModel

Progress = Callable[[str], None]


@dataclass(frozen=True)
class RunResult:
    variant: str
    sim_time_s: float
    wall_time_s: float
    traces: dict[str, BoatTrace]
    extras: dict[str, dict[str, np.ndarray]]  # per boat: beta_hat, lookahead, u_ref, ...
    fence_events: list[dict[str, object]]  # layer changes: {t_s, boat, layer}
    separation_events: list[dict[str, object]]  # what each boat said: {t_s, boat, text}


_EXTRA_KEYS = (
    "beta_hat", "lookahead_m", "u_ref_mps", "psi_r_rad", "v_b_mps", "w", "s_m", "xi_m",
    "x_body_m", "y_body_m", "avoid", "cpa_m",
)  # fmt: skip


def run(resolved: ResolvedScenario, progress: Progress | None = None) -> RunResult:
    """Run one scenario variant to its end (duration, or every boat at the end of its path)."""
    cfg = resolved.config
    vessel = VesselModel(resolved.vessel)
    plant = Plant(resolved.plant, cfg.current, cfg.wind)
    # A bench propeller curve acts on the sticks the thruster model (hil.thrusters) gives for the
    # controller's forces, as in the rig; without one the plant gets the forces themselves.
    curve = cfg.plant.hull.thrust_curve
    reference = build_path(cfg.path)
    own_paths: dict[str, Track] = {
        b: build_path(spec.path) if spec.path is not None else reference
        for b, spec in cfg.boats.items()
    }
    members: dict[str, FormationMember] = {}
    if cfg.formation is not None:
        slots = {b: cfg.formation.slot(b) for b in cfg.boats}
        problems = check_offsets_feasible(reference, slots)
        if problems:
            raise ValueError("formation: " + "; ".join(problems))
        for b in cfg.boats:
            members[b] = FormationMember.from_spec(cfg.formation, b)
            own_paths[b] = slot_path(reference, slots[b].lateral_m)
    area = fence_area_of(resolved)
    guards = {b: FenceGuard(area, cfg.fence) for b in cfg.boats} if area is not None else {}
    fence_limit = FenceLimit(area.signed_distance, cfg.fence.margin_m) if area is not None else None
    # Every boat of a fleet runs the separation layer on the others' exact, current states.
    length_m = resolved.vessel.length_m
    separation = {
        b: SeparationLayer(cfg.separation, b, length_m)
        for b in cfg.boats
        if cfg.separation.enabled and len(cfg.boats) > 1
    }
    last_out: dict[str, TickOutput] = {}
    n_sub = round(cfg.plant_rate_hz / cfg.control_rate_hz)
    dt_plant = 1.0 / cfg.plant_rate_hz
    dt_ctrl = 1.0 / cfg.control_rate_hz
    n_ticks = math.floor(cfg.duration_s / dt_ctrl + 1e-9) + 1

    boats = list(cfg.boats)
    states = {}
    pilots = {}
    w_true: dict[str, float] = {}
    w_ref: dict[str, float] = {}
    layers: dict[str, str] = {}
    fence_events: list[dict[str, object]] = []
    separation_events: list[dict[str, object]] = []
    cols: dict[str, dict[str, list[float]]] = {}
    for b in boats:
        ini = cfg.boats[b].initial
        states[b] = PlantState(
            ini.x_m, ini.y_m, math.radians(ini.psi_deg), ini.u_mps, ini.v_mps, ini.r_rad_s
        )
        pilots[b] = Autopilot(vessel, own_paths[b], cfg.autopilot)
        cols[b] = {k: [] for k in (*_TRACE_KEYS, *_EXTRA_KEYS)}
    wall0 = time.perf_counter()
    t = 0.0
    done = dict.fromkeys(boats, False)
    next_report = 0.0
    for k in range(n_ticks):
        t = k * dt_ctrl
        Vx, Vy = cfg.current.velocity(t)
        commands = {}
        navs = {}
        progress_of: dict[str, AlongTrack] = {}
        for b in boats:
            s = states[b]
            nav = navs[b] = nav_from_body_state(
                vessel, s.x_m, s.y_m, s.psi_rad, s.u_mps, s.v_mps, s.r_rad_s, Vx, Vy
            )
            w0 = w_ref.get(b, reference.nearest(nav.x_m, nav.y_m))
            at = along_track(reference, nav.x_m, nav.y_m, nav.vg_x_mps, nav.vg_y_mps, w0)
            progress_of[b], w_ref[b] = at, at.w
        # In process the neighbours' states are exact and current (no radio in between).
        shared = {b: NeighbourState(at.s_m, at.s_dot_mps, t) for b, at in progress_of.items()}
        fleet_view = [
            Neighbour(
                b,
                t,
                n.x_m,
                n.y_m,
                math.atan2(n.vg_y_mps, n.vg_x_mps),
                math.hypot(n.vg_x_mps, n.vg_y_mps),
                length_m,
                not done[b],
            )
            for b, n in navs.items()
        ]
        for b in boats:
            nav = navs[b]
            s = states[b]
            u_mission = boat_speed_mps(cfg, b)
            xi = progress_of[b].s_m
            if b in members:
                fo = members[b].speed_command(t, progress_of[b], shared, u_mission)
                u_mission, xi = fo.u_own_mps, fo.xi_m
            fence_cmd = None
            if b in guards:
                fi = fence_input(
                    nav, resolved.vessel, cfg.autopilot.control.limits,
                    pilots[b].path_tangent_rad(), u_mission,
                )  # fmt: skip
                fs = guards[b].update(fi)
                fence_cmd = fs.command
                if fs.layer != layers.get(b, "clear"):
                    fence_events.append({"t_s": t, "boat": b, "layer": fs.layer})
                layers[b] = fs.layer
            sep_cmd = None
            avoid, cpa_m = 0.0, math.nan
            if b in separation:
                others = [n for n in fleet_view if n.boat_id != b]
                inp = separation_input(
                    pilots[b], nav, u_mission, others, last_out.get(b), fence_limit, fence_cmd
                )
                sep = separation[b].update(t, inp)
                sep_cmd = sep.command
                avoid, cpa_m = AVOID_STATE_CODE[sep.state], sep.min_cpa_m
                for text in sep.events:
                    separation_events.append({"t_s": t, "boat": b, "text": text})
            u_water = through_water_speed(
                cfg.mission.speed_reference, u_mission, nav.current_x_mps, nav.current_y_mps,
                pilots[b].path_tangent_rad(),
            )  # fmt: skip
            out = last_out[b] = pilots[b].tick(nav, t, u_water, fence_cmd, sep_cmd)
            commands[b] = (out.surge_force_n, out.yaw_moment_nm)
            # Truth: the controller's pivot point projected orthogonally onto its own path.
            path = own_paths[b]
            w_guess = w_true.get(b, out.w)
            w_true[b] = project(path, nav.x_m, nav.y_m, w_guess)
            _, y_e_true = errors(path.frame(w_true[b]), nav.x_m, nav.y_m)
            c = cols[b]
            for key, value in (
                ("t_s", t), ("x_m", nav.x_m), ("y_m", nav.y_m), ("psi_rad", s.psi_rad),
                ("u_mps", s.u_mps), ("r_rad_s", s.r_rad_s), ("y_e_m", y_e_true),
                ("psi_d_rad", out.psi_d_rad), ("u_mission_mps", out.u_mission_mps),
                ("T_u_n", out.surge_force_n), ("T_r_nm", out.yaw_moment_nm),
                ("beta_hat", out.beta_hat), ("lookahead_m", out.lookahead_m),
                ("u_ref_mps", out.u_ref_mps), ("psi_r_rad", out.psi_r_rad),
                ("v_b_mps", nav.v_b_mps), ("w", out.w), ("s_m", progress_of[b].s_m),
                ("xi_m", xi), ("x_body_m", s.x_m), ("y_body_m", s.y_m), ("avoid", avoid),
                ("cpa_m", cpa_m),
            ):  # fmt: skip
                c[key].append(value)
            if out.path_complete and cfg.stop_at_path_end and layers.get(b, "clear") == "clear":
                done[b] = True
        if all(done.values()):
            break
        for b in boats:
            T_u, T_r = commands[b]
            if not curve.is_model:
                T_u, T_r = forces_through_thrusters(cfg.hil.thrusters, curve, T_u, T_r)
            for i in range(n_sub):
                plant.step(states[b], t + i * dt_plant, dt_plant, T_u, T_r)
        if progress is not None and t >= next_report:
            b0 = boats[0]
            y_e0, u0 = cols[b0]["y_e_m"][-1], states[b0].u_mps
            progress(
                f"  [{resolved.variant}] t={t:6.1f} s  {b0}: y_e={y_e0:+8.3f} m  u={u0:5.2f} m/s"
            )
            next_report += 50.0
    wall = time.perf_counter() - wall0
    traces = {}
    extras = {}
    for b in boats:
        c = cols[b]
        px, py = own_paths[b].sample(400)
        traces[b] = BoatTrace(
            **{key: np.asarray(c[key]) for key in _TRACE_KEYS}, path_x_m=px, path_y_m=py
        )
        extras[b] = {key: np.asarray(c[key]) for key in _EXTRA_KEYS}
    return RunResult(resolved.variant, t, wall, traces, extras, fence_events, separation_events)


_TRACE_KEYS = (
    "t_s", "x_m", "y_m", "psi_rad", "u_mps", "r_rad_s", "y_e_m",
    "psi_d_rad", "u_mission_mps", "T_u_n", "T_r_nm",
)  # fmt: skip


def metrics_for(resolved: ResolvedScenario, result: RunResult) -> dict[str, object]:
    cfg = resolved.config
    window = (cfg.steady_start_s, cfg.steady_end_s)
    doc: dict[str, object] = {
        "sim_time_s": result.sim_time_s,
        "wall_time_s": result.wall_time_s,
        "config": to_plain(cfg) | {"plant_params": to_plain(resolved.plant)},
        "boats": {
            b: compute_metrics(tr, cfg.settle_band_m, window).to_dict()
            for b, tr in result.traces.items()
        },
    }
    area = fence_area_of(resolved)
    if area is not None:
        boats_doc = doc["boats"]
        assert isinstance(boats_doc, dict)
        for b, tr in result.traces.items():
            boats_doc[b].update(fence_metrics(area, tr.x_m, tr.y_m))
        doc["fence_events"] = result.fence_events
    boats = list(result.traces)
    boats_doc = doc["boats"]
    assert isinstance(boats_doc, dict)
    for b in boats:
        boats_doc[b]["avoid_time_s"] = time_in_state_s(
            result.traces[b].t_s, result.extras[b]["avoid"] > 0.5
        )
    if len(boats) > 1:
        n = min(len(result.traces[b].t_s) for b in boats)
        t = result.traces[boats[0]].t_s[:n]
        x = np.column_stack([result.extras[b]["x_body_m"][:n] for b in boats])
        y = np.column_stack([result.extras[b]["y_body_m"][:n] for b in boats])
        formation: dict[str, object] = {}
        if cfg.formation is not None:
            xi = np.column_stack([result.extras[b]["xi_m"][:n] for b in boats])
            formation = dict(formation_metrics(t, xi, x, y, window).to_dict())
        formation.update(separation_metrics(boats, x, y))
        doc["formation"] = formation
        if result.separation_events:
            doc["separation_events"] = result.separation_events
    return doc


def run_file(
    scenario_path: str | Path,
    out_dir: str | Path,
    variant: str | None = None,
    plots: bool = True,
    progress: Progress | None = print,
) -> dict[str, object]:
    """`usv-hil sim`: run the variants of a scenario file and write metrics, CSVs and plots."""
    resolved = resolve(scenario_path, variant)  # every variant validated before any runs
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs: dict[str, object] = {}
    all_traces = {}
    all_extras = {}
    for r in resolved:
        if progress:
            progress(f"{r.config.name} / {r.variant}: running {r.config.duration_s:.0f} s")
        result = run(r, progress)
        runs[r.variant] = metrics_for(r, result)
        all_traces[r.variant] = result.traces
        all_extras[r.variant] = result.extras
        for b, tr in result.traces.items():
            tr.to_csv(out / f"{r.variant}_{b}.csv")
            extra = result.extras[b]
            np.savetxt(
                out / f"{r.variant}_{b}_controller.csv",
                np.column_stack([tr.t_s, *extra.values()]),
                delimiter=",",
                header=",".join(["t_s", *extra]),
                comments="",
                fmt="%.9g",
            )
        if progress:
            rt = result.sim_time_s / max(result.wall_time_s, 1e-9)
            sim_s, wall_s = result.sim_time_s, result.wall_time_s
            progress(f"  done: {sim_s:.1f} s simulated in {wall_s:.2f} s ({rt:.0f}x real time)")
            for b, m in runs[r.variant]["boats"].items():  # type: ignore[index]
                progress("  " + b + ": " + ", ".join(f"{k}={_fmt(v)}" for k, v in m.items()))
    name = resolved[0].config.name
    doc: dict[str, object] = {"scenario": name, "runs": runs}
    (out / "metrics.json").write_text(json.dumps(_finite(doc), indent=2, allow_nan=False) + "\n")
    if plots:
        try:
            from hil.plots import plot_runs

            files = plot_runs(all_traces, out, name)
            if resolved[0].config.formation is not None:
                files += _plot_formation(all_traces, all_extras, out, name)
            if progress:
                progress(f"plots: {', '.join(p.name for p in files)}")
        except RuntimeError as exc:  # matplotlib missing: metrics and CSVs are still written
            if progress:
                progress(f"plots skipped: {exc}")
    if progress:
        progress(summary_table(runs))
        progress(f"wrote {out / 'metrics.json'}")
    return doc


def _plot_formation(
    traces: dict[str, dict[str, BoatTrace]],
    extras: dict[str, dict[str, dict[str, np.ndarray]]],
    out: Path,
    name: str,
) -> list[Path]:
    """The paper's Figs. 19-21 for a formation: longitudinal, heading and speed errors."""
    from hil.metrics import formation_errors, wrap_to_pi
    from hil.plots import plot_per_boat

    times, along, heading, speed = {}, {}, {}, {}
    for variant, per_boat in traces.items():
        boats = list(per_boat)
        n = min(len(per_boat[b].t_s) for b in boats)
        times[variant] = per_boat[boats[0]].t_s[:n]
        err = formation_errors(np.column_stack([extras[variant][b]["xi_m"][:n] for b in boats]))
        along[variant] = {b: err[:, k] for k, b in enumerate(boats)}
        heading[variant] = {
            b: np.degrees(wrap_to_pi(tr.psi_rad[:n] - tr.psi_d_rad[:n]))
            for b, tr in per_boat.items()
        }
        speed[variant] = {b: tr.u_mps[:n] - tr.u_mission_mps[:n] for b, tr in per_boat.items()}
    return [
        plot_per_boat(times, along, out, name),
        plot_per_boat(times, heading, out, name, "heading_error.png", "heading error", "[deg]"),
        plot_per_boat(times, speed, out, name, "speed_error.png", "speed error (u - u_c)", "[m/s]"),
    ]


def _fmt(v: object) -> str:
    return "null" if v is None else f"{v:.4g}" if isinstance(v, float) else str(v)


def _finite(obj: object) -> object:
    """JSON has no NaN or infinity: a diverged run records null, not an invalid file."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj


_SUMMARY_COLUMNS = (
    ("settle_time_s", "settle[s]"),
    ("overshoot_m", "overshoot[m]"),
    ("cross_track_rms_m", "xte_rms[m]"),
    ("cross_track_max_m", "xte_max[m]"),
    ("heading_err_rms_deg", "hdg_rms[deg]"),
    ("speed_err_mean_mps", "du_mean[m/s]"),
    ("speed_err_rms_mps", "du_rms[m/s]"),
    ("peak_thrust_n", "Tu_peak[N]"),
    ("peak_torque_nm", "Tr_peak[Nm]"),
    ("peak_yaw_rate_rad_s", "r_peak[rad/s]"),
)


def summary_table(runs: dict[str, object]) -> str:
    """One line per (variant, boat) with the headline figures, for the console."""
    header = f"{'variant':<22} {'boat':<6} " + " ".join(f"{h:>13}" for _, h in _SUMMARY_COLUMNS)
    lines = [header]
    for variant, doc in runs.items():
        boats = doc["boats"]  # type: ignore[index]
        for boat, m in boats.items():
            cells = " ".join(f"{_fmt(m.get(k)):>13}" for k, _ in _SUMMARY_COLUMNS)
            lines.append(f"{variant:<22} {boat:<6} {cells}")
    return "\n".join(lines)
