"""The scheduled controller beyond the tyres' limit, on an envelope designed in the suite
(15 and 20 m/s, -4 to 4 deg: the 20 m/s points at 4 deg have no steady state, straight
ahead is refused by assumption A1; designing it takes about a minute): the FMVSS 126 sine
with dwell at its largest amplitude passed by every D&C variant and the centralized
baseline, on the nonlinear plant (the simulator's core), with the envelope's attribution on
every node."""
import math

import pytest

from dnc_mpc_ros.runner.driven import driven_criteria, make_cores, run_driven
from dnc_mpc_ros.runner.envelope_design import design_envelope
from dnc_mpc_ros.vehicle_control.envelope import CERTIFIED, NO_STEADY_STATE, EnvelopeSpec

pytestmark = pytest.mark.slow

SPEC = EnvelopeSpec(speeds=(15.0, 20.0), steering_deg=(-4.0, -2.0, -1.0, 0.0, 1.0, 2.0, 4.0),
                    sample_time=0.1)


@pytest.fixture(scope='module')
def envelope(tmp_path_factory):
    from dnc_mpc_ros.vehicle_control.controller import load_controller_config
    cfg = load_controller_config()
    env = design_envelope(SPEC, cfg, cache_dir=tmp_path_factory.mktemp('store'), workers=2)
    return env, cfg


@pytest.fixture(scope='module')
def sine_6_5(tmp_path_factory):
    from vehicle_sim.scenario import load_scenario

    from dnc_mpc_ros.runner.family import family_members
    [(_, path)] = family_members('sine_dwell', [6.5], tmp_path_factory.mktemp('scenarios'))
    return load_scenario(str(path))


def _run(env, cfg, scenario, mode, iterations):
    from vehicle_sim.model import TwoTrackModel
    from vehicle_sim.simulator import SimulatorCore
    cores = make_cores(mode, iterations, envelope=env, config=cfg)
    rec = run_driven(SimulatorCore(scenario=scenario, Ts=SPEC.sample_time), cores, mode)
    return cores, rec, driven_criteria(rec, scenario, TwoTrackModel(), cfg)


def test_the_grid_has_points_beyond_the_limit_at_20_m_s(envelope):
    env, _ = envelope
    status = {(p.V, round(p.delta_deg)): p.status for p in env.points}
    assert status[(20.0, 4)] == status[(20.0, -4)] == NO_STEADY_STATE
    assert status[(15.0, 4)] == status[(20.0, 2)] == CERTIFIED


@pytest.mark.parametrize('mode, iterations', [('dnc', 0), ('dnc_iter', 1), ('dnc_iter', 5),
                                              ('coop', 5), ('centralized', 0)])
def test_the_sine_with_dwell_at_6_5_A_passes_fmvss_126_scheduled(envelope, sine_6_5, mode,
                                                                 iterations):
    env, cfg = envelope
    cores, rec, row = _run(env, cfg, sine_6_5, mode, iterations)
    for core in cores:      # every node attributes as the envelope says
        assert core.current.estimator.kind == env.spec.attribution == 'equal'
    verdict = row['fmvss']
    assert verdict['passed'], verdict
    # passed in size too: not by a yaw rate that runs the other way after the steer
    assert verdict['ratios_within_in_size'], verdict
    assert verdict['displacement_judged'] and verdict['displacement_pass'], verdict
    # beyond the limit at 20 m/s the limit corner of that speed commands, not 15 m/s's
    limit_corners = {i for i, p in enumerate(env.points) if p.V == 20.0
                     and abs(p.delta_deg) == 2.0}
    points_at_the_dwell = {rec.points[k][0] for k, d in enumerate(rec.delta)
                           if abs(math.degrees(d)) > 4.0}
    assert points_at_the_dwell and points_at_the_dwell <= limit_corners
    assert row['peak_torque_Nm'] <= cfg.torque_limit
