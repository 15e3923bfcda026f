"""dnc_mpc_ros: divide-and-conquer cooperative distributed MPC on ROS 2.

The numerical core lives in :mod:`dnc_mpc_ros.core` and imports no rclpy; the ROS nodes
are thin shells around it.
"""

import os

__version__ = '0.1.0'

# One BLAS thread per process: every process of this package works on small matrices and
# several share the cores, where OpenBLAS's thread pool only spins (measured on the 2-core
# reference machine: a 544 x 544 Cholesky 53 ms with 2 threads, 4 ms with 1; the vehicle's
# terminal SDP about 12 s instead of 17.5 s). A default only, effective when this package is
# imported before numpy (the node executables and the CLI); a value set by the user wins.
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
