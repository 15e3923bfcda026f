"""The writer process of the guard benchmarks (``bench_flood.py``, ``bench_recorder_clock.py``):
a node of its own (a DDS participant, as each of the package's nodes is) that waits for a
subscription on its topic, then 1 s more for the reader's graph to name it, publishes ``n``
messages on a fixed schedule of ``rate`` per s (0: as fast as it can), waits until they are
acknowledged and prints one line. Run from the repository root::

    python test/bench_writer.py NAME KIND N RATE

``KIND``: ``clock`` (``/clock`` ticks of 10 ms) or ``stamp`` (``std_msgs/Float64`` on
:data:`FLOOD_TOPIC` holding its send time, ``time.monotonic()``, for the reader's latency; a
writer named ``rogue`` sends -1 instead).
"""
from __future__ import annotations

import sys
import time
from collections.abc import Callable

import rclpy
from rclpy.duration import Duration
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64

from dnc_mpc_ros import interface as ifc
from dnc_mpc_ros.ros_common.messages import PUBLISH_QOS, SAMPLE_QOS, time_msg

#: the topic of the ``stamp`` messages
FLOOD_TOPIC = '/flood/x'
#: the writer's wait for the reader's graph to name it once matched, s
NAMED_WAIT_S = 1.0


def _clock(k: int) -> Clock:
    return Clock(clock=time_msg(k * 10_000_000))


def kinds(name: str) -> dict[str, tuple[type, str, object, Callable[[int], object]]]:
    """Per kind: the message type, topic, QoS and the message of the k-th send."""
    stamp = (lambda _k: Float64(data=-1.0)) if name == 'rogue' else (
        lambda _k: Float64(data=time.monotonic()))
    return {'clock': (Clock, ifc.TOPIC_CLOCK, SAMPLE_QOS, _clock),
            'stamp': (Float64, FLOOD_TOPIC, PUBLISH_QOS, stamp)}


def write(name: str, kind: str, n: int, rate: float) -> str:
    """Publish as the module says; returns the line it prints."""
    msg_type, topic, qos, message = kinds(name)[kind]
    node = rclpy.create_node(name, start_parameter_services=False)
    try:
        pub = node.create_publisher(msg_type, topic, qos)
        deadline = time.monotonic() + 20.0
        while pub.get_subscription_count() < 1:
            if time.monotonic() > deadline:
                raise RuntimeError(f'{name}: no subscription on {topic} within 20 s')
            time.sleep(0.01)
        time.sleep(NAMED_WAIT_S)
        start = time.monotonic()
        for k in range(n):
            if rate > 0:
                pause = start + k / rate - time.monotonic()
                if pause > 0:
                    time.sleep(pause)
            pub.publish(message(k))
        acked = pub.wait_for_all_acked(Duration(seconds=30))
        return f'{name}: {n} sent in {time.monotonic() - start:.2f} s, acked {acked}'
    finally:
        node.destroy_node()


def main(argv: list[str]) -> int:
    name, kind, n, rate = argv[0], argv[1], int(argv[2]), float(argv[3])
    rclpy.init()
    try:
        print(write(name, kind, n, rate), flush=True)
    finally:
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main(sys.argv[1:]))
