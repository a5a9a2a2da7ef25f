"""What each comparison figure shows (hil/plots.py), read off the matplotlib figures themselves:
the approach enlarged with the reference on top, the steady-state cross-track on a log scale
with the settle band, the force limits, every variant visible, the wrapped heading error."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hil.metrics import BoatTrace, wrap_to_pi
from hil.plots import RunMarks, approach_box, marks_from_metrics, plot_runs

pytest.importorskip("matplotlib")

PATH_LENGTH_M = 3200.0


def _run(steady_m: float, lag_s: float = 8.0) -> BoatTrace:
    """Along a 3.2 km path on y = 0 from a 100 m offset, settling to a steady offset; the
    surge force at 20 N for the first 10 s."""
    t = np.arange(0.0, 300.0, 0.1)
    y_e = -100.0 * np.exp(-t / lag_s) + steady_m * (1.0 - np.exp(-t / lag_s))
    x = 30.0 + 3.0 * t
    psi = wrap_to_pi(np.full_like(t, math.pi - 0.01) + 0.5 * np.exp(-t / lag_s))
    psi_d = wrap_to_pi(psi - 0.2 * np.exp(-t / lag_s) - 0.02)  # across the +-pi seam
    return BoatTrace(
        t_s=t, x_m=x, y_m=y_e, psi_rad=psi, u_mps=np.full_like(t, 3.0),
        r_rad_s=np.zeros_like(t), y_e_m=y_e, psi_d_rad=psi_d,
        u_mission_mps=np.full_like(t, 3.0), T_u_n=np.where(t < 10.0, 20.0, 6.0),
        T_r_nm=np.where(t < 5.0, -20.0, 0.5), path_x_m=np.linspace(-200.0, 3000.0, 50),
        path_y_m=np.zeros(50),
    )  # fmt: skip


TRACES = {
    "plain-los": {"usv1": _run(0.27)},
    "recommended": {"usv1": _run(1e-4)},
    "recommended-again": {"usv1": _run(1e-4)},  # coincides with `recommended`
}
MARKS = {
    v: RunMarks(
        settle_band_m=0.5, steady_start_s=150.0, surge_limits_n=(-20.0, 20.0), yaw_limit_nm=20.0
    )
    for v in TRACES
}


@pytest.fixture
def figures(monkeypatch: pytest.MonkeyPatch) -> dict[str, Any]:
    """The figures plot_runs would save, by file name (nothing is rendered)."""
    from matplotlib.figure import Figure

    captured: dict[str, Any] = {}

    def keep(self: Any, fname: Any, *args: Any, **kwargs: Any) -> None:
        captured[Path(fname).name] = self

    monkeypatch.setattr(Figure, "savefig", keep)
    return captured


def _legend_texts(fig: Any) -> list[str]:
    return [t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().texts]


def _hlines(ax: Any) -> set[float]:
    """The y of every horizontal line across the axes (axhline)."""
    return {
        float(line.get_ydata()[0])
        for line in ax.get_lines()
        if len(line.get_ydata()) == 2 and line.get_ydata()[0] == line.get_ydata()[1]
        and list(line.get_xdata()) == [0, 1]
    }  # fmt: skip


def test_track_enlarges_the_approach_and_draws_the_reference_on_top(
    tmp_path: Path, figures: dict[str, Any]
) -> None:
    plot_runs(TRACES, tmp_path, "t", MARKS)
    fig = figures["track.png"]
    overview, zoom = fig.axes
    x0, x1 = zoom.get_xlim()
    y0, y1 = zoom.get_ylim()
    assert x1 - x0 < 0.1 * PATH_LENGTH_M  # the approach, not the whole path
    assert x0 <= 30.0 <= x1 and y0 <= -100.0 and y1 >= 0.0  # start and path inside
    for ax in (overview, zoom):
        lines = ax.get_lines()
        reference = [ln for ln in lines if ln.get_color() == "k"]
        tracks = [ln for ln in lines if ln.get_color() != "k"]
        assert reference and tracks
        assert min(ln.get_zorder() for ln in reference) > max(ln.get_zorder() for ln in tracks)


def test_cross_track_has_a_log_panel_with_the_settle_band_and_the_steady_rms(
    tmp_path: Path, figures: dict[str, Any]
) -> None:
    plot_runs(TRACES, tmp_path, "t", MARKS)
    fig = figures["cross_track.png"]
    logs = [ax for ax in fig.axes if ax.get_yscale() == "log"]
    assert len(logs) == 1
    (ax,) = logs
    assert 0.5 in _hlines(ax)
    low, high = ax.get_ylim()
    assert low < 1e-4 and high > 100.0  # 0.27 m and 1e-4 m both readable
    texts = _legend_texts(fig)
    assert "plain-los: RMS 0.27 m" in texts and "recommended: RMS 0.0001 m" in texts
    assert "settle band 0.5 m" in texts


def test_thrust_and_torque_draw_their_limits_and_the_time_at_them(
    tmp_path: Path, figures: dict[str, Any]
) -> None:
    plot_runs(TRACES, tmp_path, "t", MARKS)
    thrust, torque = figures["thrust.png"], figures["torque.png"]
    assert {-20.0, 20.0} <= _hlines(thrust.axes[0])
    assert {-20.0, 20.0} <= _hlines(torque.axes[0])
    assert "plain-los: 10.0 s at a limit" in _legend_texts(thrust)
    assert "plain-los: 5.0 s at a limit" in _legend_texts(torque)


def test_every_variant_stays_visible_where_variants_coincide(
    tmp_path: Path, figures: dict[str, Any]
) -> None:
    plot_runs(TRACES, tmp_path, "t", MARKS)
    for name in ("thrust.png", "torque.png", "surge.png", "cross_track.png", "heading.png"):
        ax = figures[name].axes[0]
        widths = [ln.get_linewidth() for ln in ax.get_lines() if ln.get_color().startswith("C")]
        solid = widths[:: 2 if name == "surge.png" else 1]  # surge: u and its mission speed
        assert solid == sorted(solid, reverse=True) and len(set(solid)) == len(TRACES), name


def test_heading_shows_the_wrapped_heading_error(tmp_path: Path, figures: dict[str, Any]) -> None:
    plot_runs(TRACES, tmp_path, "t", MARKS)
    fig = figures["heading.png"]
    tr = TRACES["plain-los"]["usv1"]
    first = fig.axes[0].get_lines()[0]
    expected = np.degrees(wrap_to_pi(tr.psi_rad - tr.psi_d_rad))
    assert np.allclose(first.get_ydata(), expected)
    assert np.max(np.abs(expected)) < 20.0  # no 360 deg jumps at the seam
    assert any(ax.get_yscale() == "log" for ax in fig.axes)


def test_without_marks_the_figures_take_them_from_metrics_json(
    tmp_path: Path, figures: dict[str, Any]
) -> None:
    """`usv-hil sim` writes metrics.json before its figures: the settle band, the steady window
    and the controller's configured limits come from there."""
    limits = {"max_surge_force_n": 20.0, "max_reverse_surge_force_n": None,
              "max_yaw_moment_nm": 15.0}  # fmt: skip
    config = {"settle_band_m": 0.5, "steady_start_s": 150.0, "steady_end_s": None}
    runs = {
        "plain-los": {"config": config | {"autopilot": {"control": {"limits": {}}}}},
        "recommended": {"config": config | {"autopilot": {"control": {"limits": limits}}}},
    }
    (tmp_path / "metrics.json").write_text(json.dumps({"runs": runs}))
    marks = marks_from_metrics(tmp_path / "metrics.json")
    assert marks["plain-los"].surge_limits_n is None
    assert marks["recommended"] == RunMarks(0.5, 150.0, None, (-20.0, 20.0), 15.0)
    plot_runs({v: TRACES[v] for v in runs}, tmp_path, "t")
    assert {-20.0, 20.0} <= _hlines(figures["thrust.png"].axes[0])
    assert "plain-los: no limit" in _legend_texts(figures["thrust.png"])
    assert "settle band 0.5 m" in _legend_texts(figures["cross_track.png"])


def test_approach_box_holds_the_start_and_the_excursions_only() -> None:
    x0, x1, y0, y1 = approach_box(TRACES)
    assert x0 < 30.0 < x1 and y0 < -100.0 < y1
    # The boat is within 1 m of the path from t = 8 ln 100 = 37 s, x = 140 m.
    assert x1 < 400.0


def test_running_max_is_the_envelope() -> None:
    from hil.plots import running_max_abs

    t = np.arange(0.0, 200.0, 0.05)
    amplitude = 10.0 * np.exp(-t / 50.0)
    t_env, env = running_max_abs(t, amplitude * np.sin(2.0 * np.pi * t / 4.0), 10.0)
    inner = (t_env > 10.0) & (t_env < 190.0)
    # Within a window the largest |value| is the amplitude at the window's start.
    assert np.all(env[inner] <= np.interp(t_env[inner] - 6.0, t, amplitude))
    assert np.all(env[inner] >= np.interp(t_env[inner] + 2.0, t, amplitude) * 0.99)
    assert np.isnan(running_max_abs(t, np.full_like(t, np.nan), 10.0)[1]).all()
