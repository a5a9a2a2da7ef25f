"""usv-onboard's shell: the fixed-rate loop that joins the link, the estimator and the autopilot.

One tick (METHOD 7, DESIGN 2): drain the flight-controller link, feed the estimator, decide the
failsafe state, run the autopilot when engaged, command thrust (or neutral), report, record.
Everything that does I/O or reads a clock is here or in an adapter; the pieces it calls are pure.

Deadline scheduling: tick k is due at t0 + k T on the loop clock, so the rate does not drift. A
tick that starts a period or more late is an overrun: counted, reported, and the missed ticks are
skipped (never run in a burst). A tick later than `failsafe.overrun_fault_s` is a fault: the boat
holds neutral until the loop is on time again.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import signal
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from types import FrameType

from onboard.app.config import ResolvedShip
from onboard.core.autopilot import Autopilot, TickOutput
from onboard.core.coordinator import Coordinator, CoordinatorOutput
from onboard.core.estimator import GnssFix, GyroSample, HeadingSample, StateEstimator
from onboard.core.fence import LAYER_RANK, FenceGuard, FenceInput, FenceState, stopping_distance_m
from onboard.core.path import OffsetPath, build_path
from onboard.core.path import Path as Track
from onboard.core.peer_codec import StatusFlags
from onboard.core.peer_table import PeerTable
from onboard.core.supervisor import Health, Mode, Supervisor, Transition
from onboard.core.thrusters import forces_to_normalised, normalised_to_forces
from onboard.core.vessel import VesselModel
from onboard.io.clock import Clock
from onboard.io.fleet_agent import FleetAgent
from onboard.io.mavlink_link import (
    ROVER_MODE_HOLD,
    ROVER_MODE_MANUAL,
    Attitude,
    FlightControllerLink,
    GlobalPosition,
    GpsRaw,
    StatusText,
)
from onboard.io.peers import FleetLink, new_boot_epoch
from onboard.io.records import CsvRecord, new_run_dir, prune_runs
from onboard.io.sdnotify import SdNotify, ServiceNotifier

log = logging.getLogger("usv.onboard")

# MAV_SEVERITY values (MAVLink common.xml).
SEVERITY_EMERGENCY = 0
SEVERITY_WARNING = 4
SEVERITY_NOTICE = 5
SEVERITY_INFO = 6

# GLOBAL_POSITION_INT's velocity belongs to a GPS_RAW_INT fix only if sent within this of it;
# an older one (its frame lost on a lossy link) would feed the filter a stale velocity.
_VELOCITY_PAIRING_S = 0.12
# Peer samples rejected since the last report are logged at most this often (loop time).
_REJECTION_LOG_INTERVAL_S = 30.0
# Asking the flight controller for MANUAL again after HOLD, at most this often.
_MODE_REQUEST_INTERVAL_S = 2.0
# A mode change this soon after the FC reported a failsafe was the failsafe's doing.
_FC_FAILSAFE_MEMORY_S = 10.0
# How often a long run re-applies the records size cap (loop time).
_PRUNE_INTERVAL_S = 600.0

RECORD_COLUMNS = (
    "t_s", "fleet_time_s", "mode", "x_m", "y_m", "psi_rad", "u_mps", "v_b_mps", "r_rad_s",
    "vg_x_mps", "vg_y_mps", "current_x_mps", "current_y_mps", "w", "x_e_m", "y_e_m",
    "psi_d_rad", "psi_r_rad", "beta_hat", "lookahead_m", "u_ref_mps", "surge_force_n",
    "yaw_moment_nm", "throttle", "steering", "fix_age_s", "overruns",
    "s_m", "u_c_mps", "coordination_error_m", "neighbours_live", "fleet_split",
    "fence_layer", "fence_margin_m",
)  # fmt: skip


class FcTimeMap:
    """The flight controller's time_boot_ms on the loop clock.

    offset = loop time - boot time, taken as the smallest value seen over the last
    `WINDOW_S` of loop time (a message is never received before it was sent; transport delay
    only adds), and restarted when the flight controller reboots (boot time goes back). The
    window lets clock drift through, and forgets a receive time that was stamped too early:
    with an all-time minimum one such stamp (a process stalled between reading its clock and
    reading the link) shifted every later message by the stall, and past the estimator's
    max_sample_age_s for good.
    """

    WINDOW_S = 5.0
    _BLOCK_S = 1.0  # the window is kept as the minimum of each block of this length

    def __init__(self) -> None:
        self._blocks: deque[tuple[int, float]] = deque()  # (block index, minimum offset)
        self._last_boot_ms = 0

    def to_loop(self, time_boot_ms: int, rx_s: float) -> float:
        """Loop time at which the FC sent a message stamped time_boot_ms and read at rx_s."""
        boot_s = time_boot_ms / 1000.0
        candidate = rx_s - boot_s
        if time_boot_ms + 1000 < self._last_boot_ms:
            self._blocks.clear()  # rebooted: the old offset means nothing
        self._last_boot_ms = time_boot_ms
        block = math.floor(rx_s / self._BLOCK_S)
        if self._blocks and self._blocks[-1][0] == block:
            self._blocks[-1] = (block, min(self._blocks[-1][1], candidate))
        else:
            self._blocks.append((block, candidate))
        oldest = block - math.ceil(self.WINDOW_S / self._BLOCK_S)
        while self._blocks[0][0] < oldest:
            self._blocks.popleft()
        offset = min(b[1] for b in self._blocks)
        return min(boot_s + offset, rx_s)


class Onboard:
    """The composition of one boat's autopilot around its flight-controller link."""

    def __init__(
        self,
        ship: ResolvedShip,
        link: FlightControllerLink,
        fleet_time_s: Callable[[], float],
        recorder: CsvRecord | None = None,
        fleet: FleetAgent | None = None,
        loop_time_s: Callable[[], float] | None = None,
    ) -> None:
        self.ship = ship
        # The loop clock, read when the link has been read (None: the tick's time stands in).
        self.loop_time_s = loop_time_s
        cfg = ship.config
        self.cfg = cfg
        self.link = link
        self.fleet_time_s = fleet_time_s
        self.recorder = recorder
        self.fleet = fleet
        self.vessel = VesselModel(ship.vessel)
        reference = build_path(ship.path)
        own_path: Track = (
            OffsetPath(reference, ship.lateral_offset_m) if ship.lateral_offset_m else reference
        )
        self.autopilot = Autopilot(self.vessel, own_path, ship.autopilot)
        self.fence = (
            FenceGuard(ship.fence_area, ship.fence) if ship.fence_area is not None else None
        )
        self._fence_state: FenceState | None = None
        self._last_alarm_s = -math.inf
        self._formation: CoordinatorOutput | None = None
        self._last_out: TickOutput | None = None
        self._last_rejection_log_s = -math.inf
        self._logged_rejections: dict[str, int] = {}
        est_cfg = cfg.estimator
        lag = ship.autopilot.control.thrust_lag
        if est_cfg.thrust_lag_s is None and lag.enabled:
            # One belief about the actuators: the controller's modelled lag (METHOD 5.6).
            est_cfg = dataclasses.replace(est_cfg, thrust_lag_s=lag.tau_c_s)
        self.estimator = StateEstimator(self.vessel, est_cfg)
        self.supervisor = Supervisor(cfg.failsafe)
        self.period_s = 1.0 / cfg.loop.rate_hz
        self.overruns = 0
        self._applied = (0.0, 0.0)  # thrust actually commanded, for the estimator's prediction
        self._last_rx_s: float | None = None  # any valid message from the flight controller
        self._last_msg_s = -math.inf  # loop time of the newest timed FC message fed so far
        self._predicted_s = -math.inf  # the estimator's time
        self._fc_time = FcTimeMap()
        self._read_done = time.perf_counter()
        self.read_to_write_s = math.nan  # newest telemetry read -> command written, this tick
        self._last_fix_s: float | None = None
        self._last_fix_key: tuple[int, float, float] | None = None
        self._last_velocity: tuple[float, float, float] | None = None  # (t_s, vn, ve)
        self._fix_reason = "no fix yet"
        self._last_heartbeat_s = -math.inf
        self._last_status_s = -math.inf
        self._last_heading_report_s = -math.inf
        self._last_command_s = -math.inf
        self._last_wait_log_s = -math.inf
        # Flight-controller mode: who put it out of MANUAL decides whether we ask for it back.
        self._operator_has_control = False
        self._last_mode_request_s = -math.inf
        self._last_fc_failsafe_s = -math.inf  # the FC's own "... Failsafe" STATUSTEXT

    # ---- inputs ----------------------------------------------------------------------------

    def _ingest(self, now_s: float) -> None:
        """Feed what arrived to the estimator in order, each message at the time it was sent.

        After a stall (ours, or the machine's) a poll returns a backlog; stamping it all with the
        poll's time would compare old headings with the present and gate them out. The flight
        controller's time_boot_ms, mapped onto the loop clock (`FcTimeMap`), times each one.
        """
        msgs = self.link.poll(now_s)
        self._read_done = time.perf_counter()
        # When the messages were read: the clock after the poll, never the tick's own time,
        # which a stall between reading the clock and reading the link (SIGSTOP, swap, the
        # scheduler) leaves older than messages sent meanwhile.
        rx_s = max(self.loop_time_s(), now_s) if msgs and self.loop_time_s is not None else now_s
        if msgs:
            self._last_rx_s = now_s
        # A frame can arrive a tick late (a damaged length byte holds the scanner until it is
        # filled); it keeps its own time, older than the filter's, and the estimator's latency
        # compensation takes it from there. Stamping it "now" compared old headings with the
        # present and gated them out in turns.
        t_msg = self._last_msg_s
        for msg in msgs:
            if isinstance(msg, Attitude | GlobalPosition):
                # Not after this tick's time: the estimator is advanced to now_s, not beyond.
                t_msg = max(min(self._fc_time.to_loop(msg.time_boot_ms, rx_s), now_s), t_msg)
            if isinstance(msg, Attitude):
                self._predict_to(t_msg)
                self.estimator.update_heading(HeadingSample(t_msg, msg.yaw_rad))
                self.estimator.update_gyro(GyroSample(t_msg, msg.yawspeed_rad_s))
            elif isinstance(msg, GlobalPosition):
                # The fix's velocity (ArduPilot: its EKF's); GPS_RAW_INT carries the quality.
                self._last_velocity = (t_msg, msg.vn_mps, msg.ve_mps)
            elif isinstance(msg, GpsRaw):
                self._predict_to(t_msg)
                self._on_gps_raw(t_msg, msg)
            elif isinstance(msg, StatusText):
                log.info("flight controller: %s", msg.text)
                if "failsafe" in msg.text.lower() and "cleared" not in msg.text.lower():
                    self._last_fc_failsafe_s = now_s
        self._last_msg_s = t_msg
        self._predict_to(now_s)

    def _predict_to(self, t_s: float) -> None:
        """Advance the estimator (never backwards: older samples are its latency compensation)."""
        if t_s > self._predicted_s:
            self.estimator.predict(t_s, *self._applied)
            self._predicted_s = t_s

    def _on_gps_raw(self, now_s: float, msg: GpsRaw) -> None:
        key = (msg.time_usec, msg.lat_deg, msg.lon_deg)
        if key == self._last_fix_key:
            return  # the same fix again: feeding it twice would double its weight
        self._last_fix_key = key
        fix_ok = msg.fix_type >= self.cfg.failsafe.min_fix_type
        if not fix_ok:
            self._fix_reason = f"fix type {msg.fix_type} < {self.cfg.failsafe.min_fix_type}"
            return
        north, east = self.ship.frame.to_ned(msg.lat_deg, msg.lon_deg)
        vel = self._last_velocity
        if vel is not None and abs(vel[0] - now_s) <= _VELOCITY_PAIRING_S:
            vn, ve = vel[1], vel[2]
        elif msg.vel_mps is not None and msg.cog_rad is not None:
            # GLOBAL_POSITION_INT of this fix lost: the raw fix's own speed and course.
            vn, ve = msg.vel_mps * math.cos(msg.cog_rad), msg.vel_mps * math.sin(msg.cog_rad)
        else:
            vn = ve = math.nan  # position only: the estimator rejects the velocity part
        sats = msg.satellites_visible if msg.satellites_visible != 255 else 0
        fix = GnssFix(now_s, north, east, vn, ve, True, msg.h_acc_m, sats)
        if self.estimator.update_gnss(fix):
            self._last_fix_s = now_s
            self._fix_reason = f"no usable fix for {self.cfg.failsafe.gnss_timeout_s:g} s"
        else:
            self._fix_reason = "fix rejected by the estimator"

    def _health(self, now_s: float, on_time: bool) -> Health:
        """Every cause judged on its own; the supervisor ranks them (link first)."""
        fs = self.cfg.failsafe
        reasons = []
        link_ok = self._last_rx_s is not None and now_s - self._last_rx_s <= fs.link_timeout_s
        if not link_ok:
            reasons.append("no telemetry")
        elif not self.link.fc_alive(now_s):
            link_ok = False
            reasons.append("no flight-controller heartbeat")
        elif (why_mode := self._fc_mode_problem(now_s)) is not None:
            link_ok = False  # our commands would not reach the thrusters
            reasons.append(why_mode)
        gnss_ok = self._last_fix_s is not None and now_s - self._last_fix_s <= fs.gnss_timeout_s
        if not gnss_ok:
            reasons.append(self._fix_reason)
        estimator_ok, why = self.estimator.healthy(now_s)
        if not estimator_ok:
            reasons.append(why)
        if not on_time:
            reasons.append("loop stalled past overrun_fault_s")
        blocker = ""
        fs_state = self._fence_state
        if self.fence is not None and (fs_state is None or fs_state.margin_m < 0.0):
            blocker = (
                "no position yet to check the fence"
                if fs_state is None
                else f"{-fs_state.margin_m:.0f} m outside the fence"
            )
        reason = reasons[0] if reasons else ""
        return Health(link_ok, gnss_ok, estimator_ok, on_time, reason, blocker)

    def _fc_mode_problem(self, now_s: float) -> str | None:
        """None when the FC is in MANUAL (our overrides drive it), else why not, after asking
        for MANUAL back when a failsafe, not an operator, put it in HOLD."""
        hb = self.link.last_fc_heartbeat
        if hb is None or hb.custom_mode == ROVER_MODE_MANUAL:
            self._operator_has_control = False
            return None
        fc_failsafe = now_s - self._last_fc_failsafe_s <= _FC_FAILSAFE_MEMORY_S
        if self.supervisor.engaged and not fc_failsafe:
            # It left MANUAL while we were in control, with no failsafe of its own: someone chose.
            self._operator_has_control = True
            log.warning(
                "flight controller left MANUAL (mode %d): operator has control", hb.custom_mode
            )
            self.link.send_statustext(SEVERITY_WARNING, "USV FC left MANUAL: operator has control")
        if (
            hb.custom_mode == ROVER_MODE_HOLD
            and self.cfg.link.resume_manual_from_hold
            and not self._operator_has_control
            and now_s - self._last_mode_request_s >= _MODE_REQUEST_INTERVAL_S
        ):
            log.info("flight controller in HOLD after a failsafe: requesting MANUAL")
            self.link.send_statustext(SEVERITY_NOTICE, "USV FC in HOLD: requesting MANUAL")
            self.link.send_set_mode(ROVER_MODE_MANUAL)
            self._last_mode_request_s = now_s
        owner = "operator has control" if self._operator_has_control else "waiting for MANUAL"
        return f"flight controller in mode {hb.custom_mode}, not MANUAL ({owner})"

    # ---- one tick --------------------------------------------------------------------------

    def step(self, now_s: float, on_time: bool = True) -> None:
        self._ingest(now_s)
        if self.fence is not None:
            self._update_fence(now_s)
        health = self._health(now_s, on_time)
        transition = self.supervisor.update(now_s, health)
        if self.supervisor.mode is Mode.STARTING and now_s - self._last_wait_log_s >= 5.0:
            log.info("starting: waiting for %s", self.supervisor.waiting_for)
            self.link.send_statustext(SEVERITY_INFO, f"USV starting: {self.supervisor.waiting_for}")
            self._last_wait_log_s = now_s
        if transition is not None:
            self._announce(transition)
            if transition.new is Mode.ACTIVE:
                nav = self.estimator.nav()
                if nav is not None:
                    self.autopilot.reset(nav)  # back onto the path from wherever we are now
        out: TickOutput | None = None
        throttle = steering = 0.0
        t_fleet_s = self.fleet_time_s()
        u_mission = self.ship.mission.speed_at(t_fleet_s)
        self._formation = None
        if self.fleet is not None:
            self.fleet.receive(t_fleet_s)
        nav = self.estimator.nav() if self.supervisor.engaged else None
        if nav is not None:
            if self.fleet is not None:
                # METHOD 6.2: the slot's speed reference from the live neighbours.
                self._formation = self.fleet.coordinator.update(t_fleet_s, nav, u_mission)
                u_mission = self._formation.formation.u_own_mps
                self._announce_fleet(now_s)
            fence_cmd = self._fence_state.command if self._fence_state is not None else None
            out = self.autopilot.tick(nav, now_s, u_mission, fence_cmd)
            if out.path_complete:
                done = self.supervisor.complete(now_s)
                if done is not None:
                    self._announce(done)
            else:
                throttle, steering, _ = forces_to_normalised(
                    self.cfg.thrusters, out.surge_force_n, out.yaw_moment_nm
                )
        self._last_out = out
        self._command(now_s, throttle, steering)
        if self.fleet is not None:
            self.fleet.send(t_fleet_s, self.estimator.nav(), self._status_flags())
        self._report(now_s, out)
        if self.recorder is not None:
            self._record(now_s, out, throttle, steering)

    def _update_fence(self, now_s: float) -> None:
        """The fence's layer from the estimated state; announced on entry and exit."""
        assert self.fence is not None
        nav = self.estimator.nav()
        if nav is None:
            return
        p = self.ship.vessel
        reverse_n = self.ship.autopilot.control.limits.max_reverse_surge_force_n or 1.0
        stop_m = stopping_distance_m(
            max(nav.u_mps, 0.0), p.mass.m11, p.damping.d11, p.input.b11, reverse_n
        )
        frame = self.autopilot.path.frame(self.autopilot.w)
        f = FenceInput(
            nav.x_m, nav.y_m, nav.vg_x_mps, nav.vg_y_mps, nav.current_x_mps, nav.current_y_mps,
            stop_m, frame.gamma_p_rad, self.ship.mission.speed_at(self.fleet_time_s()),
        )  # fmt: skip
        old = self._fence_state.layer if self._fence_state is not None else "clear"
        state = self._fence_state = self.fence.update(f)
        if state.layer != old and self.supervisor.mode is not Mode.STARTING:
            worse = LAYER_RANK[state.layer] > LAYER_RANK[old]
            text = f"fence: {state.layer} (margin {state.margin_m:+.0f} m)"
            if state.layer == "clear":
                text = f"fence: clear, leaving {old}"
            log.log(logging.WARNING if worse else logging.INFO, "%s", text)
            self.link.send_statustext(SEVERITY_WARNING if worse else SEVERITY_NOTICE, f"USV {text}")
        if state.layer == "give-up" and now_s - self._last_alarm_s >= 10.0:
            # Loud: repeated, at the highest severity, until someone comes.
            self._last_alarm_s = now_s
            why = f"USV FENCE GIVE-UP {-state.margin_m:.0f} m OUT: NEUTRAL"
            log.critical("%s", why)
            self.link.send_statustext(SEVERITY_EMERGENCY, why)

    def _status_flags(self) -> StatusFlags:
        mode = self.supervisor.mode
        flags = StatusFlags(0)
        if self.supervisor.engaged:
            flags |= StatusFlags.ENGAGED
        elif mode is Mode.PATH_COMPLETE:
            flags |= StatusFlags.PATH_COMPLETE
        else:
            flags |= StatusFlags.FAILSAFE  # starting, a failsafe, stopping: not in formation
        if self._formation is not None and self._formation.formation.fallback:
            flags |= StatusFlags.FALLBACK
        if self._fence_state is not None and self._fence_state.command is not None:
            flags |= StatusFlags.FENCE_HOLD
        return flags

    def _announce_fleet(self, now_s: float) -> None:
        assert self.fleet is not None
        if now_s - self._last_rejection_log_s >= _REJECTION_LOG_INTERVAL_S:
            counts = self.fleet.coordinator.rejections()
            if counts != self._logged_rejections:
                log.warning("fleet: rejected peer samples so far %s", json.dumps(counts))
                self._logged_rejections = counts
            self._last_rejection_log_s = now_s
        for event in self.fleet.coordinator.take_events():
            log.log(logging.WARNING if event.warning else logging.INFO, "%s", event.text)
            severity = SEVERITY_WARNING if event.warning else SEVERITY_NOTICE
            self.link.send_statustext(severity, f"USV {event.text}")

    def _command(self, now_s: float, throttle: float, steering: float) -> None:
        """Thrust (or neutral, in every safe state) at the link's command rate."""
        if now_s - self._last_command_s >= 1.0 / self.cfg.link.command_rate_hz - 1e-6:
            for _ in range(self.cfg.link.command_copies):
                self.link.send_command(throttle, steering)
            self.read_to_write_s = time.perf_counter() - self._read_done
            self._last_command_s = now_s
            self._applied = normalised_to_forces(self.cfg.thrusters, throttle, steering)

    def _report(self, now_s: float, out: TickOutput | None) -> None:
        if now_s - self._last_heartbeat_s >= 1.0:
            self.link.send_heartbeat()
            self._last_heartbeat_s = now_s
        boot_ms = int(now_s * 1000.0) & 0xFFFFFFFF
        loop = self.cfg.loop
        heading_due = (
            loop.heading_report_rate_hz > 0.0
            and now_s - self._last_heading_report_s >= 1.0 / loop.heading_report_rate_hz - 1e-6
        )
        if out is not None and heading_due:
            self.link.send_named_float("psi_d", out.psi_d_rad, boot_ms)
            # The speed reference this boat holds (u_c in formation): the rig scores against it.
            self.link.send_named_float("u_c", out.u_mission_mps, boot_ms)
            self._last_heading_report_s = now_s
        if now_s - self._last_status_s >= 1.0 / loop.status_rate_hz - 1e-6:
            self._last_status_s = now_s
            self.link.send_named_float(
                "state", float(list(Mode).index(self.supervisor.mode)), boot_ms
            )
            if out is not None:
                self.link.send_named_float("xte", out.y_e_m, boot_ms)
                self.link.send_named_float("u_ref", out.u_ref_mps, boot_ms)
            if self.fleet is not None:
                # Fleet health for any ground station (and the rig's metrics).
                co = self.fleet.coordinator
                rejected = float(sum(co.rejections().values()))
                self.link.send_named_float("peer_rej", rejected, boot_ms)
                self.link.send_named_float("fallbacks", float(co.fallbacks), boot_ms)
                self.link.send_named_float("nbrs", float(len(co.live)), boot_ms)

    def _announce(self, tr: Transition) -> None:
        if tr.new is Mode.ESTIMATOR_FAULT:
            log.warning("estimator counters at fault: %s", self.estimator.counters())
        severity = (
            SEVERITY_NOTICE if tr.new in (Mode.ACTIVE, Mode.PATH_COMPLETE) else SEVERITY_WARNING
        )
        log.log(
            logging.INFO if severity == SEVERITY_NOTICE else logging.WARNING,
            "state %s -> %s: %s",
            tr.old.value,
            tr.new.value,
            tr.reason,
        )
        self.link.send_statustext(severity, f"USV {tr.text()}")

    def _record(
        self, now_s: float, out: TickOutput | None, throttle: float, steering: float
    ) -> None:
        nav = self.estimator.nav()
        nan = math.nan
        n = (
            (nav.x_m, nav.y_m, nav.psi_rad, nav.u_mps, nav.v_b_mps, nav.r_rad_s,
             nav.vg_x_mps, nav.vg_y_mps, nav.current_x_mps, nav.current_y_mps)
            if nav is not None else (nan,) * 10
        )  # fmt: skip
        o = (
            (out.w, out.x_e_m, out.y_e_m, out.psi_d_rad, out.psi_r_rad, out.beta_hat,
             out.lookahead_m, out.u_ref_mps, out.surge_force_n, out.yaw_moment_nm)
            if out is not None else (nan,) * 10
        )  # fmt: skip
        fix_age = nan if self._last_fix_s is None else now_s - self._last_fix_s
        fo = self._formation
        f = (
            (f"{fo.along.s_m:.3f}", f"{fo.formation.u_c_mps:.4f}", f"{fo.formation.e_m:.4g}",
             len(fo.neighbours_live), int(fo.split))
            if fo is not None else ("nan", "nan", "nan", 0, 0)
        )  # fmt: skip
        fs = self._fence_state
        fence = (fs.layer, f"{fs.margin_m:.2f}") if fs is not None else ("none", "nan")
        assert self.recorder is not None
        self.recorder.row(
            [f"{now_s:.3f}", f"{self.fleet_time_s():.3f}", self.supervisor.mode.value,
             *(f"{v:.6g}" for v in n), *(f"{v:.6g}" for v in o),
             f"{throttle:.4f}", f"{steering:.4f}", f"{fix_age:.3f}", self.overruns, *f, *fence]
        )  # fmt: skip

    def ready(self, now_s: float) -> bool:
        """What systemd's READY=1 waits for: the FC link, a GNSS fix, the fleet session."""
        fleet_ok = self.fleet is None or self.fleet.link.is_open
        return self.link.fc_alive(now_s) and self._last_fix_s is not None and fleet_ok

    def status_line(self) -> str:
        """One line for `systemctl status`: state, cross-track error, neighbours, fence."""
        mode = self.supervisor.mode.value
        parts = [mode if self.supervisor.engaged else f"{mode}: {self.supervisor.reason}"]
        if self._last_out is not None:
            parts.append(f"xte {self._last_out.y_e_m:+.2f} m")
            parts.append(f"u_ref {self._last_out.u_ref_mps:.2f} m/s")
        if self.fleet is not None:
            co = self.fleet.coordinator
            n = len(co.member.neighbours)
            parts.append(f"neighbours {len(co.live)}/{n}" + (" SPLIT" if co.split else ""))
            rejected = sum(co.rejections().values())
            if rejected:
                parts.append(f"peer samples rejected {rejected}")
        fs = self._fence_state
        if self.fence is None:
            parts.append("fence none")
        elif fs is not None:
            parts.append(f"fence {fs.layer} {fs.margin_m:+.0f} m")
        return " | ".join(parts)

    def shutdown(self, now_s: float, reason: str) -> None:
        """Neutral thrust, say so, and hand the sticks back."""
        tr = self.supervisor.stop(now_s, reason)
        if tr is not None:
            self._announce(tr)
        for _ in range(3):  # a lost frame must not leave the last thrust applied for 3 s
            self.link.send_neutral()
        if self.recorder is not None:
            self._formation = None
            self._record(now_s, None, 0.0, 0.0)  # the record ends with the neutral stop


class LoopStats:
    """Per-tick timing of the loop, summarised at exit (the bench/ figures come from here)."""

    def __init__(self, capacity: int = 200_000) -> None:
        self._rows: list[tuple[float, float, float]] = []
        self._capacity = capacity

    def add(self, lateness_s: float, compute_s: float, read_to_write_s: float) -> None:
        if len(self._rows) < self._capacity:
            self._rows.append((lateness_s, compute_s, read_to_write_s))

    def summary(self) -> dict[str, float]:
        out: dict[str, float] = {"ticks": float(len(self._rows))}
        for i, name in enumerate(("period_error_ms", "tick_compute_us", "read_to_write_ms")):
            scale = 1e6 if name.endswith("_us") else 1e3
            values = sorted(r[i] * scale for r in self._rows if math.isfinite(r[i]))
            if values:
                out[f"{name}_median"] = values[len(values) // 2]
                out[f"{name}_p99"] = values[min(len(values) - 1, int(0.99 * len(values)))]
        return out


def run(ship: ResolvedShip, clock: Clock, stop: threading.Event) -> int:
    """The service loop. Returns the process exit code."""
    cfg = ship.config
    run_dir = new_run_dir(ship.records_dir, cfg.boat_id)
    removed = prune_runs(ship.records_dir, round(cfg.records.max_total_mb * 1e6), keep=run_dir)
    log_handler = _run_log(run_dir)
    if removed:
        log.info("records: removed %d oldest run(s) to stay under %g MB", len(removed),
                 cfg.records.max_total_mb)  # fmt: skip
    notifier = ServiceNotifier(SdNotify.from_env())
    link = FlightControllerLink(cfg.link)
    link.open()
    if cfg.records.tlog:
        link.start_tlog(str(run_dir / "mavlink.tlog"))
    recorder = (
        CsvRecord(run_dir / "state.csv", RECORD_COLUMNS, cfg.records.flush_interval_s)
        if cfg.records.csv
        else None
    )
    fleet = open_fleet(ship, clock.speed_factor()) if ship.fleet is not None else None
    onboard = Onboard(ship, link, clock.fleet_time_s, recorder, fleet, loop_time_s=clock.now_s)
    log.info(
        "%s: records in %s, loop %.0f Hz, link %s",
        cfg.boat_id,
        run_dir,
        cfg.loop.rate_hz,
        cfg.link.device,
    )
    if cfg.loop.realtime_priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(cfg.loop.realtime_priority))
            log.info("loop runs SCHED_FIFO priority %d", cfg.loop.realtime_priority)
        except (PermissionError, OSError) as exc:
            log.warning("cannot set SCHED_FIFO priority (%s): normal scheduling", exc)
    period = onboard.period_s
    fault_late_s = cfg.failsafe.overrun_fault_s
    # Tick on the fleet's period grid (fleet time a multiple of the period), so that every boat
    # ticks at the same instants and a neighbour's sample is one period old when it is used, not
    # up to two (METHOD 6.3's extrapolation covers the rest).
    t_next = clock.now_s() + (-clock.fleet_time_s()) % period
    stats = LoopStats()
    last_prune_s = clock.now_s()
    code = 0
    try:
        while not stop.is_set():
            if not clock.sleep_until(t_next):
                log.info("clock stopped: exiting")
                break
            now = clock.now_s()
            late = now - t_next
            on_time = late <= fault_late_s
            if late >= period:
                # Missed deadlines: count them and skip them (never run ticks in a burst).
                missed = math.floor(late / period)
                onboard.overruns += 1
                if onboard.overruns <= 10 or onboard.overruns % 100 == 0:
                    log.warning(
                        "loop overrun #%d: %.0f ms late, skipping %d tick(s)",
                        onboard.overruns, late * 1e3, missed,
                    )  # fmt: skip
                t_next += missed * period
            t0 = time.perf_counter()
            onboard.read_to_write_s = math.nan
            onboard.step(now, on_time)
            stats.add(late, time.perf_counter() - t0, onboard.read_to_write_s)
            clock.tick_done(now)
            # systemd: WATCHDOG=1 only from ticks that met their deadline (wall clock).
            notifier.tick(
                time.monotonic(), late < period, onboard.ready(now), onboard.status_line()
            )
            if now - last_prune_s >= _PRUNE_INTERVAL_S:
                prune_runs(ship.records_dir, round(cfg.records.max_total_mb * 1e6), keep=run_dir)
                last_prune_s = now
            t_next += period
    except Exception:
        log.exception("loop failed")
        code = 1
    finally:
        notifier.stopping("stopping: neutral thrust, closing records")
        onboard.shutdown(clock.now_s(), "service stopping")
        link.close()
        if fleet is not None:
            log.info("fleet counters %s", json.dumps(fleet.counters()))
            fleet.close()  # a zenoh session left open hangs the exit (DESIGN 4)
        if recorder is not None:
            recorder.close()
        log.info("loop stats %s", json.dumps(stats.summary()))
        log.info(
            "stopped: overruns %d, link counters %s, estimator %s",
            onboard.overruns, dict(link.counters), onboard.estimator.counters(),
        )  # fmt: skip
        logging.getLogger().removeHandler(log_handler)
        log_handler.close()
    return code


def _run_log(run_dir: Path) -> logging.Handler:
    """The run's log beside its .tlog and CSV (the journal has it too, under systemd)."""
    handler = logging.FileHandler(run_dir / "onboard.log", encoding="utf-8")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    root.addHandler(handler)
    return handler


def open_fleet(ship: ResolvedShip, speed_factor: float) -> FleetAgent:
    """The zenoh session and the coordinator, with a fresh boot epoch for this start."""
    assert ship.fleet is not None
    spec = ship.fleet.config.formation
    table = PeerTable(
        ship.fleet.config.fleet_id,
        ship.config.boat_id,
        frozenset(spec.slots),
        ship.fleet.neighbours,
        stale_after_s=spec.coordination.stale_after_s,
    )
    # Zenoh's lease runs on wall time: on the bench it is divided by the rig's speed factor.
    link = FleetLink(ship.fleet.zenoh, table, wall_time_scale=speed_factor)
    link.open()
    epoch = new_boot_epoch()
    log.info(
        "fleet %s: zenoh %s open, boot epoch %016x, neighbours %s, lease %.2f s wall",
        ship.fleet.config.fleet_id, ship.fleet.zenoh.mode, epoch,
        ",".join(sorted(ship.fleet.neighbours)) or "none", link.lease_s,
    )  # fmt: skip
    coordinator = Coordinator(
        ship.config.boat_id, spec, ship.frame, build_path(ship.path), table, epoch
    )
    return FleetAgent(coordinator, link)


def install_signal_handlers(stop: threading.Event) -> None:
    """SIGTERM (systemctl stop) and SIGINT end the loop cleanly: neutral, close, exit 0."""

    def handler(signum: int, _frame: FrameType | None) -> None:
        log.info("received %s", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


def ignore_late_signals() -> None:
    """After `run` returns (neutral sent, link and records closed), ignore SIGTERM and SIGINT.

    Python restores the default action while the interpreter shuts down, so a stop request that
    raced our own exit (the rig's SIGTERM when its clock ends, systemd's on `stop`) killed a
    cleanly finished process with -15: 2 of 20 runs of tests/test_rig.py. Nothing is left to do.
    """
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
