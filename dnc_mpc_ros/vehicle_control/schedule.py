"""Which grid point of the envelope commands a sample, and how a plan crosses a switch (no
rclpy).

The rule (:meth:`Schedule.pick`) reads shared, stamped data only: the driver's speed request
``V_ref`` (the measured ``V`` when the request is not a positive number) and the published
front road-wheel angle ``delta`` of the sample. The wanted point is the grid point nearest
in the distance ``sqrt(((V - V_g) / speed_scale)^2 + ((delta - delta_g) / steering_scale)^2)``;
the design used is the nearest *certified* point's (the same when the wanted one is
certified; otherwise :attr:`Pick.substituted` says so). Ties go to the lower index.

A wanted point without a steady state lies beyond the tyres' limit at its speed: the driver
asks for more cornering than the car has there. Its substitute is then the nearest certified
point *at the wanted point's speed, steered to the same side* (the grid's limit of cornering at
that speed), not the nearest anywhere: the nearest anywhere is a tighter corner at a lower
speed, whose steady state asks the car for a yaw rate beyond the tyres' limit at the speed it
drives (in the sine with dwell at 80 km/h, the 15 m/s, 4 deg point: 0.44 rad/s, 9.7 m/s^2
at 22 m/s), and the car spins. A vehicle controller saturates its yaw-rate reference at the
limit in the same way. Without such a point (or when it is not known which points have a
steady state) the nearest certified point anywhere substitutes.

The *target*, the steady state the sample regulates to, is the design's own, except when
the design substitutes for a wanted point that has a steady state (its design was refused):
then the target is the wanted point's steady state, provided the two steady-state torques
differ by at most the envelope's torque margin on every wheel (every envelope design is
made for the limit minus that margin, so its plans about the wanted steady state stay
within the motor limit). Regulating straight running to the steady state of a curve
(the substitute of a refused straight-ahead point) would steer the car by torque vectoring.

The rule is a pure function of the sample's stamped inputs and the stored grid, so every
node that loaded the same envelope picks the same point for the same stamp; there is no
hysteresis (a restarted node agrees from its first sample).

A switch changes the deviation coordinates ``dx = x - x_ss``, ``du = u - u_ss`` and the
input box ``[-limit - u_ss, limit - u_ss]``. :func:`carry_plan` carries a plan across: the
absolute torques ``u_ss_old + U_old`` in the new coordinates, clipped into the new box.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from dnc_mpc_ros.errors import ModelError
from dnc_mpc_ros.vehicle_control.envelope import NO_STEADY_STATE


@dataclass(frozen=True)
class Pick:
    """The outcome of the rule for one sample.

    Attributes:
        index: the point whose design is used (certified).
        wanted: the nearest grid point, certified or not.
        target: the point whose steady state the sample regulates to (``index``, or
            ``wanted`` when it substitutes for a point with a steady state).
        substituted: ``wanted`` is not certified and ``index`` replaces it.
    """

    index: int
    wanted: int
    target: int

    @property
    def substituted(self) -> bool:
        return self.index != self.wanted

    @property
    def choice(self) -> tuple[int, int]:
        """``(index, target)``: what a sample's command depends on."""
        return self.index, self.target


class Schedule:
    """The rule over a grid.

    Args:
        V: the points' speeds, m/s; delta: their angles, rad (one entry per point).
        certified: which points have a certified design (at least one).
        speed_scale: m/s; steering_scale: rad (the distance's units).
        u_ss: the points' steady-state torques (rows of NaN where none is known; None:
            no point but the certified ones has a steady state to regulate to).
        torque_margin: N m, see the module docstring.
        steady: which points have a steady state below the tyres' limit (default: the
            rows of ``u_ss`` that are finite; neither given: not known).
    """

    def __init__(self, V: Sequence[float], delta: Sequence[float], certified: Sequence[bool],
                 speed_scale: float, steering_scale: float, u_ss=None,
                 torque_margin: float = 0.0, steady: Sequence[bool] | None = None):
        self.V = np.asarray(V, dtype=float)
        self.delta = np.asarray(delta, dtype=float)
        self.certified = np.asarray(certified, dtype=bool)
        if not (self.V.shape == self.delta.shape == self.certified.shape and self.V.ndim == 1):
            raise ModelError('schedule', 'V, delta and certified need one entry per point')
        if not self.certified.any():
            raise ModelError('schedule', 'no certified point in the envelope')
        for name, v in (('speed_scale', speed_scale), ('steering_scale', steering_scale)):
            if not (math.isfinite(v) and v > 0):
                raise ModelError(name, f'must be positive, got {v!r}')
        self.speed_scale, self.steering_scale = float(speed_scale), float(steering_scale)
        self._usable = np.flatnonzero(self.certified)
        n = self.V.shape[0]
        self.u_ss = (np.full((n, 1), np.nan) if u_ss is None
                     else np.asarray(u_ss, dtype=float).reshape(n, -1))
        if not (math.isfinite(torque_margin) and torque_margin >= 0):
            raise ModelError('torque_margin', f'must be >= 0, got {torque_margin!r}')
        self.torque_margin = float(torque_margin)
        #: which points have a steady state (None: not known)
        self.steady = (np.asarray(steady, dtype=bool) if steady is not None
                       else None if u_ss is None else np.all(np.isfinite(self.u_ss), axis=1))
        if self.steady is not None and self.steady.shape != self.V.shape:
            raise ModelError('schedule', 'steady needs one entry per point')

    @classmethod
    def of(cls, envelope) -> 'Schedule':
        """The rule of an :class:`~dnc_mpc_ros.vehicle_control.envelope.Envelope`."""
        pts = envelope.points
        u_ss = [p.lm.u_ss if p.lm is not None else np.full(4, np.nan) for p in pts]
        # a refused point may have no stored model (its worker failed): its status says
        # whether it has a steady state
        return cls([p.V for p in pts], [p.delta for p in pts], [p.certified for p in pts],
                   envelope.spec.speed_scale, math.radians(envelope.spec.steering_scale_deg),
                   u_ss=u_ss, torque_margin=envelope.spec.torque_margin,
                   steady=[p.status != NO_STEADY_STATE for p in pts])

    def distances(self, V: float, delta: float) -> np.ndarray:
        """Every point's distance from ``(V, delta)``."""
        return np.hypot((self.V - V) / self.speed_scale,
                        (self.delta - delta) / self.steering_scale)

    def pick(self, V_ref: float, delta: float, V_measured: float = math.nan) -> Pick:
        """The point for a sample (see the module docstring). ModelError when neither speed
        is a positive number or ``delta`` is not finite."""
        V = V_ref if (math.isfinite(V_ref) and V_ref > 0) else V_measured
        if not (math.isfinite(V) and V > 0):
            raise ModelError('schedule: V', f'needs a positive speed request or measured '
                                            f'speed, got {V_ref!r} and {V_measured!r}')
        if not math.isfinite(delta):
            raise ModelError('schedule: delta', f'must be finite, got {delta!r}')
        d = self.distances(float(V), float(delta))
        wanted = int(np.argmin(d))          # argmin: the first of equal minima
        index = wanted if self.certified[wanted] else self.substitute(wanted, d)
        target = index
        if index != wanted and np.all(np.isfinite(self.u_ss[wanted])) and np.all(
                np.abs(self.u_ss[wanted] - self.u_ss[index]) <= self.torque_margin):
            target = wanted
        return Pick(index=index, wanted=wanted, target=target)

    def substitute(self, wanted: int, d: np.ndarray) -> int:
        """The certified point that replaces the uncertified ``wanted`` one, ``d`` the
        points' distances from the sample (see the module docstring)."""
        usable = self._usable
        if self.steady is not None and not self.steady[wanted]:
            row = usable[(self.V[usable] == self.V[wanted])
                         & (np.sign(self.delta[usable]) == np.sign(self.delta[wanted]))]
            if row.size:
                usable = row
        return int(usable[np.argmin(d[usable])])


def carry_plan(U_abs: np.ndarray, u_ss_new, lower_new, upper_new) -> np.ndarray:
    """A plan of absolute torques ``U_abs`` (N, m) in the deviation coordinates of a new
    point: ``clip(U_abs - u_ss_new, lower_new, upper_new)`` (the new box; per input)."""
    U_abs = np.asarray(U_abs, dtype=float)
    u_ss_new = np.asarray(u_ss_new, dtype=float).reshape(1, -1)
    lo = np.asarray(lower_new, dtype=float).reshape(1, -1)
    hi = np.asarray(upper_new, dtype=float).reshape(1, -1)
    if U_abs.ndim != 2 or U_abs.shape[1] != u_ss_new.shape[1]:
        raise ModelError('carry_plan: U_abs', f'expected shape (N, {u_ss_new.shape[1]}), got '
                                              f'{U_abs.shape}')
    return np.clip(U_abs - u_ss_new, lo, hi)
