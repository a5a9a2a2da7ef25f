"""A hull nobody modelled, in the rig (docs/method.md §5.7, 7.2): `hull-mismatch`, every
variant, meets the thresholds hil/report.py states for it (the noisy hil-straight thresholds,
and a signed mean speed error within 0.05 m/s through the water), with the vessel file the
same linear one in all of them. About 25 s of wall time per variant at 20x: `-m full`.
tests/test_speed_reference.py (`-m full` too) runs the hardest variant (`thrust-curve`) with
each speed reference and with the drag error on and off."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.report import THRESHOLDS
from hil.rig import run_variant
from hil.scenario import load_scenario, resolve
from hil.serve import with_speed

HULL_MISMATCH = Path(__file__).resolve().parents[1] / "config" / "scenarios" / "hull-mismatch.yaml"
VARIANTS = sorted(load_scenario(HULL_MISMATCH)[1])

pytestmark = [pytest.mark.rig, pytest.mark.full]


@pytest.mark.parametrize("name", VARIANTS)
def test_hull_mismatch_meets_its_thresholds(tmp_path: Path, name: str) -> None:
    r = with_speed(resolve(HULL_MISMATCH, name)[0], 20.0)
    doc = run_variant(r, tmp_path, progress=None)
    m = doc["boats"]["usv1"]
    for check in THRESHOLDS[("rig", "hull-mismatch")]["*"]:
        assert check.holds(m.get(check.metric)), (check.label(), m)
    assert doc["exit_codes"]["usv1"] == 0
