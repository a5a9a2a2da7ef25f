"""Ship files: `usv-onboard --check`, and bad ship files failing before any I/O."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from onboard.app.config import load_ship
from onboard.core.schema import ConfigError

pytestmark = pytest.mark.process

ROOT = Path(__file__).resolve().parents[1]
SHIP1 = ROOT / "config" / "single-boat.yaml"


def _ship(tmp_path: Path, mutate: Any = None) -> Path:
    data: dict[str, Any] = yaml.safe_load(SHIP1.read_text())
    data["vessel"] = str(ROOT / "config" / "vessels" / "paper-model.yaml")
    data["records"] = {"dir": str(tmp_path / "records")}
    if mutate is not None:
        mutate(data)
    path = tmp_path / "ship.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _onboard(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "onboard.app.cli", *args],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )


def test_check_prints_resolved_config_and_touches_nothing(tmp_path: Path) -> None:
    path = _ship(tmp_path)
    proc = _onboard("--config", str(path), "--check")
    assert proc.returncode == 0, proc.stderr
    assert "checks      OK" in proc.stdout
    assert "T_u in [-20.0, 20.0] N" in proc.stdout
    assert "/dev/ttyACM0" in proc.stdout
    assert not (tmp_path / "records").exists()  # no records, no serial port opened


def test_controller_limits_come_from_the_thruster_model(tmp_path: Path) -> None:
    ship = load_ship(_ship(tmp_path, lambda d: d["thrusters"].update(max_yaw_moment_nm=7.5)))
    assert ship.autopilot.control.limits.max_yaw_moment_nm == 7.5
    assert ship.autopilot.control.limits.max_surge_force_n == 20.0


@pytest.mark.parametrize(
    ("mutate", "key", "reason"),
    [
        (lambda d: d.__setitem__("linkk", {}), "linkk", "unknown key"),
        (lambda d: d["link"].pop("device"), "link.device", "missing"),
        (lambda d: d["link"].__setitem__("baud", 12345), "link.baud", "standard rate"),
        (lambda d: d["link"].__setitem__("baud", "fast"), "link.baud", "integer"),
        (lambda d: d["autopilot"]["control"].__setitem__("k1", -1), "autopilot.control.k1", "> 0"),
        (lambda d: d["loop"].__setitem__("rate_hz", 100), "loop.rate_hz", "<= 50"),
        (lambda d: d["thrusters"].__setitem__("kind", "jet"), "thrusters.kind", "separate"),
        (lambda d: d["clock"].__setitem__("source", "rig"), "clock.path", "clock file"),
        (lambda d: d.__setitem__("vessel", "nowhere.yaml"), "vessel", "does not exist"),
        (lambda d: d["path"].__setitem__("waypoints", [[0, 0]]), "path", "at least two"),
        (lambda d: d["datum"].__setitem__("lat0_deg", 95), "datum.lat0_deg", "<= 89"),
    ],
)
def test_bad_ship_file(tmp_path: Path, mutate: Any, key: str, reason: str) -> None:
    path = _ship(tmp_path, mutate)
    with pytest.raises(ConfigError) as info:
        load_ship(path)
    err = info.value
    assert err.source == str(path) and err.key == key, str(err)
    assert reason in err.reason, str(err)


def test_a_run_whose_records_directory_cannot_be_created_says_so_in_one_line_exit_2(
    tmp_path: Path,
) -> None:
    """Exit 2 is a configuration error, which the unit does not restart on."""
    (tmp_path / "file").write_text("")
    rec = tmp_path / "file" / "records"
    path = _ship(tmp_path, lambda d: d.update(records={"dir": str(rec)}))
    proc = _onboard("--config", str(path))
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.splitlines() == [
        f"usv-onboard: config error: {path}: records.dir: cannot create {rec}: "
        f"{tmp_path / 'file'} is not a directory"
    ]


def test_cli_config_error_is_one_line_and_exit_2(tmp_path: Path) -> None:
    path = _ship(tmp_path, lambda d: d["link"].__setitem__("baud", 12345))
    proc = _onboard("--config", str(path))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "link.baud" in lines[0] and str(path) in lines[0]
