# The operating envelope of the gain-scheduled controller: one certified D&C design per grid
# point (V, delta), made by `dnc-mpc design --envelope` and drawn by `dnc-mpc envelope`.
# A point's steady state is the car's own (equal torques on the four wheels) at that speed
# and front road-wheel angle; points where none exists below the tyres' limit are listed
# with the reason, as are points whose design was refused (docs/envelope.md).
speeds: [5.0, 10.0, 15.0, 20.0, 25.0, 30.0]                         # m/s
steering_deg: [-6.0, -4.0, -2.0, -1.0, 0.0, 1.0, 2.0, 4.0, 6.0]    # front road-wheel, deg
# the scheduling rule: the certified point nearest to (V_ref, delta) in the distance
#   sqrt(((V - V_g) / speed_scale)^2 + ((delta - delta_g) / steering_scale_deg)^2)
speed_scale: 5.0                # m/s
steering_scale_deg: 1.0         # deg
# every point is designed for the torque limit less this margin, so that the design of a
# certified point regulating to a refused neighbour's steady state (whose torques differ by at
# most the margin) still plans within the limit
torque_margin: 30.0             # N m
# how the scheduled controllers attribute the measured deviation to the four wheel nodes
# (value_optimal, equal or kalman; the controller parameter `attribution` is the one-point
# design's): equal, as with value_optimal the D&C controllers without enough iterations let
# the car spin in the sine with dwell from 5.5 A (docs/envelope.md)
attribution: equal
