"""A boat's pure tick in closed loop with the plant, in memory: perfect telemetry at 20 Hz."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from hil.plant import CurrentConfig, Plant, PlantState
from hil.scenario import plant_params_from_vessel
from onboard.app.config import load_ship, tick_setup
from onboard.core.operator import OperatorCommand
from onboard.core.plan import PlanUpdate
from onboard.core.telemetry import ROVER_MODE_MANUAL, Attitude, GlobalPosition, GpsRaw
from onboard.core.thrusters import normalised_to_forces
from onboard.core.tick import OnboardCore, TickInput, TickResult

ROOT = Path(__file__).resolve().parents[1]
DT_S = 0.05
SINGLE_BOAT = ROOT / "config" / "single-boat.yaml"


class Boat:
    """single-boat.yaml's autopilot on its own vessel model, perfect telemetry at 20 Hz (a fix
    every fourth tick), in a 0.2 m/s cross current."""

    def __init__(self, ship_file: Path = SINGLE_BOAT) -> None:
        ship = load_ship(ship_file)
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

    def step(
        self, commands: tuple[OperatorCommand, ...] = (), plans: tuple[PlanUpdate, ...] = ()
    ) -> TickResult:
        inp = TickInput(
            self.t, self.t, True, self.telemetry(), True, ROVER_MODE_MANUAL,  # type: ignore[arg-type]
            fc_armed=True, operator_commands=commands, plan_updates=plans,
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
