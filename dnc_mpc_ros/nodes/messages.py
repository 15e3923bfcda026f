"""Conversions between numpy arrays and ROS messages, and the QoS profiles of the contract."""
from __future__ import annotations

from typing import Sequence

import numpy as np
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

#: Latched topics (the linear model): late joiners receive the last message.
LATCHED_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: Per-sample data in lock-step: reliable, a small queue so no sample is dropped.
SAMPLE_QOS = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)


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
