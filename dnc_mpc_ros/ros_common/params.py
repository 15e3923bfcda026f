"""Parameter descriptors shared by the node executables (description, type, range,
read-only)."""
from __future__ import annotations

from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, ParameterType


def descriptor(description: str, ptype: int, *, read_only: bool = True,
               low: float | None = None, high: float | None = None) -> ParameterDescriptor:
    """A parameter descriptor; read-only by default (the nodes read their parameters once)."""
    d = ParameterDescriptor(description=description, type=ptype, read_only=read_only)
    if low is not None and high is not None:
        d.floating_point_range = [FloatingPointRange(from_value=low, to_value=high, step=0.0)]
    return d


#: Short names of the parameter types the nodes declare.
DOUBLE = ParameterType.PARAMETER_DOUBLE
STRING = ParameterType.PARAMETER_STRING
BOOL = ParameterType.PARAMETER_BOOL
INTEGER = ParameterType.PARAMETER_INTEGER
STRING_ARRAY = ParameterType.PARAMETER_STRING_ARRAY
DOUBLE_ARRAY = ParameterType.PARAMETER_DOUBLE_ARRAY


def parameter_type(default) -> int:
    """The ROS parameter type of a Python default value (bool before int: bool is an int)."""
    if isinstance(default, bool):
        return BOOL
    if isinstance(default, int):
        return INTEGER
    if isinstance(default, float):
        return DOUBLE
    if isinstance(default, str):
        return STRING
    if isinstance(default, tuple | list):
        return STRING_ARRAY if all(isinstance(v, str) for v in default) else DOUBLE_ARRAY
    return ParameterType.PARAMETER_NOT_SET
