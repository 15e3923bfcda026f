"""The D&C MPC numerical core (numpy, scipy, osqp; cvxpy only at design time). No rclpy.

Modules follow the paper (Kong et al.):

- :mod:`.model`      Section 2, ``(sub)``-``(originalcost)``: the distributed model and costs.
- :mod:`.transform`  Section 3 and 5, ``(texpress)``, ``(TM)``, ``(reformu)``, ``(weights)``.
- :mod:`.terminal`   Section 4, ``(identity)``, ``(ARECen)``, ``(requirement1)``, Corollary 1.
- :mod:`.invariant`  terminal sets: maximal positively invariant polytopes.
- :mod:`.prediction` condensed prediction matrices shared by every QP.
- :mod:`.solvers`    ``(centralized)``, ``(local)``, cooperative iterations, on OSQP.
- :mod:`.costs`      GC ``(cennewcost)``, CC, and the ``(modcent)`` identity.
"""
