"""The one supervisor of child processes: every node a run, the fault suite or a benchmark
starts goes through :class:`Supervisor`.

A child (:class:`Child`) is started with ``stdin`` closed and its output (stdout and stderr)
in ``<log_dir>/<name>.log`` (``<name>.<n>.log`` when it is started again), in a session of
its own, so a Ctrl-C at the terminal reaches the parent alone, which then stops the children
in order; and with ``PR_SET_PDEATHSIG``, so the kernel kills a child whose parent died
without stopping it (not even a SIGKILLed parent leaves nodes behind).

Stopping (:meth:`Child.stop`, :meth:`Supervisor.stop_all`): a SIGSTOPped child is continued,
then gets SIGINT (a node closes cleanly: the recorder finishes its bag), and whatever is still
running after the grace period is SIGKILLed with its whole process group. The supervisor
stops the recorders last, so the bag holds what the others sent until they went.
"""
from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Self

from dnc_mpc_ros.domain_id import local_ros_env

#: Longest wait for a child after SIGINT before SIGKILL, s.
STOP_GRACE_S = 10.0
#: Longest wait for a child to be gone after SIGKILL, s.
KILL_WAIT_S = 10.0
#: Children whose names start with this are stopped last (they record what the others send).
RECORDER_PREFIX = 'bag_recorder'
#: ``prctl`` option: the signal a child gets when its parent dies (linux/prctl.h).
PR_SET_PDEATHSIG = 1


def ros_env(domain: int | None = None) -> dict[str, str]:
    """The environment for child processes: loopback-only discovery and one domain id
    (``domain``, else the caller's ``ROS_DOMAIN_ID``, else a random one), unbuffered output,
    one BLAS thread per process (see dnc_mpc_ros/__init__.py)."""
    env = local_ros_env()
    if domain is not None:
        env['ROS_DOMAIN_ID'] = str(domain)
    env.setdefault('PYTHONUNBUFFERED', '1')
    env.setdefault('OPENBLAS_NUM_THREADS', '1')
    return env


def _libc_prctl() -> Callable[..., int] | None:
    """libc's ``prctl``, looked up in the parent (the child only calls it), or None where
    there is none."""
    try:
        import ctypes
        return ctypes.CDLL('libc.so.6', use_errno=True).prctl
    except (OSError, AttributeError):
        return None


_PRCTL = _libc_prctl()


def die_with_parent() -> None:
    """In the child, before exec: SIGKILL when the parent dies (Linux ``PR_SET_PDEATHSIG``);
    nothing where the call is not available."""
    if _PRCTL is not None:
        _PRCTL(PR_SET_PDEATHSIG, signal.SIGKILL)


class Child:
    """One child process: a command, its environment, its log file.

    Attributes:
        name: the process's name (its log file's name).
        argv: the command line; a new one takes effect at the next :meth:`start`.
        runs: how often it was started.
        stopped: SIGSTOPped through :meth:`send` (continued before it is stopped).
        killed: its current (or last) run was SIGKILLed by :meth:`kill` (a stop whose grace
            ran out among them), not by anyone else.
        log_path: this run's log file.
    """

    def __init__(self, name: str, argv: Sequence[str], log_dir: Path,
                 env: Mapping[str, str] | None = None, cwd: Path | None = None) -> None:
        self.name = name
        self.argv = list(argv)
        self.env = None if env is None else dict(env)
        self.log_dir = Path(log_dir)
        self.cwd = cwd
        self.runs = 0
        self.stopped = False
        self.killed = False
        self.popen: subprocess.Popen | None = None
        self.log_path = self._log_file(1)
        self._log = None

    def _log_file(self, run: int) -> Path:
        return self.log_dir / (f'{self.name}.log' if run == 1 else f'{self.name}.{run}.log')

    def start(self) -> Self:
        """Start (or, after it ended, start again: the log goes to ``<name>.<n>.log``)."""
        if self.alive:
            raise RuntimeError(f'{self.name} is still running')
        self.runs += 1
        self.log_path = self._log_file(self.runs)
        self._close_log()
        self._log = open(self.log_path, 'wb')  # noqa: SIM115 - closed when it is stopped
        self.popen = subprocess.Popen(self.argv, env=self.env, cwd=self.cwd,
                                      stdin=subprocess.DEVNULL, stdout=self._log,
                                      stderr=subprocess.STDOUT, start_new_session=True,
                                      preexec_fn=die_with_parent)
        self.stopped = False
        self.killed = False
        return self

    @property
    def pid(self) -> int:
        """The process id of its current (or last) run."""
        return self.popen.pid

    def poll(self) -> int | None:
        """The exit code once it has ended, else None (also before it was started)."""
        return None if self.popen is None else self.popen.poll()

    @property
    def alive(self) -> bool:
        """Started and not ended."""
        return self.popen is not None and self.popen.poll() is None

    @property
    def returncode(self) -> int | None:
        """The exit code (negative: the signal that ended it), None while it runs."""
        return self.poll()

    def log(self) -> str:
        """This run's output so far."""
        try:
            return self.log_path.read_text(errors='replace')
        except FileNotFoundError:
            return ''

    def all_logs(self) -> str:
        """The output of every run."""
        parts = []
        for n in range(1, self.runs + 1):
            path = self._log_file(n)
            if path.is_file():
                parts.append(path.read_text(errors='replace'))
        return '\n'.join(parts)

    def wait_for_log(self, text: str, timeout: float, poll: float = 0.05) -> None:
        """Block until ``text`` is in this run's output (a readiness line).

        Raises:
            RuntimeError: the child ended first.
            TimeoutError: not within ``timeout`` s.
        """
        deadline = time.monotonic() + timeout
        while text not in self.log():
            if not self.alive:
                raise RuntimeError(f'{self.name} exited with {self.returncode} before logging '
                                   f'{text!r}; see {self.log_path}')
            if time.monotonic() > deadline:
                raise TimeoutError(f'{self.name} did not log {text!r} within {timeout:g} s')
            time.sleep(poll)

    def wait(self, timeout: float | None = None) -> int:
        """Wait for it to end by itself; its exit code (``subprocess.TimeoutExpired`` after
        ``timeout`` s)."""
        return self.popen.wait(timeout=timeout)

    def send(self, sig: int) -> None:
        """Send ``sig`` if it is running (SIGSTOP and SIGCONT are remembered)."""
        if self.alive:
            self.popen.send_signal(sig)
            if sig == signal.SIGSTOP:
                self.stopped = True
            elif sig == signal.SIGCONT:
                self.stopped = False

    def stop(self, sig: int = signal.SIGINT, grace: float = STOP_GRACE_S) -> int | None:
        """Continue it if stopped, send ``sig``, wait up to ``grace`` s, then SIGKILL its
        process group; the exit code (None if it was never started)."""
        self.request_stop(sig)
        return self.finish_stop(time.monotonic() + grace)

    def request_stop(self, sig: int = signal.SIGINT) -> None:
        """Continue it if stopped and send ``sig`` (without waiting: see
        :meth:`finish_stop`)."""
        if self.popen is None or self.popen.poll() is not None:
            return
        if self.stopped:
            self.popen.send_signal(signal.SIGCONT)
            self.stopped = False
        self.popen.send_signal(sig)

    def finish_stop(self, deadline: float) -> int | None:
        """Wait until ``deadline`` (monotonic s) for it to end after :meth:`request_stop`,
        then SIGKILL its process group; the exit code (None if it was never started)."""
        if self.popen is None:
            return None
        try:
            if self.popen.poll() is None:
                try:
                    self.popen.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    self.kill()
        finally:
            self._close_log()
        return self.popen.returncode

    def kill(self) -> int | None:
        """SIGKILL it and its process group now; wait for it to be gone."""
        if self.alive:
            self.killed = True
            # its own session: the group id is its pid, and it is not reaped yet, so the
            # group is still this child's
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.popen.pid, signal.SIGKILL)
            self.popen.kill()
            self.popen.wait(timeout=KILL_WAIT_S)
        self.stopped = False
        return self.poll()

    def _close_log(self) -> None:
        if self._log is not None:
            self._log.close()
            self._log = None


class Supervisor:
    """The children of one run (or case, or benchmark), by name, and their clean-up.

    Usage::

        with Supervisor(run_dir, ros_env()) as sup:
            sup.start('vehicle_sim', argv)
            ...
        # every child stopped (recorders last), also on an exception or KeyboardInterrupt

    Args:
        log_dir: where the children's logs go (made if missing).
        env: their environment (None: this process's).
        cwd: their working directory (None: this process's).
        grace: seconds from SIGINT to SIGKILL when stopping.
    """

    def __init__(self, log_dir: Path, env: Mapping[str, str] | None = None,
                 cwd: Path | None = None, grace: float = STOP_GRACE_S) -> None:
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = None if env is None else dict(env)
        self.cwd = cwd
        self.grace = grace
        self.children: dict[str, Child] = {}

    def start(self, name: str, argv: Sequence[str]) -> Child:
        """Start ``argv`` as the child ``name`` (the same child again after it ended, with the
        new command line)."""
        child = self.children.get(name)
        if child is not None and child.alive:
            raise RuntimeError(f'{name} is already running')
        if child is None:
            child = Child(name, argv, self.log_dir, self.env, self.cwd)
            self.children[name] = child
        child.argv = list(argv)
        return child.start()

    def __getitem__(self, name: str) -> Child:
        """The child ``name``."""
        return self.children[name]

    def ended(self, *, besides: Sequence[str] = ()) -> list[str]:
        """The children (but those in ``besides``) that have ended, in start order."""
        return [n for n, c in self.children.items()
                if n not in besides and c.popen is not None and c.poll() is not None]

    def exit_codes(self) -> dict[str, int | None]:
        """Each child's exit code (None while running)."""
        return {n: c.returncode for n, c in self.children.items()}

    def stop_all(self) -> None:
        """Continue every SIGSTOPped child, then stop them (SIGINT, then SIGKILL after the
        grace): first every child but the recorders, all at once (so that none waits for
        another to go: a controller left alone would report its plant lost), then the
        recorders, which so hold what the others sent until they went. Every child is stopped
        even when stopping one fails; the first such error is raised after."""
        children = list(self.children.values())
        for child in children:
            if child.alive and child.stopped:
                child.send(signal.SIGCONT)
        error: BaseException | None = None
        for group in ([c for c in children if not c.name.startswith(RECORDER_PREFIX)],
                      [c for c in children if c.name.startswith(RECORDER_PREFIX)]):
            for child in group:
                try:
                    child.request_stop()
                except BaseException as exc:  # noqa: BLE001 - the others are stopped first
                    error = error or exc
            deadline = time.monotonic() + self.grace
            for child in group:
                try:
                    child.finish_stop(deadline)
                except BaseException as exc:  # noqa: BLE001 - the others are stopped first
                    error = error or exc
        if error is not None:
            raise error

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop_all()
