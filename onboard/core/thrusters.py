"""Thruster model: surge force and yaw moment <-> normalised stick commands <-> PWM.

Pure functions, no I/O. The controller asks for a surge force ``T_u`` [N] and a yaw moment
``T_r`` [N m] (positive clockwise seen from above, i.e. a starboard turn in NED). The flight
controller (ArduPilot Rover in MANUAL mode) is driven with two normalised "stick" commands in
[-1, 1]: throttle on RC channel 3 and steering on RC channel 1. This module inverts what the
flight controller and the thrusters do with those sticks, and models it forwards again so the
controller can know the force that was actually applied after saturation.

What Rover does with the sticks (checked against ArduPilot master, Rover/mode.cpp and
libraries/AR_Motors/AP_MotorsUGV.cpp):

* ``Mode::get_pilot_input``: with the default ``PILOT_STEER_TYPE=0`` the steering stick is
  *negated while throttle is negative* ("vehicles reverse their rotation direction when backing
  up"). That happens on the RC input side, on the flight controller's integer reading of the
  PWM, so it is compensated where the PWM is made (``onboard.io.sticks``), not here: the
  (throttle, steering) of this module are what the mixer sees.
* ``AP_MotorsUGV::output_skid_steering``: left = throttle + steering, right = throttle -
  steering. When ``|throttle| + |steering| > 1`` it does not clip each side: it scales the pair
  back according to ``MOT_STR_THR_MIX`` (0.5 = fair share, the default). Commands produced by
  :func:`forces_to_normalised` always satisfy ``|throttle| + |steering| <= 1``, so the flight
  controller's own saturation logic never engages and the simple mixer is exact.
* ``AP_MotorsUGV::get_scaled_throttle``: with ``MOT_THST_EXPO = e`` the flight controller
  applies the *inverse* of the curve ``thrust = (1 - e) * out + e * out**2`` so that stick
  position is linear in thrust. ``thrust_expo`` here is therefore the curvature that remains
  end to end: 0 when the flight controller's ``MOT_THST_EXPO`` matches the thrusters (or they
  are linear), otherwise the thrusters' own expo with ``MOT_THST_EXPO = 0``.
* ``RC_Channel::pwm_to_angle_dz``: Rover gives RC1 and RC3 a 30 us dead zone by default
  (``RC1_DZ``/``RC3_DZ``, set in ``Rover::init_rc_in``). Overrides go through it too, so
  :class:`PwmChannel` encodes around the same dead zone; set ``dead_zone_us`` to the flight
  controller's ``RCn_DZ``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

ThrusterKind = Literal["separate", "skid"]

# Interpolation point of MOT_STR_THR_MIX at which steering and throttle share the loss fairly.
_FAIR_MIX = 0.5


@dataclass(frozen=True)
class ThrusterConfig:
    """Thruster geometry and limits.

    ``separate``: throttle drives surge force from ``-max_reverse_thrust_n`` to
    ``max_forward_thrust_n``; steering drives yaw moment linearly to ``max_yaw_moment_nm``.

    ``skid``: two fixed thrusters mixed by the flight controller; ``max_forward_thrust_n`` and
    ``max_reverse_thrust_n`` are *per side*; ``lever_arm_m`` is half the distance between them.
    """

    kind: ThrusterKind
    max_forward_thrust_n: float
    max_reverse_thrust_n: float
    max_yaw_moment_nm: float = 0.0
    lever_arm_m: float = 0.0
    # End-to-end curvature of stick -> thrust, like MOT_THST_EXPO: thrust fraction
    # f(c) = (1 - e) * c + e * c**2 for stick magnitude c in [0, 1].
    thrust_expo: float = 0.0
    # ArduPilot MOT_STR_THR_MIX, used only to model out-of-range commands in the forward model.
    fc_steering_throttle_mix: float = 0.5

    def __post_init__(self) -> None:
        def positive(name: str, value: float) -> None:
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name}: must be finite and > 0, got {value!r}")

        if self.kind not in ("separate", "skid"):
            raise ValueError(f"kind: must be 'separate' or 'skid', got {self.kind!r}")
        positive("max_forward_thrust_n", self.max_forward_thrust_n)
        positive("max_reverse_thrust_n", self.max_reverse_thrust_n)
        if self.kind == "separate":
            positive("max_yaw_moment_nm", self.max_yaw_moment_nm)
        else:
            positive("lever_arm_m", self.lever_arm_m)
        if not (math.isfinite(self.thrust_expo) and 0.0 <= self.thrust_expo <= 1.0):
            raise ValueError(f"thrust_expo: must be in [0, 1], got {self.thrust_expo!r}")
        mix = self.fc_steering_throttle_mix
        if not (math.isfinite(mix) and 0.0 <= mix <= 1.0):
            raise ValueError(f"fc_steering_throttle_mix: must be in [0, 1], got {mix!r}")


@dataclass(frozen=True)
class PwmChannel:
    """One RC input channel of the flight controller (RCn_MIN/TRIM/MAX/REVERSED/DZ)."""

    trim_us: int = 1500
    min_us: int = 1100
    max_us: int = 1900
    reversed: bool = False
    # Must equal the flight controller's RCn_DZ (Rover's default is 30 us for RC1 and RC3).
    dead_zone_us: int = 30

    def __post_init__(self) -> None:
        if not (800 <= self.min_us < self.trim_us < self.max_us <= 2200):
            raise ValueError(
                f"trim_us: need 800 <= min_us < trim_us < max_us <= 2200, got "
                f"min={self.min_us} trim={self.trim_us} max={self.max_us}"
            )
        span_us = min(self.trim_us - self.min_us, self.max_us - self.trim_us)
        if not (0 <= self.dead_zone_us < span_us):
            raise ValueError(f"dead_zone_us: must be in [0, {span_us}), got {self.dead_zone_us}")


def _finite_or_zero(value: float) -> float:
    return value if math.isfinite(value) else 0.0


def _clip(value: float, low: float, high: float) -> float:
    return low if value < low else high if value > high else value


def _curve(cfg: ThrusterConfig, stick: float) -> float:
    """Thrust fraction in [-1, 1] for a motor stick in [-1, 1] (odd extension of the curve)."""
    e = cfg.thrust_expo
    c = abs(stick)
    f = (1.0 - e) * c + e * c * c
    return math.copysign(f, stick)


def _curve_inverse(cfg: ThrusterConfig, fraction: float) -> float:
    """Motor stick in [-1, 1] giving a thrust fraction in [-1, 1].

    The root of e*c**2 + (1 - e)*c - f = 0 that AP_MotorsUGV::get_scaled_throttle computes,
    written as 2f / ((1 - e) + sqrt(...)) so it stays exact as e -> 0.
    """
    e = cfg.thrust_expo
    f = min(abs(fraction), 1.0)
    if f == 0.0:
        return 0.0
    c = 2.0 * f / ((1.0 - e) + math.sqrt((1.0 - e) ** 2 + 4.0 * e * f))
    return math.copysign(_clip(c, 0.0, 1.0), fraction)


def _side_thrust_n(cfg: ThrusterConfig, stick: float) -> float:
    limit_n = cfg.max_forward_thrust_n if stick >= 0.0 else cfg.max_reverse_thrust_n
    return _curve(cfg, stick) * limit_n


def _side_stick(cfg: ThrusterConfig, thrust_n: float) -> float:
    limit_n = cfg.max_forward_thrust_n if thrust_n >= 0.0 else cfg.max_reverse_thrust_n
    return _curve_inverse(cfg, _clip(thrust_n / limit_n, -1.0, 1.0))


def _fc_skid_mix(cfg: ThrusterConfig, throttle: float, steering: float) -> tuple[float, float]:
    """AP_MotorsUGV::output_skid_steering with MOT_THST_ASYM = 1: (left, right) motor sticks."""
    saturation = abs(throttle) + abs(steering)
    if saturation > 1.0:
        mix = cfg.fc_steering_throttle_mix
        fair = 1.0 / saturation
        if mix >= _FAIR_MIX:
            # Prioritise steering: keep more of it, throttle takes what is left.
            steering *= fair + (1.0 - fair) * (mix - _FAIR_MIX) / _FAIR_MIX
            throttle = math.copysign(1.0 - abs(steering), throttle) if throttle != 0.0 else 0.0
        else:
            throttle *= fair + (1.0 - fair) * (_FAIR_MIX - mix) / _FAIR_MIX
            steering = math.copysign(1.0 - abs(throttle), steering)
    left = _clip(throttle + steering, -1.0, 1.0)
    right = _clip(throttle - steering, -1.0, 1.0)
    return left, right


def achievable_limits(cfg: ThrusterConfig) -> tuple[float, float, float]:
    """(T_u_min [N], T_u_max [N], T_r_max [N m]) each reachable alone, for the controller's
    saturation layer. ``T_r`` is symmetric: [-T_r_max, T_r_max]."""
    if cfg.kind == "separate":
        return -cfg.max_reverse_thrust_n, cfg.max_forward_thrust_n, cfg.max_yaw_moment_nm
    forward_n, reverse_n = cfg.max_forward_thrust_n, cfg.max_reverse_thrust_n
    # Full yaw moment needs one side full ahead and the other full astern.
    return -2.0 * reverse_n, 2.0 * forward_n, (forward_n + reverse_n) * cfg.lever_arm_m


def normalised_to_forces(
    cfg: ThrusterConfig, throttle: float, steering: float
) -> tuple[float, float]:
    """(T_u [N], T_r [N m]) the flight controller and thrusters produce for stick commands.

    Non-finite sticks count as neutral; sticks are clipped to [-1, 1] like the flight
    controller's RC input is.
    """
    throttle = _clip(_finite_or_zero(throttle), -1.0, 1.0)
    steering = _clip(_finite_or_zero(steering), -1.0, 1.0)
    if cfg.kind == "separate":
        return _side_thrust_n(cfg, throttle), steering * cfg.max_yaw_moment_nm
    left, right = _fc_skid_mix(cfg, throttle, steering)
    left_n = _side_thrust_n(cfg, left)
    right_n = _side_thrust_n(cfg, right)
    return left_n + right_n, (left_n - right_n) * cfg.lever_arm_m


def forces_to_normalised(
    cfg: ThrusterConfig, T_u_n: float, T_r_nm: float
) -> tuple[float, float, bool]:
    """Stick commands (throttle, steering, saturated) that produce T_u and T_r.

    ``saturated`` is True when the request could not be met exactly (or was not finite, in
    which case the result is neutral: never NaN to the actuators).

    Priority for ``skid`` when both cannot be met: the yaw moment first (clipped only to what
    the pair can give at all), then the surge force as close as possible to the request with
    that moment. Heading control keeps the boat on its path; losing surge only slows it.
    """
    if not (math.isfinite(T_u_n) and math.isfinite(T_r_nm)):
        return 0.0, 0.0, True
    if cfg.kind == "separate":
        t_min, t_max, r_max = achievable_limits(cfg)
        surge_n = _clip(T_u_n, t_min, t_max)
        yaw_nm = _clip(T_r_nm, -r_max, r_max)
        saturated = surge_n != T_u_n or yaw_nm != T_r_nm
        throttle = _side_stick(cfg, surge_n)
        steering = yaw_nm / cfg.max_yaw_moment_nm
    else:
        forward_n, reverse_n = cfg.max_forward_thrust_n, cfg.max_reverse_thrust_n
        # Sum and difference of the two side thrusts: S = L + R = T_u, D = L - R = T_r / a.
        diff_max_n = forward_n + reverse_n
        diff_n = _clip(T_r_nm / cfg.lever_arm_m, -diff_max_n, diff_max_n)
        # With |D| fixed, both sides stay in [-reverse, forward] iff S lies in this interval.
        sum_n = _clip(T_u_n, -2.0 * reverse_n + abs(diff_n), 2.0 * forward_n - abs(diff_n))
        saturated = diff_n != T_r_nm / cfg.lever_arm_m or sum_n != T_u_n
        left = _side_stick(cfg, 0.5 * (sum_n + diff_n))
        right = _side_stick(cfg, 0.5 * (sum_n - diff_n))
        # Inverse of left = t + s, right = t - s; |t| + |s| = max(|left|, |right|) <= 1.
        throttle = 0.5 * (left + right)
        steering = 0.5 * (left - right)
    return _clip(throttle, -1.0, 1.0), _clip(steering, -1.0, 1.0), saturated


def normalised_to_pwm(ch: PwmChannel, value: float) -> int:
    """PWM [us] for a stick in [-1, 1]; the inverse of RC_Channel::pwm_to_angle_dz.

    Non-finite input gives trim. Any non-zero value lands outside the dead zone so the flight
    controller sees it; the magnitude is linear from the edge of the dead zone to the end.
    """
    value = _clip(_finite_or_zero(value), -1.0, 1.0)
    if ch.reversed:
        value = -value
    if value == 0.0:
        return ch.trim_us
    # A non-zero value always leaves the dead zone, so its sign reaches the flight controller.
    if value > 0.0:
        edge = ch.trim_us + ch.dead_zone_us
        pwm = max(round(edge + value * (ch.max_us - edge)), edge + 1)
    else:
        edge = ch.trim_us - ch.dead_zone_us
        pwm = min(round(edge + value * (edge - ch.min_us)), edge - 1)
    return int(_clip(pwm, ch.min_us, ch.max_us))


def pwm_to_normalised(ch: PwmChannel, pwm: float) -> float:
    """Stick in [-1, 1] the flight controller reads from a PWM [us] (RC_Channel::pwm_to_angle_dz,
    without its integer truncation). Non-finite input gives 0."""
    if not math.isfinite(pwm):
        return 0.0
    pwm = _clip(pwm, ch.min_us, ch.max_us)
    high_edge = ch.trim_us + ch.dead_zone_us
    low_edge = ch.trim_us - ch.dead_zone_us
    if pwm > high_edge:
        value = (pwm - high_edge) / (ch.max_us - high_edge)
    elif pwm < low_edge:
        value = (pwm - low_edge) / (low_edge - ch.min_us)
    else:
        value = 0.0
    return -value if ch.reversed else value
