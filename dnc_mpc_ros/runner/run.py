"""``dnc-mpc run``: the closed loop over ROS 2, launch-free, one OS process per node.

For each strategy: ``vehicle_sim`` (lock-step by default), four ``wheel_controller``
processes (or one ``centralized_controller``) and ``bag_recorder`` are started as child
processes (:mod:`.processes`) with the caller's ``ROS_DOMAIN_ID`` and
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``. The run ends when the simulator finishes its
scenario; the others get SIGINT, the bag is closed and read back once, checked for lost
messages and scored (:mod:`dnc_mpc_ros.recording.analysis`).

A recorder that ends before it is stopped (SIGKILL, a crash) stops the run: every child is
stopped, and the run fails with the recorder's exit and what its bag holds as the recorder left
it, against the run's samples (:func:`recorder_lost`). It is not restarted.
"""
from __future__ import annotations

import functools
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from dnc_mpc_ros.errors import RunError
from dnc_mpc_ros.interface import (CENTRALIZED_NODE, RECORDER_NODE, SIMULATOR_NODE,
                                   SPEED_CONTROLLER_NODE, WHEELS, wheel_node_name)
from dnc_mpc_ros.modes import RUN_STRATEGIES as DEFAULT_STRATEGY_SPECS
from dnc_mpc_ros.modes import Mode
from dnc_mpc_ros.runner.output_dir import RUNS_DIR
from dnc_mpc_ros.runner.processes import Child, Supervisor, ros_env
from dnc_mpc_ros.settings import shipped_sample_time

if TYPE_CHECKING:
    from dnc_mpc_ros.recording.analysis import StageCost

#: name -> (mode, iterations)
DEFAULT_STRATEGIES: dict[str, tuple[Mode, int]] = {s.label: s for s in DEFAULT_STRATEGY_SPECS}


class RunFailed(RunError):
    """A run that failed: one line naming why and the log to read (``str``), and the numbers
    behind it (``details``, for the run's JSON summary: e.g. the samples its bag holds)."""

    def __init__(self, message: str, details: dict | None = None) -> None:
        super().__init__(message)
        self.details = dict(details or {})


@dataclass
class RunSpec:
    name: str
    mode: Mode
    iterations: int
    scenario: str = 'cornering'
    realtime: bool = False
    #: real time: the SCHED_FIFO priority of the simulator and the controllers (0: none)
    rt_priority: int = 0
    out_dir: Path = RUNS_DIR
    tolerate_timeouts: bool = False
    hog: bool = False             # a busy-loop process beside the run (a CPU hog)
    sample_time: float = field(default_factory=shipped_sample_time)   # Ts, s
    netns: bool = False           # each node in its own network namespace (netns.NetnsLab)
    #: the controllers' params file: the nodes run it, and the run is scored with it (None:
    #: the shipped config/controller.yaml); the design cache is filled from the same file
    controller_config: Path | None = None
    #: the simulator's params file (None: the shipped config/vehicle_sim.yaml)
    sim_config: Path | None = None
    #: a stored envelope: the MPC controllers are scheduled over it (None: one design)
    envelope: Path | None = None

    @property
    def controller_params(self) -> Path:
        from dnc_mpc_ros.paths import config_file
        return Path(self.controller_config or config_file('controller.yaml')).resolve()

    @property
    def sim_params(self) -> Path:
        from dnc_mpc_ros.paths import config_file
        return Path(self.sim_config or config_file('vehicle_sim.yaml')).resolve()

    def stage_cost(self) -> StageCost:
        """The closed-loop stage cost the run is scored with: that of the controllers' params
        file (:attr:`controller_params`)."""
        from dnc_mpc_ros.vehicle_control.controller import load_controller_config, stage_cost
        return functools.partial(stage_cost, load_controller_config(self.controller_params))


def _ros_args(params: dict, params_file: Path | None = None) -> list[str]:
    """``--ros-args [--params-file F] -p k:=v ...`` (the ``-p`` values win over the file)."""
    args = ['--ros-args'] + (['--params-file', str(params_file)] if params_file else [])
    for k, v in params.items():
        if isinstance(v, bool):
            v = 'true' if v else 'false'
        args += ['-p', f'{k}:={v}']
    return args


#: the controllers' parameter for a recorded run: a controller (a restarted one too) starts
#: commanding only once the recorder subscribes to its commands, so the bag holds them all
RECORDED = {'wait_for_subscribers': 'bag_recorder'}


def expected_model(spec: RunSpec, run_dir: Path) -> Path | None:
    """The linear model the run's simulator publishes (the shipped vehicle, ``Ts`` of the
    run), written to ``run_dir/expected_model.npz`` for the controllers' ``expected_model``
    parameter: a forged model published first is then refused, not designed on. None with
    another simulator params file (its model is not known here)."""
    if spec.sim_config is not None:
        return None
    from dnc_mpc_ros.runner.inprocess import vehicle_linear_model
    from dnc_mpc_ros.vehicle_control.model_file import save_linear_model
    _, _, lm = vehicle_linear_model(float(spec.sample_time))
    return save_linear_model(lm, run_dir / 'expected_model.npz')


def commands(spec: RunSpec, bag_dir: Path,
             model: Path | None = None) -> dict[str, list[str]]:
    """The child-process command lines of one run (python -m, so no install step needed);
    ``model``: the controllers' ``expected_model`` file."""
    py = sys.executable
    timing = 'realtime' if spec.realtime else 'lockstep'
    scheduled = {'envelope': str(spec.envelope)} if spec.envelope else {}
    # every controller refuses a published linear model other than the run's
    checked = {'expected_model': str(model)} if model is not None else {}
    # real time: the control path (simulator, controllers) ahead of the recorder and the rest
    priority = ({'realtime_priority': int(spec.rt_priority)}
                if spec.realtime and spec.rt_priority > 0 else {})
    cmds: dict[str, list[str]] = {}
    if spec.mode == Mode.EQUAL_TORQUE:
        controllers = [SPEED_CONTROLLER_NODE]
        cmds[SPEED_CONTROLLER_NODE] = [py, '-m', 'dnc_mpc_ros.nodes.speed_controller',
                                       *_ros_args({'timing': timing, 'use_sim_time': True,
                                                   **RECORDED, **priority, **checked},
                                                  spec.controller_params)]
    elif spec.mode == Mode.CENTRALIZED:
        controllers = [CENTRALIZED_NODE]
        cmds['centralized_controller'] = [py, '-m', 'dnc_mpc_ros.nodes.centralized_controller',
                                          *_ros_args({'timing': timing,
                                                      'use_sim_time': True,
                                                      **RECORDED, **scheduled, **priority,
                                                      **checked},
                                                     spec.controller_params)]
    else:
        controllers = [wheel_node_name(w) for w in WHEELS]
        params = {'mode': str(spec.mode), 'timing': timing, 'use_sim_time': True,
                  **RECORDED, **scheduled, **priority, **checked}
        if Mode(spec.mode).iterative:
            params['iterations'] = spec.iterations   # the node refuses < 1
        for w in WHEELS:
            cmds[f'wheel_{w}'] = [py, '-m', 'dnc_mpc_ros.nodes.wheel_controller',
                                  *_ros_args({'wheel': w, **params}, spec.controller_params)]
    # the recorder subscribes /clock (which the simulator waits for) only once it has matched
    # the command publishers: the bag holds every command from sample 0 on; it records each
    # command and plan only from the controllers the simulator takes commands from
    cmds = {RECORDER_NODE: [py, '-m', 'dnc_mpc_ros.nodes.bag_recorder',
                            *_ros_args({'output': str(bag_dir), 'wait_for_commands': True,
                                        'plant_writer': SIMULATOR_NODE,
                                        'controllers': '[' + ','.join(controllers) + ']'})],
            **cmds}
    cmds['vehicle_sim'] = [py, '-m', 'vehicle_sim.node',
                           *_ros_args({'scenario': spec.scenario, 'mode': timing,
                                       'sample_time': float(spec.sample_time),
                                       'controllers': '[' + ','.join(controllers) + ']',
                                       # the bag must hold every sample from sample 0 on,
                                       # and the simulator never runs far ahead of it
                                       'wait_for_subscribers': 'bag_recorder',
                                       'paced_by': 'bag_recorder',
                                       'tolerate_timeouts': spec.tolerate_timeouts,
                                       **priority},
                                      spec.sim_params)]
    return cmds


def expected_samples(spec: RunSpec, scenario=None) -> int:
    """Samples 0 .. n of a complete run of ``spec``'s scenario (n = duration / Ts);
    ``scenario``: that scenario when it is loaded already."""
    from vehicle_sim.scenario import load_scenario
    sc = load_scenario(spec.scenario) if scenario is None else scenario
    return int(round(sc.duration / spec.sample_time)) + 1


def first_disturbance(scenario) -> float:
    """Time of the scenario's first disturbance (its duration when it has none), s;
    ``scenario``: a loaded scenario, or its name or file."""
    from vehicle_sim.scenario import Scenario, load_scenario
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    return min([p.start for p in sc.yaw_moment_pulses] + [f.time for f in sc.friction_steps]
               + [sc.duration])


#: called every poll of :func:`run_one` with the running child processes (name -> Child)
Monitor = Callable[[dict[str, Child]], None]


def driven_metrics(rec, scenario, config=None) -> dict:
    """The manoeuvre's criteria of a driven run's recording ``rec``
    (:func:`~dnc_mpc_ros.recording.manoeuvre.manoeuvre_metrics`, the yaw-rate reference from
    the vehicle model), and for a sine with dwell its FMVSS 126 criteria (``'fmvss'``, or
    ``'fmvss_error'`` saying why they could not be computed), and the tracking cost
    (:func:`~dnc_mpc_ros.runner.driven.tracking_cost` with the stage cost of ``config``,
    default the shipped controller parameters)."""
    from vehicle_sim.driven_steady_state import yaw_rate_references
    from vehicle_sim.driver import SineDwell
    from vehicle_sim.model import TwoTrackModel

    from dnc_mpc_ros.recording.analysis import sine_with_dwell_of
    from dnc_mpc_ros.recording.fmvss import fmvss_verdict
    from dnc_mpc_ros.recording.manoeuvre import manoeuvre_metrics
    from dnc_mpc_ros.runner.driven import tracking_cost
    from dnc_mpc_ros.vehicle_control.controller import load_controller_config
    config = load_controller_config() if config is None else config
    n = len(rec.t)
    delta = np.asarray(rec.delta[:n], dtype=float)
    model = TwoTrackModel()
    r_ref = yaw_rate_references(model, rec.V[:n], delta)
    out = manoeuvre_metrics(rec.V[:n], rec.beta[:n], rec.yaw_rate[:n], rec.V_ref[:n], r_ref)
    if len(rec.wheel_speeds) >= n and len(rec.torques) >= n:
        # the torques applied over sample k are recorded with sample k+1's wheel states
        X = np.column_stack([rec.V[:n], rec.beta[:n], rec.yaw_rate[:n],
                             np.asarray(rec.wheel_speeds[:n])])
        U = np.vstack([np.asarray(rec.torques[1:n]), np.zeros((1, len(WHEELS)))])
        out['tracking_cost'], out['tracking_reference_missing'] = tracking_cost(
            X, U, rec.V_ref[:n], delta, model, config)
    out.update({'delta': delta.tolist(), 'V_ref': np.asarray(rec.V_ref[:n]).tolist(),
                'yaw_rate_ref': r_ref.tolist()})
    if isinstance(scenario.steering, SineDwell):
        try:
            out['fmvss'] = fmvss_verdict(sine_with_dwell_of(rec).to_dict(),
                                         scenario.steering.factor)
        except ValueError as exc:
            out['fmvss_error'] = str(exc)
    return out


def run_one(spec: RunSpec, timeout: float = 600.0, monitor: Monitor | None = None) -> dict:
    """Start the processes, wait for the simulator to finish, stop the rest, read the bag.

    ``monitor`` (e.g. a memory sampler) is called about every 0.2 s while the simulator
    runs; an exception from it ends the run like any other (every child is stopped).
    """
    from vehicle_sim.scenario import load_scenario

    from dnc_mpc_ros.recording.analysis import (delivery_gaps, recording_of, run_metrics,
                                                timing_metrics)
    from dnc_mpc_ros.recording.bags import read_bag
    from dnc_mpc_ros.recording.delivery import missing_samples

    run_dir = spec.out_dir / spec.name
    bag_dir = run_dir / 'bag'
    run_dir.mkdir(parents=True, exist_ok=True)
    if bag_dir.exists():
        import shutil
        shutil.rmtree(bag_dir)
    env = ros_env()
    cmds = commands(spec, bag_dir, expected_model(spec, run_dir))
    lab = None
    if spec.netns:
        from dnc_mpc_ros.runner.netns import NetnsLab
        lab = NetnsLab(list(cmds)).__enter__()   # NetnsUnavailable: nothing started yet
        env = lab.env(env)
    bridge_bytes = None
    try:
        with Supervisor(run_dir, env) as sup:
            if spec.hog:
                sup.start('cpu_hog', [sys.executable, '-c', 'while True: pass'])
            for name, cmd in cmds.items():
                sup.start(name, lab.wrap(name, cmd) if lab else cmd)
            wall = _wait_for_the_simulator(spec, sup, run_dir, timeout, monitor)
    finally:
        if lab is not None:
            bridge_bytes = lab.bridge_bytes()
            lab.remove()
    sup.children.pop('cpu_hog', None)
    recorder = sup[RECORDER_NODE]
    from dnc_mpc_ros.nodes.bag_recorder import EXIT_INCOMPLETE
    if wall is None or recorder.returncode not in (0, EXIT_INCOMPLETE):
        # every child is stopped (the supervisor's exit): the bag is as the recorder left it
        raise recorder_lost(spec, recorder.returncode, during_run=wall is None,
                            killed_on_stop=recorder.killed)
    if recorder.returncode == EXIT_INCOMPLETE:
        raise RunFailed(f'{spec.name}: the bag misses messages its publishers reported; '
                        f'see {run_dir}/{RECORDER_NODE}.log')
    messages = read_bag(bag_dir)
    gaps = delivery_gaps(bag_dir, messages)
    if gaps:
        raise RunFailed(f'{spec.name}: incomplete bag: ' + '; '.join(g.line() for g in gaps))
    scenario = load_scenario(spec.scenario)
    rec = recording_of(messages)
    # what no publisher's own count can show: a recorder that was frozen until the simulator
    # had gone never received its last status
    short = missing_samples(rec.sample_ns, expected_samples(spec, scenario),
                            sample_time_ns(spec))
    if short is not None:
        raise RunFailed(f'{spec.name}: {short.line()}; see {run_dir}/{RECORDER_NODE}.log',
                        short.as_dict())
    metrics = run_metrics(rec, spec.stage_cost(),
                          settle_window=first_disturbance(scenario), source=str(bag_dir))
    if scenario.driven:
        from dnc_mpc_ros.vehicle_control.controller import load_controller_config
        metrics.update(driven_metrics(rec, scenario,
                                      load_controller_config(spec.controller_params)))
    metrics.update(timing_metrics(metrics['diagnostics']))
    metrics.update({'name': spec.name, 'mode': spec.mode, 'iterations': spec.iterations,
                    'bag': str(bag_dir), 'wall_time_s': wall, 'netns_bridge_bytes': bridge_bytes,
                    'exit_codes': sup.exit_codes()})
    return metrics


def _wait_for_the_simulator(spec: RunSpec, sup: Supervisor, run_dir: Path, timeout: float,
                            monitor: Monitor | None) -> float | None:
    """Wait for ``vehicle_sim`` to end (every other child still running, ``monitor`` called
    every 0.2 s); the wall time of the run, s, or None when the recorder ended first."""
    sim = sup['vehicle_sim']
    t0 = time.monotonic()
    while sim.poll() is None:
        if monitor is not None:
            monitor(sup.children)
        dead = sup.ended(besides=('vehicle_sim',))
        if RECORDER_NODE in dead:
            return None
        if dead:
            raise RunFailed(f'{spec.name}: {dead} exited early; see {run_dir}/*.log')
        if time.monotonic() - t0 > timeout:
            raise TimeoutError(f'{spec.name}: the simulator did not finish in {timeout} s')
        time.sleep(0.2)
    wall = time.monotonic() - t0
    if sim.returncode != 0:
        raise RunFailed(f'{spec.name}: vehicle_sim exited with {sim.returncode}; see '
                        f'{run_dir}/vehicle_sim.log')
    return wall


def sample_time_ns(spec: RunSpec) -> int:
    """Ts of the run in integer ns, as the simulator stamps sample k: k times this."""
    return round(float(spec.sample_time) * 1e9)


def recorder_lost(spec: RunSpec, code: int | None, during_run: bool,
                  killed_on_stop: bool = False) -> RunFailed:
    """The error of a run whose recorder ended before it was stopped (``during_run``: the run
    was stopped then), or after the simulator had finished but not as asked (SIGINT: exit 0, or
    :data:`~dnc_mpc_ros.nodes.bag_recorder.EXIT_INCOMPLETE`); ``code``: its exit code
    (negative: the signal that ended it), ``killed_on_stop``: it outlived the grace after
    SIGINT and the supervisor SIGKILLed it. One line: the recorder's exit, what its bag holds as
    the recorder left it against the run's samples (a bag the kill tore is repaired first, as
    ``dnc-mpc bag repair`` does, its old files kept as ``.bak``) and the recorder's log."""
    from dnc_mpc_ros.recording.analysis import recording_of
    from dnc_mpc_ros.recording.bags import read_bag_as_left
    from dnc_mpc_ros.recording.delivery import missing_samples

    run_dir = spec.out_dir / spec.name
    bag_dir = run_dir / 'bag'
    how = f'exited with {code}'
    if code is not None and code < 0:
        try:
            how = f'was killed by {signal.Signals(-code).name}'
        except ValueError:
            how = f'was killed by signal {-code}'
    if during_run:
        how += ' during the run, which was stopped'
    elif killed_on_stop:
        how = 'did not end within the grace after SIGINT and was SIGKILLed by the runner'
    else:
        how += ' after the simulator had finished'
    parts = [f'{RECORDER_NODE} {how}']
    details: dict = {'recorder_exit': code, 'recorder_during_run': during_run,
                     'recorder_killed_on_stop': killed_on_stop}
    stamps: list[int] = []
    if not bag_dir.is_dir():
        parts.append('it left no bag')
    else:
        try:
            messages, repaired = read_bag_as_left(bag_dir)
        except Exception as exc:  # noqa: BLE001 - a repair's error or rosbags' own: the finding
            parts.append(f'its bag does not open ({" ".join(str(exc).split())})')
        else:
            if repaired:
                backups = ', '.join(sorted(p.name for p in bag_dir.glob('*.bak*')))
                parts.append(f'its bag did not open as left (torn by the kill) and was '
                             f'repaired as by dnc-mpc bag repair (the old files kept: {backups})')
                details['bag_repair'] = repaired
            stamps = recording_of(messages).sample_ns
    expected = expected_samples(spec)
    short = missing_samples(stamps, expected, sample_time_ns(spec))
    if short is None:
        parts.append(f'the bag holds all {expected} samples of the run')
    else:
        parts.append(short.line())
        details.update(short.as_dict())
    log = run_dir / f'{RECORDER_NODE}.log'
    return RunFailed(f'{spec.name}: ' + '; '.join(parts) + f'; see {log}', details)
