"""``centralized_controller``: all four wheel torques from one centralized MPC, eq. (21)
``centralized``.

The same managed start-up (linear model, stored design), stamp-paired inputs, validation,
plant-loss detection and diagnostics as :mod:`~dnc_mpc_ros.nodes.wheel_controller`; per
complete sample it solves one :class:`~dnc_mpc_ros.core.solvers.CentralizedMPC` and publishes
the four ``wheel/<name>/torque_cmd`` (geometry_msgs/WrenchStamped, stamped with the sample).
Diagnostics status name ``centralized_controller``.

Run: ``python -m dnc_mpc_ros.nodes.centralized_controller --ros-args
--params-file config/controller.yaml``.
"""
from __future__ import annotations

from geometry_msgs.msg import WrenchStamped

from dnc_mpc_ros import interface as ifc
from dnc_mpc_ros.modes import Mode
from dnc_mpc_ros.nodes.controller_base import ControllerNodeBase
from dnc_mpc_ros.nodes.sample_logic import CentralizedControllerCore, Sample
from dnc_mpc_ros.nodes.scheduling import ScheduledCentralizedCore, envelope_targets
from dnc_mpc_ros.ros_common.messages import PUBLISH_QOS, CommandMessage
from dnc_mpc_ros.ros_common.ros_main import run_node
from dnc_mpc_ros.vehicle_control.controller import VehicleController

NODE_NAME = ifc.CENTRALIZED_NODE


class CentralizedControllerNode(ControllerNodeBase):
    """One node, one QP, four torques.

    Args:
        node_name: default ``centralized_controller``.
        controller: an already designed controller (see ``ControllerNodeBase``).
        **kwargs: passed to ``LifecycleNode`` (``context``, ``parameter_overrides``, ...).
    """

    diag_name = NODE_NAME
    hardware_id = 'wheel_motors'

    def __init__(self, node_name: str = NODE_NAME, controller: VehicleController | None = None,
                 **kwargs) -> None:
        super().__init__(node_name, controller=controller, **kwargs)
        self.core: CentralizedControllerCore | None = None
        self._pending = None

    def describe(self) -> str:
        return f'{self.get_name()}: centralized MPC for {", ".join(ifc.WHEELS)}, {self.timing}'

    def _start(self, ctrl: VehicleController) -> None:
        if self.envelope is not None:
            self.core = ScheduledCentralizedCore(self.envelope.controllers, self.schedule,
                                                 self.initial_point,
                                                 attribution=self.envelope.spec.attribution,
                                                 targets=envelope_targets(self.envelope),
                                                 config=self.config)
        else:
            self.core = CentralizedControllerCore(ctrl, attribution=self.config.attribution)
        self._pub_cmd = [self.create_lifecycle_publisher(WrenchStamped, ifc.torque_cmd_topic(w),
                                                         PUBLISH_QOS) for w in ifc.WHEELS]
        self._cmd_msgs = [CommandMessage(w) for w in ifc.WHEELS]
        self._subscribe_inputs()

    def _sample_publishers(self) -> list:
        return list(self._pub_cmd)

    def new_run(self) -> None:
        self.core.new_run()

    def on_sample(self, sample: Sample, arrived: float) -> None:
        self._pending = (sample, arrived)
        self._publish(self.core.step(sample), arrived)

    def answer_safely(self, why: str) -> None:
        pending, self._pending = self._pending, None
        if pending is not None:
            sample, arrived = pending
            self._publish(self.core.hold(sample, f'internal error: {why}'), arrived)

    def _publish(self, result, arrived: float) -> None:
        self._pending = None
        self.publish_commands(self._pub_cmd, self._cmd_msgs, result, arrived)

    def status_values(self) -> dict:
        values = {'mode': Mode.CENTRALIZED.value, 'iterations': 0, 'fallbacks': self.core.fallbacks,
                  'held_samples': self.core.held_samples}
        r = self.last_result
        if r is not None:
            values.update({f'last_command_{w}': float(c) for w, c in zip(ifc.WHEELS,
                                                                         r.commands)})
        return values


def main(args: list[str] | None = None) -> int:
    return run_node(CentralizedControllerNode, NODE_NAME, args)


if __name__ == '__main__':
    raise SystemExit(main())
