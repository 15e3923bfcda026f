"""Fault injection: the cases of ``dnc-mpc faults`` and of ``test/test_faults.py``.

- :mod:`.harness`: child processes (``python -m ...``, one ROS domain per case, every wait
  bounded, every process stopped in ``finally``), the harness's own rclpy side (rogue nodes,
  a probe of ``/diagnostics``) and the evidence (applied torques, statuses, log lines, the
  bag read back).
- :mod:`.actors`: the harness's stand-ins for the legitimate nodes (it plays ``vehicle_sim``,
  the wheel controllers, a wheel controller's peers).
- :mod:`.impostor`: a writer in a process of its own under any node name (a second process
  started with a legitimate node's name).
- :mod:`.rigs`: the set-ups the cases share (a real controller, the real simulator, the whole
  system, each with the stand-ins it needs) and their common checks.
- :mod:`.cases`: one :class:`~.harness.Case` per fault, a module per family of faults, each
  case with its fault, its expected behaviour and a ``run`` that returns what it observed and
  whether that is what was expected.
- :mod:`dnc_mpc_ros.cli.faults`: ``dnc-mpc faults [--quick] [--case NAME] [--json FILE]``, the
  table.
"""
