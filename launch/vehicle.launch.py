"""One recorded closed loop of the four-wheel vehicle: ``ros2 launch dnc_mpc_ros
vehicle.launch.py [mode:=dnc|dnc_iter|coop|centralized|equal_torque] [iterations:=5]
[scenario:=cornering] [realtime:=false] [record:=true] [bag:=runs/bag_<UTC time>]
[namespace:=]``.

Starts ``vehicle_sim``, the four ``wheel_controller`` nodes (or the ``centralized_controller``,
or for ``equal_torque`` the ``speed_controller``)
and, with ``record``, the ``bag_recorder``, all with the shipped params files; the
controllers follow the simulator's ``/clock`` (``use_sim_time``). The order of
start does not matter: the controllers are managed nodes that activate once the simulator's
linear model is in, and the simulator publishes sample 0 only when every controller is active
(and the recorder subscribed), so the bag holds the whole run. The launch ends when the
simulator ends its scenario (its exit code tells whether any command timed out).
"""
from __future__ import annotations

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node, PushRosNamespace

from dnc_mpc_ros.interface import WHEELS
from dnc_mpc_ros.modes import NODE_MODES, Mode

PACKAGE = 'dnc_mpc_ros'
MODES = (*NODE_MODES, Mode.CENTRALIZED, Mode.EQUAL_TORQUE)   # the mode:= choices, in order


def _true(value: str) -> bool:
    if value.lower() not in ('true', 'false', '1', '0'):
        raise ValueError(f"expected true or false, got {value!r}")
    return value.lower() in ('true', '1')


def _nodes(context):
    arg = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    if arg['mode'] not in MODES:
        raise ValueError(f"launch argument 'mode' must be one of {', '.join(MODES)}; got "
                         f"{arg['mode']!r}")
    realtime, record = _true(arg['realtime']), _true(arg['record'])
    timing = 'realtime' if realtime else 'lockstep'
    config = os.path.join(get_package_share_directory(PACKAGE), 'config')
    controller_yaml = os.path.join(config, 'controller.yaml')
    actions = [PushRosNamespace(arg['namespace'])] if arg['namespace'] else []
    # a controller (a restarted one too) commands only once the recorder subscribes to it;
    # with expected_model it refuses any other published linear model
    recorded = {'wait_for_subscribers': 'bag_recorder' if record else '',
                'expected_model': arg['expected_model']}
    if arg['mode'] == 'equal_torque':
        controllers = ['speed_controller']
        actions.append(Node(package=PACKAGE, executable='speed_controller',
                            parameters=[controller_yaml, {'timing': timing,
                                                          'use_sim_time': True,
                                                          **recorded}],
                            output='screen'))
    elif arg['mode'] == 'centralized':
        controllers = ['centralized_controller']
        actions.append(Node(package=PACKAGE, executable='centralized_controller',
                            parameters=[controller_yaml, {'timing': timing,
                                                          'use_sim_time': True,
                                                          **recorded}],
                            output='screen'))
    else:
        controllers = [f'wheel_controller_{w}' for w in WHEELS]
        params = {'mode': arg['mode'], 'timing': timing, 'use_sim_time': True, **recorded}
        if arg['mode'] != 'dnc':
            params['iterations'] = int(arg['iterations'])
        for w in WHEELS:
            actions.append(Node(package=PACKAGE, executable='wheel_controller',
                                name=f'wheel_controller_{w}',
                                parameters=[controller_yaml, {'wheel': w, **params}],
                                output='screen'))
    if record:
        # the recorder records each command and plan only from the simulator's controllers
        recorder = {'wait_for_commands': True, 'plant_writer': 'vehicle_sim',
                    'controllers': controllers,
                    **({'output': arg['bag']} if arg['bag'] else {})}
        actions.append(Node(package=PACKAGE, executable='bag_recorder', parameters=[recorder],
                            output='screen'))
    sim = Node(package=PACKAGE, executable='vehicle_sim',
               parameters=[os.path.join(config, 'vehicle_sim.yaml'),
                           {'scenario': arg['scenario'], 'mode': timing,
                            'controllers': controllers,
                            'wait_for_subscribers': 'bag_recorder' if record else '',
                            'paced_by': 'bag_recorder' if record else ''}],
               output='screen')
    actions.append(sim)
    # the run is over when the simulator is: stop the controllers and close the bag
    actions.append(RegisterEventHandler(OnProcessExit(target_action=sim, on_exit=[
        EmitEvent(event=Shutdown(reason='vehicle_sim ended its scenario'))])))
    return actions


#: launch argument -> (default, description)
ARGUMENTS: dict[str, tuple[str, str]] = {
    'mode': ('dnc', 'dnc, dnc_iter, coop, centralized or equal_torque (no torque vectoring)'),
    'iterations': ('5', 'cooperative iterations per sample (dnc_iter, coop)'),
    'scenario': ('cornering', 'config/scenarios/<name>.yaml, or a scenario file'),
    'realtime': ('false', 'simulator on a 1/Ts wall timer (else lock-step)'),
    'record': ('true', 'record the run with bag_recorder'),
    'bag': ('', "bag directory ('' = runs/bag_<UTC time>)"),
    'namespace': ('', 'a namespace for every node and topic'),
    'expected_model': ('', 'a linear model file (.npz) the controllers must be given, e.g. '
                           'the expected_model.npz of a dnc-mpc run; empty: any plausible one'),
}


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        *(DeclareLaunchArgument(name, default_value=default, description=description)
          for name, (default, description) in ARGUMENTS.items()),
        OpaqueFunction(function=_nodes),
    ])
