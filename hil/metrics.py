"""Path-following performance figures for one boat's run, as reported in the paper's tables.

A run is recorded as a :class:`BoatTrace` (one row per control tick plus the boat's reference
path) and reduced by :func:`compute_metrics` to a :class:`BoatMetrics`. The definitions are
fixed here, in one place, so that every variant and every boat is scored the same way, by the
in-process simulator and by the rig alike; the fleet's figures (:func:`formation_metrics`) and
the fence's (:func:`fence_metrics`) are defined here for the same reason.

CSV layout (written by :meth:`BoatTrace.to_csv`, read by :meth:`BoatTrace.from_csv`): the
time series go to the given file, one column per field in :data:`SERIES_COLUMNS` order with a
header row of the column names; the reference path, whose length is unrelated to the number of
ticks, goes to a sibling file named ``<stem>_path.csv`` (see :func:`path_csv_for`) with header
``path_x_m,path_y_m``. Values are written with 17 significant digits so a round trip is exact.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
import numpy.typing as npt

from onboard.core.angles import wrap_array

FloatArray = npt.NDArray[np.float64]

#: Per-tick columns of the main CSV file, in the order they are written.
SERIES_COLUMNS: tuple[str, ...] = (
    "t_s",
    "x_m",
    "y_m",
    "psi_rad",
    "u_mps",
    "r_rad_s",
    "y_e_m",
    "psi_d_rad",
    "u_mission_mps",
    "T_u_n",
    "T_r_nm",
)

#: Columns of the companion ``<stem>_path.csv`` file.
PATH_COLUMNS: tuple[str, ...] = ("path_x_m", "path_y_m")


def path_csv_for(csv_path: Path | str) -> Path:
    """Return the companion file holding the reference path for a trace CSV.

    The path lives in its own file because its length differs from the number of ticks.
    """
    p = Path(csv_path)
    return p.with_name(f"{p.stem}_path.csv")


def _as_readonly_1d(name: str, value: object) -> FloatArray:
    """Copy to a read-only float64 vector, so a frozen trace really cannot change under us."""
    arr = np.array(value, dtype=np.float64, copy=True)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {arr.shape}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class BoatTrace:
    """One boat's run: true state, guidance and control outputs per control tick, and its path.

    Arrays are copied to read-only float64 on construction. ``eq=False`` because element-wise
    array comparison has no single truth value; compare fields with numpy instead.
    """

    t_s: FloatArray  # control-tick times, strictly increasing, shape (N,)
    x_m: FloatArray  # true pivot-point position, local frame x (paper's x axis)
    y_m: FloatArray  # true pivot-point position, local frame y
    psi_rad: FloatArray  # true heading
    u_mps: FloatArray  # true relative surge speed
    r_rad_s: FloatArray  # true yaw rate
    y_e_m: FloatArray  # true signed cross-track error at the pivot point w.r.t. own path
    psi_d_rad: FloatArray  # guidance output (desired heading)
    u_mission_mps: FloatArray  # mission speed (u_d, or u_c in formation) before envelope/rate
    T_u_n: FloatArray  # commanded surge force after saturation
    T_r_nm: FloatArray  # commanded yaw moment after saturation
    path_x_m: FloatArray  # reference path sampled for plotting (any length)
    path_y_m: FloatArray

    def __post_init__(self) -> None:
        for name in (*SERIES_COLUMNS, *PATH_COLUMNS):
            object.__setattr__(self, name, _as_readonly_1d(name, getattr(self, name)))
        n = self.t_s.shape[0]
        if n == 0:
            raise ValueError("a trace needs at least one control tick")
        for name in SERIES_COLUMNS:
            length = getattr(self, name).shape[0]
            if length != n:
                raise ValueError(f"{name} has {length} samples but t_s has {n}")
        if self.path_x_m.shape != self.path_y_m.shape:
            raise ValueError(
                f"path_x_m and path_y_m differ in length: "
                f"{self.path_x_m.shape[0]} vs {self.path_y_m.shape[0]}"
            )
        if not np.all(np.diff(self.t_s) > 0.0):
            raise ValueError("t_s must be strictly increasing (and free of NaN)")

    def to_csv(self, path: Path | str) -> None:
        """Write the time series to ``path`` and the reference path to ``<stem>_path.csv``."""
        p = Path(path)
        series = np.column_stack([getattr(self, name) for name in SERIES_COLUMNS])
        np.savetxt(
            p, series, fmt="%.17g", delimiter=",", header=",".join(SERIES_COLUMNS), comments=""
        )
        ref = np.column_stack([self.path_x_m, self.path_y_m])
        np.savetxt(
            path_csv_for(p),
            ref,
            fmt="%.17g",
            delimiter=",",
            header=",".join(PATH_COLUMNS),
            comments="",
        )

    @classmethod
    def from_csv(cls, path: Path | str) -> BoatTrace:
        """Read a trace written by :meth:`to_csv`; columns are matched by header name."""
        p = Path(path)
        columns = _read_named_columns(p, SERIES_COLUMNS)
        columns.update(_read_named_columns(path_csv_for(p), PATH_COLUMNS))
        return cls(**columns)


def _read_named_columns(path: Path, expected: tuple[str, ...]) -> dict[str, FloatArray]:
    """Load a headed CSV and return its columns by name, insisting on exactly ``expected``."""
    with path.open(encoding="utf-8") as fh:
        header = [name.strip() for name in fh.readline().strip().split(",")]
        if sorted(header) != sorted(expected):
            raise ValueError(f"{path}: header {header} does not match columns {list(expected)}")
        with warnings.catch_warnings():
            # A header-only file (e.g. an empty path) is legitimate; numpy warns about it.
            warnings.simplefilter("ignore", UserWarning)
            data = np.loadtxt(fh, delimiter=",", dtype=np.float64, ndmin=2)
    if data.size == 0:
        data = np.empty((0, len(header)), dtype=np.float64)
    if data.shape[1] != len(header):
        raise ValueError(f"{path}: {data.shape[1]} data columns but {len(header)} header names")
    return {name: np.ascontiguousarray(data[:, i]) for i, name in enumerate(header)}


@dataclass(frozen=True)
class BoatMetrics:
    """Scalar figures of merit for one boat's run; ``None`` means "not defined for this run"."""

    settle_time_s: float | None
    overshoot_m: float
    cross_track_rms_m: float | None
    cross_track_max_m: float | None
    heading_err_rms_deg: float | None
    speed_err_rms_mps: float | None
    speed_err_mean_mps: float | None  # signed: > 0 the boat ran faster than its reference
    peak_thrust_n: float
    peak_torque_nm: float
    peak_yaw_rate_rad_s: float

    def to_dict(self) -> dict[str, float | None]:
        """Plain-Python mapping, ready for ``json.dumps`` (``None`` becomes ``null``)."""
        return {k: (None if v is None else float(v)) for k, v in asdict(self).items()}


def wrap_to_pi(angle_rad: npt.ArrayLike) -> FloatArray:
    """Wrap angles to [-pi, pi), so a heading error across the seam is the short way round."""
    return wrap_array(angle_rad)


def _rms(values: FloatArray) -> float:
    return float(np.sqrt(np.mean(np.square(values))))


def settle_time_s(t_s: FloatArray, y_e_m: FloatArray, settle_band_m: float) -> float | None:
    """Earliest time after which |y_e| < band until the end of the run.

    It is the tick just after the last out-of-band sample (|y_e| >= band); 0.0 if no sample is
    ever out of band; None if the last sample is out of band (the run never settled).
    """
    out_of_band = np.flatnonzero(~(np.abs(y_e_m) < settle_band_m))
    if out_of_band.size == 0:
        return 0.0
    last = int(out_of_band[-1])
    if last == t_s.shape[0] - 1:
        return None
    return float(t_s[last + 1])


def overshoot_m(y_e_m: FloatArray) -> float:
    """Largest excursion on the far side of the path after the first crossing, as a magnitude.

    The initial side is the sign of the first non-zero y_e; touching zero is not a crossing.
    0.0 if the boat never crosses (or y_e is identically zero).
    """
    sides = np.sign(y_e_m)
    nonzero = np.flatnonzero(sides != 0.0)
    if nonzero.size == 0:
        return 0.0
    initial_side = sides[nonzero[0]]
    crossed = np.flatnonzero(sides == -initial_side)
    if crossed.size == 0:
        return 0.0
    far_side_excursion = -initial_side * y_e_m[crossed[0] :]
    return float(np.max(far_side_excursion))


def compute_metrics(
    trace: BoatTrace, settle_band_m: float, steady_window_s: tuple[float, float | None]
) -> BoatMetrics:
    """Reduce a run to the paper's figures of merit.

    ``steady_window_s = (t0, t1)`` is inclusive at both ends; ``t1=None`` means to the end of
    the run. Steady-state figures are None when the window holds no samples; peaks and
    settle/overshoot use the whole run.
    """
    if not (math.isfinite(settle_band_m) and settle_band_m > 0.0):
        raise ValueError(f"settle_band_m must be positive and finite, got {settle_band_m}")
    t0_s, t1_s = steady_window_s
    if math.isnan(t0_s) or (t1_s is not None and (math.isnan(t1_s) or t1_s < t0_s)):
        raise ValueError(f"steady_window_s must be (t0, t1) with t0 <= t1, got {steady_window_s}")

    t = trace.t_s
    in_window = t >= t0_s
    if t1_s is not None:
        in_window &= t <= t1_s

    cross_track_rms: float | None = None
    cross_track_max: float | None = None
    heading_err_rms: float | None = None
    speed_err_rms: float | None = None
    speed_err_mean: float | None = None
    if np.any(in_window):
        y_e = trace.y_e_m[in_window]
        cross_track_rms = _rms(y_e)
        cross_track_max = float(np.max(np.abs(y_e)))
        heading_err = wrap_to_pi(trace.psi_rad[in_window] - trace.psi_d_rad[in_window])
        heading_err_rms = math.degrees(_rms(heading_err))
        speed_err = trace.u_mps[in_window] - trace.u_mission_mps[in_window]
        speed_err_rms = _rms(speed_err)
        speed_err_mean = float(np.mean(speed_err))

    return BoatMetrics(
        settle_time_s=settle_time_s(t, trace.y_e_m, settle_band_m),
        overshoot_m=overshoot_m(trace.y_e_m),
        cross_track_rms_m=cross_track_rms,
        cross_track_max_m=cross_track_max,
        heading_err_rms_deg=heading_err_rms,
        speed_err_rms_mps=speed_err_rms,
        speed_err_mean_mps=speed_err_mean,
        peak_thrust_n=float(np.max(np.abs(trace.T_u_n))),
        peak_torque_nm=float(np.max(np.abs(trace.T_r_nm))),
        peak_yaw_rate_rad_s=float(np.max(np.abs(trace.r_rad_s))),
    )


#: A formation has converged once every boat's along-track formation error stays below this.
FORMATION_CONVERGED_M = 2.0


@dataclass(frozen=True)
class FormationMetrics:
    """The fleet's figures (issue #4): along-track formation error and closest approach."""

    converge_time_s: float | None
    along_track_rms_m: float | None
    along_track_max_m: float | None
    min_separation_m: float

    def to_dict(self) -> dict[str, float | None]:
        return {k: (None if v is None else float(v)) for k, v in asdict(self).items()}


def formation_errors(xi_m: FloatArray, live: npt.NDArray[np.bool_] | None = None) -> FloatArray:
    """Formation error of boat j: xi_j minus the mean of xi over the live boats (per tick).

    xi has shape (ticks, boats), xi_j = s_j - a_j (docs/method.md §6.1-6.2); `live` the same
    shape (a killed boat is not part of the formation while it is down). A dead boat's error is
    NaN.
    """
    xi = np.asarray(xi_m, dtype=np.float64)
    mask = np.ones_like(xi, dtype=bool) if live is None else np.asarray(live, dtype=bool)
    count = np.maximum(mask.sum(axis=1, keepdims=True), 1)
    mean = np.where(mask, xi, 0.0).sum(axis=1, keepdims=True) / count
    return np.where(mask, xi - mean, np.nan)


def formation_metrics(
    t_s: FloatArray,
    xi_m: FloatArray,
    x_m: FloatArray,
    y_m: FloatArray,
    steady_window_s: tuple[float, float | None],
    live: npt.NDArray[np.bool_] | None = None,
) -> FormationMetrics:
    """converge_time_s: earliest time after which every |error| < FORMATION_CONVERGED_M (None if
    the last tick is out); rms/max over the steady window and the live boats; min_separation_m:
    the smallest distance between any two boats over the whole run. Arrays are (ticks, boats)."""
    err = formation_errors(xi_m, live)
    bad = np.any(np.abs(np.nan_to_num(err, nan=0.0)) >= FORMATION_CONVERGED_M, axis=1)
    converge = settle_time_s(t_s, bad.astype(np.float64), 0.5)
    t0, t1 = steady_window_s
    window = t_s >= t0
    if t1 is not None:
        window &= t_s <= t1
    rms = mx = None
    steady = err[window]
    steady = steady[np.isfinite(steady)]
    if steady.size:
        rms, mx = _rms(steady), float(np.max(np.abs(steady)))
    n_boats = xi.shape[1] if (xi := np.asarray(xi_m)).ndim == 2 else 1
    min_sep = math.inf
    for i in range(n_boats):
        for j in range(i + 1, n_boats):
            d = np.hypot(x_m[:, i] - x_m[:, j], y_m[:, i] - y_m[:, j])
            min_sep = min(min_sep, float(np.min(d)))
    return FormationMetrics(converge, rms, mx, min_sep)


def separation_metrics(
    boats: Sequence[str], x_m: FloatArray, y_m: FloatArray
) -> dict[str, float | list[str] | None]:
    """min_separation_m: the smallest true distance between two boats' body origins over the
    run, and min_separation_pair: which two (sorted). x_m, y_m are (ticks, boats)."""
    x, y = np.asarray(x_m, dtype=np.float64), np.asarray(y_m, dtype=np.float64)
    best: tuple[float, list[str]] | None = None
    for i in range(len(boats)):
        for j in range(i + 1, len(boats)):
            d = np.hypot(x[:, i] - x[:, j], y[:, i] - y[:, j])
            d = d[np.isfinite(d)]
            if d.size and (best is None or float(d.min()) < best[0]):
                best = (float(d.min()), sorted((boats[i], boats[j])))
    if best is None:
        return {"min_separation_m": None, "min_separation_pair": None}
    return {"min_separation_m": best[0], "min_separation_pair": best[1]}


def time_in_state_s(t_s: FloatArray, active: npt.NDArray[np.bool_]) -> float:
    """Seconds a flag was set, each sample holding until the next (zero-order hold)."""
    t = np.asarray(t_s, dtype=np.float64)
    a = np.asarray(active, dtype=bool)
    if t.size < 2:
        return 0.0
    return float(np.sum(np.diff(t)[a[:-1]]))


class SignedDistanceArea(Protocol):
    """An allowed area as the fence figures need it (onboard.core.fence.AllowedArea is one)."""

    def signed_distance(self, x_m: float, y_m: float, /) -> float:
        """Distance to the boundary [m]: positive inside the allowed area, negative outside."""
        ...


def fence_metrics(area: SignedDistanceArea, x_m: FloatArray, y_m: FloatArray) -> dict[str, float]:
    """fence_min_margin_m: the smallest true distance inside the boundary over the run
    (negative: it was outside); fence_breaches: how many times it went outside."""
    sd = np.array([area.signed_distance(float(a), float(b)) for a, b in zip(x_m, y_m, strict=True)])
    outside = sd < 0.0
    entries = int(np.count_nonzero(outside[1:] & ~outside[:-1]) + int(outside[0]))
    return {"fence_min_margin_m": float(np.min(sd)), "fence_breaches": float(entries)}
