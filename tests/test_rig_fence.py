"""The fence with real processes (issue #5): `usv-hil serve` + `usv-onboard` over a real pty.

CI runs `fence-current` with one seed at 20x and the refused start; `-m full` runs ten seeds.
Every figure comes from the emulator's truth.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hil.rig import run_variant
from hil.scenario import ResolvedScenario, load_scenario, resolve_mapping
from hil.scoring import load_truth
from hil.serve import with_speed
from onboard.core.schema import deep_merge

ROOT = Path(__file__).resolve().parents[1]
FENCE_CURRENT = ROOT / "config" / "scenarios" / "fence-current.yaml"

pytestmark = pytest.mark.rig


def _scenario(changes: dict[str, Any]) -> ResolvedScenario:
    base, _ = load_scenario(FENCE_CURRENT)
    merged = deep_merge(base, changes)
    return with_speed(resolve_mapping(FENCE_CURRENT, "test", merged, is_variant=False), 20.0)


def _check_holds(out: Path, doc: dict[str, Any]) -> None:
    m = doc["boats"]["usv1"]
    assert m["fence_breaches"] == 0 and m["fence_min_margin_m"] >= 0.0, m
    truth = load_truth(out / "truth_usv1.csv")
    t = truth["t_s"]
    last = t >= t[-1] - 60.0
    assert np.ptp(truth["x_m"][last]) < 5.0 and np.ptp(truth["y_m"][last]) < 5.0  # station
    texts = (out / "statustext_usv1.log").read_text()
    assert texts.count("fence: margin") == 1, texts  # entered once, held to the end


def test_fence_current_holds_the_boat_inside(tmp_path: Path) -> None:
    doc = run_variant(_scenario({}), tmp_path, progress=None)
    _check_holds(tmp_path, doc)


@pytest.mark.full
@pytest.mark.parametrize("seed", range(10))
def test_fence_current_ten_seeds(tmp_path: Path, seed: int) -> None:
    doc = run_variant(_scenario({"hil": {"seed": seed}}), tmp_path, progress=None)
    _check_holds(tmp_path, doc)


def test_a_boat_outside_its_fence_refuses_to_start(tmp_path: Path) -> None:
    """Started 100 m outside the west edge: never engaged, never any thrust, says why."""
    r = _scenario({"duration_s": 40, "boats": {"usv1": {"initial": {"x_m": 0, "y_m": -300}}}})
    run_variant(r, tmp_path, progress=None)
    truth = load_truth(tmp_path / "truth_usv1.csv")
    assert np.all(truth["throttle"] == 0.0) and np.all(truth["steering"] == 0.0)
    texts = (tmp_path / "statustext_usv1.log").read_text()
    assert "outside the fence" in texts and "active" not in texts, texts
