"""A controller node's bounded hold: the safe state of
:mod:`dnc_mpc_ros.ros_common.safe_state` over the torques the node commands (its wheel, or all
four for the centralized node).

A sample the node can only answer by holding (:attr:`CommandResult.held`: rejected or
conflicting inputs, a non-finite plan, an internal error) counts as missing. Past
``max_hold_samples`` of them in a row the node's commands ramp, over ``ramp_samples``, from
the commands it sent last to the equal torque split: the mean of the torques applied at its
last valid sample (before any, of the design's steady-state torques). The simulator's own safe
state, which takes over when commands stop arriving, heads for the same torques. The first
sample the node answers from a valid plan again returns it to control.

This module holds no ROS code: the node calls :meth:`CommandSafety.observe` with every
valid sample and :meth:`CommandSafety.apply` with every result before it publishes it.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dnc_mpc_ros.nodes.sample_logic import CommandResult, Sample
from dnc_mpc_ros.ros_common.safe_state import ENTERED, LEFT, SafeState, SafeStatePolicy

__all__ = ['ENTERED', 'LEFT', 'CommandSafety']


class CommandSafety:
    """The safe state of one controller node.

    Args:
        wheels: the wheels the node commands, in the order of its results' ``commands``.
        policy: the hold bound and the ramp length.
        u_ss: the design's steady-state torques of all four wheels (the split before the
            first valid sample).
    """

    def __init__(self, wheels: Sequence[str], policy: SafeStatePolicy,
                 u_ss: Sequence[float]) -> None:
        self.wheels = tuple(wheels)
        self.policy = policy
        #: the equal split of the design's steady-state torques (until a valid sample)
        self.design_split = self._mean(u_ss, 'u_ss')
        #: the split the safe state ramps to now
        self.split = self.design_split
        self.machine = SafeState(self.wheels, policy)
        self._last: np.ndarray | None = None

    @staticmethod
    def _mean(torques: Sequence[float], what: str) -> float:
        arr = np.asarray(torques, dtype=float)
        if arr.size == 0 or not np.all(np.isfinite(arr)):
            raise ValueError(f'{what}: the torques of the equal split must be finite and '
                             f'non-empty, got {torques!r}')
        return float(np.mean(arr))

    @property
    def active(self) -> bool:
        """The node's commands are the safe state's."""
        return self.machine.active

    def observe(self, sample: Sample) -> None:
        """A sample the gate released: if valid, the mean of its applied torques becomes the
        split to ramp to (a sample without finite efforts changes nothing)."""
        efforts = np.asarray(sample.efforts, dtype=float)
        if sample.ok and efforts.size and np.all(np.isfinite(efforts)):
            self.split = float(np.mean(efforts))

    def apply(self, result: CommandResult) -> str | None:
        """Put the safe state into ``result`` (its commands and status, in place) and return
        :data:`ENTERED`, :data:`LEFT` or None."""
        cmds = np.asarray(result.commands, dtype=float)
        if cmds.shape != (len(self.wheels),):
            raise ValueError(f'commands: {len(self.wheels)} torques expected (for '
                             f'{", ".join(self.wheels)}), got shape {cmds.shape}')
        last = cmds if self._last is None else self._last
        valid = () if result.held else self.wheels
        u, event = self.machine.step(valid, cmds, last, target=self.split)
        if self.machine.active:
            result.commands = np.asarray(u, dtype=float)
            result.status = (f'safe state: ramping to the equal split '
                             f'{self.machine.target:.1f} N m ({result.status})')
        self._last = np.asarray(result.commands, dtype=float).copy()
        return event

    def reset(self) -> None:
        """A new run: no hold count, no safe state, the design's split until a valid sample
        (the counts of entries and samples go on)."""
        old, self.machine = self.machine, SafeState(self.wheels, self.policy)
        self.machine.entries, self.machine.samples = old.entries, old.samples
        self.split = self.design_split
        self._last = None

    def status_values(self) -> dict:
        """``safe_state``, ``safe_state_entries``, ``safe_state_samples`` for /diagnostics."""
        m = self.machine
        return {'safe_state': m.active, 'safe_state_entries': m.entries,
                'safe_state_samples': m.samples}
