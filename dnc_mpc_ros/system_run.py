"""``dnc-mpc run``: the closed loop over ROS 2, launch-free, one OS process per node.

For each strategy: ``vehicle_sim`` (lock-step by default), four ``wheel_controller``
processes (or one ``centralized_controller``) and ``bag_recorder`` are started as child
processes with the caller's ``ROS_DOMAIN_ID`` and ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``.
The run ends when the simulator finishes its scenario; the others get SIGINT, the bag is
closed and read back, and the metrics are computed from it.
"""
from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .interface import CENTRALIZED_NODE, WHEELS, wheel_node_name

#: name -> (mode, iterations)
DEFAULT_STRATEGIES: dict[str, tuple[str, int]] = {
    'centralized': ('centralized', 0), 'dnc': ('dnc', 0), 'dnc_iter1': ('dnc_iter', 1),
    'dnc_iter5': ('dnc_iter', 5), 'coop5': ('coop', 5)}


def ros_env() -> dict[str, str]:
    """The environment for child processes: loopback-only discovery, one domain id."""
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randint(1, 101)))
    env.setdefault('PYTHONUNBUFFERED', '1')
    env.setdefault('OPENBLAS_NUM_THREADS', '1')   # see dnc_mpc_ros/__init__.py
    return env


@dataclass
class RunSpec:
    name: str
    mode: str
    iterations: int
    scenario: str = 'cornering'
    realtime: bool = False
    out_dir: Path = Path('runs')
    tolerate_timeouts: bool = False
    hog: bool = False             # a busy-loop process beside the run (a CPU hog)
    sample_time: float = 0.1      # Ts of the simulator, s
    netns: bool = False           # each node in its own network namespace (netns.NetnsLab)


def _ros_args(params: dict) -> list[str]:
    args = ['--ros-args']
    for k, v in params.items():
        if isinstance(v, bool):
            v = 'true' if v else 'false'
        args += ['-p', f'{k}:={v}']
    return args


def commands(spec: RunSpec, bag_dir: Path) -> dict[str, list[str]]:
    """The child-process command lines of one run (python -m, so no install step needed)."""
    py = sys.executable
    timing = 'realtime' if spec.realtime else 'lockstep'
    # the recorder subscribes /clock (which the simulator waits for) only once it has matched
    # the command publishers: the bag holds every command from sample 0 on
    cmds = {'bag_recorder': [py, '-m', 'dnc_mpc_ros.nodes.bag_recorder',
                             *_ros_args({'output': str(bag_dir), 'wait_for_commands': True})]}
    if spec.mode == 'centralized':
        controllers = [CENTRALIZED_NODE]
        cmds['centralized_controller'] = [py, '-m', 'dnc_mpc_ros.nodes.centralized_controller',
                                          *_ros_args({'timing': timing,
                                                      'use_sim_time': True})]
    else:
        controllers = [wheel_node_name(w) for w in WHEELS]
        params = {'mode': spec.mode, 'timing': timing, 'use_sim_time': True}
        if spec.mode in ('dnc_iter', 'coop'):
            params['iterations'] = spec.iterations   # the node refuses < 1
        for w in WHEELS:
            cmds[f'wheel_{w}'] = [py, '-m', 'dnc_mpc_ros.nodes.wheel_controller',
                                  *_ros_args({'wheel': w, **params})]
    cmds['vehicle_sim'] = [py, '-m', 'vehicle_sim.node',
                           *_ros_args({'scenario': spec.scenario, 'mode': timing,
                                       'sample_time': float(spec.sample_time),
                                       'controllers': '[' + ','.join(controllers) + ']',
                                       # the bag must hold every sample from sample 0 on,
                                       # and the simulator never runs far ahead of it
                                       'wait_for_subscribers': 'bag_recorder',
                                       'paced_by': 'bag_recorder',
                                       'tolerate_timeouts': spec.tolerate_timeouts})]
    return cmds


def expected_samples(spec: RunSpec) -> int:
    """Samples 0 .. n of a complete run of ``spec``'s scenario (n = duration / Ts)."""
    from vehicle_sim.scenario import load_scenario
    return int(round(load_scenario(spec.scenario).duration / spec.sample_time)) + 1


def first_disturbance(scenario_name: str) -> float:
    """Time of the scenario's first disturbance (its duration when it has none), s."""
    from vehicle_sim.scenario import load_scenario
    sc = load_scenario(scenario_name)
    return min([p.start for p in sc.yaw_moment_pulses] + [f.time for f in sc.friction_steps]
               + [sc.duration])


#: called every poll of :func:`run_one` with the running child processes (name -> Popen)
Monitor = Callable[[dict[str, subprocess.Popen]], None]


def run_one(spec: RunSpec, timeout: float = 600.0, monitor: Monitor | None = None) -> dict:
    """Start the processes, wait for the simulator to finish, stop the rest, read the bag.

    ``monitor`` (e.g. a memory sampler) is called about every 0.2 s while the simulator
    runs; an exception from it ends the run like any other (every child is stopped).
    """
    run_dir = spec.out_dir / spec.name
    bag_dir = run_dir / 'bag'
    run_dir.mkdir(parents=True, exist_ok=True)
    if bag_dir.exists():
        import shutil
        shutil.rmtree(bag_dir)
    env = ros_env()
    procs: dict[str, subprocess.Popen] = {}
    logs = {}
    cmds = commands(spec, bag_dir)
    lab = None
    if spec.netns:
        from .netns import NetnsLab
        lab = NetnsLab(list(cmds)).__enter__()   # NetnsUnavailable: nothing started yet
        env = lab.env(env)
    bridge_bytes = None
    try:
        if spec.hog:
            procs['cpu_hog'] = subprocess.Popen([sys.executable, '-c', 'while True: pass'],
                                                start_new_session=True)
        for name, cmd in cmds.items():
            logs[name] = open(run_dir / f'{name}.log', 'w', encoding='utf-8')
            procs[name] = subprocess.Popen(lab.wrap(name, cmd) if lab else cmd, env=env,
                                           stdout=logs[name], stderr=subprocess.STDOUT,
                                           start_new_session=True)
        sim = procs['vehicle_sim']
        t0 = time.monotonic()
        while sim.poll() is None:
            if monitor is not None:
                monitor(procs)
            dead = [n for n, p in procs.items() if p.poll() is not None and n != 'vehicle_sim']
            if dead:
                raise RuntimeError(f'{spec.name}: {dead} exited early; see {run_dir}/*.log')
            if time.monotonic() - t0 > timeout:
                raise TimeoutError(f'{spec.name}: the simulator did not finish in {timeout} s')
            time.sleep(0.2)
        wall = time.monotonic() - t0
        if sim.returncode != 0:
            raise RuntimeError(f'{spec.name}: vehicle_sim exited with {sim.returncode}; see '
                               f'{run_dir}/vehicle_sim.log')
    finally:
        _stop_all(procs)
        for fh in logs.values():
            fh.close()
        if lab is not None:
            bridge_bytes = lab.bridge_bytes()
            lab.remove()
    procs.pop('cpu_hog', None)
    recorder = procs['bag_recorder']
    if recorder.returncode != 0:
        from .nodes.bag_recorder import EXIT_INCOMPLETE
        why = ('the bag misses messages its publishers reported'
               if recorder.returncode == EXIT_INCOMPLETE else
               f'bag_recorder exited with {recorder.returncode}')
        raise RuntimeError(f'{spec.name}: {why}; see {run_dir}/bag_recorder.log')
    gaps = delivery_gaps(bag_dir)
    if gaps:
        raise RuntimeError(f'{spec.name}: incomplete bag: ' + '; '.join(g.line() for g in gaps))
    metrics = bag_metrics(bag_dir, settle_window=first_disturbance(spec.scenario))
    expected = expected_samples(spec)
    if metrics['samples'] < expected:
        # what no publisher's own count can show: a recorder that was frozen until the
        # simulator had gone never received its last status
        raise RuntimeError(f'{spec.name}: the bag holds {metrics["samples"]} of the '
                           f'{expected} samples of the run; see {run_dir}/bag_recorder.log')
    metrics.update(timing_metrics(metrics['diagnostics']))
    metrics.update({'name': spec.name, 'mode': spec.mode, 'iterations': spec.iterations,
                    'bag': str(bag_dir), 'wall_time_s': wall, 'netns_bridge_bytes': bridge_bytes,
                    'exit_codes': {n: p.returncode for n, p in procs.items()}})
    return metrics


def delivery_gaps(bag_dir: Path) -> list:
    """What the publishers reported publishing that the bag does not hold (delivery.py)."""
    from .delivery import check_messages
    from .recording import read_bag, summarize_bag
    return check_messages(read_bag(bag_dir), summarize_bag(bag_dir))


def timing_metrics(last_status: dict[str, dict[str, str]]) -> dict:
    """Late commands and deadline margins per wheel from the simulator's last status (it
    measures when each command arrived against the next tick), and each controller's own
    margin."""
    sim = last_status.get('vehicle_sim', {})
    late = {w: int(sim[f'timeouts.{w}']) for w in WHEELS if f'timeouts.{w}' in sim}
    margin = {w: {'median': float(sim[f'deadline_margin_median_ms.{w}']),
                  'min': float(sim[f'deadline_margin_min_ms.{w}'])}
              for w in WHEELS if f'deadline_margin_median_ms.{w}' in sim}
    latency = {w: {'median': float(sim[f'latency_median_ms.{w}']),
                   'p99': float(sim[f'latency_p99_ms.{w}'])}
               for w in WHEELS if f'latency_median_ms.{w}' in sim}
    nodes = {name: {'median': float(st['deadline_margin_median_ms']),
                    'min': float(st['deadline_margin_min_ms']),
                    'cut_samples': int(st.get('cut_samples', 0))}
             for name, st in last_status.items() if 'deadline_margin_median_ms' in st}
    return {'late_commands': late, 'margin_ms': margin, 'command_latency_ms': latency,
            'node_margin_ms': nodes}


def _stop_all(procs: dict[str, subprocess.Popen], grace: float = 10.0) -> None:
    """SIGINT every child still running (the recorder last), then kill what is left."""
    order = [n for n in procs if n != 'bag_recorder'] + (['bag_recorder'] if 'bag_recorder'
                                                         in procs else [])
    for name in order:
        p = procs[name]
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
            try:
                p.wait(timeout=grace)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def bag_metrics(bag_dir: Path, band: float = 0.02, settle_window: float | None = None) -> dict:
    """Closed-loop metrics from a recorded bag (everything from the bag alone).

    Settling times are those of the initial transient: within ``settle_window`` s (the time
    of the scenario's first disturbance; default: the whole run).
    """
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    # the value each state topic carries (interface: which field of which stamped type)
    field_of = {'vehicle/velocity': lambda m: m.twist.linear.x,
                'vehicle/sideslip': lambda m: m.vector.z,
                'vehicle/yaw_rate': lambda m: m.twist.angular.z}
    series: dict[str, list] = {t: [] for t in field_of}
    effort, speeds, stamps, x_ss, u_ss = [], [], [], None, None
    Ts = None
    last_status: dict[str, dict[str, str]] = {}
    msgs_between_nodes, bytes_between_nodes = 0, 0
    with Reader(bag_dir) as reader:
        # a run under a namespace (-r __ns:=/car1) records /car1/vehicle/...: strip it
        prefix = next((c.topic[:-len('vehicle/velocity')] for c in reader.connections
                       if c.topic.endswith('/vehicle/velocity')), '/')
        for conn, _t, raw in reader.messages():
            topic = conn.topic
            if topic not in ('/clock', '/diagnostics') and topic.startswith(prefix):
                topic = topic[len(prefix):]
            if topic.startswith('wheel/') and (topic.endswith('/plan')
                                               or topic.endswith('/torque_cmd')):
                if topic.endswith('/plan'):
                    msgs_between_nodes += 1
                    bytes_between_nodes += len(raw)
                continue
            if topic in series:
                series[topic].append(field_of[topic](ts.deserialize_cdr(raw, conn.msgtype)))
            elif topic == 'vehicle/wheel_states':
                m = ts.deserialize_cdr(raw, conn.msgtype)
                effort.append(list(m.effort))
                speeds.append(list(m.velocity))
                stamps.append(m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec)
            elif topic == 'vehicle/linear_model/x_ss':
                x_ss = np.asarray(ts.deserialize_cdr(raw, conn.msgtype).data)
            elif topic == 'vehicle/linear_model/u_ss':
                u_ss = np.asarray(ts.deserialize_cdr(raw, conn.msgtype).data)
            elif topic == 'vehicle/linear_model/sample_time':
                Ts = float(ts.deserialize_cdr(raw, conn.msgtype).data[0])
            elif topic == '/diagnostics':
                m = ts.deserialize_cdr(raw, conn.msgtype)
                for st in m.status:   # the last status of each device holds the run's totals
                    last_status[st.name] = {'message': st.message,
                                            **{kv.key: kv.value for kv in st.values}}
    n = min(len(v) for v in series.values())
    if n == 0:
        raise RuntimeError(f'{bag_dir}: no vehicle samples recorded')
    V = np.asarray(series['vehicle/velocity'][:n])
    beta = np.asarray(series['vehicle/sideslip'][:n])
    r = np.asarray(series['vehicle/yaw_rate'][:n])
    out = {'samples': n, 't': stamps[:n], 'V': V.tolist(), 'beta': beta.tolist(),
           'yaw_rate': r.tolist(), 'torques': effort[:n]}
    if Ts is None:
        raise RuntimeError(f'{bag_dir}: no vehicle/linear_model/sample_time recorded')
    if x_ss is not None:
        for key, sig, ref in (('V', V, x_ss[0]), ('beta', beta, x_ss[1]),
                              ('yaw_rate', r, x_ss[2])):
            k_end = n if settle_window is None else min(n, int(round(settle_window / Ts)))
            out[f'settling_{key}_s'] = settling_time(sig[:k_end], ref, band, Ts)
    tq = np.asarray(effort[:n]) if effort else np.zeros((0, 4))
    if x_ss is not None and u_ss is not None and len(speeds) >= n:
        from .vehicle.controller import load_controller_config, stage_cost
        cfg = load_controller_config()
        X = np.column_stack([V, beta, r, np.asarray(speeds[:n])])
        # effort of sample k+1 is the torque applied over sample k: stages k = 0 .. n-2 (the
        # last state has no recorded input), as the in-process loop sums them
        out['closed_loop_cost'] = float(sum(stage_cost(cfg, X[k] - x_ss, tq[k + 1] - u_ss)
                                            for k in range(n - 1)))
    out['peak_torque_Nm'] = float(np.max(np.abs(tq))) if tq.size else float('nan')
    if x_ss is not None and u_ss is not None:
        out['x_ss'], out['u_ss'] = x_ss.tolist(), u_ss.tolist()   # the references, for plots
    out['solve_time_ms'] = {
        name: {'median': float(st['solve_time_median_ms']), 'p99': float(st['solve_time_p99_ms'])}
        for name, st in last_status.items() if 'solve_time_median_ms' in st
        and st['solve_time_median_ms'] != 'nan'}
    out['diagnostics'] = last_status
    out['inter_node_msgs_per_sample'] = msgs_between_nodes / n
    out['inter_node_bytes_per_sample'] = bytes_between_nodes / n
    return out


def settling_time(sig: np.ndarray, ref: float, band: float, Ts: float) -> float | None:
    """First time after which ``|sig - ref| <= band * |ref|`` holds to the end of ``sig``
    (s); None when it is still outside the band at the end."""
    tol = band * abs(ref) if ref != 0 else band
    outside = np.flatnonzero(np.abs(np.asarray(sig) - ref) > tol)
    if outside.size == 0:
        return 0.0
    if outside[-1] == len(sig) - 1:
        return None
    return float((outside[-1] + 1) * Ts)
