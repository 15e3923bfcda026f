"""``centralized_controller``: all four wheel torques from one centralized MPC ``(centralized)``.

The same inputs, start-up (latched linear model), sample gate, validation and diagnostics as
:mod:`~dnc_mpc_ros.nodes.wheel_controller`; per complete sample it solves one
:class:`~dnc_mpc_ros.core.solvers.CentralizedMPC` and publishes the four
``wheel/<name>/torque_cmd`` (std_msgs/Float64, N m). Diagnostics status name
``centralized_controller``.

Run: ``python -m dnc_mpc_ros.nodes.centralized_controller --ros-args
--params-file config/controller.yaml``.
"""
from __future__ import annotations

from std_msgs.msg import Float64

from dnc_mpc_ros import interface as ifc
from dnc_mpc_ros.nodes.controller_core import CentralizedControllerCore, CommandResult
from dnc_mpc_ros.nodes.messages import SAMPLE_QOS
from dnc_mpc_ros.nodes.wheel_controller import ControllerNodeBase, _main_with
from dnc_mpc_ros.vehicle.controller import VehicleController

NODE_NAME = 'centralized_controller'


class CentralizedControllerNode(ControllerNodeBase):
    """One node, one QP, four torques.

    Args:
        node_name: default ``centralized_controller``.
        controller: an already designed controller (see ``ControllerNodeBase``).
        **kwargs: passed to ``Node`` (``context``, ``parameter_overrides``, ...).
    """

    diag_name = NODE_NAME

    def __init__(self, node_name: str = NODE_NAME, controller: VehicleController | None = None,
                 **kwargs) -> None:
        super().__init__(node_name, controller=controller, **kwargs)
        try:
            self.controller_config()  # refuse bad controller parameters now
        except BaseException:
            self.destroy_node()   # a refused node must not linger in the graph
            raise
        self.core: CentralizedControllerCore | None = None

    def describe(self) -> str:
        return f'{self.get_name()}: centralized MPC for {", ".join(ifc.WHEELS)}'

    def _start(self, ctrl: VehicleController) -> None:
        self.core = CentralizedControllerCore(
            ctrl, attribution=self.controller_config().attribution)
        self._pub_cmd = [self.create_publisher(Float64, ifc.torque_cmd_topic(w), SAMPLE_QOS)
                         for w in ifc.WHEELS]
        self._subscribe_inputs()

    def on_sample(self) -> None:
        self._publish(self.core.step(self.gate.take()))

    def _publish(self, result: CommandResult) -> None:
        for pub, cmd in zip(self._pub_cmd, result.commands):
            pub.publish(Float64(data=float(cmd)))
        self._record(result)
        values = {'mode': 'centralized', **self.common_values(result),
                  **{f'command_{w}': f'{c:.9g}' for w, c in zip(ifc.WHEELS, result.commands)},
                  'iterations': 0, 'fallbacks': self.core.fallbacks,
                  'held_samples': self.core.held_samples}
        self.publish_diagnostics(self.result_level(result), result.status, values,
                                 result.stamp_ns)


def main(args: list[str] | None = None) -> int:
    return _main_with(CentralizedControllerNode, NODE_NAME, args)


if __name__ == '__main__':
    raise SystemExit(main())
