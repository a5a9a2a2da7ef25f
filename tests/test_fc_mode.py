"""Flight-controller modes, in memory through the pure tick: HOLD after a failsafe is taken back,
HOLD by an operator is not."""

from __future__ import annotations

import math
from pathlib import Path

from onboard.app.config import load_ship, tick_setup
from onboard.core.supervisor import Mode
from onboard.core.telemetry import (
    ROVER_MODE_HOLD,
    ROVER_MODE_MANUAL,
    Attitude,
    GlobalPosition,
    GpsRaw,
    ServoOutput,
    StatusText,
    Telemetry,
)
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
    assert "USV fc-mode: HOLD, operator has control" in _texts(r)
    assert all(len(text) <= 50 for text in _texts(r))  # one STATUSTEXT each, unsplit
    assert core.supervisor.mode is Mode.FC_MODE
    assert "operator has control" in core.supervisor.reason
    assert r.command == (0.0, 0.0)  # neutral while the operator has it
    r = _tick(core, 20.0, ROVER_MODE_HOLD)
    assert r.mode_request is None  # still the operator's, until MANUAL is back
    _tick(core, 21.0, ROVER_MODE_MANUAL)
    r = _tick(core, 25.0, ROVER_MODE_HOLD)
    assert r.mode_request is None  # MANUAL came back, then HOLD with no failsafe: an operator's


def test_hold_right_after_the_fcs_own_failsafe_report_is_taken_back() -> None:
    core = _core()
    core.supervisor.mode = Mode.ACTIVE
    _tick(core, 10.0, ROVER_MODE_MANUAL, (StatusText(10.0, 4, "GCS Failsafe"),))
    r = _tick(core, 10.5, ROVER_MODE_HOLD)
    assert "USV fc-mode: HOLD, operator has control" not in _texts(r)
    assert r.mode_request == ROVER_MODE_MANUAL
    assert "waiting for MANUAL" in core.supervisor.reason


# ---- disarmed --------------------------------------------------------------------------------


def _still(
    core: OnboardCore, t_s: float, k: int, servo_trim: bool
) -> list[tuple[float | None, Telemetry]]:
    """A boat lying still at the datum, heading north: attitude and position every tick, a
    raw fix every fourth, and (optionally) the FC's servo outputs at trim every tenth."""
    lat, lon = core.setup.frame.to_geodetic(0.0, 0.0)
    boot_ms = round(t_s * 1000.0)
    msgs: list[tuple[float | None, Telemetry]] = [
        (t_s, Attitude(t_s, boot_ms, 0.0, 0.0, 0.0, 0.0)),
        (t_s, GlobalPosition(t_s, boot_ms, lat, lon, 0.0, 0.0, 0.0, 0.0, 0.0)),
    ]
    if k % 4 == 0:
        msgs.append((None, GpsRaw(t_s, boot_ms * 1000, 3, 12, 0.8, 0.5, 0.0, 0.0, lat, lon)))
    if servo_trim and k % 10 == 0:
        msgs.append((None, ServoOutput(t_s, (1500, 0, 1500) + (0,) * 13)))
    return msgs


def _run_still(
    core: OnboardCore, t0_s: float, t1_s: float, armed: bool, servo_trim: bool = False
) -> list[TickResult]:
    results = []
    for k in range(round(t0_s / 0.05), round(t1_s / 0.05)):
        t = k * 0.05
        inp = TickInput(
            t, t, True, _still(core, t, k, servo_trim), fc_alive=True,
            fc_mode=ROVER_MODE_MANUAL, fc_armed=armed,
        )  # fmt: skip
        results.append(core.tick(inp))
    return results


def test_disarmed_is_a_state_of_its_own_neutral_until_armed() -> None:
    core = _core()
    results = _run_still(core, 0.0, 20.0, armed=False)
    assert core.supervisor.mode is Mode.DISARMED
    texts = [text for r in results for text in _texts(r)]
    assert "USV disarmed: arm the FC to start" in texts
    # Neutral sticks (trim) on every command: Rover refuses to arm with them off neutral.
    commands = [r.command for r in results if r.command is not None]
    assert commands and all(c == (0.0, 0.0) for c in commands)
    nav = core.estimator.nav()
    assert nav is not None and abs(nav.u_mps) < 0.05  # no thrust believed, none applied
    assert core.last_control is None  # guidance and controller held
    results = _run_still(core, 20.0, 21.0, armed=True)
    assert core.supervisor.mode is Mode.ACTIVE
    assert "USV active: armed, engaged" in [text for r in results for text in _texts(r)]
    assert any(r.command not in (None, (0.0, 0.0)) for r in results)


def test_trim_on_the_fcs_outputs_means_no_thrust_for_the_estimator() -> None:
    """An FC that reports armed and MANUAL but outputs trim (SERVO_OUTPUT_RAW): the estimator
    predicts with no thrust, and does not explain the commanded thrust as a head current."""
    fed, blind = _core(), _core()
    _run_still(fed, 0.0, 20.0, armed=True, servo_trim=True)
    _run_still(blind, 0.0, 20.0, armed=True, servo_trim=False)
    assert fed.fc_outputs_neutral_ticks > 0 and blind.fc_outputs_neutral_ticks == 0
    fed_nav, blind_nav = fed.estimator.nav(), blind.estimator.nav()
    assert fed_nav is not None and blind_nav is not None
    fed_current = math.hypot(fed_nav.current_x_mps, fed_nav.current_y_mps)
    blind_current = math.hypot(blind_nav.current_x_mps, blind_nav.current_y_mps)
    assert fed_current < 0.05 < blind_current


def test_armed_before_the_first_fix_the_boat_is_still_starting_not_in_a_failsafe() -> None:
    core = _core()
    _tick(core, 1.0, ROVER_MODE_MANUAL)
    r = core.tick(TickInput(2.0, 2.0, True, [(None, StatusText(2.0, 6, "x"))], fc_alive=True,
                            fc_mode=ROVER_MODE_MANUAL, fc_armed=False))  # fmt: skip
    assert core.supervisor.mode is Mode.DISARMED
    r = core.tick(TickInput(3.0, 3.0, True, [(None, StatusText(3.0, 6, "x"))], fc_alive=True,
                            fc_mode=ROVER_MODE_MANUAL, fc_armed=True))  # fmt: skip
    assert core.supervisor.mode is Mode.STARTING, core.supervisor.reason
    assert core.supervisor.reason == "no fix yet"
    assert "USV starting: no fix yet" in _texts(r)


def test_an_operators_hold_while_disarmed_is_respected() -> None:
    core = _core()
    for t, mode in ((1.0, ROVER_MODE_MANUAL), (2.0, ROVER_MODE_HOLD), (5.0, ROVER_MODE_HOLD)):
        r = core.tick(TickInput(t, t, True, [(None, StatusText(t, 6, "x"))], fc_alive=True,
                                fc_mode=mode, fc_armed=False))  # fmt: skip
        assert r.mode_request is None  # seen leaving MANUAL, with no failsafe of the FC's own
    assert core.supervisor.mode is Mode.STARTING  # not yet up: it says what holds it
    assert core.supervisor.reason == "HOLD, operator has control"
