"""A foreign writer's flood against a guarded subscription, in three processes: a reader (the
package's SourceGuard, under the EventsExecutor the nodes run or the SingleThreadedExecutor),
the pinned writer ``genuine`` at a steady rate and a ``rogue`` that sends N messages as fast as
it can. Each prints what it saw: the genuine messages received and their latency, the refused
count, the reader's CPU time. From the repository root, with ``ROS_DOMAIN_ID`` and
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` set::

    python test/bench_flood.py reader events 25 &
    python test/bench_flood.py writer genuine 200 20 &
    python test/bench_flood.py writer rogue 20000 0; wait
"""
from __future__ import annotations

import sys
import time

import rclpy
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import Float64

from dnc_mpc_ros.ros_common.messages import PUBLISH_QOS, SAMPLE_QOS
from dnc_mpc_ros.ros_common.sources import SourceGuard

TOPIC = '/flood/x'


def writer(name: str, n: int, rate: float) -> None:
    """``n`` messages (the genuine one: its send time, for the latency) at ``rate`` per s
    (0: as fast as it can), once the reader matched."""
    node = rclpy.create_node(name)
    pub = node.create_publisher(Float64, TOPIC, PUBLISH_QOS)
    deadline = time.monotonic() + 20.0
    while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)                   # the reader's graph names this writer
    t0 = time.monotonic()
    for _ in range(n):
        pub.publish(Float64(data=time.monotonic() if name == 'genuine' else -1.0))
        if rate > 0:
            time.sleep(1.0 / rate)
    acked = pub.wait_for_all_acked(Duration(seconds=30))
    print(f'{name}: {n} sent in {time.monotonic() - t0:.2f} s, acked {acked}', flush=True)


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
        if argv[0] == 'writer':
            writer(argv[1], int(argv[2]), float(argv[3]))
        else:
            reader(argv[1], float(argv[2]))
    finally:
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main(sys.argv[1:]))
