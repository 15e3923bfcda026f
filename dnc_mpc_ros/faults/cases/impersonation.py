"""Impersonation: a writer under a legitimate node's own name (``vehicle_sim``,
``wheel_controller_<w>``; a harness node, or a process of its own) on that node's topics
(states, a command, plans), after the genuine endpoint was pinned and before; and a foreign
writer flooding a state topic. The
node under test must refuse the impostor while the genuine endpoint is pinned and alive, go on
using the genuine writer's messages, report the impostor at ERROR with its GID, and not
start while two endpoints of one expected name are there and none is pinned.
"""
from __future__ import annotations

import sys
import time

import numpy as np

from dnc_mpc_ros import interface as ifc

from dnc_mpc_ros.faults.actors import stamp
from dnc_mpc_ros.faults.cases.plans import peer_plan
from dnc_mpc_ros.faults.cases.rogues import (
    PINNED_WRITER,
    REPORTED,
    check_forged_would_differ,
    rogue_commands_body,
)
from dnc_mpc_ros.faults.harness import TS_NS, Case, CaseContext, Evidence
from dnc_mpc_ros.faults.impostor import READY
from dnc_mpc_ros.faults.rigs import (
    DIAG_W,
    W,
    answered_safely,
    check_genuine_commands,
    check_rogue_gone,
    check_rogue_reported,
    controller_rig,
    endpoint_gids,
    finish_controller,
    fresh_value,
    iterating_controller_rig,
    rogue_node,
    running_controller_rig,
)

#: what the refusal of a second endpoint under a pinned writer's name says
IMPERSONATION = 'impersonation'
#: how a plausible forged state differs from the genuine one (V m/s, beta rad, yaw rate
#: rad/s, wheel speeds rad/s)
FORGED_OFFSET = np.array([1.5, 0.01, 0.05, 2.0, 2.0, 2.0, 2.0])
#: the impostor's torque command: the genuine one plus this, N m (plausible, in the limit)
FORGED_TORQUE_OFFSET = 40.0
#: the impostor peer's plan: the peer's steady-state torque plus this at every point, N m
FORGED_PLAN_OFFSET = 60.0


def state_types() -> dict:
    """The message class of each state topic."""
    from geometry_msgs.msg import TwistStamped, Vector3Stamped
    from sensor_msgs.msg import JointState
    return {ifc.TOPIC_VELOCITY: TwistStamped, ifc.TOPIC_SIDESLIP: Vector3Stamped,
            ifc.TOPIC_YAW_RATE: TwistStamped, ifc.TOPIC_WHEEL_STATES: JointState}


def check_still_pinned(ev: Evidence, proc) -> None:
    """The node never re-pinned a topic to another endpoint (the genuine one stayed)."""
    repinned = [ln for ln in proc.all_logs().splitlines() if 're-pinned' in ln]
    ev.check(not repinned, 'the genuine endpoints stayed pinned (no re-pin)' if not repinned
             else f"{proc.name} re-pinned: {repinned[0].split(']: ', 1)[-1][:150]}")


def _sim_states_body(ctx: CaseContext, ev: Evidence) -> None:
    from dnc_mpc_ros.ros_common.messages import SAMPLE_QOS
    rig = running_controller_rig(ctx)
    sim = rig.sim
    k = [3]

    def genuine_sample() -> None:        # the genuine simulator never falls silent
        sim.step(k[0], [W])
        k[0] += 1
        ctx.sleep(0.2)
    topics = ifc.STATE_TOPICS
    before = fresh_value(ctx, rig.probe, DIAG_W, 'refused_messages')
    imp = rogue_node(ctx, ifc.SIMULATOR_NODE, state_types(), topics, SAMPLE_QOS,
                     meanwhile=genuine_sample)
    ev.check(len(imp.gids) == len(topics), f'impostor vehicle_sim: {len(imp.gids)} endpoints '
             f'of its own beside the genuine ones, e.g. velocity gid '
             f'{imp.gids.get(ifc.TOPIC_VELOCITY)}')

    def first_the_impostor(j: int):
        def mutate(msgs) -> None:
            forged = sim.messages(j, x=sim.x(j) + FORGED_OFFSET)
            for t in ifc.STATE_TOPICS:
                imp.pubs[t].publish(forged[t])
        return mutate
    first = k[0]
    during = range(first, first + 6)
    for j in during:
        sim.step(j, [W], mutate=first_the_impostor(j), timeout=3.0)
    ctx.ros.remove(imp.node)
    last = during[-1] + 5
    for j in range(during[-1] + 1, last):
        sim.step(j, [W])
    ev.note(f'impostor sent a forged set (V + 1.5 m/s, ...) before each genuine one of '
            f'samples {during[0]}-{during[-1]}')
    answered_safely(ev, sim, [W], range(last))
    check_genuine_commands(ev, sim, range(last))
    check_forged_would_differ(ev, sim, first, sim.inputs[first][0] + FORGED_OFFSET)
    rig.probe.wait_value(DIAG_W, 'commands_sent', last, 3.0)
    held = rig.probe.value(DIAG_W, 'held_samples', 0.0)
    ev.check(held == 0, 'held_samples 0' if held == 0 else f'held_samples {held:g}')
    check_rogue_gone(ctx, ev, rig.probe, rig.ctrl, DIAG_W, ifc.SIMULATOR_NODE)
    check_rogue_reported(ev, rig.probe, rig.ctrl, DIAG_W, imp, 'refused_messages',
                         reason=IMPERSONATION, sent=len(during) * len(topics), before=before)
    check_still_pinned(ev, rig.ctrl)
    finish_controller(ctx, ev, rig)


def _peer_plans_body(ctx: CaseContext, ev: Evidence) -> None:
    from trajectory_msgs.msg import JointTrajectory

    from dnc_mpc_ros.ros_common.messages import SAMPLE_QOS
    rig = iterating_controller_rig(ctx)
    peers, sim = rig.peers, rig.sim
    peer = 'front_right'
    k = [0]
    before = fresh_value(ctx, rig.probe, DIAG_W, 'refused_messages')

    def genuine_sample() -> None:        # the genuine peer never falls silent
        sim.step(k[0], [W], timeout=10.0)
        k[0] += 1
        ctx.sleep(0.2)
    imp = rogue_node(ctx, ifc.wheel_node_name(peer), JointTrajectory, [ifc.plan_topic(peer)],
                     SAMPLE_QOS, timeout=20.0, meanwhile=genuine_sample)
    on, sent = [False], [0]
    u_peer = float(peers.lm.u_ss[ifc.WHEELS.index(peer)])

    def policy(p, s, r):
        if p == peer and on[0]:            # the impostor's plan of (s, r) first
            imp.pub.publish(peer_plan(peers, p, s, r,
                                      efforts=[u_peer + FORGED_PLAN_OFFSET] * peers.N))
            sent[0] += 1
        return peers.good_plan(p, s, r)
    peers.policy = policy
    on[0] = True
    first = k[0]
    for j in range(first, first + 5):
        sim.step(j, [W], timeout=10.0)
    on[0] = False
    ctx.ros.remove(imp.node)
    last = first + 9
    for j in range(first + 5, last):
        sim.step(j, [W], timeout=10.0)
    ev.note(f'impostor {ifc.wheel_node_name(peer)} sent {sent[0]} plans (u_ss + '
            f'{FORGED_PLAN_OFFSET:g} N m), each before the genuine one, samples '
            f'{first}-{first + 4}')
    answered_safely(ev, sim, [W], range(last))
    check_genuine_commands(ev, sim, range(last), 'dnc_iter', 2)
    rig.probe.wait_value(DIAG_W, 'commands_sent', last, 3.0)
    deg = rig.probe.value(DIAG_W, 'degraded_samples', 0.0)
    dups = rig.probe.value(DIAG_W, 'duplicate_plans', 0.0)
    ev.check(deg == 0 and dups == 0, 'iterating normally: degraded_samples 0, duplicate_plans '
             '0' if deg == 0 and dups == 0 else f'degraded_samples {deg:g}, duplicate_plans '
             f'{dups:g} (a forged plan taken, or the genuine refused)')
    check_rogue_gone(ctx, ev, rig.probe, rig.ctrl, DIAG_W, ifc.wheel_node_name(peer))
    check_rogue_reported(ev, rig.probe, rig.ctrl, DIAG_W, imp, 'refused_messages',
                         reason=IMPERSONATION, sent=sent[0], before=before)
    check_still_pinned(ev, rig.ctrl)
    finish_controller(ctx, ev, rig)


#: how long the impostor stays after the node configured, s: beyond the node's
#: ``activate_timeout`` (5 s), after which it activates without every topic matched
AT_START_HOLD_S = 7.0


def _sim_at_start_body(ctx: CaseContext, ev: Evidence) -> None:
    made = {}

    def impostor(sim, probe) -> None:
        """A second process named vehicle_sim with the state topics (no message sent)."""
        genuine = {t: endpoint_gids(sim.node, t, ifc.SIMULATOR_NODE) for t in ifc.STATE_TOPICS}
        proc = ctx.start_argv('impostor_vehicle_sim', [
            sys.executable, '-m', 'dnc_mpc_ros.faults.impostor', ifc.SIMULATOR_NODE,
            *(f'{t}={ifc.TOPIC_TYPES[t]}' for t in ifc.STATE_TOPICS)])
        ctx.wait_log(proc, READY, 20.0)
        ctx.wait(lambda: all(len(endpoint_gids(sim.node, t, ifc.SIMULATOR_NODE)) == 2
                             for t in ifc.STATE_TOPICS), 20.0, 'the impostor in the graph')
        made['proc'], made['genuine'] = proc, {t: g for t, (g,) in genuine.items()}
        made['imp'] = {t: g for t in ifc.STATE_TOPICS
                       for g in endpoint_gids(sim.node, t, ifc.SIMULATOR_NODE)
                       if g != made['genuine'][t]}
    rig = controller_rig(ctx, model=False, before_start=impostor)
    proc, genuine, imp = made['proc'], made['genuine'], made['imp']
    ctrl, sim = rig.ctrl, rig.sim
    ev.note(f'a second process named vehicle_sim on the {len(imp)} state topics before '
            f'{rig.name} started (velocity: genuine gid {genuine[ifc.TOPIC_VELOCITY]}, '
            f'impostor {imp[ifc.TOPIC_VELOCITY]})')
    sim.publish_model()
    ctx.wait_log(ctrl, 'configured in', 40.0)
    t_conf = time.monotonic()
    early = ctx.wait(lambda: 'active: ' in ctrl.log(), AT_START_HOLD_S,
                     'activation while both are there', fail=False)
    before = ctrl.log().split('active: ')[0]
    seen = [ln for ln in before.splitlines() if 'more than one endpoint' in ln]
    if early and not seen:
        # it pinned and activated before its graph listed the impostor (a participant that
        # exists is discovered within DDS's announcement period, which can exceed the
        # activation's settle time): then the impostor must be refused once discovered
        ev.note(f'active {time.monotonic() - t_conf:.1f} s after configure: its graph did '
                'not list the impostor yet (late discovery)')

        def reported() -> list[str]:
            return [t for t, g in imp.items() if any(
                ln.startswith('[ERROR]') and 'foreign publisher on' in ln and f'(gid {g})' in ln
                for ln in ctrl.log().splitlines())]
        ctx.wait(lambda: len(reported()) == len(imp), 15.0, 'the impostor reported',
                 fail=False)
        got = reported()
        ev.check(len(got) == len(imp), f'the impostor refused as foreign once discovered, on '
                 f'{len(got)} of {len(imp)} topics (ERROR with its gid)')
    else:
        ev.check(not early, f'not active while both were there ({AT_START_HOLD_S:g} s after '
                 'configure)' if not early else f'active {time.monotonic() - t_conf:.1f} s '
                 'after configure with both endpoints named vehicle_sim there'
                 + (" ('activating although not every topic (or peer) matched within 5 s')"
                    if 'activating although' in ctrl.log() else ''))
        worst = rig.probe.worst_level(DIAG_W)
        lines = [ln for ln in ctrl.all_logs().splitlines() if ln.startswith('[ERROR]')
                 and 'more than one endpoint' in ln and f'/{ifc.SIMULATOR_NODE} ' in ln]
        values = [s.values.get('foreign_publishers', '') for s in rig.probe.of(DIAG_W)]
        named = all(any(f'(gid {g})' in v for v in values) for g in imp.values())
        ev.check(len(lines) == len(imp) and worst >= 2 and named,
                 f"{rig.name} ERROR '/vehicle_sim has more than one endpoint (a duplicate "
                 f"node name)' on {len(lines)} of {len(imp)} topics, status level {worst}, "
                 f'foreign_publishers {"names" if named else "does not name"} the impostor '
                 'gids')
    proc.stop()
    t_gone = time.monotonic()
    if not early:
        active = ctx.wait_log(ctrl, 'active: ', 20.0, fail=False)
        ev.check(active, f'active {time.monotonic() - t_gone:.1f} s after the impostor left'
                 if active else 'not active within 20 s after the impostor left')
        if not active:
            return
    ctx.wait(lambda: sim.connected([rig.name]), 20.0, 'topics matched')
    answered = [k for k in range(5) if sim.step(k, [W], timeout=3.0, fail=False)]
    log = ctrl.all_logs()
    pinned = [t for t, g in genuine.items() if f'writer /vehicle_sim pinned (gid {g})' in log]
    wrong = [t for t, g in imp.items() if f'writer /vehicle_sim pinned (gid {g})' in log]
    ev.check(len(pinned) == len(genuine) and not wrong,
             f'the genuine endpoint pinned on each of the {len(genuine)} state topics'
             if len(pinned) == len(genuine) and not wrong else
             f'the genuine endpoint pinned on {len(pinned)} of {len(genuine)} topics, the '
             f'impostor on {len(wrong)}')
    answered_safely(ev, sim, [W], range(5))
    check_genuine_commands(ev, sim, answered or [0])
    finish_controller(ctx, ev, rig)


#: the flood: this many messages every FLOOD_PERIOD_S s
FLOOD_BURST = 20
FLOOD_PERIOD_S = 0.002


def _state_flood_body(ctx: CaseContext, ev: Evidence) -> None:
    from geometry_msgs.msg import TwistStamped

    from dnc_mpc_ros.ros_common.messages import SAMPLE_QOS, time_msg
    rig = running_controller_rig(ctx)
    sim = rig.sim
    before = fresh_value(ctx, rig.probe, DIAG_W, 'refused_messages')
    flooder = rogue_node(ctx, 'rogue_state_flooder', TwistStamped, [ifc.TOPIC_VELOCITY],
                         SAMPLE_QOS)
    sent, now_k = [0], [3]
    msg = TwistStamped()
    rng = np.random.default_rng(0)
    values = [float(v) for v in sim.lm.x_ss[0] + rng.uniform(-3.0, 3.0, 64)]

    def flood() -> None:
        for i in range(FLOOD_BURST):      # plausible V, stamped for this and the next sample
            msg.header.stamp = time_msg(stamp(now_k[0]) + (i % 2) * TS_NS)
            msg.twist.linear.x = values[(sent[0] + i) % len(values)]
            flooder.pub.publish(msg)
        sent[0] += FLOOD_BURST
    timer = flooder.node.create_timer(FLOOD_PERIOD_S, flood)
    t0 = time.monotonic()
    lost, slowest = [], 0.0
    during = range(3, 13)
    for k in during:
        now_k[0] = k
        t = time.monotonic()
        if sim.step(k, [W], timeout=3.0, fail=False) is None:
            lost.append(k)
        slowest = max(slowest, time.monotonic() - t)
        ctx.sleep(0.1)                       # the flood goes on between the samples
    timer.cancel()
    elapsed = time.monotonic() - t0
    ctx.spin(0.05)
    ctx.ros.remove(flooder.node)
    rate = sent[0] / elapsed
    ev.check(rate >= 1000, f'rogue_state_flooder sent {sent[0]} V messages in {elapsed:.1f} s '
             f'({rate:.0f}/s) during samples {during[0]}-{during[-1]}')
    ev.check(not lost, f'no sample lost (the slowest answered in {slowest * 1e3:.0f} ms)'
             if not lost else f'{len(lost)} samples unanswered within 3 s: {lost}')
    last = during[-1] + 3
    for k in range(during[-1] + 1, last):
        sim.step(k, [W])
    answered_safely(ev, sim, [W], [k for k in range(last) if k not in lost])
    check_genuine_commands(ev, sim, [k for k in range(last) if k not in lost])
    held = rig.probe.value(DIAG_W, 'held_samples', 0.0)
    ev.check(held == 0, 'held_samples 0' if held == 0 else f'held_samples {held:g}')
    check_rogue_gone(ctx, ev, rig.probe, rig.ctrl, DIAG_W, 'rogue_state_flooder')
    rig.probe.wait_value(DIAG_W, 'refused_messages', before + sent[0], 5.0)
    check_rogue_reported(ev, rig.probe, rig.ctrl, DIAG_W, flooder, 'refused_messages',
                         reason='not a writer of this topic', sent=sent[0], before=before)
    finish_controller(ctx, ev, rig)


#: the cases of this family, in the order of ``dnc-mpc faults --list``
CASES: list[Case] = [
    Case('impersonated_simulator', 'a second node named vehicle_sim, once front_left is '
         'active, sends a plausible forged set of states (V + 1.5 m/s, ...) stamped for '
         'the next sample before each genuine one, 6 samples',
         'refused as an impersonation (the genuine endpoint pinned and sending): every '
         f'sample answered once with the genuine-state command, none held; {REPORTED}',
         _sim_states_body, quick=True, needs=PINNED_WRITER),
    Case('impersonated_wheel_controller', 'a second node named wheel_controller_front_left, '
         "after the start, sends the controller's command + 40 N m for the current sample "
         'before it, every sample for 1.2 s (real time)', "refused as an impersonation: "
         "front_left's controller's torque applied every sample (never the impostor's, never "
         f'held); {REPORTED} (vehicle_sim, refused_commands.front_left)',
         rogue_commands_body(flood=False, rogue_name=ifc.wheel_node_name(W),
                             torque=lambda genuine: genuine + FORGED_TORQUE_OFFSET,
                             reason=IMPERSONATION), needs=PINNED_WRITER),
    Case('impersonated_peer_plans', 'a second node named wheel_controller_front_right sends '
         'plausible plans (u_ss + 60 N m) on wheel/front_right/plan before the genuine ones, '
         '5 samples (dnc_iter)', 'refused as an impersonation: iterating normally (not '
         'degraded, no duplicate plan), every command that of the genuine plans; '
         f'{REPORTED}', _peer_plans_body, needs=PINNED_WRITER),
    Case('impersonated_simulator_at_start', 'a second process named vehicle_sim on the state '
         'topics before front_left starts, for 7 s after it configured',
         "a duplicate: ERROR 'more than one endpoint', the node does not activate while both "
         'are there (or, if its graph lists the impostor only after it pinned, the impostor '
         'refused as foreign); the genuine endpoints pinned, the genuine-state commands',
         _sim_at_start_body, needs=PINNED_WRITER),
    Case('foreign_state_flood', 'node rogue_state_flooder floods vehicle/velocity (plausible '
         'V stamped for this and the next sample, 10000/s asked) for 10 samples',
         'no sample lost: every sample answered once with the genuine-state command, none '
         f'held; every flood message refused and counted; {REPORTED}',
         _state_flood_body, quick=True, needs=PINNED_WRITER),
]
