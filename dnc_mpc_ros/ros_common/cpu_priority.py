"""Real-time CPU scheduling of a node's process (Linux ``SCHED_FIFO``), as a ROS 2 control
stack does for its control loop: the simulator and the controllers run ahead of every normal
process (a CPU hog, the recorder), so a busy machine delays their samples less.

:func:`set_realtime_priority` is best effort: without the right (root, ``CAP_SYS_NICE`` or an
``rtprio`` limit) it changes nothing and says so, and the node runs with normal scheduling.
"""
from __future__ import annotations

import os

#: the node parameter, in every node that takes it (0: normal scheduling)
PARAMETER = 'realtime_priority'
#: its description
DESCRIPTION = ('SCHED_FIFO priority of the whole process (1 to 99; 0 = normal scheduling); '
               'without the right to it the node warns and runs with normal scheduling')


def _threads() -> list[int]:
    try:
        return sorted(int(t) for t in os.listdir('/proc/self/task'))
    except OSError:
        return [0]


def set_normal_scheduling() -> None:
    """Every thread of this process back to ``SCHED_OTHER`` (always allowed)."""
    if not hasattr(os, 'sched_setscheduler'):
        return
    for tid in _threads():
        try:
            if os.sched_getscheduler(tid) != os.SCHED_OTHER:
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            pass


def set_realtime_priority(priority: int) -> tuple[bool, str]:
    """``SCHED_FIFO`` at ``priority`` for every thread of this process (those that exist:
    threads made later inherit it from the thread that makes them). Returns (applied, what
    happened, for the log); on a refusal every thread keeps (or gets back) its policy.

    A node takes it only while it runs its samples (a controller from activation, the
    simulator from sample 0): a design or a start-up at that priority would keep the other
    nodes' processes, and their discovery, off the CPU."""
    priority = int(priority)
    if priority <= 0:
        return False, 'normal scheduling'
    if not hasattr(os, 'sched_setscheduler'):
        return False, 'SCHED_FIFO is not available on this system: normal scheduling'
    low, high = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
    if not low <= priority <= high:
        return False, (f"{PARAMETER} {priority} is outside SCHED_FIFO's {low}..{high}: normal "
                       'scheduling')
    done: list[tuple[int, int, int]] = []
    try:
        for tid in _threads():
            before = (os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority)
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            done.append((tid, *before))
    except OSError as exc:
        for tid, policy, prio in done:
            try:
                os.sched_setscheduler(tid, policy, os.sched_param(prio))
            except OSError:
                pass
        return False, (f'SCHED_FIFO priority {priority} refused ({exc.strerror or exc}): normal '
                       'scheduling')
    return True, f'SCHED_FIFO priority {priority} on {len(done)} threads'


def take_realtime_priority(logger, priority: int) -> bool:
    """:func:`set_realtime_priority` said in ``logger`` (INFO when applied, WARN when refused;
    nothing for 0). Returns whether it applies."""
    if int(priority) <= 0:
        return False
    applied, what = set_realtime_priority(priority)
    (logger.info if applied else logger.warning)(what)
    return applied
