# The straight-path scenario with the recommended law against plants that differ from the vessel
# file the controller uses (docs/method.md §5.3): m22 10 % higher, or b32 (torque effectiveness) 20 % lower.
name: paper-straight-mismatch
description: Recommended law against mismatched plants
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
autopilot:
  guidance: {delta_min_m: 6, delta_chi_m: 8, sigma: 3, gamma: 0.002, anti_windup: true,
             sideslip_feedforward: model}
  control: {k1: 10, k2: 25, k3: 5}
variants:
  m22-plus-10:
    plant: {scale: {m22: 1.10}}
  b32-minus-20:
    plant: {scale: {b32: 0.80}}
