"""Parameter descriptors shared by the node executables (description, type, range,
read-only)."""
from __future__ import annotations

from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor


def descriptor(description: str, ptype: int, *, read_only: bool = True,
               low: float | None = None, high: float | None = None) -> ParameterDescriptor:
    """A parameter descriptor; read-only by default (the nodes read their parameters once)."""
    d = ParameterDescriptor(description=description, type=ptype, read_only=read_only)
    if low is not None and high is not None:
        d.floating_point_range = [FloatingPointRange(from_value=low, to_value=high, step=0.0)]
    return d
