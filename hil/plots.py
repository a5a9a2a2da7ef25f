"""Comparison plots of several controller variants, in the manner of the paper's Figures 4-15.

matplotlib is an optional dependency (the ``plot`` extra), so it is imported only inside the
plotting functions; the rest of the package, and this module, import without it.

Colour identifies the variant and is the same in every figure. Variants are drawn widest first
and each next one narrower, so a variant that coincides with another still shows as a coloured
edge around it. With several boats the time series get one row per boat, while the track plot
shows all boats together (as a formation is judged) with each boat's id at the start of its
path. Each figure answers one question:

- ``track.png``: where the boats went, the whole run and (right) the approach to the path,
  where the variants differ; the reference path is drawn over the tracks;
- ``cross_track.png``: y_e, linear over the approach, and its envelope (the running maximum of
  |y_e|) on a log scale against the settle band and the steady window, with each variant's
  steady RMS in the legend;
- ``heading.png``: the heading error wrap(psi - psi_d), the same two ways;
- ``thrust.png``, ``torque.png``: T_u and T_r against the force limits, with each variant's time
  at a limit in the legend;
- ``surge.png``: u against the mission speed.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from hil.metrics import BoatTrace, FloatArray, time_in_state_s, wrap_to_pi

__all__ = [
    "MatplotlibMissingError",
    "RunMarks",
    "approach_box",
    "approach_end_s",
    "envelope_window_s",
    "marks_from_metrics",
    "plot_per_boat",
    "plot_runs",
    "pyplot",
    "running_max_abs",
]

_FIG_WIDTH_IN = 10.0
_WIDE_FIG_WIDTH_IN = 14.0
_DPI = 150
# Line widths of the first (widest) and the last (narrowest) variant.
_WIDEST_LW = 3.4
_NARROWEST_LW = 1.1
_REFERENCE_STYLE: dict[str, Any] = {
    "color": "k",
    "linestyle": (0, (5, 3)),
    "linewidth": 1.0,
    "alpha": 0.9,
    "zorder": 5,
}
# A sample within this fraction of a force limit counts as at the limit.
_AT_LIMIT_REL = 1e-3


class MatplotlibMissingError(RuntimeError):
    """matplotlib (the ``plot`` extra) is not installed: the figures cannot be drawn."""


def pyplot() -> Any:
    """matplotlib.pyplot on the Agg backend (files only, no display)."""
    try:
        import matplotlib
    except ImportError as exc:
        raise MatplotlibMissingError(
            "plotting needs matplotlib: install the 'plot' extra, e.g. "
            "pip install 'usv-autopilot[plot]'"
        ) from exc
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


@dataclass(frozen=True)
class RunMarks:
    """What one variant's figures mark beside its curves; None leaves the mark out."""

    settle_band_m: float | None = None
    steady_start_s: float | None = None
    steady_end_s: float | None = None  # None: to the end of the run
    surge_limits_n: tuple[float, float] | None = None  # (lowest, highest) T_u reachable
    yaw_limit_nm: float | None = None  # |T_r| reachable


def marks_from_metrics(path: Path) -> dict[str, RunMarks]:
    """Each variant's marks from a metrics.json's resolved configuration: the settle band, the
    steady window and the controller's configured force limits (`autopilot.control.limits`,
    absent for an unlimited controller). An unreadable file gives no marks."""
    try:
        doc = json.loads(Path(path).read_text())
        runs = doc["runs"]
    except (OSError, ValueError, KeyError, TypeError):
        return {}
    marks: dict[str, RunMarks] = {}
    for variant, run in runs.items():
        cfg = run.get("config") if isinstance(run, dict) else None
        if not isinstance(cfg, dict):
            continue
        limits = ((cfg.get("autopilot") or {}).get("control") or {}).get("limits") or {}
        forward = _number(limits.get("max_surge_force_n"))
        reverse = _number(limits.get("max_reverse_surge_force_n"))
        marks[variant] = RunMarks(
            settle_band_m=_number(cfg.get("settle_band_m")),
            steady_start_s=_number(cfg.get("steady_start_s")),
            steady_end_s=_number(cfg.get("steady_end_s")),
            surge_limits_n=None
            if forward is None
            else (-(reverse if reverse is not None else forward), forward),
            yaw_limit_nm=_number(limits.get("max_yaw_moment_nm")),
        )
    return marks


def _number(value: object) -> float | None:
    return float(value) if isinstance(value, int | float) and math.isfinite(value) else None


def _boat_ids(traces: Mapping[str, Mapping[str, BoatTrace]]) -> list[str]:
    """Boats in first-seen order; a variant may lack a boat (e.g. a run that was cut short)."""
    seen: dict[str, None] = {}
    for boats in traces.values():
        for boat in boats:
            seen.setdefault(boat, None)
    return list(seen)


def _widths(n: int) -> list[float]:
    """Line widths, widest first, so coinciding variants stay visible as nested bands."""
    if n <= 1:
        return [1.6] * n
    step = (_WIDEST_LW - _NARROWEST_LW) / (n - 1)
    return [_WIDEST_LW - i * step for i in range(n)]


def heading_error_deg(trace: BoatTrace) -> FloatArray:
    """wrap(psi - psi_d) in degrees: the heading error the controller acts on."""
    return np.degrees(wrap_to_pi(trace.psi_rad - trace.psi_d_rad))


def _steady(trace: BoatTrace, mark: RunMarks) -> npt.NDArray[np.bool_]:
    """Which samples are in the steady window (the last half of the run without one)."""
    t = trace.t_s
    start = mark.steady_start_s if mark.steady_start_s is not None else float(t[0] + t[-1]) / 2
    window = t >= start
    if mark.steady_end_s is not None:
        window &= t <= mark.steady_end_s
    return window


def _off_path(trace: BoatTrace) -> npt.NDArray[np.bool_]:
    """Samples well off the path: |y_e| above max(1 m, 5 x the run's median |y_e| over its last
    half), so a steady offset or sensor noise is not counted."""
    ae = np.abs(trace.y_e_m)
    tail = ae[ae.size // 2 :]
    tail = tail[np.isfinite(tail)]
    level = float(np.median(tail)) if tail.size else 0.0
    off: npt.NDArray[np.bool_] = np.isfinite(ae) & (ae > max(1.0, 5.0 * level))
    return off


def approach_box(
    traces: Mapping[str, Mapping[str, BoatTrace]],
) -> tuple[float, float, float, float]:
    """(x0, x1, y0, y1), a square around every start position and every sample well off its
    path (:func:`_off_path`), padded: the approach, and any later excursion (an avoidance, a
    failsafe)."""
    xs: list[FloatArray] = []
    ys: list[FloatArray] = []
    for boats in traces.values():
        for tr in boats.values():
            off = _off_path(tr)
            off[0] = True
            xs.append(tr.x_m[off])
            ys.append(tr.y_m[off])
    x = np.concatenate(xs) if xs else np.zeros(1)
    y = np.concatenate(ys) if ys else np.zeros(1)
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = (x[ok], y[ok]) if np.any(ok) else (np.zeros(1), np.zeros(1))
    x0, x1, y0, y1 = float(x.min()), float(x.max()), float(y.min()), float(y.max())
    pad = 0.12 * max(x1 - x0, y1 - y0) + 5.0
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    half = max((x1 - x0) / 2 + pad, (y1 - y0) / 2 + pad, 15.0)
    return cx - half, cx + half, cy - half, cy + half


def approach_end_s(traces: Mapping[str, Mapping[str, BoatTrace]]) -> float:
    """A time by which every boat is back near its path for good (its last sample well off the
    path, plus 30 % and 10 s), at most the end of the longest run."""
    end = 0.0
    last = 0.0
    for boats in traces.values():
        for tr in boats.values():
            end = max(end, float(tr.t_s[-1]))
            off = np.flatnonzero(_off_path(tr))
            if off.size:
                last = max(last, float(tr.t_s[off[-1]]))
    return min(end, 1.3 * last + 10.0) if end > 0.0 else 1.0


def envelope_window_s(traces: Mapping[str, Mapping[str, BoatTrace]]) -> float:
    """The window of the steady-state panels' running maximum: 5 % of the longest run, at least
    10 s (longer than the oscillations of a path-following loop, short against the run)."""
    end = max(
        (float(tr.t_s[-1] - tr.t_s[0]) for b in traces.values() for tr in b.values()), default=0.0
    )
    return max(10.0, 0.05 * end)


def running_max_abs(
    t_s: FloatArray, values: FloatArray, window_s: float
) -> tuple[FloatArray, FloatArray]:
    """(t, max |values| over the window centred on t), on blocks of a tenth of the window: the
    envelope of an error, which a settle band compares with directly (settled: the envelope
    stays inside the band). NaN where the window holds no finite value."""
    n = t_s.size
    if n == 0:
        return t_s, values
    dt = float(np.median(np.diff(t_s))) if n > 1 else 1.0
    block = max(1, int(window_s / max(dt, 1e-9) / 10))
    n_blocks = -(-n // block)
    a = np.full(n_blocks * block, -np.inf)
    a[:n] = np.where(np.isfinite(values), np.abs(values), -np.inf)
    block_max = a.reshape(n_blocks, block).max(axis=1)
    half = 5
    padded = np.concatenate([np.full(half, -np.inf), block_max, np.full(half, -np.inf)])
    env = np.lib.stride_tricks.sliding_window_view(padded, 2 * half + 1).max(axis=1)
    starts = np.arange(n_blocks) * block
    ends = np.minimum(starts + block, n) - 1
    t_mid = (t_s[starts] + t_s[ends]) / 2.0
    return t_mid, np.where(np.isfinite(env), env, np.nan)


def _levels(
    marks: Mapping[str, RunMarks], variants: Sequence[str], value: Callable[[RunMarks], Any]
) -> list[tuple[Any, list[str]]]:
    """Distinct values of a mark and the variants that have each, in first-seen order."""
    groups: dict[Any, list[str]] = {}
    for v in variants:
        m = marks.get(v)
        val = value(m) if m is not None else None
        if val is not None:
            groups.setdefault(val, []).append(v)
    return list(groups.items())


def plot_runs(
    traces: Mapping[str, Mapping[str, BoatTrace]],
    out_dir: Path,
    title: str,
    marks: Mapping[str, RunMarks] | None = None,
) -> list[Path]:
    """Write track, cross_track, surge, thrust, heading and torque PNGs comparing the variants.

    ``traces[variant][boat_id]`` is one boat's run; ``marks[variant]`` what its figures mark
    (settle band, steady window, force limits). Without ``marks``, those of the metrics.json
    in ``out_dir`` are used (`usv-hil sim` writes it before its figures). Returns the written
    paths in that order.
    """
    plt = pyplot()
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch, Rectangle

    boats = _boat_ids(traces)
    if not boats:
        raise ValueError("no traces to plot")
    out_dir = Path(out_dir)
    if marks is None:
        marks = marks_from_metrics(out_dir / "metrics.json")
    variants = list(traces)
    colours = {variant: f"C{i % 10}" for i, variant in enumerate(variants)}
    widths = dict(zip(variants, _widths(len(variants)), strict=True))
    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []

    def save(fig: Any, name: str, what: str) -> None:
        fig.suptitle(f"{title}: {what}", fontsize=13)
        path = out_dir / name
        fig.savefig(path, dpi=_DPI)
        written.append(path)

    def subset(variant: str) -> str:
        return "" if len(variants) == 1 else f" ({variant})"

    # --- track: the whole run, and the approach -------------------------------------------
    fig, (ax_all, ax_zoom) = plt.subplots(
        1, 2, figsize=(_WIDE_FIG_WIDTH_IN, 7.0), layout="constrained"
    )
    try:
        box = approach_box(traces)
        for ax in (ax_all, ax_zoom):
            for variant, boats_of_variant in traces.items():
                for tr in boats_of_variant.values():
                    ax.plot(
                        tr.x_m, tr.y_m, color=colours[variant], linewidth=widths[variant], zorder=2
                    )
                    ax.plot(
                        tr.x_m[0], tr.y_m[0], "o", color=colours[variant], markersize=5, zorder=3
                    )
            drawn: list[tuple[FloatArray, FloatArray]] = []
            for boat in boats:
                for boats_of_variant in traces.values():
                    ref = boats_of_variant.get(boat)
                    if ref is None or ref.path_x_m.size == 0:
                        continue
                    if any(
                        np.array_equal(px, ref.path_x_m) and np.array_equal(py, ref.path_y_m)
                        for px, py in drawn
                    ):
                        continue
                    drawn.append((ref.path_x_m, ref.path_y_m))
                    ax.plot(ref.path_x_m, ref.path_y_m, **_REFERENCE_STYLE)
                    if len(boats) > 1:
                        ax.annotate(
                            boat,
                            (ref.path_x_m[0], ref.path_y_m[0]),
                            textcoords="offset points",
                            xytext=(4, 4),
                            fontsize=9,
                            color="0.2",
                            annotation_clip=True,
                        )
            ax.set_xlabel("x [m]")
            ax.set_ylabel("y [m]")
            ax.grid(True, alpha=0.4)
        x0, x1, y0, y1 = box
        ax_all.add_patch(
            Rectangle(
                (x0, y0), x1 - x0, y1 - y0, fill=False, edgecolor="0.3", linewidth=0.9, zorder=6
            )
        )
        ax_all.set_aspect("equal", adjustable="datalim")
        ax_all.set_title(
            "the whole run (the box is enlarged on the right)", fontsize=10, loc="left"
        )
        ax_zoom.set_xlim(x0, x1)
        ax_zoom.set_ylim(y0, y1)
        ax_zoom.set_aspect("equal", adjustable="box")
        ax_zoom.set_title("approach and excursions off the path", fontsize=10, loc="left")
        handles = [Line2D([], [], label="reference path", **_REFERENCE_STYLE)]
        handles += [
            Line2D([], [], color=colours[v], linewidth=widths[v], label=v) for v in variants
        ]
        handles.append(
            Line2D([], [], color="0.35", marker="o", linestyle="none", label="start position")
        )
        ax_all.legend(handles=handles, loc="best", fontsize=9)
        save(fig, "track.png", "track of the pivot point")
    finally:
        plt.close(fig)

    def rows(n_cols: int) -> Any:
        height_in = max(4.5, 2.8 * len(boats) + 1.0)
        width_in = _WIDE_FIG_WIDTH_IN if n_cols > 1 else _FIG_WIDTH_IN
        return plt.subplots(
            len(boats),
            n_cols,
            figsize=(width_in, height_in),
            sharex="col",
            squeeze=False,
            layout="constrained",
        )

    def boat_title(ax: Any, boat: str) -> None:
        if len(boats) > 1:
            ax.set_title(boat, fontsize=10, loc="left")

    # --- errors: linear (the approach) and log |error| (the steady state) ------------------
    def error_figure(
        name: str,
        what: str,
        ylabel: str,
        unit: str,
        series: Callable[[BoatTrace], FloatArray],
        band: Callable[[RunMarks], float | None] | None,
    ) -> None:
        fig, axes = rows(2)
        approach_s = approach_end_s(traces)
        window_s = envelope_window_s(traces)
        try:
            for (ax_lin, ax_log), boat in zip(axes, boats, strict=True):
                log_handles: list[Any] = []
                floor = math.inf
                top = 0.0
                for variant, boats_of_variant in traces.items():
                    tr = boats_of_variant.get(boat)
                    if tr is None:
                        continue
                    e = series(tr)
                    lw = widths[variant]
                    ax_lin.plot(tr.t_s, e, color=colours[variant], linewidth=lw)
                    t_env, env = running_max_abs(tr.t_s, e, window_s)
                    ax_log.plot(t_env, env, color=colours[variant], linewidth=lw)
                    steady = _steady(tr, marks.get(variant, RunMarks()))
                    values = e[steady & np.isfinite(e)]
                    label = variant
                    if values.size:
                        rms = float(np.sqrt(np.mean(np.square(values))))
                        label = f"{variant}: RMS {rms:.2g} {unit}"
                    positive = env[np.isfinite(env) & (env > 0.0)]
                    if positive.size:
                        floor = min(floor, float(positive.min()))
                        top = max(top, float(positive.max()))
                    log_handles.append(
                        Line2D([], [], color=colours[variant], linewidth=lw, label=label)
                    )
                if band is not None:
                    for value, vs in _levels(marks, variants, band):
                        ax_log.axhline(value, color="k", linestyle="--", linewidth=1.0)
                        covered = len(vs) == len(variants)
                        who = "" if covered else f" ({', '.join(vs)})"
                        log_handles.append(
                            Line2D(
                                [],
                                [],
                                color="k",
                                linestyle="--",
                                linewidth=1.0,
                                label=f"settle band {value:g} {unit}{who}",
                            )
                        )
                        top = max(top, float(value))
                starts = _levels(marks, variants, lambda m: m.steady_start_s)
                t_end = max(
                    (float(bv[boat].t_s[-1]) for bv in traces.values() if boat in bv), default=0.0
                )
                if starts:
                    ax_log.axvspan(
                        min(s for s, _ in starts), t_end, color="0.85", alpha=0.5, zorder=0
                    )
                    log_handles.append(Patch(color="0.85", alpha=0.5, label="steady window"))
                ax_log.set_yscale("log")
                if math.isfinite(floor) and top > 0.0:
                    ax_log.set_ylim(max(floor / 3.0, top * 1e-12), top * 3.0)
                ax_lin.set_ylabel(ylabel)
                symbol = ylabel.split(" [")[0]
                ax_log.set_ylabel(f"max |{symbol}| over {window_s:.0f} s [{unit}]")
                for ax in (ax_lin, ax_log):
                    ax.grid(True, alpha=0.4, which="major")
                boat_title(ax_lin, boat)
                ax_lin.set_xlim(0.0, approach_s)
                ax_log.legend(
                    handles=log_handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8
                )
            axes[0, 0].set_title(
                ("" if len(boats) == 1 else f"{boats[0]}: ") + "the approach",
                fontsize=10,
                loc="left",
            )
            axes[0, 1].set_title("the steady state (log scale)", fontsize=10, loc="left")
            for ax in axes[-1]:
                ax.set_xlabel("time [s]")
            save(fig, name, what)
        finally:
            plt.close(fig)

    error_figure(
        "cross_track.png",
        "cross-track error",
        "$y_e$ [m]",
        "m",
        lambda tr: tr.y_e_m,
        lambda m: m.settle_band_m,
    )

    # --- time series with reference levels --------------------------------------------------
    def time_series(
        name: str,
        what: str,
        ylabel: str,
        series: Callable[[BoatTrace], tuple[FloatArray, FloatArray | None]],
        solid_label: str | None = None,
        dashed_label: str | None = None,
        limits: Callable[[RunMarks], tuple[float, float] | None] | None = None,
        unit: str = "",
    ) -> None:
        fig, axes = rows(1)
        try:
            for ax, boat in zip(axes[:, 0], boats, strict=True):
                for variant, boats_of_variant in traces.items():
                    tr = boats_of_variant.get(boat)
                    if tr is None:
                        continue
                    solid, dashed = series(tr)
                    ax.plot(tr.t_s, solid, color=colours[variant], linewidth=widths[variant])
                    if dashed is not None:
                        ax.plot(
                            tr.t_s, dashed, color=colours[variant], linestyle="--", linewidth=1.1
                        )
                ax.set_ylabel(ylabel)
                ax.grid(True, alpha=0.4)
                boat_title(ax, boat)
            handles: list[Any] = []
            for v in variants:
                label = v
                lim = marks.get(v, RunMarks())
                pair = limits(lim) if limits is not None else None
                if limits is not None:
                    if pair is None:
                        label = f"{v}: no limit"
                    else:
                        at = [
                            time_in_state_s(tr.t_s, _at_limit(series(tr)[0], pair))
                            for tr in traces[v].values()
                        ]
                        label = f"{v}: {max(at, default=0.0):.1f} s at a limit"
                handles.append(Line2D([], [], color=colours[v], linewidth=widths[v], label=label))
            if limits is not None:
                for pair, vs in _levels(marks, variants, limits):
                    one = len(vs) == 1 and len(variants) > 1
                    colour = colours[vs[0]] if one else "k"
                    for ax in axes[:, 0]:
                        for level in pair:
                            ax.axhline(level, color=colour, linestyle="-.", linewidth=1.0, zorder=4)
                    who = "" if len(vs) == len(variants) else subset(", ".join(vs))
                    handles.append(
                        Line2D(
                            [],
                            [],
                            color=colour,
                            linestyle="-.",
                            linewidth=1.0,
                            label=f"limits {pair[0]:g}, {pair[1]:g} {unit}{who}",
                        )
                    )
            if solid_label is not None and dashed_label is not None:
                handles.append(Line2D([], [], color="0.35", linewidth=1.4, label=solid_label))
                handles.append(
                    Line2D([], [], color="0.35", linestyle="--", linewidth=1.1, label=dashed_label)
                )
            axes[0, 0].legend(handles=handles, loc="best", fontsize=9)
            axes[-1, 0].set_xlabel("time [s]")
            save(fig, name, what)
        finally:
            plt.close(fig)

    time_series(
        "surge.png",
        "surge speed",
        "$u$ [m/s]",
        lambda tr: (tr.u_mps, tr.u_mission_mps),
        solid_label="actual $u$",
        dashed_label="mission speed",
    )
    time_series(
        "thrust.png",
        "commanded surge force against its limits",
        "$T_u$ [N]",
        lambda tr: (tr.T_u_n, None),
        limits=lambda m: m.surge_limits_n,
        unit="N",
    )
    error_figure(
        "heading.png",
        "heading error wrap(psi - psi_d)",
        r"$\psi - \psi_d$ [deg]",
        "deg",
        heading_error_deg,
        None,
    )
    time_series(
        "torque.png",
        "commanded yaw moment against its limits",
        "$T_r$ [N m]",
        lambda tr: (tr.T_r_nm, None),
        limits=lambda m: None if m.yaw_limit_nm is None else (-m.yaw_limit_nm, m.yaw_limit_nm),
        unit="N m",
    )
    return written


def _at_limit(force: FloatArray, limits: tuple[float, float]) -> npt.NDArray[np.bool_]:
    """Samples at (or beyond) either limit."""
    lo, hi = limits
    return (force >= hi - _AT_LIMIT_REL * abs(hi)) | (force <= lo + _AT_LIMIT_REL * abs(lo))


def plot_per_boat(
    t_s: Mapping[str, FloatArray],
    errors_m: Mapping[str, Mapping[str, FloatArray]],
    out_dir: Path,
    title: str,
    file_name: str = "formation_error.png",
    what: str = "longitudinal formation error",
    ylabel: str = "along-track [m]",
) -> Path:
    """One error series per boat, one line per variant (the paper's Figs. 19-21 and 23-26).

    ``errors_m[variant][boat]`` is sampled at the ticks ``t_s[variant]``; by default the
    longitudinal formation error, xi_j minus the fleet mean of xi.
    """
    plt = pyplot()
    boats = sorted({b for per_boat in errors_m.values() for b in per_boat})
    widths = _widths(len(errors_m))
    fig, axes = plt.subplots(
        len(boats),
        1,
        figsize=(_FIG_WIDTH_IN, max(4.5, 2.8 * len(boats) + 1.0)),
        sharex=True,
        squeeze=False,
        layout="constrained",
    )
    try:
        for ax, boat in zip(axes[:, 0], boats, strict=True):
            for i, (variant, per_boat) in enumerate(errors_m.items()):
                if boat in per_boat:
                    ax.plot(
                        t_s[variant],
                        per_boat[boat],
                        color=f"C{i % 10}",
                        label=variant,
                        linewidth=widths[i],
                    )
            ax.set_ylabel(ylabel)
            ax.set_title(boat, fontsize=10, loc="left")
            ax.grid(True, alpha=0.4)
        axes[0, 0].legend(loc="best", fontsize=9)
        axes[-1, 0].set_xlabel("time [s]")
        fig.suptitle(f"{title}: {what}", fontsize=13)
        path = Path(out_dir) / file_name
        fig.savefig(path, dpi=_DPI)
    finally:
        plt.close(fig)
    return path
