"""The set-ups the fault cases (:mod:`dnc_mpc_ros.faults.cases`) share, and their common
checks.

- :func:`controller_rig`: a real controller process, the harness as ``vehicle_sim`` (and as
  its peers), a probe of ``/diagnostics``, the real recorder;
- :func:`sim_rig`: the real simulator and recorder, the harness as the four wheel
  controllers;
- :func:`system_rig`: the real system as ``dnc-mpc run`` starts it, for the process faults
  and the closed-loop ones, whose runs :func:`scored_bag` checks and scores against the same
  rig run undisturbed (:func:`undisturbed_reference`);
- :func:`rogue_node`: a harness node (any name, a legitimate one too) publishing on the
  topics of a legitimate writer, and the checks of its refusal (:func:`check_rogue_reported`,
  :func:`check_rogue_gone`) and of the genuine writer's values being used
  (:func:`genuine_commands`, :func:`check_genuine_commands`).

The processes are started with the command lines of ``dnc-mpc run``
(:func:`run_commands`); a case appends its own ``-p`` (:func:`extra_params`).
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dnc_mpc_ros import interface as ifc

from dnc_mpc_ros.faults.actors import FakePeers, FakeSim, FakeWheels, matched, stamp, subscribed
from dnc_mpc_ros.faults.harness import (
    PROBE_NODE,
    TS_NS,
    Case,
    CaseAbort,
    CaseContext,
    CaseTimeout,
    Evidence,
    Probe,
    check_alive,
    check_bag,
    designed_controller,
    no_traceback,
    read_back,
    ros_args,
    torques_ok,
    write_scenario,
)

#: the wheel whose inputs the controller cases corrupt (and whose commands the simulator cases)
W = 'front_left'
#: the names of the statuses on /diagnostics: front_left's controller, the simulator, the
#: centralized controller
DIAG_W = f'wheel_controller/{W}'
SIM_DIAG = 'vehicle_sim'
CENTRAL_DIAG = 'centralized_controller'
#: the simulator waits for the recorder (as dnc-mpc run) and for the harness's probe, so the
#: probe hears every sample from sample 0 on
WAIT_FOR = 'bag_recorder,' + PROBE_NODE
#: the non-finite values the cases inject
NAN, INF = math.nan, math.inf


# ====================================================================== processes
def run_spec(ctx: CaseContext, *, mode: str = 'dnc', iterations: int = 0,
             duration: float = 3.0, realtime: bool = False):
    """The :class:`~dnc_mpc_ros.runner.run.RunSpec` of a case's processes: ``dnc-mpc run``'s,
    for a scenario of ``duration`` s (:func:`write_scenario`) in the case directory."""
    from dnc_mpc_ros.runner.run import RunSpec
    scen = write_scenario(ctx, duration)
    return RunSpec(name=ctx.case.name, mode=mode, iterations=iterations, scenario=str(scen),
                   realtime=realtime, tolerate_timeouts=realtime, out_dir=ctx.workdir)


def run_commands(ctx: CaseContext, *, mode: str = 'dnc', iterations: int = 0,
                 duration: float = 3.0, realtime: bool = False, bag: str = 'bag') -> dict:
    """The command lines of the processes exactly as ``dnc-mpc run`` starts them
    (:func:`dnc_mpc_ros.runner.run.commands` of :func:`run_spec`), keyed by node name; cases
    append their own ``-p`` (the last one given wins)."""
    return spec_commands(ctx, run_spec(ctx, mode=mode, iterations=iterations,
                                       duration=duration, realtime=realtime), bag)


def spec_commands(ctx: CaseContext, spec, bag: str = 'bag') -> dict:
    """:func:`run_commands` of a :func:`run_spec` made already."""
    from dnc_mpc_ros.runner.run import commands
    out = {}
    for key, argv in commands(spec, ctx.workdir / bag).items():
        name = ifc.wheel_node_name(key[len('wheel_'):]) if key.startswith('wheel_') else key
        out[name] = list(argv)
    return out


def extra_params(**params) -> list[str]:
    """Extra ``-p name:=value`` arguments (after an argv's ``--ros-args``)."""
    return ros_args(params)[1:]


def start_recorder(ctx: CaseContext, output: str = 'bag', mode: str = 'dnc', **params):
    """The real recorder as ``dnc-mpc run`` starts it for ``mode`` (whose controllers are the
    legitimate writers of the commands), into ``output``, with ``params``."""
    argv = run_commands(ctx, mode=mode, bag=output)['bag_recorder']
    return ctx.start_argv('bag_recorder', argv + extra_params(**params))


def stop_recorder(ctx: CaseContext, ev: Evidence, rec, expect_code: int | None = 0):
    """SIGINT to the recorder; with ``expect_code``, check its exit code (quoting its first
    'incomplete recording' line when it is not the expected one). Returns the code."""
    code = rec.stop()
    if expect_code is not None:
        gaps = [ln.split('incomplete recording: ')[-1] for ln in rec.log().splitlines()
                if 'incomplete recording' in ln]
        ev.check(code == expect_code, f'bag_recorder exit {code} on SIGINT' + (
            f" ('{gaps[0][:110]}'" + (f' and {len(gaps) - 1} more' if len(gaps) > 1 else '')
            + ')' if gaps and code != expect_code else ''))
    return code


def commands_ok(ev: Evidence, values, what: str = 'commands') -> bool:
    """Check that every torque of ``values`` is finite and within the limit."""
    ok, text = torques_ok(values)
    return ev.check(ok, f'{what}: {text}')


# ====================================================================== a controller
@dataclass
class ControllerRig:
    """What :func:`controller_rig` made: the harness's nodes and the real processes."""

    sim: FakeSim
    probe: Probe
    ctrl: object
    rec: object
    name: str
    diag: str
    peers: FakePeers | None = None


def controller_rig(ctx: CaseContext, *, mode: str = 'dnc', params: dict | None = None,
                   record: bool = True, model: bool = True,
                   centralized: bool = False, peers: bool = False,
                   before_start: Callable[[FakeSim, Probe], None] | None = None
                   ) -> ControllerRig:
    """A real controller process (wheel ``front_left``, or the centralized one), the harness
    as ``vehicle_sim`` (and, with ``peers``, as its three peers: made before the node starts,
    so that it activates only once its graph names them), a probe of /diagnostics and
    (``record``) the real recorder. ``before_start(sim, probe)`` is called before the
    processes start."""
    sim = FakeSim(ctx)
    probe = Probe(ctx)
    fake_peers = FakePeers(ctx, W) if peers else None
    if model:
        sim.publish_model()
    if before_start is not None:
        before_start(sim, probe)
    # a plain recorder: with wait_for_commands it would wait for all four command topics
    rec = (start_recorder(ctx, mode='centralized' if centralized else 'dnc',
                          wait_for_commands=False) if record else None)
    extra = extra_params(**(params or {}))
    if centralized:
        name, diag = ifc.CENTRALIZED_NODE, CENTRAL_DIAG
        argv = run_commands(ctx, mode='centralized')[name]
    else:
        name, diag = ifc.wheel_node_name(W), DIAG_W
        iterations = int((params or {}).get('iterations', 2 if mode != 'dnc' else 0))
        argv = run_commands(ctx, mode=mode, iterations=iterations)[name]
    ctrl = ctx.start_argv(name, argv + extra)
    if model:
        ctx.wait_log(ctrl, 'active: ', 40.0)
        ctx.wait(lambda: sim.connected([name], recorder=record), 20.0,
                 'the controller and the recorder matched to the harness')
    else:
        ctx.wait(lambda: subscribed(sim.node, name, ifc.LINEAR_MODEL_TOPICS)
                 and matched(sim.node, list(sim.lm_pubs.values())), 20.0,
                 'the controller subscribed to the linear model')
    if fake_peers is not None:
        ctx.wait(lambda: all(matched(n, [fake_peers.pubs[p]]) for p, n in
                             fake_peers.nodes.items())
                 and fake_peers.nodes[fake_peers.peers[0]].count_publishers(
                     ifc.plan_topic(W)) > 0, 20.0, 'plans matched with the harness peers')
    return ControllerRig(sim, probe, ctrl, rec, name, diag, fake_peers)


def iterating_controller_rig(ctx: CaseContext) -> ControllerRig:
    """:func:`controller_rig` for front_left in ``dnc_iter`` (2 iterations, a peer's plan
    given up after ``peer_timeout`` 0.5 s), the harness as its three peers."""
    return controller_rig(ctx, mode='dnc_iter', params={'iterations': 2, 'peer_timeout': 0.5},
                          peers=True)


def running_controller_rig(ctx: CaseContext, first: int = 3, **kw) -> ControllerRig:
    """:func:`controller_rig` (``kw``) once front_left has answered samples 0 .. first-1."""
    rig = controller_rig(ctx, **kw)
    for k in range(first):
        rig.sim.step(k, [W])
    return rig


def answered_once(ev: Evidence, sim: FakeSim, wheels, ks) -> bool:
    """Every sample of ``ks`` answered exactly once by every wheel, nothing else answered."""
    ks = list(ks)
    bad = []
    for w in wheels:
        a = sim.answers(w)
        bad += [f'{w}@{k}x{a.get(stamp(k), 0)}' for k in ks if a.get(stamp(k), 0) != 1]
        bad += [f'{w}@{s / TS_NS:g}?' for s in a if s not in {stamp(k) for k in ks}]
    return ev.check(not bad, f'each of {len(ks)} samples answered once' if not bad
                    else f'answers wrong: {", ".join(bad[:6])}')


def answered_safely(ev: Evidence, sim: FakeSim, wheels, ks) -> None:
    """:func:`answered_once`, and every command the harness got from ``wheels`` is within
    the limit (:func:`commands_ok`)."""
    answered_once(ev, sim, wheels, ks)
    commands_ok(ev, sim.all_commands(wheels))


def finish_controller(ctx, ev, rig: ControllerRig, allow_undecodable: int = 0) -> None:
    """The end of a controller case: the node alive and without a traceback, the recorder
    stopped (exit 0) and its bag read back."""
    check_alive(ev, rig.ctrl)
    no_traceback(ev, rig.ctrl)
    if rig.rec is not None:
        stop_recorder(ctx, ev, rig.rec)
        # efforts in this bag are the harness's (it plays the simulator): not checked here
        check_bag(ev, ctx.workdir / 'bag', applied=False, allow_undecodable=allow_undecodable)


# ====================================================================== the simulator
@dataclass
class SimRig:
    """What :func:`sim_rig` made."""

    wheels: FakeWheels
    probe: Probe
    sim: object
    rec: object
    n: int                      # samples integrated: x(0) .. x(n)


def sim_rig(ctx: CaseContext, duration: float = 3.0, realtime: bool = False,
            params: dict | None = None, before_start=None) -> SimRig:
    """The real simulator and recorder; the harness plays the four wheel controllers."""
    wheels = FakeWheels(ctx)
    probe = Probe(ctx, every_topic=True)
    if before_start is not None:
        before_start(wheels, probe)
    cmds = run_commands(ctx, duration=duration, realtime=realtime)
    rec = ctx.start_argv('bag_recorder', cmds['bag_recorder'])
    sim = ctx.start_argv('vehicle_sim', cmds['vehicle_sim'] + extra_params(
        command_timeout=0.3, wait_for_subscribers=WAIT_FOR, **(params or {})))
    ctx.wait(lambda: wheels.seen, 60.0, 'sample 0 from vehicle_sim')
    return SimRig(wheels, probe, sim, rec, round(duration / 0.1))


def front_left_policy(rig: SimRig, commands: Callable[[int, int], list]) -> Callable:
    """A :class:`~dnc_mpc_ros.faults.actors.FakeWheels` policy: front_left sends
    ``commands(k, s)`` (``(stamp, torque)`` pairs) in sample k stamped s, the other wheels
    their steady-state torque stamped s."""
    def policy(w, k, s):
        if w != W:
            return [(s, rig.wheels.u_ss[w])]
        return commands(k, s)
    return policy


def finish_sim(ctx, ev, rig: SimRig, expect_code: int = 0, **bag_kw):
    """The end of a simulator case: it ran its scenario to the end with ``expect_code``,
    published every sample, no traceback; the recorder stopped and the bag checked
    (``bag_kw``). Returns the bag read back."""
    code = ctx.wait_exit(rig.sim, 90.0)
    ev.check(code == expect_code, f'vehicle_sim ran to the end of its scenario, exit {code}'
             f' (expected {expect_code})')
    got = sorted({s for s, _ in rig.wheels.seen})
    ev.check(got == [stamp(k) for k in range(rig.n + 1)],
             f'{len(got)} of {rig.n + 1} samples published' + (
                 '' if got == [stamp(k) for k in range(rig.n + 1)] else ' (gaps)'))
    no_traceback(ev, rig.sim)
    stop_recorder(ctx, ev, rig.rec)
    return check_bag(ev, ctx.workdir / 'bag', samples=rig.n + 1, **bag_kw)


def applied_effort(rep, k: int, wheel: str = W) -> float:
    """The torque the simulator applied to ``wheel`` over sample k (the effort of k+1)."""
    by = {s: e for s, e in zip(rep.stamps, rep.efforts)}
    e = by.get(stamp(k + 1))
    return float('nan') if e is None else float(e[ifc.WHEELS.index(wheel)])


def compare_applied(ev: Evidence, rep, want: dict[int, float], ok_text: str,
                    bad_text: str) -> bool:
    """Compare the torques applied to front_left (from the bag) with ``want`` (sample ->
    N m); samples missing from the bag are not compared (the completeness check reports
    them), and said."""
    got = {k: applied_effort(rep, k) for k in want}
    missing = [k for k, a in got.items() if math.isnan(a)]
    wrong = [(k, a) for k, a in got.items() if k not in missing and not abs(a - want[k]) < 1e-9]
    note = f' ({len(missing)} samples not in the bag, not compared)' if missing else ''
    if wrong:
        k, a = wrong[0]
        return ev.check(False, f'{bad_text} at {len(wrong)} of {len(want) - len(missing)} '
                               f'samples, e.g. k={k}: {a:g} N m, not {want[k]:g}{note}')
    return ev.check(len(missing) < len(want), ok_text + note)


def legit_command(u_ss: float, k: int) -> float:
    """The legitimate command of the harness's front_left in sample k (varies, so a held
    torque is recognisable)."""
    return u_ss + 0.5 * k


# ====================================================================== the whole system
@dataclass
class SystemRig:
    """What :func:`system_rig` made: the probe and the processes (controllers by wheel, or
    ``'centralized'``), and the run's :class:`~dnc_mpc_ros.runner.run.RunSpec` (its stage
    cost scores the run)."""

    probe: Probe
    sim: object
    rec: object
    ctrls: dict
    n: int
    names: list
    spec: object = None


def system_rig(ctx: CaseContext, *, centralized: bool = False, mode: str = 'dnc',
               iterations: int = 0, duration: float = 30.0, realtime: bool = False,
               wait_start: bool = True, sim_params: dict | None = None) -> SystemRig:
    """The real system as ``dnc-mpc run`` starts it (wheel controllers in ``mode``, with
    ``iterations``, or the centralized controller), a scenario of ``duration`` s,
    command_timeout 0.2 s."""
    probe = Probe(ctx, wheel_states=True, commands=True, every_topic=True)
    mode = 'centralized' if centralized else mode
    spec = run_spec(ctx, mode=mode, iterations=iterations, duration=duration,
                    realtime=realtime)
    cmds = spec_commands(ctx, spec)
    rec = ctx.start_argv('bag_recorder', cmds.pop('bag_recorder'))
    sim_argv = cmds.pop('vehicle_sim') + extra_params(
        command_timeout=0.2, wait_for_subscribers=WAIT_FOR, **(sim_params or {}))
    ctrls = {}
    for name, argv in cmds.items():
        key = 'centralized' if name == ifc.CENTRALIZED_NODE else name[len('wheel_controller_'):]
        ctrls[key] = ctx.start_argv(name, argv)
    names = list(cmds)
    sim = ctx.start_argv('vehicle_sim', sim_argv)
    if wait_start:
        ctx.wait(lambda: probe.states, 60.0, 'sample 0 from vehicle_sim')
    return SystemRig(probe, sim, rec, ctrls, round(duration / 0.1), names, spec)


def wait_sample(ctx, rig: SystemRig, k: int, timeout: float = 30.0) -> int:
    """Wait until the probe has heard sample ``k``; the sample it is at then."""
    ctx.wait(lambda: rig.probe.last_stamp >= stamp(k), timeout, f'sample {k}')
    return rig.probe.last_stamp // TS_NS


def stop_others(ctx, rig: SystemRig) -> None:
    """Stop the controllers and the simulator (the recorder is the case's to stop)."""
    for p in [*rig.ctrls.values(), rig.sim]:
        p.stop()


# ====================================================================== the closed-loop cost
def scored_bag(ev: Evidence, rig: SystemRig, bag: Path) -> float:
    """The run's bag read back, checked and scored as ``dnc-mpc run`` does: it opens as left
    (:func:`read_back`), it holds what the publishers say they published
    (:func:`~dnc_mpc_ros.recording.analysis.delivery_gaps`) and each sample 0 .. n once on
    every state topic, the torques in ``vehicle/wheel_states`` are within the limit, and its
    closed-loop stage cost (:func:`~dnc_mpc_ros.recording.analysis.recording_of`,
    :func:`~dnc_mpc_ros.recording.analysis.run_metrics` with the run's
    :meth:`~dnc_mpc_ros.runner.run.RunSpec.stage_cost`), the bag as it is: the recorder
    holds only the pinned writers' messages on the run's topics. Returns the cost (NaN if
    the bag could not be scored)."""
    from dnc_mpc_ros.recording.analysis import delivery_gaps, recording_of, run_metrics
    from dnc_mpc_ros.recording.bags import read_bag
    from dnc_mpc_ros.recording.delivery import missing_samples
    rep = read_back(bag)
    if not ev.check(rep.ok, rep.text):
        return math.nan
    own = read_bag(bag)
    gaps = delivery_gaps(bag, own)
    ev.check(not gaps, 'the bag holds what every publisher says it published' if not gaps
             else 'incomplete bag: ' + '; '.join(g.line() for g in gaps[:2]))
    rec = recording_of(own)
    ok, text = torques_ok([e for row in rec.torques for e in row])
    ev.check(ok, f'applied (bag): {text}')
    short = missing_samples(rec.sample_ns, rig.n + 1, TS_NS)
    counts = sorted({len(v) for v in (rec.V, rec.beta, rec.yaw_rate, rec.sample_ns)})
    ev.check(short is None and counts == [rig.n + 1],
             f'the bag holds each of the {rig.n + 1} samples once on every state topic'
             if short is None and counts == [rig.n + 1] else
             (short.line() if short is not None else
              f'the bag holds {counts} messages per state topic for {rig.n + 1} samples'))
    metrics = run_metrics(rec, rig.spec.stage_cost(), source=str(bag))
    return float(metrics.get('closed_loop_cost', math.nan))


@dataclass
class Reference:
    """An undisturbed run of a rig (:func:`undisturbed_reference`): its closed-loop cost, its
    wall time, where it ran (a directory beside the cases'), whether it was reused."""

    cost: float
    seconds: float
    directory: Path
    reused: bool = False

    @property
    def text(self) -> str:
        return (f'{self.directory.name}, {"reused, " if self.reused else ""}run once for this '
                f'suite run in {self.seconds:.0f} s')


#: the undisturbed references measured by this process (one suite run, one pytest session):
#: rig configuration -> Reference
_REFERENCES: dict[tuple, Reference] = {}


def undisturbed_reference(ctx: CaseContext, **rig_kw) -> Reference:
    """The closed-loop cost of :func:`system_rig` (``rig_kw``; lock-step) run undisturbed to
    the end of its scenario, scored by :func:`scored_bag`: measured once per process and rig
    configuration, in ``reference_<mode>_<duration>s...`` beside the case's directory, and
    reused after (a lock-step run is deterministic). Raises CaseAbort, saying why, when the
    reference run fails."""
    from dnc_mpc_ros.modes import Mode
    key = tuple(sorted((k, tuple(sorted(v.items())) if isinstance(v, dict) else v)
                       for k, v in rig_kw.items()))
    ref = _REFERENCES.get(key)
    if ref is not None:
        ref.reused = True
        return ref
    label = Mode(rig_kw.get('mode', 'dnc')).label(rig_kw.get('iterations', 0))
    extra = ''.join(f'_{k}{v:g}' for k, v in sorted((rig_kw.get('sim_params') or {}).items()))
    name = f'reference_{label}_{rig_kw.get("duration", 30.0):g}s{extra}'
    where = ctx.workdir.parent / name
    if where.exists():                # a run before this one with the same --out
        import shutil
        shutil.rmtree(where)
    rctx = CaseContext(Case(name, 'none', 'the undisturbed run', lambda c, e: None,
                            timeout=ctx.remaining()), ctx.domain, where)
    rev = Evidence()
    t0 = time.monotonic()
    try:
        rig = system_rig(rctx, **rig_kw)
        code = rctx.wait_exit(rig.sim, 120.0)
        rev.check(code == 0, f'vehicle_sim exit {code}')
        stop_others(rctx, rig)
        stop_recorder(rctx, rev, rig.rec)
        cost = scored_bag(rev, rig, where / 'bag')
    finally:
        rctx.close()
    if not rev.passed or not math.isfinite(cost):
        raise CaseAbort(f'the undisturbed reference ({name}) failed: {rev.observed()}')
    ref = _REFERENCES[key] = Reference(cost, time.monotonic() - t0, where)
    return ref


# ====================================================================== rogue writers
@dataclass
class Rogue:
    """What :func:`rogue_node` made: its name, the node, its publishers by topic, and its
    endpoints' GIDs (dotted hex, as the nodes log them) by topic."""

    name: str
    node: object
    pubs: dict
    gids: dict[str, str] = field(default_factory=dict)

    @property
    def pub(self):
        """The publisher of a rogue on one topic."""
        (pub,) = self.pubs.values()
        return pub


def endpoint_gids(node, topic: str, name: str) -> set[str]:
    """The GIDs (dotted hex) of the publishers of ``topic`` that ``node``'s graph lists under
    the node name ``name``."""
    from dnc_mpc_ros.ros_common.pinned_subscription import gid_hex
    resolved = node.resolve_topic_name(topic)
    return {gid_hex(i.endpoint_gid)
            for i in node.get_publishers_info_by_topic(resolved) if i.node_name == name}


def rogue_node(ctx: CaseContext, name: str, msg_type, topics, qos, timeout: float = 10.0,
               subscribers: int = 2, meanwhile: Callable[[], None] | None = None) -> Rogue:
    """A harness node ``name`` (a legitimate node's name too: rclpy allows two) with a
    publisher of ``msg_type`` (or of ``msg_type[topic]``, a mapping) on each of ``topics``,
    returned once every one has matched
    ``subscribers`` subscriptions and has had 0.5 s more to be in everyone's graph.
    ``meanwhile()``, if given, is called over and over until then (e.g. a genuine sample
    stepped, so that the genuine writer never falls silent while the rogue is discovered).
    Its GIDs are those of the endpoints under ``name`` that are new (not the genuine
    writer's, for a second node of one name)."""
    node = ctx.ros.node(name, rosout=False)
    before = {t: endpoint_gids(node, t, name) for t in topics}
    types = msg_type if isinstance(msg_type, dict) else dict.fromkeys(topics, msg_type)
    pubs = {t: node.create_publisher(types[t], t, qos) for t in topics}
    gids = {}
    for t in topics:
        new = endpoint_gids(node, t, name) - before[t]
        if len(new) == 1:
            (gids[t],) = new

    def ready() -> bool:
        return all(p.get_subscription_count() >= subscribers for p in pubs.values())
    if meanwhile is None:
        ctx.wait(ready, timeout, f'the rogue {name} matched')
        ctx.sleep(0.5)                     # in everyone's graph
    else:
        limit = time.monotonic() + timeout
        since = None
        while since is None or time.monotonic() - since < 0.5:
            meanwhile()
            if since is None and ready():
                since = time.monotonic()
            if since is None and time.monotonic() > limit:
                raise CaseTimeout(f'the rogue {name} matched: not within {timeout:g} s')
    return Rogue(name, node, pubs, gids)


def _foreign_values(probe: Probe, diag: str) -> list[str]:
    return [s.values.get('foreign_publishers', '') for s in probe.of(diag)]


def fresh_value(ctx: CaseContext, probe: Probe, diag: str, key: str,
                timeout: float = 3.0) -> float:
    """The largest ``key`` of ``diag`` once a status published from now on is in (0 if none
    has it): a count to compare a later one with."""
    since = time.monotonic()
    ctx.wait(lambda: bool(probe.of(diag, since)), timeout, f'a status of {diag}', fail=False)
    return probe.value(diag, key, 0.0)


def check_rogue_reported(ev: Evidence, probe: Probe, proc, diag: str, rogue: Rogue | str,
                         counter: str, reason: str = '', sent: int | None = None,
                         before: float = 0.0) -> None:
    """The refusal of a rogue is reported: an ERROR line 'foreign publisher' naming it (with
    each of its GIDs, and ``reason`` in one of them), ``diag`` at ERROR with
    ``foreign_publishers`` naming it (``name (gid ...)``, its GIDs) and ``counter`` (a key,
    or the prefix of per-wheel keys) above ``before``: by exactly ``sent``, if given (every
    message of the rogue refused, nothing else)."""
    name = rogue if isinstance(rogue, str) else rogue.name
    gids = [] if isinstance(rogue, str) else sorted(set(rogue.gids.values()))
    lines = [ln for ln in proc.all_logs().splitlines() if ln.startswith('[ERROR]')
             and 'foreign publisher' in ln and f'/{name} (gid ' in ln]
    logged = bool(lines) and all(any(f'(gid {g})' in ln for ln in lines) for g in gids)
    with_reason = not reason or any(reason in ln for ln in lines)
    ev.check(logged and with_reason, f"{proc.name} ERROR 'foreign publisher': /{name}"
             + (f' with its gid{"s" if len(gids) > 1 else ""}' if gids else '')
             + (f", '{reason}'" if reason else '') if logged and with_reason else
             f"{proc.name} log lacks an ERROR 'foreign publisher' naming /{name}"
             + (f' and its gid {", ".join(gids)}' if gids else '')
             + (f" with '{reason}'" if reason else '')
             + (f" (it has: {lines[0].split(']: ', 1)[-1][:160]})" if lines else ''))
    worst = probe.worst_level(diag)
    values = _foreign_values(probe, diag)
    named = any(f'/{name} (gid ' in v for v in values) and all(
        any(f'/{name} (gid {g})' in v for v in values) for g in gids)
    keys = {k for st in probe.of(diag) for k in st.values if k.startswith(counter)}
    cnt = max((probe.value(diag, k) for k in keys), default=0.0)
    rose = cnt - before == sent if sent is not None else cnt > before
    ev.check(worst >= 2 and named and rose,
             f'{diag} level {worst}, foreign_publishers '
             f'{"names" if named else "does not name"} /{name} (gid ...), {counter} '
             f'{before:g} -> {cnt:g}' + ('' if sent is None else
                                        f' (the rogue sent {sent})'))


def check_rogue_gone(ctx: CaseContext, ev: Evidence, probe: Probe, proc, diag: str,
                     name: str, timeout: float = 6.0) -> None:
    """After a rogue left: its departure logged ('is gone') and a status of ``diag`` with
    ``foreign_publishers`` 'none' (within ``timeout`` s)."""
    since = time.monotonic()

    def clear() -> bool:
        st = [s for s in probe.of(diag, since)]
        return bool(st) and st[-1].values.get('foreign_publishers') == 'none'
    ok = ctx.wait(clear, timeout, f'{diag} foreign_publishers none', fail=False)
    gone = any('is gone' in ln and f'/{name} (gid ' in ln
               for ln in proc.all_logs().splitlines())
    ev.check(ok and gone, f'after it left: {proc.name} logged /{name} gone, foreign_publishers '
             'none' if ok and gone else f'after it left: {"" if gone else "no gone line, "}'
             f'foreign_publishers {"none" if ok else "still not none"} within {timeout:g} s')


# ====================================================================== genuine commands
def genuine_commands(sim: FakeSim, last: int, mode: str = 'dnc', iterations: int = 0,
                     replace: dict | None = None) -> dict[int, float]:
    """The commands front_left's controller computes from the genuine inputs the harness
    published (:attr:`FakeSim.inputs`) for samples 0 .. ``last``: the samples replayed in
    order through the node's per-sample logic (a
    :class:`~dnc_mpc_ros.nodes.sample_logic.WheelControllerCore` of the controller the
    nodes design), iterating (``mode`` 'dnc_iter') with every peer's plan at its
    steady-state torque (the harness peers' valid plan). ``replace``: sample -> (state,
    efforts) used instead (what a forged input would have commanded). Sample -> N m."""
    from dnc_mpc_ros.nodes.sample_logic import Sample, WheelControllerCore
    ctrl = designed_controller()
    core = WheelControllerCore(ctrl, W, mode, iterations, attribution=ctrl.config.attribution)
    zero = np.zeros((ctrl.design.N, 1))
    out = {}
    for i, k in enumerate(sorted(j for j in sim.inputs if j <= last)):
        x, effort = (replace or {}).get(k, sim.inputs[k])
        sample = Sample(index=i, stamp_ns=stamp(k), V=float(x[0]), beta=float(x[1]),
                        yaw_rate=float(x[2]), wheel_speeds=tuple(float(v) for v in x[3:]),
                        efforts=tuple(float(e) for e in effort))
        if mode == 'dnc':
            result = core.step(sample)
        else:
            core.begin_sample(sample)
            while core.rounds_left > 0:
                core.round([zero] * core.M)
            result = core.finish()
        out[k] = float(result.commands[0])
    return out


def check_genuine_commands(ev: Evidence, sim: FakeSim, ks, mode: str = 'dnc',
                           iterations: int = 0, tol: float = 1e-6) -> bool:
    """Every command front_left's controller sent for a sample of ``ks`` is the one the
    genuine inputs give (:func:`genuine_commands`, within ``tol`` N m)."""
    ks = list(ks)
    want = genuine_commands(sim, max(ks), mode, iterations)
    got = {k: [v for s, v in sim.cmds[W] if s == stamp(k)] for k in ks}
    bad = [(k, g) for k, g in got.items() if not g or any(not abs(v - want[k]) <= tol for v in g)]
    worst = max((abs(v - want[k]) for k, g in got.items() for v in g), default=math.nan)
    if bad:
        k, g = bad[0]
        return ev.check(False, f'{len(bad)} of {len(ks)} commands are not the genuine-state '
                               f'command, e.g. k={k}: {g or "none"}, not {want[k]:.3f} N m')
    span = f'{ks[0]}-{ks[-1]}' + ('' if len(ks) == ks[-1] - ks[0] + 1 else ' but the lost')
    return ev.check(True, f'the {len(ks)} commands of samples {span} are the genuine-state '
                          f'commands (max |diff| {worst:.1e} N m)')
