"""Who may write each topic of the contract: the legitimate writers by node name, no rclpy.

The simulator (``vehicle_sim``) is the only writer of ``/clock``, the states, the driver's
inputs and the linear model; each wheel's torque command and plan come from that wheel's
controller (``wheel_controller_<w>``) or, for every wheel, from a node that is not a wheel
controller (``centralized_controller``, ``speed_controller``, a test playing the
controllers). ``/diagnostics`` is every node's. The simulator pins its command writers and the
recorder every single-writer topic it records by these rules
(:class:`~dnc_mpc_ros.ros_common.sources.SourceGuard`).
"""
from __future__ import annotations

from collections.abc import Sequence

from dnc_mpc_ros.interface import (
    LINEAR_MODEL_TOPICS,
    STATE_TOPICS,
    TOPIC_CLOCK,
    TOPIC_DIAGNOSTICS,
    TOPIC_SPEED_REQUEST,
    TOPIC_STEERING,
    TOPIC_TYPES,
    WHEELS,
    plan_topic,
    torque_cmd_topic,
    wheel_node_name,
)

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
