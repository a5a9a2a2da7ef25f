# An example ship file for a boat on its own: `usv-onboard --config single-boat.yaml [--check]`.
# Relative paths are relative to this file. Units are SI; angles in degrees only where typed.
boat_id: usv1
vessel: vessels/paper-model.yaml        # the hull model the controller uses (docs/method.md §2)

# Origin of the local NED frame (x north, y east) the path and the estimator work in.
datum: {lat0_deg: 35.7072377, lon0_deg: 120.150320}

# The path: local [north_m, east_m] waypoints about the datum, or geodetic_waypoints [lat, lon].
# Two waypoints make a straight line, three or more a C2 spline.
path:
  waypoints: [[0, -200], [0, 3000]]

mission: {speed_mps: 1.5}               # u_d, relative surge speed to hold

# The flight controller: ArduPilot Rover on a serial port (USB or TELEM), MAVLink 2.
link:
  device: /dev/ttyACM0                  # or udpin:0.0.0.0:14550, tcp:host:port
  baud: 921600
  source_system: 255                    # must equal the FC's MAV_GCS_SYSID (SYSID_MYGCS)
  command: rc_override                  # or manual_control
  command_rate_hz: 20

# How T_u and T_r become throttle and steering: `separate` (thruster + rudder, or vectored) or
# `skid` (two fixed thrusters the FC mixes: left = throttle + steering, right = throttle - steering).
thrusters:
  kind: separate
  max_forward_thrust_n: 20.0
  max_reverse_thrust_n: 20.0
  max_yaw_moment_nm: 20.0

autopilot:
  guidance: {delta_min_m: 6, delta_chi_m: 8, sigma: 3, gamma: 0.002}
  control:
    k1: 10
    k2: 25
    k3: 5
    reference_model: {enabled: true}    # turn-rate limits from the torque budget (docs/method.md §5.4)
    thrust_lag: {enabled: true, tau_c_s: 0.175}   # docs/method.md §5.6

# Why these values: docs/onboard.md, "States and failsafes". Total silence of the link is the
# fast detector; the estimator bridges a few lost fixes, and neutral thrust at speed on this
# directionally unstable hull is not free (it turns hard), so a fix may be missing for 3 s.
failsafe:
  link_timeout_s: 1.0                   # no telemetry this long: neutral thrust
  gnss_timeout_s: 3.0                   # no usable fix this long: neutral thrust

loop: {rate_hz: 20}
clock: {source: monotonic}
records: {dir: /var/lib/usv/records}
