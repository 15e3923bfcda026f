"""The shared ``main()`` of every node executable (the ros2/examples pattern).

``spin_node(factory, args)`` does ``rclpy.init``, constructs the node, spins it, and on Ctrl-C
(SIGINT) or SIGTERM ends cleanly: no traceback, exit code 0, the node's optional
``on_process_exit()`` hook runs (the recorder closes its bag there), the node is destroyed, then
``rclpy.try_shutdown()``.

Why not plain ``rclpy.spin`` (measured with the rclpy 7.1.6 wheels): rclpy's own C signal
handler shuts the context down *before* Python code sees the signal, so a shutdown hook would
run on a dead context; every log call in it then also prints "Failed to publish log message to
rosout: publisher's context is invalid" to stderr, and the hook could not publish a last
message. So ``spin_node`` initializes rclpy without its signal handlers and installs its own
Python handlers for SIGINT and SIGTERM, which only record the request; the spin loop waits at
most :data:`SIGNAL_POLL_S` per turn, sees the request and leaves with the context still valid.
The hook then logs normally. A signal while the node is being built is recorded too (the node,
which may already hold an open bag, is built, then shut down without spinning). A second
signal while building or spinning (something that never returns) raises ``KeyboardInterrupt``
to force the way out; a signal during ``rclpy.init`` raises it at once (clean exit 0); signals
during the hook are only recorded so that closing a bag is never interrupted. A context shut
down from elsewhere (``ExternalShutdownException``) also ends the spin cleanly.

A signal that arrives while Python is still importing (the first ~0.3 s) happens before any of
this is installed; CPython may even swallow the ``KeyboardInterrupt`` there ("Exception ignored
in ... _get_module_lock"), and the node then runs on. Supervisors should wait for the node's
first log line before signalling, and escalate (second signal, then SIGKILL).
"""
from __future__ import annotations

import signal
import sys
import time
from collections.abc import Callable
from types import FrameType
from typing import Any

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    NameValidationException,
    ParameterUninitializedException,
)
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

#: Exit codes of :func:`spin_node`.
EXIT_OK = 0
EXIT_CONFIG_ERROR = 2  # the node rejected its configuration (see CONFIG_ERRORS)

#: Exceptions from a node's constructor that mean bad configuration, not a bug: reported as
#: one line naming the parameter or topic, without a traceback.
CONFIG_ERRORS: tuple[type[Exception], ...] = (
    ValueError,
    InvalidParameterTypeException,
    InvalidParameterValueException,
    ParameterUninitializedException,
    NameValidationException,
)

#: Longest wait of one executor turn, s: the latency from a signal to the start of shutdown.
SIGNAL_POLL_S = 0.1

_DRAIN_POLL_S = 0.01
_HANDLED_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class _SignalGate:
    """Python-level SIGINT/SIGTERM handler whose behaviour depends on the phase of main()."""

    phase: str            # 'starting' (rclpy.init) | 'running' (build, spin) | 'stopping'
    received: list[int]   # signal numbers, in order of arrival

    def __init__(self) -> None:
        self.phase = 'starting'
        self.received = []
        self._previous: dict[int, Any] = {}

    def install(self) -> None:
        """Install for SIGINT and SIGTERM (main thread only), remembering the old handlers."""
        for signum in _HANDLED_SIGNALS:
            self._previous[signum] = signal.signal(signum, self._handle)

    def restore(self) -> None:
        """Put back the handlers that were there before :meth:`install`."""
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous.clear()

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        self.received.append(signum)
        if self.phase == 'starting':
            raise KeyboardInterrupt  # nothing to save yet: leave by exception
        if self.phase == 'running' and len(self.received) > 1:
            raise KeyboardInterrupt  # a second request: building or spinning hangs, force it
        # first signal while running, or any while stopping: the spin loop sees `received`


def _drain(executor: Executor, duration_s: float) -> None:
    """Keep serving callbacks for ``duration_s`` s so queued messages are not lost."""
    deadline = time.monotonic() + duration_s
    while rclpy.ok() and (left := deadline - time.monotonic()) > 0:
        executor.spin_once(timeout_sec=min(_DRAIN_POLL_S, left))


def default_executor() -> Executor:
    """rclpy's EventsExecutor where it exists, else the SingleThreadedExecutor.

    Measured on the 2-core reference machine with this package's lock-step message pattern
    (five processes, stamped messages): about 2.4 ms per sample with the EventsExecutor
    against 5 to 6 ms with the SingleThreadedExecutor, whose cost also grows by about 10 us
    per wake-up for every waitable of the node (a lifecycle node has many). It is driven here
    by ``spin_once(timeout)`` only: its ``spin()`` holds the Python lock while it waits.
    """
    try:
        from rclpy.experimental import EventsExecutor
    except ImportError:   # an rclpy without it
        return SingleThreadedExecutor()
    return EventsExecutor()


def _init_quietly(args: list[str] | None) -> None:
    """``rclpy.init`` without rcl's own stderr line on a parse failure ("Failed to parse
    global arguments": the caller prints one line naming the argument); on success whatever
    rcl wrote is passed on."""
    import os
    import tempfile

    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as captured:
        os.dup2(captured.fileno(), 2)
        ok = False
        try:
            rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
            ok = True
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            if ok:
                captured.seek(0)
                text = captured.read()
                if text:
                    sys.stderr.buffer.write(text)
                    sys.stderr.flush()


def spin_node(node_factory: Callable[[], Node], args: list[str] | None = None, *,
              executor_factory: Callable[[], Executor] = default_executor) -> int:
    """Run one node until SIGINT/SIGTERM or context shutdown; return the exit code.

    After a stop request, a node with a ``shutdown_drain_s`` attribute (seconds) keeps being
    spun that long, so messages already queued in its subscriptions are still handled (the
    recorder uses it to get everything that was delivered into the bag); then its
    ``on_process_exit()`` runs, with the context still valid.

    Args:
        node_factory: Builds the node after ``rclpy.init`` (usually the Node subclass itself);
            it reads its parameters from the ``--ros-args`` in ``args``.
        args: Command line arguments for ``rclpy.init`` (None: ``sys.argv``).
        executor_factory: The executor to spin with (default :func:`default_executor`).

    Returns:
        0 after a clean stop, 2 when the node factory raised one of :data:`CONFIG_ERRORS`
        (a rejected parameter: one line on stderr, no traceback). Any other exception
        propagates after the cleanup, so a bug shows its traceback; the shutdown hook still
        runs (the recorder's bag is still closed).
    """
    gate = _SignalGate()
    gate.install()
    node: Node | None = None
    executor: Executor | None = None
    try:
        try:
            try:
                _init_quietly(args)
            except RCLError as exc:
                # --ros-args rcl cannot parse (-p name without :=value, a missing params file)
                name = getattr(node_factory, '__name__', 'node')
                reason = ' '.join(str(exc).split())
                print(f'[ERROR] {name}: bad --ros-args: {reason}', file=sys.stderr)
                return EXIT_CONFIG_ERROR
            gate.phase = 'running'
            node = node_factory()
        except KeyboardInterrupt:
            return EXIT_OK
        except CONFIG_ERRORS as exc:
            name = getattr(node_factory, '__name__', 'node')
            print(f'[ERROR] {name}: {exc}', file=sys.stderr)
            return EXIT_CONFIG_ERROR
        executor = executor_factory()
        executor.add_node(node)
        try:
            while not gate.received and rclpy.ok():
                executor.spin_once(timeout_sec=SIGNAL_POLL_S)
            _drain(executor, float(getattr(node, 'shutdown_drain_s', 0.0)))
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        return EXIT_OK
    finally:
        gate.phase = 'stopping'
        try:
            if executor is not None:
                executor.shutdown(timeout_sec=1.0)
            if node is not None:
                hook = getattr(node, 'on_process_exit', None)
                try:
                    if callable(hook):
                        hook()
                finally:
                    node.destroy_node()
        finally:
            rclpy.try_shutdown()
            gate.restore()


def run_node(node_factory: Callable[[], Node], name: str, args: list[str] | None = None) -> int:
    """:func:`spin_node`, then the node's own ``exit_code`` attribute (a node that ends its run
    with a failure, e.g. a simulator whose commands timed out, or a recorder whose bag misses
    messages): the process's exit code. ``name`` names the node in one-line configuration
    errors."""
    built: list[Node] = []

    def build() -> Node:
        built.append(node_factory())
        return built[-1]

    build.__name__ = name
    code = spin_node(build, args)
    return code or (getattr(built[-1], 'exit_code', 0) if built else 0)
