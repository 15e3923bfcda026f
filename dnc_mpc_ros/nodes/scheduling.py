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

The target's speed follows the driver's request: the core regulates ``x - x_ss'``, ``x_ss'``
the target's steady state with its speed moved to the sample's ``V_ref`` and the wheel
speeds in proportion (:meth:`_Scheduled.speed_shift`), so the car is not pulled to the grid
speed between two grid points.
"""
from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np

from dnc_mpc_ros.modes import Mode
from dnc_mpc_ros.nodes.sample_logic import (
    CentralizedControllerCore,
    CommandResult,
    Sample,
    WheelControllerCore,
)
from dnc_mpc_ros.vehicle_control.controller import (ControllerConfig, LinearModelData,
                                                    SplitAttribution, VehicleController)
from dnc_mpc_ros.vehicle_control.schedule import Pick, Schedule, carry_plan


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
        #: the measured state and speed request the current memory's plan was made at
        self._plan_x: tuple[np.ndarray, float] | None = None
        self._switched_now = False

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

    def speed_shift(self, x: np.ndarray, V_ref: float, target: int) -> np.ndarray:
        """``x`` seen against the target's steady state with its speed moved to ``V_ref``
        (the wheel speeds in proportion, the torques unchanged): the deviation the core
        regulates is ``x - x_ss'`` with ``x_ss'`` that moved steady state, so the speed follows
        the driver's request between the grid's speeds. ``x`` unchanged without a request."""
        x = np.asarray(x, dtype=float)
        if not (math.isfinite(V_ref) and V_ref > 0):
            return x
        t = np.asarray(self.targets[target].x_ss, dtype=float)
        out = x.copy()
        out[0] -= V_ref - t[0]
        out[3:] -= t[3:] * (V_ref / t[0] - 1.0)
        return out

    def relative(self, sample: Sample) -> Sample:
        """The sample as the current core sees it (:meth:`speed_shift`)."""
        if not sample.ok:
            return sample
        x = self.speed_shift(sample.x, sample.speed_request, self.target)
        return dataclasses.replace(sample, V=float(x[0]), wheel_speeds=tuple(map(float, x[3:])))

    def _attribution(self, ctrl: VehicleController, estimator, j: int, target: int):
        """Node ``j``'s ``xbar_j``, in ``ctrl``'s coordinates about ``target``, of the state
        the current plan was made at (the split maps; a Kalman attribution starts from its
        value-optimal split)."""
        maps = (estimator.maps if isinstance(estimator, SplitAttribution)
                else ctrl.split_maps['value_optimal'])
        x, V_ref = self._plan_x
        return maps[j] @ (self.speed_shift(x, V_ref, target) - ctrl.lm.x_ss)

    def new_run(self) -> None:
        for core in self._cores.values():
            core.new_run()
        self._plan_x = None

    def fallback_count(self) -> int:
        return sum(c.fallbacks for c in self._cores.values())

    def held_count(self) -> int:
        return sum(c.held_samples for c in self._cores.values())

    def _make_core(self, ctrl: VehicleController):
        raise NotImplementedError


class ScheduledWheelCore(_Scheduled):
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
    @property
    def peers(self):
        return self.current.peers

    @property
    def active(self) -> bool:
        return self.current.active

    @property
    def rounds_done(self) -> int:
        return self.current.rounds_done

    @property
    def rounds_left(self) -> int:
        return self.current.rounds_left

    @property
    def plan(self):
        return self.current.plan

    @property
    def stamp_ns(self) -> int:
        return self.current.stamp_ns

    @property
    def u_ss_j(self) -> float:
        return self.current.u_ss_j

    @property
    def last_command(self) -> float:
        return self.current.last_command

    @property
    def fallbacks(self) -> int:
        return self.fallback_count()

    @property
    def held_samples(self) -> int:
        return self.held_count()

    @property
    def degraded_samples(self) -> int:
        return sum(c.degraded_samples for c in self._cores.values())

    @property
    def cut_samples(self) -> int:
        return sum(c.cut_samples for c in self._cores.values())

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
            self._plan_x = (sample.x, sample.speed_request)
        return self._tag(res)

    def step(self, sample: Sample) -> CommandResult:
        if not sample.ok:
            return self.hold(sample)
        self.begin_sample(sample)
        if self.rounds_left:
            self.degrade('no peers')
        return self.finish()

    def hold(self, sample: Sample) -> CommandResult:
        self._plan_x = None      # the memory moves on by prediction: no measured state for it
        return self._tag(self.current.hold(sample))

    def abandon(self, why: str) -> CommandResult | None:
        if not self.current.active:
            return None
        self.cut(why)
        return self.finish()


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

    @property
    def last_commands(self) -> np.ndarray:
        return self.current.last_commands

    @property
    def u_ss(self) -> np.ndarray:
        return self.current.u_ss

    @property
    def fallbacks(self) -> int:
        return self.fallback_count()

    @property
    def held_samples(self) -> int:
        return self.held_count()

    def step(self, sample: Sample) -> CommandResult:
        if not sample.ok:
            return self.hold(sample, 'rejected input: ' + '; '.join(sample.rejected))
        self.select(sample)
        res = self.current.step(self.relative(sample))
        self._plan_x = None if res.held else (sample.x, sample.speed_request)
        return self._tag(res)

    def hold(self, sample: Sample, why: str) -> CommandResult:
        self._plan_x = None
        return self._tag(self.current.hold(sample, why))


def initial_point(schedule: Schedule, V: float, delta: float = 0.0) -> int:
    """The point in command before the first sample: the rule at ``(V, delta)`` (e.g. the
    published model's speed, straight ahead)."""
    return schedule.pick(V if math.isfinite(V) and V > 0 else float(schedule.V[0]),
                         delta).index


def envelope_targets(envelope) -> dict[int, LinearModelData]:
    """Every point of ``envelope`` with a steady state: its linear model, by index."""
    return {i: p.lm for i, p in enumerate(envelope.points) if p.lm is not None}
