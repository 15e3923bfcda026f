# Default closed-loop scenario of the vehicle example (paper Section 6.2): steady-state
# cornering at V = 11 m/s, beta = 0.717 deg, yaw rate = 44.45 deg/s, delta = 10 deg,
# started away from it and disturbed twice. Format: vehicle_sim/scenario.py.
#
# Why these numbers: the paper does not report its initial state, only that all strategies
# "offer fairly quick responses". The offset below is large enough to show the transient
# (about 9 % of V, three times the steady sideslip, 11 % of the yaw rate) and small enough
# for the linear model to stay valid: a clipped LQR on the ZOH model (test
# test_vehicle_scenario.py) brings the nonlinear plant back within torque limits, and the
# open-loop plant (torques held at u_ss) also returns, slowly (slowest mode -0.43 1/s).
# The friction dip keeps the cornering point an equilibrium inside +-400 N m (one exists
# down to mu_scale = 0.927; below, no torques hold this V, beta, yaw rate).
name: cornering
description: >
  Paper Section 6.2 cornering point, started at V -1 m/s, beta +2 deg, yaw rate -5 deg/s
  (wheel speeds scaled with V), a 1500 N m yaw-moment kick at 2.0-2.2 s and a wet patch
  (mu_scale 0.95) at 4.0-4.5 s.
duration: 6.0                 # s (60 samples of 0.1 s)
initial_offset:               # deviation from the steady state at t = 0
  V: -1.0                     # m/s
  beta_deg: 2.0               # deg
  yaw_rate_deg: -5.0          # deg/s
wheel_speeds: scaled          # w_i = w_ss,i (V_ss + dV) / V_ss: each wheel near its steady slip
yaw_moment_pulses:
  kick: {start: 2.0, duration: 0.2, moment: 1500.0}   # s, s, N m (counter-clockwise)
friction_steps:
  wet_patch_start: {time: 4.0, mu_scale: 0.95}        # s, road friction multiplier
  wet_patch_end: {time: 4.5, mu_scale: 1.0}
