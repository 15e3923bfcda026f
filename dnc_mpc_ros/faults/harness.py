"""The fault-injection harness: processes, the harness's own ROS nodes, evidence.

Every case runs in its own ROS domain (:func:`domain_range`), on loopback
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``), in its own directory (logs, bags). The nodes
under test are child processes started as ``python -m <module> --ros-args ...``, exactly like
``dnc-mpc run`` starts them; the harness side (nodes that play the simulator or a wheel
controller, rogue nodes, the probe of ``/diagnostics``) lives in one rclpy context of this
process, spun only inside the bounded waits of :class:`CaseContext`. A case has a deadline;
every wait ends at it (:class:`CaseTimeout`), and :meth:`CaseContext.close` always runs: the
case's :class:`~dnc_mpc_ros.runner.processes.Supervisor` continues stopped processes, sends
SIGINT (the recorder last, so its bag is closed), waits, and SIGKILLs what is left, also on
KeyboardInterrupt.

Evidence (:class:`Evidence`) is a list of checks, each with the short text that goes into
the ``observed`` column of the table.
"""
from __future__ import annotations

import math
import os
import subprocess
import sys
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from dnc_mpc_ros import interface as ifc
from dnc_mpc_ros.domain_id import FAULT_DOMAIN_RANGE
from dnc_mpc_ros.runner.processes import Child, Supervisor, ros_env
from dnc_mpc_ros.settings import shipped_sample_time, shipped_torque_limit

#: The motor limit every applied torque must respect, N m (config/vehicle.yaml), and the
#: sample time of the cases, ns (config/vehicle_sim.yaml).
TORQUE_LIMIT = shipped_torque_limit()
TS_NS = round(shipped_sample_time() * 1_000_000_000)
#: Domain ids of the cases when neither ``--domains`` nor DNC_MPC_FAULT_DOMAINS says.
DEFAULT_DOMAINS = '{}-{}'.format(*FAULT_DOMAIN_RANGE)
#: Longest wait for one process after SIGINT before SIGKILL, s.
STOP_GRACE_S = 8.0
#: Package root: the directory that holds ``dnc_mpc_ros`` and ``vehicle_sim``.
PACKAGE_ROOT = Path(__file__).resolve().parent.parent.parent

SIM_MODULE = 'vehicle_sim.node'
WHEEL_MODULE = 'dnc_mpc_ros.nodes.wheel_controller'
CENTRALIZED_MODULE = 'dnc_mpc_ros.nodes.centralized_controller'
RECORDER_MODULE = 'dnc_mpc_ros.nodes.bag_recorder'
#: The harness's listening node (never a publisher on a contract topic).
PROBE_NODE = 'fault_probe'


class CaseTimeout(Exception):
    """A bounded wait of a case ran out (the text says what was awaited)."""


class CaseAbort(Exception):
    """The case cannot go on (its evidence so far says why)."""


# ====================================================================== domains
def domain_range(spec: str | None = None) -> list[int]:
    """The ROS domain ids the cases use, one per case in turn: ``spec`` (``'LO-HI'`` or
    ``'N'``), else ``$DNC_MPC_FAULT_DOMAINS``, else :data:`DEFAULT_DOMAINS`.

    Raises:
        ValueError: for a malformed range or ids outside 0..232.
    """
    text = spec or os.environ.get('DNC_MPC_FAULT_DOMAINS') or DEFAULT_DOMAINS
    try:
        lo, _, hi = text.partition('-')
        lo_i, hi_i = int(lo), int(hi or lo)
    except ValueError:
        raise ValueError(f"domain range {text!r}: expected 'LO-HI', e.g. 51-101") from None
    if not 0 <= lo_i <= hi_i <= 101:
        raise ValueError(f'domain range {text!r}: ids must satisfy 0 <= LO <= HI <= 101 '
                         "(higher ids' ports lie in Linux's ephemeral port range)")
    return list(range(lo_i, hi_i + 1))


def domain_ports_free(domain: int, participants: int = 12) -> bool:
    """The UDP ports of ``domain``'s first participants (the RTPS well-known unicast ports,
    discovery and user data) are not taken on this machine. Ids above 101 lie in Linux's
    ephemeral port range, where any process may hold one for a while; a participant that
    cannot bind its port takes another id, which has been seen to break discovery."""
    import socket
    base = 7400 + 250 * domain
    ports = [base + 10 + 2 * i for i in range(participants)]
    ports += [base + 11 + 2 * i for i in range(participants)]
    for port in ports:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            try:
                sock.bind(('', port))
            except OSError:
                return False
    return True


def pick_domain(domains: Sequence[int], start: int) -> int:
    """The first domain of ``domains`` from index ``start`` on (cyclically) whose ports are
    free (:func:`domain_ports_free`) and that is not the caller's own ``ROS_DOMAIN_ID``;
    ``domains[start]`` if none is."""
    n = len(domains)
    own = os.environ.get('ROS_DOMAIN_ID', '')
    for i in range(n):
        d = domains[(start + i) % n]
        if str(d) != own and domain_ports_free(d):
            return d
    return domains[start % n]


# ====================================================================== evidence
class Evidence:
    """The checks of one case; ``observed`` joins their texts (failed ones marked)."""

    def __init__(self) -> None:
        self.items: list[tuple[bool, str]] = []

    def check(self, ok: bool, text: str) -> bool:
        self.items.append((bool(ok), text))
        return bool(ok)

    def note(self, text: str) -> None:
        """A fact that is not a pass/fail condition."""
        self.items.append((True, text))

    def require(self, ok: bool, text: str) -> None:
        """A check the rest of the case depends on: abort the case when it fails."""
        if not self.check(ok, text):
            raise CaseAbort(text)

    @property
    def passed(self) -> bool:
        return bool(self.items) and all(ok for ok, _ in self.items)

    def observed(self) -> str:
        return '; '.join(t if ok else f'FAILED: {t}' for ok, t in self.items)


def torques_ok(values: Iterable[float], limit: float = TORQUE_LIMIT) -> tuple[bool, str]:
    """Every value finite and within +-limit; the text says how many and the worst."""
    vals = [float(v) for v in values]
    bad = [v for v in vals if not math.isfinite(v) or abs(v) > limit * (1 + 1e-9)]
    worst = max((abs(v) for v in vals if math.isfinite(v)), default=float('nan'))
    if not vals:
        return False, 'no torque seen'
    if bad:
        return False, f'{len(bad)} of {len(vals)} torques non-finite or beyond {limit:g} ' \
                      f'(e.g. {bad[0]!r})'
    return True, f'{len(vals)} torques finite, max |u| {worst:.1f} <= {limit:g}'


@dataclass
class Outcome:
    """What a case produced: pass/fail, the observed text, its wall time."""

    name: str
    fault: str
    expected: str
    passed: bool
    observed: str
    seconds: float
    domain: int
    workdir: str


@dataclass
class Case:
    """One fault-injection case.

    Attributes:
        name: the id (``--case NAME``, the pytest id).
        fault: what is injected.
        expected: what the system must do.
        body: ``body(ctx, ev)`` runs the case, adding checks to ``ev``.
        quick: in ``--quick`` and in the pytest subset (CI).
        timeout: the case's deadline, s (every wait ends at it; processes killed after).
        needs: '' for behaviour that existed before the suite, else the later feature it checks.
    """

    name: str
    fault: str
    expected: str
    body: Callable[[CaseContext, Evidence], None]
    quick: bool = False
    timeout: float = 90.0
    needs: str = ''


# ====================================================================== processes
def ros_args(params: dict) -> list[str]:
    """``--ros-args -p k:=v ...`` (booleans as true/false, lists as [a,b])."""
    out = ['--ros-args']
    for k, v in params.items():
        if isinstance(v, bool):
            v = 'true' if v else 'false'
        elif isinstance(v, list | tuple):
            v = '[' + ','.join(str(x) for x in v) + ']'
        elif v == '':
            v = "''"                     # `-p name:=` alone does not parse
        out += ['-p', f'{k}:={v}']
    return out


# ====================================================================== the case context
class CaseContext:
    """What a case works with: its domain, directory, deadline, processes and ROS side."""

    def __init__(self, case: Case, domain: int, workdir: Path) -> None:
        self.case = case
        self.domain = domain
        # absolute: the case's processes run in it, so a relative path (the default
        # runs/faults_<time>) would mean another directory to them
        self.workdir = Path(workdir).resolve()
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.started = time.monotonic()
        self.deadline = self.started + case.timeout
        self._ros: RosSide | None = None
        self.env = {**ros_env(domain), 'PYTHONUNBUFFERED': '1', 'OPENBLAS_NUM_THREADS': '1',
                    'PYTHONPATH': os.pathsep.join(
                        [str(PACKAGE_ROOT)] + [p for p in os.environ.get(
                            'PYTHONPATH', '').split(os.pathsep) if p])}
        #: the case's processes, run in its directory, their logs there
        self.processes = Supervisor(workdir, self.env, cwd=workdir, grace=STOP_GRACE_S)

    # ---------------------------------------------------------------- time
    def remaining(self) -> float:
        return self.deadline - time.monotonic()

    def _bound(self, timeout: float, what: str) -> float:
        left = self.remaining()
        if left <= 0:
            raise CaseTimeout(f'case deadline ({self.case.timeout:g} s) passed before {what}')
        return min(timeout, left)

    def wait(self, predicate: Callable[[], bool], timeout: float, what: str,
             fail: bool = True) -> bool:
        """Spin the harness's nodes (if any) until ``predicate()``; at most ``timeout`` s and
        never past the case's deadline. False on timeout, or CaseTimeout with ``fail``."""
        limit = time.monotonic() + self._bound(timeout, what)
        while not predicate():
            now = time.monotonic()
            if now >= limit:
                if fail:
                    raise CaseTimeout(f'{what}: not within {timeout:g} s')
                return False
            self.spin(min(0.02, limit - now))
        return True

    def sleep(self, seconds: float) -> None:
        """Spin for ``seconds`` (bounded by the deadline)."""
        limit = time.monotonic() + self._bound(seconds, f'a {seconds:g} s pause')
        while (left := limit - time.monotonic()) > 0:
            self.spin(min(0.02, left))

    def spin(self, timeout: float) -> None:
        if self._ros is not None:
            self._ros.executor.spin_once(timeout_sec=max(0.0, timeout))
        else:
            time.sleep(max(0.0, timeout))

    # ---------------------------------------------------------------- ROS side
    @property
    def ros(self) -> RosSide:
        if self._ros is None:
            self._ros = RosSide(self.domain)
        return self._ros

    # ---------------------------------------------------------------- processes
    def start(self, name: str, module: str, params: dict | None = None,
              extra: Sequence[str] = ()) -> Child:
        """Start ``python -m module --ros-args -p ...`` as the process ``name``."""
        argv = [sys.executable, '-m', module, *ros_args(params or {}), *extra]
        return self.start_argv(name, argv)

    def start_argv(self, name: str, argv: Sequence[str]) -> Child:
        """Start ``argv`` as the process ``name`` (again, after it ended)."""
        return self.processes.start(name, argv)

    def run_command(self, argv: Sequence[str], timeout: float = 60.0
                    ) -> subprocess.CompletedProcess:
        """Run a command to its end (bounded), output captured."""
        t = self._bound(timeout, f'{argv[:3]}')
        return subprocess.run(list(argv), env=self.env, cwd=self.workdir, capture_output=True,
                              text=True, timeout=t, stdin=subprocess.DEVNULL)

    def wait_log(self, proc: Child, text: str, timeout: float = 30.0,
                 fail: bool = True) -> bool:
        """Wait until ``text`` is in the process's output (this run)."""
        def seen() -> bool:
            if text in proc.log():
                return True
            if not proc.alive:
                raise CaseAbort(f'{proc.name} exited with {proc.returncode} before logging '
                                f'{text!r}')
            return False
        return self.wait(seen, timeout, f'{proc.name} to log {text!r}', fail=fail)

    def wait_exit(self, proc: Child, timeout: float, fail: bool = True) -> int | None:
        self.wait(lambda: not proc.alive, timeout, f'{proc.name} to exit', fail=fail)
        return proc.poll()

    def close(self) -> None:
        """Stop every process (the recorder last) and the ROS side. Always called."""
        try:
            self.processes.stop_all()
        finally:
            if self._ros is not None:
                self._ros.close()
                self._ros = None


def run_case(case: Case, domain: int, workdir: Path) -> Outcome:
    """Run one case to its end, bounded by its timeout; every process is cleaned up."""
    ctx = CaseContext(case, domain, workdir)
    ev = Evidence()
    t0 = time.monotonic()
    try:
        try:
            case.body(ctx, ev)
        except CaseAbort as exc:
            # a failed requirement is in the evidence already; a wait's abort (a process
            # that exited before logging what was awaited) is not
            if not any(not ok and text == str(exc) for ok, text in ev.items):
                ev.check(False, str(exc))
        except CaseTimeout as exc:
            ev.check(False, f'timed out: {exc}')
        except Exception as exc:  # noqa: BLE001 - a harness error fails the case, not the run
            (workdir / 'harness_error.txt').write_text(traceback.format_exc())
            ev.check(False, f'harness error {type(exc).__name__}: {exc} (see '
                            f'{workdir}/harness_error.txt)')
    finally:
        ctx.close()
    return Outcome(case.name, case.fault, case.expected, ev.passed, ev.observed(),
                   time.monotonic() - t0, domain, str(workdir))


# ====================================================================== the ROS side
class RosSide:
    """One rclpy context in the case's domain with a SingleThreadedExecutor (spun by the
    case's waits only)."""

    def __init__(self, domain: int) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        self.context = Context()
        rclpy.init(args=[], context=self.context, domain_id=domain)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.nodes: list = []

    def node(self, name: str, rosout: bool = True):
        """A node of this context; ``rosout`` False: no /rosout logger publisher (a second
        node of one name would have rcl warn that the name's is taken)."""
        from rclpy.node import Node
        n = Node(name, context=self.context, start_parameter_services=False,
                 enable_rosout=rosout)
        self.executor.add_node(n)
        self.nodes.append(n)
        return n

    def remove(self, node) -> None:
        """Take a node out of the graph (a rogue leaving)."""
        if node in self.nodes:
            self.executor.remove_node(node)
            self.nodes.remove(node)
            node.destroy_node()

    def close(self) -> None:
        import rclpy
        try:
            for n in reversed(self.nodes):
                self.executor.remove_node(n)
                n.destroy_node()
            self.nodes.clear()
        finally:
            self.executor.shutdown(timeout_sec=1.0)
            rclpy.try_shutdown(context=self.context)


def level_of(level) -> int:
    """A DiagnosticStatus level (bytes in rclpy) as an int: 0 OK, 1 WARN, 2 ERROR."""
    return level[0] if isinstance(level, bytes | bytearray) else int(level)


LEVEL_NAMES = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}


@dataclass
class Status:
    t: float
    name: str
    level: int
    message: str
    values: dict[str, str]


class Probe:
    """Listens, never publishes on a contract topic: ``/diagnostics`` (every status),
    optionally the applied torques (``vehicle/wheel_states``) and the torque commands."""

    def __init__(self, ctx: CaseContext, name: str = PROBE_NODE, wheel_states: bool = False,
                 commands: bool = False, every_topic: bool = False) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import WrenchStamped
        from sensor_msgs.msg import JointState

        from dnc_mpc_ros.ros_common.messages import SAMPLE_QOS
        self.ctx = ctx
        self.node = ctx.ros.node(name)
        self.statuses: list[Status] = []
        self.node.create_subscription(DiagnosticArray, ifc.TOPIC_DIAGNOSTICS, self._on_diag,
                                      100)
        self.states: list[tuple[int, list[float], list[float]]] = []   # stamp, speeds, effort
        self.commands: dict[str, list[tuple[int, float]]] = {w: [] for w in ifc.WHEELS}
        if wheel_states:
            self.node.create_subscription(JointState, ifc.TOPIC_WHEEL_STATES, self._on_ws,
                                          SAMPLE_QOS)
        if commands:
            for w in ifc.WHEELS:
                self.node.create_subscription(
                    WrenchStamped, ifc.torque_cmd_topic(w),
                    lambda m, w=w: self._on_cmd(w, m), SAMPLE_QOS)
        if every_topic:
            # every other per-sample topic too (raw, not read): a simulator told to wait for
            # this node (wait_for_subscribers) then starts only when the probe hears it all
            from dnc_mpc_ros.recording.bags import message_class
            taken = {ifc.TOPIC_DIAGNOSTICS} | ({ifc.TOPIC_WHEEL_STATES} if wheel_states
                                              else set())
            taken |= {ifc.torque_cmd_topic(w) for w in ifc.WHEELS} if commands else set()
            for t in ifc.PER_SAMPLE_TOPICS:
                if t not in taken:
                    self.node.create_subscription(message_class(ifc.TOPIC_TYPES[t]), t,
                                                  lambda raw: None, SAMPLE_QOS, raw=True)

    def _on_diag(self, msg) -> None:
        now = time.monotonic()
        for s in msg.status:
            self.statuses.append(Status(now, s.name, level_of(s.level), s.message,
                                        {kv.key: kv.value for kv in s.values}))

    def _on_ws(self, msg) -> None:
        from dnc_mpc_ros.ros_common.messages import stamp_to_ns
        self.states.append((stamp_to_ns(msg.header.stamp), list(msg.velocity),
                            list(msg.effort)))

    def _on_cmd(self, wheel: str, msg) -> None:
        from dnc_mpc_ros.ros_common.messages import command_of
        self.commands[wheel].append(command_of(msg))

    # ---------------------------------------------------------------- queries
    def of(self, name: str, since: float = 0.0) -> list[Status]:
        return [s for s in self.statuses if s.name == name and s.t >= since]

    def last(self, name: str) -> Status | None:
        st = self.of(name)
        return st[-1] if st else None

    def value(self, name: str, key: str, default: float = float('nan'),
              since: float = 0.0) -> float:
        """The largest numeric value of ``key`` in the statuses of ``name``."""
        vals = []
        for s in self.of(name, since):
            try:
                vals.append(float(s.values[key]))
            except (KeyError, ValueError):
                pass
        return max(vals) if vals else default

    def worst_level(self, name: str, since: float = 0.0) -> int:
        return max((s.level for s in self.of(name, since)), default=-1)

    def wait_value(self, name: str, key: str, minimum: float, timeout: float = 5.0,
                   fail: bool = False) -> float:
        """Wait for a status of ``name`` with ``key`` >= ``minimum``; the largest seen."""
        self.ctx.wait(lambda: self.value(name, key, -math.inf) >= minimum, timeout,
                      f'{name} {key} >= {minimum:g}', fail=fail)
        return self.value(name, key)

    @property
    def last_stamp(self) -> int:
        return self.states[-1][0] if self.states else -1

    def applied(self) -> list[float]:
        return [e for _, _, eff in self.states for e in eff]


def report_status(ev: Evidence, probe: Probe, name: str, keys: Sequence[str],
                  before: dict[str, float] | None = None, level: int | None = 1,
                  since: float = 0.0) -> bool:
    """Check that ``name`` reported: one of ``keys`` rose above ``before`` (0 by default)
    and, unless ``level`` is None, a status at ``level`` or worse; the text says what it
    saw."""
    before = before or {}
    rose = []
    for k in keys:
        v = probe.value(name, k, since=since)
        if math.isfinite(v) and v > before.get(k, 0.0):
            rose.append(f'{k} {before.get(k, 0.0):g}->{v:g}')
    worst = probe.worst_level(name, since)
    ok_level = level is None or worst >= level
    text = (f'{name} status {LEVEL_NAMES.get(worst, "none")}'
            + (f', {", ".join(rose)}' if rose else f', none of {", ".join(keys)} rose'))
    return ev.check(ok_level and bool(rose), text)


def log_has(ev: Evidence, proc: Child, text: str, all_runs: bool = True) -> bool:
    """Check that the process logged ``text``."""
    log = proc.all_logs() if all_runs else proc.log()
    return ev.check(text in log, f"{proc.name} log {'has' if text in log else 'lacks'} "
                                 f"'{text}'")


def check_alive(ev: Evidence, *procs: Child) -> bool:
    ok = True
    for p in procs:
        ok &= ev.check(p.alive, f'{p.name} running' if p.alive
                       else f'{p.name} exited with {p.returncode}')
    return ok


def no_traceback(ev: Evidence, *procs: Child) -> bool:
    bad = [p.name for p in procs if 'Traceback' in p.all_logs()]
    return ev.check(not bad, 'no traceback' if not bad else f'traceback in {", ".join(bad)}')


# ====================================================================== the model
_MODEL_CACHE: dict = {}


def linear_model():
    """The vehicle's linear model as vehicle_sim publishes it (computed once per process)."""
    if 'lm' not in _MODEL_CACHE:
        from dnc_mpc_ros.runner.inprocess import vehicle_linear_model
        _MODEL_CACHE['lm'] = vehicle_linear_model()[2]
    return _MODEL_CACHE['lm']


def warm_design() -> float:
    """Store the controller design for the linear model (the nodes then start in about a
    second instead of each waiting for the SDP); once per process. Returns the seconds."""
    if 'design' in _MODEL_CACHE:
        return 0.0
    t0 = time.monotonic()
    from dnc_mpc_ros.vehicle_control.controller import VehicleController, load_controller_config
    _MODEL_CACHE['design'] = VehicleController(linear_model(), load_controller_config())
    return time.monotonic() - t0


def designed_controller():
    """The controller designed for the linear model with the shipped configuration, as the
    nodes design it (:func:`warm_design`, once per process)."""
    warm_design()
    return _MODEL_CACHE['design']


def write_scenario(ctx: CaseContext, duration: float, name: str = 'fault') -> Path:
    """A scenario file in the case directory: the cornering start, ``duration`` s long
    (checked: :func:`vehicle_sim.scenario.write_scenario`)."""
    from vehicle_sim import scenario

    path = ctx.workdir / f'{name}.yaml'
    scenario.write_scenario(path, {'name': name, 'duration': duration,
                                   'initial_offset': {'V': -1.0, 'beta_deg': 2.0,
                                                      'yaw_rate_deg': -5.0},
                                   'wheel_speeds': 'scaled'})
    return path


# ====================================================================== bags
@dataclass
class BagReport:
    ok: bool
    text: str
    counts: dict[str, int] = field(default_factory=dict)
    efforts: list[list[float]] = field(default_factory=list)
    stamps: list[int] = field(default_factory=list)      # wheel_states header stamps
    commands: dict[str, list[tuple[int, float]]] = field(default_factory=dict)  # wheel ->
    #: it did not open because a kill tore the checkpoint being written (the repair's case)
    torn: bool = False


def read_back(bag: Path, allow_undecodable: int = 0) -> BagReport:
    """Open a bag as the recorder left it (no repair): rosbags' Reader and the ``mcap`` reader
    (:func:`~dnc_mpc_ros.recording.bags.summarize_bag`), every message deserialized by rclpy; the
    efforts of ``vehicle/wheel_states`` (the torques the simulator applied)."""
    from rclpy.serialization import deserialize_message

    from dnc_mpc_ros.recording.bags import (BagNeedsRepairError, message_class, open_bag,
                                            summarize_bag)
    from dnc_mpc_ros.ros_common.messages import stamp_to_ns
    try:
        summary = summarize_bag(bag)
    except Exception as exc:  # noqa: BLE001 - any failure to open is the finding
        return BagReport(False, f'bag does not open: {type(exc).__name__}: '
                                f'{str(exc).splitlines()[0] if str(exc) else ""}'[:200],
                         torn=isinstance(exc, BagNeedsRepairError))
    counts = {t: s['count'] for t, s in summary.items()}
    efforts, stamps, undecodable = [], [], 0
    commands: dict[str, list[tuple[int, float]]] = {w: [] for w in ifc.WHEELS}
    cmd_topics = {'/' + ifc.torque_cmd_topic(w): w for w in ifc.WHEELS}
    try:
        with open_bag(bag) as reader:
            classes = {c.msgtype: message_class(c.msgtype) for c in reader.connections}
            for conn, _, raw in reader.messages():
                try:
                    msg = deserialize_message(raw, classes[conn.msgtype])
                except Exception:  # noqa: BLE001
                    undecodable += 1
                    continue
                if conn.topic == '/' + ifc.TOPIC_WHEEL_STATES:
                    efforts.append(list(msg.effort))
                    stamps.append(stamp_to_ns(msg.header.stamp))
                elif conn.topic in cmd_topics:
                    commands[cmd_topics[conn.topic]].append(
                        (stamp_to_ns(msg.header.stamp), float(msg.wrench.torque.y)))
    except Exception as exc:  # noqa: BLE001
        return BagReport(False, f'bag messages unreadable: {type(exc).__name__}: {exc}'[:200],
                         counts)
    monotone = all(s['monotone'] for s in summary.values())
    total = sum(counts.values())
    ok = monotone and undecodable <= allow_undecodable
    text = (f'bag opens ({total} msgs, {counts.get("/" + ifc.TOPIC_WHEEL_STATES, 0)} '
            f'wheel_states)' + ('' if monotone else ', stamps not monotone')
            + (f', {undecodable} undecodable' if undecodable else ''))
    return BagReport(ok, text, counts, efforts, stamps, commands)


def check_bag(ev: Evidence, bag: Path, applied: bool = True, samples: int | None = None,
              allow_undecodable: int = 0) -> BagReport:
    """The bag opens and reads back; with ``applied``, every applied torque in it is finite
    and within the limit; with ``samples``, it holds that many wheel_states."""
    rep = read_back(bag, allow_undecodable)
    ev.check(rep.ok, rep.text)
    if rep.ok and applied:
        ok, text = torques_ok([e for row in rep.efforts for e in row])
        ev.check(ok, f'applied (bag): {text}')
    if rep.ok and samples is not None:
        n = len(set(rep.stamps))
        ev.check(n == samples, f'bag holds {n} of {samples} samples')
    return rep
