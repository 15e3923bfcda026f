"""The operating envelope: its grid file, the scheduling rule (against a brute-force search),
the carry of a plan across a switch (against its definition), and a stored envelope refused
when it was tampered with or does not match what it is loaded for."""
import json
import math
import shutil

import numpy as np
import pytest

from dnc_mpc_ros.errors import ConfigError, ModelError
from dnc_mpc_ros.vehicle_control.envelope import (
    CERTIFIED,
    NO_STEADY_STATE,
    Envelope,
    EnvelopeError,
    EnvelopePoint,
    EnvelopeSpec,
    config_record,
    load_envelope,
    load_envelope_spec,
    store_envelope,
)
from dnc_mpc_ros.vehicle_control.schedule import Schedule, carry_plan


# ---------------------------------------------------------------------- the grid file
def test_the_shipped_grid_covers_5_to_30_m_s_and_the_manoeuvres_steering():
    spec = load_envelope_spec()
    assert spec.speeds[0] == 5.0 and spec.speeds[-1] == 30.0
    # sine with dwell 6.5 A at 80 km/h is 5.3 deg (both signs), the circle ramp up to about 6
    assert min(spec.steering_deg) <= -5.3 and max(spec.steering_deg) >= 6.0
    assert 0.0 in spec.steering_deg
    assert len(spec.grid) == len(spec.speeds) * len(spec.steering_deg)


@pytest.mark.parametrize('text, field', [
    ('speeds: [10, 5]\nsteering_deg: [0]\n', 'speeds'),
    ('speeds: [0, 5]\nsteering_deg: [0]\n', 'speeds'),
    ('speeds: [5]\nsteering_deg: [1, 1]\n', 'steering_deg'),
    ('speeds: [5]\nsteering_deg: [.nan]\n', 'steering_deg'),
    ('speeds: [5]\n', 'steering_deg'),
    ('speeds: 5\nsteering_deg: [0]\n', 'speeds'),
    ('speeds: [5]\nsteering_deg: [0]\nspeed_scale: 0\n', 'speed_scale'),
    ('speeds: [5]\nsteering_deg: [0]\nsteering_scale_deg: -1\n', 'steering_scale_deg'),
    ('speeds: [5]\nsteering_deg: [0]\nspeeds_typo: [1]\n', 'speeds_typo'),
    ('speeds: [5]\nsteering_deg: [0]\nattribution: optimal\n', 'attribution'),
])
def test_a_bad_grid_file_is_refused_naming_the_field(tmp_path, text, field):
    path = tmp_path / 'envelope.yaml'
    path.write_text(text)
    with pytest.raises(ConfigError, match=field):
        load_envelope_spec(path)


# ---------------------------------------------------------------------- the rule
def brute_force_pick(V, delta, certified, s_v, s_d, V_ref, d, V_meas):
    """The rule written out with loops and math.hypot (independent of Schedule)."""
    speed = V_ref if (math.isfinite(V_ref) and V_ref > 0) else V_meas
    best, best_d, best_c, best_cd = None, math.inf, None, math.inf
    for i in range(len(V)):
        dist = math.hypot((V[i] - speed) / s_v, (delta[i] - d) / s_d)
        if dist < best_d:
            best, best_d = i, dist
        if certified[i] and dist < best_cd:
            best_c, best_cd = i, dist
    return best_c, best


def test_the_rule_is_the_nearest_certified_point_and_says_when_it_substitutes():
    rng = np.random.default_rng(7)
    for _ in range(200):
        n = int(rng.integers(1, 30))
        V = rng.uniform(5, 30, n).round(1)
        delta = np.radians(rng.uniform(-8, 8, n).round(1))
        certified = rng.random(n) < 0.6
        certified[rng.integers(n)] = True
        s_v, s_d = float(rng.uniform(1, 6)), math.radians(float(rng.uniform(0.5, 2)))
        sched = Schedule(V, delta, certified, s_v, s_d)
        V_ref = float(rng.choice([rng.uniform(5, 30), math.nan, -1.0, 0.0]))
        V_meas, d = float(rng.uniform(5, 30)), math.radians(float(rng.uniform(-9, 9)))
        index, wanted = brute_force_pick(V, delta, certified, s_v, s_d, V_ref, d, V_meas)
        pick = sched.pick(V_ref, d, V_meas)
        assert (pick.index, pick.wanted) == (index, wanted)
        assert certified[pick.index]
        assert pick.substituted == (not certified[wanted])


def brute_force_substitute(V, delta, certified, steady, u_ss, margin, s_v, s_d, speed, d):
    """The rule with the points' steady states, with loops: a wanted point without one is
    replaced by the nearest certified point of its speed steered to its side, if any; a
    substitute regulates to the wanted point's steady state when it has one within the
    torque margin. Returns (index, wanted, target)."""
    dist = [math.hypot((V[i] - speed) / s_v, (delta[i] - d) / s_d) for i in range(len(V))]
    wanted = min(range(len(V)), key=lambda i: (dist[i], i))
    pool = [i for i in range(len(V)) if certified[i]]
    if not certified[wanted] and not steady[wanted]:
        row = [i for i in pool if V[i] == V[wanted]
               and (delta[i] > 0) == (delta[wanted] > 0) and (delta[i] < 0) == (delta[wanted] < 0)]
        pool = row or pool
    index = min(pool, key=lambda i: (dist[i], i))
    target = index
    if index != wanted and steady[wanted] and all(
            abs(u_ss[wanted][j] - u_ss[index][j]) <= margin for j in range(4)):
        target = wanted
    return index, wanted, target


def test_beyond_the_tyres_limit_the_substitute_is_the_nearest_certified_point_of_that_speed():
    rng = np.random.default_rng(11)
    for _ in range(300):
        n = int(rng.integers(2, 30))
        V = rng.choice([10.0, 15.0, 20.0, 25.0], n)
        delta = np.radians(rng.choice([-4.0, -2.0, -1.0, 0.0, 1.0, 2.0, 4.0], n))
        certified = rng.random(n) < 0.5
        certified[rng.integers(n)] = True
        steady = certified | (rng.random(n) < 0.3)
        # torques on a 10 N m grid: some differences sit exactly at the margin
        u_ss = np.where(steady[:, None], 10.0 * rng.integers(0, 7, (n, 4)), np.nan)
        s_v, s_d = float(rng.uniform(1, 6)), math.radians(float(rng.uniform(0.5, 2)))
        sched = Schedule(V, delta, certified, s_v, s_d, u_ss=u_ss, torque_margin=30.0)
        speed, d = float(rng.uniform(8, 27)), math.radians(float(rng.uniform(-5, 5)))
        pick = sched.pick(speed, d)
        assert (pick.index, pick.wanted, pick.target) == brute_force_substitute(
            V, delta, certified, steady, u_ss, 30.0, s_v, s_d, speed, d)


def test_the_sine_with_dwell_beyond_the_limit_regulates_to_the_limit_corner_of_its_speed():
    # the shipped grid's neighbourhood of 80 km/h, 4.1 deg right: 20 m/s has no steady state
    # at 4 deg; its limit corner (20, 2) substitutes, not the tighter corner at 15 m/s
    V = [15.0, 15.0, 20.0, 20.0]
    delta = np.radians([-4.0, -2.0, -4.0, -2.0])
    u_ss = [[25.0] * 4, [5.6] * 4, [math.nan] * 4, [19.0] * 4]
    sched = Schedule(V, delta, [True, True, False, True], 5.0, math.radians(1.0), u_ss=u_ss,
                     torque_margin=30.0)
    pick = sched.pick(22.22, math.radians(-4.1))
    assert (pick.wanted, pick.index, pick.target) == (2, 3, 3)
    # without the steady states the rule cannot tell: the nearest certified point anywhere
    blind = Schedule(V, delta, [True, True, False, True], 5.0, math.radians(1.0))
    assert blind.pick(22.22, math.radians(-4.1)).index == 0
    # a refused point with a steady state but no stored model (its worker failed) is no
    # point beyond the limit: the nearest certified point anywhere
    told = Schedule(V, delta, [True, True, False, True], 5.0, math.radians(1.0), u_ss=u_ss,
                    steady=[True, True, True, True])
    assert told.pick(22.22, math.radians(-4.1)).index == 0
    with pytest.raises(ModelError, match='steady'):
        Schedule(V, delta, [True] * 4, 5.0, 0.1, steady=[True])


def test_a_schedule_from_an_envelope_takes_the_steady_states_from_the_statuses():
    from dnc_mpc_ros.vehicle_control.controller import LinearModelData
    from dnc_mpc_ros.vehicle_control.envelope import REFUSED

    def lm(u):
        return LinearModelData(A_d=np.eye(7), B_d=np.zeros((7, 4)), x_ss=np.zeros(7),
                               u_ss=np.full(4, u), Ts=0.1)
    pts = [EnvelopePoint(V=20.0, delta=math.radians(a), status=st, lm=m)
           for a, st, m in ((0.0, REFUSED, lm(0.0)), (2.0, CERTIFIED, lm(19.0)),
                            (4.0, REFUSED, None), (6.0, NO_STEADY_STATE, None))]
    env = Envelope(spec=EnvelopeSpec(speeds=(20.0,), steering_deg=(0.0, 2.0, 4.0, 6.0)),
                   points=pts, config={}, vehicle={})
    sched = Schedule.of(env)
    # the refused 4 deg point lost its model (its worker failed) but has a steady state
    assert sched.steady.tolist() == [True, True, True, False]
    assert sched.u_ss[0].tolist() == [0.0] * 4 and sched.u_ss[1].tolist() == [19.0] * 4
    assert sched.torque_margin == env.spec.torque_margin == 30.0
    # straight ahead: the 2 deg design about the refused straight point's steady state
    pick = sched.pick(20.0, 0.0)
    assert (pick.index, pick.wanted, pick.target) == (1, 0, 0)


def test_without_a_torque_margin_a_substitute_keeps_its_own_steady_state():
    sched = Schedule([20.0, 20.0], [0.0, math.radians(1)], [False, True], 5.0,
                     math.radians(1), u_ss=[[0.0] * 4, [0.5] * 4])
    pick = sched.pick(20.0, 0.0)
    assert (pick.index, pick.wanted, pick.target) == (1, 0, 1)


def test_equal_distances_go_to_the_lower_index_on_every_copy_of_the_rule():
    # (10, 0) is exactly between (5, 0) and (15, 0)
    args = ([5.0, 15.0, 10.0], [0.0, 0.0, math.radians(4)], [True, True, True], 5.0,
            math.radians(1.0))
    picks = {Schedule(*args).pick(10.0, 0.0).index for _ in range(4)}
    assert picks == {0}


def test_the_speed_request_schedules_and_the_measured_speed_only_without_one():
    sched = Schedule([10.0, 20.0], [0.0, 0.0], [True, True], 5.0, math.radians(1))
    assert sched.pick(20.0, 0.0, V_measured=10.0).index == 1
    assert sched.pick(math.nan, 0.0, V_measured=10.0).index == 0
    assert sched.pick(0.0, 0.0, V_measured=19.0).index == 1


@pytest.mark.parametrize('V_ref, delta, V_meas, field', [
    (math.nan, 0.0, math.nan, 'V'), (-1.0, 0.0, 0.0, 'V'), (10.0, math.nan, 10.0, 'delta'),
    (10.0, math.inf, 10.0, 'delta')])
def test_the_rule_refuses_inputs_it_cannot_place(V_ref, delta, V_meas, field):
    sched = Schedule([10.0], [0.0], [True], 5.0, 0.1)
    with pytest.raises(ModelError, match=field):
        sched.pick(V_ref, delta, V_meas)


def test_a_small_positive_speed_request_schedules():
    sched = Schedule([0.5, 20.0], [0.0, 0.0], [True, True], 5.0, math.radians(1))
    assert sched.pick(0.5, 0.0, V_measured=19.0).index == 0
    assert sched.pick(math.nan, 0.0, V_measured=0.5).index == 0


@pytest.mark.parametrize('kwargs, text', [
    ({'V': [[10.0]], 'delta': [[0.0]], 'certified': [[True]]},
     'schedule: V, delta and certified need one entry per point'),
    ({'delta': [0.0, 0.0]}, 'schedule: V, delta and certified need one entry per point'),
    ({'certified': [False]}, 'schedule: no certified point in the envelope'),
    ({'speed_scale': 0.0}, 'speed_scale: must be positive, got 0.0'),
    ({'speed_scale': math.inf}, 'speed_scale: must be positive, got inf'),
    ({'steering_scale': 0.0}, 'steering_scale: must be positive, got 0.0'),
    ({'steering_scale': math.nan}, 'steering_scale: must be positive, got nan'),
    ({'torque_margin': -1.0}, 'torque_margin: must be >= 0, got -1.0'),
    ({'torque_margin': math.inf}, 'torque_margin: must be >= 0, got inf'),
    ({'steady': [True, False]}, 'schedule: steady needs one entry per point'),
])
def test_a_schedule_refuses_bad_arguments_naming_them(kwargs, text):
    args = {'V': [10.0], 'delta': [0.0], 'certified': [True], 'speed_scale': 5.0,
            'steering_scale': 0.1, **kwargs}
    with pytest.raises(ModelError) as exc:
        Schedule(**args)
    assert str(exc.value) == text
    assert exc.value.field == text.split(':')[0]


@pytest.mark.parametrize('V_ref, delta, V_meas, text', [
    (math.nan, 0.0, math.nan,
     'schedule: V: needs a positive speed request or measured speed, got nan and nan'),
    (-1.0, 0.0, 0.0,
     'schedule: V: needs a positive speed request or measured speed, got -1.0 and 0.0'),
    (10.0, math.inf, 10.0, 'schedule: delta: must be finite, got inf'),
])
def test_the_rule_names_what_it_cannot_place(V_ref, delta, V_meas, text):
    with pytest.raises(ModelError) as exc:
        Schedule([10.0], [0.0], [True], 5.0, 0.1).pick(V_ref, delta, V_meas)
    assert str(exc.value) == text
    assert exc.value.field == text.rsplit(':', 1)[0]


def test_carry_names_the_plan_of_another_width():
    with pytest.raises(ModelError) as exc:
        carry_plan(np.zeros((8, 3)), np.zeros(4), -np.ones(4), np.ones(4))
    assert str(exc.value) == 'carry_plan: U_abs: expected shape (N, 4), got (8, 3)'
    assert exc.value.field == 'carry_plan: U_abs'


def test_a_schedule_without_a_certified_point_is_refused():
    with pytest.raises(ModelError, match='no certified point'):
        Schedule([10.0, 20.0], [0.0, 0.0], [False, False], 5.0, 0.1)


# ---------------------------------------------------------------------- the carry
def test_a_carried_plan_is_the_absolute_torques_in_the_new_coordinates_within_the_new_box():
    rng = np.random.default_rng(3)
    U_abs = rng.uniform(-420, 420, (8, 4))
    U_abs[0], U_abs[1] = 450.0, -450.0           # beyond both limits on every wheel
    u_ss_new = rng.uniform(-300, 300, 4)
    limit = 400.0
    got = carry_plan(U_abs, u_ss_new, -limit - u_ss_new, limit - u_ss_new)
    for k in range(8):
        for j in range(4):
            want = min(max(U_abs[k, j], -limit), limit) - u_ss_new[j]
            assert got[k, j] == pytest.approx(want, abs=1e-9)
    # in absolute torques the carried plan is the old one clipped to the limits
    assert np.all(np.abs(got + u_ss_new) <= limit + 1e-9)


def test_carry_refuses_a_plan_of_another_width():
    with pytest.raises(ModelError, match='U_abs'):
        carry_plan(np.zeros((8, 3)), np.zeros(4), -np.ones(4), np.ones(4))


# ---------------------------------------------------------------------- a stored envelope
@pytest.fixture(scope='module')
def stored(ctrl, tmp_path_factory):
    """A one-point envelope around the suite's controller (its design in the session's
    store), plus a refused neighbour, written like dnc-mpc design --envelope writes it."""
    from vehicle_sim.parameters import load_vehicle_parameters

    from dnc_mpc_ros.vehicle_control.envelope import vehicle_record
    lm = ctrl.lm
    store = tmp_path_factory.mktemp('envelope_store')
    shutil.copy(ctrl.design_path, store / ctrl.design_path.name)
    V, delta = float(lm.x_ss[0]), math.radians(10.0)
    spec = EnvelopeSpec(speeds=(V,), steering_deg=(10.0, 12.0), torque_margin=0.0,
                        sample_time=lm.Ts)
    points = [EnvelopePoint(V=V, delta=delta, status=CERTIFIED, lm=lm,
                            method=ctrl.design.terminal.method,
                            design_file=ctrl.design_path.name),
              EnvelopePoint(V=V, delta=math.radians(12.0), status=NO_STEADY_STATE,
                            reason='none here')]
    env = Envelope(spec=spec, points=points, config=config_record(ctrl.config),
                   vehicle=vehicle_record(load_vehicle_parameters()))
    path = store / 'envelope_test.json'
    store_envelope(env, path)
    return path, ctrl


def test_a_stored_envelope_loads_its_certified_points_re_certified(stored):
    path, ctrl = stored
    env = load_envelope(path, ctrl.config, ctrl.lm.Ts)
    assert env.certified == [0]
    assert set(env.controllers) == {0}
    assert np.array_equal(env.controllers[0].lm.B_d, ctrl.lm.B_d)
    assert 're-certified' in env.controllers[0].design.terminal.method
    assert env.points[1].status == NO_STEADY_STATE and env.points[1].reason == 'none here'


def _tampered(path, tmp_path, edit):
    data = json.loads(path.read_text())
    edit(data)
    out = tmp_path / path.name
    for f in path.parent.iterdir():
        if f != path:
            shutil.copy(f, tmp_path / f.name)
    out.write_text(json.dumps(data))
    return out


def _flip_b(data):
    B = np.asarray(data['points'][0]['lm']['B_d'])
    data['points'][0]['lm']['B_d'] = (-B).tolist()


@pytest.mark.parametrize('edit, match', [
    (_flip_b, 'no stored design that re-certifies'),
    (lambda d: d['points'][0].update(design_file='design_other.json'), 'the manifest names'),
    (lambda d: d['config'].update(horizon=9), 'horizon'),
    (lambda d: d['vehicle'].update(mass=d['vehicle']['mass'] + 1.0), 'mass'),
    (lambda d: d['spec'].update(sample_time=0.05), 'Ts'),
    (lambda d: d['spec'].update(attribution='best'), 'attribution'),
    (lambda d: d['spec'].pop('attribution'), 'attribution'),
    (lambda d: d['points'][0].update(V=12.0), 'not the grid'),
    (lambda d: d['points'][0].update(status='sure'), 'status'),
    (lambda d: d['points'][0].pop('lm'), 'without its linear model'),
    (lambda d: d.update(format=0), 'format'),
])
def test_a_tampered_or_mismatched_envelope_is_refused_with_the_reason(stored, tmp_path, edit,
                                                                       match):
    from vehicle_sim.parameters import load_vehicle_parameters

    from dnc_mpc_ros.vehicle_control.envelope import vehicle_record
    path, ctrl = stored
    bad = _tampered(path, tmp_path, edit)
    with pytest.raises(EnvelopeError, match=match):
        load_envelope(bad, ctrl.config, ctrl.lm.Ts,
                      vehicle=vehicle_record(load_vehicle_parameters()))


def test_an_envelope_whose_stored_design_was_altered_is_refused(stored, tmp_path):
    path, ctrl = stored
    bad = _tampered(path, tmp_path, lambda d: None)
    design = tmp_path / ctrl.design_path.name
    data = json.loads(design.read_text())
    data['P'][0] = (np.asarray(data['P'][0]) * 1e-3).tolist()   # no longer a certificate
    design.write_text(json.dumps(data))
    with pytest.raises(EnvelopeError, match='no stored design that re-certifies'):
        load_envelope(bad, ctrl.config, ctrl.lm.Ts)


def test_the_envelope_attribution_is_stored_keyed_and_the_node_parameter_is_not(stored,
                                                                               tmp_path):
    import dataclasses

    from dnc_mpc_ros.vehicle_control.envelope import envelope_path
    path, ctrl = stored
    bad = _tampered(path, tmp_path, lambda d: d['spec'].update(attribution='kalman'))
    assert load_envelope(bad, ctrl.config, ctrl.lm.Ts).spec.attribution == 'kalman'
    # the node's own attribution is the one-point design's: it neither refuses the
    # envelope nor changes its key
    kalman = dataclasses.replace(ctrl.config, attribution='kalman')
    assert load_envelope(path, kalman, ctrl.lm.Ts).spec.attribution == 'equal'
    spec = EnvelopeSpec(speeds=(10.0,), steering_deg=(1.0,))
    assert envelope_path(spec, ctrl.config, {}) == envelope_path(spec, kalman, {})
    other = dataclasses.replace(spec, attribution='kalman')
    assert envelope_path(spec, ctrl.config, {}) != envelope_path(other, ctrl.config, {})
    with pytest.raises(EnvelopeError, match='attribution'):
        load_envelope(bad, ctrl.config, ctrl.lm.Ts, spec=dataclasses.replace(
            load_envelope(path, ctrl.config, ctrl.lm.Ts).spec))


def test_loading_for_another_controller_configuration_names_the_field(stored):
    import dataclasses
    path, ctrl = stored
    with pytest.raises(EnvelopeError, match='input_weight'):
        load_envelope(path, dataclasses.replace(ctrl.config, input_weight=2e-4), ctrl.lm.Ts)
    with pytest.raises(EnvelopeError, match='no such file'):
        load_envelope(path.with_name('missing.json'), ctrl.config, ctrl.lm.Ts)

