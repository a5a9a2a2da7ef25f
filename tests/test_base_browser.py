"""The base station's page in a real browser (Debian's headless Chromium through its chromedriver,
driven by Selenium; nothing downloaded at run time), against a short rig run of a two-boat
formation with usv-base beside it: every boat shows with a sample younger than 2 s, the event
log fills, a mission typed into the page's own form is sent and every boat accepts it. The
screenshot is saved with the run's output (docs/base-station.md)."""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

from hil.scenario import load_scenario
from onboard.core.schema import deep_merge

pytestmark = pytest.mark.rig

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "config" / "scenarios" / "base-station.yaml"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")
WALL_TIMEOUT_S = 60.0


def _scenario(tmp: Path) -> Path:
    """base-station.yaml cut to two boats (apex and its starboard neighbour), 240 s, no
    scheduled actions: the browser is the operator."""
    base, _ = load_scenario(SCENARIO)
    # A tile URL nobody serves: the page places the tiles all the same (none load).
    tiles = "http://127.0.0.1:9/{z}/{x}/{y}.png"
    doc = deep_merge(base, {"duration_s": 240, "base": {"actions": [], "process_faults": [],
                                                        "tiles_url": tiles}})  # fmt: skip
    doc["vessel"] = str((SCENARIO.parent / base["vessel"]).resolve())
    doc["boats"] = {b: doc["boats"][b] for b in ("usv2", "usv3")}
    doc["formation"]["slots"] = {b: doc["formation"]["slots"][b] for b in ("usv2", "usv3")}
    doc["formation"]["graph"] = ["usv2-usv3"]
    path = tmp / "browser.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def _wait(what: str, cond: Callable[[], Any], timeout_s: float = WALL_TIMEOUT_S) -> Any:
    deadline = time.monotonic() + timeout_s
    while True:
        with contextlib.suppress(Exception):  # the DOM is rebuilt under us now and then
            value = cond()
            if value:
                return value
        assert time.monotonic() < deadline, f"not within {timeout_s} s: {what}"
        time.sleep(0.1)


def _plan() -> dict[str, Any]:
    """A QGroundControl .plan: the reference moved 30 m to starboard, inside a square fence."""
    from onboard.core.geo import GeoDatum, LocalFrame

    frame = LocalFrame(GeoDatum(lat0_deg=35.7072377, lon0_deg=120.150320))

    def ll(x: float, y: float) -> list[float]:
        return list(frame.to_geodetic(x, y))

    items = [
        {"type": "SimpleItem", "autoContinue": True, "command": 16, "doJumpId": k + 1, "frame": 3,
         "params": [0, 0, 0, None, *ll(x, y), 0]}
        for k, (x, y) in enumerate([(-728.3, 685.9), (3514.3, -3556.7)])
    ]  # fmt: skip
    square = [ll(-3000, -6000), ll(-3000, 3000), ll(6000, 3000), ll(6000, -6000)]
    return {
        "fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
        "mission": {"version": 2, "firmwareType": 3, "vehicleType": 10, "cruiseSpeed": 4,
                    "hoverSpeed": 4, "plannedHomePosition": [*ll(0, 0), 0], "items": items},
        "geoFence": {"version": 2, "circles": [],
                     "polygons": [{"inclusion": True, "version": 1, "polygon": square}]},
        "rallyPoints": {"version": 2, "points": []},
    }  # fmt: skip


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[tuple[str, Path]]:
    pytest.importorskip("aiohttp")
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-u", "-m", "hil.cli", "rig", str(_scenario(tmp_path)), "--out", str(out),
         "--no-plots"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env={**os.environ, "MPLBACKEND": "Agg"},
    )  # fmt: skip
    assert proc.stdout is not None
    url = None
    deadline = time.monotonic() + WALL_TIMEOUT_S
    while url is None and time.monotonic() < deadline:
        line = proc.stdout.readline()
        assert line or proc.poll() is None, "the rig exited before the base station started"
        if m := re.search(r"base station: (http://\S+)", line):
            url = m.group(1)
    assert url is not None, "the rig never printed the base station's address"
    try:
        yield url, out
    finally:
        proc.terminate()
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=30)
        if proc.poll() is None:
            proc.kill()


@pytest.mark.skipif(CHROMIUM is None or CHROMEDRIVER is None, reason="no chromium/chromedriver")
def test_the_page_shows_the_fleet_and_sends_a_mission_every_boat_accepts(
    rig: tuple[str, Path],
) -> None:
    webdriver = pytest.importorskip("selenium.webdriver")
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select

    url, out = rig
    options = Options()
    options.binary_location = str(CHROMIUM)
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--disable-gpu",
                "--window-size=1400,1000"):  # fmt: skip
        options.add_argument(arg)
    driver = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=options)
    try:
        driver.get(url)

        def boats_fresh() -> bool:
            rows = driver.find_elements(By.CSS_SELECTOR, "#boats tr[data-boat]")
            ages = [r.get_attribute("data-age-s") for r in rows]
            return len(rows) == 2 and all(a not in (None, "") and float(a) < 2.0 for a in ages)

        _wait("both boats with fresh samples", boats_fresh)

        def own_status_shown() -> bool:
            rows = driver.find_elements(By.CSS_SELECTOR, "#boats tr[data-boat]")
            fixes = [r.get_attribute("data-fix-age-s") for r in rows]
            return all(r.get_attribute("data-fc") == "MANUAL" for r in rows) and all(
                f not in (None, "") and float(f) < 2.0 for f in fixes
            )

        _wait("each boat's own status: its fix and its FC", own_status_shown)
        _wait("the event log", lambda: len(driver.find_elements(By.CSS_SELECTOR, "#events li")))
        tiles = driver.find_elements(By.CSS_SELECTOR, "#layer-tiles image")
        assert tiles and "/{z}/" not in (tiles[0].get_attribute("href") or "/{z}/")
        # A new reference: the same line, 30 m to starboard, entered as local metres.
        Select(driver.find_element(By.ID, "mission-frame")).select_by_value("local")
        box = driver.find_element(By.ID, "mission-waypoints")
        box.clear()
        box.send_keys("-728.3, 685.9\n3514.3, -3556.7")
        driver.find_element(By.ID, "mission-send").click()
        result = driver.find_element(By.ID, "mission-result")
        _wait(
            "the mission accepted by the base",
            lambda: result.get_attribute("data-accepted") == "true",
        )
        mission_id = result.get_attribute("data-mission-id")

        def every_boat_accepted() -> bool:
            rows = driver.find_elements(
                By.CSS_SELECTOR, f'#acks div.ack[data-key="mission {mission_id}"] tr[data-boat]'
            )
            return len(rows) == 2 and all(r.get_attribute("data-accepted") == "true" for r in rows)

        _wait("every boat's answer: accepted", every_boat_accepted)
        # A QGroundControl .plan imported through the page (its path and its fence), with new
        # slots typed in: sent, and taken by every boat.
        plan = out.parent / "survey.plan"
        plan.write_text(json.dumps(_plan()))
        driver.find_element(By.ID, "mission-import").send_keys(str(plan))
        _wait("the plan's waypoints in the form",
              lambda: len(box.get_attribute("value").strip().splitlines()) == 2)  # fmt: skip
        driver.find_element(By.ID, "mission-use-fence").click()
        slots = driver.find_element(By.ID, "mission-slots")
        slots.send_keys("usv2, -40, 40\nusv3, 0, 0")
        driver.find_element(By.ID, "mission-send").click()
        _wait("the second mission accepted",
              lambda: result.get_attribute("data-accepted") == "true"
              and result.get_attribute("data-mission-id") != mission_id)  # fmt: skip
        mission_id = result.get_attribute("data-mission-id")
        _wait("every boat's answer to the plan: accepted", every_boat_accepted)
        out.mkdir(parents=True, exist_ok=True)
        shot = out / "base-station.png"
        driver.save_screenshot(str(shot))
        assert shot.stat().st_size > 10_000
    finally:
        driver.quit()
