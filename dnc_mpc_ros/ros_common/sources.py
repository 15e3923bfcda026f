"""One legitimate writer per topic, pinned by its DDS endpoint (GID), not by its node's name.

Every subscription of a node's inputs is made through :meth:`SourceGuard.subscribe`, a
:class:`~dnc_mpc_ros.ros_common.pinned_subscription.GidSubscription` whose messages carry their
writer's endpoint GID. Per topic the guard knows the legitimate writers by node name
(``writers``) and pins, for each, one endpoint:

- **Pinning.** An expected writer is pinned when the graph lists exactly one endpoint of that
  node on the topic: at :meth:`settled` (which the nodes require before they activate or start
  a run), or at its first message. Two endpoints under one expected name and none pinned yet
  (a second process started with a legitimate node's name) is a *duplicate*: ERROR, both
  refused, and :meth:`settled` stays False, so the node does not activate.
- **Accepting.** A message is passed to the callback only if its GID is a pinned one. Every
  other writer, whatever its name, is refused and reported once at ERROR with its node name
  and GID, in the log and in ``foreign_publishers`` of /diagnostics, while the pinned writer's
  messages go on being used: a rogue costs the loop nothing but the refusals.
- **Re-pinning (a restart).** A message from another endpoint under a pinned writer's name is
  accepted, and that endpoint pinned instead (WARN naming both GIDs), only if the pinned one
  is gone: no longer in the graph, or silent on that topic for :data:`REPIN_SILENCE_S`. While
  the pinned writer is in the graph and sending, a second one under its name is an
  impersonator and refused (ERROR).
- **Unknown writers.** A GID the graph does not list yet (its endpoint is discovered after
  its first message, or the graph has it without its node's name: ``_NODE_NAME_UNKNOWN_``) is
  refused without an alarm for :data:`UNKNOWN_GRACE_S`, then reported as foreign.

What pinning cannot stop (see docs/reliability.md, "Security model"): a rogue that takes a
legitimate name *before* the genuine writer exists and is then alone (it is pinned, and the
genuine one is refused as the duplicate), or one that takes over the name of a writer that has
died or been silent for :data:`REPIN_SILENCE_S`. DDS security (SROS2 enclaves with signed
permissions per node) closes these on a ROS install with the security plugins.
"""
from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile

from dnc_mpc_ros.ros_common.pinned_subscription import (
    GID_SIZE,
    GidSubscription,
    create_gid_subscription,
    gid_hex,
)

#: longest wait (s) inside a callback for the graph to list the writer of a message
GRAPH_LAG_S = 0.02
GRAPH_POLL_S = 0.002
#: the name the graph (rmw_fastrtps) gives an endpoint whose node it has not discovered yet
UNKNOWN_NODE = '_NODE_NAME_UNKNOWN_'
#: a writer still unknown by name after this long (s) is foreign (a non-ROS DDS writer)
UNKNOWN_GRACE_S = 2.0
#: a pinned writer silent this long (s) on its topic may be replaced by a new endpoint under
#: its name (a restarted node whose old endpoint the graph still lists)
REPIN_SILENCE_S = 2.0
#: the reason of a refusal while the graph does not name the writer yet
UNVERIFIED = 'unverified'
#: a refused writer's GID is looked up in the graph again at most this often (s)
RECHECK_S = 0.5
#: ... and one the graph does not name yet at most this often (s): a look-up per message of
#: a flood that comes before its writer is named cost as much again as the take
UNVERIFIED_RECHECK_S = 0.001
#: a refused writer that left the graph stays reported this long after its last message (s)
FOREIGN_MEMORY_S = 2.0
#: wall s the graph must stay complete (:meth:`SourceGuard.settled` with ``pin=False``, and
#: the node's own matching) before a node pins its writers and goes on (a controller
#: activates, the recorder subscribes /clock): participants that already exist are discovered
#: meanwhile, so a duplicate of a legitimate writer's name among them is seen as one instead of
#: the endpoint discovered first being pinned
SETTLE_S = 0.3


class Steady:
    """Whether a condition has held without a break for ``hold_s`` wall s (the settle of a
    node's graph before it pins, :data:`SETTLE_S`)."""

    def __init__(self, hold_s: float = SETTLE_S) -> None:
        self.hold_s = hold_s
        #: the monotonic time since which the condition has held, None while it does not
        self.since: float | None = None

    def update(self, ok: bool, now: float) -> bool:
        """Note the condition (``ok``) at monotonic time ``now``; True once it has held for
        ``hold_s`` (a False in between starts the wait again)."""
        if not ok:
            self.since = None
        elif self.since is None:
            self.since = now
        return self.since is not None and now - self.since >= self.hold_s


def qualified(name: str, namespace: str) -> str:
    """``name`` as a fully qualified node name, relative names resolved in ``namespace``."""
    if name.startswith('/'):
        return name
    ns = namespace.rstrip('/')
    return f'{ns}/{name}'


def _gid(info) -> bytes:
    """The endpoint GID of a graph entry (``TopicEndpointInfo``), as messages carry it."""
    return bytes(info.endpoint_gid)[:GID_SIZE]


def _by_name(infos) -> dict[str, list[bytes]]:
    """Qualified node name -> the GIDs of its endpoints, of the graph entries the graph names
    (``_NODE_NAME_UNKNOWN_`` ones left out)."""
    out: dict[str, list[bytes]] = {}
    for i in infos:
        if i.node_name != UNKNOWN_NODE:
            out.setdefault(qualified(i.node_name, i.node_namespace), []).append(_gid(i))
    return out


@dataclass
class _Refused:
    """A writer whose messages are refused on one topic."""

    name: str                      # its node (qualified), or a description if unnamed
    reason: str
    first: float                   # monotonic s of its first refused message
    last: float                    # ... of its latest
    checked: float                 # when the graph was last asked about it
    count: int = 0
    reported: bool = False         # logged at ERROR


@dataclass
class _TopicState:
    """What the guard knows about one topic."""

    expected: frozenset[str]                                  # legitimate writers' nodes
    pins: dict[str, bytes] = field(default_factory=dict)      # node -> pinned GID
    heard: dict[bytes, float] = field(default_factory=dict)   # pinned GID -> last message
    writers: dict[bytes, _Refused] = field(default_factory=dict)   # refused GIDs
    present: dict[bytes, str] = field(default_factory=dict)   # foreign GIDs in the graph
    duplicates: tuple[str, ...] = ()                          # expected names twice, unpinned
    refused: int = 0
    held: tuple | None = None        # (data, gid, subscription) of an unverified writer
    subs: list = field(default_factory=list)


class SourceGuard:
    """Pins one endpoint per legitimate writer of each input topic and passes on only the
    messages of pinned endpoints.

    Args:
        node: the node whose subscriptions these are (graph queries, the log).
        on_change: called with ``(topic, foreign)`` whenever the set of foreign writers of a
            topic changes (after the log line), e.g. to publish diagnostics at once.
    """

    def __init__(self, node: Node,
                 on_change: Callable[[str, tuple[str, ...]], None] | None = None) -> None:
        self._node = node
        self._on_change = on_change
        self._topics: dict[str, _TopicState] = {}

    # ------------------------------------------------------------------ subscriptions
    def subscribe(self, msg_type, topic: str, callback: Callable[[object], None],
                  qos: QoSProfile, writers: Iterable[str], raw: bool = False,
                  keep_unverified: bool = False) -> GidSubscription:
        """A subscription whose ``callback(msg)`` gets only the messages of the pinned
        endpoints of ``writers`` (node names relative to the node's namespace, or fully
        qualified). ``keep_unverified``: the latest message of a writer the graph does not
        name yet is kept and delivered once the graph names it as a legitimate writer (a
        latched message sent once, to a node that has just started)."""
        ns = self._node.get_namespace()
        names = frozenset(qualified(n, ns) for n in writers)
        if not names:
            raise ValueError(f'{topic}: no legitimate publisher given')

        def admit(gid: bytes, data: bytes) -> bool:
            if self.accepts(state, sub.topic_name, gid):
                return True
            if keep_unverified and state.writers[gid].reason == UNVERIFIED:
                state.held = (data, gid, sub)
            return False

        # KEEP_ALL: the topics are keyless, so a depth would be shared by every writer and a
        # flooding rogue could push the pinned writer's messages out before they are taken
        reader_qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=qos.depth,
                                reliability=qos.reliability, durability=qos.durability)
        sub = create_gid_subscription(self._node, msg_type, topic,
                                      lambda msg, gid: callback(msg), reader_qos, raw, admit)
        state = self._topics.setdefault(sub.topic_name, _TopicState(names))
        if state.expected != names:
            sub.destroy()
            raise ValueError(f'{sub.topic_name}: watched with two different sets of '
                             'legitimate publishers')
        state.subs.append(sub)
        return sub

    def destroy(self) -> None:
        """Destroy every subscription made here."""
        for state in self._topics.values():
            for sub in state.subs:
                sub.destroy()
            state.subs.clear()

    # ------------------------------------------------------------------ per message
    def accepts(self, state: _TopicState, topic: str, gid: bytes) -> bool:
        """True if a message of ``gid`` on ``topic`` may be used (a refused one is counted)."""
        now = time.monotonic()
        if gid in state.heard:
            state.heard[gid] = now
            return True
        known = state.writers.get(gid)
        if known is None or known.reason == UNVERIFIED:
            # asked again (at most every UNVERIFIED_RECHECK_S), waiting only for the first:
            # the graph names a legitimate writer a moment after its first messages (a restart)
            if known is not None and now - known.checked < UNVERIFIED_RECHECK_S:
                return self._refuse(topic, state, gid, known.name, UNVERIFIED, now,
                                    alarm=False)
            return self._judge(topic, state, gid, now, wait=known is None)
        if now - known.checked < RECHECK_S:
            return self._refuse(topic, state, gid, known.name, known.reason, now)
        return self._judge(topic, state, gid, now)

    def _judge(self, topic: str, state: _TopicState, gid: bytes, now: float,
               wait: bool = True) -> bool:
        infos = self._graph(topic, gid if wait else None)
        info = next((i for i in infos if _gid(i) == gid), None)
        if info is None or info.node_name == UNKNOWN_NODE:
            seen = state.writers.get(gid)
            if seen is None or now - seen.first <= UNKNOWN_GRACE_S:
                refused = self._refuse(topic, state, gid, '<a writer the graph does not name '
                                       'yet>', UNVERIFIED, now, alarm=False)
                state.writers[gid].checked = now
                return refused
            return self._refuse(topic, state, gid, '<a writer the graph never named>',
                                'not a ROS node the graph knows', now)
        name = qualified(info.node_name, info.node_namespace)
        if name not in state.expected:
            return self._refuse(topic, state, gid, name, 'not a writer of this topic', now)
        same = _by_name(infos)[name]
        pinned = state.pins.get(name)
        if pinned is None:
            if len(same) > 1:
                return self._refuse(topic, state, gid, name, f'{len(same)} endpoints named '
                                    f'{name} on this topic (a duplicate node name)', now)
            self._pin(topic, state, name, gid, now)
            return True
        old_here = pinned in same
        silent = now - state.heard.get(pinned, now)
        if not old_here or silent > REPIN_SILENCE_S:
            why = ('gone from the graph' if not old_here else f'silent for {silent:.1f} s')
            self._node.get_logger().warning(
                f'{topic}: the pinned writer {name} (gid {gid_hex(pinned)}) is {why}; '
                f're-pinned to its new endpoint (gid {gid_hex(gid)}): a restart')
            state.heard.pop(pinned, None)
            self._pin(topic, state, name, gid, now, log=False)
            return True
        return self._refuse(topic, state, gid, name, f'a second endpoint named {name} while '
                            f'the pinned one (gid {gid_hex(pinned)}) is alive: impersonation',
                            now)

    def _pin(self, topic: str, state: _TopicState, name: str, gid: bytes, now: float,
             log: bool = True) -> None:
        state.pins[name] = gid
        state.heard[gid] = now
        state.writers.pop(gid, None)
        if state.present.pop(gid, None) is not None:
            self._changed(topic, state)
        if log:
            self._node.get_logger().info(f'{topic}: writer {name} pinned (gid {gid_hex(gid)})')

    def _refuse(self, topic: str, state: _TopicState, gid: bytes, name: str, reason: str,
                now: float, alarm: bool = True) -> bool:
        w = state.writers.get(gid)
        if w is None:
            w = state.writers[gid] = _Refused(name, reason, now, now, now)
        elif w.name != name or w.reason != reason:
            w.name, w.reason, w.checked = name, reason, now
        elif now - w.checked >= RECHECK_S:
            w.checked = now
        w.count += 1
        w.last = now
        state.refused += 1
        if alarm and not w.reported:
            w.reported = True
            self._node.get_logger().error(
                f'foreign publisher on {topic}: {name} (gid {gid_hex(gid)}): {reason}; only '
                f'{self._pinned_text(state)} is accepted, its messages go on being used')
            state.present.setdefault(gid, name)
            self._changed(topic, state)
        return False

    def _pinned_text(self, state: _TopicState) -> str:
        if not state.pins:
            return ', '.join(sorted(state.expected)) + ' (not pinned yet)'
        return ', '.join(f'{n} (gid {gid_hex(g)})' for n, g in sorted(state.pins.items()))

    def _graph(self, topic: str, gid: bytes | None = None) -> list:
        """The graph's publishers of ``topic``; with ``gid``, waits up to GRAPH_LAG_S for it
        to be listed by name."""
        deadline = time.monotonic() + (GRAPH_LAG_S if gid is not None else 0.0)
        while True:
            infos = self._node.get_publishers_info_by_topic(topic)
            if gid is None or any(_gid(i) == gid and i.node_name != UNKNOWN_NODE
                                  for i in infos):
                return infos
            if time.monotonic() >= deadline:
                return infos
            time.sleep(GRAPH_POLL_S)

    # ------------------------------------------------------------------ the graph
    def settled(self, pin: bool = True) -> bool:
        """Every watched topic's publishers are known by name, no expected writer has two
        endpoints unpinned, and (``pin``) each expected writer the graph lists is pinned
        (read now; foreign writers are refused, not waited for). ``pin=False`` only looks: a
        node that waits for the graph to stay complete pins once it has (a duplicate that is
        discovered a moment later is then seen as one, not refused as an impostor of the
        writer that happened to be discovered first)."""
        ok = True
        for topic, state in list(self._topics.items()):   # a delivery may subscribe more
            ok &= self._survey(topic, state, pin=pin)
        return ok

    def refresh(self) -> None:
        """Read the graph again for every watched topic: foreign writers that came (reported
        at ERROR before they send) or went."""
        for topic, state in list(self._topics.items()):   # a delivery may subscribe more
            self._survey(topic, state, pin=False)

    def _survey(self, topic: str, state: _TopicState, pin: bool) -> bool:
        infos = self._graph(topic)
        now = time.monotonic()
        matched = max((s.get_publisher_count() for s in state.subs), default=0)
        unverified = (any(i.node_name == UNKNOWN_NODE for i in infos) or len(infos) < matched)
        by_name = _by_name(infos)
        pinned = set(state.pins.values())
        duplicates = []
        for name in sorted(state.expected):
            gids = by_name.get(name, [])
            if name in state.pins or not gids:
                continue
            if len(gids) > 1:
                duplicates.append(name)
            elif pin:
                self._pin(topic, state, name, gids[0], now)
                pinned.add(gids[0])
        duplicates = tuple(duplicates)
        if duplicates != state.duplicates and duplicates:
            self._node.get_logger().error(
                f'{topic}: {", ".join(duplicates)} has more than one endpoint (a duplicate '
                'node name): refusing them all and not starting until one is gone')
        state.duplicates = duplicates
        present = {}
        for name, gids in by_name.items():
            for g in gids:
                if g not in pinned and not self._candidate(state, name, gids, now):
                    present[g] = name
        for g, w in list(state.writers.items()):   # refused ones that left
            if g not in present and now - w.last > FOREIGN_MEMORY_S:
                del state.writers[g]
        for g, w in state.writers.items():
            if w.reported and now - w.last <= FOREIGN_MEMORY_S:
                present.setdefault(g, w.name)
        if present != state.present:
            came = {g: n for g, n in present.items() if g not in state.present}
            gone = {g: n for g, n in state.present.items() if g not in present}
            log = self._node.get_logger()
            for g, n in came.items():
                w = state.writers.get(g)
                if w is None or not w.reported:
                    log.error(f'foreign publisher on {topic}: {n} (gid {gid_hex(g)}); only '
                              f'{self._pinned_text(state)} is accepted')
                    if w is not None:
                        w.reported = True
            for g, n in gone.items():
                log.warning(f'{topic}: the foreign publisher {n} (gid {gid_hex(g)}) is gone '
                            f'({state.refused} messages refused on this topic so far)')
            state.present = present
            self._changed(topic, state)
        if state.held is not None:
            data, gid, sub = state.held
            w = state.writers.get(gid)
            if w is None or w.reason != UNVERIFIED or now - w.first > UNKNOWN_GRACE_S:
                state.held = None
            elif any(gid in g for g in by_name.values()):
                state.held = None
                w.checked = -RECHECK_S
                if self.accepts(state, topic, gid):
                    sub.callback(sub.message(data), gid)
        return not unverified and not duplicates

    @staticmethod
    def _candidate(state: _TopicState, name: str, gids: list[bytes], now: float) -> bool:
        """An unpinned endpoint of ``name`` (one of ``gids``, the graph's endpoints of that
        node) that its first message would pin: the only one of an expected writer not pinned
        yet, or the only new one of a pinned writer that is gone or silent (a restart)."""
        if name not in state.expected:
            return False
        pinned = state.pins.get(name)
        if pinned is None:
            return len(gids) == 1
        others = [g for g in gids if g != pinned]
        gone = pinned not in gids or now - state.heard.get(pinned, now) > REPIN_SILENCE_S
        return gone and len(others) == 1

    def _changed(self, topic: str, state: _TopicState) -> None:
        if self._on_change is not None:
            self._on_change(topic, self._foreign_of(state))

    @staticmethod
    def _foreign_of(state: _TopicState) -> tuple[str, ...]:
        return tuple(sorted(f'{n} (gid {gid_hex(g)})' for g, n in state.present.items()))

    # ------------------------------------------------------------------ reporting
    @property
    def duplicates(self) -> dict[str, tuple[str, ...]]:
        """Topic -> expected writers with more than one endpoint and none pinned."""
        return {t: s.duplicates for t, s in self._topics.items() if s.duplicates}

    @property
    def foreign(self) -> dict[str, tuple[str, ...]]:
        """Topic -> the foreign writers (``node (gid ...)``) there now or refused lately."""
        return {t: self._foreign_of(s) for t, s in self._topics.items() if s.present}

    def pinned_text(self, topic: str) -> str:
        """The pinned writers of ``topic`` as the log names them (``/vehicle_sim (gid ...)``),
        or the expected ones, not pinned yet."""
        state = self._state(topic)
        return 'its writer' if state is None else self._pinned_text(state)

    def _state(self, topic: str) -> _TopicState | None:
        return self._topics.get(self._node.resolve_topic_name(topic))

    def pinned(self, topic: str) -> dict[str, str]:
        """The pinned endpoints of ``topic``: node -> GID (dotted hex)."""
        state = self._state(topic)
        return {} if state is None else {n: gid_hex(g) for n, g in state.pins.items()}

    def refusals(self, topic: str) -> dict[str, tuple[str, str, int]]:
        """The writers refused on ``topic`` (still remembered): GID (dotted hex) -> (node,
        reason, messages refused)."""
        state = self._state(topic)
        return {} if state is None else {gid_hex(g): (w.name, w.reason, w.count)
                                         for g, w in state.writers.items()}

    @property
    def refused(self) -> int:
        """Messages refused so far, all topics."""
        return sum(s.refused for s in self._topics.values())

    def refused_on(self, topic: str) -> int:
        """Messages refused so far on ``topic``."""
        state = self._state(topic)
        return state.refused if state is not None else 0

    def status_values(self) -> dict[str, object]:
        """``foreign_publishers`` ('none' or ``topic: node (gid ...), ...; ...``) and
        ``refused_messages``, for a diagnostics status."""
        foreign = self.foreign
        text = '; '.join(f'{t}: {", ".join(n)}' for t, n in sorted(foreign.items()))
        return {'foreign_publishers': text or 'none', 'refused_messages': self.refused}
