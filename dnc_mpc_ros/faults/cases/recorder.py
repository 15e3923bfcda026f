"""Faults of the recorder and its bag: SIGKILL of ``bag_recorder`` before, during and after a
run (the bag read back as left, then repaired, a restarted recorder records the rest),
SIGSTOP of it (nothing lost in lock-step, any loss reported) and a truncated bag repaired.
"""
from __future__ import annotations

import signal
import sys

from dnc_mpc_ros import interface as ifc

from dnc_mpc_ros.faults.actors import stamp
from dnc_mpc_ros.faults.harness import (
    TS_NS,
    Case,
    CaseContext,
    Evidence,
    Probe,
    check_alive,
    check_bag,
    read_back,
)
from dnc_mpc_ros.faults.rigs import (
    SIM_DIAG,
    commands_ok,
    stop_others,
    system_rig,
    wait_sample,
)

NEW_RECORDING = 'recording without silent loss'
NEW_CRASH_SAFE = 'crash-safe bags and dnc-mpc bag repair'
#: the most a recorder SIGKILL may lose in real time, s of samples
REALTIME_LOSS_S = 0.5
#: lock-step commands that may time out around a recorder's SIGSTOP: two samples' four
#: (the frozen reader's shared-memory lock, see _recorder_stop_body)
FROZEN_LOCK_TIMEOUTS = 2 * len(ifc.WHEELS)


def _repair(ctx, ev, bag) -> None:
    r = ctx.run_command([sys.executable, '-m', 'dnc_mpc_ros.cli.main', 'bag', 'repair', str(bag)],
                        timeout=60.0)
    line = (r.stderr.strip().splitlines() or r.stdout.strip().splitlines() or [''])[-1]
    ev.check(r.returncode == 0, f'dnc-mpc bag repair exit {r.returncode}'
             + ('' if r.returncode == 0 else f' ({line[:90]})'))
    if r.returncode == 0:
        rep = read_back(bag)
        ev.check(rep.ok, f'after repair: {rep.text}')


def _as_left(ctx, ev, bag):
    """The bag as the killed recorder left it; if the kill landed in a checkpoint's write
    (a window of microseconds, see docs/recording.md) it is refused naming the repair: then
    the report after ``dnc-mpc bag repair``, which must hold the same samples."""
    rep = read_back(bag)
    if rep.torn:
        ev.note(f'the kill tore the checkpoint being written ({rep.text[:120]}); repaired')
        _repair(ctx, ev, bag)
        rep = read_back(bag)
    return rep


def _applied(rep) -> list[float]:
    """Every torque the simulator applied, from a bag read back."""
    return [e for row in rep.efforts for e in row]


def _recorder_kill_body(point: str):
    """SIGKILL of the recorder before sample 0, mid-run or after the run; the bag as left
    must open without repair (unless the kill tore a checkpoint's write: :func:`_as_left`);
    a restarted recorder records the rest."""
    def body(ctx: CaseContext, ev: Evidence) -> None:
        realtime = point == 'mid_run'
        # mid-run: the restarted recorder starts about 5 s in (the kill at 3 s, the repair,
        # a Python start-up) and must match every topic before the end, also on a loaded
        # machine (at 8 s it sometimes matched none before the run ended)
        rig = system_rig(ctx, duration=14.0 if realtime else 3.0, realtime=realtime,
                         wait_start=point != 'before_start')
        bag1 = ctx.workdir / 'bag'
        if point == 'before_start':
            ctx.wait_log(rig.rec, 'recording ', 30.0)
            rig.rec.kill()
            ev.note('SIGKILL bag_recorder after it opened its bag, before sample 0')
        elif point == 'mid_run':
            at = wait_sample(ctx, rig, 30)
            rig.rec.kill()
            ev.note(f'SIGKILL bag_recorder at sample {at}')
        else:
            code = ctx.wait_exit(rig.sim, 60.0)
            ev.check(code == 0, f'vehicle_sim finished, exit {code}')
            ctx.sleep(0.5)
            rig.rec.kill()
            ev.note('SIGKILL bag_recorder after the run')
            at = rig.n
        rep = _as_left(ctx, ev, bag1)
        ev.check(rep.ok, f'killed bag as left: {rep.text}')
        if rep.ok and point != 'before_start':
            n = len(set(rep.stamps))
            # issue bound: at most 0.5 s lost in real time (durable_ack checkpoints every
            # acknowledged sample; flush_interval 0.5 s bounds the rest)
            want = rig.n + 1 if point == 'after_run' else at - round(REALTIME_LOSS_S * 1e9 / TS_NS)
            ev.check(n >= want, f'it holds {n} samples (>= {want})')
        _repair(ctx, ev, bag1)
        if point != 'after_run':
            rec2 = ctx.start_argv('bag_recorder', [a.replace(str(bag1), str(
                ctx.workdir / 'bag2')) for a in rig.rec.argv])
            code = ctx.wait_exit(rig.sim, 90.0)
            ev.check(code == 0, f'vehicle_sim ran to the end, exit {code}')
            check_alive(ev, *rig.ctrls.values())
            stop_others(ctx, rig)
            rec2.stop()
            rep2 = read_back(ctx.workdir / 'bag2')
            got = set(rep2.stamps)
            ok = rep2.ok and stamp(rig.n) in got and (point != 'before_start'
                                                     or len(got) == rig.n + 1)
            ev.check(ok, f'restarted recorder: {rep2.text}, '
                         f'{"the run to its end" if stamp(rig.n) in got else "not to the end"}')
            if rep2.ok:
                commands_ok(ev, _applied(rep2), 'applied (bag2)')
        elif rep.ok:
            commands_ok(ev, _applied(rep), 'applied (bag)')
    return body


def _lockstep_kill_body(at_sample: int, duration: float):
    """SIGKILL of the recorder at ``at_sample`` of a lock-step run: with durable
    acknowledgements and a lag of 1 the simulator never ran ahead of what was on disk, so the
    bag as left holds every sample but the one in flight; the simulator says the recorder is
    gone (ERROR) and finishes unpaced."""
    def body(ctx: CaseContext, ev: Evidence) -> None:
        rig = system_rig(ctx, duration=duration)
        wait_sample(ctx, rig, at_sample, timeout=120.0)
        rig.rec.kill()
        at = rig.probe.last_stamp // TS_NS
        ev.note(f'SIGKILL bag_recorder at sample {at} of {rig.n} (lock-step)')
        rep = _as_left(ctx, ev, ctx.workdir / 'bag')
        ev.check(rep.ok, f'killed bag as left: {rep.text}')
        if rep.ok:
            got = set(rep.stamps)
            # samples 0 .. at-1 complete; the one in flight (at) may be missing
            lost = [k for k in range(at) if stamp(k) not in got]
            ev.check(not lost, f'it holds samples 0-{at - 1} (the kill at {at}: at most the '
                     'sample in flight lost)' if not lost else
                     f'it lacks {len(lost)} samples before the kill at {at} '
                     f'(first {lost[0]})')
            commands_ok(ev, _applied(rep), 'applied (bag)')
        code = ctx.wait_exit(rig.sim, 120.0)
        ev.check(code == 0, f'vehicle_sim ran to the end unpaced, exit {code}')
        log = rig.sim.log()
        said = 'did not catch up' in log and '[ERROR]' in log
        ev.check(said, 'vehicle_sim ERROR: the recorder stalled or gone' if said
                 else 'vehicle_sim did not report the lost recorder at ERROR')
        stop_others(ctx, rig)
    return body


def _published(probe: Probe, topic: str) -> float:
    """What vehicle_sim says it published on ``topic`` (its own count, heard by the probe,
    not through the recorder)."""
    return probe.value(SIM_DIAG, f'published./{topic.lstrip("/")}', float('nan'))


def _recorder_stop_body(kind: str):
    """SIGSTOP of the recorder: 'lockstep' (paced: nothing may be lost), 'realtime' (3 s:
    whatever is lost must be reported), 'unpaced' (a lock-step run with paced_by '' and the
    recorder stopped until the run ended: more than the publishers keep, so a loss that must
    be reported).

    A SIGSTOP that lands while the recorder's shared-memory listener holds its port's lock
    makes each message sent to it wait 1 s for that lock (docs/reliability.md, "A frozen
    process"), so the commands of the sample in flight and the next states may come late:
    the simulator tolerates timeouts here; in the paced lock-step case they are checked to be
    at most those two samples' (the others note them: a reader frozen for the rest of a run
    delayed a command later on too)."""
    def body(ctx: CaseContext, ev: Evidence) -> None:
        realtime = kind == 'realtime'
        duration = {'lockstep': 20.0, 'realtime': 8.0, 'unpaced': 60.0}[kind]
        sim_params: dict = {'tolerate_timeouts': True}
        if kind == 'unpaced':
            sim_params['paced_by'] = ''
        rig = system_rig(ctx, duration=duration, realtime=realtime, sim_params=sim_params)
        at = wait_sample(ctx, rig, 20)
        rig.rec.send(signal.SIGSTOP)
        if kind == 'unpaced':
            code = ctx.wait_exit(rig.sim, 90.0)
            ctx.sleep(0.5)
        else:
            ctx.sleep(3.0)
        during = rig.probe.last_stamp // TS_NS - at
        rig.rec.send(signal.SIGCONT)
        ev.note(f'SIGSTOP bag_recorder at sample {at} for '
                + ('the rest of the run' if kind == 'unpaced' else '3 s')
                + f' ({during} samples meanwhile)')
        if kind != 'unpaced':
            code = ctx.wait_exit(rig.sim, 90.0)
        else:
            ctx.sleep(3.0)       # time to take what the publishers still hold
        ev.check(code == 0, f'vehicle_sim ran to the end, exit {code}')
        late = sum(rig.probe.value(SIM_DIAG, f'timeouts.{w}', 0.0) for w in ifc.WHEELS)
        if kind != 'lockstep':
            ev.note(f'{late:g} late commands (tolerated)')
        else:
            ev.check(late <= FROZEN_LOCK_TIMEOUTS, f'{late:g} commands timed out (at most '
                     f'{FROZEN_LOCK_TIMEOUTS}: the two samples around the stop)')
        stop_others(ctx, rig)
        check_alive(ev, rig.rec)
        rcode = rig.rec.stop()
        lost_lines = [ln for ln in rig.rec.log().splitlines() if 'lost' in ln]
        rep = check_bag(ev, ctx.workdir / 'bag')
        topic = '/' + ifc.TOPIC_WHEEL_STATES
        published, recorded = _published(rig.probe, topic), rep.counts.get(topic, 0)
        complete = recorded >= published
        ev.note(f'{topic}: {recorded} in the bag, vehicle_sim published {published:g}')
        if kind == 'lockstep':
            ev.check(rcode == 0 and not lost_lines, f'bag_recorder exit {rcode}, '
                     + ("no 'lost'" if not lost_lines else "logged 'lost'"))
            per = [t for t in ('/vehicle/velocity', '/clock', '/vehicle/wheel_states',
                               '/wheel/front_left/torque_cmd', '/wheel/rear_right/torque_cmd')
                   if rep.counts.get(t, 0) < rig.n + 1]
            ev.check(not per, f'every per-sample topic holds all {rig.n + 1} samples'
                     if not per else f'incomplete: {", ".join(per)}')
        elif kind == 'unpaced':
            ev.check(not complete, 'messages lost (more than the publishers keep)'
                     if not complete else 'nothing lost (the case did not provoke a loss)')
            named = any(topic + ':' in ln for ln in lost_lines)
            which = sorted({ln.split('incomplete recording: ')[-1].split(':')[0]
                            for ln in lost_lines})
            ev.check(rcode == 6 and named, f'bag_recorder exit {rcode}, {len(lost_lines)} '
                     f"'lost' line(s) ({', '.join(which) or 'none'})"
                     + ('' if named else f': the loss on {topic} is silent'))
        else:
            # either nothing was lost (exit 0), or what was lost is reported (exit 6)
            said = bool(lost_lines) and rcode == 6
            ok = (complete and rcode == 0 and not lost_lines) or (not complete and said)
            ev.check(ok, ('complete, ' if complete else 'incomplete, ')
                     + f'bag_recorder exit {rcode}, {len(lost_lines)} \'lost\' line(s): '
                     + ('no silent loss' if ok else 'not consistent'))
    return body


def _truncated_bag_body(ctx: CaseContext, ev: Evidence) -> None:
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64MultiArray

    from dnc_mpc_ros.recording.bags import BagWriter
    bag = ctx.workdir / 'bag'
    topic, n = '/' + ifc.TOPIC_LM_A, 400
    with BagWriter(bag, {topic: ifc.TYPE_ARRAY}) as w:   # 16 kB a message: several chunks
        for k in range(n):
            w.write(topic, stamp(k), serialize_message(Float64MultiArray(
                data=[float(k)] * 2000)))
    (mcap,) = bag.glob('*.mcap')
    data = mcap.read_bytes()
    mcap.write_bytes(data[:int(len(data) * 0.6)])
    (bag / 'metadata.yaml').unlink()
    ev.note(f'a {n}-message bag ({len(data) // 1024} kB) cut to 60 % of its MCAP, '
            'metadata.yaml removed')
    rep = read_back(bag)
    ev.note(f'before repair: {"opens" if rep.ok else "does not open"}')
    _repair(ctx, ev, bag)
    rep = read_back(bag)
    got = rep.counts.get(topic, 0)
    ev.check(rep.ok and 0.4 * n <= got < n, f'repaired bag holds {got} of {n} messages (the '
             'complete chunks before the cut)')


#: the cases of this family, in the order of ``dnc-mpc faults --list``
CASES: list[Case] = [
    Case('sigkill_recorder_before_start', 'SIGKILL bag_recorder after it opened its bag, '
         'before sample 0; restart', 'the bag opens as left (rosbags, mcap); bag repair; the '
         'restarted recorder gets the whole run', _recorder_kill_body('before_start'),
         timeout=150.0, needs=NEW_CRASH_SAFE),
    Case('sigkill_recorder_mid_run', 'SIGKILL bag_recorder at sample 30 (real time); restart',
         'the bag opens as left with the samples up to the kill, at most 0.5 s lost; bag '
         'repair; the run goes on, the restarted recorder records its end',
         _recorder_kill_body('mid_run'), quick=True, timeout=150.0, needs=NEW_CRASH_SAFE),
    Case('sigkill_recorder_after_run', 'SIGKILL bag_recorder after the run, before SIGINT',
         'the bag opens as left with every sample; bag repair',
         _recorder_kill_body('after_run'), timeout=120.0, needs=NEW_CRASH_SAFE),
    Case('sigkill_recorder_lockstep_early', 'SIGKILL bag_recorder at sample 50 of a lock-step '
         'run', 'the bag as left holds every sample before the one in flight; vehicle_sim '
         'ERROR, then unpaced to the end', _lockstep_kill_body(50, 12.0), quick=True,
         timeout=150.0, needs=NEW_CRASH_SAFE),
    Case('sigkill_recorder_lockstep_late', 'SIGKILL bag_recorder at sample 1000 of a 1200-'
         'sample lock-step run', 'the same', _lockstep_kill_body(1000, 120.0), timeout=200.0,
         needs=NEW_CRASH_SAFE),
    Case('sigstop_recorder_lockstep', 'SIGSTOP bag_recorder 3 s during a lock-step run',
         "the simulator waits for it: the bag holds every sample, recorder exit 0, no 'lost'",
         _recorder_stop_body('lockstep'), quick=True, timeout=150.0, needs=NEW_RECORDING),
    Case('sigstop_recorder_realtime', 'SIGSTOP bag_recorder 3 s during a real-time run',
         "no silent loss: the bag holds what vehicle_sim published (exit 0), or each gap is "
         "logged ('lost', exit 6)", _recorder_stop_body('realtime'), timeout=150.0,
         needs=NEW_RECORDING),
    Case('recorder_loss_reported', 'SIGSTOP bag_recorder for the rest of an unpaced '
         '(paced_by \'\') 600-sample lock-step run', "the loss is reported: 'lost' lines "
         'naming the topics, recorder exit 6; the bag opens', _recorder_stop_body('unpaced'),
         timeout=150.0, needs=NEW_RECORDING),
    Case('bag_truncated_repair', 'a 6 MB bag cut to 60 % of its MCAP, no metadata.yaml',
         'dnc-mpc bag repair rebuilds it; it opens with the messages before the cut',
         _truncated_bag_body, timeout=60.0, needs=NEW_CRASH_SAFE),
]
