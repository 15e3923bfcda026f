"""Real-time scheduling of a node's process (ros_common/cpu_priority.py) and how a real-time
``dnc-mpc run`` asks for it: SCHED_FIFO on every thread or nothing changed, said either way,
and only for the simulator and the controllers."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from dnc_mpc_ros.ros_common import cpu_priority
from dnc_mpc_ros.runner.run import RunSpec, commands

CHILD = r'''
import json, os, threading, time
from dnc_mpc_ros.ros_common import cpu_priority
stop = threading.Event()
workers = [threading.Thread(target=stop.wait) for _ in range(3)]
for w in workers:
    w.start()
def policies():
    return sorted({(os.sched_getscheduler(int(t)), os.sched_getparam(int(t)).sched_priority)
                   for t in os.listdir('/proc/self/task')})
applied, what = cpu_priority.set_realtime_priority(5)
threads = len(os.listdir('/proc/self/task'))
during = policies()
cpu_priority.set_normal_scheduling()
after = policies()
stop.set()
print(json.dumps({'applied': applied, 'what': what, 'during': during, 'after': after,
                  'threads': threads}))
'''


@pytest.mark.skipif(not hasattr(os, 'sched_setscheduler'), reason='Linux scheduling only')
def test_every_thread_gets_fifo_or_none_does_and_normal_scheduling_comes_back():
    """In a child process (the test's own scheduling stays as it is): with the right to it
    (root here) all threads, the main one and three others, run SCHED_FIFO at 5; without
    it none changes and the message says refused. Either way all are SCHED_OTHER after."""
    out = subprocess.run([sys.executable, '-c', CHILD], capture_output=True, text=True,
                         timeout=60, check=True, env={**os.environ, 'PYTHONPATH': os.getcwd()})
    got = json.loads(out.stdout.strip().splitlines()[-1])
    fifo, other = [os.SCHED_FIFO, 5], [os.SCHED_OTHER, 0]
    assert got['threads'] >= 4
    if got['applied']:
        assert got['during'] == [fifo]
        assert got['what'] == f'SCHED_FIFO priority 5 on {got["threads"]} threads'
    else:
        assert got['during'] == [other] and 'refused' in got['what']
    assert got['after'] == [other]


def test_zero_and_out_of_range_change_nothing():
    assert cpu_priority.set_realtime_priority(0) == (False, 'normal scheduling')
    applied, what = cpu_priority.set_realtime_priority(100)
    assert not applied and 'realtime_priority 100' in what and '1..99' in what


def test_a_refusal_midway_puts_back_the_threads_already_changed(monkeypatch):
    """The second thread refuses: the first gets its old policy back (no half-FIFO
    process), and the message says refused."""
    calls = []

    def setscheduler(tid, policy, param):
        calls.append((tid, policy, param.sched_priority))
        if len(calls) == 2:
            raise PermissionError(1, 'Operation not permitted')

    monkeypatch.setattr(cpu_priority, '_threads', lambda: [11, 12, 13])
    monkeypatch.setattr(os, 'sched_getscheduler', lambda tid: os.SCHED_OTHER)
    monkeypatch.setattr(os, 'sched_getparam', lambda tid: os.sched_param(0))
    monkeypatch.setattr(os, 'sched_setscheduler', setscheduler)
    applied, what = cpu_priority.set_realtime_priority(7)
    assert not applied and 'refused' in what and 'not permitted' in what
    assert calls == [(11, os.SCHED_FIFO, 7), (12, os.SCHED_FIFO, 7), (11, os.SCHED_OTHER, 0)]


def _priority(argv: list[str]) -> str | None:
    hits = [a for a in argv if a.startswith('realtime_priority:=')]
    return hits[0].split(':=')[1] if hits else None


@pytest.mark.parametrize('mode, iterations', [('dnc', 0), ('dnc_iter', 3), ('centralized', 0),
                                              ('equal_torque', 0)])
def test_a_realtime_run_asks_it_for_the_control_path_only(tmp_path, mode, iterations):
    rt = commands(RunSpec('x', mode, iterations, realtime=True, rt_priority=10), tmp_path)
    for name, argv in rt.items():
        assert _priority(argv) == (None if name == 'bag_recorder' else '10'), name
    for spec in (RunSpec('x', mode, iterations, realtime=False, rt_priority=10),
                 RunSpec('x', mode, iterations, realtime=True, rt_priority=0)):
        assert all(_priority(argv) is None for argv in commands(spec, tmp_path).values())
