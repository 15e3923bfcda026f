"""Vehicle scenarios, the ``dnc-mpc vehicle-model`` report and the plant benchmark helper."""
from __future__ import annotations

import argparse
import json
import math
import re

import numpy as np
import pytest
import scipy.linalg
import yaml

from vehicle_sim import report
from vehicle_sim.scenario import (
    ScenarioError,
    load_scenario,
    scenario_from_mapping,
)

TS = 0.1  # s
DELTA = math.radians(10.0)  # rad


def _base() -> dict:
    return {'name': 'unit', 'duration': 3.0,
            'initial_offset': {'V': -1.0, 'beta_deg': 2.0, 'yaw_rate_deg': -5.0},
            'yaw_moment_pulses': {'kick': {'start': 1.0, 'duration': 0.2, 'moment': 1500.0}},
            'friction_steps': {'a': {'time': 2.0, 'mu_scale': 0.95},
                               'b': {'time': 2.5, 'mu_scale': 1.0}}}


@pytest.fixture(scope='module')
def cornering():
    return load_scenario('cornering')


@pytest.fixture(scope='module')
def vehicle():
    from vehicle_sim.linearize import linearize
    from vehicle_sim.model import TwoTrackModel
    from vehicle_sim.plant import Plant
    from vehicle_sim.steady_state import solve_steady_state
    model = TwoTrackModel()
    ss = solve_steady_state(model)
    return model, ss, linearize(model, ss, Ts=TS), Plant(model, Ts=TS)


# ---------------------------------------------------------------------------- scenarios
def test_default_cornering_scenario(cornering):
    assert cornering.name == 'cornering' and cornering.duration == 6.0
    assert dict(cornering.initial_offset) == pytest.approx(
        {'V': -1.0, 'beta': math.radians(2.0), 'yaw_rate': math.radians(-5.0)})
    assert cornering.wheel_speeds == 'scaled'
    assert len(cornering.yaw_moment_pulses) == 1 and len(cornering.friction_steps) == 2
    assert len(cornering.sample_times(TS)) == 60


def test_parameters_at(cornering):
    expected = {0.0: (1.0, 0.0), 1.9: (1.0, 0.0), 2.0: (1.0, 1500.0), 2.1: (1.0, 1500.0),
                2.2: (1.0, 0.0), 4.0: (0.95, 0.0), 4.4: (0.95, 0.0), 4.5: (1.0, 0.0),
                5.9: (1.0, 0.0)}
    for t, (mu, mz) in expected.items():
        np.testing.assert_allclose(cornering.parameters_at(t, DELTA), [DELTA, mu, mz],
                                   err_msg=f't = {t}')
    # on the sample grid, round-off of k * Ts does not move a pulse edge
    active = [k for k, t in enumerate(cornering.sample_times(TS))
              if cornering.parameters_at(t, DELTA)[2] != 0.0]
    assert active == [20, 21]


def test_initial_state_scales_the_wheel_speeds_with_V(cornering):
    x_ss = np.r_[11.0, 0.0125, 0.776, 34.0, 37.0, 35.0, 39.0]
    x0 = cornering.initial_state(x_ss)
    np.testing.assert_allclose(x0[:3], x_ss[:3] + [-1.0, math.radians(2), math.radians(-5)])
    np.testing.assert_allclose(x0[3:], x_ss[3:] * 10.0 / 11.0)
    data = _base() | {'wheel_speeds': 'steady_state', 'initial_offset': {'w_fl': 2.0}}
    x0 = scenario_from_mapping(data).initial_state(x_ss)
    np.testing.assert_allclose(x0, x_ss + np.r_[0, 0, 0, 2.0, 0, 0, 0])


def test_list_form_path_and_ros_params_wrapping(tmp_path):
    data = _base()
    data['yaw_moment_pulses'] = [{'start': 1.0, 'duration': 0.2, 'moment': 1500.0}]
    path = tmp_path / 'wrapped.yaml'
    path.write_text(yaml.safe_dump({'vehicle_sim': {'ros__parameters': data}}))
    sc = load_scenario(path)
    assert sc.name == 'unit' and sc.yaw_moment_at(1.1) == 1500.0 and sc.mu_scale_at(2.2) == 0.95
    assert load_scenario(str(path)) == sc


@pytest.mark.parametrize('change, field', [
    (lambda d: d.pop('duration'), "'duration' is missing"),
    (lambda d: d.update(duration=-1.0), "'duration' must be positive"),
    (lambda d: d.update(duration=float('nan')), "'duration' must be a finite"),
    (lambda d: d.update(name=''), "'name'"),
    (lambda d: d.update(extra=1), "'extra' is unknown"),
    (lambda d: d['initial_offset'].update(speed=1.0), "'initial_offset.speed' names no state"),
    (lambda d: d['initial_offset'].update(V_deg=1.0), "'initial_offset.V_deg'"),
    (lambda d: d['initial_offset'].update(beta=0.1),
     "'initial_offset.beta' repeats the offset of 'beta'"),
    (lambda d: d['yaw_moment_pulses']['kick'].pop('moment'),
     "'yaw_moment_pulses.kick.moment' is missing"),
    (lambda d: d['yaw_moment_pulses']['kick'].update(duration=0.0),
     "'yaw_moment_pulses.kick.duration' must be positive"),
    (lambda d: d['yaw_moment_pulses']['kick'].update(moment='big'),
     "'yaw_moment_pulses.kick.moment' must be a number"),
    (lambda d: d['yaw_moment_pulses']['kick'].update(start=5.0), "'yaw_moment_pulses'"),
    (lambda d: d['friction_steps']['a'].update(mu_scale=0.0),
     "'friction_steps.a.mu_scale' must be positive"),
    (lambda d: d['friction_steps']['a'].update(mu=1.0), "'friction_steps.a.mu' is unknown"),
    (lambda d: d.update(wheel_speeds='free'), "'wheel_speeds' must be one of"),
])
def test_validation_errors_name_the_field(change, field):
    data = _base()
    change(data)
    with pytest.raises(ScenarioError, match='^' + re.escape(f'test.yaml: field {field}')):
        scenario_from_mapping(data, label='test.yaml')


def test_unknown_scenario_lists_the_available_ones():
    with pytest.raises(FileNotFoundError, match='available: .*cornering'):
        load_scenario('no_such_scenario')


def test_a_clipped_lqr_recovers_from_the_default_scenario(cornering, vehicle):
    """The default scenario suits a linear controller: LQR on (A_d, B_d), torques clipped to
    +-400 N m, brings the nonlinear plant back to the steady state despite the disturbances."""
    model, ss, lm, plant = vehicle
    Q = np.diag([10.0, 1e3, 1e2, 1e-2, 1e-2, 1e-2, 1e-2])  # V, beta, yaw rate, wheel speeds
    R = 1e-4 * np.eye(4)  # 1/(N m)^2
    P = scipy.linalg.solve_discrete_are(lm.A_d, lm.B_d, Q, R)
    K = np.linalg.solve(R + lm.B_d.T @ P @ lm.B_d, lm.B_d.T @ P @ lm.A_d)
    limit = model.params.torque_limit
    x = cornering.initial_state(ss.x_ss)
    for t in cornering.sample_times(TS):
        u = np.clip(ss.u_ss - K @ (x - ss.x_ss), -limit, limit)
        x = plant.step(x, u, cornering.parameters_at(t, ss.delta))
    dx = x - ss.x_ss
    assert abs(dx[0]) < 0.05 and abs(dx[1]) < math.radians(0.05) and abs(dx[2]) < 0.005


# ---------------------------------------------------------------------------- report
def _parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    report.add_arguments(parser)
    return parser.parse_args(list(argv))


def test_report_prints_and_writes_json(tmp_path, capsys):
    out = tmp_path / 'vehicle_model.json'
    assert report.run(_parse('--json', str(out))) == 0
    text = capsys.readouterr().out
    for word in ('x_ss', 'u_ss', 'residual', 'A_c', 'B_c', 'A_d', 'B_d',
                 'continuous eigenvalues', 'discrete eigenvalues'):
        assert word in text
    doc = json.loads(out.read_text())
    for key in ('x_ss', 'u_ss', 'A_c', 'B_c', 'A_d', 'B_d', 'eig_c', 'eig_d', 'Ts',
                'residual_norm', 'state_names', 'input_names', 'operating_point',
                'vehicle_parameters'):
        assert key in doc, key
    assert doc['residual_norm'] <= 1e-9 and doc['Ts'] == TS
    assert np.array(doc['A_d']).shape == (7, 7) and np.array(doc['B_d']).shape == (7, 4)
    assert max(abs(u) for u in doc['u_ss']) <= 400.0


def test_report_other_point_and_failure(tmp_path, capsys):
    out = tmp_path / 'straight.json'
    args = _parse('--V', '20', '--beta-deg', '0', '--yaw-rate-deg', '0', '--delta-deg', '0',
                  '--ts', '0.05', '--json', str(out))
    assert report.run(args) == 0
    doc = json.loads(out.read_text())
    assert doc['Ts'] == 0.05 and doc['x_ss'][0] == 20.0
    np.testing.assert_allclose(doc['u_ss'], 0.0, atol=1e-8)
    # a Namespace without the optional attributes works too
    assert report.run(argparse.Namespace(json=None)) == 0
    capsys.readouterr()
    assert report.run(_parse('--V', '15', '--yaw-rate-deg', '17', '--delta-deg', '3')) == 1
    assert 'error' in capsys.readouterr().err


def test_benchmark_step_returns_a_time():
    from vehicle_sim.plant import benchmark_step
    t = benchmark_step(n=3)
    assert math.isfinite(t) and t > 0.0
