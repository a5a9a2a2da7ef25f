"""mission.speed_reference (docs/method.md §5.2, "Speed reference") and the estimator's drag
error (§7.2) on a hull unlike its vessel file: u_d over ground along the path holds the ground
speed whatever the model; u_d through the water holds with the drag error learnt, and fails
with the vessel file trusted (the model error then folded into the estimated current)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hil.rig import run_variant
from hil.scenario import load_scenario, resolve_mapping
from hil.scoring import load_truth
from hil.serve import with_speed
from onboard.core.control import MIN_THROUGH_WATER_MPS, through_water_speed
from onboard.core.schema import deep_merge

HULL_MISMATCH = Path(__file__).resolve().parents[1] / "config" / "scenarios" / "hull-mismatch.yaml"
U_D_MPS = 3.0  # hil-straight's mission speed


def test_the_through_water_speed_of_each_reference() -> None:
    north = 0.0
    assert through_water_speed("through_water", 3.0, 0.5, 0.0, north) == 3.0
    assert through_water_speed("over_ground", 3.0, 0.5, 0.0, north) == pytest.approx(2.5)  # fair
    assert through_water_speed("over_ground", 3.0, -0.5, 0.0, north) == pytest.approx(3.5)  # head
    # A cross current changes nothing along the path; a head current faster than u_d leaves a
    # floor, never a stop or sternway.
    assert through_water_speed("over_ground", 3.0, 0.0, 1.0, north) == pytest.approx(3.0)
    assert through_water_speed("over_ground", 3.0, 4.0, 0.0, north) == MIN_THROUGH_WATER_MPS
    east = math.pi / 2
    assert through_water_speed("over_ground", 3.0, 0.0, 0.5, east) == pytest.approx(2.5)


@pytest.mark.rig
@pytest.mark.full  # three 300 s rig runs, about 50 s of wall time
def test_speed_on_a_hull_with_too_little_thrust(tmp_path: Path) -> None:
    """hull-mismatch `thrust-curve` (thrust n|n|: far less than the vessel file's at part
    throttle) in the rig: over ground, the boat makes u_d along the path; through the water it
    makes u_d through the water with the drag error learnt (docs/method.md §7.2); with the
    vessel file trusted the estimator explains the missing speed as a head current and the boat
    runs at about half."""
    base, variants = load_scenario(HULL_MISMATCH)
    runs = {
        "over_ground": {"mission": {"speed_reference": "over_ground"}},
        "through_water": {"mission": {"speed_reference": "through_water"}},
        "through_water_file_trusted": {
            "mission": {"speed_reference": "through_water"},
            "onboard": {"estimator": {"estimate_drag_error": False}},
        },
    }
    ground, water = {}, {}
    for name, change in runs.items():
        merged = deep_merge(
            deep_merge(base, variants["thrust-curve"]), {**change, "duration_s": 300}
        )
        r = with_speed(resolve_mapping(HULL_MISMATCH, name, merged, is_variant=False), 20.0)
        out = tmp_path / name
        run_variant(r, out, progress=None)
        truth = load_truth(out / "truth_usv1.csv")
        steady = truth["t_s"] >= 200.0
        # The path runs north (x): the ground speed along it, the surge speed through the
        # water, and the cross-track (y) once the estimator's split has settled.
        ground[name] = float(np.mean(np.gradient(truth["x_m"], truth["t_s"])[steady]))
        water[name] = float(np.mean(truth["u_mps"][steady]))
        if name != "through_water_file_trusted":
            assert float(np.sqrt(np.mean(truth["y_m"][steady] ** 2))) <= 0.6
    assert ground["over_ground"] == pytest.approx(U_D_MPS, abs=0.1), ground
    assert water["through_water"] == pytest.approx(U_D_MPS, abs=0.05), water
    assert water["through_water_file_trusted"] < U_D_MPS - 1.0, water  # what the state prevents
