"""The figures of a `usv-hil rig` run, from its files alone.

Into the run's directory, comparing the variants as `usv-hil sim` does (:func:`hil.plots.plot_runs`
on the traces scored from the emulator's truth, and for a formation the formation, heading and
speed errors); into each variant's directory, what only the rig has:

- ``estimate.png``: what usv-onboard believed (its records' ``state.csv``) against the truth, at
  the pivot point: position, cross-track, heading and surge speed errors of the estimate;
- ``states.png``: a timeline per boat of the supervisor's state (the records), the flight
  controller (override, HOLD: the truth), the injected faults (the truth's mute, cut and fix
  flags and the scenario's byte faults) and in a fleet the separation layer, with the process
  faults as vertical lines;
- ``link.png``: the age of the newest GNSS fix against the GNSS timeout, the frames received
  from and the commands sent to the flight controller per second (the ``mavlink.tlog``), and
  the counters over time (loop overruns; in a fleet rejected peer samples, fallbacks and live
  neighbours).

matplotlib is imported only inside the plotting functions (the ``plot`` extra); without it they
raise :class:`hil.plots.MatplotlibMissingError`.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from hil.metrics import BoatTrace, FloatArray, formation_errors, wrap_to_pi
from hil.plots import RunMarks, plot_per_boat, plot_runs, pyplot
from hil.scenario import ResolvedScenario
from hil.scoring import live_mask, load_truth, xi_from_truth
from onboard.app.config import with_thruster_limits
from onboard.core.supervisor import FailsafeConfig
from onboard.io.records import list_runs, read_rows

__all__ = [
    "Records",
    "TlogRates",
    "load_records",
    "rig_figures",
    "rig_marks",
    "tlog_rates",
    "variant_figures",
]

_DPI = 150
_WIDTH_IN = 11.0

# The supervisor's states (docs/onboard.md); a state not listed gets a colour of its own.
_STATE_COLOURS = {
    "starting": "0.72",
    "active": "tab:green",
    "link-lost": "tab:red",
    "gnss-lost": "tab:orange",
    "estimator-fault": "tab:purple",
    "overrun": "tab:brown",
    "path-complete": "tab:blue",
    "stopping": "0.35",
}
_SPARE_COLOURS = ("tab:pink", "tab:olive", "tab:cyan", "gold", "navy")
_NO_PROCESS = "no usv-onboard"
_FC_COLOURS = {"override": "lightskyblue", "no override": "0.9", "HOLD": "black"}
_FAULT_COLOURS = {
    "link cut": "darkred",
    "telemetry stopped": "tab:red",
    "no GNSS fix": "tab:orange",
    "corrupt bytes": "khaki",
}
_AVOID_COLOURS = {"avoiding": "tab:orange", "blind": "tab:red"}
_HOLD_MODE = 4  # Rover's custom mode
_MIN_FIX_TYPE = 3
# MAVLink message ids counted from the tlog.
_MSG_RC_CHANNELS_OVERRIDE = 70
_MSG_ATTITUDE = 30


@dataclass(frozen=True)
class Records:
    """One boat's `state.csv` rows over all its runs (a restarted process adds a run), in time
    order; ``run`` numbers the run each row came from."""

    numbers: dict[str, FloatArray]
    mode: npt.NDArray[np.str_]
    run: npt.NDArray[np.int_]

    @property
    def t_s(self) -> FloatArray:
        return self.numbers["t_s"]


def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return math.nan


def _boat_runs(records_dir: Path, boat: str, since_utc: str | None) -> list[Path]:
    """The boat's run directories (``<boat>-<YYYYmmddTHHMMSSZ>-<pid>``), oldest first; with
    ``since_utc`` (the same stamp format) only those started then or later, so the records of
    an earlier rig run into the same directory are left out."""
    out = []
    for d in list_runs(records_dir):
        parts = d.name.split(".")[0].rsplit("-", 2)
        if len(parts) == 3 and parts[0] == boat and (since_utc is None or parts[1] >= since_utc):
            out.append(d)
    return out


def load_records(records_dir: Path, boat: str, since_utc: str | None = None) -> Records | None:
    """The boat's records under ``records_dir`` (each run's ``state.csv``), or None. A column
    one run lacks is NaN in that run's rows."""
    parts: list[tuple[dict[str, FloatArray], list[str]]] = []
    for run_dir in _boat_runs(records_dir, boat, since_utc):
        csv_path = run_dir / "state.csv"
        if not csv_path.is_file():
            continue
        header, rows = read_rows(csv_path)
        rows = [row for row in rows if len(row) == len(header)]
        if "t_s" not in header or not rows:
            continue
        columns = list(zip(*rows, strict=True))
        numbers = {
            name: np.array([_float(v) for v in col], dtype=np.float64)
            for name, col in zip(header, columns, strict=True)
            if name != "mode"
        }
        modes = list(columns[header.index("mode")]) if "mode" in header else [""] * len(rows)
        parts.append((numbers, modes))
    if not parts:
        return None
    names = list(dict.fromkeys(name for numbers, _ in parts for name in numbers))
    return Records(
        {
            name: np.concatenate(
                [numbers.get(name, np.full(len(modes), np.nan)) for numbers, modes in parts]
            )
            for name in names
        },
        np.asarray([m for _, modes in parts for m in modes], dtype=np.str_),
        np.concatenate(
            [np.full(len(modes), k, dtype=np.int_) for k, (_, modes) in enumerate(parts)]
        ),
    )


@dataclass(frozen=True)
class TlogRates:
    """Frames per second of simulated time from a boat's `mavlink.tlog`s."""

    t_s: FloatArray  # the start of each one-second bin
    received_per_s: FloatArray  # every frame from the flight controller
    commands_per_s: FloatArray  # RC_CHANNELS_OVERRIDE sent by usv-onboard


def _tlog_frames(
    path: Path,
) -> tuple[FloatArray, npt.NDArray[np.int_], npt.NDArray[np.int_], FloatArray]:
    """(wall stamp [s], system id, message id, time_boot_ms or NaN) per frame of a tlog."""
    data = path.read_bytes()
    stamps: list[float] = []
    sysids: list[int] = []
    msgids: list[int] = []
    boot_ms: list[float] = []
    i = 0
    n = len(data)
    while i + 8 < n:
        (usec,) = struct.unpack_from(">Q", data, i)
        j = i + 8
        magic = data[j]
        if magic == 0xFD and j + 10 <= n:
            length, incompat = data[j + 1], data[j + 2]
            sysid = data[j + 5]
            msgid = data[j + 7] | (data[j + 8] << 8) | (data[j + 9] << 16)
            payload = j + 10
            end = payload + length + 2 + (13 if incompat & 0x01 else 0)
        elif magic == 0xFE and j + 6 <= n:
            length = data[j + 1]
            sysid, msgid = data[j + 3], data[j + 5]
            payload = j + 6
            end = payload + length + 2
        else:
            break  # not a frame: the rest cannot be framed either
        if end > n:
            break
        t_boot = math.nan
        if msgid == _MSG_ATTITUDE:
            # MAVLink 2 trims trailing zero bytes of the payload: pad before reading.
            head = data[payload : payload + min(length, 4)].ljust(4, b"\0")
            t_boot = float(struct.unpack("<I", head)[0])
        stamps.append(usec * 1e-6)
        sysids.append(sysid)
        msgids.append(msgid)
        boot_ms.append(t_boot)
        i = end
    return (
        np.asarray(stamps, dtype=np.float64),
        np.asarray(sysids, dtype=np.int_),
        np.asarray(msgids, dtype=np.int_),
        np.asarray(boot_ms, dtype=np.float64),
    )


def tlog_rates(
    records_dir: Path,
    boat: str,
    gcs_system_id: int,
    speed_factor: float,
    since_utc: str | None = None,
) -> TlogRates | None:
    """Received and sent frames per second of simulated time, from the boat's tlogs.

    The tlog stamps frames with the wall clock; simulated time comes from the flight
    controller's ATTITUDE time_boot_ms (the emulator's boot is at t = 0), interpolated between
    them and extrapolated at the speed factor beyond the first and last."""
    t_all: list[FloatArray] = []
    rx_all: list[npt.NDArray[np.bool_]] = []
    cmd_all: list[npt.NDArray[np.bool_]] = []
    for run_dir in _boat_runs(records_dir, boat, since_utc):
        tlog = run_dir / "mavlink.tlog"
        if not tlog.is_file():
            continue
        wall, sysid, msgid, boot_ms = _tlog_frames(tlog)
        rx = sysid != gcs_system_id
        anchor = rx & np.isfinite(boot_ms)
        if not np.any(anchor):
            continue
        w_a, t_a = wall[anchor], boot_ms[anchor] / 1000.0
        order = np.argsort(w_a, kind="stable")
        w_a, t_a = w_a[order], np.maximum.accumulate(t_a[order])
        t = np.interp(wall, w_a, t_a)
        t = np.where(wall < w_a[0], t_a[0] - (w_a[0] - wall) * speed_factor, t)
        t = np.where(wall > w_a[-1], t_a[-1] + (wall - w_a[-1]) * speed_factor, t)
        t_all.append(t)
        rx_all.append(rx)
        cmd_all.append(~rx & (msgid == _MSG_RC_CHANNELS_OVERRIDE))
    if not t_all:
        return None
    t = np.concatenate(t_all)
    rx, cmd = np.concatenate(rx_all), np.concatenate(cmd_all)
    edges = np.arange(math.floor(max(float(t.min()), 0.0)), math.ceil(float(t.max())) + 1.0)
    if edges.size < 2:
        return None
    received, _ = np.histogram(t[rx], bins=edges)
    commands, _ = np.histogram(t[cmd], bins=edges)
    return TlogRates(edges[:-1], received.astype(np.float64), commands.astype(np.float64))


def rig_marks(r: ResolvedScenario) -> RunMarks:
    """A rig variant's marks: its settle band and steady window, and the force limits the
    controller works to (the emulated thrusters', or tighter configured ones)."""
    cfg = r.config
    limits = with_thruster_limits(cfg.autopilot, cfg.hil.thrusters).control.limits
    forward, reverse, yaw = (
        limits.max_surge_force_n,
        limits.max_reverse_surge_force_n,
        limits.max_yaw_moment_nm,
    )
    return RunMarks(
        settle_band_m=cfg.settle_band_m,
        steady_start_s=cfg.steady_start_s,
        steady_end_s=cfg.steady_end_s,
        surge_limits_n=None if forward is None or reverse is None else (-reverse, forward),
        yaw_limit_nm=yaw,
    )


def rig_figures(
    resolved: Sequence[ResolvedScenario],
    out_dir: Path,
    runs: Mapping[str, Mapping[str, Any]],
) -> list[Path]:
    """Every figure of a finished rig run: the variants compared in ``out_dir``, each variant's
    own under ``out_dir/VARIANT`` (where the rig left its files). ``runs`` is metrics.json's
    ``runs`` (for the process faults as applied)."""
    pyplot()  # MatplotlibMissingError before anything is read
    out_dir = Path(out_dir)
    name = resolved[0].config.name
    traces: dict[str, dict[str, BoatTrace]] = {}
    for r in resolved:
        vdir = out_dir / r.variant
        traces[r.variant] = {
            b: BoatTrace.from_csv(vdir / f"{r.variant}_{b}.csv") for b in r.config.boats
        }
    written = plot_runs(traces, out_dir, name, {r.variant: rig_marks(r) for r in resolved})
    if resolved[0].config.formation is not None:
        written += _formation_figures(resolved, traces, out_dir, runs, name)
    for r in resolved:
        run = runs.get(r.variant, {})
        written += variant_figures(
            r,
            out_dir / r.variant,
            traces[r.variant],
            list(run.get("events", [])),
            run.get("started_utc"),
        )
    return written


def _formation_figures(
    resolved: Sequence[ResolvedScenario],
    traces: Mapping[str, Mapping[str, BoatTrace]],
    out_dir: Path,
    runs: Mapping[str, Mapping[str, Any]],
    name: str,
) -> list[Path]:
    """The paper's Figs. 19-21 from the truth: formation, heading and speed errors; a killed or
    stopped boat is out of the formation (and of the mean) while it is down."""
    times: dict[str, FloatArray] = {}
    along: dict[str, dict[str, FloatArray]] = {}
    heading: dict[str, dict[str, FloatArray]] = {}
    speed: dict[str, dict[str, FloatArray]] = {}
    for r in resolved:
        per_boat = traces[r.variant]
        boats = list(per_boat)
        n = min(len(tr.t_s) for tr in per_boat.values())
        t = per_boat[boats[0]].t_s[:n]
        xi = np.column_stack([xi_from_truth(r, b, per_boat[b])[:n] for b in boats])
        live = live_mask(t, boats, list(runs.get(r.variant, {}).get("events", [])))
        err = formation_errors(xi, live)
        times[r.variant] = t
        along[r.variant] = {b: err[:, k] for k, b in enumerate(boats)}
        heading[r.variant] = {
            b: np.degrees(wrap_to_pi(tr.psi_rad[:n] - tr.psi_d_rad[:n]))
            for b, tr in per_boat.items()
        }
        speed[r.variant] = {b: tr.u_mps[:n] - tr.u_mission_mps[:n] for b, tr in per_boat.items()}
    return [
        plot_per_boat(times, along, out_dir, name),
        plot_per_boat(times, heading, out_dir, name, "heading_error.png", "heading error", "[deg]"),
        plot_per_boat(
            times, speed, out_dir, name, "speed_error.png", "speed error (u - u_c)", "[m/s]"
        ),
    ]


def variant_figures(
    r: ResolvedScenario,
    variant_dir: Path,
    traces: Mapping[str, BoatTrace] | None = None,
    events: Sequence[Mapping[str, Any]] = (),
    since_utc: str | None = None,
) -> list[Path]:
    """estimate.png, states.png and link.png of one variant, from the files in its directory
    (truth, records, scored traces). ``events``: the process faults as applied; ``since_utc``:
    the variant's start (``YYYYmmddTHHMMSSZ``), to leave out the records of earlier runs."""
    plt = pyplot()
    variant_dir = Path(variant_dir)
    boats = list(r.config.boats)
    if traces is None:
        traces = {b: BoatTrace.from_csv(variant_dir / f"{r.variant}_{b}.csv") for b in boats}
    truths = {b: load_truth(variant_dir / f"truth_{b}.csv") for b in boats}
    records = {b: load_records(variant_dir / "records", b, since_utc) for b in boats}
    hil = r.config.hil
    rates = {
        b: tlog_rates(
            variant_dir / "records", b, hil.emulator.gcs_system_id, hil.speed_factor, since_utc
        )
        for b in boats
    }
    title = f"{r.config.name} / {r.variant}"
    written = [
        _estimate_figure(plt, title, boats, traces, records, variant_dir / "estimate.png"),
        _states_figure(plt, r, title, boats, truths, records, events, variant_dir / "states.png"),
        _link_figure(plt, r, title, boats, truths, records, rates, variant_dir / "link.png"),
    ]
    return written


def _boat_colour(k: int) -> str:
    return f"C{k % 10}"


def _with_breaks(rec: Records, values: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Times and values with a NaN between runs, so a line does not bridge a dead process."""
    t = rec.t_s
    cut = np.flatnonzero(np.diff(rec.run) != 0) + 1
    return np.insert(t, cut, np.nan), np.insert(values, cut, np.nan)


def _estimate_figure(
    plt: Any,
    title: str,
    boats: Sequence[str],
    traces: Mapping[str, BoatTrace],
    records: Mapping[str, Records | None],
    path: Path,
) -> Path:
    fig, axes = plt.subplots(4, 1, figsize=(_WIDTH_IN, 10.0), sharex=True, layout="constrained")
    try:
        labels = (
            "|position error| [m]",
            r"$\hat y_e - y_e$ [m]",
            r"$\hat\psi - \psi$ [deg]",
            r"$\hat u - u$ [m/s]",
        )
        for ax, label in zip(axes, labels, strict=True):
            ax.set_ylabel(label)
            ax.grid(True, alpha=0.4)
        drawn = False
        for k, boat in enumerate(boats):
            rec = records.get(boat)
            tr = traces.get(boat)
            if rec is None or tr is None:
                continue
            t = rec.t_s
            nan = np.full_like(t, np.nan)
            n = {c: rec.numbers.get(c, nan) for c in ("x_m", "y_m", "y_e_m", "psi_rad", "u_mps")}
            # The truth at the record's ticks (the pivot point, as the estimator reports it).
            x = np.interp(t, tr.t_s, tr.x_m)
            y = np.interp(t, tr.t_s, tr.y_m)
            psi = np.interp(t, tr.t_s, np.unwrap(tr.psi_rad))
            u = np.interp(t, tr.t_s, tr.u_mps)
            y_e = np.interp(t, tr.t_s, tr.y_e_m)
            errs = (
                np.hypot(n["x_m"] - x, n["y_m"] - y),
                n["y_e_m"] - y_e,
                np.degrees(wrap_to_pi(n["psi_rad"] - psi)),
                n["u_mps"] - u,
            )
            for ax, e in zip(axes, errs, strict=True):
                ax.plot(*_with_breaks(rec, e), color=_boat_colour(k), linewidth=1.0, label=boat)
            drawn = True
        if len(boats) == 1:
            rec = records.get(boats[0])
            if rec is not None:
                for t0, t1, state in _segments(rec.t_s, rec.mode, rec.run):
                    if state != "active":
                        for ax in axes:
                            ax.axvspan(t0, t1, color="tab:red", alpha=0.12, linewidth=0)
                axes[0].set_title("shaded: usv-onboard not active", fontsize=9, loc="left")
        if drawn and len(boats) > 1:
            axes[0].legend(loc="upper right", fontsize=9)
        if not drawn:
            axes[0].text(0.5, 0.5, "no records", transform=axes[0].transAxes, ha="center")
        axes[-1].set_xlabel("time [s]")
        fig.suptitle(f"{title}: usv-onboard's estimate against the truth (pivot point)")
        fig.savefig(path, dpi=_DPI)
    finally:
        plt.close(fig)
    return path


def _segments(
    t_s: FloatArray, labels: npt.NDArray[Any], run: npt.NDArray[np.int_] | None = None
) -> list[tuple[float, float, str]]:
    """(start, end, label) of each stretch of equal labels; each sample holds until the next,
    the last one for one sample period; a new run starts a new stretch."""
    out: list[tuple[float, float, str]] = []
    if t_s.size == 0:
        return out
    dt = float(np.median(np.diff(t_s))) if t_s.size > 1 else 0.05
    change = np.ones(t_s.size, dtype=bool)
    change[1:] = labels[1:] != labels[:-1]
    if run is not None:
        change[1:] |= run[1:] != run[:-1]
    starts = np.flatnonzero(change)
    for i, s in enumerate(starts):
        last = (starts[i + 1] if i + 1 < starts.size else t_s.size) - 1
        same_run = run is None or last + 1 >= t_s.size or run[last + 1] == run[last]
        end = float(t_s[last + 1]) if last + 1 < t_s.size and same_run else float(t_s[last]) + dt
        out.append((float(t_s[s]), end, str(labels[s])))
    return out


def _uncovered(t0: float, t1: float, rec: Records | None) -> list[tuple[float, float]]:
    """The stretches of [t0, t1] no run of usv-onboard recorded."""
    if rec is None:
        return [(t0, t1)]
    spans = sorted(
        (float(rec.t_s[rec.run == k].min()), float(rec.t_s[rec.run == k].max()))
        for k in np.unique(rec.run)
    )
    gaps: list[tuple[float, float]] = []
    at = t0
    for a, b in spans:
        if a - at > 0.5:
            gaps.append((at, a))
        at = max(at, b)
    if t1 - at > 0.5:
        gaps.append((at, t1))
    return gaps


def _states_figure(
    plt: Any,
    r: ResolvedScenario,
    title: str,
    boats: Sequence[str],
    truths: Mapping[str, dict[str, np.ndarray]],
    records: Mapping[str, Records | None],
    events: Sequence[Mapping[str, Any]],
    path: Path,
) -> Path:
    from matplotlib.patches import Patch

    fleet = len(boats) > 1
    lanes_per_boat = 4 if fleet else 3
    n_lanes = lanes_per_boat * len(boats)
    fig, ax = plt.subplots(figsize=(_WIDTH_IN, 1.4 + 0.42 * n_lanes + 1.2), layout="constrained")
    try:
        colours: dict[str, str] = {}
        spare = iter(_SPARE_COLOURS * 4)

        def colour_of(state: str) -> str:
            if state not in colours:
                colours[state] = _STATE_COLOURS.get(state) or next(spare, "tab:gray")
            return colours[state]

        used: dict[str, Any] = {}
        ticks: list[float] = []
        names: list[str] = []
        lane = 0

        def bars(spans: list[tuple[float, float, str]], palette: Mapping[str, str] | None) -> None:
            for a, b, label in spans:
                if palette is not None and label not in palette:
                    continue
                c = palette[label] if palette is not None else colour_of(label)
                hatch = "//" if label == _NO_PROCESS else None
                face = "white" if label == _NO_PROCESS else c
                ax.broken_barh(
                    [(a, b - a)],
                    (lane - 0.38, 0.76),
                    facecolors=face,
                    edgecolor="0.4" if hatch else "none",
                    hatch=hatch,
                    linewidth=0.0,
                )
                used.setdefault(
                    label,
                    Patch(
                        facecolor=face, edgecolor="0.4" if hatch else face, hatch=hatch, label=label
                    ),
                )

        for boat in boats:
            truth = truths[boat]
            t = truth["t_s"]
            t_end = float(t[-1]) if t.size else r.config.duration_s
            rec = records.get(boat)
            prefix = f"{boat}: " if fleet else ""
            # usv-onboard's supervisor
            if rec is not None:
                bars(_segments(rec.t_s, rec.mode, rec.run), None)
            bars([(a, b, _NO_PROCESS) for a, b in _uncovered(0.0, t_end, rec)], {_NO_PROCESS: ""})
            ticks.append(lane)
            names.append(prefix + "usv-onboard state")
            lane += 1
            # The flight controller
            mode = np.nan_to_num(truth.get("mode", np.zeros_like(t)), nan=0.0)
            override = np.nan_to_num(truth.get("override_active", np.zeros_like(t)), nan=0.0)
            fc = np.where(
                mode == _HOLD_MODE, "HOLD", np.where(override > 0.5, "override", "no override")
            )
            bars(_segments(t, fc), _FC_COLOURS)
            ticks.append(lane)
            names.append(prefix + "flight controller")
            lane += 1
            # Injected faults
            fault = np.full(t.shape, "", dtype=object)
            for spec in r.config.hil.faults:
                if spec.kind == "corrupt_bytes" and spec.applies_to(boat):
                    active = np.array([spec.active(float(x)) for x in t], dtype=bool)
                    fault[active] = "corrupt bytes"
            fix = truth.get("fix_type")
            if fix is not None:
                fault[np.nan_to_num(fix, nan=0.0) < _MIN_FIX_TYPE] = "no GNSS fix"
            for column, label in (
                ("telemetry_muted", "telemetry stopped"),
                ("link_cut", "link cut"),
            ):
                flag = truth.get(column)
                if flag is not None:
                    fault[np.nan_to_num(flag, nan=0.0) > 0.5] = label
            bars(_segments(t, fault.astype(str)), _FAULT_COLOURS)
            for spec in r.config.hil.faults:
                if spec.kind == "nan_position" and spec.applies_to(boat) and spec.at_s is not None:
                    ax.plot([spec.at_s], [lane], marker="v", color="k", markersize=8)
                    used.setdefault(
                        "NaN fix",
                        plt.Line2D(
                            [], [], marker="v", color="k", linestyle="none", label="NaN fix"
                        ),
                    )
            ticks.append(lane)
            names.append(prefix + "injected faults")
            lane += 1
            if fleet:
                avoid = np.nan_to_num(truth.get("avoid", np.zeros_like(t)), nan=0.0)
                state = np.where(avoid > 1.5, "blind", np.where(avoid > 0.5, "avoiding", ""))
                bars(_segments(t, state), _AVOID_COLOURS)
                ticks.append(lane)
                names.append(prefix + "separation")
                lane += 1
        for e in events:
            ax.axvline(float(e["t_s"]), color="k", linestyle=":", linewidth=1.2)
            ax.annotate(
                f"{e['action']} {e['boat']}",
                (float(e["t_s"]), -0.7),
                fontsize=8,
                rotation=90,
                va="bottom",
                ha="right",
            )
        ax.set_yticks(ticks, names)
        ax.set_ylim(lane - 0.5, -0.9)
        ax.set_xlim(0.0, r.config.duration_s)
        ax.set_xlabel("time [s]")
        ax.grid(True, axis="x", alpha=0.4)
        ax.legend(
            handles=list(used.values()), loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8
        )
        fig.suptitle(f"{title}: states and faults over time")
        fig.savefig(path, dpi=_DPI)
    finally:
        plt.close(fig)
    return path


def _link_figure(
    plt: Any,
    r: ResolvedScenario,
    title: str,
    boats: Sequence[str],
    truths: Mapping[str, dict[str, np.ndarray]],
    records: Mapping[str, Records | None],
    tlogs: Mapping[str, TlogRates | None],
    path: Path,
) -> Path:
    fleet = len(boats) > 1
    n_panels = 5 if fleet else 3
    fig, axes = plt.subplots(
        n_panels, 1, figsize=(_WIDTH_IN, 2.3 * n_panels + 1.0), sharex=True, layout="constrained"
    )
    try:
        failsafe = r.config.onboard.get("failsafe", {})
        timeout = float(failsafe.get("gnss_timeout_s", FailsafeConfig().gnss_timeout_s))
        ax_fix, ax_rx, ax_cnt = axes[0], axes[1], axes[2]
        ax_fix.axhline(
            timeout, color="k", linestyle="--", linewidth=1.0, label=f"GNSS timeout {timeout:g} s"
        )
        for k, boat in enumerate(boats):
            c = _boat_colour(k)
            rec = records.get(boat)
            if rec is not None and "fix_age_s" in rec.numbers:
                ax_fix.plot(
                    *_with_breaks(rec, rec.numbers["fix_age_s"]),
                    color=c,
                    linewidth=1.0,
                    label=boat if fleet else "fix age",
                )
            if rec is not None and "overruns" in rec.numbers:
                ax_cnt.step(
                    *_with_breaks(rec, rec.numbers["overruns"]),
                    where="post",
                    color=c,
                    linewidth=1.2,
                    label=f"{boat} loop overruns" if fleet else "loop overruns",
                )
            rates = tlogs.get(boat)
            if rates is not None:
                ax_rx.step(
                    rates.t_s,
                    rates.received_per_s,
                    where="post",
                    color=c,
                    linewidth=1.0,
                    label=f"{boat}: received" if fleet else "received from the FC",
                )
                ax_rx.step(
                    rates.t_s,
                    rates.commands_per_s,
                    where="post",
                    color=c,
                    linewidth=1.0,
                    linestyle="--",
                    label=f"{boat}: commands sent" if fleet else "RC_CHANNELS_OVERRIDE sent",
                )
            if fleet:
                truth = truths[boat]
                t = truth["t_s"]
                for column, style in (("peer_rej", "-."), ("fallbacks", ":")):
                    if column in truth:
                        axes[3].step(
                            t,
                            truth[column],
                            where="post",
                            color=c,
                            linestyle=style,
                            linewidth=1.2,
                            label=f"{boat} {column}",
                        )
                if "nbrs" in truth:
                    axes[4].step(t, truth["nbrs"], where="post", color=c, linewidth=1.2, label=boat)
        ax_fix.set_ylabel("GNSS fix age [s]")
        ax_rx.set_ylabel("frames per second")
        ax_cnt.set_ylabel("count")
        titles = [
            "age of the newest fix (records)",
            "MAVLink traffic (mavlink.tlog)",
            "loop overruns (records)",
        ]
        if fleet:
            axes[3].set_ylabel("count")
            axes[4].set_ylabel("live neighbours")
            titles += ["peer samples rejected, fallbacks (reported)", "live neighbours (reported)"]
        for ax, what in zip(axes, titles, strict=True):
            ax.set_title(what, fontsize=9, loc="left")
            ax.grid(True, alpha=0.4)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(loc="best", fontsize=8)
        axes[-1].set_xlabel("time [s]")
        fig.suptitle(f"{title}: GNSS fix age, link traffic and counters")
        fig.savefig(path, dpi=_DPI)
    finally:
        plt.close(fig)
    return path
