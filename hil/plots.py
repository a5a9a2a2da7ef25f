"""Comparison plots of several controller variants, in the manner of the paper's Figures 4-15.

matplotlib is an optional dependency (the ``plot`` extra), so it is imported only inside
:func:`plot_runs`; the rest of the package, and this module, import without it.

Colour identifies the variant and is the same in every figure. With several boats the time
series get one subplot per boat, while the track plot shows all boats together (as a
formation is judged) with each boat's id written at the start of its path.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from hil.metrics import BoatTrace, FloatArray, wrap_to_pi

_FIG_WIDTH_IN = 10.0
_DPI = 150


def _boat_ids(traces: Mapping[str, Mapping[str, BoatTrace]]) -> list[str]:
    """Boats in first-seen order; a variant may lack a boat (e.g. a run that was cut short)."""
    seen: dict[str, None] = {}
    for boats in traces.values():
        for boat in boats:
            seen.setdefault(boat, None)
    return list(seen)


def _heading_deg(trace: BoatTrace) -> tuple[FloatArray, FloatArray]:
    """Unwrapped heading and desired heading in degrees.

    psi_d is drawn as psi plus the wrapped error, so the two curves never sit a spurious 360 deg
    apart just because they were unwrapped independently.
    """
    psi = np.unwrap(trace.psi_rad)
    psi_d = psi + wrap_to_pi(trace.psi_d_rad - trace.psi_rad)
    return np.degrees(psi), np.degrees(psi_d)


def plot_runs(
    traces: Mapping[str, Mapping[str, BoatTrace]], out_dir: Path, title: str
) -> list[Path]:
    """Write track, cross_track, surge, thrust, heading and torque PNGs comparing the variants.

    ``traces[variant][boat_id]`` is one boat's run. Returns the written paths in that order.
    """
    try:
        import matplotlib
    except ImportError as exc:
        raise RuntimeError(
            "plotting needs matplotlib: install the 'plot' extra, e.g. "
            "pip install 'usv-autopilot[plot]'"
        ) from exc
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    boats = _boat_ids(traces)
    if not boats:
        raise ValueError("no traces to plot")
    colours = {variant: f"C{i % 10}" for i, variant in enumerate(traces)}
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []

    def save(fig: Any, name: str, what: str) -> None:
        fig.suptitle(f"{title}: {what}", fontsize=13)
        path = out_dir / name
        fig.savefig(path, dpi=_DPI)
        written.append(path)

    # --- track: all boats on one equal-aspect plan view -------------------------------------
    fig, ax = plt.subplots(figsize=(_FIG_WIDTH_IN, 7.5), layout="constrained")
    try:
        for boat in boats:
            drawn_paths: list[tuple[FloatArray, FloatArray]] = []
            for boats_of_variant in traces.values():
                tr = boats_of_variant.get(boat)
                if tr is None or tr.path_x_m.size == 0:
                    continue
                if any(
                    np.array_equal(px, tr.path_x_m) and np.array_equal(py, tr.path_y_m)
                    for px, py in drawn_paths
                ):
                    continue
                drawn_paths.append((tr.path_x_m, tr.path_y_m))
                ax.plot(tr.path_x_m, tr.path_y_m, color="0.35", linestyle="--", linewidth=1.2)
                if len(boats) > 1:
                    ax.annotate(
                        boat,
                        (tr.path_x_m[0], tr.path_y_m[0]),
                        textcoords="offset points",
                        xytext=(4, 4),
                        fontsize=9,
                        color="0.2",
                    )
        for variant, boats_of_variant in traces.items():
            for tr in boats_of_variant.values():
                ax.plot(tr.x_m, tr.y_m, color=colours[variant], linewidth=1.6)
                ax.plot(tr.x_m[0], tr.y_m[0], "o", color=colours[variant], markersize=5)
        handles = [Line2D([], [], color="0.35", linestyle="--", label="reference path")]
        handles += [Line2D([], [], color=c, linewidth=1.6, label=v) for v, c in colours.items()]
        handles.append(
            Line2D([], [], color="0.35", marker="o", linestyle="none", label="start position")
        )
        ax.legend(handles=handles, loc="best", fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.grid(True, alpha=0.4)
        save(fig, "track.png", "track of the pivot point")
    finally:
        plt.close(fig)

    # --- time series: one subplot per boat, one line per variant ----------------------------
    def time_series(
        name: str,
        what: str,
        ylabel: str,
        series: Callable[[BoatTrace], tuple[FloatArray, FloatArray | None]],
        solid_label: str | None = None,
        dashed_label: str | None = None,
    ) -> None:
        height_in = max(4.5, 2.8 * len(boats) + 1.0)
        fig, axes = plt.subplots(
            len(boats),
            1,
            figsize=(_FIG_WIDTH_IN, height_in),
            sharex=True,
            squeeze=False,
            layout="constrained",
        )
        try:
            for ax, boat in zip(axes[:, 0], boats, strict=True):
                for variant, boats_of_variant in traces.items():
                    tr = boats_of_variant.get(boat)
                    if tr is None:
                        continue
                    solid, dashed = series(tr)
                    ax.plot(tr.t_s, solid, color=colours[variant], linewidth=1.4)
                    if dashed is not None:
                        ax.plot(
                            tr.t_s, dashed, color=colours[variant], linestyle="--", linewidth=1.1
                        )
                ax.set_ylabel(ylabel)
                ax.grid(True, alpha=0.4)
                if len(boats) > 1:
                    ax.set_title(boat, fontsize=10, loc="left")
            handles = [Line2D([], [], color=c, linewidth=1.4, label=v) for v, c in colours.items()]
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
        "cross_track.png",
        "cross-track error",
        "$y_e$ [m]",
        lambda tr: (tr.y_e_m, None),
    )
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
        "commanded surge force",
        "$T_u$ [N]",
        lambda tr: (tr.T_u_n, None),
    )
    time_series(
        "heading.png",
        "heading (unwrapped)",
        r"$\psi$ [deg]",
        _heading_deg,
        solid_label=r"actual $\psi$",
        dashed_label=r"desired $\psi_d$",
    )
    time_series(
        "torque.png",
        "commanded yaw moment",
        "$T_r$ [N m]",
        lambda tr: (tr.T_r_nm, None),
    )
    return written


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
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    boats = sorted({b for per_boat in errors_m.values() for b in per_boat})
    fig, axes = plt.subplots(
        len(boats), 1, figsize=(_FIG_WIDTH_IN, max(4.5, 2.8 * len(boats) + 1.0)),
        sharex=True, squeeze=False, layout="constrained",
    )  # fmt: skip
    try:
        for ax, boat in zip(axes[:, 0], boats, strict=True):
            for i, (variant, per_boat) in enumerate(errors_m.items()):
                if boat in per_boat:
                    ax.plot(t_s[variant], per_boat[boat], color=f"C{i % 10}", label=variant)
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
