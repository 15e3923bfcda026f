"""Did every published message reach the bag? Publisher counts against recorded counts.

Every node of the contract reports, in each of its ``/diagnostics`` statuses, how many
messages it has published on each per-sample topic: a value ``published.<topic>`` per topic
(fully qualified topic names; ``/diagnostics`` counts that node's statuses, the one carrying
the value included). What a publisher sent before the recording began is not expected in it,
so the reference is the publisher's *first* status in the recording: a recording is complete
when, at its end, every topic holds at least as many messages as its publisher's last status
says were published since its first one (messages published before the first or after the
last status may be in the bag too, so "at least"); for ``/diagnostics`` the count is per
status name and exact (``last - first + 1``). Anything less is a gap: named, counted, and an
error (the recorder exits non-zero, ``dnc-mpc run`` marks the strategy failed).

A run whose publishers start after the recorder (``dnc-mpc run``, the launch file: the
simulator waits for the recorder, and its first status says 0 samples) is so checked from its
first message on. A node that restarts (a count of its own went back) is expected to have
recorded every per-sample message of its new life: the recorder was running before that life
began, and a node publishes those only once it has matched its subscribers, so one sent before
the recorder had matched it is a gap, not an excuse.

What no publisher's count can show, a run's samples that never reached the recording at all
(its recorder was killed, or frozen until the plant had gone), :func:`missing_samples` finds
against the run's own sample count.

This module holds no ROS code: the recorder feeds a :class:`DeliveryLedger` as messages come
in, :func:`check_messages` feeds one from a bag read back.
"""
from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

#: prefix of the diagnostics values that carry a publisher's own counts
PUBLISHED_PREFIX = 'published.'
#: the diagnostics topic, counted per status name
DIAGNOSTICS_TOPIC = '/diagnostics'


def published_values(counts: Mapping[str, int]) -> dict[str, int]:
    """``{'published.<topic>': n}`` for a diagnostics status, from topic -> count."""
    return {f'{PUBLISHED_PREFIX}{topic}': int(n) for topic, n in counts.items()}


@dataclass(frozen=True)
class Gap:
    """Messages a publisher sent on a topic that the recording does not hold."""

    topic: str
    source: str          # the diagnostics status name of the publisher(s)
    published: int
    recorded: int

    @property
    def lost(self) -> int:
        return self.published - self.recorded

    def line(self) -> str:
        """One line for the log and the run table."""
        return (f'{self.topic}: recorded {self.recorded} of {self.published} published by '
                f'{self.source} ({self.lost} lost)')


@dataclass(frozen=True)
class MissingSamples:
    """Samples of a run that its recording does not hold, against the run's sample count."""

    expected: int        # samples 0 .. expected - 1 of a complete run
    held: int            # of those, the samples the recording holds
    first: int           # the first sample it does not hold
    sample_time_ns: int  # Ts, ns: sample k is stamped k Ts

    @property
    def missing(self) -> int:
        return self.expected - self.held

    def line(self) -> str:
        """One line for the run's report."""
        return (f'the bag holds {self.held} of the {self.expected} samples of the run; '
                f'{self.missing} missing, the first of them sample {self.first} '
                f'(t = {self.first * self.sample_time_ns / 1e9:g} s)')

    def as_dict(self) -> dict[str, float]:
        """The numbers, for a run's JSON summary."""
        return {'expected_samples': self.expected, 'samples_recorded': self.held,
                'samples_missing': self.missing, 'first_missing_sample': self.first,
                'first_missing_t_s': self.first * self.sample_time_ns / 1e9}


def missing_samples(sample_stamps_ns: Iterable[int], expected: int,
                    sample_time_ns: int) -> MissingSamples | None:
    """The samples 0 .. ``expected`` - 1 (sample k stamped k ``sample_time_ns``) that are not
    among ``sample_stamps_ns`` (the stamps of the samples a recording holds), or None when it
    holds them all. Stamps off the grid or beyond the run are ignored."""
    held = {k for k, rest in (divmod(int(ns), sample_time_ns) for ns in sample_stamps_ns)
            if rest == 0 and 0 <= k < expected}
    if len(held) == expected:
        return None
    first = next(k for k in range(expected) if k not in held)
    return MissingSamples(expected, len(held), first, sample_time_ns)


class DeliveryLedger:
    """Recorded counts per topic, and the publishers' last reported counts.

    Feed it every recorded message with :meth:`recorded`, and every recorded
    ``/diagnostics`` status with :meth:`status`; :meth:`gaps` compares.
    """

    def __init__(self) -> None:
        self.counts: Counter[str] = Counter()              # topic -> messages recorded
        self.statuses: Counter[str] = Counter()            # status name -> diagnostics recorded
        self.reported: dict[str, dict[str, int]] = {}      # status name -> topic -> published
        self.first: dict[str, dict[str, int]] = {}         # the same, at the first status
        self.carry: dict[str, dict[str, int]] = {}         # earlier lives of a restarted node
        self.restarts: Counter[str] = Counter()

    def recorded(self, topic: str, n: int = 1) -> None:
        """``n`` messages on ``topic`` reached the recording."""
        self.counts[topic] += n

    def status(self, name: str, values: Mapping[str, str]) -> None:
        """A recorded diagnostics status of ``name`` with its key/value pairs (strings); its
        ``published.*`` values (unparsable ones are ignored) replace the earlier ones."""
        self.statuses[name] += 1
        reported = {}
        for key, value in values.items():
            if not key.startswith(PUBLISHED_PREFIX):
                continue
            try:
                reported[key[len(PUBLISHED_PREFIX):]] = int(value)
            except (TypeError, ValueError):
                continue
        if not reported:
            return
        previous = self.reported.get(name)
        if previous is not None and (
                reported.get(DIAGNOSTICS_TOPIC, 1) <= previous.get(DIAGNOSTICS_TOPIC, 0)
                or any(reported.get(topic, n) < n for topic, n in previous.items())):
            # its own status count went back: the node restarted. What its earlier life
            # published since its first recorded status is expected. The recorder was
            # running before the new life began, so every per-sample message of the new life
            # is expected (a node publishes those only once it has matched its subscribers:
            # one sent before the recorder matched it is lost, and reported); its statuses
            # count from its own first recorded one, as for the first life (a node reports
            # from its start on, before discovery is done)
            self.restarts[name] += 1
            done = self.carry.setdefault(name, {})
            for topic, n in self._since(name).items():
                done[topic] = done.get(topic, 0) + n
            self.first[name] = {topic: (n if topic == DIAGNOSTICS_TOPIC else 0)
                                for topic, n in reported.items()}
        self.reported[name] = reported
        base = self.first.setdefault(name, dict(reported))
        for topic in reported:
            base.setdefault(topic, 0)     # a topic first published after the first status

    def _since(self, name: str) -> dict[str, int]:
        """What ``name``'s current life reported publishing since its first recorded status
        (statuses: that one included)."""
        first = self.first[name]
        return {topic: n - first.get(topic, 0) + (1 if topic == DIAGNOSTICS_TOPIC else 0)
                for topic, n in self.reported[name].items()}

    def answered_samples(self, command_suffix: str = '/torque_cmd') -> int:
        """The most samples any one command topic's publisher reported answering since its
        first recorded status: every one of them was a sample the plant published."""
        return max((n for name in self.reported for topic, n in self._since(name).items()
                    if topic.endswith(command_suffix)), default=0)

    def implied_gaps(self, sample_topics: Iterable[str], source: str) -> list[Gap]:
        """Per-sample topics of the plant holding fewer messages than the samples the
        controllers answered (less one: the first answer may be to a sample published before
        the recording began). This catches a plant whose last status never reached the
        recording (a recorder frozen until the plant had gone)."""
        implied = self.answered_samples() - 1
        return [Gap(topic, f'{source} (implied: the controllers answered {implied + 1} '
                           'samples)', implied, self.counts[topic])
                for topic in sample_topics if self.counts[topic] < implied]

    def gaps(self, topics: Iterable[str] | None = None) -> list[Gap]:
        """Every topic (of ``topics``, default every topic a publisher reported) whose
        recording holds fewer messages than its publishers reported."""
        wanted = None if topics is None else set(topics)
        per_topic: dict[str, list[tuple[str, int]]] = {}
        for name in self.reported:
            since, done = self._since(name), self.carry.get(name, {})
            for topic in since.keys() | done.keys():
                if wanted is None or topic in wanted:
                    per_topic.setdefault(topic, []).append(
                        (name, since.get(topic, 0) + done.get(topic, 0)))
        out = []
        for topic, sources in sorted(per_topic.items()):
            if topic == DIAGNOSTICS_TOPIC:
                for name, n in sources:
                    if self.statuses[name] < n:
                        out.append(Gap(topic, name, n, self.statuses[name]))
                continue
            published = sum(n for _, n in sources)
            if self.counts[topic] < published:
                out.append(Gap(topic, ', '.join(sorted(name for name, _ in sources)),
                               published, self.counts[topic]))
        return out


def check_messages(messages: Iterable, topics: Iterable[str]) -> list[Gap]:
    """The gaps of a recording read back: ``messages`` as ``recording.read_bag`` returns them
    (``.topic`` and ``.msg``; DiagnosticArray messages on ``/diagnostics``), ``topics`` the
    topics the recording was made of (a publisher's counts for other topics are ignored)."""
    ledger = DeliveryLedger()
    for m in messages:
        ledger.recorded(m.topic)
        if m.topic == DIAGNOSTICS_TOPIC:
            for status in m.msg.status:
                ledger.status(status.name, {kv.key: kv.value for kv in status.values})
    return ledger.gaps(topics)
