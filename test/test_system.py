"""Multi-process system test: vehicle_sim, four wheel controllers and the recorder as separate
OS processes (launch-free), a lock-step run of the default scenario, read back from the bag.

In lock-step the ROS run and the in-process run (`dnc-mpc vehicle`) give the same torques.
"""
from __future__ import annotations

import numpy as np
import pytest

from dnc_mpc_ros.recording.bags import read_bag, summarize_bag
from dnc_mpc_ros.runner.inprocess import build
from dnc_mpc_ros.runner.run import RunSpec, run_one
from dnc_mpc_ros.vehicle_control.closed_loop import run_closed_loop

pytestmark = pytest.mark.ros   # ROS nodes or processes: make test, not make check


@pytest.fixture(scope='module')
def reference():
    """The in-process set-up (also warms the design cache the nodes then reuse)."""
    return build('cornering')


@pytest.mark.parametrize('mode, iterations', [('dnc', 0), ('dnc_iter', 2)])
def test_lockstep_run_matches_in_process_and_bag_reads_back(tmp_path, reference, mode,
                                                            iterations):
    ctrl, plant, scenario, p_of_t = reference
    res = run_one(RunSpec(name=f'{mode}{iterations}', mode=mode, iterations=iterations,
                          out_dir=tmp_path), timeout=300)
    assert all(code == 0 for code in res['exit_codes'].values()), res['exit_codes']
    n = int(round(scenario.duration / ctrl.lm.Ts))
    assert res['samples'] == n + 1                      # x(0) .. x(N), every one recorded

    # the bag: topics, types, counts, monotone sim-time stamps
    summary = summarize_bag(res['bag'])
    expect = {'/vehicle/velocity': 'geometry_msgs/msg/TwistStamped',
              '/vehicle/sideslip': 'geometry_msgs/msg/Vector3Stamped',
              '/vehicle/wheel_states': 'sensor_msgs/msg/JointState',
              '/wheel/front_left/torque_cmd': 'geometry_msgs/msg/WrenchStamped',
              '/vehicle/linear_model/a_d': 'std_msgs/msg/Float64MultiArray',
              '/vehicle/steering': 'sensor_msgs/msg/JointState',
              '/driver/speed_request': 'geometry_msgs/msg/TwistStamped',
              '/clock': 'rosgraph_msgs/msg/Clock',
              '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray'}
    for topic, typ in expect.items():
        assert summary[topic]['type'] == typ, topic
        assert summary[topic]['monotone'], topic
    for topic in ('/vehicle/velocity', '/vehicle/sideslip', '/vehicle/yaw_rate',
                  '/vehicle/wheel_states', '/vehicle/steering', '/driver/speed_request',
                  '/clock'):
        assert summary[topic]['count'] == n + 1, topic
    assert summary['/vehicle/linear_model/a_d']['count'] == 1
    assert summary['/wheel/rear_right/torque_cmd']['count'] == n + 1
    plans = summary['/wheel/front_left/plan']['count']
    assert plans == (n + 1) * iterations       # rounds 0 .. p-1; the last is not sent

    # the same torques as the in-process closed loop, to 1e-9
    ref = run_closed_loop(ctrl, plant, scenario, p_of_t, mode, iterations)
    applied = [m.msg.effort for m in read_bag(res['bag'])
               if m.topic == '/vehicle/wheel_states']
    ros_u = np.asarray(applied[1:])        # effort of sample k+1 = torque applied over k
    np.testing.assert_allclose(ros_u, np.asarray(ref.u), rtol=0, atol=1e-9)
    # the recorder stamps a sample's data with that sample's /clock tick: the bag time of a
    # state message (the simulator publishes the tick, then the states) is its header stamp.
    # Served before its tick, it got the previous one: 20 to 55 % of them did while /clock
    # was served last. DDS orders per topic only, so one in transit behind its tick may
    # still come first (a command, from another process, often does: not checked here).
    from dnc_mpc_ros.ros_common.messages import stamp_to_ns
    stamped = [m for m in read_bag(res['bag']) if m.topic in (
        '/vehicle/velocity', '/vehicle/sideslip', '/vehicle/yaw_rate', '/vehicle/wheel_states')]
    off = [(m.topic, m.stamp_ns) for m in stamped if m.stamp_ns != stamp_to_ns(m.msg.header.stamp)]
    assert len(off) <= len(stamped) // 50, (f'{len(off)} of {len(stamped)} stamped off their '
                                            f'tick, first {off[:3]}')
    assert res['closed_loop_cost'] == pytest.approx(ref.cost, rel=1e-9)

    # converged back to the cornering point (V within 0.2 m/s, yaw rate within 1 deg/s)
    assert abs(res['V'][-1] - ctrl.lm.x_ss[0]) < 0.2
    assert abs(res['yaw_rate'][-1] - ctrl.lm.x_ss[2]) < np.radians(1.0)
    assert res['peak_torque_Nm'] <= 400.0 + 1e-9

    if mode == 'dnc':   # the same bag recorded under a namespace gives the same metrics
        from dnc_mpc_ros.recording.analysis import bag_metrics
        ns_bag = _copy_under_namespace(res['bag'], tmp_path / 'car1_bag', '/car1')
        ns = bag_metrics(ns_bag, ctrl.stage_cost)
        assert ns['samples'] == res['samples']
        assert ns['closed_loop_cost'] == pytest.approx(res['closed_loop_cost'], rel=1e-12)


def test_a_driven_run_records_the_drivers_inputs_and_the_baseline_splits_equally(tmp_path):
    """The step steer with the baseline without torque vectoring: the bag holds delta(t_k)
    and V_ref(t_k) of the profile (ISO 7401's step to the 4 m/s^2 angle, from the steady-state
    solver), the four torques equal and within the limit, every process exits 0."""
    from vehicle_sim.driven_steady_state import steer_for_lateral_acceleration
    from vehicle_sim.model import TwoTrackModel

    res = run_one(RunSpec(name='equal_torque', mode='equal_torque', iterations=0,
                          scenario='step_steer', out_dir=tmp_path), timeout=300)
    assert all(code == 0 for code in res['exit_codes'].values()), res['exit_codes']
    angle = steer_for_lateral_acceleration(TwoTrackModel(), 22.2222, 4.0).delta
    msgs = read_bag(res['bag'])
    steer = [(m.msg.header.stamp.sec + m.msg.header.stamp.nanosec * 1e-9, m.msg.position[0])
             for m in msgs if m.topic == '/vehicle/steering']
    assert len(steer) == 61
    for t, delta in steer:   # 0 before 1.0 s, a 0.1 s linear rise, then the angle
        want = 0.0 if t <= 1.0 else angle * min(1.0, (t - 1.0) / 0.1)
        assert delta == pytest.approx(want, abs=1e-12), t
    assert {m.msg.twist.linear.x for m in msgs if m.topic == '/driver/speed_request'} == {
        22.2222}
    efforts = np.array([m.msg.effort for m in msgs if m.topic == '/vehicle/wheel_states'])
    assert np.all(np.ptp(efforts, axis=1) == 0.0) and np.abs(efforts).max() <= 400.0
    # the car turns: yaw rate about a_y / V in the steady state after the step
    assert res['yaw_rate'][-1] == pytest.approx(4.0 / 22.2222, rel=0.05)


def _copy_under_namespace(src, dst, ns: str):
    """A copy of a bag with every relative topic put under ``ns`` (as ``-r __ns:=`` does)."""
    from rosbags.rosbag2 import Reader

    from dnc_mpc_ros.recording.bags import BagWriter
    with Reader(src) as reader:
        rename = {c.topic: c.topic if c.topic in ('/clock', '/diagnostics') else ns + c.topic
                  for c in reader.connections}
        with BagWriter(dst, {rename[c.topic]: c.msgtype for c in reader.connections}) as bag:
            for conn, stamp, raw in reader.messages():
                bag.write(rename[conn.topic], stamp, raw)
    return dst


def test_settling_time_definition():
    from dnc_mpc_ros.recording.analysis import settling_time
    sig = np.array([0.0, 0.5, 0.9, 0.99, 1.0, 1.0])
    assert settling_time(sig, 1.0, 0.02, 0.1) == pytest.approx(0.3)
    assert settling_time(np.ones(4), 1.0, 0.02, 0.1) == 0.0
    assert settling_time(np.array([1.0, 1.0, 0.5]), 1.0, 0.02, 0.1) is None


def test_run_report_table_and_figure(tmp_path, capsys):
    from dnc_mpc_ros.cli import run as run_cli
    t = [0.1 * k for k in range(5)]
    fake = {'name': 'dnc', 'mode': 'dnc', 't': t, 'V': [10, 10.5, 10.9, 11, 11],
            'beta': [0.02, 0.015, 0.0125, 0.0125, 0.0125], 'yaw_rate': [0.7, 0.75, 0.77, 0.776,
                                                                          0.776],
            'closed_loop_cost': 2.0, 'settling_V_s': 0.3, 'settling_beta_s': None,
            'settling_yaw_rate_s': 0.2, 'peak_torque_Nm': 400.0,
            'solve_time_ms': {'wheel_controller/front_left': {'median': 0.05, 'p99': 0.2}},
            'inter_node_msgs_per_sample': 0.0, 'inter_node_bytes_per_sample': 0.0,
            'torques': [[-200.0, -230.0, 350.0, 400.0]] * 5, 'x_ss': [11.0, 0.0125, 0.776],
            'u_ss': [-210.0, -237.0, 346.0, 351.0],
            'node_margin_ms': {'wheel_controller/front_left': {'median': 99.0, 'min': 97.0}}}
    cen = dict(fake, name='centralized', mode='centralized', closed_loop_cost=1.6)
    run_cli.print_table([cen, fake])
    out = capsys.readouterr().out
    assert '+25.00%' in out and 'dnc' in out and ' - ' in out
    timing = run_cli.plot_results([cen, fake], tmp_path / 'fig.png')
    assert (tmp_path / 'fig.png').read_bytes()[:4] == b'\x89PNG'
    assert timing == tmp_path / 'timing.png' and timing.read_bytes()[:4] == b'\x89PNG'

    from dnc_mpc_ros.cli.figures import scenario_disturbances
    from vehicle_sim.scenario import load_scenario
    assert scenario_disturbances(load_scenario('cornering')) == [
        (2.0, 2.2, 'yaw moment 1500 N m'), (4.0, 4.5, 'friction x0.95')]


@pytest.mark.parametrize('mode', ['dnc_iter', 'coop'])
def test_run_refuses_fewer_than_one_iteration_in_an_iterative_mode(tmp_path, capsys, mode):
    from dnc_mpc_ros.cli.main import main
    assert main(['run', '--mode', mode, '--iterations', '0', '--out', str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert f'--iterations must be >= 1 for --mode {mode}, got 0' in err
    assert not any(tmp_path.iterdir())        # nothing was started or written


def _fake_result(name, mode, cost):
    t = [0.1 * k for k in range(5)]
    return {'name': name, 'mode': mode, 't': t, 'V': [10, 10.5, 10.9, 11, 11],
            'beta': [0.02, 0.015, 0.0125, 0.0125, 0.0125], 'samples': 5,
            'yaw_rate': [0.7, 0.75, 0.77, 0.776, 0.776], 'closed_loop_cost': cost,
            'settling_V_s': 0.3, 'settling_beta_s': None, 'settling_yaw_rate_s': 0.2,
            'peak_torque_Nm': 400.0, 'solve_time_ms': {}, 'inter_node_msgs_per_sample': 0.0,
            'inter_node_bytes_per_sample': 0.0}


def test_run_goes_on_when_one_strategy_fails_and_exits_1(tmp_path, capsys, monkeypatch):
    from dnc_mpc_ros.runner import run as system_run
    from dnc_mpc_ros.cli.main import main

    def fake_run_one(spec, timeout):
        if spec.name == 'dnc_iter1':
            raise RuntimeError("dnc_iter1: ['wheel_front_left'] exited early; see x/*.log")
        return _fake_result(spec.name, spec.mode, 1.0)
    monkeypatch.setattr(system_run, 'run_one', fake_run_one)
    out = tmp_path / 'out'
    assert main(['run', '--cold', '--no-progress', '--out', str(out)]) == 1
    text = capsys.readouterr().out
    assert "dnc_iter1    failed: dnc_iter1: ['wheel_front_left'] exited early" in text
    assert 'coop5' in text and (out / 'fig3_vehicle.png').is_file()
    import json
    rows = json.loads((out / 'summary.json').read_text())
    assert [r['name'] for r in rows] == ['centralized', 'dnc', 'dnc_iter1', 'dnc_iter5',
                                         'coop5', 'equal_torque'] and 'failed' in rows[2]


@pytest.mark.parametrize('case', ['scenario', 'yaml', 'nonempty', 'unwritable'])
def test_run_reports_bad_input_in_one_line_with_exit_code_2(tmp_path, capsys, case):
    from dnc_mpc_ros.cli.main import main
    out = tmp_path / 'out'
    argv = ['run', '--cold', '--no-progress', '--out', str(out)]
    if case == 'scenario':
        argv += ['--scenario', 'no_such_scenario']
        why = '--scenario no_such_scenario:'
    elif case == 'yaml':
        bad = tmp_path / 'bad.yaml'
        bad.write_text('name: x\nduration: [1, 2\n')
        argv += ['--scenario', str(bad)]
        why = f'--scenario {bad}:'
    elif case == 'nonempty':
        out.mkdir()
        (out / 'summary.json').write_text('{}')
        why = 'exists and is not empty'
    else:
        out.write_text('a file, not a directory')
        why = f'--out {out}'
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('dnc-mpc run: error: ') and why in err[0], err


def test_a_stalled_recorder_paces_the_simulator_and_the_bag_stays_complete(tmp_path, reference):
    """SIGSTOP of bag_recorder for 3 s in the middle of a lock-step run (SIGCONT after): the
    simulator waits for it (at most max_recorder_lag samples ahead) instead of running on, so
    the bag holds every sample and the delivery check finds no gap.

    The stop freezes the recorder's DDS threads too. When it lands while the recorder's
    shared-memory listener holds the lock of its port (Fast DDS), every message the others send
    it waits Fast DDS's interprocess lock timeout (1 s) first, which delays the commands of
    the sample in flight and the states of the next one (docs/reliability.md, "A frozen
    process"): those two samples may time out, and the simulator tolerates that here. A
    simulator that is not paced runs on past them, and its bag misses samples."""
    import signal
    import time

    from dnc_mpc_ros.recording.analysis import delivery_gaps
    from dnc_mpc_ros.recording.bags import read_bag
    from dnc_mpc_ros.runner.processes import Supervisor, ros_env
    from dnc_mpc_ros.runner.run import commands

    spec = RunSpec(name='stalled', mode='dnc', iterations=0, scenario='cornering_long',
                   out_dir=tmp_path)
    bag = tmp_path / 'bag'
    with Supervisor(tmp_path, ros_env()) as sup:   # every child stopped (and continued)
        cmds = commands(spec, bag)
        cmds['vehicle_sim'] += ['-p', 'tolerate_timeouts:=true']     # counted, checked below
        for name, cmd in cmds.items():
            sup.start(name, cmd)
        sim, recorder = sup['vehicle_sim'], sup['bag_recorder']
        sim.wait_for_log('starting: sample 0', 120.0)
        time.sleep(0.5)
        recorder.send(signal.SIGSTOP)
        time.sleep(3.0)
        stalled_sim_alive = sim.poll() is None
        recorder.send(signal.SIGCONT)
        sim.wait(timeout=180)
    assert stalled_sim_alive, 'the run was over before the stall ended: not a test of pacing'
    failed = {n: c for n, c in sup.exit_codes().items() if c != 0}
    assert not failed, '\n'.join(f'{n} exited {c}:\n{sup[n].log()[-2500:]}'
                                  for n, c in failed.items())
    assert delivery_gaps(bag) == []
    msgs = read_bag(bag)
    assert sum(m.topic == '/vehicle/wheel_states' for m in msgs) == 601
    assert sum(m.topic == '/wheel/front_left/torque_cmd' for m in msgs) == 601
    sim = [{kv.key: kv.value for kv in s.values} for m in msgs if m.topic == '/diagnostics'
           for s in m.msg.status if s.name == 'vehicle_sim'][-1]
    assert int(sim['recorder_waits']) >= 1 and int(sim['recorder_stalls']) == 0
    assert int(sim['recorder_lag_max']) <= 20
    timeouts = sum(int(sim[f'timeouts.{w}']) for w in ('front_left', 'front_right',
                                                        'rear_left', 'rear_right'))
    assert timeouts <= 2 * 4, f'{timeouts} commands timed out: more than the two samples ' \
                              'around the stop'


@pytest.mark.slow
@pytest.mark.parametrize('mode, iterations', [('dnc', 0), ('dnc_iter', 2)])
def test_a_scheduled_run_over_ros_is_the_in_process_one_through_its_switches(tmp_path, mode,
                                                                             iterations):
    """Scheduled over a small envelope (20 m/s; 0 deg refused, 1 and 2 deg certified) on a
    steering ramp from 0.8 to 2.2 deg: the nodes pair the driver's topics with the states,
    switch point on the same samples as the in-process cores, and command the same torques
    (lock-step is deterministic); their diagnostics count the switches, and no peer ever
    disagreed."""
    from vehicle_sim.scenario import load_scenario
    from vehicle_sim.simulator import SimulatorCore

    from dnc_mpc_ros.runner.driven import make_cores, run_driven
    from dnc_mpc_ros.runner.envelope_design import design_envelope
    from dnc_mpc_ros.vehicle_control.controller import load_controller_config
    from dnc_mpc_ros.vehicle_control.envelope import EnvelopeSpec
    cfg = load_controller_config()
    env = design_envelope(EnvelopeSpec(speeds=(20.0,), steering_deg=(0.0, 1.0, 2.0)), cfg,
                          workers=2)
    scenario = tmp_path / 'ramp.yaml'
    scenario.write_text('name: ramp\nduration: 4.0\nstart: driver\nspeed_request:\n'
                        '  constant: 20.0\nsteering:\n  points_deg: [[0.0, 0.8], [1.0, 0.8], '
                        '[3.0, 2.2], [4.0, 2.2]]\n')
    rec = run_driven(SimulatorCore(scenario=load_scenario(str(scenario)), Ts=0.1),
                     make_cores(mode, iterations, envelope=env, config=cfg), mode)
    assert rec.switches >= 1
    res = run_one(RunSpec(name=mode, mode=mode, iterations=iterations, scenario=str(scenario),
                          out_dir=tmp_path, envelope=env.path), timeout=300)
    assert all(code == 0 for code in res['exit_codes'].values()), res['exit_codes']
    applied = np.asarray(res['torques'])[1:]      # sample k+1's effort: sample k's command
    assert np.allclose(applied, np.asarray(rec.u)[:len(applied)], atol=1e-6)
    statuses = [s for name, s in res['diagnostics'].items() if name.startswith('wheel')]
    assert len(statuses) == 4
    for s in statuses:
        assert int(s['point_switches']) == rec.switches
        assert s['operating_point'] == env.points[rec.points[-1][0]].label()
        assert int(s.get('point_disagreements', 0)) == 0
