"""Collision avoidance in process (docs/separation.md): the encounter scenarios with the layer
on keep two hull lengths between body origins, and without it the same boats collide."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hil.scenario import resolve
from hil.sim import metrics_for, run

pytestmark = pytest.mark.slow  # in-process scenario runs

SCENARIOS = Path(__file__).resolve().parents[1] / "config" / "scenarios"
HULL_M = 1.255  # config/vessels/paper-model.yaml length_m


@pytest.fixture(scope="module")
def runs() -> dict[tuple[str, str], tuple[dict[str, Any], Any]]:
    out = {}
    for name in ("crossing", "head-on", "overtaking", "swap"):
        for r in resolve(SCENARIOS / f"{name}.yaml", None):
            result = run(r)
            out[(name, r.variant)] = (metrics_for(r, result), result)
    return out


@pytest.mark.parametrize("name", ["crossing", "head-on", "overtaking", "swap"])
def test_avoidance_keeps_two_hull_lengths_and_returns_to_the_path(
    runs: dict[tuple[str, str], tuple[dict[str, Any], Any]], name: str
) -> None:
    m, result = runs[(name, "avoid")]
    f = m["formation"]
    assert f["min_separation_m"] >= 2.0 * HULL_M, f
    assert len(f["min_separation_pair"]) == 2
    for boat, b in m["boats"].items():
        trace = result.traces[boat]
        # Avoidance happened, and afterwards the boat is back on its own path.
        assert b["avoid_time_s"] > 0.0 or name == "overtaking", boat
        assert abs(trace.y_e_m[-1]) < 1.0, (boat, trace.y_e_m[-1])
    texts = [e["text"] for e in m["separation_events"]]
    assert any(t.startswith("avoid: ") and " CPA " in t for t in texts), texts
    assert any(t.startswith("avoid: clear of ") for t in texts), texts


def test_the_overtaking_boat_keeps_clear(
    runs: dict[tuple[str, str], tuple[dict[str, Any], Any]],
) -> None:
    """COLREGS Rule 13: the faster boat (usv2) does the avoiding."""
    boats = runs[("overtaking", "avoid")][0]["boats"]
    assert boats["usv2"]["avoid_time_s"] > boats["usv1"]["avoid_time_s"]


@pytest.mark.parametrize("name", ["crossing", "head-on", "swap", "overtaking"])
def test_without_avoidance_the_boats_collide(
    runs: dict[tuple[str, str], tuple[dict[str, Any], Any]], name: str
) -> None:
    m, _ = runs[(name, "off")]
    assert m["formation"]["min_separation_m"] < HULL_M
    assert all(b["avoid_time_s"] == 0.0 for b in m["boats"].values())


def test_head_on_both_turn_to_starboard(
    runs: dict[tuple[str, str], tuple[dict[str, Any], Any]],
) -> None:
    """COLREGS Rule 14: usv1 heads north and usv2 south on one line; both alter to starboard,
    so usv1 passes east of the line (y > 0) and usv2 west of it (y < 0)."""
    _, result = runs[("head-on", "avoid")]
    y1 = result.extras["usv1"]["y_body_m"]
    y2 = result.extras["usv2"]["y_body_m"]
    x1 = result.extras["usv1"]["x_body_m"]
    x2 = result.extras["usv2"]["x_body_m"]
    n = min(len(x1), len(x2))
    k = int(np.argmin(np.hypot(x1[:n] - x2[:n], y1[:n] - y2[:n])))
    assert y1[k] > 0.0 > y2[k]
