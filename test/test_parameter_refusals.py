"""Refused parameter changes are logged at WARN (``log_refused_parameter_changes``): on a
plain node for each kind of refusal, and on every node executable, through ``set_parameters``
in process and through the parameter service from another node. The lines are read back
from ``/rosout``, as another process would see them."""
from __future__ import annotations

import pytest
from rcl_interfaces.msg import Log, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import ParameterNotDeclaredException
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from ros_helpers import RosoutLog

from dnc_mpc_ros.nodes.bag_recorder import BagRecorderNode
from dnc_mpc_ros.nodes.centralized_controller import CentralizedControllerNode
from dnc_mpc_ros.nodes.speed_controller import SpeedControllerNode
from dnc_mpc_ros.nodes.wheel_controller import WheelControllerNode
from dnc_mpc_ros.ros_common.params import DOUBLE, descriptor, log_refused_parameter_changes

pytestmark = pytest.mark.ros   # ROS nodes or processes: make test, not make check


def _refusing_node(ros):
    """``fixed`` read-only, ``count`` an integer, ``guarded`` refused below 0 by a callback;
    the helper applied twice (it must wrap once)."""
    node = ros.node('refusing')
    node.declare_parameter('fixed', 1.0, descriptor('read-only', DOUBLE))
    node.declare_parameter('count', 3, ParameterDescriptor(description='writable'))
    node.declare_parameter('guarded', 1.0, descriptor('>= 0', DOUBLE, read_only=False))

    def guard(params):
        for p in params:
            if p.name == 'guarded' and p.value < 0:
                return SetParametersResult(successful=False, reason='guarded must be >= 0')
        return SetParametersResult(successful=True)
    node.add_on_set_parameters_callback(guard)
    log_refused_parameter_changes(node)
    log_refused_parameter_changes(node)
    return node


def test_every_kind_of_refusal_is_one_warn_line_with_name_value_and_reason(ros):
    node = _refusing_node(ros)
    log = RosoutLog(ros)
    name = node.get_logger().name

    (r,) = node.set_parameters([Parameter('fixed', value=2.5)])
    assert not r.successful and node.get_parameter('fixed').value == 1.0
    log.wait_for(name, "'fixed' = 2.5 (double)", 'read-only parameter')

    (r,) = node.set_parameters([Parameter('count', value='many')])
    assert not r.successful
    log.wait_for(name, "'count' = 'many' (string)", 'Wrong parameter type')

    r = node.set_parameters_atomically([Parameter('count', value=4),
                                        Parameter('guarded', value=-1.0)])
    assert not r.successful and node.get_parameter('count').value == 3
    log.wait_for(name, "'count' = 4 (integer), 'guarded' = -1.0 (double) together",
                 'guarded must be >= 0')

    ok = node.set_parameters([Parameter('count', value=5), Parameter('guarded', value=2.0)])
    assert all(r.successful for r in ok) and node.get_parameter('count').value == 5

    with pytest.raises(ParameterNotDeclaredException):
        node.set_parameters([Parameter('nope', value=[1.0, 2.0])])
    log.wait_for(name, "'nope' = [1.0, 2.0] (double_array)", 'not declared')

    node.get_logger().info('end of the requests')
    log.wait_for(name, 'end of the requests', level=Log.INFO)
    warned = log.texts(name)
    assert len(warned) == 4, warned            # one line per refusal, none for a success
    assert all(t.startswith('refused parameter change ') for t in warned), warned


def _node_factories(tmp_path):
    """Each node executable's class, built with defaults (controllers wait for a model)."""
    return {
        'wheel_controller': lambda ctx: WheelControllerNode('front_left', context=ctx),
        'centralized_controller': lambda ctx: CentralizedControllerNode(context=ctx),
        'speed_controller': lambda ctx: SpeedControllerNode(context=ctx),
        'bag_recorder': lambda ctx: BagRecorderNode(context=ctx, parameter_overrides=[
            Parameter('output', value=str(tmp_path / 'bag'))]),
    }


@pytest.mark.parametrize('kind', ['wheel_controller', 'centralized_controller',
                                  'speed_controller', 'bag_recorder'])
def test_a_node_logs_a_read_only_change_refused_in_process_and_by_service(ros, tmp_path, kind):
    """The simulator's case is in test_vehicle_sim_node.py (its node is shared there)."""
    node = ros.add(_node_factories(tmp_path)[kind](ros.context))
    log = RosoutLog(ros)
    name = node.get_logger().name
    param = 'diagnostics_period' if kind != 'bag_recorder' else 'flush_interval'
    before = node.get_parameter(param).value

    (r,) = node.set_parameters([Parameter(param, value=7.5)])
    assert not r.successful and 'read-only' in r.reason
    log.wait_for(name, f"'{param}' = 7.5 (double)", 'read-only parameter')

    client = AsyncParameterClient(log.node, node.get_fully_qualified_name())
    ros.spin_until(client.services_are_ready, 10.0, 'parameter services')
    future = client.set_parameters([Parameter(param, value=8.5)])
    ros.spin_until(future.done, 10.0, 'the set_parameters response')
    (r,) = future.result().results
    assert not r.successful and 'read-only' in r.reason
    log.wait_for(name, f"'{param}' = 8.5 (double)", 'read-only parameter')
    assert node.get_parameter(param).value == before
