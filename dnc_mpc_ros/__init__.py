"""dnc_mpc_ros: divide-and-conquer cooperative distributed MPC on ROS 2.

The numerical core lives in :mod:`dnc_mpc_ros.core` and imports no rclpy; the ROS nodes
are thin shells around it.
"""

__version__ = '0.1.0'
