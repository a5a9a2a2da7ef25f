"""One simulated boat, sans-I/O: the sea, its sensors and its flight controller (issue #3).

A :class:`SimulatedBoat` holds a :class:`~hil.plant.Plant` with its own state, a
:class:`~hil.sensors.SensorSuite` and a :class:`~hil.fc_emulator.FlightControllerEmulator`,
plus the bookkeeping around them: the latest sensor values as the flight controller's EKF
would report them, the sensor faults (``gnss_dropout``, ``nan_position``, ``telemetry_stop``)
and what the onboard side reports back (NAMED_VALUE_FLOAT, STATUSTEXT). It owns no file
descriptor and no file: bytes from the onboard side go in, the emulator's telemetry bytes and
one truth row per call come out. `usv-hil serve` (:mod:`hil.serve`) carries them over a pty, to
the truth CSV and the STATUSTEXT log, and owns simulated time; the link faults
(``link_cut``, ``corrupt_bytes``) act on the bytes there, in :class:`~hil.faults.FaultyTransport`.

One plant step [t, t + dt): :meth:`~SimulatedBoat.receive` at t (the bytes that came in while
the clock showed t; the outputs the flight controller applies from t), :meth:`~SimulatedBoat.step`,
:meth:`~SimulatedBoat.sense` at t + dt, then :meth:`~SimulatedBoat.transmit` at t + dt.
Truth is the plant's BODY-ORIGIN state (scoring at the controller's pivot point needs the
controller's model, which the simulator does not import).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from hil.faults import FaultSpec
from hil.fc_emulator import ActuatorOutputs, FlightControllerEmulator, SensorSnapshot
from hil.hilspec import HilSpec
from hil.hull import ThrustCurve, separate_forces, skid_forces
from hil.plant import Plant, PlantState
from hil.scenario import ResolvedScenario
from hil.sensors import GnssMeasurement, SensorSuite
from onboard.core.geo import LocalFrame
from onboard.core.thrusters import ThrusterConfig
from onboard.io.mavframes import StatustextAssembler

__all__ = [
    "TRACKED_VALUES",
    "TRUTH_COLUMNS",
    "SimulatedBoat",
    "Statustext",
    "forces_from_outputs",
]

# NAMED_VALUE_FLOAT names the onboard side sends that the truth records carry (latest value);
# "cpa" and "avoid" are the separation layer's (smallest predicted CPA in m, -1 without another
# boat; 0 clear, 1 avoiding, 2 blind), from which the rig scores the time spent avoiding.
TRACKED_VALUES: tuple[str, ...] = (
    "psi_d", "u_c", "xte", "u_ref", "state", "peer_rej", "fallbacks", "nbrs", "cpa", "avoid",
)  # fmt: skip

TRUTH_COLUMNS: tuple[str, ...] = (
    "t_s",
    "x_m",
    "y_m",
    "psi_rad",
    "u_mps",
    "v_mps",
    "r_rad_s",
    "current_x_mps",
    "current_y_mps",
    "T_u_n",  # applied, after the thruster model and the lag
    "T_r_nm",
    "throttle",  # what the flight controller's mixer received, [-1, 1]
    "steering",
    "left",  # motor outputs after the mixer, [-1, 1] (separate frame: both = throttle)
    "right",
    "servo1_us",
    "servo3_us",
    "override_active",
    "mode",  # Rover custom mode: 0 MANUAL, 4 HOLD
    "gcs_failsafe",
    "armed",  # the flight controller is armed (it outputs trim while disarmed)
    "fix_type",  # what GPS_RAW_INT reports now
    "telemetry_muted",
    "link_cut",
    *TRACKED_VALUES,
)

_FIX_3D = 3
_HDOP_OK = 0.8
ARM_RETRY_S = 1.0  # the bench operator tries to arm again this long after a refusal

Statustext = tuple[int, int, str]  # a whole received STATUSTEXT: (severity, src_system, text)


def forces_from_outputs(
    cfg: ThrusterConfig, out: ActuatorOutputs, curve: ThrustCurve | None = None
) -> tuple[float, float]:
    """(T_u [N], T_r [N m]) the thrusters produce for the flight controller's outputs; `curve`:
    the bench propellers' thrust curve (docs/method.md §2.6), None: the thruster model's."""
    curve = curve or ThrustCurve()
    if cfg.kind == "skid":
        return skid_forces(cfg, curve, out.left, out.right)
    return separate_forces(cfg, curve, out.left, out.steering)


class _MessageTap:
    """The latest NAMED_VALUE_FLOAT values and whole STATUSTEXTs among what the emulator received
    (its inbox), as a ground station would show them."""

    def __init__(self) -> None:
        self.values: dict[str, float] = {}
        self.counters: dict[str, int] = {}
        self._texts = StatustextAssembler(self._count)

    def _count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    def take(self, msgs: list[Any]) -> list[Statustext]:
        """Update the latest values; return completed STATUSTEXTs (severity, src_system, text)."""
        texts: list[Statustext] = []
        for msg in msgs:
            if msg.get_type() == "NAMED_VALUE_FLOAT":
                name = str(msg.name).rstrip("\x00")
                if name in TRACKED_VALUES:
                    self.values[name] = float(msg.value)
                    self._count("named_value_float")
            else:
                text = self._texts.add(msg)
                if text is not None:
                    texts.append(text)
        return texts


def _fmt(value: float) -> str:
    return f"{value:.9g}"


class SimulatedBoat:
    """One boat: plant, sensors, flight-controller emulator and their bookkeeping. No I/O."""

    def __init__(
        self,
        boat_id: str,
        index: int,
        resolved: ResolvedScenario,
        frame: LocalFrame,
        gcs_links: int = 0,
    ) -> None:
        cfg = resolved.config
        hil: HilSpec = cfg.hil
        self.boat_id = boat_id
        self.thrusters = hil.thrusters
        self.thrust_curve = cfg.plant.hull.thrust_curve
        self.frame = frame
        # The actuator lag acts on the forces after the thruster model: the plant's thrust lag.
        self.plant = Plant(
            replace(resolved.plant, thrust_lag_s=hil.thrust_lag_s), cfg.current, cfg.wind
        )
        ini = cfg.boats[boat_id].initial
        self.state = PlantState(
            ini.x_m, ini.y_m, math.radians(ini.psi_deg), ini.u_mps, ini.v_mps, ini.r_rad_s
        )
        self.sensors = SensorSuite(replace(hil.sensors, seed=hil.seed + index))
        self.emulator = FlightControllerEmulator(
            hil.emulator.emulator_config(hil.thrusters.kind, gcs_links)
        )
        self._arm_at_s = hil.emulator.arm_at_s  # next time the bench operator tries to arm
        # Every fault the scenario names for this boat; the link faults among them are for
        # whoever carries the bytes (the sensor and telemetry faults act here).
        self.faults: tuple[FaultSpec, ...] = tuple(f for f in hil.faults if f.applies_to(boat_id))
        self.telemetry_stops = [f for f in self.faults if f.kind == "telemetry_stop"]
        self.gnss_dropouts = [f for f in self.faults if f.kind == "gnss_dropout"]
        self.nan_positions: list[FaultSpec] = sorted(
            (f for f in self.faults if f.kind == "nan_position"), key=lambda f: f.at_s or 0.0
        )
        self.counters: dict[str, int] = {}
        self.tap = _MessageTap()
        # Latest sensor values, as the flight controller's EKF would report them.
        self._lat_deg = math.nan  # no fix yet: NaN goes on the wire as 0, like Rover's 0/0
        self._lon_deg = math.nan
        self._vn_mps = 0.0
        self._ve_mps = 0.0
        self._yaw_rad = 0.0
        self._yaw_rate_rad_s = 0.0
        self.fix_type = 0
        self._sats = 0
        self._h_acc_m: float | None = None
        self._in_dropout = False
        self._snapshot: SensorSnapshot | None = None
        self.outputs: ActuatorOutputs | None = None

    def _count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    # ---- per step --------------------------------------------------------------------------

    def receive(self, data: bytes, t_s: float) -> list[Statustext]:
        """Bytes from the onboard side at t; sets the outputs the flight controller applies from
        t. Returns the STATUSTEXTs these bytes completed."""
        texts: list[Statustext] = []
        if data:
            self.emulator.receive(data, t_s)
            inbox, self.emulator.inbox = self.emulator.inbox, []
            texts = self.tap.take(inbox)
        self._bench_operator(t_s)
        self.outputs = self.emulator.outputs(t_s)
        return texts

    def receive_gcs(self, data: bytes, t_s: float) -> None:
        """Bytes from a ground station on the FC's second link (`usv-hil serve --gcs`)."""
        if data:
            self.emulator.receive(data, t_s, link=1)

    def gcs_output(self) -> bytes:
        """What the FC sends on its ground-station link (its telemetry at the GCS's rates, its
        replies, and the companion's frames routed to it)."""
        return self.emulator.take_link_output(1)

    def _bench_operator(self, t_s: float) -> None:
        """The operator who arms the flight controller from `hil.emulator.arm_at_s` on, and
        again a second after each refusal (sticks off neutral) or disarm (a reboot)."""
        if self._arm_at_s is None or t_s < self._arm_at_s or self.emulator.armed:
            return
        self._arm_at_s = t_s + ARM_RETRY_S
        if self.emulator.arm(t_s) == mavlink2.MAV_RESULT_ACCEPTED:
            self._count("operator_armed")
        else:
            self._count("operator_arm_refused")

    def step(self, t_s: float, dt_s: float) -> None:
        assert self.outputs is not None
        T_u, T_r = forces_from_outputs(self.thrusters, self.outputs, self.thrust_curve)
        self.plant.step(self.state, t_s, dt_s, T_u, T_r)

    def sense(self, t_s: float, current_x_mps: float, current_y_mps: float) -> None:
        in_dropout = any(f.active(t_s) for f in self.gnss_dropouts)
        if in_dropout != self._in_dropout:
            self._in_dropout = in_dropout
            if in_dropout:
                self._no_fix()
            self._count("gnss_dropouts" if in_dropout else "gnss_dropouts_ended")
        samples = self.sensors.sample(t_s, self.state, current_x_mps, current_y_mps)
        for fix in samples.fixes:
            self._on_fix(fix, t_s)
        if samples.headings:
            self._yaw_rad = samples.headings[-1].yaw_rad
            self._snapshot = None
        if samples.gyros:
            self._yaw_rate_rad_s = samples.gyros[-1].yaw_rate_rad_s
            self._snapshot = None

    def _no_fix(self) -> None:
        # Position and velocity stay as they were: no update, only the quality says so.
        self.fix_type, self._sats, self._h_acc_m = 0, 0, None
        self._snapshot = None

    def _on_fix(self, fix: GnssMeasurement, t_s: float) -> None:
        if self._in_dropout or not fix.fix_ok:
            self._count("gnss_fixes_withheld")
            self._no_fix()
            return
        lat, lon = self.frame.to_geodetic(fix.north_m, fix.east_m)
        while self.nan_positions and t_s >= (self.nan_positions[0].at_s or 0.0):
            self.nan_positions.pop(0)
            lat = lon = math.nan
            self._count("nan_positions")
        self._lat_deg, self._lon_deg = lat, lon
        self._vn_mps, self._ve_mps = fix.vn_mps, fix.ve_mps
        self.fix_type, self._sats, self._h_acc_m = _FIX_3D, fix.sats, fix.eph_m
        self._snapshot = None

    def snapshot(self) -> SensorSnapshot:
        if self._snapshot is None:
            fix = self.fix_type >= _FIX_3D
            self._snapshot = SensorSnapshot(
                lat_deg=self._lat_deg,
                lon_deg=self._lon_deg,
                vn_mps=self._vn_mps,
                ve_mps=self._ve_mps,
                yaw_rad=self._yaw_rad,
                yawspeed_rad_s=self._yaw_rate_rad_s,
                fix_type=self.fix_type,
                satellites=self._sats,
                hdop=_HDOP_OK if fix else None,
                h_acc_m=self._h_acc_m if fix else None,
            )
        return self._snapshot

    def transmit(self, t_s: float) -> bytes:
        """The flight controller's telemetry for t (nothing during a telemetry_stop)."""
        self.emulator.muted = any(f.active(t_s) for f in self.telemetry_stops)
        return self.emulator.tick(t_s, self.snapshot())

    def truth_row(
        self, t_s: float, current_x_mps: float, current_y_mps: float, link_cut: bool
    ) -> str:
        """One line of the truth records (:data:`TRUTH_COLUMNS`, no newline): the state at t
        and the outputs the flight controller applies from t. `link_cut`: whether the link
        carrying this boat's bytes is cut at t (the carrier knows, the boat does not)."""
        s, o = self.state, self.outputs
        assert o is not None
        values = self.tap.values
        row = [
            f"{t_s:.6f}",
            *(_fmt(v) for v in (s.x_m, s.y_m, s.psi_rad, s.u_mps, s.v_mps, s.r_rad_s)),
            _fmt(current_x_mps),
            _fmt(current_y_mps),
            _fmt(s.T_u_n),
            _fmt(s.T_r_nm),
            *(_fmt(v) for v in (o.throttle, o.steering, o.left, o.right)),
            str(o.servo_us[0]),
            str(o.servo_us[2]),
            str(int(o.override_active)),
            str(o.mode),
            str(int(o.gcs_failsafe)),
            str(int(o.armed)),
            str(self.fix_type),
            str(int(self.emulator.muted)),
            str(int(link_cut)),
            *(_fmt(values.get(name, math.nan)) for name in TRACKED_VALUES),
        ]
        return ",".join(row)

    def report(self) -> dict[str, Any]:
        """The boat's own counters for serve.json: sensor faults, what it heard, the emulator."""
        return {
            "telemetry_muted_bytes": self.emulator.counters.get("tx_muted_bytes", 0),
            "serve": dict(self.counters),
            "tap": dict(self.tap.counters),
            "emulator": dict(self.emulator.counters),
        }
