"""Dependencies go one way (docs/architecture.md).

Two checks of the layer table below:

- statically, every ``import`` of every module, including those inside functions, resolved
  to the module it names (relative imports too), is of its own layer or one it may use, and
  the layers without ROS import no ROS package;
- dynamically, each layer's modules are imported in a fresh interpreter in which every layer
  it may not use (and, for the layers without ROS, rclpy and the message packages) is made
  unimportable, so an import hidden behind ``importlib`` or a re-export fails too.
"""
from __future__ import annotations

import ast
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ('dnc_mpc_ros', 'vehicle_sim')

#: layer -> modules (a name matches itself and its submodules), in dependency order
LAYERS: dict[str, tuple[str, ...]] = {
    # the interface contract and the package's vocabulary: names, paths, errors, modes
    'contract': ('dnc_mpc_ros', 'dnc_mpc_ros.interface', 'dnc_mpc_ros.paths',
                 'dnc_mpc_ros.errors', 'dnc_mpc_ros.modes', 'dnc_mpc_ros.settings',
                 'dnc_mpc_ros.discovery'),
    # the numerical core of the paper's method
    'core': ('dnc_mpc_ros.core',),
    # the controller side of the vehicle and the examples' problems (no ROS, no plant)
    'vehicle': ('dnc_mpc_ros.vehicle', 'dnc_mpc_ros.examples',
                'dnc_mpc_ros.examples.academic', 'dnc_mpc_ros.examples.generated'),
    # bags and what was delivered: storage, scan, repair, reading back
    'recording': ('dnc_mpc_ros.bag_mcap', 'dnc_mpc_ros.bag_metadata', 'dnc_mpc_ros.bag_scan',
                  'dnc_mpc_ros.bag_repair', 'dnc_mpc_ros.bag_cli', 'dnc_mpc_ros.delivery',
                  'dnc_mpc_ros.recording'),
    # the ROS helpers both sides of a run share
    'ros_common': ('dnc_mpc_ros.ros_common',),
    # the controller nodes and the recorder node
    'nodes': ('dnc_mpc_ros.nodes',),
    # the plant: the nonlinear vehicle simulator and its node
    'plant': ('vehicle_sim',),
    # everything that starts, compares or benchmarks both sides
    'orchestration': ('dnc_mpc_ros.cli', 'dnc_mpc_ros.run_cli', 'dnc_mpc_ros.system_run',
                      'dnc_mpc_ros.bench', 'dnc_mpc_ros.bench_dompc',
                      'dnc_mpc_ros.bench_scaling', 'dnc_mpc_ros.soak', 'dnc_mpc_ros.faults',
                      'dnc_mpc_ros.netns', 'dnc_mpc_ros.plots', 'dnc_mpc_ros.design_cli',
                      'dnc_mpc_ros.ros_floor', 'dnc_mpc_ros.vehicle_cli',
                      'dnc_mpc_ros.examples.academic_cli'),
}
#: layer -> the other layers it may import
ALLOWED: dict[str, set[str]] = {
    'contract': set(),
    'core': {'contract'},
    'vehicle': {'core', 'contract'},
    'recording': {'contract'},
    'ros_common': {'recording', 'contract'},
    'nodes': {'ros_common', 'vehicle', 'core', 'recording', 'contract'},
    'plant': {'ros_common', 'recording', 'contract'},
    'orchestration': set(LAYERS) - {'orchestration'},
}
#: the layers that must run without ROS (no rclpy, no message packages)
WITHOUT_ROS = {'contract', 'core', 'vehicle'}
ROS_PACKAGES = ('rclpy', 'rosidl_runtime_py', 'rosidl_parser', 'builtin_interfaces',
                'rcl_interfaces', 'launch', 'launch_ros')


def _is_ros(top: str) -> bool:
    return top in ROS_PACKAGES or top.endswith('_msgs') or top.endswith('_srvs')


def _modules() -> dict[str, tuple[Path, bool]]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob('*.py')):
            parts = list(path.relative_to(ROOT).with_suffix('').parts)
            is_pkg = parts[-1] == '__init__'
            out['.'.join(parts[:-1] if is_pkg else parts)] = (path, is_pkg)
    return out


MODULES = _modules()


def layer_of(module: str) -> str:
    """The layer of the longest matching name in :data:`LAYERS`."""
    best, best_len = None, -1
    for layer, names in LAYERS.items():
        for name in names:
            if (module == name or module.startswith(name + '.')) and len(name) > best_len:
                best, best_len = layer, len(name)
    if best is None:
        raise AssertionError(f'{module} is in no layer: add it to LAYERS')
    return best


def _imports(module: str) -> set[str]:
    path, is_pkg = MODULES[module]
    package = module if is_pkg else module.rpartition('.')[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split('.')[:len(package.split('.')) - (node.level - 1)]
                target = '.'.join(base + ([node.module] if node.module else []))
            else:
                target = node.module
            out.add(target)
            # `from pkg import module`: the module itself is what is used
            out.update(f'{target}.{a.name}' for a in node.names
                       if f'{target}.{a.name}' in MODULES)
    return out


def test_every_module_has_a_layer():
    for module in MODULES:
        layer_of(module)


@pytest.mark.parametrize('module', sorted(MODULES))
def test_imports_go_one_way(module):
    layer = layer_of(module)
    bad = []
    for target in sorted(_imports(module)):
        top = target.split('.')[0]
        if top in PACKAGES:
            other = layer_of(target)
            if other != layer and other not in ALLOWED[layer]:
                bad.append(f'{target} ({other})')
        elif layer in WITHOUT_ROS and _is_ros(top):
            bad.append(f'{target} (ROS)')
    assert not bad, f'{module} ({layer}) imports ' + ', '.join(bad)


_BLOCKER = textwrap.dedent('''
    import importlib.abc, sys
    BLOCKED, NO_ROS = {blocked!r}, {no_ros!r}
    LAYERS = {layers!r}

    def layer_of(name):
        best, n = None, -1
        for layer, names in LAYERS.items():
            for m in names:
                if (name == m or name.startswith(m + '.')) and len(m) > n:
                    best, n = layer, len(m)
        return best

    class Block(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            top = name.split('.')[0]
            if top in ('dnc_mpc_ros', 'vehicle_sim') and layer_of(name) in BLOCKED:
                raise ImportError(f'layer {{layer_of(name)}} is not importable here: {{name}}')
            if NO_ROS and (top in {ros!r} or top.endswith('_msgs') or top.endswith('_srvs')):
                raise ImportError(f'ROS is not importable here: {{name}}')
            return None

    sys.meta_path.insert(0, Block())
    import importlib
    for m in {modules!r}:
        importlib.import_module(m)
    print('ok', len({modules!r}))
''')


@pytest.mark.parametrize('layer', [k for k in LAYERS if k != 'orchestration'])
def test_each_layer_imports_without_the_layers_above(layer):
    modules = sorted(m for m in MODULES if layer_of(m) == layer)
    blocked = sorted(set(LAYERS) - ALLOWED[layer] - {layer})
    code = _BLOCKER.format(blocked=blocked, no_ros=layer in WITHOUT_ROS, layers=LAYERS,
                           ros=ROS_PACKAGES, modules=modules)
    proc = subprocess.run([sys.executable, '-c', code], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip() == f'ok {len(modules)}'


def test_the_checks_catch_a_violation(tmp_path):
    """A core module that imported a node would be reported by both checks."""
    assert layer_of('dnc_mpc_ros.core.solvers') == 'core'
    assert layer_of('dnc_mpc_ros.nodes.wheel_controller') not in ALLOWED['core']
    code = _BLOCKER.format(blocked=sorted(set(LAYERS) - ALLOWED['core'] - {'core'}),
                           no_ros=True, layers=LAYERS, ros=ROS_PACKAGES,
                           modules=['dnc_mpc_ros.nodes.controller_core'])
    proc = subprocess.run([sys.executable, '-c', code], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode != 0 and 'not importable here' in proc.stderr
