"""A writer in a process of its own (its own DDS participant), as a second process started
with a legitimate node's name would be: ``python -m dnc_mpc_ros.faults.impostor NAME
TOPIC=TYPE ...`` makes the node ``NAME`` with a publisher (the per-sample QoS) of each
``TYPE`` (``<package>/msg/<Name>``) on its ``TOPIC``, prints ``impostor ready`` and spins,
publishing nothing, until SIGINT or SIGTERM.
"""
from __future__ import annotations

import sys

READY = 'impostor ready'


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) < 2 or not all('=' in a for a in args[1:]):
        print('usage: python -m dnc_mpc_ros.faults.impostor NAME TOPIC=TYPE ...',
              file=sys.stderr)
        return 2
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node

    from dnc_mpc_ros.recording.bags import message_class
    from dnc_mpc_ros.ros_common.messages import SAMPLE_QOS
    rclpy.init()
    node = Node(args[0], start_parameter_services=False)
    for spec in args[1:]:
        topic, msgtype = spec.split('=', 1)
        node.create_publisher(message_class(msgtype), topic, SAMPLE_QOS)
    print(READY, flush=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
