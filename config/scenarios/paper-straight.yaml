# docs/method.md §9 (a): the paper's straight-path experiment (Section 6.1, Figures 4-9).
# Path y = 0 (gamma_p = 0) from x = -200 m to 3000 m; start (30, -100) m, heading 45 deg, u0 = 0.5 m/s;
# u_d = 3 m/s; current 0.2 m/s towards 30 deg, so the true crab angle is about asin(0.1/3) = 0.033 rad.
# The base configuration is the recommended law; variants override only what they name.
name: paper-straight
description: Straight path in a constant current, traditional vs adaptive ILOS
vessel: ../vessels/paper-model.yaml
duration_s: 300
control_rate_hz: 20
plant_rate_hz: 100
settle_band_m: 0.5
steady_start_s: 150
current: {speed_mps: 0.2, direction_deg: 30}
path:
  waypoints: [[-200, 0], [3000, 0]]
mission: {speed_mps: 3.0}
boats:
  usv1:
    initial: {x_m: 30, y_m: -100, psi_deg: 45, u_mps: 0.5}

# Recommended (docs/method.md §7 defaults): adaptive lookahead, anti-windup, sideslip feed-forward,
# k1 = 10, k2 = 25, k3 = 5, no actuator limits (as in the paper).
autopilot:
  guidance: {delta_min_m: 6, delta_chi_m: 8, sigma: 3, gamma: 0.002, anti_windup: true,
             sideslip_feedforward: model}
  control: {k1: 10, k2: 25, k3: 5}

variants:
  # docs/method.md §4.4: plain LOS, fixed lookahead 8 m, no integral term; the paper's gains.
  plain-los:
    autopilot:
      guidance: {delta_min_m: 8, delta_chi_m: 0, gamma: 0, anti_windup: false,
                 sideslip_feedforward: "off", freeze_when_torque_saturated: false}
      control: {k1: 5, k2: 3, k3: 5}
  # The paper's Algorithm 1 ("traditional LOS"): fixed 8 m lookahead, gamma 0.005, no anti-windup.
  paper-alg1:
    autopilot:
      guidance: {delta_min_m: 8, delta_chi_m: 0, gamma: 0.005, anti_windup: false,
                 sideslip_feedforward: "off", freeze_when_torque_saturated: false}
      control: {k1: 5, k2: 3, k3: 5}
  # The paper's Algorithm 2: adaptive lookahead (eq. 30 with |y_e|), gamma 0.0009, no anti-windup.
  paper-alg2:
    autopilot:
      guidance: {delta_min_m: 6, delta_chi_m: 8, sigma: 3, gamma: 0.0009, anti_windup: false,
                 sideslip_feedforward: "off", freeze_when_torque_saturated: false}
      control: {k1: 5, k2: 3, k3: 5}
  recommended: {}
  # With actuator limits and the saturation layers of docs/method.md §5.4.
  recommended-limited:
    autopilot:
      control:
        limits: {max_surge_force_n: 20, max_yaw_moment_nm: 20}
        reference_model: {enabled: true}
