"""The paper's sea trial with real processes (issue #5): three Froude-scaled field boats at 15 kn.

`usv-hil serve` + three `usv-onboard` + zenoh on loopback, field GNSS noise through each boat's
estimator, the 3.7 m/s south-easterly, on the rig's clock at the scenarios' 4x. Every figure
comes from the emulator's truth; the fence layer announcements are the boats' own STATUSTEXT.

These are the `full` runs (`python -m pytest -m full tests/test_rig_field.py`): `paper-field-fence`
with one seed (about 3 minutes) and over ten seeds, and `paper-field` `recommended` against the
issue's thresholds. The default set holds the same fence behaviour in process
(tests/test_fence.py, `test_paper_field_in_process_forms_up_inside_the_fence`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hil.rig import run_variant
from hil.scenario import ResolvedScenario, load_scenario, resolve, resolve_mapping
from hil.scoring import load_truth
from onboard.core.schema import deep_merge

ROOT = Path(__file__).resolve().parents[1]
FIELD = ROOT / "config" / "scenarios" / "paper-field.yaml"
FIELD_FENCE = ROOT / "config" / "scenarios" / "paper-field-fence.yaml"
BOATS = ("usv1", "usv2", "usv3")
KNOT_MPS = 1852.0 / 3600.0

# Issue #5: "keeps station": over the last minute the true position stays within this radius of
# its mean (the field GNSS error alone is 1 m white plus 0.5 m slow).
STATION_RADIUS_M = 5.0
STATION_WINDOW_S = 60.0

pytestmark = pytest.mark.rig


def _fence_scenario(seed: int | None) -> ResolvedScenario:
    base, variants = load_scenario(FIELD_FENCE)
    merged = deep_merge(base, variants["recommended"])
    if seed is not None:
        merged = deep_merge(merged, {"hil": {"seed": seed}})
    return resolve_mapping(FIELD_FENCE, "recommended", merged, is_variant=False)


def _layer_entries(texts: str) -> dict[str, int]:
    """How often each fence layer was announced on entry (`fence: margin (margin +97 m)`)."""
    counts: dict[str, int] = {}
    for line in texts.splitlines():
        text = line.split("\t")[-1]
        if text.startswith("USV fence: ") and "leaving" not in text:
            layer = text.removeprefix("USV fence: ").split(" ")[0]
            counts[layer] = counts.get(layer, 0) + 1
    return counts


def _check_kept_apart(doc: dict[str, Any]) -> None:
    """The separation layer keeps every pair at least two hull lengths apart (body origins)."""
    length_m = resolve(FIELD, "recommended")[0].vessel.length_m
    f = doc["formation"]
    assert f["min_separation_m"] >= 2.0 * length_m, (f, length_m)


def _check_fence_holds(out: Path, doc: dict[str, Any]) -> None:
    _check_kept_apart(doc)
    for boat in BOATS:
        m = doc["boats"][boat]
        assert m["fence_breaches"] == 0 and m["fence_min_margin_m"] >= 0.0, (boat, m)
        truth = load_truth(out / f"truth_{boat}.csv")
        last = truth["t_s"] >= truth["t_s"][-1] - STATION_WINDOW_S
        x, y = truth["x_m"][last], truth["y_m"][last]
        radius_m = float(np.max(np.hypot(x - x.mean(), y - y.mean())))
        assert radius_m <= STATION_RADIUS_M, (boat, radius_m)
        # Stopped short of the east edge (3000 m east of the start), not drifting along it.
        assert float(y.mean()) < 3000.0 - 50.0, (boat, float(y.mean()))
        entries = _layer_entries((out / f"statustext_{boat}.log").read_text())
        # The path runs on through the edge: the fence takes over once and holds to the end.
        assert entries == {"margin": 1}, (boat, entries)


@pytest.mark.full
def test_paper_field_fence_stops_every_boat_inside(tmp_path: Path) -> None:
    doc = run_variant(_fence_scenario(None), tmp_path, progress=None)
    _check_fence_holds(tmp_path, doc)


@pytest.mark.full
@pytest.mark.parametrize("seed", range(10))
def test_paper_field_fence_ten_seeds(tmp_path: Path, seed: int) -> None:
    doc = run_variant(_fence_scenario(seed), tmp_path, progress=None)
    _check_fence_holds(tmp_path, doc)


@pytest.mark.full
def test_paper_field_recommended_meets_the_issue_thresholds(tmp_path: Path) -> None:
    """After the formation has formed (steady state from 300 s), per boat and for the fleet."""
    doc = run_variant(resolve(FIELD, "recommended")[0], tmp_path, progress=None)
    formation = doc["formation"]
    assert formation["along_track_rms_m"] <= 1.3, formation
    _check_kept_apart(doc)
    for boat in BOATS:
        m = doc["boats"][boat]
        assert m["cross_track_rms_m"] <= 1.0, (boat, m)
        assert m["heading_err_rms_deg"] <= 1.5, (boat, m)
        assert m["speed_err_rms_mps"] <= 0.25 * KNOT_MPS, (boat, m)
        assert m["fence_breaches"] == 0, (boat, m)
