# docs/method.md §9 (b): the paper's curved-path experiment (Section 6.1, Figures 10-15).
# C2 spline through the paper's waypoints (docs/method.md §3.1); start (-5, -5) m, 7 m behind the start of
# the path, heading 45 deg, u0 = 0.5 m/s; u_d = 3 m/s; the same current as (a).
# Evaluated until the end of the path (about 230 s); steady state from t = 30 s.
name: paper-curved
description: Curved path (C2 spline) in a constant current, traditional vs adaptive ILOS
vessel: ../vessels/paper-model.yaml
duration_s: 400
stop_at_path_end: true
control_rate_hz: 20
plant_rate_hz: 100
settle_band_m: 0.5
steady_start_s: 30
current: {speed_mps: 0.2, direction_deg: 30}
path:
  waypoints: [[0, 0], [100, 100], [150, 200], [150, 300], [200, 400], [250, 600]]
mission: {speed_mps: 3.0}
boats:
  usv1:
    initial: {x_m: -5, y_m: -5, psi_deg: 45, u_mps: 0.5}

autopilot:
  guidance: {delta_min_m: 6, delta_chi_m: 8, sigma: 3, gamma: 0.002, anti_windup: true,
             sideslip_feedforward: model}
  control: {k1: 10, k2: 25, k3: 5}

variants:
  plain-los:
    autopilot:
      guidance: {delta_min_m: 8, delta_chi_m: 0, gamma: 0, anti_windup: false,
                 sideslip_feedforward: "off", freeze_when_torque_saturated: false}
      control: {k1: 5, k2: 3, k3: 5}
  paper-alg1:
    autopilot:
      guidance: {delta_min_m: 8, delta_chi_m: 0, gamma: 0.005, anti_windup: false,
                 sideslip_feedforward: "off", freeze_when_torque_saturated: false}
      control: {k1: 5, k2: 3, k3: 5}
  paper-alg2:
    autopilot:
      guidance: {delta_min_m: 6, delta_chi_m: 8, sigma: 3, gamma: 0.0009, anti_windup: false,
                 sideslip_feedforward: "off", freeze_when_torque_saturated: false}
      control: {k1: 5, k2: 3, k3: 5}
  recommended: {}
  recommended-limited:
    autopilot:
      control:
        limits: {max_surge_force_n: 20, max_yaw_moment_nm: 20}
        reference_model: {enabled: true}
