"""A foreign writer's flood against a guarded subscription, in three processes: a reader (the
package's SourceGuard, under the EventsExecutor the nodes run or the SingleThreadedExecutor),
the pinned writer ``genuine`` at a steady rate and a ``rogue`` that sends N messages as fast as
it can (both ``bench_writer.py``). Each prints what it saw: the genuine messages received and
their latency, the refused count, the reader's CPU time. From the repository root, with
``ROS_DOMAIN_ID`` and ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` set::

    python test/bench_flood.py events 25 &
    python test/bench_writer.py genuine stamp 200 20 &
    python test/bench_writer.py rogue stamp 20000 0; wait
"""
from __future__ import annotations

import sys
import time

import rclpy
from bench_writer import FLOOD_TOPIC as TOPIC
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import Float64

from dnc_mpc_ros.ros_common.messages import SAMPLE_QOS
from dnc_mpc_ros.ros_common.sources import SourceGuard


def reader(executor: str, seconds: float) -> None:
    """Spin a guarded subscription pinned to ``genuine`` for ``seconds``."""
    from rclpy.experimental import EventsExecutor
    node = rclpy.create_node('flood_reader')
    guard = SourceGuard(node)
    latency: list[float] = []
    guard.subscribe(Float64, TOPIC, lambda m: latency.append(time.monotonic() - m.data),
                    SAMPLE_QOS, ['genuine'])
    ex = EventsExecutor() if executor == 'events' else SingleThreadedExecutor()
    ex.add_node(node)
    end = time.monotonic() + seconds
    cpu0 = time.process_time()
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.1)
    cpu = time.process_time() - cpu0
    first = ', '.join(f'{1e3 * v:.1f}' for v in latency[:3])
    latency.sort()
    mid = 1e3 * latency[len(latency) // 2] if latency else float('nan')
    worst = 1e3 * latency[-1] if latency else float('nan')
    print(f'reader[{executor}]: genuine {len(latency)}, latency median {mid:.2f} ms, max '
          f'{worst:.2f} ms (the first three: {first} ms); refused {guard.refused_on(TOPIC)}; cpu '
          f'{cpu:.2f} s', flush=True)


def main(argv: list[str]) -> int:
    rclpy.init()
    try:
        reader(argv[0], float(argv[1]))
    finally:
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main(sys.argv[1:]))
