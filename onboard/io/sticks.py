"""Stick encoding: mixer-level (throttle, steering) in [-1, 1] -> the PWM the FC will apply.

Pure, no pymavlink. ArduPilot facts this relies on (Rover, master, read in GCS_Common.cpp,
RC_Channel.cpp and Rover/*.cpp):

* MANUAL_CONTROL for Rover: steering = **y**, throttle = **z** (not x/r), each turned into an
  RC override ``radio_min + (radio_max - radio_min) * (v + 1000) / 2000`` (integer, truncating).
* With ``PILOT_STEER_TYPE=0`` (default) Rover negates steering while the integer throttle
  control_in is negative (``Mode::get_pilot_input``). Set
  ``fc_reverses_steering_when_reversing=False`` when the vehicle has ``PILOT_STEER_TYPE=3``.
* ``AP_MotorsUGV::output_regular`` negates the steering output again while reversing on a
  vehicle that is not skid-steered (``separate`` thrusters: motor and rudder). With both
  negations a rudder boat's steering keeps its sign (checked on Rover 4.7's SITL motorboat:
  RC1 1700 gave SERVO1 1680 with RC3 at 1700 and at 1300); a skid boat's is negated once.
  :func:`encode_sticks` compensates for the net effect, decided on the same integer throttle
  reading as the FC's, so the yaw moment keeps the sign the controller asked for.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from onboard.core.thrusters import PwmChannel, ThrusterKind, normalised_to_pwm
from onboard.io.link_config import LinkConfig

INT16_MAX = 32767  # a MANUAL_CONTROL axis at INT16_MAX is "not sent" (releases that axis)


def _trunc_div(a: int, b: int) -> int:
    """C integer division (truncates toward zero), as the FC computes."""
    q = abs(a) // abs(b)
    return q if (a >= 0) == (b > 0) else -q


def fc_control_in(ch: PwmChannel, pwm: int, high_in: int) -> int:
    """The integer control_in ArduPilot reads from a PWM (RC_Channel::pwm_to_angle_dz_trim)."""
    r_in = min(max(pwm, ch.min_us), ch.max_us)
    trim_high = ch.trim_us + ch.dead_zone_us
    trim_low = ch.trim_us - ch.dead_zone_us
    sign = -1 if ch.reversed else 1
    if r_in > trim_high:
        return sign * _trunc_div(high_in * (r_in - trim_high), ch.max_us - trim_high)
    if r_in < trim_low:
        return sign * _trunc_div(high_in * (r_in - trim_low), trim_low - ch.min_us)
    return 0


def pwm_to_manual_control_axis(ch: PwmChannel, pwm: int) -> int:
    """MANUAL_CONTROL axis value whose RC override (GCS_MAVLINK::manual_override, truncating)
    is exactly ``pwm``."""
    span = ch.max_us - ch.min_us
    value = -_trunc_div(-(pwm - ch.min_us) * 2000, span) - 1000  # ceiling division
    return max(-1000, min(1000, value))


def manual_control_axis_to_pwm(ch: PwmChannel, value: int) -> int:
    return ch.min_us + _trunc_div((ch.max_us - ch.min_us) * (value + 1000), 2000)


@dataclass(frozen=True)
class StickCommand:
    """What one ``send_command`` put on the wire."""

    steering_pwm_us: int
    throttle_pwm_us: int
    steering_flipped: bool  # pre-compensated for the FC's net reversal


def fc_negates_steering_in_reverse(cfg: LinkConfig, thruster_kind: ThrusterKind) -> bool:
    """Whether the FC's net effect on steering while reversing is a negation: the pilot-input
    negation (PILOT_STEER_TYPE 0) and the regular-frame output negation (not skid) cancel."""
    return cfg.fc_reverses_steering_when_reversing != (thruster_kind == "separate")


def encode_sticks(
    cfg: LinkConfig, throttle: float, steering: float, thruster_kind: ThrusterKind = "skid"
) -> StickCommand:
    """PWM for the mixer-level (throttle, steering) in [-1, 1]; non-finite counts as 0."""
    throttle = throttle if math.isfinite(throttle) else 0.0
    steering = steering if math.isfinite(steering) else 0.0
    thr_pwm = normalised_to_pwm(cfg.throttle_channel, throttle)
    if cfg.command == "manual_control":
        # The FC rebuilds the PWM from the axis value; decide on what it will see.
        axis = pwm_to_manual_control_axis(cfg.throttle_channel, thr_pwm)
        thr_pwm = manual_control_axis_to_pwm(cfg.throttle_channel, axis)
    flipped = (
        fc_negates_steering_in_reverse(cfg, thruster_kind)
        and fc_control_in(cfg.throttle_channel, thr_pwm, 100) < 0
    )
    steer_pwm = normalised_to_pwm(cfg.steering_channel, -steering if flipped else steering)
    return StickCommand(steer_pwm, thr_pwm, flipped)
