"""``launch/vehicle.launch.py``. ros2launch is not on PyPI, so CI checks the file statically
(its arguments, its nodes and their executables) and, where ``launch`` and ``launch_ros`` are
importable (a ROS install), also builds its launch description for every mode."""
from __future__ import annotations

import ast
import importlib.util

import pytest
from ros_helpers import REPO_ROOT

LAUNCH = REPO_ROOT / 'launch' / 'vehicle.launch.py'
ARGUMENTS = {'mode', 'iterations', 'scenario', 'realtime', 'record', 'bag', 'namespace',
             'expected_model'}


def test_launch_file_declares_its_arguments_and_starts_the_executables():
    tree = ast.parse(LAUNCH.read_text(encoding='utf-8'))
    (table,) = [node.value for node in ast.walk(tree) if isinstance(node, ast.AnnAssign)
                and getattr(node.target, 'id', '') == 'ARGUMENTS']
    assert {k.value for k in table.keys} == ARGUMENTS
    assert any(isinstance(node, ast.Call) and getattr(node.func, 'id', '') ==
               'DeclareLaunchArgument' for node in ast.walk(tree))
    executables = {kw.value.value for node in ast.walk(tree) if isinstance(node, ast.Call)
                   and getattr(node.func, 'id', '') == 'Node' for kw in node.keywords
                   if kw.arg == 'executable'}
    assert executables == {'vehicle_sim', 'wheel_controller', 'centralized_controller',
                           'speed_controller', 'bag_recorder'}
    setup = (REPO_ROOT / 'setup.py').read_text(encoding='utf-8')
    assert "glob('launch/*.launch.py')" in setup      # installed to share/dnc_mpc_ros/launch


@pytest.mark.skipif(importlib.util.find_spec('launch_ros') is None,
                    reason='launch_ros is not installed (not on PyPI; a ROS install has it)')
@pytest.mark.parametrize('mode, expected', [('dnc', 6), ('dnc_iter', 6), ('centralized', 3),
                                             ('equal_torque', 3)])
def test_launch_description_per_mode(mode, expected, monkeypatch):
    from launch import LaunchContext
    from launch_ros.actions import Node
    spec = importlib.util.spec_from_file_location('vehicle_launch', LAUNCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    monkeypatch.setattr(module, 'get_package_share_directory', lambda _: str(REPO_ROOT))
    context = LaunchContext()
    for action in module.generate_launch_description().entities:
        action.visit(context)
    context.launch_configurations['mode'] = mode
    nodes = [a for a in module._nodes(context) if isinstance(a, Node)]
    assert len(nodes) == expected
