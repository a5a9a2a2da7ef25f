"""The flight controller's clock on the loop's: a stall must not shift every later message.

Found in the five-boat rig: usv3 SIGSTOPped for 10 s between reading its clock and polling the
link. The messages sent meanwhile were read "at" the stale tick time, the all-time-minimum
offset dropped by 10 s, and every later sample was stamped 10 s old: the estimator rejected
them all as late (heading_late 5196, gnss_late 649) and the boat sat in gnss-lost for the
remaining 120 s of the run.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, cast

import numpy as np
import pytest

from onboard.app.config import load_ship
from onboard.app.loop import Onboard
from onboard.io.fc_session import FcTimeMap
from onboard.io.mavlink_link import Attitude, FlightControllerLink

ROOT = Path(__file__).resolve().parents[1]
PERIOD_S = 0.05


class FakeLink:
    """Only what the loop's gather step reads: the polled messages, the FC's liveness, and no
    operator command or mission."""

    def __init__(self) -> None:
        self.inbox: list[Any] = []
        self.last_fc_heartbeat = None
        self.time_map = FcTimeMap()

    def poll(self, now_s: float) -> list[Any]:
        msgs, self.inbox = self.inbox, []
        return msgs

    def fc_alive(self, now_s: float) -> bool:
        return True

    def take_operator_commands(self) -> list[Any]:
        return []

    def take_plan_updates(self) -> list[Any]:
        return []


def _attitude(t_boot_s: float) -> Attitude:
    return Attitude(0.0, round(t_boot_s * 1000.0), 0.0, 0.0, 0.3, 0.0)


def _heading_late_after_a_stall(stall_s: float, with_loop_clock: bool) -> tuple[int, int]:
    """(samples rejected as late in the 2 s after the stall, in the 2 s after 8 s more)."""
    link = FakeLink()
    now = [0.0]
    onboard = Onboard(
        load_ship(ROOT / "config" / "single-boat.yaml"),
        cast(FlightControllerLink, link),
        lambda: now[0],
        loop_time_s=(lambda: now[0]) if with_loop_clock else None,
    )

    def tick(t_s: float) -> None:
        now[0] = t_s
        link.inbox = [_attitude(t_s)]
        onboard.core.tick(onboard.gather(t_s))

    for k in range(100):
        tick(k * PERIOD_S)
    # The tick read its clock at 5.0 s; the process was then stopped before polling.
    resumed_s = 5.0 + stall_s
    now[0] = resumed_s
    link.inbox = [_attitude(t) for t in np.arange(5.0, resumed_s, 0.025)]
    onboard.core.tick(onboard.gather(5.0))
    late = [onboard.estimator.counters().heading_late]
    for k in range(1, 201):
        tick(resumed_s + k * PERIOD_S)
        if k in (40, 160):
            late.append(onboard.estimator.counters().heading_late)
    late.append(onboard.estimator.counters().heading_late)
    return late[1] - late[0], late[3] - late[2]


@pytest.mark.parametrize("stall_s", [0.5, 3.0, 10.0])
def test_a_stall_between_clock_and_poll_does_not_shift_later_messages(stall_s: float) -> None:
    assert _heading_late_after_a_stall(stall_s, with_loop_clock=True) == (0, 0)


def test_the_time_map_forgets_a_too_early_receive_time() -> None:
    """Without the fresh clock reading (the tick's time stands in) a 3 s stall still shifts
    the map by 3 s, but only for its window: afterwards every sample is accepted again."""
    first, later = _heading_late_after_a_stall(3.0, with_loop_clock=False)
    assert first > 0  # what the stall does to an uncorrected receive time
    assert later == 0
