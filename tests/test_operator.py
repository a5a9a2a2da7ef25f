"""Operator commands from a ground station, through the pure tick in closed loop with a plant:
speed change, pause and continue, return along the path, and what is refused."""

from __future__ import annotations

import math

import numpy as np
import pytest
from closed_loop import Boat

from onboard.core.operator import (
    MAV_CMD_DO_CHANGE_SPEED,
    MAV_CMD_DO_PAUSE_CONTINUE,
    MAV_CMD_MISSION_START,
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_UNSUPPORTED,
    CommandAck,
    OperatorCommand,
)
from onboard.core.supervisor import Mode
from onboard.core.tick import TickResult

GCS = (254, 190)


def _cmd(t_s: float, command: int, *params: float) -> OperatorCommand:
    p = (*params, *(0.0,) * (7 - len(params)))
    return OperatorCommand(t_s, *GCS, command, p)  # type: ignore[arg-type]


def _acks(r: TickResult) -> list[CommandAck]:
    return list(r.command_acks)


def test_speed_change_is_acknowledged_and_held() -> None:
    boat = Boat()
    boat.run(30.0)
    r = boat.step((_cmd(boat.t, MAV_CMD_DO_CHANGE_SPEED, 1, 2.5),))
    assert _acks(r) == [CommandAck(MAV_CMD_DO_CHANGE_SPEED, MAV_RESULT_ACCEPTED, *GCS)]
    assert "USV speed set to 2.50 m/s" in [text for _, text in r.statustexts]
    assert boat.core.last_control is not None
    assert boat.core.last_control.u_mission_mps == 2.5  # the reference changes at once
    boat.run(90.0)
    assert np.mean(boat.track(70.0, 90.0)[:, 2]) == pytest.approx(2.5, abs=0.05)


@pytest.mark.parametrize(
    ("params", "result"),
    [((1, 0.0), MAV_RESULT_DENIED), ((1, 31.0), MAV_RESULT_DENIED), ((2, 1.0), MAV_RESULT_DENIED),
     ((1, math.nan), MAV_RESULT_DENIED), ((1, -1.0), MAV_RESULT_ACCEPTED)],
)  # fmt: skip
def test_bad_speeds_are_refused_and_the_speed_kept(
    params: tuple[float, float], result: int
) -> None:
    boat = Boat()
    boat.run(2.0)
    r = boat.step((_cmd(boat.t, MAV_CMD_DO_CHANGE_SPEED, *params),))
    assert [a.result for a in _acks(r)] == [result]
    assert boat.core.last_control is not None and boat.core.last_control.u_mission_mps == 1.5


def test_unknown_and_unavailable_commands_are_answered() -> None:
    boat = Boat()
    boat.run(1.0)
    r = boat.step((_cmd(boat.t, 31010), _cmd(boat.t, MAV_CMD_MISSION_START)))
    assert [a.result for a in _acks(r)] == [MAV_RESULT_UNSUPPORTED, MAV_RESULT_DENIED]
    assert all(a.target_system == 254 and a.target_component == 190 for a in _acks(r))
    assert not r.mission_reload  # the path is the ship file's: nothing to reload


def test_pause_keeps_station_in_a_current_and_continue_resumes() -> None:
    boat = Boat()
    boat.run(60.0)
    r = boat.step((_cmd(boat.t, MAV_CMD_DO_PAUSE_CONTINUE, 0),))
    assert [a.result for a in _acks(r)] == [MAV_RESULT_ACCEPTED]
    assert r.heartbeat_state[0] & 256 or boat.core.heartbeat_state()[0] & 256
    boat.run(150.0)
    held = boat.track(90.0, 150.0)  # after it came to rest: 60 s of keeping station
    stop_x, stop_y = boat.track(70.0, 90.0)[:, :2].mean(axis=0)
    spread = np.hypot(held[:, 0] - stop_x, held[:, 1] - stop_y)
    assert spread.max() <= 5.0, spread.max()
    r = boat.step((_cmd(boat.t, MAV_CMD_DO_PAUSE_CONTINUE, 1),))
    assert "USV continuing on the path" in [text for _, text in r.statustexts]
    boat.run(220.0)
    after = boat.track(200.0, 220.0)
    assert np.mean(after[:, 2]) == pytest.approx(1.5, abs=0.1)
    assert np.abs(after[:, 0]).max() < 1.0  # back on the path (x = 0)


def test_a_drifting_boat_without_pause_is_carried_off() -> None:
    """The same current with the thrusters neutral instead of keeping station: the boat drifts
    well past 5 m in 60 s (what the pause must prevent)."""
    boat = Boat()
    boat.run(60.0)
    boat.core.supervisor.stop(boat.t, "test: neutral")
    boat.run(150.0)
    held = boat.track(90.0, 150.0)
    assert np.hypot(*(held[-1, :2] - held[0, :2])) > 5.0


def test_return_goes_back_along_the_path_to_its_start() -> None:
    boat = Boat()
    boat.run(80.0)
    y_turn = boat.state.y_m
    r = boat.step((_cmd(boat.t, MAV_CMD_NAV_RETURN_TO_LAUNCH),))
    assert [a.result for a in _acks(r)] == [MAV_RESULT_ACCEPTED]
    assert y_turn > -100.0
    boat.run(400.0)
    assert boat.core.supervisor.mode is Mode.PATH_COMPLETE
    done = next(row for row in boat.log if row[4] == Mode.PATH_COMPLETE.value)
    assert math.hypot(done[1], done[2] + 200.0) < 15.0  # it ended at the path's start
    back = boat.track(130.0, done[0])
    assert len(back) > 100 and np.abs(back[:, 0]).max() < 2.0  # along the path, not across
