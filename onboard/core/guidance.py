"""Adaptive-lookahead integral line-of-sight guidance (docs/method.md §4), with its baselines.

One configuration covers the four laws the project compares (docs/method.md §4.4):
- plain LOS: fixed lookahead (delta_chi_m = 0), gamma = 0;
- the paper's Algorithm 1: fixed lookahead 8 m, gamma 0.005, no anti-windup;
- the paper's Algorithm 2: adaptive lookahead (paper eq. 30 with |y_e|), gamma 0.0009;
- recommended: adaptive lookahead, projection and gating anti-windup, sideslip feed-forward,
  analytic psi_d_dot, gamma 0.002.

The functions are pure: the path-parameter w and the drift estimate beta_hat are states the caller
integrates (onboard.core.autopilot), here we only compute their derivatives.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from onboard.core.angles import wrap
from onboard.core.estimate import NavState
from onboard.core.path import Path, errors
from onboard.core.schema import num
from onboard.core.vessel import VesselModel


@dataclass(frozen=True)
class GuidanceConfig:
    """Guidance parameters; defaults are docs/method.md §7's recommended single-boat set."""

    delta_min_m: float = num(default=6.0, gt=0.0, unit="m")
    delta_chi_m: float = num(default=8.0, min=0.0, unit="m")  # 0: fixed lookahead delta_min_m
    sigma: float = num(default=3.0, min=0.0, unit="1/sqrt(m)")
    # y0 of the smooth rho = (y^2 + y0^2)^(1/4) - y0^(1/2) (docs/method.md §4.1); 0 = the paper's
    # |y|^(1/2).
    rho_smoothing_m: float = num(default=0.0, min=0.0, unit="m")
    gamma: float = num(default=0.002, min=0.0, unit="1/m^2")  # adaptation gain; 0 = no integral
    anti_windup: bool = True  # projection and gating (docs/method.md §4.3)
    beta_max_rad: float = num(default=0.25, gt=0.0, max=1.5, unit="rad")
    y_gate_m: float = num(default=10.0, gt=0.0, unit="m")
    freeze_when_torque_saturated: bool = True
    # beta_ff of docs/method.md §4.2. `measured`: the (filtered) measured sideslip. `model`: the
    # sideslip the zero dynamics v_b_dot = X(u) r + Y v_b would build up if the boat turned exactly
    # at the path's own rate gamma_p_dot (no feedback from the boat's motion): see docs/method.md
    # §8.
    sideslip_feedforward: Literal["measured", "model", "off"] = "model"
    # Low-pass time constant on the measured sideslip before it is fed forward. The raw feed-forward
    # closes a fast loop psi -> v_b -> psi_d of gain about -X(u)/u (0.76 at 3 m/s) that limit-cycles
    # under model mismatch; see docs/method.md §8. 0 = unfiltered.
    sideslip_filter_s: float = num(default=1.0, min=0.0, max=30.0, unit="s")
    # Include beta_ff_dot in psi_d_dot (docs/method.md §4.5). With `measured` and no filter this is
    # docs/method.md's literal form, which limit-cycles with the recommended gains (docs/method.md
    # §8).
    sideslip_rate_feedforward: bool = True
    adaptation_speed: Literal["relative", "ground"] = "relative"
    # path-parameter update gain (docs/method.md §3.2)
    k_s: float = num(default=1.0, min=0.0, unit="1/s")
    psi_d_dot: Literal["analytic", "none"] = "analytic"  # docs/method.md §4.5
    # Lookahead floor from the turning ability (docs/method.md §5.4-4); used when a torque limit is
    # set.
    lookahead_floor: bool = True
    d_turn: float = num(default=1.0, gt=0.0)


@dataclass(frozen=True, slots=True)
class GuidanceOutput:
    psi_d_rad: float
    psi_d_dot_rad_s: float
    x_e_m: float
    y_e_m: float
    w_dot: float
    beta_hat_dot: float
    lookahead_m: float
    gamma_p_rad: float
    kappa_per_m: float
    v_b_ff_dot_mps2: float


def lookahead(cfg: GuidanceConfig, y_e_m: float) -> tuple[float, float]:
    """Delta(y_e) of paper eq. (30) as corrected in docs/method.md §4.1, and h'(y) = d(y/Delta)/dy
    (4.5)."""
    if cfg.delta_chi_m == 0.0 or cfg.sigma == 0.0:
        delta = cfg.delta_min_m + cfg.delta_chi_m
        return delta, 1.0 / delta
    a = abs(y_e_m)
    y0 = cfg.rho_smoothing_m
    if y0 > 0.0:
        q = (a * a + y0 * y0) ** 0.25
        rho = q - math.sqrt(y0)
        # y rho'(y) = y^2 / (2 (y^2 + y0^2)^(3/4))
        y_rho_prime = a * a / (2.0 * q**3)
    else:
        rho = math.sqrt(a)
        y_rho_prime = 0.5 * rho
    decay = cfg.delta_chi_m * math.exp(-cfg.sigma * rho)
    delta = cfg.delta_min_m + decay
    # h' = 1/Delta - y Delta'/Delta^2, with y Delta' = -sigma decay y rho'(y).
    return delta, 1.0 / delta + cfg.sigma * decay * y_rho_prime / (delta * delta)


def guide(
    cfg: GuidanceConfig,
    vessel: VesselModel,
    path: Path,
    nav: NavState,
    w: float,
    beta_hat: float,
    r_max_rad_s: float | None,
    torque_saturated: bool,
    v_b_ff_mps: float,
) -> GuidanceOutput:
    """One guidance evaluation at path parameter w (docs/method.md §7, steps 2-3).

    v_b_ff_mps is the feed-forward sideslip state (model or filtered measurement); its rate is
    returned for the caller to integrate.
    """
    f = path.frame(w)
    x_e, y_e = errors(f, nav.x_m, nav.y_m)
    c, s = math.cos(f.gamma_p_rad), math.sin(f.gamma_p_rad)
    v_t = nav.vg_x_mps * c + nav.vg_y_mps * s
    v_n = -nav.vg_x_mps * s + nav.vg_y_mps * c
    # docs/method.md §3.2: w_dot = (v_g.t + k_s x_e)/|p'|, which keeps x_e -> 0 (replaces paper's
    # U/|p'|).
    w_dot = (v_t + cfg.k_s * x_e) / f.ds_dw
    gamma_p_dot = f.kappa_per_m * f.ds_dw * w_dot
    y_e_dot = v_n - gamma_p_dot * x_e

    delta, h_prime = lookahead(cfg, y_e)
    gain_scale = 1.0
    U_rel = math.hypot(nav.u_mps, nav.v_b_mps)
    if cfg.lookahead_floor and r_max_rad_s is not None and r_max_rad_s > 0.0:
        # docs/method.md §5.4-4: turn radius, or the near-path LOS rate demand U |y_e| / Delta^2 <=
        # r_max.
        U_g = math.hypot(nav.vg_x_mps, nav.vg_y_mps)
        radius = U_g / r_max_rad_s
        near = math.sqrt(U_g * abs(y_e) / r_max_rad_s)
        floor = cfg.d_turn * min(radius, near)
        if floor > delta:
            # keep the adaptation's damping (docs/method.md §5.4-4)
            gain_scale = (delta / floor) ** 2
            delta = floor
            h_prime = 1.0 / delta if radius <= near else 0.5 / delta

    beta_ff = 0.0
    beta_ff_dot = 0.0
    v_b_ff_dot = 0.0
    if cfg.sideslip_feedforward != "off":
        u_ff = max(nav.u_mps, 0.5)
        v_ff = v_b_ff_mps
        if cfg.sideslip_feedforward == "model":
            # The zero dynamics (docs/method.md §2.4) driven by the path's turn rate instead of r.
            v_b_ff_dot = vessel.X(u_ff) * gamma_p_dot + vessel.Y(u_ff) * v_ff
        elif cfg.sideslip_filter_s > 0.0:
            v_b_ff_dot = (nav.v_b_mps - v_ff) / cfg.sideslip_filter_s
        else:
            # docs/method.md §4.2 / 4.5 literally: the measured sideslip and its model rate.
            v_ff = nav.v_b_mps
            v_b_ff_dot = vessel.v_b_dot(nav.u_mps, nav.v_b_mps, nav.r_rad_s)
        beta_ff = math.atan2(v_ff, u_ff)
        if cfg.sideslip_rate_feedforward:
            beta_ff_dot = u_ff * v_b_ff_dot / (u_ff * u_ff + v_ff * v_ff)

    beta_hat_dot = 0.0
    if cfg.gamma > 0.0:
        U = U_rel if cfg.adaptation_speed == "relative" else math.hypot(nav.vg_x_mps, nav.vg_y_mps)
        # Paper eq. (29) with docs/method.md §4.3's corrections.
        beta_hat_dot = (
            gain_scale
            * cfg.gamma
            * U
            * delta
            * y_e
            / math.sqrt(delta * delta + (y_e + delta * beta_hat) ** 2)
        )
        if cfg.anti_windup:
            if abs(y_e) >= cfg.y_gate_m:
                beta_hat_dot = 0.0  # gate: no adaptation during the approach
            elif (beta_hat >= cfg.beta_max_rad and beta_hat_dot > 0.0) or (
                beta_hat <= -cfg.beta_max_rad and beta_hat_dot < 0.0
            ):
                beta_hat_dot = 0.0  # projection onto [-beta_max, beta_max]
        if cfg.freeze_when_torque_saturated and torque_saturated:
            beta_hat_dot = 0.0

    e = y_e / delta + beta_hat
    # docs/method.md §4.2: psi_d = gamma_p - beta_ff - atan(y_e/Delta + beta_hat).
    psi_d = wrap(f.gamma_p_rad - beta_ff - math.atan(e))
    psi_d_dot = 0.0
    if cfg.psi_d_dot == "analytic":
        psi_d_dot = gamma_p_dot - beta_ff_dot - (h_prime * y_e_dot + beta_hat_dot) / (1.0 + e * e)
    return GuidanceOutput(
        psi_d, psi_d_dot, x_e, y_e, w_dot, beta_hat_dot, delta, f.gamma_p_rad, f.kappa_per_m,
        v_b_ff_dot,
    )  # fmt: skip
