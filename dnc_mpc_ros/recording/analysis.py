"""What a run's bag says: the recording by topic, whether it is complete, and the closed-loop
metrics of the run, and the FMVSS 126 criteria of a sine-with-dwell run
(:func:`sine_with_dwell_of`, :mod:`.fmvss`).

Callable on any bag directory a run left (``dnc-mpc run``, the soak, a bag recorded by
hand): :func:`read_run` reads the recording by the interface's topic names,
:func:`delivery_gaps` compares it with the publishers' own counts (:mod:`.delivery`),
:func:`run_metrics` scores it. What the scoring needs from the layers above is passed in as
plain values: the stage cost (a callable of the state and input deviations) and the time of
the first disturbance.
"""
from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dnc_mpc_ros import interface as ifc
from dnc_mpc_ros.recording.bags import BagMessage, open_bag, read_bag
from dnc_mpc_ros.recording.delivery import Gap, check_messages
from dnc_mpc_ros.recording.fmvss import (BOS_THRESHOLD, DISPLACEMENT_LIMIT, SineWithDwellError,
                                         SineWithDwellResult, evaluate_sine_with_dwell)

#: the closed-loop cost of one stage: ``stage_cost(dx, du)`` of the state deviation (7) and
#: the input deviation (4) from the operating point
StageCost = Callable[[np.ndarray, np.ndarray], float]


@dataclass
class RunRecording:
    """What a run's bag holds that its metrics need (namespace stripped from the topics).

    Attributes:
        V, beta, yaw_rate: per sample, the state topics' values (m/s, rad, rad/s).
        t: per sample, the stamp of ``vehicle/wheel_states``, s.
        sample_ns: the same stamps in integer ns. A sample is in the recording when its
            ``vehicle/wheel_states`` is: the simulator publishes it last of a sample, and the
            recorder acknowledges a sample by it.
        delta, V_ref: per sample of ``t`` (paired by stamp), the driver's inputs:
            ``vehicle/steering`` ``position[0]`` (front road-wheel angle, rad, left positive)
            and ``driver/speed_request`` ``twist.linear.x`` (m/s); NaN at a sample without
            that topic's message (or without a position); empty when the bag holds no
            message of the topic (a bag recorded before the simulator published them).
        torques, wheel_speeds: per sample, ``vehicle/wheel_states`` effort (N m) and
            velocity (rad/s) of the four wheels.
        x_ss, u_ss, Ts: the latched linear model's operating point and sample time (None if
            not recorded).
        last_status: the last ``/diagnostics`` status of each device (name -> key -> value;
            ``'message'`` is the status message): it holds the run's totals.
        plan_messages, plan_bytes: messages and CDR bytes on the ``wheel/*/plan`` topics (the
            inter-node traffic of iterative modes).
    """

    V: list[float] = field(default_factory=list)
    beta: list[float] = field(default_factory=list)
    yaw_rate: list[float] = field(default_factory=list)
    t: list[float] = field(default_factory=list)
    sample_ns: list[int] = field(default_factory=list)
    torques: list[list[float]] = field(default_factory=list)
    wheel_speeds: list[list[float]] = field(default_factory=list)
    x_ss: np.ndarray | None = None
    u_ss: np.ndarray | None = None
    Ts: float | None = None
    last_status: dict[str, dict[str, str]] = field(default_factory=dict)
    plan_messages: int = 0
    plan_bytes: int = 0
    delta: np.ndarray = field(default_factory=lambda: np.zeros(0))
    V_ref: np.ndarray = field(default_factory=lambda: np.zeros(0))


def _stamp_ns(msg) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def _on_samples(values: dict[int, float], sample_ns: list[int]) -> np.ndarray:
    """``values`` (stamp ns -> value) on the samples ``sample_ns``: NaN where a sample has
    none; empty when ``values`` is."""
    if not values:
        return np.zeros(0)
    return np.array([values.get(ns, np.nan) for ns in sample_ns], dtype=float)


def recording_of(messages: Iterable[BagMessage]) -> RunRecording:
    """The run's recording in ``messages`` (as :func:`~dnc_mpc_ros.recording.bags.read_bag`
    returns them), by the interface's topic names; a run under a namespace (``-r
    __ns:=/car1``) records ``/car1/vehicle/...``, which is stripped."""
    messages = list(messages)
    suffix = '/' + ifc.TOPIC_VELOCITY
    prefix = next((m.topic[:-len(ifc.TOPIC_VELOCITY)] for m in messages
                   if m.topic.endswith(suffix)), '/')
    plans = {ifc.plan_topic(w) for w in ifc.WHEELS}
    rec = RunRecording()
    sample_ns = rec.sample_ns
    delta: dict[int, float] = {}
    V_ref: dict[int, float] = {}
    for m in messages:
        topic = m.topic
        if topic not in (ifc.TOPIC_CLOCK, ifc.TOPIC_DIAGNOSTICS) and topic.startswith(prefix):
            topic = topic[len(prefix):]
        msg = m.msg
        if topic in plans:
            rec.plan_messages += 1
            rec.plan_bytes += m.size
        elif topic == ifc.TOPIC_VELOCITY:
            rec.V.append(msg.twist.linear.x)
        elif topic == ifc.TOPIC_SIDESLIP:
            rec.beta.append(msg.vector.z)
        elif topic == ifc.TOPIC_YAW_RATE:
            rec.yaw_rate.append(msg.twist.angular.z)
        elif topic == ifc.TOPIC_WHEEL_STATES:
            rec.torques.append(list(msg.effort))
            rec.wheel_speeds.append(list(msg.velocity))
            rec.t.append(msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec)
            sample_ns.append(_stamp_ns(msg))
        elif topic == ifc.TOPIC_STEERING:
            delta[_stamp_ns(msg)] = float(msg.position[0]) if len(msg.position) else np.nan
        elif topic == ifc.TOPIC_SPEED_REQUEST:
            V_ref[_stamp_ns(msg)] = float(msg.twist.linear.x)
        elif topic == ifc.TOPIC_LM_X_SS:
            rec.x_ss = np.asarray(msg.data)
        elif topic == ifc.TOPIC_LM_U_SS:
            rec.u_ss = np.asarray(msg.data)
        elif topic == ifc.TOPIC_LM_TS:
            rec.Ts = float(msg.data[0])
        elif topic == ifc.TOPIC_DIAGNOSTICS:
            for st in msg.status:   # the last status of each device holds the run's totals
                rec.last_status[st.name] = {'message': st.message,
                                            **{kv.key: kv.value for kv in st.values}}
    rec.delta, rec.V_ref = _on_samples(delta, sample_ns), _on_samples(V_ref, sample_ns)
    return rec


def read_run(bag_dir: Path) -> RunRecording:
    """The recording of the run in the bag ``bag_dir`` (:func:`recording_of` of
    :func:`~dnc_mpc_ros.recording.bags.read_bag`, the package's one bag reader)."""
    return recording_of(read_bag(bag_dir))


def bag_topics(bag_dir: Path) -> list[str]:
    """The topics the bag was made of (those without a message too)."""
    with open_bag(bag_dir) as reader:
        return list(dict.fromkeys(c.topic for c in reader.connections))


def delivery_gaps(bag_dir: Path, messages: Iterable[BagMessage] | None = None) -> list[Gap]:
    """What the publishers reported publishing that the bag does not hold
    (:func:`~dnc_mpc_ros.recording.delivery.check_messages`). ``messages``: the bag's messages
    when they are read already (:func:`~dnc_mpc_ros.recording.bags.read_bag`), so the bag is
    read once."""
    return check_messages(read_bag(bag_dir) if messages is None else messages,
                          bag_topics(bag_dir))


def settling_time(sig: np.ndarray, ref: float, band: float, Ts: float) -> float | None:
    """First time after which ``|sig - ref| <= band * |ref|`` holds to the end of ``sig``
    (s); None when it is still outside the band at the end."""
    tol = band * abs(ref) if ref != 0 else band
    outside = np.flatnonzero(np.abs(np.asarray(sig) - ref) > tol)
    if outside.size == 0:
        return 0.0
    if outside[-1] == len(sig) - 1:
        return None
    return float((outside[-1] + 1) * Ts)


def run_metrics(rec: RunRecording, stage_cost: StageCost, band: float = 0.02,
                settle_window: float | None = None, source: str = 'the run') -> dict:
    """Closed-loop metrics of a recorded run (a pure function of ``rec`` and the
    ``stage_cost`` that scores it, e.g. the controllers' configured cost).

    Settling times are those of the initial transient: within ``settle_window`` s (the time
    of the scenario's first disturbance; default: the whole run). ``source`` names the run
    in errors.
    """
    n = min(len(rec.V), len(rec.beta), len(rec.yaw_rate))
    if n == 0:
        raise RuntimeError(f'{source}: no vehicle samples recorded')
    V, beta, r = (np.asarray(v[:n]) for v in (rec.V, rec.beta, rec.yaw_rate))
    x_ss, u_ss, Ts = rec.x_ss, rec.u_ss, rec.Ts
    out = {'samples': n, 't': rec.t[:n], 'V': V.tolist(), 'beta': beta.tolist(),
           'yaw_rate': r.tolist(), 'torques': rec.torques[:n]}
    if Ts is None:
        raise RuntimeError(f'{source}: no vehicle/linear_model/sample_time recorded')
    if x_ss is not None:
        for key, sig, ref in (('V', V, x_ss[0]), ('beta', beta, x_ss[1]),
                              ('yaw_rate', r, x_ss[2])):
            k_end = n if settle_window is None else min(n, int(round(settle_window / Ts)))
            out[f'settling_{key}_s'] = settling_time(sig[:k_end], ref, band, Ts)
    tq = np.asarray(rec.torques[:n]) if rec.torques else np.zeros((0, 4))
    if x_ss is not None and u_ss is not None and len(rec.wheel_speeds) >= n:
        X = np.column_stack([V, beta, r, np.asarray(rec.wheel_speeds[:n])])
        # effort of sample k+1 is the torque applied over sample k: stages k = 0 .. n-2 (the
        # last state has no recorded input), as the in-process loop sums them
        out['closed_loop_cost'] = float(sum(stage_cost(X[k] - x_ss, tq[k + 1] - u_ss)
                                            for k in range(n - 1)))
    out['peak_torque_Nm'] = float(np.max(np.abs(tq))) if tq.size else float('nan')
    if x_ss is not None and u_ss is not None:
        out['x_ss'], out['u_ss'] = x_ss.tolist(), u_ss.tolist()   # the references, for plots
    out['solve_time_ms'] = {
        name: {'median': float(st['solve_time_median_ms']), 'p99': float(st['solve_time_p99_ms'])}
        for name, st in rec.last_status.items() if 'solve_time_median_ms' in st
        and st['solve_time_median_ms'] != 'nan'}
    out['diagnostics'] = rec.last_status
    out['inter_node_msgs_per_sample'] = rec.plan_messages / n
    out['inter_node_bytes_per_sample'] = rec.plan_bytes / n
    return out


def bag_metrics(bag_dir: Path, stage_cost: StageCost, band: float = 0.02,
                settle_window: float | None = None) -> dict:
    """Closed-loop metrics from a recorded bag: :func:`run_metrics` of :func:`read_run`."""
    return run_metrics(read_run(bag_dir), stage_cost, band, settle_window, source=str(bag_dir))


#: the recorded field of each signal of :func:`~.fmvss.evaluate_sine_with_dwell`
SIGNAL_FIELDS: dict[str, str] = {
    't': f'{ifc.TOPIC_WHEEL_STATES} header.stamp',
    'delta': f'{ifc.TOPIC_STEERING} position[0]',
    'yaw_rate': f'{ifc.TOPIC_YAW_RATE} twist.angular.z',
    'V': f'{ifc.TOPIC_VELOCITY} twist.linear.x',
    'beta': f'{ifc.TOPIC_SIDESLIP} vector.z',
}


def sine_with_dwell_of(rec: RunRecording, *, threshold: float = BOS_THRESHOLD,
                       displacement_limit: float = DISPLACEMENT_LIMIT) -> SineWithDwellResult:
    """The FMVSS 126 criteria of the recorded run ``rec``
    (:func:`~.fmvss.evaluate_sine_with_dwell` of its per-sample signals).

    The states are taken sample by sample in stamp order, so each state topic must hold one
    message per ``vehicle/wheel_states`` sample.

    Raises:
        SineWithDwellError: naming the topic and field at fault (its ``field``): a bag without
            ``vehicle/steering`` (recorded before the simulator published it), a state topic
            with another count of messages than samples, or what
            :func:`~.fmvss.evaluate_sine_with_dwell` refuses.
    """
    n = len(rec.t)
    if n == 0:
        raise SineWithDwellError(SIGNAL_FIELDS['t'], 'no message: no samples')
    if rec.delta.size == 0:
        raise SineWithDwellError(SIGNAL_FIELDS['delta'], 'no message in the bag (recorded '
                                 "before the simulator published the driver's inputs?)")
    signals = {'t': rec.t, 'delta': rec.delta, 'yaw_rate': rec.yaw_rate, 'V': rec.V,
               'beta': rec.beta}
    for name in ('yaw_rate', 'V', 'beta'):
        if len(signals[name]) != n:
            raise SineWithDwellError(SIGNAL_FIELDS[name], f'{len(signals[name])} messages for '
                                     f'{n} samples of {ifc.TOPIC_WHEEL_STATES}: not one per '
                                     'sample')
    try:
        return evaluate_sine_with_dwell(**signals, threshold=threshold,
                                        displacement_limit=displacement_limit)
    except SineWithDwellError as exc:
        if exc.field not in SIGNAL_FIELDS:
            raise
        raise SineWithDwellError(SIGNAL_FIELDS[exc.field], exc.reason) from exc


def timing_metrics(last_status: dict[str, dict[str, str]]) -> dict:
    """Late commands and deadline margins per wheel from the simulator's last status (it
    measures when each command arrived against the next tick), and each controller's own
    margin (and, iterating, the iterations its samples completed: median, min)."""
    sim = last_status.get(ifc.SIMULATOR_NODE, {})
    wheels = ifc.WHEELS
    late = {w: int(sim[f'timeouts.{w}']) for w in wheels if f'timeouts.{w}' in sim}
    margin = {w: {'median': float(sim[f'deadline_margin_median_ms.{w}']),
                  'min': float(sim[f'deadline_margin_min_ms.{w}'])}
              for w in wheels if f'deadline_margin_median_ms.{w}' in sim}
    latency = {w: {'median': float(sim[f'latency_median_ms.{w}']),
                   'p99': float(sim[f'latency_p99_ms.{w}'])}
               for w in wheels if f'latency_median_ms.{w}' in sim}
    nodes = {name: {'median': float(st['deadline_margin_median_ms']),
                    'min': float(st['deadline_margin_min_ms']),
                    'cut_samples': int(st.get('cut_samples', 0)),
                    **({'iterations_median': float(st['iterations_median']),
                        'iterations_min': float(st['iterations_min'])}
                       if 'iterations_median' in st else {})}
             for name, st in last_status.items() if 'deadline_margin_median_ms' in st}
    return {'late_commands': late, 'margin_ms': margin, 'command_latency_ms': latency,
            'node_margin_ms': nodes}
