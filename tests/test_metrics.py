"""Metrics against synthetic runs whose answers are known in closed form, plus I/O and plots."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.metrics import (
    BoatTrace,
    compute_metrics,
    overshoot_m,
    path_csv_for,
    settle_time_s,
    wrap_to_pi,
)

FloatArray = npt.NDArray[np.float64]

METRIC_KEYS = {
    "settle_time_s",
    "overshoot_m",
    "cross_track_rms_m",
    "cross_track_max_m",
    "heading_err_rms_deg",
    "speed_err_rms_mps",
    "speed_err_mean_mps",
    "peak_thrust_n",
    "peak_torque_nm",
    "peak_yaw_rate_rad_s",
}


def make_trace(t_s: npt.ArrayLike, **fields: npt.ArrayLike) -> BoatTrace:
    """A trace with every per-tick field zero unless given; path is a short straight line."""
    t = np.asarray(t_s, dtype=np.float64)
    zeros = np.zeros_like(t)
    names = (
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
    values = {name: np.asarray(fields.pop(name, zeros), dtype=np.float64) for name in names}
    path_x = np.asarray(fields.pop("path_x_m", np.linspace(0.0, 10.0, 5)), dtype=np.float64)
    path_y = np.asarray(fields.pop("path_y_m", np.zeros(path_x.shape)), dtype=np.float64)
    assert not fields, f"unknown fields {sorted(fields)}"
    return BoatTrace(t_s=t, path_x_m=path_x, path_y_m=path_y, **values)


def unit_steps(n: int) -> FloatArray:
    return np.arange(n, dtype=np.float64)


# --- settle time ---------------------------------------------------------------------------


def test_settle_time_is_tick_after_last_out_of_band_sample() -> None:
    y_e = [2.0, 1.5, 0.5, 1.2, 0.3, 0.1]
    m = compute_metrics(make_trace(unit_steps(6), y_e_m=y_e), 1.0, (0.0, None))
    assert m.settle_time_s == 4.0


def test_settle_band_edge_counts_as_outside() -> None:
    # "stays below" the band: |y_e| == band is out of band.
    assert settle_time_s(unit_steps(3), np.array([0.0, -1.0, 0.5]), 1.0) == 2.0


def test_exponential_approach_settles_at_analytic_time() -> None:
    dt_s, tau_s, y0_m, band_m = 0.01, 5.0, 20.0, 0.5
    t = np.arange(0.0, 60.0, dt_s)
    m = compute_metrics(make_trace(t, y_e_m=y0_m * np.exp(-t / tau_s)), band_m, (30.0, None))
    expected_s = tau_s * math.log(y0_m / band_m)
    assert m.settle_time_s is not None
    assert expected_s <= m.settle_time_s <= expected_s + dt_s + 1e-9
    assert m.overshoot_m == 0.0  # monotone approach never crosses


def test_never_settles_gives_none() -> None:
    y_e = [0.1, 0.2, 3.0, 0.1, 2.0]
    m = compute_metrics(make_trace(unit_steps(5), y_e_m=y_e), 1.0, (0.0, None))
    assert m.settle_time_s is None
    assert m.to_dict()["settle_time_s"] is None


def test_never_leaves_band_gives_zero() -> None:
    # Zero even though the record starts later than t = 0: "never left" is not a time.
    t = 100.0 + unit_steps(4)
    m = compute_metrics(make_trace(t, y_e_m=[0.9, -0.9, 0.0, 0.5]), 1.0, (0.0, None))
    assert m.settle_time_s == 0.0


def test_band_must_be_positive() -> None:
    with pytest.raises(ValueError, match="settle_band_m"):
        compute_metrics(make_trace(unit_steps(3)), 0.0, (0.0, None))


@settings(max_examples=300, deadline=None)
@given(
    y_e=st.lists(
        st.floats(min_value=-5.0, max_value=5.0, allow_nan=False), min_size=1, max_size=60
    ),
    band_m=st.floats(min_value=1e-3, max_value=4.0),
    dt_s=st.floats(min_value=1e-3, max_value=2.0),
)
def test_settle_time_property(y_e: list[float], band_m: float, dt_s: float) -> None:
    y = np.array(y_e)
    t = dt_s * unit_steps(y.size)
    settle = settle_time_s(t, y, band_m)
    assert (settle is None) == (abs(y[-1]) >= band_m)
    if settle is not None:
        assert np.all(np.abs(y[t >= settle]) < band_m)
        if settle > 0.0:  # earliest: the tick before it was out of band
            before = np.flatnonzero(t < settle)[-1]
            assert abs(y[before]) >= band_m
        else:
            assert np.all(np.abs(y) < band_m)


# --- overshoot -----------------------------------------------------------------------------


def test_damped_sinusoid_overshoot_matches_analytic_extremum() -> None:
    # y_e = A exp(-a t) cos(w t): first crossing at w t = pi/2; the far-side extremum is where
    # tan(w t) = -a / w, i.e. w t* = pi - atan(a / w), with |y_e| = A exp(-a t*) w / hypot(a, w).
    amp_m, a_1_s, w_rad_s = 10.0, 0.15, 0.8
    t = np.arange(0.0, 80.0, 1e-3)
    y_e = amp_m * np.exp(-a_1_s * t) * np.cos(w_rad_s * t)
    t_star_s = (math.pi - math.atan(a_1_s / w_rad_s)) / w_rad_s
    expected_m = amp_m * math.exp(-a_1_s * t_star_s) * w_rad_s / math.hypot(a_1_s, w_rad_s)
    m = compute_metrics(make_trace(t, y_e_m=y_e), 0.5, (60.0, None))
    assert m.overshoot_m == pytest.approx(expected_m, rel=1e-6)
    assert m.settle_time_s is not None
    assert 0.0 < m.settle_time_s < 60.0


def test_overshoot_ignores_leading_zeros_and_takes_largest_far_side_excursion() -> None:
    y_e = np.array([0.0, 0.0, 1.0, 0.5, -0.3, -0.7, -0.2, 0.4, -0.6])
    assert overshoot_m(y_e) == pytest.approx(0.7)


def test_overshoot_from_negative_side() -> None:
    y_e = np.array([-3.0, -1.0, 0.6, 0.1, -0.1, 0.9, 0.0])
    assert overshoot_m(y_e) == pytest.approx(0.9)


@pytest.mark.parametrize(
    "y_e", [[1.0, 0.5, 0.0, 0.2, 0.0], [0.0, 0.0, 0.0], [-2.0, -1.0, -0.1], [0.0, 4.0]]
)
def test_never_crossing_gives_zero_overshoot(y_e: list[float]) -> None:
    assert overshoot_m(np.array(y_e)) == 0.0


# --- steady-state window -------------------------------------------------------------------


def test_steady_window_selects_inclusive_samples() -> None:
    t = unit_steps(10)
    y_e = np.array([9.0, 9.0, 9.0, 3.0, -4.0, 3.0, -4.0, 9.0, 9.0, 9.0])
    u = np.full(10, 2.0)
    u_mission = np.where((t >= 3) & (t <= 6), 1.5, 0.0)
    trace = make_trace(t, y_e_m=y_e, u_mps=u, u_mission_mps=u_mission)
    m = compute_metrics(trace, 1.0, (3.0, 6.0))
    assert m.cross_track_rms_m == pytest.approx(math.sqrt((9 + 16 + 9 + 16) / 4))
    assert m.cross_track_max_m == pytest.approx(4.0)
    assert m.speed_err_rms_mps == pytest.approx(0.5)


def test_steady_window_open_end_runs_to_last_sample() -> None:
    t = unit_steps(6)
    y_e = np.array([5.0, 5.0, 5.0, 1.0, -1.0, 2.0])
    m = compute_metrics(make_trace(t, y_e_m=y_e), 10.0, (3.0, None))
    assert m.cross_track_rms_m == pytest.approx(math.sqrt(6.0 / 3.0))
    assert m.cross_track_max_m == pytest.approx(2.0)


def test_empty_steady_window_gives_none_and_json_null() -> None:
    trace = make_trace(unit_steps(5), y_e_m=[1.0, 0.5, 0.2, 0.1, 0.0], T_u_n=[0, 5, -7, 1, 0])
    m = compute_metrics(trace, 0.3, (2.2, 2.8))
    for name in ("cross_track_rms_m", "cross_track_max_m", "heading_err_rms_deg"):
        assert getattr(m, name) is None
    assert m.speed_err_rms_mps is None
    # Whole-run figures are still there.
    assert m.settle_time_s == 2.0
    assert m.peak_thrust_n == 7.0
    as_json = json.loads(json.dumps(m.to_dict()))
    assert as_json["cross_track_rms_m"] is None
    assert as_json["peak_thrust_n"] == 7.0


def test_reversed_steady_window_is_rejected() -> None:
    with pytest.raises(ValueError, match="steady_window_s"):
        compute_metrics(make_trace(unit_steps(3)), 1.0, (5.0, 2.0))


# --- heading, speed, peaks, to_dict --------------------------------------------------------


def test_heading_error_wraps_across_pi() -> None:
    n = 4
    psi = np.full(n, math.pi - 0.01)
    psi_d = np.full(n, -math.pi + 0.01)
    m = compute_metrics(make_trace(unit_steps(n), psi_rad=psi, psi_d_rad=psi_d), 1.0, (0, None))
    assert m.heading_err_rms_deg == pytest.approx(math.degrees(0.02), rel=1e-9)


def test_wrap_to_pi_is_half_open() -> None:
    wrapped = wrap_to_pi(np.array([math.pi, -math.pi, 3 * math.pi, -1e-20, 0.5, -7.0]))
    assert wrapped[0] == pytest.approx(-math.pi)
    assert wrapped[1] == pytest.approx(-math.pi)
    assert wrapped[2] == pytest.approx(-math.pi)
    assert np.all((wrapped >= -math.pi) & (wrapped < math.pi))
    assert wrapped[4] == pytest.approx(0.5)
    assert wrapped[5] == pytest.approx(-7.0 + 2 * math.pi)


def test_peaks_use_absolute_values_over_whole_run() -> None:
    t = unit_steps(5)
    trace = make_trace(
        t,
        T_u_n=[10.0, 30.0, -50.0, 0.0, 1.0],
        T_r_nm=[-2.0, 1.0, 3.5, -4.5, 0.0],
        r_rad_s=[0.0, 0.3, -0.2, 0.1, 0.0],
    )
    m = compute_metrics(trace, 1.0, (4.0, None))  # narrow window must not affect peaks
    assert (m.peak_thrust_n, m.peak_torque_nm, m.peak_yaw_rate_rad_s) == (50.0, 4.5, 0.3)


def test_to_dict_has_exact_keys_and_plain_floats() -> None:
    t = np.linspace(0.0, 10.0, 11)
    trace = make_trace(t, y_e_m=np.cos(t), u_mps=np.ones_like(t), T_u_n=np.sin(t))
    d = compute_metrics(trace, 0.5, (2.0, None)).to_dict()
    assert set(d) == METRIC_KEYS
    for value in d.values():
        assert value is None or type(value) is float


# --- trace validation and CSV --------------------------------------------------------------


def test_trace_rejects_non_increasing_time_and_ragged_columns() -> None:
    with pytest.raises(ValueError, match="strictly increasing"):
        make_trace([0.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="y_e_m"):
        make_trace([0.0, 1.0, 2.0], y_e_m=[0.0, 1.0])


def test_trace_arrays_are_read_only_copies() -> None:
    y_e = np.array([1.0, 2.0])
    trace = make_trace([0.0, 1.0], y_e_m=y_e)
    y_e[0] = 99.0
    assert trace.y_e_m[0] == 1.0
    with pytest.raises(ValueError):
        trace.y_e_m[0] = 5.0


def _assert_traces_equal(a: BoatTrace, b: BoatTrace) -> None:
    for name in BoatTrace.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_csv_round_trip_is_exact(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    n = 37
    t = np.cumsum(rng.uniform(0.01, 0.2, n))
    fields = {
        name: rng.normal(size=n) * 10 ** rng.uniform(-6, 3)
        for name in ("x_m", "y_m", "psi_rad", "u_mps", "r_rad_s", "y_e_m", "psi_d_rad")
    }
    fields |= {"u_mission_mps": np.full(n, 1.5), "T_u_n": rng.normal(size=n) * 40.0}
    fields |= {"T_r_nm": rng.normal(size=n), "path_x_m": rng.normal(size=13)}
    fields["path_y_m"] = rng.normal(size=13)
    trace = make_trace(t, **fields)

    csv_path = tmp_path / "run_boat1.csv"
    trace.to_csv(csv_path)
    assert path_csv_for(csv_path) == tmp_path / "run_boat1_path.csv"
    assert path_csv_for(csv_path).exists()
    header = csv_path.read_text(encoding="utf-8").splitlines()[0]
    assert header.split(",")[0] == "t_s" and "T_r_nm" in header
    _assert_traces_equal(trace, BoatTrace.from_csv(csv_path))


def test_csv_round_trip_single_tick_and_empty_path(tmp_path: Path) -> None:
    trace = make_trace([2.5], y_e_m=[0.25], path_x_m=np.empty(0), path_y_m=np.empty(0))
    trace.to_csv(tmp_path / "one.csv")
    back = BoatTrace.from_csv(str(tmp_path / "one.csv"))
    _assert_traces_equal(trace, back)
    assert back.path_x_m.shape == (0,)


def test_csv_with_wrong_header_is_rejected(tmp_path: Path) -> None:
    trace = make_trace(unit_steps(3))
    trace.to_csv(tmp_path / "run.csv")
    text = (tmp_path / "run.csv").read_text(encoding="utf-8").replace("y_e_m", "ye")
    (tmp_path / "run.csv").write_text(text, encoding="utf-8")
    with pytest.raises(ValueError, match="header"):
        BoatTrace.from_csv(tmp_path / "run.csv")


# --- plots ---------------------------------------------------------------------------------


def _synthetic_run(offset_m: float, gain: float, path_y0_m: float = 0.0) -> BoatTrace:
    """A boat starting off a straight path along x and converging with some overshoot."""
    t = np.arange(0.0, 120.0, 0.1)
    y_e = offset_m * np.exp(-0.05 * gain * t) * np.cos(0.12 * gain * t)
    u = 1.5 * (1.0 - np.exp(-t / 8.0))
    x = np.cumsum(u) * 0.1
    psi = -np.arctan(np.gradient(y_e, x + 1e-3))
    # Heading crossing the +-pi seam exercises the unwrap in the heading plot.
    psi = wrap_to_pi(psi + math.pi - 0.05)
    psi_d = wrap_to_pi(psi + 0.05 * np.sin(0.3 * t))
    return make_trace(
        t,
        x_m=x,
        y_m=path_y0_m + y_e,
        psi_rad=psi,
        u_mps=u,
        r_rad_s=np.gradient(np.unwrap(psi), t),
        y_e_m=y_e,
        psi_d_rad=psi_d,
        u_mission_mps=np.full_like(t, 1.5),
        T_u_n=np.clip(60.0 * np.exp(-t / 10.0) + 5.0, 0.0, 50.0),
        T_r_nm=np.clip(-8.0 * gain * np.gradient(y_e, t), -6.0, 6.0),
        path_x_m=np.linspace(0.0, 180.0, 50),
        path_y_m=np.full(50, path_y0_m),
    )


EXPECTED_PNGS = [
    "track.png",
    "cross_track.png",
    "surge.png",
    "thrust.png",
    "heading.png",
    "torque.png",
]


@pytest.mark.slow
@pytest.mark.parametrize("n_boats", [1, 3])
def test_plot_runs_writes_six_legible_pngs(tmp_path: Path, n_boats: int) -> None:
    pytest.importorskip("matplotlib")
    from hil.plots import plot_runs

    traces = {
        variant: {
            f"boat{i}": _synthetic_run(8.0 + 2 * i, gain, path_y0_m=-15.0 * i)
            for i in range(n_boats)
        }
        for variant, gain in (("ILOS", 1.0), ("adaptive ILOS", 1.6), ("LOS", 0.7))
    }
    out_dir = tmp_path / f"fig_{n_boats}"
    written = plot_runs(traces, out_dir, "Straight-line path following")
    assert [p.name for p in written] == EXPECTED_PNGS
    for p in written:
        assert p.parent == out_dir
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert p.stat().st_size > 10_000, p.name


def test_plot_runs_without_matplotlib_says_install_plot_extra(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    from hil.plots import plot_runs

    monkeypatch.setitem(sys.modules, "matplotlib", None)
    with pytest.raises(RuntimeError, match="plot"):
        plot_runs({"v": {"b": _synthetic_run(5.0, 1.0)}}, tmp_path, "t")


# --- formation -------------------------------------------------------------------------------


def test_formation_metrics_closed_form() -> None:
    """Two boats whose slot-normalised progress differs by 10 exp(-t/20) m, 30 m apart."""
    from hil.metrics import formation_errors, formation_metrics

    t = np.arange(0.0, 200.0, 0.5)
    gap = 10.0 * np.exp(-t / 20.0)
    xi = np.column_stack([5.0 * t + gap / 2, 5.0 * t - gap / 2])
    err = formation_errors(xi)
    assert err[:, 0] == pytest.approx(gap / 2) and err[:, 1] == pytest.approx(-gap / 2)
    x = np.column_stack([5.0 * t, 5.0 * t])
    y = np.column_stack([np.zeros_like(t), np.full_like(t, 30.0)])
    m = formation_metrics(t, xi, x, y, (100.0, None))
    # |err| = 5 exp(-t/20) < 2 from t = 20 ln 2.5 = 18.33 s: the first tick after it.
    assert m.converge_time_s == pytest.approx(18.5)
    steady = gap[t >= 100.0] / 2
    assert m.along_track_rms_m == pytest.approx(float(np.sqrt(np.mean(steady**2))))
    assert m.along_track_max_m == pytest.approx(float(steady.max()))
    assert m.min_separation_m == pytest.approx(30.0)


def test_formation_errors_leave_out_dead_boats() -> None:
    from hil.metrics import formation_errors

    xi = np.array([[0.0, 10.0, 500.0]])
    live = np.array([[True, True, False]])
    err = formation_errors(xi, live)
    assert err[0, 0] == pytest.approx(-5.0) and err[0, 1] == pytest.approx(5.0)
    assert np.isnan(err[0, 2])


@pytest.mark.slow
def test_formation_run_writes_the_formation_figures(tmp_path: Path) -> None:
    """`usv-hil sim` on a (shortened) formation: metrics with a formation object, Figs. 17-21."""
    import yaml

    from hil.sim import run_file

    src = Path(__file__).resolve().parents[1] / "config" / "scenarios" / "paper-formation.yaml"
    doc = yaml.safe_load(src.read_text())
    doc["vessel"] = str((src.parent / doc["vessel"]).resolve())
    doc["duration_s"] = 20.0
    doc["steady_start_s"] = 10.0
    doc["variants"] = {"compensated": {}}
    path = tmp_path / "short.yaml"
    path.write_text(yaml.safe_dump(doc))
    out = run_file(path, tmp_path / "out", progress=None)
    formation = out["runs"]["compensated"]["formation"]  # type: ignore[index]
    assert set(formation) == {
        "converge_time_s", "along_track_rms_m", "along_track_max_m", "min_separation_m",
        "min_separation_pair",
    }  # fmt: skip
    for name in ("track", "formation_error", "heading_error", "speed_error"):
        assert (tmp_path / "out" / f"{name}.png").stat().st_size > 10_000


# --- fence -----------------------------------------------------------------------------------


class _HalfPlane:
    """Allowed: x <= 10 m, so the signed distance is 10 - x."""

    def signed_distance(self, x: float, y: float) -> float:
        return 10.0 - x


def test_fence_metrics_count_entries_outside_and_the_smallest_margin() -> None:
    from hil.metrics import fence_metrics

    x = np.array([0.0, 5.0, 12.0, 8.0, 11.0, 10.5, 3.0])
    m = fence_metrics(_HalfPlane(), x, np.zeros_like(x))
    assert m == {"fence_min_margin_m": -2.0, "fence_breaches": 2.0}
    # A run that starts outside has gone outside once already.
    m = fence_metrics(_HalfPlane(), np.array([11.0, 9.0]), np.zeros(2))
    assert m == {"fence_min_margin_m": -1.0, "fence_breaches": 1.0}


def test_fence_metrics_of_an_area_from_the_fence_code() -> None:
    from hil.metrics import fence_metrics
    from onboard.core.fence import AllowedArea, Circle

    area = AllowedArea([Circle(0.0, 0.0, 100.0)], [Circle(50.0, 0.0, 10.0)])
    x = np.array([0.0, 30.0, 45.0, 70.0])
    m = fence_metrics(area, x, np.zeros_like(x))
    assert m == {"fence_min_margin_m": pytest.approx(-5.0), "fence_breaches": 1.0}


# --- rig scoring from truth --------------------------------------------------------------------


def _write_truth(path: Path, t_s: FloatArray, **columns: FloatArray) -> None:
    """A truth CSV in `usv-hil serve`'s layout: every column, zero unless given."""
    from hil.boat import TRUTH_COLUMNS

    values = {name: columns.get(name, np.zeros_like(t_s)) for name in TRUTH_COLUMNS}
    values["t_s"] = t_s
    rows = np.column_stack([values[name] for name in TRUTH_COLUMNS])
    np.savetxt(path, rows, delimiter=",", header=",".join(TRUTH_COLUMNS), comments="", fmt="%.9g")


def test_rig_scores_separation_at_body_origins_avoid_time_and_own_paths(tmp_path: Path) -> None:
    """Head-on: each boat on its own path (cross-track zero at the pivot point), the closest
    approach between the body origins the truth holds (not the pivot points), and the time
    "avoid" was set."""
    from hil.scenario import resolve
    from hil.scoring import score_truth
    from onboard.core.vessel import VesselModel

    src = Path(__file__).resolve().parents[1] / "config" / "scenarios" / "head-on.yaml"
    r = resolve(src, "avoid")[0]
    eps = VesselModel(r.vessel).eps_m
    assert eps < -0.3  # the pivot point is ahead of the body origin: their distances differ
    t = np.arange(0.0, 100.0, 0.05)
    # Pivot points: usv1 north along y = 0 from -150, usv2 south from +150, each stopping 5 m
    # short of the middle. Body origin = pivot - eps (cos psi, sin psi).
    p1 = np.minimum(2.0 * t - 150.0, -5.0)
    p2 = np.maximum(150.0 - 2.0 * t, 5.0)
    x1, x2 = p1 - eps, p2 + eps
    zero = np.zeros_like(t)
    avoid1 = np.where((t >= 20.0) & (t < 32.5), 1.0, 0.0)
    avoid1[t >= 90.0] = 2.0  # blind counts as not clear
    _write_truth(tmp_path / "truth_usv1.csv", t, x_m=x1, y_m=zero, u_mps=zero + 2.0,
                 avoid=avoid1)  # fmt: skip
    _write_truth(tmp_path / "truth_usv2.csv", t, x_m=x2, y_m=zero, psi_rad=zero + np.pi,
                 u_mps=zero + 2.0, avoid=zero + np.nan)  # fmt: skip
    scores = score_truth(r, tmp_path, [])
    for boat in ("usv1", "usv2"):
        m = scores.boats[boat]
        assert m["cross_track_max_m"] == pytest.approx(0.0, abs=1e-6), (boat, m)
        assert set(m) >= METRIC_KEYS | {"peer_rej", "fallbacks", "avoid_time_s"}
    assert scores.boats["usv1"]["avoid_time_s"] == pytest.approx(12.5 + 9.95, abs=1e-6)
    assert scores.boats["usv2"]["avoid_time_s"] == 0.0  # never reported: NaN is not avoiding
    f = scores.formation
    assert f is not None and set(f) == {"min_separation_m", "min_separation_pair"}
    assert f["min_separation_m"] == pytest.approx(10.0 + 2.0 * eps)  # pivots: 10 m
    assert f["min_separation_pair"] == ["usv1", "usv2"]
