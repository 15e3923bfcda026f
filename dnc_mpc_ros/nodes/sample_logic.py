"""The controller nodes' per-sample logic, without rclpy (unit-testable).

- :class:`SampleGate`: pairs the four state topics (``vehicle/velocity``, ``vehicle/sideslip``,
  ``vehicle/yaw_rate``, ``vehicle/wheel_states``) **by stamp**, exactly: a set is released when
  every topic holds a message of one stamp. A message whose stamp was already answered (a
  duplicate or a replay), one repeating a topic of a pending stamp, one from the future (ahead
  of the simulation clock) is ignored and counted; a pending set older than the one released
  can never complete (a member was lost) and is dropped and counted. Messages that fail the
  structural or the plausibility check (:class:`Plausibility`) occupy their slot as rejected,
  so the set still completes and the node answers that sample with a safe command.
- :class:`WheelControllerCore`: node ``j``'s side of one sample: attribution, the plan (D&C
  eq. (25) ``local``, or cooperative rounds across message exchanges), the command
  ``clip(u_ss_j + U_j(0), +-limit)``. The per-round API (:meth:`~WheelControllerCore.begin_sample`,
  :meth:`~WheelControllerCore.round`, :meth:`~WheelControllerCore.finish`,
  :meth:`~WheelControllerCore.degrade`) is the one
  :class:`~dnc_mpc_ros.core.solvers.CooperativeMPC` runs in one process, so the numbers are
  identical. :meth:`~WheelControllerCore.finish` may be called after any round (a deadline):
  the latest iterate is applied (anytime D&C: every iterate is feasible, because ``xbar_j`` is
  driven by ``u_j`` alone).
- :class:`PlanBuffer`: the peers' plans of each (sample stamp, round);
  :func:`check_peer_plan`: what a peer's plan may hold.
- :func:`linear_model_of`, :func:`model_arrays`, :func:`same_model`: the latched linear model
  topic by topic (:data:`LINEAR_MODEL_SHAPES`).
- :class:`CentralizedControllerCore`: one :class:`~dnc_mpc_ros.core.solvers.CentralizedMPC`
  for all four torques.
"""
from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from dnc_mpc_ros.core.solvers import CentralizedMPC, CooperativeNode, NodePlan
from dnc_mpc_ros.interface import (
    STATE_TOPICS,
    TOPIC_LM_A,
    TOPIC_LM_B,
    TOPIC_LM_TS,
    TOPIC_LM_U_SS,
    TOPIC_LM_X_SS,
    TOPIC_SIDESLIP,
    TOPIC_SPEED_REQUEST,
    TOPIC_STEERING,
    TOPIC_VELOCITY,
    TOPIC_WHEEL_STATES,
    TOPIC_YAW_RATE,
    WHEELS,
    check_wheel,
)
from dnc_mpc_ros.modes import NODE_MODES, Mode
from dnc_mpc_ros.ros_common.messages import InputRejected
from dnc_mpc_ros.vehicle_control.controller import (
    ControllerConfig,
    LinearModelData,
    SplitAttribution,
    VehicleController,
)

#: The input topics of a sample, in the order the simulator publishes them.
INPUT_TOPICS: tuple[str, ...] = STATE_TOPICS
#: The driver's inputs a scheduled controller pairs with the states (the simulator publishes
#: them before the states of each sample)
DRIVER_TOPICS: tuple[str, ...] = (TOPIC_STEERING, TOPIC_SPEED_REQUEST)
#: a state set this many sample times ahead of the simulation clock is "from the future"
FUTURE_SAMPLES = 3
#: pending (incomplete) stamps kept at most; older ones are dropped and counted
MAX_PENDING = 8

__all__ = ['InputRejected', 'SampleGate', 'Sample', 'Plausibility', 'PlanBuffer',
           'WheelControllerCore', 'WheelSampleSteps', 'CentralizedControllerCore',
           'CommandResult',
           'INPUT_TOPICS', 'DRIVER_TOPICS', 'LINEAR_MODEL_SHAPES', 'check_peer_plan',
           'linear_model_of', 'model_arrays', 'same_model']


# ====================================================================== inputs
@dataclass(frozen=True)
class Sample:
    """One consistent set of the four input topics, all of stamp ``stamp_ns``.

    Attributes:
        index: count of complete sets released by the gate (0-based).
        stamp_ns: the sample's stamp (sim time, integer ns).
        rejected: reasons of the rejected members (empty when every message was valid); the
            numeric fields are then meaningless.
    """

    index: int
    stamp_ns: int
    V: float = math.nan
    beta: float = math.nan
    yaw_rate: float = math.nan
    wheel_speeds: tuple[float, ...] = ()
    efforts: tuple[float, ...] = ()
    rejected: tuple[str, ...] = ()
    #: the driver's inputs of the stamp (NaN unless the gate pairs :data:`DRIVER_TOPICS`)
    delta: float = math.nan
    speed_request: float = math.nan

    @property
    def ok(self) -> bool:
        return not self.rejected

    @property
    def x(self) -> np.ndarray:
        """The measured state ``[V, beta, yaw_rate, w_fl, w_fr, w_rl, w_rr]``."""
        return np.array([self.V, self.beta, self.yaw_rate, *self.wheel_speeds], dtype=float)

    @property
    def u_applied(self) -> np.ndarray:
        """The torques applied over the previous sample (bus), N m."""
        return np.array(self.efforts, dtype=float)


class Plausibility:
    """The physical ranges of the inputs (``plausible_*`` in ``config/controller.yaml``).

    :meth:`check` raises :class:`InputRejected` naming the topic and the field for a value
    outside its range; it is applied to every state message before it enters a set.
    """

    def __init__(self, cfg: ControllerConfig):
        self.ranges = {
            TOPIC_VELOCITY: ('twist.linear.x (V, m/s)', cfg.plausible_speed),
            TOPIC_SIDESLIP: ('vector.z (beta, rad)', cfg.plausible_sideslip),
            TOPIC_YAW_RATE: ('twist.angular.z (yaw rate, rad/s)', cfg.plausible_yaw_rate),
            TOPIC_STEERING: ('position[0] (delta, rad)', (-math.pi / 2, math.pi / 2)),
            TOPIC_SPEED_REQUEST: ('twist.linear.x (V_ref, m/s)', cfg.plausible_speed),
        }
        self.wheel_speed = tuple(cfg.plausible_wheel_speed)
        # the simulator clamps to the limit; anything beyond it was not applied by a motor
        self.effort_limit = float(cfg.torque_limit) * (1.0 + 1e-9)

    def check(self, topic: str, value) -> None:
        if topic == TOPIC_WHEEL_STATES:
            speeds, efforts = value
            lo, hi = self.wheel_speed
            for i, w in enumerate(speeds):
                if not lo <= w <= hi:
                    raise InputRejected(f'{topic}: velocity[{i}] = {w:g} rad/s outside the '
                                        f'plausible range [{lo:g}, {hi:g}]')
            for i, e in enumerate(efforts):
                if abs(e) > self.effort_limit:
                    raise InputRejected(f'{topic}: effort[{i}] = {e:g} N m beyond the torque '
                                        f'limit {self.effort_limit:g}')
            return
        name, (lo, hi) = self.ranges[topic]
        if not lo <= value <= hi:
            raise InputRejected(f'{topic}: {name} = {value:g} outside the plausible range '
                                f'[{lo:g}, {hi:g}]')


#: the reason of a set released as rejected for an integrity conflict
CONFLICT = 'integrity conflict'


def same_value(a, b) -> bool:
    """Two parsed input values (floats, or ``(speeds, efforts)``) are equal."""
    try:
        return bool(np.array_equal(np.asarray(a, dtype=float), np.asarray(b, dtype=float)))
    except (TypeError, ValueError):
        return a == b


class SampleGate:
    """The four state topics paired by stamp, one complete :class:`Sample` per stamp.

    Invariant: a released sample holds exactly one message of each topic, all of one stamp,
    and stamps are released in increasing order, each at most once.

    Integrity: a second message for a pending (topic, stamp) that differs from the first is a
    *conflict*: the set is released as rejected (the node answers it as a missing sample),
    never with the first value kept silently; one that differs from a released set's value
    is a conflict too (counted, the sample was answered already). A valid message takes the
    slot of a rejected one (a rejected message never keeps a valid one out); the same message
    again is a duplicate.

    Args:
        topics: the topics of a set.
        sample_time_ns: Ts in ns (for the future check).
        plausibility: applied to every value (None: structure only).
    """

    def __init__(self, topics: Sequence[str] = INPUT_TOPICS, sample_time_ns: int = 100_000_000,
                 plausibility: Plausibility | None = None):
        if sample_time_ns <= 0:
            raise ValueError(f'sample_time_ns must be > 0, got {sample_time_ns}')
        self.topics = tuple(topics)
        self.sample_time_ns = int(sample_time_ns)
        self.plausibility = plausibility
        self._pending: dict[int, dict[str, tuple[object, str | None]]] = {}
        # the last stale messages, offered again if the clock shows a new run (observe_clock)
        self._recent_stale: deque = deque(maxlen=2 * len(self.topics))
        self.clock_ns = 0                 # latest simulation time seen on /clock
        self.last_released: int | None = None
        self.samples = 0                  # complete sets released
        self.stale = 0                    # stamp already answered (duplicate set, replay)
        self.duplicates = 0               # a topic repeated for a pending stamp
        self.future = 0                   # stamp ahead of the simulation clock
        self.incomplete = 0               # pending sets dropped: a member never came
        self.off_grid = 0                 # stamp not a multiple of the sample time
        self.rejected_inputs = 0          # messages failing the structural/plausibility check
        self.conflicts = 0                # two different messages for one (topic, stamp)
        self.replaced_rejected = 0        # valid messages that took a rejected one's slot
        self.last_reject: str = ''
        self.last_ignored: str = ''
        self.last_conflict: str = ''
        self._released_values: dict[str, object] = {}   # of the last released set

    @property
    def ignored(self) -> int:
        """Messages ignored (stale, duplicate, future)."""
        return self.stale + self.duplicates + self.future

    @property
    def pending_stamps(self) -> tuple[int, ...]:
        """The stamps (ns) of the incomplete sets held, oldest first (at most
        :data:`MAX_PENDING`)."""
        return tuple(sorted(self._pending))

    def reset(self) -> None:
        """Forget everything about the current run (the simulation clock went back)."""
        self._pending.clear()
        self._recent_stale.clear()
        self.clock_ns = 0
        self.last_released = None

    def future_horizon(self) -> int:
        """The latest stamp accepted now: FUTURE_SAMPLES sample times past the simulation
        clock (or the last sample answered, when that is later), ns."""
        return (max(self.clock_ns, self.last_released or 0)
                + FUTURE_SAMPLES * self.sample_time_ns)

    def observe_clock(self, ns: int) -> tuple[bool, list[Sample]]:
        """The latest ``/clock``: ``(went_back, samples)``. When the clock went backwards (the
        simulator restarted: a new run) the gate resets, and the recent messages it had
        ignored as stale are offered again: a new run's first messages may arrive before the
        ``/clock`` that tells of it (separate topics are not ordered). ``samples`` are the
        sets those complete."""
        ns = int(ns)
        went_back = ns < self.clock_ns
        if not went_back:
            self.clock_ns = ns
            return False, []
        recent = list(self._recent_stale)
        self.reset()
        self.clock_ns = ns
        out = []
        for topic, stamp_ns, value, reason in recent:
            sample = self.offer(topic, stamp_ns, value, reason)
            if sample is not None:
                out.append(sample)
        return True, out

    def offer(self, topic: str, stamp_ns: int, value=None, reason: str | None = None
              ) -> Sample | None:
        """Store one message; return the :class:`Sample` when its set is complete.

        Args:
            topic: one of :attr:`topics`.
            stamp_ns: the message's header stamp, ns.
            value: a float, or ``(speeds, efforts)`` for ``vehicle/wheel_states``.
            reason: why the message was already rejected by its parser (``value`` unused).
        """
        if topic not in self.topics:
            raise KeyError(f'SampleGate: unknown topic {topic!r}')
        stamp_ns = int(stamp_ns)
        if self.last_released is not None and stamp_ns <= self.last_released:
            if (stamp_ns == self.last_released and reason is None
                    and topic in self._released_values
                    and not same_value(self._released_values[topic], value)):
                self.conflicts += 1
                self.last_conflict = (f'{topic}: a second, different message for stamp '
                                      f'{stamp_ns * 1e-9:.3f} s, already answered')
            self.stale += 1
            self._recent_stale.append((topic, stamp_ns, value, reason))
            self.last_ignored = (f'{topic}: stamp {stamp_ns * 1e-9:.3f} s already answered '
                                 f'(latest {self.last_released * 1e-9:.3f} s)')
            return None
        if stamp_ns % self.sample_time_ns:
            # the simulator stamps t_k = k Ts exactly: anything else never pairs, and a
            # flood of such stamps must not fill the pending sets
            self.off_grid += 1
            self.last_ignored = (f'{topic}: stamp {stamp_ns} ns is not a multiple of the '
                                 f'sample time ({self.sample_time_ns} ns)')
            return None
        if stamp_ns > self.future_horizon():
            self.future += 1
            self.last_ignored = (f'{topic}: stamp {stamp_ns * 1e-9:.3f} s is ahead of the '
                                 f'simulation clock ({self.clock_ns * 1e-9:.3f} s)')
            return None
        slots = self._pending.get(stamp_ns)
        if slots is None:
            if len(self._pending) >= MAX_PENDING:
                # full (a flood of stamps): drop a set behind the clock first (the simulator
                # has moved past it), the oldest; else the one farthest ahead, never the one
                # the simulator is waiting for (at the clock)
                behind = [s for s in self._pending if s < self.clock_ns]
                victim = min(behind) if behind else max(self._pending)
                self.incomplete += 1
                if not behind and stamp_ns > victim:
                    return None
                del self._pending[victim]
            slots = self._pending[stamp_ns] = {}
        if reason is None and self.plausibility is not None:
            try:
                self.plausibility.check(topic, value)
            except InputRejected as exc:
                reason = str(exc)
        if topic in slots:
            old_value, old_reason = slots[topic]
            at = f'stamp {stamp_ns * 1e-9:.3f} s'
            if old_reason is None and reason is None and not same_value(old_value, value):
                self.conflicts += 1
                self.last_conflict = f'{topic}: two different messages for {at}'
                slots[topic] = (old_value, f'{CONFLICT}: {self.last_conflict}')
                return None
            if old_reason is None or reason is not None or old_reason.startswith(CONFLICT):
                self.duplicates += 1
                self.last_ignored = f'{topic}: a second message for {at}'
                return None
            self.replaced_rejected += 1      # a valid message after a rejected one
        elif reason is not None:
            self.rejected_inputs += 1
            self.last_reject = reason
        slots[topic] = (value, reason)
        if len(slots) < len(self.topics):
            return None
        return self._release(stamp_ns)

    def _release(self, stamp_ns: int) -> Sample:
        slots = self._pending.pop(stamp_ns)
        for old in [s for s in self._pending if s < stamp_ns]:
            del self._pending[old]       # can never complete now: a member was lost
            self.incomplete += 1
        self.last_released = stamp_ns
        self._released_values = {t: v for t, (v, r) in slots.items() if r is None}
        index = self.samples
        self.samples += 1
        rejected = tuple(r for _, r in slots.values() if r is not None)
        if rejected:
            return Sample(index=index, stamp_ns=stamp_ns, rejected=rejected)
        speeds, efforts = slots[TOPIC_WHEEL_STATES][0]
        nan = (math.nan, None)
        return Sample(index=index, stamp_ns=stamp_ns, V=slots[TOPIC_VELOCITY][0],
                      beta=slots[TOPIC_SIDESLIP][0], yaw_rate=slots[TOPIC_YAW_RATE][0],
                      wheel_speeds=tuple(speeds), efforts=tuple(efforts),
                      delta=slots.get(TOPIC_STEERING, nan)[0],
                      speed_request=slots.get(TOPIC_SPEED_REQUEST, nan)[0])

    def counters(self) -> dict[str, int]:
        return {'samples': self.samples, 'stale': self.stale, 'duplicates': self.duplicates,
                'future': self.future, 'incomplete': self.incomplete, 'off_grid': self.off_grid,
                'rejected_inputs': self.rejected_inputs, 'input_conflicts': self.conflicts,
                'replaced_rejected': self.replaced_rejected}


# ====================================================================== plans on the wire
class PlanBuffer:
    """The peers' plans by (sample stamp, round): a round is complete when all peers' arrived.

    Plans of older samples are pruned when a sample begins; plans of samples not begun yet are
    kept (a faster peer may send its round-0 plan before this node's inputs are complete). A
    second plan of one peer for one (stamp, round) is ignored and counted.
    """

    def __init__(self, peers: Sequence[int], max_tags: int = 4):
        self.peers = tuple(peers)
        self.max_tags = max_tags
        self.duplicates = 0
        self._plans: dict[tuple[int, int], dict[int, np.ndarray]] = {}

    def add(self, peer: int, stamp_ns: int, round_index: int, U: np.ndarray) -> bool:
        """Store a plan; False (counted) for a duplicate."""
        if peer not in self.peers:
            raise KeyError(f'PlanBuffer: {peer} is not a peer')
        got = self._plans.setdefault((int(stamp_ns), int(round_index)), {})
        if peer in got:
            self.duplicates += 1
            return False
        got[peer] = np.asarray(U)
        tags = sorted({t for t, _ in self._plans})
        for t in tags[:-self.max_tags]:      # bound the memory if tags never match
            self.discard(lambda tag, t=t: tag == t)
        return True

    def complete(self, stamp_ns: int, round_index: int) -> dict[int, np.ndarray] | None:
        got = self._plans.get((int(stamp_ns), int(round_index)), {})
        return dict(got) if all(p in got for p in self.peers) else None

    def missing(self, stamp_ns: int, round_index: int) -> tuple[int, ...]:
        got = self._plans.get((int(stamp_ns), int(round_index)), {})
        return tuple(p for p in self.peers if p not in got)

    def begin(self, stamp_ns: int) -> None:
        """A new sample: drop the plans of older samples."""
        self.discard(lambda tag: tag < stamp_ns)

    def clear(self) -> None:
        self._plans.clear()

    def discard(self, pred) -> None:
        for key in [k for k in self._plans if pred(k[0])]:
            del self._plans[key]


def check_peer_plan(topic: str, stamp_ns: int, round_index: int, torques: np.ndarray,
                    iterations: int, horizon_ns: int, limit: float) -> None:
    """A peer's plan, read from ``topic``, that this node may use: its round below
    ``iterations`` (the last iterate is never sent), its stamp not beyond ``horizon_ns`` (the
    simulation clock's future horizon), its torques within ``limit``; else
    :class:`InputRejected` saying which."""
    if round_index >= iterations:
        raise InputRejected(f'{topic}: iterate {round_index} beyond {iterations - 1}')
    if stamp_ns > horizon_ns:
        raise InputRejected(f'{topic}: stamp {stamp_ns * 1e-9:.3f} s is ahead of the '
                            'simulation clock')
    worst = float(np.max(np.abs(torques)))
    if worst > limit * (1.0 + 1e-9):
        raise InputRejected(f'{topic}: planned torque {worst:g} N m beyond the torque '
                            f'limit {limit:g}')


# ====================================================================== the linear model
#: Shapes of the latched linear-model topics (7 states, 4 inputs, Ts as a 1-vector).
LINEAR_MODEL_SHAPES: dict[str, tuple[int, ...]] = {
    TOPIC_LM_A: (7, 7), TOPIC_LM_B: (7, 4), TOPIC_LM_X_SS: (7,), TOPIC_LM_U_SS: (4,),
    TOPIC_LM_TS: (1,)}


def linear_model_of(arrays: dict[str, np.ndarray]) -> LinearModelData:
    """The linear model from the arrays of its five topics (:data:`LINEAR_MODEL_SHAPES`)."""
    return LinearModelData(A_d=arrays[TOPIC_LM_A], B_d=arrays[TOPIC_LM_B],
                           x_ss=arrays[TOPIC_LM_X_SS], u_ss=arrays[TOPIC_LM_U_SS],
                           Ts=float(arrays[TOPIC_LM_TS][0]))


def model_arrays(lm: LinearModelData) -> dict[str, np.ndarray]:
    """The arrays of ``lm`` by linear-model topic, as they are published (Ts a 1-vector)."""
    return {TOPIC_LM_A: lm.A_d, TOPIC_LM_B: lm.B_d, TOPIC_LM_X_SS: lm.x_ss,
            TOPIC_LM_U_SS: lm.u_ss, TOPIC_LM_TS: np.array([lm.Ts])}


def same_model(a: LinearModelData, b: LinearModelData) -> bool:
    """``a`` and ``b`` hold exactly the same numbers."""
    return (np.array_equal(a.A_d, b.A_d) and np.array_equal(a.B_d, b.B_d)
            and np.array_equal(a.x_ss, b.x_ss) and np.array_equal(a.u_ss, b.u_ss)
            and float(a.Ts) == float(b.Ts))


# ====================================================================== wheel core
@dataclass
class CommandResult:
    """The outcome of one sample of one node.

    Attributes:
        commands: torques to publish, N m (one for a wheel node, four for the centralized).
        status: the last solve's status, or why the command is a safe one.
        solve_time: the node's solver wall time this sample, s (sum over its solves).
        iterations: cooperative iterations completed.
        fallback: the plan is a fallback (failed solve).
        held: the sample had no usable measurement: the shifted plan, or the last command.
        degraded: an iterative sample fell back to the no-iteration D&C plan.
        cut: an iterative sample stopped before its last round (deadline): the latest iterate.
    """

    commands: np.ndarray
    status: str
    solve_time: float = 0.0
    iterations: int = 0
    fallback: bool = False
    held: bool = False
    degraded: bool = False
    cut: bool = False
    stamp_ns: int = 0
    index: int = -1
    info: dict = field(default_factory=dict)


def clip_command(u_ss, du, limit: float):
    """The absolute torque command(s) ``clip(u_ss + du, +-limit)``, N m."""
    return np.clip(np.asarray(u_ss, dtype=float) + du, -limit, limit)


def deviations(ctrl: VehicleController, sample: Sample) -> tuple[np.ndarray, np.ndarray]:
    """``dx = x - x_ss``, ``du_applied = effort - u_ss`` (the bus torques)."""
    return sample.x - ctrl.lm.x_ss, sample.u_applied - ctrl.lm.u_ss


@dataclass
class _Active:
    """The per-sample state of a wheel node between :meth:`begin_sample` and :meth:`finish`."""

    sample: Sample
    parts: list                         # xbar_j of every node this node knows (None if not)
    U: np.ndarray                       # the current plan U_j (N, m_j)
    status: str
    init: str                           # 'dnc' or 'shifted'
    state_term: np.ndarray | None       # coupling vector terms fixed within the sample
    rounds: int = 0
    times: list = field(default_factory=list)
    degraded: bool = False
    cut: bool = False                   # stopped before its last round (deadline)
    dnc: NodePlan | None = None         # the eq. (25) `local` plan of this sample, once computed


class WheelSampleSteps:
    """A whole sample, and an active one ended early, in terms of a wheel core's interface
    (``begin_sample``, ``rounds_left``, ``degrade``, ``cut``, ``finish``, ``hold``,
    ``active``): :class:`WheelControllerCore` and the scheduled one share them."""

    def step(self, sample: Sample) -> CommandResult:
        """A whole sample without peers: eq. (25) ``local`` in ``'dnc'`` mode (or a rejected
        sample)."""
        if not sample.ok:
            return self.hold(sample)
        self.begin_sample(sample)
        if self.rounds_left:
            self.degrade('no peers')
        return self.finish()

    def abandon(self, why: str) -> CommandResult | None:
        """Finish an active sample with the best plan it has (e.g. superseded); None if idle."""
        if not self.active:
            return None
        self.cut(why)
        return self.finish()


class WheelControllerCore(WheelSampleSteps):
    """Node ``j``'s per-sample logic (one wheel).

    Per sample: :meth:`begin_sample` (attribution and initial plan) -> up to ``iterations``
    times :meth:`round` with the peers' plans (iterative modes) -> :meth:`finish` (command,
    commit). :meth:`degrade` at any point replaces the plan with this sample's no-iteration D&C
    plan. :meth:`hold` answers a rejected sample with a safe command. For ``'dnc'``,
    :meth:`step` does it all.

    Args:
        ctrl: the designed controller (shared read-only; this core builds its own QP).
        wheel: one of :data:`~dnc_mpc_ros.interface.WHEELS`.
        mode: ``'dnc'`` (eq. (25) ``local``, needs only ``xbar_j``), ``'dnc_iter'`` (iterations from
            the D&C plan) or ``'coop'`` (iterations from the shifted previous plan).
        iterations: cooperative iterations per sample (iterative modes).
        attribution: estimator kind (default ``ctrl.config.attribution``).
    """

    def __init__(self, ctrl: VehicleController, wheel: str, mode: Mode | str = Mode.DNC,
                 iterations: int = 5, attribution: str | None = None):
        check_wheel(wheel)
        mode = Mode.parse(mode, "parameter 'mode'", NODE_MODES)
        if int(iterations) < 0:
            raise ValueError(f"parameter 'iterations' must be >= 0; got {iterations}")
        self.ctrl, self.wheel, self.mode = ctrl, wheel, mode
        self.j = WHEELS.index(wheel)
        self.M = ctrl.design.M
        self.iterations = mode.iterations_of(iterations)
        self.node = CooperativeNode(ctrl.design, self.j, 1.0 / self.M,
                                    settings=ctrl.config.solver_settings)
        self.estimator = ctrl.make_estimator(attribution)
        self.limit = float(ctrl.config.torque_limit)
        self.u_ss_j = float(ctrl.lm.u_ss[self.j])
        #: the command held when nothing better exists: the steady-state torque at first
        self.last_command = float(clip_command(self.u_ss_j, 0.0, self.limit))
        self.fallbacks = 0
        self.degraded_samples = 0
        self.held_samples = 0
        self.cut_samples = 0
        self._active: _Active | None = None

    @property
    def peers(self) -> tuple[int, ...]:
        return tuple(l for l in range(self.M) if l != self.j)

    @property
    def active(self) -> bool:
        """A sample is begun and not finished."""
        return self._active is not None

    @property
    def rounds_done(self) -> int:
        return self._active.rounds if self._active else 0

    @property
    def solves_this_sample(self) -> int:
        """How many QPs the active sample has solved so far (0 when none is active)."""
        return len(self._active.times) if self._active else 0

    @property
    def rounds_left(self) -> int:
        if not self._active or self._active.degraded:
            return 0
        return self.iterations - self._active.rounds

    @property
    def plan(self) -> np.ndarray:
        """The current ``U_j`` of the active sample, ``(N, m_j)``."""
        return self._active.U

    @property
    def stamp_ns(self) -> int:
        return self._active.sample.stamp_ns

    @property
    def u_ref(self) -> np.ndarray:
        """Every wheel's steady-state torque: a peer's absolute plan less it is that plan in
        this core's deviation coordinates."""
        return np.asarray(self.ctrl.lm.u_ss, dtype=float)

    @property
    def sample(self) -> Sample | None:
        """The active sample (None when idle)."""
        return self._active.sample if self._active else None

    def begin_sample(self, sample: Sample, from_dnc: bool = False) -> np.ndarray:
        """Attribute the measured deviation and compute the initial plan ``U_j`` (in
        ``'coop'`` the shifted previous plan, unless ``from_dnc``: then the D&C plan)."""
        if not sample.ok:
            raise ValueError(f'begin_sample: rejected sample ({"; ".join(sample.rejected)})')
        dx, du = deviations(self.ctrl, sample)
        if self.mode is Mode.DNC and isinstance(self.estimator, SplitAttribution):
            # eq. (25) `local` needs only xbar_j: apply this node's row block of the split
            parts = [None] * self.M
            parts[self.j] = self.estimator.node(self.j, dx)
        else:
            parts = self.estimator.update(dx, du)
        # the coupling terms are fixed within the sample: once, not once per round
        a = _Active(sample=sample, parts=parts, U=None, status='', init='',
                    state_term=self.node.state_term(parts) if self.mode is not Mode.DNC else None)
        self._active = a
        if self.mode is Mode.COOP and self.node.has_previous_plan() and not from_dnc:
            a.U, a.status, a.init = self.node.shifted_plan(), 'shifted plan', 'shifted'
        else:
            a.U = self._dnc_plan()
            a.status, a.init = a.dnc.status, 'dnc'
        return a.U

    def _dnc_plan(self) -> np.ndarray:
        a = self._active
        if a.dnc is None:
            a.dnc = self.node.dnc_plan(a.parts[self.j])
            a.times.append(a.dnc.solve_time)
        return a.dnc.U

    def round(self, U_all: Sequence[np.ndarray | None]) -> np.ndarray:
        """One cooperative iteration with the peers' current plans (``U_all[j]`` is ignored:
        this node's own plan is used)."""
        a = self._active
        if a is None or self.rounds_left <= 0:
            raise RuntimeError('round: no iteration pending')
        U = [np.asarray(a.U if l == self.j else U_all[l], dtype=float) for l in range(self.M)]
        step = self.node.iterate(a.parts, U, a.state_term)
        a.U, a.status = step.U, step.status
        a.times.append(step.solve_time)
        a.rounds += 1
        return step.U

    def degrade(self, why: str = 'peer missing') -> np.ndarray:
        """Use this sample's no-iteration D&C plan (the paper: switching keeps stability)."""
        a = self._active
        if a is None:
            raise RuntimeError('degrade: no active sample')
        if not a.degraded:
            a.U = self._dnc_plan()
            a.status = f'degraded to D&C ({why}): {a.dnc.status}'
            a.degraded = True
        return a.U

    def cut(self, why: str = 'deadline') -> np.ndarray:
        """Stop iterating (a deadline): keep the latest iterate. Every iterate is feasible,
        the first one too (the D&C plan, or in ``'coop'`` the shifted previous plan, feasible
        for the nominal model), and nothing more is solved after the deadline."""
        a = self._active
        if a is None:
            raise RuntimeError('cut: no active sample')
        if self.rounds_left > 0:
            a.status = f'{why}: latest iterate after {a.rounds} of {self.iterations} ' \
                       f'iterations ({a.status})'
            a.cut = True
        return a.U

    def finish(self) -> CommandResult:
        """The command ``clip(u_ss_j + U_j(0), +-limit)``; commit the plan for the next sample."""
        a, self._active = self._active, None
        if a is None:
            raise RuntimeError('finish: no active sample')
        cut = a.cut
        sample = a.sample
        U = np.asarray(a.U, dtype=float)
        solve_time = float(sum(a.times))
        fallback = bool(a.dnc is not None and a.dnc.fallback and (a.init == 'dnc' or a.degraded))
        if not np.all(np.isfinite(U)):
            res = self._held(sample, f'non-finite plan ({a.status})')
            res.solve_time = solve_time
            return res
        cmd = float(clip_command(self.u_ss_j, U[0, 0], self.limit))
        self.node.commit(a.parts[self.j], U)
        self.last_command = cmd
        self.fallbacks += int(fallback)
        self.degraded_samples += int(a.degraded)
        self.cut_samples += int(cut)
        return CommandResult(commands=np.array([cmd]), status=a.status,
                             solve_time=solve_time, iterations=a.rounds, fallback=fallback,
                             degraded=a.degraded, cut=cut, stamp_ns=sample.stamp_ns,
                             index=sample.index, info={'init': a.init, 'plan': U})

    def hold(self, sample: Sample) -> CommandResult:
        """A rejected sample: the shifted previous plan (feasible for the nominal model), else
        the last command."""
        return self._held(sample, 'rejected input: ' + '; '.join(sample.rejected))

    def new_run(self) -> None:
        """The simulator restarted: drop the sample in work, the plan memory (warm starts,
        fallbacks) and the estimator's state."""
        self._active = None
        self.node.reset()
        self.estimator.reset()

    def _held(self, sample: Sample, why: str) -> CommandResult:
        self.held_samples += 1
        self.estimator.reset()   # a skipped sample breaks the Kalman prediction chain
        U = self.node.coast()
        if U is not None and np.all(np.isfinite(U)):
            cmd = float(clip_command(self.u_ss_j, U[0, 0], self.limit))
            self.last_command = cmd
            return CommandResult(commands=np.array([cmd]), held=True,
                                 status=f'shifted previous plan: {why}',
                                 stamp_ns=sample.stamp_ns, index=sample.index)
        # no plan to shift: never a mis-shifted fallback later either
        self.node.reset()
        return CommandResult(commands=np.array([self.last_command]),
                             status=f'holding last command: {why}', held=True,
                             stamp_ns=sample.stamp_ns, index=sample.index)


# ====================================================================== centralized core
class CentralizedControllerCore:
    """All four torques from one :class:`~dnc_mpc_ros.core.solvers.CentralizedMPC`."""

    def __init__(self, ctrl: VehicleController, attribution: str | None = None):
        self.ctrl = ctrl
        self.mpc = CentralizedMPC(ctrl.design, ctrl.config.solver_settings)
        self.estimator = ctrl.make_estimator(attribution)
        self.limit = float(ctrl.config.torque_limit)
        self.u_ss = np.asarray(ctrl.lm.u_ss, dtype=float)
        self.last_commands = clip_command(self.u_ss, 0.0, self.limit)
        self.fallbacks = 0
        self.held_samples = 0

    def step(self, sample: Sample) -> CommandResult:
        if not sample.ok:
            return self._held(sample, 'rejected input: ' + '; '.join(sample.rejected))
        dx, du = deviations(self.ctrl, sample)
        parts = self.estimator.update(dx, du)
        t0 = time.perf_counter()
        res = self.mpc.step(np.concatenate(parts))
        solve_time = float(sum(sum(t) for t in res.node_times))
        u0 = res.u0
        if not np.all(np.isfinite(u0)):
            out = self._held(sample, f'non-finite plan ({res.status[0]})')
            out.solve_time = solve_time
            return out
        cmds = clip_command(self.u_ss, u0, self.limit)
        self.last_commands = cmds
        fb = bool(any(res.fallback))
        self.fallbacks += int(fb)
        return CommandResult(commands=cmds, status=res.status[0], solve_time=solve_time,
                             fallback=fb, stamp_ns=sample.stamp_ns, index=sample.index,
                             info={'step_time': time.perf_counter() - t0})

    def new_run(self) -> None:
        """The simulator restarted: forget the plan memory and the estimator's state."""
        self.mpc.reset()
        self.estimator.reset()

    def hold(self, sample: Sample, why: str) -> CommandResult:
        """A sample without a usable measurement: the shifted previous plans (feasible for
        the nominal model), else the last commands."""
        return self._held(sample, why)

    def _held(self, sample: Sample, why: str) -> CommandResult:
        self.held_samples += 1
        self.estimator.reset()
        U = self.mpc.coast()
        if U is not None and all(np.all(np.isfinite(u)) for u in U):
            cmds = clip_command(self.u_ss, np.array([u[0, 0] for u in U]), self.limit)
            self.last_commands = cmds
            return CommandResult(commands=cmds, held=True, status=f'shifted previous plan: '
                                 f'{why}', stamp_ns=sample.stamp_ns, index=sample.index)
        self.mpc.reset()         # no mis-shifted fallback after a skipped sample
        return CommandResult(commands=self.last_commands.copy(),
                             status=f'holding last command: {why}', held=True,
                             stamp_ns=sample.stamp_ns, index=sample.index)
