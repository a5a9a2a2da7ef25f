# A faster boat catching a slower one on the same line: usv2 at 2.5 m/s starts 60 m behind
# usv1 at 1.0 m/s, both heading north; it catches up after about 40 s.
#   usv-hil sim config/scenarios/overtaking.yaml --out out/overtaking
name: overtaking
description: A faster boat overtaking a slower one on the same line (separation)
duration_s: 150
path:
  waypoints: [[0, 0], [400, 0]]
mission: {speed_mps: 1.0}
boats:
  usv1:
    initial: {x_m: 0, y_m: 0, psi_deg: 0, u_mps: 1.0}
    path: {waypoints: [[0, 0], [400, 0]]}
  usv2:
    initial: {x_m: -60, y_m: 0, psi_deg: 0, u_mps: 2.5}
    path: {waypoints: [[-60, 0], [400, 0]]}
    speed_mps: 2.5
vessel: ../vessels/paper-model.yaml
stop_at_path_end: true
control_rate_hz: 20
plant_rate_hz: 100
plant: {thrust_lag_s: 0.15}                # the emulator's default lag, in `sim` too

# The formation scenario's controller: recommended guidance, the saturation layers with
# |T_u| <= 30 N and |T_r| <= 40 N m, and the thrust-lag extension.
autopilot:
  guidance: {delta_min_m: 5, delta_chi_m: 7, sigma: 3, gamma: 0.002, anti_windup: true,
             sideslip_feedforward: model}
  control:
    k1: 10
    k2: 25
    k3: 5
    limits: {max_surge_force_n: 30, max_yaw_moment_nm: 40}
    reference_model: {enabled: true}
    thrust_lag: {enabled: true, tau_c_s: 0.175}

hil:
  datum: {lat0_deg: 35.7072377, lon0_deg: 120.150320}
  speed_factor: 4
  thrusters: {kind: separate, max_forward_thrust_n: 30, max_reverse_thrust_n: 30,
              max_yaw_moment_nm: 40}
  seed: 7

# `avoid`: separation on (the default); `off`: the same encounter without it, to show it bites.
variants:
  avoid: {}
  "off":
    separation: {enabled: false}
