"""usv-onboard's shell: the fixed-rate loop around the pure tick (docs/design.md §2).

Each tick the loop gathers the input (the flight-controller link drained and timed, the fleet
link's payloads, the loop and fleet times), calls `onboard.core.tick.OnboardCore.tick`, and
applies what it returns: the stick command, mode request, STATUSTEXTs, named values, the fleet
sample, the record row and the log lines. Everything that does I/O or reads a clock is here or
in an adapter.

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
from collections.abc import Callable
from pathlib import Path
from types import FrameType

from onboard.app.config import ResolvedShip, tick_setup
from onboard.core.coordinator import Coordinator
from onboard.core.estimator import StateEstimator
from onboard.core.fleet_mission import FleetEvent, encode_event
from onboard.core.path import build_path
from onboard.core.peer_table import PeerTable
from onboard.core.stats import median_p99
from onboard.core.supervisor import Supervisor
from onboard.core.telemetry import Attitude, GlobalPosition
from onboard.core.tick import (
    RECORD_COLUMNS,
    SEVERITY_WARNING,
    OnboardCore,
    TickInput,
    TickResult,
)
from onboard.core.trial import TRIAL_COLUMNS, TrialPlan, TrialRunner, plan_summary, trial_document
from onboard.io.clock import Clock
from onboard.io.fc_mission_client import FENCE, MISSION
from onboard.io.fleet_agent import FleetAgent, transport_for
from onboard.io.link_health import LinkMonitor
from onboard.io.mavlink_link import FlightControllerLink
from onboard.io.peers import FleetLink, new_boot_epoch
from onboard.io.records import CsvRecord, fsync_dir, new_run_dir, prune_runs
from onboard.io.sdnotify import SdNotify, ServiceNotifier

log = logging.getLogger("usv.onboard")

# How often a long run re-applies the records size cap (loop time).
_PRUNE_INTERVAL_S = 600.0


_LOG_LEVEL = {0: logging.CRITICAL, 1: logging.CRITICAL, 2: logging.CRITICAL, 3: logging.ERROR,
              4: logging.WARNING, 5: logging.INFO, 6: logging.INFO}  # fmt: skip


class Onboard:
    """The shell around one boat's tick: gathers its input, applies its output."""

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
        self.cfg = ship.config
        self.link = link
        self.fleet_time_s = fleet_time_s
        # The loop clock, read when the link has been read (None: the tick's time stands in).
        self.loop_time_s = loop_time_s
        self.recorder = recorder
        self.fleet = fleet
        self.core = OnboardCore(tick_setup(ship), fleet.coordinator if fleet is not None else None)
        self.period_s = 1.0 / self.cfg.loop.rate_hz
        self._fc_time = link.time_map  # the FC session's map of boot time onto loop time
        self._read_done = time.perf_counter()
        self._now_s = 0.0  # loop time of the tick being gathered and applied
        self._t_fleet_s = 0.0  # and its fleet time
        self.read_to_write_s = math.nan  # newest telemetry read -> command written, this tick
        # A sea trial (`usv-onboard trial`): its runner calls the tick, its record beside.
        self.trial: TrialRunner | None = None
        self.trial_record: CsvRecord | None = None

    @property
    def estimator(self) -> StateEstimator:
        return self.core.estimator

    @property
    def supervisor(self) -> Supervisor:
        return self.core.supervisor

    @property
    def overruns(self) -> int:
        return self.core.overruns

    @overruns.setter
    def overruns(self, n: int) -> None:
        self.core.overruns = n

    def gather(self, now_s: float, on_time: bool = True) -> TickInput:
        """This tick's input: the link drained, each message timed by the FC's clock.

        The messages were read at the clock reading after the poll, never the tick's own time,
        which a stall between reading the clock and reading the link (SIGSTOP, swap, the
        scheduler) leaves older than messages sent meanwhile (`FcTimeMap`).
        """
        msgs = self.link.poll(now_s)
        self._now_s = now_s
        self._read_done = time.perf_counter()
        rx_s = max(self.loop_time_s(), now_s) if msgs and self.loop_time_s is not None else now_s
        timed = [
            (
                self._fc_time.to_loop(m.time_boot_ms, rx_s)
                if isinstance(m, Attitude | GlobalPosition)
                else None,
                m,
            )
            for m in msgs
        ]
        hb = self.link.last_fc_heartbeat
        peers = None
        t_fleet_s = self.fleet_time_s()
        self._t_fleet_s = t_fleet_s
        if self.fleet is not None:
            peers = self.fleet.take(t_fleet_s)  # and its links noted
        return TickInput(
            now_s, t_fleet_s, on_time, timed, self.link.fc_alive(now_s),
            hb.custom_mode if hb is not None else None, peers,
            hb.armed if hb is not None else None, self.link.take_operator_commands(),
            self.link.take_plan_updates(),
        )  # fmt: skip

    def apply(self, result: TickResult) -> None:
        """Send, say, record what the tick decided (the command first: it is the hot path)."""
        if result.command is not None:
            throttle, steering = result.command
            for _ in range(self.cfg.link.command_copies):
                self.link.send_command(throttle, steering)
            self.read_to_write_s = time.perf_counter() - self._read_done
        for line in result.log:
            log.log(_LOG_LEVEL.get(line.severity, logging.DEBUG), "%s", line.text)
        if result.mode_request is not None:
            self.link.send_set_mode(result.mode_request)
        for severity, text in result.statustexts:
            self.link.send_statustext(severity, text)
            if self.fleet is not None:
                # The same events for a base station's log, stamped with fleet time.
                event = FleetEvent(self.cfg.boat_id, self._t_fleet_s, severity, text)
                self.fleet.link.publish_event(encode_event(event))
        if self.fleet is not None:
            # The fleet link's own news (no peer reached, linked again): the ground station's.
            for severity, text in self.fleet.take_texts():
                self.link.send_statustext(severity, text)
        for ack in result.command_acks:
            self.link.send_command_ack(ack)
        if result.mission_reload:
            self.link.reload_plan(self._now_s)
        if result.heartbeat:
            self.link.send_heartbeat(*result.heartbeat_state)
        for name, value in result.named_values:
            self.link.send_named_float(name, value, result.time_boot_ms)
        if result.fleet_sample is not None and self.fleet is not None:
            self.fleet.link.publish(result.fleet_sample)
        if result.fleet_mission is not None and self.fleet is not None:
            self.fleet.link.publish_mission(result.fleet_mission)
        if result.mission_ack is not None and self.fleet is not None:
            self.fleet.link.publish_mission_ack(result.mission_ack)
        if result.request_mission and self.fleet is not None:
            self.fleet.link.request_mission()
        if result.boat_status is not None and self.fleet is not None:
            self.fleet.link.publish_status(result.boat_status)
        if result.record is not None and self.recorder is not None:
            self.recorder.row(list(result.record))

    def step(self, now_s: float, on_time: bool = True) -> None:
        inp = self.gather(now_s, on_time)
        if self.trial is None:
            self.apply(self.core.tick(inp))
            return
        out = self.trial.tick(inp)
        self.apply(out.result)
        if self.trial_record is not None:
            self.trial_record.row(out.row)

    def say_trial_end(self) -> None:
        """The trial's last texts when the loop ended before its tick could send them."""
        if self.trial is None:
            return
        texts, logs = self.trial.take_texts()
        for line in logs:
            log.log(_LOG_LEVEL.get(line.severity, logging.DEBUG), "%s", line.text)
        for severity, text in texts:
            self.link.send_statustext(severity, text)

    def ready(self, now_s: float) -> bool:
        """What systemd's READY=1 waits for: the FC link, a GNSS fix, the fleet session."""
        fleet_ok = self.fleet is None or self.fleet.link.is_open
        return self.core.ready(self.link.fc_alive(now_s), fleet_ok)

    def status_line(self) -> str:
        return self.core.status_line()

    def shutdown(self, now_s: float, reason: str) -> None:
        """Neutral thrust, say so, and hand the sticks back."""
        result = self.core.stop(now_s, self.fleet_time_s(), reason)
        self.apply(dataclasses.replace(result, command=None))
        for _ in range(3):  # a lost frame must not leave the last thrust applied for 3 s
            self.link.send_neutral()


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
            figures = median_p99(r[i] * scale for r in self._rows)
            if figures is not None:
                out[f"{name}_median"], out[f"{name}_p99"] = figures
        return out


def plan_types(ship: ResolvedShip) -> tuple[int, ...]:
    """MAV_MISSION_TYPE_* the link keeps in sync with the FC: the mission when the path is
    the FC's, the fence when its zones are (docs/ground-station.md)."""
    path = ship.config.path
    master = ship.fleet is not None and ship.fleet.config.mission_master == ship.config.boat_id
    types = (MISSION,) if master or (path is not None and path.source == "fc") else ()
    if ship.fence.source == "fc":
        types += (FENCE,)
    return types


def run(
    ship: ResolvedShip, clock: Clock, stop: threading.Event, trial: TrialPlan | None = None
) -> int:
    """The service loop, or with `trial` a sea trial (docs/sea-trials.md): the same loop, the
    trial's runner around the tick, no fleet link, and the loop ends with the trial.
    Returns the process exit code (a trial: 0 completed, 1 aborted or refused)."""
    cfg = ship.config
    run_dir = new_run_dir(ship.records_dir, cfg.boat_id)
    removed = prune_runs(ship.records_dir, round(cfg.records.max_total_mb * 1e6), keep=run_dir)
    log_handler = _run_log(run_dir)
    if removed:
        log.info("records: removed %d oldest run(s) to stay under %g MB", len(removed),
                 cfg.records.max_total_mb)  # fmt: skip
    notifier = ServiceNotifier(SdNotify.from_env())
    link = FlightControllerLink(
        cfg.link, thruster_kind=cfg.thrusters.kind, plan_types=plan_types(ship)
    )
    link.open()
    link_monitor = LinkMonitor(link)  # says what keeps the link from working, and when
    if cfg.records.tlog:
        link.start_tlog(str(run_dir / "mavlink.tlog"))
    recorder = (
        CsvRecord(run_dir / "state.csv", RECORD_COLUMNS, cfg.records.flush_interval_s)
        if cfg.records.csv
        else None
    )
    with_fleet = ship.fleet is not None and trial is None
    fleet = open_fleet(ship, clock.speed_factor()) if with_fleet else None
    if fleet is not None and ship.fleet is not None and ship.fleet.security.insecure:
        # Said to the ground station too: an operator must know the fleet is unauthenticated.
        link.send_statustext(SEVERITY_WARNING, "USV fleet INSECURE: no TLS, no signatures")
    onboard = Onboard(ship, link, clock.fleet_time_s, recorder, fleet, loop_time_s=clock.now_s)
    if trial is not None:
        onboard.trial = TrialRunner(onboard.core, trial, str(run_dir))
        onboard.trial_record = CsvRecord(
            run_dir / "trial.csv", TRIAL_COLUMNS, cfg.records.flush_interval_s
        )
        write_trial_json(run_dir, ship, onboard.trial)
        log.info("trial %s", plan_summary(trial))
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
    # up to two (docs/method.md §6.3's extrapolation covers the rest).
    t_next = clock.now_s() + (-clock.fleet_time_s()) % period
    stats = LoopStats()
    last_prune_s = clock.now_s()
    code = 0
    ended = "stopped by a signal"  # why the loop ended, should a trial still be running
    try:
        while not stop.is_set():
            if not clock.sleep_until(t_next):
                log.info("clock stopped: exiting")
                ended = "the clock stopped"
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
            for level, line in link_monitor.update(now):
                log.log(level, "%s", line)
            # systemd: WATCHDOG=1 only from ticks that met their deadline (wall clock).
            status = link_monitor.status(onboard.status_line())
            notifier.tick(time.monotonic(), late < period, onboard.ready(now), status)
            if now - last_prune_s >= _PRUNE_INTERVAL_S:
                prune_runs(ship.records_dir, round(cfg.records.max_total_mb * 1e6), keep=run_dir)
                last_prune_s = now
            if onboard.trial is not None and onboard.trial.finished:
                break
            t_next += period
    except Exception:
        log.exception("loop failed")
        code = 1
        ended = "the loop failed"
    finally:
        notifier.stopping("stopping: neutral thrust, closing records")
        runner = onboard.trial
        if runner is not None:
            runner.stop(ended)
            onboard.say_trial_end()
        onboard.shutdown(clock.now_s(), "trial over" if runner is not None else "service stopping")
        link.close()
        if fleet is not None:
            log.info("fleet counters %s", json.dumps(fleet.counters()))
            fleet.close()  # a zenoh session left open hangs the exit (docs/design.md §4)
        if recorder is not None:
            recorder.close()
        if onboard.trial_record is not None:
            onboard.trial_record.close()
        if runner is not None:
            write_trial_json(run_dir, ship, runner)
            if not runner.completed:
                log.error(
                    "trial %s %s: %s (record %s)",
                    runner.plan.manoeuvre, runner.status, runner.end_reason, run_dir,
                )  # fmt: skip
                code = 1
        log.info("loop stats %s", json.dumps(stats.summary()))
        log.info(
            "stopped: overruns %d, link counters %s, estimator %s",
            onboard.overruns, dict(link.counters), onboard.estimator.counters(),
        )  # fmt: skip
        logging.getLogger().removeHandler(log_handler)
        log_handler.close()
    return code


def write_trial_json(run_dir: Path, ship: ResolvedShip, runner: TrialRunner) -> None:
    """trial.json, replaced whole (written beside, fsynced, renamed), so a crash leaves the old
    one or the new one, never a torn one."""
    cfg = ship.config
    doc = trial_document(
        runner.plan, cfg.boat_id, str((ship.source.parent / cfg.vessel).resolve()),
        cfg.thrusters, cfg.estimator, cfg.loop.rate_hz, runner.completed,
        runner.end_reason or "running", runner.start,
    )  # fmt: skip
    path = run_dir / "trial.json"
    tmp = run_dir / ".trial.json.tmp"
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(json.dumps(doc, indent=2) + "\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fsync_dir(run_dir)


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
    fleet_cfg = ship.fleet.config
    spec = fleet_cfg.formation
    table = PeerTable(
        fleet_cfg.fleet_id,
        ship.config.boat_id,
        fleet_cfg.members,
        ship.fleet.neighbours,
        stale_after_s=(
            spec.coordination.stale_after_s
            if spec is not None
            else fleet_cfg.separation.stale_after_s
        ),
        auth=ship.fleet.security.auth(),
    )
    # Zenoh's lease runs on wall time: on the bench it is divided by the rig's speed factor.
    ref = ship.config.fleet
    drop = ref.drop_samples_from if ref is not None else None
    link = FleetLink(
        ship.fleet.zenoh,
        table,
        wall_time_scale=speed_factor,
        drop_from=drop.boat if drop is not None else None,
        drop_fraction=drop.fraction if drop is not None else 0.0,
        drop_seed=drop.seed if drop is not None else 0,
        signer=ship.fleet.security.signer,
        security=transport_for(ship.fleet.security, fleet_cfg.fleet_id, fleet_cfg.mission_master),
    )
    if drop is not None:
        log.warning(
            "fleet: BENCH FAULT: dropping %.0f %% of %s's samples (seed %d): "
            "fleet.drop_samples_from must not be set at sea",
            100.0 * drop.fraction, drop.boat, drop.seed,
        )  # fmt: skip
    security = ship.fleet.security
    if security.insecure:
        log.warning("fleet: %s", security.summary())
    else:
        log.info("fleet: %s", security.summary())
    for warning in security.warnings:
        log.warning("fleet: keys: %s", warning)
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
