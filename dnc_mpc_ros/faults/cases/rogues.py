"""Rogue nodes: other node names publishing on the topics of a legitimate writer (commands,
a command flood, states, a linear model, plans, /clock). The node under test must refuse the rogue's
messages and go on using the genuine writer's while the rogue is there, report it (ERROR,
its name and GID), and report it gone once it left.
"""
from __future__ import annotations

import numpy as np

from dnc_mpc_ros import interface as ifc

from dnc_mpc_ros.faults.actors import stamp
from dnc_mpc_ros.faults.cases.plans import peer_plan
from dnc_mpc_ros.faults.harness import (
    TORQUE_LIMIT,
    TS_NS,
    Case,
    CaseContext,
    Evidence,
)
from dnc_mpc_ros.faults.rigs import (
    DIAG_W,
    INF,
    NAN,
    SIM_DIAG,
    W,
    answered_safely,
    applied_effort,
    check_genuine_commands,
    check_rogue_gone,
    check_rogue_reported,
    commands_ok,
    compare_applied,
    controller_rig,
    finish_controller,
    finish_sim,
    fresh_value,
    front_left_policy,
    genuine_commands,
    iterating_controller_rig,
    legit_command,
    rogue_node,
    running_controller_rig,
    sim_rig,
)

#: what the rogue and impersonation cases need of the nodes
PINNED_WRITER = 'writers pinned by endpoint (GID)'
#: the torque the rogue commander sends, N m
ROGUE_TORQUE = 399.0
#: the simulator cases' scenario, s (the rogue, its 1.2 s and its report 'gone' fit in)
SIM_DURATION = 6.0


def rogue_commands_body(flood: bool, rogue_name: str | None = None, torque=None,
                        reason: str = 'not a writer of this topic'):
    """The real simulator in real time, the harness as the wheel controllers; a rogue node
    ``rogue_name`` sends its command for the current sample just before front_left's
    controller does, for 1.2 s (``flood``: 20 junk commands per 5 ms besides, stamped for
    the current and the next sample). ``torque(genuine)``: the rogue's command given the
    genuine one (default :data:`ROGUE_TORQUE`); ``reason``: what the refusal's ERROR line
    must say; another reason than a foreign name's also requires that the genuine endpoint
    stays pinned."""
    rogue_name = rogue_name or ('rogue_flooder' if flood else 'rogue_commander')

    def body(ctx: CaseContext, ev: Evidence) -> None:
        from geometry_msgs.msg import WrenchStamped

        from dnc_mpc_ros.ros_common.messages import SAMPLE_QOS, command_msg
        rig = sim_rig(ctx, duration=SIM_DURATION, realtime=True)
        u0 = rig.wheels.u_ss[W]
        on, answered, during, sent = [False], [], [], [0]
        rng = np.random.default_rng(0)
        pub = None

        def rogue_torque(k: int) -> float:
            return ROGUE_TORQUE if torque is None else float(torque(legit_command(u0, k)))

        def junk(s: int) -> None:
            for v in (NAN, 1e9, -INF, *rng.uniform(-1e4, 1e4, 7)):
                for d in (0, TS_NS):
                    pub.publish(command_msg(W, s + d, float(v)))
                    sent[0] += 1

        def commands(k: int, s: int):
            answered.append(k)
            if on[0]:                      # the rogue's command for this sample first
                during.append(k)
                pub.publish(command_msg(W, s, rogue_torque(k)))
                sent[0] += 1
                if flood:
                    junk(s)
            return [(s, legit_command(u0, k))]
        rig.wheels.policy = front_left_policy(rig, commands)
        before = fresh_value(ctx, rig.probe, SIM_DIAG, f'refused_commands.{W}')
        rogue = rogue_node(ctx, rogue_name, WrenchStamped, [ifc.torque_cmd_topic(W)],
                           SAMPLE_QOS)
        pub = rogue.pub
        timer = rogue.node.create_timer(0.005, lambda: junk(rig.wheels.last_stamp)) \
            if flood else None
        on[0] = True
        ctx.sleep(1.2)
        on[0] = False
        if timer is not None:
            timer.cancel()
        ctx.spin(0.05)                      # the last ones out before the node goes
        ctx.ros.remove(rogue.node)
        ev.note(f'{rogue_name} sent {sent[0]} commands, first before the genuine one in '
                f'samples {during[0]}-{during[-1]}' if during else
                f'{rogue_name} sent {sent[0]} commands, none in a sample')
        check_rogue_gone(ctx, ev, rig.probe, rig.sim, SIM_DIAG, rogue_name)
        rep = finish_sim(ctx, ev, rig)
        applied_on = [applied_effort(rep, k) for k in during]
        took = [a for k, a in zip(during, applied_on)
                if abs(a - rogue_torque(k)) < 1e-9 or abs(a) >= TORQUE_LIMIT]
        ev.check(not took, 'no rogue torque applied' if not took
                 else f'rogue torque applied at {len(took)} of {len(during)} samples')
        compare_applied(ev, rep, {k: legit_command(u0, k) for k in during},
                        f"{W}'s controller's torque applied at each of the {len(during)} "
                        'samples of the rogue (never held)',
                        f"{W}'s controller's torque not applied")
        others = [k for k in answered if k not in during and k < rig.n]
        compare_applied(ev, rep, {k: legit_command(u0, k) for k in others},
                        f'and at each of the {len(others)} samples before and after '
                        f'(from sample {others[0]})',
                        f"{W}'s controller's torque not applied before or after the rogue")
        check_rogue_reported(ev, rig.probe, rig.sim, SIM_DIAG, rogue,
                             f'refused_commands.{W}', reason=reason, sent=sent[0],
                             before=before)
        if reason != 'not a writer of this topic':
            repinned = 're-pinned' in rig.sim.all_logs()
            ev.check(not repinned, 'the genuine endpoint stayed pinned (no re-pin)'
                     if not repinned else 'vehicle_sim re-pinned the topic')
    return body


def forged_velocity(x: np.ndarray) -> np.ndarray:
    """The state with V 3 m/s higher: what ``rogue_sensor`` sends."""
    return np.asarray(x, dtype=float) + np.array([3.0, 0, 0, 0, 0, 0, 0])


def check_forged_would_differ(ev: Evidence, sim, k: int, forged_x: np.ndarray,
                              mode: str = 'dnc', iterations: int = 0) -> None:
    """A note: the command the forged state of sample k would have given, and the genuine
    one (so that the comparison of the commands tells the two apart)."""
    real = genuine_commands(sim, k, mode, iterations)[k]
    fake = genuine_commands(sim, k, mode, iterations,
                            replace={k: (forged_x, sim.inputs[k][1])})[k]
    ev.check(abs(real - fake) > 1e-3, f'at k={k} the forged state would command '
             f'{fake:.3f} N m, the genuine {real:.3f}')


def _rogue_states_body(ctx: CaseContext, ev: Evidence) -> None:
    from geometry_msgs.msg import TwistStamped

    from dnc_mpc_ros.ros_common.messages import SAMPLE_QOS
    rig = running_controller_rig(ctx)
    sim = rig.sim
    before = fresh_value(ctx, rig.probe, DIAG_W, 'refused_messages')
    rogue = rogue_node(ctx, 'rogue_sensor', TwistStamped, [ifc.TOPIC_VELOCITY], SAMPLE_QOS)

    def first_the_rogue(msgs):
        fake = TwistStamped()
        fake.header = msgs[ifc.TOPIC_VELOCITY].header
        fake.twist.linear.x = msgs[ifc.TOPIC_VELOCITY].twist.linear.x + 3.0
        rogue.pub.publish(fake)
    during = range(3, 9)
    for k in during:
        sim.step(k, [W], mutate=first_the_rogue, timeout=3.0)
    ctx.ros.remove(rogue.node)
    after = range(9, 13)
    for k in after:
        sim.step(k, [W])
    answered_safely(ev, sim, [W], range(13))
    check_genuine_commands(ev, sim, range(13))
    check_forged_would_differ(ev, sim, 3, forged_velocity(sim.inputs[3][0]))
    rig.probe.wait_value(DIAG_W, 'commands_sent', 13, 3.0)
    held = rig.probe.value(DIAG_W, 'held_samples', 0.0)
    ev.check(held == 0, 'held_samples 0' if held == 0 else f'held_samples {held:g}')
    check_rogue_gone(ctx, ev, rig.probe, rig.ctrl, DIAG_W, 'rogue_sensor')
    check_rogue_reported(ev, rig.probe, rig.ctrl, DIAG_W, rogue, 'refused_messages',
                         reason='not a writer of this topic', sent=len(during), before=before)
    finish_controller(ctx, ev, rig)


def _rogue_model_body(ctx: CaseContext, ev: Evidence) -> None:
    from std_msgs.msg import Float64MultiArray

    from dnc_mpc_ros.ros_common.messages import LATCHED_QOS
    rig = controller_rig(ctx, model=False)
    sim = rig.sim
    lm = sim.lm
    before = fresh_value(ctx, rig.probe, DIAG_W, 'refused_messages')
    rogue = rogue_node(ctx, 'rogue_model', Float64MultiArray, ifc.LINEAR_MODEL_TOPICS,
                       LATCHED_QOS)
    forged = np.array(lm.x_ss, dtype=float)
    forged[0] += 1.5                          # plausible, same design, wrong operating point
    for t, m in sim.model_msgs(x_ss=forged).items():
        rogue.pubs[t].publish(m)
    sim.publish_model()   # like vehicle_sim: republished every 0.25 s until the run starts
    configured = ctx.wait_log(rig.ctrl, 'active: ', 40.0, fail=False)
    ev.check(configured, 'active while rogue_model is there' if configured
             else 'not active within 40 s while rogue_model is there')
    ctx.wait(lambda: sim.connected([rig.name]), 20.0, 'topics matched')
    sim.publish(0, x=np.array(lm.x_ss, dtype=float), effort=np.array(lm.u_ss, dtype=float))
    ctx.wait(lambda: sim.answers(W).get(stamp(0)) == 1, 10.0, 'answer of sample 0')
    u = sim.cmds[W][0][1]
    ok = abs(u - float(lm.u_ss[0])) < 1e-6
    ev.check(ok, f'configured with vehicle_sim\'s model (command at its steady state {u:.3f}'
                 f' = u_ss), the rogue still there' if ok else
             f'configured with the forged model (command {u:.3f} at the steady state, u_ss '
             f'{float(lm.u_ss[0]):.3f})')
    ctx.ros.remove(rogue.node)
    check_rogue_gone(ctx, ev, rig.probe, rig.ctrl, DIAG_W, 'rogue_model')
    # not compared with the 5 sent: the genuine model's copies that came before the graph
    # named vehicle_sim are refused (unverified) and counted too
    check_rogue_reported(ev, rig.probe, rig.ctrl, DIAG_W, rogue, 'refused_messages',
                         reason='not a writer of this topic', before=before)
    sim.step(1, [W])
    commands_ok(ev, sim.all_commands([W]))
    finish_controller(ctx, ev, rig)


ROGUE_PLAN_TORQUE = 390.0


def _rogue_plans_body(ctx: CaseContext, ev: Evidence) -> None:
    from trajectory_msgs.msg import JointTrajectory

    from dnc_mpc_ros.ros_common.messages import SAMPLE_QOS
    rig = iterating_controller_rig(ctx)
    peers = rig.peers
    before = fresh_value(ctx, rig.probe, DIAG_W, 'refused_messages')
    rogue = rogue_node(ctx, 'rogue_planner', JointTrajectory, [ifc.plan_topic('front_right')],
                       SAMPLE_QOS, timeout=20.0)
    sent = [0]

    def policy(peer, s, r):
        if peer == 'front_right' and 2 <= s // TS_NS < 6:       # the rogue first
            rogue.pub.publish(peer_plan(peers, peer, s, r, efforts=[ROGUE_PLAN_TORQUE] * 8))
            sent[0] += 1
        return peers.good_plan(peer, s, r)
    peers.policy = policy
    for k in range(6):
        rig.sim.step(k, [W], timeout=10.0)
    ctx.ros.remove(rogue.node)
    for k in range(6, 10):
        rig.sim.step(k, [W], timeout=10.0)
    ev.note(f'rogue_planner sent {sent[0]} plans, each before front_right\'s, samples 2-5')
    answered_safely(ev, rig.sim, [W], range(10))
    check_genuine_commands(ev, rig.sim, range(10), 'dnc_iter', 2)
    rig.probe.wait_value(DIAG_W, 'commands_sent', 10, 3.0)
    deg = rig.probe.value(DIAG_W, 'degraded_samples', 0.0)
    dups = rig.probe.value(DIAG_W, 'duplicate_plans', 0.0)
    ev.check(deg == 0 and dups == 0, 'iterating normally: degraded_samples 0, duplicate_plans '
             '0' if deg == 0 and dups == 0 else f'degraded_samples {deg:g}, duplicate_plans '
             f'{dups:g} (a rogue plan taken, or the genuine refused)')
    check_rogue_gone(ctx, ev, rig.probe, rig.ctrl, DIAG_W, 'rogue_planner')
    check_rogue_reported(ev, rig.probe, rig.ctrl, DIAG_W, rogue, 'refused_messages',
                         reason='not a writer of this topic', sent=sent[0], before=before)
    finish_controller(ctx, ev, rig)


def _rogue_clock_body(ctx: CaseContext, ev: Evidence) -> None:
    from rosgraph_msgs.msg import Clock

    from dnc_mpc_ros.ros_common.messages import SAMPLE_QOS, time_msg
    rig = running_controller_rig(ctx)
    sim = rig.sim
    k = [3]

    def genuine_sample() -> None:
        sim.step(k[0], [W])
        k[0] += 1
        ctx.sleep(0.2)
    before = fresh_value(ctx, rig.probe, DIAG_W, 'refused_messages')
    rogue = rogue_node(ctx, 'rogue_clock', Clock, [ifc.TOPIC_CLOCK], SAMPLE_QOS,
                       meanwhile=genuine_sample)
    first = k[0]
    during = range(first, first + 4)
    lost = []
    for j in during:
        def mutate(msgs, j=j) -> None:
            sim.pub_clock.publish(Clock(clock=time_msg(stamp(j))))   # vehicle_sim's /clock
            rogue.pub.publish(Clock(clock=time_msg(0)))               # then the rogue's
        sim.publish(j, mutate=mutate, clock=False)
        if not ctx.wait(lambda j=j: sim.answers(W).get(stamp(j), 0) >= 1, 3.0,
                        f'the answer of sample {j}', fail=False):
            lost.append(j)
    ctx.ros.remove(rogue.node)
    last = during[-1] + 4
    lost += [j for j in range(during[-1] + 1, last)
             if sim.step(j, [W], timeout=3.0, fail=False) is None]
    ev.note(f'rogue_clock sent /clock 0 s after vehicle_sim\'s /clock in samples '
            f'{during[0]}-{during[-1]}')
    ev.check(not lost, 'every sample answered' if not lost else
             f'{len(lost)} samples unanswered: {lost}')
    ok = [j for j in range(last) if j not in lost]
    answered_safely(ev, sim, [W], ok)
    check_genuine_commands(ev, sim, ok)
    back = rig.ctrl.all_logs().count('went backwards')
    future = rig.probe.value(DIAG_W, 'future', 0.0)
    ev.check(back == 0 and future == 0, 'no new run assumed, no input from the future'
             if back == 0 and future == 0 else f"'simulation time went backwards: a new "
             f"run' logged {back} times, future {future:g} (the genuine states ignored)")
    check_rogue_gone(ctx, ev, rig.probe, rig.ctrl, DIAG_W, 'rogue_clock')
    check_rogue_reported(ev, rig.probe, rig.ctrl, DIAG_W, rogue, 'refused_messages',
                         reason='not a writer of this topic', sent=len(during), before=before)
    finish_controller(ctx, ev, rig)


REPORTED = ("reported: ERROR log 'foreign publisher' with its name and gid, ERROR status, "
            'foreign_publishers, the refused count; reported gone after it left')
#: the cases of this family, in the order of ``dnc-mpc faults --list``
CASES: list[Case] = [
    Case('rogue_commands', 'node rogue_commander sends 399 N m on wheel/front_left/torque_cmd '
         'before the controller\'s command, every sample for 1.2 s (real time)',
         "refused: front_left's controller's torque applied every sample (never the "
         f"rogue's, never held); {REPORTED} (vehicle_sim, refused_commands.front_left)",
         rogue_commands_body(flood=False), quick=True, needs=PINNED_WRITER),
    Case('rogue_command_flood', 'node rogue_flooder floods wheel/front_left/torque_cmd (NaN, '
         '-inf, 1e9, random; 4000/s, stamped for this and the next sample) for 1.2 s',
         'the same; the run goes on', rogue_commands_body(flood=True), needs=PINNED_WRITER),
    Case('rogue_states', 'node rogue_sensor publishes vehicle/velocity (V + 3 m/s) before '
         'vehicle_sim, 6 samples', 'refused: every sample answered once with the command '
         f'of the genuine state, none held; {REPORTED} (refused_messages)',
         _rogue_states_body, quick=True, needs=PINNED_WRITER),
    Case('rogue_linear_model', 'node rogue_model publishes a forged plausible linear model '
         '(V_ss + 1.5 m/s) before vehicle_sim', "refused: the node configures from "
         "vehicle_sim's model while the rogue is there (command at the steady state = u_ss); "
         f'{REPORTED}', _rogue_model_body, needs=PINNED_WRITER),
    Case('rogue_plans', 'node rogue_planner publishes valid-looking plans (390 N m) on '
         "wheel/front_right/plan before front_right, 4 samples", 'refused: iterating '
         'normally (not degraded, no duplicate plan), every command that of the genuine '
         f'plans; {REPORTED}', _rogue_plans_body, needs=PINNED_WRITER),
    Case('rogue_clock', "node rogue_clock publishes /clock 0 s just after vehicle_sim's "
         '/clock of each sample, 4 samples (the controller follows /clock with '
         'use_sim_time, as dnc-mpc run starts it)', 'refused like the state topics: every '
         "sample answered once with the genuine-state command, no 'went backwards', no "
         f'input counted from the future; {REPORTED}', _rogue_clock_body,
         needs=PINNED_WRITER),
]
