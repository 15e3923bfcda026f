"""The parameters every controller node declares beside its controller configuration:
timing, start-up, the safe state and the sources it trusts (name -> default and descriptor).
The nodes are :mod:`dnc_mpc_ros.nodes.controller_base`'s subclasses; docs/interface.md lists
the parameters."""
from __future__ import annotations

from rcl_interfaces.msg import ParameterDescriptor

from dnc_mpc_ros import interface as ifc
from dnc_mpc_ros.ros_common import cpu_priority
from dnc_mpc_ros.ros_common.params import BOOL, DOUBLE, INTEGER, STRING, descriptor

#: The timing parameters every controller node has: name -> (default, descriptor).
TIMING_PARAMETERS: dict[str, tuple[object, ParameterDescriptor]] = {
    'timing': ('lockstep', descriptor(
        "'lockstep' (the simulator waits for the commands) or 'realtime' (a command must be "
        'out by min(deadline_fraction * Ts, Ts - deadline_reserve) after its tick)', STRING)),
    'deadline_fraction': (0.5, descriptor(
        'realtime: fraction of Ts after the tick of a sample at which the best plan so far '
        'is applied (at most Ts - deadline_reserve)', DOUBLE, low=0.05, high=1.0)),
    'deadline_reserve': (0.014, descriptor(
        'realtime: wall time kept before the next tick for the command to reach the plant, '
        's: the deadline is min(deadline_fraction * Ts, Ts - deadline_reserve) after the '
        'tick, and at once when that is <= 0 (the D&C plan)', DOUBLE, low=0.0, high=10.0)),
    cpu_priority.PARAMETER: (0, descriptor(cpu_priority.DESCRIPTION, INTEGER)),
    'linear_model_timeout': (60.0, descriptor(
        'wall s to wait for the latched linear model before giving up (exit code 3)', DOUBLE,
        low=0.1, high=3600.0)),
    'activate_timeout': (5.0, descriptor(
        'autostart: longest wall wait after configure for every topic of the node (and, '
        'iterating, every peer) to match before activating anyway, with a warning, s', DOUBLE,
        low=0.0, high=3600.0)),
    'wait_for_subscribers': ('', descriptor(
        'comma-separated node names (e.g. bag_recorder) that must subscribe to every '
        'per-sample topic this node publishes (commands; plans when iterating) before it '
        'activates: a restarted node that has not discovered the recorder yet would '
        'otherwise command unrecorded', STRING)),
    'plant_timeout': (2.0, descriptor(
        'wall s without a state message, once running, after which the plant counts as lost',
        DOUBLE, low=0.05, high=3600.0)),
    'diagnostics_period': (1.0, descriptor('wall s between /diagnostics statuses', DOUBLE,
                                           low=0.01, high=60.0)),
    'autostart': (True, descriptor(
        'configure and activate by itself once the linear model is in (else wait for a '
        'lifecycle manager)', BOOL)),
    'state_reliability': ('reliable', descriptor(
        "QoS of the state subscriptions: 'reliable' (lock-step: every sample arrives, the run "
        "is deterministic) or 'best_effort' (sensor-data QoS: also matches a best-effort "
        'publisher such as a state estimator; a lost message costs its sample)', STRING)),
    'envelope': ('', descriptor(
        'a stored envelope (the manifest dnc-mpc design --envelope writes): the node is '
        'scheduled over its certified points by the driver inputs vehicle/steering and '
        'driver/speed_request of each sample; empty: the one design of the published linear '
        'model', STRING)),
    'expected_model': ('', descriptor(
        'a linear model file (.npz, as dnc-mpc run writes it): a published model that differs '
        'from it is refused (the node stays unconfigured, ERROR naming the difference); '
        'empty: any plausible model from plant_node', STRING)),
    'max_hold_samples': (10, descriptor(
        'samples in a row this node may answer by holding (rejected or conflicting inputs, a '
        'non-finite plan, an internal error) before its commands ramp to the equal torque '
        'split, the safe state (>= 1)', INTEGER)),
    'safe_ramp_samples': (10, descriptor(
        'samples of the ramp from the last commands to the equal split of the torques applied '
        'at the last valid sample, in the safe state (>= 1)', INTEGER)),
    'plant_node': (ifc.SIMULATOR_NODE, descriptor(
        'the only node whose state and linear-model messages are accepted (a message on a '
        'topic that another node also publishes on is refused)', STRING)),
}
