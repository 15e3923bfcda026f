"""``speed_controller``: the baseline without torque vectoring, one torque on all four wheels
from a PI speed controller on ``driver/speed_request``
(:mod:`~dnc_mpc_ros.vehicle_control.speed_control`).

The same managed start-up (it waits for the simulator's linear model, of which it reads only
the sample time), stamp-paired state inputs, validation, plant-loss detection and diagnostics
as the MPC nodes; per sample it takes the speed request of the same stamp (published before
the states), and publishes the four ``wheel/<name>/torque_cmd``. A sample without its speed
request uses the last one (counted); one whose inputs were rejected repeats the last
command. The integral starts at the mean applied torque of the first sample (bumpless).
Diagnostics status name ``speed_controller``.

Run: ``python -m dnc_mpc_ros.nodes.speed_controller --ros-args --params-file
config/controller.yaml`` (the motor limit is the file's ``torque_limit``).
"""
from __future__ import annotations

import math
import time

import numpy as np
from geometry_msgs.msg import TwistStamped, WrenchStamped

from dnc_mpc_ros import interface as ifc
from dnc_mpc_ros.nodes.controller_base import ControllerNodeBase
from dnc_mpc_ros.nodes.sample_logic import CommandResult, Sample
from dnc_mpc_ros.ros_common.messages import (
    PUBLISH_QOS,
    CommandMessage,
    InputRejected,
    speed_request_of,
)
from dnc_mpc_ros.ros_common.params import DOUBLE, declare_parameters, descriptor
from dnc_mpc_ros.ros_common.ros_main import run_node
from dnc_mpc_ros.vehicle_control.speed_control import (
    DEFAULT_KI,
    DEFAULT_KP,
    EqualTorqueSpeedController,
)

NODE_NAME = ifc.SPEED_CONTROLLER_NODE
#: speed requests kept by stamp, for pairing with the states
KEEP_REQUESTS = 64

PARAMETERS = {
    'speed_kp': (DEFAULT_KP, descriptor('per-wheel torque per m/s of speed error, N m s/m',
                                        DOUBLE, low=0.0, high=1e5)),
    'speed_ki': (DEFAULT_KI, descriptor('per-wheel torque per m of integrated speed error, '
                                        'N m/m', DOUBLE, low=0.0, high=1e5)),
}


class BaselineController:
    """What the node is configured with: the linear model (only its sample time is used)."""

    def __init__(self, lm) -> None:
        self.lm = lm


class SpeedControllerNode(ControllerNodeBase):
    """Equal torque on the four wheels from the speed error."""

    diag_name = NODE_NAME
    hardware_id = 'wheel_motors'

    def __init__(self, node_name: str = NODE_NAME, **kwargs) -> None:
        super().__init__(node_name, controller=None, **kwargs)
        p = declare_parameters(self, PARAMETERS)
        self.kp, self.ki = float(p['speed_kp']), float(p['speed_ki'])
        self.pi: EqualTorqueSpeedController | None = None
        self._requests: dict[int, float] = {}
        self._last_request = math.nan
        self.missing_requests = 0
        self.rejected_requests = 0
        self.held_samples = 0
        self._started = False
        self._last = np.zeros(len(ifc.WHEELS))
        self._waiting: tuple[Sample, float] | None = None
        self._in_work: Sample | None = None

    def describe(self) -> str:
        return (f'{self.get_name()}: equal torque on {", ".join(ifc.WHEELS)} from a PI speed '
                f'controller (kp {self.kp:g}, ki {self.ki:g}), {self.timing}')

    def build_controller(self, lm) -> BaselineController:
        return BaselineController(lm)

    def design_summary(self, ctrl) -> str:
        return 'no MPC design: the baseline without torque vectoring'

    def _start(self, ctrl: BaselineController) -> None:
        self.pi = EqualTorqueSpeedController(limit=float(self.config.torque_limit),
                                             Ts=float(ctrl.lm.Ts), kp=self.kp, ki=self.ki)
        self._pub_cmd = [self.create_lifecycle_publisher(WrenchStamped, ifc.torque_cmd_topic(w),
                                                         PUBLISH_QOS) for w in ifc.WHEELS]
        self._cmd_msgs = [CommandMessage(w) for w in ifc.WHEELS]
        self._request_sub = self.guard.subscribe(
            TwistStamped, ifc.TOPIC_SPEED_REQUEST, self._on_request, self.state_qos,
            [self.plant_node])
        self._subscribe_inputs()

    def _sample_publishers(self) -> list:
        return list(self._pub_cmd)

    def _sample_subscriptions(self) -> list:
        return list(self._input_subs) + [self._request_sub]

    def _on_request(self, msg: TwistStamped) -> None:
        try:
            stamp, v = speed_request_of(msg)
        except InputRejected as exc:
            self.rejected_requests += 1
            self.get_logger().warning(f'rejected input: {exc}', throttle_duration_sec=5.0)
            return
        self._requests[stamp] = v
        if len(self._requests) > KEEP_REQUESTS:
            del self._requests[min(self._requests)]
        waiting = self._waiting
        if waiting is not None and waiting[0].stamp_ns == stamp:
            self._waiting = None
            self.guarded(self._answer, *waiting)

    def new_run(self) -> None:
        self.pi.reset()
        self._requests.clear()
        self._waiting = None
        self._started = False

    def on_sample(self, sample: Sample, arrived: float) -> None:
        """Answer the sample once its speed request is in (it usually is: published
        first); a sample still waiting when the next one comes is answered with the last
        request (counted)."""
        if self._waiting is not None:
            self._answer(*self._waiting)
        self._waiting = None
        if sample.stamp_ns in self._requests:
            self._answer(sample, arrived)
        else:
            self._waiting = (sample, arrived)

    def _answer(self, sample: Sample, arrived: float) -> None:
        self._in_work = sample
        request = self._requests.pop(sample.stamp_ns, None)
        if request is None:
            self.missing_requests += 1
            request = self._last_request
        self._last_request = request
        if not sample.ok or not math.isfinite(request):
            why = ('rejected input: ' + '; '.join(sample.rejected) if not sample.ok
                   else 'no speed request yet')
            self._hold(sample, why, arrived)
            return
        if not self._started:   # bumpless: the integral starts at the applied torque
            self.pi.integral = self.pi.initial = float(np.mean(sample.efforts))
            self._started = True
        torque = self.pi.step(sample.V, request)
        self._last = np.full(len(ifc.WHEELS), torque)
        self._publish(CommandResult(commands=self._last.copy(),
                                    status=f'V_ref {request:.3f} m/s', stamp_ns=sample.stamp_ns,
                                    index=sample.index), arrived)

    def _hold(self, sample: Sample, why: str, arrived: float) -> None:
        self.held_samples += 1
        self._publish(CommandResult(commands=self._last.copy(), status=why, held=True,
                                    stamp_ns=sample.stamp_ns, index=sample.index), arrived)

    def answer_safely(self, why: str) -> None:
        """The sample in work gets the last command again (an equal split: never a yaw
        moment)."""
        sample, self._in_work = self._in_work, None
        if sample is not None:
            self._hold(sample, f'internal error: {why}', time.monotonic())

    def _publish(self, result: CommandResult, arrived: float) -> None:
        self._in_work = None
        self.publish_commands(self._pub_cmd, self._cmd_msgs, result, arrived)

    def status_values(self) -> dict:
        values = {'mode': 'equal_torque', 'missing_speed_requests': self.missing_requests,
                  'rejected_speed_requests': self.rejected_requests,
                  'held_samples': self.held_samples}
        if self.last_result is not None:
            values['last_command'] = float(self.last_result.commands[0])
        return values


def main(args: list[str] | None = None) -> int:
    return run_node(SpeedControllerNode, NODE_NAME, args)


if __name__ == '__main__':
    raise SystemExit(main())
