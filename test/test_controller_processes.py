"""The controller executables as child processes (``python -m dnc_mpc_ros.nodes...``): start,
refusal and timeout exits, a per-node params section, pairing by stamp across processes, a peer
process that leaves the graph and comes back. The harness node plays vehicle_sim
(test/controller_harness.py).
"""
from __future__ import annotations

import signal

import numpy as np
import pytest
from controller_harness import (
    TS_NS,
    measured,
    reference,
    sample_of,
    wheel_node,
)
from ros_helpers import NodeProcess, wait_for_subscribers

from dnc_mpc_ros.core.solvers import DnCMPC
from dnc_mpc_ros.nodes.sample_logic import (
    Sample,
    WheelControllerCore,
)
from dnc_mpc_ros.ros_common.diagnostics import WARN

pytestmark = pytest.mark.ros   # ROS nodes or processes: make test, not make check


# ====================================================================== fixtures
# (ctrl, ros, bus: test/conftest.py)


def test_executable_waits_for_the_model_and_stops_cleanly(tmp_path):
    with NodeProcess.module('dnc_mpc_ros.nodes.wheel_controller', tmp_path,
                            ros_args=['-p', 'wheel:=front_left']) as proc:
        proc.wait_for_output('waiting for vehicle/linear_model/* from vehicle_sim', 20.0)
    assert proc.returncode == 0, proc.stderr


def test_executable_refuses_a_bad_wheel(tmp_path):
    with NodeProcess.module('dnc_mpc_ros.nodes.wheel_controller', tmp_path,
                            ros_args=['-p', 'wheel:=middle']) as proc:
        proc.wait_exit(20.0)
    assert proc.returncode == 2
    assert "parameter 'wheel' must be one of" in proc.stderr


def test_executable_gives_up_after_linear_model_timeout(tmp_path):
    with NodeProcess.module('dnc_mpc_ros.nodes.centralized_controller', tmp_path,
                            ros_args=['-p', 'linear_model_timeout:=1.0']) as proc:
        proc.wait_exit(20.0)
    assert proc.returncode == 3, proc.stderr
    assert 'no usable linear model after 1 s: missing vehicle/linear_model/a_d' in proc.stderr


def test_node_name_and_wheel_from_a_per_node_params_section(tmp_path):
    """The ROS way to name a wheel's node: -r __node:=fl_ecu, and its wheel from a params-file
    section of that name (the node reads `wheel` before it is named)."""
    params = tmp_path / 'ecus.yaml'
    params.write_text('fl_ecu:\n  ros__parameters:\n    wheel: front_left\n    mode: dnc\n'
                      'rr_ecu:\n  ros__parameters:\n    wheel: rear_right\n')
    with NodeProcess.module('dnc_mpc_ros.nodes.wheel_controller', tmp_path, ros_args=[
            '-r', '__node:=fl_ecu', '--params-file', str(params)]) as proc:
        proc.wait_for_output('[fl_ecu]: waiting for vehicle/linear_model', timeout=30.0)
        rc = proc.stop(signal.SIGINT)
    assert rc == 0 and 'Traceback' not in proc.stderr


def test_child_process_pairs_by_stamp_and_a_rejected_member_costs_one_sample(ros, bus, ctrl,
                                                                           tmp_path):
    """The same across processes: a wheel_controller executable (it loads the design the
    ``ctrl`` fixture stored) under duplicates, a replay, a flood of future stamps and a
    rejected member; every sample is answered exactly once, stamped, and nothing stalls."""
    ref = reference(ctrl, DnCMPC(ctrl.design))
    core = WheelControllerCore(ctrl, 'rear_left', 'dnc')
    with NodeProcess.module('dnc_mpc_ros.nodes.wheel_controller', tmp_path,
                            ros_args=['-p', 'wheel:=rear_left'], name='rear_left') as proc:
        proc.wait_for_output('active: wheel_controller_rear_left', 60.0)
        wait_for_subscribers(ros, bus.sample_pubs)
        ros.spin_until(lambda: bus.cmd_subs[2].get_publisher_count() >= 1, 10.0, 'cmd pub')
        effort = np.array(ctrl.lm.u_ss)
        xa, xb = measured(ctrl, 1), measured(ctrl, 2)
        bus.publish(xa, effort, TS_NS)
        bus.publish(xa, effort, TS_NS, topics=('v',), clock=False)   # duplicate (the same)
        ros.spin_until(lambda: bus.n_cmds(['rear_left']) == [1], 10.0, 'command of a')
        bus.publish(xa, effort, TS_NS, clock=False)                            # replayed
        for _ in range(5):
            bus.publish(xb, effort, 80 * TS_NS, clock=False)                   # future
        bus.publish(np.r_[1e300, xb[1:]], effort, 2 * TS_NS)                   # rejected V
        ros.spin_until(lambda: bus.n_cmds(['rear_left']) == [2], 10.0, 'answer of the bad one')
        bus.publish(xb, effort, 3 * TS_NS)
        ros.spin_until(lambda: bus.n_cmds(['rear_left']) == [3], 10.0, 'command of b')
        ros.spin_for(0.3)
    assert proc.returncode == 0, proc.stderr
    assert bus.cmd_stamps['rear_left'] == [TS_NS, 2 * TS_NS, 3 * TS_NS]
    c = bus.cmds['rear_left']
    assert c[0] == pytest.approx(ref(xa, effort)[2], abs=1e-9)
    core.step(sample_of(xa, effort, TS_NS))
    assert c[1] == pytest.approx(core.hold(Sample(index=1, stamp_ns=2 * TS_NS,
                                                  rejected=('x',))).commands[0], abs=1e-9)
    assert c[2] == pytest.approx(core.step(sample_of(xb, effort, 3 * TS_NS)).commands[0],
                                 abs=1e-9)
    assert 'rejected input: vehicle/velocity: twist.linear.x (V, m/s) = 1e+300' in proc.stderr


def test_a_peer_that_leaves_the_graph_is_reported_lost_and_back(ros, bus, ctrl, tmp_path):
    """rear_right runs as its own process (an in-process LifecycleNode stays in the graph after
    destroy_node with the rclpy wheels): when it exits, front_left reports it lost (WARN);
    when a new one starts, back."""
    fl = wheel_node(ros, ctrl, 'front_left', mode='coop', iterations=2, diagnostics_period=0.1)
    bus.connect([fl])

    def peer() -> NodeProcess:
        return NodeProcess.module('dnc_mpc_ros.nodes.wheel_controller', tmp_path, ros_args=[
            '-p', 'wheel:=rear_right', '-p', 'mode:=coop', '-p', 'iterations:=2'])

    with peer() as rr:
        rr.wait_for_output('active:', timeout=60.0)
        ros.spin_until(lambda: set(fl.peers_lost) == {'front_right', 'rear_left'}, 5.0,
                       'only the two absent peers lost')
        rr.stop(signal.SIGINT)                   # a clean exit leaves the graph at once
    ros.spin_until(lambda: 'rear_right' in fl.peers_lost, 5.0, 'peer lost')
    assert fl.level() == WARN and fl.peer_losses == 3
    ros.spin_until(lambda: 'rear_right' in bus.diag.get('wheel_controller/front_left', {}).get(
        'peers_lost', ''), 3.0, 'loss reported')
    with peer() as rr:
        rr.wait_for_output('active:', timeout=60.0)
        ros.spin_until(lambda: 'rear_right' not in fl.peers_lost, 5.0, 'peer back')
