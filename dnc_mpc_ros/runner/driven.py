"""A driven manoeuvre in one process, without ROS: the simulator's core (the driver's
steering and speed profiles, the plant) and the controller nodes' per-sample cores, sample by
sample, exactly as the nodes run them in lock-step (the same :class:`Sample` of the stamped
inputs, the same cores, the iterative modes' plans exchanged in absolute torques).

Used to compare the one-point design with the scheduled envelope over many manoeuvres
quickly (``dnc-mpc vehicle --scenario <driven>``, docs/envelope.md) and by the tests of the
scheduled closed loop; ``dnc-mpc run`` runs the same over ROS.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from dnc_mpc_ros.interface import WHEELS
from dnc_mpc_ros.modes import Mode
from dnc_mpc_ros.nodes.sample_logic import (CentralizedControllerCore, Sample,
                                            WheelControllerCore)
from dnc_mpc_ros.nodes.scheduling import (ScheduledCentralizedCore, ScheduledWheelCore,
                                          envelope_targets, initial_point)
from dnc_mpc_ros.vehicle_control.schedule import Schedule


@dataclass
class DrivenRecord:
    """One driven run: per sample the state, the driver's inputs, the applied torques, and
    (scheduled) the design and target points."""

    label: str
    t: list[float] = field(default_factory=list)
    x: list[list[float]] = field(default_factory=list)
    delta: list[float] = field(default_factory=list)
    V_ref: list[float] = field(default_factory=list)
    u: list[list[float]] = field(default_factory=list)
    points: list[tuple[int, int]] = field(default_factory=list)
    switch_steps: list[float] = field(default_factory=list)   # max |u_k - u_k-1| at switches
    switches: int = 0
    substituted_samples: int = 0
    held_samples: int = 0
    fallbacks: int = 0
    wall_time: float = 0.0


def _sample(k: int, out) -> Sample:
    return Sample(index=k, stamp_ns=out.sim_time_ns, V=out.V, beta=out.beta,
                  yaw_rate=out.yaw_rate, wheel_speeds=tuple(out.wheel_speeds),
                  efforts=tuple(out.applied_torques), delta=out.delta,
                  speed_request=out.speed_request)


class _EqualTorqueCore:
    """The baseline's speed controller (:mod:`~dnc_mpc_ros.vehicle_control.speed_control`) as
    the speed_controller node runs it: the integral starts at the first sample's mean
    applied torque."""

    def __init__(self, limit: float, Ts: float):
        from dnc_mpc_ros.vehicle_control.speed_control import EqualTorqueSpeedController
        self.pi = EqualTorqueSpeedController(limit=limit, Ts=Ts)
        self.started = False

    def step(self, sample: Sample):
        from dnc_mpc_ros.nodes.sample_logic import CommandResult
        if not self.started:
            self.pi.integral = self.pi.initial = float(np.mean(sample.efforts))
            self.started = True
        torque = self.pi.step(sample.V, sample.speed_request)
        return CommandResult(commands=np.full(len(WHEELS), torque), status='equal torque')


def make_cores(mode: Mode | str, iterations: int, ctrl=None, envelope=None, config=None):
    """The cores of ``mode``: four wheel cores or one centralized core, on the one-point
    controller ``ctrl`` or scheduled over ``envelope`` (clipping at ``config``'s limit, with
    the envelope's attribution, as the nodes schedule); the baseline's speed controller for
    ``equal_torque``."""
    mode = Mode.parse(mode)
    if mode is Mode.EQUAL_TORQUE:
        return [_EqualTorqueCore(float(config.torque_limit), float(ctrl.lm.Ts))]
    if envelope is not None:
        sched = Schedule.of(envelope)
        start = initial_point(sched, float(next(iter(envelope.controllers.values())).lm.x_ss[0]))
        targets = envelope_targets(envelope)
        if mode is Mode.CENTRALIZED:
            return [ScheduledCentralizedCore(envelope.controllers, sched, start,
                                             attribution=envelope.spec.attribution,
                                             targets=targets, config=config)]
        return [ScheduledWheelCore(envelope.controllers, sched, start, w, mode, iterations,
                                   attribution=envelope.spec.attribution, targets=targets,
                                   config=config) for w in WHEELS]
    if mode is Mode.CENTRALIZED:
        return [CentralizedControllerCore(ctrl)]
    return [WheelControllerCore(ctrl, w, mode, iterations) for w in WHEELS]


def _wheel_sample(cores, sample: Sample, iterative: bool) -> np.ndarray:
    if not iterative:
        return np.array([float(c.step(sample).commands[0]) for c in cores])
    plans = [c.begin_sample(sample) for c in cores]
    while cores[0].rounds_left > 0:
        absolute = [c.u_ss_j + p[:, 0] for c, p in zip(cores, plans)]
        plans = [c.round([(a - float(c.u_ref[l]))[:, None]
                          for l, a in enumerate(absolute)]) for c in cores]
    return np.array([float(c.finish().commands[0]) for c in cores])


def run_driven(sim, cores, mode: Mode | str, label: str = '') -> DrivenRecord:
    """Run ``sim`` (a :class:`vehicle_sim.simulator.SimulatorCore`) to its end with ``cores``
    (:func:`make_cores`) commanding every sample."""
    mode = Mode.parse(mode)
    rec = DrivenRecord(label=label or mode.value)
    out = sim.outputs()
    last = None
    t0 = time.perf_counter()
    while True:
        sample = _sample(out.k, out)
        if mode in (Mode.CENTRALIZED, Mode.EQUAL_TORQUE):
            u = np.asarray(cores[0].step(sample).commands, dtype=float)
        else:
            u = _wheel_sample(cores, sample, mode.iterative)
        core = cores[0]
        if hasattr(core, 'choice'):
            rec.points.append(tuple(core.choice))
            if len(rec.points) > 1 and rec.points[-1] != rec.points[-2] and last is not None:
                rec.switch_steps.append(float(np.max(np.abs(u - last))))
        rec.t.append(out.sim_time)
        rec.x.append([out.V, out.beta, out.yaw_rate, *map(float, out.wheel_speeds)])
        rec.delta.append(out.delta)
        rec.V_ref.append(out.speed_request)
        rec.u.append(u.tolist())
        last = u
        if sim.done:
            break
        for w, value in zip(WHEELS, u):
            sim.accept_command(w, float(value), sim.k)
        out = sim.advance()
    rec.wall_time = time.perf_counter() - t0
    rec.switches = int(getattr(cores[0], 'switches', 0))
    rec.substituted_samples = int(getattr(cores[0], 'substituted_samples', 0))
    rec.held_samples = int(sum(getattr(c, 'held_samples', 0) for c in cores))
    rec.fallbacks = int(sum(getattr(c, 'fallbacks', 0) for c in cores))
    return rec


def tracking_cost(X, U, V_ref, delta, model, config) -> tuple[float, int]:
    """``(cost, missing)``: the controllers' stage cost summed over the samples ``k = 0 ..
    n-2`` of ``X[k] - x_ss_k`` and ``U[k] - u_ss_k`` (``U[k]``: the torques applied over
    sample ``k``), ``(x_ss_k, u_ss_k)`` the car's own steady state at that sample's
    ``(V_ref, delta)``: the same reference for every strategy and design. Samples without one
    (beyond the tyres' limit) are left out and counted (``missing``)."""
    from vehicle_sim.driven_steady_state import equal_torque_steady_state
    from vehicle_sim.steady_state import SteadyStateError

    from dnc_mpc_ros.vehicle_control.controller import stage_cost
    refs: dict[tuple[float, float], object] = {}
    cost, missing = 0.0, 0
    X, U = np.asarray(X, dtype=float), np.asarray(U, dtype=float)
    for k in range(len(X) - 1):
        key = (round(float(V_ref[k]), 9), round(float(delta[k]), 12))
        if key not in refs:
            try:
                refs[key] = equal_torque_steady_state(model, key[0], key[1])
            except SteadyStateError:
                refs[key] = None
        ss = refs[key]
        if ss is None:
            missing += 1
            continue
        cost += stage_cost(config, X[k] - ss.x_ss, U[k] - ss.u_ss)
    return cost, missing


def driven_criteria(rec: DrivenRecord, scenario, model, config) -> dict:
    """The manoeuvre criteria of ``rec`` (:func:`~dnc_mpc_ros.recording.manoeuvre.
    manoeuvre_metrics`), its tracking cost (the controllers' stage cost about the car's own
    steady state at each sample's ``(V_ref, delta)``, the same reference for every
    strategy; samples without one left out and counted) and, for a sine with dwell, the
    FMVSS 126 verdict."""
    from vehicle_sim.driven_steady_state import yaw_rate_references
    from vehicle_sim.driver import SineDwell

    from dnc_mpc_ros.recording.fmvss import evaluate_sine_with_dwell, fmvss_verdict
    from dnc_mpc_ros.recording.manoeuvre import manoeuvre_metrics

    X = np.asarray(rec.x, dtype=float)
    U = np.asarray(rec.u, dtype=float)
    # the yaw-rate reference of the metrics, as dnc-mpc run's: at the measured speed
    r_ref = yaw_rate_references(model, X[:, 0], rec.delta)
    cost, missing = tracking_cost(X, U, rec.V_ref, rec.delta, model, config)
    out = manoeuvre_metrics(X[:, 0], X[:, 1], X[:, 2], rec.V_ref, r_ref)
    out.update({'tracking_cost': cost, 'tracking_reference_missing': missing,
                'peak_torque_Nm': float(np.max(np.abs(U))), 'switches': rec.switches,
                'substituted_samples': rec.substituted_samples,
                'max_switch_step_Nm': max(rec.switch_steps, default=0.0),
                'held_samples': rec.held_samples, 'fallbacks': rec.fallbacks,
                'wall_time_s': rec.wall_time, 'delta': list(rec.delta),
                'V_ref': list(rec.V_ref)})
    if isinstance(scenario.steering, SineDwell):
        try:
            res = evaluate_sine_with_dwell(np.asarray(rec.t), np.asarray(rec.delta), X[:, 2],
                                           X[:, 0], X[:, 1])
            out['fmvss'] = fmvss_verdict(res.to_dict(), scenario.steering.factor)
        except ValueError as exc:
            out['fmvss_error'] = str(exc)
    return out
