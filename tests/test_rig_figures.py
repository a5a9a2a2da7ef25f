"""`usv-hil rig`'s console output and figures, from a small recorded run made up in memory.

The run a fake `run_variant` leaves behind has what a real one leaves: the emulator's truth, the
scored trace, usv-onboard's records (state.csv and mavlink.tlog). No process is started.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

import hil.rig
from hil.metrics import BoatTrace, FloatArray
from hil.scenario import ResolvedScenario, resolve
from hil.scoring import score_truth
from hil.shipfiles import write_resolved_scenario
from hil.sim import summary_table

ROOT = Path(__file__).resolve().parents[1]
HIL_STRAIGHT = ROOT / "config" / "scenarios" / "hil-straight.yaml"
PAPER_STRAIGHT = ROOT / "config" / "scenarios" / "paper-straight.yaml"

DURATION_S = 40.0
DT_S = 0.05
SPEED_FACTOR = 10.0
WALL0_S = 1.7e9  # the tlog's wall clock at simulated t = 0
STARTED = "20260101T000000Z"
COMPARISON_PNGS = {"track", "cross_track", "surge", "thrust", "heading", "torque"}
VARIANT_PNGS = {"estimate", "states", "link"}


def _truth(t: FloatArray) -> dict[str, FloatArray]:
    """A boat along x (the hil-straight path) closing a 10 m offset, with a GNSS dropout at
    20-25 s and full throttle for the first 5 s."""
    zero = np.zeros_like(t)
    dropout = (t >= 20.0) & (t < 25.0)
    return {
        "t_s": t,
        "x_m": 30.0 + 3.0 * t,
        "y_m": -10.0 * np.exp(-t / 8.0),
        "psi_rad": 0.3 * np.exp(-t / 8.0),
        "u_mps": zero + 3.0,
        "v_mps": zero,
        "r_rad_s": -0.3 / 8.0 * np.exp(-t / 8.0),
        "throttle": np.where(t < 5.0, 1.0, 0.3),
        "steering": np.where(t < 3.0, -1.0, -0.1 * np.exp(-t / 8.0)),
        "override_active": zero + 1.0,
        "mode": zero,
        "gcs_failsafe": zero,
        "fix_type": np.where(dropout, 0.0, 3.0),
        "telemetry_muted": zero,
        "link_cut": zero,
        "psi_d": 0.2 * np.exp(-t / 8.0),
        "u_c": zero + np.nan,
        "state": zero,
    }


def _write_csv(path: Path, columns: dict[str, Any]) -> None:
    names = list(columns)
    n = len(next(iter(columns.values())))
    lines = [",".join(names)]
    for i in range(n):
        lines.append(",".join(str(columns[c][i]) for c in names))
    path.write_text("\n".join(lines) + "\n")


def _tlog(path: Path, t: FloatArray) -> None:
    """ATTITUDE from the flight controller (system 1) at 20 Hz, RC_CHANNELS_OVERRIDE from
    usv-onboard (system 255) at 20 Hz but none during 30-35 s, stamped with the wall clock."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    fc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    gcs = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    out = bytearray()
    for ts in t:
        wall_us = int((WALL0_S + ts / SPEED_FACTOR) * 1e6)
        att = mavlink2.MAVLink_attitude_message(round(float(ts) * 1000), 0, 0, 0, 0, 0, 0)
        out += struct.pack(">Q", wall_us) + att.pack(fc)
        if not 30.0 <= ts < 35.0:
            cmd = mavlink2.MAVLink_rc_channels_override_message(1, 1, *([1500] * 8))
            out += struct.pack(">Q", wall_us + 1000) + cmd.pack(gcs)
    path.write_bytes(bytes(out))


def _records(run_dir: Path, r: ResolvedScenario, t: FloatArray) -> None:
    """usv-onboard's records: the truth at the pivot point plus a 0.2 m offset, `gnss-lost`
    while the fix is missing, one overrun at 10 s."""
    from onboard.core.vessel import VesselModel

    run_dir.mkdir(parents=True)
    truth = _truth(t)
    eps = VesselModel(r.vessel).eps_m
    x = truth["x_m"] + eps * np.cos(truth["psi_rad"])
    y = truth["y_m"] + eps * np.sin(truth["psi_rad"])
    lost = truth["fix_type"] < 3
    mode = np.where(t < 1.0, "starting", np.where(lost, "gnss-lost", "active"))
    _write_csv(
        run_dir / "state.csv",
        {
            "t_s": t,
            "mode": mode,
            "x_m": x,
            "y_m": y + 0.2,
            "psi_rad": truth["psi_rad"],
            "u_mps": truth["u_mps"],
            "y_e_m": y + 0.2,
            "fix_age_s": np.where(lost, t - 20.0, 0.1),
            "overruns": (t >= 10.0).astype(int),
        },
    )
    _tlog(run_dir / "mavlink.tlog", t)


def _fake_run_variant(
    r: ResolvedScenario, out_dir: Path, progress: Any = None, gcs: str | None = None
) -> dict[str, Any]:
    """What `run_variant` leaves and returns, without processes."""
    out_dir.mkdir(parents=True, exist_ok=True)
    t = np.arange(0.0, DURATION_S, DT_S)
    _write_csv(out_dir / "truth_usv1.csv", _truth(t))
    _records(out_dir / "records" / f"usv1-{STARTED}-4242", r, t)
    # An earlier run into the same directory: its records are not this run's.
    stale = out_dir / "records" / "usv1-20250101T000000Z-4241"
    stale.mkdir(parents=True)
    _write_csv(stale / "state.csv", {"t_s": t, "mode": ["active"] * t.size, "x_m": t * 0 + 1e4})
    scores = score_truth(r, out_dir, [])
    return {
        "sim_time_s": DURATION_S,
        "wall_time_s": DURATION_S / SPEED_FACTOR,
        "real_time_factor": SPEED_FACTOR,
        "started_utc": STARTED,
        "boats": scores.boats,
        "exit_codes": {"serve": 0, "usv1": 0},
        "events": [{"t_s": 38.0, "boat": "usv1", "action": "kill"}],
        "serve": {},
        "cpu_s": {},
    }


@pytest.fixture
def fake_rig(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(hil.rig, "run_variant", _fake_run_variant)


@pytest.fixture
def no_matplotlib(monkeypatch: pytest.MonkeyPatch) -> None:
    """The figures skipped, quickly (what the console says is tested without them)."""
    import sys

    monkeypatch.setitem(sys.modules, "matplotlib", None)


@pytest.mark.slow
def test_rig_writes_the_sim_figures_and_its_own(tmp_path: Path, fake_rig: None) -> None:
    pytest.importorskip("matplotlib")
    lines: list[str] = []
    assert hil.rig.rig_main(str(HIL_STRAIGHT), str(tmp_path), "noisy", progress=lines.append) == 0
    for name in COMPARISON_PNGS:
        assert (tmp_path / f"{name}.png").stat().st_size > 10_000, name
    for name in VARIANT_PNGS:
        assert (tmp_path / "noisy" / f"{name}.png").stat().st_size > 10_000, name
    assert any(line.startswith("plots: ") and "noisy/states.png" in line for line in lines)


def test_rig_no_plots_writes_none(tmp_path: Path, fake_rig: None) -> None:
    assert (
        hil.rig.rig_main(str(HIL_STRAIGHT), str(tmp_path), "noisy", progress=None, plots=False) == 0
    )
    assert not list(tmp_path.rglob("*.png"))
    assert (tmp_path / "metrics.json").is_file()


def test_rig_without_matplotlib_still_writes_metrics(
    tmp_path: Path, fake_rig: None, no_matplotlib: None
) -> None:
    lines: list[str] = []
    assert hil.rig.rig_main(str(HIL_STRAIGHT), str(tmp_path), "noisy", progress=lines.append) == 0
    assert (tmp_path / "metrics.json").is_file()
    assert any(line.startswith("plots skipped: ") and "plot" in line for line in lines)


def test_rig_summary_is_sims_table(tmp_path: Path, fake_rig: None, no_matplotlib: None) -> None:
    lines: list[str] = []
    hil.rig.rig_main(str(HIL_STRAIGHT), str(tmp_path), "noisy", progress=lines.append)
    runs = json.loads((tmp_path / "metrics.json").read_text())["runs"]
    assert summary_table(runs) in lines
    # No raw floats: every figure is printed to four significant digits.
    assert not any("overshoot_m=" in line for line in lines)
    assert any(line.startswith("  done: 40.0 s simulated") for line in lines)


def test_rig_warns_once_about_the_defaults_of_a_scenario_without_hil(
    tmp_path: Path, fake_rig: None, no_matplotlib: None, capsys: pytest.CaptureFixture[str]
) -> None:
    hil.rig.rig_main(str(PAPER_STRAIGHT), str(tmp_path), "recommended", progress=None)
    warnings = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert len(warnings) == 1
    (line,) = warnings
    for said in ("paper-straight.yaml has no hil: section", "T_u in [-20, 20] N",
                 "|T_r| <= 20 N m", "thrust lag 0.15 s (the controller does not model it)",
                 "seed 0", "10x", "docs/rig.md"):  # fmt: skip
        assert said in line, said


def test_rig_does_not_warn_with_a_hil_section(
    tmp_path: Path, fake_rig: None, no_matplotlib: None, capsys: pytest.CaptureFixture[str]
) -> None:
    hil.rig.rig_main(str(HIL_STRAIGHT), str(tmp_path), "noisy", progress=None)
    assert "warning" not in capsys.readouterr().err
    assert hil.rig.hil_defaults_warning(resolve(HIL_STRAIGHT, "noisy")[0]) is None


def test_the_scenario_serve_gets_names_the_variant(tmp_path: Path) -> None:
    """`usv-hil serve` is given the rig's resolved file and the variant's name: it resolves to
    the same configuration under that name (its log and serve.json say `noisy`, not `base`)."""
    from onboard.core.schema import to_plain

    for name in ("noisy", "fault-kill-onboard"):
        r = resolve(HIL_STRAIGHT, name)[0]
        path = write_resolved_scenario(r, tmp_path)
        (again,) = resolve(path, name)
        assert again.variant == name
        # The same run; only the vessel file's name is made absolute.
        assert to_plain(again.config) | {"vessel": ""} == to_plain(r.config) | {"vessel": ""}
        assert again.vessel == r.vessel and again.plant == r.plant
    (base,) = resolve(PAPER_STRAIGHT, None)[:1]
    assert resolve(write_resolved_scenario(base, tmp_path), base.variant)[0].variant == base.variant
    assert list(yaml.safe_load((tmp_path / "scenario.yaml").read_text())["variants"]) == [
        base.variant
    ]


def test_records_of_this_run_only(tmp_path: Path) -> None:
    from hil.rig_plots import load_records

    r = resolve(HIL_STRAIGHT, "noisy")[0]
    _fake_run_variant(r, tmp_path)
    rec = load_records(tmp_path / "records", "usv1", STARTED)
    assert rec is not None and rec.t_s.size == int(DURATION_S / DT_S)
    assert set(rec.mode) == {"starting", "active", "gnss-lost"}
    everything = load_records(tmp_path / "records", "usv1")
    assert everything is not None and everything.t_s.size == 2 * rec.t_s.size
    assert load_records(tmp_path / "records", "usv2") is None


def test_tlog_rates_in_simulated_time(tmp_path: Path) -> None:
    """20 frames/s received and commands sent; no commands at 30-35 s; wall time (10x) mapped
    to simulated time through ATTITUDE's time_boot_ms."""
    from hil.rig_plots import tlog_rates

    run = tmp_path / f"usv1-{STARTED}-1"
    run.mkdir()
    t = np.arange(0.0, DURATION_S, DT_S)
    _tlog(run / "mavlink.tlog", t)
    rates = tlog_rates(tmp_path, "usv1", 255, SPEED_FACTOR)
    assert rates is not None
    assert rates.t_s[0] == 0.0 and rates.t_s[-1] == DURATION_S - 1.0
    inner = (rates.t_s >= 1.0) & (rates.t_s < DURATION_S - 1.0)
    assert np.all(rates.received_per_s[inner] == 20.0)
    gap = (rates.t_s >= 30.0) & (rates.t_s < 35.0)
    assert np.all(rates.commands_per_s[gap] == 0.0)
    assert np.all(rates.commands_per_s[inner & ~gap & (rates.t_s != 29.0)] == 20.0)


def test_comparison_figures_read_the_scored_traces(tmp_path: Path) -> None:
    """The rig's comparison figures are drawn from the traces it scored, with its own marks:
    the settle band and the emulated thrusters' limits."""
    from hil.rig_plots import rig_marks

    r = resolve(HIL_STRAIGHT, "noisy")[0]
    marks = rig_marks(r)
    assert marks.settle_band_m == 0.75 and marks.steady_start_s == 150.0
    assert marks.surge_limits_n == (-20.0, 20.0) and marks.yaw_limit_nm == 20.0
    _fake_run_variant(r, tmp_path)
    trace = BoatTrace.from_csv(tmp_path / "noisy_usv1.csv")
    assert trace.T_u_n[0] == pytest.approx(20.0)  # full throttle: at the limit
