"""Gain-scheduled per-sample logic (no rclpy): a wheel or centralized core per certified
envelope point, one in command at a time, switched by the rule of
:mod:`dnc_mpc_ros.vehicle_control.schedule` at every sample.

Each certified point's core regulates to that point's steady state in its own deviation
coordinates, with its own certified design (the paper's guarantees hold at each point);
a design that substitutes for a refused neighbour regulates to the neighbour's steady state
(the rule's *target*, :class:`~dnc_mpc_ros.vehicle_control.schedule.Pick`). The envelope's
designs are made for the limit less the envelope's torque margin; the cores clip at the
motor limit of the node's own configuration. A core is kept per *choice* (design, target).
A switch from choice ``a`` to choice ``b``, decided from a usable sample's stamped inputs (a
rejected sample never switches: its inputs are not to be trusted), is bumpless:

- the plan memory (the fallback and hold plans) is carried across: the absolute torques of
  ``a``'s last plan in ``b``'s coordinates, clipped into ``b``'s box
  (:func:`~dnc_mpc_ros.vehicle_control.schedule.carry_plan`), from ``b``'s attribution of
  the state that plan was made at; the last command carries over as it is;
- the command at the switch is what ``b``'s QP asks for that sample: the sample's plan is
  computed by ``b`` from the measurement. In ``coop`` mode the first sample after a switch
  starts from ``b``'s D&C plan (feasible by construction), not from the carried plan (which
  is feasible only for ``a``'s problem);
- every switch is counted (:attr:`switches`), and every sample whose nearest grid point had
  no certified design (:attr:`substituted_samples`).

The target moves with the driver between the grid points: the core regulates
``x - x_ss'``, ``x_ss'`` the target's steady state interpolated in ``delta`` between its grid
neighbours at its speed, with the speed moved to the sample's ``V_ref`` and the wheel speeds
in proportion (:meth:`_Scheduled.target_state`): the car is not pulled to the grid's speed
or angle, and a switch changes the design, not the target.
"""
from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np

from dnc_mpc_ros.interface import WHEELS
from dnc_mpc_ros.modes import Mode
from dnc_mpc_ros.nodes.sample_logic import (
    CentralizedControllerCore,
    CommandResult,
    Sample,
    WheelControllerCore,
    WheelSampleSteps,
)
from dnc_mpc_ros.vehicle_control.controller import (ControllerConfig, LinearModelData,
                                                    SplitAttribution, VehicleController)
from dnc_mpc_ros.vehicle_control.schedule import Pick, Schedule, carry_plan


def _of_current(name: str) -> property:
    """A read-only attribute of the core in command."""
    return property(lambda self: getattr(self.current, name),
                    doc=f"the core in command's ``{name}``")


def _summed(name: str) -> property:
    """A counter summed over every core (every point's, every stay)."""
    return property(lambda self: sum(getattr(c, name) for c in self._cores.values()),
                    doc=f'``{name}`` summed over the cores')


class _Scheduled:
    """What the wheel and the centralized scheduled cores share.

    Args:
        controllers: the certified points' controllers, by point index.
        schedule: the rule over the envelope.
        initial: the point in command before the first sample.
        targets: every point's linear model where it has a steady state, by index (the
            targets of substitutes; default: the controllers' own).
        config: the node's configuration (its torque limit is the clip).
    """

    def __init__(self, controllers: dict[int, VehicleController], schedule: Schedule,
                 initial: int, targets: dict[int, LinearModelData] | None = None,
                 config: ControllerConfig | None = None):
        if initial not in controllers:
            raise ValueError(f'initial point {initial} has no certified controller')
        missing = [int(i) for i in np.flatnonzero(schedule.certified) if i not in controllers]
        if missing:
            raise ValueError(f'certified points {missing} have no controller')
        self.controllers, self.schedule = controllers, schedule
        self.targets = dict(targets or {i: c.lm for i, c in controllers.items()})
        self.config = config
        self._cores: dict = {}
        self.choice = (initial, initial)
        self.switches = 0
        self.substituted_samples = 0
        self.last_pick: Pick | None = None
        #: the measured state, speed request and angle the current memory's plan was made at
        self._plan_x: tuple[np.ndarray, float, float] | None = None
        #: the current sample's torque reference less the target point's (interpolated)
        self.du_ref = np.zeros(len(WHEELS))
        #: grid speed -> the (angle, index) of its points with a steady state, by angle
        self._rows: dict[float, list[tuple[float, int]]] = {}
        for i in sorted(self.targets):
            self._rows.setdefault(float(schedule.V[i]), []).append((float(schedule.delta[i]), i))
        for row in self._rows.values():
            row.sort()
        self._switched_now = False
        self.prepare()

    def prepare(self) -> None:
        """Make every certified point's own core now (a few ms each), not at its first use in
        a sample."""
        for i in self.controllers:
            self.core_of((i, i))

    @property
    def point(self) -> int:
        """The point whose design is in command."""
        return self.choice[0]

    @property
    def target(self) -> int:
        """The point whose steady state the design regulates to."""
        return self.choice[1]

    @property
    def choice_id(self) -> int:
        """``(point, target)`` as one number (the plans carry it): ``point + n target``."""
        return self.choice[0] + len(self.schedule.V) * self.choice[1]

    def controller_of(self, choice: tuple[int, int]) -> VehicleController:
        """The design of ``choice[0]`` about the steady state of ``choice[1]``, clipping at
        the node's limit (a shallow copy: the design and its QPs are shared)."""
        ctrl = self.controllers[choice[0]]
        out = copy.copy(ctrl)
        if self.config is not None:
            out.config = self.config
        if choice[1] != choice[0]:
            t = self.targets[choice[1]]
            out.lm = LinearModelData(A_d=ctrl.lm.A_d, B_d=ctrl.lm.B_d, x_ss=t.x_ss,
                                     u_ss=t.u_ss, Ts=ctrl.lm.Ts)
        return out

    def core_of(self, choice: tuple[int, int]):
        """The core of ``choice`` (made on first use)."""
        core = self._cores.get(choice)
        if core is None:
            core = self._cores[choice] = self._make_core(self.controller_of(choice))
        return core

    @property
    def current(self):
        return self.core_of(self.choice)

    @property
    def ctrl(self) -> VehicleController:
        return self.current.ctrl

    def select(self, sample: Sample) -> Pick:
        """Apply the rule to a usable sample; switch (bumplessly) when it names another
        choice."""
        pick = self.schedule.pick(sample.speed_request, sample.delta, sample.V)
        self.last_pick = pick
        self.substituted_samples += int(pick.substituted)
        self._switched_now = pick.choice != self.choice
        if self._switched_now:
            old, self.choice = self.choice, pick.choice
            self.switches += 1
            self._carry(self.core_of(old), self.current)
        return pick

    def _carry(self, old, new) -> None:
        raise NotImplementedError

    def _tag(self, res: CommandResult) -> CommandResult:
        res.info['point'] = self.point
        res.info['target'] = self.target
        res.info['switched'] = self._switched_now
        if self.last_pick is not None and self.last_pick.substituted:
            res.info['wanted_point'] = self.last_pick.wanted
        self._switched_now = False
        return res

    def _bracket(self, delta: float, target: int) -> tuple[int, int, float] | None:
        """``(a, b, w)``: the grid neighbours at the target's speed around ``delta`` (both
        with a steady state) and the weight of ``b``; None beyond the row."""
        row = self._rows.get(float(self.schedule.V[target]), ())
        if math.isfinite(delta):
            for (da, a), (db, b) in zip(row, row[1:]):
                if da <= delta <= db:
                    return a, b, (delta - da) / (db - da)
        return None

    def _interpolated(self, field: str, delta: float, target: int) -> np.ndarray:
        """The target point's ``x_ss`` or ``u_ss`` (``field``), interpolated in ``delta``
        between its grid neighbours (:meth:`_bracket`; its own beyond the row), a new array."""
        br = self._bracket(delta, target)
        if br is None:
            return np.array(getattr(self.targets[target], field), dtype=float)
        a, b, w = br
        return ((1.0 - w) * np.asarray(getattr(self.targets[a], field), dtype=float)
                + w * np.asarray(getattr(self.targets[b], field), dtype=float))

    def target_torques(self, delta: float, target: int) -> np.ndarray:
        """The steady-state torques of :meth:`target_state`: the target point's,
        interpolated in ``delta`` like the state (kept within the envelope's torque margin
        of the target point's, so the plans stay within the motor limit)."""
        t = np.asarray(self.targets[target].u_ss, dtype=float)
        m = self.schedule.torque_margin
        return np.clip(self._interpolated('u_ss', delta, target), t - m, t + m)

    def target_state(self, V_ref: float, delta: float, target: int) -> np.ndarray:
        """The steady state a sample regulates to: the target point's, interpolated in
        ``delta`` between the two grid angles around it at the target's speed (both with a
        steady state; none beyond the last), its speed moved to ``V_ref`` and the wheel
        speeds in proportion. The torques stay the target point's."""
        x = self._interpolated('x_ss', delta, target)
        if math.isfinite(V_ref) and V_ref > 0:
            x[3:] *= V_ref / x[0]
            x[0] = V_ref
        return x

    def shift(self, x: np.ndarray, V_ref: float, delta: float, target: int) -> np.ndarray:
        """``x`` as the target's core sees it: ``x - x_ss'`` is its deviation from
        :meth:`target_state` (``x_ss'``) in the core's coordinates about the target's own
        steady state."""
        t = np.asarray(self.targets[target].x_ss, dtype=float)
        return np.asarray(x, dtype=float) - (self.target_state(V_ref, delta, target) - t)

    def relative(self, sample: Sample) -> Sample:
        """The sample as the current core sees it (:meth:`shift`; the applied torques less
        the torque reference's offset :attr:`du_ref`, which this sets)."""
        if not sample.ok:
            return sample
        t = self.target
        self.du_ref = (self.target_torques(sample.delta, t)
                       - np.asarray(self.targets[t].u_ss, dtype=float))
        x = self.shift(sample.x, sample.speed_request, sample.delta, t)
        return dataclasses.replace(sample, V=float(x[0]), beta=float(x[1]),
                                   yaw_rate=float(x[2]), wheel_speeds=tuple(map(float, x[3:])),
                                   efforts=tuple(map(float, sample.u_applied - self.du_ref)))

    def _offset(self, res: CommandResult, wheels) -> CommandResult:
        """The core's command in absolute torques about the interpolated reference."""
        limit = (self.config.torque_limit if self.config is not None
                 else self.ctrl.config.torque_limit)
        res.commands = np.clip(np.asarray(res.commands, dtype=float) + self.du_ref[wheels],
                               -limit, limit)
        return res

    def _attribution(self, ctrl: VehicleController, estimator, j: int, target: int):
        """Node ``j``'s ``xbar_j``, in ``ctrl``'s coordinates about ``target``, of the state
        the current plan was made at (the split maps; a Kalman attribution starts from its
        value-optimal split)."""
        maps = (estimator.maps if isinstance(estimator, SplitAttribution)
                else ctrl.split_maps['value_optimal'])
        x, V_ref, delta = self._plan_x
        return maps[j] @ (self.shift(x, V_ref, delta, target) - ctrl.lm.x_ss)

    def new_run(self) -> None:
        for core in self._cores.values():
            core.new_run()
        self._plan_x = None

    def _make_core(self, ctrl: VehicleController):
        raise NotImplementedError


class ScheduledWheelCore(WheelSampleSteps, _Scheduled):
    """:class:`~dnc_mpc_ros.nodes.sample_logic.WheelControllerCore` over the envelope (the same
    calls; the point is chosen in :meth:`begin_sample` and :meth:`step`)."""

    def __init__(self, controllers: dict[int, VehicleController], schedule: Schedule,
                 initial: int, wheel: str, mode: Mode | str = Mode.DNC, iterations: int = 5,
                 attribution: str | None = None, targets: dict | None = None,
                 config: ControllerConfig | None = None):
        self._args = (wheel, mode, iterations, attribution)
        super().__init__(controllers, schedule, initial, targets, config)
        self._sample: Sample | None = None     # the active sample as it came (not shifted)
        first = self.current
        self.wheel, self.mode, self.j, self.M = first.wheel, first.mode, first.j, first.M
        self.iterations = first.iterations

    def _make_core(self, ctrl: VehicleController) -> WheelControllerCore:
        wheel, mode, iterations, attribution = self._args
        return WheelControllerCore(ctrl, wheel, mode, iterations, attribution=attribution)

    def _carry(self, old: WheelControllerCore, new: WheelControllerCore) -> None:
        j = self.j
        new.new_run()      # forget what new knew from an earlier stay
        new.last_command = old.last_command
        mem = old.node.memory
        if mem.U[j] is not None and self._plan_x is not None:
            U = carry_plan(old.u_ss_j + mem.U[j], [new.u_ss_j], [new.ctrl.du_lower[j]],
                           [new.ctrl.du_upper[j]])
            new.node.commit(self._attribution(new.ctrl, new.estimator, j, self.target), U)

    # the WheelControllerCore interface -------------------------------------------------
    peers = _of_current('peers')
    active = _of_current('active')
    rounds_done = _of_current('rounds_done')
    rounds_left = _of_current('rounds_left')
    plan = _of_current('plan')
    stamp_ns = _of_current('stamp_ns')
    last_command = _of_current('last_command')
    fallbacks = _summed('fallbacks')
    held_samples = _summed('held_samples')
    degraded_samples = _summed('degraded_samples')
    cut_samples = _summed('cut_samples')

    @property
    def u_ss_j(self) -> float:
        """This wheel's torque reference of the sample (absolute plans are about it)."""
        return self.current.u_ss_j + float(self.du_ref[self.j])

    @property
    def u_ref(self) -> np.ndarray:
        """Every wheel's torque reference of the sample (a peer's absolute plan less it is
        that plan in this core's deviation coordinates)."""
        return np.asarray(self.current.ctrl.lm.u_ss, dtype=float) + self.du_ref

    def begin_sample(self, sample: Sample) -> np.ndarray:
        if sample.ok:
            self.select(sample)
        self._sample = sample
        # after a switch coop starts from b's D&C plan: the carried plan is a's
        return self.current.begin_sample(self.relative(sample), from_dnc=self._switched_now)

    def round(self, U_all):
        return self.current.round(U_all)

    def degrade(self, why: str = 'peer missing'):
        return self.current.degrade(why)

    def cut(self, why: str = 'deadline'):
        return self.current.cut(why)

    def finish(self) -> CommandResult:
        sample = self._sample if self.current.sample is not None else None
        res = self.current.finish()
        if not res.held and sample is not None:
            self._plan_x = (sample.x, sample.speed_request, sample.delta)
        return self._tag(self._offset(res, [self.j]))

    def hold(self, sample: Sample) -> CommandResult:
        self._plan_x = None      # the memory moves on by prediction: no measured state for it
        return self._tag(self._offset(self.current.hold(sample), [self.j]))


class ScheduledCentralizedCore(_Scheduled):
    """:class:`~dnc_mpc_ros.nodes.sample_logic.CentralizedControllerCore` over the envelope."""

    def __init__(self, controllers: dict[int, VehicleController], schedule: Schedule,
                 initial: int, attribution: str | None = None, targets: dict | None = None,
                 config: ControllerConfig | None = None):
        self._attribution_kind = attribution
        super().__init__(controllers, schedule, initial, targets, config)

    def _make_core(self, ctrl: VehicleController) -> CentralizedControllerCore:
        return CentralizedControllerCore(ctrl, attribution=self._attribution_kind)

    def _carry(self, old: CentralizedControllerCore, new: CentralizedControllerCore) -> None:
        new.new_run()
        new.last_commands = old.last_commands.copy()
        mem = old.mpc.memory
        if self._plan_x is None or any(U is None for U in mem.U):
            return
        U_abs = np.column_stack([old.u_ss[j] + mem.U[j][:, 0] for j in range(len(mem.U))])
        U_new = carry_plan(U_abs, new.u_ss, new.ctrl.du_lower, new.ctrl.du_upper)
        for j in range(U_new.shape[1]):
            new.mpc.memory.remember(j, self._attribution(new.ctrl, new.estimator, j,
                                                         self.target), U_new[:, j:j + 1])

    last_commands = _of_current('last_commands')
    u_ss = _of_current('u_ss')
    fallbacks = _summed('fallbacks')
    held_samples = _summed('held_samples')

    def step(self, sample: Sample) -> CommandResult:
        if not sample.ok:
            return self.hold(sample, 'rejected input: ' + '; '.join(sample.rejected))
        self.select(sample)
        res = self.current.step(self.relative(sample))
        self._plan_x = None if res.held else (sample.x, sample.speed_request, sample.delta)
        return self._tag(self._offset(res, slice(None)))

    def hold(self, sample: Sample, why: str) -> CommandResult:
        self._plan_x = None
        return self._tag(self._offset(self.current.hold(sample, why), slice(None)))


def initial_point(schedule: Schedule, V: float, delta: float = 0.0) -> int:
    """The point in command before the first sample: the rule at ``(V, delta)`` (e.g. the
    published model's speed, straight ahead)."""
    return schedule.pick(V if math.isfinite(V) and V > 0 else float(schedule.V[0]),
                         delta).index


def envelope_targets(envelope) -> dict[int, LinearModelData]:
    """Every point of ``envelope`` with a steady state: its linear model, by index."""
    return {i: p.lm for i, p in enumerate(envelope.points) if p.lm is not None}
