"""The simulator's state machine, without rclpy: plant state, sample clock and held commands.

:class:`SimulatorCore` is what the ``vehicle_sim`` node (:mod:`vehicle_sim.node`) wraps. One
sample is one zero-order-hold interval of the plant::

    x(k+1) = Phi(x(k), u(k), p(t_k)),    t_k = k Ts,    p = scenario.parameters_at(t_k, delta)

``u(k)`` is the command each wheel sent for sample k (:meth:`SimulatorCore.accept_command`),
clamped to ``+-torque_limit``. A wheel that sent nothing usable for sample k (nothing, or only
non-finite values) keeps its previous torque: the *held* command, which starts at the
steady-state torque ``u_ss`` (so sample 0 without commands is the open-loop steady input).
The run is :attr:`~SimulatorCore.done` once ``t_k`` reaches the scenario's duration: states
``x(0) .. x(N)`` with ``N = round(duration / Ts)``, N integrations.

The operating point (the paper's cornering point, Section 6.2) and its ZOH linearization are
computed once, in the constructor; per sample the work is one plant integration.

:func:`core_from_parameters` builds the core from the node's parameters, and
:func:`command_writers` says which nodes may command each wheel.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from dnc_mpc_ros.errors import SimulationError
from dnc_mpc_ros.interface import WHEELS
from dnc_mpc_ros.ros_common.safe_state import SafeState, SafeStatePolicy
from dnc_mpc_ros.settings import shipped_sample_time

from vehicle_sim.driven_steady_state import equal_torque_steady_state, steer_for_radius
from vehicle_sim.driver import RadiusDriver, RadiusDriverState
from vehicle_sim.linearize import LinearModel, linearize
from vehicle_sim.model import TwoTrackModel
from vehicle_sim.parameters import VehicleParameters, load_vehicle_parameters
from vehicle_sim.plant import Plant
from vehicle_sim.scenario import Scenario, load_scenario
from vehicle_sim.steady_state import SteadyStateError, solve_steady_state

#: results of :meth:`SimulatorCore.accept_command`
CMD_OK = 'ok'                      # taken as given
CMD_CLAMPED = 'clamped'            # taken, clamped to +-torque_limit
CMD_REJECTED = 'rejected_nonfinite'  # NaN or inf: ignored, the held command stays
CMD_STALE = 'stale'                # for a sample already integrated: ignored
CMD_CONFLICT = 'conflict'          # a second, different command for the sample: held torque

#: sub-steps of a sample over which a moving steering profile is integrated (delta held at
#: each sub-step's midpoint: 10 ms steps at Ts = 0.1 s)
SUBSTEPS = 10
#: default integrator tolerances (absolute in the units of x: m/s, rad, rad/s)
DEFAULT_ABSTOL = 1e-10
DEFAULT_RELTOL = 1e-8


class SimulatorError(SimulationError):
    """The simulator was used out of order (a command for a future sample, advance after done)."""


@dataclass(frozen=True)
class SampleOutputs:
    """What the simulator reports for sample k (the ROS interface, README), SI units.

    Attributes:
        k: sample index.
        sim_time: t_k = k Ts, s.
        sim_time_ns: t_k in integer nanoseconds (k times Ts in ns: no round-off drift).
        V: speed at the CoG, m/s.
        beta: sideslip, rad.
        yaw_rate: yaw rate, rad/s.
        wheel_speeds: w_fl, w_fr, w_rl, w_rr, rad/s, in :data:`~dnc_mpc_ros.interface.WHEELS`
            order.
        applied_torques: the torques held over the sample that led to this state (sample
            k-1 -> k), N m; for k = 0 the initial held command ``u_ss``.
        delta: the front road-wheel steering angle at t_k, rad.
        speed_request: the driver's speed request V_ref at t_k, m/s.
    """

    k: int
    sim_time: float
    sim_time_ns: int
    V: float
    beta: float
    yaw_rate: float
    wheel_speeds: np.ndarray
    applied_torques: np.ndarray
    delta: float = math.nan
    speed_request: float = math.nan


@dataclass(frozen=True)
class StepEvents:
    """What went wrong during the sample that :meth:`SimulatorCore.advance` just integrated.

    Attributes:
        timed_out: wheels without a usable command (their held torque was applied).
        rejected: wheels that sent a non-finite command.
        clamped: wheels whose command was clamped to ``+-torque_limit``.
        conflicted: wheels that sent two different finite commands for the sample (their
            held torque was applied).
        safe_state: ``'entered'`` or ``'left'`` when the sample began or ended the safe
            state (:mod:`dnc_mpc_ros.ros_common.safe_state`), else None.
    """

    timed_out: tuple[str, ...] = ()
    rejected: tuple[str, ...] = ()
    clamped: tuple[str, ...] = ()
    conflicted: tuple[str, ...] = ()
    safe_state: str | None = None


class SimulatorCore:
    """Plant state, sample index and per-wheel command handling of the vehicle simulator.

    Args:
        params: vehicle parameters (default: ``config/vehicle.yaml``).
        scenario: a :class:`~vehicle_sim.scenario.Scenario`, or a scenario name or file path
            for :func:`~vehicle_sim.scenario.load_scenario` (default ``'cornering'``).
        Ts: sample time, s.
        torque_limit: commands are clamped to ``+-torque_limit``, N m.
        method: plant integrator, ``'cvodes'`` or ``'idas'``.
        abstol, reltol: integrator tolerances.
        safe_state: when missing commands end in the safe state
            (:mod:`dnc_mpc_ros.ros_common.safe_state`).

    Raises:
        ValueError: for a non-positive Ts or torque_limit, or a bad integrator name;
            ScenarioError / FileNotFoundError from the scenario; SteadyStateError if the
            operating point has no equilibrium inside the torque limit.
    """

    Ts: float                         # s
    torque_limit: float               # N m
    scenario: Scenario
    model: TwoTrackModel
    plant: Plant
    n_samples: int                    # N: the run ends at k = N
    k: int                            # current sample index
    x: np.ndarray                     # state x(k), (7,)
    held: np.ndarray                  # last applied torque per wheel, N m, (4,)
    applied: np.ndarray               # torque applied over sample k-1 -> k, N m, (4,)
    timeouts: dict[str, int]          # per wheel: samples integrated without its command
    rejected: dict[str, int]          # per wheel: non-finite commands ignored
    clamped: dict[str, int]           # per wheel: commands clamped to +-torque_limit
    last_events: StepEvents           # of the last advance()

    def __init__(self, params: VehicleParameters | None = None,
                 scenario: Scenario | str | Path = 'cornering', Ts: float | None = None,
                 torque_limit: float | None = None, method: str = 'cvodes',
                 abstol: float = DEFAULT_ABSTOL, reltol: float = DEFAULT_RELTOL,
                 safe_state: SafeStatePolicy | None = None) -> None:
        if Ts is None:
            Ts = shipped_sample_time()
        if torque_limit is None:
            torque_limit = (params or load_vehicle_parameters()).torque_limit
        if not (math.isfinite(Ts) and Ts > 0.0):
            raise ValueError(f'sample time Ts must be positive and finite, got {Ts!r}')
        if not (math.isfinite(torque_limit) and torque_limit > 0.0):
            raise ValueError(f'torque_limit must be positive and finite, got {torque_limit!r}')
        self.Ts = float(Ts)
        self._Ts_ns = round(self.Ts * 1e9)
        self.torque_limit = float(torque_limit)
        self.scenario = (scenario if isinstance(scenario, Scenario)
                         else load_scenario(scenario))
        params = load_vehicle_parameters() if params is None else params
        self.model = TwoTrackModel(params)
        self.plant = Plant(self.model, Ts=self.Ts, method=method, abstol=abstol, reltol=reltol)
        self._steady_state = solve_steady_state(self.model, delta=params.steering_angle,
                                                torque_limit=self.torque_limit)
        self._linear_model = linearize(self.model, self._steady_state, Ts=self.Ts)
        self._delta = self._steady_state.delta
        self.n_samples = round(self.scenario.duration / self.Ts)
        sc = self.scenario
        # the driver: a steering profile (sub-stepped where it moves within a sample) or the
        # radius driver (from the state, once per sample); without one delta stays put
        self._sub_plant = (Plant(self.model, Ts=self.Ts / SUBSTEPS, method=method,
                                 abstol=abstol, reltol=reltol)
                           if sc.steering is not None and not isinstance(sc.steering,
                                                                         RadiusDriver)
                           else None)
        start = self._driver_start() if sc.start == 'driver' else self._steady_state
        self._radius_driver = (RadiusDriverState(replace(sc.steering, delta0=start.delta))
                               if isinstance(sc.steering, RadiusDriver) else None)
        self._delta_now = self._steering_at(0.0)

        self.k = 0
        self.x = self.scenario.initial_state(start.x_ss)
        self.held = np.array(start.u_ss, dtype=float)
        self.applied = self.held.copy()
        self.timeouts = dict.fromkeys(WHEELS, 0)
        self.rejected = dict.fromkeys(WHEELS, 0)
        self.clamped = dict.fromkeys(WHEELS, 0)
        self.conflicts = dict.fromkeys(WHEELS, 0)
        #: hold, then the equal split: where a wheel's commands stay missing
        self.safe_state = SafeState(WHEELS, safe_state or SafeStatePolicy())
        self.last_events = StepEvents()
        self._pending: dict[str, float] = {}   # wheel -> command for sample k
        self._given: dict[str, float] = {}     # wheel -> the finite command it sent for k
        self._rejected_now: set[str] = set()
        self._clamped_now: set[str] = set()
        self._conflicted_now: set[str] = set()

    def _driver_start(self):
        """The car's own steady state (equal torques) under the initial driver inputs."""
        sc = self.scenario
        V0 = sc.speed_request.at(0.0)
        if isinstance(sc.steering, RadiusDriver):
            return steer_for_radius(self.model, V0, sc.steering.radius)
        delta0 = self._delta if sc.steering is None else sc.steering.delta(0.0)
        return equal_torque_steady_state(self.model, V0, delta0)

    def _steering_at(self, t: float) -> float:
        sc = self.scenario
        if sc.steering is None:
            return self._delta
        if isinstance(sc.steering, RadiusDriver):
            return self._radius_driver.value
        return sc.steering.delta(t)

    def speed_request_at(self, t: float) -> float:
        """The driver's speed request at t (s): the scenario's, else the operating point's
        speed, m/s."""
        sc = self.scenario
        return (float(self._steady_state.x_ss[0]) if sc.speed_request is None
                else sc.speed_request.at(t))

    def _integrate(self, u: np.ndarray) -> np.ndarray:
        """x(k+1) from x(k) with ``u`` held: one step, or :data:`SUBSTEPS` with delta at
        each sub-step's midpoint where a steering profile moves within the sample."""
        t0, sc = self.sim_time, self.scenario
        if self._sub_plant is None:     # delta held over the sample
            return self.plant.step(self.x, u, sc.parameters_at(t0, self._delta_now))
        h = self.Ts / SUBSTEPS
        deltas = [sc.steering.delta(t0 + (j + 0.5) * h) for j in range(SUBSTEPS)]
        if all(d == self._delta_now for d in deltas):
            return self.plant.step(self.x, u, sc.parameters_at(t0, self._delta_now))
        x = self.x
        for d in deltas:
            x = self._sub_plant.step(x, u, sc.parameters_at(t0, d))
        return x

    # ------------------------------------------------------------------ set-up results
    def linear_model(self) -> LinearModel:
        """The ZOH linearization at the operating point (computed once, in the constructor)."""
        return self._linear_model

    @property
    def sim_time(self) -> float:
        """t_k = k Ts, s."""
        return self.k * self.Ts

    @property
    def done(self) -> bool:
        """True once t_k has reached the scenario's duration (no further :meth:`advance`)."""
        return self.k >= self.n_samples

    # ------------------------------------------------------------------ commands
    def accept_command(self, wheel: str, value: float, k: int) -> str:
        """Take wheel ``wheel``'s torque command ``value`` (N m) for sample ``k``.

        Invariant: a wheel is in :meth:`missing_commands` until it sent something for the
        current sample, finite or not. A second finite command for the same sample that
        differs from the first is an integrity conflict: the wheel gets its held torque for
        this sample, whatever it sends after (never the first one kept silently); the same
        command again changes nothing. A non-finite one never replaces anything.

        Returns:
            ``'ok'``, ``'clamped'`` (to ``+-torque_limit``, counted), ``'rejected_nonfinite'``
            (counted; the wheel keeps its held torque for this sample unless it already sent
            a finite command), ``'conflict'`` (counted once per sample; the held torque) or
            ``'stale'`` (``k`` is an integrated sample; ignored).

        Raises:
            ValueError: for an unknown wheel name.
            SimulatorError: for a command for a future sample (``k`` > the current one).
        """
        if wheel not in self.timeouts:
            raise ValueError(f"unknown wheel {wheel!r} (wheels: {', '.join(WHEELS)})")
        if k < self.k:
            return CMD_STALE
        if k > self.k:
            raise SimulatorError(f'command of {wheel} for sample {k}, but the simulator is '
                                 f'at sample {self.k}')
        value = float(value)
        if not math.isfinite(value):
            self.rejected[wheel] += 1
            self._rejected_now.add(wheel)
            self._pending.setdefault(wheel, float(self.held[WHEELS.index(wheel)]))
            return CMD_REJECTED
        if wheel in self._conflicted_now:
            return CMD_CONFLICT
        given = self._given.get(wheel)
        if given is not None and given != value:
            self.conflicts[wheel] += 1
            self._conflicted_now.add(wheel)
            self._clamped_now.discard(wheel)
            self._pending[wheel] = float(self.held[WHEELS.index(wheel)])
            return CMD_CONFLICT
        self._given[wheel] = value
        if abs(value) > self.torque_limit:
            self.clamped[wheel] += 1
            self._clamped_now.add(wheel)
            self._pending[wheel] = math.copysign(self.torque_limit, value)
            return CMD_CLAMPED
        self._pending[wheel] = value
        return CMD_OK

    def conflicted_now(self) -> tuple[str, ...]:
        """Wheels in integrity conflict for the current sample (held torque)."""
        return tuple(w for w in WHEELS if w in self._conflicted_now)

    def first_command(self, wheel: str) -> float | None:
        """The first finite command ``wheel`` sent for the current sample (None: none)."""
        return self._given.get(wheel)

    def missing_commands(self) -> tuple[str, ...]:
        """Wheels that have sent nothing for the current sample, in WHEELS order."""
        return tuple(w for w in WHEELS if w not in self._pending)

    def all_commands_in(self) -> bool:
        """True when every wheel has sent something for the current sample."""
        return len(self._pending) == len(WHEELS)

    # ------------------------------------------------------------------ integration
    def advance(self) -> SampleOutputs:
        """Integrate sample k -> k+1 with the commands for k (missing ones: held, counted).

        Returns:
            The outputs of sample k+1 (:meth:`outputs`).

        Raises:
            SimulatorError: if the run is :attr:`done`.
            PlantError: if the integrator fails (the state is left at sample k).
        """
        if self.done:
            raise SimulatorError(f'the scenario ended at sample {self.n_samples} '
                                 f'({self.scenario.duration:g} s); nothing to advance')
        missing = self.missing_commands()
        u = np.array([self._pending.get(w, self.held[i]) for i, w in enumerate(WHEELS)])
        valid = [w for w in self._given if w not in self._conflicted_now]
        safe = self.safe_state.copy()
        u, safe_event = safe.step(valid, u, self.applied)
        x_next = self._integrate(u)
        # committed only after a successful integration (the safe state's counts too)
        self.safe_state = safe
        for w in missing:
            self.timeouts[w] += 1
        self.last_events = StepEvents(
            timed_out=missing,
            rejected=tuple(w for w in WHEELS if w in self._rejected_now),
            clamped=tuple(w for w in WHEELS if w in self._clamped_now),
            conflicted=tuple(w for w in WHEELS if w in self._conflicted_now),
            safe_state=safe_event)
        self.x = x_next
        self.held = u
        self.applied = u.copy()
        self.k += 1
        if self._radius_driver is not None:
            self._radius_driver.update(self.x, self.Ts)
        self._delta_now = self._steering_at(self.sim_time)
        self._pending.clear()
        self._given.clear()
        self._rejected_now.clear()
        self._clamped_now.clear()
        self._conflicted_now.clear()
        return self.outputs()

    def outputs(self) -> SampleOutputs:
        """The outputs of the current sample k (a copy: later samples do not change it)."""
        return SampleOutputs(
            k=self.k, sim_time=self.sim_time, sim_time_ns=self.k * self._Ts_ns,
            V=float(self.x[0]), beta=float(self.x[1]), yaw_rate=float(self.x[2]),
            wheel_speeds=self.x[3:].copy(), applied_torques=self.applied.copy(),
            delta=float(self._delta_now), speed_request=self.speed_request_at(self.sim_time))

    def counters(self) -> Mapping[str, dict[str, int]]:
        """``{'timeouts': {wheel: n}, 'rejected': {...}, 'clamped': {...}, 'conflicts':
        {...}}`` (copies)."""
        return {'timeouts': dict(self.timeouts), 'rejected': dict(self.rejected),
                'clamped': dict(self.clamped), 'conflicts': dict(self.conflicts)}


# ====================================================================== from the node's parameters
def core_from_parameters(p: Mapping) -> SimulatorCore:
    """The core from the node's parameters (``vehicle_config``, ``scenario``, ``sample_time``,
    ``torque_limit``, ``integrator``, ``abstol``, ``reltol``, ``max_hold_samples``,
    ``safe_ramp_samples``); configuration errors as ValueError naming one."""
    safe = SafeStatePolicy(max_hold_samples=int(p['max_hold_samples']),
                           ramp_samples=int(p['safe_ramp_samples']))
    try:
        params = load_vehicle_parameters(p['vehicle_config'] or None)
    except FileNotFoundError as exc:
        raise ValueError(f"parameter 'vehicle_config': {exc}") from exc
    try:
        return SimulatorCore(params, p['scenario'], Ts=float(p['sample_time']),
                             torque_limit=float(p['torque_limit']), method=p['integrator'],
                             abstol=float(p['abstol']), reltol=float(p['reltol']),
                             safe_state=safe)
    except FileNotFoundError as exc:
        raise ValueError(f"parameter 'scenario': {exc}") from exc
    except SteadyStateError as exc:
        raise ValueError(f"parameters 'torque_limit'/'vehicle_config': {exc}") from exc
