"""The controller nodes' per-sample logic, without rclpy (unit-testable, DESIGN.md section 5).

- :class:`SampleGate`: collects one message per input topic (``vehicle/velocity``,
  ``vehicle/sideslip``, ``vehicle/yaw_rate``, ``vehicle/wheel_states``) and releases a set only
  when every topic holds exactly one fresh message, so a solve never mixes samples. A topic
  that receives a second message while others are still missing means the partial set is
  stale: it is dropped (``dropped_partial``) and only the newest message kept. Invalid
  messages (non-finite values, wrong JointState names, order or lengths) are counted
  (``rejected_inputs``) and occupy their slot, so the set stays aligned; a set with a
  rejected member makes the node hold its last safe command for that sample.
- :class:`WheelControllerCore`: node ``j``'s side of one sample: attribution, plan (D&C
  ``(local)``, or cooperative rounds run across message exchanges), command
  ``clip(u_ss_j + U_j(0), +-limit)``. The per-round API (:meth:`~WheelControllerCore.begin_sample`,
  :meth:`~WheelControllerCore.round`, :meth:`~WheelControllerCore.finish`,
  :meth:`~WheelControllerCore.degrade`) is the one :class:`~dnc_mpc_ros.core.solvers.CooperativeMPC`
  runs in one process, so the numbers are identical.
- :class:`PlanBuffer`: the peers' plans of each (sample, round), for the lock-step rounds.
- :class:`CentralizedControllerCore`: one :class:`~dnc_mpc_ros.core.solvers.CentralizedMPC`
  for all four torques.

Plan message layout (``wheel/<name>/plan``, Float64MultiArray, see :func:`plan_labels`): a
2-D array ``(N, m_j)`` of deviation torques ``U_j`` (N m, relative to ``u_ss_j``), row-major;
dimension 0 labelled ``sample:<t_ns>`` (the sample's JointState stamp, sim time in integer
nanoseconds: the tag that matches plans across nodes) and dimension 1 labelled ``round:<r>``
(``r`` = iterations already applied: 0 is the initial plan, ``iterations`` the final one).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from ..core.solvers import CentralizedMPC, CooperativeNode
from ..interface import (
    TOPIC_SIDESLIP,
    TOPIC_VELOCITY,
    TOPIC_WHEEL_STATES,
    TOPIC_YAW_RATE,
    WHEELS,
    check_wheel,
)
from ..vehicle.controller import SplitAttribution, VehicleController

#: The input topics of a sample, in the order the simulator publishes them.
INPUT_TOPICS: tuple[str, ...] = (TOPIC_VELOCITY, TOPIC_SIDESLIP, TOPIC_YAW_RATE,
                                 TOPIC_WHEEL_STATES)
MODES: tuple[str, ...] = ('dnc', 'dnc_iter', 'coop')
ITERATIVE_MODES: tuple[str, ...] = ('dnc_iter', 'coop')


class InputRejected(ValueError):
    """A message that cannot be used; the text names the topic."""


# ====================================================================== inputs
@dataclass(frozen=True)
class WheelStates:
    """``vehicle/wheel_states`` without rclpy: names, speeds (rad/s), applied torques (N m),
    stamp (sim time, integer ns)."""

    names: tuple[str, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]
    stamp_ns: int


@dataclass(frozen=True)
class Sample:
    """One consistent set of the four input topics.

    Attributes:
        index: count of complete sets released by the gate (0-based).
        rejected: reasons of the rejected members (empty when every message was valid); the
            numeric fields are then meaningless.
    """

    index: int
    V: float = math.nan
    beta: float = math.nan
    yaw_rate: float = math.nan
    wheel_speeds: tuple[float, ...] = ()
    efforts: tuple[float, ...] = ()
    stamp_ns: int = 0
    rejected: tuple[str, ...] = ()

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


def validate_scalar(topic: str, value: float) -> float:
    """``value`` as float if finite, else :class:`InputRejected` naming ``topic``."""
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise InputRejected(f'{topic}: not a number ({value!r})') from exc
    if not math.isfinite(v):
        raise InputRejected(f'{topic}: non-finite value {v}')
    return v


def validate_wheel_states(ws: WheelStates, topic: str = TOPIC_WHEEL_STATES) -> WheelStates:
    """Names exactly :data:`WHEELS` in order, 4 finite speeds and 4 finite efforts."""
    if tuple(ws.names) != WHEELS:
        raise InputRejected(f'{topic}: names must be {list(WHEELS)} in this order, got '
                            f'{list(ws.names)}')
    for field_name in ('velocity', 'effort'):
        vals = getattr(ws, field_name)
        if len(vals) != len(WHEELS):
            raise InputRejected(f'{topic}: {field_name} needs {len(WHEELS)} entries, got '
                                f'{len(vals)}')
        if not all(math.isfinite(float(v)) for v in vals):
            raise InputRejected(f'{topic}: non-finite {field_name} {list(vals)}')
    return ws


class SampleGate:
    """One fresh message per input topic, then one complete :class:`Sample`.

    Invariant: the stored messages are all from the same sample. The Float64 topics carry no
    stamp, so two rules keep samples apart: a repeated topic before completion starts a new
    set, and a partial set older than ``max_spread_s`` (wall time since its first message)
    is dropped before anything new is stored. The simulator publishes one sample's messages
    together (microseconds apart, in any order across topics) and the next sample no sooner
    than ``Ts`` (real time) or ``command_timeout`` (lock-step, when a command is missing)
    later, so a message lost on one topic can no longer pair with the next sample's.
    """

    def __init__(self, topics: Sequence[str] = INPUT_TOPICS, max_spread_s: float = 0.05,
                 clock=time.monotonic):
        if not max_spread_s > 0:
            raise ValueError(f'max_spread_s must be > 0, got {max_spread_s}')
        self.topics = tuple(topics)
        self.max_spread_s = float(max_spread_s)
        self._clock = clock
        self._first_at = 0.0
        self._slots: dict[str, tuple[object, str | None]] = {}
        self.samples = 0           # complete sets released
        self.dropped_partial = 0   # stale partial sets dropped
        self.rejected_inputs = 0   # invalid messages
        self.last_reject: str = ''

    @property
    def ready(self) -> bool:
        return len(self._slots) == len(self.topics)

    @property
    def missing(self) -> tuple[str, ...]:
        return tuple(t for t in self.topics if t not in self._slots)

    def offer(self, topic: str, value) -> bool:
        """Store ``value`` (a float, or :class:`WheelStates` for wheel_states); True when the
        set is complete. An invalid value is counted and stored as rejected."""
        if topic not in self.topics:
            raise KeyError(f'SampleGate: unknown topic {topic!r}')
        reason = None
        try:
            value = (validate_wheel_states(value, topic) if isinstance(value, WheelStates)
                     else validate_scalar(topic, value))
        except InputRejected as exc:
            reason = str(exc)
            self.rejected_inputs += 1
            self.last_reject = reason
        now = self._clock()
        if self._slots and now - self._first_at > self.max_spread_s:
            # an old partial set (a message was lost): never complete it with a newer sample
            self.dropped_partial += 1
            self._slots.clear()
        if topic in self._slots:
            # a second message on this topic before the set completed: the set is stale
            self.dropped_partial += 1
            self._slots.clear()
        if not self._slots:
            self._first_at = now
        self._slots[topic] = (value, reason)
        return self.ready

    def take(self) -> Sample:
        """The complete set (and clear); raises RuntimeError if not :attr:`ready`."""
        if not self.ready:
            raise RuntimeError(f'SampleGate.take: still missing {", ".join(self.missing)}')
        slots, self._slots = self._slots, {}
        index = self.samples
        self.samples += 1
        rejected = tuple(r for _, r in slots.values() if r is not None)
        if rejected:
            return Sample(index=index, rejected=rejected)
        ws: WheelStates = slots[TOPIC_WHEEL_STATES][0]
        return Sample(index=index, V=slots[TOPIC_VELOCITY][0], beta=slots[TOPIC_SIDESLIP][0],
                      yaw_rate=slots[TOPIC_YAW_RATE][0],
                      wheel_speeds=tuple(float(v) for v in ws.velocity),
                      efforts=tuple(float(e) for e in ws.effort), stamp_ns=int(ws.stamp_ns))


# ====================================================================== plans on the wire
def plan_labels(stamp_ns: int, round_index: int) -> tuple[str, str]:
    """Dimension labels of a plan message: ``('sample:<t_ns>', 'round:<r>')``."""
    return f'sample:{int(stamp_ns)}', f'round:{int(round_index)}'


def parse_plan_labels(labels: Sequence[str], topic: str = 'plan') -> tuple[int, int]:
    """``(t_ns, r)`` from :func:`plan_labels`; ValueError naming ``topic`` otherwise."""
    if len(labels) != 2 or not labels[0].startswith('sample:') \
            or not labels[1].startswith('round:'):
        raise ValueError(f"{topic}: expected labels ('sample:<t_ns>', 'round:<r>'), got "
                         f'{list(labels)}')
    try:
        return int(labels[0][len('sample:'):]), int(labels[1][len('round:'):])
    except ValueError as exc:
        raise ValueError(f'{topic}: bad plan labels {list(labels)}') from exc


class PlanBuffer:
    """The peers' plans by (sample tag, round): a round is complete when all peers' arrived.

    Plans of older samples are pruned when a sample begins; plans of samples not begun yet are
    kept (a faster peer may send its round-0 plan before this node's inputs are complete).
    """

    def __init__(self, peers: Sequence[int], max_tags: int = 4):
        self.peers = tuple(peers)
        self.max_tags = max_tags
        self._plans: dict[tuple[int, int], dict[int, np.ndarray]] = {}

    def add(self, peer: int, stamp_ns: int, round_index: int, U: np.ndarray) -> None:
        if peer not in self.peers:
            raise KeyError(f'PlanBuffer: {peer} is not a peer')
        self._plans.setdefault((int(stamp_ns), int(round_index)), {})[peer] = np.asarray(U)
        tags = sorted({t for t, _ in self._plans})
        for t in tags[:-self.max_tags]:      # bound the memory if tags never match
            self.discard(lambda tag, t=t: tag == t)

    def complete(self, stamp_ns: int, round_index: int) -> dict[int, np.ndarray] | None:
        got = self._plans.get((int(stamp_ns), int(round_index)), {})
        return dict(got) if all(p in got for p in self.peers) else None

    def missing(self, stamp_ns: int, round_index: int) -> tuple[int, ...]:
        got = self._plans.get((int(stamp_ns), int(round_index)), {})
        return tuple(p for p in self.peers if p not in got)

    def begin(self, stamp_ns: int, previous_ns: int | None) -> None:
        """A new sample: drop older tags (everything, if sim time went backwards)."""
        if previous_ns is not None and stamp_ns <= previous_ns:
            self._plans.clear()
        else:
            self.discard(lambda tag: tag < stamp_ns)

    def discard(self, pred) -> None:
        for key in [k for k in self._plans if pred(k[0])]:
            del self._plans[key]


# ====================================================================== wheel core
@dataclass
class CommandResult:
    """The outcome of one sample of one node.

    Attributes:
        commands: torques to publish, N m (one for a wheel node, four for the centralized).
        status: the last solve's status, or why the command is held.
        solve_time: the node's solver wall time this sample, s (sum over its solves).
        iterations: cooperative iterations completed.
        fallback: the plan is a fallback (failed solve).
        held: the last safe command was repeated (rejected input or non-finite result).
        degraded: an iterative sample fell back to the no-iteration D&C plan.
    """

    commands: np.ndarray
    status: str
    solve_time: float = 0.0
    iterations: int = 0
    fallback: bool = False
    held: bool = False
    degraded: bool = False
    stamp_ns: int = 0
    index: int = -1
    info: dict = field(default_factory=dict)


def deviations(ctrl: VehicleController, sample: Sample) -> tuple[np.ndarray, np.ndarray]:
    """``dx = x - x_ss``, ``du_applied = effort - u_ss`` (the bus torques)."""
    return sample.x - ctrl.lm.x_ss, sample.u_applied - ctrl.lm.u_ss


class WheelControllerCore:
    """Node ``j``'s per-sample logic (one wheel).

    Per sample: :meth:`begin_sample` (attribution and initial plan) -> ``iterations`` times
    :meth:`round` with the peers' plans (iterative modes) -> :meth:`finish` (command, commit).
    :meth:`degrade` at any point replaces the plan with this sample's no-iteration D&C plan.
    :meth:`hold` answers a rejected sample with the last safe command. For ``'dnc'``,
    :meth:`step` does it all.

    Args:
        ctrl: the designed controller (shared read-only; this core builds its own QP).
        wheel: one of :data:`~dnc_mpc_ros.interface.WHEELS`.
        mode: ``'dnc'`` (``(local)``, needs only ``xbar_j``), ``'dnc_iter'`` (iterations from
            the D&C plan) or ``'coop'`` (iterations from the shifted previous plan).
        iterations: cooperative iterations per sample (iterative modes).
        attribution: estimator kind (default ``ctrl.config.attribution``).
    """

    def __init__(self, ctrl: VehicleController, wheel: str, mode: str = 'dnc',
                 iterations: int = 5, attribution: str | None = None):
        check_wheel(wheel)
        if mode not in MODES:
            raise ValueError(f"parameter 'mode' must be one of {', '.join(MODES)}; got {mode!r}")
        if int(iterations) < 0:
            raise ValueError(f"parameter 'iterations' must be >= 0; got {iterations}")
        self.ctrl, self.wheel, self.mode = ctrl, wheel, mode
        self.j = WHEELS.index(wheel)
        self.M = ctrl.design.M
        self.iterations = int(iterations) if mode in ITERATIVE_MODES else 0
        self.node = CooperativeNode(ctrl.design, self.j, 1.0 / self.M)
        self.estimator = ctrl.make_estimator(attribution)
        self.limit = float(ctrl.config.torque_limit)
        self.u_ss_j = float(ctrl.lm.u_ss[self.j])
        #: the command held when nothing better exists: the steady-state torque at first
        self.last_command = float(np.clip(self.u_ss_j, -self.limit, self.limit))
        self.fallbacks = 0
        self.degraded_samples = 0
        self.held_samples = 0
        self._active: dict | None = None

    @property
    def peers(self) -> tuple[int, ...]:
        return tuple(l for l in range(self.M) if l != self.j)

    @property
    def active(self) -> bool:
        """A sample is begun and not finished."""
        return self._active is not None

    @property
    def rounds_done(self) -> int:
        return self._active['rounds'] if self._active else 0

    @property
    def rounds_left(self) -> int:
        if not self._active or self._active['degraded']:
            return 0
        return self.iterations - self._active['rounds']

    @property
    def plan(self) -> np.ndarray:
        """The current ``U_j`` of the active sample, ``(N, m_j)``."""
        return self._active['U']

    @property
    def stamp_ns(self) -> int:
        return self._active['sample'].stamp_ns

    def begin_sample(self, sample: Sample) -> np.ndarray:
        """Attribute the measured deviation and compute the initial plan ``U_j``."""
        if not sample.ok:
            raise ValueError(f'begin_sample: rejected sample ({"; ".join(sample.rejected)})')
        dx, du = deviations(self.ctrl, sample)
        if self.mode == 'dnc' and isinstance(self.estimator, SplitAttribution):
            # (local) needs only xbar_j: apply this node's row block of the split
            parts = [None] * self.M
            parts[self.j] = self.estimator.node(self.j, dx)
        else:
            parts = self.estimator.update(dx, du)
        a = dict(sample=sample, parts=parts, rounds=0, times=[], fallback=False,
                 degraded=False, dnc=None, status='', init='',
                 # the coupling terms fixed within the sample: once, not once per round
                 state_term=self.node.state_term(parts) if self.mode != 'dnc' else None)
        self._active = a
        if self.mode == 'coop' and self.node.has_previous_plan():
            a['U'], a['status'], a['init'] = self.node.shifted_plan(), 'shifted plan', 'shifted'
        else:
            a['U'] = self._dnc_plan()
            a['status'], a['init'] = a['dnc'][1], 'dnc'
        return a['U']

    def _dnc_plan(self) -> np.ndarray:
        a = self._active
        if a['dnc'] is None:
            U, status, fb, t = self.node.dnc_plan(a['parts'][self.j])
            a['dnc'] = (U, status, fb)
            a['times'].append(t)
        return a['dnc'][0]

    def round(self, U_all: Sequence[np.ndarray | None]) -> np.ndarray:
        """One cooperative iteration with the peers' current plans (``U_all[j]`` is ignored:
        this node's own plan is used)."""
        a = self._active
        if a is None or self.rounds_left <= 0:
            raise RuntimeError('round: no iteration pending')
        U = [np.asarray(a['U'] if l == self.j else U_all[l], dtype=float)
             for l in range(self.M)]
        new, status, t = self.node.iterate(a['parts'], U, a['state_term'])
        a['U'], a['status'] = new, status
        a['times'].append(t)
        a['rounds'] += 1
        return new

    def degrade(self, why: str = 'peer missing') -> np.ndarray:
        """Use this sample's no-iteration D&C plan (the paper: switching keeps stability)."""
        a = self._active
        if a is None:
            raise RuntimeError('degrade: no active sample')
        if not a['degraded']:
            a['U'] = self._dnc_plan()
            a['status'] = f"degraded to D&C ({why}): {a['dnc'][1]}"
            a['degraded'] = True
        return a['U']

    def finish(self) -> CommandResult:
        """The command ``clip(u_ss_j + U_j(0), +-limit)``; commit the plan for the next sample."""
        a, self._active = self._active, None
        if a is None:
            raise RuntimeError('finish: no active sample')
        sample = a['sample']
        U = np.asarray(a['U'], dtype=float)
        solve_time = float(sum(a['times']))
        fallback = bool(a['dnc'] is not None and a['dnc'][2] and
                        (a['init'] == 'dnc' or a['degraded']))
        if not np.all(np.isfinite(U)):
            res = self._held(sample, f"non-finite plan ({a['status']})")
            res.solve_time = solve_time
            return res
        cmd = float(np.clip(self.u_ss_j + U[0, 0], -self.limit, self.limit))
        self.node.commit(a['parts'][self.j], U)
        self.last_command = cmd
        self.fallbacks += int(fallback)
        self.degraded_samples += int(a['degraded'])
        return CommandResult(commands=np.array([cmd]), status=a['status'],
                             solve_time=solve_time, iterations=a['rounds'], fallback=fallback,
                             degraded=a['degraded'], stamp_ns=sample.stamp_ns,
                             index=sample.index, info={'init': a['init'], 'plan': U})

    def step(self, sample: Sample) -> CommandResult:
        """A whole sample without peers: ``(local)`` in ``'dnc'`` mode (or a rejected sample)."""
        if not sample.ok:
            return self.hold(sample)
        self.begin_sample(sample)
        if self.rounds_left:
            self.degrade('no peers')
        return self.finish()

    def hold(self, sample: Sample) -> CommandResult:
        """A rejected sample: repeat the last safe command."""
        return self._held(sample, 'rejected input: ' + '; '.join(sample.rejected))

    def abandon(self, why: str) -> CommandResult | None:
        """Finish an active sample degraded (e.g. superseded by a newer one); None if idle."""
        if self._active is None:
            return None
        self.degrade(why)
        return self.finish()

    def _held(self, sample: Sample, why: str) -> CommandResult:
        self.held_samples += 1
        # The previous plan is now a sample older than its shift assumes: forget it, so a
        # later fallback is the terminal-controller plan, never a mis-shifted one.
        self.node.reset()
        self.estimator.reset()   # a skipped sample breaks the Kalman prediction chain
        return CommandResult(commands=np.array([self.last_command]),
                             status=f'holding last safe command: {why}', held=True,
                             stamp_ns=sample.stamp_ns, index=sample.index)


# ====================================================================== centralized core
class CentralizedControllerCore:
    """All four torques from one :class:`~dnc_mpc_ros.core.solvers.CentralizedMPC`."""

    def __init__(self, ctrl: VehicleController, attribution: str | None = None):
        self.ctrl = ctrl
        self.mpc = CentralizedMPC(ctrl.design)
        self.estimator = ctrl.make_estimator(attribution)
        self.limit = float(ctrl.config.torque_limit)
        self.u_ss = np.asarray(ctrl.lm.u_ss, dtype=float)
        self.last_commands = np.clip(self.u_ss, -self.limit, self.limit)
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
        cmds = np.clip(self.u_ss + u0, -self.limit, self.limit)
        self.last_commands = cmds
        fb = bool(any(res.fallback))
        self.fallbacks += int(fb)
        return CommandResult(commands=cmds, status=res.status[0], solve_time=solve_time,
                             fallback=fb, stamp_ns=sample.stamp_ns, index=sample.index,
                             info={'step_time': time.perf_counter() - t0})

    def _held(self, sample: Sample, why: str) -> CommandResult:
        self.held_samples += 1
        self.mpc.reset()         # no mis-shifted fallback after a skipped sample
        self.estimator.reset()
        return CommandResult(commands=self.last_commands.copy(),
                             status=f'holding last safe command: {why}', held=True,
                             stamp_ns=sample.stamp_ns, index=sample.index)
