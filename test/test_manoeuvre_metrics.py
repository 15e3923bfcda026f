"""A driven run's criteria (dnc_mpc_ros/recording/manoeuvre.py), the yaw-rate reference
(vehicle_sim/driven_steady_state.py: yaw_rate_references) and the sine-with-dwell family
(dnc_mpc_ros/runner/family.py, the scenario's ``family`` field)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from dnc_mpc_ros.errors import BadInput
from dnc_mpc_ros.recording.manoeuvre import manoeuvre_metrics
from dnc_mpc_ros.runner.family import family_members, fmvss_rows, member_name
from vehicle_sim.driven_steady_state import equal_torque_steady_state, yaw_rate_references
from vehicle_sim.model import TwoTrackModel
from vehicle_sim.scenario import ScenarioError, load_scenario, scenario_from_mapping


def test_the_metrics_are_their_definitions_and_leave_out_samples_without_a_reference():
    V = np.array([10.0, 11.0, 12.0, 13.0])
    V_ref = np.array([10.0, 10.0, 10.0, 10.0])            # errors 0, 1, 2, 3
    beta = np.radians([0.5, -2.0, 1.0, 0.0])
    r = np.radians([10.0, 12.0, 14.0, 99.0])
    r_ref = np.radians([9.0, 15.0, 14.0, np.nan])         # errors 1, -3, 0; the last: none
    m = manoeuvre_metrics(V, beta, r, V_ref, r_ref)
    assert m['yaw_rate_error_rms_deg_s'] == pytest.approx(math.sqrt((1 + 9 + 0) / 3))
    assert m['yaw_rate_error_peak_deg_s'] == pytest.approx(3.0)
    assert m['sideslip_peak_deg'] == pytest.approx(2.0)
    assert m['speed_error_rms'] == pytest.approx(math.sqrt((0 + 1 + 4 + 9) / 4))
    assert (m['reference_samples'], m['reference_missing']) == (3, 1)
    with pytest.raises(ValueError, match='equal, non-zero length'):
        manoeuvre_metrics(V, beta, r, V_ref, r_ref[:3])
    none = manoeuvre_metrics(V, beta, r, V_ref, np.full(4, np.nan))
    assert math.isnan(none['yaw_rate_error_rms_deg_s']) and none['reference_missing'] == 4


def test_the_reference_is_the_cars_own_steady_state_at_each_sample():
    model = TwoTrackModel()
    V = [15.0, 15.0, 0.0, 30.0, float('nan')]
    delta = [0.02, 0.03, 0.02, 0.3, 0.02]                # 30 m/s at 17 deg: beyond the tyres
    ref = yaw_rate_references(model, V, delta)
    for k in (0, 1):
        assert ref[k] == equal_torque_steady_state(model, V[k], delta[k]).x_ss[2]
    assert np.isnan(ref[2:]).all()


def test_a_family_writes_one_scenario_per_amplitude_factor(tmp_path):
    members = family_members('sine_dwell', [1.5, 6.5], tmp_path)
    assert [k for k, _ in members] == [1.5, 6.5]
    a = load_scenario(members[0][1])
    b = load_scenario(members[1][1])
    assert a.name == member_name('sine_dwell', 1.5) == 'sine_dwell_k1.5' and not a.family
    assert b.steering.amplitude == pytest.approx(a.steering.amplitude * 6.5 / 1.5, rel=1e-12)
    assert load_scenario('sine_dwell').family == (1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0,
                                                  5.5, 6.0, 6.5)
    with pytest.raises(BadInput, match='no steering: sine_dwell'):
        family_members('cornering', [2.0], tmp_path)
    with pytest.raises(BadInput, match='must be > 0'):
        family_members('sine_dwell', [0.0], tmp_path)


@pytest.mark.parametrize('family, match', [
    ({'amplitude_factor': []}, 'non-empty list'),
    ({'amplitude_factor': [2.0, -1.0]}, r'family\.amplitude_factor\[1\]'),
    ({'amplitude': [2.0]}, 'must be {amplitude_factor'),
])
def test_a_bad_family_is_refused_naming_the_field(family, match):
    data = {'name': 'x', 'duration': 6.0, 'start': 'driver',
            'speed_request': {'constant': 22.0},
            'steering': {'sine_dwell': {'start': 1.0, 'amplitude_factor': 2.0}},
            'family': family}
    with pytest.raises(ScenarioError, match=match):
        scenario_from_mapping(data, 'x.yaml')
    data['steering'] = {'sine_dwell': {'start': 1.0, 'amplitude_deg': 2.0}}
    data['family'] = {'amplitude_factor': [2.0]}
    with pytest.raises(ScenarioError, match='needs steering: sine_dwell with an amplitude_fac'):
        scenario_from_mapping(data, 'x.yaml')


def test_the_fmvss_rows_are_by_strategy_and_amplitude():
    ok = {'ratio_1_00': 10.0, 'ratio_1_75': 5.0, 'passed': True}
    rows = fmvss_rows([{'name': 'dnc', 'amplitude_factor': 2.0, 'fmvss': ok},
                       {'name': 'dnc', 'amplitude_factor': 6.5, 'fmvss_error': 'no peak'},
                       {'name': 'dnc', 'failed': 'a node died', 'amplitude_factor': 3.0},
                       {'name': 'centralized', 'fmvss': ok}])     # no family: left out
    assert rows == {'dnc': {2.0: ok, 6.5: {'error': 'no peak'}, 3.0: {'error': 'a node died'}}}


def test_the_lateral_displacement_is_judged_from_5_a_on():
    from dnc_mpc_ros.recording.fmvss import fmvss_verdict
    c = {'ratio_1_00_pass': True, 'ratio_1_75_pass': True, 'displacement_pass': False,
         'passed': False, 'ratio_1_00': 30.0, 'ratio_1_75': -25.0, 'ratio_limits': [35.0, 20.0]}
    assert not fmvss_verdict(c, 2.0)['ratios_within_in_size']     # |-25| > 20
    assert fmvss_verdict(dict(c, ratio_1_75=-19.0), 2.0)['ratios_within_in_size']
    assert fmvss_verdict(c, 4.5)['passed'] and not fmvss_verdict(c, 4.5)['displacement_judged']
    assert not fmvss_verdict(c, 5.0)['passed'] and not fmvss_verdict(c, None)['passed']
    assert not fmvss_verdict(dict(c, ratio_1_75_pass=False, displacement_pass=True),
                             2.0)['passed']
    assert load_scenario('sine_dwell').steering.factor == 6.5


def test_the_in_process_loops_drive_a_driven_scenario_or_refuse_it(tmp_path):
    """dnc-mpc vehicle drives a manoeuvre through the simulator's core (the step's profile
    from its definition); the cornering loop, which has no driver, refuses one."""
    import json
    import math

    from vehicle_sim.driven_steady_state import steer_for_lateral_acceleration
    from vehicle_sim.model import TwoTrackModel

    from dnc_mpc_ros.cli.main import main
    out = tmp_path / 'runs.json'
    assert main(['vehicle', '--scenario', 'step_steer', '--schedule', 'point', '--mode', 'dnc',
                 '--json', str(out)]) == 0
    (row,) = json.loads(out.read_text())
    assert (row['strategy'], row['schedule']) == ('dnc', 'point')
    angle = steer_for_lateral_acceleration(TwoTrackModel(), 22.2222, 4.0).delta
    assert len(row['delta']) == 61
    for k, delta in enumerate(row['delta']):   # 0 before 1.0 s, a 0.1 s rise, then the angle
        t = 0.1 * k
        want = 0.0 if t <= 1.0 + 1e-9 else angle * min(1.0, (t - 1.0) / 0.1)
        assert delta == pytest.approx(want, abs=1e-9), t
    assert math.isfinite(row['tracking_cost']) and row['peak_torque_Nm'] <= 400.0
    from dnc_mpc_ros.vehicle_control.closed_loop import run_closed_loop
    with pytest.raises(ValueError, match='does not drive'):
        run_closed_loop(None, None, load_scenario('sine_dwell'), None, 'dnc')
