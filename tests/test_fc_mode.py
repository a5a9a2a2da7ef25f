"""Flight-controller modes: HOLD after a failsafe is taken back, HOLD by an operator is not."""

from __future__ import annotations

from pathlib import Path
from typing import Any, cast

from onboard.app.config import load_ship
from onboard.app.loop import Onboard
from onboard.core.supervisor import Mode
from onboard.io.mavlink_link import (
    ROVER_MODE_HOLD,
    ROVER_MODE_MANUAL,
    FlightControllerLink,
    Heartbeat,
    StatusText,
)

ROOT = Path(__file__).resolve().parents[1]


class FakeLink:
    """Only what the mode logic touches: the FC heartbeat and what we send back."""

    def __init__(self) -> None:
        self.last_fc_heartbeat: Heartbeat | None = None
        self.set_mode_requests: list[int] = []
        self.texts: list[str] = []
        self.inbox: list[Any] = []

    def heartbeat(self, mode: int) -> None:
        self.last_fc_heartbeat = Heartbeat(0.0, 1, 1, 10, 3, 129, mode, 4)

    def send_set_mode(self, mode: int) -> None:
        self.set_mode_requests.append(mode)

    def send_statustext(self, severity: int, text: str) -> None:
        self.texts.append(text)

    def poll(self, now_s: float) -> list[Any]:
        msgs, self.inbox = self.inbox, []
        return msgs


def _onboard() -> tuple[Onboard, FakeLink]:
    ship = load_ship(ROOT / "config" / "single-boat.yaml")
    link = FakeLink()
    return Onboard(ship, cast(FlightControllerLink, link), lambda: 0.0), link


def test_hold_found_at_start_is_a_failsafe_and_manual_is_requested() -> None:
    onboard, link = _onboard()
    link.heartbeat(ROVER_MODE_HOLD)  # e.g. we were killed and restarted: Rover went to HOLD
    why = onboard._fc_mode_problem(10.0)
    assert why is not None and "waiting for MANUAL" in why
    assert link.set_mode_requests == [ROVER_MODE_MANUAL]
    onboard._fc_mode_problem(11.0)  # not again within the request interval
    assert link.set_mode_requests == [ROVER_MODE_MANUAL]
    onboard._fc_mode_problem(12.5)
    assert link.set_mode_requests == [ROVER_MODE_MANUAL] * 2
    link.heartbeat(ROVER_MODE_MANUAL)
    assert onboard._fc_mode_problem(13.0) is None


def test_hold_chosen_by_an_operator_while_engaged_is_respected() -> None:
    onboard, link = _onboard()
    onboard.supervisor.mode = Mode.ACTIVE
    link.heartbeat(ROVER_MODE_HOLD)
    why = onboard._fc_mode_problem(10.0)
    assert why is not None and "operator has control" in why
    assert link.set_mode_requests == []
    onboard.supervisor.mode = Mode.LINK_LOST
    onboard._fc_mode_problem(20.0)
    assert link.set_mode_requests == []  # still the operator's, until MANUAL is back
    link.heartbeat(ROVER_MODE_MANUAL)
    assert onboard._fc_mode_problem(21.0) is None


def test_hold_right_after_the_fcs_own_failsafe_report_is_taken_back() -> None:
    onboard, link = _onboard()
    onboard.supervisor.mode = Mode.ACTIVE
    link.inbox.append(StatusText(10.0, 4, "GCS Failsafe"))
    onboard._ingest(10.0)
    link.heartbeat(ROVER_MODE_HOLD)
    why = onboard._fc_mode_problem(10.5)
    assert why is not None and "waiting for MANUAL" in why
    assert link.set_mode_requests == [ROVER_MODE_MANUAL]
