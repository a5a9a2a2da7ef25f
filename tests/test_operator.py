"""Operator commands from a ground station, through the pure tick in closed loop with a plant:
speed change, pause and continue, return along the path, and what is refused."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hil.plant import CurrentConfig, Plant, PlantState
from hil.scenario import plant_params_from_vessel
from onboard.app.config import load_ship, tick_setup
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
from onboard.core.telemetry import ROVER_MODE_MANUAL, Attitude, GlobalPosition, GpsRaw
from onboard.core.thrusters import normalised_to_forces
from onboard.core.tick import OnboardCore, TickInput, TickResult

ROOT = Path(__file__).resolve().parents[1]
DT_S = 0.05
GCS = (254, 190)


def _cmd(t_s: float, command: int, *params: float) -> OperatorCommand:
    p = (*params, *(0.0,) * (7 - len(params)))
    return OperatorCommand(t_s, *GCS, command, p)  # type: ignore[arg-type]


class Boat:
    """single-boat.yaml's autopilot on its own vessel model, perfect telemetry at 20 Hz (a fix
    every fourth tick), in a 0.2 m/s cross current."""

    def __init__(self) -> None:
        ship = load_ship(ROOT / "config" / "single-boat.yaml")
        self.core = OnboardCore(tick_setup(ship))
        self.plant = Plant(
            plant_params_from_vessel(ship.vessel, 0.15), CurrentConfig(0.2, direction_deg=0.0)
        )
        # On the path's start, heading along it (east), at the mission speed.
        self.state = PlantState(0.0, -200.0, math.pi / 2, 1.5, 0.0, 0.0)
        self.thrusters = ship.config.thrusters
        self.forces = (0.0, 0.0)
        self.t = 0.0
        self.k = 0
        self.log: list[tuple[float, float, float, float, str]] = []  # t, x, y, speed, mode

    def telemetry(self) -> list[tuple[float | None, object]]:
        s, t = self.state, self.t
        vx, vy = self.plant.current.velocity(t)
        vn = s.u_mps * math.cos(s.psi_rad) - s.v_mps * math.sin(s.psi_rad) + vx
        ve = s.u_mps * math.sin(s.psi_rad) + s.v_mps * math.cos(s.psi_rad) + vy
        lat, lon = self.core.setup.frame.to_geodetic(s.x_m, s.y_m)
        ms = round(t * 1000.0)
        msgs: list[tuple[float | None, object]] = [
            (t, Attitude(t, ms, 0.0, 0.0, math.atan2(math.sin(s.psi_rad), math.cos(s.psi_rad)),
                         s.r_rad_s)),
            (t, GlobalPosition(t, ms, lat, lon, 0.0, vn, ve, 0.0, None)),
        ]  # fmt: skip
        if self.k % 4 == 0:
            cog = math.atan2(ve, vn) % (2 * math.pi)
            msgs.append((None, GpsRaw(t, ms * 1000, 3, 12, 0.8, 0.5, math.hypot(vn, ve), cog,
                                      lat, lon)))  # fmt: skip
        return msgs

    def step(self, commands: tuple[OperatorCommand, ...] = ()) -> TickResult:
        inp = TickInput(
            self.t, self.t, True, self.telemetry(), True, ROVER_MODE_MANUAL,  # type: ignore[arg-type]
            fc_armed=True, operator_commands=commands,
        )  # fmt: skip
        r = self.core.tick(inp)
        if r.command is not None:
            self.forces = normalised_to_forces(self.thrusters, *r.command)
        for _ in range(5):
            self.plant.step(self.state, self.t, DT_S / 5, *self.forces)
            self.t += DT_S / 5
        self.k += 1
        self.t = self.k * DT_S
        s = self.state
        self.log.append((self.t, s.x_m, s.y_m, s.u_mps, self.core.supervisor.mode.value))
        return r

    def run(self, until_s: float) -> list[TickResult]:
        return [self.step() for _ in range(round((until_s - self.t) / DT_S))]

    def track(self, t0_s: float, t1_s: float) -> np.ndarray:
        return np.array([(x, y, u) for t, x, y, u, _ in self.log if t0_s <= t <= t1_s])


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
