"""One legitimate writer per topic: accept a subscription's messages only from expected nodes.

rclpy (Jazzy) does not tell a subscription callback which publisher sent a message, so the
check is on the ROS graph: a topic is *clean* while every publisher the graph lists on it
belongs to one of the expected nodes (by fully qualified node name) and the subscription has
matched no more publishers than the graph lists. While a foreign publisher is on the topic
every message of that topic is refused, because the legitimate ones cannot be told from the
forged ones. Each message costs one ``get_publisher_count()`` call; the graph is read only
when that count changes (and on :meth:`SourceGuard.refresh`, which the nodes call about once a
second, for a publisher that replaced another one with the count unchanged).

A publisher that has matched but that the graph does not list yet, or lists without its node
name (``_NODE_NAME_UNKNOWN_``: the endpoint is discovered before its node's name), is
*unverified*: its topic's messages are refused, without an alarm, until the graph knows it;
the nodes wait for :meth:`SourceGuard.settled` before they start, so this costs nothing at
start-up and a sample or two when a node restarts mid-run.

What this does not stop: a process that names its node like the expected one
(impersonation). DDS
security (SROS2 enclaves with a governance and permissions file per node) closes both on a
real ROS install; the README ("Reliability and security") says how.
"""
from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from rclpy.node import Node

#: longest wait (s) inside a callback for the graph to list a publisher that has matched
GRAPH_LAG_S = 0.02
GRAPH_POLL_S = 0.002
#: the name the graph (rmw_fastrtps) gives an endpoint whose node it has not discovered yet
UNKNOWN_NODE = '_NODE_NAME_UNKNOWN_'
#: a publisher still unknown by name after this long (s) is foreign (a non-ROS DDS writer)
UNKNOWN_GRACE_S = 2.0


def qualified(name: str, namespace: str) -> str:
    """``name`` as a fully qualified node name, relative names resolved in ``namespace``."""
    if name.startswith('/'):
        return name
    ns = namespace.rstrip('/')
    return f'{ns}/{name}'


@dataclass
class _TopicState:
    """What the guard knows about one watched subscription's topic."""

    expected: frozenset[str]        # fully qualified names of the legitimate writers
    matched: int = -1               # publisher count at the last verification
    foreign: tuple[str, ...] = ()   # foreign publishers (node names) at the last verification
    refused: int = 0                # messages refused on this topic
    unverified: bool = False        # a publisher the graph does not know by name (yet)
    unknown_since: float | None = None
    subs: list = field(default_factory=list)


class SourceGuard:
    """Checks, per message, that a topic's publishers are all legitimate.

    Args:
        node: the node whose subscriptions are watched (for the graph queries and the log).
        on_change: called with ``(topic, foreign_nodes)`` whenever a topic becomes foreign
            or clean again (after the log line), e.g. to publish diagnostics at once.
    """

    def __init__(self, node: Node,
                 on_change: Callable[[str, tuple[str, ...]], None] | None = None) -> None:
        self._node = node
        self._on_change = on_change
        self._topics: dict[str, _TopicState] = {}

    def watch(self, subscription, expected: Iterable[str]) -> None:
        """Accept ``subscription``'s messages only from the nodes ``expected`` (names relative
        to the node's namespace, or fully qualified)."""
        ns = self._node.get_namespace()
        names = frozenset(qualified(n, ns) for n in expected)
        if not names:
            raise ValueError(f'{subscription.topic_name}: no legitimate publisher given')
        state = self._topics.setdefault(subscription.topic_name, _TopicState(names))
        if state.expected != names:
            raise ValueError(f'{subscription.topic_name}: watched with two different sets of '
                             'legitimate publishers')
        state.subs.append(subscription)

    def allows(self, subscription) -> bool:
        """True if a message just received on ``subscription`` may be used; a refused one is
        counted."""
        state = self._topics[subscription.topic_name]
        matched = subscription.get_publisher_count()
        if matched != state.matched:
            self._verify(subscription.topic_name, state, matched, wait=True)
        elif state.unverified:     # ask the graph again, without waiting in the callback
            self._verify(subscription.topic_name, state, matched, wait=False)
        if state.foreign or state.unverified:
            state.refused += 1
            return False
        return True

    @property
    def unverified(self) -> tuple[str, ...]:
        """Topics with a publisher the graph does not know by name yet."""
        return tuple(t for t, s in self._topics.items() if s.unverified)

    def refresh(self) -> None:
        """Read the graph again for every watched topic (a foreign node that came or went
        without changing the matched count)."""
        for topic, state in self._topics.items():
            self._verify(topic, state, max(s.get_publisher_count() for s in state.subs),
                         wait=False)

    def settled(self) -> bool:
        """The graph knows, by node name, every publisher of every watched topic (read now;
        foreign ones included: they are refused, not waited for)."""
        self.refresh()
        return not any(s.unverified for s in self._topics.values())

    def _verify(self, topic: str, state: _TopicState, matched: int, wait: bool = True) -> None:
        deadline = time.monotonic() + (GRAPH_LAG_S if wait else 0.0)
        while True:
            infos = self._node.get_publishers_info_by_topic(topic)
            unknown = sum(1 for i in infos if i.node_name == UNKNOWN_NODE)
            unverified = unknown > 0 or len(infos) < matched
            if not unverified or time.monotonic() >= deadline:
                break
            time.sleep(GRAPH_POLL_S)
        names = [qualified(i.node_name, i.node_namespace) for i in infos
                 if i.node_name != UNKNOWN_NODE]
        foreign = tuple(sorted({n for n in names if n not in state.expected}))
        now = time.monotonic()
        if not unverified:
            state.unknown_since = None
        elif state.unknown_since is None:
            state.unknown_since = now
        elif now - state.unknown_since > UNKNOWN_GRACE_S:
            # never named: not a ROS node (or one the graph cannot see): foreign
            foreign = (*foreign, '<a publisher the graph never named>')
            unverified = False
        changed = foreign != state.foreign
        state.matched, state.foreign, state.unverified = matched, foreign, unverified
        if not changed:
            return
        log = self._node.get_logger()
        if foreign:
            log.error(f'foreign publisher on {topic}: {", ".join(foreign)} (expected only '
                      f'{", ".join(sorted(state.expected))}); refusing every message on this '
                      'topic while it is there')
        else:
            log.warning(f'{topic}: the foreign publisher is gone; accepting messages again '
                        f'({state.refused} refused so far)')
        if self._on_change is not None:
            self._on_change(topic, foreign)

    @property
    def foreign(self) -> dict[str, tuple[str, ...]]:
        """Topic -> foreign publishers, for the topics that have one now."""
        return {t: s.foreign for t, s in self._topics.items() if s.foreign}

    @property
    def refused(self) -> int:
        """Messages refused so far, all topics."""
        return sum(s.refused for s in self._topics.values())

    def refused_on(self, topic: str) -> int:
        """Messages refused so far on ``topic`` (a fully qualified topic name)."""
        state = self._topics.get(topic)
        return state.refused if state is not None else 0

    def status_values(self) -> dict[str, object]:
        """``foreign_publishers`` ('none' or ``topic: node, ...; ...``) and
        ``refused_messages``, for a diagnostics status."""
        foreign = self.foreign
        text = '; '.join(f'{t}: {", ".join(n)}' for t, n in sorted(foreign.items()))
        return {'foreign_publishers': text or 'none', 'refused_messages': self.refused}
