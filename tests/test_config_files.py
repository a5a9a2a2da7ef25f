"""Bad scenario and vessel files fail with one clear message naming file, key and reason."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from hil.scenario import resolve
from onboard.app.files import load
from onboard.core.schema import ConfigError
from onboard.core.vessel import VesselParams

ROOT = Path(__file__).resolve().parents[1]
VESSEL = ROOT / "config" / "vessels" / "paper-model.yaml"
STRAIGHT = ROOT / "config" / "scenarios" / "paper-straight.yaml"


def _vessel_data() -> dict[str, Any]:
    data: dict[str, Any] = yaml.safe_load(VESSEL.read_text())
    return data


def _write(tmp_path: Path, name: str, data: dict[str, Any]) -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


def _scenario(tmp_path: Path, vessel_data: dict[str, Any] | None = None, **changes: Any) -> Path:
    data: dict[str, Any] = yaml.safe_load(STRAIGHT.read_text())
    _write(tmp_path, "vessel.yaml", vessel_data if vessel_data is not None else _vessel_data())
    data["vessel"] = "vessel.yaml"
    data.update(changes)
    return _write(tmp_path, "scenario.yaml", data)


def _error(path: Path) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        resolve(path, None)
    return info.value


@pytest.mark.parametrize(
    ("mutate", "key", "reason"),
    [
        (lambda d: d["mass"].pop("m22"), "mass.m22", "missing"),
        (lambda d: d["mass"].__setitem__("m11", -25.8), "mass.m11", "> 0"),
        (lambda d: d["mass"].__setitem__("m11", "heavy"), "mass.m11", "number"),
        (lambda d: d["mass"].__setitem__("m23", -20.0), "mass.m33", "positive definite"),
        (lambda d: d["damping"].__setitem__("d11", 0.0), "damping.d11", "> 0"),
        (lambda d: d.__setitem__("massx", {}), "massx", "unknown key"),
        (lambda d: d.__setitem__("thrust_lag_s", float("nan")), "thrust_lag_s", "finite"),
    ],
)
def test_bad_vessel_file(tmp_path: Path, mutate: Any, key: str, reason: str) -> None:
    data = _vessel_data()
    mutate(data)
    path = _write(tmp_path, "vessel.yaml", data)
    with pytest.raises(ConfigError) as info:
        load(VesselParams, path)
    err = info.value
    assert err.source == str(path)
    assert err.key == key
    assert reason in err.reason
    assert str(path) in str(err) and key in str(err) and "\n" not in str(err)


def test_vessel_error_reported_through_scenario(tmp_path: Path) -> None:
    vessel = _vessel_data()
    vessel["mass"]["m33"] = -1.0
    err = _error(_scenario(tmp_path, vessel))
    assert err.source.endswith("vessel.yaml") and err.key == "mass.m33"


@pytest.mark.parametrize(
    ("changes", "key", "reason"),
    [
        ({"path": {"waypoints": [[0, 0]]}}, "path.waypoints", "at least two"),
        ({"path": {"waypoints": [[0, 0], [0, 0]]}}, "path.waypoints", "differ"),
        ({"duration_s": "long"}, "duration_s", "number"),
        ({"duration_s": -5}, "duration_s", "> 0"),
        ({"mission": {}}, "mission.speed_mps", "missing"),
        ({"boats": {}}, "boats", "at least one boat"),
        ({"control_rate_hz": 7}, "control_rate_hz", ">= 10"),
        ({"plant_rate_hz": 110}, "plant_rate_hz", "whole multiple"),
        ({"vessel": "nowhere.yaml"}, "vessel", "does not exist"),
        ({"current": {"speed_mps": 0.2, "direction": 30}}, "current.direction", "unknown key"),
    ],
)
def test_bad_scenario_file(tmp_path: Path, changes: dict[str, Any], key: str, reason: str) -> None:
    path = _scenario(tmp_path, **changes)
    err = _error(path)
    assert err.source == str(path)
    assert err.key == key, str(err)
    assert reason in err.reason, str(err)


def test_bad_variant_is_named(tmp_path: Path) -> None:
    data: dict[str, Any] = yaml.safe_load(STRAIGHT.read_text())
    path = _scenario(
        tmp_path,
        variants={**data["variants"], "broken": {"autopilot": {"control": {"k1": "fast"}}}},
    )
    err = _error(path)
    assert err.key == "variants.broken.autopilot.control.k1"
    assert "number" in err.reason


def test_missing_file_and_syntax_error(tmp_path: Path) -> None:
    assert "scenario.yaml" in str(_error(tmp_path / "scenario.yaml"))
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\npath: [unclosed\n")
    err = _error(bad)
    assert "line" in err.reason


@pytest.mark.process
def test_cli_reports_config_error_in_one_line(tmp_path: Path) -> None:
    path = _scenario(tmp_path, path={"waypoints": [[0, 0]]})
    proc = subprocess.run(
        [sys.executable, "-m", "hil.cli", "sim", str(path), "--out", str(tmp_path / "out")],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1
    assert str(path) in lines[0] and "path.waypoints" in lines[0]
    assert not (tmp_path / "out").exists()  # nothing ran, nothing written


def test_extends_merges_over_the_parent_and_keeps_its_vessel_path(tmp_path: Path) -> None:
    """`extends`: the parent's keys, this file's over them, vessel paths still found."""
    child = tmp_path / "sub" / "child.yaml"
    child.parent.mkdir()
    child.write_text(
        yaml.safe_dump({"extends": str(STRAIGHT), "name": "child", "duration_s": 42.0})
    )
    runs = resolve(child, None)
    parent_runs = resolve(STRAIGHT, None)
    assert [r.variant for r in runs] == [r.variant for r in parent_runs]  # variants inherited
    assert all(r.config.name == "child" and r.config.duration_s == 42.0 for r in runs)
    assert runs[0].vessel == parent_runs[0].vessel  # the parent's relative vessel path
    assert runs[0].config.path == parent_runs[0].config.path

    child.write_text(yaml.safe_dump({"extends": str(STRAIGHT), "variants": {"only": {}}}))
    assert [r.variant for r in resolve(child, None)] == ["only"]  # replaced, not merged


def test_extends_anchors_the_parents_variant_vessel_paths(tmp_path: Path) -> None:
    parent = _scenario(tmp_path, variants={"other-plant": {"plant": {"vessel": "vessel.yaml"}}})
    child = tmp_path / "sub" / "child.yaml"
    child.parent.mkdir()
    child.write_text(yaml.safe_dump({"extends": f"../{parent.name}"}))
    (run,) = resolve(child, "other-plant")
    assert run.plant == resolve(parent, "other-plant")[0].plant


def test_extends_errors_name_the_key(tmp_path: Path) -> None:
    missing = _write(tmp_path, "a.yaml", {"extends": "nowhere.yaml"})
    err = _error(missing)
    assert err.key == "extends" and "no such file" in err.reason
    loop = _write(tmp_path, "b.yaml", {"extends": "b.yaml"})
    assert "nested" in _error(loop).reason
    assert _error(_write(tmp_path, "c.yaml", {"extends": 3})).key == "extends"


def test_paper_field_fence_extends_paper_field() -> None:
    (fenced,) = resolve(ROOT / "config" / "scenarios" / "paper-field-fence.yaml", None)
    (field,) = resolve(ROOT / "config" / "scenarios" / "paper-field.yaml", "recommended")
    assert fenced.config.autopilot == field.config.autopilot and fenced.vessel == field.vessel
    assert fenced.config.fence is not None and fenced.config.fence.path_outside == "warn"
