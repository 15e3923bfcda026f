"""Launch-free test harness for ROS nodes: isolated in-process contexts and child processes.

Everything here relies on ``test/conftest.py``: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a
random ``ROS_DOMAIN_ID`` per test session, exported so child processes inherit them. No traffic
leaves loopback and parallel sessions do not cross-talk.

In process::

    with RosHarness() as ros:
        recorder = ros.add(BagRecorderNode(context=ros.context))
        probe = ros.node('probe')                    # a plain helper node, already added
        pub = probe.create_publisher(Float64, 'vehicle/velocity', 10)
        ros.spin_until(lambda: pub.get_subscription_count() > 0, timeout=5.0)

As a child process::

    with NodeProcess.module('dnc_mpc_ros.nodes.bag_recorder', tmp_path,
                            ros_args=['-p', 'output:=x']) as proc:
        ...   # SIGINT, wait, SIGKILL if needed, always, even on test failure
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from types import TracebackType
from typing import Self, TypeVar

import rclpy
from rcl_interfaces.msg import Log
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

N = TypeVar('N', bound=Node)

#: Repository root: child processes run from here so ``python -m dnc_mpc_ros...`` imports the
#: checkout even when the package is not installed.
REPO_ROOT = Path(__file__).resolve().parent.parent


class RosHarness:
    """An isolated ``rclpy.Context`` with a ``SingleThreadedExecutor`` on it.

    ``rclpy.init(context=ctx)`` installs no signal handlers for a non-default context, so the
    harness leaves pytest's Ctrl-C alone. On exit every node added is destroyed (after its
    optional ``on_process_exit()`` hook), then the executor and the context are shut down.
    """

    context: Context
    executor: SingleThreadedExecutor
    nodes: list[Node]

    def __init__(self, args: Sequence[str] | None = None) -> None:
        """Args: command line for ``rclpy.init`` (e.g. ``['--ros-args', '-p', 'x:=1']``)."""
        self._args = list(args) if args is not None else None
        self.context = Context()
        self.nodes = []

    def __enter__(self) -> Self:
        """Initialize the context and create the executor."""
        rclpy.init(args=self._args, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        return self

    def add(self, factory: Callable[[], N] | N) -> N:
        """Add a node to the executor; a callable is called first to build it.

        A node built by the factory must be created with ``context=harness.context``.
        """
        node = factory if isinstance(factory, Node) else factory()
        self.executor.add_node(node)
        self.nodes.append(node)
        return node

    def node(self, name: str, **kwargs) -> Node:
        """A plain helper node (publishers, probes) in this context, already added."""
        return self.add(Node(name, context=self.context, **kwargs))

    def spin_once(self, timeout: float = 0.05) -> None:
        """Run at most one ready callback, waiting at most ``timeout`` s for one."""
        self.executor.spin_once(timeout_sec=timeout)

    def spin_until(self, predicate: Callable[[], bool], timeout: float = 5.0,
                   what: str | None = None) -> float:
        """Spin until ``predicate()`` is true; return the seconds it took.

        Raises:
            TimeoutError: after ``timeout`` s, naming ``what`` (or the predicate).
        """
        start = time.monotonic()
        deadline = start + timeout
        while not predicate():
            now = time.monotonic()
            if now >= deadline:
                name = what or getattr(predicate, '__name__', repr(predicate))
                raise TimeoutError(f'spin_until: {name} not true after {timeout:.1f} s')
            self.executor.spin_once(timeout_sec=min(0.05, deadline - now))
        return time.monotonic() - start

    def spin_for(self, duration: float) -> None:
        """Spin for ``duration`` s (use :meth:`spin_until` where there is a condition)."""
        deadline = time.monotonic() + duration
        while (left := deadline - time.monotonic()) > 0:
            self.executor.spin_once(timeout_sec=min(0.05, left))

    def remove(self, node: Node) -> None:
        """Take one node out: its ``on_process_exit()`` hook, then destroy it."""
        self.executor.remove_node(node)
        self.nodes.remove(node)
        _finish_node(node)

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        """Destroy all nodes (hooks first), shut down executor and context."""
        try:
            for node in reversed(self.nodes):
                self.executor.remove_node(node)
                _finish_node(node)
            self.nodes.clear()
        finally:
            self.executor.shutdown(timeout_sec=1.0)
            rclpy.try_shutdown(context=self.context)


def _finish_node(node: Node) -> None:
    """Call the optional ``on_process_exit()`` hook, then destroy the node."""
    try:
        hook = getattr(node, 'on_process_exit', None)
        if callable(hook):
            hook()
    finally:
        node.destroy_node()


class RosoutLog:
    """Every ``/rosout`` line in the harness's domain, kept by a helper node: a node's log
    as other processes see it (level, logger name, text)."""

    #: as rcl publishes /rosout: reliable and transient local, so a late reader gets the past
    QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)

    def __init__(self, harness: RosHarness, name: str = 'rosout_reader') -> None:
        self.harness = harness
        self.lines: list[Log] = []
        self.node = harness.node(name)
        self.node.create_subscription(Log, '/rosout', self.lines.append, self.QOS)

    def texts(self, logger: str, level: int = Log.WARN) -> list[str]:
        """The texts logged so far by ``logger`` (a node's logger name) at ``level``."""
        return [m.msg for m in self.lines if m.name == logger and m.level == level]

    def wait_for(self, logger: str, *words: str, level: int = Log.WARN,
                 timeout: float = 5.0) -> str:
        """Spin until ``logger`` has logged a line at ``level`` holding every one of
        ``words``; that line (TimeoutError naming them otherwise)."""
        def found() -> list[str]:
            return [t for t in self.texts(logger, level) if all(w in t for w in words)]
        self.harness.spin_until(lambda: bool(found()), timeout,
                                what=f'a {logger} log line at level {level} with {words}')
        return found()[0]


def wait_for_subscribers(harness: RosHarness, publishers: Sequence, count: int = 1,
                         timeout: float = 10.0) -> float:
    """Spin until every publisher has at least ``count`` matched subscriptions (DDS discovery)."""
    def matched() -> bool:
        return all(p.get_subscription_count() >= count for p in publishers)
    names = ', '.join(p.topic_name for p in publishers)
    return harness.spin_until(matched, timeout, what=f'subscriptions matched on {names}')


class NodeProcess:
    """A node executable run as a child OS process, stopped with SIGINT when done.

    Use as a context manager: on exit (also on test failure) it sends SIGINT, waits up to
    ``stop_timeout`` s, then SIGKILLs. The child inherits the environment (ROS_DOMAIN_ID,
    LOCALHOST discovery); stdout and stderr go to files under ``log_dir`` so a chatty child can
    never block on a full pipe, and are available as :attr:`stdout` / :attr:`stderr` after stop.
    """

    argv: list[str]
    returncode: int | None
    stdout: str
    stderr: str

    def __init__(self, argv: Sequence[str], log_dir: str | Path, *, name: str = 'node',
                 stop_timeout: float = 10.0, env: dict[str, str] | None = None,
                 cwd: str | Path = REPO_ROOT) -> None:
        """Args:
            argv: The command, e.g. ``[sys.executable, '-m', 'pkg.mod', '--ros-args', ...]``.
            log_dir: Where ``<name>.stdout`` / ``<name>.stderr`` are written.
            name: For the log file names and messages.
            stop_timeout: Seconds to wait after SIGINT before SIGKILL.
            env: Extra environment variables on top of ``os.environ``.
            cwd: Working directory of the child (default: the repository root).
        """
        self.argv = list(argv)
        self.name = name
        self.stop_timeout = stop_timeout
        self.env = {**os.environ, 'PYTHONUNBUFFERED': '1', **(env or {})}
        self.cwd = Path(cwd)
        self.log_dir = Path(log_dir)
        self.returncode = None
        self.stdout = ''
        self.stderr = ''
        self.killed = False
        self._proc: subprocess.Popen | None = None

    @classmethod
    def module(cls, module: str, log_dir: str | Path, ros_args: Sequence[str] = (),
               **kwargs) -> NodeProcess:
        """``python -m <module> [--ros-args <ros_args>...]`` with this interpreter."""
        argv = [sys.executable, '-m', module]
        if ros_args:
            argv += ['--ros-args', *ros_args]
        return cls(argv, log_dir, name=kwargs.pop('name', module.rsplit('.', 1)[-1]), **kwargs)

    @property
    def pid(self) -> int:
        """The child's process id (after start)."""
        assert self._proc is not None, f'{self.name}: not started'
        return self._proc.pid

    def start(self) -> Self:
        """Start the child process."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self._out = open(self.log_dir / f'{self.name}.stdout', 'wb')  # noqa: SIM115
        self._err = open(self.log_dir / f'{self.name}.stderr', 'wb')  # noqa: SIM115
        self._proc = subprocess.Popen(self.argv, env=self.env, cwd=self.cwd,
                                      stdin=subprocess.DEVNULL, stdout=self._out,
                                      stderr=self._err)
        return self

    def poll(self) -> int | None:
        """The exit code if the child has ended, else None."""
        return None if self._proc is None else self._proc.poll()

    def read_stderr(self) -> str:
        """What the child has written to stderr so far (also while it runs)."""
        return (self.log_dir / f'{self.name}.stderr').read_text(errors='replace')

    def read_stdout(self) -> str:
        """What the child has written to stdout so far (also while it runs)."""
        return (self.log_dir / f'{self.name}.stdout').read_text(errors='replace')

    def wait_for_output(self, text: str, timeout: float = 10.0) -> None:
        """Wait until ``text`` appears on the child's stdout or stderr (e.g. a ready log line).

        Raises:
            RuntimeError: The child ended first (its stderr is in the message).
            TimeoutError: Not seen within ``timeout`` s.
        """
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if text in self.read_stdout() or text in self.read_stderr():
                return
            if self.poll() is not None:
                raise RuntimeError(f'{self.name} exited with {self.poll()} before printing '
                                   f'{text!r}; stderr:\n{self.read_stderr()}')
            time.sleep(0.02)
        raise TimeoutError(f'{self.name}: {text!r} not printed within {timeout:.1f} s')

    def send_signal(self, sig: int) -> None:
        """Send ``sig`` to the child without waiting."""
        assert self._proc is not None, f'{self.name}: not started'
        self._proc.send_signal(sig)

    def wait_exit(self, timeout: float) -> int:
        """Wait for the child to end; raise ``subprocess.TimeoutExpired`` if it does not."""
        assert self._proc is not None, f'{self.name}: not started'
        return self._proc.wait(timeout=timeout)

    def wait(self, timeout: float) -> int:
        """Wait for the child to end by itself (SIGKILL after ``timeout`` s); its exit code."""
        if self._proc is None:
            raise RuntimeError(f'{self.name}: wait() before start()')
        try:
            self._proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.stop(signal.SIGKILL)
            raise TimeoutError(f'{self.name} still running after {timeout:.1f} s; killed') from None
        return self.stop()

    def stop(self, sig: int = signal.SIGINT) -> int:
        """Send ``sig``, wait, SIGKILL after ``stop_timeout`` s; return the exit code.

        Idempotent: a second call returns the first result.
        """
        if self._proc is None:
            raise RuntimeError(f'{self.name}: stop() before start()')
        if self.returncode is None:
            if self._proc.poll() is None:
                self._proc.send_signal(sig)
                try:
                    self._proc.wait(timeout=self.stop_timeout)
                except subprocess.TimeoutExpired:
                    self.killed = True
                    self._proc.kill()
                    self._proc.wait()
            self.returncode = self._proc.returncode
            self._out.close()
            self._err.close()
            self.stdout = self.read_stdout()
            self.stderr = self.read_stderr()
        return self.returncode

    def __enter__(self) -> Self:
        """Start the child."""
        return self.start()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        """Stop the child (SIGINT, then SIGKILL), whatever happened in the block."""
        if self._proc is not None:
            self.stop()


def clock_msg(ns: int):
    """A ``rosgraph_msgs/Clock`` of sim time ``ns`` (integer nanoseconds)."""
    from rosgraph_msgs.msg import Clock

    from dnc_mpc_ros.ros_common.messages import time_msg
    return Clock(clock=time_msg(ns))


def twist_msg(v: float):
    """A ``geometry_msgs/TwistStamped`` with ``twist.linear.x = v`` (a velocity message)."""
    from geometry_msgs.msg import TwistStamped
    msg = TwistStamped()
    msg.twist.linear.x = float(v)
    return msg


def prime_recorder(recorder: NodeProcess, node: Node, timeout: float = 60.0) -> int:
    """Send ``vehicle/sideslip`` (a topic the caller does not check) from ``node`` until the
    recorder process logs that writer pinned, and return how many were sent. Its graph then
    names the node, and so every publisher the node made before this call: the recorder
    refuses a writer its graph does not name yet, and under load the naming can come after a
    burst sent at once after the DDS match."""
    from geometry_msgs.msg import Vector3Stamped

    from dnc_mpc_ros import interface as ifc
    from dnc_mpc_ros.ros_common.messages import SAMPLE_QOS

    pub = node.create_publisher(Vector3Stamped, ifc.TOPIC_SIDESLIP, SAMPLE_QOS)
    line = f'/{ifc.TOPIC_SIDESLIP}: writer {node.get_fully_qualified_name()} pinned'
    deadline, sent = time.monotonic() + timeout, 0
    while line not in recorder.read_stderr() + recorder.read_stdout():
        if time.monotonic() > deadline:
            raise TimeoutError(f'{recorder.name} did not pin {node.get_name()} within '
                               f'{timeout:g} s')
        if recorder.poll() is not None:
            raise RuntimeError(f'{recorder.name} exited: {recorder.read_stderr()[-2000:]}')
        pub.publish(Vector3Stamped())
        sent += 1
        time.sleep(0.05)
    return sent
