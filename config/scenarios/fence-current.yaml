# One boat on a path that runs into a corner of its fence, with 0.5 m/s of current pushing it
# outwards (issue #5). The fence must stop it short of the corner and keep it inside, keeping
# station against the current; the path's leaving the fence is allowed here (a warning).
#   usv-hil sim config/scenarios/fence-current.yaml --out out/fence-current
#   usv-hil rig config/scenarios/fence-current.yaml --out out/rig-fence-current
name: fence-current
description: A path into a fence corner, current pushing outwards; the fence holds the boat
vessel: ../vessels/paper-model.yaml
duration_s: 600
stop_at_path_end: false
control_rate_hz: 20
plant_rate_hz: 100
settle_band_m: 1.0
steady_start_s: 0
current: {speed_mps: 0.5, direction_deg: 45}     # towards the north-east corner
path:
  waypoints: [[0, 0], [800, 800]]                # local NED about hil.datum; leaves at (400, 400)
mission: {speed_mps: 1.5}
boats:
  usv1:
    initial: {x_m: 0, y_m: -50, psi_deg: 45, u_mps: 0.5}

# A square 600 m x 600 m, local (-200..400 N, -200..400 E) about the datum, in lat/lon.
fence:
  inclusion_polygons:
    - points: [[35.70543512, 120.14811000], [35.71084279, 120.14810985],
               [35.71084273, 120.15474030], [35.70543506, 120.15474000]]
  margin_m: 20
  hysteresis_m: 5
  horizon_s: 10
  action: return
  return_speed_mps: 1.0
  path_outside: warn

autopilot:
  guidance: {delta_min_m: 6, delta_chi_m: 8, sigma: 3, gamma: 0.002}
  control:
    k1: 10
    k2: 25
    k3: 5
    limits: {max_surge_force_n: 20, max_yaw_moment_nm: 20}
    reference_model: {enabled: true}
    thrust_lag: {enabled: true, tau_c_s: 0.175}

hil:
  datum: {lat0_deg: 35.7072377, lon0_deg: 120.150320}
  speed_factor: 10
  thrusters: {kind: separate, max_forward_thrust_n: 20, max_reverse_thrust_n: 20,
              max_yaw_moment_nm: 20}
  seed: 1
