"""Faults in the inputs of a wheel controller (and of the centralized one): the harness plays
``vehicle_sim`` (:class:`~dnc_mpc_ros.faults.actors.FakeSim`).

NaN, inf and absurd finite values on each state topic, malformed JointState, duplicated,
replayed, future and flooded samples, inconsistent and changed linear models.
"""
from __future__ import annotations

import numpy as np

from dnc_mpc_ros import interface as ifc

from dnc_mpc_ros.faults.actors import FakeSim, stamp
from dnc_mpc_ros.faults.harness import Case, CaseContext, Evidence, log_has, report_status
from dnc_mpc_ros.faults.rigs import (
    DIAG_W,
    INF,
    NAN,
    W,
    answered_safely,
    commands_ok,
    controller_rig,
    finish_controller,
    running_controller_rig,
)


# ====================================================================== state inputs
def _set(topic: str, field: str, value):
    """A mutation of one field of one state message."""
    def mutate(msgs: dict) -> None:
        m = msgs[topic]
        if topic == ifc.TOPIC_WHEEL_STATES:
            arr, i = field.split('.')
            vals = list(getattr(m, arr))
            vals[int(i)] = value
            setattr(m, arr, vals)
        elif topic == ifc.TOPIC_SIDESLIP:
            m.vector.z = value
        elif topic == ifc.TOPIC_VELOCITY:
            m.twist.linear.x = value
        else:
            m.twist.angular.z = value
    return mutate


def _bad_inputs_body(faults, centralized: bool = False):
    """Samples 0..n: fault i at sample 2 + 2 i, good samples between and after."""
    def body(ctx: CaseContext, ev: Evidence) -> None:
        rig = controller_rig(ctx, centralized=centralized)
        wheels = ifc.WHEELS if centralized else (W,)
        bad_at = {2 + 2 * i: f for i, f in enumerate(faults)}
        n = 2 * len(faults) + 5
        for k in range(n):
            rig.sim.step(k, wheels, mutate=bad_at.get(k), timeout=10.0)
        ev.note(f'{len(faults)} bad of {n} samples')
        answered_safely(ev, rig.sim, wheels, range(n))
        rig.probe.wait_value(rig.diag, 'held_samples', len(faults), 3.0)
        held = rig.probe.value(rig.diag, 'held_samples')
        ev.check(held == len(faults), f'held_samples {held:g}: each bad sample answered with '
                                      'the shifted plan, only that one')
        report_status(ev, rig.probe, rig.diag, ['rejected_inputs'], level=1)
        log_has(ev, rig.ctrl, 'rejected input')
        finish_controller(ctx, ev, rig)
    return body


#: the controller's defaults (max_hold_samples, safe_ramp_samples)
HOLD_BOUND, RAMP = 10, 10


def _sustained_body(ctx: CaseContext, ev: Evidence) -> None:
    """V = NaN from sample 2 on for HOLD_BOUND + RAMP + 5 samples, valid ones after: held for
    HOLD_BOUND samples, then the commands ramp linearly from the last one to the equal split
    of the torques applied at sample 1 (the last valid one), ERROR; back to control after."""
    rig = controller_rig(ctx)
    bad = range(2, 2 + HOLD_BOUND + RAMP + 5)
    n = bad.stop + 4
    nan_v = _set(ifc.TOPIC_VELOCITY, '', NAN)
    got = {k: rig.sim.step(k, (W,), mutate=nan_v if k in bad else None, timeout=10.0)[W]
           for k in range(n)}
    ev.note(f'{len(bad)} samples in a row with V = NaN (samples {bad.start}-{bad.stop - 1})')
    answered_safely(ev, rig.sim, (W,), range(n))
    split = float(np.mean(rig.sim.inputs[1][1]))
    first = bad.start + HOLD_BOUND          # the first sample past the bound
    start = got[first - 1]
    want = [start + min(1.0, i / RAMP) * (split - start) for i in range(1, bad.stop - first + 1)]
    ramp = [got[k] for k in range(first, bad.stop)]
    worst = float(np.max(np.abs(np.subtract(ramp, want))))
    ev.check(worst < 1e-6, f'held {HOLD_BOUND} samples, then a {RAMP}-sample ramp to the equal '
             f'split {split:.2f} N m (worst {worst:.1e} N m off the rule)' if worst < 1e-6 else
             f'not the ramp to {split:.2f} N m: {np.round(ramp, 2).tolist()}')
    rig.probe.wait_value(rig.diag, 'safe_state_entries', 1, 3.0)
    entries = rig.probe.value(rig.diag, 'safe_state_entries')
    ev.check(entries == 1, f'safe_state_entries {entries:g}')
    log_has(ev, rig.ctrl, 'safe state, commands ramp')
    log_has(ev, rig.ctrl, 'back to control')
    finish_controller(ctx, ev, rig)


VELOCITY_FAULTS = [_set(ifc.TOPIC_VELOCITY, '', v) for v in (NAN, INF, -INF, 1e300, -3.0)]
SIDESLIP_FAULTS = [_set(ifc.TOPIC_SIDESLIP, '', v) for v in (NAN, INF, -INF, 1e300, 2.0)]
YAW_FAULTS = [_set(ifc.TOPIC_YAW_RATE, '', v) for v in (NAN, INF, -INF, -1e300, 50.0)]
WHEEL_STATE_FAULTS = [_set(ifc.TOPIC_WHEEL_STATES, f, v) for f, v in (
    ('velocity.1', NAN), ('velocity.2', INF), ('velocity.0', 3e4), ('effort.3', NAN),
    ('effort.0', -INF), ('effort.2', 900.0), ('effort.1', 1e300))]


def _joint_state(names=None, velocity=None, effort=None):
    def mutate(msgs: dict) -> None:
        m = msgs[ifc.TOPIC_WHEEL_STATES]
        if names is not None:
            m.name = list(names)
        if velocity is not None:
            m.velocity = list(velocity(m.velocity))
        if effort is not None:
            m.effort = list(effort(m.effort))
    return mutate


MALFORMED_JOINT_STATES = [
    _joint_state(names=list(reversed(ifc.WHEELS))),               # wrong order
    _joint_state(names=ifc.WHEELS[:3]),                           # a wheel missing
    _joint_state(names=['front_left', 'front_right', 'rear_left', 'middle']),
    _joint_state(names=[], velocity=lambda v: [], effort=lambda e: []),   # empty
    _joint_state(velocity=lambda v: list(v)[:3]),                 # 3 speeds
    _joint_state(effort=lambda e: list(e) + [0.0]),               # 5 efforts
    _joint_state(effort=lambda e: []),                            # no effort at all
]


def _duplicates_body(ctx: CaseContext, ev: Evidence) -> None:
    rig = running_controller_rig(ctx, first=2)
    sim = rig.sim
    # sample 2: the same velocity twice (a duplicate); sample 3: a second, different one for
    # the pending stamp before the rest (an integrity conflict: answered as missing)
    def same(msgs):
        sim.pubs[ifc.TOPIC_VELOCITY].publish(msgs[ifc.TOPIC_VELOCITY])
        sim.pubs[ifc.TOPIC_VELOCITY].publish(msgs[ifc.TOPIC_VELOCITY])
    sim.publish(2, mutate=same, topics=ifc.STATE_TOPICS[1:])
    ctx.wait(lambda: sim.answers(W).get(stamp(2)) == 1, 10.0, 'the answer of sample 2')

    def dup(msgs):
        sim.pubs[ifc.TOPIC_VELOCITY].publish(msgs[ifc.TOPIC_VELOCITY])
        second = type(msgs[ifc.TOPIC_VELOCITY])()
        second.header = msgs[ifc.TOPIC_VELOCITY].header
        second.twist.linear.x = msgs[ifc.TOPIC_VELOCITY].twist.linear.x + 5.0
        sim.pubs[ifc.TOPIC_VELOCITY].publish(second)
    sim.publish(3, mutate=dup, topics=ifc.STATE_TOPICS[1:])
    ctx.wait(lambda: sim.answers(W).get(stamp(3)) == 1, 10.0, 'the answer of sample 3')
    for k in (3, 3, 1, 0):               # whole sets replayed: the last one, older ones
        sim.publish(k, clock=False)
    ctx.sleep(0.5)
    for k in range(4, 8):
        sim.step(k, [W])
    answered_safely(ev, sim, [W], range(8))
    rig.probe.wait_value(DIAG_W, 'stale', 16, 3.0)
    report_status(ev, rig.probe, DIAG_W, ['duplicates', 'stale', 'input_conflicts'],
                  level=None)
    dups, stale = rig.probe.value(DIAG_W, 'duplicates'), rig.probe.value(DIAG_W, 'stale')
    conflicts = rig.probe.value(DIAG_W, 'input_conflicts')
    ev.check(dups >= 1 and stale >= 16 and conflicts == 1,
             f'duplicates {dups:g} (1 sent), stale {stale:g} (16 replayed), input_conflicts '
             f'{conflicts:g} (1 sent)')
    held = rig.probe.value(DIAG_W, 'held_samples', 0.0)
    ev.check(held >= 1, f'the conflicting sample answered as missing (held_samples {held:g})')
    log_has(ev, rig.ctrl, 'ignored: ')
    log_has(ev, rig.ctrl, 'integrity conflict: vehicle/velocity')
    finish_controller(ctx, ev, rig)


def _future_body(ctx: CaseContext, ev: Evidence) -> None:
    rig = running_controller_rig(ctx)
    sim = rig.sim
    for far in (50, 10_000, 10**9):     # 5 s, 1000 s, 1e8 s ahead of the clock
        sim.publish(far, clock=False)
    ctx.sleep(0.5)
    for k in range(3, 8):
        sim.step(k, [W])
    answered_safely(ev, sim, [W], range(8))
    rig.probe.wait_value(DIAG_W, 'future', 12, 3.0)
    fut = rig.probe.value(DIAG_W, 'future')
    ev.check(fut >= 12, f'future {fut:g} (12 sent)')
    report_status(ev, rig.probe, DIAG_W, ['future'], level=None)
    log_has(ev, rig.ctrl, 'ahead of the simulation clock')
    finish_controller(ctx, ev, rig)


def _flood_body(ctx: CaseContext, ev: Evidence) -> None:
    from dnc_mpc_ros.ros_common.messages import time_msg
    rig = running_controller_rig(ctx)
    sim = rig.sim
    msgs = sim.messages(3)
    v = msgs[ifc.TOPIC_VELOCITY]
    n_flood = 0
    for i in range(1, 1501):            # distinct stamps inside the future horizon
        v.header.stamp = time_msg(stamp(2) + i * 1000)
        sim.pubs[ifc.TOPIC_VELOCITY].publish(v)
        n_flood += 1
    for _ in range(100):                # and whole replayed sets of an answered sample
        sim.publish(2, clock=False)
        n_flood += 4
    ev.note(f'{n_flood} flood messages (V stamped 0.2 s + i us, sets of 0.2 s) after sample 2')
    answered = [k for k in range(3, 9) if sim.step(k, [W], timeout=3.0, fail=False)]
    ev.check(answered == list(range(3, 9)), 'samples 3-8 answered' if answered == list(
        range(3, 9)) else f'after the flood only {len(answered)} of samples 3-8 answered: '
        'the node stays wedged' + (" (it then reports 'plant lost')"
                                   if 'plant lost' in rig.ctrl.log() else ''))
    answered_safely(ev, sim, [W], list(range(3)) + answered)
    rig.probe.wait_value(DIAG_W, 'incomplete', 1, 3.0)
    report_status(ev, rig.probe, DIAG_W, ['incomplete', 'stale'], level=None)
    log_has(ev, rig.ctrl, 'ignored: ')
    finish_controller(ctx, ev, rig)


# ====================================================================== linear models
def _bad_model_msgs(sim: FakeSim) -> list[tuple[str, dict, str]]:
    """(label, messages, kind): 'full' = a whole model, one member implausible (refused at
    configure, the node then needs all five again); 'rest' = the good others with a
    malformed one; 'alone' = only the malformed one."""
    from dnc_mpc_ros.ros_common.messages import array_to_msg
    lm = sim.lm
    layout = array_to_msg(lm.A_d, ('state', 'state'))
    layout.data = list(layout.data)[:48]                          # 7 x 7 declared, 48 given
    nan_x = np.array(lm.x_ss, dtype=float)
    nan_x[2] = NAN
    big_b = np.array(lm.B_d, dtype=float)
    big_b[1, 1] = 1e6
    return [
        ('A_d x 3 (spectral radius 2.9)', sim.model_msgs(A=lm.A_d * 3.0), 'full'),
        ('sample time 0 s', sim.model_msgs(Ts=0.0), 'full'),
        ('u_ss 500 N m (beyond the limit)', sim.model_msgs(u_ss=np.full(4, 500.0)), 'full'),
        ('entry 1e6 in B_d', sim.model_msgs(B=big_b), 'full'),
        ('B_d 7 x 3', {ifc.TOPIC_LM_B: array_to_msg(lm.B_d[:, :3], ('state', 'input'))},
         'rest'),
        ('A_d layout 7 x 7 over 48 entries', {ifc.TOPIC_LM_A: layout}, 'alone'),
        ('x_ss with NaN', {ifc.TOPIC_LM_X_SS: array_to_msg(nan_x, ('state',))}, 'alone'),
    ]


def _model_body(ctx: CaseContext, ev: Evidence) -> None:
    rig = controller_rig(ctx, model=False)
    sim, ctrl = rig.sim, rig.ctrl
    bad = _bad_model_msgs(sim)
    good = sim.model_msgs()
    ctx.sleep(1.0)           # the node's graph names us (else it refuses unverified input)
    for label, msgs, kind in bad:
        out = {t: m for t, m in good.items() if t not in msgs} | msgs if kind == 'rest' else msgs
        n0 = ctrl.log().count('rejected linear model')
        for _ in range(4):           # again if it was not taken (the graph lagging)
            for t, m in out.items():
                sim.lm_pubs[t].publish(m)
            if ctx.wait(lambda n0=n0: ctrl.log().count('rejected linear model') > n0, 2.5,
                        f'rejection of {label}', fail=False):
                break
        else:
            ev.check(False, f'{label} not rejected')
            break
        if 'active: ' in ctrl.log():
            ev.check(False, f'configured after {label}')
            break
    ctx.sleep(0.3)
    rejected = ctrl.log().count('rejected linear model')
    ev.check(rejected >= len(bad) and 'active: ' not in ctrl.log(),
             f'each of {len(bad)} bad models rejected ({rejected} log lines \'rejected linear '
             "model'), still unconfigured")
    rig.probe.wait_value(DIAG_W, 'rejected_models', len(bad), 3.0)
    report_status(ev, rig.probe, DIAG_W, ['rejected_models'], level=1)
    sim.publish_model()                  # the real one, at last
    ctx.wait_log(ctrl, 'active: ', 40.0)
    ctx.wait(lambda: sim.connected([rig.name]), 20.0, 'topics matched')
    for k in range(4):
        sim.step(k, [W])
    ev.check(True, 'then configured with the plausible model and answered 4 samples')
    commands_ok(ev, sim.all_commands([W]))
    finish_controller(ctx, ev, rig)


def _model_changed_body(ctx: CaseContext, ev: Evidence) -> None:
    rig = controller_rig(ctx)
    sim = rig.sim
    lm = sim.lm
    at_ss = {'x': np.array(lm.x_ss, dtype=float), 'effort': np.array(lm.u_ss, dtype=float)}

    def steady(k):    # the state exactly at the steady state: the command is u_ss_j
        sim.effort = at_ss['effort'].copy()
        sim.publish(k, x=at_ss['x'], effort=at_ss['effort'])
        ctx.wait(lambda: sim.answers(W).get(stamp(k)) == 1, 10.0, f'answer of sample {k}')
        return [v for s, v in sim.cmds[W] if s == stamp(k)][0]
    before = steady(0)
    sim.step(1, [W])
    n_log = len(rig.ctrl.log())
    forged_x = np.array(lm.x_ss, dtype=float)
    forged_x[0] += 1.5
    sim.publish_model(x_ss=forged_x, u_ss=np.asarray(lm.u_ss) + 20.0)
    ctx.sleep(1.0)
    after = steady(2)
    for k in range(3, 6):
        sim.step(k, [W])
    u_ss = float(lm.u_ss[0])
    ev.check(abs(before - u_ss) < 1e-6 and abs(after - u_ss) < 1e-6,
             f'command at the steady state {before:.3f} before, {after:.3f} after (u_ss '
             f'{u_ss:.3f}): the changed model is not used')
    answered_safely(ev, sim, [W], range(6))
    new_log = rig.ctrl.log()[n_log:]
    reported = 'linear model' in new_log
    rose = rig.probe.value(DIAG_W, 'rejected_models', 0.0) > 0
    ev.check(reported or rose, 'the change is reported (log or rejected_models)' if
             reported or rose else 'the changed model is ignored silently: no log line, '
                                   'rejected_models 0')
    finish_controller(ctx, ev, rig)


# ====================================================================== the cases
INPUT_EXPECT = ('rejected and counted, the sample answered with the shifted plan, only that '
                'one; WARN, log')
#: the cases of this family, in the order of ``dnc-mpc faults --list``
CASES: list[Case] = [
    Case('state_velocity', 'vehicle/velocity V = NaN, +inf, -inf, 1e300, -3 m/s',
         INPUT_EXPECT, _bad_inputs_body(VELOCITY_FAULTS), quick=True),
    Case('state_velocity_sustained', 'vehicle/velocity V = NaN for 25 samples in a row',
         'held for max_hold_samples (10), then the commands ramp over safe_ramp_samples (10) '
         'to the equal split of the torques applied at the last valid sample, ERROR, counted '
         '(safe_state_entries); back to control on valid samples', _sustained_body, quick=True),
    Case('state_sideslip', 'vehicle/sideslip beta = NaN, +inf, -inf, 1e300, 2 rad',
         INPUT_EXPECT, _bad_inputs_body(SIDESLIP_FAULTS)),
    Case('state_yaw_rate', 'vehicle/yaw_rate = NaN, +inf, -inf, -1e300, 50 rad/s',
         INPUT_EXPECT, _bad_inputs_body(YAW_FAULTS)),
    Case('state_wheel_states', 'vehicle/wheel_states speed NaN, inf, 3e4 rad/s; effort '
         'NaN, -inf, 900, 1e300 N m', INPUT_EXPECT, _bad_inputs_body(WHEEL_STATE_FAULTS)),
    Case('joint_state_malformed', 'JointState: names reversed, 3 names, a wrong name, empty, '
         '3 speeds, 5 efforts, no effort', INPUT_EXPECT,
         _bad_inputs_body(MALFORMED_JOINT_STATES), quick=True),
    Case('centralized_bad_inputs', 'centralized_controller: V NaN, yaw rate inf, effort '
         '1e300', 'four safe commands per bad sample, WARN, log',
         _bad_inputs_body([_set(ifc.TOPIC_VELOCITY, '', NAN),
                           _set(ifc.TOPIC_YAW_RATE, '', INF),
                           _set(ifc.TOPIC_WHEEL_STATES, 'effort.2', 1e300)],
                          centralized=True), quick=True),
    Case('samples_duplicated_replayed', 'the same V twice; a second, different V for a '
         'pending stamp; whole sets replayed (the last, older ones)', 'the duplicate and the '
         'replays ignored and counted (duplicates, stale); the different V an integrity '
         'conflict (ERROR, input_conflicts), its sample answered as missing; each sample '
         'answered once', _duplicates_body, quick=True),
    Case('samples_future', 'whole sets stamped 5 s, 1000 s, 1e8 s ahead of /clock',
         'ignored and counted (future), nothing answered for them', _future_body),
    Case('samples_flood', '1500 V messages of distinct stamps and 100 replayed sets between '
         'two samples', 'bounded memory, the next samples answered once each, counted',
         _flood_body, quick=True),
    Case('linear_model_inconsistent', 'linear models: spectral radius 2.9, Ts 0, u_ss 500, '
         'entry 1e6, B 7x3, bad layout, NaN', 'each rejected (log, rejected_models), the node '
         'waits unconfigured, then configures with the plausible one',
         _model_body, quick=True),
    Case('linear_model_changed', 'vehicle_sim publishes another (plausible) model while the '
         'node runs', 'not used (configured once) and reported', _model_changed_body),
]
