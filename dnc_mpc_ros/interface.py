"""The ROS interface contract: topic names, message types and frames, no rclpy imports.

Units: V in m/s, sideslip beta in rad, yaw rate in rad/s, wheel speeds in rad/s,
torques in N m, time in s. Every per-sample message carries the sample's stamp (sim time
``t_k = k Ts``) in ``header.stamp``; consumers pair messages by that stamp exactly. The types
are standard common_interfaces messages chosen for what they mean (docs/interface.md):

=========================  ==================================  ===================================
topic                      type                                field read
=========================  ==================================  ===================================
``vehicle/velocity``       ``geometry_msgs/TwistStamped``      ``twist.linear.x`` = V (frame
                                                               ``velocity_frame``: x along the
                                                               CoG's velocity)
``vehicle/sideslip``       ``geometry_msgs/Vector3Stamped``    ``vector.z`` = beta, the rotation
                                                               vector from ``base_link`` x to the
                                                               velocity
``vehicle/yaw_rate``       ``geometry_msgs/TwistStamped``      ``twist.angular.z`` = yaw rate
                                                               (frame ``base_link``)
``vehicle/wheel_states``   ``sensor_msgs/JointState``          ``velocity`` (rad/s), ``effort``
                                                               (torque applied over the previous
                                                               sample, N m)
``vehicle/steering``       ``sensor_msgs/JointState``          ``position[0]`` = front road-wheel
                                                               steering angle delta (rad, joint
                                                               ``front_steering``, left positive)
``driver/speed_request``   ``geometry_msgs/TwistStamped``      ``twist.linear.x`` = the driver's
                                                               speed request V_ref (frame
                                                               ``velocity_frame``)
``wheel/<w>/torque_cmd``   ``geometry_msgs/WrenchStamped``     ``wrench.torque.y`` = drive torque
                                                               about the axle (frame
                                                               ``<w>_wheel``)
``wheel/<w>/plan``         ``trajectory_msgs/JointTrajectory`` ``points[i].effort[0]`` = planned
                                                               torque at ``t_k + i Ts``;
                                                               ``header.frame_id`` =
                                                               ``iterate:<r>``
=========================  ==================================  ===================================
"""
from __future__ import annotations

from collections.abc import Sequence

WHEELS: tuple[str, ...] = ('front_left', 'front_right', 'rear_left', 'rear_right')

TOPIC_VELOCITY = 'vehicle/velocity'          # geometry_msgs/TwistStamped, m/s
TOPIC_SIDESLIP = 'vehicle/sideslip'          # geometry_msgs/Vector3Stamped, rad
TOPIC_YAW_RATE = 'vehicle/yaw_rate'          # geometry_msgs/TwistStamped, rad/s
TOPIC_WHEEL_STATES = 'vehicle/wheel_states'  # sensor_msgs/JointState
#: the driver's inputs, published by the simulator each sample (a car's steering-angle sensor
#: and the driver's speed request); no controller reads the scenario
TOPIC_STEERING = 'vehicle/steering'          # sensor_msgs/JointState, position[0] = delta, rad
TOPIC_SPEED_REQUEST = 'driver/speed_request'  # geometry_msgs/TwistStamped, linear.x = V_ref
STEERING_JOINT = 'front_steering'            # the joint name of vehicle/steering
TOPIC_CLOCK = '/clock'                       # rosgraph_msgs/Clock
TOPIC_DIAGNOSTICS = '/diagnostics'           # diagnostic_msgs/DiagnosticArray
#: bag_recorder -> vehicle_sim: the latest /clock the recorder has recorded (rosgraph_msgs/Clock);
#: a lock-step simulator with ``paced_by`` waits for it (not recorded itself)
TOPIC_RECORDER_PROGRESS = 'recording/progress'

LINEAR_MODEL_PREFIX = 'vehicle/linear_model/'
TOPIC_LM_A = LINEAR_MODEL_PREFIX + 'a_d'                  # Float64MultiArray, 7 x 7
TOPIC_LM_B = LINEAR_MODEL_PREFIX + 'b_d'                  # Float64MultiArray, 7 x 4
TOPIC_LM_X_SS = LINEAR_MODEL_PREFIX + 'x_ss'              # Float64MultiArray, 7
TOPIC_LM_U_SS = LINEAR_MODEL_PREFIX + 'u_ss'              # Float64MultiArray, 4
TOPIC_LM_TS = LINEAR_MODEL_PREFIX + 'sample_time'         # Float64MultiArray, 1 (s)
LINEAR_MODEL_TOPICS: tuple[str, ...] = (TOPIC_LM_A, TOPIC_LM_B, TOPIC_LM_X_SS, TOPIC_LM_U_SS,
                                        TOPIC_LM_TS)

#: The per-sample state topics every controller pairs by stamp, in publishing order.
STATE_TOPICS: tuple[str, ...] = (TOPIC_VELOCITY, TOPIC_SIDESLIP, TOPIC_YAW_RATE,
                                 TOPIC_WHEEL_STATES)

#: Frames named in the headers.
FRAME_BODY = 'base_link'
FRAME_VELOCITY = 'velocity_frame'

#: ROS type names (``pkg/msg/Type``) of every topic of the contract.
TYPE_TWIST = 'geometry_msgs/msg/TwistStamped'
TYPE_VECTOR3 = 'geometry_msgs/msg/Vector3Stamped'
TYPE_JOINT_STATE = 'sensor_msgs/msg/JointState'
TYPE_WRENCH = 'geometry_msgs/msg/WrenchStamped'
TYPE_TRAJECTORY = 'trajectory_msgs/msg/JointTrajectory'
TYPE_ARRAY = 'std_msgs/msg/Float64MultiArray'
TYPE_CLOCK = 'rosgraph_msgs/msg/Clock'
TYPE_DIAGNOSTICS = 'diagnostic_msgs/msg/DiagnosticArray'

STATE_NAMES: tuple[str, ...] = ('V', 'beta', 'yaw_rate',
                                'w_front_left', 'w_front_right', 'w_rear_left', 'w_rear_right')
INPUT_NAMES: tuple[str, ...] = tuple(f'T_{w}' for w in WHEELS)

#: Node names of the executables (a wheel controller is ``wheel_controller_<wheel>``).
SIMULATOR_NODE = 'vehicle_sim'
CENTRALIZED_NODE = 'centralized_controller'
#: the baseline without torque vectoring (equal torque from a speed controller)
SPEED_CONTROLLER_NODE = 'speed_controller'
WHEEL_NODE_PREFIX = 'wheel_controller'
RECORDER_NODE = 'bag_recorder'


def check_wheel(wheel: str) -> str:
    """Return ``wheel`` if it names one of :data:`WHEELS`, else raise ValueError naming it."""
    if wheel not in WHEELS:
        raise ValueError(f"parameter 'wheel' must be one of {', '.join(WHEELS)}; got {wheel!r}")
    return wheel


def torque_cmd_topic(wheel: str) -> str:
    """``wheel/<name>/torque_cmd`` (geometry_msgs/WrenchStamped, N m)."""
    check_wheel(wheel)
    return f'wheel/{wheel}/torque_cmd'


def plan_topic(wheel: str) -> str:
    """``wheel/<name>/plan`` (trajectory_msgs/JointTrajectory, planned input sequence)."""
    check_wheel(wheel)
    return f'wheel/{wheel}/plan'


def wheel_frame(wheel: str) -> str:
    """The frame of a wheel's torque command, ``<wheel>_wheel`` (y = the axle)."""
    check_wheel(wheel)
    return f'{wheel}_wheel'


def wheel_node_name(wheel: str) -> str:
    """``wheel_controller_<wheel>``, the default node name of a wheel's controller."""
    return f'{WHEEL_NODE_PREFIX}_{check_wheel(wheel)}'


#: topic -> ROS type of every topic of the contract, in recording order.
TOPIC_TYPES: dict[str, str] = {
    TOPIC_VELOCITY: TYPE_TWIST,
    TOPIC_SIDESLIP: TYPE_VECTOR3,
    TOPIC_YAW_RATE: TYPE_TWIST,
    TOPIC_WHEEL_STATES: TYPE_JOINT_STATE,
    TOPIC_STEERING: TYPE_JOINT_STATE,
    TOPIC_SPEED_REQUEST: TYPE_TWIST,
    **{torque_cmd_topic(w): TYPE_WRENCH for w in WHEELS},
    **{plan_topic(w): TYPE_TRAJECTORY for w in WHEELS},
    **{t: TYPE_ARRAY for t in LINEAR_MODEL_TOPICS},
    TOPIC_CLOCK: TYPE_CLOCK,
    TOPIC_DIAGNOSTICS: TYPE_DIAGNOSTICS,
}

#: Every topic that carries one message per sample (or per round), as a recorder needs them.
PER_SAMPLE_TOPICS: tuple[str, ...] = tuple(t for t in TOPIC_TYPES
                                           if t not in LINEAR_MODEL_TOPICS)


# ---------------------------------------------------------------------------- writers
# Who may write each topic, by node name: the simulator (``vehicle_sim``) alone /clock, the
# states, the driver's inputs and the linear model; each wheel's torque command and plan that
# wheel's controller (``wheel_controller_<w>``) or, for every wheel, a node that is not a wheel
# controller (``centralized_controller``, ``speed_controller``, a test playing the
# controllers); /diagnostics every node. The simulator pins its command writers and the
# recorder every single-writer topic it records by these rules (ros_common/sources.py).

#: the topics every node publishes (open to all writers)
MULTI_WRITER_TOPICS: tuple[str, ...] = (TOPIC_DIAGNOSTICS,)
#: the topics the simulator alone publishes
PLANT_TOPICS: tuple[str, ...] = (TOPIC_CLOCK, *STATE_TOPICS, TOPIC_STEERING,
                                 TOPIC_SPEED_REQUEST, *LINEAR_MODEL_TOPICS)


def command_sources(controllers: Sequence[str], wheel: str) -> list[str]:
    """The nodes of ``controllers`` that may publish ``wheel``'s torque command: its own
    wheel controller, and any node that is not a wheel controller (the centralized one, or a
    test playing the controllers)."""
    wheel_nodes = {wheel_node_name(w) for w in WHEELS}
    names = [c for c in controllers
             if c.rsplit('/', 1)[-1] == wheel_node_name(wheel)
             or c.rsplit('/', 1)[-1] not in wheel_nodes]
    if not names:
        raise ValueError(f"parameter 'controllers': no node may command {wheel} (expected "
                         f'{wheel_node_name(wheel)} or a centralized controller)')
    return names


def command_writers(spec: str, controllers: Sequence[str]) -> dict[str, list[str]]:
    """Per wheel, the nodes that may publish its torque command: the one ``spec`` (the
    ``command_sources`` parameter: comma-separated, one node per wheel in WHEELS order) names,
    or, for an empty ``spec``, :func:`command_sources` of ``controllers``."""
    sources = [n.strip() for n in str(spec).split(',')] if str(spec).strip() else []
    if sources and (len(sources) != len(WHEELS) or not all(sources)):
        raise ValueError(f"parameter 'command_sources' must name {len(WHEELS)} nodes, "
                         f'one per wheel ({", ".join(WHEELS)}), or be empty; got '
                         f'{spec!r}')
    return {wheel: [sources[i]] if sources else command_sources(controllers, wheel)
            for i, wheel in enumerate(WHEELS)}


def topic_writers(plant: str, controllers: Sequence[str],
                  spec: str = '') -> dict[str, tuple[str, ...] | None]:
    """Contract topic -> its legitimate writers (node names), None for a topic open to every
    writer (:data:`MULTI_WRITER_TOPICS`): ``plant`` for :data:`PLANT_TOPICS`, and for each
    wheel's torque command and plan the writers :func:`command_writers` of ``spec`` and
    ``controllers`` gives (a plan is its wheel controller's, in the iterative modes; in the
    others no legitimate node publishes one and every plan is refused)."""
    if not str(plant).strip():
        raise ValueError("parameter 'plant_writer' must name the simulator's node")
    per_wheel = command_writers(spec, controllers)
    out: dict[str, tuple[str, ...] | None] = {}
    for topic in TOPIC_TYPES:
        out[topic] = None if topic in MULTI_WRITER_TOPICS else (str(plant).strip(),)
    for w in WHEELS:
        out[torque_cmd_topic(w)] = out[plan_topic(w)] = tuple(per_wheel[w])
    return out
