"""The ROS interface contract (DESIGN.md section 5): names only, no rclpy imports.

Units: V in m/s, sideslip beta in rad, yaw rate in rad/s, wheel speeds in rad/s,
torques in N m, time in s.
"""
from __future__ import annotations

WHEELS: tuple[str, ...] = ('front_left', 'front_right', 'rear_left', 'rear_right')

TOPIC_VELOCITY = 'vehicle/velocity'          # std_msgs/Float64, m/s
TOPIC_SIDESLIP = 'vehicle/sideslip'          # std_msgs/Float64, rad
TOPIC_YAW_RATE = 'vehicle/yaw_rate'          # std_msgs/Float64, rad/s
TOPIC_WHEEL_STATES = 'vehicle/wheel_states'  # sensor_msgs/JointState
TOPIC_CLOCK = '/clock'                       # rosgraph_msgs/Clock
TOPIC_DIAGNOSTICS = '/diagnostics'           # diagnostic_msgs/DiagnosticArray

LINEAR_MODEL_PREFIX = 'vehicle/linear_model/'
TOPIC_LM_A = LINEAR_MODEL_PREFIX + 'a_d'                  # Float64MultiArray, 7 x 7
TOPIC_LM_B = LINEAR_MODEL_PREFIX + 'b_d'                  # Float64MultiArray, 7 x 4
TOPIC_LM_X_SS = LINEAR_MODEL_PREFIX + 'x_ss'              # Float64MultiArray, 7
TOPIC_LM_U_SS = LINEAR_MODEL_PREFIX + 'u_ss'              # Float64MultiArray, 4
TOPIC_LM_TS = LINEAR_MODEL_PREFIX + 'sample_time'         # Float64MultiArray, 1 (s)

STATE_NAMES: tuple[str, ...] = ('V', 'beta', 'yaw_rate',
                                'w_front_left', 'w_front_right', 'w_rear_left', 'w_rear_right')
INPUT_NAMES: tuple[str, ...] = tuple(f'T_{w}' for w in WHEELS)


def torque_cmd_topic(wheel: str) -> str:
    """``wheel/<name>/torque_cmd`` (std_msgs/Float64, N m)."""
    check_wheel(wheel)
    return f'wheel/{wheel}/torque_cmd'


def plan_topic(wheel: str) -> str:
    """``wheel/<name>/plan`` (std_msgs/Float64MultiArray, planned input sequence)."""
    check_wheel(wheel)
    return f'wheel/{wheel}/plan'


def check_wheel(wheel: str) -> str:
    """Return ``wheel`` if it names one of :data:`WHEELS`, else raise ValueError naming it."""
    if wheel not in WHEELS:
        raise ValueError(f"parameter 'wheel' must be one of {', '.join(WHEELS)}; got {wheel!r}")
    return wheel
