# A boat nobody modelled (issue #17): the hil-straight setup (path, vessel file, autopilot, noisy
# sensors, 0.15 s thrust lag) on a simulated hull that is not the controller's vessel file. The
# vessel file stays the same linear paper-model.yaml in every variant; only the plant changes
# (`plant.scale` relative to the vessel file, `plant.hull` for the nonlinear terms,
# docs/method.md §2.6).
#   usv-hil sim config/scenarios/hull-mismatch.yaml --out out/hull-mismatch
#   usv-hil rig config/scenarios/hull-mismatch.yaml --out out/rig-hull-mismatch [--variant NAME]
name: hull-mismatch
description: Straight path over MAVLink with noisy sensors on a hull unlike its vessel file
extends: hil-straight.yaml
# The GNSS's slow error alone reaches 0.5 m now and then (hil-straight `noisy`).
settle_band_m: 0.75
# `usv-hil sim` gets the rig's actuator lag (hil.thrust_lag_s, which replaces it in the rig).
plant: {thrust_lag_s: 0.15}

variants:
  # Linear surge drag d11 30 % above and below the vessel file's 2.0 kg/s.
  drag-plus-30:
    plant: {scale: {d11: 1.3}}
  drag-minus-30:
    plant: {scale: {d11: 0.7}}
  # Half the surge drag linear, half quadratic: d11 u + X_|u|u u|u| = 1.0 u + 0.5 u|u| equals
  # the vessel file's 2.0 u at 2 m/s; at the mission's 3 m/s it is 7.5 N against the file's
  # 6.0 N (+25 %), which the file would give at 3.75 m/s. Cross-flow drag on top of the linear
  # sway and yaw damping, each doubling it at |v| = 0.2 m/s and |r| = 0.2 rad/s.
  quadratic-drag:
    plant:
      scale: {d11: 0.5}
      hull:
        quadratic_surge_drag_kg_m: 0.5
        cross_flow_sway_drag_kg_m: 35.0
        cross_flow_yaw_drag_kg_m2: 7.11
  # Sway added mass 20 % above the file's (m22 = 40.56 kg instead of 33.8).
  m22-plus-20:
    plant: {scale: {m22: 1.2}}
  # Linear yaw damping 30 % below the file's (d33 = 0.995 kg m^2/s instead of 1.422).
  d33-minus-30:
    plant: {scale: {d33: 0.7}}
  # Fixed-pitch propellers: thrust proportional to n|n| of the FC's output (at the output the
  # thruster model reads as 6 N of the 20 N, the propeller gives 1.8 N), and 60 % astern.
  thrust-curve:
    plant:
      hull:
        thrust_curve: {kind: n_abs_n, reverse_efficiency: 0.6}
