"""Start-up and real time across processes (launch-free, bounded, every process cleaned up).

- A controller started 30 s after the simulator still gets sample 0: the simulator waits for
  it to be *active* and never runs open loop.
- Real time at 10 Hz: the wheel controllers in ``dnc`` and ``dnc_iter`` (5 iterations) get
  their commands in before the next tick. The bound here is generous (the machine is shared);
  the measured numbers belong to the benchmark (``dnc-mpc run --realtime``, README).
"""
from __future__ import annotations

import time

import pytest
from geometry_msgs.msg import TwistStamped
from ros_helpers import REPO_ROOT, NodeProcess, RosHarness

from dnc_mpc_ros import interface as ifc
from dnc_mpc_ros.ros_common.messages import SAMPLE_QOS, stamp_to_ns
from dnc_mpc_ros.runner.inprocess import build
from dnc_mpc_ros.runner.run import RunSpec, run_one

pytestmark = pytest.mark.ros   # ROS nodes or processes: make test, not make check

PARAMS_FILE = REPO_ROOT / 'config' / 'vehicle_sim.yaml'


@pytest.fixture(scope='module', autouse=True)
def stored_design():
    """The design, stored once for the session (the nodes re-certify it)."""
    build('cornering')


def test_a_controller_started_30_s_late_gets_sample_0(tmp_path):
    scenario = tmp_path / 'short.yaml'
    scenario.write_text('name: short\nduration: 0.5\n')
    sim_args = ['--params-file', str(PARAMS_FILE), '-p', f'scenario:={scenario}',
                '-p', 'controllers:=[centralized_controller]', '-p', 'start_timeout:=120.0']
    with RosHarness() as ros:
        got: list[tuple[float, int]] = []
        ros.node('late_probe').create_subscription(
            TwistStamped, ifc.TOPIC_VELOCITY,
            lambda m: got.append((time.monotonic(), stamp_to_ns(m.header.stamp))), SAMPLE_QOS)
        with NodeProcess.module('vehicle_sim.node', tmp_path, ros_args=sim_args,
                                name='vehicle_sim') as sim:
            sim.wait_for_output('waiting for centralized_controller', 30.0)
            ros.spin_for(30.0)
            assert got == [] and sim.poll() is None      # waited, published nothing
            started = time.monotonic()
            with NodeProcess.module('dnc_mpc_ros.nodes.centralized_controller', tmp_path,
                                    name='centralized') as ctrl:
                ros.spin_until(lambda: sim.poll() is not None, 90.0, 'the run to end')
                ros.spin_for(0.3)
            assert ctrl.returncode == 0, ctrl.stderr
    assert sim.returncode == 0, sim.stderr
    assert [s for _, s in got] == [k * 100_000_000 for k in range(6)]   # from sample 0 on
    assert got[0][0] > started
    assert 'commands timed out or late 0' in sim.stderr + sim.stdout


@pytest.mark.parametrize('mode, iterations, priority', [('dnc', 0, 0), ('dnc_iter', 5, 10)])
def test_realtime_10_hz_commands_meet_the_tick(tmp_path, mode, iterations, priority):
    res = run_one(RunSpec(name=f'rt_{mode}', mode=mode, iterations=iterations, realtime=True,
                          rt_priority=priority, tolerate_timeouts=True, out_dir=tmp_path),
                  timeout=300)
    # the control path takes SCHED_FIFO (or says it was refused), the recorder does not
    logs = {p.stem: p.read_text() for p in (tmp_path / f'rt_{mode}').glob('*.log')}
    assert {'vehicle_sim', 'bag_recorder', 'wheel_front_left'} <= set(logs), sorted(logs)
    for name, text in logs.items():
        said = f'SCHED_FIFO priority {priority}' in text
        assert said == (priority > 0 and name != 'bag_recorder'), name
    n = res['samples'] - 1                                # integrated samples
    late = res['late_commands']
    assert set(late) == set(ifc.WHEELS) and n == 60
    # generous: a shared 2-core machine (the README has the measured numbers)
    assert sum(late.values()) <= 0.25 * 4 * n, late
    assert all(m['median'] > 0 for m in res['margin_ms'].values()), res['margin_ms']
    assert res['peak_torque_Nm'] <= 400.0 + 1e-9
    if mode == 'dnc_iter':
        assert res['inter_node_msgs_per_sample'] > 0


def test_a_design_that_fails_at_configure_leaves_the_node_unconfigured_then_code_3(tmp_path):
    """The Corollary 1 LP has no solution for the vehicle (terminal_design:=dd, and no
    fallback to the LMI routes): configure fails, the node says why at ERROR and stays
    unconfigured waiting for another model (the simulator republishes the same one: not
    designed again), and once linear_model_timeout is over it exits 3 naming the design
    error, without a traceback."""
    sim_args = ['--params-file', str(PARAMS_FILE), '-p', 'start_timeout:=60.0']
    with NodeProcess.module('vehicle_sim.node', tmp_path, ros_args=sim_args,
                            name='vehicle_sim'), \
            NodeProcess.module('dnc_mpc_ros.nodes.wheel_controller', tmp_path,
                               ros_args=['-p', 'wheel:=front_left', '-p',
                                         'terminal_design:=dd', '-p',
                                         'design_fallback:=false', '-p',
                                         'linear_model_timeout:=12.0'], name='fl') as ctrl:
        ctrl.wait_exit(60.0)
    assert ctrl.returncode == 3, ctrl.stderr
    assert ctrl.stderr.count('cannot build the controller from vehicle/linear_model/*') == 2
    assert 'unconfigured, waiting for another model' in ctrl.stderr   # the first, at ERROR
    assert 'no usable linear model after 12 s: the last one: cannot build' in ctrl.stderr
    assert 'Corollary 1 LP' in ctrl.stderr and 'Traceback' not in ctrl.stderr
