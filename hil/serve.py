"""`usv-hil serve`: the hardware-in-the-loop emulator process (issue #3, DESIGN 3 and 5).

It stands in for N boats, the sea and each boat's ArduPilot Rover. Per boat: a pty whose slave
is linked at ``link_dir/<boat>.pty`` (the onboard process opens it as its flight controller), a
:class:`~hil.fc_emulator.FlightControllerEmulator`, a :class:`~hil.plant.Plant` with its own
state, and a :class:`~hil.sensors.SensorSuite`. Simulated time is owned here: the main loop
steps every plant at ``plant_rate_hz`` and publishes the time in the shared clock file at every
step; it runs at ``speed_factor`` x wall time and keeps running through every fault (telemetry
stop, link cut, a dead onboard process). An onboard process gets nothing else from here.

One plant step [t, t + dt), for each boat:

1. bytes that came in while the clock showed t go to the emulator (through the link faults),
2. its actuator outputs become forces (thruster model), the plant integrates them (thrust lag),
3. the sensors sample the new state,
4. at the wall deadline of t + dt, the emulator's telemetry for t + dt goes out (one frame per
   write, never blocking: frames are dropped when backlogged), then the clock shows t + dt.

Records, in ``out_dir``: ``truth_<boat>.csv`` at the control rate (:data:`TRUTH_COLUMNS`; the
row at t holds the state at t and the outputs the flight controller applies from t),
``statustext_<boat>.log`` (every STATUSTEXT received: ``t_s<TAB>severity<TAB>src_system<TAB>
text``, after a header line), and ``serve.json`` (counters and the achieved speed factor).
Truth is the plant's BODY-ORIGIN state (scoring at the controller's pivot point needs the
controller's model, which the simulator does not import).
"""

from __future__ import annotations

import contextlib
import json
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import IO, Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from hil.faults import FaultSpec, FaultyTransport
from hil.fc_emulator import ActuatorOutputs, FlightControllerEmulator, SensorSnapshot
from hil.hilspec import HilSpec
from hil.plant import Plant, PlantState
from hil.scenario import ResolvedScenario
from hil.sensors import GnssMeasurement, SensorSuite
from hil.transport import PtyTransport
from onboard.core.geo import LocalFrame
from onboard.core.thrusters import ThrusterConfig, normalised_to_forces
from onboard.io.clock import AckFollower, SharedClockWriter, ack_path_for

__all__ = [
    "TRACKED_VALUES",
    "TRUTH_COLUMNS",
    "ServeResult",
    "forces_from_outputs",
    "serve",
    "with_speed",
]

# NAMED_VALUE_FLOAT names the onboard side sends that the truth records carry (latest value).
TRACKED_VALUES: tuple[str, ...] = (
    "psi_d", "u_c", "xte", "u_ref", "state", "peer_rej", "fallbacks", "nbrs",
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
    "fix_type",  # what GPS_RAW_INT reports now
    "telemetry_muted",
    "link_cut",
    *TRACKED_VALUES,
)

_STATUSTEXT_CHUNK = 50
_MAX_STATUSTEXT_CHUNKS = 8
_FIX_3D = 3
_HDOP_OK = 0.8
_LINGER_WALL_S = 0.1


@dataclass(frozen=True)
class ServeResult:
    sim_time_s: float
    wall_time_s: float
    achieved_speed_factor: float  # sim_time_s / wall_time_s
    max_lag_wall_s: float  # furthest the loop fell behind its wall deadline
    late_steps: int  # plant steps that ended more than one step period after their deadline
    stopped_early: bool  # `stop` was set before the scenario's duration
    boats: dict[str, dict[str, Any]]  # per boat counters, as in serve.json


# --------------------------------------------------------------------------- helpers


def _split_frames(data: bytes) -> list[bytes]:
    """The emulator's own output split into MAVLink frames (so backlog drops are whole frames).

    Only our own well-formed frames come through here; anything unexpected stays one chunk.
    """
    frames: list[bytes] = []
    i, n = 0, len(data)
    while i < n:
        start = data[i]
        if start == 0xFD and i + 3 <= n:
            signed = data[i + 2] & mavlink2.MAVLINK_IFLAG_SIGNED
            total = 12 + data[i + 1] + (13 if signed else 0)
        elif start == 0xFE and i + 2 <= n:
            total = 8 + data[i + 1]
        else:
            total = n - i
        frames.append(data[i : i + total])
        i += total
    return frames


def forces_from_outputs(cfg: ThrusterConfig, out: ActuatorOutputs) -> tuple[float, float]:
    """(T_u [N], T_r [N m]) the thrusters produce for the flight controller's outputs."""
    if cfg.kind == "skid":
        # From the motor outputs: t = (l + r)/2, s = (l - r)/2 has |t| + |s| <= 1, so the
        # thruster model's own mixer gives back exactly these left/right sticks.
        return normalised_to_forces(cfg, 0.5 * (out.left + out.right), 0.5 * (out.left - out.right))
    return normalised_to_forces(cfg, out.left, out.steering)


class _MessageTap:
    """The latest NAMED_VALUE_FLOAT values and whole STATUSTEXTs among what the emulator received
    (its inbox), as a ground station would show them."""

    def __init__(self) -> None:
        self.values: dict[str, float] = {}
        self.counters: dict[str, int] = {}
        self._chunks: dict[tuple[int, int, int], list[str]] = {}

    def _count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    def take(self, msgs: list[Any]) -> list[tuple[int, int, str]]:
        """Update the latest values; return completed STATUSTEXTs (severity, src_system, text)."""
        texts: list[tuple[int, int, str]] = []
        for msg in msgs:
            if msg.get_type() == "NAMED_VALUE_FLOAT":
                name = str(msg.name).rstrip("\x00")
                if name in TRACKED_VALUES:
                    self.values[name] = float(msg.value)
                    self._count("named_value_float")
            else:
                text = self._statustext(msg)
                if text is not None:
                    texts.append(text)
        return texts

    def _statustext(self, msg: Any) -> tuple[int, int, str] | None:
        text = str(msg.text).rstrip("\x00")
        severity, src = int(msg.severity), int(msg.get_srcSystem())
        text_id = int(getattr(msg, "id", 0) or 0)
        self._count("statustext_chunks")
        if text_id == 0:
            return severity, src, text
        # MAVLink 2 chunking: pieces share an id; a piece shorter than 50 bytes ends the text.
        key = (src, int(msg.get_srcComponent()), text_id)
        parts = self._chunks.setdefault(key, [])
        if int(getattr(msg, "chunk_seq", 0) or 0) != len(parts):
            self._count("statustext_chunks_lost")
        parts.append(text)
        if len(text) < _STATUSTEXT_CHUNK or len(parts) >= _MAX_STATUSTEXT_CHUNKS:
            del self._chunks[key]
            return severity, src, "".join(parts)
        if len(self._chunks) > 16:  # senders that never finish their texts
            self._chunks.pop(next(iter(self._chunks)))
        return None


def _fmt(value: float) -> str:
    return f"{value:.9g}"


# --------------------------------------------------------------------------- one boat


class _Boat:
    """Everything of one simulated boat: link, emulator, plant, sensors, records."""

    def __init__(
        self,
        boat_id: str,
        index: int,
        resolved: ResolvedScenario,
        link_dir: Path,
        out_dir: Path,
        frame: LocalFrame,
    ) -> None:
        cfg = resolved.config
        hil: HilSpec = cfg.hil
        self.boat_id = boat_id
        self.thrusters = hil.thrusters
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
        self.emulator = FlightControllerEmulator(hil.emulator.emulator_config(hil.thrusters.kind))
        faults = [f for f in hil.faults if f.applies_to(boat_id)]
        self.telemetry_stops = [f for f in faults if f.kind == "telemetry_stop"]
        self.gnss_dropouts = [f for f in faults if f.kind == "gnss_dropout"]
        self.nan_positions: list[FaultSpec] = sorted(
            (f for f in faults if f.kind == "nan_position"), key=lambda f: f.at_s or 0.0
        )
        self.counters: dict[str, int] = {}
        self.link_path = link_dir / f"{boat_id}.pty"
        self.pty = PtyTransport(self.link_path)
        try:
            rng = np.random.default_rng([hil.seed, index, 0xFA17])
            self.link = FaultyTransport(self.pty, faults, rng)
            self.tap = _MessageTap()
            self.truth: IO[str] = open(  # noqa: SIM115
                out_dir / f"truth_{boat_id}.csv", "w", encoding="utf-8"
            )
            self.truth.write(",".join(TRUTH_COLUMNS) + "\n")
            self.statustext: IO[str] = open(  # noqa: SIM115
                out_dir / f"statustext_{boat_id}.log", "w", encoding="utf-8"
            )
            self.statustext.write("t_s\tseverity\tsrc_system\ttext\n")
        except BaseException:
            self.pty.close()
            raise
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

    def receive(self, t_s: float) -> None:
        self.link.advance(t_s)
        data = self.link.read()
        if data:
            self.emulator.receive(data, t_s)
            inbox, self.emulator.inbox = self.emulator.inbox, []
            for severity, src, text in self.tap.take(inbox):
                clean = text.replace("\t", " ").replace("\n", " ").replace("\r", " ")
                self.statustext.write(f"{t_s:.3f}\t{severity}\t{src}\t{clean}\n")
        self.outputs = self.emulator.outputs(t_s)

    def step(self, t_s: float, dt_s: float) -> None:
        assert self.outputs is not None
        T_u, T_r = forces_from_outputs(self.thrusters, self.outputs)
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

    def transmit(self, t_s: float) -> None:
        self.emulator.muted = any(f.active(t_s) for f in self.telemetry_stops)
        data = self.emulator.tick(t_s, self.snapshot())
        for frame in _split_frames(data):
            if not self.link.write(frame):
                self._count("tx_dropped_frames")
        if not self.link.cut:
            self.pty.flush()  # keep the backlog moving even on steps with nothing new

    def record(self, t_s: float, current_x_mps: float, current_y_mps: float) -> None:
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
            str(self.fix_type),
            str(int(self.emulator.muted)),
            str(int(self.link.cut)),
            *(_fmt(values.get(name, math.nan)) for name in TRACKED_VALUES),
        ]
        self.truth.write(",".join(row) + "\n")

    def flush(self) -> None:
        self.truth.flush()
        self.statustext.flush()

    def report(self) -> dict[str, Any]:
        pc, fc = self.pty.counters, self.link.counters
        return {
            "link": str(self.link_path),
            "bytes_in": pc.get("rx_bytes", 0),
            "bytes_out": pc.get("tx_bytes", 0),
            "dropped_frames": self.counters.get("tx_dropped_frames", 0),
            "dropped_bytes": pc.get("tx_dropped_bytes", 0),
            "corruptions_injected": fc.get("rx_corrupted_bytes", 0)
            + fc.get("tx_corrupted_bytes", 0),
            "garbage_bytes_injected": fc.get("rx_garbage_bytes", 0) + fc.get("tx_garbage_bytes", 0),
            "link_cut_bytes_dropped": fc.get("rx_cut_bytes", 0) + fc.get("tx_cut_bytes", 0),
            "telemetry_muted_bytes": self.emulator.counters.get("tx_muted_bytes", 0),
            "serve": dict(self.counters),
            "transport": dict(pc),
            "faults": dict(fc),
            "tap": dict(self.tap.counters),
            "emulator": dict(self.emulator.counters),
        }

    def close(self) -> None:
        for f in (self.truth, self.statustext):
            with contextlib.suppress(OSError):
                f.close()
        self.link.close()


# --------------------------------------------------------------------------- the loop


def serve(
    resolved: ResolvedScenario,
    out_dir: Path,
    link_dir: Path,
    clock_path: Path,
    stop: threading.Event | None = None,
    ready: Callable[[], None] | None = None,
    wait_for_onboard_s: float = 0.0,
) -> ServeResult:
    """Run the emulator for the scenario's duration, or until ``stop`` is set.

    ``ready`` is called once every link exists and the clock file shows t = 0, just before
    simulated time starts. The clock is marked finished and the links removed on every exit.
    """
    cfg = resolved.config
    hil = cfg.hil
    speed = hil.speed_factor
    stop = stop if stop is not None else threading.Event()
    out_dir.mkdir(parents=True, exist_ok=True)
    link_dir.mkdir(parents=True, exist_ok=True)
    dt_s = 1.0 / cfg.plant_rate_hz
    n_sub = round(cfg.plant_rate_hz / cfg.control_rate_hz)
    n_steps = math.floor(cfg.duration_s / dt_s + 1e-9)
    step_wall_s = dt_s / speed
    frame = LocalFrame(hil.datum)

    clock = SharedClockWriter(clock_path, speed)
    boats: list[_Boat] = []
    t_s = 0.0
    wall0 = time.perf_counter()
    max_lag_s = 0.0
    late_steps = 0
    stalls = 0
    max_debt_wall_s = 2.0 / cfg.control_rate_hz / speed
    lead_s = 1.0 / cfg.control_rate_hz + dt_s
    followers = [AckFollower(ack_path_for(clock_path, b)) for b in cfg.boats]
    try:
        for index, boat_id in enumerate(cfg.boats):
            boats.append(_Boat(boat_id, index, resolved, link_dir, out_dir, frame))
        clock.publish(0.0)
        Vx, Vy = cfg.current.velocity(0.0)
        for b in boats:
            b.sense(0.0, Vx, Vy)
            b.transmit(0.0)
        if ready is not None:
            ready()
        if wait_for_onboard_s > 0.0:
            # The scenario starts when the autopilots do (a boat at sea does not drift for the
            # seconds its computer takes to boot): hold t = 0 until each has ticked once.
            deadline = time.monotonic() + wait_for_onboard_s
            while not all(f.started() for f in followers) and time.monotonic() < deadline:
                if stop.wait(0.01):
                    break
        wall0 = time.perf_counter()
        next_flush_s = 1.0
        k = 0
        while True:
            t_s = k * dt_s
            for b in boats:
                b.receive(t_s)
            if k % n_sub == 0:
                Vx, Vy = cfg.current.velocity(t_s)
                for b in boats:
                    b.record(t_s, Vx, Vy)
            if t_s >= next_flush_s:
                for b in boats:
                    b.flush()
                next_flush_s += 1.0
            if k >= n_steps or stop.is_set():
                break
            for b in boats:
                b.step(t_s, dt_s)
            k += 1
            t1_s = k * dt_s
            Vx, Vy = cfg.current.velocity(t1_s)
            for b in boats:
                b.sense(t1_s, Vx, Vy)
            # Pace: the clock must not show t1 before its wall deadline. Behind by a little:
            # carry on. Behind by more than two control periods (this machine's scheduler stalls
            # every process for up to ~100 ms now and then): pause simulated time instead of
            # jumping it, or every onboard loop would see a stall ten times as long.
            delay_s = wall0 + t1_s / speed - time.perf_counter()
            if delay_s > 0.0:
                stop.wait(delay_s)
            else:
                max_lag_s = max(max_lag_s, -delay_s)
                if -delay_s > step_wall_s:
                    late_steps += 1
                if -delay_s > max_debt_wall_s:
                    wall0 -= delay_s
                    stalls += 1
            for b in boats:
                b.transmit(t1_s)
            # Lockstep (onboard.io.clock): never more than a control period ahead of a
            # responsive onboard process.
            for f in followers:
                f.wait_until(t1_s, lead_s)
            clock.publish(t1_s)
    finally:
        wall_s = time.perf_counter() - wall0
        clock.finish()
        clock.close()
        for f in followers:
            f.close()
        # Let the onboard processes see "finished" before their ports vanish under them.
        time.sleep(_LINGER_WALL_S)
        reports = {}
        for b in boats:
            reports[b.boat_id] = b.report()
            b.flush()
            b.close()
    result = ServeResult(
        sim_time_s=t_s,
        wall_time_s=wall_s,
        achieved_speed_factor=t_s / wall_s if wall_s > 0.0 else math.inf,
        max_lag_wall_s=max_lag_s,
        late_steps=late_steps,
        stopped_early=t_s < n_steps * dt_s - 1e-9,
        boats=reports,
    )
    doc = {
        "scenario": cfg.name,
        "variant": resolved.variant,
        "speed_factor": speed,
        "achieved_speed_factor": result.achieved_speed_factor,
        "sim_time_s": result.sim_time_s,
        "stalls_absorbed": stalls,
        "lockstep_waits": sum(f.waits for f in followers),
        "wall_time_s": result.wall_time_s,
        "duration_s": cfg.duration_s,
        "plant_rate_hz": cfg.plant_rate_hz,
        "control_rate_hz": cfg.control_rate_hz,
        "max_lag_wall_s": result.max_lag_wall_s,
        "late_steps": result.late_steps,
        "stopped_early": result.stopped_early,
        "clock": str(clock_path),
        "boats": reports,
    }
    (out_dir / "serve.json").write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    return result


def with_speed(resolved: ResolvedScenario, speed_factor: float) -> ResolvedScenario:
    """The same scenario run at another speed factor (``usv-hil serve --speed``)."""
    if not (math.isfinite(speed_factor) and speed_factor > 0.0):
        raise ValueError(f"speed factor must be finite and > 0, got {speed_factor}")
    cfg = resolved.config
    return replace(resolved, config=replace(cfg, hil=replace(cfg.hil, speed_factor=speed_factor)))
