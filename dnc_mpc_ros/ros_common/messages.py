"""Conversions between numbers and the contract's ROS messages, and the QoS profiles.

Every per-sample message carries the sample's stamp (sim time, integer ns in the code). The
parsers here check structure only (finite numbers, names, lengths) and raise
:class:`InputRejected` naming the topic and field; physical plausibility is the controller
core's job (:mod:`~dnc_mpc_ros.nodes.sample_logic`).
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import TwistStamped, Vector3Stamped, WrenchStamped
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from dnc_mpc_ros import interface as ifc
from dnc_mpc_ros.ros_common.cdr import CdrError, read_plan

from dnc_mpc_ros.errors import MessageError

NS_PER_S = 1_000_000_000


def qos_profile(depth: int, *, reliability: ReliabilityPolicy = ReliabilityPolicy.RELIABLE,
                durability: DurabilityPolicy = DurabilityPolicy.VOLATILE,
                history: HistoryPolicy = HistoryPolicy.KEEP_LAST) -> QoSProfile:
    """A QoS profile of the interface: reliable, volatile and keep-last unless told."""
    return QoSProfile(depth=depth, history=history, reliability=reliability,
                      durability=durability)


#: Latched topics (the linear model): late joiners receive the last message.
LATCHED_QOS = qos_profile(1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: Per-sample data in lock-step: reliable, a small queue so no sample is dropped.
SAMPLE_QOS = qos_profile(10)
#: Per-sample publishers: ``SAMPLE_QOS`` with a deep history, so a reliable subscriber that is
#: behind (a recorder that lags up to ``max_recorder_lag`` samples, each with up to
#: ``iterations`` plans per topic) still gets every message re-sent instead of overwritten.
#: Depth is not part of QoS matching.
PUBLISH_QOS = qos_profile(500)
#: State subscriptions with ``state_reliability:=best_effort``: ROS's sensor-data QoS (best
#: effort, depth 5). It matches best-effort publishers (a state estimator) as well as reliable
#: ones, but a message lost on the way is not sent again.
SENSOR_QOS = qos_profile(5, reliability=ReliabilityPolicy.BEST_EFFORT)
#: Subscriptions to ``/clock``: best effort, newest only (ROS's clock QoS); it matches reliable
#: and best-effort clock publishers alike.
CLOCK_SUB_QOS = qos_profile(1, reliability=ReliabilityPolicy.BEST_EFFORT)


class InputRejected(MessageError):
    """A message that cannot be used; the text names the topic and the field."""


# ====================================================================== stamps
def stamp_to_ns(stamp) -> int:
    """builtin_interfaces/Time -> integer ns."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def time_msg(ns: int) -> Time:
    """builtin_interfaces/Time of ``ns`` integer nanoseconds."""
    ns = int(ns)
    return Time(sec=ns // NS_PER_S, nanosec=ns % NS_PER_S)


def _finite(topic: str, field: str, value) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise InputRejected(f'{topic}: {field} is not finite ({v})')
    return v


# ====================================================================== the state topics
class StateMessages:
    """The simulator's per-sample messages, allocated once and refilled every sample."""

    def __init__(self) -> None:
        self.velocity = TwistStamped()
        self.velocity.header.frame_id = ifc.FRAME_VELOCITY
        self.sideslip = Vector3Stamped()
        self.sideslip.header.frame_id = ifc.FRAME_BODY
        self.yaw_rate = TwistStamped()
        self.yaw_rate.header.frame_id = ifc.FRAME_BODY
        self.wheel_states = JointState(name=list(ifc.WHEELS))
        self.steering = JointState(name=[ifc.STEERING_JOINT])
        self.speed_request = TwistStamped()
        self.speed_request.header.frame_id = ifc.FRAME_VELOCITY

    def fill(self, stamp_ns: int, V: float, beta: float, yaw_rate: float,
             wheel_speeds: Sequence[float], efforts: Sequence[float],
             delta: float = math.nan, speed_request: float = math.nan) -> None:
        """Set every message to sample ``stamp_ns`` (the driver's inputs: ``delta``, rad,
        and ``speed_request``, m/s)."""
        stamp = time_msg(stamp_ns)
        self.steering.header.stamp = stamp
        self.steering.position = [float(delta)]
        self.speed_request.header.stamp = stamp
        self.speed_request.twist.linear.x = float(speed_request)
        self.velocity.header.stamp = stamp
        self.velocity.twist.linear.x = float(V)
        self.sideslip.header.stamp = stamp
        self.sideslip.vector.z = float(beta)
        self.yaw_rate.header.stamp = stamp
        self.yaw_rate.twist.angular.z = float(yaw_rate)
        self.wheel_states.header.stamp = stamp
        self.wheel_states.velocity = [float(w) for w in wheel_speeds]
        self.wheel_states.effort = [float(e) for e in efforts]


def velocity_of(msg: TwistStamped) -> tuple[int, float]:
    """``(stamp_ns, V)`` of ``vehicle/velocity``."""
    return stamp_to_ns(msg.header.stamp), _finite(ifc.TOPIC_VELOCITY, 'twist.linear.x',
                                                  msg.twist.linear.x)


def sideslip_of(msg: Vector3Stamped) -> tuple[int, float]:
    """``(stamp_ns, beta)`` of ``vehicle/sideslip``."""
    return stamp_to_ns(msg.header.stamp), _finite(ifc.TOPIC_SIDESLIP, 'vector.z', msg.vector.z)


def yaw_rate_of(msg: TwistStamped) -> tuple[int, float]:
    """``(stamp_ns, yaw rate)`` of ``vehicle/yaw_rate``."""
    return stamp_to_ns(msg.header.stamp), _finite(ifc.TOPIC_YAW_RATE, 'twist.angular.z',
                                                  msg.twist.angular.z)


def wheel_states_of(msg: JointState) -> tuple[int, tuple[tuple[float, ...], tuple[float, ...]]]:
    """``(stamp_ns, (speeds, efforts))`` of ``vehicle/wheel_states``: names exactly
    :data:`~dnc_mpc_ros.interface.WHEELS` in order, four finite speeds and efforts."""
    topic = ifc.TOPIC_WHEEL_STATES
    if tuple(msg.name) != ifc.WHEELS:
        raise InputRejected(f'{topic}: name must be {list(ifc.WHEELS)} in this order, got '
                            f'{list(msg.name)}')
    out = []
    for field in ('velocity', 'effort'):
        vals = getattr(msg, field)
        if len(vals) != len(ifc.WHEELS):
            raise InputRejected(f'{topic}: {field} needs {len(ifc.WHEELS)} entries, got '
                                f'{len(vals)}')
        out.append(tuple(_finite(topic, f'{field}[{i}]', v) for i, v in enumerate(vals)))
    return stamp_to_ns(msg.header.stamp), (out[0], out[1])


def speed_request_of(msg: TwistStamped) -> tuple[int, float]:
    """``(stamp_ns, V_ref)`` of ``driver/speed_request``: finite and positive."""
    v = _finite(ifc.TOPIC_SPEED_REQUEST, 'twist.linear.x', msg.twist.linear.x)
    if not v > 0.0:
        raise InputRejected(f'{ifc.TOPIC_SPEED_REQUEST}: twist.linear.x must be a positive '
                            f'speed, got {v!r}')
    return stamp_to_ns(msg.header.stamp), v


def steering_of(msg: JointState) -> tuple[int, float]:
    """``(stamp_ns, delta)`` of ``vehicle/steering``: the one joint
    :data:`~dnc_mpc_ros.interface.STEERING_JOINT`, a finite ``position[0]``, rad."""
    topic = ifc.TOPIC_STEERING
    if list(msg.name) != [ifc.STEERING_JOINT]:
        raise InputRejected(f'{topic}: name must be [{ifc.STEERING_JOINT!r}], got '
                            f'{list(msg.name)}')
    if len(msg.position) != 1:
        raise InputRejected(f'{topic}: position needs 1 entry, got {len(msg.position)}')
    return stamp_to_ns(msg.header.stamp), _finite(topic, 'position[0]', msg.position[0])


#: topic -> parser of the driver's topics a scheduled controller reads
DRIVER_PARSERS = {ifc.TOPIC_STEERING: steering_of, ifc.TOPIC_SPEED_REQUEST: speed_request_of}
#: topic -> message class of the driver's topics
DRIVER_TYPES = {ifc.TOPIC_STEERING: JointState, ifc.TOPIC_SPEED_REQUEST: TwistStamped}

#: topic -> parser of the state topics
STATE_PARSERS = {ifc.TOPIC_VELOCITY: velocity_of, ifc.TOPIC_SIDESLIP: sideslip_of,
                 ifc.TOPIC_YAW_RATE: yaw_rate_of, ifc.TOPIC_WHEEL_STATES: wheel_states_of}
#: topic -> message class of the state topics
STATE_TYPES = {ifc.TOPIC_VELOCITY: TwistStamped, ifc.TOPIC_SIDESLIP: Vector3Stamped,
               ifc.TOPIC_YAW_RATE: TwistStamped, ifc.TOPIC_WHEEL_STATES: JointState}


# ====================================================================== commands
def command_msg(wheel: str, stamp_ns: int, torque: float) -> WrenchStamped:
    """``wheel/<w>/torque_cmd`` for sample ``stamp_ns``: ``wrench.torque.y`` = torque, N m."""
    msg = WrenchStamped()
    msg.header.stamp = time_msg(stamp_ns)
    msg.header.frame_id = ifc.wheel_frame(wheel)
    msg.wrench.torque.y = float(torque)
    return msg


class CommandMessage:
    """A wheel's ``torque_cmd`` message, allocated once and refilled every sample."""

    def __init__(self, wheel: str) -> None:
        self.msg = command_msg(wheel, 0, 0.0)

    def fill(self, stamp_ns: int, torque: float) -> WrenchStamped:
        self.msg.header.stamp = time_msg(stamp_ns)
        self.msg.wrench.torque.y = float(torque)
        return self.msg


def command_of(msg: WrenchStamped, topic: str = 'torque_cmd') -> tuple[int, float]:
    """``(stamp_ns, torque)`` of a torque command; the torque may be non-finite (the
    simulator counts and rejects that itself)."""
    return stamp_to_ns(msg.header.stamp), float(msg.wrench.torque.y)


# ====================================================================== plans
ITERATE_PREFIX = 'iterate:'
#: a scheduled node's plan names its envelope point after the iterate: ``iterate:<r>;point:<i>``
POINT_TAG = ';point:'


def plan_frame(round_index: int, point: int | None = None) -> str:
    """The plan's ``header.frame_id``: ``iterate:<r>``, with ``;point:<i>`` when scheduled."""
    tag = '' if point is None else f'{POINT_TAG}{int(point)}'
    return f'{ITERATE_PREFIX}{int(round_index)}{tag}'


def plan_msg(wheel: str, stamp_ns: int, round_index: int, torques: np.ndarray,
             Ts_ns: int) -> JointTrajectory:
    """``wheel/<w>/plan``: the planned absolute torques ``torques[i]`` (N m) at
    ``t_k + i Ts``, for sample ``stamp_ns``, after ``round_index`` iterations (in
    ``header.frame_id`` as ``iterate:<r>``: JointTrajectory has no field for it, and a
    joint-space trajectory uses no frame)."""
    msg = JointTrajectory()
    msg.header.stamp = time_msg(stamp_ns)
    msg.header.frame_id = f'{ITERATE_PREFIX}{int(round_index)}'
    msg.joint_names = [wheel]
    points = []
    for i, u in enumerate(np.asarray(torques, dtype=float).ravel()):
        ns = i * int(Ts_ns)
        points.append(JointTrajectoryPoint(effort=[float(u)], time_from_start=Duration(
            sec=ns // NS_PER_S, nanosec=ns % NS_PER_S)))
    msg.points = points
    return msg


class PlanMessage:
    """A wheel's ``plan`` message (:func:`plan_msg`), allocated once and refilled per round:
    only the stamp, the iterate and the efforts change."""

    def __init__(self, wheel: str, N: int, Ts_ns: int) -> None:
        self.msg = plan_msg(wheel, 0, 0, np.zeros(N), Ts_ns)

    def fill(self, stamp_ns: int, round_index: int, torques: np.ndarray,
             point: int | None = None) -> JointTrajectory:
        self.msg.header.stamp = time_msg(stamp_ns)
        self.msg.header.frame_id = plan_frame(round_index, point)
        for point, u in zip(self.msg.points, np.asarray(torques, dtype=float).ravel()):
            point.effort[0] = float(u)
        return self.msg


def plan_of(msg: JointTrajectory, wheel: str, N: int,
            topic: str = 'plan') -> tuple[int, int, np.ndarray]:
    """``(stamp_ns, round, torques (N,))`` of a plan; :class:`InputRejected` naming the field
    when the joint, the round, the length or a value is wrong."""
    lengths = [len(p.effort) for p in msg.points]
    efforts = [p.effort[0] if len(p.effort) else math.nan for p in msg.points]
    return _check_plan(stamp_to_ns(msg.header.stamp), msg.header.frame_id,
                       list(msg.joint_names), efforts, lengths, wheel, N, topic)


def plan_of_raw(raw: bytes, wheel: str, N: int, topic: str = 'plan',
                with_point: bool = False):
    """:func:`plan_of` from the serialized bytes (a ``raw=True`` subscription), read by
    :mod:`~dnc_mpc_ros.ros_common.cdr` without building the message object. With
    ``with_point``: ``(stamp_ns, round, torques, point)``, ``point`` None when the plan names
    none."""
    try:
        sec, nanosec, frame, names, efforts, lengths = read_plan(raw)
    except (CdrError, UnicodeDecodeError) as exc:
        raise InputRejected(f'{topic}: malformed message ({exc})') from None
    out = _check_plan(int(sec) * NS_PER_S + int(nanosec), frame, names, efforts, lengths,
                      wheel, N, topic)
    return (*out, _frame_point(frame, topic)) if with_point else out


def _frame_parts(frame: str, topic: str) -> tuple[str, str | None]:
    body = frame[len(ITERATE_PREFIX):]
    if POINT_TAG in body:
        r, point = body.split(POINT_TAG, 1)
        return r, point
    return body, None


def _frame_point(frame: str, topic: str) -> int | None:
    point = _frame_parts(frame, topic)[1]
    if point is None:
        return None
    try:
        value = int(point)
    except ValueError:
        raise InputRejected(f'{topic}: bad point in header.frame_id {frame!r}') from None
    if value < 0:
        raise InputRejected(f'{topic}: negative point in header.frame_id {frame!r}')
    return value


def _check_plan(stamp_ns: int, frame: str, names: list, efforts, lengths: list[int],
                wheel: str, N: int, topic: str) -> tuple[int, int, np.ndarray]:
    if names != [wheel]:
        raise InputRejected(f'{topic}: joint_names must be [{wheel!r}], got {names}')
    if not frame.startswith(ITERATE_PREFIX):
        raise InputRejected(f"{topic}: header.frame_id must be 'iterate:<r>', got {frame!r}")
    try:
        r = int(_frame_parts(frame, topic)[0])
    except ValueError:
        raise InputRejected(f'{topic}: bad iterate in header.frame_id {frame!r}') from None
    if r < 0:
        raise InputRejected(f'{topic}: negative iterate {r}')
    if len(lengths) != N:
        raise InputRejected(f'{topic}: needs {N} points, got {len(lengths)}')
    for i, n in enumerate(lengths):
        if n != 1:
            raise InputRejected(f'{topic}: points[{i}].effort needs 1 entry, got {n}')
    out = np.array(efforts, dtype=float)
    if not np.all(np.isfinite(out)):
        i = int(np.flatnonzero(~np.isfinite(out))[0])
        raise InputRejected(f'{topic}: points[{i}].effort[0] is not finite ({out[i]})')
    return stamp_ns, r, out


# ====================================================================== arrays
def array_to_msg(array: np.ndarray, labels: Sequence[str] | None = None) -> Float64MultiArray:
    """Pack a 1-D or 2-D array, row-major, with labelled dimensions.

    ``labels`` gives one label per dimension (default ``rows``/``cols`` or ``data``).
    """
    arr = np.asarray(array, dtype=float)
    if arr.ndim not in (1, 2):
        raise ValueError(f'array_to_msg: expected 1-D or 2-D, got shape {arr.shape}')
    if labels is None:
        labels = ('data',) if arr.ndim == 1 else ('rows', 'cols')
    if len(labels) != arr.ndim:
        raise ValueError(f'array_to_msg: {len(labels)} labels for {arr.ndim} dimensions')
    msg = Float64MultiArray()
    stride = arr.size
    dims = []
    for label, size in zip(labels, arr.shape):
        dims.append(MultiArrayDimension(label=str(label), size=int(size), stride=int(stride)))
        stride = stride // size if size else 0
    msg.layout.dim = dims
    msg.layout.data_offset = 0
    msg.data = arr.ravel().tolist()
    return msg


def msg_to_array(msg: Float64MultiArray, topic: str = 'Float64MultiArray',
                 shape: tuple[int, ...] | None = None) -> np.ndarray:
    """Unpack a Float64MultiArray into an array shaped by its layout.

    Raises ValueError naming ``topic`` if the layout does not match the data, the shape
    differs from ``shape`` (when given), or any entry is not finite.
    """
    data = np.asarray(msg.data, dtype=float)[msg.layout.data_offset:]
    dims = tuple(int(d.size) for d in msg.layout.dim) or (data.size,)
    if int(np.prod(dims)) != data.size:
        raise ValueError(f'{topic}: layout {dims} does not match {data.size} data entries')
    arr = data.reshape(dims)
    if shape is not None and arr.shape != tuple(shape):
        raise ValueError(f'{topic}: expected shape {tuple(shape)}, got {arr.shape}')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{topic}: contains non-finite entries')
    return arr


def labels_of(msg: Float64MultiArray) -> list[str]:
    """The dimension labels of a Float64MultiArray."""
    return [d.label for d in msg.layout.dim]


def linear_model_msgs(A_d, B_d, x_ss, u_ss, Ts: float) -> dict[str, Float64MultiArray]:
    """The five latched ``vehicle/linear_model/*`` messages of a linear model, by topic, with
    the interface's dimension labels (``state``, ``input``, ``seconds``)."""
    return {ifc.TOPIC_LM_A: array_to_msg(A_d, ('state', 'state')),
            ifc.TOPIC_LM_B: array_to_msg(B_d, ('state', 'input')),
            ifc.TOPIC_LM_X_SS: array_to_msg(x_ss, ('state',)),
            ifc.TOPIC_LM_U_SS: array_to_msg(u_ss, ('input',)),
            ifc.TOPIC_LM_TS: array_to_msg([Ts], ('seconds',))}
