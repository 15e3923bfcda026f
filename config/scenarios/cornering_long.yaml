# A long cornering run for timing (real-time deadlines, soak): the default scenario's
# start, then a yaw-moment kick (alternating sign) every 6 s and a wet patch every 12 s, for
# 60 s = 600 samples of 0.1 s. Format: vehicle_sim/scenario.py.
name: cornering_long
description: >
  Paper Section 6.2 cornering point for 60 s (600 samples): the cornering scenario's start,
  a 1500 N m yaw-moment kick of alternating sign every 6 s, and a wet patch (mu_scale 0.95)
  for 0.5 s every 12 s.
duration: 60.0                # s
initial_offset:
  V: -1.0                     # m/s
  beta_deg: 2.0               # deg
  yaw_rate_deg: -5.0          # deg/s
wheel_speeds: scaled
yaw_moment_pulses:
  kick_0: {start: 2.0, duration: 0.2, moment: 1500.0}   # s, s, N m
  kick_1: {start: 8.0, duration: 0.2, moment: -1500.0}   # s, s, N m
  kick_2: {start: 14.0, duration: 0.2, moment: 1500.0}   # s, s, N m
  kick_3: {start: 20.0, duration: 0.2, moment: -1500.0}   # s, s, N m
  kick_4: {start: 26.0, duration: 0.2, moment: 1500.0}   # s, s, N m
  kick_5: {start: 32.0, duration: 0.2, moment: -1500.0}   # s, s, N m
  kick_6: {start: 38.0, duration: 0.2, moment: 1500.0}   # s, s, N m
  kick_7: {start: 44.0, duration: 0.2, moment: -1500.0}   # s, s, N m
  kick_8: {start: 50.0, duration: 0.2, moment: 1500.0}   # s, s, N m
  kick_9: {start: 56.0, duration: 0.2, moment: -1500.0}   # s, s, N m
friction_steps:
  wet_0_start: {time: 4.0, mu_scale: 0.95}
  wet_0_end: {time: 4.5, mu_scale: 1.0}
  wet_1_start: {time: 16.0, mu_scale: 0.95}
  wet_1_end: {time: 16.5, mu_scale: 1.0}
  wet_2_start: {time: 28.0, mu_scale: 0.95}
  wet_2_end: {time: 28.5, mu_scale: 1.0}
  wet_3_start: {time: 40.0, mu_scale: 0.95}
  wet_3_end: {time: 40.5, mu_scale: 1.0}
  wet_4_start: {time: 52.0, mu_scale: 0.95}
  wet_4_end: {time: 52.5, mu_scale: 1.0}
