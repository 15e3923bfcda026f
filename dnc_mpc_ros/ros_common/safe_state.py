"""The safe state both sides of the loop share: where commands stay missing, hold for a
bounded number of samples, then ramp to the equal torque split (no torque vectoring).

The simulator (``vehicle_sim``) runs one machine over the four wheels: a wheel without a
valid command for a sample (none by the tick or the lock-step timeout, a non-finite one, an
integrity conflict) has its previous torque held, as before. Once some wheel has gone without
one for more than ``max_hold_samples`` samples in a row, the car is taken out of the
controllers' hands: every wheel ramps linearly, over ``ramp_samples``, from the torques
applied last to their mean (the same total drive torque, no yaw moment of its own). It
returns to control at the first sample in which every wheel sent a valid command. Why all four
wheels and not the silent one only: holding one wheel's torque while the others follow a
controller that no longer coordinates with it is torque vectoring nobody computed.

A controller node runs one over the torques it commands (one wheel, or all four for the
centralized node): a sample it can only answer by holding (rejected or conflicting inputs, a
non-finite plan, an internal error) counts as missing, and past the bound its commands ramp
to the equal split of the torques applied at its last valid sample (``target``). Both sides
thus head for the same torques. This module holds no ROS code.
"""
from __future__ import annotations

import copy
import math
from collections.abc import Collection, Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SafeStatePolicy:
    """``max_hold_samples``: consecutive samples a wheel may go without a valid command
    (held) before the safe state; ``ramp_samples``: samples of the ramp to the equal split."""

    max_hold_samples: int = 10
    ramp_samples: int = 10

    def __post_init__(self) -> None:
        for name in ('max_hold_samples', 'ramp_samples'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f'{name} must be an integer >= 1, got {value!r}')


ENTERED = 'entered'
LEFT = 'left'


class SafeState:
    """The safe-state machine of one run (see the module docstring)."""

    def __init__(self, wheels: Sequence[str], policy: SafeStatePolicy | None = None):
        if not wheels:
            raise ValueError('safe state: no wheel to watch')
        self.wheels = tuple(wheels)
        self.policy = policy or SafeStatePolicy()
        #: per wheel: samples in a row without a valid command
        self.missing_run = dict.fromkeys(self.wheels, 0)
        self.active = False
        self.entries = 0          # times the safe state was entered
        self.samples = 0          # samples integrated in it
        self.target = float('nan')   # the equal split, N m per wheel (while active)
        self._start = np.zeros(len(self.wheels))
        self._k = 0

    def copy(self) -> 'SafeState':
        """An independent copy (to step and keep only if the sample happens)."""
        new = copy.copy(self)
        new.missing_run = dict(self.missing_run)
        new._start = self._start.copy()
        return new

    def step(self, valid: Collection[str], u: np.ndarray, u_last: np.ndarray,
             target: float | None = None) -> tuple[np.ndarray, str | None]:
        """The torques to apply for a sample whose valid commands came from ``valid``;
        ``u``: the commands with the held ones filled in, ``u_last``: the torques applied over
        the previous sample; ``target``: the equal split to ramp to when the safe state is
        entered now (default: the mean of ``u_last``). Returns ``(torques, event)``,
        ``event`` :data:`ENTERED`, :data:`LEFT` or None."""
        for w in self.wheels:
            self.missing_run[w] = 0 if w in valid else self.missing_run[w] + 1
        event = None
        if self.active and all(w in valid for w in self.wheels):
            self.active = False
            return np.asarray(u, dtype=float), LEFT
        if not self.active and max(self.missing_run.values()) > self.policy.max_hold_samples:
            self.active = True
            self.entries += 1
            self._start = np.asarray(u_last, dtype=float).copy()
            self.target = float(np.mean(self._start) if target is None else target)
            if not math.isfinite(self.target):
                raise ValueError(f'safe state: the equal split must be finite, got {target!r}')
            self._k = 0
            event = ENTERED
        if not self.active:
            return np.asarray(u, dtype=float), event
        self._k += 1
        self.samples += 1
        a = min(1.0, self._k / self.policy.ramp_samples)
        return self._start + a * (self.target - self._start), event

    def silent_wheels(self) -> tuple[str, ...]:
        """Wheels past ``max_hold_samples`` without a valid command."""
        return tuple(w for w in self.wheels
                     if self.missing_run[w] > self.policy.max_hold_samples)
