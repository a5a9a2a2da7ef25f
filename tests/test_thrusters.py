"""Thruster model: mixer equations, round trips, saturation priority, PWM encoding."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.core.thrusters import (
    PwmChannel,
    ThrusterConfig,
    achievable_limits,
    forces_to_normalised,
    normalised_to_forces,
    normalised_to_pwm,
    pwm_to_normalised,
)

SKID = ThrusterConfig(
    kind="skid", max_forward_thrust_n=40.0, max_reverse_thrust_n=25.0, lever_arm_m=0.3
)
SEPARATE = ThrusterConfig(
    kind="separate", max_forward_thrust_n=60.0, max_reverse_thrust_n=30.0, max_yaw_moment_nm=12.0
)

unit = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False)
expo = st.floats(min_value=0.0, max_value=1.0, allow_nan=False)
any_float = st.floats(allow_nan=True, allow_infinity=True)


def skid_cfg(e: float) -> ThrusterConfig:
    return ThrusterConfig(
        kind="skid",
        max_forward_thrust_n=40.0,
        max_reverse_thrust_n=25.0,
        lever_arm_m=0.3,
        thrust_expo=e,
    )


def separate_cfg(e: float) -> ThrusterConfig:
    return ThrusterConfig(
        kind="separate",
        max_forward_thrust_n=60.0,
        max_reverse_thrust_n=30.0,
        max_yaw_moment_nm=12.0,
        thrust_expo=e,
    )


@pytest.mark.parametrize(
    "kwargs",
    [
        {"kind": "skid", "max_forward_thrust_n": 10.0, "max_reverse_thrust_n": 5.0},
        {"kind": "separate", "max_forward_thrust_n": 10.0, "max_reverse_thrust_n": 5.0},
        {
            "kind": "skid",
            "max_forward_thrust_n": -1.0,
            "max_reverse_thrust_n": 5.0,
            "lever_arm_m": 1,
        },
        {"kind": "skid", "max_forward_thrust_n": math.nan, "max_reverse_thrust_n": 5.0},
        {
            "kind": "skid",
            "max_forward_thrust_n": 1.0,
            "max_reverse_thrust_n": 1.0,
            "lever_arm_m": 1.0,
            "thrust_expo": 1.5,
        },
        {"kind": "boat", "max_forward_thrust_n": 1.0, "max_reverse_thrust_n": 1.0},
    ],
)
def test_config_rejects_bad_values(kwargs: dict[str, object]) -> None:
    with pytest.raises(ValueError):
        ThrusterConfig(**kwargs)  # type: ignore[arg-type]


def test_achievable_limits() -> None:
    assert achievable_limits(SKID) == pytest.approx((-50.0, 80.0, 65.0 * 0.3))
    assert achievable_limits(SEPARATE) == (-30.0, 60.0, 12.0)


@given(t=unit, s=unit)
def test_skid_mixer_equations_inside_the_diamond(t: float, s: float) -> None:
    if abs(t) + abs(s) > 1.0:
        return
    left, right = t + s, t - s

    def thrust(m: float) -> float:
        return m * (40.0 if m >= 0 else 25.0)

    T_u, T_r = normalised_to_forces(SKID, t, s)
    assert T_u == pytest.approx(thrust(left) + thrust(right), abs=1e-9)
    assert T_r == pytest.approx((thrust(left) - thrust(right)) * 0.3, abs=1e-9)


def test_positive_steering_turns_to_starboard() -> None:
    # Left thruster pushes more -> clockwise (positive) yaw moment in NED.
    T_u, T_r = normalised_to_forces(SKID, 0.0, 0.5)
    assert T_u == pytest.approx(0.5 * 40.0 - 0.5 * 25.0)
    assert T_r > 0.0


def test_flight_controller_scales_back_out_of_range_commands() -> None:
    # MOT_STR_THR_MIX = 0.5: |t| + |s| = 2 -> both halved -> left full ahead, right stopped.
    T_u, T_r = normalised_to_forces(SKID, 1.0, 1.0)
    assert T_u == pytest.approx(40.0)
    assert T_r == pytest.approx(40.0 * 0.3)
    steer_first = ThrusterConfig(
        kind="skid",
        max_forward_thrust_n=40.0,
        max_reverse_thrust_n=25.0,
        lever_arm_m=0.3,
        fc_steering_throttle_mix=1.0,
    )
    T_u, T_r = normalised_to_forces(steer_first, 1.0, 1.0)
    assert T_u == pytest.approx(40.0 - 25.0)
    assert T_r == pytest.approx(65.0 * 0.3)


@settings(max_examples=300)
@given(left=unit, right=unit, e=expo)
def test_skid_round_trip_forces(left: float, right: float, e: float) -> None:
    cfg = skid_cfg(e)
    left_n = left * (40.0 if left >= 0 else 25.0)
    right_n = right * (40.0 if right >= 0 else 25.0)
    T_u, T_r = left_n + right_n, (left_n - right_n) * 0.3
    t, s, saturated = forces_to_normalised(cfg, T_u, T_r)
    assert abs(t) + abs(s) <= 1.0 + 1e-12
    back_u, back_r = normalised_to_forces(cfg, t, s)
    assert back_u == pytest.approx(T_u, abs=1e-6)
    assert back_r == pytest.approx(T_r, abs=1e-6)
    assert not saturated or abs(left) > 1 - 1e-9 or abs(right) > 1 - 1e-9


@settings(max_examples=300)
@given(t=unit, s=unit, e=expo)
def test_skid_round_trip_sticks(t: float, s: float, e: float) -> None:
    if abs(t) + abs(s) > 1.0:
        return
    cfg = skid_cfg(e)
    T_u, T_r = normalised_to_forces(cfg, t, s)
    t2, s2, _ = forces_to_normalised(cfg, T_u, T_r)
    assert t2 == pytest.approx(t, abs=1e-7)
    assert s2 == pytest.approx(s, abs=1e-7)


@settings(max_examples=300)
@given(t=unit, s=unit, e=expo)
def test_separate_round_trip(t: float, s: float, e: float) -> None:
    cfg = separate_cfg(e)
    T_u, T_r = normalised_to_forces(cfg, t, s)
    assert T_r == pytest.approx(12.0 * s)
    t2, s2, saturated = forces_to_normalised(cfg, T_u, T_r)
    assert not saturated
    assert t2 == pytest.approx(t, abs=1e-7)
    assert s2 == pytest.approx(s, abs=1e-9)


def test_separate_ends_and_clipping() -> None:
    assert normalised_to_forces(SEPARATE, 1.0, -1.0) == pytest.approx((60.0, -12.0))
    assert normalised_to_forces(SEPARATE, -1.0, 1.0) == pytest.approx((-30.0, 12.0))
    assert normalised_to_forces(SEPARATE, 3.0, -7.0) == pytest.approx((60.0, -12.0))
    t, s, saturated = forces_to_normalised(SEPARATE, 500.0, -500.0)
    assert (t, s, saturated) == (1.0, -1.0, True)


def test_thrust_curve_is_applied_and_inverted() -> None:
    cfg = separate_cfg(0.5)
    # f(0.5) = 0.5 * 0.5 + 0.5 * 0.25 = 0.375 of max forward thrust.
    assert normalised_to_forces(cfg, 0.5, 0.0)[0] == pytest.approx(0.375 * 60.0)
    assert forces_to_normalised(cfg, 0.375 * 60.0, 0.0)[0] == pytest.approx(0.5)


def test_skid_keeps_yaw_moment_when_surge_is_unreachable() -> None:
    T_r = 6.0  # needs a 20 N difference between the sides
    t, s, saturated = forces_to_normalised(SKID, 200.0, T_r)
    assert saturated
    T_u, back_r = normalised_to_forces(SKID, t, s)
    assert back_r == pytest.approx(T_r)
    assert T_u == pytest.approx(2 * 40.0 - 20.0)  # as much surge as the moment leaves


def test_skid_clips_unreachable_yaw_moment_to_the_maximum() -> None:
    t, s, saturated = forces_to_normalised(SKID, 0.0, -1000.0)
    assert saturated
    T_u, T_r = normalised_to_forces(SKID, t, s)
    assert T_r == pytest.approx(-65.0 * 0.3)
    assert T_u == pytest.approx(40.0 - 25.0)  # the only surge possible at full moment


@settings(max_examples=300)
@given(T_u=any_float, T_r=any_float, e=expo, kind=st.sampled_from(["skid", "separate"]))
def test_any_request_gives_finite_in_range_sticks(
    T_u: float, T_r: float, e: float, kind: str
) -> None:
    cfg = skid_cfg(e) if kind == "skid" else separate_cfg(e)
    t, s, saturated = forces_to_normalised(cfg, T_u, T_r)
    assert math.isfinite(t) and math.isfinite(s)
    assert -1.0 <= t <= 1.0 and -1.0 <= s <= 1.0
    if kind == "skid":
        assert abs(t) + abs(s) <= 1.0 + 1e-12
    if not (math.isfinite(T_u) and math.isfinite(T_r)):
        assert (t, s, saturated) == (0.0, 0.0, True)
    T_u2, T_r2 = normalised_to_forces(cfg, t, s)
    assert math.isfinite(T_u2) and math.isfinite(T_r2)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_sticks_are_neutral(bad: float) -> None:
    assert normalised_to_forces(SKID, bad, bad) == (0.0, 0.0)
    assert normalised_to_pwm(PwmChannel(), bad) == 1500
    assert pwm_to_normalised(PwmChannel(), bad) == 0.0


def test_pwm_ends_trim_and_reversal() -> None:
    ch = PwmChannel()
    assert normalised_to_pwm(ch, 1.0) == 1900
    assert normalised_to_pwm(ch, -1.0) == 1100
    assert normalised_to_pwm(ch, 0.0) == 1500
    assert normalised_to_pwm(ch, 5.0) == 1900
    rev = PwmChannel(reversed=True)
    assert normalised_to_pwm(rev, 1.0) == 1100
    assert pwm_to_normalised(rev, 1100) == 1.0
    assert pwm_to_normalised(ch, 2500) == 1.0
    assert pwm_to_normalised(ch, 1515) == 0.0  # inside the 30 us dead zone


def test_small_commands_leave_the_dead_zone() -> None:
    ch = PwmChannel(dead_zone_us=30)
    assert normalised_to_pwm(ch, 1e-6) == 1531
    assert normalised_to_pwm(ch, -1e-6) == 1469
    assert pwm_to_normalised(ch, 1531) > 0.0
    assert pwm_to_normalised(ch, 1469) < 0.0


@settings(max_examples=300)
@given(v=unit, dz=st.integers(min_value=0, max_value=50), rev=st.booleans())
def test_pwm_round_trip_within_one_microsecond(v: float, dz: int, rev: bool) -> None:
    ch = PwmChannel(trim_us=1490, min_us=1000, max_us=2000, dead_zone_us=dz, reversed=rev)
    pwm = normalised_to_pwm(ch, v)
    assert 1000 <= pwm <= 2000
    back = pwm_to_normalised(ch, pwm)
    step = 1.0 / (490 - dz)  # one microsecond on the shorter side
    assert back == pytest.approx(v, abs=step)
    if v != 0.0:
        assert back != 0.0 and math.copysign(1.0, back) == math.copysign(1.0, v)


@given(a=unit, b=unit)
def test_pwm_is_monotonic(a: float, b: float) -> None:
    ch = PwmChannel()
    if a <= b:
        assert normalised_to_pwm(ch, a) <= normalised_to_pwm(ch, b)


def test_pwm_channel_validation() -> None:
    with pytest.raises(ValueError):
        PwmChannel(trim_us=1000, min_us=1100)
    with pytest.raises(ValueError):
        PwmChannel(dead_zone_us=400)
