# The paper's Table 1 vessel: CyberShip II model-ship inertia with the body origin moved 0.3775 m
# along x_b (docs/method.md §0.1, 2.2). About 1.25 m long and 24 kg. Units are SI: kg, kg m, kg m^2,
# kg/s, kg m/s, kg m^2/s.
name: paper-model
length_m: 1.255
mass:
  m11: 25.8
  m22: 33.8
  m23: -11.748    # = m32
  m33: 6.813
damping:
  d11: 2.0
  d22: 7.0
  d23: -2.5425
  d32: -2.5425
  d33: 1.422
input:
  b11: 1.0        # surge force gain
  b22: 0.0        # the yaw moment produces no sway force
  b32: 1.0        # yaw moment gain
# First-order lag of the thrusters between command and thrust (docs/method.md §5.6). 0 = ideal actuators.
thrust_lag_s: 0.0
