"""The model a controller must be given (vehicle_control/model_file.py, the expected_model
parameter) and the bounded design store (core/design_cache.prune_stored)."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest
from controller_harness import Bus, linear_model_msgs, wheel_node
from ros_helpers import RosHarness, RosoutLog

from dnc_mpc_ros.core.design_cache import prune_stored
from dnc_mpc_ros.modes import Mode
from dnc_mpc_ros.runner.inprocess import vehicle_linear_model
from dnc_mpc_ros.runner.run import RunSpec, commands, expected_model
from dnc_mpc_ros.vehicle_control.controller import LinearModelData
from dnc_mpc_ros.vehicle_control.model_file import (
    load_linear_model,
    model_differences,
    save_linear_model,
)


@pytest.fixture(scope='module')
def lm() -> LinearModelData:
    return vehicle_linear_model()[2]


def test_a_model_file_holds_the_published_doubles_exactly(lm, tmp_path):
    path = save_linear_model(lm, tmp_path / 'm.npz')
    back = load_linear_model(path)
    for name in ('A_d', 'B_d', 'x_ss', 'u_ss'):
        assert np.array_equal(getattr(back, name), getattr(lm, name)), name
    assert back.Ts == lm.Ts and model_differences(lm, back) == []


def test_a_bad_model_file_is_refused_naming_the_parameter(lm, tmp_path):
    with pytest.raises(ValueError, match='expected_model: .*missing.npz'):
        load_linear_model(tmp_path / 'missing.npz')
    partial = tmp_path / 'partial.npz'
    np.savez(partial, A_d=lm.A_d)
    with pytest.raises(ValueError, match='no B_d, x_ss, u_ss, Ts'):
        load_linear_model(partial)
    wrong = tmp_path / 'wrong.npz'
    np.savez(wrong, A_d=lm.A_d[:6, :6], B_d=lm.B_d, x_ss=lm.x_ss, u_ss=lm.u_ss,
             Ts=np.array(lm.Ts))
    with pytest.raises(ValueError, match='a_d: expected shape'):
        load_linear_model(wrong)


def test_model_differences_name_each_array_and_its_largest_difference(lm):
    B = lm.B_d.copy()
    B[2, 1] += 7.5
    B[0, 0] -= 0.25
    got = LinearModelData(A_d=lm.A_d, B_d=B, x_ss=lm.x_ss + 1.5, u_ss=lm.u_ss, Ts=0.05)
    diff = model_differences(lm, got)
    assert diff == ['B_d: 2 entries differ, the largest by 7.5 at (2, 1)',
                    'x_ss: 7 entries differ, the largest by 1.5 at 0',
                    f'Ts: 1 entry differs, the largest by {abs(lm.Ts - 0.05):.3g} at 0']


def test_a_run_gives_its_controllers_the_model_its_simulator_publishes(lm, tmp_path):
    spec = RunSpec('x', Mode.DNC_ITER, 5)
    path = expected_model(spec, tmp_path)
    assert path == tmp_path / 'expected_model.npz'
    assert model_differences(lm, load_linear_model(path)) == []
    for mode, its in ((Mode.DNC_ITER, 5), (Mode.CENTRALIZED, 0), (Mode.EQUAL_TORQUE, 0)):
        cmds = commands(RunSpec('x', mode, its), tmp_path / 'bag', path)
        controllers = [argv for name, argv in cmds.items()
                       if name not in ('vehicle_sim', 'bag_recorder')]
        assert controllers and all(f'expected_model:={path}' in argv for argv in controllers)
        assert f'expected_model:={path}' not in cmds['vehicle_sim']
    other = RunSpec('x', Mode.DNC, 0, sim_config=tmp_path / 'vehicle_sim.yaml')
    assert expected_model(other, tmp_path / 'other') is None


def test_a_model_other_than_the_expected_one_is_refused_and_the_node_waits(ctrl, tmp_path):
    """vehicle_sim's own endpoint publishes a plausible model with B negated: refused
    (unconfigured, ERROR naming B_d), no design made; the expected model then configures."""
    path = save_linear_model(ctrl.lm, tmp_path / 'expected.npz')
    with RosHarness() as ros:
        log = RosoutLog(ros)
        node = wheel_node(ros, ctrl, 'front_left', expected_model=str(path))
        bus = Bus(ros, ctrl)
        lmod = ctrl.lm
        for topic, msg in linear_model_msgs(lmod.A_d, -lmod.B_d, lmod.x_ss, lmod.u_ss,
                                            lmod.Ts).items():
            bus.lm_pubs[topic].publish(msg)
        ros.spin_until(lambda: node.rejected_models >= 1, 10.0, 'the model refused')
        assert node.ctrl is None and not node.ready and node.exit_code == 0
        log.wait_for('wheel_controller_front_left', 'differs from expected_model',
                     'B_d: 28 entries differ', level=40)    # ERROR
        bus.publish_linear_model()
        ros.spin_until(lambda: node.ready, 10.0, 'configured with the expected model')
        np.testing.assert_array_equal(node.ctrl.lm.B_d, ctrl.lm.B_d)


def test_the_design_store_is_bounded_and_spares_what_an_envelope_names(tmp_path):
    names = [f'design_{k:032x}.json' for k in range(6)]
    for age, name in enumerate(names):          # design 0 the newest
        path = tmp_path / name
        path.write_text('{}')
        path.with_suffix('.lock').write_text('')
        os.utime(path, ns=(10**18 - age * 10**9, 10**18 - age * 10**9))
    (tmp_path / 'envelope_x.json').write_text(json.dumps(
        {'points': [{'design_file': names[5]}, {'design_file': ''}]}))
    removed = prune_stored(tmp_path, keep=2)
    assert [p.name for p in removed] == [names[2], names[3], names[4]]
    left = sorted(p.name for p in tmp_path.glob('design_*.json'))
    assert left == sorted([names[0], names[1], names[5]])
    assert not (tmp_path / names[2]).with_suffix('.lock').exists()
    assert prune_stored(tmp_path, keep=2) == []
