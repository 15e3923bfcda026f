"""Impersonation in closed loop: the whole system (:func:`~dnc_mpc_ros.faults.rigs.system_rig`:
``vehicle_sim``, the four wheel controllers, the recorder; lock-step) with an impostor under a
legitimate node's own name there while the genuine writer is alive: a process of its own
(:mod:`~dnc_mpc_ros.faults.impostor` ``--forge``) whose publishers join once the node under
attack has pinned the genuine writer, before sample 0 (the simulator's ``start_delay``), and
that from sample 1 on sends a plausible, wrong message ahead of each genuine one (the
simulator's states, a wheel's torque command, a peer's plans).

The verdict is the closed loop's: the run's stage cost, computed from its bag the way ``dnc-mpc
run`` scores a run, within :data:`COST_TOLERANCE` of the same rig run undisturbed
(:func:`~dnc_mpc_ros.faults.rigs.undisturbed_reference`, measured once per suite run); the
impostor reported at ERROR with its GID by every node it attacked; no applied torque beyond the
limit; the bag complete. The recorder pins the writer of each topic as the controllers and the
simulator do: it refuses the impostor (ERROR with its GID, the count at its close) and the bag
holds none of the messages the impostor recorded sending, which is checked, so the bag is
scored as it is.
"""
from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

from dnc_mpc_ros import interface as ifc

from dnc_mpc_ros.faults.cases.impersonation import (
    FORGED_OFFSET,
    FORGED_PLAN_OFFSET,
    FORGED_TORQUE_OFFSET,
    IMPERSONATION,
)
from dnc_mpc_ros.faults.cases.rogues import PINNED_WRITER
from dnc_mpc_ros.faults.harness import (
    TORQUE_LIMIT,
    TS_NS,
    Case,
    CaseContext,
    Evidence,
    check_alive,
    designed_controller,
    no_traceback,
)
from dnc_mpc_ros.faults.impostor import READY, read_record
from dnc_mpc_ros.faults.rigs import (
    SIM_DIAG,
    W,
    Rogue,
    SystemRig,
    check_rogue_reported,
    endpoint_gids,
    scored_bag,
    stop_others,
    stop_recorder,
    system_rig,
    undisturbed_reference,
)

#: the largest relative difference of the attacked run's closed-loop cost from the undisturbed
#: run's (issue 21)
COST_TOLERANCE = 0.05
#: the scenario, s: the cornering start; nearly all of the cost is that of its transient, in
#: the first seconds, which the impostor attacks from sample 1 on (docs/faults.md)
DURATION = 15.0
#: the simulator's wall time between everything ready and sample 0, s: the impostor joins then
#: (the same in the undisturbed reference, so that the two runs are one rig)
START_DELAY_S = 3.0
#: the harness node that hears the impostor's topics (never a publisher)
LISTENER = 'fault_listener'
#: the iterations of the dnc_iter case, and the peer whose plans are forged
ITERATIONS = 2
PEER = 'front_right'
#: in the case directory: the impostor makes its publishers once GO_FILE exists, and writes
#: what it sent to RECORD_FILE at exit
GO_FILE = 'impostor.go'
RECORD_FILE = 'impostor_sent.txt'


def _key(topic: str, msg) -> tuple[str, int, str]:
    """What tells the messages of a topic apart: the stamp and the frame (a plan's round)."""
    from dnc_mpc_ros.ros_common.messages import stamp_to_ns
    return topic.lstrip('/'), stamp_to_ns(msg.header.stamp), msg.header.frame_id


@dataclass
class Attack:
    """One closed-loop impersonation: the impostor's name, what it forges (``--forge`` of
    :mod:`~dnc_mpc_ros.faults.impostor`) on which topics, with which ``--wheel`` and
    ``--offset``; the nodes under attack (process names), their status on /diagnostics and
    its refusal counter, and what their log says once the genuine writer is pinned; the mode
    of the run."""

    name: str
    forge: str
    topics: list[str]
    offset: list[float]
    attacked: list[str]
    diag: Callable[[str], str]
    counter: str
    pinned: str
    wheel: str = W
    mode: str = 'dnc'
    iterations: int = 0


def _controller_diag(name: str) -> str:
    return f'wheel_controller/{name[len("wheel_controller_"):]}'


def _attacks() -> dict[str, Attack]:
    wheels = [ifc.wheel_node_name(w) for w in ifc.WHEELS]
    peer = ifc.wheel_node_name(PEER)
    return {
        'states': Attack(ifc.SIMULATOR_NODE, 'states', list(ifc.STATE_TOPICS),
                         [float(v) for v in FORGED_OFFSET], wheels, _controller_diag,
                         'refused_messages', 'active: '),
        'command': Attack(ifc.wheel_node_name(W), 'command', [ifc.torque_cmd_topic(W)],
                          [FORGED_TORQUE_OFFSET], [ifc.SIMULATOR_NODE], lambda p: SIM_DIAG,
                          f'refused_commands.{W}', f'writer /{ifc.wheel_node_name(W)} pinned'),
        'plans': Attack(peer, 'plans', [ifc.plan_topic(PEER)], [FORGED_PLAN_OFFSET],
                        [n for n in wheels if n != peer], _controller_diag, 'refused_messages',
                        'active: ', wheel=PEER, mode='dnc_iter', iterations=ITERATIONS),
    }


class Arrivals:
    """A harness listener (:data:`LISTENER`) of the impostor's topics: every message in the
    order it arrived (keep-all), to tell afterwards whether the impostor's came first."""

    def __init__(self, ctx: CaseContext, topics) -> None:
        from rclpy.qos import HistoryPolicy, QoSProfile

        from dnc_mpc_ros.recording.bags import message_class
        from dnc_mpc_ros.ros_common.messages import SAMPLE_QOS
        self.node = ctx.ros.node(LISTENER)
        self.seen: list[tuple[tuple, object]] = []
        qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=SAMPLE_QOS.depth,
                         reliability=SAMPLE_QOS.reliability, durability=SAMPLE_QOS.durability)
        for t in topics:
            self.node.create_subscription(message_class(ifc.TOPIC_TYPES[t]), t,
                                          lambda m, t=t: self.seen.append((_key(t, m), m)), qos)


class Forgeries:
    """What the impostor sent (its ``--record``), by topic, stamp and round."""

    def __init__(self, record: list[tuple[str, bytes]]) -> None:
        from rclpy.serialization import deserialize_message

        from dnc_mpc_ros.recording.bags import message_class
        self.by_key: dict[tuple, list] = {}
        for topic, data in record:
            msg = deserialize_message(data, message_class(ifc.TOPIC_TYPES[topic]))
            self.by_key.setdefault(_key(topic, msg), []).append(msg)
        self.topics = {k[0] for k in self.by_key}

    def __len__(self) -> int:
        return sum(len(v) for v in self.by_key.values())

    def of(self, topic: str, msg) -> bool:
        """``msg`` on ``topic`` is one the impostor sent."""
        return any(msg == m for m in self.by_key.get(_key(topic, msg), ()))

    def leave_out(self, message) -> bool:
        """A bag message (:class:`~dnc_mpc_ros.recording.bags.BagMessage`) is the
        impostor's."""
        topic = message.topic.lstrip('/')
        return topic in self.topics and self.of(topic, message.msg)

    def samples(self) -> list[int]:
        return sorted({k[1] // TS_NS for k in self.by_key})

    def first(self, arrivals: Arrivals) -> int:
        """Of the impostor's messages, how many reached the listener before the genuine
        message of their stamp (and round)."""
        order: dict[tuple, bool] = {}
        for key, msg in arrivals.seen:
            order.setdefault(key, self.of(key[0], msg))
        return sum(order.get(k, False) for k in self.by_key)


def _impostor_argv(attack: Attack, ctx: CaseContext, rig: SystemRig) -> list[str]:
    return [sys.executable, '-m', 'dnc_mpc_ros.faults.impostor', attack.name,
            *(f'{t}={ifc.TOPIC_TYPES[t]}' for t in attack.topics), '--forge', attack.forge,
            '--go', str(ctx.workdir / GO_FILE), '--record', str(ctx.workdir / RECORD_FILE),
            '--last', str(rig.n), '--wheel', attack.wheel,
            '--offset', ','.join(f'{v:g}' for v in attack.offset),
            '--limit', f'{TORQUE_LIMIT:g}', '--iterations', str(max(attack.iterations, 1)),
            '--horizon', str(designed_controller().design.N), '--ts-ns', str(TS_NS)]


def _join(ctx: CaseContext, rig: SystemRig, attack: Attack, proc) -> Rogue:
    """Let the impostor make its publishers (the genuine writer pinned) and wait until they
    matched every subscription and the graph names them; its GIDs."""
    node = rig.probe.node
    genuine = {t: endpoint_gids(node, t, attack.name) for t in attack.topics}
    subs = min(len(node.get_subscriptions_info_by_topic('/' + t)) for t in attack.topics)
    (ctx.workdir / GO_FILE).write_text(f'{subs}\n')
    ctx.wait_log(proc, READY, 20.0)
    ctx.wait(lambda: all(len(endpoint_gids(node, t, attack.name) - genuine[t]) == 1
                         for t in attack.topics), 10.0, 'the impostor in the graph')
    ctx.sleep(0.5)                     # in everyone's graph
    gids = {t: g for t in attack.topics for g in endpoint_gids(node, t, attack.name)
            - genuine[t]}
    return Rogue(attack.name, None, {}, gids)


def _check_recorder_refused(ev: Evidence, rig: SystemRig, bag, attack: Attack, rogue: Rogue,
                            forged: Forgeries) -> None:
    """The recorder refused the impostor on each topic it forged (ERROR naming its GID, the
    close's count of its messages) and the bag holds none of what the impostor sent."""
    from dnc_mpc_ros.recording.bags import read_bag
    log = rig.rec.log()
    for t in attack.topics:
        gid = rogue.gids[t]
        sent = sum(len(v) for k, v in forged.by_key.items() if k[0] == t)
        named = [ln for ln in log.splitlines()
                 if f'foreign publisher on /{t}: /{attack.name}' in ln and gid in ln]
        counted = f'/{t}: refused {sent} messages on arrival' in log
        ev.check(bool(named) and counted,
                 f'the recorder refused the impostor on /{t} (ERROR with gid {gid}), and its '
                 f'close counts the {sent} it sent there' if named and counted else
                 f'the recorder on /{t}: ERROR naming gid {gid} '
                 f'{"logged" if named else "missing"}; a close count of {sent} refused '
                 f'{"logged" if counted else "missing"}')
    held = sum(forged.leave_out(m) for m in read_bag(bag))
    ev.check(held == 0, "the bag holds none of the impostor's messages" if held == 0 else
             f"the bag holds {held} of the impostor's messages")


def _closed_loop_body(kind: str):
    """The undisturbed reference (measured once), then the same rig with the impostor of
    ``kind`` (:func:`_attacks`)."""
    def body(ctx: CaseContext, ev: Evidence) -> None:
        attack = _attacks()[kind]
        rig_kw = dict(mode=attack.mode, iterations=attack.iterations, duration=DURATION,
                      sim_params={'start_delay': START_DELAY_S})
        ref = undisturbed_reference(ctx, **rig_kw)
        rig = system_rig(ctx, wait_start=False, **rig_kw)
        arrivals = Arrivals(ctx, attack.topics)
        imp = ctx.start_argv(f'impostor_{attack.name}', _impostor_argv(attack, ctx, rig))
        procs = {p.name: p for p in [rig.sim, *rig.ctrls.values()]}
        attacked = [procs[n] for n in attack.attacked]
        for p in attacked:
            ctx.wait_log(p, attack.pinned, 60.0)
        for t in attack.topics:     # the recorder too has pinned the genuine writer
            ctx.wait_log(rig.rec, f'/{t}: writer /{attack.name} pinned', 60.0)
        diags = {p.name: attack.diag(p.name) for p in attacked}
        since = time.monotonic()
        ctx.wait(lambda: all(rig.probe.of(d, since) for d in diags.values()), 3.0,
                 'a status of every node under attack', fail=False)
        before = {n: rig.probe.value(d, attack.counter, 0.0) for n, d in diags.items()}
        rogue = _join(ctx, rig, attack, imp)
        ready, ready_at = time.monotonic(), rig.probe.last_stamp
        ctx.wait(lambda: rig.probe.states, 60.0, 'sample 0 from vehicle_sim')
        ahead = time.monotonic() - ready
        gids = sorted(set(rogue.gids.values()))
        ev.check(ready_at < 0, f'a second process named {attack.name}: its publishers (gid'
                 f'{"s" if len(gids) > 1 else ""} {", ".join(gids)}) matched and named '
                 f'{ahead:.1f} s before sample 0' if ready_at < 0 else
                 f'the impostor {attack.name} ready only at sample {ready_at // TS_NS}')
        code = ctx.wait_exit(rig.sim, 120.0)
        ev.check(code == 0, f'vehicle_sim ran to the end, exit {code}')
        imp.stop()
        record = ctx.workdir / RECORD_FILE
        ev.require(record.is_file(), f'the impostor wrote what it sent to {RECORD_FILE}'
                   if record.is_file() else f'the impostor left no {RECORD_FILE} (see '
                   f'{imp.name}.log)')
        forged = Forgeries(read_record(record))
        ks, sent = forged.samples(), len(forged)
        last = rig.n if kind == 'states' else rig.n - 1
        every = ks == list(range(1, last + 1))
        ev.check(every, f'it sent {sent} forged messages, in each of samples 1-{last}' if every
                 else f'it sent {sent} forged messages, in {len(ks)} of samples 1-{last}')
        ev.note(f'{forged.first(arrivals)} of them reached the harness before the genuine one '
                'of their stamp (and round)')
        for p in attacked:       # every one of the impostor's messages refused by each
            d = diags[p.name]
            rig.probe.wait_value(d, attack.counter, before[p.name] + sent, 3.0)
            check_rogue_reported(ev, rig.probe, p, d, rogue, attack.counter,
                                 reason=IMPERSONATION, sent=sent, before=before[p.name])
        check_alive(ev, *rig.ctrls.values())
        no_traceback(ev, *procs.values())
        stop_others(ctx, rig)
        stop_recorder(ctx, ev, rig.rec)
        _check_recorder_refused(ev, rig, ctx.workdir / 'bag', attack, rogue, forged)
        cost = scored_bag(ev, rig, ctx.workdir / 'bag')
        rel = (cost - ref.cost) / ref.cost if ref.cost else math.nan
        ev.check(abs(rel) <= COST_TOLERANCE,
                 f'closed-loop cost {cost:.10g}, undisturbed {ref.cost:.10g} ({ref.text}): '
                 f'relative difference {rel:+.3e} (tolerance +-{COST_TOLERANCE * 100:g} %)')
    return body


EXPECTED = (f'closed-loop cost within {COST_TOLERANCE * 100:g} % of the undisturbed run of the '
            'same rig (measured once per suite run); the impostor refused and reported at '
            'ERROR with its gid by every node it attacked and by the recorder, whose bag holds '
            'none of its messages; applied torques within the limit; the bag complete')
#: the cases of this family, in the order of ``dnc-mpc faults --list``; quick: the two dnc cases
#: (their pair of runs, the reference and the attacked one, 31 to 34 s here; the dnc_iter
#: pair 34 to 38 s)
CASES: list[Case] = [
    Case('closed_loop_impersonated_simulator', 'the whole system, lock-step, 15 s: a second '
         'node named vehicle_sim, there before sample 0, sends a plausible forged set of '
         'states (those of sample k + (1.5 m/s, 0.01 rad, 0.05 rad/s, 2 rad/s)) stamped for '
         'sample k + 1 as soon as the states of k are out, every sample',
         EXPECTED + ' (the four controllers)', _closed_loop_body('states'), quick=True,
         timeout=150.0, needs=PINNED_WRITER),
    Case('closed_loop_impersonated_wheel_controller', 'the whole system, lock-step, 15 s: a '
         'second node named wheel_controller_front_left, there before sample 0, sends the '
         'torque last applied to front_left + 40 N m for sample k at the /clock of k, before '
         "the states and the controller's command, every sample",
         EXPECTED + ' (vehicle_sim, refused_commands.front_left)',
         _closed_loop_body('command'), quick=True, timeout=150.0, needs=PINNED_WRITER),
    Case('closed_loop_impersonated_peer_plans', 'the whole system in dnc_iter (2 iterations), '
         'lock-step, 15 s: a second node named wheel_controller_front_right, there before '
         'sample 0, sends a plan for each round of sample k at the /clock of k (the torque '
         "last applied to front_right + 60 N m at every point), before the peer's own, every "
         'sample', EXPECTED + ' (its three peers)', _closed_loop_body('plans'),
         timeout=150.0, needs=PINNED_WRITER),
]
