"""The failsafe state machine and the rig clock."""

from __future__ import annotations

import threading
from pathlib import Path

from onboard.core.supervisor import FailsafeConfig, Health, Mode, Supervisor
from onboard.io.clock import SharedClock, SharedClockWriter

OK = Health(True, True, True, True)


def test_engages_when_everything_is_up_and_says_why_not_before() -> None:
    s = Supervisor(FailsafeConfig())
    # Start-up is not a failsafe: the boat waits, and says what for.
    assert (
        s.update(0.0, Health(False, False, False, True, "no flight-controller heartbeat")) is None
    )
    assert s.mode is Mode.STARTING and "heartbeat" in s.waiting_for and not s.engaged
    assert s.update(0.5, Health(True, False, False, True, "no fix yet")) is None
    assert s.waiting_for == "no fix yet"
    tr = s.update(0.6, OK)  # the first all-clear engages at once
    assert tr is not None and tr.new is Mode.ACTIVE and s.engaged
    tr = s.update(1.0, Health(True, False, True, True, "stale fix"))
    assert tr is not None and tr.new is Mode.GNSS_LOST
    assert s.update(1.5, OK) is None  # recovery needs the cause clear for recovery_s
    tr = s.update(2.6, OK)
    assert tr is not None and tr.new is Mode.ACTIVE


def test_priority_names_the_root_cause() -> None:
    s = Supervisor(FailsafeConfig())
    s.update(0.0, OK)
    tr = s.update(1.0, Health(False, False, False, False, "no telemetry"))
    assert tr is not None and tr.new is Mode.LINK_LOST
    s2 = Supervisor(FailsafeConfig())
    s2.update(0.0, OK)
    assert s2.update(1.0, Health(True, True, True, False)).new is Mode.OVERRUN  # type: ignore[union-attr]


def test_flicker_does_not_re_engage_early() -> None:
    s = Supervisor(FailsafeConfig(recovery_s=1.0))
    s.update(0.0, OK)
    s.update(1.0, Health(True, False, True, True, "stale fix"))
    for t in (1.5, 1.9):
        assert s.update(t, OK) is None
    s.update(2.0, Health(True, False, True, True, "stale fix"))  # back again: timer restarts
    assert s.update(2.8, OK) is None
    assert s.update(3.1, OK) is None
    tr = s.update(3.81, OK)
    assert tr is not None and tr.new is Mode.ACTIVE and "recovered from gnss-lost" in tr.reason


def test_complete_and_stop_are_final() -> None:
    s = Supervisor(FailsafeConfig())
    s.update(0.0, OK)
    assert s.complete(10.0) is not None and not s.engaged
    assert s.update(11.0, OK) is None and s.mode is Mode.PATH_COMPLETE
    assert s.stop(12.0, "bye") is not None and s.mode is Mode.STOPPING


def test_shared_clock_round_trip_and_finish(tmp_path: Path) -> None:
    path = tmp_path / "clock"
    writer = SharedClockWriter(path, speed_factor=10.0)
    reader = SharedClock(path)
    writer.publish(12.5)
    assert reader.now_s() == 12.5 and reader.fleet_time_s() == 12.5
    assert reader.speed_factor() == 10.0

    def advance() -> None:
        for i in range(1, 200):
            writer.publish(12.5 + 0.01 * i)
        writer.finish()

    t = threading.Thread(target=advance)
    t.start()
    assert reader.sleep_until(13.0)  # reached while the writer advances
    t.join(10.0)
    assert reader.finished()
    assert not reader.sleep_until(100.0)  # finished: returns instead of waiting forever
    reader.close()
    writer.close()
