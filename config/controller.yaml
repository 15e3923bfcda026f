# Controller parameters of the vehicle's distributed MPC (Section 6.2), a ROS 2 params file:
#   ros2 run dnc_mpc_ros wheel_controller --ros-args --params-file config/controller.yaml
# The wildcard applies to every controller node (wheel_controller x 4, centralized_controller).
/**:
  ros__parameters:
    horizon: 8                       # N, samples (Ts = 0.1 s comes from the simulator)
    torque_limit: 400.0              # N m, absolute motor limit; deviation bounds are
                                     # shifted by the steady-state torques
    # outputs of every subsystem i (wheel i): y_i = [V, beta, yaw_rate, w_i]
    outputs: ['V', 'beta', 'yaw_rate', 'w']
    # output weights Qy_i = diag(...), per unit of V (m/s), beta (rad), yaw rate (rad/s),
    # wheel speed (rad/s); the same for every wheel. Q_i = C_i' Qy_i C_i is not block
    # diagonal, which is what couples the wheels.
    output_weights: [1.0, 1000.0, 100.0, 0.01]
    input_weight: 1.0e-4             # R_i, per (N m)^2
    rho: [1.0, 1.0, 1.0, 1.0]        # relative weights of the local costs
    terminal_lqr_q: 1.0              # Q_Lj = q I on each virtual subsystem, eq. (19) `identity`
    terminal_lqr_r: 1.0e-2           # R_Lj, per (N m)^2 (1e-4 gave terminal sets too small
                                     # for the cornering scenario: infeasible first samples)
    terminal_design: 'lmi'           # 'lmi' (SDP, closest to Phat) or 'dd' (Corollary 1)
    # a route that fails is followed by the next one (other objective, scaling, solver, the
    # LP; each result certified); false: only terminal_design's own route, else refuse
    design_fallback: true
    realization_tol: 1.0e-9          # relative singular-value threshold of the minimal
                                     # realizations of (A_d, b_j, C_i)
    # how the measured deviation becomes each node's xbar_j:
    # 'value_optimal' | 'equal' | 'kalman'
    attribution: 'value_optimal'     # the one-point design's; scheduled: envelope.yaml's
    kalman_process_noise: 1.0e-2     # Kalman filter (attribution 'kalman'): Qn = q I
    kalman_measurement_noise: 1.0e-4 # Rn = r I on y_i
    # physical ranges of the inputs; a message outside them is rejected like NaN (the node
    # answers that sample with its shifted plan). Speed V m/s, sideslip rad, yaw rate rad/s,
    # wheel speeds rad/s ([low, high]); wheel_states efforts must be within torque_limit.
    plausible_speed: [0.0, 100.0]
    plausible_sideslip: [-1.5708, 1.5708]
    plausible_yaw_rate: [-10.0, 10.0]
    plausible_wheel_speed: [-400.0, 400.0]
    # the linear model: largest |entry| of A_d and B_d, largest |eigenvalue| of A_d, and the
    # sample time range, s
    plausible_model_entry: 1000.0
    plausible_spectral_radius: 1.5
    plausible_sample_time: [0.001, 1.0]
    # QP solver of the condensed QPs (every node, and the centralized controller):
    # 'daqp' (dense dual active set, the faster here: see `dnc-mpc bench`) or 'osqp'
    qp_backend: 'daqp'
