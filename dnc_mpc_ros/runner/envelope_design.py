"""Designing the operating envelope (:mod:`dnc_mpc_ros.vehicle_control.envelope` holds the
grid, the manifest and its loading): each grid point's steady state and linear model from the
vehicle model, its certified design, in worker processes with a time limit per point.

A grid point's operating point is the car's own steady state at speed ``V`` and front
road-wheel angle ``delta`` with one torque on all four wheels
(:func:`vehicle_sim.driven_steady_state.equal_torque_steady_state`, the reference of the
manoeuvre metrics). It counts as beyond the tyres' limit (status ``'no_steady_state'``) when
the car's own linearization has an eigenvalue with a positive real part
(:data:`UNSTABLE_ABOVE`), or when the lateral acceleration no longer grows with the steering
angle (the far side of the tyres' peak, :data:`SLOPE_STEP_DEG`).
"""
from __future__ import annotations

import json
import math
import os
import select
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np

from dnc_mpc_ros.core.design_cache import default_cache_dir
from dnc_mpc_ros.errors import DesignError, DncMpcError
from dnc_mpc_ros.vehicle_control.controller import ControllerConfig, VehicleController
from dnc_mpc_ros.vehicle_control.envelope import (
    CERTIFIED,
    NO_STEADY_STATE,
    REFUSED,
    Envelope,
    EnvelopeError,
    EnvelopePoint,
    EnvelopeSpec,
    config_record,
    design_config,
    envelope_path,
    load_envelope,
    store_envelope,
    vehicle_record,
)

#: a steady state counts as beyond the tyres' limit when an eigenvalue of the car's own
#: continuous-time linearization has a real part above this, 1/s (the car slides away from
#: it); straight ahead the speed mode sits at 0 (the model has no driving resistance there),
#: which is not
UNSTABLE_ABOVE = 1e-6
#: ... or when its lateral acceleration is no larger than that of the angle this much
#: smaller (deg): past the tyres' peak, more steering gives less lateral acceleration
SLOPE_STEP_DEG = 0.25
#: what starts a worker's result line on its stdout (:mod:`.envelope_worker`)
RESULT_PREFIX = 'ENVELOPE_POINT '

#: a point's design that has not finished after this many wall seconds is stopped and the
#: point refused (the fallback chain of an ill-conditioned point can run for minutes)
POINT_TIME_LIMIT_S = 120.0


def design_point(model, cfg: ControllerConfig, V: float, delta: float, Ts: float,
                 cache_dir: Path | None = None, torque_margin: float = 0.0
                 ) -> tuple[EnvelopePoint, VehicleController | None]:
    """One grid point through the chain of the module docstring, designed for the torque
    limit less ``torque_margin`` (never raises for a point that has no steady state or whose
    design is refused: the point says why)."""
    from vehicle_sim.driven_steady_state import equal_torque_steady_state
    from vehicle_sim.linearize import linearize
    from vehicle_sim.steady_state import SteadyStateError

    from dnc_mpc_ros.vehicle_control.closed_loop import linear_model_from_vehicle

    t0 = time.monotonic()

    def point(status: str, reason: str = '', lm=None, **kw) -> EnvelopePoint:
        return EnvelopePoint(V=float(V), delta=float(delta), status=status, reason=reason,
                             lm=lm, seconds=time.monotonic() - t0, **kw)
    try:
        ss = equal_torque_steady_state(model, V, delta)
    except SteadyStateError as exc:
        return point(NO_STEADY_STATE, str(exc)), None
    if delta != 0.0:
        smaller = delta - math.copysign(math.radians(SLOPE_STEP_DEG), delta)
        try:
            ay_smaller = abs(V * float(equal_torque_steady_state(model, V, smaller).x_ss[2]))
        except SteadyStateError:
            return point(NO_STEADY_STATE, "beyond the tyres' limit: no steady state with "
                         f'{SLOPE_STEP_DEG:g} deg less steering (an isolated equilibrium of '
                         'a sliding car)'), None
        ay = abs(V * float(ss.x_ss[2]))
        if ay <= ay_smaller:
            return point(NO_STEADY_STATE, "beyond the tyres' limit: the lateral acceleration "
                         f'{ay:.2f} m/s^2 is no larger than the {ay_smaller:.2f} m/s^2 of '
                         f'{SLOPE_STEP_DEG:g} deg less steering'), None
    vm = linearize(model, ss, Ts)
    worst = float(np.max(np.real(vm.eig_c)))
    if worst > UNSTABLE_ABOVE:
        return point(NO_STEADY_STATE, "beyond the tyres' limit: the car's own steady state is "
                     f'unstable (eigenvalue real part {worst:+.3g} 1/s, lateral acceleration '
                     f'{V * ss.x_ss[2]:.2f} m/s^2)'), None
    lm = linear_model_from_vehicle(vm)
    try:
        lm.check_plausible(cfg)
        ctrl = VehicleController(lm, design_config(cfg, torque_margin), cache_dir=cache_dir)
    except (DncMpcError, ValueError, np.linalg.LinAlgError) as exc:
        return point(REFUSED, f'{type(exc).__name__}: {exc}', lm), None
    return point(CERTIFIED, lm=lm, method=ctrl.design.terminal.method,
                 design_file=ctrl.design_path.name), ctrl


class _Worker:
    """One ``envelope_worker`` process (see that module) and the point it works on."""

    def __init__(self, init: dict):
        self.proc = subprocess.Popen(
            [sys.executable, '-m', 'dnc_mpc_ros.runner.envelope_worker',
             json.dumps(init)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
            bufsize=1)
        self.job: int | None = None
        self.started = 0.0
        self.ready = False

    def send(self, i: int, V: float, delta: float, Ts: float) -> None:
        self.proc.stdin.write(json.dumps({'V': V, 'delta': delta, 'Ts': Ts}) + '\n')
        self.proc.stdin.flush()
        self.job, self.started = i, time.monotonic()

    def answer(self) -> dict | None:
        """The next result line, when one is ready (never blocks); ``{'ready': True}`` once
        the worker has started."""
        out = self.proc.stdout
        while select.select([out], [], [], 0)[0]:
            line = out.readline()
            if not line:
                return None     # it ended
            if line.startswith(RESULT_PREFIX):
                return json.loads(line[len(RESULT_PREFIX):])
        return None

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10.0)
        for f in (self.proc.stdin, self.proc.stdout):
            try:
                f.close()
            except OSError:
                pass


def _design_points(init: dict, grid, Ts: float, workers: int, time_limit: float,
                   progress) -> list[EnvelopePoint]:
    """Every point by ``workers`` worker processes (fresh interpreters, the model built once
    in each); a point that takes longer than ``time_limit`` wall seconds is refused and its
    worker replaced."""
    results: list[EnvelopePoint | None] = [None] * len(grid)
    pending = list(range(len(grid)))
    pool = [_Worker(init) for _ in range(min(workers, len(grid)))]
    done = 0
    try:
        while done < len(grid):
            for n, w in enumerate(pool):
                if w.job is None and w.ready and pending:
                    i = pending.pop(0)
                    w.send(i, *grid[i], Ts)
                msg = w.answer()
                point = None
                if msg is not None and msg.get('ready'):
                    w.ready = True
                    continue
                if w.job is None:
                    if w.proc.poll() is not None:
                        raise DesignError(f'an envelope worker died at start (exit code '
                                          f'{w.proc.returncode})')
                    continue
                V, d = grid[w.job]
                elapsed = time.monotonic() - w.started
                if msg is not None:
                    try:
                        point = EnvelopePoint.from_dict(msg)
                    except (KeyError, ValueError) as exc:
                        point = EnvelopePoint(V=V, delta=d, status=REFUSED, seconds=elapsed,
                                              reason=f'unreadable design result ({exc})')
                elif w.proc.poll() is not None or elapsed > time_limit:
                    died = w.proc.poll() is not None
                    w.stop()
                    pool[n] = _Worker(init)
                    point = EnvelopePoint(
                        V=V, delta=d, status=REFUSED, seconds=elapsed,
                        reason=(f'the design process died (exit code {w.proc.returncode})'
                                if died else f'no certified design within {time_limit:g} s '
                                '(the fallback chain did not finish)'))
                if point is not None:
                    results[w.job] = point
                    if pool[n] is w:
                        w.job = None
                    done += 1
                    if progress is not None:
                        progress(done, len(grid), point)
            time.sleep(0.02)
    finally:
        for w in pool:
            w.stop()
    return list(results)


def design_envelope(spec: EnvelopeSpec, cfg: ControllerConfig, vehicle_path: str | None = None,
                    cache_dir: Path | None = None, workers: int | None = None,
                    time_limit: float = POINT_TIME_LIMIT_S,
                    progress: Callable[[int, int, EnvelopePoint], None] | None = None
                    ) -> Envelope:
    """Design every grid point (``workers`` processes at once, default the CPU count; each
    point stopped and refused after ``time_limit`` s), store the manifest
    (:func:`envelope_path`) and return the envelope, loaded (its certified controllers
    re-certified from the store)."""
    from vehicle_sim.parameters import load_vehicle_parameters

    params = load_vehicle_parameters(vehicle_path)
    vehicle = vehicle_record(params)
    cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    workers = max(1, int(workers or os.cpu_count() or 1))
    t0 = time.monotonic()
    init = {'vehicle_path': None if vehicle_path is None else str(vehicle_path),
            'config': config_record(cfg), 'cache_dir': str(cache_dir),
            'torque_margin': spec.torque_margin}
    points = _design_points(init, spec.grid, spec.sample_time, workers, float(time_limit),
                            progress)
    env = Envelope(spec=spec, points=points, config=config_record(cfg),
                   vehicle=vehicle, seconds=time.monotonic() - t0)
    env.path = envelope_path(spec, cfg, vehicle, cache_dir)
    store_envelope(env, env.path)
    return load_envelope(env.path, cfg, spec.sample_time, vehicle=vehicle, spec=spec,
                         cache_dir=cache_dir)


def stored_or_designed(spec: EnvelopeSpec, cfg: ControllerConfig,
                       vehicle_path: str | None = None, cache_dir: Path | None = None,
                       workers: int | None = None,
                       progress: Callable[[int, int, EnvelopePoint], None] | None = None,
                       time_limit: float = POINT_TIME_LIMIT_S) -> Envelope:
    """The stored envelope of this grid, configuration and vehicle, re-certified; designed
    (and stored) when there is none or the stored one is refused."""
    from vehicle_sim.parameters import load_vehicle_parameters

    vehicle = vehicle_record(load_vehicle_parameters(vehicle_path))
    path = envelope_path(spec, cfg, vehicle, cache_dir)
    if path.is_file():
        try:
            return load_envelope(path, cfg, spec.sample_time, vehicle=vehicle, spec=spec,
                                 cache_dir=cache_dir)
        except EnvelopeError:
            pass    # designed anew below (and stored over it)
    return design_envelope(spec, cfg, vehicle_path, cache_dir, workers, time_limit, progress)
