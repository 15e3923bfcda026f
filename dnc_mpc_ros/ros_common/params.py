"""Parameters of the node executables: descriptors (description, type, range, read-only), a
table of them declared at once, the check of a value against its choices, and a WARN line for
every parameter change a node refuses."""
from __future__ import annotations

import array
import functools
import threading
from collections.abc import Mapping, Sequence

from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, ParameterType
from rclpy.exceptions import ParameterNotDeclaredException
from rclpy.parameter import Parameter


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


def declare_parameters(node, table: Mapping[str, tuple[object, ParameterDescriptor]]) -> dict:
    """Declare every parameter of ``table`` (name -> (default, descriptor)) on ``node``, in
    its order; their values (the command line's, a params file's or the defaults), by name."""
    return {name: node.declare_parameter(name, default, desc).value
            for name, (default, desc) in table.items()}


def one_of(name: str, value: str, choices: Sequence[str]) -> str:
    """``value`` of parameter ``name`` if it is one of ``choices``, else ValueError naming the
    parameter and the choices."""
    if value not in choices:
        raise ValueError(f"parameter '{name}' must be one of {', '.join(choices)}; "
                         f'got {value!r}')
    return value


#: A refused value is shown up to this many characters (a long array is cut, marked ``...``).
MAX_VALUE_CHARS = 200


def describe_request(param: Parameter) -> str:
    """``name = value (type)`` of a requested change, the value cut to
    :data:`MAX_VALUE_CHARS`; ``(not_set)`` asks to undeclare the parameter."""
    value = param.value
    if isinstance(value, array.array | tuple):
        value = list(value)
    text = repr(value)
    if len(text) > MAX_VALUE_CHARS:
        text = text[:MAX_VALUE_CHARS - 3] + '...'
    return f"'{param.name}' = {text} ({param.type_.name.lower()})"


def log_refused_parameter_changes(node) -> None:
    """Log at WARN every change of ``node``'s parameters that is refused: one line naming
    each parameter asked for, the value and type asked and the reason given.

    Refusals come from rclpy's descriptor checks (read-only, wrong type, out of range, a
    static parameter asked to be undeclared), from the node's on-set-parameters callbacks,
    from a pre-set callback that empties the request, or from an undeclared name
    (ParameterNotDeclaredException, re-raised after the line). In rclpy 7.1 a pre-set
    callback runs before any check, and the descriptor checks refuse a change before any
    on-set callback is called (each of those runs only if the ones before it accepted), so
    no callback sees every refusal. This therefore wraps the node's public
    ``set_parameters`` and ``set_parameters_atomically``, on this instance only; the
    ``~/set_parameters`` and ``~/set_parameters_atomically`` services call the latter, so
    requests from other processes (``ros2 param set``) are logged too. Results and
    exceptions are passed on unchanged; a change that succeeds logs nothing.

    A set-parameters request carries no identity of its caller in ROS 2, so the line cannot
    say who asked. Calling this twice on one node wraps once.
    """
    if getattr(node.set_parameters_atomically, 'logs_refusals', False):
        return
    logger = node.get_logger()
    set_each, set_atomically = node.set_parameters, node.set_parameters_atomically
    nesting = threading.local()     # a wrapped call made inside another logs nothing itself

    def warn(params: Sequence[Parameter], reason: str) -> None:
        asked = ', '.join(describe_request(p) for p in params)
        together = ' together' if len(params) > 1 else ''
        logger.warning(f'refused parameter change {asked}{together}: {reason}')

    def call(setter, params: Sequence[Parameter]):
        outer = not getattr(nesting, 'depth', 0)
        nesting.depth = getattr(nesting, 'depth', 0) + 1
        try:
            return setter(params)
        except ParameterNotDeclaredException as exc:
            if outer:
                warn(params, f'not declared ({exc})')
            raise
        finally:
            nesting.depth -= 1

    @functools.wraps(set_each)
    def set_parameters(parameter_list):
        outer = not getattr(nesting, 'depth', 0)
        results = []
        for param in parameter_list:        # one at a time, as rclpy does
            (result,) = call(set_each, [param])
            if outer and not result.successful:
                warn([param], result.reason)
            results.append(result)
        return results

    @functools.wraps(set_atomically)
    def set_parameters_atomically(parameter_list):
        outer = not getattr(nesting, 'depth', 0)
        params = list(parameter_list)
        result = call(set_atomically, params)
        if outer and not result.successful:
            warn(params, result.reason)
        return result

    set_parameters_atomically.logs_refusals = True
    node.set_parameters = set_parameters
    node.set_parameters_atomically = set_parameters_atomically
