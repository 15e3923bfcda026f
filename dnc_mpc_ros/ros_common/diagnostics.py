"""``/diagnostics`` the ROS way: one status per device at about 1 Hz, at once on a change of
level (:class:`StatusPublisher`), values formatted one way; and the per-sample timing
statistics they summarize.

Per-sample work only appends to preallocated arrays (:class:`TimingStats`); formatting
happens in the 1 Hz status, never in the sample path.
"""
from __future__ import annotations

import math
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from dnc_mpc_ros import interface as ifc
from dnc_mpc_ros.percentiles import median_p99
from dnc_mpc_ros.ros_common.messages import PUBLISH_QOS, time_msg

OK, WARN, ERROR, STALE = (DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR,
                          DiagnosticStatus.STALE)
LEVEL_NAMES = {OK: 'ok', WARN: 'warn', ERROR: 'error', STALE: 'stale'}
#: wall s between repeated warnings of one kind in a node's log (``throttle_duration_sec``)
WARN_THROTTLE_S = 2.0


def format_value(value) -> str:
    """One format for every value: booleans ``true``/``false``, integers as they are, floats
    with 6 significant digits, anything else ``str``."""
    if isinstance(value, bool | np.bool_):
        return 'true' if value else 'false'
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        v = float(value)
        return 'nan' if math.isnan(v) else f'{v:.6g}'
    return str(value)


def status_msg(name: str, hardware_id: str, level: bytes, message: str, values: dict,
               stamp_ns: int | None = None) -> DiagnosticArray:
    """A DiagnosticArray with one status; ``stamp_ns`` (sim time) in the header when given."""
    status = DiagnosticStatus(level=level, name=name, hardware_id=hardware_id,
                              message=str(message)[:500])
    status.values = [KeyValue(key=str(k), value=format_value(v)) for k, v in values.items()]
    msg = DiagnosticArray(status=[status])
    if stamp_ns is not None:
        msg.header.stamp = time_msg(stamp_ns)
    return msg


class TimingStats:
    """Per-sample durations (s) in a preallocated ring; summaries in ms for diagnostics."""

    def __init__(self, capacity: int = 20000):
        self._buf = np.zeros(int(capacity))
        self.count = 0

    def add(self, seconds: float) -> None:
        self._buf[self.count % self._buf.size] = seconds
        self.count += 1

    @property
    def values(self) -> np.ndarray:
        return self._buf[:min(self.count, self._buf.size)]

    def summary_ms(self, prefix: str) -> dict[str, float]:
        """``{prefix_median_ms, prefix_p99_ms, prefix_max_ms}`` (NaN while empty)."""
        v = self.values
        if v.size == 0:
            nan = float('nan')
            return {f'{prefix}_median_ms': nan, f'{prefix}_p99_ms': nan,
                    f'{prefix}_max_ms': nan}
        median, p99 = median_p99(v, 1e3)
        return {f'{prefix}_median_ms': median, f'{prefix}_p99_ms': p99,
                f'{prefix}_max_ms': 1e3 * float(v.max())}

    def margin_ms(self, period_s: float, prefix: str = 'deadline_margin') -> dict[str, float]:
        """Time left of ``period_s`` after each duration: median and worst (ms)."""
        v = self.values
        if v.size == 0:
            return {f'{prefix}_median_ms': float('nan'), f'{prefix}_min_ms': float('nan')}
        return {f'{prefix}_median_ms': 1e3 * (period_s - float(np.median(v))),
                f'{prefix}_min_ms': 1e3 * (period_s - float(v.max()))}


class IterationStats:
    """How many cooperative iterations each sample completed before its command went out
    (a histogram over ``0 .. iterations``: constant memory however long the run)."""

    def __init__(self, iterations: int):
        self.counts = np.zeros(int(iterations) + 1, dtype=np.int64)

    def add(self, completed: int) -> None:
        self.counts[min(max(int(completed), 0), self.counts.size - 1)] += 1

    @property
    def count(self) -> int:
        return int(self.counts.sum())

    def summary(self) -> dict[str, float]:
        """``{iterations_median, iterations_min}`` over the samples so far (the lower median
        of an even count; NaN while empty)."""
        n = self.count
        if n == 0:
            return {'iterations_median': float('nan'), 'iterations_min': float('nan')}
        cum = np.cumsum(self.counts)
        return {'iterations_median': float(np.searchsorted(cum, (n + 1) // 2)),
                'iterations_min': float(np.flatnonzero(self.counts)[0])}


class DiagnosticsThrottle:
    """Decides when a device's status goes out: every ``period_s`` (wall), and at once when
    the level changes."""

    def __init__(self, period_s: float = 1.0):
        if not period_s > 0:
            raise ValueError(f"parameter 'diagnostics_period' must be > 0 s; got {period_s}")
        self.period_s = float(period_s)
        self._last_level: bytes | None = None
        self._last_at = -math.inf

    def due(self, level: bytes, now: float) -> bool:
        return level != self._last_level or now - self._last_at >= self.period_s

    def sent(self, level: bytes, now: float) -> None:
        self._last_level, self._last_at = level, now


class StatusPublisher:
    """A node's publisher of its device's status on ``/diagnostics``, with the
    :class:`DiagnosticsThrottle` that decides when a status goes out.

    Args:
        node: the node that publishes.
        period_s: wall s between statuses of one level (``diagnostics_period``).
    """

    def __init__(self, node, period_s: float) -> None:
        self.throttle = DiagnosticsThrottle(period_s)
        self.publisher = node.create_publisher(DiagnosticArray, ifc.TOPIC_DIAGNOSTICS,
                                               PUBLISH_QOS)

    @property
    def period_s(self) -> float:
        """Wall s between statuses of one level."""
        return self.throttle.period_s

    def due(self, level: bytes) -> bool:
        """A status of ``level`` is due now (the period is over, or the level changed)."""
        return self.throttle.due(level, time.monotonic())

    def claim(self, level: bytes, force: bool = False) -> bool:
        """Take the slot of a status of ``level`` now: False (nothing taken) when none is due
        and not ``force``; the caller then publishes it (:meth:`publish`)."""
        now = time.monotonic()
        if not force and not self.throttle.due(level, now):
            return False
        self.throttle.sent(level, now)
        return True

    def publish(self, name: str, hardware_id: str, level: bytes, message: str, values: dict,
                stamp_ns: int | None = None) -> None:
        """Publish the status (:func:`status_msg`)."""
        self.publisher.publish(status_msg(name, hardware_id, level, message, values, stamp_ns))
