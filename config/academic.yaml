# The academic example of Section 6.1 (Kong et al.): three subsystems, n_ij = 2, m_j = 1.
# Exactly the paper's matrices. The paper's text lists B_32 twice ("B_31 = B_32 = [0, 1]'",
# then "B_32 = [0, 1]'" again), consistently; we take B_31 = B_32 = [0, 1]' and
# B_33 = [1, 0.8]'.
# Blocks: A[i][j] acts on x_ij; B[i][j] is the effect of u_j on x_ij (indices from 1 in the
# paper, from 0 here).
name: academic
horizon: 8
A:
  # A_11 = A_12 = A_13
  - [[[0.6, 0.5], [0.1, 0.4]], [[0.6, 0.5], [0.1, 0.4]], [[0.6, 0.5], [0.1, 0.4]]]
  # A_21 = A_22 = A_23
  - [[[0.2, 0.1], [0.1, 1.0]], [[0.2, 0.1], [0.1, 1.0]], [[0.2, 0.1], [0.1, 1.0]]]
  # A_31 = A_32 = A_33
  - [[[-0.1, 0.6], [1.0, -0.2]], [[-0.1, 0.6], [1.0, -0.2]], [[-0.1, 0.6], [1.0, -0.2]]]
B:
  - [[1.0, 0.0], [1.0, 0.0], [1.0, -0.5]]     # B_11, B_12, B_13
  - [[0.5, 1.0], [0.6, 0.8], [0.6, 0.9]]      # B_21, B_22, B_23
  - [[0.0, 1.0], [0.0, 1.0], [1.0, 0.8]]      # B_31, B_32, B_33
# Q_1 = [[10I, 2I, 3E], [2I, 15I, 3E], [3E, 3E, 20I]] (E: all ones, 2 x 2); Q_2 = 2 Q_1,
# Q_3 = 0.1 Q_1 -- built by the loader from these scalars.
Q1_blocks:
  identity: [[10, 2, 0], [2, 15, 0], [0, 0, 20]]
  ones: [[0, 0, 3], [0, 0, 3], [3, 3, 0]]
Q_scale: [1.0, 2.0, 0.1]
R: [1.0, 1.0, 0.5]
rho: [1.0, 0.5, 1.0]
u_lower: [-4.0, -4.0, -4.0]
u_upper: [4.0, 4.0, 4.0]
# Terminal LQR weights of each virtual subsystem, for the gains of eq. (19) `identity`
Q_L: [10.0, 5.0, 0.2]
R_L: [0.1, 0.1, 0.01]
# Terminal weight design for eq. (24) `requirement1`: lmi (SDP) or dd (Corollary 1 LP)
terminal_design:
  method: lmi
  objective: closest
experiments:
  # (i) Fig. 1
  initial_state_1:
    x1: [-10, -4, 9, 7, 8, 5]
    x2: [-8, -5, 7, 3, 3, 6]
    x3: [-5, -6, 8, -9, 8, 3]
  # (ii) Table 2, (iv) Fig. 2
  initial_state_2:
    x1: [10, 10, 8, 6, -6, 6]
    x2: [10, 2, 3, 5, 3, 6]
    x3: [6, -4, 4, 2, 2, 3]
  fig1_samples: 30
  table2_warmup_samples: 3
  table2_iterations: [1, 2, 3, 4, 5]
  random_initial_states: 1000
  random_range: 8.0
  fig2_samples: 30
  timing_samples: 200
