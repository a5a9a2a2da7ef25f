"""The base station beside the five-boat formation in the rig (config/scenarios/base-station.yaml,
docs/base-station.md): a new path and speed pushed at 300 s through usv-base's HTTP API, an
infeasible mission at 400 s, usv-base killed at 500 s and restarted at 600 s, pause at 700 s,
resume at 760 s. Scored from the emulator's truth; answers as usv-base heard them.

A `full` run (about 4 minutes at 4x): `python -m pytest -m full tests/test_rig_base.py`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hil.metrics import formation_errors
from hil.rig import run_variant
from hil.scenario import ResolvedScenario, resolve
from hil.scoring import load_truth, trace_from_truth, xi_from_truth
from onboard.core.path import PathSpec, build_path

pytestmark = [pytest.mark.rig, pytest.mark.full]

SCENARIO = Path(__file__).resolve().parents[1] / "config" / "scenarios" / "base-station.yaml"
BOATS = ("usv1", "usv2", "usv3", "usv4", "usv5")


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[ResolvedScenario, Path, dict[str, Any]]:
    pytest.importorskip("aiohttp")
    (r,) = resolve(SCENARIO, None)
    out = tmp_path_factory.mktemp("base-station")
    return r, out, run_variant(r, out, progress=None)


def _action(doc: dict[str, Any], label: str) -> dict[str, Any]:
    return next(a for a in doc["base"]["actions"] if a["label"] == label)


def _dogleg(r: ResolvedScenario) -> Any:
    assert r.config.base is not None
    m = r.config.base.actions[0].mission
    assert m is not None
    return build_path(PathSpec(tuple(tuple(p) for p in m["waypoints"]), "legs", m["turn_radius_m"]))


def test_every_boat_answers_within_2_s_and_switches_at_the_same_fleet_time(
    run: tuple[ResolvedScenario, Path, dict[str, Any]],
) -> None:
    _, _, doc = run
    dogleg = _action(doc, "dogleg")
    assert dogleg["answer"]["accepted"], dogleg
    acks = dogleg["acks"]
    assert set(acks) == set(BOATS), acks
    assert all(a["accepted"] and a["delay_s"] <= 2.0 for a in acks.values()), acks
    mission = str(dogleg["answer"]["mission_id"])
    switched = [doc["base"]["switch_fleet_time_s"][b][mission] for b in BOATS]
    assert max(switched) - min(switched) <= 0.1, switched
    assert min(switched) == pytest.approx(dogleg["answer"]["valid_from"], abs=0.1)


def test_the_formation_reconverges_on_the_new_path_and_holds(
    run: tuple[ResolvedScenario, Path, dict[str, Any]],
) -> None:
    r, out, doc = run
    dogleg = _action(doc, "dogleg")
    t_switch = float(dogleg["answer"]["valid_from"])
    pause = _action(doc, "pause")["sent_at_s"]
    reference = _dogleg(r)
    xis, t = [], None
    for boat in BOATS:
        truth = load_truth(out / f"truth_{boat}.csv")
        trace = trace_from_truth(r, truth)
        keep = (trace.t_s >= t_switch + 200.0) & (trace.t_s < pause)
        t = trace.t_s[keep]
        xis.append(xi_from_truth(r, boat, trace, reference)[keep])
    e = formation_errors(np.array(xis).T)
    assert t is not None and len(t) > 1000
    rms = math.sqrt(float(np.mean(np.square(e))))
    assert rms <= 1.0, rms


def test_an_infeasible_mission_is_refused_by_every_boat_with_the_reason(
    run: tuple[ResolvedScenario, Path, dict[str, Any]],
) -> None:
    _, _, doc = run
    bad = _action(doc, "infeasible")
    acks = bad["acks"]
    assert set(acks) == set(BOATS), acks
    assert all(not a["accepted"] and "lateral offset" in a["reason"] for a in acks.values()), acks


def test_pause_keeps_station_and_resume_goes_on_with_the_base_restarted_meanwhile(
    run: tuple[ResolvedScenario, Path, dict[str, Any]],
) -> None:
    _, out, doc = run
    assert [e["base"] for e in doc["base"]["process_events"]] == ["kill", "restart"]
    pause, resume = _action(doc, "pause"), _action(doc, "resume")
    for action in (pause, resume):
        assert set(action["acks"]) == set(BOATS) and all(
            a["accepted"] for a in action["acks"].values()
        ), action
    for boat in BOATS:
        truth = load_truth(out / f"truth_{boat}.csv")
        t = truth["t_s"]
        rest = pause["sent_at_s"] + 25.0  # stopped by then from 4 m/s
        i0 = int(np.searchsorted(t, rest))
        held = (t >= rest) & (t < resume["sent_at_s"])
        drift = np.hypot(
            truth["x_m"][held] - truth["x_m"][i0], truth["y_m"][held] - truth["y_m"][i0]
        )
        assert drift.max() <= 5.0, (boat, float(drift.max()))
        after = t >= resume["sent_at_s"] + 60.0
        speed = np.hypot(np.gradient(truth["x_m"], t), np.gradient(truth["y_m"], t))
        assert float(np.mean(speed[after])) > 3.0, boat
