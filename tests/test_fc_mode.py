"""Flight-controller modes, in memory through the pure tick: HOLD after a failsafe is taken back,
HOLD by an operator is not."""

from __future__ import annotations

from pathlib import Path

from onboard.app.config import load_ship, tick_setup
from onboard.core.supervisor import Mode
from onboard.core.telemetry import ROVER_MODE_HOLD, ROVER_MODE_MANUAL, StatusText, Telemetry
from onboard.core.tick import OnboardCore, TickInput, TickResult

ROOT = Path(__file__).resolve().parents[1]


def _core() -> OnboardCore:
    return OnboardCore(tick_setup(load_ship(ROOT / "config" / "single-boat.yaml")))


def _tick(
    core: OnboardCore, t_s: float, fc_mode: int, extra: tuple[Telemetry, ...] = ()
) -> TickResult:
    """A tick on which the FC is alive and something arrived from it."""
    telemetry = [(None, m) for m in (*extra, StatusText(t_s, 6, "telemetry"))]
    return core.tick(TickInput(t_s, t_s, True, telemetry, fc_alive=True, fc_mode=fc_mode))


def _texts(r: TickResult) -> list[str]:
    return [text for _, text in r.statustexts]


def test_hold_found_at_start_is_a_failsafe_and_manual_is_requested() -> None:
    core = _core()
    # e.g. we were killed and restarted: Rover went to HOLD
    r = _tick(core, 10.0, ROVER_MODE_HOLD)
    assert r.mode_request == ROVER_MODE_MANUAL
    assert "USV FC in HOLD: requesting MANUAL" in _texts(r)
    assert "waiting for MANUAL" in core.supervisor.waiting_for
    assert _tick(core, 11.0, ROVER_MODE_HOLD).mode_request is None  # not within the interval
    assert _tick(core, 12.5, ROVER_MODE_HOLD).mode_request == ROVER_MODE_MANUAL
    r = _tick(core, 13.0, ROVER_MODE_MANUAL)
    assert r.mode_request is None
    assert "MANUAL" not in core.supervisor.waiting_for  # now waiting for a fix, not the FC


def test_hold_chosen_by_an_operator_while_engaged_is_respected() -> None:
    core = _core()
    core.supervisor.mode = Mode.ACTIVE
    r = _tick(core, 10.0, ROVER_MODE_HOLD)
    assert r.mode_request is None
    assert "USV FC left MANUAL: operator has control" in _texts(r)
    assert core.supervisor.mode is Mode.LINK_LOST
    assert "operator has control" in core.supervisor.reason
    assert r.command == (0.0, 0.0)  # neutral while the operator has it
    r = _tick(core, 20.0, ROVER_MODE_HOLD)
    assert r.mode_request is None  # still the operator's, until MANUAL is back
    _tick(core, 21.0, ROVER_MODE_MANUAL)
    r = _tick(core, 25.0, ROVER_MODE_HOLD)
    assert r.mode_request == ROVER_MODE_MANUAL  # MANUAL came back: a later HOLD is a failsafe's


def test_hold_right_after_the_fcs_own_failsafe_report_is_taken_back() -> None:
    core = _core()
    core.supervisor.mode = Mode.ACTIVE
    _tick(core, 10.0, ROVER_MODE_MANUAL, (StatusText(10.0, 4, "GCS Failsafe"),))
    r = _tick(core, 10.5, ROVER_MODE_HOLD)
    assert "USV FC left MANUAL: operator has control" not in _texts(r)
    assert r.mode_request == ROVER_MODE_MANUAL
    assert "waiting for MANUAL" in core.supervisor.reason
