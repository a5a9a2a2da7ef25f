"""The paper's five-boat formation (docs/method.md §9 (c)) in process: the issue's thresholds."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from hil.scenario import resolve
from hil.sim import metrics_for, run

pytestmark = pytest.mark.slow  # in-process scenario runs

SCENARIO = Path(__file__).resolve().parents[1] / "config" / "scenarios" / "paper-formation.yaml"


@pytest.fixture(scope="module")
def runs() -> dict[str, dict[str, Any]]:
    variants = ("compensated", "uncompensated")
    return {v: metrics_for(r, run(r)) for v in variants for r in resolve(SCENARIO, v)}


def test_compensated_formation_converges_and_holds(runs: dict[str, dict[str, Any]]) -> None:
    m = runs["compensated"]
    f = m["formation"]
    assert f["converge_time_s"] is not None and f["converge_time_s"] <= 300.0
    assert f["along_track_rms_m"] <= 1.0
    assert f["along_track_max_m"] <= 3.0
    # Collision avoidance (docs/separation.md): the Table 2 starts cross; two hull lengths kept.
    assert f["min_separation_m"] >= 2 * 1.255
    for boat, b in m["boats"].items():
        assert b["cross_track_rms_m"] <= 0.6, boat
        assert b["peak_thrust_n"] <= 30.0 + 1e-9, boat
        assert b["peak_torque_nm"] <= 40.0 + 1e-9, boat


def test_uncompensated_has_larger_cross_track_error(runs: dict[str, dict[str, Any]]) -> None:
    comp, unc = runs["compensated"]["boats"], runs["uncompensated"]["boats"]
    for boat in comp:
        assert unc[boat]["cross_track_rms_m"] > comp[boat]["cross_track_rms_m"], boat
