# The paper's straight-path scenario (docs/method.md §9 (a), 300 s) on the bench: real processes, a real
# pty, ArduPilot-Rover-like flight-controller emulation, the state estimator in the loop.
# `usv-hil rig config/scenarios/hil-straight.yaml --out out/hil-straight [--variant NAME]`
name: hil-straight
description: Straight path over MAVLink with sensor noise, thrust lag and faults
vessel: ../vessels/paper-model.yaml
duration_s: 300
control_rate_hz: 20
plant_rate_hz: 100
settle_band_m: 0.5
steady_start_s: 150
current: {speed_mps: 0.2, direction_deg: 30}
path:
  waypoints: [[-200, 0], [3000, 0]]        # local NED: x north, y east, about hil.datum
mission: {speed_mps: 3.0}
boats:
  usv1:
    initial: {x_m: 30, y_m: -100, psi_deg: 45, u_mps: 0.5}

# The controller: recommended law with the saturation layers (|T_u| <= 20 N, |T_r| <= 20 N m
# come from the thruster model below) and the thrust-lag extension of docs/method.md §5.6.
autopilot:
  guidance: {delta_min_m: 6, delta_chi_m: 8, sigma: 3, gamma: 0.002}
  control:
    k1: 10
    k2: 25
    k3: 5
    limits: {max_surge_force_n: 20, max_yaw_moment_nm: 20}   # as the thrusters below, so
    reference_model: {enabled: true}                        # `usv-hil sim` compares like with like
    thrust_lag: {enabled: true, tau_c_s: 0.175}

hil:
  datum: {lat0_deg: 35.7072377, lon0_deg: 120.150320}
  speed_factor: 10
  thrusters: {kind: separate, max_forward_thrust_n: 20, max_reverse_thrust_n: 20,
              max_yaw_moment_nm: 20}
  thrust_lag_s: 0.15
  seed: 1

variants:
  # No sensor noise and no lag: the link must add no error against `usv-hil sim`.
  ideal:
    hil:
      thrust_lag_s: 0.0
      sensors:
        gnss: {pos_noise_m: 0, gm_sigma_m: 0, vel_noise_mps: 0}
        heading: {noise_deg: 0}
        gyro: {noise_rad_s: 0, bias_rad_s: 0}
    autopilot: {control: {thrust_lag: {enabled: false}}}
  # Default noise (GNSS 0.3 m white + 0.2 m Gauss-Markov, 60 s) and 0.15 s thrust lag. The slow
  # GNSS error alone reaches 0.5 m now and then, hence the wider settle band.
  noisy:
    settle_band_m: 0.75
  noisy-lag-0.10:
    settle_band_m: 0.75
    hil: {thrust_lag_s: 0.10}
  noisy-lag-0.20:
    settle_band_m: 0.75
    hil: {thrust_lag_s: 0.20}
  noisy-mismatch:
    settle_band_m: 0.75
    plant: {scale: {d11: 1.10, m22: 1.05}}
  # Faults, each on top of `noisy`, injected in the emulator or on the link's bytes, never
  # inside usv-onboard. "Recovers" means settled again within 60 s of the cause clearing.
  fault-telemetry-stop:           # neutral within 1.5 s, recovers
    settle_band_m: 0.75
    duration_s: 220
    hil: {faults: [{kind: telemetry_stop, start_s: 120, duration_s: 5}]}
  fault-gnss-dropout:             # safe state, recovers
    settle_band_m: 0.75
    duration_s: 230
    hil: {faults: [{kind: gnss_dropout, start_s: 120, duration_s: 10}]}
  fault-corrupt-bytes:            # 1 % of bytes both ways plus garbage bursts, whole run
    settle_band_m: 0.75
    hil: {faults: [{kind: corrupt_bytes, probability: 0.01, burst_rate_hz: 0.5,
                    burst_bytes: 64}]}
  fault-nan-position:             # one NaN fix: dropped and counted
    settle_band_m: 0.75
    duration_s: 200
    hil: {faults: [{kind: nan_position, at_s: 120}]}
  fault-kill-onboard:             # SIGKILL: the emulator neutralises within 3.5 s
    settle_band_m: 0.75
    duration_s: 140
    hil: {process_faults: [{boat: usv1, at_s: 120, action: kill}]}
