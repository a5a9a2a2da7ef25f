"""Five boats with real processes: `usv-hil serve` + five `usv-onboard` + zenoh on loopback.

Issue #4's rig checks on the paper's formation (docs/method.md §9 (c)), Table 2 initial states, on
the rig's clock at 4x; times are simulated seconds. Formation and cross-track figures come from
the emulator's truth; when a boat noticed a neighbour go comes from that boat's own per-tick
record (state.csv), since that is the behaviour under test.
"""

from __future__ import annotations

import csv
import itertools
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hil.metrics import formation_errors
from hil.rig import run_variant
from hil.scenario import resolve
from hil.scoring import load_truth, trace_from_truth, xi_from_truth
from hil.serve import with_speed
from onboard.io.records import read_rows

ROOT = Path(__file__).resolve().parents[1]
FORMATION = ROOT / "config" / "scenarios" / "paper-formation.yaml"

pytestmark = pytest.mark.rig


# CI runs the five boats at 2x, not the scenario's 4x: on a 2-core machine the headroom keeps
# telemetry delays (wall time, multiplied into simulated time) short enough for the fault run's
# recovery checks (docs/rig.md).
RIG_SPEED = 2.0


def _rig(tmp_path_factory: pytest.TempPathFactory, name: str) -> tuple[Path, dict[str, Any]]:
    r = with_speed(resolve(FORMATION, name)[0], RIG_SPEED)
    out = tmp_path_factory.mktemp(name)
    return out, run_variant(r, out, progress=None)


def _records(out: Path, boat: str) -> list[dict[str, str]]:
    """Every row of a boat's state.csv files, in run order (a restart starts a new run)."""
    rows: list[dict[str, str]] = []
    for run_dir in sorted((out / "records").glob(f"{boat}-*"), key=lambda p: p.stat().st_mtime):
        with (run_dir / "state.csv").open() as fh:
            rows += list(csv.DictReader(fh))
    return rows


def _first_time(rows: list[dict[str, str]], after_s: float, pred: Any) -> float | None:
    for row in rows:
        t = float(row["t_s"])
        if t >= after_s and pred(row):
            return t
    return None


@pytest.fixture(scope="module")
def rogue(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    return _rig(tmp_path_factory, "compensated-rogue")


@pytest.fixture(scope="module")
def faults(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    return _rig(tmp_path_factory, "fault-kill-stop")


@pytest.mark.full
def test_compensated_thresholds_hold_under_a_rogue_publisher(
    rogue: tuple[Path, dict[str, Any]],
) -> None:
    _, doc = rogue
    f = doc["formation"]
    assert f["converge_time_s"] is not None and f["converge_time_s"] <= 300.0, f
    assert f["along_track_rms_m"] <= 1.0, f
    assert f["along_track_max_m"] <= 3.0, f
    for boat, m in doc["boats"].items():
        assert m["cross_track_rms_m"] <= 0.6, (boat, m)
        assert m["peak_thrust_n"] <= 30.0 + 1e-6, (boat, m)
        assert m["peak_torque_nm"] <= 40.0 + 1e-6, (boat, m)
        assert m["peer_rej"] > 0, (boat, m)  # the rogue's samples were seen and rejected
        assert m["fallbacks"] <= 1, (boat, m)  # at most the start, before neighbours appear
    _check_kept_apart(doc)


def test_rogue_samples_are_rejected_and_counted(faults: tuple[Path, dict[str, Any]]) -> None:
    """The rogue runs through the fault run (CI's one formation run)."""
    out, doc = faults
    _check_kept_apart(doc)  # the fault run keeps them apart too, killed and stopped boats included
    for boat, m in doc["boats"].items():
        assert m["peer_rej"] > 0, (boat, m)
    for boat in ("usv1", "usv3", "usv5"):
        log = (out / f"onboard_{boat}.log").read_text()
        counters = log.split("fleet counters ")[-1].splitlines()[0]
        for reason in ("version", "non-finite", "wrong-boat", "size"):
            assert f'"rejected_{reason}": ' in counters, (boat, counters)
        # Replays come back seconds later: caught as stale, or as replays within their epoch.
        assert '"rejected_replay": ' in counters or '"rejected_stale": ' in counters, counters


def _check_kept_apart(doc: dict[str, Any]) -> None:
    """The separation layer keeps every pair at least two hull lengths apart (body origins):
    the paper's initial states put boats across each other's tracks (docs/fleet.md)."""
    r = resolve(FORMATION, "compensated")[0]
    f = doc["formation"]
    assert f["min_separation_m"] >= 2.0 * r.vessel.length_m, f


def test_formation_converges_before_the_faults(faults: tuple[Path, dict[str, Any]]) -> None:
    """Within 300 s, as in `compensated`: every boat within 2 m of its slot just before the
    kill, on track, and no command beyond its limits over the whole run."""
    out, doc = faults
    boats = sorted(doc["boats"])
    truth = {b: _truth_rows(out, b) for b in boats}
    r = resolve(FORMATION, "fault-kill-stop")[0]
    traces = {b: trace_from_truth(r, truth[b], b) for b in boats}
    n = min(len(tr.t_s) for tr in traces.values())
    t = traces[boats[0]].t_s[:n]
    xi = np.column_stack([xi_from_truth(r, b, traces[b])[:n] for b in boats])
    err = formation_errors(xi)
    window = (t >= 250.0) & (t < 300.0)
    assert np.all(np.abs(err[window]) < 2.0), np.max(np.abs(err[window]))
    for b in boats:
        y_e = traces[b].y_e_m[(traces[b].t_s >= 200.0) & (traces[b].t_s < 300.0)]
        assert float(np.sqrt(np.mean(y_e**2))) <= 0.6, b
        m = doc["boats"][b]
        assert m["peak_thrust_n"] <= 30.0 + 1e-6 and m["peak_torque_nm"] <= 40.0 + 1e-6


def _truth_rows(out: Path, boat: str) -> dict[str, np.ndarray]:
    return load_truth(out / f"truth_{boat}.csv")


def test_killed_boat_is_dropped_and_rejoins(faults: tuple[Path, dict[str, Any]]) -> None:
    out, doc = faults
    rows = _records(out, "usv4")
    noticed = _first_time(rows, 300.0, lambda r: int(r["neighbours_live"]) < 2)
    assert noticed is not None and noticed - 300.0 <= 2.5, noticed
    # usv4 carries on with usv3 (one neighbour, not a fallback to u_d).
    during = [r for r in rows if 303.0 <= float(r["t_s"]) <= 305.0]
    assert during and all(int(r["neighbours_live"]) == 1 for r in during)
    rec = {(e["boat"], e["action"]): e for e in doc["formation"]["recovery"]}
    restart = rec[("usv5", "restart")]
    assert restart["recovered_after_s"] is not None and restart["recovered_after_s"] <= 120.0


def test_killed_boats_records_before_the_kill_are_intact(
    faults: tuple[Path, dict[str, Any]],
) -> None:
    """Issue #6: a SIGKILL loses at most the last second of the run's records."""
    out, _ = faults
    runs = sorted((out / "records").glob("usv5-*"), key=lambda p: p.stat().st_mtime)
    assert len(runs) == 2  # the killed run and the restarted one
    header, rows = read_rows(runs[0] / "state.csv")
    times = [float(r[0]) for r in rows]
    # At most one wall second lost: RIG_SPEED simulated seconds.
    assert times[0] < 5.0 and times[-1] >= 300.0 - RIG_SPEED * 1.0, (times[0], times[-1])
    assert all(b > a for a, b in itertools.pairwise(times))  # whole, in order
    assert all(len(r) == len(header) for r in rows)
    # The restarted run resumed the mission: engaged on its path again.
    _, rows2 = read_rows(runs[1] / "state.csv")
    assert any(r[2] == "active" for r in rows2)


def test_silent_boat_splits_the_graph_and_rejoins(faults: tuple[Path, dict[str, Any]]) -> None:
    out, doc = faults
    for boat in ("usv2", "usv4"):
        rows = _records(out, boat)
        gone = _first_time(rows, 430.0, lambda r: int(r["neighbours_live"]) < 2)
        assert gone is not None and gone - 430.0 <= 2.5, (boat, gone)
    for boat in ("usv1", "usv2", "usv4", "usv5"):
        rows = _records(out, boat)
        split = _first_time(rows, 430.0, lambda r: r["fleet_split"] == "1")
        assert split is not None and split < 440.0, boat
    rec = {(e["boat"], e["action"]): e for e in doc["formation"]["recovery"]}
    cont = rec[("usv3", "cont")]
    assert cont["recovered_after_s"] is not None and cont["recovered_after_s"] <= 120.0
