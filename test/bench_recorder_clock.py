"""Measure what the recorder's guarded /clock costs per message against rclpy's own raw
subscription (docs/reliability.md, "The recorder's /clock").

A writer process named ``vehicle_sim`` (a DDS participant of its own, as the simulator is)
publishes ``--messages`` Clock messages at ``--rate`` per second to this process, whose node
takes them with a raw subscription, either rclpy's (``plain``) or the recorder's
:class:`~dnc_mpc_ros.ros_common.sources.SourceGuard` one pinned to the writer (``guarded``),
into a callback that only counts them. The cost of a message is this process's CPU time
(``time.process_time``: every thread, DDS's included) from the first message to the last,
over the messages between. Each round measures both, in turns, under both of rclpy's
executors (the recorder runs under the EventsExecutor); the median of the rounds is printed.
With the guarded one it also times the guard's survey of the graph (``SourceGuard.refresh``,
which the recorder runs every ``GUARD_REFRESH_S``), in CPU time per call over 1000 calls.

Run: ``python test/bench_recorder_clock.py [--messages 3000] [--rate 1000] [--rounds 5]``.
"""
from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

def measure(executor_name: str, kind: str, messages: int, rate: float,
            index: int) -> tuple[float, float | None]:
    """CPU us per message of one reader, fed by a writer process of its own, and (guarded)
    CPU us per survey of the graph."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor
    from rosgraph_msgs.msg import Clock

    from dnc_mpc_ros import interface as ifc
    from dnc_mpc_ros.nodes.bag_recorder import RECORD_QOS
    from dnc_mpc_ros.ros_common.sources import SourceGuard

    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node(f'bench_reader_{index}', context=ctx)
    got: list[float] = []

    def count(_raw) -> None:
        got.append(time.process_time())

    guard = SourceGuard(node)
    if kind == 'plain':
        node.create_subscription(Clock, ifc.TOPIC_CLOCK, count, RECORD_QOS, raw=True)
    else:
        guard.subscribe(Clock, ifc.TOPIC_CLOCK, count, RECORD_QOS, [ifc.SIMULATOR_NODE],
                        raw=True)
    executor = (EventsExecutor if executor_name == 'EventsExecutor'
                else SingleThreadedExecutor)(context=ctx)
    executor.add_node(node)
    writer = subprocess.Popen([sys.executable, str(ROOT / 'test' / 'bench_writer.py'),
                               ifc.SIMULATOR_NODE, 'clock', str(messages), str(rate)],
                              cwd=ROOT, stdout=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 30.0 + messages / rate
        while len(got) < messages:
            executor.spin_once(timeout_sec=0.1)
            if time.monotonic() > deadline:
                raise RuntimeError(f'{executor_name}, {kind}: {len(got)} of {messages} '
                                   'messages taken')
        survey = None
        if kind == 'guarded':
            if not guard.pinned(ifc.TOPIC_CLOCK):
                raise RuntimeError('the writer was not pinned')
            start = time.process_time()
            for _ in range(1000):
                guard.refresh()
            survey = (time.process_time() - start) / 1000 * 1e6
    finally:
        writer.wait(timeout=30.0)
        executor.shutdown()
        guard.destroy()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    return (got[-1] - got[0]) / (messages - 1) * 1e6, survey


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--messages', type=int, default=3000)
    ap.add_argument('--rate', type=float, default=1000.0)
    ap.add_argument('--rounds', type=int, default=5)
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    results: dict[str, list[float]] = {}
    surveys: list[float] = []
    index = 0
    for _ in range(args.rounds):
        for executor_name in ('SingleThreadedExecutor', 'EventsExecutor'):
            for kind in ('plain', 'guarded'):
                index += 1
                us, survey = measure(executor_name, kind, args.messages, args.rate, index)
                results.setdefault(f'{executor_name}, {kind}', []).append(us)
                if survey is not None:
                    surveys.append(survey)
    print(f'{args.messages} /clock messages at {args.rate:g}/s, {args.rounds} rounds: CPU us '
          'per message (median; min - max)')
    for name, us in results.items():
        print(f'  {name:32s} {statistics.median(us):6.1f}  ({min(us):.1f} - {max(us):.1f})')
    print(f'  {"a survey of the graph (refresh)":32s} {statistics.median(surveys):6.1f}  '
          f'({min(surveys):.1f} - {max(surveys):.1f})')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
