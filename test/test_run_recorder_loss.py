"""``dnc-mpc run`` when its recorder dies (docs/recording.md, "A recorder that dies under
dnc-mpc run"): the run stops, every child is stopped, and the strategy fails in one line that
names the recorder's exit and what its bag holds, as the recorder left it (repaired when the
kill tore it), against the run's sample count; the command exits 1.
"""
from __future__ import annotations

import json
import os
import re
import signal
import time
from pathlib import Path

import pytest

from dnc_mpc_ros import interface as ifc
from dnc_mpc_ros.recording.bags import BagNeedsRepairError, BagWriter, read_bag
from dnc_mpc_ros.recording.delivery import MissingSamples, missing_samples
from dnc_mpc_ros.runner.run import RunSpec, recorder_lost

TS_NS = 100_000_000                      # the shipped Ts, 0.1 s
STATES = '/' + ifc.TOPIC_WHEEL_STATES


def _sample_stamps(bag: Path) -> list[int]:
    return sorted(m.msg.header.stamp.sec * 10**9 + m.msg.header.stamp.nanosec
                  for m in read_bag(bag) if m.topic == STATES)


class RecorderKiller:
    """A monitor of ``run_one``: once the recorder has acknowledged sample ``at`` on
    ``recording/progress`` (heard by a node of the test on the harness ``ros``), SIGKILL of
    bag_recorder by its PID, as the OOM killer or a user would (the runner is not told).
    With ``durable_ack`` an acknowledged sample is on disk, with every sample before it."""

    def __init__(self, ros, at: int) -> None:
        from rosgraph_msgs.msg import Clock

        from dnc_mpc_ros.ros_common.messages import SAMPLE_QOS, stamp_to_ns
        self.ros, self.at = ros, at
        self.acked = -1                    # the last sample acknowledged
        self.acked_at_kill: int | None = None
        self.killed_at: float | None = None
        self.children: dict = {}

        def on_progress(msg) -> None:
            self.acked = max(self.acked, stamp_to_ns(msg.clock) // TS_NS)
        ros.node('recorder_killer').create_subscription(
            Clock, ifc.TOPIC_RECORDER_PROGRESS, on_progress, SAMPLE_QOS)

    def __call__(self, children: dict) -> None:
        if self.killed_at is not None:
            return
        self.children = dict(children)
        self.ros.spin_for(0.05)
        if self.acked >= self.at:
            os.kill(children[ifc.RECORDER_NODE].pid, signal.SIGKILL)
            self.killed_at = time.monotonic()
            self.acked_at_kill = self.acked


@pytest.mark.ros
def test_a_recorder_killed_mid_run_stops_the_run_and_the_missing_samples_are_reported(
        tmp_path, monkeypatch, capsys, ros):
    from dnc_mpc_ros.cli.main import main
    from dnc_mpc_ros.runner import run as system_run

    out = tmp_path / 'out'
    bag = out / 'dnc' / 'bag'
    killer = RecorderKiller(ros, at=100)
    real_run_one = system_run.run_one
    ended: list[float] = []

    def run_one(spec, timeout):
        try:
            return real_run_one(spec, timeout=timeout, monitor=killer)
        finally:
            ended.append(time.monotonic())
    monkeypatch.setattr(system_run, 'run_one', run_one)
    t0 = time.monotonic()
    code = main(['run', '--mode', 'dnc', '--scenario', 'cornering_long', '--out', str(out),
                 '--no-progress'])
    text = capsys.readouterr().out
    assert killer.killed_at is not None, f'the run ended before the kill:\n{text}'
    assert code == 1, text
    failed = [line for line in text.splitlines() if ' failed: ' in line]
    assert len(failed) == 1, text
    match = re.fullmatch(
        r'dnc +failed: dnc: bag_recorder was killed by SIGKILL during the run, which was '
        r'stopped; (?P<repair>its bag did not open as left \(torn by the kill\) and was '
        r'repaired as by dnc-mpc bag repair \(the old files kept: [^)]*bag\.mcap\.bak[^)]*\); )?'
        r'the bag holds (?P<held>\d+) of the 601 samples of the run; (?P<missing>\d+) missing, '
        r'the first of them sample (?P<first>\d+) \(t = (?P<t>[\d.]+) s\); see (?P<log>\S+) '
        r'\(logs: (?P<logs>\S+)\)', failed[0])
    assert match, failed[0]
    held = int(match['held'])
    # every sample acknowledged before the kill is in the bag; what it lacks is the run's end
    assert killer.acked_at_kill + 1 <= held < 601
    assert (int(match['missing']), int(match['first'])) == (601 - held, held)
    assert float(match['t']) == pytest.approx(held * 0.1)
    assert match['log'] == str(out / 'dnc' / 'bag_recorder.log')
    # the bag reads back after the run (repaired if it had to be), samples 0 .. held - 1
    assert _sample_stamps(bag) == [k * TS_NS for k in range(held)]
    # the run was stopped: the simulator neither finished unpaced nor waited out the
    # recorder_timeout, and no child is left
    sim_log = (out / 'dnc' / 'vehicle_sim.log').read_text()
    assert 'run done' not in sim_log and 'stalled or gone' not in sim_log, sim_log[-2000:]
    assert killer.children and all(c.poll() is not None for c in killer.children.values())
    (row,) = json.loads((out / 'summary.json').read_text())
    assert row['failure'] == {
        'recorder_exit': -signal.SIGKILL, 'recorder_during_run': True,
        'recorder_killed_on_stop': False, 'expected_samples': 601,
        'samples_recorded': held, 'samples_missing': 601 - held, 'first_missing_sample': held,
        'first_missing_t_s': pytest.approx(held * 0.1),
        **({'bag_repair': row['failure'].get('bag_repair')} if match['repair'] else {})}
    print(failed[0])
    print(f'killed after the ack of sample {killer.acked_at_kill}; the bag holds {held}; '
          'run_one returned '
          f'{ended[0] - killer.killed_at:.2f} s after the kill; the command took '
          f'{time.monotonic() - t0:.1f} s' + ('; the bag was repaired' if match['repair'] else ''))


def _states_bag(path: Path, samples: int, keep: int) -> bytes:
    """A bag of ``samples`` samples' wheel states (stamps k Ts), one checkpoint per sample; the
    MCAP file as it was at the checkpoint of sample ``keep``."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    with BagWriter(path, {STATES: ifc.TYPE_JOINT_STATE}, flush_interval=None) as writer:
        for k in range(samples):
            msg = JointState(effort=[float(k)] * 4)
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * TS_NS, 10**9)
            writer.write(STATES, k * TS_NS, serialize_message(msg))
            writer.checkpoint()
            if k == keep:
                (mcap,) = path.glob('*.mcap')
                then = mcap.read_bytes()
    return then


def test_a_bag_torn_by_the_kill_is_repaired_and_its_samples_reported(tmp_path):
    """A bag cut a few bytes into the chunk after sample 20's checkpoint (a kill in that
    checkpoint's write leaves it so): the run's report repairs it (the old file kept), says so,
    and counts the samples recovered, 0 .. 20."""
    spec = RunSpec(name='dnc', mode='dnc', iterations=0, out_dir=tmp_path)   # cornering: 61
    bag = tmp_path / 'dnc' / 'bag'
    then = _states_bag(bag, 30, keep=20)
    (mcap,) = bag.glob('*.mcap')
    data = mcap.read_bytes()
    tail = next(i for i, (a, b) in enumerate(zip(then, data)) if a != b)   # sample 21's chunk
    mcap.write_bytes(data[:tail + 10])
    with pytest.raises(BagNeedsRepairError):
        read_bag(bag)
    err = recorder_lost(spec, -signal.SIGKILL, during_run=True)
    text = str(err)
    assert '\n' not in text
    assert text.startswith('dnc: bag_recorder was killed by SIGKILL during the run, which was '
                           'stopped; its bag did not open as left (torn by the kill) and was '
                           'repaired'), text
    assert (bag / 'bag.mcap.bak').is_file() and 'bag.mcap.bak' in text
    held = 21
    assert _sample_stamps(bag) == [k * TS_NS for k in range(held)]
    assert (f'the bag holds {held} of the 61 samples of the run; {61 - held} missing, the first '
            f'of them sample {held} (t = {held * 0.1:g} s); see {tmp_path}/dnc/bag_recorder.log'
            ) in text
    assert err.details['samples_recorded'] == held and err.details['bag_repair']


def test_a_recorder_that_left_no_bag_misses_every_sample(tmp_path):
    err = recorder_lost(RunSpec(name='dnc', mode='dnc', iterations=0, out_dir=tmp_path), 1,
                        during_run=True)
    assert str(err).startswith('dnc: bag_recorder exited with 1 during the run, which was '
                               'stopped; it left no bag; the bag holds 0 of the 61 samples of '
                               'the run; 61 missing, the first of them sample 0 (t = 0 s)'), err


def test_a_recorder_that_ends_badly_after_the_run_is_named_so(tmp_path):
    spec = RunSpec(name='dnc', mode='dnc', iterations=0, out_dir=tmp_path)
    after = str(recorder_lost(spec, -signal.SIGSEGV, during_run=False))
    assert after.startswith('dnc: bag_recorder was killed by SIGSEGV after the simulator had '
                            'finished; it left no bag;'), after
    hung = str(recorder_lost(spec, -signal.SIGKILL, during_run=False, killed_on_stop=True))
    assert hung.startswith('dnc: bag_recorder did not end within the grace after SIGINT and '
                           'was SIGKILLed by the runner; it left no bag;'), hung


def test_a_child_knows_whether_the_supervisor_killed_it(tmp_path):
    """``Child.killed``: the supervisor's own SIGKILL (a stop whose grace ran out), not
    anyone else's."""
    from dnc_mpc_ros.runner.processes import Supervisor
    with Supervisor(tmp_path, grace=0.0) as sup:
        ours, theirs = (sup.start(name, ['sleep', '30']) for name in ('ours', 'theirs'))
        os.kill(theirs.pid, signal.SIGKILL)
        assert theirs.wait(timeout=10) == -signal.SIGKILL
        ours.stop(signal.SIGCONT, grace=0.0)    # a signal it ignores: the grace runs out
    assert ours.returncode == -signal.SIGKILL and ours.killed
    assert not theirs.killed


def test_missing_samples_against_the_runs_count():
    assert missing_samples([k * TS_NS for k in range(5)], 5, TS_NS) is None
    # a hole, a duplicate, a stamp off the grid and one beyond the run do not count
    got = missing_samples([0, TS_NS, TS_NS, 3 * TS_NS, TS_NS // 2, 9 * TS_NS], 5, TS_NS)
    assert got == MissingSamples(expected=5, held=3, first=2, sample_time_ns=TS_NS)
    assert got.missing == 2
    assert got.line() == ('the bag holds 3 of the 5 samples of the run; 2 missing, the first '
                          'of them sample 2 (t = 0.2 s)')
