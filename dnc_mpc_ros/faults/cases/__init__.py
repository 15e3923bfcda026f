"""The fault-injection cases (:data:`CASES`), each a :class:`~dnc_mpc_ros.faults.harness.Case`,
one module per family:

- :mod:`.inputs`: inputs of a wheel controller (the harness plays ``vehicle_sim``,
  :class:`~dnc_mpc_ros.faults.actors.FakeSim`): NaN, inf and absurd finite values on each
  state topic, malformed JointState, duplicated, replayed, future and flooded samples,
  inconsistent and changed linear models, the same on the centralized controller;
- :mod:`.plans`: plans to an iterative wheel controller (the harness plays its peers):
  malformed and absurd;
- :mod:`.commands`: commands to the simulator (the harness plays the wheel controllers):
  non-finite, absurd, wrong-stamp, flooded, missing;
- :mod:`.rogues`: rogue nodes (other names on the same topics): commands, a command flood,
  states, a linear model, plans;
- :mod:`.impersonation`: nodes under a legitimate node's own name (the simulator's states,
  after and before the controller pinned them; a wheel controller's command; a peer's
  plans), and a foreign writer flooding a state topic;
- :mod:`.closed_loop`: the same impostors (the simulator's states, a wheel's command, a peer's
  plans) against the whole system, judged by the closed-loop cost against the undisturbed run;
- :mod:`.processes`: SIGKILL and SIGSTOP of every node kind during a run, with restart;
- :mod:`.recorder`: SIGKILL of the recorder before, during and after a run (the bag read back
  as left, then repaired), SIGSTOP of it, a truncated bag repaired;
- :mod:`.bad_input`: ``dnc-mpc run`` arguments, node parameters at start, parameter sets at
  run time.

Every case checks four things where they apply: the node keeps running (and
answers samples after the fault), no non-finite or out-of-limit torque is applied (the
commands the harness captured, or the efforts in the bag: the torques the simulator
applied), the fault is reported (a ``/diagnostics`` status and counter, a log line), and the
bag reads back. The set-ups the families share are in :mod:`dnc_mpc_ros.faults.rigs`.
"""
from __future__ import annotations

from dnc_mpc_ros.faults.cases import (
    bad_input,
    closed_loop,
    commands,
    impersonation,
    inputs,
    plans,
    processes,
    recorder,
    rogues,
)
from dnc_mpc_ros.faults.harness import Case

#: every case, in the order ``dnc-mpc faults`` runs and lists them
CASES: list[Case] = [*inputs.CASES, *plans.CASES, *commands.CASES, *rogues.CASES,
                     *impersonation.CASES, *closed_loop.CASES, *processes.CASES, *recorder.CASES,
                     *bad_input.CASES]

#: name -> case
BY_NAME: dict[str, Case] = {c.name: c for c in CASES}
assert len(BY_NAME) == len(CASES), 'case names must be unique'
