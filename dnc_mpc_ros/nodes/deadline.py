"""When a real-time sample's command must be out (no rclpy: the wheel node asks it per sample).

In real time the simulator publishes sample ``k`` at its tick and applies the commands that
are in by the next tick. A deadline counted from the sample's *arrival* moves with every
delay of the states (a busy core, a node still finishing the previous sample): a sample that
arrives late keeps its whole budget, its command goes out late, the next sample arrives
later still, and at 50 Hz the samples run into each other. :class:`TickAnchor` counts the
deadline from the sample's *tick* instead: the tick's wall time is the stamp plus the
smallest arrival delay seen over the last ``window`` samples (the delay of a sample that
waited for nothing), so a late sample gets what is left of its budget, and none when the
deadline has passed (then the node applies its D&C plan at once). A sample more than a
whole Ts late restarts the anchor: the plant's clock moved, not the delay.
"""
from __future__ import annotations

from collections import deque


def deadline_after_tick(Ts: float, deadline_fraction: float, reserve: float) -> float:
    """How long after its tick a sample's command goes out, s: ``deadline_fraction * Ts``,
    but no later than ``reserve`` before the next tick (the time the command needs to reach
    the plant, with the scheduling jitter of a loaded machine); 0 when ``Ts <= reserve``
    (the D&C plan, at once). At 10 Hz with the defaults (0.5, 14 ms) 50 ms, at 50 Hz 6 ms."""
    return max(0.0, min(float(deadline_fraction) * float(Ts), float(Ts) - float(reserve)))


class TickAnchor:
    """The deadline of each sample, :func:`deadline_after_tick` after its tick.

    Args:
        Ts: the sample time, s (> 0).
        deadline_fraction: the deadline after the tick as a fraction of Ts, in (0, 1].
        reserve: the time kept before the next tick, s (>= 0).
        window: how many recent samples the smallest arrival delay is taken over (>= 1);
            at 50 Hz the default is 1 s.
    """

    def __init__(self, Ts: float, deadline_fraction: float, reserve: float = 0.0,
                 window: int = 50):
        if not Ts > 0:
            raise ValueError(f'Ts must be > 0, got {Ts}')
        if not 0 < deadline_fraction <= 1:
            raise ValueError(f'deadline_fraction must be in (0, 1], got {deadline_fraction}')
        if not reserve >= 0:
            raise ValueError(f'reserve must be >= 0, got {reserve}')
        if int(window) < 1:
            raise ValueError(f'window must be >= 1, got {window}')
        self.Ts = float(Ts)
        #: the deadline after the tick, s (:func:`deadline_after_tick`)
        self.period_s = deadline_after_tick(Ts, deadline_fraction, reserve)
        self._offsets: deque[float] = deque(maxlen=int(window))

    def reset(self) -> None:
        """A new run (its stamps start again): forget the offsets."""
        self._offsets.clear()

    def time_left(self, stamp_ns: int, arrived: float) -> float:
        """Seconds from ``arrived`` (monotonic s, when the sample came in) to the deadline of
        the sample stamped ``stamp_ns`` (may be <= 0: the deadline has passed)."""
        offset = arrived - stamp_ns * 1e-9          # the tick's wall time plus a delay
        if self._offsets and offset - min(self._offsets) > self.Ts:
            # more than a whole sample late: the clocks moved (a paused or restarted plant,
            # not a delay), so the anchor starts again from this sample
            self._offsets.clear()
        self._offsets.append(offset)
        tick = stamp_ns * 1e-9 + min(self._offsets)
        return tick + self.period_s - arrived
