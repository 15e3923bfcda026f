"""The D&C MPC numerical core (numpy, scipy, osqp; cvxpy only at design time). No rclpy.

Modules follow the paper (Kong et al.):

- :mod:`.model`      Section 2, eq. (1) ``sub`` to eq. (5) ``originalcost``: the distributed
  model and costs.
- :mod:`.transform`  Sections 3 and 5, eq. (9) ``texpress``, eq. (33) ``TM``, eq. (11)
  ``reformu``, eq. (16) ``weights``.
- :mod:`.terminal`   Section 4, eq. (19) ``identity``, eq. (22) ``ARECen``, eq. (24)
  ``requirement1``, Corollary 1.
- :mod:`.invariant`  terminal sets: maximal positively invariant polytopes.
- :mod:`.prediction` condensed prediction matrices shared by every QP.
- :mod:`.solvers`    eq. (21) ``centralized``, eq. (25) ``local``, cooperative iterations, on OSQP.
- :mod:`.costs`      GC eq. (18) ``cennewcost``, CC, and the eq. (30) ``modcent`` identity.
"""
