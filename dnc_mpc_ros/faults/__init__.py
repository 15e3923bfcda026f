"""Fault injection: the cases of ``dnc-mpc faults`` and of ``test/test_faults.py``.

- :mod:`.harness`: child processes (``python -m ...``, one ROS domain per case, every wait
  bounded, every process stopped in ``finally``), the harness's own rclpy side (nodes that
  play ``vehicle_sim`` or a wheel controller, rogue nodes, a probe of ``/diagnostics``) and
  the evidence (applied torques, statuses, log lines, the bag read back).
- :mod:`.cases`: one :class:`~.harness.Case` per fault, each with its fault, its expected
  behaviour and a ``run`` that returns what it observed and whether that is what was
  expected.
- :mod:`.cli`: ``dnc-mpc faults [--quick] [--case NAME] [--json FILE]``, the table.
"""
